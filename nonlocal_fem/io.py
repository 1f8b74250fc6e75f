"""Result files, written atomically (temporary file + ``os.replace``) with their metadata.

A solve directory holds ``summary.json`` (schema version, parameters with units,
diagnostics, package versions), ``profile.csv`` in 1D and ``fields.bp`` (VTX, for
ParaView) in any dimension.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import shutil
import tempfile
from importlib import metadata
from pathlib import Path

import numpy as np

__all__ = ["SCHEMA_VERSION", "atomic_write", "write_json", "write_csv", "read_csv",
           "write_vtx", "versions", "to_jsonable"]

SCHEMA_VERSION = 1

UNITS = {"y": "m", "shear_rate": "1/s", "local_shear_rate": "1/s", "inertial_number": "-",
         "cluster_size": "m", "stress_ratio": "-", "pressure": "Pa", "velocity": "m/s"}


def atomic_write(path, data: str | bytes) -> Path:
    """Write a file so that readers see either the old or the whole new content."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def to_jsonable(obj):
    """Dataclasses, arrays and numpy scalars to plain JSON types."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out = {"type": type(obj).__name__}
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if f.name in ("domain",):
                continue
            out[f.name] = to_jsonable(value)
        return out
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, float) and not np.isfinite(obj):
        return str(obj)
    return obj


def write_json(path, payload: dict) -> Path:
    return atomic_write(path, json.dumps(to_jsonable(payload), indent=2, sort_keys=False) + "\n")


def write_csv(path, columns: dict[str, np.ndarray], comments: dict | None = None) -> Path:
    """CSV with a '# key: value' preamble, a header line of names and a units line."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[k], dtype=float) for k in names])
    lines = [f"# {k}: {v}" for k, v in (comments or {}).items()]
    lines.append("# units: " + ",".join(UNITS.get(k, "-") for k in names))
    lines.append(",".join(names))
    lines += [",".join(f"{v:.12g}" for v in row) for row in data]
    return atomic_write(path, "\n".join(lines) + "\n")


def read_csv(path) -> dict[str, np.ndarray]:
    """Read a CSV written by :func:`write_csv` (or any CSV with a header line)."""
    path = Path(path)
    rows = [ln for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]
    if len(rows) < 2:
        raise ValueError(f"{str(path)!r} has no data rows")
    names = [s.strip() for s in rows[0].split(",")]
    data = np.array([[float(v) for v in r.split(",")] for r in rows[1:]])
    return {k: data[:, i] for i, k in enumerate(names)}


def write_vtx(path, functions: list) -> Path:
    """Write Functions to a VTX (.bp) folder for ParaView, atomically (folder rename)."""
    from nonlocal_fem._dolfinx import dolfinx

    path = Path(path)
    comm = functions[0].function_space.mesh.comm
    tmp = path.with_name(f".{path.name}.tmp")
    if comm.rank == 0:
        shutil.rmtree(tmp, ignore_errors=True)
    comm.Barrier()
    with dolfinx.io.VTXWriter(comm, str(tmp), functions, engine="BP4") as w:
        w.write(0.0)
    comm.Barrier()
    if comm.rank == 0:
        shutil.rmtree(path, ignore_errors=True)
        os.replace(tmp, path)
    comm.Barrier()
    return path


def versions() -> dict[str, str]:
    """Versions of Python and of the packages a result depends on."""
    out = {"python": platform.python_version()}
    for dist in ("nonlocal-fem", "dolfinx-solver-real", "fenics-ufl", "fenics-ffcx", "numpy",
                 "scipy", "pymunk"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    return out
