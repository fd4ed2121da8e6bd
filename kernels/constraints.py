"""Linear constraints A^T u_N = b(t) for the Constraint Stabilization Method (eqs. 7-9),
external loads, and their time profiles.

A constraint *group* is a sparse A (n_dofs, m) with a target amplitude b0 (m,) or
(m, n_points) and a scalar time profile psi(t): b(t) = b0 psi(t). A constraint *set*
is the groups active together; a :class:`ConstraintSchedule` switches sets at given
times (push, hold, release). Loads are the same idea for forces: f(t) = f0 phi(t).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp

from .mesh import TriMesh

AXES = {"x": 0, "y": 1, "z": 2}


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
class FollowingPressure:
    """A pressure on a fixed chord [x_lo, x_hi] (m) *in space* of a 2D mesh's top (or bottom) edge: where
    the edge has moved, the nodes under the chord now carry it (a weight stays where it was put, on the
    deformed contact). Its direction stays vertical and its total p h (x_hi - x_lo) (N) fixed; only the
    finite-strain path reads it (small strain's edge is where it was). Arrays (n_points,) or scalars."""

    thickness: float
    x_lo: np.ndarray
    x_hi: np.ndarray
    pressure: np.ndarray
    side: str = "top"

    # the interface finite strain reads a following load by (kernels.finite_solve.Forces), shared with
    # FollowingDisc: the surface it acts on, its points, and its forces and their derivative at a state
    def surface_key(self):
        return ("edge", self.side)

    def surface(self, mesh):
        """The edge's nodes in their order along it (n_edge,)."""
        return mesh.boundary_nodes(self.side)

    def columns(self, columns, n):
        """The load of the points ``columns`` of its n (its arrays, or scalars, broadcast to n first)."""
        pick = lambda a: np.broadcast_to(np.asarray(a, dtype=np.float64), (n,))[columns]
        return FollowingPressure(self.thickness, pick(self.x_lo), pick(self.x_hi), pick(self.pressure), self.side)

    def take(self, idx):
        return FollowingPressure(self.thickness, self.x_lo[idx], self.x_hi[idx], self.pressure[idx], self.side)

    def scaled(self, s):
        """The load with its pressures times s (P,) (the continuation's blend)."""
        return replace(self, pressure=self.pressure * s)

    def on(self, X, U, nodes, n_dofs):
        """Nodal forces (n_dofs, P) at displacements U (n_dofs, P) of the reference nodes X (n_nodes, 2)."""
        xs = X[nodes, 0][:, None] + U[2 * nodes]
        return edge_pressure_on(xs, nodes, n_dofs, self.thickness, self.x_lo, self.x_hi, self.pressure, self.side)

    def stiffness(self, X, U, nodes, q):
        """(rows, cols, vals) of d f / d u of point q at its displacements U (n_dofs,)."""
        xs = X[nodes, 0] + U[2 * nodes]
        return edge_pressure_stiffness(xs, nodes, self.thickness, float(self.x_lo[q]), float(self.x_hi[q]),
                                       float(self.pressure[q]), self.side)


@dataclass(frozen=True)
class FollowingDisc:
    """A weight's pressure on a disc fixed *in space* over a 3D mesh's top face: centres (x, z) (n_points, 2)
    (m), radius R (m), pressure (n_points,) (Pa). Where the top has moved, the facets now under the disc
    carry it (by the quadrature of :func:`disc_pressure_load` on their deformed (x, z) projections). Its
    direction stays vertical and its total p pi R^2 (N) fixed; only the finite-strain path reads it."""

    centres: np.ndarray
    radius: float
    pressure: np.ndarray
    levels: int = 16

    def surface_key(self):
        return ("faces", "top")

    def surface(self, mesh):
        """The top face's triangles (n_faces, 3)."""
        return mesh.side_faces("top")

    def columns(self, columns, n):
        C = np.broadcast_to(np.atleast_2d(np.asarray(self.centres, dtype=np.float64)), (n, 2))[columns]
        p = np.broadcast_to(np.asarray(self.pressure, dtype=np.float64), (n,))[columns]
        return FollowingDisc(C, self.radius, p, self.levels)

    def take(self, idx):
        return FollowingDisc(self.centres[idx], self.radius, self.pressure[idx], self.levels)

    def scaled(self, s):
        return replace(self, pressure=self.pressure * s)

    def on(self, X, U, faces, n_dofs):
        """Nodal forces (n_dofs, P) at displacements U (n_dofs, P) of the reference nodes X (n_nodes, 3); NaN
        for a point whose disc covers no facet (it has left the top: no force to place)."""
        P = U.shape[1]
        f = np.zeros((n_dofs, P))
        for k in range(P):
            xz = _deformed_xz(X, U[:, k], faces)
            share, _ = _disc_face_shares(xz, self.centres[k], self.radius, self.levels, False)
            np.add.at(f[:, k], (3 * faces + 1).ravel(), share.ravel())
            cov = f[:, k].sum()           # as disc_pressure_load scales it: the same forces on the undeformed top
            f[:, k] *= -self.pressure[k] * np.pi * self.radius ** 2 / cov if cov > 0.0 else np.nan
        return f

    def stiffness(self, X, U, faces, q):
        """(rows, cols, vals) of d f / d u of point q at its displacements U (n_dofs,): the y forces' derivatives
        with respect to the x and z positions of the top's nodes, in closed form (the quadrature's shares
        through the sub-triangle centroids, the facets' areas and the rim ramp; then the scaling to the
        weight, f = -W s / cov, cov = sum s: d f = -W (d s / cov - s d cov / cov^2))."""
        xz = _deformed_xz(X, U, faces)
        share, dshare = _disc_face_shares(xz, self.centres[q], self.radius, self.levels, True)
        n = X.size
        s_nodes = np.zeros(n)
        np.add.at(s_nodes, (3 * faces + 1).ravel(), share.ravel())
        cov = s_nodes.sum()
        if not cov > 0.0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
        W = float(self.pressure[q]) * np.pi * self.radius ** 2
        # the facets' own blocks: row (face node a, y), column (face node b, x or z)
        ra = np.broadcast_to((3 * faces + 1)[:, :, None, None], dshare.shape)
        cb = np.broadcast_to((3 * faces[:, None, :, None] + np.array([0, 2])[None, None, None, :]), dshare.shape)
        # the scaling's rank-one coupling: the node shares s_i times the covered area's gradient
        dcov = np.zeros(n)
        np.add.at(dcov, (3 * faces[:, :, None] + np.array([0, 2])[None, None, :]).ravel(), dshare.sum(axis=1).ravel())
        i, j = np.flatnonzero(s_nodes), np.flatnonzero(dcov)
        rows = np.concatenate([ra.ravel(), np.repeat(i, j.size)])
        cols = np.concatenate([cb.ravel(), np.tile(j, i.size)])
        vals = np.concatenate([(-W / cov * dshare).ravel(), (W / cov ** 2 * np.outer(s_nodes[i], dcov[j])).ravel()])
        return rows, cols, vals


@dataclass(frozen=True)
class Load:
    """External nodal forces ``f0 phi(t)``; f0 (n_dofs,) or (n_dofs, n_points) (N).

    ``follow``: the pressure f0 was made from, for finite strain to place it on the deformed surface
    (:class:`FollowingPressure` on a 2D edge, :class:`FollowingDisc` on a 3D top); None: a dead load (the
    nodal forces stay on the same nodes)."""

    name: str
    f0: np.ndarray
    profile: PiecewiseLinear = field(default_factory=PiecewiseLinear.constant)
    follow: "FollowingPressure | FollowingDisc | None" = None

    def columns(self, columns) -> "Load":
        """The load with one f0 column per point: column ``columns[q]`` of its distinct ones (its following
        pressure's chords and pressures too)."""
        if self.f0.ndim != 2:
            return self
        fp = self.follow
        if fp is not None:
            fp = fp.columns(columns, self.f0.shape[1])
        return Load(self.name, np.ascontiguousarray(self.f0[:, columns]), self.profile, fp)


def _select(n_dofs: int, dofs) -> sp.csc_matrix:
    dofs = np.asarray(dofs, dtype=np.int64)
    m = dofs.size
    return sp.csc_matrix((np.ones(m), (dofs, np.arange(m))), shape=(n_dofs, m))


def _axis(mesh, direction: str) -> int:
    if direction not in AXES or AXES[direction] >= mesh.dim:
        raise ValueError(f"direction must be one of {list(AXES)[:mesh.dim]} for a {mesh.dim}D mesh, "
                         f"got {direction!r}")
    return AXES[direction]


def fixed_floor(mesh) -> ConstraintGroup:
    """Bottom nodes (y = min) held in every direction (a floor with full friction)."""
    b = mesh.boundary_nodes("bottom")
    d = mesh.dim
    dofs = np.column_stack([d * b + c for c in range(d)]).ravel()
    return ConstraintGroup("fixed_floor", _select(mesh.n_dofs, dofs), np.zeros(dofs.size))


def sliding_floor(mesh) -> ConstraintGroup:
    """Bottom nodes held vertically only (frictionless floor), plus pins for the rigid motions
    the floor leaves free.

    2D: the bottom node nearest the centre is also held in x. 3D: that node is held in x
    and z, and the bottom node nearest the middle of the right edge in z (the rotation
    about y). Under vertical loads the pins' reactions are zero (no horizontal force and
    no moment about y to balance), so they do not change the solution.
    """
    b = mesh.boundary_nodes("bottom")
    d = mesh.dim
    c = 0.5 * (mesh.nodes.min(axis=0) + mesh.nodes.max(axis=0))
    dist = ((mesh.nodes[b] - c) ** 2)[:, [0] + ([2] if d == 3 else [])].sum(axis=1)
    pin = b[np.argmin(dist)]
    if d == 2:
        dofs = np.concatenate([2 * b + 1, [2 * pin]])
    else:
        far = c.copy()
        far[0] = mesh.nodes[:, 0].max()
        pin2 = b[np.argmin(((mesh.nodes[b] - far) ** 2)[:, [0, 2]].sum(axis=1))]
        dofs = np.concatenate([3 * b + 1, [3 * pin, 3 * pin + 2, 3 * pin2 + 2]])
    return ConstraintGroup("sliding_floor", _select(mesh.n_dofs, dofs), np.zeros(dofs.size))


def pushed_nodes(mesh: TriMesh, nodes, displacement, profile: PiecewiseLinear | None = None,
                 direction: str = "y") -> ConstraintGroup:
    """Nodes moved to a prescribed displacement ``displacement * psi(t)`` (m) along one axis.

    ``displacement``: a scalar (every node alike), (n_nodes,) per node, or
    (n_nodes, n_points) per node and parameter point. Negative pushes down.
    """
    nodes = np.atleast_1d(np.asarray(nodes, dtype=np.int64))
    d = _axis(mesh, direction)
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
    return ConstraintGroup("push", _select(mesh.n_dofs, mesh.dim * nodes + d), b0,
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
    d = mesh.dim
    rows = np.concatenate([d * nodes[1:] + 1, np.full(m, d * nodes[0] + 1)])
    cols = np.concatenate([np.arange(m), np.arange(m)])
    vals = np.concatenate([np.ones(m), -np.ones(m)])
    return ConstraintGroup("rigid_punch", sp.csc_matrix((vals, (rows, cols)), shape=(mesh.n_dofs, m)),
                           np.zeros(m))


def point_load(mesh: TriMesh, node: int, force, direction: str = "y") -> np.ndarray:
    """Nodal force vector (n_dofs,) or (n_dofs, n_points) with ``force`` (N) at one node."""
    force = np.asarray(force, dtype=np.float64)
    f = np.zeros((mesh.n_dofs,) + force.shape)
    f[mesh.dim * int(node) + _axis(mesh, direction)] = force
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


def edge_pressure_on(xs, nodes, n_dofs, thickness, x_lo, x_hi, pressure, side="top"):
    """:func:`edge_pressure_load` on edge nodes at positions ``xs`` (n_edge, P) (m): the nodes ``nodes`` of the
    edge in their order along it, where they are now. Vectorized over the segments; returns (n_dofs, P) (N)."""
    xs = np.asarray(xs, dtype=np.float64)
    P = xs.shape[1]
    x_lo, x_hi, pressure = (np.broadcast_to(np.asarray(a, dtype=np.float64), (P,)) for a in (x_lo, x_hi, pressure))
    xa, xb = xs[:-1], xs[1:]                                   # (n_seg, P)
    a, b = np.maximum(xa, x_lo[None]), np.minimum(xb, x_hi[None])
    L = xb - xa
    with np.errstate(divide="ignore", invalid="ignore"):
        Na = np.where(b > a, ((xb - a) ** 2 - (xb - b) ** 2) / (2 * L), 0.0)
        Nb = np.where(b > a, ((b - xa) ** 2 - (a - xa) ** 2) / (2 * L), 0.0)
    sign = -1.0 if side == "top" else 1.0
    f = np.zeros((n_dofs, P))
    w = sign * pressure[None] * thickness
    np.add.at(f, 2 * nodes[:-1] + 1, w * Na)
    np.add.at(f, 2 * nodes[1:] + 1, w * Nb)
    return f


def edge_pressure_stiffness(xs, nodes, thickness, x_lo, x_hi, pressure, side="top"):
    """d f / d x of :func:`edge_pressure_on` for one point: the y-forces' derivatives with respect to the x
    positions ``xs`` (n_edge,) (m) of the edge nodes, in closed form (four entries a covered segment).

    Returns (rows, cols, vals) of the (n_dofs, n_dofs) sparse derivative (N/m). On a segment [xa, xb] with
    covered part [a, b] = [max(xa, x_lo), min(xb, x_hi)], L = xb - xa, the shares are
    Na = ((xb - a)^2 - (xb - b)^2) / 2L and Nb = ((b - xa)^2 - (a - xa)^2) / 2L, where a moves with xa only
    while xa > x_lo and b with xb only while xb < x_hi (the forces are piecewise smooth in xs: at a chord
    end's crossing the derivative is one-sided).
    """
    xs = np.asarray(xs, dtype=np.float64)
    xa, xb = xs[:-1], xs[1:]
    a, b = np.maximum(xa, x_lo), np.minimum(xb, x_hi)
    on = np.flatnonzero(b > a)
    xa, xb, a, b = xa[on], xb[on], a[on], b[on]
    al = (xa > x_lo).astype(np.float64)         # da/dxa
    be = (xb < x_hi).astype(np.float64)         # db/dxb
    L = xb - xa
    nA = (xb - a) ** 2 - (xb - b) ** 2
    nB = (b - xa) ** 2 - (a - xa) ** 2
    # quotient rule with dL/dxa = -1, dL/dxb = 1
    dNa_a = (-2.0 * al * (xb - a) * L + nA) / (2.0 * L ** 2)
    dNa_b = ((2.0 * (xb - a) - 2.0 * (xb - b) * (1.0 - be)) * L - nA) / (2.0 * L ** 2)
    dNb_a = ((-2.0 * (b - xa) - 2.0 * (a - xa) * (al - 1.0)) * L + nB) / (2.0 * L ** 2)
    dNb_b = (2.0 * (b - xa) * be * L - nB) / (2.0 * L ** 2)
    w = (-1.0 if side == "top" else 1.0) * float(pressure) * thickness
    na, nb = nodes[:-1][on], nodes[1:][on]
    rows = np.concatenate([2 * na + 1, 2 * na + 1, 2 * nb + 1, 2 * nb + 1])
    cols = np.concatenate([2 * na, 2 * nb, 2 * na, 2 * nb])
    vals = w * np.concatenate([dNa_a, dNa_b, dNb_a, dNb_b])
    return rows, cols, vals


def rigid_body_modes(mesh) -> np.ndarray:
    """Translations and infinitesimal rotations about the centroid: (n_dofs, 3) in 2D
    (x, y, rotation about z), (n_dofs, 6) in 3D (x, y, z, rotations about x, y, z)."""
    return rigid_modes_of(mesh.nodes)


def rigid_modes_of(nodes) -> np.ndarray:
    """:func:`rigid_body_modes` of the points ``nodes`` (n, 2 or 3), about their centroid:
    (2 n, 3) or (3 n, 6), DOFs interleaved."""
    n, d = nodes.shape
    X = nodes - nodes.mean(axis=0)
    if d == 2:
        x, y = X.T
        R = np.zeros((2 * n, 3))
        R[0::2, 0] = 1.0
        R[1::2, 1] = 1.0
        R[0::2, 2] = -y
        R[1::2, 2] = x
        return R
    R = np.zeros((3 * n, 6))
    for a in range(3):
        R[a::3, a] = 1.0
        # rotation about axis a: u = e_a x X
        b, c = (a + 1) % 3, (a + 2) % 3
        R[b::3, 3 + a] = -X[:, c]
        R[c::3, 3 + a] = X[:, b]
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
        """Raise if the set leaves a rigid-body motion of any connected part of the object free
        (see :func:`free_rigid_motions`)."""
        if not self.groups:
            raise ValueError("no constraints: the object is free to drift (needs a floor)")
        free = free_rigid_motions(mesh, self.A)
        if free:
            raise ValueError(f"constraint set {self.key()} leaves the object free to drift: it does not "
                             f"restrain every rigid-body motion ({describe_free(mesh, free)})")


def connected_parts(mesh) -> tuple[int, np.ndarray]:
    """(number of parts, part of each node (n_nodes,)): the mesh's cells joined by shared nodes."""
    from scipy.sparse.csgraph import connected_components

    c = mesh.cells
    rows = np.repeat(c[:, 0], c.shape[1] - 1)
    cols = c[:, 1:].ravel()
    G = sp.coo_matrix((np.ones(rows.size), (rows, cols)), shape=(mesh.n_nodes, mesh.n_nodes))
    return connected_components(G, directed=False)


#: names of the rigid motions in :func:`rigid_body_modes`' order
MOTIONS = {2: ("translation along x", "translation along y", "rotation in the x-y plane"),
           3: ("translation along x", "translation along y", "translation along z", "rotation about x",
               "rotation about y", "rotation about z")}


def free_rigid_motions(mesh, A) -> list:
    """The rigid-body motions that constraints ``A`` (n_dofs, m) leave free, part by part.

    Each connected part of the mesh (:func:`connected_parts`) moves rigidly without straining:
    its translations and rotations about its own centroid, scaled to a largest displacement of 1,
    are free unless ``A^T r != 0``. Returns [(part, n_parts, nodes of the part (k,), free
    motions (n_free, 3 or 6) in the basis of :data:`MOTIONS`)]; [] when every part is held. The
    KKT system of the quasi-static form is singular exactly when this is not empty.
    """
    n_parts, part = connected_parts(mesh)
    A = sp.csc_matrix(A)
    out = []
    for p in range(n_parts):
        nodes = np.flatnonzero(part == p)
        Rp = rigid_modes_of(mesh.nodes[nodes])
        Rp /= np.abs(Rp).max(axis=0)          # each motion's largest nodal displacement 1
        R = np.zeros((mesh.n_dofs, Rp.shape[1]))
        R[(mesh.dim * nodes[:, None] + np.arange(mesh.dim)).ravel()] = Rp
        M = np.asarray(A.T @ R)
        if M.size == 0 or not np.any(M):
            out.append((p, n_parts, nodes, np.eye(R.shape[1])))
            continue
        if M.shape[0] < M.shape[1]:              # fewer constraints than motions: pad with zeros
            M = np.vstack([M, np.zeros((M.shape[1] - M.shape[0], M.shape[1]))])
        _, s, Vt = np.linalg.svd(M, full_matrices=False)
        free = Vt[s <= 1e-9 * max(1.0, s[0])]
        if free.size:
            out.append((p, n_parts, nodes, free))
    return out


def describe_free(mesh, free, scale: float = 1.0, unit: str = "m") -> str:
    """The free motions of :func:`free_rigid_motions` in words, naming the part where the mesh has
    several (its node count and centroid, the coordinates times ``scale``, in ``unit``)."""
    parts = []
    for p, n_parts, nodes, F in free:
        names = MOTIONS[mesh.dim]
        words = []
        for v in F:
            big = np.flatnonzero(np.abs(v) > 0.3 * np.abs(v).max())
            # a rotation about another point than the centroid has translations too: name the rotation
            rot = big[big >= mesh.dim]
            w = " and ".join(names[i] for i in (rot if rot.size else big))
            if w not in words:
                words.append(w)
        what = ", ".join(words) if len(F) < len(names) else "every rigid motion (nothing holds it)"
        if n_parts > 1:
            c = scale * mesh.nodes[nodes].mean(axis=0)
            parts.append(f"part {p + 1} of {n_parts} ({nodes.size} nodes around "
                         f"({', '.join(f'{x:.4g}' for x in c)}) {unit}): {what}")
        else:
            parts.append(f"free: {what}")
    return "; ".join(parts)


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


#: a weight's disc must find at least this share of its area on the top face: a disc wholly on a
#: flat top integrates to 0.996-1.026 of pi R^2 by the sub-triangle rule (measured on boxes of
#: 2 x 1 x 2 to 12 x 4 x 12 cells, radii 5-37.5 mm); less means part of it hangs off the top
MIN_DISC_COVERAGE = 0.9


def disc_pressure_load(mesh, centres, radius: float, pressure, levels: int = 16) -> np.ndarray:
    """Nodal forces of a uniform pressure on a disc of the top face (y = max) of a 3D mesh.

    Parameters
    ----------
    centres : array_like (n_points, 2) or (2,)
        Disc centres (x, z) (m).
    radius : float
        Disc radius R (m), > 0.
    pressure : float or (n_points,)
        p (Pa), positive pushes into the body (-y).
    levels : int
        Each top-face triangle is cut into ``levels**2`` sub-triangles whose centroids carry
        the quadrature (the disc's edge cuts through elements, so no low-order rule is exact).
        At the rim the disc's indicator ramps linearly over one sub-triangle's size, so the
        forces move continuously with the centre (a sweep's refinement differentiates them by
        finite differences; a sharp indicator would be piecewise constant in the centre). The
        column is then scaled so that its total is exactly p pi R^2 (the weight's force),
        leaving a quadrature error in how it is spread, O(h / levels) at the disc's rim.

    Returns
    -------
    f : (n_dofs, n_points) (N).

    Raises ``ValueError`` where a disc covers less than :data:`MIN_DISC_COVERAGE` of its area
    on the top face (:func:`disc_coverage`): scaling its sliver to the whole weight would put
    the load where it is not.
    """
    f, covered = _disc_shares(mesh, centres, radius, levels)
    C = np.atleast_2d(np.asarray(centres, dtype=np.float64))
    p = np.broadcast_to(np.asarray(pressure, dtype=np.float64), (C.shape[0],))
    for k in range(C.shape[0]):
        if covered[k] <= 0:
            raise ValueError(f"the disc at (x, z) = {C[k].tolist()} m covers no part of the top face")
        if covered[k] < MIN_DISC_COVERAGE * np.pi * radius**2:
            raise ValueError(f"the disc at (x, z) = {C[k].tolist()} m covers {covered[k] / (np.pi * radius**2):.0%} "
                             "of its area on the top face")
        f[:, k] *= -p[k] * np.pi * radius**2 / covered[k]
    return f


def disc_coverage(mesh, centres, radius: float, levels: int = 16) -> np.ndarray:
    """The share of each disc's area pi R^2 that lies on the top face (n_points,), by the
    quadrature of :func:`disc_pressure_load` (about 1 where the disc lies wholly on it)."""
    return _disc_shares(mesh, centres, radius, levels)[1] / (np.pi * radius**2)


def _deformed_xz(X, u, faces):
    """(n_faces, 3, 2) the (x, z) positions of the facets' corners at displacements u (n_dofs,)."""
    x = X + u.reshape(X.shape)
    return x[faces][:, :, [0, 2]]


_BARY = {}


def _sub_centroids(levels):
    """Barycentric coordinates (levels^2, 3) of the centroids of a triangle's levels^2 sub-triangles."""
    L = int(levels)
    if L not in _BARY:
        bary = []
        for i in range(L):
            for j in range(L - i):
                bary.append(((i + 1 / 3) / L, (j + 1 / 3) / L))                 # upward sub-triangles
                if i + j < L - 1:
                    bary.append(((i + 2 / 3) / L, (j + 2 / 3) / L))             # downward ones
        bary = np.array(bary)
        _BARY[L] = np.column_stack([1 - bary.sum(axis=1), bary])
    return _BARY[L]


def _disc_face_shares(xz, centre, radius, levels, grad):
    """The disc's unscaled shares (n_faces, 3) of the facets' corners, by the sub-triangle quadrature of
    :func:`disc_pressure_load` on the facets' (x, z) corners ``xz`` (n_faces, 3, 2); with ``grad``, also their
    derivatives (n_faces, 3, 3, 2): share a of a facet by corner b's x (0) or z (1) position."""
    bary = _sub_centroids(levels)
    L = int(levels)
    nq = bary.shape[0]
    e1, e2 = xz[:, 1] - xz[:, 0], xz[:, 2] - xz[:, 0]
    cross = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    area = 0.5 * np.abs(cross)
    share = np.zeros(xz.shape[:2])
    dshare = np.zeros(xz.shape[:2] + (3, 2)) if grad else None
    # only the facets that can reach the disc: a corner within R + the facet's size + the rim ramp
    ramp_all = np.sqrt(2.0 * area) / L
    reach = np.sqrt(((xz - xz.mean(axis=1, keepdims=True)) ** 2).sum(axis=2)).max(axis=1)
    dc = np.sqrt(((xz.mean(axis=1) - centre) ** 2).sum(axis=1))
    on = np.flatnonzero(dc <= radius + reach + ramp_all)
    if on.size == 0:
        return share, dshare
    xz_, A, cr = xz[on], area[on], cross[on]
    q = np.einsum("qa,fad->fqd", bary, xz_)                                 # (n_f, n_q, 2)
    d = q - centre
    r = np.sqrt((d ** 2).sum(axis=2))                                       # (n_f, n_q)
    ramp = ramp_all[on][:, None]
    raw = 0.5 + (radius - r) / ramp
    inside = np.clip(raw, 0.0, 1.0)
    w = (A / nq)[:, None]
    share[on] = np.einsum("fq,qa->fa", inside * w, bary)
    if grad:
        e1, e2 = e1[on], e2[on]
        sg = np.sign(cr)[:, None]
        dA = np.empty((on.size, 3, 2))                    # d area / d (corner b, x or z)
        dA[:, 1] = 0.5 * sg * np.column_stack([e2[:, 1], -e2[:, 0]])
        dA[:, 2] = 0.5 * sg * np.column_stack([-e1[:, 1], e1[:, 0]])
        dA[:, 0] = -(dA[:, 1] + dA[:, 2])
        band = ((raw > 0.0) & (raw < 1.0)).astype(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            dr = np.where(r[..., None] > 0.0, d / r[..., None], 0.0)        # d r / d q (n_f, n_q, 2)
        dramp = (ramp[:, :, None] / (2.0 * A[:, None, None])) * dA        # (n_f, 3, 2)
        # d inside / d (b, c) = band (-(1/ramp) dr_c bary_b - (R - r)/ramp^2 dramp_bc)
        g1 = (band / ramp)[..., None] * dr                                  # (n_f, n_q, 2)
        g2 = band * (radius - r) / ramp ** 2                                # (n_f, n_q)
        wq = w[:, :, None]
        # sum_q bary_qa [d inside_q w + inside_q d w]
        t1 = -np.einsum("qa,qb,fqc->fabc", bary, bary, g1 * wq)
        t2 = -np.einsum("qa,fq,fbc->fabc", bary, g2 * w, dramp)
        t3 = np.einsum("qa,fq,fbc->fabc", bary, inside, dA / nq)
        dshare[on] = t1 + t2 + t3
    return share, dshare


def disc_pressure_on(X, U, faces, n_dofs, centres, radius, pressure, levels=16):
    """:func:`disc_pressure_load` on the top's facets ``faces`` where they are at displacements U (n_dofs, P)
    of the reference nodes X (n_nodes, 3): (n_dofs, P) (N), each column's total -p pi R^2 in y."""
    P = U.shape[1]
    C = np.broadcast_to(np.atleast_2d(np.asarray(centres, dtype=np.float64)), (P, 2))
    p = np.broadcast_to(np.asarray(pressure, dtype=np.float64), (P,))
    return FollowingDisc(C, radius, p, levels).on(X, U, faces, n_dofs)


def _disc_shares(mesh, centres, radius, levels):
    """(unscaled nodal shares (n_dofs, n_points), covered area (n_points,) m^2) of discs on the top
    face: the quadrature of :func:`disc_pressure_load` before it scales to the weight."""
    if mesh.dim != 3:
        raise ValueError("disc_pressure_load needs a 3D mesh; a 2D slice uses edge_pressure_load")
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be a positive length (m), got {radius}")
    C = np.atleast_2d(np.asarray(centres, dtype=np.float64))
    faces = mesh.side_faces("top")       # the top side as boundary_nodes('top') finds it
    xz = mesh.nodes[faces][:, :, [0, 2]]                                   # (n_f, 3, 2)
    f = np.zeros((mesh.n_dofs, C.shape[0]))
    rows = 3 * faces + 1                                                   # (n_f, 3) y DOFs
    covered = np.zeros(C.shape[0])
    for k in range(C.shape[0]):
        share, _ = _disc_face_shares(xz, C[k], radius, levels, False)
        np.add.at(f[:, k], rows.ravel(), share.ravel())
        covered[k] = f[:, k].sum()
    return f, covered
