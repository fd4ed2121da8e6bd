"""Scenes as files through the whole pipeline: the paper's numbers kept, any scene carried to
workers, marker validity per compared trial, a measuring form choice, provenance."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from kernels import (ConstraintSchedule, FEProblem, Load, edge_pressure_load,
                     interpolation_matrix, material_batch, rectangle_mesh, simulate, sliding_floor)
from sweep.engine.choices import INERTIA_BUDGET_MM, choose_form
from sweep.engine.model import shipped
from sweep.engine.runner import run_sweep
from sweep.engine.spec import DEFAULT_SPEC, SpecError, load_spec_file, validate_spec
from sweep.scenes import shipped_scenes

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data"


# -- the paper's experiments from their scene files: today's numbers, to round-off ----------
@pytest.mark.slow
@pytest.mark.parametrize("name,spec", [("default", None), ("mr_small", "regression_mr_small.toml")])
def test_shipped_scene_files_reproduce_the_recorded_displacements(tmp_path, name, spec):
    """Displacements recorded (tests/data/regression_*.npz) from the code before scenes became
    files: the default grid (21,420 points) and a 96-point subset of specs/mr_bar.toml's grid.
    A later change of defaults (mesh, step, form) must show up here, deliberately."""
    # the recorded meshes (24 x 10, 44 x 20): the engine's own choice now measures the error at the
    # grid's largest displacement and picks finer ones (issue 10), a deliberate change pinned here
    # RK4 asked for (the default one in its file): the recordings are RK4's, and the default now
    # integrates both grids exactly in time (tests/test_indent_hold.py, tests/test_exact.py check that)
    if spec is None:
        s = validate_spec(dict(DEFAULT_SPEC, time_integration="rk4",
                               hypotheses=dict(DEFAULT_SPEC["hypotheses"], nx=24, ny=10)))
    else:
        s = load_spec_file(DATA / spec)
    out = tmp_path / "r.h5"
    run_sweep(s, out, jobs=2, quiet=True, refine=False)
    ref = np.load(DATA / f"regression_{name}.npz")
    with h5py.File(out) as f:
        d, st, dt = f["sim/displacement_mm"][:], f["points/status"][:], f["points/dt"][:]
        n_steps = f["points/n_steps"][:]
    np.testing.assert_array_equal(st, ref["status"])
    np.testing.assert_array_equal(n_steps, ref["n_steps"])
    np.testing.assert_allclose(dt, ref["dt"], rtol=1e-12)
    scale = np.nanmax(np.abs(ref["displacement_mm"]))
    assert np.nanmax(np.abs(d - ref["displacement_mm"])) <= 1e-12 * scale
    assert np.array_equal(np.isnan(d), np.isnan(ref["displacement_mm"]))


def test_shipped_scenes_are_the_two_paper_experiments():
    assert set(shipped_scenes()) >= {"ultrasonic", "mr_bar"}
    us, mr = shipped("ultrasonic"), shipped("mr_bar")
    assert us.trials == (1, 2) and us.markers == (1, 2, 3, 4, 5) and us.state_names == ("deformed_6s",)
    assert mr.trials == (0,) and len(mr.labels()) == 9 and mr.state_names == ("deformed", "stationary")
    assert us.observation_only == ("marker_height_mm", "marker_x_mm")
    assert mr.observation_only == ("agar_bottom_y_mm",)
    # Table I, trial 1 marker 3 (the image origin): (0, 0) -> (2, -5)
    np.testing.assert_array_equal(us.measured()[0, 2], [2.0, -5.0])
    # Table II marker 2: (45, 25) -> (41, 24) -> (46, 24)
    np.testing.assert_array_equal(mr.measured()[:, 1], [[-4.0, -1.0], [1.0, -1.0]])
    np.testing.assert_allclose(mr.t_out(mr.check({})), [61.0, 121.001])


# -- a scene file next to the spec, carried to two worker processes --------------------------
def _copy_ultrasonic(tmp_path, csv_text=None, edit=None):
    tmp_path.mkdir(parents=True, exist_ok=True)
    src = shipped_scenes()["ultrasonic"]
    text = src.read_text()
    if edit:
        text = edit(text)
    (tmp_path / "data").mkdir(exist_ok=True)
    (tmp_path / "lab.toml").write_text(text.replace('name = "ultrasonic"', 'name = "lab_block"'))
    shutil.copy(src.parent / "data" / "paper_reported.csv", tmp_path / "data")
    (tmp_path / "data" / "ultrasonic_markers.csv").write_text(
        csv_text if csv_text is not None else (src.parent / "data" / "ultrasonic_markers.csv").read_text())
    return tmp_path / "lab.toml"


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["loky", "dask"])
def test_a_scene_file_runs_in_two_workers_like_the_shipped_scene(tmp_path, backend):
    """No registration: the workers rebuild the scene from the text carried with each task
    (the scene's folder is deleted before the run: nothing is read from disk)."""
    if backend == "dask":
        distributed = pytest.importorskip("dask.distributed")
    _copy_ultrasonic(tmp_path / "lab")
    grid = {"E": [8e3, 1.6e4], "nu": [0.3, 0.45], "C_ela": [3e4], "C_vis": [3e5], "offset_mm": [-2.0, 2.0]}
    common = dict(model="three_element", grid=grid, chunk_size=2, hypotheses={"nx": 12, "ny": 5},
                  refine=False)
    a = validate_spec(dict(common, scene="lab.toml"), base_dir=tmp_path / "lab")
    b = validate_spec(dict(common, scene="ultrasonic"))
    assert a["scene"] == "lab_block"
    shutil.rmtree(tmp_path / "lab")
    if backend == "dask":
        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                      dashboard_address=None) as cluster:
            run_sweep(a, tmp_path / "a.h5", backend="dask", scheduler=cluster.scheduler_address,
                      quiet=True, refine=False)
    else:
        run_sweep(a, tmp_path / "a.h5", jobs=2, quiet=True, refine=False)
    run_sweep(b, tmp_path / "b.h5", jobs=1, quiet=True, refine=False)
    with h5py.File(tmp_path / "a.h5") as fa, h5py.File(tmp_path / "b.h5") as fb:
        np.testing.assert_array_equal(fa["sim/displacement_mm"][:], fb["sim/displacement_mm"][:])
        assert fa.attrs["scene"] == "lab_block"
        assert "lab_block" in fa.attrs["scene_toml"]
        assert len(fa.attrs["scene_digest"]) == 64 and len(fa.attrs["markers_digest"]) == 64
        assert fa.attrs["git_uncommitted_changes"] in ("yes", "no", "unknown")


def test_markers_of_trials_not_compared_never_reject_a_point(tmp_path):
    """At marker_height_mm = 2, trial 2's markers (y = -3 in the image) sit below the floor;
    a fit of trial 1 alone keeps every point, a fit of both rejects them naming the markers."""
    grid = {"E": [1e4], "nu": [0.3], "C_ela": [3e4], "C_vis": [3e5], "marker_height_mm": [2.0, 10.0]}
    common = dict(scene="ultrasonic", model="three_element", grid=grid, refine=False,
                  hypotheses={"nx": 12, "ny": 5, "floor": "fixed"})
    one = validate_spec(dict(common, trials=[1]))
    both = validate_spec(dict(common, trials=[1, 2]))
    run_sweep(one, tmp_path / "one.h5", jobs=1, quiet=True, refine=False)
    run_sweep(both, tmp_path / "both.h5", jobs=1, quiet=True, refine=False)
    with h5py.File(tmp_path / "one.h5") as f:
        assert (f["points/status"][:] == 1).all()
        d = f["sim/displacement_mm"][0]
        # trial 2's markers 1-4 (y = -3 to -2.5 in the image) are below the floor: not observed;
        # its marker 5 (y = -0.5) is inside
        assert np.isfinite(d[:, :5]).all() and np.isnan(d[:, 5:9]).all() and np.isfinite(d[:, 9]).all()
        assert np.isfinite(f["errors/trial_1/rms_mm"][0])
    with h5py.File(tmp_path / "both.h5") as f:
        st = f["points/status"][:]
        assert st.tolist() == [3, 1]
        assert b"trial 2 marker" in f["points/reason"][0]


def test_missing_readings_are_skipped_not_counted(tmp_path):
    """A blank reading is left out of RMS and max; the other readings keep their errors."""
    src = shipped_scenes()["ultrasonic"].parent / "data" / "ultrasonic_markers.csv"
    lines = src.read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("1,4,6,"))
    lines[i] = "1,4,6,,,deformed_6s"
    _copy_ultrasonic(tmp_path, "\n".join(lines) + "\n")
    grid = {"E": [1e4], "nu": [0.3], "C_ela": [3e4], "C_vis": [3e5]}
    common = dict(model="three_element", grid=grid, refine=False, trials=[1], hypotheses={"nx": 12, "ny": 5})
    full = validate_spec(dict(common, scene="ultrasonic"))
    gap = validate_spec(dict(common, scene="lab.toml"), base_dir=tmp_path)
    run_sweep(full, tmp_path / "full.h5", jobs=1, quiet=True, refine=False)
    run_sweep(gap, tmp_path / "gap.h5", jobs=1, quiet=True, refine=False)
    with h5py.File(tmp_path / "full.h5") as f, h5py.File(tmp_path / "gap.h5") as g:
        d = f["sim/displacement_mm"][0]
        meas = f["markers/measured_mm"][:]
        r = (d - meas)[:, :5].reshape(-1)
        keep = np.ones(10, bool)
        keep[6:8] = False                 # marker 4's x and y
        assert g["errors/trial_1/rms_mm"][0] == pytest.approx(np.sqrt(np.mean(r[keep] ** 2)), rel=1e-12)
        assert np.isnan(g["markers/measured_mm"][0, 3]).all()


# -- the form choice measures inertia ------------------------------------------------------
def _two_forms(E, nu, C_ela, C_vis, t, nx=12, ny=5):
    """Independent of the engine's scene code: the ultrasonic slice built from kernels."""
    W, H, D = 0.075, 0.030, 0.075
    mesh = rectangle_mesh(W, H, nx, ny, "union_jack")
    F = 0.5 * 9.80665
    R = 0.02
    p = F / (np.pi * R**2)
    prob = FEProblem(mesh, D, 0.2 / (W * D * H), ConstraintSchedule.always(sliding_floor(mesh)),
                     [Load("w", edge_pressure_load(mesh, D, W / 2 - R, W / 2 + R, p))])
    us = shipped("ultrasonic")
    obs = interpolation_matrix(mesh, us.marker_positions(us.check({"marker_height_mm": 10.0})))
    mats = material_batch("three_element", E=E, nu=nu, C_ela=C_ela, C_vis=C_vis)
    out = {form: simulate(prob, mats, [t], form=form, observe=obs, on_unstable="flag", max_steps=10**7,
                          safety=0.25) for form in ("quasi_static", "dynamic")}
    return float(np.abs(out["dynamic"].u - out["quasi_static"].u).max()) * 1e3


@pytest.mark.slow
def test_form_choice_follows_the_measured_inertia():
    """A soft, lightly damped block imaged early needs the dynamic form; the paper's agar
    viscosities do not, and the choice never picks a form that could run no point."""
    us = shipped("ultrasonic")
    fixed = us.check({"marker_height_mm": 10.0})
    mask = np.ones(10, bool)
    # lightly damped: C_ela = 0.1 Pa s, the lowest mode decays over ~10 s: still ringing at 6 s
    light = {"E": [4e3], "nu": [0.3], "C_ela": [0.1], "C_vis": [1e6]}
    diff = _two_forms(4e3, 0.3, 0.1, 1e6, 6.0)
    form, why = choose_form(us, "three_element", light, fixed, mask, 10**6, 0.25)
    assert (form == "dynamic") == (diff > INERTIA_BUDGET_MM), (diff, why)
    assert form == "dynamic" and "inertia moves" in why
    # agar viscosities (the default grid's): the dynamic form would need > max_steps: never chosen
    agar = {"E": [4e3, 3.2e4], "nu": [0.45], "C_ela": [3e3], "C_vis": [3e4]}
    form, why = choose_form(us, "three_element", agar, fixed, mask, 200_000, 0.25)
    assert form == "quasi_static" and "could run no point" in why
    # the undamped elastic model oscillates for ever: its prediction is the equilibrium
    form, why = choose_form(us, "elastic", {"E": [4e3], "nu": [0.3]}, fixed, mask, 10**6, 0.25)
    assert form == "quasi_static" and "no damping" in why


def test_a_sweep_with_no_computable_point_exits_3_and_says_why(tmp_path):
    spec = dict(scene="ultrasonic", model="three_element", form="dynamic", max_steps=10,
                grid={"E": [1e4], "nu": [0.3], "C_ela": [3e4], "C_vis": [3e5]},
                hypotheses={"nx": 12, "ny": 5}, refine=False)
    (tmp_path / "s.json").write_text(json.dumps(spec))
    p = subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), "run", str(tmp_path / "s.json"),
                        "--out", str(tmp_path / "r.h5"), "--jobs", "1", "--quiet"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 3, p.stderr
    assert "no point of the sweep could be computed" in p.stderr and "max_steps" in p.stderr
    assert "Traceback" not in p.stderr


def test_offsets_that_move_the_load_off_the_object_are_refused():
    spec = dict(scene="ultrasonic", model="elastic", grid={"E": [1e4], "nu": [0.3], "offset_mm": [-40.0, 0.0]})
    with pytest.raises(SpecError, match=r"grid\.offset_mm.*allowed \[-17.5, 17.5\]"):
        validate_spec(spec)


@pytest.mark.slow
def test_scenes_command_checks_a_scene_file(tmp_path):
    ok = subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), "scenes",
                         str(ROOT / "tests" / "data" / "my_experiment" / "my_experiment.toml")],
                        capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0 and "20 frames at t = 0.5 to 10 s" in ok.stdout and "3 readings missing" in ok.stdout
    shipped_list = subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), "scenes"], capture_output=True,
                                  text=True, timeout=120).stdout
    for h in shipped("ultrasonic").hypotheses:       # every description whole, not cut mid-sentence
        if h.name in ("nx", "ny"):                   # the mesh line replaces them
            continue
        assert h.doc in shipped_list, h.name
    (tmp_path / "bad.toml").write_text("[scene]\nname = 'x'\n")
    bad = subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), "scenes", str(tmp_path / "bad.toml")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.startswith("error: scene file: missing") and "Traceback" not in bad.stderr


def test_displacement_control_fixes_ratios_not_the_modulus_and_is_warned():
    """The MR bar prescribes displacements only: scaling E, C_ela, C_vis together moves no marker
    (the spec warns); under the ultrasonic weight (a force) it does."""
    from sweep.engine.evaluate import evaluate_points

    grid = {"E": [8e3, 1.6e4], "nu": [0.4], "C_ela": [2e4, 4e4], "C_vis": [3e5, 6e5]}
    mr = validate_spec(dict(scene="mr_bar", model="three_element", grid=grid, form="quasi_static",
                            hypotheses={"nx": 22, "ny": 10}, refine=False))
    us = validate_spec(dict(scene="ultrasonic", model="three_element", grid=grid, form="quasi_static",
                            hypotheses={"nx": 12, "ny": 5}, refine=False))
    assert any("prescribes displacements only" in w for w in mr["warnings"])
    assert not any("prescribes displacements only" in w for w in us["warnings"])
    pts = {"E": np.array([8e3, 1.6e4]), "nu": np.array([0.4, 0.4]), "C_ela": np.array([2e4, 4e4]),
           "C_vis": np.array([3e5, 6e5]), "offset_mm": np.zeros(2)}
    d_mr = evaluate_points(mr.data, pts)["disp_mm"]
    d_us = evaluate_points(us.data, pts)["disp_mm"]
    assert np.abs(d_mr).max() > 0.5
    np.testing.assert_allclose(d_mr[1], d_mr[0], rtol=1e-6, atol=1e-9)
    assert np.abs(d_us[1] - d_us[0]).max() > 0.1 * np.abs(d_us[0]).max()
    held = validate_spec(dict(scene="mr_bar", model="three_element", grid=dict(grid, E=[8e3]),
                              form="quasi_static", hypotheses={"nx": 22, "ny": 10}, refine=False))
    assert any(w.endswith("E is held at 8000 Pa, so the fitted C_ela, C_vis are those ratios times it")
               for w in held["warnings"])


@pytest.mark.slow
def test_displacement_control_fixes_ratios_in_finite_strain_too():
    """The same scaling in finite strain (neo-Hookean three-element, quasi-static): the second Piola-Kirchhoff
    stress and the rate laws are linear in E, C_ela, C_vis, so with the bar's displacements prescribed the
    markers move the same; specs/mr_bar_near_fit.toml holds E fixed on this ground."""
    from sweep.engine.evaluate import STATUS_OK, evaluate_points

    grid = {"E": [8e3, 1.6e4], "nu": [0.3], "C_ela": [2e4, 4e4], "C_vis": [3e5, 6e5],
            "push_depth_mm": [4.0]}
    mr = validate_spec(dict(scene="mr_bar", model="three_element", grid=grid, form="quasi_static",
                            kinematics="finite", hypotheses={"nx": 22, "ny": 10}, refine=False,
                            time_error_mm=False))
    pts = {"E": np.array([8e3, 1.6e4]), "nu": np.array([0.3, 0.3]), "C_ela": np.array([2e4, 4e4]),
           "C_vis": np.array([3e5, 6e5]), "push_depth_mm": np.array([4.0, 4.0]), "offset_mm": np.zeros(2)}
    res = evaluate_points(mr.data, pts)
    assert list(res["status"]) == [STATUS_OK, STATUS_OK], res["reason"]
    d = res["disp_mm"]
    assert np.abs(d).max() > 1.0
    np.testing.assert_allclose(d[1], d[0], rtol=1e-6, atol=1e-9)
