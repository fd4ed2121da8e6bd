"""Fixed-step RK4 for the dynamic form (eq. 9) and the inertia-free form of each model.

Systems (per Lame part a, see :mod:`kernels.materials` for eta, alpha, g, k)::

  DYN_ELASTIC  state (u, v):          M dv/dt - A lam = f - K u
  DYN_VISCO    state (u, v, w_l, w_m): M dv/dt - A lam = f - sum_a J^a (eta_a v + w_a),
                                        dw_a/dt = -alpha_a w_a + g_a v
  QS_FLOW      state (u, w_l, w_m):    sum_a eta_a J^a v - A mu = f - sum_a J^a w_a,
               (all eta_a > 0:          du/dt = v,  dw_a/dt = -alpha_a w_a + g_a v
                three-element, Voigt, E = 0 flow)
  QS_MAXWELL   state (uv_l, uv_m):     K u - A lam = f + sum_a k_a J^a uv_a   (u algebraic)
               (eta_a = 0)              duv_a/dt = alpha_a (u - uv_a)
  QS_ELASTIC   no state:               K u - A lam = f (solved at each output time)

Constraints A^T u = b(t) enter the dynamic form through eq. (7) generalised to
b(t): A^T (dv/dt) = -2 omega (A^T v - db/dt) - omega^2 (A^T u - b), and the
QS_FLOW form at velocity level: A^T v = db/dt - omega (A^T u - b). QS_MAXWELL and
QS_ELASTIC impose A^T u = b exactly.

The whole time loop of a segment (an interval with no kink of any load or
constraint profile, no constraint switch and no output time inside) runs in one
jitted call; the loads and targets are linear in time there and reach the kernel
as (value, slope) pairs.
"""
from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from .kkt import LUFactors, _kkt_solve   # numba's cache keys a function on its own file's stamp, not on the
#                               jitted functions it calls: a change to the solves in kkt.py must
#                               touch this file too (the last one: the row-oriented solves)

DYN_ELASTIC, DYN_VISCO, QS_FLOW, QS_MAXWELL, QS_ELASTIC = 0, 1, 2, 3, 4
N_BLOCKS = {DYN_ELASTIC: 2, DYN_VISCO: 4, QS_FLOW: 3, QS_MAXWELL: 2, QS_ELASTIC: 0}
KIND_NAMES = {DYN_ELASTIC: "dynamic/elastic", DYN_VISCO: "dynamic/viscous",
              QS_FLOW: "quasi-static/flow", QS_MAXWELL: "quasi-static/maxwell",
              QS_ELASTIC: "quasi-static/elastic"}

#: RK4's stability interval on the negative real axis and on the imaginary axis.
RK4_REAL_LIMIT = 2.785293563405282
RK4_IMAG_LIMIT = 2.0 * np.sqrt(2.0)


# -- what the jitted kernels take, by name (Numba compiles a NamedTuple to a plain struct:
#    attribute access costs nothing, and the kernels read ``ops.a_ptr``, not a position)
class Operators(NamedTuple):
    """The assembled operators of one constraint phase (n dofs, m constraints).

    J^lambda and J^mu (eqs. 4-5) share one CSR pattern; A is stored by columns (CSC), so
    its column j is row j of A^T, the j-th constraint.
    """

    j_ptr: np.ndarray    # (n + 1,) int64, CSR row pointers of J^lambda and J^mu
    j_idx: np.ndarray    # (nnz,) int64, their column indices
    j_lam: np.ndarray    # (nnz,) float64, J^lambda's values (m)
    j_mu: np.ndarray     # (nnz,) float64, J^mu's values (m)
    a_ptr: np.ndarray    # (m + 1,) int64, CSC column pointers of A
    a_idx: np.ndarray    # (nnz_A,) int64, their row (dof) indices
    a_val: np.ndarray    # (nnz_A,) float64, A's values


class Coefficients(NamedTuple):
    """Per Lame part a (row 0 lambda, row 1 mu) and point q (column), see :mod:`kernels.materials`."""

    k: np.ndarray        # (2, P) elastic moduli of the parts (Pa)
    eta: np.ndarray      # (2, P) their dashpot viscosities (Pa s)
    alpha: np.ndarray    # (2, P) relaxation rates of the internal variables (1/s)
    g: np.ndarray        # (2, P) gains of the internal variables (Pa)
    scale: np.ndarray    # (P,) the scalar the point's KKT block was divided by (its eta_mu or k_mu; 1 dynamic)
    omega: np.ndarray    # (P,) CSM gain (1/s), eqs. (7)-(9)


class Segment(NamedTuple):
    """Loads and constraint targets on a segment, linear in tau = t - t_start (s)."""

    f: np.ndarray        # (n, P) load vector at the segment's start (N)
    f_rate: np.ndarray   # (n, P) its slope (N/s)
    b: np.ndarray        # (m, P) constraint targets A^T u = b at the start (m)
    b_rate: np.ndarray   # (m, P) their slope (m/s)


class Workspace(NamedTuple):
    """Preallocated work arrays of one batch and phase; the kernels allocate nothing."""

    k1: np.ndarray       # (n_blocks, n, P) RK4 stage slopes
    k2: np.ndarray
    k3: np.ndarray
    k4: np.ndarray
    y_stage: np.ndarray  # (n_blocks, n, P) the state at a stage
    z_lam: np.ndarray    # (n, P) the lambda part's argument of the connection product
    z_mu: np.ndarray     # (n, P) the mu part's
    force: np.ndarray    # (n, P) internal force J^lam z_lam + J^mu z_mu
    rhs: np.ndarray      # (n + m, P) KKT right-hand side, solution in place
    tmp: np.ndarray      # (n + m, P) the solve's work space
    c_res: np.ndarray    # (m, P) constraint residual A^T u - b


class Phase(NamedTuple):
    """One constraint phase as the kernels see it: operators, KKT factors, work arrays."""

    ops: Operators
    lu: LUFactors
    work: Workspace


class StepGuard(NamedTuple):
    """What the time loop watches: divergence and constraint drift, per point."""

    limit: float             # |u| (m) beyond which a point counts as diverged
    unstable: np.ndarray     # (P,) bool, set when a point diverges (its state is zeroed)
    drift: np.ndarray        # (P,) float64, largest |A^T u - b| seen (m)


def workspace(n_blocks: int, n: int, m: int, P: int) -> Workspace:
    """Zeroed work arrays for a batch of P points of a phase with n dofs and m constraints."""
    shp = (n_blocks, n, P)
    return Workspace(*(np.zeros(shp) for _ in range(5)),
                     *(np.zeros((n, P)) for _ in range(3)),
                     np.zeros((n + m, P)), np.zeros((n + m, P)), np.zeros((m, P)))


@nb.njit(cache=True)
def _connection(ops, zl, zm, out):
    """out = J^lam zl + J^mu zm with the assembled matrices (one CSR pattern, two value arrays)."""
    indptr, indices, d_lam, d_mu = ops.j_ptr, ops.j_idx, ops.j_lam, ops.j_mu
    n, P = out.shape
    for i in range(n):
        for q in range(P):
            out[i, q] = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            j = indices[k]
            a = d_lam[k]
            b = d_mu[k]
            for q in range(P):
                out[i, q] += a * zl[j, q] + b * zm[j, q]


@nb.njit(cache=True)
def _constraint_residual(ops, u, ba, bb, tau, out):
    """out[j, q] = (A^T u)[j, q] - b_j(tau), b = ba + tau bb."""
    A_ptr, A_idx, A_val = ops.a_ptr, ops.a_idx, ops.a_val
    m = A_ptr.shape[0] - 1
    P = u.shape[1]
    for j in range(m):
        for q in range(P):
            out[j, q] = -(ba[j, q] + tau * bb[j, q])
        for k in range(A_ptr[j], A_ptr[j + 1]):
            i = A_idx[k]
            a = A_val[k]
            for q in range(P):
                out[j, q] += a * u[i, q]


@nb.njit(cache=True)
def _ATx(ops, x, out):
    """out (m, P) = A^T x for x (n, P)."""
    A_ptr, A_idx, A_val = ops.a_ptr, ops.a_idx, ops.a_val
    m = A_ptr.shape[0] - 1
    P = x.shape[1]
    for j in range(m):
        for q in range(P):
            out[j, q] = 0.0
        for k in range(A_ptr[j], A_ptr[j + 1]):
            i = A_idx[k]
            a = A_val[k]
            for q in range(P):
                out[j, q] += a * x[i, q]


@nb.njit(cache=True)
def _equilibrium(phase, coef, seg, tau, uvl, uvm, use_uv, u_out):
    """QS_MAXWELL / QS_ELASTIC: u from K u - A lam = f + sum_a k_a J^a uv_a, A^T u = b.

    ``use_uv`` False drops the internal-variable term (the elastic system); u_out (n, P).
    """
    ops, lu, work = phase
    k, s = coef.k, coef.scale
    fa, fb, ba, bb = seg
    z1, z2, frc, rhs, tmp = work.z_lam, work.z_mu, work.force, work.rhs, work.tmp
    n, P = u_out.shape
    if use_uv:
        for i in range(n):
            for q in range(P):
                z1[i, q] = k[0, q] * uvl[i, q]
                z2[i, q] = k[1, q] * uvm[i, q]
        _connection(ops, z1, z2, frc)
    else:
        frc[:, :] = 0.0
    for i in range(n):
        for q in range(P):
            rhs[i, q] = (fa[i, q] + tau * fb[i, q] + frc[i, q]) / s[q]
    m = ba.shape[0]
    for j in range(m):
        for q in range(P):
            rhs[n + j, q] = -(ba[j, q] + tau * bb[j, q])
    _kkt_solve(lu, rhs, tmp)
    for i in range(n):
        for q in range(P):
            u_out[i, q] = rhs[i, q]


@nb.njit(cache=True)
def _rhs(kind, tau, Y, dY, phase, coef, seg):
    """dY = F(tau, Y) for one of the systems of the module docstring; Y, dY (n_blocks, n, P)."""
    ops, lu, work = phase
    k, eta, alpha, g, s, omega = coef
    fa, fb, ba, bb = seg
    z1, z2, frc, rhs, tmp, cres = work.z_lam, work.z_mu, work.force, work.rhs, work.tmp, work.c_res
    n, P = Y.shape[1], Y.shape[2]
    m = ba.shape[0]
    if kind == QS_MAXWELL:
        _equilibrium(phase, coef, seg, tau, Y[0], Y[1], True, dY[0])
        for i in range(n):
            for q in range(P):
                ui = dY[0, i, q]
                dY[0, i, q] = alpha[0, q] * (ui - Y[0, i, q])
                dY[1, i, q] = alpha[1, q] * (ui - Y[1, i, q])
        return
    u = Y[0]
    if kind == QS_FLOW:
        _connection(ops, Y[1], Y[2], frc)
        _constraint_residual(ops, u, ba, bb, tau, cres)
        for i in range(n):
            for q in range(P):
                rhs[i, q] = (fa[i, q] + tau * fb[i, q] - frc[i, q]) / s[q]
        for j in range(m):
            for q in range(P):
                rhs[n + j, q] = -(bb[j, q] - omega[q] * cres[j, q])
        _kkt_solve(lu, rhs, tmp)
        for i in range(n):
            for q in range(P):
                vi = rhs[i, q]
                dY[0, i, q] = vi
                dY[1, i, q] = -alpha[0, q] * Y[1, i, q] + g[0, q] * vi
                dY[2, i, q] = -alpha[1, q] * Y[2, i, q] + g[1, q] * vi
        return
    # dynamic forms, eq. (9)
    v = Y[1]
    if kind == DYN_ELASTIC:
        for i in range(n):
            for q in range(P):
                z1[i, q] = k[0, q] * u[i, q]
                z2[i, q] = k[1, q] * u[i, q]
    else:
        for i in range(n):
            for q in range(P):
                z1[i, q] = eta[0, q] * v[i, q] + Y[2, i, q]
                z2[i, q] = eta[1, q] * v[i, q] + Y[3, i, q]
    _connection(ops, z1, z2, frc)
    _constraint_residual(ops, u, ba, bb, tau, cres)   # A^T u - b
    _ATx(ops, v, tmp)                                  # A^T v (tmp rows 0..m-1)
    for i in range(n):
        for q in range(P):
            rhs[i, q] = fa[i, q] + tau * fb[i, q] - frc[i, q]
    for j in range(m):
        for q in range(P):
            w = omega[q]
            rhs[n + j, q] = 2.0 * w * (tmp[j, q] - bb[j, q]) + w * w * cres[j, q]
    _kkt_solve(lu, rhs, tmp)
    for i in range(n):
        for q in range(P):
            dY[0, i, q] = v[i, q]
            dY[1, i, q] = rhs[i, q]
    if kind == DYN_VISCO:
        for i in range(n):
            for q in range(P):
                vi = v[i, q]
                dY[2, i, q] = -alpha[0, q] * Y[2, i, q] + g[0, q] * vi
                dY[3, i, q] = -alpha[1, q] * Y[3, i, q] + g[1, q] * vi


@nb.njit(cache=True)
def _rk4_segment(kind, Y, dt, n_steps, phase, coef, seg, guard):
    """Advance Y (n_blocks, n, P) by n_steps classical RK4 steps of size dt (s).

    After each step a column whose displacement block is non-finite or exceeds
    ``guard.limit`` (m) in magnitude is flagged in ``guard.unstable`` (P,) and zeroed so it
    cannot overflow its neighbours' arithmetic; ``guard.drift`` (P,) keeps the largest
    constraint residual |A^T u - b| seen (CSM forms).
    """
    ops, work = phase.ops, phase.work
    K1, K2, K3, K4, Yt = work.k1, work.k2, work.k3, work.k4, work.y_stage
    cres = work.c_res
    ba, bb = seg.b, seg.b_rate
    limit, unstable, drift = guard
    nb_, n, P = Y.shape
    h2 = 0.5 * dt
    h6 = dt / 6.0
    for step in range(n_steps):
        tau = step * dt
        _rhs(kind, tau, Y, K1, phase, coef, seg)
        for b in range(nb_):
            for i in range(n):
                for q in range(P):
                    Yt[b, i, q] = Y[b, i, q] + h2 * K1[b, i, q]
        _rhs(kind, tau + h2, Yt, K2, phase, coef, seg)
        for b in range(nb_):
            for i in range(n):
                for q in range(P):
                    Yt[b, i, q] = Y[b, i, q] + h2 * K2[b, i, q]
        _rhs(kind, tau + h2, Yt, K3, phase, coef, seg)
        for b in range(nb_):
            for i in range(n):
                for q in range(P):
                    Yt[b, i, q] = Y[b, i, q] + dt * K3[b, i, q]
        _rhs(kind, tau + dt, Yt, K4, phase, coef, seg)
        for b in range(nb_):
            for i in range(n):
                for q in range(P):
                    Y[b, i, q] += h6 * (K1[b, i, q] + 2.0 * K2[b, i, q]
                                        + 2.0 * K3[b, i, q] + K4[b, i, q])
        for q in range(P):
            if unstable[q]:
                continue
            big = 0.0
            for i in range(n):
                a = abs(Y[0, i, q])
                if not (a <= big):      # also catches NaN
                    big = a
            if not (big <= limit):
                unstable[q] = True
                for b in range(nb_):
                    for i in range(n):
                        Y[b, i, q] = 0.0
        n_bad = 0
        for q in range(P):
            n_bad += unstable[q]
        if n_bad == P:
            return
        if kind != QS_MAXWELL:
            _constraint_residual(ops, Y[0], ba, bb, tau + dt, cres)
            for q in range(P):
                if unstable[q]:
                    continue
                for j in range(cres.shape[0]):
                    a = abs(cres[j, q])
                    if a > drift[q]:
                        drift[q] = a


def rk4_amplification(z):
    """RK4's stability function R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24."""
    z = np.asarray(z, dtype=np.complex128)
    return 1.0 + z * (1.0 + z * (0.5 + z * (1.0 / 6.0 + z / 24.0)))


def rk4_stable_step(eigenvalues) -> float:
    """Largest dt with |R(dt s)| <= 1 for every eigenvalue s (1/s); inf if all are 0.

    Bisection along the scaling ray of the whole spectrum, after a coarse scan
    that finds the first failing multiple (RK4's region is not star-shaped near
    the imaginary axis, so the scan guards against skipping a gap).
    """
    s = np.asarray(eigenvalues, dtype=np.complex128).ravel()
    rho = float(np.abs(s).max()) if s.size else 0.0
    if rho == 0.0:
        return np.inf

    def ok(dt):
        return bool(np.all(np.abs(rk4_amplification(dt * s)) <= 1.0 + 1e-12))

    scan = np.linspace(0.02, 3.0, 150) / rho
    good = [ok(dt) for dt in scan]
    if not good[0]:
        hi, lo = scan[0], 0.0
    else:
        first_bad = next((i for i, gd in enumerate(good) if not gd), None)
        if first_bad is None:
            return float(scan[-1])
        lo, hi = scan[first_bad - 1], scan[first_bad]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return float(lo)


def _ray_table(n_theta: int = 2001):
    """RK4's stability radius r(theta) along rays z = r e^{i theta}, theta in [pi/2, pi].

    Each ray of the closed left half-plane meets RK4's region in one interval [0, r]:
    a scan on r (steps of 0.01) finds the first exit, bisection refines it to round-off
    (vectorized over theta). Built at import by every process (each sweep worker too): the
    coarse scan keeps that to ~20 ms, and gives the table of a 0.001 scan bit for bit.
    """
    theta = np.linspace(0.5 * np.pi, np.pi, n_theta)
    e = np.exp(1j * theta)
    r_scan = np.linspace(1e-3, 3.5, 351)
    bad = np.abs(rk4_amplification(r_scan[None, :] * e[:, None])) > 1.0 + 1e-12
    first = np.argmax(bad, axis=1)
    lo, hi = r_scan[np.maximum(first - 1, 0)], r_scan[first]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        out = np.abs(rk4_amplification(mid * e)) > 1.0 + 1e-12
        lo, hi = np.where(out, lo, mid), np.where(out, mid, hi)
    return theta, lo


_THETA, _RADIUS = _ray_table()


def rk4_stable_steps(eigenvalues) -> np.ndarray:
    """Largest stable RK4 step per row of eigenvalues (n_points, n_eig) (1/s) -> (n_points,) s.

    Uses the tabulated radius r(theta) of RK4's region (the smaller of the two bracketing
    table entries, so never optimistic); zero eigenvalues impose nothing; eigenvalues with
    a round-off positive real part are taken on the imaginary axis.
    """
    s = np.atleast_2d(np.asarray(eigenvalues, dtype=np.complex128))
    mag = np.abs(s)
    th = np.clip(np.abs(np.angle(s)), 0.5 * np.pi, np.pi)
    j = np.clip(np.searchsorted(_THETA, th), 1, _THETA.size - 1)
    r = np.minimum(_RADIUS[j - 1], _RADIUS[j])
    with np.errstate(divide="ignore"):
        dt = np.where(mag > 0, r / np.where(mag > 0, mag, 1.0), np.inf)
    return dt.min(axis=1)
