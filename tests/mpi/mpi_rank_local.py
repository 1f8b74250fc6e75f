"""Run by tests/mpi/test_mpi_rank_local.py under ``mpiexec -n 2 python -m mpi4py``: a 1D
annulus whose inner part (r < R_in, where the Annular stress is undefined) lies on rank 0
only. Both ranks must raise (rank 0 the ValueError, rank 1 a RemoteError with its
message), so each prints one line and the job ends instead of hanging."""

import sys

from nonlocal_fem._dolfinx import MPI
from nonlocal_fem.model.flows import Annular
from nonlocal_fem.fem.forms import ShearRate
from nonlocal_fem.fem.mesh import interval
from nonlocal_fem.errors import RemoteError
from nonlocal_fem.model.rheology import ClusterLength, Grain, LinearLaw, NonlocalModel
from nonlocal_fem.fem.solve import Problem, solve


def main():
    R_in = 10e-3
    # r from 0.5 R_in to 3 R_in: the DOFs below R_in sit in the first fifth of the mesh,
    # owned by rank 0 of 2
    dom = interval(2.5 * R_in, 200, y0=0.5 * R_in)
    model = NonlocalModel(Grain(1e-4, 2500.0), LinearLaw(), ClusterLength(0.55))
    problem = Problem(dom, model, Annular(mu_in=0.4, R_in=R_in, P=1000.0),
                      (ShearRate("bottom", 1.0),))
    try:
        solve(problem)
    except (ValueError, RemoteError) as exc:
        print(f"rank {MPI.COMM_WORLD.rank}: {type(exc).__name__}: {exc}", flush=True)
        return 0
    print(f"rank {MPI.COMM_WORLD.rank}: solved", flush=True)
    return 1


if __name__ == "__main__":
    sys.exit(main())
