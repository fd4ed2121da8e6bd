"""Fit intervals (sweep/engine/intervals.py): the rounding model against Monte Carlo and
quadrature, the coverage of the 95 % intervals on data made by an independent path, what a
snapshot and a displacement-controlled design identify, and the intervals every sweep stores
and prints."""
import math

import numpy as np
import pytest

from sweep.engine import intervals as iv

Q = 0.5


def test_the_sawtooth_autocovariance_is_the_rounding_errors_over_a_uniform_phase():
    """E[e(p) e(p + lag)] over p uniform, e(p) = q round(p / q) - p, by a dense average."""
    p = (np.arange(200_000) + 0.5) / 200_000 * Q
    e = lambda x: Q * np.round(x / Q) - x          # noqa: E731
    for lag in (0.0, 0.013, 0.1, 0.25, 0.37, 0.5, 0.81, 1.3, -0.4):
        mc = float(np.mean(e(p) * e(p + lag)))
        assert iv.sawtooth_autocovariance(lag, Q) == pytest.approx(mc, abs=1e-8), lag


@pytest.mark.parametrize("sd_steps", [0.002, 0.02, 0.05, 0.079, 0.081, 0.15, 0.4])
def test_the_smoothed_autocovariance_is_its_gaussian_average(sd_steps):
    """Both branches (closed form near a kink, Fourier series) against trapezoidal quadrature of
    the sawtooth autocovariance over a Gaussian lag, on both sides of the switch."""
    sd = sd_steps * Q
    z = np.linspace(-9, 9, 400_001)
    w = np.exp(-z ** 2 / 2) / math.sqrt(2 * math.pi)
    for lag in (0.0, 0.01, 0.1, 0.2, 0.25, 0.49, 0.6, 1.1):
        ref = float(np.trapezoid(iv.sawtooth_autocovariance(lag + sd * z, Q) * w, z))
        got = float(iv.sawtooth_autocovariance(lag, Q, sd))
        assert got == pytest.approx(ref, abs=2e-6 * Q * Q), (lag, sd_steps)


def test_the_displacement_covariance_is_the_time_series_studys_monte_carlo():
    """Eq. (1) against sweep.analyses.timeseries.rounding_errors (its own rounding of frames
    read at random phases, frame 0 included): a slow creep, a fast one and a jump."""
    from sweep.analyses.timeseries import rounding_errors

    d = np.concatenate([np.linspace(0.0, 0.3, 12), np.linspace(0.3, 2.2, 6), [2.2, -0.7]])
    rng = np.random.default_rng(4)
    phase = rng.uniform(-Q / 2, Q / 2, (400_000, 1, 1))
    e = rounding_errors(d[:, None], phase, Q)[..., 0]              # (n_rep, n)
    mc = e.T @ e / e.shape[0]
    # each entry's Monte Carlo standard error: the sd of e_j e_k over the draws / sqrt(n)
    se = np.sqrt(np.maximum((e ** 2).T @ (e ** 2) / e.shape[0] - mc ** 2, 0) / e.shape[0])
    C = iv.displacement_covariance(d, Q)
    assert np.all(np.abs(C - mc) <= 5 * se + 1e-15), np.max(np.abs(C - mc) / (se + 1e-300))
    # one snapshot: q^2 f (1 - f); its mean over f is the scene's sigma^2 = 2 q^2 / 12
    f = np.linspace(0, 1, 1001)
    snap = np.array([iv.displacement_covariance([x * Q], Q)[0, 0] for x in f])
    assert np.allclose(snap, Q * Q * f * (1 - f), atol=1e-15)
    assert np.trapezoid(snap, f) == pytest.approx(2 * Q * Q / 12, rel=1e-5)


# -------------------------------------------------------------------- the independent designs
@pytest.fixture(scope="module")
def design_specs(tmp_path_factory):
    """The time-series study's snapshot and creep-and-recovery designs: markers simulated
    directly with kernels (not through a scene file) on the sweep's mesh, the study's scene
    file and spec around them."""
    from sweep.analyses import timeseries as ts
    from sweep.engine.spec import load_spec_file

    out = {}
    for d in ts.DESIGNS:
        if d.name not in ("snapshot", "creep_recovery"):
            continue
        folder = tmp_path_factory.mktemp(d.name)
        video = ts.synthetic_video(d, mesh=ts.SWEEP_MESH)
        ts.write_design_files(d, video, folder)
        out[d.name] = (load_spec_file(ts.write_spec(d, folder, quick=True)), video)
    return out


def _space(spec):
    from sweep.analyses.timeseries import TRUTH
    from sweep.engine.objective import ParameterSpace

    return ParameterSpace.of_grid(spec.axes(), "trial_1", [1], start=TRUTH, scale="ln",
                                  exclude=("offset_mm", "marker_height_mm"))


@pytest.mark.slow
def test_the_95_percent_intervals_hold_the_truth_in_95_of_100_rounded_videos(design_specs):
    """100 seeded draws of the creep-and-recovery video read at random phases (the marker file's
    rounding to 0.5 mm steps, the same phase in every frame of a marker component), each fitted
    through the engine's residuals (least squares from the truth), each fit's intervals by
    fit_interval: the hidden truth inside the 95 % interval of E, nu, C_ela, C_vis in at least 90
    of the 100 (the binomial at 95 % gives 95 +/- 2.2), the standardised errors of sd near 1, and
    the residuals the size the reading errors predict (scatter factor near 1)."""
    from scipy.optimize import least_squares

    from sweep.analyses.timeseries import TRUTH
    from sweep.engine.objective import as_residuals, evaluate

    spec, video = design_specs["creep_recovery"]
    space = _space(spec)
    x_true = space.scaled(TRUTH)
    d = video["displacement_mm"]
    rng = np.random.default_rng(2026)
    inside, z, scatter = np.zeros(space.size, int), [], []
    for _ in range(100):
        phase = rng.uniform(-Q / 2, Q / 2, (1,) + d.shape[1:])
        read = Q * np.round((phase + d) / Q) - Q * np.round(phase / Q)
        data = as_residuals(spec, spec.scene, "trial_1", read)

        def res(x):
            ev = evaluate(space, spec, x[None], data)
            return np.where(ev.ok[0], ev.residuals[0], 1e3)

        sol = least_squares(res, x_true, method="trf", xtol=1e-12, ftol=1e-14, gtol=1e-12, max_nfev=40,
                            diff_step=1e-5)
        fi = iv.fit_interval(space, spec, dict(zip(space.names, space.physical(sol.x))), data)
        assert fi.reason == "" and fi.identified.all()
        inside += np.abs(sol.x - x_true) <= iv.Z95 * fi.se
        z.append((sol.x - x_true) / fi.se)
        scatter.append(fi.scatter_factor)
        lo_ok = np.where(space.log, fi.lower <= space.physical(sol.x), True)
        assert lo_ok.all() and np.all(fi.upper >= fi.lower)
    assert np.all(inside >= 90), dict(zip(space.names, inside))
    sd = np.std(np.array(z), axis=0)
    assert np.all((sd > 0.8) & (sd < 1.2)), sd
    assert 0.9 < np.median(scatter) < 1.1


def test_a_snapshot_fixes_nu_and_one_power_law_the_creep_compliance_at_its_time(design_specs):
    """One image at 6 s: markers move as u1(x) J(6 s; E, C_ela, C_vis), so the data fix nu and
    ln J(6 s) only. The fixed combination is the gradient of ln J(6 s) in (ln E, ln C_ela,
    ln C_vis), computed here from the closed-form creep compliance."""
    from kernels import creep_compliance
    from sweep.analyses.timeseries import TRUTH
    from sweep.engine.objective import as_residuals

    spec, video = design_specs["snapshot"]
    space = _space(spec)
    data = as_residuals(spec, spec.scene, "trial_1", video["displacement_mm"])
    fi = iv.fit_interval(space, spec, TRUTH, data)
    assert fi.reason == ""
    assert dict(zip(space.names, fi.identified)) == dict(E=False, nu=True, C_ela=False, C_vis=False)
    assert fi.rank == 2 and len(fi.fixed_combinations) == 1
    lnJ = lambda E, Ce, Cv: math.log(float(creep_compliance("three_element", 6.0, E, Ce, Cv)))   # noqa: E731
    h = 1e-6
    p = [TRUTH["E"], TRUTH["C_ela"], TRUTH["C_vis"]]
    grad = []
    for k in range(3):
        up, dn = list(p), list(p)
        up[k] *= math.exp(h)
        dn[k] *= math.exp(-h)
        grad.append((lnJ(*up) - lnJ(*dn)) / (2 * h))
    grad = np.array(grad) / grad[int(np.argmax(np.abs(grad)))]
    c = fi.fixed_combinations[0]
    got = c[[space.names.index(n) for n in ("E", "C_ela", "C_vis")]]
    assert abs(c[space.names.index("nu")]) < 1e-3
    assert np.allclose(got, grad, atol=2e-3), (got, grad)
    assert np.isfinite(fi.fixed_se).all() and fi.fixed_se[0] > 0


def test_every_sweep_stores_and_prints_its_fits_intervals_and_a_displacement_controlled_design_fixes_only_nu(tmp_path):
    """The indent-and-hold scene (markers only, no force): every fit's interval group is sealed
    into the result file; only nu is identified, its 95 % interval holds the hidden 0.4
    (tests/data/indent_hold/make_data.py), and table and the API say E, C_ela, C_vis are not
    identified instead of printing a number for them."""
    from pathlib import Path

    import h5py

    from sweep import api
    from sweep.engine.fitting import fit_table, read_interval
    from sweep.engine.runner import run_sweep
    from sweep.engine.spec import load_spec_file

    spec = load_spec_file(Path(__file__).resolve().parents[1] / "specs" / "indent_hold.toml")
    out = tmp_path / "ih.h5"
    summary = run_sweep(spec, out, jobs=1, quiet=True)
    assert set(summary["intervals"]["trial_1"]) == {"grid", "refined"}
    with h5py.File(out, "r") as f:
        for grp in ("best", "refined"):
            d = read_interval(f[f"{grp}/trial_1"])
            assert d["parameters"] == ["E", "nu", "C_ela", "C_vis"]
            assert d["identified"].tolist() == [0, 1, 0, 0] and int(d["rank"]) == 1
            assert np.isnan(d["lower95"][[0, 2, 3]]).all() and np.isinf(d["se"][[0, 2, 3]]).all()
            assert d["lower95"][1] < 0.4 < d["upper95"][1]
            assert d["upper95"][1] - d["lower95"][1] < 0.06
            assert 0.3 < float(d["scatter_factor"]) < 1.5     # rounding to 0.1 mm explains the residuals
    table = fit_table(out)
    assert "not identified: E, C_ela, C_vis" in table and "+/- 1e-16" not in table
    df = api.fit_intervals(out)                 # the file is sealed with its intervals: it opens
    row = df[(df.kind == "refined") & (df.parameter == "nu")].iloc[0]
    assert row.identified and row.lower95 < 0.4 < row.upper95
    assert not df[df.parameter == "E"].identified.any()


def test_as_many_readings_as_the_rank_leave_no_misfit_to_measure_and_no_warning(design_specs):
    """One marker (2, off the centre) in one frame: 2 readings against E and nu, rank 2, every
    reading fitted exactly, so the scatter factor is not estimable (NaN, no widening); against
    E, nu, C_ela, C_vis the creep parameters are not identified. Nothing overflows or divides by
    zero on the way (warnings are errors here)."""
    import warnings

    from sweep.analyses.timeseries import TRUTH
    from sweep.engine.design import _raw_of
    from sweep.engine.objective import as_residuals
    from sweep.engine.spec import plan, read_spec

    spec, video = design_specs["snapshot"]
    d = spec.data
    inp = read_spec(dict(scene=d["scene"], model=d["model"], form=d["form"], time_integration=d["time_integration"],
                         trials=d["trials"], markers=[2], grid=d["grid_values"], hypotheses=d["hypotheses"],
                         refine=d["refine"]), scene_source=d["scene_source"])
    one = plan(read_spec(_raw_of(inp.data), scene_source=d["scene_source"]))
    from sweep.engine.objective import ParameterSpace

    space = ParameterSpace.of_grid(one.axes(), "trial_1", [1], start=TRUTH, scale="ln",
                                   exclude=("offset_mm", "marker_height_mm", "C_ela", "C_vis"))
    assert space.names == ("E", "nu")
    data = as_residuals(one, one.scene, "trial_1", video["displacement_mm"])
    assert data.size == 2
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fi = iv.fit_interval(space, one, TRUTH, data)
        fi4 = iv.fit_interval(_space(one), one, TRUTH, data)      # four parameters, two readings
    assert fi.reason == "" and fi.rank == 2 and math.isnan(fi.scatter_factor) and fi.identified.all()
    assert fi4.reason == "" and fi4.rank <= 2 and not fi4.identified[[0, 2, 3]].any()


def test_per_trial_offsets_and_a_categorical_axis_get_their_own_labels_and_are_held(tmp_path):
    """The joint target fits one offset per trial: the API names them offset_mm_1, offset_mm_2 with
    the fit's values; a categorical axis (the floor) is held at the fit's choice, not an interval
    coordinate; metric 'max' stores its reason instead of an interval."""
    import h5py

    from sweep import api
    from sweep.engine.fitting import read_interval
    from sweep.engine.runner import run_sweep
    from sweep.engine.spec import validate_spec

    spec = {"scene": "ultrasonic", "model": "three_element", "chunk_size": 8, "top_k": 2,
            "grid": {"E": {"log": [6e3, 2e4], "n": 3}, "nu": [0.3, 0.45], "C_ela": [3e4], "C_vis": [3e5],
                     "offset_mm": [-2.0, 0.0, 2.0], "floor": ["sliding", "fixed"]},
            "hypotheses": {"nx": 12, "ny": 5, "marker_height_mm": 12.0}, "refine": {"starts": 1, "maxfev": 30}}
    out = tmp_path / "u.h5"
    run_sweep(validate_spec(spec), out, jobs=1, quiet=True)
    df = api.fit_intervals(out)
    joint = df[(df.target == "joint") & (df.kind == "refined")]
    assert list(joint.parameter) == ["E", "nu", "offset_mm_1", "offset_mm_2"]
    with h5py.File(out, "r") as f:
        offs = f["refined/joint/offset_mm"][0]
        assert np.allclose(joint.value.to_numpy()[2:], offs)
        assert read_interval(f["refined/trial_1"])["parameters"] == ["E", "nu", "offset_mm"]
    out2 = tmp_path / "m.h5"
    run_sweep(validate_spec(dict(spec, metric="max")), out2, jobs=1, quiet=True)
    df2 = api.fit_intervals(out2)
    assert df2.reason.str.contains("metric 'max' is not a least-squares fit").all() and not df2.identified.any()
