"""Best fits from a finished grid, and their refinement by local optimisation.

Targets (see :func:`sweep.storage.targets_of`):

* ``trial_<t>``: markers of trial t, the point's own load offset;
* ``joint_same_offset``: both trials with one set of parameters and one offset;
* ``joint``: both trials with shared material parameters and hypotheses but a
  load offset per trial (each weight was put down by hand), the grid minimum over
  offsets taken per trial;
* ``paper_t1_m2-4``: trial 1, markers 2-4 only, the paper's own comparison
  (Section V-d), to set beside its reported errors.

The metric is the spec's ``metric``: RMS (over markers, x/y and states) or max of
the marker displacement error, in mm.
"""
from __future__ import annotations

import contextlib
import json
import numpy as np
import h5py

from kernels.finite_solve import NEWTON_TOL
from kernels.interrupt import stop_when
from .choices import ERROR_BUDGET_MM, TIME_BUDGET_MM
from .estimates import lattice_relative
from .fidelity import combine_trials, trial_counts
from .fidelity import summary as fidelity_summary, summary_line as fidelity_line
from .intervals import Z95, combination_text
from .evaluate import STATUS_OK, evaluate_points, rms_max
from .model import scene_model
from .objective import (EDGE_REL, FD_STEP, ParameterSpace, edges, evaluate, forward_jacobian,
                        min_over_offsets, target_columns, trial_columns)
from .objective import grid_metric as _read_metric
from .storage import seal, targets_of


def _joint_grid(f, spec, scene):
    """Joint target with per-trial offsets: (metric (n_groups,), index (n_groups, n_trials)), each
    trial at its own best grid offset (:func:`sweep.engine.objective.min_over_offsets`), combined
    weighted by each trial's readings (:func:`sweep.engine.fidelity.combine_trials`)."""
    per_trial, idx = [], []
    for t in spec["trials"]:
        m, i = min_over_offsets(_read_metric(f, spec, scene, f"trial_{t}"), spec.axes())
        per_trial.append(m)
        idx.append(i)
    joint = combine_trials(np.array(per_trial), trial_counts(f, spec, scene), spec["metric"])
    return np.where(np.isfinite(joint), joint, np.inf), np.array(idx).T


def _marker_error(f, index):
    return point_displacements(f, None, index) - f["markers/measured_mm"][:]


def point_displacements(f, spec, index) -> np.ndarray:
    """(n_states, n_markers, 2) mm of grid point ``index``: read from ``/sim``, or for an
    errors-only file (``store = "errors"``) recomputed by the engine. Recomputing is bit for
    bit what the sweep computed (every point gets the same operations in any batch);
    :func:`prefetch_displacements` does a file's points in one batch."""
    if "sim/displacement_mm" in f:
        return f["sim/displacement_mm"][index]
    cache = getattr(f, "_displacements", None)
    if cache is None or int(index) not in cache:
        prefetch_displacements(f, spec, [index])
    return f._displacements[int(index)]


def prefetch_displacements(f, spec, indices) -> None:
    """Recompute (once per open file) the displacements of the grid points ``indices`` of an
    errors-only file."""
    from .spec import restore_spec

    if "sim/displacement_mm" in f:
        return
    cache = getattr(f, "_displacements", None)
    if cache is None:
        cache = f._displacements = {}
    todo = sorted({int(i) for i in np.ravel(indices)} - set(cache))
    if not todo:
        return
    spec = spec if spec is not None else restore_spec(json.loads(f.attrs["spec_json"]))
    res = evaluate_points(spec.data, spec.points_at(np.array(todo)))
    forces = f._forces = getattr(f, "_forces", {})
    for k, (i, d) in enumerate(zip(todo, res["disp_mm"])):
        cache[i] = d
        if "force_N" in res:
            forces[i] = res["force_N"][k]


def point_forces(f, spec, index) -> np.ndarray:
    """(n_force_times, n_series) N of grid point ``index`` (a scene with measured forces): read
    from ``/sim/force_N``, or recomputed for an errors-only file as its displacements are."""
    if "sim/force_N" in f:
        return f["sim/force_N"][index]
    cache = getattr(f, "_forces", None)
    if cache is None or int(index) not in cache:
        if hasattr(f, "_displacements"):
            f._displacements.pop(int(index), None)
        prefetch_displacements(f, spec, [index])
    return f._forces[int(index)]


def force_metrics(spec, scene, target, err, force) -> dict:
    """A fit's misfit with its forces ([forces]): {'rms', 'max'} of the combined residual vector
    (markers in mm, forces times the weight: :func:`sweep.engine.objective.residual_vector`) and
    its parts {'marker_rms_mm', 'force_rms_N', 'chi2'}. ``err`` (n_states, n_obs, 2) marker
    errors, ``force`` (n_force_times, n_series) N the fit's forces (each record's trial's run)."""
    from .objective import n_marker_residuals, residual_vector

    R = residual_vector(spec, scene, target, err, force)
    n_m = n_marker_residuals(spec, scene, target)
    rm = R[:n_m]
    rF = R[n_m:] / scene.force_weight()              # N: the profiled force residuals, one more per load
    rms, mx = rms_max(R)
    return dict(rms=float(rms), max=float(mx), marker_rms_mm=float(rms_max(rm)[0]) if rm.size else np.nan,
                force_rms_N=float(np.sqrt(np.mean(rF ** 2))) if rF.size else np.nan,
                chi2=float(np.sum(R ** 2) / scene.marker_sigma_mm() ** 2))


def _both_metrics(err, cols_by_trial):
    """(rms, max) over the compared columns; err (n_states, n_markers, 2) or per-trial stack."""
    r = np.concatenate([err[t][:, c, :].ravel() for t, c in cols_by_trial.items()]) \
        if isinstance(err, dict) else np.concatenate([err[:, c, :].ravel() for c in cols_by_trial.values()])
    rms, mx = rms_max(r)
    return float(rms), float(mx)


def top_k(m, k: int) -> np.ndarray:
    """Indices of the k smallest values of ``m`` (n,), ties in index order: ``argsort(m,
    kind='stable')[:k]`` without sorting all n (a partition finds the k-th value first)."""
    m = np.asarray(m)
    if k >= m.size:
        return np.argsort(m, kind="stable")
    kth = np.partition(m, k - 1)[k - 1]
    cand = np.flatnonzero(m <= kth)
    return cand[np.argsort(m[cand], kind="stable")][:k]


def best_fits(path, spec):
    """Write the top-k grid points of every target into /best; return {target: rank-1 summary}."""
    scene = spec.scene
    k = spec["top_k"]
    out = {}
    with h5py.File(path, "r+") as f:
        names = [n for n in spec.axes()]
        def param(nm, rows):           # a parameter at grid rows, from the grid (never a whole column)
            v = spec.points_at(np.atleast_1d(np.asarray(rows, dtype=np.int64)))[nm]
            v = np.array([x.encode() for x in v], dtype="S64") if v.dtype == object else v
            return v if np.ndim(rows) else v[0]
        for target in targets_of(spec):
            g = f[f"best/{target}"]
            cols = target_columns(spec, scene, target)
            if target == "joint":
                m, idx = _joint_grid(f, spec, scene)
                top = top_k(m, k)
                top = top[np.isfinite(m[top])]
                rows = idx[top]
            else:
                m = _read_metric(f, spec, scene, target)
                top = top_k(m, k)
                top = top[np.isfinite(m[top])]
                rows = top
            prefetch_displacements(f, spec, rows)
            forced = scene.forces is not None and "force_N" in g
            for r, row in enumerate(rows):
                if target == "joint":
                    errs = {t: _marker_error(f, int(i)) for t, i in zip(spec["trials"], row)}
                    rms, mx = _both_metrics(errs, cols)
                    comb = np.full_like(errs[spec["trials"][0]], np.nan)
                    for t, i in zip(spec["trials"], row):
                        for c in trial_columns(scene, t):
                            comb[:, c] = errs[t][:, c]
                    g["marker_error_mm"][r] = comb
                    g["index"][r] = row
                    for nm in names:   # offsets per trial; everything else is shared
                        g[nm][r] = param(nm, row) if nm == "offset_mm" else param(nm, int(row[0]))
                    if forced:         # each record from its own trial's point
                        force = np.full(scene.measured_force().shape, np.nan)
                        for t, i in zip(spec["trials"], row):
                            js = [j for j, (tt, _) in enumerate(scene.force_series()) if tt == t]
                            force[:, js] = point_forces(f, spec, int(i))[:, js]
                        err = comb
                else:
                    err = _marker_error(f, int(row))
                    rms, mx = _both_metrics(err, cols)
                    g["marker_error_mm"][r] = err
                    g["index"][r] = row
                    for nm in names:
                        g[nm][r] = param(nm, int(row))
                    if forced:
                        force = point_forces(f, spec, int(row))
                if forced:             # the combined misfit the grid ranked by, and its parts
                    fm = force_metrics(spec, scene, target, err, force)
                    rms, mx = fm["rms"], fm["max"]
                    g["force_N"][r] = force
                    for nm in ("marker_rms_mm", "force_rms_N", "chi2"):
                        g[nm][r] = fm[nm]
                g["rms_mm"][r] = rms
                g["max_mm"][r] = mx
                g["on_edge"][r] = edge_vector(spec.axes(), _row_params(g, names, r))
            if len(rows):
                out[target] = dict(rms_mm=float(g["rms_mm"][0]), max_mm=float(g["max_mm"][0]),
                                   params=_row_params(g, names, 0))
        f.flush()
    return out


def _row_params(g, names, r):
    p = {}
    for nm in names:
        v = g[nm][r]
        p[nm] = v.decode() if isinstance(v, bytes) else (v.tolist() if np.ndim(v) else float(v))
    return p


def _decode(v):
    return v.decode() if isinstance(v, bytes) else v


#: the refinement's stated tolerance (scipy.optimize.least_squares, parameters scaled to [0, 1]
#: over the grid's range, log for moduli and viscosities): it stops when the cost changes by
#: less than ftol relative, the step by less than xtol (relative to |x| + xtol), or the
#: projected gradient's largest component falls below gtol. Its Jacobian: forward differences
#: of :data:`sweep.engine.objective.FD_STEP` (1e-6 of an axis' range)
REFINE_TOL = dict(ftol=1e-10, xtol=1e-8, gtol=1e-8)
#: least_squares' status codes, as the table states them
LSQ_STATUS = {-1: "failed (improper input)", 0: "stopped at the evaluation cap (not converged)",
              1: "converged (gradient, gtol)", 2: "converged (cost change, ftol)",
              3: "converged (step size, xtol)", 4: "converged (ftol and xtol)"}
#: a final projected gradient (scaled units) above which an xtol stop is reported as a kink
KINK_GRADIENT = 1e-4
#: the status stored when the optimiser's end was worse than its grid start (which is kept)
STATUS_KEPT_START = 5
#: the residual of a point the engine refuses (unstable, rejected), mm: a step to reject
REFUSED_RESIDUAL_MM = 1e3


def refine(path, spec, quiet=True, stop=None, pool=None):
    """Local optimisation from the best grid points of every target.

    Metric 'rms': bounded least squares on the target's residual vector
    (:func:`sweep.engine.objective.evaluate`; ``scipy.optimize.least_squares``, trust-region
    reflective) to :data:`REFINE_TOL`, with the forward-difference Jacobian of
    :func:`sweep.engine.objective.forward_jacobian`, its columns simulated as one batch of
    points (a column whose step the engine refuses is stepped the other way, in one more batch).
    Metric 'max' (not a sum of squares): bounded Powell. The coordinates are the
    target's :class:`~sweep.engine.objective.ParameterSpace` in the unit scale (the grid's
    swept continuous parameters, moduli and viscosities in log, one offset per trial for
    ``joint``), refined within the grid's range; categorical ones stay at the start point's. A
    refined fit is never worse than its grid start (the start is kept, with status
    :data:`STATUS_KEPT_START`). Stored per start: status, evaluations, Jacobians and the final
    projected gradient.

    ``pool``: where the starts run. None: one after the other in this process. Else a callable
    ``pool(fn, arglist, watch)`` that runs ``fn(*args, stop=..., note=...)`` for each entry on the run's
    workers and yields ``(position, result)`` as each ends (:class:`sweep.engine.runner.WorkerPool`;
    ``watch(n)`` is told the points its running tasks have simulated, for the progress display):
    every (target, start) is one task, since each is an independent optimisation of its own, and
    each target is written once its starts are all back. Each task computes what it would in
    this process, so the file is the same for any number of workers. A target the file already holds
    refined (its run was stopped after it, and resumed) is kept, not refined again.
    """
    from .progress import bar

    starts = spec["refine"]["starts"]
    out = {}
    with h5py.File(path, "r") as f:
        n_fits = {t: min(starts, int(np.sum(~np.isnan(f[f"best/{t}/rms_mm"][:])))) for t in targets_of(spec)}
    # a resumed run keeps the targets its stopped run refined (each is written whole, once its starts end)
    kept = {t: _already_refined(path, spec, t, n) for t, n in n_fits.items()}
    out.update({t: v for t, v in kept.items() if v is not None})
    todo = {t: n for t, n in n_fits.items() if kept[t] is None}
    total = sum(n_fits.values())
    shown = bar("refinement", total, "fits", quiet, initial=total - sum(todo.values()))
    try:
        if pool is None or sum(todo.values()) < 2:
            for target, n in todo.items():
                _refine_target(path, spec, target, n, stop, shown, out)
        else:
            _refine_pooled(path, spec, todo, pool, stop, shown, out)
    finally:
        shown.close()
    return {t: out[t] for t in n_fits if t in out}


def _already_refined(path, spec, target, n_fits) -> dict | None:
    """The summary of ``target``'s refined fits as this file holds them (as :func:`_write_refined` puts it
    into ``out``) where an earlier run of it wrote them all, from the grid points ``/best`` holds now (a
    run stopped in its refinement and resumed: the best fits are recomputed the same); else None."""
    if n_fits == 0:
        return None
    names = list(spec.axes())
    with h5py.File(path, "r") as f:
        g, b = f[f"refined/{target}"], f[f"best/{target}"]
        if not (np.isfinite(g["rms_mm"][:n_fits]).all() and (g["status"][:n_fits] != -2).all()
                and np.array_equal(g["start_index"][:n_fits], b["index"][:n_fits])):
            return None
        score = g["rms_mm" if spec["metric"] == "rms" else "max_mm"][:n_fits]
        r = int(np.argmin(score))
        return dict(rms_mm=float(g["rms_mm"][r]), max_mm=float(g["max_mm"][r]), status=int(g["status"][r]),
                    params=_row_params(g, names, r))


def _start_points(path, spec, target, n_fits):
    """The ``n_fits`` best grid points of ``target``: ([physical values by name], their grid indices)."""
    names = list(spec.axes())
    with h5py.File(path, "r") as f:
        g = f[f"best/{target}"]
        return [_row_params(g, names, r) for r in range(n_fits)], g["index"][:n_fits]


def _refine_target(path, spec, target, n_fits, stop, shown, out) -> None:
    """:func:`refine` of one target in this process: its ``n_fits`` best grid points refined, written, and
    its best refined fit put into ``out``; ``shown``: the refinement's progress bar."""
    rows, start_idx = _start_points(path, spec, target, n_fits)
    results = []
    for r, p0 in enumerate(rows):
        shown.set_postfix_str(f"{target} from grid fit {r + 1}", refresh=True)
        results.append(_refine_start(spec, target, p0, stop,
                                     lambda n: shown.set_postfix_str(f"{target} from grid fit {r + 1}, "
                                                                     f"{n} points simulated")) | dict(start=start_idx[r]))
        shown.update(1)
    _write_refined(path, spec, target, results, out)


def _refine_pooled(path, spec, n_fits, pool, stop, shown, out) -> None:
    """:func:`refine` with every (target, start) a task of ``pool``; a target is written when its last start
    ends. A stop (Ctrl-C) reaches the tasks through the pool; a task stopped returns None."""
    tasks, starts = [], {}
    for target, n in n_fits.items():
        rows, starts[target] = _start_points(path, spec, target, n)
        tasks += [(target, r, p0) for r, p0 in enumerate(rows)]
    results = {t: [None] * n for t, n in n_fits.items()}
    left = dict(n_fits)
    running = [len(tasks)]

    def watch(n):                   # (from the pool's thread) what the running starts have simulated
        shown.set_postfix_str(f"{running[0]} start{'s' * (running[0] != 1)} running, {n} points simulated",
                              refresh=True)

    watch(0)
    for i, res in pool(_refine_start, [(spec, t, p0) for t, _, p0 in tasks], watch):
        if res is None or (stop is not None and stop.requested):
            raise KeyboardInterrupt
        target, r, _ = tasks[i]
        results[target][r] = res | dict(start=starts[target][r])
        running[0] -= 1
        shown.update(1)
        left[target] -= 1
        if left[target] == 0:
            _write_refined(path, spec, target, results[target], out)


def _write_refined(path, spec, target, results, out) -> None:
    """One target's refined starts (in start order) into ``/refined/<target>``, its best into ``out``."""
    axes = spec.axes()
    names = list(axes)
    multi = target == "joint"
    with h5py.File(path, "r+") as f:
        g = f[f"refined/{target}"]
        for r, res in enumerate(results):
            g["rms_mm"][r] = res["rms"]
            g["max_mm"][r] = res["mx"]
            g["nfev"][r] = res["nfev"]
            g["njev"][r] = res["njev"]
            g["status"][r] = res["status"]
            g["optimality"][r] = res["grad"]
            if "refused" in g:           # (files written before 2026-12-25 have no such dataset)
                g["refused"][r] = res["refused"]
            g["start_index"][r] = res["start"]
            g["marker_error_mm"][r] = res["err"]
            g["displacement_mm"][r] = res["disp"]
            if "force" in res and "force_N" in g:
                g["force_N"][r] = res["force"]
                for nm in ("marker_rms_mm", "force_rms_N", "chi2"):
                    g[nm][r] = res[nm]
            for n in names:
                v = res["pts"][n]
                if multi and n == "offset_mm":
                    g[n][r] = v
                else:
                    g[n][r] = v[0].encode() if isinstance(v[0], str) else v[0]
            g["on_edge"][r] = edge_vector(axes, _row_params(g, names, r))
        f.flush()
    if results:
        best = min(results, key=lambda d: d["rms"] if spec["metric"] == "rms" else d["mx"])
        out[target] = dict(rms_mm=best["rms"], max_mm=best["mx"], status=best["status"],
                           params={n: (_decode(best["pts"][n][0]) if not (multi and n == "offset_mm")
                                       else best["pts"][n].tolist()) for n in names})


def _stoppable(stop):
    """The context in which a stop (``stop.requested``) ends a simulation at its next time step
    (:mod:`kernels.interrupt`), not after the batch of evaluations it belongs to."""
    return contextlib.nullcontext() if stop is None else stop_when(lambda: stop.requested)


def _refine_start(spec, target, p0, stop, note=None) -> dict:
    """One refinement of ``target`` from the grid point ``p0`` (physical values by name);
    ``note(n)``: told the number of evaluations so far (the progress display). A stop raises
    KeyboardInterrupt at the next evaluation or time step."""
    with _stoppable(stop):
        return _refine_from(spec, target, p0, stop, note)


def _refine_from(spec, target, p0, stop, note) -> dict:
    maxfev = spec["refine"]["maxfev"]
    space = ParameterSpace.of_grid(spec.axes(), target, spec["trials"], start=p0)
    x0 = space.scaled(p0)

    count = [0]
    refused = [0]           # simulated points the engine refused (no solution there, or rejected)

    def simulate_rows(X):
        if stop is not None and stop.requested:      # Ctrl-C: stop at this evaluation
            raise KeyboardInterrupt
        count[0] += len(np.atleast_2d(X))
        if note is not None:
            note(count[0])
        ev = evaluate(space, spec, X)
        refused[0] += int(np.count_nonzero(~ev.ok))
        return ev

    def filled(R):            # a point the engine refuses (unstable, rejected) is a step to reject
        return np.where(np.isfinite(R).all(axis=-1, keepdims=True), R, REFUSED_RESIDUAL_MM)

    cache = {}

    def residual(x):
        key = np.asarray(x, dtype=float).tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = filled(simulate_rows(x).residuals[0])
        return cache[key]

    def jacobian(x):
        # refused rows stay NaN here: forward_jacobian steps those coordinates the other way
        return forward_jacobian(lambda X: simulate_rows(X).residuals, x, residual(x), FD_STEP)

    def score(vec):
        if not np.all(np.isfinite(vec)):
            return np.inf
        return float(np.sqrt(np.mean(vec ** 2))) if spec["metric"] == "rms" else float(np.abs(vec).max())

    from scipy.optimize import least_squares, minimize    # only a refining run pays its import

    start_vec = simulate_rows(x0).residuals[0]
    nfev = njev = 0
    grad, status = np.nan, STATUS_KEPT_START
    x = x0
    if len(x0) and maxfev > 0 and np.all(np.isfinite(start_vec)):
        if spec["metric"] == "rms":
            sol = least_squares(residual, x0, jac=jacobian, bounds=(0.0, 1.0), method="trf",
                                max_nfev=maxfev, **REFINE_TOL)
            nfev, njev, status = int(sol.nfev), int(sol.njev or 0), int(sol.status)
            grad = float(sol.optimality)       # inf-norm of the projected gradient (scaled)
            xs = sol.x
        else:
            def max_error(z):
                m = score(simulate_rows(z).residuals[0])
                return m if np.isfinite(m) else 1e6

            sol = minimize(max_error, x0, method="Powell", bounds=[(0, 1)] * len(x0),
                           options=dict(maxfev=maxfev, xtol=1e-4, ftol=1e-6))
            nfev, status = int(sol.nfev), (0 if sol.nfev >= maxfev else 2)
            xs = sol.x
        if score(simulate_rows(xs).residuals[0]) <= score(start_vec):
            x = xs
        else:          # the optimiser ended above its start: keep the grid point
            status = STATUS_KEPT_START
    ev = simulate_rows(x)
    pts, _ = space.points(x)
    disp = ev.displacement[0]          # each trial's columns from its own offset's run ('joint')
    err = disp - spec.scene.measured()
    rms, mx = _both_metrics(err, target_columns(spec, spec.scene, target))
    out = dict(pts=pts, rms=rms, mx=mx, nfev=nfev, njev=njev, status=status, grad=grad, err=err, disp=disp,
               refused=refused[0])
    if ev.force is not None:       # the combined misfit it minimised, and its parts
        fm = force_metrics(spec, spec.scene, target, err, ev.force[0])
        out.update(rms=fm["rms"], mx=fm["max"], force=ev.force[0],
                   **{k: fm[k] for k in ("marker_rms_mm", "force_rms_N", "chi2")})
    return out


#: the datasets of a fit's ``interval`` group (:func:`fit_intervals`) and what each holds
INTERVAL_MEANING = dict(
    parameters="the fitted parameters (per-trial offsets of target 'joint' each 'offset_mm', trial order)",
    log="1: the interval is multiplicative (value x/ exp(1.96 se), se in ln units); 0: value +/- 1.96 se",
    value="the fit (Pa, Pa s, mm as the grid's axes)",
    se="standard error in the fit's coordinates (ln units for log parameters), widened by scatter_factor "
       "where it exceeds 1; inf: not identified",
    lower95="the 95 % interval's lower end (physical units); NaN: not identified",
    upper95="the 95 % interval's upper end (physical units); NaN: not identified",
    identified="1: the data fix this parameter (its axis lies in the span of the Jacobian's determined "
               "singular vectors); 0: they do not, and no interval exists",
    correlation="correlation matrix of the fitted coordinates (NaN rows: not identified)",
    singular_values="singular values of the residual Jacobian in coordinates scaled to the grid's ranges (mm)",
    fixed_combinations="rows: combinations sum_i c_i x_i of unidentified parameters that the data fix (x the fit "
                       "coordinates, ln for log parameters; largest |c_i| = 1)",
    fixed_se="the standard error of each fixed combination (widened as se)",
    scatter_factor="sqrt(RSS / its expectation under the reading-error model): above 1, the residuals exceed "
                   "what the reading errors explain (the model misses the data) and the intervals are widened by it; "
                   "NaN: no reading left over beyond the parameters",
    rank="the Jacobian's numerical rank",
    step_agreement="relative change of the range-scaled Jacobian between difference steps h and h/2 (spectral "
                   "norm): singular values below it count as 0",
    n_residuals="the compared readings",
    row="the fit's row in its group",
    reason="'' or why no interval was computed",
)


def fit_intervals(path, spec, stop=None, quiet=True) -> dict:
    """Write the 95 % intervals and correlations of every target's reported fits (its best grid
    point, row 0 of ``/best/<target>``, and its best refined fit) into an ``interval`` group
    beside them (:data:`INTERVAL_MEANING`); return {target: {'grid' | 'refined': FitInterval}}.

    Each is :func:`sweep.engine.intervals.fit_interval` at the fit, in the target's
    :class:`~sweep.engine.objective.ParameterSpace` (the grid's swept continuous parameters,
    per-trial offsets for ``joint``). Metric 'max' is not a least-squares fit: no interval,
    with the reason stored. Rerunning replaces the groups (a resumed finalisation)."""
    from .progress import bar

    out = {}
    with h5py.File(path, "r") as f:
        total = sum(np.isfinite(f[f"{k}/{t}/rms_mm"][:]).any() for t in targets_of(spec) for k in ("best", "refined"))
    with bar("intervals", int(total), "fits", quiet) as shown:
        for target in targets_of(spec):
            _target_intervals(path, spec, target, stop, shown, out)
    return out


def _target_intervals(path, spec, target, stop, shown, out) -> None:
    """:func:`fit_intervals` of one target's grid and refined fits (``shown``: the progress bar)."""
    from .intervals import FitInterval, fit_interval

    axes = spec.axes()
    names = list(axes)
    todo = []
    with h5py.File(path, "r") as f:
        for kind in ("grid", "refined"):
            g = f[f"best/{target}"] if kind == "grid" else f[f"refined/{target}"]
            rms = g["rms_mm"][:]
            if not np.isfinite(rms).any():
                continue
            r = 0 if kind == "grid" else int(np.nanargmin(rms))
            todo.append((kind, r, _row_params(g, names, r)))
    res = {}
    for kind, r, p in todo:
        if stop is not None and stop.requested:
            raise KeyboardInterrupt
        space = ParameterSpace.of_grid(axes, target, spec["trials"], start=p, scale="ln")
        if spec["metric"] != "rms":
            fi = FitInterval(tuple(space.names), tuple(space.log), np.full(space.size, np.nan),
                             reason="metric 'max' is not a least-squares fit: no Gauss-Newton interval")
        else:
            try:
                with _stoppable(stop):
                    fi = fit_interval(space, spec, p)
            except Exception as exc:      # noqa: BLE001 - an interval that fails must not keep the file unsealed
                fi = FitInterval(tuple(space.names), tuple(space.log), np.full(space.size, np.nan),
                                 reason=f"not computed: {type(exc).__name__}: {str(exc).splitlines()[0][:160]}")
        res[kind] = (r, fi)
        shown.set_postfix_str(f"{target} {kind}", refresh=False)
        shown.update(1)
    with h5py.File(path, "r+") as f:
        for kind, (r, fi) in res.items():
            g = f[f"best/{target}"] if kind == "grid" else f[f"refined/{target}"]
            _write_interval(g, r, fi)
        f.flush()
    out[target] = {k: fi for k, (_, fi) in res.items()}


def _write_interval(g, row: int, fi) -> None:
    if "interval" in g:
        del g["interval"]
    gi = g.create_group("interval")
    vals = dict(parameters=np.array([n.encode() for n in fi.names], dtype="S64"),
                log=np.array(fi.log, dtype=np.int8), value=np.asarray(fi.value, dtype=np.float64),
                se=fi.se, lower95=fi.lower, upper95=fi.upper, identified=np.asarray(fi.identified, dtype=np.int8),
                correlation=fi.correlation, singular_values=fi.singular_values,
                fixed_combinations=np.array(fi.fixed_combinations, dtype=np.float64).reshape(
                    len(fi.fixed_combinations), len(fi.names)),
                fixed_se=np.asarray(fi.fixed_se, dtype=np.float64).reshape(-1),
                scatter_factor=np.float64(fi.scatter_factor), rank=np.int64(fi.rank),
                step_agreement=np.float64(fi.step_agreement), n_residuals=np.int64(fi.n_residuals),
                row=np.int64(row), reason=np.bytes_(fi.reason.encode()[:240]))
    for k, v in vals.items():
        gi.create_dataset(k, data=v, track_times=False).attrs["meaning"] = INTERVAL_MEANING[k]


def read_interval(g) -> dict | None:
    """A fit group's stored ``interval`` as plain values, or None (files from before intervals)."""
    if "interval" not in g:
        return None
    gi = g["interval"]
    d = {k: gi[k][()] for k in gi}
    d["parameters"] = [v.decode(errors="replace") for v in d["parameters"]]
    d["reason"] = d["reason"].decode(errors="replace") if isinstance(d["reason"], bytes) else str(d["reason"])
    return d


def finalize(path, spec, quiet=False, do_refine=True, stop=None, pool=None) -> dict:
    """Best fits, refinement, their intervals, then the seal (fits' digest, ``complete``).
    ``stop``: an object whose ``requested`` turns true on Ctrl-C; the refinement stops at its
    next evaluation with KeyboardInterrupt (the file stays resumable: this phase runs again, for the
    targets not yet refined).
    ``pool``: the workers the refinement's starts run on (:func:`refine`; None: this process)."""
    best = best_fits(path, spec)
    refined = refine(path, spec, quiet=quiet, stop=stop, pool=pool) \
        if do_refine and spec["refine"]["starts"] > 0 else {}
    if stop is not None and stop.requested:
        raise KeyboardInterrupt
    intervals = fit_intervals(path, spec, stop=stop, quiet=quiet)
    with h5py.File(path, "r+") as f:
        seal(f)
    return dict(best=best, refined=refined, intervals=intervals)


def _show(name, v, unit):
    """A parameter value with its unit: moduli in kPa, viscosities in Pa s, lengths in mm."""
    if name == "E":
        return f"E={v / 1e3:.4g} kPa"
    return f"{name}={v:.4g}" + (f" {unit}" if unit else "")


#: the material parameters' units (a scene's hypotheses carry their own)
MATERIAL_UNITS = dict(E="Pa", nu="", C="Pa s", C_ela="Pa s", C_vis="Pa s", offset_mm="mm")


def parameter_words(name, v, unit="") -> str:
    """'E = 10.35 kPa', 'offset_mm = [-1.4, 2.13] mm', 'floor = sliding': a fitted value as a
    reader takes it, 4 significant digits, with its unit (E in kPa)."""
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, str):
        return f"{name} = {v}"
    if np.ndim(v):
        return f"{name} = [{', '.join(f'{float(x):.3g}' for x in np.ravel(v))}]" + (f" {unit}" if unit else "")
    return _show(name, float(v), unit).replace("=", " = ", 1)


def edge_vector(axes: dict, params: dict) -> np.ndarray:
    """(n_params,) int8 in ``axes`` order: -1 / +1 where ``params`` sit on a lower / upper grid edge
    (:func:`sweep.engine.objective.edges`), 2 where per-trial offsets sit on both."""
    sides = {}
    for n, side, _ in edges(axes, params):
        sides.setdefault(n, set()).add(side)
    code = {frozenset({"lower"}): -1, frozenset({"upper"}): 1, frozenset({"lower", "upper"}): 2}
    return np.array([code[frozenset(sides[n])] if n in sides else 0 for n in axes], dtype=np.int8)


def fit_method_errors(f, spec_raw: dict, g, r: int, kind: str) -> tuple:
    """(mesh, time): the engine's estimated marker error (mm) of the mesh and of the time
    integration at row ``r`` of a best (``kind`` 'grid') or refined fit group ``g``. NaN: not
    estimated (a mesh used as given, ``time_error_mm = false``); time 0: exact in time.

    A grid fit is a grid point, so its estimates are the stored per-point ones
    (``/points/mesh_error_mm``, ``time_error_mm``; the joint fit: the worse of its per-trial
    points). A refined fit is the same estimate at its own parameters: the sweep's relative
    errors (``mesh_estimate``, ``time_estimate``) times the fit's largest compared marker
    displacement, as :func:`sweep.engine.evaluate.evaluate_points` does for every point."""
    if kind == "grid":
        idx = np.unique(np.atleast_1d(g["index"][r]))
        return (float(np.max(f["points/mesh_error_mm"][idx])), float(np.max(f["points/time_error_mm"][idx])))
    labels = [tuple(x) for x in f["markers/labels"][:]]
    compared = np.array([t in spec_raw["trials"] and m in spec_raw["markers"] for t, m in labels])
    d = g["displacement_mm"][r][:, compared, :]
    amp = float(np.nanmax(np.abs(d))) if np.isfinite(d).any() else np.nan
    def at_fit(est):          # the estimate's relative error at the fit's own parameters
        axes = est.get("lattice", {}).get("axes", {})
        pars = {k: np.atleast_1d(np.asarray(g[k][r], dtype=np.float64)) for k in axes if k in g}
        if "offset_mm" in pars and pars["offset_mm"].size > 1:       # per-trial offsets: the worst
            m = pars["offset_mm"].size
            pars = {k: (v if k == "offset_mm" else np.repeat(v[:1], m)) for k, v in pars.items()}
            return float(np.max(lattice_relative(est, pars, m)))
        return float(lattice_relative(est, {k: v[:1] for k, v in pars.items()}, 1)[0])

    mest = spec_raw.get("mesh_estimate")
    mesh = at_fit(mest) * amp if mest else np.nan
    start = np.unique(np.atleast_1d(g["start_index"][r]))
    t_start = f["points/time_error_mm"][start[start >= 0]]
    test = spec_raw.get("time_estimate")
    if t_start.size and np.all(t_start == 0):          # its start was exact in time, and so is it
        time = 0.0
    elif test is None:
        time = np.nan
    else:
        time = at_fit(test) * amp
    return mesh, time


def mesh_budget(spec_raw: dict) -> float:
    """The mesh's marker error budget (mm) a stored spec was planned for (files from before the
    budgets followed the data: the fixed 0.1 mm of then)."""
    return spec_raw.get("mesh_budget_mm", ERROR_BUDGET_MM)


def time_budget(spec_raw: dict) -> float:
    """The time integration's marker error budget (mm) of a stored spec (see :func:`mesh_budget`)."""
    if spec_raw.get("time_budget_mm") is not None:
        return spec_raw["time_budget_mm"]
    v = spec_raw.get("time_error_mm")
    return v if isinstance(v, (int, float)) and not isinstance(v, bool) else TIME_BUDGET_MM


def _estimate(v, budget) -> str:
    """A method-error estimate for the table: '-' not estimated, '!' above its budget."""
    if not np.isfinite(v):
        return "-"
    return (f"{v:.3f}" if v >= 1e-3 or v == 0 else f"{v:.0e}") + ("!" if v > budget else "")


def over_budget_counts(f, spec_raw: dict, slab: int = 1 << 20) -> dict:
    """Over the ok points on the budget mesh (every ok point but those a multi-fidelity grid left
    on its coarser mesh, :mod:`sweep.engine.fidelity`): {'mesh': (n above the mesh budget, largest
    estimate, n estimated, budget), 'time': (...), 'n_ok': n}, read in slabs of ``slab`` rows
    (bounded memory on any grid)."""
    budget = {"mesh": mesh_budget(spec_raw), "time": time_budget(spec_raw)}
    out = {k: [0, -np.inf, 0] for k in budget}        # n above, largest, n estimated
    n_ok = 0
    n = f["points/status"].shape[0]
    for a in range(0, n, slab):
        ok = f["points/status"][a:a + slab] == STATUS_OK
        if "points/budget_mesh" in f:
            ok &= f["points/budget_mesh"][a:a + slab] == 1
        n_ok += int(ok.sum())
        for k in budget:
            v = f[f"points/{k}_error_mm"][a:a + slab][ok]
            v = v[np.isfinite(v)]
            if v.size:
                out[k][0] += int(np.sum(v > budget[k]))
                out[k][1] = max(out[k][1], float(v.max()))
                out[k][2] += v.size
    return dict({k: (v[0], v[1] if v[2] else np.nan, v[2], budget[k]) for k, v in out.items()}, n_ok=n_ok)


def fit_table(path) -> str:
    """The best fits of a result file as a text table (units, grid-edge flags, per-frame error),
    beside published errors where the scene has them. A file that cannot be read (a missing or
    garbled part): one :class:`~sweep.engine.storage.ResultFileError` naming it, no traceback."""
    from .storage import ResultFileError, read_guard

    with read_guard(path, ResultFileError, "its best fits, markers or stored spec"):
        return _fit_table(path)


def _fit_table(path) -> str:
    lines = []
    with h5py.File(path, "r") as f:
        labels = [tuple(x) for x in f["markers/labels"][:]]
        axes = json.loads(f.attrs["spec_json"])["grid_values"]
        scene_units = {h.name: h.unit for h in scene_model(json.loads(f.attrs["spec_json"])["scene_source"]).hypotheses}
        units = dict(scene_units, **MATERIAL_UNITS)
        pnames = list(axes)
        spec_raw = json.loads(f.attrs["spec_json"])
        tbudget, mbudget = time_budget(spec_raw), mesh_budget(spec_raw)
        forced = "forces" in f
        lines.append(f"{'target':<20} {'kind':<8} {'misfit' if forced else 'RMS mm':>7} {'max':>7} "
                     f"{'mesh mm':>8} {'time mm':>8}  parameters" if forced else
                     f"{'target':<20} {'kind':<8} {'RMS mm':>7} {'max mm':>7} {'mesh mm':>8} {'time mm':>8}  "
                     "parameters")
        flagged, refinements, force_rows = [], [], []
        for target in f["best"]:
            for kind in ("grid", "refined"):
                g = f[f"best/{target}"] if kind == "grid" else f[f"refined/{target}"]
                if not np.isfinite(g["rms_mm"][:]).any():
                    continue
                r = int(np.nanargmin(g["rms_mm"][:])) if kind == "refined" else 0
                ps, vals = [], {}
                for n in pnames:
                    v = g[n][r]
                    if isinstance(v, bytes):
                        ps.append(f"{n}={v.decode()}")
                        vals[n] = v.decode()
                    elif np.ndim(v):
                        ps.append(f"{n}=[{', '.join(f'{x:.2f}' for x in v)}] {units.get(n, '')}".rstrip())
                        vals[n] = v
                    else:
                        ps.append(_show(n, float(v), units.get(n, "")))
                        vals[n] = float(v)
                on_edge = sorted({(n, side) for n, side, _ in edges(axes, vals)})
                mark = " *" if on_edge else ""
                em, et = fit_method_errors(f, spec_raw, g, r, kind)
                lines.append(f"{target:<20} {kind:<8} {g['rms_mm'][r]:7.3f} {g['max_mm'][r]:7.3f} "
                             f"{_estimate(em, mbudget):>8} {_estimate(et, tbudget):>8}  "
                             + ", ".join(ps) + mark)
                if on_edge:
                    flagged.append((target, kind, on_edge))
                if forced and "chi2" in g:
                    n_read = _n_readings(spec_raw, target)
                    force_rows.append((target, kind, float(g["marker_rms_mm"][r]), float(g["force_rms_N"][r]),
                                       float(g["chi2"][r]), n_read))
                if kind == "refined" and "status" in g:
                    refinements.append((target, int(g["status"][r]), int(g["nfev"][r]), int(g["njev"][r]),
                                        float(g["optimality"][r]), int(g["refused"][r]) if "refused" in g else 0))
        if forced:
            lines += _force_lines(f, force_rows)
        lines += _interval_lines(f, spec_raw, units)
        c = over_budget_counts(f, spec_raw)
        lines.append(f"mesh, time: the estimated marker error of the mesh and of the RK4 step at each fit (0: exact "
                     f"in time; -: not estimated; !: above its budget, mesh {mbudget:g} mm, time "
                     f"{tbudget:g} mm)")
        fid = fidelity_summary(f)
        where = "ok points" if fid is None else "ok points on the budget mesh"
        for k, what in (("mesh", "mesh"), ("time", "time integration")):
            n_above, largest, n_est, b = c[k]
            if n_est:
                planned = (spec_raw.get("mesh_estimate") or {}).get("error_mm") if k == "mesh" else None
                # the plan's figure is the worst case over its check lattice, between and beyond the
                # grid's points: it may exceed the budget where no point does ("no level met the
                # budget (0.108 mm)" at planning, "largest 0.099" here): both are said
                lattice = (f" (the plan's worst case over its check lattice, {planned:.3g} mm, is above it: "
                           "the plan found no level within the budget there)"
                           if planned is not None and np.isfinite(planned) and planned > b else "")
                lines.append(f"  {what}: estimated on {n_est} of {c['n_ok']} {where}, largest {largest:.2g} mm; "
                             + (f"{n_above} above the {b:g} mm budget (their fits and sensitivities carry that "
                                "error)" if n_above else f"none above the {b:g} mm budget") + lattice)
            else:
                lines.append(f"  {what}: not estimated for this sweep (see its {k if k == 'mesh' else 'dt'}_reason)")
        if fid is not None:
            lines.append(f"  {fidelity_line(fid)}")
        if refinements:
            metric = spec_raw["metric"]
            lines.append("refinement (" + ("least squares, ftol {ftol:g}, xtol {xtol:g}, gtol {gtol:g}"
                                           .format(**REFINE_TOL) if metric == "rms" else "Powell, metric max")
                         + "; parameters scaled to [0, 1] over the grid):")
            for target, st, nfev, njev, opt, n_refused in refinements:
                what = LSQ_STATUS.get(st, "not refined") if st != STATUS_KEPT_START else \
                    "the optimiser ended above its grid start, which is kept"
                if metric != "rms" and st in (0, 2):
                    what = "stopped at the evaluation cap" if st == 0 else "converged (Powell xtol 1e-4)"
                elif st == 3 and opt > KINK_GRADIENT and n_refused:
                    what = ("stopped: the step shrank below xtol next to points the engine refuses (no "
                            "solution there: a finite-strain collapse, a marker outside the object), so the fit "
                            "sits at the edge of the region that has a solution, not at a smooth optimum")
                elif st == 3 and opt > KINK_GRADIENT:
                    what = ("stopped: the step shrank below xtol while the gradient is not small, a kink of "
                            "the misfit (a marker crossing a triangle edge, or an RK4 step jumping a "
                            "half-octave), not a smooth optimum")
                lines.append(f"  {target:<20} {what}; {nfev} evaluations"
                             + (f" + {njev} Jacobians, final |projected gradient| {opt:.2g}" if njev else "")
                             + (f"; {n_refused} of its simulated points refused" if n_refused else ""))
        if flagged:
            lines.append("* on a grid edge (the fit may be limited by the grid, not the data; widen that axis):")
            for target, kind, sides in flagged:
                d = read_interval(f[f"best/{target}"] if kind == "grid" else f[f"refined/{target}"])
                unident = {n for n, ok in zip(d["parameters"], d["identified"]) if not ok} \
                    if d is not None and not d["reason"] else set()
                lines.append(f"  {target} {kind}: " + ", ".join(
                    f"{n} at its {side} edge "
                    + _show(n, float(min(axes[n]) if side == 'lower' else max(axes[n])), units.get(n, "")).split(
                        "=", 1)[1]
                    + (" (not identified by the data: a wider axis will not pin it)" if n in unident else
                       f" (extend it {'below' if side == 'lower' else 'above'})") for n, side in sides))
        scene = scene_model(spec_raw["scene_source"])
        lines += _per_frame_lines(f, spec_raw, scene)
        pub = scene.scene.published
        if pub is not None and pub["target"] in f["best"]:
            rep, tr, ms = pub["errors"], pub["trial"], pub["markers"]
            lines.append("")
            lines.append(f"trial {tr}, markers {', '.join(map(str, ms))}: |error| x / y (mm), published "
                         "simulation vs this engine")
            lines.append(f"{'marker':<7} {'published':>13} {'grid best':>13} {'refined best':>13}")
            gb, gr = f[f"best/{pub['target']}"], f[f"refined/{pub['target']}"]
            rr = int(np.nanargmin(gr["rms_mm"][:])) if np.isfinite(gr["rms_mm"][:]).any() else None
            for m in ms:
                c = labels.index((tr, m))
                eb = np.abs(gb["marker_error_mm"][0][0, c])
                s = f"#{m:<6} {rep[(tr, m)][0]:6.1f}/{rep[(tr, m)][1]:<6.1f} {eb[0]:6.2f}/{eb[1]:<6.2f}"
                if rr is not None:
                    er = np.abs(gr["marker_error_mm"][rr][0, c])
                    s += f" {er[0]:6.2f}/{er[1]:<6.2f}"
                lines.append(s)
            paper_rms = np.sqrt(np.mean(np.square([rep[(tr, m)] for m in ms])))
            lines.append(f"RMS     {paper_rms:13.2f} {gb['rms_mm'][0]:13.2f}"
                         + (f" {gr['rms_mm'][rr]:13.2f}" if rr is not None else ""))
    return "\n".join(lines)


def interval_labels(names, trials) -> list:
    """The stored interval parameters with per-trial offsets told apart: ``offset_mm_<trial>``
    where ``offset_mm`` appears once per trial (target ``joint``), as :func:`sweep.api.best_fits`
    names them."""
    if list(names).count("offset_mm") == len(trials) > 1:
        it = iter(trials)
        return [f"offset_mm_{next(it)}" if n == "offset_mm" else n for n in names]
    return list(names)


def _axis_name(n) -> str:
    return "offset_mm" if n.startswith("offset_mm_") else n


def _interval_text(n, i, d, lg, unit, axes) -> str:
    """One identified parameter's interval: 'E 9.8 [9.1, 10.6] kPa'; a 95 % interval wider than
    the grid's range of that axis: 'nu 0.21 [wider than the grid]'."""
    lo, hi, v = d["lower95"][i], d["upper95"][i], d["value"][i]
    u = "kPa" if n == "E" else unit
    show = (lambda x: f"{x / 1e3:.3g}") if n == "E" else (lambda x: f"{x:.3g}")
    a = axes.get(_axis_name(n))
    if a is not None and len(a) > 1:
        glo, ghi = float(min(a)), float(max(a))
        with np.errstate(over="ignore", divide="ignore"):     # a lower bound next to 0: 'wider' all the same
            wide = (np.log(hi / lo) > np.log(ghi / glo)) if lg and glo > 0 and lo > 0 else (hi - lo > ghi - glo)
        if wide:
            return f"{n} {show(v)}{' ' + u if u else ''} [wider than the grid]"
    return f"{n} {show(v)} [{show(lo)}, {show(hi)}]" + (f" {u}" if u else "")


def _interval_lines(f, spec_raw, units) -> list:
    """The 95 % intervals of every fit that has them (:func:`fit_intervals`), one line a fit
    (and one naming its strong correlations)."""
    rows, reasons = [], set()
    axes = spec_raw["grid_values"]
    for target in f["best"]:
        for kind in ("grid", "refined"):
            g = f[f"best/{target}"] if kind == "grid" else f[f"refined/{target}"]
            d = read_interval(g)
            if d is None:
                continue
            names, log = interval_labels(d["parameters"], spec_raw.get("trials", [])), d["log"].astype(bool)
            if d["reason"]:
                rows.append(f"  {target:<20} {kind:<8} no interval: {d['reason']}")
                reasons.add(d["reason"])
                continue
            parts = [_interval_text(n, i, d, log[i], units.get(_axis_name(n), ""), axes)
                     for i, n in enumerate(names) if d["identified"][i]]
            unident = [n for i, n in enumerate(names) if not d["identified"][i]]
            if unident:
                what = f"not identified: {', '.join(dict.fromkeys(unident))}"
                fixed = [f"{combination_text(row, names, log)} (+/- {Z95 * se:.2g})"
                         for row, se in zip(d["fixed_combinations"], d.get("fixed_se", []))]
                if fixed:
                    what += " (the data fix only " + "; ".join(fixed) + ")"
                parts.append(what)
            sf = float(d["scatter_factor"])
            parts.append("misfit not estimable (no reading left over beyond the parameters)" if np.isnan(sf) else
                         f"residuals {sf:.3g}x the reading error" + (" (intervals widened by it)" if sf > 1 else ""))
            rows.append(f"  {target:<20} {kind:<8} " + "; ".join(parts))
            corr = d["correlation"]
            strong = [(names[i], names[j], corr[i, j]) for i in range(len(names)) for j in range(i + 1, len(names))
                      if np.isfinite(corr[i, j]) and abs(corr[i, j]) >= STRONG_CORRELATION]
            if strong:
                rows.append(f"  {'':<29} correlated: " + ", ".join(f"{a} ~ {b} {c:+.2f}" for a, b, c in strong))
    if not rows:
        return []
    if len(reasons) == 1 and all(" no interval: " in r for r in rows):     # one reason for every fit
        return [f"95 % intervals: none ({reasons.pop()})"]
    scene = scene_model(spec_raw["scene_source"])
    step = scene.reading_step_mm
    forces = ""
    if scene.forces is not None:
        fd, eps = scene.forces, (spec_raw.get("force_mesh_error") or {}).get("relative")
        forces = (f"; forces: rounding to {fd.reading_step_N:g} N at an unknown phase per record"
                  if fd.reading_step_N is not None else f"; forces: independent, sd {fd.sigma_N:g} N") + \
            (f", and their mesh error {100 * eps:.2g} % as one factor on each load's readings"
             if eps is not None and np.isfinite(eps) and eps > 0 else ", their mesh error not estimated")
    return [f"95 % intervals at each fit (Jacobian at the fit; reading errors: rounding to {step:g} mm at an unknown "
            f"phase per marker component, shared by its frames{forces}; a grid row is linearised at its grid point, "
            "not at a least-squares minimum: trust the refined row's; docs/accuracy.md#fit-intervals):"] + rows


def _n_readings(spec_raw, target) -> int:
    """The readings a target compares: marker coordinates and, with measured forces, force readings."""
    from .objective import readings_vector

    scene = scene_model(spec_raw["scene_source"])
    return int(readings_vector(spec_raw, scene, target, scene.measured(), scene.measured_force()).size)


def _force_lines(f, rows) -> list:
    """What a fit's combined misfit holds, where the scene measured forces."""
    gf = f["forces"]
    sig_m = float(gf.attrs["sigma_N"]) * float(gf.attrs["weight_mm_per_N"])
    out = [f"misfit, max: markers and forces together (each force residual times {float(gf.attrs['weight_mm_per_N']):.3g} "
           f"mm/N = sigma_marker / sigma_force, each load's mesh scale profiled out: the RMS is sigma_marker "
           f"sqrt(chi2 / n), sigma_marker {sig_m:.3g} mm, sigma_force {float(gf.attrs['sigma_N']):.3g} N); its parts:"]
    for target, kind, m_rms, f_rms, chi2, n in rows:
        per = f", {chi2 / n:.3g} per reading" if n else ""
        out.append(f"  {target:<20} {kind:<8} marker RMS {m_rms:.3g} mm, force RMS {f_rms:.3g} N; "
                   f"chi2 {chi2:.4g} over {n or '?'} readings{per}")
    return out


#: correlations the table names (the stored matrix holds them all)
STRONG_CORRELATION = 0.9


def per_frame_rms(f, spec, scene, target):
    """RMS marker error per compared state (n_states,) mm of ``target``'s best fit (refined if
    any, else the best grid point), and which it is."""
    g = f[f"refined/{target}"]
    kind = "refined"
    if not np.isfinite(g["rms_mm"][:]).any():
        g, kind = f[f"best/{target}"], "grid"
        if not np.isfinite(g["rms_mm"][0]):
            return None, None
    r = int(np.nanargmin(g["rms_mm"][:]))
    cols = sum(target_columns(spec, scene, target).values(), [])
    err = g["marker_error_mm"][r][:, cols, :]                  # (n_states, n_cols, 2)
    return rms_max(err.reshape(err.shape[0], -1))[0], kind


def _per_frame_lines(f, spec, scene):
    """Per-frame error of each target's best fit, for data with several frames."""
    states = f["markers"].attrs["state_names"].split(",")
    if len(states) < 2:
        return []
    times = f["markers/nominal_times_s"][:] if "nominal_times_s" in f["markers"] else np.arange(len(states))
    out = ["", "per-frame RMS marker error of each target's best fit (mm)"]
    for target in f["best"]:
        rms, kind = per_frame_rms(f, spec, scene, target)
        if rms is None:
            continue
        if len(states) <= 8:      # a frame without a reading of the target's markers: '-', not nan
            out.append(f"{target:<20} {kind:<8} " + ", ".join(f"{n} {v:.3f}" if np.isfinite(v) else f"{n} - (no reading)"
                                                             for n, v in zip(states, rms)))
        else:
            k = int(np.nanargmax(rms))
            at = f"t = {times[k]:g} s in the data file"
            out.append(f"{target:<20} {kind:<8} {len(states)} frames: median {np.nanmedian(rms):.3f}, "
                       f"first {rms[0]:.3f}, last {rms[-1]:.3f}, worst {rms[k]:.3f} at "
                       + (at if states[k].startswith("t=") else f"frame {states[k]} ({at})"))
    return out


def grid_edges(path, target: str, rel: float = EDGE_REL) -> list:
    """Swept continuous parameters of ``target``'s best refined fit that sit on the grid's edge:
    [(name, 'lower' | 'upper', value)] (:func:`sweep.engine.objective.edges`, the one test).

    A fit there may be limited by the grid, not the data; widen that axis before trusting it.
    Mesh sizes are not checked.
    """
    from .storage import open_finished

    with open_finished(path, ValueError) as f:
        spec = json.loads(f.attrs["spec_json"])
        if target not in f["refined"]:
            raise ValueError(f"{path} has no target {target!r} (available: {list(f['refined'])})")
        g = f[f"refined/{target}"]
        rms = g["rms_mm"][:]
        if not np.isfinite(rms).any():
            return []
        r = int(np.nanargmin(rms))
        axes = spec["grid_values"]
        return edges(axes, {n: g[n][r] for n in axes if not isinstance(axes[n][0], str)}, rel)


#: the end-of-run summary's line width (characters)
SUMMARY_WIDTH = 120


def run_summary(path, width: int = SUMMARY_WIDTH) -> str:
    """The end of a run on one screen: each target's best fit (refined where there is one)
    with its misfit, units and 95 % intervals (``not identified`` where the data do not fix a
    parameter), how many fits sit on a grid edge, the largest method errors, and the
    published comparison where the scene has one. The whole table: :func:`fit_table`."""
    from .storage import ResultFileError, read_guard

    with read_guard(path, ResultFileError, "its best fits, markers or stored spec"):
        return _run_summary(path, width)


def _run_summary(path, width) -> str:
    import textwrap

    def wrap(text, indent="      "):
        return textwrap.fill(text, width=width, subsequent_indent=indent, break_on_hyphens=False)

    lines = []
    with h5py.File(path, "r") as f:
        spec_raw = json.loads(f.attrs["spec_json"])
        axes = spec_raw["grid_values"]
        scene = scene_model(spec_raw["scene_source"])
        units = dict({h.name: h.unit for h in scene.hypotheses}, **MATERIAL_UNITS)

        def words(n, v):          # 'E 10.35 kPa', 'floor sliding'
            return parameter_words(n, v, units.get(n, "")).replace(" = ", " ", 1)

        forced = "forces" in f
        n_edge = 0
        lines.append("best fits (refined where refined; 95 % intervals; 'not identified': the data do not fix it):")
        for target in f["best"]:
            kind = "refined" if target in f["refined"] and np.isfinite(f[f"refined/{target}/rms_mm"][:]).any() \
                else "grid"
            g = f[f"refined/{target}"] if kind == "refined" else f[f"best/{target}"]
            if not np.isfinite(g["rms_mm"][:]).any():
                continue
            r = int(np.nanargmin(g["rms_mm"][:])) if kind == "refined" else 0
            misfit = (f"misfit {g['rms_mm'][r]:.3g} (markers {g['marker_rms_mm'][r]:.3g} mm, forces "
                      f"{g['force_rms_N'][r]:.3g} N)" if forced and "chi2" in g else f"RMS {g['rms_mm'][r]:.3f} mm")
            vals = {}
            for n in axes:
                v = g[n][r]
                vals[n] = v.decode() if isinstance(v, bytes) else (v if np.ndim(v) else float(v))
            n_edge += bool(edges(axes, vals))
            d = read_interval(g)
            parts = []
            if d is not None and not d["reason"]:
                names, log = interval_labels(d["parameters"], spec_raw.get("trials", [])), d["log"].astype(bool)
                parts = [_interval_text(n, i, d, log[i], units.get(_axis_name(n), ""), axes)
                         for i, n in enumerate(names) if d["identified"][i]]
                unident = [n for i, n in enumerate(names) if not d["identified"][i]]
                if unident:      # the fit's own value is said, marked as not fixed by the data
                    parts.append("not identified: " + ", ".join(
                        words(n, vals[n]) if n in vals and not np.ndim(vals[n]) else n for n in dict.fromkeys(unident)))
                shown = {_axis_name(n) for n in names}
            else:
                shown = set()
            # what the interval does not cover: categorical and held values, at the fit
            parts += [words(n, v) for n, v in vals.items()
                      if n not in shown and (len(axes[n]) > 1 or n in ("E", "nu"))]
            lines.append(wrap(f"  {target:<18} {kind:<7} {misfit}: " + "; ".join(parts)))
        if n_edge:
            lines.append(f"  ({n_edge} of these on a grid edge: `table` names the axis to widen)")
        from .storage import target_words

        lines.append(wrap("targets: " + "; ".join(f"{t}: {target_words(t, scene)}" for t in f["best"]), "  "))
        c = over_budget_counts(f, spec_raw)
        errs = []
        for k, what in (("mesh", "mesh"), ("time", "time step")):
            n_above, largest, n_est, b = c[k]
            if n_est and k == "time" and largest == 0 and spec_raw.get("kinematics_used") == "finite":
                # no step: Newton's equilibrium per compared time, converged to NEWTON_TOL of the largest |u|
                errs.append(f"time: none (an equilibrium per compared time, Newton to {NEWTON_TOL:g} of |u|)")
            elif n_est and k == "time" and largest == 0:
                errs.append("time: exact (closed form in time)")
            elif n_est:
                errs.append(f"{what} <= {largest:.2g} mm (budget {b:g} mm" + (f", {n_above} points above)"
                                                                               if n_above else ")"))
            else:
                errs.append(f"{what} not estimated")
        lines.append(wrap("method errors at the markers: " + ", ".join(errs), "  "))
        pub = scene.scene.published
        if pub is not None and pub["target"] in f["refined"]:
            gr = f[f"refined/{pub['target']}"]
            if np.isfinite(gr["rms_mm"][:]).any():
                rep, tr, ms = pub["errors"], pub["trial"], pub["markers"]
                paper = float(np.sqrt(np.mean(np.square([rep[(tr, m)] for m in ms]))))
                lines.append(f"published comparison (trial {tr}, markers {', '.join(map(str, ms))}): RMS "
                             f"{paper:.2f} mm published, {np.nanmin(gr['rms_mm'][:]):.2f} mm here")
    return "\n".join(lines)
