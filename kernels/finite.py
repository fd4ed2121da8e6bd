"""Finite strain: total-Lagrangian linear triangles (plane strain) and tetrahedra, for the three models.

Kinematics, per element (constant on a P1 cell): deformation gradient F = I + grad_X u, Green-Lagrange
strain E = (F^T F - I) / 2 and its rate dE/dt = sym(F^T grad_X v); stress the second Piola-Kirchhoff
S; nodal internal force f_a = V_p F S g_a (g_a = grad_X N_a, V_p the cell's reference volume, times the
thickness h in 2D). Plane strain keeps F_zz = 1, so E_zz = 0 and only in-plane components enter.

Stress laws (``law``):

* ``LAW_PARTS``: the seed paper's Lame-part split carried over to (E, S) (docs/three_element_model.md,
  "Finite strain"): S = z_lam I + 2 Z_mu with, per part a in {lam, mu},

      z_lam = c_lam tr E + e_lam tr dE/dt + s_lam w_lam        (scalar per cell)
      Z_mu  = c_mu  E    + e_mu  dE/dt    + s_mu  W_mu         (symmetric tensor per cell)

  The elastic model is St. Venant-Kirchhoff (c = (lambda, mu), e = s = 0): today's small-strain
  model with epsilon -> E and sigma -> S, so it is recovered at small loads. The viscous models carry
  the internal variables of :mod:`kernels.materials` per cell and part (dynamic form: c = 0, e = eta,
  s = 1 and dw_a/dt = -alpha_a w_a + g_a dE_a/dt; quasi-static Maxwell: c = k, s = -k, w_a the
  dashpot's strain Ev_a with dEv_a/dt = alpha_a (E_a - Ev_a)).
* ``LAW_NEO_HOOKE``: compressible neo-Hookean, W = mu/2 (I_1 - 3) - mu ln J + lambda/2 (ln J)^2,
  S = mu (I - C^-1) + lambda ln J C^-1 (c = (lambda, mu)), plus the internal variables' stress
  s_lam w_lam I + 2 s_mu W_mu: the elastic model (s = 0), and the quasi-static Maxwell model with
  neo-Hookean springs (S = S_nh(E) - H, H = 2 k_mu W_mu the spring's relaxed history, s_mu = -k_mu;
  docs/three_element_model.md section 5). J <= 0 (an inverted cell) gives NaN, which the callers'
  guards report. The other viscous forms keep the parts law's stress (their internal stress W is
  driven by the rate of S_nh instead: :func:`neo_hooke_stress`).

Symmetric tensors per cell are stored in Voigt order: 2D (xx, yy, xy), 3D (xx, yy, zz, xy, yz, xz).
Displacements are node-major, dof = dim * node + component, (n_dofs, P) for P points, as in
:mod:`kernels.integrators`. Units: m, Pa, Pa s, N.
"""
from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np
import scipy.sparse as sp

from .elements import element_dofs

LAW_PARTS, LAW_NEO_HOOKE = 0, 1
#: the elastic laws of a finite-strain point: the elastic model's, and the viscous models' springs
HYPERELASTIC = {"svk": LAW_PARTS, "neo_hookean": LAW_NEO_HOOKE}
KINEMATICS = ("small", "finite")


def n_voigt(dim: int) -> int:
    return 3 if dim == 2 else 6


# -- what the jitted kernels take, by name (compiled to plain structs, as kernels.integrators' are)
class Cells(NamedTuple):
    """A mesh's reference geometry for finite strain (:class:`FiniteOperator`)."""

    dofs: np.ndarray      # (n_cells, k) int64, global DOFs of each cell in local order
    grads: np.ndarray     # (n_cells, dim + 1, dim) grad_X N_a (1/m)
    weight: np.ndarray    # (n_cells,) reference area x thickness, or volume (m^3)


class Fields(NamedTuple):
    """The state of P points: nodal fields and the internal variables per cell."""

    U: np.ndarray         # (n, P) displacements (m)
    V: np.ndarray         # (n, P) velocities (m/s; read only where a rate coefficient is nonzero)
    w_l: np.ndarray       # (n_cells, P) lambda part's internal variable
    W_m: np.ndarray       # (n_cells, ncomp, P) mu part's, Voigt order


class LawRows(NamedTuple):
    """The stress law's coefficients per point (P,) (module docstring): S = z_lam I + 2 Z_mu."""

    cl: np.ndarray        # on tr E (Pa)
    el: np.ndarray        # on tr dE/dt (Pa s)
    sl: np.ndarray        # on w_l
    cm: np.ndarray        # on E (Pa)
    em: np.ndarray        # on dE/dt (Pa s)
    sm: np.ndarray        # on W_m


class FiniteOperator:
    """A mesh's reference geometry for finite strain: shape-function gradients and cell measures.

    Attributes
    ----------
    grads : (n_cells, dim + 1, dim) grad_X N_a of each cell's vertices (1/m).
    weight : (n_cells,) reference area x thickness (2D) or volume (3D) (m^3).
    cells : (n_cells, dim + 1) int64 vertex numbers; dofs : (n_cells, dim (dim + 1)) int64.
    pattern : (indptr, indices) of the assembled tangent (the small-strain J^mu's CSR pattern) and
        ``scatter`` (n_cells * k * k,) the position of every element entry in its data array.
    """

    def __init__(self, mesh, thickness):
        self.mesh = mesh
        self.dim = mesh.dim
        nodes = np.asarray(mesh.nodes, dtype=np.float64)
        cells = np.ascontiguousarray(mesh.cells, dtype=np.int64)
        X = nodes[cells]                                   # (n_cells, dim + 1, dim)
        T = np.transpose(X[:, 1:] - X[:, :1], (0, 2, 1))   # columns x_c - x_0
        Tinv = np.linalg.inv(T)                            # rows: grad N_1..dim
        g = np.empty_like(X)
        g[:, 1:] = Tinv
        g[:, 0] = -Tinv.sum(axis=1)
        meas = np.abs(np.linalg.det(T)) / (2.0 if self.dim == 2 else 6.0)
        self.grads = np.ascontiguousarray(g)
        self.weight = np.ascontiguousarray(meas * (float(thickness) if self.dim == 2 else 1.0))
        self.cells = cells
        self.dofs = element_dofs(mesh).astype(np.int64)
        k = self.dofs.shape[1]
        rows = np.repeat(self.dofs, k, axis=1).ravel()
        cols = np.tile(self.dofs, (1, k)).ravel()
        # where each element entry lands in the CSR data: the pattern of tocsr() on ones, with the
        # entries numbered so the sum of duplicates can be done by bincount
        n = mesh.n_dofs
        probe = sp.coo_matrix((np.ones(rows.size), (rows, cols)), shape=(n, n)).tocsr()
        probe.sort_indices()
        self.pattern = (probe.indptr.astype(np.int64), probe.indices.astype(np.int64))
        pos = np.empty(rows.size, dtype=np.int64)
        ip, ix = self.pattern
        # position of (r, c) in row r's sorted column list
        for_start = ip[rows]
        pos[:] = for_start + _search_sorted_rows(ix, ip, rows, cols)
        self.scatter = pos
        self.nnz = ix.size
        self.geometry = Cells(self.dofs, self.grads, self.weight)

    def assemble(self, K_e) -> sp.csr_matrix:
        """Global CSR (n_dofs, n_dofs) of element matrices (n_cells, k, k)."""
        data = np.bincount(self.scatter, weights=K_e.ravel(), minlength=self.nnz)
        n = self.mesh.n_dofs
        return sp.csr_matrix((data, self.pattern[1], self.pattern[0]), shape=(n, n))


@nb.njit(cache=True, error_model="numpy")
def _search_sorted_rows(ix, ip, rows, cols):
    out = np.empty(rows.size, dtype=np.int64)
    for t in range(rows.size):
        r = rows[t]
        lo, hi = ip[r], ip[r + 1]
        c = cols[t]
        while lo < hi:                   # binary search in the sorted columns of row r
            mid = (lo + hi) // 2
            if ix[mid] < c:
                lo = mid + 1
            else:
                hi = mid
        out[t] = lo - ip[r]
    return out


@nb.njit(cache=True, error_model="numpy")
def _gradient(dofs, grads, p, U, q, dim, out):
    """out (3, 3) = grad_X of the field U[:, q] on cell p (zero outside the in-plane block in 2D)."""
    for i in range(3):
        for J in range(3):
            out[i, J] = 0.0
    nen = dim + 1
    for a in range(nen):
        for i in range(dim):
            ua = U[dofs[p, dim * a + i], q]
            for J in range(dim):
                out[i, J] += ua * grads[p, a, J]


@nb.njit(cache=True, error_model="numpy", inline="always")
def _deformation(dofs, grads, p, U, q, dim, F):
    """F (3, 3) = I + grad_X U[:, q] on cell p."""
    _gradient(dofs, grads, p, U, q, dim, F)
    for i in range(dim):
        F[i, i] += 1.0


@nb.njit(cache=True, error_model="numpy")
def _inverse_sym(C, dim, out):
    """out = C^-1 of the in-plane (2D) or full (3D) symmetric C (3, 3); returns det C."""
    if dim == 2:
        d = C[0, 0] * C[1, 1] - C[0, 1] * C[1, 0]
        out[0, 0] = C[1, 1] / d
        out[1, 1] = C[0, 0] / d
        out[0, 1] = -C[0, 1] / d
        out[1, 0] = -C[1, 0] / d
        return d
    d = (C[0, 0] * (C[1, 1] * C[2, 2] - C[1, 2] * C[2, 1])
         - C[0, 1] * (C[1, 0] * C[2, 2] - C[1, 2] * C[2, 0])
         + C[0, 2] * (C[1, 0] * C[2, 1] - C[1, 1] * C[2, 0]))
    out[0, 0] = (C[1, 1] * C[2, 2] - C[1, 2] * C[2, 1]) / d
    out[0, 1] = (C[0, 2] * C[2, 1] - C[0, 1] * C[2, 2]) / d
    out[0, 2] = (C[0, 1] * C[1, 2] - C[0, 2] * C[1, 1]) / d
    out[1, 0] = (C[1, 2] * C[2, 0] - C[1, 0] * C[2, 2]) / d
    out[1, 1] = (C[0, 0] * C[2, 2] - C[0, 2] * C[2, 0]) / d
    out[1, 2] = (C[0, 2] * C[1, 0] - C[0, 0] * C[1, 2]) / d
    out[2, 0] = (C[1, 0] * C[2, 1] - C[1, 1] * C[2, 0]) / d
    out[2, 1] = (C[0, 1] * C[2, 0] - C[0, 0] * C[2, 1]) / d
    out[2, 2] = (C[0, 0] * C[1, 1] - C[0, 1] * C[1, 0]) / d
    return d


@nb.njit(cache=True, error_model="numpy")
def _voigt_index(dim):
    """(ncomp, 2) index pairs of the Voigt order of the module docstring."""
    if dim == 2:
        return np.array([[0, 0], [1, 1], [0, 1]])
    return np.array([[0, 0], [1, 1], [2, 2], [0, 1], [1, 2], [0, 2]])


@nb.njit(cache=True, error_model="numpy")
def _stress(law, dim, F, Fd, have_rate, iv, vi, c6, wk):
    """S (3, 3) of one cell and point from F, dF/dt (Fd) and the internal variables iv = (w_l, W_m[:]);
    c6 = (cl, el, sl, cm, em, sm) scalars; wk = (E, Ed, Ci, S) (3, 3) work arrays.

    Also leaves E and dE/dt in E, Ed (the rate only where ``have_rate``); S in S. Returns the
    strain energy density of the elastic laws (J/m^3; for the parts law that of c alone)."""
    w_l, W_m = iv
    cl, el, sl, cm, em, sm = c6
    E, Ed, Ci, S = wk
    for I in range(dim):
        for J in range(dim):
            c = 0.0
            cd = 0.0
            for k in range(dim):
                c += F[k, I] * F[k, J]
                if have_rate:
                    cd += F[k, I] * Fd[k, J] + Fd[k, I] * F[k, J]
            E[I, J] = 0.5 * (c - (1.0 if I == J else 0.0))
            Ed[I, J] = 0.5 * cd
    if law == LAW_NEO_HOOKE:
        for I in range(dim):
            for J in range(dim):
                Ci[I, J] = 2.0 * E[I, J] + (1.0 if I == J else 0.0)    # C, inverted in place below
        detC = _inverse_sym(Ci.copy(), dim, Ci)
        if not (detC > 0.0):
            for I in range(dim):
                for J in range(dim):
                    S[I, J] = np.nan
            return np.nan
        lnJ = 0.5 * np.log(detC)
        trC = 0.0
        for I in range(dim):
            trC += 2.0 * E[I, I] + 1.0
        for I in range(dim):
            for J in range(dim):
                S[I, J] = cm * ((1.0 if I == J else 0.0) - Ci[I, J]) + cl * lnJ * Ci[I, J]
        # the internal variables' stress (the neo-Hookean Maxwell spring's history, S = S_nh(E) - H)
        if sl != 0.0:
            for I in range(dim):
                S[I, I] += sl * w_l
        if sm != 0.0:
            for c in range(vi.shape[0]):
                I, J = vi[c, 0], vi[c, 1]
                S[I, J] += 2.0 * sm * W_m[c]
                if I != J:
                    S[J, I] += 2.0 * sm * W_m[c]
        # I_1 - 3 with the plane-strain C_zz = 1 counted (trC over dim, + 1 in 2D)
        return 0.5 * cm * (trC - dim) - cm * lnJ + 0.5 * cl * lnJ * lnJ
    trE = 0.0
    trEd = 0.0
    for I in range(dim):
        trE += E[I, I]
        trEd += Ed[I, I]
    zl = cl * trE + el * trEd + sl * w_l
    eE = 0.0
    for I in range(dim):
        for J in range(dim):
            S[I, J] = 2.0 * (cm * E[I, J] + em * Ed[I, J])
            eE += E[I, J] * E[I, J]
        S[I, I] += zl
    if sm != 0.0:
        for c in range(vi.shape[0]):
            I, J = vi[c, 0], vi[c, 1]
            S[I, J] += 2.0 * sm * W_m[c]
            if I != J:
                S[J, I] += 2.0 * sm * W_m[c]
    return 0.5 * cl * trE * trE + cm * eE


@nb.njit(cache=True, error_model="numpy")
def internal_force(law, dim, cells, fields, rows, out, energy):
    """out (n, P) = sum_p V_p F S g_a, the internal nodal forces (N) of P points.

    ``cells`` the geometry (:class:`Cells`), ``fields`` the state (:class:`Fields`), ``rows`` the law's
    coefficients (:class:`LawRows`); energy (P,) receives the elastic strain energy (J). Cells whose F
    inverts give NaN (neo-Hookean).
    """
    # the element loop inlined with dim a constant: its 2 x 2 / 3 x 3 loops unroll
    if dim == 2:
        _internal_force(law, 2, cells, fields, rows, out, energy)
    else:
        _internal_force(law, 3, cells, fields, rows, out, energy)


@nb.njit(cache=True, error_model="numpy", inline="always")
def _internal_force(law, dim, cells, fields, rows, out, energy):
    dofs, grads, weight = cells.dofs, cells.grads, cells.weight
    U, V, w_l, W_m = fields.U, fields.V, fields.w_l, fields.W_m
    cl, el, sl, cm, em, sm = rows.cl, rows.el, rows.sl, rows.cm, rows.em, rows.sm
    n, P = out.shape
    for i in range(n):
        for q in range(P):
            out[i, q] = 0.0
    for q in range(P):
        energy[q] = 0.0
    nen = dim + 1
    F = np.zeros((3, 3))
    Fd = np.zeros((3, 3))
    S = np.zeros((3, 3))
    wk = (np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3)), S)
    PS = np.zeros((3, 3))
    vi = _voigt_index(dim)
    ncomp = vi.shape[0]
    Wq = np.zeros(ncomp)
    n_cells = dofs.shape[0]
    for p in range(n_cells):
        w = weight[p]
        for q in range(P):
            have_rate = el[q] != 0.0 or em[q] != 0.0
            _deformation(dofs, grads, p, U, q, dim, F)
            if have_rate:
                _gradient(dofs, grads, p, V, q, dim, Fd)
            for c in range(ncomp):
                Wq[c] = W_m[p, c, q]
            psi = _stress(law, dim, F, Fd, have_rate, (w_l[p, q], Wq), vi,
                          (cl[q], el[q], sl[q], cm[q], em[q], sm[q]), wk)
            energy[q] += w * psi
            for i in range(dim):
                for J in range(dim):
                    acc = 0.0
                    for K in range(dim):
                        acc += F[i, K] * S[K, J]
                    PS[i, J] = acc
            for a in range(nen):
                for i in range(dim):
                    acc = 0.0
                    for J in range(dim):
                        acc += PS[i, J] * grads[p, a, J]
                    out[dofs[p, dim * a + i], q] += w * acc


@nb.njit(cache=True, error_model="numpy")
def cell_strains(dim, cells, U, V, tr_out, E_out, rate):
    """Per cell: tr X (n_cells, P) and X in Voigt order (n_cells, ncomp, P), X = E (``rate`` False,
    from U) or dE/dt = sym(F^T grad V) (``rate`` True); ``cells`` the geometry (:class:`Cells`)."""
    if dim == 2:       # dim a constant in the inlined body (see internal_force)
        return _cell_strains(2, cells, U, V, tr_out, E_out, rate)
    return _cell_strains(3, cells, U, V, tr_out, E_out, rate)


@nb.njit(cache=True, error_model="numpy", inline="always")
def _cell_strains(dim, cells, U, V, tr_out, E_out, rate):
    dofs, grads = cells.dofs, cells.grads
    P = U.shape[1]
    F = np.zeros((3, 3))
    G = np.zeros((3, 3))
    vi = _voigt_index(dim)
    for p in range(dofs.shape[0]):
        for q in range(P):
            _deformation(dofs, grads, p, U, q, dim, F)
            if rate:
                _gradient(dofs, grads, p, V, q, dim, G)
            tr = 0.0
            for c in range(vi.shape[0]):
                I, J = vi[c, 0], vi[c, 1]
                acc = 0.0
                for k in range(dim):
                    if rate:
                        acc += F[k, I] * G[k, J] + G[k, I] * F[k, J]
                    else:
                        acc += F[k, I] * F[k, J]
                x = 0.5 * acc if rate else 0.5 * (acc - (1.0 if I == J else 0.0))
                E_out[p, c, q] = x
                if I == J:
                    tr += x
            tr_out[p, q] = tr


@nb.njit(cache=True, error_model="numpy")
def neo_hooke_stress(dim, cells, U, V, cl, cm, out, rate):
    """Per cell, Voigt order, out (n_cells, ncomp, P): the neo-Hookean stress S_nh(E) of U (``rate`` False) or
    its rate dS_nh/dt = (mu - lambda ln J) C^-1 dC C^-1 + lambda/2 tr(C^-1 dC) C^-1, dC = 2 sym(F^T grad V)
    (``rate`` True); cl, cm (P,) its lambda, mu (Pa). NaN where det C <= 0. The viscous models' springs in
    finite strain with ``hyperelastic = 'neo_hookean'`` (docs/three_element_model.md, section 5)."""
    if dim == 2:
        _neo_hooke_stress(2, cells, U, V, cl, cm, out, rate)
    else:
        _neo_hooke_stress(3, cells, U, V, cl, cm, out, rate)


@nb.njit(cache=True, error_model="numpy", inline="always")
def _neo_hooke_stress(dim, cells, U, V, cl, cm, out, rate):
    dofs, grads = cells.dofs, cells.grads
    P = U.shape[1]
    F = np.zeros((3, 3))
    G = np.zeros((3, 3))
    C = np.zeros((3, 3))
    Ci = np.zeros((3, 3))
    Cd = np.zeros((3, 3))
    T = np.zeros((3, 3))
    vi = _voigt_index(dim)
    for p in range(dofs.shape[0]):
        for q in range(P):
            _deformation(dofs, grads, p, U, q, dim, F)
            if rate:
                _gradient(dofs, grads, p, V, q, dim, G)
            for I in range(dim):
                for J in range(dim):
                    c = 0.0
                    cd = 0.0
                    for k in range(dim):
                        c += F[k, I] * F[k, J]
                        if rate:
                            cd += F[k, I] * G[k, J] + G[k, I] * F[k, J]
                    C[I, J] = c
                    Cd[I, J] = cd
            detC = _inverse_sym(C, dim, Ci)
            if not (detC > 0.0):
                for c in range(vi.shape[0]):
                    out[p, c, q] = np.nan
                continue
            lnJ = 0.5 * np.log(detC)
            if not rate:
                for c in range(vi.shape[0]):
                    I, J = vi[c, 0], vi[c, 1]
                    out[p, c, q] = cm[q] * ((1.0 if I == J else 0.0) - Ci[I, J]) + cl[q] * lnJ * Ci[I, J]
                continue
            tr = 0.0                       # tr(C^-1 dC) and T = C^-1 dC C^-1
            for I in range(dim):
                for J in range(dim):
                    tr += Ci[I, J] * Cd[J, I]
                    acc = 0.0
                    for K in range(dim):
                        for L in range(dim):
                            acc += Ci[I, K] * Cd[K, L] * Ci[L, J]
                    T[I, J] = acc
            a = cm[q] - cl[q] * lnJ
            for c in range(vi.shape[0]):
                I, J = vi[c, 0], vi[c, 1]
                out[p, c, q] = a * T[I, J] + 0.5 * cl[q] * tr * Ci[I, J]


@nb.njit(cache=True, error_model="numpy")
def tangent(law, dim, cells, U, q, iv, c4, geometric, out):
    """Element tangent matrices d f_int / d u of point q, out (n_cells, k, k) (N/m).

    K[ai, bk] = V_p (delta_ik g_a . S g_b [geometric] + dE^{ai} : CC : dE^{bk}), dE^{bk} = sym(F^T e_k g_b^T):
    SVK parts CC = lambda I x I + 2 mu II; neo-Hookean CC = lambda C^-1 x C^-1 + 2 (mu - lambda ln J) II_{C^-1}.
    ``geometric`` False leaves the first term out: with (cl, cm) = (eta_lam, eta_mu) and no stress that is
    the matrix of the flowing form's velocity solve, d f / d v. ``iv`` = (w_l (n_cells, P), W_m (n_cells,
    ncomp, P)) the internal variables; ``c4`` = (cl, sl, cm, sm) point q's coefficients.
    """
    if dim == 2:       # dim a constant in the inlined body (see internal_force)
        return _tangent(law, 2, cells, U, q, iv, c4, geometric, out)
    return _tangent(law, 3, cells, U, q, iv, c4, geometric, out)


@nb.njit(cache=True, error_model="numpy", inline="always")
def _tangent(law, dim, cells, U, q, iv, c4, geometric, out):
    dofs, grads, weight = cells.dofs, cells.grads, cells.weight
    w_l, W_m = iv
    cl, sl, cm, sm = c4
    nen = dim + 1
    k = dim * nen
    F = np.zeros((3, 3))
    E = np.zeros((3, 3))
    Ed = np.zeros((3, 3))
    Ci = np.zeros((3, 3))
    S = np.zeros((3, 3))
    wk = (E, Ed, Ci, S)
    dE = np.zeros((k, 3, 3))
    tr = np.zeros(k)
    cc = np.zeros(k)                 # C^-1 : dE (neo-Hookean)
    CdE = np.zeros((k, 3, 3))        # C^-1 dE (neo-Hookean)
    vi = _voigt_index(dim)
    ncomp = vi.shape[0]
    Wq = np.zeros(ncomp)
    for p in range(dofs.shape[0]):
        w = weight[p]
        _deformation(dofs, grads, p, U, q, dim, F)
        for c in range(ncomp):
            Wq[c] = W_m[p, c, q]
        if geometric:
            _stress(law, dim, F, F, False, (w_l[p, q], Wq), vi, (cl, 0.0, sl, cm, 0.0, sm), wk)
        elif law == LAW_NEO_HOOKE:
            _stress(law, dim, F, F, False, (0.0, Wq), vi, (cl, 0.0, 0.0, cm, 0.0, 0.0), wk)
        lnJ = 0.0
        if law == LAW_NEO_HOOKE:
            detC = 1.0
            C = np.zeros((3, 3))
            for I in range(dim):
                for J in range(dim):
                    C[I, J] = 2.0 * E[I, J] + (1.0 if I == J else 0.0)
            detC = _inverse_sym(C, dim, Ci)
            lnJ = 0.5 * np.log(detC) if detC > 0 else np.nan
        for b in range(nen):
            for kk in range(dim):
                r = dim * b + kk
                t = 0.0
                for I in range(dim):
                    for J in range(dim):
                        dE[r, I, J] = 0.5 * (F[kk, I] * grads[p, b, J] + F[kk, J] * grads[p, b, I])
                    t += dE[r, I, I]
                tr[r] = t
                if law == LAW_NEO_HOOKE:
                    s = 0.0
                    for I in range(dim):
                        for J in range(dim):
                            s += Ci[I, J] * dE[r, I, J]
                            acc = 0.0
                            for K in range(dim):
                                acc += Ci[I, K] * dE[r, K, J]
                            CdE[r, I, J] = acc
                    cc[r] = s
        for r in range(k):
            a, i = r // dim, r % dim
            for s_ in range(k):
                b, kk = s_ // dim, s_ % dim
                if law == LAW_NEO_HOOKE:
                    tt = 0.0          # tr(C^-1 dE_r C^-1 dE_s)
                    for I in range(dim):
                        for J in range(dim):
                            tt += CdE[r, I, J] * CdE[s_, J, I]
                    val = cl * cc[r] * cc[s_] + 2.0 * (cm - cl * lnJ) * tt
                else:
                    dd = 0.0
                    for I in range(dim):
                        for J in range(dim):
                            dd += dE[r, I, J] * dE[s_, I, J]
                    val = cl * tr[r] * tr[s_] + 2.0 * cm * dd
                if geometric and i == kk:
                    gs = 0.0
                    for I in range(dim):
                        for J in range(dim):
                            gs += grads[p, a, I] * S[I, J] * grads[p, b, J]
                    val += gs
                out[p, r, s_] = w * val


@nb.njit(cache=True, error_model="numpy")
def min_jacobian(dim, cells, U, out):
    """out (P,) = the smallest det F over the cells of each point (<= 0: some cell is inverted)."""
    if dim == 2:       # dim a constant in the inlined body (see internal_force)
        return _min_jacobian(2, cells, U, out)
    return _min_jacobian(3, cells, U, out)


@nb.njit(cache=True, error_model="numpy", inline="always")
def _min_jacobian(dim, cells, U, out):
    dofs, grads = cells.dofs, cells.grads
    P = U.shape[1]
    F = np.zeros((3, 3))
    for q in range(P):
        out[q] = np.inf
    for p in range(dofs.shape[0]):
        for q in range(P):
            _deformation(dofs, grads, p, U, q, dim, F)
            if dim == 2:
                d = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
            else:
                d = (F[0, 0] * (F[1, 1] * F[2, 2] - F[1, 2] * F[2, 1])
                     - F[0, 1] * (F[1, 0] * F[2, 2] - F[1, 2] * F[2, 0])
                     + F[0, 2] * (F[1, 0] * F[2, 1] - F[1, 1] * F[2, 0]))
            if not (d >= out[q]):
                out[q] = d
