"""What the result-file tests share: the CLI as a process, the datasets compared, byte damage.

Used by test_result_safety.py (two runs, Ctrl-C, full disks: a sweep with long phases) and
test_result_damage.py (damaged bytes, flags, metadata, odd paths: a smaller sweep)."""
import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "tests" / "data" / "my_experiment"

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


def experiment_spec(n_E: int, starts: int, maxfev: int) -> dict:
    """The worked lab example's three-element sweep over ``n_E`` moduli x 5 Poisson ratios in
    chunks of 4 points, its refinement capped at ``starts`` x ``maxfev`` (metric max: Powell,
    a slower refinement than least squares)."""
    return {"scene": str(EXAMPLE / "my_experiment.toml"), "model": "three_element", "chunk_size": 4,
            "form": "quasi_static", "metric": "max",
            "grid": {"E": {"log": [6e3, 2.4e4], "n": n_E}, "nu": [0.3, 0.325, 0.35, 0.375, 0.4],
                     "C_ela": [2e4], "C_vis": [4e5]},
            "hypotheses": {"nx": 24, "ny": 10}, "refine": {"starts": starts, "maxfev": maxfev}}


def reference_run(d: Path, spec: dict):
    """(spec file, an undisturbed run of it with 1 job) in folder ``d``."""
    path = d / "spec.json"
    path.write_text(json.dumps(spec))
    p = run(path, d / "ref.h5", "--jobs", "1", "--quiet")
    assert p.returncode == 0, p.stderr[-3000:]
    return path, d / "ref.h5"


def offset(path, name):
    with h5py.File(path, "r") as f:
        return f[name].id.get_offset(), f[name].id.get_storage_size()


def cli(*args, timeout=60):
    """A command of run_sweep.py; a hang is a failure (never waited for past ``timeout``)."""
    try:
        return subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), *map(str, args)], capture_output=True,
                              text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"run_sweep.py {' '.join(map(str, args))} hung ({timeout} s)") from None


def one_error_line(p, *names):
    """Exactly one line on stderr, ``error: ...``, naming each of ``names``; no traceback."""
    no_traceback(p)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), p.stderr
    for n in names:
        assert str(n) in lines[0], (n, lines[0])
    return lines[0]


def flip(path, name, row, byte, mask):
    """XOR one byte of row ``row`` of dataset ``name``, in the file's raw bytes."""
    off, size = offset(path, name)
    with h5py.File(path, "r") as f:
        row_bytes = size // f[name].shape[0]
    with open(path, "r+b") as fh:
        fh.seek(off + row * row_bytes + byte)
        b = fh.read(1)
        fh.seek(-1, 1)
        fh.write(bytes([b[0] ^ mask]))
