"""Finite-strain time integration of a batch of points: the same forms, steps and KKT matrices as small strain.

* **Dynamic form** (eq. 9): M dv/dt - A lam = f - f_int(u, v, w); the KKT matrix of lumped mass and
  constraints does not depend on the deformation, so RK4 runs on the one precomputed factorization
  of the small-strain path, with only the internal force (:func:`kernels.finite.internal_force`)
  nonlinear. Internal variables per cell and Lame part: dw_a/dt = -alpha_a w_a + g_a dE_a/dt.
* **Inertia-free forms** need equilibrium at every RK4 stage:

  - elastic: f_int(u) - A lam = f, A^T u = b at each output time;
  - Maxwell (eta = 0): the same with S = k_a (E - Ev_a) per part, dEv_a/dt = alpha_a (E_a - Ev_a);
  - flowing (every eta > 0): the velocity from K_eta(u) v - A lam = f - f_w(u, w), A^T v = db/dt -
    omega (A^T u - b), linear in v with a matrix that depends on u.

  Each is solved by Newton on the KKT system, either ``'newton'`` (the tangent assembled and factorized
  at every iteration, per point) or ``'modified'`` (the small-strain KKT factorization of the point's
  Poisson ratio, shared by the batch, reused for every iteration: converges linearly at a rate set by
  how far the deformation has moved the tangent from the undeformed stiffness). ``'auto'`` runs the
  modified iteration and switches a point to full Newton when it contracts by less than
  :data:`SLOW_CONTRACTION` per iteration (measured in ``benchmarks/bench_finite.py``).

Loads keep their reference nodal forces (dead loads) unless a load carries a ``follow`` rule
(:class:`~kernels.constraints.FollowingPressure` on a 2D edge, :class:`~kernels.constraints.FollowingDisc` on
a 3D top): a weight's total stays m g, vertical, spread over the nodes that are under its footprint, fixed
in space, in the deformed configuration.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .finite import (HYPERELASTIC, LAW_NEO_HOOKE, LAW_PARTS, FiniteOperator, Fields, LawRows, cell_strains,
                     internal_force, min_jacobian, n_voigt, neo_hooke_stress, tangent)
from .integrators import DYN_ELASTIC, DYN_VISCO, QS_ELASTIC, QS_FLOW, QS_MAXWELL
from .interrupt import poll
from .kkt import StaticKKT

NEWTON_METHODS = ("auto", "modified", "newton")
#: relative size of the last Newton correction that counts as converged (of the largest displacement)
NEWTON_TOL = 1e-10
#: the flowing form's velocity solve (linear in v, iterated on a kept factorization): its last correction
#: within this of the largest |v|. A stage velocity off by delta |v| moves the step's displacement by at most
#: delta |v| dt, so the run's displacements by about delta times the distance travelled: 1e-8 of a few mm,
#: against RK4 step errors of 1e-6 mm and more where the plan measures them (benchmarks/bench_finite.py
#: measures the difference from NEWTON_TOL; it saves about a fifth of the iterations)
RATE_TOL = 1e-8
#: the smallest correction (of the object's size) a converged solve must reach: rounding in the
#: deformed positions X + u is ~1e-16 of the size, so an equilibrium at rest (u = 0: a block released
#: by a bar) cannot meet NEWTON_TOL of |u|; 1e-13 of a 55 mm block is 5.5e-12 mm
ROUNDOFF_TOL = 1e-13
#: iterations of each method before a point counts as failed
MAX_MODIFIED = 40
MAX_NEWTON = 20
#: a modified iteration whose correction shrinks by less than this factor hands the point to full Newton
SLOW_CONTRACTION = 0.5
#: load continuation: halvings of a failed load increment before a point counts as failed
MAX_HALVINGS = 6
#: sub-solves the continuation may spend on a batch before its remaining points count as failed
MAX_SUBSOLVES = 8
#: iterations of each continuation sub-solve (a short increment converges in a few, or is halved)
SUBSOLVE_ITERATIONS = 15


class Forces:
    """The external force of P points at one instant: dead nodal forces (n, P) plus following loads, each
    (:class:`~kernels.constraints.FollowingPressure` on a 2D edge or :class:`~kernels.constraints.FollowingDisc`
    on a 3D top, of the P points; amplitude) placed on the surface where it is at the state it is asked at
    (``value``). ``surfaces``: each following load's surface (its ``surface_key()``: nodes or facets); X the
    reference nodes. Without following loads, the dead part alone."""

    def __init__(self, dead, follow=(), surfaces=None, X=None):
        self.dead, self.follow, self.surfaces, self.X = dead, list(follow), surfaces, X

    def value(self, U, idx=None):
        """f (n, len(idx)) at displacements U (n, len(idx)) of the points ``idx`` (default all)."""
        idx = np.arange(self.dead.shape[1]) if idx is None else np.asarray(idx)
        f = self.dead[:, idx].copy()
        for fp, amp in self.follow:
            if amp == 0.0:
                continue
            f += amp * fp.take(idx).on(self.X, U, self.surfaces[fp.surface_key()], f.shape[0])
        return f

    def stiffness(self, U, q):
        """d f / d u (n, n) sparse of point q at its displacements U (n, 1): a following load's nodal forces
        move with the in-plane positions of its surface's nodes (``stiffness`` of each load, in closed form:
        :func:`~kernels.constraints.edge_pressure_stiffness`, :meth:`~kernels.constraints.FollowingDisc.stiffness`).
        Subtracted from the tangent, it keeps Newton quadratic."""
        import scipy.sparse as sp

        n = self.dead.shape[0]
        rows, cols, vals = [], [], []
        for fp, amp in self.follow:
            if amp == 0.0:
                continue
            r, c, v = fp.stiffness(self.X, U[:, 0], self.surfaces[fp.surface_key()], q)
            rows.append(r)
            cols.append(c)
            vals.append(amp * v)
        if not rows:
            return sp.csr_matrix((n, n))
        return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))

    def take(self, idx):
        idx = np.asarray(idx)
        return Forces(self.dead[:, idx], [(fp.take(idx), a) for fp, a in self.follow], self.surfaces, self.X)

    def blend(self, other, s):
        """(1 - s) self + s other, point by point (s (P,)): the continuation's intermediate loads (the
        following loads' amplitudes blended; the two must have the same ones)."""
        s = np.asarray(s, dtype=np.float64)
        dead = self.dead + s[None] * (other.dead - self.dead)
        follow = [(fp.scaled(a + s * (b - a)), 1.0) for (fp, a), (_, b) in zip(self.follow, other.follow)]
        return Forces(dead, follow, self.surfaces, self.X)


def forces_of(f):
    return f if isinstance(f, Forces) else Forces(np.asarray(f, dtype=np.float64))


@dataclass
class NewtonStats:
    """Iterations and factorizations of a batch's equilibrium solves (for the benchmark and the reason)."""

    solves: int = 0
    iterations: int = 0
    factorizations: int = 0
    max_iterations: int = 0

    def add(self, its, facts=0):
        self.solves += 1
        self.iterations += its
        self.factorizations += facts
        self.max_iterations = max(self.max_iterations, its)


class Law:
    """The stress law of a batch of P points: the coefficient rows of :func:`kernels.finite.internal_force`."""

    def __init__(self, law, cl, el, sl, cm, em, sm):
        self.law = int(law)
        P = np.size(cl)
        f = lambda x: np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=np.float64), (P,)))
        self.cl, self.el, self.sl, self.cm, self.em, self.sm = map(f, (cl, el, sl, cm, em, sm))

    def take(self, idx):
        return Law(self.law, *(a[idx] for a in (self.cl, self.el, self.sl, self.cm, self.em, self.sm)))

    def rows(self) -> LawRows:
        return LawRows(self.cl, self.el, self.sl, self.cm, self.em, self.sm)


class FiniteBatch:
    """A batch of points of one system ``kind`` on one problem, with its finite-strain operator."""

    def __init__(self, problem, op: FiniteOperator, kind: int, k, eta, alpha, g, hyperelastic="svk"):
        self.problem, self.op, self.kind = problem, op, kind
        self.k, self.eta, self.alpha, self.g = k, eta, alpha, g      # (2, P) per Lame part
        self.P = k.shape[1]
        self.dim = op.dim
        self.n_cells = op.cells.shape[0]
        self.nv = n_voigt(op.dim)
        z = np.zeros(self.P)
        #: the viscous models' springs neo-Hookean (docs/three_element_model.md section 5): their internal stress
        #: is then one tensor per cell (in W_m; w_l stays 0), which needs the Lame parts to share one relaxation
        #: rate and one drive per unit stiffness (one Poisson ratio for every element of the model)
        self.nh_springs = hyperelastic == "neo_hookean" and kind not in (QS_ELASTIC, DYN_ELASTIC)
        same = (np.isclose(alpha[0], alpha[1], rtol=1e-12, atol=0.0)
                & np.isclose(g[0] * k[1], g[1] * k[0], rtol=1e-12, atol=0.0))
        absent = (k[0] == 0.0) & (g[0] == 0.0)        # nu = 0: no lambda part to share them
        if self.nh_springs and not np.all(same | absent):
            raise ValueError("neo-Hookean springs in a viscous model need one Poisson ratio for its spring and "
                             "dashpots (the Lame parts' relaxation rates and drives per stiffness equal); "
                             "use hyperelastic = 'svk' for Lame-part laws with different ratios")
        if kind in (QS_ELASTIC, DYN_ELASTIC):
            law = HYPERELASTIC[hyperelastic]
            self.law = Law(law, k[0], z, z, k[1], z, z)
        elif kind == QS_MAXWELL and self.nh_springs:      # S = S_nh(E) - H, H = 2 k_mu W_m
            self.law = Law(LAW_NEO_HOOKE, k[0], z, z, k[1], z, -k[1])
        elif kind == QS_MAXWELL:
            self.law = Law(LAW_PARTS, k[0], z, -k[0], k[1], z, -k[1])
        elif kind == QS_FLOW:             # the internal variables' stress; the rate part is the velocity solve
            self.law = Law(LAW_PARTS, z, z, np.ones(self.P), z, z, np.ones(self.P))
        else:                             # dynamic viscous: S = sum_a P_a(eta_a dE/dt + w_a)
            self.law = Law(LAW_PARTS, z, eta[0], np.ones(self.P), z, eta[1], np.ones(self.P))
        self.energy = np.zeros(self.P)
        self.ids = np.arange(self.P)        # each point's number in the batch (sub-batches keep them)
        #: StaticKKT of each point's last tangent, by (phase, 'u' or 'rate', point): the next solve's matrix
        self.tangents = {}

    def force(self, U, V, wl, Wm, law=None, out=None):
        law = self.law if law is None else law
        out = np.empty_like(U) if out is None else out
        internal_force(law.law, self.dim, self.op.geometry, Fields(U, V, wl, Wm), law.rows(), out,
                       self.energy[:U.shape[1]])
        return out

    def nh_stress(self, U, V=None):
        """The springs' neo-Hookean stress S_nh(E) (n_cells, ncomp, P) at U, or its rate at (U, V)."""
        out = np.empty((self.n_cells, self.nv, U.shape[1]))
        neo_hooke_stress(self.dim, self.op.geometry, U, U if V is None else V, np.ascontiguousarray(self.k[0]),
                         np.ascontiguousarray(self.k[1]), out, V is not None)
        return out

    def strains(self, U, V=None):
        tr = np.empty((self.n_cells, U.shape[1]))
        E = np.empty((self.n_cells, self.nv, U.shape[1]))
        cell_strains(self.dim, self.op.geometry, U, U if V is None else V, tr, E, V is not None)
        return tr, E


def _converged(du, u, size, rel=None):
    """Per point: the correction within ``rel`` (default NEWTON_TOL) of the largest |u|, or within rounding
    (ROUNDOFF_TOL of the object's size) where u is near rest."""
    rel = NEWTON_TOL if rel is None else rel
    tol = np.maximum(rel * np.abs(u).max(axis=0), ROUNDOFF_TOL * size)
    return np.abs(du).max(axis=0) <= tol


def equilibrium(batch: FiniteBatch, phase: int, f, b, u0, wl, Wm, *, method="auto", stats=None, ratio=None,
                law=None, rate=None, cap=None):
    """Solve f_int(u) - A lam = f, A^T u = b for every point; u0 (n, P) the start.

    ``rate`` (for the flowing form): solve the velocity problem K_eta(u) v - A lam = f, A^T v = b instead,
    linear in v at the fixed u = ``rate``; u0 is then the start for v. Returns (u, lam, ok (P,), its (P,)).
    Points that do not converge keep ok False; their u is the last iterate.

    Methods: 'modified' iterates with the undeformed (small-strain) KKT factorization shared by the batch;
    'newton' factorizes the tangent at every iterate; 'auto' iterates with the point's last tangent
    factorization (kept across calls: the RK4 stages' equilibria are close to each other), the undeformed
    one until it has one, and refactorizes at the current iterate only where a correction shrinks by less
    than :data:`SLOW_CONTRACTION` (restarting from u0 if the iterate is no longer finite).
    """
    problem = batch.problem
    A = problem.schedule.phases[phase][1].A
    n, P = u0.shape
    law = batch.law if law is None else law
    size = problem.size
    # the small-strain KKT matrix of the batch's Lame ratio, scaled per point by its mu-modulus
    lam0, mu0 = (law.cl, law.cm) if rate is None else (law.el, law.em)
    ratio = float(f"{lam0[0] / mu0[0]:.12g}") if ratio is None else ratio
    kkt = problem.kkt(phase, "stiffness", ratio)
    u = np.array(u0, dtype=np.float64, copy=True)
    lam = np.zeros((A.shape[1], P))
    ok = np.zeros(P, dtype=bool)
    its = np.zeros(P, dtype=np.int64)
    last = np.full(P, np.inf)
    zero_w = np.zeros((batch.n_cells, P))
    zero_W = np.zeros((batch.n_cells, batch.nv, P))
    cache = batch.tangents
    keys = [(phase, "rate" if rate is not None else "u", int(batch.ids[q])) for q in range(P)]
    if method != "auto":
        for key in keys:
            cache.pop(key, None)
    cap = (MAX_NEWTON if method == "newton" else MAX_MODIFIED) if cap is None else cap
    restarted = np.zeros(P, dtype=bool)     # 'auto' points sent back to u0: full Newton from there on
    fresh = np.zeros(P, dtype=bool)         # points whose cached tangent was factorized in this call
    current = np.zeros(P, dtype=bool)       # ... and at the point's current iterate (not to be factorized again)

    ext = forces_of(f) if rate is None else None
    k_el = batch.op.dofs.shape[1]
    # the velocity problem is linear in v: its operator d f / d v at the fixed u (the rate part of the
    # parts law, no geometric term) is assembled once per point and call, and each iteration's residual
    # is a sparse product instead of an element loop (None where the tangent is not finite)
    K_rate = {}

    def rate_matrix(q):
        if q not in K_rate:
            Ke = np.empty((batch.n_cells, k_el, k_el))
            tangent(LAW_PARTS, batch.dim, batch.op.geometry, rate, q, (zero_w, zero_W),
                    (law.el[q], 0.0, law.em[q], 0.0), False, Ke)
            K_rate[q] = batch.op.assemble(Ke) if np.all(np.isfinite(Ke)) else None
        return K_rate[q]

    def residual(cols):
        if rate is None:
            fi = batch.force(u[:, cols], u[:, cols], wl[:, cols], Wm[:, :, cols], law=law.take(cols))
            return ext.value(u[:, cols], cols) - fi, b[:, cols] - A.T @ u[:, cols]
        fi = np.full((n, cols.size), np.nan)
        for j, q in enumerate(cols):
            Kq = rate_matrix(q)
            if Kq is not None:
                fi[:, j] = Kq @ u[:, q]
        return f[:, cols] - fi, b[:, cols] - A.T @ u[:, cols]

    def factorize(q):
        """The KKT matrix of point q's tangent at its current iterate (None where singular or not finite)."""
        if rate is None:
            Ke = np.empty((batch.n_cells, k_el, k_el))
            tangent(law.law, batch.dim, batch.op.geometry, u, q, (wl, Wm), (law.cl[q], law.sl[q], law.cm[q], law.sm[q]),
                    True, Ke)
            if not np.all(np.isfinite(Ke)):
                return None
            Kt = batch.op.assemble(Ke)
        else:
            Kt = rate_matrix(q)
            if Kt is None:
                return None
        if rate is None and ext.follow:
            Kt = Kt - ext.stiffness(u[:, [q]], q)      # the following pressure's own derivative
        try:
            K = StaticKKT(Kt / mu0[q], A, problem._dof_order)
        except ValueError:          # a singular tangent: a limit point of the load path
            return None
        if stats is not None:
            stats.factorizations += 1
        return K

    for it in range(cap):
        todo = np.flatnonzero(~ok & (its < cap))
        if todo.size == 0:
            break
        if method == "newton" or restarted.any():            # a fresh tangent at every iterate
            for q in (todo if method == "newton" else todo[restarted[todo]]):
                if current[q]:      # factorized at this iterate at the end of the last iteration
                    continue
                K = factorize(q)
                if K is None:
                    its[q] = cap
                else:
                    cache[keys[q]] = K
                    fresh[q] = True
        shared = np.array([q for q in todo if keys[q] not in cache], dtype=np.int64)
        own = [q for q in todo if keys[q] in cache]
        du = np.zeros((n, todo.size))
        pos = {q: j for j, q in enumerate(todo)}
        if shared.size:
            r, c = residual(shared)
            # K0 du - A lam_new = r  (the multiplier solved for in total: the constraint is linear)
            d, lnew = kkt.solve(r, -c, scale=mu0[shared])
            lam[:, shared] = lnew
            du[:, [pos[q] for q in shared]] = d
        for q in own:
            r, c = residual(np.array([q]))
            d, lnew = cache[keys[q]].solve(r, -c, scale=mu0[q])
            lam[:, q] = lnew[:, 0]
            du[:, pos[q]] = d[:, 0]
        with np.errstate(invalid="ignore"):
            nrm = np.abs(du).max(axis=0)
            u[:, todo] += du
            current[todo] = False
            conv = _converged(du, u[:, todo], size, None if rate is None else RATE_TOL) & np.all(np.isfinite(u[:, todo]), axis=0)
            inside_out = np.zeros(todo.size, dtype=bool)
            if rate is None and conv.any():
                # a root with a cell turned inside out (det F <= 0) is not the body's equilibrium: the
                # iteration can land on one from far (a weight's full load in one go), where the load
                # path, halved by equilibrium_path, reaches the physical one
                jc = np.empty(int(conv.sum()))
                min_jacobian(batch.dim, batch.op.geometry, np.ascontiguousarray(u[:, todo[conv]]), jc)
                inside_out[np.flatnonzero(conv)[~(jc > 0.0)]] = True
                conv &= ~inside_out
            slow = ~conv & ~(nrm <= SLOW_CONTRACTION * last[todo])
        last_before = last[todo].copy()
        last[todo] = nrm
        its[todo] += 1
        its[todo[inside_out]] = cap       # its corrections have vanished: further iterations stay there
        ok[todo] = conv
        if rate is not None:
            # linear in v: a solve with the tangent at this very u (factorized in this call) is exact; one
            # kept from an earlier stage's u is not, and iterates to the tolerance like any other
            ok[[q for q in own if fresh[q] and np.all(np.isfinite(u[:, q]))]] = True
        if method == "modified":
            its[todo[~np.isfinite(nrm)]] = cap
        elif method == "auto":
            for j in np.flatnonzero(slow & (its[todo] < cap)):
                q = todo[j]
                if not restarted[q] and (nrm[j] > last_before[j] or not np.all(np.isfinite(u[:, q]))):
                    # growing corrections: the iterate left Newton's basin; start again from u0, with a
                    # fresh tangent at every iterate from there (full Newton, as 'newton' would)
                    u[:, q] = u0[:, q]
                    restarted[q] = True
                K = factorize(q)
                if K is None:
                    its[q] = cap
                else:
                    cache[keys[q]] = K
                    fresh[q] = True
                    current[q] = True
                last[q] = np.inf
    if stats is not None:
        for q in range(P):
            stats.add(int(its[q]))
    return u, lam, ok, its


def equilibrium_path(batch, phase, f_from, f_to, b_from, b_to, u0, wl, Wm, *, method="auto", stats=None, law=None):
    """:func:`equilibrium` at (f_to, b_to) from the converged state u0 at (f_from, b_from), with the load
    increment halved (at most :data:`MAX_HALVINGS` times) for points that do not converge in one go."""
    f_from, f_to = forces_of(f_from), forces_of(f_to)
    u, lam, ok, its = equilibrium(batch, phase, f_to, b_to, u0, wl, Wm, method=method, stats=stats, law=law)
    if ok.all():
        return u, lam, ok
    bad = np.flatnonzero(~ok)
    lw = (batch.law if law is None else law).take(bad)
    s0 = np.zeros(bad.size)          # the fraction of the increment reached
    ub = u0[:, bad].copy()
    step = np.full(bad.size, 0.5)
    good = np.zeros(bad.size, dtype=bool)
    lam_b = np.zeros((lam.shape[0], bad.size))
    for _ in range(MAX_SUBSOLVES):
        live = np.flatnonzero(~good & (step >= 0.5 ** MAX_HALVINGS))
        if live.size == 0:
            break
        s1 = np.minimum(s0[live] + step[live], 1.0)
        cols = bad[live]
        ft = f_from.take(cols).blend(f_to.take(cols), s1)
        bt = b_from[:, cols] + s1 * (b_to[:, cols] - b_from[:, cols])
        sb = _SubBatch(batch, cols)
        ut, lt, okt, _ = equilibrium(sb, phase, ft, bt, ub[:, live], wl[:, cols], Wm[:, :, cols], method=method,
                                     stats=stats, law=lw.take(live), cap=SUBSOLVE_ITERATIONS)
        for j, pos in enumerate(live):
            if okt[j]:
                s0[pos] = s1[j]
                ub[:, pos] = ut[:, j]
                lam_b[:, pos] = lt[:, j]
                step[pos] = min(2 * step[pos], 1.0 - s0[pos]) if s0[pos] < 1.0 else 1.0
                good[pos] = s0[pos] >= 1.0
            else:
                step[pos] *= 0.5
    u[:, bad] = ub
    lam[:, bad] = lam_b
    ok[bad] = good
    return u, lam, ok


class _SubBatch(FiniteBatch):
    """The points ``cols`` of a batch (same operator and law rows), for the continuation's sub-solves."""

    def __init__(self, batch, cols):
        self.__dict__.update(batch.__dict__)
        self.k, self.eta, self.alpha, self.g = (a[:, cols] for a in (batch.k, batch.eta, batch.alpha, batch.g))
        self.P = len(cols)
        self.law = batch.law.take(cols)
        self.energy = np.zeros(self.P)
        self.ids = batch.ids[np.asarray(cols)]
        self.tangents = batch.tangents


def _rk4_combine(y, k1, k2, k3, k4, dt):
    return y + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def run_finite_batch(batch_inputs, h, t_out, observe, limit, out, substeps, *, hyperelastic, newton, failed,
                     stats=None, lost_at=None):
    """Integrate one batch (one system, Lame ratio and step h (s)) in finite strain to the output times.

    ``batch_inputs`` is the small-strain path's :class:`kernels.problem.BatchInputs` (its KKT phases and
    segments are reused: the dynamic form's mass-and-constraints factorization, the inertia-free forms'
    undeformed stiffness for the modified Newton iteration). Fills ``out`` as
    :func:`kernels.problem._run_batch` does; points whose equilibrium does not converge are marked in
    ``failed`` (P,) (their displacements NaN, never 'ok'); ``lost_at`` (P,), if given, gets the time (s)
    at which each diverging point was found lost (inf for the others).
    """
    problem, kd, cols, coef = batch_inputs.problem, batch_inputs.kind, batch_inputs.cols, batch_inputs.coef
    op = problem.finite_operator()
    P = cols.size
    n = problem.mesh.n_dofs
    fb = FiniteBatch(problem, op, kd, coef.k, coef.eta, coef.alpha, coef.g, hyperelastic)
    nc, nv = fb.n_cells, fb.nv
    t_end = float(t_out[-1])
    bps = np.unique(np.concatenate([problem.breakpoints(t_end), t_out]))
    out_index = {float(t): i for i, t in enumerate(t_out)}
    bad = np.zeros(P, dtype=bool)           # failed equilibrium
    uns = np.zeros(P, dtype=bool)           # diverged
    drift = np.zeros(P)
    sched = problem.schedule
    u = np.zeros((n, P))
    v = np.zeros((n, P))
    wl = np.zeros((nc, P))
    Wm = np.zeros((nc, nv, P))
    omega = coef.omega
    react = out.reaction

    A_of = {}

    def A_(phase):            # ConstraintSet.A stacks its groups on every call: once per phase here
        if phase not in A_of:
            A_of[phase] = sched.phases[phase][1].A.tocsr()
        return A_of[phase]

    X = problem.mesh.nodes
    following = [ld for ld in problem.loads if ld.follow is not None]
    edges = {ld.follow.surface_key(): ld.follow.surface(problem.mesh) for ld in following}
    n_data = problem.n_points_of_data()

    def own(fp):
        """The batch's points' chords (discs) and pressures (a load of one column serves every point)."""
        return fp.columns(cols if n_data else np.zeros(P, dtype=np.int64), n_data or 1)

    mine = [(ld, own(ld.follow)) for ld in following]

    # the start of the RK4 interval being stepped (None between intervals): inside an interval every load
    # and target is linear in time, and a stage at its end takes the interval's own piece, the left limit,
    # not the slope or the jump that follows the kink (as small strain's segments do): RK4 keeps its order
    seg = [None]

    def psi(profile, t):
        ta = seg[0]
        return profile(t) if ta is None else profile(ta) + profile.slope(ta) * (t - ta)

    def forces(t):
        """The external force at time t: the dead loads, and each following pressure on the deformed edge."""
        if seg[0] is None:
            f, _ = problem.load_at(t, cols)
        else:
            fa, fd = problem.load_at(seg[0], cols)
            f = fa + fd * (t - seg[0])
        for ld, _ in mine:        # its reference forces are replaced by its placement at the state
            f0 = ld.f0[:, cols] if ld.f0.ndim == 2 and ld.f0.shape[1] > 1 else ld.f0.reshape(-1, 1)
            f = f - f0 * psi(ld.profile, t)
        return Forces(f, [(fp, psi(ld.profile, t)) for ld, fp in mine], edges, X)

    def targets(phase, t):
        """The constraint targets b and their rates at time t (on the interval's piece, as :func:`forces`)."""
        if seg[0] is None:
            return problem.target_at(phase, t, cols)
        b, bd = problem.target_at(phase, seg[0], cols)
        return b + bd * (t - seg[0]), bd

    def loads(phase, t):
        b, _ = targets(phase, t)
        return forces(t), b

    def solve_eq(phase, t, u0, wl_, Wm_, prev):
        """u at time t from the start u0; prev: the forces u0 balances (for the continuation). The
        constraints' continuation starts from the values u0 gives them, A^T u0: within a phase those are
        its targets, which u0 meets; after a phase switch (a contact set made or lifted) the rows are the
        new phase's, not the last solve's."""
        f, b = loads(phase, t)
        if prev is None:
            prev = Forces(np.zeros_like(f.dead), [(fp, 0.0) for fp, _ in f.follow], edges, X)
        f_from = prev
        b_from = A_(phase).T @ u0
        live = ~(bad | uns)
        uu, lam, ok = u0.copy(), np.zeros((A_(phase).shape[1], P)), np.ones(P, dtype=bool)
        if live.any():
            q = np.flatnonzero(live)
            sb = _SubBatch(fb, q) if q.size < P else fb
            uq, lq, okq = equilibrium_path(sb, phase, f_from.take(q), f.take(q), b_from[:, q], b[:, q], u0[:, q],
                                           wl_[:, q], Wm_[:, :, q], method=newton, stats=stats)
            uu[:, q], lam[:, q], ok[q] = uq, lq, okq
        bad[:] |= ~ok
        return uu, lam, f

    def record(t, phase, lam=None):
        i = out_index.get(float(t))
        if i is None:
            return
        uo = u
        out.u[i][:, cols] = uo if observe is None else observe @ uo
        if react is not None:
            if lam is None:
                lam = _dynamic_multipliers(phase, t)
            out.reaction.value[i][:, cols] = react.rows[phase] @ lam

    def _dynamic_multipliers(phase, t):
        """The multipliers of the solve the system makes at the current state (dynamic / flowing)."""
        if kd in (DYN_ELASTIC, DYN_VISCO):
            _, lam = dyn_accel(phase, t, u, v, wl, Wm)
            return lam
        _, lam = flow_rate(phase, t, u, wl, Wm, v)
        return lam

    def dyn_accel(phase, t, U, V, WL, WM):
        kkt, _ = batch_inputs.phase(phase)
        A = A_(phase)
        f = forces(t).value(U)
        b, bd = targets(phase, t)
        fi = fb.force(U, V, WL, WM)
        res = A.T @ U - b
        c = 2.0 * omega * (A.T @ V - bd) + omega ** 2 * res
        acc, lam = kkt.solve(f - fi, c)
        return acc, lam

    def flow_rate(phase, t, U, WL, WM, V0):
        A = A_(phase)
        f = forces(t).value(U)
        b, bd = targets(phase, t)
        fw = fb.force(U, U, WL, WM)
        rhs_c = bd - omega * (A.T @ U - b)
        live = np.flatnonzero(~(bad | uns))
        Vn = V0.copy()
        lam = np.zeros((A.shape[1], P))
        if live.size:
            sb = _SubBatch(fb, live) if live.size < P else fb
            z = np.zeros(live.size)
            lr = Law(LAW_PARTS, z, coef.eta[0, live], z, z, coef.eta[1, live], z)
            vq, lq, okq, _ = equilibrium(sb, phase, (f - fw)[:, live], rhs_c[:, live], V0[:, live],
                                         wl[:, live], Wm[:, :, live], method=newton, stats=stats, law=lr,
                                         rate=U[:, live])
            Vn[:, live], lam[:, live] = vq, lq
            bad[live[~okq]] = True
        return Vn, lam

    def w_rates(U, V, WL, WM):
        """The internal stresses' rates of the flowing and dynamic viscous forms: per Lame part
        dw_a/dt = -alpha_a w_a + g_a dE_a/dt (St. Venant-Kirchhoff springs), or with neo-Hookean springs one
        tensor, dW/dt = -alpha W + (g / k) dS_nh/dt, W = 2 W_m (docs/three_element_model.md section 5)."""
        if fb.nh_springs:           # gamma = g / k, 0 for a pure flow (E = 0: no spring, no drive)
            gam = np.divide(coef.g[1], 2.0 * coef.k[1], out=np.zeros(P), where=coef.k[1] != 0)
            return (0.0 * WL, -coef.alpha[1] * WM + gam * fb.nh_stress(U, V))
        trd, Ed = fb.strains(U, V)
        return (-coef.alpha[0] * WL + coef.g[0] * trd, -coef.alpha[1] * WM + coef.g[1] * Ed)

    jac = np.empty(P)

    lost = np.full(P, np.inf)

    def check(U, t):
        """Divergence (|u| past the limit, or non-finite) and inverted cells (det F <= 0: SVK has no
        barrier against it, and a collapsed block is not an answer) end a point; ``t`` (s): when."""
        big = np.abs(U).max(axis=0)
        min_jacobian(fb.dim, op.geometry, U, jac)
        gone = ~(big <= limit) | ~(jac > 0.0)
        lost[gone & ~uns] = t
        uns[:] |= gone

    prev = None
    for t_a, t_b in zip(bps[:-1], bps[1:]):
        poll()
        phase = sched.active(t_a)
        if kd == QS_ELASTIC:
            u, lam, prev = solve_eq(phase, t_a, u, wl, Wm, prev)
            check(u, t_a)
            record(t_a, phase, lam)
            continue
        if kd == QS_MAXWELL:
            u, lam, prev = solve_eq(phase, t_a, u, wl, Wm, prev)
            check(u, t_a)
            record(t_a, phase, lam)
        elif kd == QS_FLOW:
            v, lam = flow_rate(phase, t_a, u, wl, Wm, v)
            record(t_a, phase, lam)
        else:
            kkt, _ = batch_inputs.phase(phase)
            A = A_(phase)
            _, bd = problem.target_at(phase, t_a, cols)
            dv, _ = kkt.solve(np.zeros((n, P)), (A.T @ v) - bd)     # impulse projection, as small strain
            v = v + dv
            record(t_a, phase)
        steps = substeps * max(1, int(np.ceil((t_b - t_a) / h - 1e-9)))
        dt = (t_b - t_a) / steps
        seg[0] = t_a
        for s in range(steps):
            poll()                   # a caller's stop ends the batch here, not after it (kernels.interrupt)
            t = t_a + s * dt
            if kd in (DYN_ELASTIC, DYN_VISCO):
                def F(tt, y):
                    U, V, WL, WM = y
                    acc, _ = dyn_accel(phase, tt, U, V, WL, WM)
                    if kd == DYN_VISCO:
                        return (V, acc) + w_rates(U, V, WL, WM)
                    return (V, acc, 0.0 * WL, 0.0 * WM)
                y = (u, v, wl, Wm)
            elif kd == QS_MAXWELL:
                ustage = [u]

                def F(tt, y):
                    WL, WM = y
                    uq, _, _ = solve_eq(phase, tt, ustage[0], WL, WM, prev_of(tt))
                    ustage[0] = uq
                    if fb.nh_springs:       # dH/dt = alpha S = alpha (S_nh(E) - H), H = 2 k_mu W_m
                        return (0.0 * WL, coef.alpha[1] * (fb.nh_stress(uq) / (2.0 * coef.k[1]) - WM))
                    tr, E = fb.strains(uq)
                    return (coef.alpha[0] * (tr - WL), coef.alpha[1] * (E - WM))
                y = (wl, Wm)
            else:                           # QS_FLOW
                vstage = [v]

                def F(tt, y):
                    U, WL, WM = y
                    vq, _ = flow_rate(phase, tt, U, WL, WM, vstage[0])
                    vstage[0] = vq
                    return (vq,) + w_rates(U, vq, WL, WM)
                y = (u, wl, Wm)
            if kd == QS_MAXWELL:
                # the stages' equilibria start from the last one; their loads' continuation from the step's start
                f0, _ = loads(phase, t)
                prev_of = lambda tt, ps=f0: ps
            k1 = F(t, y)
            k2 = F(t + 0.5 * dt, tuple(a + 0.5 * dt * b for a, b in zip(y, k1)))
            k3 = F(t + 0.5 * dt, tuple(a + 0.5 * dt * b for a, b in zip(y, k2)))
            k4 = F(t + dt, tuple(a + dt * b for a, b in zip(y, k3)))
            y = tuple(_rk4_combine(a, b1, b2, b3, b4, dt) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4))
            if kd in (DYN_ELASTIC, DYN_VISCO):
                u, v, wl, Wm = y
            elif kd == QS_MAXWELL:
                wl, Wm = y
                u = ustage[0]           # the last stage's equilibrium: the next solve's start
            else:
                u, wl, Wm = y
            if kd != QS_MAXWELL:
                check(u, t + dt)
                res = np.abs(A_(phase).T @ u - targets(phase, t + dt)[0])
                drift[:] = np.maximum(drift, np.where(uns | bad, 0.0, res.max(axis=0) if res.size else 0.0))
                for arr in (u, v, wl, Wm):
                    arr[..., uns | bad] = 0.0
            if (uns | bad).all():
                break
        seg[0] = None
        out.n_steps[cols] += steps
        if (uns | bad).all():
            break
    # the last output: its state
    phase = sched.active(t_end)
    if kd in (QS_ELASTIC, QS_MAXWELL):
        u, lam, prev = solve_eq(phase, t_end, u, wl, Wm, prev)
        check(u, t_end)
        record(t_end, phase, lam)
    else:
        if kd == QS_FLOW:
            v, lam = flow_rate(phase, t_end, u, wl, Wm, v)
            record(t_end, phase, lam)
        else:
            record(t_end, phase)
    out.unstable[cols] = uns
    out.drift[cols] = drift
    failed[cols] = bad & ~uns
    if lost_at is not None:
        lost_at[cols] = lost
