"""Exact quasi-static response by the correspondence principle, where a scene qualifies.

With one Poisson ratio for every element of the model (nu_ela = nu_vis1 = nu_vis2),
all stiffness and viscosity matrices are scalar multiples of one unit matrix
K1 = J^mu + r J^lambda, and the quasi-static equilibrium with constraints A^T u = b(t)
reads, with G the 1D relaxation modulus (Pa) and * d the Stieltjes convolution in time,

    K1 (G * du)(t) + A lam(t) = f(t),     A^T u(t) = b(t).

Convolving both with the creep compliance J (1/Pa; J * dG = 1 for t > 0) and naming
Lam = J * d lam (causal: zero while lam is) gives, at every instant,

    K1 u(t) + A Lam(t) = sum_l f0_l H_l(t),   A^T u(t) = sum_g b0_g psi_g(t),
    H_l(t) = int_0^t J(t - s) d phi_l(s),

a static KKT system whose right-hand side is known in closed form. So

    u(t) = sum_l u1_l H_l(t) + sum_g v_g psi_g(t),

u1_l the static displacement at E = 1 Pa under load l's f0 with the targets held at 0
(force control: Boltzmann superposition of the 1D creep law), v_g the static displacement
of group g's prescribed displacement b0_g with no force (displacement control: the free
nodes follow the *elastic* solution of the current prescribed displacements at every
instant, whatever E and the viscosities; only nu moves them).

The step from lam to Lam needs lam's history: a constraint added at t_k has lam = Lam = 0
before t_k, so a set that only grows keeps the form (the phase's own KKT system from t_k on).
A constraint released at t1 (a lifted indenter) has lam = 0 after t1 but not Lam: the
material remembers the forces it carried. With one release (two phases, the second's
constraints a subset of the first's), that memory is known in closed form too. Before t1
every component c of the response (a load, with chi_c = H_l; a prescribed group, with
chi_c = psi_g) has released multipliers Lam_r = chi_c(t) mu_c,r (mu_c,r from the phase-0
static solve), so lam_r = mu_c,r (G * d chi_c), cut to 0 at t1, and after it

    Lam_r(t) = mu_c,r phi_c(t),   phi_c = J * d(cut_t1(G * d chi_c)),

the 1D model's strain under the strain history chi_c until t1 and no stress after
(:func:`release_strain`; for a load, G * d H_l is its profile, so phi_c is H of the profile
cut at t1). From t1 on, the released constraints' memory is a force A_r mu_c,r phi_c(t) on the
second phase's system: one more static solve per component, z_c, and

    u(t) = sum_l u1_l' H_l(t) + sum_g v_g' psi_g(t) + sum_c z_c phi_c(t)   (t >= t1),

primes for the second phase's static fields. The form fails for more than one release (or a
release and an addition), for unequal Poisson ratios, for the dynamic form (inertia), and for a
three-element material whose prescribed displacement jumps before its release (no
instantaneous elasticity: an impulse); :func:`correspondence_applies` says which. It is a
test oracle for the RK4 forms and, for qualifying scenes, an exact fast path: one static KKT
solve per load and per prescribed group, then closed-form time functions.
"""
from __future__ import annotations

import numpy as np

from .materials import MaterialBatch, creep_compliance
from .problem import FEProblem, SimulationResult, _ratio


def creep_compliance_integral(model: str, tau, E, C_ela=0.0, C_vis=np.inf):
    """I(tau) = int_0^tau J(s) ds (s/Pa), the response to a unit-rate load ramp."""
    tau = np.asarray(tau, dtype=np.float64)
    E, C_ela, C_vis = (np.asarray(x, dtype=np.float64) for x in (E, C_ela, C_vis))
    with np.errstate(divide="ignore", invalid="ignore"):
        flow = np.where(np.isfinite(C_vis), 0.5 * tau**2 / C_vis, 0.0)
        if model == "elastic":
            return tau / E
        if model == "maxwell":
            return tau / E + flow
        Ce = np.where(C_ela > 0, C_ela, 1.0)
        Ep = np.where(E > 0, E, 1.0)
        voigt = np.where(E == 0, 0.5 * tau**2 / Ce,
                         np.where(C_ela == 0, tau / Ep,
                                  (tau + (Ce / Ep) * np.expm1(-Ep * tau / Ce)) / Ep))
    return voigt + flow


def correspondence_applies(problem: FEProblem, materials: MaterialBatch, form: str):
    """(True, case) if the exact path is valid for every point, else (False, reason).

    ``case`` names what it solves: 'force control', 'displacement control' or 'force and
    displacement control' (both act)."""
    if form != "quasi_static":
        return False, "the dynamic form has inertia: no correspondence with the 1D creep law"
    phases = problem.schedule.phases
    release = _release(problem.schedule)
    if release is None:
        for (_, before), (t1, after) in zip(phases, phases[1:]):
            gone = [g.name for g in before.groups if not any(g is h for h in after.groups)]
            if gone:
                return False, (f"constraints {gone} are released at t = {t1:g} s while others are added or "
                               "released at other times: only one release, or a set that only grows, has "
                               "the closed form")
    elif materials.model == "three_element":
        jumps = [g.name for g in phases[0][1].groups if np.any(g.b0 != 0) and _jumps(g.profile, release[0])]
        if jumps:
            return False, (f"prescribed displacement {jumps} jumps before its release: the three-element "
                           "material (no instantaneous elasticity) takes an impulse there")
    if not (np.array_equal(materials.nu_ela, materials.nu_vis1)
            and np.array_equal(materials.nu_ela, materials.nu_vis2)):
        return False, "unequal Poisson ratios of spring and dashpots"
    pushed = any(np.any(g.b0 != 0) for _, cs in phases for g in cs.groups)
    if not problem.loads and not pushed:
        return False, "no loads and no prescribed displacement: nothing moves"
    case = ("force and displacement control" if problem.loads and pushed else
            "displacement control" if pushed else "force control")
    return True, case + (", released" if release is not None else "")


def _release(schedule):
    """(t1, released groups) where the schedule is one release: two phases, the second's groups a
    strict subset of the first's (by identity); else None."""
    phases = schedule.phases
    if len(phases) != 2:
        return None
    (_, first), (t1, second) = phases
    if not all(any(g is h for h in first.groups) for g in second.groups):
        return None
    gone = [g for g in first.groups if not any(g is h for h in second.groups)]
    return (float(t1), gone) if gone else None


def _left(profile, t):
    """The profile's value just before t (its left limit)."""
    tt, vv = profile.times, profile.values
    k = int(np.searchsorted(tt, t, side="left")) - 1
    if k < 0:
        return 0.0 if t <= 0 else float(vv[0])
    if k >= len(tt) - 1:
        return float(vv[-1])
    return float(vv[k] + (t - tt[k]) * (vv[k + 1] - vv[k]) / (tt[k + 1] - tt[k]))


def _jumps(profile, t1) -> bool:
    """Does the profile jump on [0, t1) (a value at t = 0 other than 0 is a jump from rest)?"""
    tt, vv = profile.times, profile.values
    if profile(0.0) != 0.0:
        return True
    return any(tt[k] == tt[k + 1] and vv[k] != vv[k + 1] and 0 < tt[k] < t1 for k in range(len(tt) - 1))


def _truncated(profile, t1):
    """The profile on [0, t1), then 0 (a load taken off at t1)."""
    from .constraints import PiecewiseLinear

    tt = [t for t in profile.times if t < t1]
    vv = [v for t, v in zip(profile.times, profile.values) if t < t1]
    return PiecewiseLinear(tuple(tt) + (t1, t1), tuple(vv) + (_left(profile, t1), 0.0))


def release_strain(profile, t1, model, t, E, C_ela=0.0, C_vis=np.inf):
    """Strain (n_t, P) at times ``t`` >= t1 of the 1D model under the strain history ``profile``
    on [0, t1) and no stress from t1 on (the indenter lifted): the time function of a released
    prescribed displacement (module docstring). Per piece of the history the internal strain obeys
    a linear ODE with constant coefficients, solved in closed form:

    * three-element (Kelvin E || C_ela in series with C_vis): the Kelvin strain e_k obeys
      e_k' = beta s - alpha e_k under a strain rate s, alpha = E / (C_ela + C_vis),
      beta = C_vis / (C_ela + C_vis); after the release the series dashpot stops and e_k decays
      at E / C_ela; the strain is e_v(t1) + e_k(t);
    * Maxwell (E in series with C): the elastic strain e_e' = s - (E / C) e_e, jumps of the
      history go to the spring; after the release e_e = 0 and the strain is e_v(t1);
    * elastic: 0 after the release.
    The three-element history must not jump (:func:`correspondence_applies` refuses it)."""
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))[:, None]
    E, C_ela, C_vis = (np.atleast_1d(np.asarray(x, dtype=np.float64)) for x in (E, C_ela, C_vis))
    P = max(E.size, C_ela.size, C_vis.size)
    E, C_ela, C_vis = (np.broadcast_to(x, (P,)) for x in (E, C_ela, C_vis))
    if model == "elastic":
        return np.zeros((t.shape[0], P))
    with np.errstate(divide="ignore", invalid="ignore"):
        if model == "maxwell":
            alpha, beta = np.where(np.isfinite(C_vis), E / C_vis, 0.0), np.ones(P)
        else:
            fin = np.isfinite(C_vis)
            alpha = np.where(fin, E / (C_ela + C_vis), 0.0)
            beta = np.where(fin, C_vis / (C_ela + C_vis), 1.0)
    e = np.zeros(P)                                     # the spring's (Kelvin) strain
    e = e + profile(0.0)                                # a jump from rest at t = 0 (Maxwell, elastic only)
    # the history's pieces on [0, t1): before its first time and after its last it holds (slope 0),
    # and the internal strain relaxes there too
    tt, vv = (0.0,) + tuple(profile.times) + (max(t1, profile.times[-1]),), \
        (profile(0.0),) + tuple(profile.values) + (profile.values[-1],)
    for k in range(len(tt) - 1):
        a, b = max(tt[k], 0.0), min(tt[k + 1], t1)
        if tt[k + 1] == tt[k]:
            if 0 < tt[k] < t1:
                e = e + (vv[k + 1] - vv[k])             # a later jump: to the spring
            continue
        if b <= a:
            continue
        slope = (vv[k + 1] - vv[k]) / (tt[k + 1] - tt[k])
        tau = b - a
        decay = np.exp(-alpha * tau)
        grow = np.where(alpha > 0, -np.expm1(-alpha * tau) / np.where(alpha > 0, alpha, 1.0), tau)
        e = e * decay + slope * beta * grow
    total = _left(profile, t1)
    flow = total - e                                     # the series dashpot's strain, frozen from t1
    if model == "maxwell":
        return np.broadcast_to(flow, (t.shape[0], P)).copy()
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        rate = np.where(C_ela > 0, E / np.where(C_ela > 0, C_ela, 1.0), np.inf)
        kelvin = np.where(np.isinf(rate), 0.0, e * np.exp(-rate * np.maximum(t - t1, 0.0)))
    return flow + kelvin


def _history(profile, model, t, E, C_ela, C_vis):
    """H(t) = int_0^t J(t - s) d phi(s) for a piecewise-linear profile with jumps, (n_t, P)."""
    tt = np.asarray(profile.times, dtype=np.float64)
    vv = np.asarray(profile.values, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)[:, None]
    J = lambda tau: creep_compliance(model, np.maximum(tau, 0.0), E, C_ela, C_vis)
    I = lambda tau: creep_compliance_integral(model, np.maximum(tau, 0.0), E, C_ela, C_vis)
    # loads act from t = 0: phi jumps from 0 to phi(0) there, then follows its pieces
    H = profile(0.0) * J(t)
    for k in range(len(tt) - 1):
        a, b = tt[k], tt[k + 1]
        if b == a:
            if a > 0:              # a later jump
                H = H + np.where(t >= a, vv[k + 1] - vv[k], 0.0) * J(t - a)
        elif b > 0:                # a ramp of slope s on [max(a, 0), b]
            a = max(a, 0.0)
            s = (vv[k + 1] - vv[k]) / (tt[k + 1] - tt[k])
            H = H + s * np.where(t > a, I(t - a) - I(t - np.minimum(t, b)), 0.0)
    return H


def relaxation_parts(model: str, E, C_ela=0.0, C_vis=np.inf):
    """The 1D relaxation modulus G(tau) = G1 exp(-c tau) + eta delta(tau) of each model, as
    (G1 (Pa), c (1/s), eta (Pa s)) arrays (P,): the stress under a unit strain step (J * dG = 1).

    * elastic: G = E (G1 = E, c = 0, eta = 0);
    * Maxwell (E in series with C, passed as C_vis): G = E exp(-E tau / C);
    * three-element (Kelvin E || C_ela in series with C_vis): with S = C_ela + C_vis,
      G1 = E C_vis^2 / S^2, c = E / S, eta = C_ela C_vis / S (no instantaneous elasticity:
      a strain step is an impulse eta delta). C_vis = inf gives the Kelvin solid (G1 = E, c = 0,
      eta = C_ela), C_ela = 0 the Maxwell model.
    From 1 / (s J(s)) = C_vis s (E + C_ela s) / (E + S s) by partial fractions."""
    E, C_ela, C_vis = (np.atleast_1d(np.asarray(x, dtype=np.float64)) for x in (E, C_ela, C_vis))
    P = max(E.size, C_ela.size, C_vis.size)
    E, C_ela, C_vis = (np.broadcast_to(x, (P,)).astype(np.float64) for x in (E, C_ela, C_vis))
    fin = np.isfinite(C_vis)
    if model == "elastic":
        return E.copy(), np.zeros(P), np.zeros(P)
    with np.errstate(divide="ignore", invalid="ignore"):
        if model == "maxwell":
            return E.copy(), np.where(fin, E / C_vis, 0.0), np.zeros(P)
        S = C_ela + C_vis
        w = np.where(fin, C_vis / S, 1.0)                   # C_vis / S, 1 for the Kelvin solid
        return E * w * w, np.where(fin, E / S, 0.0), C_ela * w


def relaxation_history(profile, model, t, E, C_ela=0.0, C_vis=np.inf):
    """(G * d psi)(t) (n_t, P) (Pa per unit strain): the 1D stress under the strain history
    ``psi`` (a piecewise-linear profile with jumps, acting from t = 0), in closed form. The
    viscous impulse part eta psi'(t) takes the right-hand slope (the convention of
    :meth:`~kernels.constraints.PiecewiseLinear.slope` and of the RK4 paths' output times).
    The force of a prescribed displacement on the exact path: its multiplier at E = 1 Pa times
    this (module docstring)."""
    G1, c, eta = relaxation_parts(model, E, C_ela, C_vis)
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))[:, None]
    tt = np.asarray(profile.times, dtype=np.float64)
    vv = np.asarray(profile.values, dtype=np.float64)
    G = lambda tau: G1 * np.exp(-c * np.maximum(tau, 0.0))
    R = profile(0.0) * G(t)                               # a jump from rest at t = 0
    for k in range(len(tt) - 1):
        a, b = tt[k], tt[k + 1]
        if b == a:
            if a > 0:
                R = R + np.where(t >= a, vv[k + 1] - vv[k], 0.0) * G(t - a)
            continue
        if b <= 0:
            continue
        a = max(a, 0.0)
        s = (vv[k + 1] - vv[k]) / (tt[k + 1] - tt[k])
        m = np.minimum(t, b)
        dur = np.maximum(m - a, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            # int_a^m G1 exp(-c (t - r)) dr = G1 exp(-c (t - m)) (1 - exp(-c (m - a))) / c
            part = np.where(c > 0, -np.expm1(-c * dur) / np.where(c > 0, c, 1.0), dur)
        R = R + s * np.where(t > a, G1 * np.exp(-c * np.maximum(t - m, 0.0)) * part, 0.0)
        R = R + s * eta * ((t >= a) & (t < b))          # the impulse part on the ramp
    return R


def reactions_in_closed_form(problem: FEProblem, names) -> tuple:
    """(True, '') if :func:`simulate_exact` gives the forces of the constraint groups ``names``,
    else (False, why): one phase, or one release that lifts every named group (its force is 0
    after it). Constraints added later, or a named group that outlives a release, carry memory
    terms the closed form here does not hold."""
    names = tuple(names)
    if not names:
        return True, ""
    phases = problem.schedule.phases
    if len(phases) == 1:
        return True, ""
    release = _release(problem.schedule)
    if release is None:
        return False, "the constraint set changes other than by one release"
    kept = {g.name for g in phases[1][1].groups}
    left = [nm for nm in names if nm in kept]
    if left:
        return False, f"{left} outlive the release at t = {release[0]:g} s"
    return True, ""


def reaction_rows(schedule, names) -> list:
    """Per constraint phase, the (n_reactions, m_phase) matrix that sums each named group's
    multipliers (zero rows where a group is not active in that phase)."""
    out = []
    for _, cs in schedule.phases:
        C = np.zeros((len(names), cs.n_constraints))
        for r, g in _rows(cs):
            for i, nm in enumerate(names):
                if g.name == nm:
                    C[i, r:r + g.A.shape[1]] = 1.0
        out.append(C)
    return out


def simulate_exact(problem: FEProblem, materials: MaterialBatch, t_out, observe=None,
                   divergence_limit: float | None = None, load_column=None, reactions=()) -> SimulationResult:
    """The quasi-static response of every point in closed form in time (see module docstring).

    A point whose displacement anywhere in the mesh exceeds ``divergence_limit`` (m,
    default the object's size, as for :func:`simulate`) at an output time has left
    small strain: it is 'unstable', its u NaN. Raises ValueError naming the reason when
    the scene does not qualify.

    load_column : (n_points,) int, optional
        Point q takes column ``load_column[q]`` of every load's f0 (n_dofs, n_columns);
        default column q (or the single column). Points sharing a column and a Poisson
        ratio share one static solve: a sweep of many materials over a few load positions
        costs one solve per (position, nu), the rest is the closed-form H(t) per point.
    reactions : sequence of str
        Constraint group names whose forces are returned in ``reaction`` (see
        :func:`~kernels.problem.simulate`): with Lam = sum_c mu_c chi_c(t) the static
        multipliers at E = 1 Pa, lam = G * d Lam, so a load contributes mu_l phi_l(t) (G * dH_l is
        its profile) and a prescribed group mu_g (G * d psi_g)(t) (:func:`relaxation_history`).
        Refused where :func:`reactions_in_closed_form` says no.
    """
    ok, why = correspondence_applies(problem, materials, "quasi_static")
    if not ok:
        raise ValueError(f"the correspondence principle does not apply: {why}")
    reactions = tuple(reactions)
    ok, why = reactions_in_closed_form(problem, reactions)
    if not ok:
        raise ValueError(f"the forces of {list(reactions)} have no closed form here: {why}")
    t_out = np.atleast_1d(np.asarray(t_out, dtype=np.float64))
    P = materials.n_points
    n = problem.mesh.n_dofs
    nu = materials.nu_ela
    n_obs = n if observe is None else observe.shape[0]
    u = np.zeros((t_out.size, n_obs, P))
    limit = problem.size if divergence_limit is None else float(divergence_limit)
    peak = np.zeros(P)       # max over dofs and output times of |u| (m)
    phases = problem.schedule.phases
    pushed = [(p, r, g) for p, (_, cs) in enumerate(phases) for r, g in _rows(cs) if np.any(g.b0 != 0)]
    widths = [ld.f0.shape[1] if ld.f0.ndim == 2 else 1 for ld in problem.loads] + \
             [g.b0.shape[1] if g.b0.ndim == 2 else 1 for _, _, g in pushed]
    n_cols = max(widths)
    if load_column is None:
        column = np.arange(P) if n_cols > 1 else np.zeros(P, dtype=np.int64)
    else:
        column = np.asarray(load_column, dtype=np.int64).reshape(-1)
        if column.shape != (P,) or np.any(column < 0) or np.any(column >= n_cols):
            raise ValueError(f"load_column must be ({P},) ints in [0, {n_cols}), one per point")
    names = [ld.name for ld in problem.loads] + [g.name for _, _, g in pushed]
    for k, name in zip(widths, names):
        if k not in (1, n_cols):
            raise ValueError(f"load or constraint {name!r} has {k} columns; the others have {n_cols}")
    phase_of = np.array([problem.schedule.active(t) for t in t_out], dtype=np.int64)
    release = _release(problem.schedule)
    psi = {id(g): np.array([g.profile(t) for t in t_out]) for _, _, g in pushed}
    obs_rows = np.arange(n_obs)
    rows_of = reaction_rows(problem.schedule, reactions)
    reaction = np.zeros((t_out.size, len(reactions), P))
    for nu_val in np.unique(nu):
        sel = np.flatnonzero(nu == nu_val)
        cols, inv = np.unique(column[sel], return_inverse=True)     # the static solves needed
        lam1 = nu_val / ((1 + nu_val) * (1 - 2 * nu_val))
        mu1 = 1.0 / (2 * (1 + nu_val))
        # force control: each load's creep history H_l(t) (n_t, n_sel), material by material
        H = [_history(ld.profile, materials.model, t_out, materials.E[sel], materials.C_ela[sel],
                      materials.C_vis[sel]) for ld in problem.loads]
        for p, (_, cs) in enumerate(phases):
            ti = np.flatnonzero(phase_of == p)
            if ti.size == 0:
                continue
            kkt = problem.static_kkt(p, _ratio(lam1, mu1))
            m = cs.n_constraints
            acc = np.zeros((ti.size, n_obs, sel.size))
            parts = []
            C = rows_of[p]
            force = reactions and (p == 0 or release is None)     # released: the named groups carry 0
            for ld, H_l in zip(problem.loads, H):
                u1, lam = kkt.solve(_columns(ld.f0, cols), np.zeros((m, cols.size)), scale=mu1)   # E = 1 Pa
                o1 = u1 if observe is None else observe @ u1                    # (n_obs, n_cols)
                acc += o1[:, inv][None] * H_l[ti][:, None, :]
                parts.append((u1, inv, H_l[ti]))
                if force:              # a load's multipliers follow its profile (G * dH_l = phi_l)
                    phi = np.array([ld.profile(t) for t in t_out[ti]])
                    reaction[np.ix_(ti, np.arange(len(reactions)), sel)] += \
                        (C @ lam)[:, inv][None] * phi[:, None, None]
            # displacement control: each prescribed group's elastic field, the same for every material
            for _, r, g in (x for x in pushed if x[0] == p):
                c = np.zeros((m, cols.size))
                c[r:r + g.A.shape[1]] = -_columns(g.b0, cols)       # -A^T u = c: A^T v = b0
                v, lam = kkt.solve(np.zeros((n, cols.size)), c, scale=mu1)
                ov = v if observe is None else observe @ v
                acc += ov[:, inv][None] * psi[id(g)][ti][:, None, None]
                parts.append((v, inv, np.repeat(psi[id(g)][ti][:, None], sel.size, axis=1)))
                if force:              # the elastic reaction at E = 1 Pa times G * d psi_g
                    Rg = relaxation_history(g.profile, materials.model, t_out[ti], materials.E[sel],
                                            materials.C_ela[sel], materials.C_vis[sel])
                    reaction[np.ix_(ti, np.arange(len(reactions)), sel)] += \
                        (C @ lam)[:, inv][None] * Rg[:, None, :]
            if release is not None and p == 1:
                # a release: the constraints lifted at t1 keep acting through the material's memory,
                # each phase-0 component's released multipliers with its own time function
                t1, gone = release
                cs0 = phases[0][1]
                m0 = cs0.n_constraints
                kkt0 = problem.static_kkt(0, _ratio(lam1, mu1))
                rel = [(r, g) for r, g in _rows(cs0) if any(g is h for h in gone)]
                mat = (materials.model, t_out[ti], materials.E[sel], materials.C_ela[sel], materials.C_vis[sel])
                comps = []
                for ld in problem.loads:
                    _, lam = kkt0.solve(_columns(ld.f0, cols), np.zeros((m0, cols.size)), scale=mu1)
                    comps.append((lam, _history(_truncated(ld.profile, t1), *mat)))
                for _, r, g in (x for x in pushed if x[0] == 0):
                    c = np.zeros((m0, cols.size))
                    c[r:r + g.A.shape[1]] = -_columns(g.b0, cols)
                    _, lam = kkt0.solve(np.zeros((n, cols.size)), c, scale=mu1)
                    comps.append((lam, release_strain(g.profile, t1, *mat)))
                for lam, phi in comps:
                    force = sum(g.A @ lam[r:r + g.A.shape[1]] for r, g in rel)      # A_r lam_r (N at E = 1 Pa)
                    z, _ = kkt.solve(force, np.zeros((m, cols.size)), scale=mu1)
                    oz = z if observe is None else observe @ z
                    acc += oz[:, inv][None] * phi[:, None, :]
                    parts.append((z, inv, phi))
            u[np.ix_(ti, obs_rows, sel)] = acc
            if parts:
                peak[sel] = np.maximum(peak[sel], _peak(parts))
    unstable = ~(peak <= limit)
    u[:, :, unstable] = np.nan
    reaction[:, :, unstable] = np.nan
    status = np.where(unstable, "unstable", "ok").astype(object)
    reason = [f"left small strain: |u| reached {peak[q]:.3g} m > {limit:.3g} m (the divergence limit, "
              "default the object's size): the material is too soft for this load" if unstable[q] else ""
              for q in range(P)]
    nan = np.full(P, np.nan)
    return SimulationResult(t_out, u, status, reason, np.full(P, -1), nan, np.full(P, np.inf), nan, nan,
                            np.zeros(P), np.zeros(P, dtype=np.int64), reaction=reaction)


def _rows(cs):
    """(first row in the set's stacked A, group) of each group of constraint set ``cs``."""
    r, out = 0, []
    for g in cs.groups:
        out.append((r, g))
        r += g.A.shape[1]
    return out


def _columns(a, cols):
    """Columns ``cols`` of a per-point array (rows, n_cols), or the single column repeated."""
    return a.reshape(a.shape[0], -1)[:, cols] if a.ndim == 2 and a.shape[1] > 1 else \
        np.repeat(a.reshape(-1, 1), cols.size, axis=1)


def _peak(parts, block: int = 256) -> np.ndarray:
    """max over dofs and times of |sum_l u1_l H_l| per point, from [(u1 (n, n_cols), column (P,),
    H (n_t, P))]: point q's static response is column ``column[q]`` of u1."""
    if len(parts) == 1:        # one load: the maximum factors
        u1, column, H = parts[0]
        return np.abs(u1).max(axis=0)[column] * np.abs(H).max(axis=0)
    P = parts[0][2].shape[1]
    out = np.empty(P)
    for a in range(0, P, block):
        acc = sum(u1[:, None, column[a:a + block]] * H[None, :, a:a + block] for u1, column, H in parts)
        out[a:a + block] = np.abs(acc).max(axis=(0, 1))
    return out
