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


def predicted_markers(path) -> str:
    """A one-point sweep's simulated marker positions as a marker CSV (the scene's own format:
    ``trial,marker,t_s,x_mm,y_mm``, image frame, mm; ``z_mm`` at t = 0 in 3D, where it places
    a marker): the frame at t = 0 with the initial positions, then every compared frame with the
    initial image position plus the simulated displacement read along the image axes. Such a
    file is the experiment a lab will see, and it loads like one (``[markers] file``)."""
    from .model import scene_model

    with open_finished(path, ValueError) as f:
        if f["points/status"].shape[0] != 1:
            raise ValueError(f"{path} holds {f['points/status'].shape[0]} points: a prediction is one point")
        if "displacement_mm" not in f["sim"]:
            raise ValueError(f"{path} keeps no simulated displacements (/sim/displacement_mm)")
        disp = f["sim/displacement_mm"][0]                 # (n_states, n_markers, 2), object axes
        labels = [tuple(int(v) for v in x) for x in f["markers/labels"][:]]
        times = f["markers/nominal_times_s"][:]
        scene = scene_model(json.loads(f.attrs["spec_json"])["scene_source"])
    m = scene.scene.markers
    where = {lab: k for k, lab in enumerate(m.labels)}
    ex, ey = (np.asarray(a, dtype=np.float64) for a in m.axes)
    three = scene.dim == 3 and np.isfinite(m.initial_z_mm).any()
    rows = ["trial,marker,t_s,x_mm,y_mm" + (",z_mm" if three else "")]
    for j, (trial, marker) in enumerate(labels):
        x0, y0 = (float(v) for v in m.initial_image_mm[where[(trial, marker)]])
        z = f",{float(m.initial_z_mm[where[(trial, marker)]]):.6g}" if three else ""
        rows.append(f"{trial},{marker},0,{x0:.6g},{y0:.6g}{z}")
        for s, t in enumerate(times):
            d = disp[s, j]
            if not np.isfinite(d).all():
                rows.append(f"{trial},{marker},{float(t):.6g},,," if three else f"{trial},{marker},{float(t):.6g},,")
                continue
            # image axes are orthonormal object vectors: the image components are projections
            x, y = x0 + float(ex[:d.size] @ d), y0 + float(ey[:d.size] @ d)
            rows.append(f"{trial},{marker},{float(t):.6g},{x:.6g},{y:.6g}" + ("," if three else ""))
    return "\n".join(rows) + "\n"
