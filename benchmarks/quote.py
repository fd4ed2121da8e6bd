"""The docs' tables of measured figures, rendered from the benchmarks' JSON.

A figure is measured once, by the script that writes ``benchmarks/NAME.json``, and quoted
from there: each table the docs show of such a file sits between two markers,

    <!-- quote benchmarks/NAME.json -->
    ... (the table, as :data:`RENDER` renders it from the file)
    <!-- end quote -->

``python benchmarks/quote.py`` rewrites every such block of ``docs/*.md`` from its JSON (after
a benchmark is rerun); ``python benchmarks/quote.py --check`` exits 1 naming each block that
differs, which ``tests/test_docs.py`` runs: a number in a quoted table cannot be retyped by
hand, nor outlive the measurement it came from.
"""
from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"(<!-- quote benchmarks/(?P<name>[\w.]+\.json) -->\n)(?P<body>.*?)(<!-- end quote -->)",
                   re.S)


def _g(x, digits=3) -> str:
    """x with ``digits`` significant figures (whole numbers of more digits as they are, with
    thousands separators)."""
    if x == 0:
        return "0"
    e = math.floor(math.log10(abs(x)))
    if e >= digits - 1:
        return f"{x:,.0f}"
    if e < -4:
        return f"{x:.{digits - 1}e}"
    return f"{x:.{digits - 1 - e}f}"


def _level(lv) -> str:
    return " x ".join(str(int(c)) for c in lv)


def render_locking_3d(d: dict) -> str:
    """P1 marker error against the P2 reference, sliding floor, per pattern, level and nu."""
    nus = d["nus"]
    head = "| pattern, cells | " + " | ".join(f"nu = {nus[0]:g}" if i == 0 else f"{nu:g}"
                                            for i, nu in enumerate(nus)) + " |"
    lines = [head, "|---|" + "---|" * len(nus)]
    for pattern in ("mirrored", "kuhn"):
        levels = sorted({tuple(r["level"]) for r in d["rows"]
                         if r["floor"] == "sliding" and r["pattern"] == pattern and r["variant"] == "p1"
                         and tuple(r["level"]) in ((24, 10, 24), (30, 12, 30))})
        for lv in levels:
            err = {r["nu"]: r["err_mm"] for r in d["rows"] if r["floor"] == "sliding"
                   and r["pattern"] == pattern and r["variant"] == "p1" and tuple(r["level"]) == lv}
            lines.append(f"| {pattern}, {_level(lv)} | " + " | ".join(f"{err[nu]:.3f}" for nu in nus) + " |")
    return "\n".join(lines) + "\n"


def render_bench_3d(d: dict) -> str:
    """End to end and in-process 3D throughput against the per-point baselines."""
    t = d["table"]
    rows = [("`run_sweep.py run`, exact path, three-element, 2 jobs", "engine e2e exact (CLI, 2 jobs)"),
            ("`run_sweep.py run`, RK4 (inertia-free), three-element, 2 jobs", "engine e2e RK4 (CLI, 2 jobs)"),
            ("in-process `evaluate_points`, exact path, factorizations cached", "engine in-process exact (warm)"),
            ("in-process `evaluate_points`, RK4, factorizations cached", "engine in-process RK4 (warm)"),
            ("per-point scikit-fem assembly + `splu` (elastic)", "baseline skfem+splu (per point)"),
            ("per-point `solve_ivp` (RK45, rtol 1e-6, one `splu` per point)", "baseline solve_ivp RK45 (per point)")]
    lines = ["| | points | median s (min-max) | points per minute |", "|---|---|---|---|"]
    for label, key in rows:
        r = t[key]
        spread = (f" ({r['wall_min_s']:.1f}-{r['wall_max_s']:.1f})"
                  if r["wall_max_s"] - r["wall_min_s"] > 0.05 * r["wall_median_s"] else "")
        lines.append(f"| {label} | {r['points']:,} | {_g(r['wall_median_s'])}{spread} | "
                     f"{_g(r['points_per_minute'])} |")
    m = d["mesh"]
    return (f"{len(rows)} runs on {_level(d['cells'])} cells ({m['nodes']:,} nodes, {m['dofs']:,} DOFs), "
            f"{d['date']}, medians of {d['rounds']} rounds:\n\n" + "\n".join(lines) + "\n")


def render_bench_sweep(d: dict) -> str:
    """The default grid's cost per point and its throughput with 1 and 2 workers."""
    j1, j2 = d["jobs_1"], d["jobs_2"]
    return (f"- a default-grid point costs {d['per_point_batched_s'] * 1e3:.2f} ms inside the engine's "
            f"batched evaluation (a chunk of 512 points) against {d['per_point_from_scratch_s'] * 1e3:.1f} ms "
            f"simulated from scratch (own mesh, assembly, factorization): "
            f"{d['batched_over_scratch'] * 100:.1f} %;\n"
            f"- the default grid ({d['default_grid_points']:,} points, automatic chunks, no refinement), "
            f"workers already started: {j1['points_per_s']:,.0f} points/s with `--jobs 1` and "
            f"{j2['points_per_s']:,.0f} with `--jobs 2`, a speed-up of {d['speedup_1_to_2']:.2f} "
            f"(efficiency {d['speedup_1_to_2'] / 2 * 100:.0f} %). Starting the workers costs "
            f"{min(j1['warm_up_s'], j2['warm_up_s']):.1f}-{max(j1['warm_up_s'], j2['warm_up_s']):.1f} s, "
            f"measured apart ({d['created'][:10]}).\n")


def render_accuracy_check(d: dict) -> str:
    """Mesh and time errors of the three mesh rules against independent references."""
    rows, corner, cost = d["rows"], d["corner"], d["cost"]
    first = [r["mesh_error_old_mm"]["first"] for r in rows]
    second = [r["mesh_error_old_mm"]["second"] for r in rows]
    new = [r["mesh_error_new_mm"] for r in rows]
    med = lambda v: sorted(v)[len(v) // 2] if len(v) % 2 else 0.5 * sum(sorted(v)[len(v) // 2 - 1:len(v) // 2 + 1])
    over = sum(e > 0.1 for e in first)
    keys = list(corner[0]["errors_mm"])         # the three levels, coarse to fine
    worst = [max(c["errors_mm"][k] for c in corner) for k in keys]
    ratio = [r["mesh_estimate_mm"] / r["mesh_error_new_mm"] for r in rows]
    t_err = max(r["time_error_mm"] for r in rows)
    t_ratio = max(r["time_error_mm"] / r["time_estimate_mm"] for r in rows)
    c = [cost[k]["seconds_per_point"] * 1e3 for k in ("first", "second", "new")]
    lv = [_level(cost[k]["level"]) for k in ("first", "second", "new")]
    lines = [f"| | first ({lv[0]}, mid-E check) | second ({lv[1]}, ends of the offset) | "
             f"now ({lv[2]}, every load position) |", "|---|---|---|---|",
             f"| mesh error, {len(rows)} random points, max / median (mm) | {max(first):.3f} / {med(first):.3f}"
             f"{f' ({over} over 0.1)' if over else ''} | {max(second):.3f} / {med(second):.3f} | "
             f"{max(new):.4f} / {med(new):.4f} |",
             f"| mesh error at the worst case (mm) | {worst[0]:.3f} | {worst[1]:.3f} | {worst[2]:.3f} "
             f"(estimated {d['sweep_mesh_estimate_mm']:.3f}) |",
             f"| engine's per-point mesh estimate / measured | not estimated | | "
             f"{min(ratio):.2f}-{max(ratio):.2f} |",
             f"| time error, max of {len(rows)} (mm), step {re.search(r'RK4 step ([0-9.]+) x', d['dt_reason']).group(1)} x limit | | | "
             f"{t_err:.1e} (budget 0.01) |",
             f"| engine's per-point time estimate / measured | not estimated | | "
             f"measured <= {t_ratio:.2f} x estimate |",
             f"| engine cost per point (RK4, batched, same process) | {c[0]:.2f} ms | {c[1]:.2f} ms | "
             f"{c[2]:.1f} ms (x {c[2] / c[1]:.1f}, x {c[2] / c[0]:.1f}) |"]
    return "\n".join(lines) + "\n"


def render_bench_step(d: dict) -> str:
    """One RK4 step of each system, engine (1 and 32 points) against plain NumPy/SciPy."""
    lines = ["| nodes | system | engine, 1 point (ms/step) | engine, 32 points (ms per point-step) | "
             "plain NumPy/SciPy, 1 point (ms/step) | plain / engine, 1 point | states agree to |",
             "|---|---|---|---|---|---|---|"]
    for r in d["results"]:
        lines.append(f"| {r['nodes']:,} | {r['model'].replace('/', ' / ')} | {r['t_numba_1'] * 1e3:.3g} | "
                     f"{r['t_numba_batch_per_point'] * 1e3:.3g} | {r['t_plain_1'] * 1e3:.3g} | "
                     f"{r['ratio_plain_numba']:.2f} | {r['rel_diff']:.0e} |")
    fc = d["first_call"]
    cold = fc["cold cache (NUMBA_CACHE_DIR empty)"]["first_minus_second_s"]
    warm = fc["warm cache"]["first_minus_second_s"]
    return ("\n".join(lines) + f"\n\nFirst-call JIT compilation: {cold:.1f} s with an empty cache, {warm:.2f} s "
            f"from the on-disk cache (what every sweep worker does). Measured {d['timestamp'][:10]}, "
            f"{d['machine']['cpu_count']} cores, numba {d['machine']['numba']}.\n")


def render_bench_solve(d: dict) -> str:
    """The jitted KKT solves against SuperLU's own, per right-hand side."""
    lines = ["| nodes | right-hand sides | engine (us per right-hand side) | SuperLU `solve` (us) | "
             "SuperLU / engine |", "|---|---|---|---|---|"]
    for r in d["rows"]:
        lines.append(f"| {r['nodes']:,} | {r['rhs']} | {r['engine_us_per_rhs']:.0f} | "
                     f"{r['superlu_us_per_rhs']:.0f} | {r['engine_speedup']:.2f} |")
    return "\n".join(lines) + f"\n\n(Measured {d['date']}.)\n"


def render_bench_throughput(d: dict) -> str:
    """End to end: the command against the plain scripts, medians (min-max) of the rounds."""
    r, q = d["runs"], d["ratios"]

    def med(k, per=None):
        """'median s (min-max) | per-point us' of run k (the cell after the median left open)."""
        x = r[k]
        per_s = f" | {x['median_s'] / per * 1e6:.2g} us" if per else " |"
        return f"{x['median_s']:.2f} s ({x['min_s']:.2f}-{x['max_s']:.2f}){per_s}"

    rk4_j1 = r["rk4_20k_j1"]["median_s"] / 20_000 * 1e3
    rk4_j2 = r["rk4_20k_j2"]["median_s"] / 20_000 * 1e3
    prk4, bdf = d["plain_rk4_seconds_per_point"], d["solve_ivp_bdf_seconds_per_point"]
    lines = ["| run | median (min-max) | per point |", "|---|---|---|",
             f"| exact path, 200,000 points, displacements stored, `--jobs 1` | {med('exact_200k_j1', 200_000)} |",
             f"| the same, `--jobs 2` | {med('exact_200k_j2', 200_000)} |",
             f"| plain NumPy/SciPy exact-path script, same 200,000 points | {med('plain_exact_200k', 200_000)} |",
             f"| exact path, 1,000,000 points, `store = \"errors\"`, `--jobs 2` | {med('exact_1M_errors_j2', 1e6)}"
             f": {q['exact_1M_errors_points_per_s_j2']:,.0f} points/s |",
             f"| RK4 path, 20,000 points, `--jobs 1` | {med('rk4_20k_j1')} {rk4_j1:.2f} ms "
             f"({q['rk4_cli_seconds_per_point_j1_without_fixed_cost'] * 1e3:.2f} ms without the fixed cost: "
             f"{q['rk4_cli_per_point_over_kernel']:.2f}x the kernel time) |",
             f"| RK4 path, 20,000 points, `--jobs 2` | {med('rk4_20k_j2')} {rk4_j2:.2f} ms: "
             f"{q['rk4_20k_speedup_1_to_2_jobs']:.2f}x faster than `--jobs 1` |",
             f"| one point (the fixed cost of a run), `--jobs 1` / `--jobs 2` | {q['fixed_cost_s_j1']:.2f} s / "
             f"{q['fixed_cost_s_j2']:.2f} s | |",
             f"| plain NumPy RK4 loop per point (the engine's steps; {len(prk4['runs'])} sampled points) | "
             f"{prk4['median_s'] * 1e3:.2f} ms ({prk4['min_s'] * 1e3:.2f}-{prk4['max_s'] * 1e3:.3g} ms) | "
             f"{q['rk4_cli_vs_plain_rk4_loop']:.1f}x the engine's {rk4_j2:.2f} ms |",
             f"| per-point `solve_ivp`, BDF, sparse Jacobian, rtol 1e-4 (same points) | "
             f"{bdf['median_s'] * 1e3:.1f} ms ({bdf['min_s'] * 1e3:.1f}-{bdf['max_s'] * 1e3:.3g} ms) | "
             f"{q['rk4_cli_vs_solve_ivp_bdf']:.0f}x the engine |"]
    for key, label in (("exact_10M_errors_j2", "exact path, 10,000,000 points, `store = \"errors\"`, `--jobs 2` (`--memory`)"),
                       ("exact_1M_displacements_j2", "exact path, 1,000,000 points, displacements stored (`--memory`)")):
        m = d.get("memory", {}).get(key)
        if m:
            n = 1e7 if "10M" in key else 1e6
            wk = (f"{m['peak_rss_largest_worker_mib']:.0f} MiB per worker" if m["peak_rss_largest_worker_mib"] > 0
                  else "no worker (computed in-process)")
            lines.append(f"| {label} | {m['wall_s']:.1f} s; file {m['file_bytes'] / 1e9:.2f} GB; peak RSS "
                         f"{m['peak_rss_runner_mib']:.0f} MiB runner, {wk} | "
                         f"{m['wall_s'] / n * 1e6:.2g} us: {n / m['wall_s']:,.0f} points/s |")
    return ("\n".join(lines) + f"\n\nThe plain exact-path script's displacements agree with the engine's to "
            f"{d['plain_vs_engine_max_abs_mm']:.1e} mm over all 200,000 points. Measured "
            f"{str(d.get('date', d.get('created', '')))[:10]}.\n")


def render_bench_engine(d: dict) -> str:
    """One point of the ultrasonic scene against the ways a user would compute it."""
    e, x, b, pl = d["engine"], d["engine_exact_path"], d["solve_ivp_bdf_dynamic"], d["plain_rk4_quasi_static"]
    sn, sp, rf, m = d["scaling_nodes"], d["scaling_points"], d["roofline"], d["memory"]
    lines = ["| what | measured |", "|---|---|",
             f"| engine, batched quasi-static RK4 at {d['dt_fraction']:g} of its limit ({e['n_steps']} steps, "
             f"{e['error_vs_exact_mm']:.1e} mm from exact) | {e['seconds_per_point'] * 1e3:.3g} ms/point |",
             f"| per-point `solve_ivp` BDF, sparse Jacobian, on the dynamic eq. (9) (markers within "
             f"{b['marker_difference_vs_engine_mm']:.1e} mm of the engine) | {b['seconds_per_point']:.2g} s/point: "
             f"**{d['ratio_solve_ivp_over_engine']:,.0f}x** the engine |",
             f"| per-point plain NumPy/SciPy RK4 of the same algorithm | {pl['seconds_per_point'] * 1e3:.3g} ms/point: "
             f"**{d['ratio_plain_over_engine']:.1f}x** |",
             f"| engine, exact path (correspondence principle, batched) | {x['seconds_per_point'] * 1e6:.2g} us/point: "
             f"{d['ratio_plain_over_exact_path']:,.0f}x plain RK4, {d['ratio_solve_ivp_over_exact_path']:.2g}x "
             "solve_ivp |",
             f"| time per point against nodes ({sn['nodes'][0]:,} to {sn['nodes'][-1]:,}), batched | "
             f"log-log slope {sn['loglog_slope']:.2f} |",
             f"| time against points ({sp['points'][0]:,} to {sp['points'][-1]:,}), one worker | "
             f"slope {sp['loglog_slope']:.2f} (set-up amortized) |",
             f"| one batched RK4 step, {rf['points']} points | {rf['achieved_gflops']:.1f} GFLOP/s of a "
             f"{rf['peak_gflops']:.0f} GFLOP/s dense-matmul peak ({rf['flop_fraction'] * 100:.0f} %); "
             f"{rf['achieved_gbytes_s']:.0f} GB/s of a {rf['peak_gbytes_s']:.0f} GB/s copy bandwidth "
             f"({rf['bandwidth_fraction'] * 100:.0f} %) |",
             f"| {m['n_points']:,}-point elastic sweep streaming to HDF5 (2 workers) | {m['seconds']:.0f} s; file "
             f"{m['file_mb']:.0f} MB; peak RSS {m['parent_peak_kb'] / 1024:,.0f} MiB parent, "
             f"{m['children_peak_kb'] / 1024:,.0f} MiB largest worker |"]
    return "\n".join(lines) + f"\n\nMeasured {d['created'][:10]}, ultrasonic scene on the " \
        f"{d['mesh'][0]} x {d['mesh'][1]} mesh.\n"


def render_bench_integration(d: dict) -> str:
    """auto (exact where the scene allows) against RK4 for every point, end to end."""
    label = {"main": "main job (`python run_sweep.py`), force control", "indent_hold":
             "indent-and-hold (`specs/indent_hold.toml`), displacement control"}
    lines = ["| command | points | auto, median s | RK4, s | speed-up | fits differ by (RMS, mm) | "
             "RK4 steps per point, median / max |", "|---|---|---|---|---|---|---|"]
    for name in ("main", "indent_hold"):
        if name not in d:
            continue
        r = d[name]
        lines.append(f"| {label[name]} | {r['points']:,} | {_g(r['auto_wall_s'])} | {_g(r['rk4_wall_s'])} | "
                     f"{r['speedup']:.1f}x | {r['max_rms_difference_mm']:.1e} | "
                     f"{r['rk4_median_steps']:,.0f} / {r['rk4_max_steps']:,} |")
    return "\n".join(lines) + (f"\n\nMeasured {d['created'][:10]} ({d['machine']['cpus']} cores; auto: median of "
                               f"{d['repeat']} runs, RK4 one run, both in the same benchmark run).\n")


def render_bench_fidelity(d: dict) -> str:
    """The multi-fidelity grid against the budget mesh for every point, end to end (RK4)."""
    m = d["median"]
    lv, bl = (" x ".join(map(str, d[k])) for k in ("grid_level", "budget_level"))
    lines = ["| grid_mesh | points | wall, median s | grid s | budget-mesh phase s | re-evaluated |",
             "|---|---|---|---|---|---|",
             f"| `\"budget\"` ({bl} for every point) | {d['points']:,} | {_g(m['budget']['wall_s'])} | "
             f"{_g(m['budget']['grid_s'])} | - | - |",
             f"| `\"auto\"` (grid on {lv}) | {d['points']:,} | {_g(m['auto']['wall_s'])} | {_g(m['auto']['grid_s'])} | "
             f"{_g(m['auto']['budget_mesh_s'])} | {d['n_reevaluated']:,} |"]
    return "\n".join(lines) + (
        f"\n\n{d['speedup']:.2f}x end to end, {d['grid_speedup']:.2f}x over the grid and its re-evaluation; "
        f"the same top-k points with equal errors: {'yes' if d['same_top_k'] else 'NO'}; refined fits' RMS "
        f"within {d['max_refined_rms_difference_mm']:.1e} mm; the re-evaluated points moved by up to "
        f"{d['largest_shift_mm']:.2g} mm, at most {d['largest_ratio']:.2f} of their intervals. Measured "
        f"{d['created'][:10]} ({d['machine']['cpus']} cores; medians of {d['repeat']} runs each way, "
        "alternating, in the same benchmark run).\n")


def render_bench_subspace(d: dict) -> str:
    """RK4 in the invariant subspace against RK4 on the full state, same points."""
    lines = ["| mesh | points | steps per point | full state, s | subspace, s (its set-up) | speed-up | "
             "per step and point: full / subspace | basis per phase | largest difference |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in d["rows"]:
        dims = ", ".join(str(v) for v in r["dims"].values())
        lines.append(f"| {r['mesh']} ({r['n_dofs']:,} dofs) | {r['points']} ({r['in_subspace']} in the subspace) | "
                     f"{r['median_steps']:,} | {_g(r['full_s'])} | {_g(r['subspace_s'])} ({_g(r['setup_s'])}) | "
                     f"{r['ratio']:.1f}x | {r['full_step_us']:.0f} us / {r['subspace_step_us']:.1f} us | {dims} | "
                     f"{r['max_rel_diff']:.1e} |")
    m = d.get("many")
    tail = (f"\n\nOn {m['mesh']}, {m['points']:,} points of the same distribution in the subspace alone "
            f"({m['in_subspace']:,} in it, a median of {m['median_steps']} steps): {_g(m['subspace_s'])} s, "
            f"{m['per_point_ms']:.2f} ms a point (set-up "
            f"{_g(m['setup_s'])} s), against {m['full_per_point_ms']:.0f} ms a point on the full state in the "
            f"16-point run: {m['ratio']:.0f}x a point, "
            f"{m['ratio'] * m['median_steps'] / d['rows'][-1]['median_steps']:.0f}x a point and step (by the medians)."
            if m else "")
    b = d.get("box")
    if b:
        f, su = b["full"], b["subspace"]
        tail += (f"\n\nIn 3D, the box at {' x '.join(map(str, b['cells']))} cells: the full state "
                 f"{f['points_per_min']:.1f} points/min ({f['points']} points in {_g(f['wall_s'])} s, "
                 f"a median of {f['median_steps']} steps), the subspace {su['points_per_min']:,.0f} points/min "
                 f"({su['points']:,} points in {_g(su['wall_s'])} s, a median of {su['median_steps']} steps, its "
                 f"basis included; {su['in_subspace']:,} in it): {b['ratio']:,.0f}x a point, "
                 f"{b['ratio'] * su['median_steps'] / f['median_steps']:,.0f}x a point and step (by the medians); "
                 f"marker displacements equal to {b['max_rel_diff']:.1e} of the largest (one run each way).")
    return "\n".join(lines) + tail + (f"\n\nMeasured {d['date']} ({d['machine']['cpus']} cores; medians of "
                                      f"{d['repeats']} alternating runs, fresh problems, in the same benchmark run).\n")


def render_bench_finite(d: dict) -> str:
    """Finite strain against small strain per point and RK4 step; Newton per method; FElupe."""
    lines = ["| form | points | RK4 steps a point | small strain, s | finite strain, s | finite per point-step | "
             "finite / small |", "|---|---|---|---|---|---|---|"]
    for r in d["step_cost"]:
        steps = "one equilibrium" if r["steps_per_point"] == 0 else f"{r['steps_per_point']:.0f}"
        unit = "point" if r["steps_per_point"] == 0 else "point-step"
        lines.append(f"| {r['case']} | {r['points']} | {steps} | {_g(r['small_s'])} | {_g(r['finite_s'])} | "
                     f"{r['finite_per_point_step_s'] * 1e3:.3g} ms a {unit} | {r['ratio']:.1f}x |")
    lines += ["", "| law | E (Pa) | largest strain (small-strain solution) | modified | newton | auto |",
              "|---|---|---|---|---|---|"]
    cell = {}
    for r in d["newton"]:
        cell[(r["law"], r["E"], r["method"])] = r
    for law in ("svk", "neo_hookean"):
        for E in sorted({r["E"] for r in d["newton"] if r["law"] == law}):
            rs = [cell[(law, E, m)] for m in ("modified", "newton", "auto")]
            strain = next((r["max_strain"] for r in rs if r["max_strain"] is not None), None)
            s = (f"{strain:.3f} ({rs[0]['small_strain_max_strain']:.3f})" if strain is not None
                 else f"- ({rs[0]['small_strain_max_strain']:.3f})")
            cells = [f"{'ok' if r['status'] == 'ok' else '**' + r['status'] + '**'} {r['iterations']} it / "
                     f"{r['factorizations']} LU, {_g(r['wall_s'])} s" for r in rs]
            lines.append(f"| {law.replace('_', '-')} | {E:,.0f} | {s} | " + " | ".join(cells) + " |")
    if d.get("following"):
        lines += ["", "| weight on the deformed contact: mesh | E (Pa) | small strain, s | finite, load stiffness in closed "
                  "form, s | finite, by central differences, s | closed form faster by | finite / small | "
                  "iterations / LU | solutions differ by |", "|---|---|---|---|---|---|---|---|---|"]
        for r in d["following"]:
            lines.append(f"| {_level(r['cells'])} | {r['E']:,.0f} | {_g(r['small_s'])} | {_g(r['closed_s'])} | "
                         f"{_g(r['central_s'])} | {r['speedup']:.1f}x | {r['ratio_to_small']:.0f}x | "
                         f"{r['iterations']['closed'][0]} / {r['iterations']['closed'][1]} | "
                         f"{r['max_abs_diff_mm']:.1e} mm |")
    if d.get("following_disc"):
        lines += ["", "| 3D weight on the deformed top: mesh (DOFs) | E (Pa) | small strain, s | finite, dead disc, s | "
                  "finite, following disc, s | iterations / LU (dead) | following moves u by | largest displacement |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in d["following_disc"]:
            it = r["iterations"]
            lines.append(f"| {_level(r['cells'])} ({r['dofs']:,}) | {r['E']:,.0f} | {_g(r['small_s'])} | {_g(r['dead_s'])} | "
                         f"{_g(r['following_s'])} | {it['following'][0]} / {it['following'][1]} ({it['dead'][0]} / "
                         f"{it['dead'][1]}) | {r['following_vs_dead_mm']:.3f} mm | {r['max_u_mm']:.2f} mm |")
    if d.get("velocity_tolerance"):
        lines += ["", "| inertia-free three-element: points | velocity solve to | wall, s | to NEWTON_TOL, s | faster by | "
                  "iterations (against) | displacements differ by | largest displacement |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in d["velocity_tolerance"]:
            lines.append(f"| {r['points']} | {r['rate_tol']:g} of \\|v\\| | {_g(r['rate_tol_s'])} | {_g(r['newton_tol_s'])} | "
                         f"{r['speedup']:.2f}x | {r['iterations']['rate_tol']} ({r['iterations']['newton_tol']}) | "
                         f"{r['max_abs_diff_mm']:.1e} mm | {r['max_u_mm']:.2f} mm |")
    tail = ""
    if d.get("felupe"):
        parts = [f"E = {r['E']:,.0f} Pa: {_g(r['felupe_s'])} s ({r['felupe_iterations']} iterations), "
                 f"largest |u| {r['max_u_mm']:.3f} mm, {r['max_abs_diff_mm']:.1e} mm from ours" for r in d["felupe"]]
        tail = (f"\n\nFElupe {d['felupe'][0]['felupe']} (`newtonraphson`, neo-Hookean, same mesh and loads): "
                + "; ".join(parts) + ".")
    return "\n".join(lines) + tail + (f"\n\nMeasured {d['date']} ({d['machine']['cpus']} shared cores; medians of "
                                       f"{d['repeats']} alternating runs, ratios from the same run; a failed or "
                                       "slow Newton run timed once; iterations and LU factorizations over every "
                                       "solve of the run, load halvings included).\n")


def render_finite_mesh_error(d: dict) -> str:
    """Per scene case and kinematics: each level's marker error against the Richardson reference."""
    lines = ["| scene, case | kinematics | levels | observed order | error per level (mm) |", "|---|---|---|---|---|"]
    for r in d["rows"]:
        levels = ", ".join(_level(lv) for lv in r["levels"])
        if "error_mm" in r:
            order = "-" if r["observed_order"] is None else f"{r['observed_order']:.2f}"
            errs = ", ".join(f"{e:.3f}" for e in r["error_mm"])
        elif "difference_mm" in r:
            order = "-"
            errs = (f"finest level {r['status'][2]}; the two coarsest differ by {r['difference_mm']:.3f}")
        else:
            order, errs = "-", "levels " + ", ".join(r["status"])
        scene = "Table I" if r["scene"] == "table1" else "Table II"
        lines.append(f"| {scene}, {r['case']} | {r['kinematics']} | {levels} | {order} | {errs} |")
    return "\n".join(lines) + f"\n\nMeasured {d['date']} (`{d['command']}`).\n"


def render_finite_law_reach(d: dict) -> str:
    """Per scene, law and load: does the finite-strain point converge (ok, failed, diverged)?"""
    short = {"ok": "ok", "failed": "**failed**", "diverged or inverted": "**diverged**"}
    out = []
    for scene, head, fmt in (("table1", "E (kPa), Table I weight", lambda v: f"{v / 1e3:.1f}"),
                             ("table2", "push (mm), Table II bar", lambda v: f"{v:g}")):
        rows = [r for r in d["rows"] if r["scene"] == scene]
        vals = [p["value"] for p in rows[0]["points"]]
        out += [f"| model, law \\ {head} | " + " | ".join(fmt(v) for v in vals) + " |",
                "|---|" + "---|" * len(vals)]
        for r in rows:
            out.append(f"| {r['model'].replace('_', '-')}, {r['law'].replace('_', '-')} | " + " | ".join(short.get(p["outcome"], p["outcome"])
                                                                 for p in r["points"]) + " |")
        out.append("")
    return "\n".join(out) + f"\nMeasured {d['date']} (`{d['command']}`; each point as a sweep stores it).\n"


def render_bench_refine(d: dict) -> str:
    """The refinement phase in one process against over the workers, per case."""
    jobs = d["jobs"]
    lines = [f"| case | starts (tasks) | runs each way | one process, median s | {jobs} workers, median s | speed-up | "
             "same refined fits |", "|---|---|---|---|---|---|---|"]
    for r in d["rows"]:
        m = r["median_s"]
        lines.append(f"| {r['case']} | {r['tasks']} | {r['repeats']} | {_g(m['one process'])} | "
                     f"{_g(m[f'{jobs} workers'])} | {r['speedup']:.2f}x | {'yes' if r['identical'] else 'no'} |")
    return "\n".join(lines) + f"\n\nMeasured {d['date']} (`{d['command']}`, {d['machine']['cpus']} cores; the two ways " \
        "alternating, in the same run, after the grid).\n"


RENDER = {"bench_refine.json": render_bench_refine, "finite_mesh_error.json": render_finite_mesh_error, "finite_law_reach.json": render_finite_law_reach, "bench_finite.json": render_bench_finite, "bench_subspace.json": render_bench_subspace, "bench_fidelity.json": render_bench_fidelity, "bench_integration.json": render_bench_integration, "locking_3d.json": render_locking_3d, "bench_3d.json": render_bench_3d,
          "bench_sweep.json": render_bench_sweep, "accuracy_check.json": render_accuracy_check,
          "bench_step.json": render_bench_step, "bench_solve.json": render_bench_solve,
          "bench_throughput.json": render_bench_throughput, "bench_engine.json": render_bench_engine}


def quote(text: str) -> tuple[str, list]:
    """(text with every quote block rendered from its JSON, names of the blocks that changed)."""
    changed = []

    def sub(m):
        name = m.group("name")
        if name not in RENDER:
            raise KeyError(f"no renderer for benchmarks/{name} (known: {', '.join(sorted(RENDER))})")
        body = RENDER[name](json.loads((ROOT / "benchmarks" / name).read_text()))
        if body != m.group("body"):
            changed.append(name)
        return m.group(1) + body + m.group(4)

    return BLOCK.sub(sub, text), changed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 if a block differs")
    args = ap.parse_args(argv)
    stale = []
    for path in sorted((ROOT / "docs").glob("*.md")):
        old = path.read_text()
        new, changed = quote(old)
        stale += [f"{path.relative_to(ROOT)}: benchmarks/{c}" for c in changed]
        if changed and not args.check:
            path.write_text(new)
    if stale:
        print(("stale: " if args.check else "rewrote: ") + "; ".join(stale))
    return 1 if (stale and args.check) else 0


if __name__ == "__main__":
    sys.exit(main())
