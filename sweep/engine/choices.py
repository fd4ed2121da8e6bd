"""No more model than a scene needs: the coarsest mesh within the error budget, and the
inertia-free form where inertia is measured not to matter, chosen per sweep.

Mesh: the marker error of a mesh level is measured on the scene's elastic quasi-static
response at the grid's middle modulus and largest Poisson ratio (locking is worst
there), against a Richardson extrapolation of the two finest levels. The elastic
response is algebraic (one KKT solve per comparison time, no time stepping), so the
check costs a few static solves; the viscous models share its spatial operator (with
one Poisson ratio their field is the elastic one scaled by J(t)), so its error is theirs.

Form: both forms are run at the grid's least damped corners on the coarsest mesh level,
and the marker difference at the compared times decides (:func:`choose_form`).
"""
from __future__ import annotations

import itertools
from functools import lru_cache

import numpy as np

from kernels import material_batch, simulate

from .model import scene_model

ERROR_BUDGET_MM = 0.1     # a fifth of Table I's 0.5 mm reading step
#: inertia's marker effect below which the inertia-free form is used: a tenth of the mesh budget
INERTIA_BUDGET_MM = 0.01


def _problem(scene, hyp, offset_mm):
    prob = scene.problem(hyp, offset_mm)
    return prob.with_loads(list(prob.loads) + scene.loads(hyp, [offset_mm], prob.mesh))


def _markers_mm(scene, hyp, offset_mm, E, nu, compared):
    prob = _problem(scene, hyp, offset_mm)
    obs, _ = scene.observation(hyp, prob.mesh, compared)
    res = simulate(prob, material_batch("elastic", E=E, nu=nu), scene.t_out(hyp), observe=obs)
    return res.u[:, :, 0] * 1e3, prob.mesh.h_max() * 1e3


@lru_cache(maxsize=64)
def _choose(source_key, hyp_items, offset_mm, E, nu, compared):
    scene = scene_model(_SOURCES[source_key])
    hyp = dict(hyp_items)
    levels = scene.mesh_levels
    vals = []
    for nx, ny in levels:
        h = dict(hyp, nx=nx, ny=ny)
        vals.append(_markers_mm(scene, scene.check(h), offset_mm, E, nu, np.array(compared)))
    p = 2.0                                   # P1 in displacement (observed 1.85-1.93, study)
    ref = vals[-1][0] + (vals[-1][0] - vals[-2][0]) / (2**p - 1)
    errs = [float(np.abs(v[0] - ref).max()) for v in vals[:-1]]
    ok = [i for i, e in enumerate(errs) if e <= ERROR_BUDGET_MM]
    i = ok[0] if ok else len(errs) - 1
    nx, ny = levels[i]
    reason = (f"mesh {nx} x {ny} ({scene.pattern(hyp)}): the coarsest level with marker discretization "
              f"error {errs[i]:.3f} mm <= {ERROR_BUDGET_MM} mm (errors by level "
              + ", ".join(f"{a}x{b}: {e:.3f}" for (a, b), e in zip(levels, errs))
              + f" mm, against a Richardson reference from {levels[-2]} and {levels[-1]}; checked on the "
              f"elastic response at E = {E:.4g} Pa, nu = {nu})")
    if not ok:
        reason = "no level met the budget; the finest checked level is used. " + reason
    return int(nx), int(ny), reason


_SOURCES: dict = {}


def _source_key(scene):
    _SOURCES[scene.digest] = scene.scene.source
    return scene.digest


def _first_hyp(hyp, values):
    h = {k: (v[0] if isinstance(v, list) else v) for k, v in hyp.items()}
    for k, v in values.items():
        if k in h:
            h[k] = v[len(v) // 2]
    return h


def choose_mesh(scene, hyp: dict, values: dict, compared):
    """(nx, ny, reason) for a sweep whose spec leaves the mesh to the engine.

    ``compared``: (n_obs,) bool, the markers the sweep compares.
    """
    if scene.mesh_levels is None:
        return None, None, (f"mesh read from {scene.obj['mesh_file']!r}, used as given: its "
                            "discretization error is not estimated (give a rectangle's mesh_levels "
                            "for a checked choice)")
    if not scene.mesh_is_chosen():
        return None, None, (f"mesh {scene.obj['nx']} x {scene.obj['ny']} set by the scene file, used as "
                            "given: its discretization error is not estimated (make nx, ny hypotheses, "
                            "the default, for a checked choice)")
    E = values["E"]
    pos = [e for e in E if e > 0] or [1e4]
    E_mid = float(np.sqrt(min(pos) * max(pos)))
    nu = float(max(values["nu"]))
    h = _first_hyp(hyp, values)
    off = float(values.get("offset_mm", [0.0])[len(values.get("offset_mm", [0.0])) // 2])
    key = tuple(sorted((k, v) for k, v in h.items() if k not in ("nx", "ny")))
    return _choose(_source_key(scene), key, off, E_mid, nu, tuple(bool(c) for c in compared))


def choose_form(scene, model: str, values: dict, fixed: dict, compared, max_steps: int, dt_fraction: float):
    """(form, reason): 'quasi_static' unless inertia measurably moves the markers.

    Both forms are run at the grid's corners where inertia matters most (smallest and
    largest E, largest nu, smallest viscosities: the least damped) on the scene's coarsest
    mesh level, to the compared times. If every corner's dynamic run would need more than
    ``max_steps`` RK4 steps, the dynamic form could run no point of the grid: the
    inertia-free form is used, with the single-mode estimate of what inertia changes.
    """
    hyp = _first_hyp(fixed, values)
    if scene.mesh_levels is not None:
        hyp["nx"], hyp["ny"] = scene.mesh_levels[0]
    hyp = scene.check({k: v for k, v in hyp.items()})
    E_pos = [e for e in values["E"] if e > 0]
    if not E_pos:
        return "quasi_static", "quasi-static: E = 0 everywhere, no elastic waves (pure viscous flow)"
    visc = {k: [min(values[k])] for k in ("C", "C_ela", "C_vis") if k in values}
    corners = list(itertools.product(sorted({min(E_pos), max(E_pos)}), [max(values["nu"])],
                                     *visc.values()))
    names = ["E", "nu"] + list(visc)
    cols = {n: np.array([c[i] for c in corners], dtype=np.float64) for i, n in enumerate(names)}
    offs = values.get("offset_mm", [0.0])
    off = float(offs[len(offs) // 2])
    prob = _problem(scene, hyp, off)
    obs, _ = scene.observation(hyp, prob.mesh, compared)
    t_out = scene.t_out(hyp)
    mats = material_batch(model, **cols)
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
    if model == "elastic" and diff > INERTIA_BUDGET_MM:
        return "quasi_static", (f"quasi-static: the elastic model has no damping, so its dynamic form "
                                f"oscillates about the equilibrium for ever (by up to {diff:.2g} mm at the "
                                f"compared markers, {where}), which a settled experiment does not show; its "
                                "prediction is the equilibrium. To model inertia, use maxwell or "
                                "three_element with form = 'dynamic'")
    if diff <= INERTIA_BUDGET_MM:
        return "quasi_static", (f"quasi-static: inertia moves the compared markers by at most {diff:.2g} mm "
                                f"<= {INERTIA_BUDGET_MM} mm ({where}; dynamic and inertia-free runs compared)")
    return "dynamic", (f"dynamic: inertia moves the compared markers by up to {diff:.2g} mm > "
                       f"{INERTIA_BUDGET_MM} mm ({where}; dynamic and inertia-free runs compared)")
