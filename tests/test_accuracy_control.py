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
    # RK4 asked for: these tests check its step choice, which the exact path (auto) would not need
    return validate_spec({"scene": scene, "model": model, "form": "quasi_static", "time_integration": "rk4",
                          "grid": dict(grid, **VISC[model]),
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


@pytest.mark.slow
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


@pytest.mark.slow
def test_chosen_mesh_meets_the_budget_at_every_load_position_of_the_softest_corner():
    """The largest error need not sit at an end of the offset axis (on 48 x 20 it is at +4 mm,
    where the ends give 0.09 mm): every load position is checked, for the model itself, exact in
    time, against Richardson from the finest level and one twice as fine (independent of the
    levels the engine checks); the level below the choice misses the
    budget somewhere (the choice is the coarsest that meets it); the per-point estimates cover
    the measured errors."""
    grid = dict(US_GRID, offset_mm={"lin": [-8.0, 8.0], "n": 9}, **VISC["three_element"])
    spec = validate_spec({"scene": "ultrasonic", "model": "three_element", "form": "quasi_static", "grid": grid,
                          "hypotheses": {"floor": "sliding"}, "refine": False})
    est = spec["mesh_estimate"]
    assert est is not None and est["error_mm"] <= ERROR_BUDGET_MM
    scene = spec.scene
    compared = np.array([t in spec["trials"] and m in spec["markers"] for t, m in scene.labels()])
    chosen = (int(spec["hypotheses"]["nx"]), int(spec["hypotheses"]["ny"]))
    levels = [tuple(lv) for lv in scene.mesh_levels]
    below = levels[levels.index(chosen) - 1]
    assert chosen != levels[0]
    worst = {chosen: 0.0, below: 0.0}
    pts = {"E": [], "nu": [], "C_ela": [], "C_vis": [], "offset_mm": []}
    # the reference is two levels finer than any the engine checks, so it is independent of them
    # (the pressure's position is a load: one problem per level serves every offset)
    ref_levels = (levels[-1], (2 * levels[-1][0], 2 * levels[-1][1]))
    probs = {}
    for level in (below, chosen) + ref_levels:
        hyp = scene.check(dict(spec["hypotheses"], nx=level[0], ny=level[1]))
        prob = scene.problem(hyp, 0.0)
        probs[level] = (hyp, prob, scene.observation(hyp, prob.mesh, compared)[0])
    measured = []
    for nu in (0.2, 0.45):
        mats = material_batch("three_element", E=4e3, nu=nu, C_ela=3e3, C_vis=3e4)
        for off in np.linspace(-8.0, 8.0, 9):
            vals = {}
            for level, (hyp, prob, obs) in probs.items():
                p_off = prob.with_loads(list(prob.loads) + scene.loads(hyp, [off], prob.mesh))
                vals[level] = simulate_exact(p_off, mats, scene.t_out(hyp), observe=obs).u[:, :, 0] * 1e3
            a, b = (vals[lv] for lv in ref_levels)
            ref = b + (b - a) / 3.0
            for lv in worst:
                worst[lv] = max(worst[lv], float(np.abs(vals[lv] - ref).max()))
            measured.append(float(np.abs(vals[chosen] - ref).max()))
            for k, v in (("E", 4e3), ("nu", nu), ("C_ela", 3e3), ("C_vis", 3e4), ("offset_mm", off)):
                pts[k].append(v)
    assert worst[chosen] <= ERROR_BUDGET_MM, worst
    assert worst[below] > ERROR_BUDGET_MM, worst
    assert worst[chosen] <= est["error_mm"], (worst, est)          # the sweep's estimate bounds them
    per_point = evaluate_points(spec.data, {k: np.array(v) for k, v in pts.items()})["mesh_error"]
    assert np.all(np.array(measured) <= 1.5 * per_point), (measured, per_point)
    assert np.all(per_point <= est["error_mm"] * (1 + 1e-9))


@pytest.mark.slow
def test_table_states_each_fits_method_error_and_flags_those_above_the_budget(tmp_path):
    """A scene whose mesh levels cannot meet the budget: ``table`` prints every fit's estimated
    mesh and time error (grid fits: the stored per-point estimates; refined fits: the same
    estimate recomputed at the fit, equal to the engine's per-point path at those parameters),
    marks those above the budget with '!', and counts the points above it."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    import h5py

    from sweep.engine.spec import restore_spec

    root = Path(__file__).resolve().parents[1]
    data = root / "tests" / "data" / "my_experiment"
    scene = (data / "my_experiment.toml").read_text()
    levels = "mesh_levels = [[12, 5], [24, 10], [48, 20], [96, 40], [192, 80]]\n"
    assert scene.count(levels) == 1
    (tmp_path / "scene.toml").write_text(scene.replace(levels, "mesh_levels = [[6, 2], [12, 4], [24, 8]]\n"))
    (tmp_path / "markers.csv").write_text((data / "markers.csv").read_text())
    (tmp_path / "spec.toml").write_text('scene = "scene.toml"\nmodel = "three_element"\ntrials = [1]\n'
                                        '[grid]\nE = {log = [6e3, 2.4e4], n = 3}\nnu = [0.3, 0.4]\n'
                                        'C_ela = 2e4\nC_vis = 4e5\n[refine]\nstarts = 1\nmaxfev = 20\n')
    out = tmp_path / "x.h5"
    run = subprocess.run([sys.executable, str(root / "run_sweep.py"), "run", str(tmp_path / "spec.toml"),
                          "--out", str(out), "--jobs", "1", "--quiet"], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    table = subprocess.run([sys.executable, str(root / "run_sweep.py"), "table", str(out)], capture_output=True,
                           text=True, timeout=120)
    assert table.returncode == 0, table.stderr
    rows = {}
    for ln in table.stdout.splitlines():      # the fit table's rows (the per-frame lines come later)
        if ln.split()[1:2] in (["grid"], ["refined"]):
            rows.setdefault(tuple(ln.split()[:2]), ln.split())
    with h5py.File(out, "r") as f:
        spec_raw = json.loads(f.attrs["spec_json"])
        assert "no level met the budget" in spec_raw["mesh_reason"]
        m = f["points/mesh_error_mm"][:]
        ok = f["points/status"][:] == 1
        n_above = int(np.sum(m[ok] > ERROR_BUDGET_MM))
        assert n_above > 0
        i = int(f["best/trial_1/index"][0])
        grid_mesh, grid_time = m[i], f["points/time_error_mm"][i]
        g = f["refined/trial_1"]
        r = int(np.nanargmin(g["rms_mm"][:]))
        refined = {k: np.array([g[k][r]], dtype=float) for k in ("E", "nu", "C_ela", "C_vis", "offset_mm")}
    cells = rows[("trial_1", "grid")]
    assert float(cells[4].rstrip("!")) == pytest.approx(grid_mesh, rel=5e-3, abs=1e-3)
    assert cells[4].endswith("!") == (grid_mesh > ERROR_BUDGET_MM)
    assert float(cells[5].rstrip("!")) == pytest.approx(grid_time, rel=0.1, abs=1e-3)
    # the refined fit's estimate, against the engine's own per-point path at its parameters
    engine = evaluate_points(restore_spec(spec_raw).data, refined)
    cells = rows[("trial_1", "refined")]
    assert float(cells[4].rstrip("!")) == pytest.approx(engine["mesh_error"][0], rel=5e-3, abs=1e-3)
    assert float(cells[5].rstrip("!")) == pytest.approx(engine["time_error"][0], rel=0.1, abs=1e-3)
    assert f"{n_above} above the {ERROR_BUDGET_MM:g} mm budget" in table.stdout


def test_the_time_check_halves_steps_that_output_times_cut_short():
    """Video frames every 0.5 s cut every RK4 step of a stiff-enough point to 0.5 s: a check that
    only halved ``dt`` would run the same steps twice and estimate 0. The chosen step's error
    against the closed form stays within the budget and within 1.5x of a non-zero estimate."""
    from pathlib import Path

    from kernels import simulate as kernels_simulate

    root = Path(__file__).resolve().parents[1]
    spec = validate_spec({"scene": str(root / "tests" / "data" / "my_experiment" / "my_experiment.toml"),
                          "model": "three_element", "form": "quasi_static", "time_integration": "rk4",
                          "grid": {"E": {"log": [6e3, 2.4e4], "n": 3}, "nu": [0.3, 0.4],
                                   "C_ela": {"log": [1e4, 4e4], "n": 3}, "C_vis": {"log": [2e5, 8e5], "n": 3}},
                          "hypotheses": {"nx": 24, "ny": 10}, "refine": False})
    scene = spec.scene
    compared = np.array([t in spec["trials"] and m in spec["markers"] for t, m in scene.labels()])
    p = _random_points(spec, np.random.default_rng(5), 8)
    res = evaluate_points(spec.data, p)
    assert (res["status"] == 1).all()
    errs, cut = [], 0
    for i in range(8):
        prob, hyp = _problem(scene, spec, p, i)
        obs, _ = scene.observation(hyp, prob.mesh, compared)
        mats = material_batch("three_element", **{k: np.array([v[i]]) for k, v in p.items()
                                                  if k in ("E", "nu", "C_ela", "C_vis")})
        t_out = scene.t_out(hyp)
        cut += bool(res["dt"][i] > np.diff(t_out).min())
        ex = simulate_exact(prob, mats, t_out, observe=obs).u[:, :, 0] * 1e3
        errs.append(np.abs(res["disp_mm"][i][:, compared].reshape(ex.shape) - ex).max())
    errs = np.array(errs)
    assert cut > 0                                  # the case: steps longer than the frame spacing
    assert np.all(res["time_error"] > 0)
    assert errs.max() <= TIME_BUDGET_MM, errs
    assert np.all(errs <= 1.5 * res["time_error"]), (errs, res["time_error"])
    # substeps = 2 is an exact halving: the same as dt / 2 where dt / 2 divides every interval
    prob, hyp = _problem(scene, spec, p, 0)
    mats = material_batch("three_element", **{k: np.array([v[0]]) for k, v in p.items()
                                              if k in ("E", "nu", "C_ela", "C_vis")})
    a = kernels_simulate(prob, mats, scene.t_out(hyp), dt=0.25, substeps=2).u
    b = kernels_simulate(prob, mats, scene.t_out(hyp), dt=0.125).u
    np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_a_stored_spec_gives_the_same_per_point_estimates():
    """A result file keeps its spec as canonical JSON (sorted keys): the lattices' axis order
    must survive it, or every reader of a stored spec (a resume, ``table``, the analyses)
    indexes them wrongly while the reshape still succeeds."""
    import json

    from sweep.engine.spec import restore_spec

    grid = dict(US_GRID, marker_height_mm=[10.0, 18.0], **VISC["three_element"])
    spec = validate_spec({"scene": "ultrasonic", "model": "three_element", "form": "quasi_static", "grid": grid,
                          "hypotheses": {"floor": "sliding", "nx": 24, "ny": 10}, "refine": False})
    spec2 = validate_spec({"scene": "ultrasonic", "model": "three_element", "form": "quasi_static", "grid": grid,
                           "hypotheses": {"floor": "sliding"}, "refine": False})
    for s in (spec, spec2):
        restored = restore_spec(json.loads(s.canonical))
        p = _random_points(s, np.random.default_rng(11), 16)
        a, b = evaluate_points(s.data, p), evaluate_points(restored.data, p)
        for k in ("mesh_error", "time_error"):
            np.testing.assert_array_equal(a[k], b[k])
        assert np.isfinite(a["time_error"]).all()
    assert np.isfinite(evaluate_points(spec2.data, p)["mesh_error"]).all()


def test_the_mesh_check_keeps_every_categorical_value():
    """Load positions share the case budget; categorical values are never dropped from it."""
    from collections import Counter

    from sweep.engine.choices import mesh_cases

    spec = validate_spec({"scene": "ultrasonic", "model": "elastic", "form": "quasi_static",
                          "grid": {"E": 1e4, "nu": [0.3, 0.45], "offset_mm": {"lin": [-8.0, 8.0], "n": 17},
                                   "floor": ["sliding", "fixed"], "load_model": ["pressure", "punch", "node"]},
                          "hypotheses": {"nx": 24, "ny": 10}, "refine": False})
    cases = mesh_cases(spec.scene, {"nx": 24, "ny": 10}, spec.axes())
    combos = Counter((h["floor"], h["load_model"]) for h, off, nu, obs in cases)
    assert len(combos) == 6 and len(set(combos.values())) == 1, combos
    offs = sorted({off for h, off, nu, obs in cases})
    assert offs[0] == -8.0 and offs[-1] == 8.0 and len(offs) >= 2


@pytest.mark.slow
def test_a_hypothesis_that_places_the_load_is_checked_at_every_grid_position(tmp_path):
    """A weight placed by a hypothesis (``x_mm = {hypothesis = "weight_x_mm"}``) moves the load
    as the offset does: every grid value of it is a lattice node of the mesh check (not its ends
    only, which missed the worst cell), so the estimate equals, to round-off, that of the same
    positions through ``offset_mm`` on the original scene, lattice and per-point estimates
    included. With both swept, their nodes share the case budget, each keeping its ends."""
    from pathlib import Path

    from sweep.engine.choices import MAX_CASES, load_position_hypotheses, mesh_cases

    data = Path(__file__).resolve().parent / "data" / "my_experiment"
    scene = (data / "my_experiment.toml").read_text()
    levels = "mesh_levels = [[12, 5], [24, 10], [48, 20], [96, 40], [192, 80]]\n"
    weight = "x_mm = 30.0                  # centred on the top face\n"
    assert scene.count(levels) == 1 and scene.count(weight) == 1
    scene = scene.replace(levels, "mesh_levels = [[12, 5], [24, 10], [48, 20]]\n")
    (tmp_path / "markers.csv").write_text((data / "markers.csv").read_text())
    (tmp_path / "offset.toml").write_text(scene)
    (tmp_path / "placed.toml").write_text(scene.replace(weight, 'x_mm = {hypothesis = "weight_x_mm"}\n')
                                          + '\n[hypotheses.weight_x_mm]\ndefault = 30.0\nunit = "mm"\n')
    xs = [22.0, 26.0, 30.0, 34.0, 38.0]

    def spec(name, grid):
        return validate_spec({"scene": str(tmp_path / name), "model": "elastic", "form": "quasi_static",
                              "grid": dict({"E": 1e4, "nu": [0.3, 0.4]}, **grid), "refine": False})

    by_offset = spec("offset.toml", {"offset_mm": [x - 30.0 for x in xs]})
    placed = spec("placed.toml", {"weight_x_mm": xs})
    assert load_position_hypotheses(placed.scene) == ("weight_x_mm",)
    assert load_position_hypotheses(by_offset.scene) == ()
    a, b = by_offset["mesh_estimate"], placed["mesh_estimate"]
    assert b["lattice"]["axes"]["weight_x_mm"] == xs and b["lattice"]["axes"]["offset_mm"] == [0.0]
    assert a["lattice"]["axes"]["offset_mm"] == [x - 30.0 for x in xs]
    assert b["level"] == a["level"]
    for k in ("error_mm", "relative", "amplitude_mm"):
        assert b[k] == pytest.approx(a[k], rel=1e-9), (k, a, b)
    assert a["lattice"]["names"] == ["offset_mm", "nu"] and b["lattice"]["names"] == ["offset_mm", "nu", "weight_x_mm"]
    np.testing.assert_allclose(np.reshape(b["lattice"]["relative"], (2, 5)),
                               np.reshape(a["lattice"]["relative"], (5, 2)).T, rtol=1e-9)
    assert "(5 load positions)" in placed["mesh_reason"]
    # per point, between the nodes too: the lattice is read along weight_x_mm as along the offset
    x = np.array([22.0, 25.0, 31.5, 38.0])
    pa = evaluate_points(by_offset.data, {"E": np.full(4, 1e4), "nu": np.full(4, 0.35), "offset_mm": x - 30.0})
    pb = evaluate_points(placed.data, {"E": np.full(4, 1e4), "nu": np.full(4, 0.35), "offset_mm": np.zeros(4),
                                       "weight_x_mm": x})
    assert (pa["status"] == 1).all() and (pb["status"] == 1).all()
    np.testing.assert_allclose(pb["mesh_error"], pa["mesh_error"], rtol=1e-9)
    # swept with the offset: both axes' nodes share the budget fairly, ends kept, within MAX_CASES
    values = dict(placed.axes(), offset_mm=list(np.linspace(-4.0, 4.0, 17)), weight_x_mm=list(np.linspace(22, 38, 17)))
    cases = mesh_cases(placed.scene, dict(placed["hypotheses"]), values)
    offs = sorted({off for h, off, nu, obs in cases})
    wxs = sorted({h["weight_x_mm"] for h, off, nu, obs in cases})
    assert len(cases) <= MAX_CASES and len(cases) == len(offs) * len(wxs) * 2
    assert abs(len(offs) - len(wxs)) <= 1 and min(len(offs), len(wxs)) > 2
    assert (offs[0], offs[-1], wxs[0], wxs[-1]) == (-4.0, 4.0, 22.0, 38.0)
