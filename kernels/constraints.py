"""Linear constraints A^T u_N = b(t) for the Constraint Stabilization Method (eqs. 7-9),
external loads, and their time profiles.

A constraint *group* is a sparse A (n_dofs, m) with a target amplitude b0 (m,) or
(m, n_points) and a scalar time profile psi(t): b(t) = b0 psi(t). A constraint *set*
is the groups active together; a :class:`ConstraintSchedule` switches sets at given
times (push, hold, release). Loads are the same idea for forces: f(t) = f0 phi(t).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .mesh import TriMesh


@dataclass(frozen=True)
class PiecewiseLinear:
    """A scalar time profile through (times, values), constant outside them.

    ``PiecewiseLinear.constant(1.0)`` is a step switched on at t = 0 (loads act
    from the first instant of the simulation).
    """

    times: tuple
    values: tuple

    def __post_init__(self):
        t = np.asarray(self.times, dtype=np.float64)
        v = np.asarray(self.values, dtype=np.float64)
        if t.ndim != 1 or t.shape != v.shape or t.size < 1:
            raise ValueError("profile times and values must be 1D arrays of one length >= 1")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
            raise ValueError("profile times and values must be finite")
        d = np.diff(t)
        if np.any(d < 0) or np.any((d[1:] == 0) & (d[:-1] == 0)):
            raise ValueError(f"profile times must not decrease (one repeat = a jump), got {t.tolist()}")

    @classmethod
    def constant(cls, value: float = 1.0) -> "PiecewiseLinear":
        return cls((0.0,), (float(value),))

    @classmethod
    def ramp_hold(cls, t_ramp: float, value: float = 1.0) -> "PiecewiseLinear":
        """0 at t = 0, rising linearly to ``value`` at ``t_ramp``, then held."""
        return cls((0.0, float(t_ramp)), (0.0, float(value)))

    @classmethod
    def box(cls, t_off: float, value: float = 1.0) -> "PiecewiseLinear":
        """``value`` from t = 0, switched off (a jump to 0) at ``t_off``: load then recovery."""
        return cls((0.0, float(t_off), float(t_off)), (float(value), float(value), 0.0))

    def _piece(self, t: float) -> int:
        return int(np.searchsorted(self.times, t, side="right")) - 1

    def __call__(self, t: float) -> float:
        """Value at t; right-continuous at a jump."""
        k = self._piece(t)
        tt, vv = self.times, self.values
        if k < 0:
            return float(vv[0])
        if k >= len(tt) - 1:
            return float(vv[-1])
        return float(vv[k] + (t - tt[k]) * (vv[k + 1] - vv[k]) / (tt[k + 1] - tt[k]))

    def slope(self, t: float) -> float:
        """Right-hand derivative d psi / dt at t (kinks take the slope that follows)."""
        k = self._piece(t)
        tt, vv = self.times, self.values
        if k < 0 or k >= len(tt) - 1:
            return 0.0
        return (vv[k + 1] - vv[k]) / (tt[k + 1] - tt[k])

    def kinks(self) -> tuple:
        return tuple(self.times)


@dataclass(frozen=True)
class ConstraintGroup:
    """Constraints ``A^T u = b0 psi(t)``; A (n_dofs, m) sparse, b0 (m,) or (m, n_points) (m)."""

    name: str
    A: sp.csc_matrix
    b0: np.ndarray
    profile: PiecewiseLinear = field(default_factory=PiecewiseLinear.constant)


@dataclass(frozen=True)
class Load:
    """External nodal forces ``f0 phi(t)``; f0 (n_dofs,) or (n_dofs, n_points) (N)."""

    name: str
    f0: np.ndarray
    profile: PiecewiseLinear = field(default_factory=PiecewiseLinear.constant)


def _select(n_dofs: int, dofs) -> sp.csc_matrix:
    dofs = np.asarray(dofs, dtype=np.int64)
    m = dofs.size
    return sp.csc_matrix((np.ones(m), (dofs, np.arange(m))), shape=(n_dofs, m))


def fixed_floor(mesh: TriMesh) -> ConstraintGroup:
    """Bottom nodes held in x and y (a floor with full friction)."""
    b = mesh.boundary_nodes("bottom")
    dofs = np.column_stack([2 * b, 2 * b + 1]).ravel()
    return ConstraintGroup("fixed_floor", _select(mesh.n_dofs, dofs), np.zeros(dofs.size))


def sliding_floor(mesh: TriMesh) -> ConstraintGroup:
    """Bottom nodes held vertically only (frictionless floor), plus one x pin.

    A frictionless floor alone leaves a rigid horizontal translation free; the
    bottom node nearest the centre is also held in x. Under vertical loads the
    pin's reaction is zero, so it does not change the solution.
    """
    b = mesh.boundary_nodes("bottom")
    xc = 0.5 * (mesh.nodes[:, 0].min() + mesh.nodes[:, 0].max())
    pin = b[np.argmin(np.abs(mesh.nodes[b, 0] - xc))]
    dofs = np.concatenate([2 * b + 1, [2 * pin]])
    return ConstraintGroup("sliding_floor", _select(mesh.n_dofs, dofs), np.zeros(dofs.size))


def pushed_nodes(mesh: TriMesh, nodes, displacement, profile: PiecewiseLinear | None = None,
                 direction: str = "y") -> ConstraintGroup:
    """Nodes moved to a prescribed displacement ``displacement * psi(t)`` (m) along one axis.

    ``displacement``: a scalar (every node alike), (n_nodes,) per node, or
    (n_nodes, n_points) per node and parameter point. Negative pushes down.
    """
    nodes = np.atleast_1d(np.asarray(nodes, dtype=np.int64))
    d = {"x": 0, "y": 1}[direction]
    disp = np.asarray(displacement, dtype=np.float64)
    if not np.all(np.isfinite(disp)):
        raise ValueError("pushed displacement must be finite")
    if disp.ndim == 0:
        b0 = np.full(nodes.size, float(disp))
    elif disp.shape[0] != nodes.size or disp.ndim > 2:
        raise ValueError(f"displacement must be a scalar, ({nodes.size},) or ({nodes.size}, n_points); "
                         f"got shape {disp.shape}")
    else:
        b0 = disp.copy()
    return ConstraintGroup("push", _select(mesh.n_dofs, 2 * nodes + d), b0,
                           profile or PiecewiseLinear.constant())


def rigid_punch(mesh: TriMesh, nodes) -> ConstraintGroup:
    """Nodes that share one vertical displacement: u_y[n_k] - u_y[n_0] = 0 (a flat frictionless punch).

    Apply the punch's total force at ``nodes[0]`` with :func:`point_load`; the
    Lagrange multipliers distribute it over the contact.
    """
    nodes = np.atleast_1d(np.asarray(nodes, dtype=np.int64))
    if nodes.size < 2:
        raise ValueError("a rigid punch needs at least 2 nodes")
    m = nodes.size - 1
    rows = np.concatenate([2 * nodes[1:] + 1, np.full(m, 2 * nodes[0] + 1)])
    cols = np.concatenate([np.arange(m), np.arange(m)])
    vals = np.concatenate([np.ones(m), -np.ones(m)])
    return ConstraintGroup("rigid_punch", sp.csc_matrix((vals, (rows, cols)), shape=(mesh.n_dofs, m)),
                           np.zeros(m))


def point_load(mesh: TriMesh, node: int, force, direction: str = "y") -> np.ndarray:
    """Nodal force vector (n_dofs,) or (n_dofs, n_points) with ``force`` (N) at one node."""
    force = np.asarray(force, dtype=np.float64)
    f = np.zeros((mesh.n_dofs,) + force.shape)
    f[2 * int(node) + {"x": 0, "y": 1}[direction]] = force
    return f


def edge_pressure_load(mesh: TriMesh, thickness: float, x_lo, x_hi, pressure, side: str = "top"):
    """Consistent nodal forces of a uniform pressure on part of the top (or bottom) edge.

    The pressure p (Pa, positive pushes into the body) acts on the chord
    [x_lo, x_hi] (m) of the edge; each edge segment's share is integrated
    exactly against its linear shape functions, so partial coverage of a
    segment is honoured. ``x_lo``, ``x_hi``, ``pressure`` may be (n_points,) arrays.

    Returns f (n_dofs,) or (n_dofs, n_points) (N).
    """
    x_lo, x_hi, pressure = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, dtype=np.float64))
                                                 for a in (x_lo, x_hi, pressure)))
    if np.any(x_hi <= x_lo):
        raise ValueError("pressure chord must have x_hi > x_lo")
    nodes = mesh.boundary_nodes(side)
    xs = mesh.nodes[nodes, 0]
    sign = -1.0 if side == "top" else 1.0
    f = np.zeros((mesh.n_dofs, x_lo.size))
    for q in range(x_lo.size):
        for s in range(len(nodes) - 1):
            xa, xb = xs[s], xs[s + 1]
            a, b = max(xa, x_lo[q]), min(xb, x_hi[q])
            if b <= a:
                continue
            L = xb - xa
            # int_a^b N_a dx with N_a = (xb - x)/L, N_b = (x - xa)/L
            Na = ((xb - a) ** 2 - (xb - b) ** 2) / (2 * L)
            Nb = ((b - xa) ** 2 - (a - xa) ** 2) / (2 * L)
            f[2 * nodes[s] + 1, q] += sign * pressure[q] * thickness * Na
            f[2 * nodes[s + 1] + 1, q] += sign * pressure[q] * thickness * Nb
    return f[:, 0] if f.shape[1] == 1 else f


def rigid_body_modes(mesh: TriMesh) -> np.ndarray:
    """Translations in x, y and the infinitesimal rotation about the centroid, (n_dofs, 3)."""
    x, y = (mesh.nodes - mesh.nodes.mean(axis=0)).T
    R = np.zeros((mesh.n_dofs, 3))
    R[0::2, 0] = 1.0
    R[1::2, 1] = 1.0
    R[0::2, 2] = -y
    R[1::2, 2] = x
    return R


@dataclass(frozen=True)
class ConstraintSet:
    """Constraint groups active together, stacked into one A (n_dofs, m)."""

    groups: tuple

    @property
    def A(self) -> sp.csc_matrix:
        return sp.hstack([g.A for g in self.groups], format="csc")

    @property
    def n_constraints(self) -> int:
        return sum(g.A.shape[1] for g in self.groups)

    def key(self) -> tuple:
        return tuple(g.name for g in self.groups)

    def check_restrains(self, mesh: TriMesh):
        """Raise if the set leaves a rigid-body motion of the object free."""
        if not self.groups:
            raise ValueError("no constraints: the object is free to drift (needs a floor)")
        M = self.A.T @ rigid_body_modes(mesh)
        s = np.linalg.svd(np.asarray(M), compute_uv=False)
        if s.size < 3 or s[-1] <= 1e-10 * s[0]:
            raise ValueError(
                f"constraint set {self.key()} leaves the object free to drift: "
                "it does not restrain every rigid-body motion (x, y translation and rotation)"
            )


@dataclass(frozen=True)
class ConstraintSchedule:
    """Constraint sets switched on at given times: phases[k] = (t_start, ConstraintSet).

    The first phase must start at t = 0. E.g. push-hold-release:
    ``[(0, {floor, push}), (20, {floor})]`` with the push's ramp-hold profile.
    """

    phases: tuple

    def __post_init__(self):
        ts = [p[0] for p in self.phases]
        if not ts or ts[0] != 0.0 or any(b <= a for a, b in zip(ts, ts[1:])):
            raise ValueError("constraint phases must start at t = 0 and increase strictly")

    @classmethod
    def always(cls, *groups) -> "ConstraintSchedule":
        return cls(((0.0, ConstraintSet(tuple(groups))),))

    def active(self, t: float) -> int:
        ts = [p[0] for p in self.phases]
        return int(np.searchsorted(ts, t, side="right")) - 1

    def kinks(self) -> tuple:
        ks = [p[0] for p in self.phases]
        for _, cs in self.phases:
            for g in cs.groups:
                ks += list(g.profile.kinks())
        return tuple(ks)
