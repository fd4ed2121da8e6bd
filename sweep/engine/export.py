"""The best fit's deformed mesh for ParaView: the whole displacement field, not only the markers.

:func:`write_best_fit` reads a finished result file, takes a target's best refined fit (its
best grid point where the refinement was off), rebuilds that point's FE problem and
material, simulates it with the sweep's own settings (form, step fraction, exact or RK4
path) keeping every node, and writes the mesh with the displacement at each compared time
as point data (``displacement_mm_<state>``, mm, (n_nodes, 3) in 3D and 2D alike: z = 0 on a
2D mesh). ``.vtu`` and ``.xdmf`` open in ParaView; "Warp By Vector" shows the deformation.
The markers the field gives equal the sweep's (tested), so the picture is the fit.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from kernels import correspondence_applies, material_batch, simulate, simulate_exact

from .evaluate import material_arrays
from .storage import open_finished


def best_point(path, target: str) -> dict:
    """The grid axes' values of ``target``'s best refined fit (best grid point without one)."""
    with open_finished(path, ValueError) as f:
        spec = json.loads(f.attrs["spec_json"])
        names = list(spec["grid_values"])
        for kind in ("refined", "best"):
            if kind in f and target in f[kind]:
                g = f[f"{kind}/{target}"]
                rms = g["rms_mm"][:]
                if np.isfinite(rms).any():
                    r = int(np.nanargmin(rms))
                    out = {}
                    for k in names:
                        v = g[k][r]
                        out[k] = v.decode() if isinstance(v, bytes) else (v.tolist() if np.ndim(v) else float(v))
                    return out
    raise ValueError(f"{path} has no fit for target {target!r}")


def deformed_field(spec, params: dict):
    """(mesh, t_out (s), u (n_out, n_nodes, dim) m) of one point of a validated spec."""
    scene = spec.scene
    names = {h.name for h in scene.hypotheses}
    hyp = dict(spec["hypotheses"])
    hyp.update({k: v for k, v in params.items() if k in names})
    hyp = scene.check(hyp)
    off = float(params.get("offset_mm", 0.0))
    prob = scene.problem(hyp, off)
    prob = prob.with_loads(list(prob.loads) + scene.loads(hyp, [off], prob.mesh))
    mat = {k: np.atleast_1d(float(params[k])) for k in ("E", "nu", "C", "C_ela", "C_vis") if k in params}
    mats = material_batch(spec["model"], **material_arrays(spec["model"], mat, scene.plane(hyp)))
    t = scene.t_out(hyp)
    ok, _ = correspondence_applies(prob, mats, spec["form"])
    if spec.data.get("integration", spec["time_integration"]) == "exact" and ok:
        res = simulate_exact(prob, mats, t)
    else:
        res = simulate(prob, mats, t, form=spec["form"], max_steps=spec["max_steps"],
                       safety=spec.data.get("step_fraction", spec["dt_fraction"]))
    d = prob.mesh.dim
    return prob.mesh, t, res.u[:, :, 0].reshape(len(t), -1, d)


def write_point(spec, params: dict, out) -> str:
    """Write one point of a validated spec as a mesh file ``out`` (.vtu, .xdmf): point data
    ``displacement_mm_<state>`` per compared time and ``displacement_mm`` (the last one)."""
    import meshio

    mesh, t, u = deformed_field(spec, params)
    pts = mesh.nodes * 1e3
    if mesh.dim == 2:
        pts = np.column_stack([pts, np.zeros(len(pts))])
        u = np.concatenate([u, np.zeros(u.shape[:2] + (1,))], axis=2)
        cells = [("triangle", mesh.tris)]
    else:
        cells = [("tetra", mesh.tets)]
    names = spec.scene.state_names
    data = {f"displacement_mm_{n}": u[k] * 1e3 for k, n in enumerate(names)}
    field = {"displacement_mm": u[-1] * 1e3}        # the last compared state, for a quick look
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    meshio.write(str(out), meshio.Mesh(pts, cells, point_data={**field, **data}))
    return str(out)


def write_best_fit(path, out, target: str | None = None) -> str:
    """Write ``target``'s best fit of the result file ``path`` as a mesh file ``out`` (.vtu, .xdmf)."""
    from .spec import restore_spec

    with open_finished(path, ValueError) as f:
        spec = restore_spec(json.loads(f.attrs["spec_json"]))
        targets = list(f["refined"]) if "refined" in f else list(f["best"])
    if target is None:
        trial = [t for t in targets if t.startswith("trial_")]
        target = trial[0] if trial else targets[0]
    params = best_point(path, target)
    if isinstance(params.get("offset_mm"), list):
        raise ValueError(f"target {target!r} has one load offset per trial: write a trial's target instead")
    scene = spec.scene
    if scene.trial_hypotheses:        # the field of one trial's own set-up ([trials.N]) is that trial's
        if not target.startswith("trial_"):
            raise ValueError(f"target {target!r} covers trials with their own set-ups ([trials.N]): write a "
                             "trial's target (trial_<t>) instead")
        t = int(target.split("_")[1])
        (vals, _), = scene.trial_setups([t], dict(spec["hypotheses"]))
        params = dict(params, **vals)
    return write_point(spec, params, out)
