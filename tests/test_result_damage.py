"""Damaged result files, with real processes: flipped bytes in data, flags and parameter columns,
random overwrites anywhere, damaged metadata, odd paths, a stale temporary. Every reader answers in
one message without a traceback; a resume gives a file bit-identical to the undisturbed run, or
refuses what cannot be recomputed. The sweep is small (25 chunks): the damage needs chunks and a
refinement to hit, not long phases (those: test_result_safety.py)."""
import os
import random
import shutil

import h5py
import numpy as np
import pytest

from resultfiles import (assert_identical, check, cli, experiment_spec, flip, no_traceback, offset,
                         one_error_line, reference_run, run)

pytestmark = pytest.mark.slow          # every test here runs sweeps (quick loop: -m 'not slow')

#: the my_experiment sweep of test_result_safety.py on a fifth of its moduli: 100 points in 25
#: chunks, and 4 capped refinements (1 start x 4 targets, 20 evaluations each)
SPEC = experiment_spec(n_E=20, starts=1, maxfev=20)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The spec file and an undisturbed run of it (1 job)."""
    return reference_run(tmp_path_factory.mktemp("reference"), SPEC)


def test_flipped_bytes_in_committed_data_are_found_and_recomputed(reference, tmp_path):
    spec, ref = reference
    out = tmp_path / "r.h5"
    shutil.copy(ref, out)
    off, size = offset(out, "sim/displacement_mm")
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


def test_a_flipped_bit_in_a_parameter_column_is_restored_from_the_spec(reference, tmp_path):
    """/points/E of chunk 7 read as another modulus: `check` finds it, a resume recomputes the chunk
    at the grid's true E and writes that E back (never digests the damaged value), and the file is
    then bit-identical to the undisturbed run, /points/E included."""
    spec, ref = reference
    out = tmp_path / "r.h5"
    shutil.copy(ref, out)
    with h5py.File(out, "r") as f:
        cs = int(f.attrs["chunk_size"])
        true_e = f["points/E"][7 * cs + 1]
    flip(out, "points/E", 7 * cs + 1, 6, 0x10)            # an exponent bit: E doubled or halved
    with h5py.File(out, "r") as f:
        assert f["points/E"][7 * cs + 1] in (2 * true_e, true_e / 2)
    p = check(out)
    no_traceback(p)
    assert p.returncode == 4 and "1 damaged (chunks 7)" in p.stdout, (p.stdout, p.stderr)
    again = run(spec, out, "--jobs", "1", "--quiet", "--resume")
    no_traceback(again)
    assert again.returncode == 0 and "chunks 7" in again.stderr, again.stderr
    assert_identical(out, ref)
    with h5py.File(out, "r") as f, h5py.File(ref, "r") as g:
        assert f["points/E"][:].tobytes() == g["points/E"][:].tobytes()
    assert check(out).returncode == 0


def test_every_flipped_bit_of_a_done_flag_is_found(reference, tmp_path):
    """A finished file: each of the 8 single-bit flips of one done byte is damage `verify` names
    (the chunk is then recomputed by a resume), never 'all match'."""
    from sweep.engine.storage import verify

    _, ref = reference
    off, _ = offset(ref, "chunks/done")
    for bit in range(8):
        out = tmp_path / f"b{bit}.h5"
        shutil.copy(ref, out)
        with open(out, "r+b") as fh:
            fh.seek(off + 3)
            b = fh.read(1)
            fh.seek(-1, 1)
            fh.write(bytes([b[0] ^ (1 << bit)]))
        rep = verify(out)
        assert rep["damaged"] == [3] and rep["flag_damaged"] == [3], (bit, rep)


def test_damaged_done_flags_are_reported_and_a_resume_restores_the_file(reference, tmp_path):
    """One done flag cleared, one set to 0x41, in a finished file: `check` says DAMAGED naming both
    (exit 4), a resume recomputes those chunks and gives the undisturbed file bit for bit."""
    spec, ref = reference
    out = tmp_path / "r.h5"
    shutil.copy(ref, out)
    off, _ = offset(out, "chunks/done")
    with open(out, "r+b") as fh:
        for c, v in ((5, 0), (9, 0x41)):
            fh.seek(off + c)
            fh.write(bytes([v]))
    p = check(out)
    no_traceback(p)
    assert p.returncode == 4 and "2 damaged (chunks 5, 9)" in p.stdout, (p.stdout, p.stderr)
    assert "done flag of chunks 5, 9" in p.stdout, p.stdout
    again = run(spec, out, "--jobs", "1", "--quiet", "--resume")
    no_traceback(again)
    assert again.returncode == 0 and "chunks 5, 9" in again.stderr and "done flag" in again.stderr, again.stderr
    assert_identical(out, ref)
    assert check(out).returncode == 0


def _damage_metadata(kind, path):
    if kind == "spec_byte":                  # one byte of the stored spec, in the raw file
        data = bytearray(path.read_bytes())
        at = data.find(b'"grid_values"')
        assert at > 0
        data[at + 3] ^= 0x01
        path.write_bytes(bytes(data))
        return "attributes"
    if kind == "only_format":                # the format attributes and complete = 1, nothing else
        path.unlink()
        with h5py.File(path, "w") as f:
            f.attrs["format"] = "rheosweep-results"
            f.attrs["format_version"] = 4
            f.create_dataset("complete", data=np.int8(1))
        return "missing"
    with h5py.File(path, "r+") as f:
        if kind == "spec_not_json":
            f.attrs["spec_json"] = "{not json"
            return "attributes"
        if kind == "no_labels":
            del f["markers/labels"]
            return "/markers/labels"
        if kind == "no_refined":
            del f["refined"]
            return "/refined"
        if kind == "no_status":
            del f["points/status"]
            return "/points/status"
    raise ValueError(kind)


@pytest.mark.parametrize("kind", ["spec_byte", "only_format", "spec_not_json", "no_labels", "no_refined",
                                  "no_status"])
def test_damaged_metadata_is_one_line_from_every_reader(kind, reference, tmp_path):
    """`check` says damaged (exit 4) or unreadable (exit 2); `table`, `verdict`, `analyze` each say in
    one `error:` line which file and which part, exit 2, no traceback, and write nothing."""
    _, ref = reference
    out = tmp_path / "r.h5"
    shutil.copy(ref, out)
    part = _damage_metadata(kind, out)
    before = out.read_bytes()
    c = check(out)
    no_traceback(c)
    assert c.returncode in (2, 4), (c.returncode, c.stdout, c.stderr)
    if c.returncode == 2:
        one_error_line(c, out)
    else:
        assert "DAMAGED" in c.stdout, c.stdout
    for cmd in ("table", "verdict", "analyze"):
        p = cli(cmd, out)
        assert p.returncode == 2, (cmd, p.returncode, p.stdout, p.stderr)
        line = one_error_line(p, out, part)
        assert "check" in line, line
    assert out.read_bytes() == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["r.h5"]      # no report folder, no lock left


@pytest.mark.parametrize("odd", ["result_fifo", "result_dir", "lock_fifo", "lock_dir", "creating_dir",
                                 "creating_fifo"])
def test_odd_result_paths_are_one_line_and_never_hang(odd, reference, tmp_path):
    """A result path, its .lock or its .creating that is a FIFO or a directory: `check`, `table`,
    `verdict`, `analyze` and `run --resume` each answer in one `error:` line naming it, within their
    timeout, exit 2, and leave everything as it was (the FIFO still a FIFO, the file unchanged)."""
    spec, ref = reference
    out = tmp_path / "r.h5"
    what, kind = odd.split("_")
    target = {"result": out, "lock": tmp_path / "r.h5.lock", "creating": tmp_path / "r.h5.creating"}[what]
    if what != "result":
        shutil.copy(ref, out)
    if kind == "fifo":
        os.mkfifo(target)
    else:
        target.mkdir()
    before = sorted(x.name for x in tmp_path.iterdir())
    data = out.read_bytes() if what != "result" else None
    for args in (["check", out], ["table", out], ["verdict", out], ["analyze", out],
                 ["run", spec, "--out", out, "--resume", "--jobs", "1", "--quiet"]):
        p = cli(*args, timeout=120 if args[0] == "run" else 60)
        assert p.returncode == 2, (args[0], p.returncode, p.stdout, p.stderr)
        one_error_line(p, target.name)
        assert sorted(x.name for x in tmp_path.iterdir()) == before, args[0]
        assert (target.is_fifo() if kind == "fifo" else target.is_dir()), args[0]
        if data is not None:
            assert out.read_bytes() == data, args[0]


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
