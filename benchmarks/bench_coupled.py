"""Coupled anti-plane solver benchmark: prints figures (not a test).

Square duct (no-slip walls with a small wall shear rate, non-local closure; crossed
triangles, so that no cell has two wall edges), P2 x P1 x P1
mixed unknowns: solve time against DOFs on 1 and 2 MPI ranks, time per DOF, and the
ratio to a decoupled solve (``nonlocal_fem.fem.solve``, stress given: the duct's Newtonian
stress field) on the same mesh, measured in the same run. Two coupled solves: ``direct``
(``coupled.solve`` on the mesh alone) and ``sequence`` (``coupled.solve_sequence`` on
meshes of n/2^k cells a side down to 12 or more, then n; the time covers all of them).
The ratio and the time per DOF are those of the sequence. The mixed Jacobian is solved
with MUMPS (the saddle-point structure defeats CG + GAMG). Then the local problem
(``local=True``, mu eliminated, one P2 field) on the same mesh, and what bounds the ratio
from below: the numeric factorisations of the sequence's last mesh (PETSc's log: how
many, and one in decoupled solves), and one linear solve of a P2 Poisson problem on the
same mesh with CG + GAMG (rtol 1e-8), in decoupled solves: the cheapest linear solve a
Newton step of the coupled problem could contain (its momentum block alone).

    .venv/bin/python benchmarks/bench_coupled.py [--max-dofs 1e6] [--ranks 1 2]
        [--methods direct sequence]
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
from _mpi import parser, run_worker, worker_mode

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("XDG_CACHE_HOME", str(ROOT / ".cache"))
SIDE = 20e-3


def worker(dofs_list: list[int], methods: list[str]) -> list[dict]:
    from nonlocal_fem._dolfinx import MPI, PETSc
    from nonlocal_fem.coupled import AntiPlaneProblem, CoupledOptions, Wall, solve, solve_sequence
    from nonlocal_fem.model.flows import StressField
    from nonlocal_fem.fem.forms import ShearRate
    from nonlocal_fem.fem.mesh import rectangle
    from nonlocal_fem.model.rheology import ClusterLength, Grain, LinearLaw, NonlocalModel
    from nonlocal_fem.fem.solve import Problem, SolverOptions
    from nonlocal_fem.fem.solve import solve as solve_decoupled

    comm = MPI.COMM_WORLD
    PETSc.Log.begin()
    lu = PETSc.Log.Event("MatLUFactorNum")
    model = NonlocalModel(Grain(1e-3, 2500.0), LinearLaw(), ClusterLength(0.55))
    sides = ("left", "right", "bottom", "top")

    def coupled(n, local=False):
        dom = rectangle(SIDE, SIDE, n, n, diagonal="crossed")  # no corner-locked cells
        return AntiPlaneProblem(dom, model, 70000.0, 1000.0, walls=[Wall(s) for s in sides],
                                bcs=[] if local else [ShearRate(s, 20.0) for s in sides],
                                local=local), dom

    def decoupled(dom):
        # the statically admissible stress of the duct's first stage, given to solve.py
        mu = lambda x: 0.27 + 0.2 * np.abs(x[0] - SIDE / 2) / SIDE + 0.2 * np.abs(x[1] - SIDE / 2) / SIDE  # noqa: E731
        return Problem(dom, model, StressField(mu=mu, P=1000.0),
                       [ShearRate(s, 20.0) for s in sides])

    prob, dom = coupled(24)
    solve(prob)  # JIT (a mesh that resolves the wall layers)
    solve(coupled(24, local=True)[0])
    solve_decoupled(decoupled(dom), SolverOptions(linear_solver="lu"))
    rows = []
    for target in dofs_list:
        # P2 + 2 P1 on n x n crossed squares (4 triangles each): about 12.3 n^2 DOFs
        n = max(4, int(round(np.sqrt(target / 12.3))))
        prob, dom = coupled(n)
        row = {"n": n}
        if "direct" in methods:
            comm.Barrier()
            t = time.perf_counter()
            sol = solve(prob, CoupledOptions())
            row |= {"direct_s": comm.allreduce(time.perf_counter() - t, op=MPI.MAX),
                    "direct_newton": sol.info["newton_iterations"],
                    "direct_attempts": [a["kind"] for a in sol.info["attempts"]],
                    "direct_Q": sol.flow_rate()}
        if "sequence" in methods:
            sizes = [n]
            while sizes[0] // 2 >= 12:
                sizes.insert(0, sizes[0] // 2)
            meshes = [coupled(m)[0] for m in sizes[:-1]] + [prob]
            mark = {}

            def at_last_mesh(line, k=len(sizes) - 1):
                if line.startswith(f"mesh {k}/") or k == 0:  # the last mesh starts now
                    mark.setdefault("lu", dict(lu.getPerfInfo()))
            at_last_mesh("")
            comm.Barrier()
            t = time.perf_counter()
            sol = solve_sequence(meshes, CoupledOptions(), progress=at_last_mesh)
            after = lu.getPerfInfo()
            n_lu = after["count"] - mark["lu"]["count"]
            row |= {"sequence_lu": n_lu, "sequence_lu_s": comm.allreduce(
                        (after["time"] - mark["lu"]["time"]) / max(n_lu, 1), op=MPI.MAX),
                    "sequence_s": comm.allreduce(time.perf_counter() - t, op=MPI.MAX),
                    "sequence_newton": sol.info["sequence"][-1]["newton_iterations"],
                    "sequence_sizes": sizes, "sequence_Q": sol.flow_rate(),
                    "sequence_attempts": [a["kind"] for a in sol.info["attempts"]]}
        comm.Barrier()
        t = time.perf_counter()
        loc = solve(coupled(n, local=True)[0], CoupledOptions())
        tl = comm.allreduce(time.perf_counter() - t, op=MPI.MAX)
        comm.Barrier()
        t = time.perf_counter()
        ref = solve_decoupled(decoupled(dom), SolverOptions(linear_solver="lu", lu_max_dofs=10**9))
        td = comm.allreduce(time.perf_counter() - t, op=MPI.MAX)
        rows.append(row | {"poisson_s": _poisson_p2(dom, comm),
                           "dofs": sol.info["ndofs"], "ranks": comm.size,
                           "local_s": tl, "local_newton": loc.info["newton_iterations"],
                           "decoupled_s": td, "decoupled_dofs": ref.info["ndofs"],
                           "decoupled_newton": ref.info["newton_iterations"]})
    return rows


def _poisson_p2(dom, comm) -> float:
    """Seconds of one P2 Poisson solve (CG + GAMG, rtol 1e-8; the second of two, the
    first compiles) on the domain's mesh, no-slip walls: the momentum block alone."""
    import dolfinx.fem.petsc
    from nonlocal_fem._dolfinx import MPI, dolfinx, ufl
    from nonlocal_fem.fem.newton import forget_options
    mesh = dom.mesh
    V = dolfinx.fem.functionspace(mesh, ("Lagrange", 2))
    mesh.topology.create_connectivity(1, 2)
    walls = dolfinx.fem.locate_dofs_topological(V, 1, dolfinx.mesh.exterior_facet_indices(
        mesh.topology))
    w, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    opts = {"ksp_type": "cg", "pc_type": "gamg", "ksp_rtol": 1e-8}
    lp = dolfinx.fem.petsc.LinearProblem(
        ufl.inner(ufl.grad(w), ufl.grad(v)) * ufl.dx, v * ufl.dx,
        bcs=[dolfinx.fem.dirichletbc(0.0, walls, V)], petsc_options_prefix="bench_p2_",
        petsc_options=opts)
    lp.solve()
    comm.Barrier()
    t = time.perf_counter()
    lp.solve()
    seconds = comm.allreduce(time.perf_counter() - t, op=MPI.MAX)
    forget_options("bench_p2_", opts)  # as the solvers do (nonlocal_fem.fem.newton)
    return seconds


def q_gap(r: dict) -> str:
    """The two coupled solves' flow rates, relative difference (they converge to one root)."""
    if "direct_Q" in r and "sequence_Q" in r:
        return f"  (flow rates differ by {abs(r['sequence_Q'] / r['direct_Q'] - 1):.1e})"
    return ""


def run(ranks: int, dofs_list: list[int]) -> list[dict]:
    return run_worker(__file__, ranks, dofs_list)


def main() -> None:
    p = parser(__doc__)
    p.add_argument("--min-dofs", type=float, default=1e4)
    p.add_argument("--points", type=int, default=5)
    p.add_argument("--methods", nargs="+", choices=("direct", "sequence"),
                   default=["direct", "sequence"])
    args = p.parse_args()
    if worker_mode(args, lambda dofs: worker(dofs, os.environ["BENCH_COUPLED_METHODS"].split())):
        return
    os.environ["BENCH_COUPLED_METHODS"] = " ".join(args.methods)  # for the workers
    dofs = [int(d) for d in np.geomspace(args.min_dofs, args.max_dofs, args.points)]
    print("Square duct, non-local closure, P2 x P1 x P1 (coupled, MUMPS) vs the decoupled "
          "solve (P1, MUMPS) on the same mesh; Newton: iterations on the finest mesh")
    print(f"{'ranks':>5} {'DOFs':>9} {'direct: Newton':>14} {'[s]':>7} {'sequence: Newton':>16} "
          f"{'[s]':>7} {'us/DOF':>7} {'decoupled [s]':>13} {'ratio':>6} {'local: Newton':>13} "
          f"{'[s]':>7} {'LUs':>4} {'1 LU/dec.':>9} {'P2 CG/dec.':>10}")
    for ranks in args.ranks:
        per = []
        for d in dofs:  # one mpiexec per size: a failure costs one row
            try:
                r = run(ranks, [d])[0]
            except RuntimeError as exc:
                print(f"{ranks:>5} {d:>9}  failed: {str(exc).strip().splitlines()[-2][:100]}",
                      flush=True)
                continue
            best = r.get("sequence_s", r.get("direct_s"))
            us = 1e6 * best / r["dofs"]
            per.append(us)
            print(f"{ranks:>5} {r['dofs']:>9} {r.get('direct_newton', '-'):>14} "
                  f"{r.get('direct_s', float('nan')):>7.2f} {r.get('sequence_newton', '-'):>16} "
                  f"{r.get('sequence_s', float('nan')):>7.2f} {us:>7.2f} "
                  f"{r['decoupled_s']:>13.3f} {best / r['decoupled_s']:>6.1f} "
                  f"{r['local_newton']:>13} {r['local_s']:>7.2f} {r.get('sequence_lu', '-'):>4} "
                  f"{r.get('sequence_lu_s', float('nan')) / r['decoupled_s']:>9.2f} "
                  f"{r['poisson_s'] / r['decoupled_s']:>10.2f}{q_gap(r)}", flush=True)
        if per:
            print(f"      time per DOF max/min over the range: {max(per) / min(per):.2f} "
                  "(target <= 1.5)")


if __name__ == "__main__":
    main()
