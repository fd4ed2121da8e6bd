"""RK4 in an invariant subspace of the quasi-static state: the same discrete trajectory for a fraction
of the cost, where the state stays in a few directions.

Inside a constraint phase p the quasi-static systems of :mod:`kernels.integrators` (QS_FLOW,
QS_MAXWELL) are affine in their state Y (n_blocks * n,):

    dY/dt = L_p(c) Y + c0 + tau c1,

L_p(c) linear, c the point's coefficients (k, eta, alpha, g, scale, omega), (c0, c1) the segment's
loads and targets through one KKT solve each. With one Poisson ratio every stiffness and viscosity
is a scalar multiple of one unit matrix, the internal variables of the lambda and mu parts stay in
the ratio of their moduli, and L_p(c) is a combination, with scalar weights that depend on c, of a
few material-independent maps (a solve with K1 = J^mu + r J^lambda, the identity, A^T). So the
smallest subspace V that holds every piece's forcing and is mapped into itself by every phase's
L_p(c), for every c of that ratio, is small (of the order of the loads and prescribed groups times
the phases) while Y has 2-3 n entries: the forcing directions are each one static solve; a
release adds the memory of the forces the released constraints carried (cf.
:mod:`kernels.exact`), any number of releases and additions included.

With Y = V a, RK4 applied to  da/dt = R_p a + g0 + tau g1  (R_p = V^+ L_p V, g = V^+ c) gives
V a_k = Y_k at every step, exactly, for RK4 is linear and V invariant: the reduced integration is
the full one's discrete solution (to round-off, which grows by about 1e-15 of the displacement a
step), not an approximation of the ODE. Its step costs O(r^2) per point (and O(m r) for the drift
of m constraints) instead of four sparse KKT solves; setting it up costs r solves per phase and
two per piece of the load and target profiles.

How V is found, and what guards it (measured, not assumed):

* V is built once per problem, system and ratio (cached) by a block Krylov closure: the forcing
  of every piece and phase, then L_p applied to every new direction, under a fixed set of
  :data:`CANONICAL` coefficient points with this ratio (not the batch's points, so the basis,
  and every result, is the same for any chunking). A direction whose part outside V is below
  :data:`ADD_TOL` of its norm adds nothing; growth past :data:`MAX_DIM` means the subspace did not
  close (unequal Poisson ratios, inertia) and RK4 runs on the full state.
* Each point's own L_p V and forcing are then checked: their part outside V (scaled 2-norm, against
  the forcing's norm and the largest image of a basis direction) must be below :data:`POINT_TOL`.
  A point that fails, or whose numbers are not finite, runs on the full state.
* The blocks (displacement, internal variables) have different units, and their ratio differs
  from point to point. Each column of V lies in one group of blocks (:data:`GROUPS`), orthonormal
  in a block-scaled inner product (scales from the forcing, so no block is lost to another's
  size); each point then takes its own power-of-2 scale between the groups (exact: a diagonal
  change of the reduced coordinates that balances R's coupling blocks). Without it, a material far
  from the canonical points cancelled digits in every R a (2e-9 on a 10 Pa block).

The divergence guard and the constraint drift of :func:`kernels.integrators._rk4_segment` are
kept, step by step: |u| is bounded by rho |a|_2 (rho the largest row norm of V's displacement
block), and computed exactly only where that bound passes the limit; the drift A^T u - b is
C_p a - b (C_p = A_p^T V_u, m x r).
"""
from __future__ import annotations

import numba as nb
import numpy as np

from typing import NamedTuple

from .integrators import (N_BLOCKS, QS_FLOW, QS_MAXWELL, Coefficients, Phase, Segment, _ATx, _connection, _rhs,
                          workspace)
from .kkt import _kkt_solve

#: relative size below which a new direction's part outside the basis counts as round-off
ADD_TOL = 1e-11
#: relative size of a point's L_p V or forcing outside the basis (scaled 2-norm) above which the
#: point is integrated on the full state instead: a direction the basis misses is frozen, and the
#: trajectory's error grew to about 20x this residual (a dashpot's Poisson ratio off by 1e-8:
#: 3.5e-10, error 7e-9); points the basis holds show 1e-16 to 1e-12 (up to 1e-12 because the shared
#: factorization's Lame ratio is rounded to 12 digits while each point keeps its own moduli)
POINT_TOL = 1e-10
#: the largest entry of a point's reduced operator against its largest eigenvalue (modulus) or fastest
#: rate (relaxation, retardation, CSM gain; 1/s), whichever is larger: beyond it
#: the basis, scaled for the canonical points, is ill-balanced for this point's blocks, each step's
#: R a cancels that many digits, and the point runs on the full state
MAX_CANCELLATION = 1e3
#: largest basis kept: beyond it the state does not stay in a small subspace
MAX_DIM = 120
#: the subspace is used where a point's full RK4 (4 solves a step) exceeds this many times one solve
#: per phase and two per profile piece: the basis' set-up per direction and per piece, which a few
#: such points repay (a point in the subspace then takes no solve)
PAYOFF = 2.0
#: mu-part (k Pa, eta Pa s, alpha 1/s, g Pa, omega 1/s) of the coefficient points the basis is built
#: under (the lambda part is ratio x mu); generic values, so that their combinations span every
#: weight the maps can take
CANONICAL = np.array([[1.0e4, 3.0e4, 0.50, 4.0e3, 0.8],
                      [3.0e3, 2.0e5, 0.05, 1.0e3, 2.0],
                      [5.0e4, 1.0e3, 4.00, 3.0e4, 0.3],
                      [2.0e4, 7.0e4, 1.30, 9.0e3, 1.7],
                      [7.0e2, 5.0e3, 0.20, 3.0e2, 5.0],
                      [9.0e4, 4.0e5, 9.00, 6.0e4, 0.1]])
#: the groups of state blocks a basis column may span: the displacement apart from the internal
#: variables (other units, and a scale between them that differs from point to point); Maxwell's two
#: internal variables are displacements
GROUPS = {QS_FLOW: ((0,), (1, 2)), QS_MAXWELL: ((0, 1),)}
#: bytes the work arrays of one batched application of L_p may take (about 24 n doubles a column)
APPLY_BYTES = 64 << 20


def _columns(n: int) -> int:
    """Columns per batched application of L_p on n dofs, within :data:`APPLY_BYTES`."""
    return max(1, min(512, APPLY_BYTES // (8 * 24 * n)))


def canonical_coefficients(kind: int, ratio: float) -> Coefficients:
    """The :data:`CANONICAL` points as the kernels take them, for system ``kind`` and Lame ratio
    ``ratio`` (lambda part = ratio x mu part)."""
    k, eta, alpha, g, om = (CANONICAL[:, i].copy() for i in range(5))
    if kind == QS_MAXWELL:
        eta = np.zeros_like(eta)
    two = lambda mu: np.ascontiguousarray(np.vstack([ratio * mu, mu]))
    scale = eta if kind == QS_FLOW else k
    return Coefficients(two(k), two(eta), np.ascontiguousarray(np.vstack([alpha, alpha])), two(g),
                        scale.copy(), om)


def _repeat(coef: Coefficients, times: int) -> Coefficients:
    """Each point's coefficients ``times`` times in a row (columns q*times ... q*times + times-1)."""
    return Coefficients(*(np.ascontiguousarray(np.repeat(a, times, axis=-1)) for a in coef))


def _apply(kind, phase: Phase, coef: Coefficients, Y, seg=None):
    """F(0, Y) of phase ``phase`` for columns Y (n_blocks, n, W) with coefficients (W columns): with
    ``seg`` None the linear part L Y (no loads or targets), with Y zero the forcing c0."""
    nb_, n, W = Y.shape
    m = phase.ops.a_ptr.shape[0] - 1
    ph = Phase(phase.ops, phase.lu, workspace(nb_, n, m, W))
    if seg is None:
        z = np.zeros((n, W))
        seg = Segment(z, z, np.zeros((m, W)), np.zeros((m, W)))
    dY = np.zeros_like(Y)
    _rhs(kind, 0.0, Y, dY, ph, coef, seg)
    return dY


def _pieces(problem, t_end):
    """The starts of the profile pieces (kink-free intervals) on [0, t_end)."""
    return problem.breakpoints(t_end)[:-1]


def _rate_segment(seg: Segment) -> Segment:
    """The segment whose forcing at tau = 0 is the slope c1 of ``seg``'s forcing."""
    return Segment(seg.f_rate, np.zeros_like(seg.f_rate), seg.b_rate, np.zeros_like(seg.b_rate))


class SubspaceBasis:
    """An orthonormal basis of the state's invariant subspace for one problem, system and ratio.

    Attributes
    ----------
    dim : r, the basis size.
    V : (n_blocks, n, r) the basis in state units (Y = V a).
    Vhat : (n_blocks * n, r) orthonormal in the scaled inner product: Vhat = D V.
    D : (n_blocks,) the block scales.
    pieces : (n_pieces,) starts of the profile pieces (s); phase of each in ``piece_phase``.
    dims : {phase: r_p}, the size of the phase's subspace V_p (the first r_p columns; nested in time).
    group_of : (r,) the group of blocks (:data:`GROUPS`) each column lies in.
    rho : largest row 2-norm of V's first block (bounds |u| by rho |a|_2).
    n_solves : KKT solves the closure took.
    """

    def __init__(self, V, D, pieces, piece_phase, dims, *, n_solves, group_of, ratio):
        # V only: Vhat = D V is made again where needed (the set-up, the test oracle), so a cached
        # basis holds half the bytes
        self.V, self.D, self.dims, self.group_of = V, D, dims, group_of
        self.ratio = float(ratio)
        self.components = None
        self._maxwell, self._drift = {}, {}
        self.dim = V.shape[2]
        self.pieces, self.piece_phase = pieces, piece_phase
        self.rho = float(np.sqrt((V[0] ** 2).sum(axis=1)).max()) if self.dim else 0.0
        self.n_solves = n_solves
        self.nbytes = V.nbytes

    @property
    def Vhat(self) -> np.ndarray:
        """(n_blocks * n, r) the basis orthonormal in the scaled inner product (D V)."""
        return np.ascontiguousarray((self.V * self.D[:, None, None]).reshape(-1, self.dim))

    def drift_matrix(self, phase: int, A) -> np.ndarray:
        """C_p = A_p^T V_u (m x r): the drift A^T u = C_p a of phase ``phase``, made once and kept."""
        if phase not in self._drift:
            self._drift[phase] = np.ascontiguousarray(A.T @ self.V[0])
            self.nbytes += self._drift[phase].nbytes
        return self._drift[phase]

    def maxwell_output(self, phase: int, ph: Phase):
        """(M1 V, M2 V, their largest row 2-norms) of QS_MAXWELL's output u (see
        :func:`kernels.problem._maxwell_output`): S[J^l V_l; 0] and S[J^m V_m; 0], (n, r), made once
        per phase (2 r solves) and kept."""
        if phase not in self._maxwell:
            z = np.zeros_like(self.V[0])
            m0 = np.zeros((ph.ops.a_ptr.size - 1, self.dim))
            M1 = _kkt(ph, _conn(ph, self.V[0], z), m0)
            M2 = _kkt(ph, _conn(ph, z, self.V[1]), m0)
            rows = lambda M: float(np.sqrt((M ** 2).sum(axis=1)).max()) if M.size else 0.0
            self._maxwell[phase] = (M1, M2, rows(M1), rows(M2))
            self.nbytes += M1.nbytes + M2.nbytes
        return self._maxwell[phase]

    def add_components(self, comps) -> None:
        self.components = comps
        self.nbytes += comps.nbytes


def build_basis(problem, kind: int, ratio: float, t_end: float, phase_of) -> SubspaceBasis | None:
    """The invariant subspaces of ``kind`` on ``problem`` up to ``t_end``, or None where they do not
    close within :data:`MAX_DIM` (or nothing is forced). ``phase_of(p)`` gives phase p's
    :class:`~kernels.integrators.Phase` (the batch's operators and factors).

    Nested in time: V_p, the state's subspace during phase p, is the closure under L_p of V_(p-1)
    and phase p's forcing. Not the closure under every phase's map at once: words such as
    L_1 L_2 L_1 ... never act on the state (phases follow each other) and would make it large.
    ``dims[p]`` is r_p; V_p is the basis' first r_p columns."""
    nb_, n = N_BLOCKS[kind], problem.mesh.n_dofs
    can = canonical_coefficients(kind, ratio)
    C = can.scale.size
    cols = np.zeros(C, dtype=np.int64)           # shared (not per-point) loads: column 0
    pieces = _pieces(problem, t_end)
    sched = problem.schedule
    piece_phase = np.array([sched.active(t) for t in pieces], dtype=np.int64)
    order = list(dict.fromkeys(piece_phase.tolist()))      # phases in time order
    solves = 0
    forcing = {p: [] for p in order}
    for t, p in zip(pieces, piece_phase):
        f, fd = problem.load_at(t, cols)
        b, bd = problem.target_at(p, t, cols)
        seg = Segment(f, fd, b, bd)
        zero = np.zeros((nb_, n, C))
        forcing[p] += [_apply(kind, phase_of(p), can, zero, seg),
                       _apply(kind, phase_of(p), can, zero, _rate_segment(seg))]
        solves += 2 * C
    forcing = {p: np.concatenate(x, axis=2) for p, x in forcing.items()}
    # block scales from the forcing and its first images (each canonical point on its own columns)
    first = [_apply(kind, phase_of(p), can, X[:, :, j * C:(j + 1) * C])
             for p, X in forcing.items() for j in range(X.shape[2] // C)]
    solves += len(first) * C
    norms = np.sqrt((np.concatenate(list(forcing.values()) + first, axis=2) ** 2).sum(axis=1)).max(axis=1)
    if not np.any(norms > 0):
        return None
    D = np.where(norms > 0, 1.0 / np.where(norms > 0, norms, 1.0), 1.0)
    scaled = lambda X: (X * D[:, None, None]).reshape(nb_ * n, -1)
    Vhat = np.zeros((nb_ * n, 0))
    groups = GROUPS[kind]
    group_of = []            # each column's group of blocks, appended as columns are
    dims = {}
    big = np.zeros(C)        # per canonical point: the largest image of a unit direction so far
    step = max(1, _columns(n) // C)
    for p in order:
        Vhat, _ = _extend_grouped(Vhat, scaled(forcing[p]), None, groups, n, group_of)
        new = Vhat                    # every direction so far: the state at phase p's start, its forcing
        while new.shape[1]:
            if Vhat.shape[1] > MAX_DIM:
                return None
            Vn = new.reshape(nb_, n, -1) / D[:, None, None]
            imgs, who = [], []
            for s in range(0, Vn.shape[2], step):
                blk = Vn[:, :, s:s + step]
                w = blk.shape[2]
                Y = np.ascontiguousarray(np.repeat(blk, C, axis=2))   # column j*C + i: direction j, point i
                coef = Coefficients(*(np.ascontiguousarray(np.tile(a, (1,) * (a.ndim - 1) + (w,)))
                                      for a in can))
                imgs.append(_apply(kind, phase_of(p), coef, Y))
                who.append(np.tile(np.arange(C), w))
                solves += w * C
            X, who = scaled(np.concatenate(imgs, axis=2)), np.concatenate(who)
            np.maximum.at(big, who, np.sqrt((X ** 2).sum(axis=0)))
            Vhat, new = _extend_grouped(Vhat, X, big[who], groups, n, group_of)
        dims[p] = Vhat.shape[1]
    if Vhat.shape[1] > MAX_DIM:
        return None
    V = np.ascontiguousarray(Vhat.reshape(nb_, n, -1) / D[:, None, None])
    basis = SubspaceBasis(V, D, pieces, piece_phase, dims, n_solves=solves,
                          group_of=np.array(group_of, dtype=np.int64), ratio=ratio)
    basis.add_components(components(problem, kind, basis, phase_of))
    basis.n_solves += basis.components.n_solves
    return basis


def _extend_grouped(Vhat, X, ref, groups, n, group_of):
    """:func:`_extend` one group of blocks at a time, each candidate split into its groups' parts: every
    column of the basis lies in one group (displacement, or internal variables), so that a point's
    own scale between the groups is a diagonal change of the reduced coordinates (see
    :class:`ReducedBatch`). Appends each new column's group to ``group_of``."""
    new = []
    for gi, blocks in enumerate(groups):
        rows = np.zeros(X.shape[0], dtype=bool)
        for b in blocks:
            rows[b * n:(b + 1) * n] = True
        Xg = np.where(rows[:, None], X, 0.0)
        Vhat, add = _extend(Vhat, Xg, ref)
        add[~rows] = 0.0          # exactly: the group's rows only (round-off of the projections)
        Vhat[:, Vhat.shape[1] - add.shape[1]:] = add
        group_of += [gi] * add.shape[1]
        new.append(add)
    return Vhat, np.concatenate(new, axis=1)


def _extend(Vhat, X, ref=None):
    """Vhat (N, r) orthonormal, X (N, w) candidates -> (Vhat extended, the new columns): the part of
    X outside span(Vhat) above :data:`ADD_TOL` of each column's reference size, orthonormalized
    (projection twice, then an SVD for the rank). ``ref`` (w,): by default each column's norm; for
    images of unit directions the largest image of the same map, so that an image that is 0 in
    exact arithmetic (round-off after a cancellation) adds nothing."""
    nrm = np.sqrt((X ** 2).sum(axis=0))
    ref = nrm if ref is None else np.maximum(ref, nrm)
    X = X[:, nrm > 0] / ref[nrm > 0]
    if X.shape[1] == 0:
        return Vhat, X
    for _ in range(2):
        X = X - Vhat @ (Vhat.T @ X)
    U, s, _ = np.linalg.svd(X, full_matrices=False)
    keep = s > ADD_TOL * np.sqrt(X.shape[1])
    new = U[:, keep]
    for _ in range(2):
        new = new - Vhat @ (Vhat.T @ new)
        new /= np.sqrt((new ** 2).sum(axis=0))
    return np.concatenate([Vhat, new], axis=1), new


# -- material-independent components ------------------------------------------------------------
#
# For fixed Y the right-hand side of kernels/integrators._rhs is linear in a few scalars of the
# point's coefficients (the weights below), with material-independent maps: a solve with the unit
# KKT matrix, the identity, A^T. So R_p(c) = sum_k w_k(c) R_pk with R_pk = Vhat_p^T D C_k V_p,
# each computed once per basis. The weights are reparametrized around the one-Poisson-ratio
# structure (g_l = r g_m, alpha_l = alpha_m, k_l = r k_m): the structured components map V_p into
# itself (the closure under the canonical points, whose structured weights span their space,
# makes V_p invariant under each), the others carry the point's departure from the structure
# (delta), whose residual outside V_p is what the per-point check measures, without cancellation.
#
# QS_FLOW, blocks (u, w_l, w_m); v = (1/s) V1 + omega V2 with V1 = S[-(J^l W_l + J^m W_m); 0] and
# V2 = S[0; A^T U] (S: the unit KKT solve's displacement part):
#   (V1,0,0) 1/s | (V2,0,0) omega | (0,rV1,V1) g_m/s | (0,rV2,V2) g_m omega | (0,-W_l,-W_m) alpha_m
#   (0,V1,0) delta_g/s | (0,V2,0) delta_g omega | (0,-W_l,0) delta_alpha
# forcing of a segment (f, b, b_rate): F1 = S[f; 0], F2 = S[0; -b_rate], F3 = S[0; -b] with weights
# (1/s, 1, omega), on (F,0,0); times g_m on (0,rF,F); times delta_g on (0,F,0).
# QS_MAXWELL, blocks (uv_l, uv_m); u = a M1 + b M2, M1 = S[J^l UV_l; 0], M2 = S[J^m UV_m; 0],
# a = k_l/s, b = k_m/s, eps = a - r b:
#   (rM1+M2, rM1+M2) alpha_m b | (M1, M1) alpha_m eps | (-UV_l, -UV_m) alpha_m
#   (rM1+M2, 0) delta_alpha b | (M1, 0) delta_alpha eps | (-UV_l, 0) delta_alpha
# forcing (f, b): G1 = S[f; 0], G2 = S[0; -b] with weights (1/s, 1) times alpha_m on (G,G) and
# delta_alpha on (G,0).

class Components(NamedTuple):
    """A basis' components: per phase (R_k (K, r_p, r_p), G (K, K), H (K, K)) in ``operators``, per
    piece the forcing's at its start (``value``) and its slope (``rate``), each (F_k (K, r_p, 1), G,
    H); G the Gram matrix of the components' parts outside V_p, H of the components (scaled)."""

    operators: dict
    value: list
    rate: list
    n_solves: int
    nbytes: int


def _kkt(phase: Phase, top, bottom):
    """S[top; bottom]: the displacement part of the unit KKT solve, columns (n, W), (m, W)."""
    n, W = top.shape
    rhs = np.empty((n + bottom.shape[0], W))
    rhs[:n] = top
    rhs[n:] = bottom
    tmp = np.empty_like(rhs)
    _kkt_solve(phase.lu, rhs, tmp)
    return np.ascontiguousarray(rhs[:n])


def _conn(phase: Phase, zl, zm):
    out = np.empty_like(zl)
    _connection(phase.ops, np.ascontiguousarray(zl), np.ascontiguousarray(zm), out)
    return out


def _AT(phase: Phase, x):
    out = np.empty((phase.ops.a_ptr.size - 1, x.shape[1]))
    _ATx(phase.ops, np.ascontiguousarray(x), out)
    return out


def _operator_components(kind, r, V, phase):
    """The K state arrays C_k V (each (n_blocks, n, r_p)) of the list above."""
    z = np.zeros_like(V[0])
    if kind == QS_FLOW:
        U, Wl, Wm = V
        V1 = _kkt(phase, -_conn(phase, Wl, Wm), np.zeros((phase.ops.a_ptr.size - 1, U.shape[1])))
        V2 = _kkt(phase, z, _AT(phase, U))
        return [np.stack(c) for c in ((V1, z, z), (V2, z, z), (z, r * V1, V1), (z, r * V2, V2), (z, -Wl, -Wm),
                                      (z, V1, z), (z, V2, z), (z, -Wl, z))]
    UVl, UVm = V
    m0 = np.zeros((phase.ops.a_ptr.size - 1, UVl.shape[1]))
    M1 = _kkt(phase, _conn(phase, UVl, z), m0)
    M2 = _kkt(phase, _conn(phase, z, UVm), m0)
    S = r * M1 + M2
    return [np.stack(c) for c in ((S, S), (M1, M1), (-UVl, -UVm), (S, z), (M1, z), (-UVl, z))]


def _forcing_components(kind, r, phase, f, b, b_rate):
    """The forcing components of one segment (loads f (n, 1), targets b, b_rate (m, 1))."""
    n = f.shape[0]
    z = np.zeros((n, 1))
    m0 = np.zeros_like(b)
    if kind == QS_FLOW:
        F = [_kkt(phase, f, m0), _kkt(phase, z, -b_rate), _kkt(phase, z, -b)]
        return ([np.stack((x, z, z)) for x in F] + [np.stack((z, r * x, x)) for x in F]
                + [np.stack((z, x, z)) for x in F])
    G = [_kkt(phase, f, m0), _kkt(phase, z, -b)]
    return [np.stack((x, x)) for x in G] + [np.stack((x, z)) for x in G]


def operator_weights(kind, r, coef: Coefficients):
    """(P, K) weights of :func:`_operator_components` for each point's coefficients."""
    k, eta, alpha, g, s, om = coef
    if kind == QS_FLOW:
        dg = g[0] - r * g[1]
        return np.ascontiguousarray(np.stack([1.0 / s, om, g[1] / s, g[1] * om, alpha[1], dg / s, dg * om,
                                              alpha[0] - alpha[1]], axis=1))
    a, b = k[0] / s, k[1] / s
    eps, da = a - r * b, alpha[0] - alpha[1]
    return np.ascontiguousarray(np.stack([alpha[1] * b, alpha[1] * eps, alpha[1], da * b, da * eps, da], axis=1))


def forcing_weights(kind, r, coef: Coefficients):
    """(P, K) weights of :func:`_forcing_components`."""
    k, eta, alpha, g, s, om = coef
    if kind == QS_FLOW:
        base = np.stack([1.0 / s, np.ones_like(s), om], axis=1)
        return np.ascontiguousarray(np.concatenate([base, base * g[1][:, None], base * (g[0] - r * g[1])[:, None]],
                                                   axis=1))
    base = np.stack([1.0 / s, np.ones_like(s)], axis=1)
    return np.ascontiguousarray(np.concatenate([base * alpha[1][:, None], base * (alpha[0] - alpha[1])[:, None]],
                                               axis=1))


def _reduce(Vhat_p, D, comps):
    """(F (K, r_p, c), G (c, K, K), H (c, K, K)) of K component arrays (n_blocks, n, c), scaled by D:
    F the projections onto V_p; per column, G the Gram matrix of the parts outside V_p and H of the
    components (so a point's column residual and size are quadratic forms in its weights)."""
    # BLAS products: built once per basis, under one BLAS thread (the caller's), so the same bits
    X = np.stack([(cm * D[:, None, None]).reshape(Vhat_p.shape[0], -1) for cm in comps])   # (K, N, c)
    VT = Vhat_p.T
    F = VT @ X                                    # (K, r_p, c)
    N = X - Vhat_p @ F
    N -= Vhat_p @ (VT @ N)                        # twice: the residual to round-off
    Nt, Xt = N.transpose(2, 0, 1), X.transpose(2, 0, 1)      # (c, K, N)
    G = Nt @ Nt.transpose(0, 2, 1)
    H = Xt @ Xt.transpose(0, 2, 1)
    return np.ascontiguousarray(F), np.ascontiguousarray(G), np.ascontiguousarray(H)


def _reduce_blocks(kind, r, basis, rp, ph):
    """:func:`_reduce` of phase ``ph``'s operator components over V_p, a block of basis columns at a
    time (the components of all r_p columns at once held K x n_blocks x n x r_p doubles, 3 GB for a
    3D box at r = 120)."""
    nb_, n, _ = basis.V.shape
    K = 8 if kind == QS_FLOW else 6
    step = max(1, int(APPLY_BYTES // (8 * 3 * K * nb_ * n)))
    Vh = np.ascontiguousarray(basis.Vhat[:, :rp])
    F, G, H = [], [], []
    for c0 in range(0, rp, step):
        Vc = np.ascontiguousarray(basis.V[:, :, c0:min(rp, c0 + step)])
        f, g, h = _reduce(Vh, basis.D, _operator_components(kind, r, Vc, ph))
        F.append(f)
        G.append(g)
        H.append(h)
    return np.ascontiguousarray(np.concatenate(F, axis=2)), np.concatenate(G), np.concatenate(H)


def components(problem, kind, basis: SubspaceBasis, phase_of) -> Components:
    """The material-independent components of ``basis`` (see the list above): per phase, the
    operator's; per piece, its forcing's value and slope. A few solves per basis column and per
    piece, once; the caller holds one BLAS thread (the bits must not depend on the thread count)."""
    r = basis.ratio
    ops, solves, nbytes = {}, 0, 0
    for p, rp in basis.dims.items():
        ops[p] = _reduce_blocks(kind, r, basis, rp, phase_of(p))
        solves += 2 * rp
        nbytes += sum(x.nbytes for x in ops[p])
    cols = np.zeros(1, dtype=np.int64)
    value, rate = [], []
    for t, p in zip(basis.pieces, basis.piece_phase):
        ph = phase_of(p)
        f, fd = problem.load_at(t, cols)
        b, bd = problem.target_at(p, t, cols)
        Vh = np.ascontiguousarray(basis.Vhat[:, :basis.dims[p]])
        value.append(_reduce(Vh, basis.D, _forcing_components(kind, r, ph, f, b, bd)))
        rate.append(_reduce(Vh, basis.D, _forcing_components(kind, r, ph, fd, bd, np.zeros_like(bd))))
        solves += 6 if kind == QS_FLOW else 4
    return Components(ops, value, rate, solves, nbytes)


@nb.njit(cache=True)
def _combine(w, F, out):
    """out[q] = sum_k w[q, k] F[k] (each (a, b)), k ascending: each point's bits its own."""
    P, K = w.shape
    _, a, b = F.shape
    for q in range(P):
        for i in range(a):
            for j in range(b):
                acc = 0.0
                for k in range(K):
                    acc += w[q, k] * F[k, i, j]
                out[q, i, j] = acc


@nb.njit(cache=True)
def _quadratic(w, G, out):
    """out[q] = max over columns c of w_q^T G[c] w_q (G (c, K, K)); NaN if any is NaN."""
    P, K = w.shape
    for q in range(P):
        best = 0.0
        for c in range(G.shape[0]):
            acc = 0.0
            for i in range(K):
                for j in range(K):
                    acc += w[q, i] * G[c, i, j] * w[q, j]
            if not (acc <= best):      # NaN wins
                best = acc
        out[q] = best


def _squares(w, G, H):
    """Per point (max_c w^T G_c w, max_c w^T H_c w): the largest column's squared part outside V_p
    and the largest column's squared size, as :meth:`ReducedBatch._direct` measures them (clipped at
    0: round-off; NaN where the weights are not finite: it fails the check)."""
    res, ref = np.empty(w.shape[0]), np.empty(w.shape[0])
    _quadratic(w, G, res)
    _quadratic(w, H, ref)
    return np.where(res < 0, 0.0, res), np.where(ref < 0, 0.0, ref)


def _ratio_of(res, ref):
    """sqrt(res / ref), 0 where res is 0 (NaN stays NaN)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(res == 0, 0.0, np.sqrt(res / ref))


# -- per point: reduced operators and forcing ----------------------------------------------------
@nb.njit(cache=True)
def _project(Vhat, D, W, r, out, res, norm):
    """For each point q and column c: out[q, :, c] = Vhat^T (D W_qc), res[q, c] = |D W_qc - Vhat out|
    (the part outside span(Vhat)) and norm[q, c] = |D W_qc| (scaled 2-norms).

    W (n_blocks, n, P * k) holds point q's k columns at q*k ... (q+1)*k - 1; plain loops, so each
    point's numbers do not depend on the batch (BLAS may reorder sums with the matrix shape)."""
    nb_, n, Wc = W.shape
    P = out.shape[0]
    k = Wc // P
    x = np.empty(nb_ * n)
    for q in range(P):
        for c in range(k):
            col = q * k + c
            for b in range(nb_):
                for i in range(n):
                    x[b * n + i] = D[b] * W[b, i, col]
            for j in range(r):
                acc = 0.0
                for i in range(nb_ * n):
                    acc += Vhat[i, j] * x[i]
                out[q, j, c] = acc
            num = 0.0
            den = 0.0
            for i in range(nb_ * n):
                rec = 0.0
                for j in range(r):
                    rec += Vhat[i, j] * out[q, j, c]
                num += (x[i] - rec) ** 2
                den += x[i] * x[i]
            res[q, c] = np.sqrt(num)
            norm[q, c] = np.sqrt(den)


class ReducedSegment(NamedTuple):
    """A segment's reduced system da/dt = R a + g0 + tau g1, per point."""

    R: np.ndarray        # (P, r, r) the phase's reduced operator (1/s)
    g0: np.ndarray       # (P, r) the forcing at the segment's start
    g1: np.ndarray       # (P, r) its slope (1/s)


class ReducedGuard(NamedTuple):
    """What the reduced time loop needs to watch |u| and the drift |A^T u - b| as the full one does."""

    Vu: np.ndarray       # (n, r) the basis' displacement block (u = Vu a)
    rho: float           # its largest row 2-norm: |u|_inf <= rho |a|_2
    scale: np.ndarray    # (P, r) the point's coordinates: a = scale * b (b what the loop integrates)
    C: np.ndarray        # (m, r) A^T Vu of the phase
    b0: np.ndarray       # (P, m) the targets at the segment's start (m)
    b1: np.ndarray       # (P, m) their slope (m/s)
    track_drift: bool    # the CSM forms' drift (not QS_MAXWELL's: it imposes A^T u = b exactly)


@nb.njit(cache=True, inline="always")
def _slope(R, g0, g1, tau, y, out):
    """out = R y + g0 + tau g1 (one RK4 stage of the reduced system)."""
    r = y.shape[0]
    for i in range(r):
        acc = g0[i] + tau * g1[i]
        for j in range(r):
            acc += R[i, j] * y[j]
        out[i] = acc


@nb.njit(cache=True)
def _rk4_reduced_segment(a, seg, dt, n_steps, watch, guard):
    """RK4 on da/dt = R_q a + g0_q + tau g1_q (``seg``, a :class:`ReducedSegment`), per point q, for
    n_steps steps of dt (s); a (P, r) in place.

    ``watch`` (:class:`ReducedGuard`) and ``guard`` (:class:`~kernels.integrators.StepGuard`: limit,
    unstable (P,), drift (P,)) as in :func:`kernels.integrators._rk4_segment`: a diverged point is
    flagged and zeroed, the drift |A^T u - b| is the largest seen."""
    R, g0, g1 = seg
    Vu, rho, scale, C, b0, b1, track_drift = watch
    limit, unstable, drift = guard
    P, r = a.shape
    m = C.shape[0]
    n = Vu.shape[0]
    k1 = np.empty(r)
    k2 = np.empty(r)
    k3 = np.empty(r)
    k4 = np.empty(r)
    yt = np.empty(r)
    h2 = 0.5 * dt
    h6 = dt / 6.0
    for q in range(P):
        if unstable[q]:
            continue
        Rq = R[q]
        y = a[q]
        for step in range(n_steps):
            tau = step * dt
            _slope(Rq, g0[q], g1[q], tau, y, k1)
            for i in range(r):
                yt[i] = y[i] + h2 * k1[i]
            _slope(Rq, g0[q], g1[q], tau + h2, yt, k2)
            for i in range(r):
                yt[i] = y[i] + h2 * k2[i]
            _slope(Rq, g0[q], g1[q], tau + h2, yt, k3)
            for i in range(r):
                yt[i] = y[i] + dt * k3[i]
            _slope(Rq, g0[q], g1[q], tau + dt, yt, k4)
            s2 = 0.0
            for i in range(r):
                y[i] += h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
                s2 += (scale[q, i] * y[i]) ** 2
            if not (rho * np.sqrt(s2) <= limit):      # the bound passes the limit (or NaN): look exactly
                big = 0.0
                for i in range(n):
                    acc = 0.0
                    for j in range(r):
                        acc += Vu[i, j] * (scale[q, j] * y[j])
                    if not (abs(acc) <= big):
                        big = abs(acc)
                if not (big <= limit):
                    unstable[q] = True
                    for i in range(r):
                        y[i] = 0.0
                    break
            if track_drift:
                t1 = tau + dt
                for j in range(m):
                    acc = -(b0[q, j] + t1 * b1[q, j])
                    for i in range(r):
                        acc += C[j, i] * (scale[q, i] * y[i])
                    if abs(acc) > drift[q]:
                        drift[q] = abs(acc)


@nb.njit(cache=True)
def _expand(V, a, Y):
    """Y (n_blocks, n, P) = V (n_blocks, n, r) a^T, a (P, r); plain loops (batch-independent bits)."""
    nb_, n, r = V.shape
    P = a.shape[0]
    for b in range(nb_):
        for i in range(n):
            for q in range(P):
                acc = 0.0
                for j in range(r):
                    acc += V[b, i, j] * a[q, j]
                Y[b, i, q] = acc


class ReducedBatch:
    """One batch's reduced operators R_p (per phase used) and piece forcing (g0, g1), per point, with
    each point's residual outside the basis (``resid``, (P,); the point qualifies where it is at most
    :data:`POINT_TOL` and its ``cancellation`` at most :data:`MAX_CANCELLATION`): the part of its
    L_p V_p and of each piece's forcing outside V_p, relative to their size (scaled norms).

    By default from the basis' material-independent components (no solve per point);
    ``direct=True`` applies the jitted right-hand side to every point's basis columns instead
    (the test oracle)."""

    def __init__(self, basis: SubspaceBasis, batch, kind, direct: bool = False):
        coef = batch.coef
        P = coef.scale.size
        r = basis.dim
        self.basis = basis
        if direct:
            self._direct(basis, batch, kind)
        else:
            self._from_components(basis, batch, kind)
        # balance: |R| against its spectrum (the point's own check, so no batch-mate changes it)
        # the point's own scale between displacement and internal variables: a power of 2 (exact)
        # that balances the coupling blocks of R, R <- T^-1 R T, g <- T^-1 g, a = T b (``scale``)
        self.scale = np.ones((P, r))
        if len(GROUPS[kind]) > 1 and r:
            u = basis.group_of == 0
            w = ~u
            n_uw, n_wu = np.zeros(P), np.zeros(P)
            for R in self.R.values():
                if u.any() and w.any():
                    n_uw = np.maximum(n_uw, np.abs(R[:, u][:, :, w]).reshape(P, -1).max(axis=1))
                    n_wu = np.maximum(n_wu, np.abs(R[:, w][:, :, u]).reshape(P, -1).max(axis=1))
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where((n_uw > 0) & (n_wu > 0),
                             2.0 ** np.round(0.5 * np.log2(np.where(n_uw > 0, n_wu / np.where(n_uw > 0, n_uw, 1.0), 1.0))),
                             1.0)
            self.scale[:, w] = t[:, None]
            for R in self.R.values():
                R *= self.scale[:, None, :]
                R /= self.scale[:, :, None]
            for g in self.g0 + self.g1:
                g /= self.scale
        # against the point's own fastest rate too: a pure flow (E = 0) has a nilpotent R
        with np.errstate(invalid="ignore", divide="ignore"):
            flow = np.where(coef.eta > 0, coef.g / np.where(coef.eta > 0, coef.eta, 1.0), 0.0)
        rate = np.maximum(np.maximum(coef.alpha.max(axis=0), flow.max(axis=0)),
                          coef.omega if kind == QS_FLOW else 0.0)
        self.cancellation = np.zeros(P)
        for R in self.R.values():
            finite = np.isfinite(R).reshape(P, -1).all(axis=1)
            big = np.abs(np.where(finite[:, None, None], R, 0.0)).reshape(P, -1).max(axis=1)
            live = finite & (big > 0)
            lam = np.zeros(P)
            if live.any():    # one LAPACK call over the stack: each matrix on its own
                lam[live] = np.abs(np.linalg.eigvals(R[live])).max(axis=1)
            lam = np.maximum(lam, rate)
            with np.errstate(divide="ignore", invalid="ignore"):
                c = np.where(live, np.where(lam > 0, big / np.where(lam > 0, lam, 1.0), np.inf), 0.0)
            self.cancellation = np.maximum(self.cancellation, np.where(finite, c, np.inf))
        # the drift's A^T u = C_p a (m x r); a product of the shared basis, the same for every batch
        self.C = {p: basis.drift_matrix(p, batch.problem.schedule.phases[p][1].A) for p in self.R}

    def _from_components(self, basis: SubspaceBasis, batch, kind):
        """R_p = sum_k w_k(c) R_pk and the forcing likewise, from the basis' material-independent
        components (:func:`components`): no solve per point. The residual outside V_p, per
        basis column, is the quadratic form w^T G_c w of the components' residual Gram matrix, and the
        column's size w^T H_c w: the largest of the first over the largest of the second, as
        :meth:`_direct` measures it."""
        coef = batch.coef
        P, r = coef.scale.size, basis.dim
        comps = basis.components
        self.R = {}
        self.resid = np.zeros(P)
        # the largest column's residual over all phases against the largest image over all phases, as
        # _direct: a phase whose images are 0 (a state at rest) has no scale of its own
        op_res, op_ref = np.zeros(P), np.zeros(P)
        w = operator_weights(kind, basis.ratio, coef)
        for p, rp in basis.dims.items():
            Rk, G, H = comps.operators[p]
            R = np.zeros((P, r, r))
            out = np.empty((P, rp, rp))
            _combine(w, Rk, out)
            R[:, :rp, :rp] = out
            self.R[p] = R
            res, ref = _squares(w, G, H)
            op_res, op_ref = np.maximum(op_res, res), np.maximum(op_ref, ref)
        self.resid = _ratio_of(op_res, op_ref)
        wf = forcing_weights(kind, basis.ratio, coef)
        self.g0, self.g1 = [], []
        for k, p in enumerate(basis.piece_phase):
            rp = basis.dims[p]
            for store, (Fk, G, H) in ((self.g0, comps.value[k]), (self.g1, comps.rate[k])):
                out = np.empty((P, rp, 1))
                _combine(wf, Fk, out)
                g = np.zeros((P, r))
                g[:, :rp] = out[:, :, 0]
                store.append(g)
                self.resid = np.maximum(self.resid, _ratio_of(*_squares(wf, G, H)))

    def _direct(self, basis: SubspaceBasis, batch, kind):
        """R_p and the forcing by the jitted right-hand side applied to every point's basis columns
        (r solves per phase and two per piece, per point): the test oracle of the components."""
        V, r = basis.V, basis.dim
        nb_, n, _ = V.shape
        coef = batch.coef
        P = coef.scale.size
        self.resid = np.zeros(P)
        self.R = {}
        per = max(1, _columns(n) // max(r, 1))     # points per batched application
        # L_p V_p's part outside V_p, against the largest image of a basis direction: an image that
        # is 0 in exact arithmetic (a state at rest under phase p) is round-off, not a lost direction
        op_res, op_ref = np.zeros(P), np.zeros(P)
        for p, rp in basis.dims.items():
            ph = batch.factors(p)
            Vp, Vhp = V[:, :, :rp], np.ascontiguousarray(basis.Vhat[:, :rp])
            # zero outside V_p: the later phases' directions stay exactly 0 while phase p runs
            R = np.zeros((P, r, r))
            for s in range(0, P, per):
                q = np.arange(s, min(P, s + per))
                Y = np.ascontiguousarray(np.tile(Vp, (1, 1, q.size)))    # column j*rp + i: point j, direction i
                W = _apply(kind, ph, _repeat(batch.take(q).coef, rp), Y)
                out = np.empty((q.size, rp, rp))
                res, nrm = np.empty((q.size, rp)), np.empty((q.size, rp))
                _project(Vhp, basis.D, W, rp, out, res, nrm)
                R[q, :rp, :rp] = out
                op_res[q] = np.maximum(op_res[q], res.max(axis=1))
                op_ref[q] = np.maximum(op_ref[q], nrm.max(axis=1))
            self.R[p] = R
        self.g0, self.g1 = [], []
        for t, p in zip(basis.pieces, basis.piece_phase):
            ph = batch.factors(p)
            seg = batch.segment(p, t)
            rp = basis.dims[p]
            for store, sg in ((self.g0, seg), (self.g1, _rate_segment(seg))):
                c = _apply(kind, ph, coef, np.zeros((nb_, n, P)), sg)
                out = np.empty((P, rp, 1))
                res, nrm = np.empty((P, 1)), np.empty((P, 1))
                _project(np.ascontiguousarray(basis.Vhat[:, :rp]), basis.D, c, rp, out, res, nrm)
                g = np.zeros((P, r))
                g[:, :rp] = out[:, :, 0]
                store.append(g)
                with np.errstate(invalid="ignore", divide="ignore"):    # NaN stays NaN: fails the check
                    rel = np.where(res[:, 0] == 0, 0.0, res[:, 0] / nrm[:, 0])
                self.resid = np.maximum(self.resid, rel)
        with np.errstate(invalid="ignore", divide="ignore"):
            self.resid = np.maximum(self.resid, np.where(op_res == 0, 0.0, op_res / op_ref))

    def take(self, keep) -> "ReducedBatch":
        """The same, for the points ``keep`` (bool (P,)) only."""
        other = object.__new__(ReducedBatch)
        other.basis, other.C = self.basis, self.C
        other.resid, other.cancellation, other.scale = self.resid[keep], self.cancellation[keep], self.scale[keep]
        other.R = {p: np.ascontiguousarray(R[keep]) for p, R in self.R.items()}
        other.g0 = [np.ascontiguousarray(g[keep]) for g in self.g0]
        other.g1 = [np.ascontiguousarray(g[keep]) for g in self.g1]
        return other

    def forcing_at(self, t):
        """(g0, g1) (P, r) of the segment starting at t (s): the piece's, shifted to t."""
        k = int(np.searchsorted(self.basis.pieces, t, side="right")) - 1
        return self.g0[k] + (t - self.basis.pieces[k]) * self.g1[k], self.g1[k]


def worthwhile(n_steps_total: int, n_pieces: int, n_phases: int) -> bool:
    """Whether a point's full RK4 (four solves a step) exceeds :data:`PAYOFF` times one solve per
    phase and two per profile piece. Decided on the scene's steps and pieces alone (not on the basis,
    whether it is cached, nor on the batch), so a point's path, and its bits, do not depend on the
    run's history or chunking; in the subspace the point itself then takes no solve."""
    return 4.0 * n_steps_total > PAYOFF * (n_phases + 2 * n_pieces)

