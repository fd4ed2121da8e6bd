"""The seed paper's marker experiments as data: every assumption a named hypothesis.

Units at this boundary: the seed data and every length a user types are in mm,
masses in g, times in s, moduli in Pa, viscosities in Pa s. Inside, everything is
SI (m, kg, s): :func:`mm` converts. Marker displacements come back in mm.

A scene has fixed facts (the paper's), hypotheses (what the paper leaves open:
each with a default, an allowed range or set of choices, and a one-line reason),
and ``build(hyp, offsets_mm, nu)`` which returns the FE problem, the marker
observation operator and the measured displacements.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from importlib import resources

import numpy as np

from kernels import (ConstraintSchedule, ConstraintSet, FEProblem, Load, PiecewiseLinear,
                     edge_pressure_load, fixed_floor, interpolation_matrix, point_load,
                     pushed_nodes, rectangle_mesh, rigid_punch, sliding_floor)

G = 9.80665          # standard gravity (m/s^2)


def mm(x):
    """mm -> m."""
    return np.asarray(x, dtype=np.float64) * 1e-3


@dataclass(frozen=True)
class Hypothesis:
    """One thing the paper does not say: a default and what is allowed."""

    name: str
    default: object
    doc: str
    unit: str = ""
    bounds: tuple | None = None      # numeric: (lo, hi) inclusive
    choices: tuple | None = None     # categorical

    def check(self, value):
        if self.choices is not None:
            if value not in self.choices:
                raise ValueError(f"hypothesis {self.name!r} must be one of {self.choices}, got {value!r}")
            return value
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"hypothesis {self.name!r} must be a number ({self.unit}), got {value!r}")
        lo, hi = self.bounds
        if not (math.isfinite(v) and lo <= v <= hi):
            raise ValueError(f"hypothesis {self.name!r} = {v} {self.unit} outside the allowed range "
                             f"[{lo}, {hi}]")
        return v


def _read_csv(name):
    text = resources.files("sweep.scenes").joinpath("data", name).read_text()
    rows = [r for r in csv.reader(line for line in text.splitlines() if not line.startswith("#"))]
    head, body = rows[0], rows[1:]
    return [dict(zip(head, r)) for r in body]


def ultrasonic_markers():
    """Table I: {trial: (initial (5, 2), deformed (5, 2))} in mm, image frame (origin marker 3 of trial 1)."""
    out = {}
    for r in _read_csv("ultrasonic_markers.csv"):
        t = int(r["trial"])
        out.setdefault(t, ([], []))
        out[t][0].append((float(r["x_initial"]), float(r["y_initial"])))
        out[t][1].append((float(r["x_deformed"]), float(r["y_deformed"])))
    return {t: (np.array(a), np.array(b)) for t, (a, b) in out.items()}


def mr_markers():
    """Table II: (initial, deformed, stationary), each (9, 3) in mm (x, y, z)."""
    rows = _read_csv("mr_markers.csv")
    get = lambda s: np.array([[float(r[f"{c}_{s}"]) for c in "xyz"] for r in rows])
    return get("initial"), get("deformed"), get("stationary")


def paper_reported_errors():
    """The paper's Section V-d errors: {(trial, marker): (|ex|, |ey|)} in mm."""
    return {(int(r["trial"]), int(r["marker"])): (float(r["abs_error_x"]), float(r["abs_error_y"]))
            for r in _read_csv("paper_reported.csv")}


@dataclass(frozen=True)
class Scene:
    """A marker experiment: facts, hypotheses, and how to build its FE model.

    Subclasses implement, for a checked hypothesis dict ``hyp``:

    * ``problem(hyp, offset_mm)`` -> FEProblem without the offset-dependent loads
      (``offset_mm`` only matters where the offset moves constraints, see
      :meth:`offset_is_structural`);
    * ``loads(hyp, offsets_mm, mesh)`` -> list of Load with f0 (n_dofs, n_points);
    * ``observation(hyp, mesh)`` -> sparse (2 n_markers_total, n_dofs) marker operator;
    * ``t_out(hyp)`` -> (n_states,) comparison times (s);
    * ``measured()`` -> (n_states, n_markers_total, 2) measured displacements (mm).
    """

    name: str
    doc: str
    facts: dict
    hypotheses: tuple
    trials: tuple
    n_markers: int
    state_names: tuple
    #: hypotheses that only move the markers, not the FE problem: one simulation serves all
    observation_only: tuple = field(default=())

    def hypothesis(self, name) -> Hypothesis:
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
        return {k: self.hypothesis(k).check(v) for k, v in full.items()}

    def labels(self) -> list:
        """(trial, marker) of each observed marker, in observation order."""
        return [(t, m) for t in self.trials for m in range(1, self.n_markers + 1)]

    def problem_key(self, hyp: dict, offset_mm: float) -> tuple:
        """Points with equal keys share one FE problem (mesh, constraints, factorizations)."""
        key = tuple((k, hyp[k]) for k in sorted(hyp) if k not in self.observation_only)
        return key + ((("offset_mm", float(offset_mm)),) if self.offset_is_structural(hyp) else ())

    def offset_is_structural(self, hyp) -> bool:
        raise NotImplementedError


class UltrasonicWeightScene(Scene):
    """Section III: a 500 g, 40 mm cylinder put on the centre of a 75 x 75 x 30 mm, 200 g agar
    block at t = 0 and left there; markers photographed 6 s later (Table I, two trials).

    2D cross-section through the markers' plane (the block's central plane), of
    thickness the block depth.
    """

    def offset_is_structural(self, hyp):
        return hyp["load_model"] in ("punch", "node")

    def _geometry(self):
        f = self.facts
        return mm(f["width_mm"]), mm(f["height_mm"]), mm(f["depth_mm"])

    def _pressure(self, hyp):
        """Contact pressure on the 2D slice (Pa) and the weight's radius (m)."""
        f = self.facts
        W, H, D = self._geometry()
        F = f["weight_mass_g"] * 1e-3 * G            # N, the weight's total force
        R = mm(f["weight_diameter_mm"]) / 2
        if hyp["load_2d"] == "contact_pressure":     # the central slice feels F / (pi R^2)
            return F / (math.pi * R**2), R
        return F / (2 * R * D), R                    # 'depth_average': F spread over the depth

    def problem(self, hyp, offset_mm=0.0) -> FEProblem:
        f = self.facts
        W, H, D = self._geometry()
        rho = f["block_mass_g"] * 1e-3 / (W * D * H)
        mesh = rectangle_mesh(W, H, int(hyp["nx"]), int(hyp["ny"]), hyp["pattern"])
        floor = fixed_floor(mesh) if hyp["floor"] == "fixed" else sliding_floor(mesh)
        p, R = self._pressure(hyp)
        x_c = W / 2 + mm(offset_mm)
        top = mesh.boundary_nodes("top")
        xt = mesh.nodes[top, 0]
        if hyp["load_model"] == "pressure":
            return FEProblem(mesh, D, rho, ConstraintSchedule.always(floor))
        if hyp["load_model"] == "punch":
            contact = top[np.abs(xt - x_c) <= R + 1e-9 * W]
            if contact.size < 2:
                raise ValueError("the punch covers fewer than 2 top nodes: refine the mesh")
            sched = ConstraintSchedule.always(floor, rigid_punch(mesh, contact))
            return FEProblem(mesh, D, rho, sched, [Load("weight", point_load(mesh, contact[0], -p * 2 * R * D))])
        # 'node': the paper's single pushed node, pushed over the time it takes to set the
        # weight down so that the start is consistent
        node = top[np.argmin(np.abs(xt - x_c))]
        push = pushed_nodes(mesh, [node], -mm(hyp["push_depth_mm"]), PiecewiseLinear.ramp_hold(f["t_place_s"]))
        return FEProblem(mesh, D, rho, ConstraintSchedule.always(floor, push))

    def loads(self, hyp, offsets_mm, mesh) -> list:
        if hyp["load_model"] != "pressure":
            return []
        W, H, D = self._geometry()
        p, R = self._pressure(hyp)
        x_c = W / 2 + mm(np.atleast_1d(offsets_mm))
        return [Load("weight", edge_pressure_load(mesh, D, x_c - R, x_c + R, p).reshape(mesh.n_dofs, -1))]

    def marker_positions(self, hyp) -> np.ndarray:
        """Initial marker positions in the block frame (m), (n_markers_total, 2)."""
        W, H, D = self._geometry()
        markers = ultrasonic_markers()
        pos = np.vstack([markers[t][0] for t in self.trials])
        pts = np.column_stack([W / 2 + mm(pos[:, 0] + hyp["marker_x_mm"]),
                               mm(pos[:, 1] + hyp["marker_height_mm"])])
        inside = (pts[:, 0] > 0) & (pts[:, 0] < W) & (pts[:, 1] > 0) & (pts[:, 1] < H)
        if not inside.all():
            bad = [self.labels()[i] for i in np.flatnonzero(~inside)]
            raise ValueError(f"markers (trial, marker) {bad} fall outside the block with "
                             f"marker_height_mm = {hyp['marker_height_mm']}, marker_x_mm = {hyp['marker_x_mm']}")
        return pts

    def observation(self, hyp, mesh):
        return interpolation_matrix(mesh, self.marker_positions(hyp))

    def t_out(self, hyp):
        return np.array([self.facts["t_photo_s"]])

    def measured(self):
        markers = ultrasonic_markers()
        return np.vstack([markers[t][1] - markers[t][0] for t in self.trials])[None]


ULTRASONIC = UltrasonicWeightScene(
    name="ultrasonic",
    doc=UltrasonicWeightScene.__doc__,
    facts=dict(width_mm=75.0, height_mm=30.0, depth_mm=75.0, block_mass_g=200.0,
               weight_mass_g=500.0, weight_diameter_mm=40.0, t_photo_s=6.0,
               # Table I's values are read at 0.5 mm steps
               reading_step_mm=0.5,
               # ours: forces act as a step at t = 0; a prescribed push ramps over 0.1 s
               t_place_s=0.1,
               # mesh levels the engine chooses from (sweep/choices.py), 6.25 mm down to 0.39 mm
               mesh_levels=((12, 5), (24, 10), (48, 20), (96, 40), (192, 80))),
    hypotheses=(
        Hypothesis("floor", "sliding", "floor condition: the block stands on a wet probe/plate "
                   "(sliding) or is glued to it (fixed)", choices=("sliding", "fixed")),
        Hypothesis("load_model", "pressure", "the weight as a uniform pressure over its 40 mm chord, a "
                   "rigid flat punch of that width, or the paper's single pushed node",
                   choices=("pressure", "punch", "node")),
        Hypothesis("load_2d", "contact_pressure", "the 3D weight on a 2D slice: the central slice feels "
                   "the contact pressure F / (pi R^2), or F is spread over the block depth F / (2R D)",
                   choices=("contact_pressure", "depth_average")),
        Hypothesis("push_depth_mm", 5.0, "push depth of the 'node' load model (the paper gives none)",
                   "mm", (0.1, 15.0)),
        Hypothesis("plane", "strain", "plane strain (a slice of the 75 mm deep block) or plane stress",
                   choices=("strain", "stress")),
        Hypothesis("nx", 24, "mesh cells along the width", "", (4, 400)),
        Hypothesis("ny", 10, "mesh cells along the height", "", (2, 160)),
        Hypothesis("pattern", "union_jack", "triangulation (union_jack is mirror-symmetric)",
                   choices=("union_jack", "right")),
        Hypothesis("marker_height_mm", 10.0, "height of the image origin (marker 3 of trial 1) above the "
                   "floor; the paper shows markers near the probe but gives no height", "mm", (1.0, 29.0)),
        Hypothesis("marker_x_mm", 0.0, "horizontal position of the image origin relative to the block "
                   "centre (the paper says the markers lie along the centre line)", "mm", (-20.0, 20.0)),
    ),
    trials=(1, 2),
    n_markers=5,
    state_names=("deformed_6s",),
    observation_only=("marker_height_mm", "marker_x_mm"),
)


class MRBarScene(Scene):
    """Section IV: a 55 x 55 x 25 mm agar block on a 2 mm acrylic plate, pushed down by a
    20 mm acrylic bar lying along z on its top, then released (Table II: initial, deformed,
    stationary). The bar runs along z, so a plane-strain x-y section is the model; the
    markers' z is ignored. The acrylic plate is ~1e5 times stiffer than agar: a fixed floor.
    """

    def offset_is_structural(self, hyp):
        return True      # the bar's contact nodes move with it

    def _geometry(self):
        f = self.facts
        return mm(f["width_mm"]), mm(f["height_mm"]), mm(f["depth_mm"])

    def problem(self, hyp, offset_mm=0.0) -> FEProblem:
        f = self.facts
        W, H, D = self._geometry()
        mesh = rectangle_mesh(W, H, int(hyp["nx"]), int(hyp["ny"]), hyp["pattern"])
        R = mm(f["bar_diameter_mm"]) / 2
        d = mm(hyp["push_depth_mm"])
        xb = mm(hyp["bar_x_mm"] + offset_mm)
        top = mesh.boundary_nodes("top")
        xt = mesh.nodes[top, 0]
        # frictionless rigid cylinder: top nodes that the undeformed surface would penetrate
        # follow its lower surface (contact set fixed at full depth)
        gap = R - np.sqrt(np.maximum(R**2 - (xt - xb) ** 2, 0.0))
        inside = (np.abs(xt - xb) < R) & (gap < d)
        contact = top[inside]
        if contact.size == 0:
            raise ValueError("the bar touches no top node: increase push_depth_mm or refine the mesh")
        push = pushed_nodes(mesh, contact, -(d - gap[inside]), PiecewiseLinear.ramp_hold(f["t_push_s"]))
        floor = fixed_floor(mesh)
        sched = ConstraintSchedule(((0.0, ConstraintSet((floor, push))),
                                    (self._t_release(hyp), ConstraintSet((floor,)))))
        return FEProblem(mesh, D, f["density"], sched)

    def _t_release(self, hyp):
        # the bar is lifted right after the deformed image: 1 ms later, so that the image
        # (outputs are taken after any switch at their instant) still sees the bar
        return self.facts["t_push_s"] + hyp["t_hold_s"] + 1e-3

    def loads(self, hyp, offsets_mm, mesh) -> list:
        return []

    def marker_positions(self, hyp):
        W, H, D = self._geometry()
        ini = mr_markers()[0]
        y0 = hyp["agar_bottom_y_mm"]
        pts = np.column_stack([mm(ini[:, 0]), mm(ini[:, 1] - y0)])
        ok = (pts[:, 0] >= 0) & (pts[:, 0] <= W) & (pts[:, 1] >= 0) & (pts[:, 1] <= H * (1 + 1e-12))
        if not ok.all():
            raise ValueError(f"MR markers {list(np.flatnonzero(~ok) + 1)} fall outside the agar with "
                             f"agar_bottom_y_mm = {y0}")
        return np.minimum(pts, [W, H])

    def observation(self, hyp, mesh):
        return interpolation_matrix(mesh, self.marker_positions(hyp))

    def t_out(self, hyp):
        return np.array([self.facts["t_push_s"] + hyp["t_hold_s"],
                         self._t_release(hyp) + hyp["t_relax_s"]])

    def measured(self):
        ini, dfm, sta = mr_markers()
        return np.stack([dfm[:, :2] - ini[:, :2], sta[:, :2] - ini[:, :2]])


MR_BAR = MRBarScene(
    name="mr_bar",
    doc=MRBarScene.__doc__,
    facts=dict(width_mm=55.0, height_mm=25.0, depth_mm=55.0, bar_diameter_mm=20.0,
               # Table II's coordinates are whole mm; the 3D images have a 2 mm slice interval
               # and the markers are 2 mm plastic beads
               reading_step_mm=1.0, slice_interval_mm=2.0, bead_diameter_mm=2.0,
               # ours: agar's density is that of water within a few per cent
               density=1050.0,
               # ours: the bar is pushed down over 1 s
               t_push_s=1.0,
               mesh_levels=((11, 5), (22, 10), (44, 20), (88, 40), (176, 80))),
    hypotheses=(
        Hypothesis("push_depth_mm", 2.0, "how far the bar was pushed below the top surface (marker 5 "
                   "under it moved 2 mm down)", "mm", (0.1, 10.0)),
        Hypothesis("bar_x_mm", 25.0, "bar axis x (marker 5, under the bar, is at x = 25)", "mm", (10.0, 45.0)),
        Hypothesis("t_hold_s", 60.0, "time from the push to the deformed 3D image (the paper: 'enough "
                   "time intervals')", "s", (1.0, 3600.0)),
        Hypothesis("t_relax_s", 60.0, "time from the release to the stationary image", "s", (1.0, 3600.0)),
        Hypothesis("nx", 22, "mesh cells along the width", "", (4, 400)),
        Hypothesis("ny", 10, "mesh cells along the height", "", (2, 160)),
        Hypothesis("pattern", "union_jack", "triangulation", choices=("union_jack", "right")),
        Hypothesis("agar_bottom_y_mm", 2.0, "y of the agar's bottom in Table II's frame (the 2 mm plate "
                   "below it; marker 7 at y = 27 then sits on the top surface)", "mm", (0.0, 4.0)),
    ),
    trials=(0,),
    n_markers=9,
    state_names=("deformed", "stationary"),
    observation_only=("agar_bottom_y_mm",),
)

SCENES = {s.name: s for s in (ULTRASONIC, MR_BAR)}


def plane_stress_equivalent(E, nu):
    """Plane-strain constants that reproduce plane stress: E* = E (1 + 2 nu)/(1 + nu)^2, nu* = nu/(1 + nu).

    Applies to a viscosity and its Poisson ratio in the same way.
    """
    E = np.asarray(E, dtype=np.float64)
    nu = np.asarray(nu, dtype=np.float64)
    return E * (1 + 2 * nu) / (1 + nu) ** 2, nu / (1 + nu)


def describe_scenes() -> str:
    """Human-readable list of the built-in scenes, their facts and hypotheses."""
    lines = []
    for s in SCENES.values():
        lines.append(f"scene {s.name!r}: {s.doc.strip().splitlines()[0]}")
        lines.append("  facts: " + ", ".join(f"{k}={v}" for k, v in s.facts.items()))
        lines.append(f"  trials: {s.trials}; markers per trial: {s.n_markers}; states: {s.state_names}")
        for h in s.hypotheses:
            allowed = h.choices if h.choices is not None else f"[{h.bounds[0]}, {h.bounds[1]}] {h.unit}"
            lines.append(f"  - {h.name} = {h.default!r}  allowed {allowed}: {h.doc}")
    return "\n".join(lines)
