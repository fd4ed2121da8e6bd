"""Element matrices of linear triangles (seed paper, eqs. 1-6) and their assembly.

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
"""
from __future__ import annotations

import numba as nb
import numpy as np
import scipy.sparse as sp

from .mesh import TriMesh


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


def connection_matrices(mesh: TriMesh, thickness: float):
    """Partial connection matrices of every triangle, eqs. (3)-(4).

    Parameters
    ----------
    mesh : TriMesh
    thickness : float
        Out-of-plane thickness h (m), > 0.

    Returns
    -------
    J_lam, J_mu : ndarray (n_tris, 6, 6)
        Element matrices in the local DOF order [u_i, v_i, u_j, v_j, u_k, v_k] (m).
    """
    if not (np.isfinite(thickness) and thickness > 0):
        raise ValueError(f"thickness must be a positive finite length, got {thickness}")
    J_lam = np.empty((mesh.n_tris, 6, 6))
    J_mu = np.empty((mesh.n_tris, 6, 6))
    _connection_matrices(mesh.nodes, mesh.tris, float(thickness), J_lam, J_mu)
    return J_lam, J_mu


def element_dofs(mesh: TriMesh) -> np.ndarray:
    """Global DOF numbers of each triangle (n_tris, 6), in local order."""
    t = mesh.tris
    return np.ascontiguousarray(np.stack([2 * t, 2 * t + 1], axis=2).reshape(-1, 6))


def assemble(mesh: TriMesh, J_p: np.ndarray) -> sp.csr_matrix:
    """Sum element matrices (n_tris, 6, 6) into a global CSR matrix (n_dofs, n_dofs).

    COO triplets with duplicates summed by ``tocsr()`` (eq. 5): no two writers
    ever touch one entry.
    """
    dofs = element_dofs(mesh)
    rows = np.repeat(dofs, 6, axis=1).ravel()
    cols = np.tile(dofs, (1, 6)).ravel()
    return sp.coo_matrix((J_p.ravel(), (rows, cols)), shape=(mesh.n_dofs, mesh.n_dofs)).tocsr()


def lumped_mass(mesh: TriMesh, thickness: float, density: float) -> np.ndarray:
    """Diagonal of the lumped inertia matrix M (n_dofs,), eq. (6) (kg).

    Each triangle gives rho h S_p / 3 to each vertex, in both directions.
    """
    if not (np.isfinite(density) and density > 0):
        raise ValueError(f"density must be positive and finite, got {density}")
    if not (np.isfinite(thickness) and thickness > 0):
        raise ValueError(f"thickness must be a positive finite length, got {thickness}")
    m_node = np.zeros(mesh.n_nodes)
    np.add.at(m_node, mesh.tris.ravel(), np.repeat(density * thickness * mesh.areas() / 3.0, 3))
    return np.repeat(m_node, 2)


@nb.njit(cache=True)
def _apply_connection(J_lam, J_mu, dofs, x_lam, x_mu, c_lam, c_mu, out):
    """out[:, q] = c_lam[q] J^lam x_lam[:, q] + c_mu[q] J^mu x_mu[:, q], element by element.

    J_lam, J_mu (n_tris, 6, 6); dofs (n_tris, 6); x_lam, x_mu, out (n_dofs, n_points);
    c_lam, c_mu (n_points,). ``out`` is overwritten. Serial scatter: one writer.
    """
    n_points = out.shape[1]
    out[:, :] = 0.0
    xl = np.empty((6, n_points))
    xm = np.empty((6, n_points))
    for p in range(J_lam.shape[0]):
        for a in range(6):
            da = dofs[p, a]
            for q in range(n_points):
                xl[a, q] = c_lam[q] * x_lam[da, q]
                xm[a, q] = c_mu[q] * x_mu[da, q]
        for a in range(6):
            da = dofs[p, a]
            for b in range(6):
                jl = J_lam[p, a, b]
                jm = J_mu[p, a, b]
                for q in range(n_points):
                    out[da, q] += jl * xl[b, q] + jm * xm[b, q]


class ConnectionOperator:
    """Matrix-free action of coefficient-weighted connection matrices on a batch.

    ``apply(x_lam, x_mu, c_lam, c_mu, out)`` computes, for every column q (one
    parameter point), ``c_lam[q] J^lambda x_lam[:, q] + c_mu[q] J^mu x_mu[:, q]``
    into the preallocated ``out`` (n_dofs, n_points).
    """

    def __init__(self, mesh: TriMesh, thickness: float):
        self.mesh = mesh
        self.J_lam, self.J_mu = connection_matrices(mesh, thickness)
        self.dofs = element_dofs(mesh)

    def apply(self, x_lam, x_mu, c_lam, c_mu, out):
        _apply_connection(self.J_lam, self.J_mu, self.dofs, x_lam, x_mu, c_lam, c_mu, out)
        return out

    def assembled(self):
        """Global sparse (J^lambda, J^mu), CSR (n_dofs, n_dofs)."""
        return assemble(self.mesh, self.J_lam), assemble(self.mesh, self.J_mu)
