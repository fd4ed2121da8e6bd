"""Finite-element numerics of the seed paper: meshes (triangles, and tetrahedra for 3D scenes), element matrices (eqs. 1-6), material
models (eqs. 10-15), CSM constraints (eqs. 7-9) and fixed-step RK4 over a KKT factorization.

Units: SI throughout (m, kg, s, N, Pa, Pa s). The paper's own demonstrations are unit-free
and run in the same code with their numbers taken as SI values.

``kernels`` never imports ``sweep``.
"""
from .constraints import (ConstraintGroup, ConstraintSchedule, ConstraintSet, FollowingDisc, FollowingPressure,
                          Load, PiecewiseLinear, disc_pressure_load, edge_pressure_load, fixed_floor, point_load,
                          pushed_nodes, rigid_body_modes, rigid_punch, sliding_floor)
from .elements import (ConnectionOperator, assemble, connection_matrices, element_dofs,
                       lame_parameters, lumped_mass)
from .exact import correspondence_applies, creep_compliance_integral, simulate_exact
from .integrators import (KIND_NAMES, RK4_IMAG_LIMIT, RK4_REAL_LIMIT, rk4_amplification,
                          rk4_stable_step, rk4_stable_steps)
from .kkt import KKTFactorization
from .materials import MODELS, MaterialBatch, creep_compliance, material_batch, material_faults
from .misfit import marker_misfit
from .mesh import TriMesh, check_mesh, interpolation_matrix, locate_points, rectangle_mesh
from .tetmesh import (TetMesh, barycentric, box_mesh, check_tet_mesh, read_tet_mesh,
                      tet_interpolation_matrix, write_tet_mesh)
from .problem import FORMS, FEProblem, SimulationResult, UnstableError, simulate, stability

__version__ = "0.1.0"
