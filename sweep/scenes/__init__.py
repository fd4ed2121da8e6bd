"""Experiments as data: the scene-file format and the shipped scene files.

A scene file (TOML, see :mod:`sweep.scenes.format` and the README's "Scene files")
describes one experiment: the object, its supports, the loads and their time
histories, the marker data file, and the hypotheses a sweep may vary. The seed
paper's two experiments ship here as ``ultrasonic.toml`` (Table I) and
``mr_bar.toml`` (Table II); a lab's own experiment is a file like them.
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np

from .format import Hypothesis, SceneDef, SceneError, load_scene_file, parse_scene, scene_from_source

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
                         f"to a scene file (.toml), got {ref!r}")
    shipped = shipped_scenes()
    if ref in shipped:
        return load_scene_file(shipped[ref])
    path = Path(ref)
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    if path.suffix.lower() != ".toml" and not path.exists():
        raise SceneError(f"scene {ref!r} is neither a shipped scene ({', '.join(sorted(shipped))}) nor "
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
        lines.append(f"  object: {o['shape']} {o['width_mm']:g} x {o['height_mm']:g} mm, thickness "
                     f"{o['thickness_mm']:g} mm; supports: "
                     + ", ".join(f"{sp['region']} {_show(sp['kind'])}" for sp in s.supports))
        lines.append("  loads: " + (", ".join(f"{ld['name']} ({ld['kind']})" for ld in s.loads) or "none"))
        m = s.markers
        states = (f"states {list(m.state_names)}" if len(m.state_names) <= 6 else
                  f"{len(m.state_names)} frames at t = {m.nominal_times_s[0]:g} to {m.nominal_times_s[-1]:g} s")
        lines.append(f"  markers: {m.measured_mm.shape[1]} in trials {list(m.trials)} ({m.markers_file_name}), "
                     f"{states}; {int(np.isnan(m.measured_mm).any(axis=2).sum())} readings missing; reading "
                     f"step {m.reading_step_mm:g} mm, resolution {m.resolution_mm:g} mm")
        for h in s.hypotheses:
            allowed = list(h.choices) if h.choices is not None else f"[{h.bounds[0]:g}, {h.bounds[1]:g}] {h.unit}"
            lines.append(f"  - {h.name} = {h.default!r}, allowed {allowed}".rstrip())
            if h.doc:
                lines.append(f"      {h.doc}")
    return "\n".join(lines)


def _show(x):
    from .format import Ref
    return f"{{hypothesis {', '.join(x.names)}}}" if isinstance(x, Ref) else str(x)
