"""The scene file: an experiment (object, supports, loads, markers, hypotheses) as data.

A scene file is TOML. Units at this boundary: lengths mm, masses g, times s,
forces N, pressures and moduli Pa, densities kg/m^3. Every field's type, default, range
and meaning is declared in :mod:`sweep.scenes.schema` (docs/scene_reference.md is generated
from it); docs/scenes.md documents every table with a worked example; ``sweep/scenes/*.toml`` are the
shipped ones (the seed paper's two experiments).

:func:`parse_scene` validates a file's text (and the files it names) and returns a
:class:`SceneDef`: plain data that travels with every task to the workers, which
rebuild it from its text without any registry. Every error is a
:class:`SceneError` whose message names the table and field.

Most model fields (the object's plane and mesh, a support's kind, a load's sizes, positions,
forces, depths, model, history and lift time, the marker origin and frame times; see
docs/scenes.md for the list) may be given as a reference to a hypothesis instead of a value::

    kind = {hypothesis = "floor"}                            # the hypothesis' value
    origin_x_mm = {hypothesis = "marker_x_mm", add = 37.5}   # scale * value + add
    t = {hypothesis = ["t_hold_s", "t_relax_s"], add = 1.0}  # sum of several, + add

A hypothesis is something the experiment does not fix: it has a default, a unit,
and bounds or choices; a sweep may hold it fixed or vary it. Bounds left out of a
numeric hypothesis that places something on the object (a marker origin, a load
position) follow from the object's size.
"""
from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .schema import (AXES, LOAD_KINDS_3D, MAX_CELLS, PLANES, SIDES, SUPPORT_KINDS, TET_PATTERNS, TRI_PATTERNS,
                     HypRef, RegionBox, SchemaError, _allowed, check_scene_fields, show)


class SceneError(ValueError):
    """A scene file (or a file it names) that cannot be used; the message names the field."""


# -- hypotheses --------------------------------------------------------------------------

@dataclass(frozen=True)
class Hypothesis:
    """One thing the experiment does not fix: a default and what is allowed."""

    name: str
    default: object
    doc: str
    unit: str = ""
    bounds: tuple | None = None      # numeric: (lo, hi) inclusive
    choices: tuple | None = None     # categorical
    integer: bool = False

    def check(self, value):
        """The value, validated (ValueError naming the hypothesis and the allowed range)."""
        if self.choices is not None:
            if not isinstance(value, str) or value not in self.choices:
                raise ValueError(f"hypothesis {self.name!r} must be one of {list(self.choices)}, got {show(value)}")
            return value
        if self.integer and (isinstance(value, bool) or not isinstance(value, (int, np.integer))) \
                and not (isinstance(value, float) and value.is_integer()):
            raise ValueError(f"hypothesis {self.name!r} must be a whole number, got {show(value)}")
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise ValueError(f"hypothesis {self.name!r} must be a number ({self.unit or 'no unit'}), got {show(value)}")
        v = float(value)
        lo, hi = self.bounds
        if not (math.isfinite(v) and lo <= v <= hi):
            raise ValueError(f"hypothesis {self.name!r} = {v:g} {self.unit} outside the allowed range "
                             f"[{lo:g}, {hi:g}] {self.unit}".rstrip())
        if self.integer and v != int(v):
            raise ValueError(f"hypothesis {self.name!r} must be a whole number, got {v:g}")
        return v


@dataclass(frozen=True)
class Ref:
    """A field given by hypotheses: ``scale * sum(hyp[n] for n in names) + add``."""

    names: tuple
    scale: float = 1.0
    add: float = 0.0

    def __call__(self, hyp):
        vals = [hyp[n] for n in self.names]
        if len(vals) == 1 and isinstance(vals[0], str):
            return vals[0]
        return self.scale * float(sum(vals)) + self.add


def value(x, hyp):
    """A field's value for hypothesis values ``hyp`` (a Ref is resolved, a literal returned)."""
    return x(hyp) if isinstance(x, Ref) else x


# -- the parsed scene ----------------------------------------------------------------------

@dataclass(frozen=True)
class MarkerData:
    """Marker positions read from the data file, in the object frame.

    Attributes
    ----------
    labels : tuple of (trial, marker)
        One per observed marker, trials then markers in ascending order.
    initial_image_mm : (n_obs, 2)
        Initial positions (frame at t = 0) in the image frame (mm).
    initial_z_mm : (n_obs,)
        The data's z (mm), NaN where not given (a 2D scene ignores it).
    measured_mm : (n_states, n_obs, 2)
        Measured displacements in the object's axes (mm), NaN where a trial has no
        reading at that state.
    nominal_times_s : (n_states,)
        Frame times of the data file (s), each state one distinct time > 0.
    state_names : tuple of str
    """

    labels: tuple
    initial_image_mm: np.ndarray
    initial_z_mm: np.ndarray
    measured_mm: np.ndarray
    nominal_times_s: np.ndarray
    state_names: tuple
    reading_step_mm: float
    resolution_mm: float
    origin: tuple                    # (x, y) or (x, y, z) in 3D: float or Ref, object frame (mm)
    axes: tuple                      # image x and y axes as object unit vectors
    frame_times: tuple | None        # per state: float or Ref, replacing nominal_times_s
    markers_file_name: str = ""
    notes: tuple = ()                # what the data hold that the engine does not compare (warnings)

    @property
    def trials(self) -> tuple:
        return tuple(sorted({t for t, _ in self.labels}))

    @property
    def markers(self) -> tuple:
        return tuple(sorted({m for _, m in self.labels}))

    def to_object(self, hyp) -> np.ndarray:
        """Initial marker positions in the object frame (mm), (n_obs, 2)."""
        ox, oy = (float(value(o, hyp)) for o in self.origin[:2])
        ex, ey = (np.asarray(a, dtype=np.float64) for a in self.axes)
        xi, yi = self.initial_image_mm[:, 0], self.initial_image_mm[:, 1]
        # identity axes keep the paper scenes' arithmetic (origin + image coordinate)
        x = ox + (xi if tuple(ex) == (1.0, 0.0) else ex[0] * xi + ey[0] * yi)
        y = oy + (yi if tuple(ey) == (0.0, 1.0) else ex[1] * xi + ey[1] * yi)
        return np.column_stack([x, y])

    def to_object_3d(self, hyp) -> np.ndarray:
        """Initial marker positions of a 3D scene in the object frame (mm), (n_obs, 3): x, y as
        :meth:`to_object`, z = origin_z_mm + the data's z (0 where the file gives none)."""
        z = float(value(self.origin[2], hyp)) + np.nan_to_num(self.initial_z_mm)
        return np.column_stack([self.to_object(hyp), z])

    def times(self, hyp) -> np.ndarray:
        """Comparison times (s), (n_states,)."""
        if self.frame_times is None:
            return self.nominal_times_s.copy()
        return np.array([float(value(t, hyp)) for t in self.frame_times])


@dataclass(frozen=True)
class ForceData:
    """Forces a load cell measured on the scene's indenters (``[forces]``).

    Attributes
    ----------
    series : tuple of (trial, load name)
        One per measured record, sorted; the load a cylinder of the scene.
    times_s : (n_times,)
        Every time (s) some record has a reading, ascending (>= 0).
    measured_N : (n_times, n_series)
        The force the indenter presses into the object with (N, > 0 pressing), NaN where a record
        has no reading at that time. In 2D the force on the slice of ``thickness_mm``.
    sigma_N : float
        The readings' standard deviation (N): ``sd_N``, or ``reading_step_N / sqrt(12)``.
    reading_step_N : float or None
    file_name : str
    """

    series: tuple
    times_s: np.ndarray
    measured_N: np.ndarray
    sigma_N: float
    reading_step_N: float | None
    file_name: str

    @property
    def loads(self) -> tuple:
        """The measured loads' names, sorted."""
        return tuple(sorted({ld for _, ld in self.series}))


FORCE_COLUMNS = ("trial", "load", "t_s", "force_N")


def read_force_table(text: str, where: str) -> dict:
    """Parse a force CSV: {(trial, load): [(t, force), ...]} in file order. Columns trial (an
    integer), load (a load's name), t_s (s, >= 0), force_N (N; empty or nan = no reading). Lines
    starting with '#' are comments."""
    if text.startswith("\ufeff"):
        text = text[1:]
    numbered = [(k, ln) for k, ln in enumerate(text.splitlines(), start=1)
                if ln.strip() and not ln.lstrip().startswith("#")]
    if not numbered:
        _err(where, "no header line")
    try:
        rows = list(csv.reader(io.StringIO("\n".join(ln for _, ln in numbered))))
    except csv.Error as exc:
        _err(where, f"is not a force table ({exc})")
    head = [h.strip() for h in rows[0]]
    if sorted(head) != sorted(FORCE_COLUMNS):
        _err(where, f"columns must be {list(FORCE_COLUMNS)}, got {show(head)}")
    col = {c: i for i, c in enumerate(head)}
    table: dict = {}
    for k, r in enumerate(rows[1:], start=1):
        at = f"{where}, line {numbered[k][0]}"
        if len(r) != len(head):
            _err(at, f"{len(r)} fields, the header has {len(head)}" + (
                " (a decimal comma? numbers take a decimal point, fields are separated by commas)"
                if len(r) > len(head) else ""))
        get = lambda c: r[col[c]].strip()
        try:
            trial = int(get("trial"))
        except ValueError:
            _err(at, f"trial must be an integer, got {show(get('trial'))}")
        if not 0 <= trial <= MAX_LABEL:
            _err(at, f"trial must be a whole number from 0 to {MAX_LABEL:,}, got {trial}")
        load = get("load")
        if not load or len(load) > 200 or not load.isprintable():
            _err(at, f"load must name a load of the scene (printable text), got {show(load)}")
        try:
            t = float(get("t_s"))
        except ValueError:
            _err(at, f"t_s must be a number (s), got {show(get('t_s'))}")
        if not (math.isfinite(t) and t >= 0):
            _err(at, f"t_s must be finite and >= 0, got {t}")
        v = get("force_N")
        try:
            F = float(v) if v not in ("", "nan", "NaN", "NA") else math.nan
        except ValueError:
            _err(at, f"force_N must be a number (N) or empty, got {show(v)}")
        if math.isinf(F):
            _err(at, f"force_N must be finite, got {show(v)}")
        seq = table.setdefault((trial, load), [])
        if seq and t == seq[-1][0]:
            _err(at, f"trial {trial}, load {load!r}: t = {t:g} s is given twice (one reading per time)")
        if seq and t < seq[-1][0]:
            _err(at, f"readings out of time order for trial {trial}, load {load!r}: t = {t:g} s after "
                 f"t = {seq[-1][0]:g} s")
        seq.append((t, F))
    if not table:
        _err(where, "no data rows")
    return table


def _force_data(fs, files, base, loads, markers) -> ForceData:
    """The ``[forces]`` section's data, checked against the scene's loads and marker trials."""
    where = "forces"
    table = read_force_table(_read_file(files, base, fs.file, f"{where}.file"), f"force file {fs.file!r}")
    kinds = {ld["name"]: ld["kind"] for ld in loads}
    for (trial, load), seq in sorted(table.items()):
        if load not in kinds:
            _err(f"force file {fs.file!r}", f"load {load!r} (trial {trial}) is no load of the scene; its loads: "
                 f"{sorted(kinds)}")
        if kinds[load] != "cylinder":
            _err(f"force file {fs.file!r}", f"load {load!r} is a {kinds[load]}: its force is known from the scene "
                 "(a weight's mass, a point force's or pressure's value), not measured; forces are read on "
                 "indenters (kind = 'cylinder'), whose force follows from the material")
        if trial not in markers.trials:
            _err(f"force file {fs.file!r}", f"trial {trial} (load {load!r}) has no markers; the marker file's "
                 f"trials: {list(markers.trials)}")
        if not any(math.isfinite(F) for _, F in seq):
            _err(f"force file {fs.file!r}", f"trial {trial}, load {load!r}: every force_N is empty")
    series = tuple(sorted(table))
    times = np.array(sorted({t for seq in table.values() for t, F in seq if math.isfinite(F)}))
    meas = np.full((times.size, len(series)), np.nan)
    at = {t: k for k, t in enumerate(times)}
    for j, key in enumerate(series):
        for t, F in table[key]:
            if math.isfinite(F):
                meas[at[t], j] = F
    sigma = fs.sd_N if fs.sd_N is not None else fs.reading_step_N / math.sqrt(12.0)
    return ForceData(series, times, meas, float(sigma), fs.reading_step_N, fs.file)


@dataclass(frozen=True)
class SceneDef:
    """A validated scene file: everything the engine needs to model the experiment.

    ``source`` is {'toml': text, 'files': {name: text}}: what a worker needs to
    rebuild it (:func:`scene_from_source`), and what a result file stores.
    """

    name: str
    title: str
    doc: str
    obj: dict
    supports: tuple
    loads: tuple
    markers: MarkerData
    hypotheses: tuple
    published: dict | None
    source: dict = field(repr=False)
    path: str = ""
    #: {trial: {hypothesis: value}}: what each trial fixed for itself ([trials.N]), held in its runs
    trial_hypotheses: dict = field(default_factory=dict)
    #: forces measured on indenters ([forces]), or None
    forces: ForceData | None = None

    @property
    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.source, sort_keys=True).encode()).hexdigest()

    def data_digest(self) -> str:
        return hashlib.sha256(self.source["files"].get(self.markers_file, "").encode()).hexdigest()

    @property
    def markers_file(self) -> str:
        return self.source["markers_file"]


# -- parsing helpers -----------------------------------------------------------------------

def _err(where, msg):
    raise SceneError(f"{where}: {msg}")


def mesh_nodes(cells) -> int:
    """Nodes of a structured mesh of ``cells`` = (nx, ny) or (nx, ny, nz)."""
    return math.prod(int(c) + 1 for c in cells)


def check_mesh_size(cells, where, error=None) -> None:
    """Refuse a structured mesh beyond :data:`MAX_NODES` before anything is allocated."""
    n = mesh_nodes(cells)
    lim = MAX_NODES[len(cells)]
    if n > lim:
        raise (error or SceneError)(
            f"{where}: {' x '.join(str(int(c)) for c in cells)} cells make {n:,} nodes; at most {lim:,} in "
            f"{len(cells)}D (a 3D box of 48 x 16 x 48 cells, 39,200 nodes, needs 8 GB to factorize)")


class _Parser:
    """Turns the schema's validated values into the scene's: a hypothesis reference becomes a
    :class:`Ref` (its hypotheses declared, the field's range held over their bounds)."""

    def __init__(self, hyps: dict):
        self.hyps = hyps
        self.used: dict = {}          # hypothesis name -> set of places it is used
        self.positions: list = []     # (Ref, (lo, hi) mm): references that place something

    def ref(self, x, where, place):
        if not isinstance(x, HypRef):
            return x
        names = [x.hypothesis] if isinstance(x.hypothesis, str) else x.hypothesis
        for n in names:
            if n not in self.hyps:
                _err(where, f"unknown hypothesis {n!r} (declare it as [hypotheses.{n}]); known: {sorted(self.hyps)}")
            self.used.setdefault(n, set()).add(place)
        return Ref(tuple(names), float(x.scale), float(x.add))

    def number(self, sec, key, where, lo=None, hi=None, place="model"):
        """``sec.key`` (a float or a Ref) in the schema's range, or in ``lo``, ``hi`` where the range
        depends on the object (a position on it, a depth within its height)."""
        allowed = _allowed(type(sec).model_fields[key])
        return self.checked(getattr(sec, key), f"{where}.{key}", allowed.lo if lo is None else lo,
                            allowed.hi if hi is None else hi, allowed.open_lo, place)

    def checked(self, x, where, lo=-math.inf, hi=math.inf, open_lo=False, place="model"):
        rng = f"({lo:g}, {hi:g}]" if open_lo else f"[{lo:g}, {hi:g}]"
        r = self.ref(x, where, place)
        if not isinstance(r, Ref):
            if r < lo or r > hi or (open_lo and r <= lo):
                _err(where, f"{r:g} outside the allowed range {rng}")
            return float(r)
        for n in r.names:
            if self.hyps[n].choices is not None:
                _err(where, f"hypothesis {n!r} is categorical; a number is needed")
        # the field's own range holds over the hypotheses' whole range (where it is declared)
        bounds = [self.hyps[n].bounds for n in r.names]
        if all(b is not None for b in bounds) and (math.isfinite(lo) or math.isfinite(hi)):
            ends = sorted(r.scale * e + r.add for e in (sum(b[0] for b in bounds), sum(b[1] for b in bounds)))
            if ends[0] < lo or ends[1] > hi or (open_lo and ends[0] <= lo):
                _err(where, f"over the bounds of hypothesis {' + '.join(r.names)} it spans "
                     f"[{ends[0]:g}, {ends[1]:g}], outside the allowed range {rng}")
        return r

    def position(self, sec, key, where, span, default=None):
        """A position on the object (mm): ``sec.key`` (``default`` where not given) within ``span``."""
        x = getattr(sec, key)
        r = self.checked(default if x is None else x, f"{where}.{key}", *span)
        if isinstance(r, Ref):
            self.positions.append((r, span))
        return r

    def choice(self, sec, key, where, options=None, place="model"):
        options = options or _allowed(type(sec).model_fields[key]).options
        r = self.ref(getattr(sec, key), f"{where}.{key}", place)
        if isinstance(r, Ref):
            h = self.hyps[r.names[0]]
            if len(r.names) != 1 or h.choices is None or not set(h.choices) <= set(options):
                _err(f"{where}.{key}", f"hypothesis {r.names[0]!r} must be categorical with choices "
                     f"among {list(options)}")
        return r


#: names a hypothesis may not take: the models' parameters and the load offset (a spec's grid
#: axes; a hypothesis named 'E' would place a load while E is swept) and the other per-point
#: datasets of a result file's /points group (tests/test_scene_check.py checks this list against
#: sweep.engine.spec.MATERIAL_PARAMS and what sweep.engine.storage writes)
RESERVED_NAMES = frozenset({"E", "nu", "C", "C_ela", "C_vis", "offset_mm", "status", "reason", "reason_code",
                            "seconds", "dt", "n_steps", "integrator", "crosscheck_mm", "mesh_error_mm",
                            "time_error_mm"})
#: a hypothesis' name: a letter or '_', then letters, digits, '_' or '-', at most 64 characters (it
#: becomes an HDF5 dataset name, an attribute name and a spec's bare TOML key)
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_-]{0,63}")


def _check_hypothesis_name(name):
    if not _NAME.fullmatch(name):
        _err("hypotheses", f"a hypothesis name is a letter or '_' then letters, digits, '_' or '-', at most 64 "
             f"characters (it names a dataset of the result file), got {show(name)}")
    if name in RESERVED_NAMES:
        _err(f"hypotheses.{name}", f"{name!r} is a model parameter or a per-point dataset of the result file "
             f"({sorted(RESERVED_NAMES)}); name the hypothesis after what it places, e.g. 'weight_x_mm'")


def _hypothesis(name, h):
    """The :class:`Hypothesis` of a validated ``[hypotheses.NAME]`` table."""
    if h.choices is not None:
        return Hypothesis(name, h.default, h.doc, h.unit, choices=tuple(h.choices))
    return Hypothesis(name, h.default, h.doc, h.unit, bounds=tuple(float(x) for x in h.bounds) if h.bounds else None)


#: hypotheses every box (3D) scene has, unless its file declares them
def _builtin_box_hypotheses(W, H, D):
    ny = 4
    nx, nz = (max(2, 2 * round(ny * a / H / 2)) for a in (W, D))
    return {
        "nx": Hypothesis("nx", nx, "mesh cells along the width (x)", "", (1, MAX_CELLS[3]), integer=True),
        "ny": Hypothesis("ny", ny, "mesh cells along the height (y)", "", (1, MAX_CELLS[3]), integer=True),
        "nz": Hypothesis("nz", nz, "mesh cells along the depth (z)", "", (1, MAX_CELLS[3]), integer=True),
        "pattern": Hypothesis("pattern", "mirrored", "tetrahedra of each cell (mirrored: Kuhn's 6 tets "
                              "reflected cell by cell, mirror-symmetric)", choices=TET_PATTERNS),
    }


#: hypotheses every rectangle scene has, unless its file declares them
def _builtin_hypotheses(W, H):
    ny = 10
    nx = max(2, 2 * round(ny * W / H / 2))
    return {
        "plane": Hypothesis("plane", "strain", "plane strain (a slice of a long or deep object) or plane stress "
                            "(a thin plate)", choices=PLANES),
        "nx": Hypothesis("nx", nx, "mesh cells along the width (the engine chooses, see mesh_levels)", "",
                         (1, MAX_CELLS[2]), integer=True),
        "ny": Hypothesis("ny", ny, "mesh cells along the height", "", (1, MAX_CELLS[2]), integer=True),
        "pattern": Hypothesis("pattern", "union_jack", "triangulation (union_jack: crossed diagonals, "
                              "locks least)", choices=TRI_PATTERNS),
    }


def _history(p, ld, where):
    out = []
    for i, (t, v) in enumerate(ld.history):
        out.append((p.checked(t, f"{where}.history[{i}].t", lo=0.0), p.checked(v, f"{where}.history[{i}].f")))
    lit = [t for t, _ in out if not isinstance(t, Ref)]
    if len(lit) == len(out):
        d = np.diff(lit)
        if np.any(d < 0) or np.any((d[1:] == 0) & (d[:-1] == 0)):
            _err(f"{where}.history", f"times must not decrease (one repeat = a jump), got {lit}")
    return tuple(out)


def _region(reg, where, box):
    if isinstance(reg, RegionBox):
        return {"x_mm": tuple(float(a) for a in reg.x_mm), "y_mm": tuple(float(a) for a in reg.y_mm)}
    if not box and reg not in SIDES:
        _err(f"{where}.region", f"a side is one of {list(SIDES)}, got {show(reg)}")
    return reg


# -- marker data ---------------------------------------------------------------------------

REQUIRED_COLUMNS = ("trial", "marker", "t_s", "x_mm", "y_mm")
OPTIONAL_COLUMNS = ("z_mm", "frame_name")


def read_marker_table(text: str, where: str):
    """Parse a marker CSV: {(trial, marker): [(t, x, y, z, name), ...]} in file order.

    Columns: trial, marker (integers), t_s (s, >= 0), x_mm, y_mm (mm; empty or nan =
    missing, skipped), optional z_mm and frame_name. Lines starting with '#' are
    comments.
    """
    if text.startswith("\ufeff"):     # a spreadsheet's UTF-8 byte-order mark: not part of 'trial'
        text = text[1:]
    numbered = [(k, ln) for k, ln in enumerate(text.splitlines(), start=1)
                if ln.strip() and not ln.lstrip().startswith("#")]
    if not numbered:
        _err(where, "no header line")
    lineno = [k for k, _ in numbered]
    try:
        rows = list(csv.reader(io.StringIO("\n".join(ln for _, ln in numbered))))
    except csv.Error as exc:          # a field beyond csv's 131,072-character limit, a stray NUL
        _err(where, f"is not a marker table ({exc})")
    head = [h.strip() for h in rows[0]]
    missing = [c for c in REQUIRED_COLUMNS if c not in head]
    unknown = [c for c in head if c not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS]
    if missing or unknown or len(set(head)) != len(head):
        _err(where, f"columns must be {list(REQUIRED_COLUMNS)} plus optional {list(OPTIONAL_COLUMNS)}; "
             f"missing {missing}, unknown {unknown}" + (", repeated names" if len(set(head)) != len(head) else ""))
    col = {c: i for i, c in enumerate(head)}
    table: dict = {}
    for row_k, r in enumerate(rows[1:], start=1):
        ln = lineno[row_k] + 1      # reported as 'line ln - 1': the file's line number
        if len(r) != len(head):
            _err(f"{where}, line {ln - 1}", f"{len(r)} fields, the header has {len(head)}")
        get = lambda c: r[col[c]].strip()
        try:
            trial, marker = int(get("trial")), int(get("marker"))
        except ValueError:
            _err(f"{where}, line {ln - 1}", f"trial and marker must be integers, got {show(get('trial'))}, "
                 f"{show(get('marker'))}")
        if not (0 <= trial <= MAX_LABEL and 0 <= marker <= MAX_LABEL):
            _err(f"{where}, line {ln - 1}", f"trial and marker must be whole numbers from 0 to {MAX_LABEL:,} "
                 f"(they are stored as 32-bit integers), got {show(get('trial'))}, {show(get('marker'))}")
        try:
            t = float(get("t_s"))
        except ValueError:
            _err(f"{where}, line {ln - 1}", f"t_s must be a number (s), got {get('t_s')!r}")
        if not (math.isfinite(t) and t >= 0):
            _err(f"{where}, line {ln - 1}", f"t_s must be finite and >= 0, got {t}")
        vals = []
        for c in ("x_mm", "y_mm", "z_mm"):
            s = get(c) if c in col else ""
            try:
                v = float(s) if s not in ("", "nan", "NaN", "NA") else math.nan
            except ValueError:
                _err(f"{where}, line {ln - 1}", f"{c} must be a number (mm) or empty, got {s!r}")
            if math.isinf(v):
                _err(f"{where}, line {ln - 1}", f"{c} must be finite, got {s!r}")
            vals.append(v)
        name = get("frame_name") if "frame_name" in col else ""
        if len(name) > 200 or not name.isprintable():
            _err(f"{where}, line {ln - 1}", f"frame_name must be at most 200 printable characters, got {show(name)}")
        seq = table.setdefault((trial, marker), [])
        if seq and t <= seq[-1][0]:
            _err(f"{where}, line {ln - 1}", f"frames out of time order for trial {trial}, marker {marker}: "
                 f"t = {t:g} s after t = {seq[-1][0]:g} s")
        seq.append((t, vals[0], vals[1], vals[2], name))
    if not table:
        _err(where, "no data rows")
    return table


def _marker_data(p, m, files, base, size):
    where = "markers"
    if len(size) == 2 and "origin_z_mm" in m.model_fields_set:
        _err(f"{where}.origin_z_mm", "only for a 3D object (shape = 'box'); a 2D scene ignores the markers' z")
    fname = m.file
    text = _read_file(files, base, fname, f"{where}.file")
    table = read_marker_table(text, f"marker file {fname!r}")
    lim = MAX_READING_SIZES * max(size)
    for (tr, mk), seq in table.items():
        for t, *xyz, _ in seq:
            far = [(c, v) for c, v in zip(("x_mm", "y_mm", "z_mm"), xyz) if abs(v) > lim]
            if far:
                c, v = far[0]
                _err(f"marker file {fname!r}", f"trial {tr}, marker {mk} at t = {t:g} s: {c} = {v:g} mm is more "
                     f"than {MAX_READING_SIZES} times the object's largest size ({max(size):g} mm) from the "
                     "image origin: a typing error? (fix the reading, or leave it empty for a missing one)")
    step = m.reading_step_mm
    res = step if m.resolution_mm is None else m.resolution_mm
    origin = tuple(p.number(m, f"origin_{c}_mm", where, place="observation") for c in "xyz"[:len(size)])
    ax = [AXES[m.x_axis], AXES[m.y_axis]]
    if abs(ax[0][0] * ax[1][0] + ax[0][1] * ax[1][1]) > 0:
        _err(where, f"x_axis and y_axis must be perpendicular, got {m.x_axis!r}, {m.y_axis!r}")
    labels = tuple(sorted(table))
    # a marker origin given by a hypothesis without bounds: the range keeping every marker on
    # the object's bounding box (object coordinate = origin + the image coordinates along it)
    for comp, (o, span) in enumerate(zip(origin[:2], ((0.0, size[0]), (0.0, size[1])))):
        if isinstance(o, Ref):
            c = np.array([ax[0][comp] * seq[0][1] + ax[1][comp] * seq[0][2] for seq in
                          (table[lab] for lab in labels) if math.isfinite(seq[0][1]) and math.isfinite(seq[0][2])])
            if c.size:
                p.positions.append((o, (span[0] - c.min(), span[1] - c.max())))
    times = sorted({r[0] for seq in table.values() for r in seq if r[0] > 0})
    if not times:
        _err(f"marker file {fname!r}", "no frame after t = 0: nothing to compare")
    names = {}
    for seq in table.values():
        for t, *_, nm in seq:
            if t > 0 and nm:
                if names.setdefault(t, nm) != nm:
                    _err(f"marker file {fname!r}", f"frame_name differs between rows at t = {t:g} s")
    ini = np.full((len(labels), 2), np.nan)
    z0 = np.full(len(labels), np.nan)
    meas = np.full((len(times), len(labels), 2), np.nan)
    t_index = {t: k for k, t in enumerate(times)}
    for c, lab in enumerate(labels):
        seq = table[lab]
        if seq[0][0] != 0.0 or not (math.isfinite(seq[0][1]) and math.isfinite(seq[0][2])):
            _err(f"marker file {fname!r}", f"trial {lab[0]}, marker {lab[1]} has no position at t = 0 "
                 "(its initial position, frame 0): give it, or remove the marker's rows")
        ini[c] = seq[0][1:3]
        z0[c] = seq[0][3]
        for t, x, y, *_ in seq[1:]:
            meas[t_index[t], c] = (x - ini[c, 0], y - ini[c, 1])
    if np.isnan(meas).all():
        _err(f"marker file {fname!r}", "every reading after t = 0 is empty: nothing to compare (give the "
             "markers' positions in the later frames)")
    notes = []
    read = np.isfinite(meas).any(axis=2).any(axis=0)      # (n_obs,) some component read
    for tr in sorted({t for t, _ in labels}):
        if not any(read[c] for c, lab in enumerate(labels) if lab[0] == tr):
            # a sweep comparing it is refused (sweep.engine.spec); one that leaves it out is not
            notes.append(f"trial {tr} has no reading after t = 0 (every later x_mm or y_mm is empty): a sweep "
                         "comparing it is refused; leave it out of the spec's trials, or give its readings")
    z_later = sum(1 for seq in table.values() for t, *xyz, _ in seq[1:] if math.isfinite(xyz[2]))
    if z_later:
        notes.append(f"the marker file gives {z_later} z_mm readings after t = 0; they are not compared (the "
                     "engine compares the x and y displacements" + ("" if len(size) == 3 else
                                                                   " of a 2D section") + "; z at t = 0 places "
                     "a marker" + (" in depth)" if len(size) == 3 else ", and is ignored in 2D)"))
    # displacements in the object's axes: d_obj = ex d_x + ey d_y
    # the axes are signed permutations: each object component comes from one image component,
    # so a reading missing in one component leaves the other intact
    if not (ax[0] == (1.0, 0.0) and ax[1] == (0.0, 1.0)):
        img = meas.copy()
        for j, a in enumerate(ax):
            i = 0 if a[0] != 0 else 1
            meas[..., i] = a[i] * img[..., j]
    ft = m.frame_times_s
    if ft is not None:
        if len(ft) != len(times) + 1:
            _err(f"{where}.frame_times_s", f"must list one time per frame, t = 0 first ({len(times) + 1} "
                 f"frames in the data file), got {show(ft)}")
        ft = tuple(p.checked(t, f"{where}.frame_times_s[{i}].t", lo=0.0) for i, t in enumerate(ft))
        if ft[0] != 0.0:
            _err(f"{where}.frame_times_s[0]", "frame 0 (the initial positions) is at t = 0")
        ft = ft[1:]
    names = tuple(names.get(t, f"t={t:g}s") for t in times)
    if len(size) == 3:
        zi = np.nan_to_num(z0)
        if isinstance(origin[2], Ref):
            p.positions.append((origin[2], (-zi.min(), size[2] - zi.max())))
        elif np.any(origin[2] + zi < -1e-9 * size[2]) or np.any(origin[2] + zi > size[2] * (1 + 1e-9)):
            _err(f"{where}.origin_z_mm", f"markers at z = origin_z_mm + the file's z_mm must lie within the "
                 f"object's depth (0 to {size[2]:g} mm)")
    return MarkerData(labels, ini, z0, meas, np.array(times), names, step, res, origin, tuple(ax), ft,
                      fname, tuple(notes)), fname


def _read_file(files, base, name, where):
    if name in files:
        return files[name]
    if base is None:
        _err(where, f"file {name!r} is not carried with the scene")
    if not isinstance(name, str):
        _err(where, f"must be a path (text, relative to the scene file), got {show(name)}")
    path = Path(base) / name
    _check_data_path(path, where, MAX_DATA_BYTES)
    try:
        text = path.read_text(encoding="utf-8")     # universal newlines, as the carried texts always were
    except UnicodeDecodeError as exc:
        _err(where, f"{show(str(path), 200)} is not UTF-8 text (byte {exc.start})")
    except OSError as exc:
        _err(where, f"cannot read {show(str(path), 200)}: {exc.strerror or exc}")
    files[name] = text
    return text


def _check_data_path(path, where, max_bytes):
    """A file a scene names: a regular file of at most ``max_bytes``, else SceneError saying what it is."""
    try:
        kind = path_kind(path)
    except ValueError as exc:
        _err(where, str(exc))
    if kind != "file":
        _err(where, f"{show(str(path), 200)} " + {"dir": "is a directory", "missing": "does not exist"}.get(
            kind, "is not a regular file"))
    size = path.stat().st_size
    if size > max_bytes:
        _err(where, f"{show(str(path), 200)} is {size / 1e6:.0f} MB; at most {max_bytes / 1e6:.0f} MB")


# -- the scene file ------------------------------------------------------------------------

def parse_scene(text: str, base_dir=None, files=None, path: str = "") -> SceneDef:
    """Validate a scene file's ``text`` and return its :class:`SceneDef`.

    ``base_dir``: where the files it names are read from; ``files``: their texts
    already read ({name: text}; a worker gets them with the scene). Each field is checked
    against :mod:`sweep.scenes.schema` (types, ranges, unknown keys, defaults); what follows
    here needs several fields, the hypotheses or the files the scene names.
    """
    files = dict(files or {})
    what = f"scene file{' ' + repr(path) if path else ''}"
    check_nesting(text, what)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{what} is not valid TOML: {exc}") from exc
    except (RecursionError, MemoryError):
        raise SceneError(f"{what} nests too deeply for a scene file") from None
    check_parsed(raw, what)
    for k in raw.get("hypotheses", {}) if isinstance(raw.get("hypotheses"), dict) else ():
        _check_hypothesis_name(k)      # before any message echoes a name
    try:
        f = check_scene_fields(raw)
    except SchemaError as exc:
        raise SceneError(str(exc)) from None
    name, ob = f.scene.name, f.object
    shape, given = ob.shape, ob.model_fields_set
    box = shape in ("box", "tet_mesh")         # a 3D object
    declared = {k: _hypothesis(k, h) for k, h in f.hypotheses.items()}

    # the object: its size first (built-in hypotheses and derived bounds depend on it)
    if shape == "tet_mesh":
        tet = read_tet_file(files, base_dir, ob.mesh_file)
        lo, hi = tet.nodes.min(axis=0), tet.nodes.max(axis=0)
        if np.any(np.abs(lo) > 1e-9 * np.ptp(tet.nodes, axis=0).max()):
            _err("object.mesh_file", f"{ob.mesh_file!r}: the mesh's bounding box must start at (0, 0, 0) mm "
                 f"(its corner is the object frame's origin), got {lo.tolist()}")
        W, H, D = (float(a) for a in hi)
        area, builtin = float(tet.volumes().sum()), {}
    elif shape == "mesh":
        nodes, tris = read_mesh_file(files, base_dir, ob.mesh_file)
        lo, hi = nodes.min(axis=0), nodes.max(axis=0)
        if np.any(np.abs(lo) > 1e-9 * np.ptp(nodes, axis=0).max()):
            _err("object.mesh_file", f"the mesh's bounding box must start at (0, 0) mm (its lower-left "
                 f"corner is the object frame's origin), got {lo.tolist()}")
        W, H, D = float(hi[0]), float(hi[1]), ob.thickness_mm
        area, builtin = _mesh_area(nodes, tris), {"plane": _builtin_hypotheses(W, H)["plane"]}
    else:
        W, H, D = ob.width_mm, ob.height_mm, ob.depth_mm if box else ob.thickness_mm
        area = W * H
        builtin = _builtin_box_hypotheses(W, H, D) if box else _builtin_hypotheses(W, H)
    hyps = dict(builtin)
    hyps.update(declared)
    p = _Parser(hyps)
    mass = ob.mass_g
    obj = dict(shape=shape, width_mm=W, height_mm=H, thickness_mm=None if box else D, depth_mm=D if box else None,
               mass_g=mass, density_kg_m3=ob.density_kg_m3, area_mm2=None if mass is None else
               area / D if shape == "tet_mesh" else area, mesh_file=getattr(ob, "mesh_file", None),
               plane="3d" if box else p.choice(ob, "plane", "object"), gravity=bool(ob.gravity),
               rested_s=ob.rested_s)
    if ob.rested_s is not None and not ob.gravity:
        _err("object.rested_s", "only with gravity = true (how long the object rested under its own weight)")
    if shape in ("rectangle", "box"):
        keys = ("nx", "ny", "nz") if box else ("nx", "ny")
        for k in keys:        # a hypothesis' bounds may exceed the cells allowed: its mesh is counted below
            obj[k] = p.checked(getattr(ob, k), f"object.{k}", lo=1)
            obj[k] = obj[k] if isinstance(obj[k], Ref) else getattr(ob, k)
        fixed_cells = [obj[k] for k in keys if not isinstance(obj[k], Ref)]
        if len(fixed_cells) == len(keys):
            check_mesh_size(fixed_cells, "object." + "/".join(keys))
        obj["pattern"] = p.choice(ob, "pattern", "object")
        lv = ob.mesh_levels
        if lv is None and box:   # four levels from cells about H / 2, each halving the last
            lv = [[max(2, 2 * round(a / H)) * 2**k for a in (W, H, D)] for k in range(4)]
            lv = [[r[0], 2 * 2**k, r[2]] for k, r in enumerate(lv)]
        elif lv is None:         # five levels from cells about H / 4, each halving the last
            nx0 = max(2, 2 * round(4 * W / H / 2))
            lv = [[nx0 * 2**k, 4 * 2**k] for k in range(5)]
        check_mesh_size(lv[-1], "object.mesh_levels (its finest level, the error check's reference)")
        obj["mesh_levels"] = tuple(tuple(r) for r in lv)

    supports = []
    for i, s in enumerate(f.supports):
        w = f"supports[{i}]"
        reg = _region(s.region, w, box)
        kind = p.choice(s, "kind", w, SUPPORT_KINDS)
        kinds = set(hyps[kind.names[0]].choices) if isinstance(kind, Ref) else {kind}
        if kinds & {"fixed", "sliding"} and reg != "bottom":
            _err(f"{w}.kind", f"{sorted(kinds & {'fixed', 'sliding'})} are floors (region = 'bottom'); for "
                 "other regions use 'pinned', 'sliding_x' (free along x) or 'sliding_y'")
        if box and not isinstance(reg, str):
            _err(f"{w}.region", "a 3D object's supports are named faces ('bottom', 'top', 'left', 'right', "
                 "'front', 'back'); boxes of x_mm, y_mm are 2D only")
        supports.append(dict(region=reg, kind=kind))

    loads = []
    for i, ld in enumerate(f.loads):
        w, kind = f"loads[{i}]", ld.kind
        out = dict(kind=kind, name=f"{kind}{i}" if ld.name is None else ld.name)
        if out["name"] in [other["name"] for other in loads]:
            _err(f"{w}.name", f"must be a unique string, got {out['name']!r}")
        out["moves_with_offset"] = ld.moves_with_offset
        if ld.lift_s is not None:
            out["lift_s"] = p.number(ld, "lift_s", w)
        if box and kind not in LOAD_KINDS_3D:
            _err(f"{w}.kind", f"{kind!r} is a 2D load; a 3D object (shape = 'box') takes {list(LOAD_KINDS_3D)}")
        for k in ("z_mm", "fixed_end", "pivot_beyond_mm") if not box else ():
            if k in ld.model_fields_set:
                _err(f"{w}.{k}", "only for a 3D object (shape = 'box')")
        if box and "slice" in ld.model_fields_set:
            _err(f"{w}.slice", "a 3D object has no slice: the weight acts on its disc (or strip) of the top face")
        if kind == "weight":
            out.update(mass_g=p.number(ld, "mass_g", w), diameter_mm=p.number(ld, "diameter_mm", w, hi=W),
                       footprint=p.choice(ld, "footprint", w), slice=p.choice(ld, "slice", w),
                       model=p.choice(ld, "model", w), x_mm=p.position(ld, "x_mm", w, (0.0, W), W / 2),
                       push_depth_mm=p.number(ld, "push_depth_mm", w, hi=H), place_s=ld.place_s,
                       history=_history(p, ld, w))
            if box:
                out["z_mm"] = p.position(ld, "z_mm", w, (0.0, D), D / 2)
                if out["footprint"] != "disc":
                    _err(f"{w}.footprint", "a 3D weight stands on its disc (footprint = 'disc')")
        elif kind == "cylinder":
            out.update(diameter_mm=p.number(ld, "diameter_mm", w), depth_mm=p.number(ld, "depth_mm", w, hi=H),
                       x_mm=p.position(ld, "x_mm", w, (0.0, W), W / 2), history=_history(p, ld, w))
            if box:
                # a lever: the bar pivots about a fulcrum beyond one face (z = 0 'front' or z = D
                # 'back'); its push depth grows linearly from 0 there to depth_mm at the other face
                out["fixed_end"] = p.choice(ld, "fixed_end", w)
                out["pivot_beyond_mm"] = p.number(ld, "pivot_beyond_mm", w)
        elif kind == "point_force":
            out.update(x_mm=p.position(ld, "x_mm", w, (0.0, W)), y_mm=p.position(ld, "y_mm", w, (0.0, H)),
                       fx_N=p.number(ld, "fx_N", w), fy_N=p.number(ld, "fy_N", w), history=_history(p, ld, w))
        else:   # pressure on part of the top
            out.update(from_x_mm=p.position(ld, "from_x_mm", w, (0.0, W)),
                       to_x_mm=p.position(ld, "to_x_mm", w, (0.0, W)),
                       pressure_Pa=p.number(ld, "pressure_Pa", w), history=_history(p, ld, w))
            if isinstance(out["from_x_mm"], float) and isinstance(out["to_x_mm"], float) \
                    and out["to_x_mm"] <= out["from_x_mm"]:
                _err(w, f"to_x_mm ({out['to_x_mm']:g}) must exceed from_x_mm ({out['from_x_mm']:g})")
        if kind == "weight" and isinstance(out["x_mm"], float) and isinstance(out["diameter_mm"], float):
            r = out["diameter_mm"] / 2
            if out["x_mm"] - r < -1e-9 * W or out["x_mm"] + r > W * (1 + 1e-9):
                _err(f"{w}.x_mm", f"the weight ({out['diameter_mm']:g} mm) centred at {out['x_mm']:g} mm "
                     f"overhangs the object (0 to {W:g} mm)")
            if box and isinstance(out["z_mm"], float) and (out["z_mm"] - r < -1e-9 * D or
                                                           out["z_mm"] + r > D * (1 + 1e-9)):
                _err(f"{w}.z_mm", f"the weight ({out['diameter_mm']:g} mm) centred at z = {out['z_mm']:g} mm "
                     f"overhangs the object's depth (0 to {D:g} mm): move it (z_mm) or give a smaller diameter")
        problem = history_fault(out, {})
        if problem:
            _err(f"{w}.{problem[0]}", problem[1])
        loads.append(out)

    markers, mfile = _marker_data(p, f.markers, files, base_dir, (W, H, D) if box else (W, H))

    # derived bounds for numeric hypotheses without bounds
    final = {}
    mesh_refs = {n for k in ("nx", "ny", "nz") if isinstance(obj.get(k), Ref) for n in obj[k].names}
    for n, h in hyps.items():
        if n in mesh_refs and h.choices is None and not h.integer:
            h = Hypothesis(h.name, h.default, h.doc, h.unit, bounds=h.bounds, integer=True)
        if h.choices is None and h.bounds is None:
            b = _derive_bounds(n, p, W, H)
            if b is None:
                _err(f"hypotheses.{n}", "bounds = [lo, hi] needed (it does not place anything on the "
                     "object, so they cannot follow from its size)")
            h = Hypothesis(h.name, h.default, h.doc, h.unit, bounds=b, integer=h.integer)
        try:
            h.check(h.default)
        except ValueError as exc:
            _err(f"hypotheses.{n}.default", str(exc))
        final[n] = h
    unused = [n for n in declared if n not in p.used]
    if unused:
        _err("hypotheses", f"{unused} declared but used by no field (reference them as "
             "{hypothesis = \"name\"})")

    published = f.published and _published(f.published, files, base_dir, markers)
    forces = None if f.forces is None else _force_data(f.forces, files, base_dir, loads, markers)
    trial_hyps = _trial_hypotheses(f.trials, final, markers)
    if shape in ("rectangle", "box"):          # the mesh of the hypotheses' defaults
        dflt = {n: h.default for n, h in final.items()}
        check_mesh_size([value(obj[k], dflt) for k in (("nx", "ny", "nz") if box else ("nx", "ny"))],
                        "object (its cells at the hypotheses' defaults)")
    source = dict(toml=text, files=files, markers_file=mfile)
    hyp_order = tuple(final[n] for n in list(declared) + [n for n in builtin if n not in declared])
    return SceneDef(name=name, title=name if f.scene.title is None else f.scene.title, doc=f.scene.doc, obj=obj,
                    supports=tuple(supports), loads=tuple(loads), markers=markers, hypotheses=hyp_order,
                    published=published, source=source, path=str(path), trial_hypotheses=trial_hyps,
                    forces=forces)


def _trial_hypotheses(tables: dict, hyps: dict, markers) -> dict:
    """``[trials.N]`` checked: N a trial of the marker file, each key a declared hypothesis (not a
    mesh size: one mesh serves every trial), each value within its bounds or choices."""
    out = {}
    for key, vals in tables.items():
        w = f"trials.{key}"
        try:
            t = int(key)
        except ValueError:
            t = None
        if t is None or str(t) != key.strip():
            _err(w, f"a trial number (an integer), got {key!r}")
        if t not in markers.trials:
            _err(w, f"trial {t} is not in the marker file (its trials: {list(markers.trials)})")
        row = {}
        for name, v in vals.items():
            h = hyps.get(name)
            if h is None:
                _err(f"{w}.{name}", f"not a hypothesis of this scene (declared: {sorted(hyps)}); a trial's own "
                     "set-up gives values of hypotheses the fields reference")
            if name in ("nx", "ny", "nz", "pattern"):
                _err(f"{w}.{name}", "the mesh (its cells and triangulation) is one for every trial; not a "
                     "trial's set-up")
            try:
                row[name] = h.check(v)
            except ValueError as exc:
                _err(f"{w}.{name}", str(exc))
        if row:
            out[t] = row
    return out


def _published(pub, files, base_dir, markers):
    """The ``[published]`` errors read from their file, for the trial and markers it names."""
    ptext = _read_file(files, base_dir, pub.file, "published.file")
    try:
        rows = [r for r in csv.DictReader(io.StringIO("\n".join(
            ln for ln in ptext.splitlines() if ln.strip() and not ln.startswith("#"))))]
        errs = {(int(r["trial"]), int(r["marker"])): (float(r["abs_error_x"]), float(r["abs_error_y"]))
                for r in rows}
    except (KeyError, ValueError, TypeError, csv.Error) as exc:     # TypeError: a short row's None
        raise SceneError(f"published.file: every row needs trial, marker, abs_error_x, abs_error_y "
                         f"({show(str(exc))})") from None
    bad = [k for k, v in errs.items() if not all(math.isfinite(x) and x >= 0 for x in v)]
    if bad:
        _err("published.file", f"published errors must be finite and >= 0 (mm); trial, marker {bad[0]} "
             f"has {errs[bad[0]]}")
    missing = [m for m in pub.markers if (pub.trial, m) not in markers.labels or (pub.trial, m) not in errs]
    if missing:
        _err("published.markers", f"trial {pub.trial} markers {missing} are not in both the marker data and "
             "the published file")
    return dict(target=pub.target, trial=pub.trial, markers=list(pub.markers), errors=errs, source=pub.source)


def history_fault(ld, hyp):
    """(field, message) where a load's history and lift time cannot describe an experiment at
    hypothesis values ``hyp`` (a history whose factor is 0 at every time; a lift at or before the
    load is placed), else None. Fields given by a hypothesis missing from ``hyp`` are not checked
    (the scene check runs this at the ends of their ranges)."""
    try:
        pts = [(float(value(t, hyp)), float(value(v, hyp))) for t, v in ld["history"]]
        lift = float(value(ld["lift_s"], hyp)) if "lift_s" in ld else None
    except KeyError:            # a hypothesis not given: checked where its values are known
        return None
    if all(v == 0.0 for _, v in pts):
        return "history", (f"the factor is 0 at every time ({[list(p) for p in pts]}): the load never acts; "
                           "give it a nonzero factor (1 = its full size) or remove the load")
    k = next(i for i, (_, v) in enumerate(pts) if v != 0.0)
    t_on = pts[k - 1][0] if k > 0 else 0.0       # the factor leaves 0 after this time
    if lift is not None and lift <= t_on:
        return "lift_s", (f"the load is lifted at {lift:g} s, before it is placed (its history is 0 until "
                          f"{t_on:g} s): lift it later, or place it earlier")
    return None


def _derive_bounds(name, p, W, H):
    """Bounds of a hypothesis that places something: the values keeping it on the object."""
    spans = []
    for r, span in p.positions:
        if r.names == (name,) and r.scale != 0:
            lo, hi = sorted(((span[0] - r.add) / r.scale, (span[1] - r.add) / r.scale))
            spans.append((lo, hi))
    if not spans:
        return None
    return (max(s[0] for s in spans), min(s[1] for s in spans))


def _mesh_area(nodes, tris):
    p = nodes[tris]
    d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    return float(np.sum(0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])))


def read_mesh_file(files, base_dir, name):
    """(nodes (n, 2) mm, tris (m, 3)) of a triangle mesh file read with meshio (gmsh .msh, ...)."""
    import tempfile

    import meshio

    data = _mesh_bytes(files, base_dir, name)
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / Path(name).name
        f.write_bytes(data)
        said = io.StringIO()
        try:     # meshio prints its readers' complaints (and a coloured 'Error:') before it gives up
            with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
                m = meshio.read(f)
        except (Exception, SystemExit) as exc:   # meshio raises many kinds for a bad file, and its
            # VTK and Gmsh readers call sys.exit(1) on one they cannot parse
            why = one_line(said.getvalue().replace(str(f), repr(name)) or exc)
            raise SceneError(f"object.mesh_file: {show(name, 200)} is not a readable mesh ({mesh_format(name)}, "
                             f"tried by its extension): meshio says {why}") from None
    tris = [c.data for c in m.cells if c.type == "triangle"]
    other = sorted({c.type for c in m.cells if c.type not in ("triangle", "vertex") and not c.type.startswith("line")})
    if other:
        # a quad dropped without a word leaves a hole in the object (and its error then blames the load)
        _err("object.mesh_file", f"{show(name, 200)} has cells of type {other}, which the engine does not model "
             "(it takes 3-node 'triangle' cells; lines and vertices are ignored): split them into triangles")
    if not tris:
        _err("object.mesh_file", f"{name!r} has no triangle cells (found {[c.type for c in m.cells]})")
    tris = np.vstack(tris).astype(np.int64)
    pts = np.asarray(m.points, dtype=np.float64)
    if pts.shape[1] == 3 and np.ptp(pts[:, 2]) > 1e-9 * np.ptp(pts[:, :2]):
        _err("object.mesh_file", f"{name!r} is not planar (z varies): a 2D scene needs a mesh in the x-y plane")
    used = np.unique(tris)
    remap = np.full(pts.shape[0], -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    nodes, tris = pts[used, :2].copy(), remap[tris]
    from kernels import check_mesh

    try:
        check_mesh(nodes, tris)
    except ValueError as exc:
        raise SceneError(f"object.mesh_file: {name!r} fails the mesh check: {exc}") from exc
    return nodes, tris


def _mesh_bytes(files, base_dir, name) -> bytes:
    """A mesh file's bytes, carried with the scene (base64 in ``files``) once read."""
    import base64

    if name in files:
        return base64.b64decode(files[name].encode())
    path = Path(base_dir or ".") / name
    _check_data_path(path, "object.mesh_file", MAX_MESH_BYTES)
    try:
        data = path.read_bytes()
    except OSError as exc:
        _err("object.mesh_file", f"cannot read {show(str(path), 200)}: {exc.strerror or exc}")
    files[name] = base64.b64encode(data).decode()
    return data


def read_tet_file(files, base_dir, name):
    """The :class:`kernels.TetMesh` (coordinates in mm) of a tetrahedral mesh file read with meshio."""
    import tempfile

    from kernels import read_tet_mesh

    data = _mesh_bytes(files, base_dir, name)
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / Path(name).name
        f.write_bytes(data)
        try:
            return read_tet_mesh(f)
        except ValueError as exc:
            msg = one_line(str(exc).replace(str(f), repr(name)))
            if "meshio cannot read" in msg:
                msg = msg.replace("meshio cannot read it", f"not a readable mesh ({mesh_format(name)}, tried by "
                                  "its extension): meshio cannot read it")
            raise SceneError(f"object.mesh_file: {msg}") from None


def mesh_format(name) -> str:
    """The file format meshio reads ``name`` as (by its extension), for messages."""
    suffix = Path(str(name)).suffix.lower()
    try:
        from meshio._helpers import _filetypes_from_path

        kinds = _filetypes_from_path(Path(str(name)))
        return f"{suffix or 'no extension'}: {' or '.join(kinds)}"
    except Exception:           # an extension meshio does not know, or a meshio without the helper
        return f"{suffix or 'no extension'}: a format meshio does not know"


def one_line(x, limit: int = 300) -> str:
    """``str(x)`` (an exception shows its type) on one line, cut to ``limit`` characters."""
    text = f"{type(x).__name__}: {x}" if isinstance(x, BaseException) else str(x)
    text = " ".join(text.split())
    return text if len(text) <= limit else text[:limit] + "..."


def scene_from_source(source: dict, path: str = "") -> SceneDef:
    """Rebuild a :class:`SceneDef` from its carried source (what workers and result files hold)."""
    return parse_scene(source["toml"], None, source["files"], path=path)


#: spec and scene files are small; anything larger is not one (and is not read into memory)
MAX_TEXT_BYTES = 16_000_000
#: data files a scene names (marker and published CSVs) and mesh files: larger ones are refused
#: before they are read (a video's marker table of 1,000 frames x 50 markers is about 4 MB)
MAX_DATA_BYTES = 64_000_000
MAX_MESH_BYTES = 256_000_000
#: the most nodes a mesh may have: a 3D box of 48 x 16 x 48 cells (39,200 nodes) needs 8 GB and
#: 51 s to factorize on the 2-core development machine; a 2D mesh of 1,000 x 1,000 cells ~2 GB
MAX_NODES = {2: 1_100_000, 3: 60_000}
#: parsed spec and scene files nest at most this deep (arrays, tables, dotted keys)
MAX_NESTING = 8
#: trial and marker numbers at most (the result file stores them as integers)
MAX_LABEL = 2**31 - 1
#: readings (mm) farther than this many times the object's largest size from the image origin
#: are typing errors (a misplaced exponent), not positions on the object
MAX_READING_SIZES = 100
#: integers beyond this are no count or size this engine takes (and do not fit a float exactly)
MAX_INT = 2**53

#: string literals of TOML and JSON (multi-line, basic, literal; an escape takes the character
#: after it, so an escaped quote ends nothing) and TOML comments, removed (whichever starts first,
#: scanning left to right) before counting nesting. Every alternative consumes what it starts
#: (possessive loops; a string never closed ends at its line's end, or the text's for the
#: multi-line kinds), so no match fails part-way and the scan is linear in the text
_STRINGS = re.compile(r'"""(?:[^"\\]|\\[\s\S]|\\\Z|"(?!""))*+(?:"""|\Z)'
                      r"|'''(?:[^']|'(?!''))*+(?:'''|\Z)"
                      r'|"(?:[^"\\\n]|\\.|\\$)*+(?:"|$)'
                      r"|'[^'\n]*+(?:'|$)"
                      r"|#[^\n]*+", re.M)
#: runs of key characters and dots (strings are "" by then): a dotted key, bare or quoted, at a
#: line's start, in a [table] header or inside an inline table; numbers have one dot at most
_KEY_RUN = re.compile(r'[A-Za-z0-9_\-". \t]+')


def check_nesting(text: str, what: str, error=None, limit: int = MAX_NESTING) -> None:
    """Refuse ``text`` (TOML or JSON) that nests deeper than ``limit`` before any parser sees it:
    brackets and braces outside strings, and dotted keys (``a.b.c = 1``). Python's parsers
    recurse (a 100,000-deep array is a RecursionError) or build the tree first (a 100,000-part
    dotted key costs a minute and gigabytes), so the check is lexical and linear."""
    error = error or SceneError
    bare = _STRINGS.sub('""', text)
    b = np.frombuffer(bare.encode("utf-8", "replace"), dtype=np.uint8)
    step = np.zeros(b.size, dtype=np.int64)
    step[(b == ord("[")) | (b == ord("{"))] = 1
    step[(b == ord("]")) | (b == ord("}"))] = -1
    depth = int(np.cumsum(step).max()) if step.size else 0
    dots = max((m.group(0).count(".") for m in _KEY_RUN.finditer(bare)), default=0)
    if depth > limit + 1 or dots >= limit:
        raise error(f"{what} nests deeper than {limit} levels (arrays, tables or dotted keys); "
                    "a spec or scene is a few flat tables")


def check_parsed(obj, what: str, error=None) -> None:
    """Refuse integers beyond :data:`MAX_INT` anywhere in a parsed file, naming the field (TOML
    and JSON allow integers of any length; no count or size here is one, and they overflow
    floats)."""
    error = error or SceneError
    stack = [(obj, "")]
    while stack:
        node, where = stack.pop()
        items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
        for k, v in items:
            at = (f"{where}.{k}" if where else str(k)) if isinstance(k, str) else f"{where}[{k}]"
            if isinstance(v, int) and not isinstance(v, bool) and abs(v) > MAX_INT:
                raise error(f"{what}: {at} = an integer of {len(str(abs(v)))} digits; numbers here are at most "
                            f"{MAX_INT:.3g} in magnitude")
            if isinstance(v, (dict, list)):
                stack.append((v, at))


def path_kind(path) -> str:
    """'file', 'dir' or 'missing'; ValueError with the reason for a path the OS refuses to look up
    (a NUL byte, a name too long, a component that is a file)."""
    try:
        p = Path(path)
        return "dir" if p.is_dir() else "file" if p.is_file() else "missing" if not p.exists() else "other"
    except ValueError as exc:        # embedded NUL
        raise ValueError(f"{show(str(path))} is not a usable path ({exc})") from None
    except OSError as exc:
        raise ValueError(f"{show(str(path))} is not a usable path ({exc.strerror or exc})") from None


def read_text_file(path, what: str, error=SceneError) -> str:
    """The text of ``path``, or ``error`` saying it is a directory, missing or unreadable."""
    path = Path(path)
    try:
        kind = path_kind(path)
    except ValueError as exc:
        raise error(f"{what} {exc}") from None
    if kind == "dir":
        raise error(f"{what} {show(str(path), 200)} is a directory")
    if kind != "file":
        raise error(f"{what} {show(str(path), 200)} does not exist" if kind == "missing" else
                    f"{what} {show(str(path), 200)} is not a regular file")
    try:
        size = path.stat().st_size
        if size > MAX_TEXT_BYTES:
            raise error(f"{what} {str(path)!r} is {size / 1e6:.0f} MB; a text file here is at most "
                        f"{MAX_TEXT_BYTES / 1e6:.0f} MB")
        text = path.read_bytes().decode("utf-8")
        return text[1:] if text.startswith("\ufeff") else text      # an editor's byte-order mark
    except UnicodeDecodeError as exc:
        raise error(f"{what} {str(path)!r} is not UTF-8 text (byte {exc.start}: "
                    f"{exc.object[exc.start:exc.start + 1]!r})") from None
    except OSError as exc:
        raise error(f"{what} {str(path)!r} cannot be read: {exc.strerror or exc}") from None


def load_scene_file(path) -> SceneDef:
    """Read and validate a scene file from disk."""
    path = Path(path)
    text = read_text_file(path, "scene file")
    # the files a scene names lie beside the file itself, also when it is reached through a link
    return parse_scene(text, path.resolve().parent, path=str(path))
