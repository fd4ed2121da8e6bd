"""RK4 in the invariant subspace (kernels/subspace.py) against RK4 on the full state: the same steps,
so the same discrete solution to round-off, where the closed form does not apply (several
releases, a release and a load removed, a jump before a release)."""
import numpy as np
import pytest

from kernels.integrators import Coefficients
from kernels import (ConstraintSchedule, ConstraintSet, FEProblem, Load, PiecewiseLinear,
                     correspondence_applies, edge_pressure_load, fixed_floor, material_batch, pushed_nodes,
                     rectangle_mesh, simulate, stability)


def released_twice(with_force=True, jump=False):
    """Two top nodes pushed 1 mm over 1 s on a fixed floor, one released at 2 s and the other at
    3 s (the closed form takes one release); optionally an off-centre pressure put on over 0.5 s,
    partly lifted at 2.5 s and lifted at 4 s; ``jump``: the first push is a step at t = 0."""
    mesh = rectangle_mesh(0.075, 0.03, 24, 10, "union_jack")
    top = mesh.boundary_nodes("top")
    floor = fixed_floor(mesh)
    a = pushed_nodes(mesh, [top[5]], -1e-3, None if jump else PiecewiseLinear.ramp_hold(1.0))
    b = pushed_nodes(mesh, [top[15]], -1.5e-3, PiecewiseLinear.ramp_hold(1.0))
    loads = [Load("w", edge_pressure_load(mesh, 0.075, 0.01, 0.03, 2000.0),
                  PiecewiseLinear((0.0, 0.5, 2.5, 2.5, 4.0, 4.0), (0.0, 1.0, 1.0, 0.3, 0.3, 0.0)))] \
        if with_force else []
    return FEProblem(mesh, 0.075, 1185.0, ConstraintSchedule(
        ((0.0, ConstraintSet((floor, a, b))), (2.0, ConstraintSet((floor, b))), (3.0, ConstraintSet((floor,))))),
        loads)


MATERIALS = [("three_element", dict(E=[1e4, 2e4, 0.0, 1e4], C_ela=[1e4, 3e3, 2e4, 5e3],
                                     C_vis=[1e4, 1e5, 3e4, np.inf])),     # E = 0 flow and a Voigt solid too
             ("maxwell", dict(E=[1e4, 3e4, 5e3, 2e4], C=[1e4, 1e5, 3e3, 4e4]))]
T = np.linspace(0.0, 6.0, 13)


def _pair(prob, model, kw, **opts):
    mats = material_batch(model, nu=np.array([0.3, 0.3, 0.45, 0.3]), **{k: np.array(v) for k, v in kw.items()})
    full = simulate(prob, mats, T, subspace=False, **opts)
    red = simulate(prob, mats, T, **opts)
    return full, red


@pytest.mark.parametrize("with_force", [True, False])
@pytest.mark.parametrize("model,kw", MATERIALS)
def test_subspace_rk4_is_full_rk4_to_round_off(model, kw, with_force):
    prob = released_twice(with_force)
    assert not correspondence_applies(prob, material_batch(model, nu=0.3, **{k: v[0] for k, v in kw.items()}),
                                      "quasi_static")[0]      # RK4 is needed: the closed form refuses
    full, red = _pair(prob, model, kw, dt=0.004)
    assert np.all(full.subspace_dim == 0) and np.all(red.subspace_dim > 0)
    assert np.all(red.status == "ok") and np.array_equal(full.n_steps, red.n_steps)
    scale = np.abs(full.u).max()
    assert scale > 5e-4                       # millimetres move: a test of something
    assert np.abs(red.u - full.u).max() <= 1e-11 * scale
    # the drift the CSM leaves is tracked in the subspace too (both at round-off here)
    assert np.all(red.drift <= 1e-12) and np.all(full.drift <= 1e-12)
    # small: a few directions per load, prescribed group and phase, nested in time
    basis = next(b for b in prob._subspace.values() if b is not None)
    dims = [basis.dims[p] for p in sorted(basis.dims)]
    assert dims == sorted(dims) and dims[-1] <= 12


def test_a_point_the_subspace_does_not_hold_runs_on_the_full_state():
    """Unequal Poisson ratios of spring and dashpot break the scalar structure: that point's own
    check fails and it is integrated on the full state; its batch-mate stays in the subspace."""
    prob = released_twice()
    mats = material_batch("three_element", E=np.array([1e4, 2e4]), C_ela=np.array([1e4, 3e3]),
                          C_vis=np.array([1e4, 1e5]), nu=0.3, nu_vis2=np.array([0.3, 0.2]))
    full = simulate(prob, mats, T, subspace=False, dt=0.004)
    red = simulate(prob, mats, T, dt=0.004)
    assert red.subspace_dim[0] > 0 and red.subspace_dim[1] == 0
    assert np.abs(red.u - full.u).max() <= 1e-11 * np.abs(full.u).max()


@pytest.mark.parametrize("nu_vis2", [0.30001, 0.3000001, 0.30000001])
def test_a_nearly_equal_poisson_ratio_is_not_let_through(nu_vis2):
    """A dashpot's Poisson ratio off by 1e-5 to 1e-8: the basis misses a direction by 3.5e-7 to
    3.5e-10 of the images, which would freeze it (errors 20x that); the point's check refuses."""
    prob = released_twice()
    mats = material_batch("three_element", E=2e4, C_ela=3e3, C_vis=1e5, nu=0.3, nu_vis2=nu_vis2)
    red = simulate(prob, mats, T, dt=0.004)
    full = simulate(prob, mats, T, dt=0.004, subspace=False)
    assert red.subspace_dim[0] == 0 and np.array_equal(red.u, full.u)


def test_profiles_given_as_arrays():
    """A load profile of numpy arrays (not tuples) keys the basis cache as well."""
    mesh = rectangle_mesh(0.075, 0.03, 12, 5, "union_jack")
    prof = PiecewiseLinear(np.array([0.0, 0.5, 2.0]), np.array([0.0, 1.0, 0.2]))
    prob = FEProblem(mesh, 0.075, 1185.0, ConstraintSchedule.always(fixed_floor(mesh)),
                     [Load("w", edge_pressure_load(mesh, 0.075, 0.02, 0.05, 1500.0), prof)])
    mats = material_batch("three_element", E=1.5e4, C_ela=150.0, C_vis=4e4, nu=0.3)
    red, full = simulate(prob, mats, [1.0, 3.0]), simulate(prob, mats, [1.0, 3.0], subspace=False)
    assert red.subspace_dim[0] > 0
    assert np.abs(red.u - full.u).max() <= 1e-12 * np.abs(full.u).max()


def test_a_jump_before_a_release():
    """A prescribed step at t = 0 on a three-element material (an impulse the closed form refuses)."""
    prob = released_twice(with_force=False, jump=True)
    model, kw = MATERIALS[0]
    full, red = _pair(prob, model, kw, dt=0.004)
    assert np.all(red.subspace_dim > 0)
    assert np.abs(red.u - full.u).max() <= 1e-10 * np.abs(full.u).max()


def test_results_do_not_depend_on_the_batch():
    """The basis is built under fixed coefficient points, not the batch's: a point alone and in a
    batch gets the same bits."""
    prob = released_twice()
    model, kw = MATERIALS[0]
    mats = material_batch(model, nu=0.3, **{k: np.array(v) for k, v in kw.items()})
    together = simulate(prob, mats, T, dt=0.004)
    for q in range(mats.n_points):
        alone = simulate(prob, mats.take([q]), T, dt=0.004)
        assert alone.subspace_dim[0] == together.subspace_dim[q] > 0
        assert np.array_equal(alone.u[..., 0], together.u[..., q])


def test_divergence_is_caught_in_the_subspace_as_on_the_full_state():
    """A step past the stability limit (run anyway) diverges in both, flagged 'unstable'."""
    prob = released_twice()
    mats = material_batch("three_element", E=1e4, C_ela=1e2, C_vis=1e3, nu=0.3)     # fast: ~100 steps
    dt_max = stability(prob, mats, "quasi_static", 6.0)[1][0]
    opts = dict(dt=2.0 * dt_max, enforce_stability=False, on_unstable="flag")
    full = simulate(prob, mats, T, subspace=False, **opts)
    red = simulate(prob, mats, T, **opts)
    assert full.status[0] == red.status[0] == "unstable" and red.subspace_dim[0] > 0
    assert np.all(np.isnan(red.u))


def test_dynamic_form_and_short_runs_stay_on_the_full_state():
    prob = released_twice()
    mats = material_batch("three_element", E=1e4, C_ela=1e4, C_vis=1e5, nu=0.3)
    dyn = simulate(prob, mats, [0.002, 0.004], form="dynamic")       # inertia: no small subspace
    assert dyn.subspace_dim[0] == 0
    short = simulate(prob, mats, [0.01], dt=0.01)                       # one step: the set-up would not pay
    assert short.subspace_dim[0] == 0


def test_round_off_grows_at_most_like_the_step_count():
    """A stiff retardation (C_ela / E = 1 ms, 1,450 steps to 2 s): the subspace's round-off accumulates
    step by step (4e-13 here after 1,450 steps; the full state's stays at 4e-15); bounded by 1e-15 of the
    displacement a step."""
    mesh = rectangle_mesh(0.075, 0.03, 12, 5, "union_jack")
    prob = FEProblem(mesh, 0.075, 1185.0, ConstraintSchedule.always(fixed_floor(mesh)),
                     [Load("w", edge_pressure_load(mesh, 0.075, 0.02, 0.05, 1500.0), PiecewiseLinear.constant())])
    mats = material_batch("three_element", E=1.5e4, C_ela=15.0, C_vis=4e4, nu=0.3)
    t = np.array([1.0, 2.0])
    full, red = simulate(prob, mats, t, subspace=False), simulate(prob, mats, t)
    assert red.subspace_dim[0] > 0 and red.n_steps[0] > 1000
    gap = np.abs(red.u - full.u).max() / np.abs(full.u).max()
    assert 0 <= gap <= 1e-15 * red.n_steps[0]


@pytest.mark.parametrize("factor", [1e-3, 1.0, 1e3])
def test_points_far_from_the_basis_scale_are_balanced(factor):
    """The basis is built under fixed coefficient points; a material 1000 times softer or stiffer
    (and as much faster or slower) gets its own power-of-2 scale between displacement and internal
    variables, and stays in the subspace at round-off (displacement control: a 20 Pa block under
    the pressure would leave small strain)."""
    prob = released_twice(with_force=False)
    mats = material_batch("three_element", E=2e4 * factor, C_ela=4e3 * factor, C_vis=3e4 * factor, nu=0.35)
    full = simulate(prob, mats, T, subspace=False, dt=0.004)
    red = simulate(prob, mats, T, dt=0.004)
    assert red.subspace_dim[0] > 0
    assert np.abs(red.u - full.u).max() <= 1e-12 * np.abs(full.u).max()


NU_CASES = [(0.3, {}), (0.37, {}), (0.26, {}), (0.3, {"nu_vis2": 0.3000001}), (0.3, {"nu_vis1": 0.2})]


@pytest.mark.parametrize("model,kw,nu,extra", [(m, kw, nu, ex) for m, kw in MATERIALS for nu, ex in NU_CASES
                                               if not (m == "maxwell" and "nu_vis1" in ex)])   # one dashpot
def test_components_give_each_points_operators_without_a_solve(model, kw, nu, extra):
    """R_p, the forcing and the residual from the basis' material-independent components (the
    default: no KKT solve per point) against the jitted right-hand side applied to every point's
    basis columns: at ratios that round (0.37, 0.26: the factorization's Lame ratio has 12 digits)
    and with a dashpot's Poisson ratio off (the weights' delta terms, which the check measures)."""
    from kernels.problem import BatchInputs, _ratio
    from kernels.subspace import POINT_TOL, ReducedBatch
    prob = released_twice()
    mats = material_batch(model, nu=nu, **{k: np.array(v) for k, v in kw.items()}, **extra)
    k, eta, alpha, g, _ = mats.part_coefficients()
    kind, _, _, om = stability(prob, mats, "quasi_static", 6.0)
    for q in range(mats.n_points):
        kd = int(kind[q])
        s = eta[1, [q]] if kd == 2 else k[1, [q]]
        coef = Coefficients(*(np.ascontiguousarray(a) for a in (k[:, [q]], eta[:, [q]], alpha[:, [q]], g[:, [q]], s,
                                                                 om[[q]])))
        ratio = _ratio(eta[0, q], eta[1, q]) if kd == 2 else _ratio(k[0, q], k[1, q])
        batch = BatchInputs(prob, kd, ratio, np.array([q]), coef)
        basis = prob.subspace_basis(kd, ratio, 6.0, batch.factors)
        fast, slow = ReducedBatch(basis, batch, kd), ReducedBatch(basis, batch, kd, direct=True)
        big = max(np.abs(R).max() for R in slow.R.values())
        assert all(np.abs(fast.R[p] - slow.R[p]).max() <= 1e-13 * big for p in slow.R)
        gbig = max(np.abs(x).max() for x in slow.g0 + slow.g1)
        assert all(np.abs(x - y).max() <= 1e-13 * gbig for x, y in zip(fast.g0 + fast.g1, slow.g0 + slow.g1))
        # the same measure: equal where the residual is above round-off, both small where it is not
        assert (np.isclose(fast.resid[0], slow.resid[0], rtol=0.05)
                or max(fast.resid[0], slow.resid[0]) <= 1e-12)
        if not extra:
            assert fast.resid[0] <= POINT_TOL      # one nu, rounded ratio or not: the point qualifies
        elif mats.E[q] > 0 and np.isfinite(mats.C_vis[q]):
            assert fast.resid[0] > POINT_TOL       # off by 1e-7 or more: refused (a flow with E = 0 and
            #                                        a Voigt solid keep their structure: one ratio acts)


def test_maxwell_outputs_without_a_solve_and_their_small_strain_limit():
    """Quasi-static Maxwell's u is algebraic: at the outputs the subspace forms it from per-basis
    solves (no solve per point), and flags a point that leaves small strain as the full state does."""
    prob = released_twice()
    mats = material_batch("maxwell", E=np.array([2e4, 0.5]), C=np.array([4e4, 1e3]), nu=0.3)
    from kernels import interpolation_matrix
    obs = interpolation_matrix(prob.mesh, np.array([[0.02, 0.01], [0.05, 0.02]]))
    opts = dict(dt=0.004, on_unstable="flag", observe=obs)
    full, red = simulate(prob, mats, T, subspace=False, **opts), simulate(prob, mats, T, **opts)
    assert np.all(red.subspace_dim > 0)
    assert list(full.status) == list(red.status) == ["ok", "unstable"]
    assert np.abs(red.u[..., 0] - full.u[..., 0]).max() <= 1e-11 * np.abs(full.u[..., 0]).max()
