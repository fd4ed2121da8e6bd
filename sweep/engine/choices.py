"""No more model than a scene needs: the coarsest mesh within the error budget, the
inertia-free form where inertia is measured not to matter, and the RK4 step within its
time-error budget, chosen per sweep.

Mesh (:func:`choose_mesh`): with one Poisson ratio the viscoelastic field is the elastic
one scaled by J(t) (correspondence principle), so a level's *relative* marker error is
measured on the elastic quasi-static response (algebraic: a few static solves) against a
Richardson extrapolation of the two finest levels, at every load position of the grid (the
offset's and those of every hypothesis that places a load, :func:`load_position_hypotheses`),
both ends of nu and of every marker-placement hypothesis and every categorical value: a
lattice of relative errors. A point's estimate is the largest relative error of the
lattice nodes around it times its own largest compared marker displacement; the sweep's
estimate is the largest of those over the grid (each lattice cell's worst relative error
times its largest displacement at the softest material corner), so it bounds every
point's.

Form: both forms are run at the grid's least damped corners on the coarsest mesh level,
and the marker difference at the compared times decides (:func:`choose_form`).

Time integration (:func:`choose_integration`): exact in time (kernels/exact.py) wherever the
scene's linear structure allows it (one Poisson ratio, no inertia, constraints that only grow or
are released once), else RK4.

Step: step halving (Richardson, RK4 order 4) on a lattice of material points
(:func:`choose_time_step`), only where RK4 runs.
"""
from __future__ import annotations

from typing import NamedTuple

import itertools
import time
from functools import lru_cache

import math

import numpy as np

from kernels import correspondence_applies, material_batch, simulate

from . import caches
from .estimates import _lattice_names, lattice_relative  # noqa: F401  (read per point)
from .model import finite_law, scene_model, strain_keywords

ERROR_BUDGET_MM = 0.1     # a fifth of Table I's 0.5 mm reading step
#: the mesh budget by default (mesh_error_mm = 'auto'): this fraction of the scene's reading step,
#: what the discretization may add to a reading's own rounding (Table I's 0.5 mm: 0.1 mm)
MESH_BUDGET_FRACTION = 0.2
#: the time budget by default (time_error_mm = 'auto'): this fraction of the mesh budget
TIME_BUDGET_FRACTION = 0.1
#: inertia's marker effect below which the inertia-free form is used: a tenth of the mesh budget
INERTIA_BUDGET_MM = 0.01


def _problem(scene, hyp, offset_mm):
    # the engine's per-process cache: a problem whose structure does not move with the load
    # (a pressure) is assembled and factorized once for every load position of the checks
    from .evaluate import cached_problem

    prob = cached_problem(scene, hyp, offset_mm)
    return prob.with_loads(list(prob.loads) + scene.loads(hyp, [offset_mm], prob.mesh))


#: the modulus of the elastic runs that measure the mesh's relative error (the elastic field's
#: shape does not depend on E; its amplitude is taken from the softest corner)
E_REF = 1e4
#: about this many cases (lattice nodes of the grid) in the mesh check: every categorical value
#: and numeric end is always kept, and the load positions share the rest: per load-position axis
#: (the offset, each hypothesis that places a load) at most MAX_POSITIONS values, every grid value
#: when there are no more, else evenly spaced ones with both ends, whose cells bracket the others;
#: with several such axes the largest share shrinks first (:func:`_position_counts`)
MAX_CASES = 48
MAX_POSITIONS = 9
#: the fields of a scene's load (sweep.scenes.format) that place it on the object: a weight's,
#: cylinder's or point force's x_mm (and y_mm), a 3D weight's z_mm, a pressure's from_x_mm and to_x_mm
LOAD_POSITION_FIELDS = ("x_mm", "y_mm", "z_mm", "from_x_mm", "to_x_mm")


def _markers_mm(scene, hyp, offset_mm, E, nu, compared, obs_hyps=None):
    """Elastic quasi-static marker displacements (n_t, n_obs) mm on ``hyp``'s mesh, one array per
    observation hypothesis set in ``obs_hyps`` (default: ``hyp``'s own); and h_max (mm)."""
    prob = _problem(scene, hyp, offset_mm)
    obs_hyps = obs_hyps or [{}]
    ops = [_observation_or_none(scene, dict(hyp, **oh), prob.mesh, compared) for oh in obs_hyps]
    res = simulate(prob, material_batch("elastic", E=E, nu=nu), scene.t_out(hyp))
    u = res.u[:, :, 0]                                   # (n_t, n_dofs) m
    return [None if op is None else (u @ op.T) * 1e3 for op in ops], prob.mesh.h_max() * 1e3


def _observation_or_none(scene, hyp, mesh, compared):
    """The observation operator, or None where a grid extreme puts a compared marker off the
    object (the sweep rejects those points; the check skips them)."""
    try:
        return scene.observation(hyp, mesh, compared)[0]
    except ValueError:
        return None


@lru_cache(maxsize=256)
def _relative_errors(source_key, hyp_items, offset_mm, nu, compared, obs_items, extra_level):
    """Relative marker error of every mesh level (and ``extra_level``) for one case:
    ({(nx, ny): [max|u - u_ref| / max|u_ref| per observation set]}, [max|u_ref| / max|u_coarsest|
    per observation set]), u_ref the Richardson extrapolation of the two finest levels (P1:
    order 2), elastic response at E_REF. The second list turns an amplitude measured on the
    coarsest level into the converged one (P1 is too stiff on coarse meshes)."""
    scene = scene_model(caches.SOURCES.get(source_key, _missing_source))
    hyp = dict(hyp_items)
    obs_hyps = [dict(o) for o in obs_items]
    levels = list(scene.mesh_levels)
    if extra_level is not None and tuple(extra_level) not in map(tuple, levels):
        levels = levels + [list(extra_level)]
    vals = {}
    for lev in levels:
        h = scene.check(dict(hyp, **scene.level_hyp(lev)))
        vals[tuple(lev)] = _markers_mm(scene, h, offset_mm, E_REF, nu, np.array(compared), obs_hyps)[0]
    fine, finest = map(tuple, scene.mesh_levels[-2:])
    p = 2.0                                   # P1 in displacement (observed 1.85-1.93, study)
    out = {lev: [] for lev in vals if lev != finest}
    growth = []
    coarsest = tuple(scene.mesh_levels[0])
    for k in range(len(obs_hyps)):
        if any(v[k] is None for v in vals.values()):
            for lev in out:
                out[lev].append(np.nan)
            growth.append(np.nan)
            continue
        ref = vals[finest][k] + (vals[finest][k] - vals[fine][k]) / (2**p - 1)
        for lev in out:
            out[lev].append(float(np.abs(vals[lev][k] - ref).max() / max(np.abs(ref).max(), 1e-300)))
        growth.append(float(np.abs(ref).max() / max(np.abs(vals[coarsest][k]).max(), 1e-300)))
    return out, growth


caches.register_function_cache("mesh check errors", _relative_errors)


def _missing_source():
    raise KeyError("a scene source left the cache before its mesh check used it")


def _source_key(scene):
    caches.SOURCES.get(scene.digest, lambda: scene.scene.source)
    return scene.digest


def _first_hyp(hyp, values):
    h = {k: (v[0] if isinstance(v, list) else v) for k, v in hyp.items()}
    for k, v in values.items():
        if k in h:
            h[k] = v[len(v) // 2]
    return h


def _extremes(v):
    """The values of a grid axis that bound it: all of a categorical one, min and max of a number."""
    if isinstance(v[0], str):
        return list(v)
    return sorted({min(v), max(v)})


def _positions(v, at_most=MAX_POSITIONS):
    """The load positions of the mesh check along one axis (the offset, or a hypothesis that
    places a load): every value of the axis, or ``at_most`` evenly spaced ones (both ends
    included) of a longer axis."""
    v = sorted(set(float(x) for x in v))
    if len(v) <= at_most:
        return v
    return [v[i] for i in np.unique(np.round(np.linspace(0, len(v) - 1, max(2, at_most))).astype(int))]


def load_position_hypotheses(scene) -> tuple:
    """The numeric hypotheses that place a load, in the scene's hypothesis order: those a load's
    position field (``LOAD_POSITION_FIELDS``) refers to, e.g. ``x_mm = {hypothesis =
    "weight_x_mm"}``. Like the offset, they move the load over the object."""
    from sweep.scenes.format import Ref

    named = set()
    for ld in scene.scene.loads:
        for k in LOAD_POSITION_FIELDS:
            if isinstance(ld.get(k), Ref):
                named.update(ld[k].names)
    return tuple(h.name for h in scene.hypotheses
                 if h.name in named and h.choices is None and h.name not in scene.mesh_keys)


def _position_counts(lengths, budget, at_most=MAX_POSITIONS):
    """Nodes per load-position axis (``lengths``: its distinct grid values): all of them up to
    ``at_most``; where their product exceeds ``budget``, the largest share is cut by one until it
    fits (a fair share of the budget), never below both ends."""
    n = [min(int(m), at_most) for m in lengths]
    while int(np.prod(n)) > budget and max(n) > 2:
        n[n.index(max(n))] -= 1
    return n


def mesh_cases(scene, fixed, values):
    """The lattice of the mesh check: [(problem hypotheses, offset, nu, [observation
    hypothesis sets])] over every categorical value, every load position (:func:`_positions`
    along the offset and along each swept hypothesis that places a load,
    :func:`load_position_hypotheses`: their nodes share the case budget, :func:`_position_counts`),
    both ends of nu and of every other numeric axis; the observation sets are both ends of each
    marker-placement hypothesis. The largest marker displacement, and the largest relative
    error, need not sit at an end of a load's position (a weight right above a marker), so every
    position is a node."""
    hyp_names = {h.name for h in scene.hypotheses}
    obs = [k for k in scene.observation_only if k in values]
    placing = [k for k in load_position_hypotheses(scene) if k in values]
    struct = [k for k in values if k in hyp_names and k not in obs and k not in scene.mesh_keys
              and k not in placing]
    base = scene.check({k: v for k, v in _first_hyp(fixed, values).items() if k not in scene.mesh_keys})
    obs_sets = [dict(zip(obs, c)) for c in itertools.product(*[_extremes(values[k]) for k in obs])]
    ends = [_extremes(values[k]) for k in struct]
    n_struct = int(np.prod([len(e) for e in ends])) if ends else 1
    nus = _extremes(values["nu"])
    # every categorical value and numeric end is kept; the load positions (the offset's, then
    # each load-placing hypothesis's) share what is left of MAX_CASES (at least both ends of each)
    pos_axes = [values.get("offset_mm", [0.0])] + [values[k] for k in placing]
    counts = _position_counts([len({float(x) for x in v}) for v in pos_axes], MAX_CASES // (n_struct * len(nus)))
    positions = [_positions(v, c) for v, c in zip(pos_axes, counts)]
    cases = []
    for combo in itertools.product(*ends, *positions, nus):
        h = dict(base, **dict(zip(struct, combo[:len(struct)])))
        h.update(zip(placing, combo[len(struct) + 1:-1]))
        for k in obs:
            h.pop(k, None)
        cases.append((h, float(combo[len(struct)]), float(combo[-1]), obs_sets))
    return cases


def _softest(values, model):
    """The grid's softest material corner (the largest compliance J(t)): every modulus and
    viscosity at its minimum (J decreases in each)."""
    mat = {"E": min(values["E"])}
    for k in ("C", "C_ela", "C_vis"):
        if k in values:
            mat[k] = min(values[k])
    if mat["E"] == 0 and mat.get("C_ela", 1.0) == 0:       # no such material: the softest valid one
        pos = [c for c in values["C_ela"] if c > 0]
        if pos:
            mat["C_ela"] = min(pos)
        else:
            mat["E"] = min([e for e in values["E"] if e > 0] or [1.0])
    return mat


def _amplitude_mm(scene, model, hyp, offset_mm, nu, mat, compared, obs_hyps):
    """The largest compared marker displacement (mm) at material ``mat`` on the coarsest level,
    inertia-free (quasi-static), per observation set."""
    h = scene.check(dict(hyp, **scene.level_hyp(scene.mesh_levels[0])))
    prob = _problem(scene, h, offset_mm)
    try:
        mats = material_batch(model, nu=nu, **mat)
    except ValueError:
        return [np.nan] * len(obs_hyps)
    res = simulate(prob, mats, scene.t_out(h), form="quasi_static", on_unstable="flag", max_steps=10**6)
    if res.status[0] != "ok":
        return [np.nan] * len(obs_hyps)
    u = res.u[:, :, 0]
    ops = [_observation_or_none(scene, dict(h, **oh), prob.mesh, compared) for oh in obs_hyps]
    return [np.nan if op is None else float(np.abs(u @ op.T).max()) * 1e3 for op in ops]


def _cell_max(a):
    """Largest value over each lattice cell's corners: a (n_1, ..., n_d) -> (n_1 - 1, ...), axes
    of one node kept as they are."""
    for ax in range(a.ndim):
        if a.shape[ax] > 1:
            a = np.fmax(np.take(a, range(a.shape[ax] - 1), axis=ax), np.take(a, range(1, a.shape[ax]), axis=ax))
    return a


def mesh_error_estimate(scene, model, fixed, values, compared, level=None):
    """Estimated marker discretization error of every mesh level over the grid.

    Every case of :func:`mesh_cases` is a lattice node (offset x nu x each swept hypothesis that
    places a load x marker placement; the worst of the other hypotheses' values taken at each
    node). Per node: the relative marker error of each
    level (elastic response against a Richardson reference) and the largest compared marker
    displacement at the grid's softest material corner (coarsest level, scaled to the converged
    amplitude). Returns ({level: (estimate mm, worst relative error, amplitude mm, description
    of the worst cell)}, the softest material, {level: lattice}), where the estimate is the
    largest over the lattice's cells of (largest relative error of its corners) x (largest
    amplitude of its corners), and a lattice is {'axes': {name: node values}, 'relative':
    flat list} (what :func:`lattice_relative` reads per point)."""
    compared = np.asarray(compared)
    key = _source_key(scene)
    mat = _softest(values, model)
    cases = mesh_cases(scene, fixed, values)
    obs = [k for k in scene.observation_only if k in values]
    placing = [k for k in load_position_hypotheses(scene) if k in values]
    pos = sorted({c[1] for c in cases})
    nus = sorted({c[2] for c in cases})
    place_axes = {k: sorted({c[0][k] for c in cases}) for k in placing}
    obs_axes = {k: _extremes(values[k]) for k in obs}
    axes = dict({"offset_mm": pos, "nu": nus}, **place_axes, **obs_axes)
    shape = [len(v) for v in axes.values()]
    rel, amp = {}, np.full(shape, np.nan)
    where = {}
    for hyp, off, nu, obs_sets in cases:
        a0 = _amplitude_mm(scene, model, hyp, off, nu, mat, compared, obs_sets)
        if not np.isfinite(a0).any():
            continue
        rels, growth = _relative_errors(key, tuple(sorted(hyp.items())), off, nu, tuple(bool(c) for c in compared),
                                        tuple(tuple(sorted(o.items())) for o in obs_sets),
                                        None if level is None else tuple(level))
        for k, o in enumerate(obs_sets):
            node = ((pos.index(off), nus.index(nu)) + tuple(place_axes[n].index(hyp[n]) for n in placing)
                    + tuple(obs_axes[n].index(o[n]) for n in obs))
            a = a0[k] * growth[k]
            if np.isfinite(a) and not a <= amp[node]:
                amp[node] = a
                where[node] = dict(hyp, **o)
            for lev, rs in rels.items():
                r = rel.setdefault(lev, np.full(shape, np.nan))
                if np.isfinite(rs[k]) and not rs[k] <= r[node]:
                    r[node] = rs[k]
    out, lattices = {}, {}
    amp_cell = _cell_max(amp)
    for lev, r in rel.items():
        est = _cell_max(r) * amp_cell
        if not np.isfinite(est).any():
            continue
        c = np.unravel_index(int(np.nanargmax(est)), est.shape)
        # the cell's node of largest displacement describes where
        nodes = [tuple(ci + d if shape[ax] > 1 else ci for ax, (ci, d) in enumerate(zip(c, corner)))
                 for corner in itertools.product((0, 1), repeat=len(shape))]
        nodes = [n for n in nodes if np.isfinite(amp[n])]
        big = max(nodes, key=lambda n: amp[n])
        out[lev] = (float(est[c]), float(np.nanmax(r)), float(amp_cell[c]),
                    dict(where[big], offset_mm=axes["offset_mm"][big[0]], nu=axes["nu"][big[1]]))
        fill = float(np.nanmax(r))          # a node no case reached (off the object): the worst
        # 'names' keeps the axes' order: a stored spec is canonical JSON with sorted keys
        lattices[lev] = {"names": list(axes), "axes": axes,
                         "relative": np.where(np.isfinite(r), r, fill).ravel().tolist()}
    return out, mat, lattices


def choose_mesh(scene, hyp: dict, values: dict, compared, model: str = "elastic", level=None,
                budget_mm: float = ERROR_BUDGET_MM):
    """(level, reason, estimate) for a sweep, level the chosen (nx, ny) or (nx, ny, nz): the coarsest level whose estimated marker error
    at the grid's largest displacement is within ``budget_mm`` (``level``: the spec's own mesh,
    whose error is estimated instead). ``estimate``: {'error_mm', 'relative', 'amplitude_mm',
    'level'} or None where the mesh is not a checked rectangle.

    ``compared``: (n_obs,) bool, the markers the sweep compares.
    """
    if scene.mesh_levels is None:
        return None, (f"mesh read from {scene.obj['mesh_file']!r}, used as given: its "
                            "discretization error is not estimated (give a rectangle's mesh_levels "
                            "for a checked choice)"), None
    if not scene.mesh_is_chosen():
        return None, (f"mesh {' x '.join(str(scene.obj[k]) for k in scene.mesh_keys)} set by the "
                            "scene file, used as given: its discretization error is not estimated (make "
                            f"{', '.join(scene.mesh_keys)} hypotheses, the default, for a checked choice)"), None
    worst, mat, lattices = mesh_error_estimate(scene, model, hyp, values, compared, level)
    n_cases = len(mesh_cases(scene, hyp, values))
    if not worst:
        raise ValueError("no extreme of the grid could be simulated for the mesh check")
    levels = [tuple(l) for l in scene.mesh_levels[:-1]]
    if level is not None:
        chosen = tuple(level)
    else:
        # the coarsest level from which every finer checked one meets the budget too: where the
        # estimates do not fall with the cell size (an indenter's contact set changes node by node
        # with the mesh), a coarse level's small estimate is luck, not convergence
        est = [worst[l][0] if l in worst else np.inf for l in levels]
        ok = [i for i in range(len(levels)) if all(e <= budget_mm for e in est[i:])]
        chosen = levels[ok[0]] if ok else levels[-1]
    est, rel, amp, case = worst[chosen]
    where = ", ".join([f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}" for k, v in case.items()
                       if k in values or k in scene.observation_only]
                      + [f"{k} = {v:.3g}" for k, v in mat.items()])
    by_level = ", ".join(f"{'x'.join(map(str, lv))}: {worst[lv][0]:.3f}" for lv in levels if lv in worst)
    # load positions: the nodes of the offset and of every load-placing hypothesis
    n_pos = int(np.prod([len(v) for k, v in lattices[chosen]["axes"].items()
                         if k == "offset_mm" or k in load_position_hypotheses(scene)]))
    reason = (f"mesh {' x '.join(map(str, chosen))} ({scene.pattern(dict(hyp))}): estimated marker discretization "
              f"error {est:.3f} mm {'<=' if est <= budget_mm else '>'} {budget_mm:g} mm at the "
              f"grid's worst case (largest displacement {amp:.3g} mm near {where}; relative error up to "
              f"{rel:.2%} of the elastic response against a Richardson reference from {scene.mesh_levels[-2]} "
              f"and {scene.mesh_levels[-1]}), over a lattice of {n_cases} case{'s' * (n_cases != 1)} ({n_pos} load "
              f"position{'s' * (n_pos != 1)}) "
              f"(estimates by level {by_level} mm)")
    if level is not None:
        reason = "set by the spec; " + reason
    elif est > budget_mm:
        reason = "no level met the budget; the finest checked level is used. " + reason
    return tuple(int(a) for a in chosen), reason, dict(error_mm=est, relative=rel, amplitude_mm=amp,
                                                       level=[int(a) for a in chosen], lattice=lattices[chosen])


class GridMesh(NamedTuple):
    """The mesh the grid ranks on (:func:`choose_grid_mesh`). ``level``: None (the budget mesh for
    every point) or a dict stored in the plan: {'level': [nx, ny(, nz)], 'hypotheses': its mesh
    hypotheses, 'mesh_estimate'} (what the grid's points are computed and estimated with; their RK4
    step and its estimate are the plan's, measured on the coarsest level, :func:`choose_time_step`);
    ``reason``: stored text."""

    level: dict | None
    reason: str


def choose_grid_mesh(scene, model, values, fixed, compared, asked, budget_estimate, rk4_needed,
                     time_estimated) -> GridMesh:
    """Which mesh the grid ranks on (multi-fidelity): the budget mesh, or the checked level one
    coarser, whose points are re-evaluated on the budget mesh wherever their error interval
    reaches the best's (:mod:`sweep.engine.fidelity`). ``budget_estimate``: the plan's
    ``mesh_estimate`` (None: a mesh not chosen by the engine); ``time_estimated``: the RK4 step's
    error is estimated (``time_error_mm`` not false).

    ``asked`` 'budget': the budget mesh; 'coarse': the coarser level (ValueError where there is
    none: a mesh set by the spec or a file, or the budget mesh the coarsest checked level);
    'auto': the coarser level where points integrate by RK4 (a point's cost scales with the
    mesh: about 4x the nodes and, the stable step falling with h^2, 4x the steps per halving in
    2D), the budget mesh where every point is exact in time (the grid's cost is then one static
    solve per FE problem, which re-evaluating candidates on the budget mesh would mostly repeat)
    or where the coarser level's estimate does not exceed the budget level's (not converging:
    its interval would be luck). The RK4 step needs no second check: with one Poisson ratio the
    stiffness and the viscous operators are multiples of one unit stiffness, every mode relaxes
    with the material's own time constants, and the step's relative error is the same on every
    level (:func:`choose_time_step` measures it on the coarsest)."""
    if asked == "budget":
        return GridMesh(None, "the budget mesh for every point (grid_mesh = 'budget')")
    if scene.forces is not None:
        # a point's error interval between the meshes is its markers' (fidelity.error_interval); a
        # measured force's mesh error (non-monotone with the cells, plan's force_mesh_error) is not in it
        if asked == "coarse":
            raise ValueError("grid_mesh = 'coarse' is not available for a scene with measured forces ([forces]): "
                             "the multi-fidelity interval bounds the markers' mesh error, not the forces'")
        return GridMesh(None, "the budget mesh for every point: the scene measures forces, whose mesh error the "
                              "coarse grid's marker interval does not bound")
    budget_level = None if budget_estimate is None else budget_estimate["level"]
    levels = [tuple(l) for l in scene.mesh_levels[:-1]] if scene.mesh_levels is not None else []
    if budget_estimate is None or budget_level is None or tuple(budget_level) not in levels:
        if asked == "coarse":
            raise ValueError("grid_mesh = 'coarse' needs the mesh chosen by the engine from the scene's checked "
                             "mesh_levels (the mesh is set by the spec or read from a file)")
        return GridMesh(None, "the budget mesh for every point: the mesh is not a checked choice, so no "
                              "coarser level has an estimated error")
    i = levels.index(tuple(budget_level))
    if i == 0:
        if asked == "coarse":
            raise ValueError(f"grid_mesh = 'coarse': the budget mesh {' x '.join(map(str, budget_level))} is "
                             "the scene's coarsest checked level")
        return GridMesh(None, "the budget mesh for every point: it is the scene's coarsest checked level")
    if asked == "auto" and not rk4_needed:
        return GridMesh(None, "the budget mesh for every point: every point is exact in time, so the grid costs "
                              "one static solve per FE problem, which re-evaluating candidates on the budget "
                              "mesh would mostly repeat (grid_mesh = 'coarse' asks for it anyway)")
    if rk4_needed and not time_estimated:
        if asked == "coarse":
            raise ValueError("grid_mesh = 'coarse' needs the RK4 time error estimated (time_error_mm not false): "
                             "a point's error interval includes it")
        return GridMesh(None, "the budget mesh for every point: the RK4 time error is not estimated "
                              "(time_error_mm = false), and a coarser grid's error interval would need it")
    coarse = levels[i - 1]
    # the budget mesh's check estimated every level: the same call again is its cache's
    worst, _, lattices = mesh_error_estimate(scene, model, fixed, values, compared)
    if coarse not in worst:
        return GridMesh(None, f"the budget mesh for every point: the coarser level {' x '.join(map(str, coarse))} "
                              "has no estimate (no case of the grid could be simulated on it)")
    e, rel, amp, _ = worst[coarse]
    est = dict(error_mm=e, relative=rel, amplitude_mm=amp, level=[int(a) for a in coarse], lattice=lattices[coarse])
    if asked == "auto" and not est["error_mm"] > budget_estimate["error_mm"]:
        return GridMesh(None, f"the budget mesh for every point: the coarser level {' x '.join(map(str, coarse))}'s "
                              f"estimate {est['error_mm']:.3g} mm is not above the budget mesh's "
                              f"{budget_estimate['error_mm']:.3g} mm (not converging: its interval would be luck)")
    why = "asked for (grid_mesh = 'coarse')" if asked == "coarse" else \
        "some points integrate by RK4, whose cost per point scales with the mesh"
    text = (f"grid on {' x '.join(map(str, coarse))}, one level coarser than the budget mesh "
            f"{' x '.join(map(str, budget_level))} ({why}): estimated marker error {est['error_mm']:.3f} mm at "
            f"the grid's worst case against the budget mesh's {budget_estimate['error_mm']:.3f} mm; every point whose "
            "error interval (both meshes' estimates, and both time errors) reaches the k-th best's is re-evaluated "
            "on the budget mesh, and the best fits, the refinement and every reported number are on it")
    return GridMesh(dict(level=[int(a) for a in coarse], hypotheses=scene.level_hyp(coarse), mesh_estimate=est), text)


def _coarse_hyp(scene, fixed, values):
    """The grid's first hypothesis case on the scene's coarsest mesh level, checked: where the corner
    checks run."""
    hyp = _first_hyp(fixed, values)
    if scene.mesh_levels is not None:
        hyp.update(scene.level_hyp(scene.mesh_levels[0]))
    return scene.check(hyp)


def _corner_runs(scene, hyp, model, values, compared, E_values, nu_values):
    """What a check at grid corners runs: the corners (E_values x nu_values x the smallest of each viscosity),
    their names, the FE problem at the middle load position, the observation, the times and the materials."""
    visc = {k: [min(values[k])] for k in ("C", "C_ela", "C_vis") if k in values}
    corners = list(itertools.product(E_values, nu_values, *visc.values()))
    names = ["E", "nu"] + list(visc)
    cols = {n: np.array([c[i] for c in corners], dtype=np.float64) for i, n in enumerate(names)}
    offs = values.get("offset_mm", [0.0])
    prob = _problem(scene, hyp, float(offs[len(offs) // 2]))
    obs, _ = scene.observation(hyp, prob.mesh, compared)
    return corners, names, prob, obs, scene.t_out(hyp), material_batch(model, **cols)


def choose_form(scene, model: str, values: dict, fixed: dict, compared, max_steps: int, dt_fraction: float):
    """(form, reason): 'quasi_static' unless inertia measurably moves the markers.

    Both forms are run at the grid's corners where inertia matters most (smallest and
    largest E, largest nu, smallest viscosities: the least damped) on the scene's coarsest
    mesh level, to the compared times. If every corner's dynamic run would need more than
    ``max_steps`` RK4 steps, the dynamic form could run no point of the grid: the
    inertia-free form is used, with the single-mode estimate of what inertia changes.
    """
    hyp = _coarse_hyp(scene, fixed, values)
    E_pos = [e for e in values["E"] if e > 0]
    if not E_pos:
        return "quasi_static", "quasi-static: E = 0 everywhere, no elastic waves (pure viscous flow)"
    if model == "elastic":      # decided by the model, not by a run (an undamped run only shows the swing)
        return "quasi_static", ("quasi-static: the elastic model has no damping, so its dynamic form (eq. 9) "
                                "oscillates about the equilibrium for ever, which a settled experiment does not "
                                "show; its prediction is the equilibrium. To model inertia, use maxwell or "
                                "three_element with form = 'dynamic'")
    corners, names, prob, obs, t_out, mats = _corner_runs(scene, hyp, model, values, compared,
                                                          sorted({min(E_pos), max(E_pos)}), [max(values["nu"])])
    qs = simulate(prob, mats, t_out, form="quasi_static", observe=obs, on_unstable="flag",
                  max_steps=max_steps, safety=dt_fraction)
    dyn = simulate(prob, mats, t_out, form="dynamic", observe=obs, on_unstable="flag",
                   max_steps=max_steps, safety=dt_fraction)
    ran = np.array([s == "ok" for s in dyn.status]) & np.array([s == "ok" for s in qs.status])
    where = (f"at the grid's least damped corners ({', '.join(names)} = "
             + "; ".join(", ".join(f"{v:.3g}" for v in c) for c in corners) + f") on the {prob.mesh.n_nodes}-node mesh, to t = {t_out[-1]:g} s")
    if not ran.any():
        why = dyn.reason[0] if len(dyn.reason) else ""
        return "quasi_static", (f"quasi-static: the dynamic form (eq. 9) could run no point of this grid "
                                f"({why.split(':', 1)[-1].strip()}); its damping is so strong that inertia "
                                f"acts only in the first instants ({where})")
    diff = float(np.nanmax(np.abs(dyn.u[:, :, ran] - qs.u[:, :, ran]))) * 1e3
    if diff <= INERTIA_BUDGET_MM:
        return "quasi_static", (f"quasi-static: inertia moves the compared markers by at most {diff:.2g} mm "
                                f"<= {INERTIA_BUDGET_MM} mm ({where}; dynamic and inertia-free runs compared)")
    return "dynamic", (f"dynamic: inertia moves the compared markers by up to {diff:.2g} mm > "
                       f"{INERTIA_BUDGET_MM} mm ({where}; dynamic and inertia-free runs compared)")


def choose_kinematics(scene, model: str, form: str, values: dict, fixed: dict, compared, inp: dict):
    """(kinematics, reason): 'finite' where finite strain moves a compared marker by more than the mesh
    budget at the grid's softest corners, else 'small'.

    Both kinematics are run at the grid's softest corners (smallest E with both ends of nu, smallest
    viscosities: the largest strains) at the middle load position, on the scene's coarsest mesh level, to
    the compared times. The budget is the mesh's: a model error the discretization is not allowed is
    not allowed the kinematics either. A corner whose finite-strain solve fails (a load the material
    cannot carry in finite strain) decides for finite strain too: small strain has no answer there that
    could be trusted, and the sweep stores such points as failed, with their reason. ``inp``: the read spec's
    data (its max_steps, dt_fraction, hyperelastic and mesh_budget_mm).
    """
    max_steps, dt_fraction, budget_mm = inp["max_steps"], inp["dt_fraction"], inp["mesh_budget_mm"]
    hyperelastic = inp.get("hyperelastic", "neo_hookean")
    hyp = _coarse_hyp(scene, fixed, values)
    E_pos = [e for e in values["E"] if e > 0]
    if not E_pos:
        raise ValueError("E = 0 everywhere: a pure flow has no elastic part to compare")
    corners, names, prob, obs, t_out, mats = _corner_runs(scene, hyp, model, values, compared, [min(E_pos)],
                                                          sorted({min(values["nu"]), max(values["nu"])}))
    kw = dict(form=form, observe=obs, on_unstable="flag", max_steps=max_steps, safety=dt_fraction, subspace=False)
    small = simulate(prob, mats, t_out, **kw)
    big = simulate(prob, mats, t_out, **strain_keywords(model, "finite", hyperelastic), **kw)
    law = finite_law(model, hyperelastic)
    where = (f"at the grid's softest corners ({', '.join(names)} = "
             + "; ".join(", ".join(f"{v:.3g}" for v in c) for c in corners)
             + f") on the {prob.mesh.n_nodes}-node mesh, to t = {t_out[-1]:g} s; finite strain with {law}")
    ok = np.array([a == "ok" and b == "ok" for a, b in zip(small.status, big.status)])
    lost = [q for q in range(len(corners)) if small.status[q] == "ok" and big.status[q] != "ok"]
    if lost:
        return "finite", (f"finite strain: at {len(lost)} of {len(corners)} corners the finite-strain solve ends "
                          f"({big.reason[lost[0]].split(':', 1)[0]}) where small strain answers, so small strain "
                          f"is far outside its range there ({where})")
    if not ok.any():
        raise ValueError(f"no corner of the grid runs in either kinematics ({small.reason[0] or big.reason[0]})")
    diff = float(np.nanmax(np.abs(big.u[:, :, ok] - small.u[:, :, ok]))) * 1e3
    if diff <= budget_mm:
        return "small", (f"small strain: finite strain moves the compared markers by at most {diff:.2g} mm <= the "
                         f"mesh budget {budget_mm:g} mm ({where})")
    return "finite", (f"finite strain: it moves the compared markers by up to {diff:.2g} mm > the mesh budget "
                      f"{budget_mm:g} mm ({where})")


#: what each case of the exact path solves, for the stored reason (kernels/exact.py)
EXACT_CASES = {
    "force control": "force control with one Poisson ratio: Boltzmann superposition of the creep law, "
                     "u(t) = sum_l u1_l H_l(t), one static solve per load position and Poisson ratio and the "
                     "material's creep in closed form",
    "displacement control": "displacement control with no force acting: the free nodes follow the elastic "
                            "solution of the prescribed displacements at every instant, whatever the material, "
                            "so one static solve per geometry and Poisson ratio serves every E and viscosity "
                            "(an indenter's force: that solve's reaction times the material's relaxation "
                            "modulus convolved with the push, in closed form)",
    "force and displacement control": "forces and prescribed displacements together: their superposition, "
                                      "u(t) = sum_l u1_l H_l(t) + sum_g v_g psi_g(t), one static solve per load "
                                      "and prescribed group",
}


#: the suffix kernels.correspondence_applies gives a case with a release, and what the reason says of it
RELEASED = ", released"
RELEASE_TEXT = ("the indenter's release at its lift time in closed form too: after it the released constraints "
                "act through the material's memory, each component's field (one more static solve) times the 1D "
                "model's strain after a release of its history")


class Integration(NamedTuple):
    """The plan's time integration: ``integration`` 'exact' (exact in time where a group qualifies,
    RK4 for any other) or 'rk4'; ``rk4_needed``: some group of the grid runs RK4 (its step must be
    chosen); ``cases``: the exact path's cases met ('force control', ..., and 'released' where an
    indenter is lifted); ``reason``: stored text."""

    integration: str
    rk4_needed: bool
    cases: tuple
    reason: str


#: what the plan's reason adds where quasi-static points integrate by RK4
SUBSPACE_TEXT = ("; quasi-static RK4 runs in the state's invariant subspace where it closes and repays its set-up "
                 "(kernels/subspace.py: the same steps; one point per FE problem cross-checked on the full state)")


def choose_integration(scene, model: str, form: str, fixed: dict, values: dict, asked: str) -> Integration:
    """How the sweep integrates in time: the exact path of kernels/exact.py wherever the scene's
    linear structure allows it, RK4 elsewhere (``asked`` 'auto'); RK4 alone (``asked`` 'rk4').

    Decided on the structure, not by a run: the grid's hypothesis cases (:func:`spec_cases`: every
    categorical value and both ends of every numeric axis, the offset's too) are built on the
    coarsest mesh level and each asked whether the correspondence principle holds for it
    (quasi-static, one Poisson ratio, constraints that only grow or are released once).
    ValueError where ``asked`` is
    'exact' and some case does not qualify."""
    from .scene_check import spec_cases

    sub = (SUBSPACE_TEXT if form == "quasi_static" else "")
    if asked == "rk4":
        return Integration("rk4", True, (), "RK4 for every point, set by the spec (time_integration = 'rk4')" + sub)
    coarse = scene.level_hyp(scene.mesh_levels[0]) if scene.mesh_levels and not any(
        k in fixed or k in values for k in scene.mesh_keys) else {}
    # any material of the model: the engine's models have one Poisson ratio, which is what counts
    mats = material_batch(model, E=1.0, nu=0.3, **({"C": 1.0} if model == "maxwell" else
                                                    {"C_ela": 1.0, "C_vis": 1.0} if model == "three_element" else {}))
    cases, fails = set(), []
    for hyp, off in spec_cases(scene, fixed, values):
        h = scene.check(dict(hyp, **coarse))
        ok, why = correspondence_applies(_problem(scene, h, off), mats, form)
        if ok:
            cases.add(why)
        else:
            fails.append((why, hyp))
    released = any(c.endswith(RELEASED) for c in cases)
    cases = tuple(c for c in EXACT_CASES if c in {x.removesuffix(RELEASED) for x in cases})
    if fails and (asked == "exact" or not cases):
        why, hyp = fails[0]
        # where: only where some cases qualify (else every case fails alike)
        at = ", ".join(f"{k} = {v}" for k, v in hyp.items() if k in values) if cases else ""
        msg = f"the exact path does not apply: {why}" + (f" (at {at})" if at else "")
        if asked == "exact":
            raise ValueError(msg + "; use time_integration = 'auto' (exact where it applies) or 'rk4'")
        return Integration("rk4", True, (), f"RK4 for every point: {msg}" + sub)
    text = "; ".join(EXACT_CASES[c] for c in cases) + (f"; {RELEASE_TEXT}" if released else "")
    cases = cases + (("released",) if released else ())
    if fails:
        why, hyp = fails[0]
        at = ", ".join(f"{k} = {v}" for k, v in hyp.items() if k in values)
        return Integration("exact", True, cases, f"exact in time where it applies ({text}); RK4 where it does "
                           f"not: {why}" + (f" (at {at})" if at else "") + sub)
    return Integration("exact", False, cases, f"exact in time (kernels/exact.py) for every point: {text}; no "
                       "RK4 step to choose; RK4 cross-checks one point of each group (the one it integrates in "
                       "the fewest steps) at dt_fraction")


#: the default marker error budget of the time integration (mm): a tenth of the mesh budget,
#: a fiftieth of Table I's 0.5 mm reading step
TIME_BUDGET_MM = 0.01
#: values per material axis in the time-step check (its ends and the points between)
TIME_LEVELS = 5


def _time_samples(values, model):
    """Material points that bound the grid's time error: both ends and the (geometric) middle of
    E and of each viscosity, both ends of nu. The error of a relaxation stepped at a fixed
    fraction of its stability limit peaks where its time constant is near the compared times,
    which may lie inside the grid, hence the middles."""
    def three(v):
        """Both ends and TIME_LEVELS - 2 (geometrically) spaced values between them."""
        pos = [x for x in v if x > 0]
        lo, hi = (min(pos), max(pos)) if pos else (min(v), max(v))
        inner = np.geomspace(lo, hi, TIME_LEVELS)[1:-1] if lo > 0 else np.linspace(lo, hi, TIME_LEVELS)[1:-1]
        return sorted({min(v), *map(float, inner), max(v)})

    axes = {"E": three(values["E"]), "nu": sorted({min(values["nu"]), max(values["nu"])})}
    for k in ("C", "C_ela", "C_vis"):
        if k in values:
            axes[k] = three(values[k])
    names = list(axes)
    combos, valid = list(itertools.product(*axes.values())), []
    for c in combos:
        try:          # a combination the sweep would reject (E = C_ela = 0) bounds nothing
            material_batch(model, **{n: np.array([v]) for n, v in zip(names, c)})
            valid.append(True)
        except ValueError:
            valid.append(False)
    valid = np.array(valid)
    samples = {n: np.array([c[i] for c in combos], dtype=np.float64)[valid] for i, n in enumerate(names)}
    return samples, axes, valid


def _marker_runs(prob, mats, times, obs, fraction, max_steps, substeps=1, scene=None, strain=None):
    """((n_values, P) mm, ok (P,), result): every compared marker coordinate at the frames and,
    for a scene with measured forces, every measured indenter's force at the readings' times
    times the scene's force weight (mm of marker reading error per N), so that one time budget
    holds for both as the fit weighs them; ``times`` = (t_out, frame rows, force rows); ``strain``:
    simulate's kinematics keywords (``kinematics``, ``hyperelastic``), default small strain."""
    t_out, frames, force_rows = times
    forces = scene is not None and scene.forces is not None
    res = simulate(prob, mats, t_out, form="quasi_static", observe=obs, on_unstable="flag",
                   max_steps=max_steps, safety=fraction, substeps=substeps,
                   reactions=scene.reaction_groups() if forces else (), **(strain or {}))
    ok = np.array([s == "ok" for s in res.status])
    P = res.u.shape[-1]
    parts = [(res.u[frames] * 1e3).reshape(-1, P)]
    if forces:
        parts.append((res.reaction[force_rows] * scene.force_weight()).reshape(-1, P))
    return np.concatenate(parts, axis=0), ok, res


def choose_time_step(scene, model, form, values, fixed, compared, stepping, budget_mm=TIME_BUDGET_MM,
                     strain=None):
    """(fraction, reason, estimate) of the RK4 step for a quasi-static sweep: the largest step
    (as a fraction of each point's stability limit, at most ``dt_fraction``) whose marker error,
    measured by step halving on the grid's bounding material points (:func:`_time_samples`,
    at the middle of its other axes), is within ``budget_mm``; with measured forces their error
    counts too, weighted as the fit weighs them (:func:`_marker_runs`).

    RK4's global error is O(dt^4), so u(dt) - u(dt/2) = (15/16) e(dt) (Richardson): the
    estimate is 16/15 of the halving difference, its worst over the samples. A step that
    misses the budget is shrunk by (budget / estimate)^(1/4) (with a 0.8 margin) and
    measured again. ``estimate``: {'fraction', 'error_mm' (worst sample), 'relative' (worst
    error / that sample's largest marker displacement), 'budget_mm', 'samples'}.

    ``stepping`` = (max_steps, dt_fraction) of the spec. ``strain``: the sweep's kinematics keywords
    (``{"kinematics": "finite", "hyperelastic": ...}``; default small strain): a finite-strain sweep's
    step is measured again in finite strain on the samples that bound it (:func:`_verify_finite`), where
    the equilibrium solved at every stage follows the deformation, and shrunk until they meet the budget.
    """
    max_steps, dt_fraction = stepping
    if form != "quasi_static" or model == "elastic":
        why = ("no time stepping: the elastic quasi-static response is an equilibrium per compared time"
               if model == "elastic" and form == "quasi_static" else
               f"RK4 step {dt_fraction:g} x its stability limit (the dynamic form's stability limit is far "
               "below its accuracy limit: elastic waves are resolved in time; not error-controlled)")
        return float(dt_fraction), why, None
    hyp = _first_hyp(fixed, values)
    if scene.mesh_levels is not None:
        # inertia-free with one Poisson ratio, every mode relaxes with the material's own time
        # constants: the step's relative error does not depend on the mesh, so it is measured
        # on the coarsest level (cheap), and scaled per point by its displacement
        hyp.update(scene.level_hyp(scene.mesh_levels[0]))
    hyp = scene.check(hyp)
    offs = values.get("offset_mm", [0.0])
    off = float(offs[len(offs) // 2])
    prob = _problem(scene, hyp, off)
    obs, _ = scene.observation(hyp, prob.mesh, np.asarray(compared))
    times = scene.simulation_times(hyp)         # the frames' times and any force readings'
    samples, lattice_axes, valid = _time_samples(values, model)
    mats = material_batch(model, **samples)

    def halving(m, f, kw):
        """(err mm, amp mm, ok) per sample of ``m``: 16/15 of the step-halving difference (Richardson)."""
        u1, ok1, _ = _marker_runs(prob, m, times, obs, f, max_steps, scene=scene, strain=kw)
        # every step of the first run exactly halved (dt / 2 alone may not halve a step that an
        # output time already cut short: then both runs would agree and the estimate be 0)
        u2, ok2, _ = _marker_runs(prob, m, times, obs, f, 2 * max_steps, substeps=2, scene=scene, strain=kw)
        return np.abs(u1 - u2).max(axis=0) * 16 / 15, np.abs(u2).max(axis=0), ok1 & ok2

    f = float(dt_fraction)
    tried = []
    for _ in range(8):
        err, amp, ok = halving(mats, f, None)
        if not ok.any():
            return f, (f"RK4 step {f:g} x its stability limit: no bounding sample of the grid could be "
                       "stepped to measure its time error (unstable or over max_steps)"), None
        err, amp = err[ok], amp[ok]
        q = int(np.argmax(err))
        tried.append((f, float(err[q])))
        if err[q] <= budget_mm:
            break
        f = f * min(0.5, 0.8 * (budget_mm / err[q]) ** 0.25)
    worst = {n: float(v[ok][q]) for n, v in samples.items()}
    rel = err / np.maximum(amp, 1e-300)
    worst_err, finite_note = float(err[q]), ""
    if strain:
        f, worst_err, rel, finite_note = _verify_finite(halving, mats.take(np.flatnonzero(ok)), err, amp, f,
                                                        budget_mm, strain)
    # per point, the estimate is the relative error of the lattice nodes around it (lattice_relative)
    # times its own amplitude
    rel_all = np.full(valid.size, np.nan)
    rel_valid = np.full(int(valid.sum()), np.nan)
    rel_valid[ok] = rel
    rel_all[valid] = rel_valid
    est = dict(fraction=f, error_mm=worst_err, relative=float(np.nanmax(rel_all)),
               budget_mm=budget_mm, samples=int(ok.sum()),
               lattice=dict(names=list(lattice_axes),
                            axes={k: [float(x) for x in v] for k, v in lattice_axes.items()},
                            relative=[None if not np.isfinite(r) else float(r) for r in rel_all]))
    reason = (f"RK4 step {f:.3g} x each point's stability limit (half-octave ladder): estimated marker time "
              f"error {worst_err:.2g} mm {'<=' if worst_err <= budget_mm else '>'} {budget_mm:g} mm, by step "
              f"halving on {int(ok.sum())} bounding material points of the grid (worst at "
              + ", ".join(f"{k} = {v:.3g}" for k, v in worst.items())
              + "; tried " + ", ".join(f"{a:.3g}: {b:.2g} mm" for a, b in tried) + ")" + finite_note)
    if worst_err > budget_mm:
        reason = "the budget was not met in 8 halvings; " + reason
    return f, reason, est


#: at most this many batches of samples are tried for a finite-strain solution (the first of largest error
#: and displacement; the next spread over the samples displaced less than any that collapsed)
FINITE_SCREEN_BATCHES = 4
#: bounding samples of the time-step check whose error is measured again in finite strain: those of the
#: largest small-strain error and the one of the largest displacement (where the nonlinearity is largest)
FINITE_TIME_SAMPLES = 4


def _verify_finite(halving, mats, err, amp, f, budget_mm, strain):
    """The finite-strain part of :func:`choose_time_step`: (fraction, worst error mm, relative errors per
    sample, reason note). The small-strain step check bounds the grid on every sample (a finite-strain
    sample costs a Newton solve per RK4 stage); its step is measured again by halving in finite strain on
    the :data:`FINITE_TIME_SAMPLES` samples that bound it, and shrunk (by the same rule) until they meet the
    budget too. Each sample's relative error is the larger of its small-strain one (scaled by RK4's
    (f_new / f)^4 where the step was shrunk) and the largest relative error measured in finite strain (the
    finite-strain error need not follow the small-strain one: under displacement control small strain is
    exact in time, finite strain is not).

    The samples are taken in order of small-strain error (the largest displacement's among the first); those
    with no finite-strain solution (a soft corner whose springs collapse under the load: its points fail in
    the sweep too) are passed over: the next tries spread over the samples displaced less than any that
    collapsed (collapse goes with displacement), in at most :data:`FINITE_SCREEN_BATCHES` tries, until
    FINITE_TIME_SAMPLES converge."""
    K = FINITE_TIME_SAMPLES
    order = [int(i) for i in np.argsort(err)[::-1]]
    cand = list(dict.fromkeys(order[: K - 1] + [int(np.argmax(amp))] + order))
    good, e_good, a_good, lost = [], [], [], 0
    for it in range(FINITE_SCREEN_BATCHES):
        if len(good) >= K or not cand:
            break
        need = K - len(good)
        if it == 0:
            batch = np.array(cand[:need], dtype=np.int64)
        else:       # spread over the displacements left, the least displaced among them
            by_amp = sorted(cand, key=lambda q: amp[q])
            batch = np.array([by_amp[i] for i in np.unique(np.linspace(0, len(by_amp) - 1, need).round()
                                                             .astype(np.int64))], dtype=np.int64)
        e, a, okf = halving(mats.take(batch), f, strain)
        good += [int(q) for q in batch[okf]]
        e_good += list(e[okf])
        a_good += list(a[okf])
        lost += int((~okf).sum())
        # collapse goes with displacement: a sample displaced (in small strain) at least as much as one
        # that collapsed is not tried
        cap = min([amp[q] for q in batch[~okf]], default=np.inf)
        done = set(batch.tolist())
        cand = [q for q in cand if q not in done and amp[q] < cap]
    if not good:
        return f, float(err.max()), err / np.maximum(amp, 1e-300), (
            f"; not verified in finite strain: none of the {lost} samples tried could be stepped there")
    pick = np.array(good, dtype=np.int64)
    e, a = np.array(e_good), np.array(a_good)
    f0, worst = f, float(e.max())
    rel_f = float((e / np.maximum(a, 1e-300)).max())
    tried = [(f, worst)]
    for _ in range(7):
        if worst <= budget_mm:
            break
        f = f * min(0.5, 0.8 * (budget_mm / worst) ** 0.25)
        e, a, okf = halving(mats.take(pick), f, strain)
        if not okf.any():
            break
        worst = float(e[okf].max())
        rel_f = float((e[okf] / np.maximum(a[okf], 1e-300)).max())
        tried.append((f, worst))
    scale = (f / f0) ** 4
    rel = np.maximum(err * scale / np.maximum(amp, 1e-300), rel_f)
    which = (f"{pick.size} samples ({lost} of larger error or displacement tried first have no finite-strain "
             "solution: such points fail in the sweep too)") if lost else (
        f"the {pick.size} samples of largest error and displacement")
    note = f"; in finite strain, measured again on {which}: " + ", ".join(f"{a:.3g}: {b:.2g} mm" for a, b in tried)
    return f, max(worst, float(err.max()) * scale), rel, note


#: what one task (a chunk of points) should cost: long enough that scheduling, pickling and the
#: chunk's commit are a small part of it, short enough that a Ctrl-C or a kill loses little and
#: 2 workers (or a cluster) stay balanced
TASK_SECONDS = 1.0
#: the largest share of a task's time its fixed cost (problems, factorizations) may take
FIXED_SHARE = 0.25
#: at least this many tasks per worker where the grid has the points (balance at the end)
TASKS_PER_WORKER = 4
MAX_CHUNK = 65536
#: what starting one worker process costs (interpreter, imports, JIT cache: measured ~1 s on the
#: 2-core development machine); a grid of less work than that per worker runs in-process
WORKER_START_SECONDS = 1.0
#: the RK4 batch's working memory per simulated point, in doubles per degree of freedom (state,
#: four stages, the right-hand sides and the KKT work space), and the most a task may hold
RK4_DOUBLES_PER_DOF = 16
TASK_MEMORY_BYTES = 256 * 2**20


#: seconds a point of the chunk measurement's first sample may take before the second is made smaller
COSTLY_POINT_S = 0.02
#: seconds one simulation may take (its FE problem already built) before the measurement stops there:
#: each such simulation is a task of its own, and sampling more would cost a share of a small grid
#: (a finite-strain point of the MR bar on 88 x 40 takes ~15 s; the samples evaluate up to 128 points)
COSTLY_SIMULATION_S = TASK_SECONDS
#: seconds the first run of that simulation (its FE problem built too) may take before it alone decides:
#: a problem's set-up (mesh, operators, factorizations) is seconds at most on the meshes the engine plans,
#: so a first run past this is a costly simulation already, and running it again would cost as much (the
#: 3D lever's three-element points in finite strain: 150 s each)
COSTLY_FIRST_RUN_S = 10 * COSTLY_SIMULATION_S


def choose_chunk(spec, jobs: int, clock=None):
    """Points per task for ``spec``: (chunk_size, reason, in_process).

    A spec's integer ``chunk_size`` is kept. ``"auto"`` measures the cost of the engine's
    own evaluation on the grid: two samples (4 blocks of 8 and of 128 consecutive points, 16 where the
    first costs more than COSTLY_POINT_S a point,
    spread over the grid, timed after a warm-up on the first that builds its FE problems) give a
    cost per task ``a`` and per point ``b``. They are preceded by one simulation (the points that share
    it), run twice: where the second run alone takes more than COSTLY_SIMULATION_S (or the first, with
    the problem's set-up, more than COSTLY_FIRST_RUN_S: then once), that is a task already, and the
    chunk is those points, measured no further; the chunk is the largest power of two with
    ``a + b chunk <= max(TASK_SECONDS, a / FIXED_SHARE)``, at most ``P / (TASKS_PER_WORKER jobs)`` and, for RK4,
    within ``TASK_MEMORY_BYTES``. Where the whole grid is less work than starting the
    workers (``WORKER_START_SECONDS`` each) ``in_process`` is True (and the reason says
    so): the runner does not start them. Results do not depend on the chunk
    (every point is computed by the same operations in any batch), nor on where it runs.
    """
    from .evaluate import evaluate_points
    from .fidelity import grid_data

    P = spec.n_points()
    if spec["chunk_size"] != "auto":
        return int(spec["chunk_size"]), f"{spec['chunk_size']} points per task (set in the spec)", False
    clock = time.perf_counter if clock is None else clock
    # consecutive points that differ only in trailing observation-only axes (marker placement) share one
    # simulation within a task: a chunk smaller than their block would simulate each of them again
    shared = 1
    obs_only = set(spec.scene.observation_only)
    for name, vals in reversed(list(spec.axes().items())):
        if name not in obs_only:
            break
        shared *= len(vals)
    data = grid_data(spec.data)                    # the grid's tasks run on the grid's mesh
    n = min(shared, P)
    one = spec.points_at(np.arange(n))
    t0 = clock()
    evaluate_points(data, one)                     # builds its FE problem
    first_s = clock() - t0
    if first_s > COSTLY_FIRST_RUN_S:
        one_s, what = first_s, "one simulation with its set-up"
    else:
        t0 = clock()
        evaluate_points(data, one)
        one_s, what = clock() - t0, "one simulation"
    if one_s > COSTLY_SIMULATION_S:
        return n, (f"{n} point{'s' if n > 1 else ''} per task (measured {one_s:.3g} s for {what}, "
                   f"more than a task's {TASK_SECONDS:g} s: a task per simulation"
                   + (f", the {n} points that share it" if n > 1 else "") + ")"), False
    starts = np.unique(np.linspace(0, max(P - 128, 0), 4).astype(np.int64))

    def sample(m):
        rows = np.unique(np.concatenate([np.arange(s, min(s + m, P)) for s in starts]))
        return spec.points_at(rows), rows.size

    small, n_small = sample(8)
    evaluate_points(data, small)              # warm-up: problems, factorizations, operators
    t0 = clock()
    evaluate_points(data, small)
    t1 = clock()
    # costly points (finite strain: Newton at every stage) are measured on 16 a block, not 128: the
    # measurement must not cost a tenth of the grid
    large, n_large = sample(128 if (t1 - t0) / max(n_small, 1) < COSTLY_POINT_S else 16)
    evaluate_points(data, large)
    t2 = clock()
    per_point = max((t2 - t1) - (t1 - t0), 0.0) / max(n_large - n_small, 1)
    per_task = max((t1 - t0) - per_point * n_small, 0.0)
    # a task of ~TASK_SECONDS, or where the fixed cost alone comes near that (a 3D mesh's
    # factorizations and cross-check), of 1 / FIXED_SHARE of its time: never a chunk of 1 that
    # pays the fixed cost point by point
    budget = max(TASK_SECONDS, per_task / FIXED_SHARE)
    fits = (budget - per_task) / per_point if per_point > 0 else MAX_CHUNK
    cap = max(-(-P // (TASKS_PER_WORKER * max(jobs, 1))), 1)
    limits = {"a task of ~%.3g s" % budget: fits, f"{TASKS_PER_WORKER} tasks per worker": cap,
              "the largest chunk": MAX_CHUNK}
    if spec.data.get("integration", spec["time_integration"]) != "exact" or spec["form"] != "quasi_static":
        dofs = _largest_dofs(spec)
        if dofs:
            limits[f"{TASK_MEMORY_BYTES >> 20} MB of RK4 work space"] = \
                TASK_MEMORY_BYTES / (8 * RK4_DOUBLES_PER_DOF * dofs)
    why = min(limits, key=limits.get)
    chunk = int(2 ** np.floor(np.log2(max(min(limits.values()), 1.0))))
    if chunk < shared <= P:
        chunk, why = shared, f"the {shared} points that share one simulation (marker placements observe it)"
    total = per_point * P + per_task * -(-P // chunk)
    # less work than starting the workers would cost: the runner computes it itself
    in_process = jobs > 1 and total < WORKER_START_SECONDS * jobs
    if in_process:      # no workers to balance: tasks of ~TASK_SECONDS, each paying its fixed cost once
        del limits[f"{TASKS_PER_WORKER} tasks per worker"]
        why = min(limits, key=limits.get)
        chunk = int(2 ** np.floor(np.log2(max(min(limits.values()), 1.0))))
        if chunk >= P:
            chunk, why = P, "the grid's size"
        total = per_point * P + per_task * -(-P // chunk)
    reason = (f"{chunk} points per task (measured {per_point * 1e3:.3g} ms per point + "
              f"{per_task * 1e3:.3g} ms per task; limited by {why})")
    if in_process:
        reason += f"; about {total:.2g} s of work in all, less than starting {jobs} workers: computed in-process"
    return chunk, reason, in_process


class ChunkPlan(NamedTuple):
    """How a run splits its grid into tasks, for ``jobs`` workers: part of a run's plan
    (:func:`sweep.engine.spec.plan` with ``jobs``), stored in its result file (``chunk_size``,
    ``chunk_reason``) and kept by a resume."""

    chunk_size: int          # points per task
    reason: str              # why, with the measured costs
    in_process: bool         # the grid is less work than starting the workers: no workers
    jobs: int | None         # the workers it was planned for (None: read back from a file)


def plan_chunks(spec, jobs: int) -> ChunkPlan:
    """:func:`choose_chunk` after compiling the kernels (their compile time must not enter
    the measured cost of a task)."""
    from .evaluate import warm_jit

    warm_jit()
    return ChunkPlan(*choose_chunk(spec, jobs), jobs)


def _largest_dofs(spec) -> int | None:
    """Degrees of freedom of the sweep's largest mesh (None where it cannot be told cheaply)."""
    scene = spec.scene
    hyp = dict(spec["hypotheses"])
    for k in scene.mesh_keys:
        if k in spec["grid_values"]:
            hyp[k] = max(spec["grid_values"][k])
    try:
        return scene.mesh(scene.check(hyp)).n_dofs
    except (ValueError, TypeError):
        return None


def force_mesh_error(scene, setups, values, level, mesh_by_spec: bool = False) -> dict | None:
    """The relative mesh error of the measured forces ([forces]) on the sweep's mesh, or None
    without forces: {'relative', 'levels', 'reactions_N', 'reason'}.

    An indenter's force is its static elastic reaction (E = E_REF, at each grid-end nu and at the
    largest push of every set-up) times the material's relaxation convolution (kernels/exact.py):
    the mesh enters only through that reaction, one factor for every time and material. A rigid
    indenter's contact set is the mesh's nodes under it, so the reaction does not converge
    monotonically with the cells (the indent_hold cylinder: 1.13, 1.00, 1.05, 1.00 N from 40 x 16
    to 320 x 128 cells); no Richardson order applies. The estimate is the spread instead: the
    largest change of the reaction between the sweep's level and the next two finer ones (in 2D
    the scene's levels continued by doubling the cells where they end sooner, up to 4 x 160 x 64
    cells; the previous level where no finer one is left), relative to its own value. A spec's own mesh
    (``mesh_by_spec``) is compared with the scene's levels around its cell count."""
    if scene.forces is None:
        return None
    levels = [tuple(lv) for lv in scene.mesh_levels] if scene.mesh_levels else []
    if level is None or not levels:
        return dict(relative=math.nan, levels=[], reactions_N=[], reason="not estimated: the scene has no mesh "
                    "levels (a mesh file); the forces' mesh error is unknown")
    level = tuple(int(a) for a in level)
    ladder = sorted(set(levels) | {level}, key=lambda lv: int(np.prod(lv)))
    k = ladder.index(level)
    while scene.dim == 2 and len(ladder) < k + 3 and int(np.prod(ladder[-1])) <= 160 * 64:
        ladder.append(tuple(2 * a for a in ladder[-1]))     # 2D: one static solve on a doubled mesh is cheap
    pick = ladder[k:k + 3] if k + 1 < len(ladder) else ladder[max(0, k - 1):k + 1]
    if len(pick) < 2:
        return dict(relative=math.nan, levels=[list(level)], reactions_N=[], reason="not estimated: one mesh level")
    names = {x.name for x in scene.hypotheses}
    worst, table = 0.0, []
    for fx, _, _ in setups:
        nus = sorted({float(min(values["nu"])), float(max(values["nu"]))}) if "nu" in values else \
            [float(fx.get("nu", 0.3))]
        h0 = {k: v for k, v in fx.items() if k in names}
        for nu in nus:
            reac = []
            for lv in pick:
                h = scene.check(dict(h0, **scene.level_hyp(lv)))
                prob = _problem(scene, h, 0.0)
                # the elastic reaction follows each push's history: its largest value is at a kink of
                # the histories (a handful of static solves, whatever the load cell's rate)
                t_end = float(scene.simulation_times(h)[0][-1])
                t = prob.breakpoints(t_end)
                t = t[t > 0]
                res = simulate(prob, material_batch("elastic", E=E_REF, nu=nu), t,
                               reactions=scene.reaction_groups())
                reac.append(np.abs(res.reaction[:, :, 0]).max(axis=0))      # (n_loads,) N
            reac = np.array(reac)
            ref = np.where(reac[0] > 0, reac[0], np.nan)
            spread = np.nanmax(np.abs(np.diff(reac, axis=0)) / ref[None]) if reac.shape[0] > 1 else np.nan
            table.append(reac[:, 0].tolist())
            if np.isfinite(spread) and spread > worst:
                worst = float(spread)
    lv_text = ", ".join("x".join(map(str, lv)) for lv in pick)
    return dict(relative=worst, levels=[list(lv) for lv in pick], reactions_N=table,
                reason=(f"the indenters' static reaction changes by up to {100 * worst:.2g} % between mesh levels "
                        f"{lv_text} (elastic, E = {E_REF:g} Pa, nu at the grid's ends): taken as the forces' relative "
                        "mesh error, a systematic factor on every force reading (the fit intervals include it)"))
