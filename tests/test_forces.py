"""Measured forces as data ([forces]): the indent-and-hold experiment with its load cell.

The data (sweep/scenes/data/indent_hold_markers.csv, indent_hold_forces.csv) come from one
full-state RK4 run of the three-element model on a 200 x 80 mesh with the cylinder's contact
built there (tests/data/indent_hold/make_data.py); the engine fits them on its own mesh (80 x 32)
by the exact path, the force by the closed-form relaxation convolution of its own static
reaction. Markers alone fix nu only (test_design.py); with the force, every parameter's 95 %
interval must hold the hidden truth.
"""
import importlib.util
import json
import math
from pathlib import Path

import h5py
import numpy as np
import pytest

from sweep.engine import design
from sweep.engine.evaluate import evaluate_points
from sweep.engine.spec import load_spec_file, read_spec_file, validate_spec
from sweep.scenes.format import SceneError, parse_scene

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "specs" / "indent_hold_force.toml"
SCENE = ROOT / "sweep" / "scenes" / "indent_hold_force.toml"


def _make_data():
    spec = importlib.util.spec_from_file_location("indent_hold_make_data", ROOT / "tests/data/indent_hold/make_data.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


TRUTH = _make_data().TRUTH


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    from sweep import api

    out = tmp_path_factory.mktemp("forces") / "indent_hold_force.h5"
    api.run(api.load_spec(SPEC), out, jobs=1)
    return out


def test_the_committed_force_record_is_what_make_data_makes():
    markers, forces = _make_data().make_csvs()
    assert (ROOT / "sweep/scenes/data/indent_hold_forces.csv").read_text() == forces
    assert (ROOT / "sweep/scenes/data/indent_hold_markers.csv").read_text() == markers


def test_the_fit_with_the_force_holds_the_hidden_truth_in_every_interval(fitted):
    with h5py.File(fitted, "r") as f:
        g = f["refined/trial_1"]
        r = int(np.nanargmin(g["rms_mm"][:]))
        gi = g["interval"]
        names = [n.decode() for n in gi["parameters"][:]]
        lo, hi, ident = gi["lower95"][:], gi["upper95"][:], gi["identified"][:]
        assert gi["reason"][()] == b""
        for i, n in enumerate(names):
            if n == "offset_mm":
                continue
            assert ident[i], n
            assert lo[i] <= TRUTH[n] <= hi[i], (n, lo[i], TRUTH[n], hi[i])
            if n != "nu":     # identified, not merely bounded: within a factor 1.2 either way
                assert hi[i] / lo[i] < 1.44, (n, lo[i], hi[i])
        # the force's mesh error (the plan's, a systematic factor) sets the moduli's width: without
        # it the 80 readings of 0.01 N would claim +/- 0.3 %, far below the mesh's own 1-4 %
        spec = json.loads(f.attrs["spec_json"])
        eps = spec["force_mesh_error"]["relative"]
        assert 0.005 < eps < 0.2
        k = names.index("E")
        assert math.exp(1.96 * gi["se"][k]) > 1 + eps
        assert float(gi["scatter_factor"][()]) < 1.5          # the model explains the data to their errors
        assert g["status"][r] in (1, 2, 3, 4)


def test_the_stored_chi_square_is_every_residual_over_its_own_reading_error(fitted):
    """The combined misfit and its parts, recomputed here from the stored forces and marker errors:
    the force readings' generalised chi-square r^T Sigma^-1 r for Sigma = sigma^2 I + (eps m)(eps m)^T
    (reading error and the mesh's scale factor along the model's force m), by Sherman-Morrison."""
    with h5py.File(fitted, "r") as f:
        sig_f = float(f["forces"].attrs["sigma_N"])
        meas_f = f["forces/measured_N"][:]
        eps = json.loads(f.attrs["spec_json"])["force_mesh_error"]["relative"]
        for grp in ("best", "refined"):
            g = f[f"{grp}/trial_1"]
            r = 0 if grp == "best" else int(np.nanargmin(g["rms_mm"][:]))
            em = g["marker_error_mm"][r]
            em = em[np.isfinite(em)]
            m = g["force_N"][r][np.isfinite(meas_f)]
            ef = m - meas_f[np.isfinite(meas_f)]
            sig_m = math.sqrt(2) * 0.1 / math.sqrt(12)       # a displacement: two readings rounded to 0.1 mm
            # Sigma^-1 = (I - a m m^T) / sigma^2, a = eps^2 / (sigma^2 + eps^2 |m|^2)
            chi2_f = (ef @ ef - eps ** 2 * (m @ ef) ** 2 / (sig_f ** 2 + eps ** 2 * m @ m)) / sig_f ** 2
            assert chi2_f <= np.sum((ef / sig_f) ** 2)           # the record's scale weighs less than its shape
            chi2 = np.sum((em / sig_m) ** 2) + chi2_f
            assert g["chi2"][r] == pytest.approx(chi2, rel=1e-9)
            assert g["marker_rms_mm"][r] == pytest.approx(np.sqrt(np.mean(em ** 2)), rel=1e-9)
            # n readings and the one profiled scale of the load
            assert g["force_rms_N"][r] == pytest.approx(sig_f * np.sqrt(chi2_f / (ef.size + 1)), rel=1e-9)
            # the ranked misfit: sigma_marker sqrt(chi2 / n)
            assert g["rms_mm"][r] == pytest.approx(sig_m * np.sqrt(chi2 / (em.size + ef.size + 1)), rel=1e-9)
        # the grid's own errors rank by the same misfit: its best row is the stored best
        best = int(f["best/trial_1/index"][0])
        assert f["errors/trial_1/rms_mm"][best] == pytest.approx(f["best/trial_1/rms_mm"][0], rel=1e-12)
        assert np.nanargmin(f["errors/trial_1/rms_mm"][:]) == best
        assert f["errors/trial_1/chi2"][best] == pytest.approx(f["best/trial_1/chi2"][0], rel=1e-9)


def test_the_force_on_the_exact_path_is_rk4s():
    """The engine's force of the scene at the hidden truth: exact path (relaxation convolution)
    against RK4 on the same mesh, step halved for RK4's own error."""
    base = dict(scene="indent_hold_force", model="three_element", refine=False,
                grid={k: [v] for k, v in TRUTH.items()}, hypotheses=dict(nx=20, ny=8))
    pts = {k: np.array([v]) for k, v in TRUTH.items()} | {"offset_mm": np.zeros(1)}
    ex = evaluate_points(validate_spec(base).data, pts)
    assert ex["integrator"][0] == 1
    runs = [evaluate_points(validate_spec(dict(base, time_integration="rk4", dt_fraction=fr)).data, pts)
            for fr in (0.25, 0.125)]
    assert all(r["integrator"][0] != 1 for r in runs)
    coarse, fine = (r["force_N"][0, :, 0] for r in runs)
    err = np.abs(coarse - fine).max() * 16 / 15
    assert np.abs(ex["force_N"][0, :, 0]).max() > 1.0
    assert np.abs(ex["force_N"][0, :, 0] - fine).max() <= max(2 * err, 1e-9)
    # the planned step (no dt_fraction given) holds the forces within the time budget too, weighted
    # as the fit weighs them (mm of marker reading error per N)
    planned = validate_spec(dict(base, time_integration="rk4"))
    est = planned["time_estimate"]
    assert est["error_mm"] <= est["budget_mm"]
    got = evaluate_points(planned.data, pts)["force_N"][0, :, 0]
    w = planned.scene.force_weight()
    assert np.abs(got - ex["force_N"][0, :, 0]).max() * w <= 2 * est["budget_mm"]


def test_markers_alone_fix_nu_and_a_load_cell_fixes_every_parameter():
    spec = design.design_spec(read_spec_file(SPEC))
    d = design.check(spec, max_corners=0)
    assert d.identified.all() and d.n_force_readings == 80
    alone = design.design_spec(read_spec_file(ROOT / "specs" / "indent_hold.toml"))
    d0 = design.check(alone, max_corners=0)
    assert list(np.array(d0.names)[d0.identified]) == ["nu"]
    cell = design._load_cell(read_spec_file(ROOT / "specs" / "indent_hold.toml"), alone, d0.cases[0].params)
    assert cell.interval is not None and cell.interval.identified.all(), cell.note


# -- the force file, checked -------------------------------------------------------------------

def _scene(forces_csv, section='[forces]\nfile = "f.csv"\nreading_step_N = 0.01\n', loads=None):
    text = SCENE.read_text().split("[forces]")[0] + section
    if loads is not None:
        text = text.replace('kind = "cylinder"', loads, 1)
    files = {"data/indent_hold_markers.csv": (ROOT / "sweep/scenes/data/indent_hold_markers.csv").read_text(),
             "f.csv": forces_csv}
    return parse_scene(text, files=files)


@pytest.mark.parametrize("csv,match", [
    ("trial,load,t_s,force_N\n1,nope,1,2\n", "no load of the scene"),
    ("trial,load,t_s,force_N\n2,indenter,1,2\n", "trial 2 .* has no markers"),
    ("trial,load,t_s,force_N\n1,indenter,2,2\n1,indenter,1,2\n", "out of time order"),
    ("trial,load,time,force_N\n1,indenter,1,2\n", "columns must be"),
    ("trial,load,t_s,force_N\n1,indenter,1,\n", "every force_N is empty"),
    ("trial,load,t_s,force_N\n1,indenter,1,inf\n", "must be finite"),
    ("trial,load,t_s,force_N\n1,indenter,-1,2\n", "t_s must be finite and >= 0"),
    ("trial,load,t_s,force_N\n1,indenter,1,2 N\n", "force_N must be a number"),
])
def test_a_bad_force_file_is_refused_naming_what(csv, match):
    with pytest.raises(SceneError, match=match):
        _scene(csv)


def test_the_reading_error_is_a_step_or_a_deviation_not_both():
    ok = "trial,load,t_s,force_N\n1,indenter,1,2\n1,indenter,2,\n"
    assert _scene(ok).forces.sigma_N == pytest.approx(0.01 / math.sqrt(12))
    assert _scene(ok, '[forces]\nfile = "f.csv"\nsd_N = 0.003\n').forces.sigma_N == 0.003
    for sec in ('[forces]\nfile = "f.csv"\n', '[forces]\nfile = "f.csv"\nsd_N = 0.1\nreading_step_N = 0.1\n'):
        with pytest.raises(SceneError, match="exactly one"):
            _scene(ok, sec)
    sd = _scene(ok)
    assert sd.forces.measured_N.shape == (1, 1) and sd.forces.times_s.tolist() == [1.0]   # the empty one skipped


def test_a_weights_force_is_known_not_measured():
    weight = 'kind = "weight"\nmass_g = 10.0\nmodel = "pressure"'
    text = SCENE.read_text().split("[forces]")[0]
    text = text.replace('''kind = "cylinder"            # frictionless rigid cylinder; its contact set is fixed at full depth
diameter_mm = 10.0
depth_mm = 3.0''', weight + "\ndiameter_mm = 10.0")
    text = text.replace("history = [[0.0, 0.0], [1.0, 1.0]]        # pushed down over 1 s, then held (no lift)", "")
    files = {"data/indent_hold_markers.csv": (ROOT / "sweep/scenes/data/indent_hold_markers.csv").read_text(),
             "f.csv": "trial,load,t_s,force_N\n1,indenter,1,2\n"}
    with pytest.raises(SceneError, match="known from the scene"):
        parse_scene(text + '[forces]\nfile = "f.csv"\nreading_step_N = 0.01\n', files=files)


def test_without_forces_nothing_changes():
    """A scene without [forces] keeps its residual vector and stores no force datasets."""
    spec = load_spec_file(ROOT / "specs" / "indent_hold.toml")
    assert spec.scene.forces is None and spec.data["force_mesh_error"] is None
    assert spec.scene.reaction_groups() == ()


def test_each_trials_force_comes_from_its_own_set_up(tmp_path):
    """Two trials of the indenter at known different positions ([trials.2]): each force record is
    its own trial's run, the same force as a one-trial scene with the indenter there."""
    markers = (ROOT / "sweep/scenes/data/indent_hold_markers.csv").read_text()
    rows = [ln for ln in markers.splitlines() if ln and not ln.startswith("#")]
    two = "\n".join(rows + [("2" + ln[1:]) for ln in rows[1:]]) + "\n"
    forces = (ROOT / "sweep/scenes/data/indent_hold_forces.csv").read_text()
    frows = [ln for ln in forces.splitlines() if ln and not ln.startswith("#")]
    (tmp_path / "m.csv").write_text(two)
    (tmp_path / "f.csv").write_text("\n".join(frows + [("2" + ln[1:]) for ln in frows[1:]]) + "\n")
    text = SCENE.read_text().replace("data/indent_hold_markers.csv", "m.csv").replace(
        "data/indent_hold_forces.csv", "f.csv")
    at = text.replace("x_mm = 25.0\n", 'x_mm = {hypothesis = "bar_x_mm"}\n', 1)
    at += '\n[hypotheses.bar_x_mm]\ndefault = 25.0\nbounds = [20.0, 30.0]\n\n[trials.2]\nbar_x_mm = 30.0\n'
    (tmp_path / "two.toml").write_text(at)
    (tmp_path / "one.toml").write_text(text.replace("x_mm = 25.0\n", "x_mm = 30.0\n", 1))
    pts = {k: np.array([v]) for k, v in TRUTH.items()} | {"offset_mm": np.zeros(1)}
    base = dict(model="three_element", refine=False, grid={k: [v] for k, v in TRUTH.items()},
                hypotheses=dict(nx=20, ny=8))
    both = evaluate_points(validate_spec(dict(base, scene="two.toml", trials=[1, 2]), base_dir=tmp_path).data, pts)
    one = evaluate_points(validate_spec(dict(base, scene="one.toml"), base_dir=tmp_path).data, pts)
    first = evaluate_points(validate_spec(dict(base, scene=str(SCENE))).data, pts)
    assert both["status"][0] == 1, both["reason"][0]
    np.testing.assert_allclose(both["force_N"][0, :, 0], first["force_N"][0, :, 0], rtol=1e-12)
    np.testing.assert_allclose(both["force_N"][0, :, 1], one["force_N"][0, :, 0], rtol=1e-12)
    assert np.abs(both["force_N"][0, :, 1] - both["force_N"][0, :, 0]).max() > 1e-3    # the positions differ


def test_the_verdict_sets_each_force_record_against_its_reading_error(fitted, tmp_path):
    from sweep.analyses.verdict import verdict

    rep = verdict(fitted, out_dir=tmp_path / "v")
    (d,) = rep["forces"]
    assert (d["trial"], d["load"], d["n"]) == (1, "indenter", 80)
    # the fit reproduces the load cell to its reading error: most readings within 2 sigma
    assert d["rms"] < 2 * d["sigma"] and d["within"] >= 0.9 * d["n"]
    assert (tmp_path / "v" / "forces.png").stat().st_size > 10_000
    assert "## Measured forces" in (tmp_path / "v" / "report.md").read_text()
    assert set(rep["params"]) == {"E", "nu", "C_ela", "C_vis", "offset_mm"}      # the fitted parameters only


def test_with_the_moduli_held_the_force_does_not_widen_nu(tmp_path):
    """E, C_ela, C_vis held at the truth, nu fitted: the force's scale is known only to the mesh's
    error, which the fit profiles out, so the force record neither pulls nu nor widens its interval
    (least squares with the forces weighed by their reading error alone gave 0.403 [0.361, 0.446])."""
    from sweep import api

    widths = {}
    for scene in ("indent_hold", "indent_hold_force"):
        raw = dict(scene=scene, model="three_element", grid=dict(E=15e3, C_ela=3e4, C_vis=5e5, nu=[0.35, 0.4, 0.45]))
        out = tmp_path / f"{scene}.h5"
        api.run(validate_spec(raw), out, jobs=1)
        iv = api.fit_intervals(out)
        row = iv[(iv["target"] == "trial_1") & (iv["kind"] == "refined") & (iv["parameter"] == "nu")].iloc[0]
        assert row["lower95"] <= TRUTH["nu"] <= row["upper95"]
        widths[scene] = row["upper95"] - row["lower95"]
    assert widths["indent_hold_force"] <= 1.05 * widths["indent_hold"]
