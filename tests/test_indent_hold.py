"""The shipped indent-and-hold scene (sweep/scenes/indent_hold.toml): displacement control with no
force, which the exact path integrates by the elastic solution of the push; against RK4 on the
scene's own problem, and the sweep against the synthetic data's hidden truth (made by RK4 on a
finer mesh, tests/data/indent_hold/make_data.py)."""
import numpy as np
import pytest

from kernels import correspondence_applies, material_batch, simulate, simulate_exact
from pathlib import Path

from sweep.engine.model import scene_model
from sweep.engine.spec import load_spec_file, plan, read_spec_file, validate_spec
from sweep.scenes import load_scene

SPEC = Path(__file__).resolve().parents[1] / "specs" / "indent_hold.toml"


def _scene_problem(nx=20, ny=8):
    scene = scene_model(load_scene("indent_hold").source)
    hyp = scene.check(dict(scene.defaults(), nx=nx, ny=ny))
    prob = scene.problem(hyp, 0.0)
    obs, _ = scene.observation(hyp, prob.mesh, np.ones(len(scene.labels()), bool))
    return scene, hyp, prob, obs


@pytest.mark.parametrize("model,kw", [("maxwell", dict(E=8e3, C=2e4)),
                                      ("three_element", dict(E=1.5e4, C_ela=3e4, C_vis=5e5)),
                                      ("three_element", dict(E=5e3, C_ela=1e5, C_vis=1e5))])
def test_the_cylinder_scene_follows_the_elastic_solution_at_every_frame(model, kw):
    """The positions of every marker at every frame agree with RK4's within RK4's own error
    (step halving, Richardson), whatever the material."""
    scene, hyp, prob, obs = _scene_problem()
    mats = material_batch(model, nu=np.array([0.3, 0.45]), **kw)
    assert correspondence_applies(prob, mats, "quasi_static") == (True, "displacement control")
    t = scene.t_out(hyp)
    assert t.size == 20 and t[-1] == 20.0
    ex = simulate_exact(prob, mats, t, observe=obs).u
    coarse = simulate(prob, mats, t, observe=obs, safety=0.25)
    fine = simulate(prob, mats, t, observe=obs, safety=0.125)
    assert all(s == "ok" for s in fine.status)
    scale = np.abs(fine.u).max()
    assert scale > 2e-4                                      # markers move tenths of a mm
    rk4_error = np.abs(coarse.u - fine.u).max() * 16 / 15
    assert np.abs(ex - fine.u).max() <= max(rk4_error, 1e-12 * scale)


def test_the_plan_integrates_exactly_says_why_and_warns_that_only_nu_is_identified():
    spec = plan(read_spec_file(SPEC))
    assert spec["integration"] == "exact"
    assert "displacement control" in spec["integration_reason"] and "elastic solution" in spec["integration_reason"]
    assert spec["time_estimate"] is None and "no RK4 step" in spec["dt_reason"]
    assert any("nu alone" in w and "identifies none" in w for w in spec["warnings"])
    # the budget follows the data's 0.1 mm reading step
    assert spec["mesh_budget_mm"] == pytest.approx(0.02) and spec["time_budget_mm"] == pytest.approx(0.002)
    rk4 = validate_spec(
        dict(scene="indent_hold", model="three_element", time_integration="rk4", refine=False,
             grid={"E": [1e4], "nu": [0.4], "C_ela": [3e4], "C_vis": [5e5]}))
    assert rk4["integration"] == "rk4" and rk4["time_estimate"] is not None


def test_the_sweep_finds_the_hidden_poisson_ratio_and_every_material_fits_alike(tmp_path):
    """Hidden nu = 0.4 (make_data.py); the refined nu within 0.02; every (E, C_ela, C_vis) at one
    nu has the same marker error (they do not move the markers); RMS at the data's rounding."""
    import h5py

    from sweep.engine.runner import run_sweep

    spec = load_spec_file(SPEC)
    out = tmp_path / "ih.h5"
    run_sweep(spec, out, jobs=1, quiet=True)
    with h5py.File(out, "r") as f:
        nu = f["points/nu"][:]
        rms = f["errors/trial_1/rms_mm"][:]
        assert np.all(f["points/integrator"][:] == 1)
        cc = f["points/crosscheck_mm"][:]
        refined_nu = float(f["refined/trial_1/nu"][0])
        refined_rms = float(f["refined/trial_1/rms_mm"][0])
    assert np.isfinite(cc).any() and np.nanmax(cc) < 2e-3          # RK4 agrees on every group checked
    for v in np.unique(nu):
        r = rms[nu == v]
        assert np.ptp(r) <= 1e-9 * r.max(), (v, r)
    assert abs(refined_nu - 0.4) < 0.02
    assert refined_rms < 0.05                   # 0.1 mm rounding alone gives 0.029 mm RMS


def test_the_mr_bar_released_after_its_hold_is_exact_in_time_as_rk4_shows():
    """The MR bar is pushed, held and lifted: one release, so the plan integrates it exactly (the
    released push acting through the material's memory), says so, and keeps the warning that a
    recovery fixes only C/E ratios. On the scene's own problem the markers at the deformed and the
    stationary frame are RK4's within RK4's error, for materials that recover fast and slowly."""
    from sweep.engine.spec import read_spec

    base = dict(scene="mr_bar", model="three_element", refine=False, time_error_mm=False,
                hypotheses={"nx": 22, "ny": 10}, grid={"E": [1e4, 2e4], "nu": [0.3], "C_ela": [3e4], "C_vis": [3e5]})
    spec = plan(read_spec(base))
    assert spec["integration"] == "exact" and "release" in spec["integration_reason"]
    assert any("ratios" in w for w in spec["warnings"])
    scene = spec.scene
    hyp = scene.check(dict(spec["hypotheses"]))
    prob = scene.problem(hyp, 0.0)
    obs, _ = scene.observation(hyp, prob.mesh, np.ones(len(scene.labels()), bool))
    mats = material_batch("three_element", E=np.array([1e4, 2e4, 8e3]), nu=np.array([0.3, 0.45, 0.35]),
                          C_ela=np.array([3e4, 1e3, 3e5]), C_vis=np.array([3e5, 3e6, 3e4]))
    assert correspondence_applies(prob, mats, "quasi_static") == (True, "displacement control, released")
    t = scene.t_out(hyp)
    assert len(t) == 2 and t[1] > t[0] > 1.0                     # deformed, then after the release
    ex = simulate_exact(prob, mats, t, observe=obs).u
    coarse = simulate(prob, mats, t, observe=obs, safety=0.25)
    fine = simulate(prob, mats, t, observe=obs, safety=0.125)
    assert all(s == "ok" for s in fine.status)
    scale = np.abs(fine.u).max()
    assert np.abs(fine.u[1]).max() > 1e-3 * scale                # not every marker recovered
    rk4_error = np.abs(coarse.u - fine.u).max() * 16 / 15
    assert np.abs(ex - fine.u).max() <= max(rk4_error, 1e-11 * scale)
    rk4 = plan(read_spec(dict(base, time_integration="rk4")))
    assert rk4["integration"] == "rk4"
