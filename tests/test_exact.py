"""The correspondence-principle path against RK4, and its refusals."""
import numpy as np
import pytest
from scipy.integrate import quad

from kernels import (ConstraintSchedule, ConstraintSet, FEProblem, Load, PiecewiseLinear, creep_compliance,
                     creep_compliance_integral, correspondence_applies, edge_pressure_load,
                     fixed_floor, material_batch, pushed_nodes, rectangle_mesh, simulate, sliding_floor,
                     simulate_exact)


@pytest.mark.parametrize("model,kw", [("elastic", dict(E=2e4, C_ela=0, C_vis=np.inf)),
                                      ("maxwell", dict(E=2e4, C_ela=0, C_vis=5e4)),
                                      ("three_element", dict(E=2e4, C_ela=8e3, C_vis=5e4)),
                                      ("three_element", dict(E=0.0, C_ela=8e3, C_vis=5e4))])
def test_compliance_integral_matches_quadrature(model, kw):
    for tau in (0.1, 1.0, 7.0):
        ref = quad(lambda s: float(creep_compliance(model, s, **kw)), 0, tau, epsabs=0, epsrel=1e-12)[0]
        assert np.isclose(creep_compliance_integral(model, tau, **kw), ref, rtol=1e-10)


def lopsided_problem(profile):
    mesh = rectangle_mesh(0.075, 0.03, 12, 5, "union_jack")
    # an off-centre pressure on part of the top: an inhomogeneous field, unlike the creep tests
    f = edge_pressure_load(mesh, 0.075, 0.03, 0.06, 3000.0)
    return FEProblem(mesh, 0.075, 1185.0, ConstraintSchedule.always(fixed_floor(mesh)),
                     [Load("w", f, profile)])


@pytest.mark.parametrize("profile", [PiecewiseLinear.constant(1.0), PiecewiseLinear.box(2.0),
                                     PiecewiseLinear((0.0, 1.5, 3.0, 3.0), (0.0, 1.0, 1.0, 0.2))])
@pytest.mark.parametrize("model,kw", [("elastic", dict(E=1.2e4)), ("maxwell", dict(E=1.2e4, C=3e4)),
                                      ("three_element", dict(E=1.2e4, C_ela=2e4, C_vis=2e5))])
def test_exact_path_equals_rk4_quasi_static(profile, model, kw):
    prob = lopsided_problem(profile)
    mats = material_batch(model, nu=np.array([0.3, 0.42]), **kw)
    t = np.linspace(0.0, 6.0, 13)
    ex = simulate_exact(prob, mats, t)
    rk = simulate(prob, mats, t, dt=0.005)
    scale = np.abs(rk.u).max()
    assert scale > 0
    assert np.abs(ex.u - rk.u).max() <= 1e-8 * scale


def test_exact_path_refuses_scenes_that_do_not_qualify():
    mesh = rectangle_mesh(0.075, 0.03, 8, 4)
    top = mesh.boundary_nodes("top")
    mats = material_batch("three_element", E=1e4, C_ela=1e4, C_vis=1e5, nu=0.3)
    floor = fixed_floor(mesh)
    a = pushed_nodes(mesh, [top[2]], -1e-3, PiecewiseLinear.ramp_hold(1.0))
    b = pushed_nodes(mesh, [top[6]], -1e-3, PiecewiseLinear.ramp_hold(1.0))
    twice = FEProblem(mesh, 0.075, 1185.0, ConstraintSchedule(
        ((0.0, ConstraintSet((floor, a, b))), (2.0, ConstraintSet((floor, b))), (3.0, ConstraintSet((floor,))))))
    ok, why = correspondence_applies(twice, mats, "quasi_static")
    assert not ok and "released at t = 2 s" in why and "only one release" in why
    with pytest.raises(ValueError, match="does not apply"):
        simulate_exact(twice, mats, [1.0])
    jump = FEProblem(mesh, 0.075, 1185.0, ConstraintSchedule(
        ((0.0, ConstraintSet((floor, pushed_nodes(mesh, [top[4]], -1e-3)))), (2.0, ConstraintSet((floor,))))))
    ok, why = correspondence_applies(jump, mats, "quasi_static")
    assert not ok and "jumps before its release" in why
    assert correspondence_applies(jump, material_batch("maxwell", E=1e4, C=1e5, nu=0.3), "quasi_static")[0]
    prob = lopsided_problem(PiecewiseLinear.constant())
    assert "dynamic" in correspondence_applies(prob, mats, "dynamic")[1]
    uneq = material_batch("three_element", E=1e4, C_ela=1e4, C_vis=1e5, nu=0.3, nu_vis2=0.2)
    assert "Poisson" in correspondence_applies(prob, uneq, "quasi_static")[1]
    idle = FEProblem(mesh, 0.075, 1185.0, ConstraintSchedule.always(floor))
    assert "nothing moves" in correspondence_applies(idle, mats, "quasi_static")[1]


def pushed_problem(with_force: bool):
    """Four top nodes pushed down 1-2 mm over 1 s and held, on a sliding floor; optionally an
    off-centre pressure put on at t = 0 and lifted at 3 s as well."""
    mesh = rectangle_mesh(0.075, 0.03, 12, 5, "union_jack")
    top = mesh.boundary_nodes("top")
    push = pushed_nodes(mesh, top[4:8], -np.linspace(1e-3, 2e-3, 4), PiecewiseLinear.ramp_hold(1.0))
    loads = [Load("w", edge_pressure_load(mesh, 0.075, 0.01, 0.03, 2000.0), PiecewiseLinear.box(3.0))] \
        if with_force else []
    return FEProblem(mesh, 0.075, 1185.0, ConstraintSchedule.always(sliding_floor(mesh), push), loads)


@pytest.mark.parametrize("with_force", [False, True])
@pytest.mark.parametrize("model,kw", [("elastic", dict(E=1.2e4)), ("maxwell", dict(E=1.2e4, C=3e4)),
                                      ("three_element", dict(E=1.2e4, C_ela=2e4, C_vis=2e5))])
def test_displacement_control_follows_the_elastic_solution_as_rk4_does(with_force, model, kw):
    """Prescribed displacements (and forces with them): the exact path is RK4's answer at every
    output time, to RK4's own error at dt = 2 ms (the step the comparison measures too)."""
    prob = pushed_problem(with_force)
    mats = material_batch(model, nu=np.array([0.3, 0.42]), **kw)
    ok, case = correspondence_applies(prob, mats, "quasi_static")
    assert ok and case == ("force and displacement control" if with_force else "displacement control")
    t = np.linspace(0.0, 6.0, 13)
    ex = simulate_exact(prob, mats, t)
    rk, fine = simulate(prob, mats, t, dt=0.004), simulate(prob, mats, t, dt=0.002)
    scale = np.abs(fine.u).max()
    assert scale > 1e-3
    rk4_error = np.abs(rk.u - fine.u).max() * 16 / 15        # Richardson: RK4's error at 4 ms
    assert np.abs(ex.u - fine.u).max() <= max(rk4_error, 1e-12 * scale)


def test_displacement_control_alone_depends_on_nu_only():
    """No force: every material of one Poisson ratio gives the same field (the elastic one), and
    it is the static solution of the prescribed displacement times the push's profile."""
    prob = pushed_problem(False)
    t = np.array([0.25, 0.5, 1.0, 4.0])
    runs = [simulate_exact(prob, material_batch(m, nu=0.35, **kw), t).u[..., 0] for m, kw in (
        ("elastic", dict(E=3e3)), ("maxwell", dict(E=5e4, C=1e3)),
        ("three_element", dict(E=1e4, C_ela=1e6, C_vis=1e4)))]
    for u in runs[1:]:
        assert np.allclose(u, runs[0], rtol=0, atol=1e-14)
    profile = np.array([0.25, 0.5, 1.0, 1.0])
    assert np.allclose(runs[0], profile[:, None] * runs[0][2][None], rtol=0, atol=1e-15)
    other = simulate_exact(prob, material_batch("elastic", E=3e3, nu=0.45), t).u[..., 0]
    assert np.abs(other - runs[0]).max() > 1e-2 * np.abs(runs[0]).max()


def test_a_constraint_set_that_grows_keeps_the_exact_path():
    """A second indenter that closes on the surface at t = 2 s where it already sits (it holds
    those nodes where the first push put them), then the first push goes deeper: the set only
    grows, so each phase's static solution is the answer; RK4 agrees at every output time."""
    mesh = rectangle_mesh(0.075, 0.03, 12, 5, "union_jack")
    top = mesh.boundary_nodes("top")
    floor = sliding_floor(mesh)
    first = pushed_nodes(mesh, top[3:5], -1e-3, PiecewiseLinear((0.0, 1.0, 2.0, 3.0), (0.0, 1.0, 1.0, 2.0)))
    at_2s = FEProblem(mesh, 0.075, 1185.0, ConstraintSchedule.always(floor, first))
    mats = material_batch("three_element", E=1e4, C_ela=2e4, C_vis=2e5, nu=0.3)
    held = simulate_exact(at_2s, mats, [2.0]).u[0, :, 0]
    second = pushed_nodes(mesh, top[8:10], held[2 * top[8:10] + 1])       # held where they are
    prob = FEProblem(mesh, 0.075, 1185.0, ConstraintSchedule(
        ((0.0, ConstraintSet((floor, first))), (2.0, ConstraintSet((floor, first, second))))))
    assert correspondence_applies(prob, mats, "quasi_static")[0]
    t = np.linspace(0.0, 5.0, 11)
    ex = simulate_exact(prob, mats, t).u
    rk, fine = simulate(prob, mats, t, dt=0.004).u, simulate(prob, mats, t, dt=0.002).u
    late = t > 2.0
    assert np.abs(ex[late] - simulate_exact(at_2s, mats, t[late]).u).max() > 1e-5   # the second one acts
    assert np.abs(ex - fine).max() <= max(np.abs(rk - fine).max() * 16 / 15, 1e-12 * np.abs(fine).max())


@pytest.mark.parametrize("model,soft,stiff", [
    ("elastic", dict(E=1.0), dict(E=2e4)),
    ("maxwell", dict(E=1.0, C=3e4), dict(E=2e4, C=3e4)),
    ("three_element", dict(E=1.0, C_ela=2.0, C_vis=20.0), dict(E=2e4, C_ela=2e4, C_vis=2e5))])
def test_every_form_and_path_applies_the_same_small_strain_limit(model, soft, stiff):
    """E = 1 Pa under 3 kPa moves the top by metres: 'unstable' (beyond the object's size) in
    the equilibrium, the integrated quasi-static form, the dynamic form and the exact path alike,
    while a stiff point stays 'ok' and equal across the paths."""
    prob = lopsided_problem(PiecewiseLinear.constant(1.0))
    t = np.array([0.5, 1.0])
    for kw, expect in ((soft, "unstable"), (stiff, "ok")):
        mats = material_batch(model, nu=0.3, **kw)
        qs = simulate(prob, mats, t, form="quasi_static", on_unstable="flag")
        ex = simulate_exact(prob, mats, t)
        assert list(qs.status) == [expect] and list(ex.status) == [expect], (qs.reason, ex.reason)
        if expect == "unstable":
            assert np.isnan(qs.u).all() and np.isnan(ex.u).all()
            assert "small strain" in qs.reason[0] and "small strain" in ex.reason[0]
            dyn = simulate(prob, mats, t, form="dynamic", on_unstable="flag", max_steps=10**7)
            assert list(dyn.status) == ["unstable"], dyn.reason
        else:
            assert np.abs(qs.u - ex.u).max() <= 1e-3 * np.abs(ex.u).max()


def test_shared_load_columns_give_the_per_point_columns_result():
    """Points sharing a load position share one static solve (load_column); the result is the
    one of giving every point its own copy of the column, and nonsense columns are refused."""
    mesh = rectangle_mesh(0.075, 0.03, 12, 5, "union_jack")
    x0 = np.array([0.01, 0.03, 0.02])
    f = edge_pressure_load(mesh, 0.075, x0, x0 + 0.03, 3000.0)          # (n_dofs, 3) positions
    column = np.array([2, 0, 0, 1, 2, 1, 0])
    mats = material_batch("three_element", E=np.linspace(8e3, 2e4, 7), C_ela=2e4, C_vis=2e5,
                          nu=np.array([0.3, 0.42, 0.3, 0.3, 0.42, 0.42, 0.3]))
    sched = ConstraintSchedule.always(fixed_floor(mesh))
    prof = PiecewiseLinear.box(2.0)
    t = np.linspace(0.5, 6.0, 5)
    shared = simulate_exact(FEProblem(mesh, 0.075, 1185.0, sched, [Load("w", f, prof)]), mats, t,
                            load_column=column)
    own = simulate_exact(FEProblem(mesh, 0.075, 1185.0, sched, [Load("w", f[:, column], prof)]), mats, t)
    assert np.abs(shared.u).max() > 0
    assert np.allclose(shared.u, own.u, rtol=1e-13, atol=1e-13 * np.abs(own.u).max())
    with pytest.raises(ValueError, match="load_column"):
        simulate_exact(FEProblem(mesh, 0.075, 1185.0, sched, [Load("w", f, prof)]), mats, t,
                       load_column=np.full(7, 3))


def released_problem(with_force: bool):
    """The MR bar's kind of history: five top nodes pushed 1-2 mm over 1 s, held, the indenter
    lifted at 3 s (the surface set free); optionally a pressure acting throughout."""
    mesh = rectangle_mesh(0.055, 0.025, 11, 5, "union_jack")
    top = mesh.boundary_nodes("top")
    floor = fixed_floor(mesh)
    push = pushed_nodes(mesh, top[4:8], -np.linspace(1e-3, 2e-3, 4), PiecewiseLinear.ramp_hold(1.0))
    loads = [Load("w", edge_pressure_load(mesh, 0.055, 0.01, 0.02, 1500.0), PiecewiseLinear.constant(1.0))] \
        if with_force else []
    return FEProblem(mesh, 0.055, 1050.0, ConstraintSchedule(
        ((0.0, ConstraintSet((floor, push))), (3.0, ConstraintSet((floor,))))), loads)


@pytest.mark.parametrize("with_force", [False, True])
@pytest.mark.parametrize("model,kw", [("elastic", dict(E=1.2e4)), ("maxwell", dict(E=1.2e4, C=3e4)),
                                      ("three_element", dict(E=1.2e4, C_ela=2e4, C_vis=2e5)),
                                      ("three_element", dict(E=5e3, C_ela=1e3, C_vis=1e6))])
def test_a_released_indenter_is_exact_too_as_rk4_shows(with_force, model, kw):
    """After the lift the released constraints act through the material's memory: the closed form
    (one more static solve, the 1D strain after a release) is RK4's answer at every output time,
    before and after the release, to RK4's own error."""
    prob = released_problem(with_force)
    mats = material_batch(model, nu=np.array([0.3, 0.42]), **kw)
    ok, case = correspondence_applies(prob, mats, "quasi_static")
    assert ok and case.endswith(", released")
    t = np.array([0.5, 1.0, 2.0, 3.0, 3.2, 4.0, 6.0])
    ex = simulate_exact(prob, mats, t)
    rk, fine = simulate(prob, mats, t, dt=0.004), simulate(prob, mats, t, dt=0.002)
    scale = np.abs(fine.u).max()
    assert scale > 1e-3
    late = t >= 3.0
    assert np.abs(fine.u[late]).max() > 1e-6 * scale or model == "elastic"      # it has not all recovered
    rk4_error = np.abs(rk.u - fine.u).max() * 16 / 15
    assert np.abs(ex.u - fine.u).max() <= max(rk4_error, 1e-11 * scale)


def test_the_strain_left_after_a_release_is_the_closed_form_of_each_model():
    """The 1D time function of a released push, by hand: a ramp to strain 1 over 1 s, held to 3 s,
    then no stress. Maxwell (tau = C / E = 2.5 s): the spring's strain 2.5 (1 - e^-0.4) e^-0.8 is
    recovered at once, the dashpot's stays; three-element: its Kelvin part then creeps back."""
    from kernels.exact import release_strain

    ramp = PiecewiseLinear.ramp_hold(1.0)
    t = np.array([3.0, 4.0, 10.0])
    spring = 2.5 * (1 - np.exp(-0.4)) * np.exp(-0.8)
    assert np.allclose(release_strain(ramp, 3.0, "maxwell", t, 1.2e4, 0.0, 3e4)[:, 0], 1 - spring, rtol=1e-13)
    assert np.all(release_strain(ramp, 3.0, "elastic", t, 1.2e4)[:, 0] == 0)
    # three-element with E = 1e4, C_ela = 1e4, C_vis = 1e4: e_k' = (s C_vis - E e_k) / (C_ela + C_vis)
    a, b = 1e4 / 2e4, 0.5
    ek1 = b * (1 - np.exp(-a)) / a                         # end of the ramp
    ek3 = ek1 * np.exp(-2 * a)                             # end of the hold
    expect = (1 - ek3) + ek3 * np.exp(-(t - 3.0))          # the series dashpot stays, Kelvin relaxes at E / C_ela
    assert np.allclose(release_strain(ramp, 3.0, "three_element", t, 1e4, 1e4, 1e4)[:, 0], expect, rtol=1e-13)
