"""The multi-fidelity grid (sweep/engine/fidelity.py): a grid ranked on a coarser mesh, its
candidates re-evaluated on the budget mesh, reports the same top-k and refined fits as the budget
mesh everywhere.

The selection rule is tested by brute force on random values that obey their intervals; the
engine end to end on the default sweep's scene (exact in time) and on the three-element
ultrasonic sweep with the fixed floor (RK4), each against the same sweep with
``grid_mesh = "budget"``; and a damaged chunk of a finished file is recomputed on the grid mesh
and its candidates re-evaluated again, to the same fits."""
import copy

import h5py
import numpy as np
import pytest

from sweep.engine import fidelity
from sweep.engine.fitting import top_k
from sweep.engine.objective import min_over_offsets
from sweep.engine.runner import run_sweep
from sweep.engine.spec import DEFAULT_SPEC, SpecError, validate_spec

from resultfiles import flip


def _mixed(m_budget, m_grid, chosen):
    return np.where(chosen, m_budget, m_grid)


@pytest.mark.parametrize("seed", range(40))
def test_the_candidates_hold_the_budget_meshs_top_k_and_the_mixed_grid_ranks_like_it(seed):
    """Grid values within +-d of the budget mesh's: the true top-k are candidates, and the top-k of
    the grid with its candidates replaced is the budget mesh's top-k, in order."""
    rng = np.random.default_rng(seed)
    n, k = 400, int(rng.integers(1, 8))
    m_b = rng.uniform(0.5, 2.0, n)
    d = rng.uniform(0.0, 0.3, n) * (rng.uniform(size=n) < 0.9)
    m_g = m_b + d * rng.uniform(-1, 1, n)
    m_g[rng.integers(0, n, 5)] = np.inf                       # points not ok
    m_b = np.where(np.isfinite(m_g), m_b, np.inf)
    c = fidelity.candidates(m_g, d, k)
    assert set(top_k(m_b, k)) <= set(np.flatnonzero(c))
    assert top_k(_mixed(m_b, m_g, c), k).tolist() == top_k(m_b, k).tolist()
    assert c.sum() < n                                        # the rule leaves points out


def _joint(per_trial, axes, counts, metric):
    """The joint target's value per group, as fitting._joint_grid computes it."""
    mins = np.array([min_over_offsets(m, axes)[0] for m in per_trial])
    return fidelity.combine_trials(mins, counts, metric)


@pytest.mark.parametrize("metric", ["rms", "max"])
@pytest.mark.parametrize("seed", range(20))
def test_the_joint_targets_candidates_give_the_budget_meshs_joint_top_k(seed, metric):
    rng = np.random.default_rng(seed)
    axes = {"E": list(range(6)), "offset_mm": [-2.0, 0.0, 2.0, 4.0], "nu": [0.2, 0.3, 0.4]}
    n = 6 * 4 * 3
    k = int(rng.integers(1, 5))
    counts = np.array([[12], [8]])
    m_b = rng.uniform(0.5, 2.0, (2, n))
    d = rng.uniform(0.0, 0.25, n)
    m_g = m_b + d * rng.uniform(-1, 1, (2, n))
    chosen = fidelity.joint_candidates(m_g, d, axes, counts, metric, k)
    truth = _joint(m_b, axes, counts, metric)
    mixed = _joint(np.where(chosen[None], m_b, m_g), axes, counts, metric)
    assert top_k(mixed, k).tolist() == top_k(truth, k).tolist()
    np.testing.assert_array_equal(mixed[top_k(mixed, k)], truth[top_k(truth, k)])
    assert chosen.sum() < n


def _small_default(**over):
    """The default sweep on a smaller grid (both trials, every target, per-trial offsets)."""
    spec = copy.deepcopy(DEFAULT_SPEC)
    spec.update(name="default, small", top_k=3, refine={"starts": 1, "maxfev": 30},
                grid={"E": {"log": [4e3, 3.2e4], "n": 3}, "nu": [0.2, 0.45], "C_ela": [3e3, 3e5],
                      "C_vis": [3e4, 3e6], "offset_mm": {"lin": [-8.0, 8.0], "n": 5},
                      "marker_height_mm": [10.0, 18.0]})
    spec.update(over)
    return spec


def _fixed_floor_rk4(**over):
    """The three-element ultrasonic sweep with the fixed floor, integrated by RK4."""
    spec = _small_default(name="three-element, fixed floor, RK4", time_integration="rk4",
                          hypotheses={"floor": "fixed", "load_model": "pressure"},
                          grid={"E": {"log": [4e3, 3.2e4], "n": 3}, "nu": [0.3, 0.45], "C_ela": [3e3, 3e5],
                                "C_vis": [3e4, 3e6], "offset_mm": {"lin": [-4.0, 4.0], "n": 3},
                                "marker_height_mm": [10.0, 18.0]})
    spec.update(over)
    return spec


def _same_fits(a, b):
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        assert list(fa["best"]) == list(fb["best"])
        for t in fa["best"]:
            ga, gb = fa[f"best/{t}"], fb[f"best/{t}"]
            np.testing.assert_array_equal(ga["index"][:], gb["index"][:])
            np.testing.assert_array_equal(ga["rms_mm"][:], gb["rms_mm"][:])
            np.testing.assert_array_equal(ga["marker_error_mm"][:], gb["marker_error_mm"][:])
            # every reported grid point is on the budget mesh
            idx = np.unique(ga["index"][:])
            assert np.all(fa["points/budget_mesh"][:][idx] == 1), t
            ra, rb = fa[f"refined/{t}"], fb[f"refined/{t}"]
            for nm in ("rms_mm", "E", "nu", "C_ela", "C_vis", "offset_mm"):
                np.testing.assert_allclose(ra[nm][:], rb[nm][:], rtol=1e-9, err_msg=f"{t} {nm}")


def _check_intervals(path):
    """Every re-evaluated point moved by no more than its stated interval; most points stayed
    on the grid mesh."""
    with h5py.File(path, "r") as f:
        s = fidelity.summary(f)
        on = f["points/budget_mesh"][:] == 1
        shift, interval = f["points/grid_shift_mm"][:][on], f["points/grid_interval_mm"][:][on]
    seen = np.isfinite(shift)
    assert seen.any() and np.all(shift[seen] <= interval[seen])
    assert s["scale"] == 1.0 and s["largest_ratio"] <= 1.0
    assert 0 < s["n_reevaluated"] < s["n_points"] / 2
    return s, f_chunks(path, s)


def f_chunks(path, s):
    """How many chunks hold re-evaluated points."""
    with h5py.File(path, "r") as f:
        cs = int(f.attrs["chunk_size"])
        return np.unique(np.flatnonzero(f["points/budget_mesh"][:] == 1) // cs).size


def _outer_markers(**over):
    """The default sweep comparing markers 1 and 5 alone: the published target (trial 1, markers
    2-4) reads markers the sweep does not compare, and its intervals must cover them too."""
    return _small_default(markers=[1, 5], **over)


@pytest.mark.parametrize("make,jobs,backend", [(_small_default, 1, "loky"), (_fixed_floor_rk4, 2, "loky"),
                                                (_fixed_floor_rk4, 2, "dask"), (_outer_markers, 1, "loky")])
def test_a_coarse_grid_reports_the_budget_meshs_top_k_and_refined_fits(tmp_path, make, jobs, backend):
    """In one process, and over two workers in chunks of 8 (the candidates spread over several
    tasks), by loky and by dask."""
    if backend == "dask":
        pytest.importorskip("dask.distributed")
    coarse = validate_spec(make(grid_mesh="coarse", chunk_size=8 if jobs > 1 else "auto"))
    budget = validate_spec(make(grid_mesh="budget"))
    # one level coarser (the scene's levels halve the cells) than the budget mesh the fits use
    lv, bl = coarse["grid_level"]["level"], coarse["mesh_estimate"]["level"]
    assert [2 * a for a in lv] == bl and budget["grid_level"] is None
    assert [coarse["hypotheses"]["nx"], coarse["hypotheses"]["ny"]] == bl == budget["mesh_estimate"]["level"]
    run_sweep(coarse, tmp_path / "coarse.h5", jobs=jobs, backend=backend, quiet=True)
    run_sweep(budget, tmp_path / "budget.h5", jobs=1, quiet=True)
    with h5py.File(tmp_path / "budget.h5", "r") as f:
        assert "points/budget_mesh" not in f
    _same_fits(tmp_path / "coarse.h5", tmp_path / "budget.h5")
    _, n_chunks = _check_intervals(tmp_path / "coarse.h5")
    if jobs > 1:
        assert n_chunks > 2                  # re-evaluated as several tasks over the workers


def test_auto_ranks_on_the_coarser_mesh_only_where_points_integrate_by_rk4():
    exact = validate_spec(_small_default())
    assert exact["integration"] == "exact" and exact["grid_level"] is None
    assert "exact in time" in exact["grid_mesh_reason"]
    rk4 = validate_spec(_fixed_floor_rk4())
    assert [2 * a for a in rk4["grid_level"]["level"]] == rk4["mesh_estimate"]["level"]
    assert "RK4" in rk4["grid_mesh_reason"]
    assert " x ".join(map(str, rk4["mesh_estimate"]["level"])) in rk4["grid_mesh_reason"]
    # the coarser level's estimate is the mesh check's, above the budget mesh's
    assert rk4["grid_level"]["mesh_estimate"]["error_mm"] > rk4["mesh_estimate"]["error_mm"]


def test_a_coarse_grid_needs_a_mesh_the_engine_chose():
    with pytest.raises(SpecError, match="grid_mesh"):
        validate_spec(_small_default(grid_mesh="coarse", hypotheses={"floor": "sliding", "load_model": "pressure",
                                                                     "nx": 48, "ny": 20}))
    with pytest.raises(SpecError, match="grid_mesh"):
        validate_spec(_small_default(grid_mesh="fine"))


def test_a_damaged_chunk_is_recomputed_on_the_grid_mesh_and_its_candidates_again(tmp_path):
    spec = validate_spec(_small_default(grid_mesh="coarse", chunk_size=16))
    ref = tmp_path / "ref.h5"
    run_sweep(spec, ref, jobs=1, quiet=True)
    out = tmp_path / "damaged.h5"
    out.write_bytes(ref.read_bytes())
    with h5py.File(out, "r") as f:
        best = int(f["best/trial_1/index"][0])
    flip(out, "errors/trial_1/rms_mm", best, 3, 0x10)
    with pytest.warns(Warning, match="no longer match their checksum"):
        run_sweep(spec, out, jobs=1, quiet=True)
    _same_fits(out, ref)
    with h5py.File(out, "r") as f, h5py.File(ref, "r") as g:
        np.testing.assert_array_equal(f["points/budget_mesh"][:], g["points/budget_mesh"][:])
        np.testing.assert_array_equal(f["errors/joint_same_offset/rms_mm"][:], g["errors/joint_same_offset/rms_mm"][:])


def test_a_run_stopped_in_the_budget_mesh_phase_resumes_to_the_same_fits(tmp_path, monkeypatch):
    """Killed after its first re-evaluated chunk is written (the grid complete, the fits not yet
    made), the run resumes from its file: the candidates are chosen again on the mixed grid and
    the rest re-evaluated, to the fits of an undisturbed run."""
    from sweep.engine import storage

    spec = validate_spec(_small_default(grid_mesh="coarse", chunk_size=16))
    ref = tmp_path / "ref.h5"
    run_sweep(spec, ref, jobs=1, quiet=True)
    out = tmp_path / "stopped.h5"
    write_rows = storage.write_rows
    calls = []

    def stop_after_one(*a, **kw):
        write_rows(*a, **kw)
        calls.append(1)
        raise KeyboardInterrupt

    monkeypatch.setattr(storage, "write_rows", stop_after_one)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, out, jobs=1, quiet=True)
    monkeypatch.setattr(storage, "write_rows", write_rows)
    with h5py.File(out, "r") as f, h5py.File(ref, "r") as g:
        assert int(f["complete"][()]) == 0 and np.all(f["chunks/done"][:] == 1)
        assert 0 < int(f["points/budget_mesh"][:].sum()) < int(g["points/budget_mesh"][:].sum())
    assert storage.verify(out)["damaged"] == []              # the rewritten chunk's digest holds
    run_sweep(spec, out, jobs=1, quiet=True)
    _same_fits(out, ref)


def test_intervals_a_re_evaluation_exceeded_are_widened_and_reach_more_points(tmp_path):
    """Where a re-evaluated point moved by more than its interval (here: the intervals shrunk 50x
    after the run), every interval is taken at the largest ratio seen x INTERVAL_GROWTH, and the
    candidates grow again to cover what the narrower intervals left out."""
    spec = validate_spec(_small_default(grid_mesh="coarse"))
    out = tmp_path / "c.h5"
    run_sweep(spec, out, jobs=1, quiet=True)
    with h5py.File(out, "r+") as f:
        assert fidelity.interval_scale(f) == 1.0
        on = f["points/budget_mesh"][:] == 1
        f["points/grid_interval_mm"][...] = f["points/grid_interval_mm"][:] / 50
        shift, interval = f["points/grid_shift_mm"][:][on], f["points/grid_interval_mm"][:][on]
        seen = np.isfinite(shift) & (interval > 0)
        worst = float(np.max(shift[seen] / interval[seen]))
        assert worst > 1
        assert fidelity.interval_scale(f) == pytest.approx(worst * fidelity.INTERVAL_GROWTH)
        f["points/budget_mesh"][...] = 0                  # as if none had been re-evaluated
        narrow = fidelity.rows_to_reevaluate(f, spec, 1.0)
        wide = fidelity.rows_to_reevaluate(f, spec, worst * fidelity.INTERVAL_GROWTH)
    assert narrow.sum() < wide.sum() and np.all(wide[narrow])


def test_points_without_an_interval_are_candidates_and_points_not_ok_bound_nothing():
    """An ok point whose estimate is missing (d = inf) is re-evaluated, single and joint; a point not
    ok (m = inf, whatever its d) neither counts toward the k-th upper bound nor blocks its group."""
    m = np.array([1.0, 2.0, 5.0, np.inf, 9.0])
    d = np.array([0.1, 0.1, 0.1, np.inf, np.inf])
    assert fidelity.candidates(m, d, 1).tolist() == [True, False, False, False, True]
    axes = {"E": [0, 1, 2], "offset_mm": [0.0, 1.0]}
    per = np.array([[1.0, np.inf, 3.0, 3.1, 9.0, 8.0]])       # trial 1: E x offset, C order
    dd = np.array([0.05, np.inf, 0.05, 0.05, np.inf, 0.05])
    chosen = fidelity.joint_candidates(per, dd, axes, np.array([[4]]), "rms", 1)
    # E = 0: its offset-0 point is the best (the other is not ok); E = 2: offset 0 has no interval,
    # so its group may hold the best, and either of its offsets its minimum
    assert chosen.tolist() == [True, False, False, False, True, True]
