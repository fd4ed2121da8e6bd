"""Which material model do the data need? Elastic, Maxwell and three-element, fitted to the same data.

``python run_sweep.py models`` runs one sweep per model over the same load scene (uniform
pressure on a fixed floor, the preferred hypothesis of ``run_sweep.py hypotheses``), the
same E, nu, load offset and marker height axes, plus each model's viscosities, and writes
``results/models/report.md``:

* AIC/BIC per model, per trial and jointly, under the reading-step error model and under
  the trial-to-trial scatter (sweep.compare);
* cross-validation between the two trials: the material (E, nu, viscosities, marker height)
  of the best grid fit to one trial predicts the other, with only that trial's own load
  offset re-fitted (the offset is a per-trial nuisance: the weight was set down again).
  Read from the stored grids: no extra simulation.
"""
from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .compare import SIGMA_MM, fit_summary, rank, trial_scatter_sigma
from sweep.engine.fitting import grid_edges
from sweep.engine.runner import run_sweep
from sweep.engine.spec import DEFAULT_SPEC, restore_spec, validate_spec
from sweep.engine.storage import is_complete, open_finished

MODELS = (
    ("elastic", {}),
    ("maxwell", {"C": {"log": [3e4, 3e6], "n": 5}}),
    ("three_element", {"C_ela": {"log": [3e3, 3e5], "n": 3}, "C_vis": {"log": [3e4, 3e6], "n": 3}}),
)
#: the scene for the comparison: the preferred load and floor hypothesis of `run_sweep.py hypotheses`
SCENE_HYPOTHESES = {"floor": "fixed", "load_model": "pressure"}


def model_spec(model, extra, quick=False):
    spec = copy.deepcopy(DEFAULT_SPEC)
    spec["name"] = f"model choice: {model}"
    spec["model"] = model
    spec["hypotheses"] = dict(SCENE_HYPOTHESES)
    # the comparison rests on the correspondence principle (one snapshot sees J(6 s) only), which
    # holds in the inertia-free form; the engine's measured choice would run Maxwell in the
    # dynamic form, ringing from the idealised step placement of the weight (choices.choose_form)
    spec["form"] = "quasi_static"
    # more starts and evaluations than the default: the viscous models have up to two more
    # parameters, and a stalled refinement would pass for a worse model
    spec["refine"] = {"starts": 3, "maxfev": 600}
    # the axes of `run_sweep.py hypotheses` (wider than the default sweep's: on a fixed floor the
    # default's lower edges of E, nu and marker height bind)
    grid = {"E": {"log": [1.5e3, 3.2e4], "n": 9}, "nu": [0.1, 0.2, 0.3, 0.4, 0.45],
            "offset_mm": {"lin": [-16.0, 16.0], "n": 33}, "marker_height_mm": [4.0, 7.0, 10.0, 14.0, 18.0, 22.0]}
    if quick:
        grid = {"E": {"log": [4e3, 3.2e4], "n": 4}, "nu": [0.3, 0.45], "offset_mm": {"lin": [-6.0, 6.0], "n": 5},
                "marker_height_mm": [10.0, 16.0]}
        extra = {k: dict(v, n=2) for k, v in extra.items()}
        spec["hypotheses"].update(nx=12, ny=5)
        spec["refine"] = {"starts": 1, "maxfev": 60}
    grid.update(extra)
    spec["grid"] = grid
    return spec


def cross_validation(path):
    """RMS (mm) of each trial predicted from the other's best grid material, own offset re-fitted.

    Returns {'1->2': rms, '2->1': rms}.
    """
    with open_finished(path, ValueError) as f:
        spec = restore_spec(json.loads(f.attrs["spec_json"]))
        if sorted(spec["trials"]) != [1, 2] or len(spec.axes().get("offset_mm", [])) < 2:
            raise ValueError(f"{path}: cross-validation needs both trials and a swept load offset")
        rms = {t: f[f"errors/trial_{t}/rms_mm"][:] for t in spec["trials"]}
    axes = spec.axes()
    shape = [len(v) for v in axes.values()]
    a = list(axes).index("offset_mm")
    out = {}
    for src, dst in ((1, 2), (2, 1)):
        m_src = np.where(np.isfinite(rms[src]), rms[src], np.inf).reshape(shape)
        m_dst = np.where(np.isfinite(rms[dst]), rms[dst], np.inf).reshape(shape)
        idx = list(np.unravel_index(int(np.argmin(m_src)), shape))
        idx[a] = slice(None)                       # the predicted trial's own offset is re-fitted
        out[f"{src}->{dst}"] = float(m_dst[tuple(idx)].min())
    return out


def run_models(out_dir="results/models", jobs=2, quick=False) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {}
    for model, extra in MODELS:
        path = out_dir / f"{model}.h5"
        spec = validate_spec(model_spec(model, extra, quick))
        if not is_complete(path, spec):             # a finished file of this spec is reused as it is
            run_sweep(spec, path, jobs=jobs, quiet=True)
        files[model] = path
    sig_rep = trial_scatter_sigma()
    tables, tables_rep = {}, {}
    for target in ("trial_1", "trial_2", "joint"):
        rows = []
        for model, path in files.items():
            r = fit_summary(path, target)
            r["label"] = model
            r["edges"] = "; ".join(f"{n} {side} edge" for n, side, _ in grid_edges(path, target))
            rows.append(r)
        tables[target] = rank([dict(r) for r in rows], SIGMA_MM)
        tables_rep[target] = {r["label"]: r for r in rank([dict(r) for r in rows], sig_rep)}
    cv = {m: cross_validation(p) for m, p in files.items()}
    _plot(tables, cv, out_dir / "model_choice.png")
    text = _report(tables, tables_rep, cv, sig_rep, quick)
    (out_dir / "report.md").write_text(text)
    return dict(tables=tables, tables_rep=tables_rep, cv=cv, sigma_rep=sig_rep, report=str(out_dir / "report.md"))


def _report(tables, tables_rep, cv, sig_rep, quick) -> str:
    L = ["# Which material model do the data need? (ultrasonic scene, Table I)", "",
         f"Scene: uniform pressure over the weight's chord on a fixed floor; every model swept over E, nu, the "
         "load offset and the marker height, plus its viscosities (Maxwell C; three-element C_ela, C_vis). "
         f"Error models: sigma = {SIGMA_MM:.3f} mm (reading step, used) and {sig_rep:.2f} mm (trial scatter, "
         "check, AIC*).", ""]
    for target, rows in tables.items():
        L += [f"## {target.replace('_', ' ')}", "",
              "| model | k | RMS (mm) | -2 log LR | AIC | BIC | AIC* | fit on a grid edge |",
              "|---|---|---|---|---|---|---|---|"]
        a_rep = min(r["AIC"] for r in tables_rep[target].values())
        for r in rows:
            L.append(f"| {r['label']} | {r['k']} | {r['rms']:.3f} | {r['minus_2_log_LR']:.2f} | {r['AIC']:.1f} | "
                     f"{r['BIC']:.1f} | {tables_rep[target][r['label']]['AIC'] - a_rep:+.1f} | {r['edges']} |")
        L.append("")
    L += ["## Cross-validation between the trials", "",
          "The best grid material of one trial predicts the other (its own offset re-fitted):", "",
          "| model | trial 1 -> trial 2 RMS (mm) | trial 2 -> trial 1 | mean |", "|---|---|---|---|"]
    for m, c in cv.items():
        L.append(f"| {m} | {c['1->2']:.3f} | {c['2->1']:.3f} | {(c['1->2'] + c['2->1']) / 2:.3f} |")
    L += ["", "![model choice](model_choice.png)", "", "## Verdict", "", _verdict(tables, tables_rep, cv), ""]
    if quick:
        L += ["(quick run: small grids; not the figures to quote)", ""]
    return "\n".join(L)


def _verdict(tables, tables_rep, cv) -> str:
    j = tables["joint"]
    best = j[0]
    rms_spread = max(r["rms"] for r in j) - min(r["rms"] for r in j)
    cv_mean = {m: (c["1->2"] + c["2->1"]) / 2 for m, c in cv.items()}
    cv_best = min(cv_mean, key=cv_mean.get)
    rep_best = min(tables_rep["joint"].values(), key=lambda r: r["AIC"])["label"]
    t = (f"Jointly the best RMS of the three models differ by {rms_spread * 1e3:.0f} um; AIC prefers "
         f"**{best['label']}** ({j[1]['AIC'] - best['AIC']:.1f} below {j[1]['label']})"
         + (", and so does AIC* under the trial scatter. " if rep_best == best["label"]
            else f"; AIC* under the trial scatter prefers {rep_best}. ")
         + "(AIC counts every swept viscosity as a parameter although one snapshot does not identify them; "
         "the plain finding is that they do not lower the misfit.) "
         f"Cross-validation between the trials is best for {cv_best} (mean predicted RMS "
         f"{cv_mean[cv_best]:.2f} mm; " + ", ".join(f"{m} {v:.2f}" for m, v in cv_mean.items()) + "). ")
    if best["label"] == "elastic":
        t += ("The data need no viscosity: one image at 6 s sees only the creep compliance J(6 s) "
              "(run_sweep.py identifiability), which a spring alone can match, so the extra parameters buy "
              "nothing. This says nothing against viscoelasticity of agar; it says the measurement cannot show it.")
    else:
        t += (f"The data prefer the {best['label']} model; before reading it as evidence of viscosity, check "
              "that its fit is not limited by a grid edge of the elastic model (table above).")
    return t


def _plot(tables, cv, png):
    fig = Figure(figsize=(10, 3.6))
    FigureCanvasAgg(fig)
    models = [m for m, _ in MODELS]
    ax = fig.add_subplot(1, 2, 1)
    w = 0.25
    for i, target in enumerate(tables):
        by = {r["label"]: r for r in tables[target]}
        a0 = min(r["AIC"] for r in tables[target])
        ax.bar(np.arange(len(models)) + (i - 1) * w, [by[m]["AIC"] - a0 for m in models], w, label=target)
    ax.set_xticks(range(len(models)))
    ax.set_xticklabels(models)
    ax.set_ylabel("AIC - best AIC (reading-step sigma)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    ax = fig.add_subplot(1, 2, 2)
    ax.bar(np.arange(len(models)) - 0.2, [cv[m]["1->2"] for m in models], 0.4, label="trial 1 -> 2")
    ax.bar(np.arange(len(models)) + 0.2, [cv[m]["2->1"] for m in models], 0.4, label="trial 2 -> 1")
    ax.set_xticks(range(len(models)))
    ax.set_xticklabels(models)
    ax.set_ylabel("cross-validated RMS (mm)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
