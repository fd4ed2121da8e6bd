"""The README's five-minute recipe, run as a reader would: its files written from the README's
own code blocks into a fresh folder, its commands run from there as printed (the command
`python run_sweep.py` pointed at this checkout). Each must succeed, and what the README says
each writes must be there."""
import re
import shlex
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()

pytestmark = pytest.mark.slow


def _section(title: str) -> str:
    start = README.index(title)
    nxt = README.find("\n### ", start + len(title))
    end = README.find("\n## ", start + len(title))
    cut = [x for x in (nxt, end) if x > 0]
    return README[start:min(cut)]


def _fenced(text: str, lang: str = "") -> list:
    """The bodies of the fenced blocks of ``text`` whose info string is ``lang``."""
    blocks = re.findall(r"^```(\w*)\n(.*?)^```$", text, flags=re.S | re.M)
    return [body for info, body in blocks if info == lang]


def _commands(text: str) -> list:
    """The indented command lines of a section (4 spaces, outside fences)."""
    outside = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)
    return [ln.strip() for ln in outside.splitlines() if ln.startswith("    python ")]


def _run(cmd: str, cwd: Path):
    argv = shlex.split(cmd)
    assert argv[0] == "python"
    argv[0] = sys.executable
    if argv[1] == "run_sweep.py":
        argv[1] = str(ROOT / "run_sweep.py")
    p = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, f"`{cmd}` exited {p.returncode}:\n{p.stderr[-3000:]}"
    assert "Traceback" not in p.stderr, p.stderr[-3000:]
    return p


def test_the_five_minute_recipe_runs_as_printed(tmp_path):
    describe, check = _section("### 1. Describe the experiment"), _section("### 2. Check it")
    predict, fit = _section("### 3. Predict"), _section("### 4. Fit the measured markers")
    folder = tmp_path / "my_block"
    folder.mkdir()
    (scene,) = _fenced(describe, "toml")
    (planned,) = _fenced(describe, "")
    assert "my_block/my_block.toml" in describe and 'file = "markers.csv"' in scene
    (folder / "my_block.toml").write_text(scene)
    (folder / "markers.csv").write_text(planned)
    (cmd,) = _commands(check)
    out = _run(cmd, tmp_path).stdout
    assert "my_block" in out
    (spec,) = _fenced(predict, "toml")
    (folder / "predict.toml").write_text(spec)
    run_cmd, show_cmd = _commands(predict)
    _run(run_cmd, tmp_path)
    shown = _run(show_cmd, tmp_path).stdout
    with h5py.File(tmp_path / "results" / "predict.h5") as f:
        disp = f["sim/displacement_mm"][0]
    assert disp.ndim == 3 and disp.shape[-1] == 2 and np.isfinite(disp).all()
    assert np.abs(disp).max() > 0.1           # a 300 g weight moves the markers visibly
    assert len(shown.split()) >= disp.size    # the printed array
    (filled,) = _fenced(fit, "")
    (sweep_spec,) = _fenced(fit, "toml")
    (folder / "markers.csv").write_text(filled)
    (folder / "my_sweep.toml").write_text(sweep_spec)
    design_cmd, run_cmd, table_cmd, verdict_cmd = _commands(fit)
    assert "identifies" in _run(design_cmd, tmp_path).stdout
    _run(run_cmd, tmp_path)
    assert (tmp_path / "results" / "my_block.png").exists()
    assert "refined" in _run(table_cmd, tmp_path).stdout
    _run(verdict_cmd, tmp_path)
    report = tmp_path / "results" / "my_block_verdict" / "report.md"
    assert report.exists(), "the README says verdict writes results/my_block_verdict/report.md"
