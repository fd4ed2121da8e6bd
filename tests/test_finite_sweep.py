"""Finite strain through the engine: the plan's measured choice, a sweep's stored result, a failed point.

Truth: the finite-strain kernel itself is checked against FElupe and closed forms in tests/test_finite.py;
here, that the engine hands finite-strain points to it unchanged (the same markers as a direct
``kernels.simulate(kinematics='finite')``), states its choice, and never stores a failed solve as ok.
"""
import json

import numpy as np
import pytest

from sweep import api
from sweep.engine.spec import validate_spec

SPEC = {"scene": "ultrasonic", "model": "elastic", "kinematics": "auto", "trials": [1],
        "grid": {"E": [1.5e3, 8e3, 3e4], "nu": 0.3, "offset_mm": 0.0, "marker_height_mm": 10.0},
        "hypotheses": {"floor": "fixed", "load_model": "pressure", "nx": 24, "ny": 10},
        "refine": False, "grid_mesh": "budget"}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("finite")
    out = {}
    for kin in ("auto", "small"):
        spec = validate_spec(dict(SPEC, kinematics=kin))
        path = d / f"{kin}.h5"
        api.run(spec, path, jobs=1)
        out[kin] = (spec, api.open_result(path))
        out[f"{kin} file"] = path
    return out


def test_auto_measures_and_states_finite_strain(runs):
    """At E = 1.5 kPa under the 500 g weight the finite-strain solve fails where small strain answers:
    the plan chooses finite strain, says why, and stores it."""
    spec, ds = runs["auto"]
    assert spec["kinematics_used"] == "finite"
    assert spec["kinematics_reason"].startswith("finite strain")
    assert ds.attrs["kinematics"] == "finite"
    assert json.loads(ds.attrs["spec_json"])["kinematics_used"] == "finite"
    assert "RK4 for every point: finite strain" in ds.attrs["integration_reason"]
    _, small = runs["small"]
    assert small.attrs["kinematics"] == "small"


def test_failed_solves_are_stored_with_their_reason_never_as_ok(runs):
    _, ds = runs["auto"]
    status = dict(zip(ds["E"].values.tolist(), ds["status"].values.tolist()))
    reason = dict(zip(ds["E"].values.tolist(), ds["reason"].values.tolist()))
    from sweep.engine.evaluate import STATUS_NAMES

    assert STATUS_NAMES[status[1.5e3]] != "ok"
    assert "failed" in reason[1.5e3] or "inverted" in reason[1.5e3]
    assert np.all(np.isnan(ds["displacement_mm"].sel(point=ds["E"] == 1.5e3).values))
    assert STATUS_NAMES[status[8e3]] == "ok" and STATUS_NAMES[status[3e4]] == "ok"


def test_the_engines_finite_points_are_the_kernels(runs):
    """The stored markers of an ok point equal a direct finite-strain simulation of the same problem
    (the scene's FE problem, observation and times), and differ from small strain by more than the
    mesh budget at the soft point (what the plan measured), by less at the stiff one."""
    from kernels import material_batch, simulate
    from sweep.engine.choices import _problem

    spec, ds = runs["auto"]
    scene = spec.scene
    hyp = scene.check(dict(floor="fixed", load_model="pressure", nx=24, ny=10, marker_height_mm=10.0))
    prob = _problem(scene, hyp, 0.0)
    from sweep.engine.evaluate import compared_mask

    obs, _ = scene.observation(hyp, prob.mesh, compared_mask(spec))
    _, small = runs["small"]
    for E, bigger in ((8e3, True), (3e4, False)):
        r = simulate(prob, material_batch("elastic", E=[E], nu=0.3), scene.t_out(hyp), observe=obs,
                     kinematics="finite", hyperelastic="neo_hookean")
        stored = ds["displacement_mm"].sel(point=ds["E"] == E).values[0]      # (state, marker, axis)
        direct = r.u[:, :, 0].reshape(r.u.shape[0], -1, 2) * 1e3      # (time, marker, axis)
        np.testing.assert_allclose(stored, direct[-stored.shape[0]:, : stored.shape[1]], atol=1e-9)
        s = small["displacement_mm"].sel(point=small["E"] == E).values[0]
        diff = np.nanmax(np.abs(stored - s))
        assert (diff > 0.1) == bigger, diff


def test_the_summary_says_what_a_finite_strain_time_error_of_zero_is(runs):
    """An elastic inertia-free sweep has no time step in either kinematics: small strain is closed form in
    time, finite strain an equilibrium per compared time solved by Newton; the run summary says which."""
    from sweep.engine.fitting import run_summary

    finite, small = (" ".join(run_summary(runs[f"{k} file"]).split()) for k in ("auto", "small"))
    assert "time: none (an equilibrium per compared time, Newton to 1e-10 of |u|)" in finite
    assert "time: exact" not in finite
    assert "time: exact (closed form in time)" in small


def test_the_3d_lever_in_finite_strain_through_the_engine(tmp_path):
    """Table II's 3D lever (mr_bar_3d: tetrahedra, the bar's prescribed push, then its release) through the
    engine in finite strain. Truth: the elastic block is back at rest once the bar is lifted (the last
    image), in either kinematics; in the deformed image the finite-strain markers differ from small strain
    by a share of the displacement of the order of the push's strain (8-16 %: measured 3-9 %). The
    release ends at rest, u = 0, which a Newton tolerance relative to |u| alone cannot reach reliably (2 of these 8
    releases failed before the rounding floor ROUNDOFF_TOL)."""
    from sweep.analyses.reduction import mr_specs

    raw = dict(mr_specs(quick=True)["3D lever"], refine=False)
    ds = {}
    for kin in ("small", "finite"):
        spec = validate_spec(dict(raw, kinematics=kin))
        api.run(spec, tmp_path / f"{kin}.h5", jobs=1)
        ds[kin] = api.open_result(tmp_path / f"{kin}.h5")
    from sweep.engine.evaluate import STATUS_NAMES

    assert all(STATUS_NAMES[s] == "ok" for s in ds["finite"]["status"].values), ds["finite"]["reason"].values
    assert ds["finite"].attrs["kinematics"] == "finite"
    fin, small = (ds[k]["displacement_mm"].values for k in ("finite", "small"))     # (point, state, marker, axis)
    assert np.abs(fin[:, -1]).max() < 1e-6            # released: at rest again
    assert ds["finite"]["time_s"].values.tolist() == [61.0, 121.001]     # the deformed and stationary images
    push = np.abs(small[:, 0]).max(axis=(1, 2))          # per point, the deformed image's largest move
    diff = np.abs(fin[:, 0] - small[:, 0]).max(axis=(1, 2))
    depth = ds["small"]["push_depth_mm"].values
    strain = depth / 25.0                                # the push over the block's 25 mm height
    assert np.all(diff > 0.2 * strain * push), (diff, push)
    assert np.all(diff < 1.5 * strain * push), (diff, push)


def test_the_3d_weight_follows_the_top_through_the_engine(tmp_path):
    """Table I's 3D scene (ultrasonic_3d: the 500 g disc on the top face), off-centre, finite strain through
    the engine. Truth: the stored markers are a direct kernel solve of the scene's problem, whose weight is
    the disc fixed in space (kernels.FollowingDisc), and not the solve with that disc as a dead load, which
    differs by more than the solver tolerance: the engine hands the 3D weight's following rule on."""
    import dataclasses

    from kernels import FEProblem, FollowingDisc, material_batch, simulate
    from sweep.engine.choices import _problem
    from sweep.engine.evaluate import STATUS_NAMES, compared_mask

    raw = {"scene": "ultrasonic_3d", "model": "elastic", "kinematics": "finite", "trials": [1], "refine": False,
           "grid": {"E": [1.2e4], "nu": 0.4, "offset_mm": 15.0, "marker_height_mm": 10.0},
           "hypotheses": {"floor": "fixed", "load_model": "pressure", "nx": 6, "ny": 2, "nz": 6},
           "grid_mesh": "budget"}
    spec = validate_spec(raw)
    api.run(spec, tmp_path / "w3d.h5", jobs=1)
    ds = api.open_result(tmp_path / "w3d.h5")
    assert ds.attrs["kinematics"] == "finite"
    assert STATUS_NAMES[int(ds["status"].values[0])] == "ok", ds["reason"].values
    scene = spec.scene
    hyp = scene.check(dict(spec["hypotheses"], marker_height_mm=10.0))
    prob = _problem(scene, hyp, 15.0)
    assert isinstance(prob.loads[0].follow, FollowingDisc)
    obs, _ = scene.observation(hyp, prob.mesh, compared_mask(spec))
    m = material_batch("elastic", E=[1.2e4], nu=0.4)
    run = lambda p: simulate(p, m, scene.t_out(hyp), observe=obs, kinematics="finite",
                             hyperelastic="neo_hookean").u[:, :, 0]
    dead = FEProblem(prob.mesh, prob.thickness, prob.density, prob.schedule,
                     [dataclasses.replace(ld, follow=None) for ld in prob.loads])
    stored = ds["displacement_mm"].values[0]                               # (state, marker, axis)
    direct, dead_u = (u.reshape(u.shape[0], -1, 2) * 1e3 for u in (run(prob), run(dead)))
    np.testing.assert_allclose(stored, direct[-stored.shape[0]:, : stored.shape[1]], atol=1e-9)
    assert np.abs(stored - dead_u[-stored.shape[0]:, : stored.shape[1]]).max() > 1e-4


def test_a_viscous_finite_strain_sweep_names_its_springs_and_old_files_keep_theirs():
    """Since the viscous models' springs follow hyperelastic (neo-Hookean by default; St. Venant-Kirchhoff
    before, whatever the spec said), a viscous finite-strain spec carries its spring law in its input (so a
    result file made before has another input digest: never resumed with the other law), and a stored spec
    without it restores with the SVK springs it was computed with. Small strain and the elastic model keep
    their digests."""
    from sweep.engine.spec import read_spec, restore_spec

    base = {"scene": "ultrasonic", "model": "maxwell", "trials": [1], "refine": False,
            "grid": {"E": [8e3], "nu": 0.3, "C": [3e5], "offset_mm": 0.0, "marker_height_mm": 10.0},
            "hypotheses": {"floor": "fixed", "load_model": "pressure", "nx": 24, "ny": 10}}
    assert read_spec(dict(base, kinematics="finite"))["springs"] == "neo_hookean"
    assert read_spec(dict(base, kinematics="finite", hyperelastic="svk"))["springs"] == "svk"
    assert "springs" not in read_spec(base).data
    assert "springs" not in read_spec(dict(base, model="elastic", grid={
        k: v for k, v in base["grid"].items() if k != "C"}, kinematics="finite")).data
    spec = validate_spec(dict(base, kinematics="finite", time_error_mm=False))
    stored = json.loads(json.dumps(spec.data))
    assert restore_spec(stored)["hyperelastic"] == "neo_hookean"
    legacy = {k: v for k, v in stored.items() if k != "springs"}      # it said neo_hookean, and ran SVK
    legacy["kinematics_reason"] = "finite strain, set by the spec"
    assert restore_spec(legacy)["hyperelastic"] == "svk"
    # a file of the day the springs changed, before they entered the input: its reason names them
    named = {k: v for k, v in stored.items() if k != "springs"}
    assert "neo-Hookean springs" in named["kinematics_reason"]
    assert restore_spec(named)["hyperelastic"] == "neo_hookean"


def test_the_finite_strain_step_is_measured_in_finite_strain():
    """The indent-and-hold scene under displacement control: small strain is exact in time (its markers
    follow the elastic solution), finite strain is not. The plan's step for a finite-strain three-element
    sweep is measured in finite strain, shrunk to a budget the small-strain check alone would have met at
    0.25, and its stated error is the actual one: against a reference at 16 times the steps, on the same
    problem, at the chosen step the error is within the budget and within a factor 2 of the estimate."""
    from kernels import material_batch, simulate
    from sweep.engine.choices import _problem

    raw = dict(scene="indent_hold", model="three_element", time_integration="rk4", refine=False,
               time_error_mm=2e-4, grid={"E": [1e4], "nu": [0.4], "C_ela": [3e4], "C_vis": [5e5]})
    small, finite = (validate_spec(dict(raw, kinematics=k)) for k in ("small", "finite"))
    assert small["step_fraction"] == 0.25 and small["time_estimate"]["error_mm"] < 1e-12
    f, est = finite["step_fraction"], finite["time_estimate"]["error_mm"]
    assert f < 0.25 and "in finite strain, measured again" in finite["dt_reason"]
    scene = finite.scene
    hyp = scene.check(dict(scene.defaults(), **scene.level_hyp(scene.mesh_levels[0])))
    prob = _problem(scene, hyp, 0.0)
    obs, _ = scene.observation(hyp, prob.mesh, np.ones(len(scene.labels()), bool))
    run = lambda k: simulate(prob, material_batch("three_element", E=[1e4], nu=0.4, C_ela=[3e4], C_vis=[5e5]),
                             scene.t_out(hyp), form="quasi_static", observe=obs, safety=f, substeps=k,
                             kinematics="finite", hyperelastic="neo_hookean").u * 1e3    # the spec's default
    actual = np.abs(run(1) - run(16)).max()
    assert actual <= 2e-4
    assert 0.5 * actual <= est <= 2.0 * actual, (actual, est)


class _Samples:
    """Stand-in for a MaterialBatch of bounding samples: take() keeps the sample numbers."""

    def __init__(self, idx):
        self.idx = np.asarray(idx, dtype=np.int64)

    def take(self, sel):
        return _Samples(self.idx[np.asarray(sel, dtype=np.int64)])


def test_the_finite_step_check_passes_over_samples_with_no_finite_solution():
    """The finite-strain re-measurement of the step takes the samples of largest small-strain error first.
    Where those have no finite-strain solution (a soft corner whose springs collapse: its points fail in
    the sweep as well), it must go on to the next ones that converge, not leave the step unmeasured. A
    stand-in halving: RK4's error 1e-3 mm (f / 0.25)^4 on samples 4-7, no solution on 0-3 (the largest
    small-strain errors). Truth: the shrink the rule gives on the converging ones, and their errors."""
    from sweep.engine.choices import _verify_finite

    err = np.array([9e-3, 8e-3, 7e-3, 6e-3, 1e-4, 2e-4, 3e-4, 4e-4])       # small strain, mm
    amp = np.array([5.0, 5.0, 5.0, 9.0, 1.0, 1.0, 1.0, 2.0])
    collapses = np.arange(8) < 4
    seen = []

    def halving(m, f, strain):
        seen.append(m.idx.copy())
        e = np.where(collapses[m.idx], np.nan, 1e-3 * (f / 0.25) ** 4 * (1 + m.idx / 10))
        return e, np.full(m.idx.size, 2.0), ~collapses[m.idx]

    f, worst, rel, note = _verify_finite(halving, _Samples(np.arange(8)), err, amp, 0.25, 5e-4, "finite")
    measured = np.unique(np.concatenate(seen))
    assert set(range(4, 8)) <= set(measured)            # every converging sample measured
    assert not collapses[seen[-1]].any()                 # the shrunk step re-measured on them alone
    assert "have no finite-strain solution" in note and "not verified" not in note
    # the worst converging sample (7) at 1.7e-3 (f / 0.25)^4 mm meets 5e-4 mm after the rule's shrinks
    assert 1.7e-3 * (f / 0.25) ** 4 <= 5e-4 < 1.7e-3 * (2 * f / 0.25) ** 4
    assert worst >= 1.7e-3 * (f / 0.25) ** 4 - 1e-15

    none = _verify_finite(lambda m, f, s: (np.full(m.idx.size, np.nan), np.ones(m.idx.size),
                                           np.zeros(m.idx.size, dtype=bool)),
                          _Samples(np.arange(8)), err, amp, 0.25, 5e-4, "finite")
    assert none[0] == 0.25 and "not verified in finite strain: none of the 8 samples tried" in none[3]


def test_the_finite_step_check_finds_the_few_samples_that_survive_a_collapse():
    """40 samples, small-strain error and displacement falling together, of which only the 5 least displaced
    have a finite-strain solution (Table I's viscous grids: every corner softer than about 22 kPa collapses
    under the weight). Taking the next samples in order of error would try 16 collapsing ones and leave the
    step unmeasured; spreading the tries over the displacements left must reach the survivors."""
    from sweep.engine.choices import FINITE_SCREEN_BATCHES, _verify_finite

    amp = np.linspace(10.0, 1.0, 40)
    err = 4e-5 * amp                            # within the 5e-4 mm budget in small strain
    survives = amp < 2.0
    tried = []

    def halving(m, f, strain):
        tried.append(m.idx.copy())
        ok = survives[m.idx]
        return np.where(ok, 1e-4 * (f / 0.25) ** 4, np.nan), amp[m.idx], ok

    f, worst, rel, note = _verify_finite(halving, _Samples(np.arange(40)), err, amp, 0.25, 5e-4, "finite")
    assert len(tried) <= FINITE_SCREEN_BATCHES
    assert "not verified" not in note and "have no finite-strain solution" in note, note
    assert f == 0.25 and np.isclose(worst, max(1e-4, err.max()))


def test_a_stop_ends_a_finite_strain_refinement_inside_its_evaluation():
    """A refinement's stop (Ctrl-C: ``stop.requested``) is asked before each evaluation and, through
    kernels.interrupt, at every time step of a finite-strain simulation: a stop that turns true at its
    third question ends the refinement inside its first evaluation (one evaluation noted), not at the
    next one after the batch (which noted two before)."""
    from sweep.engine import fitting

    spec = validate_spec(dict(SPEC, kinematics="finite", refine={"starts": 1, "maxfev": 10}))

    class Stop:
        asked = 0

        @property
        def requested(self):
            self.asked += 1
            return self.asked >= 3

    stop, notes = Stop(), []
    with pytest.raises(KeyboardInterrupt):
        fitting._refine_start(spec, "trial_1", {"E": 8e3, "nu": 0.3, "offset_mm": 0.0, "marker_height_mm": 10.0},
                              stop, notes.append)
    assert stop.asked == 3 and notes == [1], (stop.asked, notes)


def test_an_inside_out_root_is_not_taken_for_the_equilibrium():
    """Table I's finite-strain elastic fit (trial 1): at E = 4.49 kPa, between two points that have a
    solution, the weight's full load in one Newton solve fails, the halved load converges, and the
    remaining half used to end on a state with a cell inside out (det F = -1.5), accepted as converged
    and then stored as unstable ('lost at t = 0'). An equilibrium now needs every det F > 0, so the
    load path is halved again and reaches the physical state: every E has a solution, and a softer
    block sinks further (markers move monotonically with E)."""
    from sweep.engine.evaluate import STATUS_OK, evaluate_points

    Es = np.array([4.40e3, 4.488e3, 4.533e3])
    NU, OFF, MH = 0.3079324310917241, -3.7158073080722733, 13.082009075300151      # the refined fit's
    spec = validate_spec({"scene": "ultrasonic", "model": "elastic", "kinematics": "finite", "form": "quasi_static",
                          "trials": [1], "refine": False,
                          "grid": {"E": Es.tolist(), "nu": NU, "offset_mm": OFF, "marker_height_mm": MH},
                          "hypotheses": {"floor": "fixed", "load_model": "pressure", "nx": 48, "ny": 20}})
    sink = []
    for E in Es:            # one point a call, as a refinement evaluates it (a batch takes other Newton paths)
        res = evaluate_points(spec.data, {"E": np.array([E]), "nu": np.array([NU]), "offset_mm": np.array([OFF]),
                                          "marker_height_mm": np.array([MH])}, crosscheck=False)
        assert res["status"][0] == STATUS_OK, (E, res["reason"][0])
        sink.append(np.nanmax(np.abs(res["disp_mm"][0, -1])))          # the largest marker displacement
    assert np.all(np.diff(sink) < 0), sink                             # stiffer: less
