"""Finite strain (kernels/finite.py, kernels/finite_solve.py) on the ultrasonic scene: cost, Newton, FElupe.

The main job's Table I scene at its default 96 x 40 mesh (75 x 30 mm block, h = 75 mm, fixed floor,
500 g on a 40 mm x 75 mm contact as an edge pressure), with :func:`kernels.simulate` and
``subspace=False`` (full state) both ways:

1. **Cost per point and RK4 step**, finite strain against small strain, for each form: quasi-static
   Maxwell (C = 3e5 Pa s), quasi-static three-element (C_ela = 3e4, C_vis = 3e5), dynamic
   three-element (C_ela = 3, C_vis = 300 Pa s, t_out = 2 ms: the dynamic form is only runnable at
   such viscosities) and quasi-static elastic (one equilibrium: finite Newton against the
   small-strain static solve; its cost is per point). Batches of 1 and 8 points (E spread over
   1.5e4..3.2e4 Pa). Both ways warmed up first (JIT, the problem's cached factorizations), then
   ``--repeats`` alternating runs (one fewer for 8 points): medians, and the ratio finite / small of those medians.
2. **Newton convergence at the strains the scenes reach**: the elastic point at E = 1.5e3, 4e3,
   1.5e4, 3.2e4 Pa (the default sweep's range), St. Venant-Kirchhoff and neo-Hookean, with
   ``newton = 'modified'``, ``'newton'`` and ``'auto'``: status, iterations and factorizations
   (:class:`kernels.finite_solve.NewtonStats`, every solve of the run, load halvings included;
   none allowed where the small-strain strain passes 1 (E = 1.5e3): every method fails there and
   the halvings alone cost minutes),
   wall time, the largest |u| and the largest principal Green-Lagrange strain of the solution (and
   of the small-strain solution, which exists for every E). ``--quick`` allows no load halving.
3. **The 3D weight on the deformed top** (:class:`kernels.FollowingDisc`): one neo-Hookean equilibrium of
   the block in 3D (12 x 4 x 12 cells, the 500 g disc 15 mm off centre) with the disc following, against
   the same disc as a dead load and the small-strain solve, at E = 4e3 and 1.5e4 Pa.
4. **The velocity solve's tolerance** (the inertia-free three-element form, 1 and 8 points):
   :data:`kernels.finite_solve.RATE_TOL` against NEWTON_TOL, which it used before: wall time, iterations and
   the largest displacement difference at the output times.
5. **The weight on the deformed contact** (the load of the Table I studies in finite strain: a following
   pressure): one neo-Hookean equilibrium at E = 4e3 and 1.5e4 Pa, on the 96 x 40 mesh and the
   kinematics study's 48 x 20, with the pressure's load stiffness
   in closed form (``kernels.constraints.edge_pressure_stiffness``) against the central differences
   it replaced (one pair of force evaluations per edge node, kept here as the baseline), and the
   small-strain static solve, all in the same run; iterations, LU factorizations and the two
   solutions' largest difference.
6. **FElupe** (``felupe.newtonraphson``, its own assembly and SuperLU solve) on the same nodes,
   cells, fixed floor and nodal loads (per unit thickness: our forces / h), plane strain,
   ``felupe.NeoHookeCompressible`` (the same W): its wall time and its largest displacement
   difference from our ``'newton'`` solution.

Run from the repository root::

    python benchmarks/bench_finite.py            # about 2 minutes on 2 cores
    python benchmarks/bench_finite.py --quick    # smoke run (1 repeat, no load halvings), about 1 minute
    python benchmarks/bench_finite.py --only-disc  # the 3D following disc's section alone
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

import numba  # noqa: E402
import numpy as np  # noqa: E402

import kernels.finite_solve as fs  # noqa: E402
from kernels import (ConstraintSchedule, ConstraintSet, FEProblem, Load, PiecewiseLinear,  # noqa: E402
                     edge_pressure_load, fixed_floor, material_batch, rectangle_mesh, simulate)
from kernels.elements import lame_parameters  # noqa: E402
from kernels.finite import cell_strains  # noqa: E402

H = 0.075
NX, NY = 96, 40


def scene():
    mesh = rectangle_mesh(0.075, 0.03, NX, NY)
    sched = ConstraintSchedule(((0.0, ConstraintSet((fixed_floor(mesh),))),))
    f = edge_pressure_load(mesh, 0.075, 0.0175, 0.0575, 4.905 / (0.04 * 0.075))   # 500 g (Pa)
    return FEProblem(mesh, H, 1000.0, sched, [Load("w", f, PiecewiseLinear.constant())]), f


_STATS = [None]
_run_finite_batch = fs.run_finite_batch


def _counting(*a, **k):            # simulate() passes no stats: count every equilibrium of the run
    k["stats"] = _STATS[0]
    return _run_finite_batch(*a, **k)


fs.run_finite_batch = _counting


def timed(fn):
    t0 = time.perf_counter()
    r = fn()
    return time.perf_counter() - t0, r


def max_principal_strain(prob, u):
    """Largest |principal value| of the Green-Lagrange strain over the cells of u (n_dofs,)."""
    op = prob.finite_operator()
    nc = op.cells.shape[0]
    U = np.ascontiguousarray(u.reshape(-1, 1))
    tr, E = np.empty((nc, 1)), np.empty((nc, 3, 1))
    cell_strains(2, op.geometry, U, U, tr, E, False)
    a, b, c = E[:, 0, 0], E[:, 1, 0], E[:, 2, 0]
    r = np.sqrt(0.25 * (a - b) ** 2 + c ** 2)
    return float(np.max(np.maximum(np.abs(0.5 * (a + b) + r), np.abs(0.5 * (a + b) - r))))


def step_cost(prob, repeats):
    E8 = np.geomspace(1.5e4, 3.2e4, 8)
    cases = [("quasi-static Maxwell", "quasi_static", lambda E: material_batch("maxwell", E=E, nu=0.3, C=3e5), [6.0]),
             ("quasi-static three-element", "quasi_static",
              lambda E: material_batch("three_element", E=E, nu=0.3, C_ela=3e4, C_vis=3e5), [6.0]),
             ("dynamic three-element", "dynamic",
              lambda E: material_batch("three_element", E=E, nu=0.3, C_ela=3.0, C_vis=300.0), [0.002]),
             ("quasi-static elastic (one equilibrium)", "quasi_static",
              lambda E: material_batch("elastic", E=E, nu=0.3), [6.0])]
    rows = []
    for name, form, mat, t_out in cases:
        for P in (1, 8):
            m = mat(E8 if P == 8 else [1.5e4])
            run = {kin: (lambda kin=kin: simulate(prob, m, t_out, form=form, kinematics=kin, subspace=False,
                                                  on_unstable="flag")) for kin in ("small", "finite")}
            if P == 1:          # warm-up: JIT and the problem's cached factorizations (shared by the P = 8 runs)
                res = {kin: run[kin]() for kin in run}
            walls = {"small": [], "finite": []}
            for _ in range(repeats if P == 1 else max(1, repeats - 1)):
                for kin in ("small", "finite"):
                    w, res[kin] = timed(run[kin])
                    walls[kin].append(w)
            st = {kin: list(res[kin].status) for kin in res}
            steps = {kin: int(res[kin].n_steps.sum()) for kin in res}
            med = {kin: float(np.median(walls[kin])) for kin in walls}
            per = {kin: med[kin] / max(steps[kin], P) for kin in med}      # per point-step (elastic: per point)
            ux = {kin: float(np.nanmax(np.abs(res[kin].u))) for kin in res}
            row = dict(case=name, form=form, points=P, steps_per_point=steps["finite"] / P,
                       small_s=med["small"], finite_s=med["finite"], small_runs=walls["small"],
                       finite_runs=walls["finite"], small_per_point_step_s=per["small"],
                       finite_per_point_step_s=per["finite"], ratio=med["finite"] / med["small"],
                       status=st, max_u_mm=dict(small=ux["small"] * 1e3, finite=ux["finite"] * 1e3))
            rows.append(row)
            print(f"{name}, P = {P}: {row['steps_per_point']:.0f} steps a point; small {med['small']:.3f} s, "
                  f"finite {med['finite']:.3f} s ({per['finite'] * 1e3:.1f} ms a point-step): "
                  f"{row['ratio']:.1f}x; status {set(st['finite'])}", flush=True)
    return rows


def newton_table(prob, repeats, quick):
    rows, sols = [], {}
    halvings = fs.MAX_HALVINGS
    for law in ("svk", "neo_hookean"):
        for E in (1.5e3, 4e3, 1.5e4, 3.2e4):
            m = material_batch("elastic", E=[E], nu=0.3)
            small = simulate(prob, m, [6.0], subspace=False, on_unstable="flag")
            eps_small = max_principal_strain(prob, small.u[0, :, 0])
            # where the small-strain strain passes 1 every method fails and each load halving costs tens
            # of seconds of failing full Newton (the NH newton run took 181 s): one try, no halving
            one_go = quick or eps_small > 1.0
            for method in ("modified", "newton", "auto"):
                if one_go:
                    fs.MAX_HALVINGS = 0
                try:
                    walls = []
                    for k in range(repeats):
                        _STATS[0] = fs.NewtonStats()
                        w, r = timed(lambda: simulate(prob, m, [6.0], kinematics="finite", subspace=False,
                                                      on_unstable="flag", hyperelastic=law, newton=method))
                        walls.append(w)
                        if r.status[0] != "ok" or w > 5.0:     # a failure or a slow one is timed once
                            break
                finally:
                    fs.MAX_HALVINGS = halvings
                s = _STATS[0]
                ok = r.status[0] == "ok"
                u = r.u[0, :, 0]
                row = dict(law=law, E=E, method=method, status=str(r.status[0]), wall_s=float(np.median(walls)),
                           runs=walls, solves=s.solves, iterations=s.iterations, factorizations=s.factorizations,
                           max_iterations=s.max_iterations, max_u_mm=float(np.abs(u).max() * 1e3) if ok else None,
                           max_strain=max_principal_strain(prob, u) if ok else None,
                           small_strain_max_strain=eps_small, small_max_u_mm=float(np.abs(small.u).max() * 1e3),
                           max_halvings=0 if one_go else halvings)
                rows.append(row)
                if ok:
                    sols[(law, E, method)] = u
                print(f"{law:>11} E = {E:7.0f}: {method:>8} {row['status']:>6} {row['wall_s']:7.2f} s, "
                      f"{s.iterations} iterations in {s.solves} solves, {s.factorizations} factorizations; "
                      f"strain {row['max_strain'] if ok else float('nan'):.3f} (small strain: {eps_small:.3f})",
                      flush=True)
    return rows, sols


def _central_difference_stiffness(self, U, q):
    """The following pressure's stiffness as it was built before the closed form: central differences of
    its nodal forces, one pair per edge node (the baseline of :func:`following_load`)."""
    import scipy.sparse as sp
    from kernels import FollowingPressure

    n = self.dead.shape[0]
    rows, cols, vals = [], [], []
    for fp, amp in self.follow:
        if amp == 0.0:
            continue
        one = fs.Forces(np.zeros((n, 1)), [(FollowingPressure(fp.thickness, fp.x_lo[[q]], fp.x_hi[[q]],
                                                              fp.pressure[[q]], fp.side), amp)], self.surfaces, self.X)
        h = 1e-7 * max(float(np.ptp(self.X[:, 0])), 1e-12)
        for j in self.surfaces[fp.surface_key()]:
            Up, Um = U.copy(), U.copy()
            Up[2 * j] += h
            Um[2 * j] -= h
            d = (one.value(Up, [0]) - one.value(Um, [0]))[:, 0] / (2 * h)
            nz = np.flatnonzero(d)
            rows.append(nz)
            cols.append(np.full(nz.size, 2 * j))
            vals.append(d[nz])
    if not rows:
        return sp.csr_matrix((n, n))
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))


def following_load(prob, repeats):
    """The weight on the deformed contact (the Table I studies' load in finite strain): one neo-Hookean
    equilibrium with the following pressure's stiffness in closed form against central differences (the
    earlier code, :func:`_central_difference_stiffness`), and the small-strain static solve, same run."""
    from kernels import FollowingPressure

    p = 4.905 / (0.04 * 0.075)
    closed = fs.Forces.stiffness
    rows = []
    for (nx, ny), E in [((NX, NY), 4e3), ((NX, NY), 1.5e4), ((48, 20), 4e3), ((48, 20), 1.5e4)]:
        mesh = prob.mesh if (nx, ny) == (NX, NY) else rectangle_mesh(0.075, 0.03, nx, ny)
        sched = ConstraintSchedule(((0.0, ConstraintSet((fixed_floor(mesh),))),))
        f = edge_pressure_load(mesh, 0.075, 0.0175, 0.0575, p)
        fol = FEProblem(mesh, H, 1000.0, sched,
                        [Load("w", f, PiecewiseLinear.constant(), FollowingPressure(H, 0.0175, 0.0575, p))])
        m = material_batch("elastic", E=[E], nu=0.3)
        walls = {"small": [], "closed form": [], "central differences": []}
        sol, its = {}, {}
        for rep in range(repeats + 1):          # the first round warms up (JIT, the problem's factorizations)
            for way in walls:
                fs.Forces.stiffness = _central_difference_stiffness if way == "central differences" else closed
                st = fs.NewtonStats()
                _STATS[0] = st
                kin = "small" if way == "small" else "finite"
                try:
                    w, r = timed(lambda: simulate(fol, m, [1.0], form="quasi_static", kinematics=kin,
                                                  hyperelastic="neo_hookean", subspace=False, on_unstable="flag"))
                finally:
                    fs.Forces.stiffness = closed
                if rep:
                    walls[way].append(w)
                sol[way], its[way] = r.u[0, :, 0], (st.iterations, st.factorizations, r.status[0])
        med = {k: float(np.median(v)) for k, v in walls.items()}
        row = dict(cells=[nx, ny], E=E, law="neo_hookean", small_s=med["small"], closed_s=med["closed form"],
                   central_s=med["central differences"], speedup=med["central differences"] / med["closed form"],
                   ratio_to_small=med["closed form"] / med["small"],
                   iterations=dict(closed=its["closed form"][:2], central=its["central differences"][:2]),
                   status=dict(closed=its["closed form"][2], central=its["central differences"][2]),
                   max_u_mm=float(np.abs(sol["closed form"]).max() * 1e3),
                   max_abs_diff_mm=float(np.abs(sol["closed form"] - sol["central differences"]).max() * 1e3))
        rows.append(row)
        print(f"following weight, {nx} x {ny}, E = {E:.0f}: closed form {med['closed form']:.3f} s, central differences "
              f"{med['central differences']:.3f} s ({row['speedup']:.1f}x), small {med['small']:.4f} s; "
              f"iterations/LU {row['iterations']}; solutions differ by {row['max_abs_diff_mm']:.1e} mm", flush=True)
    return rows


def following_disc(repeats):
    """The 3D weight on the deformed top (kernels.FollowingDisc, its stiffness in closed form): one neo-Hookean
    equilibrium of Table I's block in 3D (75 x 30 x 75 mm, 12 x 4 x 12 cells, fixed floor, 500 g on a 40 mm
    disc 15 mm off centre) with the disc following against the same disc as a dead load, and the small-strain
    static solve, same run: wall time, iterations / LU and the two finite solutions' largest difference."""
    from kernels import FollowingDisc, box_mesh, disc_pressure_load

    mesh = box_mesh(0.075, 0.03, 0.075, 12, 4, 12, "mirrored")
    sched = ConstraintSchedule(((0.0, ConstraintSet((fixed_floor(mesh),))),))
    C, R = np.array([[0.0525, 0.0375]]), 0.02
    p = 4.905 / (np.pi * R ** 2)
    f = disc_pressure_load(mesh, C, R, p)
    probs = {"small": FEProblem(mesh, None, 1000.0, sched, [Load("w", f, PiecewiseLinear.constant())]),
             "following": FEProblem(mesh, None, 1000.0, sched, [Load("w", f, PiecewiseLinear.constant(),
                                                                     FollowingDisc(C, R, np.array([p])))])}
    probs["dead"] = probs["small"]
    rows = []
    for E in (4e3, 1.5e4):
        m = material_batch("elastic", E=[E], nu=0.3)
        walls = {k: [] for k in probs}
        sol, its = {}, {}
        for rep in range(repeats + 1):          # the first round warms up
            for way, pr in probs.items():
                st = fs.NewtonStats()
                _STATS[0] = st
                kin = "small" if way == "small" else "finite"
                w, r = timed(lambda: simulate(pr, m, [1.0], form="quasi_static", kinematics=kin,
                                              hyperelastic="neo_hookean", subspace=False, on_unstable="flag"))
                if rep:
                    walls[way].append(w)
                sol[way], its[way] = r.u[0, :, 0], (st.iterations, st.factorizations, str(r.status[0]))
        med = {k: float(np.median(v)) for k, v in walls.items()}
        row = dict(cells=[12, 4, 12], dofs=int(mesh.n_dofs), E=E, small_s=med["small"], dead_s=med["dead"],
                   following_s=med["following"], iterations=dict(dead=its["dead"][:2], following=its["following"][:2]),
                   status=dict(dead=its["dead"][2], following=its["following"][2]),
                   max_u_mm=float(np.abs(sol["following"]).max() * 1e3),
                   following_vs_dead_mm=float(np.abs(sol["following"] - sol["dead"]).max() * 1e3))
        rows.append(row)
        print(f"3D following disc, E = {E:.0f}: following {med['following']:.3f} s, dead {med['dead']:.3f} s, small "
              f"{med['small']:.4f} s; iterations/LU {row['iterations']}; |u| {row['max_u_mm']:.3f} mm, following "
              f"moves it by {row['following_vs_dead_mm']:.3f} mm", flush=True)
    return rows


def velocity_tolerance(prob, repeats):
    """The flowing form's velocity solve to RATE_TOL against NEWTON_TOL (what it used before): the quasi-static
    three-element points of :func:`step_cost`, 1 and 8 points, alternating runs; iterations (every velocity
    solve) and the largest displacement difference at the output times."""
    rate_tol = fs.RATE_TOL
    E8 = np.geomspace(1.5e4, 3.2e4, 8)
    t = [2.0, 4.0, 6.0]
    rows = []
    for P in (1, 8):
        m = material_batch("three_element", E=E8 if P == 8 else [1.5e4], nu=0.3, C_ela=3e4, C_vis=3e5)
        walls, its, u = {"rate_tol": [], "newton_tol": []}, {}, {}
        for rep in range(repeats + 1):          # the first round warms up
            for way in walls:
                fs.RATE_TOL = rate_tol if way == "rate_tol" else fs.NEWTON_TOL
                st = fs.NewtonStats()
                _STATS[0] = st
                try:
                    w, r = timed(lambda: simulate(prob, m, t, form="quasi_static", kinematics="finite",
                                                  subspace=False, on_unstable="flag"))
                finally:
                    fs.RATE_TOL = rate_tol
                if rep:
                    walls[way].append(w)
                its[way], u[way] = st.iterations, r.u
        med = {k: float(np.median(v)) for k, v in walls.items()}
        d = float(np.nanmax(np.abs(u["rate_tol"] - u["newton_tol"])))
        row = dict(points=P, rate_tol=rate_tol, newton_tol=fs.NEWTON_TOL, rate_tol_s=med["rate_tol"],
                   newton_tol_s=med["newton_tol"], speedup=med["newton_tol"] / med["rate_tol"],
                   iterations=its, max_abs_diff_mm=d * 1e3,
                   max_u_mm=float(np.nanmax(np.abs(u["newton_tol"])) * 1e3))
        rows.append(row)
        print(f"velocity solve to {rate_tol:g} against {fs.NEWTON_TOL:g}, P = {P}: {med['rate_tol']:.3f} s against "
              f"{med['newton_tol']:.3f} s; iterations {its}; displacements differ by {d * 1e3:.1e} mm", flush=True)
    return rows


def felupe_compare(prob, f, sols, repeats):
    import felupe as fe

    mesh = prob.mesh
    out = []
    for E in (4e3, 1.5e4):
        ours = sols.get(("neo_hookean", E, "newton"))
        lam, mu = (float(x) for x in lame_parameters(E, 0.3))
        walls, diff, its = [], None, None
        for _ in range(repeats):
            t0 = time.perf_counter()
            fm = fe.Mesh(np.asarray(mesh.nodes, dtype=float), np.asarray(mesh.cells), "triangle")
            region = fe.RegionTriangle(fm)
            u = fe.FieldPlaneStrain(region, dim=2)
            field = fe.FieldContainer([u])
            bounds = {"floor": fe.Boundary(u, fy=0.0)}
            dof0, dof1 = fe.dof.partition(field, bounds)
            solid = fe.SolidBody(fe.NeoHookeCompressible(mu=mu, lmbda=lam), field)
            F = np.asarray(f).reshape(-1, 2) / H                    # per unit thickness
            idx = np.flatnonzero(np.abs(F).sum(axis=1) > 0)
            load = fe.PointLoad(field, idx, F[idx])
            t1 = time.perf_counter()
            res = fe.newtonraphson(field, items=[solid, load], dof1=dof1, dof0=dof0, tol=1e-12, maxiter=40,
                                   verbose=0)
            t2 = time.perf_counter()
            walls.append((t2 - t0, t2 - t1))
            its = int(res.iterations)
            theirs = field[0].values.ravel()
            if ours is not None:
                diff = float(np.abs(theirs - ours).max())
        row = dict(E=E, law="neo_hookean", felupe_s=float(np.median([w[0] for w in walls])),
                   felupe_solve_s=float(np.median([w[1] for w in walls])), felupe_iterations=its,
                   max_abs_diff_mm=None if diff is None else diff * 1e3,
                   max_u_mm=float(np.abs(theirs).max() * 1e3), felupe=fe.__version__)
        out.append(row)
        print(f"FElupe E = {E:.0f}: {row['felupe_s']:.2f} s ({row['felupe_solve_s']:.2f} s Newton, {its} iterations); "
              f"largest |u| {row['max_u_mm']:.4f} mm, differs from ours by "
              f"{'-' if diff is None else f'{diff * 1e3:.1e}'} mm", flush=True)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="1 repeat, no load halvings")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(REPO_ROOT / "benchmarks" / "bench_finite.json"))
    ap.add_argument("--only-disc", action="store_true",
                    help="rerun the 3D following disc's section alone, the others kept from --out")
    args = ap.parse_args(argv)
    repeats = 1 if args.quick else args.repeats
    t0 = time.perf_counter()
    if args.only_disc:
        out = json.loads(Path(args.out).read_text())
        out["following_disc"] = following_disc(repeats)
        out["following_disc_date"] = datetime.date.today().isoformat()
        Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
        print(f"updated following_disc in {args.out} ({time.perf_counter() - t0:.0f} s)")
        return
    prob, f = scene()
    steps = step_cost(prob, repeats)
    following = following_load(prob, repeats)
    velocity = velocity_tolerance(prob, repeats)
    disc = following_disc(repeats)
    newton, sols = newton_table(prob, repeats, args.quick)
    for r in newton:      # the finite solution's distance from ours with 'newton' (the same equations)
        u = sols.get((r["law"], r["E"], r["method"]))
        ref = sols.get((r["law"], r["E"], "newton"))
        r["max_abs_diff_vs_newton_mm"] = (None if u is None or ref is None else float(np.abs(u - ref).max() * 1e3))
    try:
        felupe = felupe_compare(prob, f, sols, 1 if args.quick else 2)
    except ImportError:
        felupe = None
        print("felupe not installed: no comparison")
    out = dict(benchmark="bench_finite", date=datetime.date.today().isoformat(),
               machine=dict(platform=platform.platform(), cpus=os.cpu_count(), python=platform.python_version(),
                            numpy=np.__version__, numba=numba.__version__,
                            note="2 shared cores, noisy: medians of alternating repeats, ratios from the same run"),
               command="python benchmarks/bench_finite.py" + (" --quick" if args.quick else ""),
               mesh=dict(cells=[NX, NY], nodes=int(prob.mesh.n_nodes), dofs=int(prob.mesh.n_dofs)),
               repeats=repeats, newton_tol=fs.NEWTON_TOL, slow_contraction=fs.SLOW_CONTRACTION,
               step_cost=steps, following=following, velocity_tolerance=velocity, following_disc=disc,
               following_disc_date=datetime.date.today().isoformat(), newton=newton, felupe=felupe,
               wall_s=time.perf_counter() - t0)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out} ({out['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
