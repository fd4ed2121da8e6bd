"""End-to-end throughput: the command a user runs against the plain script a user would write.

Everything below runs in one process, on the same grids, on this machine, so the ratios
compare like with like (the machine is shared: medians of ``--repeats`` runs, and their
spread, are reported):

1. the CLI end to end (``python run_sweep.py run SPEC --no-refine --quiet`` as a subprocess,
   interpreter start-up, imports, checks, worker start and the file included):
   - exact path (closed form in time), 200,000 points, every point's displacements stored,
     1 and 2 jobs; and 1,000,000 points storing only the errors (``store = "errors"``), 2 jobs;
   - RK4 path, 20,000 points, 1 and 2 jobs;
   - one point, 1 and 2 jobs (the fixed cost of a run);
2. ``plain_exact``: the NumPy/SciPy script a user would write for the exact path (written
   here, importing nothing from the engine): its own P1 plane-strain assembly, one ``splu``
   per nu, one solve per (nu, offset), marker interpolation per height, J(6 s) for every
   (E, C_ela, C_vis), every point's displacements and RMS errors written to HDF5. Run as a
   subprocess too (start-up included), and its displacements are checked against the engine's;
3. ``plain_rk4``: a plain NumPy RK4 loop per point of the same quasi-static three-element
   model (one factorized K1 per nu, the engine's own step count), on a sample of the RK4 grid;
4. ``solve_ivp``: per point, SciPy's BDF with the (sparse) Jacobian, rtol 1e-4, on a sample.

5. with ``--memory`` (alone): a 10,000,000-point errors-only and a 1,000,000-point full exact-path
   sweep, with the peak memory of the runner and its workers sampled from /proc.

    python benchmarks/bench_throughput.py [--repeats 3] [--out benchmarks/bench_throughput.json]
    python benchmarks/bench_throughput.py --memory
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np

REPO = Path(__file__).resolve().parents[1]

SCENE = dict(scene="ultrasonic", model="three_element", form="quasi_static",
             hypotheses=dict(floor="fixed", load_model="pressure", nx=24, ny=10))
EXACT_GRID = dict(E={"log": [4e3, 3.2e4], "n": 20}, nu=[0.3, 0.45], C_ela={"log": [3e3, 3e5], "n": 20},
                  C_vis={"log": [3e4, 3e6], "n": 25}, offset_mm={"lin": [-4, 4], "n": 5},
                  marker_height_mm=[10.0, 14.0])                       # 200,000 points
RK4_GRID = dict(E={"log": [4e3, 3.2e4], "n": 10}, nu=[0.3, 0.45], C_ela={"log": [3e3, 3e5], "n": 10},
                C_vis={"log": [3e4, 3e6], "n": 10}, offset_mm={"lin": [-4, 4], "n": 5},
                marker_height_mm=[10.0, 14.0])                         # 20,000 points

# -- the plain NumPy/SciPy exact-path script (self-contained: a user's own code) ------------
PLAIN_EXACT = textwrap.dedent(r'''
    import sys, json, numpy as np, scipy.sparse as sp, scipy.sparse.linalg as spl, h5py
    g = json.loads(sys.argv[1]); out = sys.argv[2]; csv = sys.argv[3]
    W, H, D, nx, ny = 0.075, 0.03, 0.075, 24, 10
    xs, ys = np.linspace(0, W, nx + 1), np.linspace(0, H, ny + 1)
    X, Y = np.meshgrid(xs, ys); nodes = np.column_stack([X.ravel(), Y.ravel()])
    tris = []
    for j in range(ny):                       # union-jack triangulation
        for i in range(nx):
            a, b = j * (nx + 1) + i, j * (nx + 1) + i + 1
            c, d = b + nx + 1, a + nx + 1
            tris += [(a, b, c), (a, c, d)] if (i + j) % 2 == 0 else [(a, b, d), (b, c, d)]
    tris = np.array(tris); n_dofs = 2 * len(nodes)
    P = nodes[tris]                                              # (n_el, 3, 2)
    det = (P[:, 1, 0] - P[:, 0, 0]) * (P[:, 2, 1] - P[:, 0, 1]) - (P[:, 2, 0] - P[:, 0, 0]) * (P[:, 1, 1] - P[:, 0, 1])
    bx = np.stack([P[:, 1, 1] - P[:, 2, 1], P[:, 2, 1] - P[:, 0, 1], P[:, 0, 1] - P[:, 1, 1]], 1) / det[:, None]
    by = np.stack([P[:, 2, 0] - P[:, 1, 0], P[:, 0, 0] - P[:, 2, 0], P[:, 1, 0] - P[:, 0, 0]], 1) / det[:, None]
    B = np.zeros((len(tris), 3, 6)); B[:, 0, 0::2] = bx; B[:, 1, 1::2] = by; B[:, 2, 0::2] = by; B[:, 2, 1::2] = bx
    dofs = np.stack([2 * tris, 2 * tris + 1], 2).reshape(len(tris), 6)
    rows, cols = np.repeat(dofs, 6, 1).ravel(), np.tile(dofs, 6).ravel()
    bottom = np.flatnonzero(nodes[:, 1] == 0); fixed = np.concatenate([2 * bottom, 2 * bottom + 1])
    free = np.setdiff1d(np.arange(n_dofs), fixed)
    # the weight: contact pressure F / (pi R^2) on the chord [xc - R, xc + R] of the top edge
    F, R = 0.5 * 9.80665, 0.02; p = F / (np.pi * R ** 2)
    top = np.flatnonzero(nodes[:, 1] == H); top = top[np.argsort(nodes[top, 0])]; xt = nodes[top, 0]
    offs = np.array(g["offset_mm"]) * 1e-3
    f = np.zeros((n_dofs, offs.size))
    lo, hi = W / 2 + offs - R, W / 2 + offs + R
    for s in range(top.size - 1):
        xa, xb = xt[s], xt[s + 1]; a, b = np.maximum(xa, lo), np.minimum(xb, hi); L = xb - xa
        on = b > a
        f[2 * top[s] + 1] -= np.where(on, p * D * ((xb - a) ** 2 - (xb - b) ** 2) / (2 * L), 0)
        f[2 * top[s + 1] + 1] -= np.where(on, p * D * ((b - xa) ** 2 - (a - xa) ** 2) / (2 * L), 0)
    # markers: Table I's initial positions about the image origin (37.5 mm, height)
    rec = np.genfromtxt([ln for ln in open(csv) if not ln.startswith("#")], delimiter=",", names=True,
                        dtype=None, encoding=None)
    ini = np.sort(rec[rec["t_s"] == 0], order=["trial", "marker"])
    fin = np.sort(rec[rec["t_s"] > 0], order=["trial", "marker"])
    meas = np.stack([fin["x_mm"] - ini["x_mm"], fin["y_mm"] - ini["y_mm"]], 1)          # (n_mk, 2) mm
    trial = ini["trial"]

    def interp(pts):          # (n_mk, 2) m -> (2 n_mk, n_dofs) barycentric weights
        M = np.zeros((2 * len(pts), n_dofs))
        for k, q in enumerate(pts):
            l1 = ((P[:, 1, 1] - P[:, 2, 1]) * (q[0] - P[:, 2, 0]) + (P[:, 2, 0] - P[:, 1, 0]) * (q[1] - P[:, 2, 1])) / det
            l2 = ((P[:, 2, 1] - P[:, 0, 1]) * (q[0] - P[:, 2, 0]) + (P[:, 0, 0] - P[:, 2, 0]) * (q[1] - P[:, 2, 1])) / det
            lam = np.stack([l1, l2, 1 - l1 - l2], 1); e = int(np.argmax(lam.min(1)))
            for m in range(3):
                M[2 * k, 2 * tris[e, m]] = lam[e, m]; M[2 * k + 1, 2 * tris[e, m] + 1] = lam[e, m]
        return M

    E = np.array(g["E"]); Ce = np.array(g["C_ela"]); Cv = np.array(g["C_vis"]); t = 6.0
    J = ((-np.expm1(-E[:, None, None] * t / Ce[None, :, None])) / E[:, None, None] + t / Cv[None, None, :])
    nuv, hs = g["nu"], g["marker_height_mm"]
    shape = (E.size, len(nuv), Ce.size, Cv.size, offs.size, len(hs))
    disp = np.empty(shape + (len(ini), 2))
    for a, nu in enumerate(nuv):
        lam, mu = nu / ((1 + nu) * (1 - 2 * nu)), 1 / (2 * (1 + nu))      # E = 1 Pa
        Dm = np.array([[lam + 2 * mu, lam, 0], [lam, lam + 2 * mu, 0], [0, 0, mu]])
        Ke = D * 0.5 * np.abs(det)[:, None, None] * np.einsum("eki,kl,elj->eij", B, Dm, B)
        K = sp.csc_matrix((Ke.ravel(), (rows, cols)), shape=(n_dofs, n_dofs))
        u1 = np.zeros((n_dofs, offs.size))
        u1[free] = spl.splu(K[free][:, free].tocsc()).solve(f[free])     # one solve per (nu, offset)
        for h, z in enumerate(hs):
            pts = np.stack([37.5 + ini["x_mm"], z + ini["y_mm"]], 1) * 1e-3
            o1 = (interp(pts) @ u1).T.reshape(offs.size, len(ini), 2) * 1e3         # mm per 1/Pa
            disp[:, a, :, :, :, h] = J[:, :, :, None, None, None] * o1[None, None, None]
    res = disp - meas
    rms = {f"trial_{k}": np.sqrt(np.mean(res[..., trial == k, :] ** 2, axis=(-2, -1))) for k in (1, 2)}
    rms["joint_same_offset"] = np.sqrt(np.mean(res ** 2, axis=(-2, -1)))
    with h5py.File(out, "w") as fh:
        fh["displacement_mm"] = disp.reshape(-1, 1, len(ini), 2)
        for k, v in rms.items():
            fh[f"errors/{k}/rms_mm"] = v.ravel()
''')


def spec_file(folder, name, grid, **extra):
    path = Path(folder) / f"{name}.json"
    path.write_text(json.dumps(dict(SCENE, name=name, grid=grid, **extra)))
    return path


def timed(cmd, env=None):
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    dt = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))[:300]} failed:\n{p.stderr[-3000:]}")
    return dt


def cli(spec, out, jobs):
    Path(out).unlink(missing_ok=True)
    return timed([sys.executable, str(REPO / "run_sweep.py"), "run", str(spec), "--out", str(out),
                  "--jobs", str(jobs), "--no-refine", "--quiet"])


def summary(xs):
    return dict(median_s=statistics.median(xs), min_s=min(xs), max_s=max(xs), runs=xs)


def grid_values(grid):
    out = {}
    for k, v in grid.items():
        if isinstance(v, dict) and "log" in v:
            out[k] = np.geomspace(*v["log"], v["n"]).tolist()
        elif isinstance(v, dict):
            out[k] = np.linspace(*v["lin"], v["n"]).tolist()
        else:
            out[k] = list(v)
    return out


# -- plain RK4 loop and solve_ivp: the same quasi-static three-element model, per point -----
def plain_model(nu):
    """K1 (E = 1 Pa plane strain, fixed floor eliminated), its LU and the load of the centred
    weight, on the benchmark mesh; built with scikit-fem-free NumPy (same as PLAIN_EXACT)."""
    ns = {}
    code = PLAIN_EXACT.split("# markers:")[0]       # the assembly part of the plain script
    g = dict(E=[1.0], nu=[nu], C_ela=[1.0], C_vis=[1.0], offset_mm=[0.0], marker_height_mm=[10.0])
    sys_argv = sys.argv
    try:
        sys.argv = ["plain", json.dumps(g), "-", "-"]
        exec(compile(code, "plain_exact", "exec"), ns)
    finally:
        sys.argv = sys_argv
    import scipy.sparse as sp
    import scipy.sparse.linalg as spl

    lam, mu = nu / ((1 + nu) * (1 - 2 * nu)), 1 / (2 * (1 + nu))
    Dm = np.array([[lam + 2 * mu, lam, 0], [lam, lam + 2 * mu, 0], [0, 0, mu]])
    Ke = ns["D"] * 0.5 * np.abs(ns["det"])[:, None, None] * np.einsum("eki,kl,elj->eij", ns["B"], Dm, ns["B"])
    K = sp.csc_matrix((Ke.ravel(), (ns["rows"], ns["cols"])), shape=(ns["n_dofs"], ns["n_dofs"]))
    free = ns["free"]
    Kf = K[free][:, free].tocsc()
    return Kf, spl.splu(Kf), ns["f"][free, 0]


def plain_rk4(model, E, Ce, Cv, n_steps, t_end=6.0):
    """u = u_v + u_d: C_ela K1 du_v/dt = f - E K1 u_v, C_vis K1 du_d/dt = f (the three-element
    solid, quasi-static), RK4 with n_steps steps; returns u(t_end)."""
    Kf, lu, f = model
    h = t_end / n_steps
    uv, ud = np.zeros_like(f), np.zeros_like(f)
    g = lu.solve(f)

    def rhs(v):
        return (g - E * lu.solve(Kf @ v)) / Ce

    for _ in range(n_steps):
        k1 = rhs(uv)
        k2 = rhs(uv + 0.5 * h * k1)
        k3 = rhs(uv + 0.5 * h * k2)
        k4 = rhs(uv + h * k3)
        uv = uv + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        ud = ud + h * g / Cv
    return uv + ud


def plain_bdf(model, E, Ce, Cv, t_end=6.0):
    import scipy.sparse as sp
    from scipy.integrate import solve_ivp

    Kf, lu, f = model
    n = f.size
    g = lu.solve(f)
    jac = sp.diags(np.concatenate([np.full(n, -E / Ce), np.zeros(n)])).tocsc()

    def fun(t, y):
        return np.concatenate([(g - E * lu.solve(Kf @ y[:n])) / Ce, g / Cv])

    sol = solve_ivp(fun, (0.0, t_end), np.zeros(2 * n), method="BDF", jac=jac, rtol=1e-4, atol=1e-12)
    return sol.y[:n, -1] + sol.y[n:, -1]


def _rss(pid) -> int:
    try:
        with open(f"/proc/{pid}/status") as fh:
            for ln in fh:
                if ln.startswith("VmRSS"):
                    return int(ln.split()[1]) * 1024
    except OSError:
        pass
    return 0


def _descendants(pid) -> list:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            for t in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{t}/children") as fh:
                    kids = [int(c) for c in fh.read().split()]
                out += kids
                todo += kids
        except OSError:
            pass
    return out


def memory_run(spec, out, jobs):
    """Wall time, file size and peak RSS (sampled every 0.1 s from /proc: the runner, its largest
    worker, all together) of one CLI run."""
    Path(out).unlink(missing_ok=True)
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, str(REPO / "run_sweep.py"), "run", str(spec), "--out", str(out),
                          "--jobs", str(jobs), "--no-refine", "--quiet"], stdout=subprocess.DEVNULL)
    parent = worker = total = 0
    while p.poll() is None:
        kids = [_rss(k) for k in _descendants(p.pid)]
        rp = _rss(p.pid)
        parent, worker, total = max(parent, rp), max([worker] + kids), max(total, rp + sum(kids))
        time.sleep(0.1)
    if p.returncode != 0:
        raise RuntimeError(f"memory run of {spec} failed")
    return dict(wall_s=time.perf_counter() - t0, file_bytes=Path(out).stat().st_size,
                peak_rss_runner_mib=parent / 2**20, peak_rss_largest_worker_mib=worker / 2**20,
                peak_rss_all_mib=total / 2**20)


def memory(out_json):
    with tempfile.TemporaryDirectory() as tmp:
        big = spec_file(tmp, "exact_10M_errors", dict(EXACT_GRID, E={"log": [4e3, 3.2e4], "n": 1000}),
                        time_integration="exact", store="errors")
        full = spec_file(tmp, "exact_1M", dict(EXACT_GRID, E={"log": [4e3, 3.2e4], "n": 100}),
                         time_integration="exact")
        rep = dict(exact_10M_errors_j2=memory_run(big, Path(tmp) / "big.h5", 2),
                   exact_1M_displacements_j2=memory_run(full, Path(tmp) / "full.h5", 2))
    data = json.loads(Path(out_json).read_text()) if Path(out_json).exists() else {}
    data["memory"] = rep
    Path(out_json).write_text(json.dumps(data, indent=1))
    for k, v in rep.items():
        print(f"{k}: {v['wall_s']:.1f} s, file {v['file_bytes'] / 1e9:.2f} GB, peak RSS runner "
              f"{v['peak_rss_runner_mib']:.0f} MiB, largest worker {v['peak_rss_largest_worker_mib']:.0f} MiB")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--samples", type=int, default=20, help="points per sample of the plain RK4 and BDF")
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "bench_throughput.json"))
    ap.add_argument("--memory", action="store_true",
                    help="only the memory runs (10M points errors-only, 1M with displacements), into --out's JSON")
    args = ap.parse_args(argv)
    if args.memory:
        return memory(args.out)
    out = dict(machine=dict(platform=platform.platform(), cpus=os.cpu_count(), python=platform.python_version()),
               date=time.strftime("%Y-%m-%d %H:%M"))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        exact = spec_file(tmp, "exact", EXACT_GRID, time_integration="exact")
        exact_err = spec_file(tmp, "exact_errors", dict(EXACT_GRID, E={"log": [4e3, 3.2e4], "n": 100}),
                              time_integration="exact", store="errors")
        rk4 = spec_file(tmp, "rk4", RK4_GRID, time_integration="rk4")
        one = spec_file(tmp, "one", dict(E=[1e4], nu=[0.3], C_ela=[3e4], C_vis=[3e5], offset_mm=[0.0],
                                         marker_height_mm=[10.0]), time_integration="rk4")
        plain = tmp / "plain_exact.py"
        plain.write_text(PLAIN_EXACT)
        csv = REPO / "sweep" / "scenes" / "data" / "ultrasonic_markers.csv"
        cli(one, tmp / "warm.h5", 1)                        # JIT cache and page cache warm
        runs = {k: [] for k in ("exact_200k_j1", "exact_200k_j2", "exact_1M_errors_j2", "rk4_20k_j1",
                                "rk4_20k_j2", "one_point_j1", "one_point_j2", "plain_exact_200k")}
        for r in range(args.repeats):
            print(f"round {r + 1}/{args.repeats}", flush=True)
            runs["plain_exact_200k"].append(timed([sys.executable, str(plain), json.dumps(grid_values(EXACT_GRID)),
                                                   str(tmp / "plain.h5"), str(csv)]))
            runs["exact_200k_j1"].append(cli(exact, tmp / "e1.h5", 1))
            runs["exact_200k_j2"].append(cli(exact, tmp / "e2.h5", 2))
            runs["exact_1M_errors_j2"].append(cli(exact_err, tmp / "ee.h5", 2))
            runs["rk4_20k_j1"].append(cli(rk4, tmp / "r1.h5", 1))
            runs["rk4_20k_j2"].append(cli(rk4, tmp / "r2.h5", 2))
            runs["one_point_j1"].append(cli(one, tmp / "o1.h5", 1))
            runs["one_point_j2"].append(cli(one, tmp / "o2.h5", 2))
        out["runs"] = {k: summary(v) for k, v in runs.items()}
        # the plain script computes what the engine computes
        with h5py.File(tmp / "plain.h5", "r") as a, h5py.File(tmp / "e2.h5", "r") as b:
            da, db = a["displacement_mm"][:], b["sim/displacement_mm"][:]
            out["plain_vs_engine_max_abs_mm"] = float(np.abs(da - db).max())
            out["plain_vs_engine_rms_max_abs_mm"] = float(np.abs(a["errors/trial_1/rms_mm"][:]
                                                               - b["errors/trial_1/rms_mm"][:]).max())
        with h5py.File(tmp / "r2.h5", "r") as f:
            steps = f["points/n_steps"][:]
            pts = {k: f[f"points/{k}"][:] for k in ("E", "nu", "C_ela", "C_vis")}
            u_engine = f["sim/displacement_mm"][:]
            kernel_s = float(np.nansum(f["points/seconds"][:]))
        out["rk4_engine_steps_median"] = float(np.median(steps))
        out["rk4_kernel_seconds_per_point"] = kernel_s / steps.size
        # per-point plain RK4 and BDF on a sample of the RK4 grid (the centred weight, nu per point)
        rng = np.random.default_rng(0)
        sample = rng.choice(steps.size, args.samples, replace=False)
        models = {}
        t_rk4, t_bdf, d_rk4 = [], [], []
        for i in sample:
            nu = float(pts["nu"][i])
            models.setdefault(nu, plain_model(nu))
            E, Ce, Cv = (float(pts[k][i]) for k in ("E", "C_ela", "C_vis"))
            t0 = time.perf_counter()
            u_r = plain_rk4(models[nu], E, Ce, Cv, int(steps[i]))
            t_rk4.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            u_b = plain_bdf(models[nu], E, Ce, Cv)
            t_bdf.append(time.perf_counter() - t0)
            d_rk4.append(float(np.abs(u_r - u_b).max() / np.abs(u_b).max()))
        out["plain_rk4_seconds_per_point"] = summary(t_rk4)
        out["solve_ivp_bdf_seconds_per_point"] = summary(t_bdf)
        out["plain_rk4_vs_bdf_max_rel"] = max(d_rk4)
        del u_engine
    m = {k: v["median_s"] for k, v in out["runs"].items()}
    fixed1 = m["one_point_j1"]
    out["ratios"] = dict(
        exact_200k_points_per_s_j2=200_000 / m["exact_200k_j2"],
        exact_1M_errors_points_per_s_j2=1_000_000 / m["exact_1M_errors_j2"],
        exact_200k_vs_plain_script=m["plain_exact_200k"] / m["exact_200k_j2"],
        rk4_20k_speedup_1_to_2_jobs=m["rk4_20k_j1"] / m["rk4_20k_j2"],
        rk4_cli_seconds_per_point_j1=m["rk4_20k_j1"] / 20_000,
        rk4_cli_seconds_per_point_j1_without_fixed_cost=(m["rk4_20k_j1"] - fixed1) / 20_000,
        rk4_cli_per_point_over_kernel=((m["rk4_20k_j1"] - fixed1) / 20_000) / out["rk4_kernel_seconds_per_point"],
        rk4_cli_vs_plain_rk4_loop=out["plain_rk4_seconds_per_point"]["median_s"] / (m["rk4_20k_j2"] / 20_000),
        rk4_cli_vs_solve_ivp_bdf=out["solve_ivp_bdf_seconds_per_point"]["median_s"] / (m["rk4_20k_j2"] / 20_000),
        fixed_cost_s_j1=fixed1, fixed_cost_s_j2=m["one_point_j2"])
    Path(args.out).write_text(json.dumps(out, indent=1))
    for k, v in out["runs"].items():
        print(f"{k:22s} median {v['median_s']:7.2f} s  (min {v['min_s']:.2f}, max {v['max_s']:.2f})")
    for k, v in out["ratios"].items():
        print(f"{k:50s} {v:12.4g}")
    print(f"plain script vs engine: max |d| {out['plain_vs_engine_max_abs_mm']:.2e} mm; wrote {args.out}")


if __name__ == "__main__":
    main()
