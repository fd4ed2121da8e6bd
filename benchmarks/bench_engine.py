"""The sweep engine against the ways a user would compute the same points without it.

One run on this machine, warm JIT cache, the ultrasonic scene at the default sweep's
mesh (24 x 10, union_jack) and a representative three-element point:

1. engine: batched quasi-static RK4 at the sweeps' step (0.25 of the stability limit);
2. per-point ``scipy.integrate.solve_ivp`` (BDF, sparse Jacobian) on the paper's dynamic
   eq. (9), constraints eliminated (the floor fixes DOFs);
3. per-point plain NumPy/SciPy-sparse RK4 of the engine's quasi-static algorithm
   (``benchmarks/bench_step.py``'s PlainRK4, same equations and factorization);
4. how cost grows: time per point against nodes (log-log slope), time against the
   number of points, and the peak memory of a 1,000,000-point sweep streaming to HDF5;
5. the arithmetic and memory traffic of one batched RK4 step against this machine's
   measured peak (a large dense matmul for flop/s, a large array copy for bytes/s).

    python benchmarks/bench_engine.py [--quick] [--out benchmarks/bench_engine.json]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))
sys.path.insert(0, str(REPO_ROOT / "benchmarks"))

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from kernels import simulate, simulate_exact, stability  # noqa: E402
from sweep.engine.evaluate import evaluate_points  # noqa: E402
from sweep.engine.runner import warm_jit  # noqa: E402
from sweep.engine.spec import DEFAULT_SPEC, validate_spec  # noqa: E402
from sweep.analyses.study import StudyPoint, scene_problem  # noqa: E402

DT_FRACTION = 0.25


def best_time(fn, repeats=3):
    best = np.inf
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return out, best


def engine_per_point(point, nx, ny, batch=64):
    prob, obs, t = scene_problem(point, nx, ny)
    mats = point.materials(batch)
    res, sec = best_time(lambda: simulate(prob, mats, t, observe=obs, safety=DT_FRACTION))
    return res.u[-1, :, 0] * 1e3, sec / batch, int(res.n_steps[0]), prob


def dynamic_solve_ivp(point, nx, ny, rtol):
    """solve_ivp BDF on eq. (9) for one point: state (u, v, w_lam, w_mu) on the free DOFs."""
    prob, obs, t = scene_problem(point, nx, ny)
    mats = point.materials()
    k, eta, alpha, g, _ = (c[:, 0] for c in mats.part_coefficients())
    A = prob.schedule.phases[0][1].A.tocsc()
    fixed = np.unique(A.indices)                 # the floor's constraints fix single DOFs
    free = np.setdiff1d(np.arange(prob.mesh.n_dofs), fixed)
    n = free.size
    Jl = prob.J_lam.tocsr()[free][:, free]
    Jm = prob.J_mu.tocsr()[free][:, free]
    Minv = sp.diags(1.0 / prob.mass[free])
    I, Z = sp.identity(n, format="csr"), sp.csr_matrix((n, n))
    L = sp.bmat([[Z, I, Z, Z],
                 [Z, -Minv @ (eta[0] * Jl + eta[1] * Jm), -Minv @ Jl, -Minv @ Jm],
                 [Z, g[0] * I, -alpha[0] * I, Z],
                 [Z, g[1] * I, Z, -alpha[1] * I]], format="csr")
    f = prob.load_at(0.0, np.zeros(1, dtype=np.int64))[0][free, 0]
    c = np.concatenate([np.zeros(n), Minv @ f, np.zeros(2 * n)])
    fun = lambda tt, z: L @ z + c
    t0 = time.perf_counter()
    sol = solve_ivp(fun, (0.0, float(t[-1])), np.zeros(4 * n), method="BDF", jac=L, rtol=rtol,
                    atol=rtol * 1e-6, t_eval=[float(t[-1])])
    sec = time.perf_counter() - t0
    u = np.zeros(prob.mesh.n_dofs)
    u[free] = sol.y[:n, -1]
    return (obs @ u) * 1e3, sec, int(sol.nfev), int(sol.njev), bool(sol.success)


def plain_rk4_per_point(prob, point):
    """Per-point plain NumPy/SciPy RK4 of the quasi-static algorithm at the engine's step."""
    import bench_step as bs

    mats = point.materials()
    inputs = bs.segment_inputs(prob, mats, "quasi_static")
    _, dt_lim, _, _ = stability(prob, mats, "quasi_static", 6.0)
    inputs.dt = 6.0 / np.ceil(6.0 / (DT_FRACTION * dt_lim[0]))
    plain = bs.PlainRK4(prob, inputs)
    steps = int(round(6.0 / inputs.dt))
    Y = np.zeros((3, prob.mesh.n_dofs))
    state = {"unstable": False, "drift": 0.0}
    t0 = time.perf_counter()
    plain.run(Y, steps, state)
    return time.perf_counter() - t0, steps


def machine_peaks():
    a = np.random.default_rng(0).standard_normal((2000, 2000))
    _, t = best_time(lambda: a @ a, 3)
    flops = 2 * 2000**3 / t
    x = np.ones(50_000_000)
    y = np.empty_like(x)
    _, t = best_time(lambda: np.copyto(y, x), 3)
    bw = 2 * x.nbytes / t                       # read + write
    return flops, bw


def step_traffic(prob, P, kkt_nnz, n, m):
    """Flops and bytes of one quasi-static three-element RK4 step (4 stages) on P points."""
    nnz_J = prob.connection.csr[1].size
    per_stage_flops = P * (4 * nnz_J + 2 * kkt_nnz + 14 * n + 6 * m)
    matrix_bytes = nnz_J * (8 + 8 + 8) + kkt_nnz * (8 + 8)       # values + indices, streamed once
    vector_bytes = 8 * P * (3 * n * 6 + 2 * (n + m) * 3)          # state/stage arrays touched
    return 4 * per_stage_flops, 4 * (matrix_bytes + vector_bytes)


MEMORY_SCRIPT = r"""
import json, sys, resource, time
sys.path.insert(0, {root!r})
from sweep.engine.runner import run_sweep
from sweep.engine.spec import validate_spec
spec = validate_spec({spec!r})
t0 = time.perf_counter()
run_sweep(spec, {out!r}, jobs=2, quiet=True, refine=False)
print(json.dumps(dict(seconds=time.perf_counter() - t0,
                      parent_peak_kb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                      children_peak_kb=resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)))
"""


def million_point_memory(n_points):
    """Peak RSS of an elastic sweep of about n_points points (parent and worker, KB)."""
    nE = int(round(n_points / (5 * 4 * 5 * 10)))
    spec = dict(scene="ultrasonic", model="elastic", chunk_size=2048, top_k=5,
                grid=dict(E={"log": [4e3, 3.2e4], "n": nE}, nu={"lin": [0.3, 0.45], "n": 5},
                          offset_mm={"lin": [-4.0, 4.0], "n": 4},
                          marker_height_mm={"lin": [6.0, 22.0], "n": 5},
                          marker_x_mm={"lin": [-2.0, 2.0], "n": 10}),
                refine=False)
    with tempfile.TemporaryDirectory() as d:
        out = str(Path(d) / "m.h5")
        p = subprocess.run([sys.executable, "-c", MEMORY_SCRIPT.format(root=str(REPO_ROOT), spec=spec, out=out)],
                           capture_output=True, text=True, check=True)
        r = json.loads(p.stdout.strip().splitlines()[-1])
        r["file_mb"] = Path(out).stat().st_size / 1e6 if Path(out).exists() else None
    r["n_points"] = validate_spec(spec).n_points()
    return r


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small memory test, fewer meshes")
    ap.add_argument("--out", default=str(REPO_ROOT / "benchmarks" / "bench_engine.json"))
    args = ap.parse_args(argv)
    warm_jit()
    point = StudyPoint()
    nx, ny = 24, 10
    rep = dict(machine=dict(platform=platform.platform(), processor=platform.processor(), cpus=os.cpu_count()),
               created=time.strftime("%Y-%m-%dT%H:%M:%S%z"), mesh=[nx, ny], dt_fraction=DT_FRACTION)
    eng_mm, eng_s, steps, prob = engine_per_point(point, nx, ny)
    exact_mm = simulate_exact(prob, point.materials(), [6.0],
                              observe=scene_problem(point, nx, ny)[1]).u[-1, :, 0] * 1e3
    rep["engine"] = dict(seconds_per_point=eng_s, n_steps=steps,
                         error_vs_exact_mm=float(np.abs(eng_mm - exact_mm).max()))
    prob_e, obs_e, t_e = scene_problem(point, nx, ny)
    mats64 = point.materials(64)
    _, ex_s = best_time(lambda: simulate_exact(prob_e, mats64, t_e, observe=obs_e))
    rep["engine_exact_path"] = dict(seconds_per_point=ex_s / 64)
    ivp_mm, ivp_s, nfev, njev, ok = dynamic_solve_ivp(point, nx, ny, rtol=1e-6)
    rep["solve_ivp_bdf_dynamic"] = dict(seconds_per_point=ivp_s, nfev=nfev, njev=njev, success=ok,
                                        marker_difference_vs_engine_mm=float(np.abs(ivp_mm - eng_mm).max()))
    pl_s, pl_steps = plain_rk4_per_point(prob, point)
    rep["plain_rk4_quasi_static"] = dict(seconds_per_point=pl_s, n_steps=pl_steps)
    rep["ratio_solve_ivp_over_engine"] = ivp_s / eng_s
    rep["ratio_plain_over_engine"] = pl_s / eng_s
    rep["ratio_plain_over_exact_path"] = pl_s / rep["engine_exact_path"]["seconds_per_point"]
    rep["ratio_solve_ivp_over_exact_path"] = ivp_s / rep["engine_exact_path"]["seconds_per_point"]
    # scaling with nodes
    meshes = ((12, 5), (24, 10), (48, 20)) if args.quick else ((12, 5), (24, 10), (48, 20), (96, 40))
    nodes, per = [], []
    for mx, my in meshes:
        _, s_pt, _, pr = engine_per_point(point, mx, my, batch=32)
        nodes.append(pr.mesh.n_nodes)
        per.append(s_pt)
    rep["scaling_nodes"] = dict(nodes=nodes, seconds_per_point=per,
                                loglog_slope=float(np.polyfit(np.log(nodes), np.log(per), 1)[0]))
    # time against number of points
    # the grid this figure was measured on: the default sweep's before nu and the offset were
    # widened (kept fixed so that docs/performance.md's figure stays reproducible)
    # RK4 asked for: this is the RK4 engine's scaling (the default integrates this grid exactly in time)
    spec = validate_spec(dict(DEFAULT_SPEC, time_integration="rk4",
                              grid=dict(DEFAULT_SPEC["grid"], nu=[0.3, 0.4, 0.45], offset_mm={"lin": [-4.0, 4.0], "n": 9})))
    pts = spec.points()
    sizes, secs = [64, 256, 1024], []
    for n in sizes:
        _, s = best_time(lambda: evaluate_points(spec.data, {k: v[:n] for k, v in pts.items()}), 2)
        secs.append(s)
    rep["scaling_points"] = dict(points=sizes, seconds=secs,
                                 loglog_slope=float(np.polyfit(np.log(sizes), np.log(secs), 1)[0]))
    # roofline of one batched step
    flops_peak, bw_peak = machine_peaks()
    P = 64
    mats = point.materials(P)
    from kernels.problem import BatchInputs, _ratio
    from kernels.integrators import QS_FLOW, Coefficients, Segment, StepGuard, _rk4_segment
    k, eta, alpha, g, _ = mats.part_coefficients()
    _, _, _, om = stability(prob, mats, "quasi_static", 6.0)
    coef = Coefficients(k, eta, alpha, g, np.ascontiguousarray(eta[1]), om)
    b = BatchInputs(prob, QS_FLOW, _ratio(eta[0, 0], eta[1, 0]), np.arange(P), coef)
    kkt, ph = b.phase(0)
    seg = Segment(*(np.ascontiguousarray(np.repeat(x, P, axis=1)) if x.shape[1] == 1 else x
                    for x in b.segment(0, 0.0)))
    Y = np.zeros((3, prob.mesh.n_dofs, P))
    guard = StepGuard(np.inf, np.zeros(P, dtype=np.bool_), np.zeros(P))
    n_steps = 50
    _, t_step = best_time(lambda: _rk4_segment(QS_FLOW, Y, 0.01, n_steps, ph, coef, seg, guard), 3)
    t_step /= n_steps
    fl, by = step_traffic(prob, P, kkt.nnz, prob.mesh.n_dofs, prob.schedule.phases[0][1].n_constraints)
    rep["roofline"] = dict(points=P, seconds_per_step=t_step, flops_per_step=fl, bytes_per_step=by,
                           achieved_gflops=fl / t_step / 1e9, peak_gflops=flops_peak / 1e9,
                           achieved_gbytes_s=by / t_step / 1e9, peak_gbytes_s=bw_peak / 1e9,
                           flop_fraction=fl / t_step / flops_peak, bandwidth_fraction=by / t_step / bw_peak)
    rep["memory"] = million_point_memory(50_000 if args.quick else 1_000_000)
    Path(args.out).write_text(json.dumps(rep, indent=1))
    e, i, p = rep["engine"], rep["solve_ivp_bdf_dynamic"], rep["plain_rk4_quasi_static"]
    print(f"engine (batched quasi-static RK4, {e['n_steps']} steps): {1e3 * e['seconds_per_point']:.3f} ms/point, "
          f"error vs exact {e['error_vs_exact_mm']:.1e} mm")
    print(f"solve_ivp BDF on dynamic eq. (9), sparse Jacobian, rtol 1e-6: {i['seconds_per_point']:.2f} s/point "
          f"({i['nfev']} RHS, {i['njev']} Jacobians); markers differ from the engine by "
          f"{i['marker_difference_vs_engine_mm']:.2e} mm  -> ratio {rep['ratio_solve_ivp_over_engine']:.0f}x")
    print(f"plain NumPy/SciPy RK4 (same algorithm, one point): {1e3 * p['seconds_per_point']:.2f} ms/point "
          f"-> ratio {rep['ratio_plain_over_engine']:.1f}x")
    print(f"engine exact path (correspondence principle, batched): "
          f"{1e6 * rep['engine_exact_path']['seconds_per_point']:.1f} us/point -> plain RK4 / exact "
          f"{rep['ratio_plain_over_exact_path']:.0f}x, solve_ivp / exact {rep['ratio_solve_ivp_over_exact_path']:.0f}x")
    s = rep["scaling_nodes"]
    print("time per point vs nodes: " + ", ".join(f"{n}: {1e3 * t:.2f} ms" for n, t in zip(s["nodes"], s["seconds_per_point"]))
          + f"; log-log slope {s['loglog_slope']:.2f}")
    s = rep["scaling_points"]
    print("time vs points: " + ", ".join(f"{n}: {t:.2f} s" for n, t in zip(s["points"], s["seconds"]))
          + f"; slope {s['loglog_slope']:.2f}")
    r = rep["roofline"]
    print(f"one batched RK4 step ({P} points): {1e3 * r['seconds_per_step']:.2f} ms, {r['achieved_gflops']:.2f} "
          f"GFLOP/s of {r['peak_gflops']:.1f} ({100 * r['flop_fraction']:.1f} %), {r['achieved_gbytes_s']:.1f} GB/s "
          f"of {r['peak_gbytes_s']:.1f} ({100 * r['bandwidth_fraction']:.0f} %)")
    m = rep["memory"]
    print(f"{m['n_points']}-point elastic sweep to HDF5: {m['seconds']:.0f} s, peak RSS parent "
          f"{m['parent_peak_kb'] / 1e3:.0f} MB, largest worker {m['children_peak_kb'] / 1e3:.0f} MB, file "
          f"{m['file_mb']:.0f} MB")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
