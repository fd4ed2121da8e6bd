"""3D linear tetrahedra against independent truth.

What each test trusts instead of the kernels:

* the element matrices: scikit-fem's own P1 linear elasticity on the same tets;
  the lumped mass: volumes from ``np.linalg.det``, summed node by node in Python;
* rigid motions and the constraint checks: translations and rotations written out
  here, dense ``eigvalsh`` for the zero-energy count;
* the patch test: any affine displacement is an exact P1 solution with a constant stress;
* the material models: homogeneous uniaxial creep of a block on a frictionless floor,
  exact for P1, eps_yy = -p J(t), eps_xx = eps_zz = p nu J(t) (Boltzmann superposition for
  a recovery);
* mesh convergence: a manufactured smooth solution (sums of plane waves, whose body force
  is written in closed form) with exact Dirichlet data, and Richardson differences;
* mesh checks, file round trips and point location: hand-built meshes, meshio, affine
  fields (reproduced exactly by P1 interpolation);
* the disc pressure: its total p pi R^2, its mirror symmetry, and an independent polar
  quadrature of the consistent nodal forces;
* the nested-dissection KKT ordering: SuperLU's own ordering and ``spsolve`` of the same
  saddle-point system.
"""
import re

import meshio
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spl

from kernels import (ConstraintSchedule, FEProblem, KKTFactorization, Load, PiecewiseLinear,
                     TetMesh, assemble, barycentric, box_mesh, check_tet_mesh, connection_matrices,
                     creep_compliance, disc_pressure_load, fixed_floor, lame_parameters,
                     lumped_mass, material_batch, pushed_nodes, read_tet_mesh, rigid_body_modes,
                     simulate, simulate_exact, sliding_floor, tet_interpolation_matrix,
                     write_tet_mesh)
from kernels.constraints import ConstraintGroup, ConstraintSet
from kernels.kkt import nested_dissection_order

# ---------------------------------------------------------------- helpers (kernel-free)


def volumes_by_det(nodes, tets):
    """Signed volumes from a determinant per tet (not the kernels' triple product)."""
    p = nodes[tets]
    return np.linalg.det(np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], axis=2)) / 6.0


def perturbed_box(W, H, D, nx, ny, nz, pattern="kuhn", amount=0.2, seed=0):
    """A box mesh whose interior nodes are moved randomly by up to ``amount`` cell sizes.

    The box faces stay planar (only interior nodes move). check_tet_mesh silently re-orders
    inverted tets, so the inputs' own orientations are checked here: an inverted tet would
    make an overlapping mesh that no later check sees.
    """
    m = box_mesh(W, H, D, nx, ny, nz, pattern)
    rng = np.random.default_rng(seed)
    h = np.array([W / nx, H / ny, D / nz])
    lo, hi = m.nodes.min(axis=0), m.nodes.max(axis=0)
    inner = np.all((m.nodes > lo + 1e-9) & (m.nodes < hi - 1e-9), axis=1)
    nodes = m.nodes.copy()
    nodes[inner] += amount * h * rng.uniform(-1.0, 1.0, (inner.sum(), 3))
    assert volumes_by_det(nodes, m.tets).min() > 0.05 * np.prod(h) / 6
    out = check_tet_mesh(nodes, m.tets, "perturbed box")
    assert np.array_equal(out.tets, m.tets)
    return out


def top_faces(mesh):
    """Triangles of tets with all three vertices on y = max (found from the tets alone)."""
    y = mesh.nodes[:, 1]
    on = np.abs(y - y.max()) <= 1e-12 * np.ptp(y)
    faces = [t[list(f)] for t in mesh.tets for f in ((1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2))
             if on[t[list(f)]].all()]
    return np.array(faces)


def top_pressure_load(mesh, p):
    """Uniform pressure p (Pa, downward) on the whole top: p * area / 3 to each face vertex."""
    F = top_faces(mesh)
    P = mesh.nodes[F]
    area = 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)
    f = np.zeros(mesh.n_dofs)
    np.add.at(f, 3 * F.ravel() + 1, np.repeat(-p * area / 3.0, 3))
    return f


def stiffness(mesh, E, nu):
    lam, mu = lame_parameters(E, nu)
    Jl, Jm = connection_matrices(mesh, None)
    return (float(lam) * assemble(mesh, Jl) + float(mu) * assemble(mesh, Jm)).tocsr()


def rigid_modes_by_hand(nodes):
    """3 translations and 3 rotations about the origin, (3 n, 6)."""
    x, y, z = nodes.T
    n = nodes.shape[0]
    R = np.zeros((3 * n, 6))
    for a in range(3):
        R[a::3, a] = 1.0
    R[1::3, 3], R[2::3, 3] = -z, y          # about x: (0, -z, y)
    R[0::3, 4], R[2::3, 4] = z, -x          # about y: (z, 0, -x)
    R[0::3, 5], R[1::3, 5] = -y, x          # about z: (-y, x, 0)
    return R


def prescribed(mesh, nodes, values):
    """Constraint groups holding ``nodes`` at displacement ``values`` (n, 3), one per axis."""
    return [pushed_nodes(mesh, nodes, values[:, d], direction="xyz"[d]) for d in range(3)]


def elastic_static(prob, E, nu, observe=None):
    return simulate(prob, material_batch("elastic", E=E, nu=nu), [1.0], observe=observe).u[0, :, 0]


# ---------------------------------------------------------------- 1. element matrices


@pytest.mark.parametrize("kind", ["mirrored", "kuhn", "perturbed"])
def test_stiffness_equals_scikit_fem_3d_linear_elasticity(kind):
    skfem = pytest.importorskip("skfem")
    from skfem.models.elasticity import linear_elasticity

    E, nu = 2.3e4, 0.37
    # unequal cell sides (and, perturbed, skewed tets), so no entry is right by symmetry alone
    if kind == "perturbed":
        m = perturbed_box(0.04, 0.02, 0.03, 4, 2, 3, "mirrored", amount=0.25, seed=1)
    else:
        m = box_mesh(0.04, 0.02, 0.03, 4, 2, 3, kind)
    lam, mu = lame_parameters(E, nu)
    K = stiffness(m, E, nu)
    sk_mesh = skfem.MeshTet(m.nodes.T.copy(), m.tets.T.copy())
    basis = skfem.Basis(sk_mesh, skfem.ElementVector(skfem.ElementTetP1()))
    K_sk = skfem.asm(linear_elasticity(float(lam), float(mu)), basis)
    # our DOFs are interleaved (3i, 3i+1, 3i+2); map scikit-fem's nodal DOFs onto them
    perm = np.empty(m.n_dofs, dtype=int)
    for c in range(3):
        perm[c::3] = basis.nodal_dofs[c]
    K_sk = K_sk[perm][:, perm]
    assert abs(K - K_sk).max() <= 1e-12 * abs(K_sk).max()


def test_lumped_mass_is_a_quarter_of_each_tet_volume_per_node():
    rho = 1185.0
    m = perturbed_box(0.04, 0.02, 0.03, 4, 2, 3, "mirrored", seed=2)
    M = lumped_mass(m, None, rho)
    assert M.shape == (m.n_dofs,)
    # total: the box's volume (interior perturbation keeps it)
    assert np.isclose(M[0::3].sum(), rho * 0.04 * 0.02 * 0.03, rtol=1e-13)
    V = volumes_by_det(m.nodes, m.tets)
    want = np.zeros(m.n_nodes)
    for t, v in zip(m.tets, V):
        for a in t:
            want[a] += rho * v / 4.0
    for c in range(3):
        np.testing.assert_allclose(M[c::3], want, rtol=1e-13)
    with pytest.raises(ValueError, match="thickness=None"):
        lumped_mass(m, 0.075, rho)           # a 3D mesh has no thickness


# ---------------------------------------------------------------- 2. rigid motions, restraint


def test_rigid_motions_give_no_force_and_K_has_exactly_six_zero_modes():
    m = perturbed_box(1.0, 0.5, 0.8, 3, 2, 3, "mirrored", seed=3)
    R = rigid_modes_by_hand(m.nodes)
    Jl, Jm = connection_matrices(m, None)
    for J in (assemble(m, Jl), assemble(m, Jm)):
        assert abs(J @ R).max() <= 1e-12 * abs(J).max() * np.abs(R).max()
        assert abs(J - J.T).max() <= 1e-14 * abs(J).max()
    # the kernels' modes span the same 6D space as the hand-written ones
    Rk = rigid_body_modes(m)
    assert Rk.shape == (m.n_dofs, 6)
    assert np.linalg.matrix_rank(np.hstack([R, Rk]), tol=1e-10) == 6
    # a tiny mesh, dense: symmetric PSD with exactly 6 zero eigenvalues
    t = box_mesh(1.0, 0.5, 0.8, 2, 1, 2, "kuhn")
    w = np.linalg.eigvalsh(stiffness(t, 1.0, 0.3).toarray())
    assert w.min() >= -1e-12 * w.max()
    assert np.sum(w < 1e-10 * w.max()) == 6
    assert w[6] > 1e-4 * w.max()             # and the 7th is well clear of zero


def test_constraint_sets_that_leave_a_rigid_motion_free_are_refused():
    m = box_mesh(1.0, 0.5, 0.8, 4, 2, 4, "mirrored")
    b = m.boundary_nodes("bottom")
    sel = lambda dofs, name: ConstraintGroup(
        name, sp.csc_matrix((np.ones(len(dofs)), (dofs, np.arange(len(dofs)))), shape=(m.n_dofs, len(dofs))),
        np.zeros(len(dofs)))
    # floor held vertically only: x, z translations and the rotation about y are free
    y_only = sel(3 * b + 1, "y_only")
    # plus one pin in x and z at the centre: the rotation about y is still free
    c = b[np.argmin((m.nodes[b, 0] - 0.5) ** 2 + (m.nodes[b, 2] - 0.4) ** 2)]
    one_pin = sel(np.concatenate([3 * b + 1, [3 * c, 3 * c + 2]]), "one_pin")
    for g in (y_only, one_pin):
        with pytest.raises(ValueError, match="free to drift"):
            ConstraintSet((g,)).check_restrains(m)
        with pytest.raises(ValueError, match="free to drift"):
            FEProblem(m, None, 1.0, ConstraintSchedule.always(g))
    # the hand-built set really leaves exactly one rigid motion free: the rotation about y
    M = one_pin.A.T @ rigid_modes_by_hand(m.nodes)
    s = np.linalg.svd(M, compute_uv=False)
    assert s[-1] <= 1e-12 * s[0] and s[-2] > 1e-3 * s[0]
    # the kernels' floors restrain everything; the sliding floor's pins add only 3 constraints
    for g in (sliding_floor(m), fixed_floor(m)):
        ConstraintSet((g,)).check_restrains(m)
    assert sliding_floor(m).A.shape[1] == b.size + 3
    with pytest.raises(ValueError, match="free to drift"):
        FEProblem(m, None, 1.0, ConstraintSchedule.always())
    with pytest.raises(ValueError, match="thickness"):
        FEProblem(m, 0.075, 1.0, ConstraintSchedule.always(fixed_floor(m)))


# ---------------------------------------------------------------- 3. patch test


def test_patch_test_reproduces_an_affine_field_with_constant_stress_on_an_irregular_mesh():
    m = perturbed_box(1.0, 0.6, 0.8, 4, 3, 4, "kuhn", amount=0.25, seed=4)
    G = np.array([[1.0, -0.3, 0.2], [0.4, -0.7, 0.1], [-0.25, 0.5, 0.6]]) * 1e-3
    c = np.array([2e-4, -1e-4, 3e-4])
    exact = m.nodes @ G.T + c
    bn = np.unique(np.concatenate([m.boundary_nodes(s) for s in
                                   ("left", "right", "bottom", "top", "front", "back")]))
    inner = np.setdiff1d(np.arange(m.n_nodes), bn)
    assert inner.size >= 18     # enough free nodes for the test to mean something
    E, nu = 3e4, 0.3
    prob = FEProblem(m, None, 1.0, ConstraintSchedule.always(*prescribed(m, bn, exact[bn])))
    u = elastic_static(prob, E, nu).reshape(-1, 3)
    scale = np.abs(exact).max()
    assert np.abs(u[inner] - exact[inner]).max() <= 1e-10 * scale
    assert np.abs(u - exact).max() <= 1e-10 * scale
    # constant stress: each tet's displacement gradient from its own vertices, then Hooke
    p, U = m.nodes[m.tets], u[m.tets]
    dX = np.stack([p[:, k] - p[:, 0] for k in (1, 2, 3)], axis=2)      # (n_tets, 3, 3) columns
    dU = np.stack([U[:, k] - U[:, 0] for k in (1, 2, 3)], axis=2)
    grad = dU @ np.linalg.inv(dX)
    eps = 0.5 * (grad + grad.transpose(0, 2, 1))
    lam, mu = lame_parameters(E, nu)
    sig = lam * np.trace(eps, axis1=1, axis2=2)[:, None, None] * np.eye(3) + 2 * mu * eps
    e0 = 0.5 * (G + G.T)
    sig0 = lam * np.trace(e0) * np.eye(3) + 2 * mu * e0
    assert np.abs(sig - sig0).max() <= 1e-8 * np.abs(sig0).max()
    # no interior node carries a force: K u vanishes at the free DOFs
    r = (stiffness(m, E, nu) @ u.ravel()).reshape(-1, 3)
    assert np.abs(r[inner]).max() <= 1e-9 * np.abs(r).max()


# ---------------------------------------------------------------- 4. creep and recovery

W, H, D, RHO, P, NU = 0.04, 0.02, 0.03, 1185.0, 800.0, 0.3
CASES = [
    ("elastic", dict(E=1.5e4)),
    ("maxwell", dict(E=1.5e4, C=4e4)),
    ("three_element", dict(E=1.5e4, C_ela=6e3, C_vis=5e4)),
]


def block(profile, pattern="mirrored", n=(2, 2, 2)):
    mesh = box_mesh(W, H, D, *n, pattern)
    return mesh, FEProblem(mesh, None, RHO, ConstraintSchedule.always(sliding_floor(mesh)),
                           [Load("pressure", top_pressure_load(mesh, P), profile)])


def compliance(model, kw, t, t_off=None):
    E, C_ela = kw["E"], kw.get("C_ela", 0.0)
    C_vis = kw.get("C", kw.get("C_vis", np.inf))
    J = creep_compliance(model, t, E, C_ela, C_vis)
    if t_off is not None:
        J = J - np.where(t >= t_off, creep_compliance(model, np.maximum(t - t_off, 0.0), E, C_ela, C_vis), 0.0)
    return J


def homogeneous_field(mesh, J):
    """Uniaxial stress -p in y: u (n_t, n_nodes, 3) with the floor at y = 0 and the sliding
    floor's pin (the bottom node nearest the centre in x, z) fixed in x and z."""
    b = np.flatnonzero(np.abs(mesh.nodes[:, 1]) <= 1e-12)
    centre = 0.5 * (mesh.nodes.min(axis=0) + mesh.nodes.max(axis=0))
    pin = mesh.nodes[b[np.argmin((mesh.nodes[b, 0] - centre[0]) ** 2 + (mesh.nodes[b, 2] - centre[2]) ** 2)]]
    x, y, z = mesh.nodes.T
    e_lat, e_yy = P * NU * J, -P * J
    return np.stack([e_lat[:, None] * (x - pin[0]), e_yy[:, None] * y, e_lat[:, None] * (z - pin[2])], axis=2)


@pytest.mark.parametrize("model,kw", CASES)
@pytest.mark.parametrize("pattern", ["mirrored", "kuhn"])
def test_homogeneous_creep_matches_uniaxial_closed_form(model, kw, pattern):
    mesh, prob = block(PiecewiseLinear.constant(1.0), pattern)
    t = np.linspace(0.0, 6.0, 13)
    want = homogeneous_field(mesh, compliance(model, kw, t))
    scale = np.abs(want).max()
    mat = material_batch(model, nu=NU, **kw)
    got = simulate(prob, mat, t, dt=0.01).u[:, :, 0].reshape(t.size, -1, 3)
    # whole field, every node: what remains is RK4's error
    assert np.abs(got - want).max() <= 1e-9 * scale
    exact = simulate_exact(prob, mat, t).u[:, :, 0].reshape(t.size, -1, 3)
    assert np.abs(exact - want).max() <= 1e-12 * scale


@pytest.mark.parametrize("model,kw", CASES)
def test_homogeneous_recovery_matches_superposition(model, kw):
    t_off = 3.0
    mesh, prob = block(PiecewiseLinear.box(t_off), "kuhn", n=(2, 1, 2))
    t = np.linspace(0.0, 8.0, 17)
    want = homogeneous_field(mesh, compliance(model, kw, t, t_off))
    scale = np.abs(want).max()
    mat = material_batch(model, nu=NU, **kw)
    got = simulate(prob, mat, t, dt=0.01).u[:, :, 0].reshape(t.size, -1, 3)
    assert np.abs(got - want).max() <= 1e-9 * scale
    exact = simulate_exact(prob, mat, t).u[:, :, 0].reshape(t.size, -1, 3)
    assert np.abs(exact - want).max() <= 1e-12 * scale
    # elastic recovers fully, Maxwell keeps its flow, three-element its series flow
    top = np.flatnonzero(np.abs(mesh.nodes[:, 1] - H) <= 1e-12)
    final = got[-1, top, 1].mean() / np.abs(got[:, top, 1]).max()
    if model == "elastic":
        assert abs(final) < 1e-12
    else:
        assert final < -0.05


# ---------------------------------------------------------------- 5. constraint drift


def pushed_patch_problem(depth, t_ramp):
    mesh = box_mesh(1.0, 0.5, 1.0, 4, 2, 4, "mirrored")
    top = mesh.boundary_nodes("top")
    xz = mesh.nodes[top][:, [0, 2]]
    patch = top[np.all(np.abs(xz - 0.5) <= 0.25 + 1e-9, axis=1)]      # 3 x 3 nodes, centred
    assert patch.size == 9
    push = pushed_nodes(mesh, patch, depth, PiecewiseLinear.ramp_hold(t_ramp))
    return mesh, patch, FEProblem(mesh, None, 1.0, ConstraintSchedule.always(fixed_floor(mesh), push))


@pytest.mark.parametrize("form,model,kw,dt", [
    ("quasi_static", "three_element", dict(E=50.0, C_ela=5.0, C_vis=40.0), 0.01),
    ("dynamic", "three_element", dict(E=50.0, C_ela=0.5, C_vis=40.0), None),   # its own stable step
])
def test_pushed_patch_drift_stays_at_round_off(form, model, kw, dt):
    depth = -0.02
    mesh, patch, prob = pushed_patch_problem(depth, 1.0)
    t = np.linspace(0.0, 1.5, 7)
    res = simulate(prob, material_batch(model, nu=0.35, **kw), t, form=form, dt=dt)
    assert res.n_steps[0] > 50                 # the drift bound is over many RK4 steps
    assert res.drift[0] <= 1e-12 * abs(depth)
    uy = res.u[:, 3 * patch + 1, 0]
    np.testing.assert_allclose(uy, (depth * np.minimum(t, 1.0))[:, None] * np.ones(patch.size),
                               rtol=0, atol=1e-12 * abs(depth))
    floor = mesh.boundary_nodes("bottom")
    fd = np.concatenate([3 * floor + c for c in range(3)])
    assert np.abs(res.u[:, fd, 0]).max() <= 1e-12 * abs(depth)
    # and the body does respond: something besides the patch moves
    assert np.abs(res.u[-1, :, 0]).max() >= abs(depth) - 1e-15
    free = np.setdiff1d(np.arange(mesh.n_nodes), np.concatenate([patch, floor]))
    assert np.abs(res.u[-1, 3 * free + 1, 0]).max() > 0.05 * abs(depth)


# ---------------------------------------------------------------- 6. mesh convergence

E_MS, NU_MS = 1e4, 0.3
# u = sum_w a_w sin(k_w . x + th_w): f = -div sigma = sum_w ((lam + mu)(a.k) k + mu |k|^2 a) sin(...)
WAVES = [(np.array([1.1, 2.3, -0.7]), np.array([1.0, -0.4, 0.6]) * 1e-3, 0.3),
         (np.array([-0.9, 1.4, 1.8]), np.array([0.2, 0.8, -0.5]) * 1e-3, 1.1)]
# a 4-point, degree-2 rule on a tet (barycentric coordinates of the points)
_QA, _QB = 0.5854101966249685, 0.1381966011250105
TET_Q = np.full((4, 4), _QB) + (_QA - _QB) * np.eye(4)


def manufactured_u(X):
    return sum(a[None] * np.sin(X @ k + th)[:, None] for k, a, th in WAVES)


def manufactured_f(X):
    lam, mu = (float(v) for v in lame_parameters(E_MS, NU_MS))
    return sum(((lam + mu) * (a @ k) * k + mu * (k @ k) * a)[None] * np.sin(X @ k + th)[:, None]
               for k, a, th in WAVES)


def consistent_body_load(mesh):
    """f_a = int f N_a dV by the 4-point rule on every tet (n_dofs,)."""
    p = mesh.nodes[mesh.tets]
    V = volumes_by_det(mesh.nodes, mesh.tets)
    f = np.zeros((mesh.n_nodes, 3))
    for q in range(4):
        F = manufactured_f(np.einsum("v,tvd->td", TET_Q[q], p)) * (V / 4.0)[:, None]
        for v in range(4):
            np.add.at(f, mesh.tets[:, v], TET_Q[q, v] * F)
    return f.ravel()


def test_observed_mesh_order_is_two_for_a_smooth_solution():
    # Kuhn's pattern is translation-invariant, so the error at a node shared by all levels has
    # an h^2 expansion (Blum, Lin & Rannacher) and Richardson differences see its order.
    # Small box: k h stays small (asymptotic range) on 4 x 2 x 4 cells already.
    Wm, Hm, Dm = 0.25, 0.125, 0.25
    pts = np.array([[0.5 * Wm, 0.5 * Hm, 0.5 * Dm], [0.25 * Wm, 0.5 * Hm, 0.75 * Dm]])  # nodes on all levels
    at_pts, nodal_err = [], []
    for n in (4, 8, 16):
        m = box_mesh(Wm, Hm, Dm, n, n // 2, n, "kuhn")
        bn = np.unique(m.boundary_faces())
        sched = ConstraintSchedule.always(*prescribed(m, bn, manufactured_u(m.nodes[bn])))
        prob = FEProblem(m, None, 1.0, sched, [Load("body", consistent_body_load(m))])
        u = elastic_static(prob, E_MS, NU_MS)
        at_pts.append((tet_interpolation_matrix(m, pts) @ u).reshape(-1, 3))
        nodal_err.append(np.abs(u.reshape(-1, 3) - manufactured_u(m.nodes)).max())
    u1, u2, u4 = at_pts
    order = np.log2(np.linalg.norm(u1 - u2, axis=1) / np.linalg.norm(u2 - u4, axis=1))
    assert np.all((1.5 <= order) & (order <= 2.5)), order
    # converging to the manufactured solution, not to something else, at order 2
    exact = manufactured_u(pts)
    assert np.all(np.linalg.norm(u4 - exact, axis=1) < 0.35 * np.linalg.norm(u2 - exact, axis=1))   # order > 1.5
    nodal_order = np.log2(np.array(nodal_err[:-1]) / np.array(nodal_err[1:]))
    assert np.all((1.6 <= nodal_order) & (nodal_order <= 2.4)), nodal_order
    assert nodal_err[-1] <= 1e-3 * np.abs(manufactured_u(m.nodes)).max()


# ---------------------------------------------------------------- 7. mesh checks and files


def _tet_nodes():
    # a triangle (0, 1, 2) in z = 0, apexes above (3, 5) and below (4)
    return np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0],
                     [0.2, 0.2, 1.0], [0.2, 0.2, -1.0], [0.3, 0.1, 2.0]])


def test_check_tet_mesh_names_each_fault():
    nodes = _tet_nodes()
    good = [[0, 1, 2, 3], [0, 2, 1, 4]]
    check_tet_mesh(nodes[:5], good)                                           # accepted
    with pytest.raises(ValueError, match=r"my mesh: 1 degenerate \(zero-volume\) tetrahedra"):
        flat = np.vstack([nodes[:5], [[0.5, 0.5, 0.0]]])                     # coplanar with 0, 1, 2
        check_tet_mesh(flat, good + [[0, 1, 2, 5]], "my mesh")
    with pytest.raises(ValueError, match="1 node\\(s\\) belong to no tetrahedron, e.g. \\[5\\]"):
        check_tet_mesh(nodes, good)                                           # node 5 unused
    with pytest.raises(ValueError, match="face\\(s\\) shared by more than two tetrahedra"):
        check_tet_mesh(nodes, good + [[0, 1, 2, 5]])                         # 3 tets on face 012
    bad = nodes[:5].copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        check_tet_mesh(bad, good)
    with pytest.raises(ValueError, match=re.escape("index nodes outside [0, 4]")):
        check_tet_mesh(nodes[:5], [[0, 1, 2, 3], [0, 2, 1, 7]])
    with pytest.raises(ValueError, match=re.escape("index nodes outside [0, 4]")):
        check_tet_mesh(nodes[:5], [[0, 1, 2, 3], [0, 2, 1, -1]])
    with pytest.raises(ValueError, match="repeated vertex"):
        check_tet_mesh(nodes[:5], [[0, 1, 2, 3], [0, 2, 2, 4]])
    with pytest.raises(ValueError, match="shape"):
        check_tet_mesh(nodes[:5, :2], good)


def test_inverted_tets_are_reordered_to_positive_volume():
    m = box_mesh(1.0, 0.5, 0.8, 3, 2, 2, "kuhn")
    tets = m.tets.copy()
    tets[::3] = tets[::3][:, [1, 0, 2, 3]]                                    # every third inverted
    assert volumes_by_det(m.nodes, tets)[::3].max() < 0
    out = check_tet_mesh(m.nodes, tets)
    V = volumes_by_det(out.nodes, out.tets)
    assert V.min() > 0
    np.testing.assert_allclose(V, np.abs(volumes_by_det(m.nodes, tets)), rtol=1e-12)
    assert np.array_equal(np.sort(out.tets, axis=1), np.sort(tets, axis=1))  # same vertex sets
    np.testing.assert_allclose(out.volumes(), V, rtol=1e-12)


def test_tet_mesh_files_round_trip_and_bad_files_are_named(tmp_path):
    m = box_mesh(0.04, 0.02, 0.03, 3, 2, 2, "mirrored")
    path = tmp_path / "box.vtu"
    write_tet_mesh(path, m, point_data={"u": np.arange(3.0 * m.n_nodes).reshape(-1, 3)})
    back = read_tet_mesh(path)
    assert isinstance(back, TetMesh) and back.dim == 3
    np.testing.assert_array_equal(back.nodes, m.nodes)
    np.testing.assert_array_equal(back.tets, m.tets)
    np.testing.assert_array_equal(meshio.read(path).point_data["u"][:, 2], np.arange(2.0, 3 * m.n_nodes, 3))
    # written in mm, read back in m
    write_tet_mesh(tmp_path / "mm.vtu", m, scale=1e3)
    np.testing.assert_allclose(read_tet_mesh(tmp_path / "mm.vtu", scale=1e-3).nodes, m.nodes, rtol=1e-15)
    # extra blocks (surface triangles) are ignored and unused points dropped, the rest renumbered
    pts = np.vstack([[[9.0, 9.0, 9.0]], m.nodes])
    meshio.write(tmp_path / "mixed.vtu", meshio.Mesh(pts, [("triangle", m.boundary_faces() + 1),
                                                          ("tetra", m.tets + 1)]))
    mixed = read_tet_mesh(tmp_path / "mixed.vtu")
    np.testing.assert_array_equal(mixed.nodes, m.nodes)
    np.testing.assert_array_equal(mixed.tets, m.tets)
    # only triangles: refused, naming the missing cell type
    tri = tmp_path / "surface.vtu"
    meshio.write(tri, meshio.Mesh(m.nodes, [("triangle", m.boundary_faces())]))
    with pytest.raises(ValueError, match="no 4-node tetrahedra \\('tetra' cells\\).*triangle"):
        read_tet_mesh(tri)
    with pytest.raises(ValueError, match=re.escape(str(tmp_path / "missing.msh"))):
        read_tet_mesh(tmp_path / "missing.msh")


@pytest.mark.parametrize("ext", ["vtu", "msh", "vtk", "xdmf"])
def test_an_unreadable_mesh_file_is_a_value_error_naming_the_file(tmp_path, ext):
    # meshio answers some unparsable files with sys.exit(1) (SystemExit, not an Exception):
    # read_tet_mesh must still turn that into a ValueError, never end the caller's process
    junk = tmp_path / f"junk_file.{ext}"
    junk.write_bytes(b"this is not a mesh\n")
    with pytest.raises(ValueError, match=re.escape(str(junk))):
        read_tet_mesh(junk)


def _tet_set(nodes, tets):
    return {tuple(sorted(map(tuple, np.round(nodes[t], 12)))) for t in tets}


def test_mirrored_box_is_mirror_symmetric_and_kuhn_is_not():
    size = np.array([4.0, 2.0, 6.0])
    m = box_mesh(*size, 4, 2, 6, "mirrored")
    assert m.n_nodes == 5 * 3 * 7 and m.n_tets == 6 * 4 * 2 * 6
    assert np.all(m.volumes() > 0) and np.isclose(m.volumes().sum(), size.prod(), rtol=1e-14)
    k = box_mesh(*size, 4, 2, 6, "kuhn")
    node_set = lambda P: set(map(tuple, np.round(P, 12)))
    for axis in range(3):
        R = m.nodes.copy()
        R[:, axis] = size[axis] - R[:, axis]
        assert node_set(R) == node_set(m.nodes)
        assert _tet_set(R, m.tets) == _tet_set(m.nodes, m.tets)
        Rk = k.nodes.copy()
        Rk[:, axis] = size[axis] - Rk[:, axis]
        assert _tet_set(Rk, k.tets) != _tet_set(k.nodes, k.tets)            # the test can fail


@pytest.mark.parametrize("pattern", ["mirrored", "kuhn"])
def test_box_mesh_is_conforming_with_outward_boundary_faces(pattern):
    size = np.array([1.0, 0.5, 0.8])
    m = box_mesh(*size, 3, 2, 3, pattern)
    F = m.boundary_faces()
    P = m.nodes[F]
    n = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
    # a hanging face inside a non-conforming mesh would add to the surface area
    assert np.isclose(0.5 * np.linalg.norm(n, axis=1).sum(),
                      2 * (size[0] * size[1] + size[1] * size[2] + size[0] * size[2]), rtol=1e-13)
    # outward: away from the tet each face belongs to (the opposite vertex is inside)
    assert np.all(np.einsum("ij,ij->i", n, P.mean(axis=1) - 0.5 * size) > 0)
    for side, (axis, val) in {"left": (0, 0), "right": (0, 1), "bottom": (1, 0), "top": (1, 1),
                              "front": (2, 0), "back": (2, 1)}.items():
        got = m.boundary_nodes(side)
        want = np.flatnonzero(np.isclose(m.nodes[:, axis], val * size[axis]))
        assert np.array_equal(np.sort(got), want)


# ---------------------------------------------------------------- 8. interpolation


def test_interpolation_is_exact_for_affine_fields_and_refuses_outside_points():
    m = perturbed_box(1.0, 0.5, 0.8, 3, 2, 3, "mirrored", seed=5)
    G = np.array([[0.3, -0.2, 0.1], [-0.1, 0.4, 0.25], [0.05, -0.3, 0.2]])
    c = np.array([1.0, -0.5, 0.25])
    u = (m.nodes @ G.T + c).ravel()
    rng = np.random.default_rng(6)
    pts = rng.uniform([0.01, 0.01, 0.01], [0.99, 0.49, 0.79], (40, 3))
    pts = np.vstack([pts, [[1.0, 0.5, 0.8], [0.0, 0.0, 0.0]]])             # corners too
    want = pts @ G.T + c
    got = (tet_interpolation_matrix(m, pts) @ u).reshape(-1, 3)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-13)
    # components (0, 1): rows [x0, y0, x1, y1, ...], a 2D scene's marker layout
    P2 = tet_interpolation_matrix(m, pts, components=(0, 1))
    assert P2.shape == (2 * len(pts), m.n_dofs)
    np.testing.assert_allclose(P2 @ u, want[:, :2].ravel(), rtol=0, atol=1e-13)
    np.testing.assert_allclose((tet_interpolation_matrix(m, pts, components=(2,)) @ u), want[:, 2],
                               rtol=0, atol=1e-13)
    # barycentric weights: non-negative, sum 1, and they rebuild the point in its tet
    tet, w = barycentric(m, pts)
    assert w.min() >= -1e-10 and np.allclose(w.sum(axis=1), 1.0, rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.einsum("pa,pad->pd", w, m.nodes[m.tets[tet]]), pts, atol=1e-14)
    with pytest.raises(ValueError, match="point 1 .* lies outside the mesh"):
        tet_interpolation_matrix(m, [[0.5, 0.25, 0.4], [0.5, 0.6, 0.4]])     # above the top
    with pytest.raises(ValueError, match="outside the mesh"):
        tet_interpolation_matrix(m, [[-1e-3, 0.25, 0.4]])


# ---------------------------------------------------------------- 9. disc pressure


def disc_reference(mesh, centre, R, p, n_r=64, n_t=768):
    """-p int_disc N_a dA by an independent polar rule (Gauss-Legendre in r, uniform in theta),
    each quadrature point located in the top triangles by its own barycentric coordinates."""
    g, gw = np.polynomial.legendre.leggauss(n_r)
    r = 0.5 * R * (g + 1.0)
    th = (np.arange(n_t) + 0.5) * 2 * np.pi / n_t
    rr, tt = np.meshgrid(r, th, indexing="ij")
    q = np.column_stack([centre[0] + (rr * np.cos(tt)).ravel(), centre[1] + (rr * np.sin(tt)).ravel()])
    wq = (0.5 * R * gw[:, None] * r[:, None] * (2 * np.pi / n_t) * np.ones((1, n_t))).ravel()
    f = np.zeros(mesh.n_dofs)
    taken = np.zeros(len(q), bool)
    for F in top_faces(mesh):
        xz = mesh.nodes[F][:, [0, 2]]
        T = np.column_stack([xz[1] - xz[0], xz[2] - xz[0]])
        l12 = np.linalg.solve(T, (q - xz[0]).T).T
        lam = np.column_stack([1 - l12.sum(axis=1), l12])
        ins = (lam.min(axis=1) >= -1e-12) & ~taken
        taken |= ins
        f[3 * F + 1] += -p * (lam[ins] * wq[ins, None]).sum(axis=0)
    assert taken.all()
    return f


def test_disc_pressure_load_total_symmetry_and_consistent_nodal_forces():
    m = box_mesh(1.0, 0.5, 1.0, 8, 2, 8, "mirrored")
    p, R = 1200.0, 0.3
    F_total = p * np.pi * R**2
    f = disc_pressure_load(m, [[0.5, 0.5], [0.5, 0.62]], R, p)
    assert f.shape == (m.n_dofs, 2)
    np.testing.assert_allclose(-f.sum(axis=0), F_total, rtol=1e-13)
    # only vertical forces, all downward, all on the top face
    assert np.all(f[0::3] == 0) and np.all(f[2::3] == 0) and np.all(f <= 0)
    loaded = np.flatnonzero(np.any(f[1::3] != 0, axis=1))
    assert np.allclose(m.nodes[loaded, 1], 0.5)
    x, z = m.nodes[:, 0], m.nodes[:, 2]
    # centred disc on a mirror-symmetric mesh: no moment about the disc centre
    fy = f[1::3, 0]
    assert abs(fy @ (x - 0.5)) <= 1e-3 * F_total * R and abs(fy @ (z - 0.5)) <= 1e-3 * F_total * R
    # moved in z: sum_a N_a x_a = x, so the forces' centroid is the disc's centre (up to the rim
    # quadrature, O(h / levels))
    fy = f[1::3, 1]
    h = 1.0 / 8
    assert abs(fy @ x / fy.sum() - 0.5) <= h / 16 and abs(fy @ z / fy.sum() - 0.62) <= h / 16
    # node by node against the independent polar quadrature; finer levels come closer
    for k, centre in enumerate([(0.5, 0.5), (0.5, 0.62)]):
        ref = disc_reference(m, centre, R, p)
        assert np.isclose(-ref.sum(), F_total, rtol=1e-4)
        err16 = np.abs(f[:, k] - ref).max()
        err64 = np.abs(disc_pressure_load(m, centre, R, p, levels=64)[:, 0] - ref).max()
        assert err16 <= 0.01 * np.abs(ref).max()
        assert err64 < 0.5 * err16
    with pytest.raises(ValueError, match="covers no part of the top face"):
        disc_pressure_load(m, [5.0, 5.0], R, p)
    with pytest.raises(ValueError, match="radius"):
        disc_pressure_load(m, [0.5, 0.5], 0.0, p)


# ---------------------------------------------------------------- 10. nested-dissection KKT


def test_nested_dissection_kkt_solves_like_superlu_and_fills_less():
    rng = np.random.default_rng(7)
    m = box_mesh(1.0, 0.5, 1.0, 6, 3, 6, "mirrored")
    A = sliding_floor(m).A
    B = (assemble(m, connection_matrices(m, None)[1]) + 1.5 * assemble(m, connection_matrices(m, None)[0]))
    order = nested_dissection_order(m)
    assert np.array_equal(np.sort(order), np.arange(m.n_dofs))
    assert np.array_equal(order[1::3], order[0::3] + 1)                       # a node's DOFs together
    r = rng.standard_normal((m.n_dofs, 3))
    c = rng.standard_normal((A.shape[1], 3))
    x0, l0 = KKTFactorization(B, A).solve(r, c)
    x1, l1 = KKTFactorization(B, A, order).solve(r, c)
    assert np.abs(x1 - x0).max() <= 1e-10 * np.abs(x0).max()
    assert np.abs(l1 - l0).max() <= 1e-10 * np.abs(l0).max()
    # and both are the saddle-point system's solution
    K = sp.bmat([[B, -A], [-A.T, None]], format="csc")
    ref = spl.spsolve(K, np.vstack([r, c]))
    assert np.abs(np.vstack([x1, l1]) - ref).max() <= 1e-10 * np.abs(ref).max()
    # the FEProblem path (nested dissection for 3D meshes) gives the same static solution
    f = top_pressure_load(m, 1.0)
    prob = FEProblem(m, None, 1.0, ConstraintSchedule.always(sliding_floor(m)), [Load("p", f)])
    E, nu = 2.0, 0.3
    u = elastic_static(prob, E, nu)
    Kf = sp.bmat([[stiffness(m, E, nu), -A], [-A.T, None]], format="csc")
    u_ref = spl.spsolve(Kf, np.concatenate([f, np.zeros(A.shape[1])]))[: m.n_dofs]
    assert np.abs(u - u_ref).max() <= 1e-10 * np.abs(u_ref).max()
    # fill: nested dissection needs fewer factor entries than SuperLU's MMD on a mid-size box
    # (2.91M vs 3.28M here; on 12 x 6 x 12 cells MMD still wins, 0.83M vs 0.96M, so not smaller)
    big = box_mesh(2.0, 1.0, 2.0, 16, 8, 16, "mirrored")
    Jl, Jm = connection_matrices(big, None)
    Bb = assemble(big, Jm) + 1.5 * assemble(big, Jl)
    Ab = fixed_floor(big).A
    nd = KKTFactorization(Bb, Ab, nested_dissection_order(big))
    mmd = KKTFactorization(Bb, Ab)
    assert nd.nnz < mmd.nnz
