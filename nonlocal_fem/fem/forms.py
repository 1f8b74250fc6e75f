"""UFL residuals of the non-local relation, as pure functions.

Eq. 4 divided by ``c ell^2`` has no singularity where ell diverges (gdot -> 0):

    (1/(c ell^2)) (gdot - gdot_b) - Laplacian(gdot) = 0,

with the weak form, for a boundary flux ``q = n . grad(gdot)``,

    Int grad(gdot).grad(v) + (1/(c ell^2)) (gdot - gdot_b) v dx - Int q v ds = 0.

In the axisymmetric 1D case (coordinate r) every integral carries the weight r.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from nonlocal_fem._dolfinx import ufl
from nonlocal_fem.model.rheology import parameter

__all__ = ["ShearRate", "Flux", "Robin", "nonlocal_residual"]


@dataclass(frozen=True)
class ShearRate:
    """Dirichlet condition: the shear rate [1/s] on a boundary (name or tag)."""

    where: str | int
    value: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.value) and self.value >= 0):
            raise ValueError(f"Dirichlet shear rate on {self.where!r} must be >= 0 and finite "
                             f"(a shear-rate magnitude), got {self.value!r} 1/s")


@dataclass(frozen=True)
class Flux:
    """Neumann condition ``n . grad(gdot) = value`` [1/(s m)] (zero: no flux)."""

    where: str | int
    value: float = 0.0

    def __post_init__(self) -> None:
        if not math.isfinite(self.value):
            raise ValueError(f"flux on {self.where!r} must be finite, got {self.value!r} 1/(s m)")


@dataclass(frozen=True)
class Robin:
    """Robin condition ``n . grad(gdot) = alpha (value - gdot)``.

    Attributes:
        alpha: Exchange coefficient [1/m], >= 0.
        value: Far shear rate [1/s], >= 0.
    """

    where: str | int
    alpha: float
    value: float = 0.0

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) and v >= 0 for v in (self.alpha, self.value)):
            raise ValueError(f"Robin condition on {self.where!r} needs finite alpha >= 0 and "
                             "value >= 0, "
                             f"got alpha={self.alpha!r}, value={self.value!r}")


def nonlocal_residual(g, v, inv_ell2, gdot_b, c, weight=1.0, boundary_terms=(), dx=ufl.dx):
    """Residual form of the non-local relation (eq. 4 divided by ``c ell^2``), for both
    solvers (the coupled one's (N), :mod:`nonlocal_fem.coupled.forms`).

    Args:
        g: Shear-rate trial function (the unknown) [1/s].
        v: Test function.
        inv_ell2: 1/ell^2 [1/m^2] as a UFL expression (may depend on g).
        gdot_b: Local (bulk) shear rate [1/s].
        c: Window factor (1/24 square window, 1/32 disc).
        weight: Measure weight (r for the axisymmetric operator).
        boundary_terms: Pairs (ds_marked, bc) with bc a Flux or Robin condition.
        dx: The cell measure (a quadrature degree given in its metadata).
    """
    F = (ufl.inner(ufl.grad(g), ufl.grad(v)) + (inv_ell2 / c) * (g - gdot_b) * v) * weight * dx
    for ds, bc in boundary_terms:
        # the data as Constants: one compiled form serves every value
        q = parameter(g, bc.value) if isinstance(bc, Flux) else \
            parameter(g, bc.alpha) * (parameter(g, bc.value) - g)
        F = F - q * v * weight * ds
    return F
