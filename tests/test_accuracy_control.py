"""Steps and meshes chosen for a stated error, checked against independent references.

* time: the engine's RK4 at the step it chose against the closed form in time
  (``kernels.simulate_exact``) on random points of the ultrasonic scene, and against RK4 at an
  eighth of that step on the MR scene (displacement control and a release: no closed form);
  Maxwell and three-element (the elastic model has no time stepping: its error is 0);
* mesh: the exact-in-time markers at the chosen level against a Richardson reference from the
  two finest levels at the grid's extreme corner, for the model itself (not the elastic
  response the choice scales);
* the per-point estimates stored in the result file cover the measured errors.
"""
import numpy as np
import pytest

from kernels import material_batch, simulate, simulate_exact
from sweep.engine.choices import ERROR_BUDGET_MM, TIME_BUDGET_MM
from sweep.engine.evaluate import evaluate_points
from sweep.engine.spec import validate_spec

US_GRID = {"E": {"log": [4e3, 3.2e4], "n": 3}, "nu": [0.2, 0.45], "offset_mm": {"lin": [-8.0, 8.0], "n": 3}}
VISC = {"maxwell": {"C": {"log": [3e4, 3e6], "n": 3}},
        "three_element": {"C_ela": {"log": [3e3, 3e5], "n": 3}, "C_vis": {"log": [3e4, 3e6], "n": 3}}}


def _spec(scene, model, grid, hyp):
    return validate_spec({"scene": scene, "model": model, "form": "quasi_static", "grid": dict(grid, **VISC[model]),
                          "hypotheses": hyp, "refine": False})


def _random_points(spec, rng, n):
    ax = spec.axes()
    out = {}
    for k, v in ax.items():
        if isinstance(v[0], str):
            continue
        lo, hi = min(v), max(v)
        out[k] = np.exp(rng.uniform(np.log(lo), np.log(hi), n)) if k in ("E", "C", "C_ela", "C_vis") else \
            rng.uniform(lo, hi, n)
    return out


def _problem(scene, spec, p, i):
    hyp = scene.check(dict(spec["hypotheses"], **{k: float(v[i]) for k, v in p.items()
                                                   if k in scene.observation_only}))
    off = float(p["offset_mm"][i])
    prob = scene.problem(hyp, off)
    return prob.with_loads(list(prob.loads) + scene.loads(hyp, [off], prob.mesh)), hyp


@pytest.mark.parametrize("model", ["maxwell", "three_element"])
def test_chosen_step_meets_the_time_budget_against_the_closed_form(model):
    spec = _spec("ultrasonic", model, US_GRID, {"nx": 24, "ny": 10, "floor": "sliding"})
    assert spec["time_estimate"]["error_mm"] <= TIME_BUDGET_MM
    scene = spec.scene
    compared = np.array([t in spec["trials"] and m in spec["markers"] for t, m in scene.labels()])
    p = _random_points(spec, np.random.default_rng(3), 8)
    res = evaluate_points(spec.data, p)
    assert (res["status"] == 1).all()
    errs = []
    for i in range(8):
        prob, hyp = _problem(scene, spec, p, i)
        obs, _ = scene.observation(hyp, prob.mesh, compared)
        mats = material_batch(model, **{k: np.array([v[i]]) for k, v in p.items() if k in ("E", "nu", "C", "C_ela",
                                                                                           "C_vis")})
        ex = simulate_exact(prob, mats, scene.t_out(hyp), observe=obs).u[:, :, 0] * 1e3
        d = res["disp_mm"][i][:, compared].reshape(ex.shape)
        errs.append(np.abs(d - ex).max())
    errs = np.array(errs)
    assert errs.max() <= TIME_BUDGET_MM, errs
    assert np.all(errs <= 1.5 * res["time_error"] + 1e-6), (errs, res["time_error"])


@pytest.mark.parametrize("model", ["maxwell", "three_element"])
def test_chosen_step_meets_the_time_budget_on_the_mr_scene(model):
    grid = {"E": {"log": [4e3, 3.2e4], "n": 3}, "nu": [0.3, 0.45], "push_depth_mm": [2.0, 6.0]}
    spec = _spec("mr_bar", model, grid, {"nx": 22, "ny": 10})
    scene = spec.scene
    compared = np.array([True] * len(scene.labels()))
    p = _random_points(spec, np.random.default_rng(4), 6)
    p["offset_mm"] = np.zeros(6)
    res = evaluate_points(spec.data, p)
    assert (res["status"] == 1).all(), res["reason"]
    for i in range(6):
        hyp = scene.check(dict(spec["hypotheses"], push_depth_mm=float(p["push_depth_mm"][i])))
        prob = scene.problem(hyp, 0.0)
        prob = prob.with_loads(list(prob.loads) + scene.loads(hyp, [0.0], prob.mesh))
        obs, _ = scene.observation(hyp, prob.mesh, compared)
        mats = material_batch(model, **{k: np.array([v[i]]) for k, v in p.items() if k in ("E", "nu", "C", "C_ela",
                                                                                           "C_vis")})
        ref = simulate(prob, mats, scene.t_out(hyp), observe=obs, safety=spec["step_fraction"] / 8,
                       max_steps=10**7).u[:, :, 0] * 1e3
        d = res["disp_mm"][i].reshape(ref.shape)
        assert np.abs(d - ref).max() <= TIME_BUDGET_MM


def test_chosen_mesh_meets_the_budget_at_the_grids_extreme_corner():
    grid = dict(US_GRID, **VISC["three_element"])
    spec = validate_spec({"scene": "ultrasonic", "model": "three_element", "form": "quasi_static", "grid": grid,
                          "hypotheses": {"floor": "sliding"}, "refine": False})
    est = spec["mesh_estimate"]
    assert est is not None and est["error_mm"] <= ERROR_BUDGET_MM
    scene = spec.scene
    compared = np.array([t in spec["trials"] and m in spec["markers"] for t, m in scene.labels()])
    chosen = (int(spec["hypotheses"]["nx"]), int(spec["hypotheses"]["ny"]))
    assert chosen != tuple(scene.mesh_levels[0])
    # the softest corner at both ends of nu and of the offset, with the model itself, exact in time
    worst = 0.0
    for nu in (0.2, 0.45):
        for off in (-8.0, 8.0):
            vals = {}
            for level in (chosen, (96, 40), (192, 80)):
                hyp = scene.check(dict(spec["hypotheses"], nx=level[0], ny=level[1]))
                prob = scene.problem(hyp, off)
                prob = prob.with_loads(list(prob.loads) + scene.loads(hyp, [off], prob.mesh))
                obs, _ = scene.observation(hyp, prob.mesh, compared)
                mats = material_batch("three_element", E=4e3, nu=nu, C_ela=3e3, C_vis=3e4)
                vals[level] = simulate_exact(prob, mats, scene.t_out(hyp), observe=obs).u[:, :, 0] * 1e3
            ref = vals[(192, 80)] + (vals[(192, 80)] - vals[(96, 40)]) / 3.0
            worst = max(worst, float(np.abs(vals[chosen] - ref).max()))
    assert worst <= ERROR_BUDGET_MM, worst
    assert worst <= 1.5 * est["error_mm"], (worst, est)
    # and the level below would not have met it: the choice is the coarsest
    assert any(e > ERROR_BUDGET_MM for e in [float(s.split(": ")[1]) for s in
               spec["mesh_reason"].split("estimates by level ")[1].rstrip(" mm)").split(", ")][:1])
