"""The errors of the package: one hierarchy under :class:`NonlocalError`.

Each keeps the built-in base it had, so ``except ValueError`` still catches a bad case
file and ``except RuntimeError`` a Newton failure.
"""

from __future__ import annotations

__all__ = ["NonlocalError", "CaseError", "ConvergenceError", "Interrupted", "OutputError",
           "RemoteError"]


class NonlocalError(Exception):
    """Base of the errors raised by ``nonlocal_fem``."""


class CaseError(NonlocalError, ValueError):
    """A case file that cannot be used."""


class ConvergenceError(NonlocalError, RuntimeError):
    """Newton did not converge, or converged to an unphysical field.

    Attributes:
        history: Residual norms of the last attempt.
        reason: PETSc SNES converged reason (<= 0 on failure), an integer.
        reason_name: Its name (``"DIVERGED_LINE_SEARCH"``, ...).
    """

    def __init__(self, message: str, history=(), reason: int = 0, reason_name: str = ""):
        super().__init__(message)
        self.history = list(history)
        self.reason = reason
        self.reason_name = reason_name


class Interrupted(NonlocalError, KeyboardInterrupt):
    """A solve stopped by Ctrl-C (a KeyboardInterrupt during its work); ``except
    KeyboardInterrupt`` still catches it.

    Attributes:
        state: The last converged solution the solver had, of the type it returns on
            success (a continuation stage or a mesh level that converged; its ``info``
            says which), or None when nothing had converged yet.
        stage: Where the solve stopped (the Newton attempt or mesh level).
    """

    def __init__(self, stage: str, state=None):
        super().__init__(f"interrupted during {stage}" + (
            "" if state is None else "; the last converged state is kept"))
        self.stage, self.state = stage, state


class OutputError(NonlocalError):
    """The output directory cannot be used (named with the reason)."""


class RemoteError(NonlocalError, RuntimeError):
    """Raised on the ranks that did not fail when another rank failed.

    ``rank`` is the first failing rank, ``kind`` its exception's type name and
    ``message`` its one-line message; ``str()`` is the message.
    """

    def __init__(self, rank: int, kind: str, message: str, known: bool):
        super().__init__(message)
        self.rank, self.kind, self.message, self.known = rank, kind, message, known
