"""The accuracy the engine now reaches per point, measured on random points of the default grid.

Twelve points drawn (seeded) from the default sweep's ranges (ultrasonic scene, three-element
model, sliding floor, pressure). For each:

* **mesh error**: the exact-in-time markers (``kernels.simulate_exact``: no time error) on a
  mesh level against a Richardson extrapolation of 192 x 80 and 384 x 160 (finer than any
  level the engine checks, so independent of its choice), at the first default level (24 x 10,
  a check at the grid's middle E), the second (48 x 20, a check at both ends of the offset
  only) and the level the engine now chooses (every load position);
* **time error**: the sweep's RK4 (at the engine's chosen step) against the exact path on the
  chosen mesh;
* the engine's own per-point estimates of both (``/points/mesh_error_mm``, ``time_error_mm``),
  which should bound the true errors;
* cost: seconds per point of the engine's batched evaluation (``evaluate_points``, RK4) on
  each of those meshes, same points, same process (medians of 3).

    python benchmarks/accuracy_check.py [--out benchmarks/accuracy_check.json]
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

import numpy as np  # noqa: E402

from kernels import material_batch, simulate_exact  # noqa: E402
from sweep.engine.evaluate import evaluate_points  # noqa: E402
from sweep.engine.runner import warm_jit  # noqa: E402
from sweep.engine.spec import DEFAULT_SPEC, validate_spec  # noqa: E402

SEED = 10
N_POINTS = 12
OLD_LEVELS = {"first": (24, 10), "second": (48, 20)}
REF_LEVELS = ((192, 80), (384, 160))


def random_points(spec, rng, n):
    ax = spec.axes()

    def logu(k):
        return np.exp(rng.uniform(np.log(min(ax[k])), np.log(max(ax[k])), n))

    return dict(E=logu("E"), nu=rng.uniform(min(ax["nu"]), max(ax["nu"]), n), C_ela=logu("C_ela"),
                C_vis=logu("C_vis"), offset_mm=rng.uniform(min(ax["offset_mm"]), max(ax["offset_mm"]), n),
                marker_height_mm=rng.uniform(min(ax["marker_height_mm"]), max(ax["marker_height_mm"]), n))


def exact_markers(scene, hyp, level, p, compared):
    """(n_points, n_t, n_compared, 2) mm, exact in time, on mesh ``level``."""
    h = scene.check(dict(hyp, nx=level[0], ny=level[1], marker_height_mm=float(p["marker_height_mm"][0])))
    off = float(p["offset_mm"][0])
    prob = scene.problem(h, off)
    prob = prob.with_loads(list(prob.loads) + scene.loads(h, [off], prob.mesh))
    obs, _ = scene.observation(h, prob.mesh, compared)
    mats = material_batch("three_element", E=p["E"], nu=p["nu"], C_ela=p["C_ela"], C_vis=p["C_vis"])
    u = simulate_exact(prob, mats, scene.t_out(h), observe=obs).u[:, :, 0]
    return u.reshape(u.shape[0], -1, 2)[:, compared] * 1e3


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(REPO_ROOT / "benchmarks" / "accuracy_check.json"))
    args = ap.parse_args(argv)
    warm_jit()
    spec = validate_spec(dict(DEFAULT_SPEC, time_integration="rk4"))     # RK4's errors, against the closed form
    scene = spec.scene
    new_level = (int(spec["hypotheses"]["nx"]), int(spec["hypotheses"]["ny"]))
    compared = np.array([t in spec["trials"] and m in spec["markers"] for t, m in scene.labels()])
    hyp = {k: v for k, v in spec["hypotheses"].items() if k not in ("nx", "ny")}
    pts = random_points(spec, np.random.default_rng(SEED), N_POINTS)
    rows = []
    for i in range(N_POINTS):
        p = {k: np.array([v[i]]) for k, v in pts.items()}
        ref_a = exact_markers(scene, hyp, REF_LEVELS[0], p, compared)
        ref_b = exact_markers(scene, hyp, REF_LEVELS[1], p, compared)
        ref = ref_b + (ref_b - ref_a) / 3.0                  # Richardson, P1 order 2
        mesh_old = {k: float(np.abs(exact_markers(scene, hyp, lv, p, compared) - ref).max())
                    for k, lv in OLD_LEVELS.items()}
        ex_new = exact_markers(scene, hyp, new_level, p, compared)
        mesh_new = float(np.abs(ex_new - ref).max())
        res = evaluate_points(spec.data, {k: v.astype(float) for k, v in p.items()})
        d = res["disp_mm"][0][:, compared]
        time_new = float(np.abs(d - ex_new).max())
        rows.append(dict(point={k: float(v[0]) for k, v in p.items()}, amplitude_mm=float(np.abs(ref).max()),
                         mesh_error_old_mm=mesh_old, mesh_error_new_mm=mesh_new,
                         mesh_estimate_mm=float(res["mesh_error"][0]), time_error_mm=time_new,
                         time_estimate_mm=float(res["time_error"][0]), dt_s=float(res["dt"][0])))
    # the grid's worst case: its softest material at every load position, both ends of nu, the
    # highest marker placement (largest displacements); the pressure is a load, so one problem
    # per level serves every offset
    ax = spec.axes()
    levels = list(OLD_LEVELS.values()) + [new_level] + list(REF_LEVELS)
    probs = {}
    for lv in levels:
        h = scene.check(dict(hyp, nx=lv[0], ny=lv[1], marker_height_mm=max(ax["marker_height_mm"])))
        prob = scene.problem(h, 0.0)
        probs[lv] = (h, prob, scene.observation(h, prob.mesh, compared)[0])
    soft = dict(E=min(ax["E"]), C_ela=min(ax["C_ela"]), C_vis=min(ax["C_vis"]))
    corner = []
    for nu in (min(ax["nu"]), max(ax["nu"])):
        mats = material_batch("three_element", nu=nu, **soft)
        for off in sorted(ax["offset_mm"]):
            vals = {}
            for lv, (h, prob, obs) in probs.items():
                p_off = prob.with_loads(list(prob.loads) + scene.loads(h, [off], prob.mesh))
                vals[lv] = simulate_exact(p_off, mats, scene.t_out(h), observe=obs).u[:, :, 0] * 1e3
            ref = vals[REF_LEVELS[1]] + (vals[REF_LEVELS[1]] - vals[REF_LEVELS[0]]) / 3.0
            est = evaluate_points(spec.data, {k: np.array([v], dtype=float) for k, v in
                                              dict(soft, nu=nu, offset_mm=off,
                                                   marker_height_mm=max(ax["marker_height_mm"])).items()})
            corner.append(dict(nu=nu, offset_mm=off, amplitude_mm=float(np.abs(ref).max()),
                               errors_mm={f"{lv[0]}x{lv[1]}": float(np.abs(vals[lv] - ref).max())
                                          for lv in levels[:3]},
                               mesh_estimate_mm=float(est["mesh_error"][0])))
    # cost of the accuracy: the same 12 points through the engine on the old and the new mesh
    cost = {}
    for name, level in list(OLD_LEVELS.items()) + [("new", new_level)]:
        data = dict(spec.data, hypotheses=dict(spec["hypotheses"], nx=level[0], ny=level[1]))
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            evaluate_points(data, {k: v.astype(float) for k, v in pts.items()})
            times.append(time.perf_counter() - t0)
        cost[name] = dict(level=list(level), seconds_per_point=float(np.median(times)) / N_POINTS)
    rep = dict(machine=f"{platform.platform()} / {platform.processor() or 'cpu'}", seed=SEED,
               chosen_level=list(new_level), mesh_reason=spec["mesh_reason"], dt_reason=spec["dt_reason"],
               rows=rows, corner=corner, corner_material=soft, sweep_mesh_estimate_mm=spec["mesh_estimate"]["error_mm"],
               cost=cost)
    Path(args.out).write_text(json.dumps(rep, indent=1))
    names = [f"{lv[0]}x{lv[1]}" for lv in OLD_LEVELS.values()] + [f"{new_level[0]}x{new_level[1]}"]
    print(f"chosen mesh {names[-1]} (earlier choices {names[0]}, {names[1]}); step: "
          f"{spec['step_fraction']:g} x stability limit; mesh errors against Richardson of "
          f"{REF_LEVELS[0][0]}x{REF_LEVELS[0][1]} and {REF_LEVELS[1][0]}x{REF_LEVELS[1][1]}")
    print(f"{'E kPa':>7} {'nu':>5} {'C_ela':>8} {'C_vis':>8} {'amp mm':>7} | " + " ".join(f"{n:>8}" for n in names)
          + f" {'estimate':>8} | {'time':>8} {'estimate':>8}")
    for r in rows:
        q = r["point"]
        print(f"{q['E'] / 1e3:7.2f} {q['nu']:5.3f} {q['C_ela']:8.3g} {q['C_vis']:8.3g} {r['amplitude_mm']:7.2f} | "
              + " ".join(f"{r['mesh_error_old_mm'][k]:8.3f}" for k in OLD_LEVELS)
              + f" {r['mesh_error_new_mm']:8.3f} {r['mesh_estimate_mm']:8.3f} | "
              f"{r['time_error_mm']:8.1e} {r['time_estimate_mm']:8.1e}")
    print(f"softest corner (E {soft['E']:g} Pa, C_ela {soft['C_ela']:g}, C_vis {soft['C_vis']:g} Pa s, marker height "
          f"{max(ax['marker_height_mm']):g} mm), every load position: largest mesh error "
          + ", ".join(f"{n} {max(c['errors_mm'][n] for c in corner):.3f} mm" for n in names)
          + f"; engine's per-point estimate at the chosen level up to {max(c['mesh_estimate_mm'] for c in corner):.3f}"
          f" mm (sweep estimate {spec['mesh_estimate']['error_mm']:.3f} mm)")
    w = max(corner, key=lambda c: c["errors_mm"][names[1]])
    print(f"  worst for {names[1]}: offset {w['offset_mm']:g} mm, nu {w['nu']:g}: {w['errors_mm'][names[1]]:.3f} mm "
          f"(ends of the offset: " + ", ".join(f"{c['errors_mm'][names[1]]:.3f}" for c in corner
                                              if c["offset_mm"] in (min(ax['offset_mm']), max(ax['offset_mm'])))
          + " mm)")
    print("cost per point: " + ", ".join(f"{cost[k]['seconds_per_point'] * 1e3:.2f} ms ({n})"
                                         for k, n in zip(list(OLD_LEVELS) + ["new"], names))
          + f"; now / first {cost['new']['seconds_per_point'] / cost['first']['seconds_per_point']:.2f}, "
          f"now / second {cost['new']['seconds_per_point'] / cost['second']['seconds_per_point']:.2f}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
