"""Experiments as data: the scene-file format and the shipped scene files.

A scene file (TOML, see :mod:`sweep.scenes.format` and docs/scenes.md)
describes one experiment: the object, its supports, the loads and their time
histories, the marker data file, and the hypotheses a sweep may vary. The seed
paper's two experiments ship here as ``ultrasonic.toml`` (Table I) and
``mr_bar.toml`` (Table II); a lab's own experiment is a file like them.
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np

from .format import (Hypothesis, SceneDef, SceneError, load_scene_file, parse_scene, path_kind,
                     scene_from_source, show)

__all__ = ["Hypothesis", "SceneDef", "SceneError", "describe_scenes", "load_scene", "load_scene_file",
           "parse_scene", "scene_from_source", "shipped_scenes"]


def shipped_scenes() -> dict:
    """{name: path} of the scene files shipped with the package."""
    root = Path(str(resources.files("sweep.scenes")))
    return {p.stem: p for p in sorted(root.glob("*.toml"))}


def load_scene(ref: str, base_dir=None) -> SceneDef:
    """A shipped scene by name, or a scene file by path (relative to ``base_dir``)."""
    if not isinstance(ref, str) or not ref:
        raise SceneError(f"scene must be a shipped scene's name {sorted(shipped_scenes())} or a path "
                         f"to a scene file (.toml), got {show(ref)}")
    shipped = shipped_scenes()
    if ref in shipped:
        return load_scene_file(shipped[ref])
    path = Path(ref)
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    try:
        kind = path_kind(path)
    except ValueError as exc:
        raise SceneError(f"scene {exc}") from None
    if path.suffix.lower() != ".toml" and kind == "missing":
        raise SceneError(f"scene {show(ref)} is neither a shipped scene ({', '.join(sorted(shipped))}) nor "
                         "a scene file")
    return load_scene_file(path)


def describe_scenes(paths=None) -> str:
    """Human-readable list of scene files (default: the shipped ones), their facts and hypotheses.

    Each file is validated first: a bad one raises :class:`SceneError` naming the field.
    """
    lines = []
    for path in (shipped_scenes().values() if not paths else [Path(p) for p in paths]):
        s = load_scene_file(path)
        o = s.obj
        lines.append(f"scene {s.name!r} ({path}): {s.title}")
        size = (f"{o['width_mm']:g} x {o['height_mm']:g} x {o['depth_mm']:g} mm (x, y, z; 3D)"
                + (f", tetrahedra from {o['mesh_file']!r}" if o["shape"] == "tet_mesh" else "")
                if o["shape"] in ("box", "tet_mesh") else
                f"{o['width_mm']:g} x {o['height_mm']:g} mm, thickness {o['thickness_mm']:g} mm")
        lines.append(f"  object: {o['shape']} {size}; supports: "
                     + ", ".join(f"{sp['region']} {_show(sp['kind'])}" for sp in s.supports))
        lines.append("  loads: " + ("; ".join(_load_line(ld) for ld in s.loads) or "none"))
        if o.get("mesh_levels"):
            # the finest level is the error estimate's Richardson reference, never a sweep's mesh
            # (sweep.engine.choices.choose_mesh)
            names = [" x ".join(map(str, lv)) for lv in o["mesh_levels"]]
            usable, ref = (names[:-1], f"{names[-1]} is only the reference its error is measured against; ") \
                if len(names) > 1 else (names, "")
            lines.append("  mesh: chosen per sweep from the levels " + ", ".join(usable)
                         + " (the coarsest within the sweep's marker error budget, by default a fifth of the reading step; "
                         f"{ref}a spec's mesh cells override)")
        else:
            lines.append(f"  mesh: {o['mesh_file']} as given")
        m = s.markers
        states = (f"states {list(m.state_names)}" if len(m.state_names) <= 6 else
                  f"{len(m.state_names)} frames at t = {m.nominal_times_s[0]:g} to {m.nominal_times_s[-1]:g} s")
        lines.append(f"  markers: {m.measured_mm.shape[1]} in trials {list(m.trials)} ({m.markers_file_name}), "
                     f"{states}; {int(np.isnan(m.measured_mm).any(axis=2).sum())} readings missing; reading "
                     f"step {m.reading_step_mm:g} mm, resolution {m.resolution_mm:g} mm")
        for note in m.notes:
            lines.append(f"  WARNING: {note}")
        if s.forces is not None:
            fd = s.forces
            err = (f"reading step {fd.reading_step_N:g} N" if fd.reading_step_N is not None else f"sd {fd.sigma_N:g} N")
            lines.append(f"  forces ({fd.file_name}): " + "; ".join(
                f"trial {t} {ld!r} {int(np.isfinite(fd.measured_N[:, j]).sum())} readings" for j, (t, ld) in
                enumerate(fd.series)) + f" at t = {fd.times_s[0]:g} to {fd.times_s[-1]:g} s; {err}")
        lines.append("  own weight: " + (f"applied (gravity = true) from {o['rested_s']:g} s before frame 0"
                                         if o.get("gravity") and o.get("rested_s") is not None else
                                         "applied (gravity = true) from long before frame 0" if o.get("gravity")
                                         else "not applied (gravity = false): its mass sets inertia only"))
        hyp = {h.name: h.default for h in s.hypotheses}
        pos = m.to_object(hyp)
        labels = list(m.labels)
        for t, own in s.trial_hypotheses.items():      # a trial's own set-up: its own origin
            rows = [c for c, (tt, _) in enumerate(labels) if tt == t]
            pos[rows] = m.to_object(dict(hyp, **own))[rows]
            lines.append(f"  trial {t}'s own set-up ([trials.{t}], held in its runs, never fitted): "
                         + ", ".join(f"{k} = {v}" for k, v in own.items()))
        W, H = o["width_mm"], o["height_mm"]
        out = [i for i, (x, y) in enumerate(pos) if not (-1e-9 <= x <= W * (1 + 1e-12) and -1e-9 <= y <= H * (1 + 1e-12))]
        lines.append("  initial marker positions (x, y) in mm, object frame, at the default hypotheses"
                     + (" (each trial's own set-up where it has one)" if s.trial_hypotheses else "") + ":")
        for t in m.trials:
            lines.append(f"    trial {t}: " + ", ".join(f"#{k} ({x:.1f}, {y:.1f})" for (tt, k), (x, y)
                                                    in zip(m.labels, pos) if tt == t))
        if out and o["shape"] in ("rectangle", "box"):
            lines.append("  WARNING: at the default hypotheses markers "
                         + ", ".join(f"trial {m.labels[i][0]} #{m.labels[i][1]}" for i in out)
                         + f" lie outside the {W:g} x {H:g} mm object: check markers.origin_x_mm, "
                         "origin_y_mm, x_axis, y_axis (a sweep comparing them there is refused)")
        for h in s.hypotheses:
            if h.name in ("nx", "ny", "nz") and o.get("mesh_levels"):
                continue            # the engine chooses the mesh (line above)
            allowed = list(h.choices) if h.choices is not None else f"[{h.bounds[0]:g}, {h.bounds[1]:g}] {h.unit}"
            lines.append(f"  - {h.name} = {h.default!r}, allowed {allowed}".rstrip())
            if h.doc:
                lines.append(f"      {h.doc}")
    return "\n".join(lines)


def _load_line(ld) -> str:
    """One load, its size, position and time history, as the scene file gives them."""
    keys = {"weight": ("model", "mass_g", "diameter_mm", "x_mm", "z_mm", "slice"),
            "cylinder": ("diameter_mm", "x_mm", "depth_mm", "fixed_end", "pivot_beyond_mm"),
            "point_force": ("x_mm", "y_mm", "fx_N", "fy_N"), "pressure": ("from_x_mm", "to_x_mm", "pressure_Pa")}
    parts = [f"{k} {_show(ld[k])}" for k in keys[ld["kind"]] if k in ld and not (k == "slice" and "z_mm" in ld)]
    hist = ", ".join(f"({_show(t)} s, {_show(v)})" for t, v in ld["history"])
    lift = f", lifted at {_show(ld['lift_s'])} s" if "lift_s" in ld else ""
    return f"{ld['name']} ({ld['kind']}: {', '.join(parts)}; history {hist}{lift})"


def _show(x):
    from .format import Ref
    if isinstance(x, Ref):
        extra = (f" x {x.scale:g}" if x.scale != 1.0 else "") + (f" + {x.add:g}" if x.add else "")
        return f"{{hypothesis {' + '.join(x.names)}{extra}}}"
    return f"{x:g}" if isinstance(x, float) else str(x)
