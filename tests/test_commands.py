"""The analysis commands the README lists that no other module runs as a user does: `study`,
`identifiability` and `reduction`, each as a process in its quick form, with what it reports
checked against what the method must give (P1's second-order mesh convergence, a snapshot's
rank deficiency, the ultrasonic scene's need for 3D) and against its own files."""
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow          # each runs sweeps or studies (20-50 s)

ROOT = Path(__file__).resolve().parents[1]


def cli(*args, timeout=600):
    p = subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), *map(str, args)], capture_output=True,
                       text=True, timeout=timeout)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "Traceback" not in p.stderr, p.stderr[-3000:]
    return p


def figures(folder, names):
    for n in names:
        assert (folder / n).stat().st_size > 10_000, n          # a drawn figure, not an empty canvas


def test_study_quick_shows_second_order_mesh_convergence_and_a_working_step_rule(tmp_path):
    cli("study", "--quick", "--out", tmp_path)
    rep = json.loads((tmp_path / "study.json").read_text())
    # linear triangles: displacement error O(h^2), measured on the levels the study ran
    assert 1.8 < rep["convergence"]["reference_order_used"] < 2.2, rep["convergence"]["reference_order_used"]
    rk4 = sorted(rep["time"]["rk4"], key=lambda r: r["fraction"])
    errors = [r["error_mm"] for r in rk4 if r["error_mm"] == r["error_mm"]]
    assert errors == sorted(errors) and errors[0] < 0.01 < errors[-1], rk4   # a smaller step, a smaller error
    fine = [r for r in rk4 if r["fraction"] <= 0.25][:3]             # the three finest: RK4's own order
    order = math.log2(fine[-1]["error_mm"] / fine[0]["error_mm"]) / math.log2(fine[-1]["fraction"] / fine[0]["fraction"])
    assert 3.3 < order < 4.7, (order, fine)
    eng = rep["engine"]["rows"]
    assert [r["error_mm"] for r in eng] == sorted((r["error_mm"] for r in eng), reverse=True)   # finer: better
    assert eng[-1]["error_mm"] < 0.1 <= 10 * eng[0]["error_mm"]
    figures(tmp_path, ["speed_accuracy.png", "locking.png"])


def test_identifiability_finds_a_snapshot_rank_deficient_and_creep_recovery_full_rank(tmp_path):
    p = cli("identifiability", "--realizations", "2", "--quiet", "--out", tmp_path)
    ranks = {}
    for line in p.stdout.splitlines():
        if ": rank " in line:
            name, rest = line.split(": rank ", 1)
            r, of = rest.split(",")[0].split(" of ")
            ranks[name.strip()] = (int(r), int(of))
    # one snapshot cannot separate E from the viscosities; a creep-and-recovery video can
    assert ranks["snapshot"][0] < ranks["snapshot"][1], ranks
    assert ranks["creep_recovery"][0] == ranks["creep_recovery"][1], ranks
    assert (tmp_path / "report.md").read_text().strip() and (tmp_path / "identifiability.h5").stat().st_size > 0
    figures(tmp_path, ["curves.png", "recovery.png", "singular_values.png"])


def test_reduction_quick_says_the_ultrasonic_scene_needs_3d_as_its_numbers_show(tmp_path):
    p = cli("reduction", "--quick", "--out", tmp_path, "--jobs", "2")
    rep = json.loads((tmp_path / "reduction.json").read_text())
    us = rep["ultrasonic"]
    diffs = {lab: d["max_diff_mm"] for lab, d in us["differences"].items()}
    assert diffs and all(d == d and d > 0 for d in diffs.values()), diffs
    assert us["within"] == [lab for lab, d in us["differences"].items() if d["within_budget"]]
    assert all((d <= 0.1) == us["differences"][lab]["within_budget"] for lab, d in diffs.items())
    assert us["within"] == [] and "the ultrasonic scene needs 3D" in p.stdout     # 2D is 3.6-5.2 mm off
    for lab, d in diffs.items():                                       # what it prints is what it stored
        assert f"ultrasonic, 2D {lab}: largest marker difference from 3D {d:.3f} mm" in p.stdout
    assert (tmp_path / "report.md").stat().st_size > 0 and (tmp_path / "ultrasonic_3d_best_fit.vtu").stat().st_size > 0
    assert set(rep["mr"]) and all((tmp_path / f).exists() for f in us["files"].values())
    figures(tmp_path, ["speed_accuracy.png"])
