"""Marker by marker: how well a finished sweep reproduces each measured marker, and could any point?

``python run_sweep.py verdict RESULTS.h5`` reads the stored result only (no new simulation)
and writes ``RESULTS_verdict/report.md`` with ``markers.png`` and ``verdict.h5``:

* for the best refined fit of a target, each marker's measured and simulated displacement
  per state, the residual, and a class:

  - *reproduced*: every component of the residual within 2 sigma of the reading error
    (sigma = sqrt(2) x step / sqrt(12) per displacement component, the scene's
    ``reading_step_mm``);
  - *within resolution*: the residual is larger than that but within the images'
    resolution (the scene file's ``[markers] resolution_mm``, at least its reading step:
    the MR scene's 2 mm slice interval and beads; the ultrasonic scene: its reading step);
  - *not reproduced*: beyond the resolution;

  and whether the measured move itself reaches the resolution (if it does not, the paper's
  "cannot be detected" applies and no model is asked to reproduce it). The paper does not
  say along which axis its 2 mm slice interval lies; taking 2 mm for x and y too is the
  cautious reading;
* over *every* grid point of the sweep (every hypothesis and parameter value swept), the
  smallest residual each marker alone could reach: a marker that no grid point reproduces,
  even fitted on its own, is inconsistent with the whole swept family of hypotheses.
"""
from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sweep.engine.evaluate import STATUS_OK, rms_max
from sweep.engine.fitting import MATERIAL_UNITS, parameter_words, target_columns
from sweep.engine.model import scene_model
from sweep.engine.storage import open_finished, read_guard
from sweep.plots import (FLAG, JOINT_FIT, MEASURED, MIN_FONT_PT, OWN_FIT, save_figure, series_style, set_titles,
                         simulated_path, styled, write_guard)

BLOCK = 65536          # rows of /sim read at a time (a 1e6-point file does not fit in memory twice)


class VerdictError(ValueError):
    """A file that is not a finished sweep result, or an unknown target."""


def resolution_mm(scene) -> float:
    """What the images resolve (mm): the scene's resolution, never finer than its reading step."""
    return float(max(scene.resolution_mm, scene.reading_step_mm))


def reading_sigma_mm(scene) -> float:
    """Reading error of a displacement component (mm): two readings rounded to the step."""
    return float(np.sqrt(2.0) * scene.reading_step_mm / np.sqrt(12.0))


def classify(residual, measured, sigma, resolution):
    """Per (state, marker): 'reproduced' | 'within resolution' | 'not reproduced' (or 'no reading'
    where the data have none), and detectable."""
    # a component the data do not give (NaN) is skipped; no component at all is 'no reading'
    missing = ~np.isfinite(np.asarray(measured)).any(axis=-1)
    with np.errstate(invalid="ignore"):
        r = np.fmax.reduce(np.abs(residual), axis=-1)
        cls = np.where(r <= 2 * sigma, "reproduced",
                       np.where(r <= resolution, "within resolution", "not reproduced"))
        detectable = (np.fmax.reduce(np.abs(measured), axis=-1) >= resolution) & ~missing
    cls = np.where(missing, "no reading", cls)
    return cls, detectable


def verdict(path, out_dir=None, target=None, markers=None) -> dict:
    """Write the marker-by-marker report of ``path``; see the module docstring.

    ``markers``: marker numbers to fit to instead of the target's own (e.g. the MR scene's
    marker 5, the one the paper calls detectable): the best *grid* point for those markers
    (all states) is reported, against every marker of the target's trials.
    """
    path = Path(path)
    # a part that cannot be read (missing, garbled): one VerdictError naming it, nothing written
    with open_finished(path, VerdictError) as f, \
            read_guard(path, VerdictError, "its fits, markers or per-point displacements"):
        spec = json.loads(f.attrs["spec_json"])
        if "sim/displacement_mm" not in f:
            raise VerdictError(f"{path} stores only each point's errors (store = \"errors\"); the verdict "
                               "reads every point's marker displacements: rerun the sweep with "
                               "store = \"displacements\" (the default)")
        scene = scene_model(spec["scene_source"])
        targets = list(f["refined"])
        if target is None:
            target = "joint" if "joint" in targets else targets[0]
        if target not in targets:
            raise VerdictError(f"{path} has no target {target!r} (available: {targets})")
        g = f[f"refined/{target}"]
        rms = g["rms_mm"][:]
        if not np.isfinite(rms).any():
            raise VerdictError(f"{path} has no refined fit for {target!r} (its sweep was not refined: --no-refine, or a spec with [refine] starts = 0; rerun it with a refinement into a new file)")
        r = int(np.nanargmin(rms))
        # the fitted parameters only (the group also holds displacements, forces, statuses, intervals)
        params = {k: _decode(g[k][r]) for k in spec["grid_values"] if k in g}
        forces = _forces(f, g, r, scene, list(target_columns(spec, scene, target))) if "force_N" in g else None
        for d in forces or ():      # the fit's force between and before the readings, from t = 0
            path_ = simulated_path(spec, {k: _decode(g[k][r]) for k in spec["grid_values"] if k in g}, d["trial"])
            if path_ is not None and path_[2] is not None:
                d["path_t"], d["path_N"] = path_[0], path_[2][:, d["series"]]
        err = g["marker_error_mm"][r]                              # (n_states, n_markers_total, 2)
        measured = f["markers/measured_mm"][:]
        labels = [tuple(int(v) for v in x) for x in f["markers/labels"][:]]
        status = f["points/status"][:]
        fit_note = f"best refined fit of target {target}"
        trials = list(target_columns(spec, scene, target))      # the target's trials
        if markers is not None:
            sel = [c for c, (t, m) in enumerate(labels) if m in markers and t in trials]
            if not sel:
                raise VerdictError(f"markers {markers} are not in {path} (labels {labels})")
            sim_all = f["sim/displacement_mm"]
            best_i, best_v = -1, np.inf
            for a in range(0, sim_all.shape[0], BLOCK):
                d = sim_all[a:a + BLOCK][:, :, sel]
                v = rms_max((d - measured[None][:, :, sel]).reshape(len(d), -1), axis=1)[0]
                v = np.where((status[a:a + BLOCK] == STATUS_OK) & np.isfinite(v), v, np.inf)
                if v.min() < best_v:
                    best_i, best_v = a + int(np.argmin(v)), float(v.min())
            if best_i < 0:
                raise VerdictError(f"{path} has no valid grid point")
            err = f["sim/displacement_mm"][best_i] - measured
            params = {k: _decode(f[f"points/{k}"][best_i]) for k in spec["grid_values"]}
            fit_note = f"best grid point for markers {list(markers)} (RMS {best_v:.2f} mm over them)"
        n_ok = int(np.sum(status == STATUS_OK))
        best_single = np.full(measured.shape[:2], np.inf)          # per (state, marker), over all points
        reach = np.zeros(measured.shape[:2])                        # largest simulated move
        sim = f["sim/displacement_mm"]
        for a in range(0, sim.shape[0], BLOCK):
            d = sim[a:a + BLOCK]
            ok = status[a:a + BLOCK] == STATUS_OK
            if not ok.any():
                continue
            d = d[ok]
            # fmin/fmax skip what is not there (a missing reading, a marker outside the object)
            best_single = np.fmin(best_single, np.fmin.reduce(
                np.fmax.reduce(np.abs(d - measured[None]), axis=-1), axis=0))
            reach = np.fmax(reach, np.fmax.reduce(np.fmax.reduce(np.abs(d), axis=-1), axis=0))
    pub = scene.scene.published
    shown = pub["markers"] if pub is not None and target == pub["target"] else spec["markers"]
    cols = [c for c, (t, m) in enumerate(labels) if t in trials and m in shown]
    sigma, res = reading_sigma_mm(scene), resolution_mm(scene)
    simulated = measured + err
    cls, detectable = classify(err, measured, sigma, res)
    # the fit shown is itself a candidate (a refined fit lies off the grid)
    best_single = np.fmin(best_single, np.fmax.reduce(np.abs(err), axis=-1))
    missing = ~np.isfinite(measured).any(axis=-1)
    best_single[missing] = np.nan
    single_cls = np.where(best_single <= 2 * sigma, "reproduced",
                          np.where(best_single <= res, "within resolution", "not reproduced"))
    single_cls = np.where(missing, "no reading", single_cls)
    out_dir = Path(out_dir) if out_dir else path.with_name(path.stem + "_verdict")
    with write_guard(out_dir, VerdictError):
        out_dir.mkdir(parents=True, exist_ok=True)
    rms_all = float(rms_max(err[:, cols].ravel())[0])
    units = {h.name: h.unit for h in scene.hypotheses}
    rep = dict(file=str(path), scene=scene.name, target=target, rms=rms_all, params=params, fit_note=fit_note,
               units=units,
               hypotheses=dict(spec["hypotheses"]),
               single_trial=len(scene.trials) == 1, sigma=sigma, resolution=res, labels=[labels[c] for c in cols], states=list(scene.state_names),
               measured=measured[:, cols], simulated=simulated[:, cols], residual=err[:, cols],
               cls=cls[:, cols], detectable=detectable[:, cols], best_single=best_single[:, cols],
               single_cls=single_cls[:, cols], reach=reach[:, cols], n_points=int(status.size), n_ok=n_ok,
               height_mm=float(scene.height_mm), forces=forces)
    with write_guard(out_dir, VerdictError):          # a full disk: one line, not a traceback
        _plot(rep, scene, out_dir / "markers.png")
        if rep.get("forces"):
            save_figure(forces_figure(rep["forces"]), out_dir / "forces.png", dpi=110)
        (out_dir / "report.md").write_text(_report(rep))
        _store(rep, out_dir / "verdict.h5")
    rep["report"] = str(out_dir / "report.md")
    return rep


def _decode(v):
    if isinstance(v, bytes):
        return v.decode()
    v = np.asarray(v)
    return v.tolist() if v.ndim else float(v)


def _report(rep) -> str:
    H = rep["height_mm"]
    over = rep["reach"] > H
    L = [f"# Marker by marker: {Path(rep['file']).name} (scene {rep['scene']}, target {rep['target']})", "",
         f"Fit shown: the {rep['fit_note']}; RMS over the target's markers {rep['rms']:.2f} mm; " + ", ".join(
             parameter_words(k, v, rep.get("units", {}).get(k, MATERIAL_UNITS.get(k, "")))
             for k, v in rep["params"].items()) + ".", "",
         f"Reading error sigma = {rep['sigma']:.2f} mm per component (the data's reading step); resolution "
         f"{rep['resolution']:g} mm. Classes: reproduced (residual <= 2 sigma = {2 * rep['sigma']:.2f} mm in "
         f"x and y), within resolution (<= {rep['resolution']:g} mm), not reproduced. 'Detectable': the measured "
         f"move reaches the resolution. 'Any point': over the fit shown and all {rep['n_ok']} valid grid points "
         f"({rep['n_points']} in the sweep), this marker and state alone: the smallest residual (mm, the larger "
         f"of |x|, |y|) and its class, and the largest simulated move (mm, the larger of |x|, |y| of the "
         f"simulated displacement, at whichever grid point gives it): how far the swept family can move the "
         f"marker at all, so a measured move beyond it cannot be reached by any point.",
         ""]
    if over.any():
        L += [f"Largest moves marked * exceed the object's height ({H:g} mm): they come from the grid's "
              f"softest points (lowest moduli and viscosities, largest loads), where the linear small-strain "
              f"model is outside its range (its displacements are not bounded by the object); they say the grid "
              f"reaches far enough, not that the object can "
              f"deform that much.", ""]
    for s, state in enumerate(rep["states"]):
        L += [f"## {state}", "", "| trial, marker | measured x, y (mm) | simulated x, y (mm) | residual x, y (mm) "
              "| class | detectable | any point: best residual (mm), class | any point: largest simulated move "
              "(mm) |", "|---|---|---|---|---|---|---|---|"]
        for j, (t, m) in enumerate(rep["labels"]):
            me, si, re = rep["measured"][s, j], rep["simulated"][s, j], rep["residual"][s, j]
            L.append(f"| {t}, {m} | {me[0]:+.1f}, {me[1]:+.1f} | {si[0]:+.2f}, {si[1]:+.2f} | {re[0]:+.2f}, "
                     f"{re[1]:+.2f} | {rep['cls'][s, j]} | {'yes' if rep['detectable'][s, j] else 'no'} | "
                     f"{rep['best_single'][s, j]:.2f}, {rep['single_cls'][s, j]} | {rep['reach'][s, j]:.2f}"
                     f"{' *' if over[s, j] else ''} |")
        L.append("")
    if rep.get("forces"):
        L += _force_report(rep["forces"])
    L += ["![measured and simulated marker displacements](markers.png)", "", "## Verdict", "", _text(rep), ""]
    return "\n".join(L)


def _forces(f, g, r, scene, trials) -> list:
    """Per measured force record of the target's trials: (trial, load, readings, residual RMS (N),
    largest |residual| (N), how many within 2 sigma_force, sigma_force (N), and for the figure the
    times (s), measured and fitted forces (N) of its readings)."""
    meas = f["forces/measured_N"][:]
    times = f["forces/times_s"][:]
    fit = g["force_N"][r]
    sig = float(f["forces"].attrs["sigma_N"])
    out = []
    for j, key in enumerate(f["forces/series"][:]):
        t, ld = key.decode().split(":", 1)
        if int(t) not in trials:
            continue
        have = np.isfinite(meas[:, j])
        res = fit[have, j] - meas[have, j]
        out.append(dict(trial=int(t), load=ld, series=j, n=int(have.sum()), rms=float(np.sqrt(np.mean(res ** 2))),
                        max=float(np.abs(res).max()), within=int(np.sum(np.abs(res) <= 2 * sig)), sigma=sig,
                        t=times[have], measured=meas[have, j], fitted=fit[have, j]))
    return out


@styled
def forces_figure(forces) -> Figure:
    """Each force record: measured (symbols) and the fit simulated from t = 0 (lines; joined at the
    readings where it could not be simulated again) against time, and the residual at the readings
    with its 2 sigma band."""
    fig = Figure(figsize=(8.5, 5.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax, axr = fig.subplots(2, 1, sharex=True, height_ratios=(2, 1))
    for k, d in enumerate(forces):
        st = series_style(k)
        name = f"trial {d['trial']}, {d['load']}"
        ax.plot(d["t"], d["measured"], ls="none", marker=st["marker"], color=st["color"], ms=4, mfc="none",
                label=f"{name}: measured")
        if "path_t" in d:
            ax.plot(d["path_t"], d["path_N"], ls=st["ls"], color=st["color"], lw=1.5,
                    label=f"{name}: fit, simulated from t = 0")
        else:
            ax.plot(d["t"], d["fitted"], ls=st["ls"], color=st["color"], lw=1.5,
                    label=f"{name}: fit, joined at the readings")
        axr.plot(d["t"], d["fitted"] - d["measured"], ls="none", marker=st["marker"], color=st["color"], ms=4,
                 mfc="none")
    sig = forces[0]["sigma"]
    axr.axhspan(-2 * sig, 2 * sig, color="0.88", label="2 sigma of a reading")
    ax.set_xlim(0.0, None)
    ax.set_ylabel("force pressing in (N)")
    axr.set_ylabel("fit - measured (N)")
    axr.set_xlabel("time (s)")
    ax.set_title("force against time")
    axr.set_title("residual at the readings")
    set_titles(fig, "Measured forces against the fit")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, frameon=False)
    axr.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, frameon=False)
    for a in (ax, axr):
        a.grid(alpha=0.3)
    return fig


def _force_report(forces) -> list:
    L = ["## Measured forces", "", "The fit's force of each record against the load cell's readings (sigma_force "
         f"{forces[0]['sigma']:.3g} N per reading: the reading step / sqrt(12), or the file's sd).", "",
         "| trial, load | readings | residual RMS (N) | largest residual (N) | within 2 sigma |", "|---|---|---|---|---|"]
    for d in forces:
        L.append(f"| {d['trial']}, {d['load']} | {d['n']} | {d['rms']:.3g} | {d['max']:.3g} | {d['within']} of {d['n']} |")
    return L + ["", "![measured and fitted forces](forces.png)", ""]


def _text(rep) -> str:
    cls, det = rep["cls"], rep["detectable"]
    name = lambda idx: ", ".join(f"marker {rep['labels'][j][1]} ({rep['states'][s]})" if rep["single_trial"]
                                 else f"trial {rep['labels'][j][0]} marker {rep['labels'][j][1]} ({rep['states'][s]})"
                                 for s, j in idx)
    missing = cls == "no reading"
    n = int(np.sum(~missing))
    rep_ok = list(zip(*np.nonzero(cls == "reproduced")))
    within = list(zip(*np.nonzero(cls == "within resolution")))
    bad = list(zip(*np.nonzero(cls == "not reproduced")))
    bad_det = [(s, j) for s, j in bad if det[s, j]]
    never = [(s, j) for s, j in bad_det if rep["single_cls"][s, j] == "not reproduced"]
    t = (f"Of {n} marker states, {len(rep_ok)} are reproduced within the reading error, {len(within)} within the "
         f"{rep['resolution']:g} mm resolution and {len(bad)} not"
         + (f" ({name(bad)})" if bad else "") + ". ")
    if missing.any():
        k = int(missing.sum())
        t += f"{k} marker state{' has' if k == 1 else 's have'} no reading in the data. "
    nd = int(np.sum(~det & ~missing))
    t += (f"{nd} of the measured moves are smaller than the resolution, so they cannot be told from no move. "
          if nd else "Every measured move reaches the resolution. ")
    if bad_det:
        never_set = set(never)
        some = [sj for sj in bad_det if sj not in never_set]
        if never:
            t += (f"{_cap(name(never))} cannot be reproduced by any grid point even fitted alone (best residual "
                  + ", ".join(f"{rep['best_single'][s, j]:.1f}" for s, j in never)
                  + " mm; largest simulated move " + ", ".join(f"{rep['reach'][s, j]:.1f}" for s, j in never)
                  + " mm; each state on its own): no grid point of the sweep, that is no combination of the "
                  "hypotheses and parameter values swept, reproduces them. ")
        if some:
            t += (f"{_cap(name(some))} could be matched by some grid point on its own (best residual "
                  + ", ".join(f"{rep['best_single'][s, j]:.1f}" for s, j in some)
                  + " mm), but not together with the other markers. ")
    return t


def _cap(text):
    return text[:1].upper() + text[1:]


def _initial_positions(scene, labels, params):
    """Initial positions (mm) of the markers ``labels`` in the object frame, at the fit's
    hypotheses (the frame the displacements are in: image axes may point otherwise)."""
    row = {lab: i for i, lab in enumerate(scene.labels())}
    hyp = scene.defaults()
    for k, v in params.items():
        if k in hyp:
            hyp[k] = v[0] if isinstance(v, list) else v
    ini = scene.initial_positions_mm(scene.check(hyp))
    return np.array([ini[row[tuple(lab)]] for lab in labels])


#: at most this many states get a map in markers.png (evenly spaced, the last always); all are in the report
MAX_MAPS = 6


@styled
def markers_figure(rep, scene, amplify=3.0) -> Figure:
    """Maps of measured and simulated marker displacements, one per state (a time series: up to
    :data:`MAX_MAPS` of its states, two a row), one legend below them all: the measured move a
    black arrow on top, the simulated one a dashed line to an open square, the resolution a circle
    around the measured end; a marker not reproduced has its circle and number in :data:`FLAG`."""
    from matplotlib.lines import Line2D

    pos = _initial_positions(scene, rep["labels"], dict(rep.get("hypotheses", {}), **rep["params"]))
    z = None
    if scene.dim == 3:
        h = scene.check({k: v for k, v in dict(rep.get("hypotheses", {}), **rep["params"]).items()
                         if k in {hh.name for hh in scene.hypotheses}})
        row = {lab: i for i, lab in enumerate(scene.labels())}
        depth = scene.marker_positions(h)[:, 2] * 1e3
        for t, own in scene.trial_hypotheses.items():      # each trial at its own set-up ([trials.N])
            rows = [i for lab, i in row.items() if lab[0] == t]
            depth[rows] = scene.marker_positions(scene.check(dict(h, **own)))[rows, 2] * 1e3
        z = depth[[row[tuple(lab)] for lab in rep["labels"]]]
    ns = len(rep["states"])
    sim_colour = JOINT_FIT if str(rep["target"]).startswith("joint") else OWN_FIT
    shown = np.unique(np.round(np.linspace(0, ns - 1, min(ns, MAX_MAPS))).astype(int))
    circ = rep["resolution"] * amplify
    # one extent for every map: initial positions, arrow ends and circles, with room for the labels
    ends = [pos + amplify * np.nan_to_num(rep[k][s]) for s in shown for k in ("measured", "simulated")]
    pts = np.vstack([pos] + ends)
    lo, hi = pts.min(axis=0) - circ, pts.max(axis=0) + circ
    pad = 0.06 * (hi - lo).max()
    lo, hi = lo - pad, hi + pad
    # markers in a flat band: the map at least 0.6 as high as wide (not a strip), centred on them
    grow = max(0.0, 0.6 * (hi[0] - lo[0]) - (hi[1] - lo[1])) / 2
    lo[1], hi[1] = lo[1] - grow, hi[1] + grow
    ncol = min(len(shown), 2)
    nrow = -(-len(shown) // ncol)
    w = 7.0 if ncol == 1 else 6.2              # inches a map, of which ~1 for its y label and ticks
    h = float(np.clip((w - 0.8) * (hi[1] - lo[1]) / (hi[0] - lo[0]), 3.0, 6.0)) + 0.75
    fig = Figure(figsize=(w * ncol, h * nrow + 1.0), layout="constrained")
    FigureCanvasAgg(fig)
    for k, s in enumerate(shown):
        state = rep["states"][s]
        ax = fig.add_subplot(nrow, ncol, k + 1)
        ax.plot(pos[:, 0], pos[:, 1], "o", color="0.55", ms=5, ls="none")
        sim = rep["simulated"][s]
        ok = np.isfinite(sim).all(axis=1)
        seg = np.full((3 * ok.sum(), 2), np.nan)            # start, end, gap: one line for every marker
        seg[0::3], seg[1::3] = pos[ok], pos[ok] + amplify * sim[ok]
        ax.plot(seg[:, 0], seg[:, 1], "--", color=sim_colour, lw=1.0, zorder=1.5)
        ax.plot(*(pos[ok] + amplify * sim[ok]).T, ls="none", marker="s", ms=8, mfc="none", mec=sim_colour, mew=1.6,
                zorder=4)
        vec = rep["measured"][s]
        ok = np.isfinite(vec).all(axis=1)
        ax.quiver(pos[ok, 0], pos[ok, 1], vec[ok, 0], vec[ok, 1], color=MEASURED, angles="xy", scale_units="xy",
                  scale=1.0 / amplify, width=0.005, zorder=3)
        for j, (t, m) in enumerate(rep["labels"]):
            text = str(m) if rep["single_trial"] else f"{t}.{m}"
            if z is not None:                       # a 3D scene's x-y projection: say where in z
                text += f" (z {z[j]:.0f})"
            # markers that coincide in the projection get their labels one above the other
            k = int(np.sum(np.all(np.abs(pos[:j] - pos[j]) < 0.5, axis=1)))
            bad = rep["cls"][s, j] == "not reproduced"
            ax.annotate(text, pos[j], textcoords="offset points", xytext=(4, 4 - 11 * k), fontsize=MIN_FONT_PT,
                        color=FLAG if bad else "k", fontweight="bold" if bad else "normal")
            if np.isfinite(rep["measured"][s, j]).all():
                ax.add_patch(_circle(pos[j] + rep["measured"][s, j] * amplify, circ, bad))
        ax.set_xlim(lo[0], hi[0])                   # one extent and scale for every map
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal", adjustable="datalim")   # fills its box: no label pushed over a neighbour
        ax.set_autoscale_on(True)      # not fixed: the aspect widens x or y, about the limits set
        ax.set_xlabel("x (mm, object frame)" + ("; x-y projection of the 3D scene" if z is not None else ""))
        ax.set_ylabel("y (mm, object frame, up)")
        n_bad = int(np.sum(rep["cls"][s] == "not reproduced"))
        ax.set_title(f"{state}: {n_bad} of {int(np.sum(rep['cls'][s] != 'no reading'))} markers not reproduced")
        ax.grid(alpha=0.3)
    handles = [Line2D([], [], ls="", marker="o", color="0.55", ms=5, label="initial position"),
               Line2D([], [], color=MEASURED, lw=2, label=f"measured displacement (x{amplify:g})"),
               Line2D([], [], color=sim_colour, lw=1.0, ls="--", marker="s", ms=8, mfc="none", mew=1.6,
                      label=f"simulated (x{amplify:g})"),
               Line2D([], [], ls="", marker="o", ms=12, mfc="none", mec="0.35", mew=1.2, label=f"resolution "
                      f"{rep['resolution']:g} mm (x{amplify:g}) around the measured end"),
               Line2D([], [], ls="", marker="o", ms=12, mfc="none", mec=FLAG, mew=2.2,
                      label="not reproduced (beyond the resolution)")]
    fig.legend(handles=handles, loc="outside lower center", ncol=2 if ncol > 1 else 1, frameon=False)
    more = f"; {len(shown)} of {ns} states shown (all in report.md)" if len(shown) < ns else ""
    set_titles(fig, "Marker by marker: measured and simulated",
               f"scene {rep['scene']}, simulated: the {rep['fit_note']}; arrows x{amplify:g}, resolution "
               f"{rep['resolution']:g} mm{more}")
    return fig


def _plot(rep, scene, png, amplify=3.0):
    return save_figure(markers_figure(rep, scene, amplify), png, dpi=110)


def _circle(center, radius, flagged=False):
    """The resolution around a measured end: grey, or :data:`FLAG` and thick where not reproduced."""
    from matplotlib.patches import Circle

    return Circle(center, radius, fill=False, edgecolor=FLAG if flagged else "0.35", lw=2.2 if flagged else 1.2)


def _store(rep, path):
    tmp = Path(str(path) + ".tmp")
    with h5py.File(tmp, "w") as f:
        for k in ("file", "scene", "target"):
            f.attrs[k] = rep[k]
        f.attrs["params_json"] = json.dumps(rep["params"])
        f.attrs["rms_mm"] = rep["rms"]
        f.attrs["sigma_mm"] = rep["sigma"]
        f.attrs["resolution_mm"] = rep["resolution"]
        f.attrs["states"] = json.dumps(rep["states"])
        f["labels"] = np.array(rep["labels"])
        for k in ("measured", "simulated", "residual", "best_single", "reach"):
            f[f"{k}_mm"] = rep[k]
        f["detectable"] = rep["detectable"]
        f["class"] = rep["cls"].astype("S")
        f["any_point_class"] = rep["single_cls"].astype("S")
    tmp.replace(path)
