"""Meshes, element matrices (eqs. 1-6) and assembly against independent references."""
import numpy as np
import pytest

from kernels import (assemble, check_mesh, connection_matrices, interpolation_matrix,
                     lame_parameters, lumped_mass, rectangle_mesh, rigid_body_modes)
from naive import connection_matrices_literal


@pytest.mark.parametrize("pattern", ["right", "union_jack"])
def test_rectangle_mesh_ccw_and_covering(pattern):
    m = rectangle_mesh(3.0, 2.0, 6, 4, pattern)
    assert m.n_nodes == 7 * 5 and m.n_tris == 2 * 6 * 4
    S = m.areas()
    assert np.all(S > 0)
    assert np.isclose(S.sum(), 6.0, rtol=1e-14)


def test_union_jack_is_mirror_symmetric():
    m = rectangle_mesh(4.0, 2.0, 4, 2, "union_jack")
    mirror = lambda P: np.column_stack([4.0 - P[:, 0], P[:, 1]])
    tri_set = lambda P: {tuple(sorted(map(tuple, np.round(P[t], 12)))) for t in m.tris}
    assert tri_set(m.nodes) == tri_set(mirror(m.nodes))


def test_bad_meshes_are_rejected():
    nodes = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [2.0, 0.0]])
    with pytest.raises(ValueError, match="clockwise"):
        check_mesh(nodes, [[0, 2, 1]])
    with pytest.raises(ValueError, match="degenerate"):
        check_mesh(nodes, [[0, 1, 3]])
    with pytest.raises(ValueError, match="nodes outside"):
        check_mesh(nodes, [[0, 1, 7]])
    with pytest.raises(ValueError, match="n_tris"):
        check_mesh(nodes, np.zeros((0, 3), int))
    with pytest.raises(ValueError, match="width"):
        rectangle_mesh(-1.0, 1.0, 2, 2)
    with pytest.raises(ValueError, match="nx"):
        rectangle_mesh(1.0, 1.0, 0, 2)


def test_connection_matrices_equal_the_papers_literal_formulas():
    rng = np.random.default_rng(3)
    m = rectangle_mesh(1.0, 0.5, 3, 2, "union_jack")
    nodes = m.nodes + 0.03 * rng.standard_normal(m.nodes.shape)   # skewed triangles
    m = check_mesh(nodes, m.tris)
    Jl, Jm = connection_matrices(m, 0.7)
    for p in range(m.n_tris):
        rl, rm = connection_matrices_literal(m.nodes[m.tris[p]], 0.7)
        np.testing.assert_allclose(Jl[p], rl, rtol=1e-13, atol=1e-13 * np.abs(rl).max())
        np.testing.assert_allclose(Jm[p], rm, rtol=1e-13, atol=1e-13 * np.abs(rm).max())


@pytest.mark.parametrize("pattern", ["right", "union_jack"])
def test_stiffness_equals_scikit_fem_plane_strain(pattern):
    skfem = pytest.importorskip("skfem")
    from skfem.models.elasticity import linear_elasticity

    E, nu, h = 2.3e4, 0.37, 0.075
    m = rectangle_mesh(0.075, 0.03, 6, 4, pattern)
    lam, mu = lame_parameters(E, nu)
    Jl, Jm = connection_matrices(m, h)
    K = lam * assemble(m, Jl) + mu * assemble(m, Jm)
    sk_mesh = skfem.MeshTri(m.nodes.T.copy(), m.tris.T.copy())
    basis = skfem.Basis(sk_mesh, skfem.ElementVector(skfem.ElementTriP1()))
    K_sk = h * skfem.asm(linear_elasticity(float(lam), float(mu)), basis)
    # our DOFs are interleaved (2i, 2i+1); map scikit-fem's nodal DOFs onto them
    perm = np.empty(m.n_dofs, dtype=int)
    perm[0::2] = basis.nodal_dofs[0]
    perm[1::2] = basis.nodal_dofs[1]
    K_sk = K_sk[perm][:, perm]
    diff = abs(K - K_sk).max()
    assert diff <= 1e-12 * abs(K_sk).max()


def test_rigid_body_motions_give_no_force_and_K_is_symmetric_psd():
    m = rectangle_mesh(2.0, 1.0, 5, 3, "right")
    Jl, Jm = connection_matrices(m, 1.0)
    for J in (assemble(m, Jl), assemble(m, Jm)):
        R = rigid_body_modes(m)
        assert abs(J @ R).max() <= 1e-12 * abs(J).max()
        assert abs(J - J.T).max() <= 1e-14 * abs(J).max()
        w = np.linalg.eigvalsh(J.toarray())
        assert w.min() >= -1e-12 * w.max()
    # K has exactly 3 zero-energy modes: the rigid motions
    K = assemble(m, Jl) * 0.5 + assemble(m, Jm)
    w = np.linalg.eigvalsh(K.toarray())
    assert np.sum(w < 1e-10 * w.max()) == 3


def test_lame_parameters_eq1():
    lam, mu = lame_parameters(10.0, 0.25)
    assert np.isclose(lam, 0.25 * 10 / (1.25 * 0.5)) and np.isclose(mu, 4.0)


def test_lumped_mass_conserves_total_mass():
    m = rectangle_mesh(0.075, 0.03, 7, 3, "union_jack")
    M = lumped_mass(m, 0.075, 1185.0)
    assert M.shape == (m.n_dofs,)
    assert np.isclose(M[0::2].sum(), 1185.0 * 0.075 * 0.075 * 0.03, rtol=1e-13)
    np.testing.assert_array_equal(M[0::2], M[1::2])


def test_interpolation_is_exact_for_linear_fields():
    m = rectangle_mesh(2.0, 1.0, 4, 3, "union_jack")
    u = np.zeros(m.n_dofs)
    u[0::2] = 0.3 * m.nodes[:, 0] - 0.2 * m.nodes[:, 1] + 1.0
    u[1::2] = -0.1 * m.nodes[:, 0] + 0.4 * m.nodes[:, 1]
    pts = np.array([[0.33, 0.71], [1.999, 0.001], [1.0, 0.5]])
    got = (interpolation_matrix(m, pts) @ u).reshape(-1, 2)
    want = np.column_stack([0.3 * pts[:, 0] - 0.2 * pts[:, 1] + 1.0, -0.1 * pts[:, 0] + 0.4 * pts[:, 1]])
    np.testing.assert_allclose(got, want, atol=1e-14)
    with pytest.raises(ValueError, match="outside the mesh"):
        interpolation_matrix(m, [[2.5, 0.5]])
