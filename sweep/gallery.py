"""Every figure the commands write, drawn from small fast sweeps: the gallery page
``docs/gallery.md`` and the figures ``tests/test_figures.py`` inspects are the same ones.

    python -m sweep.gallery docs/gallery

runs the sweeps below (about two minutes on two cores), draws each command's figures through
the command's own function (``run``: :func:`sweep.plots.plot_best_fits`; ``verdict``; ``analyze``;
``demo``), writes them small (90 dpi) under the folder and the page beside it
(``docs/gallery.md`` for ``docs/gallery``).

The cases, each a scene the figures must serve:

* ``ultrasonic``: the paper's scene, two trials, two states (the default sweep's figure);
* ``series``: a lab's 10 s creep video (20 frames, two trials, six markers; tests/data);
* ``forces``: a cylinder pushed over 1 s and held, markers every second and a load cell
  (frames start at 1 s: the push must still be drawn from t = 0);
* ``predict``: one grid point on a scene whose frames have no readings (the README's
  "predict what the experiment will show").
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENT = ROOT / "tests" / "data" / "my_experiment"

#: the ultrasonic scene on a 12 x 5 mesh: 144 points, six swept parameters (analyze's input space)
ULTRASONIC = {"name": "figures", "scene": "ultrasonic", "model": "three_element", "top_k": 2,
              "grid": {"E": {"log": [6e3, 2e4], "n": 3}, "nu": [0.3, 0.45], "C_ela": {"log": [1e4, 1e5], "n": 2},
                       "C_vis": {"log": [1e5, 1e6], "n": 2}, "offset_mm": [-2.0, 0.0, 2.0],
                       "marker_height_mm": [10.0, 14.0]},
              "hypotheses": {"nx": 12, "ny": 5}, "refine": {"starts": 1, "maxfev": 30}}
#: a time series: the lab example's 10 s creep video (20 frames, two trials, six markers)
SERIES = {"name": "figures, time series", "scene": str(EXPERIMENT / "my_experiment.toml"),
          "model": "three_element", "top_k": 2,
          "grid": {"E": {"log": [8e3, 1.6e4], "n": 2}, "nu": [0.35], "C_ela": [2e4],
                   "C_vis": {"log": [2e5, 8e5], "n": 2}, "offset_mm": [-1.0, 0.0, 1.0]},
          "hypotheses": {"nx": 12, "ny": 5}, "refine": {"starts": 1, "maxfev": 20}}
#: markers and a load cell: the indenter pushed over 0-1 s, frames from 1 s (exact path: one solve per nu)
FORCES = {"name": "figures, forces", "scene": "indent_hold_force", "model": "three_element", "top_k": 2,
          "grid": {"E": {"log": [1e4, 2e4], "n": 2}, "nu": [0.35, 0.42], "C_ela": {"log": [1e4, 1e5], "n": 2},
                   "C_vis": {"log": [1e5, 1e6], "n": 2}},
          "hypotheses": {"nx": 12, "ny": 5}, "refine": {"starts": 1, "maxfev": 20}}
#: a prediction: one grid point, the experiment's frames without readings (one reading kept: a
#: marker file with none after t = 0 is refused)
PREDICT = {"name": "figures, prediction", "model": "three_element", "trials": [1],
           "grid": {"E": 12e3, "nu": 0.35, "C_ela": 2e4, "C_vis": 4e5},
           "hypotheses": {"nx": 12, "ny": 5}, "refine": {"starts": 0}}

#: what the page says of each figure: (file under the work folder, command, what it shows)
FIGURES = (
    ("ultrasonic.png", "run", "the best fits of the ultrasonic scene: measured and fitted marker "
                              "displacements of each trial and state"),
    ("ultrasonic_verdict/markers.png", "verdict", "marker by marker: measured against simulated, "
                                                  "the markers not reproduced highlighted"),
    ("ultrasonic_analysis/sobol.png", "analyze", "Sobol indices of each output"),
    ("ultrasonic_analysis/morris.png", "analyze", "Morris screening of each output"),
    ("ultrasonic_analysis/profiles.png", "analyze", "grid profile likelihoods over parameter pairs"),
    ("demo/deformed_meshes.png", "demo", "the paper's Figs. 1-2: deformed meshes of the three models"),
    ("demo/pushed_point.png", "demo", "the paper's Fig. 3: the pushed point against time"),
    ("series.png", "run", "a time series: the last frame's map and each marker's path from t = 0"),
    ("series_verdict/markers.png", "verdict", "a time series marker by marker (six of its frames)"),
    ("forces.png", "run", "markers and a load cell: the push from t = 0 and the force record"),
    ("forces_verdict/markers.png", "verdict", "markers of the pushed and held block"),
    ("forces_verdict/forces.png", "verdict", "the force record against the fit, and its residual"),
    ("predict.png", "run", "a prediction: one grid point, no readings"),
)


def predict_scene(folder) -> Path:
    """The lab example's scene with its readings removed (frame times and initial positions
    kept, one reading of marker 1 at the first frame): a scene file to predict with."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(EXPERIMENT / "my_experiment.toml", folder / "my_experiment.toml")
    rows, kept = [], False
    for line in (EXPERIMENT / "markers.csv").read_text().splitlines():
        cells = line.split(",")
        if line.startswith("#") or cells[0] == "trial" or cells[2] == "0":
            rows.append(line)
        elif not kept and cells[:2] == ["1", "1"]:
            rows.append(line)           # one reading: the check refuses a file with none after t = 0
            kept = True
        else:
            rows.append(",".join(cells[:3] + ["", ""] + cells[5:]))
    (folder / "markers.csv").write_text("\n".join(rows) + "\n")
    return folder / "my_experiment.toml"


def run_cases(work) -> Path:
    """The four small sweeps into ``work`` (kept: a second call reuses what is there)."""
    from sweep.engine.runner import run_sweep
    from sweep.engine.spec import validate_spec

    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    specs = {"ultrasonic": ULTRASONIC, "series": SERIES, "forces": FORCES,
             "predict": dict(PREDICT, scene=str(predict_scene(work / "predict_scene")))}
    for name, spec in specs.items():
        if not (work / f"{name}.h5").exists():
            run_sweep(validate_spec(spec), work / f"{name}.h5", jobs=1, quiet=True)
    return work


def draw_all(work) -> tuple:
    """Run the cases (:func:`run_cases`) and every command's figures on them, as the commands
    do: ({png path relative to ``work``: Figure}, the ultrasonic verdict's report dict)."""
    from sweep.analyses.demo import run_demo
    from sweep.analyses.sensitivity import analyze
    from sweep.analyses.verdict import verdict
    from sweep.plots import plot_best_fits, record_figures

    work = run_cases(work)
    with record_figures() as figs:
        plot_best_fits(work / "ultrasonic.h5", work / "ultrasonic.png")
        rep = verdict(work / "ultrasonic.h5", work / "ultrasonic_verdict")
        # the offset analysed too: all six swept parameters
        analyze(work / "ultrasonic.h5", work / "ultrasonic_analysis", n_base=16, n_trajectories=4,
                target="joint_same_offset")
        run_demo(work / "demo", n_frames=31)
        for name in ("series", "forces"):
            plot_best_fits(work / f"{name}.h5", work / f"{name}.png")
            verdict(work / f"{name}.h5", work / f"{name}_verdict")
        plot_best_fits(work / "predict.h5", work / "predict.png")
    figs = {Path(p).relative_to(work).as_posix(): f for p, f in figs.items()}
    for f in figs.values():
        f.canvas.draw()                  # the layout as saved: positions and extents final
    return figs, rep


def write_gallery(folder, work=None, dpi=90) -> Path:
    """Draw every figure (:func:`draw_all`) and write them under ``folder`` at ``dpi`` with the
    page ``folder``.md beside it; returns the page's path."""
    from sweep.plots import save_figure

    folder = Path(folder)
    tmp = None
    if work is None:
        tmp = tempfile.TemporaryDirectory(prefix="gallery-")
        work = tmp.name
    try:
        figs, _ = draw_all(work)
        missing = sorted(set(figs) - {f for f, _, _ in FIGURES})
        if missing:
            raise RuntimeError(f"figures the page does not describe: {missing} (add them to FIGURES)")
        folder.mkdir(parents=True, exist_ok=True)
        for old in folder.glob("*.png"):
            old.unlink()
        page = ["# Gallery: every figure the commands write", "",
                "Drawn from small, fast sweeps (coarse meshes, a few grid points each) by the commands' own "
                "functions; the figures of a real sweep look the same with more detail. Regenerate this page "
                "and its images with", "", f"    python -m sweep.gallery {folder.as_posix()}", "",
                "(`sweep/gallery.py`: the cases and what each shows; `tests/test_figures.py` checks the same "
                "figures).", ""]
        for rel, command, what in FIGURES:
            if rel not in figs:
                continue
            name = rel.replace("/", "_")
            save_figure(figs[rel], folder / name, dpi=dpi, bbox_inches="tight")
            page += [f"## `{command}`: {rel.split('/')[-1]} ({rel.split('/')[0].split('.')[0]})", "",
                     f"{what[:1].upper()}{what[1:]}.", "", f"![{what}]({folder.name}/{name})", ""]
        out = folder.with_suffix(".md")
        out.write_text("\n".join(page))
        return out
    finally:
        if tmp is not None:
            tmp.cleanup()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m sweep.gallery", description=__doc__.splitlines()[0])
    p.add_argument("folder", nargs="?", default="docs/gallery", help="where the PNGs go (the page beside it)")
    p.add_argument("--work", help="keep the sweeps' result files here (reused by a second run)")
    p.add_argument("--dpi", type=int, default=90)
    args = p.parse_args(argv)
    print(f"wrote {write_gallery(args.folder, args.work, args.dpi)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
