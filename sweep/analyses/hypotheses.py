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
"""
from __future__ import annotations

import copy
import json
from pathlib import Path

import h5py
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from scipy.stats import chi2 as chi2_dist
from scipy.stats import f as f_dist

from .sensitivity import LOG_PARAMS
from .compare import SIGMA_MM, fit_summary, rank, trial_scatter_sigma
from sweep.engine.evaluate import STATUS_OK, evaluate_points
from sweep.engine.fitting import NOT_REFINED, grid_edges, target_columns
from sweep.engine.runner import run_sweep
from sweep.engine.spec import restore_spec, validate_spec
from sweep.engine.storage import is_complete, open_finished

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
    return {"scene": "ultrasonic", "model": "elastic", "trials": [1, 2], "top_k": 3, "grid": grid,
            "hypotheses": {"nx": MESH_CELLS[0], "ny": MESH_CELLS[1]},
            "refine": {"starts": 2 if quick else 3, "maxfev": 80 if quick else 400}}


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
    re-minimized continuously there (bounded Powell from the best grid point of the nearest
    grid offset; moduli in log). A grid profile minimizes only over grid values and is too
    coarse for an interval; this is the profile likelihood proper.
    """
    from scipy.optimize import minimize

    with open_finished(path, ValueError) as f:
        spec = restore_spec(json.loads(f.attrs["spec_json"]))
        rms = f[f"errors/trial_{trial}/rms_mm"][:]
    scene = spec.scene
    cols = target_columns(spec, scene, f"trial_{trial}")[trial]
    meas = scene.measured()
    axes = spec.axes()
    pts = spec.points()
    var = [n for n, v in axes.items() if len(v) > 1 and not isinstance(v[0], str)
           and n not in NOT_REFINED + ("offset_mm",)]
    lo = np.array([min(axes[n]) for n in var], dtype=float)
    hi = np.array([max(axes[n]) for n in var], dtype=float)
    logv = np.array([n in LOG_PARAMS for n in var])
    tlo, thi = np.where(logv, np.log(lo), lo), np.where(logv, np.log(hi), hi)
    grid_off = np.array(axes["offset_mm"])
    rms = np.where(np.isfinite(rms), rms, np.inf)
    out = np.empty(len(offsets))
    for k, o in enumerate(offsets):
        near = grid_off[np.argmin(np.abs(grid_off - o))]
        i0 = int(np.argmin(np.where(pts["offset_mm"] == near, rms, np.inf)))
        base = {n: pts[n][i0] for n in pts}

        def sse(x, o=o, base=base):
            v = tlo + np.clip(x, 0, 1) * (thi - tlo)
            v = np.where(logv, np.exp(v), v)
            q = {n: np.array([base[n]], dtype=object if isinstance(base[n], str) else float) for n in base}
            q.update({n: np.array([v[i]]) for i, n in enumerate(var)})
            q["offset_mm"] = np.array([float(o)])
            res = evaluate_points(spec.data, q)
            if res["status"][0] != STATUS_OK:
                return 1e6
            return float(np.nansum((res["disp_mm"][0] - meas)[:, cols, :] ** 2))   # NaN: no reading

        x0v = np.array([float(base[n]) for n in var])
        x0 = (np.where(logv, np.log(x0v), x0v) - tlo) / (thi - tlo)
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


def run_hypotheses(out_dir="results/hypotheses", jobs=2, quick=False) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {}
    for load, hyp, extra in LOADS:
        for pos, offsets in positions(quick):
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
    fig = Figure(figsize=(11, 7.6))
    FigureCanvasAgg(fig)
    for k, trial in enumerate((1, 2)):
        ax = fig.add_subplot(2, 2, k + 1)
        for load, _, _ in LOADS:
            off, prof = offset_profile(files[(load, "fitted offset")], trial)
            ax.plot(off, prof, "o-", label=load, ms=3)
        ax.axvline(0.0, color="k", lw=0.8, ls=":", label="centred")
        ax.axvline(-NODE_SPACING_MM, color="r", lw=0.8, ls="--", label="one node left (the paper's)")
        ax.set_xlabel("load offset (mm, + is +x of Table I)")
        ax.set_ylabel(f"best RMS on the grid, trial {trial} (mm)")
        ax.set_title(f"trial {trial}: best error over the grid's E, nu, marker height (and push depth)",
                     fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, loc="upper center", ncol=2, framealpha=0.9)
        ax = fig.add_subplot(2, 2, k + 3)
        pr = profiles[trial]
        ax.plot(pr["offsets"], (pr["sse"] - pr["sse_min"]) / pr["sigma_fit"] ** 2, "o-", ms=3,
                label=f"sigma from the residuals ({pr['sigma_fit']:.2f} mm)")
        ax.plot(pr["offsets"], (pr["sse"] - pr["sse_min"]) / sig_rep**2, "s--", ms=3,
                label=f"sigma of the trial scatter ({sig_rep:.2f} mm)")
        ax.axhline(1.0, color="k", lw=0.8, label="delta chi2 = 1 (68 %)")
        ax.set_ylim(0, 12)
        ax.set_xlabel("load offset (mm)")
        ax.set_ylabel("delta chi2 (profile)")
        ax.set_title(f"trial {trial}: continuous profile likelihood, {best_load}", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_dir / "error_vs_offset.png", dpi=110)
    report = _report(tables, tables_rep, offset_tests, intervals, sig_rep, quick)
    (out_dir / "report.md").write_text(report)
    _store(out_dir / "hypotheses.h5", tables, tables_rep, offset_tests, intervals, sig_rep, profiles)
    return dict(tables=tables, tables_rep=tables_rep, offset_tests=offset_tests, sigma_rep=sig_rep,
                intervals=intervals, profiles=profiles, best_load=best_load, report=str(out_dir / "report.md"))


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
