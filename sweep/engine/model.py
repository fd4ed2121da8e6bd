"""From a scene (data) to FE models: what the engine builds for a set of hypothesis values.

:class:`SceneModel` wraps a :class:`sweep.scenes.format.SceneDef` and, for checked
hypothesis values ``hyp``, builds

* ``problem(hyp, offset_mm)``: the :class:`kernels.FEProblem` without the loads that
  differ per point (mesh, supports, indenters as constraints, their schedule);
* ``loads(hyp, offsets_mm, mesh)``: the force loads, one column per point;
* ``observation(hyp, mesh, compared)``: the marker operator (2 n_obs, n_dofs) and the
  mask of markers inside the object (in 3D too: the x and y components, the two the
  marker data and the result files carry);
* ``t_out(hyp)``: the comparison times (s); ``measured()``: (n_states, n_obs, 2) mm.

A 3D scene (``shape = 'box'``) gets a tetrahedral box mesh, the weight as a pressure disc,
a rigid flat punch or a pushed node anywhere on the top face, and the bar as a rigid
cylinder along z whose push depth may vary linearly along it (a lever).

Units: the scene is in mm, g, s; everything handed to ``kernels`` is SI (m, kg, s).
"""
from __future__ import annotations

import dataclasses

import math

import numpy as np

from kernels import (ConstraintGroup, ConstraintSchedule, ConstraintSet, FEProblem, Load, PiecewiseLinear,
                     TriMesh, barycentric, box_mesh, check_mesh, check_tet_mesh, disc_pressure_load, edge_pressure_load, fixed_floor,
                     FollowingDisc, FollowingPressure, interpolation_matrix, point_load, pushed_nodes, rectangle_mesh, rigid_punch,
                     sliding_floor, tet_interpolation_matrix)
from kernels.constraints import _select
from kernels.mesh import SIDE_ANGLE_DEG, SIDE_BAND

from sweep.scenes.format import (Ref, SceneDef, check_mesh_size, read_mesh_file, read_tet_file, scene_from_source,
                                 value)

from . import caches

G = 9.80665          # standard gravity (m/s^2)


class SceneFault(ValueError):
    """A scene that cannot be modelled as given (a support that holds nothing, a punch on fewer
    than two nodes, a weight off the object); ``field`` names the scene file's field to change
    ('supports[0].region', 'loads[1]'). Its text is the reason a point is rejected, and what
    :mod:`sweep.engine.scene_check` reports before any work."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


def mm(x):
    """mm -> m."""
    return np.asarray(x, dtype=np.float64) * 1e-3


def scene_model(source: dict) -> "SceneModel":
    """The SceneModel of a carried scene source, parsed once per process (keyed by digest)."""
    import hashlib
    import json

    key = hashlib.sha256(json.dumps(source, sort_keys=True).encode()).hexdigest()
    return caches.SCENES.get(key, lambda: SceneModel(scene_from_source(source)))


class SceneModel:
    """The engine's view of one scene: hypotheses checked, FE problems built on request."""

    def __init__(self, scene: SceneDef):
        self.scene = scene
        self.digest = scene.digest          # hashed once: cache keys use it per group of points
        self.name = scene.name
        self.doc = scene.doc
        self.title = scene.title
        self.hypotheses = scene.hypotheses
        self.trials = scene.markers.trials
        self.markers = scene.markers.markers
        self.state_names = scene.markers.state_names
        self.obj = scene.obj
        obs = {n for n, places in self._places().items() if places == {"observation"}}
        self.observation_only = tuple(h.name for h in scene.hypotheses if h.name in obs)
        self._mesh_file = None

    def _places(self):
        out = {}
        for h in self.hypotheses:
            out[h.name] = set()
        for o in self.scene.markers.origin:
            if isinstance(o, Ref):
                for n in o.names:
                    out[n].add("observation")

        def walk(x):
            if isinstance(x, Ref):
                for n in x.names:
                    out[n].add("model")
            elif isinstance(x, dict):
                for v in x.values():
                    walk(v)
            elif isinstance(x, (list, tuple)):
                for v in x:
                    walk(v)
        walk(self.obj)
        walk(list(self.scene.supports))
        walk(list(self.scene.loads))
        walk(self.scene.markers.frame_times or ())
        return out

    # -- facts the engine and the analyses ask for --------------------------------------
    @property
    def dim(self) -> int:
        """2 for a plane model, 3 for a box."""
        return 3 if self.obj["shape"] in ("box", "tet_mesh") else 2

    @property
    def mesh_keys(self) -> tuple:
        """The hypotheses that set the mesh's cell counts."""
        return ("nx", "ny", "nz") if self.dim == 3 else ("nx", "ny")

    def level_hyp(self, level) -> dict:
        """Hypothesis values of one mesh level, e.g. {'nx': 24, 'ny': 10}."""
        return dict(zip(self.mesh_keys, (int(a) for a in level)))

    @property
    def reading_step_mm(self) -> float:
        return self.scene.markers.reading_step_mm

    @property
    def resolution_mm(self) -> float:
        return self.scene.markers.resolution_mm

    @property
    def height_mm(self) -> float:
        return self.obj["height_mm"]

    @property
    def width_mm(self) -> float:
        return self.obj["width_mm"]

    def density(self) -> float:
        """Mass density (kg/m^3)."""
        W, H, D = self._geometry()
        if self.obj["density_kg_m3"] is not None:
            return self.obj["density_kg_m3"]
        if self.obj["shape"] in ("rectangle", "box"):
            return self.obj["mass_g"] * 1e-3 / (W * D * H)
        if self.obj["shape"] == "tet_mesh":        # area_mm2 holds the mesh's volume / depth
            return self.obj["mass_g"] * 1e-3 / (self.obj["area_mm2"] * 1e-6 * D)
        return self.obj["mass_g"] * 1e-3 / (self.obj["area_mm2"] * 1e-6 * D)

    @property
    def mesh_levels(self):
        return self.obj.get("mesh_levels")

    def hypothesis(self, name):
        for h in self.hypotheses:
            if h.name == name:
                return h
        raise KeyError(name)

    def defaults(self) -> dict:
        return {h.name: h.default for h in self.hypotheses}

    def check(self, hyp: dict) -> dict:
        """Fill defaults and validate each hypothesis value (ValueError names the field)."""
        known = {h.name for h in self.hypotheses}
        unknown = set(hyp) - known
        if unknown:
            raise ValueError(f"unknown hypotheses for scene {self.name!r}: {sorted(unknown)}; "
                             f"known: {sorted(known)}")
        full = self.defaults()
        full.update(hyp)
        out = {k: self.hypothesis(k).check(v) for k, v in full.items()}
        if self.obj["shape"] in ("rectangle", "box"):     # the mesh's size, before anything is built
            check_mesh_size([value(self.obj[k], out) for k in self.mesh_keys], "hypotheses " + ", ".join(
                self.mesh_keys), ValueError)
        return out

    def labels(self) -> list:
        """(trial, marker) of each observed marker, in observation order."""
        return list(self.scene.markers.labels)

    def published_columns(self) -> list:
        """Marker columns of the scene's published comparison (its trial and markers), [] if none."""
        pub = self.scene.published
        if pub is None:
            return []
        return [c for c, (t, m) in enumerate(self.labels()) if t == pub["trial"] and m in pub["markers"]]

    def measured(self) -> np.ndarray:
        """Measured displacements (n_states, n_obs, 2) in mm, object axes; NaN = no reading."""
        return self.scene.markers.measured_mm.copy()

    def t_out(self, hyp) -> np.ndarray:
        """The marker frames' times (s) (n_states,)."""
        t = self.scene.markers.times(hyp)
        if np.any(np.diff(t) <= 0) or t[0] <= 0:
            raise ValueError(f"frame times {t.tolist()} s must be > 0 and increase")
        return t

    def observed_at(self, times_s) -> "SceneModel":
        """This scene read at ``times_s`` (n_t,) s (> 0, ascending) instead of its frames and force
        readings, with no readings (NaN): what :func:`~sweep.engine.evaluate.evaluate_points`
        simulates to draw a point's path between the frames and before the first one. Its FE
        problems and marker operators are the scene's own (neither depends on when it is read),
        so it keeps the scene's digest and the problems cached under it."""
        import dataclasses

        t = np.asarray(times_s, dtype=np.float64)
        m = self.scene.markers
        markers = dataclasses.replace(m, measured_mm=np.full((t.size,) + m.measured_mm.shape[1:], np.nan),
                                      nominal_times_s=t, frame_times=None,
                                      state_names=tuple(f"sample_{i}" for i in range(t.size)))
        forces = None if self.forces is None else dataclasses.replace(
            self.forces, times_s=t, measured_N=np.full((t.size, len(self.forces.series)), np.nan))
        return SceneModel(dataclasses.replace(self.scene, markers=markers, forces=forces))

    # -- measured forces ([forces]) -------------------------------------------------------
    @property
    def forces(self):
        """The scene's :class:`~sweep.scenes.format.ForceData`, or None."""
        return self.scene.forces

    def force_series(self) -> list:
        """(trial, load name) of each measured force record, in storage order ([] without forces)."""
        return [] if self.forces is None else list(self.forces.series)

    def measured_force(self) -> np.ndarray:
        """(n_force_times, n_series) N, the force pressing into the object; NaN = no reading."""
        return np.zeros((0, 0)) if self.forces is None else self.forces.measured_N.copy()

    def force_times(self) -> np.ndarray:
        """(n_force_times,) s, every time some force record has a reading."""
        return np.zeros(0) if self.forces is None else self.forces.times_s.copy()

    def marker_sigma_mm(self) -> float:
        """A marker displacement's reading error per component (mm): sqrt(2) reading_step_mm /
        sqrt(12), the difference of two readings rounded to the step (the scene's error model, as
        ``verdict`` and ``compare`` take it; on average over the rounding phase also the shared-phase
        model of :mod:`sweep.engine.intervals`)."""
        return float(np.sqrt(2.0) * self.reading_step_mm / np.sqrt(12.0))

    def force_weight(self) -> float:
        """mm per N: a force residual times this is in units of marker reading error (sigma_marker /
        sigma_force), so the summed squares of markers (mm) and weighted forces over sigma_marker^2
        are the chi-square of both; 0 without forces."""
        return 0.0 if self.forces is None else self.marker_sigma_mm() / self.forces.sigma_N

    def reaction_groups(self) -> tuple:
        """The constraint group names whose reactions give the measured loads' forces (sorted loads)."""
        return () if self.forces is None else tuple(reaction_group(ld) for ld in self.forces.loads)

    def simulation_times(self, hyp) -> tuple:
        """(t (n_t,) s, frame rows (n_states,), force rows (n_force_times,)): the times a run outputs
        (the frames' and the force readings', merged) and where each sits in them. A run's output
        at an instant is the value just after it; a force reading at t = 0 is of the rest state
        before any load moves (0: :func:`~sweep.engine.evaluate.evaluate_points` sets it)."""
        frames = self.t_out(hyp)
        if self.forces is None:
            return frames, np.arange(frames.size), np.zeros(0, np.int64)
        t = np.union1d(frames, self.force_times())
        return t, np.searchsorted(t, frames), np.searchsorted(t, self.force_times())

    @staticmethod
    def pressing_force(reaction_N) -> np.ndarray:
        """An indenter's force pressing into the object (N, > 0 pressing) from its group's reaction
        (the force the constraint applies to the body along +y: pressing down on the top is
        negative)."""
        return -np.asarray(reaction_N)

    # -- which points share a problem -------------------------------------------------------
    def offset_is_structural(self, hyp) -> bool:
        """Does the load offset move constraints (so each offset needs its own problem)?"""
        for ld in self.scene.loads:
            if not ld["moves_with_offset"]:
                continue
            if ld["kind"] in ("cylinder", "point_force"):
                return True
            if ld["kind"] == "weight" and value(ld["model"], hyp) in ("punch", "node"):
                return True
        return False

    def plane(self, hyp) -> str:
        """'strain' or 'stress' for hypothesis values ``hyp`` (the scene file's value or hypothesis);
        '3d' for a box."""
        return value(self.obj["plane"], hyp)

    def pattern(self, hyp) -> str:
        return value(self.obj["pattern"], hyp) if "pattern" in self.obj else "mesh file"

    def mesh_is_chosen(self) -> bool:
        """Does the engine choose the mesh (a rectangle whose nx, ny are hypotheses)?"""
        return self.obj["shape"] in ("rectangle", "box") and all(
            isinstance(self.obj[k], Ref) for k in self.mesh_keys)

    def has_force(self, hyp) -> bool:
        """Does any force act (a weight as pressure or punch, a point force, a pressure)? Without,
        the loading is displacement control only."""
        for ld in self.scene.loads:
            if ld["kind"] in ("point_force", "pressure"):
                return True
            if ld["kind"] == "weight" and value(ld["model"], hyp) in ("pressure", "punch"):
                return True
        return False

    def problem_key(self, hyp: dict, offset_mm: float) -> tuple:
        """Points with equal keys share one FE problem (mesh, constraints, factorizations)."""
        key = tuple((k, hyp[k]) for k in sorted(hyp) if k not in self.observation_only)
        return key + ((("offset_mm", float(offset_mm)),) if self.offset_is_structural(hyp) else ())

    # -- geometry ------------------------------------------------------------------------
    def _geometry(self):
        """(W, H, D) (m): D the 2D object's thickness or the box's depth."""
        o = self.obj
        return mm(o["width_mm"]), mm(o["height_mm"]), mm(o["depth_mm"] if self.dim == 3 else o["thickness_mm"])

    def mesh(self, hyp):
        o = self.obj
        if o["shape"] == "tet_mesh":
            if self._mesh_file is None:
                t = read_tet_file(self.scene.source["files"], None, o["mesh_file"])
                self._mesh_file = check_tet_mesh(mm(t.nodes), t.tets)
            return self._mesh_file
        if self.dim == 3:
            W, H, D = self._geometry()
            return box_mesh(W, H, D, *(int(value(o[k], hyp)) for k in self.mesh_keys), value(o["pattern"], hyp))
        if o["shape"] == "rectangle":
            W, H, _ = self._geometry()
            return rectangle_mesh(W, H, int(value(o["nx"], hyp)), int(value(o["ny"], hyp)),
                                  value(o["pattern"], hyp))
        if self._mesh_file is None:
            nodes, tris = read_mesh_file(self.scene.source["files"], None, o["mesh_file"])
            self._mesh_file = check_mesh(mm(nodes), tris)
        return self._mesh_file

    def _load_x(self, ld, hyp, offset_mm):
        """Load centre x (m); ``offset_mm`` scalar or (n,) array."""
        W = self._geometry()[0]
        x = value(ld["x_mm"], hyp)
        off = mm(offset_mm) if ld["moves_with_offset"] else 0.0
        # a centred load keeps the paper scenes' arithmetic W / 2 + offset
        return (W / 2 if x == self.obj["width_mm"] / 2 else mm(x)) + off

    def _weight_pressure(self, ld, hyp):
        """The weight's contact pressure on the 2D slice (Pa) and its radius (m)."""
        W, H, D = self._geometry()
        F = value(ld["mass_g"], hyp) * 1e-3 * G            # N, the weight's total force
        R = mm(value(ld["diameter_mm"], hyp)) / 2
        if value(ld["footprint"], hyp) == "disc" and value(ld["slice"], hyp) == "contact_pressure":
            return F / (math.pi * R**2), R                 # the central slice feels F / (pi R^2)
        return F / (2 * R * D), R                          # F spread over the depth (a strip's own load)

    @staticmethod
    def _profile(ld, hyp, t_place=None):
        pts = [(float(value(t, hyp)), float(value(v, hyp))) for t, v in ld["history"]]
        if t_place is not None and len(pts) == 1 and pts[0][0] == 0.0:
            # a prescribed push cannot start with a jump: ramp over the placing time
            return PiecewiseLinear.ramp_hold(t_place, pts[0][1])
        if "lift_s" in ld and ld["kind"] in ("point_force", "pressure", "weight"):
            tl = float(value(ld["lift_s"], hyp))
            keep = [p for p in pts if p[0] < tl]
            at = [p[1] for p in pts if p[0] == tl]          # a jump at the lift: the value before it
            last = at[0] if at else PiecewiseLinear(tuple(p[0] for p in pts), tuple(p[1] for p in pts))(tl)
            pts = keep + [(tl, last), (tl, 0.0)]
        return PiecewiseLinear(tuple(p[0] for p in pts), tuple(p[1] for p in pts))

    def _support(self, mesh, s, hyp, i=0) -> ConstraintGroup:
        kind = value(s["kind"], hyp)
        nodes = self.region_nodes(mesh, s["region"])
        if nodes.size == 0 and isinstance(s["region"], str):
            raise SceneFault(f"supports[{i}].region", f"the mesh has no flat {s['region']!r} side (no boundary "
                             f"{'edge' if mesh.dim == 2 else 'face'} facing it within {SIDE_ANGLE_DEG:g} degrees and "
                             f"{100 * SIDE_BAND:g} % of the mesh's extent of its bounding box), so the support holds "
                             "nothing: give the mesh a flat side there, or support a box region (2D)")
        if nodes.size == 0:
            lo, hi = 1e3 * mesh.nodes.min(axis=0), 1e3 * mesh.nodes.max(axis=0)
            extent = ", ".join(f"{a} {l:.4g} to {h:.4g}" for a, l, h in zip("xyz", lo, hi))
            raise SceneFault(f"supports[{i}].region", f"support region {_region_text(s['region'])} selects no "
                             f"node of the object ({extent} mm): move the box onto the object")
        if s["region"] == "bottom" and kind == "fixed":
            return fixed_floor(mesh)
        if s["region"] == "bottom" and kind == "sliding":
            return sliding_floor(mesh)
        if kind not in ("pinned", "sliding_x", "sliding_y"):
            raise ValueError(f"support kind {kind!r} is a floor (region 'bottom' only); on region "
                             f"{s['region']} use pinned, sliding_x or sliding_y")
        comps = {"pinned": tuple(range(mesh.dim)), "sliding_x": (1,), "sliding_y": (0,)}[kind]
        if mesh.dim == 3 and kind != "pinned":
            raise ValueError(f"support kind {kind!r} is 2D only; a 3D face takes 'pinned' (or a floor)")
        dofs = np.column_stack([mesh.dim * nodes + c for c in comps]).ravel()
        return ConstraintGroup(f"{kind}_{s['region']}", _select(mesh.n_dofs, dofs), np.zeros(dofs.size))

    @staticmethod
    def region_nodes(mesh, region) -> np.ndarray:
        if isinstance(region, str):
            return mesh.boundary_nodes(region)
        x, y = mesh.nodes[:, 0] * 1e3, mesh.nodes[:, 1] * 1e3
        (x0, x1), (y0, y1) = region["x_mm"], region["y_mm"]
        tol = 1e-9 * float(np.ptp(mesh.nodes)) * 1e3
        return np.flatnonzero((x >= x0 - tol) & (x <= x1 + tol) & (y >= y0 - tol) & (y <= y1 + tol))

    def problem(self, hyp, offset_mm=0.0) -> FEProblem:
        """The FE problem of ``hyp`` at one load offset, without the per-point force loads."""
        W, H, D = self._geometry()
        mesh = self.mesh(hyp)
        sched, loads = self.constraints(hyp, offset_mm, mesh)
        return FEProblem(mesh, None if mesh.dim == 3 else D, self.density(), sched, loads)

    def constraints(self, hyp, offset_mm, mesh):
        """(ConstraintSchedule, [Load]) of ``hyp`` at one load offset on ``mesh``: the supports and
        indenters as constraints, switched off at their lift times, and the forces that move with
        the constraints (a punch's weight, point forces). Raises :class:`SceneFault` naming the
        field of a support or load that cannot act on this mesh."""
        W, H, D = self._geometry()
        supports = [self._support(mesh, s, hyp, i) for i, s in enumerate(self.scene.supports)]
        always, lifted, loads = [], [], []
        top = mesh.boundary_nodes("top")
        xt = mesh.nodes[top, 0]
        # 3D: distance of each top node from a load's centre line (x) or centre (x, z)
        zt = mesh.nodes[top, 2] if mesh.dim == 3 else None
        for i, ld in enumerate(self.scene.loads):
            kind = ld["kind"]
            if kind == "weight":
                model = value(ld["model"], hyp)
                if model == "pressure":
                    continue                                    # a per-point force: loads()
                p, R = self._weight_pressure(ld, hyp)
                x_c = self._load_x(ld, hyp, offset_mm)
                self._check_on_object(ld, x_c, R, self._load_z(ld, hyp), i)
                if mesh.dim == 3:
                    r2 = (xt - x_c) ** 2 + (zt - self._load_z(ld, hyp)) ** 2
                    under = r2 <= (R + 1e-9 * W) ** 2
                else:
                    r2 = (xt - x_c) ** 2
                    under = np.abs(xt - x_c) <= R + 1e-9 * W
                if model == "punch":
                    contact = top[under]
                    if contact.size < 2:
                        raise SceneFault(f"loads[{i}]", f"the punch of load {ld['name']!r} ({2e3 * R:g} mm wide) "
                                         f"covers {contact.size} top node{'s' * (contact.size != 1)} of the "
                                         f"mesh ({_spacing(mesh, top)}); it needs at least 2: widen it "
                                         "(diameter_mm) or give finer mesh cells")
                    groups = [dataclasses.replace(rigid_punch(mesh, contact), name=reaction_group(ld["name"]))]
                    F = p * np.pi * R**2 if mesh.dim == 3 else p * 2 * R * D
                    loads.append(Load(ld["name"], point_load(mesh, contact[0], -F), self._profile(ld, hyp)))
                else:   # 'node': the paper's single pushed node, pushed while the weight is set down
                    node = top[np.argmin(r2)]
                    groups = [dataclasses.replace(pushed_nodes(mesh, [node], -mm(value(ld["push_depth_mm"], hyp)),
                                                               self._profile(ld, hyp, t_place=ld["place_s"])),
                                                  name=reaction_group(ld["name"]))]
            elif kind == "cylinder":
                R = mm(value(ld["diameter_mm"], hyp)) / 2
                d = mm(value(ld["depth_mm"], hyp))
                xb = self._cylinder_x(ld, hyp, offset_mm)
                if mesh.dim == 3:
                    d = d * self._lever(ld, hyp, zt)          # the push depth along the bar
                # frictionless rigid cylinder: top nodes that the undeformed surface would
                # penetrate follow its lower surface (contact set fixed at full depth)
                gap = R - np.sqrt(np.maximum(R**2 - (xt - xb) ** 2, 0.0))
                inside = (np.abs(xt - xb) < R) & (gap < d)
                if mesh.dim == 3:
                    d = d[inside]
                contact = top[inside]
                if contact.size == 0:
                    raise SceneFault(f"loads[{i}]", f"the cylinder of load {ld['name']!r} ({2e3 * R:g} mm, "
                                     f"pushed {value(ld['depth_mm'], hyp):g} mm deep) touches no top node of the mesh "
                                     f"({_spacing(mesh, top)}): push it deeper (depth_mm), make it wider "
                                     "(diameter_mm) or give finer mesh cells")
                # named for its load: the force a load cell reads on it is this group's reaction
                groups = [dataclasses.replace(pushed_nodes(mesh, contact, -(d - gap[inside]), self._profile(ld, hyp)),
                                              name=reaction_group(ld["name"]))]
            elif kind == "point_force":
                x = self._load_x(ld, hyp, offset_mm) if ld["moves_with_offset"] else mm(value(ld["x_mm"], hyp))
                y = mm(value(ld["y_mm"], hyp))
                node = int(np.argmin((mesh.nodes[:, 0] - x) ** 2 + (mesh.nodes[:, 1] - y) ** 2))
                f = point_load(mesh, node, value(ld["fx_N"], hyp), "x") + \
                    point_load(mesh, node, value(ld["fy_N"], hyp), "y")
                loads.append(Load(ld["name"], f, self._profile(ld, hyp)))
                continue
            else:
                continue                                        # pressure: loads()
            (lifted if "lift_s" in ld else always).append((ld, groups))
        base = supports + [g for _, gs in always for g in gs]
        if not lifted:
            sched = ConstraintSchedule.always(*(base + [g for _, gs in lifted for g in gs]))
        else:
            # each indenter is removed (the surface set free) at its lift time
            times = sorted({float(value(ld["lift_s"], hyp)) for ld, _ in lifted})
            phases = []
            for k, t0 in enumerate([0.0] + times):
                on = [g for ld, gs in lifted if float(value(ld["lift_s"], hyp)) > t0 for g in gs]
                phases.append((t0, ConstraintSet(tuple(base + on))))
            sched = ConstraintSchedule(tuple(phases))
        return sched, loads

    def _load_z(self, ld, hyp):
        """A 3D weight's centre z (m); None in 2D."""
        return mm(value(ld["z_mm"], hyp)) if self.dim == 3 else None

    def _lever(self, ld, hyp, z):
        """A 3D bar's push depth along z as a fraction of its depth_mm (n,): 1 everywhere without
        a fixed end; else linear from 0 at the fulcrum, pivot_beyond_mm outside the fixed end's
        face, to 1 at the opposite face (the pushed end), and 0 beyond the fulcrum (lifted off)."""
        end = value(ld["fixed_end"], hyp)
        if end == "none":
            return np.ones_like(z)
        D = self._geometry()[2]
        g = mm(value(ld["pivot_beyond_mm"], hyp))
        z_f, z_p = (-g, D) if end == "front" else (D + g, 0.0)
        return np.clip((z - z_f) / (z_p - z_f), 0.0, None)

    def _check_on_object(self, ld, x_c, R, z_c=None, i=None):
        """:class:`SceneFault` where a weight's footprint (centre x_c (and z_c in 3D), radius R, m)
        leaves the object; ``i`` the load's index in the scene file."""
        W, _, D = self._geometry()
        x_c = np.atleast_1d(x_c)
        if i is None:
            i = next(k for k, other in enumerate(self.scene.loads) if other is ld)
        if np.any(x_c - R < -1e-9 * W) or np.any(x_c + R > W * (1 + 1e-9)):
            raise SceneFault(f"loads[{i}].x_mm", f"load {ld['name']!r} ({2e3 * R:g} mm) centred at "
                             f"{1e3 * float(x_c[np.argmax(np.abs(x_c - W / 2))]):.4g} mm overhangs the "
                             f"{1e3 * W:g} mm object")
        if z_c is not None and (z_c - R < -1e-9 * D or z_c + R > D * (1 + 1e-9)):
            raise SceneFault(f"loads[{i}].z_mm", f"load {ld['name']!r} ({2e3 * R:g} mm) centred at z = "
                             f"{1e3 * z_c:.4g} mm overhangs the object's {1e3 * D:g} mm depth")

    def _cylinder_x(self, ld, hyp, offset_mm):
        x = mm(value(ld["x_mm"], hyp) + (offset_mm if ld["moves_with_offset"] else 0.0))
        return x

    def loads(self, hyp, offsets_mm, mesh) -> list:
        """Force loads that differ per point: one column per offset in ``offsets_mm`` (n,)."""
        return self.loads_of(self.scene.loads, hyp, offsets_mm, mesh)

    def loads_of(self, scene_loads, hyp, offsets_mm, mesh) -> list:
        """:meth:`loads` of some of the scene's loads (``scene_loads``: its load dicts)."""
        W, H, D = self._geometry()
        out = []
        offs = np.atleast_1d(np.asarray(offsets_mm, dtype=np.float64))
        for ld in scene_loads:
            if ld["kind"] == "weight" and value(ld["model"], hyp) == "pressure":
                p, R = self._weight_pressure(ld, hyp)
                x_c = self._load_x(ld, hyp, offs) * np.ones(offs.size)
                self._check_on_object(ld, x_c, R, self._load_z(ld, hyp))
                if mesh.dim == 3:
                    # the whole weight on its disc: F / (pi R^2) over the disc; finite strain keeps the disc
                    # where it is in space, on the deformed top
                    F = value(ld["mass_g"], hyp) * 1e-3 * G
                    C = np.column_stack([x_c, np.full(offs.size, self._load_z(ld, hyp))])
                    out.append(Load(ld["name"], disc_pressure_load(mesh, C, R, F / (math.pi * R**2)),
                                    self._profile(ld, hyp),
                                    FollowingDisc(C, R, np.full(offs.size, F / (math.pi * R**2)))))
                    continue
                # finite strain keeps the weight's pressure on the chord under it in space (the deformed
                # contact); small strain reads f0 alone
                out.append(Load(ld["name"], edge_pressure_load(mesh, D, x_c - R, x_c + R, p)
                                .reshape(mesh.n_dofs, -1), self._profile(ld, hyp),
                                FollowingPressure(D, x_c - R, x_c + R, np.full(offs.size, p))))
            elif ld["kind"] == "pressure":
                sh = mm(offs) if ld["moves_with_offset"] else np.zeros(offs.size)
                x0 = mm(value(ld["from_x_mm"], hyp)) + sh
                x1 = mm(value(ld["to_x_mm"], hyp)) + sh
                out.append(Load(ld["name"], edge_pressure_load(mesh, D, x0, x1, value(ld["pressure_Pa"], hyp))
                                .reshape(mesh.n_dofs, -1), self._profile(ld, hyp)))
        return out

    # -- each trial's own set-up ([trials.N]) ---------------------------------------------
    @property
    def trial_hypotheses(self) -> dict:
        """{trial: {hypothesis: value}}: what each trial fixed for itself, held in its runs."""
        return self.scene.trial_hypotheses

    def per_trial_names(self) -> list:
        """The hypotheses some trial fixes for itself, sorted."""
        return sorted({n for v in self.scene.trial_hypotheses.values() for n in v})

    def trial_setups(self, trials, hyp: dict) -> list:
        """[(values {hypothesis: value}, [trials])]: ``trials`` grouped by their own set-up, each
        per-trial hypothesis at the trial's value or, for a trial that gives none, ``hyp``'s (the
        hypothesis' default where ``hyp`` has none)."""
        names = self.per_trial_names()
        groups = {}
        for t in trials:
            own = self.scene.trial_hypotheses.get(t, {})
            vals = {n: own[n] if n in own else hyp.get(n, self.hypothesis(n).default) for n in names}
            groups.setdefault(tuple(sorted(vals.items())), (vals, []))[1].append(t)
        return list(groups.values())

    def trial_axes(self, trials, hyp: dict) -> dict:
        """{hypothesis: sorted distinct values} over the set-ups of ``trials``: the axes the plan's
        checks (scene physics, mesh, form, path, step) cover besides the grid's, so that every
        trial's own set-up is checked as a grid value would be."""
        out = {}
        for vals, _ in self.trial_setups(trials, hyp):
            for k, v in vals.items():
                out.setdefault(k, set()).add(v)
        return {k: sorted(v) for k, v in out.items()}

    def setup_label(self, vals: dict, trials) -> str:
        """How messages name a set-up: "trial 2's own set-up ([trials.2]: weight_x_mm = 47.0)",
        or "trial 3 (no [trials.3]: the defaults weight_x_mm = 37.5)"."""
        own = [t for t in trials if self.scene.trial_hypotheses.get(t)]
        ts = ", ".join(map(str, trials))
        text = ", ".join(f"{k} = {v!r}" for k, v in vals.items())
        plural = "s" if len(trials) > 1 else ""
        if own:
            return f"trial{plural} {ts}'s own set-up ([trials.{own[0]}]: {text})"
        return f"trial{plural} {ts} (no [trials.N] of {'their' if plural else 'its'} own: the defaults {text})"

    def initial_positions_mm(self, hyp: dict) -> np.ndarray:
        """Initial marker positions in the object frame (mm), (n_obs, 2) (x, y in 3D too), each
        trial's at its own set-up's hypothesis values (a marker origin it fixed)."""
        pos = self.scene.markers.to_object(hyp)
        labels = self.labels()
        for t, own in self.scene.trial_hypotheses.items():
            rows = [c for c, (tt, _) in enumerate(labels) if tt == t]
            pos[rows] = self.scene.markers.to_object(dict(hyp, **own))[rows]
        return pos

    # -- markers ------------------------------------------------------------------------
    def marker_positions(self, hyp) -> np.ndarray:
        """Initial marker positions in the object frame (m), (n_obs, 2), or (n_obs, 3) in 3D."""
        if self.dim == 3:
            return mm(self.scene.markers.to_object_3d(hyp))
        return mm(self.scene.markers.to_object(hyp))

    def observation(self, hyp, mesh, compared=None):
        """(operator (2 n_obs, n_dofs) sparse, inside (n_obs,) bool).

        Markers outside the object get zero rows and ``inside`` False; a compared
        marker (``compared``: (n_obs,) bool, default all) outside raises ValueError
        naming it.
        """
        pts = self.marker_positions(hyp)
        W, H, _ = self._geometry()
        labels = self.labels()
        compared = np.ones(len(labels), bool) if compared is None else np.asarray(compared, bool)
        raw = pts
        if self.obj["shape"] in ("rectangle", "box"):
            tol = 1e-12
            size = np.array([W, H, self._geometry()[2]][:pts.shape[1]])
            inside = np.all((pts >= -tol * size) & (pts <= size * (1 + tol)), axis=1)
            pts = np.clip(pts, 0.0, size)       # markers on the surface, within round-off
        else:
            from kernels.mesh import locate_points
            locate = locate_points if mesh.dim == 2 else barycentric
            inside = np.ones(len(pts), bool)
            for i, q in enumerate(pts):
                try:
                    locate(mesh, q[None])
                except ValueError:
                    inside[i] = False
        bad = np.flatnonzero(~inside & compared)
        if bad.size:
            where = ", ".join(f"trial {labels[i][0]} marker {labels[i][1]} at ({1e3 * raw[i, 0]:.1f}, "
                              f"{1e3 * raw[i, 1]:.1f}) mm" for i in bad[:4])
            hs = {n: hyp[n] for n in self.observation_only}
            raise ValueError(f"markers outside the object ({where}; the image origin and axes are "
                             f"set by markers.origin_x_mm, origin_y_mm, x_axis, y_axis"
                             + (f", here with {hs})" if hs else ")"))
        interp = interpolation_matrix if mesh.dim == 2 else \
            (lambda m, q: tet_interpolation_matrix(m, q, components=(0, 1)))
        if inside.all():
            return interp(mesh, pts), inside
        import scipy.sparse as sp
        P = interp(mesh, np.where(inside[:, None], pts, pts[np.flatnonzero(inside)[0]]))
        keep = sp.diags(np.repeat(inside.astype(float), 2))
        return (keep @ P).tocsr(), inside


def reaction_group(load_name: str) -> str:
    """The constraint group name of an indenter (its reaction is the force on it)."""
    return f"load {load_name}"


def _region_text(region) -> str:
    """A support region as the scene file gives it (a side, or a box in mm)."""
    if isinstance(region, str):
        return repr(region)
    return "{" + ", ".join(f"{k} = [{a:g}, {b:g}]" for k, (a, b) in region.items()) + "}"


def _spacing(mesh, top) -> str:
    """The spacing of the top nodes, for messages: '12 top nodes, 5 mm apart'."""
    x = np.sort(1e3 * mesh.nodes[top, 0])
    gaps = np.diff(x)
    return f"{x.size} top nodes, up to {gaps.max():.3g} mm apart" if gaps.size else f"{x.size} top node"


def strain_keywords(model: str, kinematics: str = "small", hyperelastic: str = "neo_hookean") -> dict:
    """``kernels.simulate``'s kinematics keywords for a sweep of ``model``: none in small strain; in finite
    strain the spec's ``hyperelastic`` law: the elastic model's, or the viscous models' springs (their rate
    laws on (E, S) driven by a neo-Hookean or St. Venant-Kirchhoff stress, docs/three_element_model.md §5)."""
    if kinematics != "finite":
        return {}
    return dict(kinematics="finite", hyperelastic=hyperelastic)


def finite_law(model: str, hyperelastic: str = "neo_hookean") -> str:
    """The finite-strain law of a sweep of ``model`` in words (stored in its plan's reasons: a law that changes
    makes a different sweep, never one resumed into another)."""
    spring = "neo-Hookean" if hyperelastic == "neo_hookean" else "St. Venant-Kirchhoff"
    return spring if model == "elastic" else f"the {model.replace('_', '-')} rate laws on (E, S), {spring} springs"


def plane_stress_equivalent(E, nu):
    """Plane-strain constants that reproduce plane stress: E* = E (1 + 2 nu)/(1 + nu)^2, nu* = nu/(1 + nu).

    Applies to a viscosity and its Poisson ratio in the same way.
    """
    E = np.asarray(E, dtype=np.float64)
    nu = np.asarray(nu, dtype=np.float64)
    return E * (1 + 2 * nu) / (1 + nu) ** 2, nu / (1 + nu)


def shipped(name: str) -> SceneModel:
    """The SceneModel of a shipped scene file ('ultrasonic', 'mr_bar', ...)."""
    from sweep.scenes import load_scene

    return scene_model(load_scene(name).source)
