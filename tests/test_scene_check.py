"""Scenes whose fields are valid but whose physics is not: refused before any work, by ``run``
and ``scenes`` alike, with one ``error:`` line naming the field (issue 25).

Every case goes through ``run_sweep.main`` in this process, as in test_hostile_input.py:
exit 2, one line, no traceback, nothing written. The silently-wrong cases (a triangle listed
twice, a quad among triangles, a top edge off by 0.01 mm) also check that the scene with the
defect removed gives the results it gave before; the refused-although-valid cases (front and
back supports, a spreadsheet's byte-order mark, a scene reached through a link) that they run.
"""
import math
import os
from pathlib import Path

import numpy as np
import pytest

from test_hostile_input import (ROOT, _my, _scene_case, _ultrasonic_3d, assert_refused, run_and_scenes_refuse,
                                run_main)
from test_scene_files import rectangle_mm

MY_LEVELS = "mesh_levels = [[12, 5], [24, 10], [48, 20], [96, 40], [192, 80]]"
_CSV = (ROOT / "tests" / "data" / "my_experiment" / "markers.csv").read_text()


def _csv_rows(fn):
    """The marker file with ``fn(fields) -> fields`` applied to every data row."""
    out = []
    for ln in _CSV.splitlines(keepends=True):
        if ln.startswith("#") or ln.startswith("trial"):
            out.append(ln)
        else:
            out.append(",".join(fn(ln.rstrip("\n").split(","))) + "\n")
    return "".join(out)


def _append(t, extra):
    return t[0] + extra, t[1]


def _mesh_scene(text=None):
    """my_experiment on the triangle mesh file m.msh instead of its rectangle."""
    text, files = _my() if text is None else (text, _my()[1])
    text = text.replace('shape = "rectangle"\nwidth_mm = 60.0\nheight_mm = 25.0\n',
                        'shape = "mesh"\nmesh_file = "m.msh"\n').replace(MY_LEVELS + "\n", "")
    return text, files


def _gmsh_bytes(tmp, nodes, cells):
    """A Gmsh 2.2 file of ``cells`` [(type, array)] as bytes."""
    import meshio

    pts = np.column_stack([np.asarray(nodes, float), np.zeros(len(nodes))])
    f = tmp / "x.msh"
    tags = [np.ones(len(c), dtype=np.int64) for _, c in cells]
    meshio.write(f, meshio.Mesh(pts, cells, cell_data={"gmsh:physical": tags, "gmsh:geometrical": tags}),
                 file_format="gmsh22", binary=False)
    return f.read_bytes()


def _l_shape():
    """The 60 x 25 mm rectangle (12 x 5 cells) with its top-right 30 x 5 mm cut away: the top
    (y = 25) is the left half only."""
    nodes, tris = rectangle_mm(12, 5)
    c = nodes[tris].mean(axis=1)
    return nodes, tris[~((c[:, 0] > 30) & (c[:, 1] > 20))]


def _v_bottom():
    """The rectangle whose floor is a V of slope 0.25 (14 degrees) with its tip at x = 30 mm: no
    boundary edge faces down within SIDE_ANGLE_DEG, so it has no flat bottom for a floor."""
    nodes, tris = rectangle_mm(12, 5)
    x, y = nodes.T
    return np.column_stack([x, y + 0.25 * np.abs(x - 30.0) * (1 - y / 25.0)]), tris


def _two_parts():
    """The rectangle and a second 10 x 10 mm block beside it at x = 62-72 mm, y = 5-15 mm,
    touching nothing (no support reaches it)."""
    from kernels import rectangle_mesh

    nodes, tris = rectangle_mm(12, 5)
    b = rectangle_mesh(0.010, 0.010, 2, 2, "union_jack")
    bn = b.nodes * 1000.0 + [62.0, 5.0]
    return np.vstack([nodes, bn]), np.vstack([tris, b.tris + len(nodes)])


def _case_files(tmp_path, mesh):
    """The files of a mesh-file case: m.msh made now (it needs a folder)."""
    nodes, cells = mesh
    cells = cells if isinstance(cells, list) else [("triangle", cells)]
    return {"m.msh": _gmsh_bytes(tmp_path, nodes, cells)}


def _with_load(block):
    """my_experiment with its [[loads]] table replaced by ``block``."""
    text, files = _my()
    a, b = text.index("[[loads]]"), text.index("[markers]")
    return text[:a] + "[[loads]]\n" + block + "\n" + text[b:], files

#: (id, (scene text, files) or a function of tmp_path giving them, words of the error line)
PHYSICS_CASES = [
    # refused only after the sweep ran (exit 3) before
    ("support_box_off_object", _append(_my(), '\n[[supports]]\nregion = {x_mm = [100, 120], y_mm = [0, 5]}\n'
                                               'kind = "pinned"\n'), ["supports[1].region", "selects no node"]),
    ("left_side_held_in_x_only", _my('region = "bottom"\nkind = "sliding"', 'region = "left"\nkind = "sliding_y"'),
     ["supports", "free to move rigidly", "translation along y"]),
    ("one_pinned_corner", _my('region = "bottom"\nkind = "sliding"',
                              'region = {x_mm = [0, 0], y_mm = [0, 0]}\nkind = "pinned"'),
     ["supports", "free to move rigidly", "rotation"]),
    ("disconnected_part", lambda tmp: (_mesh_scene()[0], dict(_my()[1], **_case_files(tmp, _two_parts()))),
     ["object.mesh_file", "2 disconnected parts", "support each"]),
    ("v_shaped_floor", lambda tmp: (_mesh_scene()[0], dict(_my()[1], **_case_files(tmp, _v_bottom()))),
     ["supports[0].region", "no flat 'bottom' side"]),
    ("punch_1mm_on_15mm_cells", (_my(MY_LEVELS, "mesh_levels = [[4, 2], [8, 4], [16, 8]]\n")[0].replace(
        'model = "pressure"', 'model = "punch"').replace("diameter_mm = 30.0", "diameter_mm = 1.0"), _my()[1]),
     ["loads[0]", "punch", "covers 1 top node", "at least 2"]),
    ("cylinder_between_nodes", _with_load('name = "bar"\nkind = "cylinder"\ndiameter_mm = 0.01\ndepth_mm = 0.004\n'
                                          'x_mm = 31.0\n'), ["loads[0]", "touches no top node"]),
    ("weight_overhangs_3d_depth", _ultrasonic_3d('z_mm = {hypothesis = "weight_z_mm"}', "z_mm = 70.0"),
     ["loads[0].z_mm", "overhangs", "depth"]),
    # accepted before, and the results silently wrong
    ("triangle_listed_twice", lambda tmp: (_mesh_scene()[0], dict(_my()[1], **_case_files(
        tmp, (rectangle_mm(12, 5)[0], np.vstack([rectangle_mm(12, 5)[1], rectangle_mm(12, 5)[1][7:8, [1, 2, 0]]]))))),
     ["object.mesh_file", "listed more than once"]),
    ("quad_among_triangles", lambda tmp: (_mesh_scene()[0], dict(_my()[1], **_case_files(
        tmp, (rectangle_mm(12, 5)[0], [("triangle", rectangle_mm(12, 5)[1][4:]),
                                       ("quad", np.array([[0, 1, 27, 26]]))])))),
     ["object.mesh_file", "'quad'", "does not model"]),
    ("pressure_on_no_edge", lambda tmp: (_mesh_scene()[0].replace("x_mm = 30.0", "x_mm = 45.0"),
                                         dict(_my()[1], **_case_files(tmp, _l_shape()))),
     ["loads[0]", "puts 0 N on the mesh"]),
    ("point_force_off_the_mesh", lambda tmp: (_mesh_scene(_with_load(
        'name = "poke"\nkind = "point_force"\nx_mm = 45.0\ny_mm = 24.0\nfx_N = 0.0\nfy_N = -1.0\n')[0])[0],
        dict(_my()[1], **_case_files(tmp, _l_shape()))), ["loads[0]", "outside the object's mesh"]),
    ("markers_above_the_object", _my("origin_y_mm = 25.0", "origin_y_mm = 40.0"),
     ["markers", "outside the object", "origin_y_mm"]),
    ("hypothesis_named_E", _append(_my("x_mm = 30.0", 'x_mm = {hypothesis = "E"}'),
                                   '\n[hypotheses.E]\ndefault = 30.0\nunit = "mm"\n'), ["hypotheses.E", "model parameter"]),
    ("hypothesis_named_offset", _append(_my("x_mm = 30.0", 'x_mm = {hypothesis = "offset_mm"}'),
                                        '\n[hypotheses.offset_mm]\ndefault = 30.0\nunit = "mm"\n'),
     ["hypotheses.offset_mm"]),
    ("lift_before_place", _my("history = [[0.0, 1.0]]", "history = [[2.0, 0.0], [3.0, 1.0]]\nlift_s = 1.0"),
     ["loads[0].lift_s", "before it is placed"]),
    ("history_never_acts", _my("history = [[0.0, 1.0]]", "history = [[0.0, 0.0], [3.0, 0.0]]"),
     ["loads[0].history", "never acts"]),
    ("reading_1e300", _my(csv=_csv_rows(lambda f: f[:3] + ["1e300"] + f[4:] if f[:3] == ["1", "1", "0.5"] else f)),
     ["marker file", "typing error"]),
    # accepted although nothing can be compared
    ("no_reading_after_0", _my(csv=_csv_rows(lambda f: f if f[2] == "0" else f[:3] + ["", ""] + f[5:])),
     ["marker file", "every reading after t = 0 is empty"]),
    # tracebacks before
    ("loads_a_number", (lambda t: ("loads = 3\n" + t[0][:t[0].index("[[loads]]")] + t[0][t[0].index("[markers]"):],
                                   t[1]))(_my()), ["loads", "list of [[loads]] tables"]),
    ("hypothesis_named_status", _append(_my("x_mm = 30.0", 'x_mm = {hypothesis = "status"}'),
                                        '\n[hypotheses.status]\ndefault = 30.0\nunit = "mm"\n'), ["hypotheses.status"]),
    ("hypothesis_named_seconds", _append(_my("x_mm = 30.0", 'x_mm = {hypothesis = "seconds"}'),
                                         '\n[hypotheses.seconds]\ndefault = 30.0\nunit = "mm"\n'), ["hypotheses.seconds"]),
    ("hypothesis_named_dot", _append(_my("x_mm = 30.0", 'x_mm = {hypothesis = "."}'),
                                     '\n[hypotheses."."]\ndefault = 30.0\nunit = "mm"\n'), ["hypotheses", "name"]),
    ("hypothesis_name_70000", _append(_my("x_mm = 30.0", 'x_mm = {hypothesis = "' + "h" * 70_000 + '"}'),
                                      '\n[hypotheses.' + "h" * 70_000 + ']\ndefault = 30.0\nunit = "mm"\n'),
     ["hypotheses", "64 characters"]),
    ("marker_number_1e25", _my(csv=_CSV.replace("\n1,1,", "\n1," + "1" + "0" * 25 + ",")), ["marker file", "32-bit"]),
    ("mesh_random_bytes", lambda tmp: (_mesh_scene()[0], dict(_my()[1], **{"m.msh": bytes(
        np.random.default_rng(3).integers(0, 256, 3000, dtype=np.uint8))})),
     ["object.mesh_file", "'m.msh'", "not a readable mesh", "gmsh"]),
    ("mesh_text_msh", lambda tmp: (_mesh_scene()[0], dict(_my()[1], **{"m.msh": "this is not a mesh\n" * 20})),
     ["object.mesh_file", "not a readable mesh", "gmsh"]),
    ("mesh_text_vtk", lambda tmp: (_mesh_scene()[0].replace("m.msh", "m.vtk"),
                                   dict(_my()[1], **{"m.vtk": "# vtk DataFile Version 2.0\nnot one\n"})),
     ["object.mesh_file", "not a readable mesh", "vtk"]),
]


def _materialize(case, tmp_path):
    return case(tmp_path) if callable(case) else case


@pytest.mark.parametrize("case", PHYSICS_CASES, ids=[c[0] for c in PHYSICS_CASES])
def test_scene_defect_is_refused_before_work_by_run_and_scenes(case, tmp_path, capsys):
    name, files_of, words = case
    err_run, err_scenes = run_and_scenes_refuse(tmp_path, *_materialize(files_of, tmp_path), words, capsys)
    # the same message: run wraps it as 'scene: ...' where the file's fields fail, and both name
    # the scene where its physics fails
    assert err_scenes.strip().removeprefix("error: ") in err_run, (err_run, err_scenes)


def test_hypothesis_end_that_breaks_the_scene_is_refused_in_the_sweep_and_warned_in_scenes(tmp_path, capsys):
    """A punch whose width is a hypothesis: at its narrow end it covers one node of the coarse
    mesh. ``scenes`` warns (a sweep may stay inside the range); a sweep reaching it is refused;
    one that stays wide runs its checks without complaint."""
    text = _my(MY_LEVELS, "mesh_levels = [[4, 2], [8, 4], [16, 8]]\n")[0].replace(
        'model = "pressure"', 'model = "punch"').replace("diameter_mm = 30.0", 'diameter_mm = {hypothesis = "w_mm"}')
    text += '\n[hypotheses.w_mm]\ndefault = 30.0\nunit = "mm"\nbounds = [1.0, 40.0]\n'
    spec = _scene_case(tmp_path / "case", text, _my()[1])
    rc, out, err = run_main(["scenes", tmp_path / "case" / "scene.toml"], capsys)
    assert rc == 0, err
    assert "warning:" in err and "w_mm = 1.0" in err and "covers 1 top node" in err
    spec.write_text(spec.read_text() + "w_mm = [1.0, 30.0]\n")
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    rc, _, err = run_main(["run", spec, "--out", out_dir / "r.h5", "--jobs", "1", "--quiet"], capsys)
    assert_refused(rc, err, ["loads[0]", "covers 1 top node"], out_dir)


def test_the_scene_check_takes_milliseconds_per_case():
    """The check of the default sweep builds meshes and constraints, no stiffness: a fraction of
    a second in all (its 4 cases on 2 levels), against seconds for the mesh check it precedes."""
    import time

    from sweep.engine.model import shipped
    from sweep.engine.scene_check import check_levels, check_scene, spec_cases

    scene = shipped("ultrasonic")
    fixed = scene.check({})
    values = {"offset_mm": [-5.0, 5.0], "nu": [0.3, 0.45]}
    cases, levels = spec_cases(scene, fixed, values), check_levels(scene, False)
    check_scene(scene, cases, levels)              # warm (imports)
    t = time.perf_counter()
    check_scene(scene, cases, levels)
    assert len(cases) * len(levels) >= 4
    assert time.perf_counter() - t < 1.0


# -- the silently-wrong cases, with the defect removed, give what they gave -------------------------

def test_a_clean_mesh_file_passes_the_geometry_checks_and_keeps_its_stiffness():
    """The mesh check refuses the repeated triangle; without it the mesh is the rectangle's own
    (same nodes, same triangles), so the stiffness the engine assembles is unchanged."""
    from kernels import check_mesh, rectangle_mesh

    m = rectangle_mesh(0.06, 0.025, 12, 5, "union_jack")
    ok = check_mesh(m.nodes, m.tris)
    assert np.array_equal(ok.tris, m.tris)
    with pytest.raises(ValueError, match="listed more than once"):
        check_mesh(m.nodes, np.vstack([m.tris, m.tris[7:8, [1, 2, 0]]]))
    # a third triangle on an edge two already share (a flap folded over the object)
    a, b = m.tris[0, 1], m.tris[0, 2]
    e = np.sort(np.concatenate([m.tris[:, [0, 1]], m.tris[:, [1, 2]], m.tris[:, [2, 0]]]), axis=1)
    assert ((e == np.sort([a, b])).all(axis=1)).sum() == 2          # an inner edge
    d = m.nodes[b] - m.nodes[a]
    new = m.nodes[[a, b]].mean(axis=0) + 0.3 * np.array([-d[1], d[0]])       # off the edge's side
    e2 = new - m.nodes[a]
    tri = [a, b, m.n_nodes] if d[0] * e2[1] - d[1] * e2[0] > 0 else [b, a, m.n_nodes]
    with pytest.raises(ValueError, match="more than two triangles"):
        check_mesh(np.vstack([m.nodes, new]), np.vstack([m.tris, tri]))


def test_top_edge_off_by_10_micrometres_keeps_the_load_and_the_results(tmp_path):
    """A mesh file whose top-right corner is 0.01 mm high: the top side is found by its boundary
    edges (within SIDE_ANGLE_DEG of +y, within SIDE_BAND of the top), so every top node stays
    on it, the weight's pressure keeps its full force, and the marker displacements equal the
    flat mesh's to within the bump's own effect (with exact coordinates the corner alone was
    'top': no force, every displacement 0 mm)."""
    from kernels import FEProblem, check_mesh, edge_pressure_load, fixed_floor
    from kernels.constraints import ConstraintSchedule
    from kernels.problem import simulate  # noqa: F401  (the static solve below uses the KKT directly)
    from kernels.kkt import KKTFactorization
    import scipy.sparse as sp

    nodes, tris = rectangle_mm(24, 10)
    bumped = nodes.copy()
    corner = np.flatnonzero((nodes[:, 0] == nodes[:, 0].max()) & (nodes[:, 1] == nodes[:, 1].max()))
    bumped[corner, 1] += 0.01
    flat_m, bump_m = (check_mesh(n * 1e-3, tris) for n in (nodes, bumped))
    assert np.array_equal(flat_m.boundary_nodes("top"), bump_m.boundary_nodes("top"))
    assert flat_m.boundary_nodes("top").size == 25
    u = []
    for m in (flat_m, bump_m):
        f = edge_pressure_load(m, 0.06, 0.015, 0.045, 1000.0)
        assert -f[1::2].sum() == pytest.approx(1000.0 * 0.03 * 0.06, rel=1e-12)
        p = FEProblem(m, 0.06, 1000.0, ConstraintSchedule.always(fixed_floor(m)), [])
        K = (p.stiffness(1.5) * 1e4).tocsr()         # mu = 1e4 Pa, lambda = 1.5e4 Pa
        A = p.schedule.phases[0][1].A
        kkt = sp.bmat([[K, A], [A.T, None]], format="csc")
        sol = sp.linalg.spsolve(kkt, np.concatenate([f, np.zeros(A.shape[1])]))
        u.append(sol[:m.n_dofs])
    # the largest displacement changes by far less than the 0.5 mm reading step (the bump is
    # 0.01 mm at one corner, away from the load)
    assert np.abs(u[0]).max() > 1e-4
    assert np.abs(u[1] - u[0]).max() < 1e-3 * np.abs(u[0]).max()


# -- refused although valid: now accepted ----------------------------------------------------------

def test_front_and_back_supports_of_a_box_are_accepted(tmp_path, capsys):
    text, files = _ultrasonic_3d()
    text = text.replace("[[loads]]", '[[supports]]\nregion = "back"\nkind = "pinned"\n\n'
                        '[[supports]]\nregion = "front"\nkind = "pinned"\n\n[[loads]]', 1)
    _scene_case(tmp_path / "case", text, files)
    rc, out, err = run_main(["scenes", tmp_path / "case" / "scene.toml"], capsys)
    assert rc == 0, err
    assert "back pinned" in out and "front pinned" in out
    from sweep.engine.model import SceneModel
    from sweep.scenes import load_scene_file

    s = SceneModel(load_scene_file(tmp_path / "case" / "scene.toml"))
    m = s.mesh(s.check({"nx": 6, "ny": 2, "nz": 6}))
    sched, _ = s.constraints(s.check({}), 0.0, m)
    pinned = [g for g in sched.phases[0][1].groups if g.name.startswith("pinned_")]
    assert {g.name for g in pinned} == {"pinned_back", "pinned_front"}
    for g in pinned:               # every node of the face, all three components
        assert g.A.shape[1] == 3 * 7 * 3


def test_a_byte_order_mark_and_a_linked_scene_are_read(tmp_path, capsys):
    text, files = _my()
    _scene_case(tmp_path / "plain", text, files)
    _scene_case(tmp_path / "bom", text, {"markers.csv": "\ufeff" + files["markers.csv"]})
    link_dir = tmp_path / "elsewhere"
    link_dir.mkdir()
    os.symlink(tmp_path / "plain" / "scene.toml", link_dir / "scene.toml")
    outs = []
    for f in (tmp_path / "plain" / "scene.toml", tmp_path / "bom" / "scene.toml", link_dir / "scene.toml"):
        rc, out, err = run_main(["scenes", f], capsys)
        assert rc == 0, err
        outs.append(out.split("\n", 1)[1])        # the first line names the path
    assert outs[0] == outs[1] == outs[2]


def test_z_readings_of_a_3d_scene_are_said_not_compared(tmp_path, capsys):
    """z readings after t = 0 were dropped without a word: ``scenes`` and the sweep's stored
    warnings now say that only x and y are compared."""
    text, files = _ultrasonic_3d()
    csv = files["data/ultrasonic_markers.csv"]
    head = next(ln for ln in csv.splitlines() if ln.startswith("trial"))
    assert "z_mm" not in head
    lines = []
    for ln in csv.splitlines():
        if ln.startswith("#") or not ln:
            lines.append(ln)
        elif ln.startswith("trial"):
            lines.append(ln + ",z_mm")
        else:
            t = float(ln.split(",")[2])
            lines.append(ln + ("," if t == 0 else ",0.5"))
    files["data/ultrasonic_markers.csv"] = "\n".join(lines) + "\n"
    _scene_case(tmp_path / "case", text, files)
    rc, out, err = run_main(["scenes", tmp_path / "case" / "scene.toml"], capsys)
    assert rc == 0, err
    assert "z_mm readings after t = 0; they are not compared" in out
    from sweep.scenes import load_scene_file

    notes = load_scene_file(tmp_path / "case" / "scene.toml").markers.notes
    assert len(notes) == 1 and "not compared" in notes[0]


def test_reserved_names_cover_the_result_files_datasets_and_the_models_parameters(tmp_path):
    """RESERVED_NAMES (what a hypothesis may not be called) holds every model parameter and every
    per-point dataset a result file writes beside the grid's axes."""
    import h5py

    from sweep.engine.spec import MATERIAL_PARAMS
    from sweep.scenes.format import RESERVED_NAMES

    assert {p for ps in MATERIAL_PARAMS.values() for p in ps} | {"offset_mm"} <= RESERVED_NAMES
    # a tiny result file: its /points datasets that are not grid axes
    spec = _scene_case(tmp_path / "case", *_my())
    spec.write_text(spec.read_text().replace("refine = false", "refine = false\ntime_error_mm = false\n"
                                             "[hypotheses]\nnx = 12\nny = 5"))
    import run_sweep

    assert run_sweep.main(["run", str(spec), "--out", str(tmp_path / "r.h5"), "--jobs", "1", "--silent"]) == 0
    with h5py.File(tmp_path / "r.h5") as f:
        written = set(f["points"])
    assert written - {"E", "nu"} <= RESERVED_NAMES, written - RESERVED_NAMES


# -- 3D: a tetrahedral mesh file with a loose part, or cells the engine does not model -------------

def _tet_case(tmp_path, nodes_mm, cells):
    """A tet_mesh scene (test_scene_3d's synthetic block) on the mesh file 'm.vtu' of ``cells``."""
    import meshio

    from test_scene_3d import SCENE, synthetic_markers

    folder = tmp_path / "case"
    folder.mkdir()
    meshio.write(folder / "m.vtu", meshio.Mesh(np.asarray(nodes_mm, float), cells))
    text = SCENE.replace('shape = "box"\nwidth_mm = 60.0\nheight_mm = 24.0\ndepth_mm = 48.0',
                         'shape = "tet_mesh"\nmesh_file = "m.vtu"').replace("nx = 10\nny = 4\nnz = 8\n", "")
    assert "tet_mesh" in text
    (folder / "scene.toml").write_text(text)
    (folder / "markers.csv").write_text(synthetic_markers())
    (folder / "spec.toml").write_text('scene = "scene.toml"\nmodel = "elastic"\nform = "quasi_static"\n'
                                      'refine = false\n[grid]\nE = 1e4\nnu = 0.3\n')
    return folder


def test_a_loose_part_of_a_tet_mesh_is_refused_by_run_and_scenes(tmp_path, capsys):
    from kernels import box_mesh

    from test_scene_3d import D, H, W

    block = box_mesh(W, H, D, 4, 2, 4)
    loose = box_mesh(6.0, 6.0, 6.0, 1, 1, 1)           # a cube floating beside the block
    nodes = np.vstack([block.nodes, loose.nodes + [W + 4.0, 8.0, 10.0]])
    tets = np.vstack([block.tets, loose.tets + len(block.nodes)])
    folder = _tet_case(tmp_path, nodes, [("tetra", tets)])
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    words = ["object.mesh_file", "2 disconnected parts", "part 2 of 2", "support each"]
    rc, _, err = run_main(["run", folder / "spec.toml", "--out", out_dir / "r.h5", "--jobs", "1", "--quiet"], capsys)
    assert_refused(rc, err, words, out_dir)
    rc, _, err2 = run_main(["scenes", folder / "scene.toml"], capsys)
    assert_refused(rc, err2, words, out_dir)
    assert err2.strip().removeprefix("error: ") in err
    # the block alone: accepted by the same check
    (tmp_path / "case").rename(tmp_path / "bad")
    folder = _tet_case(tmp_path, block.nodes, [("tetra", block.tets)])
    rc, _, err = run_main(["scenes", folder / "scene.toml"], capsys)
    assert rc == 0, err


def test_hexahedra_in_a_tet_mesh_are_refused_by_name(tmp_path, capsys):
    from kernels import box_mesh

    from test_scene_3d import D, H, W

    block = box_mesh(W, H, D, 2, 2, 2)
    hexa = np.array([[0, 1, 4, 3, 9, 10, 13, 12]])          # any 8 nodes: refused before geometry
    folder = _tet_case(tmp_path, block.nodes, [("tetra", block.tets), ("hexahedron", hexa)])
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    rc, _, err = run_main(["scenes", folder / "scene.toml"], capsys)
    assert_refused(rc, err, ["object.mesh_file", "'hexahedron'", "not modelled"], out_dir)


def test_a_compared_trial_without_readings_is_refused_by_the_sweep(tmp_path, capsys):
    """Trial 2's markers 1-3 have no reading after t = 0 (4-6 have): the scene is valid, but a
    sweep comparing only markers 1-3 would fit trial 2 to nothing and drop it (and the joint
    fit) without a word; it is refused naming the trial."""
    csv = _csv_rows(lambda f: f[:3] + ["", ""] + f[5:] if f[0] == "2" and f[1] in "123" and f[2] != "0" else f)
    spec = _scene_case(tmp_path / "case", _my()[0], {"markers.csv": csv})
    rc, _, err = run_main(["scenes", tmp_path / "case" / "scene.toml"], capsys)
    assert rc == 0, err
    spec.write_text(spec.read_text().replace("refine = false", "refine = false\nmarkers = [1, 2, 3]"))
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    rc, _, err = run_main(["run", spec, "--out", out_dir / "r.h5", "--jobs", "1", "--quiet"], capsys)
    assert_refused(rc, err, ["trials", "trial 2 has no reading", "[1, 2, 3]"], out_dir)


def test_a_trial_without_readings_is_refused_where_it_is_compared_only(tmp_path, capsys):
    """Every later reading of trial 2 empty: ``scenes`` warns, a sweep of every trial (the
    default) is refused naming the trial (it and the joint fit vanished without a word), and a
    sweep of trial 1 alone is not refused for it."""
    csv = _csv_rows(lambda f: f if f[2] == "0" or f[0] == "1" else f[:3] + ["", ""] + f[5:])
    spec = _scene_case(tmp_path / "case", _my()[0], {"markers.csv": csv})
    rc, _, err = run_main(["scenes", tmp_path / "case" / "scene.toml"], capsys)
    assert rc == 0, err
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    rc, out, _ = run_main(["scenes", tmp_path / "case" / "scene.toml"], capsys)
    assert "WARNING: trial 2 has no reading after t = 0" in out
    rc, _, err = run_main(["run", spec, "--out", out_dir / "r.h5", "--jobs", "1", "--quiet"], capsys)
    assert_refused(rc, err, ["trials", "trial 2 has no reading"], out_dir)
    from sweep.engine.spec import load_spec_file

    spec.write_text(spec.read_text().replace("refine = false", "refine = false\ntrials = [1]\n"
                                             "time_error_mm = false\n[hypotheses]\nnx = 12\nny = 5"))
    assert load_spec_file(spec)["trials"] == [1]


def test_mesh_cells_swept_in_the_grid_are_the_meshes_checked(tmp_path, capsys):
    """A 3 mm punch: the grid's own meshes are checked (48 and 96 cells across 60 mm hold it),
    not the scene's default (24 cells, 2.5 mm apart: one node); a grid that reaches 4 cells is
    refused on that mesh."""
    text = _my()[0].replace('model = "pressure"', 'model = "punch"').replace("diameter_mm = 30.0", "diameter_mm = 3.0")
    spec = _scene_case(tmp_path / "case", text, _my()[1])
    base = spec.read_text().replace("refine = false", "refine = false\ntime_error_mm = false")
    from sweep.engine.model import SceneModel
    from sweep.engine.scene_check import check_levels, check_scene, spec_cases
    from sweep.scenes import load_scene_file

    scene = SceneModel(load_scene_file(tmp_path / "case" / "scene.toml"))
    values = {"nx": [48.0, 96.0], "ny": [20.0], "offset_mm": [0.0]}
    cases = spec_cases(scene, scene.check({}), values)
    assert sorted({c[0]["nx"] for c in cases}) == [48.0, 96.0]
    check_scene(scene, cases, check_levels(scene, mesh_given=True))          # no complaint
    spec.write_text(base + "nx = [4, 48]\nny = 2\n")
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    rc, _, err = run_main(["run", spec, "--out", out_dir / "r.h5", "--jobs", "1", "--quiet"], capsys)
    assert_refused(rc, err, ["loads[0]", "covers 1 top node", "on the 4 x 2 mesh"], out_dir)


def test_a_3d_disc_partly_off_the_top_is_refused(tmp_path, capsys):
    """An L-shaped tet mesh whose top (y = 24 mm) spans x = 0-30 mm, the 20 mm weight at x = 36:
    inside the bounding box, but most of its disc hangs beside the top. Its forces used to be
    scaled to the whole weight on the covered sliver; now refused, naming the load."""
    from kernels import box_mesh, check_tet_mesh

    from test_scene_3d import D, H, W, SCENE, synthetic_markers

    block = box_mesh(W, H, D, 4, 2, 4)
    c = block.nodes[block.tets].mean(axis=1)
    tets = block.tets[~((c[:, 0] > W / 2) & (c[:, 1] > H / 2))]
    used = np.unique(tets)
    renum = np.full(len(block.nodes), -1)
    renum[used] = np.arange(used.size)
    m = check_tet_mesh(block.nodes[used], renum[tets])
    folder = _tet_case(tmp_path, m.nodes, [("tetra", m.tets)])
    scene = folder / "scene.toml"
    scene.write_text(scene.read_text().replace("x_mm = 30.0", "x_mm = 36.0"))
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    rc, _, err = run_main(["scenes", scene], capsys)
    assert_refused(rc, err, ["loads[0]", "covers", "of its area on the mesh's flat top", "(36, 24) mm"], out_dir)
    scene.write_text(scene.read_text().replace("x_mm = 36.0", "x_mm = 15.0"))      # on the top: accepted
    rc, _, err = run_main(["scenes", scene], capsys)
    assert rc == 0, err


def test_a_hyphen_in_a_hypothesis_name_is_still_valid(tmp_path, capsys):
    text, files = _append(_my("x_mm = 30.0", 'x_mm = {hypothesis = "weight-x"}'),
                          '\n[hypotheses.weight-x]\ndefault = 30.0\nunit = "mm"\n')
    _scene_case(tmp_path / "case", text, files)
    rc, out, err = run_main(["scenes", tmp_path / "case" / "scene.toml"], capsys)
    assert rc == 0, err
    assert "weight-x = 30.0" in out
