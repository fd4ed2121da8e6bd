"""The seed paper's three demonstrations (Section II, Figs. 1-3): push, hold, release.

A block stands on a fixed floor. The centre of its top face is pushed down, the
push is held, then released, and the block is followed to t = 30 s in the
dynamic form (eq. 9) for each material model of the paper:

* Fig. 1, elastic (E = 10): springs back and keeps oscillating (no damping);
* Fig. 2, Maxwell (E = 90, C = 50; eqs. 10-12): the deformation stays;
* Fig. 3, three-element (E = 30, C_ela = 200, C_vis = 500; eqs. 13-15): part of
  the deformation is recovered, part stays.

Units: the paper's demonstrations are unit-free; the engine reads their numbers
as SI values (length m, time s, density kg/m^3, moduli Pa, viscosities Pa s), and
so do the docstrings here.

``run_demo`` writes the figures and ParaView time series; :class:`DemoScene`
holds every choice, the paper's and ours, in one place.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import meshio
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from kernels import (MODELS, ConstraintSchedule, ConstraintSet, FEProblem, MaterialBatch,
                     PiecewiseLinear, SimulationResult, TriMesh, fixed_floor, material_batch,
                     pushed_nodes, rectangle_mesh, simulate)
from kernels.mesh import PATTERNS
from sweep.plots import JOINT_FIT, OWN_FIT, save_figure, set_titles, styled

MODEL_LABELS = {"elastic": "elastic (Fig. 1)", "maxwell": "Maxwell (Fig. 2)",
                "three_element": "three-element (Fig. 3)"}
PHASE_COLOURS = {"push": "tab:orange", "hold": "tab:purple", "release": "tab:green"}


@dataclass(frozen=True)
class DemoScene:
    """The set-up of Figs. 1-3: what the paper states and what we chose where it is silent.

    Marked *paper* where Section II gives the value, *ours* where it leaves it open.

    Attributes
    ----------
    width, height : float
        Block size (m). *Ours*: 10 x 5; the paper shows a wide block without
        dimensions.
    nx, ny : int
        Cells along x and y. *Ours*: 10 x 5 (unit squares). ``nx`` must be even so
        that a node sits at the centre of the top face.
    pattern : {'union_jack', 'right'}
        Triangulation. *Ours*: 'union_jack', symmetric about the vertical centre
        line, so a centred push gives a symmetric response; 'right' is allowed.
    thickness : float
        h (m). *Paper*: 1.0.
    density : float
        rho (kg/m^3). *Paper*: 6.4.
    nu : float
        Poisson ratio of every element (spring and dashpots). *Paper*: 0.35.
    push_depth : float
        Downward displacement of the pushed node at the end of the ramp (m).
        *Ours*: 1.0, 20 % of the height; the paper gives no depth.
    t_ramp : float
        End of the push (s). *Ours*: 10; the paper's "pushed down during the first
        0 s" is read as 10 s, matching the 10-s hold that follows. The push is a
        linear ramp (*ours*: the paper does not give the profile).
    t_release : float
        When the push constraint is removed (s). *Paper*: held for the next 10 s,
        so 20.
    t_end : float
        End of the simulation (s). *Paper*: 30.
    E_elastic : float
        Young's modulus of Fig. 1 (Pa). *Paper*: 10.
    E_maxwell, C_maxwell : float
        Spring (Pa) and dashpot (Pa s) of Fig. 2. *Paper*: 90, 50.
    E_three, C_ela_three, C_vis_three : float
        Spring (Pa), Voigt dashpot (Pa s) and series dashpot (Pa s) of Fig. 3.
        *Paper*: 30, 200, 500.
    form : {'dynamic', 'quasi_static'}
        *Paper*: 'dynamic', eq. (9).
    snapshot_times : tuple of float
        Times of the deformed-mesh figure (s). *Ours*: start, end of push, release,
        mid-release, end.

    The floor is fixed in x and y (full friction) under the whole bottom face:
    *ours*, the paper says only that the object "is fixed on the floor".
    """

    width: float = 10.0
    height: float = 5.0
    nx: int = 10
    ny: int = 5
    pattern: str = "union_jack"
    thickness: float = 1.0
    density: float = 6.4
    nu: float = 0.35
    push_depth: float = 1.0
    t_ramp: float = 10.0
    t_release: float = 20.0
    t_end: float = 30.0
    E_elastic: float = 10.0
    E_maxwell: float = 90.0
    C_maxwell: float = 50.0
    E_three: float = 30.0
    C_ela_three: float = 200.0
    C_vis_three: float = 500.0
    form: str = "dynamic"
    snapshot_times: tuple = (0.0, 10.0, 20.0, 25.0, 30.0)

    def __post_init__(self):
        if self.pattern not in PATTERNS:
            raise ValueError(f"pattern must be one of {PATTERNS}, got {self.pattern!r}")
        if int(self.nx) != self.nx or self.nx < 2 or self.nx % 2:
            raise ValueError(f"nx must be an even integer >= 2 (a node at the top centre), "
                             f"got {self.nx}")
        if not (0.0 < self.push_depth < self.height):
            raise ValueError(f"push_depth must lie in (0, height = {self.height}) m, "
                             f"got {self.push_depth}")
        if not (0.0 < self.t_ramp <= self.t_release < self.t_end):
            raise ValueError("need 0 < t_ramp <= t_release < t_end (s), got "
                             f"{self.t_ramp}, {self.t_release}, {self.t_end}")
        if any(not (0.0 <= t <= self.t_end) for t in self.snapshot_times):
            raise ValueError(f"snapshot_times must lie in [0, t_end = {self.t_end}] s")

    def mesh(self) -> TriMesh:
        return rectangle_mesh(self.width, self.height, self.nx, self.ny, self.pattern)

    def pushed_node(self, mesh: TriMesh) -> int:
        """Index of the node at the centre of the top face."""
        top = mesh.boundary_nodes("top")
        return int(top[np.argmin(np.abs(mesh.nodes[top, 0] - 0.5 * self.width))])

    def schedule(self, mesh: TriMesh) -> ConstraintSchedule:
        """Floor and push until ``t_release``, the floor alone afterwards."""
        # The profile ends at t_ramp, so the push target is held constant from there on.
        ramp = PiecewiseLinear((0.0, self.t_ramp), (0.0, 1.0))
        push = pushed_nodes(mesh, [self.pushed_node(mesh)], -self.push_depth, ramp)
        floor = fixed_floor(mesh)
        return ConstraintSchedule(((0.0, ConstraintSet((floor, push))),
                                   (self.t_release, ConstraintSet((floor,)))))

    def problem(self) -> FEProblem:
        mesh = self.mesh()
        return FEProblem(mesh, self.thickness, self.density, self.schedule(mesh))

    def material(self, model: str) -> MaterialBatch:
        """The paper's parameter set of one model, as a batch of one point."""
        if model == "elastic":
            return material_batch("elastic", E=self.E_elastic, nu=self.nu)
        if model == "maxwell":
            return material_batch("maxwell", E=self.E_maxwell, C=self.C_maxwell, nu=self.nu)
        if model == "three_element":
            return material_batch("three_element", E=self.E_three, C_ela=self.C_ela_three,
                                  C_vis=self.C_vis_three, nu=self.nu)
        raise ValueError(f"model must be one of {MODELS}, got {model!r}")

    def phases(self) -> tuple:
        """(name, t_start, t_stop) of the push, hold and release phases (s)."""
        return (("push", 0.0, self.t_ramp), ("hold", self.t_ramp, self.t_release),
                ("release", self.t_release, self.t_end))

    def prescribed_push(self, t) -> np.ndarray:
        """Prescribed vertical displacement of the pushed node (m) while the push is on."""
        t = np.asarray(t, dtype=np.float64)
        return -self.push_depth * np.clip(t / self.t_ramp, 0.0, 1.0)


def simulate_model(scene: DemoScene, model: str, t_out, problem: FEProblem | None = None,
                   **kwargs) -> SimulationResult:
    """Run one model of ``scene`` and return the full displacement history.

    ``problem`` lets several models share one :class:`FEProblem` (and its cached
    KKT factorizations); extra keyword arguments (``dt``, ``omega``) go to
    :func:`kernels.simulate`. ``result.u`` is (n_out, n_dofs, 1) (m).
    """
    problem = scene.problem() if problem is None else problem
    return simulate(problem, scene.material(model), t_out, form=scene.form, **kwargs)


def output_times(scene: DemoScene, n_frames: int) -> np.ndarray:
    """``n_frames`` equispaced times on [0, t_end] plus the snapshot and phase times (s).

    Near-duplicates are dropped so that no output time sits a rounding error
    after a phase boundary (it would cost a needless RK4 segment).
    """
    if int(n_frames) != n_frames or n_frames < 2:
        raise ValueError(f"n_frames must be an integer >= 2, got {n_frames}")
    t = np.sort(np.concatenate([np.linspace(0.0, scene.t_end, int(n_frames)),
                                np.asarray(scene.snapshot_times, dtype=np.float64),
                                [scene.t_ramp, scene.t_release]]))
    return t[np.concatenate([[True], np.diff(t) > 1e-9 * scene.t_end])]


def run_demo(out_dir="results/demo", scene: DemoScene = DemoScene(), n_frames: int = 301) -> dict:
    """Simulate Figs. 1-3 and write their figures and ParaView time series.

    Parameters
    ----------
    out_dir : str or Path
        Folder for the outputs (created if missing).
    scene : DemoScene
    n_frames : int
        Number of equispaced output times on [0, t_end] (the snapshot and phase
        times are added): the sampling of the displacement curve and the frames of
        the time series. Output times also cap the RK4 step (steps land on them),
        so the summary numbers move slightly with ``n_frames``.

    Returns
    -------
    dict (JSON-serialisable)
        ``figures``: paths of ``deformed_meshes.png`` (snapshots of the three models,
        displacement at true scale) and ``pushed_point.png`` (vertical displacement
        of the pushed node against time, phases shaded); ``time_series``: model ->
        path of ``<model>.xdmf``; ``pushed_node``; ``n_frames``; ``scene``; and
        ``models``: model -> summary with the pushed node's vertical displacement
        (m) at ``t_release`` and ``t_end``, its time average over the release phase,
        ``final_over_depth`` (u_y(t_end) / -push_depth: 1 keeps the whole push,
        0 recovers fully), the largest floor displacement and constraint residual
        (m), the RK4 step (s), the number of steps and the wall time (s).

    Notes
    -----
    The time series hold the undeformed mesh (z = 0) and, per frame, the point
    data 'displacement' (n_nodes, 3) with a zero z column; ParaView shows the
    deformed mesh with the "Warp By Vector" filter at scale 1. They are written as
    XDMF with the data inline (meshio's 'XML' format): meshio 5.3's 'HDF' format
    puts the .h5 file in the working directory rather than next to the .xdmf.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_out = output_times(scene, n_frames)
    problem = scene.problem()
    mesh = problem.mesh
    node = scene.pushed_node(mesh)
    floor_dofs = np.concatenate([2 * mesh.boundary_nodes("bottom"),
                                 2 * mesh.boundary_nodes("bottom") + 1])
    release = t_out >= scene.t_release

    u_hist, models = {}, {}
    for model in MODELS:
        t0 = time.perf_counter()
        res = simulate_model(scene, model, t_out, problem)
        wall = time.perf_counter() - t0
        u = res.u[:, :, 0]
        u_hist[model] = u
        y = u[:, 2 * node + 1]
        models[model] = {
            "u_push_at_release": float(y[np.argmin(np.abs(t_out - scene.t_release))]),
            "u_push_at_end": float(y[-1]),
            "mean_u_push_after_release": _time_average(t_out[release], y[release]),
            "final_over_depth": float(y[-1] / -scene.push_depth),
            "max_floor_displacement": float(np.abs(u[:, floor_dofs]).max()),
            "constraint_drift": float(res.drift[0]),
            "dt": float(res.dt[0]),
            "n_steps": int(res.n_steps[0]),
            "wall_s": wall,
        }

    figures = {"deformed_meshes": str(out / "deformed_meshes.png"),
               "pushed_point": str(out / "pushed_point.png")}
    _plot_snapshots(scene, mesh, node, t_out, u_hist, figures["deformed_meshes"])
    _plot_pushed_point(scene, node, t_out, u_hist, figures["pushed_point"])
    series = {}
    for model in MODELS:
        series[model] = str(out / f"{model}.xdmf")
        write_time_series(series[model], mesh, t_out, u_hist[model])
    return {"figures": figures, "time_series": series, "pushed_node": node,
            "n_frames": int(t_out.size), "scene": asdict(scene), "models": models}


def write_time_series(path, mesh: TriMesh, t, u) -> None:
    """Write displacements u (n_t, n_dofs) (m) at times t (n_t,) (s) as an XDMF time series."""
    points = np.column_stack([mesh.nodes, np.zeros(mesh.n_nodes)])
    with meshio.xdmf.TimeSeriesWriter(path, data_format="XML") as writer:
        writer.write_points_cells(points, [("triangle", mesh.tris)])
        for tk, uk in zip(t, u):
            # ParaView's vector filters expect three components
            disp = np.column_stack([uk.reshape(-1, 2), np.zeros(mesh.n_nodes)])
            writer.write_data(float(tk), point_data={"displacement": disp})


def _time_average(t, y) -> float:
    """Trapezoidal time average of y over [t[0], t[-1]] (works for uneven sampling)."""
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)) / (t[-1] - t[0]))


def _phase_of(scene: DemoScene, t: float) -> str:
    for name, a, b in scene.phases():
        if a <= t < b:
            return name
    return "release"


@styled
def _plot_snapshots(scene, mesh, node, t_out, u_hist, path):
    """Grid of deformed meshes: one row per model, one column per snapshot time."""
    times = scene.snapshot_times
    idx = [int(np.argmin(np.abs(t_out - t))) for t in times]
    # Shared limits from every frame drawn, so rows and columns compare at one scale.
    xy = np.concatenate([mesh.nodes + u_hist[m][i].reshape(-1, 2) for m in MODELS for i in idx])
    pad = 0.05 * max(scene.width, scene.height)
    xlim = (min(xy[:, 0].min(), 0.0) - pad, max(xy[:, 0].max(), scene.width) + pad)
    ylim = (min(xy[:, 1].min(), 0.0) - pad, max(xy[:, 1].max(), scene.height) + pad)
    outline = np.array([[0, 0], [scene.width, 0], [scene.width, scene.height],
                        [0, scene.height], [0, 0]], dtype=np.float64)

    fig = Figure(figsize=(3.0 * len(times), 1.7 * len(MODELS) + 1.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(MODELS), len(times), sharex=True, sharey=True, squeeze=False)
    for r, model in enumerate(MODELS):
        for c, (t, i) in enumerate(zip(times, idx)):
            ax = axes[r, c]
            p = mesh.nodes + u_hist[model][i].reshape(-1, 2)
            ax.plot(outline[:, 0], outline[:, 1], color="0.75", lw=0.8, ls="--")
            ax.axhline(0.0, color="k", lw=1.5)
            ax.triplot(p[:, 0], p[:, 1], mesh.tris, color=OWN_FIT, lw=0.6)
            ax.plot(p[node, 0], p[node, 1], "o", color=JOINT_FIT, ms=4)
            ax.set_xlim(xlim)
            ax.set_ylim(ylim)
            ax.set_aspect("equal")
            if r == 0:
                ax.set_title(f"t = {t_out[i]:g} s ({_phase_of(scene, t_out[i])})")
            if c == 0:
                ax.set_ylabel(f"{MODEL_LABELS[model]}\ny (m)")
            if r == len(MODELS) - 1:
                ax.set_xlabel("x (m)")
    set_titles(fig, "Deformed meshes of the three models", "displacement at true scale; dashed: initial "
               "shape; dot: pushed node; the paper's unit-free numbers read as SI")
    save_figure(fig, path, dpi=120)


@styled
def _plot_pushed_point(scene, node, t_out, u_hist, path):
    """Vertical displacement of the pushed node against time, phases shaded."""
    fig = Figure(figsize=(7.5, 4.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for name, a, b in scene.phases():
        ax.axvspan(a, b, color=PHASE_COLOURS[name], alpha=0.12, lw=0)
        ax.text(0.5 * (a + b), 1.02, name, transform=ax.get_xaxis_transform(),
                ha="center", va="bottom")
    held = t_out <= scene.t_release
    # While the push is on the three curves coincide; line styles keep each visible, and
    # the prescribed target is drawn last, on top.
    for model, ls in zip(MODELS, ("-", "--", "-.")):
        ax.plot(t_out, u_hist[model][:, 2 * node + 1], lw=1.8, ls=ls, label=MODEL_LABELS[model])
    ax.plot(t_out[held], scene.prescribed_push(t_out[held]), color="k", ls=":", lw=1.0,
            label="prescribed push")
    ax.axhline(0.0, color="0.5", lw=0.6)
    ax.set_xlim(0.0, scene.t_end)
    ax.set_xlabel("time t (s)")
    ax.set_ylabel("vertical displacement of pushed node (m)")
    ax.legend(loc="upper center")
    ax.set_title("Pushed node (centre of the top face): push, hold, release", pad=18)
    save_figure(fig, path, dpi=120)
