"""Is the mesh error of a finite-strain point the small-strain one the plan states?

The plan's mesh check (``sweep.engine.choices.choose_mesh``) estimates each level's marker error from
the small-strain elastic response against a Richardson reference, also for a finite-strain sweep. This
script measures both kinematics' mesh errors on the levels of each scene's finite-strain study, at a
point of its fits, through the engine (``run_sweep``, one point, the mesh set per level):

* **Table I**: the ultrasonic study's scene (fixed floor, the weight following the contact in finite
  strain), elastic, E = 6.9 kPa (at 4.7 kPa the
  finite-strain block collapses under the weight), nu = 0.3, offset -6 mm, marker height 10 mm, t = 6 s; levels 48 x 20,
  96 x 40, 192 x 80;
* **Table II**: ``specs/mr_bar.toml``'s scene, elastic, E = 8 kPa, nu = 0.3, bar offset 4 mm, agar
  bottom 2 mm, pushes of 5 and 6 mm (the fits' depths); levels 44 x 20, 88 x 40, 176 x 80.

Finite strain is neo-Hookean (the spec default). Per kinematics: the compared markers' displacements on
each level, the observed order of the differences between levels, and each level's error against the
Richardson reference of the two finest (largest marker |difference|, mm); where the finest level
has no solution, the two coarsest levels' difference.

Run from the repository root::

    python benchmarks/finite_mesh_error.py      # about 3 minutes on 2 cores
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

import h5py  # noqa: E402
import numpy as np  # noqa: E402

from sweep.analyses.compare import read_spec  # noqa: E402
from sweep.analyses.models import MODELS, model_spec, spec_model_spec  # noqa: E402
from sweep.engine.evaluate import STATUS_NAMES  # noqa: E402
from sweep.engine.runner import run_sweep  # noqa: E402
from sweep.engine.spec import validate_spec  # noqa: E402

CASES = (
    ("table1", "E 6.9 kPa, offset -6 mm", {"E": [6.93e3], "nu": [0.3], "offset_mm": [-6.0], "marker_height_mm": [10.0]},
     ((48, 20), (96, 40), (192, 80))),
    ("table2", "push 5 mm", {"E": [8e3], "nu": [0.3], "offset_mm": [4.0], "push_depth_mm": [5.0],
                             "agar_bottom_y_mm": [2.0]}, ((44, 20), (88, 40), (176, 80))),
    ("table2", "push 6 mm", {"E": [8e3], "nu": [0.3], "offset_mm": [4.0], "push_depth_mm": [6.0],
                             "agar_bottom_y_mm": [2.0]}, ((44, 20), (88, 40), (176, 80))),
)


def _spec(scene, grid, level, kinematics):
    if scene == "table1":
        spec, base = model_spec("elastic", {}), None
    else:
        raw, base, _ = read_spec(REPO_ROOT / "specs" / "mr_bar.toml")
        spec = spec_model_spec(raw, "elastic", dict(MODELS)["elastic"])
    spec.setdefault("hypotheses", {}).update(nx=level[0], ny=level[1])
    spec["grid"] = dict(grid)
    spec["name"] = f"mesh error in {kinematics} strain on {scene}, {level[0]} x {level[1]}"
    spec["kinematics"] = kinematics
    spec["chunk_size"] = 1
    return validate_spec(spec, base_dir=base)


def markers(scene, grid, level, kinematics, folder):
    path = Path(folder) / f"{scene}_{kinematics}_{level[0]}x{level[1]}.h5"
    path.unlink(missing_ok=True)
    run_sweep(_spec(scene, grid, level, kinematics), path, jobs=1, quiet=True, refine=False)
    with h5py.File(path, "r") as f:
        status = STATUS_NAMES[int(f["points/status"][0])]
        u = f["sim/displacement_mm"][0]          # (n_states, n_obs, 2) mm
    return status, u[np.isfinite(u)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(REPO_ROOT / "benchmarks" / "finite_mesh_error.json"))
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for scene, what, grid, levels in CASES:
            for kin in ("small", "finite"):
                runs = [markers(scene, grid, lv, kin, tmp) for lv in levels]
                st = [r[0] for r in runs]
                row = dict(scene=scene, case=what, kinematics=kin, levels=[list(lv) for lv in levels], status=st)
                if all(s == "ok" for s in st):
                    u = [r[1] for r in runs]
                    d01, d12 = np.abs(u[0] - u[1]).max(), np.abs(u[1] - u[2]).max()
                    order = float(np.log2(d01 / d12)) if d12 > 0 else None
                    # Richardson on the two finest with the observed order (2, P1 displacements, if it
                    # cannot be observed)
                    p = order if order is not None and 0.5 < order < 4 else 2.0
                    ref = u[2] + (u[2] - u[1]) / (2 ** p - 1)
                    row.update(max_marker_mm=float(np.abs(u[2]).max()), observed_order=order,
                               error_mm=[float(np.abs(x - ref).max()) for x in u])
                elif st[0] == st[1] == "ok":            # the finest level's block collapsed: two levels only
                    u = [r[1] for r in runs[:2]]
                    row.update(max_marker_mm=float(np.abs(u[1]).max()),
                               difference_mm=float(np.abs(u[0] - u[1]).max()))
                rows.append(row)
                print(f"{scene}, {what}, {kin}: {st}; " + (
                    f"order {row['observed_order']:.2f}, errors " + ", ".join(
                        f"{lv[0]}x{lv[1]} {e:.3f} mm" for lv, e in zip(levels, row["error_mm"]))
                    if "error_mm" in row else f"two coarsest differ by {row['difference_mm']:.3f} mm"
                    if "difference_mm" in row else "not all levels converged"), flush=True)
    out = dict(benchmark="finite_mesh_error", date=datetime.date.today().isoformat(),
               machine=dict(platform=platform.platform(), cpus=os.cpu_count(), python=platform.python_version()),
               command="python benchmarks/finite_mesh_error.py", rows=rows, wall_s=time.perf_counter() - t0)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out} ({out['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
