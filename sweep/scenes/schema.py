"""The scene file's fields, declared once: type, default, allowed range, unit and meaning.

:func:`check_scene_fields` validates a parsed scene file (a dict from ``tomllib``) against these
declarations (pydantic v2, strict: ``true`` is no number, ``24.5`` no cell count, ``"1"`` no
number; unknown keys refused) and words the first failure as the scene reader always has:
one line naming the field (``loads[0].mass_g: must be ..., got ...``). The object is a tagged
union on ``shape``, a load on ``kind`` (``weight``, ``cylinder``, ``point_force``, ``pressure``),
a support on ``kind`` (floors, pins, or a hypothesis choosing one); a field that a hypothesis may
give is a tagged union of its value and a reference ``{hypothesis = "name", scale = .., add = ..}``.

What needs more than one field or the files a scene names (a load on the object, markers in it,
the hypotheses' bounds, frame counts, mesh sizes) is checked in
:func:`sweep.scenes.format.parse_scene`, which reads the validated sections.
:func:`reference_markdown` writes ``docs/scene_reference.md`` from the same declarations
(``python -m sweep.scenes docs/scene_reference.md``; ``tests/test_scene_schema.py``
checks it is current).
"""
from __future__ import annotations

import math
from typing import Annotated, ClassVar, Literal, Optional, Union, get_args

from pydantic import (BaseModel, ConfigDict, Discriminator, Field, Tag, ValidationError, field_validator,
                      model_validator)
from pydantic_core import PydanticUndefined

#: an object's sizes (mm) and mass (g) at most: larger ones are typing errors, not agar
MAX_SIZE_MM = 1e5
MAX_MASS_G = 1e9
MAX_DENSITY = 1e5
#: mesh cells along one axis at most, 2D and 3D (a box's mesh is also counted: MAX_NODES in format.py)
MAX_CELLS = {2: 1000, 3: 400}
AXES = {"+x": (1.0, 0.0), "-x": (-1.0, 0.0), "+y": (0.0, 1.0), "-y": (0.0, -1.0)}
SHAPES = ("rectangle", "mesh", "box", "tet_mesh")
TRI_PATTERNS = ("union_jack", "right")
TET_PATTERNS = ("mirrored", "kuhn")
PLANES = ("strain", "stress")
FLOOR_KINDS = ("fixed", "sliding")
PIN_KINDS = ("pinned", "sliding_x", "sliding_y")
SUPPORT_KINDS = FLOOR_KINDS + PIN_KINDS
LOAD_KINDS = ("weight", "cylinder", "point_force", "pressure")
LOAD_KINDS_3D = ("weight", "cylinder")
WEIGHT_MODELS = ("pressure", "punch", "node")
FOOTPRINTS = ("disc", "strip")
SLICES = ("contact_pressure", "depth_average")
FIXED_ENDS = ("none", "front", "back")
SIDES = ("bottom", "top", "left", "right")
SIDES_3D = SIDES + ("front", "back")      # a 3D object's faces at z = 0 and z = depth_mm


class SchemaError(ValueError):
    """A scene field outside its declaration; the message is the reader's one line."""


class _Allowed:
    """What a field's type allows, in words, and its numeric range (metadata of the annotation)."""

    def __init__(self, must, lo=-math.inf, hi=math.inf, open_lo=False, number=False, options=()):
        self.must, self.lo, self.hi, self.open_lo, self.number = must, lo, hi, open_lo, number
        self.options = options

    def range_text(self) -> str:
        return f"{'(' if self.open_lo else '['}{self.lo:g}, {self.hi:g}]"


class _Strict(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid", frozen=True)
    #: why a key of another variant (shape, kind) is refused here ({key: reason}, "*": any other)
    elsewhere: ClassVar[dict] = {}


def F(default, unit: str = "", meaning: str = "", must: str = "", default_text: str = ""):
    """A declared field: its default, unit, one line of meaning; ``must`` overrides the type's
    words ("FIELD must be MUST, got VALUE"); ``default_text`` says a default computed elsewhere."""
    return Field(default, description=meaning,
                 json_schema_extra={"unit": unit, "must": must, "default_text": default_text})


Finite = Annotated[float, Field(allow_inf_nan=False)]


class HypRef(_Strict):
    """``{hypothesis = "name" or ["a", "b"], scale = s, add = a}``: ``scale * sum(values) + add``."""

    hypothesis: Union[str, list[str]] = F(..., "", "the hypothesis (or hypotheses, summed) giving the value",
                                          must="a name or a list of names")
    scale: Finite = F(1.0, "", "multiplies the (summed) value", must="a finite number")
    add: Finite = F(0.0, "the field's", "added after scaling", must="a finite number")

    @field_validator("hypothesis")
    @classmethod
    def _names(cls, v):
        if isinstance(v, list) and not v:
            raise ValueError("must be a name or a list of names, got []")
        return v


def _value_or_ref(v):
    return "@ref" if isinstance(v, dict) and "hypothesis" in v else "@value"


def _or_ref(value):
    """``value`` or a hypothesis reference, told apart before either is tried (so that a failure
    has one path: ``x_mm`` or ``x_mm.add``, not one per member of the union)."""
    return Annotated[Union[Annotated[value, Tag("@value")], Annotated[HypRef, Tag("@ref")]],
                     Discriminator(_value_or_ref)]


REF_WORDS = 'or {hypothesis = "name", scale = s, add = a}'


def Num(lo=-math.inf, hi=math.inf, open_lo=False, ref=True, upto=""):
    """A finite number in its range (``open_lo``: lo itself excluded), or a hypothesis reference.
    ``upto`` names the object's size that bounds it ("width_mm"): then parse_scene checks the
    range, with the size it reads (the message says the whole range)."""
    value = Finite if upto or lo == -math.inf else Annotated[
        float, Field(gt=lo if open_lo else None, ge=None if open_lo else lo, le=None if hi == math.inf else hi,
                     allow_inf_nan=False)]
    words = "a finite number" + (f" in {'(' if open_lo else '['}{lo:g}, {upto}]" if upto else "" if (
        lo, hi) == (-math.inf, math.inf) else f" in {_Allowed('', lo, hi, open_lo).range_text()}")
    return Annotated[_or_ref(value) if ref else value,
                     _Allowed(words + (f" {REF_WORDS}" if ref else ""), lo, hi, open_lo, number=True)]


def Cells(hi):
    """Mesh cells along one axis: a whole number in [1, hi], or a hypothesis reference."""
    return Annotated[_or_ref(Annotated[int, Field(ge=1, le=hi)]),
                     _Allowed(f"a whole number of cells in [1, {hi}] {REF_WORDS}")]


def Choice(*options, ref=True):
    """One of ``options``, or a hypothesis reference (a categorical hypothesis among them)."""
    words = f"one of {list(options)}" + (f" {REF_WORDS}" if ref else "")
    return Annotated[_or_ref(Literal[options]) if ref else Literal[options], _Allowed(words, options=options)]


Text = Annotated[str, _Allowed("text")]
Path_ = Annotated[str, _Allowed("a path (text, relative to the scene file)")]
#: a time history: [t_s, factor] pairs, each a number or a hypothesis reference
History = Annotated[list[Annotated[list[_or_ref(Finite)], Field(min_length=2, max_length=2)]], Field(min_length=1),
                    _Allowed("a list of [t_s, factor] pairs, e.g. [[0, 0], [1, 1]] (ramp over 1 s, then hold); "
                             "a repeated time is a jump; t_s >= 0")]
Levels = Annotated[list[list[Annotated[int, Field(ge=1)]]], _Allowed("")]   # words per shape (below)


def _levels(v, n, names):
    if len(v) < 3 or any(len(r) != n for r in v):
        raise ValueError(f"must be a list of at least 3 {names} levels, each twice as fine as the one before")
    for a, b in zip(v, v[1:]):
        if any(bb != 2 * aa for aa, bb in zip(a, b)):
            raise ValueError(f"each level must halve the previous one's cells ({a} -> {b})")
    return v


# -- [scene] -------------------------------------------------------------------------------

class SceneSection(_Strict):
    """``[scene]``: the experiment's name and words."""

    name: Annotated[str, Field(pattern=r"^[\w-]{1,64}$"),
                    _Allowed("letters, digits, '_' or '-', at most 64 characters")] = F(
        ..., "", "the scene's name (a spec's `scene`, result files)")
    title: Text = F(None, "", "one line shown by `scenes` and in figures", default_text="the name")
    doc: Text = F("", "", "what the scene models, its sources and choices")


# -- [object] ------------------------------------------------------------------------------

_SIZE = Num(0.0, MAX_SIZE_MM, open_lo=True, ref=False)


class _Object(_Strict):
    mass_g: Optional[Num(0.0, MAX_MASS_G, open_lo=True, ref=False)] = F(
        None, "g", "the object's total mass (give it or density_kg_m3)")
    density_kg_m3: Optional[Num(0.0, MAX_DENSITY, open_lo=True, ref=False)] = F(
        None, "kg/m^3", "the object's density (give it or mass_g)")
    gravity: Annotated[bool, _Allowed("true or false")] = F(
        False, "", "apply the object's own weight (its density x 9.81 m/s^2 along -y) from before frame 0: frame "
        "0 is then its rest state under it, and only what the weight does after frame 0 moves a marker (false: "
        "its mass sets inertia only)")
    rested_s: Optional[Num(0.0, open_lo=True, ref=False)] = F(
        None, "s", "with gravity = true: how long the object rested under its own weight before frame 0",
        default_text="long enough for every retarded strain to settle (a flowing material then creeps at its "
        "steady rate)")

    @model_validator(mode="after")
    def _one_mass(self):
        if (self.mass_g is None) == (self.density_kg_m3 is None):
            raise ValueError("give mass_g (the object's total mass) or density_kg_m3, exactly one")
        return self


_NOT_3D = "only for shape = 'box' (a 3D object); a 2D object has thickness_mm"


class RectangleObject(_Object):
    """``shape = "rectangle"`` (the default): a 2D slice, meshed by the engine."""

    shape: Literal["rectangle"] = F("rectangle", "", "a rectangle (2D)")
    width_mm: _SIZE = F(..., "mm", "size along x")
    height_mm: _SIZE = F(..., "mm", "size along y (vertical; the bottom is y = 0)")
    thickness_mm: _SIZE = F(..., "mm", "the out-of-plane thickness of a 2D object (the slice's depth)")
    plane: Choice(*PLANES) = F(HypRef(hypothesis="plane"), "", "plane strain (a slice of a deep object) or "
                               "plane stress (a thin plate)")
    nx: Cells(MAX_CELLS[2]) = F(HypRef(hypothesis="nx"), "", "mesh cells along x (the engine chooses among mesh_levels)")
    ny: Cells(MAX_CELLS[2]) = F(HypRef(hypothesis="ny"), "", "mesh cells along y")
    pattern: Choice(*TRI_PATTERNS) = F(HypRef(hypothesis="pattern"), "",
                                       "triangulation (union_jack: crossed diagonals, locks least)")
    mesh_levels: Optional[Levels] = F(None, "", "the meshes the engine chooses from, [nx, ny] each, each "
                                      "level twice as fine", must="a list of at least 3 [nx, ny] levels, each "
                                      "twice as fine as the one before", default_text="5 levels from about "
                                      "height_mm / 4 per cell")
    elsewhere: ClassVar[dict] = {"mesh_file": "a rectangle has no mesh file (shape = 'mesh' reads one)",
                                 "depth_mm": _NOT_3D, "nz": _NOT_3D}

    @field_validator("mesh_levels")
    @classmethod
    def _lv(cls, v):
        return v if v is None else _levels(v, 2, "[nx, ny]")


class MeshObject(_Object):
    """``shape = "mesh"`` (the default where mesh_file is given): a triangle mesh file (2D)."""

    shape: Literal["mesh"] = F("mesh", "", "a triangle mesh file read with meshio (2D)")
    mesh_file: Path_ = F(..., "", "the mesh (gmsh .msh, VTK, ...; coordinates in mm, lower-left corner at "
                         "the origin), relative to the scene file")
    thickness_mm: _SIZE = F(..., "mm", "the out-of-plane thickness of a 2D object")
    plane: Choice(*PLANES) = F(HypRef(hypothesis="plane"), "", "plane strain or plane stress")
    elsewhere: ClassVar[dict] = {"depth_mm": _NOT_3D, "nz": _NOT_3D,
                                 "*": "not for shape = 'mesh' (the mesh file sets the geometry)"}


class BoxObject(_Object):
    """``shape = "box"``: a 3D block of linear tetrahedra, meshed by the engine."""

    shape: Literal["box"] = F(..., "", "a box (3D)")
    width_mm: _SIZE = F(..., "mm", "size along x")
    height_mm: _SIZE = F(..., "mm", "size along y (vertical)")
    depth_mm: _SIZE = F(..., "mm", "size along z")
    nx: Cells(MAX_CELLS[3]) = F(HypRef(hypothesis="nx"), "", "mesh cells along x, each cut into 6 tetrahedra")
    ny: Cells(MAX_CELLS[3]) = F(HypRef(hypothesis="ny"), "", "mesh cells along y")
    nz: Cells(MAX_CELLS[3]) = F(HypRef(hypothesis="nz"), "", "mesh cells along z")
    pattern: Choice(*TET_PATTERNS) = F(HypRef(hypothesis="pattern"), "", "tetrahedra of each cell (mirrored: "
                                       "Kuhn's six reflected cell by cell, mirror-symmetric; or kuhn)")
    mesh_levels: Optional[Levels] = F(None, "", "the meshes the engine chooses from, [nx, ny, nz] each",
                                      must="a list of at least 3 [nx, ny, nz] levels, each twice as fine as the "
                                      "one before", default_text="4 levels from about height_mm / 2 per cell")
    elsewhere: ClassVar[dict] = {"*": "not for shape = 'box' (a 3D object: its depth is depth_mm, it has no "
                                      "plane and its mesh is built from nx, ny, nz)"}

    @field_validator("mesh_levels")
    @classmethod
    def _lv(cls, v):
        return v if v is None else _levels(v, 3, "[nx, ny, nz]")


class TetMeshObject(_Object):
    """``shape = "tet_mesh"``: a tetrahedral mesh file (3D)."""

    shape: Literal["tet_mesh"] = F(..., "", "a tetrahedral mesh file read with meshio (3D)")
    mesh_file: Path_ = F(..., "", "the mesh (4-node tets, mm, its bounding box starting at the origin), "
                         "relative to the scene file")
    elsewhere: ClassVar[dict] = {"*": "not for shape = 'tet_mesh' (the mesh file sets the 3D geometry and mesh)"}


def _shape(v):
    if not isinstance(v, dict):
        return "@not_a_table"
    return "@" + str(v.get("shape", "mesh" if "mesh_file" in v else "rectangle"))


Object = Annotated[Union[Annotated[RectangleObject, Tag("@rectangle")], Annotated[MeshObject, Tag("@mesh")],
                         Annotated[BoxObject, Tag("@box")], Annotated[TetMeshObject, Tag("@tet_mesh")]],
                   Discriminator(_shape), _Allowed("a table")]


# -- [[supports]] --------------------------------------------------------------------------

class RegionBox(_Strict):
    """A region of nodes in a box of x and y (2D objects)."""

    x_mm: Annotated[list[float], Field(min_length=2, max_length=2)] = F(
        [-math.inf, math.inf], "mm", "[lo, hi] along x", must="[lo, hi] (mm) with lo <= hi")
    y_mm: Annotated[list[float], Field(min_length=2, max_length=2)] = F(
        [-math.inf, math.inf], "mm", "[lo, hi] along y", must="[lo, hi] (mm) with lo <= hi")

    @field_validator("x_mm", "y_mm")
    @classmethod
    def _order(cls, v):
        if not v[0] <= v[1]:
            raise ValueError(f"must be [lo, hi] (mm) with lo <= hi, got {v!r}")
        return v


Region = Annotated[Union[Annotated[Literal[SIDES_3D], Tag("@side")], Annotated[RegionBox, Tag("@box_region")]],
                   Discriminator(lambda v: "@box_region" if isinstance(v, dict) else "@side"),
                   _Allowed(f"a side name {list(SIDES_3D)} ('front', 'back': 3D only) or a box "
                            "{x_mm = [lo, hi], y_mm = [lo, hi]} (2D only)")]


class _Support(_Strict):
    region: Region = F(..., "", "the nodes held: a side of the object, or a box of x and y")


class FloorSupport(_Support):
    """``kind = "fixed"`` or ``"sliding"``: a floor under the object (``region = "bottom"``)."""

    kind: Literal[FLOOR_KINDS] = F(..., "", "fixed: glued; sliding: vertical held, free along the floor "
                                   "(pinned against rigid motion)")


class PinSupport(_Support):
    """``kind = "pinned"``, ``"sliding_x"`` or ``"sliding_y"``: any region."""

    kind: Literal[PIN_KINDS] = F(..., "", "pinned: held; sliding_x: free along x; sliding_y: free along y "
                                 "(2D only)")


class HypothesisSupport(_Support):
    """``kind = {hypothesis = "name"}``: a categorical hypothesis chooses the kind."""

    kind: HypRef = F(..., "", "a categorical hypothesis whose choices are support kinds (floors: "
                     "region = 'bottom')", must='{hypothesis = "name"}')


def _support_kind(v):
    if not isinstance(v, dict):
        return "@not_a_table"
    k = v.get("kind")
    return "@hypothesis" if isinstance(k, dict) and "hypothesis" in k else "@floor" if k in FLOOR_KINDS else \
        "@pin" if k in PIN_KINDS else f"@{k!r}"


Support = Annotated[Union[Annotated[FloorSupport, Tag("@floor")], Annotated[PinSupport, Tag("@pin")],
                          Annotated[HypothesisSupport, Tag("@hypothesis")]], Discriminator(_support_kind)]


# -- [[loads]] -----------------------------------------------------------------------------

_POS_X = Num(0.0, upto="width_mm")
_POSITIVE = Num(0.0, open_lo=True)


class _Load(_Strict):
    name: Optional[Text] = F(None, "", "the load's name, unique in the scene", default_text="KIND and its index")
    moves_with_offset: Annotated[bool, _Allowed("true or false")] = F(
        True, "", "a sweep's offset_mm moves it along x (false: it stays where it is)")
    lift_s: Optional[_POSITIVE] = F(None, "s", "taken off at this time (an indenter removed, a force "
                                    "dropping to 0)", default_text="never")
    history: History = F([[0.0, 1.0]], "s, factor", "[t_s, factor] pairs, piecewise linear, a repeated time "
                         "a jump (1 = the load's full size)")


class WeightLoad(_Load):
    """``kind = "weight"``: a weight standing on the top (a disc, or a strip in 2D)."""

    kind: Literal["weight"] = F(..., "", "a weight")
    mass_g: _POSITIVE = F(..., "g", "its mass (its force m g)")
    diameter_mm: Num(0.0, open_lo=True, upto="width_mm") = F(
        ..., "mm", "its contact diameter (the disc's, or the strip's width)")
    footprint: Choice(*FOOTPRINTS) = F("disc", "", "a disc or a strip through the depth (2D only)")
    slice: Choice(*SLICES) = F("contact_pressure", "", "a disc on a 2D slice: contact_pressure F / (pi R^2) or "
                               "depth_average F / (2 R D) (2D only)")
    model: Choice(*WEIGHT_MODELS) = F("pressure", "", "pressure over its chord (disc in 3D), punch (rigid, "
                                      "flat) or node (one pushed node)")
    x_mm: Optional[_POS_X] = F(None, "mm", "its centre along x", default_text="width_mm / 2")
    z_mm: Optional[Num(0.0, upto="depth_mm")] = F(
        None, "mm", "its centre along z (3D only)", default_text="depth_mm / 2")
    push_depth_mm: Num(0.0, open_lo=True, upto="height_mm") = F(
        1.0, "mm", "the push depth of the node model")
    place_s: Num(0.0, open_lo=True, ref=False) = F(0.1, "s", "the node model's push ramp")


class CylinderLoad(_Load):
    """``kind = "cylinder"``: a frictionless rigid cylinder along z pushed to a depth."""

    kind: Literal["cylinder"] = F(..., "", "a rigid bar")
    diameter_mm: _POSITIVE = F(..., "mm", "its diameter")
    depth_mm: Num(0.0, open_lo=True, upto="height_mm") = F(
        ..., "mm", "how far it is pushed below the top (the top nodes it would penetrate follow its surface)")
    x_mm: Optional[_POS_X] = F(None, "mm", "its axis along x", default_text="width_mm / 2")
    fixed_end: Choice(*FIXED_ENDS) = F("none", "", "3D only: pushed evenly (none), or a lever about a fulcrum "
                                       "beyond the front (z = 0) or back (z = depth) face")
    pivot_beyond_mm: Num(0.0) = F(0.0, "mm", "3D only: the fulcrum's distance beyond that face")
    history: History = F([[0.0, 0.0], [1.0, 1.0]], "s, factor", "[t_s, factor] pairs of its depth (pushed "
                         "over 1 s, then held)")


class PointForceLoad(_Load):
    """``kind = "point_force"``: a force at the node nearest a point (2D only)."""

    kind: Literal["point_force"] = F(..., "", "a point force")
    x_mm: _POS_X = F(..., "mm", "the point along x")
    y_mm: Num(0.0, upto="height_mm") = F(..., "mm", "the point along y")
    fx_N: Num() = F(0.0, "N", "the force along x")
    fy_N: Num() = F(0.0, "N", "the force along y")


class PressureLoad(_Load):
    """``kind = "pressure"``: a uniform pressure on a strip of the top (2D only)."""

    kind: Literal["pressure"] = F(..., "", "a pressure strip")
    from_x_mm: _POS_X = F(..., "mm", "the strip's start along x")
    to_x_mm: _POS_X = F(..., "mm", "the strip's end along x (beyond from_x_mm)")
    pressure_Pa: Num() = F(..., "Pa", "the pressure (positive pushes down)")


_LOADS = {"weight": WeightLoad, "cylinder": CylinderLoad, "point_force": PointForceLoad, "pressure": PressureLoad}
for _kind, _cls in _LOADS.items():
    _cls.elsewhere = {"*": f"not for kind = {_kind!r}"}


def _load_kind(v):
    return f"@{v.get('kind')!r}" if not isinstance(v, dict) or not isinstance(v.get("kind"), str) else \
        f"@{v['kind']}"


Load = Annotated[Union[tuple(Annotated[c, Tag(f"@{k}")] for k, c in _LOADS.items())], Discriminator(_load_kind)]


# -- [markers], [hypotheses.NAME], [published] ---------------------------------------------

class MarkersSection(_Strict):
    """``[markers]``: the marker file and how its image frame lies on the object."""

    file: Path_ = F(..., "", "the marker CSV (trial, marker, t_s, x_mm, y_mm [, z_mm, frame_name])")
    reading_step_mm: Num(0.0, open_lo=True, ref=False) = F(
        ..., "mm", "the readings' step: the error model sigma = sqrt(2) step / sqrt(12) per component")
    resolution_mm: Optional[Num(0.0, open_lo=True, ref=False)] = F(
        None, "mm", "what `verdict` calls within the resolution", default_text="reading_step_mm")
    origin_x_mm: Num() = F(0.0, "mm", "the image origin's x in the object frame")
    origin_y_mm: Num() = F(0.0, "mm", "the image origin's y in the object frame")
    origin_z_mm: Num() = F(0.0, "mm", "added to the file's z_mm (3D only; 0 where the file has no z)")
    x_axis: Literal[tuple(AXES)] = F("+x", "", "the image x axis in the object's axes",
                                     must=f"one of {list(AXES)} (the image axis in the object's axes)")
    y_axis: Literal[tuple(AXES)] = F("+y", "", "the image y axis in the object's axes (video rows count "
                                     "down: -y)", must=f"one of {list(AXES)} (the image axis in the object's axes)")
    frame_times_s: Optional[list[Num(0.0)]] = F(
        None, "s", "one time per frame of the file, 0 first, replacing its times (hypotheses where the "
        "experiment did not record them)", must="a list of times (s) >= 0, one per frame, t = 0 first",
        default_text="the file's t_s")


class ForcesSection(_Strict):
    """``[forces]``: forces a load cell measured on the scene's indenters."""

    file: Path_ = F(..., "", "the force CSV (trial, load, t_s, force_N; an empty force_N = no reading)")
    reading_step_N: Optional[Num(0.0, open_lo=True, ref=False)] = F(
        None, "N", "the load cell's reading step: the error model sigma = step / sqrt(12) per reading",
        default_text="give this or sd_N")
    sd_N: Optional[Num(0.0, open_lo=True, ref=False)] = F(
        None, "N", "the readings' standard deviation (independent noise), instead of reading_step_N",
        default_text="give this or reading_step_N")

    @model_validator(mode="after")
    def _one_error(self):
        if (self.reading_step_N is None) == (self.sd_N is None):
            raise ValueError("give the readings' error as reading_step_N (a step: sigma = step / sqrt(12)) or "
                             "sd_N (a standard deviation), exactly one of them")
        return self


class HypothesisDecl(_Strict):
    """``[hypotheses.NAME]``: something the experiment does not fix; a sweep may vary it."""

    default: Annotated[Union[str, int, float], _Allowed("a number or a choice (text)")] = F(
        ..., "the unit", "the value where a spec says nothing")
    unit: Text = F("", "", "its unit, for messages and tables")
    doc: Text = F("", "", "one line of meaning")
    bounds: Optional[Annotated[list[Finite], Field(min_length=2, max_length=2)]] = F(
        None, "the unit", "[lo, hi], numeric", must="[lo, hi] with finite lo <= hi",
        default_text="what keeps what it places on the object")
    choices: Optional[Annotated[list[str], Field(min_length=1)]] = F(
        None, "", "the values of a categorical hypothesis", must="a list of distinct strings")

    @field_validator("bounds")
    @classmethod
    def _order(cls, v):
        if v is not None and not v[0] <= v[1]:
            raise ValueError(f"must be [lo, hi] with finite lo <= hi, got {v!r}")
        return v

    @field_validator("choices")
    @classmethod
    def _distinct(cls, v):
        if v is not None and len(set(v)) != len(v):
            raise ValueError(f"must be a list of distinct strings, got {v!r}")
        return v

    @model_validator(mode="after")
    def _one_kind(self):
        if self.bounds is not None and self.choices is not None:
            raise ValueError("give bounds (numeric) or choices (categorical), not both")
        return self


class PublishedSection(_Strict):
    """``[published]``: another simulation's errors shown beside the engine's."""

    file: Path_ = F(..., "", "a CSV of trial, marker, abs_error_x, abs_error_y (mm)")
    target: Text = F(..., "", "its name in tables (letters, digits, '_' or '-'; not joint or trial_<t>)")
    trial: Annotated[int, _Allowed("an integer")] = F(..., "", "the trial it was compared with")
    markers: Annotated[list[int], Field(min_length=1), _Allowed("a non-empty list of integers")] = F(
        ..., "", "the markers it gives")
    source: Text = F("", "", "where the numbers come from")

    @field_validator("target")
    @classmethod
    def _own_name(cls, v):
        if not v.replace("_", "").replace("-", "").isalnum() or v in ("joint", "joint_same_offset") \
                or v.startswith("trial_"):
            raise ValueError(f"a name of letters, digits, '_' or '-', not a target of the engine's own (joint, "
                             f"trial_<t>), got {v!r}")
        return v


class SceneFile(_Strict):
    """A scene file's tables."""

    scene: SceneSection = F(..., "", "the experiment's name and words")
    object: Object = F(..., "", "the object: its shape, size and mass")
    supports: Annotated[list[Support], Field(min_length=1)] = F(
        ..., "", "what holds the object", must="a non-empty list of [[supports]] tables (something must hold "
        "the object)")
    loads: list[Load] = F([], "", "what acts on it", must="a list of [[loads]] tables")
    markers: MarkersSection = F(..., "", "the marker data")
    forces: Optional[ForcesSection] = F(None, "", "forces measured on indenters (a load cell)")
    hypotheses: dict[str, HypothesisDecl] = F({}, "", "what the experiment does not fix",
                                              must="a table of hypotheses")
    published: Optional[PublishedSection] = F(None, "", "another simulation's errors")
    trials: dict[str, dict[str, Annotated[Union[str, int, float], _Allowed("a number or a choice (text)")]]] = F(
        {}, "", "each trial's own set-up: [trials.N] gives values of declared hypotheses that trial N fixed "
        "(a load's position, mass, history or lift time, a marker origin), held, never fitted",
        must="tables [trials.N] of hypothesis = value")


# -- the first failure, in the reader's words ------------------------------------------------

_TAGGED = {"object": ("shape", SHAPES), "supports": ("kind", SUPPORT_KINDS), "loads": ("kind", LOAD_KINDS)}
_VARIANTS = {"@rectangle": RectangleObject, "@mesh": MeshObject, "@box": BoxObject, "@tet_mesh": TetMeshObject,
             "@floor": FloorSupport, "@pin": PinSupport, "@hypothesis": HypothesisSupport, "@ref": HypRef,
             "@box_region": RegionBox, **{f"@{k}": c for k, c in _LOADS.items()}}


#: the variants of each tagged union: a key of a sibling is refused with the variant's reason
_GROUPS = {m: g for g in ((RectangleObject, MeshObject, BoxObject, TetMeshObject), tuple(_LOADS.values()))
           for m in g}


def _models_in(annotation) -> list:
    found, stack = [], [annotation]
    while stack:
        a = stack.pop()
        if isinstance(a, type) and issubclass(a, BaseModel):
            found.append(a)
        else:
            stack.extend(x for x in get_args(a) if not isinstance(x, (str, int, float)))
    return found


def _allowed(info) -> _Allowed | None:
    """The field's :class:`_Allowed`: on the field, or on its type inside Optional[...]."""
    if info is None:
        return None
    stack = [info.annotation, *info.metadata]
    while stack:
        a = stack.pop(0)
        if isinstance(a, _Allowed):
            return a
        if getattr(a, "__origin__", None) is Literal or type(a).__name__ == "_LiteralGenericAlias":
            return _Allowed(f"one of {list(get_args(a))}" if len(get_args(a)) > 1 else f"{get_args(a)[0]!r}",
                            options=get_args(a))
        stack.extend(getattr(a, "__metadata__", ()))
        if getattr(a, "__origin__", None) is Union:
            stack.extend(x for x in get_args(a) if x is not type(None))
    return None


def _walk(raw, loc):
    """Follow an error's ``loc`` through the input ``raw`` and the schema: (the path's words, the
    value there, the model there, the deepest declared field's info, (its depth in the path,
    its value))."""
    path, node, model, info, field_at = [], raw, SceneFile, None, (0, raw)
    keyed = False                       # the next key names an entry of a table (a hypothesis)
    for el in loc:
        if isinstance(el, str) and el.startswith("@"):
            model = _VARIANTS.get(el, model)
            continue
        if isinstance(el, int) and isinstance(node, list) and 0 <= el < len(node):
            path.append(f"[{el}]")
            node = node[el]
        elif isinstance(el, str) and isinstance(node, dict) and el in node:
            path.append(("." if path else "") + el)
            node = node[el]
            if keyed:
                keyed = False
            elif model is not None and el in model.model_fields:
                info = model.model_fields[el]
                field_at = (len(path), node)
                inner = [m for m in _models_in(info.annotation) if m is not HypRef] or _models_in(info.annotation)
                model = inner[0] if len(inner) == 1 else None
                keyed = getattr(info.annotation, "__origin__", None) is dict
        # else: a union member's label, or a key the input lacks (a missing field)
    return path, node, model, info, field_at


def _where(path) -> str:
    return "".join(path) or "scene file"


def _message(raw: dict, errors: list) -> str:
    # a key the section does not take first: a shape or kind changed leaves keys of the old one,
    # and the missing keys of the new one follow from it
    err = next((e for e in errors if e["type"] == "extra_forbidden"), errors[0])
    loc, kind = tuple(err["loc"]), err["type"]
    if kind == "extra_forbidden":
        parent = loc[:-1]
        path, _, model, _, _ = _walk(raw, parent)
        model = _VARIANTS.get(parent[-1], model) if parent and isinstance(parent[-1], str) else model
        model = model or SceneFile
        extra = sorted({e["loc"][-1] for e in errors if e["type"] == "extra_forbidden"
                        and tuple(e["loc"][:-1]) == parent}, key=str)
        for key in extra:
            owners = [m for m in _GROUPS.get(model, ()) if key in m.model_fields]
            if key in model.elsewhere or (owners and "*" in model.elsewhere):
                why = model.elsewhere.get(key) or model.elsewhere["*"]
                if model in _LOADS.values():
                    kinds = [k for k, m in _LOADS.items() if m in owners]
                    why += f" (a key of {', '.join(map(repr, kinds))})"
                return f"{_where(path)}.{key}: {why}"
        return f"{_where(path)}: unknown keys {[str(k) for k in extra]}; allowed {sorted(model.model_fields)}"
    if kind == "missing":
        path, _, model, _, _ = _walk(raw, loc[:-1])
        model = _VARIANTS.get(loc[-2], model) if len(loc) > 1 and isinstance(loc[-2], str) else model
        info = (model or SceneFile).model_fields.get(loc[-1])
        why = f" ({info.description})" if info is not None and info.description else ""
        return f"{_where(path)}: missing {loc[-1]}{why}"
    path, node, model, info, (depth, fnode) = _walk(raw, loc)
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        if not isinstance(node, dict):
            return f"{_where(path)}: must be a table, got {type(node).__name__}"
        top = path[0].lstrip(".")
        field, choices = _TAGGED[top]
        return f"{_where(path)}.{field}: must be one of {list(choices)}, got {show(node.get(field))}"
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return f"{_where(path)}: must be a table, got {type(node).__name__}"
    if kind == "value_error":
        return f"{_where(path)}: {err['ctx']['error']}"
    allowed = _allowed(info)
    deeper = depth < len(path)          # inside a list the field declares: show the whole field
    if not deeper and allowed is not None and allowed.number and kind in (
            "greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        return f"{_where(path)}: {node:g} outside the allowed range {allowed.range_text()}"
    must = (info.json_schema_extra or {}).get("must") if info else ""
    must = must or (allowed.must if allowed else "") or "as declared"
    return f"{_where(path[:depth])}: must be {must}, got {show(fnode)}"


def show(value, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters, for messages that echo user input."""
    r = repr(value)
    return r if len(r) <= limit else f"{r[:limit]}... ({len(r)} characters)"


def check_scene_fields(raw) -> SceneFile:
    """``raw`` (a parsed scene file) validated with its defaults; :class:`SchemaError` names the
    first field outside its declaration."""
    try:
        return SceneFile.model_validate(raw)
    except ValidationError as exc:
        raise SchemaError(_message(raw if isinstance(raw, dict) else {}, exc.errors())) from None


# -- the reference -------------------------------------------------------------------------

def _default_text(info) -> str:
    extra = info.json_schema_extra or {}
    if extra.get("default_text"):
        return extra["default_text"]
    v = info.default
    if v is PydanticUndefined:
        return "required"
    if v is None:
        return "(none)"
    if isinstance(v, HypRef):
        return f'`{{hypothesis = "{v.hypothesis}"}}`'
    if isinstance(v, bool):
        return f"`{str(v).lower()}`"
    if isinstance(v, dict):
        return "{}" if not v else str(v)
    return f"`{v!r}`".replace("'", '"')


def _allowed_text(info) -> str:
    extra = info.json_schema_extra or {}
    a = _allowed(info)
    text = extra.get("must") or (a.must if a else "")
    if not text and isinstance(info.annotation, type) and issubclass(info.annotation, BaseModel):
        text = "a table"
    return text.replace("|", "\\|")


def _table(model, title) -> list:
    lines = ([f"### {title}", ""] if title else []) + [(model.__doc__ or "").strip().replace("``", "`"), "",
             "| key | allowed | default | unit | meaning |", "|---|---|---|---|---|"]
    for key, info in sorted(model.model_fields.items(), key=lambda kv: kv[0] not in ("shape", "kind")):
        extra = info.json_schema_extra or {}
        lines.append(f"| `{key}` | {_allowed_text(info)} | {_default_text(info)} | {extra.get('unit', '')} | "
                     f"{info.description or ''} |")
    return lines + [""]


#: every section of the reference: (heading, [(model, title)])
SECTIONS = [
    ("`[scene]`", [(SceneSection, "`[scene]`")]),
    ("`[object]`, one table per `shape`", [(RectangleObject, '`shape = "rectangle"`'),
                                           (MeshObject, '`shape = "mesh"`'), (BoxObject, '`shape = "box"`'),
                                           (TetMeshObject, '`shape = "tet_mesh"`')]),
    ("`[[supports]]`, by `kind`", [(FloorSupport, '`kind = "fixed"` or `"sliding"` (floors)'),
                                   (PinSupport, '`kind = "pinned"`, `"sliding_x"` or `"sliding_y"`'),
                                   (HypothesisSupport, '`kind = {hypothesis = "name"}`'),
                                   (RegionBox, "`region = {x_mm = [lo, hi], y_mm = [lo, hi]}`")]),
    ("`[[loads]]`, one table per `kind`", [(c, f'`kind = "{k}"`') for k, c in _LOADS.items()]),
    ("`[markers]`", [(MarkersSection, "`[markers]`")]),
    ("`[forces]`", [(ForcesSection, "`[forces]`")]),
    ("`[hypotheses.NAME]`", [(HypothesisDecl, "`[hypotheses.NAME]`"),
                             (HypRef, 'A reference: `{hypothesis = "NAME", scale = s, add = a}`')]),
    ("`[published]`", [(PublishedSection, "`[published]`")]),
]


def reference_markdown() -> str:
    """The scene-file field reference (docs/scene_reference.md), from the declarations above."""
    lines = ["# Scene file field reference", "",
             "Generated from `sweep/scenes/schema.py` by `python -m sweep.scenes "
             "docs/scene_reference.md`; `tests/test_scene_schema.py` checks it is current. Units: mm, g, s, "
             "N, Pa, kg/m^3. A scene file is TOML; unknown keys are refused, and types are kept as written "
             "(`true` is no number, `24.5` no cell count, `\"1\"` no number). A field whose allowed values end "
             "in `or {hypothesis = ...}` may be given by [hypotheses](#hypothesesname): its own range must "
             "hold over the hypothesis' bounds. What needs several fields (a load on the object, markers "
             "in it, a mesh's size) is checked after these fields: "
             "[what the scene check refuses](scenes.md#what-the-scene-check-refuses).", ""]
    for heading, models in SECTIONS:
        lines += [f"## {heading}", ""]
        for model, title in models:
            lines += _table(model, "" if title == heading else title)
    lines += ["## [trials.N]", "",
              "Each trial's own set-up: `[trials.N]` (N a trial of the marker file) gives values of declared "
              "[hypotheses](#hypothesesname) that trial N fixed for itself, such as where its weight was put "
              "down (`x_mm = {hypothesis = \"weight_x_mm\"}` in the load, `weight_x_mm = 47.0` under "
              "`[trials.2]`), its mass, history or lift time, or its marker origin. Trial N's runs hold these "
              "values: they are known, never fitted, and a spec may neither sweep nor set them (it is refused, "
              "naming the field). A trial that gives none takes the hypothesis' default. Each value "
              "must lie within its hypothesis' bounds or choices; the mesh (cells, triangulation) is one for every trial. Every "
              "compared trial's set-up is checked (scene physics, markers on the object) and planned (mesh, form, "
              "path, step: the most demanding set-up's) as a sweep of its own, "
              "and each trial's markers come from its own set-up's run ([scenes](scenes.md#each-trials-own-set-up)).",
              ""]
    return "\n".join(lines)


def every_key() -> dict:
    """{section title: set of keys} that the schema accepts (for the reference's test)."""
    return {title: set(model.model_fields) for _, models in SECTIONS for model, title in models}
