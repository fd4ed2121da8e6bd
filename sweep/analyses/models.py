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

``python run_sweep.py models SPEC.toml`` does the same for any scene: the spec's own grid,
trials, markers, hypotheses and refinement, its viscosity axes replaced by each model's
(:func:`spec_model_spec`), sigma from the scene's reading step (sweep.compare.reading_sigma),
the trial scatter where two or more trials repeat the same markers, cross-validation where
there are exactly two trials and a swept load offset (each else skipped, with a note).
"""
from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .compare import SIGMA_MM, rank_files, read_spec, scene_sigmas, trial_scatter_sigma
from sweep.engine.objective import min_over_offsets
from sweep.engine.progress import counted
from sweep.engine.runner import run_sweep
from sweep.engine.spec import DEFAULT_SPEC, restore_spec, validate_spec
from sweep.engine.storage import is_complete, open_finished
from sweep.plots import SERIES_COLOURS, save_figure, set_titles, styled

MODELS = (
    ("elastic", {}),
    ("maxwell", {"C": {"log": [3e4, 3e6], "n": 5}}),
    ("three_element", {"C_ela": {"log": [3e3, 3e5], "n": 3}, "C_vis": {"log": [3e4, 3e6], "n": 3}}),
)
#: the viscosity axes a model adds to a spec's grid (the others are dropped)
VISCOSITIES = ("C", "C_ela", "C_vis")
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
    """RMS (mm) of each trial predicted from the other's best grid material, own offset re-fitted
    (the per-trial offset on the grid, :func:`sweep.engine.objective.min_over_offsets`).

    Returns {'a->b': rms, 'b->a': rms} for the file's two trials a < b ({'1->2', '2->1'} for
    the ultrasonic scene).
    """
    with open_finished(path, ValueError) as f:
        spec = restore_spec(json.loads(f.attrs["spec_json"]))
        if len(spec["trials"]) != 2 or len(spec.axes().get("offset_mm", [])) < 2:
            raise ValueError(f"{path}: cross-validation needs two trials and a swept load offset")
        rms = {t: f[f"errors/trial_{t}/rms_mm"][:] for t in spec["trials"]}
    axes = spec.axes()
    shape = [len(v) for v in axes.values()]
    a = list(axes).index("offset_mm")
    out = {}
    t1, t2 = sorted(spec["trials"])
    for src, dst in ((t1, t2), (t2, t1)):
        m_src = np.where(np.isfinite(rms[src]), rms[src], np.inf)
        best_dst, _ = min_over_offsets(np.where(np.isfinite(rms[dst]), rms[dst], np.inf), axes)
        idx = list(np.unravel_index(int(np.argmin(m_src)), shape))
        del idx[a]                                 # the predicted trial's own offset is re-fitted
        out[f"{src}->{dst}"] = float(best_dst[np.ravel_multi_index(idx, shape[:a] + shape[a + 1:])])
    return out


def spec_model_spec(raw, model, extra, quick=False):
    """A user's spec (raw table) run with ``model``: its grid without the viscosity axes, plus the
    model's (the spec's own C / C_ela / C_vis entries where it gives them, else ``extra``, the
    :data:`MODELS` defaults); trials, markers, hypotheses, refinement as the spec has them.

    The form: the spec's own if it names one; 'auto' (or none) becomes 'quasi_static' for every
    model, as in the ultrasonic study: the engine's choice may run one model in the dynamic form
    (Maxwell: its step-loaded dynamic form rings, weakly damped) and the others quasi-statically,
    and the comparison would then compare forms as well as materials.
    ``quick``: viscosity ranges of at most 2 values, refinement 1 start of 60 evaluations.
    """
    spec = copy.deepcopy(raw)
    spec["name"] = f"model choice: {model} ({raw.get('name', 'spec')})"
    spec["model"] = model
    grid = {k: v for k, v in raw["grid"].items() if k not in VISCOSITIES}
    visc = {k: copy.deepcopy(raw["grid"].get(k, v)) for k, v in extra.items()}
    if quick:
        visc = {k: dict(v, n=min(v["n"], 2)) if isinstance(v, dict) and "n" in v else v for k, v in visc.items()}
        spec["refine"] = {"starts": 1, "maxfev": 60}
    grid.update(visc)
    spec["grid"] = grid
    if spec.get("form", "auto") == "auto":
        spec["form"] = "quasi_static"
    return spec


def run_models(out_dir="results/models", jobs=2, quick=False, spec_path=None) -> dict:
    """The three models compared (:func:`compare_models`, or :func:`compare_spec_models` for a
    user's spec's scene ``spec_path``), then reported: ``out_dir``/report.md and model_choice.png."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if spec_path is not None:
        res = compare_spec_models(out_dir, jobs, quick, spec_path)
        write_spec_report(res, out_dir, quick)
        return {k: v for k, v in res.items() if k != "info"}
    res = compare_models(out_dir, jobs, quick)
    _plot(res["tables"], res["cv"], out_dir / "model_choice.png")
    (out_dir / "report.md").write_text(_report(res["tables"], res["tables_rep"], res["cv"], res["sigma_rep"], quick))
    return dict(res, report=str(out_dir / "report.md"))


def compare_models(out_dir, jobs=2, quick=False) -> dict:
    """The ultrasonic study's three sweeps (run into ``out_dir`` where not already finished
    there) ranked per target, and cross-validated: {tables, tables_rep, cv, sigma_rep}."""
    out_dir = Path(out_dir)
    files = {}
    for model, extra in counted(MODELS, "sweeps", "sweeps"):
        path = out_dir / f"{model}.h5"
        spec = validate_spec(model_spec(model, extra, quick))
        if not is_complete(path, spec):             # a finished file of this spec is reused as it is
            run_sweep(spec, path, jobs=jobs, quiet=True)
        files[model] = path
    sig_rep = trial_scatter_sigma()
    tables, tables_rep = rank_files(files, ("trial_1", "trial_2", "joint"), SIGMA_MM, sig_rep)
    cv = {m: cross_validation(p) for m, p in files.items()}
    return dict(tables=tables, tables_rep=tables_rep, cv=cv, sigma_rep=sig_rep)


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


#: the ultrasonic study's scene in words (the figure's subtitle)
SCENE_WORDS = (f"scene ultrasonic ({SCENE_HYPOTHESES['load_model']} load, {SCENE_HYPOTHESES['floor']} floor), "
               "Table I's two trials")


def _headroom(ax, frac=0.45):
    """Room above the bars for the key (it covers none of them)."""
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi + frac * (hi - lo))


@styled
def _plot(tables, cv, png, subtitle=None, cv_note=""):
    """AIC against the best model per fit target (left); cross-validated RMS, or where there is
    none the best RMS per target (right). ``subtitle``: the scene and data (the ultrasonic
    study's by default)."""
    fig = Figure(figsize=(10, 4.8), layout="constrained")
    FigureCanvasAgg(fig)
    models = [m for m, _ in MODELS]
    ax = fig.add_subplot(1, 2, 1)
    w = 0.75 / len(tables)
    for i, target in enumerate(tables):
        by = {r["label"]: r for r in tables[target]}
        a0 = min(r["AIC"] for r in tables[target])
        x = np.arange(len(models)) + (i - (len(tables) - 1) / 2) * w
        d = [by[m]["AIC"] - a0 for m in models]
        ax.bar(x, d, w, label=target.replace("_", " "), color=SERIES_COLOURS[i % len(SERIES_COLOURS)])
        for xx, dd in zip(x, d):             # a bar of height 0 is the best model, not a missing one
            if dd == 0:
                ax.text(xx, 0, "best", rotation=90, ha="center", va="bottom")
    ax.set_xticks(range(len(models)))
    ax.set_xticklabels(models)
    ax.set_ylabel("AIC - best AIC (reading-step sigma)")
    ax.set_xlabel("material model")
    ax.set_title("AIC against the best model, per fit target")
    _headroom(ax)
    ax.legend(loc="upper center", ncol=len(tables), title="fit target")
    ax.grid(alpha=0.3, axis="y")
    ax = fig.add_subplot(1, 2, 2)
    if cv:
        ab, ba = next(iter(cv.values()))             # '1->2', '2->1' for the ultrasonic trials
        for i, (sign, key) in enumerate(((-1, ab), (1, ba))):
            ax.bar(np.arange(len(models)) + sign * 0.2, [cv[m][key] for m in models], 0.4,
                   label=f"trial {key.replace('->', ' -> ')}", color=SERIES_COLOURS[(i + 3) % len(SERIES_COLOURS)])
        ax.set_ylabel("cross-validated RMS (mm)")
        ax.set_title("fitted to one trial, RMS on the other")
        _headroom(ax)
        ax.legend(loc="upper center", ncol=2, title="material of trial -> predicted trial")
    else:                        # no cross-validation (a spec's scene): the best RMS per target instead
        for i, target in enumerate(tables):
            by = {r["label"]: r for r in tables[target]}
            ax.bar(np.arange(len(models)) + (i - (len(tables) - 1) / 2) * w, [by[m]["rms"] for m in models], w,
                   label=target.replace("_", " "), color=SERIES_COLOURS[i % len(SERIES_COLOURS)])
        ax.set_ylabel("best RMS (mm)")
        ax.set_title("best RMS per fit target (no cross-validation)" if cv_note else "best RMS per fit target")
        _headroom(ax)
        ax.legend(loc="upper center", ncol=len(tables), title="fit target")
    ax.set_xticks(range(len(models)))
    ax.set_xticklabels(models)
    ax.set_xlabel("material model")
    ax.grid(alpha=0.3, axis="y")
    sub = (subtitle or SCENE_WORDS) + "; elastic, maxwell and three_element models, each fitted to the same data"
    if not cv and cv_note:
        sub += f"; cross-validation skipped: {cv_note}"
    set_titles(fig, "Which material model do the data need?", sub)
    save_figure(fig, png, dpi=110)


# -- any scene, from a user's spec -------------------------------------------------------------

def compare_spec_models(out_dir, jobs, quick, spec_path) -> dict:
    """A user's spec run with each model (:func:`spec_model_spec`) into ``out_dir``, ranked per
    target at the scene's sigmas, cross-validated where it can be: what ``run_models SPEC``
    returns, with ``info`` for the report (:func:`write_spec_report`)."""
    out_dir = Path(out_dir)
    raw, base, user = read_spec(spec_path)
    scene = user.scene
    files, specs = {}, {}
    for model, extra in counted(MODELS, "sweeps", "sweeps"):
        path = out_dir / f"{model}.h5"
        spec = validate_spec(spec_model_spec(raw, model, extra, quick), base_dir=base)
        if not is_complete(path, spec):             # a finished file of this spec is reused as it is
            run_sweep(spec, path, jobs=jobs, quiet=True)
        files[model], specs[model] = path, spec
    sigma, sig_rep, rep_note = scene_sigmas(user)
    trials = user["trials"]
    targets = [f"trial_{t}" for t in trials] + (["joint"] if len(trials) > 1 else [])
    tables, tables_rep = rank_files(files, targets, sigma, sig_rep)
    n_off = len(user.axes().get("offset_mm", []))
    if len(trials) == 2 and n_off > 1:
        cv, cv_note = {m: cross_validation(p) for m, p in files.items()}, ""
    else:
        cv = None
        cv_note = (f"needs exactly two trials (the spec compares {len(trials)})" if len(trials) != 2
                   else "needs a swept load offset (grid.offset_mm), which the spec does not sweep")
    data_file = scene.scene.markers_file
    info = dict(spec_path=str(spec_path), scene=scene.name, title=scene.title, data_file=data_file,
                reading_step=scene.reading_step_mm, sigma=sigma, sigma_rep=sig_rep, rep_note=rep_note,
                cv_note=cv_note, forms={m: (sp["form"], sp["form_reason"]) for m, sp in specs.items()},
                axes={m: {k: len(v) for k, v in sp.axes().items() if len(v) > 1} for m, sp in specs.items()},
                hypotheses=dict(specs["elastic"]["hypotheses"]), trials=trials, markers=user["markers"],
                n_states=len(scene.state_names))
    out = dict(tables=tables, tables_rep=tables_rep, sigma=sigma, sigma_rep=sig_rep, scene=scene.name,
               data_file=data_file, report=str(out_dir / "report.md"), files={m: str(p) for m, p in files.items()},
               info=info)
    if cv is not None:
        out["cv"] = cv
    else:
        out["cv_note"] = cv_note
    if sig_rep is None:
        out["rep_note"] = rep_note
    return out


def write_spec_report(res, out_dir, quick=False) -> None:
    """:func:`compare_spec_models`' result as ``out_dir``/report.md and model_choice.png."""
    out_dir = Path(out_dir)
    info = res["info"]
    cv = res.get("cv")
    sub = f"scene {info['scene']}, data {info['data_file']}, sigma {info['sigma']:.3f} mm (reading step)"
    _plot(res["tables"], cv, out_dir / "model_choice.png", subtitle=sub, cv_note=info["cv_note"])
    (out_dir / "report.md").write_text(_report_spec(res["tables"], res["tables_rep"], cv, info, quick))


def _report_spec(tables, tables_rep, cv, info, quick) -> str:
    sig, sig_rep = info["sigma"], info["sigma_rep"]
    fixed = ", ".join(f"{k} = {v}" for k, v in info["hypotheses"].items() if k not in ("nx", "ny"))
    mesh = {k: v for k, v in info["hypotheses"].items() if k in ("nx", "ny")}
    L = [f"# Which material model do the data need? (scene {info['scene']}, data {info['data_file']})", "",
         f"Spec: `{info['spec_path']}`. Scene: {info['title']}. Data file: `{info['data_file']}` "
         f"(trials {', '.join(map(str, info['trials']))}; markers {', '.join(map(str, info['markers']))}; "
         f"{info['n_states']} state(s)).", "",
         "Every model swept over the spec's own grid without its viscosity axes, plus the model's viscosities "
         "(the spec's C / C_ela / C_vis ranges where it gives them, else this study's defaults): "
         + "; ".join(f"{m} " + ", ".join(f"{k} ({n})" for k, n in ax.items()) for m, ax in info["axes"].items())
         + ". Hypotheses held fixed: " + (fixed or "the scene's defaults")
         + (f"; mesh {mesh['nx']:g} x {mesh['ny']:g} cells" if len(mesh) == 2 else "") + ".", "",
         "Forms: " + "; ".join(f"{m} {f}" for m, (f, _) in info["forms"].items())
         + " (an automatic choice in the spec is replaced by the quasi-static form for every model, so that "
         "the models are compared in one formulation; name a form in the spec to override).", "",
         "## Error model", "",
         f"Used: sigma = {sig:.3f} mm per displacement component, from the scene's {info['reading_step']:g} mm "
         "reading step (sqrt(2) step / sqrt(12): a difference of two readings, each rounded).",
         ""]
    if sig_rep is not None:
        L += [f"Check: the trials as repeats of the same markers give sigma = {sig_rep:.2f} mm (an upper bound: "
              "the trials may differ in marker positions and set-up, which the model partly explains); "
              "column AIC* ranks under it.", ""]
    else:
        L += [f"Trial-scatter check skipped: {info['rep_note']}.", ""]
    for target, rows in tables.items():
        head = "| model | k | RMS (mm) | -2 log LR | AIC | BIC |" + (" AIC* |" if sig_rep is not None else "") \
            + " fit on a grid edge |"
        L += [f"## {target.replace('_', ' ')}", "", head, "|" + "---|" * (head.count("|") - 1)]
        a_rep = min(r["AIC"] for r in tables_rep[target].values()) if sig_rep is not None else None
        for r in rows:
            rep = f" {tables_rep[target][r['label']]['AIC'] - a_rep:+.1f} |" if sig_rep is not None else ""
            L.append(f"| {r['label']} | {r['k']} | {r['rms']:.3f} | {r['minus_2_log_LR']:.2f} | {r['AIC']:.1f} | "
                     f"{r['BIC']:.1f} |{rep} {r['edges']} |")
        L.append("")
    L += ["## Cross-validation between the trials", ""]
    if cv is not None:
        ab, ba = next(iter(cv.values()))
        L += ["The best grid material of one trial predicts the other (its own offset re-fitted):", "",
              f"| model | trial {ab.replace('->', ' -> trial ')} RMS (mm) | trial {ba.replace('->', ' -> trial ')} "
              "| mean |", "|---|---|---|---|"]
        for m, c in cv.items():
            L.append(f"| {m} | {c[ab]:.3f} | {c[ba]:.3f} | {(c[ab] + c[ba]) / 2:.3f} |")
    else:
        L.append(f"Skipped: cross-validation {info['cv_note']}.")
    L += ["", "![model choice](model_choice.png)", "", "## Verdict", "",
          _verdict_spec(tables, tables_rep, cv, info), ""]
    if quick:
        L += ["(quick run: small viscosity grids and refinement; not the figures to quote)", ""]
    return "\n".join(L)


def _verdict_spec(tables, tables_rep, cv, info) -> str:
    target = "joint" if "joint" in tables else next(iter(tables))
    j = tables[target]
    best = j[0]
    by = {r["label"]: r for r in j}
    where = "Jointly" if target == "joint" else f"For {target.replace('_', ' ')}"
    t = (f"{where}, AIC prefers **{best['label']}** ({j[1]['AIC'] - best['AIC']:.1f} below {j[1]['label']}); best RMS "
         + ", ".join(f"{r['label']} {r['rms']:.3f} mm" for r in j)
         + f", against a reading error of {info['sigma']:.3f} mm. ")
    if info["sigma_rep"] is not None:
        rep_best = min(tables_rep[target].values(), key=lambda r: r["AIC"])["label"]
        t += ("AIC* under the trial scatter prefers the same model. " if rep_best == best["label"]
              else f"AIC* under the trial scatter prefers {rep_best}: the preference is not robust. ")
    if cv is not None:
        cv_mean = {m: sum(c.values()) / 2 for m, c in cv.items()}
        cv_best = min(cv_mean, key=cv_mean.get)
        t += (f"Cross-validation between the trials is best for {cv_best} (mean predicted RMS "
              + ", ".join(f"{m} {v:.3f}" for m, v in cv_mean.items()) + " mm). ")
    if best["label"] == "elastic":
        t += ("The data need no viscosity: the viscous models do not lower the misfit enough to pay for their "
              "parameters" + (" (one state sees the creep compliance at one time only, which a spring alone can "
                              "match)" if info["n_states"] == 1 else "") + ".")
    else:
        el = by["elastic"]
        t += (f"The data need viscosity: the elastic model's misfit is {el['rms'] / best['rms']:.1f} times the "
              f"{best['label']} model's (AIC {el['AIC'] - best['AIC']:.0f} higher). Before reading this as the "
              "material's law, check that no fit is limited by a grid edge (tables above) and that the "
              "hypotheses held fixed are right (run_sweep.py hypotheses SPEC).")
    return t
