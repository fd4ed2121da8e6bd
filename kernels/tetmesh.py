"""Linear-tetrahedron meshes: structured boxes, meshes read with meshio, point location.

The 3D counterpart of :mod:`kernels.mesh`. Axes: x across the object, y vertical (up, the
floor at y = min), z the depth that a 2D scene takes as its out-of-plane thickness, so a
2D model is the x-y section of the 3D one.

Degrees of freedom are interleaved: node ``i`` owns DOFs ``3 i`` (x), ``3 i + 1`` (y) and
``3 i + 2`` (z). Every tetrahedron lists its vertices with a positive signed volume
(``det[x1 - x0, x2 - x0, x3 - x0] > 0``).
"""
from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from functools import cached_property
from itertools import permutations

import numpy as np
import scipy.sparse as sp

from .mesh import check_nodes_used, facet_counts, side_facets, side_nodes

TET_PATTERNS = ("kuhn", "mirrored")
SIDES = {"left": (0, 0), "right": (0, 1), "bottom": (1, 0), "top": (1, 1), "front": (2, 0), "back": (2, 1)}
#: cell types of meshio below a volume: boundary tags in a mesh file, ignored by the 3D reader
SURFACE_CELLS = ("vertex", "line", "triangle", "quad", "polygon")
#: side -> (axis, +1 for the max face / -1 for the min face), as kernels.mesh.side_nodes takes them
SIDES_SIGNED = {k: (a, 1 if hi else -1) for k, (a, hi) in SIDES.items()}


@dataclass(frozen=True)
class TetMesh:
    """A 3D linear-tetrahedron mesh.

    Attributes
    ----------
    nodes : ndarray (n_nodes, 3)
        Initial nodal coordinates [x, y, z] (m in the engine's SI units).
    tets : ndarray (n_tets, 4) of int64
        Vertex indices of each tetrahedron, positively oriented.
    """

    nodes: np.ndarray
    tets: np.ndarray
    dim = 3

    @property
    def cells(self) -> np.ndarray:
        return self.tets

    @property
    def n_nodes(self) -> int:
        return self.nodes.shape[0]

    @property
    def n_dofs(self) -> int:
        return 3 * self.nodes.shape[0]

    @property
    def n_tets(self) -> int:
        return self.tets.shape[0]

    def volumes(self) -> np.ndarray:
        """Signed volumes V_p (n_tets,) (m^3); positive for every tet of a checked mesh."""
        return signed_volumes(self.nodes, self.tets)

    def h_max(self) -> float:
        """Longest edge of the mesh (m): the mesh size used in convergence studies."""
        p = self.nodes[self.tets]
        e = np.stack([p[:, b] - p[:, a] for a in range(4) for b in range(a + 1, 4)], axis=1)
        return float(np.sqrt((e**2).sum(axis=2)).max())

    def boundary_nodes(self, side: str) -> np.ndarray:
        """Nodes on one face of the bounding box: 'left'/'right' (x), 'bottom'/'top' (y),
        'front'/'back' (z min/max); sorted by their coordinates (x, then z, then y).

        Found from the surface triangles (:meth:`boundary_faces`) whose outward normal lies
        within :data:`kernels.mesh.SIDE_ANGLE_DEG` of the face's axis and whose nodes lie within
        :data:`kernels.mesh.SIDE_BAND` of the bounding box's face, as in 2D
        (:meth:`kernels.mesh.TriMesh.boundary_nodes`); a structured box gets exactly its faces."""
        return side_nodes(self.nodes, self.boundary_faces(), side, SIDES_SIGNED)

    def side_faces(self, side: str) -> np.ndarray:
        """Surface triangles (n, 3), outward-oriented, on one face of the bounding box, by the
        rule of :meth:`boundary_nodes` (the weight's disc acts on the 'top' ones)."""
        return side_facets(self.nodes, self.boundary_faces(), side, SIDES_SIGNED)

    def boundary_faces(self) -> np.ndarray:
        """Triangles (n_faces, 3) of the surface: tet faces that belong to one tet only,
        oriented with outward normals."""
        return self._boundary_faces

    @cached_property
    def _boundary_faces(self) -> np.ndarray:
        faces, shared = _faces(self.tets)
        return faces[shared == 1]


def _faces(tets):
    """Every tet's four faces (4 n_tets, 3), each ordered so that (b - a) x (c - a) points away
    from the opposite vertex (outward for a positive tet), and how many tets share each."""
    t = tets
    faces = np.concatenate([t[:, [1, 2, 3]], t[:, [0, 3, 2]], t[:, [0, 1, 3]], t[:, [0, 2, 1]]])
    n = int(t.max()) + 1 if t.size else 1
    if float(n) ** 3 < 2.0**62:          # one integer key per face (MAX_NODES keeps 3D meshes here)
        return faces, facet_counts(faces, n)
    _, inv, cnt = np.unique(np.sort(faces, axis=1), axis=0, return_inverse=True, return_counts=True)
    return faces, cnt[inv.ravel()]


def signed_volumes(nodes: np.ndarray, tets: np.ndarray) -> np.ndarray:
    p = nodes[tets]
    d1, d2, d3 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]
    return np.einsum("ij,ij->i", d1, np.cross(d2, d3)) / 6.0


def check_tet_mesh(nodes, tets, where: str = "the mesh") -> TetMesh:
    """Validate a tetrahedral mesh and return it as a :class:`TetMesh`.

    Negatively oriented tets are re-ordered (a file's vertex order is a convention, not
    geometry). Raises ``ValueError`` naming ``where`` for an empty mesh, bad shapes,
    non-finite coordinates, indices out of range, repeated vertices, degenerate (flat)
    tets, nodes that belong to no tet (they would make the stiffness singular) and faces
    shared by more than two tets (a non-manifold or overlapping mesh).
    """
    nodes = np.ascontiguousarray(nodes, dtype=np.float64)
    tets = np.array(tets, dtype=np.int64, copy=True)
    if nodes.ndim != 2 or nodes.shape[1] != 3 or nodes.shape[0] < 4:
        raise ValueError(f"{where}: nodes must have shape (n_nodes >= 4, 3), got {nodes.shape}")
    if tets.ndim != 2 or tets.shape[1] != 4 or tets.shape[0] < 1:
        raise ValueError(f"{where}: tetrahedra must have shape (n_tets >= 1, 4), got {tets.shape}")
    if not np.all(np.isfinite(nodes)):
        raise ValueError(f"{where}: node coordinates contain NaN or inf")
    if tets.min() < 0 or tets.max() >= nodes.shape[0]:
        raise ValueError(f"{where}: tetrahedra index nodes outside [0, {nodes.shape[0] - 1}]")
    s = np.sort(tets, axis=1)
    rep = np.flatnonzero((np.diff(s, axis=1) == 0).any(axis=1))
    if rep.size:
        raise ValueError(f"{where}: tetrahedra with a repeated vertex: {rep[:10].tolist()}")
    V = signed_volumes(nodes, tets)
    scale = float(np.ptp(nodes, axis=0).max()) ** 3
    bad = np.flatnonzero(np.abs(V) <= 1e-14 * scale)
    if bad.size:
        raise ValueError(f"{where}: {bad.size} degenerate (zero-volume) tetrahedra, e.g. {bad[:10].tolist()}")
    neg = V < 0
    tets[neg] = tets[neg][:, [0, 2, 1, 3]]
    check_nodes_used(nodes.shape[0], tets, "tetrahedron", where)
    faces, shared = _faces(tets)
    if shared.max() > 2:
        raise ValueError(f"{where}: {np.unique(np.sort(faces[shared > 2], axis=1), axis=0).shape[0]} face(s) shared by more than two tetrahedra "
                         "(overlapping or non-manifold mesh)")
    p = nodes[faces[shared == 1]]
    enclosed = np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0
    if abs(np.abs(V).sum() - enclosed) > 1e-9 * np.abs(V).sum():
        # reoriented tets that overlap their neighbours: the tets fill more than their surface
        raise ValueError(f"{where}: the tetrahedra overlap (their volumes sum to {np.abs(V).sum():.6g}, "
                         f"the surface encloses {enclosed:.6g}): a tangled or inverted mesh")
    return TetMesh(nodes, np.ascontiguousarray(tets))


def _kuhn_cube():
    """The 6 tets of the unit cube around its main diagonal (local vertex ids 0..7, bit
    a of the id = offset along axis a)."""
    tets = []
    for perm in permutations(range(3)):
        v, path = 0, [0]
        for a in perm:
            v |= 1 << a
            path.append(v)
        tets.append(path)
    return np.array(tets, dtype=np.int64)


def box_mesh(width: float, height: float, depth: float, nx: int, ny: int, nz: int,
             pattern: str = "mirrored", origin=(0.0, 0.0, 0.0)) -> TetMesh:
    """Structured tetrahedral mesh of ``[0, width] x [0, height] x [0, depth]`` (+ origin).

    Parameters
    ----------
    width, height, depth : float
        Size along x, y (vertical) and z (m), > 0.
    nx, ny, nz : int
        Cells along x, y, z (>= 1); each hexahedral cell is split into 6 tets around
        one of its diagonals (Kuhn's subdivision).
    pattern : {'mirrored', 'kuhn'}
        'kuhn': every cell split around the same diagonal (a mesh with a preferred
        direction). 'mirrored': the cell pattern reflected in each axis whose cell index
        is odd, so the mesh is conforming and mirror-symmetric about the mid-planes
        when the cell counts are even (the 3D counterpart of 'union_jack').

    Returns
    -------
    TetMesh with ``(nx + 1)(ny + 1)(nz + 1)`` nodes, numbered x fastest, then y, then z,
    and ``6 nx ny nz`` tets.
    """
    for name, val in (("width", width), ("height", height), ("depth", depth)):
        if not (np.isfinite(val) and val > 0):
            raise ValueError(f"{name} must be a positive finite length, got {val}")
    for name, val in (("nx", nx), ("ny", ny), ("nz", nz)):
        if int(val) != val or val < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {val}")
    if pattern not in TET_PATTERNS:
        raise ValueError(f"pattern must be one of {TET_PATTERNS}, got {pattern!r}")
    nx, ny, nz = int(nx), int(ny), int(nz)
    xs = origin[0] + np.linspace(0.0, width, nx + 1)
    ys = origin[1] + np.linspace(0.0, height, ny + 1)
    zs = origin[2] + np.linspace(0.0, depth, nz + 1)
    Z, Y, X = np.meshgrid(zs, ys, xs, indexing="ij")
    nodes = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    i, j, k = (a.ravel() for a in np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"))
    cube = _kuhn_cube()                                          # (6, 4) local ids
    bits = np.stack([(cube >> a) & 1 for a in range(3)], axis=2)  # (6, 4, 3) offsets
    if pattern == "mirrored":
        flip = np.stack([i % 2, j % 2, k % 2], axis=1)           # (n_cells, 3)
    else:
        flip = np.zeros((i.size, 3), dtype=np.int64)
    off = bits[None] ^ flip[:, None, None, :]                    # (n_cells, 6, 4, 3)
    gi = i[:, None, None] + off[..., 0]
    gj = j[:, None, None] + off[..., 1]
    gk = k[:, None, None] + off[..., 2]
    tets = ((gk * (ny + 1) + gj) * (nx + 1) + gi).reshape(-1, 4)
    return check_tet_mesh(nodes, tets, "box mesh")


def read_tet_mesh(path, scale: float = 1.0) -> TetMesh:
    """A tetrahedral mesh from any file meshio reads (Gmsh .msh, .vtu, .xdmf, ...).

    ``scale`` multiplies the coordinates (e.g. 1e-3 for a file in mm). Every cell block
    of type 'tetra' is used; surface and line blocks (boundary tags) are ignored, and any
    other volume cell (hexahedra, wedges, 'tetra10') is refused by name, never dropped.
    Raises ``ValueError`` naming the file for an unreadable file, a file without
    tetrahedra (a 2D mesh, or second-order 'tetra10' cells: P1 needs 4-node tets), and
    every fault :func:`check_tet_mesh` finds.
    """
    import meshio

    said = io.StringIO()
    try:     # meshio prints its readers' complaints (and a coloured 'Error:') before it gives up
        with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
            m = meshio.read(str(path))
    except (Exception, SystemExit) as exc:   # meshio raises several types, and its VTK/Gmsh
        # readers call sys.exit(1) on a file they cannot parse: a bad file must not end the run
        why = " ".join((said.getvalue() or f"{type(exc).__name__}: {exc}").split())[:300]
        raise ValueError(f"mesh file {path}: meshio cannot read it ({why})") from None
    blocks = [c.data for c in m.cells if c.type == "tetra"]
    other = sorted({c.type for c in m.cells if c.type != "tetra" and not c.type.startswith(SURFACE_CELLS)})
    if other:
        # a hexahedron or second-order tet dropped without a word would leave a hole in the object
        raise ValueError(f"mesh file {path}: cells of type {other} are not modelled (the engine takes "
                         "4-node 'tetra' cells only; surface and line cells are ignored): convert them to "
                         "tetrahedra or remove them")
    if not blocks:
        kinds = sorted({c.type for c in m.cells}) or ["none"]
        raise ValueError(f"mesh file {path}: no 4-node tetrahedra ('tetra' cells); it has {kinds}")
    pts = np.asarray(m.points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"mesh file {path}: points must be 3D, got shape {pts.shape}")
    tets = np.concatenate(blocks).astype(np.int64)
    # drop points no tet uses (geometry points of a Gmsh file), renumbering the rest
    used = np.unique(tets)
    renum = np.full(pts.shape[0], -1, dtype=np.int64)
    renum[used] = np.arange(used.size)
    return check_tet_mesh(pts[used] * float(scale), renum[tets], f"mesh file {path}")


def write_tet_mesh(path, mesh: TetMesh, point_data: dict | None = None, scale: float = 1.0):
    """Write the mesh (coordinates times ``scale``) and nodal fields with meshio (.vtu, .xdmf:
    ParaView reads both). ``point_data``: name -> (n_nodes,) or (n_nodes, 3) arrays."""
    import meshio

    meshio.write(str(path), meshio.Mesh(mesh.nodes * scale, [("tetra", mesh.tets)],
                                        point_data=point_data or {}))


def barycentric(mesh: TetMesh, points) -> tuple[np.ndarray, np.ndarray]:
    """Containing tet and barycentric weights (n_points, 4) of each point (m).

    Raises ``ValueError`` naming the first point that lies outside the mesh.
    """
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    p = mesh.nodes[mesh.tets]
    T = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], axis=2)   # (n_tets, 3, 3)
    Tinv = np.linalg.inv(T)
    lo, hi = p.min(axis=1), p.max(axis=1)
    tol = 1e-10
    scale = float(np.ptp(mesh.nodes, axis=0).max())
    tet = np.empty(len(pts), dtype=np.int64)
    w = np.empty((len(pts), 4))
    for n, q in enumerate(pts):
        # bounding boxes first: a few candidates instead of every tet
        cand = np.flatnonzero(np.all((q >= lo - tol * scale) & (q <= hi + tol * scale), axis=1))
        lam = np.einsum("cij,cj->ci", Tinv[cand], q - p[cand, 0])
        lam = np.column_stack([1.0 - lam.sum(axis=1), lam])
        ok = np.flatnonzero(lam.min(axis=1) >= -tol)
        if ok.size == 0:
            raise ValueError(f"point {n} at {q.tolist()} lies outside the mesh")
        tet[n] = cand[ok[0]]
        w[n] = lam[ok[0]]
    return tet, w


def tet_interpolation_matrix(mesh: TetMesh, points, components=(0, 1, 2)) -> sp.csr_matrix:
    """Sparse P (len(components) n_points, n_dofs): ``P @ u`` = displacement components at the points.

    Rows are interleaved like the DOFs, point by point: for components (0, 1) the rows are
    [x_0, y_0, x_1, y_1, ...], the layout of a 2D scene's marker operator.
    """
    tet, w = barycentric(mesh, points)
    comps = np.asarray(components, dtype=np.int64)
    c = comps.size
    n = tet.size
    node = mesh.tets[tet]                                     # (n, 4)
    rows = (c * np.arange(n)[:, None, None] + np.arange(c)[None, None, :]) * np.ones((1, 4, 1), np.int64)
    cols = 3 * node[:, :, None] + comps[None, None, :]
    vals = np.broadcast_to(w[:, :, None], rows.shape)
    return sp.csr_matrix((vals.ravel(), (rows.ravel(), cols.ravel())), shape=(c * n, mesh.n_dofs))
