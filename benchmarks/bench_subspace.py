"""RK4 in the invariant subspace (kernels/subspace.py) against RK4 on the full state, same points.

The scene the closed form refuses: an agar-like block (75 x 30 mm, NX x NY cells, union-jack
triangles) on a fixed floor, two top nodes pushed 1 and 1.5 mm over 1 s, one released at 2 s and
the other at 3 s, and an off-centre pressure put on over 0.5 s, partly lifted at 2.5 s and lifted
at 4 s; eight inner markers (a row at 10 mm and one at 20 mm height) observed every 0.5 s to 6 s. A three-element grid of P points (E, C_ela, C_vis, one nu), the
step the engine's default chooses (half the stability limit).

For each mesh it reports, medians of ``--repeats`` alternating runs of :func:`kernels.simulate` with
``subspace=False`` and ``True`` (a fresh problem each, so the basis build is counted):

* the wall time of each and their ratio;
* the cost per RK4 step and point: the full state's, and the subspace's integration alone (the
  run minus its set-up: basis, reduced operators and forcing, timed separately);
* the basis size per phase and its set-up's KKT solves;
* the largest difference of the marker displacements, relative to the largest one;
* on the finest mesh, the subspace alone on ``--many`` points of the same distribution (the
  basis built once, then no KKT solve per point): its cost per point against the full state's
  per point of the 16-point run.

and in 3D (``--no-3d`` leaves it out): the same scene on the 75 x 30 x 75 mm box at 28 x 12 x 28
cells (10,933 nodes, the 3D benchmarks' box), two nodes pushed and released, a 40 mm disc of
pressure; the full state on 2 points (one run: each costs tens of seconds), the subspace on
``--many-3d`` points, basis included: points per minute each way.

Run from the repository root::

    python benchmarks/bench_subspace.py            # about 1-2 minutes
    python benchmarks/bench_subspace.py --quick    # smoke run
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

import numpy as np  # noqa: E402

import kernels.problem as kp  # noqa: E402
from kernels import (ConstraintSchedule, ConstraintSet, FEProblem, Load, PiecewiseLinear,  # noqa: E402
                     box_mesh, disc_pressure_load, edge_pressure_load, fixed_floor, interpolation_matrix,
                     material_batch, pushed_nodes, rectangle_mesh, simulate, tet_interpolation_matrix)

MARKERS = np.array([[x, y] for y in (0.01, 0.02) for x in (0.015, 0.03, 0.045, 0.06)])   # (m)


def scene(nx: int, ny: int) -> FEProblem:
    mesh = rectangle_mesh(0.075, 0.03, nx, ny, "union_jack")
    top = mesh.boundary_nodes("top")
    floor = fixed_floor(mesh)
    a = pushed_nodes(mesh, [top[nx // 5]], -1e-3, PiecewiseLinear.ramp_hold(1.0))
    b = pushed_nodes(mesh, [top[3 * nx // 5]], -1.5e-3, PiecewiseLinear.ramp_hold(1.0))
    load = Load("w", edge_pressure_load(mesh, 0.075, 0.01, 0.03, 2000.0),
                PiecewiseLinear((0.0, 0.5, 2.5, 2.5, 4.0, 4.0), (0.0, 1.0, 1.0, 0.3, 0.3, 0.0)))
    return FEProblem(mesh, 0.075, 1185.0, ConstraintSchedule(
        ((0.0, ConstraintSet((floor, a, b))), (2.0, ConstraintSet((floor, b))), (3.0, ConstraintSet((floor,))))),
        [load])


def scene_3d(cells):
    """The two-release scene on the box (m): the pushed nodes the top nodes nearest (15, 37.5) and
    (45, 37.5) mm, the disc centred at (37.5, 37.5) mm."""
    mesh = box_mesh(0.075, 0.03, 0.075, *cells)
    top = mesh.boundary_nodes("top")
    xz = mesh.nodes[top][:, [0, 2]]
    near = lambda x, z: int(top[np.argmin((xz[:, 0] - x) ** 2 + (xz[:, 1] - z) ** 2)])
    floor = fixed_floor(mesh)
    a = pushed_nodes(mesh, [near(0.015, 0.0375)], -1e-3, PiecewiseLinear.ramp_hold(1.0))
    b = pushed_nodes(mesh, [near(0.045, 0.0375)], -1.5e-3, PiecewiseLinear.ramp_hold(1.0))
    load = Load("w", disc_pressure_load(mesh, (0.0375, 0.0375), 0.02, 500.0),
                PiecewiseLinear((0.0, 0.5, 2.5, 2.5, 4.0, 4.0), (0.0, 1.0, 1.0, 0.3, 0.3, 0.0)))
    return FEProblem(mesh, None, 1185.0, ConstraintSchedule(
        ((0.0, ConstraintSet((floor, a, b))), (2.0, ConstraintSet((floor, b))), (3.0, ConstraintSet((floor,))))),
        [load])


MARKERS_3D = np.array([[x, y, 0.0375] for y in (0.01, 0.02) for x in (0.015, 0.03, 0.045, 0.06)])


def run_3d(cells, mats_full, mats_many, t):
    """(row): wall and points per minute of the full state and of the subspace (basis included)."""
    out = {}
    for name, mats, sub in (("full", mats_full, False), ("subspace", mats_many, True)):
        prob = scene_3d(cells)
        obs = tet_interpolation_matrix(prob.mesh, MARKERS_3D)
        t0 = time.perf_counter()
        res = simulate(prob, mats, t, subspace=sub, observe=obs)
        wall = time.perf_counter() - t0
        out[name] = dict(points=mats.n_points, wall_s=wall, points_per_min=60.0 * mats.n_points / wall,
                         in_subspace=int((res.subspace_dim > 0).sum()), median_steps=int(np.median(res.n_steps)),
                         u=res.u)
    q = mats_full.n_points
    full_u, sub_u = out["full"].pop("u"), out["subspace"].pop("u")[..., :q]     # the same first points
    return dict(cells=list(cells), **out,
                max_rel_diff=float(np.abs(sub_u - full_u).max() / np.abs(full_u).max()),
                ratio=out["subspace"]["points_per_min"] / out["full"]["points_per_min"])


def materials(P: int):
    rng = np.random.default_rng(7)
    return material_batch("three_element", E=10 ** rng.uniform(3.5, 4.5, P), C_ela=10 ** rng.uniform(2.0, 3.0, P),
                          C_vis=10 ** rng.uniform(4, 5, P), nu=0.4)


def one(nx, ny, mats, t, subspace):
    """(wall s, set-up s, result, problem): a fresh problem, the set-up timed by wrapping it."""
    prob = scene(nx, ny)
    setup = [0.0]
    orig_basis, orig_red = kp.build_basis, kp.ReducedBatch

    def timed(f):
        def g(*a, **k):
            t0 = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                setup[0] += time.perf_counter() - t0
        return g

    kp.build_basis, kp.ReducedBatch = timed(orig_basis), timed(orig_red)
    try:
        t0 = time.perf_counter()
        res = simulate(prob, mats, t, subspace=subspace, observe=interpolation_matrix(prob.mesh, MARKERS))
        wall = time.perf_counter() - t0
    finally:
        kp.build_basis, kp.ReducedBatch = orig_basis, orig_red
    return wall, setup[0], res, prob


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="one small mesh, one repeat")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--points", type=int, default=16)
    ap.add_argument("--many", type=int, default=1024, help="points of the subspace-only run")
    ap.add_argument("--many-3d", type=int, default=2000, help="points of the 3D subspace run")
    ap.add_argument("--no-3d", action="store_true", help="leave the 3D box out")
    ap.add_argument("--out", default=str(REPO_ROOT / "benchmarks" / "bench_subspace.json"))
    args = ap.parse_args(argv)
    meshes = [(24, 10)] if args.quick else [(48, 20), (96, 40)]
    repeats = 1 if args.quick else args.repeats
    t = np.linspace(0.0, 6.0, 13)
    mats = materials(4 if args.quick else args.points)
    simulate(scene(8, 4), mats.take([0]), t)           # compile / load the JIT cache outside the timing
    rows = []
    for nx, ny in meshes:
        walls = {False: [], True: []}
        setups = []
        for _ in range(repeats):
            for sub in (False, True):
                wall, setup, res, prob = one(nx, ny, mats, t, sub)
                walls[sub].append(wall)
                if sub:
                    setups.append(setup)
                    red, basis = res, next(b for b in prob._subspace.values() if b is not None)
                else:
                    full = res
        steps = int(np.median(full.n_steps))
        in_sub = int((red.subspace_dim > 0).sum())
        wf, ws, su = (float(np.median(x)) for x in (walls[False], walls[True], setups))
        P = mats.n_points
        row = dict(mesh=f"{nx} x {ny}", n_dofs=prob.mesh.n_dofs, points=P, in_subspace=in_sub,
                   median_steps=steps, full_s=wf, subspace_s=ws, ratio=wf / ws, setup_s=su,
                   full_step_us=1e6 * wf / full.n_steps.sum(),
                   subspace_step_us=1e6 * max(ws - su, 0.0) / red.n_steps[red.subspace_dim > 0].sum()
                   if in_sub else float("nan"),
                   dims={str(k): v for k, v in basis.dims.items()}, basis_solves=basis.n_solves,
                   max_rel_diff=float(np.abs(red.u - full.u).max() / np.abs(full.u).max()))
        rows.append(row)
        print(f"{row['mesh']:>8} ({row['n_dofs']} dofs), {P} points ({in_sub} in the subspace), "
              f"{steps} steps: full {wf:.2f} s, subspace {ws:.2f} s ({row['ratio']:.1f}x; set-up {su:.2f} s); "
              f"per step and point {row['full_step_us']:.0f} us against {row['subspace_step_us']:.2f} us; "
              f"basis {row['dims']} ({basis.n_solves} solves); largest difference {row['max_rel_diff']:.1e} "
              "of the largest displacement")
    nx, ny = meshes[-1]
    many = materials(64 if args.quick else args.many)
    runs = [one(nx, ny, many, t, True) for _ in range(repeats)]
    wall = float(np.median([r[0] for r in runs]))
    res = runs[0][2]
    full_per_point = rows[-1]["full_s"] / rows[-1]["points"]
    many_row = dict(mesh=f"{nx} x {ny}", points=many.n_points, in_subspace=int((res.subspace_dim > 0).sum()),
                    median_steps=int(np.median(res.n_steps)), subspace_s=wall,
                    setup_s=float(np.median([r[1] for r in runs])), per_point_ms=1e3 * wall / many.n_points,
                    full_per_point_ms=1e3 * full_per_point, ratio=full_per_point / (wall / many.n_points))
    print(f"{many_row['mesh']}, {many.n_points} points in the subspace alone: {wall:.2f} s "
          f"({many_row['per_point_ms']:.2f} ms a point, set-up {many_row['setup_s']:.2f} s) against "
          f"{many_row['full_per_point_ms']:.0f} ms a point on the full state: {many_row['ratio']:.0f}x")
    box = None
    if not args.no_3d:
        cells = (6, 3, 6) if args.quick else (28, 12, 28)
        many3 = materials(8 if args.quick else args.many_3d)
        box = run_3d(cells, many3.take([0, 1]), many3, t)
        print(f"3D box {cells}: full state {box['full']['points']} points in {box['full']['wall_s']:.1f} s "
              f"({box['full']['points_per_min']:.1f} points/min); subspace {box['subspace']['points']} points in "
              f"{box['subspace']['wall_s']:.1f} s ({box['subspace']['points_per_min']:.0f} points/min, "
              f"{box['subspace']['in_subspace']} in it), {box['ratio']:.0f}x; largest difference "
              f"{box['max_rel_diff']:.1e}")
    out = dict(benchmark="bench_subspace", date=datetime.date.today().isoformat(),
               machine=dict(platform=platform.platform(), cpus=os.cpu_count(), python=platform.python_version()),
               command="python benchmarks/bench_subspace.py" + (" --quick" if args.quick else ""),
               repeats=repeats, rows=rows, many=many_row, box=box)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
