"""Local laws mu(I), grain material and cluster-size closures ell.

Everything here is a pure function of its arguments and works on NumPy arrays;
the closures also build UFL expressions (the solver's forms), dispatching on the
type of their argument. SI units throughout.

Notation: ``t0 = d sqrt(rho/P)`` the inertial time [s], ``I = gdot t0`` the
inertial number, ``mu = tau/P`` the stress ratio.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = [
    "LocalLaw",
    "Grain", "LinearLaw", "JopLaw", "ConstantLength", "ProfileLength", "ClusterLength",
    "NonlocalModel", "local_shear_rate",
]


def _is_ufl(x) -> bool:
    return type(x).__module__.startswith("ufl") or hasattr(x, "ufl_shape")


def _maximum(a, b):
    """Elementwise max for NumPy values and UFL expressions alike."""
    if _is_ufl(a) or _is_ufl(b):
        import ufl
        return ufl.max_value(a, b)
    return np.maximum(a, b)


def parameter(like, value: float):
    """``value`` as it enters an expression like ``like``: the float for NumPy, a DOLFINx
    ``Constant`` on ``like``'s mesh for UFL, so that one compiled form serves every value
    (a float would be compiled into the form: a new C compilation per value)."""
    if not _is_ufl(like):
        return value
    import ufl

    from nonlocal_fem._dolfinx import dolfinx
    return dolfinx.fem.Constant(ufl.domain.extract_unique_domain(like), float(value))


def positive(name: str, value: float) -> float:
    """``value`` as a float; ValueError naming ``name`` unless it is a finite number > 0."""
    if not (isinstance(value, (int, float, np.floating)) and np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


@runtime_checkable
class LocalLaw(Protocol):
    """What the solvers use of a local law mu(I) (:class:`LinearLaw`, :class:`JopLaw`)."""

    @property
    def yield_ratio(self) -> float:
        """Stress ratio below which the law predicts no flow."""

    def mu(self, I):
        """Stress ratio at inertial number I >= 0."""

    def excess(self, I):
        """``mu(I) - yield_ratio`` (NumPy or UFL), >= 0."""

    def inertial_number(self, mu):
        """Inverse law ``I_b(mu)``, zero below ``yield_ratio``."""


@dataclass(frozen=True)
class Grain:
    """Grain material.

    Attributes:
        d: Mean grain diameter [m].
        rho: Grain (solid) density [kg/m^3].
    """

    d: float = 1.0e-3
    rho: float = 2500.0

    def __post_init__(self) -> None:
        positive("Grain.d", self.d)
        positive("Grain.rho", self.rho)

    def inertial_time(self, P):
        """Inertial time ``t0 = d sqrt(rho/P)`` [s] for a pressure P [Pa] (array or UFL)."""
        if _is_ufl(P):
            import ufl
            return self.d * ufl.sqrt(self.rho / P)
        P = np.asarray(P, dtype=float)
        if np.any(~(P > 0)):
            raise ValueError(f"pressure must be > 0 everywhere, got min {np.min(P)!r} Pa")
        return self.d * np.sqrt(self.rho / P)


@dataclass(frozen=True)
class LinearLaw:
    """Linear local law ``mu(I) = mu0 + b I`` (the paper's fit: 0.266, 1.54).

    Attributes:
        mu0: Yield stress ratio, in (0, 1).
        b: Slope [-], > 0.
    """

    mu0: float = 0.266
    b: float = 1.54

    def __post_init__(self) -> None:
        if not (0.0 < self.mu0 < 1.0):
            raise ValueError(f"LinearLaw.mu0 must lie in (0, 1), got {self.mu0!r}")
        positive("LinearLaw.b", self.b)

    @property
    def yield_ratio(self) -> float:
        """Stress ratio below which the local law predicts no flow."""
        return self.mu0

    def mu(self, I):
        """Stress ratio at inertial number I >= 0."""
        return self.mu0 + self.excess(I)

    def excess(self, I):
        """``mu(I) - mu0 = b I`` (NumPy or UFL)."""
        return self.b * I

    def inertial_number(self, mu):
        """Inverse law: ``I_b(mu) = max(mu - mu0, 0)/b`` (zero below yield)."""
        return _maximum(mu - self.mu0, 0.0) / self.b


@dataclass(frozen=True)
class JopLaw:
    """Jop-Forterre-Pouliquen law ``mu = mu_s + (mu_2 - mu_s)/(1 + I0/I)``.

    Attributes:
        mu_s: Static stress ratio, in (0, 1).
        mu_2: Limit stress ratio at large I, > mu_s.
        I0: Inertial-number scale [-], > 0.
    """

    mu_s: float = 0.266
    mu_2: float = 0.9
    I0: float = 0.4

    def __post_init__(self) -> None:
        if not (0.0 < self.mu_s < 1.0):
            raise ValueError(f"JopLaw.mu_s must lie in (0, 1), got {self.mu_s!r}")
        if not (np.isfinite(self.mu_2) and self.mu_2 > self.mu_s):
            raise ValueError(f"JopLaw.mu_2 must be > mu_s = {self.mu_s} and finite, "
                             f"got {self.mu_2!r}")
        positive("JopLaw.I0", self.I0)

    @property
    def yield_ratio(self) -> float:
        return self.mu_s

    def excess(self, I):
        """``mu(I) - mu_s = (mu_2 - mu_s) I/(I + I0)`` (NumPy or UFL)."""
        return (self.mu_2 - self.mu_s) * I / (I + self.I0)

    def mu(self, I):
        I = np.asarray(I, dtype=float)
        with np.errstate(divide="ignore"):
            return self.mu_s + self.excess(I)

    def inertial_number(self, mu):
        """Inverse law ``I = I0 (mu - mu_s)/(mu_2 - mu)``, zero below mu_s.

        Raises:
            ValueError: where ``mu >= mu_2`` (no steady flow exists there).
        """
        if _is_ufl(mu):
            import ufl
            excess = ufl.max_value(mu - self.mu_s, 0.0)
            return self.I0 * excess / (self.mu_2 - ufl.min_value(mu, self.mu_2 - 1e-12))
        mu = np.asarray(mu, dtype=float)
        if np.any(mu >= self.mu_2):
            raise ValueError(
                f"stress ratio {np.max(mu):.4g} reaches mu_2 = {self.mu_2}: the Jop law has "
                "no steady flow there (allowed: mu < mu_2)")
        return self.I0 * np.maximum(mu - self.mu_s, 0.0) / (self.mu_2 - mu)


def local_shear_rate(law: LocalLaw, grain: Grain, mu, P):
    """Bulk shear rate ``gdot_b = I_b(mu)/t0(P)`` [1/s] the local law predicts."""
    return law.inertial_number(mu) / grain.inertial_time(P)


# --- closures: each gives 1/ell^2 [1/m^2] from the shear rate and the inertial time ---


@dataclass(frozen=True)
class ConstantLength:
    """A constant cluster size ``ell`` [m]."""

    ell: float

    def __post_init__(self) -> None:
        positive("ConstantLength.ell", self.ell)

    nonlinear = False

    def inv_ell2(self, gdot, t0, grain: Grain, x=None):
        return 1.0 / self.ell**2 + 0.0 * gdot


@dataclass(frozen=True)
class ProfileLength:
    """A measured profile ``ell(s)`` given as data, linearly interpolated.

    Attributes:
        s: (n,) increasing coordinates [m] along ``axis``.
        ell: (n,) cluster sizes [m], > 0.
        axis: Coordinate the profile runs along (0 for x; in 1D, 0 is the only axis;
            in 2D, 1 is y).
    """

    s: np.ndarray
    ell: np.ndarray
    axis: int = 0

    nonlinear = False

    def __post_init__(self) -> None:
        s, ell = np.asarray(self.s, float), np.asarray(self.ell, float)
        if s.ndim != 1 or s.shape != ell.shape or len(s) < 2:
            raise ValueError(f"ProfileLength needs s and ell of equal shape (n >= 2,), "
                             f"got {s.shape} and {ell.shape}")
        if np.any(np.diff(s) <= 0):
            raise ValueError("ProfileLength.s must be strictly increasing")
        if np.any(~(ell > 0)):
            raise ValueError(f"ProfileLength.ell must be > 0, got min {ell.min()!r}")
        object.__setattr__(self, "s", s)
        object.__setattr__(self, "ell", ell)

    def at(self, x: np.ndarray) -> np.ndarray:
        """ell [m] at points x of shape (3, n) or (n,)."""
        coord = x[self.axis] if np.ndim(x) == 2 else x
        return np.interp(coord, self.s, self.ell)

    def inv_ell2(self, gdot, t0, grain: Grain, x=None):
        """1/ell^2 at NumPy coordinates x (the solver interpolates it into a field)."""
        if x is None or _is_ufl(x):
            raise ValueError("ProfileLength.inv_ell2 needs NumPy coordinates x")
        return 1.0 / self.at(x) ** 2 + 0.0 * np.asarray(gdot)


@dataclass(frozen=True)
class ClusterLength:
    """The cluster-size closure ``ell = A d / sqrt(I)``, I from the actual shear rate.

    ``1/ell^2 = I/(A d)^2``, capped below by ``1/ell_max^2`` when ``ell_max`` is set
    (clusters saturate at the system size).

    Attributes:
        A: Prefactor [-], > 0 (the paper: 0.55 with its measured ell_m).
        ell_max: Optional cap on ell [m].
    """

    A: float = 0.55
    ell_max: float | None = None

    nonlinear = True

    def __post_init__(self) -> None:
        positive("ClusterLength.A", self.A)
        if self.ell_max is not None:
            positive("ClusterLength.ell_max", self.ell_max)

    def inv_ell2(self, gdot, t0, grain: Grain, x=None):
        # max(gdot, 0): a negative iterate must not make the coefficient negative.
        val = _maximum(gdot, 0.0) * t0 / parameter(gdot, (self.A * grain.d) ** 2)
        return val if self.ell_max is None else _maximum(val, parameter(gdot, 1.0 / self.ell_max**2))


@dataclass(frozen=True)
class NonlocalModel:
    """The full constitutive model: grain, local law, closure and window factor.

    ``gdot - gdot_b = c ell^2 Laplacian(gdot)``; c = 1/24 for a square window
    (the paper's 1D eq. 4), 1/32 for a disc of diameter ell.
    """

    grain: Grain = field(default_factory=Grain)
    law: LinearLaw | JopLaw = field(default_factory=LinearLaw)
    closure: ConstantLength | ProfileLength | ClusterLength = field(default_factory=ClusterLength)
    c: float = 1.0 / 24.0

    def __post_init__(self) -> None:
        positive("NonlocalModel.c", self.c)

    def ell(self, gdot, t0, x=None):
        """Cluster size [m] (NumPy): infinite where the closure's 1/ell^2 vanishes."""
        inv = np.asarray(self.closure.inv_ell2(gdot, t0, self.grain, x), dtype=float)
        with np.errstate(divide="ignore"):
            return 1.0 / np.sqrt(inv)
