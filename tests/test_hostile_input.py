"""Hostile and malformed input: one line naming the field or path, exit 2, before any work.

Every case goes through the command line's own entry point (``run_sweep.main``) in this
process, so that a case costs milliseconds: what is asserted is what a user sees —
exit status 2, an ``error:`` line on stderr naming the field, no traceback (``main``
returns instead of raising) and nothing written in the output folder. A handful of the
cases are also run as real processes (``test_hostile_cases_as_processes``).
"""
import json
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import run_sweep  # noqa: E402

#: a valid, small spec (checked by test_the_base_spec_is_valid): every case breaks one thing
BASE = {"name": "hostile", "scene": "ultrasonic", "model": "elastic", "form": "quasi_static",
        "trials": [1, 2], "markers": [1, 2, 3], "top_k": 3, "chunk_size": 16,
        "grid": {"E": {"log": [4e3, 3.2e4], "n": 3}, "nu": [0.3, 0.4], "offset_mm": [-1.0, 0.0, 1.0]},
        "hypotheses": {"nx": 12, "ny": 5, "floor": "sliding"}, "refine": {"starts": 1, "maxfev": 10}}


def _with(**changes):
    spec = json.loads(json.dumps(BASE))
    for path, value in changes.items():
        node, keys = spec, path.split("__")
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
    return json.dumps(spec, allow_nan=True)


def _toml(text):
    """A TOML spec: the base's scene and model with ``text`` for the rest."""
    return ('scene = "ultrasonic"\nmodel = "elastic"\nform = "quasi_static"\nrefine = false\n' + text)


GRID_T = '[grid]\nE = 1e4\nnu = 0.3\n[hypotheses]\nnx = 12\nny = 5\n'
_rng = random.Random(20261215)

#: (id, file suffix, content (str or bytes), words the error line must contain)
CASES = [
    ("random_bytes", ".toml", bytes(_rng.randrange(256) for _ in range(600)), ["spec file", "UTF-8"]),
    ("deep_json", ".json", "[" * 100_000 + "]" * 100_000, ["spec file", "nest"]),
    ("deep_toml", ".toml", "a = " + "[" * 100_000 + "]" * 100_000 + "\n", ["spec file", "nest"]),
    ("deep_toml_tables", ".toml", "a = " + "{b = " * 50_000 + "1" + "}" * 50_000 + "\n", ["spec file", "nest"]),
    ("deep_dotted_quoted", ".toml", ".".join(['"a"'] * 40_000) + " = 1\n", ["spec file", "nest"]),
    ("deep_dotted_inline", ".toml", "x = {" + ".".join(["a"] * 40_000) + " = 1}\n", ["spec file", "nest"]),
    # strings that never close, escaped quotes: the nesting scan stays linear (this was quadratic)
    ("unclosed_strings", ".toml", '"a\\' * 1_000_000, ["spec file"]),
    ("scene_list", ".json", _with(scene=[]), ["scene"]),
    ("model_table", ".json", _with(model={"a": 1}), ["model"]),
    ("form_list", ".json", _with(form=["auto"]), ["form"]),
    ("metric_table", ".json", _with(metric={"rms": 1}), ["metric"]),
    ("integration_number", ".json", _with(time_integration=4), ["time_integration"]),
    ("trials_nested", ".json", _with(trials=[[1]]), ["trials"]),
    ("trials_floats", ".json", _with(trials=[1.0, 2.0]), ["trials"]),
    ("trials_bool", ".json", _with(trials=[True]), ["trials"]),
    ("trials_repeated", ".json", _with(trials=[1, 1]), ["trials"]),
    ("markers_repeated", ".json", _with(markers=[1, 1, 2]), ["markers"]),
    ("top_k_bool", ".json", _with(top_k=True), ["top_k"]),
    ("chunk_bool", ".json", _with(chunk_size=True), ["chunk_size"]),
    ("max_steps_float", ".json", _with(max_steps=1e5), ["max_steps"]),
    ("dt_fraction_bool", ".json", _with(dt_fraction=True), ["dt_fraction"]),
    ("time_error_bool", ".json", _with(time_error_mm=True), ["time_error_mm"]),
    ("time_error_negative", ".json", _with(time_error_mm=-0.01), ["time_error_mm"]),
    ("dt_fraction_nan", ".json", _with(dt_fraction=float("nan")), ["NaN"]),
    ("wrapping_product", ".json", _with(grid={"E": {"log": [1e3, 1e5], "n": 65536},
                                             "nu": {"lin": [0.1, 0.4], "n": 65536},
                                             "offset_mm": {"lin": [-1, 1], "n": 65536},
                                             "marker_height_mm": {"lin": [5, 15], "n": 65536}}),
     ["grid", "points", "50,000,000"]),
    ("huge_axis", ".json", _with(grid__E={"log": [1e3, 1e5], "n": 1_000_000_000}), ["grid", "points"]),
    ("just_over_limit", ".json", _with(grid__E={"log": [1e3, 1e5], "n": 60_000_000}), ["grid", "points"]),
    ("huge_list_product", ".json", _with(grid__E=[1e3 + i for i in range(4000)],
                                        grid__offset_mm=[i / 1e3 for i in range(4000)],
                                        grid__marker_height_mm=[5 + i / 1e3 for i in range(4000)]),
     ["grid", "points"]),
    ("offset_bool", ".json", _with(grid__offset_mm=[True]), ["grid.offset_mm"]),
    ("n_bool", ".json", _with(grid__E={"log": [1e3, 1e5], "n": True}), ["grid.E.n"]),
    ("n_string", ".json", _with(grid__E={"log": [1e3, 1e5], "n": "3"}), ["grid.E.n", "'3'"]),
    ("range_bool", ".json", _with(grid__E={"log": [True, 1e5], "n": 3}), ["grid.E"]),
    ("E_string", ".json", _with(grid__E="1e4"), ["grid.E"]),
    ("push_depth_bool", ".json", _with(hypotheses__push_depth_mm=True), ["push_depth_mm"]),
    ("nx_fraction", ".json", _with(hypotheses__nx=24.5), ["nx"]),
    ("nx_string", ".json", _with(hypotheses__nx="24"), ["nx"]),
    ("floor_number", ".json", _with(hypotheses__floor=1), ["floor"]),
    ("hypotheses_list", ".json", _with(hypotheses=[1]), ["hypotheses"]),
    ("duplicate_keys", ".json", _with()[:-1] + ', "model": "maxwell"}', ["duplicate", "model"]),
    ("json_nan", ".json", _with(grid__E=[float("nan")]), ["NaN"]),
    ("huge_name", ".json", _with(name="x" * 5_000_000), ["name", "characters"]),
    ("name_nul", ".json", _with(name="a\x00b"), ["name"]),
    ("name_surrogate", ".json", _with(name="SURROGATE").replace('"SURROGATE"', '"\\ud800"'), ["name"]),
    ("scene_nul", ".json", _with(scene="ultra\x00sonic"), ["scene"]),
    ("scene_long", ".json", _with(scene="s" * 100_000), ["scene"]),
    ("scene_missing_file", ".json", _with(scene="no/such/scene.toml"), ["scene", "does not exist"]),
    ("null_value", ".json", _with(top_k=None), ["top_k", "null"]),
    ("E_absurd", ".json", _with(grid__E=[1e4, 2.0 ** 70]), ["grid.E"]),
    ("offset_same_number", ".json", _with(grid__offset_mm=[-1, -1.0]), ["grid.offset_mm", "repeated"]),
    ("unknown_field_huge", ".json", _with(**{"k" * 100_000: 1}), ["unknown spec fields"]),
    ("name_number", ".json", _with(name=3), ["name"]),
    ("offset_far", ".json", _with(grid__offset_mm=[-1e308, 1e308]), ["grid.offset_mm"]),
    ("offset_inf", ".json", _with(grid__offset_mm=[12345.0]).replace("12345.0", "1e400"), ["grid.offset_mm"]),
    ("refine_bool_starts", ".json", _with(refine={"starts": True, "maxfev": 10}), ["refine"]),
    ("refine_list", ".json", _with(refine=[1]), ["refine"]),
    ("grid_list", ".json", _with(grid=[1, 2]), ["grid"]),
    ("toml_malformed", ".toml", _toml("[grid\nE = 1\n"), ["spec file", "malformed"]),
    ("toml_datetime", ".toml", _toml("dt_fraction = 1979-05-27\n" + GRID_T), ["dt_fraction"]),
    ("toml_bool_nx", ".toml", _toml('[grid]\nE = 1e4\nnu = 0.3\n[hypotheses]\nnx = true\nny = 5\n'), ["nx"]),
    ("empty_file", ".toml", "", ["spec file", "empty"]),
    ("top_level_list", ".json", "[1, 2]", ["top level"]),
]


def run_main(argv, capsys):
    """``run_sweep.main(argv)`` as the process would: its exit status and stderr; any
    exception escaping ``main`` (a traceback for the user) fails the test."""
    try:
        rc = run_sweep.main([str(a) for a in argv])
    except SystemExit as exc:       # argparse's own refusals
        rc = exc.code
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def assert_refused(rc, err, words, out_dir):
    lines = err.strip().splitlines()
    assert rc == 2, (rc, err[-1000:])
    assert len(lines) == 1 and lines[0].startswith("error: "), err[-2000:]
    assert len(lines[0]) < 2000, "the message echoes its input"
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert not any(out_dir.iterdir()), sorted(out_dir.iterdir())


def test_the_base_spec_is_valid():
    from sweep.engine.spec import validate_spec

    assert validate_spec(json.loads(_with())).n_points() == 18


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_hostile_spec_is_one_line_and_exit_2(case, tmp_path, capsys):
    name, suffix, content, words = case
    spec = tmp_path / f"spec{suffix}"
    (spec.write_bytes if isinstance(content, bytes) else spec.write_text)(content)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    rc, _, err = run_main(["run", spec, "--out", out_dir / "r.h5", "--jobs", "1", "--quiet"], capsys)
    assert_refused(rc, err, words, out_dir)


#: values no field of a spec accepts (JSON null, booleans, containers where a scalar goes and
#: scalars where a container goes, control characters, astronomically large numbers)
HOSTILE_VALUES = [None, True, False, [], [[1]], {"a": 1}, "\x00", "x" * 100_000, 2 ** 70, -1e308, 1e308]


def _paths(node, prefix=()):
    """Every position in a parsed spec: (path of keys/indices)."""
    yield prefix
    children = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in children:
        yield from _paths(v, prefix + (k,))


@pytest.mark.parametrize("seed", range(60))
def test_random_mutation_of_a_valid_spec_is_refused(seed, tmp_path, capsys):
    rng = random.Random(seed)
    spec = json.loads(_with())
    paths = [p for p in _paths(spec) if p and p[0] != "name"]   # any name that is text is valid
    path = rng.choice(paths)
    value = rng.choice(HOSTILE_VALUES)
    node = spec
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    f = tmp_path / "spec.json"
    f.write_text(json.dumps(spec))
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    rc, _, err = run_main(["run", f, "--out", out_dir / "r.h5", "--jobs", "1", "--quiet"], capsys)
    assert_refused(rc, err, [], out_dir)


@pytest.mark.parametrize("seed", range(30))
def test_random_bytes_are_refused(seed, tmp_path, capsys):
    rng = random.Random(1000 + seed)
    f = tmp_path / ("spec" + rng.choice([".toml", ".json", ""]))
    f.write_bytes(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 4000))))
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    rc, _, err = run_main(["run", f, "--out", out_dir / "r.h5", "--jobs", "1", "--quiet"], capsys)
    assert_refused(rc, err, ["spec file"], out_dir)


def test_random_edits_of_a_spec_text_are_refused_or_valid(tmp_path):
    """Byte edits of a TOML spec may leave it valid (a digit changed): each edit is either
    refused with a SpecError or gives a spec that validates; nothing else escapes."""
    from sweep.engine.spec import SpecError, load_spec_file

    text = _toml('trials = [1, 2]\nmarkers = [1, 2, 3]\ntop_k = 3\n[grid]\nE = {log = [4e3, 3.2e4], n = 3}\n'
                 'nu = [0.3, 0.4]\noffset_mm = [-1.0, 0.0, 1.0]\n[hypotheses]\nnx = 12\nny = 5\n')
    rng = random.Random(7)
    refused = 0
    for i in range(150):
        b = bytearray(text.encode())
        for _ in range(rng.randrange(1, 4)):
            j = rng.randrange(len(b))
            op = rng.randrange(3)
            if op == 0:
                b[j] = rng.randrange(256)
            elif op == 1:
                del b[j]
            else:
                b.insert(j, rng.choice(b"[]{}=,.\"'\n0123456789-e"))
        f = tmp_path / f"s{i}.toml"
        f.write_bytes(bytes(b))
        try:
            load_spec_file(f)
        except SpecError as exc:
            refused += 1
            assert "\n" not in str(exc) and len(str(exc)) < 2000
    assert refused > 100, refused


@pytest.fixture(scope="module")
def unwritable_places(tmp_path_factory):
    """Folders no result can be written in: a read-only filesystem and an immutable folder
    (both need root; cases that cannot be set up here are skipped), /proc and /sys."""
    base = tmp_path_factory.mktemp("places")
    places = {"proc": Path("/proc/rheosweep.h5"), "proc_deep": Path("/proc/self/none/r.h5"),
              "sys": Path("/sys/rheosweep.h5"), "device": Path("/dev/null")}
    (base / "a_file").write_text("")
    places["under_a_file"] = base / "a_file" / "r.h5"
    ro = base / "ro"
    ro.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(ro)],
                             capture_output=True).returncode == 0
    if mounted:
        places["read_only_fs"] = ro / "r.h5"
    imm = base / "immutable"
    imm.mkdir()
    immutable = subprocess.run(["chattr", "+i", str(imm)], capture_output=True).returncode == 0
    if immutable:
        places["immutable_dir"] = imm / "r.h5"
    yield places
    if mounted:
        subprocess.run(["umount", str(ro)])
    if immutable:
        subprocess.run(["chattr", "-i", str(imm)])


@pytest.mark.parametrize("place", ["proc", "proc_deep", "sys", "device", "under_a_file", "read_only_fs",
                                   "immutable_dir"])
def test_unwritable_out_is_one_line_and_exit_2(place, unwritable_places, tmp_path, capsys):
    if place not in unwritable_places:
        pytest.skip(f"{place} cannot be set up on this machine (needs root)")
    out = unwritable_places[place]
    spec = tmp_path / "spec.json"
    spec.write_text(_with())
    rc, _, err = run_main(["run", spec, "--out", out, "--jobs", "1", "--quiet"], capsys)
    (tmp_path / "nothing").mkdir()
    assert_refused(rc, err, ["--out", str(out)], tmp_path / "nothing")
    assert not out.exists() or place == "device"


@pytest.mark.parametrize("case", ["random_bytes", "deep_json", "trials_floats", "huge_axis", "name_surrogate"])
def test_hostile_cases_as_processes(case, tmp_path):
    """The same refusals from a real process: exit 2, one line, no traceback."""
    name, suffix, content, words = next(c for c in CASES if c[0] == case)
    spec = tmp_path / f"spec{suffix}"
    (spec.write_bytes if isinstance(content, bytes) else spec.write_text)(content)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    p = subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), "run", str(spec), "--out",
                        str(out_dir / "r.h5")], capture_output=True, text=True, timeout=120)
    assert "Traceback" not in p.stderr, p.stderr[-3000:]
    assert_refused(p.returncode, p.stderr, words, out_dir)


# -- scene files and the files they name ----------------------------------------------------------
SCENES = ROOT / "sweep" / "scenes"
MY = ROOT / "tests" / "data" / "my_experiment"
#: a one-point spec of the scene file beside it (cheap, should a case run after all)
SCENE_SPEC = ('scene = "scene.toml"\nmodel = "elastic"\nform = "quasi_static"\nrefine = false\n'
              '[grid]\nE = 1e4\nnu = 0.3\n')
BIG = "1" + "0" * 400         # an integer literal beyond every float (TOML and JSON allow it)


def _scene_case(folder, scene_text, files):
    """scene.toml and the files it names, with a one-point spec beside them."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "scene.toml").write_text(scene_text)
    for name, content in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(content) if isinstance(content, bytes) else (folder / name).write_text(content)
    (folder / "spec.toml").write_text(SCENE_SPEC)
    return folder / "spec.toml"


def _ultrasonic_3d(old=None, new=None):
    text = (SCENES / "ultrasonic_3d.toml").read_text()
    if old is not None:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    files = {"data/ultrasonic_markers.csv": (SCENES / "data" / "ultrasonic_markers.csv").read_text(),
             "data/paper_reported.csv": (SCENES / "data" / "paper_reported.csv").read_text()}
    return text, files


def _my(old=None, new=None, csv=None):
    text = (MY / "my_experiment.toml").read_text()
    if old is not None:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    return text, {"markers.csv": csv if csv is not None else (MY / "markers.csv").read_text()}


_CSV = (MY / "markers.csv").read_text()
_CSV_ROW = next(ln for ln in _CSV.splitlines() if ln and not ln.startswith("#") and ln[0].isdigit())
_PUB = (SCENES / "data" / "paper_reported.csv").read_text()

#: (id, (scene text, files), words the error line must contain): the later fields (3D objects,
#: mesh files, marker and published files) get the same treatment as the spec's
SCENE_CASES = [
    ("width_bigint", _my("width_mm = 60.0", f"width_mm = {BIG}"), ["object.width_mm", "digits"]),
    ("width_1e308", _my("width_mm = 60.0", "width_mm = 1e308"), ["object.width_mm"]),
    ("depth_1e308", _ultrasonic_3d("depth_mm = 75.0", "depth_mm = 1e308"), ["object.depth_mm"]),
    ("depth_bigint", _ultrasonic_3d("depth_mm = 75.0", f"depth_mm = {BIG}"), ["object.depth_mm"]),
    ("deep_array", _my("width_mm = 60.0", "width_mm = " + "[" * 100_000 + "]" * 100_000), ["scene file", "nest"]),
    ("deep_inline", _my("width_mm = 60.0", "width_mm = " + "{a = " * 50_000 + "1" + "}" * 50_000),
     ["scene file", "nest"]),
    ("deep_500", _my("width_mm = 60.0", "width_mm = " + "[" * 500 + "]" * 500), ["scene file", "nest"]),
    ("deep_dotted", _my("width_mm = 60.0", "width_mm = 60.0\n" + ".".join(["a"] * 100_000) + " = 1"),
     ["scene file", "nest"]),
    ("nx_fraction", _my("height_mm = 25.0", "height_mm = 25.0\nnx = 24.5"), ["object.nx", "whole number"]),
    ("nx_text", _my("height_mm = 25.0", 'height_mm = 25.0\nnx = "24"'), ["object.nx"]),
    ("nx_huge", _my("height_mm = 25.0", "height_mm = 25.0\nnx = 100000"), ["object.nx"]),
    ("nz_huge", _ultrasonic_3d("depth_mm = 75.0", "depth_mm = 75.0\nnz = 100000"), ["object.nz"]),
    ("box_400_cubed", _ultrasonic_3d("depth_mm = 75.0", "depth_mm = 75.0\nnx = 400\nny = 400\nnz = 400"),
     ["object.nx/ny/nz", "nodes"]),
    ("levels_huge", _ultrasonic_3d("mesh_levels = [[6, 2, 6], [12, 4, 12], [24, 8, 24]]",
                                   "mesh_levels = [[60, 20, 60], [120, 40, 120], [240, 80, 240]]"),
     ["object.mesh_levels", "nodes"]),
    ("nx_bounds_wide", (lambda t: (t[0] + "\n[hypotheses.cells]\ndefault = 100000\nbounds = [1, 1e9]\n", t[1]))(
        _ultrasonic_3d("depth_mm = 75.0", 'depth_mm = 75.0\nnx = {hypothesis = "cells"}')), ["nodes"]),
    ("reading_step_bigint", _my("reading_step_mm = 0.5", f"reading_step_mm = {BIG}"), ["reading_step_mm"]),
    ("markers_file_long", _my('file = "markers.csv"', 'file = "' + "a" * 5000 + '.csv"'), ["markers.file"]),
    ("markers_file_dir", _my('file = "markers.csv"', 'file = "."'), ["markers.file", "directory"]),
    ("markers_file_dev", _my('file = "markers.csv"', 'file = "/dev/zero"'), ["markers.file", "not a regular"]),
    ("markers_file_number", _my('file = "markers.csv"', "file = 3"), ["markers.file"]),
    ("csv_huge_field", _my(csv=_CSV + _CSV_ROW + "," + "9" * 200_000 + "\n"), ["marker file"]),
    ("csv_huge_quoted", _my(csv=_CSV + '"' + "1" * 200_000 + '",1,0,1,1\n'), ["marker file"]),
    ("csv_nul_frame", _my(csv=_CSV.replace(_CSV_ROW, _CSV_ROW + ",a\x00b", 1).replace(
        _CSV.splitlines()[next(i for i, ln in enumerate(_CSV.splitlines()) if not ln.startswith("#"))],
        _CSV.splitlines()[next(i for i, ln in enumerate(_CSV.splitlines()) if not ln.startswith("#"))]
        + ",frame_name", 1)), ["marker file"]),
    ("csv_bytes", (lambda t: (t[0], {"markers.csv": bytes(range(256)) * 10}))(_my()), ["markers.file", "UTF-8"]),
    ("published_file_number", _ultrasonic_3d('file = "data/paper_reported.csv"', "file = 1"), ["published.file"]),
    ("published_trial_bool", _ultrasonic_3d("trial = 1", "trial = true"), ["published", "trial"]),
    ("published_short_row", (lambda t: (t[0], dict(t[1], **{"data/paper_reported.csv": _PUB + "1,2,1.0\n"})))(
        _ultrasonic_3d()), ["published.file"]),
    ("published_nan", (lambda t: (t[0], dict(t[1], **{"data/paper_reported.csv": _PUB.replace(
        _PUB.strip().splitlines()[-1], ",".join(_PUB.strip().splitlines()[-1].split(",")[:2] + ["nan", "0.5"]))})))(
        _ultrasonic_3d()), ["published.file", "finite"]),
]


def test_the_scene_bases_are_valid(tmp_path, capsys):
    for name, (text, files) in (("my", _my()), ("us3d", _ultrasonic_3d())):
        _scene_case(tmp_path / name, text, files)
        rc, out, err = run_main(["scenes", tmp_path / name / "scene.toml"], capsys)
        assert rc == 0, err


def run_and_scenes_refuse(tmp_path, text, files, words, capsys):
    """A scene file (and its files) refused by ``run`` of a one-point spec and by ``scenes``
    alike (:func:`assert_refused`); their error lines."""
    spec = _scene_case(tmp_path / "case", text, files)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    rc, _, err_run = run_main(["run", spec, "--out", out_dir / "r.h5", "--jobs", "1", "--quiet"], capsys)
    assert_refused(rc, err_run, words, out_dir)
    rc, _, err_scenes = run_main(["scenes", tmp_path / "case" / "scene.toml"], capsys)
    assert_refused(rc, err_scenes, words, out_dir)
    return err_run, err_scenes


@pytest.mark.parametrize("case", SCENE_CASES, ids=[c[0] for c in SCENE_CASES])
def test_hostile_scene_file_is_one_line_and_exit_2(case, tmp_path, capsys):
    name, (text, files), words = case
    run_and_scenes_refuse(tmp_path, text, files, words, capsys)


@pytest.mark.parametrize("grid_or_hyp", [
    {"hypotheses": {"nx": 400, "ny": 400, "nz": 400}},
    {"hypotheses": {"nx": 200, "ny": 100}, "grid": {"nz": [2, 200]}},
    {"hypotheses": {"nx": BIG}},
    {"grid": {"E": {"log": [1e3, 1e4], "n": BIG}}},
])
def test_hostile_3d_spec_values_are_refused_before_any_mesh_is_built(grid_or_hyp, tmp_path, capsys):
    """Meshes are counted before they are built (a 400^3 box would take tens of GB), and integers
    beyond floats are refused by name, in a spec of a 3D scene."""
    spec = {"scene": "ultrasonic_3d", "model": "elastic", "form": "quasi_static", "refine": False,
            "grid": dict({"E": 1e4, "nu": 0.3}, **grid_or_hyp.get("grid", {})),
            "hypotheses": grid_or_hyp.get("hypotheses", {})}
    f = tmp_path / "spec.json"
    f.write_text(json.dumps(spec).replace(f'"{BIG}"', BIG))
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    rc, _, err = run_main(["run", f, "--out", out_dir / "r.h5", "--jobs", "1", "--quiet"], capsys)
    assert_refused(rc, err, [], out_dir)
    assert "nodes" in err or "digits" in err


#: values no scene field accepts
SCENE_HOSTILE = ["true", "1e308", "-1e308", BIG, "nan", "inf", '"x"', "[]", "{}", '"' + "x" * 5000 + '"', "-1",
                 "[[1, 2], [3]]", "{hypothesis = \"nope\"}"]


@pytest.mark.parametrize("seed", range(40))
def test_random_value_edits_of_a_scene_file_are_refused_or_valid(seed, tmp_path, capsys):
    """A random ``key = value`` line of a valid 2D or 3D scene given a hostile value: ``scenes``
    either accepts the file (some values are legal there) or refuses it with one line and exit
    2; nothing else escapes."""
    rng = random.Random(7000 + seed)
    text, files = (_my if seed % 2 else _ultrasonic_3d)()
    lines = text.splitlines()
    idx = [i for i, ln in enumerate(lines) if "=" in ln and not ln.lstrip().startswith(("#", "["))]
    i = rng.choice(idx)
    key = lines[i].split("=", 1)[0]
    lines[i] = f"{key}= {rng.choice(SCENE_HOSTILE)}"
    _scene_case(tmp_path / "case", "\n".join(lines) + "\n", files)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    rc, out, err = run_main(["scenes", tmp_path / "case" / "scene.toml"], capsys)
    if rc != 0:
        assert_refused(rc, err, [], out_dir)


def test_brackets_in_comments_and_strings_are_not_nesting(tmp_path, capsys):
    """The lexical nesting check skips TOML comments and strings: a valid scene whose comments
    open brackets they never close (``# range [0, 1)``) and whose title holds ``[[[`` is valid."""
    text, files = _my()
    text = "".join(f"# note {k}: range [0, 1) of [[[[ \n" for k in range(12)) + text.replace(
        'title = "', 'title = "[[[[[[[[[[ ', 1)
    _scene_case(tmp_path / "case", text, files)
    rc, out, err = run_main(["scenes", tmp_path / "case" / "scene.toml"], capsys)
    assert rc == 0, err
    assert "[[[[[[[[[[" in out


def test_every_shipped_and_documented_file_passes_the_nesting_check():
    from sweep.scenes.format import check_nesting

    files = list((ROOT / "sweep" / "scenes").glob("*.toml")) + list((ROOT / "specs").glob("*")) + \
        list((ROOT / "tests" / "data").rglob("*.toml"))
    assert len(files) >= 6
    for f in files:
        if f.suffix in (".toml", ".json"):
            check_nesting(f.read_text(), str(f))


#: valid TOML whose strings and comments hold brackets, dots and escaped triple quotes
TRICKY_VALID = '''# a comment with [[[[[[[[[[ unbalanced
a = "x[[[[[[[[[[ # not a comment"
b = """multi
[[[[[[[[[[
line with \\""" escaped and "quotes" """
c = [1, 2] # [[[[[[[[[[
d = '[[[[[[[[[[.a.b.c.d.e.f.g.h.i'
e = \'\'\'
[[[[[[[[[[[ a.b.c.d.e.f.g.h.i.j
\'\'\'
f = """ends with quotes"" """
"g"."h" = 1
[t.u]
v = [[1.5, 2.5], [3.5]]
w = {x.y = 1, z = "]]]]"}
'''


def test_valid_toml_with_tricky_strings_passes_the_nesting_check():
    import tomllib

    from sweep.scenes.format import check_nesting

    parsed = tomllib.loads(TRICKY_VALID)           # it is valid TOML
    assert parsed["b"].count('"""') == 1 and parsed["t"]["u"]["w"]["z"] == "]]]]"
    check_nesting(TRICKY_VALID, "tricky")
    # an escaped triple quote inside a nested array's string: a scan that ended the string there
    # opened a phantom one that swallowed the closing brackets and refused the file
    escaped = 'a = [[[[[["""x\\"""y"""]]]]]]\nb = """z"""\nc = [[[[1]]]]\n'
    assert tomllib.loads(escaped)["a"] == [[[[[['x"""y']]]]]]
    check_nesting(escaped, "escaped")
