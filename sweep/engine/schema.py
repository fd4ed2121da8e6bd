"""The spec's fields, declared once: type, default, allowed range, unit and meaning.

:func:`check_fields` validates a spec's scalar and list fields against these declarations
(pydantic v2, strict: no coercion of ``"1"`` to 1 or of ``true`` to 1, unknown keys refused)
and words the first failure as the engine always has: one line naming the field, what it
must be, and what it got. :func:`reference_markdown` writes the field reference in
``docs/spec_reference.md`` from the same declarations (``python -m sweep.engine.schema``
regenerates it; ``tests/test_docs.py`` checks it is current).

Why pydantic: it is the Python ecosystem's maintained schema library, its strict mode keeps
TOML/JSON types exactly (a spec is data, not text to coerce), and its constraints (``gt``,
``le``, lengths, literals) are declarations a reference can be generated from. The fields
whose meaning needs the scene (grid axes, hypotheses, trials against the data file) are
checked in :func:`sweep.engine.spec.read_spec` after the scene is read.
"""
from __future__ import annotations

import sys
from typing import Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from sweep.scenes.format import show

from .choices import MESH_BUDGET_FRACTION, TIME_BUDGET_FRACTION

MAX_NAME = 200


def _field(default, must: str, unit: str = "", meaning: str = "", **constraints):
    """A declared field: ``must`` completes "FIELD must be ..., got VALUE" (its refusal)."""
    return Field(default, description=meaning, json_schema_extra={"must": must, "unit": unit}, **constraints)


class _Strict(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid", frozen=True)


class RefineFields(_Strict):
    """``[refine]``: the local optimisation after the grid (or ``refine = false``)."""

    starts: int = _field(2, "an integer in [0, 20]", "", "local optimisations, each from one of the best "
                         "grid points of every target (0: none)", ge=0, le=20)
    maxfev: int = _field(200, "an integer in [0, 10000]", "", "evaluations each optimisation may spend "
                         "(each is one simulation of every compared trial)", ge=0, le=10000)


class SpecFields(_Strict):
    """The top level of a spec (TOML or JSON). In the order they are checked."""

    name: Union[str, None] = _field(None, f"printable text of 1 to {MAX_NAME} characters (no control "
                                    "characters)", "", "the sweep's name (default SCENE-MODEL)")
    scene: Union[str, None] = _field(None, "a shipped scene's name or a scene file's path (text)", "",
                                     "a shipped scene (`scenes` lists them) or a scene file, relative to "
                                     "the spec; required")
    model: Literal["elastic", "maxwell", "three_element"] = _field(
        ..., "one of ['elastic', 'maxwell', 'three_element']", "",
        "the material model (the paper's eq. 9 with an elastic, Maxwell or three-element element); required")
    form: Literal["quasi_static", "dynamic", "auto"] = _field(
        "auto", "one of ['quasi_static', 'dynamic', 'auto']", "",
        "with or without inertia (eq. 9); auto: decided by measuring inertia's marker effect")
    time_integration: Literal["auto", "rk4", "exact"] = _field(
        "auto", "one of ['auto', 'rk4', 'exact']", "",
        "auto: exact in time wherever the scene's linear structure allows it (quasi-static, one nu, "
        "constraints that only grow or one release: force control by Boltzmann superposition, displacement "
        "control by the elastic solution), RK4 with the KKT factorization elsewhere (quasi-static: in the "
        "state's invariant subspace where it closes, the same steps); rk4: RK4 for every point; exact: as "
        "auto, refused where some point needs RK4. Exact and subspace groups are cross-checked by RK4 on the "
        "full state")
    kinematics: Literal["small", "finite", "auto"] = _field(
        "small", "one of ['small', 'finite', 'auto']", "",
        "small strain (the seed paper's models), finite strain (total Lagrangian: Green-Lagrange strain, second "
        "Piola-Kirchhoff stress; kernels/finite.py), or auto: finite where it moves a compared marker at the "
        "grid's softest corners by more than the mesh budget (choices.choose_kinematics)")
    hyperelastic: Literal["neo_hookean", "svk"] = _field(
        "neo_hookean", "one of ['neo_hookean', 'svk']", "",
        "the springs' law in finite strain: compressible neo-Hookean or St. Venant-Kirchhoff (the elastic "
        "model's law; the viscous models' rate laws on (E, S) driven by it; docs/three_element_model.md §5)")
    metric: Literal["rms", "max"] = _field("rms", "one of ['rms', 'max']", "",
                                           "what ranks the grid: RMS or max of the marker displacement error")
    dt_fraction: float = _field(0.25, "a number in (0, 1] (of the RK4 stability limit)", "",
                                "the largest RK4 step, as a fraction of its stability limit",
                                gt=0, le=1, allow_inf_nan=False)
    mesh_error_mm: Union[Literal["auto"], float] = _field(
        "auto", '"auto" or a number in (0, 10] mm (the marker error budget of the mesh)', "mm",
        "the mesh is the coarsest level whose estimated marker error stays within it; auto: "
        f"{MESH_BUDGET_FRACTION:g} x the scene's reading_step_mm (0.1 mm for Table I's 0.5 mm steps)")
    time_error_mm: Union[Literal[False, "auto"], float] = _field(
        "auto", '"auto", a number in (0, 10] mm (the marker error budget of the time integration) or false',
        "mm", "the RK4 step is chosen so that the time integration's marker error stays within it; auto: "
        f"{TIME_BUDGET_FRACTION:g} x the mesh budget; false: the step is dt_fraction, unchecked")
    grid_mesh: Literal["auto", "budget", "coarse"] = _field(
        "auto", "one of ['auto', 'budget', 'coarse']", "",
        "the mesh the grid ranks on: coarse: the checked level one coarser than the budget's, every point whose "
        "error interval reaches the best's re-evaluated on the budget mesh (top-k, refinement and every reported "
        "number are on the budget mesh); budget: the budget mesh for every point; auto: coarse where points "
        "integrate by RK4 (their cost scales with the mesh), budget where every point is exact in time")
    top_k: int = _field(5, "an integer in [1, 100]", "", "best grid points kept per target", ge=1, le=100)
    chunk_size: Union[Literal["auto"], int] = _field(
        "auto", '"auto" (tasks of about a second, measured) or an integer in [1, 65536]', "",
        "grid points per task and per commit to the result file")
    max_steps: int = _field(200_000, "an integer in [1, 1e+09]", "",
                            "points needing more RK4 steps are rejected, with the count", ge=1, le=10**9)
    store: Literal["displacements", "errors"] = _field(
        "displacements", "one of ['displacements', 'errors']", "",
        "per point, every simulated marker displacement, or only the errors (best fits are recomputed)")
    grid: Any = _field(..., "a non-empty table of parameters, e.g. [grid] E = 1e4, nu = 0.3", "",
                       "the swept parameters: E (Pa), nu, C, C_ela, C_vis (Pa s), offset_mm (mm) and the "
                       "scene's hypotheses; each a value, a list, {lin = [lo, hi], n = k} or "
                       "{log = [lo, hi], n = k}; required")
    trials: Union[list[int], None] = _field(None, "a non-empty list of distinct integers", "",
                                            "the data file's trials compared (default all)")
    markers: Union[list[int], None] = _field(None, "a non-empty list of distinct integers", "",
                                             "the markers compared (default all)")
    hypotheses: Any = _field({}, "a table of hypothesis = value", "",
                             "the scene's hypotheses held fixed (the rest at their defaults)")
    refine: Any = _field({"starts": 2, "maxfev": 200}, "false or {starts = n, maxfev = m}", "",
                         "the local optimisation after the grid ([refine] below)")

    @field_validator("name")
    @classmethod
    def _printable(cls, v):
        if v is not None and not (0 < len(v) <= MAX_NAME and v.isprintable()):
            raise ValueError("empty, too long or control characters")
        return v

    @field_validator("trials", "markers")
    @classmethod
    def _distinct(cls, v):
        if v is not None and (not v or len(set(v)) != len(v)):
            raise ValueError("empty or repeated")
        return v

    @field_validator("chunk_size")
    @classmethod
    def _chunk(cls, v):
        if v != "auto" and not 1 <= v <= 65536:
            raise ValueError("out of range")
        return v

    @field_validator("time_error_mm", "mesh_error_mm")
    @classmethod
    def _budget(cls, v):
        if v is not False and v != "auto" and not (v == v and 0 < v <= 10):       # v == v: not NaN
            raise ValueError("out of range")
        return v

    @field_validator("grid")
    @classmethod
    def _grid(cls, v):
        if not isinstance(v, dict) or not v:
            raise ValueError("not a table")
        return v


class SchemaError(ValueError):
    """A field outside its declaration; the message is the engine's one line."""


def _message(model: type[BaseModel], raw: dict, err: dict, prefix: str = "") -> str:
    key = err["loc"][0]
    info = model.model_fields[key]
    must = info.json_schema_extra["must"]
    if key == "grid":                      # the grid's refusal shows an example, not the value
        return f"grid must be {must}"
    return f"{prefix}{key} must be {must}, got {show(raw.get(key))}"


def check_fields(raw: dict) -> SpecFields:
    """``raw``'s top-level fields validated (defaults filled); raise :class:`SchemaError` with
    the first field's refusal. Unknown keys and nulls are refused before (their own words)."""
    try:
        return SpecFields(**raw)
    except ValidationError as exc:
        raise SchemaError(_message(SpecFields, raw, exc.errors()[0])) from None


def check_refine(raw) -> RefineFields:
    """``refine`` (false: no refinement) validated."""
    if raw is False:
        return RefineFields(starts=0, maxfev=0)
    if not isinstance(raw, dict) or set(raw) - set(RefineFields.model_fields):
        extra = sorted(set(raw) - set(RefineFields.model_fields)) if isinstance(raw, dict) else []
        raise SchemaError("refine must be false or {starts = n, maxfev = m}"
                          + (f"; unknown keys {[show(k) for k in extra]}" if extra else f", got {show(raw)}"))
    try:
        return RefineFields(**raw)
    except ValidationError as exc:
        raise SchemaError(_message(RefineFields, raw, exc.errors()[0], "refine.")) from None


def _default_text(v) -> str:
    from pydantic_core import PydanticUndefined

    if v is PydanticUndefined:
        return "required"
    if v is None:
        return "(none)"
    if v is False:
        return "false"
    if isinstance(v, dict):
        return ", ".join(f"{k} = {x}" for k, x in v.items()) or "{}"
    return f"`{v!r}`".replace("'", '"')


def reference_markdown() -> str:
    """The spec field reference (docs/spec_reference.md), from the declarations above."""
    lines = ["# Spec field reference", "",
             "Generated from `sweep/engine/schema.py` by `python -m sweep.engine.schema "
             "docs/spec_reference.md`; `tests/test_docs.py` checks it is current. Units: mm, Pa, "
             "Pa s, s. A spec is TOML or JSON; unknown keys and nulls are refused, and types are kept "
             "as written (`\"1\"` is not 1, `true` is not 1).", ""]
    for model, title in ((SpecFields, "Top level"), (RefineFields, "`[refine]`")):
        lines += [f"## {title}", "", "| key | allowed | default | unit | meaning |", "|---|---|---|---|---|"]
        for key, info in model.model_fields.items():
            extra = info.json_schema_extra
            lines.append(f"| `{key}` | {extra['must']} | {_default_text(info.default)} | {extra['unit']} | "
                         f"{info.description} |")
        lines.append("")
    lines += ["The grid's parameters and the scene's hypotheses depend on the model and the scene: "
              "`python run_sweep.py scenes` lists each scene's hypotheses with their ranges, and "
              "[scenes.md](scenes.md#specs) explains grid entries.", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    from sweep import write_reference

    write_reference(reference_markdown(), sys.argv)
