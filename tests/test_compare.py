"""AIC/BIC comparison of sweeps fitted to the same data."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from sweep.compare import SIGMA_MM, compare

ROOT = Path(__file__).resolve().parents[1]


def _run(tmp_path, name, model, grid):
    spec = {"scene": "ultrasonic", "model": model, "chunk_size": 32, "top_k": 2, "grid": grid,
            "hypotheses": {"nx": 12, "ny": 5, "marker_height_mm": 12.0}, "refine": {"starts": 1, "maxfev": 60}}
    sf = tmp_path / f"{name}.json"
    sf.write_text(json.dumps(spec))
    out = tmp_path / f"{name}.h5"
    subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), "run", str(sf), "--out", str(out), "--quiet",
                    "--jobs", "1"], check=True, capture_output=True)
    return out


def test_a_single_snapshot_prefers_the_elastic_model_by_parsimony(tmp_path):
    """At one time J(6 s) is all that is seen, so Maxwell fits exactly as well as elastic with
    one parameter more: equal likelihood, AIC higher by 2 per extra parameter."""
    base = {"E": {"log": [6e3, 2e4], "n": 4}, "nu": [0.3, 0.4], "offset_mm": [-2.0, 0.0, 2.0]}
    el = _run(tmp_path, "el", "elastic", base)
    mx = _run(tmp_path, "mx", "maxwell", dict(base, C={"log": [1e5, 1e7], "n": 3}))
    rows = compare([mx, el], target="joint_same_offset")
    assert rows[0]["label"].startswith("elastic")
    assert rows[0]["k"] == 3 and rows[1]["k"] == 4 and rows[0]["n"] == 20
    assert abs(rows[0]["rms"] - rows[1]["rms"]) < 0.02
    assert 0 < rows[1]["AIC"] - rows[0]["AIC"] < 4
    # the likelihood uses the reading-step error model
    r = rows[0]
    assert np.isclose(r["logL"], -0.5 * r["n"] * np.log(2 * np.pi * SIGMA_MM**2) - r["sse"] / (2 * SIGMA_MM**2))
    p = subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), "compare", str(el), str(tmp_path / "none.h5")],
                       capture_output=True, text=True)
    assert p.returncode == 2 and "not a readable" in p.stderr


def test_hypotheses_command_compares_load_models_and_reports_offsets(tmp_path):
    from sweep.hypotheses import HYPOTHESES, run_hypotheses

    rep = run_hypotheses(tmp_path / "hyp", jobs=1, quick=True)
    for target in ("trial_1", "trial_2", "joint"):
        rows = rep["tables"][target]
        assert len(rows) == len(HYPOTHESES)
        assert all(rows[i]["AIC"] <= rows[i + 1]["AIC"] for i in range(len(rows) - 1))
        assert all(np.isfinite(r["rms"]) and r["rms"] > 0 for r in rows)
    for (best, lo, hi) in rep["intervals"].values():
        assert lo <= best <= hi
    text = (tmp_path / "hyp" / "report.md").read_text()
    assert "Verdict" in text and (tmp_path / "hyp" / "error_vs_offset.png").stat().st_size > 0
