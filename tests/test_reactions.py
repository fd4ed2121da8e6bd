"""The model's force on a pushed constraint (``reactions``) on every integration path.

Truth: a block on a frictionless floor whose whole top is pushed down is in homogeneous uniaxial
stress (plane strain), so the force is W D sigma_yy with sigma_yy = (G * d eps)(t) / (1 - nu^2),
G the 1D relaxation modulus; here the 1D stress comes from the model's own ODE integrated by
scipy (not from the closed form under test). A partial push (an indenter) has no closed form:
there the full-state RK4, the invariant-subspace RK4 and the exact path must agree.
"""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from kernels import (ConstraintSchedule, ConstraintSet, FEProblem, PiecewiseLinear, fixed_floor,
                     material_batch, pushed_nodes, rectangle_mesh, simulate, sliding_floor)
from kernels.exact import reactions_in_closed_form, relaxation_history, simulate_exact

W, H, D = 0.04, 0.02, 0.03
DEPTH = 1e-3
NU = 0.4
RAMP = PiecewiseLinear((0.0, 1.0), (0.0, 1.0))
T = np.array([0.25, 0.5, 1.0, 1.5, 3.0, 6.0])
MODELS = [("elastic", dict(E=1.2e4)), ("maxwell", dict(E=1.2e4, C=3e4)),
          ("three_element", dict(E=1.2e4, C_ela=4e3, C_vis=6e4))]


def stress_1d(model, p, strain_rate, t_out):
    """The 1D stress under eps(t) = int strain_rate, from the model's spring-dashpot ODE (Pa):
    Maxwell sigma' = E eps' - (E / C) sigma; three-element (Kelvin E || C_ela, in series with
    C_vis): eps_k' = (C_vis eps' - E eps_k) / (C_ela + C_vis), sigma = C_vis (eps' - eps_k').
    The strain rate is taken from the right at each output time."""
    if model == "elastic":
        return np.array([p["E"] * solve_ivp(lambda t, y: [strain_rate(t)], (0, tt), [0.0], rtol=1e-12,
                                             atol=1e-16, max_step=0.01).y[0, -1] for tt in t_out])
    if model == "maxwell":
        E, C = p["E"], p["C"]
        f = lambda t, y: [E * strain_rate(t) - E / C * y[0]]
        sol = solve_ivp(f, (0, t_out[-1]), [0.0], t_eval=t_out, rtol=1e-11, atol=1e-14, max_step=0.01)
        return sol.y[0]
    E, Ce, Cv = p["E"], p["C_ela"], p["C_vis"]
    f = lambda t, y: [(Cv * strain_rate(t) - E * y[0]) / (Ce + Cv)]
    sol = solve_ivp(f, (0, t_out[-1]), [0.0], t_eval=t_out, rtol=1e-11, atol=1e-16, max_step=0.01)
    right = np.array([strain_rate(t + 1e-12) for t in t_out])
    return Cv * (right - (Cv * right - E * sol.y[0]) / (Ce + Cv))


def block(push_nodes=None, lift=None, floor=sliding_floor):
    mesh = rectangle_mesh(W, H, 8, 4)
    top = mesh.boundary_nodes("top") if push_nodes is None else push_nodes(mesh)
    push = pushed_nodes(mesh, top, -DEPTH, RAMP)
    base = floor(mesh)
    if lift is None:
        sched = ConstraintSchedule.always(base, push)
    else:
        sched = ConstraintSchedule(((0.0, ConstraintSet((base, push))), (lift, ConstraintSet((base,))))) 
    return FEProblem(mesh, D, 1000.0, sched)


@pytest.mark.parametrize("model,p", MODELS, ids=[m for m, _ in MODELS])
def test_homogeneous_push_force_is_the_relaxation_convolution(model, p):
    prob = block()
    mats = material_batch(model, nu=NU, **p)
    rate = lambda t: -DEPTH / H * RAMP.slope(t)
    truth = W * D * stress_1d(model, p, rate, T) / (1 - NU**2)
    assert np.abs(truth).max() > 0.3      # a force of order 1 N: the comparison means something
    paths = {"rk4": simulate(prob, mats, T, reactions=("push",), subspace=False, safety=0.1),
             "subspace": simulate(prob, mats, T, reactions=("push",), subspace=True, safety=0.1),
             "exact": simulate_exact(prob, mats, T, reactions=("push",))}
    for name, r in paths.items():
        assert r.reaction.shape == (T.size, 1, 1)
        tol = 1e-9 if name == "exact" or model == "elastic" else 1e-5
        np.testing.assert_allclose(r.reaction[:, 0, 0], truth, rtol=tol, atol=tol * np.abs(truth).max(),
                                   err_msg=name)
    if model != "elastic":
        assert paths["subspace"].subspace_dim[0] > 0       # the subspace path really ran


@pytest.mark.parametrize("model,p", MODELS[1:], ids=[m for m, _ in MODELS[1:]])
def test_indenter_force_agrees_on_every_path(model, p):
    """A push of the middle third of the top on a glued block: no closed form, three paths."""
    def middle(mesh):
        top = mesh.boundary_nodes("top")
        x = mesh.nodes[top, 0]
        return top[(x > W / 3 - 1e-9) & (x < 2 * W / 3 + 1e-9)]
    prob = block(middle, floor=fixed_floor)
    E = np.array([0.6, 1.0, 1.7]) * p["E"]
    mats = material_batch(model, nu=NU, **dict(p, E=E))
    ex = simulate_exact(prob, mats, T, reactions=("push",)).reaction
    for sub in (False, True):
        r = simulate(prob, mats, T, reactions=("push",), subspace=sub, safety=0.1)
        np.testing.assert_allclose(r.reaction, ex, rtol=2e-5, atol=2e-5 * np.abs(ex).max())
    # the displacements are prescribed, so the force is what tells the moduli apart: early in the
    # push (before the stiffer Maxwell point has relaxed more) it grows with E
    assert np.all(np.diff(-ex[0, 0]) > 0)


def test_lifted_indenter_carries_no_force_after_its_lift():
    prob = block(lift=2.0)
    mats = material_batch("three_element", nu=NU, E=1.2e4, C_ela=4e3, C_vis=6e4)
    assert reactions_in_closed_form(prob, ("push",))[0]
    assert not reactions_in_closed_form(prob, ("sliding_floor",))[0]
    ex = simulate_exact(prob, mats, T, reactions=("push",)).reaction[:, 0, 0]
    rk = simulate(prob, mats, T, reactions=("push",), safety=0.1).reaction[:, 0, 0]
    assert np.all(ex[T >= 2.0] == 0) and np.all(rk[T >= 2.0] == 0)
    np.testing.assert_allclose(rk, ex, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="no closed form"):
        simulate_exact(prob, mats, T, reactions=("sliding_floor",))
    with pytest.raises(ValueError, match="no constraint group"):
        simulate(prob, mats, T, reactions=("indenter",))


def test_relaxation_history_limits():
    """Closed-form limits: elastic G = E; Kelvin (C_vis = inf) E psi + C_ela psi'; a long hold of a
    Maxwell material relaxes to 0; a three-element step response G1 exp(-c t)."""
    t = np.array([0.5, 1.0, 2.0, 50.0])
    psi = RAMP
    np.testing.assert_allclose(relaxation_history(psi, "elastic", t, 2.0)[:, 0], 2.0 * np.minimum(t, 1.0))
    kel = relaxation_history(psi, "three_element", t, 2.0, 3.0, np.inf)[:, 0]
    np.testing.assert_allclose(kel, 2.0 * np.minimum(t, 1.0) + 3.0 * (t < 1.0))
    assert abs(relaxation_history(psi, "maxwell", t, 2.0, 0.0, 1.0)[-1, 0]) < 1e-20
    step = PiecewiseLinear((0.0,), (1.0,))
    E, Ce, Cv = 2.0, 3.0, 5.0
    got = relaxation_history(step, "three_element", t, E, Ce, Cv)[:, 0]
    np.testing.assert_allclose(got, E * Cv**2 / (Ce + Cv) ** 2 * np.exp(-E / (Ce + Cv) * t))


def test_dynamic_form_reaction_tends_to_the_static_one_for_a_slow_push():
    prob = block()
    slow = np.array([40.0])
    mats = material_batch("elastic", nu=NU, E=1.2e4)
    import dataclasses
    g = prob.schedule.phases[0][1].groups
    slow_push = dataclasses.replace(g[1], profile=PiecewiseLinear((0.0, 40.0), (0.0, 1.0)))
    prob = FEProblem(prob.mesh, D, 1000.0, ConstraintSchedule.always(g[0], slow_push))
    dyn = simulate(prob, mats, slow, form="dynamic", reactions=("push",)).reaction[0, 0, 0]
    static = -W * D * 1.2e4 * DEPTH / H / (1 - NU**2)
    assert abs(dyn / static - 1) < 2e-3
