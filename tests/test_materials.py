"""Material models against closed-form homogeneous creep and recovery (plane strain).

A block on a frictionless floor under a uniform pressure p on its top is in a
homogeneous state that P1 elements represent exactly, so with equal Poisson
ratios eps_yy(t) = -p (1 - nu^2) J(t) and eps_xx(t) = p nu (1 + nu) J(t); a load
removed at t1 gives J(t) - J(t - t1) by superposition. What remains is the time
integrator's error.
"""
import numpy as np
import pytest

from kernels import (ConstraintSchedule, FEProblem, Load, PiecewiseLinear, creep_compliance,
                     edge_pressure_load, material_batch, rectangle_mesh, simulate, sliding_floor)

W, H, THICK, RHO, P, NU = 0.04, 0.02, 0.075, 1185.0, 800.0, 0.3
CASES = [
    ("elastic", dict(E=1.5e4)),
    ("maxwell", dict(E=1.5e4, C=4e4)),
    ("three_element", dict(E=1.5e4, C_ela=6e3, C_vis=5e4)),
]


def block(profile, nx=4, ny=2, pattern="union_jack"):
    mesh = rectangle_mesh(W, H, nx, ny, pattern)
    f = edge_pressure_load(mesh, THICK, 0.0, W, P)
    return mesh, FEProblem(mesh, THICK, RHO, ConstraintSchedule.always(sliding_floor(mesh)),
                           [Load("pressure", f, profile)])


def strains(mesh, u):
    """eps_xx, eps_yy (n_t,) from the displacement of the top-right corner node."""
    top = mesh.boundary_nodes("top")
    right = top[-1]
    x0 = 0.5 * W   # the sliding floor's x pin sits at the centre
    return u[:, 2 * right] / (mesh.nodes[right, 0] - x0), u[:, 2 * right + 1] / H


def exact(model, kw, t, t_off=None):
    E = kw["E"]
    C_ela = kw.get("C_ela", 0.0)
    C_vis = kw.get("C", kw.get("C_vis", np.inf))
    J = creep_compliance(model, t, E, C_ela, C_vis)
    if t_off is not None:
        late = t >= t_off
        J = J - np.where(late, creep_compliance(model, np.maximum(t - t_off, 0), E, C_ela, C_vis), 0)
    return P * NU * (1 + NU) * J, -P * (1 - NU**2) * J


@pytest.mark.parametrize("model,kw", CASES)
@pytest.mark.parametrize("pattern", ["right", "union_jack"])
def test_quasi_static_creep_matches_closed_form(model, kw, pattern):
    mesh, prob = block(PiecewiseLinear.constant(1.0), pattern=pattern)
    t = np.linspace(0.0, 6.0, 13)
    res = simulate(prob, material_batch(model, nu=NU, **kw), t, dt=0.01)
    exx, eyy = strains(mesh, res.u[:, :, 0])
    ex_xx, ex_yy = exact(model, kw, t)
    scale = np.abs(ex_yy).max()
    assert np.abs(eyy - ex_yy).max() <= 1e-9 * scale
    assert np.abs(exx - ex_xx).max() <= 1e-9 * scale
    # homogeneous: every top node moves down by the same amount
    top = mesh.boundary_nodes("top")
    uy = res.u[-1, 2 * top + 1, 0]
    assert np.ptp(uy) <= 1e-12 * np.abs(uy).max()


@pytest.mark.parametrize("model,kw", CASES[1:])
def test_quasi_static_creep_at_a_negative_poisson_ratio(model, kw):
    """nu = -0.2: the lambda part's Lame pairs are negative (s = c1 + c2 < 0), and its constants are the same
    ratios as the mu part's. The block's creep is still -p (1 - nu^2) J(t). (A test of nu = 0's empty part
    once zeroed every part with s <= 0, which made the Maxwell block 51 % and the three-element block 17 %
    off here.)"""
    nu = -0.2
    mesh, prob = block(PiecewiseLinear.constant(1.0))
    t = np.linspace(0.0, 6.0, 13)
    res = simulate(prob, material_batch(model, nu=nu, **kw), t, dt=0.01)
    _, eyy = strains(mesh, res.u[:, :, 0])
    J = creep_compliance(model, t, kw["E"], kw.get("C_ela", 0.0), kw.get("C", kw.get("C_vis", np.inf)))
    ex = -P * (1 - nu ** 2) * J
    assert np.abs(eyy - ex).max() <= 1e-9 * np.abs(ex).max()


@pytest.mark.parametrize("model,kw", CASES)
def test_quasi_static_recovery_matches_superposition(model, kw):
    t_off = 3.0
    mesh, prob = block(PiecewiseLinear.box(t_off))
    t = np.linspace(0.0, 8.0, 17)
    res = simulate(prob, material_batch(model, nu=NU, **kw), t, dt=0.01)
    exx, eyy = strains(mesh, res.u[:, :, 0])
    ex_xx, ex_yy = exact(model, kw, t, t_off)
    assert np.abs(eyy - ex_yy).max() <= 1e-9 * np.abs(ex_yy).max()
    # the physics the paper describes: elastic recovers fully, Maxwell keeps its flow,
    # three-element recovers its Voigt part only
    final = eyy[-1] / np.abs(eyy).max()
    if model == "elastic":
        assert abs(final) < 1e-12
    elif model == "maxwell":
        assert final < -0.5
    else:
        # left after recovery: the series dashpot's flow, plus a Voigt remainder that has
        # decayed as exp(-E (t - t_off) / C_ela) = exp(-12.5) by t = 8 s
        flow = -P * (1 - NU**2) * t_off / kw["C_vis"] / np.abs(eyy).max()
        assert np.isclose(final, flow, rtol=1e-4)


def test_pure_plastic_flow_E0_and_voigt_limit():
    """E = 0: two dashpots in series, strain grows linearly and nothing recovers.
    C_vis = inf: Voigt solid, creep saturates at p(1-nu^2)/E and recovers fully."""
    t_off = 2.0
    mesh, prob = block(PiecewiseLinear.box(t_off))
    t = np.linspace(0, 6, 13)
    flow = simulate(prob, material_batch("three_element", E=0.0, C_ela=3e4, C_vis=6e4, nu=NU), t, dt=0.05)
    _, eyy = strains(mesh, flow.u[:, :, 0])
    rate = -P * (1 - NU**2) * (1 / 3e4 + 1 / 6e4)
    np.testing.assert_allclose(eyy[t <= t_off], rate * t[t <= t_off], rtol=1e-10)
    np.testing.assert_allclose(eyy[t >= t_off], rate * t_off, rtol=1e-10)

    voigt = simulate(prob, material_batch("three_element", E=1.5e4, C_ela=6e3, C_vis=np.inf, nu=NU),
                     np.linspace(0, 6, 13), dt=0.01)
    _, eyy = strains(mesh, voigt.u[:, :, 0])
    J = (1 - np.exp(-1.5e4 * t / 6e3)) / 1.5e4
    J = J - np.where(t >= t_off, (1 - np.exp(-1.5e4 * np.maximum(t - t_off, 0) / 6e3)) / 1.5e4, 0)
    np.testing.assert_allclose(eyy, -P * (1 - NU**2) * J, atol=1e-9 * P / 1.5e4)
    assert abs(eyy[-1]) < 0.01 * np.abs(eyy).max()


def test_three_element_with_C_ela_zero_is_maxwell():
    mesh, prob = block(PiecewiseLinear.box(2.0))
    t = np.linspace(0, 5, 11)
    a = simulate(prob, material_batch("three_element", E=1.5e4, C_ela=0.0, C_vis=4e4, nu=NU), t, dt=0.05)
    b = simulate(prob, material_batch("maxwell", E=1.5e4, C=4e4, nu=NU), t, dt=0.05)
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-14)


def test_unequal_poisson_ratios_run_and_differ():
    """nu_vis != nu_ela breaks the correspondence with the 1D law: lateral strain then
    evolves differently from the vertical one, while at t -> 0+ the response is still
    that of the Voigt dashpots (no instantaneous jump)."""
    mesh, prob = block(PiecewiseLinear.constant(1.0))
    t = np.linspace(0, 4, 9)
    same = simulate(prob, material_batch("three_element", E=1.5e4, C_ela=6e3, C_vis=5e4, nu=NU), t, dt=0.01)
    diff = simulate(prob, material_batch("three_element", E=1.5e4, C_ela=6e3, C_vis=5e4, nu=NU,
                                         nu_vis1=0.45, nu_vis2=0.1), t, dt=0.01)
    exx_s, eyy_s = strains(mesh, same.u[:, :, 0])
    exx_d, eyy_d = strains(mesh, diff.u[:, :, 0])
    assert np.all(np.isfinite(exx_d)) and abs(eyy_d[0]) < 1e-14
    ratio_s = exx_s[1:] / eyy_s[1:]
    ratio_d = exx_d[1:] / eyy_d[1:]
    assert np.ptp(ratio_s) < 1e-9                 # equal nu: strain ratio fixed at -nu/(1-nu)
    assert np.isclose(ratio_s[0], -NU / (1 - NU), rtol=1e-9)
    assert np.ptp(ratio_d) > 1e-3                 # unequal: the ratio evolves in time


def test_dynamic_form_approaches_quasi_static_for_slow_loading():
    """Ramping the pressure over T_r >> the lowest elastic period, the inertial
    (dynamic) solution tends to the quasi-static one, the gap shrinking with T_r."""
    gaps = []
    for T_r in (0.5, 2.0, 8.0):
        mesh, prob = block(PiecewiseLinear.ramp_hold(T_r))
        t = np.array([T_r, 1.25 * T_r])
        mat = material_batch("three_element", E=1.5e4, C_ela=20.0, C_vis=1e5, nu=NU)
        dyn = simulate(prob, mat, t, form="dynamic")
        qs = simulate(prob, mat, t, form="quasi_static")
        gaps.append(np.abs(dyn.u - qs.u).max() / np.abs(qs.u).max())
    assert gaps[0] > gaps[1] > gaps[2]
    assert gaps[2] < 0.02


def test_material_validation_names_field_and_range():
    with pytest.raises(ValueError, match="nu = 0.5 >= 0.5: an incompressible"):
        material_batch("elastic", E=1.0, nu=0.5)
    with pytest.raises(ValueError, match="nu .* must be > -1"):
        material_batch("elastic", E=1.0, nu=-1.0)
    with pytest.raises(ValueError, match="E must be > 0"):
        material_batch("elastic", E=0.0, nu=0.3)
    with pytest.raises(ValueError, match="E must be > 0"):
        material_batch("maxwell", E=-1.0, C=1.0, nu=0.3)
    with pytest.raises(ValueError, match="C_ela must be >= 0"):
        material_batch("three_element", E=1.0, C_ela=-1.0, C_vis=1.0, nu=0.3)
    with pytest.raises(ValueError, match="C_vis must be > 0"):
        material_batch("three_element", E=1.0, C_ela=1.0, C_vis=0.0, nu=0.3)
    with pytest.raises(ValueError, match="E must be finite"):
        material_batch("elastic", E=np.nan, nu=0.3)
    with pytest.raises(ValueError, match="nu must be finite"):
        material_batch("elastic", E=1.0, nu=np.inf)
    with pytest.raises(ValueError, match="model must be one of"):
        material_batch("kelvin", E=1.0, nu=0.3)


def test_short_retardation_limit_approaches_maxwell_and_stiff_limits_are_refused():
    """C_ela -> 0: the three-element response tends to the Maxwell one (the gap shrinks
    with the retardation time C_ela / E); a Maxwell relaxation time far below the run's
    length is refused with the step count, never run for hours."""
    mesh, prob = block(PiecewiseLinear.constant(1.0))
    t = np.array([1.0, 2.0])
    mx = simulate(prob, material_batch("maxwell", E=1.5e4, C=4e4, nu=NU), t).u
    gaps = []
    for tau in (1e-1, 1e-2, 1e-3):
        te = simulate(prob, material_batch("three_element", E=1.5e4, C_ela=1.5e4 * tau, C_vis=4e4, nu=NU),
                      t).u
        gaps.append(np.abs(te - mx).max() / np.abs(mx).max())
    # the gap is the Voigt transient ~exp(-t / tau): visible at tau = 0.1 s (e^-10 at 1 s, plus
    # RK4's error on it), gone to round-off for tau <= 0.01 s
    assert 1e-6 < gaps[0] < 1e-4
    assert gaps[1] < 1e-12 and gaps[2] < 1e-12
    with pytest.raises(ValueError, match="would need about .* RK4 steps"):
        simulate(prob, material_batch("maxwell", E=1.5e4, C=1e-4, nu=NU), t, max_steps=100_000)


def test_the_vectorised_fault_mask_refuses_exactly_what_material_batch_refuses():
    from kernels import material_faults

    rng = np.random.default_rng(3)
    pool = np.array([-1.0, 0.0, 1e-3, 5e3, 1e5, np.inf, -np.inf, np.nan])
    nus = np.array([-1.0, -0.99, 0.0, 0.3, 0.4999, 0.5, 0.7, np.nan])
    for model in ("elastic", "maxwell", "three_element"):
        for _ in range(300):
            E, Ce, Cv, C = rng.choice(pool, 4)
            nu = rng.choice(nus)
            kw = dict(C=C) if model == "maxwell" else dict(C_ela=Ce, C_vis=Cv) if model == "three_element" else {}
            try:
                material_batch(model, E=E, nu=nu, **kw)
                refused = False
            except ValueError:
                refused = True
            assert bool(material_faults(model, E=E, nu=nu, **kw)[0]) == refused, (model, E, nu, kw)
