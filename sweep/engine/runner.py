"""Run a sweep: chunks of points over processes (joblib), results streamed into HDF5 by the parent.

Parallelism is at one level only: joblib processes over chunks, each running
single-threaded Numba kernels, then the same processes over the refinement's starts
(:class:`WorkerPool`). The parent alone writes the file. The JIT cache is
warmed in the parent before workers start, so they load compiled kernels
instead of compiling them.
"""
from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
import time
import uuid
import warnings
from pathlib import Path
from typing import NamedTuple

import h5py
import joblib

from . import EngineWarning, fidelity, filelock, interrupt_pending, orphans, progress, storage, swallowed_interrupts
from .choices import plan_chunks
from .evaluate import compared_mask, evaluate_points, force_misfit, marker_errors, warm_jit
from .model import scene_model
from .spec import SweepSpec


def loky_backend():
    """joblib's loky backend whose workers are guarded from their first moment
    (:func:`.orphans.guard_worker` as the executor's initializer): every ``Parallel`` of a run
    passes the same initializer and runner pid, so that they reuse one pool."""
    from joblib._parallel_backends import LokyBackend

    return LokyBackend(initializer=orphans.guard_worker, initargs=(os.getpid(),))


#: how long a stop waits for the worker pool's own shutdown before killing its processes (s)
SHUTDOWN_WAIT_S = 5.0
_KILLED: list = []       # pools a stop has shut down (a later shutdown_workers does not wait on them)


def shutdown_workers(kill: bool = False) -> None:
    """Stop joblib's reusable loky workers (at the end of a command, so that none outlives it);
    ``kill``: at once, abandoning what they compute (a run stopped by Ctrl-C).

    A stop never waits on the pool for long: a KeyboardInterrupt that landed inside the pool's
    own bookkeeping can leave its shutdown waiting for ever (seen once in a fresh-clone test run:
    the resume message printed, the process still alive 20 s later). The shutdown runs in a
    daemon thread; after ``SHUTDOWN_WAIT_S`` (stop) the workers are killed by pid."""
    from joblib.externals.loky import reusable_executor

    executor = reusable_executor._executor      # None when no worker was started
    if executor is None or executor in _KILLED:  # killed by a stop already: nothing to wait for
        return
    if kill:
        _KILLED.append(executor)
        _quiet_pool_threads()
    procs = list(getattr(executor, "_processes", {}).values())
    t = threading.Thread(target=executor.shutdown, kwargs=dict(wait=True, kill_workers=kill), daemon=True)
    t.start()
    t.join(SHUTDOWN_WAIT_S if kill else None)
    if t.is_alive():
        for proc in procs:
            if proc.is_alive():
                proc.kill()


def _quiet_pool_threads() -> None:
    """Once the pool is being killed (a stop), an exception in its own bookkeeping threads is
    the kill's, not news: loky's manager thread can find a cancelled task's id gone
    (``KeyError`` in ``add_call_item_to_queue``) and printed its traceback before the resume
    line. Exceptions of every other thread still go to the previous hook."""
    previous = threading.excepthook
    if getattr(previous, "_rheosweep_quiet", False):
        return

    def hook(args):
        if type(args.thread).__module__.startswith(("joblib.", "loky.", "concurrent.futures")):
            return
        previous(args)

    hook._rheosweep_quiet = True
    threading.excepthook = hook


#: loky restarts a worker whose resident memory grew more than 300 MB since its first task,
#: taking it for a leak. The engine's per-process caches are meant to grow and are bounded by the
#: engine itself (sweep.engine.caches), in bytes it counts, not in resident memory: a 3D problem's
#: SuperLU factorizations hold about twice what ``StaticKKT.nbytes`` counts (172 against 92 MiB
#: at 24 x 8 x 24), so a PROBLEMS cache at its 2 GiB bound is over 4 GiB resident. Any fixed limit
#: on the growth is a second bound that disagrees with the first (4 GiB was one: a 3D sweep's
#: workers grew 4.4 GiB, were restarted with "A worker stopped while some jobs were given to the
#: executor", and rebuilt every problem), so our workers run without loky's guard; loky then
#: only collects garbage between tasks.


def _worker_setup(runner_pid):
    if runner_pid is not None and os.getpid() != runner_pid:
        orphans.guard_worker(runner_pid)      # (a loky worker's initializer did it already)
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        try:   # read by the worker's loop after each task (loky's process_executor._process_worker)
            from joblib.externals.loky import process_executor
            if hasattr(process_executor, "_USE_PSUTIL"):
                process_executor._USE_PSUTIL = False
        except ImportError:      # another loky: its own guard stays
            pass


def _warm_worker(runner_pid) -> int:
    """A worker's start: imports and the JIT cache (what its first chunk would otherwise pay)."""
    _worker_setup(runner_pid)
    warm_jit()
    return os.getpid()


#: grids smaller than this run without starting workers ahead of the grid
PRESTART_MIN_POINTS = 64


def _start_trackers() -> None:
    """Start loky's and multiprocessing's resource trackers now, in the calling thread (before
    any other thread of the run reads the environment): each starts its tracker with SIGINT
    blocked, and multiprocessing's unblocks SIGINT in the calling thread afterwards, so they
    must not start from the thread that starts the workers. A stop kills the workers, and a
    tracker then finds their semaphores already unlinked and warned "resource_tracker:
    /loky-...: FileNotFoundError" after the resume line: the trackers alone start with that
    message ignored (the workers keep every warning)."""
    saved = os.environ.get("PYTHONWARNINGS")
    os.environ["PYTHONWARNINGS"] = ",".join(filter(None, [saved, "ignore:resource_tracker:UserWarning"]))
    try:
        from joblib.externals.loky.backend import resource_tracker as loky_tracker
        from multiprocessing import resource_tracker

        loky_tracker.ensure_running()
        resource_tracker.ensure_running()
    except (ImportError, AttributeError, OSError):
        pass
    finally:
        if saved is None:
            os.environ.pop("PYTHONWARNINGS", None)
        else:
            os.environ["PYTHONWARNINGS"] = saved


def prestart_workers(jobs: int) -> threading.Thread:
    """Start joblib's loky workers now, in a thread, while the runner sets up (the chunk
    measurement, the file): worker start (interpreter, imports, JIT cache, ~1 s) then overlaps
    it. The grid's own ``joblib.Parallel`` reuses them (same executor arguments)."""
    pid = os.getpid()
    _start_trackers()

    def start():
        # the workers are started from this thread and inherit its signal mask: with SIGINT
        # blocked, a Ctrl-C while they are still starting (before their initializer ignores it)
        # cannot print a worker's KeyboardInterrupt traceback (the runner still gets it)
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            joblib.Parallel(n_jobs=jobs, backend=loky_backend())(
                joblib.delayed(_warm_worker)(pid) for _ in range(jobs))
        except BaseException:        # (a start that fails is reported by the grid's own Parallel)
            pass

    thread = threading.Thread(target=start, name="rheosweep-prestart", daemon=True)
    thread.start()
    return thread


def _evaluate_chunk(spec_data, c, params, runner_pid=None, run=None, rows=None):
    """One chunk of the grid, on the grid's mesh (:func:`fidelity.grid_data`), in a worker
    (``runner_pid``: the runner's pid) or in the runner itself (None); ``run``: the run's
    identity (each FE problem is cross-checked once per run and process). ``rows``: the chunk's
    points (positions in it) to re-evaluate on the budget mesh instead (``params`` theirs)."""
    _worker_setup(runner_pid)
    data = spec_data if rows is not None else fidelity.grid_data(spec_data)
    res = evaluate_points(data, params, run=run)
    errs = chunk_errors(spec_data, res["disp_mm"], res.get("force_N"))
    if "force_N" in res:
        res["error_parts"] = error_parts(spec_data, res["disp_mm"], res["force_N"], errs)
    if rows is None and fidelity.coarse_grid(spec_data):
        res["grid_interval"] = fidelity.error_interval(spec_data, params, res, compared_mask(spec_data),
                                                       target_mask(spec_data))
    if spec_data["store"] == "errors":        # nothing to send back or keep but the errors
        del res["disp_mm"]
        res.pop("force_N", None)
    return c, res, errs, rows


def target_mask(spec_data):
    """(n_obs,) bool: the marker columns some ranking target reads: the compared ones, and the
    published subset's (its target is ranked whenever its trial is compared, its markers or not)."""
    mask = compared_mask(spec_data)
    scene = scene_model(spec_data["scene_source"])
    pub = scene.scene.published
    if pub is not None and pub["trial"] in spec_data["trials"]:
        mask = mask.copy()
        mask[list(scene.published_columns())] = True
    return mask


def chunk_errors(spec_data, disp_mm, force_N=None) -> dict:
    """{target: (rms (n,), max (n,))} of a chunk's displacements (and, for a scene with measured
    forces, its forces: the combined misfit of :func:`~sweep.engine.evaluate.marker_errors`), every
    target the file stores (computed where the chunk was, so the runner only writes)."""
    scene = scene_model(spec_data["scene_source"])
    pub = scene.scene.published
    extra = {pub["target"]: scene.published_columns()} if spec_data["store"] == "errors" and pub else {}
    from .objective import force_mesh_epsilon

    forces = None if scene.forces is None else (force_N, scene.measured_force(), scene.force_series(),
                                                scene.force_weight(), force_mesh_epsilon(spec_data),
                                                scene.forces.sigma_N)
    return marker_errors(disp_mm, scene.measured(), scene.labels(), spec_data["trials"], spec_data["markers"],
                         extra, forces)


def error_parts(spec_data, disp_mm, force_N, combined) -> dict:
    """{target: {'marker_rms_mm', 'force_rms_N', 'chi2'}: (n,) arrays} of a scene with measured
    forces: the unweighted marker RMS, the force RMS and the chi-square sum over both (each
    residual over its own reading error) of each trial target and the joint one; ``combined``
    the chunk's errors (:func:`chunk_errors`), whose RMS the chi-square is taken from."""
    import numpy as np

    from .objective import force_mesh_epsilon

    scene = scene_model(spec_data["scene_source"])
    trials = spec_data["trials"]
    markers_only = marker_errors(disp_mm, scene.measured(), scene.labels(), trials, spec_data["markers"])
    sig_m = scene.marker_sigma_mm()
    labels = scene.labels()
    meas = scene.measured()
    out = {}
    groups = {f"trial_{t}": [t] for t in trials}
    if len(trials) > 1:
        groups["joint_same_offset"] = list(trials)
    eps = force_mesh_epsilon(spec_data)
    for name, ts in groups.items():
        fs, fc, _ = force_misfit(force_N, scene.measured_force(), scene.force_series(), ts, eps, scene.forces.sigma_N)
        cols = [c for c, (t, mk) in enumerate(labels) if t in ts and mk in spec_data["markers"]]
        n_m = int(np.isfinite(meas[:, cols]).sum())
        with np.errstate(invalid="ignore", divide="ignore"):
            out[name] = dict(marker_rms_mm=markers_only[name][0],
                             force_rms_N=np.where(fc > 0, np.sqrt(fs / np.where(fc > 0, fc, 1)), np.nan),
                             chi2=combined[name][0] ** 2 * (n_m + fc) / sig_m**2)
    return out


def _budget_mesh_pass(spec, f, row_names, stack, ensure_backend, opts: RunOptions, stop, run):
    """Re-evaluate on the budget mesh every grid point some target may report
    (:func:`fidelity.rows_to_reevaluate`), until none is left; where a point's shift between the
    meshes exceeds its error interval, the intervals are widened and the candidates chosen again
    (:func:`fidelity.interval_scale`). Each chunk's re-evaluated rows are written with its digest
    again, so a killed run resumes here from what its file holds. ``stack``: the run's exit
    stack; ``ensure_backend()`` enters the run's parallel backend on it once (the grid's, where
    it ran in parallel: one dask cluster per run)."""
    import numpy as np

    jobs, backend, scheduler, _, quiet, _, _ = opts
    P, cs = spec.n_points(), int(f.attrs["chunk_size"])
    metric = "rms_mm" if spec["metric"] == "rms" else "max_mm"
    targets = [t for t in f["errors"]]
    bar = None
    try:
        while True:
            need = fidelity.rows_to_reevaluate(f, spec, fidelity.interval_scale(f))
            todo = np.flatnonzero(need)
            if todo.size == 0:
                break
            if bar is None:
                bar = progress.bar("budget mesh", int(todo.size), "pt", quiet)
            else:
                bar.total += int(todo.size)
                bar.refresh()
            by_chunk = np.split(todo, np.flatnonzero(np.diff(todo // cs)) + 1)
            tasks = [(int(r[0] // cs), r) for r in by_chunk]
            if jobs == 1 or len(tasks) <= 1:
                results = (_evaluate_chunk(spec.data, c, spec.points_at(r), None, run, r - c * cs)
                           for c, r in tasks)
            else:
                ensure_backend()
                par = joblib.Parallel(n_jobs=jobs, return_as="generator_unordered",
                                      backend=None if backend == "dask" else loky_backend())
                results = par(joblib.delayed(_evaluate_chunk)(spec.data, c, spec.points_at(r), os.getpid(), run,
                                                              r - c * cs) for c, r in tasks)
                stack.callback(results.close)
            for c, res, errs, at in results:
                lo, hi = c * cs, min((c + 1) * cs, P)
                old = np.array([f[f"errors/{t}/{metric}"][lo:hi][at] for t in targets]).reshape(-1, len(at))
                new = np.array([errs[t][0 if metric == "rms_mm" else 1] for t in targets]).reshape(-1, len(at))
                both = np.isfinite(old) & np.isfinite(new)
                # the largest change over the targets with a value on both meshes (NaN: none, e.g. a
                # point unstable on the grid mesh)
                moved = np.where(both, np.abs(np.where(both, new - old, 0.0)), -np.inf).max(axis=0, initial=-np.inf)
                shift = np.where(np.isfinite(moved), moved, np.nan)
                storage.write_rows(f, c, lo, hi, at, res, errs, shift, row_names)
                bar.update(len(at))
                if stop.requested:
                    raise KeyboardInterrupt
    finally:
        if bar is not None:
            bar.close()


class _StopRequest:
    """SIGINT handler: the first Ctrl-C asks to stop after the chunk being written, the second
    stops at once. (A KeyboardInterrupt raised at an arbitrary bytecode can be swallowed, e.g.
    inside a weakref callback; a flag checked between chunks cannot.) ``files``: paths created
    when a stop is asked, the workers' view of it (:class:`WorkerPool`)."""

    def __init__(self):
        self.requested = False
        self.files = []

    def __call__(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.request()

    def request(self):
        self.requested = True
        _quiet_pool_threads()      # the pool is about to be cancelled: its threads' errors are ours
        for path in self.files:
            with contextlib.suppress(OSError):
                Path(path).touch()


class _FileStop:
    """A worker's view of the runner's stop: ``requested`` once the runner has created ``path``
    (a worker ignores SIGINT; the runner's handler creates the file)."""

    def __init__(self, path):
        self.path = path

    @property
    def requested(self) -> bool:
        return os.path.exists(self.path)


#: how often a pool task writes how many points it has simulated, and the runner reads them (s)
NOTE_EVERY_S = 0.5


def _pooled(fn, i, args, stop_path, count_path, runner_pid):
    """Task ``i`` of a :class:`WorkerPool`, in a worker: ``(i, fn(*args, stop=..., note=...))``, or
    ``(i, None)`` when the run's stop ended it (``fn`` raises KeyboardInterrupt at its next check).
    ``note(n)``: the task's points simulated so far, written to ``count_path`` at most every
    NOTE_EVERY_S (replaced whole: the runner never reads half a number)."""
    _worker_setup(runner_pid)
    last = [-float("inf")]

    def note(n):
        now = time.monotonic()
        if now - last[0] >= NOTE_EVERY_S:
            last[0] = now
            with contextlib.suppress(OSError):
                Path(count_path + ".part").write_text(str(int(n)))
                os.replace(count_path + ".part", count_path)

    try:
        return i, fn(*args, stop=_FileStop(stop_path), note=note)
    except KeyboardInterrupt:
        return i, None


class WorkerPool:
    """The run's loky workers for the tasks after its grid (the refinement's starts, each minutes long
    in finite strain): ``pool(fn, arglist, watch)`` runs ``fn(*args, stop=..., note=...)`` per entry and
    yields ``(position, result)`` as each ends; ``watch(n)``, if given, is told every NOTE_EVERY_S the
    points the tasks still running have simulated (what they pass to ``note``), from a thread. One level
    of parallelism still: the grid's pool is done, and each task runs single-threaded kernels. The first
    Ctrl-C reaches a running task through a file the runner's stop creates (checked before each of its
    evaluations and, in finite strain, at every time step of a simulation: :mod:`kernels.interrupt`;
    it ends within one step, where it once waited for a Jacobian's batch, over a minute for a
    finite-strain refinement on a busy machine); the workers are the grid's,
    or started here (from a thread with SIGINT blocked) on a resume whose grid was complete."""

    def __init__(self, jobs: int, stop: _StopRequest):
        self.jobs, self.stop = jobs, stop

    def __call__(self, fn, arglist, watch=None):
        import tempfile

        prestart_workers(self.jobs).join()        # the running workers answer at once
        with tempfile.TemporaryDirectory(prefix="rheosweep-pool-") as tmp, warnings.catch_warnings():
            # tasks cancelled by a stop are recomputed on resume: joblib's warning says nothing to act on
            warnings.filterwarnings("ignore", message=".*(tasks which were still being processed|"
                                    "successfully executed +but not used).*")
            stop_path = os.path.join(tmp, "stop")
            self.stop.files.append(stop_path)
            if self.stop.requested:
                Path(stop_path).touch()
            counts = [os.path.join(tmp, f"count-{i}") for i in range(len(arglist))]
            ended = threading.Event()
            back = set()

            def watching():
                while not ended.wait(NOTE_EVERY_S):
                    n = 0
                    for i, path in enumerate(counts):
                        if i not in back:
                            with contextlib.suppress(OSError, ValueError):
                                n += int(Path(path).read_text())
                    watch(n)

            watcher = threading.Thread(target=watching, name="rheosweep-pool-watch", daemon=True)
            if watch is not None:
                watcher.start()
            par = joblib.Parallel(n_jobs=self.jobs, return_as="generator_unordered", backend=loky_backend())
            pid = os.getpid()
            results = par(joblib.delayed(_pooled)(fn, i, a, stop_path, counts[i], pid) for i, a in enumerate(arglist))
            try:
                for i, res in results:
                    back.add(i)
                    yield i, res
            finally:
                ended.set()
                if watcher.is_alive():
                    watcher.join()
                results.close()
                self.stop.files.remove(stop_path)


def _closed_comm_filter(record: logging.LogRecord) -> bool:
    """Drop the log record of a comm closed by our own client shutdown (nothing to act on)."""
    exc = record.exc_info[1] if record.exc_info else None
    return not (exc is not None and type(exc).__name__ in ("CommClosedError", "StreamClosedError"))


@contextlib.contextmanager
def _backend(backend: str, scheduler: str | None, n_jobs: int):
    if backend == "dask":
        from dask.distributed import Client

        client = Client(scheduler) if scheduler else Client(n_workers=n_jobs, threads_per_worker=1,
                                                             processes=True, dashboard_address=None)
        try:
            with joblib.parallel_config(backend="dask"):
                yield
        finally:
            # a run stopped early (Ctrl-C) leaves no task of ours queued or running on the cluster
            from distributed import Future

            pending = [Future(key, client) for key in list(client.futures)]
            if pending:
                client.cancel(pending, force=True)
            # joblib's as_completed may still be fetching a result that finished as we stopped;
            # closing the client breaks that fetch, and tornado would log its traceback
            logging.getLogger("tornado.application").addFilter(_closed_comm_filter)
            client.close()
    else:
        yield


def run_sweep(spec: SweepSpec, out, jobs: int = 2, backend: str = "loky", scheduler: str | None = None,
              resume: str = "auto", quiet: bool = False, argv=None, refine: bool = True) -> dict:
    """Run (or resume) ``spec`` into the HDF5 file ``out``; return a summary dict.

    resume: 'auto' continues a file of the same spec and refuses one of another
    spec; 'require' insists the file exists; 'never' refuses any existing file.
    The run holds ``out``'s lock (:mod:`.filelock`) from its first look at the file to
    its last write: a second run on the same file is refused at once. A resume
    verifies every checksum and recomputes the chunks (and fits) found damaged.
    The first Ctrl-C stops after the chunk being written, or at the refinement's next
    evaluation (a second one at once) and raises KeyboardInterrupt once the file is
    closed: chunks in flight are lost, the file stays resumable.
    """
    out = Path(out)
    storage.check_writable(out)
    try:
        with filelock.ResultLock(out, argv):
            return _locked_run(spec, out, RunOptions(jobs, backend, scheduler, resume, quiet, argv, refine))
    except filelock.ResultBusyError as exc:       # raised on entering, before any work
        raise storage.ResultFileError(str(exc)) from None


class RunOptions(NamedTuple):
    """How :func:`run_sweep` runs a spec (its keyword arguments)."""

    jobs: int
    backend: str             # 'loky' or 'dask'
    scheduler: str | None    # a dask.distributed address, or None
    resume: str              # 'auto', 'require' or 'never'
    quiet: bool
    argv: list | None        # the command line, stored as provenance
    refine: bool


def _locked_run(spec, out, opts: RunOptions):
    jobs, backend, scheduler, resume, quiet, argv, refine = opts
    scene = spec.scene
    # its creation temporary (and lock) a directory, a FIFO: refused before anything touches them
    storage.refuse_odd_paths(out, result_too=False)
    stale = storage.creating_path(out)
    had_stale = stale.exists()
    if had_stale:        # we hold the lock: no one else is creating it; a killed run left it
        stale.unlink()
    repaired = []
    if out.exists():
        if resume == "never":
            raise storage.ResultFileError(f"{out} exists; pass --resume to continue it or choose another --out")
        with storage.damage_guard(out, broad=True):
            storage.check_matches(out, spec)
            rep = storage.verify(out)
        if not rep["markers_ok"]:
            raise storage.ResultFileError(
                f"{out}: its measured markers (/markers) or its attributes (the spec, the scene, provenance) no "
                "longer match their checksum: the file was damaged where it cannot be recomputed; move it "
                "away and rerun the sweep into a new file")
        repaired = rep["damaged"]
        if repaired or rep["final_ok"] is False:
            shown = ", ".join(map(str, repaired[:20])) + (" ..." if len(repaired) > 20 else "")
            flags = " or done flag" if rep.get("flag_damaged") else ""
            warnings.warn(f"{out} was damaged after it was written: "
                          + (f"{len(repaired)} chunk(s) no longer match their checksum{flags} (chunks {shown}); "
                             "recomputing them" if repaired else "its best fits no longer match their checksum; "
                             "making them again"), EngineWarning, stacklevel=2)
            with storage.damage_guard(out):
                storage.repair(out, repaired)
        elif rep["complete"]:      # nothing to do: the sweep and its fits are there, intact
            with storage.damage_guard(out):
                counts = storage.status_counts(out)
            return dict(out=str(out), n_points=spec.n_points(), resumed=True, already_complete=True,
                        jit_seconds=0.0, grid_seconds=0.0, repaired_chunks=[], **counts)
        resumed = True
    else:
        if resume == "require":
            raise storage.ResultFileError(
                f"--resume: {out} does not exist" + (
                    f" (a run was killed while creating it, before any point was computed; its stale "
                    f"{stale.name} was removed): run the command without --resume to start it"
                    if had_stale else ""))
        resumed = False
    in_process = False
    if not resumed:
        chunks = spec.chunks
        if chunks is None or chunks.jobs != jobs:     # not planned for this many workers
            chunks = plan_chunks(spec, jobs)
            if not quiet:
                print(f"chunks: {chunks.reason}")
        cs, why, in_process = chunks.chunk_size, chunks.reason, chunks.in_process
    prestart = prestart_workers(jobs) if backend == "loky" and jobs > 1 and not in_process and \
        spec.n_points() >= PRESTART_MIN_POINTS else None
    if not resumed:
        storage.create(out, spec, scene, spec.points_at(slice(0, 1)), argv=argv, chunk_size=cs, chunk_reason=why)
    P = spec.n_points()
    with storage.damage_guard(out):
        done = storage.done_chunks(out)
        with h5py.File(out, "r") as f:
            cs = int(f.attrs["chunk_size"])       # a resume keeps the file's chunks
    todo = [c for c in range(len(done)) if not done[c]]
    stop = _StopRequest()
    if interrupt_pending():      # a Ctrl-C of the set-up that was swallowed (a weakref callback's)
        stop.request()
    main_thread = threading.current_thread() is threading.main_thread()
    old_handler = signal.signal(signal.SIGINT, stop) if main_thread else None
    old_hook, old_thread_hook = sys.unraisablehook, threading.excepthook
    sys.unraisablehook = swallowed_interrupts(old_hook, stop.request)   # the second Ctrl-C's, if swallowed
    try:
        summary = _run(spec, out, GridState(scene, P, cs, todo, resumed),
                       opts._replace(jobs=1 if in_process else jobs), stop, prestart)
    except KeyboardInterrupt:
        if main_thread:      # stopping: a further Ctrl-C must not interrupt the clean-up
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        shutdown_workers(kill=True)
        raise
    finally:
        if main_thread:
            signal.signal(signal.SIGINT, old_handler)
        sys.unraisablehook = old_hook
        if not stop.requested:       # a stop's filter of the killed pool's threads outlives the run:
            threading.excepthook = old_thread_hook   # their last words may come after it returns
    summary["repaired_chunks"] = repaired
    return summary


class GridState(NamedTuple):
    """Where a run's grid stands when it starts computing."""

    scene: object            # SceneModel
    n_points: int
    chunk_size: int
    todo: list               # chunk numbers not yet committed
    resumed: bool


def _run(spec, out, grid: GridState, opts: RunOptions, stop, prestart=None):
    from .fitting import finalize

    scene, P, cs, todo, resumed = grid
    jobs, backend, scheduler, _, quiet, _, refine = opts

    if stop.requested:
        raise KeyboardInterrupt
    jit_s = warm_jit()
    run = uuid.uuid4().hex          # this run's identity: its workers cross-check each problem once
    t0 = time.perf_counter()
    bar = progress.bar("grid", P, "pt", quiet, initial=P - sum(min(cs, P - c * cs) for c in todo))

    entered = []

    def ensure_backend():
        """The run's parallel backend, entered once (the grid's and the budget-mesh phase's)."""
        if entered:
            return
        # its workers are the run's; started here if not yet (a small grid): from a thread with
        # SIGINT blocked, never from the main one (prestart_workers)
        if backend == "loky":
            (prestart or prestart_workers(jobs)).join()
        entered.append(stack.enter_context(_backend(backend, scheduler, jobs)))
        # chunks in flight when Ctrl-C stops the run are recomputed on resume: joblib's
        # warning that it cancelled them tells the user nothing to act on
        stack.enter_context(warnings.catch_warnings())
        warnings.filterwarnings("ignore", message=".*(tasks which were still being processed|"
                                "successfully executed +but not used).*")

    def tasks():
        for c in todo:
            lo, hi = c * cs, min((c + 1) * cs, P)
            yield c, spec.points_at(slice(lo, hi))

    try:
        with contextlib.ExitStack() as stack:
            with storage.damage_guard(out):
                f = stack.enter_context(h5py.File(out, "r+"))
                row_names = storage.row_datasets(f)      # the file's structure never changes
            # in-process (no pickling, same results) for one job, or where one chunk is left: starting
            # workers for a single task would cost more than the task
            if backend == "loky" and (jobs == 1 or len(todo) <= 1):
                results = (_evaluate_chunk(spec.data, c, p, None, run) for c, p in tasks())
            else:
                ensure_backend()
                par = joblib.Parallel(n_jobs=jobs, return_as="generator_unordered",
                                      backend=None if backend == "dask" else loky_backend())
                pid = os.getpid()
                results = par(joblib.delayed(_evaluate_chunk)(spec.data, c, p, pid, run) for c, p in tasks())
                stack.callback(results.close)       # closed (and cancelled) inside the warning filter
            if stop.requested:
                raise KeyboardInterrupt
            for c, res, errs, _ in results:
                # the chunk's grid points from the spec, written with its rows (a damaged
                # /points/<parameter> is restored, never digested as it is)
                params = spec.points_at(slice(c * cs, min((c + 1) * cs, P)))
                with storage.damage_guard(out):
                    storage.write_chunk(f, c, c * cs, res, errs, row_names, params)
                bar.update(len(res["status"]))
                if stop.requested:
                    raise KeyboardInterrupt
            bar.close()
            wall = time.perf_counter() - t0
            t1 = time.perf_counter()
            if fidelity.coarse_grid(spec.data):
                with storage.damage_guard(out):
                    _budget_mesh_pass(spec, f, row_names, stack, ensure_backend, opts, stop, run)
            budget_s = time.perf_counter() - t1
    finally:
        bar.close()
    if stop.requested:
        raise KeyboardInterrupt
    summary = dict(out=str(out), n_points=P, resumed=resumed, jit_seconds=jit_s, grid_seconds=wall,
                   budget_mesh_seconds=budget_s)
    with storage.damage_guard(out, kinds=(OSError,)):    # not KeyError: a refinement's own errors stay
        # the refinement's starts on the run's workers (loky; dask's cluster runs the grid only)
        pool = WorkerPool(jobs, stop) if backend == "loky" and jobs > 1 else None
        # (best fits even with --no-refine)
        summary.update(finalize(out, spec, quiet=quiet, do_refine=refine, stop=stop, pool=pool))
        summary.update(storage.status_counts(out), already_complete=False)
    return summary
