"""Allowed values of a number a user gives (a parameter, a mesh size, a case-file key).

A :class:`Range` is the rule and its message: finite, in ``[lo, hi]`` with each end
open or closed, an integer if ``integer``. The mesh builders check their lengths,
coordinates and cell counts with the ranges of :mod:`nonlocal_fem.fem.mesh`, the case
files every number with these and the physical ranges of :mod:`nonlocal_fem.app.tables`.
User-given numbers are checked exactly; computed fields go through
:func:`nonlocal_fem.checks.clip_to_range`, which tolerates round-off.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Range", "show"]


def show(value: object) -> str:
    """A value as a case file writes it (nan, inf rather than Python's spellings), cut
    to 60 characters."""
    if isinstance(value, float) and not np.isfinite(value):
        return "nan" if np.isnan(value) else ("inf" if value > 0 else "-inf")
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


@dataclass(frozen=True)
class Range:
    """Allowed values of a number: finite, in [lo, hi] (ends open or closed), an
    integer if ``integer``.

    Attributes:
        lo, hi: The bounds.
        unit: The unit, for the message.
        lo_open, hi_open: Whether an end is excluded.
        integer: Whether only integers are allowed.
        noun: What the number is, for the message ("a finite length"); default "a
            number" or "an integer".
        note: Why the bounds are what they are, added to the error message.
    """

    lo: float
    hi: float
    unit: str = ""
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False
    noun: str = ""
    note: str = ""

    def contains(self, v: object) -> bool:
        """Whether ``v`` is a number (not a bool) within the range."""
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            return False
        if self.integer and not isinstance(v, (int, np.integer)):
            return False
        if isinstance(v, (float, np.floating)) and not np.isfinite(v):  # an int is finite
            return False
        above = v > self.lo if self.lo_open else v >= self.lo
        below = v < self.hi if self.hi_open else v <= self.hi
        return bool(above and below)

    def check(self, name: str, value: object, error: type[Exception] = ValueError) -> float | int:
        """``value`` as a float (an int if ``integer``); ``error`` naming ``name``, the
        value and the range otherwise."""
        if not self.contains(value):
            raise error(f"{name} = {show(value)} must be {self}"
                        + (f" ({self.note})" if self.note else ""))
        return int(value) if self.integer else float(value)

    def __str__(self) -> str:
        what = self.noun or ("an integer" if self.integer else "a number")
        lo, hi = "(" if self.lo_open else "[", ")" if self.hi_open else "]"
        return f"{what} in {lo}{self.lo:g}, {self.hi:g}{hi}" + (f" {self.unit}" if self.unit else "")
