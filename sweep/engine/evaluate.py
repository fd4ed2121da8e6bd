"""Evaluate sweep points: group them by shared FE problem, simulate in batches, observe markers.

This is what a worker runs on a chunk of points. Points that share the mesh,
constraints and Poisson ratio share one :class:`kernels.FEProblem` (assembly and
KKT factorizations, cached per process); points that differ only in
observation-only hypotheses (where the markers sit) share one simulation.
"""
from __future__ import annotations

import time
from collections import OrderedDict

import numpy as np

from kernels import correspondence_applies, material_batch, simulate, simulate_exact

from .choices import time_relative
from .model import plane_stress_equivalent, scene_model

STATUS_PENDING, STATUS_OK, STATUS_UNSTABLE, STATUS_REJECTED = 0, 1, 2, 3
STATUS_NAMES = ("pending", "ok", "unstable", "rejected")

_PROBLEMS: OrderedDict = OrderedDict()     # per-process cache of FE problems
_PROBLEM_CACHE_SIZE = 16


def cached_problem(scene, hyp: dict, offset_mm: float):
    key = (scene.digest,) + scene.problem_key(hyp, offset_mm)
    if key in _PROBLEMS:
        _PROBLEMS.move_to_end(key)
        return _PROBLEMS[key]
    prob = scene.problem(hyp, offset_mm)
    _PROBLEMS[key] = prob
    if len(_PROBLEMS) > _PROBLEM_CACHE_SIZE:
        _PROBLEMS.popitem(last=False)
    return prob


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


def evaluate_points(spec: dict, params: dict) -> dict:
    """Simulate the points ``params`` ({name: (n,) array}) of a validated spec's ``data``.

    Returns a dict of arrays: status (n,) int8, reason (n,) str, disp_mm
    (n, n_states, n_markers_total, 2), seconds (n,), dt (n,), n_steps (n,).
    Never raises for a bad point: it is 'rejected' or 'unstable' with a reason.
    """
    scene = scene_model(spec["scene_source"])
    model, form = spec["model"], spec["form"]
    compared = np.array([t in spec["trials"] and m in spec["markers"] for t, m in scene.labels()])
    names = list(params)
    n = len(params[names[0]])
    hyp_names = [h.name for h in scene.hypotheses]
    n_states = len(scene.state_names)
    n_obs = len(scene.labels())
    out = dict(status=np.full(n, STATUS_REJECTED, np.int8), reason=np.array([""] * n, dtype=object),
               disp_mm=np.full((n, n_states, n_obs, 2), np.nan), seconds=np.zeros(n),
               dt=np.full(n, np.nan), n_steps=np.zeros(n, np.int64),
               integrator=np.zeros(n, np.int8), crosscheck=np.full(n, np.nan),
               mesh_error=np.full(n, np.nan), time_error=np.full(n, np.nan))
    # error estimates per point: the sweep's relative errors (choices) times the point's own
    # largest compared marker displacement
    mesh_rel = (spec.get("mesh_estimate") or {}).get("relative", np.nan)
    time_est = spec.get("time_estimate")
    time_rel = np.full(n, np.nan) if time_est is None else time_relative(
        time_est, {k: np.asarray(params[k], dtype=np.float64) for k in time_est.get("lattice", {}).get("axes", {})})
    step_fraction = spec.get("step_fraction", spec["dt_fraction"])
    groups: dict = {}
    hyps = []
    for i in range(n):
        hyp = dict(spec["hypotheses"])
        hyp.update({k: (params[k][i] if isinstance(params[k][i], str) else float(params[k][i]))
                    for k in names if k in hyp_names})
        try:
            hyp = scene.check(hyp)
        except ValueError as exc:
            out["reason"][i] = str(exc)
            hyps.append(None)
            continue
        hyps.append(hyp)
        off = float(params["offset_mm"][i])
        groups.setdefault(scene.problem_key(hyp, off), []).append(i)
    for key, idx in groups.items():
        t0 = time.perf_counter()
        hyp0 = hyps[idx[0]]
        try:
            base = cached_problem(scene, hyp0, float(params["offset_mm"][idx[0]]))
        except ValueError as exc:
            out["reason"][idx] = f"scene: {exc}"
            continue
        # one simulation per distinct (material, offset); observation-only hypotheses share it
        mat_names = [k for k in ("E", "nu", "C", "C_ela", "C_vis") if k in params]
        sim_key = [tuple(float(params[k][i]) for k in mat_names + ["offset_mm"]) for i in idx]
        uniq = list(OrderedDict.fromkeys(sim_key))
        col_of = {k: c for c, k in enumerate(uniq)}
        cols = np.array([col_of[k] for k in sim_key])
        first = np.array([idx[sim_key.index(k)] for k in uniq])
        valid = np.ones(len(uniq), dtype=bool)
        for c, i in enumerate(first):       # reject bad material points one by one
            try:
                material_batch(model, **material_arrays(model, {k: params[k][[i]] for k in mat_names},
                                                        scene.plane(hyp0)))
            except ValueError as exc:
                valid[c] = False
                for j in np.array(idx)[cols == c]:
                    out["reason"][j] = f"material: {exc}"
        good = np.flatnonzero(valid)
        if good.size == 0:
            continue
        sel = first[good]
        mats = material_batch(model, **material_arrays(model, {k: params[k][sel] for k in mat_names},
                                                       scene.plane(hyp0)))
        try:
            prob = base.with_loads(list(base.loads) + scene.loads(hyp0, params["offset_mm"][sel], base.mesh))
            t_out = scene.t_out(hyp0)      # ValueError for frame times out of order
            rk4 = lambda pr, m: simulate(pr, m, t_out, form=form, on_unstable="flag",
                                         max_steps=spec["max_steps"], safety=step_fraction)
            exact = spec["time_integration"] == "exact" and correspondence_applies(prob, mats, form)[0]
            if exact:
                # the closed-form fast path, checked against RK4 on the group's first point
                res = simulate_exact(prob, mats, t_out)
                first_prob = base.with_loads(list(base.loads) + scene.loads(
                    hyp0, params["offset_mm"][sel[:1]], base.mesh))
                check = rk4(first_prob, mats.take([0]))
                diff_mm = float(np.abs(check.u[..., 0] - res.u[..., 0]).max()) * 1e3 \
                    if check.status[0] == "ok" else np.nan
            else:
                res = rk4(prob, mats)
        except ValueError as exc:
            for j in idx:
                if valid[cols[idx.index(j)]]:
                    out["reason"][j] = f"simulation refused: {exc}"
            continue
        obs_cache = {}
        spent = time.perf_counter() - t0
        for j, c in zip(idx, cols):
            if not valid[c]:
                continue
            g = int(np.searchsorted(good, c))
            hyp = hyps[j]
            okey = tuple(hyp[k] for k in scene.observation_only)
            if okey not in obs_cache:
                try:
                    obs_cache[okey] = scene.observation(hyp, base.mesh, compared)
                except ValueError as exc:
                    obs_cache[okey] = exc
            obs = obs_cache[okey]
            out["seconds"][j] = spent / len(idx)
            out["integrator"][j] = 1 if exact else 0
            if exact and c == good[0]:
                out["crosscheck"][j] = diff_mm
            out["dt"][j] = res.dt[g]
            out["n_steps"][j] = res.n_steps[g]
            if isinstance(obs, Exception):
                out["reason"][j] = f"scene: {obs}"
                continue
            if res.status[g] == "refused":
                out["reason"][j] = res.reason[g]
                continue
            if res.status[g] != "ok":
                out["status"][j] = STATUS_UNSTABLE
                out["reason"][j] = res.reason[g]
                continue
            u = res.u[:, :, g]                                  # (n_states, n_dofs) m
            op, inside = obs
            d = (op @ u.T).T.reshape(n_states, n_obs, 2) * 1e3
            d[:, ~inside] = np.nan          # uncompared markers outside the object: not observed
            out["disp_mm"][j] = d
            out["status"][j] = STATUS_OK
            amp = float(np.nanmax(np.abs(d[:, compared]))) if compared.any() else np.nan
            out["mesh_error"][j] = mesh_rel * amp
            # stepped by RK4 (a recorded step): the sweep's relative time error; else exact in time
            out["time_error"][j] = time_rel[j] * amp if np.isfinite(res.dt[g]) and not exact else 0.0
    return out


def marker_errors(disp_mm, measured_mm, labels, trials, markers):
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
    'joint_same_offset' (all compared markers at once). RMS is over markers,
    x/y components and states; readings missing from the data (NaN) are skipped.
    """
    res = np.asarray(disp_mm) - np.asarray(measured_mm)[None]
    out = {}

    def metric(cols):
        return rms_max(res[:, :, cols, :].reshape(res.shape[0], -1))

    all_cols = []
    for t in trials:
        cols = [c for c, (tt, m) in enumerate(labels) if tt == t and m in markers]
        all_cols += cols
        out[f"trial_{t}"] = metric(cols)
    if len(trials) > 1:
        out["joint_same_offset"] = metric(all_cols)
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
