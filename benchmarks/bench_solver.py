"""Solver benchmark: prints figures (not a test).

1D: a 2000-cell Poiseuille solve with the non-linear closure, after JIT (median of
repeats). 2D: non-linear solve time against P1 DOFs on 1 and 2 MPI ranks, time per DOF,
and the ratio to one linear Helmholtz solve (-Lap u + k u = f) on the same mesh with the
same Krylov solver and preconditioner (CG + GAMG), measured in the same run.

    .venv/bin/python benchmarks/bench_solver.py [--max-dofs 1e6] [--ranks 1 2]
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
from _mpi import parser, run_worker, worker_mode

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("XDG_CACHE_HOME", str(ROOT / ".cache"))


def _case():
    from nonlocal_fem.model.flows import Poiseuille
    from nonlocal_fem.fem.forms import ShearRate
    from nonlocal_fem.model.rheology import ClusterLength, Grain, LinearLaw, NonlocalModel

    H = 40e-3
    model = NonlocalModel(Grain(1e-3, 2500.0), LinearLaw(), ClusterLength(0.55))
    flow = Poiseuille(H=H, P=1000.0, g=7.0, rho=2500.0)
    return H, model, flow, ShearRate


def bench_1d(repeats: int = 20) -> dict:
    from nonlocal_fem.fem.mesh import interval
    from nonlocal_fem.fem.solve import Problem, solve

    H, model, flow, ShearRate = _case()
    walls = [ShearRate("bottom", 30.0), ShearRate("top", 30.0)]
    dom = interval(H, 2000)
    solve(Problem(dom, model, flow, walls))  # JIT
    times, its = [], 0
    for _ in range(repeats):
        t = time.perf_counter()
        sol = solve(Problem(dom, model, flow, walls))
        times.append(time.perf_counter() - t)
        its = sol.info["newton_iterations"]
    return {"cells": 2000, "median_ms": 1e3 * float(np.median(times)),
            "min_ms": 1e3 * float(np.min(times)), "newton_iterations": its}


def helmholtz_seconds(domain, k: float, petsc_options: dict) -> tuple[float, int]:
    """One linear solve of -Lap u + k u = 1 with the given KSP options (setup included)."""
    from nonlocal_fem._dolfinx import dolfinx, ufl

    t = time.perf_counter()
    V = dolfinx.fem.functionspace(domain.mesh, ("Lagrange", 1))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    kc = dolfinx.fem.Constant(domain.mesh, k)  # a Constant: no new JIT per value of k
    a = (ufl.inner(ufl.grad(u), ufl.grad(v)) + kc * u * v) * ufl.dx
    L = 1.0 * v * ufl.dx
    fdim = domain.tdim - 1
    dofs = dolfinx.fem.locate_dofs_topological(V, fdim, domain.facets("bottom"))
    bc = dolfinx.fem.dirichletbc(0.0, dofs, V)
    problem = dolfinx.fem.petsc.LinearProblem(a, L, bcs=[bc], petsc_options_prefix="helm_",
                                              petsc_options=petsc_options)
    problem.solve()
    its = problem.solver.getIterationNumber()
    return time.perf_counter() - t, its


def worker_2d(dofs_list: list[int]) -> list[dict]:
    from nonlocal_fem._dolfinx import MPI
    from nonlocal_fem.fem.mesh import rectangle
    from nonlocal_fem.fem.solve import Problem, SolverOptions, solve

    H, model, flow, ShearRate = _case()
    bcs = [ShearRate("bottom", 30.0), ShearRate("top", 30.0), ShearRate("left", 5.0)]
    opts = SolverOptions(linear_solver="cg-gamg")
    solve(Problem(rectangle(H / 2, H, 40, 80), model, flow, bcs), opts)  # JIT
    helmholtz_seconds(rectangle(H / 2, H, 8, 16), 1.0, {"ksp_type": "cg", "pc_type": "gamg"})
    rows = []
    comm = MPI.COMM_WORLD
    for n_target in dofs_list:
        ny = int(round(np.sqrt(2 * n_target)))
        nx = max(1, ny // 2)
        dom = rectangle(H / 2, H, nx, ny)
        comm.Barrier()
        t = time.perf_counter()
        sol = solve(Problem(dom, model, flow, bcs), opts)
        t_nl = comm.allreduce(time.perf_counter() - t, op=MPI.MAX)
        k = 24.0 / (model.closure.A * model.grain.d) ** 2 * 0.01  # 1/(c ell^2) at I = 0.01
        ksp = {"ksp_type": "cg", "pc_type": "gamg", "ksp_rtol": 1e-9,
               "ksp_norm_type": "unpreconditioned"}
        comm.Barrier()
        t_lin, lin_its = helmholtz_seconds(dom, k, ksp)
        t_lin = comm.allreduce(t_lin, op=MPI.MAX)
        rows.append({"dofs": sol.info["ndofs"], "ranks": comm.size, "nonlinear_s": t_nl,
                     "newton_iterations": sol.info["newton_iterations"],
                     "linear_s": t_lin, "linear_iterations": lin_its})
    return rows


def run_2d(ranks: int, dofs_list: list[int]) -> list[dict]:
    return run_worker(__file__, ranks, dofs_list)


def main() -> None:
    args = parser(__doc__).parse_args()
    if worker_mode(args, worker_2d):
        return

    r = bench_1d()
    print(f"1D Poiseuille, non-linear closure, {r['cells']} cells: median {r['median_ms']:.1f} ms "
          f"(min {r['min_ms']:.1f} ms, {r['newton_iterations']} Newton iterations; target <= 20 ms)")
    dofs = [int(d) for d in np.geomspace(1e4, args.max_dofs, 5)]
    print("\n2D channel, P1, CG + GAMG; linear = one Helmholtz solve on the same mesh")
    print(f"{'ranks':>5} {'DOFs':>9} {'Newton':>6} {'nonlin [s]':>10} {'us/DOF':>7} "
          f"{'linear [s]':>10} {'ratio':>6}")
    for ranks in args.ranks:
        rows = run_2d(ranks, dofs)
        per = [1e6 * row["nonlinear_s"] / row["dofs"] for row in rows]
        for row, us in zip(rows, per):
            print(f"{ranks:>5} {row['dofs']:>9} {row['newton_iterations']:>6} "
                  f"{row['nonlinear_s']:>10.3f} {us:>7.2f} {row['linear_s']:>10.3f} "
                  f"{row['nonlinear_s'] / row['linear_s']:>6.2f}")
        print(f"      time per DOF max/min over the range: {max(per) / min(per):.2f} "
              "(target <= 1.5)")


if __name__ == "__main__":
    main()
