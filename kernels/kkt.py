"""The KKT coefficient matrix of eq. (9), factorized once and solved inside Numba.

    [[B, -A], [-A^T, 0]] [x; lam] = [r; c]

B is the lumped mass M (dynamic form) or a unit-modulus stiffness-like matrix
J^mu + r J^lambda (quasi-static forms; the per-point modulus enters as a scalar
scale). SuperLU (scipy.sparse.linalg.splu) factorizes it once per mesh,
constraint set and B; its L and U factors are handed to jitted triangular
solves, so every RK4 stage of every parameter point reuses them without leaving
Numba. Each column (parameter point) is solved with the same operations in the
same order whatever the batch holds, so results are bit-identical for any
chunking (SuperLU's own multi-right-hand-side solve is not: it uses BLAS-3).

The solves run by rows (the strictly triangular parts in CSR): each unknown gathers its
row's products into one accumulator, instead of scattering every product into memory
(the column form). The floating-point operations and their order are those of the
column form, so the results are the same to the bit; the gather is the faster pattern.
"""
from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spl


class LUFactors(NamedTuple):
    """SuperLU's factors of the N x N KKT matrix, Pr K Pc = L U, as plain arrays.

    The strictly triangular parts in CSR (columns ascending in each row), their diagonals
    apart (L's is SuperLU's unit one), and the row and column permutations.
    """

    L_ptr: np.ndarray    # (N + 1,) int64
    L_idx: np.ndarray    # (nnz_L,) int64
    L_val: np.ndarray    # (nnz_L,) float64
    L_diag: np.ndarray   # (N,) float64
    U_ptr: np.ndarray    # (N + 1,) int64
    U_idx: np.ndarray    # (nnz_U,) int64
    U_val: np.ndarray    # (nnz_U,) float64
    U_diag: np.ndarray   # (N,) float64
    perm_r: np.ndarray   # (N,) int64, row i of K goes to row perm_r[i] of L U
    perm_c: np.ndarray   # (N,) int64, unknown i is column perm_c[i]


class KKTFactorization:
    """LU factors of ``[[B, -A], [-A^T, 0]]`` as plain arrays for :func:`_kkt_solve`.

    Parameters
    ----------
    B : sparse (n, n)
    A : sparse (n, m)
    dof_order : (n,) int, optional
        A fill-reducing order of the n primal unknowns (e.g. :func:`nested_dissection_order`
        of a 3D mesh). Each multiplier is placed right after the last unknown of its
        constraint, so that every pivot of the saddle-point matrix is nonzero, and SuperLU
        factorizes in that order. Default: SuperLU's own MMD ordering of A^T + A, good in 2D
        but slow and fill-heavy on 3D meshes: on a 20 x 9 x 20-cell box (4,410 nodes) it took
        12.9 s for 8.0M factor entries, nested dissection 0.36 s for 5.5M; on 28 x 12 x 28
        cells (10,933 nodes) 233 s against 2.2 s (21.6M entries). On small meshes (12 x 6 x 12
        cells) MMD fills less (0.83M against 0.96M entries); both are fast there.

    Attributes
    ----------
    n, m : sizes of the primal and multiplier blocks.
    lu : LUFactors, the factors as the jitted solves take them.
    """

    def __init__(self, B, A, dof_order=None):
        B = sp.csc_matrix(B)
        A = sp.csc_matrix(A)
        self.n, self.m = A.shape
        K = sp.bmat([[B, -A], [-A.T, None]], format="csc")
        order = None
        if dof_order is not None:
            order = _saddle_order(np.asarray(dof_order, dtype=np.int64), A)
            K = K[order][:, order].tocsc()
        try:
            f = spl.splu(K, permc_spec="MMD_AT_PLUS_A" if order is None else "NATURAL",
                         diag_pivot_thresh=0.1)
        except RuntimeError as exc:   # "Factor is exactly singular"
            raise ValueError(
                "the KKT matrix is singular: the constraints leave the object free to drift, "
                "or some constraints are redundant"
            ) from exc
        L, U = f.L.tocsc(), f.U.tocsc()
        self.nnz = L.nnz + U.nnz
        perm_r, perm_c = f.perm_r.astype(np.int64), f.perm_c.astype(np.int64)
        if order is not None:
            # K[order][:, order] = Kp: b's entry j is Kp's row inv[j] and x_j its unknown inv[j]
            inv = np.argsort(order)
            perm_r, perm_c = perm_r[inv], perm_c[inv]
        self.lu = LUFactors(*_split_diag(L, lower=True), *_split_diag(U, lower=False),
                            perm_r, perm_c)
        self.nbytes = int(sum(a.nbytes for a in self.lu))
        d = np.abs(self.lu.U_diag)   # SuperLU's L has a unit diagonal: U's carries the pivots
        if not np.all(np.isfinite(d)) or d.min() <= 1e-13 * d.max():
            raise ValueError(
                "the KKT matrix is numerically singular: the constraints leave the object free "
                "to drift, or some constraints are redundant"
            )

    def solve(self, r, c, scale=None):
        """Solve for a batch: r (n, P), c (m, P) -> x (n, P), lam (m, P).

        With ``scale`` (P,), solves ``[[scale_q B, -A], [-A^T, 0]]`` column by column.
        """
        r = np.atleast_2d(np.asarray(r, dtype=np.float64).T).T
        P = r.shape[1]
        c = np.asarray(c, dtype=np.float64).reshape(self.m, P)
        scale = np.ones(P) if scale is None else np.asarray(scale, dtype=np.float64)
        rhs = np.empty((self.n + self.m, P))
        tmp = np.empty_like(rhs)
        _kkt_fill_solve(self.lu, r, c, scale, self.n, rhs, tmp)
        return rhs[: self.n], rhs[self.n:]


class StaticKKT:
    """``[[B, -A], [-A^T, 0]]`` factorized by SuperLU for a few static solves (the exact path's
    one solve per load and prescribed displacement), kept as SuperLU's own object.

    :class:`KKTFactorization` hands its factors to Numba, which every RK4 stage needs; splitting
    them costs as much again as the factorization (13 of 32 ms on the 96 x 40 mesh), which a
    handful of solves never repays. Same matrix and ordering as :class:`KKTFactorization`, so
    the solutions agree to round-off.
    """

    def __init__(self, B, A, dof_order=None):
        B = sp.csc_matrix(B)
        A = sp.csc_matrix(A)
        self.n, self.m = A.shape
        K = sp.bmat([[B, -A], [-A.T, None]], format="csc")
        self._order = None
        if dof_order is not None:
            self._order = _saddle_order(np.asarray(dof_order, dtype=np.int64), A)
            K = K[self._order][:, self._order].tocsc()
        try:
            self._f = spl.splu(K, permc_spec="MMD_AT_PLUS_A" if self._order is None else "NATURAL",
                               diag_pivot_thresh=0.1)
        except RuntimeError as exc:
            raise ValueError("the KKT matrix is singular: the constraints leave the object free to drift, "
                             "or some constraints are redundant") from exc
        self.nbytes = int(12 * (self._f.L.nnz + self._f.U.nnz))
        d = np.abs(self._f.U.diagonal())
        if not np.all(np.isfinite(d)) or d.min() <= 1e-13 * d.max():
            raise ValueError("the KKT matrix is numerically singular: the constraints leave the object free "
                             "to drift, or some constraints are redundant")

    def solve(self, r, c, scale=1.0):
        """x (n, k), lam (m, k) of ``[[scale B, -A], [-A^T, 0]] [x; lam] = [r; c]``; r (n, k), c (m, k).

        Column by column: SuperLU's multi-column solve uses BLAS-3, whose rounding depends on
        how many columns come together, and a point's result must not depend on its chunk."""
        r = np.asarray(r, dtype=np.float64).reshape(self.n, -1)
        c = np.asarray(c, dtype=np.float64).reshape(self.m, -1)
        rhs = np.vstack([r / scale, c])
        z = np.empty_like(rhs)
        for j in range(rhs.shape[1]):
            if self._order is None:
                z[:, j] = self._f.solve(rhs[:, j])
            else:
                z[self._order, j] = self._f.solve(rhs[self._order, j])
        return z[: self.n], z[self.n:] * scale


def _saddle_order(dof_order, A):
    """Order of the n + m KKT unknowns: the primal ones in ``dof_order``, each multiplier
    right after the last primal unknown its constraint involves."""
    n, m = A.shape
    if dof_order.shape != (n,) or not np.array_equal(np.sort(dof_order), np.arange(n)):
        raise ValueError(f"dof_order must be a permutation of the {n} primal unknowns")
    pos = np.empty(n, dtype=np.int64)
    pos[dof_order] = np.arange(n)
    A = sp.csc_matrix(A)
    nnz_col = np.diff(A.indptr)
    if np.any(nnz_col == 0):
        raise ValueError("a constraint involves no unknown (an empty column of A)")
    last = np.maximum.reduceat(pos[A.indices], A.indptr[:-1])
    key = np.empty(n + m)
    key[dof_order] = 2.0 * np.arange(n)
    key[n:] = 2.0 * last + 1.0
    return np.argsort(key, kind="stable")


def nested_dissection_order(mesh) -> np.ndarray:
    """A fill-reducing order of the DOFs (n_dofs,): METIS nested dissection of the node graph
    (nodes that share an element), each node's components kept together."""
    import pymetis

    e = mesh.cells
    k = e.shape[1]
    G = sp.csr_matrix((np.ones(e.size * k), (np.repeat(e, k, axis=1).ravel(), np.tile(e, (1, k)).ravel())),
                      shape=(mesh.n_nodes, mesh.n_nodes))
    G.setdiag(0)
    G.eliminate_zeros()
    G.sort_indices()
    perm, _ = pymetis.nested_dissection(pymetis.CSRAdjacency(G.indptr, G.indices))
    perm = np.asarray(perm, dtype=np.int64)
    return (mesh.dim * perm[:, None] + np.arange(mesh.dim)).ravel()


def _split_diag(T, lower: bool):
    T = T.tocsc()
    T.sort_indices()
    n = T.shape[0]
    diag = T.diagonal().astype(np.float64)
    coo = T.tocoo()
    keep = coo.row > coo.col if lower else coo.row < coo.col
    S = sp.csr_matrix((coo.data[keep], (coo.row[keep], coo.col[keep])), shape=(n, n))
    S.sort_indices()
    return (S.indptr.astype(np.int64), S.indices.astype(np.int64), S.data.astype(np.float64), diag)


@nb.njit(cache=True)
def _kkt_solve(lu, X, tmp):
    """In place: X (N, P) <- K^{-1} X with the factors ``lu``; tmp (N, P) is work space."""
    L_ptr, L_idx, L_val, L_diag, U_ptr, U_idx, U_val, U_diag, perm_r, perm_c = lu
    N, P = X.shape
    if P == 1:       # one point: scalar loops (the batched inner loop of length 1 costs ~2x)
        _kkt_solve_1(lu, X.reshape(N), tmp.reshape(tmp.size)[:N])
        return
    for i in range(N):
        pi = perm_r[i]
        for q in range(P):
            tmp[pi, q] = X[i, q]
    for i in range(N):                      # forward: L y = Pr b; row i gathers y_j, j < i ascending
        for k in range(L_ptr[i], L_ptr[i + 1]):
            j = L_idx[k]
            a = L_val[k]
            for q in range(P):
                tmp[i, q] -= a * tmp[j, q]
        d = 1.0 / L_diag[i]
        for q in range(P):
            tmp[i, q] *= d
    for i in range(N - 1, -1, -1):          # backward: U z = y; row i gathers z_j, j > i descending
        for k in range(U_ptr[i + 1] - 1, U_ptr[i] - 1, -1):
            j = U_idx[k]
            a = U_val[k]
            for q in range(P):
                tmp[i, q] -= a * tmp[j, q]
        d = 1.0 / U_diag[i]
        for q in range(P):
            tmp[i, q] *= d
    for i in range(N):                      # x = Pc z
        pc = perm_c[i]
        for q in range(P):
            X[i, q] = tmp[pc, q]


@nb.njit(cache=True)
def _kkt_solve_1(lu, x, t):
    """_kkt_solve for a single right-hand side x (N,) in place; t (N,) work space."""
    L_ptr, L_idx, L_val, L_diag, U_ptr, U_idx, U_val, U_diag, perm_r, perm_c = lu
    N = x.shape[0]
    for i in range(N):
        t[perm_r[i]] = x[i]
    for i in range(N):
        acc = t[i]                          # the batched path's operations, bit for bit
        for k in range(L_ptr[i], L_ptr[i + 1]):
            acc -= L_val[k] * t[L_idx[k]]
        t[i] = acc * (1.0 / L_diag[i])
    for i in range(N - 1, -1, -1):
        acc = t[i]
        for k in range(U_ptr[i + 1] - 1, U_ptr[i] - 1, -1):
            acc -= U_val[k] * t[U_idx[k]]
        t[i] = acc * (1.0 / U_diag[i])
    for i in range(N):
        x[i] = t[perm_c[i]]


@nb.njit(cache=True)
def _kkt_fill_solve(lu, r, c, scale, n, rhs, tmp):
    """rhs <- [x; lam] solving [[s_q B, -A], [-A^T, 0]] [x; lam] = [r; c] per column q."""
    N, P = rhs.shape
    for i in range(n):
        for q in range(P):
            rhs[i, q] = r[i, q] / scale[q]
    for i in range(n, N):
        for q in range(P):
            rhs[i, q] = c[i - n, q]
    _kkt_solve(lu, rhs, tmp)
    for i in range(n, N):
        for q in range(P):
            rhs[i, q] *= scale[q]
