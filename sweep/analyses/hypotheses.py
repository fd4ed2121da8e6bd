"""Where did the weight sit? Load, floor and position hypotheses of the ultrasonic scene, compared.

``python run_sweep.py hypotheses`` runs, for each load model (uniform pressure over the
weight's chord, rigid flat punch, the paper's single pushed node) on each floor (sliding,
fixed), three sweeps over E, nu and the marker height that differ in the weight's
position: centred (offset 0), the paper's own choice (one mesh node left of centre), and a
fitted continuous offset (a grid of -10..10 mm, then the bounded refinement). It compares
their best fits per trial and jointly (shared material, one offset per trial) by
likelihood ratio and AIC/BIC (sweep.compare) under the reading-step error model, repeats
the ranking under the trial-to-trial scatter (an upper bound on the error) to see which
conclusions survive, and writes ``results/hypotheses/report.md`` with the tables, the best
error against the offset per hypothesis and trial (PNG) and the offset's profile interval.

"One mesh" is the paper's mesh spacing, which it does not give: here the top-node spacing of
the engine's 24-cell mesh of the 75 mm block, 3.125 mm (:data:`NODE_SPACING_MM`). Left is -x
of Table I.

The elastic model is used: one 6 s snapshot cannot tell it from the viscous ones (the
correspondence principle; ``run_sweep.py identifiability`` and ``compare`` show it).

``python run_sweep.py hypotheses SPEC.toml`` compares the categorical hypotheses of any scene
(:func:`spec_hypotheses`): one sweep of the spec (its model, grid, trials, markers,
refinement) per combination of their values, ranked by AIC under the scene's reading-step
sigma; where the spec sweeps the load offset, the best combination's per-trial offset
interval from the same continuous profile as above.
"""
from __future__ import annotations

import copy
import itertools
import json
from pathlib import Path

import h5py
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from scipy.stats import chi2 as chi2_dist
from scipy.stats import f as f_dist

from .compare import SIGMA_MM, fit_summary, rank, rank_files, read_spec, scene_sigmas, trial_scatter_sigma
from sweep.engine.fitting import grid_edges
from sweep.engine.objective import ParameterSpace, residuals
from sweep.engine.progress import counted
from sweep.engine.runner import run_sweep
from sweep.engine.spec import SpecError, restore_spec, validate_spec
from sweep.engine.storage import is_complete, open_finished
from sweep.plots import SERIES_COLOURS, save_figure, series_style, set_titles, styled

LOADS = (
    ("pressure, sliding floor", {"load_model": "pressure", "floor": "sliding"}, {}),
    ("pressure, fixed floor", {"load_model": "pressure", "floor": "fixed"}, {}),
    ("rigid punch, sliding floor", {"load_model": "punch", "floor": "sliding"}, {}),
    ("rigid punch, fixed floor", {"load_model": "punch", "floor": "fixed"}, {}),
    ("pushed node, sliding floor", {"load_model": "node", "floor": "sliding"}, {"push_depth_mm": [3.0, 6.0, 9.0, 12.0, 15.0]}),
    ("pushed node, fixed floor", {"load_model": "node", "floor": "fixed"}, {"push_depth_mm": [3.0, 6.0, 9.0, 12.0, 15.0]}),
)

MESH_CELLS = (24, 10)
#: the paper's "one mesh" left of centre, on this engine's 24-cell mesh of the 75 mm block
NODE_SPACING_MM = 75.0 / MESH_CELLS[0]
#: the fitted offset's grid: 1 mm steps over +-16 mm (the 40 mm weight stays on the 75 mm
#: block up to +-17.5 mm), plus the nodes next to the centre, where the paper's position is
FITTED_OFFSETS_MM = sorted(set(np.round(np.linspace(-16.0, 16.0, 33), 9)) | {-NODE_SPACING_MM, NODE_SPACING_MM})
POSITIONS = (("centred", [0.0]), ("one node left (the paper's)", [-NODE_SPACING_MM]),
             ("fitted offset", FITTED_OFFSETS_MM))


def base_spec(quick=False):
    # wider than the default sweep's axes: on a fixed floor the best fits sat on E = 4 kPa,
    # nu = 0.3 and a 6 mm marker height, the default's lower edges
    grid = {"E": {"log": [1.5e3, 3.2e4], "n": 9}, "nu": [0.1, 0.2, 0.3, 0.4, 0.45],
            "marker_height_mm": [4.0, 7.0, 10.0, 14.0, 18.0, 22.0]}
    if quick:
        grid = {"E": {"log": [4e3, 3.2e4], "n": 4}, "nu": [0.3, 0.45], "marker_height_mm": [10.0, 16.0]}
    spec = {"scene": "ultrasonic", "model": "elastic", "trials": [1, 2], "top_k": 3, "grid": grid,
            "hypotheses": {"nx": MESH_CELLS[0], "ny": MESH_CELLS[1]},
            "refine": {"starts": 1 if quick else 3, "maxfev": 40 if quick else 400}}
    if quick:      # (for tests) the form the full study's check chooses for every one of these
        spec["form"] = "quasi_static"      # sweeps, without its 8 s of undamped RK4 per sweep
    return spec


def positions(quick=False):
    if not quick:
        return POSITIONS
    return POSITIONS[:2] + (("fitted offset", [-6.0, -NODE_SPACING_MM, 0.0, NODE_SPACING_MM, 6.0]),)


def offset_profile(path, trial):
    """Best RMS (mm) of a trial against the grid's load offsets, other grid axes minimized out."""
    with open_finished(path, ValueError) as f:
        spec = restore_spec(json.loads(f.attrs["spec_json"]))
        rms = f[f"errors/trial_{trial}/rms_mm"][:]
    axes = spec.axes()
    if len(axes.get("offset_mm", [])) < 2:
        raise ValueError(f"{path} does not sweep the load offset")
    names = list(axes)
    shape = [len(v) for v in axes.values()]
    a = names.index("offset_mm")
    m = np.where(np.isfinite(rms), rms, np.inf).reshape(shape)
    other = tuple(i for i in range(len(shape)) if i != a)
    return np.array(axes["offset_mm"]), m.min(axis=other) if other else m


def continuous_profile(path, trial, offsets, maxfev=200):
    """SSE (mm^2) of one trial at each load offset, the other swept continuous parameters
    re-minimized continuously there (bounded Powell in the unit scale of their
    :class:`~sweep.engine.objective.ParameterSpace`, moduli in log, from the best grid point of
    the nearest grid offset). A grid profile minimizes only over grid values and is too coarse
    for an interval; this is the profile likelihood proper.
    """
    from scipy.optimize import minimize

    with open_finished(path, ValueError) as f:
        spec = restore_spec(json.loads(f.attrs["spec_json"]))
        rms = f[f"errors/trial_{trial}/rms_mm"][:]
    axes = spec.axes()
    pts = spec.points()
    grid_off = np.array(axes["offset_mm"])
    rms = np.where(np.isfinite(rms), rms, np.inf)
    out = np.empty(len(offsets))
    for k, o in enumerate(offsets):
        near = grid_off[np.argmin(np.abs(grid_off - o))]
        i0 = int(np.argmin(np.where(pts["offset_mm"] == near, rms, np.inf)))
        start = dict({n: pts[n][i0] for n in pts}, offset_mm=float(o))
        space = ParameterSpace.of_grid(axes, f"trial_{trial}", spec["trials"], start, exclude=("offset_mm",))

        def sse(x, space=space):
            r = residuals(space, spec, x)[0]       # missing readings are no residuals
            return float(np.sum(r ** 2)) if np.all(np.isfinite(r)) else 1e6

        x0 = space.scaled(start)
        sol = minimize(sse, x0, method="Powell", bounds=[(0, 1)] * len(x0),
                       options=dict(maxfev=maxfev, xtol=1e-4, ftol=1e-8))
        out[k] = min(sse(sol.x), sse(x0))
    return out


def offset_interval(offsets, sse, sse_min, sigma, level=1.0):
    """68 % profile-likelihood interval of the offset: delta chi2 = (SSE - SSE_min) / sigma^2 <= level.

    ``offsets`` (any order) and ``sse`` a sampled profile; ``sse_min`` the best SSE known (the
    refined fit may lie below every sample). The profile (smooth: the pressure load) is interpolated by a cubic
    spline on a 0.01 mm grid. Returns (best, lo, hi, at_edge, several): ``at_edge`` if the region reaches the sampled
    range's end (open there), ``several`` if the region within the level is not one interval.
    """
    o = np.asarray(offsets, dtype=float)
    e = np.asarray(sse, dtype=float)
    if not np.isfinite(e).any():
        raise ValueError("the offset profile has no finite value")
    order = np.argsort(o)
    o, e = o[order], np.where(np.isfinite(e[order]), e[order], np.inf)
    from scipy.interpolate import CubicSpline

    fine = np.linspace(o[0], o[-1], int(round((o[-1] - o[0]) / 0.01)) + 1)
    ok = np.isfinite(e)
    # a cubic spline reproduces a smooth (near-parabolic) profile between samples, minimum
    # included; linear interpolation would put the crossings too close to the sampled minimum
    fe = CubicSpline(o[ok], e[ok])(fine) if ok.sum() >= 4 else np.interp(fine, o[ok], e[ok])
    d = (fe - min(sse_min, fe.min())) / sigma**2
    inside = d <= level
    if not inside.any():                       # the known optimum is below the sampled profile
        inside = d <= d.min() + level
    idx = np.flatnonzero(inside)
    several = bool(np.any(np.diff(idx) > 1))
    lo, hi = fine[idx[0]], fine[idx[-1]]
    return float(fine[np.argmin(d)]), float(lo), float(hi), bool(idx[0] == 0 or idx[-1] == fine.size - 1), several


def _label(load, pos):
    return f"{load}; {pos}"


def _file(out_dir, load, pos):
    name = f"{load}_{pos}".replace(", ", "_").replace("; ", "_").replace(" ", "_")
    return out_dir / (name.replace("(", "").replace(")", "").replace("'", "") + ".h5")


def run_hypotheses(out_dir="results/hypotheses", jobs=2, quick=False, spec_path=None) -> dict:
    """The hypotheses compared (:func:`compare_hypotheses`, or :func:`compare_spec_hypotheses`
    for a user's spec's scene ``spec_path``), then reported: report.md, the figure, and for the
    ultrasonic study hypotheses.h5, in ``out_dir`` (its sweeps are there too)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if spec_path is not None:
        res = compare_spec_hypotheses(out_dir, jobs, quick, spec_path)
        write_spec_report(res, out_dir, quick)
        return {k: v for k, v in res.items() if k != "info"}
    res = compare_hypotheses(out_dir, jobs, quick)
    write_report(res, out_dir, quick)
    return {k: v for k, v in res.items() if k != "files"} | dict(report=str(out_dir / "report.md"))


def compare_hypotheses(out_dir, jobs=2, quick=False) -> dict:
    """The ultrasonic study's sweeps (run into ``out_dir`` where not already finished there),
    ranked and tested, and the preferred load's continuous offset profiles: {files {(load,
    position): path}, tables, tables_rep, offset_tests, sigma_rep, intervals, profiles,
    best_load}. Computes only; :func:`write_report` reports it."""
    out_dir = Path(out_dir)
    files = {}
    for (load, hyp, extra), (pos, offsets) in counted(itertools.product(LOADS, positions(quick)), "sweeps", "sweeps"):
        spec = copy.deepcopy(base_spec(quick))
        spec["name"] = _label(load, pos)
        spec["hypotheses"].update(hyp)
        spec["grid"].update(extra)
        spec["grid"]["offset_mm"] = [float(o) for o in offsets]
        path = _file(out_dir, load, pos)
        spec = validate_spec(spec)
        if not is_complete(path, spec):         # a finished file of this spec is reused as it is
            run_sweep(spec, path, jobs=jobs, quiet=True)
        files[(load, pos)] = path
    sig_rep = trial_scatter_sigma()
    tables, tables_rep, offset_tests = {}, {}, {}
    for target in ("trial_1", "trial_2", "joint"):
        rows = []
        for (load, pos), path in files.items():
            r = fit_summary(path, target)
            edges = [f"{n} {side} edge" for n, side, _ in grid_edges(path, target) if n != "offset_mm"
                     or pos == "fitted offset"]
            r.update(label=_label(load, pos), load=load, position=pos, note="; ".join(edges))
            rows.append(r)
        _nest(rows)
        tables[target] = rank([dict(r) for r in rows], SIGMA_MM)
        tables_rep[target] = {r["label"]: r for r in rank([dict(r) for r in rows], sig_rep)}
        for load, _, _ in LOADS:          # is an offset needed? centred (and the paper's) against fitted
            by = {r["position"]: r for r in rows if r["load"] == load}
            fitted = by["fitted offset"]
            dof = 2 if target == "joint" else 1
            resid_dof = fitted["n"] - fitted["k"]
            for pos in ("centred", "one node left (the paper's)"):
                dsse = max(by[pos]["sse"] - fitted["sse"], 0.0)
                # F-test: sigma^2 estimated from the fitted-offset fit's own residuals, so that a
                # misfit well above the reading error (model error) does not inflate the evidence
                F = (dsse / dof) / (fitted["sse"] / resid_dof)
                offset_tests[(target, load, pos)] = dict(
                    rms=by[pos]["rms"], rms_fitted=fitted["rms"], dchi2=dsse / SIGMA_MM**2,
                    p=float(chi2_dist.sf(dsse / SIGMA_MM**2, dof)), F=float(F), df=(dof, int(resid_dof)),
                    p_F=float(f_dist.sf(F, dof, resid_dof)),
                    dchi2_rep=dsse / sig_rep**2, p_rep=float(chi2_dist.sf(dsse / sig_rep**2, dof)))
    best_load = tables["joint"][0]["load"]
    path_best = files[(best_load, "fitted offset")]
    intervals, profiles = {}, {}
    for trial in (1, 2):
        summ = fit_summary(path_best, f"trial_{trial}")
        off, prof = offset_profile(path_best, trial)
        centre = off[int(np.argmin(prof))]
        sample = off[np.abs(off - centre) <= (3.0 if quick else 6.0)]
        sse = continuous_profile(path_best, trial, sample, maxfev=60 if quick else 200)
        sse_min = min(summ["sse"], sse.min())
        sig_fit = np.sqrt(sse_min / (summ["n"] - summ["k"]))      # sigma from the residuals
        profiles[trial] = dict(offsets=sample, sse=sse, sse_min=sse_min, sigma_fit=float(sig_fit),
                               n=summ["n"], k=summ["k"])
        intervals[(best_load, trial)] = dict(fit=offset_interval(sample, sse, sse_min, sig_fit),
                                             rep=offset_interval(sample, sse, sse_min, sig_rep),
                                             read=offset_interval(sample, sse, sse_min, SIGMA_MM))
    return dict(files=files, tables=tables, tables_rep=tables_rep, offset_tests=offset_tests, sigma_rep=sig_rep,
                intervals=intervals, profiles=profiles, best_load=best_load)


def write_report(res, out_dir, quick=False) -> None:
    """:func:`compare_hypotheses`' result as ``out_dir``/report.md, error_vs_offset.png (the grid
    profiles read from its sweeps) and hypotheses.h5."""
    out_dir = Path(out_dir)
    files, profiles, sig_rep, best_load = res["files"], res["profiles"], res["sigma_rep"], res["best_load"]
    _plot_offsets(files, profiles, sig_rep, best_load, out_dir / "error_vs_offset.png")
    tables, tables_rep, offset_tests, intervals = res["tables"], res["tables_rep"], res["offset_tests"], res["intervals"]
    report = _report(tables, tables_rep, offset_tests, intervals, sig_rep, quick)
    (out_dir / "report.md").write_text(report)
    _store(out_dir / "hypotheses.h5", tables, tables_rep, offset_tests, intervals, sig_rep, profiles)


#: the ultrasonic study's scene in words (the figure's subtitle)
SCENE_WORDS = "scene ultrasonic, elastic model, Table I's two trials"


@styled
def _plot_offsets(files, profiles, sig_rep, best_load, png):
    """Top: each load hypothesis' best grid error against the load offset, per trial; bottom: the
    preferred load's continuous profile likelihood of the offset, per trial."""
    fig = Figure(figsize=(13, 8.4), layout="constrained")
    FigureCanvasAgg(fig)
    for k, trial in enumerate((1, 2)):
        ax = fig.add_subplot(2, 2, k + 1)
        for i, (load, _, _) in enumerate(LOADS):
            off, prof = offset_profile(files[(load, "fitted offset")], trial)
            ax.plot(off, prof, **series_style(i), ms=4, label=load)
        ax.axvline(0.0, color="k", lw=1.0, ls=":", label="centred")
        ax.axvline(-NODE_SPACING_MM, color="0.4", lw=1.0, ls="--", label="one node left (the paper's)")
        ax.set_xlabel("load offset (mm, + is +x of Table I)")
        ax.set_ylabel("best RMS on the grid (mm)")
        ax.set_title(f"trial {trial}: best grid error per load hypothesis")
        ax.grid(alpha=0.3)
        if k == 1:
            ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, frameon=False,
                      title="load, floor")
        ax = fig.add_subplot(2, 2, k + 3)
        pr = profiles[trial]
        _profile_panel(ax, pr, [(pr["sigma_fit"], f"sigma from the residuals ({pr['sigma_fit']:.2f} mm)"),
                                (sig_rep, f"sigma of the trial scatter ({sig_rep:.2f} mm)")],
                       f"trial {trial}: profile likelihood of the offset", key=k == 1)
    set_titles(fig, "Where did the weight sit?",
               f"{SCENE_WORDS}; top: the best error over the grid's E, nu, marker height (and push depth) at each "
               f"load offset; bottom: the continuous profile of the preferred load, {best_load}")
    save_figure(fig, png, dpi=110)


def _profile_panel(ax, pr, curves, title, key=True):
    """Delta chi2 of a continuous offset profile ``pr`` for each (sigma mm, label) in ``curves``;
    ``key``: its legend right of the panel."""
    top = 12.0
    for i, (sigma, label) in enumerate(curves):
        d = (pr["sse"] - pr["sse_min"]) / sigma**2
        ax.plot(pr["offsets"], d, **series_style(i), ms=4, label=label)
        if np.isfinite(d).any():
            top = max(top, 1.05 * float(np.nanmax(d)))
    ax.axhline(1.0, color="k", lw=0.8, label="delta chi2 = 1 (68 % interval)")
    ax.set_ylim(0, top)                # 0-12 about the interval; higher where no sample comes near the best fit
    ax.set_xlabel("load offset (mm)")
    ax.set_ylabel("delta chi2 of the profile")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if key:
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, frameon=False)


def _nest(rows):
    """The fitted-offset family contains the fixed positions: where its local refinement stalled
    above a nested fixed-position fit, that fit is the family's best known point (noted)."""
    for load, _, _ in LOADS:
        by = {r["position"]: r for r in rows if r["load"] == load}
        fitted = by["fitted offset"]
        nested = min((by[p] for p, _ in POSITIONS[:2]), key=lambda r: r["sse"])
        if nested["sse"] < fitted["sse"]:
            stalled = (f"refinement stalled at RMS {fitted['rms']:.3f} mm; the nested "
                       f"'{nested['position']}' fit is used")
            fitted["note"] = "; ".join(n for n in (fitted["note"], stalled) if n)
            fitted["sse"], fitted["rms"] = nested["sse"], nested["rms"]


def _report(tables, tables_rep, tests, intervals, sig_rep, quick) -> str:
    L = ["# Load-position and floor hypotheses, ultrasonic scene (elastic model)", "",
         "## Error model", "",
         f"Used: sigma = {SIGMA_MM:.3f} mm per displacement component, from Table I's 0.5 mm reading step "
         "(uniform rounding of two readings): the part of the scatter that is measurement error by "
         f"construction. Check: the two trials as repeats give sigma = {sig_rep:.2f} mm (an upper bound: they "
         "differ in marker heights and in where the weight was set down, which the model partly explains). "
         "A conclusion is called robust when it also holds under the larger sigma (column AIC*).", "",
         "Positions: centred (offset 0), one node left of centre (the paper's choice; -"
         f"{NODE_SPACING_MM:.3f} mm, the top-node spacing of the {MESH_CELLS[0]}-cell mesh), and a fitted "
         f"continuous offset (grid {FITTED_OFFSETS_MM[0]:+.0f}..{FITTED_OFFSETS_MM[-1]:+.0f} mm, then refined). "
         "Swept with every hypothesis: E, nu, the marker height (and the push depth of the node model).", "",
         "Fits on the edge of a swept axis (the grid, not the data, may limit them) are noted in the tables. "
         "The pushed node prescribes a displacement, not a force: in the elastic model E then does not enter "
         "the displacements at all, and its edge flags for E mean nothing.", ""]
    for target, rows in tables.items():
        L += [f"## {target.replace('_', ' ')}", "",
              "| load, floor | position | RMS (mm) | k | -2 log LR | AIC | BIC | AIC* (sigma "
              f"{sig_rep:.2f}) | note |", "|---|---|---|---|---|---|---|---|---|"]
        best_rep = min(tables_rep[target].values(), key=lambda r: r["AIC"])
        for r in rows:
            rr = tables_rep[target][r["label"]]
            L.append(f"| {r['load']} | {r['position']} | {r['rms']:.3f} | {r['k']} | {r['minus_2_log_LR']:.1f} | "
                     f"{r['AIC']:.1f} | {r['BIC']:.1f} | {rr['AIC'] - best_rep['AIC']:+.1f} | {r['note']} |")
        d = rows[1]["AIC"] - rows[0]["AIC"]
        robust = best_rep["label"] == rows[0]["label"]
        L += ["", f"Preferred: **{rows[0]['label']}** (AIC {d:.1f} below the next; under sigma {sig_rep:.2f} mm "
              + ("the same, robust)." if robust else f"**{best_rep['label']}** instead: not robust)."), ""]
    L += ["## Is an off-centre weight needed?", "",
          "The centred and the paper's position against the fitted offset (nested: 1 parameter per trial, 2 "
          "jointly): delta chi2 and p under the reading-step sigma (valid only if the model were exact: the "
          "residuals are several times that sigma), the F-test with sigma estimated from the fitted-offset "
          "fit's own residuals (used for the verdict), and delta chi2 and p under the trial scatter (*).", "",
          "| target | load, floor | position | RMS (mm) | RMS fitted (mm) | delta chi2 | p | F (df) | p_F | "
          "delta chi2* | p* |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for (target, load, pos), t in tests.items():
        L.append(f"| {target.replace('_', ' ')} | {load} | {pos} | {t['rms']:.3f} | {t['rms_fitted']:.3f} | "
                 f"{t['dchi2']:.1f} | {t['p']:.2g} | {t['F']:.2f} ({t['df'][0]}, {t['df'][1]}) | {t['p_F']:.2g} | "
                 f"{t['dchi2_rep']:.2f} | {t['p_rep']:.2g} |")
    load = next(k[0] for k in intervals)            # the preferred joint load model
    L += ["", f"## Offset of the weight ({load})", "",
          "Continuous profile likelihood: at each offset the other parameters are re-minimized (not only over "
          "the grid), delta chi2 against the best fit, 68 % interval where delta chi2 <= 1 (cubic-spline "
          "interpolation between the profiled offsets).", "",
          "| trial | sigma from the residuals: best [68 %] mm | trial scatter sigma* | reading-step sigma (model "
          "taken as exact) |", "|---|---|---|---|"]

    def cell(v):
        best, lo, hi, edge, several = v
        return (f"{best:+.1f} [{lo:+.1f}, {hi:+.1f}]" + (" (open: profile range's end)" if edge else "")
                + (" (not one interval)" if several else ""))

    for trial in (1, 2):
        i = intervals[(load, trial)]
        L.append(f"| {trial} | {cell(i['fit'])} | {cell(i['rep'])} | {cell(i['read'])} |")
    L += ["", "![error against offset](error_vs_offset.png)", "", "## Verdict", "",
          _verdict(tables, tables_rep, tests, intervals, sig_rep), ""]
    if quick:
        L += ["(quick run: small grids; not the figures to quote)", ""]
    return "\n".join(L)


def _verdict(tables, tables_rep, tests, intervals, sig_rep) -> str:
    rows = tables["joint"]
    best = rows[0]
    load = best["load"]
    rep = tables_rep["joint"]
    a_best = min(r["AIC"] for r in rows)
    a_rep = min(r["AIC"] for r in rep.values())
    # Burnham & Anderson: delta AIC <= 2 substantial support, > 10 essentially none
    close = [r["label"] for r in rows if rep[r["label"]]["AIC"] - a_rep <= 2.0]
    out_loads = [ld for ld, _, _ in LOADS
                 if all(r["AIC"] - a_best > 10 and rep[r["label"]]["AIC"] - a_rep > 10
                        for r in rows if r["load"] == ld)]
    i1, i2 = intervals[(load, 1)]["fit"], intervals[(load, 2)]["fit"]
    c = tests[("joint", load, "centred")]
    pp = tests[("joint", load, "one node left (the paper's)")]
    txt = (f"Jointly (shared material, one offset per trial), **{best['label']}** explains the two trials best: "
           f"RMS {best['rms']:.2f} mm, {best['rms'] / SIGMA_MM:.1f} times the reading error but "
           f"{best['rms'] / sig_rep:.2f} times the trial-to-trial scatter. ")
    if out_loads:
        txt += ("Ruled out under both error models (AIC more than 10 above the best at every position): "
                + "; ".join(out_loads) + ". ")
    txt += ("With the larger error (the trial scatter) the hypotheses within 2 of the best AIC are: "
            + "; ".join(close) + ". ")
    txt += (f"With {load}, the continuous profile (sigma from the residuals) puts the weight at {i1[0]:+.1f} mm "
            f"(68 %: {i1[1]:+.1f} to {i1[2]:+.1f}) in trial 1 and {i2[0]:+.1f} mm ({i2[1]:+.1f} to {i2[2]:+.1f}) "
            f"in trial 2, negative = left of centre"
            + (" (an interval is open at the profiled range's end)" if i1[3] or i2[3] else "")
            + f"; the paper's one node left is {-NODE_SPACING_MM:+.2f} mm. ")
    word = lambda p: "rejected" if p < 0.01 else "not rejected"
    txt += (f"Against the fitted offset (F-test, sigma from the residuals), the centred weight is {word(c['p_F'])} "
            f"(p {c['p_F']:.2g}) and the paper's position is {word(pp['p_F'])} (p {pp['p_F']:.2g}); taken at the "
            f"reading-step sigma as if the model were exact, p would be {c['p']:.1g} and {pp['p']:.1g}. ")
    side = ("left of centre" if i1[2] < 0 and i2[2] < 0 else "right of centre" if i1[1] > 0 and i2[1] > 0
            else "not clearly off one side")
    txt += (f"In plain words: under the best load model the weight sat {side}, and the residual misfit is "
            + ("far above the reading precision but within the experiment's own repeatability, so the data do "
               "not support distinctions among the hypotheses listed as within 2 of the best AIC."
               if best["rms"] <= sig_rep else "above even the trial-to-trial scatter: no hypothesis here "
               "explains the data."))
    return txt


def _store(path, tables, tables_rep, tests, intervals, sig_rep, profiles):
    tmp = Path(str(path) + ".tmp")
    with h5py.File(tmp, "w") as f:
        f.attrs["sigma_read_mm"] = SIGMA_MM
        f.attrs["sigma_trial_scatter_mm"] = sig_rep
        f.attrs["node_spacing_mm"] = NODE_SPACING_MM
        for target, rows in tables.items():
            g = f.create_group(f"ranking/{target}")
            g["label"] = np.array([r["label"] for r in rows], dtype="S")
            for k in ("rms", "k", "n", "sse", "AIC", "BIC", "minus_2_log_LR"):
                g[k] = np.array([r[k] for r in rows])
            g["AIC_trial_scatter"] = np.array([tables_rep[target][r["label"]]["AIC"] for r in rows])
        g = f.create_group("offset_tests")
        keys = list(tests)
        g["key"] = np.array([" | ".join(k) for k in keys], dtype="S")
        for k in ("rms", "rms_fitted", "dchi2", "p", "F", "p_F", "dchi2_rep", "p_rep"):
            g[k] = np.array([tests[kk][k] for kk in keys])
        g = f.create_group("offset_intervals")
        ik = list(intervals)
        g["key"] = np.array([f"{a} | trial {t}" for a, t in ik], dtype="S")
        for k in ("fit", "rep", "read"):
            g[k] = np.array([intervals[kk][k] for kk in ik], dtype=np.float64)
        g.attrs["columns"] = "best, lo, hi, open_at_edge, not_one_interval (mm / flags)"
        for t, pr in profiles.items():
            h = f.create_group(f"offset_profile/trial_{t}")
            h["offsets_mm"] = pr["offsets"]
            h["sse_mm2"] = pr["sse"]
            h.attrs["sse_min_mm2"] = pr["sse_min"]
            h.attrs["sigma_fit_mm"] = pr["sigma_fit"]
    tmp.replace(path)


# -- any scene, from a user's spec -------------------------------------------------------------

#: at most this many combinations of hypothesis values (one sweep each) in one study
MAX_COMBINATIONS = 12
#: categorical hypotheses that choose the mesh, not the experiment: never compared
MESH_HYPOTHESES = ("pattern",)
#: offsets profiled at most (the grid's nearest to its best, for the continuous profile)
MAX_PROFILED_OFFSETS = 11


def spec_hypotheses(raw, spec):
    """Which categorical hypotheses of a spec's scene a study compares.

    Every hypothesis with choices that the spec's grid does not list, whether the spec holds it
    fixed under [hypotheses] (its value is one of those compared) or leaves it at its default;
    not the mesh ones (:data:`MESH_HYPOTHESES`) nor those the scene uses nowhere. A hypothesis
    listed in [grid] is the spec's to sweep or hold (one value there keeps it out of the study).
    Returns ([(name, choices)], [notes on those left out]).
    """
    scene = spec.scene
    used = scene._places()
    grid = raw.get("grid", {})
    out, notes = [], []
    for h in scene.hypotheses:
        if h.choices is None:
            continue
        if h.name in MESH_HYPOTHESES:
            notes.append(f"{h.name} (a mesh choice)")
        elif h.name in grid:
            notes.append(f"{h.name} (in the spec's grid: {grid[h.name]})")
        elif h.name in scene.per_trial_names():
            notes.append(f"{h.name} (each trial fixes its own: [trials.N])")
        elif not used.get(h.name):
            notes.append(f"{h.name} (the scene uses it nowhere)")
        else:
            out.append((h.name, tuple(h.choices)))
    return out, notes


def _combo_label(combo) -> str:
    return ", ".join(f"{k}={v}" for k, v in combo.items())


def _combo_file(out_dir, combo):
    name = "_".join(f"{k}-{v}" for k, v in combo.items()) or "as_given"
    return out_dir / ("".join(c if c.isalnum() or c in "-_." else "_" for c in name) + ".h5")


def compare_spec_hypotheses(out_dir, jobs, quick, spec_path) -> dict:
    """A spec's scene's categorical hypotheses (:func:`spec_hypotheses`), one sweep each of the
    spec into ``out_dir``, ranked by AIC; where the spec sweeps the offset, the best combination's
    continuous offset profile per trial. Computes only (:func:`write_spec_report` reports it);
    returns what ``run_hypotheses SPEC`` returns, with ``info`` for the report."""
    raw, base, user = read_spec(spec_path)
    scene = user.scene
    names, left_out = spec_hypotheses(raw, user)
    if not names:
        raise SpecError("hypotheses: the scene has no categorical hypothesis to compare that the spec does not "
                        "sweep (left out: " + (", ".join(left_out) or "none declared") + "); declare one with "
                        "choices in the scene file, e.g. [hypotheses.floor] default = \"sliding\", "
                        "choices = [\"sliding\", \"fixed\"]")
    combos = [dict(zip([n for n, _ in names], vals)) for vals in itertools.product(*(c for _, c in names))]
    if len(combos) > MAX_COMBINATIONS:
        raise SpecError(f"hypotheses: {' x '.join(str(len(c)) for _, c in names)} = {len(combos)} combinations of "
                        + ", ".join(f"{n} {list(c)}" for n, c in names)
                        + f", more than {MAX_COMBINATIONS} (one sweep each); keep some out of the comparison by "
                        "listing them in the spec's [grid] with one value, e.g. "
                        f"{names[0][0]} = [\"{names[0][1][0]}\"]")
    files, specs, skipped = {}, {}, {}
    for combo in counted(combos, "sweeps", "sweeps"):
        label = _combo_label(combo)
        sp = copy.deepcopy(raw)
        sp["name"] = f"hypotheses: {label} ({raw.get('name', 'spec')})"
        sp["hypotheses"] = dict(raw.get("hypotheses", {}), **combo)
        if quick:
            sp["refine"] = {"starts": 1, "maxfev": 60}
        try:
            spec = validate_spec(sp, base_dir=base)
        except SpecError as exc:                    # e.g. markers off the object for this combination
            skipped[label] = str(exc)
            continue
        path = _combo_file(out_dir, combo)
        if not is_complete(path, spec):             # a finished file of this spec is reused as it is
            run_sweep(spec, path, jobs=jobs, quiet=True)
        files[label], specs[label] = path, spec
    if len(files) < 2:
        raise SpecError("hypotheses: fewer than two combinations could run: "
                        + "; ".join(f"{k}: {v}" for k, v in skipped.items()))
    sigma, sig_rep, rep_note = scene_sigmas(user)
    trials = user["trials"]
    targets = [f"trial_{t}" for t in trials] + (["joint"] if len(trials) > 1 else [])
    def annotate(label, path, target, r):
        r.update(hyp={n: specs[label]["hypotheses"][n] for n, _ in names}, note=r["edges"])

    tables, tables_rep = rank_files(files, targets, sigma, sig_rep, annotate)
    main = "joint" if "joint" in tables else targets[0]
    best = tables[main][0]["label"]
    intervals, profiles = {}, {}
    offsets = user.axes().get("offset_mm", [])
    if len(offsets) > 1:
        path_best = files[best]
        maxfev = specs[best]["refine"]["maxfev"] or 200
        for trial in trials:
            summ = fit_summary(path_best, f"trial_{trial}")
            off, prof = offset_profile(path_best, trial)
            near = np.argsort(np.abs(off - off[int(np.argmin(prof))]), kind="stable")[:MAX_PROFILED_OFFSETS]
            sample = np.sort(off[near])
            sse = continuous_profile(path_best, trial, sample, maxfev=min(maxfev, 60) if quick else maxfev)
            sse_min = min(summ["sse"], sse.min())
            dof = summ["n"] - summ["k"]
            sig_fit = float(np.sqrt(sse_min / dof)) if dof > 0 else np.nan
            profiles[trial] = dict(offsets=sample, sse=sse, sse_min=sse_min, sigma_fit=sig_fit,
                                   n=summ["n"], k=summ["k"])
            iv = dict(read=offset_interval(sample, sse, sse_min, sigma))
            if np.isfinite(sig_fit) and sig_fit > 0:
                iv["fit"] = offset_interval(sample, sse, sse_min, sig_fit)
            if sig_rep is not None:
                iv["rep"] = offset_interval(sample, sse, sse_min, sig_rep)
            intervals[trial] = iv
    data_file = scene.scene.markers_file
    info = dict(spec_path=str(spec_path), scene=scene.name, title=scene.title, data_file=data_file,
                reading_step=scene.reading_step_mm, sigma=sigma, sigma_rep=sig_rep, rep_note=rep_note,
                names=names, left_out=left_out, skipped=skipped, model=user["model"], trials=trials,
                axes={k: len(v) for k, v in user.axes().items() if len(v) > 1},
                forms={label: sp["form"] for label, sp in specs.items()}, main=main, best=best,
                offsets_swept=len(offsets) > 1)
    return dict(tables=tables, tables_rep=tables_rep, sigma=sigma, sigma_rep=sig_rep, rep_note=rep_note,
                compared=[n for n, _ in names], left_out=left_out, skipped=skipped, best=best,
                best_hypotheses=tables[main][0]["hyp"], intervals=intervals, profiles=profiles,
                scene=scene.name, data_file=data_file, files={k: str(v) for k, v in files.items()},
                report=str(Path(out_dir) / "report.md"), info=info)


def write_spec_report(res, out_dir, quick=False) -> None:
    """:func:`compare_spec_hypotheses`' result as ``out_dir``/report.md and hypotheses.png."""
    out_dir = Path(out_dir)
    files = {k: Path(v) for k, v in res["files"].items()}
    _plot_spec(res["tables"], files, res["profiles"], res["info"], out_dir / "hypotheses.png")
    (out_dir / "report.md").write_text(_report_spec(res["tables"], res["tables_rep"], res["intervals"],
                                                    res["profiles"], res["info"], quick))


@styled
def _plot_spec(tables, files, profiles, info, png):
    """Top: AIC against the best combination per fit target; per trial, each combination's best
    grid error against the load offset and the best one's continuous profile."""
    trials = list(profiles)
    rows = 3 if trials else 1
    cols = max(len(trials), 1)
    fig = Figure(figsize=(max(6.0 * cols, 9.0) + 3.0, 3.9 * rows + 0.8), layout="constrained")
    FigureCanvasAgg(fig)
    gs = fig.add_gridspec(rows, cols)
    ax = fig.add_subplot(gs[0, :])
    labels = [r["label"] for r in tables[info["main"]]]
    w = 0.8 / len(tables)
    for i, (target, rs) in enumerate(tables.items()):
        by = {r["label"]: r for r in rs}
        a0 = min(r["AIC"] for r in rs)
        y = np.arange(len(labels)) + (i - (len(tables) - 1) / 2) * w
        d = [by[lab]["AIC"] - a0 for lab in labels]
        ax.barh(y, d, w, label=target.replace("_", " "), color=SERIES_COLOURS[i % len(SERIES_COLOURS)])
        for yy, dd in zip(y, d):          # a bar of length 0 is the best combination, not a missing one
            if dd == 0:
                ax.text(0.0, yy, " best", ha="left", va="center", color=SERIES_COLOURS[i % len(SERIES_COLOURS)])
    ax.set_yticks(range(len(labels)))
    ax.set_yticklabels(labels)
    ax.invert_yaxis()
    ax.set_xlabel(f"AIC - best AIC (sigma {info['sigma']:.3f} mm, the reading step)")
    ax.set_ylabel("hypotheses")
    ax.set_xscale("symlog", linthresh=10.0)
    ax.grid(alpha=0.3, axis="x")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, frameon=False, title="fit target")
    ax.set_title("AIC against the best combination (0: the best)")
    for k, trial in enumerate(trials):
        ax = fig.add_subplot(gs[1, k])
        for i, (label, path) in enumerate(files.items()):
            off, prof = offset_profile(path, trial)
            ax.plot(off, prof, **series_style(i), ms=4, label=label)
        ax.set_xlabel("load offset (mm)")
        ax.set_ylabel("best RMS on the grid (mm)")
        ax.set_title(f"trial {trial}: best grid error per hypothesis")
        ax.grid(alpha=0.3)
        if k == len(trials) - 1:
            ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, frameon=False)
        ax = fig.add_subplot(gs[2, k])
        pr = profiles[trial]
        curves = [(info["sigma"], f"reading-step sigma ({info['sigma']:.3f} mm)")]
        if np.isfinite(pr["sigma_fit"]):
            curves.append((pr["sigma_fit"], f"sigma from the residuals ({pr['sigma_fit']:.3f} mm)"))
        _profile_panel(ax, pr, curves, f"trial {trial}: profile likelihood of the offset", key=k == len(trials) - 1)
    set_titles(fig, "Which hypotheses explain the data?",
               f"scene {info['scene']}, data {info['data_file']}, {info['model']} model"
               + (f"; per trial: each combination's best grid error against the load offset, and the continuous "
                  f"profile of the best, {info['best']}" if trials else ""))
    save_figure(fig, png, dpi=110)


def _report_spec(tables, tables_rep, intervals, profiles, info, quick) -> str:
    sig, sig_rep = info["sigma"], info["sigma_rep"]
    L = [f"# Hypotheses compared: scene {info['scene']}, data {info['data_file']} ({info['model']} model)", "",
         f"Spec: `{info['spec_path']}`. Scene: {info['title']}. Data file: `{info['data_file']}` "
         f"(trials {', '.join(map(str, info['trials']))}).", "",
         "Compared: " + "; ".join(f"{n} {list(c)}" for n, c in info["names"])
         + f", every combination ({len(tables[info['main']])} run) one sweep of the spec's grid ("
         + ", ".join(f"{k} ({n})" for k, n in info["axes"].items()) + "), the same for each."
         + (" Left out: " + ", ".join(info["left_out"]) + "." if info["left_out"] else ""), ""]
    if info["skipped"]:
        L += ["Not run (the spec refuses them): " + "; ".join(f"{k}: {v}" for k, v in info["skipped"].items()), ""]
    if len(set(info["forms"].values())) > 1:
        L += ["Forms differ between the combinations (the engine's automatic choice): "
              + "; ".join(f"{k} {v}" for k, v in info["forms"].items()) + ".", ""]
    L += ["## Error model", "",
          f"Used: sigma = {sig:.3f} mm per displacement component, from the scene's {info['reading_step']:g} mm "
          "reading step (sqrt(2) step / sqrt(12)). Every combination sweeps the same parameters, so AIC "
          "differences are likelihood-ratio differences here.", ""]
    if sig_rep is not None:
        L += [f"Check: the trials as repeats of the same markers give sigma = {sig_rep:.2f} mm (an upper bound); "
              "column AIC* ranks under it, and a preference is called robust when it holds there too.", ""]
    else:
        L += [f"Trial-scatter check skipped: {info['rep_note']}.", ""]
    for target, rows in tables.items():
        head = ("| hypotheses | RMS (mm) | k | -2 log LR | AIC | AIC - best | BIC |"
                + (f" AIC* (sigma {sig_rep:.2f}) |" if sig_rep is not None else "") + " note |")
        L += [f"## {target.replace('_', ' ')}", "", head, "|" + "---|" * (head.count("|") - 1)]
        a0 = rows[0]["AIC"]
        best_rep = min(tables_rep[target].values(), key=lambda r: r["AIC"]) if sig_rep is not None else None
        for r in rows:
            rep = (f" {tables_rep[target][r['label']]['AIC'] - best_rep['AIC']:+.1f} |" if sig_rep is not None
                   else "")
            L.append(f"| {r['label']} | {r['rms']:.3f} | {r['k']} | {r['minus_2_log_LR']:.1f} | {r['AIC']:.1f} | "
                     f"{r['AIC'] - a0:+.1f} | {r['BIC']:.1f} |{rep} {r['note']} |")
        d = rows[1]["AIC"] - rows[0]["AIC"]
        pref = f"Preferred: **{rows[0]['label']}** (AIC {d:.1f} below the next"
        if best_rep is not None:
            pref += ("; the same under the trial scatter, robust)." if best_rep["label"] == rows[0]["label"]
                     else f"; under the trial scatter **{best_rep['label']}** instead: not robust).")
        else:
            pref += ")."
        L += ["", pref, ""]
    L += [f"## Offset of the load ({info['best']})", ""]
    if intervals:
        L += ["Continuous profile likelihood of the best combination: at each offset (the grid's, nearest its "
              "best) the other swept parameters are re-minimized, delta chi2 against the best fit, 68 % interval "
              "where delta chi2 <= 1 (cubic-spline interpolation between the profiled offsets).", "",
              "| trial | sigma from the residuals: best [68 %] mm | trial scatter sigma* | reading-step sigma "
              "(model taken as exact) |", "|---|---|---|---|"]

        def cell(v):
            if v is None:
                return "-"
            best, lo, hi, edge, several = v
            return (f"{best:+.2f} [{lo:+.2f}, {hi:+.2f}]" + (" (open: profile range's end)" if edge else "")
                    + (" (not one interval)" if several else ""))

        coarse = []
        for trial, iv in intervals.items():
            L.append(f"| {trial} | {cell(iv.get('fit'))} | {cell(iv.get('rep'))} | {cell(iv.get('read'))} |")
            pr = profiles[trial]
            step = float(np.min(np.diff(pr["offsets"]))) if len(pr["offsets"]) > 1 else np.inf
            v = iv.get("fit") or iv["read"]
            if v[2] - v[1] < step:
                coarse.append(f"trial {trial} (68 % width {v[2] - v[1]:.2f} mm, samples {step:.2f} mm apart)")
        if coarse:
            L += ["", "Under-resolved: " + "; ".join(coarse) + ": the interval rests on the spline between the "
                  "profiled offsets; sweep offset_mm finer around the best offset before quoting it."]
    else:
        L.append("The spec does not sweep the load offset (grid.offset_mm): no offset interval.")
    L += ["", "![hypotheses](hypotheses.png)", "", "## Verdict", "",
          _verdict_spec(tables, tables_rep, intervals, info), ""]
    if quick:
        L += ["(quick run: short refinements; not the figures to quote)", ""]
    return "\n".join(L)


def _verdict_spec(tables, tables_rep, intervals, info) -> str:
    rows = tables[info["main"]]
    best = rows[0]
    where = "Jointly" if info["main"] == "joint" else f"For {info['main'].replace('_', ' ')}"
    a0 = best["AIC"]
    d = rows[1]["AIC"] - a0
    support = ("essentially none for it" if d > 10 else "little" if d > 2 else "as much as for the best")
    txt = (f"{where}, **{best['label']}** explains the data best: RMS {best['rms']:.3f} mm, "
           f"{best['rms'] / info['sigma']:.1f} times the reading error; the next, {rows[1]['label']}, is "
           f"{d:.1f} higher in AIC (support: {support}; Burnham & Anderson: > 2 positive, > 10 strong "
           "evidence against). ")
    out = [r["label"] for r in rows[1:] if r["AIC"] - a0 > 10]
    close = [r["label"] for r in rows[1:] if r["AIC"] - a0 <= 2]
    if out:
        txt += "Ruled out (AIC more than 10 above the best): " + "; ".join(out) + ". "
    if close:
        txt += "Within 2 of the best (not distinguished by these data): " + "; ".join(close) + ". "
    if info["sigma_rep"] is not None:
        rep = tables_rep[info["main"]]
        a_rep = min(r["AIC"] for r in rep.values())
        close_rep = [r["label"] for r in rows if rep[r["label"]]["AIC"] - a_rep <= 2]
        txt += (f"Under the trial scatter ({info['sigma_rep']:.2f} mm) the hypotheses within 2 of the best AIC are: "
                + "; ".join(close_rep) + ". ")
    if intervals:
        txt += ("With the best combination the load sat at " + "; ".join(
            f"{(iv.get('fit') or iv['read'])[0]:+.2f} mm (68 %: {(iv.get('fit') or iv['read'])[1]:+.2f} to "
            f"{(iv.get('fit') or iv['read'])[2]:+.2f}) in trial {t}" for t, iv in intervals.items())
            + " (sigma from the residuals; + is +x of the object).")
    return txt
