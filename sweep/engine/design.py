"""A design check before any sweep: which parameters an experiment's design identifies, how
precisely, why not, and which change to the design would identify the rest.

The check is :func:`sweep.engine.intervals.fit_interval` run on the design instead of on
data: at the grid's centre and corners (the swept continuous axes, moduli and viscosities in
log; at most :data:`MAX_CORNERS` corners), on the scene's coarsest mesh level that simulates,
every frame of the marker file and every compared marker counted as read (a planned
experiment's file has empty readings), the simulated displacements taken as the data (no
misfit: the intervals are the reading errors' alone, the rounding model of
:mod:`sweep.engine.intervals` at the scene's ``reading_step_mm``). A parameter is identified
by the design where it is identified at the centre; the corners say whether that holds over
the grid.

Suggestions (:func:`suggest`) are checked by the same computation on a changed design: the
scene file and marker file rewritten (more frames over the same time, frames to twice the
time, a load lifted at the last frame and the recovery filmed to twice the time), each planned
and checked at the centre. :func:`plan_design` searches frame layouts and lift times within
bounds for the smallest predicted intervals of named parameters, and
:func:`marker_template` writes the marker file a lab fills in.

Entry points: ``python run_sweep.py design SPEC`` (:func:`sweep.cli.cmd_design`) and the
one-line check at the start of every ``run`` (:func:`check_spec`).
"""
from __future__ import annotations

import itertools
import math
import time
import tomllib
from dataclasses import dataclass, field

import numpy as np

from .intervals import Z95, FitInterval, combination_text, fit_interval
from .objective import LOG_PARAMETERS, ParameterSpace, evaluate, force_parts, readings_vector, swept_continuous

#: the target a design is checked for: every compared trial and marker, one parameter set
DESIGN_TARGET = "joint_same_offset"
#: the most grid corners checked (a seeded choice of them beyond: 2^n grows fast)
MAX_CORNERS = 32
#: frames of a suggested video (over the scene's window, or to twice it)
SUGGESTED_FRAMES = 20


@dataclass
class DesignCase:
    """One checked point: its label ('centre', 'corner k'), physical parameters, and the
    interval there (``interval.reason`` set where it could not be computed)."""

    label: str
    params: dict
    interval: FitInterval


@dataclass
class Suggestion:
    """A changed design and its predicted intervals at the centre (None: not checkable, with
    ``note`` saying why)."""

    what: str
    interval: FitInterval | None
    note: str = ""


@dataclass
class Design:
    """What :func:`check` finds. ``names``/``log``: the swept continuous parameters (fit
    coordinates, ln for log ones); ``cases``: centre first; ``identified`` (n,) at the centre;
    ``everywhere`` (n,) at every case that could be computed; ``reasons`` {name: why not};
    ``mesh``: the level used; ``n_readings``; ``seconds``."""

    names: tuple
    log: tuple
    cases: list
    identified: np.ndarray
    everywhere: np.ndarray
    reasons: dict
    mesh: dict
    n_readings: int
    n_frames: int
    seconds: float
    suggestions: list = field(default_factory=list)
    mesh_note: str = "the coarsest mesh"
    metric: str = "rms"
    data_readings: bool = False
    ranges: dict = field(default_factory=dict)       # {name: grid range in fit coordinates}
    n_force_readings: int = 0                        # measured forces ([forces]) the check counts

    @property
    def centre(self) -> FitInterval:
        return self.cases[0].interval

    @property
    def unidentified(self) -> list:
        return [n for n, ok in zip(self.names, self.identified) if not ok]


# ------------------------------------------------------------------ the spec a check runs on
def _raw_of(data: dict) -> dict:
    """A read spec's data (:class:`~sweep.engine.spec.SweepInput`) as the raw spec it came
    from, every hypothesis it fixed (defaults included) given explicitly."""
    from .spec import DERIVED, INPUT_ONLY

    from .model import scene_model

    d = {k: v for k, v in data.items() if k not in INPUT_ONLY + DERIVED + ("scene_source", "grid_values")}
    d["grid"] = data["grid_values"]
    per_trial = set(scene_model(data["scene_source"]).per_trial_names())     # each trial's own: not a spec's
    d["hypotheses"] = {k: v for k, v in data["fixed"].items() if k not in data["grid_values"] and k not in per_trial}
    return d


def design_inputs(inp, scene_source: dict | None = None) -> list:
    """The read spec ``inp`` (a :class:`~sweep.engine.spec.SweepInput`) on its scene's mesh
    levels, coarsest first (one entry, the spec as given, where the spec or the scene fixes
    the mesh), with the scene ``scene_source`` instead of its own if given."""
    from .model import scene_model
    from .spec import read_spec

    raw = _raw_of(inp.data)
    source = scene_source if scene_source is not None else inp.data["scene_source"]
    scene = scene_model(source)
    levels = scene.mesh_levels if scene.obj["shape"] in ("rectangle", "box") and not inp.data["mesh_by_spec"] \
        else None
    if not levels:
        return [read_spec(raw, scene_source=source)]
    out = []
    for lv in levels:
        r = dict(raw, hypotheses=dict(raw["hypotheses"], **scene.level_hyp(lv)))
        out.append(read_spec(r, scene_source=source))
    return out


def on_mesh(spec, level_hyp: dict):
    """A planned spec's copy on another mesh (its form, path and step fraction kept): what the
    check at the start of a run simulates, without planning again."""
    from .spec import SweepSpec

    data = dict(spec.data, hypotheses=dict(spec.data["hypotheses"], **level_hyp), grid_level=None)
    return SweepSpec(data)


def every_reading(spec) -> np.ndarray:
    """(n_states, n_obs, 2) bool: every frame of every marker counted as read (the design)."""
    return np.ones(spec.scene.measured().shape, dtype=bool)


# ------------------------------------------------------------------ the check
def design_points(axes: dict, max_corners: int = MAX_CORNERS, seed: int = 0) -> list:
    """[(label, {name: value})]: the grid's centre and corners over its swept continuous axes
    (the middle in log for moduli and viscosities with a positive lower end), every other axis
    at its first value; beyond ``max_corners`` corners, a seeded choice of them."""
    swept = swept_continuous(axes)
    base = {n: (v[0] if n not in swept else None) for n, v in axes.items()}
    ends = {}
    for n in swept:
        lo, hi = float(min(axes[n])), float(max(axes[n]))
        lg = n in LOG_PARAMETERS and lo > 0
        base[n] = math.sqrt(lo * hi) if lg else 0.5 * (lo + hi)
        ends[n] = (lo, hi)
    out = [("centre", dict(base))]
    corners = list(itertools.product((0, 1), repeat=len(swept)))
    if len(corners) > max_corners:
        pick = np.random.default_rng(seed).choice(len(corners), max_corners, replace=False)
        corners = [corners[i] for i in sorted(pick)]
    for k, c in enumerate(corners):
        p = dict(base)
        for n, side in zip(swept, c):
            p[n] = ends[n][side]
        out.append((f"corner {k + 1} (" + ", ".join(f"{n} {'lo' if s == 0 else 'hi'}" for n, s in zip(swept, c))
                    + ")", p))
    return out


def _space(spec, params) -> ParameterSpace:
    return ParameterSpace.of_grid(spec.axes(), DESIGN_TARGET, spec["trials"], start=params, scale="ln")


def _simulated(spec, space, params, readings):
    """The design's 'data' at ``params``: its simulated readings (n_res,), or None and the
    engine's reason."""
    sc = spec.scene
    n_res = readings_vector(spec, sc, DESIGN_TARGET, np.zeros(sc.measured().shape), sc.measured_force(),
                            readings).size
    ev = evaluate(space, spec, space.scaled(params)[None], np.zeros(n_res), readings)
    if not ev.ok[0]:
        return None, ev.reason[0]
    # the model's own readings (markers, forces times the weight) at the design point: the data
    return readings_vector(spec, sc, DESIGN_TARGET, ev.displacement[0],
                           None if ev.force is None else ev.force[0], readings), ""


def interval_at(spec, params, readings=None) -> FitInterval:
    """The predicted interval of the design ``spec`` at ``params`` (every reading by default)."""
    readings = every_reading(spec) if readings is None else readings
    space = _space(spec, params)
    data, why = _simulated(spec, space, params, readings)
    if data is None:
        return FitInterval(tuple(space.names), tuple(space.log), space.physical(space.scaled(params)),
                           reason=f"the design point was not simulated: {why}")
    return fit_interval(space, spec, params, data, readings)


def _mesh_note(spec) -> str:
    """'the coarsest mesh (12 x 5)', or the spec's where it fixes the mesh (``design_mesh``: what
    :func:`design_spec` and :func:`check_spec` chose)."""
    scene = spec.scene
    cells = " x ".join(str(int(spec["hypotheses"][k])) for k in scene.mesh_keys if k in spec["hypotheses"])
    if not cells:
        return "the scene's mesh"
    where = spec.data.get("design_mesh", "the spec's")
    return f"{where} mesh ({cells})"


def check(spec, max_corners: int = MAX_CORNERS, data_readings: bool = False) -> Design:
    """The design check of a planned spec (on the mesh it names: :func:`check_spec` and
    :func:`design_spec` put it on the coarsest level unless the spec fixes the mesh), every
    frame of the marker file counted as read, or (``data_readings``) only the readings its data
    hold (what a run will fit)."""
    t0 = time.perf_counter()
    readings = np.isfinite(spec.scene.measured()) if data_readings else every_reading(spec)
    points = design_points(spec.axes(), max_corners if swept_continuous(spec.axes()) else 0)
    cases = [DesignCase(label, p, interval_at(spec, p, readings)) for label, p in points]
    c = cases[0].interval
    done = [k.interval for k in cases if not k.interval.reason]
    everywhere = np.all([fi.identified for fi in done], axis=0) if done else np.zeros(len(c.names), bool)
    scene = spec.scene
    d = Design(tuple(c.names), tuple(c.log), cases, np.asarray(c.identified, dtype=bool), everywhere, {},
               {k: spec["hypotheses"].get(k) for k in scene.mesh_keys}, int(c.n_residuals),
               len(scene.state_names), time.perf_counter() - t0, mesh_note=_mesh_note(spec),
               metric=spec["metric"], data_readings=data_readings, ranges=_ranges(spec))
    # the readings counted, not the interval's residuals (none where no parameter is swept)
    n_f = int(force_parts(spec, scene, DESIGN_TARGET, scene.measured_force()).size)
    d.n_readings = int(readings_vector(spec, scene, DESIGN_TARGET, np.zeros(scene.measured().shape),
                                       scene.measured_force(), readings).size) - n_f
    d.n_force_readings = n_f
    d.reasons = _reasons(spec, d)
    return d


def _ranges(spec) -> dict:
    """{parameter: its grid axis' range in the fit's coordinates (ln for moduli, viscosities)}."""
    out = {}
    for n in swept_continuous(spec.axes()):
        lo, hi = float(min(spec.axes()[n])), float(max(spec.axes()[n]))
        out[n] = math.log(hi / lo) if n in LOG_PARAMETERS and lo > 0 else hi - lo
    return out


def _reasons(spec, d: Design) -> dict:
    """{parameter: why the design does not identify it}, in the words of its known causes."""
    scene = spec.scene
    hyp = _hyp(spec)
    material = [n for n in d.unidentified if n in ("E", "C", "C_ela", "C_vis")]
    out = {}
    force = scene.has_force(hyp) or scene.forces is not None
    if material and spec["form"] == "quasi_static" and not force:
        released = any(ld.get("lift_s") is not None for ld in scene.scene.loads)
        why = ("the scene prescribes displacements only and measures no force: without inertia, scaling E "
               "and every viscosity together moves no marker"
               + ("" if released else ", and the markers follow the elastic solution of the push at every "
                  "instant: they depend on nu alone"))
        out.update({n: why for n in material})
    elif material and d.n_frames == 1:
        t = float(scene.t_out(hyp)[0]) if not scene.scene.markers.frame_times else None
        when = f"t = {t:g} s" if t is not None else "its time"
        why = (f"one frame sees one number of the material's creep, its compliance J at {when}, not the "
               "moduli and viscosities apart")
        out.update({n: why for n in material})
    for n in d.unidentified:
        out.setdefault(n, "no compared reading moves with it independently of the others")
    return out


# ------------------------------------------------------------------ changed designs
def marker_rows(scene, times, placeholders: str = "every") -> str:
    """A marker CSV: every (trial, marker) at t = 0 with its initial position (image frame), then
    one row per time of ``times`` (s). ``placeholders`` 'every': each reading the initial
    position (a changed design, whose readings a check ignores); 'one': empty readings but one
    per trial, its first marker's at the first time (a file with no reading after t = 0 is
    refused: the template a lab fills in)."""
    m = scene.scene.markers
    three = scene.dim == 3 and np.isfinite(m.initial_z_mm).any()
    rows = ["trial,marker,t_s,x_mm,y_mm" + (",z_mm" if three else "")]
    seen = set()
    for k, (t, mk) in enumerate(m.labels):
        x, y = (float(v) for v in m.initial_image_mm[k])
        z = f",{float(m.initial_z_mm[k])!r}" if three else ""
        rows.append(f"{t},{mk},0,{x!r},{y!r}{z}")
        for j, ts in enumerate(times):
            fill = placeholders == "every" or (j == 0 and t not in seen)
            rows.append(f"{t},{mk},{float(ts)!r}," + (f"{x!r},{y!r}{z}" if fill else ("," + ("," if three else ""))))
        seen.add(t)
    return "\n".join(rows) + "\n"


#: the force file a design's suggested load cell writes into its variant scene
DESIGN_FORCE_FILE = "design_forces.csv"
#: the suggested load cell's resolution, as a fraction of the largest force the grid's centre predicts
FORCE_RESOLUTION = 1e-3


def force_rows(scene, times) -> str:
    """A force CSV for a suggested load cell: every cylinder of the scene, every trial, at
    ``times`` (s), each reading a placeholder 0 (a design check replaces readings by the model's)."""
    rows = ["trial,load,t_s,force_N"]
    for t in scene.trials:
        for ld in scene.scene.loads:
            if ld["kind"] == "cylinder":
                rows += [f"{t},{ld['name']},{float(ts)!r},0" for ts in times]
    return "\n".join(rows) + "\n"


def variant_source(source: dict, times=None, lift_s: float | None = None, forces=None) -> dict:
    """A scene source with its frames at ``times`` (s, after t = 0) and/or every load not yet
    lifted lifted at ``lift_s`` (s) and/or (``forces`` = (times (s), reading step N)) a load cell
    on every cylinder read at those times: its scene file rewritten (tomli-w) and parsed again."""
    import tomli_w

    from sweep.scenes.format import parse_scene

    from .model import scene_model

    raw = tomllib.loads(source["toml"])
    files = dict(source["files"])
    if lift_s is not None:
        for ld in raw.get("loads", []):
            if ld.get("lift_s") is None:
                ld["lift_s"] = float(lift_s)
    if times is not None:
        raw.get("markers", {}).pop("frame_times_s", None)
        files[raw["markers"]["file"]] = marker_rows(scene_model(source), times)
    if forces is not None:
        f_times, step = forces
        raw["forces"] = {"file": DESIGN_FORCE_FILE, "reading_step_N": float(step)}
        files[DESIGN_FORCE_FILE] = force_rows(scene_model(source), f_times)
    return parse_scene(tomli_w.dumps(raw), None, files).source


def design_spec(inp, scene_source: dict | None = None):
    """The planned spec of a design check: ``inp`` (a read spec) on the coarsest mesh level whose
    grid centre simulates (the next finer where not: a punch on too few nodes, a marker
    outside), with ``scene_source`` instead of the spec's scene if given."""
    from .spec import plan

    from .model import scene_model
    from .spec import read_spec

    last = None
    given = inp.data["mesh_by_spec"] or not inp.scene.mesh_levels
    source = scene_source if scene_source is not None else inp.data["scene_source"]
    forced = None
    if scene_model(source).forces is not None:
        # the forces' mesh error is the sweep's mesh's (a systematic of the fit it predicts), not the
        # coarse level's the check simulates on: the plan of the sweep itself gives it
        raw = _raw_of(inp.data)
        if not inp.data["mesh_by_spec"]:          # the engine's own mesh choice, as the sweep makes it
            raw["hypotheses"] = {k: v for k, v in raw["hypotheses"].items() if k not in inp.scene.mesh_keys}
        forced = plan(read_spec(raw, scene_source=source)).data.get("force_mesh_error")
    for k, d in enumerate(design_inputs(inp, scene_source)):
        spec = plan(d)
        spec.data["design_mesh"] = "the spec's" if given else "the coarsest" if k == 0 else "the next finer"
        if forced is not None:
            spec.data["force_mesh_error"] = forced
        centre = design_points(spec.axes(), 0)[0][1]
        data, why = _simulated(spec, _space(spec, centre), centre, every_reading(spec))
        if data is not None:
            return spec
        last = why
    raise ValueError(f"the grid's centre could not be simulated on any mesh level: {last}")


def _hyp(spec) -> dict:
    """The hypothesis values of the grid's first point (fixed ones and every axis' first value)."""
    names = {h.name for h in spec.scene.hypotheses}
    return dict(spec["hypotheses"], **{k: v[0] for k, v in spec.axes().items() if k in names})


def _window(spec) -> float:
    return float(spec.scene.t_out(_hyp(spec))[-1])


def suggest(inp, spec, d: Design) -> list:
    """Changed designs for what ``d`` leaves unidentified, each checked at the centre: a video
    over the same time, frames to twice the time, the loads lifted at the last frame and the
    recovery filmed to twice the time; where the scene pushes cylinders and measures no force, a
    load cell on them (:func:`_load_cell`)."""
    c = d.centre
    pinned = all(2 * Z95 * c.se[i] <= d.ranges.get(n, math.inf) for i, n in enumerate(d.names) if d.identified[i])
    if d.identified.all() and pinned:
        return []
    T = _window(spec)
    centre = d.cases[0].params
    source = inp.data["scene_source"]
    scene = spec.scene
    lifted = all(ld.get("lift_s") is not None for ld in scene.scene.loads)
    changes = []
    if d.n_frames < SUGGESTED_FRAMES:
        changes.append((f"film {SUGGESTED_FRAMES} frames over the same {T:g} s",
                        dict(times=np.linspace(T / SUGGESTED_FRAMES, T, SUGGESTED_FRAMES))))
    changes.append((f"film {SUGGESTED_FRAMES} frames to {2 * T:g} s (twice as long)",
                    dict(times=np.linspace(2 * T / SUGGESTED_FRAMES, 2 * T, SUGGESTED_FRAMES))))
    if not lifted:
        changes.append((f"lift the load at {T:g} s and film the recovery: {SUGGESTED_FRAMES} frames to {2 * T:g} s",
                        dict(times=np.linspace(2 * T / SUGGESTED_FRAMES, 2 * T, SUGGESTED_FRAMES), lift_s=T)))
    out = []
    for what, kw in changes:
        try:
            vspec = design_spec(inp, variant_source(source, **kw))
            out.append(Suggestion(what, interval_at(vspec, centre)))
        except Exception as exc:        # noqa: BLE001 - a change the engine cannot model is reported, not raised
            out.append(Suggestion(what, None, f"not checked: {str(exc).splitlines()[0][:200]}"))
    cylinders = [ld for ld in scene.scene.loads if ld["kind"] == "cylinder"]
    if cylinders and scene.forces is None:
        out.append(_load_cell(inp, spec, centre))
    return out


def _load_cell(inp, spec, centre) -> Suggestion:
    """The suggestion to measure every cylinder's force at the design's frame times, checked: a
    load cell resolving :data:`FORCE_RESOLUTION` of the largest force the centre predicts (a first
    variant with a nominal step gives that force)."""
    source = inp.data["scene_source"]
    frames = spec.scene.t_out(_hyp(spec))
    # four readings per frame interval from the start: a load cell samples faster than a camera, and
    # the push itself (where a viscous material's force shows its dashpots) lies between frames
    n = 4 * frames.size
    times = np.linspace(frames[-1] / n, frames[-1], n)
    what = "measure the indenter's force with a load cell"
    try:
        first = design_spec(inp, variant_source(source, forces=(times, 1.0)))
        space = _space(first, centre)
        ev = evaluate(space, first, space.scaled(centre)[None])
        peak = float(np.nanmax(np.abs(ev.force))) if ev.force is not None and ev.ok[0] else math.nan
        if not (np.isfinite(peak) and peak > 0):
            return Suggestion(what, None, "not checked: the grid's centre predicts no force on the indenter")
        step = 10.0 ** math.floor(math.log10(FORCE_RESOLUTION * peak))
        vspec = design_spec(inp, variant_source(source, forces=(times, step)))
        return Suggestion(f"{what}, read every {times[0]:.3g} s and resolving {step:.2g} N (0.1 % of the "
                          f"{peak:.3g} N the grid's centre predicts)", interval_at(vspec, centre))
    except Exception as exc:        # noqa: BLE001 - reported, not raised
        return Suggestion(what, None, f"not checked: {str(exc).splitlines()[0][:200]}")


# ------------------------------------------------------------------ the words
def _interval_words(name, fi: FitInterval, i) -> str:
    if not fi.identified[i]:
        return "not identified"
    if fi.log[i]:
        return f"x/ {math.exp(Z95 * fi.se[i]):.3g}"
    return f"+/- {Z95 * fi.se[i]:.3g}"


def _combinations(fi: FitInterval) -> list:
    """The fixed combinations of unidentified parameters as 'ln E + 0.36 ln C_ela (+/- 0.05)'."""
    return [f"{combination_text(row, fi.names, fi.log)} (+/- {Z95 * se:.2g})"
            for row, se in zip(fi.fixed_combinations, fi.fixed_se)]


def _names(d) -> str:
    return ", ".join(d) if d else "none"


def report_lines(d: Design) -> list:
    """The design check as text: what the design identifies and how precisely (the expected 95 %
    interval at the centre, the range over the corners), what it does not and why, and the
    checked suggestions with their predicted intervals."""
    c = d.centre
    lines = []
    where = "the grid's centre" + (f" and {len(d.cases) - 1} corners" if len(d.cases) > 1 else "")
    forces = f" and {d.n_force_readings} force readings" if d.n_force_readings else ""
    lines.append(f"design check: {len(d.cases)} point(s) ({where}) on {d.mesh_note}, {d.n_readings} marker "
                 f"coordinates{forces} read ({d.n_frames} frame(s), " + ("the readings the data hold" if d.data_readings
                                                                        else "every frame of the marker file counted "
                                                                        "as read")
                 + f"), {d.seconds:.1f} s")
    if d.metric != "rms":
        lines.append(f"  (the spec's metric is {d.metric!r}, not least squares: these intervals are a least-squares "
                     "fit's, a guide to what the design can identify)")
    if c.reason:
        lines.append(f"  no check at the centre: {c.reason}")
        return lines
    ident = [n for n, ok in zip(d.names, d.identified) if ok]
    loose = [n for i, n in enumerate(d.names) if d.identified[i] and 2 * Z95 * c.se[i] > d.ranges.get(n, math.inf)]
    lines.append(f"  identifies {_names(ident)} of the {len(d.names)} parameters the grid varies"
                 + (f" ({_names(loose)} only to wider than the grid's range: not pinned)" if loose else "")
                 + (f"; not {_names(d.unidentified)}" if d.unidentified else ""))
    done = [k.interval for k in d.cases[1:] if not k.interval.reason]
    for i, n in enumerate(d.names):
        if not d.identified[i]:
            continue
        span = ""
        se = [fi.se[i] for fi in done if fi.identified[i]]
        rng = d.ranges.get(n, math.inf)
        if se:
            lo, hi = min(se), max(se)
            span = (f" (x/ {math.exp(Z95 * lo):.3g} to x/ {math.exp(Z95 * hi):.3g} over the corners)" if c.log[i] else
                    f" (+/- {Z95 * lo:.3g} to {Z95 * hi:.3g} over the corners)")
            wide = sum(2 * Z95 * v > rng for v in se)
            if wide:
                span += f"; wider than the grid's range at {wide} of {len(se)} corners: not pinned there"
        if not d.everywhere[i]:
            span += f"; not identified at {sum(not fi.identified[i] for fi in done)} of {len(done)} corners"
        pinned = "" if 2 * Z95 * c.se[i] <= rng else " (wider than the grid's range: not pinned)"
        lines.append(f"    {n}: expected 95 % interval {_interval_words(n, c, i)} at the centre{pinned}" + span)
    for combo in _combinations(c):
        lines.append(f"    fixed in combination only: {combo}")
    by_reason = {}
    for n in d.unidentified:
        by_reason.setdefault(d.reasons.get(n, ""), []).append(n)
    for why, names in by_reason.items():
        lines.append(f"    {', '.join(names)} not identified: {why}")
    if d.suggestions:
        lines.append("  what would identify them better (each checked the same way, at the centre):" if not d.unidentified
                     else "  what would identify them (each checked the same way, at the centre):")
        for s in d.suggestions:
            if s.interval is None:
                lines.append(f"    {s.what}: {s.note}")
            elif s.interval.reason:
                lines.append(f"    {s.what}: not checked: {s.interval.reason}")
            else:
                fi = s.interval
                got = [f"{n} {_interval_words(n, fi, i)}" for i, n in enumerate(fi.names) if fi.identified[i]]
                combos = _combinations(fi)
                lines.append(f"    {s.what}: identifies {_names(got)}"
                             + (f"; fixes {'; '.join(combos)}" if combos else ""))
    return lines


def warning(d: Design, command: str = "run_sweep.py design SPEC") -> str | None:
    """The warning ``run`` prints where the design identifies fewer parameters than the grid
    varies (None where it identifies them all); ``command``: the design command to name."""
    if d.centre.reason or d.identified.all():
        return None
    ident = [n for n, ok in zip(d.names, d.identified) if ok]
    why = "; ".join(dict.fromkeys(f"{n}: {d.reasons[n]}" if len(set(d.reasons.values())) > 1 else d.reasons[n]
                                  for n in d.unidentified))
    held = " with the readings its data hold" if d.data_readings else ""
    return (f"design check: this design identifies{held} {_names(ident)} of the {len(d.names)} parameters the "
            f"grid varies, not {_names(d.unidentified)} ({why}); `{command}` says what would")


def check_spec(spec, max_corners: int = MAX_CORNERS) -> Design:
    """The check at the start of a run: ``spec`` (planned) on the scene's coarsest mesh level
    (its form, path and step kept), the next finer where the centre does not simulate."""
    scene = spec.scene
    given = str(spec.data.get("mesh_reason", "")).startswith("set by the spec")
    levels = scene.mesh_levels if scene.obj["shape"] in ("rectangle", "box") and not given and \
        not any(k in spec.axes() for k in scene.mesh_keys) else None
    last = None
    for k, lv in enumerate(levels or [None]):
        s = spec if lv is None else on_mesh(spec, scene.level_hyp(lv))
        if lv is not None:
            s.data["design_mesh"] = "the coarsest" if k == 0 else "the next finer"
        d = check(s, max_corners, data_readings=True)
        if not d.centre.reason.startswith("the design point was not simulated"):
            return d
        last = d
    return last


# ------------------------------------------------------------------ planning a design
@dataclass
class PlannedDesign:
    """A candidate of :func:`plan_design`: its frame times (s), lift time (s, None: none), the
    predicted interval at the centre and the score (the sum of the named parameters' squared
    standard errors in grid-range units; inf where one is not identified)."""

    times: np.ndarray
    lift_s: float | None
    spacing: str
    interval: FitInterval | None
    score: float
    note: str = ""


def _score(fi: FitInterval | None, names, span: dict) -> float:
    if fi is None or fi.reason:
        return math.inf
    total = 0.0
    for n in names:
        idx = [i for i, m in enumerate(fi.names) if m == n]
        for i in idx:
            if not fi.identified[i]:
                return math.inf
            total += (fi.se[i] / span[n]) ** 2
    return total


def frame_layout(n_frames: int, t_last: float, spacing: str) -> np.ndarray:
    """``n_frames`` times after t = 0 up to ``t_last`` (s): 'uniform' (equal steps) or 'early'
    (geometric from t_last / 100: dense where a fast relaxation happens)."""
    if spacing == "uniform":
        return np.linspace(t_last / n_frames, t_last, n_frames)
    return np.geomspace(t_last / 100.0, t_last, n_frames)


def plan_design(inp, spec, d: Design, names=None, n_frames=None, until=None, lift=None) -> list:
    """Candidate designs, best first: ``n_frames`` frames (default the marker file's count, at
    least 2) ending at a quarter, half, three quarters or all of ``until`` (s; default twice the
    file's last time), spaced uniformly or densely early, with each load lifted at one of five
    times in ``lift`` = (lo, hi) s (only before the last frame) or never; each checked at the
    grid's centre and scored by the named parameters' predicted intervals (default every
    parameter the grid varies)."""
    names = list(names or d.names)
    unknown = [n for n in names if n not in d.names]
    if unknown:
        raise ValueError(f"--for: {unknown} are not parameters the grid varies ({list(d.names)})")
    T0 = _window(spec)
    until = float(until) if until is not None else 2 * T0
    n_frames = int(n_frames) if n_frames is not None else max(2, d.n_frames)
    span = d.ranges or _ranges(spec)
    lifts = [None] if lift is None else [None] + list(np.linspace(float(lift[0]), float(lift[1]), 5))
    centre = d.cases[0].params
    source = inp.data["scene_source"]
    out = []
    for frac in (0.25, 0.5, 0.75, 1.0):
        for spacing in ("uniform", "early"):
            times = frame_layout(n_frames, frac * until, spacing)
            for L in lifts:
                if L is not None and L >= times[-1]:
                    continue
                try:
                    vspec = design_spec(inp, variant_source(source, times=times, lift_s=L))
                    fi = interval_at(vspec, centre)
                    out.append(PlannedDesign(times, L, spacing, fi, _score(fi, names, span)))
                except Exception as exc:     # noqa: BLE001 - a candidate the engine cannot model is skipped, and said
                    out.append(PlannedDesign(times, L, spacing, None, math.inf,
                                             f"not checked: {str(exc).splitlines()[0][:200]}"))
    out.sort(key=lambda c: (c.score, c.times[-1]))
    return out


def marker_template(scene, times) -> str:
    """The marker CSV a lab fills in: a comment, every (trial, marker) at t = 0 with its initial
    position, then one row per planned time with empty readings, but one placeholder per trial
    (its first marker at the first time, the initial position again: a file with no reading
    after t = 0 is refused; overwrite it with the reading)."""
    return ("# planned by `run_sweep.py design --plan`: initial positions (mm, image frame) at t = 0, then the "
            "planned frame times; fill in the readings (each trial's first reading is a placeholder: its initial "
            "position)\n" + marker_rows(scene, times, "one"))


def centre_words(d: Design) -> str:
    """The expected 95 % intervals at the centre, one short phrase each."""
    c = d.centre
    return ", ".join(f"{n} {_interval_words(n, c, i)}" for i, n in enumerate(c.names))


def plan_lines(cands: list, names) -> list:
    """The planned designs as text: the best five, each with its frames, lift and intervals."""
    lines = [f"planned designs (frames and lift time minimising the predicted intervals of {', '.join(names)}; "
             f"{len(cands)} candidates checked at the grid's centre), best first:"]
    for c in cands[:5]:
        when = f"{len(c.times)} frames {c.spacing} to {c.times[-1]:.3g} s" + \
            (f", lifted at {c.lift_s:.3g} s" if c.lift_s is not None else ", never lifted")
        if c.interval is None or c.interval.reason:
            lines.append(f"  {when}: {c.note or c.interval.reason}")
            continue
        fi = c.interval
        lines.append(f"  {when}: " + ", ".join(f"{n} {_interval_words(n, fi, i)}" for i, n in enumerate(fi.names)))
    return lines
