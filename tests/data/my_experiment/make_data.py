"""Make the synthetic marker data of the new-user experiment (``markers.csv``).

The experiment (``my_experiment.toml``): a 60 mm wide x 25 mm high x 60 mm deep agar
block (150 g) on a sliding floor; a 300 g cylindrical weight of 30 mm diameter is put
on the centre of its top face at t = 0 and left there. 6 markers per trial are read
from video frames every 0.5 s from t = 0 to 10 s, in two trials. The video's image
frame has its origin at the block's top-left corner and its y axis points DOWN,
so image (x, y) = (x_obj, 25 mm - y_obj). Readings are rounded
to 0.5 mm and a few are missing.

The data are made by a path INDEPENDENT of ``sweep.engine.model`` (only ``kernels``
is used), with known hidden parameters (:data:`TRUTH`):

* a 240 x 100 union-jack mesh (0.25 mm cells, finer than any level the sweep
  chooses), plane strain, thickness = the block's 60 mm depth;
* a sliding floor (``kernels.sliding_floor``);
* the weight as a uniform contact pressure F / (pi R^2) over its 30 mm chord
  (``kernels.edge_pressure_load``), F = m g, switched on as a step at t = 0;
* the three-element model, quasi-static, in closed form in time
  (``kernels.simulate_exact``: correspondence principle);
* the true marker positions (seeded random jitter around a 3 x 2 pattern, trial 2
  shifted) interpolated with ``kernels.interpolation_matrix``;
* image frame, 0.5 mm rounding, and 3 blanked readings (one x only, one y only,
  one both), chosen by the seed.

Deterministic: ``python tests/data/my_experiment/make_data.py`` rewrites
``markers.csv`` byte for byte (seed :data:`SEED`); ``--check`` only compares.
"""
from __future__ import annotations

import argparse
import io
import math
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2]))

from kernels import (ConstraintSchedule, FEProblem, Load, PiecewiseLinear, edge_pressure_load,  # noqa: E402
                     interpolation_matrix, material_batch, rectangle_mesh, simulate_exact, sliding_floor)

SEED = 20240611
G = 9.80665                        # m/s^2 (the engine's standard gravity)
W_MM, H_MM, D_MM = 60.0, 25.0, 60.0
BLOCK_G = 150.0
WEIGHT_G, WEIGHT_DIAM_MM = 300.0, 30.0
FRAME_STEP_S, T_END_S = 0.5, 10.0
READING_STEP_MM = 0.5
NX, NY = 240, 100                  # truth mesh (0.25 mm cells)
#: the hidden material (the sweep should find it): three-element, plane strain
TRUTH = dict(E=12e3, nu=0.35, C_ela=2e4, C_vis=4e5)
#: marker pattern (object frame, mm) before the seeded jitter; trial 2 is shifted
PATTERN_MM = [(15.0, 8.0), (30.0, 8.0), (45.0, 8.0), (15.0, 17.0), (30.0, 17.0), (45.0, 17.0)]
TRIAL_SHIFT_MM = {1: (0.0, 0.0), 2: (-2.0, -2.5)}
N_BLANK = 3


def true_marker_positions(rng) -> dict:
    """{trial: (6, 2) mm} true initial marker positions, object frame."""
    out = {}
    for trial, (sx, sy) in TRIAL_SHIFT_MM.items():
        p = np.array(PATTERN_MM) + [sx, sy] + rng.uniform(-1.0, 1.0, size=(len(PATTERN_MM), 2))
        out[trial] = p
    return out


def simulate_markers(positions_mm: dict, t_s: np.ndarray) -> dict:
    """{trial: (n_t, 6, 2) mm} marker displacements (object axes) of the truth model."""
    W, H, D = W_MM * 1e-3, H_MM * 1e-3, D_MM * 1e-3
    mesh = rectangle_mesh(W, H, NX, NY, "union_jack")
    rho = BLOCK_G * 1e-3 / (W * H * D)
    F = WEIGHT_G * 1e-3 * G                         # N
    R = WEIGHT_DIAM_MM * 1e-3 / 2
    p = F / (math.pi * R**2)                        # contact pressure on the central slice (Pa)
    f0 = edge_pressure_load(mesh, D, W / 2 - R, W / 2 + R, p)
    prob = FEProblem(mesh, D, rho, ConstraintSchedule.always(sliding_floor(mesh)),
                     [Load("weight", f0, PiecewiseLinear.constant(1.0))])
    mats = material_batch("three_element", **{k: np.array([v]) for k, v in TRUTH.items()})
    out = {}
    for trial, pos in positions_mm.items():
        P = interpolation_matrix(mesh, pos * 1e-3)
        res = simulate_exact(prob, mats, t_s, observe=P)
        out[trial] = res.u[:, :, 0].reshape(len(t_s), -1, 2) * 1e3
    return out


def to_image(xy_obj_mm):
    """Object frame -> image frame: origin at the top-left corner, y pointing down."""
    xy = np.asarray(xy_obj_mm, dtype=np.float64)
    return np.stack([xy[..., 0], H_MM - xy[..., 1]], axis=-1)


def rounded(v):
    return np.round(np.asarray(v) / READING_STEP_MM) * READING_STEP_MM


def fmt(v) -> str:
    if not math.isfinite(v):
        return ""
    s = f"{v:.1f}"
    return "0.0" if s == "-0.0" else s


def make_csv() -> str:
    rng = np.random.default_rng(SEED)
    pos = true_marker_positions(rng)
    times = np.round(np.arange(0.0, T_END_S + 1e-9, FRAME_STEP_S), 6)
    disp = simulate_markers(pos, times[1:])
    rows = []          # (trial, marker, frame index, x_img, y_img)
    for trial in sorted(pos):
        read0 = rounded(to_image(pos[trial]))
        for m in range(len(PATTERN_MM)):
            rows.append([trial, m + 1, 0, *read0[m]])
        cur = rounded(to_image(pos[trial][None] + disp[trial]))     # (n_t, 6, 2)
        for k in range(len(times) - 1):
            for m in range(len(PATTERN_MM)):
                rows.append([trial, m + 1, k + 1, *cur[k, m]])
    # blank a few readings (never at t = 0): one x only, one y only, one both
    later = [i for i, r in enumerate(rows) if r[2] > 0]
    pick = rng.choice(later, size=N_BLANK, replace=False)
    for which, i in zip(("x", "y", "xy"), sorted(pick)):
        if "x" in which:
            rows[i][3] = math.nan
        if "y" in which:
            rows[i][4] = math.nan
    rows.sort(key=lambda r: (r[2], r[0], r[1]))         # frame by frame, like a video log
    buf = io.StringIO()
    buf.write("# Synthetic data of tests/data/my_experiment (made by make_data.py, seed "
              f"{SEED}; do not edit by hand).\n"
              "# Image frame: origin at the block's top-left corner, x to the right, y pointing DOWN\n"
              "# (y = 25 mm at the floor). Readings in mm, rounded to 0.5 mm; empty = missing.\n"
              "trial,marker,t_s,x_mm,y_mm,frame_name\n")
    for trial, marker, k, x, y in rows:
        t = times[k]
        name = "initial" if k == 0 else f"frame_{k:02d}"
        buf.write(f"{trial},{marker},{t:g},{fmt(x)},{fmt(y)},{name}\n")
    return buf.getvalue()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--check", action="store_true", help="only check markers.csv is up to date")
    args = ap.parse_args(argv)
    text = make_csv()
    path = HERE / "markers.csv"
    if args.check:
        same = path.is_file() and path.read_text() == text
        print("markers.csv is up to date" if same else "markers.csv differs from what make_data.py makes")
        return 0 if same else 1
    path.write_text(text)
    print(f"wrote {path} ({text.count(chr(10))} lines)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
