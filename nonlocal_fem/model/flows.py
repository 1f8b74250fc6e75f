"""Stress fields of the canonical flows (statically determinate: known before solving).

A flow gives the stress ratio ``mu`` and the pressure ``P`` [Pa] at points ``x`` of
shape (3, n) on a mesh of geometric dimension ``gdim``. The 1D flows depend on the
transverse coordinate y: ``x[0]`` on an interval, ``x[1]`` on a 2D mesh (a channel
with no variation along x), so the same flow drives a 1D and a 2D solve.

Each flow also gives ``shear_sign`` (the sign of the shear stress, so of dv/dy),
used to integrate the velocity from the shear rate.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from nonlocal_fem.checks import clip_to_range
from nonlocal_fem.model.rheology import positive

__all__ = ["StressSource", "PlaneShear", "Poiseuille", "Incline", "Annular", "StressField"]


@runtime_checkable
class StressSource(Protocol):
    """What the decoupled solver and the 1D references use of a flow whose stress is known.

    ``radial``: the 1D coordinate is a radius (the axisymmetric Laplacian); ``stress(x,
    gdim)``: (mu, P) [-, Pa] at points x (shape (3, n)); ``shear_sign(x, gdim)``: the
    sign of the velocity gradient there.
    """

    radial: bool

    def stress(self, x, gdim: int) -> tuple: ...

    def shear_sign(self, x, gdim: int): ...


def transverse(x: np.ndarray, gdim: int) -> np.ndarray:
    """The coordinate across the flow: x on an interval, y on a 2D mesh."""
    return x[0] if gdim == 1 else x[1]


@dataclass(frozen=True)
class PlaneShear:
    """Plane shear without gravity: uniform ``mu`` and ``P``.

    Attributes:
        mu: Stress ratio [-], >= 0.
        P: Pressure [Pa], > 0.
    """

    mu: float
    P: float

    radial = False

    def __post_init__(self) -> None:
        if not (np.isfinite(self.mu) and self.mu >= 0):
            raise ValueError(f"PlaneShear.mu must be >= 0, got {self.mu!r}")
        positive("PlaneShear.P", self.P)

    def stress(self, x, gdim):
        n = x.shape[1]
        return np.full(n, float(self.mu)), np.full(n, float(self.P))

    def shear_sign(self, x, gdim):
        return np.ones(x.shape[1])


@dataclass(frozen=True)
class Poiseuille:
    """Grains between walls at y = y0 and y0 + H driven along x by a body force.

    ``mu(y) = (rho phi g / P) |y - y0 - H/2|``: zero on the centre line, largest at
    the walls (the paper's Fig. 3, walls held at pressure P).

    Attributes:
        H: Wall separation [m].
        P: Pressure [Pa].
        g: Body force per unit mass along x [m/s^2], > 0.
        rho: Grain density [kg/m^3].
        phi: Solid fraction [-], in (0, 1].
        y0: Position of the lower wall [m].
    """

    H: float
    P: float
    g: float
    rho: float
    phi: float = 0.8
    y0: float = 0.0

    radial = False

    def __post_init__(self) -> None:
        for k in ("H", "P", "g", "rho"):
            positive(f"Poiseuille.{k}", getattr(self, k))
        if not (0 < self.phi <= 1):
            raise ValueError(f"Poiseuille.phi must lie in (0, 1], got {self.phi!r}")

    @property
    def mu_wall(self) -> float:
        """Stress ratio at the walls."""
        return self.rho * self.phi * self.g * self.H / (2 * self.P)

    def stress(self, x, gdim):
        y = transverse(x, gdim) - self.y0 - self.H / 2
        return self.rho * self.phi * self.g * np.abs(y) / self.P, np.full(x.shape[1], float(self.P))

    def shear_sign(self, x, gdim):
        return np.where(transverse(x, gdim) < self.y0 + self.H / 2, 1.0, -1.0)


@dataclass(frozen=True)
class Incline:
    """Flow down an incline of angle ``angle_deg``, base at y = 0, free surface at y = h.

    ``mu = tan(angle)``, ``P(y) = rho phi g cos(angle) (h - y) + surface_pressure``.
    The pressure vanishes at a true free surface, where t0 diverges; a small
    ``surface_pressure`` > 0 (a light lid) keeps the problem regular.

    Attributes:
        angle_deg: Inclination [degree], in (0, 90).
        h: Layer thickness [m].
        g: Gravity [m/s^2].
        rho: Grain density [kg/m^3].
        phi: Solid fraction [-].
        surface_pressure: Pressure on the free surface [Pa], > 0.
    """

    angle_deg: float
    h: float
    g: float = 9.81
    rho: float = 2500.0
    phi: float = 0.8
    surface_pressure: float = 1.0

    radial = False

    def __post_init__(self) -> None:
        if not (0 < self.angle_deg < 90):
            raise ValueError(f"Incline.angle_deg must lie in (0, 90), got {self.angle_deg!r}")
        for k in ("h", "g", "rho", "surface_pressure"):
            positive(f"Incline.{k}", getattr(self, k))
        if not (0 < self.phi <= 1):
            raise ValueError(f"Incline.phi must lie in (0, 1], got {self.phi!r}")

    def stress(self, x, gdim):
        th = np.radians(self.angle_deg)
        depth = np.clip(self.h - transverse(x, gdim), 0.0, None)
        P = self.rho * self.phi * self.g * np.cos(th) * depth + self.surface_pressure
        return np.full(x.shape[1], np.tan(th)), P

    def shear_sign(self, x, gdim):
        return np.ones(x.shape[1])


@dataclass(frozen=True)
class Annular:
    """Cylindrical Couette flow between r = R_in (rotating) and a fixed outer wall.

    ``mu(r) = mu_in (R_in / r)^2`` at uniform pressure. In 1D the coordinate is r and
    the solver uses the axisymmetric Laplacian ``(1/r) d/dr (r d/dr)`` (``radial``); on
    a 2D mesh of the annulus r = |x| and the plain 2D Laplacian applies.

    Attributes:
        mu_in: Stress ratio at the inner wall.
        R_in: Inner radius [m].
        P: Pressure [Pa].
    """

    mu_in: float
    R_in: float
    P: float

    radial = True
    #: points of a straight-edged mesh of the circle lie slightly inside it: the stress is
    #: defined down to this fraction of R_in
    inner_tolerance = 0.98

    def __post_init__(self) -> None:
        for k in ("mu_in", "R_in", "P"):
            positive(f"Annular.{k}", getattr(self, k))

    @staticmethod
    def radius(x, gdim):
        return x[0] if gdim == 1 else np.hypot(x[0], x[1])

    def stress(self, x, gdim):
        r = self.radius(x, gdim)
        if np.any(r < self.R_in * self.inner_tolerance):
            raise ValueError(f"Annular flow: the domain reaches r = {r.min():.4g} m inside "
                             f"R_in = {self.R_in} m")
        return self.mu_in * (self.R_in / r) ** 2, np.full(x.shape[1], float(self.P))

    def shear_sign(self, x, gdim):
        return -np.ones(x.shape[1])


@dataclass(frozen=True)
class StressField:
    """Any stress field: ``mu`` and ``P`` as callables ``f(x) -> (n,)`` of points
    x (3, n) [m], or numbers, or DOLFINx Functions (interpolated onto the solver's
    space).

    Attributes:
        mu: Stress ratio field [-].
        P: Pressure field [Pa].
        radial: Use the axisymmetric operator (1D only).
    """

    mu: Callable | float | object
    P: Callable | float | object
    radial: bool = False

    def stress(self, x, gdim):
        """mu and P at the points x; mu checked >= 0 with its round-off clipped
        (:func:`nonlocal_fem.checks.clip_to_range`)."""
        mu, P = self.evaluate(x)
        return clip_to_range(mu, "StressField.mu (the stress ratio)", lower=0.0), P

    def evaluate(self, x):
        """mu and P at the points x as given, unchecked: (n,) arrays each (the solver
        checks them over all ranks)."""
        n = x.shape[1]
        out = []
        for name in ("mu", "P"):
            f = getattr(self, name)
            val = np.broadcast_to(np.asarray(f(x) if callable(f) else f, dtype=float), (n,))
            out.append(np.array(val))
        return tuple(out)

    def shear_sign(self, x, gdim):
        return np.ones(x.shape[1])
