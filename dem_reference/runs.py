"""Run directories: metadata, snapshots, time series and checkpoints; resume.

Layout of a run directory::

    RUN/
      metadata.json        schema version, parameters with units, seed, engine and
                           versions, derived quantities, status
      timeseries.npz       one array per quantity, one entry per sample (SI)
      snapshots/snap_00000.npz ...   Snapshot.to_arrays() + "strain" (compressed)
      checkpoint.npz       engine state + runner state at the last checkpoint
      checkpoint.prev.npz  the same at the checkpoint before it
      checksums.json       sha256 of both checkpoints (with their strain and count),
                           of the snapshots up to the last checkpoint and of the
                           time series

``status`` in the metadata is ``"running"``, ``"interrupted"`` (SIGINT or SIGTERM, or
``stop_after_checkpoints``: the checkpoints are intact, ``--resume`` continues) or
``"completed"``. A run killed outright (SIGKILL, power loss) keeps ``"running"``.

Every file is written atomically (temporary file ``.tmp-PID-NAME`` in the same
directory, fsync, then ``os.replace``), so an interrupted run never leaves a
half-written file, only possibly an orphan temporary, which a resume removes (those of
processes no longer alive). Under MPI only rank 0 writes; every rank computes the same.

Resume: the engine is rebuilt from its saved state at *every* checkpoint, in an
uninterrupted run as in a resumed one. A resumed run therefore repeats exactly the
same operations from the checkpoint it resumes from and gives bit-for-bit the same
snapshots and time series as an uninterrupted run. On resume:

* the newest checkpoint whose sha256 is in ``checksums.json`` is used; a newer one
  that does not match (truncated, damaged, or written just before the interruption)
  is skipped with a :class:`RunWarning` and the previous one used. A run without
  ``checksums.json`` (older runs: a single ``checkpoint.npz``) has its checkpoint
  verified by reading every array (the zip CRC32);
* the snapshots written before that checkpoint are verified (sha256, or read in full
  when unlisted); a missing or damaged one is an error (the run cannot continue
  bit-identically: remove the checkpoints to rerun it from the start). Snapshots
  written after it are deleted (they are written again);
* a run interrupted before its first checkpoint holds no state worth keeping: it is
  restarted from the start in the same directory (a run is a deterministic function of
  its parameters and seed, so this is the run it would have been).

For tests of this, ``DEM_REFERENCE_KILL_AT_WRITE=k`` (``k:TERM`` for SIGTERM) makes the
process signal itself (SIGKILL) at the k-th write point: just before and just after
every rename or removal in a run directory, counted from the start of the process.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import io
import json
import os
import platform
import re
import signal
import subprocess
import threading
import time as _time
import warnings
from importlib import metadata as _metadata_lib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from dem_reference.engines import create_engine, effective_engine_options, restore_engine
from dem_reference.flows import System, build_system, strain_rate
from dem_reference.params import PoiseuilleSpec, RunSpec, spec_from_dict, units_of
from dem_reference.snapshot import Snapshot

__all__ = ["SCHEMA_VERSION", "RunError", "RunWarning", "RunTerminated", "run", "load_metadata",
           "load_spec", "load_timeseries", "load_checksums", "snapshot_paths", "load_snapshot",
           "verify_snapshot", "atomic_write_json", "atomic_savez", "remove_orphan_temporaries",
           "completion_problem",
           "versions"]

SCHEMA_VERSION = 1
"""Version of the run-directory format; a resume requires the same version."""

METADATA = "metadata.json"
TIMESERIES = "timeseries.npz"
CHECKPOINT = "checkpoint.npz"
CHECKPOINT_PREV = "checkpoint.prev.npz"
CHECKSUMS = "checksums.json"
SNAPDIR = "snapshots"
KILL_ENV = "DEM_REFERENCE_KILL_AT_WRITE"
_SNAP_RE = re.compile(r"snap_(\d{5,})\.npz$")
_TMP_RE = re.compile(r"\.tmp-(\d+)-")


class RunError(ValueError):
    """A run directory cannot be used as asked (the message says why)."""


class RunWarning(UserWarning):
    """A run directory was repaired on resume, or is incomplete (the message says how)."""


class RunTerminated(KeyboardInterrupt):
    """The run received SIGTERM (handled like SIGINT: status ``"interrupted"``)."""


# ----------------------------------------------------------------------------- atomic files
_write_count = 0


def _write_point() -> None:
    """Count a write point; signal this process at the one ``DEM_REFERENCE_KILL_AT_WRITE`` names."""
    global _write_count
    _write_count += 1
    hook = os.environ.get(KILL_ENV)
    if hook:
        k, _, sig = hook.partition(":")
        if int(k) == _write_count:
            os.kill(os.getpid(), signal.SIGTERM if sig.upper() == "TERM" else signal.SIGKILL)


def _tmp(path: Path, suffix: str = "") -> Path:
    return path.with_name(f".tmp-{os.getpid()}-{path.name}{suffix}")


_fsync = os.fsync       # (tests of kills may replace it: a SIGKILL loses no written data)


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        _fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _sha256_file(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _atomic_write(path: Path, write: Callable, suffix: str = "") -> str:
    """Write through ``write(file)`` to a temporary sibling, fsync, rename; the sha256."""
    tmp = _tmp(path, suffix)
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            _fsync(f.fileno())
        sha = _sha256_file(tmp)
        _write_point()
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)
    _write_point()
    return sha


def _replace(src: Path, dst: Path) -> None:
    _write_point()
    os.replace(src, dst)
    _fsync_dir(dst.parent)
    _write_point()


def _remove(path: Path) -> None:
    if path.exists() or path.is_symlink():
        _write_point()
        path.unlink(missing_ok=True)
        _write_point()


def atomic_write_json(path: str | Path, obj: object) -> str:
    """Write ``obj`` as JSON to ``path`` atomically; the file's sha256."""
    text = json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n"
    return _atomic_write(Path(path), lambda f: f.write(text.encode()))


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def atomic_savez(path: str | Path, compressed: bool = True, **arrays: np.ndarray) -> str:
    """``np.savez[_compressed]`` to ``path`` atomically; the file's sha256."""
    return _atomic_write(Path(path), lambda f: (np.savez_compressed if compressed else np.savez)(f, **arrays),
                         ".npz")


def _npz_bytes(compressed: bool = True, **arrays) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return buf.getvalue()


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return False            # not writing now: a temporary of ours is a leftover too
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return True
    return True


def _is_orphan(p: Path) -> bool:
    """Whether ``p`` is named like a temporary (``.tmp-PID-*``) of a process no longer alive."""
    m = _TMP_RE.match(p.name)
    return bool(m) and not _pid_alive(int(m.group(1)))


def remove_orphan_temporaries(run_dir: str | Path) -> list[Path]:
    """Remove the ``.tmp-PID-*`` files of processes no longer alive in a run directory
    (and its ``snapshots/``); the files removed."""
    run_dir = Path(run_dir)
    gone = []
    for d in (run_dir, run_dir / SNAPDIR):
        if not d.is_dir():
            continue
        for p in sorted(d.iterdir()):
            if p.is_file() and _is_orphan(p):
                _remove(p)
                gone.append(p)
    return gone


def completion_problem(run_dir: str | Path) -> str | None:
    """Why a run directory is not a completed run at rest, or None if it is.

    A run is at rest and completed when its metadata says ``"completed"``, no checkpoint
    is newer than that metadata (the runner writes the completed metadata after the last
    checkpoint; a resumed or extended run writes checkpoints after it) and no live
    process holds a temporary file (``.tmp-PID-*``) in it.
    """
    run_dir = Path(run_dir)
    try:
        meta = load_metadata(run_dir)
    except RunError as exc:
        return str(exc)
    if meta.get("status") != "completed":
        return f"not completed (status {meta.get('status')!r})"
    t_meta = (run_dir / METADATA).stat().st_mtime
    for name in (CHECKPOINT, CHECKPOINT_PREV):
        p = run_dir / name
        if p.is_file() and p.stat().st_mtime > t_meta:
            return f"running: {name} is newer than its completed metadata"
    for d in (run_dir, run_dir / SNAPDIR):
        for p in (sorted(d.iterdir()) if d.is_dir() else []):
            m = _TMP_RE.match(p.name)
            if m and _pid_alive(int(m.group(1))):
                return f"running: process {m.group(1)} is writing {p.name}"
    return None


# ----------------------------------------------------------------------------- reading
def load_metadata(run_dir: str | Path) -> dict:
    """The run's ``metadata.json`` (raises :class:`RunError` if there is none or it is damaged)."""
    p = Path(run_dir) / METADATA
    if not p.is_file():
        raise RunError(f"{run_dir!s} is not a run directory (no {METADATA})")
    try:
        meta = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunError(f"{run_dir!s}: {METADATA} is unreadable ({type(exc).__name__}: {exc})") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("parameters"), dict):
        raise RunError(f"{run_dir!s}: {METADATA} is damaged (no 'parameters' table)")
    return meta


def load_spec(run_dir: str | Path) -> RunSpec:
    """The :class:`~dem_reference.params.RunSpec` a run was made with."""
    meta = load_metadata(run_dir)
    _check_schema(meta, run_dir)
    try:
        return spec_from_dict(meta["parameters"])
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        raise RunError(f"{run_dir!s}: the parameters of {METADATA} are damaged or invalid "
                       f"({type(exc).__name__}: {exc})") from None


def load_timeseries(run_dir: str | Path) -> dict[str, np.ndarray]:
    """Time series of a run: dict quantity -> (S,) array (SI; see the engine's ``sample``)."""
    p = Path(run_dir) / TIMESERIES
    if not p.is_file():
        raise RunError(f"{run_dir!s} has no {TIMESERIES}")
    try:
        with np.load(p) as z:
            return {k: z[k] for k in z.files}
    except Exception as exc:       # zipfile.BadZipFile, EOFError, OSError, ValueError, ...
        raise RunError(f"{run_dir!s}: {TIMESERIES} is unreadable ({type(exc).__name__}: {exc})") from None


def load_checksums(run_dir: str | Path) -> dict | None:
    """The run's ``checksums.json`` (None for runs written without one, or if unreadable)."""
    p = Path(run_dir) / CHECKSUMS
    try:
        c = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return c if isinstance(c, dict) else None


def snapshot_paths(run_dir: str | Path) -> list[Path]:
    """Snapshot files in order."""
    return sorted(p for p in (Path(run_dir) / SNAPDIR).glob("snap_*.npz") if _SNAP_RE.match(p.name))


def snapshot_index(path) -> int:
    """The number ``k`` of ``snap_k.npz``."""
    m = _SNAP_RE.match(Path(path).name)
    if not m:
        raise ValueError(f"{path!s} is not a snapshot file name (snap_00000.npz)")
    return int(m.group(1))


def load_snapshot(path: str | Path) -> tuple[Snapshot, float]:
    """(snapshot, strain at which it was taken); :class:`RunError` naming the file if it
    is unreadable or incomplete."""
    try:
        with np.load(path) as z:
            return Snapshot.from_arrays(z), float(z["strain"])
    except Exception as exc:
        raise RunError(f"snapshot {path!s} is unreadable ({type(exc).__name__}: {exc})") from None


def verify_snapshot(path: str | Path, sha256: str | None = None) -> str | None:
    """What is wrong with a snapshot file (None if nothing): missing, sha256 other than
    ``sha256`` when given, otherwise not loadable in full."""
    path = Path(path)
    if not path.is_file():
        return "missing"
    if sha256 is not None:
        return None if _sha256_file(path) == sha256 else "sha256 mismatch (truncated or damaged)"
    try:
        load_snapshot(path)
    except RunError as exc:
        return str(exc).split(" is ", 1)[-1]
    return None


def _load_npz_bytes(data: bytes) -> dict:
    """Every array of an npz held in memory (reading all of them checks the zip CRC32)."""
    with np.load(io.BytesIO(data)) as z:
        return {k: z[k] for k in z.files}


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


def _saved_options(out: Path) -> dict:
    """Engine options saved in the newest readable checkpoint ({} if none)."""
    for name in (CHECKPOINT, CHECKPOINT_PREV):
        p = out / name
        if not p.is_file():
            continue
        try:
            with np.load(p) as z:
                return {k[4:]: z[k].item() for k in z.files if k.startswith("opt_")}
        except Exception:
            continue
    return {}


def _spec_diff(meta: dict, spec: RunSpec, out: Path) -> list[str]:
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
    saved = _saved_options(out)
    if saved and saved != recorded:              # an inconsistent run: say both
        diff += [d.replace("run has", "run's checkpoint has") for d in _diff(saved, want, "engine_options.")]
    return diff


def _git_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent,
                              capture_output=True, text=True, timeout=5).stdout.strip() or None
    except Exception:
        return None


# ----------------------------------------------------------------------------- checkpoints
@dataclass
class _Book:
    """What the runner knows of the checkpoint files: which one is the newest valid
    (``good``: a file name or None), the manifest entries of both and the snapshot sums."""

    good: str | None = None
    entries: dict = field(default_factory=dict)
    snapshots: dict = field(default_factory=dict)
    timeseries: str | None = None


@dataclass
class _Resume:
    state: dict | None            # checkpoint arrays (None: start from scratch)
    book: _Book
    warnings: list
    stale: list                   # snapshot files to delete (written after the checkpoint)


def _write_checksums(out: Path, book: _Book) -> None:
    atomic_write_json(out / CHECKSUMS, {
        "format": "dem-reference checksums", "algorithm": "sha256",
        "checkpoints": book.entries, "snapshots": dict(sorted(book.snapshots.items())),
        "timeseries": book.timeseries})


def _select_checkpoint(out: Path) -> _Resume:
    """Choose the checkpoint to resume from and check the snapshots before it (read-only).

    Raises:
        RunError: checkpoint files exist but none is usable, or a snapshot before the
            chosen checkpoint is missing or damaged.
    """
    manifest = load_checksums(out)
    known = {}
    if manifest is not None:
        for name, e in (manifest.get("checkpoints") or {}).items():
            if isinstance(e, dict) and e.get("sha256"):
                known[e["sha256"]] = e
    problems, cands = [], []
    for name in (CHECKPOINT, CHECKPOINT_PREV):
        p = out / name
        if not p.is_file():
            continue
        data = p.read_bytes()
        sha = hashlib.sha256(data).hexdigest()
        if manifest is not None and sha not in known:
            problems.append(f"{name} does not match its sha256 in {CHECKSUMS} (truncated, damaged, "
                            "or written just before an interruption)")
            continue
        try:
            state = _load_npz_bytes(data)
            rstate = json.loads(str(state["runner"]))
            n_ckpt = int(rstate["n_ckpt"])
        except Exception as exc:
            problems.append(f"{name} is unreadable ({type(exc).__name__}: {exc})")
            continue
        cands.append((n_ckpt, name, sha, state, rstate))
    if not cands:
        if problems:
            raise RunError(f"cannot resume {out!s}: " + "; ".join(problems) + "; no usable checkpoint "
                           f"is left (remove {CHECKPOINT} and {CHECKPOINT_PREV} to rerun it from the "
                           "start with --resume)")
        return _Resume(None, _Book(), [f"{out!s} has no checkpoint (interrupted before its first one): "
                                       "restarting the run from the start"], [])
    cands.sort(key=lambda c: c[0], reverse=True)
    n_ckpt, name, sha, state, rstate = cands[0]
    warn = [f"{out!s}: {p}; resuming from {name} (checkpoint {n_ckpt}, strain "
            f"{rstate['strain']:.6g})" for p in problems]
    book = _Book(good=name)
    for c in cands:
        book.entries[c[1]] = {"sha256": c[2], "n_ckpt": c[0], "strain": c[4]["strain"],
                              "n_snap": c[4]["n_snap"]}
    if len(cands) == 2 and cands[1][1] == CHECKPOINT:
        book.entries.pop(CHECKPOINT)          # an older one in the current slot: overwritten next
    sums = (manifest or {}).get("snapshots") or {}
    n_snap = int(rstate["n_snap"])
    bad = []
    for i in range(n_snap):
        p = out / SNAPDIR / f"snap_{i:05d}.npz"
        what = verify_snapshot(p, sums.get(p.name))
        if what is not None:
            bad.append(f"{p.name} ({what})")
        else:
            book.snapshots[p.name] = sums.get(p.name) or _sha256_file(p)
    if bad:
        raise RunError(f"cannot resume {out!s} from {name} (strain {rstate['strain']:.6g}): snapshots "
                       f"written before it are damaged: {', '.join(bad)}; the run cannot continue "
                       f"bit-identically (remove {CHECKPOINT} and {CHECKPOINT_PREV} to rerun it from "
                       "the start with --resume)")
    stale = [p for p in snapshot_paths(out) if snapshot_index(p) >= n_snap]
    return _Resume(state, book, warn, stale)


def _checkpoint(out: Path, engine, rstate: dict, rows: dict, spec: RunSpec, book: _Book, write: bool):
    """Write time series and checkpoint (the current one becomes the previous one), then
    rebuild the engine from exactly the saved state."""
    ts = {k: np.asarray(v, dtype=float) for k, v in rows.items()}
    state = engine.state()
    data = _npz_bytes(runner=np.asarray(json.dumps(rstate)), **{"ts_" + k: v for k, v in ts.items()},
                      **state)
    if write:
        book.timeseries = atomic_savez(out / TIMESERIES, compressed=False, **ts)
        cur, prev = out / CHECKPOINT, out / CHECKPOINT_PREV
        if book.good == CHECKPOINT and cur.is_file():
            _replace(cur, prev)
            book.entries = {CHECKPOINT_PREV: book.entries[CHECKPOINT]} if CHECKPOINT in book.entries else {}
        elif book.good == CHECKPOINT_PREV:
            book.entries = {k: v for k, v in book.entries.items() if k == CHECKPOINT_PREV}
        else:
            book.entries = {}
        sha = _atomic_write(cur, lambda f: f.write(data), ".npz")
        book.entries[CHECKPOINT] = {"sha256": sha, "n_ckpt": rstate["n_ckpt"],
                                    "strain": rstate["strain"], "n_snap": rstate["n_snap"]}
        book.good = CHECKPOINT
        _write_checksums(out, book)
    saved = {k: v for k, v in _load_npz_bytes(data).items() if k != "runner" and not k.startswith("ts_")}
    return restore_engine(spec.engine, saved, spec.numerics, spec.engine_options)


# ----------------------------------------------------------------------------- running
def versions() -> dict[str, str]:
    """Versions of Python and of the packages a DEM dataset depends on."""
    out = {"python": platform.python_version()}
    for dist in ("nonlocal-fem", "numpy", "scipy", "pymunk", "lammps"):
        try:
            out[dist] = _metadata_lib.version(dist)
        except _metadata_lib.PackageNotFoundError:
            pass
    return out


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


def _only_leftovers(out: Path) -> bool:
    """Whether ``out`` holds nothing but orphan temporaries and an empty ``snapshots/``
    (a run killed while writing its first file)."""
    for p in out.iterdir():
        if p.is_file() and _is_orphan(p):
            continue
        if p.name == SNAPDIR and p.is_dir() and all(_is_orphan(q) for q in p.iterdir()):
            continue
        return False
    return True


def _prepare(spec: RunSpec, out: Path, resume: bool):
    """Check the output directory (read-only); return the run's metadata or None (a new run)."""
    if out.exists() and not out.is_dir():
        raise RunError(f"--out {out!s} exists and is not a directory")
    meta_path = out / METADATA
    if meta_path.is_file():
        meta = load_metadata(out)
        _check_schema(meta, out)
        if not resume:
            started = "" if (out / CHECKPOINT).is_file() or (out / CHECKPOINT_PREV).is_file() else \
                " (interrupted before its first checkpoint: --resume restarts it from the start)"
            raise RunError(f"--out {out!s} already holds a run (status {meta.get('status')!r}){started}; "
                           "pass --resume to continue it or choose another directory")
        run_strain = meta["parameters"].get("flow", {}).get("strain")
        extend = run_strain is not None and spec.flow.strain > run_strain
        diff = [d for d in _spec_diff(meta, spec, out)
                if not (extend and d.startswith("flow.strain:"))]
        if diff:
            hint = (f" (only a longer --strain than the run's {run_strain!r} may be asked, to "
                    "extend it)") if any(d.startswith("flow.strain:") for d in diff) else ""
            raise RunError(f"cannot resume {out!s} with other parameters: " + "; ".join(diff) + hint)
        return meta
    if out.is_dir() and any(out.iterdir()):
        if _only_leftovers(out):
            return None
        raise RunError(f"--out {out!s} is not empty and holds no run; choose an empty or new directory")
    if resume:
        raise RunError(f"nothing to resume: {out!s} holds no run ({METADATA} missing)")
    return None


def _clear_run_files(out: Path) -> None:
    """Remove what a run writes (for a restart from the start); other files stay."""
    for name in (CHECKSUMS, CHECKPOINT, CHECKPOINT_PREV, TIMESERIES):
        _remove(out / name)
    for p in snapshot_paths(out):
        _remove(p)


def _rank(engine) -> int:
    return int(getattr(engine, "rank", 0) or 0)


class _SigtermAsInterrupt:
    """While active (main thread only), SIGTERM raises :class:`RunTerminated`."""

    def __enter__(self):
        self.old = None
        if threading.current_thread() is threading.main_thread():
            def handler(signum, frame):
                raise RunTerminated("SIGTERM")
            self.old = signal.signal(signal.SIGTERM, handler)
        return self

    def __exit__(self, *exc):
        if self.old is not None:
            signal.signal(signal.SIGTERM, self.old)
        return False


def run(spec: RunSpec, out: str | Path, *, resume: bool = False,
        progress: Callable[[dict], None] | None = None,
        stop_after_checkpoints: int | None = None) -> Path:
    """Run (or resume) a DEM simulation into the directory ``out``.

    Args:
        spec: What to run.
        out: Run directory (created; must be new or empty unless ``resume``; a
            directory holding only orphan temporaries counts as empty).
        resume: Continue the run in ``out`` from its last valid checkpoint (module
            docstring: fallback to the previous checkpoint, snapshot checks, a run
            interrupted before its first checkpoint restarts from the start); the
            parameters must be the same as the run's, except a larger ``strain``, which
            extends the run (also a completed one; recorded in ``metadata["extensions"]``).
        progress: Called after every sample with a dict (``strain``, ``target``,
            ``steps``, ``time`` [s], ``steps_per_s``, ``grain_steps_per_s``).
        stop_after_checkpoints: Stop (as if interrupted) after writing this many
            checkpoints in this call (for tests of resume).

    Returns:
        The run directory.

    Raises:
        RunError: the directory holds another run, another schema, other parameters,
            nothing to resume, or a run whose checkpoints or earlier snapshots are damaged.
        RunTerminated: SIGTERM (a KeyboardInterrupt, like SIGINT); the run is marked
            ``"interrupted"`` with its last checkpoint intact.
    """
    if not isinstance(spec, RunSpec):
        raise TypeError(f"spec must be a RunSpec, got {type(spec).__name__}")
    out = Path(out)
    with _SigtermAsInterrupt():
        return _run(spec, out, resume, progress, stop_after_checkpoints)


def _run(spec, out, resume, progress, stop_after_checkpoints) -> Path:
    meta = _prepare(spec, out, resume)
    num = spec.numerics
    flow = spec.flow
    if meta is not None and meta.get("status") == "completed" and \
            not flow.strain > meta["parameters"]["flow"].get("strain", flow.strain):
        return out
    sel = _select_checkpoint(out) if meta is not None else None
    if sel is not None and sel.state is None:
        meta = None                          # interrupted before its first checkpoint
    for w in (sel.warnings if sel is not None else []):
        warnings.warn(w, RunWarning, stacklevel=3)
    if meta is None:
        system = build_system(spec)
        engine = create_engine(spec.engine, system, num, spec.engine_options)
        write = _rank(engine) == 0
        book = _Book()
        if write:
            out.mkdir(parents=True, exist_ok=True)
            remove_orphan_temporaries(out)
            _clear_run_files(out)
        meta = _metadata(spec, system, engine.versions(), "running", {},
                         dt=getattr(engine, "time_step", None))
        if write:
            atomic_write_json(out / METADATA, meta)
            (out / SNAPDIR).mkdir(exist_ok=True)
        rstate = {"strain": 0.0, "n_snap": 0, "next_snap": 0.0, "n_ckpt": 0,
                  "next_ckpt": num.checkpoint_strain}
        rows: dict[str, list] = {}
        engine = _checkpoint(out, engine, rstate, rows, spec, book, write)
    else:
        state, book = dict(sel.state), sel.book
        rstate = json.loads(str(state.pop("runner")))
        rows = {k[3:]: list(state.pop(k)) for k in list(state) if k.startswith("ts_")}
        engine = restore_engine(spec.engine, state, num, spec.engine_options)
        system = engine.system
        write = _rank(engine) == 0
        if write:
            remove_orphan_temporaries(out)
            for p in sel.stale:
                _remove(p)
        if flow.strain > meta["parameters"]["flow"].get("strain", flow.strain):
            # extend the run to a larger strain: from its last checkpoint (written at the end),
            # recorded in the metadata; the parameters become the longer run's
            meta.setdefault("extensions", []).append(
                {"from_strain": meta["parameters"]["flow"]["strain"], "to_strain": flow.strain,
                 "at": _dt.datetime.now(_dt.timezone.utc).isoformat(), "git_commit": _git_commit()})
            meta["parameters"]["flow"]["strain"] = flow.strain
        meta["status"] = "running"
        if write:
            atomic_write_json(out / METADATA, meta)
    target = flow.strain
    t_max = flow.max_time_t0 * flow.t0 if isinstance(flow, PoiseuilleSpec) else float("inf")
    tacc = {"space_step": 0.0, "total": 0.0, "steps": 0}
    try:
        engine = _loop(out, spec, engine, system, rstate, rows, meta, progress,
                       stop_after_checkpoints, t_max, tacc, book, write)
    except KeyboardInterrupt:
        meta["status"] = "interrupted"       # the last checkpoint is intact: --resume
        if write:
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
    if write:
        atomic_write_json(out / METADATA, meta)
    return out


def _loop(out, spec, engine, system, rstate, rows, meta, progress, stop_after_checkpoints, t_max,
          tacc, book, write):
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
            if write:
                name = f"snap_{rstate['n_snap']:05d}.npz"
                book.snapshots[name] = atomic_savez(out / SNAPDIR / name, strain=rstate["strain"],
                                                    **snap.to_arrays())
            rstate["n_snap"] += 1
            rstate["next_snap"] += num.snapshot_strain
        done = rstate["strain"] >= target or engine.time >= t_max
        if rstate["strain"] >= rstate["next_ckpt"] or done:
            rstate["next_ckpt"] += num.checkpoint_strain
            rstate["n_ckpt"] += 1
            _add_timing(tacc, engine)
            engine = _checkpoint(out, engine, rstate, rows, spec, book, write)
            n_ckpt_here += 1
            if not done and stop_after_checkpoints is not None and n_ckpt_here >= stop_after_checkpoints:
                meta["status"] = "interrupted"
                if write:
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
