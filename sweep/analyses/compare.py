"""Compare finished sweeps (models, load or floor hypotheses) fitted to the same data: AIC/BIC.

Measurement-error model: the scene's reading step s sets sigma = sqrt(2) s / sqrt(12) per
displacement component (a difference of two readings each rounded to s). For the
ultrasonic scene: Table I is read at 0.5 mm steps, so each coordinate carries a
rounding error uniform on +-0.25 mm, sigma_read = 0.5 / sqrt(12) = 0.144 mm; a
displacement is a difference of two readings, sigma = sqrt(2) sigma_read = 0.204 mm.
This is the error model used: it is the one part of the scatter that is a measurement
error by construction. The trial-to-trial scatter gives a second estimate,
:func:`trial_scatter_sigma` (0.94 mm): the two trials repeat the experiment, but with
markers at other heights and the weight set down again, so their difference mixes in what
the model itself explains (and any model error); it is an upper bound, used by
``run_sweep.py hypotheses`` to check that a verdict survives it. With Gaussian errors of
sigma, a fit with
residual sum of squares SSE over n values has log-likelihood
-n/2 log(2 pi sigma^2) - SSE / (2 sigma^2); AIC = 2k - 2 logL, BIC = k log n - 2 logL,
k the number of parameters the fit adjusted (the size of its
:class:`~sweep.engine.objective.ParameterSpace`: swept continuous parameters, with one offset
per trial for the 'joint' target). A scene with measured forces ([forces]) adds their residuals,
each times sigma_marker / sigma_force (:mod:`sweep.engine.objective`): one Gaussian of sigma
for every value, the log-likelihood of markers and forces together.
"""
from __future__ import annotations

import json

import numpy as np

from sweep.engine.model import scene_model
from sweep.engine.objective import ParameterSpace, residual_vector
from sweep.engine.storage import open_finished

SIGMA_READ_MM = 0.5 / np.sqrt(12.0)
#: the ultrasonic scene's (Table I) sigma per displacement component; other scenes: :func:`reading_sigma`
SIGMA_MM = np.sqrt(2.0) * SIGMA_READ_MM


def reading_sigma(scene) -> float:
    """sigma (mm) per displacement component from a scene's reading step: sqrt(2) step / sqrt(12)."""
    return float(np.sqrt(2.0) * scene.reading_step_mm / np.sqrt(12.0))


def trial_scatter_sigma(scene=None, trials=None, markers=None) -> float:
    """Per-component sigma (mm) from a scene's trials as repeats of one experiment.

    With no argument: the two ultrasonic trials, sqrt(mean(d^2) / 2), d the difference of the
    same marker's displacement between trial 1 and trial 2. For any ``scene`` (a SceneModel),
    over ``trials`` and ``markers`` (default all of the scene's): the pooled scatter of the
    readings that two or more trials share (same marker number, same state), sqrt(sum of the
    squared deviations from their trial mean / sum of (trials - 1)); with two trials the same
    sqrt(mean(d^2) / 2). Raises ValueError, saying why, where no reading is shared by two trials.
    """
    from sweep.engine.model import shipped

    scene = shipped("ultrasonic") if scene is None else scene
    meas = scene.measured()                                     # (n_states, n_obs, 2)
    col = {lab: c for c, lab in enumerate(scene.labels())}
    trials = sorted(scene.trials if trials is None else trials)
    markers = sorted(scene.markers if markers is None else markers)
    if len(trials) < 2:
        raise ValueError(f"one trial ({trials[0] if trials else 'none'}): no repeat to take a scatter from")
    if len(trials) == 2:
        a, b = trials
        both = [m for m in markers if (a, m) in col and (b, m) in col]
        d = meas[:, [col[(a, m)] for m in both]] - meas[:, [col[(b, m)] for m in both]]
        if not np.isfinite(d).any():
            raise ValueError(f"trials {a} and {b} share no reading of the same marker number at the same state")
        return float(np.sqrt(np.nanmean(d**2) / 2.0))
    ss, dof = 0.0, 0
    for m in markers:
        cols = [col[(t, m)] for t in trials if (t, m) in col]
        if len(cols) < 2:
            continue
        x = meas[:, cols]                                       # (n_states, n_trials, 2)
        k = np.isfinite(x).sum(axis=1)
        mean = np.nansum(x, axis=1, keepdims=True) / np.maximum(k, 1)[:, None]
        dev = x - mean
        shared = k >= 2
        ss += float(np.nansum(np.where(shared[:, None], dev, np.nan) ** 2))
        dof += int((k - 1)[shared].sum())
    if dof == 0:
        raise ValueError(f"trials {trials} share no reading of the same marker number at the same state")
    return float(np.sqrt(ss / dof))


class CompareError(ValueError):
    """Files that cannot be compared."""


def fit_summary(path, target: str = "joint"):
    """(label, n values, k parameters, SSE mm^2, RMS mm) of a file's best refined fit for ``target``."""
    with open_finished(path, CompareError) as f:
        spec = json.loads(f.attrs["spec_json"])
        if target not in f["refined"]:
            raise CompareError(f"{path} has no target {target!r} (available: {list(f['refined'])})")
        g = f[f"refined/{target}"]
        if not np.isfinite(g["rms_mm"][:]).any():
            raise CompareError(f"{path} has no refined fit for {target!r} (its sweep was not refined: --no-refine, or a spec with [refine] starts = 0; rerun it with a refinement into a new file)")
        r = int(np.nanargmin(g["rms_mm"][:]))
        scene = scene_model(spec["scene_source"])
        # the fit's residual vector (readings missing from the data are not fitted); with measured
        # forces their residuals too, each times sigma_marker / sigma_force (one sigma for all)
        res = residual_vector(spec, scene, target, g["marker_error_mm"][r], g["force_N"][r] if "force_N" in g else None)
        axes = spec["grid_values"]
        # the fitted coordinates: the swept continuous parameters, one offset per trial for 'joint'
        k = ParameterSpace.of_grid(axes, target, spec["trials"]).size
        if (spec["model"] == "elastic" and spec["hypotheses"].get("load_model") == "node"
                and len(axes.get("E", [])) > 1):
            k -= 1        # a prescribed push with no force: E does not enter the displacements
        hyp = {kk: v for kk, v in spec["hypotheses"].items()
               if isinstance(v, str) and kk not in ("pattern",)}         # the categorical hypotheses
        label = f"{spec['model']} " + ", ".join(f"{kk}={v}" for kk, v in hyp.items())
        data = f.attrs.get("markers_digest", "") + f.attrs.get("forces_digest", "")
        weights = (float(f["forces"].attrs["sigma_N"]), float(f["forces"].attrs["weight_mm_per_N"])) \
            if "forces" in f else None
    sse = float(np.sum(res**2))
    return dict(file=str(path), label=label, n=int(res.size), k=int(k), sse=sse,
                rms=float(np.sqrt(sse / res.size)), sigma=reading_sigma(scene), data=data, weights=weights)


def compare(paths, target: str = "joint", sigma: float | None = None) -> list:
    """AIC, BIC and likelihood ratio of each file's best fit, best (lowest AIC) first.

    ``sigma`` (mm) is the measurement error per displacement component (default the
    scene's reading-step model, :func:`reading_sigma`). The files must fit the same data
    (equal marker-data digests).
    """
    rows = [fit_summary(p, target) for p in paths]
    if len({r["data"] for r in rows}) > 1:
        markers = len({r["data"][:64] for r in rows}) > 1
        raise CompareError(f"the files fit different {'marker' if markers else 'force'} data (their "
                           f"{'markers' if markers else 'forces'}_digest differ): "
                           + ", ".join(f"{r['file']} {r['data'][:12] if markers else r['data'][64:76]}" for r in rows))
    if len({r["weights"] for r in rows}) > 1:
        raise CompareError("the files weigh their measured forces by different reading errors ([forces] reading_step_N "
                           "or sd_N), so their misfits are not one likelihood: "
                           + ", ".join(f"{r['file']} sigma_force {r['weights'][0] if r['weights'] else 'none'} N"
                                       for r in rows))
    return rank(rows, rows[0]["sigma"] if sigma is None else sigma)


def rank_files(files: dict, targets, sigma: float, sigma_check: float | None = None, annotate=None):
    """Rank finished sweeps {label: path} per target by AIC.

    Returns (tables {target: ranked rows at ``sigma``}, tables_check {target: {label: row}} at
    ``sigma_check``, empty without it). Each row carries the fit summary, its label and
    ``edges`` (the best fit's grid-edge flags); ``annotate(label, path, target, row)`` may add more.
    """
    from sweep.engine.fitting import grid_edges

    tables, tables_check = {}, {}
    for target in targets:
        rows = []
        for label, path in files.items():
            r = fit_summary(path, target)
            r["label"] = label
            r["edges"] = "; ".join(f"{n} {side} edge" for n, side, _ in grid_edges(path, target))
            if annotate is not None:
                annotate(label, path, target, r)
            rows.append(r)
        tables[target] = rank([dict(r) for r in rows], sigma)
        if sigma_check is not None:
            tables_check[target] = {r["label"]: r for r in rank([dict(r) for r in rows], sigma_check)}
    return tables, tables_check


def rank(rows, sigma: float = SIGMA_MM) -> list:
    """Add logL, AIC, BIC, -2 log LR (Gaussian errors of ``sigma`` mm) to fit summaries; sort by AIC."""
    if len({r["n"] for r in rows}) != 1:
        raise CompareError("the files compare different numbers of marker values; use the same trials/markers")
    for r in rows:
        n = r["n"]
        r["logL"] = -0.5 * n * np.log(2 * np.pi * sigma**2) - r["sse"] / (2 * sigma**2)
        r["AIC"] = 2 * r["k"] - 2 * r["logL"]
        r["BIC"] = r["k"] * np.log(n) - 2 * r["logL"]
    for r in rows:
        r["sigma_used"] = float(sigma)
    top = max(r["logL"] for r in rows)
    for r in rows:
        r["minus_2_log_LR"] = 2 * (top - r["logL"])
    return sorted(rows, key=lambda r: r["AIC"])


def table(rows) -> str:
    sig = rows[0].get("sigma_used", SIGMA_MM)
    lines = [f"measurement error sigma = {sig:.3f} mm per displacement component (from the scene's reading step)",
             f"{'hypothesis':<46} {'n':>3} {'k':>2} {'RMS mm':>7} {'-2logLR':>8} {'AIC':>8} {'BIC':>8}"]
    for r in rows:
        lines.append(f"{r['label'][:46]:<46} {r['n']:>3} {r['k']:>2} {r['rms']:7.3f} {r['minus_2_log_LR']:8.1f} "
                     f"{r['AIC']:8.1f} {r['BIC']:8.1f}")
    d = rows[1]["AIC"] - rows[0]["AIC"] if len(rows) > 1 else np.inf
    lines.append(f"preferred: {rows[0]['label']} (AIC lower by {d:.1f} than the next; > 2 is positive, "
                 "> 10 strong support)")
    return "\n".join(lines)


def read_spec(path):
    """A user's spec file for a study of its scene: (raw table, its folder, the validated spec).

    The raw table is what the studies vary (model, grid, hypotheses); the folder is where a
    scene file the spec names is looked for; the spec is validated once as it stands, so that
    a bad spec is refused (:class:`sweep.engine.spec.SpecError`, naming the field) before any work.
    """
    import tomllib
    from pathlib import Path

    from sweep.engine.spec import load_spec_file

    path = Path(path)
    spec = load_spec_file(path)                        # SpecError for a missing or malformed file
    text = path.read_text()
    raw = tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
    return raw, path.parent, spec


def scene_sigmas(spec):
    """(reading sigma, trial-scatter sigma or None, why the scatter is not available or '') of a spec."""
    scene = spec.scene
    try:
        rep = trial_scatter_sigma(scene, spec["trials"], spec["markers"])
        why = ""
    except ValueError as exc:
        rep, why = None, str(exc)
    return reading_sigma(scene), rep, why
