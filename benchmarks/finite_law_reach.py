"""Where each finite-strain law still has an equilibrium on the paper's two scenes.

The viscous models' finite-strain law is the seed paper's rate laws carried over to (E, S)
(docs/three_element_model.md §5), with St. Venant-Kirchhoff springs, which soften in compression
and collapse past about 40 % local strain, or neo-Hookean ones (``hyperelastic``, the default for
every model). This script runs the engine (``run_sweep``, grid only, the step the engine's own
stability rule gives, no refinement) at the fitted geometry of each scene in finite strain, and
records for each law and load which points converge:

* **Table I** (the ultrasonic study's scene: fixed floor, the 500 g weight as a pressure that
  follows the deformed contact, offset -6 mm, the kinematics study's 48 x 20 mesh, t = 6 s): E on the
  study's ladder (2.2e3..3.2e4 Pa, nu = 0.3);
* **Table II** (``specs/mr_bar.toml``'s scene, bar at offset 4 mm, agar bottom 2 mm, on the 88 x 40
  mesh its finite-strain study ran on, E = 8e3 Pa, nu = 0.3): push depth 1..6 mm.

Laws: the elastic model, quasi-static Maxwell (C = 3e5 Pa s) and quasi-static three-element
(C_ela = 3e4 Pa, C_vis = 3e5 Pa s), each with neo-Hookean (``hyperelastic = "neo_hookean"``) and
St. Venant-Kirchhoff (``"svk"``) springs. Each point's status and reason come from the result
file, as a sweep stores them.

Run from the repository root::

    python benchmarks/finite_law_reach.py      # about 10 minutes on 2 cores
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
from sweep.analyses.kinematics import STUDY_MESH  # noqa: E402
from sweep.analyses.models import MODELS, model_spec, spec_model_spec  # noqa: E402
from sweep.engine.evaluate import STATUS_NAMES  # noqa: E402
from sweep.engine.runner import run_sweep  # noqa: E402
from sweep.engine.spec import validate_spec  # noqa: E402

LAWS = tuple((m, law) for m in ("elastic", "maxwell", "three_element") for law in ("neo_hookean", "svk"))
VISCOSITY = {"elastic": {}, "maxwell": {"C": [3e5]}, "three_element": {"C_ela": [3e4], "C_vis": [3e5]}}
TABLE1_E = [float(x) for x in np.geomspace(2.2e3, 3.2e4, 8)]
TABLE2_PUSH = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]


def _spec(scene, model, hyperelastic):
    if scene == "table1":
        spec = model_spec(model, {})
        spec["hypotheses"].update(STUDY_MESH)
        grid = {"E": TABLE1_E, "nu": [0.3], "offset_mm": [-6.0], "marker_height_mm": [10.0]}
        base = None
    else:
        raw, base, _ = read_spec(REPO_ROOT / "specs" / "mr_bar.toml")
        spec = spec_model_spec(raw, model, dict(MODELS)[model])
        spec.setdefault("hypotheses", {}).update(nx=88, ny=40)
        grid = {"E": [8e3], "nu": [0.3], "offset_mm": [4.0], "push_depth_mm": TABLE2_PUSH,
                "agar_bottom_y_mm": [2.0]}
    grid.update(VISCOSITY[model])
    spec["grid"] = grid
    spec["name"] = f"finite-strain reach: {model} ({hyperelastic} springs) on {scene}"
    spec["kinematics"] = "finite"
    spec["time_error_mm"] = False          # the engine's step (0.25 of the stability limit), unchecked here
    spec["chunk_size"] = 1
    spec["hyperelastic"] = hyperelastic
    return validate_spec(spec, base_dir=base)


def probe(scene, model, hyperelastic, folder, jobs):
    path = Path(folder) / f"{scene}_{model}_{hyperelastic}.h5"
    t0 = time.perf_counter()
    run_sweep(_spec(scene, model, hyperelastic), path, jobs=jobs, quiet=True, refine=False)
    wall = time.perf_counter() - t0
    with h5py.File(path, "r") as f:
        st = [STATUS_NAMES[int(s)] for s in f["points/status"][:]]
        reason = [r.decode() for r in f["points/reason"][:]]
        axis = f["points/E"][:] if scene == "table1" else f["points/push_depth_mm"][:]
        secs = f["points/seconds"][:]
    order = np.argsort(axis)
    # the outcome: ok, or the reason's lead ('failed': Newton did not converge; 'diverged or inverted')
    rows = [dict(value=float(axis[i]), status=st[i], seconds=float(secs[i]),
                 outcome="ok" if st[i] == "ok" else reason[i].split(":")[0]) for i in order]
    law = hyperelastic
    print(f"{scene}, {model} ({law}): " + ", ".join(f"{r['value']:g} {r['outcome']}" for r in rows)
          + f" ({wall:.0f} s)", flush=True)
    return dict(scene=scene, model=model, law=law, axis="E_Pa" if scene == "table1" else "push_depth_mm",
                points=rows, wall_s=wall)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=str(REPO_ROOT / "benchmarks" / "finite_law_reach.json"))
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for scene in ("table1", "table2"):
            for model, hyp in LAWS:
                rows.append(probe(scene, model, hyp, tmp, args.jobs))
    out = dict(benchmark="finite_law_reach", date=datetime.date.today().isoformat(),
               machine=dict(platform=platform.platform(), cpus=os.cpu_count(), python=platform.python_version()),
               command="python benchmarks/finite_law_reach.py", table1_E=TABLE1_E, table2_push_mm=TABLE2_PUSH,
               rows=rows, wall_s=time.perf_counter() - t0)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out} ({out['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
