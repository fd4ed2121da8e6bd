"""The refinement phase in one process against over the run's 2 workers (:class:`sweep.engine.runner.WorkerPool`).

Each (target, start) of the refinement is an optimisation of its own, so the runner hands them to the
workers that ran the grid. This benchmark times that phase alone (``sweep.engine.fitting.finalize``,
refinement and intervals, on a copy of a finished grid) both ways, in the same run:

* **main job**: the embedded default sweep (``python run_sweep.py``), small strain, 5 targets x 2 starts
  of at most 200 evaluations (10 tasks);
* **finite strain**: the ultrasonic study's elastic model in finite strain (``kinematics = "finite"``,
  the weight as a pressure that follows the deformed contact) on the kinematics study's 48 x 20 mesh,
  a small grid (E 4 values, nu 0.3/0.4, offset -8..-4 mm, marker height 10/14 mm), 5 targets x 1 start
  of at most 10 evaluations (5 tasks), timed once each way (a round is minutes).

The grid runs first, with its workers (not timed; it warms the runner's and the workers' caches, as in a
run). Then ``--repeats`` alternating runs of each way (1 for the finite case): medians and the ratio. The refined fits of the two ways
are compared dataset by dataset (they must be the same bits).

Run from the repository root::

    python benchmarks/bench_refine.py             # about 7 minutes on 2 cores
    python benchmarks/bench_refine.py --quick     # 1 repeat, the finite case only
"""
from __future__ import annotations

import argparse
import copy
import datetime
import json
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

import h5py  # noqa: E402
import numpy as np  # noqa: E402

from sweep.analyses.kinematics import STUDY_MESH  # noqa: E402
from sweep.analyses.models import model_spec  # noqa: E402
from sweep.engine.fitting import finalize  # noqa: E402
from sweep.engine.runner import (WorkerPool, _StopRequest, prestart_workers, run_sweep,  # noqa: E402
                                 shutdown_workers)
from sweep.engine.spec import DEFAULT_SPEC, validate_spec  # noqa: E402

JOBS = 2


def _cases(quick):
    finite = model_spec("elastic", {})
    finite["hypotheses"].update(STUDY_MESH)
    finite.update(kinematics="finite", name="refinement benchmark: elastic, finite strain, 48 x 20",
                  refine={"starts": 1, "maxfev": 10}, chunk_size=8)
    finite["grid"] = {"E": {"log": [4e3, 1.6e4], "n": 4}, "nu": [0.3, 0.4], "offset_mm": {"lin": [-8.0, -4.0], "n": 3},
                      "marker_height_mm": [10.0, 14.0]}
    cases = [("finite strain (elastic, 48 x 20)", finite, 1)]
    if not quick:
        cases.insert(0, ("main job (default sweep)", copy.deepcopy(DEFAULT_SPEC), None))
    return cases


def _refined(path):
    out = {}
    with h5py.File(path, "r") as f:
        f["refined"].visititems(lambda n, o: out.__setitem__(n, o[()]) if isinstance(o, h5py.Dataset) else None)
    return out


def _same(a, b):
    return a.keys() == b.keys() and all(
        np.array_equal(a[k], b[k], equal_nan=getattr(a[k], "dtype", np.dtype("O")).kind == "f") for k in a)


def time_case(label, raw, repeats, tmp):
    spec = validate_spec(raw)
    grid = Path(tmp) / "grid.h5"
    run_sweep(spec, grid, jobs=JOBS, quiet=True, refine=False)       # the grid, sealed without refinement
    with h5py.File(grid, "r+") as f:      # unsealed again: finalize runs on it as after a grid
        f["complete"][()] = 0
    prestart_workers(JOBS).join()
    times = {"one process": [], f"{JOBS} workers": []}
    files = {}
    for rep in range(repeats):
        for way in times:
            path = Path(tmp) / f"{way.replace(' ', '_')}.h5"
            shutil.copy(grid, path)
            stop = _StopRequest()
            pool = None if way == "one process" else WorkerPool(JOBS, stop)
            t0 = time.perf_counter()
            finalize(path, spec, quiet=True, do_refine=True, stop=stop, pool=pool)
            times[way].append(time.perf_counter() - t0)
            files[way] = _refined(path)
    with h5py.File(grid, "r") as f:
        n_tasks = sum(min(spec["refine"]["starts"], int(np.isfinite(f[f"best/{t}/rms_mm"][:]).sum()))
                      for t in f["best"])
    med = {w: statistics.median(v) for w, v in times.items()}
    same = _same(*files.values())
    one, two = med["one process"], med[f"{JOBS} workers"]
    print(f"{label}: {n_tasks} starts; one process {one:.2f} s, {JOBS} workers {two:.2f} s "
          f"({one / two:.2f}x); same refined fits: {same}", flush=True)
    return dict(case=label, tasks=n_tasks, repeats=repeats, seconds={w: v for w, v in times.items()},
                median_s=med, speedup=one / two, identical=bool(same))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=str(REPO_ROOT / "benchmarks" / "bench_refine.json"))
    args = ap.parse_args(argv)
    repeats = 1 if args.quick else args.repeats
    t0 = time.perf_counter()
    rows = []
    try:
        for label, raw, n in _cases(args.quick):
            with tempfile.TemporaryDirectory() as tmp:
                rows.append(time_case(label, raw, n or repeats, tmp))
    finally:
        shutdown_workers()
    out = dict(benchmark="bench_refine", date=datetime.date.today().isoformat(),
               machine=dict(platform=platform.platform(), cpus=os.cpu_count(), python=platform.python_version()),
               command="python benchmarks/bench_refine.py" + (" --quick" if args.quick else ""),
               repeats=repeats, jobs=JOBS, rows=rows, wall_s=time.perf_counter() - t0)
    if not args.quick:
        Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
        print(f"wrote {args.out} ({out['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
