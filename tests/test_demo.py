"""The seed paper's demonstrations (Figs. 1-3) behave as Section II says they do."""
from pathlib import Path

import meshio
import numpy as np
import pytest

from kernels import lame_parameters
from sweep.analyses.demo import DemoScene, output_times, run_demo, simulate_model

SCENE = DemoScene()
DEPTH = SCENE.push_depth

#: Elastic run for the release checks: long enough for several periods of the slowest
#: mode that the release excites (about 12 s here), sampled finely enough to
#: difference velocities from displacements.
T_LONG, DT_FINE = 80.0, 0.05


@pytest.fixture(scope="module")
def problem():
    return SCENE.problem()


@pytest.fixture(scope="module")
def node(problem):
    return SCENE.pushed_node(problem.mesh)


@pytest.fixture(scope="module")
def paper_runs(problem):
    """The three models on the paper's 30-s window, sampled every 0.1 s."""
    t = output_times(SCENE, 301)
    return t, {m: simulate_model(SCENE, m, t, problem).u[:, :, 0]
               for m in ("elastic", "maxwell", "three_element")}


@pytest.fixture(scope="module")
def elastic_long():
    """Elastic run to T_LONG with the RK4 step pinned to the output spacing DT_FINE."""
    scene = DemoScene(t_end=T_LONG, snapshot_times=())
    prob = scene.problem()
    t = np.round(np.arange(0.0, T_LONG + 0.5 * DT_FINE, DT_FINE), 10)
    res = simulate_model(scene, "elastic", t, prob, dt=DT_FINE)
    return t, res.u[:, :, 0], prob


def test_pushed_node_is_top_centre(problem, node):
    assert np.allclose(problem.mesh.nodes[node], [0.5 * SCENE.width, SCENE.height])


def test_elastic_springs_back_and_keeps_oscillating(elastic_long, node):
    t, u, _ = elastic_long
    y = u[:, 2 * node + 1]
    after = t >= SCENE.t_release
    ya = y[after]
    # the window must span several periods of the dominant oscillation for its mean to
    # stand for the rest shape
    spec = np.abs(np.fft.rfft(ya - ya.mean()))
    f_dom = np.fft.rfftfreq(ya.size, DT_FINE)[np.argmax(spec[1:]) + 1]
    assert (T_LONG - SCENE.t_release) * f_dom >= 3.0
    assert abs(ya.mean()) < 0.1 * DEPTH
    assert np.ptp(ya) > 0.5 * DEPTH
    # no damping: the swing is still as large in the last 20 s
    assert np.ptp(y[t >= T_LONG - 20.0]) > 0.5 * DEPTH


def test_elastic_energy_is_conserved_after_release(elastic_long):
    """0.5 v^T M v + 0.5 u^T K u is constant once only the (homogeneous) floor acts.

    simulate() returns displacements only, so v comes from fourth-order central
    differences of u at the output spacing DT_FINE, where the RK4 step is pinned:
    the relative velocity error is about (omega dt)^4 / 30 ~ 3e-4 for the stiffest
    mode (omega ~ 6 rad/s) and far less for the modes that carry the energy. RK4's own
    energy loss per step is ~ (omega dt)^6 / 72, negligible at this step.
    """
    t, u, prob = elastic_long
    lam, mu = lame_parameters(SCENE.E_elastic, SCENE.nu)
    K = (float(lam) * prob.J_lam + float(mu) * prob.J_mu).tocsr()
    v = (u[:-4] - 8.0 * u[1:-3] + 8.0 * u[3:-1] - u[4:]) / (12.0 * DT_FINE)
    uc = u[2:-2]
    keep = t[2:-2] >= SCENE.t_release + 2.0 * DT_FINE   # stencil entirely after release
    uc, v = uc[keep], v[keep]
    energy = 0.5 * np.einsum("ti,i,ti->t", v, prob.mass, v) + 0.5 * np.einsum(
        "ti,ti->t", uc, (K @ uc.T).T)
    # at least the strain energy stored at release is set free (plus the hold's vibration)
    u_rel = u[np.argmin(np.abs(t - SCENE.t_release))]
    assert energy[0] > 0.999 * 0.5 * u_rel @ (K @ u_rel) > 0.0
    drift = (energy.max() - energy.min()) / energy[0]
    assert drift < 1e-4, f"relative energy drift {drift:.3g} after release"


def test_maxwell_keeps_its_deformation(paper_runs, node):
    t, runs = paper_runs
    y_end = runs["maxwell"][-1, 2 * node + 1]
    assert 0.9 * DEPTH < -y_end < 1.05 * DEPTH


def test_three_element_recovers_part(paper_runs, node):
    t, runs = paper_runs
    y = runs["three_element"][:, 2 * node + 1]
    y_end = y[-1]
    assert 0.2 * DEPTH < -y_end < 0.9 * DEPTH
    y21 = y[np.argmin(np.abs(t - 21.0))]
    assert abs(y_end) < abs(y21)
    # overdamped recovery: |u_y| never grows again after release
    ya = np.abs(y[t >= SCENE.t_release])
    assert np.all(np.diff(ya) <= 1e-6 * DEPTH)


@pytest.mark.parametrize("model", ["elastic", "maxwell", "three_element"])
def test_constraints_are_honoured(paper_runs, node, problem, model):
    t, runs = paper_runs
    u = runs[model]
    y = u[:, 2 * node + 1]
    on = t <= SCENE.t_release
    assert np.abs(y[on] - SCENE.prescribed_push(t[on])).max() < 1e-6 * DEPTH
    bottom = problem.mesh.boundary_nodes("bottom")
    floor = np.concatenate([2 * bottom, 2 * bottom + 1])
    assert np.abs(u[:, floor]).max() < 1e-9 * DEPTH


def test_right_pattern_scene():
    scene = DemoScene(pattern="right", t_end=21.0, snapshot_times=())
    prob = scene.problem()
    node = scene.pushed_node(prob.mesh)
    t = np.linspace(0.0, 21.0, 43)
    y = simulate_model(scene, "elastic", t, prob).u[:, 2 * node + 1, 0]
    on = t <= scene.t_release
    assert np.abs(y[on] - scene.prescribed_push(t[on])).max() < 1e-6 * DEPTH
    assert y[-1] > y[t == scene.t_release][0] + 0.1 * DEPTH   # springs back


@pytest.mark.parametrize("bad", [dict(nx=9), dict(t_release=5.0), dict(push_depth=0.0),
                                 dict(pattern="diamond"), dict(snapshot_times=(40.0,))])
def test_scene_rejects_bad_choices(bad):
    with pytest.raises(ValueError):
        DemoScene(**bad)


def test_run_demo_writes_figures_and_time_series(tmp_path, paper_runs, node):
    n_frames = 31
    out = run_demo(tmp_path / "demo", n_frames=n_frames)
    for path in out["figures"].values():
        path = Path(path)
        assert path.parent == tmp_path / "demo"
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert path.stat().st_size > 10_000
    mesh = SCENE.mesh()
    t_expected = output_times(SCENE, n_frames)
    for model, path in out["time_series"].items():
        with meshio.xdmf.TimeSeriesReader(path) as reader:
            points, cells = reader.read_points_cells()
            assert points.shape == (mesh.n_nodes, 3)
            assert np.array_equal(cells[0].data, mesh.tris)
            assert reader.num_steps == t_expected.size
            frames = [reader.read_data(k) for k in range(reader.num_steps)]
        times = np.array([f[0] for f in frames])
        assert np.allclose(times, t_expected)
        disp = np.stack([f[1]["displacement"] for f in frames])
        assert disp.shape == (t_expected.size, mesh.n_nodes, 3)
        assert np.all(disp[:, :, 2] == 0.0)
        k_hold = np.argmin(np.abs(times - SCENE.t_ramp))
        assert disp[k_hold, node, 1] == pytest.approx(-DEPTH, abs=1e-6 * DEPTH)
        # the summary agrees with the finer-sampled run (the output grid sets the step,
        # so the two differ only by integration error)
        summ = out["models"][model]
        assert summ["u_push_at_end"] == pytest.approx(disp[-1, node, 1], abs=1e-12)
        t_ref, runs = paper_runs
        assert summ["u_push_at_end"] == pytest.approx(runs[model][-1, 2 * node + 1],
                                                      abs=1e-2 * DEPTH)
        assert summ["u_push_at_release"] == pytest.approx(-DEPTH, abs=1e-6 * DEPTH)
