"""The scene check: a scene whose fields are all valid but whose physics is not, refused before work.

A scene file's fields are checked one by one when it is read (:mod:`sweep.scenes.format`).
What no single field shows needs the mesh: a support box that holds no node, supports that
leave a part of the object free to move rigidly, a punch on fewer than two nodes, a cylinder
that touches none, a pressure that acts on no edge (its total force on the mesh is not the
declared one). :func:`check_scene` builds the meshes, constraints and loads of a set of cases
(no stiffness, no factorization: milliseconds) and raises :class:`SceneCheckError` naming the
field to change.

It runs before every sweep (:func:`sweep.engine.spec.validate_spec`, on the spec's hypotheses
and both ends of every swept one) and in ``run_sweep.py scenes FILE`` (on the scene's
defaults and both ends of every hypothesis, each categorical value), on the coarsest mesh level
and the finest one the mesh check could choose (a scene file's own mesh where it gives one),
so that a scene ``run`` would refuse, ``scenes`` refuses too, with the same message.
"""
from __future__ import annotations

import itertools

import numpy as np

from kernels.constraints import MIN_DISC_COVERAGE, describe_free, disc_coverage, free_rigid_motions
from kernels.mesh import locate_points
from sweep.scenes.format import Ref, history_fault, value

from .model import G, SceneFault, SceneModel

#: at most this many hypothesis combinations per mesh level: every corner of the swept ranges
#: while they fit, else each range's two ends one at a time around the first values
MAX_COMBINATIONS = 16
#: relative difference between a load's total force on the mesh and the declared one that
#: counts as a load acting elsewhere than said (the consistent nodal forces sum exactly)
FORCE_TOLERANCE = 1e-6


class SceneCheckError(ValueError):
    """A scene that cannot be modelled: ``field`` names what to change, the text says how."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field


def check_levels(scene: SceneModel, mesh_given: bool) -> list:
    """Mesh levels to check: the coarsest and the finest one the mesh check can choose (its last
    level is the reference only) where the engine chooses the mesh, else [{}] (the mesh the
    hypotheses give)."""
    lv = scene.mesh_levels
    if mesh_given or not scene.mesh_is_chosen() or not lv:
        return [{}]
    return [scene.level_hyp(lv[0]), scene.level_hyp(lv[-2])]


def _model_hypotheses(scene: SceneModel) -> list:
    """The hypotheses that change the model (not only where markers sit), mesh cells aside."""
    return [h for h in scene.hypotheses if h.name not in scene.observation_only and h.name not in scene.mesh_keys]


def scene_cases(scene: SceneModel) -> list:
    """[(hypotheses, offset 0)] of ``scenes FILE``: the defaults, and each model hypothesis at both
    ends of its bounds (each categorical one at every choice), one at a time."""
    base = scene.defaults()
    cases = [base]
    for h in _model_hypotheses(scene):
        for v in (h.choices if h.choices is not None else h.bounds):
            if v != base[h.name]:
                cases.append(dict(base, **{h.name: v}))
    return [(scene.check(c), 0.0) for c in cases]


def spec_cases(scene: SceneModel, fixed: dict, values: dict) -> list:
    """[(hypotheses, offset)] of a sweep: ``fixed`` with every swept model hypothesis at both ends of
    its grid axis (every value of a categorical one) and the offset at both ends; every corner
    while there are at most :data:`MAX_COMBINATIONS`, else each axis' ends one at a time."""
    # the mesh cells too where the grid sweeps them: each swept mesh is one the sweep uses
    names = {h.name for h in _model_hypotheses(scene)} | set(scene.mesh_keys)
    axes = {k: _ends(v) for k, v in values.items() if k in names or k == "offset_mm"}
    axes.setdefault("offset_mm", [0.0])
    first = {k: v[0] for k, v in values.items() if k not in PARAMETERS}   # every swept hypothesis
    n = int(np.prod([len(v) for v in axes.values()]))
    if n <= MAX_COMBINATIONS:
        combos = [dict(zip(axes, c)) for c in itertools.product(*axes.values())]
    else:
        combos = [{k: v} for k, vals in axes.items() for v in vals]
    out = []
    for c in combos:
        hyp = dict(fixed)
        hyp.update(first)
        hyp.update({k: v for k, v in c.items() if k != "offset_mm"})
        out.append((scene.check(hyp), float(c.get("offset_mm", first.get("offset_mm", axes["offset_mm"][0])))))
    return out


#: grid axes that are material parameters, not hypotheses (the check needs no material)
PARAMETERS = ("E", "nu", "C", "C_ela", "C_vis", "offset_mm")


def _ends(v):
    if isinstance(v[0], str):
        return list(v)
    return sorted({min(v), max(v)})


def check_scene(scene: SceneModel, cases, levels, meshes=None) -> None:
    """Raise :class:`SceneCheckError` for the first case whose supports, loads or constraints
    cannot act on the object as the scene says.

    ``cases``: [(checked hypotheses, offset_mm)]; ``levels``: [mesh hypotheses] (e.g.
    {'nx': 12, 'ny': 5}; {} keeps the case's own). For each, on the mesh it gives:

    * every support and indenter builds (a support region selects nodes, a punch covers at
      least two top nodes, a cylinder touches one; :class:`sweep.engine.model.SceneFault`);
    * every constraint phase (before and after each lift) holds every rigid motion of every
      connected part of the mesh (:func:`kernels.constraints.free_rigid_motions`);
    * every force load puts its declared total force on the mesh (a pressure whose chord
      misses the top edge, a weight on a side that is not flat, act on nothing);
    * every load's history acts, and is lifted after it is placed.

    ``meshes``: a dict that keeps the meshes built between calls.
    """
    meshes = {} if meshes is None else meshes
    for lev in levels:
        for hyp, offset in cases:
            h = dict(hyp, **lev)
            key = tuple((k, h[k]) for k in sorted(h) if k in scene.mesh_keys or k == "pattern" or
                        _sets_mesh(scene, k))
            if key not in meshes:
                meshes[key] = scene.mesh(h)
            _check_case(scene, h, offset, meshes[key])


def _sets_mesh(scene, name) -> bool:
    o = scene.obj
    return any(isinstance(o.get(k), Ref) and name in o[k].names for k in ("nx", "ny", "nz", "pattern", "plane"))


def _check_case(scene: SceneModel, hyp: dict, offset: float, mesh) -> None:
    for i, ld in enumerate(scene.scene.loads):
        fault = history_fault(ld, hyp)
        if fault:
            raise SceneCheckError(f"loads[{i}].{fault[0]}", fault[1] + _at(scene, hyp, ld))
    try:
        sched, point_loads = scene.constraints(hyp, offset, mesh)
        loads = _force_loads(scene, hyp, offset, mesh)
    except SceneFault as exc:
        raise SceneCheckError(exc.field, str(exc) + _level(scene, hyp)) from None
    for k, (t0, cs) in enumerate(sched.phases):
        free = free_rigid_motions(mesh, cs.A)
        if free:
            when = "" if len(sched.phases) == 1 else (f" (from t = {t0:g} s, after a lift)" if k else
                                                       " (before the first lift)")
            n_parts = free[0][1]
            unheld = [f for f in free if f[3].shape[0] == (3 if mesh.dim == 2 else 6)]
            if n_parts > 1 and unheld:
                field = "object.mesh_file" if scene.obj["shape"] in ("mesh", "tet_mesh") else "supports"
                raise SceneCheckError(field, f"the mesh has {n_parts} disconnected parts and the supports hold "
                                      f"nothing of {len(unheld)} of them{when}: {describe_free(mesh, unheld, 1e3, 'mm')}; "
                                      "join the parts in the mesh, or support each one")
            raise SceneCheckError("supports", f"the supports{' and indenters' if scene.scene.loads else ''} leave "
                                  f"the object free to move rigidly{when} ({describe_free(mesh, free, 1e3, 'mm')}), so "
                                  "no equilibrium exists under a load: hold it in both directions and against "
                                  "rotation (a floor, or pinned or sliding supports on two sides)"
                                  + _level(scene, hyp))
    for i, ld in enumerate(scene.scene.loads):
        if ld["kind"] == "point_force":     # the node nearest a point off the object is no place for it
            x = scene._load_x(ld, hyp, offset) if ld["moves_with_offset"] else 1e-3 * value(ld["x_mm"], hyp)
            y = 1e-3 * value(ld["y_mm"], hyp)
            try:
                locate_points(mesh, np.array([[x, y]]))
            except ValueError:
                raise SceneCheckError(f"loads[{i}]", f"point force {ld['name']!r} at ({1e3 * x:.4g}, {1e3 * y:.4g}) "
                                      "mm lies outside the object's mesh: move it onto the object") from None
    for ld in loads + list(point_loads):
        i = next(k for k, d in enumerate(scene.scene.loads) if d["name"] == ld.name)
        spec_ld = scene.scene.loads[i]
        want = _declared_force(scene, spec_ld, hyp)
        if want is None:
            continue
        got = -float(np.sum(np.asarray(ld.f0)[1::mesh.dim])) + 0.0        # + 0.0: no '-0 N' 
        if not np.isfinite(got) or abs(got - want) > FORCE_TOLERANCE * abs(want):
            raise SceneCheckError(f"loads[{i}]", f"load {ld.name!r} puts {got:.4g} N on the mesh instead of its "
                                  f"{want:.4g} N: its footprint misses the flat top edge the load acts on "
                                  f"(the top side of the mesh, found by its boundary edges facing up): "
                                  f"check its position and the mesh's top{_level(scene, hyp)}")


def _force_loads(scene: SceneModel, hyp: dict, offset: float, mesh) -> list:
    """The per-point force loads at one offset; a kernel's refusal (a 3D disc covering no part of
    the top face) as the :class:`SceneFault` of the load that caused it."""
    out = []
    for i, ld in enumerate(scene.scene.loads):
        try:
            out += scene.loads_of([ld], hyp, [offset], mesh)
        except SceneFault:
            raise
        except ValueError as exc:          # one load at a time: the message names it
            if mesh.dim == 3 and ld["kind"] == "weight":
                x_c, z_c = scene._load_x(ld, hyp, offset), scene._load_z(ld, hyp)
                R = 0.5e-3 * value(ld["diameter_mm"], hyp)
                share = float(disc_coverage(mesh, [[x_c, z_c]], R)[0])
                raise SceneFault(f"loads[{i}]", f"the disc of load {ld['name']!r} ({2e3 * R:g} mm) at (x, z) = "
                                 f"({1e3 * x_c:.4g}, {1e3 * z_c:.4g}) mm covers {share:.0%} of its area on the "
                                 f"mesh's flat top (its boundary faces facing up; at least "
                                 f"{MIN_DISC_COVERAGE:.0%} needed): move it onto the top") from None
            raise SceneFault(f"loads[{i}]", f"load {ld['name']!r}: {exc}") from None
    return out


def _declared_force(scene: SceneModel, ld: dict, hyp: dict):
    """The total downward force (N) a force load should put on the mesh, None for others."""
    W, H, D = scene._geometry()
    kind = ld["kind"]
    if kind == "weight" and value(ld["model"], hyp) == "pressure":
        p, R = scene._weight_pressure(ld, hyp)
        if scene.dim == 3:
            return value(ld["mass_g"], hyp) * 1e-3 * G
        return p * 2 * R * D
    if kind == "pressure":
        return value(ld["pressure_Pa"], hyp) * 1e-3 * (value(ld["to_x_mm"], hyp) - value(ld["from_x_mm"], hyp)) * D
    return None


def _level(scene: SceneModel, hyp: dict) -> str:
    """' (on the 12 x 5 mesh)' for messages about a chosen mesh level."""
    if not scene.mesh_is_chosen():
        return ""
    return f" (on the {' x '.join(str(int(value(scene.obj[k], hyp))) for k in scene.mesh_keys)} mesh)"


def _at(scene: SceneModel, hyp: dict, ld: dict) -> str:
    """' (at hypothesis lift_time_s = 0.5)' where a load's history or lift is a hypothesis."""
    names = sorted({n for x in [*sum(ld["history"], ()), ld.get("lift_s")] if isinstance(x, Ref) for n in x.names})
    return f" (at hypotheses {', '.join(f'{n} = {hyp[n]!r}' for n in names)})" if names else ""


def check_markers(scene: SceneModel, cases, mesh_hyp, setup=None, compared=None, who="") -> None:
    """Refuse a scene none of whose marker placements (the observation hypotheses' defaults
    and ends) puts every marker on the object, with the message a sweep gives; ``setup``:
    hypothesis values a set-up of trials fixes (held), ``compared`` (n_obs,) bool: its markers."""
    setup = setup or {}
    obs = [scene.hypothesis(n) for n in scene.observation_only if n not in setup]
    base = dict(scene.defaults(), **setup)
    placements = [base] + [dict(base, **{h.name: v}) for h in obs for v in (h.bounds or ()) if v != base[h.name]]
    last = None
    mesh = scene.mesh(dict(cases[0][0], **mesh_hyp))
    for hyp in placements:
        try:
            scene.observation(scene.check(hyp), mesh, compared)
            return
        except ValueError as exc:
            last = exc
    raise SceneCheckError("markers", who + markers_outside(last, len(placements)))


def markers_outside(exc, tried: int) -> str:
    """The message of markers outside the object: the observation's reason, once."""
    return (f"for every one of {tried} marker placements, " if tried > 1 else "") + str(exc)


def check_scene_file(scene: SceneModel) -> list:
    """The check of ``run_sweep.py scenes FILE``. At the hypotheses' defaults (what a sweep that
    varies nothing models) a defect raises :class:`SceneCheckError`, as the sweep would; at the
    ends of a hypothesis' range it is returned as a warning (a sweep that reaches that end is
    refused; one that stays inside is not). Both on the mesh levels a sweep could use; then the
    markers (on the object at some placement, else refused)."""
    cases = scene_cases(scene)
    levels = check_levels(scene, mesh_given=False)
    meshes = {}
    defaults = cases[0][0]
    per_trial = set(scene.per_trial_names())
    # each set-up the trials run: the defaults where some trial takes them, each trial's own
    setups = scene.trial_setups(list(scene.trials), defaults) if per_trial else [({}, list(scene.trials))]
    for vals, ts in setups:
        try:
            check_scene(scene, [(scene.check(dict(defaults, **vals)), 0.0)], levels, meshes)
        except SceneCheckError as exc:
            if not vals:
                raise
            own = scene.trial_hypotheses.get(ts[0])
            raise SceneCheckError(f"trials.{ts[0]}" if own else exc.field,
                                  f"{scene.setup_label(vals, ts)}: {exc}") from None
    warnings = []
    for hyp, offset in cases[1:]:
        if any(hyp[k] != defaults[k] for k in per_trial):
            continue             # a value no trial takes: the trials' own are checked above
        try:
            check_scene(scene, [(hyp, offset)], levels, meshes)
        except SceneCheckError as exc:
            at = ", ".join(f"{k} = {v!r}" for k, v in hyp.items() if v != defaults[k])
            warnings.append(f"at {at} (an end of its range) {exc}; a sweep reaching it is refused")
    labels = scene.labels()
    for vals, ts in setups:
        check_markers(scene, cases, levels[0], vals, np.array([t in ts for t, _ in labels]),
                      f"{scene.setup_label(vals, ts)}: " if vals else "")
    return warnings
