"""RK4 order, stability limits, divergence reporting and determinism of the batched integrator."""
import numpy as np
import pytest
import scipy.linalg as sla

from kernels import (ConstraintSchedule, FEProblem, Load, UnstableError,
                     edge_pressure_load, fixed_floor, material_batch,
                     rectangle_mesh, rk4_amplification, rk4_stable_step, simulate, stability)

W, H, THICK, RHO, NU = 1.0, 0.5, 1.0, 1.0, 0.3


def problem(nx=4, ny=2):
    mesh = rectangle_mesh(W, H, nx, ny, "union_jack")
    # a lopsided pressure on the left half: excites many modes, not just the homogeneous one
    f = edge_pressure_load(mesh, THICK, 0.0, 0.5 * W, 1.0)
    return mesh, FEProblem(mesh, THICK, RHO, ConstraintSchedule.always(fixed_floor(mesh)),
                           [Load("p", f)])


def dense_system(prob, mat, form, omega):
    """Dense z' = L z + d of the semi-discrete system, built independently of the kernels
    from K, M, A and the material constants (eqs. 9-15 as documented in kernels.materials)."""
    n = prob.mesh.n_dofs
    A = prob.schedule.phases[0][1].A.toarray()
    m = A.shape[1]
    Jl, Jm = prob.J_lam.toarray(), prob.J_mu.toarray()
    f = prob.loads[0].f0
    k, eta, alpha, g, _ = (c[:, 0] for c in mat.part_coefficients())
    I, Z = np.eye(n), np.zeros((n, n))
    if form == "dynamic":
        Kkt_inv = np.linalg.inv(np.block([[np.diag(prob.mass), -A], [-A.T, np.zeros((m, m))]]))
        X, Y = Kkt_inv[:n, :n], Kkt_inv[:n, n:]
        # dv/dt = X (f - force) + Y c with c = A^T (2 w v + w^2 u)
        if mat.model == "elastic":
            K = k[0] * Jl + k[1] * Jm
            L = np.block([[Z, I], [-X @ K + omega**2 * Y @ A.T, 2 * omega * Y @ A.T]])
            d = np.concatenate([np.zeros(n), X @ f])
            return L, d
        Cd = eta[0] * Jl + eta[1] * Jm
        L = np.block([
            [Z, I, Z, Z],
            [omega**2 * Y @ A.T, -X @ Cd + 2 * omega * Y @ A.T, -X @ Jl, -X @ Jm],
            [Z, g[0] * I, -alpha[0] * I, Z],
            [Z, g[1] * I, Z, -alpha[1] * I]])
        d = np.concatenate([np.zeros(n), X @ f, np.zeros(2 * n)])
        return L, d
    # quasi-static three-element: (sum eta J) v - A mu = f - sum J w ; A^T v = -omega A^T u
    Cd = eta[0] * Jl + eta[1] * Jm
    Kkt_inv = np.linalg.inv(np.block([[Cd, -A], [-A.T, np.zeros((m, m))]]))
    X, Y = Kkt_inv[:n, :n], Kkt_inv[:n, n:]
    Vu, Vl, Vm = omega * Y @ A.T, -X @ Jl, -X @ Jm      # v = Vu u + Vl w_l + Vm w_m + X f
    L = np.block([[Vu, Vl, Vm],
                  [g[0] * Vu, g[0] * Vl - alpha[0] * I, g[0] * Vm],
                  [g[1] * Vu, g[1] * Vl, g[1] * Vm - alpha[1] * I]])
    d = np.concatenate([X @ f, g[0] * X @ f, g[1] * X @ f])
    return L, d


def exact_u(L, d, T, n):
    N = L.shape[0]
    aug = np.zeros((N + 1, N + 1))
    aug[:N, :N] = L * T
    aug[:N, N] = d * T
    return sla.expm(aug)[:N, N][:n]          # z(0) = 0


CASES = [
    ("elastic", dict(E=10.0), "dynamic"),
    ("three_element", dict(E=10.0, C_ela=0.3, C_vis=2.0), "dynamic"),
    ("maxwell", dict(E=10.0, C=0.5), "dynamic"),
    ("three_element", dict(E=10.0, C_ela=2.0, C_vis=5.0), "quasi_static"),
]


@pytest.mark.parametrize("model,kw,form", CASES)
def test_rk4_observed_order_is_four(model, kw, form):
    mesh, prob = problem()
    mat = material_batch(model, nu=NU, **kw)
    omega = 3.0
    _, dt_stable, _, _ = stability(prob, mat, form, 1.0, omega)
    # long enough for several elastic periods (dynamic), short enough that the quasi-static
    # retardation transient has not decayed into the exactly integrated linear flow
    T = (10.0 if form == "dynamic" else 1.5) * dt_stable[0]
    L, d = dense_system(prob, mat, form, omega)
    ref = exact_u(L, d, T, mesh.n_dofs)
    dts = T / (np.array([30, 60, 120, 240]) if form == "dynamic" else np.array([6, 12, 24, 48]))
    errs = [np.abs(simulate(prob, mat, [T], form=form, dt=h, omega=omega).u[0, :, 0] - ref).max()
            for h in dts]
    order = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert 3.7 < order < 4.3, (order, errs)
    assert errs[-1] < 1e-5 * np.abs(ref).max()   # and it converges to the exact solution


@pytest.mark.parametrize("model,kw,form", CASES)
def test_predicted_stability_limit_matches_true_spectrum(model, kw, form):
    """The modal estimate of the RK4 limit equals the limit computed from the dense system's
    eigenvalues to within a few per cent (and never overestimates it by more than 1 %)."""
    mesh, prob = problem()
    mat = material_batch(model, nu=NU, **kw)
    _, dt_pred, rho, _ = stability(prob, mat, form, 1.0, omega=3.0)
    L, _ = dense_system(prob, mat, form, 3.0)
    dt_true = rk4_stable_step(np.linalg.eigvals(L))
    assert dt_pred[0] <= 1.01 * dt_true
    assert dt_pred[0] >= 0.9 * dt_true


@pytest.mark.parametrize("model,kw,form", CASES)
def test_step_at_095_of_limit_is_stable_and_105_diverges_and_is_flagged(model, kw, form):
    mesh, prob = problem()
    mat = material_batch(model, nu=NU, **kw)
    _, dt_pred, _, _ = stability(prob, mat, form, 1.0, omega=3.0)
    h = dt_pred[0]
    # 1000 steps: at 1.05 h the worst mode grows by >= ~1.2 per step, from round-off to
    # past the limit; the limit is raised above the (physical) flow of the stable run
    T, big = 1000 * h, 1e4
    ok = simulate(prob, mat, [T], form=form, dt=0.95 * h, omega=3.0, divergence_limit=big)
    assert ok.status[0] == "ok" and np.all(np.isfinite(ok.u))
    with pytest.raises(ValueError, match="exceeds the RK4 stability limit dt_max"):
        simulate(prob, mat, [T], form=form, dt=1.05 * h, omega=3.0)
    bad = simulate(prob, mat, [T], form=form, dt=1.05 * h, omega=3.0, enforce_stability=False,
                   on_unstable="flag", divergence_limit=big)
    assert bad.status[0] == "unstable" and "diverged" in bad.reason[0]
    assert np.all(np.isnan(bad.u))          # never returned as numbers
    with pytest.raises(UnstableError):
        simulate(prob, mat, [T], form=form, dt=1.05 * h, omega=3.0, enforce_stability=False)


def test_rk4_stability_function_limits():
    assert abs(abs(rk4_amplification(-2.785293563405282)) - 1) < 1e-12
    assert abs(abs(rk4_amplification(2j * np.sqrt(2))) - 1) < 1e-12
    assert np.isclose(rk4_stable_step([-1.0]), 2.785293563405282, rtol=1e-9)
    assert np.isclose(rk4_stable_step([1j, -1j]), 2 * np.sqrt(2), rtol=1e-9)


def test_batches_are_bit_identical_for_any_grouping():
    mesh, prob = problem()
    E = np.array([8.0, 10.0, 12.0, 10.0, 9.0])
    C_ela = np.array([0.3, 0.5, 0.4, 0.3, 0.6])
    mat = material_batch("three_element", E=E, C_ela=C_ela, C_vis=2.0, nu=NU)
    t = [0.5, 1.0]
    for form in ("dynamic", "quasi_static"):
        together = simulate(prob, mat, t, form=form)
        for q in range(len(E)):
            alone = simulate(prob, mat.take([q]), t, form=form)
            assert np.array_equal(alone.u[..., 0], together.u[..., q])
        pair = simulate(prob, mat.take([3, 1]), t, form=form)
        assert np.array_equal(pair.u[..., 0], together.u[..., 3])


def test_bad_inputs_are_refused_before_work():
    mesh, prob = problem()
    mat = material_batch("elastic", E=1.0, nu=NU)
    with pytest.raises(ValueError, match="t_out"):
        simulate(prob, mat, [1.0, 0.5])
    with pytest.raises(ValueError, match="t_out"):
        simulate(prob, mat, [np.nan])
    with pytest.raises(ValueError, match="form must be one of"):
        simulate(prob, mat, [1.0], form="implicit")
    with pytest.raises(ValueError, match="omega"):
        simulate(prob, mat, [1.0], form="dynamic", omega=-1.0)
    with pytest.raises(ValueError, match="dt must be a positive"):
        simulate(prob, mat, [1.0], form="dynamic", dt=0.0)
    with pytest.raises(ValueError, match="density"):
        FEProblem(mesh, THICK, 0.0, prob.schedule)
    with pytest.raises(ValueError, match="thickness"):
        FEProblem(mesh, -1.0, RHO, prob.schedule)
    f = np.full(mesh.n_dofs, np.nan)
    with pytest.raises(ValueError, match="finite"):
        FEProblem(mesh, THICK, RHO, prob.schedule, [Load("bad", f)])


def test_tabulated_stability_radius_agrees_with_direct_search_and_is_never_optimistic():
    from kernels import rk4_stable_steps

    rng = np.random.default_rng(7)
    ev = -rng.random((40, 5)) * 10 + 1j * rng.standard_normal((40, 5)) * 10
    direct = np.array([rk4_stable_step(e) for e in ev])
    table = rk4_stable_steps(ev)
    assert np.all(table <= direct * (1 + 1e-9))
    assert np.all(table >= direct * (1 - 1e-3))


@pytest.mark.parametrize("subspace", [False, True])
def test_a_breakpoint_a_sliver_away_from_an_output_gets_a_step_not_a_zero_over_zero(subspace):
    """A load lifted at 0.3 s and an output at 0.3 s + 1e-13 (a planned frame next to a lift, as
    the design check writes them): the sliver between them is integrated in one step of its own
    length (it used to get 0 steps and a 0/0 step size), no warning is raised, and the run
    agrees with the same run without the extra output (the sliver moves nothing measurable)."""
    import warnings

    from kernels import PiecewiseLinear

    mesh = rectangle_mesh(W, H, 4, 2, "union_jack")
    f = edge_pressure_load(mesh, THICK, 0.0, 0.5 * W, 1.0)
    prob = FEProblem(mesh, THICK, RHO, ConstraintSchedule.always(fixed_floor(mesh)),
                     [Load("p", f, PiecewiseLinear.box(0.3))])
    mats = material_batch("three_element", E=np.array([10.0, 12.0]), nu=NU, C_ela=np.array([2.0, 3.0]),
                          C_vis=np.array([5.0, 6.0]))
    dt = 0.01
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        a = simulate(prob, mats, [0.1, 0.3, 0.3 + 1e-13, 0.6], dt=dt, subspace=subspace)
        b = simulate(prob, mats, [0.1, 0.3, 0.6], dt=dt, subspace=subspace)
    scale = np.abs(b.u).max()
    assert np.all(np.isfinite(a.u))
    assert np.abs(a.u[[0, 1, 3]] - b.u).max() < 1e-9 * scale
    assert np.abs(a.u[2] - a.u[1]).max() < 1e-9 * scale
