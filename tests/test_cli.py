"""The command line as a user meets it: help, messages and exit codes, no process left behind."""
import json
import re
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "tests" / "data" / "my_experiment"
SMALL = {"scene": str(EXAMPLE / "my_experiment.toml"), "model": "three_element", "chunk_size": 8,
         "grid": {"E": {"log": [6e3, 2.4e4], "n": 3}, "nu": [0.3, 0.4], "C_ela": [2e4], "C_vis": [4e5]},
         "hypotheses": {"nx": 12, "ny": 5}, "refine": {"starts": 1, "maxfev": 20}}


def cli(*args, timeout=300, **kw):
    return subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, **kw)


def one_line_error(p, *words):
    assert p.returncode == 2, (p.returncode, p.stderr[-2000:])
    err = p.stderr.strip().splitlines()
    assert err and err[-1].startswith("error: ") and "Traceback" not in p.stderr, p.stderr
    for w in words:
        assert w in err[-1], (w, err[-1])


def test_help_lists_every_command():
    p = cli("--help")
    assert p.returncode == 0
    for cmd in ("run", "scenes", "demo", "study", "analyze", "compare", "hypotheses", "models", "verdict", "check",
                "identifiability", "timeseries", "table"):
        assert re.search(rf"\n    {cmd}\s", p.stdout), cmd
    r = cli("run", "--help")
    assert "--out" in r.stdout and "results/default_sweep.h5" in r.stdout and "--silent" in r.stdout


@pytest.mark.slow
def test_spec_without_extension_is_read_by_content(tmp_path):
    toml = tmp_path / "myspec"
    toml.write_text('scene = "ultrasonic"\nmodel = "elastic"\nform = "quasi_static"\nrefine = false\n'
                    '[grid]\nE = [1e4]\nnu = [0.3]\n[hypotheses]\nnx = 12\nny = 5\n')
    p = cli("run", toml, "--out", tmp_path / "a.h5", "--jobs", "1", "--quiet")
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.strip().endswith("a.png")                 # --quiet still says where it wrote
    bad = tmp_path / "junk"
    bad.write_text("not = [a spec\n")
    one_line_error(cli("run", bad, "--out", tmp_path / "b.h5"), "is malformed", "as TOML", "as JSON")
    assert not (tmp_path / "b.h5").exists()


@pytest.mark.slow
def test_unusable_out_paths_are_one_line_errors(tmp_path):
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps(SMALL))
    one_line_error(cli("run", spec, "--out", tmp_path), "is a directory")
    one_line_error(cli("run", spec, "--out", "/proc/x/y.h5"), "/proc/x/y.h5", "cannot write")


@pytest.mark.slow
def test_table_refuses_what_is_not_a_finished_result_and_shows_units(tmp_path):
    one_line_error(cli("table", tmp_path / "none.h5"), "does not exist")
    (tmp_path / "junk.h5").write_text("hello")
    one_line_error(cli("table", tmp_path / "junk.h5"), "not a readable HDF5 file")
    sys.path.insert(0, str(ROOT))
    from sweep.engine import storage
    from sweep.engine.spec import validate_spec

    spec = validate_spec(SMALL)
    storage.create(tmp_path / "unfinished.h5", spec, spec.scene, spec.points())     # created, never run
    one_line_error(cli("table", tmp_path / "unfinished.h5"), "unfinished sweep", "rerun its command")
    out = tmp_path / "r.h5"
    assert cli("run", _write(tmp_path, SMALL), "--out", out, "--jobs", "1",
               "--silent").returncode == 0
    t = cli("table", out)
    assert t.returncode == 0 and " kPa" in t.stdout and " Pa s" in t.stdout
    assert "on a grid edge" in t.stdout            # this small grid puts fits on its edges: flagged


def _write(tmp_path, spec):
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(spec))
    return path


@pytest.mark.slow
def test_a_finished_sweep_resumed_says_so_and_a_normal_run_leaves_no_worker(tmp_path):
    psutil = pytest.importorskip("psutil")
    spec = tmp_path / "s.json"
    # 64 points in 4 chunks: workers are started ahead of the grid (prestart_workers), then used
    spec.write_text(json.dumps(dict(SMALL, chunk_size=16, grid=dict(SMALL["grid"], E={"log": [6e3, 2.4e4], "n": 32}))))
    out = tmp_path / "r.h5"
    proc = subprocess.Popen([sys.executable, str(ROOT / "run_sweep.py"), "run", str(spec), "--out", str(out),
                             "--jobs", "2", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = set()
    while proc.poll() is None:           # every process the command starts, while it runs
        try:
            seen |= {c.pid for c in psutil.Process(proc.pid).children(recursive=True)}
        except psutil.NoSuchProcess:
            break
        time.sleep(0.2)
    assert proc.wait(timeout=300) == 0, proc.stderr.read()[-2000:]
    assert seen, "the run started no worker"
    time.sleep(1.0)
    alive = _alive(psutil, [psutil.Process(p) for p in seen if psutil.pid_exists(p)])
    assert not alive, f"worker processes outlived the command: {alive}"
    mtime = out.stat().st_mtime_ns
    again = cli("run", spec, "--out", out, "--resume")
    assert again.returncode == 0 and "already complete" in again.stdout
    assert out.stat().st_mtime_ns == mtime                     # not rewritten


def _alive(psutil, procs):
    out = []
    for w in procs:
        try:
            if w.is_running() and w.status() != psutil.STATUS_ZOMBIE:
                out.append(w.pid)
        except psutil.Error:            # gone, or a zombie: dead
            pass
    return out


@pytest.mark.slow
def test_kill_9_of_the_command_leaves_no_worker(tmp_path):
    psutil = pytest.importorskip("psutil")
    # slow chunks (a fine mesh, 30 points a task): the workers are computing when the command dies
    spec = dict(SMALL, grid=dict(SMALL["grid"], E={"log": [6e3, 2.4e4], "n": 40}, nu=[0.3, 0.35, 0.4]),
                chunk_size=30, form="quasi_static", hypotheses={"nx": 96, "ny": 40})
    (tmp_path / "s.json").write_text(json.dumps(spec))
    proc = subprocess.Popen([sys.executable, str(ROOT / "run_sweep.py"), "run", str(tmp_path / "s.json"),
                             "--out", str(tmp_path / "r.h5"), "--jobs", "2", "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers = []
    t0 = time.time()
    while time.time() - t0 < 120 and len(workers) < 2:
        try:
            workers = [c for c in psutil.Process(proc.pid).children(recursive=True)
                       if "loky" in " ".join(c.cmdline())]
        except psutil.Error:
            pass
        time.sleep(0.3)
    assert len(workers) >= 2, "no workers appeared"
    time.sleep(3.0)                                   # the workers are computing
    assert proc.poll() is None, "the sweep ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 10
    while time.time() < deadline and _alive(psutil, workers):
        time.sleep(0.2)
    alive = _alive(psutil, workers)
    for pid in alive:
        os.kill(pid, signal.SIGKILL)
    assert not alive, f"workers {alive} outlived a kill -9 of their command by 10 s"


def _session(psutil, sid):
    """Every live process of session ``sid`` (the command's, its workers', their trackers')."""
    out = []
    for p in psutil.process_iter():
        try:
            if os.getsid(p.pid) == sid and p.status() != psutil.STATUS_ZOMBIE:
                out.append(p.pid)
        except (psutil.Error, OSError):
            pass
    return out


def _left_after(psutil, sid, seconds) -> list:
    """The processes of session ``sid`` still alive after waiting up to ``seconds`` for none."""
    deadline = time.time() + seconds
    while time.time() < deadline and _session(psutil, sid):
        time.sleep(0.2)
    return _session(psutil, sid)


def _start_run(tmp_path, stderr):
    """``run --jobs 2`` of 96 points in 6 chunks (workers started ahead of the grid), in a
    session of its own (its workers and their trackers share it: :func:`_session`)."""
    spec = _write(tmp_path, dict(SMALL, chunk_size=16, grid=dict(SMALL["grid"], E={"log": [6e3, 2.4e4], "n": 48})))
    return subprocess.Popen([sys.executable, str(ROOT / "run_sweep.py"), "run", str(spec), "--out",
                             str(tmp_path / "r.h5"), "--jobs", "2", "--no-design-check"],
                            stdout=subprocess.PIPE, stderr=stderr, text=True, start_new_session=True)


def _wait_for(proc, when: str, psutil) -> None:
    """Until the moment ``when`` of the run: 'set-up 0.5 s' after its start, 'chunks line
    [+ T s]' after its ``chunks:`` line (the workers being started), or 'grid' (both workers
    exist and compute)."""
    if when.startswith("set-up"):
        time.sleep(0.5)
        return
    for line in proc.stdout:
        if line.startswith("chunks:"):
            break
    if when == "grid":
        deadline = time.time() + 60
        while time.time() < deadline and len([c for c in psutil.Process(proc.pid).children()
                                              if "loky" in " ".join(c.cmdline())]) < 2:
            time.sleep(0.1)
        time.sleep(1.0)
    elif "+" in when:
        time.sleep(float(when.split("+")[1].split()[0]))


@pytest.mark.slow
@pytest.mark.parametrize("when", ["set-up 0.5 s", "chunks line", "chunks line + 0.1 s", "chunks line + 0.2 s",
                                  "chunks line + 0.4 s", "chunks line + 0.7 s", "chunks line + 1 s", "grid"])
def test_kill_9_at_any_moment_leaves_no_process(tmp_path, when):
    """A kill -9 of ``run --jobs 2`` while the workers are still being started ahead of the grid
    (right after the ``chunks:`` line) once left both loky workers and their resource trackers
    running for minutes: each worker is guarded from its start (sweep.engine.orphans)."""
    psutil = pytest.importorskip("psutil")
    proc = _start_run(tmp_path, stderr=subprocess.DEVNULL)
    try:
        _wait_for(proc, when, psutil)
        assert proc.poll() is None, "the run ended before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        left = _left_after(psutil, proc.pid, 10)
        described = [" ".join(psutil.Process(p).cmdline())[:120] for p in left if psutil.pid_exists(p)]
        assert not left, f"processes outlived a kill -9 ({when}) of their command by 10 s: {described}"
    finally:
        for pid in _session(psutil, proc.pid):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.slow
@pytest.mark.parametrize("when", ["set-up 0.5 s", "chunks line", "chunks line + 0.2 s", "chunks line + 0.5 s",
                                  "chunks line + 1 s", "chunks line + 2 s", "grid"])
def test_ctrl_c_at_any_moment_stops_with_the_resume_line_and_nothing_else(tmp_path, when):
    """Every Ctrl-C stops the run (exit 130) with its resume line: no loky thread traceback
    printed before it, no Ctrl-C swallowed in a weakref callback (once, right after the
    ``chunks:`` line, the sweep ran on to exit 0), and no process left behind."""
    psutil = pytest.importorskip("psutil")
    # a terminal's Ctrl-C reaches the whole foreground process group: the workers get it too
    proc = _start_run(tmp_path, stderr=subprocess.PIPE)
    try:
        _wait_for(proc, when, psutil)
        assert proc.poll() is None, "the run ended before it could be stopped"
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 130, (when, proc.returncode, err[-2000:])
        assert "Traceback" not in err and "Exception ignored" not in err and "Warning" not in err, err
        assert re.search(r"(resume|rerun) with: ", err), err
        assert not _left_after(psutil, proc.pid, 10), "processes outlived the stopped command"
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in _session(psutil, proc.pid):
            os.kill(pid, signal.SIGKILL)


def _on_a_terminal(argv, cols=140, timeout=300) -> str:
    """Run ``argv`` with a pseudo-terminal as its standard output and error (``cols`` wide):
    what a user at a terminal sees, carriage returns and all."""
    import fcntl
    import pty
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 50, cols, 0, 0))
    proc = subprocess.Popen(argv, stdout=slave, stderr=slave, stdin=subprocess.DEVNULL, close_fds=True)
    os.close(slave)
    chunks = []
    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            data = os.read(master, 65536)
        except OSError:            # the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    proc.wait(timeout=30)
    os.close(master)
    assert proc.returncode == 0, b"".join(chunks)[-3000:]
    return b"".join(chunks).decode(errors="replace")


def _bars(text) -> dict:
    """{phase: its last drawn state} of the progress bars in a terminal's output."""
    out = {}
    for piece in re.split(r"[\r\n]", re.sub(r"\x1b\[[0-9;]*[A-Za-z]", "", text)):
        m = re.match(r"(\S+(?: \S+)?) +\d+%\|", piece)
        if m:
            out[m.group(1)] = piece
    return out


@pytest.mark.slow
def test_every_phase_shows_progress_on_a_terminal_and_none_in_a_log(tmp_path):
    """Set-up checks, grid, refinement and intervals each draw one bar in one format (phase in
    words, count of its total, time spent and left) on a terminal; the analysis its Sobol,
    Morris and Jacobian runs. Output that is not a terminal (an overnight log) gets no bar."""
    spec = _write(tmp_path, dict(SMALL, grid=dict(SMALL["grid"], E={"log": [6e3, 2.4e4], "n": 5},
                                                  nu=[0.3, 0.35, 0.4])))
    out = tmp_path / "r.h5"
    seen = _on_a_terminal([sys.executable, str(ROOT / "run_sweep.py"), "run", str(spec), "-o", str(out), "-j", "1"])
    bars = _bars(seen)
    for phase, unit in (("set-up", "checks"), ("grid", "pt"), ("refinement", "fits"), ("intervals", "fits")):
        assert phase in bars, (phase, list(bars))
        last = bars[phase]
        assert re.search(rf"100%\|.*\| (\d+)/\1 {unit} \[.* spent, .* left", last), last
    assert "best fits" in seen and f"next: python {ROOT / 'run_sweep.py'} table" in seen    # the summary's end,
    assert "run_sweep.py verdict" in seen and "run_sweep.py analyze" in seen       # in the command as typed
    # the summary fits a screen: no line of it wider than 120 characters (but for its paths)
    summary = [ln for ln in seen[seen.index("best fits"):].splitlines() if str(tmp_path) not in ln]
    assert max(len(ln) for ln in summary) <= 120, summary
    assert len(summary) <= 40, summary
    # with 2 workers the refinement's starts run on them: the same bar, and what the running ones do
    two = _on_a_terminal([sys.executable, str(ROOT / "run_sweep.py"), "run", str(spec), "-o", str(tmp_path / "j2.h5"),
                          "-j", "2"])
    assert re.search(r"100%\|.*\| (\d+)/\1 fits \[.* spent, .* left", _bars(two)["refinement"]), _bars(two)
    assert re.search(r"\d+ starts running, \d+ points simulated", two), two[-2000:]
    log = cli("run", spec, "-o", tmp_path / "log.h5", "-j", "1")
    assert log.returncode == 0 and "\r" not in log.stderr and "%|" not in log.stderr, log.stderr[-500:]
    shown = _on_a_terminal([sys.executable, str(ROOT / "run_sweep.py"), "analyze", str(out), "--n-base", "16",
                            "--trajectories", "4", "-o", str(tmp_path / "an")])
    bars = _bars(shown)
    for phase in ("Sobol", "Morris", "Jacobians"):
        assert phase in bars and re.search(r"100%\|.*\| (\d+)/\1 runs", bars[phase]), (phase, list(bars))


@pytest.mark.slow
def test_analyze_names_its_target_and_refuses_an_unknown_one(tmp_path):
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps(dict(SMALL, grid=dict(SMALL["grid"], offset_mm=[-1.0, 0.0, 1.0]))))
    out = tmp_path / "r.h5"
    assert cli("run", spec, "--out", out, "--jobs", "1", "--silent").returncode == 0
    one_line_error(cli("analyze", out, "--target", "nope"), "has no target 'nope'")
    p = cli("analyze", out, "--n-base", "16", "--trajectories", "4", "--out", tmp_path / "an")
    assert p.returncode == 0, p.stderr[-2000:]
    report = (tmp_path / "an" / "report.md").read_text()
    assert "target `joint`" in report and "trial 1:" in report          # per-trial offsets held, named
    assert "Other parameters held" not in report


@pytest.mark.slow
def test_demo_prints_a_summary_and_where_it_wrote(tmp_path):
    p = cli("demo", "--out", tmp_path)
    assert p.returncode == 0 and "{" not in p.stdout
    assert "three_element" in p.stdout and str(tmp_path / "deformed_meshes.png") in p.stdout


@pytest.mark.slow
def test_ctrl_c_of_a_dask_run_leaves_no_task_on_the_cluster(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    spec = dict(SMALL, grid=dict(SMALL["grid"], E={"log": [6e3, 2.4e4], "n": 40}, nu=[0.3, 0.35, 0.4]),
                chunk_size=30, form="quasi_static", hypotheses={"nx": 96, "ny": 40})
    (tmp_path / "s.json").write_text(json.dumps(spec))
    out = tmp_path / "r.h5"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as watcher:
        proc = subprocess.Popen([sys.executable, str(ROOT / "run_sweep.py"), "run", str(tmp_path / "s.json"),
                                 "--out", str(out), "--backend", "dask", "--scheduler", cluster.scheduler_address,
                                 "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.time() + 120
        n_tasks = lambda: watcher.run_on_scheduler(lambda dask_scheduler: sum(
            1 for ts in dask_scheduler.tasks.values() if ts.state in ("processing", "queued", "no-worker", "waiting")))
        while time.time() < deadline and n_tasks() == 0 and proc.poll() is None:
            time.sleep(0.3)
        assert proc.poll() is None and n_tasks() > 0, "the run put no task on the cluster"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 130 and "resume with" in err and "Traceback" not in err, err
        deadline = time.time() + 30       # a chunk already running in a worker thread may finish
        while time.time() < deadline and n_tasks():
            time.sleep(0.3)
        assert n_tasks() == 0, "tasks of the stopped run are still on the cluster"


def test_the_shutdown_log_filter_drops_only_a_closed_comm():
    distributed = pytest.importorskip("distributed")
    import logging

    from sweep.engine.runner import _closed_comm_filter

    def record(exc):
        try:
            raise exc
        except Exception:
            return logging.LogRecord("tornado.application", logging.ERROR, __file__, 1,
                                     "Exception in callback", None, sys.exc_info())

    assert not _closed_comm_filter(record(distributed.comm.core.CommClosedError("Stream is closed")))
    assert _closed_comm_filter(record(ValueError("a real error")))
    assert _closed_comm_filter(logging.LogRecord("tornado.application", logging.ERROR, __file__, 1, "x", None, None))


def test_results_go_beside_the_spec_or_where_the_user_is(tmp_path, monkeypatch, capsys):
    """Without --out a result goes beside its spec file; where that folder is read-only, to the
    current directory, said once; this checkout's own specs keep their results in results/."""
    from sweep import cli

    spec = tmp_path / "lab" / "gel.toml"
    spec.parent.mkdir()
    spec.write_text("")
    assert cli.default_result(spec) == spec.parent / "gel.h5"
    assert cli.default_result(None) == cli.ROOT / "results" / "default_sweep.h5"
    assert cli.default_result(cli.ROOT / "specs" / "mr_bar.toml") == cli.ROOT / "results" / "mr_bar.h5"
    here = tmp_path / "here"
    here.mkdir()
    monkeypatch.chdir(here)
    monkeypatch.setattr(cli.os, "access", lambda path, mode: Path(path) != spec.parent)
    monkeypatch.setattr(cli, "_NOTED", set())
    assert cli.default_result(spec) == here / "gel.h5"
    assert cli.default_result(spec) == here / "gel.h5"
    err = capsys.readouterr().err
    assert err.count("is read-only") == 1 and str(here) in err
