"""Wall time of one RK4 step of the engine, against a plain NumPy/SciPy-sparse RK4 step.

For three rectangle meshes (about 200, 1,000 and 5,000 nodes) of an agar-like
block on a fixed floor, loaded by a uniform pressure on its top edge, this script

1. times ``kernels.integrators._rk4_segment`` (the jitted time loop that
   :func:`kernels.simulate` runs) for each system that steps in time:
   dynamic/elastic, dynamic/Maxwell, dynamic/three-element, quasi-static/Maxwell
   and quasi-static/three-element, on a batch of 1 parameter point and of 32
   points (per-point-step time);
2. times a plain NumPy/SciPy-sparse implementation of the same RK4 step (the
   assembled J^lambda, J^mu, SuperLU's own solve of the same KKT matrix) on one
   point, checks that both give the same state after the timed steps, and
   reports the ratio plain / numba;
3. measures the first-call cost of a tiny :func:`kernels.simulate` in fresh
   interpreters, once with an empty Numba cache (JIT compilation) and once with
   the normal, warm on-disk cache.

It prints a table and writes JSON (``benchmarks/bench_step.json`` by default).
The quasi-static elastic system has no time stepping (one KKT solve per output
time) and is not timed. The Numba kernels are serial, so the timings are
single-threaded.

Run from the repository root::

    python benchmarks/bench_step.py            # full run, about 1-2 minutes
    python benchmarks/bench_step.py --quick    # smoke run, small mesh, few steps
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

import numba  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402
import scipy.sparse as sp  # noqa: E402
import scipy.sparse.linalg as spl  # noqa: E402

from kernels import (ConstraintSchedule, FEProblem, Load, MaterialBatch,  # noqa: E402
                     edge_pressure_load, fixed_floor, material_batch, rectangle_mesh)
from kernels.integrators import (DYN_ELASTIC, DYN_VISCO, KIND_NAMES,  # noqa: E402
                                 QS_FLOW, QS_MAXWELL, Coefficients,
                                 Phase, Segment, StepGuard, _rk4_segment)
from kernels.problem import BatchInputs, _ladder, _ratio, stability  # noqa: E402

# -- the benchmark problem (SI units) ------------------------------------------
WIDTH, HEIGHT = 0.075, 0.03      # block size (m)
THICKNESS = 0.075                # out-of-plane thickness h (m)
DENSITY = 1185.0                 # rho (kg/m^3)
PRESSURE = 500.0                 # uniform pressure on the whole top edge (Pa)
E, NU = 2e4, 0.3                 # Young's modulus (Pa), Poisson ratio
C_MAXWELL = 5e3                  # Maxwell viscosity C (Pa s)
C_ELA, C_VIS = 2e3, 5e4          # three-element viscosities (Pa s)
T_END = 10.0                     # nominal run length (s): sets the default CSM gain
SAFETY = 0.5                     # dt = SAFETY x RK4 stability limit, as simulate's default
#: Divergence limit on |u| (m) handed to the kernels (simulate's ``divergence_limit``).
#: A timed call covers far more simulated time than T_END, and the Maxwell and
#: three-element blocks creep without bound under the pressure, past the default
#: limit (the object's size); with inf the check still runs and catches only NaN.
DIVERGENCE_LIMIT = np.inf

#: (nx, ny) cells, nx:ny about 5:2 -> (nx + 1)(ny + 1) = 198, 1,000 and 4,995 nodes.
MESHES = ((21, 8), (49, 19), (110, 44))
QUICK_MESHES = ((21, 8),)

#: (label, form, model) of every system that steps in time.
CASES = (("dynamic/elastic", "dynamic", "elastic"),
         ("dynamic/maxwell", "dynamic", "maxwell"),
         ("dynamic/three-element", "dynamic", "three_element"),
         ("quasi-static/maxwell", "quasi_static", "maxwell"),
         ("quasi-static/three-element", "quasi_static", "three_element"))
BATCH = 32                       # points of the batched measurement
PARAM_SPREAD = (0.8, 1.25)       # batch: moduli x geomspace(*spread), viscosities reversed

#: A tiny simulate for the first-call (compile / cache load) measurement, run in a
#: fresh interpreter: quasi-static Maxwell (equilibrium solve + RK4) and dynamic
#: elastic (velocity projection + RK4), each on a freshly built FEProblem.
FIRST_CALL_SCRIPT = r"""
import json, time
t0 = time.perf_counter()
import numpy as np
from kernels import (ConstraintSchedule, FEProblem, Load, edge_pressure_load, fixed_floor,
                     material_batch, rectangle_mesh, simulate)
t_import = time.perf_counter() - t0

def tiny():
    mesh = rectangle_mesh(0.075, 0.03, 5, 2)
    f = edge_pressure_load(mesh, 0.075, 0.0, 0.075, 500.0)
    prob = FEProblem(mesh, 0.075, 1185.0, ConstraintSchedule.always(fixed_floor(mesh)),
                     [Load("pressure", f)])
    simulate(prob, material_batch("maxwell", 2e4, 0.3, C=5e3), [0.1, 0.2], form="quasi_static")
    simulate(prob, material_batch("elastic", 2e4, 0.3), [1e-3], form="dynamic")

t0 = time.perf_counter(); tiny(); t_first = time.perf_counter() - t0
t0 = time.perf_counter(); tiny(); t_second = time.perf_counter() - t0
print(json.dumps({"import_s": t_import, "first_call_s": t_first, "second_call_s": t_second}))
"""


# -- problem and engine inputs ------------------------------------------------
def benchmark_problem(nx: int, ny: int) -> FEProblem:
    """The agar-like block: nx x ny cells, fixed floor, uniform pressure on the top."""
    mesh = rectangle_mesh(WIDTH, HEIGHT, nx, ny)
    f = edge_pressure_load(mesh, THICKNESS, 0.0, WIDTH, PRESSURE)          # (n_dofs,) N
    schedule = ConstraintSchedule.always(fixed_floor(mesh))
    return FEProblem(mesh, THICKNESS, DENSITY, schedule, [Load("pressure", f)])


def benchmark_materials(model: str, n_points: int) -> MaterialBatch:
    """n_points parameter points of ``model``: the agar values for one point, a spread for more."""
    if n_points == 1:
        up = down = np.ones(1)
    else:
        up = np.geomspace(*PARAM_SPREAD, n_points)
        down = up[::-1]
    if model == "elastic":
        return material_batch("elastic", E * up, NU)
    if model == "maxwell":
        return material_batch("maxwell", E * up, NU, C=C_MAXWELL * down)
    return material_batch("three_element", E * up, NU, C_ela=C_ELA * down, C_vis=C_VIS * down)


@dataclass
class SegmentInputs:
    """Everything ``_rk4_segment`` takes, for phase 0 of the problem at t = 0."""

    kind: int
    ratio: float         # B-matrix ratio of the quasi-static KKT matrix (0 for dynamic)
    dt: float            # RK4 step (s)
    phase: Phase         # operators, KKT factors and work arrays
    coef: Coefficients
    seg: Segment
    limit: float         # divergence limit on |u| (m)

    def fresh_state(self):
        """Zero state Y (n_blocks, n_dofs, P) and zeroed unstable (P,), drift (P,) flags."""
        shp = self.phase.work.k1.shape
        return np.zeros(shp), np.zeros(shp[2], dtype=np.bool_), np.zeros(shp[2])

    def run(self, Y, n_steps, unstable, drift):
        """n_steps RK4 steps of the engine, in place on Y."""
        _rk4_segment(self.kind, Y, self.dt, n_steps, self.phase, self.coef, self.seg,
                     StepGuard(self.limit, unstable, drift))


def segment_inputs(problem: FEProblem, materials: MaterialBatch, form: str) -> SegmentInputs:
    """Build the inputs of one ``_rk4_segment`` call as ``kernels.simulate`` does.

    System kind, step and coefficients as :func:`kernels.problem.simulate` picks
    them; operators, KKT factors, work arrays, loads and targets from
    :class:`kernels.problem.BatchInputs` for constraint phase 0 at t = 0, with one step for the whole batch:
    the smallest stable step of its points, on simulate's half-octave ladder,
    and :data:`DIVERGENCE_LIMIT` for the divergence check.
    """
    P = materials.n_points
    kinds, dt_stable, _, om = stability(problem, materials, form, T_END)
    if np.unique(kinds).size != 1:
        raise ValueError("the batch mixes system kinds")
    kd = int(kinds[0])
    k, eta, alpha, g, _ = materials.part_coefficients()
    if kd == QS_FLOW:
        ratios, s = {_ratio(eta[0, q], eta[1, q]) for q in range(P)}, eta[1]
    elif kd == QS_MAXWELL:
        ratios, s = {_ratio(k[0, q], k[1, q]) for q in range(P)}, k[1]
    else:
        ratios, s = {0.0}, np.ones(P)
    if len(ratios) != 1:
        raise ValueError("the batch needs more than one KKT factorization")
    ratio = ratios.pop()
    dt = float(_ladder(min(SAFETY * dt_stable.min(), T_END)))
    coef = Coefficients(*(np.ascontiguousarray(a) for a in (k, eta, alpha, g, s, om)))

    batch = BatchInputs(problem, kd, ratio, np.arange(P), coef)
    _, phase = batch.phase(0)
    return SegmentInputs(kd, ratio, dt, phase, coef, batch.segment(0, 0.0), DIVERGENCE_LIMIT)


# -- the plain NumPy/SciPy implementation ---------------------------------------
class PlainRK4:
    """The RK4 step of ``_rk4_segment`` for one parameter point, in NumPy/SciPy-sparse.

    Same equations (see :mod:`kernels.integrators`): the assembled sparse
    J^lambda, J^mu of the problem, A^T as a sparse matrix, and SuperLU's own
    solve with the KKT matrix ``[[B, -A], [-A^T, 0]]`` factorized once, with
    the options :class:`kernels.kkt.KKTFactorization` uses. The state is
    Y (n_blocks, n_dofs); the divergence check and the constraint-drift record
    after each step are those of the engine.
    """

    def __init__(self, problem: FEProblem, inputs: SegmentInputs, q: int = 0):
        self.kind = inputs.kind
        A = problem.schedule.phases[0][1].A.tocsc()
        B = (sp.diags(problem.mass) if self.kind in (DYN_ELASTIC, DYN_VISCO)
             else problem.stiffness(inputs.ratio))
        K = sp.bmat([[B, -A], [-A.T, None]], format="csc")
        self.lu = spl.splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.1)
        self.J_lam, self.J_mu = problem.J_lam.tocsr(), problem.J_mu.tocsr()
        self.AT = A.T.tocsr()
        self.n = A.shape[0]
        k, eta, alpha, g, s, om = (np.asarray(c)[..., q] for c in inputs.coef)
        self.k, self.eta, self.alpha, self.g = k, eta, alpha, g        # (2,) per Lame part
        self.s, self.omega = float(s), float(om)    # KKT scale (Pa or Pa s), CSM gain (1/s)
        self.f, self.fd, self.b, self.bd = (x[:, q].copy() for x in inputs.seg)  # N, N/s, m, m/s
        self.dt, self.limit = inputs.dt, inputs.limit

    def connection(self, zl, zm):
        """J^lambda zl + J^mu zm (N)."""
        return self.J_lam @ zl + self.J_mu @ zm

    def rhs(self, tau, Y):
        """dY/dt at local time tau (s)."""
        n, w = self.n, self.omega
        f = self.f + tau * self.fd
        if self.kind == QS_MAXWELL:
            uvl, uvm = Y
            frc = self.connection(self.k[0] * uvl, self.k[1] * uvm)
            u = self.lu.solve(np.concatenate([(f + frc) / self.s,
                                              -(self.b + tau * self.bd)]))[:n]
            return np.stack([self.alpha[0] * (u - uvl), self.alpha[1] * (u - uvm)])
        u = Y[0]
        cres = self.AT @ u - (self.b + tau * self.bd)          # A^T u - b (m)
        if self.kind == QS_FLOW:
            wl, wm = Y[1], Y[2]
            v = self.lu.solve(np.concatenate([(f - self.connection(wl, wm)) / self.s,
                                              -(self.bd - w * cres)]))[:n]
            return np.stack([v, -self.alpha[0] * wl + self.g[0] * v,
                             -self.alpha[1] * wm + self.g[1] * v])
        v = Y[1]
        if self.kind == DYN_ELASTIC:
            frc = self.connection(self.k[0] * u, self.k[1] * u)
        else:
            frc = self.connection(self.eta[0] * v + Y[2], self.eta[1] * v + Y[3])
        c = 2.0 * w * (self.AT @ v - self.bd) + w * w * cres
        a = self.lu.solve(np.concatenate([f - frc, c]))[:n]
        if self.kind == DYN_ELASTIC:
            return np.stack([v, a])
        return np.stack([v, a, -self.alpha[0] * Y[2] + self.g[0] * v,
                         -self.alpha[1] * Y[3] + self.g[1] * v])

    def run(self, Y, n_steps, state):
        """n_steps RK4 steps in place on Y; ``state`` = {'unstable': bool, 'drift': float}."""
        dt = self.dt
        h2, h6 = 0.5 * dt, dt / 6.0
        for step in range(n_steps):
            tau = step * dt
            K1 = self.rhs(tau, Y)
            K2 = self.rhs(tau + h2, Y + h2 * K1)
            K3 = self.rhs(tau + h2, Y + h2 * K2)
            K4 = self.rhs(tau + dt, Y + dt * K3)
            Y += h6 * (K1 + 2.0 * K2 + 2.0 * K3 + K4)
            if not state["unstable"] and not np.abs(Y[0]).max() <= self.limit:
                state["unstable"] = True
                Y[:] = 0.0
            if self.kind != QS_MAXWELL and not state["unstable"]:
                cres = self.AT @ Y[0] - (self.b + (tau + dt) * self.bd)
                state["drift"] = max(state["drift"], float(np.abs(cres).max()))


# -- timing -------------------------------------------------------------------
def time_steps(runs: dict, min_time: float, n_min: int, repeats: int) -> dict:
    """Time each ``run(n_steps)`` of ``runs``: {name: (s per step, N, best call s)}.

    Each run gets a warm-up call of one step, then its own N: the first step
    count, grown from 1, whose call takes at least 1.25 min_time (s) (a margin
    for the machine's jitter), and at least n_min. Then ``repeats`` rounds time
    every run once with its N, interleaved, so that slow drifts of the
    machine's speed hit all runs alike; each run's best round counts. A run
    whose best call still came out shorter than min_time (the machine sped up
    after its calibration) gets a longer N and is timed again, up to 3 times.
    """
    def call(run, n):
        t0 = time.perf_counter()
        run(n)
        return time.perf_counter() - t0

    target = 1.25 * min_time
    n_steps = {}
    for name, run in runs.items():
        run(1)
        n = 1
        while (elapsed := call(run, n)) < target:
            n = int(min(10 * n, np.ceil(1.2 * n * target / max(elapsed, 1e-9))))
        n_steps[name] = max(n_min, n)
    best = {}
    pending = list(runs)
    for _ in range(3):
        for name in pending:
            best[name] = np.inf
        for _ in range(repeats):
            for name in pending:
                best[name] = min(best[name], call(runs[name], n_steps[name]))
        pending = [name for name in pending if best[name] < min_time]
        if not pending:
            break
        for name in pending:
            n_steps[name] = int(np.ceil(n_steps[name] * target / best[name]))
    return {name: (best[name] / n_steps[name], n_steps[name], best[name]) for name in runs}


def bench_case(problem, form, model, min_time, n_min, repeats):
    """One mesh and one model: engine at P = 1 and P = BATCH, plain at P = 1, agreement."""
    one = segment_inputs(problem, benchmark_materials(model, 1), form)
    batch = segment_inputs(problem, benchmark_materials(model, BATCH), form)
    plain = PlainRK4(problem, one)
    Y, uns, dr = one.fresh_state()
    Yb, unsb, drb = batch.fresh_state()
    Yp = np.zeros(one.phase.work.k1.shape[:2])
    state = {"unstable": False, "drift": 0.0}
    timed = time_steps({"numba_1": lambda n: one.run(Y, n, uns, dr),
                        "numba_batch": lambda n: batch.run(Yb, n, unsb, drb),
                        "plain_1": lambda n: plain.run(Yp, n, state)},
                       min_time, n_min, repeats)
    out = {}
    for name, (t, n, call_s) in timed.items():
        out[f"t_{name}"], out[f"n_{name}"], out[f"call_s_{name}"] = t, n, call_s
    out["t_numba_batch_per_point"] = out.pop("t_numba_batch") / BATCH
    if (uns.any() or unsb.any() or state["unstable"]
            or not (np.isfinite(Y).all() and np.isfinite(Yb).all() and np.isfinite(Yp).all())):
        raise RuntimeError(f"{form}/{model}: a timed run diverged")
    # agreement: both implementations from a zero state, the plain run's N steps each
    n_check = out["n_plain_1"]
    Y, uns, dr = one.fresh_state()
    one.run(Y, n_check, uns, dr)
    Yp = np.zeros(Y.shape[:2])
    state = {"unstable": False, "drift": 0.0}
    plain.run(Yp, n_check, state)
    out["n_check"] = n_check
    out["rel_diff"] = float(np.abs(Y[:, :, 0] - Yp).max() / np.abs(Y).max())
    out["drift_diff"] = float(abs(dr[0] - state["drift"]))   # max |A^T u - b| records (m)
    out["kind"] = KIND_NAMES[one.kind]
    out["dt"] = one.dt
    out["dt_batch"] = batch.dt
    out["ratio_plain_numba"] = out["t_plain_1"] / out["t_numba_1"]
    return out


def first_call_times(cold: bool) -> dict:
    """Import and first / second tiny-simulate times (s) in a fresh interpreter.

    cold: NUMBA_CACHE_DIR points at a new empty directory, so every kernel is
    compiled; otherwise the normal on-disk cache is used (primed by one
    discarded run first). The difference first - second is the JIT (or cache
    load) cost.
    """
    env = dict(os.environ)
    env.pop("NUMBA_DISABLE_JIT", None)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO_ROOT), env.get("PYTHONPATH")]))
    cmd = [sys.executable, "-c", FIRST_CALL_SCRIPT]

    def run_once():
        res = subprocess.run(cmd, env=env, cwd=REPO_ROOT, capture_output=True, text=True,
                             check=True)
        return json.loads(res.stdout.strip().splitlines()[-1])

    if cold:
        with tempfile.TemporaryDirectory(prefix="numba_cache_") as d:
            env["NUMBA_CACHE_DIR"] = d
            r = run_once()
    else:
        run_once()
        r = run_once()
    r["first_minus_second_s"] = r["first_call_s"] - r["second_call_s"]
    return r


def machine_info() -> dict:
    """Platform, processor, CPU count and the versions the timings depend on."""
    return {"platform": platform.platform(), "processor": platform.processor(),
            "machine": platform.machine(), "cpu_count": os.cpu_count(),
            "python": platform.python_version(), "numba": numba.__version__,
            "numpy": np.__version__, "scipy": scipy.__version__,
            "kernels": "serial Numba kernels (no prange)"}


# -- report -------------------------------------------------------------------
def print_table(results, first_call):
    """The per-case timings (ms), the agreement check and the first-call times (s)."""
    hdr = (f"{'nodes':>6} {'dofs':>6}  {'model':<27} {'numba P=1':>10} {'numba P=32':>11} "
           f"{'plain P=1':>10} {'plain/':>7} {'rel diff':>9}  {'N steps':>16}")
    unit = (f"{'':>6} {'':>6}  {'':<27} {'ms/step':>10} {'ms/pt-step':>11} "
            f"{'ms/step':>10} {'numba':>7} {'(state)':>9}  {'(1 / 32 / plain)':>16}")
    print(hdr)
    print(unit)
    print("-" * len(hdr))
    for r in results:
        steps = f"{r['n_numba_1']} / {r['n_numba_batch']} / {r['n_plain_1']}"
        print(f"{r['nodes']:>6} {r['dofs']:>6}  {r['model']:<27} "
              f"{1e3 * r['t_numba_1']:>10.4f} {1e3 * r['t_numba_batch_per_point']:>11.4f} "
              f"{1e3 * r['t_plain_1']:>10.4f} {r['ratio_plain_numba']:>7.2f} "
              f"{r['rel_diff']:>9.1e}  {steps:>16}")
    print("quasi-static/elastic: no time stepping (one KKT solve per output time), not timed.")
    print("One step = 4 RK4 stages; best of the repeats. P=32: batch time / (32 points x N "
          "steps). rel diff: max|Y_numba - Y_plain| / max|Y_numba|, one point, after the "
          "plain run's N steps from rest.")
    for name, fc in first_call.items():
        print(f"first tiny simulate, {name}: import {fc['import_s']:.2f} s, first call "
              f"{fc['first_call_s']:.2f} s, second call {fc['second_call_s']:.3f} s "
              f"-> {'JIT compile' if name.startswith('cold') else 'cache load'} "
              f"{fc['first_minus_second_s']:.2f} s")


def main(argv=None):
    """Run every case, print the table, write the JSON report."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: the ~200-node mesh only, few steps, one repeat")
    ap.add_argument("--out", type=Path, default=REPO_ROOT / "benchmarks" / "bench_step.json",
                    help="JSON output path (default: benchmarks/bench_step.json)")
    args = ap.parse_args(argv)
    if numba.config.DISABLE_JIT:
        sys.exit("NUMBA_DISABLE_JIT is set: the engine would run as plain Python; unset it")
    meshes = QUICK_MESHES if args.quick else MESHES
    min_time, n_min, repeats = (0.02, 2, 1) if args.quick else (0.2, 5, 5)   # s, steps, calls

    t_start = time.perf_counter()
    results = []
    for nx, ny in meshes:
        problem = benchmark_problem(nx, ny)
        for label, form, model in CASES:
            r = {"nx": nx, "ny": ny, "nodes": problem.mesh.n_nodes,
                 "dofs": problem.mesh.n_dofs, "model": label, "form": form,
                 "material": model}
            r.update(bench_case(problem, form, model, min_time, n_min, repeats))
            results.append(r)
    first_call = {"cold cache (NUMBA_CACHE_DIR empty)": first_call_times(cold=True),
                  "warm cache": first_call_times(cold=False)}
    wall = time.perf_counter() - t_start

    print_table(results, first_call)
    print(f"total benchmark wall time {wall:.1f} s")
    report = {
        "timestamp": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "quick": args.quick,
        "settings": {"min_time_s": min_time, "n_min_steps": n_min, "repeats": repeats,
                     "batch": BATCH, "param_spread": PARAM_SPREAD, "safety": SAFETY,
                     "t_end_s": T_END, "divergence_limit_m": str(DIVERGENCE_LIMIT)},
        "problem": {"width_m": WIDTH, "height_m": HEIGHT, "thickness_m": THICKNESS,
                    "density_kg_m3": DENSITY, "pressure_Pa": PRESSURE, "E_Pa": E, "nu": NU,
                    "C_maxwell_Pa_s": C_MAXWELL, "C_ela_Pa_s": C_ELA, "C_vis_Pa_s": C_VIS,
                    "floor": "fixed", "load": "uniform pressure on the whole top edge"},
        "not_timed": {"quasi-static/elastic": "no time stepping: one KKT solve per output time"},
        "time_units": "t_*: s per RK4 step (4 stages), t_numba_batch_per_point: s per "
                      "point-step; n_*: steps per timed call; call_s_*: best timed call (s)",
        "results": results,
        "first_call": first_call,
        "wall_time_s": wall,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
