"""The sweep's RK4 in the invariant subspace: a scene the closed form refuses (two indenters lifted
at different times) evaluated by the engine, against the same evaluation on the full state."""
import numpy as np
import pytest

import kernels.subspace
from sweep.engine.evaluate import STATUS_OK, evaluate_points
from sweep.engine.spec import validate_spec

MARKERS = [(1, 12.0, 6.0), (2, 25.0, 6.0), (3, 38.0, 6.0)]       # marker, x, y (mm) from the bottom-left


def _scene(tmp_path):
    rows = ["trial,marker,t_s,x_mm,y_mm"]
    for m, x, y in MARKERS:
        rows += [f"1,{m},{t},{x},{y}" for t in range(7)]        # positions unused: the test compares runs
    (tmp_path / "m.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "s.toml").write_text("""
[scene]
name = "two_lifts"
[object]
width_mm = 50.0
height_mm = 20.0
thickness_mm = 50.0
density_kg_m3 = 1050.0
[[supports]]
region = "bottom"
kind = "fixed"
[[loads]]
name = "left"
kind = "cylinder"
diameter_mm = 6.0
depth_mm = 1.0
x_mm = 15.0
history = [[0.0, 0.0], [1.0, 1.0]]
lift_s = 2.0
[[loads]]
name = "right"
kind = "cylinder"
diameter_mm = 6.0
depth_mm = 1.5
x_mm = 35.0
moves_with_offset = false
history = [[0.0, 0.0], [1.0, 1.0]]
lift_s = 3.5
[markers]
file = "m.csv"
reading_step_mm = 0.1
""")


def _evaluate(tmp_path, offsets=(0.0,)):
    spec = validate_spec(dict(scene="s.toml", model="three_element", form="quasi_static", refine=False,
                              grid={"E": [1e4, 3e4], "nu": [0.3, 0.45], "C_ela": [1e3, 1e4], "C_vis": [1e5],
                                    "offset_mm": list(offsets)},
                              hypotheses={"nx": 25, "ny": 10}), base_dir=tmp_path)
    axes = spec.axes()
    grid = np.meshgrid(*axes.values(), indexing="ij")
    params = {k: g.ravel() for k, g in zip(axes, grid)}
    return spec, evaluate_points(spec.data, params)


@pytest.mark.parametrize("offsets", [(0.0,), (-2.0, 3.0)])
def test_the_sweep_integrates_two_lifts_in_the_subspace_as_on_the_full_state(tmp_path, monkeypatch, offsets):
    _scene(tmp_path)
    spec, res = _evaluate(tmp_path, offsets)
    assert spec.data["integration"] == "rk4"            # two releases: the closed form does not apply
    ok = res["status"] == STATUS_OK
    assert ok.all()
    assert np.all(res["integrator"] == 2)               # every point in the subspace
    cc = res["crosscheck"][np.isfinite(res["crosscheck"])]
    assert cc.size >= 1 and np.all(cc <= 1e-9)          # its own check against the full state (mm)
    monkeypatch.setattr(kernels.subspace, "PAYOFF", np.inf)   # the full state everywhere
    _, full = _evaluate(tmp_path, offsets)
    assert np.all(full["integrator"] == 0)
    scale = np.nanmax(np.abs(full["disp_mm"]))
    assert scale > 0.1
    assert np.nanmax(np.abs(res["disp_mm"] - full["disp_mm"])) <= 1e-10 * scale
    assert np.array_equal(res["n_steps"], full["n_steps"])
