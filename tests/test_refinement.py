"""The refinement reaches a known optimum, says how it stopped, and is never worse than its start.

The data are made by ``kernels`` alone (``tests/data/my_experiment/make_data.py``'s generator,
on the sweep's own 24 x 10 mesh, closed form in time, unrounded, nothing missing) at a
hidden material that is no grid point: the optimum is that material with zero residual, so
how close the refined fit comes to it measures the optimiser, not the model.
"""
import json
import math
import shutil
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "tests" / "data" / "my_experiment"
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(EXAMPLE))
import make_data  # noqa: E402

TRUTH = dict(E=10.7e3, nu=0.362, C_ela=2.3e4, C_vis=3.1e5)


@pytest.fixture(scope="module")
def exact_data(tmp_path_factory):
    """A copy of the example scene whose markers.csv holds the unrounded truth."""
    d = tmp_path_factory.mktemp("synthetic")
    shutil.copy(EXAMPLE / "my_experiment.toml", d / "my_experiment.toml")
    saved = make_data.NX, make_data.NY, dict(make_data.TRUTH)
    make_data.NX, make_data.NY = 24, 10
    make_data.TRUTH.clear()
    make_data.TRUTH.update(TRUTH)
    try:
        pos = make_data.true_marker_positions(np.random.default_rng(make_data.SEED))
        times = np.round(np.arange(0.0, make_data.T_END_S + 1e-9, make_data.FRAME_STEP_S), 6)
        disp = make_data.simulate_markers(pos, times[1:])
    finally:
        make_data.NX, make_data.NY = saved[0], saved[1]
        make_data.TRUTH.clear()
        make_data.TRUTH.update(saved[2])
    lines = ["trial,marker,t_s,x_mm,y_mm"]
    for trial in sorted(pos):
        frames = np.concatenate([pos[trial][None], pos[trial][None] + disp[trial]])
        img = make_data.to_image(frames)
        for k, t in enumerate(times):
            for m in range(img.shape[1]):
                lines.append(f"{trial},{m + 1},{t:g},{float(img[k, m, 0])!r},{float(img[k, m, 1])!r}")
    (d / "markers.csv").write_text("\n".join(lines) + "\n")
    return d / "my_experiment.toml"


def _spec(scene, metric="rms", maxfev=200):
    return {"scene": str(scene), "model": "three_element", "form": "quasi_static",
            "time_integration": "exact", "metric": metric, "top_k": 3, "chunk_size": 64,
            "grid": {"E": {"log": [6e3, 2.4e4], "n": 3}, "nu": [0.3, 0.4], "C_ela": {"log": [1e4, 4e4], "n": 2},
                     "C_vis": {"log": [2e5, 8e5], "n": 2}},
            "hypotheses": {"nx": 24, "ny": 10}, "refine": {"starts": 1, "maxfev": maxfev}}


def _run(spec, out):
    from sweep.engine.runner import run_sweep
    from sweep.engine.spec import validate_spec

    return run_sweep(validate_spec(spec), out, jobs=1, quiet=True)


@pytest.mark.slow
def test_refinement_reaches_the_known_optimum_to_its_tolerance(exact_data, tmp_path):
    from sweep.engine.fitting import fit_table

    out = tmp_path / "r.h5"
    _run(_spec(exact_data), out)
    with h5py.File(out, "r") as f:
        for target in ("trial_1", "trial_2", "joint_same_offset", "joint"):
            g, b = f[f"refined/{target}"], f[f"best/{target}"]
            assert int(g["status"][0]) in (1, 2, 3, 4), (target, int(g["status"][0]))
            assert g["rms_mm"][0] < 1e-6, (target, g["rms_mm"][0], b["rms_mm"][0])
            assert b["rms_mm"][0] > 0.05                      # the grid alone is far from it
            for k, v in TRUTH.items():
                got = float(g[k][0])
                assert abs(math.log(got / v) if k != "nu" else got - v) < 1e-5, (target, k, got, v)
            assert np.allclose(g["offset_mm"][0], 0.0, atol=1e-4)
            assert g["njev"][0] >= 1 and g["optimality"][0] < 1e-6
        # the grid's best sits on three edges, which the file stores; the refined fit on none
        names = f["best/trial_1/on_edge"].attrs["parameters"].split(",")
        flags = dict(zip(names, f["best/trial_1/on_edge"][0]))
        assert flags == {"E": 0, "nu": 1, "C_ela": 1, "C_vis": -1, "offset_mm": 0}, flags
        assert not f["refined/trial_1/on_edge"][0].any()
    table = fit_table(out)
    assert "converged" in table and "least squares, ftol 1e-10" in table


def test_a_refinement_stopped_by_its_cap_says_so_and_is_not_worse_than_its_start(exact_data, tmp_path):
    from sweep.engine.fitting import fit_table

    out = tmp_path / "r.h5"
    _run(_spec(exact_data, maxfev=2), out)
    with h5py.File(out, "r") as f:
        g, b = f["refined/trial_1"], f["best/trial_1"]
        assert int(g["status"][0]) == 0 and int(g["nfev"][0]) <= 2
        assert g["rms_mm"][0] <= b["rms_mm"][0]
    assert "stopped at the evaluation cap (not converged)" in fit_table(out)


@pytest.mark.slow
def test_max_metric_refinement_is_never_worse_than_its_start(exact_data, tmp_path):
    out = tmp_path / "r.h5"
    _run(_spec(exact_data, metric="max", maxfev=60), out)
    with h5py.File(out, "r") as f:
        for target in ("trial_1", "joint"):
            g, b = f[f"refined/{target}"], f[f"best/{target}"]
            assert g["max_mm"][0] <= b["max_mm"][0] + 1e-12
            assert int(g["status"][0]) in (0, 2, 5)


@pytest.mark.slow
def test_the_refinement_over_two_workers_writes_what_one_process_does(exact_data, tmp_path, monkeypatch):
    """Every (target, start) a task of the run's workers (sweep.engine.runner.WorkerPool): the refined fits,
    their evaluations and statuses are bit for bit those of the refinement in one process."""
    import sweep.engine.fitting as fitting
    from sweep.engine.runner import run_sweep
    from sweep.engine.spec import validate_spec

    pooled = []
    real = fitting._refine_pooled
    monkeypatch.setattr(fitting, "_refine_pooled", lambda *a: pooled.append(a[3]) or real(*a))

    spec = _spec(exact_data, maxfev=20)
    spec["refine"]["starts"] = 2                  # 8 tasks: 4 targets x 2 starts
    files = {}
    for jobs in (1, 2):
        files[jobs] = tmp_path / f"j{jobs}.h5"
        run_sweep(validate_spec(spec), files[jobs], jobs=jobs, quiet=True)
    assert len(pooled) == 1 and pooled[0].jobs == 2      # one process, then the pool of two
    with h5py.File(files[1], "r") as a, h5py.File(files[2], "r") as b:
        names = []
        a["refined"].visit(lambda n: names.append(n) if isinstance(a["refined"][n], h5py.Dataset) else None)
        assert len(names) > 40
        for n in names:
            x, y = a["refined"][n][()], b["refined"][n][()]
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), n
        assert np.isfinite(a["refined/joint/rms_mm"][:]).all() and (a["refined/joint/nfev"][:] > 0).all()


def _wait_for_stop(seconds, *, stop, note):
    """A pool task: returns its pid, or raises KeyboardInterrupt (as a refinement does) once stopped;
    tells ``note`` 7 points simulated (as a refinement tells its evaluations)."""
    import os
    import time

    t0 = time.time()
    note(7)
    while time.time() - t0 < seconds:
        if stop.requested:
            raise KeyboardInterrupt
        time.sleep(0.01)
    return os.getpid()


def test_a_worker_pool_runs_its_tasks_in_the_workers_and_ends_them_on_a_stop():
    """The refinement's pool: tasks run in worker processes, what they simulate reaches the progress
    display, and the runner's stop (the first Ctrl-C) ends a running task at its next check (it comes back
    as None), not when it would have finished."""
    import os
    import threading
    import time

    from sweep.engine.runner import WorkerPool, _StopRequest, shutdown_workers

    stop = _StopRequest()
    try:
        pool = WorkerPool(2, stop)
        got = dict(pool(_wait_for_stop, [(0.05,), (0.05,), (0.05,)]))
        assert sorted(got) == [0, 1, 2] and os.getpid() not in got.values(), got
        t0, seen = time.time(), []
        threading.Timer(2.0, stop.request).start()        # Ctrl-C, 2 s into two tasks of 60 s
        i, res = next(iter(pool(_wait_for_stop, [(60.0,), (60.0,)], seen.append)))
        took = time.time() - t0
        assert 14 in seen, seen               # the two running tasks' notes, summed, reached the watcher
        # the first task back came back stopped (None), soon after the stop, not after its 60 s
        assert res is None and 2.0 <= took < 10, (res, took)
        assert not stop.files            # the pool's stop file is gone with its call
    finally:
        shutdown_workers(kill=True)


@pytest.mark.slow
def test_a_resumed_refinement_keeps_the_targets_its_stopped_run_wrote(exact_data, tmp_path, monkeypatch):
    """A run stopped in its refinement keeps each target it finished (written whole when its starts end):
    the resume refines only the others, and the file ends as an undisturbed run's, bit for bit."""
    import sweep.engine.fitting as fitting

    spec = _spec(exact_data, maxfev=20)
    ref = tmp_path / "ref.h5"
    _run(spec, ref)
    out = tmp_path / "resumed.h5"
    shutil.copy(ref, out)
    with h5py.File(out, "r+") as f:          # as a run stopped before trial_2 and joint were written
        for t in ("trial_2", "joint"):
            g = f[f"refined/{t}"]
            g["rms_mm"][:] = np.nan
            g["status"][:] = -2
        f["complete"][()] = 0
    calls = []
    real = fitting._refine_start
    monkeypatch.setattr(fitting, "_refine_start", lambda spec_, target, *a, **kw: calls.append(target) or
                        real(spec_, target, *a, **kw))
    summary = _run(spec, out)
    assert sorted(calls) == ["joint", "trial_2"], calls
    assert set(summary["refined"]) == {"trial_1", "trial_2", "joint_same_offset", "joint"}
    with h5py.File(ref, "r") as a, h5py.File(out, "r") as b:
        assert int(b["complete"][()]) == 1
        for grp in ("refined", "best"):
            names = []
            a[grp].visit(lambda n: names.append(n) if isinstance(a[grp][n], h5py.Dataset) else None)
            for n in names:
                x, y = a[grp][n][()], b[grp][n][()]
                assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), (grp, n)


def test_a_refinement_next_to_refused_points_steps_away_and_says_so(exact_data, tmp_path, monkeypatch):
    """The engine refuses every point whose dashpot is stiffer than C_vis = 2.8e5 Pa s here (as a
    finite-strain solve fails where a material cannot carry its load), while the data's optimum is
    C_vis = 3.1e5 Pa s, inside that region, and the grid's best (2e5) outside it. Each refinement ends on
    the region's edge, never on a refused point. Its forward Jacobian, whose steps there point into the
    region, steps away from it: a projected gradient of the misfit's size, where differencing the refused
    stand-in gave about 1e9 and froze the trust region. The refused points it met are counted, stored and
    named by the table's refinement line."""
    import sweep.engine.fitting as fitting
    from sweep.engine.fitting import fit_table
    from sweep.engine.objective import Evaluation, ParameterSpace

    edge = 2.8e5
    real = fitting.evaluate

    def refusing(space: ParameterSpace, spec, X, *a, **kw):
        ev = real(space, spec, X, *a, **kw)
        stiff = (np.asarray(space.points(np.atleast_2d(X))[0]["C_vis"], dtype=float).reshape(len(ev.ok), -1)
                 > edge).any(axis=1)
        R = np.where(stiff[:, None], np.nan, ev.residuals)
        return Evaluation(R, ev.displacement, ev.runs, ev.ok & ~stiff,
                          tuple("refused (test)" if s else r for s, r in zip(stiff, ev.reason)), ev.force)

    monkeypatch.setattr(fitting, "evaluate", refusing)
    out = tmp_path / "edge.h5"
    _run(_spec(exact_data, maxfev=60), out)
    with h5py.File(out, "r") as f:
        for target in ("trial_1", "trial_2"):
            g, b = f[f"refined/{target}"], f[f"best/{target}"]
            assert np.isclose(b["C_vis"][0], 2e5), b["C_vis"][0]       # the grid's best, outside the region
            assert 2.2e5 < g["C_vis"][0] <= edge, g["C_vis"][0]       # moved, and stopped on its edge
            assert g["rms_mm"][0] < b["rms_mm"][0]
            assert g["refused"][0] > 0
            assert np.isfinite(g["optimality"][0]) and g["optimality"][0] < 1e3, g["optimality"][0]
    text = fit_table(out)
    assert "of its simulated points refused" in text, text
