"""Where did the weight sit? Load and floor hypotheses of the ultrasonic scene, compared.

``python run_sweep.py hypotheses`` runs one sweep per hypothesis (load model: uniform
pressure, rigid punch, the paper's single pushed node; floor: sliding, fixed), each over
E, nu, the load offset and the marker height, and compares their best fits per trial and
jointly (shared material, one offset per trial) by AIC/BIC (sweep.compare). It writes
``results/hypotheses/report.md`` with the table, a plot of the best error against the
offset for each hypothesis and trial, and the offset's profile-likelihood interval.

The elastic model is used: one 6 s snapshot cannot tell it from the viscous ones (the
correspondence principle; ``run_sweep.py compare`` on the default data shows equal fits).
"""
from __future__ import annotations

import copy
import json
from pathlib import Path

import h5py
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .compare import SIGMA_MM, compare
from .runner import run_sweep
from .spec import restore_spec, validate_spec

HYPOTHESES = (
    ("pressure, sliding floor", {"load_model": "pressure", "floor": "sliding"}, {}),
    ("pressure, fixed floor", {"load_model": "pressure", "floor": "fixed"}, {}),
    ("rigid punch, sliding floor", {"load_model": "punch", "floor": "sliding"}, {}),
    ("rigid punch, fixed floor", {"load_model": "punch", "floor": "fixed"}, {}),
    ("pushed node, sliding floor", {"load_model": "node", "floor": "sliding"}, {"push_depth_mm": [3.0, 5.0, 7.0]}),
    ("pushed node, fixed floor", {"load_model": "node", "floor": "fixed"}, {"push_depth_mm": [3.0, 5.0, 7.0]}),
)


def base_spec(quick=False):
    grid = {"E": {"log": [4e3, 3.2e4], "n": 4 if quick else 7}, "nu": [0.3, 0.45] if quick else [0.3, 0.4, 0.45],
            "offset_mm": {"lin": [-4.0, 4.0], "n": 5 if quick else 9},
            "marker_height_mm": [10.0, 16.0] if quick else [6.0, 10.0, 14.0, 18.0, 22.0]}
    return {"scene": "ultrasonic", "model": "elastic", "trials": [1, 2], "top_k": 3, "grid": grid,
            "hypotheses": {"nx": 24, "ny": 10}, "refine": {"starts": 1, "maxfev": 60 if quick else 150}}


def offset_profile(path, trial):
    """Best RMS (mm) of a trial against the load offset, other axes minimized out."""
    with h5py.File(path, "r") as f:
        spec = restore_spec(json.loads(f.attrs["spec_json"]))
        rms = f[f"errors/trial_{trial}/rms_mm"][:]
    axes = spec.axes()
    names = list(axes)
    shape = [len(v) for v in axes.values()]
    a = names.index("offset_mm")
    m = np.where(np.isfinite(rms), rms, np.inf).reshape(shape)
    other = tuple(i for i in range(len(shape)) if i != a)
    return np.array(axes["offset_mm"]), m.min(axis=other) if other else m


def offset_interval(offsets, best_rms, n_values):
    """Offsets whose profile is within delta chi2 = 1 of the best (a 68 % interval on the grid)."""
    chi2 = n_values * best_rms**2 / SIGMA_MM**2
    ok = chi2 - chi2.min() <= 1.0
    return float(offsets[np.argmin(chi2)]), float(offsets[ok].min()), float(offsets[ok].max())


def run_hypotheses(out_dir="results/hypotheses", jobs=2, quick=False) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = []
    for label, hyp, extra in HYPOTHESES:
        spec = copy.deepcopy(base_spec(quick))
        spec["name"] = label
        spec["hypotheses"].update(hyp)
        spec["grid"].update(extra)
        path = out_dir / (label.replace(", ", "_").replace(" ", "_") + ".h5")
        run_sweep(validate_spec(spec), path, jobs=jobs, quiet=True)
        files.append((label, path))
    tables = {}
    for target in ("trial_1", "trial_2", "joint"):
        rows = compare([p for _, p in files], target=target)
        for r in rows:
            r["label"] = next(lb for lb, p in files if str(p) == r["file"])
        tables[target] = rows
    fig = Figure(figsize=(11, 4))
    FigureCanvasAgg(fig)
    intervals = {}
    for k, trial in enumerate((1, 2)):
        ax = fig.add_subplot(1, 2, k + 1)
        for label, path in files:
            off, prof = offset_profile(path, trial)
            ax.plot(off, prof, "o-", label=label, ms=3)
            intervals[(label, trial)] = offset_interval(off, prof, 10)
        ax.set_xlabel("load offset (mm, + is +x of Table I)")
        ax.set_ylabel(f"best RMS, trial {trial} (mm)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_dir / "error_vs_offset.png", dpi=110)
    lines = ["# Load-position and floor hypotheses, ultrasonic scene (elastic model)", "",
             f"Measurement error: sigma = {SIGMA_MM:.3f} mm per displacement component (0.5 mm reading step).",
             ""]
    for target, rows in tables.items():
        lines += [f"## {target}", "", "| hypothesis | RMS (mm) | k | -2 log LR | AIC | BIC |", "|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(f"| {r['label']} | {r['rms']:.3f} | {r['k']} | {r['minus_2_log_LR']:.1f} | "
                         f"{r['AIC']:.1f} | {r['BIC']:.1f} |")
        d = rows[1]["AIC"] - rows[0]["AIC"]
        lines += ["", f"Preferred: **{rows[0]['label']}** (AIC {d:.1f} below the next).", ""]
    lines += ["## Offset of the weight (grid profile, delta chi2 <= 1)", "",
              "| hypothesis | trial 1: best [68 % range] mm | trial 2 |", "|---|---|---|"]
    for label, _ in files:
        i1, i2 = intervals[(label, 1)], intervals[(label, 2)]
        lines.append(f"| {label} | {i1[0]:+.1f} [{i1[1]:+.1f}, {i1[2]:+.1f}] | {i2[0]:+.1f} [{i2[1]:+.1f}, {i2[2]:+.1f}] |")
    best = tables["joint"][0]
    grid_off = base_spec(quick)["grid"]["offset_mm"]["lin"]
    edge = [f"{lb} (trial {t})" for (lb, t), v in intervals.items() if v[0] in grid_off]
    if edge:
        lines += ["", "At the edge of the offset grid (widen it before trusting these): " + ", ".join(edge) + "."]
    lines += ["", "![error against offset](error_vs_offset.png)", "",
              f"Verdict: jointly, **{best['label']}** explains the two trials best (RMS {best['rms']:.2f} mm); "
              f"its residuals are {best['rms'] / SIGMA_MM:.1f} times the reading error, so every hypothesis "
              "here leaves a misfit well above the data's precision. Offsets within the 68 % ranges above "
              "are indistinguishable on this grid (a single value: narrower than its spacing)."]
    (out_dir / "report.md").write_text("\n".join(lines) + "\n")
    return dict(tables=tables, intervals={f"{k[0]} / trial {k[1]}": v for k, v in intervals.items()},
                report=str(out_dir / "report.md"))
