"""Independent verification of the finite-strain kernel (kernels/finite.py, kernels/finite_solve.py).

Each test states the truth it is checked against: an independent FE code (FElupe) on the same mesh,
the small-strain model in the small-load limit, frame indifference, closed-form homogeneous states
(solved here with scipy's brentq, not with the kernel), the closed-form creep of a Maxwell bar, and
energy conservation of the undamped dynamics (with a hand-written RK4 driver that only shares the
internal-force kernel with the project).
"""
import felupe as fem
import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import brentq

from kernels import (ConstraintGroup, ConstraintSchedule, ConstraintSet, FEProblem, Load, PiecewiseLinear,
                     box_mesh, disc_pressure_load, edge_pressure_load, fixed_floor, lame_parameters, lumped_mass,
                     material_batch, pushed_nodes, rectangle_mesh, simulate)
from kernels.elements import ConnectionOperator
from kernels.finite import LAW_NEO_HOOKE, LAW_PARTS, Fields, FiniteOperator, LawRows, internal_force, n_voigt

E_Y, NU = 1.5e4, 0.3
LAM, MU = (float(x) for x in lame_parameters(E_Y, NU))
H2D = 0.075               # thickness of the 2D meshes (m)


def select(n_dofs, dofs):
    dofs = np.asarray(dofs, dtype=np.int64)
    return sp.csc_matrix((np.ones(dofs.size), (dofs, np.arange(dofs.size))), shape=(n_dofs, dofs.size))


def group(mesh, name, nodes, comp, value=0.0):
    """Constraint u[comp] = value on ``nodes`` (a ConstraintGroup with targets b0)."""
    nodes = np.asarray(nodes)
    return ConstraintGroup(name, select(mesh.n_dofs, mesh.dim * nodes + comp), np.full(nodes.size, float(value)))


# ------------------------------------------------------------------------------------------------------------
# 1. FElupe oracle


def _felupe_svk():
    """St. Venant-Kirchhoff as a felupe Material (felupe's own saint_venant_kirchhoff needs tensortrax, which
    is not a dependency): P = F S, S = lambda tr(E) I + 2 mu E, and its exact tangent dP/dF."""
    I = np.eye(3)[:, :, None, None]

    def _S(F, mu, lmbda):
        E = 0.5 * (np.einsum("kIqc,kJqc->IJqc", F, F) - I)
        return lmbda * np.trace(E)[None, None] * I + 2.0 * mu * E

    def stress(x, mu, lmbda):
        F, sv = x[0], x[-1]
        return [np.einsum("iKqc,KJqc->iJqc", F, _S(F, mu, lmbda)), sv]

    def elasticity(x, mu, lmbda):
        F = x[0]
        S = _S(F, mu, lmbda)
        d = np.eye(3)
        FFt = np.einsum("iMqc,kMqc->ikqc", F, F)
        A = (np.einsum("ik,LJqc->iJkLqc", d, S) + lmbda * np.einsum("iJqc,kLqc->iJkLqc", F, F)
             + mu * (np.einsum("iLqc,kJqc->iJkLqc", F, F) + np.einsum("ikqc,JL->iJkLqc", FFt, d)))
        return [A]

    return fem.Material(stress, elasticity, mu=MU, lmbda=LAM)


def felupe_solve(mesh, law, top_disp=None, dead=None):
    """FElupe's static solution on the same nodes and cells (1-point rule: P1), bottom fixed, and either
    the top pushed vertically by ``top_disp`` (x, z free) or the nodal dead load ``dead`` (n_nodes, dim)
    (per unit thickness in 2D). Returns (u (n_nodes, dim), internal force (n_nodes, dim))."""
    dim = mesh.dim
    fm = fem.Mesh(np.array(mesh.nodes, dtype=float), np.array(mesh.cells, dtype=np.int64),
                  "triangle" if dim == 2 else "tetra")
    region = fem.RegionTriangle(fm) if dim == 2 else fem.RegionTetra(fm)
    assert region.quadrature.points.shape[0] == 1          # one point per P1 cell, as the kernel
    field = fem.FieldContainer([fem.FieldPlaneStrain(region, dim=2) if dim == 2 else fem.Field(region, dim=3)])
    y = mesh.nodes[:, 1]
    bnd = {"floor": fem.Boundary(field[0], mask=np.isclose(y, y.min()))}
    items = []
    if top_disp is not None:
        skip = (1, 0) if dim == 2 else (1, 0, 1)
        bnd["top"] = fem.Boundary(field[0], mask=np.isclose(y, y.max()), skip=skip, value=top_disp)
    umat = fem.NeoHookeCompressible(mu=MU, lmbda=LAM) if law == "neo_hookean" else _felupe_svk()
    solid = fem.SolidBody(umat, field)
    items.append(solid)
    if dead is not None:
        pts = np.flatnonzero(np.abs(dead).sum(axis=1) > 0)
        items.append(fem.PointLoad(field, pts, values=dead[pts]))
    step = fem.Step(items=items, boundaries=bnd)
    job = fem.Job(steps=[step])
    job.evaluate(tol=1e-13, verbose=0)
    fint = solid.assemble.vector().toarray().reshape(-1, dim)
    return field[0].values.copy(), fint


def oracle_mesh(dim):
    if dim == 2:
        return rectangle_mesh(0.075, 0.03, 12, 5, "union_jack")
    return box_mesh(0.04, 0.02, 0.03, 4, 2, 3, "mirrored")


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("law", ["neo_hookean", "svk"])
def test_felupe_oracle_prescribed_top_displacement(dim, law):
    """Truth: FElupe (an independent total-Lagrangian FE code) on the same nodes, cells and 1-point rule,
    bottom fixed, top pushed down by 15 % of the height (the same BVP: a ConstraintGroup with targets b0).
    Nodal displacements and the top's reaction agree to solver tolerance (1e-8 relative)."""
    mesh = oracle_mesh(dim)
    Hgt = float(np.ptp(mesh.nodes[:, 1]))
    d = -0.15 * Hgt
    top = mesh.boundary_nodes("top")
    prob = FEProblem(mesh, H2D if dim == 2 else None, 1000.0,
                     ConstraintSchedule.always(fixed_floor(mesh), pushed_nodes(mesh, top, d)), [])
    r = simulate(prob, material_batch("elastic", E=[E_Y], nu=NU), [1.0], kinematics="finite",
                 hyperelastic=law, reactions=("push",))
    assert r.status[0] == "ok", r.reason[0]
    u = r.u[-1, :, 0].reshape(-1, dim)
    uf, ff = felupe_solve(mesh, law, top_disp=d)
    err = np.abs(u - uf).max() / np.abs(uf).max()
    scale = H2D if dim == 2 else 1.0            # felupe's plane strain is per unit thickness
    R, Rf = r.reaction[-1, 0, 0] / scale, ff[top, 1].sum()
    print(f"felupe {dim}D {law}: |du|/|u| = {err:.2e}, reaction {R:.6g} vs {Rf:.6g} N")
    assert np.abs(uf).max() > 0.1 * abs(d)
    assert err <= 1e-8
    assert abs(R - Rf) <= 1e-8 * abs(Rf)


@pytest.mark.parametrize("law", ["neo_hookean", "svk"])
def test_felupe_oracle_dead_load_2d(law):
    """Truth: FElupe under the same nodal dead load (the project's consistent edge-pressure forces divided
    by the thickness, felupe's plane strain being per unit thickness), bottom fixed: displacements agree
    to 1e-8 relative at a load that deforms the block by several per cent."""
    mesh = oracle_mesh(2)
    f = edge_pressure_load(mesh, H2D, 0.0275, 0.0475, 1500.0)
    prob = FEProblem(mesh, H2D, 1000.0, ConstraintSchedule.always(fixed_floor(mesh)),
                     [Load("w", f, PiecewiseLinear.constant())])
    r = simulate(prob, material_batch("elastic", E=[E_Y], nu=NU), [1.0], kinematics="finite", hyperelastic=law)
    assert r.status[0] == "ok", r.reason[0]
    u = r.u[-1, :, 0].reshape(-1, 2)
    uf, _ = felupe_solve(mesh, law, dead=f.reshape(-1, 2) / H2D)
    err = np.abs(u - uf).max() / np.abs(uf).max()
    print(f"felupe dead load {law}: max |u| = {np.abs(uf).max():.3e} m, |du|/|u| = {err:.2e}")
    assert np.abs(uf).max() > 0.03 * 0.03
    assert err <= 1e-8


# ------------------------------------------------------------------------------------------------------------
# 3. objectivity


def rotation(dim, angle):
    c, s = np.cos(angle), np.sin(angle)
    if dim == 2:
        return np.array([[c, -s], [s, c]])
    a = np.array([1.0, 2.0, 2.0]) / 3.0                # a generic axis
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


def force(op, law, U, V=None, wl=None, Wm=None, coef=(LAM, 0.0, 0.0, MU, 0.0, 0.0)):
    n, P = U.shape
    nc = op.cells.shape[0]
    V = np.zeros_like(U) if V is None else V
    wl = np.zeros((nc, P)) if wl is None else wl
    Wm = np.zeros((nc, n_voigt(op.dim), P)) if Wm is None else Wm
    c = [np.full(P, float(x)) for x in coef]
    out = np.empty_like(U)
    energy = np.empty(P)
    internal_force(law, op.dim, op.geometry, Fields(np.ascontiguousarray(U), np.ascontiguousarray(V), wl, Wm),
                   LawRows(*c), out, energy)
    return out, energy


def small_mesh(dim):
    if dim == 2:
        return rectangle_mesh(0.04, 0.03, 4, 3, "union_jack")
    return box_mesh(0.03, 0.02, 0.025, 2, 2, 2)


LAWS = {"svk": (LAW_PARTS, (LAM, 0.0, 0.0, MU, 0.0, 0.0)),
        "neo_hookean": (LAW_NEO_HOOKE, (LAM, 0.0, 0.0, MU, 0.0, 0.0)),
        # viscous parts law: c, eta (rate) and the internal-variable terms all nonzero
        "parts_viscous": (LAW_PARTS, (0.7 * LAM, 0.3 * LAM, -0.4, 0.8 * MU, 0.2 * MU, -0.6)),
        # neo-Hookean springs with the history stress of the inertia-free Maxwell form (S = S_nh(E) - H)
        "neo_hookean_history": (LAW_NEO_HOOKE, (LAM, 0.0, -0.4 * LAM, MU, 0.0, -0.6 * MU))}


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("name", list(LAWS))
def test_objectivity_superposed_rotation(dim, name):
    """Truth: frame indifference. x' = R x + c (a rigid motion superposed on a deformed state, spinning with
    R^T dR/dt = Omega skew) gives the nodal forces f' = R f and the same energy, for the elastic laws and for
    the viscous parts law with nonzero rate terms and internal variables (w, W); a pure rigid rotation of
    the reference (u = (R - I) X) gives zero force and energy (elastic laws) or R times the force of the
    internal variables alone (viscous law)."""
    law, coef = LAWS[name]
    mesh = small_mesh(dim)
    op = FiniteOperator(mesh, H2D)
    X = mesh.nodes
    rng = np.random.default_rng(3)
    size = np.ptp(X, axis=0).max()
    u = 0.04 * size * rng.standard_normal(X.shape)        # a general deformed state (no cell inverted)
    v = 0.5 * size * rng.standard_normal(X.shape)
    nc = op.cells.shape[0]
    wl = rng.standard_normal((nc, 1)) * 0.01
    Wm = rng.standard_normal((nc, n_voigt(dim), 1)) * 0.01
    viscous = name == "parts_viscous"
    if not viscous:
        wl, Wm = None, None
    R = rotation(dim, np.deg2rad(30.0))
    Om = np.zeros((dim, dim))
    Om[0, 1], Om[1, 0] = -2.0, 2.0                     # spin rate (1/s)
    shift = np.arange(1, dim + 1) * 0.01
    col = lambda a: a.reshape(-1, 1)
    f, e = force(op, law, col(u), col(v), wl, Wm, coef)
    x = X + u
    u_r = x @ R.T + shift - X
    v_r = (x @ Om.T + v) @ R.T                         # d/dt (R x) with dR/dt = R Omega
    f_r, e_r = force(op, law, col(u_r), col(v_r), wl, Wm, coef)
    fscale = np.abs(f).max()
    err_f = np.abs(f_r.reshape(-1, dim) - f.reshape(-1, dim) @ R.T).max() / fscale
    err_e = abs(e_r[0] - e[0]) / abs(e[0]) if e[0] != 0 else abs(e_r[0])
    print(f"objectivity {dim}D {name}: |f' - R f|/|f| = {err_f:.1e}, energy rel {err_e:.1e}")
    assert fscale > 0
    assert err_f <= 1e-12 and err_e <= 1e-12
    # a pure rigid rotation of the reference, at rest (velocity of the spin only)
    u_0 = X @ R.T - X
    v_0 = (X @ Om.T) @ R.T
    f0, e0 = force(op, law, col(u_0), col(v_0), wl, Wm, coef)
    if viscous:      # S = 2 s W (+ s w I) alone: the rotated force of the undeformed state
        fw, _ = force(op, law, np.zeros((mesh.n_dofs, 1)), None, wl, Wm, coef)
        err0 = np.abs(f0.reshape(-1, dim) - fw.reshape(-1, dim) @ R.T).max() / fscale
    else:
        err0 = np.abs(f0).max() / fscale
        assert abs(e0[0]) <= 1e-14 * abs(e[0])
    print(f"  rigid rotation 30 deg: |f|/|f_deformed| = {err0:.1e}, energy {e0[0]:.1e} (deformed {e[0]:.3e})")
    assert err0 <= 1e-12


@pytest.mark.parametrize("dim", [2, 3])
def test_small_strain_model_is_not_objective(dim):
    """The control that shows the objectivity test can tell: the linear small-strain force K u of a rigid
    rotation of 30 degrees (u = (R - I) X) is far from zero (of the order of the force of a 4 % deformation),
    while the finite-strain force of the same motion is round-off."""
    mesh = small_mesh(dim)
    co = ConnectionOperator(mesh, H2D if dim == 2 else None)
    Jl, Jm = co.assembled()
    K = LAM * Jl + MU * Jm
    X = mesh.nodes
    R = rotation(dim, np.deg2rad(30.0))
    u_rot = (X @ R.T - X).ravel()
    op = FiniteOperator(mesh, H2D)
    rng = np.random.default_rng(3)
    u_def = 0.04 * np.ptp(X, axis=0).max() * rng.standard_normal(X.shape).ravel()
    scale = np.abs(K @ u_def).max()
    small = np.abs(K @ u_rot).max() / scale
    finite = np.abs(force(op, LAW_PARTS, u_rot.reshape(-1, 1))[0]).max() / scale
    print(f"{dim}D rigid 30 deg: small strain |K u|/scale = {small:.3f}, finite {finite:.1e}")
    assert small > 0.1
    assert finite <= 1e-12
    # and the small-strain model is invariant only to the infinitesimal rotation: 1e-6 rad gives ~1e-6
    R6 = rotation(dim, 1e-6)
    assert np.abs(K @ (X @ R6.T - X).ravel()).max() / scale < 1e-10


# ------------------------------------------------------------------------------------------------------------
# 4. closed-form homogeneous uniaxial states


def uniaxial_closed_form(law, dim, l1):
    """(lateral stretch, nominal stress P11) of the homogeneous uniaxial state with stretch l1, S = 0 on the
    free lateral faces (2D: plane strain, F_zz = 1 and S_zz != 0; 3D: uniaxial stress, two equal lateral
    stretches). Solved with brentq from the laws' formulas, independently of the kernel."""
    if law == "svk":
        E11 = 0.5 * (l1 ** 2 - 1)
        if dim == 2:
            E22 = -LAM * E11 / (LAM + 2 * MU)
            S11 = 4 * MU * (LAM + MU) / (LAM + 2 * MU) * E11
        else:
            E22 = -LAM * E11 / (2 * (LAM + MU))          # = -nu E11
            S11 = LAM * (E11 + 2 * E22) + 2 * MU * E11
        return np.sqrt(1 + 2 * E22), l1 * S11
    n_lat = dim - 1          # lateral directions with S = 0

    def s22(l2):             # S22 l2^2 = mu (l2^2 - 1) + lambda ln J
        return MU * (l2 ** 2 - 1) + LAM * np.log(l1 * l2 ** n_lat)
    l2 = brentq(s22, 1e-3, 1.0 + 1.0 * (l1 < 1), xtol=1e-15, rtol=1e-15)
    J = l1 * l2 ** n_lat
    S11 = MU * (1 - 1 / l1 ** 2) + LAM * np.log(J) / l1 ** 2
    return l2, l1 * S11


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("law", ["svk", "neo_hookean"])
@pytest.mark.parametrize("stretch", [1.25, 0.85])
def test_homogeneous_uniaxial_stretch(dim, law, stretch):
    """Truth: the closed-form homogeneous uniaxial state (uniaxial_closed_form: SVK S11 = 4 mu (lam + mu) /
    (lam + 2 mu) E11 in plane strain, E S11 = E_Young E11 in 3D; neo-Hookean with the lateral stretch from
    S22 = 0 by brentq). Rollers on the x = 0, y = 0 (and z = 0) faces, the x = L face moved by (l1 - 1) L,
    the rest free: the FE state is homogeneous (exactly representable by P1), so nodal displacements equal
    ((l1 - 1) x, (l2 - 1) y, (l2 - 1) z) and the moved face's reaction equals P11 times its reference area."""
    if dim == 2:
        mesh = rectangle_mesh(0.02, 0.01, 4, 3, "union_jack")
        area = 0.01 * H2D
    else:
        mesh = box_mesh(0.02, 0.01, 0.015, 3, 2, 2)
        area = 0.01 * 0.015
    X = mesh.nodes
    L = np.ptp(X[:, 0])
    groups = [group(mesh, "x0", np.flatnonzero(np.isclose(X[:, 0], 0)), 0),
              group(mesh, "y0", np.flatnonzero(np.isclose(X[:, 1], 0)), 1)]
    if dim == 3:
        groups.append(group(mesh, "z0", np.flatnonzero(np.isclose(X[:, 2], 0)), 2))
    groups.append(group(mesh, "pull", np.flatnonzero(np.isclose(X[:, 0], L)), 0, (stretch - 1) * L))
    prob = FEProblem(mesh, H2D if dim == 2 else None, 1000.0, ConstraintSchedule.always(*groups), [])
    r = simulate(prob, material_batch("elastic", E=[E_Y], nu=NU), [1.0], kinematics="finite",
                 hyperelastic=law, reactions=("pull",))
    assert r.status[0] == "ok", r.reason[0]
    l2, P11 = uniaxial_closed_form(law, dim, stretch)
    u = r.u[-1, :, 0].reshape(-1, dim)
    want = X * np.r_[stretch - 1, [l2 - 1] * (dim - 1)]
    err_u = np.abs(u - want).max() / np.abs(want).max()
    R = r.reaction[-1, 0, 0]
    err_R = abs(R - P11 * area) / abs(P11 * area)
    print(f"uniaxial {dim}D {law} l1={stretch}: l2 = {l2:.6f}, P11 = {P11:.2f} Pa, |du|/|u| = {err_u:.1e}, "
          f"reaction rel err {err_R:.1e}")
    assert abs(l2 - 1) > 0.02                            # the lateral strain is there to be got right
    assert err_u <= 1e-9 and err_R <= 1e-9


# ------------------------------------------------------------------------------------------------------------
# 2. small-load limit


def _repeat(m, n):
    from kernels import MaterialBatch
    return MaterialBatch(m.model, *(np.repeat(getattr(m, a), n) for a in
                                    ("E", "C_ela", "C_vis", "nu_ela", "nu_vis1", "nu_vis2")))


SMALL_LOAD_CASES = {
    "elastic_svk": (material_batch("elastic", E=E_Y, nu=NU), "quasi_static", [1.0], None, "svk"),
    "elastic_neo_hookean": (material_batch("elastic", E=E_Y, nu=NU), "quasi_static", [1.0], None, "neo_hookean"),
    "maxwell_qs": (material_batch("maxwell", E=E_Y, C=3e4, nu=NU), "quasi_static", [0.5, 1.0], 0.05, "svk"),
    "three_element_qs": (material_batch("three_element", E=E_Y, C_ela=2e3, C_vis=3e4, nu=NU), "quasi_static",
                         [0.5, 1.0], 0.1, "svk"),
    "three_element_dynamic": (material_batch("three_element", E=E_Y, C_ela=3.0, C_vis=300.0, nu=NU), "dynamic",
                              [0.002, 0.005, 0.01], 5e-4, "svk"),
}


@pytest.mark.parametrize("case", list(SMALL_LOAD_CASES))
def test_small_load_limit_is_the_small_strain_model(case):
    """Truth: finite strain linearizes to the small-strain model (E -> eps, S -> sigma, F -> I), so with the
    same RK4 steps the difference of the two solutions is O(p^2) in the load p: its log-log slope over
    p = 10, 20, 40, 80 Pa is 2 (+/- 0.1), and the relative difference falls like p (-> 0)."""
    m, form, t_out, dt, hyper = SMALL_LOAD_CASES[case]
    mesh = rectangle_mesh(0.075, 0.03, 12, 5)
    p = np.array([10.0, 20.0, 40.0, 80.0])
    f = edge_pressure_load(mesh, H2D, 0.0275, 0.0475, p)         # one load per point
    prob = FEProblem(mesh, H2D, 1000.0, ConstraintSchedule.always(fixed_floor(mesh)),
                     [Load("w", f, PiecewiseLinear.constant())])
    m = _repeat(m, p.size)
    rf = simulate(prob, m, t_out, form=form, dt=dt, kinematics="finite", hyperelastic=hyper)
    rs = simulate(prob, m, t_out, form=form, dt=dt, kinematics="small", subspace=False)
    assert list(rf.status) == ["ok"] * 4 and list(rs.status) == ["ok"] * 4
    d = np.sqrt(((rf.u - rs.u) ** 2).sum(axis=(0, 1)))
    rel = d / np.sqrt((rs.u ** 2).sum(axis=(0, 1)))
    slope = np.polyfit(np.log(p), np.log(d), 1)[0]
    print(f"small-load {case}: rel diff {' '.join(f'{x:.3e}' for x in rel)}, slope {slope:.4f}")
    assert abs(slope - 2.0) <= 0.1
    assert np.all(np.diff(rel) > 0) and rel[0] < 1e-3 and np.allclose(rel[1:] / rel[:-1], 2.0, rtol=0.05)
    assert rel[-1] > 1e-3           # the finite-strain effect is there at 80 Pa (the test can tell)


# ------------------------------------------------------------------------------------------------------------
# 5. creep of a finite-strain Maxwell bar


def bar_problem(P, L=0.04, Hgt=0.01, model=None):
    """Plane-strain bar [0, L] x [0, Hgt], rollers on x = 0 and y = 0, a uniform dead nominal traction P (Pa)
    along +x on x = L (consistent nodal forces); returns (problem, right-edge nodes)."""
    mesh = rectangle_mesh(L, Hgt, 4, 2, "union_jack")
    X = mesh.nodes
    groups = [group(mesh, "x0", np.flatnonzero(np.isclose(X[:, 0], 0)), 0),
              group(mesh, "y0", np.flatnonzero(np.isclose(X[:, 1], 0)), 1)]
    right = mesh.boundary_nodes("right")
    f = np.zeros(mesh.n_dofs)
    y = X[right, 1]
    for a, b, s in zip(right[:-1], right[1:], np.diff(y)):
        f[2 * a] += 0.5 * P * H2D * s
        f[2 * b] += 0.5 * P * H2D * s
    assert np.isclose(f.sum(), P * Hgt * H2D)
    return FEProblem(mesh, H2D, 1000.0, ConstraintSchedule.always(*groups),
                     [Load("pull", f, PiecewiseLinear.constant())]), right


def test_maxwell_bar_creep_closed_form():
    """Truth: the closed-form creep of a finite-strain Maxwell bar with nu = 0 (lambda = 0, no lateral
    strain) under a constant dead nominal stress P: S11 = E (E11 - Ev), dEv/dt = S11 / C and P = l S11 give
    l^3/3 + (P/E) ln l = P t / C + const, with l(0) from the instantaneous SVK response P = E l0 (l0^2 - 1)/2
    (both solved by brentq). RK4 (steps 1, 0.5, 0.25 s by substeps) converges to it at order 4. (At 0.125 s
    the RK4 error, ~6e-12, is below the equilibrium's own tolerance, NEWTON_TOL of |u| ~ 2.5e-11 in stretch:
    the order measured there would be the solver's, not RK4's.)
    """
    Ey, C, P = 1.5e4, 3e4, 3000.0
    prob, right = bar_problem(P)
    L = 0.04
    t = np.array([0.0, 1.0, 2.0, 4.0])
    l0 = brentq(lambda l: Ey * l * (l * l - 1) / 2 - P, 1.0, 2.0, xtol=1e-15, rtol=1e-15)
    K = l0 ** 3 / 3 + P / Ey * np.log(l0)
    lt = np.array([brentq(lambda l: l ** 3 / 3 + P / Ey * np.log(l) - P * tt / C - K, 1.0, 3.0, xtol=1e-15,
                          rtol=1e-15) for tt in t])
    m = material_batch("maxwell", E=[Ey], C=[C], nu=0.0)
    errs = []
    for sub in (1, 2, 4):
        r = simulate(prob, m, t, kinematics="finite", dt=1.0, substeps=sub)
        assert r.status[0] == "ok", r.reason[0]
        u = r.u[:, :, 0]
        l_sim = 1 + u[:, 2 * right] / L
        assert np.abs(u[:, 1::2]).max() <= 1e-12 * L             # no lateral strain
        errs.append(np.abs(l_sim - lt[:, None]).max())
    order = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    print(f"Maxwell creep: l(t) = {np.array2string(lt, precision=6)}, |l_FE - l| at dt 1/0.5/0.25 s = "
          f"{np.array2string(np.array(errs), precision=3)}, order {np.array2string(order, precision=3)}")
    assert lt[-1] - lt[0] > 0.1                      # a finite creep strain
    assert errs[-1] <= 1e-9
    assert np.all((order > 3.7) & (order < 4.3))


def test_neo_hookean_maxwell_bar_creep_closed_form():
    """Truth: the closed-form creep of a finite-strain Maxwell bar with neo-Hookean springs, nu = 0 (lambda = 0:
    no lateral stress at C_22 = 1), under a constant dead nominal stress P. The law S = S_nh(E) - H,
    dH/dt = alpha S (alpha = E/C), with S11_nh = (E/2)(1 - 1/l^2) and P = l S11, integrates to
    -E/l + P ln l = E P t / C + const, l(0) from the instantaneous spring (E/2)(l0 - 1/l0) = P (brentq). The
    quasi-static form (u from equilibrium at each stage, H integrated by RK4) converges to it at order 4. At
    small strain the law is the linear Maxwell model; the SVK bar creeps as l^3/3 + (P/E) ln l instead, 0.1
    further here (the test would not tell the springs apart otherwise)."""
    Ey, C, P = 1.5e4, 3e4, 3000.0
    prob, right = bar_problem(P)
    L = 0.04
    t = np.array([0.0, 1.0, 2.0, 4.0])
    l0 = brentq(lambda l: 0.5 * Ey * (l - 1 / l) - P, 1.0, 2.0, xtol=1e-15, rtol=1e-15)
    K = -Ey / l0 + P * np.log(l0)
    lt = np.array([brentq(lambda l: -Ey / l + P * np.log(l) - Ey * P * tt / C - K, 1.0, 3.0, xtol=1e-15,
                          rtol=1e-15) for tt in t])
    s0 = brentq(lambda a: Ey * a * (a * a - 1) / 2 - P, 1.0, 2.0)
    l_svk = brentq(lambda l: l ** 3 / 3 + P / Ey * np.log(l) - P * 4.0 / C - s0 ** 3 / 3 - P / Ey * np.log(s0),
                   1.0, 3.0)
    assert abs(l_svk - lt[-1]) > 0.05
    m = material_batch("maxwell", E=[Ey], C=[C], nu=0.0)
    errs = []
    for sub in (1, 2, 4, 8):
        r = simulate(prob, m, t, kinematics="finite", hyperelastic="neo_hookean", dt=1.0, substeps=sub)
        assert r.status[0] == "ok", r.reason[0]
        u = r.u[:, :, 0]
        l_sim = 1 + u[:, 2 * right] / L
        assert np.abs(u[:, 1::2]).max() <= 1e-12 * L             # no lateral strain
        errs.append(np.abs(l_sim - lt[:, None]).max())
    order = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    print(f"neo-Hookean Maxwell creep: l(t) = {np.array2string(lt, precision=6)}, |l_FE - l| at dt 1/0.5/0.25/0.125 s"
          f" = {np.array2string(np.array(errs), precision=3)}, order {np.array2string(order, precision=3)}")
    assert lt[-1] - lt[0] > 0.1
    assert errs[-1] <= 2e-9
    assert np.all((order > 3.7) & (order < 4.3))


def test_a_pure_flow_is_the_same_with_either_spring():
    """The three-element model at E = 0 is two dashpots in series (no spring): its internal stress stays 0
    whatever the springs' law, so neo-Hookean and St. Venant-Kirchhoff springs give the same creep, to
    rounding (the neo-Hookean drive g/k was 0/0 there: NaN, every such point 'unstable')."""
    prob, right = bar_problem(300.0)
    m = material_batch("three_element", E=[0.0], nu=0.3, C_ela=[3e3], C_vis=[3e4])
    run = lambda law: simulate(prob, m, [0.5, 1.0], form="quasi_static", kinematics="finite", hyperelastic=law,
                               dt=0.1, subspace=False)
    a, b = run("neo_hookean"), run("svk")
    assert a.status[0] == "ok" and b.status[0] == "ok", a.reason[0]
    assert np.abs(a.u).max() > 1e-4
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-12 * np.abs(b.u).max())


def test_neo_hookean_three_element_bar_creep_matches_its_1d_law():
    """Truth: the 1D law of the inertia-free three-element bar with neo-Hookean springs (nu = 0, a dead nominal
    stress P from t = 0), integrated by scipy's DOP853 to 1e-12: per unit reference area P = l S11,
    S11 = 2 eta_mu dE11/dt + W, dW/dt = -alpha W + gamma dS_nh/dt with S_nh = k_mu (1 - 1/l^2),
    eta_mu = C_ela C_vis / (2 (C_ela + C_vis)), alpha = E / (C_ela + C_vis), gamma = C_vis^2 / (C_ela + C_vis)^2,
    k_mu = E/2, from l = 1, W = 0 (the dashpots allow no jump). The flowing form (a velocity solve per RK4
    stage, W integrated) converges to it at order 4. With SVK springs the drive is gamma 2 k_mu dE11/dt
    instead: the engine's SVK bar matches that law as well, and the two laws differ by far more than
    either error."""
    from scipy.integrate import solve_ivp

    Ey, Ce, Cv, P = 1.5e4, 3e3, 3e4, 3000.0
    km, eta = Ey / 2, Ce * Cv / (2 * (Ce + Cv))
    alpha, gamma = Ey / (Ce + Cv), Cv ** 2 / (Ce + Cv) ** 2

    def rhs(t, y, nh=True):
        l, W = y
        ld = (P / l - W) / (2 * eta * l)
        drive = km * 2 * ld / l ** 3 if nh else 2 * km * l * ld
        return [ld, -alpha * W + gamma * drive]

    t = np.array([0.5, 1.0, 2.0, 3.0])
    ref = solve_ivp(rhs, (0, t[-1]), [1.0, 0.0], method="DOP853", rtol=1e-12, atol=1e-14, t_eval=t).y[0]
    svk = solve_ivp(lambda tt, y: rhs(tt, y, False), (0, t[-1]), [1.0, 0.0], method="DOP853", rtol=1e-12,
                    atol=1e-14, t_eval=t).y[0]
    prob, right = bar_problem(P)
    m = material_batch("three_element", E=[Ey], C_ela=[Ce], C_vis=[Cv], nu=0.0)
    run = lambda law, sub: 1 + simulate(prob, m, t, form="quasi_static", kinematics="finite", hyperelastic=law,
                                        dt=0.25, substeps=sub, subspace=False).u[:, 2 * right, 0] / 0.04
    errs = [np.abs(run("neo_hookean", sub) - ref[:, None]).max() for sub in (2, 4, 8, 16)]
    order = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    e_svk = np.abs(run("svk", 16) - svk[:, None]).max()
    print(f"neo-Hookean three-element creep: l(t) = {np.array2string(ref, precision=6)} (SVK "
          f"{np.array2string(svk, precision=6)}); errors {np.array2string(np.array(errs), precision=3)}, order "
          f"{np.array2string(order, precision=3)}; SVK's at the finest step {e_svk:.1e}")
    assert ref[-1] - 1 > 0.1
    assert np.all((order > 3.7) & (order < 4.4))
    assert errs[-1] <= 1e-6 * (ref[-1] - 1)
    assert e_svk <= 1e-7 * (svk[-1] - 1)              # the SVK springs' own 1D law, the same way
    assert np.abs(svk - ref).max() > 1e3 * errs[-1]


# ------------------------------------------------------------------------------------------------------------
# 6. energy conservation of the undamped dynamics


class Driver:
    """A hand-written RK4 for M a = f(t) - f_int(u) with the fixed DOFs eliminated (their a = 0), using only
    the project's internal_force and lumped_mass: independent of run_finite_batch and the KKT machinery."""

    def __init__(self, mesh, law, f, profile, rho=1000.0):
        self.op = FiniteOperator(mesh, H2D)
        self.law = HYPER_LAW[law]
        self.M = lumped_mass(mesh, H2D, rho)
        self.free = np.ones(mesh.n_dofs)
        b = mesh.boundary_nodes("bottom")
        self.free[2 * b] = self.free[2 * b + 1] = 0.0
        self.f, self.profile = f, profile
        nc = self.op.cells.shape[0]
        self.z1, self.z3 = np.zeros((nc, 1)), np.zeros((nc, 3, 1))
        self.c = [np.full(1, x) for x in (LAM, 0.0, 0.0, MU, 0.0, 0.0)]
        self.U, self.out, self.e = np.zeros((mesh.n_dofs, 1)), np.zeros((mesh.n_dofs, 1)), np.zeros(1)

    def fint(self, u):
        self.U[:, 0] = u
        internal_force(self.law, 2, self.op.geometry, Fields(self.U, self.U, self.z1, self.z3), LawRows(*self.c),
                       self.out, self.e)
        return self.out[:, 0]

    def acc(self, t, u):
        return self.free * (self.profile(t) * self.f - self.fint(u)) / self.M

    def energy(self, u, v):
        """kinetic + strain energy - f . u (conserved once the load is constant)."""
        self.fint(u)
        return 0.5 * v @ (self.M * v) + self.e[0] - self.f @ u

    def run(self, breaks, h, every=None):
        """RK4 through the breakpoints (steps of at most h, shortened to land on each); returns the states at
        the breakpoints and the energy every ``every`` steps of the last interval."""
        u = np.zeros_like(self.f)
        v = np.zeros_like(self.f)
        states, H = [], []
        for ta, tb in zip(breaks[:-1], breaks[1:]):
            n = max(1, int(np.ceil((tb - ta) / h - 1e-9)))
            d = (tb - ta) / n
            for s in range(n):
                t = ta + s * d
                a1 = self.acc(t, u)
                a2 = self.acc(t + d / 2, u + d / 2 * v)
                a3 = self.acc(t + d / 2, u + d / 2 * (v + d / 2 * a1))
                a4 = self.acc(t + d, u + d * (v + d / 2 * a2))
                u, v = u + d * v + d * d / 6 * (a1 + a2 + a3), v + d / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
                if every and tb == breaks[-1] and (s + 1) % every == 0:
                    H.append(self.energy(u, v))
            states.append(u.copy())
        return np.array(states), np.array(H)


HYPER_LAW = {"svk": LAW_PARTS, "neo_hookean": LAW_NEO_HOOKE}


def energy_problem(law):
    mesh = rectangle_mesh(0.075, 0.03, 6, 3)
    f = edge_pressure_load(mesh, H2D, 0.0275, 0.0475, 1500.0)
    prof = PiecewiseLinear.ramp_hold(0.05)   # a smooth start: the grid's top modes are barely excited
    prob = FEProblem(mesh, H2D, 1000.0, ConstraintSchedule.always(fixed_floor(mesh)), [Load("w", f, prof)])
    return mesh, f, prof, prob


@pytest.mark.parametrize("law", ["svk", "neo_hookean"])
def test_run_finite_batch_dynamic_matches_an_independent_rk4(law):
    """Truth: the hand-written RK4 (Driver) on the same mesh, load and steps: with A^T u = 0 at the start the
    CSM/KKT path of simulate(form='dynamic', kinematics='finite') is the same recursion, so the trajectories
    agree to round-off (1e-9 relative) over 0.3 s (about 5 periods of the lowest mode)."""
    mesh, f, prof, prob = energy_problem(law)
    m = material_batch("elastic", E=[E_Y], nu=NU)
    t_out = np.array([0.05, 0.1, 0.2, 0.3])
    dt = 6e-4
    r = simulate(prob, m, t_out, form="dynamic", dt=dt, kinematics="finite", hyperelastic=law)
    assert r.status[0] == "ok", r.reason[0]
    states, _ = Driver(mesh, law, f, prof).run(np.r_[0.0, t_out], dt)
    err = np.abs(r.u[:, :, 0] - states).max() / np.abs(states).max()
    print(f"dynamic {law}: simulate vs driver |du|/|u| = {err:.1e} (max |u| {np.abs(states).max():.3e} m)")
    assert np.abs(states).max() > 0.02 * 0.03      # a few per cent strain: the nonlinearity is exercised
    assert err <= 1e-9


@pytest.mark.parametrize("law", ["svk", "neo_hookean"])
def test_undamped_dynamics_conserves_energy(law):
    """Truth: the undamped finite-strain dynamics under a constant dead load conserve kinetic + strain energy
    - f . u (the internal force is the gradient of the kernel's strain energy). After the load's 0.05 s ramp,
    over 5.5 s (about 100 periods of the lowest mode, 0.055 s) the relative drift is small and falls at
    RK4's order (>= 3.5; the linear part of RK4's energy error is O(dt^5)) when dt halves."""
    mesh, f, prof, prob = energy_problem(law)
    from kernels import stability
    dt_stable = stability(prob, material_batch("elastic", E=[E_Y], nu=NU), "dynamic", 1.0)[1][0]
    drifts = []
    for frac in (0.25, 0.125):
        _, H = Driver(mesh, law, f, prof).run(np.array([0.0, 0.05, 5.6]), frac * dt_stable, every=50)
        drifts.append(np.abs(H - H[0]).max() / abs(H[0]))
    order = np.log2(drifts[0] / drifts[1])
    print(f"energy {law}: dt_stable {dt_stable:.3e} s, drift at dt/4, dt/8: {drifts[0]:.2e}, {drifts[1]:.2e}, "
          f"order {order:.2f}")
    assert drifts[1] <= 2e-5
    assert order >= 3.5


# ------------------------------------------------------------------------------------------------------------
# the tangent and the Newton methods


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("name", list(LAWS))
def test_tangent_is_the_derivative_of_the_internal_force(dim, name):
    """Truth: K = d f_int / d u by central differences of internal_force (step 1e-7 of the mesh size) at a
    general deformed state, for SVK, neo-Hookean and the parts law with internal variables (whose stress
    enters the geometric term); the rate terms are left out (the tangent is d/du at fixed v = 0)."""
    from kernels.finite import tangent
    law, coef = LAWS[name]
    coef = (coef[0], 0.0, coef[2], coef[3], 0.0, coef[5])          # no rate terms
    mesh = small_mesh(dim)
    op = FiniteOperator(mesh, H2D)
    rng = np.random.default_rng(5)
    size = np.ptp(mesh.nodes, axis=0).max()
    u = 0.04 * size * rng.standard_normal(mesh.n_dofs)
    nc = op.cells.shape[0]
    wl = 0.01 * rng.standard_normal((nc, 1))
    Wm = 0.01 * rng.standard_normal((nc, n_voigt(dim), 1))
    Ke = np.empty((nc, op.dofs.shape[1], op.dofs.shape[1]))
    tangent(law, dim, op.geometry, u.reshape(-1, 1), 0, (wl, Wm), (coef[0], coef[2], coef[3], coef[5]), True, Ke)
    K = op.assemble(Ke).toarray()
    eps = 1e-7 * size
    cols = np.eye(mesh.n_dofs)
    up = force(op, law, u[:, None] + eps * cols, None, np.repeat(wl, mesh.n_dofs, 1),
               np.repeat(Wm, mesh.n_dofs, 2), coef)[0]
    um = force(op, law, u[:, None] - eps * cols, None, np.repeat(wl, mesh.n_dofs, 1),
               np.repeat(Wm, mesh.n_dofs, 2), coef)[0]
    K_fd = (up - um) / (2 * eps)
    err = np.abs(K - K_fd).max() / np.abs(K_fd).max()
    print(f"tangent {dim}D {name}: |K - K_fd|/|K| = {err:.1e}")
    assert err <= 1e-6


@pytest.mark.parametrize("dim", [2, 3])
def test_the_velocity_solve_is_the_rate_force_inverted_to_its_tolerance(dim):
    """The flowing form's velocity problem, K_eta(u) v - A lam = r, A^T v = c at a fixed deformed u.
    Truth 1: the operator the solve assembles (tangent of the rate part, no geometric term) is the rate part
    of internal_force, which is linear in v: K v = f_eta(u, v) to rounding for a random v. Truth 2: a dense
    direct solve of that KKT system (numpy, columns of f_eta by unit velocities) -- the iterated solve on the
    undeformed stiffness (modified) and on a stale tangent ('auto' after a solve at another u) both reach it
    within RATE_TOL of |v| (the tolerance that bounds the velocities' share of the step error)."""
    from kernels.finite import tangent
    from kernels.finite_solve import RATE_TOL, FiniteBatch, Law, equilibrium
    from kernels.integrators import QS_FLOW
    mesh = small_mesh(dim)
    prob = FEProblem(mesh, H2D if dim == 2 else None, 1000.0, ConstraintSchedule.always(fixed_floor(mesh)), [])
    op = prob.finite_operator()
    n, nc, nv = mesh.n_dofs, op.cells.shape[0], n_voigt(dim)
    rng = np.random.default_rng(11)
    size = np.ptp(mesh.nodes, axis=0).max()
    G = 0.1 * rng.standard_normal((dim, dim))              # a smooth deformation, strains ~ 0.1
    u = ((mesh.nodes - mesh.nodes.min(axis=0)) @ G.T).reshape(-1, 1) + 0.002 * size * rng.standard_normal((n, 1))
    el, em = 0.3 * LAM * 10.0, 0.7 * MU * 10.0           # Pa s
    coef = (0.0, el, 0.0, 0.0, em, 0.0)
    Ke = np.empty((nc, op.dofs.shape[1], op.dofs.shape[1]))
    tangent(LAW_PARTS, dim, op.geometry, u, 0, (np.zeros((nc, 1)), np.zeros((nc, nv, 1))), (el, 0.0, em, 0.0),
            False, Ke)
    K = op.assemble(Ke)
    v = rng.standard_normal((n, 1))
    f_eta = force(op, LAW_PARTS, u, v, coef=coef)[0]
    assert np.abs(K @ v - f_eta).max() <= 1e-12 * np.abs(f_eta).max()
    # the dense truth from internal_force's columns
    Kd = force(op, LAW_PARTS, np.repeat(u, n, 1), np.eye(n), coef=coef)[0]
    A = fixed_floor(mesh).A.toarray()
    m = A.shape[1]
    r = rng.standard_normal((n, 1))
    c = np.zeros((m, 1))
    x = np.linalg.solve(np.block([[Kd, -A], [-A.T, np.zeros((m, m))]]), np.vstack([r, -c]))
    v_true = x[:n]
    k = np.zeros((2, 1))
    eta = np.array([[el], [em]])
    fb = FiniteBatch(prob, op, QS_FLOW, k, eta, np.ones((2, 1)), np.ones((2, 1)))
    z = np.zeros(1)
    law = Law(LAW_PARTS, z, eta[0], z, z, eta[1], z)
    w0, W0 = np.zeros((nc, 1)), np.zeros((nc, nv, 1))
    for how, at in (("modified", u), ("auto", 0.6 * u), ("auto", u)):   # 'auto' at u: the tangent kept from 0.6 u
        vs, _, ok, its = equilibrium(fb, 0, r, c, np.zeros((n, 1)), w0, W0, method=how, law=law, rate=at)
        assert ok[0]
        if at is u:
            err = np.abs(vs - v_true).max() / np.abs(v_true).max()
            print(f"{dim}D {how}: {int(its[0])} iterations, |v - v_direct| / |v| = {err:.1e}")
            assert its[0] > 1 and err <= RATE_TOL


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("law", ["svk", "neo_hookean"])
def test_newton_methods_agree_and_full_newton_is_quadratic(dim, law):
    """Truth: the three equilibrium methods solve one BVP (the 15 % compression of the FElupe test), so they
    agree to their tolerance; full Newton with the exact tangent converges quadratically: a handful of
    iterations (<= 8) from u = 0, fewer than the modified iteration on the undeformed stiffness."""
    from kernels.finite_solve import FiniteBatch, NewtonStats, equilibrium
    from kernels.integrators import QS_ELASTIC
    mesh = oracle_mesh(dim)
    Hgt = float(np.ptp(mesh.nodes[:, 1]))
    prob = FEProblem(mesh, H2D if dim == 2 else None, 1000.0,
                     ConstraintSchedule.always(fixed_floor(mesh), pushed_nodes(mesh, mesh.boundary_nodes("top"),
                                                                               -0.15 * Hgt)), [])
    k, eta, alpha, g, _ = material_batch("elastic", E=[E_Y], nu=NU).part_coefficients()
    fb = FiniteBatch(prob, prob.finite_operator(), QS_ELASTIC, k, eta, alpha, g, law)
    b, _ = prob.target_at(0, 1.0, np.array([0]))
    n = mesh.n_dofs
    sols, its = {}, {}
    for meth in ("newton", "modified", "auto"):
        st = NewtonStats()
        u, _, ok, it = equilibrium(fb, 0, np.zeros((n, 1)), b, np.zeros((n, 1)), np.zeros((fb.n_cells, 1)),
                                   np.zeros((fb.n_cells, fb.nv, 1)), method=meth, stats=st)
        assert ok[0], meth
        sols[meth], its[meth] = u[:, 0], int(it[0])
    print(f"Newton {dim}D {law}: iterations {its}")
    scale = np.abs(sols["newton"]).max()
    for meth in ("modified", "auto"):
        assert np.abs(sols[meth] - sols["newton"]).max() <= 1e-9 * scale
    assert its["newton"] <= 8 and its["newton"] < its["modified"]


@pytest.mark.parametrize("model", ["maxwell", "three_element"])
def test_a_viscous_point_at_nu_zero_runs_in_both_kinematics(model):
    """nu = 0 leaves the lambda part with no stiffness and no viscosity: it carries nothing (rate and gain 0,
    not 0/0). The bar of the creep test at nu = 0 runs in small and finite strain, and small strain's creep
    is the 1D law's, eps = P J(t) (kernels.creep_compliance: Maxwell 1/E + t/C; three-element
    (1/E)(1 - exp(-E t/C_ela)) + t/C_vis), to RK4's error. (The three-element bar at nu = 0 ran as a Maxwell
    one with C = C_ela + C_vis: its empty lambda part has no viscosity, which once made it 'not flowing'.)"""
    from kernels import creep_compliance

    Ey, C, Ce, P = 1.5e4, 3e4, 3e3, 30.0
    prob, right = bar_problem(P)
    t = np.array([0.5, 1.0, 2.0])
    kw = dict(C=[C]) if model == "maxwell" else dict(C_ela=[Ce], C_vis=[C])
    m = material_batch(model, E=[Ey], nu=0.0, **kw)
    k = m.part_coefficients()
    assert np.all(np.isfinite(np.concatenate([np.ravel(a) for a in k[:4]])))
    J = creep_compliance(model, t, Ey, 0.0 if model == "maxwell" else Ce, C)
    for kin in ("small", "finite"):
        r = simulate(prob, m, t, kinematics=kin, dt=0.01, form="quasi_static", subspace=False)
        assert r.status[0] == "ok", r.reason[0]
        eps = r.u[:, 2 * right, 0].mean(axis=1) / 0.04
        if kin == "small":
            np.testing.assert_allclose(eps, P * J, rtol=1e-7)
        else:                 # off small strain's by the order of its square (the creep strain, not P/E)
            e_small = P * J
            assert np.all(np.abs(eps - e_small) <= 2 * e_small ** 2)


# ------------------------------------------------------------------------------------------------------------
# following pressure: a weight stays on the deformed contact


def test_following_pressure_on_the_undeformed_edge_is_the_consistent_edge_load():
    """Truth: kernels.edge_pressure_load (its own per-segment loop) on the same chords, partial segments
    included; a rigid shift d of the edge is the chord shifted by -d in the reference frame; the total stays
    p h (x_hi - x_lo), vertical."""
    from kernels.constraints import edge_pressure_on

    mesh = rectangle_mesh(0.075, 0.03, 12, 5)
    nodes = mesh.boundary_nodes("top")
    xs = mesh.nodes[nodes, 0][:, None] * np.ones(3)
    lo, hi, p = np.array([0.01, 0.0203, 0.03]), np.array([0.0507, 0.04, 0.075]), np.array([1e3, 2e3, 5e2])
    f = edge_pressure_on(xs, nodes, mesh.n_dofs, 0.075, lo, hi, p)
    np.testing.assert_allclose(f, edge_pressure_load(mesh, 0.075, lo, hi, p), rtol=1e-13, atol=1e-15)
    d = 0.0031
    g = edge_pressure_on(xs + d, nodes, mesh.n_dofs, 0.075, lo, hi, p)
    np.testing.assert_allclose(g, edge_pressure_load(mesh, 0.075, lo - d, np.minimum(hi - d, 0.075), p),
                               rtol=1e-13, atol=1e-15)
    assert np.abs(g[0::2]).max() == 0.0
    np.testing.assert_allclose(-g[1::2].sum(axis=0)[:2], (p * 0.075 * (hi - lo))[:2], rtol=1e-13)


def test_a_weight_that_follows_the_contact_is_in_equilibrium_where_it_lies():
    """Truth: a fixed point. An off-centre weight on a fixed floor, finite strain: the top moves sideways
    under it, so the following pressure sits on other nodes than the dead one (the two solutions differ).
    The dead load made of the following pressure placed on the converged deformed edge gives the same
    solution again (to Newton's tolerance): the engine's answer is in equilibrium with the load where it
    lies."""
    from kernels import FollowingPressure
    from kernels.constraints import edge_pressure_on

    mesh = rectangle_mesh(0.075, 0.03, 24, 10, "union_jack")
    sched = ConstraintSchedule(((0.0, ConstraintSet((fixed_floor(mesh),))),))
    lo, hi, p = 0.005, 0.035, 4000.0
    f0 = edge_pressure_load(mesh, 0.075, lo, hi, p)
    m = material_batch("elastic", E=[2e4], nu=0.4)
    follow = FEProblem(mesh, 0.075, 1000.0, sched, [Load("w", f0, PiecewiseLinear.constant(),
                                                         FollowingPressure(0.075, lo, hi, p))])
    dead = FEProblem(mesh, 0.075, 1000.0, sched, [Load("w", f0, PiecewiseLinear.constant())])
    rf = simulate(follow, m, [1.0], kinematics="finite", hyperelastic="neo_hookean")
    rd = simulate(dead, m, [1.0], kinematics="finite", hyperelastic="neo_hookean")
    u = rf.u[0, :, 0]
    assert np.abs(u - rd.u[0, :, 0]).max() > 1e-2 * np.abs(u).max()      # following matters here
    nodes = mesh.boundary_nodes("top")
    placed = edge_pressure_on(mesh.nodes[nodes, 0][:, None] + u[2 * nodes][:, None], nodes, mesh.n_dofs, 0.075,
                              lo, hi, p)[:, 0]
    again = simulate(FEProblem(mesh, 0.075, 1000.0, sched, [Load("w", placed, PiecewiseLinear.constant())]), m, [1.0],
                     kinematics="finite", hyperelastic="neo_hookean")
    np.testing.assert_allclose(again.u[0, :, 0], u, atol=1e-8 * np.abs(u).max())
    # small strain ignores the following rule: the same as the dead load
    np.testing.assert_array_equal(simulate(follow, m, [1.0]).u, simulate(dead, m, [1.0]).u)


@pytest.mark.parametrize("chord", [(0.0123, 0.0467), (0.0131, 0.0169)])
def test_following_pressure_stiffness_is_the_derivative_of_its_forces(chord):
    """Truth: central differences of the following pressure's nodal forces along a random displacement
    direction (all DOFs at once; the stiffness is in closed form): d f = K du. Chords across several
    segments (covered whole, and partly at either end) and inside one segment (both ends in it)."""
    from kernels import FollowingPressure
    from kernels.finite_solve import Forces

    mesh = rectangle_mesh(0.075, 0.03, 12, 5, "union_jack")
    rng = np.random.default_rng(3)
    edges = {("edge", "top"): mesh.boundary_nodes("top")}
    fp = FollowingPressure(0.075, np.array([chord[0]]), np.array([chord[1]]), np.array([2e3]))
    F = Forces(np.zeros((mesh.n_dofs, 1)), [(fp, 0.8)], edges, mesh.nodes)
    u = 1e-3 * rng.standard_normal((mesh.n_dofs, 1))
    du = rng.standard_normal((mesh.n_dofs, 1))
    K = F.stiffness(u, 0)
    h = 1e-7
    fd = (F.value(u + h * du) - F.value(u - h * du)) / (2 * h)
    np.testing.assert_allclose(K @ du, fd, rtol=1e-6, atol=1e-9 * np.abs(fd).max())
    assert np.abs(fd).max() > 0                       # the forces do move with the edge


def disc_box():
    return box_mesh(0.04, 0.03, 0.04, 5, 3, 5, "mirrored")


def test_following_disc_on_the_undeformed_top_is_the_disc_load_and_moves_with_space():
    """Truth: disc_pressure_load (the dead 3D weight). On the undeformed top the following disc gives its
    forces exactly; after a rigid (x, z) translation d of the body it gives the dead load of the disc moved
    by -d (the disc stays where it is in space, the top slides under it); on a general deformed top its
    forces stay vertical with the weight's total p pi R^2, and a vertical motion alone changes nothing."""
    from kernels import FollowingDisc

    mesh = disc_box()
    X, n, faces = mesh.nodes, mesh.n_dofs, mesh.side_faces("top")
    C, R, p = np.array([[0.018, 0.021], [0.023, 0.017]]), 0.011, np.array([900.0, 1200.0])
    fd = FollowingDisc(C, R, p)
    np.testing.assert_array_equal(fd.on(X, np.zeros((n, 2)), faces, n), disc_pressure_load(mesh, C, R, p))
    d = np.array([0.0013, 0.0, -0.0007])
    moved = np.tile(d, mesh.n_nodes)[:, None].repeat(2, axis=1)
    ref = disc_pressure_load(mesh, C - d[[0, 2]], R, p)
    np.testing.assert_allclose(fd.on(X, moved, faces, n), ref, atol=1e-13 * np.abs(ref).max())
    rng = np.random.default_rng(4)
    u = ((X - X.min(axis=0)) @ (0.1 * rng.standard_normal((3, 3))).T).ravel() + 2e-4 * rng.standard_normal(n)
    F = fd.on(X, np.repeat(u[:, None], 2, axis=1), faces, n)
    assert np.abs(F[0::3]).max() == 0.0 and np.abs(F[2::3]).max() == 0.0
    np.testing.assert_allclose(F[1::3].sum(axis=0), -p * np.pi * R ** 2, rtol=1e-13)
    assert np.abs(F - disc_pressure_load(mesh, C, R, p)).max() > 1e-2 * np.abs(F).max()    # it did move
    up = u.copy()
    up[1::3] += 1e-3 * rng.standard_normal(mesh.n_nodes)
    np.testing.assert_array_equal(fd.on(X, np.repeat(up[:, None], 2, axis=1), faces, n), F)


@pytest.mark.parametrize("centre", [(0.018, 0.021), (0.0335, 0.006)])
def test_following_disc_stiffness_is_the_derivative_of_its_forces(centre):
    """Truth: central differences of the following disc's nodal forces along a random displacement direction
    (all DOFs at once): d f = K du, K in closed form (the quadrature's rim ramp, the facets' areas and the
    scaling to the weight). A disc well inside the top, and one near a corner (its rim across the edge
    facets)."""
    from kernels import FollowingDisc
    from kernels.finite_solve import Forces

    mesh = disc_box()
    rng = np.random.default_rng(6)
    fd = FollowingDisc(np.array([centre]), 0.006, np.array([1500.0]))
    F = Forces(np.zeros((mesh.n_dofs, 1)), [(fd, 0.7)], {("faces", "top"): mesh.side_faces("top")}, mesh.nodes)
    X = mesh.nodes
    u = (((X - X.min(axis=0)) @ (0.05 * rng.standard_normal((3, 3))).T).ravel()
         + 1e-4 * rng.standard_normal(mesh.n_dofs))[:, None]
    du = rng.standard_normal((mesh.n_dofs, 1))
    K = F.stiffness(u, 0)
    h = 1e-8
    fdiff = (F.value(u + h * du) - F.value(u - h * du)) / (2 * h)
    assert np.abs(fdiff).max() > 0                    # the forces do move with the top
    np.testing.assert_allclose(K @ du, fdiff, rtol=1e-5, atol=1e-7 * np.abs(fdiff).max())


def test_a_3d_weight_that_follows_the_top_is_in_equilibrium_where_it_lies():
    """Truth: a fixed point, as in 2D. An off-centre disc weight on a block with a fixed floor, finite strain
    (neo-Hookean): the top moves sideways under it, so the following disc sits on other facets than the dead
    one (the two solutions differ); the dead load of the disc placed on the converged deformed top gives
    the same solution again (to Newton's tolerance). Small strain reads the dead forces alone."""
    from kernels import FollowingDisc

    mesh = box_mesh(0.04, 0.03, 0.04, 6, 4, 6, "mirrored")
    sched = ConstraintSchedule(((0.0, ConstraintSet((fixed_floor(mesh),))),))
    C, R, p = np.array([[0.012, 0.02]]), 0.009, 2500.0
    f0 = disc_pressure_load(mesh, C, R, p)
    m = material_batch("elastic", E=[1.2e4], nu=0.4)
    follow = FEProblem(mesh, None, 1000.0, sched, [Load("w", f0, PiecewiseLinear.constant(),
                                                        FollowingDisc(C, R, np.array([p])))])
    dead = FEProblem(mesh, None, 1000.0, sched, [Load("w", f0, PiecewiseLinear.constant())])
    rf = simulate(follow, m, [1.0], kinematics="finite", hyperelastic="neo_hookean")
    rd = simulate(dead, m, [1.0], kinematics="finite", hyperelastic="neo_hookean")
    assert rf.status[0] == "ok" and rd.status[0] == "ok"
    u = rf.u[0, :, 0]
    assert np.abs(u - rd.u[0, :, 0]).max() > 1e-3 * np.abs(u).max()      # following matters here
    placed = FollowingDisc(C, R, np.array([p])).on(mesh.nodes, u[:, None], mesh.side_faces("top"), mesh.n_dofs)
    again = simulate(FEProblem(mesh, None, 1000.0, sched, [Load("w", placed, PiecewiseLinear.constant())]), m,
                     [1.0], kinematics="finite", hyperelastic="neo_hookean")
    np.testing.assert_allclose(again.u[0, :, 0], u, atol=1e-8 * np.abs(u).max())
    np.testing.assert_array_equal(simulate(follow, m, [1.0]).u, simulate(dead, m, [1.0]).u)


@pytest.mark.parametrize("continued", [False, True])
def test_a_contact_set_that_grows_between_phases_reaches_the_same_equilibrium(continued, monkeypatch):
    """A push whose contact set grows at t = 0.5 (more top nodes prescribed: the constraint rows change,
    as a bar or indenter's contact set does when it is made or lifted): the elastic equilibrium at t = 1
    depends only on the constraints then, so it must equal the solve with the larger set from the start.
    ``continued``: one Newton iteration per full solve, so that every solve after the switch goes through
    the load continuation, whose constraint targets then start from the values the state gives the new
    phase's rows (they were the last phase's, of another length: a crash)."""
    import kernels.finite_solve as fs

    if continued:
        monkeypatch.setattr(fs, "MAX_NEWTON", 1)
    mesh = rectangle_mesh(0.075, 0.03, 12, 5, "union_jack")
    top = mesh.boundary_nodes("top")
    x = mesh.nodes[top, 0]
    narrow, wide = top[np.abs(x - 0.0375) <= 0.0126], top[np.abs(x - 0.0375) <= 0.0251]
    d, ramp = -0.45 * 0.03, PiecewiseLinear.ramp_hold(1.0)
    floor = fixed_floor(mesh)

    def run(schedule):
        prob = FEProblem(mesh, H2D, 1000.0, schedule, [])
        return simulate(prob, material_batch("elastic", E=[E_Y], nu=NU), [0.25, 1.0], kinematics="finite",
                        hyperelastic="neo_hookean", newton="newton")

    grown = run(ConstraintSchedule(((0.0, ConstraintSet((floor, pushed_nodes(mesh, narrow, d, ramp)))),
                                    (0.5, ConstraintSet((floor, pushed_nodes(mesh, wide, d, ramp)))))))
    direct = run(ConstraintSchedule.always(floor, pushed_nodes(mesh, wide, d, ramp)))
    assert grown.status[0] == "ok" and direct.status[0] == "ok", (grown.reason[0], direct.reason[0])
    u, ref = grown.u[-1, :, 0], direct.u[-1, :, 0]
    assert np.abs(ref).max() > 0.4 * abs(d)
    np.testing.assert_allclose(u, ref, atol=1e-8 * np.abs(ref).max())
    assert not np.allclose(grown.u[0, :, 0], direct.u[0, :, 0], atol=1e-3 * abs(d))    # phase 0 was narrower


@pytest.mark.parametrize("newton", ["auto", "newton"])
def test_flowing_form_keeps_rk4_order_through_a_ramp_kink(newton):
    """The inertia-free three-element form (a velocity solve per RK4 stage) under a push that ramps to 20 %
    of the height in 1 s and is held: the observed order of RK4 by step halving is 4, and 'auto' (a
    tangent kept from an earlier stage) reaches full Newton's solution. Two defects showed here: the last
    stage of the interval before the kink took the push's slope after it (first order), and a kept tangent
    was taken for the exact one of the linear velocity problem (an error of 2e-6 m on 6e-3 m)."""
    mesh = rectangle_mesh(0.075, 0.03, 8, 4, "union_jack")
    push = pushed_nodes(mesh, mesh.boundary_nodes("top"), -0.2 * 0.03, PiecewiseLinear.ramp_hold(1.0))
    prob = FEProblem(mesh, H2D, 1000.0, ConstraintSchedule.always(fixed_floor(mesh), push), [])
    mats = material_batch("three_element", E=[1e4], nu=0.4, C_ela=[3e3], C_vis=[3e4])
    t = np.linspace(0.5, 5.0, 10)
    run = lambda k, how=newton: simulate(prob, mats, t, form="quasi_static", kinematics="finite",
                                         hyperelastic="svk", newton=how, subspace=False, substeps=k).u
    u = {k: run(k) for k in (1, 2, 4, 8)}
    e = [np.abs(u[k] - u[2 * k]).max() for k in (1, 2, 4)]
    orders = np.log2(np.array(e[:-1]) / np.array(e[1:]))
    print(f"{newton}: halving differences {e}, orders {orders}")
    assert np.all(orders > 3.7), orders
    assert e[0] < 1e-4 * 0.2 * 0.03
    if newton == "auto":
        assert np.abs(u[1] - run(1, "newton")).max() <= 1e-9 * np.abs(u[1]).max()


def test_a_finite_strain_point_that_diverges_at_its_step_is_run_again_at_twice_the_steps(monkeypatch):
    """A bar pushed 20 % into a neo-Hookean three-element block (the MR scene's lever, small): the RK4 step
    from small strain's rates is too large once the spring stiffens in compression, and the flowing form
    diverges at it (without retries: unstable). The engine runs such a point again at twice the steps: it is
    then ok, and bit for bit the run asked for at that step; with max_steps too small for twice the steps it is
    not run again, and says so. A collapse (SVK springs, pushed 32 %) stays unstable, and its reason says when
    it was lost and that it was tried at 4 x the steps too."""
    import kernels.problem as kp

    mesh = rectangle_mesh(0.055, 0.025, 11, 5, "union_jack")
    top = mesh.boundary_nodes("top")
    x = mesh.nodes[top, 0]
    bar = top[(x >= 0.02) & (x <= 0.035)]
    m = material_batch("three_element", E=[8e3], nu=0.3, C_ela=[3e4], C_vis=[3e5])

    def run(depth, law="neo_hookean", substeps=1, max_steps=1_000_000):
        push = pushed_nodes(mesh, bar, -depth, PiecewiseLinear.ramp_hold(1.0))
        prob = FEProblem(mesh, H2D, 1000.0, ConstraintSchedule.always(fixed_floor(mesh), push), [])
        return simulate(prob, m, [2.0, 30.0], form="quasi_static", kinematics="finite", hyperelastic=law,
                        on_unstable="flag", subspace=False, substeps=substeps, max_steps=max_steps)

    with monkeypatch.context() as mp:
        mp.setattr(kp, "FINITE_STEP_RETRIES", 0)
        assert run(0.005).status[0] == "unstable"
    r, fine = run(0.005), run(0.005, substeps=2)
    assert r.status[0] == "ok" and fine.status[0] == "ok"
    assert r.n_steps[0] == fine.n_steps[0]
    np.testing.assert_array_equal(r.u, fine.u)
    steps_1x = int(np.ceil(30.0 / r.dt[0]))               # what simulate estimates for one run at 1 x
    capped = run(0.005, max_steps=steps_1x + 1)
    assert capped.status[0] == "unstable"
    assert capped.reason[0].endswith(f"(not run at 2 x: it would need more than max_steps = {steps_1x + 1})")
    c = run(0.008, law="svk")
    assert c.status[0] == "unstable"
    assert c.reason[0].endswith("; lost at t = 12 s, also with 4 x the RK4 steps"), c.reason[0]


def test_an_elastic_equilibrium_that_collapses_in_finite_strain_says_so_in_finite_strain_words():
    """A neo-Hookean block under a weight it cannot carry (E = 1 kPa under 1.6 kPa): its one equilibrium
    fails, and the stored reason is finite strain's, not small strain's 'left small strain' that an
    equilibrium without a step used to get in either kinematics. (Until 2026-12-25 the Newton iteration
    ended on a state with cells inside out, taken as converged and then flagged 'diverged or inverted';
    such a root is no longer an equilibrium, so the load path is halved until it fails.)"""
    mesh = rectangle_mesh(0.075, 0.03, 12, 5, "union_jack")
    sched = ConstraintSchedule(((0.0, ConstraintSet((fixed_floor(mesh),))),))
    f = edge_pressure_load(mesh, 0.075, 0.0175, 0.0575, 1635.0)
    prob = FEProblem(mesh, 0.075, 1000.0, sched, [Load("w", f, PiecewiseLinear.constant())])
    m = material_batch("elastic", E=[1e3, 3e4], nu=0.3)
    res = simulate(prob, m, [1.0], form="quasi_static", kinematics="finite", hyperelastic="neo_hookean",
                   on_unstable="flag")
    assert list(res.status) == ["failed", "ok"]
    assert res.reason[0].startswith("failed: the finite-strain equilibrium"), res.reason[0]
    assert "a load the material cannot carry" in res.reason[0]
    assert "small strain" not in res.reason[0]
    small = simulate(prob, m, [1.0], form="quasi_static", on_unstable="flag")
    assert small.status[0] == "ok"            # small strain answers (under the size limit)


def test_a_callers_stop_ends_a_finite_strain_simulation_between_its_steps():
    """kernels.interrupt: inside ``stop_when(test)`` a finite-strain simulation asks ``test`` once a time
    step and raises KeyboardInterrupt at the first true answer, mid-run (a refinement's Ctrl-C then waits
    for one step, not a Jacobian's batch). A test that never says stop changes nothing, bit for bit."""
    from kernels.interrupt import poll, stop_when

    prob, _ = bar_problem(3000.0)
    m = material_batch("maxwell", E=[1.5e4], C=[3e4], nu=0.0)
    t = np.array([0.0, 1.0, 2.0, 4.0])
    run = lambda: simulate(prob, m, t, kinematics="finite", dt=0.25)
    free = run()
    asked = []
    with stop_when(lambda: asked.append(1) or False):
        watched = run()
    np.testing.assert_array_equal(free.u, watched.u)
    assert len(asked) >= 16                      # 4 s at 0.25 s: asked at every step at least
    asked.clear()
    with stop_when(lambda: asked.append(1) or len(asked) == 5):
        with pytest.raises(KeyboardInterrupt):
            run()
    assert len(asked) == 5                       # it stopped at the fifth question: mid-run
    with stop_when(lambda: True):
        with stop_when(lambda: False):           # the innermost test is the one asked
            poll()
        with pytest.raises(KeyboardInterrupt):
            poll()
    poll()                                       # outside any stop_when: never raises
