"""Structured triangulations of a rectangle and point location on them.

Nodes are numbered row by row from the bottom-left corner; every triangle lists
its vertices counter-clockwise, as Section II-a of the seed paper assumes
(vertices P_i, P_j, P_k "follow the triangle T_p counterclockwise").

Degrees of freedom are interleaved: node ``i`` owns DOFs ``2 i`` (x) and
``2 i + 1`` (y).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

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

    def boundary_nodes(self, side: str) -> np.ndarray:
        """Indices of the nodes on one side ('bottom', 'top', 'left', 'right'), sorted along it.

        A side is found from the mesh's own boundary edges (edges of one triangle only), not
        from exact coordinates: an edge belongs to 'top' when its outward normal lies within
        :data:`SIDE_ANGLE_DEG` of +y and both its nodes lie within :data:`SIDE_BAND` (a fraction
        of the mesh's extent along y) of the bounding box's top; likewise for the other sides.
        A mesh file whose flat top is off by round-off or a few micrometres at one node keeps its
        whole top edge (with exact coordinates only the highest node was 'top'). A structured
        rectangle gets exactly its four sides.
        """
        return side_nodes(self.nodes, self.boundary_edges, side, SIDES_2D)

    @cached_property
    def boundary_edges(self) -> np.ndarray:
        """Edges (n_edges, 2) that belong to one triangle only, counter-clockwise around the
        mesh (the outward normal of (a, b) is (y_b - y_a, x_a - x_b))."""
        t = self.tris
        e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
        return e[facet_counts(e, self.n_nodes) == 1]


#: a boundary facet belongs to a side when its outward normal is within this angle of the
#: side's axis ...
SIDE_ANGLE_DEG = 10.0
#: ... and each of its nodes lies within this fraction of the mesh's extent along that axis
#: of the bounding box's face (0.5 % of a 25 mm block is 0.125 mm)
SIDE_BAND = 5e-3
#: side -> (axis, +1 for the max face / -1 for the min face)
SIDES_2D = {"left": (0, -1), "right": (0, 1), "bottom": (1, -1), "top": (1, 1)}


def facet_counts(facets: np.ndarray, n_nodes: int) -> np.ndarray:
    """How many times each facet (an edge or a triangle: rows of node indices, in any order)
    occurs in ``facets`` (n_facets,): 1 on the boundary, 2 inside, more where cells overlap.
    One integer key per sorted facet (a row-wise ``np.unique`` is ten times slower)."""
    s = np.sort(facets, axis=1).astype(np.int64)
    key = s[:, 0]
    for k in range(1, s.shape[1]):
        key = key * np.int64(n_nodes) + s[:, k]
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    return cnt[inv.ravel()]


def facet_normals(nodes: np.ndarray, facets: np.ndarray) -> np.ndarray:
    """Outward unit normals (n_facets, dim) of boundary facets: 2D edges listed counter-clockwise
    around the mesh, 3D triangles with (b - a) x (c - a) outward."""
    p = nodes[facets]
    if nodes.shape[1] == 2:
        d = p[:, 1] - p[:, 0]
        n = np.column_stack([d[:, 1], -d[:, 0]])
    else:
        n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def side_facets(nodes: np.ndarray, facets: np.ndarray, side: str, sides: dict) -> np.ndarray:
    """The boundary ``facets`` (rows) on one side of the bounding box: outward normal within
    :data:`SIDE_ANGLE_DEG` of the side's axis, every node within :data:`SIDE_BAND` of its face."""
    if side not in sides:
        raise ValueError(f"side must be one of {sorted(sides)}, got {side!r}")
    axis, sign = sides[side]
    lo, hi = nodes.min(axis=0), nodes.max(axis=0)
    face = hi[axis] if sign > 0 else lo[axis]
    band = SIDE_BAND * float(hi[axis] - lo[axis]) + 1e-9 * float(max(hi - lo))
    n = facet_normals(nodes, facets)
    near = np.all(np.abs(nodes[facets][:, :, axis] - face) <= band, axis=1)
    facing = sign * n[:, axis] >= np.cos(np.radians(SIDE_ANGLE_DEG))
    return facets[near & facing]


def side_nodes(nodes: np.ndarray, facets: np.ndarray, side: str, sides: dict) -> np.ndarray:
    """Nodes of the boundary ``facets`` on one side of the bounding box (see
    :meth:`TriMesh.boundary_nodes`), sorted by x, then z, then y (the 2D top and bottom by x,
    the 2D left and right by y)."""
    idx = np.unique(side_facets(nodes, facets, side, sides))
    axis = sides[side][0]
    if nodes.shape[1] == 2:
        key = nodes[idx, 0] if axis == 1 else nodes[idx, 1]
        return idx[np.argsort(key, kind="stable")]
    x, y, z = nodes[idx].T
    return idx[np.lexsort((y, z, x))]


def signed_areas(nodes: np.ndarray, tris: np.ndarray) -> np.ndarray:
    p = nodes[tris]
    d1 = p[:, 1] - p[:, 0]
    d2 = p[:, 2] - p[:, 0]
    return 0.5 * (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])


def check_mesh(nodes, tris) -> TriMesh:
    """Validate a triangulation and return it as a :class:`TriMesh`.

    Raises ``ValueError`` for an empty mesh, bad shapes, non-finite coordinates,
    out-of-range vertex indices, clockwise or degenerate triangles, a triangle listed twice,
    an edge shared by more than two triangles, triangles that overlap (their areas sum to more
    than their boundary encloses) and nodes of no triangle.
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
    # the geometry as a whole: a triangle listed twice, or two that overlap, would add their
    # stiffness where the object has one layer of material (and pass every check above)
    dup = facet_counts(tris, nodes.shape[0])
    if dup.max() > 1:
        first = np.flatnonzero(dup > 1)[:10].tolist()
        raise ValueError(f"{int((dup > 1).sum())} triangles listed more than once (the same three nodes), "
                         f"e.g. {first}: remove the repeats")
    e = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    shared = facet_counts(e, nodes.shape[0])
    if shared.max() > 2:
        bad_e = np.unique(np.sort(e[shared > 2], axis=1), axis=0)
        raise ValueError(f"{bad_e.shape[0]} edge(s) shared by more than two triangles, e.g. nodes "
                         f"{bad_e[0].tolist()} (overlapping or non-manifold mesh)")
    b = e[shared == 1]
    p = nodes[b]
    # the boundary's enclosed area (shoelace over the counter-clockwise boundary edges) equals the
    # triangles' total area exactly when no triangle overlaps another
    enclosed = 0.5 * float(np.sum(p[:, 0, 0] * p[:, 1, 1] - p[:, 1, 0] * p[:, 0, 1]))
    if abs(S.sum() - enclosed) > 1e-9 * S.sum():
        raise ValueError(f"the triangles overlap (their areas sum to {S.sum():.6g}, the boundary encloses "
                         f"{enclosed:.6g}): a tangled or folded mesh")
    check_nodes_used(nodes.shape[0], tris, "triangle")
    return TriMesh(nodes, tris)


def check_nodes_used(n_nodes: int, cells: np.ndarray, cell: str, where: str = "") -> None:
    """ValueError for nodes that belong to no cell (a free node makes the stiffness singular)."""
    used = np.zeros(n_nodes, bool)
    used[cells.ravel()] = True
    if not used.all():
        free = np.flatnonzero(~used)
        raise ValueError(f"{where + ': ' if where else ''}{free.size} node(s) belong to no {cell}, e.g. "
                         f"{free[:10].tolist()} (remove them: a free node makes the stiffness singular)")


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
    tri = np.empty(len(pts), dtype=np.int64)
    weights = np.empty((len(pts), 3))
    tol = 1e-10
    # candidates: the triangles whose bounding box (widened far beyond the barycentric tolerance)
    # holds the point, in index order, so that the first containing one is the one a test of
    # every triangle finds; the test itself is the same arithmetic, so the weights are the same bits
    x, y = mesh.nodes[mesh.tris, 0], mesh.nodes[mesh.tris, 1]        # (n_tris, 3) each
    margin = 1e-8 * float(np.ptp(mesh.nodes, axis=0).max())
    x_lo = np.minimum(np.minimum(x[:, 0], x[:, 1]), x[:, 2]) - margin
    x_hi = np.maximum(np.maximum(x[:, 0], x[:, 1]), x[:, 2]) + margin
    y_lo = np.minimum(np.minimum(y[:, 0], y[:, 1]), y[:, 2]) - margin
    y_hi = np.maximum(np.maximum(y[:, 0], y[:, 1]), y[:, 2]) + margin
    for n, q in enumerate(pts):
        cand = np.flatnonzero((x_lo <= q[0]) & (q[0] <= x_hi) & (y_lo <= q[1]) & (q[1] <= y_hi))
        pc = mesh.nodes[mesh.tris[cand]]                               # (n_cand, 3, 2)
        S2 = 2.0 * signed_areas(mesh.nodes, mesh.tris[cand])
        # barycentric coordinate of vertex m = area of sub-triangle opposite m / S
        lam = np.empty((cand.size, 3))
        for m in range(3):
            a, b = pc[:, (m + 1) % 3], pc[:, (m + 2) % 3]
            lam[:, m] = ((b[:, 0] - a[:, 0]) * (q[1] - a[:, 1])
                         - (b[:, 1] - a[:, 1]) * (q[0] - a[:, 0])) / S2
        inside = np.flatnonzero(lam.min(axis=1) >= -tol)
        if inside.size == 0:
            raise ValueError(f"point {n} at {q.tolist()} lies outside the mesh")
        tri[n] = cand[inside[0]]
        weights[n] = lam[inside[0]]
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
