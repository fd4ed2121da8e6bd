"""Volumetric locking of the engine's 3D P1 tetrahedra, against a converged P2 reference (scikit-fem).

Scene: the paper's ultrasonic agar block in 3D (SI units): W x H x D = 75 x 30 x 75 mm (x across,
y up with the floor at y = 0, z depth), a 500 g cylindrical weight (diameter 40 mm) standing centred
on the top face as a uniform pressure p = F / (pi R^2), F = 0.5 * 9.80665 N, R = 20 mm, on the disc
centred at (x, z) = (W/2, D/2). Linear elastic, E = 1e4 Pa (displacements scale as 1/E: errors are
reported in mm at this E and relative to the largest marker displacement). Floors: 'sliding'
(bottom y held, the kernels' pins for the rigid motions) and 'fixed' (every bottom DOF held).
Markers: the 25 points of the plane z = D/2 at y in {6, 10, 14, 18, 22} mm and
x = W/2 + {-18, -9, 0, 10.5, 21} mm; their x and y displacement components are compared.

For nu in {0.2, 0.3, 0.4, 0.45, 0.49}, both box patterns ('mirrored', 'kuhn') and P1 levels
(6,3,6), (12,5,12), (24,10,24), (30,12,30) cells, it measures:

* ``err_mm``: max over the markers of |u_P1 - u_ref| (the Euclidean norm of the (x, y) error) in mm,
  and ``err_rel`` = err_mm / max marker |u_ref|, and ``ok`` = err_mm <= 0.1 mm (the budget);
* the same for a remedy, the node-averaged volumetric stiffness (average nodal dilatation,
  Bonet & Burton 1998): J_lam_bar = D^T diag(1/V_n) D, D[a, :] = sum over the tets e at node a of
  (V_e / 4) (div row of e), V_n[a] = sum of V_e / 4; K_bar = lam J_lam_bar + mu J_mu.

P1 is the engine's own: ``connection_matrices`` + ``assemble``, ``disc_pressure_load``,
``sliding_floor`` / ``fixed_floor``, ``tet_interpolation_matrix``; the floor DOFs are eliminated.

Reference: scikit-fem ``ElementVector(ElementTetP2())``, ``linear_elasticity``, on a quarter of the
block ([W/2, W] x [0, H] x [D/2, D], symmetry planes u_x = 0 at x = W/2 and u_z = 0 at z = D/2: the
scene is symmetric in both, and the symmetry planes also remove the rigid motions that the full model
pins), on two uniform levels; the finer one is the reference, their difference is reported
(``reference.level_diff_mm``). A full-block P2 solve with the kernels' pins checks the quarter
reduction (``checks.p2_quarter_vs_full_mm``). The disc load is a facet LinearForm with the sharp
indicator of the disc, integrated with the sub-triangle centroid rule of ``disc_pressure_load``
(48^2 points per facet instead of its 16^2) and rescaled to the exact total p pi R^2 / 4, as the
kernel rescales. How much the load rule moves the markers is reported: P2 with 16^2 vs 48^2 points
(``load_rule16_vs_48_mm``); P1 with the kernel's levels 16 vs 64 (``load_levels_16_vs_64_mm``) and
the kernel's load vs the reference's rule on the P1 mesh (``load_kernel_vs_reference_rule_mm``:
the part of the P1 - P2 difference that is the load's, not the element's). Also checked: the
kernel's assembled P1 stiffness and its disc load against scikit-fem's P1 with the sharp 16^2 rule
on one mesh (``checks.p1_vs_skfem``; a load deviation there is the kernel's rim treatment).

Solves: the floor DOFs eliminated, a METIS nested-dissection order, SuperLU (symmetric mode, no
pivoting: the reduced matrices are SPD). For one mesh and floor, every nu shares the pencil
K(nu) = mu (J_mu + r J_lam), r = lam / mu = 2 nu / (1 - 2 nu): the matrix is factorized once at
nu = 0.4 and the other nu are solved by CG preconditioned with that factorization (the preconditioned
spectrum lies in [min(1, r/r0), max(1, r/r0)]; 10-35 iterations to a relative residual of 1e-8,
the solution then within ~1e-9 of a direct solve's, relative).
The node-averaged variant is factorized in its mixed form (see ``PencilSolver``). Both shortcuts are
checked against plain direct solves of the assembled matrices (``checks.solver_rel_dev``).

    python benchmarks/locking_3d.py                  # default: ~5 min on the shared 2-core VM, 3.3 GB peak
    python benchmarks/locking_3d.py --quick          # P1 up to (24,10,24), P2 (6,5,6)/(8,7,8): ~80 s
    python benchmarks/locking_3d.py --out PATH       # JSON elsewhere (default benchmarks/locking_3d.json)
"""
from __future__ import annotations

import argparse
import datetime
import gc
import json
import os
import platform
import resource
import sys
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
import scipy.sparse.linalg as spl  # noqa: E402

from kernels import (assemble, box_mesh, connection_matrices, disc_pressure_load,  # noqa: E402
                     fixed_floor, lame_parameters, sliding_floor, tet_interpolation_matrix)

W, H, D = 0.075, 0.030, 0.075
R = 0.020
FORCE = 0.5 * 9.80665
P = FORCE / (np.pi * R**2)
E = 1.0e4
NUS = (0.2, 0.3, 0.4, 0.45, 0.49)
NU0 = 0.4                      # the nu whose factorization preconditions the others
BUDGET_MM = 0.1
MARKER_DX_MM = (-18.0, -9.0, 0.0, 10.5, 21.0)
MARKER_Y_MM = (6.0, 10.0, 14.0, 18.0, 22.0)
P1_LEVELS = ((6, 3, 6), (12, 5, 12), (24, 10, 24), (30, 12, 30))
P2_LEVELS = ((12, 10, 12), (16, 13, 16))      # quarter block cells: check level, reference level
QUICK_P1 = ((6, 3, 6), (12, 5, 12), (24, 10, 24))
QUICK_P2 = ((6, 5, 6), (8, 7, 8))
PATTERNS = ("mirrored", "kuhn")
FLOORS = ("sliding", "fixed")
P2_QUAD = 48                   # sub-triangle levels of the P2 disc-load rule (the kernel uses 16)
CG_RTOL = 1e-8


def marker_points():
    """(25, 3) marker points (m), y outer, x inner (the order of every marker array here)."""
    return np.array([[W / 2 + dx * 1e-3, y * 1e-3, D / 2] for y in MARKER_Y_MM for dx in MARKER_DX_MM])


def ratio(nu):
    return 2.0 * nu / (1.0 - 2.0 * nu)


def maxrss_gb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6


# ----------------------------------------------------------------------------- solver

def nd_permutation(A):
    """METIS nested-dissection order of the (symmetrized) pattern of A."""
    import pymetis

    G = sp.csr_matrix(A, copy=True)
    G.data[:] = 1.0
    G = (G + G.T).tocsr()      # a structurally symmetric graph: METIS crashes on an asymmetric one
    G.setdiag(0)
    G.eliminate_zeros()
    G.sort_indices()
    perm, _ = pymetis.nested_dissection(pymetis.CSRAdjacency(G.indptr, G.indices))
    return np.asarray(perm, dtype=np.int64)


class PencilSolver:
    """Solves (J_mu + r J_vol) x = b on the free DOFs for several r: one SuperLU factorization at r0,
    preconditioned CG for the others.

    J_vol is either an assembled matrix (``J_lam``) or the node-averaged D^T diag(1/V_n) D given as
    (``D``, ``Vn``); the latter is factorized in its sparser mixed (quasi-definite) form
    [[J_mu, D^T], [D, -diag(V_n) / r0]], whose Schur complement is J_mu + r0 D^T diag(1/V_n) D:
    D^T diag(1/V_n) D couples nodes two elements apart, the mixed form only neighbours (3x fewer
    factor entries, 3x faster on the P1 meshes here; the results agree to 1e-13)."""

    def __init__(self, J_mu, free, r0, J_lam=None, D=None, Vn=None):
        t = time.perf_counter()
        self.free = free
        self.n = free.size
        self.Jm = J_mu[free][:, free].tocsr()
        self.r0 = r0
        if J_lam is not None:
            self.Jl = J_lam[free][:, free].tocsr()
            self.D = None
            K0 = (self.Jm + r0 * self.Jl).tocsr()
        else:
            self.Jl = None
            self.D = D[:, free].tocsr()
            self.DT = self.D.T.tocsr()
            self.Vn = Vn
            K0 = sp.bmat([[self.Jm, self.DT], [self.D, -sp.diags(Vn / r0)]], format="csr")
        self.N = K0.shape[0]
        self.perm = nd_permutation(K0)
        self.lu = spl.splu(K0[self.perm][:, self.perm].tocsc(), permc_spec="NATURAL",
                           diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
        self.factor_s = time.perf_counter() - t
        self.factor_nnz = int(self.lu.L.nnz + self.lu.U.nnz)
        self.cg_iterations = {}

    def _matvec(self, r, x):
        if self.D is None:
            return self.Jm @ x + r * (self.Jl @ x)
        return self.Jm @ x + r * (self.DT @ ((self.D @ x) / self.Vn))

    def _apply_k0_inv(self, b):
        """(J_mu + r0 J_vol)^-1 b, b (n,) on the free DOFs."""
        ext = np.zeros(self.N)
        ext[: self.n] = b
        y = np.empty(self.N)
        y[self.perm] = self.lu.solve(ext[self.perm])
        return y[: self.n]

    def solve(self, b, r):
        """b (n_dofs,) or (n_dofs, k): the full vector(s); returns full x with zeros on fixed DOFs."""
        b = np.asarray(b, dtype=np.float64)
        B = b.reshape(b.shape[0], -1)[self.free]
        Y = np.empty_like(B)
        A = spl.LinearOperator((self.n, self.n), matvec=lambda x: self._matvec(r, x), dtype=np.float64)
        M = spl.LinearOperator((self.n, self.n), matvec=self._apply_k0_inv, dtype=np.float64)
        for k in range(B.shape[1]):
            y0 = self._apply_k0_inv(B[:, k])
            if r == self.r0:
                Y[:, k] = y0
                continue
            it = [0]
            Y[:, k], info = spl.cg(A, B[:, k], x0=y0, M=M, rtol=CG_RTOL, maxiter=500,
                                   callback=lambda _x: it.__setitem__(0, it[0] + 1))
            if info != 0:
                raise RuntimeError(f"CG did not converge (r = {r}, info = {info})")
            self.cg_iterations[float(r)] = it[0]
        X = np.zeros((b.shape[0], B.shape[1]))
        X[self.free] = Y
        return X.reshape(b.shape)


# ----------------------------------------------------------------------------- P1 (the kernels)

def tet_gradients(mesh):
    """Shape-function gradients g (n_tets, 4, 3) and volumes (n_tets,)."""
    p = mesh.nodes[mesh.tets]
    T = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]], axis=2)
    Ti = np.linalg.inv(T)                        # rows: grad N_1..3
    g = np.concatenate([-Ti.sum(axis=1, keepdims=True), Ti], axis=1)
    return g, np.linalg.det(T) / 6.0


def averaged_volumetric(mesh):
    """D (n_nodes, n_dofs) and V_n (n_nodes,) of J_lam_bar = D^T diag(1/V_n) D, the node-averaged
    dilatation (Bonet & Burton 1998); also the tets' gradients and volumes."""
    g, V = tet_gradients(mesh)
    ne = mesh.n_tets
    div = g.reshape(ne, 12)                      # d(div u)/d u[3 b + i] = g_b,i
    dofs = (3 * mesh.tets[:, :, None] + np.arange(3)).reshape(ne, 12)
    rows = np.repeat(mesh.tets, 12, axis=1)       # (ne, 4 * 12): node a of the tet, then its 12 DOFs
    cols = np.tile(dofs, (1, 4))
    vals = np.tile((V[:, None] / 4.0) * div, (1, 4))
    Dm = sp.csr_matrix((vals.ravel(), (rows.ravel(), cols.ravel())), shape=(mesh.n_nodes, mesh.n_dofs))
    Vn = np.zeros(mesh.n_nodes)
    np.add.at(Vn, mesh.tets.ravel(), np.repeat(V / 4.0, 4))
    return Dm, Vn, g, V


def p1_reference_rule_load(mesh, Lq=P2_QUAD):
    """The P1 nodal forces of the disc pressure integrated with the P2 reference's rule (sharp
    indicator, Lq^2 sub-triangle points per facet, rescaled to p pi R^2), on the kernel's mesh:
    scikit-fem's ElementTriP1 on the top face's triangles (a 2D mesh in (x, z)), the forces put on
    the y DOFs of the top nodes."""
    from skfem import CellBasis, ElementTriP1, LinearForm, MeshTri

    y_top = mesh.nodes[:, 1].max()
    faces = mesh.boundary_faces()
    faces = faces[np.all(np.abs(mesh.nodes[faces, 1] - y_top) <= 1e-12, axis=1)]
    top, local = np.unique(faces, return_inverse=True)
    m2 = MeshTri(mesh.nodes[top][:, [0, 2]].T.copy(), local.reshape(faces.shape).T.copy())
    basis = CellBasis(m2, ElementTriP1(), quadrature=subtriangle_rule(Lq))

    @LinearForm
    def pressure(v, w):
        return -P * v * ((w.x[0] - W / 2) ** 2 + (w.x[1] - D / 2) ** 2 <= R**2)

    f_top = pressure.assemble(basis)
    f = np.zeros(mesh.n_dofs)
    f[3 * top + 1] = f_top * (-P * np.pi * R**2 / f_top.sum())
    return f


def p1_fixed_dofs(mesh, floor):
    grp = sliding_floor(mesh) if floor == "sliding" else fixed_floor(mesh)
    return np.unique(grp.A.tocsc().indices)


def p1_markers(obs, u):
    """Marker displacements (25, 2) mm from the interleaved [x0, y0, x1, y1, ...] operator."""
    return (obs @ u).reshape(-1, 2) * 1e3


def run_p1(level, pattern, nus, log):
    """P1 markers (mm) for both floors and both volumetric variants, plus timings and checks."""
    t0 = time.perf_counter()
    mesh = box_mesh(W, H, D, *level, pattern=pattern)
    J_lam_e, J_mu_e = connection_matrices(mesh, None)
    J_lam, J_mu = assemble(mesh, J_lam_e), assemble(mesh, J_mu_e)
    Dm, Vn, g, V = averaged_volumetric(mesh)
    # the kernel's element matrices against the gradients computed here (a check of both)
    Jl_np = V[:, None, None] * np.einsum("ei,ej->eij", g.reshape(-1, 12), g.reshape(-1, 12))
    jl_dev = float(np.abs(Jl_np - J_lam_e).max() / np.abs(J_lam_e).max())
    f = np.column_stack([disc_pressure_load(mesh, [[W / 2, D / 2]], R, P)[:, 0],
                         disc_pressure_load(mesh, [[W / 2, D / 2]], R, P, levels=64)[:, 0],
                         p1_reference_rule_load(mesh)])
    obs = tet_interpolation_matrix(mesh, marker_points(), (0, 1))
    setup_s = time.perf_counter() - t0
    out = dict(level=list(level), pattern=pattern, nodes=int(mesh.n_nodes), tets=int(mesh.n_tets),
               dofs=int(mesh.n_dofs), h_max_mm=mesh.h_max() * 1e3, setup_s=setup_s,
               J_lam_element_rel_dev=jl_dev, cases={})
    for floor in FLOORS:
        fixed = p1_fixed_dofs(mesh, floor)
        free = np.setdiff1d(np.arange(mesh.n_dofs), fixed)
        for variant, vol in (("p1", dict(J_lam=J_lam)), ("p1_bar", dict(D=Dm, Vn=Vn))):
            t = time.perf_counter()
            S = PencilSolver(J_mu, free, ratio(NU0), **vol)
            res = {}
            for nu in nus:
                _, mu = lame_parameters(E, nu)
                if nu == NU0:
                    u2 = S.solve(f / mu, ratio(nu))
                    res[nu] = p1_markers(obs, u2[:, 0])
                    load_sens = float(np.abs(p1_markers(obs, u2[:, 1]) - res[nu]).max())
                    load_ref_rule = float(np.abs(p1_markers(obs, u2[:, 2]) - res[nu]).max())
                else:
                    res[nu] = p1_markers(obs, S.solve(f[:, 0] / mu, ratio(nu)))
            dt = time.perf_counter() - t
            out["cases"][(floor, variant)] = dict(
                markers=res, solve_s=dt, factor_s=S.factor_s, factor_nnz=S.factor_nnz,
                cg_iterations={str(k): v for k, v in S.cg_iterations.items()},
                load_levels_16_vs_64_mm=load_sens, load_kernel_vs_reference_rule_mm=load_ref_rule,
                free_dofs=int(free.size))
            log(f"  P1 {pattern:8s} {str(level):13s} {floor:7s} {variant:6s} nodes {mesh.n_nodes:6d} "
                f"factor {S.factor_s:5.1f}s total {dt:5.1f}s  nnz(LU) {S.factor_nnz / 1e6:6.1f}M  "
                f"rss {maxrss_gb():.1f} GB")
            del S
            gc.collect()
    return mesh, out


# ----------------------------------------------------------------------------- P2 reference (scikit-fem)

def subtriangle_rule(L):
    """The centroids of the L^2 sub-triangles of the reference triangle (the rule of
    ``disc_pressure_load``): points (2, L^2) and weights summing to 1/2."""
    pts = []
    for i in range(L):
        for j in range(L - i):
            pts.append(((i + 1 / 3) / L, (j + 1 / 3) / L))
            if i + j < L - 1:
                pts.append(((i + 2 / 3) / L, (j + 2 / 3) / L))
    X = np.array(pts).T
    return X, np.full(X.shape[1], 0.5 / X.shape[1])


def disc_load(basis, mesh, Lq, quarter):
    """Facet load of the disc pressure (N), rescaled to the exact total; and the rule's area ratio."""
    from skfem import FacetBasis, LinearForm

    top = mesh.facets_satisfying(lambda x: np.isclose(x[1], H))
    # only the facets that can meet the disc carry the (expensive, Lq^2-point) rule
    xf = mesh.p[:, mesh.facets[:, top]]                                  # (3, 3 vertices, n_f)
    d = np.sqrt((xf[0] - W / 2) ** 2 + (xf[2] - D / 2) ** 2)
    edge = np.sqrt(((xf[:, [0, 1, 2]] - xf[:, [1, 2, 0]]) ** 2).sum(axis=0)).max()
    top = top[d.min(axis=0) <= R + edge]
    fb = FacetBasis(mesh, basis.elem, facets=top, quadrature=subtriangle_rule(Lq))

    @LinearForm
    def pressure(v, w):
        inside = (w.x[0] - W / 2) ** 2 + (w.x[2] - D / 2) ** 2 <= R**2
        return -P * v[1] * inside

    f = pressure.assemble(fb)
    exact = -P * np.pi * R**2 / (4.0 if quarter else 1.0)
    return f * (exact / f.sum()), float(f.sum() / exact)


def skfem_mesh(level, quarter, pattern="mirrored"):
    from skfem import MeshTet

    if quarter:
        tm = box_mesh(W / 2, H, D / 2, *level, pattern=pattern, origin=(W / 2, 0.0, D / 2))
    else:
        tm = box_mesh(W, H, D, *level, pattern=pattern)
    return tm, MeshTet(tm.nodes.T.copy(), tm.tets.T.copy())


def p2_fixed_dofs(basis, mesh, floor, quarter):
    bot = basis.get_dofs(lambda x: np.isclose(x[1], 0.0))
    parts = [bot.all() if floor == "fixed" else bot.all("u^2")]
    if quarter:
        parts += [basis.get_dofs(lambda x: np.isclose(x[0], W / 2)).all("u^1"),
                  basis.get_dofs(lambda x: np.isclose(x[2], D / 2)).all("u^3")]
    elif floor == "sliding":       # the kernels' pins: x, z at the bottom centre, z at (W, 0, D/2)
        pc = np.argmin(((mesh.p.T - [W / 2, 0, D / 2]) ** 2).sum(axis=1))
        pr = np.argmin(((mesh.p.T - [W, 0, D / 2]) ** 2).sum(axis=1))
        parts.append(np.array([basis.nodal_dofs[0, pc], basis.nodal_dofs[2, pc], basis.nodal_dofs[2, pr]]))
    return np.unique(np.concatenate(parts))


def unit_forms(basis):
    """scikit-fem's J^lambda = (div u)(div v) and J^mu = 2 eps(u) : eps(v) (Lame constants 1, 0 and
    0, 1 of ``linear_elasticity``, written out: 4x faster to assemble; checked against it)."""
    from skfem import BilinearForm
    from skfem.helpers import ddot, sym_grad, trace

    @BilinearForm
    def divdiv(u, v, w):
        return trace(u.grad) * trace(v.grad)

    @BilinearForm
    def epseps(u, v, w):
        return 2.0 * ddot(sym_grad(u), sym_grad(v))

    return divdiv.assemble(basis).tocsr(), epseps.assemble(basis).tocsr()


def run_p2(level, nus, log, quarter=True, floors=FLOORS, Lq=P2_QUAD, sens=True):
    from skfem import Basis, ElementTetP2, ElementVector

    t0 = time.perf_counter()
    tm, mesh = skfem_mesh(level, quarter)
    basis = Basis(mesh, ElementVector(ElementTetP2()), intorder=2)
    J_lam, J_mu = unit_forms(basis)
    f, area = disc_load(basis, mesh, Lq, quarter)
    cols = [f]
    if sens:
        f16, area16 = disc_load(basis, mesh, 16, quarter)
        cols.append(f16)
    F = np.column_stack(cols)
    pts = marker_points()
    if quarter:                    # mirror the markers left of the centre: u_x flips sign there
        sgn = np.sign(pts[:, 0] - W / 2)
        pts = pts.copy()
        pts[:, 0] = W / 2 + np.abs(pts[:, 0] - W / 2)
    else:
        sgn = np.ones(len(pts))
    Pm = basis.probes(pts.T).tocsr()
    npt = len(pts)
    setup_s = time.perf_counter() - t0
    out = dict(level=list(level), quarter=quarter, nodes=int(tm.n_nodes), dofs=int(basis.N),
               h_max_mm=tm.h_max() * 1e3, setup_s=setup_s, load_rule_area_ratio=area, cases={})
    if sens:
        out["load_rule16_area_ratio"] = area16
    for floor in floors:
        t = time.perf_counter()
        free = np.setdiff1d(np.arange(basis.N), p2_fixed_dofs(basis, mesh, floor, quarter))
        S = PencilSolver(J_mu, free, ratio(NU0), J_lam=J_lam)
        res = {}
        sens_mm = None
        for nu in nus:
            _, mu = lame_parameters(E, nu)
            rhs = F / mu if nu == NU0 else F[:, 0] / mu
            U = S.solve(rhs, ratio(nu)).reshape(basis.N, -1)
            V = Pm @ U
            mk = [np.column_stack([V[:npt, k] * sgn, V[npt:2 * npt, k]]) * 1e3 for k in range(U.shape[1])]
            res[nu] = mk[0]
            if len(mk) > 1:
                sens_mm = float(np.abs(mk[1] - mk[0]).max())
        dt = time.perf_counter() - t
        out["cases"][floor] = dict(markers=res, solve_s=dt, factor_s=S.factor_s, factor_nnz=S.factor_nnz,
                                   free_dofs=int(free.size), load_rule16_vs_48_mm=sens_mm,
                                   cg_iterations={str(k): v for k, v in S.cg_iterations.items()})
        log(f"  P2 {'quarter' if quarter else 'full'} {str(level):13s} {floor:7s} dofs {basis.N:6d} "
            f"factor {S.factor_s:5.1f}s total {dt:5.1f}s  nnz(LU) {S.factor_nnz / 1e6:6.1f}M  "
            f"rss {maxrss_gb():.1f} GB")
        del S              # free the factors before the next floor's (peak memory)
        gc.collect()
    return out


def check_p2_forms(level=(4, 3, 4), nu=0.3):
    """``unit_forms`` against scikit-fem's ``linear_elasticity`` (P2, quarter mesh)."""
    from skfem import Basis, ElementTetP2, ElementVector
    from skfem.models.elasticity import linear_elasticity

    _, mesh = skfem_mesh(level, True)
    basis = Basis(mesh, ElementVector(ElementTetP2()), intorder=2)
    lam, mu = (float(a) for a in lame_parameters(E, nu))
    Jl, Jm = unit_forms(basis)
    Ks = linear_elasticity(lam, mu).assemble(basis)
    return float(abs(lam * Jl + mu * Jm - Ks).max() / abs(Ks).max())


def check_p1_against_skfem(level=(4, 3, 4), pattern="kuhn"):
    """The kernel's assembled K (nu = 0.3) and disc load against scikit-fem's P1 on one mesh."""
    from skfem import Basis, ElementTetP1, ElementVector, MeshTet
    from skfem.models.elasticity import linear_elasticity

    tm = box_mesh(W, H, D, *level, pattern=pattern)
    mesh = MeshTet(tm.nodes.T.copy(), tm.tets.T.copy())
    basis = Basis(mesh, ElementVector(ElementTetP1()), intorder=1)
    # skfem's P1 vector DOFs are interleaved like the kernels' (3 n + c); confirm
    assert np.array_equal(basis.nodal_dofs, (3 * np.arange(tm.n_nodes)[None] + np.arange(3)[:, None]))
    lam, mu = lame_parameters(E, 0.3)
    Jl, Jm = (assemble(tm, J) for J in connection_matrices(tm, None))
    K = lam * Jl + mu * Jm
    Ks = linear_elasticity(float(lam), float(mu)).assemble(basis)
    k_dev = float(abs(K - Ks).max() / abs(Ks).max())
    f_kernel = disc_pressure_load(tm, [[W / 2, D / 2]], R, P)[:, 0]
    f_skfem, _ = disc_load(basis, mesh, 16, quarter=False)
    f_dev = float(np.abs(f_kernel - f_skfem).max() / np.abs(f_skfem).max())
    f_2d = p1_reference_rule_load(tm, 16)
    return dict(level=list(level), pattern=pattern, K_rel_dev=k_dev, load_rel_dev=f_dev,
                top_face_rule_vs_facet_rule_rel_dev=float(np.abs(f_2d - f_skfem).max() / np.abs(f_skfem).max()))


def check_solvers(level=(12, 5, 12), pattern="kuhn", nu=0.49):
    """PencilSolver (PCG, and the mixed form of the averaged variant) against a direct spsolve of the
    assembled reduced matrix, both variants, sliding floor: max relative deviation of the solution."""
    mesh = box_mesh(W, H, D, *level, pattern=pattern)
    J_lam, J_mu = (assemble(mesh, J) for J in connection_matrices(mesh, None))
    Dm, Vn, _, _ = averaged_volumetric(mesh)
    J_bar = (Dm.T @ sp.diags(1.0 / Vn) @ Dm).tocsr()
    f = disc_pressure_load(mesh, [[W / 2, D / 2]], R, P)[:, 0]
    free = np.setdiff1d(np.arange(mesh.n_dofs), p1_fixed_dofs(mesh, "sliding"))
    out = {}
    for name, Jv, vol in (("p1", J_lam, dict(J_lam=J_lam)), ("p1_bar", J_bar, dict(D=Dm, Vn=Vn))):
        x = PencilSolver(J_mu, free, ratio(NU0), **vol).solve(f, ratio(nu))[free]
        xd = spl.spsolve((J_mu + ratio(nu) * Jv)[free][:, free].tocsc(), f[free])
        out[name] = float(np.abs(x - xd).max() / np.abs(xd).max())
    return out


# ----------------------------------------------------------------------------- main

def errors(m, ref):
    e = np.sqrt(((m - ref) ** 2).sum(axis=1))
    umax = float(np.sqrt((ref**2).sum(axis=1)).max())
    return dict(err_mm=float(e.max()), err_rel=float(e.max() / umax), ok=bool(e.max() <= BUDGET_MM),
                err_x_mm=float(np.abs(m[:, 0] - ref[:, 0]).max()), err_y_mm=float(np.abs(m[:, 1] - ref[:, 1]).max()),
                max_disp_mm=float(np.sqrt((m**2).sum(axis=1)).max()))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO_ROOT / "benchmarks" / "locking_3d.json"))
    ap.add_argument("--quick", action="store_true", help="coarse P1 levels and P2 reference (~1 min)")
    args = ap.parse_args(argv)
    p1_levels, p2_levels = (QUICK_P1, QUICK_P2) if args.quick else (P1_LEVELS, P2_LEVELS)
    nus = NUS
    T0 = time.perf_counter()
    load_start = list(os.getloadavg())
    log = lambda s: print(s, flush=True)  # noqa: E731

    log("checks: kernel P1 vs scikit-fem P1; quarter-block P2 vs full-block P2 with the kernels' pins")
    checks = dict(p1_vs_skfem=check_p1_against_skfem(), solver_rel_dev=check_solvers(),
                  p2_unit_forms_vs_linear_elasticity=check_p2_forms())
    q = run_p2((6, 5, 6), (0.3, 0.49), lambda s: None, quarter=True, floors=("sliding",), Lq=16, sens=False)
    fl = run_p2((12, 5, 12), (0.3, 0.49), lambda s: None, quarter=False, floors=("sliding",), Lq=16, sens=False)
    checks["p2_quarter_vs_full_mm"] = float(max(np.abs(q["cases"]["sliding"]["markers"][nu]
                                                       - fl["cases"]["sliding"]["markers"][nu]).max()
                                                for nu in (0.3, 0.49)))
    log(f"  {checks}")

    log("P2 reference (quarter block)")
    p2 = [run_p2(lev, nus, log) for lev in p2_levels]
    ref = {fl_: p2[-1]["cases"][fl_]["markers"] for fl_ in FLOORS}
    lvl_diff = {fl_: {str(nu): float(np.abs(p2[0]["cases"][fl_]["markers"][nu] - ref[fl_][nu]).max())
                      for nu in nus} for fl_ in FLOORS}
    umax = {fl_: {nu: float(np.sqrt((ref[fl_][nu] ** 2).sum(axis=1)).max()) for nu in nus} for fl_ in FLOORS}

    log("P1 (kernels, full block)")
    rows = []
    p1_meta = []
    for pattern in PATTERNS:
        for lev in p1_levels:
            _, o = run_p1(lev, pattern, nus, log)
            for (floor, variant), c in o["cases"].items():
                for nu in nus:
                    rows.append(dict(floor=floor, pattern=pattern, level=list(lev), nodes=o["nodes"],
                                     variant=variant, nu=nu, **errors(c["markers"][nu], ref[floor][nu])))
                c["markers_mm"] = {str(nu): c["markers"][nu].tolist() for nu in nus}
                del c["markers"]
            o["cases"] = {f"{k[0]}/{k[1]}": v for k, v in o["cases"].items()}
            p1_meta.append(o)
    total_s = time.perf_counter() - T0

    # ---- table
    def cell(r):
        return f"{r['err_mm']:6.3f}{' ' if r['ok'] else '*'}"

    print()
    print(f"max marker |u_P1 - u_P2| (mm, x-y norm) at E = 1e4 Pa; '*' = over the {BUDGET_MM} mm budget;"
          f" 'bar' = node-averaged J_lam;\nrel@0.49 = err / max marker |u_P2| at nu = 0.49")
    for floor in FLOORS:
        print(f"\nfloor: {floor}   max marker |u_P2| (mm): "
              + "  ".join(f"nu={nu}: {umax[floor][nu]:.3f}" for nu in nus))
        print(f"{'pattern':9s}{'level':14s}{'nodes':>7s} {'variant':7s}"
              + "".join(f"{'nu=' + str(nu):>9s}" for nu in nus) + f"{'rel@0.49':>10s}")
        for pattern in PATTERNS:
            for lev in p1_levels:
                for variant in ("p1", "p1_bar"):
                    rr = [r for r in rows if r["floor"] == floor and r["pattern"] == pattern
                          and tuple(r["level"]) == tuple(lev) and r["variant"] == variant]
                    name = "P1" if variant == "p1" else "bar"
                    print(f"{pattern:9s}{str(tuple(lev)):14s}{rr[0]['nodes']:7d} {name:7s}"
                          + "".join(f"{cell(r):>9s}" for r in rr) + f"{rr[-1]['err_rel']:10.2%}")
    print(f"\ncoarsest P1 level within the {BUDGET_MM} mm budget (it and every finer level pass), '-' = none")
    print(f"{'floor':8s}{'pattern':9s}{'variant':8s}" + "".join(f"{'nu=' + str(nu):>14s}" for nu in nus))
    summary = {}
    for floor in FLOORS:
        for pattern in PATTERNS:
            for variant in ("p1", "p1_bar"):
                cells = []
                for nu in nus:
                    oks = [r["ok"] for lev in p1_levels for r in rows if r["floor"] == floor
                           and r["pattern"] == pattern and r["variant"] == variant and r["nu"] == nu
                           and tuple(r["level"]) == tuple(lev)]
                    first = next((i for i in range(len(oks)) if all(oks[i:])), None)
                    cells.append(None if first is None else list(p1_levels[first]))
                summary[f"{floor}/{pattern}/{variant}"] = {str(nu): c for nu, c in zip(nus, cells)}
                print(f"{floor:8s}{pattern:9s}{('P1' if variant == 'p1' else 'bar'):8s}"
                      + "".join(f"{(str(tuple(c)) if c else '-'):>14s}" for c in cells))
    print(f"\nP2 reference {tuple(p2_levels[-1])} (quarter) vs {tuple(p2_levels[0])}: max marker diff (mm) "
          + "; ".join(f"{fl_}: {max(lvl_diff[fl_].values()):.4f}" for fl_ in FLOORS))
    print("P2 disc-load rule 16^2 vs 48^2 points (mm): "
          + "; ".join(f"{fl_}: {p2[-1]['cases'][fl_]['load_rule16_vs_48_mm']:.4f}" for fl_ in FLOORS))
    fin = [o for o in p1_meta if tuple(o["level"]) == tuple(p1_levels[-1])]
    print(f"P1 {tuple(p1_levels[-1])} kernel load vs the reference's rule on the P1 mesh (mm, max over cases): "
          f"{max(c['load_kernel_vs_reference_rule_mm'] for o in fin for c in o['cases'].values()):.4f}; "
          f"kernel levels 16 vs 64: {max(c['load_levels_16_vs_64_mm'] for o in fin for c in o['cases'].values()):.4f}")
    print(f"checks: {checks}")
    print(f"total {total_s:.0f} s, peak RSS {maxrss_gb():.2f} GB")

    for o in p2:
        for fl_, c in o["cases"].items():
            c["markers_mm"] = {str(nu): c["markers"][nu].tolist() for nu in nus}
            del c["markers"]
    result = dict(
        benchmark="locking_3d",
        machine=f"2-core VM ({platform.platform()}, Python {platform.python_version()})",
        date=datetime.date.today().isoformat(),
        scene=dict(W_m=W, H_m=H, D_m=D, R_m=R, force_N=FORCE, pressure_Pa=P, E_Pa=E,
                   markers_m=marker_points().tolist(), marker_order="y outer (6..22 mm), x inner (dx -18..21 mm)",
                   compared="x and y displacement components; err = max over markers of the (x, y) error norm"),
        budget_mm=BUDGET_MM, nus=list(nus),
        reference=dict(element="scikit-fem ElementVector(ElementTetP2()), quarter block with symmetry planes",
                       levels=[list(l_) for l_ in p2_levels], reference_level=list(p2_levels[-1]),
                       level_diff_mm=lvl_diff, max_marker_disp_mm={fl_: {str(nu): v for nu, v in umax[fl_].items()}
                                                                   for fl_ in FLOORS},
                       runs=p2),
        checks=checks, rows=rows, first_passing_level=summary, p1_runs=p1_meta,
        solver=f"floor DOFs eliminated, METIS ND + SuperLU (symmetric mode) factorized at nu = {NU0}, "
               f"PCG (rtol {CG_RTOL}) for the other nu",
        total_s=total_s, peak_rss_gb=maxrss_gb(), load_average_start=load_start,
        load_average_end=list(os.getloadavg()),
    )
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
