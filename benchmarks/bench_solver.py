"""Solver benchmark: prints figures (not a test).

1D: a 2000-cell Poiseuille solve with the non-linear closure, after JIT (median of
repeats). 2D: non-linear solve time against P1 DOFs on 1 and 2 MPI ranks, time per DOF,
and the ratio to one linear Helmholtz solve (-Lap u + k u = f) on the same mesh with the
same Krylov solver and preconditioner (CG + GAMG), measured in the same run: the direct
solve (Newton from the local solution) and the nested iteration ``solve_sequence`` from
meshes ``--sequence`` times coarser (their construction timed with it), each with the
solver's quadrature degree (``reduced``, ``fem.solve.quadrature_degree``) and, with
``--quadrature both``, with UFL's estimate (``estimated``).

    .venv/bin/python benchmarks/bench_solver.py [--max-dofs 1e6] [--ranks 1 2]
    .venv/bin/python benchmarks/bench_solver.py --dofs 2e5 --sequence 4 2 --quadrature both
"""

from __future__ import annotations

import json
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


TARGET_RATIO = 3.0  # issue 19: the non-linear solve within 3x of one linear solve
# the worker's settings, passed through the environment by main (_mpi.run_worker takes DOFs)
SETTINGS = "BENCH_SOLVER_SETTINGS"


def _settings() -> dict:
    return json.loads(os.environ.get(SETTINGS, '{"sequence": [], "quadrature": ["reduced"]}'))


def _timed(comm, fn):
    """(result, seconds): the slowest rank's wall time of fn()."""
    from nonlocal_fem._dolfinx import MPI
    comm.Barrier()
    t = time.perf_counter()
    out = fn()
    return out, comm.allreduce(time.perf_counter() - t, op=MPI.MAX)


def _channel(H, ny: int, factor: float = 1.0):
    from nonlocal_fem.fem.mesh import rectangle
    n = max(2, int(round(ny / factor)))
    return rectangle(H / 2, H, max(1, n // 2), n)


def _variant(model, flow, bcs, opts, H, ny, sequence, comm) -> dict:
    """The direct solve and the sequence on the channel of ny cells across."""
    import nonlocal_fem.fem.solve as fs
    dom = _channel(H, ny)
    sol, t_direct = _timed(comm, lambda: fs.solve(fs.Problem(dom, model, flow, bcs), opts))
    row = {"dofs": sol.info["ndofs"], "nonlinear_s": t_direct,
           "newton_iterations": sol.info["newton_iterations"]}
    if sequence:
        def run():
            problems = [fs.Problem(_channel(H, ny, f), model, flow, bcs) for f in sequence]
            return fs.solve_sequence(problems + [fs.Problem(dom, model, flow, bcs)], opts)
        seq, t_seq = _timed(comm, run)
        from nonlocal_fem._dolfinx import MPI
        gap = comm.allreduce(float(np.max(np.abs(seq.gdot.x.array - sol.gdot.x.array))),
                             op=MPI.MAX) / max(sol.info["shear_rate_max"], 1e-300)
        row |= {"sequence_s": t_seq, "sequence_gap": gap,
                "sequence_newton": [lv["newton_iterations"] for lv in seq.info["sequence"]],
                "sequence_level_s": [lv["seconds"] for lv in seq.info["sequence"]]}
    return row


def worker_2d(dofs_list: list[int]) -> list[dict]:
    from nonlocal_fem._dolfinx import MPI
    import nonlocal_fem.fem.solve as fs

    settings = _settings()
    reduced = fs.quadrature_degree
    degrees = {"reduced": reduced, "estimated": lambda degree: None}
    H, model, flow, ShearRate = _case()
    bcs = [ShearRate("bottom", 30.0), ShearRate("top", 30.0), ShearRate("left", 5.0)]
    opts = fs.SolverOptions(linear_solver="cg-gamg")
    for q in settings["quadrature"]:  # JIT of every form
        fs.quadrature_degree = degrees[q]
        fs.solve_sequence([fs.Problem(_channel(H, n), model, flow, bcs) for n in (40, 80)], opts)
    helmholtz_seconds(_channel(H, 16), 1.0, {"ksp_type": "cg", "pc_type": "gamg"})
    rows = []
    comm = MPI.COMM_WORLD
    for n_target in dofs_list:
        ny = int(round(np.sqrt(2 * n_target)))
        variants = {}
        for q in settings["quadrature"]:
            fs.quadrature_degree = degrees[q]
            variants[q] = _variant(model, flow, bcs, opts, H, ny, settings["sequence"], comm)
        fs.quadrature_degree = reduced
        k = 24.0 / (model.closure.A * model.grain.d) ** 2 * 0.01  # 1/(c ell^2) at I = 0.01
        ksp = {"ksp_type": "cg", "pc_type": "gamg", "ksp_rtol": 1e-9,
               "ksp_norm_type": "unpreconditioned"}
        (t_lin, lin_its), _ = _timed(comm, lambda: helmholtz_seconds(_channel(H, ny), k, ksp))
        t_lin = comm.allreduce(t_lin, op=MPI.MAX)
        first = next(iter(variants.values()))
        rows.append({"dofs": first["dofs"], "ranks": comm.size, "variants": variants,
                     "linear_s": t_lin, "linear_iterations": lin_its})
    return rows


def run_2d(ranks: int, dofs_list: list[int]) -> list[dict]:
    return run_worker(__file__, ranks, dofs_list)


def _print_rows(ranks: int, rows: list[dict]) -> list[float]:
    """One line per DOF count and quadrature variant; returns the best ratio of each
    DOF count."""
    best = []
    for row in rows:
        ratios = []
        for q, v in row["variants"].items():
            ratio = v["nonlinear_s"] / row["linear_s"]
            ratios.append(ratio)
            line = (f"{ranks:>5} {row['dofs']:>9} {q:>9} {v['newton_iterations']:>6} "
                    f"{v['nonlinear_s']:>8.2f} {ratio:>6.2f}")
            if "sequence_s" in v:
                ratio_seq = v["sequence_s"] / row["linear_s"]
                ratios.append(ratio_seq)
                newton = "/".join(map(str, v["sequence_newton"]))
                line += (f" {newton:>10} {v['sequence_s']:>8.2f} {ratio_seq:>6.2f} "
                         f"{v['sequence_gap']:>8.1e}")
            print(line + f" {row['linear_s']:>8.2f}")
        best.append(min(ratios))
    return best


def main() -> None:
    p = parser(__doc__)
    p.add_argument("--dofs", type=float, nargs="+",
                   help="2D DOF counts (default: 5 from 1e4 to --max-dofs)")
    p.add_argument("--sequence", type=float, nargs="*", default=[],
                   help="coarsening factors of the nested iteration, e.g. 4 2 (none: direct only)")
    p.add_argument("--quadrature", choices=["reduced", "estimated", "both"], default="reduced")
    args = p.parse_args()
    if worker_mode(args, worker_2d):
        return
    quadrature = ["reduced", "estimated"] if args.quadrature == "both" else [args.quadrature]
    os.environ[SETTINGS] = json.dumps({"sequence": args.sequence, "quadrature": quadrature})

    r = bench_1d()
    print(f"1D Poiseuille, non-linear closure, {r['cells']} cells: median {r['median_ms']:.1f} ms "
          f"(min {r['min_ms']:.1f} ms, {r['newton_iterations']} Newton iterations; target <= 20 ms)")
    dofs = [int(d) for d in (args.dofs or np.geomspace(1e4, args.max_dofs, 5))]
    print("\n2D channel, P1, CG + GAMG; ratio: to one Helmholtz solve on the same mesh (linear)"
          + (f"; sequence: meshes {args.sequence} times coarser first, Newton per mesh, "
             "gap: max |difference| / max shear rate against the direct solve"
             if args.sequence else ""))
    head = f"{'ranks':>5} {'DOFs':>9} {'quadrat.':>9} {'Newton':>6} {'direct':>8} {'ratio':>6}"
    if args.sequence:
        head += f" {'seq Newton':>10} {'sequence':>8} {'ratio':>6} {'gap':>8}"
    print(head + f" {'linear':>8}   [s]")
    for ranks in args.ranks:
        rows = run_2d(ranks, dofs)
        best = _print_rows(ranks, rows)
        per = [1e6 * row["variants"][quadrature[0]]["nonlinear_s"] / row["dofs"] for row in rows]
        if len(per) > 1:
            print(f"      direct solve, time per DOF max/min over the range: "
                  f"{max(per) / min(per):.2f} (target <= 1.5)")
        for row, ratio in zip(rows, best):
            print(f"      {ranks} rank(s), {row['dofs']} DOFs: best non-linear / linear "
                  f"{ratio:.2f} (target <= {TARGET_RATIO:g}: "
                  f"{'met' if ratio <= TARGET_RATIO else 'not met'})")


if __name__ == "__main__":
    main()
