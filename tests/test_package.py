"""The package as people install, call and cite it: one version everywhere, the three ways of
starting the command, the Python API against the result file it reads, and the licence and
citation files."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

import sweep
from sweep import api
from sweep.engine.spec import validate_spec
from sweep.engine.storage import ResultFileError

ROOT = Path(__file__).resolve().parents[1]
#: the lab example's creep video, 12 points (three-element; the smallest mesh the scene accepts)
SERIES = {"name": "api", "scene": str(ROOT / "tests" / "data" / "my_experiment" / "my_experiment.toml"),
          "model": "three_element", "top_k": 2,
          "grid": {"E": {"log": [8e3, 1.6e4], "n": 2}, "nu": [0.35], "C_ela": [2e4],
                   "C_vis": {"log": [2e5, 8e5], "n": 2}, "offset_mm": [-1.0, 0.0, 1.0]},
          "hypotheses": {"nx": 12, "ny": 5}, "refine": {"starts": 1, "maxfev": 20}}


def _version_of(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


@pytest.mark.parametrize("cmd", [[sys.executable, "run_sweep.py", "--version"],
                                 [sys.executable, "-m", "sweep", "--version"]])
def test_every_entry_says_the_one_version(cmd):
    assert _version_of(cmd) == f"rheosweep {sweep.__version__}"


def test_console_script_is_installed():
    exe = shutil.which("rheosweep") or str(Path(sys.executable).with_name("rheosweep"))
    if not Path(exe).exists():
        pytest.fail("no `rheosweep` command: install the package (pip install -e .) as the README says")
    assert _version_of([exe, "--version"]) == f"rheosweep {sweep.__version__}"


def test_version_matches_the_installed_metadata_and_the_citation():
    from importlib.metadata import version

    assert version("rheosweep") == sweep.__version__
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0"
    assert str(cff["version"]) == sweep.__version__
    assert cff["license"] == "BSD-3-Clause"
    assert (ROOT / "LICENSE").read_text().startswith("BSD 3-Clause License")
    titles = [r["title"] for r in cff["references"]]
    assert "Validation of FE Deformation Models using Ultrasonic and MR Images" in titles


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("api") / "series.h5"
    summary = api.run(validate_spec(SERIES), out, jobs=1)
    return out, summary


def test_open_result_labels_what_the_file_holds(result):
    """The dataset's dimensions are the file's (markers, axes and frames in the stored order):
    the stored per-point RMS of trial 1 is recomputed from its displacements and readings."""
    out, summary = result
    ds = api.open_result(out)
    assert summary["n_ok"] == ds.sizes["point"] == 12
    assert ds["displacement_mm"].dims == ("point", "state", "marker", "axis")
    assert list(ds["axis"].values) == ["x", "y"]
    assert sorted(set(ds["trial"].values.tolist())) == [1, 2]
    assert json.loads(ds.attrs["spec_json"])["metric"] == "rms"
    res = (ds["displacement_mm"] - ds["measured_mm"]).where(ds["trial"] == 1, drop=True)
    rms = np.sqrt((res ** 2).mean(dim=("state", "marker", "axis"), skipna=True))
    np.testing.assert_allclose(rms.values, ds["rms_mm"].sel(target="trial_1").values, rtol=1e-12)
    assert np.all(np.diff(ds["time_s"].values) > 0)
    # the grid's own values, per point
    assert sorted(set(ds["E"].values.tolist())) == pytest.approx([8e3, 1.6e4])


def test_best_fits_are_the_grid_minimum(result):
    out, summary = result
    ds = api.open_result(out)
    best = api.best_fits(out)
    assert set(best) >= {"trial_1", "trial_2", "joint", "joint_same_offset"}
    t1 = best["trial_1"]
    i = int(np.argmin(ds["rms_mm"].sel(target="trial_1").values))
    assert int(t1["index"][0]) == i
    assert t1["rms_mm"][0] == pytest.approx(float(ds["rms_mm"].sel(target="trial_1")[i]))
    assert t1["E"][0] == pytest.approx(float(ds["E"][i]))
    assert t1["rms_mm"].is_monotonic_increasing
    assert {"offset_mm_1", "offset_mm_2"} <= set(best["joint"].columns)
    assert best["joint"]["rms_mm"][0] == pytest.approx(summary["best"]["joint"]["rms_mm"])
    assert "trial_1" in api.fit_table(out)


def test_readers_refuse_what_is_not_a_finished_result(tmp_path):
    with pytest.raises(ResultFileError, match="does not exist"):
        api.open_result(tmp_path / "none.h5")
    (tmp_path / "x.h5").write_bytes(b"not hdf5")
    with pytest.raises(ResultFileError, match="not a readable HDF5 file"):
        api.best_fits(tmp_path / "x.h5")


def test_reading_a_spec_plans_nothing_and_the_plan_is_restored_as_stored(result, monkeypatch):
    """Reading checks fields and the scene but chooses no mesh, form or step (the choosers are
    made to fail: reading still succeeds); a result file's plan comes back as it was stored."""
    import sweep.engine.choices as choices
    from sweep.engine.spec import SpecError, plan, read_spec, restore_spec

    def never(*a, **k):
        raise AssertionError("reading a spec ran a planning check")

    for name in ("choose_mesh", "choose_form", "choose_time_step"):
        monkeypatch.setattr(choices, name, never)
    inp = read_spec(dict(SERIES, grid=dict(SERIES["grid"]), hypotheses={}))
    assert "mesh_reason" not in inp.data and inp["form"] == "auto"
    with pytest.raises(AssertionError, match="ran a planning check"):
        plan(inp)
    with pytest.raises(SpecError, match="dt_fraction"):
        read_spec(dict(SERIES, dt_fraction=2))
    monkeypatch.undo()
    out, _ = result
    stored = json.loads(api.open_result(out).attrs["spec_json"])
    restored = restore_spec(stored)
    assert restored.data == stored


def test_engine_warnings_are_one_line_on_the_command_line_and_python_warnings_in_the_api(capsys):
    """A repaired result file or a skipped study part: `warning: ...` (every time, no source
    line) where the command line runs, a catchable EngineWarning where Python calls the API."""
    import warnings

    from sweep.cli import _engine_warnings_as_lines
    from sweep.engine import EngineWarning

    with pytest.warns(EngineWarning, match="repaired"):
        warnings.warn("repaired", EngineWarning)
    saved = warnings.showwarning, warnings.filters[:]
    try:
        _engine_warnings_as_lines()
        for _ in range(2):
            warnings.warn("chunk 3 recomputed", EngineWarning)
        err = capsys.readouterr().err
        assert err == "warning: chunk 3 recomputed\n" * 2
    finally:
        warnings.showwarning, warnings.filters[:] = saved


def test_a_resume_of_the_same_input_takes_the_stored_plan(result, tmp_path):
    """The file keeps the digest of the input it was planned from: the same input gets the
    stored plan back (same spec digest, nothing chosen again); another input, another file or
    a file whose spec no longer matches its checksum gets None (it is planned again)."""
    import h5py

    from sweep.engine.spec import read_spec, stored_plan

    out, _ = result
    planned = validate_spec(SERIES)
    again = stored_plan(out, read_spec(SERIES))
    assert again is not None and again.digest == planned.digest and again.data == planned.data
    assert stored_plan(out, read_spec(dict(SERIES, top_k=3))) is None
    assert stored_plan(tmp_path / "none.h5", read_spec(SERIES)) is None
    bad = tmp_path / "bad.h5"
    shutil.copy(out, bad)
    with h5py.File(bad, "r+") as f:
        f.attrs["spec_json"] = f.attrs["spec_json"].replace('"top_k":2', '"top_k":4')
    assert stored_plan(bad, read_spec(SERIES)) is None


def test_netcdf_tools_see_the_named_dimensions(result):
    """HDF5 dimension scales (netCDF-4's pure dimensions): xarray's h5netcdf engine reads the
    per-point and per-marker groups with named dimensions, and the same numbers as the API."""
    import xarray as xr

    out, _ = result
    ds = api.open_result(out)
    sim = xr.open_dataset(out, engine="h5netcdf", group="sim")
    assert sim["displacement_mm"].dims == ("point", "state", "marker", "axis")
    np.testing.assert_array_equal(sim["displacement_mm"].values, ds["displacement_mm"].values)
    pts = xr.open_dataset(out, engine="h5netcdf", group="points")
    assert pts["E"].dims == ("point",) and pts.sizes["point"] == ds.sizes["point"]
    mk = xr.open_dataset(out, engine="h5netcdf", group="markers")
    assert mk["measured_mm"].dims == ("state", "marker", "axis")
    assert mk["labels"].dims == ("marker", "trial_marker")
    err = xr.open_dataset(out, engine="h5netcdf", group="errors/trial_1")
    np.testing.assert_array_equal(err["rms_mm"].values, ds["rms_mm"].sel(target="trial_1").values)


def test_a_set_up_ctrl_c_swallowed_by_a_callback_still_stops_the_command(monkeypatch):
    """A KeyboardInterrupt that lands in a weakref callback is 'ignored' by Python; the command
    line remembers it and stops at its next step instead of running the sweep on."""
    import types

    import sweep.engine
    from sweep import cli

    monkeypatch.setattr(sweep.engine, "_PENDING", [])
    cli.check_set_up()                                        # nothing pressed: goes on
    seen = []
    from sweep.engine import swallowed_interrupts

    hook = swallowed_interrupts(seen.append, cli._SetUpInterrupt.request)   # as entry() installs it
    hook(types.SimpleNamespace(exc_type=ValueError))          # other unraisables still shown
    assert len(seen) == 1
    hook(types.SimpleNamespace(exc_type=KeyboardInterrupt))   # swallowed Ctrl-C: remembered
    assert len(seen) == 1
    with pytest.raises(KeyboardInterrupt):
        cli.check_set_up()
    with pytest.raises(KeyboardInterrupt):
        cli._SetUpInterrupt.handler(2, None)
    # and the runner, once it has its own handler, still stops (once, a Ctrl-C swallowed right
    # after the `chunks:` line let the sweep run on to exit 0): before any point is computed
    from sweep.engine.runner import run_sweep
    from sweep.engine.spec import validate_spec

    import tempfile
    with tempfile.TemporaryDirectory() as d:
        spec = validate_spec({"scene": "ultrasonic", "model": "elastic", "form": "quasi_static", "refine": False,
                              "grid": {"E": [1e4], "nu": [0.3]}, "hypotheses": {"nx": 12, "ny": 5}})
        with pytest.raises(KeyboardInterrupt):
            run_sweep(spec, Path(d) / "r.h5", jobs=1, quiet=True)
        import h5py

        with h5py.File(Path(d) / "r.h5") as f:
            assert not f["chunks/done"][:].any()          # nothing computed, the file resumable
