"""The fit objective, once: the parameter space, the marker residual vector, its Jacobian, and
the grid-edge test.

Every fit of the package (the refinement of :mod:`sweep.engine.fitting`, the profiles and
sensitivities of :mod:`sweep.analyses.sensitivity` and :mod:`sweep.analyses.hypotheses`, the
Gauss-Newton fits of :mod:`sweep.analyses.timeseries`, the parameter counts of
:mod:`sweep.analyses.compare` and :mod:`sweep.analyses.models`) minimises or differentiates
the residual vector defined here, over a :class:`ParameterSpace` built here.

**Parameters.** The fitted parameters of a grid are its swept continuous axes
(:func:`swept_continuous`: more than one value, numeric, not a mesh size). Moduli and
viscosities (:data:`LOG_PARAMETERS`) are transformed by a logarithm where their lower bound is
positive. A space has one of three *scales*, the coordinates its caller works in:

* ``"unit"``: each coordinate mapped to [0, 1] over its bounds, after the natural log of a log
  parameter (the refinement and the continuous profiles; bounds = the grid's range);
* ``"log10"``: log10 of a log parameter, the others as they are (sensitivity reports are per
  decade);
* ``"ln"``: natural log of a log parameter, the others as they are (the time-series fits:
  95 % factors exp(1.96 SE)).

**Per-trial offsets.** Each trial's weight was set down by hand, so the target ``joint`` gives
every trial its own load offset (a nuisance parameter per trial) while the material is shared:
its space has ``offset_trials`` = the spec's trials and, where the grid sweeps the offset,
one offset coordinate per trial after the shared ones (all named ``offset_mm``); otherwise the
offsets are held per trial (``held['offset_mm']``, a tuple in trial order). Every other target
(``trial_<t>``, ``joint_same_offset``, a scene's published one) has one offset, fitted like
any other parameter or held. A point of a per-trial space is simulated once per trial, at
that trial's offset, and each trial's markers are read from its own run. On a stored grid
the same convention is :func:`min_over_offsets` (each trial's best offset at every material).

**Residuals** (:func:`evaluate`, :func:`residuals`): simulated minus measured marker
displacement, mm, over the target's compared readings, in this order: trial by trial in the
order :func:`target_columns` gives them; within a trial, state (frame) by state, then marker
column in label order, then x before y; readings missing from the data (NaN) are left out.
A scene with measured forces ([forces]) appends its force readings of the target's trials
(:func:`force_parts`: record by record, time by time), each simulated minus measured force times
:meth:`~sweep.engine.model.SceneModel.force_weight` (sigma_marker / sigma_force, mm per N): every
residual is then in units of the marker reading error, so the sum of squares over sigma_marker^2
is the chi-square of markers and forces together, and every least-squares fit, Jacobian and
interval of the package weights each reading by its own error. The force's mesh error, one
unknown scale factor per load (the plan's ``force_mesh_error``), is profiled out of the force
residuals in closed form with its prior (:func:`profiled_forces`, one more residual per load):
generalised least squares, so a record's overall scale weighs only as much as the mesh knows it.

**Jacobians.** :func:`forward_jacobian` (the refinement's: forward differences of step
:data:`FD_STEP` in unit coordinates, stepping inward at an upper bound, one batch of points)
and :func:`central_jacobian` (the analyses': central differences of step ``h`` per coordinate,
optionally checked against step h/2 in the same batch: the h/2 Jacobian is returned with the
largest relative change). :func:`jacobian` is the central one of :func:`residuals`.

**Grid edges** (:func:`edges`): whether a fitted value sits on its grid axis' edge, compared in
the unit scale (log for moduli and viscosities), within ``rel`` of the axis' range.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .evaluate import STATUS_OK, evaluate_points, rms_max

#: moduli and viscosities: fitted in log (where their lower bound is positive)
LOG_PARAMETERS = ("E", "C", "C_ela", "C_vis")
#: mesh sizes: never fitted or analysed as continuous parameters
MESH_SIZES = ("nx", "ny", "nz")
#: the coordinates a space can work in (see the module docstring)
SCALES = ("unit", "log10", "ln")
#: forward-difference step of the refinement's Jacobian, in unit coordinates (1e-6 of an axis' range)
FD_STEP = 1e-6
#: a fitted value within this fraction of its axis' range (unit scale) of an end is on the grid's edge
EDGE_REL = 1e-3


def _cols(labels, trial, markers):
    return [c for c, (t, m) in enumerate(labels) if t == trial and m in markers]


def target_columns(spec, scene, target):
    """{trial: marker columns} compared for a target (``spec`` a spec or its stored JSON)."""
    labels = scene.labels()
    if target.startswith("trial_"):
        t = int(target.split("_")[1])
        return {t: _cols(labels, t, spec["markers"])}
    pub = scene.scene.published
    if pub is not None and target == pub["target"]:
        return {pub["trial"]: scene.published_columns()}
    return {t: _cols(labels, t, spec["markers"]) for t in spec["trials"]}


def trial_columns(scene, trial):
    """Every marker column of ``trial`` (compared or not): where a per-trial run's markers go."""
    return _cols(scene.labels(), trial, scene.markers)


def swept_continuous(axes: dict, exclude=()) -> list:
    """The names of a grid's swept continuous parameters, in axis order: more than one value,
    numeric, not a mesh size (:data:`MESH_SIZES`) nor in ``exclude``."""
    return [n for n, v in axes.items() if len(v) > 1 and not isinstance(v[0], str)
            and n not in MESH_SIZES and n not in exclude]


@dataclass(frozen=True)
class ParameterSpace:
    """The coordinates of a fit and their transforms (plain data: tuples only).

    names (n,) : the parameter of each coordinate; per-trial offsets are the last
        ``len(offset_trials)`` coordinates, each named ``offset_mm``.
    lower, upper (n,) : physical bounds (Pa, Pa s, mm, ...).
    log (n,) : whether the coordinate is the logarithm of the parameter.
    scale : one of :data:`SCALES`.
    offset_trials : the trials run each at its own offset (target ``joint``); () for one offset.
    held : ((name, value), ...) the parameters held fixed (categorical ones, unswept or
        excluded ones; with per-trial offsets held, ``offset_mm`` a tuple in trial order).
    target : the fit target whose compared readings the residual covers.
    """

    names: tuple
    lower: tuple
    upper: tuple
    log: tuple
    scale: str = "unit"
    offset_trials: tuple = ()
    held: tuple = ()
    target: str = "joint_same_offset"

    def __post_init__(self):
        if self.scale not in SCALES:
            raise ValueError(f"scale {self.scale!r}: one of {SCALES}")
        if not len(self.names) == len(self.lower) == len(self.upper) == len(self.log):
            raise ValueError("names, lower, upper and log need one entry per coordinate")

    # -- construction
    @classmethod
    def of_grid(cls, axes: dict, target: str, trials, start: dict | None = None, scale: str = "unit",
                exclude=(), hold_offsets: bool = False) -> "ParameterSpace":
        """The space of a grid's swept continuous parameters (bounds: the axes' ranges) for
        ``target``, held values from ``start`` (physical values of every axis; for ``joint``
        a per-trial ``offset_mm`` list). ``exclude``: swept parameters held at ``start``
        instead; ``hold_offsets``: the ``joint`` target's per-trial offsets held at ``start``'s.
        """
        swept = swept_continuous(axes, exclude)
        per_trial = target == "joint"
        shared = [n for n in swept if not (per_trial and n == "offset_mm")]
        fit_offsets = per_trial and "offset_mm" in swept and not hold_offsets
        names = shared + (["offset_mm"] * len(trials) if fit_offsets else [])
        lower = [float(min(axes[n])) for n in names]
        upper = [float(max(axes[n])) for n in names]
        log = [n in LOG_PARAMETERS and lo > 0 for n, lo in zip(names, lower)]
        held = []
        if start is not None:
            for n in axes:
                if n in shared:
                    continue
                v = start[n]
                if n == "offset_mm" and per_trial:
                    if fit_offsets:
                        continue
                    held.append((n, tuple(float(o) for o in np.broadcast_to(np.atleast_1d(v), (len(trials),)))))
                else:
                    held.append((n, v[0] if isinstance(v, (list, tuple)) else v))
        return cls(tuple(names), tuple(lower), tuple(upper), tuple(log), scale,
                   tuple(trials) if per_trial else (), tuple(held), target)

    @classmethod
    def of_names(cls, names, lower, upper, scale: str, log_names=LOG_PARAMETERS, target="joint_same_offset",
                 held: dict | None = None) -> "ParameterSpace":
        """A space of named parameters with physical bounds, one offset (no grid)."""
        log = tuple(n in log_names for n in names)
        return cls(tuple(names), tuple(float(v) for v in lower), tuple(float(v) for v in upper), log, scale,
                   (), tuple((held or {}).items()), target)

    # -- facts
    @property
    def size(self) -> int:
        """The number of fitted coordinates (per-trial offsets counted per trial)."""
        return len(self.names)

    @property
    def base(self) -> dict:
        """The held parameters as a dict."""
        return dict(self.held)

    @property
    def n_shared(self) -> int:
        """Coordinates before the per-trial offsets."""
        return self.size - (len(self.offset_trials) if self.fits_offsets_per_trial else 0)

    @property
    def fits_offsets_per_trial(self) -> bool:
        """Whether the per-trial offsets are coordinates (else held, or one offset)."""
        return bool(self.offset_trials) and "offset_mm" in self.names

    def scaled_bounds(self):
        """(lower (n,), upper (n,)) in this space's coordinates."""
        if self.scale == "unit":
            return np.zeros(self.size), np.ones(self.size)
        return self._forward(np.asarray(self.lower)), self._forward(np.asarray(self.upper))

    def span(self) -> np.ndarray:
        """(n,) the coordinates' ranges (upper - lower scaled bounds)."""
        lo, hi = self.scaled_bounds()
        return hi - lo

    # -- transforms
    def _logs(self):
        logv = np.array(self.log, dtype=bool)
        lo, hi = np.array(self.lower, dtype=float), np.array(self.upper, dtype=float)
        tlo = np.where(logv, np.log(np.where(logv, lo, 1)), lo)
        thi = np.where(logv, np.log(np.where(logv, hi, 1)), hi)
        return logv, tlo, thi

    def _forward(self, v):
        """Physical values (n,) -> log10 or ln coordinates (not 'unit')."""
        if self.scale == "log10":
            return np.array([np.log10(x) if lg else float(x) for x, lg in zip(v, self.log)])
        return np.array([math.log(x) if lg else float(x) for x, lg in zip(v, self.log)])

    def scaled(self, params: dict) -> np.ndarray:
        """Physical parameters -> coordinates (n,); ``params`` by name (``offset_mm`` a per-trial
        list where the space fits one offset per trial). 'unit': clipped to [0, 1]."""
        v = [params[n] for n in self.names[:self.n_shared]]
        if self.fits_offsets_per_trial:
            v += list(np.atleast_1d(params["offset_mm"]))
        if self.scale != "unit":
            return self._forward(v)
        logv, tlo, thi = self._logs()
        return np.clip((np.where(logv, np.log(np.where(logv, v, 1)), v) - tlo) / (thi - tlo), 0.0, 1.0)

    def physical(self, X) -> np.ndarray:
        """Coordinates X (..., n) -> physical values (..., n). 'unit': X clipped to [0, 1] first."""
        X = np.asarray(X, dtype=np.float64)
        if self.scale == "unit":
            logv, tlo, thi = self._logs()
            v = tlo + np.clip(X, 0, 1) * (thi - tlo)
            return np.where(logv, np.exp(np.where(logv, v, 0.0)), v)     # exp only of log coordinates
        out = np.array(X, dtype=np.float64)
        for i, lg in enumerate(self.log):          # column by column, as each caller did before
            if lg:
                out[..., i] = 10.0 ** X[..., i] if self.scale == "log10" else np.exp(X[..., i])
        return out

    def physical_dict(self, X) -> dict:
        """Coordinates X (..., n) -> {name: array (...)} (one offset: no per-trial coordinates)."""
        v = self.physical(X)
        return {n: v[..., i] for i, n in enumerate(self.names)}

    def points(self, X) -> tuple:
        """Coordinates X (m, n) -> (engine points {name: (m * per,)}, per): ``per`` points per
        row, one per offset trial (row-major: row 0's trials first), else one."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        m = len(X)
        v = self.physical(X)
        per = max(len(self.offset_trials), 1)
        pts = {}
        for n, val in self.held:
            if n == "offset_mm" and self.offset_trials:
                continue
            pts[n] = np.array([val] * (m * per), dtype=object if isinstance(val, str) else float)
        for i, n in enumerate(self.names[:self.n_shared]):
            pts[n] = np.repeat(v[:, i], per) if per > 1 else v[:, i].astype(np.float64)
        if self.offset_trials:
            offs = v[:, self.n_shared:] if self.fits_offsets_per_trial else \
                np.broadcast_to(np.array(self.base["offset_mm"], dtype=float), (m, per))
            pts["offset_mm"] = np.asarray(offs, dtype=float).reshape(-1)
        return pts, per


@dataclass(frozen=True)
class Evaluation:
    """What :func:`evaluate` gives for m coordinate rows.

    residuals (m, n_res) mm in the module's order, NaN rows where ``ok`` is false;
    displacement (m, n_states, n_obs, 2) mm, each trial's columns from its own run (per-trial
    offsets; other columns NaN there); runs (m, per, n_states, n_obs, 2) every run as simulated;
    ok (m,) the engine simulated every run of the row and every residual is finite;
    reason (m,) the engine's reason of the first refused run ('' where ok).
    """

    residuals: np.ndarray
    displacement: np.ndarray
    runs: np.ndarray
    ok: np.ndarray
    reason: tuple
    force: np.ndarray | None = None     # (m, n_force_times, n_series) N, each record's trial's run; None: no forces


def as_residuals(spec, scene, target, marker_mm, readings=None) -> np.ndarray:
    """Per-marker values ``marker_mm`` (..., n_states, n_obs, 2) (a marker error, a displacement)
    -> (..., n_res): ``target``'s readings in the residual order (trial by trial, state, marker
    column, x/y; readings missing from the scene's data left out). ``spec``: a spec or its stored
    JSON. ``readings`` (n_states, n_obs, 2) bool: which readings exist, instead of the scene's
    data (a design check counts every frame of the marker file as read)."""
    meas = scene.measured()
    have = np.isfinite(meas) if readings is None else np.asarray(readings, dtype=bool)
    marker_mm = np.asarray(marker_mm)
    parts = [marker_mm[..., c, :][..., have[:, c, :]]
             for c in target_columns(spec, scene, target).values()]
    return np.concatenate(parts, axis=-1) if parts else np.empty(marker_mm.shape[:-3] + (0,))


def force_trials(spec, scene, target) -> list:
    """The trials whose force records a target compares (none for a published target: it
    compares markers only)."""
    pub = scene.scene.published
    if scene.forces is None or (pub is not None and target == pub["target"]):
        return []
    return list(target_columns(spec, scene, target))


def force_parts(spec, scene, target, force_N, readings=None) -> np.ndarray:
    """Per-record forces ``force_N`` (..., n_force_times, n_series) (N) -> (..., n_fres): the
    target's force readings in residual order (record by record in storage order, then time),
    unweighted; ``readings`` (n_force_times, n_series) bool instead of the scene's."""
    force_N = np.asarray(force_N, dtype=np.float64)
    trials = force_trials(spec, scene, target)
    if not trials:
        return np.empty(force_N.shape[:-2] + (0,))
    have = np.isfinite(scene.measured_force()) if readings is None else np.asarray(readings, dtype=bool)
    parts = [force_N[..., :, j][..., have[:, j]] for j, (t, _) in enumerate(scene.force_series()) if t in trials]
    return np.concatenate(parts, axis=-1) if parts else np.empty(force_N.shape[:-2] + (0,))


def n_marker_residuals(spec, scene, target, readings=None) -> int:
    """How many of a target's residuals are marker readings (the force readings follow them)."""
    return as_residuals(spec, scene, target, np.zeros(scene.measured().shape), readings).size


def force_mesh_epsilon(spec) -> float:
    """The plan's relative force mesh error (``force_mesh_error``), 0 where none is stated."""
    d = spec.data if hasattr(spec, "data") else spec
    eps = (d.get("force_mesh_error") or {}).get("relative")
    return float(eps) if eps is not None and np.isfinite(eps) and eps > 0 else 0.0


def force_loads(spec, scene, target, readings=None) -> list:
    """[(load, positions (n_L,) in :func:`force_parts` order)]: each measured load's readings of the
    target, loads sorted."""
    trials = force_trials(spec, scene, target)
    if not trials:
        return []
    series = scene.force_series()
    ids = np.broadcast_to(np.arange(len(series), dtype=np.float64)[None, :], scene.measured_force().shape)
    which = force_parts(spec, scene, target, ids, readings).astype(np.int64)
    load = np.array([series[j][1] for j in which], dtype=object)
    return [(ld, np.flatnonzero(load == ld)) for ld in sorted(set(load))]


def profiled_forces(model_N, data_N, loads, eps: float, sigma_N: float) -> np.ndarray:
    """Force residuals (..., n_f + n_loads) N of the model's forces ``model_N`` against the readings
    ``data_N`` (..., n_f) (:func:`force_parts` order), the force mesh error ``eps`` taken as each
    load's unknown scale factor 1 + delta with prior N(0, eps^2), profiled out in closed form:
    delta = m.(y - m) / (m.m + sigma^2 / eps^2), residuals (1 + delta) m - y, and one per load,
    delta sigma / eps. Their squares over sigma^2 sum to r^T (sigma^2 I + eps^2 m m^T)^-1 r (r = m - y):
    generalised least squares with the mesh's systematic along the model's own force, so the
    record's overall scale weighs only as much as the mesh knows it and its shape fully. ``eps``
    0: the plain residuals m - y (n_f)."""
    m = np.asarray(model_N, dtype=np.float64)
    y = np.asarray(data_N, dtype=np.float64)
    r = m - y
    if eps <= 0:
        return r
    out, prior = r.copy(), []
    for _, pos in loads:
        mp = m[..., pos]
        # summed along the row (no BLAS product): a point's value is the same in any batch
        delta = -(mp * r[..., pos]).sum(axis=-1) / ((mp * mp).sum(axis=-1) + (sigma_N / eps) ** 2)
        out[..., pos] = r[..., pos] + delta[..., None] * mp
        prior.append(delta * (sigma_N / eps))
    return np.concatenate([out, np.stack(prior, axis=-1)], axis=-1)


def residual_vector(spec, scene, target, marker_mm, force_model=None, readings=None, force_readings=None,
                    force_data=None):
    """Marker residuals ``marker_mm`` (..., n_states, n_obs, 2) and the model's per-record forces
    ``force_model`` (..., n_force_times, n_series) N -> (..., n_res) in the residual order: the
    markers' (:func:`as_residuals`), then the forces' against the readings (``force_data`` (n_f,) N
    in :func:`force_parts` order, default the scene's), the mesh's scale profiled out
    (:func:`profiled_forces`: n_f readings and one entry per load), times the scene's force
    weight (mm per N)."""
    R = as_residuals(spec, scene, target, marker_mm, readings)
    if not force_trials(spec, scene, target):
        return R
    m = force_parts(spec, scene, target, force_model, force_readings)
    y = force_parts(spec, scene, target, scene.measured_force(), force_readings) if force_data is None else force_data
    Rf = profiled_forces(m, y, force_loads(spec, scene, target, force_readings), force_mesh_epsilon(spec),
                         scene.forces.sigma_N) * scene.force_weight()
    return np.concatenate([np.broadcast_to(R, Rf.shape[:-1] + R.shape[-1:]), Rf], axis=-1)


def readings_vector(spec, scene, target, marker_mm, force_N=None, readings=None, force_readings=None):
    """The readings themselves (or a model's), (..., n_m + n_f): marker values ``marker_mm`` as
    :func:`as_residuals` orders them, then the forces ``force_N`` (N, :func:`force_parts` order)
    times the force weight: what ``data_mm`` of :func:`evaluate` holds."""
    R = as_residuals(spec, scene, target, marker_mm, readings)
    if not force_trials(spec, scene, target):
        return R
    return np.concatenate([R, force_parts(spec, scene, target, force_N, force_readings) * scene.force_weight()],
                          axis=-1)


def measured_vector(space, spec) -> np.ndarray:
    """The scene's measured readings (n_m + n_f,) of the target: displacements (mm), then forces
    times the force weight (mm per N) (:func:`readings_vector`)."""
    sc = spec.scene
    return readings_vector(spec, sc, space.target, sc.measured(), sc.measured_force())


def evaluate(space: ParameterSpace, spec, X, data_mm=None, readings=None, force_readings=None) -> Evaluation:
    """Simulate the coordinate rows X (m, n) through the engine (``evaluate_points`` with the
    spec's scene, mesh and integrator) and form their residual vectors against the scene's data
    or ``data_mm`` (n_res,) in residual order (its readings: those the scene has, or
    ``readings`` / ``force_readings`` as in :func:`residual_vector`)."""
    scene = spec.scene
    X = np.atleast_2d(np.asarray(X, dtype=np.float64))
    m = len(X)
    pts, per = space.points(X)
    res = evaluate_points(spec.data, pts, crosscheck=False)      # the grid has checked the exact path
    runs = res["disp_mm"].reshape((m, per) + res["disp_mm"].shape[1:])
    status = np.asarray(res["status"]).reshape(m, per)
    reasons = np.asarray(res.get("reason", [""] * (m * per)), dtype=object).reshape(m, per)
    if space.offset_trials:
        disp = np.full(runs.shape[:1] + runs.shape[2:], np.nan)
        for i, t in enumerate(space.offset_trials):
            c = trial_columns(scene, t)
            disp[:, :, c] = runs[:, i][:, :, c]
    else:
        disp = runs[:, 0]
    force = None
    if "force_N" in res:
        fr = res["force_N"].reshape((m, per) + res["force_N"].shape[1:])
        if space.offset_trials:         # each record from its own trial's run
            force = np.full(fr.shape[:1] + fr.shape[2:], np.nan)
            for i, t in enumerate(space.offset_trials):
                js = [j for j, (tt, _) in enumerate(scene.force_series()) if tt == t]
                force[:, :, js] = fr[:, i][:, :, js]
        else:
            force = fr[:, 0]
    if data_mm is None:
        if readings is not None or force_readings is not None:
            raise ValueError("readings other than the scene's need the data they hold (data_mm)")
        R = residual_vector(spec, scene, space.target, disp - scene.measured()[None], force)
    else:
        # data_mm: readings in the order of readings_vector (markers, then forces times the weight)
        data = np.asarray(data_mm, dtype=np.float64)
        n_m = n_marker_residuals(spec, scene, space.target, readings)
        Rm = as_residuals(spec, scene, space.target, disp, readings) - data[:n_m]
        if force_trials(spec, scene, space.target):
            R = residual_vector(spec, scene, space.target, np.zeros(disp.shape), force, readings, force_readings,
                                force_data=data[n_m:] / scene.force_weight())
            R[:, :n_m] = Rm
        else:
            R = Rm
    ok = np.all(status == STATUS_OK, axis=1) & np.all(np.isfinite(R), axis=1)
    R = np.where(ok[:, None], R, np.nan)
    reason = tuple("" if ok[k] else next((str(reasons[k, i]) for i in range(per) if status[k, i] != STATUS_OK),
                                         "a residual is not finite") for k in range(m))
    return Evaluation(R, disp, runs, ok, reason, force)


def residuals(space: ParameterSpace, spec, X, data_mm=None) -> np.ndarray:
    """Residual vectors (m, n_res) mm of the coordinate rows X (m, n); NaN rows: not simulated."""
    return evaluate(space, spec, X, data_mm).residuals


def forward_jacobian(rows, x, r0, step: float = FD_STEP, upper: float = 1.0, lower: float = 0.0) -> np.ndarray:
    """d r / d x (n_res, n) by one-sided differences of ``step``: forward, or inward (-step) where
    x + step would pass ``upper``; ``rows(X (k, n)) -> (k, n_res)`` evaluates one batch (NaN rows: points
    the engine refuses), ``r0`` (n_res,) the residual at x.

    A coordinate whose step lands on a refused point (a finite-strain solve that fails, a marker
    that leaves the object) is stepped the other way, in one more batch of those coordinates only:
    next to such a boundary the difference is taken on the side that has a solution. Before, the
    refused point's stand-in residual (:data:`sweep.engine.fitting.REFUSED_RESIDUAL_MM`) entered the
    difference, a column of 1e9 mm per unit that froze the trust region (Table I's three-element
    joint fit in finite strain: gradient norm 3.6e9, radius 5e-9). A coordinate refused on both sides
    gets a zero column: the iteration holds it where it is."""
    x = np.asarray(x, dtype=float)
    h = np.where(x + step <= upper, step, -step)
    R = np.array(rows(x[None] + np.diag(h)), dtype=float)
    refused = ~np.isfinite(R).all(axis=1)
    back = np.flatnonzero(refused & (x - h >= lower) & (x - h <= upper))
    if back.size:
        h[back] = -h[back]
        R[back] = rows(x[None] + np.diag(h)[back])
        refused = ~np.isfinite(R).all(axis=1)
    J = np.empty((np.size(r0), x.size))
    for i in range(x.size):
        J[:, i] = 0.0 if refused[i] else (R[i] - r0) / h[i]
    return J


def central_jacobian(rows, x, h, check: bool = False):
    """d r / d x (n_res, n) by central differences of step ``h`` (n,) in one batch of 2n rows
    (``rows(X (k, n)) -> (k, n_res)``). With ``check``, the batch also holds the steps h/2 and
    the h/2 Jacobian is returned with the largest relative change between the two (max over
    entries / max |J|): small where the step is clear of both truncation and round-off."""
    x = np.asarray(x, dtype=np.float64)
    h = np.asarray(h, dtype=np.float64)
    n = x.size
    pts = [x + np.diag(h), x - np.diag(h)] + ([x + np.diag(h / 2), x - np.diag(h / 2)] if check else [])
    R = np.asarray(rows(np.concatenate(pts)), dtype=np.float64)
    J = ((R[:n] - R[n:2 * n]) / (2 * h[:, None])).T
    if not check:
        return J
    J2 = ((R[2 * n:3 * n] - R[3 * n:]) / h[:, None]).T
    return J2, float(np.abs(J - J2).max() / max(np.abs(J2).max(), 1e-300))


def jacobian(space: ParameterSpace, spec, x, h=None, check: bool = False, data_mm=None):
    """The central-difference Jacobian (n_res, n) of :func:`residuals` at x, mm per coordinate
    unit; ``h`` (n,) default 1e-3 of each coordinate's range (see :func:`central_jacobian`)."""
    h = 1e-3 * space.span() if h is None else h
    return central_jacobian(lambda X: residuals(space, spec, X, data_mm), x, h, check)


def grid_metric(f, spec, scene, target):
    """Per-point metric (n_points,) of a single-offset target over an open result file's grid
    (its stored errors, or computed from its displacements in slabs); inf where not ok."""
    ok = f["points/status"][:] == STATUS_OK
    if target in f["errors"]:
        m = f[f"errors/{target}/{'rms_mm' if spec['metric'] == 'rms' else 'max_mm'}"][:]
    else:                                        # computed from displacements, in slabs
        meas = f["markers/measured_mm"][:]
        cols = sum(target_columns(spec, scene, target).values(), [])
        d = f["sim/displacement_mm"]
        m = np.empty(d.shape[0])
        for a in range(0, d.shape[0], 65536):
            r = d[a:a + 65536][:, :, cols, :] - meas[None][:, :, cols, :]
            rms, mx = rms_max(r.reshape(r.shape[0], -1), axis=-1)
            m[a:a + 65536] = rms if spec["metric"] == "rms" else mx
    return np.where(ok & np.isfinite(m), m, np.inf)


def min_over_offsets(metric, axes: dict) -> tuple:
    """A grid's per-trial offset on the grid itself: ``metric`` (n_points,) of one trial over
    the grid (C order of ``axes``) minimized over the ``offset_mm`` axis at every combination of
    the other axes. Returns (minimum (n_rest,), grid index of the minimizing point (n_rest,)),
    n_rest the other axes' combinations in C order (first offset on ties)."""
    names = list(axes)
    shape = [len(axes[n]) for n in names]
    ax = names.index("offset_mm")
    m = np.asarray(metric).reshape(shape)
    best = np.argmin(m, axis=ax)
    value = np.take_along_axis(m, np.expand_dims(best, ax), ax).squeeze(ax).ravel()
    # the grid index of the point at offset 0 of every other combination, and the offset's stride
    reduced = [k for i, k in enumerate(shape) if i != ax]
    coords = list(np.unravel_index(np.arange(int(np.prod(reduced))), reduced))
    base = np.ravel_multi_index(tuple(coords[:ax] + [0] + coords[ax:]), shape)
    return value, base + best.ravel() * int(np.prod(shape[ax + 1:]))


def edges(axes: dict, params: dict, rel: float = EDGE_REL) -> list:
    """[(name, 'lower' | 'upper', value)] of swept continuous parameters whose value in ``params``
    (per-trial offsets: each of the list) sits on its grid axis' edge: within ``rel`` of the
    axis' range of an end, in the unit scale (log for moduli and viscosities with a positive
    lower end). A fit there may be limited by the grid, not the data: widen that axis."""
    out = []
    for n in swept_continuous(axes):
        vals = axes[n]
        lo, hi = min(vals), max(vals)
        tr = np.log if n in LOG_PARAMETERS and lo > 0 else (lambda x: x)
        for v in np.atleast_1d(params[n]):
            if tr(v) <= tr(lo) + rel * (tr(hi) - tr(lo)):
                out.append((n, "lower", float(v)))
            elif tr(v) >= tr(hi) - rel * (tr(hi) - tr(lo)):
                out.append((n, "upper", float(v)))
    return out
