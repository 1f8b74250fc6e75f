"""Range checks on computed fields, tolerant of floating-point round-off.

A field computed by arithmetic (an interpolation between spaces, a quadrature, a
difference of coordinates, a closure) that is mathematically within a closed range
``[lower, upper]`` comes out of floating-point arithmetic within a few ulps of the
field's own magnitude of that range: ``|y - H/2|`` interpolated from P2 onto P1 gives
``-2e-18`` where ``|y - H/2| ~ 1e-2``. Comparing such a field with the bound exactly
makes the outcome depend on the CPU, the compiler and the order of a sum.

The rule, for every computed field with a closed bound: values down to
``lower - tol * scale`` (up to ``upper + tol * scale``) are round-off, clipped onto the
bound; values beyond are refused with an error that names the quantity, the offending
value and the accepted range. ``scale`` is the field's largest finite ``|value|`` (and
the bound's ``|value|``: a field close to a non-zero bound carries the round-off of
numbers of that size), reduced over all ranks when a communicator is given so that
every rank takes the same decision.

``ROUNDOFF_TOL = 1000 eps`` (2.2e-13): an interpolation or a quadrature sum of ``k``
terms errs by about ``k eps`` of the scale, with ``k`` at most a few hundred in the
cells and spaces used here, while a real error of the data (a wrong sign, a point
outside the domain) is a sizeable fraction of the scale; 1000 eps keeps both apart by
many orders of magnitude.

User-given numbers (parameters) keep exact checks, and so do open bounds (``P > 0``,
``mu < mu_2``): there the bound itself is a singularity (``t0 = d sqrt(rho/P)``
diverges at ``P = 0``, the Jop law's ``I`` at ``mu = mu_2``), so no value within
round-off of it can be clipped into a valid one.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["ROUNDOFF_TOL", "clip_to_range"]

ROUNDOFF_TOL = 1000 * np.finfo(float).eps


def clip_to_range(values, name: str, *, lower: float | None = None, upper: float | None = None,
                  scale: float | None = None, tol: float = ROUNDOFF_TOL, unit: str = "",
                  range_name: str | None = None, comm=None,
                  error: Callable[[str], Exception] = ValueError) -> np.ndarray:
    """Check a computed field against a closed range and clip its round-off.

    Args:
        values: The field (any shape); not modified.
        name: The quantity, as the error message names it (e.g. "the stress ratio").
        lower, upper: The closed bounds (None: unbounded on that side). Infinite values
            pass when within them; NaN never does.
        scale: Magnitude the tolerance is relative to; default the largest finite
            ``|value|`` and ``|bound|`` (over all ranks of ``comm``).
        tol: Accepted excess beyond a bound, relative to ``scale`` (default 1000 eps:
            round-off; a solver's tolerance for discretisation-level undershoot).
        unit: Unit appended to numbers in the message (e.g. " Pa", " 1/s").
        range_name: How the message names a two-sided range (default its bounds).
        comm: MPI communicator: min, max and scale are reduced over its ranks, so that
            all ranks raise or none does.
        error: Exception type (or factory of a message) raised on a violation.

    Returns:
        A float array of the shape of ``values``, clipped onto ``[lower, upper]``.

    Raises:
        ``error`` (ValueError by default) for a NaN or a value beyond the bound by more
        than ``tol * scale``.
    """
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"the tolerance of the check of {name} must be a finite number >= 0, "
                         f"got {tol!r}")
    v = np.array(values, dtype=float)
    finite = v[np.isfinite(v)]
    n_nan = int(np.count_nonzero(np.isnan(v)))
    vmin = float(np.min(v, initial=np.inf, where=~np.isnan(v)))
    vmax = float(np.max(v, initial=-np.inf, where=~np.isnan(v)))
    local_scale = float(np.max(np.abs(finite), initial=0.0))
    many = comm is not None and comm.size > 1
    if many:  # one reduction: the largest of (NaN count, -min, max, scale) over the ranks
        from nonlocal_fem._dolfinx import MPI
        out = np.empty(4)
        comm.Allreduce(np.array([n_nan, -vmin, vmax, local_scale]), out, op=MPI.MAX)
        n_nan, vmin, vmax, local_scale = int(out[0]), -out[1], out[2], out[3]
    bounds = [abs(b) for b in (lower, upper) if b is not None]
    if scale is None:
        scale = max([local_scale, *bounds])
    if lower is not None and upper is not None:
        rule = f"lie in {range_name or f'[{lower:.6g}, {upper:.6g}]{unit}'}"
    elif lower is not None:
        rule = f"be >= {lower:.6g}{unit}"
    elif upper is not None:
        rule = f"be <= {upper:.6g}{unit}"
    else:
        rule = "be a number"
    slack = tol * scale
    beyond = (f"; allowed beyond the bound: {tol:.3g} x scale {scale:.4g}{unit} = "
              f"{slack:.3g}{unit} (clipped onto the bound)")
    if n_nan:
        count = f"NaN value(s) ({n_nan} on one rank)" if many else f"{n_nan} NaN value(s)"
        raise error(f"{name} must {rule}, got {count}")
    if lower is not None and vmin < lower - slack:
        raise error(f"{name} must {rule}, got {vmin:.6g}{unit} (the minimum){beyond}")
    if upper is not None and vmax > upper + slack:
        raise error(f"{name} must {rule}, got {vmax:.6g}{unit} (the maximum){beyond}")
    if lower is not None or upper is not None:
        np.clip(v, lower, upper, out=v)
    return v
