"""Structured triangulations of a rectangle and point location on them.

Nodes are numbered row by row from the bottom-left corner; every triangle lists
its vertices counter-clockwise, as Section II-a of the seed paper assumes
(vertices P_i, P_j, P_k "follow the triangle T_p counterclockwise").

Degrees of freedom are interleaved: node ``i`` owns DOFs ``2 i`` (x) and
``2 i + 1`` (y).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

PATTERNS = ("right", "union_jack")


@dataclass(frozen=True)
class TriMesh:
    """A 2D linear-triangle mesh.

    Attributes
    ----------
    nodes : ndarray (n_nodes, 2)
        Initial nodal coordinates [xi, eta] (m in the engine's SI units).
    tris : ndarray (n_tris, 3) of int64
        Vertex indices of each triangle, counter-clockwise.
    """

    nodes: np.ndarray
    tris: np.ndarray
    dim = 2

    @property
    def cells(self) -> np.ndarray:
        return self.tris

    @property
    def n_nodes(self) -> int:
        return self.nodes.shape[0]

    @property
    def n_dofs(self) -> int:
        return 2 * self.nodes.shape[0]

    @property
    def n_tris(self) -> int:
        return self.tris.shape[0]

    def areas(self) -> np.ndarray:
        """Signed areas S_p (n_tris,); positive for counter-clockwise triangles."""
        return signed_areas(self.nodes, self.tris)

    def h_max(self) -> float:
        """Longest edge of the mesh (m): the mesh size used in convergence studies."""
        p = self.nodes[self.tris]
        edges = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 1], p[:, 0] - p[:, 2]], axis=1)
        return float(np.sqrt((edges**2).sum(axis=2)).max())

    def boundary_nodes(self, side: str, tol: float | None = None) -> np.ndarray:
        """Indices of nodes on one side of the bounding box ('bottom', 'top', 'left', 'right')."""
        x, y = self.nodes[:, 0], self.nodes[:, 1]
        lo, hi = self.nodes.min(axis=0), self.nodes.max(axis=0)
        tol = 1e-9 * float(max(hi - lo)) if tol is None else tol
        sel = {
            "bottom": np.abs(y - lo[1]) <= tol,
            "top": np.abs(y - hi[1]) <= tol,
            "left": np.abs(x - lo[0]) <= tol,
            "right": np.abs(x - hi[0]) <= tol,
        }
        if side not in sel:
            raise ValueError(f"side must be one of {sorted(sel)}, got {side!r}")
        idx = np.flatnonzero(sel[side])
        key = x[idx] if side in ("bottom", "top") else y[idx]
        return idx[np.argsort(key, kind="stable")]


def signed_areas(nodes: np.ndarray, tris: np.ndarray) -> np.ndarray:
    p = nodes[tris]
    d1 = p[:, 1] - p[:, 0]
    d2 = p[:, 2] - p[:, 0]
    return 0.5 * (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])


def check_mesh(nodes, tris) -> TriMesh:
    """Validate a triangulation and return it as a :class:`TriMesh`.

    Raises ``ValueError`` for an empty mesh, bad shapes, non-finite coordinates,
    out-of-range vertex indices, and clockwise or degenerate triangles.
    """
    nodes = np.ascontiguousarray(nodes, dtype=np.float64)
    tris = np.ascontiguousarray(tris, dtype=np.int64)
    if nodes.ndim != 2 or nodes.shape[1] != 2 or nodes.shape[0] < 3:
        raise ValueError(f"nodes must have shape (n_nodes >= 3, 2), got {nodes.shape}")
    if tris.ndim != 2 or tris.shape[1] != 3 or tris.shape[0] < 1:
        raise ValueError(f"tris must have shape (n_tris >= 1, 3), got {tris.shape}")
    if not np.all(np.isfinite(nodes)):
        raise ValueError("nodes contain NaN or inf")
    if tris.min() < 0 or tris.max() >= nodes.shape[0]:
        raise ValueError(f"tris index nodes outside [0, {nodes.shape[0] - 1}]")
    S = signed_areas(nodes, tris)
    scale = float(np.ptp(nodes, axis=0).max()) ** 2
    bad = np.flatnonzero(np.abs(S) <= 1e-14 * scale)
    if bad.size:
        raise ValueError(f"degenerate (zero-area) triangles: {bad[:10].tolist()}")
    cw = np.flatnonzero(S < 0)
    if cw.size:
        raise ValueError(
            f"clockwise triangles {cw[:10].tolist()}: vertices must follow each triangle "
            "counter-clockwise (seed paper, Section II-a)"
        )
    return TriMesh(nodes, tris)


def rectangle_mesh(width: float, height: float, nx: int, ny: int,
                   pattern: str = "right", origin=(0.0, 0.0)) -> TriMesh:
    """Structured triangulation of ``[x0, x0 + width] x [y0, y0 + height]``.

    Parameters
    ----------
    width, height : float
        Size of the rectangle (m). Must be positive.
    nx, ny : int
        Number of cells along x and y (>= 1).
    pattern : {'right', 'union_jack'}
        'right': every cell split by its lower-left to upper-right diagonal
        (2 nx ny triangles, a mesh with a preferred direction).
        'union_jack': crossed diagonals alternating cell by cell, a mesh
        symmetric about the rectangle's vertical centre line when nx is even.
    origin : (float, float)
        Lower-left corner (m).

    Returns
    -------
    TriMesh with ``(nx + 1) (ny + 1)`` nodes, numbered row by row.
    """
    for name, val in (("width", width), ("height", height)):
        if not (np.isfinite(val) and val > 0):
            raise ValueError(f"{name} must be a positive finite length, got {val}")
    for name, val in (("nx", nx), ("ny", ny)):
        if int(val) != val or val < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {val}")
    if pattern not in PATTERNS:
        raise ValueError(f"pattern must be one of {PATTERNS}, got {pattern!r}")
    nx, ny = int(nx), int(ny)
    xs = origin[0] + np.linspace(0.0, width, nx + 1)
    ys = origin[1] + np.linspace(0.0, height, ny + 1)
    X, Y = np.meshgrid(xs, ys)
    nodes = np.column_stack([X.ravel(), Y.ravel()])

    def nid(i, j):
        return j * (nx + 1) + i

    tris = []
    for j in range(ny):
        for i in range(nx):
            a, b, c, d = nid(i, j), nid(i + 1, j), nid(i + 1, j + 1), nid(i, j + 1)
            if pattern == "right" or (i + j) % 2 == 0:
                tris += [(a, b, c), (a, c, d)]   # diagonal a-c
            else:
                tris += [(a, b, d), (b, c, d)]   # diagonal b-d
    return check_mesh(nodes, np.array(tris, dtype=np.int64))


def locate_points(mesh: TriMesh, points) -> tuple[np.ndarray, np.ndarray]:
    """Containing triangle and barycentric weights of each point.

    Parameters
    ----------
    points : array_like (n_points, 2)
        Positions in the mesh's initial configuration (m).

    Returns
    -------
    tri : ndarray (n_points,) of int
    weights : ndarray (n_points, 3)
        Barycentric coordinates in the order of ``mesh.tris[tri]``.

    Raises ``ValueError`` naming the first point that lies outside the mesh.
    """
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    p = mesh.nodes[mesh.tris]                      # (n_tris, 3, 2)
    S2 = 2.0 * mesh.areas()
    tri = np.empty(len(pts), dtype=np.int64)
    weights = np.empty((len(pts), 3))
    tol = 1e-10
    for n, q in enumerate(pts):
        # barycentric coordinate of vertex m = area of sub-triangle opposite m / S
        lam = np.empty((mesh.n_tris, 3))
        for m in range(3):
            a, b = p[:, (m + 1) % 3], p[:, (m + 2) % 3]
            lam[:, m] = ((b[:, 0] - a[:, 0]) * (q[1] - a[:, 1])
                         - (b[:, 1] - a[:, 1]) * (q[0] - a[:, 0])) / S2
        inside = np.flatnonzero(lam.min(axis=1) >= -tol)
        if inside.size == 0:
            raise ValueError(f"point {n} at {q.tolist()} lies outside the mesh")
        t = inside[0]
        tri[n] = t
        weights[n] = lam[t]
    return tri, weights


def interpolation_matrix(mesh: TriMesh, points) -> sp.csr_matrix:
    """Sparse matrix P (2 n_points, n_dofs) with ``P @ u`` = displacements at the points.

    Rows are interleaved like the DOFs: [x_0, y_0, x_1, y_1, ...]. P1 fields are
    interpolated exactly by the barycentric weights of the containing triangle.
    """
    tri, w = locate_points(mesh, points)
    rows, cols, vals = [], [], []
    for n in range(len(tri)):
        for m in range(3):
            node = mesh.tris[tri[n], m]
            for d in range(2):
                rows.append(2 * n + d)
                cols.append(2 * node + d)
                vals.append(w[n, m])
    return sp.csr_matrix((vals, (rows, cols)), shape=(2 * len(tri), mesh.n_dofs))
