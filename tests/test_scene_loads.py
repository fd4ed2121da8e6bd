"""Scene-file supports and loads against independent truth: a closed-form uniform compression
(region supports, a pressure load) and scikit-fem (pinned region, point force), each through
a scene file and the engine's evaluation."""

import numpy as np
import pytest

from sweep.engine.evaluate import STATUS_OK, evaluate_points
from sweep.engine.spec import validate_spec

MARKERS = [(1, 8.0, 3.0), (2, 20.0, 7.5), (3, 33.0, 11.0), (4, 39.0, 1.0)]     # marker, x, y (mm)


def _scene(tmp_path, supports, loads):
    rows = ["trial,marker,t_s,x_mm,y_mm"]
    for m, x, y in MARKERS:
        rows += [f"1,{m},0,{x},{y}", f"1,{m},1,{x},{y}"]        # the t = 1 s readings are unused
    (tmp_path / "m.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "s.toml").write_text(f"""
[scene]
name = "block"
[object]
width_mm = 40.0
height_mm = 12.0
thickness_mm = 10.0
density_kg_m3 = 1000.0
{supports}
{loads}
[markers]
file = "m.csv"
reading_step_mm = 0.5
""")


def _simulate(tmp_path, E, nu, nx=16, ny=6, pattern="union_jack"):
    spec = validate_spec(dict(scene="s.toml", model="elastic", grid={"E": [E], "nu": [nu]},
                              form="quasi_static", refine=False,
                              hypotheses={"nx": nx, "ny": ny, "pattern": pattern}), base_dir=tmp_path)
    res = evaluate_points(spec.data, {k: np.array(v[:1]) for k, v in spec.axes().items()})
    assert res["status"][0] == STATUS_OK, res["reason"][0]
    return res["disp_mm"][0, 0], spec


def test_region_supports_and_a_pressure_give_uniform_plane_strain_compression(tmp_path):
    """Bottom held in y, left side held in x (symmetry planes), pressure p on the whole top:
    sigma_yy = -p, sigma_xx = 0, so u_x = nu (1 + nu) p x / E, u_y = -(1 - nu^2) p y / E,
    a linear field that P1 reproduces exactly on any mesh (a patch test through the scene file)."""
    p, E, nu = 2000.0, 1e4, 0.3
    _scene(tmp_path,
           '[[supports]]\nregion = {y_mm = [0, 0]}\nkind = "sliding_x"\n'
           '[[supports]]\nregion = "left"\nkind = "sliding_y"\n',
           f'[[loads]]\nname = "p"\nkind = "pressure"\nfrom_x_mm = 0.0\nto_x_mm = 40.0\npressure_Pa = {p}\n')
    for pattern in ("union_jack", "right"):
        d, _ = _simulate(tmp_path, E, nu, pattern=pattern)
        xy = np.array([(x, y) for _, x, y in MARKERS])
        exact = np.column_stack([nu * (1 + nu) * p / E * xy[:, 0], -(1 - nu**2) * p / E * xy[:, 1]])
        np.testing.assert_allclose(d, exact, rtol=1e-9, atol=1e-12)


def test_a_pinned_base_under_a_point_force_matches_scikit_fem(tmp_path):
    skfem = pytest.importorskip("skfem")
    from skfem.models.elasticity import linear_elasticity

    from kernels import lame_parameters, rectangle_mesh

    E, nu, fx, fy = 1.2e4, 0.35, 0.05, -0.2
    _scene(tmp_path, '[[supports]]\nregion = "bottom"\nkind = "pinned"\n',
           f'[[loads]]\nname = "f"\nkind = "point_force"\nx_mm = 25.0\ny_mm = 12.0\nfx_N = {fx}\nfy_N = {fy}\n')
    d, spec = _simulate(tmp_path, E, nu)
    # the same mesh assembled and solved by scikit-fem
    mesh = rectangle_mesh(0.040, 0.012, 16, 6, "union_jack")
    m = skfem.MeshTri(mesh.nodes.T.copy(), mesh.tris.T.copy())
    basis = skfem.Basis(m, skfem.ElementVector(skfem.ElementTriP1()))
    lam, mu = lame_parameters(E, nu)
    K = 0.010 * skfem.asm(linear_elasticity(float(lam), float(mu)), basis)
    node = int(np.argmin((mesh.nodes[:, 0] - 0.025) ** 2 + (mesh.nodes[:, 1] - 0.012) ** 2))
    f = np.zeros(K.shape[0])
    f[basis.nodal_dofs[0, node]], f[basis.nodal_dofs[1, node]] = fx, fy
    fixed = basis.get_dofs(lambda x: np.isclose(x[1], 0.0)).all()
    u = skfem.solve(*skfem.condense(K, f, D=fixed))
    pts = np.array([(x, y) for _, x, y in MARKERS]) * 1e-3
    val = basis.probes(pts.T) @ u
    ref = np.column_stack([val[:len(pts)], val[len(pts):]]) * 1e3
    assert np.abs(ref).max() > 0.1                               # a real response (mm)
    np.testing.assert_allclose(d, ref, rtol=1e-9, atol=1e-12)


def test_a_literal_plane_in_the_object_is_used(tmp_path):
    """plane = "stress" written in [object] gives what the plane hypothesis at "stress" gives."""
    p = 2000.0
    sup = '[[supports]]\nregion = {y_mm = [0, 0]}\nkind = "sliding_x"\n[[supports]]\nregion = "left"\nkind = "sliding_y"\n'
    ld = f'[[loads]]\nname = "p"\nkind = "pressure"\nfrom_x_mm = 0.0\nto_x_mm = 40.0\npressure_Pa = {p}\n'
    _scene(tmp_path, sup, ld)
    strain, _ = _simulate(tmp_path, 1e4, 0.3)
    text = (tmp_path / "s.toml").read_text()
    (tmp_path / "s.toml").write_text(text.replace("density_kg_m3 = 1000.0", 'density_kg_m3 = 1000.0\nplane = "stress"'))
    stress, _ = _simulate(tmp_path, 1e4, 0.3)
    # plane stress, uniaxial: u_x = nu p x / E, u_y = -p y / E
    xy = np.array([(x, y) for _, x, y in MARKERS])
    np.testing.assert_allclose(stress, np.column_stack([0.3 * p / 1e4 * xy[:, 0], -p / 1e4 * xy[:, 1]]),
                               rtol=1e-9, atol=1e-12)
    assert np.abs(stress - strain).max() > 1e-3


def test_field_ranges_hold_over_a_hypothesis_bounds_and_floors_stay_on_the_bottom(tmp_path):
    from sweep.scenes import SceneError, load_scene_file

    ld = '[[loads]]\nname = "w"\nkind = "weight"\nmass_g = {hypothesis = "m"}\ndiameter_mm = 10.0\n'
    _scene(tmp_path, '[[supports]]\nregion = "bottom"\nkind = "fixed"\n', ld)
    text = (tmp_path / "s.toml").read_text()
    (tmp_path / "s.toml").write_text(text + '[hypotheses.m]\ndefault = 50.0\nbounds = [-100.0, 100.0]\n')
    with pytest.raises(SceneError, match=r"loads\[0\]\.mass_g.*over the bounds of hypothesis m"):
        load_scene_file(tmp_path / "s.toml")
    _scene(tmp_path, '[[supports]]\nregion = "left"\nkind = {hypothesis = "k"}\n'
                     '[[supports]]\nregion = "bottom"\nkind = "fixed"\n', "")
    text = (tmp_path / "s.toml").read_text()
    (tmp_path / "s.toml").write_text(text + '[hypotheses.k]\ndefault = "pinned"\nchoices = ["pinned", "fixed"]\n')
    with pytest.raises(SceneError, match=r"supports\[0\]\.kind.*floors"):
        load_scene_file(tmp_path / "s.toml")


def test_offsets_follow_the_loads_actual_positions_and_chords(tmp_path):
    from sweep.engine.spec import SpecError

    # the MR bar held at x = 25 mm may move 12 mm (the bar's own bounds 10-45 mm do not matter)
    spec = dict(scene="mr_bar", model="elastic", form="quasi_static", grid={"E": [1e4], "nu": [0.3],
                "offset_mm": [-12.0, 12.0]}, hypotheses={"nx": 22, "ny": 10})
    validate_spec(spec)
    with pytest.raises(SpecError, match=r"grid\.offset_mm.*allowed \[-25, 30\]"):
        validate_spec(dict(spec, grid=dict(spec["grid"], offset_mm=[0.0, 31.0])))
    # a pressure chord 10-30 mm on the 40 mm block may move -10 to +10 mm
    _scene(tmp_path, '[[supports]]\nregion = "bottom"\nkind = "fixed"\n',
           '[[loads]]\nname = "p"\nkind = "pressure"\nfrom_x_mm = 10.0\nto_x_mm = 30.0\npressure_Pa = 100.0\n')
    base = dict(scene="s.toml", model="elastic", form="quasi_static", hypotheses={"nx": 16, "ny": 6})
    validate_spec(dict(base, grid={"E": [1e4], "nu": [0.3], "offset_mm": [-10.0, 10.0]}), base_dir=tmp_path)
    with pytest.raises(SpecError, match=r"chord 10-30 mm.*allowed \[-10, 10\]"):
        validate_spec(dict(base, grid={"E": [1e4], "nu": [0.3], "offset_mm": [35.0]}), base_dir=tmp_path)


def test_a_lift_at_a_jump_keeps_the_value_before_it():
    from sweep.engine.model import SceneModel

    ld = {"kind": "point_force", "history": ((0.0, 1.0), (5.0, 1.0), (5.0, 2.0)), "lift_s": 5.0}
    prof = SceneModel._profile(ld, {})
    assert [prof(t) for t in (2.5, 4.999, 5.0, 7.0)] == [1.0, 1.0, 0.0, 0.0]
