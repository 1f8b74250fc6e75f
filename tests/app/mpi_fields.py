"""Run by tests/app/test_fields.py, serial or under ``mpiexec -n N python -m mpi4py``: solve
a 2D channel (P2, non-linear closure, a wall rate on one side only), write its fields with
``io.write_fields`` and read them back with ``io.read_fields`` on every rank; each rank
checks that its owned DOFs' coordinates and values are in the file exactly, at their
global index. argv[1]: the .npz to write."""

import sys

import numpy as np

from nonlocal_fem.fem.forms import ShearRate
from nonlocal_fem.fem.mesh import rectangle
from nonlocal_fem.fem.solve import Problem, SolverOptions, solve
from nonlocal_fem.io import read_fields, write_fields
from nonlocal_fem.model.flows import Poiseuille
from nonlocal_fem.model.rheology import ClusterLength, Grain, LinearLaw, NonlocalModel
from nonlocal_fem.parallel import world


def main(path: str):
    """Solve, write, read back and check; returns (the solution, the fields read)."""
    model = NonlocalModel(Grain(1e-3, 2500.0), LinearLaw(), ClusterLength(0.55))
    flow = Poiseuille(H=0.03, P=1000.0, g=8.0, rho=2500.0, phi=0.8)
    sol = solve(Problem(rectangle(0.02, 0.03, 12, 18), model, flow, [ShearRate("bottom", 40.0)]),
                SolverOptions(degree=2))
    fields = sol.fields()
    write_fields(path, fields)
    world().barrier()
    f = read_fields(path)
    V = sol.gdot.function_space
    imap = V.dofmap.index_map
    n, start = imap.size_local, imap.local_range[0]
    mine = slice(start, start + n)
    assert f["x"].shape == (imap.size_global, 2), f["x"].shape
    assert np.array_equal(f["x"][mine], V.tabulate_dof_coordinates()[:n, :2])
    for name, fn in fields.items():
        assert np.array_equal(f[name][mine], fn.x.array[:n]), name
    return sol, f


if __name__ == "__main__":
    main(sys.argv[1])
