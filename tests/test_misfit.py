"""kernels.marker_misfit and the per-target errors built on it (sweep.engine.evaluate.marker_errors)
against the plain NumPy reduction of the flattened residuals, with missing readings and points
not simulated; a point's errors are the same bits in any batch."""
import numpy as np
import pytest

from sweep.engine.evaluate import marker_errors

LABELS = [(1, m) for m in range(1, 6)] + [(2, m) for m in range(1, 6)]


def _plain(disp, meas, cols):
    """RMS and max of the residuals of ``cols`` over states and x/y, NaN skipped (NumPy)."""
    r = (disp - meas[None])[:, :, cols, :].reshape(disp.shape[0], -1)
    ok = np.isfinite(r)
    n = ok.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt(np.where(ok, r, 0.0).__pow__(2).sum(axis=1) / n)
        mx = np.where(ok, np.abs(r), -np.inf).max(axis=1)
    return np.where(n > 0, rms, np.nan), np.where(n > 0, mx, np.nan)


@pytest.mark.parametrize("n_states", [1, 3])
def test_every_targets_errors_equal_the_plain_reduction(n_states):
    rng = np.random.default_rng(n_states)
    disp = rng.normal(size=(500, n_states, 10, 2))
    disp[7] = np.nan                                        # a point not simulated
    meas = rng.normal(size=(n_states, 10, 2))
    meas[0, 3, 1] = np.nan                                  # a missing reading
    meas[:, 9, :] = np.nan                                  # a marker never read
    out = marker_errors(disp, meas, LABELS, [1, 2], [1, 2, 3, 4, 5], {"subset": [1, 2, 3]})
    expect = {"trial_1": list(range(5)), "trial_2": list(range(5, 10)), "joint_same_offset": list(range(10)),
              "subset": [1, 2, 3]}
    assert set(out) == set(expect)
    for name, cols in expect.items():
        rms, mx = _plain(disp, meas, cols)
        np.testing.assert_allclose(out[name][0], rms, rtol=1e-14, err_msg=name)
        np.testing.assert_array_equal(out[name][1], mx, err_msg=name)
        assert np.isnan(out[name][0][7]) and np.isnan(out[name][1][7])
    only_unread = marker_errors(disp, meas, LABELS, [2], [5])["trial_2"]
    assert np.all(np.isnan(only_unread[0])) and np.all(np.isnan(only_unread[1]))


def test_a_points_errors_do_not_depend_on_its_batch():
    rng = np.random.default_rng(1)
    disp = rng.normal(size=(301, 2, 10, 2))
    meas = rng.normal(size=(2, 10, 2))
    whole = marker_errors(disp, meas, LABELS, [1, 2], [1, 2, 4])
    parts = [marker_errors(disp[a:a + 37], meas, LABELS, [1, 2], [1, 2, 4]) for a in range(0, 301, 37)]
    for name in whole:
        for k in (0, 1):
            np.testing.assert_array_equal(whole[name][k], np.concatenate([p[name][k] for p in parts]))
