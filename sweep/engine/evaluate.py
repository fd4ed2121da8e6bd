"""Evaluate sweep points: group them by shared FE problem, simulate in batches, observe markers.

This is what a worker runs on a chunk of points. Points that share the mesh,
constraints and Poisson ratio share one :class:`kernels.FEProblem` (assembly and
KKT factorizations, cached per process); points that differ only in
observation-only hypotheses (where the markers sit) share one simulation.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from typing import NamedTuple

import numpy as np

from kernels import (SimulationResult, correspondence_applies, marker_misfit, material_batch, material_faults,
                     simulate, simulate_exact, stability)
from kernels.exact import reactions_in_closed_form

from . import caches, gravity
from .estimates import lattice_relative
from .model import plane_stress_equivalent, reaction_group, scene_model, strain_keywords

STATUS_PENDING, STATUS_OK, STATUS_UNSTABLE, STATUS_REJECTED = 0, 1, 2, 3
STATUS_NAMES = ("pending", "ok", "unstable", "rejected")

def cached_problem(scene, hyp: dict, offset_mm: float):
    """scene.problem(hyp, offset_mm), built once per process (:data:`caches.PROBLEMS`)."""
    key = (scene.digest,) + scene.problem_key(hyp, offset_mm)
    return caches.PROBLEMS.get(key, lambda: scene.problem(hyp, offset_mm))


def material_arrays(model: str, params: dict, plane: str):
    """MaterialBatch kwargs for a set of points (all moduli in Pa, viscosities in Pa s)."""
    E = np.asarray(params["E"], dtype=np.float64)
    nu = np.asarray(params["nu"], dtype=np.float64)
    visc = {k: np.asarray(params[k], dtype=np.float64) for k in ("C", "C_ela", "C_vis") if k in params}
    if plane == "stress":   # plane stress = plane strain with transformed constants, per element
        E, nu_t = plane_stress_equivalent(E, nu)
        visc = {k: plane_stress_equivalent(v, np.asarray(params["nu"]))[0] for k, v in visc.items()}
        nu = nu_t
    return dict(E=E, nu=nu, **visc)


def _scalar(v):
    """A hypothesis value as the scene checks it: text stays text, numbers become float."""
    return v if isinstance(v, str) else float(v)


def row_codes(columns, n: int):
    """Equal rows of ``columns`` [(n,) arrays] share one code: (codes (n,), first (k,)).

    ``first[c]`` is the first row of code c; codes follow the sorted order of the rows'
    values (the same for any chunking of the rows). One array pass per column.
    """
    code = np.zeros(n, dtype=np.int64)
    for col in columns:
        _, inv = np.unique(np.asarray(col), return_inverse=True)
        _, code = np.unique(code * (int(inv.max()) + 1 if n else 1) + inv.reshape(-1), return_inverse=True)
    _, first, code = np.unique(code, return_index=True, return_inverse=True)
    return code.reshape(-1), first


def cached_observation(scene, hyp: dict, mesh, compared):
    """scene.observation(hyp, mesh, compared), built once per process
    (:data:`caches.OBSERVATIONS`); a ValueError is returned, not raised."""
    def make():
        try:
            return scene.observation(hyp, mesh, compared)
        except ValueError as exc:
            return exc

    key = (scene.digest, tuple(sorted(hyp.items())), compared.tobytes())
    return caches.OBSERVATIONS.get(key, make)


def compared_mask(spec: dict) -> np.ndarray:
    """(n_obs,) bool: the scene's marker columns a spec's data compares."""
    scene = scene_model(spec["scene_source"])
    return np.array([t in spec["trials"] and m in spec["markers"] for t, m in scene.labels()])


def evaluate_points(spec: dict, params: dict, crosscheck: bool = True, run: str | None = None,
                    scene=None) -> dict:
    """Simulate the points ``params`` ({name: (n,) array}) of a validated spec's ``data``.

    Returns a dict of arrays: status (n,) int8, reason (n,) str, disp_mm
    (n, n_states, n_markers_total, 2), with measured forces ([forces]) force_N
    (n, n_force_times, n_series) (the force each record's indenter presses with, N, at the
    record's trial's run), seconds (n,), dt (n,), n_steps (n,), integrator,
    crosscheck (largest marker difference exact vs RK4, mm, on one simulation of each exact
    group: the one RK4 integrates in the fewest steps), mesh_error and time_error (mm). Never raises for a bad point: it is
    'rejected' or 'unstable' with a reason.

    The work is array work per group of points that share one FE problem: each distinct
    combination of hypotheses is checked once, each distinct material once, each group
    simulates its distinct (material, offset) pairs in one batch observed at every
    marker placement of the group at once (a stacked operator), and the points'
    displacements, statuses and error estimates are gathered from it by indexing.

    ``crosscheck``: run one simulation of each exact group by RK4 too, once per FE problem and
    ``run`` (a run's identity; default the spec's) in a process (:data:`caches.CROSSCHECKED`; the grid's check of
    the exact path, stored per point). A refinement's or an analysis' evaluations, one or a
    few points each at ever new parameters, leave it out: on the default sweep it was 22 of
    the refinement's 36 s, and the grid's groups have already checked the path.

    ``scene``: the spec's scene read at other times (:meth:`SceneModel.observed_at`, a figure's
    path between the frames); default the spec's own.
    """
    scene = scene if scene is not None else scene_model(spec["scene_source"])
    if scene.trial_hypotheses:
        given = [k in params for k in scene.per_trial_names()]
        if not any(given):
            return _by_trial_setup(scene, spec, params, crosscheck, run)
        if not all(given):      # some but not all: every trial would run at them, silently
            raise ValueError(f"points give {[k for k, g in zip(scene.per_trial_names(), given) if g]} but not "
                             f"every hypothesis the scene's trials fix for themselves {scene.per_trial_names()}")
    model, form = spec["model"], spec["form"]
    compared = compared_mask(spec)
    cols = {k: np.asarray(v) for k, v in params.items()}
    names = list(cols)
    n = len(cols[names[0]])
    hyp_names = {h.name for h in scene.hypotheses}
    hyp_cols = [k for k in names if k in hyp_names]
    mat_names = [k for k in ("E", "nu", "C", "C_ela", "C_vis") if k in cols]
    n_states = len(scene.state_names)
    n_obs = len(scene.labels())
    out = dict(status=np.full(n, STATUS_REJECTED, np.int8), reason=np.array([""] * n, dtype=object),
               disp_mm=np.full((n, n_states, n_obs, 2), np.nan), seconds=np.zeros(n),
               dt=np.full(n, np.nan), n_steps=np.zeros(n, np.int64),
               integrator=np.zeros(n, np.int8), crosscheck=np.full(n, np.nan),
               mesh_error=np.full(n, np.nan), time_error=np.full(n, np.nan))
    if scene.forces is not None:
        out["force_N"] = np.full((n, scene.force_times().size, len(scene.force_series())), np.nan)
    if n == 0:
        return out
    # error estimates per point: the sweep's relative errors (choices) times the point's own
    # largest compared marker displacement
    mesh_est = spec.get("mesh_estimate")
    mesh_rel = np.full(n, np.nan) if not mesh_est else lattice_relative(
        mesh_est, {k: cols[k].astype(np.float64) for k in mesh_est.get("lattice", {}).get("axes", {})}, n)
    time_est = spec.get("time_estimate")
    time_rel = np.full(n, np.nan) if time_est is None else lattice_relative(
        time_est, {k: cols[k].astype(np.float64) for k in time_est.get("lattice", {}).get("axes", {})}, n)
    step_fraction = spec.get("step_fraction", spec["dt_fraction"])
    offsets = cols["offset_mm"].astype(np.float64)

    # each distinct combination of hypothesis values is checked once
    combo, first = row_codes([cols[k] for k in hyp_cols], n)
    checked = []
    for i in first:
        hyp = dict(spec["hypotheses"])
        hyp.update({k: _scalar(cols[k][i]) for k in hyp_cols})
        try:
            checked.append(scene.check(hyp))
        except ValueError as exc:
            checked.append(exc)
    # groups: points that share one FE problem (the offset too where it moves constraints)
    off_code, _ = row_codes([offsets], n)
    key_code, combo_group = {}, np.full(len(checked), -1, np.int64)
    structural = np.zeros(len(checked), bool)
    for c, hyp in enumerate(checked):
        if isinstance(hyp, Exception):
            out["reason"][combo == c] = str(hyp)
            continue
        combo_group[c] = key_code.setdefault(scene.problem_key(hyp, 0.0), len(key_code))
        structural[c] = scene.offset_is_structural(hyp)
    group = np.where(combo_group[combo] < 0, -1,
                     combo_group[combo] * (int(off_code.max()) + 1) + np.where(structural[combo], off_code, 0))
    order = np.argsort(group, kind="stable")
    bounds = np.flatnonzero(np.diff(group[order])) + 1
    batch = Batch(scene=scene, spec=spec, model=model, form=form, step_fraction=step_fraction,
                  compared=compared, mat_names=mat_names, cols=cols, offsets=offsets, combo=combo,
                  checked=checked, mesh_rel=mesh_rel, time_rel=time_rel, crosscheck=crosscheck,
                  sweep_token=(run or hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()
                                                     ).hexdigest()) if crosscheck else "")
    for idx in np.split(order, bounds):
        if group[idx[0]] >= 0:
            _evaluate_group(batch, idx, out)
    return out


def _by_trial_setup(scene, spec: dict, params: dict, crosscheck: bool, run) -> dict:
    """:func:`evaluate_points` of a scene whose trials fix hypotheses for themselves
    ([trials.N]): every point simulated once per distinct set-up of the compared trials (its
    values added as point columns, so each set-up is its own FE problem, checked, planned and
    cached as any hypothesis value is), each trial's markers read from its own set-up's run;
    trials the spec does not compare are not simulated (their columns NaN). A point is ok where
    every set-up's run is; its reason names the set-up that failed worst, its estimates are the
    worst of them, its time and steps their sum, its integrator full-state RK4 (0) where any
    set-up took it, else the subspace (2), else the exact path (1)."""
    n = len(next(iter(params.values())))
    labels = scene.labels()
    out = None
    rank = {0: 0, 2: 1, 1: 2}                 # which integrator code a point reports: the least exact
    for vals, trials in scene.trial_setups(list(spec["trials"]), dict(spec["hypotheses"])):
        extra = {k: np.full(n, v, dtype=object if isinstance(v, str) else np.float64) for k, v in vals.items()}
        res = evaluate_points(dict(spec, trials=sorted(trials)), dict(params, **extra), crosscheck, run, scene)
        cols = [c for c, (t, _) in enumerate(labels) if t in trials]
        bad = res["status"] != STATUS_OK
        res["reason"] = np.where(bad, np.array([f"{scene.setup_label(vals, trials)}: {r}" for r in res["reason"]],
                                               dtype=object), res["reason"])
        series = [j for j, (t, _) in enumerate(scene.force_series()) if t in trials]
        if out is None:
            out = {k: np.array(v, copy=True) for k, v in res.items()}
            out["disp_mm"][:] = np.nan
            out["disp_mm"][:, :, cols] = res["disp_mm"][:, :, cols]
            if "force_N" in out:
                out["force_N"][:] = np.nan
                out["force_N"][:, :, series] = res["force_N"][:, :, series]
            continue
        out["disp_mm"][:, :, cols] = res["disp_mm"][:, :, cols]
        if "force_N" in out:
            out["force_N"][:, :, series] = res["force_N"][:, :, series]
        worse = res["status"] > out["status"]
        out["reason"] = np.where(worse, res["reason"], out["reason"])
        out["status"] = np.maximum(out["status"], res["status"]).astype(np.int8)
        with np.errstate(invalid="ignore"):
            for k in ("mesh_error", "time_error", "crosscheck"):
                out[k] = np.fmax(out[k], res[k])
            out["dt"] = np.fmin(out["dt"], res["dt"])
        out["seconds"] = out["seconds"] + res["seconds"]
        out["n_steps"] = out["n_steps"] + res["n_steps"]
        pick = np.vectorize(rank.get)(res["integrator"]) < np.vectorize(rank.get)(out["integrator"])
        out["integrator"] = np.where(pick, res["integrator"], out["integrator"]).astype(out["integrator"].dtype)
    return out


class Batch(NamedTuple):
    """What every group of one :func:`evaluate_points` call shares: the sweep's set-up and the
    batch's per-point columns (all (n,) arrays over the batch's points)."""

    scene: object            # SceneModel
    spec: dict
    model: str
    form: str
    step_fraction: float     # RK4 step as a fraction of each point's stability limit
    compared: np.ndarray     # (n_obs,) bool, the compared marker columns
    mat_names: list          # the material parameters present in cols
    cols: dict               # {parameter: (n,) values}
    offsets: np.ndarray      # (n,) load offset, mm
    combo: np.ndarray        # (n,) row of each point's hypothesis combination in ``checked``
    checked: list            # checked hypothesis dicts (or the ValueError a combination gave)
    mesh_rel: np.ndarray     # (n,) relative mesh error of each point (NaN: not estimated)
    time_rel: np.ndarray     # (n,) relative time error of each point
    crosscheck: bool         # RK4 cross-check of one simulation of each exact group
    sweep_token: str         # the sweep's identity: each problem is cross-checked once per sweep


def _evaluate_group(batch: Batch, idx, out):
    """Points ``idx`` (sharing one FE problem) into ``out``; see :func:`evaluate_points`."""
    import scipy.sparse as sp

    scene, spec, model, form, step_fraction, compared, mat_names, cols, offsets, combo, checked, mesh_rel, \
        time_rel, crosscheck, _ = batch

    t0 = time.perf_counter()
    n_states, n_obs = out["disp_mm"].shape[1:3]
    hyp0 = checked[combo[idx[0]]]
    try:
        base = cached_problem(scene, hyp0, float(offsets[idx[0]]))
    except ValueError as exc:
        out["reason"][idx] = f"scene: {exc}"
        return
    plane = scene.plane(hyp0)
    # one simulation per distinct (material, offset); observation-only hypotheses share it
    sim, sim_first = row_codes([cols[k][idx] for k in mat_names] + [offsets[idx]], idx.size)
    sel = idx[sim_first]
    faulty = material_faults(model, **material_arrays(model, {k: cols[k][sel] for k in mat_names}, plane))
    for c in np.flatnonzero(faulty):           # the rare refused material, alone for its message
        try:
            material_batch(model, **material_arrays(model, {k: cols[k][sel[[c]]] for k in mat_names}, plane))
            msg = "refused"
        except ValueError as exc:
            msg = str(exc)
        out["reason"][idx[sim == c]] = f"material: {msg}"
    good = np.flatnonzero(~faulty)
    if good.size == 0:
        return
    gsel = sel[good]
    pos = np.full(sel.size, -1)
    pos[good] = np.arange(good.size)
    gp = pos[sim]                                 # each point's column in the batch (-1: refused)
    live = idx[gp >= 0]
    gp_live = gp[gp >= 0]
    mats = material_batch(model, **material_arrays(model, {k: cols[k][gsel] for k in mat_names}, plane))
    # every marker placement of the group observed at once: a stacked operator
    combos = np.unique(combo[live])
    obs_of_combo, blocks, placement = {}, [], {}
    for c in combos:
        h = checked[c]
        okey = tuple(h[k] for k in scene.observation_only)
        if okey not in placement:
            placement[okey] = cached_observation(scene, h, base.mesh, compared)
            if not isinstance(placement[okey], Exception):
                blocks.append(okey)
        obs_of_combo[c] = okey
    stack = sp.vstack([placement[k][0] for k in blocks], format="csr") if blocks else None
    row0 = {k: 2 * n_obs * b for b, k in enumerate(blocks)}
    offs, off_col = np.unique(offsets[gsel], return_inverse=True)
    try:
        loads = scene.loads(hyp0, offs, base.mesh)           # one column per distinct offset
        # the frames' times and the force readings' (ValueError for frame times out of order)
        t_out, frame_rows, force_rows = scene.simulation_times(hyp0)
        reactions = scene.reaction_groups()
        kin = spec.get("kinematics_used", "small")
        large = strain_keywords(model, kin, spec.get("hyperelastic", "neo_hookean"))
        rk4 = lambda pr, m, subspace=True: simulate(pr, m, t_out, form=form, observe=stack, on_unstable="flag",
                                                    max_steps=spec["max_steps"], safety=step_fraction,
                                                    subspace=subspace, reactions=reactions, **large)
        per_offset = base.with_loads(list(base.loads) + loads)     # the load columns of distinct offsets
        exact = (spec.get("integration", spec["time_integration"]) == "exact" and stack is not None and not large
                 and correspondence_applies(per_offset, mats, form)[0]
                 and reactions_in_closed_form(per_offset, reactions)[0])
        if stack is None:
            res = None
        elif exact:
            # the closed-form fast path: one static solve per (offset, nu) and prescribed group,
            # checked against RK4 on one simulation of the group
            res = simulate_exact(per_offset, mats, t_out, observe=stack, load_column=off_col, reactions=reactions)
            diff_mm, checked_col = np.nan, 0
            # once per FE problem, sweep and process: every chunk of a grid meets the same problems
            ckey = (batch.sweep_token, scene.problem_key(hyp0, float(offsets[idx[0]])))
            if crosscheck and caches.CROSSCHECKED.first(ckey):
                # the group's material that RK4 integrates in the fewest steps (the largest stable
                # step): the check is of the exact path on this geometry, which any material shows,
                # and the stiffest one of a wide grid costs thousands of steps
                # (on the distinct materials: the batch repeats each at every offset of the group)
                fields = np.stack([mats.E, mats.C_ela, mats.C_vis, mats.nu_ela, mats.nu_vis1, mats.nu_vis2], axis=1)
                _, first_col = np.unique(fields, axis=0, return_index=True)
                first_col.sort()
                dt_stable = stability(per_offset, mats.take(first_col), form, float(t_out[-1]))[1]
                checked_col = int(first_col[int(np.argmax(dt_stable))])
                check = rk4(base.with_loads(list(base.loads) + [_column(ld, off_col[[checked_col]])
                                                                for ld in loads]), mats.take([checked_col]),
                            subspace=False)       # the plain RK4: the reference both fast paths answer to
                diff_mm = float(np.abs(check.u[..., 0] - res.u[..., checked_col]).max()) * 1e3 \
                    if check.status[0] == "ok" else np.nan
                base.release_kkt()        # the RK4 factors served the check only (MBs per problem)
        elif form == "quasi_static":
            # by offset, each with its loads shared: RK4 runs in the invariant subspace of one load
            # set (kernels/subspace.py) where it closes, the rest on the full state as before
            res = _rk4_by_offset(rk4, base, loads, off_col, mats)
            sub = np.flatnonzero(res.subspace_dim > 0)
            diff_mm, checked_col = np.nan, -1
            # its own key: a problem with exact groups too gets both checks
            ckey = (batch.sweep_token, scene.problem_key(hyp0, float(offsets[idx[0]])), "subspace")
            if sub.size and crosscheck and caches.CROSSCHECKED.first(ckey):
                # one point of the problem on the full state too: the subspace's own check, stored as
                # the exact path's is (its fewest-steps point: the difference is round-off at any)
                checked_col = int(sub[np.argmax(res.dt[sub])])
                check = rk4(base.with_loads(list(base.loads) + [_column(ld, off_col[[checked_col]])
                                                                for ld in loads]), mats.take([checked_col]),
                            subspace=False)
                diff_mm = float(np.abs(check.u[..., 0] - res.u[..., checked_col]).max()) * 1e3 \
                    if check.status[0] == "ok" and res.status[checked_col] == "ok" else np.nan
        else:
            res = rk4(base.with_loads(list(base.loads) + [_column(ld, off_col) for ld in loads]), mats)
    except ValueError as exc:
        out["reason"][live] = f"simulation refused: {exc}"
        return
    if gravity.applies(scene) and res is not None:
        why = gravity.refusal(scene, base, model)
        if why:
            out["reason"][live] = f"scene: {why}"
            return
        if gravity.flows(model):         # the creep under the object's own weight after frame 0
            pkey = scene.problem_key(hyp0, float(offsets[idx[0]]))
            for nu in np.unique(mats.nu_ela):
                q = np.flatnonzero(mats.nu_ela == nu)
                u1 = gravity.unit_field(scene, base, float(nu), stack, pkey)
                tf = gravity.time_factor(scene, model, t_out, mats.E[q], mats.C_ela[q], mats.C_vis[q])
                res.u[:, :, q] += u1[None, :, None] * tf[:, None, :]
    spent = time.perf_counter() - t0
    out["seconds"][live] = spent / idx.size
    out["integrator"][live] = 1 if exact else 0
    if res is not None and not exact:
        out["integrator"][live[res.subspace_dim[gp_live] > 0]] = 2
    if res is None:                      # no marker placement of the group lies in the object
        for c in combos:
            out["reason"][live[combo[live] == c]] = f"scene: {placement[obs_of_combo[c]]}"
        return
    if exact or (form == "quasi_static" and checked_col >= 0):
        out["crosscheck"][live[gp_live == checked_col]] = diff_mm
    out["dt"][live] = res.dt[gp_live]
    out["n_steps"][live] = res.n_steps[gp_live]
    status = np.asarray(res.status, dtype=object)
    reason = np.asarray(res.reason, dtype=object)
    for c in combos:
        pts = combo[live] == c
        q, g = live[pts], gp_live[pts]
        okey = obs_of_combo[c]
        if okey not in row0:
            out["reason"][q] = f"scene: {placement[okey]}"
            continue
        st = status[g]
        refused = st == "refused"
        out["reason"][q[refused]] = reason[g[refused]]
        unstable = ~refused & (st != "ok")
        out["status"][q[unstable]] = STATUS_UNSTABLE
        out["reason"][q[unstable]] = reason[g[unstable]]
        ok = st == "ok"
        q, g = q[ok], g[ok]
        if q.size == 0:
            continue
        r = row0[okey]
        d = np.moveaxis(res.u[frame_rows, r:r + 2 * n_obs][:, :, g], 2, 0).reshape(q.size, n_states, n_obs, 2) * 1e3
        if "force_N" in out:          # each record's indenter, at this run (every trial of the set-up)
            which = [reactions.index(reaction_group(ld)) for _, ld in scene.force_series()]
            F = np.moveaxis(scene.pressing_force(res.reaction[force_rows][:, which][:, :, g]), 2, 0) + 0.0
            # a reading at t = 0 is of the rest state, as marker frame 0 is: before anything moves, no
            # force (the run's outputs take the value just after each instant, a push's start included)
            F[:, scene.force_times() == 0.0] = 0.0
            out["force_N"][q] = F
        d[:, :, ~placement[okey][1]] = np.nan     # uncompared markers outside the object: not observed
        out["disp_mm"][q] = d
        out["status"][q] = STATUS_OK
        amp = np.fmax.reduce(np.abs(d[:, :, compared]).reshape(q.size, -1), axis=1) if compared.any() \
            else np.full(q.size, np.nan)
        out["mesh_error"][q] = mesh_rel[q] * amp
        # stepped by RK4 (a recorded step): the sweep's relative time error; else exact in time
        stepped = np.isfinite(res.dt[g]) & (not exact)
        out["time_error"][q] = np.where(stepped, time_rel[q] * amp, 0.0)


def _rk4_by_offset(rk4, base, loads, off_col, mats):
    """``rk4`` of each distinct offset's points with that offset's load columns shared by them (one
    column: what the invariant subspace needs), merged into one result in the points' order."""
    if off_col.size == 0:
        return rk4(base.with_loads(list(base.loads) + [_column(ld, off_col) for ld in loads]), mats)
    parts = []
    for o in range(int(off_col.max()) + 1):
        sel = np.flatnonzero(off_col == o)
        if sel.size:
            parts.append((sel, rk4(base.with_loads(list(base.loads) + [_column(ld, [o]) for ld in loads]),
                                   mats.take(sel))))
    if len(parts) == 1:
        return parts[0][1]
    first = parts[0][1]
    P = off_col.size
    merged = {}
    for name in (f.name for f in dataclasses.fields(SimulationResult) if f.name not in ("t", "u", "reason",
                                                                                           "reaction")):
        a = np.empty(P, dtype=getattr(first, name).dtype)        # every per-point field
        for sel, r in parts:
            a[sel] = getattr(r, name)
        merged[name] = a
    u = np.empty(first.u.shape[:2] + (P,))
    reaction = np.empty(first.reaction.shape[:2] + (P,))
    reason = [""] * P
    for sel, r in parts:
        u[..., sel] = r.u
        reaction[..., sel] = r.reaction
        for q, why in zip(sel, r.reason):
            reason[q] = why
    return SimulationResult(first.t, u, reason=reason, reaction=reaction, **merged)


def _column(load, columns):
    """``load`` with one f0 column per point: column ``columns[q]`` of the distinct ones."""
    return load.columns(columns)


def force_misfit(force_N, measured_N, series, trials, eps: float = 0.0, sigma_N: float = 1.0):
    """Per point (n,): (sum of squared force residuals (N^2), their count, the largest |residual| (N))
    over the records of ``trials``, each load's scale profiled out against the force mesh error
    ``eps`` as :func:`sweep.engine.objective.profiled_forces` does (one more residual per load;
    ``eps`` 0: the plain residuals); ``force_N`` (n, n_force_times, n_series), ``measured_N``
    (n_force_times, n_series) (NaN: no reading), ``series`` [(trial, load)] of each record. Summed
    along each row: a point's value is the same in any batch."""
    force_N = np.asarray(force_N, dtype=np.float64)
    n = force_N.shape[0]
    sq, cnt, mx = np.zeros(n), np.zeros(n), np.zeros(n)
    by_load: dict = {}
    for j, (t, ld) in enumerate(series):
        if t not in trials:
            continue
        have = np.isfinite(measured_N[:, j])
        mod, res = by_load.setdefault(ld, ([], []))
        mod.append(force_N[:, have, j])
        res.append(force_N[:, have, j] - measured_N[have, j][None])
    for ld in sorted(by_load):
        m = np.concatenate(by_load[ld][0], axis=1)
        r = np.concatenate(by_load[ld][1], axis=1)
        if eps > 0:
            delta = -(m * r).sum(axis=1) / ((m * m).sum(axis=1) + (sigma_N / eps) ** 2)
            r = np.concatenate([r + delta[:, None] * m, (delta * (sigma_N / eps))[:, None]], axis=1)
        sq += (r ** 2).sum(axis=1)
        np.maximum(mx, np.abs(r).max(axis=1, initial=0.0), out=mx)
        cnt += r.shape[1]
    return sq, cnt, mx


def marker_errors(disp_mm, measured_mm, labels, trials, markers, extra=None, forces=None):
    """Error metrics of simulated against measured marker displacements (mm).

    Parameters
    ----------
    disp_mm : (n, n_states, n_markers_total, 2)
    measured_mm : (n_states, n_markers_total, 2)
    labels : list of (trial, marker) per marker column
    trials, markers : which trials and marker numbers to compare

    Returns
    -------
    {target: (rms (n,), max (n,))} for each 'trial_<t>' and, with several trials,
    'joint_same_offset' (all compared markers at once), and each of ``extra``
    ({target: marker columns}, e.g. a published subset). RMS is over markers,
    x/y components and states; readings missing from the data (NaN) are skipped.

    ``forces``: (force_N (n, n_force_times, n_series), measured_N (n_force_times, n_series),
    series [(trial, load)], weight mm per N, force mesh error eps, sigma_force N) of a scene with
    measured forces (each load's scale profiled out, :func:`force_misfit`): each trial target's
    (and the joint one's) RMS and max then take its trials' force readings too, each residual times
    ``weight`` (sigma_marker / sigma_force): the RMS is sigma_marker sqrt(chi^2 / n_readings), the
    chi-square of markers and forces in mm of marker reading error (published targets: markers only).
    """
    per = {f"trial_{t}": [c for c, (tt, m) in enumerate(labels) if tt == t and m in markers] for t in trials}
    if len(trials) > 1:
        per["joint_same_offset"] = sum(per.values(), [])
    per.update({name: [int(c) for c in cols] for name, cols in (extra or {}).items()})
    # each compared column reduced once (kernels.marker_misfit), every target combined from those
    # column by column, in the columns' order: elementwise, so a point's value is the same in any
    # batch (a BLAS product's summation order follows the batch's shape)
    used = sorted({c for cols in per.values() for c in cols})
    at = {c: j for j, c in enumerate(used)}
    disp = np.ascontiguousarray(disp_mm, dtype=np.float64)
    n = disp.shape[0]
    sq, count, largest = (np.empty((len(used), n)) for _ in range(3))
    marker_misfit(disp, np.ascontiguousarray(measured_mm, dtype=np.float64), np.array(used, dtype=np.int64),
                  sq, count, largest)
    out = {}
    of_trials = {f"trial_{t}": [t] for t in trials}
    if len(trials) > 1:
        of_trials["joint_same_offset"] = list(trials)
    for name, cols in per.items():
        total, m, mx = np.zeros(n), np.zeros(n), np.zeros(n)
        for c in cols:
            total += sq[at[c]]
            m += count[at[c]]
            np.maximum(mx, largest[at[c]], out=mx)
        if forces is not None and name in of_trials:
            f_N, meas_N, series, weight, eps, sigma_N = forces
            fs, fc, fm = force_misfit(f_N, meas_N, series, of_trials[name], eps, sigma_N)
            total += weight**2 * fs
            m += fc
            np.maximum(mx, weight * fm, out=mx)
        with np.errstate(invalid="ignore", divide="ignore"):
            rms = np.sqrt(total / m)
        out[name] = (np.where(m > 0, rms, np.nan), np.where(m > 0, mx, np.nan))
    return out


def rms_max(r, axis=-1):
    """(RMS, max |r|) over ``axis`` of residuals ``r`` (mm), skipping missing readings (NaN).

    A point not simulated has NaN everywhere and gets NaN; a measured value missing
    from the data leaves a NaN that is skipped.
    """
    r = np.asarray(r, dtype=np.float64)
    valid = np.isfinite(r)
    n = valid.sum(axis=axis)
    r0 = np.where(valid, r, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt(np.sum(r0**2, axis=axis) / n)
        mx = np.where(n > 0, np.max(np.abs(r0), axis=axis), np.nan)
    return np.where(n > 0, rms, np.nan), mx


_JIT_SECONDS: list = []


def warm_jit() -> float:
    """Compile (or load from cache) every kernel once in this process; return the seconds that took."""
    if _JIT_SECONDS:
        return _JIT_SECONDS[0]
    from kernels import (ConstraintSchedule, FEProblem, Load, edge_pressure_load, fixed_floor,
                         material_batch, rectangle_mesh, simulate)

    t0 = time.perf_counter()
    mesh = rectangle_mesh(1.0, 0.5, 2, 1)
    prob = FEProblem(mesh, 1.0, 1.0, ConstraintSchedule.always(fixed_floor(mesh)),
                     [Load("p", edge_pressure_load(mesh, 1.0, 0.0, 1.0, 1.0))])
    for model, kw in (("elastic", {}), ("maxwell", dict(C=1.0)), ("three_element", dict(C_ela=1.0, C_vis=1.0))):
        for form in ("quasi_static", "dynamic"):
            simulate(prob, material_batch(model, E=1.0, nu=0.3, **kw), [0.1], form=form)
        if model != "elastic":       # enough steps for the invariant subspace: its kernels too
            simulate(prob, material_batch(model, E=1.0, nu=0.3, **kw), [0.1], dt=1e-3)
    marker_misfit(np.zeros((1, 1, 1, 2)), np.zeros((1, 1, 2)), np.zeros(1, np.int64), np.empty((1, 1)),
                  np.empty((1, 1)), np.empty((1, 1)))
    _JIT_SECONDS.append(time.perf_counter() - t0)
    return _JIT_SECONDS[0]
