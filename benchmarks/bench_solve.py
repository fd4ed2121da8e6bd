"""The KKT triangular solves alone: the engine's jitted row-oriented solves against SuperLU's own
``splu(K).solve`` of the same matrix, one and 32 right-hand sides, on meshes of 1,025 and 5,050
nodes (ultrasonic block, union-jack, fixed floor, quasi-static unit stiffness at nu = 0.3).
Medians of 30 solves, in one run.

    python benchmarks/bench_solve.py [--out benchmarks/bench_solve.json]
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spl

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from kernels import ConstraintSchedule, FEProblem, fixed_floor, rectangle_mesh  # noqa: E402
from kernels.kkt import _kkt_solve  # noqa: E402
from kernels.problem import _ratio  # noqa: E402


def median_time(f, repeats=30):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "bench_solve.json"))
    args = ap.parse_args(argv)
    rows = []
    for nx, ny in ((40, 24), (100, 49)):
        mesh = rectangle_mesh(0.075, 0.03, nx, ny, "union_jack")
        prob = FEProblem(mesh, 0.075, 1185.0, ConstraintSchedule.always(fixed_floor(mesh)), [])
        r = _ratio(0.3 / (1.3 * 0.4), 1 / 2.6)
        B, A = sp.csc_matrix(prob.stiffness(r)), sp.csc_matrix(prob.schedule.phases[0][1].A)
        K = sp.bmat([[B, -A], [-A.T, None]], format="csc")
        lu = spl.splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.1)   # the engine's own options
        kkt = prob.kkt(0, "stiffness", r)
        for P in (1, 32):
            X = np.random.default_rng(1).standard_normal((K.shape[0], P))
            Y, W = X.copy(), np.empty_like(X)
            _kkt_solve(kkt.lu, Y, W)                                      # compiled / loaded
            assert np.allclose(Y, lu.solve(X), rtol=1e-8, atol=1e-8 * np.abs(Y).max())

            def engine():
                Y[:] = X
                _kkt_solve(kkt.lu, Y, W)
            t_e, t_s = median_time(engine), median_time(lambda: lu.solve(X))
            rows.append(dict(nodes=len(mesh.nodes), rhs=P, engine_us_per_rhs=t_e / P * 1e6,
                             superlu_us_per_rhs=t_s / P * 1e6, engine_speedup=t_s / t_e))
            print(f"nodes {len(mesh.nodes):5d}, {P:2d} right-hand sides: engine {t_e / P * 1e6:7.1f} us, "
                  f"splu.solve {t_s / P * 1e6:7.1f} us per right-hand side: engine {t_s / t_e:.2f}x")
    Path(args.out).write_text(json.dumps(dict(machine=platform.platform(), date=time.strftime("%Y-%m-%d"),
                                              rows=rows), indent=1))


if __name__ == "__main__":
    main()
