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
    assert "my_block/guess.toml" in predict
    (folder / "guess.toml").write_text(spec)
    (run_cmd,) = _commands(predict)
    shown = _run(run_cmd, tmp_path).stdout
    # written beside the spec, as the README says, not into this checkout
    assert (folder / "guess.h5").exists() and (folder / "guess.png").exists()
    with h5py.File(folder / "guess.h5") as f:
        disp = f["sim/displacement_mm"][0]
    assert disp.ndim == 3 and disp.shape[-1] == 2 and np.isfinite(disp).all()
    assert np.abs(disp).max() > 0.1           # a 300 g weight moves the markers visibly
    csv = (folder / "guess_predicted_markers.csv").read_text()
    rows = [r.split(",") for r in csv.splitlines()[1:]]
    assert csv.startswith("trial,marker,t_s,x_mm,y_mm") and len(rows) == disp.shape[1] * (disp.shape[0] + 1)
    assert all(r in shown for r in csv.splitlines()[1:])      # printed as written
    assert "RMS" not in shown                 # a prediction is not a fit to the placeholder reading
    assert " verdict " not in shown and " analyze " not in shown     # nothing suggested that needs a fit
    # the file is a marker file: the image positions it predicts are the initial ones plus the
    # simulated displacement (this scene's image y points down: y_up = -y_image)
    initial = {(r[0], r[1]): (float(r[3]), float(r[4])) for r in rows if r[2] == "0"}
    last = [r for r in rows if float(r[2]) == max(float(q[2]) for q in rows)]
    for j, r in enumerate(last):
        x0, y0 = initial[(r[0], r[1])]
        assert abs(float(r[3]) - x0 - disp[-1, j, 0]) < 1e-4 and abs(float(r[4]) - y0 + disp[-1, j, 1]) < 1e-4
    (filled,) = _fenced(fit, "")
    (sweep_spec,) = _fenced(fit, "toml")
    (folder / "markers.csv").write_text(filled)
    (folder / "my_sweep.toml").write_text(sweep_spec)
    design_cmd, run_cmd, table_cmd, verdict_cmd = _commands(fit)
    assert "identifies" in _run(design_cmd, tmp_path).stdout
    _run(run_cmd, tmp_path)
    assert (folder / "my_sweep.png").exists()
    assert "refined" in _run(table_cmd, tmp_path).stdout
    _run(verdict_cmd, tmp_path)
    report = folder / "my_sweep_verdict" / "report.md"
    assert report.exists(), "the README says verdict writes my_block/my_sweep_verdict/report.md"
