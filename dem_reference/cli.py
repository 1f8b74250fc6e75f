"""``dem-reference``: run the bundled DEM flows and analyse run directories.

A thin layer over :mod:`dem_reference.runs` and :mod:`dem_reference.analyze`; every
default comes from the dataclasses of :mod:`dem_reference.params` (options left out
are not passed, so the dataclass default applies)::

    dem-reference run plane-shear --grains 1000 --inertial-number 0.05 --strain 10 --seed 1 --out RUN
    dem-reference run plane-shear --lees-edwards --grains 1000 --inertial-number 0.01 --out RUN
    dem-reference run poiseuille --grains 1000 --body-force 12 --strain 5 --out RUN
    dem-reference run plane-shear --lees-edwards --engine lammps --engine-option kappa=1e-4 --out RUN
    dem-reference run ... --out RUN --resume
    dem-reference analyze RUN [--out DIR] [--json]

``run`` is resumable after any interruption (``--resume``; see :mod:`dem_reference.runs`);
SIGINT and SIGTERM mark the run ``"interrupted"`` (exit 130 and 143). ``analyze`` writes
``summary.json`` and its figures into the run directory as the run's own derived files,
or into ``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import warnings

from dem_reference.engines import ENGINE_OPTIONS, option_fields, parse_engine_options
from dem_reference.params import GrainSpec, Numerics, PlaneShearSpec, PoiseuilleSpec, RunSpec

__all__ = ["main", "build_parser", "spec_from_args"]

# CLI option -> (dataclass, field)
_FLOW_OPTS = {
    "grains": "n_grains", "inertial_number": "inertial_number", "body_force": "body_force",
    "pressure": "pressure", "strain": "strain", "aspect_ratio": "aspect_ratio",
    "wall_diameter_ratio": "wall_diameter_ratio", "max_time_t0": "max_time_t0",
}
_GRAIN_OPTS = ("diameter", "density", "friction", "restitution", "polydispersity")
_NUM_OPTS = ("dt_t0", "iterations", "sample_steps", "snapshot_strain", "checkpoint_strain",
             "initial_solid_fraction", "barostat_strain")


def _default(cls, name):
    f = {f.name: f for f in dataclasses.fields(cls)}[name]
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()


def _unit(cls, name) -> str:
    doc = cls.__doc__ or ""
    for line in doc.splitlines():
        s = line.strip()
        if s.startswith(name + ":") and "[" in s:
            return s[s.rindex("[") + 1:s.rindex("]")]
    return "-"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dem-reference", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a DEM flow into a run directory")
    r.add_argument("flow", choices=["plane-shear", "poiseuille"])
    for opt, field in _FLOW_OPTS.items():
        owner = [c for c in (PlaneShearSpec, PoiseuilleSpec) if field in {f.name for f in dataclasses.fields(c)}]
        dflt = " / ".join(f"{c.kind}: {_default(c, field)}" for c in owner)
        r.add_argument("--" + opt.replace("_", "-"), dest=opt, default=None,
                       type=int if field == "n_grains" else float,
                       help=f"{field} [{_unit(owner[0], field)}] (default {dflt})")
    r.add_argument("--lees-edwards", action="store_true",
                   help="plane shear: bi-periodic Lees-Edwards instead of walls")
    for opt in _GRAIN_OPTS:
        r.add_argument("--" + opt, dest="grain_" + opt, type=float, default=None,
                       help=f"grain {opt} [{_unit(GrainSpec, opt)}] (default {_default(GrainSpec, opt)})")
    for opt in _NUM_OPTS:
        typ = int if isinstance(_default(Numerics, opt), int) else float
        r.add_argument("--" + opt.replace("_", "-"), dest="num_" + opt, type=typ, default=None,
                       help=f"numerics {opt} [{_unit(Numerics, opt)}] (default {_default(Numerics, opt)})")
    r.add_argument("--engine", choices=["pymunk", "lammps"], default=None,
                   help=f"DEM engine (default {_default(RunSpec, 'engine')}); lammps: soft contacts, "
                        "pip install -e '.[lammps]'")
    allowed = "; ".join(f"{eng}: " + ", ".join(f"{k} (default {d!r} [{u}])" for k, (_, d, u)
                                               in option_fields(eng).items())
                        for eng in ENGINE_OPTIONS)
    r.add_argument("--engine-option", dest="engine_option", action="append", default=None,
                   metavar="KEY=VALUE",
                   help="a numerical option of the engine, repeatable (RunSpec.engine_options; recorded "
                        f"in the metadata, a resume must give the same values); {allowed}")
    r.add_argument("--seed", type=int, default=None, help=f"seed (default {_default(RunSpec, 'seed')})")
    r.add_argument("--out", required=True, help="run directory (new or empty, or an existing run with --resume)")
    r.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = sub.add_parser(
        "analyze", help="summarise a run and write its figures",
        description="Summarise a run directory: summary.json and the figures profiles.png and "
                    "snapshot.png are the run's own derived files, written into RUN, unless --out "
                    "names another directory (then RUN is only read). A broken run (damaged or "
                    "missing snapshots or time series) is refused (exit 2); an unfinished one is "
                    "analysed with a warning and its status recorded in the summary.")
    a.add_argument("run_dir", metavar="RUN")
    a.add_argument("--out", default=None, metavar="DIR",
                   help="write summary.json and the figures into DIR instead of RUN")
    a.add_argument("--json", action="store_true", help="print the summary as JSON")
    a.add_argument("--no-plots", action="store_true", help="do not write figures")
    return p


def spec_from_args(args) -> RunSpec:
    """The :class:`RunSpec` that parsed ``run`` arguments describe (validated)."""
    grain = GrainSpec(**{k: getattr(args, "grain_" + k) for k in _GRAIN_OPTS
                     if getattr(args, "grain_" + k) is not None})
    given = {field: getattr(args, opt) for opt, field in _FLOW_OPTS.items() if getattr(args, opt) is not None}
    if args.flow == "plane-shear":
        if "body_force" in given or "max_time_t0" in given:
            raise ValueError("--body-force and --max-time-t0 are Poiseuille options, not plane-shear ones")
        flow = PlaneShearSpec(grain=grain, lees_edwards=bool(args.lees_edwards), **given)
    else:
        if "inertial_number" in given or args.lees_edwards:
            raise ValueError("--inertial-number and --lees-edwards are plane-shear options, not Poiseuille ones")
        flow = PoiseuilleSpec(grain=grain, **given)
    num = Numerics(**{k: getattr(args, "num_" + k) for k in _NUM_OPTS if getattr(args, "num_" + k) is not None})
    kw = {k: getattr(args, k) for k in ("seed", "engine") if getattr(args, k) is not None}
    if args.engine_option:
        engine = kw.get("engine", _default(RunSpec, "engine"))
        try:
            kw["engine_options"] = parse_engine_options(engine, args.engine_option)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"--engine-option: {exc}") from None
    return RunSpec(flow=flow, numerics=num, **kw)


def _run(args) -> int:
    from dem_reference.runs import run
    spec = spec_from_args(args)
    bar = []
    cb = None
    if not args.no_progress:
        from tqdm import tqdm

        def cb(info):
            if not bar:
                bar.append(tqdm(total=info["target"], unit="strain", dynamic_ncols=True, mininterval=0.5,
                                bar_format="{l_bar}{bar}| strain {n:.2f}/{total:.2f} "
                                           "[{elapsed}<{remaining}{postfix}]"))
            b = bar[0]
            b.set_postfix_str(f"{info['steps_per_s']:.0f} steps/s, {info['grain_steps_per_s'] / 1e6:.2f} M "
                              "grain-steps/s", refresh=False)
            b.update(min(info["strain"], info["target"]) - b.n)
    try:
        out = run(spec, args.out, resume=args.resume, progress=cb)
    finally:
        if bar:
            bar[0].close()
    print(f"run written to {out}")
    return 0


def _analyze(args) -> int:
    from dem_reference.analyze import analyze, format_summary
    summary = analyze(args.run_dir, plots=not args.no_plots, out=args.out)
    print(json.dumps(summary, indent=2, sort_keys=True) if args.json else format_summary(summary))
    return 0


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"dem-reference: warning: {message}", file=sys.stderr if file is None else file)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            return _run(args) if args.command == "run" else _analyze(args)
    except (ValueError, TypeError, OSError) as exc:
        print(f"dem-reference: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        from dem_reference.runs import RunTerminated
        term = isinstance(exc, RunTerminated)
        print(f"dem-reference: {'terminated (SIGTERM)' if term else 'interrupted'}; the run is marked "
              "'interrupted' with its last checkpoint intact: continue with --resume", file=sys.stderr)
        return 143 if term else 130


if __name__ == "__main__":
    sys.exit(main())
