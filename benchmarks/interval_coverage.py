"""How often the engine's 95 % fit intervals (sweep/engine/intervals.py) hold the truth.

The time-series study's creep-and-recovery video (Table I's block, the weight lifted at 6 s,
295 frames to 12 s) simulated directly with ``kernels`` (sweep.analyses.timeseries.synthetic_video,
not through a scene file) on the sweep's mesh, then read ``--draws`` times at seeded random
rounding phases (0.5 mm steps, one phase per marker component for every frame), each draw fitted
through the engine's residuals (scipy least squares from the truth, E, nu, C_ela, C_vis; the
offset and marker height held) and given its intervals by ``fit_interval``. Reports, per
parameter, how many intervals hold the truth, the sd of the standardised errors, and the median
scatter factor; writes ``benchmarks/interval_coverage.json``. ``tests/test_intervals.py`` runs the
same with 100 draws of seed 2026.

Run from the repository root::

    python benchmarks/interval_coverage.py --draws 200 --seed 1     # about 2 minutes
"""
from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np


def coverage(draws: int, seed: int) -> dict:
    from scipy.optimize import least_squares

    from sweep.analyses import timeseries as ts
    from sweep.engine.intervals import Z95, fit_interval
    from sweep.engine.objective import ParameterSpace, as_residuals, evaluate
    from sweep.engine.spec import load_spec_file

    design = next(d for d in ts.DESIGNS if d.name == "creep_recovery")
    folder = Path(tempfile.mkdtemp(prefix="coverage_"))
    video = ts.synthetic_video(design, mesh=ts.SWEEP_MESH)
    ts.write_design_files(design, video, folder)
    spec = load_spec_file(ts.write_spec(design, folder, quick=True))
    space = ParameterSpace.of_grid(spec.axes(), "trial_1", [1], start=ts.TRUTH, scale="ln",
                                   exclude=("offset_mm", "marker_height_mm"))
    x_true = space.scaled(ts.TRUTH)
    d = video["displacement_mm"]
    q = ts.READING_STEP_MM
    rng = np.random.default_rng(seed)
    inside, z, scatter = np.zeros(space.size, int), [], []
    t0 = time.perf_counter()
    for _ in range(draws):
        phase = rng.uniform(-q / 2, q / 2, (1,) + d.shape[1:])
        data = as_residuals(spec, spec.scene, "trial_1", q * np.round((phase + d) / q) - q * np.round(phase / q))

        def res(x):
            ev = evaluate(space, spec, x[None], data)
            return np.where(ev.ok[0], ev.residuals[0], 1e3)

        sol = least_squares(res, x_true, method="trf", xtol=1e-12, ftol=1e-14, gtol=1e-12, max_nfev=40,
                            diff_step=1e-5)
        fi = fit_interval(space, spec, dict(zip(space.names, space.physical(sol.x))), data)
        inside += np.abs(sol.x - x_true) <= Z95 * fi.se
        z.append((sol.x - x_true) / fi.se)
        scatter.append(fi.scatter_factor)
    sd = np.std(np.array(z), axis=0)
    return dict(draws=draws, seed=seed, parameters=list(space.names), inside=inside.tolist(),
                z_sd=[round(float(v), 3) for v in sd], median_scatter=round(float(np.median(scatter)), 3),
                seconds=round(time.perf_counter() - t0, 1), machine=platform.platform(),
                command=f"python benchmarks/interval_coverage.py --draws {draws} --seed {seed}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--draws", type=int, default=200)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", default=str(Path(__file__).with_name("interval_coverage.json")))
    a = p.parse_args(argv)
    r = coverage(a.draws, a.seed)
    Path(a.out).write_text(json.dumps(r, indent=1) + "\n")
    for n, k, s in zip(r["parameters"], r["inside"], r["z_sd"]):
        print(f"{n:<6} truth inside the 95 % interval in {k} of {r['draws']}; sd of the standardised error {s}")
    print(f"median scatter factor {r['median_scatter']}; {r['seconds']} s; wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
