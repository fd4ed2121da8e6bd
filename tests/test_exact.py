"""The correspondence-principle path against RK4, and its refusals."""
import numpy as np
import pytest
from scipy.integrate import quad

from kernels import (ConstraintSchedule, FEProblem, Load, PiecewiseLinear, creep_compliance,
                     creep_compliance_integral, correspondence_applies, edge_pressure_load,
                     fixed_floor, material_batch, pushed_nodes, rectangle_mesh, simulate,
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
    push = FEProblem(mesh, 0.075, 1185.0, ConstraintSchedule.always(
        fixed_floor(mesh), pushed_nodes(mesh, [top[4]], -1e-3)))
    assert "displacement control" in correspondence_applies(push, mats, "quasi_static")[1]
    with pytest.raises(ValueError, match="does not apply"):
        simulate_exact(push, mats, [1.0])
    prob = lopsided_problem(PiecewiseLinear.constant())
    assert "dynamic" in correspondence_applies(prob, mats, "dynamic")[1]
    uneq = material_batch("three_element", E=1e4, C_ela=1e4, C_vis=1e5, nu=0.3, nu_vis2=0.2)
    assert "Poisson" in correspondence_applies(prob, uneq, "quasi_static")[1]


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
