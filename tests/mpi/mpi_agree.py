"""Run by tests/mpi/test_mpi_cases.py under ``mpiexec -n 2 python -m mpi4py``: the CLI's
error path (``nonlocal_fem.app.cli.main``) with a command that fails on rank 1 only, in one
of three ways (argv[1]):

- ``agreed``: rank 1 raises a ValueError while rank 0 reaches the agreement point;
- ``stuck``: rank 1 raises while rank 0 waits inside a collective (an allreduce) of its
  own, which rank 1 never joins (the abort path);
- ``internal``: rank 1 raises a KeyError (an unexpected exception) at the agreement point.
"""

import sys

from nonlocal_fem.app import cli
from nonlocal_fem._dolfinx import MPI
from nonlocal_fem.parallel import exit_agreed


def command(mode):
    comm = MPI.COMM_WORLD

    def run(args):
        if comm.rank == 1:
            if mode == "internal":
                raise KeyError("no such entry")
            raise ValueError("rank-local check failed: x = 3 (allowed: x < 2)")
        if mode == "stuck":
            comm.allreduce(1.0, op=MPI.SUM)   # rank 1 never joins
        return 0
    return run


if __name__ == "__main__":
    cli._command = command(sys.argv[1])
    exit_agreed(cli.main(["solve", "unused.toml", "--out", "unused"]))
