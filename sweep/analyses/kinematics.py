"""Small or finite strain? Every model fitted in both kinematics to the same data, per axis.

``python run_sweep.py models --kinematics both`` (and ``models SPEC --kinematics both``) runs the model
comparison's sweeps (:mod:`sweep.analyses.models`: the same scene, grid, trials and refinement) once with
``kinematics = "small"`` and once with ``"finite"``, and writes ``kinematics.md`` and ``kinematics.png``:

* per model, kinematics and target: the refined best fit's RMS, its x- and y-axis RMS (the seed paper's
  open question is about its x-axis errors), AIC and BIC (all rows ranked together: finite strain adds no
  parameter), and whether the fit reaches the data's reading error;
* cross-validation between the trials where the data have two and a swept offset (the best grid material of
  one trial predicting the other, its own offset re-fitted), and leave-one-marker-out: the best grid point
  of the fit to all markers but one, scored on that marker alone (from the stored grids, no new simulation).

On the ultrasonic study the grid is :data:`STUDY_GRID` on the 48 x 20 mesh for both kinematics (the model
comparison's own grid and 96 x 40 mesh would take an hour of finite-strain points); a spec's study takes the
spec's grid, mesh and refinement as they are.

``--models elastic`` restricts the comparison (each finite-strain sweep integrates every point with Newton
at every RK4 stage: the viscous models' sweeps cost far more than the elastic one's).
"""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sweep.engine.objective import as_residuals
from sweep.engine.model import scene_model
from sweep.engine.progress import counted
from sweep.engine.runner import run_sweep
from sweep.engine.spec import validate_spec
from sweep.engine.storage import is_complete, open_finished
from sweep.plots import SERIES_COLOURS, save_figure, set_titles, styled

from .compare import SIGMA_MM, rank_files, read_spec, scene_sigmas
from .models import MODELS, cross_validation, model_spec, spec_model_spec

KINEMATICS = ("small", "finite")
#: the ultrasonic study's grid in both kinematics: the model comparison's axes around its fits (its small-strain
#: best fits sit at E 3.5 kPa, offsets -5.5 to -6 mm), E from 2.2 kPa (at 1.5 kPa, the comparison's lowest, the
#: finite-strain solve fails under the 500 g weight), on the 48 x 20 mesh for both (a finite-strain point costs
#: about 0.5-3 s there: the comparison's 1,485 simulations on 96 x 40 would take an hour on two cores)
STUDY_GRID = {"E": {"log": [2.2e3, 3.2e4], "n": 8}, "nu": [0.2, 0.3, 0.4, 0.45],
              "offset_mm": {"lin": [-12.0, 4.0], "n": 9}, "marker_height_mm": [4.0, 7.0, 10.0, 14.0, 18.0]}
STUDY_MESH = {"nx": 48, "ny": 20}
STUDY_REFINE = {"starts": 1, "maxfev": 150}


def axis_rms(path, target):
    """(rms_x, rms_y) mm of a file's best refined fit for ``target`` (the readings it fits, per axis)."""
    with open_finished(path, ValueError) as f:
        spec = json.loads(f.attrs["spec_json"])
        g = f[f"refined/{target}"]
        r = int(np.nanargmin(g["rms_mm"][:]))
        err = g["marker_error_mm"][r]
    scene = scene_model(spec["scene_source"])
    out = []
    for axis in (0, 1):
        keep = np.zeros_like(err)
        keep[..., axis] = 1.0
        R = as_residuals(spec, scene, target, err)
        mask = as_residuals(spec, scene, target, keep).astype(bool)
        out.append(float(np.sqrt(np.mean(R[mask] ** 2))) if mask.any() else float("nan"))
    return tuple(out)


def leave_one_marker_out(path, target_trial: int):
    """{marker: RMS mm}: for each compared marker m of trial ``target_trial``, the best grid point of the fit
    to the trial's other markers, scored on m alone (its x and y over every state). From the stored
    displacements: the file must keep them (store = 'displacements')."""
    with open_finished(path, ValueError) as f:
        spec = json.loads(f.attrs["spec_json"])
        if "sim/displacement_mm" not in f:
            raise ValueError(f"{path}: leave-one-marker-out needs the stored displacements")
        disp = f["sim/displacement_mm"][:]             # (P, n_states, n_obs, 2)
        ok = f["points/status"][:] == 1
    scene = scene_model(spec["scene_source"])
    meas = scene.measured()                            # (n_states, n_obs, 2)
    labels = scene.labels()
    cols = [j for j, (t, m) in enumerate(labels) if t == target_trial and m in spec["markers"]]
    err = disp - meas[None]
    out = {}
    for j in cols:
        rest = [c for c in cols if c != j]
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)      # a failed point: all NaN, ranked last
            sq = np.nanmean(err[:, :, rest, :] ** 2, axis=(1, 2, 3))
        sq = np.where(ok & np.isfinite(sq), sq, np.inf)
        best = int(np.argmin(sq))
        out[labels[j][1]] = float(np.sqrt(np.nanmean(err[best, :, j, :] ** 2)))
    return out


def run_kinematics(out_dir, jobs=2, quick=False, spec_path=None, models=None) -> dict:
    """Both kinematics for each model (``models``: names, default all three) on the ultrasonic study or a
    spec's scene, ranked together: {tables, axes, cv, lomo, report, figure, files}."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    chosen = [(m, e) for m, e in MODELS if models is None or m in models]
    if not chosen:
        raise ValueError(f"--models: none of {models} is a model ({[m for m, _ in MODELS]})")
    if spec_path is not None:
        raw, base, user = read_spec(spec_path)
        sigma, _, _ = scene_sigmas(user)
        trials = user["trials"]
        make = lambda model, extra: spec_model_spec(raw, model, extra, quick)
    else:
        base, sigma, trials = None, SIGMA_MM, [1, 2]

        def make(model, extra):
            spec = model_spec(model, extra, quick)
            if not quick:
                spec["grid"] = dict(STUDY_GRID, **extra)
                spec["hypotheses"].update(STUDY_MESH)
                spec["refine"] = dict(STUDY_REFINE)
                # a task per (E, nu): its 45 points are 9 simulations (the marker heights only observe them);
                # the measured chunk of 1 point would simulate each 5 times
                spec["chunk_size"] = 45
            return spec
    files = {}
    runs = [(m, e, k) for m, e in chosen for k in KINEMATICS]
    for model, extra, kin in counted(runs, "sweeps", "sweeps"):
        raw_spec = make(model, extra)
        raw_spec["kinematics"] = kin
        raw_spec["name"] = f"{raw_spec['name']}, {kin} strain"
        spec = validate_spec(raw_spec, base_dir=base)
        path = out_dir / f"{model}_{kin}.h5"
        if not is_complete(path, spec):
            run_sweep(spec, path, jobs=jobs, quiet=True)
        files[f"{model} ({kin})"] = path
    targets = [f"trial_{t}" for t in trials] + (["joint"] if len(trials) > 1 else [])
    tables, _ = rank_files(files, targets, sigma)
    axes = {label: {t: axis_rms(p, t) for t in targets if t != "joint"} for label, p in files.items()}
    cv = None
    if len(trials) == 2:
        try:
            cv = {label: cross_validation(p) for label, p in files.items()}
        except ValueError:
            cv = None
    lomo = {label: {t: leave_one_marker_out(p, t) for t in trials} for label, p in files.items()}
    png = out_dir / "kinematics.png"
    _plot(axes, sigma, png, spec_path)
    report = out_dir / "kinematics.md"
    report.write_text(_report(tables, axes, cv, lomo, sigma, quick, spec_path, files))
    out = dict(tables=tables, axes=axes, lomo=lomo, report=str(report), figure=str(png),
               files={k: str(v) for k, v in files.items()})
    if cv is not None:
        out["cv"] = cv
    return out


def _report(tables, axes, cv, lomo, sigma, quick, spec_path, files) -> str:
    scene = "the ultrasonic study (Table I, fixed floor, pressure)" if spec_path is None else f"`{spec_path}`"
    L = ["# Small or finite strain? (" + scene + ")", "",
         "Every model fitted twice to the same data, the same grid and refinement: `kinematics = \"small\"` "
         "(the seed paper's models) and `\"finite\"` (total Lagrangian, docs/finite_strain.md). Finite strain "
         f"adds no parameter. sigma = {sigma:.3f} mm per reading (the reading step's).", ""]
    for target, rows in tables.items():
        L += [f"## {target.replace('_', ' ')}", "",
              "| model (kinematics) | k | RMS (mm) | x RMS (mm) | y RMS (mm) | AIC | BIC | fit on a grid edge |",
              "|---|---|---|---|---|---|---|---|"]
        for r in rows:
            ax = axes[r["label"]].get(target)
            xs = f"{ax[0]:.3f} | {ax[1]:.3f}" if ax else "- | -"
            L.append(f"| {r['label']} | {r['k']} | {r['rms']:.3f} | {xs} | {r['AIC']:.1f} | {r['BIC']:.1f} | "
                     f"{r['edges']} |")
        L.append("")
    if cv:
        L += ["## Cross-validation between the trials", "",
              "| model (kinematics) | trial 1 -> trial 2 RMS (mm) | trial 2 -> trial 1 |", "|---|---|---|"]
        for label, c in cv.items():
            a, b = list(c.values())
            L.append(f"| {label} | {a:.3f} | {b:.3f} |")
        L.append("")
    L += ["## Leave one marker out", "",
          "The best grid point of the fit to a trial's other markers, scored on the marker left out (RMS of its "
          "x and y, mm):", ""]
    for label, per in lomo.items():
        L.append(f"- {label}: " + "; ".join(f"trial {t}: " + ", ".join(f"m{m} {v:.2f}" for m, v in d.items())
                                            for t, d in per.items()))
    L += ["", "![per-axis RMS](kinematics.png)", "", "## Answer", "", _answer(tables, axes, sigma), ""]
    if quick:
        L += ["(quick run: small grids; not the figures to quote)", ""]
    return "\n".join(L)


def _answer(tables, axes, sigma) -> str:
    parts = []
    models = sorted({lab.split(" (")[0] for lab in axes}, key=[m for m, _ in MODELS].index)
    for m in models:
        s, f = axes.get(f"{m} (small)", {}), axes.get(f"{m} (finite)", {})
        for t in s:
            if t in f:
                parts.append(f"{m}, {t.replace('_', ' ')}: x RMS {s[t][0]:.3f} -> {f[t][0]:.3f} mm, "
                             f"y RMS {s[t][1]:.3f} -> {f[t][1]:.3f} mm (small -> finite)")
    best = {t: min(rows, key=lambda r: r["rms"]) for t, rows in tables.items()}
    step = _reading_step(sigma)
    reach = [t for t, r in best.items() if r["rms"] <= step]
    txt = "; ".join(parts) + ". "
    dx = [axes[f"{m} (finite)"][t][0] - axes[f"{m} (small)"][t][0] for m in models for t in axes.get(f"{m} (small)", {})
          if f"{m} (finite)" in axes and t in axes[f"{m} (finite)"]]
    if dx:
        txt += (f"Finite strain {'reduces' if max(dx) < 0 else 'does not reduce' if min(dx) >= 0 else 'changes, not uniformly,'}"
                f" the x-axis error (change {min(dx):+.3f} to {max(dx):+.3f} mm). ")
    txt += ("The best fit of each target: " + "; ".join(f"{t.replace('_', ' ')} {r['label']} RMS {r['rms']:.3f} mm"
                                                      for t, r in best.items())
            + f"; {'none' if not reach else ', '.join(reach)} within the {step:.2g} mm reading step.")
    return txt


def _reading_step(sigma) -> float:
    """The scene's reading step (mm) its sigma was made from (:func:`~sweep.analyses.compare.reading_sigma`:
    sigma = sqrt(2) step / sqrt(12)): Table I's 0.5 mm, Table II's 1 mm."""
    return float(sigma * np.sqrt(6.0))


@styled
def _plot(axes, sigma, png, spec_path):
    fig = Figure(figsize=(10, 4.6), layout="constrained")
    FigureCanvasAgg(fig)
    labels = list(axes)
    targets = sorted({t for v in axes.values() for t in v})
    for k, (axis, name) in enumerate(((0, "x"), (1, "y"))):
        ax = fig.add_subplot(1, 2, k + 1)
        w = 0.8 / max(len(labels), 1)
        for i, lab in enumerate(labels):
            x = np.arange(len(targets)) + (i - (len(labels) - 1) / 2) * w
            ax.bar(x, [axes[lab].get(t, (np.nan, np.nan))[axis] for t in targets], w, label=lab,
                   color=SERIES_COLOURS[i % len(SERIES_COLOURS)], hatch="//" if lab.endswith("(finite)") else None,
                   edgecolor="black", linewidth=0.5)
        step = _reading_step(sigma)
        ax.axhline(step, color="0.3", lw=1, ls="--", label=f"{step:.2g} mm reading step" if k == 0 else None)
        ax.set_xticks(range(len(targets)))
        ax.set_xticklabels([t.replace("_", " ") for t in targets])
        ax.set_ylabel(f"{name}-axis RMS of the best fit (mm)")
        ax.set_xlabel("fit target")
        ax.set_title(f"{name} axis")
        ax.grid(alpha=0.3, axis="y")
        lo, hi = ax.get_ylim()
        ax.set_ylim(0, hi * 1.45)
        if k == 0:
            ax.legend(loc="upper left", ncol=2, title="model (kinematics); hatched: finite strain")
    scene = "ultrasonic scene, Table I" if spec_path is None else str(spec_path)
    set_titles(fig, "Small or finite strain: the best fits' error per axis",
               f"{scene}; each model fitted in both kinematics to the same data (refined best fits)")
    save_figure(fig, png, dpi=110)
