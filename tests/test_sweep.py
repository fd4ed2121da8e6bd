"""The sweep engine end to end: specs, determinism, crash safety, backends, fit recovery."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from kernels import creep_compliance
from sweep.engine.evaluate import STATUS_OK, STATUS_REJECTED, STATUS_UNSTABLE, evaluate_points
from sweep.engine.runner import run_sweep
from sweep.engine.spec import DEFAULT_SPEC, SpecError, load_spec_file, validate_spec

ROOT = Path(__file__).resolve().parents[1]


def small_spec(**over):
    spec = {
        "scene": "ultrasonic", "model": "three_element", "chunk_size": 4, "top_k": 3,
        "grid": {"E": {"log": [6e3, 2e4], "n": 3}, "nu": [0.3, 0.45], "C_ela": [3e3, 3e4],
                 "C_vis": [3e5], "offset_mm": [-2.0, 0.0, 2.0]},
        "hypotheses": {"nx": 12, "ny": 5, "marker_height_mm": 12.0},
        "refine": {"starts": 1, "maxfev": 40},
    }
    spec.update(over)
    return spec


def read_all(path):
    with h5py.File(path, "r") as f:
        return {k: f[k][()] for k in ("sim/displacement_mm", "points/status", "errors/trial_1/rms_mm",
                                      "errors/joint_same_offset/max_mm", "best/joint/index",
                                      "best/trial_2/rms_mm", "refined/trial_1/rms_mm")}


# -- specs ------------------------------------------------------------------------------
@pytest.mark.parametrize("mutate,field", [
    (lambda s: s["grid"].update(Young=1.0), "grid.Young"),
    (lambda s: s["grid"].update(E={"log": [2e4, 6e3], "n": 3}), "grid.E"),
    (lambda s: s["grid"].update(E={"lin": [1.0, 1.0], "n": 3}), "grid.E"),
    (lambda s: s["grid"].update(E=[]), "grid.E"),
    (lambda s: s["grid"].update(nu=[0.3, 0.5]), "grid.nu"),
    (lambda s: s["grid"].update(C_vis=[-1.0]), "grid.C_vis"),
    (lambda s: s["grid"].update(E=[-5.0]), "grid.E"),
    (lambda s: s["grid"].pop("C_ela"), "grid.C_ela"),
    (lambda s: s.update(scene="moon"), "scene"),
    (lambda s: s.update(model="kelvin"), "model"),
    (lambda s: s.update(trials=[3]), "trials"),
    (lambda s: s.update(colour="red"), "unknown spec fields"),
    (lambda s: s["hypotheses"].update(floor="ice"), "floor"),
    (lambda s: s["hypotheses"].update(marker_height_mm=45.0), "marker_height_mm"),
])
def test_bad_specs_name_the_field(mutate, field):
    spec = small_spec()
    spec["grid"] = dict(spec["grid"])
    spec["hypotheses"] = dict(spec["hypotheses"])
    mutate(spec)
    with pytest.raises(SpecError, match=field.replace(".", r"\.")):
        validate_spec(spec)


def test_default_spec_is_valid_and_covers_the_five_mission_parameters():
    spec = validate_spec(DEFAULT_SPEC)
    for name in ("E", "nu", "C_ela", "C_vis", "offset_mm"):
        assert len(spec.axes()[name]) > 1
    assert spec["model"] == "three_element" and spec["trials"] == [1, 2]


def test_cli_bad_spec_exits_2_and_writes_nothing(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('scene = "ultrasonic"\nmodel = "three_element"\n[grid]\nE = 1e4\nnu = 0.7\nC_ela = 1e3\nC_vis = 1e5\n')
    out = tmp_path / "out.h5"
    p = subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), "run", str(bad), "--out", str(out)],
                       capture_output=True, text=True)
    assert p.returncode == 2 and "grid.nu" in p.stderr and not out.exists()
    broken = tmp_path / "broken.json"
    broken.write_text("{not json")
    p = subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), "run", str(broken), "--out", str(out)],
                       capture_output=True, text=True)
    assert p.returncode == 2 and "malformed" in p.stderr and not out.exists()


def test_spec_files_toml_and_json_agree(tmp_path):
    spec = small_spec()
    (tmp_path / "a.json").write_text(json.dumps(spec))
    toml = ['scene = "ultrasonic"', 'model = "three_element"', "chunk_size = 4", "top_k = 3", "[grid]",
            'E = {log = [6e3, 2e4], n = 3}', "nu = [0.3, 0.45]", "C_ela = [3e3, 3e4]", "C_vis = [3e5]",
            "offset_mm = [-2.0, 0.0, 2.0]", "[hypotheses]", "nx = 12", "ny = 5", "marker_height_mm = 12.0",
            "[refine]", "starts = 1", "maxfev = 40"]
    (tmp_path / "a.toml").write_text("\n".join(toml))
    assert load_spec_file(tmp_path / "a.json").digest == load_spec_file(tmp_path / "a.toml").digest


# -- points that fail never stop a sweep -----------------------------------------------
@pytest.mark.parametrize("integration", ["rk4", "auto"])
def test_rejected_and_unstable_points_are_recorded_with_reasons(integration):
    """RK4 refuses a point needing too many steps and flags one that flows past the block's size;
    the exact path (auto, on this force-controlled scene) needs no steps, so it flags both."""
    spec = validate_spec(small_spec(grid={"E": [0.0, 1e4], "nu": [0.3], "C_ela": [0.0, 3e5],
                                          "C_vis": [1e-2, 3e5], "offset_mm": [0.0]},
                                    time_integration=integration))
    assert spec["integration"] == ("rk4" if integration == "rk4" else "exact")
    pts = spec.points()
    res = evaluate_points(spec.data, pts)
    for i in range(spec.n_points()):
        E, C_ela, C_vis = pts["E"][i], pts["C_ela"][i], pts["C_vis"][i]
        if E == 0 and C_ela == 0:
            assert res["status"][i] == STATUS_REJECTED and "C_ela" in res["reason"][i]
        elif C_vis < 1 and C_ela == 0 and integration == "rk4":   # Maxwell relaxing in 1e-6 s: ~1e7 steps
            assert res["status"][i] == STATUS_REJECTED and "would need about" in res["reason"][i]
        elif C_vis < 1:      # 1e-2 Pa s: flows past the block's size within 6 s
            assert res["status"][i] == STATUS_UNSTABLE, res["reason"][i]
            assert ("exceeded" if integration == "rk4" else "left small strain") in res["reason"][i]
            assert np.all(np.isnan(res["disp_mm"][i]))
        else:
            assert res["status"][i] == STATUS_OK and np.all(np.isfinite(res["disp_mm"][i]))
    # markers off the block: with the image origin 20 mm right of centre, trial 1's marker 5
    # sits at x = 78.5 mm on the 75 mm block (a marker on the surface itself, y = H at
    # marker_height_mm = 29, is on the object and observed)
    spec = validate_spec(small_spec(grid=dict(small_spec()["grid"], marker_x_mm=[20.0, 0.0])))
    pts = spec.points()
    off = np.flatnonzero(pts["marker_x_mm"] == 20.0)[:2]
    res = evaluate_points(spec.data, {k: v[off] for k, v in pts.items()})
    assert np.all(res["status"] == STATUS_REJECTED) and "outside the object" in res["reason"][0]


# -- determinism, backends -------------------------------------------------------------
@pytest.mark.slow
def test_results_are_bit_identical_for_any_workers_and_chunking(tmp_path):
    a = tmp_path / "a.h5"
    run_sweep(validate_spec(small_spec()), a, jobs=1, quiet=True)
    b = tmp_path / "b.h5"
    run_sweep(validate_spec(small_spec(chunk_size=7)), b, jobs=2, quiet=True)
    ra, rb = read_all(a), read_all(b)
    for k in ra:
        assert np.array_equal(ra[k], rb[k], equal_nan=True), k
    assert np.all(ra["points/status"] == STATUS_OK)


@pytest.mark.slow
def test_dask_backend_on_a_local_cluster_gives_the_same_results(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        d = tmp_path / "dask.h5"
        run_sweep(validate_spec(small_spec()), d, backend="dask", scheduler=cluster.scheduler_address,
                  quiet=True)
    l = tmp_path / "loky.h5"
    run_sweep(validate_spec(small_spec()), l, jobs=2, quiet=True)
    rd, rl = read_all(d), read_all(l)
    for k in rd:
        assert np.array_equal(rd[k], rl[k], equal_nan=True), k


# -- crash safety ----------------------------------------------------------------------
def _spec_file(tmp_path, **over):
    spec = small_spec(chunk_size=2, grid={"E": {"log": [6e3, 2e4], "n": 4}, "nu": [0.3, 0.4, 0.45],
                                          "C_ela": [3e3, 3e4], "C_vis": [3e5, 3e6],
                                          "offset_mm": [-2.0, 0.0, 2.0]}, **over)
    p = tmp_path / "spec.json"
    p.write_text(json.dumps(spec))
    return p


def _cmd(spec_file, out, *extra):
    return [sys.executable, str(ROOT / "run_sweep.py"), "run", str(spec_file), "--out", str(out),
            "--jobs", "2", "--quiet", *extra]


@pytest.mark.slow
def test_kill_9_at_any_moment_leaves_a_resumable_file_with_the_same_results(tmp_path):
    spec_file = _spec_file(tmp_path)
    ref = tmp_path / "ref.h5"
    subprocess.run(_cmd(spec_file, ref), check=True, capture_output=True)
    out = tmp_path / "killed.h5"
    kills = 0
    for delay in (2.5, 3.5, 4.5, 6.0):
        proc = subprocess.Popen(_cmd(spec_file, out), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                start_new_session=True)
        time.sleep(delay)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)     # the parent and its workers, no clean-up
            proc.wait()
            kills += 1
        if out.exists():
            with h5py.File(out, "r") as f:         # opens after every kill
                assert f.attrs["format"] == "rheosweep-results"
                done = f["chunks/done"][:].astype(bool)
                st = f["points/status"][:]
                cs = f.attrs["chunk_size"]
                for c in np.flatnonzero(done):     # a chunk marked done is complete
                    assert np.all(st[c * cs:(c + 1) * cs] != 0)
    assert kills >= 1
    p = subprocess.run(_cmd(spec_file, out), capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    r1, r2 = read_all(ref), read_all(out)
    for k in r1:
        assert np.array_equal(r1[k], r2[k], equal_nan=True), k
    with h5py.File(out, "r") as f:
        assert f["complete"][()] == 1 and f["chunks/done"][:].all()


def _wait_for_done_chunks(out, proc, n=1, timeout=60.0):
    """Poll (without taking the file lock) until n chunks are committed."""
    t0 = time.time()
    while time.time() - t0 < timeout and proc.poll() is None:
        if out.exists():
            try:
                with h5py.File(out, "r", locking=False) as f:
                    if f["chunks/done"][:].sum() >= n:
                        return True
            except (OSError, KeyError):
                pass
        time.sleep(0.1)
    return False


@pytest.mark.slow
def test_ctrl_c_stops_cleanly_and_says_how_to_resume(tmp_path):
    spec = small_spec(chunk_size=2, grid={"E": {"log": [6e3, 2e4], "n": 12}, "nu": [0.3, 0.4, 0.45],
                                          "C_ela": [3e3, 3e4], "C_vis": [3e5, 3e6],
                                          "offset_mm": [-2.0, 0.0, 2.0]})
    spec_file = tmp_path / "big.json"
    spec_file.write_text(json.dumps(spec))
    out = tmp_path / "int.h5"
    proc = subprocess.Popen(_cmd(spec_file, out), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert _wait_for_done_chunks(out, proc, n=3)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "resume with" in err
    assert "Warning" not in err and "Traceback" not in err, err     # nothing the user cannot act on
    with h5py.File(out, "r") as f:
        n_done = int(f["chunks/done"][:].sum())
        assert 3 <= n_done < len(f["chunks/done"])
    p = subprocess.run(_cmd(spec_file, out, "--resume"), capture_output=True, text=True)
    assert p.returncode == 0, p.stderr


@pytest.mark.slow
def test_a_result_file_of_another_spec_is_never_touched(tmp_path):
    spec_file = _spec_file(tmp_path)
    out = tmp_path / "x.h5"
    subprocess.run(_cmd(spec_file, out, "--no-refine"), check=True, capture_output=True)
    before = out.read_bytes()
    other = _spec_file(tmp_path, top_k=2)
    p = subprocess.run(_cmd(other, out), capture_output=True, text=True)
    assert p.returncode == 2 and "different sweep" in p.stderr
    assert out.read_bytes() == before
    p = subprocess.run(_cmd(other, tmp_path / "none.h5", "--resume"), capture_output=True, text=True)
    assert p.returncode == 2 and "does not exist" in p.stderr


# -- fitting ---------------------------------------------------------------------------
def _synthetic(tmp_path, model, truth, noise_mm, seed=0):
    """Table I replaced by data the engine generates itself, plus Gaussian reading noise: a copy
    of the ultrasonic scene file whose marker file holds the synthetic positions. Returns the
    scene file's path (a spec's ``scene``)."""
    spec = validate_spec(small_spec(model=model, grid={k: [v] for k, v in truth.items()}))
    res = evaluate_points(spec.data, spec.points())
    assert res["status"][0] == STATUS_OK
    rng = np.random.default_rng(seed)
    data = res["disp_mm"][0] + noise_mm * rng.standard_normal(res["disp_mm"][0].shape)
    scene = spec.scene
    src = scene.scene.source
    ini = scene.scene.markers.initial_image_mm
    times = scene.scene.markers.nominal_times_s
    rows = ["trial,marker,t_s,x_mm,y_mm"]
    num = lambda v: repr(float(v))                   # every digit: the file holds the data to round-off
    for c, (t, m) in enumerate(scene.labels()):
        rows.append(f"{t},{m},0,{num(ini[c, 0])},{num(ini[c, 1])}")
        for k, ts in enumerate(times):
            x, y = ini[c] + data[k, c]
            rows.append(f"{t},{m},{num(ts)},{num(x)},{num(y)}")
    (tmp_path / "data").mkdir(exist_ok=True)
    (tmp_path / src["markers_file"]).write_text("\n".join(rows) + "\n")
    for name, text in src["files"].items():         # the other files the scene names (published errors)
        if name != src["markers_file"]:
            (tmp_path / name).write_text(text)
    path = tmp_path / "synthetic_ultrasonic.toml"
    path.write_text(src["toml"])
    from sweep.engine.model import scene_model
    from sweep.scenes import load_scene_file

    syn = scene_model(load_scene_file(path).source)
    assert np.abs(syn.measured() - data).max() < 1e-12        # the data went in through the file
    return str(path)


@pytest.mark.slow
def test_elastic_fit_recovers_known_parameters_from_noisy_synthetic_data(tmp_path):
    truth = dict(E=1.3e4, nu=0.38, offset_mm=1.2)
    scene = _synthetic(tmp_path, "elastic", truth, noise_mm=0.05)
    spec = validate_spec(small_spec(scene=scene, model="elastic", grid={"E": {"log": [5e3, 4e4], "n": 7},
                                                           "nu": [0.25, 0.35, 0.45],
                                                           "offset_mm": {"lin": [-4, 4], "n": 5}},
                                    refine={"starts": 2, "maxfev": 300}))
    out = tmp_path / "syn.h5"
    s = run_sweep(spec, out, jobs=1, quiet=True)
    fit = s["refined"]["joint_same_offset"]["params"]
    assert abs(fit["E"] / truth["E"] - 1) < 0.03
    assert abs(fit["nu"] - truth["nu"]) < 0.02
    assert abs(fit["offset_mm"] - truth["offset_mm"]) < 0.3
    assert s["refined"]["joint_same_offset"]["rms_mm"] < 0.07     # ~ the noise level
    assert s["refined"]["joint_same_offset"]["rms_mm"] <= s["best"]["joint_same_offset"]["rms_mm"]


@pytest.mark.slow
def test_three_element_fit_recovers_the_identifiable_combination(tmp_path):
    """One snapshot at 6 s sees the creep compliance J(6 s), nu and the offset, not E, C_ela
    and C_vis one by one (correspondence principle): recover those, and show the rest is free."""
    truth = dict(E=1.2e4, nu=0.35, C_ela=2e4, C_vis=8e5, offset_mm=-1.0)
    scene = _synthetic(tmp_path, "three_element", truth, noise_mm=0.02)
    spec = validate_spec(small_spec(scene=scene, grid={"E": {"log": [6e3, 2.4e4], "n": 5}, "nu": [0.3, 0.35, 0.4],
                                          "C_ela": {"log": [5e3, 8e4], "n": 3}, "C_vis": [2e5, 8e5, 3.2e6],
                                          "offset_mm": {"lin": [-2, 2], "n": 5}},
                                    refine={"starts": 2, "maxfev": 300}))
    out = tmp_path / "syn3.h5"
    s = run_sweep(spec, out, jobs=2, quiet=True)
    fit = s["refined"]["joint_same_offset"]["params"]
    J = lambda p: creep_compliance("three_element", 6.0, p["E"], p["C_ela"], p["C_vis"])
    assert abs(J(fit) / J(truth) - 1) < 0.03
    assert abs(fit["nu"] - truth["nu"]) < 0.02
    assert abs(fit["offset_mm"] - truth["offset_mm"]) < 0.3
    with h5py.File(out, "r") as f:     # grid points with equal J(6 s) fit equally well
        E, Ce, Cv = (f[f"points/{k}"][:] for k in ("E", "C_ela", "C_vis"))
        rms = f["errors/joint_same_offset/rms_mm"][:]
    Jg = creep_compliance("three_element", 6.0, E, Ce, Cv)
    good = rms < 2 * np.nanmin(rms) + 0.05
    assert np.ptp(np.log(E[good])) > 0.5      # many different E fit ...
    assert np.ptp(np.log(Jg[good])) < 0.25    # ... at nearly one J(6 s)


@pytest.mark.slow
def test_exact_fast_path_agrees_with_rk4_and_records_its_cross_check(tmp_path):
    a, b = tmp_path / "rk4.h5", tmp_path / "exact.h5"
    run_sweep(validate_spec(small_spec(refine=False, time_integration="rk4")), a, jobs=1, quiet=True)
    run_sweep(validate_spec(small_spec(refine=False, time_integration="exact", dt_fraction=0.05)), b,
              jobs=1, quiet=True)
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        da, db = fa["sim/displacement_mm"][:], fb["sim/displacement_mm"][:]
        # RK4: on the full state (0) or, where it repays its set-up, in the invariant subspace (2)
        assert np.all(fb["points/integrator"][:] == 1) and np.all(np.isin(fa["points/integrator"][:], (0, 2)))
        cc = fb["points/crosscheck_mm"][:]
        assert np.isfinite(cc).sum() >= 1 and np.nanmax(cc) < 1e-3     # RK4 at 0.05 of its limit
        assert np.abs(da - db).max() < 0.02     # the default RK4 step (0.25 of the limit)
        assert "quasi-static" in fa.attrs["form_reason"]


def test_locking_guard_warns_for_the_right_diagonal_pattern(tmp_path):
    s = validate_spec(small_spec(hypotheses={"nx": 12, "ny": 5, "pattern": "right"}))
    assert s["warnings"] and "lock" in s["warnings"][0]
    assert not validate_spec(small_spec())["warnings"]


def test_mr_bar_scene_pushes_marker_5_down_and_models_differ_on_release():
    base = {"scene": "mr_bar", "chunk_size": 8, "top_k": 2, "refine": False,
            "hypotheses": {"nx": 22, "ny": 10, "push_depth_mm": 2.0}}
    out = {}
    for model, grid in (("elastic", {"E": [1e4], "nu": [0.4]}),
                        ("maxwell", {"E": [1e4], "nu": [0.4], "C": [1e5]})):
        spec = validate_spec(dict(base, model=model, grid=grid))
        res = evaluate_points(spec.data, spec.points())
        assert res["status"][0] == STATUS_OK, res["reason"][0]
        out[model] = res["disp_mm"][0]                      # (state, marker, xy)
    el, mx = out["elastic"], out["maxwell"]
    m5 = 4
    assert -2.0 < el[0, m5, 1] < -0.5                       # pushed 2 mm at the top, 7 mm above it
    assert abs(el[1, m5, 1]) < 1e-9                          # elastic: back after the release
    assert mx[1, m5, 1] < 0.5 * mx[0, m5, 1] < 0             # Maxwell (tau = 10 s, 60 s held): stays down
    far = 0                                                  # marker 1 at x = 12, far from the bar
    assert abs(el[0, far, 1]) < abs(el[0, m5, 1])


# -- the vectorised evaluation against a per-point build --------------------------------
@pytest.mark.parametrize("integration", ["rk4", "exact"])
def test_batched_evaluation_equals_each_point_built_and_simulated_alone(integration):
    """evaluate_points groups, dedupes and gathers by array indexing; every point must equal
    the one built from scratch (its own problem, load, observation operator and simulation)."""
    from kernels import material_batch, simulate, simulate_exact
    from sweep.engine.evaluate import material_arrays

    spec = validate_spec(dict(small_spec(), time_integration=integration, hypotheses=dict(nx=12, ny=5), grid=dict(
        E=[6e3, 2e4], nu=[0.3, 0.45], C_ela=[3e3, 3e4], C_vis=[3e5], offset_mm=[-2.0, 2.0],
        floor=["fixed", "sliding"], marker_height_mm=[10.0, 14.0])))
    pts = spec.points()
    order = np.random.default_rng(0).permutation(len(pts["E"]))[:40]      # scrambled, mixed groups
    pts = {k: v[order] for k, v in pts.items()}
    res = evaluate_points(spec.data, pts)
    scene = spec.scene
    hyp_names = set(scene.defaults())
    n_exact = 0
    for i in range(len(order)):
        hyp = scene.check(dict(spec["hypotheses"], **{k: (v[i] if isinstance(v[i], str) else float(v[i]))
                                                      for k, v in pts.items() if k in hyp_names}))
        off = float(pts["offset_mm"][i])
        prob = scene.problem(hyp, off)
        prob = prob.with_loads(list(prob.loads) + scene.loads(hyp, [off], prob.mesh))
        mats = material_batch("three_element", **material_arrays(
            "three_element", {k: pts[k][[i]] for k in ("E", "nu", "C_ela", "C_vis")}, scene.plane(hyp)))
        op, _ = scene.observation(hyp, prob.mesh)
        exact = integration == "exact"              # force control on either floor: the exact path
        if exact:
            u = simulate_exact(prob, mats, scene.t_out(hyp)).u[:, :, 0]
            n_exact += 1
        else:
            u = simulate(prob, mats, scene.t_out(hyp), safety=spec.data["step_fraction"]).u[:, :, 0]
        ref = (op @ u.T).T.reshape(res["disp_mm"].shape[1:]) * 1e3
        assert res["status"][i] == STATUS_OK
        assert (res["integrator"][i] == 1) == exact      # 0 or 2 (RK4 in the subspace) otherwise
        assert np.allclose(res["disp_mm"][i], ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max()), i
    assert (n_exact > 0) == (integration == "exact")


# -- what a result file keeps -------------------------------------------------------------
def test_an_errors_only_file_holds_the_same_errors_and_fits_and_is_smaller(tmp_path):
    """store = "errors": no per-point displacements, reasons as codes; every stored error, status,
    reason and fit (the top-k displacements recomputed) equals the full file's, bit for bit."""
    from sweep.engine.storage import reason_counts, verify

    grid = {"E": [0.0, 1e4], "nu": [0.3], "C_ela": [0.0, 3e5], "C_vis": [1e-2, 3e5], "offset_mm": [-2.0, 0.0]}
    full, lean = tmp_path / "full.h5", tmp_path / "lean.h5"
    run_sweep(validate_spec(small_spec(grid=grid)), full, jobs=1, quiet=True)
    run_sweep(validate_spec(small_spec(grid=grid, store="errors", chunk_size=3)), lean, jobs=2, quiet=True)
    with h5py.File(full, "r") as a, h5py.File(lean, "r") as b:
        assert "sim/displacement_mm" not in b and "points/reason" not in b
        for grp in ("errors", "best", "refined"):
            names = []
            a[grp].visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
            assert names
            for n in names:        # numbers NaN-equal; the interval's names and reason as bytes
                x, y = a[grp][n][()], b[grp][n][()]
                assert np.array_equal(x, y, equal_nan=np.asarray(x).dtype.kind == "f"), (grp, n)
        assert "paper_t1_m2-4" in b["errors"] and "paper_t1_m2-4" not in a["errors"]
        assert np.array_equal(a["points/status"][:], b["points/status"][:])
        text = b["reasons/text"][:][b["points/reason_code"][:].astype(int)]
        assert list(text) == [r[:len(r)] for r in a["points/reason"][:]]
        assert (a["points/status"][:] != 1).sum() >= 3          # the grid's rejected and unstable points
    assert reason_counts(full) == reason_counts(lean)
    assert verify(lean)["damaged"] == []
    per_point = lambda path: sum(h5py.File(path, "r")[n].id.get_storage_size() for n in _row_names(path))
    assert per_point(lean) < 0.4 * per_point(full)       # 240-byte reasons and displacements gone
    with h5py.File(lean, "r+") as f:         # damage a reason's text: the chunks using it are caught
        code = int(f["points/reason_code"][:].max())
        f["reasons/text"][code] = b"tampered"
        users = np.unique(np.flatnonzero(f["points/reason_code"][:] == code) // int(f.attrs["chunk_size"]))
    assert verify(lean)["damaged"] == users.tolist()


def _row_names(path):
    from sweep.engine.storage import row_datasets

    with h5py.File(path, "r") as f:
        return row_datasets(f)


def test_an_errors_only_file_refuses_the_verdict_with_a_reason(tmp_path):
    from sweep.analyses.verdict import VerdictError, verdict

    out = tmp_path / "lean.h5"
    run_sweep(validate_spec(small_spec(store="errors")), out, jobs=1, quiet=True)
    with pytest.raises(VerdictError, match='store = "displacements"'):
        verdict(out, tmp_path / "v")


def test_the_joint_best_fit_is_the_brute_force_one(tmp_path):
    """joint: shared materials and hypotheses, each trial at its own best offset; checked
    against a loop over every combination (the engine reduces over the offset axis by strides)."""
    import itertools

    out = tmp_path / "r.h5"
    spec = validate_spec(small_spec(grid=dict(small_spec()["grid"], marker_height_mm=[10.0, 14.0]),
                                    hypotheses={"nx": 12, "ny": 5}))
    run_sweep(spec, out, jobs=1, quiet=True, refine=False)
    axes = spec.axes()
    names = list(axes)
    shape = [len(axes[n]) for n in names]
    ax = names.index("offset_mm")
    with h5py.File(out, "r") as f:
        e = {t: f[f"errors/trial_{t}/rms_mm"][:].reshape(shape) for t in (1, 2)}
        n = {t: np.isfinite(f["markers/measured_mm"][:][:, [c for c, (tt, m) in enumerate(spec.scene.labels())
                                                            if tt == t]]).sum() for t in (1, 2)}
        best = []
        for combo in itertools.product(*[range(k) for i, k in enumerate(shape) if i != ax]):
            rows, errs = [], []
            for t in (1, 2):
                cut = list(combo[:ax]) + [slice(None)] + list(combo[ax:])
                k = int(np.argmin(e[t][tuple(cut)]))
                errs.append(e[t][tuple(cut)][k])
                cut[ax] = k
                rows.append(int(np.ravel_multi_index(tuple(cut), shape)))
            best.append((np.sqrt((n[1] * errs[0] ** 2 + n[2] * errs[1] ** 2) / (n[1] + n[2])), rows))
        best.sort(key=lambda b: b[0])
        assert np.isclose(f["best/joint/rms_mm"][0], best[0][0], rtol=1e-12)
        assert f["best/joint/index"][0].tolist() == best[0][1]
        assert f["best/joint/E"][0] == f["points/E"][best[0][1][0]]


def test_top_k_is_the_stable_sort_prefix():
    from sweep.engine.fitting import top_k

    rng = np.random.default_rng(1)
    for _ in range(200):
        m = rng.choice([0.1, 0.2, 0.3, np.inf], size=rng.integers(1, 60)) if rng.random() < 0.5 \
            else rng.random(rng.integers(1, 60))
        k = int(rng.integers(1, 8))
        assert top_k(m, k).tolist() == np.argsort(m, kind="stable")[:k].tolist()


def test_auto_chunks_are_powers_of_two_within_their_limits_and_small_grids_stay_in_process():
    from sweep.engine.choices import MAX_CHUNK, TASKS_PER_WORKER, choose_chunk

    spec = validate_spec(small_spec(chunk_size="auto"))
    P = spec.n_points()
    for jobs in (1, 2, 3):
        cs, why, in_process = choose_chunk(spec, jobs)
        assert in_process == (jobs > 1) == ("computed in-process" in why)   # 36 points: less than a worker's start
        if in_process:       # no workers to balance: one task of the whole small grid, its fixed cost paid once
            assert cs == P and "the grid's size" in why, (cs, why)
        else:
            assert cs & (cs - 1) == 0 and 1 <= cs <= min(MAX_CHUNK, -(-P // (TASKS_PER_WORKER * jobs))), (cs, why)
    assert choose_chunk(validate_spec(small_spec(chunk_size=5)), 2) == (5, "5 points per task (set in the spec)",
                                                                        False)
    with pytest.raises(SpecError, match="chunk_size"):
        validate_spec(small_spec(chunk_size="big"))


def test_a_costly_simulation_is_a_task_of_its_own_and_is_measured_no_further(monkeypatch):
    """Where one simulation takes more than a task's seconds (a finite-strain point: ~15 s on the MR bar), the
    chunk is the points that share it (here the marker heights, observation-only), found from that one
    simulation run twice: the samples of 8 and 16 blocks would cost a share of a small grid."""
    from sweep.engine import choices, evaluate

    spec = validate_spec(small_spec(chunk_size="auto", hypotheses={"nx": 12, "ny": 5},
                                    grid=dict(small_spec()["grid"], marker_height_mm=[8.0, 12.0, 16.0])))
    sizes = []
    real = evaluate.evaluate_points
    monkeypatch.setattr(evaluate, "evaluate_points", lambda data, pts, **kw: sizes.append(len(pts["E"])) or
                        real(data, pts, **kw))
    ticks = iter(np.arange(0.0, 100.0, 1.5))           # every reading of the clock 1.5 s after the last
    cs, why, in_process = choices.choose_chunk(spec, 2, clock=lambda: next(ticks))
    assert sizes == [3, 3]                              # one simulation (3 marker heights), run twice
    assert (cs, in_process) == (3, False)
    assert why == ("3 points per task (measured 1.5 s for one simulation, more than a task's 1 s: a task per "
                   "simulation, the 3 points that share it)")
    sizes.clear()                                       # a first run of 12 s: costly already, not run again
    ticks = iter(np.arange(0.0, 100.0, 12.0))
    cs, why, _ = choices.choose_chunk(spec, 2, clock=lambda: next(ticks))
    assert sizes == [3] and cs == 3 and "measured 12 s for one simulation with its set-up" in why, (sizes, why)
    sizes.clear()
    cs, why, _ = choices.choose_chunk(spec, 2)            # the real clock: cheap points, measured in full
    assert len(sizes) == 5 and "ms per point" in why, (sizes, why)


def test_the_chunks_are_part_of_a_runs_plan_and_the_run_keeps_them(tmp_path, monkeypatch):
    """plan(inp, jobs) chooses the chunks (with the measured costs in the reason) apart from
    the digest; a run of that plan uses them without measuring again, stores them, and the
    plan read back from the file (a resume's) carries the file's chunks."""
    from sweep.engine import choices, runner
    from sweep.engine.spec import plan, read_spec, stored_plan

    inp = read_spec(small_spec(chunk_size="auto"))
    bare, planned = plan(inp), plan(inp, jobs=2)
    assert bare.chunks is None and bare.digest == planned.digest
    ch = planned.chunks
    assert ch.jobs == 2 and ch.chunk_size == 36 and "measured" in ch.reason
    assert ch.in_process                               # 36 points: less work than a worker's start
    calls = []
    monkeypatch.setattr(runner, "plan_chunks", lambda spec, jobs: calls.append(jobs) or choices.plan_chunks(spec, jobs))
    out = tmp_path / "x.h5"
    runner.run_sweep(planned, out, jobs=2, quiet=True, refine=False)
    assert calls == []                                 # the plan's chunks, not measured again
    with h5py.File(out, "r") as f:
        assert int(f.attrs["chunk_size"]) == ch.chunk_size and f.attrs["chunk_reason"] == ch.reason
    back = stored_plan(out, inp)
    assert back.digest == planned.digest and (back.chunks.chunk_size, back.chunks.reason) == (ch.chunk_size, ch.reason)
    runner.run_sweep(bare, tmp_path / "y.h5", jobs=1, quiet=True, refine=False)
    assert calls == [1]                                # a plan without chunks: planned by the run


def test_an_errors_only_file_of_format_4_is_verified_by_its_own_digest(tmp_path):
    """Format 5 digests (SHA-256) an errors-only chunk's reason codes and the table rows they use; a
    format-4 file (BLAKE2b of every point's text) still verifies, and damage to its table is still
    caught."""
    from sweep.engine import storage

    grid = {"E": [0.0, 1e4], "nu": [0.3], "C_ela": [0.0, 3e5], "C_vis": [1e-2, 3e5], "offset_mm": [-2.0, 0.0]}
    lean = tmp_path / "lean.h5"
    run_sweep(validate_spec(small_spec(grid=grid, store="errors", chunk_size=3)), lean, jobs=1, quiet=True)
    assert storage.verify(lean)["damaged"] == []
    with h5py.File(lean, "r+") as f:          # the same file as format 4 wrote it
        f.attrs["format_version"] = 4
        names, cs, P = storage.row_datasets(f), int(f.attrs["chunk_size"]), int(f.attrs["n_points"])
        old = f["chunks/digest"][:]
        for c in range(f["chunks/done"].shape[0]):
            rows = {n: f[n][c * cs:min((c + 1) * cs, P)] for n in names}
            f["chunks/digest"][c] = storage.chunk_digest(c, storage._digested(f, rows), 4)
        assert not np.array_equal(old, f["chunks/digest"][:])       # the two formats digest differently
        f.attrs["attrs_checksum"] = storage.attrs_digest(f)
        code = int(f["points/reason_code"][:].max())
        users = np.unique(np.flatnonzero(f["points/reason_code"][:] == code) // cs)
    assert storage.check_file(lean)["damaged"] == []
    with h5py.File(lean, "r+") as f:
        f["reasons/text"][code] = b"tampered"
    assert storage.verify(lean)["damaged"] == users.tolist()


@pytest.mark.slow
def test_workers_whose_caches_grow_are_not_restarted_as_leaking():
    """loky restarts a worker whose resident memory grew past a fixed limit, taking it for a
    leak; a 3D sweep's problem caches grow past any such limit (4.4 GiB, 'A worker stopped
    while some jobs were given to the executor'). The engine's workers keep their caches: the
    limit is set to 1 byte here, as for caches outgrowing any fixed bound, and every task must
    still run in one of the two first workers, with no warning."""
    import warnings

    import joblib

    from sweep.engine.runner import _worker_setup, loky_backend

    def task(runner_pid, held=[]):
        _worker_setup(runner_pid)
        from joblib.externals.loky import process_executor
        process_executor._MAX_MEMORY_LEAK_SIZE = 1      # any growth now exceeds loky's limit
        held.append(np.ones(2_000_000))                 # a cache that grows, 16 MB a task
        time.sleep(1.2)                                 # past loky's 1 s between its checks
        return os.getpid()

    from sweep.engine.runner import shutdown_workers

    shutdown_workers()        # a fresh pool: the workers' first task is this test's
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pids = joblib.Parallel(n_jobs=2, backend=loky_backend())(
            joblib.delayed(task)(os.getpid()) for _ in range(6))
    shutdown_workers()
    assert len(set(pids)) <= 2, f"workers were restarted as leaking: {pids}"
    assert not [w for w in caught if "worker stopped" in str(w.message)], [str(w.message) for w in caught]
