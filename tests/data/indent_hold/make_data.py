"""Make the synthetic marker and force data of the shipped indent-and-hold scenes
(``sweep/scenes/data/indent_hold_markers.csv``, ``indent_hold_forces.csv``; the scenes are
``sweep/scenes/indent_hold.toml``, markers only, and ``indent_hold_force.toml``, with the load
cell's record).

The experiment: a 50 mm wide x 20 mm high x 50 mm deep agar block glued to its plate; a
rigid cylinder 10 mm across is pushed 3 mm into the centre of the top face over 1 s and held
to t = 20 s. Five markers about 10 mm below the top are tracked every second; the probe's
image frame has its origin at the block's top-left corner and its y axis pointing DOWN
(image y = 20 mm - object y). Readings are rounded to 0.1 mm.

The data are made by a path INDEPENDENT of the one the engine takes for this scene:

* time: fixed-step RK4 of the three-element model's quasi-static form (``kernels.simulate``,
  dt = 20 ms) with its internal variables, where the engine (time_integration = 'auto') uses
  the exact path's elastic following (``kernels.simulate_exact``) and never steps in time;
* space: a 200 x 80 union-jack mesh (0.25 mm cells), finer than every level the engine
  chooses from, with the cylinder's contact built here (top nodes the undeformed surface
  would penetrate at full depth follow its lower surface), not by ``sweep.engine.model``;
* the hidden material :data:`TRUTH`; markers from a seeded jitter around a row;
* the force: the pushed nodes' summed constraint multipliers of the same RK4 run (the force the
  cylinder presses with), every :data:`FORCE_STEP_S`, rounded to :data:`FORCE_READING_STEP_N`
  (the engine takes its own reaction on its own mesh, by the exact path's relaxation
  convolution).

Deterministic: ``python tests/data/indent_hold/make_data.py`` rewrites the CSVs byte for
byte (seed :data:`SEED`, about a minute); ``--check`` only compares.
"""
from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]
sys.path.insert(0, str(ROOT))

from kernels import (ConstraintSchedule, FEProblem, PiecewiseLinear, fixed_floor,  # noqa: E402
                     interpolation_matrix, material_batch, pushed_nodes, rectangle_mesh, simulate)

OUT = ROOT / "sweep" / "scenes" / "data" / "indent_hold_markers.csv"
FORCES_OUT = ROOT / "sweep" / "scenes" / "data" / "indent_hold_forces.csv"
FORCE_STEP_S = 0.25
FORCE_TIMES_S = np.arange(FORCE_STEP_S, 20.0 + 1e-9, FORCE_STEP_S)
FORCE_READING_STEP_N = 0.01          # the load cell resolves 10 mN
SEED = 20261218
W_MM, H_MM, D_MM = 50.0, 20.0, 50.0
DENSITY = 1050.0                     # kg/m^3
CYL_DIAM_MM, DEPTH_MM, X_MM, T_PUSH_S = 10.0, 3.0, 25.0, 1.0
FRAMES_S = np.arange(0.0, 20.0 + 1e-9, 1.0)
READING_STEP_MM = 0.1
NX, NY = 200, 80                     # truth mesh (0.25 mm cells)
DT_S = 0.02
#: the hidden material: three-element, plane strain
TRUTH = dict(E=15e3, nu=0.4, C_ela=3e4, C_vis=5e5)
ROW_MM = [(15.0, 10.0), (20.0, 10.0), (25.0, 10.0), (30.0, 10.0), (35.0, 10.0)]


def truth_problem():
    """The FE problem of the truth: mesh, fixed floor, the cylinder's pushed contact nodes."""
    W, H, D = W_MM * 1e-3, H_MM * 1e-3, D_MM * 1e-3
    mesh = rectangle_mesh(W, H, NX, NY, "union_jack")
    top = mesh.boundary_nodes("top")
    x = mesh.nodes[top, 0]
    R, d, xb = CYL_DIAM_MM * 1e-3 / 2, DEPTH_MM * 1e-3, X_MM * 1e-3
    gap = R - np.sqrt(np.maximum(R**2 - (x - xb) ** 2, 0.0))     # surface below the cylinder's bottom
    inside = (np.abs(x - xb) < R) & (gap < d)
    push = pushed_nodes(mesh, top[inside], -(d - gap[inside]), PiecewiseLinear.ramp_hold(T_PUSH_S))
    return FEProblem(mesh, D, DENSITY, ConstraintSchedule.always(fixed_floor(mesh), push))


def marker_positions(rng) -> np.ndarray:
    """(5, 2) mm true initial marker positions, object frame."""
    return np.array(ROW_MM) + rng.uniform(-0.5, 0.5, size=(len(ROW_MM), 2))


def simulate_truth(pos_mm: np.ndarray):
    """((n_frames - 1, 5, 2) mm marker displacements (object axes) at FRAMES_S[1:], (n,) N the
    force the cylinder presses with at FORCE_TIMES_S), from one RK4 run at every time of both."""
    prob = truth_problem()
    mats = material_batch("three_element", **{k: np.array([v]) for k, v in TRUTH.items()})
    P = interpolation_matrix(prob.mesh, pos_mm * 1e-3)
    t = np.union1d(FRAMES_S[1:], FORCE_TIMES_S)
    res = simulate(prob, mats, t, form="quasi_static", observe=P, dt=DT_S, reactions=("push",))
    assert res.status[0] == "ok", res.reason[0]
    disp = res.u[np.searchsorted(t, FRAMES_S[1:]), :, 0].reshape(FRAMES_S.size - 1, -1, 2) * 1e3
    force = -res.reaction[np.searchsorted(t, FORCE_TIMES_S), 0, 0]      # pressing down: a negative reaction
    return disp, force


def simulate_markers(pos_mm: np.ndarray) -> np.ndarray:
    """(n_frames - 1, 5, 2) mm marker displacements (object axes) at FRAMES_S[1:]."""
    return simulate_truth(pos_mm)[0]


def make_csvs() -> tuple:
    """(marker CSV, force CSV) texts."""
    rng = np.random.default_rng(SEED)
    pos = marker_positions(rng)
    disp, force = simulate_truth(pos)
    image = lambda xy: np.stack([xy[..., 0], H_MM - xy[..., 1]], axis=-1)
    read = lambda v: np.round(np.asarray(v) / READING_STEP_MM) * READING_STEP_MM
    cur = np.concatenate([read(image(pos))[None], read(image(pos[None] + disp))])   # (n_frames, 5, 2)
    buf = io.StringIO()
    buf.write("# Synthetic data of the indent_hold scene (made by tests/data/indent_hold/make_data.py, seed "
              f"{SEED}; do not edit by hand).\n"
              "# Image frame: origin at the block's top-left corner, x to the right, y pointing DOWN\n"
              "# (y = 20 mm at the plate). Readings in mm, rounded to 0.1 mm.\n"
              "trial,marker,t_s,x_mm,y_mm,frame_name\n")
    for k, t in enumerate(FRAMES_S):
        for m in range(len(ROW_MM)):
            x, y = (0.0 if v == 0 else v for v in cur[k, m])         # no "-0.0"
            buf.write(f"1,{m + 1},{t:g},{x:.1f},{y:.1f},{'initial' if k == 0 else f'frame_{k:02d}'}\n")
    fb = io.StringIO()
    fb.write("# Synthetic load-cell record of the indent_hold_force scene (made by tests/data/indent_hold/"
             f"make_data.py, seed {SEED}; do not edit by hand).\n"
             "# The force the cylinder presses into the block with (N, the whole 50 mm depth), read every "
             f"{FORCE_STEP_S:g} s,\n# rounded to {FORCE_READING_STEP_N:g} N.\n"
             "trial,load,t_s,force_N\n")
    for t, F in zip(FORCE_TIMES_S, np.round(force / FORCE_READING_STEP_N) * FORCE_READING_STEP_N):
        fb.write(f"1,indenter,{t:g},{F:.2f}\n")
    return buf.getvalue(), fb.getvalue()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--check", action="store_true", help="only check the CSV is up to date")
    args = ap.parse_args(argv)
    texts = make_csvs()
    bad = 0
    for path, text in zip((OUT, FORCES_OUT), texts):
        if args.check:
            same = path.is_file() and path.read_text() == text
            print(f"{path.name} is up to date" if same else f"{path.name} differs")
            bad += not same
        else:
            path.write_text(text)
            print(f"wrote {path} ({text.count(chr(10))} lines)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
