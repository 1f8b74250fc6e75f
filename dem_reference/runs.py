"""Run directories: metadata, snapshots, time series and checkpoints; resume.

Layout of a run directory::

    RUN/
      metadata.json        schema version, parameters with units, seed, engine and
                           versions, derived quantities, status
      timeseries.npz       one array per quantity, one entry per sample (SI)
      snapshots/snap_00000.npz ...   Snapshot.to_arrays() + "strain" (compressed)
      checkpoint.npz       engine state + runner state at the last checkpoint

Every file is written atomically (temporary file in the same directory, then
``os.replace``), so an interrupted run never leaves a half-written file.

Resume: the engine is rebuilt from its saved state at *every* checkpoint, in an
uninterrupted run as in a resumed one. A resumed run therefore repeats exactly the
same operations from the last checkpoint and gives bit-for-bit the same snapshots
and time series as an uninterrupted run.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import subprocess
import time as _time
from pathlib import Path
from typing import Callable

import numpy as np

from dem_reference.engines import create_engine, effective_engine_options, restore_engine
from dem_reference.flows import System, build_system, strain_rate
from dem_reference.params import Poiseuille, RunSpec, spec_from_dict, units_of
from dem_reference.snapshot import Snapshot

__all__ = ["SCHEMA_VERSION", "RunError", "run", "load_metadata", "load_spec", "load_timeseries",
           "snapshot_paths", "load_snapshot", "atomic_write_json", "atomic_savez"]

SCHEMA_VERSION = 1
"""Version of the run-directory format; a resume requires the same version."""

METADATA = "metadata.json"
TIMESERIES = "timeseries.npz"
CHECKPOINT = "checkpoint.npz"
SNAPDIR = "snapshots"


class RunError(ValueError):
    """A run directory cannot be used as asked (the message says why)."""


# ----------------------------------------------------------------------------- atomic files
def _tmp(path: Path, suffix: str = "") -> Path:
    return path.with_name(f".tmp-{os.getpid()}-{path.name}{suffix}")


def atomic_write_json(path, obj) -> None:
    """Write ``obj`` as JSON to ``path`` atomically."""
    path = Path(path)
    tmp = _tmp(path)
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2, sort_keys=True, default=_json_default)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def atomic_savez(path, compressed: bool = True, **arrays) -> None:
    """``np.savez[_compressed]`` to ``path`` atomically."""
    path = Path(path)
    tmp = _tmp(path, ".npz")
    with open(tmp, "wb") as f:
        (np.savez_compressed if compressed else np.savez)(f, **arrays)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


# ----------------------------------------------------------------------------- reading
def load_metadata(run_dir) -> dict:
    """The run's ``metadata.json`` (raises :class:`RunError` if there is none)."""
    p = Path(run_dir) / METADATA
    if not p.is_file():
        raise RunError(f"{run_dir!s} is not a run directory (no {METADATA})")
    with open(p) as f:
        return json.load(f)


def load_spec(run_dir) -> RunSpec:
    """The :class:`~dem_reference.params.RunSpec` a run was made with."""
    meta = load_metadata(run_dir)
    _check_schema(meta, run_dir)
    return spec_from_dict(meta["parameters"])


def load_timeseries(run_dir) -> dict[str, np.ndarray]:
    """Time series of a run: dict quantity -> (S,) array (SI; see the engine's ``sample``)."""
    p = Path(run_dir) / TIMESERIES
    if not p.is_file():
        raise RunError(f"{run_dir!s} has no {TIMESERIES} yet")
    with np.load(p) as z:
        return {k: z[k] for k in z.files}


def snapshot_paths(run_dir) -> list[Path]:
    """Snapshot files in order."""
    return sorted((Path(run_dir) / SNAPDIR).glob("snap_*.npz"))


def load_snapshot(path) -> tuple[Snapshot, float]:
    """(snapshot, strain at which it was taken)."""
    with np.load(path) as z:
        return Snapshot.from_arrays(z), float(z["strain"])


def _check_schema(meta: dict, run_dir) -> None:
    v = meta.get("schema_version")
    if v != SCHEMA_VERSION:
        raise RunError(f"{run_dir!s} was written with schema version {v!r}; this code reads and "
                       f"resumes schema version {SCHEMA_VERSION} only")


def _diff(a, b, prefix="") -> list[str]:
    out = []
    for k in sorted(set(a) | set(b)):
        if isinstance(a.get(k), dict) and isinstance(b.get(k), dict):
            out += _diff(a[k], b[k], prefix + k + ".")
        elif a.get(k) != b.get(k):
            out.append(f"{prefix}{k}: run has {a.get(k)!r}, asked {b.get(k)!r}")
    return out


def _spec_diff(meta: dict, spec: RunSpec, checkpoint: Path) -> list[str]:
    """Differences between a run (its metadata and checkpoint) and the spec asked for.

    Engine options are compared by their values in use, not as written: an option given
    at its default equals one left out. The run's values are the ones its metadata records
    (older runs: their overrides plus today's defaults) and the ones saved in its
    checkpoint, with which the engine continues.
    """
    run_params, asked = dict(meta["parameters"]), spec.to_dict()
    run_overrides = run_params.pop("engine_options", {})
    asked.pop("engine_options", None)
    diff = _diff(run_params, asked)
    if diff or not spec.effective_engine_options():
        return diff
    want = spec.effective_engine_options()
    recorded = meta.get("engine_options") or effective_engine_options(spec.engine, run_overrides)
    diff = [d.replace("run has", "run's metadata has") for d in _diff(recorded, want, "engine_options.")]
    saved = {}
    if checkpoint.is_file():
        with np.load(checkpoint) as z:
            saved = {k[4:]: z[k].item() for k in z.files if k.startswith("opt_")}
    if saved and saved != recorded:              # an inconsistent run: say both
        diff += [d.replace("run has", "run's checkpoint has") for d in _diff(saved, want, "engine_options.")]
    return diff


def _git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent,
                              capture_output=True, text=True, timeout=5).stdout.strip() or None
    except Exception:
        return None


# ----------------------------------------------------------------------------- running
def _metadata(spec: RunSpec, system: System, versions: dict, status: str, extra: dict,
              dt: float | None = None) -> dict:
    """``dt``: the engine's own time step [s] if it is not ``System.dt`` (LAMMPS)."""
    flow = spec.flow
    derived = {"t0": flow.t0, "dt": system.dt if dt is None else float(dt), "lx": system.lx,
               "n_walls": len(system.walls),
               "wall_velocity_bottom": system.walls[0].velocity_x if system.walls else None,
               "wall_velocity_top": system.walls[1].velocity_x if system.walls else None,
               "shear_rate_imposed": system.shear_rate if system.periodic_y else None}
    opts = spec.effective_engine_options()   # every engine option's value ({} for pymunk)
    return {"schema_version": SCHEMA_VERSION, "format": "dem-reference run",
            "parameters": spec.to_dict(), "units": units_of(spec), "seed": spec.seed,
            "engine": versions, **({"engine_options": opts} if opts else {}), "derived": derived,
            "derived_units": {"t0": "s", "dt": "s", "lx": "m", "wall_velocity_bottom": "m/s",
                              "wall_velocity_top": "m/s", "shear_rate_imposed": "1/s"},
            "status": status, "created": _dt.datetime.now(_dt.timezone.utc).isoformat(),
            "host": platform.node(), "git_commit": _git_commit(), **extra}


def _prepare(spec: RunSpec, out: Path, resume: bool):
    """Check the output directory; return (metadata or None)."""
    if out.exists() and not out.is_dir():
        raise RunError(f"--out {out!s} exists and is not a directory")
    meta_path = out / METADATA
    if meta_path.is_file():
        meta = load_metadata(out)
        _check_schema(meta, out)
        if not resume:
            raise RunError(f"--out {out!s} already holds a run (status {meta.get('status')!r}); "
                           "pass --resume to continue it or choose another directory")
        run_strain = meta["parameters"]["flow"].get("strain")
        extend = run_strain is not None and spec.flow.strain > run_strain
        diff = [d for d in _spec_diff(meta, spec, out / CHECKPOINT)
                if not (extend and d.startswith("flow.strain:"))]
        if diff:
            hint = (f" (only a longer --strain than the run's {run_strain!r} may be asked, to "
                    "extend it)") if any(d.startswith("flow.strain:") for d in diff) else ""
            raise RunError(f"cannot resume {out!s} with other parameters: " + "; ".join(diff) + hint)
        if not (out / CHECKPOINT).is_file():
            raise RunError(f"cannot resume {out!s}: it has no {CHECKPOINT}")
        return meta
    if resume:
        raise RunError(f"nothing to resume: {out!s} holds no run ({METADATA} missing)")
    if out.is_dir() and any(out.iterdir()):
        raise RunError(f"--out {out!s} is not empty and holds no run; choose an empty or new directory")
    return None


def run(spec: RunSpec, out, *, resume: bool = False,
        progress: Callable[[dict], None] | None = None,
        stop_after_checkpoints: int | None = None) -> Path:
    """Run (or resume) a DEM simulation into the directory ``out``.

    Args:
        spec: What to run.
        out: Run directory (created; must be new or empty unless ``resume``).
        resume: Continue the run in ``out`` from its last checkpoint; the parameters
            must be the same as the run's, except a larger ``strain``, which extends
            the run (also a completed one; recorded in ``metadata["extensions"]``).
        progress: Called after every sample with a dict (``strain``, ``target``,
            ``steps``, ``time`` [s], ``steps_per_s``, ``grain_steps_per_s``).
        stop_after_checkpoints: Stop (as if interrupted) after writing this many
            checkpoints in this call (for tests of resume).

    Returns:
        The run directory.

    Raises:
        RunError: the directory holds another run, another schema, other parameters,
            or nothing to resume.
    """
    if not isinstance(spec, RunSpec):
        raise TypeError(f"spec must be a RunSpec, got {type(spec).__name__}")
    out = Path(out)
    meta = _prepare(spec, out, resume)
    num = spec.numerics
    flow = spec.flow
    if meta is not None and flow.strain > meta["parameters"]["flow"].get("strain", flow.strain):
        # extend the run to a larger strain: from its last checkpoint (written at the end),
        # recorded in the metadata; the parameters become the longer run's
        meta.setdefault("extensions", []).append(
            {"from_strain": meta["parameters"]["flow"]["strain"], "to_strain": flow.strain,
             "at": _dt.datetime.now(_dt.timezone.utc).isoformat(), "git_commit": _git_commit()})
        meta["parameters"]["flow"]["strain"] = flow.strain
        meta["status"] = "interrupted"
        atomic_write_json(out / METADATA, meta)
    elif meta is not None and meta.get("status") == "completed":
        return out
    if meta is None:
        system = build_system(spec)
        engine = create_engine(spec.engine, system, num, spec.engine_options)
        (out / SNAPDIR).mkdir(parents=True, exist_ok=True)
        meta = _metadata(spec, system, engine.versions(), "running", {},
                         dt=getattr(engine, "time_step", None))
        atomic_write_json(out / METADATA, meta)
        rstate = {"strain": 0.0, "n_snap": 0, "next_snap": 0.0, "n_ckpt": 0,
                  "next_ckpt": num.checkpoint_strain}
        rows: dict[str, list] = {}
        engine = _checkpoint(out, engine, rstate, rows, spec)
    else:
        with np.load(out / CHECKPOINT) as z:
            state = {k: z[k] for k in z.files}
        rstate = json.loads(str(state.pop("runner")))
        rows = {k[3:]: list(state.pop(k)) for k in list(state) if k.startswith("ts_")}
        engine = restore_engine(spec.engine, state, num, spec.engine_options)
        system = engine.system
        meta["status"] = "running"
        atomic_write_json(out / METADATA, meta)
    target = flow.strain
    t_max = flow.max_time_t0 * flow.t0 if isinstance(flow, Poiseuille) else float("inf")
    tacc = {"space_step": 0.0, "total": 0.0, "steps": 0}
    try:
        engine = _loop(out, spec, engine, system, rstate, rows, meta, progress,
                       stop_after_checkpoints, t_max, tacc)
    except KeyboardInterrupt:
        meta["status"] = "interrupted"       # the last checkpoint is intact: --resume
        atomic_write_json(out / METADATA, meta)
        raise
    if engine is None:                       # stopped after stop_after_checkpoints
        return out
    meta["status"] = "completed"
    meta["finished"] = _dt.datetime.now(_dt.timezone.utc).isoformat()
    if engine.time >= t_max and rstate["strain"] < target:
        meta["warning"] = (f"stopped at the time limit max_time_t0={flow.max_time_t0} with strain "
                           f"{rstate['strain']:.4g} < {target}")
    _add_timing(tacc, engine)
    tm = tacc
    meta["performance_last_session"] = {
        "steps": int(tm["steps"]), "wall_time_s": tm["total"], "space_step_s": tm["space_step"],
        "grain_steps_per_s": tm["steps"] * system.positions.shape[0] / max(tm["total"], 1e-12),
        "wrapper_overhead": (tm["total"] - tm["space_step"]) / max(tm["space_step"], 1e-12)}
    atomic_write_json(out / METADATA, meta)
    return out


def _loop(out, spec, engine, system, rstate, rows, meta, progress, stop_after_checkpoints, t_max, tacc):
    """Step, sample, snapshot and checkpoint until the target strain; the final engine
    (None when stopped by ``stop_after_checkpoints``)."""
    num, target = spec.numerics, spec.flow.strain
    n_ckpt_here = 0
    wall0 = _time.perf_counter()
    steps0 = engine.steps
    while rstate["strain"] < target and engine.time < t_max:
        t_before = engine.time  # [s]; each engine has its own time step (soft contacts: smaller)
        engine.step(num.sample_steps)
        smp = engine.sample()
        rstate["strain"] += strain_rate(spec, system, smp) * (engine.time - t_before)
        smp["strain"] = rstate["strain"]
        for k, v in smp.items():
            rows.setdefault(k, []).append(v)
        if rstate["strain"] >= rstate["next_snap"]:
            snap = engine.snapshot()
            atomic_savez(out / SNAPDIR / f"snap_{rstate['n_snap']:05d}.npz", strain=rstate["strain"],
                         **snap.to_arrays())
            rstate["n_snap"] += 1
            rstate["next_snap"] += num.snapshot_strain
        done = rstate["strain"] >= target or engine.time >= t_max
        if rstate["strain"] >= rstate["next_ckpt"] or done:
            rstate["next_ckpt"] += num.checkpoint_strain
            rstate["n_ckpt"] += 1
            _add_timing(tacc, engine)
            engine = _checkpoint(out, engine, rstate, rows, spec)
            n_ckpt_here += 1
            if not done and stop_after_checkpoints is not None and n_ckpt_here >= stop_after_checkpoints:
                meta["status"] = "interrupted"
                atomic_write_json(out / METADATA, meta)
                return None
        if progress is not None:
            el = _time.perf_counter() - wall0
            sps = (engine.steps - steps0) / max(el, 1e-9)
            progress({"strain": rstate["strain"], "target": target, "steps": engine.steps,
                      "time": engine.time, "steps_per_s": sps,
                      "grain_steps_per_s": sps * system.positions.shape[0]})
    return engine


def _add_timing(acc: dict, engine) -> None:
    for k, v in engine.timing().items():
        acc[k] = acc.get(k, 0) + v


def _checkpoint(out: Path, engine, rstate: dict, rows: dict, spec: RunSpec):
    """Write time series and checkpoint, then rebuild the engine from the saved state."""
    ts = {k: np.asarray(v, dtype=float) for k, v in rows.items()}
    atomic_savez(out / TIMESERIES, compressed=False, **ts)
    state = engine.state()
    atomic_savez(out / CHECKPOINT, runner=np.asarray(json.dumps(rstate)),
                 **{"ts_" + k: v for k, v in ts.items()}, **state)
    # rebuild from exactly what was saved (as a resumed run does), so both continue alike
    with np.load(out / CHECKPOINT) as z:
        saved = {k: z[k] for k in z.files if k != "runner" and not k.startswith("ts_")}
    return restore_engine(spec.engine, saved, spec.numerics, spec.engine_options)
