"""Which measurement separates the elastic modulus from the viscosities? Synthetic data.

For the ultrasonic weight scene (force control, one Poisson ratio, quasi-static) the
correspondence principle (kernels/exact.py) makes the marker displacements

    u(x, t) = u1(x; nu, offset) * H(t; E, C_ela, C_vis),

with u1 the elastic response at E = 1 Pa and H the creep compliance convolved with the
load history: for the weight set down at t = 0, H = J(t) = (1/E)(1 - exp(-E t/C_ela)) + t/C_vis.
A single image at t1 (Table I: t1 = 6 s) sees only the number J(t1): E, C_ela and C_vis
enter through one combination, and two combinations of the three are invisible however
precise the image. A time series sees the curve J(t): its jump-free start (the Voigt
element has no instantaneous part), its retardation time C_ela/E and its final slope
1/C_vis; lifting the weight adds the recovery, which separates the flow (permanent
set) from the delayed elasticity.

``python run_sweep.py identifiability`` shows it on synthetic data: for each
measurement design it simulates trial 1's five markers at a known truth, computes the
Jacobian of the observed displacements with respect to the six fitted parameters
(log10 E, nu, log10 C_ela, log10 C_vis, load offset, marker height), its singular values
and the Gauss-Newton standard errors, then adds Gaussian noise of the reading-step
sigma (sweep.compare) and fits all six parameters back by bounded least squares, many
times. Fits use the closed form in time (exact, smooth in the parameters, so finite
differences are clean); the engine's RK4 is cross-checked against it at the truth and
at every recovered point of the first realization.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from kernels import Load, PiecewiseLinear, creep_compliance, material_batch, simulate, simulate_exact

from .sensitivity import covariance_from_jacobian, identified_parameters
from .compare import SIGMA_MM
from sweep.engine.model import shipped
from sweep.engine.objective import ParameterSpace, central_jacobian
from sweep.plots import (FLAG, MEASURED, OKABE_ITO, SERIES_COLOURS, save_figure, series_style, set_titles,
                         styled)

ULTRASONIC = shipped("ultrasonic")

PARAMS = ("E", "nu", "C_ela", "C_vis", "offset_mm", "marker_height_mm")
LOG = ("E", "C_ela", "C_vis")
UNITS = {"E": "Pa", "nu": "", "C_ela": "Pa s", "C_vis": "Pa s", "offset_mm": "mm", "marker_height_mm": "mm"}

#: the synthetic truth: near the default sweep's fits (E ~ 1e4 Pa, nu 0.3-0.45, marker height
#: ~14 mm); the retardation time C_ela/E = 3 s lies inside the 6 s window and the flow
#: dashpot gives 19 % of the creep at 6 s, so that both viscosities matter for the data
TRUTH = dict(E=1.0e4, nu=0.40, C_ela=3.0e4, C_vis=3.0e5, offset_mm=0.0, marker_height_mm=14.0)

#: search bounds in the scaled units (log10 for E, C_ela, C_vis): wider than the default grid
BOUNDS = dict(E=(3.3, 4.7), nu=(0.2, 0.49), C_ela=(3.0, 6.0), C_vis=(4.0, 7.0),
              offset_mm=(-6.0, 6.0), marker_height_mm=(6.0, 22.0))

#: the scene's hypotheses held for the synthetic data: the preferred load and floor of
#: `run_sweep.py hypotheses` (uniform pressure over the chord on a fixed floor)
SCENE_HYPOTHESES = dict(load_model="pressure", floor="fixed", nx=24, ny=10)


@dataclass(frozen=True)
class Design:
    """A measurement: image times (s) and, optionally, when the weight is lifted (s)."""

    name: str
    frames_s: tuple
    release_s: float | None
    doc: str


DESIGNS = (
    Design("snapshot", (6.0,), None,
           "Table I: one ultrasound image 6 s after the weight was set down"),
    Design("frames_0.6s", tuple(round(0.6 * k, 10) for k in range(1, 11)), None,
           "an image every 0.6 s up to 6 s (the frame interval of the paper's Fig. 12 MR sequence)"),
    Design("creep_recovery", tuple(round(0.6 * k, 10) for k in range(1, 21)), 6.0,
           "the same frames, with the weight lifted at 6 s and 6 s more of recovery"),
)


#: the six parameters in the scaled units of :data:`BOUNDS` (log10 for E, C_ela, C_vis); its bounds
#: are BOUNDS' in physical units (the fits and steps use BOUNDS as declared)
SPACE = ParameterSpace.of_names(PARAMS, [10.0 ** BOUNDS[k][0] if k in LOG else BOUNDS[k][0] for k in PARAMS],
                                [10.0 ** BOUNDS[k][1] if k in LOG else BOUNDS[k][1] for k in PARAMS],
                                scale="log10", log_names=LOG)
#: scaled(params): physical parameters -> the scaled vector (6,) (log10 for E, C_ela, C_vis)
scaled = SPACE.scaled
#: physical(x): scaled (..., 6) -> {name: array} in physical units
physical = SPACE.physical_dict


class SyntheticExperiment:
    """Trial 1's five markers under one design, as a function of the scaled parameters.

    ``__call__(X)`` maps X (n, 6) to the observed displacements (n, n_frames * 5 * 2) in mm,
    ordered (frame, marker, x/y). ``method`` 'exact' (closed form in time) or 'rk4' (the
    engine's quasi-static RK4 at ``dt_fraction`` of its stability limit).
    """

    def __init__(self, design: Design, hypotheses: dict | None = None):
        self.design = design
        self.scene = ULTRASONIC
        self.hyp = self.scene.check(dict(SCENE_HYPOTHESES, **(hypotheses or {})))
        # trial 1's markers: their columns of the scene's observation, in marker order
        self.trial1 = np.array([t == 1 for t, _ in self.scene.labels()])
        self._rows = np.flatnonzero(np.repeat(self.trial1, 2))      # (x, y) rows of each marker
        self.n_markers = int(self.trial1.sum())
        self.reset()

    def reset(self):
        """A fresh FE problem: its KKT cache (one factorization per Poisson ratio) starts empty."""
        self.problem = self.scene.problem(self.hyp)
        self._obs = {}

    def _observation(self, height):
        if height not in self._obs:
            hyp = dict(self.hyp, marker_height_mm=float(height))
            op, _ = self.scene.observation(hyp, self.problem.mesh, compared=self.trial1)
            self._obs[height] = op[self._rows]
        return self._obs[height]

    def __call__(self, X, method="exact", dt_fraction=0.25):
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        p = physical(X)
        mats = material_batch("three_element", E=p["E"], nu=p["nu"], C_ela=p["C_ela"], C_vis=p["C_vis"])
        (load,) = self.scene.loads(self.hyp, p["offset_mm"], self.problem.mesh)
        if self.design.release_s is not None:
            load = Load(load.name, load.f0, PiecewiseLinear.box(self.design.release_s))
        prob = self.problem.with_loads([load])
        t = np.asarray(self.design.frames_s)
        if method == "exact":
            res = simulate_exact(prob, mats, t)
        else:
            res = simulate(prob, mats, t, form="quasi_static", safety=dt_fraction, on_unstable="flag")
        Y = np.empty((len(X), t.size * 2 * self.n_markers))
        for q in range(len(X)):
            obs = self._observation(float(p["marker_height_mm"][q]))
            Y[q] = (obs @ res.u[:, :, q].T).T.ravel() * 1e3          # (frame, marker, x/y), mm
        return Y


def jacobian(exp: SyntheticExperiment, x0, rel_step=1e-4):
    """dY/dx (n_out, 6) by central differences in the scaled parameters (step rel_step x the
    :data:`BOUNDS` range; :func:`sweep.engine.objective.central_jacobian`), and the h vs h/2 check."""
    span = np.array([BOUNDS[k][1] - BOUNDS[k][0] for k in PARAMS])
    return central_jacobian(exp, x0, rel_step * span, check=True)


def fit(exp: SyntheticExperiment, data, x_start, sigma=SIGMA_MM):
    """Bounded least squares of all six scaled parameters to ``data`` (n_out,) mm.

    Returns (x_hat (6,), chi2 at the optimum, n function evaluations).
    """
    from scipy.optimize import least_squares

    lo = np.array([BOUNDS[k][0] for k in PARAMS])
    hi = np.array([BOUNDS[k][1] for k in PARAMS])
    exp.reset()
    res = least_squares(lambda x: (exp(x)[0] - data) / sigma, np.clip(x_start, lo, hi),
                        jac=lambda x: jacobian(exp, x)[0] / sigma, bounds=(lo, hi),
                        x_scale=hi - lo, xtol=1e-10, ftol=1e-12, gtol=1e-10, max_nfev=200)
    return res.x, float(2 * res.cost), int(res.nfev)


def _starts(rng, n):
    lo = np.array([BOUNDS[k][0] for k in PARAMS])
    hi = np.array([BOUNDS[k][1] for k in PARAMS])
    return lo + (hi - lo) * (0.2 + 0.6 * rng.random((n, 6)))     # inside the middle 60 % of each range


def study_design(design: Design, truth=TRUTH, realizations=20, seed=0, sigma=SIGMA_MM, progress=None):
    """Jacobian, singular values, standard errors and noisy recoveries of one design."""
    exp = SyntheticExperiment(design)
    x0 = scaled(truth)
    y_true = exp(x0)[0]
    J, agree = jacobian(exp, x0)
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    cov, rank = covariance_from_jacobian(J, sigma)
    se = np.sqrt(np.diag(cov))
    identified = identified_parameters(Vt, s)
    rng = np.random.default_rng([seed, DESIGNS.index(design) if design in DESIGNS else 99])
    starts = _starts(rng, realizations)
    noise = rng.normal(0.0, sigma, (realizations, y_true.size))
    rec = np.empty((realizations, 6))
    chi2 = np.empty(realizations)
    for r in range(realizations):
        rec[r], chi2[r], _ = fit(exp, y_true + noise[r], starts[r], sigma)
        if progress is not None:
            progress.update(1)
    # noise-free recovery from the first start: what the data determine at infinite precision
    x_clean, chi2_clean, _ = fit(exp, y_true, starts[0], sigma)
    # the engine's RK4 against the closed form at the truth and at the first recovered point
    exp.reset()
    check = float(np.abs(exp(np.array([x0, rec[0]]), method="rk4") - exp(np.array([x0, rec[0]]))).max())
    return dict(design=design, y_true=y_true, J=J, step_agreement=agree, s=s, Vt=Vt, rank=rank, se=se,
                cov=cov, identified=identified, starts=starts, noise=noise, recovered=rec, chi2=chi2,
                clean=x_clean, chi2_clean=chi2_clean, rk4_vs_exact_mm=check)


def snapshot_equivalents(truth=TRUTH, t1=6.0, E_factors=(0.85, 1.25)):
    """Three-element materials with the truth's J(t1) and retardation time, but other E and C_vis.

    A single image at t1 cannot tell them from the truth (same nu, offset, height).
    """
    J1 = float(creep_compliance("three_element", t1, truth["E"], truth["C_ela"], truth["C_vis"]))
    tau = truth["C_ela"] / truth["E"]
    out = []
    for f in E_factors:
        E = truth["E"] * f
        flow = J1 - (1.0 / E) * (-np.expm1(-t1 / tau))
        if flow <= 0:
            raise ValueError(f"E factor {f}: no positive flow viscosity gives the same J({t1} s)")
        out.append(dict(truth, E=E, C_ela=tau * E, C_vis=t1 / flow))
    return out


def run_identifiability(out_dir="results/identifiability", realizations=20, seed=0, quiet=False) -> dict:
    """All designs (:func:`study`), reported: report.md, curves.png, recovery.png,
    singular_values.png, identifiability.h5."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results = study(realizations, seed, quiet)
    _plot_curves(out_dir / "curves.png")
    _plot_recovery(results, out_dir / "recovery.png")
    _plot_singular(results, out_dir / "singular_values.png")
    _store(results, out_dir / "identifiability.h5", realizations, seed)
    report = _report(results, realizations, seed)
    (out_dir / "report.md").write_text(report)
    return dict(results=results, report=str(out_dir / "report.md"))


def study(realizations=20, seed=0, quiet=True) -> list:
    """:func:`study_design` of every design (the computing of :func:`run_identifiability`)."""
    from sweep.engine.progress import bar as progress_bar

    results = []
    with progress_bar("synthetic fits", realizations * len(DESIGNS), "fits", quiet) as bar:
        for d in DESIGNS:
            results.append(study_design(d, realizations=realizations, seed=seed, progress=bar))
    return results


# --------------------------------------------------------------------------- report
def _spread(rec, truth_x):
    """Per parameter: median and 16-84 % range of the error (scaled units)."""
    err = rec - truth_x[None]
    return np.median(err, axis=0), np.percentile(err, 16, axis=0), np.percentile(err, 84, axis=0)


def _report(results, realizations, seed) -> str:
    x0 = scaled(TRUTH)
    lines = ["# What separates E from the viscosities? Synthetic ultrasonic data", "",
             "Truth (three-element model): " + ", ".join(f"{k} = {TRUTH[k]:g} {UNITS[k]}".rstrip()
                                                         for k in PARAMS)
             + f"; scene: {SCENE_HYPOTHESES}. Trial 1's five markers, Gaussian noise "
             f"sigma = {SIGMA_MM:.3f} mm per displacement component (Table I's 0.5 mm reading step), "
             f"{realizations} noise realizations (seed {seed}), each fitted in all six parameters by "
             "bounded least squares from its own start inside the middle 60 % of the bounds "
             f"({', '.join(f'{k} {BOUNDS[k]}' for k in PARAMS)}; log10 for E, C_ela, C_vis).", "",
             "| design | images | singular values of the Jacobian (mm per scaled unit) | rank | identified |",
             "|---|---|---|---|---|"]
    for r in results:
        d = r["design"]
        ids = ", ".join(k for k, ok in zip(PARAMS, r["identified"]) if ok) or "none"
        lines.append(f"| {d.name}: {d.doc} | {len(d.frames_s)} | "
                     + ", ".join(f"{v:.3g}" for v in r["s"]) + f" | {r['rank']} of 6 | {ids} |")
    lines += ["", "Recovered parameters: median error and 16-84 % range over the realizations, and the "
              "Gauss-Newton standard error at the truth (factors for E, C_ela, C_vis: 10^error).", "",
              "| design | " + " | ".join(PARAMS) + " |", "|---|" + "---|" * 6]
    for r in results:
        med, lo, hi = _spread(r["recovered"], x0)
        cells = []
        for i, k in enumerate(PARAMS):
            if k in LOG:
                c = f"x{10 ** med[i]:.2f} [x{10 ** lo[i]:.2f}, x{10 ** hi[i]:.2f}]"
                c += f"; GN x/{10 ** r['se'][i]:.2f}" if r["identified"][i] else "; GN: unidentified"
            else:
                c = f"{med[i]:+.3f} [{lo[i]:+.3f}, {hi[i]:+.3f}]"
                c += f"; GN +/-{r['se'][i]:.3f}" if r["identified"][i] else "; GN: unidentified"
            cells.append(c)
        lines.append(f"| {r['design'].name} | " + " | ".join(cells) + " |")
    lines += ["", "Noise-free data (infinite precision), fitted from the first start:", ""]
    for r in results:
        ratio = {k: 10 ** (r["clean"][i] - x0[i]) for i, k in enumerate(PARAMS) if k in LOG}
        lines.append(f"- {r['design'].name}: chi2 {r['chi2_clean']:.2e}; recovered/true E x{ratio['E']:.4f}, "
                     f"C_ela x{ratio['C_ela']:.4f}, C_vis x{ratio['C_vis']:.4f}")
    snap = next(r for r in results if r["design"].name == "snapshot")
    J_true = float(creep_compliance("three_element", 6.0, TRUTH["E"], TRUTH["C_ela"], TRUTH["C_vis"]))
    p = physical(snap["recovered"])
    J_rec = creep_compliance("three_element", 6.0, p["E"], p["C_ela"], p["C_vis"])
    lines += ["", f"In the snapshot fits the one combination the image sees, J(6 s), is recovered to "
              f"{np.std(J_rec / J_true - 1) * 100:.1f} % (standard deviation over realizations) while E "
              f"itself spreads over x{10 ** np.min(snap['recovered'][:, 0] - x0[0]):.2f} to "
              f"x{10 ** np.max(snap['recovered'][:, 0] - x0[0]):.2f} of the truth.",
              "", "Engine check: the quasi-static RK4 at 0.25 of its stability limit against the closed "
              "form, at the truth and the first recovered point: "
              + ", ".join(f"{r['design'].name} {r['rk4_vs_exact_mm']:.1e} mm" for r in results)
              + f" (sigma {SIGMA_MM:.3f} mm).", "",
              "![marker curves](curves.png)", "", "![recovered parameters](recovery.png)", "",
              "![singular values](singular_values.png)", "", "## Verdict", "", _verdict(results), ""]
    return "\n".join(lines)


def _verdict(results) -> str:
    by = {r["design"].name: r for r in results}
    snap, fr, cr = by["snapshot"], by["frames_0.6s"], by["creep_recovery"]
    visc = [PARAMS.index(k) for k in LOG]
    h = PARAMS.index("marker_height_mm")
    ids = [k for k, ok in zip(PARAMS, snap["identified"]) if ok]
    nots = [k for k, ok in zip(PARAMS, snap["identified"]) if not ok]
    n_null = int(np.sum(snap["s"] <= 1e-5 * snap["s"][0]))
    text = (f"A single image at 6 s has rank {snap['rank']} of 6: identified on their own are "
            f"{', '.join(ids) or 'none'}"
            + (f" (the marker height only to +/-{snap['se'][h]:.1f} mm)" if snap["identified"][h] else "")
            + f"; not identified: {', '.join(nots) or 'none'}, along {n_null} combination(s) with singular "
            f"values {', '.join(f'{v:.1e}' for v in snap['s'][snap['s'] <= 1e-5 * snap['s'][0]])} "
            "(round-off level: invisible at any precision). ")
    for name, r in (("Images every 0.6 s to 6 s give", fr),
                    ("Adding the recovery after the weight is lifted at 6 s gives", cr)):
        f = {k: 10 ** r["se"][i] for k, i in zip(LOG, visc)}
        weak = [k for k, v in f.items() if v > 2.0]
        text += (f"{name} rank {r['rank']}: Gauss-Newton factors E x/{f['E']:.2f}, C_ela x/{f['C_ela']:.2f}, "
                 f"C_vis x/{f['C_vis']:.2f} at the reading-step noise"
                 + (f" ({', '.join(weak)} still weakly determined: worse than a factor 2)" if weak else "")
                 + ". ")
    worst = lambda r: max(10 ** r["se"][i] for i in visc)
    best = min((fr, cr), key=worst)
    text += (f"So the measurement that separates the elastic modulus from the viscosities is a time series of the "
             f"same markers: here best '{best['design'].name}' ({best['design'].doc}), which determines all three "
             f"within a factor {worst(best):.2f}; Table I's single snapshot fixes J(6 s), nu and the offset only.")
    return text


#: the scene and model of every figure, in words (the subtitles)
SCENE_WORDS = (f"scene ultrasonic ({SCENE_HYPOTHESES['load_model']} load, {SCENE_HYPOTHESES['floor']} floor), "
               "three_element model, trial 1's five markers")


def _sci(v: float) -> str:
    """2.55e4, not 2.55e+04."""
    m, e = f"{v:.2e}".split("e")
    return f"{float(m):g}e{int(e)}"


def _design_tick(name: str) -> str:
    return {"snapshot": "snapshot\nat 6 s", "frames_0.6s": "frames every\n0.6 s to 6 s",
            "creep_recovery": "creep and\nrecovery"}.get(name, name.replace("_", "\n"))


@styled
def _plot_curves(png):
    """Marker 2's vertical displacement against time: truth and two snapshot-equivalent materials."""
    fine = Design("fine", tuple(np.round(np.linspace(0.05, 12.0, 240), 10)), 6.0, "")
    exp = SyntheticExperiment(fine)
    mats = [TRUTH] + snapshot_equivalents()
    Y = exp(np.array([scaled(m) for m in mats])).reshape(len(mats), len(fine.frames_s), exp.n_markers, 2)
    fig = Figure(figsize=(7.5, 5.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    t = np.array(fine.frames_s)
    for i, (m, y) in enumerate(zip(mats, Y)):
        st = series_style(i)
        ax.plot(t, y[:, 1, 1], ls=st["ls"], color=st["color"], lw=1.8,
                label=("truth: " if i == 0 else "") + f"E {m['E'] / 1e3:.1f} kPa, C_ela {_sci(m['C_ela'])} Pa s, "
                f"C_vis {_sci(m['C_vis'])} Pa s")
    fr = np.array(DESIGNS[2].frames_s)
    ax.errorbar(fr, np.interp(fr, t, Y[0, :, 1, 1]), yerr=SIGMA_MM, fmt="none", ecolor=MEASURED, alpha=0.5,
                label=f"0.6 s frames, +/- sigma {SIGMA_MM:.2f} mm (the reading error)")
    ax.axvline(6.0, color="0.4", ls=":", lw=1.2, label="6 s: Table I's image; the weight is lifted")
    ax.set_xlabel("time after the weight was set down (s)")
    ax.set_ylabel("marker 2 vertical displacement (mm)")
    fig.legend(loc="outside lower center", ncol=1, frameon=False)
    ax.grid(alpha=0.3)
    set_titles(fig, "Three materials one 6 s image cannot tell apart",
               SCENE_WORDS + "; the same displacement at 6 s, apart before and after")
    save_figure(fig, png, dpi=110)


@styled
def _plot_recovery(results, png):
    x0 = scaled(TRUTH)
    fig = Figure(figsize=(10.5, 4.6), layout="constrained")
    FigureCanvasAgg(fig)
    for j, k in enumerate(LOG):
        ax = fig.add_subplot(1, 3, j + 1)
        i = PARAMS.index(k)
        for n, r in enumerate(results):
            e = r["recovered"][:, i] - x0[i]
            ax.plot(np.full(e.size, n) + np.linspace(-0.12, 0.12, e.size), e, "o", ms=4, alpha=0.7,
                    color=SERIES_COLOURS[n % len(SERIES_COLOURS)])
            if r["identified"][i]:
                ax.errorbar(n + 0.3, 0.0, yerr=r["se"][i], fmt="_", color=OKABE_ITO["black"], capsize=4)
            else:
                ax.text(n + 0.32, 0.0, "not identified", rotation=90, ha="center", va="center", color=FLAG,
                        fontweight="bold")
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xticks(range(len(results)))
        ax.set_xticklabels([_design_tick(r["design"].name) for r in results])
        ax.set_xlim(-0.5, len(results) - 0.3)
        ax.set_xlabel("measurement design")
        ax.set_ylabel(f"log10({k} fitted / true)")
        ax.set_title(k)
        ax.grid(alpha=0.3)
    n = len(results[0]["recovered"]) if results else 0
    set_titles(fig, "Fitting noisy synthetic data back: E and the viscosities",
               SCENE_WORDS + f"; dots: {n} fits of noisy data per design; bars: Gauss-Newton +/- 1 standard error")
    save_figure(fig, png, dpi=110)


@styled
def _plot_singular(results, png):
    fig = Figure(figsize=(6.5, 5.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for n, r in enumerate(results):
        ax.semilogy(range(1, 7), np.maximum(r["s"], 1e-17), **series_style(n),
                    label=_design_tick(r["design"].name).replace("\n", " "))
    ax.set_xlabel("singular value index (largest first; 6 fitted parameters)")
    ax.set_ylabel("singular value (mm per scaled unit)")
    ax.legend(loc="lower left", title="measurement design")
    ax.grid(alpha=0.3)
    set_titles(fig, "Singular values of the Jacobian per design",
               SCENE_WORDS + "; six fitted parameters: a value near zero is a direction the data do not see")
    save_figure(fig, png, dpi=110)


def _store(results, path, realizations, seed):
    tmp = Path(str(path) + ".tmp")
    with h5py.File(tmp, "w") as f:
        f.attrs["truth_json"] = json.dumps(TRUTH)
        f.attrs["bounds_json"] = json.dumps(BOUNDS)
        f.attrs["scene_hypotheses_json"] = json.dumps(SCENE_HYPOTHESES)
        f.attrs["params"] = json.dumps(PARAMS)
        f.attrs["scaled_units"] = "log10 for E (Pa), C_ela, C_vis (Pa s); nu; offset_mm, marker_height_mm in mm"
        f.attrs["sigma_mm"] = SIGMA_MM
        f.attrs["realizations"] = realizations
        f.attrs["seed"] = seed
        for r in results:
            g = f.create_group(r["design"].name)
            g.attrs["doc"] = r["design"].doc
            g.attrs["release_s"] = np.nan if r["design"].release_s is None else r["design"].release_s
            g.attrs["step_agreement"] = r["step_agreement"]
            g.attrs["rank"] = r["rank"]
            g.attrs["rk4_vs_exact_mm"] = r["rk4_vs_exact_mm"]
            for k in ("y_true", "J", "s", "Vt", "se", "cov", "identified", "starts", "noise", "recovered",
                      "chi2", "clean"):
                g[k] = np.asarray(r[k])
            g["frames_s"] = np.asarray(r["design"].frames_s)
    tmp.replace(path)
