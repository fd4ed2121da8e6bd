"""Speed against accuracy, where the methods fail, and how much model a scene needs.

``python run_sweep.py study`` runs every part on the ultrasonic weight scene at a
representative material point and writes PNG charts plus the numbers (JSON) under
``results/study/``:

* convergence: marker error against mesh size for both triangulations (time exact by
  the correspondence principle), against a Richardson-extrapolated reference; RK4's
  error against its step; the observed orders;
* speed/accuracy: marker error against time per sweep point for the mesh series, RK4 at
  several steps, scipy's BDF and Radau as peers, and the dynamic form; Pareto front and
  the data's reading step (0.5 mm) drawn;
* stability: measured critical RK4 step (bisection on divergence) against the engine's
  prediction across E, viscosity, density, CSM gain and mesh size, both forms;
* locking: marker error against nu -> 0.5 for both triangulations against a P2 reference
  (scikit-fem);
* stiffness: what the dynamic form would cost for realistic agar viscosities;
* the model choice: coarsest mesh within 0.1 mm, the form, the largest safe step; and the
  engine's own operating point for the default sweep (its checks' mesh and step, and its
  earlier choices) on the speed/accuracy chart.

Units: mm for marker errors, s for times, SI elsewhere.
"""
from __future__ import annotations

import json
import textwrap
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from kernels import (ConstraintSchedule, FEProblem, Load, material_batch, rectangle_mesh,
                     simulate, simulate_exact, stability, sliding_floor, edge_pressure_load)

from sweep.engine import EngineWarning
from sweep.engine.model import shipped
from sweep.plots import FLAG, OKABE_ITO, save_figure, series_style, set_titles, styled

ULTRASONIC = shipped("ultrasonic")
READING_STEP_MM = ULTRASONIC.reading_step_mm     # Table I is read at 0.5 mm steps
ERROR_BUDGET_MM = 0.1     # a fifth of the reading step: what the discretization may add


@dataclass(frozen=True)
class StudyPoint:
    """The material and hypotheses the study is run at (near the default sweep's best fit)."""

    E: float = 1.1e4          # Pa
    nu: float = 0.35
    C_ela: float = 3e4        # Pa s
    C_vis: float = 3e5        # Pa s
    marker_height_mm: float = 14.0
    offset_mm: float = 0.0

    def hyp(self, nx, ny, pattern):
        return ULTRASONIC.check(dict(nx=nx, ny=ny, pattern=pattern, marker_height_mm=self.marker_height_mm))

    def materials(self, n=1):
        return material_batch("three_element", E=np.full(n, self.E), nu=self.nu, C_ela=self.C_ela,
                              C_vis=self.C_vis)


def scene_problem(point: StudyPoint, nx, ny, pattern="union_jack"):
    hyp = point.hyp(nx, ny, pattern)
    base = ULTRASONIC.problem(hyp, point.offset_mm)
    prob = base.with_loads(list(base.loads) + ULTRASONIC.loads(hyp, [point.offset_mm], base.mesh))
    obs, _ = ULTRASONIC.observation(hyp, prob.mesh)
    return prob, obs, ULTRASONIC.t_out(hyp)


def _markers_mm(u_obs):
    return np.asarray(u_obs).reshape(-1, 2) * 1e3


def _timed(fn, min_time=0.05):
    """(result, seconds per call), repeating fn until min_time has passed."""
    n, t0 = 0, time.perf_counter()
    while True:
        out = fn()
        n += 1
        el = time.perf_counter() - t0
        if el >= min_time:
            return out, el / n


def observed_order(h, err):
    """Least-squares slope of log(err) against log(h)."""
    h, err = np.asarray(h, float), np.asarray(err, float)
    ok = err > 0
    return float(np.polyfit(np.log(h[ok]), np.log(err[ok]), 1)[0])


# --------------------------------------------------------------------------- convergence
MESH_LEVELS = ((12, 5), (24, 10), (48, 20), (96, 40))
REFERENCE_LEVELS = ((96, 40), (192, 80))


def mesh_convergence(point: StudyPoint, levels=MESH_LEVELS, ref_levels=REFERENCE_LEVELS,
                     patterns=("union_jack", "right")):
    """Marker displacement at 6 s (time exact) per mesh level and pattern, against a reference.

    The reference is the Richardson extrapolation of the two finest union-jack levels with
    the order observed on the series (P1: 2 expected). Returns a dict of arrays.
    """
    mats = point.materials()

    def markers(nx, ny, pattern):
        prob, obs, t = scene_problem(point, nx, ny, pattern)
        res, sec = _timed(lambda: simulate_exact(prob, mats, t, observe=obs))
        return _markers_mm(res.u[-1, :, 0]), sec, prob.mesh.h_max() * 1e3

    fine = [markers(nx, ny, "union_jack")[0] for nx, ny in ref_levels]
    out = {"levels": [list(l) for l in levels]}
    raw = {}
    for pat in patterns:
        raw[pat] = [markers(nx, ny, pat) for nx, ny in levels]
    # order from the union-jack series against the finest level, then Richardson
    finest = tuple(ref_levels[-1])
    uj = [r for lv, r in zip(levels, raw["union_jack"]) if tuple(lv) != finest]
    p = observed_order([r[2] for r in uj], [np.abs(r[0] - fine[-1]).max() for r in uj])
    p_use = p if 1.0 < p < 3.0 else 2.0
    ref = fine[-1] + (fine[-1] - fine[-2]) / (2.0**p_use - 1.0)
    out["reference_error_estimate_mm"] = float(np.abs(ref - fine[-1]).max())
    out["reference_order_used"] = p_use
    out["reference_mm"] = ref.tolist()
    for pat in patterns:
        h = [r[2] for r in raw[pat]]
        err = [float(np.abs(r[0] - ref).max()) for r in raw[pat]]
        out[pat] = dict(h_mm=h, max_error_mm=err, seconds_per_point=[r[1] for r in raw[pat]],
                        order=observed_order(h, err))
    return out


def time_convergence(point: StudyPoint, nx=24, ny=10, fractions=(0.9, 0.5, 0.25, 0.125, 0.0625),
                     batch=32):
    """RK4 (quasi-static) marker error against its step, against the exact-in-time solution."""
    prob, obs, t = scene_problem(point, nx, ny)
    mats = point.materials(batch)
    exact = _markers_mm(simulate_exact(prob, mats.take([0]), t, observe=obs).u[-1, :, 0])
    _, dt_lim, _, _ = stability(prob, mats.take([0]), "quasi_static", float(t[-1]))
    rows = []
    for fr in fractions:
        dt = fr * dt_lim[0]
        res, sec = _timed(lambda: simulate(prob, mats, t, dt=dt, observe=obs))
        rows.append(dict(fraction=fr, dt=dt, error_mm=float(np.abs(_markers_mm(res.u[-1, :, 0]) - exact).max()),
                         seconds_per_point=sec / batch, n_steps=int(res.n_steps[0])))
    ex, sec = _timed(lambda: simulate_exact(prob, mats, t, observe=obs))
    asym = [r for r in rows if r["fraction"] <= 0.25]
    return dict(dt_limit=float(dt_lim[0]), rk4=rows,
                order=observed_order([r["dt"] for r in asym], [r["error_mm"] for r in asym]),
                exact_seconds_per_point=sec / batch)


#: the default sweep's meshes over the project's history: the first (a check at the grid's middle
#: E), the second (its largest displacement, the ends of the offset only)
EARLIER_DEFAULT_LEVELS = {"first default": (24, 10), "previous default": (48, 20)}


def engine_operating_points(point: StudyPoint, conv, batch=32):
    """Where the engine runs the default sweep on the speed/accuracy chart: the mesh and RK4 step
    its checks choose for ``DEFAULT_SPEC`` (and its earlier choices), each timed at this point
    (RK4 at the chosen step fraction, batched) and measured against the mesh series' reference
    (so the error is the mesh's and the step's together)."""
    from sweep.engine.spec import DEFAULT_SPEC, validate_spec

    spec = validate_spec(DEFAULT_SPEC)
    now = (int(spec["hypotheses"]["nx"]), int(spec["hypotheses"]["ny"]))
    fraction = float(spec["step_fraction"])
    ref = np.asarray(conv["reference_mm"])
    levels = dict(EARLIER_DEFAULT_LEVELS, **{"now": now})
    mats = point.materials(batch)
    rows = []
    for name, (nx, ny) in levels.items():
        prob, obs, t = scene_problem(point, nx, ny)
        res, sec = _timed(lambda: simulate(prob, mats, t, safety=fraction, observe=obs))
        rows.append(dict(name=name, level=[nx, ny], fraction=fraction, seconds_per_point=sec / batch,
                         error_mm=float(np.abs(_markers_mm(res.u[-1, :, 0]) - ref).max())))
    return dict(rows=rows, mesh_reason=spec["mesh_reason"], dt_reason=spec["dt_reason"])


def peers(point: StudyPoint, nx=24, ny=10, rtols=(1e-3, 1e-5, 1e-7)):
    """scipy.integrate.solve_ivp (BDF, Radau) on the same quasi-static system, one point at a time.

    The right-hand side is the engine's own (kernels' jitted _rhs) so that only the
    integrator differs; the Jacobian is the constant matrix of the linear system, built
    once by applying the RHS to unit vectors and passed as sparse.
    """
    import scipy.sparse as sp
    from scipy.integrate import solve_ivp

    from kernels.integrators import QS_FLOW, Coefficients, Segment, _rhs
    from kernels.problem import BatchInputs, _ratio

    prob, obs, t = scene_problem(point, nx, ny)
    mats = point.materials()
    exact = _markers_mm(simulate_exact(prob, mats, t, observe=obs).u[-1, :, 0])
    k, eta, alpha, g, _ = mats.part_coefficients()
    _, _, _, om = stability(prob, mats, "quasi_static", float(t[-1]))
    n = prob.mesh.n_dofs

    def batch_of(P):
        rep = lambda a: np.ascontiguousarray(np.repeat(a, P, axis=-1))
        coef = Coefficients(rep(k), rep(eta), rep(alpha), rep(g), rep(eta[1]), rep(om))
        b = BatchInputs(prob, QS_FLOW, _ratio(eta[0, 0], eta[1, 0]), np.zeros(P, dtype=np.int64), coef)
        return b, b.phase(0), b.segment(0, 0.0)

    b1, (_, ph), seg = batch_of(1)

    def f(tt, y):
        Y = y.reshape(3, n, 1).copy()
        dY = np.empty_like(Y)
        _rhs(QS_FLOW, tt, Y, dY, ph, b1.coef, seg)
        return dY.ravel()

    N = 3 * n
    bI, (_, ph_I), seg_I = batch_of(N)
    Y = np.eye(N).reshape(3, n, N)
    dY = np.empty_like(Y)
    zero = Segment(*(np.zeros_like(a) for a in seg_I))
    _rhs(QS_FLOW, 0.0, Y, dY, ph_I, bI.coef, zero)
    jac = sp.csr_matrix(np.where(np.abs(dY.reshape(N, N)) > 0, dY.reshape(N, N), 0.0))
    rows = []
    for method in ("BDF", "Radau"):
        for rtol in rtols:
            def run():
                return solve_ivp(f, (0.0, float(t[-1])), np.zeros(N), method=method, rtol=rtol,
                                 atol=rtol * 1e-6, jac=jac, t_eval=[float(t[-1])])
            sol, sec = _timed(run, min_time=0.02)
            u = sol.y[:n, -1]
            rows.append(dict(method=method, rtol=rtol, seconds_per_point=sec,
                             error_mm=float(np.abs(_markers_mm(obs @ u) - exact).max()), nfev=int(sol.nfev)))
    return dict(rows=rows, jacobian_nnz=int(jac.nnz), n_state=N)


def dynamic_cost(point: StudyPoint, meshes=((12, 5), (24, 10)), budget_steps=200_000):
    """The dynamic form (eq. 9) of the same scene: stability limit, steps to 6 s, cost.

    Runs it where the step count is affordable (error against the quasi-static exact
    solution reported), otherwise estimates the cost from a measured step time.
    """
    out = []
    mats = point.materials()
    for nx, ny in meshes:
        prob, obs, t = scene_problem(point, nx, ny)
        _, dt_lim, rho, _ = stability(prob, mats, "dynamic", float(t[-1]))
        dt = 0.5 * dt_lim[0]
        steps = int(np.ceil(t[-1] / dt))
        _, sec = _timed(lambda: simulate(prob, mats, [200 * dt], form="dynamic", dt=dt, observe=obs),
                        min_time=0.05)
        row = dict(mesh=[nx, ny], dt_limit=float(dt_lim[0]), spectral_radius=float(rho[0]),
                   steps_to_6s=steps, seconds_per_step=sec / 200, estimated_seconds=sec / 200 * steps)
        if steps <= budget_steps:
            res, s = _timed(lambda: simulate(prob, mats, t, form="dynamic", dt=dt, observe=obs), 0.0)
            exact = _markers_mm(simulate_exact(prob, mats, t, observe=obs).u[-1, :, 0])
            row.update(ran=True, seconds=s, error_vs_quasi_static_mm=float(
                np.abs(_markers_mm(res.u[-1, :, 0]) - exact).max()))
        else:
            row.update(ran=False)
        out.append(row)
    return out


def stiffness_table(viscosities=(1e2, 1e3, 1e4), E=1.1e4, nx=30, ny=12):
    """Dynamic-form RK4 cost for realistic agar viscosities on a 2.5 mm mesh (SI units)."""
    rows = []
    for C in viscosities:
        point = StudyPoint(E=E, C_ela=C, C_vis=100 * C)
        prob, obs, t = scene_problem(point, nx, ny)
        mats = point.materials()
        _, dt_d, rho_d, _ = stability(prob, mats, "dynamic", float(t[-1]))
        _, dt_q, rho_q, _ = stability(prob, mats, "quasi_static", float(t[-1]))
        rows.append(dict(C_ela=C, C_vis=100 * C, dynamic_dt_limit=float(dt_d[0]),
                         dynamic_steps_to_6s=float(t[-1] / (0.5 * dt_d[0])),
                         quasi_static_dt_limit=float(dt_q[0]),
                         quasi_static_steps_to_6s=float(np.ceil(t[-1] / min(0.5 * dt_q[0], t[-1])))))
    return rows


# --------------------------------------------------------------------------- stability
def measured_critical_step(prob, mats, form, omega, t_growth_steps=600, lo=0.5, hi=1.6, iters=14):
    """Bisection on divergence for the RK4 step, as a multiple of the predicted limit."""
    _, dt_pred, _, _ = stability(prob, mats, form, 1.0, omega)

    def diverges(fr):
        dt = fr * dt_pred[0]
        r = simulate(prob, mats, [t_growth_steps * dt], form=form, dt=dt, omega=omega,
                     enforce_stability=False, on_unstable="flag", divergence_limit=1e6)
        return r.status[0] != "ok"

    a, b = lo, hi
    if diverges(a) or not diverges(b):
        return float(dt_pred[0]), float("nan")
    for _ in range(iters):
        m = 0.5 * (a + b)
        a, b = (a, m) if diverges(m) else (m, b)
    return float(dt_pred[0]), float(0.5 * (a + b) * dt_pred[0])


def stability_study():
    """Predicted against measured critical steps across material, density, CSM gain and mesh."""
    cases = []
    base = dict(E=1e4, C_ela=50.0, C_vis=5e3, rho=1185.0, omega=None, nx=6, ny=3)
    variants = [{}, dict(E=4e4), dict(E=2.5e3), dict(C_ela=500.0), dict(C_ela=5.0), dict(rho=4 * 1185.0),
                dict(omega=2e3), dict(omega=20.0), dict(nx=12, ny=5)]
    for form in ("dynamic", "quasi_static"):
        for v in variants:
            c = {**base, **v}
            mesh = rectangle_mesh(0.075, 0.03, c["nx"], c["ny"], "union_jack")
            f = edge_pressure_load(mesh, 0.075, 0.0, 0.075, 100.0)
            prob = FEProblem(mesh, 0.075, c["rho"], ConstraintSchedule.always(sliding_floor(mesh)),
                             [Load("p", f)])
            mats = material_batch("three_element", E=c["E"], nu=0.35, C_ela=c["C_ela"], C_vis=c["C_vis"])
            om = c["omega"]
            pred, meas = measured_critical_step(prob, mats, form, om)
            cases.append(dict(form=form, variant=v or {"base": True}, predicted_dt=pred, measured_dt=meas))
    return cases


# --------------------------------------------------------------------------- locking
def locking_study(nus=(0.3, 0.4, 0.45, 0.48, 0.49, 0.495, 0.499), nx=24, ny=10):
    """Elastic marker displacement error of P1 (both patterns) against scikit-fem P2, nu -> 0.5.

    The same plane-strain scene (sliding floor, pressure over the 40 mm chord, E = 1.1e4 Pa);
    P2 on a 2x finer mesh is the locking-free reference (quadratic elements do not lock in
    this range). Errors in mm.
    """
    import skfem
    from skfem.models.elasticity import linear_elasticity

    rows = []
    for nu in nus:
        row = dict(nu=nu)
        pt = StudyPoint(nu=nu)
        mats = material_batch("elastic", E=pt.E, nu=nu)
        for pat in ("union_jack", "right"):
            prob, obs, t = scene_problem(pt, nx, ny, pat)
            row[pat] = _markers_mm(simulate(prob, mats, t, observe=obs).u[-1, :, 0])
        row["p2"] = _p2_reference(pt, nu, 2 * nx, 2 * ny, skfem, linear_elasticity)
        for pat in ("union_jack", "right"):
            row[f"{pat}_error_mm"] = float(np.abs(row[pat] - row["p2"]).max())
            row[pat] = row[pat].tolist()
        row["p2"] = row["p2"].tolist()
        rows.append(row)
    return rows


def _p2_reference(point, nu, nx, ny, skfem, linear_elasticity):
    """Static elastic marker displacements (mm) with P2 triangles (scikit-fem), same scene."""
    from kernels import lame_parameters

    hyp = point.hyp(nx, ny, "union_jack")
    W, H, D = ULTRASONIC._geometry()
    mesh = rectangle_mesh(W, H, nx, ny, "union_jack")
    m = skfem.MeshTri(mesh.nodes.T.copy(), mesh.tris.T.copy())
    e = skfem.ElementVector(skfem.ElementTriP2())
    basis = skfem.Basis(m, e)
    lam, mu = lame_parameters(point.E, nu)
    K = D * skfem.asm(linear_elasticity(float(lam), float(mu)), basis)
    (weight,) = (ld for ld in ULTRASONIC.scene.loads if ld["kind"] == "weight")
    p, R = ULTRASONIC._weight_pressure(weight, hyp)
    xc = W / 2 + point.offset_mm * 1e-3
    fb = skfem.FacetBasis(m, e, facets=m.facets_satisfying(lambda x: np.isclose(x[1], H)))

    @skfem.LinearForm
    def traction(v, w):
        x = w.x[0]
        return -D * p * ((x >= xc - R) & (x <= xc + R)) * v[1]

    f = skfem.asm(traction, fb)
    dofs_y = basis.get_dofs(lambda x: np.isclose(x[1], 0.0)).all("u^2")
    # x pin at the bottom centre node (as the engine's sliding floor)
    pin = m.nodes_satisfying(lambda x: np.isclose(x[1], 0.0) & np.isclose(x[0], W / 2))
    centre = basis.get_dofs(nodes=pin).all("u^1")
    assert centre.size == 1
    D_ = np.concatenate([dofs_y, centre])
    u = skfem.solve(*skfem.condense(K, f, D=D_))
    pts = ULTRASONIC.marker_positions(hyp)
    val = basis.probes(pts.T) @ u          # stacked by component: x of every point, then y
    n = pts.shape[0]
    return np.column_stack([val[:n], val[n:]]) * 1e3


# --------------------------------------------------------------------------- choice
def choose_model(conv, tconv, point: StudyPoint = StudyPoint()):
    """The coarsest mesh within the error budget, the form, the largest safe step (with reasons)."""
    from sweep.engine.choices import choose_form

    # the engine's own choice for a sweep of this one point (all markers compared, the
    # spec's default step limit and RK4 step fraction)
    values = {"E": [point.E], "nu": [point.nu], "C_ela": [point.C_ela], "C_vis": [point.C_vis],
              "offset_mm": [point.offset_mm]}
    fixed = point.hyp(*ULTRASONIC.mesh_levels[0], "union_jack")
    form, form_reason = choose_form(ULTRASONIC, "three_element", values, fixed,
                                    np.ones(len(ULTRASONIC.labels()), bool), 200_000, 0.25)
    uj = conv["union_jack"]
    ok = [i for i, e in enumerate(uj["max_error_mm"]) if e <= ERROR_BUDGET_MM]
    level = conv["levels"][ok[0]] if ok else conv["levels"][-1]
    safe = [r for r in tconv["rk4"] if r["error_mm"] <= 0.1 * ERROR_BUDGET_MM]
    dt = max(r["dt"] for r in safe) if safe else min(r["dt"] for r in tconv["rk4"])
    return dict(
        mesh=level, pattern="union_jack",
        mesh_reason=(f"coarsest level whose marker error {uj['max_error_mm'][ok[0]]:.3f} mm <= "
                     f"{ERROR_BUDGET_MM} mm" if ok else "no level met the budget: finest used"),
        form=form, form_reason=form_reason,
        dt=dt, dt_reason=f"largest tested step stable and within {0.1 * ERROR_BUDGET_MM} mm of the exact-in-time "
                         f"solution ({dt / tconv['dt_limit']:.3g} of the stability limit)")


# --------------------------------------------------------------------------- report
def _pareto(points):
    """Indices of non-dominated (time, error) pairs."""
    idx = []
    for i, (t, e) in enumerate(points):
        if not any((t2 <= t and e2 <= e) and (t2 < t or e2 < e) for t2, e2 in points):
            idx.append(i)
    return idx


def _wrap(label, width=46):
    return "\n".join(textwrap.wrap(label, width))


def _sci(v: float) -> str:
    """3e4, not 3e+04."""
    m, e = f"{v:.1e}".split("e")
    return f"{float(m):g}e{int(e)}"


def _point_words(point: StudyPoint) -> str:
    return (f"E {point.E / 1e3:g} kPa, nu {point.nu:g}, C_ela {_sci(point.C_ela)} Pa s, C_vis {_sci(point.C_vis)} Pa s, "
            f"marker height {point.marker_height_mm:g} mm")


#: reference lines: the data's reading step and the discretization's error budget (black, two styles)
REFERENCE = dict(color=OKABE_ITO["black"], lw=1.0)


@styled
def plot_speed_accuracy(conv, tconv, peer, dyn, png, engine=None, point: StudyPoint = StudyPoint()):
    """Marker error against time per sweep point: the mesh series (time exact), RK4's steps,
    scipy's BDF and Radau, the dynamic form (run, or its estimated cost where it is not), the
    Pareto front, and the engine's own operating point for the default sweep."""
    fig = Figure(figsize=(10.5, 6.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    series = []
    for pat in ("union_jack", "right"):
        d = conv[pat]
        series.append((f"mesh refinement, {pat} triangles (time exact): mesh error", d["seconds_per_point"],
                       d["max_error_mm"]))
    series.append(("RK4 quasi-static (24 x 10), steps 0.06-0.9 of its limit: time error only",
                   [r["seconds_per_point"] for r in tconv["rk4"]], [r["error_mm"] for r in tconv["rk4"]]))
    for m in ("BDF", "Radau"):
        rows = [r for r in peer["rows"] if r["method"] == m]
        series.append((f"scipy solve_ivp {m} (24 x 10), rtol 1e-3 to 1e-7: time error only",
                       [r["seconds_per_point"] for r in rows], [max(r["error_mm"], 1e-12) for r in rows]))
    for r in dyn:
        lab = f"dynamic RK4 {r['mesh'][0]} x {r['mesh'][1]}"
        if r.get("ran"):
            series.append((lab, [r["seconds"]], [r["error_vs_quasi_static_mm"]]))
        else:     # not run: only its cost is known, so it is drawn as a time, not a point (flagged)
            ax.axvline(r["estimated_seconds"], color=FLAG, ls="-." if r["mesh"][0] > 12 else ":", lw=1.4,
                       label=_wrap(f"{lab}: estimated time per point (not run, error not measured)"))
    allpts = []
    for i, (lab, t, e) in enumerate(series):
        st = series_style(i)
        ax.loglog(t, e, color=st["color"], ls=st["ls"] if len(t) > 1 else "none", marker=st["marker"], ms=6,
                  label=_wrap(lab))
        allpts += list(zip(t, e))
    par = _pareto(allpts)
    pts = sorted(allpts[i] for i in par)
    ax.loglog([p[0] for p in pts], [p[1] for p in pts], ":", color="0.35", lw=2.5,
              label="Pareto front of the points drawn")
    if engine:       # the engine's own operating point for the default sweep, and where it was
        rows = engine["rows"]
        ax.loglog([r["seconds_per_point"] for r in rows], [r["error_mm"] for r in rows], "-", color="0.5", lw=1,
                  zorder=2)
        for r, mk in zip(rows, ("X", "P", "*")):
            ax.loglog([r["seconds_per_point"]], [r["error_mm"]], mk, ms=13, mec="k", color=OKABE_ITO["yellow"],
                      zorder=5, label=_wrap(f"engine, default sweep ({r['name']}): {r['level'][0]} x "
                                            f"{r['level'][1]}, RK4 at {r['fraction']:g} of its limit: mesh + "
                                            "time error"))
    ax.axhline(READING_STEP_MM, ls="-", **REFERENCE, label=f"Table I reading step {READING_STEP_MM} mm")
    ax.axhline(ERROR_BUDGET_MM, ls="--", **REFERENCE, label=f"error budget {ERROR_BUDGET_MM} mm")
    ax.set_xlabel("time per sweep point (s)")
    ax.set_ylabel("largest marker error at 6 s (mm)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, frameon=False)
    ax.grid(alpha=0.3, which="both")
    set_titles(fig, "Speed against accuracy of the solvers",
               f"scene ultrasonic, three_element model at {_point_words(point)}; each method's error against "
               "its own converged reference")
    return save_figure(fig, png, dpi=120, bbox_inches="tight")


@styled
def plot_stability(cases, png):
    """Measured critical RK4 step against the engine's prediction, both forms."""
    fig = Figure(figsize=(6.5, 5.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for i, (form, words) in enumerate((("dynamic", "dynamic form"), ("quasi_static", "quasi-static form"))):
        st = series_style(i)
        c = [x for x in cases if x["form"] == form and np.isfinite(x["measured_dt"])]
        ax.loglog([x["predicted_dt"] for x in c], [x["measured_dt"] for x in c], ls="none", marker=st["marker"],
                  color=st["color"], ms=7, mfc="none", mew=1.5, label=words)
    lim = [min(x["predicted_dt"] for x in cases) / 2, max(x["predicted_dt"] for x in cases) * 2]
    ax.loglog(lim, lim, "-", color=OKABE_ITO["black"], lw=0.8, label="measured = predicted")
    ax.set_xlabel("predicted RK4 step limit (s)")
    ax.set_ylabel("measured critical step (s)")
    ax.legend(loc="best")
    ax.grid(alpha=0.3, which="both")
    set_titles(fig, "RK4 stability: measured against predicted step",
               "three_element material on the 75 x 30 mm block (union_jack mesh, sliding floor), varied in E, "
               "viscosity, density, CSM gain and mesh size")
    return save_figure(fig, png, dpi=120)


@styled
def plot_locking(rows, png, nx=24, ny=10):
    """Marker error of linear triangles (both patterns) against a P2 reference as nu -> 0.5."""
    fig = Figure(figsize=(6.5, 5.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    x = [0.5 - r["nu"] for r in rows]
    for i, pat in enumerate(("union_jack", "right")):
        ax.loglog(x, [r[f"{pat}_error_mm"] for r in rows], **series_style(i), label=f"P1, {pat} triangles")
    ax.axhline(ERROR_BUDGET_MM, ls="--", **REFERENCE, label=f"error budget {ERROR_BUDGET_MM} mm")
    ax.invert_xaxis()
    ax.set_xlabel("0.5 - nu (Poisson's ratio; right: nearly incompressible)")
    ax.set_ylabel("largest marker error against P2 (mm)")
    ax.legend(loc="best")
    ax.grid(alpha=0.3, which="both")
    set_titles(fig, "Volumetric locking of linear triangles",
               f"scene ultrasonic, elastic model at E {StudyPoint().E / 1e3:g} kPa, {nx} x {ny} mesh, against P2 "
               "elements on a mesh twice as fine (scikit-fem)")
    return save_figure(fig, png, dpi=120)


def run_study(out_dir="results/study", quick=False) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    point = StudyPoint()
    levels = MESH_LEVELS[:3] if quick else MESH_LEVELS
    ref = ((48, 20), (96, 40)) if quick else REFERENCE_LEVELS
    conv = mesh_convergence(point, levels, ref)
    tconv = time_convergence(point)
    peer = peers(point, rtols=(1e-3, 1e-6) if quick else (1e-3, 1e-5, 1e-7))
    dyn = dynamic_cost(point, meshes=((12, 5),) if quick else ((12, 5), (24, 10)))
    stiff = stiffness_table()
    stab = stability_study() if not quick else []
    try:
        lock = locking_study(nus=(0.3, 0.45, 0.49, 0.499) if quick else
                             (0.3, 0.4, 0.45, 0.48, 0.49, 0.495, 0.499))
    except ImportError:      # scikit-fem (the P2 reference) comes with the test extra
        lock = []
        warnings.warn("locking study skipped: scikit-fem is not installed (pip install -e '.[test]')",
                      EngineWarning, stacklevel=2)
    choice = choose_model(conv, tconv, point)
    engine = engine_operating_points(point, conv, batch=4 if quick else 32)
    report = dict(point=point.__dict__, convergence=conv, time=tconv, peers=peer, dynamic=dyn,
                  stiffness=stiff, stability=stab, locking=lock, choice=choice, engine=engine)
    (out_dir / "study.json").write_text(json.dumps(report, indent=1, default=float))
    plot_speed_accuracy(conv, tconv, peer, dyn, out_dir / "speed_accuracy.png", engine, point)
    if stab:
        plot_stability(stab, out_dir / "stability.png")
    if lock:
        plot_locking(lock, out_dir / "locking.png")
    return report
