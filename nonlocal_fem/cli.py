"""Command line: ``nonlocal-fem solve CASE.toml --out DIR``, ``nonlocal-fem demo``,
``nonlocal-fem calibrate RUN... --out params.toml``, ``nonlocal-fem validate --out DIR``.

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
    c = sub.add_parser("calibrate", help="fit mu0, b, the cluster law and A from DEM run "
                                         "directories (plane shear and Poiseuille)")
    c.add_argument("runs", type=Path, nargs="+", help="dem_reference run directories")
    c.add_argument("--out", type=Path, required=True,
                   help="params.toml ([material], [law], [closure]; sidecar params.json)")
    v = sub.add_parser("validate", help="calibrate on a DEM dataset and compare the solver with "
                                        "it (figures of the paper's Fig. 1b and 3, metrics.json)")
    v.add_argument("--out", type=Path, required=True, help="output directory")
    v.add_argument("--data", type=Path, default=None,
                   help="dataset directory of run directories (default: the bundled dataset)")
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
        elif args.command == "calibrate":
            from nonlocal_fem.dem_calibration import calibrate, format_calibration, write_params
            cal = calibrate(args.runs)
            print(format_calibration(cal))
            toml, side = write_params(cal, args.out)
            print(f"wrote {toml} and {side}")
        elif args.command == "validate":
            from nonlocal_fem.validate import validate
            m = validate(args.out, args.data)
            for name, w in m["widths"].items():
                print(f"{name}: H = {w['H_over_d']:.1f} d, RMS non-local {w['rms_nonlocal']:.3g} m/s, "
                      f"local {w['rms_local']:.3g} m/s")
            print(f"best closure: {m['best_closure']}; results in {args.out}/")
    except (CaseError, FileNotFoundError, ValueError, ConvergenceError) as exc:
        print(f"nonlocal-fem: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
