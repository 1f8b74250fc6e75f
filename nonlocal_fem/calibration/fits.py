"""Calibration of the model from measured data (DEM profiles), on plain arrays.

The calibration chain (``docs/theory.md``): plane-shear runs give the local law (mu0, b; or the Jop
parameters) and the cluster law ``ell_m = c d I^-alpha``; Poiseuille velocity profiles
give the closure prefactor A (or a constant ell), by least squares of the solver's
velocity against the measured one, with the measured wall shear rates as boundary data.

Every fit returns a :class:`Fit` with the values, their standard errors (from the
covariance of the least-squares problem, scaled by the reduced chi^2 when the data have
no error bars), the reduced chi^2 and the RMS misfit. A fit that cannot be done (too few
points, a non-finite value, no convergence) raises ValueError naming the input.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import curve_fit, least_squares

__all__ = ["Fit", "fit_linear_law", "fit_jop_law", "fit_power_law", "VelocityProfile",
           "fit_closure", "predict_velocity", "cluster_fit_mask", "dense_range", "wall_conditions",
           "SATURATION_FRACTION", "FLOOR_RATIO", "LINEAR_P_VALUE", "WALL_CONDITIONS"]

SATURATION_FRACTION = 0.1
"""A plane-shear point is system-size saturated when its mean largest cluster holds more
than this fraction of the grains (fixed before looking at any data)."""

FLOOR_RATIO = 1.5
"""A point is clear of the shuffled-velocity floor when its cluster size exceeds the floor
by more than this factor (fixed before looking at the v2 data; the issue's example)."""

LINEAR_P_VALUE = 0.01
"""The linear law's dense range: the widest range of the lowest-I points on which the
linear law's chi^2 has a probability of at least this (fixed beforehand)."""

WALL_CONDITIONS = ("measured", "zero_flux", "robin")
"""Wall conditions of eq. 4 in the Poiseuille predictions (:func:`wall_conditions`)."""


@dataclass(frozen=True)
class Fit:
    """Result of a fit.

    Attributes:
        params: Fitted values by name.
        errors: One-sigma standard errors by name.
        cov: Covariance matrix (order of ``params``).
        chi2_red: Reduced chi^2 (with error bars) or the residual variance (without).
        rms: RMS of the residuals, in the data's unit.
        n: Number of data points.
        info: Anything else (range used, per-dataset misfits, ...).
    """

    params: dict
    errors: dict
    cov: np.ndarray
    chi2_red: float
    rms: float
    n: int
    info: dict = field(default_factory=dict)

    def __getitem__(self, name):
        return self.params[name]


def _arrays(name_values: dict, min_points: int, err_name: str | None = None) -> list[np.ndarray]:
    arrays = [np.asarray(v, dtype=float).ravel() for v in name_values.values()]
    names = list(name_values)
    n = len(arrays[0])
    for k, a in zip(names, arrays):
        if a.shape != (n,):
            raise ValueError(f"{k} must have the shape of {names[0]} ({n},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{k} has non-finite values: {a}")
    if n < min_points:
        raise ValueError(f"the fit needs at least {min_points} points, got {n} ({names[0]} = {arrays[0]})")
    if err_name is not None and err_name in name_values and np.any(arrays[names.index(err_name)] <= 0):
        raise ValueError(f"{err_name} must be > 0, got {arrays[names.index(err_name)]}")
    return arrays


def _curve_fit(f, x, y, sigma, p0, names, bounds=(-np.inf, np.inf)) -> Fit:
    try:
        popt, pcov = curve_fit(f, x, y, p0=p0, sigma=sigma, absolute_sigma=sigma is not None,
                               bounds=bounds, maxfev=20000)
    except (RuntimeError, ValueError) as exc:
        raise ValueError(f"the fit of {', '.join(names)} did not converge: {exc}") from exc
    res = y - f(x, *popt)
    dof = max(len(y) - len(popt), 1)
    chi2 = float(np.sum((res / (1.0 if sigma is None else sigma)) ** 2) / dof)
    err = np.sqrt(np.diag(pcov))
    return Fit(dict(zip(names, map(float, popt))), dict(zip(names, map(float, err))), pcov, chi2,
               float(np.sqrt(np.mean(res**2))), len(y))


def fit_linear_law(I, mu, mu_err=None) -> Fit:
    """Fit ``mu = mu0 + b I`` (weighted by ``mu_err`` when given)."""
    names = {"I": I, "mu": mu} | ({} if mu_err is None else {"mu_err": mu_err})
    arr = _arrays(names, 3, "mu_err")
    return _curve_fit(lambda x, mu0, b: mu0 + b * x, arr[0], arr[1], None if mu_err is None else arr[2],
                      [arr[1].min(), 1.0], ["mu0", "b"])


def fit_jop_law(I, mu, mu_err=None) -> Fit:
    """Fit ``mu = mu_s + (mu_2 - mu_s)/(1 + I0/I)`` (needs at least 4 points)."""
    names = {"I": I, "mu": mu} | ({} if mu_err is None else {"mu_err": mu_err})
    arr = _arrays(names, 4, "mu_err")
    if np.any(arr[0] <= 0):
        raise ValueError(f"I must be > 0 for the Jop law, got {arr[0]}")
    f = lambda x, mu_s, mu_2, I0: mu_s + (mu_2 - mu_s) * x / (x + I0)  # noqa: E731
    return _curve_fit(f, arr[0], arr[1], None if mu_err is None else arr[2],
                      [arr[1].min(), arr[1].max() + 0.2, 0.3], ["mu_s", "mu_2", "I0"],
                      bounds=([0.0, 0.0, 1e-6], [2.0, 5.0, 100.0]))


def dense_range(I, mu, mu_err=None, p_value: float = LINEAR_P_VALUE, min_points: int = 3):
    """The linear law's fit range: the widest set of the lowest-I points it fits.

    For k = n, n-1, ..., ``min_points``: the linear law fitted (weighted) on the k points of
    lowest I; the first k whose chi^2 has a probability >= ``p_value`` gives the range.
    Without error bars there is no chi^2 test: all points. When no k passes, the
    ``min_points`` lowest (and ``passed`` is False).

    Returns:
        (keep (n,) bool in the input order, passed: bool, p: the chi^2 probability of the
        range's fit, or None without error bars).
    """
    from scipy.stats import chi2 as chi2_dist
    I = np.asarray(I, float)
    order = np.argsort(I)
    keep = np.ones(len(I), bool)
    if mu_err is None:
        return keep, True, None
    mu, err = np.asarray(mu, float), np.asarray(mu_err, float)
    for k in range(len(I), min_points - 1, -1):
        idx = order[:k]
        fit = fit_linear_law(I[idx], mu[idx], err[idx])
        p = float(chi2_dist.sf(fit.chi2_red * (k - 2), k - 2))
        if p >= p_value:
            keep = np.isin(np.arange(len(I)), idx)
            return keep, True, p
    return np.isin(np.arange(len(I)), order[:min_points]), False, p


def fit_power_law(I, ell, ell_err=None, I_range: tuple[float, float] | None = None) -> Fit:
    """Fit ``ell = c I^-alpha`` by weighted least squares in log-log.

    Args:
        I: Inertial numbers (> 0).
        ell: Cluster sizes (any unit, e.g. ell/d; > 0).
        ell_err: One-sigma errors of ell (relative errors ell_err/ell weight the logs).
        I_range: Only points with I_range[0] <= I <= I_range[1] are used (reported in info).
    """
    names = {"I": I, "ell": ell} | ({} if ell_err is None else {"ell_err": ell_err})
    arr = _arrays(names, 2, "ell_err")
    if np.any(arr[0] <= 0) or np.any(arr[1] <= 0):
        raise ValueError(f"I and ell must be > 0 for a power law, got I = {arr[0]}, ell = {arr[1]}")
    keep = np.ones(len(arr[0]), bool)
    if I_range is not None:
        keep = (arr[0] >= I_range[0]) & (arr[0] <= I_range[1])
    if keep.sum() < 3:
        raise ValueError(f"the power-law fit needs at least 3 points in I_range {I_range}, got "
                         f"{int(keep.sum())} of I = {arr[0]}")
    x, y = np.log(arr[0][keep]), np.log(arr[1][keep])
    sig = None if ell_err is None else (arr[2] / arr[1])[keep]
    fit = _curve_fit(lambda u, lnc, alpha: lnc - alpha * u, x, y, sig, [0.0, 0.5], ["ln_c", "alpha"])
    c = float(np.exp(fit.params["ln_c"]))
    params = {"c": c, "alpha": fit.params["alpha"]}
    errors = {"c": c * fit.errors["ln_c"], "alpha": fit.errors["alpha"]}
    return Fit(params, errors, fit.cov, fit.chi2_red, fit.rms, fit.n,
               {"I_range": [float(arr[0][keep].min()), float(arr[0][keep].max())],
                "rms_unit": "log(ell)"})


@dataclass(frozen=True)
class VelocityProfile:
    """A measured 1D velocity profile of a flow with known stress (e.g. a Poiseuille run).

    Attributes:
        y: (n,) positions [m], between the walls.
        v: (n,) velocity [m/s].
        v_err: (n,) one-sigma errors [m/s] (None: unweighted).
        flow: The stress field (``nonlocal_fem.model.flows``), e.g. Poiseuille(H, P, g, rho, phi, y0).
        wall_rates: Measured shear rates [1/s] at the lower and upper walls (the boundary data).
        wall_velocity: Measured velocity at the lower wall [m/s] (slip).
        ell_m: Optional (n,) measured cluster size [m] at y (for the profile closure).
        label: A name for reports.
    """

    y: np.ndarray
    v: np.ndarray
    flow: object
    wall_rates: tuple[float, float]
    v_err: np.ndarray | None = None
    wall_velocity: float = 0.0
    ell_m: np.ndarray | None = None
    label: str = ""

    def __post_init__(self) -> None:
        arrs = {"y": self.y, "v": self.v}
        if self.v_err is not None:
            arrs["v_err"] = self.v_err
        if self.ell_m is not None:
            arrs["ell_m"] = self.ell_m
        _arrays(arrs, 3, "v_err")
        if np.any(np.diff(np.asarray(self.y, float)) <= 0):
            raise ValueError(f"VelocityProfile {self.label!r}: y must be strictly increasing")
        if len(self.wall_rates) != 2 or min(self.wall_rates) < 0:
            raise ValueError(f"VelocityProfile {self.label!r}: wall_rates must be two rates >= 0, "
                             f"got {self.wall_rates!r}")


def _walls(profile: VelocityProfile) -> tuple[float, float]:
    flow = profile.flow
    y0 = getattr(flow, "y0", float(np.min(profile.y)))
    H = getattr(flow, "H", float(np.max(profile.y) - y0))
    return y0, H


def points(y) -> np.ndarray:
    """(3, n) coordinates of positions y along the first axis (the 1D solver's)."""
    x = np.zeros((3, len(y)))
    x[0] = y
    return x


def local_rates(profile: VelocityProfile, model, y) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """At positions y of a profile's flow: the points (:func:`points`), the local law's
    shear rate gdot_b [1/s] and the inertial time t0 [s]."""
    from nonlocal_fem.model.rheology import local_shear_rate
    x = points(y)
    mu, P = (np.broadcast_to(np.asarray(a, float), (len(y),)) for a in profile.flow.stress(x, 1))
    gb = np.asarray(local_shear_rate(model.law, model.grain, mu, P), float)
    return x, gb, np.asarray(model.grain.inertial_time(P), float)


def wall_conditions(profile: VelocityProfile, model, walls: str = "measured") -> tuple:
    """The boundary conditions of eq. 4 at the two walls of a profile.

    * ``"measured"``: the measured wall shear rates (Dirichlet);
    * ``"zero_flux"``: ``n . grad(gdot) = 0`` (nothing imposed: no boundary condition);
    * ``"robin"``: the transparent wall, ``n . grad(gdot) = k (gdot_b - gdot)`` with
      ``gdot_b`` the local law's rate at the wall stress and ``k = 1/(sqrt(c) ell)``, ell
      the closure's size at ``gdot_b``: the condition eq. 4's decaying solution
      ``gdot - gdot_b ~ exp(-k s)`` satisfies when the medium continues beyond the wall at
      the wall's stress (no parameter is fitted; ``k = 0`` where ``gdot_b = 0``).

    Raises:
        ValueError: ``walls`` not one of :data:`WALL_CONDITIONS`.
    """
    from nonlocal_fem.fem.forms import Robin, ShearRate
    if walls not in WALL_CONDITIONS:
        raise ValueError(f"walls must be one of {WALL_CONDITIONS}, got {walls!r}")
    if walls == "measured":
        return (ShearRate("bottom", profile.wall_rates[0]), ShearRate("top", profile.wall_rates[1]))
    if walls == "zero_flux":
        return ()
    y0, H = _walls(profile)
    pts, gb, t0 = local_rates(profile, model, np.array([y0, y0 + H]))
    inv = np.asarray(model.closure.inv_ell2(gb, t0, model.grain, pts[0]), float)
    k = np.sqrt(np.maximum(inv, 0.0) / model.c)
    return tuple(Robin(w, float(k[i]), float(max(gb[i], 0.0))) for i, w in enumerate(("bottom", "top")))


MAX_CELLS = 20000
"""Cap of the 1D meshes of :func:`predict_velocity` (a closure near its lower bound)."""


def _cells(profile: VelocityProfile, model, cells_per_d: float) -> int:
    """Cells of the 1D mesh: ``cells_per_d`` per grain and 4 per smallest cluster size the
    closure gives at the local law's rates (an upper bound of the actual rates near the
    walls), at least 200, at most :data:`MAX_CELLS`."""
    y0, H = _walls(profile)
    x, gb, t0 = local_rates(profile, model, np.linspace(y0, y0 + H, 101))
    with np.errstate(all="ignore"):
        ell = np.asarray(model.ell(gb, t0, x), float)
    ell_min = np.nanmin(np.where(ell > 0, ell, np.nan)) if np.any(ell > 0) else np.inf
    n = max(200, cells_per_d * H / model.grain.d, 4 * H / ell_min if np.isfinite(ell_min) else 0)
    return int(min(np.ceil(n), MAX_CELLS))


def predict_velocity(profile: VelocityProfile, model, cells_per_d: float = 4.0,
                     return_profile: bool = False, walls: str = "measured"):
    """The solver's velocity at the measured positions, with the wall condition
    ``walls`` (:func:`wall_conditions`; default the measured wall rates as Dirichlet data)
    and the measured wall velocity at the lower wall."""
    from nonlocal_fem.fem.mesh import interval
    from nonlocal_fem.fem.solve import Problem, solve

    y0, H = _walls(profile)
    n = _cells(profile, model, cells_per_d)
    bcs = wall_conditions(profile, model, walls)
    prof = solve(Problem(interval(H, n, y0=y0), model, profile.flow, bcs, profile.wall_velocity)).profile()
    v = np.interp(profile.y, prof["y"], prof["velocity"])
    return (v, prof) if return_profile else v


def fit_closure(profiles: Sequence[VelocityProfile], model, make_closure: Callable,
                x0: float, name: str = "A", bounds: tuple[float, float] = (1e-3, 1e3),
                walls: str = "measured") -> Fit:
    """Fit one positive closure parameter (A, or a constant ell) to velocity profiles.

    Least squares over all profiles of ``(v_model - v)/v_err`` (or ``v_model - v``),
    in log(parameter). ``make_closure(value, profile)`` builds the closure for one
    profile (so a measured ell_m(y) can enter: ``ProfileLength(y, value * ell_m)``).

    Returns:
        Fit with ``params[name]``, its error, and per-profile RMS misfits in ``info``.
    """
    from dataclasses import replace

    if len(profiles) < 1:
        raise ValueError("fit_closure needs at least one velocity profile")

    def residuals(theta):
        val = float(np.exp(theta[0]))
        out = []
        for p in profiles:
            v = predict_velocity(p, replace(model, closure=make_closure(val, p)), walls=walls)
            out.append((v - p.v) / (1.0 if p.v_err is None else p.v_err))
        return np.concatenate(out)

    lo, hi = np.log(bounds[0]), np.log(bounds[1])
    res = least_squares(residuals, [np.log(x0)], bounds=([lo], [hi]), x_scale=[1.0],
                        diff_step=[1e-3])
    if not res.success:
        raise ValueError(f"the fit of {name} did not converge: {res.message}")
    n = len(res.fun)
    weighted = all(p.v_err is not None for p in profiles)
    dof = max(n - 1, 1)
    chi2 = float(np.sum(res.fun**2) / dof)
    JTJ = float(res.jac[:, 0] @ res.jac[:, 0])
    var_log = (1.0 if weighted else chi2) / JTJ if JTJ > 0 else np.inf
    val = float(np.exp(res.x[0]))
    at_bound = bool(np.isclose(res.x[0], lo) or np.isclose(res.x[0], hi))
    misfit = {p.label or f"profile {i}": predict_velocity(p, replace(model, closure=make_closure(val, p)),
                                                          walls=walls) - p.v
              for i, p in enumerate(profiles)}
    rms = {k: float(np.sqrt(np.mean(d**2))) for k, d in misfit.items()}
    all_d = np.concatenate(list(misfit.values()))
    return Fit({name: val}, {name: val * float(np.sqrt(var_log))}, np.array([[val**2 * var_log]]),
               chi2, float(np.sqrt(np.mean(all_d**2))), n,
               {"rms_by_profile": rms, "at_bound": at_bound, "weighted": weighted, "walls": walls})


def cluster_fit_mask(ell, floor, largest_fraction, saturation: float = SATURATION_FRACTION,
                     floor_ratio: float = FLOOR_RATIO):
    """The fitted range of the cluster law: a data-independent rule.

    A point is kept when both hold:

    * not saturated by the system size: ``largest_fraction <= saturation`` (the share of
      the grains in the largest cluster);
    * clearly above the shuffled-velocity floor: ``ell > floor_ratio * floor`` (a
      missing floor keeps the point).

    The thresholds are constants fixed beforehand (:data:`SATURATION_FRACTION`,
    :data:`FLOOR_RATIO`); they never depend on the exponent they lead to.

    Args:
        ell: (n,) cluster sizes (any one unit).
        floor: (n,) shuffled-velocity floor (same unit).
        largest_fraction: (n,) mean share of the grains in the largest cluster [-].

    Returns:
        (keep (n,) bool, reasons (n,) list of str: "" for kept points).
    """
    a = [np.asarray(x, float).ravel() for x in (ell, floor, largest_fraction)]
    n = len(a[0])
    if any(x.shape != (n,) for x in a):
        raise ValueError(f"cluster_fit_mask: all arrays must have the shape ({n},), got "
                         f"{[x.shape for x in a]}")
    ell, fl, big = a
    sat = big > saturation
    at_floor = np.isfinite(fl) & ~(ell > floor_ratio * fl)
    reasons = []
    for i in range(n):
        r = []
        if sat[i]:
            r.append(f"largest cluster holds {big[i]:.3g} of the grains (> {saturation:g})")
        if at_floor[i]:
            r.append(f"within {floor_ratio:g}x the shuffled floor ({ell[i]:.4g} vs {fl[i]:.4g})")
        reasons.append("; ".join(r))
    return ~(sat | at_floor), reasons
