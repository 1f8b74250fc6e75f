"""The errors of the package: one hierarchy under :class:`NonlocalError`.

Each keeps the built-in base it had, so ``except ValueError`` still catches a bad case
file and ``except RuntimeError`` a Newton failure.
"""

from __future__ import annotations

__all__ = ["NonlocalError", "CaseError", "ConvergenceError", "OutputError", "RemoteError"]


class NonlocalError(Exception):
    """Base of the errors raised by ``nonlocal_fem``."""


class CaseError(NonlocalError, ValueError):
    """A case file that cannot be used."""


class ConvergenceError(NonlocalError, RuntimeError):
    """Newton did not converge, or converged to an unphysical field.

    Attributes:
        history: Residual norms of the last attempt.
        reason: PETSc SNES converged reason (<= 0 on failure).
    """

    def __init__(self, message: str, history=(), reason: int = 0):
        super().__init__(message)
        self.history = list(history)
        self.reason = reason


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
