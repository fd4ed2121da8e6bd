"""The design check before a sweep (sweep/engine/design.py): what a design identifies, for the
cases whose answer is known from the physics, its suggestions checked by the same computation,
the planned design and its marker file, and the warning at the start of a run."""
from pathlib import Path

import numpy as np
import pytest

from sweep.engine import design
from sweep.engine.spec import read_spec_file

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def indent():
    inp = read_spec_file(ROOT / "specs" / "indent_hold.toml")
    spec = design.design_spec(inp)
    return inp, spec, design.check(spec)


def test_indent_and_hold_markers_alone_identify_only_nu_and_lifting_the_indenter_fixes_only_ratios(indent):
    """Displacement control, no force: every marker follows the elastic solution of the push,
    so nu alone moves them (at the centre and every corner); a lift releases a recovery whose
    time constants depend on C/E only: the check finds the two ratio combinations, never E."""
    inp, spec, d = indent
    assert d.names == ("E", "nu", "C_ela", "C_vis")
    assert d.identified.tolist() == [False, True, False, False]
    assert d.everywhere.tolist() == [False, True, False, False]
    assert d.mesh == {"nx": 10, "ny": 4}                            # the scene's coarsest level
    assert "prescribes displacements only" in d.reasons["E"]
    w = design.warning(d)
    assert w.startswith("design check: this design identifies nu of the 4 parameters") and "not E, C_ela, C_vis" in w
    d.suggestions = design.suggest(inp, spec, d)
    lift = next(s for s in d.suggestions if s.what.startswith("lift"))
    assert lift.interval.identified.tolist() == [False, True, False, False]
    combos = np.array(lift.interval.fixed_combinations)
    assert combos.shape == (2, 4)
    # each fixed combination is a ratio: its ln E, ln C_ela, ln C_vis coefficients sum to zero, to
    # the difference Jacobian's error (the h to h/2 change bounds the h/2 Jacobian's: its
    # truncation error is a third of it) over the gap to the smallest kept singular value (Wedin)
    fi = lift.interval
    tol = fi.step_agreement * fi.singular_values[0] / fi.singular_values[fi.rank - 1]
    assert tol < 1e-4
    assert np.abs(combos[:, [0, 2, 3]].sum(axis=1)).max() < tol and np.abs(combos[:, 1]).max() < tol
    # the load cell, checked: its force (the elastic reaction convolved with the relaxation modulus)
    # fixes every modulus and viscosity the markers leave open
    force = next(s for s in d.suggestions if "force" in s.what)
    assert force.interval is not None and force.interval.identified.all(), force.note
    assert force.interval.n_residuals > lift.interval.n_residuals
    text = "\n".join(design.report_lines(d))
    assert "E, C_ela, C_vis not identified" in text and "nu: expected 95 % interval +/-" in text


@pytest.fixture(scope="module")
def studies(tmp_path_factory):
    """The time-series study's snapshot and creep-and-recovery designs (scene files and specs)."""
    from sweep.analyses import timeseries as ts

    out = {}
    for d in ts.DESIGNS:
        folder = tmp_path_factory.mktemp(d.name)
        ts.write_design_files(d, ts.synthetic_video(d, mesh=(12, 5)), folder)
        out[d.name] = read_spec_file(ts.write_spec(d, folder, quick=True))
    return out


def test_a_snapshot_identifies_nu_and_one_creep_number_and_a_video_or_a_recovery_identifies_all(studies):
    """One image at 6 s (the paper's design): nu, the offset and the marker height, not E, C_ela,
    C_vis (one frame sees J(6 s)); filming over the same time identifies them, as does lifting the
    weight and filming the recovery. The creep-and-recovery video itself identifies all."""
    inp = studies["snapshot"]
    spec = design.design_spec(inp)
    d = design.check(spec, max_corners=4)
    ident = dict(zip(d.names, d.identified))
    assert {n for n, v in ident.items() if not v} == {"E", "C_ela", "C_vis"}
    assert "one frame sees one number" in d.reasons["C_vis"] and "t = 6 s" in d.reasons["C_vis"]
    assert len(d.centre.fixed_combinations) == 1
    d.suggestions = design.suggest(inp, spec, d)
    by = {s.what.split(" ")[0]: s for s in d.suggestions}
    assert set(by) == {"film", "lift"}
    video = next(s for s in d.suggestions if "over the same" in s.what)
    assert video.interval.identified.all()
    assert by["lift"].interval.identified.all()
    full = design.check(design.design_spec(studies["creep_recovery"]), max_corners=2)
    assert full.identified.all() and design.warning(full) is None


def test_the_planned_design_is_the_best_checked_one_and_its_marker_file_reads_back(indent, studies, tmp_path):
    """--plan's best candidate identifies the named parameter with the smallest predicted interval
    of those checked, and its marker template holds every marker's initial position and the
    planned times (exactly) with empty readings but one placeholder per trial: a scene reads it
    as its marker file, and the design check runs on it."""
    from sweep.scenes.format import parse_scene
    import tomllib

    inp = studies["snapshot"]
    spec = design.design_spec(inp)
    d = design.check(spec, max_corners=0)
    cands = design.plan_design(inp, spec, d, ["C_vis"], n_frames=6, until=12.0, lift=(3.0, 9.0))
    best = cands[0]
    i = list(best.interval.names).index("C_vis")
    assert best.interval.identified[i]
    assert all(not c.interval.identified[i] or c.interval.se[i] >= best.interval.se[i] - 1e-12
               for c in cands if c.interval is not None and not c.interval.reason)
    assert any(c.lift_s is not None for c in cands) and any(c.spacing == "early" for c in cands)
    text = design.marker_template(spec.scene, best.times)
    rows = [r for r in text.splitlines() if r and not r.startswith("#")]
    n_obs, n_trials = len(spec.scene.labels()), len(spec.scene.trials)
    assert len(rows) == 1 + n_obs * 7
    assert sum(r.endswith(",,") for r in rows[1:]) == n_obs * 6 - n_trials
    src = spec.scene.scene.source
    raw = tomllib.loads(src["toml"])
    sdef = parse_scene(src["toml"], None, dict(src["files"], **{raw["markers"]["file"]: text}))
    assert np.array_equal(sdef.markers.nominal_times_s, best.times)
    with pytest.raises(ValueError, match="--for"):
        design.plan_design(inp, spec, d, ["G"])


def test_run_warns_but_runs_where_the_design_identifies_fewer_parameters_than_the_grid_varies(tmp_path, capsys):
    import run_sweep

    out = tmp_path / "ih.h5"
    assert run_sweep.main(["run", str(ROOT / "specs" / "indent_hold.toml"), "--out", str(out), "--jobs", "1",
                           "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "warning: design check: this design identifies with the readings its data hold nu of the 4 " \
           "parameters the grid varies, not E, C_ela, C_vis" in err and f"run_sweep.py design {ROOT / 'specs' / 'indent_hold.toml'}" in err
    assert out.exists()
    assert run_sweep.main(["run", str(ROOT / "specs" / "indent_hold.toml"), "--out", str(tmp_path / "b.h5"),
                           "--jobs", "1", "--quiet", "--no-design-check"]) == 0
    assert "design check" not in capsys.readouterr().err


def test_the_design_command_prints_the_check_and_the_suggestions(capsys):
    import run_sweep

    assert run_sweep.main(["design", str(ROOT / "specs" / "indent_hold.toml"), "--corners", "2"]) == 0
    out = capsys.readouterr().out
    assert "identifies nu of the 4 parameters the grid varies; not E, C_ela, C_vis" in out
    assert "what would identify them" in out and "measure the indenter's force" in out
    assert run_sweep.main(["design", str(ROOT / "specs" / "indent_hold.toml"), "--corners", "-1"]) == 2


def test_the_check_at_a_runs_start_counts_the_readings_the_data_hold(studies):
    """A marker file of planned frames whose readings are still empty (one placeholder): the
    design command (every frame counted as read) finds what the plan would identify, the run's
    check (the readings the data hold) what the run can fit: less, and says so."""
    import tomllib

    from sweep.engine.spec import plan, read_spec

    inp = studies["snapshot"]
    spec = design.design_spec(inp)
    times = np.linspace(1.0, 12.0, 12)
    src = design.variant_source(spec["scene_source"], times=times)
    raw = tomllib.loads(src["toml"])
    files = dict(src["files"], **{raw["markers"]["file"]: design.marker_template(spec.scene, times)})
    from sweep.scenes.format import parse_scene

    planned = parse_scene(src["toml"], None, files).source
    pspec = plan(read_spec(design._raw_of(inp.data), scene_source=planned))
    every = design.check(pspec, max_corners=0)
    held = design.check_spec(pspec, max_corners=0)
    assert every.identified.all() and not every.data_readings
    assert held.data_readings and held.identified.sum() < every.identified.sum()
    assert "with the readings its data hold" in design.warning(held)
