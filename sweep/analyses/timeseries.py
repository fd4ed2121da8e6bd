"""What marker time series buy: a snapshot, a creep video and a creep-and-recovery video,
made by an independent path and fitted through scene files and the sweep engine.

The experiment is Table I's (a 500 g, 40 mm weight on the centre of a 75 x 30 mm,
75 mm deep, 200 g agar block on a sliding floor; trial 1's five markers, image origin
at marker 3) with a hidden truth (:data:`TRUTH`: E = 10 kPa, nu = 0.4, C_ela = 3e4 Pa s,
C_vis = 3e5 Pa s, the weight centred, the image origin 12 mm above the floor). Three
measurement designs (:data:`DESIGNS`):

* ``snapshot``: one image 6 s after the weight was set down (the paper's);
* ``creep``: the ultrasound device's video, 24.6 frames/s, frame k at t = k / 24.6 s, to 6 s;
* ``creep_recovery``: the same video to 12 s, the weight lifted at 6 s.

**The data** (:func:`synthetic_video`) come from the closed-form correspondence
solution (``kernels.simulate_exact``) on a mesh twice as fine in each direction as the
sweep's (48 x 20 against 24 x 10), built directly with ``kernels`` from the physical
facts restated here in SI (not through ``sweep.engine.model`` or any scene file), and
are read like the device's images: image coordinates rounded to 0.5 mm. So the
engine must recover the truth through its own translation of a scene file, against a
discretization error and a reading error it did not make. Each design's scene file,
marker CSV and sweep spec are written to ``<out>/scenes/``.

**The fit** (:func:`fit_design`): a sweep of the spec (grid over E, nu, C_ela, C_vis, the
load offset and the marker height; quasi-static, closed form in time,
``time_integration = "exact"``, which the engine cross-checks against RK4 on each chunk's
first point), the engine's own refinement (Powell), then bounded Gauss-Newton whose every
residual and Jacobian comes from ``sweep.engine.evaluate.evaluate_points``, started from the
engine's refined fit and from grid points at every marker-height level (the misfit is only
piecewise smooth in the marker positions, so a local optimiser can stop at a kink).

**The intervals**, from the residual Jacobian J (central differences through the engine) at
the fit, in ln units for E, C_ela, C_vis (a 95 % interval ``fit x/ f``, f = exp(1.96 SE)):

* *iid*: the Gauss-Newton covariance sigma^2 (J^T J)^+ with sigma = 0.5 / sqrt(12) mm per
  displacement component, the rounding's standard deviation, as if every reading's rounding
  error were independent;
* *rounding-aware* (the reported one): the same linearised fit, (J^T J)^+ J^T e, with the
  reading errors e as rounding makes them (:func:`rounding_covariance`): each marker
  component read against a 0.5 mm grid at an unknown offset, the same in every frame. At
  24.6 frames/s a marker moves a few hundredths of a mm per frame, so consecutive frames share
  their rounding error and the iid intervals are overconfident (the study shows the truth
  outside them);
* *rounding, bootstrap* (full study, video designs): the same error model without the
  linearisation: refits through the engine of the fitted displacements read at random
  grid offsets (:data:`BOOTSTRAP` of them), the 95 % factor from their spread about the fit.

A parameter is *identified* if its axis lies in the span of J's determined right singular
vectors; otherwise its interval is unbounded (f = inf). Also reported: the time constants
C_ela / E and C_vis / E, and the factors with the marker height known.

Why (sweep/analyses/identifiability.py has the argument): with one Poisson ratio and
force control the markers move as u1(x) H(t; E, C_ela, C_vis), H the creep compliance
J(t) = (1/E)(1 - exp(-E t / C_ela)) + t / C_vis convolved with the load history; one
image sees one number J(6 s), a video sees the curve, the recovery separates flow
(permanent set) from delayed elasticity.

Entry point :func:`run_timeseries` writes ``report.md``, ``timeseries.png`` and the
per-design result files (``<design>.h5``).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from kernels import (ConstraintSchedule, FEProblem, Load, PiecewiseLinear, creep_compliance,
                     edge_pressure_load, interpolation_matrix, material_batch, rectangle_mesh,
                     simulate_exact, sliding_floor)
from sweep.engine.objective import ParameterSpace, central_jacobian, evaluate, measured_vector
from sweep.plots import FLAG, MEASURED, OKABE_ITO, SERIES_COLOURS, legend_below, save_figure, series_style, set_titles, styled

# ------------------------------------------------------------------ the experiment, in SI
#: Table I's experiment restated for the independent generator (SI: m, kg)
BLOCK_W_M, BLOCK_H_M, BLOCK_D_M = 0.075, 0.030, 0.075
BLOCK_MASS_KG = 0.200
WEIGHT_MASS_KG, WEIGHT_DIAMETER_M = 0.500, 0.040
G = 9.80665                                    # m/s^2
FPS = 24.6                                     # the ultrasound device's frame rate (frames/s)
READING_STEP_MM = 0.5                          # images read at 0.5 mm steps (Table I)
SIGMA_MM = READING_STEP_MM / math.sqrt(12.0)   # the rounding's sd per displacement component (mm)
Z95 = 1.959963984540054                        # two-sided 95 % normal quantile
PIN_FACTOR = 1.5                               # "pinned": 95 % interval within x/ 1.5
BOOTSTRAP = 16                                 # bootstrap refits per video design (full study)

#: the hidden truth (E Pa, nu, C_ela and C_vis Pa s, offset and height mm): retardation time
#: C_ela / E = 3 s inside the 6 s window, the flow dashpot ~19 % of the creep at 6 s
TRUTH = dict(E=1.0e4, nu=0.40, C_ela=3.0e4, C_vis=3.0e5, offset_mm=0.0, marker_height_mm=12.0)
PARAMS = ("E", "nu", "C_ela", "C_vis", "offset_mm", "marker_height_mm")
LOG = ("E", "C_ela", "C_vis")
UNITS = {"E": "Pa", "nu": "", "C_ela": "Pa s", "C_vis": "Pa s", "offset_mm": "mm", "marker_height_mm": "mm"}

GENERATOR_MESH = (48, 20)      # the synthetic data's mesh (cells along x, y), union-jack
SWEEP_MESH = (24, 10)          # the sweep's (fixed in the spec)


@dataclass(frozen=True)
class Design:
    """A measurement design: frame times (s) and when the weight is lifted (s, None: never)."""

    name: str
    frames_s: tuple
    lift_s: float | None
    doc: str


def _video(t_end):
    """Frame times k / FPS (s), k = 1 .. floor(t_end FPS): the frames after the initial one."""
    return tuple(k / FPS for k in range(1, int(math.floor(t_end * FPS + 1e-9)) + 1))


DESIGNS = (
    Design("snapshot", (6.0,), None, "(a) one image 6 s after the weight was set down (Table I)"),
    Design("creep", _video(6.0), None, "(b) creep only: the 24.6 frames/s video to 6 s"),
    Design("creep_recovery", _video(12.0), 6.0,
           "(c) creep and recovery: the weight lifted at 6 s, the video to 12 s"),
)


def table1_layout() -> np.ndarray:
    """Trial 1's initial marker positions (5, 2) in the image frame (mm), markers 1-5, from the
    shipped Table I data file (image origin = marker 3)."""
    from sweep.scenes.format import read_marker_table

    path = Path(str(resources.files("sweep.scenes"))) / "data" / "ultrasonic_markers.csv"
    table = read_marker_table(path.read_text(), str(path))
    return np.array([table[(1, m)][0][1:3] for m in range(1, 6)], dtype=np.float64)


# ------------------------------------------------------------------ the independent generator
def synthetic_video(design: Design, truth: dict = TRUTH, mesh=GENERATOR_MESH) -> dict:
    """Trial 1's markers under ``design`` at ``truth``, simulated directly with ``kernels``.

    The 2D central slice (plane strain, thickness the block depth) on a sliding floor; the
    weight as the contact pressure F / (pi R^2) on its 40 mm chord, a step at t = 0 (and a
    step down at ``design.lift_s``); the closed-form quasi-static response in time on a
    ``mesh`` (nx, ny) union-jack mesh, interpolated at the markers.

    Returns dict with t_s (n_t,), initial_mm (5, 2) image frame, displacement_mm (n_t, 5, 2)
    (exact, object axes = image axes) and readings_mm (n_t, 5, 2): the image coordinates of
    each frame rounded to the 0.5 mm reading step.
    """
    nx, ny = mesh
    fem = rectangle_mesh(BLOCK_W_M, BLOCK_H_M, nx, ny, "union_jack")
    R = WEIGHT_DIAMETER_M / 2
    p = WEIGHT_MASS_KG * G / (math.pi * R**2)                         # Pa
    xc = BLOCK_W_M / 2 + truth["offset_mm"] * 1e-3
    f0 = edge_pressure_load(fem, BLOCK_D_M, xc - R, xc + R, p)
    prof = PiecewiseLinear.constant(1.0) if design.lift_s is None else PiecewiseLinear.box(design.lift_s)
    rho = BLOCK_MASS_KG / (BLOCK_W_M * BLOCK_H_M * BLOCK_D_M)
    prob = FEProblem(fem, BLOCK_D_M, rho, ConstraintSchedule.always(sliding_floor(fem)),
                     [Load("weight", f0, prof)])
    ini = table1_layout()
    origin = np.array([BLOCK_W_M / 2 * 1e3, truth["marker_height_mm"]])   # marker 3, mm
    P = interpolation_matrix(fem, (ini + origin) * 1e-3)
    mats = material_batch("three_element", E=truth["E"], nu=truth["nu"], C_ela=truth["C_ela"],
                          C_vis=truth["C_vis"])
    t = np.asarray(design.frames_s, dtype=np.float64)
    d = simulate_exact(prob, mats, t, observe=P).u[:, :, 0].reshape(t.size, len(ini), 2) * 1e3
    step = READING_STEP_MM
    return dict(t_s=t, initial_mm=ini, displacement_mm=d,
                readings_mm=np.round((ini[None] + d) / step) * step)


# ------------------------------------------------------------------ scene files and specs
SCENE_TEMPLATE = '''# Synthetic ultrasound data, design {name!r}: {doc}
# Written by sweep/analyses/timeseries.py. Units: mm, g, s, N, Pa (docs/scenes.md).

[scene]
name = "ts_{name}"
title = "Table I's weight on the agar block, synthetic markers: {doc}"
doc = """
Trial 1's five markers at Table I's initial positions, simulated at a hidden truth on a finer
mesh than the sweep's and read at 0.5 mm steps (sweep/analyses/timeseries.py).
"""

[object]
shape = "rectangle"
width_mm = 75.0
height_mm = 30.0
thickness_mm = 75.0
mass_g = 200.0
mesh_levels = [[12, 5], [24, 10], [48, 20], [96, 40], [192, 80]]

[[supports]]
region = "bottom"
kind = "sliding"

[[loads]]
name = "weight"
kind = "weight"
mass_g = 500.0
diameter_mm = 40.0
footprint = "disc"
slice = "contact_pressure"
model = "pressure"
x_mm = 37.5
history = [[0.0, 1.0]]{lift}

[markers]
file = "data/{name}_markers.csv"
reading_step_mm = 0.5
origin_x_mm = 37.5
origin_y_mm = {{hypothesis = "marker_height_mm"}}

[hypotheses.marker_height_mm]
default = 10.0
unit = "mm"
bounds = [1.0, 29.0]
doc = "height of the image origin (marker 3) above the floor: hidden from the fit"
'''


def write_design_files(design: Design, video: dict, folder) -> Path:
    """Write ``ts_<name>``'s scene file ``<folder>/<name>.toml`` and its marker CSV
    ``<folder>/data/<name>_markers.csv`` (one row per marker and frame, t = 0 the initial
    positions); return the scene file's path."""
    folder = Path(folder)
    (folder / "data").mkdir(parents=True, exist_ok=True)
    lift = "" if design.lift_s is None else f"\nlift_s = {design.lift_s!r}         # the weight is lifted"
    scene = folder / f"{design.name}.toml"
    scene.write_text(SCENE_TEMPLATE.format(name=design.name, doc=design.doc, lift=lift))
    rows = ["# synthetic ultrasound readings (mm, image frame, origin marker 3), "
            f"{len(video['t_s'])} frames after the initial one; {design.doc}",
            "trial,marker,t_s,x_mm,y_mm,frame_name"]
    for m in range(5):
        x0, y0 = (float(v) for v in video["initial_mm"][m])
        rows.append(f"1,{m + 1},0,{x0!r},{y0!r},initial")
        for k, t in enumerate(video["t_s"]):
            x, y = video["readings_mm"][k, m]
            rows.append(f"1,{m + 1},{float(t)!r},{float(x)!r},{float(y)!r},frame_{k + 1:03d}")
    (folder / "data" / f"{design.name}_markers.csv").write_text("\n".join(rows) + "\n")
    return scene


def grid(quick: bool) -> dict:
    """The sweep's grid (the engine's TOML/JSON grid entries, mm, Pa, Pa s); no axis holds the
    truth's value. Full: 2560 points (design (c)'s result file ~60 MB); quick: 486."""
    if quick:
        return dict(E={"log": [6e3, 2.4e4], "n": 3}, nu=[0.3, 0.38, 0.46], C_ela={"log": [1.2e4, 1.2e5], "n": 3},
                    C_vis={"log": [1.2e5, 1.2e6], "n": 3}, offset_mm=[-1.5, 1.5], marker_height_mm=[8.0, 13.0, 18.0])
    return dict(E={"log": [4e3, 2.5e4], "n": 5}, nu={"lin": [0.3, 0.48], "n": 4},
                C_ela={"log": [8e3, 1.2e5], "n": 4}, C_vis={"log": [8e4, 1.2e6], "n": 4},
                offset_mm=[-2.0, 2.0], marker_height_mm={"lin": [7.0, 17.0], "n": 4})


def write_spec(design: Design, folder, quick: bool) -> Path:
    """Write the sweep spec ``<folder>/spec_<name>.toml`` (scene by path relative to it)."""
    def entry(v):
        if isinstance(v, dict):
            (kind, rng), = [(k, x) for k, x in v.items() if k != "n"]
            return f"{{{kind} = [{rng[0]!r}, {rng[1]!r}], n = {v['n']}}}"
        return "[" + ", ".join(repr(float(x)) for x in v) + "]"

    starts, maxfev = (1, 60) if quick else (2, 400)
    text = "\n".join([
        f'name = "timeseries-{design.name}{"-quick" if quick else ""}"',
        f'scene = "{design.name}.toml"',
        'model = "three_element"',
        'form = "quasi_static"          # the data are quasi-static by construction',
        'time_integration = "exact"     # correspondence principle, cross-checked by RK4',
        "trials = [1]", "markers = [1, 2, 3, 4, 5]", 'metric = "rms"', "top_k = 5", "chunk_size = 64",
        "", "[grid]"] + [f"{k} = {entry(v)}" for k, v in grid(quick).items()] + [
        "", "[hypotheses]", f"nx = {SWEEP_MESH[0]}", f"ny = {SWEEP_MESH[1]}",
        "", "[refine]", f"starts = {starts}", f"maxfev = {maxfev}", ""])
    path = Path(folder) / f"spec_{design.name}.toml"
    path.write_text(text)
    return path


# ------------------------------------------------------------------ fits through the engine
#: the physical limits of the Gauss-Newton polish (Pa, Pa s, mm): physical limits and the scene's
#: hypothesis bounds, wider than any grid (the engine's own refinement stays inside its grid)
POLISH_LIMITS = dict(E=(1e2, 1e7), nu=(0.0, 0.499), C_ela=(1e2, 1e8), C_vis=(1e3, 1e9), offset_mm=(-15.0, 15.0),
                     marker_height_mm=(1.0, 29.0))
#: the fitted parameters (:data:`PARAMS`, natural log for E, C_ela and C_vis) with those limits; the
#: residual is trial 1's compared readings (the study's specs compare one trial, one offset)
SPACE = ParameterSpace.of_names(PARAMS, [POLISH_LIMITS[k][0] for k in PARAMS], [POLISH_LIMITS[k][1] for k in PARAMS],
                                scale="ln", log_names=LOG, target="joint_same_offset")
#: the polish's bounds in the fitted units
POLISH_BOUNDS = dict(zip(PARAMS, zip(*(b.tolist() for b in SPACE.scaled_bounds()))))
#: scaled(p): physical parameters -> the fitted vector (6,) in :data:`PARAMS` order (ln E, nu, ln C_ela,
#: ln C_vis, offset mm, marker height mm)
scaled = SPACE.scaled
#: physical(x): fitted vectors (..., 6) -> {name: array (...)} in physical units (Pa, Pa s, mm)
physical = SPACE.physical_dict


class NotSimulated(RuntimeError):
    """A point the engine flags (e.g. one that flows beyond small strain): no residual exists."""


def engine_residuals(spec, X, data_mm=None) -> np.ndarray:
    """Marker residuals (n, n_readings) in mm, simulated - measured, at the scaled points X (n, 6):
    :func:`sweep.engine.objective.residuals` over :data:`SPACE` (order: frame, marker, x/y over
    the compared markers; readings missing from the data left out), against the scene's data or
    ``data_mm`` (n_readings,). Raises :class:`NotSimulated` where the engine refuses a point.
    """
    ev = evaluate(SPACE, spec, X, data_mm)
    if not ev.ok.all():
        bad = int(np.flatnonzero(~ev.ok)[0])
        raise NotSimulated(f"the engine did not simulate point {physical(np.atleast_2d(X)[bad])}: {ev.reason[bad]}")
    return ev.residuals


STEPS = np.array([1e-4, 1e-4, 1e-4, 1e-4, 1e-3, 1e-3])   # difference steps (ln units, nu, mm, mm)


def engine_jacobian(spec, x0, check=False):
    """d residual / d x (n_readings, 6) at x0 by central differences through the engine, steps
    :data:`STEPS` (:func:`sweep.engine.objective.central_jacobian`).

    With ``check``, the step-h/2 Jacobian and the relative change between steps h and h/2 (max
    over entries / max |J|): a small number says the step is in the clean range. Returns J or
    (J, change).
    """
    return central_jacobian(lambda X: engine_residuals(spec, X), x0, STEPS, check)


def polish_fit(spec, x_start, data_mm=None, max_nfev=40) -> tuple:
    """Bounded Gauss-Newton (scipy's trust-region least squares) of the six scaled parameters
    from ``x_start`` (6,) within :data:`POLISH_BOUNDS`; residuals and Jacobians through the
    engine. Returns (x (6,), chi2 = sum (r / sigma)^2, residual evaluations)."""
    from scipy.optimize import least_squares

    lo, hi = SPACE.scaled_bounds()
    x0 = np.clip(x_start, lo + 1e-9, hi - 1e-9)
    n_res = engine_residuals(spec, x0, data_mm).shape[1]

    def residuals(x):
        # a trial step into a point the engine refuses (a dashpot so weak that the block flows
        # beyond small strain) is a step to reject: a residual far above any fit's, so the
        # trust region shrinks (its update depends only on the reduction's sign and ratio)
        try:
            return engine_residuals(spec, x, data_mm)[0] / SIGMA_MM
        except NotSimulated:
            return np.full(n_res, 1e6)

    sol = least_squares(residuals, x0,
                        jac=lambda x: engine_jacobian(spec, x) / SIGMA_MM, bounds=(lo, hi), method="trf",
                        x_scale=np.array([0.1, 0.02, 0.1, 0.1, 0.5, 1.0]), xtol=1e-10, ftol=1e-10,
                        gtol=1e-10, max_nfev=max_nfev)
    return sol.x, float(2 * sol.cost), int(sol.nfev)


def sweep_starts(path, n_best=2) -> list:
    """Starting points from a finished sweep (target trial_1): [(origin, scaled (6,), RMS mm)].

    The engine's refined fits, its ``n_best`` best grid points, and the best grid point at each
    grid level of the marker height. The misfit is only piecewise smooth in the marker
    positions (P1 interpolation: its slope jumps where a marker crosses a triangle edge), so a
    local optimiser can stop at such a kink; starts at every height level reach other basins.
    """
    import h5py

    out = []
    with h5py.File(path, "r") as f:
        g = f["refined/trial_1"]
        rms = g["rms_mm"][:]
        for r in np.flatnonzero(np.isfinite(rms)):
            out.append((f"engine refined #{r + 1}", scaled({k: float(g[k][r]) for k in PARAMS}), float(rms[r])))
        err = f["errors/trial_1/rms_mm"][:]
        ok = f["points/status"][:] == 1
        err = np.where(ok & np.isfinite(err), err, np.inf)
        pts = {k: f[f"points/{k}"][:] for k in PARAMS}
        rows = list(np.argsort(err, kind="stable")[:n_best])
        for h in np.unique(pts["marker_height_mm"]):
            sel = np.flatnonzero(pts["marker_height_mm"] == h)
            rows.append(int(sel[np.argmin(err[sel])]))
        for r in dict.fromkeys(rows):
            if np.isfinite(err[r]):
                out.append((f"grid point {r} (height {pts['marker_height_mm'][r]:g} mm)",
                            scaled({k: float(pts[k][r]) for k in PARAMS}), float(err[r])))
    return out


# ------------------------------------------------------------------ intervals
def _intervals(x, cov, identified, x_true) -> dict:
    """Per parameter: se, factor95 (log ones: exp(1.96 se); inf if not identified; NaN for the
    linear ones), half95 (linear ones: 1.96 se), truth_inside (bool)."""
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    islog = np.array([k in LOG for k in PARAMS])
    factor = np.where(islog, np.where(identified, np.exp(Z95 * se), np.inf), np.nan)
    half = np.where(~islog, np.where(identified, Z95 * se, np.inf), np.nan)
    inside = ~identified | (np.abs(np.asarray(x_true) - x) <= Z95 * se)
    ratios = {}
    iE = PARAMS.index("E")
    for k in ("C_ela", "C_vis"):          # the time constants C / E (s), ln-space contrasts
        c = np.zeros(len(PARAMS))
        c[PARAMS.index(k)], c[iE] = 1.0, -1.0
        sd = math.sqrt(max(float(c @ cov @ c), 0.0))
        ok = bool(np.abs(c @ np.linalg.pinv(cov) @ cov - c).max() < 1e-6) if np.any(cov) else False
        ratios[f"{k}/E"] = dict(value_s=math.exp(c @ x), truth_s=math.exp(c @ x_true),
                                factor95=math.exp(Z95 * sd) if ok else math.inf,
                                truth_inside=(not ok) or abs(c @ (np.asarray(x_true) - x)) <= Z95 * sd)
    return dict(cov=cov, se=se, factor95=factor, half95=half, truth_inside=inside, ratios=ratios)


def gauss_newton(J, sigma=SIGMA_MM, rel=1e-6) -> dict:
    """The Gauss-Newton covariance sigma^2 (J^T J)^+ of independent reading errors, J (n, 6).

    Singular values below ``rel`` x the largest count as zero (round-off: invisible at any
    precision). Returns cov (6, 6), s (6,), Vt (6, 6), rank, identified (6,) bool (the
    parameter's axis in the span of the kept right singular vectors) and pinv (6, n), the
    linearised map from reading errors (mm) to fit errors.
    """
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    keep = s > rel * s[0]
    V = Vt[keep].T
    pinv = (V / s[keep]) @ U[:, keep].T
    return dict(cov=sigma**2 * (V / s[keep] ** 2) @ V.T, s=s, Vt=Vt, rank=int(keep.sum()),
                identified=np.sum(Vt[keep] ** 2, axis=0) > 1 - 1e-6, pinv=pinv)


def rounding_errors(d_mm, phase_mm, step=READING_STEP_MM) -> np.ndarray:
    """Reading errors of displacements d_mm (n_t, n_c) (mm) read against a ``step`` grid offset by
    phase_mm (..., 1, n_c) from each component's initial position, the initial frame read too:
    round(phase + d) - round(phase) - d, shape (..., n_t, n_c)."""
    q = step
    return np.round((phase_mm + d_mm) / q) * q - np.round(phase_mm / q) * q - d_mm


def rounding_covariance(pinv, d_mm, n_rep=2000, seed=0, step=READING_STEP_MM) -> np.ndarray:
    """Covariance (6, 6) of the linearised fit error that rounding causes, by Monte Carlo.

    Every marker component (n_c of them) is read against a ``step`` grid whose offset from the
    marker is unknown (uniform over a step, independent between components) and the same in
    every frame, the initial one included; so consecutive frames share most of their error,
    unlike independent readings. ``pinv`` (n_p, n_t n_c): :func:`gauss_newton`'s map; d_mm
    (n_t, n_c): the fitted displacements (mm). E[(pinv e)(pinv e)^T] (n_p, n_p) over ``n_rep``
    offsets.
    """
    rng = np.random.default_rng(seed)
    n_t, n_c = d_mm.shape
    acc = np.zeros((pinv.shape[0],) * 2)
    for a in range(0, n_rep, 250):
        b = min(n_rep, a + 250)
        phase = rng.uniform(-step / 2, step / 2, (b - a, 1, n_c))
        dx = rounding_errors(d_mm, phase, step).reshape(b - a, -1) @ pinv.T
        acc += dx.T @ dx
    return acc / n_rep


def snapshot_twins(truth=TRUTH, t1=6.0, pairs=((0.7, 3.0), (1.5, 1 / 3))) -> list:
    """Materials with the truth's creep compliance J(t1) but other E and C_vis.

    For each (E factor, C_vis factor), C_ela is solved from
    J(t1) = (1/E)(1 - exp(-E t1 / C_ela)) + t1 / C_vis; nu, offset and height stay the truth's.
    A single image at t1 cannot tell them from the truth.
    """
    J1 = float(creep_compliance("three_element", t1, truth["E"], truth["C_ela"], truth["C_vis"]))
    out = []
    for fe, fv in pairs:
        E, Cv = truth["E"] * fe, truth["C_vis"] * fv
        voigt = J1 - t1 / Cv
        if not 0 < voigt * E < 1:
            raise ValueError(f"no C_ela gives J({t1:g} s) for E x{fe}, C_vis x{fv}")
        out.append(dict(truth, E=E, C_vis=Cv, C_ela=-E * t1 / math.log1p(-voigt * E)))
    return out


# ------------------------------------------------------------------ one design
def fit_design(design: Design, out_dir, quick=False, jobs=2, quiet=True, bootstrap=0) -> dict:
    """Data, scene files, sweep, fit and intervals of one design.

    The fit: the engine's sweep and Powell refinement, then :func:`polish_fit` from the
    engine's refined fits and the best grid points (the likelihood has more than one local
    minimum), the lowest chi2 kept. ``bootstrap`` > 0: a parametric bootstrap of that many
    refits (through the engine, from the fit) of the fitted displacements read at random grid
    offsets: the rounding-aware intervals without the linearisation.

    Returns a dict: design, video (:func:`synthetic_video`), scene/spec/result paths, spec
    (SweepSpec), summary (run_sweep's), starts [(origin, start (6,), fitted (6,), chi2)],
    x (6,) the fit, rms_mm, chi2, n_readings, residual_mm (n_readings,), jacobian (n, 6),
    step_change, gn (:func:`gauss_newton`), iid and rounding (:func:`_intervals`, independent
    errors of sd sigma, and rounding as it acts), height_known {'rounding' | 'iid': {E, C_ela,
    C_vis: 95 % factor}} (the marker height not fitted), refits (bootstrap, 6) and, with
    bootstrap, 'bootstrap' (:func:`_intervals` of the refits' spread about the fit), crosscheck_mm
    (the engine's RK4 against its closed form, max), all_exact, seconds {phase: s}.
    """
    from sweep.engine.runner import run_sweep
    from sweep.engine.spec import load_spec_file

    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    folder = out_dir / "scenes"
    video = synthetic_video(design)
    scene_path = write_design_files(design, video, folder)
    spec_path = write_spec(design, folder, quick)
    spec = load_spec_file(spec_path)
    h5 = out_dir / f"{design.name}.h5"
    if h5.exists():
        h5.unlink()                     # our own output of an earlier run: start afresh
    t1 = time.perf_counter()
    summary = run_sweep(spec, h5, jobs=jobs, quiet=True, resume="never")
    t2 = time.perf_counter()
    import h5py

    with h5py.File(h5, "r") as f:
        cc = f["points/crosscheck_mm"][:]
        integ = f["points/integrator"][:]
    starts = []
    for origin, xs, _ in sweep_starts(h5):
        x, chi2, _ = polish_fit(spec, xs)
        starts.append((origin, xs, x, chi2))
    _, _, x, chi2 = min(starts, key=lambda s: s[3])
    t3 = time.perf_counter()
    r0 = engine_residuals(spec, x)[0]
    J, change = engine_jacobian(spec, x, check=True)
    gn = gauss_newton(J)
    x_true = scaled(TRUTH)
    n_c = 2 * len(spec["markers"])
    d_fit = (r0 + measured_vector(SPACE, spec)).reshape(-1, n_c)      # the fitted displacements (n_t, n_c) mm
    iid = _intervals(x, gn["cov"], gn["identified"], x_true)
    rnd = _intervals(x, rounding_covariance(gn["pinv"], d_fit), gn["identified"], x_true)
    # what the hidden marker height costs: the same intervals with the height known (not fitted)
    free = [i for i, k in enumerate(PARAMS) if k != "marker_height_mm"]
    gh = gauss_newton(J[:, free])
    height_known = {}
    for model, cov in (("rounding", rounding_covariance(gh["pinv"], d_fit)), ("iid", gh["cov"])):
        height_known[model] = {k: (math.exp(Z95 * math.sqrt(cov[j, j])) if gh["identified"][j] else math.inf)
                               for j, k in enumerate(PARAMS[i] for i in free) if k in LOG}
    refits = np.empty((bootstrap, 6))
    rng = np.random.default_rng(1)
    for k in range(bootstrap):
        phase = rng.uniform(-READING_STEP_MM / 2, READING_STEP_MM / 2, (1, n_c))
        refits[k] = polish_fit(spec, x, (d_fit + rounding_errors(d_fit, phase)).ravel())[0]
    extra = {}
    if bootstrap:
        dev = refits - x
        extra["bootstrap"] = _intervals(x, dev.T @ dev / bootstrap, gn["identified"], x_true)
    t4 = time.perf_counter()
    out = dict(design=design, video=video, scene=str(scene_path), spec_file=str(spec_path), result=str(h5),
               spec=spec, summary=summary, starts=starts, x=x, chi2=float(np.sum(r0**2) / SIGMA_MM**2),
               rms_mm=float(np.sqrt(np.mean(r0**2))), n_readings=int(r0.size), residual_mm=r0,
               fit_mm=d_fit, jacobian=J, step_change=change, gn=gn, iid=iid, rounding=rnd,
               height_known=height_known, refits=refits, **extra,
               crosscheck_mm=float(np.nanmax(cc)) if np.isfinite(cc).any() else np.nan,
               all_exact=bool(np.all(integ == 1)),
               seconds=dict(data=t1 - t0, sweep=t2 - t1, polish=t3 - t2, intervals=t4 - t3, total=t4 - t0))
    if not quiet:
        print(_line(out), flush=True)
    return out


def _line(r) -> str:
    f, g = r["rounding"]["factor95"], r["iid"]["factor95"]
    fac = ", ".join(f"{k} x/{f[PARAMS.index(k)]:.3g} (iid x/{g[PARAMS.index(k)]:.3g})" for k in LOG)
    return (f"{r['design'].name}: {len(r['design'].frames_s)} frames, {r['summary']['n_points']} grid points, "
            f"RMS {r['rms_mm']:.3f} mm ({r['rms_mm'] / SIGMA_MM:.2f} sigma), rank {r['gn']['rank']} of 6; "
            f"95 % factors {fac} ({r['seconds']['total']:.1f} s)")


def twin_rms(results) -> dict:
    """{design: RMS (mm) (4,) of the truth and the :func:`snapshot_twins` against that design's
    data}, through the engine."""
    X = np.array([scaled(m) for m in [TRUTH] + snapshot_twins()])
    return {n: np.sqrt(np.mean(engine_residuals(r["spec"], X) ** 2, axis=1)) for n, r in results.items()}


# ------------------------------------------------------------------ the study
def run_timeseries(out_dir="results/timeseries", quick=False, jobs=2, quiet=False) -> dict:
    """Every design: data, scene files, sweep, fit, intervals; report.md and timeseries.png.

    Parameters
    ----------
    out_dir : folder for report.md, timeseries.png, <design>.h5 and scenes/ (scene files,
        marker CSVs, specs), created if missing; result files of an earlier run are replaced.
    quick : small grids, short refinements, no nonlinear check (the tests' setting, ~1 min on
        2 cores); otherwise ~4.5 min (bootstrap refits included).
    jobs : worker processes of each sweep.
    quiet : print nothing; otherwise one line per design and the report's path.

    Returns a dict: results {design name: :func:`fit_design`'s dict}, twins {design: RMS (4,)},
    pinned {'rounding' | 'bootstrap' | 'iid' | 'rounding_height_known': {design: [parameters
    within x/ 1.5]}} ('bootstrap' for the video designs of the full study only),
    report, figure (paths), seconds.
    """
    out_dir = Path(out_dir)
    res = study(out_dir, quick=quick, jobs=jobs, quiet=quiet)
    png = out_dir / "timeseries.png"
    _figure(res["results"], png)
    report = out_dir / "report.md"
    report.write_text(_report(res["results"], res["twins"], res["pinned"], quick, res["seconds"]))
    if not quiet:
        print(f"report: {report}", flush=True)
    return dict(res, report=str(report), figure=str(png))


def study(out_dir, quick=False, jobs=2, quiet=True) -> dict:
    """The computing of :func:`run_timeseries` (its designs' files and sweeps go to ``out_dir``;
    no report or figure): {results, twins, pinned, seconds}."""
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results = {d.name: fit_design(d, out_dir, quick=quick, jobs=jobs, quiet=quiet,
                                  bootstrap=0 if quick or d.name == "snapshot" else BOOTSTRAP)
               for d in DESIGNS}
    twins = twin_rms(results)
    pinned = {m: {n: [k for k in LOG if r[m]["factor95"][PARAMS.index(k)] <= PIN_FACTOR]
                  for n, r in results.items() if m in r} for m in MODEL_NAMES}
    pinned["rounding_height_known"] = {n: [k for k, f in r["height_known"]["rounding"].items() if f <= PIN_FACTOR]
                                       for n, r in results.items()}
    return dict(results=results, twins=twins, pinned=pinned, seconds=time.perf_counter() - t0)


# ------------------------------------------------------------------ report and figure
SHORT = {"snapshot": "(a) snapshot at 6 s", "creep": "(b) creep video to 6 s",
         "creep_recovery": "(c) creep + recovery to 12 s"}


#: E, C_ela, C_vis in the intervals' panel (colours apart from the markers' first three)
PARAMETER_COLOURS = (OKABE_ITO["blue"], OKABE_ITO["vermillion"], OKABE_ITO["black"])

MODEL_NAMES = {"rounding": "rounding-aware", "bootstrap": "rounding, bootstrap", "iid": "iid errors"}


def _models(r) -> tuple:
    """The interval kinds a design's result has, the reported one first."""
    return tuple(m for m in ("rounding", "bootstrap", "iid") if m in r)


def _fmt(k, v):
    return f"{v:.4g} {UNITS[k]}".rstrip()


def _cell(r, model, k) -> str:
    i = PARAMS.index(k)
    iv, x = r[model], r["x"][i]
    if k in LOG:
        f = iv["factor95"][i]
        c = f"{math.exp(x):.4g} x/ {f:.3f}" if np.isfinite(f) else f"{math.exp(x):.3g}, not identified"
    else:
        h = iv["half95"][i]
        c = f"{x:.3f} +/- {h:.3f}" if np.isfinite(h) else f"{x:.3f}, not identified"
    return c + ("" if iv["truth_inside"][i] else " (truth outside)")


def _report(results, twins, pinned, quick, seconds) -> str:
    snap = results["snapshot"]
    any_r = next(iter(results.values()))
    exact = all(r["all_exact"] for r in results.values())
    L = [
        "# What marker time series buy: snapshot, creep video, creep and recovery", "",
        "Synthetic ultrasound data of Table I's experiment (500 g, 40 mm weight centred on the 75 x 30 mm, "
        "75 mm deep, 200 g agar block on a sliding floor; trial 1's five markers at Table I's initial "
        "positions, image origin = marker 3) at a hidden truth: "
        + ", ".join(f"{k} = {_fmt(k, TRUTH[k])}" for k in PARAMS) + ".", "",
        f"- Data: the closed-form (correspondence-principle) response on a {GENERATOR_MESH[0]} x "
        f"{GENERATOR_MESH[1]} union-jack mesh built directly with `kernels`; frame k at k / {FPS} s; image "
        f"coordinates rounded to {READING_STEP_MM} mm (the initial positions are exact).",
        f"- Fits: the sweep engine on each design's scene file (`scenes/<design>.toml`, spec "
        f"`scenes/spec_<design>.toml`), mesh {SWEEP_MESH[0]} x {SWEEP_MESH[1]}, quasi-static, closed form in "
        f"time ({'every point exact' if exact else 'NOT every point exact'}), a {'quick' if quick else 'full'} "
        f"grid of {any_r['summary']['n_points']} points over {', '.join(PARAMS)}, the engine's Powell "
        "refinement, then Gauss-Newton through the engine from the engine's refined fits and best grid "
        "points (lowest chi2 kept).",
        f"- Intervals (95 %, ln for E, C_ela, C_vis: fit x/ exp(1.96 SE)): **rounding-aware** (reported): the "
        "linearised fit error of readings rounded as a device rounds them, each marker component read "
        "against a 0.5 mm grid at an unknown offset (uniform over a step) that is the same in every frame, "
        "the initial frame included; Monte Carlo over the offsets. **rounding, bootstrap** (full study): the "
        f"same without linearising, {BOOTSTRAP} refits through the engine of the fitted displacements read at "
        "random offsets (spread about the fit). **iid**: the Gauss-Newton covariance "
        f"sigma^2 (J^T J)^+ of independent readings, sigma = 0.5/sqrt(12) = {SIGMA_MM:.4f} mm per component. "
        "J: the residual Jacobian at the fit, central differences through the engine.", "",
        "| design | frames | readings | RMS (mm) | RMS / sigma | rank | intervals | "
        + " | ".join(PARAMS) + " |", "|---|---|---|---|---|---|---|" + "---|" * len(PARAMS)]
    for n, r in results.items():
        for model in _models(r):
            head = (f"| {SHORT[n]} | {len(r['design'].frames_s)} | {r['n_readings']} | {r['rms_mm']:.3f} | "
                    f"{r['rms_mm'] / SIGMA_MM:.2f} | {r['gn']['rank']} of 6 |" if model == "rounding"
                    else "| | | | | | |")
            L.append(head + f" {MODEL_NAMES[model]} | " + " | ".join(_cell(r, model, k) for k in PARAMS) + " |")
    L += ["", f"95 % factors f (fit x/ f) of the rheological parameters; pinned = within x/ {PIN_FACTOR}:", "",
          "| design | intervals | " + " | ".join(f"{k} (truth {_fmt(k, TRUTH[k])})" for k in LOG)
          + " | pinned |", "|---|---|---|---|---|---|"]
    for n, r in results.items():
        for model in _models(r):
            cells = []
            for k in LOG:
                i = PARAMS.index(k)
                f, v = r[model]["factor95"][i], math.exp(r["x"][i])
                cells.append((f"{f:.3f} [{v / f:.3g}, {v * f:.3g}]" if np.isfinite(f) else "unbounded")
                             + ("" if r[model]["truth_inside"][i] else " **truth outside**"))
            L.append(f"| {SHORT[n]} | {MODEL_NAMES[model]} | " + " | ".join(cells)
                     + f" | {', '.join(pinned[model][n]) or 'none'} |")
    L += ["", "The time constants (s), retardation C_ela / E and flow C_vis / E, from the same covariances:", "",
          "| design | intervals | " + " | ".join(f"{k} (truth {v['truth_s']:.3g} s)" for k, v in
                                              snap["rounding"]["ratios"].items()) + " |", "|---|---|---|---|"]
    for n, r in results.items():
        for model in _models(r):
            cells = []
            for k, v in r[model]["ratios"].items():
                f = v["factor95"]
                cells.append((f"{v['value_s']:.3g} x/ {f:.3f}" if np.isfinite(f) else f"{v['value_s']:.3g}, not identified")
                             + ("" if v["truth_inside"] else " **truth outside**"))
            L.append(f"| {SHORT[n]} | {MODEL_NAMES[model]} | " + " | ".join(cells) + " |")
    L += ["", "What the hidden marker height costs: the 95 % factors with the height known (not fitted; the "
          "other five parameters fitted as before):", "",
          "| design | intervals | " + " | ".join(LOG) + " |", "|---|---|---|---|---|"]
    for n, r in results.items():
        for model in ("rounding", "iid"):
            L.append(f"| {SHORT[n]} | {MODEL_NAMES[model]} | " + " | ".join(
                f"{v:.3f}" if np.isfinite(v) else "unbounded" for v in r["height_known"][model].values()) + " |")
    null = snap["gn"]["Vt"][snap["gn"]["rank"]:]
    L += ["", "## The snapshot cannot separate E from the viscosities", "",
          f"Its residual Jacobian (10 readings, 6 parameters) has rank {snap['gn']['rank']} of 6, singular values "
          + ", ".join(f"{v:.3g}" for v in snap["gn"]["s"]) + " mm per scaled unit; the null directions in "
          "(ln E, nu, ln C_ela, ln C_vis, offset, height):", ""]
    L += ["- (" + ", ".join(f"{c:+.3f}" for c in v * (np.sign(v[0]) or 1)) + ")" for v in null]
    L += ["", "They move E, C_ela and C_vis together and keep J(6 s): materials with the truth's J(6 s) "
          "(snapshot twins; nu, offset, height the truth's) fit the snapshot as well as the truth does, "
          "not the videos. RMS (mm) through the engine:", "",
          "| material | " + " | ".join(SHORT[n] for n in results) + " |", "|---|" + "---|" * len(results)]
    for j, m in enumerate([TRUTH] + snapshot_twins()):
        L.append(f"| E {m['E']:.4g} Pa, C_ela {m['C_ela']:.4g} Pa s, C_vis {m['C_vis']:.4g} Pa s"
                 + (" (truth)" if j == 0 else "") + " | " + " | ".join(f"{twins[n][j]:.3f}" for n in results) + " |")
    L += ["", "## Verdict", "", _verdict(results, pinned), "", "## Checks", ""]
    for n, r in results.items():
        st = "; ".join(f"{o}: chi2 {c:.1f}" for o, _, _, c in r["starts"])
        L.append(f"- {SHORT[n]}: Gauss-Newton from {len(r['starts'])} starts ({st}); grid RMS "
                 f"{r['summary']['best']['trial_1']['rms_mm']:.4f} mm, engine refined "
                 f"{r['summary']['refined']['trial_1']['rms_mm']:.4f} mm, final {r['rms_mm']:.4f} mm")
    L += ["- Jacobian step check (h against h/2, max relative change): "
          + ", ".join(f"{SHORT[n]} {r['step_change']:.1e}" for n, r in results.items()),
          "- the engine's RK4 against its closed form (cross-check on one point of each chunk, max): "
          + ", ".join(f"{SHORT[n]} {r['crosscheck_mm']:.1e} mm" for n, r in results.items())]
    for n, r in results.items():
        if "bootstrap" in r:
            L.append(f"- rounding-aware SE, {SHORT[n]}: bootstrap ({len(r['refits'])} refits) / linearised: "
                     + ", ".join(f"{k} {r['bootstrap']['se'][i]:.3f} / {r['rounding']['se'][i]:.3f}"
                                 for i, k in enumerate(PARAMS)) + " (ln units for E, C_ela, C_vis; mm; -)")
    L += ["- runtimes (s): " + "; ".join(f"{SHORT[n]}: " + ", ".join(f"{k} {v:.1f}" for k, v in r["seconds"].items())
                                     for n, r in results.items()) + f"; study total {seconds:.1f}", "",
          "![data and fits; 95 % intervals](timeseries.png)", ""]
    return "\n".join(L)


def _verdict(results, pinned) -> str:
    snap = results["snapshot"]
    nid = [k for k in LOG if not snap["gn"]["identified"][PARAMS.index(k)]]
    txt = [f"One image at 6 s (rank {snap['gn']['rank']} of 6) "
           + (f"cannot separate E from the viscosities: {', '.join(nid)} are not identified (unbounded intervals; "
              "the image fixes J(6 s) only)." if nid else "identifies E, C_ela and C_vis (unexpected).")]
    for n in ("creep", "creep_recovery"):
        r = results[n]
        best = "bootstrap" if "bootstrap" in r else "rounding"
        f = lambda m: ", ".join(f"{k} x/ {r[m]['factor95'][PARAMS.index(k)]:.2f}" for k in LOG)
        out = [k for k in LOG if not r[best]["truth_inside"][PARAMS.index(k)]]
        txt.append(f"{SHORT[n]}, rounding-aware" + (" (bootstrap)" if best == "bootstrap" else "") + f": {f(best)}; "
                   f"pinned within x/ {PIN_FACTOR}: {', '.join(pinned[best][n]) or 'none'}"
                   + (f" (linearised: {f('rounding')})" if best == "bootstrap" else "")
                   + f"; iid errors would claim {f('iid')}"
                   + (f"; truth outside for {', '.join(out)}" if out else "; the truth inside all three") + ".")
    cr = results["creep_recovery"]
    best = "bootstrap" if "bootstrap" in cr else "rounding"
    hk, ra = cr["height_known"]["rounding"], cr[best]["ratios"]
    txt.append("The videos fix the time constants better than the moduli: (c) gives C_ela/E x/ "
               f"{ra['C_ela/E']['factor95']:.2f} and C_vis/E x/ {ra['C_vis/E']['factor95']:.2f}; the absolute "
               "scale of E, C_ela and C_vis is limited by the hidden marker height (deeper markers move less), "
               "which the spatial pattern of five markers fixes about as poorly in a video as in one image when "
               "the rounding errors persist from frame to frame. With the height known, (c) gives (linearised) "
               + ", ".join(f"{k} x/ {v:.2f}" for k, v in hk.items())
               + f"; pinned: {', '.join(pinned['rounding_height_known']['creep_recovery']) or 'none'}.")
    iid_out = [(n, k) for n in ("creep", "creep_recovery") for k in PARAMS
               if not results[n]["iid"]["truth_inside"][PARAMS.index(k)]]
    if iid_out:
        txt.append("The iid intervals are overconfident: the truth lies outside them for "
                   + ", ".join(f"{k} in {SHORT[n]}" for n, k in iid_out)
                   + f". At {FPS} frames/s a marker moves a few hundredths of a mm per frame, so consecutive "
                   "readings share their rounding error and the frames do not average it down as independent "
                   "errors would.")
    return " ".join(txt)


@styled
def _figure(results, png):
    """Left: vertical marker displacements against time, readings and the engine's fit, design (c),
    with the snapshot's readings; right: fit / truth of E, C_ela, C_vis with 95 % intervals."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 6.4), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 2, 1)
    cr = results["creep_recovery"]
    t = cr["video"]["t_s"]
    meas = (cr["video"]["readings_mm"] - cr["video"]["initial_mm"][None]).reshape(t.size, -1)
    fit = cr["fit_mm"]
    for m in range(5):      # a line style each: markers 4, 5 nearly mirror 2, 1 about the centre line
        st = dict(series_style(m), color=SERIES_COLOURS[(0, 1, 2, 3, 6)[m]])     # 5 black, not 1's orange's near twin
        ax.plot(t, meas[:, 2 * m + 1], ".", ms=2.5, color=st["color"], alpha=0.45)
        ax.plot(t, fit[:, 2 * m + 1], ls=st["ls"], lw=1.5, color=st["color"], label=f"marker {m + 1}")
    ax.plot([], [], ".", color="0.35", label="readings (0.5 mm steps)")
    ax.plot([], [], "-", color="0.35", label="engine's fit")
    sn = results["snapshot"]["video"]
    ax.plot(np.full(5, 6.0), (sn["readings_mm"][0] - sn["initial_mm"])[:, 1], "x", color=MEASURED, ms=8, mew=1.5,
            label="(a) the snapshot's readings")
    ax.axvline(6.0, color="k", ls=":", lw=0.8, label="6 s: snapshot; (c) weight lifted")
    ax.set_xlabel("time after the weight was set down (s)")
    ax.set_ylabel("vertical marker displacement (mm)")
    ax.set_title("design (c): readings and the engine's fit")
    legend_below(ax, ncol=3)
    ax.set_ylim(-6.5, 0.6)
    ax.grid(alpha=0.3)

    ax = fig.add_subplot(1, 2, 2)
    names = list(results)
    x_true = scaled(TRUTH)
    colours = PARAMETER_COLOURS
    for j, k in enumerate(LOG):
        i = PARAMS.index(k)
        for n_, name in enumerate(names):
            r = results[name]
            x = n_ + (j - 1) * 0.27
            ratio = math.exp(r["x"][i] - x_true[i])
            for model, off, style in (("rounding", -0.09, dict(lw=2.2, capsize=4, fmt="o")),
                                      ("bootstrap", -0.03, dict(lw=1.6, capsize=3, fmt="D")),
                                      ("height", 0.03, dict(lw=1.4, capsize=3, fmt="^")),
                                      ("iid", 0.09, dict(lw=1.0, capsize=2, alpha=0.7, fmt="s"))):
                if model == "bootstrap" and model not in r:
                    continue
                f = r["height_known"]["rounding"][k] if model == "height" else r[model]["factor95"][i]
                if np.isfinite(f):
                    ax.errorbar(x + off, ratio, yerr=[[ratio - ratio / f], [ratio * f - ratio]], ms=4,
                                color=colours[j], **style)
                elif model == "rounding":
                    ax.annotate("", xy=(x, 18.0), xytext=(x, 1 / 18.0),
                                arrowprops=dict(arrowstyle="<->", color=colours[j], lw=1.5))
                    ax.plot(x, ratio, "o", ms=4, color=colours[j])
    ax.text(0, 19, "not identified", ha="center", va="bottom", color=FLAG, fontweight="bold")
    ax.axhline(1.0, color="k", lw=0.8)
    for y in (PIN_FACTOR, 1 / PIN_FACTOR):
        ax.axhline(y, color="0.5", ls="--", lw=0.8)
    for j, k in enumerate(LOG):                 # legend: colour = parameter, symbol = interval kind
        ax.plot([], [], "o", color=colours[j], label=k)
    kinds = [("o", "rounding-aware")] + ([("D", "rounding, bootstrap")] if any("bootstrap" in r for r in
                                                                                 results.values()) else [])
    for fmt, lab in kinds + [("^", "rounding-aware, height known*"), ("s", "iid errors")]:
        ax.errorbar([], [], yerr=[], fmt=fmt, color="0.3", capsize=3, label=lab)
    ax.plot([], [], "--", color="0.5", label=f"truth x/ {PIN_FACTOR}")
    ax.set_yscale("log")
    ax.set_ylim(1 / 25, 250)
    ax.set_xticks(range(len(names)))
    ax.set_xticklabels([SHORT[n] for n in names])
    ax.set_xlim(-0.6, len(names) - 0.4)
    ax.set_xlabel("measurement design")
    ax.set_ylabel("fitted / true value (ratio), with 95 % interval")
    ax.set_title("E, C_ela, C_vis: fits and 95 % intervals per design")
    legend_below(ax, ncol=3, title="* centred on the full fit: widths only")
    ax.grid(alpha=0.3, which="both")
    set_titles(fig, "What marker time series buy",
               f"scenes ts_snapshot, ts_creep, ts_creep_recovery: synthetic data of Table I's block (the weight "
               f"centred, sliding floor), three_element model, trial 1's five markers read at 0.5 mm; (a) one "
               f"image at 6 s, (b) "
               f"{FPS} frames/s to 6 s, (c) the same to 12 s, the weight lifted at 6 s")
    save_figure(fig, png, dpi=110)
