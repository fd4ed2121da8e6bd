"""Fit intervals: how precisely the data fix each fitted parameter, at a fit.

Every reported fit (a target's best grid point and its best refined fit) gets a 95 %
interval per fitted parameter and their correlation matrix, from the Jacobian of the
target's residual vector at the fit (:func:`sweep.engine.objective.evaluate`, central
differences through the engine) and a model of the reading errors.

**The reading-error model** (the scene's ``reading_step_mm`` q). A marker's image
coordinates are read on a grid of step q whose offset from the marker (its phase) is unknown:
uniform over one step, independent between markers, components and trials, and the same in
every frame of a trial, the initial one (frame 0, the reference of every displacement)
included. A reading of position p errs by e(p) = q round(p / q) - p, a sawtooth, whose
autocovariance over the phase is

    E[e(p) e(p + delta)] = q^2 R(delta / q),   R(tau) = 1/12 - f (1 - f) / 2,  f = frac(|tau|)

so the error of the displacement d_k = p_k - p_0 of frame k, e(p_0 + d_k) - e(p_0), has

    Cov(eps_j, eps_k) = q^2 [R(d_j - d_k) - R(d_j) - R(d_k) + R(0)]            (1)

within one marker component (0 between components). One snapshot: variance q^2 f (1 - f),
f = frac(d / q), whose mean over f is the scene's sigma^2 = 2 q^2 / 12. A video whose marker
moves a few hundredths of a step per frame: consecutive frames share almost all their error
(R(d_j - d_k) ~ R(0)), so a thousand frames do not average it away as independent readings
would. The displacements d in (1) are the fit's own (the truth is unknown), R averaged over
how well the fit knows each lag (its linearised prediction error, and the residuals: where the
data put the truth); without the averaging this is the analytic form of the Monte Carlo over
phases that :mod:`sweep.analyses.timeseries` validated by bootstrap refits.

**The intervals.** The fits are least squares on the unweighted residuals r (mm), so the
linearised fit error is pinv(J) eps and its covariance is the sandwich
pinv(J) Sigma pinv(J)^T (Sigma from (1), block by marker component). J is differenced in the
fit's own coordinates: natural log for moduli and viscosities (95 % interval ``value x/ f``,
f = exp(1.96 se)), the others as they are (``value +/- 1.96 se``). A parameter whose axis
does not lie in the span of J's determined right singular vectors (singular value above
:data:`RANK_REL` of the largest, in coordinates scaled by the grid's ranges, and above the
change of J between difference steps h and h/2, spectral norm: Weyl's bound on how far a
singular value can move) is *not identified*: the data do not fix it, whatever its
linearised variance says, and no interval is given.

**Model misfit.** Where the residuals are larger than the reading errors explain, the reading
error is not what limits the fit. The ratio f^2 = RSS / E[RSS] (E[RSS] the expected residual
sum of squares at the fit under (1): tr((I - H) Sigma (I - H)^T), H = J pinv(J)) is stored as
``scatter_factor`` f; where f > 1 every interval is widened by f (the Birge-ratio convention),
and the table says so.

**Measured forces** ([forces]; their residuals weighted by sigma_marker / sigma_force, see
:mod:`sweep.engine.objective`). A load cell reads the force itself, not a change from a first
reading: with a reading step q_F (``reading_step_N``) at an unknown phase, shared by a record's
readings, Cov(eps_j, eps_k) = q_F^2 R(F_j - F_k) (R averaged over the lags' uncertainty as for
markers: readings many steps apart are independent, a slow relaxation's consecutive readings
share their error); with ``sd_N`` the readings are independent. The force's mesh error is a
systematic one: on the exact path the mesh enters the force only through the indenter's static
reaction, one factor for every time and material, so the plan's estimate of its relative size
epsilon (spec ``force_mesh_error``: the spread of that reaction between mesh levels) enters Sigma
as the rank-one term (epsilon F)(epsilon F)^T over each load's readings. That error does not
average away with more readings: it bounds how well a force record can fix the moduli.

Not modelled: errors of the markers' own model (mesh, time step: stated separately as the mesh
and time error of each fit), and the initial positions' own rounding (second order: a position
error times the strain there).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .objective import (ParameterSpace, as_residuals, evaluate, force_loads, force_mesh_epsilon, force_parts,
                        force_trials, n_marker_residuals)

#: two-sided 95 % normal quantile
Z95 = 1.959963984540054
#: a singular value of the range-scaled Jacobian below this fraction of the largest counts as 0
RANK_REL = 1e-6
#: central-difference step, as a fraction of each coordinate's grid range (ln for log parameters)
INTERVAL_STEP = 1e-3


#: below this lag uncertainty (in steps) the smoothed autocovariance is the closed form near the
#: nearest kink; above it, the Fourier series (exact to 1e-10 with :data:`_HARMONICS` terms there)
_SMALL_SD = 0.08
_HARMONICS = np.arange(1, 13)


def sawtooth_autocovariance(lag, step, sd=0.0) -> np.ndarray:
    """q^2 R(lag / q) (mm^2) of the rounding errors of readings ``lag`` apart (mm, any shape) on
    a grid of step q = ``step`` mm at a uniform unknown phase (module docstring), averaged over
    a Gaussian uncertainty ``sd`` (mm, broadcast with ``lag``) of the lag itself.

    sd = 0: R(tau) = 1/12 - f (1 - f) / 2, f = frac(|tau|). Small sd (below :data:`_SMALL_SD` of
    a step): R is 1/12 - |u| / 2 + u^2 / 2 in u = tau - round(tau) up to its kinks at the
    integers, so its Gaussian average is closed form (E|u + s Z| = u erf(u / (s sqrt 2))
    + s sqrt(2 / pi) exp(-u^2 / (2 s^2))); larger sd: R = sum_n cos(2 pi n tau) / (2 pi^2 n^2), each
    harmonic damped by exp(-2 pi^2 n^2 s^2)."""
    from scipy.special import erf

    tau = np.asarray(lag, dtype=np.float64) / step
    s = np.broadcast_to(np.asarray(sd, dtype=np.float64) / step, tau.shape)
    u = tau - np.round(tau)
    small = s < _SMALL_SD
    with np.errstate(invalid="ignore", divide="ignore"):
        ss = np.where(s > 0, s, 1.0)
        mean_abs = np.where(s > 0, u * erf(u / (ss * math.sqrt(2.0)))
                            + s * math.sqrt(2.0 / math.pi) * np.exp(-0.5 * (u / ss) ** 2), np.abs(u))
    r = np.array(1.0 / 12.0 - 0.5 * mean_abs + 0.5 * (u * u + s * s), dtype=np.float64, ndmin=1)
    if not small.all():
        n = _HARMONICS
        big = ~small
        big = big.reshape(-1)
        t, sb = tau.reshape(-1)[big][:, None], s.reshape(-1)[big][:, None]
        r = r.reshape(-1)
        r[big] = np.sum(np.cos(2 * math.pi * n * t) * np.exp(-2 * math.pi ** 2 * n ** 2 * sb ** 2)
                        / (2 * math.pi ** 2 * n ** 2), axis=-1)
    return step * step * r.reshape(tau.shape)


def displacement_covariance(d_mm, step, sd_mm=None) -> np.ndarray:
    """Covariance (n, n) mm^2 of the reading errors of one marker component's displacements
    ``d_mm`` (n,) from its frame 0, eq. (1) of the module docstring. ``sd_mm``: None, or the
    uncertainty of the lags as ((n,) of each d from frame 0, (n, n) between frames): eq. (1)
    with R averaged over it (:func:`sawtooth_autocovariance`)."""
    d = np.asarray(d_mm, dtype=np.float64)
    s0, s = (0.0, 0.0) if sd_mm is None else sd_mm
    R = lambda x, sd: sawtooth_autocovariance(x, step, sd)       # noqa: E731
    Rd = R(d, s0)
    return R(d[:, None] - d[None, :], s) - Rd[:, None] - Rd[None, :] + R(0.0, 0.0)


def residual_blocks(spec, scene, target, readings=None) -> tuple:
    """Where each residual of ``target`` comes from: (state, column, component) (n_res,) each,
    in the residual order of :func:`sweep.engine.objective.as_residuals`, and the blocks
    [index array (n_b,)] of residuals sharing one marker column and component (one rounding
    phase), frames in order."""
    n_states, n_obs, _ = scene.measured().shape
    ids = np.arange(n_states * n_obs * 2, dtype=np.float64).reshape(n_states, n_obs, 2)
    flat = as_residuals(spec, scene, target, ids, readings).astype(np.int64)
    state, col, comp = np.unravel_index(flat, (n_states, n_obs, 2))
    key = col * 2 + comp
    order = np.argsort(key, kind="stable")
    cuts = np.flatnonzero(np.diff(key[order])) + 1
    return state, col, comp, np.split(order, cuts)


@dataclass
class FitInterval:
    """A fit's intervals. Physical units: Pa, Pa s, mm, as the grid's axes.

    names (n,) fitted parameters (per-trial offsets each named ``offset_mm``, trial order);
    log (n,) whether the interval is multiplicative (ln coordinates); value (n,) the fit;
    se (n,) standard errors in the fit's coordinates (ln units for log ones), widened by the
    scatter factor where it exceeds 1, inf where not identified; lower, upper (n,) the 95 %
    interval, NaN where not identified; identified (n,) bool; correlation (n, n) (NaN rows and
    columns for the unidentified); singular_values (n,) of the range-scaled Jacobian;
    null_combinations [(n,)] directions (range-scaled coordinates) along which the data do not
    move; fixed_combinations [(n,)] what the data fix beyond the identified parameters: sum_i
    c_i x_i (x the fit coordinates, ln for log parameters; largest |c_i| = 1), combinations of
    unidentified parameters only (a snapshot of a creep: one combination of ln E, ln C_ela,
    ln C_vis, a power law E C_ela^a C_vis^b); fixed_se (k,) each combination's standard error
    (widened as se);
    scatter_factor f (RSS over its expected value under the reading-error model, square
    root; NaN where no residual is left over: as many readings as the rank); rank; step_agreement
    (relative change of the range-scaled J between steps h and h/2, spectral norm); n_residuals;
    reason: '' or why no interval was computed (then everything else is NaN).
    """

    names: tuple
    log: tuple
    value: np.ndarray
    se: np.ndarray = None
    lower: np.ndarray = None
    upper: np.ndarray = None
    identified: np.ndarray = None
    correlation: np.ndarray = None
    singular_values: np.ndarray = None
    null_combinations: list = field(default_factory=list)
    fixed_combinations: list = field(default_factory=list)
    fixed_se: np.ndarray = None
    scatter_factor: float = math.nan
    rank: int = 0
    step_agreement: float = math.nan
    n_residuals: int = 0
    reason: str = ""

    def __post_init__(self):
        n = len(self.names)
        if self.fixed_se is None:
            self.fixed_se = np.full(len(self.fixed_combinations), np.nan)
        for k in ("se", "lower", "upper", "singular_values"):
            if getattr(self, k) is None:
                setattr(self, k, np.full(n, np.nan))
        if self.identified is None:
            self.identified = np.zeros(n, dtype=bool)
        if self.correlation is None:
            self.correlation = np.full((n, n), np.nan)

    @property
    def factor95(self) -> np.ndarray:
        """(n,) exp(1.96 se) for log parameters (the interval is value x/ factor), NaN otherwise."""
        return np.where(np.array(self.log, dtype=bool), np.exp(Z95 * self.se), np.nan)

    @property
    def half95(self) -> np.ndarray:
        """(n,) 1.96 se for linear parameters (value +/- half), NaN for log ones."""
        return np.where(np.array(self.log, dtype=bool), np.nan, Z95 * self.se)


def fit_interval(space: ParameterSpace, spec, params: dict, data_mm=None, readings=None) -> FitInterval:
    """The 95 % intervals of the fit ``params`` (physical values by name; ``joint``: a per-trial
    ``offset_mm`` list) of ``space``'s target, against the scene's data or ``data_mm`` (n_res,)
    in residual order (over the scene's readings, or ``readings`` (n_states, n_obs, 2) bool:
    :func:`sweep.engine.objective.as_residuals`). ``space`` must be in scale 'ln' (its bounds:
    the grid's ranges).

    Cost: one batch of 4 n + 1 points through the engine (n the fitted coordinates)."""
    if space.scale != "ln":
        raise ValueError(f"fit_interval needs a space in scale 'ln', not {space.scale!r}")
    names, log = tuple(space.names), tuple(bool(v) for v in space.log)
    n = space.size
    x = np.asarray(space.scaled(params), dtype=np.float64)
    value = space.physical(x)
    out = FitInterval(names, log, value)
    if n == 0:
        out.reason = "no swept continuous parameter"
        return out
    span = space.span()
    h = INTERVAL_STEP * span
    eye = np.eye(n)
    X = np.vstack([x[None], x + eye * h, x - eye * h, x + eye * h / 2, x - eye * h / 2])
    ev = evaluate(space, spec, X, data_mm, readings)
    if not ev.ok.all():
        bad = int(np.flatnonzero(~ev.ok)[0])
        out.reason = ("the fit itself was not simulated: " if bad == 0 else
                      "a difference step next to the fit was not simulated: ") + ev.reason[bad]
        return out
    R = ev.residuals
    r0 = R[0]
    out.n_residuals = int(r0.size)
    J1 = ((R[1:n + 1] - R[n + 1:2 * n + 1]) / (2 * h[:, None])).T
    J = ((R[2 * n + 1:3 * n + 1] - R[3 * n + 1:]) / h[:, None]).T
    # rank and the pseudo-inverse in coordinates scaled to the grid's ranges (dimensionless), the
    # steps' agreement measured there too (it sets the rank's threshold)
    Ju = J * span[None, :]
    # in the spectral norm: no singular value moves by more than it (Weyl), so one below it is
    # indistinguishable from 0 whatever the data say
    out.step_agreement = float(np.linalg.norm(Ju - J1 * span[None, :], 2) / max(np.linalg.norm(Ju, 2), 1e-300))
    # thin SVD (memory n_res x n, not n_res^2: a video has 1e4 to 1e5 readings); with fewer
    # readings than parameters, zero rows pad it so that V is whole and the missing values are 0
    pad = np.vstack([Ju, np.zeros((max(0, n - Ju.shape[0]), n))])
    U, s, Vt = np.linalg.svd(pad, full_matrices=False)
    U = U[:Ju.shape[0]]
    out.singular_values = s
    rel = max(RANK_REL, out.step_agreement)
    keep = s > rel * s[0] if s[0] > 0 else np.zeros(n, dtype=bool)
    out.rank = int(keep.sum())
    out.null_combinations = [Vt[k] for k in range(n) if not keep[k]]
    ident = np.sum(Vt[keep] ** 2, axis=0) > 1 - 1e-6
    out.identified = ident
    out.fixed_combinations = _fixed_combinations(Vt[keep], ident, span)
    if not keep.any():
        out.reason = "the residuals do not depend on any fitted parameter"
        return out
    M = (Vt[keep].T / s[keep]) @ U[:, keep].T                   # (n, n_res): pinv(Ju)
    scene = spec.scene
    step = scene.reading_step_mm
    state, col, comp, blocks = residual_blocks(spec, scene, space.target, readings)
    disp = ev.displacement[0]                                  # (n_states, n_obs, 2) at the fit
    data = [(b, disp[state[b], col[b], comp[b]], step, "marker") for b in blocks]
    groups = force_groups(spec, scene, space.target, ev.force, readings)
    # eq. (1) at the fit's displacements, then once more with R averaged over how well the fit
    # knows each lag (its linearised prediction error): lags the fit pins (consecutive frames)
    # keep the sawtooth's sharp covariance, lags it knows only to a step or more average it out
    dof = out.n_residuals - out.rank           # residuals left over: none, and no misfit shows
    cov_u, expected = _sandwich(data, Ju, M, None, groups=groups)
    first = _ratio(r0, expected) if dof > 0 else 1.0
    cov_u, expected = _sandwich(data, Ju, M, cov_u * min(max(1.0, first), 1e3) ** 2, r0, groups)
    out.scatter_factor = _ratio(r0, expected) if dof > 0 else math.nan
    widen = max(1.0, out.scatter_factor) if dof > 0 else 1.0
    cov = cov_u * np.outer(span, span) * widen ** 2            # fit coordinates (ln for log ones)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    out.se = np.where(ident, sd, np.inf)
    lo, hi = x - Z95 * sd, x + Z95 * sd
    logv = np.array(log, dtype=bool)
    with np.errstate(over="ignore"):            # an unidentified one's ends are NaN whatever they were
        out.lower = np.where(ident, np.where(logv, np.exp(np.where(logv & ident, lo, 0.0)), lo), np.nan)
        out.upper = np.where(ident, np.where(logv, np.exp(np.where(logv & ident, hi, 0.0)), hi), np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    both = np.outer(ident, ident)
    out.correlation = np.where(both, corr, np.nan)
    with np.errstate(invalid="ignore", over="ignore"):
        out.fixed_se = np.array([math.sqrt(max(float(c @ cov @ c), 0.0)) for c in out.fixed_combinations])
    return out


def _ratio(r, expected) -> float:
    """sqrt(RSS / E[RSS]): the residuals' size against what the reading errors explain (inf where
    they explain none: the readings cannot err, yet the fit misses them)."""
    rss = float(r @ r)
    return math.sqrt(rss / expected) if expected > 0 else (math.inf if rss > 0 else 1.0)


#: a force record longer than this many readings takes its rounding errors as independent in the
#: intervals (its covariance would be n^2 doubles: a 1 kHz load cell over 20 s, 3.2 GB)
MAX_FORCE_BLOCK = 4000


def force_groups(spec, scene, target, force, readings=None) -> list:
    """Each measured load's part of ``target``'s residuals for :func:`_sandwich`: dicts of ``idx``
    (its readings' residual indices, then its profiled scale's), ``records`` [(positions in the load,
    the fit's forces times the weight (mm), the reading step times the weight (mm) or the sd times
    the weight, 'force' | 'force_sd')], ``g`` the mesh error's systematic eps F (mm, F the fit's
    forces) and ``A`` (n_L + 1, n_L), the profiled residuals' response to an error of the
    readings (:func:`sweep.engine.objective.profiled_forces`: -(I - m m^T / D) and (sigma / eps)
    m^T / D, D = m.m + sigma^2 / eps^2); [] without compared forces."""
    if force is None or not force_trials(spec, scene, target):
        return []
    fd, w = scene.forces, scene.force_weight()
    n_m = n_marker_residuals(spec, scene, target, readings)
    ids = np.broadcast_to(np.arange(len(scene.force_series()), dtype=np.float64)[None, :], fd.measured_N.shape)
    which = force_parts(spec, scene, target, ids).astype(np.int64)
    m_N = force_parts(spec, scene, target, force[0])
    n_f = m_N.size
    eps, sigma = force_mesh_epsilon(spec), fd.sigma_N
    q, kind = (fd.reading_step_N * w, "force") if fd.reading_step_N is not None else (sigma * w, "force_sd")
    out = []
    for k, (_, pos) in enumerate(force_loads(spec, scene, target)):
        recs = []
        for j in np.unique(which[pos]):
            local = np.flatnonzero(which[pos] == j)
            big = kind == "force" and local.size > MAX_FORCE_BLOCK      # its rounding taken as independent
            recs.append((local, m_N[pos][local] * w, q / math.sqrt(12.0) if big else q, "force_sd" if big else kind))
        m = m_N[pos]
        if eps > 0:
            D = float(m @ m) + (sigma / eps) ** 2
            A = np.vstack([-(np.eye(pos.size) - np.outer(m, m) / D), (sigma / eps) * m[None, :] / D])
            idx = np.concatenate([n_m + pos, [n_m + n_f + k]])
        else:
            A, idx = -np.eye(pos.size), n_m + pos
        out.append(dict(idx=idx, records=recs, g=eps * m * w, A=A))
    return out


def _sandwich(data, Ju, M, cov_lag, r=None, groups=()) -> tuple:
    """(pinv Sigma pinv^T (n, n) in range-scaled coordinates, E[RSS] mm^2) over the blocks
    ``data`` [(residual indices (n_b,), fitted values (n_b,), reading step (mm, or None:
    independent readings of sigma_marker), 'marker' or 'force')]; a marker block's Sigma by eq.
    (1), a force block's q^2 R(F_j - F_k) (module docstring), R averaged over how well the fit
    knows each lag: the linearised prediction error from ``cov_lag`` (n, n; None: exact lags) and
    the residuals ``r`` (n_res,) mm, where the data put the truth away from the fit (a lag from
    frame 0: the reading's residual; between two frames: the difference of their residuals, small
    where consecutive frames share their error). ``groups``: each measured load's residuals
    (:func:`force_groups`): its readings' covariance C (a block per record, as above for a step
    at one phase: q^2 R(F_j - F_k); independent for sd_N) and the mesh's systematic g g^T, carried
    through the profile of its scale: A (C + g g^T) A^T.
    E[RSS] = tr((I - H) Sigma (I - H)^T) = tr(Sigma) - 2 tr(H Sigma) + tr(Ju^T Ju cov), H = Ju M."""
    n = M.shape[0]
    cov = np.zeros((n, n))
    tr_sigma = tr_h_sigma = 0.0

    def lag_sd(Jb, rb):
        if cov_lag is None:
            return None
        G = Jb @ cov_lag                                      # (n_b, n)
        var = np.einsum("ij,ij->i", G, Jb)
        cross = G @ Jb.T
        return (np.sqrt(np.clip(var, 0.0, None) + rb ** 2),
                np.sqrt(np.clip(var[:, None] + var[None, :] - 2.0 * cross, 0.0, None)
                        + (rb[:, None] - rb[None, :]) ** 2))

    def add(b, C):
        nonlocal cov, tr_sigma, tr_h_sigma
        Jb, Mb = Ju[b], M[:, b]
        cov += Mb @ C @ Mb.T
        tr_sigma += float(np.trace(C))
        tr_h_sigma += float(np.sum((Jb @ Mb) * C.T))            # tr(H_bb C_b)

    for b, d, step, kind in data:                               # marker components, eq. (1)
        add(b, displacement_covariance(d, step, lag_sd(Ju[b], np.zeros(len(b)) if r is None else r[b])))
    for grp in groups:                                          # measured loads
        reads = grp["idx"][:grp["A"].shape[1]]                  # the readings' residuals (not the scale's)
        C = np.outer(grp["g"], grp["g"])                        # the mesh's systematic factor
        for loc, d, step, kind in grp["records"]:
            if kind == "force_sd":
                C[np.ix_(loc, loc)] += np.eye(len(loc)) * step ** 2
                continue
            sd = lag_sd(Ju[reads[loc]], np.zeros(len(loc)) if r is None else r[reads[loc]])
            C[np.ix_(loc, loc)] += sawtooth_autocovariance(d[:, None] - d[None, :], step,
                                                           0.0 if sd is None else sd[1])
        A = grp["A"]
        add(grp["idx"], A @ C @ A.T)
    return cov, tr_sigma - 2.0 * tr_h_sigma + float(np.sum((Ju.T @ Ju) * cov))


def _fixed_combinations(V_kept, identified, span) -> list:
    """The determined directions orthogonal to the identified axes, as fit-coordinate
    coefficients (largest |c| = 1): in range-scaled coordinates u = x / span, a direction v
    fixes v . u = sum v_i x_i / span_i."""
    n = len(identified)
    if V_kept.shape[0] <= int(np.sum(identified)):
        return []
    P = np.eye(n)[:, ~identified]                         # the unidentified axes
    W = V_kept @ P                                        # the determined span, seen on them
    _, sv, Wt = np.linalg.svd(W, full_matrices=False)
    k = V_kept.shape[0] - int(np.sum(identified))
    out = []
    for v in Wt[:k]:
        c = np.zeros(n)
        c[~identified] = v
        c = c / span
        out.append(c / c[np.argmax(np.abs(c))])
    return out


def combination_text(row, names, log) -> str:
    """sum_i c_i x_i as 'ln E + 0.36 ln C_ela - 0.002 nu' (terms with |c| >= 1e-4, small ones
    too: a combination nearly along one axis still involves the others; a unit coefficient
    unwritten)."""
    terms = [(c, ("ln " if lg else "") + n) for c, n, lg in zip(row, names, log) if abs(c) >= 1e-4]
    out = ""
    for k, (c, x) in enumerate(terms):
        mag = "" if abs(abs(c) - 1) < 5e-5 else f"{abs(c):.2g} "
        out += (("-" if c < 0 else "") if k == 0 else (" - " if c < 0 else " + ")) + mag + x
    return out
