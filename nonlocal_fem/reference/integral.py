"""Eq. 3 of the paper solved directly in 1D (the integral form, before its Taylor expansion):

    2 gdot(y) = gdot_b(y) + (1/ell) Int_{-ell/2}^{ell/2} gdot(y + s) ds,   ell = ell(gdot(y), y).

gdot is piecewise linear on the nodes y (any strictly increasing grid); the window
average of that interpolant is integrated exactly, so the discrete equation is
``(2 I - W(ell)) g = gdot_b + s(ell)`` with an affine averaging operator ``(W, s)``.

Wall rules (where the window reaches past a wall), chosen by the problem's
:class:`~nonlocal_fem.reference.bvp.WallCondition` at that wall:

- ``WallCondition("rate", v)`` -- *wall value*: gdot outside the layer equals v; the average is
  over the full window of length ell. The analogue of the Dirichlet condition of eq. 4.
- ``WallCondition("flux", 0)`` -- *truncated*: the average is over the part of the window inside
  the layer. The analogue of zero flux (a non-zero flux has no analogue: ValueError).

An infinite ell (gdot -> 0 with the cluster closure) is the limit of these rules: a
truncated window covers the whole layer (the average is the layer mean); a window
beyond a wall-value wall tends to the mean of the wall values outside it (the layer
itself gets zero weight). ell = 0 gives the local value, ``gdot = gdot_b``.

With a closure that depends on gdot the equation is solved by Newton's method with the
exact Jacobian ``2 I - W - diag(d avg_i/d ell_i * d ell_i/d g_i)``, since row i of the
average depends on gdot(y_i) only through ell_i.

Expansion: ``avg = g + (ell^2/24) g'' + (ell^4/1920) g'''' + O(ell^6)``, so away from
walls eq. 3 and eq. 4 (c = 1/24) differ by ``(ell^4/1920) gdot_b''''`` at leading order
(relative to the non-local correction ``(ell^2/24) gdot_b''``: O(ell^2)). Near a wall they
differ at O(1) within a layer of width ~ell (the decay lengths are ``ell/(2 z)``, z the
root of ``sinh z = 2 z`` = 2.177, for eq. 3 and ``ell/sqrt(24)`` for eq. 4).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from nonlocal_fem.checks import clip_to_range
from nonlocal_fem.reference.bvp import (Problem1D, Profile, WallCondition, check_branch, check_grid,
                                        dinv_ell2, solve_reference, start, velocity)

__all__ = ["window_operator", "solve_integral", "compare_with_eq4"]

_BIG = 1e30  # an infinite ell is replaced by _BIG * (layer width): weights exact to 1e-30


def _windows(y, ell, left: WallCondition, right: WallCondition):
    """Clipped window ends, outside lengths counted by the wall rule, and normaliser."""
    for w in (left, right):
        if not isinstance(w, WallCondition):
            raise TypeError(f"walls must be Wall objects, got {w!r}")
        if w.kind == "flux" and w.value != 0:
            raise ValueError(f"the integral form supports a rate wall or zero flux (truncated "
                             f"window), got a flux {w.value!r}")
    ell = np.asarray(ell, dtype=float)
    if ell.shape not in ((), y.shape):
        raise ValueError(f"ell must be a number or have the shape of y {y.shape}, got {ell.shape}")
    ell = np.broadcast_to(ell, y.shape)
    ell = clip_to_range(ell, "ell", lower=0.0, unit=" m")  # inf allowed
    ell = np.minimum(ell, _BIG * (y[-1] - y[0]))
    lo, hi = y - ell / 2, y + ell / 2
    a, b = np.maximum(lo, y[0]), np.minimum(hi, y[-1])
    oL = (y[0] - lo).clip(0) * (left.kind == "rate")
    oR = (hi - y[-1]).clip(0) * (right.kind == "rate")
    return ell, a, b, oL, oR, (b - a) + oL + oR


def _cumulative_rows(y, x):
    """Element k of each x and the local weights of ``Int_{y[k]}^{x} g`` on g_k, g_{k+1}."""
    k = np.clip(np.searchsorted(y, x, side="right") - 1, 0, y.size - 2)
    h = y[k + 1] - y[k]
    t = x - y[k]
    return k, t - t**2 / (2 * h), t**2 / (2 * h)


def window_operator(y, ell, left: WallCondition = WallCondition("flux"), right: WallCondition = WallCondition("flux")):
    """The exact window average of the piecewise-linear interpolant, as an affine map.

    ``avg_i = (1/N_i) [Int_{a_i}^{b_i} g + v_L o_{L,i} + v_R o_{R,i}] = (W g + s)_i`` with
    ``[a_i, b_i] = [y_i - ell_i/2, y_i + ell_i/2]`` clipped to the layer, ``o`` the parts
    outside a wall-value wall and ``N_i = b_i - a_i + o_L + o_R``. Built from the
    cumulative integral ``F(x) = Int_{y_0}^x g``, whose weight on g_j is piecewise
    quadratic in x: row i is ``(F(b_i) - F(a_i))/N_i``. Vectorised (no loop over
    nodes); nnz = sum of (nodes in each window + 2).

    Args:
        y: (n,) strictly increasing nodes [m].
        ell: Window lengths [m], scalar or (n,), >= 0 (inf allowed).
        left, right: Wall rules (``WallCondition("rate", v)``: wall value; ``WallCondition("flux")``: truncated).

    Returns:
        (W, s): W (n, n) [-], a ``scipy.sparse.csr_array``, or a dense ndarray when the
        windows hold more than n/4 nodes on average; s (n,) [1/s]. ``W @ g + s`` is the
        average. n = 4000 builds in ~0.02 s (ell = H/20) to ~0.4 s (dense, ell = inf).
    """
    y = check_grid(y, min_nodes=2)
    n = y.size
    ell, a, b, oL, oR, N = _windows(y, ell, left, right)
    h = np.diff(y)
    ka, pa, qa = _cumulative_rows(y, a)
    kb, pb, qb = _cumulative_rows(y, b)
    # F(b) - F(a) on columns ka..kb+1: trapezoid weights w_j inside, h/2 at the two ends
    # (nothing if ka == kb), minus the part of element ka before a, plus that of kb before b.
    w = 0.5 * (np.concatenate([[0.0], h]) + np.concatenate([h, [0.0]]))
    cnt = kb - ka + 2
    inner = ka < kb
    ends = [(0, np.where(inner, 0.5 * h[ka], 0.0), True),
            (cnt - 2, np.where(inner, 0.5 * h[kb - 1], 0.0), True), (cnt - 1, 0.0, True),
            (0, -pa, False), (1, -qa, False), (cnt - 2, pb, False), (cnt - 1, qb, False)]
    Nsafe = np.where(N > 0, N, 1.0)
    r = np.arange(n)
    if cnt.sum() > n * n / 4:                           # wide windows: dense
        W = np.where((r[None, :] >= ka[:, None]) & (r[None, :] <= kb[:, None]), w[None, :], 0.0)
        for off, v, over in ends:
            c = ka + off
            W[r, c] = v if over else W[r, c] + v
        W /= Nsafe[:, None]
        W[N == 0] = 0.0
        W[r[N == 0], r[N == 0]] = 1.0
    else:
        start = np.cumsum(cnt) - cnt
        rows = np.repeat(r, cnt)
        cols = np.arange(rows.size) - np.repeat(start - ka, cnt)
        vals = w[cols]
        for off, v, over in ends:
            vals[start + off] = v if over else vals[start + off] + v
        vals /= np.repeat(Nsafe, cnt)
        z = np.repeat(N == 0, cnt)
        vals[z] = (cols[z] == rows[z]).astype(float)
        W = sp.csr_array((vals, (rows, cols)), shape=(n, n))
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(N > 0, (left.value * oL + right.value * oR) / N, 0.0)
    return W, s


def _window_slope(y, g, ell, left, right, avg):
    """d avg_i / d ell_i [1/(s m)]: each end moves by d ell/2, adding the value there."""
    ell, a, b, oL, oR, N = _windows(y, ell, left, right)
    inL, inR = y - ell / 2 > y[0], y + ell / 2 < y[-1]
    vL = np.where(inL, np.interp(a, y, g), left.value * (left.kind == "rate"))
    vR = np.where(inR, np.interp(b, y, g), right.value * (right.kind == "rate"))
    eL = (inL | (left.kind == "rate")).astype(float)
    eR = (inR | (right.kind == "rate")).astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (0.5 * (vL + vR) - 0.5 * avg * (eL + eR)) / N
    return np.where((N > 0) & np.isfinite(out), out, 0.0)


def _ell(problem, g, y):
    with np.errstate(divide="ignore"):
        return 1.0 / np.sqrt(np.asarray(problem.inv_ell2(g, y), float))


def solve_integral(problem: Problem1D, y, *, guess=None, tol: float = 1e-10,
                   maxiter: int = 50) -> Profile:
    """Solve eq. 3 on the nodes y by Newton's method (exact Jacobian, backtracking).

    Args:
        problem: The 1D problem (its walls select the wall rules; c is not used: the
            window is the paper's square window of width ell).
        y: (n,) nodes from wall to wall [m] (non-uniform allowed).
        guess: Optional (n,) initial shear rate [1/s]; default positive.
        tol: Converged when ``max |2 g - gdot_b - avg| < tol * rate scale``.
        maxiter: Newton iterations allowed.

    Returns:
        Profile with ``diagnostics``: ``residuals`` (history, relative to the rate scale),
        ``iterations``, ``ell`` (n,) [m], ``method``.

    Raises:
        RuntimeError: no convergence (with the residual history), or the jammed root.
    """
    y = check_grid(y, problem.span)
    _windows(y, 0.0, problem.left, problem.right)                 # validate the walls
    y, S, g, zero = start(problem, y, guess, "integral")
    if zero is not None:
        return zero
    gb = np.asarray(problem.gdot_b(y), float)
    n = y.size

    def residual(g):
        ell = _ell(problem, g, y)
        W, s = window_operator(y, ell, problem.left, problem.right)
        avg = W @ g + s
        return 2 * g - gb - avg, W, avg, ell

    R, W, avg, ell = residual(g)
    history = [float(np.max(np.abs(R)) / S)]
    for it in range(1, maxiter + 1):
        if history[-1] < tol:
            g = check_branch(problem, g, S, "solve_integral")
            return Profile(y, g, {"method": "integral", "residuals": history,
                                  "iterations": it - 1, "ell": ell})
        inv = np.asarray(problem.inv_ell2(g, y), float)
        with np.errstate(divide="ignore", invalid="ignore"):
            dell = np.where(inv > 0, -0.5 * inv**-1.5 * dinv_ell2(problem, g, y, S), 0.0)
        d = 2.0 - _window_slope(y, g, ell, problem.left, problem.right, avg) * dell
        if sp.issparse(W):
            dg = spsolve((sp.diags_array(d) - W).tocsc(), -R)
        else:
            J = -W
            J[np.diag_indices(n)] += d
            dg = np.linalg.solve(J, -R)
        step, r0 = 1.0, np.max(np.abs(R))
        while True:
            out = residual(g + step * dg)
            if np.max(np.abs(out[0])) < (1 - 1e-4 * step) * r0 or step < 1e-4:
                break
            step /= 2
        g = g + step * dg
        R, W, avg, ell = out
        history.append(float(np.max(np.abs(R)) / S))
    raise RuntimeError(f"solve_integral: Newton did not converge in {maxiter} iterations; "
                       f"residual history {[f'{r:.2e}' for r in history]}")


def compare_with_eq4(problem: Problem1D, y, *, tol: float = 1e-10, bvp_tol: float = 1e-7) -> dict:
    """Solve eq. 3 (:func:`solve_integral`) and eq. 4 (:func:`~nonlocal_fem.reference.bvp.solve_reference`)
    on the same case and grid and measure their distance.

    The velocities integrate ``sign * gdot`` from v = 0 at the left wall.

    Raises:
        ValueError: ``problem.c`` is not 1/24 (eq. 4 would not be the expansion of eq. 3).

    Returns:
        dict with ``eq3``, ``eq4`` (Profiles), ``v3``, ``v4`` (n,) [m/s] and the relative
        L2 (trapezoid) distances ``rel_l2_gdot``, ``rel_l2_velocity`` (eq. 4 as reference).
    """
    if not np.isclose(problem.c, 1 / 24, rtol=1e-12):
        raise ValueError(f"eq. 3 uses the square window, whose eq. 4 has c = 1/24; got c = {problem.c!r}")
    p3 = solve_integral(problem, y, tol=tol)
    p4 = solve_reference(problem, p3.y, tol=bvp_tol)
    v3, v4 = velocity(p3.y, p3.gdot, problem.sign), velocity(p3.y, p4.gdot, problem.sign)

    def l2(f):
        return np.sqrt(np.trapezoid(f**2, p3.y))

    return {"eq3": p3, "eq4": p4, "v3": v3, "v4": v4,
            "rel_l2_gdot": float(l2(p3.gdot - p4.gdot) / l2(p4.gdot)),
            "rel_l2_velocity": float(l2(v3 - v4) / l2(v4))}
