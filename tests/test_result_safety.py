"""Result files under attack, with real processes: two runs on one file, Ctrl-C in every phase,
damaged bytes, stale temporaries. What a user sees (exit status, one message, no traceback)
and what the file holds afterwards (bit-identical to an undisturbed run) are both checked."""
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "tests" / "data" / "my_experiment"
#: about 3 s of grid (125 chunks) and 5 s of refinement on one core: long enough for a second
#: command (2 s to start) to meet each phase
SPEC = {"scene": str(EXAMPLE / "my_experiment.toml"), "model": "three_element", "chunk_size": 4,
        "form": "quasi_static", "metric": "max",    # Powell: a slower refinement than least squares
        "grid": {"E": {"log": [6e3, 2.4e4], "n": 100}, "nu": [0.3, 0.325, 0.35, 0.375, 0.4], "C_ela": [2e4],
                 "C_vis": [4e5]},
        "hypotheses": {"nx": 24, "ny": 10}, "refine": {"starts": 2, "maxfev": 400}}
#: every dataset a run writes but its timings (/points/seconds, and the chunk digests that cover
#: them): what "identical" compares
COMPARED = ["points/status", "points/reason", "points/n_steps", "points/dt", "sim/displacement_mm", "best",
            "refined", "errors", "chunks/done", "complete", "final_digest"]


def command(spec, out, *extra):
    return [sys.executable, str(ROOT / "run_sweep.py"), "run", str(spec), "--out", str(out), *extra]


def run(spec, out, *extra, env=None, timeout=300):
    return subprocess.run(command(spec, out, *extra), capture_output=True, text=True, timeout=timeout,
                          env=env)


def check(out):
    return subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), "check", str(out)], capture_output=True,
                          text=True, timeout=120)


def no_traceback(p):
    err = p.stderr if isinstance(p.stderr, str) else p.stderr.decode()
    assert "Traceback" not in err and "Exception ignored" not in err, err[-3000:]


def read_all(path):
    """{name: bytes} of every compared dataset (groups walked)."""
    out = {}
    with h5py.File(path, "r") as f:
        for name in COMPARED:
            obj = f[name]
            if isinstance(obj, h5py.Dataset):
                out[name] = np.asarray(obj[()]).tobytes()
            else:
                obj.visititems(lambda n, o: out.__setitem__(f"{name}/{n}", np.asarray(o[()]).tobytes())
                               if isinstance(o, h5py.Dataset) else None)
    return out


def assert_identical(a, b):
    ra, rb = read_all(a), read_all(b)
    assert ra.keys() == rb.keys()
    diff = [k for k in ra if ra[k] != rb[k]]
    assert not diff, f"{a} differs from {b} in {diff}"


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The spec file and an undisturbed run of it (1 job)."""
    d = tmp_path_factory.mktemp("reference")
    spec = d / "spec.json"
    spec.write_text(json.dumps(SPEC))
    p = run(spec, d / "ref.h5", "--jobs", "1", "--quiet")
    assert p.returncode == 0, p.stderr[-3000:]
    return spec, d / "ref.h5"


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
                                                ("refine", 1, 1), ("refine", 2, 2)])
def test_ctrl_c_stops_every_phase_with_the_resume_message(phase, jobs, presses, reference, tmp_path):
    spec, ref = reference
    out = tmp_path / "r.h5"
    proc = subprocess.Popen(command(spec, out, "--jobs", str(jobs), "--quiet"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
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
        raise AssertionError(f"Ctrl-C x{presses} in {phase} did not stop the run in 20 s")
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


# -- damage -------------------------------------------------------------------------------------

def _offset(path, name):
    with h5py.File(path, "r") as f:
        return f[name].id.get_offset(), f[name].id.get_storage_size()


def test_flipped_bytes_in_committed_data_are_found_and_recomputed(reference, tmp_path):
    spec, ref = reference
    out = tmp_path / "r.h5"
    shutil.copy(ref, out)
    off, size = _offset(out, "sim/displacement_mm")
    with h5py.File(out, "r") as f:
        row_bytes = size // f.attrs["n_points"]
        cs = int(f.attrs["chunk_size"])
    hit = [3, 17]                    # chunks whose first row gets a flipped byte
    with open(out, "r+b") as fh:
        for c in hit:
            fh.seek(off + c * cs * row_bytes + 5)
            b = fh.read(1)
            fh.seek(-1, 1)
            fh.write(bytes([b[0] ^ 0x40]))
    p = check(out)
    no_traceback(p)
    assert p.returncode == 4 and "2 damaged (chunks 3, 17)" in p.stdout, (p.stdout, p.stderr)
    again = run(spec, out, "--jobs", "1", "--quiet")
    no_traceback(again)
    assert again.returncode == 0 and "chunks 3, 17" in again.stderr and "recomputing" in again.stderr, again.stderr
    assert_identical(out, ref)
    assert check(out).returncode == 0


@pytest.mark.parametrize("damage", ["done_flag_without_data", "status_7", "best_fit_value", "measured"])
def test_damaged_flags_statuses_and_fits_are_found(damage, reference, tmp_path):
    spec, ref = reference
    out = tmp_path / "r.h5"
    shutil.copy(ref, out)
    with h5py.File(out, "r+", locking=False) as f:
        if damage == "done_flag_without_data":     # a chunk marked done that was never computed
            cs = int(f.attrs["chunk_size"])
            f["points/status"][5 * cs:6 * cs] = 0
            f["sim/displacement_mm"][5 * cs:6 * cs] = np.nan
            f["chunks/digest"][5] = b""
        elif damage == "status_7":
            f["points/status"][22] = 7
        elif damage == "best_fit_value":
            f["best/joint/rms_mm"][0] = 6e253
        else:
            f["markers/measured_mm"][0, 0, 0] += 1.0
    p = check(out)
    no_traceback(p)
    assert p.returncode == 4, (p.stdout, p.stderr)
    again = run(spec, out, "--jobs", "1", "--quiet")
    no_traceback(again)
    if damage == "measured":         # the data compared against: not recomputable, refused
        assert again.returncode == 2 and "measured markers" in again.stderr.strip().splitlines()[-1]
        return
    assert again.returncode == 0 and "warning:" in again.stderr, again.stderr
    assert_identical(out, ref)


def test_random_damage_anywhere_is_refused_or_repaired(reference, tmp_path):
    """Sixteen random 16-byte overwrites, in HDF5's metadata or in data: every resume either
    gives a file bit-identical to the undisturbed run or stops with one message and exit 2;
    `check` never gives a traceback."""
    spec, ref = reference
    size = ref.stat().st_size
    rng = random.Random(14)
    outcomes = []
    for i in range(16):
        out = tmp_path / f"r{i}.h5"
        shutil.copy(ref, out)
        with open(out, "r+b") as fh:
            # half of them in the first 4 kB, where the superblock, root group and B-trees live
            at = rng.randrange(0, 4096) if i % 2 == 0 else rng.randrange(0, size - 16)
            fh.seek(at)
            fh.write(bytes(rng.randrange(256) for _ in range(16)))
        c = check(out)
        no_traceback(c)
        assert c.returncode in (0, 2, 4), (c.returncode, c.stderr)
        p = run(spec, out, "--jobs", "1", "--quiet")
        no_traceback(p)
        assert p.returncode in (0, 2), (at, p.returncode, p.stderr[-2000:])
        if p.returncode == 2:
            lines = p.stderr.strip().splitlines()
            assert lines[-1].startswith("error: ") and str(out) in lines[-1], p.stderr
        else:
            assert_identical(out, ref)
        outcomes.append(p.returncode)
    assert 2 in outcomes          # metadata damage that cannot be repaired was met, and said so


# -- a run killed before its file existed ------------------------------------------------------

def test_a_stale_temporary_is_removed_and_resume_says_why(reference, tmp_path):
    spec, ref = reference
    out = tmp_path / "r.h5"
    (tmp_path / "r.h5.creating").write_bytes(b"half a file")
    p = run(spec, out, "--resume", "--quiet")
    no_traceback(p)
    line = p.stderr.strip().splitlines()[-1]
    assert p.returncode == 2 and "killed while creating it" in line and "without --resume" in line, p.stderr
    assert not (tmp_path / "r.h5.creating").exists()
    assert run(spec, out, "--jobs", "1", "--quiet").returncode == 0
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
