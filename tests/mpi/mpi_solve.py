"""Run by tests/mpi/test_mpi.py under ``mpiexec -n N python -m mpi4py``: solve a 2D channel
(Poiseuille, non-linear closure, P2, a wall datum on one side so the field is 2D) and
save every owned DOF's coordinates and shear rate (gathered on rank 0) to an .npz file."""

import sys

import numpy as np

from nonlocal_fem._dolfinx import MPI
from nonlocal_fem.model.flows import Poiseuille
from nonlocal_fem.fem.forms import ShearRate
from nonlocal_fem.fem.mesh import rectangle
from nonlocal_fem.model.rheology import ClusterLength, Grain, LinearLaw, NonlocalModel
from nonlocal_fem.fem.solve import Problem, SolverOptions, solve


def main(out, linear_solver):
    H = 40e-3
    model = NonlocalModel(Grain(1e-3, 2500.0), LinearLaw(), ClusterLength(0.55))
    flow = Poiseuille(H=H, P=1000.0, g=7.0, rho=2500.0)
    # a y-dependent wall datum on the sides too, so the field is truly 2D
    bcs = [ShearRate("bottom", 30.0), ShearRate("top", 30.0), ShearRate("left", 5.0)]
    sol = solve(Problem(rectangle(20e-3, H, 24, 48), model, flow, bcs),
                SolverOptions(degree=2, linear_solver=linear_solver, rtol=1e-12))
    V = sol.gdot.function_space
    n = V.dofmap.index_map.size_local
    x = V.tabulate_dof_coordinates()[:n, :2]
    data = MPI.COMM_WORLD.gather((x, sol.gdot.x.array[:n].copy()), root=0)
    if MPI.COMM_WORLD.rank == 0:
        xs = np.vstack([d[0] for d in data])
        gs = np.concatenate([d[1] for d in data])
        order = np.lexsort((np.round(xs[:, 1], 12), np.round(xs[:, 0], 12)))
        np.savez(out, x=xs[order], g=gs[order], iterations=sol.info["newton_iterations"])


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
