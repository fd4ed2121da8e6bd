"""3D scenes (shape = 'box') against independent constructions.

* A synthetic 3D experiment: marker data made here on an independent path (``kernels`` only:
  box mesh, disc pressure, sliding floor, interpolation, elastic equilibrium) from a hidden
  modulus and weight position (in x and z), written as a scene file with its CSV; the sweep
  through the command line must find them.
* The scene model's loads and indenters against their definitions: the disc's total force is
  the weight, the punch carries it at one node, the lever's prescribed push grows linearly
  from its fulcrum.
* The 3D best fit's ParaView file (``reduction``) against the sweep's own markers: the full
  field written by one code path, the markers observed by another.
* Bad 3D scene files are refused naming the field.
"""
import subprocess
import sys
from pathlib import Path

import h5py
import meshio
import numpy as np
import pytest
import scipy.sparse as sp

from kernels import (ConstraintSchedule, FEProblem, Load, box_mesh, disc_pressure_load, material_batch,
                     simulate_exact, sliding_floor, tet_interpolation_matrix)
from sweep.engine.model import G, SceneModel, shipped
from sweep.scenes.format import SceneError, parse_scene

ROOT = Path(__file__).resolve().parents[1]
W, H, D = 60.0, 24.0, 48.0                      # mm
TRUTH = dict(E=9e3, nu=0.3, x_mm=32.0, z_mm=21.0)
MASS_G = 300.0
MARKERS = [(15.0, 8.0, 24.0), (24.0, 12.0, 24.0), (30.0, 16.0, 30.0), (40.0, 10.0, 18.0), (48.0, 6.0, 24.0)]

SCENE = f"""\
[scene]
name = "synthetic_3d"
[object]
shape = "box"
width_mm = {W}
height_mm = {H}
depth_mm = {D}
density_kg_m3 = 1000.0
nx = 10
ny = 4
nz = 8
[[supports]]
region = "bottom"
kind = "sliding"
[[loads]]
name = "weight"
kind = "weight"
mass_g = {MASS_G}
diameter_mm = 20.0
x_mm = 30.0
z_mm = {{hypothesis = "weight_z_mm"}}
[markers]
file = "markers.csv"
reading_step_mm = 0.01
[hypotheses.weight_z_mm]
default = 24.0
unit = "mm"
bounds = [10.0, 38.0]
"""

SPEC = """\
scene = "scene.toml"
model = "elastic"
time_integration = "exact"
[grid]
E = {log = [4e3, 2e4], n = 5}
nu = 0.3
offset_mm = {lin = [-6.0, 6.0], n = 5}
weight_z_mm = [15.0, 20.0, 25.0]
[refine]
starts = 1
maxfev = 80
"""


def synthetic_markers() -> str:
    """Marker CSV of the hidden truth, built with kernels only (not the scene model)."""
    m = box_mesh(W * 1e-3, H * 1e-3, D * 1e-3, 10, 4, 8)
    F = MASS_G * 1e-3 * G
    R = 10e-3
    f = disc_pressure_load(m, [TRUTH["x_mm"] * 1e-3, TRUTH["z_mm"] * 1e-3], R, F / (np.pi * R**2))
    prob = FEProblem(m, None, 1000.0, ConstraintSchedule.always(sliding_floor(m)), [Load("w", f)])
    obs = tet_interpolation_matrix(m, np.array(MARKERS) * 1e-3, (0, 1))
    res = simulate_exact(prob, material_batch("elastic", E=TRUTH["E"], nu=TRUTH["nu"]), [1.0], observe=obs)
    d = res.u[0, :, 0].reshape(-1, 2) * 1e3
    rows = ["trial,marker,t_s,x_mm,y_mm,z_mm"]
    for k, ((x, y, z), (dx, dy)) in enumerate(zip(MARKERS, d), start=1):
        rows.append(f"1,{k},0,{x},{y},{z}")
        rows.append(f"1,{k},1.0,{x + dx:.6f},{y + dy:.6f},{z}")
    return "\n".join(rows) + "\n"


@pytest.mark.slow
def test_a_synthetic_3d_experiment_recovers_its_modulus_and_weight_position(tmp_path):
    (tmp_path / "scene.toml").write_text(SCENE)
    (tmp_path / "markers.csv").write_text(synthetic_markers())
    (tmp_path / "spec.toml").write_text(SPEC)
    out = tmp_path / "r.h5"
    p = subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), "run", str(tmp_path / "spec.toml"),
                        "--out", str(out), "--jobs", "1", "--quiet"], capture_output=True, text=True,
                       cwd=ROOT, timeout=600)
    assert p.returncode == 0, p.stderr
    with h5py.File(out, "r") as f:
        g = f["refined/trial_1"]
        r = int(np.nanargmin(g["rms_mm"][:]))
        E, off, z = (float(g[k][r]) for k in ("E", "offset_mm", "weight_z_mm"))
        rms = float(g["rms_mm"][r])
        err = g["marker_error_mm"][r][-1]                   # (n_markers, 2): simulated - measured
        measured = f["markers/measured_mm"][-1]
    # the run wrote the best fit's deformed mesh: its field at the markers is the fit
    m = meshio.read(tmp_path / "r_best_fit.vtu")
    from kernels import check_tet_mesh
    mesh = check_tet_mesh(m.points * 1e-3, m.cells_dict["tetra"])
    P = tet_interpolation_matrix(mesh, np.array(MARKERS) * 1e-3, (0, 1))
    at_markers = (P @ m.point_data["displacement_mm"].ravel()).reshape(-1, 2)
    assert np.allclose(at_markers, measured + err, rtol=1e-9, atol=1e-9)
    # the grid holds none of the truth (E = 9 kPa between 8.94 and 13.4 kPa, offset 2 mm between
    # 0 and 3 mm, z = 21 mm between 20 and 25 mm): the refinement must reach it
    assert rms < 1e-3
    assert E == pytest.approx(TRUTH["E"], rel=1e-3)
    assert off == pytest.approx(TRUTH["x_mm"] - 30.0, abs=0.05)
    assert z == pytest.approx(TRUTH["z_mm"], abs=0.05)


def _scene(text=SCENE, csv=None):
    return SceneModel(parse_scene(text, files={"markers.csv": csv or synthetic_markers()}))


def test_the_3d_weight_is_the_whole_weight_on_its_disc_or_punch():
    sc = _scene()
    hyp = sc.check({})
    prob = sc.problem(hyp)
    (ld,) = sc.loads(hyp, [0.0, 5.0], prob.mesh)
    F = MASS_G * 1e-3 * G
    fy = ld.f0[1::3]
    assert np.allclose(fy.sum(axis=0), -F, rtol=1e-12)
    assert np.abs(ld.f0[0::3]).max() == 0 and np.abs(ld.f0[2::3]).max() == 0
    # its centroid sits at the disc's centre (x = 30 + offset, z = 24 mm)
    xs, zs = prob.mesh.nodes[:, 0] * 1e3, prob.mesh.nodes[:, 2] * 1e3
    for k, x0 in enumerate((30.0, 35.0)):
        assert (fy[:, k] @ xs) / fy[:, k].sum() == pytest.approx(x0, abs=0.05)
        assert (fy[:, k] @ zs) / fy[:, k].sum() == pytest.approx(24.0, abs=0.05)
    # a rigid punch: one node carries the force, the disc's top nodes share one vertical move
    punch = _scene(SCENE.replace('z_mm = {hypothesis = "weight_z_mm"}', 'z_mm = {hypothesis = "weight_z_mm"}\n'
                                 'model = "punch"'))
    pr = punch.problem(punch.check({}))
    (pl,) = pr.loads
    assert pl.f0.sum() == pytest.approx(-F, rel=1e-12) and np.count_nonzero(pl.f0) == 1
    A = pr.schedule.phases[0][1].groups[-1].A
    top = pr.mesh.boundary_nodes("top")
    r2 = (pr.mesh.nodes[top, 0] * 1e3 - 30.0) ** 2 + (pr.mesh.nodes[top, 2] * 1e3 - 24.0) ** 2
    assert A.shape[1] == np.count_nonzero(r2 <= 10.0**2 * (1 + 1e-9)) - 1


def test_the_bar_lever_pushes_linearly_from_its_fulcrum():
    mr = shipped("mr_bar_3d")
    R, d, g = 10.0, 4.0, 20.0                              # mm: bar radius, depth at the pushed end, gap
    for end in ("none", "front", "back"):
        hyp = mr.check(dict(nx=12, ny=6, nz=12, fixed_end=end, push_depth_mm=d, pivot_beyond_mm=g))
        prob = mr.problem(hyp)
        push = [gr for gr in prob.schedule.phases[0][1].groups if gr.name.startswith("load ")][0]
        A = sp.csc_matrix(push.A)
        assert np.all(np.diff(A.indptr) == 1)             # one DOF per column,
        assert np.all(A.indices % 3 == 1)                  # vertical
        nodes = A.indices // 3
        x, z = prob.mesh.nodes[nodes, 0] * 1e3, prob.mesh.nodes[nodes, 2] * 1e3
        depth = {"none": np.full_like(z, d), "front": d * (z + g) / (55.0 + g),
                 "back": d * (55.0 + g - z) / (55.0 + g)}[end]
        gap = R - np.sqrt(R**2 - (x - 25.0) ** 2)
        assert np.allclose(push.b0 * 1e3, -(depth - gap), atol=1e-12)
        assert np.all(gap < depth)
    # the lever's ends differ; 'none' is the 2D scene's even push
    assert end == "back"


@pytest.mark.slow
def test_the_3d_best_fit_vtu_holds_the_field_the_markers_see(tmp_path):
    from sweep.analyses.reduction import markers_at
    from sweep.engine.export import write_point
    from sweep.engine.spec import validate_spec

    spec = validate_spec({"scene": "ultrasonic_3d", "model": "elastic", "time_integration": "exact",
                          "trials": [1], "markers": [1, 2, 3, 4, 5], "refine": False,
                          "grid": {"E": [1.1e4], "nu": [0.4], "offset_mm": [3.0], "marker_height_mm": [12.0]},
                          "hypotheses": {"nx": 6, "ny": 2, "nz": 6, "weight_z_mm": 30.0, "floor": "fixed"}})
    params = dict(E=1.1e4, nu=0.4, offset_mm=3.0, marker_height_mm=12.0)
    vtu = write_point(spec, params, tmp_path / "fit.vtu")
    m = meshio.read(vtu)
    u = m.point_data["displacement_mm"]                     # (n_nodes, 3) mm
    from kernels import check_tet_mesh
    mesh = check_tet_mesh(m.points * 1e-3, m.cells_dict["tetra"])
    hyp = spec.scene.check(dict(spec["hypotheses"], marker_height_mm=12.0))
    pts = spec.scene.marker_positions(hyp)
    P = tet_interpolation_matrix(mesh, pts, (0, 1))
    from_vtu = (P @ u.ravel()).reshape(-1, 2)
    d = markers_at(spec, params)[-1]
    assert np.allclose(from_vtu, d, rtol=1e-9, atol=1e-12)
    assert np.abs(d).max() > 0.1                            # a real deformation, mm


BAD = [
    ("thickness", "shape = \"box\"", "shape = \"box\"\nthickness_mm = 5.0", "object.thickness_mm"),
    ("point force", "[[loads]]\nname = \"weight\"",
     "[[loads]]\nname = \"f\"\nkind = \"point_force\"\nx_mm = 5.0\ny_mm = 5.0\n[[loads]]\nname = \"weight\"",
     ),
    ("slice", "diameter_mm = 20.0", "diameter_mm = 20.0\nslice = \"depth_average\"", "slice"),
    ("mesh levels", "nz = 8", "nz = 8\nmesh_levels = [[2, 2], [4, 4], [8, 8]]", "mesh_levels"),
    ("marker outside the depth", "reading_step_mm = 0.01", "reading_step_mm = 0.01\norigin_z_mm = 30.0",
     "origin_z_mm"),
]


@pytest.mark.parametrize("case", BAD, ids=[c[0] for c in BAD])
def test_bad_3d_scene_files_name_the_field(case):
    name, old, new = case[:3]
    field = case[3] if len(case) > 3 else "kind"
    text = SCENE.replace(old, new, 1)
    assert text != SCENE
    with pytest.raises(SceneError, match=field):
        parse_scene(text, files={"markers.csv": synthetic_markers()})


def test_2d_scenes_refuse_3d_fields():
    us = (ROOT / "sweep" / "scenes" / "ultrasonic.toml").read_text()
    files = {n: (ROOT / "sweep" / "scenes" / n).read_text()
             for n in ("data/ultrasonic_markers.csv", "data/paper_reported.csv")}
    for old, new, field in (("x_mm = 37.5 ", "x_mm = 37.5\nz_mm = 10.0\n", "z_mm"),
                            ('y_axis = "+y"', 'y_axis = "+y"\norigin_z_mm = 1.0', "origin_z_mm"),
                            ("thickness_mm = 75.0", "thickness_mm = 75.0\ndepth_mm = 75.0", "depth_mm")):
        text = us.replace(old, new, 1)
        assert text != us
        with pytest.raises(SceneError, match=field):
            parse_scene(text, files=files)


def _tet_scene(tmp_path, mesh, name="block.vtu"):
    from kernels import write_tet_mesh

    write_tet_mesh(tmp_path / name, mesh)
    text = SCENE.replace('''shape = "box"
width_mm = 60.0
height_mm = 24.0
depth_mm = 48.0''', f'''shape = "tet_mesh"
mesh_file = "{name}"''').replace("nx = 10\nny = 4\nnz = 8\n", "")
    assert "tet_mesh" in text and "nx =" not in text
    return text


@pytest.mark.slow
def test_a_tet_mesh_file_gives_the_box_scenes_markers(tmp_path):
    from sweep.analyses.reduction import markers_at
    from sweep.engine.spec import validate_spec
    from sweep.scenes.format import load_scene_file

    (tmp_path / "markers.csv").write_text(synthetic_markers())
    # the box scene's own mesh, in mm, as a file a lab would bring (gmsh, or any meshio format)
    text = _tet_scene(tmp_path, box_mesh(W, H, D, 10, 4, 8))
    (tmp_path / "scene_file.toml").write_text(text)
    (tmp_path / "scene.toml").write_text(SCENE)
    params = dict(E=9e3, nu=0.3, offset_mm=2.0, weight_z_mm=21.0)
    out = []
    for sc in ("scene.toml", "scene_file.toml"):
        spec = validate_spec({"scene": sc, "model": "elastic", "time_integration": "exact", "refine": False,
                              "grid": {k: [v] for k, v in params.items()}}, base_dir=tmp_path)
        out.append(markers_at(spec, params))
    assert np.allclose(out[0], out[1], rtol=1e-10, atol=1e-13)
    s = load_scene_file(tmp_path / "scene_file.toml")
    assert (s.obj["width_mm"], s.obj["height_mm"], s.obj["depth_mm"]) == (W, H, D)


def test_bad_tet_mesh_files_are_refused_naming_the_file(tmp_path):
    from sweep.scenes.format import load_scene_file

    (tmp_path / "markers.csv").write_text(synthetic_markers())
    m = box_mesh(W, H, D, 2, 2, 2)
    cases = {
        "junk.vtu": None,                                            # not a mesh at all
        "flat.vtu": (m.nodes, [("triangle", m.boundary_faces())]),   # no tetrahedra
        "shifted.vtu": (m.nodes + 5.0, [("tetra", m.tets)]),          # not at the origin
        "free.vtu": (np.vstack([m.nodes, [[1.0, 1.0, 1.0]]]), [("tetra", m.tets)]),
    }
    msgs = {"junk.vtu": "meshio cannot read", "flat.vtu": "tetra", "shifted.vtu": "origin",
            "free.vtu": None}
    for name, content in cases.items():
        if content is None:
            (tmp_path / name).write_text("not a mesh\n")
        else:
            meshio.write(tmp_path / name, meshio.Mesh(content[0], content[1]))
        text = _tet_scene(tmp_path, m, "ok.vtu").replace('mesh_file = "ok.vtu"', f'mesh_file = "{name}"')
        (tmp_path / "s.toml").write_text(text)
        if msgs[name] is None:      # an unused point is dropped (a file's geometry points), not an error
            load_scene_file(tmp_path / "s.toml")
            continue
        with pytest.raises(SceneError, match="object.mesh_file") as exc:
            load_scene_file(tmp_path / "s.toml")
        assert msgs[name] in str(exc.value) and name in str(exc.value)


@pytest.mark.slow
def test_a_locking_tet_pattern_is_warned_about_with_its_measured_error():
    from sweep.engine.spec import validate_spec

    raw = {"scene": "ultrasonic_3d", "model": "elastic", "time_integration": "exact", "refine": False,
           "trials": [1], "grid": {"E": [1e4], "nu": [0.3, 0.45], "marker_height_mm": [10.0]},
           "hypotheses": {"nx": 6, "ny": 2, "nz": 6}}
    assert not validate_spec(dict(raw, hypotheses=dict(raw["hypotheses"], pattern="mirrored")))["warnings"]
    w = validate_spec(dict(raw, hypotheses=dict(raw["hypotheses"], pattern="kuhn")))["warnings"]
    assert len(w) == 1 and "lock" in w[0] and "0.21 mm" in w[0]


@pytest.mark.slow
def test_the_best_fit_file_of_an_rk4_sweep_is_its_fit(tmp_path):
    """The RK4 path of the ParaView export (a three-element sweep): the field at the markers is
    the stored fit at every compared time."""
    from sweep.engine.export import write_best_fit

    (tmp_path / "scene.toml").write_text(SCENE.replace("nx = 10\nny = 4\nnz = 8", "nx = 4\nny = 2\nnz = 4"))
    csv = synthetic_markers().splitlines()                # a second frame at 3 s (its readings as at 1 s)
    rows = csv + [r.replace(",1.0,", ",3.0,") for r in csv[1:] if ",1.0," in r]
    (tmp_path / "markers.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "spec.toml").write_text("""\
scene = "scene.toml"
model = "three_element"
time_integration = "rk4"
refine = false
[grid]
E = [8e3, 1.2e4]
nu = 0.3
C_ela = 5e4
C_vis = 1e6
""")
    out = tmp_path / "r.h5"
    p = subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), "run", str(tmp_path / "spec.toml"),
                        "--out", str(out), "--jobs", "1", "--quiet"], capture_output=True, text=True,
                       cwd=ROOT, timeout=600)
    assert p.returncode == 0, p.stderr
    vtu = write_best_fit(out, tmp_path / "fit.vtu", "trial_1")
    m = meshio.read(vtu)
    from kernels import check_tet_mesh
    mesh = check_tet_mesh(m.points * 1e-3, m.cells_dict["tetra"])
    P = tet_interpolation_matrix(mesh, np.array(MARKERS) * 1e-3, (0, 1))
    with h5py.File(out, "r") as f:
        g = f["best/trial_1"]
        sim = g["marker_error_mm"][0] + f["markers/measured_mm"][:]       # (n_states, n_markers, 2)
    names = [k for k in m.point_data if k.startswith("displacement_mm_")]
    assert len(names) == 2
    for k, name in enumerate(names):
        at = (P @ m.point_data[name].ravel()).reshape(-1, 2)
        assert np.allclose(at, sim[k], rtol=1e-9, atol=1e-9)
    # creep between the frames: the later state is further down (three-element, load held)
    assert np.all(sim[1][:, 1] < sim[0][:, 1])


@pytest.mark.slow
def test_a_tet_mesh_scene_runs_through_the_command_line(tmp_path):
    """The whole command on a lab's own tet mesh: figure and ParaView file on that mesh."""
    (tmp_path / "markers.csv").write_text(synthetic_markers())
    mesh = box_mesh(W, H, D, 6, 3, 5)
    (tmp_path / "scene.toml").write_text(_tet_scene(tmp_path, mesh))
    (tmp_path / "spec.toml").write_text('scene = "scene.toml"\nmodel = "elastic"\ntime_integration = "exact"\n'
                                        'refine = false\n[grid]\nE = [9e3]\nnu = 0.3\n')
    p = subprocess.run([sys.executable, str(ROOT / "run_sweep.py"), "run", str(tmp_path / "spec.toml"),
                        "--out", str(tmp_path / "r.h5"), "--jobs", "1", "--quiet"], capture_output=True,
                       text=True, cwd=ROOT, timeout=600)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "r.png").stat().st_size > 10_000
    m = meshio.read(tmp_path / "r_best_fit.vtu")
    assert np.allclose(m.points, mesh.nodes, rtol=0, atol=1e-9) and np.array_equal(m.cells_dict["tetra"], mesh.tets)
    assert np.abs(m.point_data["displacement_mm"]).max() > 0.1
