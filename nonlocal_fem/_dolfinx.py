"""The one place that imports DOLFINx: ``dolfinx_solver`` first (it orders MPI ahead of
the compiled bindings), then dolfinx and petsc4py. Every other module imports them from
here.
"""

import dolfinx_solver  # noqa: F401  (must precede dolfinx and petsc4py)

import dolfinx  # noqa: E402
import dolfinx.fem.petsc  # noqa: E402,F401
import dolfinx.io  # noqa: E402,F401
import dolfinx.io.gmsh  # noqa: E402,F401
import ufl  # noqa: E402
from mpi4py import MPI  # noqa: E402
from petsc4py import PETSc  # noqa: E402

__all__ = ["dolfinx", "ufl", "MPI", "PETSc"]
