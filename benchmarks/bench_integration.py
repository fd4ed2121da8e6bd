"""Time integration chosen by the scene's structure (time_integration = 'auto', the default)
against RK4 for every point (time_integration = 'rk4', the engine before it), end to end.

Each case runs the command a user types, ``python run_sweep.py run SPEC --out FILE`` (the main
job: ``python run_sweep.py --out FILE``), in a fresh process on this machine, both ways in the
same run: 'auto' ``--repeat`` times (the median is quoted), RK4 once (minutes). Recorded: wall
seconds, the ratio, and the fits: the largest difference of RMS marker error between the two
over every target's grid-best and refined fit (mm).

* ``main``: the default sweep (21,420 points, force control: Boltzmann superposition);
* ``indent_hold``: specs/indent_hold.toml (225 points, a cylinder pushed and held: displacement
  control, the elastic solution of the push).

    python benchmarks/bench_integration.py [--repeat 3] [--out benchmarks/bench_integration.json]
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
import time
import tomllib
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

import h5py  # noqa: E402


def fits(path) -> dict:
    """{(target, kind): RMS mm} of a finished result file."""
    out = {}
    with h5py.File(path, "r") as f:
        for kind in ("best", "refined"):
            for target in f[kind]:
                out[(target, kind)] = float(f[f"{kind}/{target}/rms_mm"][0])
    return out


def run(args, out) -> float:
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, str(REPO_ROOT / "run_sweep.py"), *args, "--out", str(out), "--quiet"],
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{args} failed ({p.returncode}):\n{p.stderr[-3000:]}")
    return wall


def case(name, auto_args, rk4_args, repeat, d) -> dict:
    walls = []
    for k in range(repeat):
        out = Path(d) / f"{name}_auto_{k}.h5"
        walls.append(run(auto_args, out))
    auto_fits = fits(out)
    rk4_out = Path(d) / f"{name}_rk4.h5"
    rk4_wall = run(rk4_args, rk4_out)
    rk4_fits = fits(rk4_out)
    diff = max(abs(auto_fits[k] - rk4_fits[k]) for k in rk4_fits)
    with h5py.File(rk4_out, "r") as f:
        n_points = int(f.attrs["n_points"])
        rk4_steps = f["points/n_steps"][:]
    with h5py.File(out, "r") as f:
        reason = str(f.attrs["integration_reason"])
    r = dict(points=n_points, auto_wall_s=statistics.median(walls), auto_walls_s=walls, rk4_wall_s=rk4_wall,
             speedup=rk4_wall / statistics.median(walls), max_rms_difference_mm=diff,
             rk4_median_steps=float(statistics.median(rk4_steps.tolist())), rk4_max_steps=int(rk4_steps.max()),
             auto_reason=reason[:160])
    print(f"{name}: {n_points} points; auto {r['auto_wall_s']:.1f} s (median of {repeat}), RK4 {rk4_wall:.1f} s "
          f"-> {r['speedup']:.1f}x; fits differ by at most {diff:.2g} mm RMS", flush=True)
    return r


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cases", default="indent_hold,main", help="which cases, comma-separated")
    ap.add_argument("--out", default=str(REPO_ROOT / "benchmarks" / "bench_integration.json"))
    args = ap.parse_args(argv)
    from sweep.engine.spec import DEFAULT_SPEC

    with tempfile.TemporaryDirectory() as d:
        rk4_main = Path(d) / "default_rk4.json"
        rk4_main.write_text(json.dumps(dict(DEFAULT_SPEC, time_integration="rk4")))
        ih = tomllib.loads((REPO_ROOT / "specs" / "indent_hold.toml").read_text())
        rk4_ih = Path(d) / "indent_hold_rk4.json"
        rk4_ih.write_text(json.dumps(dict(ih, time_integration="rk4")))
        cases = dict(indent_hold=(["run", str(REPO_ROOT / "specs" / "indent_hold.toml")], ["run", str(rk4_ih)]),
                     main=([], ["run", str(rk4_main)]))
        results = {name: case(name, *cases[name], args.repeat, d) for name in args.cases.split(",")}
    out = dict(machine=dict(platform=platform.platform(), processor=platform.processor(), cpus=os.cpu_count()),
               created=time.strftime("%Y-%m-%dT%H:%M:%S%z"), repeat=args.repeat, **results)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
