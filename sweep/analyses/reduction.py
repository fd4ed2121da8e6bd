"""Which reduction does each scene need? The 3D tetrahedral scenes against their 2D reductions, measured.

``python run_sweep.py reduction`` answers three questions with numbers and writes
``results/reduction/`` (``report.md``, ``reduction.json``, ``speed_accuracy.png``, the sweeps'
HDF5 files, the verdicts, and ``ultrasonic_3d_best_fit.vtu``: the 3D best fit's deformed mesh
for ParaView):

1. **Ultrasonic scene (Table I).** The same elastic sweep (E, nu, load offset along x, marker
   height; both trials) is run on the 3D scene ``ultrasonic_3d`` (the weight a pressure disc on
   the top face) and on each 2D reduction of the scene ``ultrasonic``: plane strain under the
   contact pressure F / (pi R^2), plane strain under the depth average F / (2 R D), and plane
   stress under the depth average. For each trial, the markers of 3D and of the reduction are
   compared at the 3D best fit and at the reduction's own best fit (both ways: the largest
   difference counts), and the best joint and per-trial RMS errors are set side by side. A
   reduction "stays within 0.1 mm of 3D" when that largest difference is at most 0.1 mm (the
   engine's marker error budget, a fifth of Table I's reading step). The 3D markers' own mesh
   error at the best fit is measured against a Richardson reference of two finer levels.
2. **MR scene (Table II).** The 3D bar is a lever: its push depth grows linearly from a fulcrum
   beyond its fixed end. One elastic sweep over which end is fixed (none: the 2D assumption;
   front, z = 0; back, z = 55 mm), the fulcrum's distance beyond that face, the depth at the
   pushed end, the plate (fixed or sliding), the bar's x and nu; then ``verdict`` marker by
   marker, for 3D and for the 2D scene's plane-strain sweep. Under displacement control the
   deformed state does not depend on the moduli or the viscosities (one Poisson ratio: the
   field is the elastic one for the prescribed push), so the elastic model decides what the
   geometry can reproduce; it predicts full recovery after the release.
3. **Cost against accuracy.** Seconds per point of the batched exact path on the 2D and 3D
   meshes of the ultrasonic scene against each level's marker error (against its own
   Richardson reference), with each 2D reduction's model error (its difference from 3D) as the
   floor no 2D mesh can go below.

``--quick`` runs small grids and coarse meshes (the tests use it); the full run takes about
half an hour on 2 cores and needs about 8 GB for the finest 3D level (48 x 16 x 48 cells).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sweep.engine.evaluate import STATUS_OK, evaluate_points
from sweep.engine.export import write_point
from sweep.engine.fitting import target_columns
from sweep.engine.runner import run_sweep
from sweep.engine.spec import validate_spec
from sweep.engine.storage import is_complete, open_finished
from sweep.plots import OKABE_ITO, SERIES_COLOURS, legend_below, save_figure, series_style, set_titles, styled

BUDGET_MM = 0.1
REDUCTIONS = (
    ("plane strain, contact pressure", {"plane": "strain", "load_2d": "contact_pressure"}),
    ("plane strain, depth average", {"plane": "strain", "load_2d": "depth_average"}),
    ("plane stress, depth average", {"plane": "stress", "load_2d": "depth_average"}),
)
TARGETS = ("joint", "trial_1", "trial_2")


def _settings(quick: bool) -> dict:
    if quick:
        return dict(grid={"E": {"log": [4e3, 1.6e4], "n": 3}, "nu": [0.3, 0.45],
                          "offset_mm": [-4.0, 0.0, 4.0], "marker_height_mm": [10.0, 14.0]},
                    mesh_3d=(12, 4, 12), levels_3d=((6, 2, 6), (12, 4, 12), (24, 8, 24)),
                    mesh_2d=(24, 10), levels_2d=((12, 5), (24, 10), (48, 20), (96, 40)),
                    refine={"starts": 1, "maxfev": 30},
                    mr_grid={"E": [1e4], "nu": [0.45], "push_depth_mm": [2.0, 4.0],
                             "fixed_end": ["none", "back"], "pivot_beyond_mm": [0.0],
                             "offset_mm": [0.0, 4.0]},
                    mr_mesh_3d=(6, 3, 6), mr_mesh_2d=(22, 10), mr_refine={"starts": 1, "maxfev": 20})
    return dict(grid={"E": {"log": [2e3, 3.2e4], "n": 9}, "nu": [0.2, 0.3, 0.4, 0.45],
                      "offset_mm": {"lin": [-8.0, 8.0], "n": 9},
                      "marker_height_mm": [6.0, 10.0, 14.0, 18.0, 22.0]},
                mesh_3d=(24, 8, 24), levels_3d=((12, 4, 12), (24, 8, 24), (48, 16, 48)),
                mesh_2d=(48, 20), levels_2d=((24, 10), (48, 20), (96, 40), (192, 80)),
                refine={"starts": 2, "maxfev": 60},
                mr_grid={"E": [1e4], "nu": [0.3, 0.45], "push_depth_mm": [1.0, 2.0, 3.0, 4.0, 6.0, 8.0],
                         "fixed_end": ["none", "front", "back"], "pivot_beyond_mm": [0.0, 55.0],
                         "plate": ["fixed", "sliding"], "offset_mm": {"lin": [-8.0, 8.0], "n": 9}},
                mr_mesh_3d=(12, 6, 12), mr_mesh_2d=(44, 20), mr_refine={"starts": 2, "maxfev": 60})


def _cells(cells):
    keys = ("nx", "ny", "nz") if len(cells) == 3 else ("nx", "ny")
    return dict(zip(keys, (int(c) for c in cells)))


def ultrasonic_specs(quick=False) -> dict:
    """{label: raw spec} of the 3D sweep and its 2D reductions (the same grid)."""
    st = _settings(quick)
    base = {"model": "elastic", "trials": [1, 2], "markers": [1, 2, 3, 4, 5], "metric": "rms", "top_k": 3,
            "time_integration": "exact", "grid": st["grid"], "refine": st["refine"]}
    out = {"3D": dict(base, name="reduction: ultrasonic 3D", scene="ultrasonic_3d",
                      hypotheses=dict(floor="sliding", load_model="pressure", **_cells(st["mesh_3d"])))}
    for label, hyp in REDUCTIONS:
        out[label] = dict(base, name=f"reduction: ultrasonic 2D, {label}", scene="ultrasonic",
                          hypotheses=dict(floor="sliding", load_model="pressure", **hyp,
                                          **_cells(st["mesh_2d"])))
    return out


def mr_specs(quick=False) -> dict:
    st = _settings(quick)
    base = {"model": "elastic", "trials": [0], "metric": "rms", "top_k": 3, "refine": st["mr_refine"]}
    g2 = {k: v for k, v in st["mr_grid"].items() if k not in ("fixed_end", "pivot_beyond_mm", "plate")}
    return {"3D lever": dict(base, name="reduction: MR bar 3D lever", scene="mr_bar_3d", grid=st["mr_grid"],
                             hypotheses=_cells(st["mr_mesh_3d"])),
            "2D plane strain": dict(base, name="reduction: MR bar 2D", scene="mr_bar", grid=g2,
                                    hypotheses=_cells(st["mr_mesh_2d"]))}


def _file(out_dir, label):
    return Path(out_dir) / (label.replace(", ", "_").replace(" ", "_").replace("/", "") + ".h5")


def _run(raw, path, jobs):
    spec = validate_spec(raw)
    if not (path.exists() and is_complete(path, spec)):
        run_sweep(spec, path, jobs=jobs, quiet=True)
    return spec


def best(path, target):
    """(RMS mm, params) of a file's best refined fit for ``target`` (params: the grid's axes)."""
    with open_finished(path, ValueError) as f:
        names = list(json.loads(f.attrs["spec_json"])["grid_values"])
        g = f[f"refined/{target}"]
        rms = g["rms_mm"][:]
        r = int(np.nanargmin(rms))
        params = {}
        for k in names:
            v = g[k][r]
            params[k] = v.decode() if isinstance(v, bytes) else (v.tolist() if np.ndim(v) else float(v))
    return float(rms[r]), params


def markers_at(spec, params) -> np.ndarray:
    """Simulated marker displacements (n_states, n_obs, 2) mm of one point of ``spec`` (a
    validated spec or its ``data``)."""
    data = spec.data if hasattr(spec, "data") else spec
    q = {}
    for k in data["grid_values"]:
        v = params[k]
        q[k] = np.array([v], dtype=object) if isinstance(v, str) else np.array([float(v)])
    res = evaluate_points(data, q)
    if res["status"][0] != STATUS_OK:
        raise ValueError(f"the point {params} did not run: {res['reason'][0]}")
    return res["disp_mm"][0]


def _trial_cols(spec, trial):
    return target_columns(spec.data, spec.scene, f"trial_{trial}")[trial]


def ultrasonic_answer(out_dir, jobs=2, quick=False) -> dict:
    """Question 1: 3D against each 2D reduction at the best fits (see the module docstring)."""
    out_dir = Path(out_dir)
    specs, files = {}, {}
    for label, raw in ultrasonic_specs(quick).items():
        files[label] = _file(out_dir, "ultrasonic " + label)
        t0 = time.perf_counter()
        specs[label] = _run(raw, files[label], jobs)
        print(f"  ultrasonic {label}: {time.perf_counter() - t0:.1f} s", flush=True)
    fits = {lab: {t: best(files[lab], t) for t in TARGETS} for lab in specs}
    diffs = {}
    for label, _ in REDUCTIONS:
        per = {}
        for trial in (1, 2):
            tgt = f"trial_{trial}"
            cols = _trial_cols(specs["3D"], trial)
            worst = 0.0
            where = ""
            for who in ("3D", label):          # at the 3D best fit, then at the reduction's own
                p = fits[who][tgt][1]
                d3 = markers_at(specs["3D"], p)[:, cols]
                d2 = markers_at(specs[label], p)[:, cols]
                dv = float(np.nanmax(np.abs(d3 - d2)))
                if dv >= worst:
                    worst, where = dv, f"at the {who} best fit"
            # each model at its own best fit: how far apart the fitted predictions lie
            own = float(np.nanmax(np.abs(markers_at(specs["3D"], fits["3D"][tgt][1])[:, cols]
                                         - markers_at(specs[label], fits[label][tgt][1])[:, cols])))
            per[tgt] = dict(max_diff_mm=worst, where=where, own_fits_diff_mm=own,
                            E_ratio=fits[label][tgt][1]["E"] / fits["3D"][tgt][1]["E"])
        m = max(v["max_diff_mm"] for v in per.values())
        diffs[label] = dict(per_trial=per, max_diff_mm=m, within_budget=bool(m <= BUDGET_MM))
    mesh = mesh_error_3d(specs["3D"], fits["3D"]["trial_1"][1], _settings(quick)["levels_3d"])
    vtu = out_dir / "ultrasonic_3d_best_fit.vtu"
    write_point(specs["3D"], fits["3D"]["trial_1"][1], vtu)
    return dict(files={k: str(v) for k, v in files.items()},
                fits={lab: {t: dict(rms_mm=r, params=p) for t, (r, p) in fv.items()} for lab, fv in fits.items()},
                differences=diffs, mesh_error_3d=mesh, vtu=str(vtu),
                within=[lab for lab, d in diffs.items() if d["within_budget"]])


def mesh_error_3d(spec, params, levels) -> dict:
    """Marker error of each 3D level at ``params`` against the Richardson (order 2) reference
    of the two finest ``levels``: {'levels', 'error_mm' per level but the finest}."""
    vals = []
    cols = [c for t in spec["trials"] for c in _trial_cols(spec, t)]
    for lev in levels:
        # the same validated sweep with another mesh: only the fixed hypotheses differ
        data = dict(spec.data, hypotheses=dict(spec["hypotheses"], **_cells(lev)))
        t0 = time.perf_counter()
        vals.append(markers_at(data, params)[:, cols])
        print(f"  3D mesh {lev}: {time.perf_counter() - t0:.1f} s", flush=True)
    ref = vals[-1] + (vals[-1] - vals[-2]) / 3.0
    err = [float(np.nanmax(np.abs(v - ref))) for v in vals[:-1]]
    order = float(np.log2(np.nanmax(np.abs(vals[0] - vals[1])) / max(np.nanmax(np.abs(vals[1] - vals[2])), 1e-300)))
    return dict(levels=[list(l) for l in levels], error_mm=err, observed_order=order,
                reference=f"Richardson (order 2) from {list(levels[-2])} and {list(levels[-1])}")


def speed_accuracy(quick=False, n_points=64) -> dict:
    """Seconds per point of the batched exact path and marker error, per mesh level, 2D and 3D.

    Each level evaluates ``n_points`` points (E and the load offset varied, one nu) through
    :func:`evaluate_points` in one call, factorization included; the error is the level's
    largest marker difference from the Richardson reference of the two finest levels.
    """
    st = _settings(quick)
    out = {}
    rng = np.random.default_rng(0)
    E = np.exp(rng.uniform(np.log(4e3), np.log(3.2e4), n_points))
    off = rng.uniform(-6.0, 6.0, n_points)
    for label, scene, levels, extra in (("3D", "ultrasonic_3d", st["levels_3d"], {}),
                                        ("2D plane strain, contact pressure", "ultrasonic", st["levels_2d"],
                                         {"plane": "strain", "load_2d": "contact_pressure"})):
        rows, vals = [], []
        for lev in levels:
            raw = {"scene": scene, "model": "elastic", "trials": [1, 2], "markers": [1, 2, 3, 4, 5],
                   "time_integration": "exact", "refine": False,
                   "grid": {"E": [1e4], "nu": [0.45], "offset_mm": [0.0], "marker_height_mm": [10.0]},
                   "hypotheses": dict(floor="sliding", load_model="pressure", **extra,
                                      **_cells(lev))}
            spec = validate_spec(raw)
            q = {"E": E, "nu": np.full(n_points, 0.45), "offset_mm": off,
                 "marker_height_mm": np.full(n_points, 10.0)}
            from sweep.engine import caches
            caches.PROBLEMS.clear()                   # every level pays its own factorization
            t0 = time.perf_counter()
            res = evaluate_points(spec.data, q)
            dt = time.perf_counter() - t0
            vals.append(res["disp_mm"][:, -1])
            n_nodes = spec.scene.mesh(spec.scene.check(dict(spec["hypotheses"]))).n_nodes
            rows.append(dict(level=list(lev), nodes=int(n_nodes), seconds_per_point=dt / n_points))
            print(f"  speed/accuracy {label} {lev}: {dt / n_points * 1e3:.2f} ms per point", flush=True)
        ref = vals[-1] + (vals[-1] - vals[-2]) / 3.0
        for r, v in zip(rows, vals):
            r["error_mm"] = float(np.nanmax(np.abs(v - ref)))
        out[label] = rows[:-1]            # the finest level is part of the reference
    return out


def mr_answer(out_dir, jobs=2, quick=False) -> dict:
    """Question 2: does the 3D lever reproduce markers 2, 3, 7 and 8? (verdict per marker)."""
    from .verdict import verdict

    out_dir = Path(out_dir)
    rep = {}
    for label, raw in mr_specs(quick).items():
        path = _file(out_dir, "mr " + label)
        t0 = time.perf_counter()
        _run(raw, path, jobs)
        print(f"  MR {label}: {time.perf_counter() - t0:.1f} s", flush=True)
        v = verdict(path, out_dir / (path.stem + "_verdict"))
        labels = [tuple(lb) for lb in v["labels"]]
        per = {}
        for c, (_, m) in enumerate(labels):
            per[int(m)] = dict(fit=[str(x) for x in v["cls"][:, c]],
                               any_point=[str(x) for x in v["single_cls"][:, c]],
                               measured_mm=np.asarray(v["measured"][:, c]).round(2).tolist(),
                               simulated_mm=np.asarray(v["simulated"][:, c]).round(2).tolist())
        names = list(raw["grid"])
        rep[label] = dict(file=str(path), rms_mm=float(v["rms"]), params={k: v["params"][k] for k in names},
                          markers=per,
                          states=list(v["states"]), report=v["report"])
    return rep


@styled
def _chart(sa, diffs, png):
    """Cost per point against marker error per mesh level, 2D and 3D, with each 2D reduction's
    difference from 3D (the floor no 2D mesh goes below) and the error budget."""
    fig = Figure(figsize=(8.0, 7.6), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(111)
    for i, (label, rows) in enumerate(sa.items()):
        x = [r["seconds_per_point"] * 1e3 for r in rows]
        y = [r["error_mm"] for r in rows]
        ax.loglog(x, y, **series_style(i), ms=6, label=f"{label}: mesh error of its own model")
        for r, xx, yy in zip(rows, x, y):
            ax.annotate(" x ".join(map(str, r["level"])), (xx, yy), textcoords="offset points", xytext=(5, 4),
                        color=SERIES_COLOURS[i % len(SERIES_COLOURS)])
    for (label, d), ls in zip(diffs.items(), (":", "--", "-.")):
        ax.axhline(d["max_diff_mm"], color="0.4", ls=ls, lw=1.2,
                   label=f"2D {label}: its difference from 3D at the same parameters")
    ax.axhline(BUDGET_MM, color=OKABE_ITO["black"], lw=1.2, label=f"marker error budget {BUDGET_MM} mm")
    ax.set_xlabel("cost per point (ms, one process; batched exact path, factorization included)")
    ax.set_ylabel("largest marker error (mm)")
    ax.margins(x=0.2)            # room for the level labels right of the last point
    legend_below(ax, ncol=1)
    ax.grid(alpha=0.3, which="both")
    set_titles(fig, "Cost against marker accuracy, 2D and 3D",
               "scene ultrasonic_3d and its 2D reductions (scene ultrasonic), elastic model, sliding floor, the "
               "weight as a pressure; labels: mesh cells")
    return save_figure(fig, png, dpi=120)


def run_reduction(out_dir="results/reduction", jobs=2, quick=False) -> dict:
    """All three answers; writes ``report.md``, ``reduction.json`` and ``speed_accuracy.png``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    us = ultrasonic_answer(out_dir, jobs, quick)
    mr = mr_answer(out_dir, jobs, quick)
    sa = speed_accuracy(quick)
    png = _chart(sa, us["differences"], out_dir / "speed_accuracy.png")
    rep = dict(quick=quick, ultrasonic=us, mr=mr, speed_accuracy=sa, chart=str(png),
               seconds=time.perf_counter() - t0)
    (out_dir / "reduction.json").write_text(json.dumps(rep, indent=1, default=float))
    (out_dir / "report.md").write_text(report(rep))
    rep["report"] = str(out_dir / "report.md")
    return rep


def _params(p) -> str:
    def one(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        if isinstance(v, list):
            return "[" + ", ".join(one(x) for x in v) + "]"
        return str(v)
    return ", ".join(f"{k} = {one(v)}" for k, v in p.items())


def report(rep) -> str:
    us, mr, sa = rep["ultrasonic"], rep["mr"], rep["speed_accuracy"]
    L = ["# Which reduction each scene needs", "",
         ("(quick run: small grids and coarse meshes)" if rep["quick"] else ""), "",
         "## 1. Ultrasonic scene: 3D against its 2D reductions", "",
         "Largest marker difference 3D - 2D over both trials' markers, at the 3D best fit and at "
         "the reduction's own best fit (per trial):", "",
         "| reduction | trial 1 (mm) | trial 2 (mm) | within 0.1 mm of 3D |", "|---|---|---|---|"]
    for lab, d in us["differences"].items():
        t = d["per_trial"]
        L.append(f"| {lab} | {t['trial_1']['max_diff_mm']:.3f} | {t['trial_2']['max_diff_mm']:.3f} | "
                 f"{'yes' if d['within_budget'] else 'no'} |")
    L += ["", "Each model at its own best fit (the fitted predictions), and the 2D fit's E against 3D's:", "",
          "| reduction | trial 1 (mm) | trial 2 (mm) | E_2D / E_3D trial 1 | trial 2 |", "|---|---|---|---|---|"]
    for lab, d in us["differences"].items():
        t = d["per_trial"]
        L.append(f"| {lab} | {t['trial_1']['own_fits_diff_mm']:.3f} | {t['trial_2']['own_fits_diff_mm']:.3f} | "
                 f"{t['trial_1']['E_ratio']:.3f} | {t['trial_2']['E_ratio']:.3f} |")
    L += ["", "Best refined fits (RMS marker error, mm; parameters of the joint fit):", "",
          "| model | joint | trial 1 | trial 2 | joint fit |", "|---|---|---|---|---|"]
    for lab, fv in us["fits"].items():
        L.append(f"| {lab} | " + " | ".join(f"{fv[t]['rms_mm']:.3f}" for t in TARGETS) + " | "
                 + _params(fv["joint"]["params"]) + " |")
    me = us["mesh_error_3d"]
    L += ["", f"3D mesh error at the trial-1 best fit ({me['reference']}; observed order "
          f"{me['observed_order']:.2f}): " + ", ".join(f"{'x'.join(map(str, lv))}: {e:.3f} mm" for lv, e in
                                                    zip(me["levels"], me["error_mm"])), ""]
    if us["within"]:
        L.append(f"Within 0.1 mm of 3D: {', '.join(us['within'])}.")
    else:
        L.append("No 2D reduction stays within 0.1 mm of 3D: this scene needs 3D (scene `ultrasonic_3d`).")
    L += ["", f"ParaView: `{us['vtu']}` (the 3D trial-1 best fit, point data displacement_mm).", "",
          "## 2. MR scene: does the 3D lever reproduce markers 2, 3, 7 and 8?", ""]
    for lab, r in mr.items():
        ps = _params(r["params"])
        L += [f"**{lab}** (best refined fit, RMS {r['rms_mm']:.2f} mm; {ps})", "",
              "| marker | " + " | ".join(f"{s}: fit / any point" for s in r["states"]) + " | measured -> simulated (mm) |",
              "|---|" + "---|" * len(r["states"]) + "---|"]
        for m in (2, 3, 7, 8):
            if m not in r["markers"]:
                continue
            x = r["markers"][m]
            cells = " | ".join(f"{a} / {b}" for a, b in zip(x["fit"], x["any_point"]))
            mv = "; ".join(f"{np.round(a, 1).tolist()} -> {np.round(b, 1).tolist()}"
                           for a, b in zip(x["measured_mm"], x["simulated_mm"]))
            L.append(f"| {m} | {cells} | {mv} |")
        L.append("")
    L += ["## 3. Cost per point against marker accuracy", "",
          "| model | mesh | nodes | ms per point | marker error (mm) |", "|---|---|---|---|---|"]
    for lab, rows in sa.items():
        for r in rows:
            L.append(f"| {lab} | {' x '.join(map(str, r['level']))} | {r['nodes']} | "
                     f"{r['seconds_per_point'] * 1e3:.2f} | {r['error_mm']:.3f} |")
    L += ["", f"![speed/accuracy]({Path(rep['chart']).name})", "",
          f"Total time {rep['seconds']:.0f} s."]
    return "\n".join(L) + "\n"
