"""Result files and result directories, written all-or-nothing with their metadata.

A solve directory holds ``summary.json`` (schema version, parameters with units,
diagnostics, package versions), ``profile.csv`` in 1D, and in any dimension
``fields.bp`` (VTX, for ParaView) and ``fields.npz`` (the fields at the DOFs, for
Python: :func:`read_fields`, NumPy only), and figures.

A result directory is written through :class:`ResultDir`: every file goes into a
temporary sibling ``.NAME.tmp-PID`` and the whole directory is swapped in at the end, so
a reader (or a kill at any instant) sees either the previous result, intact, or the new
one, complete; stale files of a previous result are never mixed in. A single file
outside a result directory is written by :func:`atomic_write` (temporary file +
``os.replace``). Files get the user's umask (mode ``0666 & ~umask``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import shutil
import signal
import tempfile
from importlib import metadata
from pathlib import Path

import numpy as np

from nonlocal_fem.errors import OutputError

__all__ = ["SCHEMA_VERSION", "ResultDir", "atomic_write", "write_json", "write_csv", "read_csv",
           "write_vtx", "write_fields", "read_fields", "versions", "to_jsonable"]

SCHEMA_VERSION = 1

UNITS = {"y": "m", "shear_rate": "1/s", "local_shear_rate": "1/s", "inertial_number": "-",
         "cluster_size": "m", "stress_ratio": "-", "pressure": "Pa", "velocity": "m/s"}


def _umask() -> int:
    """The process's umask, read without changing it where Linux allows."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write(path, data: str | bytes) -> Path:
    """Write a file so that readers see either the old or the whole new content
    (mode ``0666 & ~umask``, as ``open`` would give)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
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
    """Write Functions to a VTX (.bp) folder for ParaView (collective).

    Written in place: call it inside a :class:`ResultDir` (``res.path / "fields.bp"``),
    which makes the folder appear whole or not at all.
    """
    from nonlocal_fem._dolfinx import dolfinx

    path = Path(path)
    comm = functions[0].function_space.mesh.comm
    with dolfinx.io.VTXWriter(comm, str(path), functions, engine="BP4") as w:
        w.write(0.0)
    return path


def write_fields(path, functions) -> Path:
    """Write scalar Functions at the DOFs of one space as a NumPy ``.npz`` (collective;
    rank 0 writes; read it with :func:`read_fields`).

    The file holds ``x``, the (n, gdim) DOF coordinates [m] in the global DOF order, and
    one (n,) array of values per Function, named after it (``functions`` a dict
    ``{name: Function}`` or a list of named Functions). Every Function is taken on the
    space of the first, interpolated if it lives on another one; the values are exactly
    the solution's DOF values, whatever the number of ranks. ``units`` holds the units
    of the known names (:data:`UNITS`), as a JSON string.
    """
    import io as _io

    from nonlocal_fem._dolfinx import dolfinx

    items = dict(functions) if isinstance(functions, dict) else {f.name: f for f in functions}
    V = next(iter(items.values())).function_space
    comm, gdim = V.mesh.comm, V.mesh.geometry.dim
    n = V.dofmap.index_map.size_local
    values = {}
    for name, f in items.items():
        if f.function_space != V:
            g = dolfinx.fem.Function(V)
            g.interpolate(f)
            f = g
        values[name] = np.array(f.x.array[:n].real)
    mine = (V.dofmap.index_map.local_range[0], V.tabulate_dof_coordinates()[:n, :gdim], values)
    parts = comm.gather(mine, root=0)
    path = Path(path)
    if comm.rank == 0:
        parts.sort(key=lambda p: p[0])
        arrays = {"x": np.vstack([p[1] for p in parts])}
        for name in values:
            arrays[name] = np.concatenate([p[2][name] for p in parts])
        units = {k: UNITS[k] for k in ("y", *values) if k in UNITS}
        units["x"] = "m"
        buf = _io.BytesIO()
        np.savez_compressed(buf, **arrays, units=np.array(json.dumps(units)))
        atomic_write(path, buf.getvalue())
    return path


def read_fields(path) -> dict[str, np.ndarray]:
    """Read a ``fields.npz`` written by :func:`write_fields` (or the result directory of
    a solve that holds one): ``{"x": (n, gdim) DOF coordinates [m], name: (n,) values}``.

    Example::

        from nonlocal_fem.io import read_fields
        f = read_fields("results/pois")            # or "results/pois/fields.npz"
        y, gdot = f["x"][:, 0], f["shear_rate"]    # 1D: y [m]; 2D: x, y = f["x"].T
    """
    path = Path(path)
    if path.is_dir():
        path = path / "fields.npz"
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files if k != "units"}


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


_KILL_HOOK = "NONLOCAL_FEM_TEST_KILL_AT"   # test hook: SIGKILL this process at a named point
_RENAME_MODE = "NONLOCAL_FEM_TEST_RENAME"  # test hook: "plain" forces the two-rename swap


def _hook(point: str) -> None:
    if os.environ.get(_KILL_HOOK) == point:
        os.kill(os.getpid(), signal.SIGKILL)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two directory entries atomically (Linux ``renameat2(RENAME_EXCHANGE)``);
    False when the platform or file system does not support it."""
    if os.environ.get(_RENAME_MODE) == "plain":
        return False
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    import errno
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class ResultDir:
    """A result directory written all-or-nothing (collective under MPI).

    ``with ResultDir(out) as res:`` checks ``out`` and creates the staging directory
    ``res.path`` (``.NAME.tmp-PID`` next to ``out``, PID of rank 0) before any work;
    every file of the result is written into ``res.path``. Leaving the block normally
    swaps the staging directory in whole: ``renameat2(RENAME_EXCHANGE)`` exchanges it
    with the previous result atomically (no instant without a complete result), then
    the previous result is deleted. Where the exchange is not supported the previous
    result is renamed aside (``.NAME.old-PID``) and the new one renamed in; a kill
    between these two renames is the one window without ``out``, and the next
    ``ResultDir`` on the same ``out`` renames the previous result back. Leaving the
    block by an exception deletes the staging directory; the previous result stays.
    Orphans of killed runs (``.NAME.tmp-PID``, ``.NAME.old-PID`` of dead processes)
    are removed when ``out`` is next opened.

    ``out`` must be absent, an empty directory or a previous result (holding
    ``marker``); a file, a non-empty foreign directory or an unwritable parent raise
    :class:`OutputError` on every rank.

    Under MPI rank 0 checks, creates and swaps; all ranks write into ``res.path`` and
    the outcome of the writing and of the swap is agreed on by all ranks
    (:func:`nonlocal_fem.parallel.agree`), so an error on one rank is raised on all.
    """

    def __init__(self, out, marker: str = "summary.json", comm=None):
        self.out = Path(os.path.abspath(Path(out).expanduser()))
        self.marker = marker
        self._comm = comm
        self.path: Path | None = None

    @property
    def comm(self):
        if self._comm is None:
            from nonlocal_fem.parallel import world
            self._comm = world()
        return self._comm

    # -- rank 0 ---------------------------------------------------------------------
    def _siblings(self, kind: str):
        parent, name = self.out.parent, self.out.name
        for p in parent.glob(f".{name}.{kind}-*"):
            pid = p.name.rsplit("-", 1)[-1]
            if pid.isdigit():
                yield p, int(pid)

    def _open(self) -> Path:
        out, parent = self.out, self.out.parent
        if out.exists() and not out.is_dir():
            raise OutputError(f"output directory {out} exists and is not a directory; "
                              "give a new directory or a previous result directory")
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OutputError(f"output directory {out}: cannot create its parent {parent}: "
                              f"{e.strerror or e}") from None
        if not out.exists():  # a kill inside the two-rename swap: restore the previous result
            for old, pid in sorted(self._siblings("old"), key=lambda t: -t[0].stat().st_mtime):
                if not _alive(pid) and (old / self.marker).exists():
                    os.rename(old, out)
                    break
        for kind in ("tmp", "old"):
            for p, pid in self._siblings(kind):
                if not _alive(pid):
                    shutil.rmtree(p, ignore_errors=True)
        if out.is_dir() and any(out.iterdir()) and not (out / self.marker).is_file():
            raise OutputError(f"output directory {out} is not empty and holds no {self.marker} "
                              "(not a previous result, and it would be replaced); give a new "
                              "or empty directory")
        stage = parent / f".{out.name}.tmp-{os.getpid()}"
        shutil.rmtree(stage, ignore_errors=True)
        try:
            os.mkdir(stage)
            probe = stage / ".probe"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as e:
            shutil.rmtree(stage, ignore_errors=True)
            raise OutputError(f"output directory {out}: cannot write in {parent}: "
                              f"{e.strerror or e}") from None
        _hook("open")
        return stage

    def _swap(self) -> None:
        out, stage = self.out, self.path
        _hook("staged")
        if out.exists():
            if _exchange(stage, out):
                _hook("exchanged")
                shutil.rmtree(stage, ignore_errors=True)    # now the previous result
            else:
                aside = out.parent / f".{out.name}.old-{os.getpid()}"
                shutil.rmtree(aside, ignore_errors=True)
                os.rename(out, aside)
                _hook("aside")
                try:
                    os.rename(stage, out)
                except OSError:
                    os.rename(aside, out)
                    raise
                _hook("renamed")
                shutil.rmtree(aside, ignore_errors=True)
        else:
            os.rename(stage, out)
        _fsync_dir(out.parent)

    # -- all ranks ------------------------------------------------------------------
    def __enter__(self) -> "ResultDir":
        from nonlocal_fem.parallel import prepare
        comm = self.comm
        prepare(comm)
        err, stage = None, None
        if comm.rank == 0:
            try:
                stage = str(self._open())
            except OutputError as e:
                err = str(e)
            except OSError as e:         # reported on every rank, not on rank 0 only
                err = f"output directory {self.out}: {e.strerror or e}"
        if comm.size > 1:
            err, stage = comm.bcast((err, stage), root=0)
        if err is not None:
            raise OutputError(err)
        self.path = Path(stage)
        return self

    def __exit__(self, etype, exc, tb) -> bool:
        if exc is None:
            self.commit()
        elif self.comm.rank == 0 and self.path is not None:
            shutil.rmtree(self.path, ignore_errors=True)
        return False

    def commit(self) -> None:
        """Swap the staging directory in (collective; called on leaving the block)."""
        from nonlocal_fem.parallel import agree
        comm = self.comm
        try:
            agree(None, comm)                # every rank has written its part
        except BaseException:
            if comm.rank == 0:
                shutil.rmtree(self.path, ignore_errors=True)
            raise
        err = None
        if comm.rank == 0:
            try:
                self._swap()
            except OSError as e:
                shutil.rmtree(self.path, ignore_errors=True)
                err = OutputError(f"output directory {self.out}: cannot move the new result in: "
                                  f"{e.strerror or e}; the previous result is unchanged")
        agree(err, comm)
