"""Element matrices of linear triangles (seed paper, eqs. 1-6) and tetrahedra, and their assembly.

The partial connection matrices J_p^lambda and J_p^mu of eqs. (3)-(4) are the
volumetric and deviatoric parts of the P1 plane-strain stiffness of triangle
T_p with unit Lame constants:

    J_p^lambda = h S_p  b b^T,          b = grad(div) row of the B matrix,
    J_p^mu     = h S_p  B^T diag(2, 2, 1) B,

where B (3, 6) maps the nodal displacements [u_i, u_j, u_k] to the strain
[eps_xx, eps_yy, gamma_xy]. With the shape-function gradients
dN_i/dx = (eta_j - eta_k) / (2 S_p), dN_i/dy = (xi_k - xi_j) / (2 S_p), the
products h S_p dN_a dN_b are exactly the entries h/(4 S_p) A, B, C of the
paper's eqs. (3)-(4); ``tests/naive.py`` writes eqs. (3)-(4) out literally and the
tests compare the two.

The decomposition carries over to linear tetrahedra T_p of volume V_p: with the constant
shape-function gradients g_a = grad N_a (a = 0..3),

    J_p^lambda[3a + i, 3b + j] = V_p g_a,i g_b,j                      (div u)(div v)
    J_p^mu[3a + i, 3b + j]     = V_p (delta_ij g_a . g_b + g_a,j g_b,i)   2 eps(u) : eps(v)

so K = lambda J^lambda + mu J^mu, eq. (2), in 3D too (no thickness: a 3D mesh has none).
"""
from __future__ import annotations

import numba as nb
import numpy as np
import scipy.sparse as sp



def lame_parameters(E, nu):
    """Lame constants (lambda, mu) from Young's modulus and Poisson's ratio, eq. (1).

    Works elementwise on arrays; the same map turns a viscosity C and its
    Poisson ratio into the viscous Lame pair (lambda^vis, mu^vis).
    Units: those of E (Pa, or Pa s for a viscosity).
    """
    E = np.asarray(E, dtype=np.float64)
    nu = np.asarray(nu, dtype=np.float64)
    with np.errstate(invalid="ignore"):   # E = inf (rigid dashpot) stays inf
        lam = nu * E / ((1.0 + nu) * (1.0 - 2.0 * nu))
        mu = E / (2.0 * (1.0 + nu))
    return lam, mu


@nb.njit(cache=True)
def _connection_matrices(nodes, tris, h, J_lam, J_mu):
    """Fill J_lam, J_mu (n_tris, 6, 6) with eqs. (3)-(4); return the areas (n_tris,)."""
    n_tris = tris.shape[0]
    areas = np.empty(n_tris)
    bx = np.empty(3)
    by = np.empty(3)
    for p in range(n_tris):
        i, j, k = tris[p, 0], tris[p, 1], tris[p, 2]
        xi_i, eta_i = nodes[i, 0], nodes[i, 1]
        xi_j, eta_j = nodes[j, 0], nodes[j, 1]
        xi_k, eta_k = nodes[k, 0], nodes[k, 1]
        S2 = (xi_j - xi_i) * (eta_k - eta_i) - (xi_k - xi_i) * (eta_j - eta_i)
        S = 0.5 * S2
        areas[p] = S
        # 2 S dN/dx and 2 S dN/dy of the three vertices
        bx[0] = eta_j - eta_k
        bx[1] = eta_k - eta_i
        bx[2] = eta_i - eta_j
        by[0] = xi_k - xi_j
        by[1] = xi_i - xi_k
        by[2] = xi_j - xi_i
        c = h / (4.0 * S)
        for a in range(3):
            for b in range(3):
                xx = bx[a] * bx[b]
                yy = by[a] * by[b]
                xy = bx[a] * by[b]
                yx = by[a] * bx[b]
                # lambda part: (div)(div)
                J_lam[p, 2 * a, 2 * b] = c * xx
                J_lam[p, 2 * a, 2 * b + 1] = c * xy
                J_lam[p, 2 * a + 1, 2 * b] = c * yx
                J_lam[p, 2 * a + 1, 2 * b + 1] = c * yy
                # mu part: 2 eps:eps with engineering shear
                J_mu[p, 2 * a, 2 * b] = c * (2.0 * xx + yy)
                J_mu[p, 2 * a, 2 * b + 1] = c * yx
                J_mu[p, 2 * a + 1, 2 * b] = c * xy
                J_mu[p, 2 * a + 1, 2 * b + 1] = c * (2.0 * yy + xx)
    return areas


@nb.njit(cache=True)
def _tet_connection_matrices(nodes, tets, J_lam, J_mu):
    """Fill J_lam, J_mu (n_tets, 12, 12) of linear tetrahedra; return the volumes (n_tets,)."""
    n_tets = tets.shape[0]
    vols = np.empty(n_tets)
    T = np.empty((3, 3))
    g = np.empty((4, 3))
    for p in range(n_tets):
        v0 = tets[p, 0]
        for c in range(3):
            for d in range(3):
                T[d, c] = nodes[tets[p, c + 1], d] - nodes[v0, d]   # columns x_c - x_0
        # inverse by cofactors: rows of T^-1 are grad N_1..3 (N_c = (T^-1 (x - x_0))_c)
        det = (T[0, 0] * (T[1, 1] * T[2, 2] - T[1, 2] * T[2, 1])
               - T[0, 1] * (T[1, 0] * T[2, 2] - T[1, 2] * T[2, 0])
               + T[0, 2] * (T[1, 0] * T[2, 1] - T[1, 1] * T[2, 0]))
        V = det / 6.0
        vols[p] = V
        r = 1.0 / det
        g[1, 0] = (T[1, 1] * T[2, 2] - T[1, 2] * T[2, 1]) * r
        g[1, 1] = (T[0, 2] * T[2, 1] - T[0, 1] * T[2, 2]) * r
        g[1, 2] = (T[0, 1] * T[1, 2] - T[0, 2] * T[1, 1]) * r
        g[2, 0] = (T[1, 2] * T[2, 0] - T[1, 0] * T[2, 2]) * r
        g[2, 1] = (T[0, 0] * T[2, 2] - T[0, 2] * T[2, 0]) * r
        g[2, 2] = (T[0, 2] * T[1, 0] - T[0, 0] * T[1, 2]) * r
        g[3, 0] = (T[1, 0] * T[2, 1] - T[1, 1] * T[2, 0]) * r
        g[3, 1] = (T[0, 1] * T[2, 0] - T[0, 0] * T[2, 1]) * r
        g[3, 2] = (T[0, 0] * T[1, 1] - T[0, 1] * T[1, 0]) * r
        for d in range(3):
            g[0, d] = -(g[1, d] + g[2, d] + g[3, d])
        for a in range(4):
            for b in range(4):
                dot = g[a, 0] * g[b, 0] + g[a, 1] * g[b, 1] + g[a, 2] * g[b, 2]
                for i in range(3):
                    for j in range(3):
                        J_lam[p, 3 * a + i, 3 * b + j] = V * g[a, i] * g[b, j]
                        J_mu[p, 3 * a + i, 3 * b + j] = V * g[a, j] * g[b, i] + (V * dot if i == j else 0.0)
    return vols


def _check_thickness(mesh, thickness):
    if mesh.dim == 3:
        if thickness is not None:
            raise ValueError("a 3D mesh has no thickness: pass thickness=None")
    elif thickness is None or not (np.isfinite(thickness) and thickness > 0):
        raise ValueError(f"thickness must be a positive finite length, got {thickness}")


def connection_matrices(mesh, thickness: float | None):
    """Partial connection matrices of every element, eqs. (3)-(4).

    Parameters
    ----------
    mesh : TriMesh or TetMesh
    thickness : float or None
        Out-of-plane thickness h (m), > 0, of a 2D mesh; None for a 3D mesh.

    Returns
    -------
    J_lam, J_mu : ndarray (n_cells, 2 * 3, 2 * 3) for triangles, (n_cells, 12, 12) for tets
        Element matrices in the local DOF order [u_i, v_i, (w_i,) u_j, ...] (m).
    """
    _check_thickness(mesh, thickness)
    k = (mesh.dim) * (mesh.dim + 1)
    J_lam = np.empty((mesh.cells.shape[0], k, k))
    J_mu = np.empty((mesh.cells.shape[0], k, k))
    if mesh.dim == 3:
        _tet_connection_matrices(mesh.nodes, mesh.tets, J_lam, J_mu)
    else:
        _connection_matrices(mesh.nodes, mesh.tris, float(thickness), J_lam, J_mu)
    return J_lam, J_mu


def element_dofs(mesh) -> np.ndarray:
    """Global DOF numbers of each element (n_cells, dim (dim + 1)), in local order."""
    t, d = mesh.cells, mesh.dim
    return np.ascontiguousarray(np.stack([d * t + c for c in range(d)], axis=2).reshape(t.shape[0], -1))


def assemble(mesh, J_p: np.ndarray) -> sp.csr_matrix:
    """Sum element matrices (n_cells, k, k) into a global CSR matrix (n_dofs, n_dofs).

    COO triplets with duplicates summed by ``tocsr()`` (eq. 5): no two writers
    ever touch one entry.
    """
    dofs = element_dofs(mesh)
    k = dofs.shape[1]
    rows = np.repeat(dofs, k, axis=1).ravel()
    cols = np.tile(dofs, (1, k)).ravel()
    return sp.coo_matrix((J_p.ravel(), (rows, cols)), shape=(mesh.n_dofs, mesh.n_dofs)).tocsr()


def lumped_mass(mesh, thickness: float | None, density: float) -> np.ndarray:
    """Diagonal of the lumped inertia matrix M (n_dofs,), eq. (6) (kg).

    Each triangle gives rho h S_p / 3 to each vertex, in both directions; each
    tetrahedron rho V_p / 4, in all three.
    """
    if not (np.isfinite(density) and density > 0):
        raise ValueError(f"density must be positive and finite, got {density}")
    _check_thickness(mesh, thickness)
    m_node = np.zeros(mesh.n_nodes)
    if mesh.dim == 3:
        np.add.at(m_node, mesh.tets.ravel(), np.repeat(density * mesh.volumes() / 4.0, 4))
    else:
        np.add.at(m_node, mesh.tris.ravel(), np.repeat(density * thickness * mesh.areas() / 3.0, 3))
    return np.repeat(m_node, mesh.dim)


class ConnectionOperator:
    """J^lambda and J^mu of a mesh: element matrices and their assembled, shared-pattern CSR form.

    Attributes
    ----------
    J_lam, J_mu : ndarray (n_cells, k, k), eqs. (3)-(4) (k = 6 for triangles, 12 for tets).
    dofs : ndarray (n_cells, k), global DOFs of each element.
    csr : tuple (indptr, indices, data_lam, data_mu): the assembled J^lambda and J^mu
        on one sparsity pattern, so a jitted kernel applies both in one pass.
    """

    def __init__(self, mesh, thickness: float | None):
        self.mesh = mesh
        self.J_lam, self.J_mu = connection_matrices(mesh, thickness)
        self.dofs = element_dofs(mesh)
        Jl, Jm = self.assembled()
        # assembled from identical (row, col) triplets, so the patterns agree entry for entry
        assert np.array_equal(Jl.indptr, Jm.indptr) and np.array_equal(Jl.indices, Jm.indices)
        self.csr = (Jl.indptr.astype(np.int64), Jl.indices.astype(np.int64),
                    Jl.data.astype(np.float64), Jm.data.astype(np.float64))

    def assembled(self):
        """Global sparse (J^lambda, J^mu), CSR (n_dofs, n_dofs)."""
        return assemble(self.mesh, self.J_lam), assemble(self.mesh, self.J_mu)
