"""Run by tests/mpi/test_coupled_mpi.py under ``mpiexec -n N python -m mpi4py``: a square duct
(non-local, wall shear rates on two sides only, so the field has no symmetry to hide
behind) and save every owned velocity DOF's coordinates and value, the flow rate and the
wall forces (gathered on rank 0) to an .npz file; also the largest difference (relative,
over all ranks) between that field and the one mesh sequencing reaches from a mesh of half
the cells (interpolated across the ranks' partitions); and how many progress lines each
rank's callback received."""

import sys

import numpy as np

from nonlocal_fem._dolfinx import MPI
from nonlocal_fem.coupled import AntiPlaneProblem, CoupledOptions, Wall, solve, solve_sequence
from nonlocal_fem.fem.forms import ShearRate
from nonlocal_fem.fem.mesh import rectangle
from nonlocal_fem.model.rheology import ClusterLength, Grain, LinearLaw, NonlocalModel


def main(out):
    model = NonlocalModel(Grain(1e-3, 2500.0), LinearLaw(), ClusterLength(0.55))
    walls = [Wall(s) for s in ("left", "right", "bottom")] + [Wall("top", 0.02)]
    def problem(nx, ny):
        return AntiPlaneProblem(rectangle(20e-3, 16e-3, nx, ny), model, 60000.0, 1000.0,
                                walls=walls, bcs=[ShearRate("bottom", 15.0), ShearRate("left", 5.0)])

    fine = problem(14, 12)
    lines = []  # progress: rank 0's callback only is called
    sol = solve(fine, CoupledOptions(rtol=1e-12), progress=lines.append)
    counts = MPI.COMM_WORLD.gather(len(lines), root=0)
    seq = solve_sequence([problem(7, 6), fine], CoupledOptions(rtol=1e-12))
    seq_gap = max(MPI.COMM_WORLD.allreduce(float(np.abs(a.x.array - b.x.array).max()), op=MPI.MAX)
                  / MPI.COMM_WORLD.allreduce(float(np.abs(b.x.array).max()), op=MPI.MAX)
                  for a, b in ((seq.velocity, sol.velocity), (seq.shear_rate, sol.shear_rate),
                               (seq.stress_ratio, sol.stress_ratio)))
    data = []
    for fn in (sol.velocity, sol.shear_rate, sol.stress_ratio):
        V = fn.function_space
        n = V.dofmap.index_map.size_local
        data.append((V.tabulate_dof_coordinates()[:n, :2], fn.x.array[:n].copy()))
    Q = sol.flow_rate()  # collective: on every rank
    gathered = MPI.COMM_WORLD.gather(data, root=0)
    if MPI.COMM_WORLD.rank == 0:
        arrays = {}
        for i, name in enumerate(("w", "g", "m")):
            xs = np.vstack([d[i][0] for d in gathered])
            vs = np.concatenate([d[i][1] for d in gathered])
            order = np.lexsort((np.round(xs[:, 1], 12), np.round(xs[:, 0], 12)))
            arrays[name + "_x"], arrays[name] = xs[order], vs[order]
        forces = [v["force_per_length"] for v in sol.wall_forces().values()]
        np.savez(out, Q=Q, forces=forces, seq_gap=seq_gap, progress_lines=counts, **arrays)


if __name__ == "__main__":
    main(sys.argv[1])
