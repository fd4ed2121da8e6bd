"""No more model than a scene needs: the coarsest mesh within the error budget, chosen per sweep.

The marker error of a mesh level is measured on the scene's elastic quasi-static
response at the grid's middle modulus and largest Poisson ratio (locking is worst
there), against a Richardson extrapolation of the two finest levels. The elastic
response is algebraic (one KKT solve per comparison time, no time stepping), so the
check costs a few static solves; the viscous models share its spatial operator (with
one Poisson ratio their field is the elastic one scaled by J(t)), so its error is theirs.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from kernels import material_batch, simulate

ERROR_BUDGET_MM = 0.1     # a fifth of Table I's 0.5 mm reading step


def _markers_mm(scene, hyp, offset_mm, E, nu):
    prob = scene.problem(hyp, offset_mm)
    prob = prob.with_loads(list(prob.loads) + scene.loads(hyp, [offset_mm], prob.mesh))
    res = simulate(prob, material_batch("elastic", E=E, nu=nu), scene.t_out(hyp),
                   observe=scene.observation(hyp, prob.mesh))
    return res.u[:, :, 0] * 1e3, prob.mesh.h_max() * 1e3


@lru_cache(maxsize=64)
def _choose(scene_name, hyp_items, offset_mm, E, nu):
    from sweep.scenes import SCENES

    scene = SCENES[scene_name]
    hyp = dict(hyp_items)
    levels = scene.facts["mesh_levels"]
    vals = []
    for nx, ny in levels:
        h = dict(hyp, nx=nx, ny=ny)
        vals.append(_markers_mm(scene, scene.check(h), offset_mm, E, nu))
    p = 2.0                                   # P1 in displacement (observed 1.85-1.93, study)
    ref = vals[-1][0] + (vals[-1][0] - vals[-2][0]) / (2**p - 1)
    errs = [float(np.abs(v[0] - ref).max()) for v in vals[:-1]]
    ok = [i for i, e in enumerate(errs) if e <= ERROR_BUDGET_MM]
    i = ok[0] if ok else len(errs) - 1
    nx, ny = levels[i]
    reason = (f"mesh {nx} x {ny} ({hyp['pattern']}): the coarsest level with marker discretization "
              f"error {errs[i]:.3f} mm <= {ERROR_BUDGET_MM} mm (errors by level "
              + ", ".join(f"{a}x{b}: {e:.3f}" for (a, b), e in zip(levels, errs))
              + f" mm, against a Richardson reference from {levels[-2]} and {levels[-1]}; checked on the "
              f"elastic response at E = {E:.4g} Pa, nu = {nu})")
    if not ok:
        reason = "no level met the budget; the finest checked level is used. " + reason
    return int(nx), int(ny), reason


def choose_mesh(scene, hyp: dict, values: dict):
    """(nx, ny, reason) for a sweep whose spec leaves the mesh to the engine."""
    E = values["E"]
    pos = [e for e in E if e > 0] or [1e4]
    E_mid = float(np.sqrt(min(pos) * max(pos)))
    nu = float(max(values["nu"]))
    h = {k: (v[0] if isinstance(v, list) else v) for k, v in hyp.items()}
    for k, v in values.items():
        if k in h:
            h[k] = v[len(v) // 2]
    off = float(values.get("offset_mm", [0.0])[len(values.get("offset_mm", [0.0])) // 2])
    key = tuple(sorted((k, v) for k, v in h.items() if k not in ("nx", "ny")))
    return _choose(scene.name, key, off, E_mid, nu)
