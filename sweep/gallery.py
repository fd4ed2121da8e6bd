"""Every figure the commands write, drawn from small fast sweeps: the gallery page
``docs/gallery.md`` and the figures ``tests/test_figures.py`` inspects are the same ones.

    python -m sweep.gallery docs/gallery

runs the sweeps below (about two minutes on two cores), draws each command's figures through
the command's own function (``run``: :func:`sweep.plots.plot_best_fits`; ``verdict``; ``analyze``;
``demo``), writes them small (90 dpi) under the folder and the page beside it
(``docs/gallery.md`` for ``docs/gallery``).

    python -m sweep.gallery docs/gallery --all

adds the analysis commands (:data:`ANALYSES`: ``study``, ``hypotheses``, ``identifiability``,
``timeseries``, ``models``, ``reduction``), each run in its quickest form through its own
function into a temporary work folder, timed, and shown under a heading of its own (about
three to five minutes more on two cores).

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
import os
import shutil
import sys
import tempfile
import time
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


#: the analysis commands (``--all``), each in its quickest form: (command, the command lines the
#: gallery's runs stand for (markdown), one sentence on what its figures show, ((file under the
#: work folder, what it shows), ...))
ANALYSES = (
    ("study", "`python run_sweep.py study --quick`",
     "how fast and how accurate the engine's methods are on the ultrasonic scene, where RK4 turns unstable "
     "and where linear triangles lock",
     (("study/speed_accuracy.png", "marker error against time per sweep point: meshes, RK4 steps, scipy's "
                                   "BDF and Radau, the dynamic form and the engine's own operating point"),
      ("study/stability.png", "the measured critical RK4 step against the engine's prediction (the full "
                              "study's part: `--quick` skips it; the gallery runs it, about 4 s)"),
      ("study/locking.png", "the marker error of linear triangles against a P2 reference as nu -> 0.5"))),
    ("hypotheses", "`python run_sweep.py hypotheses --quick` (error_vs_offset.png) and, for a spec of any "
                   "scene, `python run_sweep.py hypotheses my_study.toml --quick` (hypotheses.png; here the "
                   "lab example with its floor a hypothesis)",
     "which load model, floor and load position explain Table I best; for a spec, which combination of "
     "its scene's categorical hypotheses",
     (("hypotheses/error_vs_offset.png", "the best grid error against the load offset per load hypothesis, "
                                         "and the preferred load's profile likelihood of the offset"),
      ("hypotheses_spec/hypotheses.png", "a spec's hypotheses: AIC per combination, the best grid error "
                                         "against the offset, the best combination's offset profile"))),
    ("identifiability", "`python run_sweep.py identifiability --realizations 2`",
     "on synthetic data, why one image cannot separate E from the viscosities and a time series can",
     (("identifiability/curves.png", "three materials with the same displacement at 6 s, apart before and after"),
      ("identifiability/recovery.png", "E, C_ela and C_vis fitted back from noisy data, per measurement design"),
      ("identifiability/singular_values.png", "the Jacobian's singular values per design: the directions the "
                                              "data do not see"))),
    ("timeseries", "`python run_sweep.py timeseries --quick`",
     "what a creep video and a creep-and-recovery video buy over one snapshot, fitted through scene files",
     (("timeseries/timeseries.png", "design (c)'s readings and fit, and every design's fits and 95 % "
                                    "intervals of E, C_ela and C_vis"),)),
    ("models", "`python run_sweep.py models --quick`",
     "whether Table I needs a viscous model: elastic, Maxwell and three-element fitted to the same data",
     (("models/model_choice.png", "AIC against the best model per fit target, and the cross-validated RMS"),)),
    ("reduction", "`python run_sweep.py reduction --quick`",
     "what the 2D reductions of the 3D scenes cost in accuracy, and whether the MR bar's 3D lever "
     "reproduces its markers",
     (("reduction/speed_accuracy.png", "cost per point against marker error for 2D and 3D meshes, with each "
                                       "reduction's difference from 3D"),
      ("reduction/mr_3D_lever_verdict/markers.png", "verdict of the MR bar's 3D lever, marker by marker"),
      ("reduction/mr_2D_plane_strain_verdict/markers.png", "verdict of the MR bar in 2D plane strain, marker "
                                                           "by marker"))),
)

#: the lab example with its floor turned into a hypothesis, and a small spec of it (the spec form
#: of ``hypotheses``; tests/test_any_scene_analyses.py imports them)
LAB_FLOOR = '''
[hypotheses.floor]
default = "sliding"
choices = ["sliding", "fixed"]
doc = "the plate is wet (sliding) or the block stuck to it (fixed)"
'''
LAB_SPEC = '''name = "lab block: small study"
scene = "my_experiment.toml"
model = "three_element"
trials = [1, 2]
top_k = 3

[grid]
E = {log = [6e3, 2.4e4], n = 4}
nu = [0.3, 0.4]
C_ela = {log = [1e4, 4e4], n = 2}
C_vis = {log = [2e5, 8e5], n = 2}
offset_mm = {lin = [-1.0, 1.0], n = 5}

[hypotheses]
nx = 12
ny = 5

[refine]
starts = 1
maxfev = 60
'''


def lab_study(folder) -> Path:
    """The lab example's scene with its floor a hypothesis, and :data:`LAB_SPEC` beside it."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    text = (EXPERIMENT / "my_experiment.toml").read_text()
    line = next(ln for ln in text.splitlines() if ln.strip().startswith('kind = "sliding"'))
    (folder / "my_experiment.toml").write_text(text.replace(line, 'kind = {hypothesis = "floor"}') + LAB_FLOOR)
    shutil.copy(EXPERIMENT / "markers.csv", folder / "markers.csv")
    (folder / "study.toml").write_text(LAB_SPEC)
    return folder / "study.toml"


def run_analyses(work) -> dict:
    """Each analysis command of :data:`ANALYSES` in its quickest form, through its own function,
    into ``work``/<command>: {command: seconds}. Run inside :func:`sweep.plots.record_figures`
    to collect the figures."""
    import contextlib
    import io
    import warnings

    from sweep.analyses.hypotheses import run_hypotheses
    from sweep.analyses.identifiability import run_identifiability
    from sweep.analyses.models import run_models
    from sweep.analyses.reduction import run_reduction
    from sweep.analyses.study import plot_stability, run_study, stability_study
    from sweep.analyses.timeseries import run_timeseries

    work = Path(work)

    def study():
        run_study(work / "study", quick=True)
        plot_stability(stability_study(), work / "study" / "stability.png")     # (the full study's part)

    def hypotheses():
        run_hypotheses(work / "hypotheses", jobs=1, quick=True)
        run_hypotheses(work / "hypotheses_spec", jobs=1, quick=True, spec_path=lab_study(work / "lab"))

    runs = {"study": study, "hypotheses": hypotheses,
            "identifiability": lambda: run_identifiability(work / "identifiability", realizations=2, quiet=True),
            "timeseries": lambda: run_timeseries(work / "timeseries", quick=True, jobs=1, quiet=True),
            "models": lambda: run_models(work / "models", jobs=1, quick=True),
            "reduction": lambda: run_reduction(work / "reduction", jobs=1, quick=True)}
    seconds = {}
    for command, *_ in ANALYSES:
        t0 = time.perf_counter()
        print(f"  {command} ...", flush=True)
        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
            warnings.simplefilter("ignore")         # (their progress lines and numerical warnings)
            runs[command]()
        seconds[command] = time.perf_counter() - t0
    return seconds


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


def draw_all(work, analyses=False, seconds=None) -> tuple:
    """Run the cases (:func:`run_cases`) and every command's figures on them, as the commands
    do: ({png path relative to ``work``: Figure}, the ultrasonic verdict's report dict).
    ``analyses``: the analysis commands too (:func:`run_analyses`); ``seconds``: a dict filled
    with {what: seconds it took}."""
    from sweep.analyses.demo import run_demo
    from sweep.analyses.sensitivity import analyze
    from sweep.analyses.verdict import verdict
    from sweep.plots import plot_best_fits, record_figures

    t0 = time.perf_counter()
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
        took = {"run, verdict, analyze, demo": time.perf_counter() - t0}
        if analyses:
            took.update(run_analyses(work))
    if seconds is not None:
        seconds.update(took)
    figs = {Path(p).relative_to(work).as_posix(): f for p, f in figs.items()}
    for f in figs.values():
        f.canvas.draw()                  # the layout as saved: positions and extents final
    return figs, rep


def _minutes(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 90 else f"{seconds / 60:.1f} min"


def write_gallery(folder, work=None, dpi=90, analyses=False) -> Path:
    """Draw every figure (:func:`draw_all`; ``analyses``: the analysis commands' too) and write
    them under ``folder`` at ``dpi`` with the page ``folder``.md beside it; returns the page's path."""
    from sweep.plots import save_figure

    folder = Path(folder)
    tmp = None
    if work is None:
        tmp = tempfile.TemporaryDirectory(prefix="gallery-")
        work = tmp.name
    try:
        t0 = time.perf_counter()
        seconds: dict = {}
        figs, _ = draw_all(work, analyses=analyses, seconds=seconds)
        described = {f for f, _, _ in FIGURES} | ({f for *_, shown in ANALYSES for f, _ in shown} if analyses else set())
        missing = sorted(set(figs) - described)
        if missing:
            raise RuntimeError(f"figures the page does not describe: {missing} (add them to FIGURES or ANALYSES)")
        folder.mkdir(parents=True, exist_ok=True)
        for old in folder.glob("*.png"):
            old.unlink()
        again = f"python -m sweep.gallery {folder.as_posix()}" + (" --all" if analyses else "")
        page = ["# Gallery: every figure the commands write", "",
                "Drawn from small, fast sweeps (coarse meshes, a few grid points each) by the commands' own "
                "functions; the figures of a real sweep look the same with more detail. Regenerate this page "
                "and its images with", "", f"    {again}", "",
                "(`sweep/gallery.py`: the cases and what each shows; `tests/test_figures.py` checks the same "
                "figures)" + ("; without `--all`, only the figures of `run`, `verdict`, `analyze` and `demo`."
                              if analyses else "; `--all` adds the analysis commands' figures."), ""]

        def show(rel, what, heading):
            name = rel.replace("/", "_")
            save_figure(figs[rel], folder / name, dpi=dpi, bbox_inches="tight")
            alt = what.replace("`", "")
            return [heading, "", f"{what[:1].upper()}{what[1:]}.", "", f"![{alt}]({folder.name}/{name})", ""]

        for rel, command, what in FIGURES:
            if rel in figs:
                page += show(rel, what, f"## `{command}`: {rel.split('/')[-1]} ({rel.split('/')[0].split('.')[0]})")
        if analyses:
            page += ["# The analysis commands", ""]
            timing = len(page)           # the timing paragraph goes here, once every image is written
            for command, line, what, shown in ANALYSES:
                page += [f"## `{command}`", "", f"{what[:1].upper()}{what[1:]}. Written by {line} "
                         f"(here in {_minutes(seconds[command])}).", ""]
                for rel, fig_what in shown:
                    if rel not in figs:
                        raise RuntimeError(f"{command} wrote no {rel}")
                    page += show(rel, fig_what, f"### {rel.split('/')[-1]} ({'/'.join(rel.split('/')[:-1])})")
        if analyses:
            total = time.perf_counter() - t0
            page[timing:timing] = [
                "Each run in its quickest form through its own function, into the gallery's work folder (a "
                "temporary one unless `--work` names one; their reports are not shown here). `" + again + "` took "
                + _minutes(total) + f" on the machine that drew this page ({os.cpu_count()} CPU cores shared, one "
                "worker process), images included: " + "; ".join(f"{k} {_minutes(v)}" for k, v in seconds.items())
                + ". The quick forms' numbers are not the ones to quote; the figures look the same with more "
                "detail.", ""]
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
    p.add_argument("--all", action="store_true", dest="analyses",
                   help="also run the analysis commands (study, hypotheses, identifiability, timeseries, models, "
                        "reduction) in their quickest form and show their figures (three to five minutes more on two cores)")
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    out = write_gallery(args.folder, args.work, args.dpi, analyses=args.analyses)
    print(f"wrote {out} in {_minutes(time.perf_counter() - t0)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
