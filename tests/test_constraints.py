"""CSM constraints (eqs. 7-9): floors, pushed nodes, rigid punch, switching, drift, free drift."""
import numpy as np
import pytest

from kernels import (ConstraintSchedule, ConstraintSet, FEProblem, Load, PiecewiseLinear,
                     fixed_floor, lame_parameters, material_batch, point_load, pushed_nodes,
                     rectangle_mesh, rigid_punch, simulate, sliding_floor)

DRIFT_TOL = 1e-9   # constraint residual |A^T u - b| allowed, relative to the push depth


def push_release_problem(form_depth=-0.1, pattern="right"):
    mesh = rectangle_mesh(1.0, 0.5, 6, 3, pattern)
    top = mesh.boundary_nodes("top")
    node = top[len(top) // 2]
    push = pushed_nodes(mesh, [node], form_depth, PiecewiseLinear((0.0, 1.0), (0.0, 1.0)))
    floor = fixed_floor(mesh)
    sched = ConstraintSchedule(((0.0, ConstraintSet((floor, push))), (2.0, ConstraintSet((floor,)))))
    return mesh, node, FEProblem(mesh, 1.0, 1.0, sched)


@pytest.mark.parametrize("model,kw", [("elastic", dict(E=50.0)), ("maxwell", dict(E=50.0, C=20.0)),
                                      ("three_element", dict(E=50.0, C_ela=5.0, C_vis=40.0))])
@pytest.mark.parametrize("form", ["dynamic", "quasi_static"])
def test_push_hold_release_honours_constraints(model, kw, form):
    depth = -0.1
    mesh, node, prob = push_release_problem(depth)
    t = np.linspace(0.0, 3.0, 31)
    res = simulate(prob, material_batch(model, nu=0.35, **kw), t, form=form)
    uy = res.u[:, 2 * node + 1, 0]
    during = t <= 2.0 - 1e-12
    np.testing.assert_allclose(uy[during], depth * np.minimum(t[during], 1.0), atol=DRIFT_TOL * 0.1)
    assert res.drift[0] <= DRIFT_TOL * abs(depth)
    floor = mesh.boundary_nodes("bottom")
    assert np.abs(res.u[:, np.concatenate([2 * floor, 2 * floor + 1]), 0]).max() <= DRIFT_TOL * 0.1
    # after release the node is free: it moves away from the held depth
    assert abs(uy[-1] - depth) > 1e-3 * abs(depth)


def test_rigid_punch_shares_displacement_and_carries_the_total_force():
    mesh = rectangle_mesh(1.0, 0.5, 8, 4, "union_jack")
    top = mesh.boundary_nodes("top")
    contact = top[2:7]
    F = -3.0
    sched = ConstraintSchedule.always(fixed_floor(mesh), rigid_punch(mesh, contact))
    prob = FEProblem(mesh, 1.0, 1.0, sched, [Load("punch", point_load(mesh, contact[0], F))])
    E, nu = 100.0, 0.3
    res = simulate(prob, material_batch("elastic", E=E, nu=nu), [1.0])
    u = res.u[0, :, 0]
    uy = u[2 * contact + 1]
    assert np.ptp(uy) <= 1e-12 * abs(uy).max() and uy[0] < 0
    # equilibrium K u = f + A lam: at the floor K u is the reaction, which balances all of F;
    # on the contact the punch's multipliers redistribute F without adding to it
    lam, mu = lame_parameters(E, nu)
    r = lam * (prob.J_lam @ u) + mu * (prob.J_mu @ u)
    floor = mesh.boundary_nodes("bottom")
    assert np.isclose(r[2 * floor + 1].sum(), -F, rtol=1e-10)
    assert np.isclose(r[2 * contact + 1].sum(), F, rtol=1e-10)
    assert np.ptp(r[2 * contact + 1]) > 0.1 * abs(F) / contact.size   # not a uniform pressure
    free = np.setdiff1d(np.arange(mesh.n_nodes), np.concatenate([floor, contact]))
    assert np.abs(r[2 * free]).max() <= 1e-10 * abs(F) and np.abs(r[2 * free + 1]).max() <= 1e-10 * abs(F)


def test_sliding_floor_allows_lateral_expansion_fixed_floor_does_not():
    mesh = rectangle_mesh(1.0, 0.5, 6, 3, "union_jack")
    top = mesh.boundary_nodes("top")
    f = point_load(mesh, top[3], -1.0)
    bottom = mesh.boundary_nodes("bottom")
    out = {}
    for name, floor in (("fixed", fixed_floor(mesh)), ("sliding", sliding_floor(mesh))):
        prob = FEProblem(mesh, 1.0, 1.0, ConstraintSchedule.always(floor), [Load("f", f)])
        out[name] = simulate(prob, material_batch("elastic", E=10.0, nu=0.3), [1.0]).u[0, :, 0]
    scale = np.abs(out["sliding"]).max()
    assert np.abs(out["fixed"][2 * bottom]).max() <= 1e-14 * scale
    assert np.abs(out["sliding"][2 * bottom]).max() > 1e-3 * scale
    assert np.abs(out["sliding"][2 * bottom + 1]).max() <= 1e-14 * scale


def test_constraint_sets_that_let_the_object_drift_are_refused():
    mesh = rectangle_mesh(1.0, 0.5, 4, 2)
    top = mesh.boundary_nodes("top")
    with pytest.raises(ValueError, match="free to drift"):
        FEProblem(mesh, 1.0, 1.0, ConstraintSchedule.always())
    with pytest.raises(ValueError, match="free to drift"):
        FEProblem(mesh, 1.0, 1.0, ConstraintSchedule.always(pushed_nodes(mesh, [top[2]], -0.1)))
    # a floor that releases entirely later on is refused too
    sched = ConstraintSchedule(((0.0, ConstraintSet((fixed_floor(mesh),))),
                                (1.0, ConstraintSet((pushed_nodes(mesh, top, 0.0),)))))
    with pytest.raises(ValueError, match="free to drift"):
        FEProblem(mesh, 1.0, 1.0, sched)


def test_schedule_and_profile_validation():
    mesh = rectangle_mesh(1.0, 0.5, 4, 2)
    floor = ConstraintSet((fixed_floor(mesh),))
    with pytest.raises(ValueError, match="start at t = 0"):
        ConstraintSchedule(((1.0, floor),))
    with pytest.raises(ValueError, match="increase strictly"):
        ConstraintSchedule(((0.0, floor), (0.0, floor)))
    with pytest.raises(ValueError, match="must not decrease"):
        PiecewiseLinear((0.0, 2.0, 1.0), (0.0, 1.0, 0.0))
    with pytest.raises(ValueError, match="finite"):
        pushed_nodes(mesh, [1], np.nan)
