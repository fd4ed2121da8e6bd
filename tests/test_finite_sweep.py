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
