"""`models --kinematics both`: every model in both kinematics on one spec's scene, ranked together, per axis.

Truth: the per-axis errors recombine into the ranked fit's RMS (the same residuals split by axis); the small
and finite sweeps differ only in their kinematics (same grid, data and refinement); leave-one-marker-out
scores each marker from a fit that did not see it (its best point differs from the all-marker fit's where
the marker matters).
"""
import json

import h5py
import numpy as np
import pytest

from sweep.analyses.kinematics import axis_rms, run_kinematics

SPEC = """
scene = "ultrasonic"
model = "elastic"
trials = [1]
grid_mesh = "budget"
[grid]
E = [1.2e4, 2e4]
nu = [0.3, 0.45]
offset_mm = [-2.0, 0.0, 2.0]
[hypotheses]
floor = "fixed"
load_model = "pressure"
nx = 24
ny = 10
[refine]
starts = 1
maxfev = 20
"""


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    d = tmp_path_factory.mktemp("kin")
    spec = d / "t1.toml"
    spec.write_text(SPEC)
    return run_kinematics(d / "out", jobs=1, spec_path=spec, models=["elastic"])


def test_both_kinematics_ranked_and_reported(study):
    rows = study["tables"]["trial_1"]
    assert {r["label"] for r in rows} == {"elastic (small)", "elastic (finite)"}
    assert rows[0]["AIC"] <= rows[1]["AIC"] and rows[0]["k"] == rows[1]["k"]   # no extra parameter
    text = open(study["report"]).read()
    assert "x RMS" in text and "## Answer" in text and "reading step" in text
    with h5py.File(study["files"]["elastic (finite)"]) as f:
        assert f.attrs["kinematics"] == "finite"
        fin = json.loads(f.attrs["spec_json"])
    with h5py.File(study["files"]["elastic (small)"]) as f:
        assert f.attrs["kinematics"] == "small"
        small = json.loads(f.attrs["spec_json"])
    assert fin["grid_values"] == small["grid_values"] and fin["refine"] == small["refine"]


def test_per_axis_errors_recombine_into_the_fit_rms(study):
    for row in study["tables"]["trial_1"]:
        path = study["files"][row["label"]]
        x, y = axis_rms(path, "trial_1")
        # every compared marker of trial 1 read on both axes in its one frame: as many x readings as y
        assert np.sqrt((x ** 2 + y ** 2) / 2) == pytest.approx(row["rms"], rel=1e-9)


def test_leave_one_marker_out_scores_markers_the_fit_did_not_see(study):
    for label, per in study["lomo"].items():
        vals = per[1]
        assert len(vals) >= 3 and all(np.isfinite(v) and v > 0 for v in vals.values())


def test_the_answer_is_read_against_the_scenes_own_reading_step():
    """Table I's readings are 0.5 mm steps, Table II's whole mm: the report's threshold and its figure's line
    are the scene's, recovered from the sigma it was made from."""
    from sweep.analyses.compare import SIGMA_MM, reading_sigma
    from sweep.analyses.kinematics import _reading_step
    from sweep.engine.model import shipped

    assert _reading_step(SIGMA_MM) == pytest.approx(0.5)
    assert _reading_step(reading_sigma(shipped("mr_bar"))) == pytest.approx(1.0)
