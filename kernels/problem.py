"""An FE problem (mesh, material-independent operators, constraints, loads) and its batched solve.

:class:`FEProblem` holds everything that parameter points share: the element
matrices, the lumped mass, the constraint schedule and the loads, and a cache of
KKT factorizations keyed by (constraint phase, B matrix). :func:`simulate`
integrates a batch of material parameter points through it.
"""
from __future__ import annotations

import copy
from collections import OrderedDict
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import scipy.linalg as sla
import scipy.sparse.linalg as spl
from threadpoolctl import ThreadpoolController

from .constraints import ConstraintSchedule, Load
from .elements import ConnectionOperator, lumped_mass
from .integrators import (DYN_ELASTIC, DYN_VISCO, N_BLOCKS, QS_ELASTIC, QS_FLOW,
                          QS_MAXWELL, RK4_IMAG_LIMIT, RK4_REAL_LIMIT, Coefficients, Operators,
                          Phase, Segment, StepGuard, _equilibrium, _rhs, _rk4_segment,
                          rk4_stable_steps, workspace)
from .kkt import KKTFactorization, StaticKKT, nested_dissection_order
from .materials import MaterialBatch
from .mesh import TriMesh
from .subspace import (MAX_CANCELLATION, POINT_TOL, ReducedBatch, ReducedGuard, ReducedSegment, _expand, _kkt,
                       _rk4_reduced_segment, build_basis, worthwhile)

FORMS = ("dynamic", "quasi_static")
#: finite strain: a point whose explicit RK4 diverges is run again at twice the steps, this many times,
#: before it counts as unstable. Its step comes from small strain's rates, and a spring that stiffens
#: (neo-Hookean in compression) can need a smaller one: the MR bar's three-element point at a 5 mm push
#: diverges at 1x the steps and converges at 2x. A collapse of the material stays unstable. When a point is
#: lost does not tell the two apart: the MR bar's 6 mm push is lost at t = 3, 2, 2 s at 1x, 2x, 4x the
#: steps, a time that has converged with the step, and is ok at 8x (the stiffened spring's stability
#: limit, not a collapse). A retry past max_steps is not run.
FINITE_STEP_RETRIES = 2

#: factorizations one problem keeps (least recently used dropped first) beyond this many bytes
#: of factors: a continuous refinement over nu makes one per value, and a 3D one holds 100s of MB
KKT_CACHE_BYTES = 1 << 30
#: static factorizations kept per problem (the exact path's, one per Poisson ratio and phase)
STATIC_CACHE = 16
#: invariant-subspace bases kept per problem (one per system, Poisson ratio, end time and load set:
#: a grid's nu values times its load positions), least recently used dropped first
SUBSPACE_CACHE = 64
#: ... and at most this many bytes of them
SUBSPACE_BYTES = 256 << 20
#: bytes of reduced operators (points x r x r x phases) one reduced sub-batch holds
REDUCED_BYTES = 64 << 20


_BLAS = []


def _one_blas_thread():
    """A context with one BLAS thread; the controller (which reads the loaded libraries) made once."""
    if not _BLAS:
        _BLAS.append(ThreadpoolController())
    return _BLAS[0].limit(limits=1)


class UnstableError(RuntimeError):
    """A run diverged (NaN/inf or growth past the divergence limit)."""


class FEProblem:
    """The material-independent part of a simulation.

    Parameters
    ----------
    mesh : TriMesh or TetMesh
    thickness : float or None
        Out-of-plane thickness h (m), > 0, of a 2D mesh; None for a 3D (TetMesh) mesh.
    density : float
        Mass density rho (kg/m^3), > 0 (needed by the dynamic form only).
    schedule : ConstraintSchedule
        The constraint sets and when each is active. Every set must restrain the
        rigid-body motions.
    loads : sequence of Load
        External nodal forces f0 phi(t) (N).
    """

    def __init__(self, mesh: TriMesh, thickness: float, density: float,
                 schedule: ConstraintSchedule, loads=()):
        self.mesh = mesh
        self.thickness = None if thickness is None else float(thickness)
        self.density = float(density)
        self.mass = lumped_mass(mesh, thickness, density)
        self.connection = ConnectionOperator(mesh, thickness)
        self.J_lam, self.J_mu = self.connection.assembled()
        self.schedule = schedule
        self.loads = tuple(loads)
        self._check_loads()
        for _, cs in schedule.phases:
            cs.check_restrains(mesh)
            for g in cs.groups:
                if not np.all(np.isfinite(g.b0)):
                    raise ValueError(f"constraint {g.name!r}: target b0 must be finite")
        self.size = float(np.ptp(mesh.nodes, axis=0).max())
        self._kkt: OrderedDict = OrderedDict()
        self._static: OrderedDict = OrderedDict()     # StaticKKT by (phase, ratio): the exact path's
        self._made = [0]                    # a list: shared with every with_loads copy
        self._kappa: dict = {}
        # SubspaceBasis (or None) by (kind, ratio, t_end, loads): shared with every with_loads copy, so a
        # sweep's chunks at one load position build it once
        self._subspace: OrderedDict = OrderedDict()
        # 3D: SuperLU's MMD ordering is slow and fill-heavy there; METIS nested dissection
        # (2D keeps SuperLU's ordering, and so its results to the bit)
        self._dof_order = nested_dissection_order(mesh) if mesh.dim == 3 else None
        self._finite = []                   # the finite-strain operator, made on first use (shared by copies)

    @property
    def n_factorizations(self) -> int:
        """KKT factorizations made so far (shared with every :meth:`with_loads` copy)."""
        return self._made[0]

    def nbytes(self) -> int:
        """Memory held by the problem's operators and cached factorizations (bytes)."""
        c = self.connection
        arrays = [c.J_lam, c.J_mu, self.mass, *c.csr, self.J_lam.data, self.J_mu.data]
        return int(sum(a.nbytes for a in arrays) + sum(k.nbytes for k in self._kkt.values())
                   + sum(k.nbytes for k in self._static.values())
                   + sum(b.nbytes for b in self._subspace.values() if b is not None))

    def finite_operator(self):
        """The mesh's reference gradients and measures for finite strain (:class:`kernels.finite.FiniteOperator`),
        made once and shared with every :meth:`with_loads` copy."""
        if not self._finite:
            from .finite import FiniteOperator

            self._finite.append(FiniteOperator(self.mesh, 1.0 if self.thickness is None else self.thickness))
        return self._finite[0]

    def with_loads(self, loads) -> "FEProblem":
        """The same problem with other loads; operators and the KKT cache are shared, not copied."""
        other = copy.copy(self)
        other.loads = tuple(loads)
        other._check_loads()
        return other

    def _check_loads(self):
        for ld in self.loads:
            if not isinstance(ld, Load):
                raise TypeError("loads must be kernels.constraints.Load objects")
            if ld.f0.shape[0] != self.mesh.n_dofs or not np.all(np.isfinite(ld.f0)):
                raise ValueError(f"load {ld.name!r}: f0 must be finite with {self.mesh.n_dofs} rows")

    # -- shared operators ---------------------------------------------------
    def stiffness(self, ratio: float) -> sp.csr_matrix:
        """J^mu + ratio J^lambda: the stiffness at mu = 1, lambda = ratio (N/m per Pa)."""
        return (self.J_mu + ratio * self.J_lam).tocsr()

    def kkt(self, phase: int, base: str, ratio: float = 0.0) -> KKTFactorization:
        """The KKT factorization of one constraint phase, made once and cached.

        base 'mass': B = M (dynamic form); base 'stiffness': B = J^mu + ratio J^lambda.
        """
        key = (phase, base, ratio if base == "stiffness" else 0.0)
        if key in self._kkt:
            self._kkt.move_to_end(key)
            return self._kkt[key]
        B = sp.diags(self.mass) if base == "mass" else self.stiffness(ratio)
        f = KKTFactorization(B, self.schedule.phases[phase][1].A, self._dof_order)
        self._kkt[key] = f
        self._made[0] += 1
        # bounded: drop the least recently used (a dropped one is made again, bit for bit, if needed)
        while len(self._kkt) > 1 and sum(k.nbytes for k in self._kkt.values()) > KKT_CACHE_BYTES:
            self._kkt.popitem(last=False)
        return f

    def release_kkt(self) -> None:
        """Drop the RK4 factorizations made so far (the static ones of :meth:`static_kkt` stay): a
        problem the exact path serves needs them only for its one RK4 cross-check. Shared with
        every :meth:`with_loads` copy."""
        self._kkt.clear()

    def static_kkt(self, phase: int, ratio: float) -> StaticKKT:
        """``[[J^mu + ratio J^lambda, -A], [-A^T, 0]]`` of one constraint phase for a few static
        solves (:class:`~kernels.kkt.StaticKKT`), made once per (phase, ratio) and cached (the
        last :data:`STATIC_CACHE` of them: a refinement visits ever new Poisson ratios)."""
        key = (phase, ratio)
        if key in self._static:
            self._static.move_to_end(key)
            return self._static[key]
        f = StaticKKT(self.stiffness(ratio), self.schedule.phases[phase][1].A, self._dof_order)
        self._static[key] = f
        self._made[0] += 1
        while len(self._static) > STATIC_CACHE:
            self._static.popitem(last=False)
        return f

    def subspace_basis(self, kind: int, ratio: float, t_end: float, phase_of):
        """The invariant subspace of the quasi-static state (:func:`kernels.subspace.build_basis`) of
        system ``kind`` at Lame ratio ``ratio`` up to ``t_end``, built once and cached; None where it
        does not close. ``phase_of(p)`` gives phase p's operators and factors."""
        key = (int(kind), float(ratio), float(t_end), self._loads_key())
        if key in self._subspace:
            self._subspace.move_to_end(key)
            return self._subspace[key]
        # one BLAS thread: the basis comes from numpy's products and SVD, and each subspace point's bits
        # inherit it, so it must not depend on the thread count (workers run one, a process may run many)
        with _one_blas_thread():
            basis = build_basis(self, kind, ratio, t_end, phase_of)
        self._subspace[key] = basis
        while len(self._subspace) > 1 and (len(self._subspace) > SUBSPACE_CACHE or sum(
                b.nbytes for b in self._subspace.values() if b is not None) > SUBSPACE_BYTES):
            self._subspace.popitem(last=False)
        return basis

    def _loads_key(self) -> tuple:
        """The loads' identity: names, profiles and a digest of each f0 (a subspace holds their
        directions, and :meth:`with_loads` copies share the cache)."""
        import hashlib

        return tuple((ld.name, tuple(map(float, ld.profile.times)), tuple(map(float, ld.profile.values)),
                      hashlib.blake2b(np.ascontiguousarray(ld.f0).tobytes(), digest_size=16).hexdigest())
                     for ld in self.loads)

    def kappa_max(self, ratio: float) -> float:
        """Largest eigenvalue of M^-1 (J^mu + ratio J^lambda) (1/s^2 per Pa), unconstrained."""
        if ratio not in self._kappa:
            d = 1.0 / np.sqrt(self.mass)
            S = sp.diags(d) @ self.stiffness(ratio) @ sp.diags(d)
            if S.shape[0] <= 1500:
                val = sla.eigvalsh(S.toarray(), subset_by_index=[S.shape[0] - 1, S.shape[0] - 1])[0]
            else:
                val = spl.eigsh(S, k=1, which="LA", return_eigenvectors=False, tol=1e-6)[0]
            self._kappa[ratio] = float(val)
        return self._kappa[ratio]

    def n_points_of_data(self):
        """Number of parameter points that per-point loads / targets were built for (or None)."""
        n = None     # a single column (n_dofs, 1) is shared by every point
        for ld in self.loads:
            if ld.f0.ndim == 2 and ld.f0.shape[1] > 1:
                n = ld.f0.shape[1]
        for _, cs in self.schedule.phases:
            for g in cs.groups:
                if g.b0.ndim == 2 and g.b0.shape[1] > 1:
                    n = g.b0.shape[1]
        return n

    # -- time-dependent data of one segment --------------------------------
    def load_at(self, t: float, cols: np.ndarray):
        """f(t) and df/dt (n_dofs, len(cols)) (N, N/s)."""
        P = len(cols)
        f = np.zeros((self.mesh.n_dofs, P))
        fd = np.zeros_like(f)
        for ld in self.loads:
            f0 = ld.f0[:, cols] if ld.f0.ndim == 2 and ld.f0.shape[1] > 1 else ld.f0.reshape(-1, 1)
            f += f0 * ld.profile(t)
            fd += f0 * ld.profile.slope(t)
        return f, fd

    def target_at(self, phase: int, t: float, cols: np.ndarray):
        cs = self.schedule.phases[phase][1]
        m = cs.n_constraints
        b = np.zeros((m, len(cols)))
        bd = np.zeros_like(b)
        r = 0
        for g in cs.groups:
            mg = g.A.shape[1]
            b0 = g.b0[:, cols] if g.b0.ndim == 2 and g.b0.shape[1] > 1 else g.b0.reshape(-1, 1)
            b[r:r + mg] = b0 * g.profile(t)
            bd[r:r + mg] = b0 * g.profile.slope(t)
            r += mg
        return b, bd

    def breakpoints(self, t_end: float) -> np.ndarray:
        ks = list(self.schedule.kinks())
        for ld in self.loads:
            ks += list(ld.profile.kinks())
        ks = np.array([k for k in ks if 0.0 < k < t_end] + [0.0, t_end])
        return np.unique(ks)


@dataclass
class SimulationResult:
    """Output of :func:`simulate` for n_points parameter points.

    Attributes
    ----------
    t : (n_out,) output times (s).
    u : (n_out, n_obs, n_points) observed displacements (m); NaN for unstable points.
    status : (n_points,) 'ok', 'unstable' (diverged) or 'refused' (too many steps).
    reason : list of str, why a point is not ok ('' if ok).
    kind : (n_points,) system solved (see kernels.integrators.KIND_NAMES).
    dt : (n_points,) RK4 step used (s) (nan where no time stepping is needed).
    dt_stable : (n_points,) estimated RK4 stability limit (s).
    spectral_radius : (n_points,) estimated max |eigenvalue| (1/s), CSM included.
    omega : (n_points,) CSM gain (1/s).
    drift : (n_points,) max constraint residual |A^T u - b| over all steps (m).
    n_steps : (n_points,) number of RK4 steps taken.
    subspace_dim : (n_points,) size r of the invariant subspace RK4 ran in (0: the full state); see
        :mod:`kernels.subspace`.
    reaction : (n_out, n_reactions, n_points) the forces of the constraint groups named in
        ``reactions`` (N): each the sum of its group's multipliers, the force the constraint applies
        to the body along its constrained directions (for nodes pushed along one axis, the total
        along +axis); 0 where the group is not active; NaN for unstable points.
    """

    t: np.ndarray
    u: np.ndarray
    status: np.ndarray
    reason: list
    kind: np.ndarray
    dt: np.ndarray
    dt_stable: np.ndarray
    spectral_radius: np.ndarray
    omega: np.ndarray
    drift: np.ndarray
    n_steps: np.ndarray
    subspace_dim: np.ndarray | None = None
    reaction: np.ndarray | None = None

    def __post_init__(self):
        if self.subspace_dim is None:
            self.subspace_dim = np.zeros(np.asarray(self.status).shape[0], dtype=np.int64)
        if self.reaction is None:
            self.reaction = np.zeros((np.size(self.t), 0, np.asarray(self.status).shape[0]))

    @property
    def ok(self) -> np.ndarray:
        return self.status == "ok"


def system_kind(materials: MaterialBatch, form: str) -> np.ndarray:
    """Which system of kernels.integrators each point needs (n_points,) int."""
    k, eta, alpha, g, c2 = materials.part_coefficients()
    P = materials.n_points
    if form == "dynamic":
        return np.full(P, DYN_ELASTIC if materials.model == "elastic" else DYN_VISCO)
    if materials.model == "elastic":
        return np.full(P, QS_ELASTIC)
    # a part with no stiffness, viscosity or gain (the lambda part at nu = 0) carries nothing and does not
    # make a flowing model a Maxwell one (it did: the three-element model at nu = 0 ran as Maxwell)
    present = (k != 0) | (eta != 0) | (g != 0)
    flow = np.all((eta != 0) | ~present, axis=0)       # the lambda part's eta < 0 at nu < 0 flows too
    return np.where(flow, QS_FLOW, QS_MAXWELL)


def _ratio(num, den):
    # 12 significant digits: points of one Poisson ratio share a factorization even though
    # lambda/mu computed from different E differ in the last bits.
    return float(f"{num / den:.12g}")


def stability(problem: FEProblem, materials: MaterialBatch, form: str, t_end: float, omega=None):
    """Per-point RK4 stability estimate: (kind, dt_stable, spectral_radius, omega).

    Modal estimate. With one Poisson ratio per point, M^-1 K, M^-1 C and the
    internal-variable couplings share eigenvectors, so every mode obeys a
    3x3 ODE in (u, v, w) with modal stiffness kappa in (0, kappa_max]; the
    spectrum is scanned over kappa. Quasi-static forms have mesh-independent rates:
    k_a/c1_a (three-element retardation), alpha_a (Maxwell relaxation). The CSM
    adds the double eigenvalue -omega (eq. 7). omega defaults to half the
    physical spectral radius (so the CSM never sets the step), at least 1/t_end.
    """
    k, eta, alpha, g, c2 = materials.part_coefficients()
    kind = system_kind(materials, form)
    P = materials.n_points
    # physical eigenvalues, (P, n_eig) padded with zeros (a zero imposes nothing)
    phys = np.zeros((P, 144), dtype=np.complex128)
    ratio_k = np.array([_ratio(k[0, q], k[1, q]) if k[1, q] > 0 else 0.0 for q in range(P)])
    ratio_e = np.array([_ratio(eta[0, q], eta[1, q]) if eta[1, q] > 0 else 0.0 for q in range(P)])
    dyn = (kind == DYN_ELASTIC) | (kind == DYN_VISCO)
    kap_k = np.zeros(P)
    kap_e = np.zeros(P)
    if dyn.any():
        cache = {r: problem.kappa_max(r) for r in np.unique(np.concatenate([ratio_k[dyn], ratio_e[dyn]]))}
        kap_k = np.array([cache.get(r, 0.0) if d else 0.0 for r, d in zip(ratio_k, dyn)])
        kap_e = np.array([cache.get(r, 0.0) if d else 0.0 for r, d in zip(ratio_e, dyn)])
        kap_k = np.where(k[1] > 0, kap_k, kap_e)
        kap_e = np.where(eta[1] > 0, kap_e, kap_k)
    q = np.flatnonzero(kind == DYN_ELASTIC)
    phys[q, 0] = 1j * np.sqrt(kap_k[q] * k[1, q])
    q = np.flatnonzero(kind == DYN_VISCO)
    if q.size:
        scale = np.geomspace(1e-6, 1.0, 48)
        Mm = np.zeros((q.size, scale.size, 3, 3))
        Mm[:, :, 0, 1] = 1.0
        Mm[:, :, 1, 1] = -(kap_e[q] * eta[1, q])[:, None] * scale
        Mm[:, :, 1, 2] = -kap_k[q][:, None] * scale
        Mm[:, :, 2, 1] = g[1, q][:, None]
        Mm[:, :, 2, 2] = -alpha[1, q][:, None]
        phys[q] = np.linalg.eigvals(Mm).reshape(q.size, -1)
    q = np.flatnonzero(kind == QS_FLOW)
    with np.errstate(divide="ignore", invalid="ignore"):      # an absent part (eta = g = 0) adds no rate
        phys[q, :2] = -(alpha[:, q] + np.where(eta[:, q] != 0, g[:, q] / eta[:, q], 0.0)).T
    q = np.flatnonzero(kind == QS_MAXWELL)
    phys[q, :2] = -alpha[:, q].T
    rho_phys = np.abs(phys).max(axis=1)
    if omega is None:
        om = np.maximum(0.5 * rho_phys, 1.0 / t_end)
    else:
        om = np.broadcast_to(np.asarray(omega, dtype=np.float64), (P,)).copy()
        if not np.all(np.isfinite(om)) or np.any(om < 0):
            raise ValueError(f"omega (CSM gain, 1/s) must be finite and >= 0, got {omega}")
    csm = np.isin(kind, (DYN_ELASTIC, DYN_VISCO, QS_FLOW))
    spec = np.concatenate([phys, np.where(csm, -om, 0.0)[:, None]], axis=1)
    rho = np.abs(spec).max(axis=1)
    dt_stable = np.where(kind == QS_ELASTIC, np.inf, rk4_stable_steps(spec))
    return kind, dt_stable, rho, om


def _ladder(dt):
    """Round a step down onto a half-octave ladder 2^(k/2) s, so that a point's step
    depends on the point alone and never on which others share its batch."""
    return 2.0 ** (np.floor(2.0 * np.log2(dt)) / 2.0)


def simulate(problem: FEProblem, materials: MaterialBatch, t_out, form: str = "quasi_static",
             *, dt=None, omega=None, observe=None, on_unstable: str = "raise",
             safety: float = 0.5, divergence_limit: float | None = None,
             enforce_stability: bool = True, max_steps: int = 1_000_000,
             substeps: int = 1, subspace: bool = True, reactions=(), kinematics: str = "small",
             hyperelastic: str = "svk", newton: str = "auto") -> SimulationResult:
    """Integrate a batch of parameter points through ``problem`` with fixed-step RK4.

    Parameters
    ----------
    problem : FEProblem
    materials : MaterialBatch
        n_points material parameter sets of one model.
    t_out : array_like (n_out,)
        Output times (s), >= 0, strictly increasing; the run ends at t_out[-1].
    form : {'quasi_static', 'dynamic'}
        Inertia-free form of each model, or the paper's eq. (9).
    dt : float, optional
        RK4 step (s). Refused if above any point's stability limit. Default:
        ``safety`` x the limit, rounded down onto a half-octave ladder. Steps are
        shortened to land on every load/constraint kink and output time. The default
        step is chosen for stability, not accuracy: on the homogeneous three-element block
        of ``tests/test_materials.py`` (E 15 kPa, C_ela 6e3, C_vis 5e4 Pa s) it is off by
        7.5e-3 of the peak strain in creep and 1.1e-2 in creep and recovery at
        ``safety = 0.5``, and 2.8e-4 / 4.1e-4 at 0.25 (the quasi-static Maxwell model
        is exact: its strain is linear in time). The sweep engine chooses its step for a
        stated marker error (``sweep.engine.choices.choose_time_step``).
    omega : float or (n_points,), optional
        CSM gain (1/s), eqs. (7)-(9). Default: see :func:`stability`.
    observe : sparse (n_obs, n_dofs), optional
        Output operator (e.g. marker interpolation); default the full u.
    on_unstable : {'raise', 'flag'}
        Raise :class:`UnstableError`, or return the point with status 'unstable'
        and NaN displacements.
    divergence_limit : float, optional
        |u| (m) beyond which a run counts as diverged; default the object's size.
    enforce_stability : bool
        Refuse a ``dt`` above the estimated limit (default). False runs it anyway, for
        studies of where the method fails; divergence is still detected and reported.
    max_steps : int
        Points that would need more RK4 steps are not run: status 'refused', with the
        estimated step count in the reason (stiff internal variables, or the dynamic
        form of a realistic material).
    substeps : int
        Every step (after the shortening onto kinks and output times) is split into this
        many equal ones: ``substeps = 2`` halves every step exactly, which step-halving
        error estimates need (halving ``dt`` alone does not, where the output times
        already cut the steps).
    subspace : bool
        Integrate the quasi-static systems in their invariant subspace where it closes and pays
        (:mod:`kernels.subspace`): the same RK4 steps, the same discrete solution to round-off, at
        O(r^2) a step. False: always the full state (benchmarks, the cross-check).
    reactions : sequence of str
        Constraint group names (:class:`~kernels.constraints.ConstraintGroup` ``name``; groups of
        one name are summed) whose forces are returned in ``reaction``: at every output time the
        multipliers lam of the system's own KKT solve there (``K u - A lam = f`` quasi-static
        elastic and Maxwell; the velocity-level solve of the flowing forms, the CSM's correction
        included; ``M dv/dt - A lam = f - K u`` dynamic), one extra solve per output time.
    kinematics : {'small', 'finite'}
        Small strain (the seed paper's models), or total-Lagrangian finite strain
        (:mod:`kernels.finite`, :mod:`kernels.finite_solve`): Green-Lagrange strain and second
        Piola-Kirchhoff stress, the same forms, steps and KKT factorizations; never the subspace.
    hyperelastic : {'svk', 'neo_hookean'}
        The springs' law in finite strain: St. Venant-Kirchhoff (the paper's lambda and mu on (E, S); for
        the viscous models the Lame-part law on (E, S)) or compressible neo-Hookean (for the viscous
        models the same rate equations driven by the neo-Hookean stress: docs/three_element_model.md
        section 5; one Poisson ratio for all their elements).
    newton : {'auto', 'modified', 'newton'}
        How the inertia-free finite-strain forms solve equilibrium (:mod:`kernels.finite_solve`).
        A point whose solve does not converge gets status 'failed' with the reason.
    """
    from .finite import HYPERELASTIC, KINEMATICS
    from .finite_solve import MAX_HALVINGS, MAX_MODIFIED, MAX_NEWTON, MAX_SUBSOLVES, NEWTON_METHODS, NEWTON_TOL

    if kinematics not in KINEMATICS:
        raise ValueError(f"kinematics must be one of {KINEMATICS}, got {kinematics!r}")
    if hyperelastic not in HYPERELASTIC:
        raise ValueError(f"hyperelastic must be one of {tuple(HYPERELASTIC)}, got {hyperelastic!r}")
    if newton not in NEWTON_METHODS:
        raise ValueError(f"newton must be one of {NEWTON_METHODS}, got {newton!r}")
    if form not in FORMS:
        raise ValueError(f"form must be one of {FORMS}, got {form!r}")
    if on_unstable not in ("raise", "flag"):
        raise ValueError("on_unstable must be 'raise' or 'flag'")
    t_out = np.atleast_1d(np.asarray(t_out, dtype=np.float64))
    if (t_out.ndim != 1 or not np.all(np.isfinite(t_out)) or t_out[0] < 0
            or np.any(np.diff(t_out) <= 0)):
        raise ValueError("t_out must be finite, >= 0 and strictly increasing (s)")
    t_end = float(t_out[-1])
    if t_end <= 0:
        raise ValueError("t_out must end after t = 0")
    if not (0 < safety <= 1):
        raise ValueError(f"safety must be in (0, 1], got {safety}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps}")
    substeps = int(substeps)
    P = materials.n_points
    n_data = problem.n_points_of_data()
    if n_data is not None and n_data != P:
        raise ValueError(f"per-point loads/targets were built for {n_data} points, materials has {P}")
    kind, dt_stable, rho, om = stability(problem, materials, form, t_end, omega)
    if dt is not None:
        dt = float(dt)
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive step (s), got {dt}")
        bad = np.flatnonzero(dt > dt_stable)
        if bad.size and enforce_stability:
            q = bad[np.argmin(dt_stable[bad])]
            raise ValueError(
                f"dt = {dt:.4g} s exceeds the RK4 stability limit dt_max = {dt_stable[q]:.4g} s of "
                f"point {q} (spectral radius {rho[q]:.4g} 1/s; RK4 is stable to |z| = "
                f"{RK4_REAL_LIMIT:.4f} on the negative real axis and {RK4_IMAG_LIMIT:.4f} on the "
                f"imaginary axis); {bad.size} point(s) affected"
            )
        dts = np.where(kind == QS_ELASTIC, np.nan, dt)
    else:
        dts = np.where(kind == QS_ELASTIC, np.nan, _ladder(np.minimum(safety * dt_stable, t_end)))
    est_steps = np.where(np.isnan(dts), 0, substeps * np.ceil(t_end / np.where(np.isnan(dts), 1.0, dts)))
    refused = est_steps > max_steps
    if refused.any() and on_unstable == "raise":
        q = int(np.flatnonzero(refused)[0])
        raise ValueError(f"point {q} would need about {est_steps[q]:.3g} RK4 steps (dt = {dts[q]:.3g} s, "
                         f"stability limit {dt_stable[q]:.3g} s, spectral radius {rho[q]:.3g} 1/s) "
                         f"> max_steps = {max_steps}")
    limit = problem.size if divergence_limit is None else float(divergence_limit)
    k, eta, alpha, g, c2 = materials.part_coefficients()
    n_obs = problem.mesh.n_dofs if observe is None else observe.shape[0]
    u_out = np.empty((t_out.size, n_obs, P))
    reactions = tuple(reactions)
    unknown = sorted(set(reactions) - {g.name for _, cs in problem.schedule.phases for g in cs.groups})
    if unknown:
        raise ValueError(f"reactions {unknown}: no constraint group of that name")
    from .exact import reaction_rows
    react = ReactionOutput(reaction_rows(problem.schedule, reactions),
                           np.zeros((t_out.size, len(reactions), P))) if reactions else None
    unstable = np.zeros(P, dtype=np.bool_)
    drift = np.zeros(P)
    n_steps = np.zeros(P, dtype=np.int64)
    sub_dim = np.zeros(P, dtype=np.int64)
    failed = np.zeros(P, dtype=np.bool_)
    retried = np.zeros(P, dtype=np.int64)          # finite strain: the step halvings a diverging point got
    lost_at = np.full(P, np.inf)                   # ... the time (s) its last run was lost at
    capped = np.zeros(P, dtype=np.bool_)           # ... not run again: max_steps
    # batch key: system, B-matrix ratio, step
    ratio = np.empty(P)
    for q in range(P):
        if kind[q] == QS_FLOW:
            ratio[q] = _ratio(eta[0, q], eta[1, q])
        elif kind[q] in (QS_MAXWELL, QS_ELASTIC):
            ratio[q] = _ratio(k[0, q], k[1, q])
        else:
            ratio[q] = 0.0
    keys = {}
    for q in range(P):
        if refused[q]:
            continue
        keys.setdefault((int(kind[q]), ratio[q], float(np.nan_to_num(dts[q], nan=-1.0))), []).append(q)
    for (kd, r, h), cols in sorted(keys.items()):
        cols = np.array(cols)
        s = eta[1, cols] if kd == QS_FLOW else (k[1, cols] if kd in (QS_MAXWELL, QS_ELASTIC)
                                                else np.ones(cols.size))
        coef = Coefficients(*(np.ascontiguousarray(a) for a in
                              (k[:, cols], eta[:, cols], alpha[:, cols], g[:, cols], s, om[cols])))
        outputs = BatchOutputs(u_out, unstable, drift, n_steps, react)
        batch = BatchInputs(problem, kd, r, cols, coef)
        if kinematics == "finite":
            from .finite_solve import run_finite_batch

            run_finite_batch(batch, h, t_out, observe, limit, outputs, substeps, hyperelastic=hyperelastic,
                             newton=newton, failed=failed, lost_at=lost_at)
            for k_retry in range(1, FINITE_STEP_RETRIES + 1 if kd != QS_ELASTIC else 1):
                lost = unstable[cols]
                capped[cols[lost]] = est_steps[cols[lost]] * 2 ** k_retry > max_steps
                pos = np.flatnonzero(lost & ~capped[cols])
                if pos.size == 0:
                    break
                again = cols[pos]
                unstable[again], n_steps[again], drift[again] = False, 0, 0.0
                run_finite_batch(batch.take(pos), h, t_out, observe, limit, outputs, substeps * 2 ** k_retry,
                                 hyperelastic=hyperelastic, newton=newton, failed=failed, lost_at=lost_at)
                retried[again] = k_retry
            continue
        if subspace:
            cols = _run_reduced(batch, h, t_out, observe, limit, outputs, substeps, sub_dim)
            if cols.size == 0:
                continue
            batch = batch.take(np.searchsorted(batch.cols, cols))
        _run_batch(batch, h, t_out, observe, limit, outputs, substeps)
    status = np.where(refused, "refused", np.where(unstable, "unstable",
                                                   np.where(failed, "failed", "ok"))).astype(object)
    reason = [f"refused: would need about {est_steps[q]:.3g} RK4 steps (dt = {dts[q]:.3g} s, stability "
              f"limit {dt_stable[q]:.3g} s, spectral radius {rho[q]:.3g} 1/s) > max_steps = {max_steps}"
              if refused[q] else
              (f"left small strain: the equilibrium |u| exceeded {limit:.3g} m (the divergence limit, "
               "default the object's size): the material is too soft for this load"
               if np.isnan(dts[q]) and kinematics == "small" else
               f"diverged or left small strain: |u| became non-finite or exceeded {limit:.3g} m "
               f"(the divergence limit, default the object's size) with dt = {dts[q]:.4g} s "
               f"(estimated stable limit {dt_stable[q]:.4g} s)" if kinematics == "small" else
               f"diverged or inverted: in finite strain |u| became non-finite or exceeded {limit:.3g} m (the "
               "divergence limit, default the object's size), or some cell turned inside out (det F <= 0: the "
               "material collapsed under this load" + (", which St. Venant-Kirchhoff does in compression; "
                                                       "neo-Hookean resists it)" if hyperelastic == "svk"
                                                       else ")")
               + (f"; lost at t = {lost_at[q]:.4g} s" if np.isfinite(lost_at[q]) else "")
               + (f", also with {2 ** retried[q]} x the RK4 steps" if retried[q] else "")
               + (f" (not run at {2 ** (retried[q] + 1)} x: it would need more than max_steps = {max_steps})"
                  if capped[q] else "")) if unstable[q] else
              (f"failed: the finite-strain equilibrium (newton = {newton!r}) did not converge to "
               f"{NEWTON_TOL:g} of |u| within {MAX_NEWTON if newton == 'newton' else MAX_MODIFIED} iterations, "
               f"nor with the load increment halved up to {MAX_HALVINGS} times in {MAX_SUBSOLVES} solves (a limit "
               "point of the load path, an inverted cell, or a load the material cannot carry)")
              if failed[q] else "" for q in range(P)]
    gone = unstable | refused | failed
    u_out[:, :, gone] = np.nan
    reaction = react.value if react is not None else None
    if reaction is not None:
        reaction[:, :, gone] = np.nan
    if on_unstable == "raise" and (unstable | failed).any():
        q = int(np.flatnonzero(unstable | failed)[0])
        raise UnstableError(f"point {q} of {P}: {reason[q]}")
    return SimulationResult(t_out, u_out, status, reason, kind, dts, dt_stable, rho, om,
                            drift, n_steps, sub_dim, reaction)


class BatchInputs:
    """Everything one batch of points hands to the jitted kernels, built once per phase.

    Points of one batch share the system ``kind``, the KKT matrix (``ratio``) and
    the step. ``phase(k)`` gives (KKT factorization, :class:`~kernels.integrators.Phase`:
    operators, factors and work arrays) of constraint phase k, cached; ``segment(k, t)``
    the loads and targets (value and slope, a :class:`~kernels.integrators.Segment`) at
    the start t of a segment.
    """

    def __init__(self, problem: FEProblem, kind: int, ratio: float, cols: np.ndarray,
                 coef: Coefficients):
        self.problem, self.kind, self.ratio, self.cols, self.coef = problem, kind, ratio, cols, coef
        self.base = "mass" if kind in (DYN_ELASTIC, DYN_VISCO) else "stiffness"
        self.n_blocks = max(N_BLOCKS[kind], 1)
        self._phases = {}
        self._ops = {}

    def take(self, positions) -> "BatchInputs":
        """The same batch for its points at ``positions`` (indices into ``cols``)."""
        return BatchInputs(self.problem, self.kind, self.ratio, self.cols[positions],
                           Coefficients(*(np.ascontiguousarray(a[..., positions]) for a in self.coef)))

    def _operators(self, phase: int) -> Operators:
        if phase not in self._ops:
            A = self.problem.schedule.phases[phase][1].A.tocsc()
            A.sort_indices()
            self._ops[phase] = Operators(*self.problem.connection.csr, A.indptr.astype(np.int64),
                                         A.indices.astype(np.int64), A.data.astype(np.float64))
        return self._ops[phase]

    def factors(self, phase: int) -> Phase:
        """Phase k's operators and KKT factors with empty work arrays, for callers that bring their
        own (the subspace's batched applications): no batch-wide work arrays made for nothing."""
        kkt = self.problem.kkt(phase, self.base, self.ratio)
        return Phase(self._operators(phase), kkt.lu, workspace(self.n_blocks, 0, 0, 0))

    def phase(self, phase: int):
        if phase not in self._phases:
            kkt = self.problem.kkt(phase, self.base, self.ratio)
            ops = self._operators(phase)
            n, m = self.problem.mesh.n_dofs, ops.a_ptr.size - 1
            work = workspace(self.n_blocks, n, m, self.cols.size)
            self._phases[phase] = (kkt, Phase(ops, kkt.lu, work))
        return self._phases[phase]

    def segment(self, phase: int, t: float) -> Segment:
        f, fd = self.problem.load_at(t, self.cols)
        b, bd = self.problem.target_at(phase, t, self.cols)
        return Segment(f, fd, b, bd)


class ReactionOutput(NamedTuple):
    """Where :func:`simulate` gathers the named constraint groups' forces."""

    rows: list             # per phase (n_reactions, m_phase): sums each group's multipliers
    value: np.ndarray      # (n_out, n_reactions, P) the forces (N)


class BatchOutputs(NamedTuple):
    """The arrays :func:`simulate` fills, over all P points; each batch writes its columns."""

    u: np.ndarray          # (n_out, n_obs, P) displacements at the output times (m)
    unstable: np.ndarray   # (P,) bool
    drift: np.ndarray      # (P,) largest constraint residual |A^T u - b| (m)
    n_steps: np.ndarray    # (P,) int64 RK4 steps taken
    reaction: ReactionOutput | None = None


def _record_reaction(batch: BatchInputs, out: BatchOutputs, i: int, phase: int, t: float, Y, solved: bool):
    """The named groups' forces at output ``i`` (time t, constraint phase ``phase``) from the full
    state Y (n_blocks, n, P) of the batch's points: the multipliers of the KKT solve the system
    makes at that state (``solved``: the equilibrium solve of QS_MAXWELL / QS_ELASTIC was just made
    in the phase's work arrays), scaled back by the point's KKT scale."""
    if out.reaction is None:
        return
    kd, coef = batch.kind, batch.coef
    _, ph = batch.phase(phase)
    n = batch.problem.mesh.n_dofs
    if not solved:
        seg = batch.segment(phase, t)
        if kd in (QS_MAXWELL, QS_ELASTIC):
            _equilibrium(ph, coef, seg, 0.0, Y[0], Y[-1], kd == QS_MAXWELL, np.empty((n, batch.cols.size)))
        else:
            _rhs(kd, 0.0, Y, np.empty_like(Y), ph, coef, seg)
    lam = ph.work.rhs[n:] * coef.scale[None, :]
    out.reaction.value[i][:, batch.cols] = out.reaction.rows[phase] @ lam


def _run_batch(batch: BatchInputs, h, t_out, observe, limit, out: BatchOutputs, substeps=1):
    """Integrate one batch (one system, KKT matrix and step h (s)) to the output times."""
    problem, kd, cols, coef = batch.problem, batch.kind, batch.cols, batch.coef
    P = cols.size
    n = problem.mesh.n_dofs
    t_end = float(t_out[-1])
    bps = np.unique(np.concatenate([problem.breakpoints(t_end), t_out]))
    Y = np.zeros((batch.n_blocks, n, P))
    guard = StepGuard(limit, np.zeros(P, dtype=np.bool_), np.zeros(P))
    uns = guard.unstable
    out_index = {float(t): i for i, t in enumerate(t_out)}

    def record(t, phase):
        i = out_index.get(float(t))
        if i is None:
            return
        if kd in (QS_MAXWELL, QS_ELASTIC):
            _, ph = batch.phase(phase)
            u = np.empty((n, P))
            _equilibrium(ph, coef, batch.segment(phase, t), 0.0, Y[0], Y[-1],
                         kd == QS_MAXWELL, u)
            # the same small-strain limit as the integrated forms: an equilibrium is not
            # stepped, so it is checked where it is computed (E -> 0 gives |u| -> infinity)
            uns[:] |= ~(np.abs(u).max(axis=0) <= limit)
            _record_reaction(batch, out, i, phase, t, Y, True)
        else:
            u = Y[0]
            _record_reaction(batch, out, i, phase, t, Y, False)
        out.u[i][:, cols] = u if observe is None else observe @ u

    sched = problem.schedule
    for t_a, t_b in zip(bps[:-1], bps[1:]):
        phase = sched.active(t_a)
        record(t_a, phase)
        if kd == QS_ELASTIC:
            continue
        kkt, ph = batch.phase(phase)
        seg = batch.segment(phase, t_a)
        if kd in (DYN_ELASTIC, DYN_VISCO):
            # A prescribed velocity that jumps (start or end of a ramp, a constraint switched
            # on) is an impulse: project v onto A^T v = db/dt with the M-weighted projection,
            # the same KKT matrix, so the CSM is left only integration error to correct.
            A = problem.schedule.phases[phase][1].A
            dv, _ = kkt.solve(np.zeros((n, P)), (A.T @ Y[1]) - seg.b_rate)
            Y[1] += dv
        # at least one step: a breakpoint within 1e-9 h of an output time leaves a sliver that
        # ceil(.. - 1e-9) would give no step (and a 0 / 0 step size)
        steps = substeps * max(1, int(np.ceil((t_b - t_a) / h - 1e-9)))
        _rk4_segment(kd, Y, (t_b - t_a) / steps, steps, ph, coef, seg, guard)
        out.n_steps[cols] += steps
        if uns.all():      # every point diverged: nothing left worth integrating
            break
    record(t_end, sched.active(t_end))
    out.unstable[cols] = uns
    out.drift[cols] = guard.drift


def _segments(problem, t_out, h, substeps):
    """(t_a, t_b, steps) of every segment a batch of step h (s) integrates, in order."""
    t_end = float(t_out[-1])
    bps = np.unique(np.concatenate([problem.breakpoints(t_end), t_out]))
    return [(a, b, substeps * max(1, int(np.ceil((b - a) / h - 1e-9)))) for a, b in zip(bps[:-1], bps[1:])]


def _run_reduced(batch: BatchInputs, h, t_out, observe, limit, out: BatchOutputs, substeps, sub_dim):
    """Integrate the batch's points in the invariant subspace where it closes, pays and holds for
    them (:mod:`kernels.subspace`); returns the columns left for the full state (all of them where
    the subspace does not apply)."""
    problem, kd, cols = batch.problem, batch.kind, batch.cols
    if kd not in (QS_FLOW, QS_MAXWELL) or problem.n_points_of_data() is not None:
        return cols
    t_end = float(t_out[-1])
    segs = _segments(problem, t_out, h, substeps)
    steps = sum(s for _, _, s in segs)
    n_pieces = problem.breakpoints(t_end).size - 1
    n_phases = len({problem.schedule.active(t) for t in problem.breakpoints(t_end)[:-1]})
    if not worthwhile(steps, n_pieces, n_phases):
        return cols
    basis = problem.subspace_basis(kd, batch.ratio, t_end, batch.factors)
    if basis is None:
        return cols
    r = basis.dim
    per = max(1, int(REDUCED_BYTES // (8 * r * max(r, 1) * n_phases)))
    left = []
    for s0 in range(0, cols.size, per):
        idx = np.arange(s0, min(cols.size, s0 + per))
        sub = batch.take(idx)
        with _one_blas_thread():       # batch-independent bits (see subspace_basis)
            red = ReducedBatch(basis, sub, kd)
        keep = (red.resid <= POINT_TOL) & (red.cancellation <= MAX_CANCELLATION)
        left.append(cols[idx][~keep])
        if keep.any():
            if not keep.all():        # the points the basis does not hold go to the full state only
                sub = sub.take(np.flatnonzero(keep))
                red = red.take(keep)
            _integrate_reduced(sub, red, segs, t_out, observe, limit, out)
            sub_dim[sub.cols] = r
    return np.concatenate(left) if left else cols[:0]


def _integrate_reduced(batch: BatchInputs, red, segs, t_out, observe, limit, out: BatchOutputs):
    """:func:`_run_batch` on the reduced state (P, r): the same segments, steps and guards; the
    state is expanded (Y = V a) only at the output times."""
    problem, kd, cols = batch.problem, batch.kind, batch.cols
    basis = red.basis
    V = basis.V
    nb_, n, r = V.shape
    P = cols.size
    a = np.zeros((P, r))
    unstable = np.zeros(P, dtype=np.bool_)
    drift = np.zeros(P)
    n_steps = np.zeros(P, dtype=np.int64)
    out_index = {float(t): i for i, t in enumerate(t_out)}
    Vu = np.ascontiguousarray(V[0])
    # (n_obs, 1, r): the observation of the basis' displacement block, once (not n x r per output)
    obs_V = None if observe is None else np.ascontiguousarray((observe @ Vu)[:, None, :])

    def record(t, phase):
        i = out_index.get(float(t))
        if i is None:
            return
        if out.reaction is not None:      # the forces from the full state, expanded (one solve)
            Yf = np.empty((nb_, n, P))
            _expand(V, a * red.scale, Yf)
            _record_reaction(batch, out, i, phase, t, Yf, False)
        if kd != QS_MAXWELL and observe is not None:
            # the observed displacements straight from the reduced state: (observe Vu) (scale a)
            u_obs = np.empty((obs_V.shape[0], 1, P))
            _expand(obs_V, a * red.scale, u_obs)
            out.u[i][:, cols] = u_obs[:, 0]
            return
        if kd == QS_MAXWELL:
            out.u[i][:, cols] = _maxwell_output(batch, red, phase, t, a * red.scale, observe, limit, unstable)
            return
        Y = np.empty((nb_, n, P))
        _expand(V, a * red.scale, Y)
        u = Y[0]
        out.u[i][:, cols] = u if observe is None else observe @ u

    sched = problem.schedule
    for t_a, t_b, steps in segs:
        phase = sched.active(t_a)
        record(t_a, phase)
        g0, g1 = red.forcing_at(t_a)
        # the drift's targets (QS_MAXWELL imposes A^T u = b exactly and tracks none)
        b, bd = problem.target_at(phase, t_a, cols) if kd != QS_MAXWELL else (np.zeros((0, P)),) * 2
        _rk4_reduced_segment(a, ReducedSegment(red.R[phase], g0, g1), (t_b - t_a) / steps, steps,
                             ReducedGuard(Vu, basis.rho, red.scale, red.C[phase], np.ascontiguousarray(b.T),
                                          np.ascontiguousarray(bd.T), kd != QS_MAXWELL),
                             StepGuard(limit, unstable, drift))
        n_steps += steps
        if unstable.all():
            break
    record(float(t_out[-1]), sched.active(float(t_out[-1])))
    out.unstable[cols] = unstable
    out.drift[cols] = drift
    out.n_steps[cols] += n_steps


def _maxwell_output(batch: BatchInputs, red, phase, t, A, observe, limit, unstable):
    """The quasi-static Maxwell displacement u = S[(f + k_l J^l uv_l + k_m J^m uv_m)/s; -b] at an
    output time from the reduced state A (P, r) (scale applied), observed: affine in A, so
    (k_l/s) (observe M1 V) A + (k_m/s) (observe M2 V) A + (1/s) observe S[f; 0] + observe S[0; -b],
    with M1 V = S[J^l V_l; 0] and M2 V = S[J^m V_m; 0] once per basis and phase and the two forcing
    solves once per output time: no solve per point. The small-strain limit |u| <= limit is bounded
    by the row norms; only a point whose bound passes it gets its u exactly (one solve)."""
    problem, coef, basis = batch.problem, batch.coef, red.basis
    k, s = coef.k, coef.scale
    wl, wm, wf = k[0] / s, k[1] / s, 1.0 / s
    ph = batch.factors(phase)
    M1V, M2V, rho1, rho2 = basis.maxwell_output(phase, ph)
    col0 = np.zeros(1, dtype=np.int64)
    f, _ = problem.load_at(t, col0)
    b, _ = problem.target_at(phase, t, col0)
    Sf = _kkt(ph, f, np.zeros_like(b))
    Sb = _kkt(ph, np.zeros_like(f), -b)
    P = A.shape[0]
    obs = (lambda x: x) if observe is None else (lambda x: observe @ x)
    O1, O2, of, ob = (np.ascontiguousarray(obs(x)) for x in (M1V, M2V, Sf, Sb))
    u = np.empty((O1.shape[0], 1, P))
    v = np.empty_like(u)
    _expand(O1[:, None, :], wl[:, None] * A, u)
    _expand(O2[:, None, :], wm[:, None] * A, v)
    u = u[:, 0] + v[:, 0] + of * wf[None, :] + ob
    norm_a = np.sqrt((A ** 2).sum(axis=1))
    bound = (np.abs(wl) * rho1 + np.abs(wm) * rho2) * norm_a + np.abs(wf) * np.abs(Sf).max() + np.abs(Sb).max()
    look = ~(bound <= limit)
    if look.any():        # the exact |u| where the bound does not settle it
        q = np.flatnonzero(look)
        full = np.empty((M1V.shape[0], 1, q.size))
        rest = np.empty_like(full)
        _expand(M1V[:, None, :], wl[q, None] * A[q], full)
        _expand(M2V[:, None, :], wm[q, None] * A[q], rest)
        uq = full[:, 0] + rest[:, 0] + Sf * wf[None, q] + Sb
        unstable[q] |= ~(np.abs(uq).max(axis=0) <= limit)
    return u

