"""The object's own weight ([object] gravity = true): what it does after frame 0.

Truth by another path: the same FE problem with the weight as a real body-force load acting from
t = 0, the scene's loads delayed by the rest time T, integrated by full-state RK4 to T + the
frames; its markers from t = T on, less their position at T, are what the engine must give (it
adds the closed-form drift u1 (J(T + t) - J(T)) to its own run of the loads alone).
"""
import numpy as np
import pytest

from kernels import Load, PiecewiseLinear, interpolation_matrix, material_batch, simulate
from sweep.engine.evaluate import STATUS_OK, evaluate_points
from sweep.engine.gravity import G
from sweep.engine.model import scene_model
from sweep.engine.spec import SpecError, validate_spec
from sweep.scenes.format import SceneError, load_scene_file

MARKERS = [(1, 8.0, 3.0), (2, 20.0, 7.5), (3, 33.0, 11.0)]
FRAMES = [0.5, 1.0, 2.0, 4.0]
MATERIALS = {"elastic": dict(E=1e4), "maxwell": dict(E=1e4, C=4e4),
             "three_element": dict(E=1e4, C_ela=3e3, C_vis=6e4)}


def _scene(tmp_path, obj_extra="", load=None):
    rows = ["trial,marker,t_s,x_mm,y_mm"]
    for m, x, y in MARKERS:
        rows += [f"1,{m},0,{x},{y}"] + [f"1,{m},{t},{x},{y}" for t in FRAMES]
    (tmp_path / "m.csv").write_text("\n".join(rows) + "\n")
    load = load or ('[[loads]]\nname = "p"\nkind = "pressure"\nfrom_x_mm = 10.0\nto_x_mm = 30.0\n'
                    'pressure_Pa = 300.0\nhistory = [[0.0, 0.0], [1.0, 1.0]]\n')
    (tmp_path / "s.toml").write_text(f"""
[scene]
name = "sagging_block"
[object]
width_mm = 40.0
height_mm = 12.0
thickness_mm = 10.0
density_kg_m3 = 1000.0
{obj_extra}
[[supports]]
region = "bottom"
kind = "fixed"
{load}
[markers]
file = "m.csv"
reading_step_mm = 0.01
""")
    return tmp_path / "s.toml"


def _engine(tmp_path, model, **obj):
    extra = "\n".join(f"{k} = {str(v).lower() if isinstance(v, bool) else v}" for k, v in obj.items())
    _scene(tmp_path, extra)
    p = MATERIALS[model]
    spec = validate_spec(dict(scene="s.toml", model=model, grid=dict({k: [v] for k, v in p.items()}, nu=[0.35]),
                              form="quasi_static", refine=False, time_integration="rk4", dt_fraction=0.1,
                              hypotheses={"nx": 16, "ny": 6}), base_dir=tmp_path)
    res = evaluate_points(spec.data, {k: np.array(v[:1]) for k, v in spec.axes().items()})
    assert res["status"][0] == STATUS_OK, res["reason"][0]
    return res["disp_mm"][0], spec


def _body_force_truth(spec, model, T):
    """Markers (n_frames, n_markers, 2) mm from the weight acting since t = 0 and the loads from T."""
    scene = spec.scene
    hyp = scene.check(dict(spec["hypotheses"]))
    prob = scene.problem(hyp)
    loads = [Load(ld.name, ld.f0, PiecewiseLinear(tuple(t + T for t in ld.profile.times), ld.profile.values))
             for ld in scene.loads(hyp, [0.0], prob.mesh)]
    d = prob.mesh.dim
    f = np.zeros(prob.mesh.n_dofs)
    f[1::d] = -G * prob.mass[1::d]
    prob = prob.with_loads(list(prob.loads) + loads + [Load("weight", f)])
    obs = interpolation_matrix(prob.mesh, scene.marker_positions(hyp))
    p = dict(MATERIALS[model], nu=0.35)
    t = np.array([T] + [T + s for s in FRAMES])
    res = simulate(prob, material_batch(model, **p), t, observe=obs, safety=0.05, subspace=False)
    u = res.u[:, :, 0].reshape(t.size, -1, 2) * 1e3
    return u[1:] - u[0]


@pytest.mark.parametrize("model", ["maxwell", "three_element"])
def test_a_flowing_material_after_a_rest_creeps_as_the_body_force_run_says(tmp_path, model):
    T = 3.0
    got, spec = _engine(tmp_path, model, gravity=True, rested_s=T)
    truth = _body_force_truth(spec, model, T)
    without, _ = _engine(tmp_path, model)
    drift = np.abs(got - without).max()
    assert drift > 1e-3             # the weight's creep is a visible part of the answer (mm)
    np.testing.assert_allclose(got, truth, atol=1e-4 * np.abs(truth).max(), rtol=0)


def test_after_a_long_rest_the_three_element_material_flows_at_its_steady_rate(tmp_path):
    """The default rest (long enough for the Kelvin strain, C_ela / E = 0.3 s, to settle): the same as
    a rest of 20 s (66 retardation times) by the body-force run."""
    got, spec = _engine(tmp_path, "three_element", gravity=True)
    truth = _body_force_truth(spec, "three_element", 20.0)
    np.testing.assert_allclose(got, truth, atol=1e-4 * np.abs(truth).max(), rtol=0)
    assert "steady rate" in spec["gravity_reason"]


def test_an_elastic_object_at_rest_under_its_weight_stays_there(tmp_path):
    got, spec = _engine(tmp_path, "elastic", gravity=True, rested_s=2.0)
    without, _ = _engine(tmp_path, "elastic")
    np.testing.assert_array_equal(got, without)
    truth = _body_force_truth(spec, "elastic", 2.0)       # the body-force run agrees: no drift at all
    np.testing.assert_allclose(got, truth, atol=1e-9)
    assert "moves no marker" in spec["gravity_reason"]


def test_a_flowing_material_under_an_indenter_with_gravity_is_refused(tmp_path):
    cyl = ('[[loads]]\nname = "bar"\nkind = "cylinder"\ndiameter_mm = 6.0\ndepth_mm = 1.0\n'
           'history = [[0.0, 0.0], [1.0, 1.0]]\n')
    _scene(tmp_path, "gravity = true", cyl)
    base = dict(scene="s.toml", form="quasi_static", refine=False, hypotheses={"nx": 16, "ny": 6})
    with pytest.raises(SpecError, match="object.gravity: .*loads .bar.: an indenter, a punch"):
        validate_spec(dict(base, model="three_element", grid={"E": [1e4], "nu": [0.3], "C_ela": [3e3],
                                                               "C_vis": [6e4]}), base_dir=tmp_path)
    elastic = validate_spec(dict(base, model="elastic", grid={"E": [1e4], "nu": [0.3]}), base_dir=tmp_path)
    assert "stays there" in elastic["gravity_reason"]


def test_rested_s_needs_gravity(tmp_path):
    with pytest.raises(SceneError, match="object.rested_s: only with gravity = true"):
        load_scene_file(_scene(tmp_path, "rested_s = 5.0"))
    assert not scene_model(load_scene_file(_scene(tmp_path)).source).obj["gravity"]
