"""The DEM reference dataset of the calibration chain: one table of runs, a runner, a packer.

``DATASET`` is the one table of the runs (name, specification, purpose). Regenerate the
whole dataset, or one run, with::

    python -m dem_reference.dataset run --out RUNS [--only NAME] [--resume]
    python -m dem_reference.dataset extract RUNS [--only NAME]
    python -m dem_reference.dataset variants RUNS [--json]
    python -m dem_reference.dataset pack --runs RUNS --out dem_reference/data/NAME [--snapshots 2] [--budget-mb 40] [--partial]

``run`` runs each table entry through :func:`dem_reference.runs.run` into ``RUNS/NAME``
(checkpointed; ``--resume`` continues interrupted runs and skips completed ones, so a
long dataset can be run in the background and restarted), then analyses it
(:func:`dem_reference.analyze.analyze`) and extracts the calibration arrays
(:func:`dem_reference.export.extract`). ``extract`` (:func:`extract_runs`) re-makes the
derived files ``summary.json`` and ``calibration.json`` of existing runs with the current
code, skipping runs that are not completed or are being written. ``pack`` copies, per run, ``metadata.json``,
``summary.json``, ``calibration.json`` (version 2: profiles, per-snapshot statistics of
every cluster variant and their floor, wall positions; tens to hundreds of kB) and the
last few snapshots (compressed) into a bundle directory with a ``dataset.json`` of
provenance: the exact command that regenerates each run, seed, package versions, wall
time and the bundle size; it refuses a bundle above its budget (default 40 MB).

``TINY`` is a pipeline-check table (a few hundred grains, short strains: minutes on one
core); its numbers check the code, not the physics.

Design of the full table (``DATASET``), after the probe of issue 4:

* plane shear, bi-periodic Lees-Edwards (homogeneous shear, no walls) at 8 inertial
  numbers from 0.002 to 0.3; 10,000 grains at the lowest I (where the largest
  cluster would otherwise saturate the system) plus a second size (2,500 grains) there
  for the system-size dependence; 2,500 grains elsewhere. At I = 0.002 the time step is
  0.02 t0 (strain 4e-5 per step; at I = 0.01 mu did not depend on dt from 0.005 to
  0.02 t0, README "Seams"), elsewhere 0.01 t0. The strain
  target gives at least ~10 strain units after steady state (more at low I, where
  clusters are large and decorrelate slowly);
* Poiseuille between rough walls (wall grains 2 d as in the paper) at H/d = 20, 40
  and 60 (aspect ratio 1: lx = H), driven at wall stress ratios mu_w = rho phi g H/(2 P)
  ~ 0.5 (flow over most of the width) and ~ 0.4 (a wide central plug that creeps).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from dem_reference.params import Numerics, PlaneShearSpec, PoiseuilleSpec, RunSpec

__all__ = ["DatasetRun", "DATASET", "DATASET_V2", "TINY", "TABLES", "command_of", "run_dataset",
           "extract_runs", "variant_table", "format_variant_table", "pack", "PACK_BUDGET_MB"]


@dataclass(frozen=True)
class DatasetRun:
    """One run of a dataset.

    Attributes:
        name: Directory name of the run (unique in its table).
        spec: What to run (its ``seed`` and ``flow.strain`` are the run's seed and strain).
        purpose: Why the run is in the table.
    """

    name: str
    spec: RunSpec
    purpose: str = ""


def _le(name, n, I, strain, seed, purpose="mu(I), cluster law", dt_t0=0.01):
    return DatasetRun(name, RunSpec(PlaneShearSpec(n_grains=n, inertial_number=I, strain=strain,
                                               lees_edwards=True),
                                    Numerics(snapshot_strain=0.1 if strain <= 5 else 0.25,
                                             dt_t0=dt_t0), seed),
                      purpose)


def _pois(name, n, g, strain, seed, max_time_t0=2.0e4, purpose="A (velocity profile)",
          snapshot_strain=None):
    snap = snapshot_strain or (0.1 if strain <= 5 else max(0.25, strain / 200))
    return DatasetRun(name, RunSpec(PoiseuilleSpec(n_grains=n, body_force=g, strain=strain,
                                               max_time_t0=max_time_t0),
                                    Numerics(snapshot_strain=snap), seed),
                      purpose)


# H/d of a square Poiseuille box of n grains at solid fraction 0.8: sqrt(n pi (1 + 0.04/3)/(4 0.8))
# n = 400 -> ~20 d, 1600 -> ~40 d, 3600 -> ~60 d. Wall stress ratio mu_w = rho phi g H/(2 P)
# [d = 1 mm, rho = 2500 kg/m^2, P = 1000 N/m, phi = 0.8]: g = mu_w / (H/d 1e-3) m/s^2.
# A packing compacted from rest at H = 20 d and mu_w = 0.36 froze (kinetic energy 1e-36,
# wall mu 0.34: static friction of a jammed packing exceeds mu_0), so the flows are driven at
# mu_w ~ 0.5 (flow across most of the channel) and, for H = 40 and 60 d, at mu_w ~ 0.4 (a
# plug a third to a half of the width wide, where the non-local creep shows). The mean
# velocity approaches its steady value as 1 - exp(-t/tau) with tau = 116 t0 at H = 40 d and
# 256 t0 at H = 60 d (mu_w 0.5; fits to the first runs), so the strains give ~4 tau of
# transient and as long again of steady flow (strain rate 2 <v_x>/H ~ 0.04/t0 at mu_w 0.5).
DATASET: tuple[DatasetRun, ...] = (
    _le("ps_I0.002_N10000", 10000, 0.002, 8.0, 101, "mu(I), cluster law; lowest I", dt_t0=0.02),
    _le("ps_I0.002_N2500", 2500, 0.002, 12.0, 102, "system-size dependence at the lowest I",
        dt_t0=0.02),
    _le("ps_I0.004_N2500", 2500, 0.004, 15.0, 103),
    _le("ps_I0.008_N2500", 2500, 0.008, 20.0, 104),
    _le("ps_I0.016_N2500", 2500, 0.016, 20.0, 105),
    _le("ps_I0.035_N2500", 2500, 0.035, 20.0, 106),
    _le("ps_I0.07_N2500", 2500, 0.07, 20.0, 107),
    _le("ps_I0.15_N2500", 2500, 0.15, 20.0, 108),
    _le("ps_I0.3_N2500", 2500, 0.3, 40.0, 109),  # phi oscillates 0.70-0.76: a longer average
    _pois("pois_H20_g25", 400, 25.0, 20.0, 201, purpose="A; H = 20 d, flow (mu_w ~ 0.5)"),
    _pois("pois_H40_g12.5", 1600, 12.5, 50.0, 202, purpose="A; H = 40 d, flow (mu_w ~ 0.5)"),
    _pois("pois_H40_g10", 1600, 10.0, 25.0, 203, purpose="A; H = 40 d, plug (mu_w ~ 0.4)"),
    _pois("pois_H60_g8.33", 3600, 8.33, 90.0, 204, purpose="A; H = 60 d, flow (mu_w ~ 0.5)"),
    _pois("pois_H60_g6.67", 3600, 6.67, 40.0, 205, purpose="A; H = 60 d, plug (mu_w ~ 0.4)"),
)

# Dataset v2 (issue 16): 10,000 grains at every I <= 0.03 (2,500 saturate below I ~ 0.008 with
# vertex-connected clusters), a system-size study at the two lowest I (2,500 / 10,000 / 40,000
# grains), 2,500 grains above; the Poiseuille widths of v1 and one more driving force (mu_w ~ 0.6
# at H = 40 d). dt = 0.02 t0 up to I = 0.008 (strain 1.6e-4 per step, inside the range where mu did
# not depend on dt at I = 0.01). The large runs checkpoint every 0.5 strain (~15 min of wall time).
# Ordered cheapest first, so that an interrupted campaign leaves complete runs behind.
def _le2(name, n, I, strain, seed, purpose="mu(I), cluster law"):
    return DatasetRun(name, RunSpec(PlaneShearSpec(n_grains=n, inertial_number=I, strain=strain,
                                               lees_edwards=True),
                                    Numerics(snapshot_strain=0.25 if strain > 5 else 0.1,
                                             checkpoint_strain=0.5 if n > 2500 else 2.0,
                                             dt_t0=0.02 if I <= 0.008 else 0.01), seed),
                      purpose)


DATASET_V2: tuple[DatasetRun, ...] = (
    *(_le2(f"ps_I{I:g}_N2500", 2500, I, s, 300 + k) for k, (I, s) in enumerate(
        [(0.002, 12.0), (0.004, 15.0), (0.07, 20.0), (0.15, 20.0), (0.3, 40.0)])),
    _pois("pois_H20_g25", 400, 25.0, 20.0, 401, purpose="A; H = 20 d, flow (mu_w ~ 0.5)"),
    _pois("pois_H40_g12.5", 1600, 12.5, 50.0, 402, purpose="A; H = 40 d, flow (mu_w ~ 0.5)"),
    _pois("pois_H40_g10", 1600, 10.0, 25.0, 403, purpose="A; H = 40 d, plug (mu_w ~ 0.4)"),
    # strain 60 -> 120: at 60 the mean velocity had not settled (MSER found no steady state)
    _pois("pois_H40_g15", 1600, 15.0, 120.0, 404, purpose="A; H = 40 d, faster flow (mu_w ~ 0.6)",
          snapshot_strain=0.3),
    _pois("pois_H60_g8.33", 3600, 8.33, 90.0, 405, purpose="A; H = 60 d, flow (mu_w ~ 0.5)"),
    _pois("pois_H60_g6.67", 3600, 6.67, 40.0, 406, purpose="A; H = 60 d, plug (mu_w ~ 0.4)"),
    *(_le2(f"ps_I{I:g}_N10000", 10000, I, s, 500 + k) for k, (I, s) in enumerate(
        [(0.03, 20.0), (0.016, 20.0), (0.008, 20.0), (0.004, 15.0), (0.002, 8.0)])),
    _le2("ps_I0.004_N40000", 40000, 0.004, 10.0, 601, "system size at the two lowest I"),
    _le2("ps_I0.002_N40000", 40000, 0.002, 8.0, 602, "system size at the two lowest I"),
)

TINY: tuple[DatasetRun, ...] = (
    _le("ps_I0.01", 300, 0.01, 2.0, 11, "pipeline check"),
    _le("ps_I0.05", 300, 0.05, 2.0, 12, "pipeline check"),
    _le("ps_I0.2", 300, 0.2, 2.0, 13, "pipeline check"),
    _pois("pois_small", 300, 30.0, 2.0, 21, max_time_t0=3000.0, purpose="pipeline check"),
    _pois("pois_large", 500, 25.0, 2.0, 22, max_time_t0=3000.0, purpose="pipeline check"),
)

TABLES = {"full": DATASET, "v2": DATASET_V2, "tiny": TINY}


def _select(table, only) -> list[DatasetRun]:
    names = [r.name for r in table]
    if len(set(names)) != len(names):
        raise ValueError(f"dataset table has duplicate names: {names}")
    if only is None:
        return list(table)
    only = [only] if isinstance(only, str) else list(only)
    bad = [o for o in only if o not in names]
    if bad:
        raise ValueError(f"--only {bad} not in the table; runs are {names}")
    return [r for r in table if r.name in only]


def command_of(entry: DatasetRun, table_name: str = "full", out: str = "RUNS") -> str:
    """The exact command that (re)generates one run of a table."""
    return (f"python -m dem_reference.dataset run --table {table_name} --out {out} "
            f"--only {entry.name} --resume")


def _every(interval_s: float, name: str, progress):
    """A :func:`dem_reference.runs.run` progress callback that writes one line (strain,
    speed, estimated time left) at most every ``interval_s`` seconds."""
    state = {"t0": time.perf_counter(), "last": -float("inf"), "s0": None}

    def cb(info):
        now = time.perf_counter()
        if state["s0"] is None:
            state["s0"] = info["strain"]
        if now - state["last"] < interval_s:
            return
        state["last"] = now
        rate = (info["strain"] - state["s0"]) / max(now - state["t0"], 1e-9)
        left = (info["target"] - info["strain"]) / rate if rate > 0 else float("inf")
        progress(f"{name}: strain {info['strain']:.2f}/{info['target']:.2f}, "
                 f"{info['grain_steps_per_s'] / 1e6:.2f} M grain-steps/s, ~{left / 60:.0f} min left")
    return cb


def run_dataset(out: str | Path, *, table: str = "full", only: Iterable[str] | None = None,
                resume: bool = False, progress: Callable[[str], None] = print,
                progress_interval_s: float = 60.0) -> list[Path]:
    """Run (or resume) the runs of a table into ``out/NAME``, analyse and extract each.

    Args:
        out: Directory of the run directories.
        table: ``"full"`` (the dataset) or ``"tiny"`` (pipeline check).
        only: A name or names of the table to run (default all).
        resume: Resume interrupted runs and skip completed ones (otherwise an existing
            run directory is an error, as in :func:`dem_reference.runs.run`).
        progress: Called with one line of text per event (and per ``progress_interval_s``
            seconds of a run: strain, speed, time left).
        progress_interval_s: Seconds between progress lines during a run.

    Returns:
        The run directories.
    """
    from dem_reference.analyze import analyze
    from dem_reference.runs import load_metadata, run
    from dem_reference.export import extract

    if table not in TABLES:
        raise ValueError(f"table must be one of {sorted(TABLES)}, got {table!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    dirs = []
    for entry in _select(TABLES[table], only):
        d = out / entry.name
        t = time.perf_counter()
        done = _completed_to(d, entry.spec.flow.strain)
        if done and resume:
            progress(f"{entry.name}: completed, skipped")
        else:
            progress(f"{entry.name}: running ({entry.spec.flow.kind}, {entry.spec.flow.n_grains} "
                     f"grains, strain {entry.spec.flow.strain}, seed {entry.spec.seed})")
            run(entry.spec, d, resume=resume and (d / "metadata.json").is_file(),
                progress=_every(progress_interval_s, entry.name, progress))
        if not (d / "calibration.json").is_file() or not done:
            analyze(d, plots=True)
            extract(d, progress=progress)
        wall = time.perf_counter() - t
        _provenance(d, entry, table, out, wall if not done else None)
        progress(f"{entry.name}: done in {wall:.1f} s")
        dirs.append(d)
    return dirs


def _completed_to(d: Path, strain: float = 0.0) -> bool:
    """Whether the run in ``d`` is completed to at least ``strain`` (a table entry whose
    strain grew extends its completed run; 0: completed at all)."""
    from dem_reference.runs import load_metadata
    if not (d / "metadata.json").is_file():
        return False
    meta = load_metadata(d)
    return meta.get("status") == "completed" and \
        meta["parameters"].get("flow", {}).get("strain", 0.0) >= strain


def _postprocessing(d: Path) -> str | None:
    """Why the dataset runner may still be writing the derived files of a completed run (it
    writes ``provenance.json`` after them), or None."""
    prov = d / "provenance.json"
    if prov.is_file() and prov.stat().st_mtime < (d / "metadata.json").stat().st_mtime:
        return ("the dataset runner has not finished its analysis (provenance.json is older than "
                "metadata.json); extract it again when it has")
    return None


def extract_runs(runs: str | Path, *, only: Iterable[str] | None = None,
                 progress: Callable[[str], None] = print) -> dict[str, str]:
    """Re-make the derived files (``summary.json``, ``calibration.json``) of existing runs.

    Each run directory ``runs/*/metadata.json`` (or only the names in ``only``) that is a
    completed run at rest (:func:`dem_reference.runs.completion_problem`), and whose
    ``provenance.json``, if any, is not older than its metadata (else the dataset runner
    is still analysing it), is analysed and
    measured in memory (:func:`dem_reference.analyze.analyze` without figures,
    :func:`dem_reference.export.measure`), then both files are written, each atomically,
    after both are computed; other runs are skipped and their files left alone. Figures
    are not re-made. Snapshots and checkpoints are only read.

    Args:
        runs: Directory of the run directories.
        only: A name or names of run directories (default all).
        progress: Called with one line of text per event.

    Returns:
        Run name -> ``"extracted"``, ``"skipped: <why>"`` or ``"failed: <error>"``.

    Raises:
        ValueError: ``runs`` holds no run directory, or a name in ``only`` is not one.
    """
    from dem_reference.analyze import analyze
    from dem_reference.export import CALIBRATION_FILE, measure
    from dem_reference.runs import atomic_write_json, completion_problem

    runs = Path(runs)
    dirs = {p.parent.name: p.parent for p in sorted(runs.glob("*/metadata.json"))}
    if not dirs:
        raise ValueError(f"{runs!s} holds no run directories (*/metadata.json)")
    names = list(dirs) if only is None else ([only] if isinstance(only, str) else list(only))
    bad = [n for n in names if n not in dirs]
    if bad:
        raise ValueError(f"--only {bad}: no such run directory in {runs!s}; runs are {sorted(dirs)}")
    result = {}
    for name in names:
        d, t = dirs[name], time.perf_counter()
        why = completion_problem(d) or _postprocessing(d)
        if why is not None:
            result[name] = f"skipped: {why}"
            progress(f"{name}: skipped ({why})")
            continue
        try:
            summary = analyze(d, plots=False, write=False)
            cal = measure(d, summary, progress=progress)
        except ValueError as exc:                   # RunError is a ValueError
            result[name] = f"failed: {exc}"
            progress(f"{name}: FAILED: {exc}")
            continue
        atomic_write_json(d / "summary.json", summary)
        atomic_write_json(d / CALIBRATION_FILE, cal)
        result[name] = "extracted"
        progress(f"{name}: extracted (summary.json, {CALIBRATION_FILE} v{cal['version']}) in "
                 f"{time.perf_counter() - t:.0f} s")
    return result


def variant_table(runs) -> list[dict]:
    """Per run with a version-2 ``calibration.json``: its cluster variants side by side.

    Returns:
        One dict per run (sorted by name): ``name``, ``kind``, ``n_grains``, ``what``
        (``"I = ..."``, the measured inertial number, or ``"g = ..."``), and per variant
        key of ``calibration.json`` ``{"ell_w_d", "floor_d", "largest_fraction"}``, each
        ``[mean, stderr]`` (sizes in d). Runs without it are left out.
    """
    rows = []
    for cal_path in sorted(Path(runs).glob("*/calibration.json")):
        d = cal_path.parent
        cal = json.loads(cal_path.read_text())
        if cal.get("version", 0) < 2 or not (d / "summary.json").is_file():
            continue
        meta = json.loads((d / "metadata.json").read_text())
        flow = meta["parameters"]["flow"]
        diam = flow["grain"]["diameter"]
        s = json.loads((d / "summary.json").read_text())
        what = (f"I = {s['inertial_number']['mean']:.3g}" if flow["kind"] == "plane-shear"
                else f"g = {flow['body_force']:g}")
        row = {"name": d.name, "kind": flow["kind"], "n_grains": flow["n_grains"], "what": what}
        for key, e in cal["cluster_variants"].items():
            def scaled(pair, f=1.0):
                return [None if v is None else v * f for v in pair]
            row[key] = {"ell_w_d": scaled(e["mean"]["ell_weighted"], 1 / diam),
                        "floor_d": scaled(e["floor_mean"]["ell_weighted"], 1 / diam),
                        "largest_fraction": scaled(e["mean"]["largest_fraction"])}
        rows.append(row)
    return rows


def format_variant_table(rows) -> str:
    """Text table of :func:`variant_table` (mean +- stderr; sizes in d)."""
    def pm(pair, fmt):
        return "n/a" if pair[0] is None else (fmt.format(pair[0]) + " +- "
                                              + ("n/a" if pair[1] is None else fmt.format(pair[1])))
    keys = sorted({k for r in rows for k in r if isinstance(r[k], dict)}, key=lambda k: k != "vertex")
    head = f"{'run':18s} {'N':>6s} {'I or g':>12s}"
    for k in keys:
        head += f" | {k + ': ell_w/d':>16s} {'floor/d':>14s} {'largest':>16s}"
    lines = [head]
    for r in rows:
        line = f"{r['name']:18s} {r['n_grains']:>6d} {r['what']:>12s}"
        for k in keys:
            v = r[k]
            line += (f" | {pm(v['ell_w_d'], '{:.2f}'):>16s} {pm(v['floor_d'], '{:.2f}'):>14s} "
                     f"{pm(v['largest_fraction'], '{:.3f}'):>16s}")
        lines.append(line)
    return "\n".join(lines)


def _provenance(d: Path, entry: DatasetRun, table: str, out: Path, wall) -> None:
    from dem_reference.runs import atomic_write_json
    p = d / "provenance.json"
    old = json.loads(p.read_text()) if p.is_file() else {}
    total = old.get("wall_time_s", 0.0) + (wall or 0.0)
    atomic_write_json(p, {"name": entry.name, "table": table, "purpose": entry.purpose,
                          "command": command_of(entry, table, str(out)), "seed": entry.spec.seed,
                          "strain": entry.spec.flow.strain, "wall_time_s": total})


PACK_BUDGET_MB = 40.0
"""Default size budget of a bundle [MB]; :func:`pack` refuses a bundle above it."""
_PACK_FILES = ("metadata.json", "summary.json", "calibration.json", "provenance.json")


def _pack_dirs(runs: Path, table: str | None, partial: bool = False) -> tuple[list[Path], list[str]]:
    """The run directories to bundle and the table's runs left out (checked: with
    ``table``, exactly its runs, completed; ``partial``: its completed runs, the others
    left out)."""
    dirs = sorted(p.parent for p in runs.glob("*/metadata.json"))
    if not dirs:
        raise ValueError(f"{runs!s} holds no run directories (*/metadata.json)")
    left_out: list[str] = []
    if table is not None:
        if table not in TABLES:
            raise ValueError(f"table must be one of {sorted(TABLES)}, got {table!r}")
        names = {r.name for r in TABLES[table]}
        dirs = [d for d in dirs if d.name in names]
        done = {d.name for d in dirs if _completed_to(d)}
        left_out = sorted(names - done)
        if left_out and not partial:
            raise ValueError(f"{runs!s} lacks completed runs of the {table!r} table (resume them "
                             f"first, or pack --partial): {left_out}")
        dirs = [d for d in dirs if d.name in done]
        if not dirs:
            raise ValueError(f"{runs!s} holds no completed run of the {table!r} table")
    for d in dirs:
        missing = [f for f in ("summary.json", "calibration.json") if not (d / f).is_file()]
        if missing:
            raise ValueError(f"run {d!s} lacks {missing}: run `python -m dem_reference.dataset run` "
                             f"(or `python -m dem_reference.dataset extract`) first")
        cal = json.loads((d / "calibration.json").read_text())
        if cal.get("version", 0) < 2 or "cluster_variants" not in cal:
            raise ValueError(f"run {d!s}: calibration.json is version {cal.get('version')!r} without "
                             f"per-snapshot cluster variants; re-make it with `python -m "
                             f"dem_reference.dataset extract {runs!s} --only {d.name}`")
    return dirs, left_out


def _pack_plan(dirs, n_snapshots: int) -> list[tuple[Path, str]]:
    """(source file, path in the bundle) of every file of the bundle."""
    from dem_reference.runs import SNAPDIR, snapshot_paths
    plan = []
    for d in dirs:
        plan += [(d / f, f"{d.name}/{f}") for f in _PACK_FILES if (d / f).is_file()]
        plan += [(p, f"{d.name}/{SNAPDIR}/{p.name}") for p in snapshot_paths(d)[-n_snapshots:]]
    return plan


def pack(runs: str | Path, out: str | Path, *, table: str | None = None, n_snapshots: int = 2,
         budget_mb: float = PACK_BUDGET_MB, partial: bool = False,
         progress: Callable[[str], None] = print) -> Path:
    """Bundle the run directories in ``runs`` (analysed and extracted) into ``out``.

    Per run ``out/NAME/``: ``metadata.json``, ``summary.json``, ``calibration.json``
    (version 2: per-snapshot statistics of every cluster variant and their floor, so that
    any variant is re-measured from the bundle with error bars), ``provenance.json`` and
    the last ``n_snapshots`` snapshots (as the runner wrote them: compressed ``.npz``);
    ``out/dataset.json``: the list of runs with their provenance, the package versions
    and the bundle size; an existing ``out/README.md`` is kept. The bundle is built next to ``out`` and moved into place at the
    end (an existing ``out`` is replaced only then).

    With ``table``, exactly the runs of that table are bundled, and each must be
    completed; with ``partial`` too, its completed runs, and ``dataset.json`` lists the
    others under ``missing_runs`` (a campaign still running: adding its runs later only
    adds run directories to the bundle).

    Args:
        runs: Directory of the run directories.
        out: The bundle directory.
        table: Name of a table of :data:`TABLES`, or None (every run directory).
        n_snapshots: Snapshots kept per run, >= 0.
        budget_mb: Largest bundle size [MB = 1e6 bytes], > 0.
        partial: With ``table``: bundle its completed runs only.
        progress: Called with the bundle's size line.

    Raises:
        ValueError: ``runs`` holds no extracted run, a run lacks its files or has a
            version-1 ``calibration.json``, (with ``table``) a table run is missing or not
            completed, a bad ``n_snapshots``/``budget_mb``, or the bundle would exceed
            ``budget_mb`` (nothing is written then).
    """
    from dem_reference.runs import atomic_write_json, versions

    if isinstance(n_snapshots, bool) or not isinstance(n_snapshots, int) or n_snapshots < 0:
        raise ValueError(f"n_snapshots must be an integer >= 0, got {n_snapshots!r}")
    if not (isinstance(budget_mb, (int, float)) and budget_mb > 0):
        raise ValueError(f"budget_mb must be a number > 0 [MB], got {budget_mb!r}")
    runs, out = Path(runs), Path(out)
    dirs, left_out = _pack_dirs(runs, table, partial)
    plan = _pack_plan(dirs, n_snapshots)
    size = sum(src.stat().st_size for src, _ in plan)
    if size > budget_mb * 1e6:
        raise ValueError(f"the bundle would be {size / 1e6:.1f} MB, above the budget of {budget_mb:g} MB "
                         f"({len(dirs)} runs, {n_snapshots} snapshots each): keep fewer snapshots "
                         f"(--snapshots) or raise --budget-mb")
    tmp = out.with_name(f".tmp-{os.getpid()}-{out.name}")
    shutil.rmtree(tmp, ignore_errors=True)
    for src, rel in plan:
        (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, tmp / rel)
    index = [_pack_entry(d) for d in dirs]
    atomic_write_json(tmp / "dataset.json", {"format": "dem-reference dataset bundle", "table": table,
                                             "runs": index, "missing_runs": left_out,
                                             "versions": versions(),
                                             "n_snapshots_per_run": n_snapshots, "size_bytes": size})
    if (out / "README.md").is_file():          # the bundle's provenance text survives a re-pack
        shutil.copy2(out / "README.md", tmp / "README.md")
    if out.exists():
        old = out.with_name(f".old-{os.getpid()}-{out.name}")
        out.rename(old)
        tmp.rename(out)
        shutil.rmtree(old)
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp.rename(out)
    progress(f"bundle {out!s}: {len(dirs)} runs, {n_snapshots} snapshot(s) each, "
             f"{size / 1e6:.2f} MB (budget {budget_mb:g} MB)")
    return out


def _pack_entry(d: Path) -> dict:
    meta = json.loads((d / "metadata.json").read_text())
    prov = json.loads((d / "provenance.json").read_text()) if (d / "provenance.json").is_file() else {}
    return {"name": d.name, "flow": meta["parameters"]["flow"]["kind"],
            "seed": meta["seed"], "status": meta.get("status"),
            "command": prov.get("command"),
            "wall_time_s": prov.get("wall_time_s") or
            meta.get("performance_last_session", {}).get("wall_time_s"),
            "engine": meta.get("engine"), "git_commit": meta.get("git_commit")}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m dem_reference.dataset", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run (or resume) the runs of a table")
    r.add_argument("--out", type=Path, required=True)
    r.add_argument("--table", choices=sorted(TABLES), default="full")
    r.add_argument("--only", action="append", help="run only this name (repeatable)")
    r.add_argument("--resume", action="store_true")
    x = sub.add_parser("extract", help="re-make summary.json and calibration.json of existing runs")
    x.add_argument("runs", type=Path, help="directory of the run directories")
    x.add_argument("--only", action="append", help="only this run directory name (repeatable)")
    t = sub.add_parser("variants", help="print the cluster variants of every run (calibration.json v2)")
    t.add_argument("runs", type=Path, help="directory of the run directories")
    t.add_argument("--json", action="store_true", help="print JSON instead of a table")
    k = sub.add_parser("pack", help="bundle analysed runs into a small dataset directory")
    k.add_argument("--runs", type=Path, required=True)
    k.add_argument("--out", type=Path, required=True)
    k.add_argument("--table", choices=sorted(TABLES), default=None)
    k.add_argument("--snapshots", type=int, default=2, help="snapshots kept per run (default 2)")
    k.add_argument("--budget-mb", type=float, default=PACK_BUDGET_MB,
                   help=f"refuse a bundle above this size [MB] (default {PACK_BUDGET_MB:g})")
    k.add_argument("--partial", action="store_true",
                   help="with --table: bundle its completed runs, list the others in dataset.json")
    ls = sub.add_parser("list", help="print the table")
    ls.add_argument("--table", choices=sorted(TABLES), default="full")
    a = p.parse_args(argv)
    try:
        if a.command == "run":
            run_dataset(a.out, table=a.table, only=a.only, resume=a.resume,
                        progress=lambda line: print(line, flush=True))
        elif a.command == "extract":
            res = extract_runs(a.runs, only=a.only, progress=lambda line: print(line, flush=True))
            if any(v.startswith("failed") for v in res.values()):
                return 1
        elif a.command == "variants":
            rows = variant_table(a.runs)
            print(json.dumps(rows, indent=1) if a.json else format_variant_table(rows))
        elif a.command == "pack":
            pack(a.runs, a.out, table=a.table, n_snapshots=a.snapshots, budget_mb=a.budget_mb,
                 partial=a.partial,
                 progress=lambda line: print(line, flush=True))
        else:
            for e in TABLES[a.table]:
                f = e.spec.flow
                what = (f"I = {f.inertial_number}" if f.kind == "plane-shear" else f"g = {f.body_force} m/s^2")
                print(f"{e.name:20s} {f.kind:12s} N = {f.n_grains:6d} {what:18s} strain {f.strain:5g} "
                      f"seed {e.spec.seed:4d}  {e.purpose}")
    except ValueError as exc:
        print(f"dem_reference.dataset: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:   # Ctrl-C or SIGTERM: the run is marked "interrupted"
        print("dem_reference.dataset: interrupted; the same command with --resume continues",
              file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
