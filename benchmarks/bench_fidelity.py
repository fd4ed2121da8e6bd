"""The multi-fidelity grid (grid_mesh = 'auto': a coarser mesh for the grid, candidates
re-evaluated on the budget mesh) against the budget mesh for every point (grid_mesh =
'budget'), end to end, on a sweep whose points integrate by RK4.

The sweep: the three-element ultrasonic block on the fixed floor, both trials, every target,
``time_integration = "rk4"`` (with one Poisson ratio 'auto' would integrate it exactly in time;
RK4 stands here for the scenes that need it: inertia, unequal Poisson ratios, several
releases), 2,025 points. Each way runs the command a user types, ``python run_sweep.py run SPEC
--out FILE``, in a fresh process on this machine, ``--repeat`` times each, alternating (the
medians are quoted). Recorded: wall seconds, the grid's and the budget-mesh phase's seconds as
the command prints them, the ratio, how many points were re-evaluated, the largest shift against
its interval, and whether the fits agree: the same top-k grid points with equal errors, and the
largest difference of a refined fit's RMS marker error (mm).

    python benchmarks/bench_fidelity.py [--repeat 3] [--out benchmarks/bench_fidelity.json]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

import h5py  # noqa: E402
import numpy as np  # noqa: E402

SPEC = {
    "name": "three-element, fixed floor, RK4",
    "scene": "ultrasonic", "model": "three_element", "time_integration": "rk4", "trials": [1, 2], "top_k": 5,
    "grid": {"E": {"log": [4e3, 3.2e4], "n": 5}, "nu": [0.3, 0.4, 0.45], "C_ela": {"log": [3e3, 3e5], "n": 3},
             "C_vis": {"log": [3e4, 3e6], "n": 3}, "offset_mm": {"lin": [-4.0, 4.0], "n": 5},
             "marker_height_mm": [10.0, 14.0, 18.0]},
    "hypotheses": {"floor": "fixed", "load_model": "pressure"},
    "refine": {"starts": 2, "maxfev": 200},
}


def run(spec_path, out) -> dict:
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, str(REPO_ROOT / "run_sweep.py"), "run", str(spec_path), "--out", str(out)],
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{spec_path} failed ({p.returncode}):\n{p.stderr[-3000:]}")
    grid = re.search(r"grid ([\d.]+) s", p.stdout)
    budget = re.search(r"budget mesh ([\d.]+) s", p.stdout)
    return dict(wall_s=wall, grid_s=float(grid.group(1)), budget_mesh_s=float(budget.group(1)) if budget else 0.0)


def compare(a, b) -> dict:
    """Do the two files report the same fits?"""
    same, refined = True, 0.0
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        for t in fa["best"]:
            same &= np.array_equal(fa[f"best/{t}/index"][:], fb[f"best/{t}/index"][:])
            same &= np.array_equal(fa[f"best/{t}/rms_mm"][:], fb[f"best/{t}/rms_mm"][:])
            ra, rb = fa[f"refined/{t}/rms_mm"][:], fb[f"refined/{t}/rms_mm"][:]
            refined = max(refined, float(np.nanmax(np.abs(ra - rb))))
    return dict(same_top_k=bool(same), max_refined_rms_difference_mm=refined)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default=str(REPO_ROOT / "benchmarks" / "bench_fidelity.json"))
    args = ap.parse_args(argv)
    from sweep.engine.fidelity import summary

    runs = {"auto": [], "budget": []}
    with tempfile.TemporaryDirectory() as d:
        specs = {}
        for way in runs:
            specs[way] = Path(d) / f"{way}.json"
            specs[way].write_text(json.dumps(dict(SPEC, grid_mesh=way)))
        for k in range(args.repeat):
            for way in runs:
                r = run(specs[way], Path(d) / f"{way}_{k}.h5")
                runs[way].append(r)
                print(f"{way} {k}: {r['wall_s']:.1f} s (grid {r['grid_s']:.1f} s, budget mesh {r['budget_mesh_s']:.1f} s)",
                      flush=True)
        agree = compare(Path(d) / "auto_0.h5", Path(d) / "budget_0.h5")
        with h5py.File(Path(d) / "auto_0.h5", "r") as f:
            s = summary(f)
            n_points = int(f.attrs["n_points"])
    med = {way: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for way, rs in runs.items()}
    out = dict(machine=dict(platform=platform.platform(), processor=platform.processor(), cpus=os.cpu_count()),
               created=time.strftime("%Y-%m-%dT%H:%M:%S%z"), repeat=args.repeat, points=n_points,
               grid_level=s["level"], budget_level=s["budget_level"], n_reevaluated=s["n_reevaluated"],
               largest_shift_mm=s["largest_shift_mm"], largest_ratio=s["largest_ratio"], median=med, runs=runs,
               speedup=med["budget"]["wall_s"] / med["auto"]["wall_s"],
               grid_speedup=med["budget"]["grid_s"] / (med["auto"]["grid_s"] + med["auto"]["budget_mesh_s"]), **agree)
    print(f"auto {med['auto']['wall_s']:.1f} s, budget {med['budget']['wall_s']:.1f} s -> {out['speedup']:.2f}x "
          f"end to end, {out['grid_speedup']:.2f}x grid; {s['n_reevaluated']} of {n_points} re-evaluated; "
          f"same top-k: {agree['same_top_k']}")
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
