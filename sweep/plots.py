"""Figures of a result file: measured against best-fit simulated marker displacements."""
from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sweep.scenes import SCENES


def plot_best_fits(path, png) -> str:
    """One panel per trial (and state): arrows from each marker's initial position, measured
    (black) and simulated by the best refined joint fit (red) and the trial's own best (blue)."""
    with h5py.File(path, "r") as f:
        scene = SCENES[f.attrs["scene"]]
        labels = [tuple(x) for x in f["markers/labels"][:]]
        meas = f["markers/measured_mm"][:]
        trials = json.loads(f["markers"].attrs["compared_trials"])
        states = f["markers"].attrs["state_names"].split(",")
        fits = {}
        for target in list(f["refined"]):
            g = f[f"refined/{target}"]
            if np.isfinite(g["rms_mm"][:]).any():
                r = int(np.nanargmin(g["rms_mm"][:]))
                fits[target] = (g["marker_error_mm"][r] + meas, float(g["rms_mm"][r]), "refined")
            elif np.isfinite(f[f"best/{target}/rms_mm"][0]):
                g = f[f"best/{target}"]
                fits[target] = (g["marker_error_mm"][0] + meas, float(g["rms_mm"][0]), "grid")
        if scene.name == "ultrasonic":
            from sweep.scenes import ultrasonic_markers
            um = ultrasonic_markers()
            start = np.vstack([um[t][0] for t in scene.trials])
        else:
            from sweep.scenes import mr_markers
            start = mr_markers()[0][:, :2]
    panels = [(t, s) for t in trials for s in range(len(states))]
    fig = Figure(figsize=(6.2 * len(panels), 5.2))
    FigureCanvasAgg(fig)
    for k, (t, s) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1)
        cols = [c for c, (tt, m) in enumerate(labels) if tt == t]
        p0 = start[cols]
        ax.plot(p0[:, 0], p0[:, 1], "o", color="0.6", label="initial")
        series = [("measured", meas[s, cols], "k", None)]
        own = f"trial_{t}" if scene.name == "ultrasonic" else "trial_0"
        if "joint" in fits:
            series.append((f"joint fit ({fits['joint'][2]}, RMS {fits['joint'][1]:.2f} mm)",
                           fits["joint"][0][s, cols], "tab:red", None))
        if own in fits:
            series.append((f"trial {t} fit ({fits[own][2]}, RMS {fits[own][1]:.2f} mm)",
                           fits[own][0][s, cols], "tab:blue", None))
        for name, d, colr, _ in series:
            ax.quiver(p0[:, 0], p0[:, 1], d[:, 0], d[:, 1], angles="xy", scale_units="xy", scale=1,
                      color=colr, width=0.006, label=name, alpha=0.85)
        for c, (x, y) in zip(cols, p0):
            ax.annotate(f"#{labels[c][1]}", (x, y), textcoords="offset points", xytext=(4, 6), fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        title = f"trial {t}" if scene.name == "ultrasonic" else "MR bar"
        ax.set_title(f"{title}: {states[s]} (arrows at true scale)")
        lo = np.minimum(p0.min(0), (p0 + meas[s, cols]).min(0)) - 3
        hi = np.maximum(p0.max(0), (p0 + meas[s, cols]).max(0)) + 3
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)
    return str(png)
