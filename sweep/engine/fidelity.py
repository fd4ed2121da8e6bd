"""The multi-fidelity grid: rank on a coarser mesh, and re-evaluate on the budget mesh every point
whose error interval says it could be among the reported ones.

The grid's job is to rank points; the reported fits carry the error budget. Where the plan gives
the grid a coarser mesh (``grid_level``, :func:`sweep.engine.choices.choose_grid_mesh`), every
grid point is computed on it with an *error interval* (``/points/grid_interval_mm``): a bound on
how far any compared marker displacement may move between the grid mesh and the budget mesh,

    d = e_mesh(grid) + e_mesh(budget) + 2 e_time      (mm),

each the engine's per-point estimate against the converged solution (the mesh check's relative
error at each level's lattice cell, the RK4 step check's, which holds on every level, times the
point's largest compared marker displacement). Both metrics are 1-Lipschitz in the marker
positions (|RMS(a - m) - RMS(b - m)| <= RMS(a - b) <= max|a - b|, and the same for max), so a
point's budget-mesh value lies within [m - d, m + d] of its grid value m, a minimum over offsets
within the interval of its minimum, and the joint target's combination of per-trial minima
(monotone in each) within the combination of their bounds.

A point is a *candidate* of a target when its interval reaches the k-th best upper bound: ``m - d
<= U_k``, U_k the k-th smallest ``m + d``. Every point of the target's true top-k on the budget
mesh is a candidate (k points have budget values <= U_k), and every point that is not has a value
above U_k on either mesh: once the candidates of every target are re-evaluated, the top-k read
from the mixed grid are the top-k of the budget mesh everywhere, and so are the refinements that
start from them. A re-evaluated point's interval is 0 (its value is the budget mesh's), so the
rule is applied again on the mixed grid until no candidate is left on the grid mesh: a run killed
half-way resumes from what its file holds.

The intervals are estimates, not proofs, so each re-evaluation is checked: the shift of every
target's metric between the two meshes is stored (``/points/grid_shift_mm``), and where a shift
exceeds its interval the intervals are widened by the largest ratio seen (x
:data:`INTERVAL_GROWTH`) and the candidates chosen again.
"""
from __future__ import annotations

import numpy as np

from .estimates import lattice_relative
from .evaluate import STATUS_OK, STATUS_UNSTABLE

#: where an observed grid-to-budget shift exceeds its interval, the intervals are widened by the
#: largest ratio seen times this margin
INTERVAL_GROWTH = 1.25


def coarse_grid(data: dict) -> bool:
    """Whether a spec's plan ranks the grid on a coarser mesh than the budget's."""
    return bool(data.get("grid_level"))


def grid_data(data: dict) -> dict:
    """The spec data the grid's points are computed with: the plan's grid level (its mesh
    hypotheses and mesh estimate) in place of the budget mesh's (the RK4 step and its estimate
    hold on every level); the spec's own data where the grid is on the budget mesh."""
    g = data.get("grid_level")
    if not g:
        return data
    return dict(data, hypotheses=dict(data["hypotheses"], **g["hypotheses"]), mesh_estimate=g["mesh_estimate"])


def error_interval(data: dict, params: dict, res: dict, compared, read) -> np.ndarray:
    """(n,) mm: the grid points' error interval (module docstring) from their grid-mesh result
    ``res`` (:func:`~sweep.engine.evaluate.evaluate_points` of :func:`grid_data`) and the budget
    mesh's relative estimates in ``data`` at the same points; NaN where a point is not ok or an
    estimate is missing. ``compared``: (n_obs,) bool, the columns the per-point estimates were
    scaled by; ``read``: (n_obs,) bool, every column a target reads (a published subset may hold
    uncompared markers): the interval is scaled to their largest displacement."""
    def largest(mask):
        d = res["disp_mm"][:, :, mask]
        with np.errstate(invalid="ignore"):
            return np.fmax.reduce(np.abs(d).reshape(n, -1), axis=1) if d.size else np.full(n, np.nan)

    n = res["disp_mm"].shape[0]
    amp = largest(read)
    with np.errstate(invalid="ignore", divide="ignore"):
        grow = np.where(amp > 0, amp / largest(compared), 1.0)    # >= 1: the read columns' amplitude

    def rel(est):
        axes = est.get("lattice", {}).get("axes", {})
        return lattice_relative(est, {k: np.asarray(params[k], dtype=np.float64) for k in axes if k in params}, n)

    mesh_b = rel(data["mesh_estimate"]) * amp
    # the time error's relative estimate holds on both meshes: each mesh's own, at its amplitude
    out = (res["mesh_error"] + 2.0 * res["time_error"]) * grow + mesh_b
    return np.where(res["status"] == STATUS_OK, out, np.nan)


def candidates(m, d, k: int) -> np.ndarray:
    """(n,) bool: the entries whose interval [m - d, m + d] reaches the k-th smallest upper bound
    (m (n,) inf where not ok; d (n,) >= 0)."""
    m, d = np.asarray(m, dtype=np.float64), np.asarray(d, dtype=np.float64)
    ok = np.isfinite(m)
    n_ok = int(ok.sum())
    if n_ok == 0:
        return ok
    hi = m[ok] + d[ok]
    u = np.partition(hi, min(k, n_ok) - 1)[min(k, n_ok) - 1]
    out = ok.copy()
    out[ok] = m[ok] - d[ok] <= u          # (inf - inf, a point not ok, never computed)
    return out


def combine_trials(per_trial, counts, metric):
    """The joint target's value from per-trial values (n_trials, n): RMS weighted by the readings
    per trial, or the max (monotone in every trial's value)."""
    if metric == "rms":
        with np.errstate(invalid="ignore"):
            return np.sqrt(np.sum(counts * per_trial**2, axis=0) / counts.sum())
    return per_trial.max(axis=0)


def joint_candidates(per_trial_m, d, axes: dict, counts, metric: str, k: int) -> np.ndarray:
    """(n_points,) bool: the grid points to re-evaluate for the joint target (a per-trial best
    offset at shared other parameters). ``per_trial_m`` (n_trials, n_points), inf where not ok;
    ``d`` (n_points,); ``counts`` (n_trials, 1) readings per trial.

    A group (the other axes' combination) is a candidate when its joint lower bound (every trial's
    minimum over offsets of m - d) reaches the k-th smallest joint upper bound (of m + d); in a
    candidate group, trial t's offsets whose m - d reaches that trial's smallest m + d (where its
    budget-mesh minimum may sit) are re-evaluated."""
    names = list(axes)
    shape = [len(axes[nm]) for nm in names]
    ax = names.index("offset_mm")
    M = np.asarray(per_trial_m, dtype=np.float64).reshape((len(per_trial_m),) + tuple(shape))
    D = np.asarray(d, dtype=np.float64).reshape(shape)[None]
    with np.errstate(invalid="ignore"):
        # a point not ok (M inf) bounds nothing, whatever its D
        lo = np.where(np.isfinite(M), np.maximum(M - D, 0.0), np.inf)
        hi = np.where(np.isfinite(M), M + D, np.inf)
        lower_t = np.min(lo, axis=ax + 1)
        upper_t = np.min(hi, axis=ax + 1)
    lower = combine_trials(lower_t.reshape(len(M), -1), counts, metric)
    upper = combine_trials(upper_t.reshape(len(M), -1), counts, metric)
    # a group with a value on the grid (finite lower bound) may be in the top-k whatever its upper
    # bound (inf where an ok point has no interval)
    groups = np.isfinite(lower)
    if groups.any():
        kk = min(k, int(groups.sum()))
        groups &= lower <= np.partition(upper[groups], kk - 1)[kk - 1]
    g = np.expand_dims(groups.reshape([s for i, s in enumerate(shape) if i != ax]), ax)
    reach = lo <= np.expand_dims(upper_t, ax + 1)
    return np.any(reach & g[None], axis=0).ravel()


def trial_counts(f, spec, scene) -> np.ndarray:
    """(n_trials, 1): the readings each compared trial has (missing ones not counted)."""
    from .objective import target_columns

    meas = f["markers/measured_mm"][:]
    return np.array([int(np.isfinite(meas[:, target_columns(spec, scene, f"trial_{t}")[t]]).sum())
                     for t in spec["trials"]])[:, None]


def interval_scale(f) -> float:
    """The factor the stored intervals are taken at: 1, or where a re-evaluated point's shift
    exceeded its interval, the largest ratio seen x :data:`INTERVAL_GROWTH` (inf where a point
    with a zero interval moved)."""
    on = f["points/budget_mesh"][:] == 1
    shift, interval = f["points/grid_shift_mm"][:][on], f["points/grid_interval_mm"][:][on]
    seen = np.isfinite(shift) & np.isfinite(interval)
    shift, interval = shift[seen], interval[seen]
    if np.any((interval <= 0) & (shift > 0)):
        return np.inf
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(interval > 0, shift / interval, 0.0)
    worst = float(ratio.max()) if ratio.size else 0.0
    return 1.0 if worst <= 1.0 else worst * INTERVAL_GROWTH


def rows_to_reevaluate(f, spec, scale: float = 1.0) -> np.ndarray:
    """(n_points,) bool: the grid-mesh points of an open result file that some target's candidates
    (:func:`candidates`, :func:`joint_candidates`, intervals x ``scale``) still need on the budget
    mesh, and the points unstable on the grid mesh (the budget mesh may run them)."""
    from .objective import grid_metric
    from .storage import targets_of

    scene = spec.scene
    on_budget = f["points/budget_mesh"][:] == 1
    d = np.where(on_budget, 0.0, scale * f["points/grid_interval_mm"][:])
    # no interval where an ok point lacks an estimate: any value (a point not ok has m = inf anyway)
    d = np.where(np.isfinite(d), d, np.inf)
    k = spec["top_k"]
    need = f["points/status"][:] == STATUS_UNSTABLE
    trial_m = {}
    targets = targets_of(spec)
    for target in targets:
        if target == "joint":
            continue
        m = grid_metric(f, spec, scene, target)
        trial_m[target] = m
        need |= candidates(m, d, k)
    if "joint" in targets:
        per = np.array([trial_m[f"trial_{t}"] for t in spec["trials"]])
        need |= joint_candidates(per, d, spec.axes(), trial_counts(f, spec, scene), spec["metric"], k)
    return need & ~on_budget


def summary(f) -> dict | None:
    """What a file's multi-fidelity grid did: {'level', 'budget_level', 'n_points', 'n_reevaluated',
    'largest_shift_mm', 'largest_ratio' (shift / interval), 'scale'}; None for a grid on the budget
    mesh."""
    import json

    if "points/budget_mesh" not in f:
        return None
    spec = json.loads(f.attrs["spec_json"])
    on = f["points/budget_mesh"][:] == 1
    shift, interval = f["points/grid_shift_mm"][:][on], f["points/grid_interval_mm"][:][on]
    seen = np.isfinite(shift) & np.isfinite(interval) & (interval > 0)
    return dict(level=spec["grid_level"]["level"], budget_level=spec["mesh_estimate"]["level"],
                n_points=int(on.size), n_reevaluated=int(on.sum()),
                largest_shift_mm=float(np.max(shift[np.isfinite(shift)])) if np.isfinite(shift).any() else np.nan,
                largest_ratio=float(np.max(shift[seen] / interval[seen])) if seen.any() else np.nan,
                scale=interval_scale(f))


def summary_line(s: dict) -> str:
    """One line for the run's and the table's report."""
    lv = " x ".join(map(str, s["level"]))
    bl = " x ".join(map(str, s["budget_level"]))
    line = (f"grid on {lv}, re-evaluated on the budget mesh {bl}: {s['n_reevaluated']} of {s['n_points']} points "
            f"({100 * s['n_reevaluated'] / max(s['n_points'], 1):.1f} %, every target's candidates for its top-k)")
    if np.isfinite(s["largest_ratio"]):
        line += (f"; their metrics moved by up to {s['largest_shift_mm']:.3g} mm between the meshes, at most "
                 f"{s['largest_ratio']:.2f} of their error intervals")
        if s["scale"] > 1:
            line += f" (intervals widened {s['scale']:.3g}x where one was exceeded)"
    return line
