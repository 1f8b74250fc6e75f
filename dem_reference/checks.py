"""Value checks of the run parameters and engine options: a ``ValueError`` naming the
value and what is allowed (a base module: it imports nothing of ``dem_reference``)."""

from __future__ import annotations

import math

__all__ = ["positive", "in_range", "integer"]


def positive(name: str, value, unit: str) -> None:
    """ValueError naming ``name`` unless ``value`` is a finite number > 0 (not a bool)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not value > 0:
        raise ValueError(f"{name} must be a finite number > 0 [{unit}], got {value!r}")


def in_range(name: str, value, lo: float, hi: float, unit: str = "-", *,
             lo_open: bool = False, hi_open: bool = False) -> None:
    """ValueError naming ``name`` unless ``value`` is a finite number in the range."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok:
        ok = (value > lo if lo_open else value >= lo) and (value < hi if hi_open else value <= hi)
    if not ok:
        lb, rb = ("(" if lo_open else "["), (")" if hi_open else "]")
        raise ValueError(f"{name} must be in {lb}{lo}, {hi}{rb} [{unit}], got {value!r}")


def integer(name: str, value, lo: int) -> None:
    """ValueError naming ``name`` unless ``value`` is an integer >= ``lo`` (not a bool)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise ValueError(f"{name} must be an integer >= {lo}, got {value!r}")
