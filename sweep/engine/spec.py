"""Sweep specifications: read (JSON or TOML) and checked (:func:`read_spec`, no FE work),
planned (:func:`plan`: mesh, form and step chosen by measurement, with reasons), expanded to a grid.

A spec (all lengths in mm, moduli in Pa, viscosities in Pa s)::

    scene = "ultrasonic"              # a shipped scene (`run_sweep.py scenes`) or a scene file,
                                      # e.g. "my_block.toml" (relative to the spec file)
    model = "three_element"           # elastic | maxwell | three_element
    form = "auto"                     # quasi_static | dynamic (eq. 9) | auto (choices.choose_form)
    time_integration = "auto"         # exact in time where the scene's linear structure allows
                                      # (choices.choose_integration), RK4 elsewhere; or "rk4", "exact"
    dt_fraction = 0.25                # largest RK4 step, as a fraction of its stability limit
    mesh_error_mm = "auto"            # marker error budget of the mesh: a fifth of the scene's
                                      # reading step ("auto") or a number
    grid_mesh = "auto"                # the grid ranks on one mesh level coarser, candidates re-evaluated
                                      # on the budget mesh (choices.choose_grid_mesh); or "budget", "coarse"
    time_error_mm = "auto"            # marker error budget of the time integration (a tenth of the
                                      # mesh budget): the step is
                                      # chosen for it (choices.choose_time_step); false: step at
                                      # dt_fraction unchecked
    trials = [1, 2]
    markers = [1, 2, 3, 4, 5]
    metric = "rms"                    # ranking: rms | max (of the marker displacement error)
    top_k = 5
    chunk_size = "auto"               # points per task (and per commit): "auto" sizes tasks to ~1 s
    store = "displacements"           # per point: every marker displacement | only its "errors"
    max_steps = 200000                # points needing more RK4 steps are rejected, with the count
    [grid]                            # a value, a list, {lin = [lo, hi], n = k} or {log = [lo, hi], n = k}
    E = {log = [3e3, 3e4], n = 5}
    nu = [0.3, 0.45]
    C_ela = {log = [1e3, 1e5], n = 3}
    C_vis = {log = [1e4, 1e6], n = 3}
    offset_mm = {lin = [-4, 4], n = 5}
    marker_height_mm = [8, 12]        # scene hypotheses may be swept too
    [hypotheses]                      # scene hypotheses held fixed
    floor = "sliding"
    [refine]
    starts = 2                        # local optimisations from the best grid points (0: none)
    maxfev = 200
"""
from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sweep.scenes import SceneError, load_scene, scene_from_source
from sweep.scenes.format import Ref, check_nesting, check_parsed, read_text_file, show

from .choices import MESH_BUDGET_FRACTION, TIME_BUDGET_FRACTION, ChunkPlan
from .model import SceneModel, finite_law, scene_model
from .schema import MAX_NAME, SchemaError, SpecFields, check_fields, check_refine  # noqa: F401

MATERIAL_PARAMS = {
    "elastic": ("E", "nu"),
    "maxwell": ("E", "nu", "C"),
    "three_element": ("E", "nu", "C_ela", "C_vis"),
}
PARAM_UNITS = {"E": "Pa", "nu": "", "C": "Pa s", "C_ela": "Pa s", "C_vis": "Pa s", "offset_mm": "mm"}
TOP_KEYS = set(SpecFields.model_fields)        # declared once: sweep/engine/schema.py
#: what a result file keeps per point: every marker displacement, or only the errors (the top-k
#: points' displacements are recomputed, bit for bit, for the best fits)
STORES = SpecFields.model_fields["store"].annotation.__args__
#: P1 on one-direction diagonals locks as nu -> 0.5: on the default ultrasonic mesh its marker
#: error passes the 0.1 mm budget between nu = 0.3 and 0.45 (0.26 mm at 0.45, 1.7 mm at 0.499
#: against P2; crossed 'union_jack' stays at 0.03 mm), see `run_sweep.py study`
LOCKING_NU = {"right": 0.35, "union_jack": 0.4999}
#: P1 tetrahedra against P2 (scikit-fem) on the ultrasonic 3D block, sliding and fixed floor
#: (``benchmarks/locking_3d.py``): Kuhn's one-diagonal tets lock (30 x 12 x 30 cells: 0.10 mm at
#: nu = 0.3, 0.21 mm at 0.45, 0.65 mm at 0.49); the mirrored pattern does not (0.06-0.07 mm at
#: every nu from 0.2 to 0.49: its error is the mesh size's, not locking)
LOCKING_NU_3D = {"kuhn": 0.3, "mirrored": 0.4999}
LOCKING_ERROR_3D = {"kuhn": "0.21 mm at nu = 0.45 and 0.65 mm at 0.49 on 30 x 12 x 30 cells, against P2"}
METRICS = SpecFields.model_fields["metric"].annotation.__args__


class SpecError(ValueError):
    """A spec that cannot run; the message names the field."""


@dataclass(frozen=True)
class SweepSpec:
    """A validated, normalised, planned spec; ``canonical`` is its JSON text (hashed into
    ``digest``). ``input_digest``: the digest of the :class:`SweepInput` it was planned from
    (stored in its result file, so that a resume of the same input takes the stored plan).
    ``chunks``: how a run of it splits the grid (a :class:`~sweep.engine.choices.ChunkPlan`),
    where it was planned for a number of workers; not part of the digest, since the same
    sweep on another machine or with other workers gives the same results in other chunks."""

    data: dict
    input_digest: str | None = None
    chunks: ChunkPlan | None = field(default=None, compare=False)

    @property
    def canonical(self) -> str:
        return json.dumps(self.data, sort_keys=True, separators=(",", ":"))

    @property
    def digest(self) -> str:
        return hashlib.sha256(self.canonical.encode()).hexdigest()

    def __getitem__(self, k):
        return self.data[k]

    @property
    def scene(self) -> SceneModel:
        return scene_model(self.data["scene_source"])

    def axes(self) -> dict:
        """Grid axes in expansion order: {name: list of values}."""
        return {k: v for k, v in self.data["grid_values"].items()}

    def n_points(self) -> int:
        return int(np.prod([len(v) for v in self.data["grid_values"].values()]))

    def points(self) -> dict:
        """Every grid point: {name: array (n_points,)}; the last axis varies fastest."""
        return self.points_at(np.arange(self.n_points()))

    def points_at(self, rows) -> dict:
        """Grid points ``rows`` ((k,) ints, or a slice of the point range): {name: array (k,)}.
        A run builds each chunk's points from its rows, never the whole grid at once."""
        axes = self.data["grid_values"]
        shape = [len(v) for v in axes.values()]
        if isinstance(rows, slice):
            rows = np.arange(*rows.indices(self.n_points()))
        idx = np.unravel_index(np.asarray(rows, dtype=np.int64), shape)   # C order = product order
        out = {}
        for i, (n, vals) in enumerate(axes.items()):
            arr = np.array(vals, dtype=object if isinstance(vals[0], str) else np.float64)
            out[n] = arr[idx[i]]
        return out


#: deepest nesting a spec can need (grid.E.log = [lo, hi] is 4 levels); deeper is refused
#: before anything recurses into it
MAX_DEPTH = 8
MAX_POINTS = 50_000_000
#: beyond any soft matter (steel is 2e11 Pa; pitch flows at ~1e8 Pa s, glass near 1e20)
MAX_MODULUS, MAX_VISCOSITY = 1e12, 1e20


def load_spec_file(path) -> SweepSpec:
    """Read and plan a spec file: :func:`plan` of :func:`read_spec_file`."""
    return plan(read_spec_file(path))


def read_spec_file(path) -> SweepInput:
    """Read a spec (TOML or JSON) and check it (:func:`read_spec`); a scene file it names is
    read relative to the spec's folder. Nothing is planned."""
    path = Path(path)
    text = read_text_file(path, "spec file", SpecError)
    if not text.strip():
        raise SpecError(f"spec file {str(path)!r} is empty; a spec names a scene, a model and a grid "
                        "(README, 'Scene files: your own experiment in five minutes')")
    check_nesting(text, f"spec file {str(path)!r}", SpecError, MAX_DEPTH)
    suffix = path.suffix.lower()
    # by extension where it says, else by content: TOML first, then JSON
    readers = {".toml": ("TOML",), ".json": ("JSON",)}.get(suffix, ("TOML", "JSON"))
    errors = []
    for kind in readers:
        try:
            raw = _parse(text, kind)
            break
        except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
            errors.append(f"as {kind}: {exc}")
        except (RecursionError, MemoryError):
            raise SpecError(f"spec file {str(path)!r} nests tables or lists too deeply (a spec needs "
                            f"at most {MAX_DEPTH} levels)") from None
        except SpecError as exc:
            raise SpecError(f"spec file {str(path)!r}: {exc}") from None
    else:
        raise SpecError(f"spec file {str(path)!r} is malformed ({'; '.join(errors)}); a spec is TOML "
                        "(.toml) or JSON (.json)")
    if _depth(raw) > MAX_DEPTH:
        raise SpecError(f"spec file {str(path)!r} nests tables or lists too deeply (a spec needs at most "
                        f"{MAX_DEPTH} levels)")
    return read_spec(raw, base_dir=path.parent)


def _parse(text: str, kind: str):
    if kind == "TOML":
        return tomllib.loads(text)

    def no_duplicates(pairs):
        keys = [k for k, _ in pairs]
        dup = sorted({k for k in keys if keys.count(k) > 1})
        if dup:
            raise SpecError(f"duplicate key(s) {', '.join(show(k) for k in dup)} in one JSON object: "
                            "which one is meant is ambiguous")
        return dict(pairs)

    def no_constant(name):
        raise SpecError(f"JSON {name} is not a number a spec accepts (values must be finite)")

    return json.loads(text, object_pairs_hook=no_duplicates, parse_constant=no_constant)


def _depth(obj) -> int:
    """Nesting depth of parsed JSON/TOML, without recursion."""
    deepest, stack = 0, [(obj, 1)]
    while stack:
        node, d = stack.pop()
        deepest = max(deepest, d)
        if deepest > MAX_DEPTH:
            break
        children = node.values() if isinstance(node, dict) else node if isinstance(node, list) else ()
        stack.extend((c, d + 1) for c in children if isinstance(c, (dict, list)))
    return deepest


def _axis_length(name, value) -> int:
    """How many values a grid entry gives, checked without expanding it."""
    if isinstance(value, dict):
        n = value.get("n")
        if not _is_int(n) or n < 1:
            raise SpecError(f"grid.{name}.n must be an integer >= 1, got {show(n)}")
        return n
    return len(value) if isinstance(value, list) else 1


def _axis(name, value):
    """Expand one grid entry to a list of values."""
    if isinstance(value, dict):
        keys = set(value)
        kinds = keys & {"lin", "log"}
        if len(kinds) != 1 or keys - {"lin", "log", "n"}:
            raise SpecError(f"grid.{name}: a range is {{lin = [lo, hi], n = k}} or {{log = [lo, hi], n = k}}, "
                            f"got {show(value)}")
        kind = kinds.pop()
        rng = value[kind]
        n = value.get("n")
        if not (isinstance(rng, list) and len(rng) == 2 and all(_is_number(x) for x in rng)):
            raise SpecError(f"grid.{name}.{kind} must be [lo, hi] (two numbers), got {show(rng)}")
        if not _is_int(n) or n < 1:
            raise SpecError(f"grid.{name}.n must be an integer >= 1, got {show(n)}")
        lo, hi = float(rng[0]), float(rng[1])
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise SpecError(f"grid.{name}: range bounds must be finite")
        if n > 1 and not lo < hi:
            raise SpecError(f"grid.{name}: range [{lo}, {hi}] is empty or reversed (need lo < hi)")
        if kind == "log":
            if lo <= 0:
                raise SpecError(f"grid.{name}: a log range needs lo > 0, got {lo}")
            return [float(x) for x in np.geomspace(lo, hi, n)]
        return [float(x) for x in np.linspace(lo, hi, n)]
    vals = value if isinstance(value, list) else [value]
    if not vals:
        raise SpecError(f"grid.{name}: empty list")
    return vals


def _check_material_values(name, vals, model):
    for v in vals:
        if not _is_number(v) or not math.isfinite(v):
            raise SpecError(f"grid.{name}: values must be finite numbers ({PARAM_UNITS[name]}), got {show(v)}")
    arr = np.asarray(vals, dtype=float)
    if name == "nu":
        if np.any(arr >= 0.5):
            raise SpecError(f"grid.nu: {arr.max()} >= 0.5 is incompressible, unsupported by this "
                            "formulation; allowed -1 < nu < 0.5")
        if np.any(arr <= -1):
            raise SpecError(f"grid.nu: {arr.min()} must be > -1")
    elif name == "E":
        if np.any(arr < 0) or (model != "three_element" and np.any(arr == 0)) or np.any(arr > MAX_MODULUS):
            lim = "[0" if model == "three_element" else "(0"
            raise SpecError(f"grid.E: moduli must be in {lim}, {MAX_MODULUS:.0e}] Pa, got "
                            f"{arr.min() if arr.min() <= 0 else arr.max():g}")
    elif name in ("C", "C_vis", "C_ela"):
        lo_ok = arr > 0 if name != "C_ela" else arr >= 0
        if not np.all(lo_ok & (arr <= MAX_VISCOSITY)):
            lim = "[0" if name == "C_ela" else "(0"
            raise SpecError(f"grid.{name}: viscosities must be in {lim}, {MAX_VISCOSITY:.0e}] Pa s, got "
                            f"{arr[~(lo_ok & (arr <= MAX_VISCOSITY))][0]:g}")


def validate_spec(raw: dict, base_dir=None, scene_source: dict | None = None) -> SweepSpec:
    """Read and plan a spec: :func:`plan` of :func:`read_spec` (what a sweep runs)."""
    return plan(read_spec(raw, base_dir=base_dir, scene_source=scene_source))


@dataclass(frozen=True)
class SweepInput:
    """A spec read and checked but not planned: its fields normalised (``data``, JSON-able),
    the scene's physics checked on the meshes the sweep may use; no stiffness assembled, no
    mesh, form or step chosen (:func:`plan` does that)."""

    data: dict

    def __getitem__(self, k):
        return self.data[k]

    @property
    def scene(self) -> SceneModel:
        return scene_model(self.data["scene_source"])

    @property
    def digest(self) -> str:
        """Of everything read (the scene's source included): equal digests, equal plans."""
        return hashlib.sha256(json.dumps(self.data, sort_keys=True, separators=(",", ":")).encode()).hexdigest()

    def compared_mask(self) -> np.ndarray:
        """(n_obs,) bool: the scene's marker columns the sweep compares."""
        trials, markers = set(self.data["trials"]), set(self.data["markers"])
        return np.array([t in trials and m in markers for t, m in self.scene.labels()])


#: the fields of a SweepInput that only planning reads (not stored in a spec)
INPUT_ONLY = ("fixed", "mesh_by_spec", "notes")
#: what reading a spec derives from its fields and scene (not fields a spec may give)
DERIVED = ("mesh_budget_mm", "time_budget_mm", "springs")
#: the fields :func:`plan` adds or decides (stored with the spec, restored as they are)
PLANNED = ("grid_level", "grid_mesh_reason", "form", "form_reason", "kinematics_used", "kinematics_reason",
           "integration",
           "integration_reason",
           "mesh_reason", "mesh_estimate", "force_mesh_error", "gravity_reason",
           "dt_reason", "step_fraction", "time_estimate", "hypotheses", "warnings")


def read_spec(raw: dict, base_dir=None, scene_source: dict | None = None) -> SweepInput:
    """Check every field of a spec and normalise it; raise :class:`SpecError` naming the field.
    Runs the scene check (meshes, constraints and loads: no FE solve), not the planning.

    ``base_dir``: where a scene file named by the spec is looked for; ``scene_source``:
    the scene's carried source instead (a stored spec, see :func:`restore_spec`).
    """
    if not isinstance(raw, dict):
        raise SpecError("a spec must be a table/object at the top level, got "
                        f"{type(raw).__name__}")
    if _depth(raw) > MAX_DEPTH:
        raise SpecError(f"the spec nests tables or lists too deeply (at most {MAX_DEPTH} levels)")
    check_parsed(raw, "spec", SpecError)
    unknown = set(raw) - TOP_KEYS
    if unknown:
        raise SpecError(f"unknown spec fields {[_key(k) for k in sorted(unknown)]}; allowed {sorted(TOP_KEYS)}")
    nulls = [k for k, v in raw.items() if v is None]
    if nulls:
        raise SpecError(f"{nulls[0]} is null; give it a value or leave it out")
    # cheap checks first: the declared fields (types, ranges) and the grid's size (counted, not
    # expanded), so that no input reaches the scene files, the mesh check or memory before it fits
    try:
        fields = check_fields(raw)
    except SchemaError as exc:
        raise SpecError(str(exc)) from None
    scene_field = raw.get("scene")
    if scene_source is None and not isinstance(scene_field, str):
        raise SpecError(f"scene must be a shipped scene's name or a scene file's path (text), got "
                        f"{show(scene_field)}")
    # values as written (1 stays 1, not 1.0: the spec's digest is of what it says)
    name, model, form, integ, metric = (raw.get(k, getattr(fields, k)) for k in
                                        ("name", "model", "form", "time_integration", "metric"))
    kinematics, hyperelastic = (raw.get(k, getattr(fields, k)) for k in ("kinematics", "hyperelastic"))
    dt_fraction, time_error, mesh_error, top_k, chunk, max_steps, store, grid, grid_mesh = (
        raw.get(k, getattr(fields, k)) for k in ("dt_fraction", "time_error_mm", "mesh_error_mm", "top_k", "chunk_size",
                                                 "max_steps", "store", "grid", "grid_mesh"))
    sizes = {k: _axis_length(k, v) for k, v in grid.items()}
    n_points = math.prod(sizes.values())          # Python ints: no wrap-around
    if n_points > MAX_POINTS:
        raise SpecError(f"grid has {' x '.join(f'{k} {n}' for k, n in sizes.items())} = {_count(n_points)} "
                        f"points; at most {MAX_POINTS:,} fit one result file: split the sweep")
    try:
        sdef = scene_from_source(scene_source) if scene_source is not None else \
            load_scene(scene_field, base_dir)
    except SceneError as exc:
        raise SpecError(f"scene: {exc}") from exc
    scene = scene_model(sdef.source)
    scene_name = sdef.name
    trials = raw.get("trials", list(scene.trials))
    if not set(trials) <= set(scene.trials):
        raise SpecError(f"trials must be among {list(scene.trials)} (the scene's data file), got {show(trials)}")
    markers = raw.get("markers", list(scene.markers))
    if not set(markers) <= set(scene.markers):
        raise SpecError(f"markers must be among {list(scene.markers)} (the scene's data file), got "
                        f"{show(markers)}")
    compared = [lab for lab in scene.labels() if lab[0] in trials and lab[1] in markers]
    if not compared:
        raise SpecError(f"no marker of trials {trials} is numbered {markers}: nothing to compare")
    hyps_fixed = raw.get("hypotheses", {})
    if not isinstance(hyps_fixed, dict):
        raise SpecError(f"hypotheses must be a table of hypothesis = value, got {show(hyps_fixed)}")
    hyp_names = [h.name for h in scene.hypotheses]
    allowed = list(MATERIAL_PARAMS[model]) + ["offset_mm"] + hyp_names
    for k in grid:
        if k not in allowed:
            raise SpecError(f"grid.{_key(k)}: unknown parameter for model {model!r} and scene {scene_name!r}; "
                            f"allowed {allowed}")
    for k in MATERIAL_PARAMS[model]:
        if k not in grid:
            raise SpecError(f"grid.{k}: required by model {model!r} (a value or a range)")
    for k in hyps_fixed:
        if k not in hyp_names:
            raise SpecError(f"hypotheses.{_key(k)}: unknown for scene {scene_name!r}; known {hyp_names}")
        if k in grid:
            raise SpecError(f"hypotheses.{k}: also in grid; give it in one place")
    per_trial = scene.per_trial_names()
    for where, table in (("grid", grid), ("hypotheses", hyps_fixed)):
        for k in table:
            if k in per_trial:
                by = sorted(t for t, v in scene.trial_hypotheses.items() if k in v)
                raise SpecError(f"{where}.{k}: the scene fixes it per trial ([trials.{by[0]}]"
                                + (f" and {len(by) - 1} more" if len(by) > 1 else "") + "): a known value is "
                                "held, not fitted or set by a spec; leave it out of the spec")
    values = {}
    for k in allowed:
        if k not in grid:
            continue
        vals = _axis(k, grid[k])
        if k in PARAM_UNITS and k != "offset_mm":
            _check_material_values(k, vals, model)
        elif k == "offset_mm":
            _check_material_values_offset(vals)
        else:
            h = scene.hypothesis(k)
            try:
                vals = [h.check(v) for v in vals]
            except ValueError as exc:
                raise SpecError(f"grid.{k}: {exc}") from exc
        # 1 and 1.0 are one value (as numbers), "1" and 1 cannot both pass the checks above
        if len(set(vals)) != len(vals):
            raise SpecError(f"grid.{k}: repeated values {show(vals)}")
        values[k] = [float(v) if not isinstance(v, str) else v for v in vals]
    if "offset_mm" not in values:
        values["offset_mm"] = [0.0]
    try:
        fixed = scene.check(hyps_fixed)
    except ValueError as exc:
        raise SpecError(f"hypotheses: {exc}") from exc
    swept_cells = {k: max(values[k]) for k in scene.mesh_keys if k in values}
    if swept_cells:                # the largest mesh the grid asks for, before anything is built
        try:
            scene.check(dict(hyps_fixed, **{k: int(v) for k, v in swept_cells.items()}))
        except ValueError as exc:
            raise SpecError(f"grid.{'/'.join(swept_cells)}: {exc}") from exc
    try:
        refine = check_refine(raw.get("refine", fields.refine))
    except SchemaError as exc:
        raise SpecError(str(exc)) from None
    starts, maxfev = refine.starts, refine.maxfev
    compared_mask = np.array([lab in compared for lab in scene.labels()])
    _check_readings(scene, trials, compared_mask)
    _check_offsets(scene, values["offset_mm"], fixed, values)
    # the scene's physics on the meshes the sweep may use, before any FE work (milliseconds)
    from .scene_check import SceneCheckError, check_levels, check_scene, spec_cases

    levels = check_levels(scene, any(k in values or k in hyps_fixed for k in scene.mesh_keys))
    # each set-up the compared trials ran (one where no trial fixes its own, [trials.N]): the
    # grid's cases at its values, named as the scene file names it where it is a trial's own
    setups = scene.trial_setups(sorted(trials), fixed) if scene.trial_hypotheses else [({}, sorted(trials))]
    for vals, ts in setups:
        try:
            check_scene(scene, spec_cases(scene, dict(fixed, **vals), values), levels)
        except SceneCheckError as exc:
            who = f"{scene.setup_label(vals, ts)}: " if vals else ""
            at = f"trials.{ts[0]}: " if vals and scene.trial_hypotheses.get(ts[0]) else ""
            raise SpecError(f"scene {scene_name!r}: {at}{who}{exc}") from None
    labels = scene.labels()
    for vals, ts in setups:
        mine = compared_mask & np.array([t in ts for t, _ in labels])
        _check_markers_inside(scene, dict(fixed, **vals), values, mine, scene_name,
                              f"{scene.setup_label(vals, ts)}: " if vals else "")
    mesh_by_spec = any(k in values or k in hyps_fixed for k in scene.mesh_keys)
    # the error budgets follow the data: a fifth of the scene's reading step for the mesh, a tenth
    # of that for the time integration, unless the spec gives them
    mesh_budget = MESH_BUDGET_FRACTION * scene.reading_step_mm if mesh_error == "auto" else float(mesh_error)
    time_budget = None if time_error is False else \
        TIME_BUDGET_FRACTION * mesh_budget if time_error == "auto" else float(time_error)
    # only where it is not the default: a small-strain spec keeps its digest (and its result files their plan)
    finite = {} if kinematics == "small" else dict(kinematics=kinematics, hyperelastic=hyperelastic)
    if finite and model != "elastic":
        # the viscous models' springs follow hyperelastic since 2026-12-25 (SVK before, whatever it said):
        # in the input, so that a result file made before is a different sweep, never resumed with the other law
        finite["springs"] = hyperelastic
    if kinematics == "small" and "hyperelastic" in raw:
        finite["hyperelastic"] = hyperelastic      # said, so kept (it acts where kinematics is finite only)
    return SweepInput(dict(
        **finite,
        name=name if name is not None else f"{scene_name}-{model}", scene=scene_name,
        scene_source=sdef.source, model=model, form=form, time_integration=integ,
        dt_fraction=float(dt_fraction), trials=sorted(trials), markers=sorted(markers), metric=metric,
        top_k=top_k, chunk_size=chunk, store=store, max_steps=max_steps, grid_values=values,
        refine={"starts": starts, "maxfev": maxfev}, time_error_mm=time_error, mesh_error_mm=mesh_error,
        mesh_budget_mm=mesh_budget, time_budget_mm=time_budget, grid_mesh=grid_mesh,
        fixed=fixed, mesh_by_spec=mesh_by_spec,
        notes=list(sdef.markers.notes) + locking_warnings(scene, values, fixed)))


#: the set-up checks :func:`plan` may make (mesh, form, kinematics, time integration, step, grid mesh,
#: force mesh, chunks): its progress bar's length
PLAN_CHECKS = 8


def plan(inp: SweepInput, jobs: int | None = None, quiet: bool = True) -> SweepSpec:
    """:func:`_plan`, with its checks shown as the command's ``set-up`` progress (on a terminal,
    unless ``quiet``; :mod:`sweep.engine.progress`)."""
    from .progress import Steps

    with Steps("set-up", PLAN_CHECKS, quiet) as steps:
        return _plan(inp, jobs, steps)


def _plan(inp: SweepInput, jobs, steps) -> SweepSpec:
    """The sweep's plan: the mesh level (by its measured marker error), the form (inertia or
    not) and the RK4 step (by its measured time error), each with its reason and estimate, on
    top of a read spec; with ``jobs``, also the run's chunks for that many workers (by the
    measured cost of a task, :func:`~sweep.engine.choices.plan_chunks`). Raise
    :class:`SpecError` where a check cannot be made. Seconds of FE work for a fine mesh
    (docs/accuracy.md, "Accuracy reached per point")."""
    from .choices import (choose_form, choose_grid_mesh, choose_integration, choose_time_step, force_mesh_error,
                          plan_chunks)
    from .model import strain_keywords

    d = inp.data
    scene, model = inp.scene, d["model"]
    fixed, form, max_steps, dt_fraction = dict(d["fixed"]), d["form"], d["max_steps"], d["dt_fraction"]
    values = d["grid_values"]
    time_budget = d["time_budget_mm"]
    # every set-up the compared trials ran ([trials.N]; one where no trial fixes its own): each is
    # planned as a sweep of its own (its trials compared), and the plan takes the most demanding
    setups = _setups(inp, fixed)
    mesh_estimate = None
    if d["mesh_by_spec"]:
        mesh_reason = (f"set by the spec: its discretization error is not estimated (leave "
                       f"{', '.join(scene.mesh_keys)} to the engine for a checked choice)")
    else:
        steps.start("mesh check")
        try:
            level, mesh_reason, mesh_estimate = _choose_mesh(scene, setups, values, model, d["mesh_budget_mm"])
        except ValueError as exc:
            raise SpecError(f"hypotheses: the mesh check failed: {exc}") from exc
        if level is not None:
            fixed = dict(fixed, **scene.level_hyp(level))
            setups = [(dict(fx, **scene.level_hyp(level)), m, who) for fx, m, who in setups]
    if form == "auto":
        steps.start("form check")
        try:
            forms = [choose_form(scene, model, values, fx, m, max_steps, dt_fraction) for fx, m, _ in setups]
        except ValueError as exc:
            raise SpecError(f"hypotheses: the form check failed: {exc}") from exc
        form, form_reason = next((f for f in forms if f[0] == "dynamic"), forms[0])
    else:
        form_reason = "set by the spec"
    kin = d.get("kinematics", "small")
    kin_reason = None
    if kin == "auto":
        steps.start("kinematics check")
        from .choices import choose_kinematics

        try:
            kins = [choose_kinematics(scene, model, form, values, fx, m, d) for fx, m, _ in setups]
        except ValueError as exc:
            raise SpecError(f"kinematics: the kinematics check failed: {exc}") from exc
        kin, kin_reason = next((k for k in kins if k[0] == "finite"), kins[0])
    elif kin == "finite":
        kin_reason = f"finite strain, set by the spec ({finite_law(model, d.get('hyperelastic', 'neo_hookean'))})"
    if kin == "finite":
        from . import gravity

        if gravity.applies(scene):
            raise SpecError("kinematics: finite strain with object.gravity = true is not modelled (the rest state "
                            "under the object's weight is superposed, which only small strain allows); use "
                            "kinematics = 'small' or gravity = false")
        if d["time_integration"] == "exact":
            raise SpecError("time_integration: 'exact' rests on the superposition of small strain; finite strain "
                            "integrates by RK4 (time_integration = 'auto' or 'rk4')")
    steps.start("time integration")
    try:
        integs = [choose_integration(scene, model, form, fx, values,
                                     "rk4" if kin == "finite" else d["time_integration"]) for fx, _, _ in setups]
        if kin == "finite":
            integs = [i._replace(reason="RK4 for every point: finite strain is nonlinear, so neither the exact path "
                                 "nor the invariant subspace (both superpose) applies; " + (
                                     "equilibrium at every RK4 stage by Newton on the KKT system"
                                     if form == "quasi_static" else "the dynamic form on the one mass-and-"
                                     "constraints factorization")) for i in integs]
    except ValueError as exc:
        raise SpecError(f"time_integration: {exc}") from None
    # RK4 for all where any set-up needs it throughout; exact with RK4 where it does not apply
    # (decided per group of points) where any needs it somewhere; else exact everywhere
    integ = next((i for i in integs if i.integration == "rk4"), None) or \
        next((i for i in integs if i.rk4_needed), integs[0])
    if not integ.rk4_needed:
        step_fraction, time_estimate = float(dt_fraction), None
        dt_reason = (f"no RK4 step to choose: every point is exact in time; the RK4 cross-checks run at "
                     f"{dt_fraction:g} x the stability limit (dt_fraction)")
    elif time_budget is None:
        step_fraction, time_estimate = float(dt_fraction), None
        dt_reason = (f"RK4 step {dt_fraction:g} x its stability limit (half-octave ladder), set by the spec "
                     "(time_error_mm = false): its time error is not estimated")
    else:
        steps.start("time-step check")
        try:
            strain = strain_keywords(model, kin, d.get("hyperelastic", "neo_hookean"))
            picks = [choose_time_step(scene, model, form, values, fx, m, (max_steps, dt_fraction), time_budget,
                                      strain) for fx, m, _ in setups]
        except ValueError as exc:
            raise SpecError(f"hypotheses: the time-step check failed: {exc}") from exc
        k = min(range(len(picks)), key=lambda i: picks[i][0])         # the smallest step any set-up needs
        step_fraction, dt_reason, time_estimate = picks[k]
        if len(setups) > 1:
            dt_reason += f" (the smallest any trial's set-up needs: {setups[k][2]})"
    asked = d["grid_mesh"]
    if len(setups) > 1 and asked == "coarse":
        raise SpecError("grid_mesh: 'coarse' is not available where the scene's trials fix their own set-up "
                        "([trials.N]); leave it 'auto' (the budget mesh) or 'budget'")
    steps.start("grid mesh")
    try:
        grid_mesh = choose_grid_mesh(scene, model, values, setups[0][0], setups[0][1],
                                     "budget" if len(setups) > 1 else asked, mesh_estimate,
                                     integ.rk4_needed, time_budget is not None)
    except ValueError as exc:
        raise SpecError(str(exc)) from None
    if scene.forces is not None:
        steps.start("force mesh check")
    try:
        force_error = force_mesh_error(scene, setups, values, tuple(scene.level_hyp(
            [fixed[k] for k in scene.mesh_keys]).values()) if all(k in fixed for k in scene.mesh_keys) else None)
    except ValueError as exc:
        raise SpecError(f"forces: the force mesh check failed: {exc}") from exc
    from . import gravity

    if gravity.applies(scene) and gravity.flows(model):
        try:
            why = gravity.refusal(scene, scene.problem(scene.check(
                {k: v for k, v in setups[0][0].items() if k in {h.name for h in scene.hypotheses}})), model)
        except ValueError:
            why = ""          # a set-up the scene check refuses is reported by the grid, point by point
        if why:
            raise SpecError(f"object.gravity: {why}")
    per_trial = set(scene.per_trial_names())
    data = {k: v for k, v in d.items() if k not in INPUT_ONLY}
    data.update(force_mesh_error=force_error, gravity_reason=gravity.reason(scene, model))
    data.update(grid_level=grid_mesh.level, grid_mesh_reason=grid_mesh.reason)
    if kin_reason is not None:
        data.update(kinematics_used=kin, kinematics_reason=kin_reason)
    data.update(form=form, hypotheses={k: v for k, v in fixed.items() if k not in values and k not in per_trial},
                form_reason=form_reason, integration=integ.integration, integration_reason=integ.reason, mesh_reason=mesh_reason, mesh_estimate=mesh_estimate,
                dt_reason=dt_reason, step_fraction=step_fraction, time_estimate=time_estimate,
                warnings=list(d["notes"]) + scale_warnings(scene, model, form, values, setups[0][0], integ.cases)
                + force_warnings(scene, setups[0][0], model))
    spec = SweepSpec(data, input_digest=inp.digest)
    if jobs is None:
        return spec
    steps.start("chunks")
    return SweepSpec(data, inp.digest, plan_chunks(spec, jobs))


def _setups(inp: SweepInput, fixed: dict) -> list:
    """[(hypotheses, compared mask (n_obs,), words)]: each set-up the compared trials ran (their
    own [trials.N] values; one entry, the spec's, where no trial fixes its own)."""
    scene, mask = inp.scene, inp.compared_mask()
    if not scene.trial_hypotheses:
        return [(fixed, mask, "")]
    labels = scene.labels()
    return [(dict(fixed, **vals), mask & np.array([t in ts for t, _ in labels]), scene.setup_label(vals, ts))
            for vals, ts in scene.trial_setups(inp.data["trials"], fixed)]


def _choose_mesh(scene, setups, values, model, budget):
    """(level, reason, estimate): :func:`~sweep.engine.choices.choose_mesh` of each set-up; with
    several, the finest level any needs, its estimate the worst set-up's at that level."""
    from .choices import choose_mesh

    picks = [choose_mesh(scene, fx, values, m, model, budget_mm=budget) for fx, m, _ in setups]
    if len(picks) == 1 or all(p[0] is None for p in picks):
        return picks[0]
    level = max((p[0] for p in picks if p[0] is not None), key=lambda lv: int(np.prod(lv)))
    at = [p if p[0] == level else choose_mesh(scene, fx, values, m, model, level=level, budget_mm=budget)
          for p, (fx, m, _) in zip(picks, setups)]
    k = max(range(len(at)), key=lambda i: (at[i][2] or {}).get("error_mm", -1.0))
    lv, reason, est = at[k]
    return level, f"{reason} (the finest level any trial's set-up needs; the worst set-up: {setups[k][2]})", est


def stored_plan(path, inp: SweepInput) -> SweepSpec | None:
    """The plan a result file holds for exactly this read spec, or None (no such file, another
    input, a file from before inputs were digested, or one whose spec does not match its own
    checksums: those are planned again and the runner says what is wrong with the file). A
    resume thus plans nothing again: the same input gave this plan when the file was made."""
    import h5py

    from . import filelock, storage

    path = Path(path)
    try:
        if filelock.path_kind(path) or not path.is_file() or filelock.holder(path):
            return None
        with h5py.File(path, "r") as f:
            if f.attrs.get("input_digest") != inp.digest or f.attrs.get("attrs_checksum") != storage.attrs_digest(f):
                return None
            stored, digest = json.loads(f.attrs["spec_json"]), f.attrs["spec_digest"]
            chunks = ChunkPlan(int(f.attrs["chunk_size"]), str(f.attrs.get("chunk_reason", "")), False, None)
    except (OSError, KeyError, ValueError, TypeError, RuntimeError, AttributeError):
        return None
    data = {k: v for k, v in inp.data.items() if k not in INPUT_ONLY}
    data.update({k: stored[k] for k in PLANNED if k in stored})
    spec = SweepSpec(data, input_digest=inp.digest, chunks=chunks)     # the file's chunks: a resume keeps them
    return spec if spec.digest == digest else None


def restore_spec(stored: dict) -> SweepSpec:
    """The spec of a result file (its ``spec_json``) as it was planned: its input is read and
    checked again (the scene from its carried source), its plan (mesh, form, step, reasons,
    estimates, warnings) taken as stored, never chosen again."""
    d = {k: v for k, v in stored.items() if k not in PLANNED + DERIVED + ("scene_source", "grid_values")}
    if (stored.get("kinematics", "small") != "small" and stored["model"] != "elastic" and "springs" not in stored
            and "springs" not in str(stored.get("kinematics_reason", ""))):
        d["hyperelastic"] = "svk"         # a viscous finite-strain file from before the springs followed it
    d["grid"] = stored["grid_values"]
    d["hypotheses"] = stored.get("hypotheses", {})
    d["form"] = stored.get("form", "auto")
    inp = read_spec(d, scene_source=stored["scene_source"])
    data = {k: v for k, v in inp.data.items() if k not in INPUT_ONLY}
    data.update({k: stored[k] for k in PLANNED if k in stored})
    data.setdefault("hypotheses", {k: v for k, v in inp["fixed"].items() if k not in data["grid_values"]})
    for k in ("form_reason", "mesh_reason", "dt_reason", "grid_mesh_reason"):
        data.setdefault(k, "")
    data.setdefault("grid_level", None)       # files from before the multi-fidelity grid
    data.setdefault("warnings", list(inp["notes"]))
    return SweepSpec(data, input_digest=inp.digest)


def locking_warnings(scene, values, fixed):
    """Warnings where the chosen triangulation is no longer trustworthy (volumetric locking)."""
    if scene.obj["shape"] == "box":
        pats = values.get("pattern", [scene.pattern(fixed)])
        nu_max = max(values["nu"])
        return [f"pattern {p!r} with nu up to {nu_max}: its tetrahedra lock (marker error "
                f"{LOCKING_ERROR_3D[p]}); use pattern 'mirrored'" for p in pats if nu_max > LOCKING_NU_3D[p]]
    if scene.obj["shape"] != "rectangle":
        return []
    pats = values.get("pattern", [scene.pattern(fixed)])
    nu_max = max(values["nu"])
    return [f"pattern {p!r} with nu up to {nu_max}: linear triangles on this pattern lock "
            f"(marker error > 0.1 mm beyond nu = {LOCKING_NU[p]}); use pattern 'union_jack'"
            for p in pats if nu_max > LOCKING_NU[p]]


def scale_warnings(scene, model, form, values, fixed, exact_cases=()):
    """A warning where the data cannot fix the moduli: with prescribed displacements only (no
    force acts) and no inertia, multiplying E and every viscosity by one factor leaves the
    equations of motion (and every marker) unchanged, so a fit fixes C/E ratios, not E; and where
    no constraint is released either (``exact_cases`` is only 'displacement control', the exact
    path's elastic following), the markers depend on nu alone and fix none of them."""
    import itertools

    if form != "quasi_static" or scene.forces is not None:     # a measured force fixes the scale
        return []
    cats = {k: v for k, v in values.items() if k in {h.name for h in scene.hypotheses}}
    for combo in itertools.product(*cats.values()) if cats else [()]:
        hyp = dict(fixed, **dict(zip(cats, combo)))
        if scene.has_force(hyp):
            return []
    swept = [k for k in MATERIAL_PARAMS[model] if k != "nu" and len(values.get(k, [])) > 1]
    if not swept:
        return []
    others = [k for k in MATERIAL_PARAMS[model] if k != "nu"]
    if tuple(exact_cases) == ("displacement control",):
        return [f"scene {scene.name!r} prescribes displacements only (no force acts) and releases none: "
                f"without inertia the free nodes follow the elastic solution of the prescribed "
                f"displacements at every instant, so the markers depend on nu alone, not on "
                f"{', '.join(others)}; this design identifies none of them: measure a force (or release the "
                "indenter and watch the recovery)"]
    ratios = [k for k in MATERIAL_PARAMS[model] if k not in ("E", "nu")]
    held = values.get("E", [])
    advice = (f"E is held at {held[0]:g} Pa, so the fitted {', '.join(ratios)} are those ratios times it"
              if len(held) == 1 else "hold E fixed, or measure a force")
    return [f"scene {scene.name!r} prescribes displacements only (no force acts): without inertia the "
            f"markers depend on {', '.join(others)} only through their "
            f"ratios (scaling them together moves no marker), so this fit fixes " +
            (", ".join(f"{k}/E" for k in ratios) or "nothing of E") + f", not E itself; {advice}"]


def force_warnings(scene, fixed, model) -> list:
    """What to tell about a force record ([forces]) before a run: readings at an instant where a
    push changes its rate (a viscous material's force jumps there; the model takes the value just
    after it), records whose readings are mostly negative (the force pressing in is positive: a
    load cell's sign reversed?), and a cylinder that retracts (its contact set stays bonded, so
    the model pulls on the surface where a real indenter would lose contact)."""
    fd = scene.forces
    if fd is None:
        return []
    out = []
    hyp = scene.check({k: v for k, v in fixed.items() if k in {h.name for h in scene.hypotheses}})
    for ld in scene.scene.loads:
        if ld["kind"] != "cylinder" or ld["name"] not in fd.loads:
            continue
        prof = scene._profile(ld, hyp)
        kinks = sorted({float(t) for t in prof.times if t > 0})
        at = [t for t in kinks if np.any(np.isclose(fd.times_s, t, rtol=0, atol=1e-9 * max(1.0, t)))]
        if at and model != "elastic":
            out.append(f"force readings of load {ld['name']!r} at t = {', '.join(f'{t:g}' for t in at)} s fall on "
                       "an instant where its push changes rate: a viscous material's force jumps there, and the "
                       "model takes the value just after it (a load cell's reading there may be either side)")
        v = np.asarray(prof.values, dtype=float)
        if np.any(np.diff(np.abs(v)) < 0) and float(prof(float(fd.times_s[-1]))) != 0.0 and "lift_s" not in ld:
            out.append(f"load {ld['name']!r} retracts (its history decreases): its contact set stays bonded, so "
                       "the model's indenter pulls on the surface where a real one would lose contact; a force "
                       "record there is compared with that pull")
    for j, (t, ld) in enumerate(fd.series):
        r = fd.measured_N[:, j]
        r = r[np.isfinite(r)]
        if r.size and np.mean(r < 0) > 0.5:
            out.append(f"force record of trial {t}, load {ld!r}: {int(np.sum(r < 0))} of {r.size} readings are "
                       "negative, but force_N is the force pressing in (> 0): is the load cell's sign reversed?")
    return out


def _check_markers_inside(scene, fixed, values, compared_mask, scene_name, who=""):
    """Refuse a sweep none of whose marker placements puts every compared marker on the object."""
    import itertools

    obs_axes = {k: values[k] for k in scene.observation_only if k in values}
    combos = itertools.islice(itertools.product(*obs_axes.values()), 5000)
    last, tried = None, 0
    for combo in combos:
        tried += 1
        hyp = dict(fixed, **dict(zip(obs_axes, combo)))
        for k, v in values.items():
            if k in hyp and k not in obs_axes:
                hyp[k] = v[0]
        try:
            hyp = scene.check(hyp)
            mesh = scene.mesh(dict(hyp, **scene.level_hyp([1] * scene.dim))) \
                if scene.obj["shape"] in ("rectangle", "box") else scene.mesh(hyp)
            scene.observation(hyp, mesh, compared_mask)
            return
        except ValueError as exc:
            last = exc
    from .scene_check import markers_outside

    # worded as ``scenes FILE`` words it (sweep.engine.scene_check.check_markers)
    raise SpecError(f"scene {scene_name!r}: markers: {who}{markers_outside(last, tried)}")


def _check_readings(scene, trials, compared_mask):
    """Refuse a compared trial none of whose compared markers has a reading after t = 0 (it would
    vanish from the fits, and the joint fit with it, without a word)."""
    read = np.isfinite(scene.measured()).any(axis=2).any(axis=0)      # (n_obs,) some reading
    labels = scene.labels()
    for t in trials:
        cols = [c for c, lab in enumerate(labels) if lab[0] == t and compared_mask[c]]
        if not read[cols].any():
            raise SpecError(f"trials: trial {t} has no reading after t = 0 of its compared markers "
                            f"{sorted(labels[c][1] for c in cols)}: nothing of it can be compared; leave it out "
                            "of trials (or give its readings)")


def _count(n: int) -> str:
    """A count of any size for a message (3 digits; a power of ten beyond floats)."""
    return f"{n:.3g}" if n < 1e300 else f"about 1e{len(str(n)) - 1}"


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _key(k) -> str:
    """A field name as typed, or cut and quoted where it is long or unprintable."""
    return k if len(k) <= 60 and k.isprintable() else show(k)


def _is_number(x) -> bool:
    """An int or float from JSON/TOML; booleans are not numbers here."""
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _check_offsets(scene, vals, fixed, values):
    """Refuse offsets that move a load off the object: a weight's footprint, a pressure's chord,
    an indenter's or a force's centre must stay on it, at every value the grid gives its position."""
    import itertools

    W = scene.width_mm

    def resolved(x):
        """Every value of a field over the grid (x literal, or a Ref of fixed or swept hypotheses)."""
        if not isinstance(x, Ref):
            return [float(x)]
        axes = [values.get(n, [fixed.get(n, scene.hypothesis(n).default)]) for n in x.names]
        return [x.scale * float(sum(c)) + x.add for c in itertools.product(*axes)]

    for ld in scene.scene.loads:
        if not ld["moves_with_offset"]:
            continue
        if ld["kind"] == "pressure":
            lo_x, hi_x, half = min(resolved(ld["from_x_mm"])), max(resolved(ld["to_x_mm"])), 0.0
            what = f"its chord {lo_x:g}-{hi_x:g} mm"
        else:
            xs = resolved(ld["x_mm"])
            lo_x, hi_x = min(xs), max(xs)
            half = max(resolved(ld["diameter_mm"])) / 2 if ld["kind"] == "weight" else 0.0
            what = f"its centre x = {lo_x:g}" + ("" if lo_x == hi_x else f"-{hi_x:g}") + " mm" + \
                (f" and {2 * half:g} mm footprint" if half else "")
        lo, hi = half - lo_x, W - half - hi_x
        if min(vals) < lo or max(vals) > hi:
            raise SpecError(f"grid.offset_mm: {min(vals):g} to {max(vals):g} mm moves load {ld['name']!r} "
                            f"({what}) off the {W:g} mm object; allowed [{lo:g}, {hi:g}] mm")


def _check_material_values_offset(vals):
    for v in vals:
        if not _is_number(v) or not math.isfinite(v):
            raise SpecError(f"grid.offset_mm: values must be finite numbers (mm), got {show(v)}")


DEFAULT_SPEC = {
    "name": "default: ultrasonic weight, three-element, both trials",
    "scene": "ultrasonic",
    "model": "three_element",
    "trials": [1, 2],
    "markers": [1, 2, 3, 4, 5],
    "metric": "rms",
    "top_k": 5,
    "grid": {
        "E": {"log": [4e3, 3.2e4], "n": 7},
        # nu from 0.2 and the offset to +-8 mm: on the first, narrower grid (nu >= 0.3,
        # offset +-4 mm) best fits sat on those edges
        "nu": [0.2, 0.3, 0.4, 0.45],
        "C_ela": {"log": [3e3, 3e5], "n": 3},
        "C_vis": {"log": [3e4, 3e6], "n": 3},
        "offset_mm": {"lin": [-8.0, 8.0], "n": 17},
        "marker_height_mm": [6.0, 10.0, 14.0, 18.0, 22.0],
    },
    "hypotheses": {"floor": "sliding", "load_model": "pressure"},
    "refine": {"starts": 2, "maxfev": 200},
}
