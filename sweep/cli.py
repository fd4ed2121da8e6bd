"""Command line of the sweep engine: ``rheosweep``, ``python -m sweep`` and ``python run_sweep.py``
are the same command.

    python run_sweep.py                      # the embedded default sweep (ultrasonic, three-element)
    python run_sweep.py run SPEC.toml        # a sweep from a spec file (TOML or JSON)
    python run_sweep.py scenes [FILE.toml]   # check and describe scene files (default: the shipped)
    python run_sweep.py design [SPEC]        # before a sweep: what the design identifies, what would
    python run_sweep.py demo                 # the paper's Figs. 1-3 (push, hold, release)
    python run_sweep.py table RESULTS.h5     # the best fits of a result file
    python run_sweep.py analyze RESULTS.h5   # Sobol/Morris sensitivity, local Jacobian -> report
    python run_sweep.py compare A.h5 B.h5 ...  # AIC/BIC of sweeps fitted to the same data
    python run_sweep.py hypotheses [SPEC]    # load/floor hypotheses compared -> results/hypotheses/
    python run_sweep.py identifiability      # snapshot vs time series on synthetic data
    python run_sweep.py timeseries           # the same through scene files: synthetic videos fitted
    python run_sweep.py models [SPEC]        # which material model the data need -> results/models/
    python run_sweep.py verdict RESULTS.h5   # marker by marker: reproduced, within resolution, or not
    python run_sweep.py check RESULTS.h5     # verify a result file's checksums (damage, truncation)

Common options of ``run``: --out FILE.h5, --jobs N, --resume, --backend {loky,dask}
--scheduler ADDRESS, --quiet, --silent, --no-refine, --no-design-check. Exit codes: 0 done, 2 bad input
(nothing written), 1 (``design --plan``) no planned design identifies the named parameters,
3 no point could be computed (the reasons are printed), 4 (``check``)
a damaged result file, 5 (``run``) the result file is complete and intact but its figure
could not be written (a full disk), 130 interrupted (resumable).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from sweep import __version__


def _home() -> Path:
    """Where default outputs go: the checkout's ``results/`` when the package runs from a
    checkout (an editable install, or ``python run_sweep.py``), else ``./results``."""
    root = Path(__file__).resolve().parents[1]
    return root if (root / "run_sweep.py").is_file() else Path.cwd()


ROOT = _home()


def program() -> str:
    """The command as the user typed it: ``python PATH/run_sweep.py``, ``python -m sweep`` or
    ``rheosweep`` (for the commands a message suggests)."""
    first = Path(sys.argv[0]).name if sys.argv else ""
    if first == "run_sweep.py":
        return f"python {sys.argv[0]}"
    if first == "__main__.py":
        return "python -m sweep"
    return "rheosweep"


def again() -> str:
    """The command line that was run, as the user would type it again (for resume hints)."""
    return f"{program()} {' '.join(sys.argv[1:])}".rstrip()


def beside(spec_path, name: str) -> Path:
    """Where a command's output for the spec file ``spec_path`` goes without ``--out``: ``name``
    beside the spec (a lab's results belong with its experiment, not in this tool's checkout),
    or in the current directory where the spec's folder cannot be written."""
    folder = Path(spec_path).resolve().parent
    if any(folder.is_relative_to(ROOT / d) for d in SHIPPED) and (ROOT / "run_sweep.py").is_file():
        return ROOT / "results" / name          # this checkout's own specs: its tracked folders stay clean
    if os.access(folder, os.W_OK):
        return folder / name
    # said (once), so that a resume is run from here too (the file is looked for in the same place)
    if (folder, name) not in _NOTED:
        _NOTED.add((folder, name))
        print(f"note: {folder} is read-only: {name} goes to the current directory, {Path.cwd()}", file=sys.stderr)
    return Path.cwd() / name


_NOTED: set = set()
#: the checkout's folders of shipped specs and test data, whose outputs go to its results/
SHIPPED = ("specs", "tests", "sweep")


def default_result(spec_path) -> Path:
    """``run``'s result file without ``--out``: ``SPEC.h5`` beside the spec file; the embedded
    default sweep's is ``results/default_sweep.h5`` in this checkout (the main job's)."""
    if spec_path is None:
        return ROOT / "results" / "default_sweep.h5"
    return beside(spec_path, Path(spec_path).stem + ".h5")


def warn(text: str) -> None:
    """One ``warning:`` line on standard error; on a terminal wrapped to the summary's width
    (a log keeps it on one line, for grep)."""
    line = f"warning: {text}"
    print(_wrapped(line) if sys.stderr.isatty() else line, file=sys.stderr)


def _wrapped(text: str) -> str:
    """One of ``run``'s set-up lines wrapped to the summary's width, continuation lines indented."""
    import textwrap

    from sweep.engine.fitting import SUMMARY_WIDTH

    return textwrap.fill(text, width=SUMMARY_WIDTH, subsequent_indent="      ", break_on_hyphens=False)


def _spec_from(args, out=None):
    """The run's planned spec and its default result path: read (milliseconds), then the plan
    ``out`` stored for the same input (a resume), else planned (seconds of mesh and step checks)."""
    from sweep.engine.spec import DEFAULT_SPEC, plan, read_spec, read_spec_file, stored_plan

    default_out = default_result(args.spec)
    inp = read_spec(DEFAULT_SPEC) if args.spec is None else read_spec_file(args.spec)
    spec = stored_plan(out or default_out, inp)
    quiet = getattr(args, "quiet", False) or getattr(args, "silent", False)
    return (spec if spec is not None else plan(inp, jobs=args.jobs, quiet=quiet)), default_out


def _design_line(spec, quiet, spec_path=None) -> None:
    """The design check at the start of a run (sweep.engine.design.check_spec, the centre and
    8 corners on the coarsest mesh): a warning where the design identifies fewer parameters
    than the grid varies, one line saying so where it identifies them all."""
    from sweep.engine import design

    try:
        d = design.check_spec(spec, max_corners=8)
    except Exception as exc:       # noqa: BLE001 - a check that cannot run must not stop the sweep
        print(f"warning: design check not made: {str(exc).splitlines()[0][:300]}", file=sys.stderr)
        return
    command = "run_sweep.py design" + (f" {spec_path}" if spec_path else "")
    w = design.warning(d, command)
    if w is not None:
        warn(w)
    elif not quiet and not d.centre.reason:
        print(f"design: identifies all {len(d.names)} parameters the grid varies (expected 95 % intervals at the "
              f"grid's centre: {design.centre_words(d)}; {d.seconds:.1f} s, `{command}` for more)")
    elif not quiet:
        print(f"design: not checked: {d.centre.reason}")


def cmd_design(args) -> int:
    """What a design identifies before any sweep (sweep.engine.design); with --plan, the frame
    times and lift time that identify the named parameters best, and the marker file to fill."""
    import numpy as np

    from sweep.engine import design
    from sweep.engine.spec import DEFAULT_SPEC, SpecError, read_spec, read_spec_file

    try:
        inp = read_spec(DEFAULT_SPEC) if args.spec is None else read_spec_file(args.spec)
        spec = design.design_spec(inp)
    except (SpecError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.corners < 0:
        print("error: --corners must be >= 0", file=sys.stderr)
        return 2
    d = design.check(spec, max_corners=args.corners)
    d.suggestions = design.suggest(inp, spec, d)
    print("\n".join(design.report_lines(d)))
    if not args.plan:
        return 0
    names = [n.strip() for n in args.params.split(",")] if args.params else None
    try:
        cands = design.plan_design(inp, spec, d, names, args.frames, args.until, args.lift)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print("\n".join(design.plan_lines(cands, names or list(d.names))))
    best = cands[0] if cands and np.isfinite(cands[0].score) else None
    if best is None:
        print("no planned design identifies " + ", ".join(names or d.names) + "; nothing written")
        return 1
    stem = "default" if args.spec is None else Path(args.spec).stem
    out = Path(args.out) if args.out else (beside(args.spec, f"{stem}_planned_markers.csv") if args.spec else
                                           Path.cwd() / f"{stem}_planned_markers.csv")
    try:
        out.write_text(design.marker_template(spec.scene, best.times))
    except OSError as exc:
        print(f"error: cannot write {out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(f"wrote {out}: the marker file to fill in (initial positions, empty readings at the planned times)"
          + (f"; lift the load at {best.lift_s:.3g} s (lift_s in the scene file)" if best.lift_s is not None else ""))
    return 0


def cmd_run(args) -> int:
    import signal

    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:       # until the runner takes over
        signal.signal(signal.SIGINT, _run_set_up_handler)
    try:
        return _cmd_run(args)
    finally:
        if signal.getsignal(signal.SIGINT) is _run_set_up_handler:
            signal.signal(signal.SIGINT, _SetUpInterrupt.handler)


def _cmd_run(args) -> int:
    import signal

    from sweep.engine.fitting import run_summary
    from sweep.engine.runner import run_sweep
    from sweep.engine.spec import SpecError
    from sweep.engine.storage import ResultFileError
    from sweep.engine.filelock import busy_message, holder

    # a file another run is writing is refused before the spec's checks (seconds of mesh and
    # step checks): the runner takes the lock itself, this only answers sooner
    early = Path(args.out) if args.out else default_result(args.spec)
    busy = holder(early)
    if busy:
        print(f"error: {busy_message(early, busy)}", file=sys.stderr)
        return 2
    if args.jobs < 1:
        print("error: --jobs must be >= 1", file=sys.stderr)
        return 2
    try:
        spec, default_out = _spec_from(args, Path(args.out) if args.out else None)
    except SpecError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else default_out
    args.quiet = args.quiet or args.silent
    if not args.quiet:
        print(f"sweep {spec['name']!r}: {spec.n_points()} points, model {spec['model']}, "
              f"scene {spec['scene']}, {args.jobs} job(s), backend {args.backend} -> {out}")
        # each choice with its reason, wrapped to the summary's width (a reason is a paragraph)
        for head, key in (("form", "form_reason"), ("strain", "kinematics_reason"), ("time", "integration_reason"), ("mesh", "mesh_reason"),
                          ("forces", None), ("weight", "gravity_reason"), ("grid mesh", "grid_mesh_reason"),
                          ("step", "dt_reason")):
            text = (spec.data.get("force_mesh_error") or {}).get("reason") if key is None else spec.data.get(key)
            if text and (key != "grid_mesh_reason" or spec.data.get("grid_level")):
                print(_wrapped(f"{head}: {text}"))
        if spec.chunks is not None and spec.chunks.jobs is not None:    # planned now (a resume keeps the file's)
            print(_wrapped(f"chunks: {spec.chunks.reason}"))
    for w in spec["warnings"]:
        warn(w)
    if not args.no_design_check:
        _design_line(spec, args.quiet, args.spec)
    try:
        check_set_up()
        if signal.getsignal(signal.SIGINT) is _run_set_up_handler:    # the runner installs its own
            signal.signal(signal.SIGINT, _SetUpInterrupt.handler)
        summary = run_sweep(spec, out, jobs=args.jobs, backend=args.backend, scheduler=args.scheduler,
                            resume="require" if args.resume else "auto", quiet=args.quiet,
                            argv=sys.argv, refine=not args.no_refine)
    except ResultFileError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        import signal

        signal.signal(signal.SIGINT, signal.SIG_IGN)     # stopping: a further Ctrl-C changes nothing
        saved = (f"finished chunks are saved in {out}" if out.exists() else
                 f"stopped before {out} was created; nothing was computed")
        print(f"\ninterrupted: {saved}.\n"
              f"resume with: {again()}   (the same command continues where it stopped)",
              file=sys.stderr)
        return 130
    if summary.get("already_complete"):
        missing = summary["n_ok"] > 0 and not out.with_suffix(".png").exists()
        if missing:          # a figure a full disk kept from being written (exit 5): drawn now
            png = _figures(spec, out)
            if png is None:
                return 5
        if not args.silent:
            print(f"{out} is already complete ({summary['n_ok']} ok points); "
                  + (f"drew its missing figure {png}. " if missing else "nothing to do. ")
                  + f"Its best fits: python run_sweep.py table {out}")
        return 0
    if summary["n_ok"] == 0:
        from sweep.engine.storage import reason_counts

        print(f"error: no point of the sweep could be computed ({summary['n_unstable']} unstable, "
              f"{summary['n_rejected']} rejected); the most common reasons:", file=sys.stderr)
        for reason, n in reason_counts(out)[:3]:
            print(f"  {n} x {reason}", file=sys.stderr)
        print("change the grid (materials, hypotheses), the form or max_steps and rerun with another --out",
              file=sys.stderr)
        return 3
    if not args.quiet:
        print(f"\n{summary['n_ok']} ok, {summary['n_unstable']} unstable, {summary['n_rejected']} rejected; "
              f"grid {summary['grid_seconds']:.1f} s"
              + (f", budget mesh {summary['budget_mesh_seconds']:.1f} s" if spec.data.get("grid_level") else "")
              + f", JIT warm-up {summary['jit_seconds']:.1f} s"
              + (" (resumed)" if summary["resumed"] else ""))
        if spec.n_points() > 1:
            print(run_summary(out), flush=True)
    if spec.n_points() == 1:       # a prediction: the positions to expect, as a marker file
        csv = _prediction(out, args.silent)
        if csv is None:
            return 5
    # the figure last: the result file is sealed and its fits printed before matplotlib (1.5 s) starts
    png = _figures(spec, out)
    if png is None:
        return 5
    if not args.silent:
        print(f"\nwrote {out} and {png}")
        if not args.quiet and spec.n_points() > 1:
            cmd = program()
            print(f"next: {cmd} table {out}   (every fit: grid and refined rows, method errors, refinement, "
                  "per-frame errors)")
            if spec["refine"]["starts"] > 0 and not args.no_refine:     # both read the refined fits
                print(f"      {cmd} verdict {out}   (marker by marker: reproduced or not)\n"
                      f"      {cmd} analyze {out}   (what the data identify)")
    return 0


#: a prediction prints at most this many marker rows (all are in its CSV)
PREDICTION_ROWS = 24


def _prediction(out: Path, silent: bool):
    """A one-point sweep's predicted marker positions: printed (the first rows) and written
    beside the result as ``<stem>_predicted_markers.csv`` in the marker format; its path, or
    None after saying in one line that it could not be written."""
    from sweep.engine.export import predicted_markers

    text = predicted_markers(out)
    csv = out.with_name(out.stem + "_predicted_markers.csv")
    try:
        csv.write_text(text)
    except OSError as exc:
        print(f"error: {out} is complete, but {csv} could not be written ({exc.strerror or exc})", file=sys.stderr)
        return None
    if not silent:
        rows = text.splitlines()
        print("\npredicted marker positions (image frame, mm; t = 0: the initial positions):")
        print("\n".join("  " + r for r in rows[:PREDICTION_ROWS + 1]))
        if len(rows) > PREDICTION_ROWS + 1:
            print(f"  ... {len(rows) - PREDICTION_ROWS - 1} more rows in {csv}")
        print(f"wrote {csv} (the marker file's format: what the experiment should show; "
              f"the misfit to the file's readings: {program()} table {out})")
    return csv


def _figures(spec, out: Path):
    """Draw a finished result's figure (and a 3D best fit's .vtu); what was written, or None after
    saying in one line that they could not be (a full disk: the result file stands)."""
    from sweep.plots import plot_best_fits

    try:
        png = plot_best_fits(out, out.with_suffix(".png"))
        if spec.scene.dim == 3:       # the best fit's deformed mesh, for ParaView
            from sweep.engine.export import write_best_fit

            png = f"{png}, {write_best_fit(out, out.with_name(out.stem + '_best_fit.vtu'))}"
    except OSError as exc:        # a full disk after the result was sealed: the result stands
        print(f"error: {out} is complete and intact, but its figure could not be written "
              f"({exc.strerror or exc}); free some space and rerun the same command to draw it (its best "
              f"fits: python run_sweep.py table {out})", file=sys.stderr)
        return None
    return png


def cmd_scenes(args) -> int:
    from sweep.engine.model import SceneModel
    from sweep.engine.scene_check import SceneCheckError, check_scene_file
    from sweep.scenes import SceneError, describe_scenes, load_scene_file, shipped_scenes

    warnings = []
    try:
        for path in args.files or shipped_scenes().values():
            sdef = load_scene_file(path)
            try:         # what a sweep of it would refuse, with the same message
                warnings += [f"scene {sdef.name!r}: {w}" for w in check_scene_file(SceneModel(sdef))]
            except SceneCheckError as exc:
                raise SceneError(f"scene {sdef.name!r}: {exc}") from None
        print(describe_scenes(args.files))
    except SceneError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for w in warnings:
        warn(w)
    return 0


def cmd_demo(args) -> int:
    from sweep.analyses.demo import run_demo

    summary = run_demo(args.out or ROOT / "results" / "demo")
    print(f"the paper's Figs. 1-3: push a top node {summary['scene']['push_depth']:g} deep, hold, release "
          f"({summary['n_frames']} frames); pushed node's displacement / push depth:")
    for model, m in summary["models"].items():
        print(f"  {model:<14} at release {m['u_push_at_release'] / -summary['scene']['push_depth']:6.3f}, at the end "
              f"{m['final_over_depth']:6.3f}  (RK4 dt {m['dt']:.3g} s, {m['n_steps']} steps, constraint drift "
              f"{m['constraint_drift']:.1e}, {m['wall_s']:.2f} s)")
    print("wrote " + ", ".join(list(summary["figures"].values()) + list(summary["time_series"].values()))
          + " (ParaView opens the .xdmf files)")
    return 0


def cmd_study(args) -> int:
    from sweep.analyses.study import run_study

    rep = run_study(args.out or ROOT / "results" / "study", quick=args.quick)
    conv, tconv = rep["convergence"], rep["time"]
    print(f"mesh convergence order (max marker error, time exact): union_jack "
          f"{conv['union_jack']['order']:.2f}, right {conv['right']['order']:.2f} (P1 expects 2)")
    for pat in ("union_jack", "right"):
        print(f"  {pat:<10} h (mm) " + "  ".join(f"{h:6.2f}" for h in conv[pat]["h_mm"])
              + "\n             err (mm) " + "  ".join(f"{e:6.3f}" for e in conv[pat]["max_error_mm"]))
    print(f"RK4 order in time (quasi-static): {tconv['order']:.2f} (expects 4); stability limit "
          f"{tconv['dt_limit']:.3g} s")
    for r in tconv["rk4"]:
        print(f"  dt = {r['fraction']:.4g} x limit: error {r['error_mm']:.2e} mm, "
              f"{1e3 * r['seconds_per_point']:.3f} ms/point")
    for r in rep["peers"]["rows"]:
        print(f"  solve_ivp {r['method']:<5} rtol {r['rtol']:.0e}: error {r['error_mm']:.2e} mm, "
              f"{1e3 * r['seconds_per_point']:.1f} ms/point, {r['nfev']} RHS calls")
    for r in rep["dynamic"]:
        print(f"  dynamic RK4 {r['mesh']}: limit {r['dt_limit']:.2e} s, {r['steps_to_6s']} steps to 6 s, "
              f"~{r['estimated_seconds']:.1f} s per point" + (f", error vs quasi-static "
              f"{r['error_vs_quasi_static_mm']:.3f} mm" if r.get("ran") else " (not run)"))
    for r in rep["stiffness"]:
        print(f"  agar C_ela = {r['C_ela']:.0e} Pa s: dynamic {r['dynamic_steps_to_6s']:.2e} steps, "
              f"quasi-static {r['quasi_static_steps_to_6s']:.0f} steps")
    for r in rep["stability"]:
        print(f"  stability {r['form']:<12} {json.dumps(r['variant']):<22} predicted {r['predicted_dt']:.3e} s, "
              f"measured {r['measured_dt']:.3e} s (ratio {r['measured_dt'] / r['predicted_dt']:.3f})")
    for r in rep["locking"]:
        print(f"  locking nu = {r['nu']}: P1 union_jack {r['union_jack_error_mm']:.3f} mm, "
              f"right {r['right_error_mm']:.3f} mm vs P2")
    print("model choice:", json.dumps(rep["choice"], indent=1))
    print("the engine's operating point for the default sweep (its mesh and step checks), at this point:")
    for r in rep["engine"]["rows"]:
        print(f"  {r['name']:<17} {r['level'][0]}x{r['level'][1]}, RK4 at {r['fraction']:g} x limit: error "
              f"{r['error_mm']:.2e} mm (mesh and step), {1e3 * r['seconds_per_point']:.2f} ms/point")
    return 0


def cmd_analyze(args) -> int:
    from sweep.analyses.sensitivity import AnalysisError, analyze

    try:
        rep = analyze(args.results, args.out, n_base=args.n_base, n_trajectories=args.trajectories,
                      target=args.target, quiet=False)
    except AnalysisError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    names = rep["parameters"]
    print(f"sensitivity of {args.results} around the best '{rep['target']}' fit "
          f"({rep['sobol']['n_runs']} Sobol + {rep['morris']['n_runs']} Morris runs)")
    flat = rep["sobol"].get("no_variance") or [False] * len(rep["outputs"])
    for j, o in enumerate(rep["outputs"]):
        st = rep["sobol"]["ST"][j]
        print(f"  {o:<34} ST: " + ("no variance (zero or constant over the sample)" if flat[j] else
                                   ", ".join(f"{n} {v:.2f}" for n, v in zip(names, st))))
    print("  singular values of the residual Jacobian (markers" + (" and forces" if any(
        "force of" in o for o in rep.get("outputs", ())) else "") + "): "
          + ", ".join(f"{v:.3g}" for v in rep["singular_values"]))
    if any("force of" in o for o in rep.get("outputs", ())):
        print("  (its local standard errors take every reading as independent; the fit intervals of `table` add "
              "the rounding model and the forces' mesh error, a systematic factor: trust those for precision)")
    print(f"wrote the report under {Path(args.out) if args.out else Path(args.results).with_name(Path(args.results).stem + '_analysis')}")
    return 0


def cmd_verdict(args) -> int:
    from sweep.analyses.verdict import VerdictError, verdict

    try:
        markers = [int(m) for m in args.markers.split(",")] if args.markers else None
    except ValueError:
        print(f"error: --markers {args.markers!r}: marker numbers separated by commas, e.g. 2,3,5",
              file=sys.stderr)
        return 2
    try:
        rep = verdict(args.results, args.out, target=args.target, markers=markers)
    except VerdictError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    counts = {c: int((rep["cls"] == c).sum()) for c in ("reproduced", "within resolution", "not reproduced")}
    print(f"{args.results}, target {rep['target']}: RMS {rep['rms']:.2f} mm; marker states "
          + ", ".join(f"{k} {v}" for k, v in counts.items()))
    for d in rep.get("forces") or ():
        print(f"  force of trial {d['trial']}, {d['load']}: residual RMS {d['rms']:.3g} N over {d['n']} readings, "
              f"{d['within']} within 2 sigma ({2 * d['sigma']:.3g} N)")
    print(f"wrote {rep['report']}")
    return 0


def cmd_compare(args) -> int:
    from sweep.analyses.compare import CompareError, compare, table

    try:
        print(table(compare(args.results, args.target)))
    except CompareError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def _ranked_study(run, folder, args) -> int:
    """Run a study of several sweeps (hypotheses, models) and print its ranking per target."""
    from sweep.engine.spec import SpecError
    from sweep.engine.storage import ResultFileError

    spec = getattr(args, "spec", None)
    # a spec's study goes beside the spec, named after it (the shipped one's under results/)
    out = args.out or (ROOT / "results" / folder if spec is None else beside(spec, f"{Path(spec).stem}_{folder}"))
    try:
        rep = run(out, jobs=args.jobs, quick=args.quick, spec_path=spec)
    except (ResultFileError, SpecError) as exc:      # a file left by another version of these sweeps; a bad spec
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for target, rows in rep["tables"].items():
        print(f"{target}: " + "; ".join(f"{r['label']} RMS {r['rms']:.3f} mm AIC {r['AIC']:.1f}" for r in rows))
    if "cv" in rep:
        print("cross-validation: " + "; ".join(f"{m} " + " / ".join(f"{v:.3f}" for v in c.values()) + " mm"
                                               for m, c in rep["cv"].items()))
    elif "cv_note" in rep:
        print(f"cross-validation: skipped ({rep['cv_note']})")
    print(f"wrote {rep['report']}")
    return 0


def cmd_hypotheses(args) -> int:
    from sweep.analyses.hypotheses import run_hypotheses

    return _ranked_study(run_hypotheses, "hypotheses", args)


def cmd_identifiability(args) -> int:
    from sweep.analyses.identifiability import run_identifiability

    if args.realizations < 2:
        print("error: --realizations must be >= 2 (a spread needs at least two fits)", file=sys.stderr)
        return 2
    rep = run_identifiability(args.out or ROOT / "results" / "identifiability", realizations=args.realizations,
                              seed=args.seed, quiet=args.quiet)
    for r in rep["results"]:
        print(f"{r['design'].name}: rank {r['rank']} of 6, singular values "
              + ", ".join(f"{v:.3g}" for v in r["s"]))
    print(f"wrote {rep['report']}")
    return 0


def cmd_timeseries(args) -> int:
    from sweep.analyses.timeseries import run_timeseries

    if args.jobs < 1:
        print("error: --jobs must be >= 1", file=sys.stderr)
        return 2
    rep = run_timeseries(args.out or ROOT / "results" / "timeseries", quick=args.quick, jobs=args.jobs)
    print(f"wrote {rep['report']} and {rep['figure']}")
    return 0


def cmd_models(args) -> int:
    from sweep.analyses.models import run_models

    if args.kinematics == "both":
        from functools import partial

        from sweep.analyses.kinematics import run_kinematics

        models = None if not args.models else [m.strip() for m in args.models.split(",")]
        try:
            return _ranked_study(partial(run_kinematics, models=models), "models", args)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    if args.models:
        print("error: --models selects models for --kinematics both only", file=sys.stderr)
        return 2
    return _ranked_study(run_models, "models", args)


def cmd_reduction(args) -> int:
    from sweep.analyses.reduction import run_reduction

    if args.jobs < 1:
        print("error: --jobs must be >= 1", file=sys.stderr)
        return 2
    rep = run_reduction(args.out or ROOT / "results" / ("reduction_quick" if args.quick else "reduction"),
                        jobs=args.jobs, quick=args.quick)
    us = rep["ultrasonic"]
    for lab, d in us["differences"].items():
        print(f"ultrasonic, 2D {lab}: largest marker difference from 3D {d['max_diff_mm']:.3f} mm"
              + (" (within 0.1 mm)" if d["within_budget"] else ""))
    print("no 2D reduction within 0.1 mm of 3D: the ultrasonic scene needs 3D" if not us["within"] else
          f"within 0.1 mm of 3D: {', '.join(us['within'])}")
    for lab, r in rep["mr"].items():
        print(f"MR {lab}: " + "; ".join(f"marker {m}: {'/'.join(r['markers'][m]['fit'])}"
                                        for m in (2, 3, 7, 8) if m in r["markers"]))
    print(f"wrote {rep['report']}")
    return 0


def cmd_table(args) -> int:
    from sweep.engine.fitting import fit_table
    from sweep.engine.storage import ResultFileError, open_finished

    try:
        open_finished(args.results, ResultFileError).close()
        print(fit_table(args.results))
    except ResultFileError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def cmd_check(args) -> int:
    from sweep.engine.storage import ResultFileError, check_file

    try:
        rep = check_file(args.results)
    except ResultFileError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    bad = rep["damaged"]
    name = repr(rep["spec_name"]) if rep["spec_name"] is not None else "(its name is unreadable)"
    print(f"{rep['path']}: sweep {name}, {rep['points']} points in {rep['n_chunks']} chunks; "
          f"{rep['n_chunks'] - rep['pending']} done, {rep['pending']} pending; "
          + ("finished" if rep["complete"] else "unfinished"))
    print(f"  chunk checksums: " + ("all match" if not bad else f"{len(bad)} damaged (chunks "
          + ", ".join(map(str, bad[:30])) + (" ..." if len(bad) > 30 else "") + ")"))
    flags = rep.get("flag_damaged") or []
    if flags or not rep.get("complete_flag_ok", True):
        print("  done and completion flags: DAMAGED (" + ", ".join(
            ([f"the done flag of chunks {', '.join(map(str, flags[:30]))}" + (" ..." if len(flags) > 30 else "")]
             if flags else []) + ([] if rep.get("complete_flag_ok", True) else ["the completion flag"])) + ")")
    print("  measured markers and attributes (spec, scene, provenance): " + ("match" if rep["markers_ok"]
                                                                              else "DAMAGED"))
    print("  best and refined fits: " + {True: "match", False: "DAMAGED", None: "not written yet"}[rep["final_ok"]])
    if not rep["markers_ok"]:
        print("the measured markers and attributes cannot be recomputed: move the file away and rerun its sweep",
              file=sys.stderr)
        return 4
    if bad or rep["final_ok"] is False:
        print("rerun the sweep's command (or add --resume): the damaged chunks and fits are recomputed",
              file=sys.stderr)
        return 4
    return 0


def _engine_warnings_as_lines() -> None:
    """The engine's warnings (:class:`sweep.engine.EngineWarning`) as one ``warning:`` line
    each on stderr, every time; other warnings as Python shows them."""
    import warnings

    from sweep.engine import EngineWarning

    if getattr(warnings.showwarning, "_engine_lines", False):
        return
    default = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, EngineWarning):
            warn(message)
        else:
            default(message, category, filename, lineno, file, line)

    show._engine_lines = True
    warnings.showwarning = show
    warnings.simplefilter("always", EngineWarning)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    _engine_warnings_as_lines()
    p = build_parser()
    if not argv or (argv[0].startswith("-") and argv[0] not in ("-h", "--help", "--version")):
        argv = ["run"] + argv          # `run_sweep.py [run options]`: the default sweep
    args = p.parse_args(argv)
    return {"run": cmd_run, "scenes": cmd_scenes, "demo": cmd_demo, "table": cmd_table,
            "study": cmd_study, "analyze": cmd_analyze, "compare": cmd_compare,
            "hypotheses": cmd_hypotheses, "identifiability": cmd_identifiability,
            "verdict": cmd_verdict, "timeseries": cmd_timeseries, "models": cmd_models,
            "check": cmd_check, "reduction": cmd_reduction, "design": cmd_design}[args.cmd](args)


def build_parser() -> argparse.ArgumentParser:
    """The command line's parser (every command and option; docs' examples are parsed by it)."""
    first = Path(sys.argv[0]).name if sys.argv else ""
    prog = "run_sweep.py" if first == "run_sweep.py" else "rheosweep"
    p = argparse.ArgumentParser(prog=prog, description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"rheosweep {__version__}")
    sub = p.add_subparsers(dest="cmd", title="commands", metavar="COMMAND",
                           description="`python run_sweep.py COMMAND --help` explains each one")
    r = sub.add_parser("run", help="run a sweep (default: the embedded default spec)")
    r.add_argument("spec", nargs="?", help="spec file (.toml or .json) naming a shipped scene or a scene "
                                           "file; omitted: the embedded default")
    r.add_argument("-o", "--out", help="result file (.h5); default SPEC.h5 beside the spec file (the current "
                                       "directory where that folder is read-only); the embedded default: "
                                       "results/default_sweep.h5, the checkout's own specs/: results/SPEC.h5")
    r.add_argument("-j", "--jobs", type=int, default=2, help="worker processes (default 2)")
    r.add_argument("--resume", action="store_true", help="continue an existing result file (required to exist)")
    r.add_argument("--backend", choices=("loky", "dask"), default="loky",
                   help="worker processes on this machine (loky, default) or a dask.distributed cluster")
    r.add_argument("--scheduler", help="dask.distributed scheduler address (with --backend dask); "
                                       "omitted: a LocalCluster on this machine")
    r.add_argument("--quiet", action="store_true", help="no progress bar or table; still says where the "
                                                         "result was written")
    r.add_argument("--silent", action="store_true", help="print nothing but errors")
    r.add_argument("--no-refine", action="store_true", help="skip the local refinement after the grid")
    r.add_argument("--no-design-check", action="store_true", help="skip the design check at the start (which "
                   "parameters the design identifies; `design SPEC` prints it in full)")
    de = sub.add_parser("design", help="before a sweep: which parameters the design identifies, how precisely, "
                        "and what would identify the rest")
    de.add_argument("spec", nargs="?", help="spec file (.toml or .json); omitted: the embedded default")
    de.add_argument("--corners", type=int, default=32, help="grid corners checked besides the centre (default 32; "
                    "a seeded choice where the grid has more)")
    de.add_argument("--plan", action="store_true", help="also choose frame times (and a lift time with --lift) "
                    "that minimise the predicted intervals, and write the marker file to fill in")
    de.add_argument("--for", dest="params", help="with --plan: the parameters to pin, comma-separated "
                    "(default every one the grid varies)")
    de.add_argument("--frames", type=int, help="with --plan: frames after t = 0 (default the marker file's)")
    de.add_argument("--until", type=float, help="with --plan: the latest frame time, s (default twice the "
                    "marker file's last)")
    de.add_argument("--lift", nargs=2, type=float, metavar=("LO", "HI"), help="with --plan: lift the load at a "
                    "time between LO and HI s (default: never lifted)")
    de.add_argument("-o", "--out", help="with --plan: the marker file written (default "
                    "<spec name>_planned_markers.csv beside the spec)")
    sc = sub.add_parser("scenes", help="check and describe scene files (default: the shipped ones)")
    sc.add_argument("files", nargs="*", help="scene files (.toml) to validate and describe")
    d = sub.add_parser("demo", help="the paper's Figs. 1-3 (PNG + XDMF under results/demo)")
    d.add_argument("-o", "--out", help="output folder (default results/demo)")
    st = sub.add_parser("study", help="speed/accuracy, stability, locking charts -> results/study/")
    st.add_argument("-o", "--out", help="output folder (default results/study)")
    st.add_argument("--quick", action="store_true", help="fewer levels and cases (for tests)")
    an = sub.add_parser("analyze", help="Sobol/Morris sensitivity and local Jacobian of a finished sweep")
    an.add_argument("results", help="a finished sweep result file (.h5)")
    an.add_argument("-o", "--out", help="report folder (default RESULTS_analysis/ beside the file)")
    an.add_argument("--target", help="fit target to analyse around (default joint, as verdict, or the "
                                     "file's only one)")
    an.add_argument("--n-base", type=int, default=256, help="Saltelli base sample (power of 2; default 256)")
    an.add_argument("--trajectories", type=int, default=20, help="Morris trajectories (default 20)")
    cp = sub.add_parser("compare", help="AIC/BIC of finished sweeps fitted to the same data")
    cp.add_argument("results", nargs="+", help="finished sweep result files (.h5) fitted to the same data")
    cp.add_argument("--target", default="joint", help="fit target to compare (default joint)")
    hy = sub.add_parser("hypotheses", help="compare load and floor hypotheses of the ultrasonic scene, or the "
                        "categorical hypotheses of a spec's scene")
    hy.add_argument("spec", nargs="?", help="a spec file: compare hypotheses for its scene; omitted: the "
                                            "ultrasonic study")
    hy.add_argument("-o", "--out", help="output folder (default results/hypotheses; with a spec "
                                  "<spec name>_hypotheses beside it)")
    hy.add_argument("-j", "--jobs", type=int, default=2, help="worker processes (default 2)")
    hy.add_argument("--quick", action="store_true", help="small grids (for tests)")
    mo = sub.add_parser("models", help="elastic, Maxwell, three-element fitted to the same data: AIC/BIC, "
                        "cross-validation -> results/models/")
    mo.add_argument("spec", nargs="?", help="a spec file: compare models for its scene; omitted: the "
                                            "ultrasonic study")
    mo.add_argument("-o", "--out", help="output folder (default results/models; with a spec <spec name>_models beside it)")
    mo.add_argument("-j", "--jobs", type=int, default=2, help="worker processes (default 2)")
    mo.add_argument("--quick", action="store_true", help="small grids (for tests)")
    mo.add_argument("--kinematics", choices=("small", "both"), default="small",
                    help="both: every model fitted in small and in finite strain, per-axis errors -> kinematics.md "
                         "(default small: the seed paper's models only)")
    mo.add_argument("--models", help="with --kinematics both: the models compared, e.g. elastic or "
                                     "elastic,maxwell (default all three)")
    ve = sub.add_parser("verdict", help="marker by marker: how well a finished sweep reproduces each marker")
    ve.add_argument("results", help="a finished sweep result file (.h5)")
    ve.add_argument("-o", "--out", help="report folder (default RESULTS_verdict/ beside the file)")
    ve.add_argument("--target", help="fit target (default joint, or the file's only one)")
    ve.add_argument("--markers", help="fit to these markers only, e.g. 5 (best grid point), report all")
    ide = sub.add_parser("identifiability", help="which measurement separates E from the viscosities: "
                         "synthetic snapshot vs time series -> results/identifiability/")
    ide.add_argument("-o", "--out", help="output folder (default results/identifiability)")
    ide.add_argument("--realizations", type=int, default=20, help="noise realizations per design (default 20)")
    ide.add_argument("--seed", type=int, default=0, help="seed of the synthetic noise (default 0)")
    ide.add_argument("--quiet", action="store_true", help="no progress output")
    ts = sub.add_parser("timeseries", help="what marker time series identify that one snapshot cannot: "
                        "synthetic ultrasound videos fitted through scene files -> results/timeseries/")
    ts.add_argument("-o", "--out", help="output folder (default results/timeseries)")
    ts.add_argument("-j", "--jobs", type=int, default=2, help="worker processes (default 2)")
    ts.add_argument("--quick", action="store_true", help="small grids, no bootstrap (for tests)")
    rd = sub.add_parser("reduction", help="3D scenes against their 2D reductions: which does each scene need? "
                        "-> results/reduction/")
    rd.add_argument("-o", "--out", help="output folder (default results/reduction)")
    rd.add_argument("-j", "--jobs", type=int, default=2, help="worker processes (default 2)")
    rd.add_argument("--quick", action="store_true", help="small grids and coarse meshes (for tests)")
    t = sub.add_parser("table", help="print the best fits of a result file")
    t.add_argument("results", help="a finished sweep result file (.h5)")
    ck = sub.add_parser("check", help="verify a result file's checksums (exit 0 intact, 4 damaged, 2 unreadable)")
    ck.add_argument("results", help="a sweep result file (.h5), finished or not")
    return p


def _main() -> int:
    try:
        return main()
    finally:       # no worker outlives the command
        if "sweep.engine.runner" in sys.modules:
            sys.modules["sweep.engine.runner"].shutdown_workers()


class _SetUpInterrupt:
    """Ctrl-C before a run's own handler is installed (imports, reading, planning): raised as
    KeyboardInterrupt as usual, and remembered, because a KeyboardInterrupt that lands in a
    callback that cannot raise (a weakref's, a ``__del__``) is swallowed ("Exception ignored")
    and the command would run on. :func:`check_set_up` raises it again at the next step."""

    @staticmethod
    def handler(signum, frame):
        from sweep.engine import note_interrupt

        note_interrupt()
        raise KeyboardInterrupt

    @staticmethod
    def request():
        from sweep.engine import note_interrupt

        note_interrupt()


def _run_set_up_handler(signum, frame):
    """Ctrl-C of ``run`` before its runner starts (imports, reading, planning): nothing is
    written yet and no worker runs, so the process ends at once with the resume line, even
    where a KeyboardInterrupt would be swallowed or wait for a long compiled call."""
    import os

    try:
        sys.stderr.write(f"\ninterrupted during set-up: nothing was computed or written; rerun with: {again()}\n")
        sys.stderr.flush()
    finally:
        os._exit(130)


def check_set_up() -> None:
    """Raise KeyboardInterrupt where a Ctrl-C of the set-up was swallowed."""
    from sweep.engine import interrupt_pending

    if interrupt_pending():
        raise KeyboardInterrupt


def entry() -> int:
    """The process entry point (console script ``rheosweep``, ``python -m sweep``,
    ``run_sweep.py``): the exit status, with a broken pipe and an early Ctrl-C handled."""
    import signal

    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:     # not where it is ignored
        signal.signal(signal.SIGINT, _SetUpInterrupt.handler)
        from sweep.engine import swallowed_interrupts      # the package only: no numerics

        sys.unraisablehook = swallowed_interrupts(sys.unraisablehook, _SetUpInterrupt.request)
    try:
        return _main()
    except BrokenPipeError:        # output piped into `head`: stop quietly
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:      # before any result was written (imports, set-up)
        import signal

        signal.signal(signal.SIGINT, signal.SIG_IGN)
        print(f"\ninterrupted; finished work is kept (a sweep's result file continues where it stopped): "
              f"rerun with: {again()}", file=sys.stderr)
        return 130
