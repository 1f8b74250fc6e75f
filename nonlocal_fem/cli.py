"""Command line: ``nonlocal-fem solve CASE.toml --out DIR`` and ``nonlocal-fem demo``.

Thin: parses, calls the library, reports.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["main", "run_case"]


def run_case(case, out: Path, progress=print) -> dict:
    """Solve a parsed case and write its results into ``out``; returns the summary."""
    if getattr(case, "kind", None) == "anti-plane":  # coupled flows: nonlocal_fem.coupled
        from nonlocal_fem.coupled import run_case as run_coupled
        return run_coupled(case, out, progress)
    from nonlocal_fem.io import SCHEMA_VERSION, versions, write_csv, write_json, write_vtx
    from nonlocal_fem.plot import map_figure, profile_figure
    from nonlocal_fem.solve import solve

    progress(f"building the mesh ({case.mesh_kind})")
    problem = case.problem()
    progress(f"solving ({'non-linear' if case.model.closure.nonlinear else 'linear'} closure)")
    sol = solve(problem, case.options)
    info = sol.info
    progress(f"converged in {info['newton_iterations']} Newton iterations, "
             f"{info['ndofs']} DOFs, {info['solve_seconds']:.3f} s")
    rank0 = problem.domain.mesh.comm.rank == 0
    files = []
    if problem.domain.gdim == 1:
        prof = sol.profile()
        if rank0:
            write_csv(out / "profile.csv", prof, {"case": case.source, "schema": SCHEMA_VERSION})
            if case.output["figure"]:
                profile_figure(prof, out / "profile.png", Path(case.source).stem,
                               d=case.model.grain.d)
        files += ["profile.csv"] + (["profile.png"] if case.output["figure"] else [])
    elif case.output["figure"]:
        map_figure(sol.gdot, out / "shear_rate.png", Path(case.source).stem)
        files.append("shear_rate.png")
    if case.output["vtx"]:
        write_vtx(out / "fields.bp", list(sol.fields().values()))
        files.append("fields.bp")
    summary = {"schema_version": SCHEMA_VERSION, "case": case.source, "converged": True,
               "newton_iterations": info["newton_iterations"], "info": info,
               "units": {"lengths": "m", "shear_rate": "1/s", "pressure": "Pa",
                         "density": "kg/m^3", "velocity": "m/s"},
               "parameters": case.parameters(), "versions": versions(), "files": files}
    if rank0:
        write_json(out / "summary.json", summary)
    return summary


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="nonlocal-fem", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("solve", help="solve a TOML case")
    s.add_argument("case", type=Path)
    s.add_argument("--out", type=Path, required=True, help="output directory")
    d = sub.add_parser("demo", help="the main job: verified solves of the canonical flows, "
                                    "with figures")
    d.add_argument("--out", type=Path, default=Path("results/demo"))
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    from nonlocal_fem.case import CaseError, load_case
    from nonlocal_fem.solve import ConvergenceError

    try:
        if args.command == "solve":
            case = load_case(args.case)
            run_case(case, args.out)
            print(f"results in {args.out}/")
        elif args.command == "demo":
            from nonlocal_fem.demo import run_demo
            ok = run_demo(args.out)
            return 0 if ok else 1
    except (CaseError, FileNotFoundError, ValueError, ConvergenceError) as exc:
        print(f"nonlocal-fem: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
