"""Figures of a result file, for any scene: the object, its loads and markers, measured
against best-fit marker displacements, and for time series each marker's trajectory."""
from __future__ import annotations

import json
import os
from contextlib import contextmanager
from pathlib import Path

import h5py
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from sweep.engine.model import scene_model
from sweep.scenes.format import value

#: a scene with at least this many compared states gets trajectory panels
SERIES_STATES = 3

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


def _draw_object(ax, scene, hyp, offset_mm, t_state=None):
    o = scene.obj
    if o["shape"] in ("rectangle", "box", "tet_mesh"):   # 3D: the x-y outline of its bounding box
        ax.add_patch(Rectangle((0, 0), o["width_mm"], o["height_mm"], fill=False, ec="0.3", lw=1.2))
    else:
        mesh = scene.mesh(hyp)
        from matplotlib.collections import LineCollection
        edges = np.sort(np.vstack([mesh.tris[:, [0, 1]], mesh.tris[:, [1, 2]], mesh.tris[:, [2, 0]]]), axis=1)
        u, cnt = np.unique(edges, axis=0, return_counts=True)
        seg = mesh.nodes[u[cnt == 1]] * 1e3
        ax.add_collection(LineCollection(seg, colors="0.3", lw=1.2))
    H = o["height_mm"]
    for s in scene.scene.supports:
        if s["region"] == "bottom":
            ax.plot([0, o["width_mm"]], [0, 0], color="0.3", lw=4, alpha=0.4,
                    label=f"support: {value(s['kind'], hyp)} floor")
    for ld in scene.scene.loads:
        off = offset_mm if ld["moves_with_offset"] else 0.0
        lifted = t_state is not None and "lift_s" in ld and t_state > float(value(ld["lift_s"], hyp))
        ls = ":" if lifted else "-"
        note = f" (lifted at {float(value(ld['lift_s'], hyp)):g} s)" if lifted else ""
        if ld["kind"] == "weight":
            x = value(ld["x_mm"], hyp) + off
            R = value(ld["diameter_mm"], hyp) / 2
            at = f", z = {value(ld['z_mm'], hyp):.1f} mm" if "z_mm" in ld else ""
            ax.add_patch(Rectangle((x - R, H), 2 * R, 0.08 * H, color="tab:orange", alpha=0.25 if lifted else 0.6,
                                   label=f"{ld['name']} ({value(ld['model'], hyp)}), x = {x:.1f} mm{at}{note}"))
        elif ld["kind"] == "cylinder":
            x = value(ld["x_mm"], hyp) + off
            R = value(ld["diameter_mm"], hyp) / 2
            d = value(ld["depth_mm"], hyp)
            end = value(ld["fixed_end"], hyp) if "fixed_end" in ld else "none"
            lever = "" if end == "none" else (f" at its pushed end (fixed at the {end}, fulcrum "
                                              f"{value(ld['pivot_beyond_mm'], hyp):g} mm beyond)")
            ax.add_patch(Circle((x, H + R - d), R, fill=False, ec="tab:orange", lw=1.5, ls=ls,
                                label=f"{ld['name']} at full depth {d:.1f} mm{lever}, x = {x:.1f} mm{note}"))
        elif ld["kind"] == "point_force":
            ax.plot(value(ld["x_mm"], hyp) + off, value(ld["y_mm"], hyp), "v", color="tab:orange",
                    label=ld["name"])
        elif ld["kind"] == "pressure":
            a, b = value(ld["from_x_mm"], hyp) + off, value(ld["to_x_mm"], hyp) + off
            ax.plot([a, b], [H, H], color="tab:orange", lw=4, label=ld["name"])


def plot_best_fits(path, png) -> str:
    """The best fits of a result file.

    A map per compared trial and state (for a time series, the last state only): the object
    (outline, supports, loads at the trial's fitted position, an indenter dotted once lifted)
    and the markers at their fitted initial positions, with arrows (true scale) of the
    measured (black) and simulated displacements: the best joint fit (red) and the trial's
    own best fit (blue). For time series (three or more states) a second and third row show
    each marker's x and y displacement against time, measured (dots) and fitted (lines, the
    trial's own best fit; a missing reading leaves a gap). A scene with measured forces adds a
    row: each trial's force records against time, measured (dots) and fitted (lines); the fits'
    legend then gives their combined misfit (markers and forces, mm of marker reading error).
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
        raw = _fits(f, meas)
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
    ncol = len(trials) if series else len(maps)
    rows = (3 if series else 1) + (1 if forced else 0)
    # constrained layout leaves room for the legends outside the axes (under the maps, right of the series)
    fig = Figure(figsize=(5.6 * ncol + (1.0 if series or forced else 0.0),
                          4.3 + (5.6 if series else 0.0) + (2.8 if forced else 0.0)), layout="constrained")
    what = "misfit" if forced else "RMS"          # with forces: the combined misfit (table, docs/scenes.md)
    unit = " (markers and forces, mm of marker reading error)" if forced else " mm"
    FigureCanvasAgg(fig)
    held = {k: v for k, v in spec["hypotheses"].items() if isinstance(v, str) and k != "pattern"}
    fig.suptitle(f"sweep {spec['name']!r}: {model} model, {spec['form'].replace('_', '-')} form"
                 + (", " + ", ".join(f"{k} {v}" for k, v in held.items()) if held else "")
                 + f" (scene file {Path(scene.scene.path).name or scene.name})", fontsize=9)
    W, H = scene.obj["width_mm"], scene.obj["height_mm"]
    # moves small against the object are drawn enlarged (by 2, 5, 10, ...; one factor for every
    # map) and the titles say so
    shown = meas[:, [c for c, (tt, m) in enumerate(labels) if tt in trials and m in markers]]
    big = np.nanmax(np.abs(shown)) if np.isfinite(shown).any() else 0.0
    amp = next((a for a in (1, 2, 5, 10, 20, 50, 100) if big * a >= 0.05 * W), 100) if big > 0 else 1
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
        ax = fig.add_subplot(rows, ncol, k + 1)
        _draw_object(ax, scene, hyp, offset, times[s])
        ax.plot(p0[:, 0], p0[:, 1], "o", color="0.6", ms=4, label="markers, initial")
        arrows = [("measured", meas[s, cols], "k")]
        if "joint" in fits:
            arrows.append((f"joint fit ({fits['joint'][2]}, {what} {fits['joint'][1]:.2f}{unit})",
                           fits["joint"][0][s, cols], "tab:red"))
        if own in fits:
            arrows.append((f"trial {t} fit ({fits[own][2]}, {what} {fits[own][1]:.2f}{unit})",
                           fits[own][0][s, cols], "tab:blue"))
        # each arrow set narrower than the one below it: fits that nearly coincide stay visible
        for (name, d, colr), width in zip(arrows, (0.008, 0.0055, 0.003)):
            ok = np.isfinite(d).all(axis=1)
            ax.quiver(p0[ok, 0], p0[ok, 1], amp * d[ok, 0], amp * d[ok, 1], angles="xy", scale_units="xy",
                      scale=1, color=colr, width=width, label=name, alpha=0.9)
        for c, (x, y) in zip(cols, p0):
            ax.annotate(f"#{labels[c][1]}", (x, y), textcoords="offset points", xytext=(4, 6), fontsize=8)
        ax.set_xlim(-0.05 * W, 1.05 * W)
        ax.set_ylim(-0.08 * H, 1.3 * H)
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        when = states[s] if states[s].startswith("t=") else f"{states[s]} (t = {times[s]:g} s)"
        ax.set_title(f"{scene.name}, trial {t}: {when}\n{model} model, "
                     + ("arrows at true scale" if amp == 1 else f"arrows enlarged x{amp}")
                     + ("; 3D scene, x-y projection" if scene.dim == 3 else ""), fontsize=9)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
        ax.grid(alpha=0.3)
        if series:
            fit = fits.get(own) or fits.get("joint")
            for comp, row in ((0, 1), (1, 2)):
                axs = fig.add_subplot(rows, ncol, row * ncol + k + 1)
                for i, c in enumerate(cols):
                    colr = f"C{i % 10}"
                    axs.plot(times, meas[:, c, comp], ".", color=colr, ms=3)
                    if fit is not None:
                        axs.plot(times, fit[0][:, c, comp], "-", color=colr, lw=1.2,
                                 label=f"#{labels[c][1]}")
                axs.set_xlabel("time (s)")
                axs.set_ylabel(f"{'xy'[comp]} displacement (mm, object frame{', up' if comp else ''})")
                axs.set_title(f"trial {t}: marker {'xy'[comp]} over time (dots measured, lines "
                              f"{fit[2] if fit else ''} fit)", fontsize=9)
                axs.grid(alpha=0.3)
                if fit is not None:
                    axs.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
                               title="marker", title_fontsize=7, frameon=False)
        if forced and s == n_states - 1:       # the trial's force records: measured against fitted
            fkey = own if own in f_fit else ("joint" if "joint" in f_fit else None)
            axf = fig.add_subplot(rows, ncol, (rows - 1) * ncol + (k + 1 if series else k + 1))
            for j, (tt, ld) in enumerate(f_series):
                if int(tt) != t:
                    continue
                colr = f"C{j % 10}"
                have = np.isfinite(f_meas[:, j])
                axf.plot(f_times[have], f_meas[have, j], ".", color=colr, ms=3, label=f"{ld}, measured")
                if fkey is not None:    # the model at the readings' times only: joined, not resolved between
                    axf.plot(f_times, f_fit[fkey][:, j], "-", color=colr, lw=0.8, alpha=0.7)
                    axf.plot(f_times, f_fit[fkey][:, j], "x", color=colr, ms=3.5, label=f"{ld}, {fits[fkey][2]} fit")
            axf.set_xlabel("time (s)")
            axf.set_ylabel("force pressing in (N)")
            axf.set_title(f"trial {t}: indenter force (dots measured; crosses the fit at the same times, joined)",
                          fontsize=9)
            axf.grid(alpha=0.3)
            axf.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, frameon=False)
    return save_figure(fig, png, dpi=110, bbox_inches="tight")
