"""The scene file's declared schema (sweep/scenes/schema.py): its reference page, its refusals,
its defaults, and that parse_scene reads the shipped scenes as it did before the schema."""
from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from pathlib import Path

import numpy as np
import pytest
from pydantic_core import PydanticUndefined

from sweep.scenes import SceneError, load_scene_file, parse_scene
from sweep.scenes import schema as S
from sweep.scenes.format import Ref

ROOT = Path(__file__).resolve().parents[1]
MY = ROOT / "tests" / "data" / "my_experiment"
FILES = {"markers.csv": (MY / "markers.csv").read_text()}
PAGE = ROOT / "docs" / "scene_reference.md"

#: the smallest scene of the worked example's block: every optional key left out
MINIMAL = '''[scene]
name = "minimal"
[object]
width_mm = 60.0
height_mm = 25.0
thickness_mm = 60.0
mass_g = 150.0
[[supports]]
region = "bottom"
kind = "sliding"
[[loads]]
{load}
[markers]
file = "markers.csv"
reading_step_mm = 0.5
'''
#: one valid load of each kind on that block, with its required keys only
LOADS = {"weight": 'kind = "weight"\nmass_g = 300.0\ndiameter_mm = 30.0',
         "cylinder": 'kind = "cylinder"\ndiameter_mm = 10.0\ndepth_mm = 1.0',
         "point_force": 'kind = "point_force"\nx_mm = 30.0\ny_mm = 25.0',
         "pressure": 'kind = "pressure"\nfrom_x_mm = 20.0\nto_x_mm = 40.0\npressure_Pa = 100.0'}


def _parse(load_kind="weight", extra=""):
    return parse_scene(MINIMAL.format(load=LOADS[load_kind] + extra), files=FILES)


def _refusal(text) -> str:
    with pytest.raises(SceneError) as exc:
        parse_scene(text, files=FILES)
    msg = str(exc.value)
    assert "\n" not in msg and len(msg) < 2000, msg
    return msg


# -- the reference page ----------------------------------------------------------------------

def test_scene_reference_is_current():
    """docs/scene_reference.md is what the schema generates (regenerate with the command it names)."""
    assert PAGE.read_text() == S.reference_markdown(), \
        "docs/scene_reference.md is stale: python -m sweep.scenes docs/scene_reference.md"


def _schema_models(model, seen=None) -> set:
    seen = set() if seen is None else seen
    for info in model.model_fields.values():
        for m in S._models_in(info.annotation):
            if m not in seen:
                seen.add(m)
                _schema_models(m, seen)
    return seen


def test_scene_reference_lists_every_accepted_key():
    """Every table of the schema has its section, and each section a row for every key it takes."""
    documented = {m for _, models in S.SECTIONS for m, _ in models}
    assert _schema_models(S.SceneFile) <= documented
    text = PAGE.read_text()
    for title, keys in S.every_key().items():
        start = text.index(title)
        section = text[start:text.find("\n#", start + len(title) + 2)]
        rows = set(re.findall(r"^\| `([^`]+)` \|", section, re.M))
        assert rows == keys, (title, rows ^ keys)
    # the sections themselves: every top-level table of a scene file
    for table in ("[scene]", "[object]", "[[supports]]", "[[loads]]", "[markers]", "[hypotheses.NAME]",
                  "[published]"):
        assert f"## `{table}`" in text
    for kind in S.LOAD_KINDS + S.SHAPES:
        assert f'= "{kind}"`' in text


# -- refusals ----------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", S.LOAD_KINDS)
def test_each_load_kind_parses_alone(kind):
    sd = _parse(kind)
    assert sd.loads[0]["kind"] == kind


FOREIGN = [(kind, key) for kind, cls in S._LOADS.items() for other in S._LOADS.values() if other is not cls
           for key in other.model_fields if key not in cls.model_fields]


@pytest.mark.parametrize("kind,key", sorted(set(FOREIGN)), ids=[f"{k}-{x}" for k, x in sorted(set(FOREIGN))])
def test_a_load_refuses_a_key_of_another_kind_naming_the_field(kind, key):
    msg = _refusal(MINIMAL.format(load=LOADS[kind] + f"\n{key} = 1.0"))
    assert msg.startswith(f"loads[0].{key}: not for kind = {kind!r}"), msg


@pytest.mark.parametrize("shape,key,words", [
    ("box", "thickness_mm", "not for shape = 'box'"),
    ("rectangle", "nz", "only for shape = 'box'"),
    ("rectangle", "mesh_file", "a rectangle has no mesh file"),
])
def test_an_object_refuses_a_key_of_another_shape_naming_the_field(shape, key, words):
    text = MINIMAL.format(load=LOADS["weight"]).replace(
        "width_mm = 60.0", f'shape = "{shape}"\nwidth_mm = 60.0' + ("\ndepth_mm = 60.0" if shape == "box" else ""))
    if shape == "box":
        text = text.replace("thickness_mm = 60.0\n", "")
    value = '"m.msh"' if key == "mesh_file" else "1"
    msg = _refusal(text.replace("mass_g = 150.0", f"mass_g = 150.0\n{key} = {value}"))
    assert msg.startswith(f"object.{key}: {words}"), msg


@pytest.mark.parametrize("old,new,message", [
    ("mass_g = 300.0", "mass_g = true", "loads[0].mass_g: must be a finite number in (0, inf]"),
    ("mass_g = 300.0", "mass_g = 0", "loads[0].mass_g: 0 outside the allowed range (0, inf]"),
    ("width_mm = 60.0", "width_mm = 0", "object.width_mm: 0 outside the allowed range (0, 100000]"),
    ("width_mm = 60.0", 'width_mm = "60"', "object.width_mm: must be a finite number in (0, 100000], got '60'"),
    ('kind = "weight"', 'kind = "laser"', "loads[0].kind: must be one of ['weight', 'cylinder', 'point_force', "
                                          "'pressure'], got 'laser'"),
    ('kind = "sliding"', 'kind = "glued"', "supports[0].kind: must be one of ['fixed', 'sliding', 'pinned'"),
    ("mass_g = 150.0", 'mass_g = 150.0\ncolour = "white"', "object: unknown keys ['colour']; allowed"),
    ("mass_g = 150.0", "mass_g = 150.0\nnx = 24.5", "object.nx: must be a whole number of cells in [1, 1000]"),
    ("mass_g = 150.0", "", "object: give mass_g (the object's total mass) or density_kg_m3, exactly one"),
    ("reading_step_mm = 0.5", "", "markers: missing reading_step_mm"),
    ("diameter_mm = 30.0", "diameter_mm = 70.0", "loads[0].diameter_mm: 70 outside the allowed range (0, 60]"),
    ("mass_g = 300.0", 'mass_g = {hypothesis = "plane", add = true}', "loads[0].mass_g.add: must be a finite number"),
    ("mass_g = 300.0", 'mass_g = {hypothesis = "nope"}', "loads[0].mass_g: unknown hypothesis 'nope'"),
    ('region = "bottom"', 'region = "front"', "supports[0].region: a side is one of ['bottom', 'top', 'left', "
                                              "'right'], got 'front'"),
])
def test_a_field_outside_its_declaration_is_one_line_naming_it(old, new, message):
    text = MINIMAL.format(load=LOADS["weight"])
    assert text.count(old) == 1
    msg = _refusal(text.replace(old, new))
    assert msg.startswith(message), msg


# -- defaults ----------------------------------------------------------------------------------

def _scene_value(v):
    """A schema default as parse_scene stores it (references as Refs, histories as tuples)."""
    if isinstance(v, S.HypRef):
        return Ref((v.hypothesis,), v.scale, v.add)
    if isinstance(v, list):
        return tuple(tuple(r) for r in v)
    return v


def _literal_defaults(model) -> dict:
    return {k: f.default for k, f in model.model_fields.items()
            if f.default is not PydanticUndefined and f.default is not None}


@pytest.mark.parametrize("kind", S.LOAD_KINDS)
def test_load_defaults_are_the_schemas(kind):
    """A key left out gets the schema's default, and only the schema states it."""
    load = _parse(kind).loads[0]
    defaults = _literal_defaults(S._LOADS[kind])
    assert defaults, kind
    for key, d in defaults.items():
        if key in ("fixed_end", "pivot_beyond_mm"):
            assert key not in load            # 3D only: a 2D cylinder does not carry them
            continue
        assert load[key] == _scene_value(d), (key, load[key], d)
    assert load["name"] == f"{kind}0"
    assert "lift_s" not in load
    if kind in ("weight", "cylinder"):
        assert load["x_mm"] == 30.0           # width_mm / 2


def test_object_marker_and_scene_defaults_are_the_schemas():
    sd = _parse()
    for key, d in _literal_defaults(S.RectangleObject).items():
        assert sd.obj[key] == _scene_value(d), key
    m, d = sd.markers, _literal_defaults(S.MarkersSection)
    assert m.origin == (d["origin_x_mm"], d["origin_y_mm"])
    assert m.axes == (S.AXES[d["x_axis"]], S.AXES[d["y_axis"]])
    assert m.resolution_mm == m.reading_step_mm == 0.5 and m.frame_times is None
    assert sd.title == "minimal" and sd.doc == S.SceneSection.model_fields["doc"].default
    assert sd.published is None and len(sd.obj["mesh_levels"]) == 5


def test_box_defaults_are_the_schemas():
    text = MINIMAL.format(load=LOADS["cylinder"]).replace("thickness_mm = 60.0", 'shape = "box"\ndepth_mm = 60.0')
    sd = parse_scene(text, files=FILES)
    for key, d in _literal_defaults(S.BoxObject).items():
        assert sd.obj[key] == _scene_value(d), key
    load = sd.loads[0]
    assert (load["fixed_end"], load["pivot_beyond_mm"]) == (S.CylinderLoad.model_fields["fixed_end"].default,
                                                           S.CylinderLoad.model_fields["pivot_beyond_mm"].default)
    assert sd.markers.origin == (0.0, 0.0, 0.0)


# -- the shipped scenes read as before -----------------------------------------------------------

def _canon(x):
    if isinstance(x, np.ndarray):
        return ["nd", str(x.dtype), list(x.shape), x.tobytes().hex()]
    if dataclasses.is_dataclass(x):
        return [type(x).__name__] + [[f.name, _canon(getattr(x, f.name))] for f in dataclasses.fields(x)
                                     if f.name not in ("source", "path")
                                     and not (f.name in ADDED_SINCE and getattr(x, f.name) == ADDED_SINCE[f.name])]
    if isinstance(x, dict):
        return ["dict"] + [[repr(k), _canon(v)] for k, v in x.items()
                           if not (k in ADDED_KEYS and v == ADDED_KEYS[k])]
    if isinstance(x, (list, tuple)):
        return [type(x).__name__] + [_canon(v) for v in x]
    return [type(x).__name__, repr(x)]


#: SceneDef fields added after the digests below were recorded, and the value a scene without them
#: holds (left out of the digest at that value: the old fields must still parse as they did)
ADDED_SINCE = {"trial_hypotheses": {}, "forces": None}
#: keys of the parsed dicts (the object's) added since, and the value a scene without them holds
ADDED_KEYS = {"gravity": False, "rested_s": None}

#: sha256 of every field of each file's SceneDef (types, reprs, array bytes; not its source text),
#: recorded with the hand-written parser (commit 7018bef) before the schema replaced its checks
BEFORE_SCHEMA = {
    "sweep/scenes/mr_bar.toml": "f1609f6a5bef8dfb93b762b05d4dc9566ebac831b0713f8b0818cb171c0719c2",
    "sweep/scenes/mr_bar_3d.toml": "2e8a46e04f8ba171aebf5fd0dec22702567d0b1132379b9651cc7d87971adacc",
    "sweep/scenes/ultrasonic.toml": "0ca7c81ca1c0ecab673f2e2d8630429f74be0e8fdd61f1cfbadc5bb560a7793d",
    "sweep/scenes/ultrasonic_3d.toml": "b5893836ad85d643750d4124641c5cfa0826eb4cfa8d49ae9545f1f7694d5bca",
    "tests/data/my_experiment/my_experiment.toml": "76ab33b31a6c0a4f14c1ccc02a8123293947113313068afe37c82ad777431122",
}


@pytest.mark.parametrize("name", sorted(BEFORE_SCHEMA))
def test_shipped_and_test_scenes_parse_as_before_the_schema(name):
    sd = load_scene_file(ROOT / name)
    digest = hashlib.sha256(json.dumps(_canon(sd)).encode()).hexdigest()
    assert digest == BEFORE_SCHEMA[name], (
        f"{name} parses to a different SceneDef than the hand-written parser gave; if the scene file "
        "itself changed on purpose, record its new digest here")
