"""Cost of a sweep point: batched in the engine against a from-scratch simulation, and 1 vs 2 cores.

Measured in one run on this machine (warm JIT cache):

1. *from scratch*: for sample points of the default grid, build the scene's FE problem
   (mesh, element matrices, assembly, KKT factorization) and simulate the one point, as a
   user would without the engine's sharing;
2. *batched*: the same points inside the engine's batched evaluation of a chunk of
   consecutive default-grid points (shared problem, factorization and simulation across
   observation-only hypotheses), per point;
3. the default sweep's grid (no refinement) with --jobs 1 and --jobs 2: points per
   second and parallel efficiency.

    python benchmarks/bench_sweep.py [--out benchmarks/bench_sweep.json]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

import numpy as np  # noqa: E402

from kernels import material_batch, simulate  # noqa: E402
from sweep.engine.evaluate import evaluate_points, material_arrays  # noqa: E402
from sweep.engine.runner import run_sweep, warm_jit  # noqa: E402
from sweep.engine.spec import DEFAULT_SPEC, validate_spec  # noqa: E402


def from_scratch(spec, points, idx):
    """Seconds per point when each point builds its own problem and simulates alone."""
    scene = spec.scene
    t0 = time.perf_counter()
    for i in idx:
        hyp = dict(spec["hypotheses"])
        hyp.update({k: float(points[k][i]) for k in points if k in scene.defaults()})
        hyp = scene.check(hyp)
        prob = scene.problem(hyp, float(points["offset_mm"][i]))
        prob = prob.with_loads(list(prob.loads) + scene.loads(hyp, [points["offset_mm"][i]], prob.mesh))
        mats = material_batch(spec["model"], **material_arrays(
            spec["model"], {k: points[k][[i]] for k in ("E", "nu", "C_ela", "C_vis")}, hyp["plane"]))
        obs, _ = scene.observation(hyp, prob.mesh)
        res = simulate(prob, mats, scene.t_out(hyp), observe=obs)
        assert res.status[0] == "ok"
    return (time.perf_counter() - t0) / len(idx)


def batched(spec, points, lo, hi):
    t0 = time.perf_counter()
    res = evaluate_points(spec.data, {k: v[lo:hi] for k, v in points.items()})
    assert np.all(res["status"] == 1)
    return (time.perf_counter() - t0) / (hi - lo), res


def grid_rate(spec, jobs):
    """Grid throughput with warm workers: loky keeps its worker processes between runs, so a
    tiny sweep first takes their start-up (interpreter, imports, JIT cache load) out."""
    tiny = validate_spec(dict(DEFAULT_SPEC, time_integration="rk4", grid=dict(DEFAULT_SPEC["grid"], E=[1e4], nu=[0.3])))
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        run_sweep(tiny, Path(d) / "warm.h5", jobs=jobs, quiet=True, refine=False)
        startup = time.perf_counter() - t0
        t0 = time.perf_counter()
        s = run_sweep(spec, Path(d) / "b.h5", jobs=jobs, quiet=True, refine=False)
        wall = time.perf_counter() - t0
    return dict(wall_s=wall, grid_s=s["grid_seconds"], points_per_s=spec.n_points() / s["grid_seconds"],
                warm_up_s=startup)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(REPO_ROOT / "benchmarks" / "bench_sweep.json"))
    args = ap.parse_args(argv)
    # RK4 asked for: the cost of an RK4 point and its scaling over cores (the default grid is
    # integrated exactly in time since time_integration = "auto": benchmarks/bench_integration.py)
    spec = validate_spec(dict(DEFAULT_SPEC, time_integration="rk4"))
    points = spec.points()
    jit = warm_jit()
    lo, hi = 0, 512
    rng = np.random.default_rng(0)
    sample = np.sort(rng.choice(np.arange(lo, hi), 24, replace=False))
    from_scratch(spec, points, sample[:2])                 # caches warm
    t_scratch = from_scratch(spec, points, sample)
    t_batch, _ = batched(spec, points, lo, hi)
    one = grid_rate(spec, 1)
    two = grid_rate(spec, 2)
    out = dict(
        machine=dict(platform=platform.platform(), processor=platform.processor(), cpus=os.cpu_count()),
        created=time.strftime("%Y-%m-%dT%H:%M:%S%z"), jit_warm_s=jit,
        per_point_from_scratch_s=t_scratch, per_point_batched_s=t_batch,
        batched_over_scratch=t_batch / t_scratch,
        default_grid_points=spec.n_points(), jobs_1=one, jobs_2=two,
        speedup_1_to_2=two["points_per_s"] / one["points_per_s"],
    )
    print(f"per point, from scratch (own problem + factorization + simulate): {1e3 * t_scratch:8.2f} ms")
    print(f"per point, batched in the engine (chunk of {hi - lo} default points): {1e3 * t_batch:8.2f} ms"
          f"   -> {100 * t_batch / t_scratch:.1f} % of from scratch")
    print(f"default grid ({spec.n_points()} points, no refinement): jobs=1 {one['points_per_s']:.0f} pt/s, "
          f"jobs=2 {two['points_per_s']:.0f} pt/s, speed-up {out['speedup_1_to_2']:.2f} "
          f"(efficiency {50 * out['speedup_1_to_2']:.0f} %); worker start-up apart: "
          f"{one['warm_up_s']:.1f} s / {two['warm_up_s']:.1f} s")
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
