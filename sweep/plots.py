"""Figures of a result file, for any scene: the object, its loads and markers, measured
against best-fit marker displacements, and for time series each marker's trajectory.

Every figure of the commands is drawn in one style (:data:`STYLE`, :func:`styled`): fonts of at
least :data:`MIN_FONT_PT` at the saved size, and Okabe and Ito's colour-blind-safe palette
(:data:`OKABE_ITO`) with one colour per role (measured, joint fit, a trial's own fit, loads).
"""
from __future__ import annotations

import functools
import json
import os
import textwrap
from contextlib import contextmanager
from pathlib import Path

import h5py
import matplotlib
import matplotlib.lines
import numpy as np
from cycler import cycler
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from sweep.engine.model import scene_model
from sweep.scenes.format import value

#: a scene with at least this many compared states gets trajectory panels
SERIES_STATES = 3

#: Okabe and Ito's palette ("Color Universal Design", 2008): told apart with every common
#: colour-vision deficiency, and in grey print by lightness
OKABE_ITO = {"black": "#000000", "orange": "#E69F00", "sky blue": "#56B4E9", "bluish green": "#009E73",
             "yellow": "#F0E442", "blue": "#0072B2", "vermillion": "#D55E00", "reddish purple": "#CC79A7"}
#: one colour per role, the same in every figure
MEASURED, JOINT_FIT, OWN_FIT, LOAD = (OKABE_ITO[k] for k in ("black", "vermillion", "blue", "orange"))
#: flags what is not reproduced or not identified (not a data series' colour)
FLAG = OKABE_ITO["reddish purple"]
#: one colour per series (a marker of a time series, a force record); yellow last: faint on white
SERIES_COLOURS = tuple(OKABE_ITO[k] for k in ("orange", "sky blue", "bluish green", "blue", "vermillion",
                                              "reddish purple", "black", "yellow"))
#: with the colour, a line style and a symbol per series: curves that coincide (markers placed
#: symmetrically) stay visible as two, and the figure reads without colour
SERIES_LINES = ("-", "--", "-.", ":", (0, (5, 1, 1, 1, 1, 1)), (0, (8, 2)))
SERIES_SYMBOLS = ("o", "s", "^", "D", "v", "P", "X", "*")
#: the smallest font of any figure (pt at the saved size: figures are written at their size)
MIN_FONT_PT = 9
#: the rc settings every figure is drawn and saved in
STYLE = {"font.size": 10, "axes.titlesize": 10.5, "axes.labelsize": 10, "xtick.labelsize": 9,
         "ytick.labelsize": 9, "legend.fontsize": 9, "legend.title_fontsize": 9, "figure.titlesize": 12,
         "axes.prop_cycle": cycler(color=SERIES_COLOURS), "image.cmap": "viridis", "savefig.dpi": 100}
#: titles at most this long (characters): a few words; the details go in the subtitle
TITLE_CHARS = 60


def series_style(i) -> dict:
    """Line2D keywords of the ``i``-th series: colour, line style and symbol."""
    return dict(color=SERIES_COLOURS[i % len(SERIES_COLOURS)], ls=SERIES_LINES[i % len(SERIES_LINES)],
                marker=SERIES_SYMBOLS[i % len(SERIES_SYMBOLS)])


def styled(draw):
    """Draw ``draw``'s figure in :data:`STYLE` (rc settings are read as artists are made, so the
    whole drawing runs inside it, not only the save)."""
    @functools.wraps(draw)
    def wrapper(*args, **kwargs):
        with matplotlib.rc_context(STYLE):
            return draw(*args, **kwargs)
    return wrapper


def set_titles(fig, title: str, subtitle: str = "") -> None:
    """A figure's title: a few words (at most :data:`TITLE_CHARS`), then on the lines below what
    it shows (scene, model, sweep), wrapped."""
    if len(title) > TITLE_CHARS:
        raise ValueError(f"a title of {len(title)} characters: {title!r} (put the details in the subtitle)")
    # wrapped to the figure's width (about 10 characters an inch at the title's size)
    sub = "\n".join(textwrap.wrap(subtitle, max(40, int(10 * fig.get_figwidth())))) if subtitle else ""
    fig.suptitle(title + ("\n" + sub if sub else ""))


def legend_below(ax, ncol=2, gap_pt=36, **kwargs):
    """``ax``'s legend under it, below its tick labels and x label (``gap_pt`` points under the
    axes' bottom edge: a 9 pt tick row and a 10 pt label need about 30), centred: a key that
    covers no data and no label. Constrained layout makes room for it."""
    from matplotlib.transforms import offset_copy

    return ax.legend(loc="upper center", bbox_to_anchor=(0.5, 0.0),
                     bbox_transform=offset_copy(ax.transAxes, ax.figure, y=-gap_pt, units="points"),
                     ncol=ncol, frameon=False, **kwargs)


_RECORDERS: list = []


@contextmanager
def record_figures():
    """Collect every figure :func:`save_figure` writes inside the block: {path: Figure}.

    For tests and notebooks: the figures a command writes, to inspect their axes and labels.
    """
    figs: dict = {}
    _RECORDERS.append(figs)
    try:
        yield figs
    finally:
        _RECORDERS.remove(figs)


def save_figure(fig, png, dpi=110, **kwargs) -> str:
    """Write ``fig`` to ``png`` (folders created); every figure of the commands goes through here.
    Written beside it and renamed into place: a full disk leaves no half figure (an older figure
    stays as it was) and raises OSError."""
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    tmp = png.with_name(f".{png.stem}.partial{png.suffix}")     # same suffix: the same format
    try:
        with matplotlib.rc_context(STYLE):
            fig.savefig(tmp, dpi=dpi, **kwargs)
        os.replace(tmp, png)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    for figs in _RECORDERS:
        figs[str(png)] = fig
    return str(png)


@contextmanager
def write_guard(where, error):
    """OSError while a command writes its outputs under ``where`` (a full disk, no permission):
    one ``error`` saying so, never a traceback."""
    try:
        yield
    except OSError as exc:
        raise error(f"cannot write the outputs under {where}: {exc.strerror or exc}; what was written "
                    "there is incomplete (free some space, or choose another --out, and rerun)") from None


def _fits(f, meas):
    fits = {}
    for target in list(f["refined"]):
        g = f[f"refined/{target}"]
        # the simulated displacements themselves (also where a reading is missing): stored with
        # the refined fit, and in /sim for a grid point
        if np.isfinite(g["rms_mm"][:]).any():
            r = int(np.nanargmin(g["rms_mm"][:]))
            sim = g["displacement_mm"][r] if "displacement_mm" in g else g["marker_error_mm"][r] + meas
            fits[target] = (sim, float(g["rms_mm"][r]), "refined", g, r)
        elif np.isfinite(f[f"best/{target}/rms_mm"][0]):
            g = f[f"best/{target}"]
            idx = np.atleast_1d(g["index"][0])
            sim = g["marker_error_mm"][0] + meas
            if idx.size == 1 and "sim/displacement_mm" in f:     # (errors-only files: from the error)
                sim = f["sim/displacement_mm"][int(idx[0])]
            fits[target] = (sim, float(g["rms_mm"][0]), "grid", g, 0)
    return fits


def _params(g, r, names):
    out = {}
    for n in names:
        v = g[n][r]
        out[n] = v.decode() if isinstance(v, bytes) else (np.asarray(v) if np.ndim(v) else float(v))
    return out


def simulated_path(spec: dict, params: dict, trial: int, n_times: int = 241):
    """One point's simulated path from t = 0, for drawing between and before the frames.

    Parameters
    ----------
    spec : the result file's stored spec (its ``spec_json``)
    params : {swept name: value} of the point (a per-trial ``offset_mm`` list: the trial's is taken)
    trial : the trial whose set-up is simulated
    n_times : evenly spaced output times on [0, the last frame or force reading], to which the
        frames, the force readings and the loads' history corners are added (so a push's end is
        drawn where it is)

    Returns
    -------
    (t (n_t,) s, disp (n_t, n_obs, 2) mm, force (n_t, n_series) N or None), t[0] = 0 the rest
    state (no displacement, no force); or None where the point does not simulate again (the
    figure then joins the frames).
    """
    from sweep.engine.evaluate import STATUS_OK, evaluate_points

    scene = scene_model(spec["scene_source"])
    try:
        hyp = dict(scene.defaults(), **spec["hypotheses"])
        hyp.update({k: v for k, v in params.items() if k in hyp})
        hyp = scene.check(dict(hyp, **scene.trial_hypotheses.get(trial, {})))
        frames = scene.t_out(hyp)
        knots = [float(value(t, hyp)) for ld in scene.scene.loads for t, _ in ld.get("history", ())]
        forces_t = scene.force_times()
        t_end = float(max(frames[-1], forces_t.max() if forces_t.size else 0.0))
        t = np.unique(np.concatenate([np.linspace(0.0, t_end, n_times), frames, forces_t, knots]))
        t = t[(t > 0.0) & (t <= t_end)]
        trials = list(spec["trials"])
        pts = {}
        for k, v in params.items():
            v = np.atleast_1d(v)
            if k == "offset_mm" and v.size == len(trials) and v.size > 1:
                v = v[[trials.index(trial)]]          # a joint fit's offsets: one per trial
            pts[k] = np.array(v[:1], dtype=object if isinstance(v[0], str) else np.float64)
        res = evaluate_points(dict(spec, trials=[trial]), pts, crosscheck=False, scene=scene.observed_at(t))
    except (ValueError, KeyError):
        return None
    if res["status"][0] != STATUS_OK:
        return None
    disp = np.concatenate([np.zeros((1,) + res["disp_mm"].shape[2:]), res["disp_mm"][0]])
    force = None
    if "force_N" in res:
        force = np.concatenate([np.zeros((1, res["force_N"].shape[2])), res["force_N"][0]])
    return np.concatenate([[0.0], t]), disp, force


def _draw_object(ax, scene, hyp, offset_mm, t_state=None) -> list:
    """The object's outline, its floor support and its loads (at the trial's position, an
    indenter dotted once lifted); returns the points (mm) the map must show."""
    o = scene.obj
    W, H = o["width_mm"], o["height_mm"]
    pts = [(0.0, 0.0), (W, H)]
    if o["shape"] in ("rectangle", "box", "tet_mesh"):   # 3D: the x-y outline of its bounding box
        ax.add_patch(Rectangle((0, 0), W, H, fill=False, ec="0.3", lw=1.2))
    else:
        mesh = scene.mesh(hyp)
        from matplotlib.collections import LineCollection
        edges = np.sort(np.vstack([mesh.tris[:, [0, 1]], mesh.tris[:, [1, 2]], mesh.tris[:, [2, 0]]]), axis=1)
        u, cnt = np.unique(edges, axis=0, return_counts=True)
        seg = mesh.nodes[u[cnt == 1]] * 1e3
        ax.add_collection(LineCollection(seg, colors="0.3", lw=1.2))
        pts += [tuple(seg.reshape(-1, 2).min(axis=0)), tuple(seg.reshape(-1, 2).max(axis=0))]
    for s in scene.scene.supports:
        if s["region"] == "bottom":
            ax.plot([0, W], [0, 0], color="0.3", lw=4, alpha=0.4, label=f"support: {value(s['kind'], hyp)} floor")
    for ld in scene.scene.loads:
        off = offset_mm if ld["moves_with_offset"] else 0.0
        lifted = t_state is not None and "lift_s" in ld and t_state > float(value(ld["lift_s"], hyp))
        note = " (lifted)" if lifted else ""
        if ld["kind"] == "weight":
            x = value(ld["x_mm"], hyp) + off
            R = value(ld["diameter_mm"], hyp) / 2
            ax.add_patch(Rectangle((x - R, H), 2 * R, 0.08 * H, color=LOAD, alpha=0.3 if lifted else 0.7,
                                   label=f"{ld['name']} ({value(ld['model'], hyp)}){note}"))
            pts.append((x, 1.08 * H))
        elif ld["kind"] == "cylinder":
            x = value(ld["x_mm"], hyp) + off
            R = value(ld["diameter_mm"], hyp) / 2
            d = value(ld["depth_mm"], hyp)
            end = value(ld["fixed_end"], hyp) if "fixed_end" in ld else "none"
            lever = "" if end == "none" else f", fixed at the {end}"
            ax.add_patch(Circle((x, H + R - d), R, fill=False, ec=LOAD, lw=1.8, ls=":" if lifted else "-",
                                label=f"{ld['name']} at full depth {d:.1f} mm{lever}{note}"))
            pts.append((x, H + 2 * R - d))
        elif ld["kind"] == "point_force":
            ax.plot(value(ld["x_mm"], hyp) + off, value(ld["y_mm"], hyp), "v", color=LOAD, label=ld["name"])
        elif ld["kind"] == "pressure":
            a, b = value(ld["from_x_mm"], hyp) + off, value(ld["to_x_mm"], hyp) + off
            ax.plot([a, b], [H, H], color=LOAD, lw=4, label=ld["name"])
    return pts


def _legend_once(handles: dict, ax) -> None:
    """Collect ``ax``'s labelled artists into ``handles`` {label: artist}, the first of each label."""
    for h, lab in zip(*ax.get_legend_handles_labels()):
        handles.setdefault(lab, h)


@styled
def plot_best_fits(path, png) -> str:
    """The best fits of a result file.

    A map per compared trial and state (for a time series, the last state only): the object
    (outline, supports, loads at the trial's fitted position) and the markers at their initial
    positions, the measured displacement as a black arrow and each fit's simulated one as a line
    to an open symbol (the joint fit of all trials a large square, the trial's own fit a small
    circle: symbols that coincide stay visible as a circle in a square); beside each marker its
    number and the distance (mm) between its measured and fitted displacement. Small moves are
    drawn enlarged (one factor for every map, in the subtitle). For a time series (three or more
    states) two rows more show each marker's x and y displacement against time: measured
    (symbols) and the trial's own fit simulated from t = 0 at 240 instants and more
    (:func:`simulated_path`: lines, a line style and symbol per marker). A scene with measured
    forces adds a row: each trial's force records, measured (symbols) and simulated (lines).
    A file of one grid point (a prediction) shows that point, called simulated.
    """
    with h5py.File(path, "r") as f:
        spec = json.loads(f.attrs["spec_json"])
        scene = scene_model(spec["scene_source"])
        labels = [tuple(int(a) for a in x) for x in f["markers/labels"][:]]
        meas = f["markers/measured_mm"][:]
        trials = json.loads(f["markers"].attrs["compared_trials"])
        markers = json.loads(f["markers"].attrs["compared_markers"])
        states = f["markers"].attrs["state_names"].split(",")
        names = list(spec["grid_values"])
        predict = int(f["points/status"].shape[0]) == 1
        raw = _fits(f, meas)
        if predict and not raw and "sim/displacement_mm" in f:     # a prediction: no reading to rank by
            raw = {"joint": (f["sim/displacement_mm"][0], np.nan, "grid", f["points"], 0)}
        fits = {k: v[:3] + (_params(v[3], v[4], names),) for k, v in raw.items()}
        # measured forces ([forces]): the readings and each fit's forces, for a force-time panel per trial
        forced = "forces" in f
        if forced:
            f_times = f["forces/times_s"][:]
            f_meas = f["forces/measured_N"][:]
            f_series = [tuple(x.decode().split(":", 1)) for x in f["forces/series"][:]]
            f_fit = {k: v[3]["force_N"][v[4]] for k, v in raw.items() if "force_N" in v[3]}
        model = f.attrs["model"]
    n_states = meas.shape[0]
    series = n_states >= SERIES_STATES
    # few states: one map per trial and state; a time series: the last state's map over the
    # trajectories of every marker in x and y
    maps = [(t, s) for t in trials for s in ([n_states - 1] if series else range(n_states))]
    ncol = len(trials) if series else min(len(maps), 2 if len(trials) == 1 else len(trials))
    map_rows = -(-len(maps) // ncol)
    W, H = scene.obj["width_mm"], scene.obj["height_mm"]
    shown = [c for c, (tt, m) in enumerate(labels) if tt in trials and m in markers]
    measured_any = bool(np.isfinite(meas[:, shown]).any())
    # moves small against the object are drawn enlarged (by 2, 5, 10, ...; one factor for every
    # map), measured or simulated (a prediction has no measured move)
    moves = [meas[:, shown]] + [v[0][:, shown] for v in fits.values()]
    big = max((np.nanmax(np.abs(m)) for m in moves if np.isfinite(m).any()), default=0.0)
    amp = next((a for a in (1, 2, 5, 10, 20, 50, 100) if big * a >= 0.05 * W), 100) if big > 0 else 1
    what = "misfit" if forced else "RMS"          # with forces: the combined misfit (table, docs/scenes.md)
    map_h = float(np.clip((5.4 if ncol > 1 else 6.6) * 1.25 * H / W, 2.8, 5.4))
    rows_h = [map_h] * map_rows + ([2.9, 2.9] if series else []) + ([2.9] if forced else [])
    fig = Figure(figsize=((5.8 if ncol > 1 else 7.0) * ncol + (2.6 if series or forced else 0.0), sum(rows_h) + 1.6),
                 layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(len(rows_h), ncol, height_ratios=rows_h)
    held = {k: v for k, v in spec["hypotheses"].items() if isinstance(v, str) and k != "pattern"}
    title = ("Predicted marker displacements" if predict else
             "Measured and fitted markers and forces" if forced else "Measured and fitted marker displacements")
    set_titles(fig, title, f"scene {scene.name}, {model} model ({spec['form'].replace('_', '-')} form"
               + "".join(f", {k} {v}" for k, v in held.items()) + f"); sweep {spec['name']!r}; arrows "
               + ("at true scale" if amp == 1 else f"enlarged x{amp}")
               + ("; 3D scene, x-y projection" if scene.dim == 3 else ""))
    handles: dict = {}
    paths = {}
    for k, (t, s) in enumerate(maps):
        own = f"trial_{t}"
        ref = fits.get(own) or fits.get("joint")
        hyp = dict(scene.defaults(), **spec["hypotheses"])
        offset = 0.0
        if ref is not None:
            for n, v in ref[3].items():
                if n in hyp:
                    hyp[n] = v
            offs = np.atleast_1d(ref[3].get("offset_mm", 0.0))
            offset = float(offs[trials.index(t)] if offs.size == len(trials) else offs[0])
        hyp = scene.check(dict(hyp, **scene.trial_hypotheses.get(t, {})))     # the trial's own set-up
        times = scene.t_out(hyp)
        cols = [c for c, (tt, m) in enumerate(labels) if tt == t and m in markers]
        p0 = scene.initial_positions_mm(hyp)[cols]
        ax = fig.add_subplot(grid[k // ncol, k % ncol])
        pts = _draw_object(ax, scene, hyp, offset, times[s]) + [tuple(p) for p in p0]
        ax.plot(p0[:, 0], p0[:, 1], "o", color="0.55", ms=4, ls="none", label="marker, initial position", zorder=3)
        d = meas[s, cols]
        ok = np.isfinite(d).all(axis=1)
        if ok.any():
            ax.quiver(p0[ok, 0], p0[ok, 1], amp * d[ok, 0], amp * d[ok, 1], angles="xy", scale_units="xy", scale=1,
                      color=MEASURED, width=0.006, zorder=2, label="measured")
            pts += [tuple(p) for p in p0[ok] + amp * d[ok]]
        fitted = ([(next(iter(fits)), "simulated (the spec's one point)", OWN_FIT, "o", 7)] if predict and fits else
                  [(key, lab, c, sym, ms) for key, lab, c, sym, ms in
                   (("joint", "joint fit of all trials", JOINT_FIT, "s", 11),
                    (own, "the trial's own fit", OWN_FIT, "o", 6)) if key in fits])
        for key, lab, colr, sym, ms in fitted:
            e = amp * fits[key][0][s, cols]
            ok = np.isfinite(e).all(axis=1)
            seg = np.full((3 * ok.sum(), 2), np.nan)          # start, end, gap: one Line2D for every marker
            seg[0::3], seg[1::3] = p0[ok], p0[ok] + e[ok]
            # thin and dashed, under the measured arrow: the open symbol at its end says where the fit is
            ax.plot(seg[:, 0], seg[:, 1], "--", color=colr, lw=0.9, zorder=1.5)
            ax.plot(*(p0[ok] + e[ok]).T, ls="none", marker=sym, ms=ms, mfc="none", mec=colr, mew=1.6, zorder=4,
                    label=lab)
            pts += [tuple(p) for p in p0[ok] + e[ok]]
        err_key = own if own in fits else "joint" if "joint" in fits else next(iter(fits), None)
        for j, (c, (x, y)) in enumerate(zip(cols, p0)):
            text = f"#{labels[c][1]}"
            if err_key is not None and not predict:
                r = fits[err_key][0][s, c] - meas[s, c]
                text += f"\n{np.hypot(*r):.2f}" if np.isfinite(r).all() else "\n-"
            # the label on the side away from the marker's move: arrows and symbols stay clear of it
            move = meas[s, c] if np.isfinite(meas[s, c]).all() else \
                (fits[err_key][0][s, c] if err_key is not None else np.zeros(2))
            u = -np.nan_to_num(move) / (np.hypot(*np.nan_to_num(move)) or 1.0)
            if not u.any():
                u = np.array([0.0, 1.0])
            ax.annotate(text, (x, y), textcoords="offset points", xytext=tuple(7 * u), linespacing=1.0,
                        ha="left" if u[0] > 0.38 else "right" if u[0] < -0.38 else "center",
                        va="bottom" if u[1] > 0.38 else "top" if u[1] < -0.38 else "center",
                        fontsize=MIN_FONT_PT)
        pts = np.array(pts)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pad = 0.06 * (hi - lo).max()
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + 2 * pad)        # room above for the top markers' labels
        ax.set_aspect("equal", adjustable="datalim")   # fills its box: no label pushed over a neighbour
        ax.set_autoscale_on(True)      # not fixed: the aspect widens x or y, about the limits set
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        when = states[s] if states[s].startswith("t=") else f"{states[s]}, t = {times[s]:g} s"
        fit_rms = [f"{'joint' if key == 'joint' else 'own'} {what} {fits[key][1]:.2f}{'' if forced else ' mm'}"
                   for key, *_ in fitted if np.isfinite(fits[key][1])]
        ax.set_title(f"trial {t} ({when})" + ("\n" + ", ".join(fit_rms) if fit_rms and not predict else ""))
        ax.grid(alpha=0.3)
        _legend_once(handles, ax)
        if (series or forced) and t not in paths:
            fkey = own if own in fits else ("joint" if "joint" in fits else None)
            paths[t] = (fkey, simulated_path(spec, fits[fkey][3], t) if fkey else None, times, cols)
    if err_key is not None and not predict:
        handles["#n over d: marker n, d (mm) from\nits measured to its fitted end\n(the trial's own fit; -: no reading)"] = \
            matplotlib.lines.Line2D([], [], ls="none")
    # one key for every map (each map's own numbers are in its title): below a row of maps; with
    # time rows right of the last map, as their legends are right of them
    if series or forced:
        key_ax = fig.axes[min(ncol, len(maps)) - 1]
        for ax in fig.axes[:len(maps)]:       # the other maps' artists are in this key: unlabelled there
            if ax is not key_ax:
                for h in ax.get_legend_handles_labels()[0]:
                    h.set_label("_" + h.get_label())
        key_ax.legend(handles=list(handles.values()), labels=list(handles), loc="upper left",
                      bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, frameon=False)
    else:
        fig.legend(handles=list(handles.values()), labels=list(handles), loc="outside lower center",
                   ncol=min(len(handles), 4), frameon=False)
    fit_word = "simulated" if predict else "own fit"
    for k, t in enumerate(trials if (series or forced) else ()):
        fkey, path_t, times, cols = paths[t]
        kind = fits[fkey][2] if fkey else ""
        row = map_rows
        if series:
            for comp in (0, 1):
                axs = fig.add_subplot(grid[row + comp, k])
                for i, c in enumerate(cols):
                    st = series_style(i)
                    if measured_any:
                        axs.plot(times, meas[:, c, comp], ls="none", marker=st["marker"], color=st["color"], ms=4.5,
                                 mfc="none", mew=1.1)
                    if path_t is not None:
                        axs.plot(path_t[0], path_t[1][:, c, comp], ls=st["ls"], color=st["color"], lw=1.5)
                    elif fkey is not None:     # the frames only: joined
                        axs.plot(np.r_[0.0, times], np.r_[0.0, fits[fkey][0][:, c, comp]], ls=st["ls"],
                                 color=st["color"], lw=1.5)
                    if comp == 0:          # the key, once a trial: the y panel below reads the same
                        axs.plot([], [], ls=st["ls"], marker=st["marker"], color=st["color"], mfc="none",
                                 label=f"#{labels[c][1]}")
                axs.set_xlim(0.0, 1.02 * (path_t[0][-1] if path_t is not None else times[-1]))
                axs.set_xlabel("time (s)")
                axs.set_ylabel(f"{'xy'[comp]} displacement (mm{', up' if comp else ''})")
                axs.set_title(f"trial {t}: marker {'xy'[comp]}" + ("" if measured_any else " (no readings)"))
                axs.grid(alpha=0.3)
                if comp == 0:
                    axs.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, frameon=False,
                               title="marker\n" + ("symbols: measured\n" if measured_any else "")
                               + ("lines: simulated from t = 0" if predict else f"lines: own fit ({kind}),\nsimulated from t = 0"))
            row += 2
        if forced:
            axf = fig.add_subplot(grid[row, k])
            for j, (tt, ld) in enumerate(f_series):
                if int(tt) != t:
                    continue
                st = series_style(j)
                have = np.isfinite(f_meas[:, j])
                if have.any():
                    axf.plot(f_times[have], f_meas[have, j], ls="none", marker=st["marker"], color=st["color"],
                             ms=4, mfc="none", mew=1.0, label=f"{ld}, measured")
                if path_t is not None and path_t[2] is not None:
                    axf.plot(path_t[0], path_t[2][:, j], ls=st["ls"], color=st["color"], lw=1.5,
                             label=f"{ld}, {fit_word}")
                elif fkey in f_fit:
                    axf.plot(f_times, f_fit[fkey][:, j], ls=st["ls"], color=st["color"], lw=1.5,
                             label=f"{ld}, {fit_word} (at the readings)")
            axf.set_xlim(0.0, None)
            axf.set_xlabel("time (s)")
            axf.set_ylabel("force pressing in (N)")
            axf.set_title(f"trial {t}: indenter force")
            axf.grid(alpha=0.3)
            axf.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, frameon=False)
    return save_figure(fig, png, dpi=110, bbox_inches="tight")
