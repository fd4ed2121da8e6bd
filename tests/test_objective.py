"""The one fit objective (sweep/engine/objective.py): transforms, the residual vector and its
order, Jacobians, per-trial offsets and the grid-edge test, checked against stored results and
against each caller."""
import json
import math
from pathlib import Path

import h5py
import numpy as np
import pytest

from sweep.engine.objective import (EDGE_REL, FD_STEP, ParameterSpace, central_jacobian, edges, evaluate,
                                    forward_jacobian, jacobian, measured_vector, residuals, swept_continuous,
                                    target_columns)

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "tests" / "data" / "my_experiment"
TARGETS = ("trial_1", "trial_2", "joint_same_offset", "joint")


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """A small refined sweep of the ultrasonic scene: two trials, a swept offset (per-trial
    offsets in 'joint'), one 6 s state. Returns (path, restored spec)."""
    from sweep.engine.runner import run_sweep
    from sweep.engine.spec import restore_spec, validate_spec

    spec = validate_spec({"scene": "ultrasonic", "model": "elastic", "chunk_size": 16, "top_k": 2,
                          "grid": {"E": {"log": [6e3, 2e4], "n": 3}, "nu": [0.3, 0.4],
                                   "offset_mm": [-2.0, 0.0, 2.0]},
                          "hypotheses": {"nx": 12, "ny": 5, "marker_height_mm": 12.0},
                          "refine": {"starts": 1, "maxfev": 30}})
    path = tmp_path_factory.mktemp("objective") / "s.h5"
    run_sweep(spec, path, jobs=1, quiet=True)
    with h5py.File(path, "r") as f:
        return path, restore_spec(json.loads(f.attrs["spec_json"]))


def _row(g, names, r):
    out = {}
    for n in names:
        v = g[n][r]
        out[n] = v.decode() if isinstance(v, bytes) else (v.tolist() if np.ndim(v) else float(v))
    return out


def _stored_vector(spec, target, err):
    """A stored marker error (n_states, n_obs, 2) as a residual vector in the documented order:
    trial by trial, then state, marker column, x/y; missing readings left out."""
    meas = spec.scene.measured()
    cols = target_columns(spec, spec.scene, target)
    return np.concatenate([err[:, c, :][np.isfinite(meas[:, c, :])] for c in cols.values()])


# -- transforms ----------------------------------------------------------------------------
@pytest.mark.parametrize("scale", ["unit", "log10", "ln"])
def test_transforms_round_trip_and_put_moduli_in_log(scale):
    axes = {"E": [5e3, 1e4, 2e4], "nu": [0.3, 0.45], "C_vis": [1e5, 1e6], "offset_mm": [-2.0, 0.0, 2.0],
            "floor": ["fixed"], "nx": [12, 24]}
    sp = ParameterSpace.of_grid(axes, "trial_1", [1, 2], {"E": 1e4, "nu": 0.3, "C_vis": 1e5, "offset_mm": 0.0,
                                                          "floor": "fixed", "nx": 12}, scale=scale)
    assert sp.names == ("E", "nu", "C_vis", "offset_mm") and sp.log == (True, False, True, False)
    assert sp.base == {"floor": "fixed", "nx": 12}                 # mesh sizes are never fitted
    p = {"E": 7.3e3, "nu": 0.41, "C_vis": 3.3e5, "offset_mm": -1.25}
    x = sp.scaled(p)
    np.testing.assert_allclose(sp.physical(x), [p[n] for n in sp.names], rtol=1e-13, atol=1e-13)
    lo, hi = sp.scaled_bounds()
    np.testing.assert_allclose(sp.physical(lo), [5e3, 0.3, 1e5, -2.0], rtol=1e-13)
    np.testing.assert_allclose(sp.physical(hi), [2e4, 0.45, 1e6, 2.0], rtol=1e-13)
    log = {"unit": lambda v, a, b: (math.log(v) - math.log(a)) / (math.log(b) - math.log(a)),
           "log10": lambda v, a, b: math.log10(v), "ln": lambda v, a, b: math.log(v)}[scale]
    assert x[0] == pytest.approx(log(7.3e3, 5e3, 2e4), rel=1e-13)
    if scale == "unit":                      # the refinement's coordinates: clipped to the grid
        assert sp.scaled(dict(p, E=1e5))[0] == 1.0 and sp.physical(np.array([-1.0, 2, 0, 0]))[1] == 0.45


def test_joint_space_has_one_offset_per_trial_fitted_or_held():
    axes = {"E": [5e3, 2e4], "nu": [0.3, 0.4], "offset_mm": [-2.0, 0.0, 2.0]}
    start = {"E": 1e4, "nu": 0.3, "offset_mm": [-2.0, 2.0]}
    fit = ParameterSpace.of_grid(axes, "joint", [1, 2], start)
    assert fit.names == ("E", "nu", "offset_mm", "offset_mm") and fit.offset_trials == (1, 2)
    np.testing.assert_allclose(fit.scaled(start), [fit.scaled(start)[0], 0.0, 0.0, 1.0])
    pts, per = fit.points(np.array([[0.5, 0.0, 0.25, 0.75], [1.0, 1.0, 0.0, 1.0]]))
    assert per == 2
    np.testing.assert_allclose(pts["offset_mm"], [-1.0, 1.0, -2.0, 2.0])      # row-major: row 0's trials first
    np.testing.assert_allclose(pts["nu"], [0.3, 0.3, 0.4, 0.4])
    held = ParameterSpace.of_grid(axes, "joint", [1, 2], start, hold_offsets=True)
    assert held.names == ("E", "nu") and held.base["offset_mm"] == (-2.0, 2.0)
    assert held.points(np.array([[0.5, 0.0]]))[0]["offset_mm"].tolist() == [-2.0, 2.0]
    one = ParameterSpace.of_grid(axes, "joint_same_offset", [1, 2], dict(start, offset_mm=0.0))
    assert one.names == ("E", "nu", "offset_mm") and one.offset_trials == ()
    assert (fit.size, held.size, one.size) == (4, 2, 3)


# -- Jacobians -------------------------------------------------------------------------------
def test_difference_jacobians_on_analytic_functions():
    A = np.array([[1.0, -2.0, 0.5], [0.0, 3.0, 1.0], [2.0, 0.0, -1.0]])
    x0 = np.array([0.2, 0.9999995, 0.4])

    def quadratic(X):                          # r = A x + (x1^2, x2 x3, 0): J = A + its derivative
        X = np.atleast_2d(X)
        return X @ A.T + np.column_stack([X[:, 0] ** 2, X[:, 1] * X[:, 2], 0 * X[:, 0]])

    exact = A + np.array([[2 * x0[0], 0, 0], [0, x0[2], x0[1]], [0, 0, 0]])
    J, change = central_jacobian(quadratic, x0, np.full(3, 1e-3), check=True)
    np.testing.assert_allclose(J, exact, atol=1e-10)          # central differences are exact on quadratics
    assert change < 1e-9
    Jf = forward_jacobian(quadratic, x0, quadratic(x0)[0])    # steps inward at x1 + FD_STEP > 1
    np.testing.assert_allclose(Jf, exact, atol=5 * FD_STEP)
    lin = lambda X: np.atleast_2d(X) @ A.T
    np.testing.assert_allclose(forward_jacobian(lin, x0, lin(x0)[0]), A, atol=1e-8)


def test_the_forward_jacobian_steps_away_from_refused_points():
    """Next to a boundary past which the engine refuses points (NaN rows: a finite-strain solve that
    fails), the refinement's Jacobian steps that coordinate the other way, in one more batch of only
    those coordinates, and matches the analytic derivative; a coordinate refused on both sides, or
    whose other side is past a bound, gets a zero column (held), never the refused stand-in's 1e9."""
    A = np.array([[1.0, -2.0, 0.5], [0.0, 3.0, 1.0], [2.0, 0.0, -1.0]])
    x0 = np.array([0.3, 0.6, 0.4])
    batches = []

    def refusing(X):        # r = A x + x0^2 e0; refused where x0 > 0.3 + FD/2 or |x2 - 0.4| > FD/2
        X = np.atleast_2d(X)
        batches.append(len(X))
        R = X @ A.T + np.column_stack([X[:, 0] ** 2, 0 * X[:, 0], 0 * X[:, 0]])
        out = (X[:, 0] > 0.3 + FD_STEP / 2) | (np.abs(X[:, 2] - 0.4) > FD_STEP / 2)
        R[out] = np.nan
        return R

    exact = A + np.array([[2 * x0[0], 0, 0], [0, 0, 0], [0, 0, 0]])
    J = forward_jacobian(refusing, x0, refusing(x0)[0])
    assert batches == [1, 3, 2]                # the base, the forward batch, the two refused stepped back
    np.testing.assert_allclose(J[:, :2], exact[:, :2], atol=5 * FD_STEP)   # column 0 stepped backward
    np.testing.assert_array_equal(J[:, 2], 0.0)                            # refused both ways: held
    at_edge = np.array([0.3, 1.0 - FD_STEP / 4, 0.4])      # steps inward at the bound; refused there
    edge = lambda X: np.where((np.atleast_2d(X)[:, 1] < 1.0 - FD_STEP / 2)[:, None], np.nan,
                              np.atleast_2d(X) @ A.T)
    Je = forward_jacobian(edge, at_edge, edge(at_edge)[0])
    np.testing.assert_array_equal(Je[:, 1], 0.0)           # the other side is past the bound: held
    np.testing.assert_allclose(Je[:, [0, 2]], A[:, [0, 2]], atol=1e-8)


def test_engine_jacobian_agrees_with_other_steps_and_the_forward_one(sweep):
    path, spec = sweep
    with h5py.File(path, "r") as f:
        p0 = _row(f["refined/joint"], list(spec.axes()), 0)
    sp = ParameterSpace.of_grid(spec.axes(), "joint", spec["trials"], p0)
    x = np.clip(sp.scaled(p0), 0.05, 0.95)
    J, change = jacobian(sp, spec, x, 1e-4 * sp.span(), check=True)
    J4 = jacobian(sp, spec, x, 4e-4 * sp.span())
    Jf = forward_jacobian(lambda X: residuals(sp, spec, X), x, residuals(sp, spec, x)[0], 1e-7)
    scale = np.abs(J).max()
    assert J.shape == (measured_vector(sp, spec).size, sp.size) and change < 1e-4
    assert np.abs(J - J4).max() < 1e-4 * scale
    assert np.abs(J - Jf).max() < 1e-3 * scale


# -- the residual vector -----------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["best", "refined"])
def test_residual_of_a_stored_fit_is_its_stored_marker_error(sweep, kind):
    """The grid's best points and the refined fits, per-trial offsets included: the residual at
    their parameters is the marker error the file holds, and its RMS the stored one."""
    path, spec = sweep
    names = list(spec.axes())
    with h5py.File(path, "r") as f:
        for target in TARGETS:
            g = f[f"{kind}/{target}"]
            p = _row(g, names, 0)
            sp = ParameterSpace.of_grid(spec.axes(), target, spec["trials"], p)
            ev = evaluate(sp, spec, sp.scaled(p))
            assert ev.ok[0]
            stored = _stored_vector(spec, target, g["marker_error_mm"][0])
            np.testing.assert_allclose(ev.residuals[0], stored, rtol=0, atol=1e-9)
            assert math.sqrt(np.mean(ev.residuals[0] ** 2)) == pytest.approx(float(g["rms_mm"][0]), abs=1e-9)
            if kind == "refined":      # what AIC is computed from: the same residuals, the same count
                from sweep.analyses.compare import fit_summary

                summ = fit_summary(path, target)
                assert summ["n"] == ev.residuals.shape[1] and summ["k"] == sp.size
                assert summ["sse"] == pytest.approx(float(np.sum(ev.residuals[0] ** 2)), abs=1e-9)
            if kind == "best":         # each trial's run is the grid point of its own offset (the
                # parameters pass through the transforms: equal to round-off)
                idx = np.atleast_1d(g["index"][0])
                for i, t in enumerate(spec["trials"] if target == "joint" else []):
                    c = [k for k, (tt, _) in enumerate(spec.scene.labels()) if tt == t]
                    np.testing.assert_allclose(ev.runs[0, i][:, c], f["sim/displacement_mm"][idx[i]][:, c],
                                               rtol=0, atol=1e-12)


def test_residual_order_and_data_override_on_a_video():
    """The worked lab example (two trials, 20 frames, 12 markers, some readings missing):
    trial by trial, then frame, marker, x/y, missing readings left out; ``data_mm`` replaces
    the measured values in that order."""
    from sweep.engine.spec import validate_spec

    spec = validate_spec({"scene": str(LAB / "my_experiment.toml"), "model": "three_element",
                          "form": "quasi_static", "time_integration": "exact", "trials": [1, 2],
                          "grid": {"E": [1.2e4], "nu": [0.35], "C_ela": [2e4], "C_vis": [4e5]},
                          "hypotheses": {"nx": 12, "ny": 5}, "refine": {"starts": 0}})
    p = {"E": 1.3e4, "nu": 0.34, "C_ela": 2.2e4, "C_vis": 3.9e5}
    sp = ParameterSpace.of_names(tuple(p), [1e3, 0.0, 1e3, 1e4], [1e5, 0.49, 1e6, 1e7], "ln", held={"offset_mm": 0.0})
    ev = evaluate(sp, spec, sp.scaled(p))
    meas = spec.scene.measured()
    by_hand = []
    for t in (1, 2):
        cols = [c for c, (tt, _) in enumerate(spec.scene.labels()) if tt == t]
        for k in range(meas.shape[0]):
            for c in cols:
                for a in (0, 1):
                    if np.isfinite(meas[k, c, a]):
                        by_hand.append(ev.displacement[0, k, c, a] - meas[k, c, a])
    np.testing.assert_array_equal(ev.residuals[0], by_hand)
    assert meas.shape[0] > 1 and len(by_hand) < meas.size and not np.isfinite(meas).all()   # some missing
    zero = residuals(sp, spec, sp.scaled(p), data_mm=np.zeros(len(by_hand)))[0]
    np.testing.assert_allclose(zero - measured_vector(sp, spec), ev.residuals[0], atol=1e-12)


def test_a_refused_point_has_no_residual(sweep):
    path, spec = sweep
    sp = ParameterSpace.of_names(("E", "nu"), [1e-3, 0.3], [1e5, 0.3], "ln",
                                 held={"offset_mm": 0.0})
    ev = evaluate(sp, spec, np.array([[math.log(1e4), 0.3], [math.log(1e4), 0.55]]))   # nu 0.55: refused
    assert ev.ok.tolist() == [True, False] and np.isnan(ev.residuals[1]).all() and ev.reason[1]


# -- per-trial offsets, the same convention in every caller -------------------------------------------
def test_per_trial_offsets_agree_between_refinement_sensitivity_and_counts(sweep):
    from sweep.analyses.compare import fit_summary
    from sweep.analyses.sensitivity import SweepFunction

    path, spec = sweep
    names = list(spec.axes())
    with h5py.File(path, "r") as f:
        p = _row(f["refined/joint"], names, 0)
    fitted = ParameterSpace.of_grid(spec.axes(), "joint", spec["trials"], p)
    held = ParameterSpace.of_grid(spec.axes(), "joint", spec["trials"], p, scale="log10", hold_offsets=True)
    r_fit = residuals(fitted, spec, fitted.scaled(p))[0]
    r_held = SweepFunction(spec, held).residuals(held.scaled(p)[None])[0]
    np.testing.assert_allclose(r_held, r_fit, rtol=0, atol=1e-12)
    for target in TARGETS:          # AIC's parameter count is the fitted space's size
        assert fit_summary(path, target)["k"] == ParameterSpace.of_grid(spec.axes(), target, spec["trials"]).size
    assert fit_summary(path, "joint")["k"] == len(swept_continuous(spec.axes())) - 1 + len(spec["trials"])


def test_timeseries_and_identifiability_transforms_are_the_objectives():
    from sweep.analyses import identifiability, timeseries

    for mod, log in ((timeseries, math.log), (identifiability, math.log10)):
        x = mod.scaled(mod.TRUTH)
        assert x[0] == log(mod.TRUTH["E"]) and x[1] == mod.TRUTH["nu"]
        back = mod.physical(x)
        assert all(back[k] == pytest.approx(mod.TRUTH[k], rel=1e-14) for k in mod.PARAMS)
    assert timeseries.POLISH_BOUNDS["E"] == (math.log(1e2), math.log(1e7))


# -- grid edges --------------------------------------------------------------------------------
def test_one_edge_test_in_log_for_moduli():
    axes = {"E": [6e3, 1.1e4, 2e4], "nu": [0.3, 0.4], "offset_mm": [-2.0, 0.0, 2.0], "nx": [12, 24],
            "floor": ["fixed", "sliding"]}
    tol = EDGE_REL * math.log(2e4 / 6e3)
    on = edges(axes, {"E": 6e3 * math.exp(0.5 * tol), "nu": 0.4, "offset_mm": [-2.0, 1.0], "nx": 12})
    assert on == [("E", "lower", pytest.approx(6e3 * math.exp(0.5 * tol))), ("nu", "upper", 0.4),
                  ("offset_mm", "lower", -2.0)]
    # 6.01 kPa: 0.07 % of the range above 6 kPa on a linear scale, 0.14 % of it in log (the scale the
    # refinement works in): not on the edge (grid_edges' former linear test called it one)
    assert math.log(6.01e3 / 6e3) > tol and 6.01e3 - 6e3 < EDGE_REL * (2e4 - 6e3)
    assert edges(axes, {"E": 6.01e3, "nu": 0.35, "offset_mm": 0.0}) == []


def test_the_stored_edge_flags_the_table_and_grid_edges_agree(sweep):
    from sweep.engine.fitting import fit_table, grid_edges

    path, spec = sweep
    table = fit_table(path)
    with h5py.File(path, "r") as f:
        for target in TARGETS:
            g = f[f"refined/{target}"]
            names = g["on_edge"].attrs["parameters"].split(",")
            flags = dict(zip(names, g["on_edge"][0]))
            got = grid_edges(path, target)
            assert {n for n, _, _ in got} == {n for n, v in flags.items() if v}
            for n, side, _ in got:
                assert flags[n] in ((-1 if side == "lower" else 1), 2)
                assert f"{n} at its {side} edge" in table


def test_per_trial_offsets_on_the_grid_are_each_trials_best_offset(sweep):
    """min_over_offsets, by brute force; the joint best grid point and the models' cross-validation
    both use it."""
    from sweep.analyses.models import cross_validation
    from sweep.engine.objective import min_over_offsets

    path, spec = sweep
    axes = spec.axes()
    pts = spec.points()
    with h5py.File(path, "r") as f:
        rms = {t: f[f"errors/trial_{t}/rms_mm"][:] for t in spec["trials"]}
        joint_idx = f["best/joint/index"][0]
    material = [n for n in axes if n != "offset_mm"]
    key = lambda i: tuple(pts[n][i] for n in material)
    brute = {}
    for t, m in rms.items():
        for i in range(m.size):
            k = key(i)
            if k not in brute.get(t, {}) or m[i] < m[brute[t][k]]:
                brute.setdefault(t, {})[k] = i
        value, index = min_over_offsets(m, axes)
        assert sorted(index.tolist()) == sorted(brute[t].values())
        np.testing.assert_array_equal(value, m[index])
    assert len({key(int(i)) for i in joint_idx}) == 1                  # one material ...
    assert [int(i) for i in joint_idx] == [brute[t][key(int(joint_idx[0]))] for t in spec["trials"]]
    cv = cross_validation(path)
    for src, dst in ((1, 2), (2, 1)):
        best_src = key(int(np.argmin(rms[src])))
        assert cv[f"{src}->{dst}"] == rms[dst][brute[dst][best_src]]
