"""Independent 1D solvers of eq. 4, ``gdot - gdot_b = c ell^2 gdot''``, with SciPy.

Two methods that share nothing with the FEM code (nor with each other beyond the
problem definition), used to verify it:

- :func:`solve_reference`: ``scipy.integrate.solve_bvp`` (4th-order collocation,
  adaptive mesh) on the first-order system ``(g, g')``,
  ``g'' = (g - gdot_b(y)) inv_ell2(g, y) / c``;
- :func:`solve_fd`: a 2nd-order finite-volume discretisation on the given nodes,
  solved by damped Newton with a sparse (tridiagonal) Jacobian.

Writing the equation with ``1/ell^2`` keeps it regular where the closure
``ell = A d / sqrt(I)`` diverges (``gdot -> 0``, the plug of a Poiseuille flow).
The jammed state ``gdot = 0`` then also solves it with zero-flux walls; both solvers
start from a positive guess and raise if they land on it while the data drive flow.

Wall conditions are :class:`WallCondition` objects: ``WallCondition("rate", v)`` imposes ``gdot = v``
(Dirichlet, the paper's measured wall rates), ``WallCondition("flux", q)`` imposes the outward
normal derivative ``dgdot/dn = q`` [1/(s m)] (``n = -1`` at the left wall, ``+1`` at the
right one; zero flux by default). One of each is the mixed case. The same objects
select the wall rule of the integral form (:mod:`nonlocal_fem.reference.integral`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_bvp
from scipy.sparse import diags_array
from scipy.sparse.linalg import spsolve

from nonlocal_fem.checks import clip_to_range
from nonlocal_fem.model.rheology import local_shear_rate

__all__ = ["WallCondition", "Problem1D", "Profile", "problem_from_model", "solve_reference", "solve_fd",
           "velocity"]


@dataclass(frozen=True)
class WallCondition:
    """A wall condition of the 1D problem.

    Attributes:
        kind: ``"rate"`` (Dirichlet: ``gdot = value`` [1/s], value >= 0) or ``"flux"``
            (Neumann: outward normal derivative ``dgdot/dn = value`` [1/(s m)]).
        value: The prescribed rate or flux.
    """

    kind: str
    value: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in ("rate", "flux"):
            raise ValueError(f"WallCondition.kind must be 'rate' or 'flux', got {self.kind!r}")
        if not np.isfinite(self.value):
            raise ValueError(f"WallCondition.value must be finite, got {self.value!r}")
        if self.kind == "rate" and self.value < 0:
            raise ValueError(f"a wall shear rate must be >= 0, got {self.value!r} 1/s")


@dataclass(frozen=True)
class Problem1D:
    """Eq. 4 (or eq. 3) on the interval ``span = (a, b)`` [m].

    Attributes:
        span: Wall positions (a, b) [m], a < b.
        gdot_b: Bulk shear rate of the local law, ``f(y) -> (n,)`` [1/s] for y (n,) [m].
        inv_ell2: Closure ``f(gdot, y) -> (n,)`` giving ``1/ell^2`` [1/m^2] (>= 0; 0 means
            ell infinite) from the shear rate (n,) [1/s] at y (n,) [m].
        left, right: Wall conditions at a and b.
        c: Window factor (1/24 for the paper's square window).
        shear_sign: ``f(y) -> (n,)`` sign of the shear stress (of dv/dy); +1 if None.
    """

    span: tuple[float, float]
    gdot_b: Callable[[np.ndarray], np.ndarray]
    inv_ell2: Callable[[np.ndarray, np.ndarray], np.ndarray]
    left: WallCondition = field(default_factory=lambda: WallCondition("flux"))
    right: WallCondition = field(default_factory=lambda: WallCondition("flux"))
    c: float = 1.0 / 24.0
    shear_sign: Callable[[np.ndarray], np.ndarray] | None = None

    def __post_init__(self) -> None:
        a, b = (float(v) for v in self.span)
        if not (np.isfinite(a) and np.isfinite(b) and a < b):
            raise ValueError(f"Problem1D.span must be (a, b) with a < b, got {self.span!r}")
        if not (np.isfinite(self.c) and self.c > 0):
            raise ValueError(f"Problem1D.c must be > 0, got {self.c!r}")
        for name in ("left", "right"):
            if not isinstance(getattr(self, name), WallCondition):
                raise TypeError(f"Problem1D.{name} must be a WallCondition, got {getattr(self, name)!r}")
        object.__setattr__(self, "span", (a, b))

    @property
    def H(self) -> float:
        """Width of the layer [m]."""
        return self.span[1] - self.span[0]

    def sign(self, y: np.ndarray) -> np.ndarray:
        return np.ones_like(y) if self.shear_sign is None else np.asarray(self.shear_sign(y), float)


@dataclass(frozen=True)
class Profile:
    """A solved 1D profile.

    Attributes:
        y: (n,) node positions [m].
        gdot: (n,) shear rate [1/s].
        diagnostics: Solver information (method, residuals, iterations, ...).
    """

    y: np.ndarray
    gdot: np.ndarray
    diagnostics: dict = field(default_factory=dict)


def problem_from_model(model, flow, span, left: WallCondition, right: WallCondition) -> Problem1D:
    """The 1D problem of a :class:`~nonlocal_fem.model.rheology.NonlocalModel` in a 1D ``flow``.

    Args:
        model: NonlocalModel (grain, law, closure, c).
        flow: A flow of :mod:`nonlocal_fem.model.flows` (``stress(x, gdim=1)``, ``shear_sign``).
        span: (a, b) wall positions [m].
        left, right: Wall conditions.

    Returns:
        Problem1D whose ``gdot_b`` and ``inv_ell2`` evaluate the model at points y [m].
    """
    if flow.radial:
        raise ValueError(f"{type(flow).__name__} is radial: the 1D planar solvers do not apply")

    def pts(y):
        x = np.zeros((3, np.size(y)))
        x[0] = y
        return x

    def gdot_b(y):
        mu, P = flow.stress(pts(y), 1)
        return local_shear_rate(model.law, model.grain, mu, P)

    def inv_ell2(g, y):
        x = pts(y)
        t0 = model.grain.inertial_time(flow.stress(x, 1)[1])
        return np.broadcast_to(model.closure.inv_ell2(g, t0, model.grain, x), np.shape(y))

    return Problem1D(span, gdot_b, inv_ell2, left, right, model.c,
                     lambda y: flow.shear_sign(pts(y), 1))


# --- helpers shared with nonlocal_fem.reference.integral ---


def check_grid(y, span=None, min_nodes: int = 3) -> np.ndarray:
    """Validate a 1D grid: (n,) finite, strictly increasing, optionally spanning ``span``."""
    y = np.asarray(y, dtype=float)
    if y.ndim != 1 or y.size < min_nodes:
        raise ValueError(f"the grid y must have shape (n,) with n >= {min_nodes}, got {y.shape}")
    if not np.all(np.isfinite(y)):
        raise ValueError("the grid y must be finite")
    if np.any(np.diff(y) <= 0):
        i = int(np.argmin(np.diff(y)))
        raise ValueError(f"the grid y must be strictly increasing, got y[{i}] = {y[i]!r} "
                         f">= y[{i + 1}] = {y[i + 1]!r}")
    if span is not None and not np.allclose([y[0], y[-1]], span, rtol=0, atol=1e-12 * (span[1] - span[0])):
        raise ValueError(f"the grid must run from wall to wall {span}, got [{y[0]!r}, {y[-1]!r}]")
    return y


def rate_scale(problem: Problem1D, y: np.ndarray) -> float:
    """A positive rate scale [1/s]: the largest of gdot_b, wall rates, |flux| * H."""
    walls = [w.value if w.kind == "rate" else abs(w.value) * problem.H
             for w in (problem.left, problem.right)]
    return float(max(np.max(np.abs(problem.gdot_b(y))), *walls))


def initial_guess(problem: Problem1D, y: np.ndarray) -> np.ndarray:
    """A positive guess [1/s]: max(gdot_b, wall rates interpolated, 5 % of the scale)."""
    gb = np.asarray(problem.gdot_b(y), float)
    rates = [w.value for w in (problem.left, problem.right) if w.kind == "rate"]
    if len(rates) == 2:
        walls = np.interp(y, problem.span, rates)
    else:
        walls = np.full_like(y, rates[0] if rates else 0.0)
    return np.maximum(np.maximum(gb, walls), 0.05 * rate_scale(problem, y))


def start(problem: Problem1D, y, guess, method: str):
    """What the 1D solvers share before iterating: the checked grid, the rate scale, the
    initial guess (default :func:`initial_guess`) and, when nothing drives flow (scale 0),
    the zero Profile to return.

    Returns:
        (y (n,) [m], scale [1/s], guess (n,) [1/s], Profile or None)
    """
    y = check_grid(y, problem.span)
    S = rate_scale(problem, y)
    g = initial_guess(problem, y) if guess is None else np.array(guess, float)
    if g.shape != y.shape:
        raise ValueError(f"guess must have the shape of y {y.shape}, got {g.shape}")
    zero = Profile(y, np.zeros_like(y), {"method": method, "note": "no drive"}) if S == 0 else None
    return y, S, g, zero


def dinv_ell2(problem: Problem1D, g: np.ndarray, y: np.ndarray, scale: float) -> np.ndarray:
    """Pointwise derivative d(1/ell^2)/d(gdot) [s/m^2] by central differences."""
    dg = 1e-6 * (np.abs(g) + scale)
    return (problem.inv_ell2(g + dg, y) - problem.inv_ell2(g - dg, y)) / (2 * dg)


def check_branch(problem: Problem1D, g: np.ndarray, scale: float, method: str) -> np.ndarray:
    """Raise if a solution is negative (below ``-1e-6 scale``: the solvers' accuracy) or
    the jammed root ``gdot = 0`` while data drive flow; return g with its undershoot
    within that tolerance clipped to 0 [1/s]."""
    if scale > 0 and np.max(g) < 1e-8 * scale:
        raise RuntimeError(f"{method} returned the jammed root gdot = 0 (max {np.max(g):.3g} 1/s) "
                           f"although the data drive flow (rate scale {scale:.3g} 1/s); "
                           "give a positive guess")
    return clip_to_range(g, f"the shear rate {method} returned", lower=0.0, scale=scale,
                         tol=1e-6, unit=" 1/s", error=RuntimeError)


def velocity(y, gdot, sign=1.0, v0: float = 0.0) -> np.ndarray:
    """``v(y) = v0 + Int_{y[0]}^{y} sign * gdot dy'`` [m/s] by the trapezoid rule.

    Args:
        y: (n,) nodes [m]. gdot: (n,) shear rate [1/s].
        sign: Sign of dv/dy per element: a number, an (n-1,) array, or a callable
            ``f(y) -> (m,)`` evaluated at the element mid-points (exact for a sign change
            at a node, such as the centre line of a Poiseuille flow).
        v0: Velocity at y[0] [m/s].

    Returns:
        (n,) velocity [m/s].
    """
    y, g = np.asarray(y, float), np.asarray(gdot, float)
    if g.shape != y.shape:
        raise ValueError(f"gdot must have the shape of y {y.shape}, got {g.shape}")
    sgn = sign(0.5 * (y[1:] + y[:-1])) if callable(sign) else np.broadcast_to(sign, y[1:].shape)
    return v0 + np.concatenate([[0.0], np.cumsum(0.5 * np.diff(y) * sgn * (g[1:] + g[:-1]))])


# --- solve_bvp ---


def solve_reference(problem: Problem1D, y, *, guess=None, tol: float = 1e-6,
                    max_nodes: int = 200_000) -> Profile:
    """Solve eq. 4 with ``scipy.integrate.solve_bvp``.

    Internally scaled (y by H, gdot by a rate scale) so that ``tol`` is a relative
    collocation residual. The initial mesh is y; put kinks of gdot_b (a yield point)
    among its nodes for a faster solve.

    Args:
        problem: The 1D problem.
        y: (n,) initial mesh from wall to wall [m]; the result is evaluated there.
        guess: Optional (n,) initial shear rate [1/s]; default :func:`initial_guess` (positive).
        tol: solve_bvp's relative residual tolerance.
        max_nodes: solve_bvp's mesh limit.

    Returns:
        Profile with ``diagnostics``: ``dgdot`` (n,) [1/(s m)], ``max_rms_residual``,
        ``nodes``, ``method``, ``sol`` (scipy's result, scaled variables) and ``gdot_at``
        (callable: the C1 cubic interpolant of gdot [1/s] at any y [m]).

    Raises:
        RuntimeError: solve_bvp did not converge (its message and max residual), or the
            result is negative or the jammed root while the data drive flow.
    """
    y, S, g0, zero = start(problem, y, guess, "solve_bvp")
    if zero is not None:
        return zero
    a, H = problem.span[0], problem.H
    Y = (y - a) / H
    c = problem.c

    def fun(Yc, u):
        yy = a + H * Yc
        return np.vstack([u[1], H**2 * (u[0] - problem.gdot_b(yy) / S)
                          * problem.inv_ell2(S * u[0], yy) / c])

    def bc_row(u, wall, outward):
        return u[0] - wall.value / S if wall.kind == "rate" else outward * u[1] - wall.value * H / S

    def bc(ua, ub):
        return np.array([bc_row(ua, problem.left, -1.0), bc_row(ub, problem.right, 1.0)])

    u0 = np.vstack([g0 / S, np.gradient(g0 / S, Y)])
    sol = solve_bvp(fun, bc, Y, u0, tol=tol, max_nodes=max_nodes)
    res = float(np.max(sol.rms_residuals)) if sol.rms_residuals is not None else np.nan
    if sol.status != 0:
        raise RuntimeError(f"solve_bvp failed (status {sol.status}): {sol.message}; max rms "
                           f"residual {res:.3g} (tol {tol:g}) on {sol.x.size} nodes")
    u = sol.sol(Y)
    g = S * u[0]
    g = check_branch(problem, g, S, "solve_bvp")
    return Profile(y, g, {"method": "solve_bvp", "dgdot": S / H * u[1], "max_rms_residual": res,
                          "nodes": int(sol.x.size), "sol": sol,
                          "gdot_at": lambda z: S * sol.sol((np.asarray(z, float) - a) / H)[0]})


# --- finite volumes + Newton ---


def solve_fd(problem: Problem1D, y, *, guess=None, tol: float = 1e-10,
             maxiter: int = 50) -> Profile:
    """Solve eq. 4 on the nodes y by 2nd-order finite volumes and damped Newton.

    Node i owns the dual cell between the mid-points of its elements; the flux
    ``c (g_{i+1} - g_i)/h_i`` crosses each mid-point, the source ``(g - gdot_b)/ell^2``
    is lumped on the cell, and a flux wall adds ``c q`` (the ghost-node scheme).
    Second order on smooth data, also on non-uniform grids of smoothly varying h.

    Args:
        problem: The 1D problem.
        y: (n,) nodes from wall to wall [m].
        guess: Optional (n,) initial shear rate [1/s]; default positive (:func:`initial_guess`).
        tol: Stop when the Newton update and the scaled residual are below tol (relative
            to the rate scale).
        maxiter: Newton iterations allowed.

    Returns:
        Profile with ``diagnostics``: ``residuals`` (history of max scaled residual),
        ``iterations``, ``method``.

    Raises:
        RuntimeError: no convergence (with the residual history), or the jammed root.
    """
    y, S, g, zero = start(problem, y, guess, "fd")
    if zero is not None:
        return zero
    h, c, gb = np.diff(y), problem.c, np.asarray(problem.gdot_b(y), float)
    m = 0.5 * (np.concatenate([h, [0]]) + np.concatenate([[0], h]))   # dual-cell lengths
    K = c * diags_array([np.concatenate([1 / h, [0]]) + np.concatenate([[0], 1 / h]), -1 / h, -1 / h],
                        offsets=[0, 1, -1]).tocsr()                       # -c d2/dy2 (FV)
    # Row scaling: residual in rate units [1/s] (source term ~ (g - gdot_b)/ell^2 -> g - gdot_b).
    sref = max(float(np.median(problem.inv_ell2(g, y))), c / problem.H**2)
    row = 1.0 / (m * sref)
    dirichlet = [(i, w.value) for i, w in ((0, problem.left), (-1, problem.right)) if w.kind == "rate"]
    q = np.zeros_like(y)
    for i, w in ((0, problem.left), (-1, problem.right)):
        if w.kind == "flux":
            q[i] = c * w.value

    def residual(g):
        R = row * (K @ g + m * (g - gb) * problem.inv_ell2(g, y) - q)
        for i, v in dirichlet:
            R[i] = g[i] - v
        return R

    R = residual(g)
    history = [float(np.max(np.abs(R)) / S)]
    for it in range(1, maxiter + 1):
        d = m * (problem.inv_ell2(g, y) + (g - gb) * dinv_ell2(problem, g, y, S))
        J = (diags_array(row) @ (K + diags_array(d))).tolil()
        for i, _ in dirichlet:
            J[i, :] = 0
            J[i, i] = 1.0
        dg = spsolve(J.tocsr(), -R)
        step, r0 = 1.0, np.max(np.abs(R))
        while True:                                                    # backtracking
            R_new = residual(g + step * dg)
            if np.max(np.abs(R_new)) < (1 - 1e-4 * step) * r0 or step < 1e-4:
                break
            step /= 2
        g, R = g + step * dg, R_new
        history.append(float(np.max(np.abs(R)) / S))
        if np.max(np.abs(step * dg)) < tol * S and history[-1] < 1e-6:
            g = check_branch(problem, g, S, "solve_fd")
            return Profile(y, g, {"method": "fd", "residuals": history, "iterations": it})
    raise RuntimeError(f"solve_fd: Newton did not converge in {maxiter} iterations; scaled "
                       f"residual history {[f'{r:.2e}' for r in history]}")
