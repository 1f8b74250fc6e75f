"""Coupled anti-plane solver benchmark (issue 19): prints figures and the issue's targets,
each marked met or not (not a test).

Three sections, each on meshes of about the DOF counts asked for, on 1 and 2 MPI ranks:

- ``duct``: a square duct 20 mm a side, no-slip walls with a wall shear rate of 20 1/s,
  linear law, cluster closure (crossed triangles: no cell has two wall edges);
- ``chute``: the example half-pipe chute (``nonlocal_fem/app/examples/chute.toml``: free
  surface, hydrostatic pressure, linear law);
- ``vchute``: a user-style section, the issue's: a V-shaped chute 40 mm wide and 15 mm
  deep (two walls, free surface, hydrostatic pressure, Jop law), meshed by gmsh.

Two coupled solves per mesh: ``direct`` (``coupled.solve`` on the mesh alone) and
``sequence`` (``coupled.solve_sequence`` on meshes 4x and 2x coarser, down to ~2.5k DOFs,
then the mesh; its time covers all of them, its Newton count is the last mesh's). Per
row: DOFs (the mixed P2 x P1 x P1 unknown), Newton iterations (all attempts: starts and
continuation steps), times, the local mu(I) solve's (``local=True`` on the same mesh: mu
eliminated, one P2 field), the ratio of the faster coupled solve to it, and the flow rates.
Then the decoupled 2D solver (``bench_solver.py``'s channel, its worker run here): its
non-linear solve against one linear Helmholtz solve on the same mesh.

The targets, each printed as met / NOT MET / not measured, per rank count: 1e5 DOFs in
<= 30 s and 1e6 DOFs in <= 5 min (the faster method; judged on 2 ranks, the 1-rank
figure printed beside); Newton iterations (per method; the sequence's on its last mesh)
within 1.5x from the smallest to the largest mesh (>= 1e4 DOFs); the coupled solve within
1.5x of the local one; the flow rate of the duct's reference meshes as the solver's before
issue 19 (``nonlocal_fem.reference.flow_rates``) to 1e-3; the decoupled non-linear solve
within 3x of one linear solve. A target with no row to judge it by is "not measured". Timings on a loaded machine
are noisy: compare ratios from one run.

    .venv/bin/python benchmarks/bench_coupled.py [--max-dofs 1e5] [--min-dofs 1e4]
        [--points 3] [--dofs 1e4 3e4 ...] [--ranks 1 2] [--cases duct chute vchute]
        [--methods direct sequence] [--skip-local] [--decoupled-dofs 2e5]
        [--stress-ratio-step 0.05]

``--dofs`` gives the sizes instead of ``--min-dofs``/``--max-dofs``/``--points``;
``--stress-ratio-step`` sets ``CoupledOptions.stress_ratio_step`` of every coupled solve
(0: the Newton step not limited in mu; default: the solver's default).
"""

from __future__ import annotations

import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from _mpi import parser, run_worker, worker_mode

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "nonlocal_fem" / "app" / "examples"
os.environ.setdefault("XDG_CACHE_HOME", str(ROOT / ".cache"))
SIDE = 20e-3
CASES = ("duct", "chute", "vchute")
V_GEO_H = 1.2e-3  # [m], the cell size of nonlocal_fem/app/examples/meshes/v_chute.geo


def duct(n: int):
    """The square duct on n x n crossed squares (about 12.3 n^2 mixed DOFs)."""
    from nonlocal_fem.coupled import AntiPlaneProblem, Wall
    from nonlocal_fem.fem.forms import ShearRate
    from nonlocal_fem.fem.mesh import rectangle
    from nonlocal_fem.model.rheology import ClusterLength, Grain, LinearLaw, NonlocalModel
    model = NonlocalModel(Grain(1e-3, 2500.0), LinearLaw(), ClusterLength(0.55))
    sides = ("left", "right", "bottom", "top")
    dom = rectangle(SIDE, SIDE, n, n, diagonal="crossed")
    return AntiPlaneProblem(dom, model, 70000.0, 1000.0, walls=[Wall(s) for s in sides],
                            bcs=[ShearRate(s, 20.0) for s in sides])


def vchute(h: float):
    """The V-shaped chute with cells of size h [m]: the law, slope (24 degrees) and
    pressure of the example trapezoidal channel (``trapezoid.toml``, Jop law), on the
    example mesh ``meshes/v_chute.geo`` scaled by gmsh's size factor."""
    from nonlocal_fem.app.tables import EXAMPLES
    from nonlocal_fem.coupled import AntiPlaneProblem, HydrostaticPressure, Wall
    from nonlocal_fem.fem.forms import Flux
    from nonlocal_fem.fem.mesh import read_gmsh
    from nonlocal_fem.model.rheology import ClusterLength, Grain, JopLaw, NonlocalModel
    model = NonlocalModel(Grain(1e-3, 2500.0), JopLaw(mu_s=0.266, mu_2=0.9, I0=0.4),
                          ClusterLength(0.55))
    dom = read_gmsh(EXAMPLES / "meshes" / "v_chute.geo", size_factor=h / V_GEO_H)
    rho_phi_g = 14715.0  # [N/m^3]
    return AntiPlaneProblem(dom, model, rho_phi_g * np.sin(np.radians(24.0)),
                            HydrostaticPressure(rho_phi_g * np.cos(np.radians(24.0)), 5.0),
                            walls=[Wall("walls")], free_surfaces=["surface"],
                            bcs=[Flux("surface", 0.0)])


def duct_dofs(n: int) -> int:
    """The mixed P2 x P1 x P1 DOFs of the duct on n x n crossed squares: (n + 1)^2 + n^2
    vertices, 2 n (n + 1) + 4 n^2 edges."""
    vertices = (n + 1) ** 2 + n ** 2
    return 3 * vertices + 2 * n * (n + 1) + 4 * n ** 2


def reference_flow_rates() -> dict:
    """{(case, DOFs): flow rate [m^3/s]} of the solver before issue 19 on the benchmark's
    meshes (``nonlocal_fem.reference.flow_rates``: the duct on two meshes)."""
    from nonlocal_fem.reference.flow_rates import DUCT_FLOW_RATES
    return {("duct", duct_dofs(n)): q for n, q in DUCT_FLOW_RATES.items()}


def problem_of(case: str, dofs: float):
    """The case's problem on a mesh of about ``dofs`` mixed DOFs, and its options."""
    from nonlocal_fem.coupled import CoupledOptions
    if case == "duct":
        return duct(max(4, int(round(np.sqrt(dofs / 12.3))))), CoupledOptions()
    if case == "vchute":
        # P2 + 2 P1 on triangles: about 3 DOFs per cell (2 of P2, 1/2 of each P1); about
        # 2.3 area / h^2 cells (area 3e-4 m^2)
        return vchute(float(np.sqrt(3.0 * 2.3 * 3e-4 / dofs))), CoupledOptions()
    from nonlocal_fem.app.case import load_case
    c = load_case(EXAMPLES / "chute.toml")
    base = c.problem().domain.mesh.topology.index_map(2).size_global  # cells at size 1
    # gmsh's cell count goes as 1/size^2
    factor = float(np.sqrt(3.0 * base / dofs))
    return c.problem(c.domain(factor)), c.options


def sequence_of(case: str, dofs: float) -> list:
    """The problems of the mesh sequence: 4x and 2x coarser meshes (in DOFs: 1/16, 1/4)
    while they have >= 2.5k DOFs, then the mesh."""
    coarse = [dofs / 4**k for k in (2, 1) if dofs / 4**k >= 2.5e3]
    return [problem_of(case, n)[0] for n in coarse] + [problem_of(case, dofs)[0]]


def timed(comm, fn):
    from nonlocal_fem._dolfinx import MPI
    comm.Barrier()
    t = time.perf_counter()
    out = fn()
    return out, comm.allreduce(time.perf_counter() - t, op=MPI.MAX)


def worker(dofs_list: list[int], cases: list[str], methods: list[str],
           local: bool = True, step: float | None = None) -> list[dict]:
    from nonlocal_fem._dolfinx import MPI
    from nonlocal_fem.coupled import solve, solve_sequence
    comm = MPI.COMM_WORLD
    rows = []

    def options_of(opts):  # the stress-ratio step limit asked for, if any
        return opts if step is None else replace(opts, stress_ratio_step=step)

    for case in cases:
        p, opts = problem_of(case, 3000)
        solve(p, options_of(opts))  # JIT of the forms of this case
        solve(replace(p, local=True, bcs=()), opts)
        for target in dofs_list:
            p, opts = problem_of(case, target)
            opts = options_of(opts)
            row = {"case": case, "ranks": comm.size}
            if "direct" in methods:
                sol, seconds = timed(comm, lambda: solve(p, opts))
                row |= {"direct_newton": sol.info["newton_iterations"], "direct_s": seconds,
                        "direct_Q": sol.info["flow_rate"]}
            if "sequence" in methods:
                problems = sequence_of(case, target)
                sol, seconds = timed(comm, lambda: solve_sequence(problems, opts))
                row |= {"sequence_newton": sol.info["sequence"][-1]["newton_iterations"],
                        "sequence_s": seconds, "sequence_Q": sol.info["flow_rate"],
                        "sequence_dofs": [lv["ndofs"] for lv in sol.info["sequence"]]}
            row["dofs"] = sol.info["ndofs"]
            if local:
                loc, local_s = timed(comm, lambda: solve(replace(p, local=True, bcs=()), opts))
                row |= {"local_s": local_s, "local_newton": loc.info["newton_iterations"]}
            rows.append(row)
    return rows


def best(r: dict) -> tuple[str, int, float]:
    """The faster coupled method of a row: (name, Newton iterations, seconds)."""
    got = [(m, r[f"{m}_newton"], r[f"{m}_s"]) for m in ("direct", "sequence") if f"{m}_s" in r]
    return min(got, key=lambda x: x[2])


def verdict(ok: bool | None) -> str:
    return "not measured" if ok is None else ("met" if ok else "NOT MET")


def targets(rows: list[dict], decoupled: list[dict]) -> list[str]:
    """The issue's targets judged on the rows (module docstring)."""
    out = []
    for dofs, limit in ((1e5, 30.0), (1e6, 300.0)):
        for ranks in (2, 1):
            near = [r for r in rows
                    if r["ranks"] == ranks and 0.8 * dofs <= r["dofs"] <= 1.5 * dofs]
            if ranks == 1 and not near:
                continue
            ok = all(best(r)[2] <= limit for r in near) if near else None
            what = ", ".join(f"{r['case']} {best(r)[2]:.1f} s ({best(r)[0]})" for r in near) \
                or "no row"
            judged = "" if ranks == 2 else " (for information: the target is on 2 ranks)"
            out.append(f"{dofs:.0e} DOFs in <= {limit:.0f} s, {ranks} rank(s): {verdict(ok)} "
                       f"({what}){judged}")
    out += newton_targets(rows)
    ratios = [best(r)[2] / r["local_s"] for r in rows if "local_s" in r]
    out.append(f"coupled / local mu(I) <= 1.5 on every mesh: "
               f"{verdict(max(ratios) <= 1.5 if ratios else None)}"
               + (f" (ratios {min(ratios):.2f} .. {max(ratios):.2f})" if ratios else ""))
    from nonlocal_fem.reference.flow_rates import RTOL
    references = reference_flow_rates()
    for r in rows:
        ref = references.get((r["case"], r["dofs"]))
        for m in ("direct", "sequence"):
            if ref is not None and f"{m}_Q" in r:
                dev = abs(r[f"{m}_Q"] / ref - 1)
                out.append(f"flow rate as before issue 19 to {RTOL:.0e}, {r['case']} {r['dofs']} "
                           f"DOFs, {r['ranks']} rank(s), {m}: {verdict(dev <= RTOL)} "
                           f"(relative difference {dev:.1e})")
    for ranks in sorted({d["ranks"] for d in decoupled}) or [None]:
        ds = [d for d in decoupled if d["ranks"] == ranks]
        ratio = [d["nonlinear_s"] / d["linear_s"] for d in ds]
        what = ", ".join(f"{d['dofs']} DOFs: {d['newton_iterations']} Newton, "
                         f"{d['nonlinear_s']:.2f} s / {d['linear_s']:.2f} s = {x:.2f}"
                         for d, x in zip(ds, ratio)) or "no row"
        out.append(f"decoupled 2D non-linear solve <= 3x one linear solve, {ranks or '-'} "
                   f"rank(s): {verdict(max(ratio) <= 3.0 if ratio else None)} ({what})")
    return out


def newton_targets(rows: list[dict]) -> list[str]:
    """Newton iterations within 1.5x from the smallest (>= 1e4 DOFs) to the largest mesh,
    per case, rank count and method."""
    out = []
    for case in dict.fromkeys(r["case"] for r in rows):
        for ranks in sorted({r["ranks"] for r in rows if r["case"] == case}):
            rs = [r for r in rows if r["case"] == case and r["ranks"] == ranks
                  and r["dofs"] >= 0.8e4]
            for m in ("direct", "sequence"):
                got = [(r["dofs"], r[f"{m}_newton"]) for r in rs if f"{m}_newton" in r]
                if len(got) < 2:
                    out.append(f"{case}, {ranks} rank(s), {m}: Newton iterations within 1.5x: "
                               f"not measured ({len(got)} mesh(es) of >= 1e4 DOFs)")
                    continue
                its = [n for _, n in got]
                out.append(f"{case}, {ranks} rank(s), {m}: Newton {its[0]} -> {its[-1]} from "
                           f"{got[0][0]} to {got[-1][0]} DOFs, max/min {max(its) / min(its):.2f} "
                           f"(<= 1.5): {verdict(max(its) <= 1.5 * min(its))}")
    return out


def main() -> None:
    p = parser(__doc__)
    p.set_defaults(max_dofs=1e5)
    p.add_argument("--min-dofs", type=float, default=1e4)
    p.add_argument("--points", type=int, default=3)
    p.add_argument("--cases", nargs="+", choices=CASES, default=list(CASES))
    p.add_argument("--methods", nargs="+", choices=("direct", "sequence"),
                   default=["direct", "sequence"])
    p.add_argument("--skip-local", action="store_true",
                   help="no local mu(I) solve (a large point: its time is not needed)")
    p.add_argument("--decoupled-dofs", type=float, default=2e5,
                   help="DOFs of the decoupled solver's ratio (bench_solver.py's worker); 0: none")
    p.add_argument("--dofs", type=float, nargs="+",
                   help="the sizes (instead of --min-dofs, --max-dofs, --points)")
    p.add_argument("--stress-ratio-step", type=float,
                   help="CoupledOptions.stress_ratio_step (0: no limit; default: the solver's)")
    args = p.parse_args()
    # the workers' cases, methods, local solve and step limit come from the environment
    # (set below)
    if worker_mode(args, lambda dofs: worker(dofs, os.environ["BENCH_COUPLED_CASES"].split(),
                                             os.environ["BENCH_COUPLED_METHODS"].split(),
                                             os.environ["BENCH_COUPLED_LOCAL"] == "1",
                                             _step_of(os.environ["BENCH_COUPLED_STEP"]))):
        return
    os.environ["BENCH_COUPLED_METHODS"] = " ".join(args.methods)
    os.environ["BENCH_COUPLED_LOCAL"] = "0" if args.skip_local else "1"
    os.environ["BENCH_COUPLED_STEP"] = "" if args.stress_ratio_step is None \
        else repr(args.stress_ratio_step)
    dofs = [int(d) for d in (args.dofs or np.geomspace(args.min_dofs, args.max_dofs,
                                                        args.points))]
    print(f"{'case':>7} {'ranks':>5} {'DOFs':>8} {'direct: Newton':>14} {'[s]':>7} "
          f"{'sequence: Newton':>16} {'[s]':>7} {'local: Newton':>13} {'[s]':>7} "
          f"{'best/local':>10} {'flow rate [m^3/s]':>18}")
    rows = []
    for ranks in args.ranks:
        for d in dofs:
            for case in args.cases:  # one mpiexec per size and case: a failure costs one row
                os.environ["BENCH_COUPLED_CASES"] = case
                try:
                    got = run_worker(__file__, ranks, [d])
                except RuntimeError as exc:
                    print(f"{case:>7} {ranks:>5} {d:>8}  failed: "
                          f"{_last_line(exc)}", flush=True)
                    continue
                for r in got:
                    rows.append(r)
                    print(row_line(r), flush=True)
    decoupled = decoupled_rows(args.ranks, args.decoupled_dofs)
    rows.sort(key=lambda r: (r["case"], r["ranks"], r["dofs"]))
    print("\nTargets of issue 19:")
    for line in targets(rows, decoupled):
        print(f"  {line}")


def _step_of(text: str) -> float | None:
    """The worker's stress-ratio step limit from its environment ("": the default)."""
    return float(text) if text else None


def _last_line(exc: RuntimeError) -> str:
    """The last line of a failed worker's stderr (run_worker's message), cut to 100 characters."""
    return str(exc).strip().splitlines()[-1][:100]


def decoupled_rows(ranks_list: list[int], dofs: float) -> list[dict]:
    """``bench_solver.py``'s 2D rows (non-linear and one linear solve) at ``dofs``."""
    rows = []
    for ranks in ranks_list if dofs > 0 else ():
        try:
            rows += run_worker(str(ROOT / "benchmarks" / "bench_solver.py"), ranks, [int(dofs)])
        except RuntimeError as exc:
            print(f"decoupled, {ranks} rank(s): failed: "
                  f"{_last_line(exc)}", flush=True)
    return rows


def row_line(r: dict) -> str:
    nan = float("nan")
    q = r.get("sequence_Q", r.get("direct_Q"))
    gap = f" (methods differ by {abs(r['sequence_Q'] / r['direct_Q'] - 1):.1e})" \
        if "direct_Q" in r and "sequence_Q" in r else ""
    ratio = best(r)[2] / r["local_s"] if "local_s" in r else nan
    return (f"{r['case']:>7} {r['ranks']:>5} {r['dofs']:>8} {r.get('direct_newton', '-'):>14} "
            f"{r.get('direct_s', nan):>7.2f} {r.get('sequence_newton', '-'):>16} "
            f"{r.get('sequence_s', nan):>7.2f} {r.get('local_newton', '-'):>13} "
            f"{r.get('local_s', nan):>7.2f} {ratio:>10.2f} {q:>18.6e}{gap}")


if __name__ == "__main__":
    main()
