"""`run_sweep.py models SPEC` and `hypotheses SPEC`: the model and hypothesis studies for any scene.

The scene is the worked lab example (tests/data/my_experiment), copied with its floor turned
into a hypothesis: the synthetic data were made with a sliding floor, plane strain and a
three-element material (E 12 kPa, nu 0.35, C_ela 2e4, C_vis 4e5 Pa s) seen as a 10 s creep
video, so a sliding floor must win by AIC and the elastic model must not be preferred.
"""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "tests" / "data" / "my_experiment"

# the same scene change and spec the gallery draws (one copy)
from sweep.gallery import LAB_FLOOR as FLOOR, LAB_SPEC as SPEC  # noqa: E402


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    d = tmp_path_factory.mktemp("lab")
    text = (LAB / "my_experiment.toml").read_text()
    line = next(ln for ln in text.splitlines() if ln.strip().startswith('kind = "sliding"'))
    (d / "my_experiment.toml").write_text(text.replace(line, 'kind = {hypothesis = "floor"}') + FLOOR)
    shutil.copy(LAB / "markers.csv", d / "markers.csv")
    (d / "study.toml").write_text(SPEC)
    return d


def _scene(lab):
    from sweep.engine.model import scene_model
    from sweep.scenes import load_scene

    return scene_model(load_scene(str(lab / "my_experiment.toml")).source)


@pytest.mark.slow
def test_models_of_a_spec_need_viscosity_and_cross_validate(lab):
    from sweep.analyses.compare import reading_sigma, trial_scatter_sigma
    from sweep.analyses.models import run_models

    rep = run_models(lab / "models", jobs=1, spec_path=lab / "study.toml")
    scene = _scene(lab)
    assert list(rep["tables"]) == ["trial_1", "trial_2", "joint"]
    assert rep["sigma"] == reading_sigma(scene) and np.isclose(rep["sigma"], np.sqrt(2) * 0.5 / np.sqrt(12))
    assert np.isclose(rep["sigma_rep"], trial_scatter_sigma(scene))
    j = {r["label"]: r for r in rep["tables"]["joint"]}
    assert rep["tables"]["joint"][0]["label"] != "elastic"
    # a 10 s creep video shows the viscosity: the spring alone misses it by far
    assert j["elastic"]["rms"] > 2 * j["three_element"]["rms"]
    assert j["elastic"]["AIC"] - j["three_element"]["AIC"] > 100
    assert j["three_element"]["rms"] < 1.5 * rep["sigma"]            # near the reading error
    # E, nu, the offset (one per trial jointly) and the viscosities
    assert (j["elastic"]["k"], j["maxwell"]["k"], j["three_element"]["k"]) == (4, 5, 6)
    with h5py.File(rep["files"]["three_element"], "r") as f:     # the spec's own viscosity ranges
        grid = json.loads(f.attrs["spec_json"])["grid_values"]
        assert grid["C_ela"] == [1e4, 4e4] and grid["C_vis"] == [2e5, 8e5] and len(grid["offset_mm"]) == 5
    for m, c in rep["cv"].items():
        assert set(c) == {"1->2", "2->1"}
        with h5py.File(rep["files"][m], "r") as f:
            own = {t: np.nanmin(f[f"errors/trial_{t}/rms_mm"][:]) for t in (1, 2)}
        assert c["1->2"] >= own[2] - 1e-12 and c["2->1"] >= own[1] - 1e-12
    text = Path(rep["report"]).read_text()
    assert "scene my_experiment" in text and "markers.csv" in text and "sigma = 0.204 mm" in text
    assert "## Verdict" in text and (lab / "models" / "model_choice.png").stat().st_size > 0


@pytest.mark.slow
def test_models_command_of_a_one_trial_spec_skips_what_needs_two(lab):
    spec = SPEC.replace("trials = [1, 2]", "trials = [1]").replace("offset_mm = {lin = [-1.0, 1.0], n = 5}\n", "")
    (lab / "one_trial.toml").write_text(spec)
    p = subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), "models", str(lab / "one_trial.toml"),
                        "--out", str(lab / "one"), "--jobs", "1"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    out = p.stdout.splitlines()
    assert out[0].startswith("trial_1: ") and not any(ln.startswith("joint") for ln in out)
    assert "cross-validation: skipped (needs exactly two trials" in p.stdout and "wrote " in out[-1]
    text = (lab / "one" / "report.md").read_text()
    assert "Trial-scatter check skipped: one trial" in text and "Skipped: cross-validation needs" in text


@pytest.mark.slow
def test_hypotheses_of_a_spec_prefer_the_sliding_floor(lab):
    from sweep.analyses.hypotheses import offset_profile, run_hypotheses

    rep = run_hypotheses(lab / "hyp", jobs=1, spec_path=lab / "study.toml")
    assert rep["compared"] == ["floor", "plane"] and any(n.startswith("pattern") for n in rep["left_out"])
    assert rep["best_hypotheses"]["floor"] == "sliding"
    for target, rows in rep["tables"].items():
        assert len(rows) == 4 and len({r["k"] for r in rows}) == 1
        assert all(rows[i]["AIC"] <= rows[i + 1]["AIC"] for i in range(3))
        best = {fl: min(r["AIC"] for r in rows if r["hyp"]["floor"] == fl) for fl in ("sliding", "fixed")}
        assert best["fixed"] - best["sliding"] > 10, target      # strong evidence for the sliding floor
    # the best combination's offset interval (the true load is centred, offset 0)
    for trial in (1, 2):
        v = rep["intervals"][trial]["fit"]
        assert v[1] <= v[0] <= v[2] and abs(v[0]) < 1.0
        pr = rep["profiles"][trial]
        off, grid_rms = offset_profile(rep["files"][rep["best"]], trial)
        g = dict(zip(off, grid_rms))
        assert all(sse <= pr["n"] * g[o] ** 2 + 1e-9 for o, sse in zip(pr["offsets"], pr["sse"]))
    text = Path(rep["report"]).read_text()
    assert "scene my_experiment" in text and "markers.csv" in text and "sigma = 0.204 mm" in text
    assert "## Offset of the load" in text and "## Verdict" in text
    assert (lab / "hyp" / "hypotheses.png").stat().st_size > 0


@pytest.mark.slow
def test_hypotheses_left_out_by_the_grid_and_too_many_combinations_refused(lab, tmp_path):
    import tomllib

    from sweep.analyses.hypotheses import run_hypotheses, spec_hypotheses
    from sweep.engine.spec import SpecError, load_spec_file

    raw = tomllib.loads(SPEC)
    raw["grid"]["plane"] = ["strain"]                 # held in the grid: not compared
    sf = lab / "plane_held.json"
    sf.write_text(json.dumps(raw))
    names, notes = spec_hypotheses(raw, load_spec_file(sf))
    assert names == [("floor", ("sliding", "fixed"))] and any(n.startswith("plane") for n in notes)
    # the ultrasonic scene: floor x load_model x load_2d x plane = 24 sweeps, refused before any runs
    us = tmp_path / "us.json"
    us.write_text(json.dumps({"scene": "ultrasonic", "model": "elastic", "grid": {"E": 1e4, "nu": 0.3},
                              "hypotheses": {"nx": 12, "ny": 5}}))
    with pytest.raises(SpecError, match="24 combinations"):
        run_hypotheses(tmp_path / "h", spec_path=us)
    assert not list((tmp_path / "h").glob("*.h5"))
