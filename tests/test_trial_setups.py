"""Each trial's own set-up ([trials.N] in a scene file): two trials of one experiment with the
weight put down at known, different positions, simulated here directly with kernels (not
through a scene file), fitted through the engine with the positions held, never fitted."""
import math

import numpy as np
import pytest

from kernels import (ConstraintSchedule, FEProblem, Load, PiecewiseLinear, edge_pressure_load, interpolation_matrix,
                     material_batch, rectangle_mesh, simulate_exact, sliding_floor)

W_MM, H_MM, D_MM = 75.0, 30.0, 75.0
MASS_G, WEIGHT_G, DIAM_MM = 200.0, 500.0, 40.0
POSITIONS = {1: 31.0, 2: 47.0}              # the weight's centre, mm: known for each trial
TRUTH = dict(E=1.0e4, nu=0.40, C_ela=3.0e4, C_vis=3.0e5)
FRAMES = tuple(0.5 * k for k in range(1, 13))  # 0.5 to 6 s; the weight lifted at 3 s
LIFT_S = 3.0
STEP = 0.05                                  # reading step, mm
MARKERS = np.array([[-18.0, -1.0], [-9.0, 1.0], [0.0, 0.0], [9.0, -1.0], [18.0, 1.0]])   # image frame, mm
ORIGIN = (37.5, 12.0)
MESH = (24, 10)

SCENE = f'''
[scene]
name = "two_positions"
title = "a 500 g weight put down at a known place in each trial, lifted at 3 s"

[object]
shape = "rectangle"
width_mm = {W_MM}
height_mm = {H_MM}
thickness_mm = {D_MM}
mass_g = {MASS_G}
mesh_levels = [[12, 5], [24, 10], [48, 20]]

[[supports]]
region = "bottom"
kind = "sliding"

[[loads]]
name = "weight"
kind = "weight"
mass_g = {WEIGHT_G}
diameter_mm = {DIAM_MM}
footprint = "disc"
slice = "contact_pressure"
model = "pressure"
x_mm = {{hypothesis = "weight_x_mm"}}
moves_with_offset = false
history = [[0.0, 1.0]]
lift_s = {LIFT_S}

[markers]
file = "markers.csv"
reading_step_mm = {STEP}
origin_x_mm = {ORIGIN[0]}
origin_y_mm = {ORIGIN[1]}

[hypotheses.weight_x_mm]
default = 37.5
unit = "mm"
doc = "where the weight's centre was put down"

[trials.1]
weight_x_mm = {POSITIONS[1]}

[trials.2]
weight_x_mm = {POSITIONS[2]}
'''

SPEC = '''
scene = "two_positions.toml"
model = "three_element"
form = "quasi_static"
time_integration = "exact"
trials = [1, 2]
top_k = 3
[grid]
E = {log = [5e3, 2e4], n = 3}
nu = [0.3, 0.38, 0.45]
C_ela = {log = [1e4, 1e5], n = 3}
C_vis = {log = [1e5, 1e6], n = 3}
[hypotheses]
nx = 24
ny = 10
[refine]
starts = 1
maxfev = 200
'''


def simulate_trial(x_mm: float) -> np.ndarray:
    """(n_frames, 5, 2) mm: the markers under the weight centred at ``x_mm``, the closed-form
    quasi-static response built from the physical facts above (SI), on the sweep's mesh."""
    g = 9.80665
    fem = rectangle_mesh(W_MM * 1e-3, H_MM * 1e-3, *MESH, "union_jack")
    R = DIAM_MM / 2 * 1e-3
    p = WEIGHT_G * 1e-3 * g / (math.pi * R ** 2)
    xc = x_mm * 1e-3
    f0 = edge_pressure_load(fem, D_MM * 1e-3, xc - R, xc + R, p)
    rho = MASS_G * 1e-3 / (W_MM * H_MM * D_MM * 1e-9)
    prob = FEProblem(fem, D_MM * 1e-3, rho, ConstraintSchedule.always(sliding_floor(fem)),
                     [Load("weight", f0, PiecewiseLinear.box(LIFT_S))])
    P = interpolation_matrix(fem, (MARKERS + np.array(ORIGIN)) * 1e-3)
    mats = material_batch("three_element", **TRUTH)
    t = np.array(FRAMES)
    return simulate_exact(prob, mats, t, observe=P).u[:, :, 0].reshape(t.size, len(MARKERS), 2) * 1e3


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    folder = tmp_path_factory.mktemp("two_positions")
    rows = ["trial,marker,t_s,x_mm,y_mm"]
    truth = {}
    for trial, x in POSITIONS.items():
        d = simulate_trial(x)
        truth[trial] = d
        read = np.round((MARKERS[None] + d) / STEP) * STEP
        for m in range(len(MARKERS)):
            rows.append(f"{trial},{m + 1},0,{float(MARKERS[m, 0])!r},{float(MARKERS[m, 1])!r}")
            for k, t in enumerate(FRAMES):
                rows.append(f"{trial},{m + 1},{t!r},{float(read[k, m, 0])!r},{float(read[k, m, 1])!r}")
    (folder / "markers.csv").write_text("\n".join(rows) + "\n")
    (folder / "two_positions.toml").write_text(SCENE)
    (folder / "spec.toml").write_text(SPEC)
    return folder, truth


def test_each_trial_runs_at_its_own_known_position(experiment):
    """At the truth, the engine's markers of each trial are the independent simulation of that
    trial's position (same mesh: to round-off), and differ from the other trial's position."""
    from sweep.engine.evaluate import evaluate_points
    from sweep.engine.spec import load_spec_file

    folder, truth = experiment
    spec = load_spec_file(folder / "spec.toml")
    res = evaluate_points(spec.data, {k: np.array([v]) for k, v in dict(TRUTH, offset_mm=0.0).items()})
    assert res["status"][0] == 1
    labels = spec.scene.labels()
    for trial, d in truth.items():
        cols = [c for c, (t, _) in enumerate(labels) if t == trial]
        got = res["disp_mm"][0][:, cols]
        assert np.abs(got - d).max() < 1e-9 * np.abs(d).max(), trial
    other = simulate_trial(POSITIONS[2])
    cols1 = [c for c, (t, _) in enumerate(labels) if t == 1]
    assert np.abs(res["disp_mm"][0][:, cols1] - other).max() > 0.05        # trial 1 is not at trial 2's place


@pytest.mark.slow
def test_two_trials_at_known_positions_are_fitted_with_the_positions_held(experiment, tmp_path):
    """The sweep fits E, nu, C_ela, C_vis jointly (one material, both trials) with each trial's
    weight where it was put: the refined fit's 95 % intervals hold the hidden truth and its RMS
    is the readings' rounding; no position is a fitted parameter."""
    import h5py

    from sweep.engine.fitting import read_interval
    from sweep.engine.runner import run_sweep
    from sweep.engine.spec import load_spec_file

    folder, _ = experiment
    spec = load_spec_file(folder / "spec.toml")
    out = tmp_path / "fit.h5"
    run_sweep(spec, out, jobs=1, quiet=True)
    with h5py.File(out, "r") as f:
        g = f["refined/joint_same_offset"]
        assert float(g["rms_mm"][0]) < STEP                         # the rounding, not a misplaced weight
        d = read_interval(g)
        for i, n in enumerate(d["parameters"]):
            if n in TRUTH:
                assert d["identified"][i], n
                assert d["lower95"][i] < TRUTH[n] < d["upper95"][i], (n, d["lower95"][i], d["upper95"][i])
        ini = f["markers/initial_mm"][:]
    assert np.allclose(ini[:5], MARKERS + np.array(ORIGIN))


def test_a_trials_setup_is_checked_and_a_spec_cannot_fit_or_set_it(experiment, tmp_path):
    from sweep.engine.spec import SpecError, read_spec_file
    from sweep.scenes.format import SceneError, parse_scene

    folder, _ = experiment
    files = {"markers.csv": (folder / "markers.csv").read_text()}
    sdef = parse_scene(SCENE, None, files)
    assert sdef.trial_hypotheses == {1: {"weight_x_mm": 31.0}, 2: {"weight_x_mm": 47.0}}
    for bad, where in ((SCENE.replace("[trials.2]", "[trials.3]"), "trials.3"),
                       (SCENE.replace("weight_x_mm = 47.0", "weight_height = 47.0"), "trials.2.weight_height"),
                       (SCENE.replace("weight_x_mm = 47.0", "weight_x_mm = 80.0"), "trials.2.weight_x_mm"),
                       (SCENE.replace("[trials.2]", "[trials.two]"), "trials.two")):
        with pytest.raises(SceneError, match=where.replace(".", r"\.")):
            parse_scene(bad, None, files)
    # within the hypothesis' bounds but overhanging the block: the scene check before any work
    (folder / "over.toml").write_text(SCENE.replace("weight_x_mm = 47.0", "weight_x_mm = 70.0"))
    (folder / "over_spec.toml").write_text(SPEC.replace("two_positions.toml", "over.toml"))
    with pytest.raises(SpecError, match=r"trials\.2: trial 2's own set-up \(\[trials\.2\]: weight_x_mm = 70\.0\): "
                       ".*overhangs"):
        read_spec_file(folder / "over_spec.toml")
    from sweep.engine.model import SceneModel
    from sweep.engine.scene_check import SceneCheckError, check_scene_file

    over = SceneModel(parse_scene((folder / "over.toml").read_text(), None, files))
    with pytest.raises(SceneCheckError, match=r"trials\.2: trial 2's own set-up"):
        check_scene_file(over)
    assert check_scene_file(SceneModel(sdef)) == []      # no warning for a value no trial takes
    for extra, field in (("\n[grid]\nweight_x_mm = [31.0, 47.0]\n", "grid.weight_x_mm"),
                         ("\nweight_x_mm = 40.0\n", "hypotheses.weight_x_mm")):
        text = SPEC.replace("[hypotheses]\n", "[hypotheses]" + extra) if field.startswith("hyp") else \
            SPEC.replace("[grid]\n", "[grid]\nweight_x_mm = [31.0, 47.0]\n")
        (folder / "bad.toml").write_text(text)
        with pytest.raises(SpecError, match=rf"{field}: the scene fixes it per trial \(\[trials\.1\] and 1 more\)"):
            read_spec_file(folder / "bad.toml")


def _two_sizes():
    """Trial 1 a 20 mm weight at 15 mm, trial 2 a 40 mm one at 50 mm (two per-trial hypotheses)."""
    return (SCENE.replace('diameter_mm = 40.0', 'diameter_mm = {hypothesis = "weight_d_mm"}')
            .replace("[trials.1]\nweight_x_mm = 31.0", "[trials.1]\nweight_x_mm = 15.0\nweight_d_mm = 20.0")
            .replace("[trials.2]\nweight_x_mm = 47.0", "[trials.2]\nweight_x_mm = 50.0\nweight_d_mm = 40.0")
            + '\n[hypotheses.weight_d_mm]\ndefault = 40.0\nunit = "mm"\nbounds = [10.0, 40.0]\n')


def _write(folder, scene_text, spec_text, name):
    (folder / f"{name}.toml").write_text(scene_text)
    (folder / f"{name}_spec.toml").write_text(spec_text.replace("two_positions.toml", f"{name}.toml"))
    return folder / f"{name}_spec.toml"


def test_a_result_file_restores_and_every_command_reads_it(experiment, tmp_path):
    """The stored spec of such a sweep restores (the per-trial values are the scene's, not a spec's
    hypotheses): table, verdict and the best-fit export read the file, the export at the
    trial's own position, and the design check runs on the spec."""
    import json

    import h5py

    import run_sweep
    from sweep.engine.export import deformed_field, write_best_fit
    from sweep.engine.spec import load_spec_file, restore_spec

    folder, _ = experiment
    spec = load_spec_file(folder / "spec.toml")
    assert "weight_x_mm" not in spec["hypotheses"]
    out = tmp_path / "r.h5"
    assert run_sweep.main(["run", str(folder / "spec.toml"), "--out", str(out), "--jobs", "1", "--silent"]) == 0
    with h5py.File(out, "r") as f:
        stored = json.loads(f.attrs["spec_json"])
        again = restore_spec(stored)
        assert again.digest == f.attrs["spec_digest"]
    assert run_sweep.main(["verdict", str(out), "--out", str(tmp_path / "v")]) == 0
    assert run_sweep.main(["design", str(folder / "spec.toml"), "--corners", "0"]) == 0
    vtu = write_best_fit(out, tmp_path / "t2.vtu", "trial_2")
    assert vtu.endswith("t2.vtu")
    with pytest.raises(ValueError, match="trial's target"):
        write_best_fit(out, tmp_path / "j.vtu", "joint_same_offset")
    # the export's field is the trial's own run: at trial 2's position, not the default 37.5 mm
    params = dict(TRUTH, offset_mm=0.0)
    _, _, u47 = deformed_field(again, dict(params, weight_x_mm=47.0))
    _, _, u_default = deformed_field(again, params)
    assert np.abs(u47 - u_default).max() > 1e-4


def test_set_ups_are_checked_each_on_its_own_not_as_a_product(experiment):
    """Trial 1 a 20 mm weight at 15 mm, trial 2 a 40 mm one at 50 mm: both fit the block, though a
    40 mm weight at 15 mm would not; accepted. A trial whose own image origin puts its markers
    off the object is refused naming it; a default that no trial takes is not checked."""
    from sweep.engine.spec import SpecError, read_spec_file

    folder, _ = experiment
    read_spec_file(_write(folder, _two_sizes(), SPEC, "two_sizes"))
    origin = (SCENE.replace(f"origin_x_mm = {ORIGIN[0]}", 'origin_x_mm = {hypothesis = "ox"}')
              .replace("[trials.2]\nweight_x_mm = 47.0", "[trials.2]\nweight_x_mm = 47.0\nox = 70.0")
              + '\n[hypotheses.ox]\ndefault = 37.5\nunit = "mm"\nbounds = [0.0, 75.0]\n')
    with pytest.raises(SpecError, match=r"markers: trial 2's own set-up \(\[trials\.2\]: ox = 70\.0.*trial 2 marker 4 at"):
        read_spec_file(_write(folder, origin, SPEC, "origin"))
    # the default (5 mm: the markers off the object) is taken by no trial: not refused
    unused = (origin.replace("ox = 70.0", "ox = 40.0").replace("[trials.1]\nweight_x_mm = 31.0",
                                                                  "[trials.1]\nweight_x_mm = 31.0\nox = 37.5")
              .replace("default = 37.5\nunit = \"mm\"\nbounds = [0.0, 75.0]", "default = 5.0\nunit = \"mm\"\n"
                       "bounds = [0.0, 75.0]"))
    read_spec_file(_write(folder, unused, SPEC, "unused_default"))
    # `scenes FILE` judges the same way
    from sweep.engine.model import SceneModel
    from sweep.engine.scene_check import SceneCheckError, check_scene_file
    from sweep.scenes.format import parse_scene

    files = {"markers.csv": (folder / "markers.csv").read_text()}
    with pytest.raises(SceneCheckError, match=r"trial 2's own set-up .*trial 2 marker 4 at"):
        check_scene_file(SceneModel(parse_scene(origin, None, files)))
    assert check_scene_file(SceneModel(parse_scene(unused, None, files))) == []
    assert check_scene_file(SceneModel(parse_scene(_two_sizes(), None, files))) == []


def test_a_trial_the_spec_does_not_compare_is_not_simulated(experiment):
    """trials = [1]: only trial 1's set-up runs; trial 2's columns stay NaN, trial 1's are its own."""
    from sweep.engine.evaluate import evaluate_points
    from sweep.engine.spec import load_spec_file

    folder, truth = experiment
    (folder / "one.toml").write_text(SPEC.replace("trials = [1, 2]", "trials = [1]"))
    spec = load_spec_file(folder / "one.toml")
    res = evaluate_points(spec.data, {k: np.array([v]) for k, v in dict(TRUTH, offset_mm=0.0).items()})
    labels = spec.scene.labels()
    c1 = [c for c, (t, _) in enumerate(labels) if t == 1]
    c2 = [c for c, (t, _) in enumerate(labels) if t == 2]
    assert res["status"][0] == 1 and np.isnan(res["disp_mm"][0][:, c2]).all()
    assert np.abs(res["disp_mm"][0][:, c1] - truth[1]).max() < 1e-9 * np.abs(truth[1]).max()
    # points that give one of two per-trial hypotheses would put every trial at it: refused
    two = load_spec_file(_write(folder, _two_sizes(), SPEC, "two_sizes_eval"))
    with pytest.raises(ValueError, match="not every hypothesis"):
        evaluate_points(two.data, {k: np.array([v]) for k, v in dict(TRUTH, offset_mm=0.0, weight_x_mm=31.0).items()})
