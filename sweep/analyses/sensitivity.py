"""Sensitivity of a finished sweep's scene: global (Sobol, Morris via SALib) and local (Jacobian SVD).

``python run_sweep.py analyze RESULTS.h5`` reads a sweep result, takes its swept
continuous parameters and their grid ranges as the input space (moduli and viscosities
in log10), runs SALib's own sample designs through the same batched engine, and writes
a Markdown report with heat maps of the indices plus the numbers (a separate ``*_analysis.h5``: the
result file's structure is fixed at creation, see sweep.storage).

Outputs analysed: each compared marker's x and y displacement of the first trial (mm)
and the fit error (RMS over both trials with one offset, or the trial's own, mm).
The local part differentiates the same outputs at the best refined fit by central
differences in the scaled parameters, checks the step (h against h/2), and reports the
singular values and the parameter combinations they belong to.
"""
from __future__ import annotations

import contextlib
import json
from pathlib import Path

import h5py
import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sweep.engine.evaluate import STATUS_OK, rms_max
from sweep.engine.objective import (LOG_PARAMETERS, ParameterSpace, central_jacobian, evaluate,
                                    target_columns)
from sweep.engine.progress import bar as progress_bar
from sweep.engine.spec import SpecError, restore_spec
from sweep.engine.storage import open_finished, read_guard
from sweep.plots import FLAG, save_figure, set_titles, styled, write_guard

#: an output whose spread over a sample is at most this fraction of the sample's largest value
#: (any output) has no variance to apportion: zero by symmetry (a centred marker's x), its
#: indices are round-off over round-off (Sobol gave nu 0.64 +/- 1.17 where Morris gave 1e-13)
NO_VARIANCE_REL = 1e-9


def no_variance(Y) -> np.ndarray:
    """(n_out,) bool: the outputs of the sample ``Y`` (n, n_out) with no variance (:data:`NO_VARIANCE_REL`)."""
    Y = np.asarray(Y, dtype=np.float64)
    scale = float(np.abs(Y).max()) if Y.size else 0.0
    return np.ptp(Y, axis=0) <= NO_VARIANCE_REL * scale

LOG_PARAMS = LOG_PARAMETERS


class AnalysisError(ValueError):
    """A file that cannot be analysed (not a sweep result, unfinished, too few points)."""


# --------------------------------------------------------------------------- SALib pipeline
def sobol_indices(model, problem: dict, n_base: int, seed: int = 0) -> dict:
    """First and total Sobol indices with confidence intervals of every output of ``model``.

    Parameters
    ----------
    model : callable X (n, D) -> Y (n, n_out)
    problem : SALib problem dict (num_vars, names, bounds)
    n_base : Saltelli base sample size (a power of 2); model runs = n_base (D + 2)

    Returns {'S1', 'S1_conf', 'ST', 'ST_conf'}: arrays (n_out, D), NaN for an output with no
    variance (:func:`no_variance`, also returned as 'no_variance' (n_out,) bool), and 'n_runs'.
    """
    from SALib.analyze import sobol as sobol_analyze
    from SALib.sample import sobol as sobol_sample

    X = sobol_sample.sample(problem, n_base, calc_second_order=False, seed=seed)
    Y = np.atleast_2d(np.asarray(model(X), dtype=np.float64).T).T
    if not np.all(np.isfinite(Y)):
        raise AnalysisError(f"{int(np.sum(~np.isfinite(Y).all(axis=1)))} of {len(Y)} Sobol runs failed "
                            "(unstable or rejected points): narrow the parameter ranges")
    out = {k: np.empty((Y.shape[1], problem["num_vars"])) for k in ("S1", "S1_conf", "ST", "ST_conf")}
    flat = no_variance(Y)
    for j in range(Y.shape[1]):
        if flat[j]:                       # no variance to apportion: no index, not a zero one
            for k in out:
                out[k][j] = np.nan
            continue
        S = sobol_analyze.analyze(problem, Y[:, j], calc_second_order=False, seed=seed)
        for k in out:
            out[k][j] = S[k]
    out["no_variance"] = flat
    out["n_runs"] = len(X)
    return out


def morris_screening(model, problem: dict, n_trajectories: int, seed: int = 0) -> dict:
    """Morris elementary effects: mu_star, mu_star_conf, sigma, arrays (n_out, D), and
    'no_variance' (n_out,) bool (:func:`no_variance`: their effects are round-off)."""
    from SALib.analyze import morris as morris_analyze
    from SALib.sample import morris as morris_sample

    X = morris_sample.sample(problem, n_trajectories, seed=seed)
    Y = np.atleast_2d(np.asarray(model(X), dtype=np.float64).T).T
    if not np.all(np.isfinite(Y)):
        raise AnalysisError("some Morris runs failed (unstable or rejected points)")
    out = {k: np.empty((Y.shape[1], problem["num_vars"])) for k in ("mu_star", "mu_star_conf", "sigma")}
    for j in range(Y.shape[1]):
        S = morris_analyze.analyze(problem, X, Y[:, j], seed=seed)
        for k in out:
            out[k][j] = S[k]
    out["no_variance"] = no_variance(Y)
    out["n_runs"] = len(X)
    return out


# --------------------------------------------------------------------------- engine as a model
class SweepFunction:
    """The sweep's scene as a function of the coordinates of a
    :class:`~sweep.engine.objective.ParameterSpace` (scale 'log10': log10 for moduli and
    viscosities, natural otherwise; what it holds, categorical and per-trial offsets included,
    held at its values).

    ``__call__`` gives the outputs shown by Sobol and Morris: each compared marker's x and
    y displacement (mm) of the first compared trial at the last compared state, its measured
    force records' forces (N) at their largest and last readings, and the fit error RMS (mm; with
    forces the combined misfit). :meth:`residuals` gives the whole residual vector the fit target
    compares (:func:`sweep.engine.objective.residuals`): the one whose Jacobian says what the
    data identify.
    """

    def __init__(self, spec, space):
        self.spec, self.space, self.target = spec, space, space.target
        self.names = [n for n in space.names]
        self.bounds = [[float(lo), float(hi)] for lo, hi in zip(*space.scaled_bounds())]
        scene = spec.scene
        self.labels = scene.labels()
        t0 = spec["trials"][0]
        self.cols = [c for c, (t, m) in enumerate(self.labels) if t == t0 and m in spec["markers"]]
        last = scene.state_names[-1]
        # measured forces ([forces]): each of the first trial's records at its largest reading and at
        # its last (a push's force shows its dashpots, a hold's its relaxation)
        self.force_at = []
        if scene.forces is not None:
            meas = scene.measured_force()
            times = scene.force_times()
            for j, (t, ld) in enumerate(scene.force_series()):
                if t != t0:
                    continue
                have = np.flatnonzero(np.isfinite(meas[:, j]))
                for i in dict.fromkeys([int(have[np.argmax(np.abs(meas[have, j]))]), int(have[-1])]):
                    self.force_at.append((i, j, f"trial {t0} force of {ld} at t = {times[i]:g} s (N)"))
        self.output_names = ([f"trial {t0} marker {self.labels[c][1]} {ax} at {last} (mm)"
                              for c in self.cols for ax in "xy"] + [name for _, _, name in self.force_at]
                             + [f"fit error RMS, {space.target} (mm)"])

    #: the progress bar the evaluations count into (:meth:`shown`), or None
    bar = None

    @contextlib.contextmanager
    def shown(self, phase: str, total: int, quiet: bool = False):
        """Count this function's evaluations into one phase's progress bar while in the block."""
        with progress_bar(phase, total, "runs", quiet) as b:
            self.bar = b
            try:
                yield b
            finally:
                self.bar = None

    def _run(self, X, chunk, fill):
        X = np.atleast_2d(X)
        out = None
        for a in range(0, len(X), chunk):
            ev = evaluate(self.space, self.spec, X[a:a + chunk])
            Y = fill(ev)
            Y[~ev.ok] = np.nan
            out = Y if out is None else np.vstack([out, Y])
            if self.bar is not None:
                self.bar.update(len(Y))
        return out

    def __call__(self, X, chunk=256):
        def fill(ev):
            d = ev.displacement[:, -1]                              # last state (n, n_markers, 2)
            with np.errstate(invalid="ignore"):
                rms = rms_max(ev.residuals, axis=1)[0]
            forces = [ev.force[:, i, j] for i, j, _ in self.force_at]
            return np.column_stack([d[:, self.cols, :].reshape(len(d), -1)] + forces + [rms])
        return self._run(X, chunk, fill)

    def residuals(self, X, chunk=256):
        """(n, n_values) simulated minus measured (mm) over the target's compared readings."""
        return self._run(X, chunk, lambda ev: ev.residuals.copy())


def local_jacobian(model, x0, rel_step=1e-3):
    """dY/dx at x0 by central differences in the scaled inputs, with a step check
    (:func:`sweep.engine.objective.central_jacobian`, h = rel_step x each input's range).

    Returns (J (n_out, D), step_agreement): the Jacobian with step h/2 and the largest relative
    difference between the Jacobians with steps h and h/2, small when the step is in the range
    where truncation and round-off are both negligible.
    """
    span = np.array([b[1] - b[0] for b in model.bounds])
    return central_jacobian(model, x0, rel_step * span, check=True)


# --------------------------------------------------------------------------- confidence regions
def profile_grid(path, spec, target_errors="joint_same_offset"):
    """Delta chi-square profiles over pairs of swept parameters, from the stored grid.

    chi2 = SSE / sigma^2 with sigma the reading-step error (sweep.compare); for each pair
    the other axes are minimized out. Returns {(a, b): (values_a, values_b, dchi2 (na, nb))}.
    """
    from .compare import reading_sigma

    axes = spec.axes()
    names = list(axes)
    shape = [len(v) for v in axes.values()]
    scene = spec.scene
    sigma = reading_sigma(scene)
    cols = [c for cs in target_columns(spec, scene, target_errors).values() for c in cs]
    n_val = int(np.isfinite(scene.measured()[:, cols]).sum())     # the values the RMS is over
    with h5py.File(path, "r") as f:
        rms = f[f"errors/{target_errors}/rms_mm"][:]
    chi2 = np.where(np.isfinite(rms), n_val * rms**2 / sigma**2, np.inf).reshape(shape)
    swept = [i for i, n in enumerate(names) if shape[i] > 1 and not isinstance(axes[n][0], str)]
    out = {}
    for ia in range(len(swept)):
        for ib in range(ia + 1, len(swept)):
            a, b = swept[ia], swept[ib]
            other = tuple(i for i in range(len(shape)) if i not in (a, b))
            prof = chi2.min(axis=other) if other else chi2
            if a > b:
                prof = prof.T
            out[(names[a], names[b])] = (np.array(axes[names[a]]), np.array(axes[names[b]]), prof - prof.min())
    return out


def covariance_from_jacobian(J, sigma):
    """Gauss-Newton covariance sigma^2 (J^T J)^+ of the scaled parameters, and its rank."""
    JtJ = J.T @ J
    w, V = np.linalg.eigh(JtJ)
    keep = w > 1e-10 * w.max()
    inv = (V[:, keep] / w[keep]) @ V[:, keep].T
    return sigma**2 * inv, int(keep.sum())


def identified_parameters(Vt, s, rel=1e-5):
    """Per parameter: True if its axis lies in the span of the determined right singular vectors
    (singular value above ``rel`` x the largest, the same cut as :func:`covariance_from_jacobian`'s
    1e-10 on J^T J), i.e. the data fix it on its own (how precisely: the standard error)."""
    good = s > rel * s[0]
    return np.sum(Vt[good] ** 2, axis=0) > 1 - 1e-6


def parameter_label(name, scene=None) -> str:
    """Axis label of a swept parameter with its unit: the engine's materials and offset, else the
    scene's hypothesis unit (none for a dimensionless one, e.g. nu)."""
    from sweep.engine.spec import PARAM_UNITS

    unit = PARAM_UNITS.get(name)
    if unit is None and scene is not None:
        try:
            unit = scene.hypothesis(name).unit
        except KeyError:
            unit = None
    if name == "offset_mm":
        return "load offset (mm)"
    if name == "nu":
        return "nu (Poisson's ratio)"
    return f"{name} ({unit})" if unit else (name if unit == "" else f"{name} (unit unknown)")


def _log_ticks(axis, lo, hi):
    """Readable ticks of a log axis over [lo, hi]: 1-2-5 within two decades (more under one), decades beyond,
    written short (5e3, 1e4), no minor-tick labels (they overlap the major ones)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    decades = np.log10(hi / lo) if lo > 0 and hi > lo else 1.0
    subs = (1.0, 2.0, 3.0, 5.0, 7.0) if decades < 1.0 else (1.0, 2.0, 5.0) if decades <= 2.0 else (1.0,)
    axis.set_major_locator(LogLocator(base=10.0, subs=subs, numticks=12))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.0e}".replace("e+0", "e").replace("e-0", "e-")))
    axis.set_minor_formatter(NullFormatter())


def flat_parameters(values, dchi2, level=2.30) -> bool:
    """Is a parameter not identified over its grid: every grid value of it within the 68 %
    region (delta chi2 <= ``level``) of the profile over the other (``dchi2`` (n_values, ...))."""
    d = np.asarray(dchi2, dtype=np.float64)
    prof = np.min(d.reshape(d.shape[0], -1), axis=1)
    return bool(np.all(prof <= level)) and len(values) > 1


@styled
def profiles_figure(prof, scene=None, max_pairs=6) -> Figure | None:
    """Delta chi-square maps over pairs of swept parameters (at most ``max_pairs``), three a row;
    a parameter the profile leaves flat over its grid (:func:`flat_parameters`) is named in the
    panel as not identified; the best grid point a large white-edged star."""
    pairs = list(prof)[:max_pairs]
    if not pairs:
        return None
    ncol = min(len(pairs), 3)
    nrow = -(-len(pairs) // ncol)
    fig = Figure(figsize=(4.8 * ncol, 3.9 * nrow + 0.9), layout="constrained")
    FigureCanvasAgg(fig)
    for k, (a, b) in enumerate(pairs):
        va, vb, d = prof[(a, b)]
        ax = fig.add_subplot(nrow, ncol, k + 1)
        A, B = np.meshgrid(va, vb, indexing="ij")
        cs = ax.contourf(A, B, np.minimum(d, 100.0), levels=np.linspace(0.0, 100.0, 21), cmap="viridis_r")
        if np.ptp(d[np.isfinite(d)]) > 0:
            ax.contour(A, B, d, levels=[2.30, 6.18], colors=["w", FLAG], linewidths=1.6)
        i_best = np.unravel_index(np.argmin(np.where(np.isfinite(d), d, np.inf)), d.shape)
        ax.plot(va[i_best[0]], vb[i_best[1]], marker="*", color="k", mec="w", mew=1.2, ms=16, ls="none",
                clip_on=False, zorder=5, label="best grid point")
        for name, vals, axis, scale in ((a, va, ax.xaxis, ax.set_xscale), (b, vb, ax.yaxis, ax.set_yscale)):
            if name in LOG_PARAMS and np.min(vals) > 0:
                scale("log")
                _log_ticks(axis, float(np.min(vals)), float(np.max(vals)))
        flat = [n for n, vals, dd in ((a, va, d), (b, vb, d.T)) if flat_parameters(vals, dd)]
        if flat:        # a uniform colour is not a good fit everywhere: the grid does not pin it
            ax.text(0.5, 0.5, "flat: " + " and ".join(flat) + "\nnot identified\n(all its grid within 68 %)",
                    transform=ax.transAxes, ha="center", va="center", color="k",
                    bbox=dict(boxstyle="round", fc="w", ec=FLAG, lw=1.5, alpha=0.9))
        ax.set_xlabel(parameter_label(a, scene))
        ax.set_ylabel(parameter_label(b, scene))
        ax.set_title(f"{b} against {a}")
        cb = fig.colorbar(cs, ax=ax, ticks=[0, 25, 50, 75, 100])
        cb.set_label("delta chi2 (capped at 100)")
    set_titles(fig, "Grid profile likelihood over parameter pairs",
               "other axes minimized out; contours delta chi2 2.30 (white, 68 %) and 6.18 (purple, 95 %); "
               "star: the best grid point; flat: not identified over the grid")
    return fig


def _plot_profiles(prof, png, scene=None):
    fig = profiles_figure(prof, scene)
    if fig is not None:
        save_figure(fig, png, dpi=110)


def _tick(name) -> str:
    """A parameter's tick label: a long name broken at the underscore nearest its middle, log10 noted."""
    log = "\n(log10)" if name in LOG_PARAMS else ""
    cuts = [i for i, c in enumerate(name) if c == "_"]
    if len(name) > 9 and cuts:
        k = min(cuts, key=lambda i: abs(i - len(name) / 2))
        name = name[:k + 1] + "\n" + name[k + 1:]
    return name + log


def _heatmap(ax, values, names, outputs, vmax, cmap, fmt, show_y=True, flat=None):
    """An outputs x parameters map of ``values`` with each value written in its cell (``fmt``);
    the rows ``flat`` (n_out,) bool (outputs with no variance) grey and hatched, written so, not
    coloured: an index of round-off is no sensitivity."""
    from matplotlib.patches import Rectangle

    values = np.asarray(values, dtype=np.float64)
    flat = np.zeros(len(values), bool) if flat is None else np.asarray(flat, bool)
    shown = np.where(flat[:, None], np.nan, values)
    cm = matplotlib.colormaps[cmap].with_extremes(bad="0.92")
    im = ax.imshow(shown, aspect="auto", cmap=cm, vmin=0.0, vmax=vmax, interpolation="nearest")
    for (i, j), v in np.ndenumerate(values):
        if flat[i]:
            continue
        text = format(v, fmt)
        ax.text(j, i, text[1:] if text.startswith("-") and float(text) == 0 else text, ha="center", va="center",
                color="w" if np.clip(v, 0, vmax) > 0.55 * vmax else "k")
    for i in np.flatnonzero(flat):
        ax.add_patch(Rectangle((-0.5, i - 0.5), len(names), 1.0, fill=False, hatch="//", ec="0.6", lw=0))
        ax.text((len(names) - 1) / 2, i, "no variance: zero or constant over the sample", ha="center",
                va="center", color="k", bbox=dict(fc="w", ec="none", pad=1.0))
    ax.set_xticks(np.arange(len(names)), [_tick(n) for n in names])
    if show_y:
        ax.set_yticks(np.arange(len(outputs)), outputs)
        for lab, f in zip(ax.get_yticklabels(), flat):
            if f:
                lab.set_color("0.45")
        ax.set_ylabel("output")
    else:                                       # the y axis is shared: keep its labels, hide them here
        ax.tick_params(labelleft=False)
    ax.tick_params(length=0)
    ax.set_xlabel("parameter (sampled over its grid range)")
    return im


@styled
def sobol_figure(sob, names, outputs) -> Figure:
    """Total and first-order Sobol indices as two outputs x parameters heat maps."""
    n_out = len(outputs)
    fig = Figure(figsize=(4.2 + 2 * (0.85 * len(names) + 1.2), 0.4 * n_out + 2.6), layout="constrained")
    FigureCanvasAgg(fig)
    axs = fig.subplots(1, 2, sharey=True)
    flat = sob.get("no_variance")
    for ax, key, what in ((axs[0], "ST", "total-order index ST"), (axs[1], "S1", "first-order index S1")):
        im = _heatmap(ax, sob[key], names, outputs, 1.0, "Blues", ".2f", show_y=ax is axs[0], flat=flat)
        ax.set_title(f"{what}")
        cb = fig.colorbar(im, ax=ax, shrink=0.9)
        cb.set_label(f"{key}: share of the output's variance")
    what = "marker displacements, forces" if any("force of" in o for o in outputs) else "marker displacements"
    set_titles(fig, "Sobol sensitivity of each output",
               f"the {what} and the fit error, {sob['n_runs']} runs; parameters not analysed held at the best "
               "fit; 95 % confidence intervals in report.md")
    return fig


@styled
def morris_figure(mor, names, outputs) -> Figure:
    """Morris mu* as an outputs x parameters heat map (each output in its own unit: mm, or N for a
    measured force)."""
    n_out = len(outputs)
    mu = np.asarray(mor["mu_star"], dtype=np.float64)
    fig = Figure(figsize=(4.4 + 0.85 * len(names) + 2.0, 0.4 * n_out + 2.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    flat = mor.get("no_variance")
    live = mu if flat is None else mu[~np.asarray(flat, bool)]
    vmax = float(np.nanmax(live)) if np.isfinite(live).any() and np.nanmax(live) > 0 else 1.0
    im = _heatmap(ax, mu, names, outputs, vmax, "Oranges", ".2g", flat=flat)
    ax.set_title("mu*: mean |elementary effect|")
    cb = fig.colorbar(im, ax=ax, shrink=0.9)
    cb.set_label("mu* (mm or N, per full range\nof the parameter)")
    set_titles(fig, "Morris screening of each output",
               f"{mor['n_runs']} runs; parameters not analysed held at the best fit")
    return fig


# --------------------------------------------------------------------------- the command
def analyze(path, out_dir=None, n_base=256, n_trajectories=20, seed=0, target=None, quiet=True) -> dict:
    """Sensitivity around a target's best refined fit (default: 'joint', as ``verdict``, or the
    file's only target), written to ``out_dir`` (default ``<file>_analysis/``): report.md,
    sobol.png, morris.png, profiles.png, analysis.h5. For 'joint' each trial keeps its own fitted
    load offset, held fixed. Returns the report's numbers (:func:`sensitivity`'s ``rep``)."""
    path = Path(path)
    res = sensitivity(path, n_base, n_trajectories, seed, target, quiet=quiet)
    out_dir = Path(out_dir) if out_dir else path.with_name(path.stem + "_analysis")
    with write_guard(out_dir, AnalysisError):
        out_dir.mkdir(parents=True, exist_ok=True)
    with write_guard(out_dir, AnalysisError):         # a full disk: one line, not a traceback
        if res["profiles"]:
            _plot_profiles(res["profiles"], out_dir / "profiles.png", res["scene"])
        _write(out_dir, res)
    return res["rep"]


def sensitivity(path, n_base=256, n_trajectories=20, seed=0, target=None, quiet=True) -> dict:
    """The numbers of :func:`analyze`, computed and not written: {rep (the report's numbers, JSON
    ready), sobol, morris (SALib's indices), J (outputs x parameters), s, Vt (the SVD of the
    residual Jacobian), names, outputs, profiles (:func:`profile_grid`), scene}."""
    path = Path(path)
    # a part that cannot be read (missing, garbled): one AnalysisError naming it, nothing written
    with open_finished(path, AnalysisError) as f, \
            read_guard(path, AnalysisError, "its refined fits, statuses or stored spec"):
        raw = json.loads(f.attrs["spec_json"])
        n_ok = int(np.sum(f["points/status"][:] == STATUS_OK))
        targets = list(f["refined"])
        best, offsets = {}, {}
        for tg in targets:
            g = f[f"refined/{tg}"]
            if np.isfinite(g["rms_mm"][:]).any():
                r = int(np.nanargmin(g["rms_mm"][:]))
                best[tg] = {n: (g[n][r].decode() if isinstance(g[n][r], bytes) else
                                (np.atleast_1d(g[n][r])[0].item()))
                            for n in raw["grid_values"]}
                offsets[tg] = np.atleast_1d(g["offset_mm"][r]).tolist()
    if target is None:
        target = "joint" if "joint" in best else next(iter(best), None)
    elif target not in targets:
        raise AnalysisError(f"{path} has no target {target!r} (available: {targets})")
    if target is None or target not in best:
        raise AnalysisError(f"{path} has no refined fit to analyse around (its sweep was not refined: --no-refine, or a spec with [refine] starts = 0; rerun it with a refinement into a new file)")
    try:
        spec = restore_spec(raw)
    except SpecError as exc:
        raise AnalysisError(f"{path}: its stored spec is not valid for this engine ({exc}); rerun its "
                            "sweep into a new file") from None
    axes = spec.axes()
    base = dict(best[target])
    # 'joint': one offset per trial, held at its fit (a nuisance of each placement)
    start = dict(base, offset_mm=offsets[target]) if target == "joint" else base
    space = ParameterSpace.of_grid(axes, target, spec["trials"], start, scale="log10", hold_offsets=True)
    names = list(space.names)
    trial_offsets = dict(zip(space.offset_trials, space.base["offset_mm"])) if space.offset_trials else {}
    if n_ok < 10 or not names:
        raise AnalysisError(f"{path}: {n_ok} ok points and {len(names)} swept continuous parameters; "
                            "an analysis needs >= 10 ok points and >= 1 swept parameter")
    model = SweepFunction(spec, space)
    bounds = model.bounds
    problem = dict(num_vars=len(names), names=names, bounds=bounds)
    D = len(names)
    with model.shown("Sobol", n_base * (D + 2), quiet):
        sob = sobol_indices(model, problem, n_base, seed)
    with model.shown("Morris", n_trajectories * (D + 1), quiet):
        mor = morris_screening(model, problem, n_trajectories, seed)
    lo, hi = space.scaled_bounds()
    x0 = np.clip(space.scaled(base), lo, hi)
    with model.shown("Jacobians", 8 * D, quiet) as b:
        J, agree = local_jacobian(model, x0)
        # what the data identify: the Jacobian of every compared reading (all trials and frames)
        Jr, agree_r = central_jacobian(model.residuals, x0, 1e-3 * space.span(), check=True)
        b.total = max(b.total, b.n)
    U, s, Vt = np.linalg.svd(Jr, full_matrices=False)
    from .compare import reading_sigma

    sigma = reading_sigma(spec.scene)
    cov, rank = covariance_from_jacobian(Jr, sigma)
    # grid profile likelihoods over the stored per-point errors of the nearest stored target
    prof_target = "joint_same_offset" if target in ("joint", "joint_same_offset") else target
    with read_guard(path, AnalysisError, f"its per-point errors (/errors/{prof_target})"):
        prof = profile_grid(path, spec, prof_target) if len(spec["trials"]) > 1 or \
            prof_target.startswith("trial_") else {}
    held = [n for n, v in axes.items() if n not in names and n in base]
    rep = dict(source=str(path), target=target, parameters=names, bounds=bounds, base=base, held=held,
               trial_offsets=trial_offsets, profile_target=prof_target,
               outputs=model.output_names, sobol={k: v.tolist() if isinstance(v, np.ndarray) else v
                                                  for k, v in sob.items()},
               morris={k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in mor.items()},
               jacobian=J.tolist(), jacobian_step_agreement=max(agree, agree_r), singular_values=s.tolist(),
               n_residuals=int(Jr.shape[0]), sigma_mm=sigma, n_states=len(spec.scene.state_names),
               singular_vectors=Vt.tolist(), covariance=cov.tolist(), jacobian_rank=rank,
               standard_errors=np.sqrt(np.clip(np.diag(cov), 0, None)).tolist())
    return dict(rep=rep, sobol=sob, morris=mor, J=J, s=s, Vt=Vt, names=names, outputs=model.output_names,
                profiles=prof, scene=spec.scene)


def _write(out_dir, res):
    """:func:`sensitivity`'s result as sobol.png, morris.png, analysis.h5 and report.md."""
    rep, sob, mor, J, s, Vt = (res[k] for k in ("rep", "sobol", "morris", "J", "s", "Vt"))
    names, outputs = res["names"], res["outputs"]
    save_figure(sobol_figure(sob, names, outputs), out_dir / "sobol.png", dpi=110)
    save_figure(morris_figure(mor, names, outputs), out_dir / "morris.png", dpi=110)
    with h5py.File(out_dir / "analysis.h5", "w") as f:
        f.attrs["report_json"] = json.dumps(rep)
        for k in ("S1", "S1_conf", "ST", "ST_conf"):
            f[f"sobol/{k}"] = sob[k]
        for k in ("mu_star", "mu_star_conf", "sigma"):
            f[f"morris/{k}"] = mor[k]
        f["local/jacobian"] = J
        f["local/singular_values"] = s
        f["local/singular_vectors"] = Vt
        f.attrs["parameters"] = json.dumps(names)
        f.attrs["outputs"] = json.dumps(outputs)
    lines = [f"# Sensitivity of {rep['source']}", "",
             f"Input space: the sweep's swept continuous parameters over their grid ranges "
             f"(log10 for moduli and viscosities): {', '.join(names)}; around the best refined fit of "
             f"target `{rep['target']}`"
             + (f", the other swept parameters ({', '.join(rep['held'])}) held at its values" if rep["held"] else "")
             + (". Each trial keeps its own fitted load offset (" + ", ".join(
                 f"trial {t}: {o:.3g} mm" for t, o in rep["trial_offsets"].items()) + ")" if rep["trial_offsets"] else "")
             + ".", "",
             f"## Global (SALib, {sob['n_runs']} Sobol runs, {mor['n_runs']} Morris runs)", "",
             "Total-order Sobol index ST (95 % confidence) per output:", "",
             "| output | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    flat = sob.get("no_variance", np.zeros(len(outputs), bool))
    for j, o in enumerate(outputs):
        lines.append(f"| {o} | " + (" | ".join(["no variance"] * len(names)) if flat[j] else " | ".join(
            f"{sob['ST'][j, i]:.2f} +/- {sob['ST_conf'][j, i]:.2f}" for i in range(len(names)))) + " |")
    lines += ["", "![Sobol](sobol.png)", "", "![Morris](morris.png)", "",
              "## Local, at the best fit", "",
              f"Central differences in the scaled inputs; steps h and h/2 agree to {rep['jacobian_step_agreement']:.1e} "
              "(relative).", "",
              f"Singular values of the Jacobian of the {rep['n_residuals']} compared readings (target "
              f"`{rep['target']}`, every compared trial, marker and frame: {rep['n_states']} frame(s)), in mm "
              "per scaled unit, and their parameter combinations (rows of V^T):", ""]
    for k, sv in enumerate(s):
        comb = ", ".join(f"{Vt[k, i]:+.2f} {names[i]}" for i in range(len(names)))
        lines.append(f"- sigma_{k + 1} = {sv:.3g}: {comb}")
    ratio = s[0] / s[-1] if s[-1] > 0 else np.inf
    ident = identified_parameters(Vt, s)
    # a parameter along an unidentified direction has no standard error (the pseudo-inverse's
    # was round-off, "E +/- 1.48e-16"): it is named so, not given a number
    ses = ", ".join(f"{n} +/- {e:.3g}" if ident[i] else f"{n} not identified"
                    for i, (n, e) in enumerate(zip(names, rep["standard_errors"])))
    lines += ["", f"Condition number sigma_1 / sigma_min = {ratio:.3g}: combinations with small singular values "
              "move the markers little and are poorly identified by this data.", "",
              f"Gauss-Newton standard errors (reading-step error {rep['sigma_mm']:.3f} mm, rank {rep['jacobian_rank']} of "
              f"{len(names)}; directions outside the rank are unidentified, not small): "
              + ses + " (scaled units: log10 for moduli and viscosities).", "",
              "![profiles](profiles.png) — grid profile likelihoods over parameter pairs (other axes "
              f"minimized out; the stored per-point errors of target `{rep['profile_target']}`), delta "
              "chi-square contours at 2.30 / 6.18.", "",
              "## What the data identify", ""]
    se = rep["standard_errors"]
    for i, n in enumerate(names):
        lines.append(f"- {n}: " + (f"identified, +/- {se[i]:.3g} (Gauss-Newton)" if ident[i] else
                                   "not identified on its own (it moves along an invisible combination)"))
    null = [k for k in range(len(s)) if not s[k] > 1e-5 * s[0]]
    for k in null:
        big = [(Vt[k, i], names[i]) for i in range(len(names)) if abs(Vt[k, i]) > 0.05]
        lines.append(f"- invisible combination (sigma_{k + 1} = {s[k]:.1e}): "
                     + ", ".join(f"{v:+.2f} {n}" for v, n in big)
                     + ": moving the parameters along it leaves every marker where it is")
    if null:
        lines += ["", "Which measurement would identify them: `python run_sweep.py identifiability` fits "
                  "synthetic time series (frames every 0.6 s, and creep with recovery) against a single "
                  "snapshot."]
    (out_dir / "report.md").write_text("\n".join(lines) + "\n")
