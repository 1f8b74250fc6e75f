"""Collective error handling under MPI, written once.

Rules (every command of the CLI follows them):

1. A check that depends on rank-local data is decided on all ranks: :func:`any_rank`
   (an ``allreduce`` of a flag) before raising, so every rank raises the same error.
2. An exception raised on some ranks only is made collective at the next agreement
   point, :func:`agree`: every rank passes its outcome (None or the exception), and
   every rank learns whether some rank failed. Ranks that did not fail raise
   :class:`RemoteError` with the failing rank's message, so that all ranks leave the
   command together. The exchange runs on a private duplicate of the communicator, so
   it can never be matched with a collective of the solver.
3. A rank that failed while the others are stuck inside a collective of the solver
   (they will never reach :func:`agree`) waits ``timeout`` seconds (environment
   variable ``NONLOCAL_FEM_MPI_TIMEOUT``, default 10 s) for them, then prints its
   message and aborts the communicator (``comm.Abort(2)``): the job ends, it never
   hangs. This is the path ``python -m mpi4py`` takes for an uncaught exception; the
   CLI's own catch goes through :func:`agree`, so it never swallows an exception on one
   rank only.

On one rank every function is a plain pass-through (no communication).
"""

from __future__ import annotations

import os
import sys
import time

from nonlocal_fem.errors import RemoteError

__all__ = ["world", "prepare", "any_rank", "global_min", "global_extrema", "agree",
           "collective", "abort", "exit_agreed", "one_line", "on_rank0"]

_PRIVATE = {}


def world():
    """``MPI.COMM_WORLD`` (mpi4py, imported through :mod:`nonlocal_fem._dolfinx`'s order)."""
    from nonlocal_fem._dolfinx import MPI
    return MPI.COMM_WORLD


def on_rank0(comm=None) -> bool:
    return (comm or world()).rank == 0


def any_rank(flag: bool, comm=None) -> bool:
    """True on every rank when ``flag`` is true on some rank (collective)."""
    comm = comm or world()
    if comm.size == 1:
        return bool(flag)
    from nonlocal_fem._dolfinx import MPI
    return bool(comm.allreduce(bool(flag), op=MPI.LOR))


def global_min(a, comm=None) -> float:
    """The smallest value of the arrays ``a`` of all ranks (+inf where all are empty)."""
    import numpy as np

    from nonlocal_fem._dolfinx import MPI
    return (comm or world()).allreduce(float(np.min(a, initial=np.inf)), op=MPI.MIN)


def global_extrema(*arrays, comm=None) -> list[tuple[float, float]]:
    """``(min, max)`` of each array over all ranks, in one reduction (``(inf, -inf)``
    where all are empty)."""
    import numpy as np

    from nonlocal_fem._dolfinx import MPI
    local = np.array([x for a in arrays for x in (-np.min(a, initial=np.inf),
                                                  np.max(a, initial=-np.inf))], dtype=float)
    out = np.empty_like(local)
    (comm or world()).Allreduce(local, out, op=MPI.MAX)
    return [(-float(out[2 * i]), float(out[2 * i + 1])) for i in range(len(arrays))]


def one_line(exc: BaseException) -> str:
    """The exception's message on one line (whitespace runs collapsed)."""
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _key(comm):
    return comm.py2f() if hasattr(comm, "py2f") else id(comm)


def prepare(comm=None) -> None:
    """Create the private communicator of ``comm`` used by :func:`agree` (collective:
    call it where every rank is known to arrive, e.g. at the start of a command;
    :class:`nonlocal_fem.io.ResultDir` calls it on entering)."""
    comm = comm or world()
    if comm.size > 1 and _key(comm) not in _PRIVATE:
        _PRIVATE[_key(comm)] = comm.Dup()


def _private(comm):
    return _PRIVATE.get(_key(comm))


def _timeout() -> float:
    try:
        return float(os.environ.get("NONLOCAL_FEM_MPI_TIMEOUT", "10"))
    except ValueError:
        return 10.0


def abort(message: str, comm=None, code: int = 2) -> None:
    """Print ``message`` (one line, stderr) and abort every rank of ``comm`` with ``code``."""
    print(message, file=sys.stderr, flush=True)
    sys.stdout.flush()
    (comm or world()).Abort(code)


def agree(exc: BaseException | None = None, comm=None, known: bool = True,
          timeout: float | None = None) -> None:
    """Agreement point: every rank of ``comm`` calls it with its outcome.

    Args:
        exc: None when this rank succeeded, else its exception.
        known: Whether ``exc`` is an expected (user-facing) error; carried to the other
            ranks in :class:`RemoteError`.
        timeout: Seconds a failed rank waits for the others before aborting the job
            (default ``NONLOCAL_FEM_MPI_TIMEOUT`` or 10 s). Ranks that succeeded wait
            without limit: a failed rank either arrives or aborts.

    Returns None when no rank failed. Otherwise raises on every rank: ``exc`` itself on
    a failed rank, :class:`RemoteError` (the lowest failing rank's message) on the others.
    """
    comm = comm or world()
    if comm.size == 1:
        if exc is not None:
            raise exc
        return
    import numpy as np

    from nonlocal_fem._dolfinx import MPI
    pcomm = _private(comm)
    if pcomm is None:
        if exc is not None:   # creating it is collective: the others may never come
            abort(f"nonlocal-fem: error: {one_line(exc)} (rank {comm.rank}; aborting the job)",
                  comm)
        prepare(comm)
        pcomm = _private(comm)
    send = np.array([0 if exc is None else 1], dtype=np.int32)
    recv = np.zeros(1, dtype=np.int32)
    req = pcomm.Iallreduce(send, recv, op=MPI.SUM)
    limit = None if exc is None else time.monotonic() + (timeout if timeout is not None
                                                          else _timeout())
    delay = 1e-4
    while not req.Test():
        if limit is not None and time.monotonic() > limit:
            abort(f"nonlocal-fem: error: {one_line(exc)} (rank {comm.rank}; the other ranks "
                  "did not reach the error check: aborting the job)", comm)
        time.sleep(delay)
        delay = min(2 * delay, 0.02)
    if recv[0] == 0:
        return
    info = None if exc is None else (comm.rank, type(exc).__name__, one_line(exc), known)
    failures = [f for f in pcomm.allgather(info) if f is not None]
    if exc is not None:
        raise exc
    raise RemoteError(*failures[0])


def collective(fn, *args, comm=None, **kwargs):
    """``fn(*args, **kwargs)`` on every rank of ``comm``, its ValueError made collective.

    For pure functions that check rank-local data (a stress law on this rank's points):
    when ``fn`` raises ValueError on some ranks, every rank raises (:func:`agree`: the
    error itself where it happened, :class:`RemoteError` with its message elsewhere).
    """
    prepare(comm)   # every rank arrives here: the agreement's communicator can be made
    try:
        result = fn(*args, **kwargs)
    except ValueError as exc:
        agree(exc, comm)
        raise
    agree(None, comm)
    return result


def exit_agreed(code: int, comm=None) -> None:
    """End the process with ``code`` once every rank has agreed on the outcome.

    Under ``python -m mpi4py`` a non-zero ``SystemExit`` makes the runner call
    ``MPI_Abort`` at exit (and MPI print an abort banner), which is meant for an exception
    on one rank only. An agreed failure needs no abort: every rank flushes, finalizes MPI
    and exits with ``code``. On one rank, or with ``code == 0``, this is ``sys.exit``.
    """
    comm = comm or world()
    if code == 0 or comm.size == 1:
        sys.exit(code)
    sys.stdout.flush()
    sys.stderr.flush()
    from nonlocal_fem._dolfinx import MPI
    try:
        comm.Barrier()
        MPI.Finalize()
    finally:
        os._exit(code)
