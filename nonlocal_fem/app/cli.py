"""Command line: ``nonlocal-fem solve CASE.toml --out DIR``, ``nonlocal-fem check CASE.toml``,
``nonlocal-fem new KIND --out CASE.toml``, ``nonlocal-fem demo``,
``nonlocal-fem calibrate RUN... --out params.toml``, ``nonlocal-fem validate --out DIR``.

Thin: parses, calls the library, reports. Every error ends as one line on stderr,
``nonlocal-fem: error: ...``, and exit code 2 (``--debug`` adds the traceback); under
MPI (``mpiexec -n N python -m mpi4py -m nonlocal_fem.app.cli ...``) the outcome is agreed on
by all ranks (:mod:`nonlocal_fem.parallel`), rank 0 prints the progress, results and the
error line, and output directories are written all-or-nothing
(:class:`nonlocal_fem.io.ResultDir`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from nonlocal_fem.app.run import run_case, say

__all__ = ["main"]


CALIBRATE_RUNS = (
    "Fit the model from completed dem_reference runs (one grain population). The local law "
    "(linear mu0, b; and Jop) and the cluster law ell = c d I^-alpha need homogeneous "
    "(Lees-Edwards) plane-shear runs, 3 or more (at different inertial numbers); A of "
    "ell = A d/sqrt(I) needs at least one Poiseuille run, whose measured wall shear rates "
    "are the boundary data. Walled plane-shear runs, unfinished runs and the same run under two names are "
    "refused. `python -m dem_reference.dataset list --table tiny` lists a quick set of "
    "runs; `--table v2` the reference dataset.")


SOLVE_HELP = (
    "Solve a TOML case file (all values SI) and write its results into --out. The tables: "
    "[mesh] (kind = interval, rectangle, gmsh or xdmf), [material] (d, rho), [law] (linear "
    "or jop), [closure] (cluster, constant or profile), [flow] (plane-shear, poiseuille, "
    "incline, annular, uniform, or anti-plane: the coupled problem), [[bc]] blocks, [solver], "
    "[output]; [params] from = \"params.toml\" takes [material], [law] and [closure] from a "
    "calibration. `nonlocal-fem new KIND` writes a commented template; the documentation's "
    "case-file reference lists every key.")
SET_HELP = ("override a key of the case: the value is a TOML value (--set flow.H=0.05 "
            "--set 'closure.kind=\"constant\"' --set bc.1.value=30); repeatable, applied in "
            "order after the case and its [params], recorded in summary.json")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="nonlocal-fem", description="The non-local rheology of dense granular flows (eq. 4 of "
        "Kharel & Rognon, 2017) with FEniCSx: solve and check TOML cases, write case templates, "
        "run the demo, calibrate from DEM runs and validate against a DEM dataset. A bad case "
        "or option is one line on stderr and exit code 2.")
    p.add_argument("--debug", action="store_true",
                   help="on an error, show the traceback (of the failing rank) too")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help="on an error, show the traceback (of the failing rank) too")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("solve", help="solve a TOML case", parents=[common],
                       description=SOLVE_HELP)
    s.add_argument("case", type=Path, help="the TOML case file")
    s.add_argument("--out", type=Path, required=True,
                   help="output directory (new, empty, or a previous result: replaced whole)")
    s.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE", help=SET_HELP)
    s.add_argument("--quiet", action="store_true",
                   help="no progress lines (errors are still printed)")
    k = sub.add_parser("check", help="read a TOML case and build its mesh and problem, with "
                                     "every check of solve, without solving", parents=[common],
                       description="Read a case (and its [params] from), build its mesh and "
                       "problem with every check a solve makes (keys, types, ranges, boundary "
                       "names, [flow] H against the mesh, the grain against the domain), and "
                       "report it in a few lines; nothing is solved or written. Exit code 0 if "
                       "the case is valid, 2 with a one-line error if not.")
    k.add_argument("case", type=Path, help="the TOML case file")
    k.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE", help=SET_HELP)
    from nonlocal_fem.app.schema import TEMPLATES
    n = sub.add_parser("new", help="write a commented case-file template of a kind of case",
                       parents=[common], description="Write a case file to start from: every "
                       "key of every table with its meaning, unit, allowed values and default "
                       "(keys left at their default commented out). It passes `nonlocal-fem "
                       "check` as written. Kinds: " + "; ".join(
                           f"{k}: {d}" for k, (_, d) in TEMPLATES.items()) + ".")
    n.add_argument("kind", choices=list(TEMPLATES), metavar="KIND",
                   help="one of " + ", ".join(TEMPLATES))
    n.add_argument("--out", type=Path, default=None,
                   help="the case file to write (never overwritten); default: standard output")
    d = sub.add_parser("demo", help="the main job: verified solves of the canonical flows, "
                                    "with figures", parents=[common])
    d.add_argument("--out", type=Path, default=Path("results/demo"))
    c = sub.add_parser("calibrate", help="fit mu0, b, the cluster law and A from DEM run "
                                         "directories (plane shear and Poiseuille)",
                       parents=[common], description=CALIBRATE_RUNS)
    c.add_argument("runs", type=Path, nargs="+", help="dem_reference run directories")
    c.add_argument("--out", type=Path, required=True,
                   help="params.toml ([material], [law], [closure]; sidecar params.json; one case "
                        "per Poiseuille run, with its measured wall rates, in <stem>_cases/)")
    v = sub.add_parser("validate", help="calibrate on a DEM dataset and compare the solver with "
                                        "it (figures of the paper's Fig. 1b and 3, metrics.json)",
                       parents=[common])
    v.add_argument("--out", type=Path, required=True,
                   help="output directory (new, empty, or a previous result: replaced whole)")
    v.add_argument("--data", type=Path, default=None,
                   help="dataset directory of run directories (default: the bundled dataset)")
    return p


def _command(args) -> int:
    if args.command == "solve":
        from nonlocal_fem.app.case import load_case
        case = load_case(args.case, overrides=args.set)
        run_case(case, args.out, progress=(lambda m: None) if args.quiet else say)
        if not args.quiet:
            say(f"results in {args.out}/")
    elif args.command == "check":
        say(_check_case(args.case, args.set))
    elif args.command == "new":
        _new_case(args.kind, args.out)
    elif args.command == "demo":
        from nonlocal_fem.app.demo import run_demo
        return 0 if run_demo(args.out, progress=say) else 1
    elif args.command == "calibrate":
        from nonlocal_fem.calibration.calibrate import calibrate, format_calibration, write_params
        from nonlocal_fem.parallel import on_rank0
        cal = calibrate(args.runs)
        say(format_calibration(cal))
        if on_rank0():
            toml, side = write_params(cal, args.out)
            from nonlocal_fem.calibration.calibrate import cases_dir
            say(f"wrote {toml}, {side} and a case per Poiseuille run in {cases_dir(toml)}/")
    elif args.command == "validate":
        from nonlocal_fem.io import ResultDir
        from nonlocal_fem.calibration.validate import format_validation, validate
        with ResultDir(args.out, marker="metrics.json") as res:
            m = validate(res.path, args.data, progress=say)
        say(format_validation(m))
        say(f"best closure in sample: {m['best_closure']}; results in {args.out}/")
    return 0


def _new_case(kind: str, out: Path | None) -> None:
    """Write the template of ``kind`` to ``out`` (refused if it exists) or stdout."""
    from nonlocal_fem.app.schema import template
    from nonlocal_fem.errors import OutputError
    from nonlocal_fem.parallel import on_rank0
    text = template(kind)
    if out is None:
        say(text.rstrip("\n"))
        return
    if out.exists() or out.is_symlink():
        raise OutputError(f"{out} exists: `new` never overwrites a file; give another --out "
                          "or delete it first")
    if on_rank0():
        try:
            with open(out, "x", encoding="utf-8") as f:    # x: fails if it appeared meanwhile
                f.write(text)
        except FileExistsError:
            raise OutputError(f"{out} exists: `new` never overwrites a file") from None
        except OSError as exc:
            raise OutputError(f"cannot write {out}: {exc.strerror or exc}") from None
        say(f"wrote {out} (kind {kind}); check it with `nonlocal-fem check {out}`")


def _check_case(path: Path, overrides=()) -> str:
    """Parse a case and build its mesh and problem (the checks of a solve, no solve); the
    one-line description of what would be solved."""
    from nonlocal_fem.app.case import load_case
    case = load_case(path, overrides=overrides)
    problem = case.problem()
    mesh = problem.domain.mesh
    cells = mesh.topology.index_map(mesh.topology.dim).size_global
    kind = getattr(case, "kind", None) or type(problem.flow).__name__
    return (f"{path}: ok ({kind} flow; {case.mesh_kind} mesh of {cells} cells in "
            f"{mesh.geometry.dim}D; grain d = {case.model.grain.d:.4g} m)")


def _interrupted(exc: KeyboardInterrupt) -> str:
    """The one line of a Ctrl-C: where the solve stopped and what was kept (the solver's
    :class:`~nonlocal_fem.errors.Interrupted` carries the stage, ``run_case`` sets
    ``written``)."""
    stage = getattr(exc, "stage", None)
    if stage is None:
        return "nonlocal-fem: interrupted"
    written = getattr(exc, "written", None)
    kept = (f"last converged state written to {written}" if written is not None
            else "nothing converged yet (no result written; a previous one is kept)")
    return f"nonlocal-fem: interrupted at {stage}; {kept}"


def _known_errors() -> tuple:
    """Errors that are the user's (bad input, an unusable path, no convergence): reported
    with their message; anything else is an internal error."""
    from nonlocal_fem.errors import CaseError, ConvergenceError, OutputError
    return (CaseError, ConvergenceError, OutputError, OSError, ValueError)


def _report(kind: str, message: str, known: bool, rank: int = 0) -> str:
    where = f" (rank {rank})" if rank else ""
    if known:
        return f"nonlocal-fem: error: {message}{where}"
    return (f"nonlocal-fem: error: internal error: {kind}: {message}{where}"
            " (run with --debug for the traceback)")


def main(argv=None) -> int:
    """Run one command; every error ends as one line on stderr (rank 0) and exit code 2
    on every rank, whichever rank raised it (:mod:`nonlocal_fem.parallel`)."""
    args = _parser().parse_args(argv)
    import traceback

    from nonlocal_fem.errors import RemoteError
    from nonlocal_fem.parallel import agree, on_rank0, one_line, prepare
    prepare()
    try:
        rc = _command(args)
        agree(None)
        return rc
    except KeyboardInterrupt as exc:  # Ctrl-C (under MPI every rank gets it from mpiexec)
        if on_rank0():
            print(_interrupted(exc), file=sys.stderr, flush=True)
        raise SystemExit(130) from None
    except RemoteError as exc:           # already agreed: another rank failed
        if on_rank0():
            print(_report(exc.kind, exc.message, exc.known, exc.rank), file=sys.stderr,
                  flush=True)
        return 2
    except Exception as exc:             # this rank failed: agree, then report on rank 0
        known = isinstance(exc, _known_errors())
        if getattr(args, "debug", False):
            traceback.print_exc()
        try:
            agree(exc, known=known)      # re-raises exc here, RemoteError on the others
        except Exception:
            pass
        if on_rank0():
            print(_report(type(exc).__name__, one_line(exc), known), file=sys.stderr,
                  flush=True)
        return 2


if __name__ == "__main__":
    from nonlocal_fem.parallel import exit_agreed
    exit_agreed(main())
