"""Closed-form solutions of eq. 4, ``gdot - gdot_b = c ell^2 gdot''``
(``docs/theory.md``, "Analytic solutions").

Pure functions of NumPy arrays, SI units (y [m], rates [1/s]). With a constant ell
write ``lam = sqrt(c) ell`` (``lam^2 = ell^2/24`` for the paper's window). Wall
conditions are :class:`~nonlocal_fem.reference.bvp.WallCondition` objects (``"rate"``: Dirichlet,
``"flux"``: outward normal derivative). Hyperbolic functions are evaluated as ratios
of decaying exponentials, so thin boundary layers (H/lam in the thousands) do not
overflow.
"""

from __future__ import annotations

import numpy as np

from nonlocal_fem.checks import clip_to_range
from nonlocal_fem.model.rheology import LinearLaw
from nonlocal_fem.reference.bvp import WallCondition, check_grid

__all__ = ["plane_shear", "exponential_creep", "power_law_creep", "poiseuille", "poiseuille_bulk"]


def _lam(ell: float, c: float) -> float:
    for name, v in (("ell", ell), ("c", c)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    return float(np.sqrt(c) * ell)


def _ch(x, m):
    """cosh(x)/cosh(m), stable for |x| <= m large."""
    x = np.abs(x)
    return np.exp(x - m) * (1 + np.exp(-2 * x)) / (1 + np.exp(-2 * m))


def _sh(x, m):
    """sinh(x)/cosh(m), stable for |x| <= m large."""
    ax = np.abs(x)
    return np.sign(x) * np.exp(ax - m) * (1 - np.exp(-2 * ax)) / (1 + np.exp(-2 * m))


def _coords(y, H):
    if not (np.isfinite(H) and H > 0):
        raise ValueError(f"H must be a finite number > 0, got {H!r}")
    # coordinates of mesh nodes carry round-off of the size H: clipped into [0, H]
    return clip_to_range(y, "y", lower=0.0, upper=H, unit=" m",
                         range_name=f"the layer [0, H] = [0, {H:.6g}] m")


def plane_shear(y, H: float, gdot_b: float, ell: float, left: WallCondition, right: WallCondition,
                c: float = 1.0 / 24.0) -> np.ndarray:
    """Plane shear with uniform ``gdot_b`` and constant ell, walls at y = 0 and y = H.

    ``gdot = gdot_b + alpha exp(-y/lam) + beta exp(-(H - y)/lam)``, alpha and beta from
    the two wall conditions (any mix of rate and flux). Two rates gdot_0, gdot_H give
    the cosh/sinh form ``gdot_b + (m - gdot_b) cosh(u)/cosh(h) + dlt sinh(u)/sinh(h)``
    with ``u = (y - H/2)/lam``, ``h = H/(2 lam)``, ``m, dlt = (gdot_H +- gdot_0)/2``;
    zero flux at both walls gives ``gdot = gdot_b``.

    Args:
        y: Positions [m] in [0, H], any shape.
        H: Wall separation [m].
        gdot_b: Bulk shear rate [1/s], >= 0.
        ell: Cluster size [m]. c: Window factor.
        left, right: Wall conditions at y = 0 and y = H.

    Returns:
        Shear rate [1/s], shape of y.
    """
    y, lam = _coords(y, H), _lam(ell, c)
    if not (np.isfinite(gdot_b) and gdot_b >= 0):
        raise ValueError(f"gdot_b must be >= 0, got {gdot_b!r}")
    E = np.exp(-H / lam)
    # rows: value or outward derivative (times lam) of exp(-y/lam), exp(-(H-y)/lam) at each wall
    rows = {("rate", 0): [1.0, E], ("flux", 0): [1.0, -E], ("rate", 1): [E, 1.0], ("flux", 1): [-E, 1.0]}
    M, rhs = [], []
    for side, w in enumerate((left, right)):
        M.append(rows[w.kind, side])
        rhs.append(w.value - gdot_b if w.kind == "rate" else lam * w.value)
    alpha, beta = np.linalg.solve(np.array(M), np.array(rhs))
    return gdot_b + alpha * np.exp(-y / lam) + beta * np.exp(-(H - y) / lam)


def exponential_creep(y, gdot_w: float, ell: float, c: float = 1.0 / 24.0) -> np.ndarray:
    """Creep below yield (gdot_b = 0), constant ell, wall at y = 0 with rate gdot_w:
    ``gdot = gdot_w exp(-y/lam)`` for y >= 0 [m] (decays into a semi-infinite layer).

    Returns:
        Shear rate [1/s], shape of y.
    """
    y, lam = np.asarray(y, float), _lam(ell, c)
    if not (np.isfinite(gdot_w) and gdot_w >= 0):
        raise ValueError(f"gdot_w must be >= 0, got {gdot_w!r}")
    y = clip_to_range(y, "y (the distance from the wall)", lower=0.0, unit=" m")
    return gdot_w * np.exp(-y / lam)


def power_law_creep(y, gdot_w: float, t0: float, A: float, d: float,
                    c: float = 1.0 / 24.0) -> np.ndarray:
    """Creep (gdot_b = 0) with the closure ``ell = A d/sqrt(I)``, uniform pressure.

    The non-linear equation ``I^2 = c A^2 d^2 I''`` has the exact solution
    ``I(y) = K/(y + y0)^2`` with ``K = 6 c A^2 d^2`` (substitute: ``I'' = 6K/(y+y0)^4``),
    i.e. ``A^2 d^2/(4 (y + y0)^2)`` for c = 1/24, where ``ell = (y + y0)/sqrt(6c)``
    (``= 2 (y + y0)``). ``y0 = sqrt(K/I_w)`` fixes the wall rate ``gdot(0) = gdot_w``.

    Args:
        y: Distance from the wall [m], >= 0, any shape.
        gdot_w: Wall shear rate [1/s], > 0.
        t0: Inertial time [s]. A: Closure prefactor [-]. d: Grain diameter [m].
        c: Window factor.

    Returns:
        Shear rate [1/s], shape of y.
    """
    for name, v in (("gdot_w", gdot_w), ("t0", t0), ("A", A), ("d", d), ("c", c)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    y = np.asarray(y, float)
    y = clip_to_range(y, "y (the distance from the wall)", lower=0.0, unit=" m")
    K = 6 * c * (A * d) ** 2
    y0 = np.sqrt(K / (gdot_w * t0))
    return K / (y + y0) ** 2 / t0


def poiseuille(y, H: float, k: float, y_c: float, ell: float, wall: WallCondition,
               c: float = 1.0 / 24.0) -> np.ndarray:
    """Poiseuille flow, linear stress, constant ell, the same condition at both walls.

    Walls at y = 0 and H; centred ``y' = y - H/2``; ``gdot_b = k (|y'| - y_c)_+``.
    Plug (``|y'| < y_c``): ``C cosh(y'/lam)``; sheared zone (``s = |y'| - y_c`` in
    ``[0, L]``, ``L = H/2 - y_c``): ``k s + D1 cosh(s/lam) + D2 sinh(s/lam)``. Continuity
    of gdot and gdot' at y_c gives ``D1 = C cosh(a)``, ``D2 = C sinh(a) - k lam``
    (``a = y_c/lam``), so the sheared zone is ``k s + C cosh(|y'|/lam) - k lam sinh(s/lam)``.
    With ``b = L/lam``, ``m = a + b = H/(2 lam)``:

    - rate g_w: ``C = (g_w - k L + k lam sinh b)/cosh m``;
    - outward flux q: ``C = lam (q + k (cosh b - 1))/sinh m``; with q = 0,
      ``Int gdot dy = Int gdot_b dy`` (integrate eq. 4 across the layer).

    The products are rewritten (``sinh b cosh(a+s/lam) - sinh(s/lam) cosh m =
    cosh a sinh(b - s/lam)``, ...) so that no large terms cancel.

    Args:
        y: Positions [m] in [0, H], any shape.
        H: Wall separation [m]. k: Slope of gdot_b [1/(s m)], >= 0.
        y_c: Half-width of the plug [m], >= 0 (``y_c >= H/2``: no sheared zone).
        ell: Cluster size [m]. wall: Condition at both walls. c: Window factor.

    Returns:
        Shear rate [1/s], shape of y.
    """
    y, lam = _coords(y, H), _lam(ell, c)
    if not (np.isfinite(k) and k >= 0):
        raise ValueError(f"k must be >= 0, got {k!r}")
    if not (np.isfinite(y_c) and y_c >= 0):
        raise ValueError(f"y_c must be >= 0, got {y_c!r}")
    yc = min(y_c, H / 2)
    L, m = H / 2 - yc, H / (2 * lam)
    a, b = yc / lam, (H / 2 - yc) / lam
    x = np.abs(y - H / 2) / lam
    sg = np.maximum(x - a, 0.0)                    # s/lam in the sheared zone, 0 in the plug
    plug = x <= a
    with np.errstate(over="ignore"):               # np.where evaluates both branches
        return _poiseuille(x, sg, plug, a, b, m, lam, k, L, wall)


def _poiseuille(x, sg, plug, a, b, m, lam, k, L, wall):
    """The two branches of :func:`poiseuille` in scaled variables (x = |y'|/lam)."""
    if wall.kind == "rate":
        out = (wall.value - k * L) * _ch(x, m) + k * lam * sg
        out += np.where(plug, k * lam * 0.5 * (_sh(b + x, m) + _sh(b - x, m)),
                        k * lam * 0.5 * (_sh(b - sg + a, m) + _sh(b - sg - a, m)))
        return out
    th = np.tanh(m)                                # 1/sinh m = 1/(cosh m tanh m)
    out = lam * wall.value * _ch(x, m) / th
    cc = 0.5 * (_ch(a + b - sg, m) + _ch(a - b + sg, m))     # cosh a cosh(b - s)/cosh m
    out += np.where(plug, k * lam * (0.5 * (_ch(b + x, m) + _ch(b - x, m)) - _ch(x, m)) / th,
                    k * lam * sg + k * lam * (cc - _ch(x, m)) / th)
    return out


def poiseuille_bulk(flow, law, grain) -> tuple[float, float]:
    """Slope k [1/(s m)] and plug half-width y_c [m] of gdot_b for a Poiseuille flow
    with the linear law: ``mu = (rho phi g/P) |y'|``, ``gdot_b = (mu - mu0)_+/(b t0)``.

    Args:
        flow: :class:`~nonlocal_fem.model.flows.Poiseuille`. law: :class:`~nonlocal_fem.model.rheology.LinearLaw`.
        grain: :class:`~nonlocal_fem.model.rheology.Grain`.
    """
    if not isinstance(law, LinearLaw):
        raise TypeError(f"poiseuille_bulk needs the linear law (mu0, b), got {type(law).__name__}")
    G = flow.rho * flow.phi * flow.g / flow.P                      # d mu / dy' [1/m]
    return G / (law.b * float(grain.inertial_time(flow.P))), law.mu0 / G
