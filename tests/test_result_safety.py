"""Result files under attack, with real processes: two runs on one file, Ctrl-C in every phase, a full
disk. What a user sees (exit status, one message, no traceback) and what the file holds afterwards
(bit-identical to an undisturbed run) are both checked. Damaged bytes, flags and metadata:
test_result_damage.py, on a smaller sweep."""
import os
import shutil
import signal
import subprocess
import sys
import time

import h5py
import pytest

from resultfiles import (ROOT, assert_identical, check, command, experiment_spec, one_error_line,
                         reference_run, run)

pytestmark = pytest.mark.slow          # every test here runs sweeps (quick loop: -m 'not slow')

#: 125 chunks of grid and 8 capped refinements (2 starts x 4 targets, 40 evaluations each):
#: measured 16 s of grid and 13 s of refinement on one busy core (the refinement was 131 s with
#: 400 evaluations, the suite's largest cost): long enough for a second command (2-5 s to
#: start) to meet each phase
SPEC = experiment_spec(n_E=100, starts=2, maxfev=40)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The spec file and an undisturbed run of it (1 job)."""
    return reference_run(tmp_path_factory.mktemp("reference"), SPEC)


def phase_of(out):
    """'none' (no file yet), 'grid' (chunks pending), 'refine' (all chunks done, not complete) or
    'complete', read while a run writes it (HDF5's own lock off: the engine's lock guards writers)."""
    if not out.exists():
        return "none"
    try:
        with h5py.File(out, "r", locking=False) as f:
            done = f["chunks/done"][:]
            if int(f["complete"][()]) == 1:
                return "complete"
            return "refine" if done.all() else ("grid" if done.any() else "started")
    except (OSError, KeyError):
        return "none"


def wait_for(proc, out, phases, timeout=120):
    t0 = time.time()
    while time.time() - t0 < timeout:
        ph = phase_of(out)
        if ph in phases:
            return ph
        if proc.poll() is not None:
            raise AssertionError(f"the run ended (exit {proc.returncode}) before phase {phases}: "
                                 f"{proc.stderr.read()[-2000:]}")
        time.sleep(0.05)
    raise AssertionError(f"phase {phases} not reached in {timeout} s (last {phase_of(out)})")


def children(pid):
    psutil = pytest.importorskip("psutil")
    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.Error:
        return []


# -- one writer per result file ---------------------------------------------------------------

@pytest.mark.parametrize("hdf5_locking", ["TRUE", "FALSE"])
def test_a_second_run_is_refused_in_every_phase_of_the_first(hdf5_locking, reference, tmp_path):
    spec, ref = reference
    out = tmp_path / "r.h5"
    env = dict(os.environ, HDF5_USE_FILE_LOCKING=hdf5_locking)
    first = subprocess.Popen(command(spec, out, "--jobs", "1", "--quiet"), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=env)
    seen = []
    for phases in (("grid",), ("refine",)):
        seen.append(wait_for(first, out, phases))
        # all probes at once (each needs ~2 s to start): a second run, a second run resuming,
        # and readers, which are told too rather than given HDF5's "unable to lock file"
        probes = {"run": command(spec, out, "--jobs", "1", "--quiet"),
                  "resume": command(spec, out, "--jobs", "1", "--quiet", "--resume"),
                  "table": [sys.executable, str(ROOT / "run_sweep.py"), "table", str(out)],
                  "check": [sys.executable, str(ROOT / "run_sweep.py"), "check", str(out)]}
        procs = {k: subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
                 for k, c in probes.items()}
        for k, p in procs.items():
            _, err = p.communicate(timeout=120)
            assert "Traceback" not in err, err[-3000:]
            assert p.returncode == 2, (seen, k, err)
            if k in ("run", "resume"):
                assert "being written by another run" in err and f"pid {first.pid}" in err, err
            else:
                assert "being written by a run" in err, (k, err)
    assert first.wait(timeout=300) == 0, first.stderr.read()[-3000:]
    assert seen == ["grid", "refine"]
    assert not (tmp_path / "r.h5.lock").exists()
    assert_identical(out, ref)
    assert check(out).returncode == 0


# -- Ctrl-C, in every phase -------------------------------------------------------------------

@pytest.mark.parametrize("phase,jobs,presses", [("set-up", 1, 1), ("grid", 2, 1), ("grid", 2, 2),
                                                ("refine", 1, 1), ("refine", 2, 1),
                                                ("refine", 2, 2)])
def test_ctrl_c_stops_every_phase_with_the_resume_message(phase, jobs, presses, reference, tmp_path):
    spec, ref = reference
    out = tmp_path / "r.h5"
    # Ctrl-C as at a terminal: a test run started in the background (`cmd &` in a script) hands
    # its children SIGINT ignored, which a Python process keeps (and so does the engine)
    proc = subprocess.Popen(command(spec, out, "--jobs", str(jobs), "--quiet"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    if phase == "set-up":
        time.sleep(1.0)            # importing, validating: no file yet
        assert phase_of(out) == "none"
    else:
        wait_for(proc, out, (phase,))
    kids = children(proc.pid)
    t0 = time.time()
    for _ in range(presses):
        proc.send_signal(signal.SIGINT)
        time.sleep(0.05)
    try:
        rc = proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        err = proc.communicate()[1]
        raise AssertionError(f"Ctrl-C x{presses} in {phase} did not stop the run in 20 s: {err[-2000:]}")
    took = time.time() - t0
    err = proc.stderr.read()
    assert rc == 130, (rc, err[-3000:])
    assert "Traceback" not in err and "Exception ignored" not in err, err[-3000:]
    assert "interrupted" in err and ("resume" in err or "rerun" in err), err
    assert took < 10, f"stopping took {took:.1f} s"
    time.sleep(1.0)
    assert not [k for k in kids if k.is_running() and k.status() != "zombie"], "a worker outlived Ctrl-C"
    assert not (tmp_path / "r.h5.lock").exists() and not (tmp_path / "r.h5.creating").exists()
    again = run(spec, out, "--jobs", str(jobs), "--quiet")
    assert again.returncode == 0, again.stderr[-3000:]
    assert_identical(out, ref)


def test_a_file_being_written_is_refused_before_the_specs_checks(tmp_path, capsys):
    """The answer to a second run comes before its spec's seconds of mesh and step checks: a
    spec that would fail validation still gets the 'being written' refusal, and nothing is
    created."""
    import run_sweep
    from sweep.engine.filelock import ResultLock

    out = tmp_path / "x.h5"
    bad = tmp_path / "bad.toml"
    bad.write_text("not a spec")
    with ResultLock(out, argv=["first", "run"]):
        rc = run_sweep.main(["run", str(bad), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "being written by another run" in err[0] and "first run" in err[0], err
    assert not out.exists()


@pytest.fixture
def small_fs(tmp_path):
    """A tmpfs of 4 MB (skipped where it cannot be mounted)."""
    d = tmp_path / "fs"
    d.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(d)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    yield d
    subprocess.run(["umount", str(d)])


def test_no_room_for_the_result_file_is_one_line(reference, small_fs):
    """A file system too small for the result: one `error:` line (how much is needed, how much is
    free), exit 2, no traceback, no crash, nothing left there."""
    spec, _ = reference
    (small_fs / "filler").write_bytes(b"\0" * (3 << 20))         # 1 MB left: the result needs ~3.4
    out = small_fs / "r.h5"
    p = run(spec, out, "--jobs", "1", "--quiet")
    assert p.returncode == 2, (p.returncode, p.stderr[-3000:])
    one_error_line(p, out, "free")
    assert sorted(x.name for x in small_fs.iterdir()) == ["filler"]


def test_a_full_disk_at_the_figure_leaves_the_result_and_says_so(reference, small_fs, monkeypatch, capsys):
    """The result file is complete and intact when the disk fills as the figure is written: one
    `error:` line saying so (exit 5, as the CLI's docstring lists), no traceback, no half figure,
    the result untouched."""
    import run_sweep
    import sweep.engine.runner as runner

    spec, ref = reference
    out = small_fs / "r.h5"
    shutil.copy(ref, out)
    free = shutil.disk_usage(small_fs).free
    (small_fs / "filler").write_bytes(b"\0" * max(free - (16 << 10), 0))     # 16 kB left: no figure fits
    data = out.read_bytes()

    def finished(spec_, out_, **kw):          # the sweep ran (the copied file is its result)
        return dict(out=str(out_), n_points=spec_.n_points(), resumed=False, already_complete=False,
                    jit_seconds=0.0, grid_seconds=0.0, repaired_chunks=[], n_ok=500, n_unstable=0, n_rejected=0)

    monkeypatch.setattr(runner, "run_sweep", finished)
    rc = run_sweep.main(["run", str(spec), "--out", str(out), "--jobs", "1", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 5, err
    assert len(err) == 1 and err[0].startswith("error: ") and "complete and intact" in err[0] \
        and "figure" in err[0] and "No space left" in err[0], err
    assert "5" in run_sweep.__doc__.split("Exit codes:")[1].split("130")[0]
    assert sorted(x.name for x in small_fs.iterdir()) == ["filler", "r.h5"]
    assert out.read_bytes() == data
    # room again: the same command finds the result complete and draws the missing figure
    (small_fs / "filler").unlink()
    monkeypatch.setattr(runner, "run_sweep", lambda spec_, out_, **kw: dict(finished(spec_, out_),
                                                                             already_complete=True))
    rc = run_sweep.main(["run", str(spec), "--out", str(out), "--jobs", "1"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "drew its missing figure" in cap.out and out.with_suffix(".png").stat().st_size > 10_000
    assert out.read_bytes() == data
