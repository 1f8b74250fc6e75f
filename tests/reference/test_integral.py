"""Eq. 3 (the integral form) in 1D: the averaging operator, the Newton solver, and its
distance to eq. 4.

Expected rates (derived in nonlocal_fem/reference/integral.py): the window average of a smooth f
is ``f + (ell^2/24) f'' + (ell^4/1920) f'''' + O(ell^6)``, so in the bulk eq. 3 and eq. 4
differ by ``(ell^4/1920) gdot_b''''``: slope 4 in ell (slope 2 relative to the
``ell^2/24`` correction). Over the whole layer the wall layers dominate: an O(ell^2)
mismatch over a width ~ell gives an L2 distance ~ell^2.5.
"""

import time

import numpy as np
import pytest

from nonlocal_fem.reference.integral import _window_slope, compare_with_eq4, solve_integral, window_operator
from nonlocal_fem.reference.bvp import Problem1D, WallCondition

from test_reference import paper_case

RNG = np.random.default_rng(7)
WALLS = [(WallCondition("flux"), WallCondition("flux")), (WallCondition("rate", 2.0), WallCondition("rate", 3.0)),
         (WallCondition("rate", 2.0), WallCondition("flux")), (WallCondition("flux"), WallCondition("rate", 0.5))]


def exact_linear_average(y0, y1, yi, ell, alpha, beta, left, right):
    """Average of alpha + beta y over [yi - ell/2, yi + ell/2] with the wall rules (by hand)."""
    if ell == 0:
        return alpha + beta * yi
    lo, hi = yi - ell / 2, yi + ell / 2
    a, b = max(lo, y0), min(hi, y1)
    num, den = alpha * (b - a) + beta * (b * b - a * a) / 2, b - a
    for o, w in ((y0 - lo, left), (hi - y1, right)):
        if w.kind == "rate" and o > 0:
            num, den = num + w.value * o, den + o
    if np.isinf(ell):                      # the limit: only the outside parts keep weight
        out = [w.value for w in (left, right) if w.kind == "rate"]
        return np.mean(out) if out else alpha + beta * (y0 + y1) / 2
    return num / den


@pytest.mark.parametrize("left,right", WALLS)
@pytest.mark.parametrize("wide", [False, True])          # sparse and dense code paths
def test_operator_exact_for_linear_functions(left, right, wide):
    y = np.sort(np.concatenate([[0.0, 1.0], RNG.uniform(0, 1, 60)]))   # non-uniform
    ell = RNG.uniform(0, 3.0 if wide else 0.1, y.size)
    ell[[3, 10]] = 0.0
    ell[[5, 20]] = np.inf
    W, s = window_operator(y, ell, left, right)
    assert (hasattr(W, "nnz")) != wide
    f = 1.5 + 0.7 * y
    exact = [exact_linear_average(0, 1, yi, e, 1.5, 0.7, left, right) for yi, e in zip(y, ell)]
    # exact integration: round-off only (|f| ~ 2, a few hundred terms)
    assert np.max(np.abs(W @ f + s - exact)) < 1e-13
    if left.kind == right.kind == "flux":
        assert np.allclose(W @ np.ones_like(y), 1.0, rtol=0, atol=1e-14)


def test_taylor_property():
    """W f = f + (ell^2/24) f'' + (ell^4/1920) f'''' + O(ell^6): the remainder after the ell^2
    term has slope 4 in ell and the predicted coefficient.

    n = 4001 nodes (h = 2.5e-4): the interpolation error of the average, ~h^2 k^2/12 ~ 2e-7,
    is 400 times below the smallest remainder (ell = 0.1: 8e-5), so the fitted slope is 4
    within 0.1, and the coefficient matches to 2 % at the smallest ell (the O(ell^6) term
    accounts for ell^2 k^2/... ~ 1 %)."""
    k = 2 * np.pi
    y = np.linspace(0, 1, 4001)
    y[1:-1] += 0.3 * (y[1] - y[0]) * np.sin(37 * y[1:-1])            # non-uniform
    f, f2, f4 = np.sin(k * y), -k**2 * np.sin(k * y), k**4 * np.sin(k * y)
    mid = (y > 0.35) & (y < 0.65)
    ells = np.array([0.1, 0.14, 0.2, 0.28])
    rem = []
    for ell in ells:
        W, s = window_operator(y, ell)
        r = (W @ f + s - f - ell**2 / 24 * f2)[mid]
        rem.append(np.max(np.abs(r)))
        if ell == ells[0]:
            assert np.max(np.abs(r - ell**4 / 1920 * f4[mid])) < 0.02 * np.max(np.abs(r))
    slope = np.polyfit(np.log(ells), np.log(rem), 1)[0]
    assert 3.9 < slope < 4.1, slope


def test_operator_build_time():
    """n = 4000 must build well under a second (measured ~0.02 s narrow, ~0.4 s dense on
    a shared 2-core machine; the bound 1.5 s leaves room for load)."""
    y = np.linspace(0, 1, 4000)
    for ell in (0.05, np.inf):
        t = time.perf_counter()
        window_operator(y, ell)
        assert time.perf_counter() - t < 1.5


def test_window_slope_is_the_derivative():
    """d avg_i/d ell_i against a central difference of the exact operator (the average is
    piecewise quadratic in ell, so the difference is exact up to round-off / step^2 terms)."""
    y = np.sort(np.concatenate([[0.0, 1.0], RNG.uniform(0, 1, 40)]))
    g = 1 + np.sin(3 * y) + y**2
    for left, right in WALLS:
        ell = RNG.uniform(0.05, 2.5, y.size)
        W, s = window_operator(y, ell, left, right)
        ana = _window_slope(y, g, ell, left, right, W @ g + s)
        e = 1e-7
        Wp, sp_ = window_operator(y, ell + e, left, right)
        Wm, sm = window_operator(y, ell - e, left, right)
        fd = (Wp @ g + sp_ - Wm @ g - sm) / (2 * e)
        assert np.max(np.abs(ana - fd)) < 1e-6


def cosine_problem(ell, walls=(WallCondition("flux"), WallCondition("flux")), a=0.5):
    k = 2 * np.pi
    return Problem1D((0.0, 1.0), lambda y: 1 + a * np.cos(k * y),
                     lambda g, y: np.full(np.shape(y), 1 / ell**2), *walls)


def bulk_eq3(y, ell, a=0.5):
    """Exact bulk solution of eq. 3 for gdot_b = 1 + a cos(k y): the window average of
    cos is cos * sin(z)/z, z = k ell/2, so gdot = 1 + a cos(k y)/(2 - sin z/z)."""
    k = 2 * np.pi
    z = k * ell / 2
    return 1 + a * np.cos(k * y) / (2 - np.sin(z) / z)


def test_integral_solver_converges_at_second_order():
    """Interior error against the exact bulk solution (walls 0.3 away: their layers, of
    decay length 0.23 ell, are ~e^-16 there): O(h^2) from the interpolation, slope in [1.9, 2.1]."""
    ell, errs, hs = 0.08, [], []
    for n in (251, 501, 1001):
        y = np.linspace(0, 1, n)
        p = solve_integral(cosine_problem(ell), y)
        m = (y > 0.3) & (y < 0.7)
        errs.append(np.max(np.abs(p.gdot - bulk_eq3(y, ell))[m]))
        hs.append(1 / (n - 1))
    assert 1.9 < np.polyfit(np.log(hs), np.log(errs), 1)[0] < 2.1, errs


def test_eq3_tends_to_eq4_as_ell_shrinks():
    """eq. 3 (Richardson-extrapolated in h: windows end on nodes, so the error expands in
    h^2) against the closed-form eq. 4 solution ``1 + a cos/(1 + k^2 ell^2/24)`` (no wall
    layer in eq. 4 here: gdot_b' = 0 at the walls).

    Measured: interior slope 3.95 (expected 4), whole-layer L2 slope 2.4 (expected ~2.5),
    i.e. relative to the ell^2/24 correction the bulk difference is O(ell^2) and the
    whole-layer one O(ell^0.5)."""
    k, a = 2 * np.pi, 0.5
    ells = np.array([0.04, 0.06, 0.08, 0.12])
    interior, whole = [], []
    y = np.linspace(0, 1, 1001)
    for ell in ells:
        g1 = solve_integral(cosine_problem(ell), y).gdot
        g2 = solve_integral(cosine_problem(ell), np.linspace(0, 1, 2001)).gdot[::2]
        g3 = g2 + (g2 - g1) / 3
        g4 = 1 + a * np.cos(k * y) / (1 + k**2 * ell**2 / 24)
        m = (y > 0.3) & (y < 0.7)
        interior.append(np.max(np.abs(g3 - g4)[m]))
        whole.append(np.sqrt(np.trapezoid((g3 - g4) ** 2, y)))
        # leading-order prediction in the bulk: (ell^4/1920) gdot_b'''' (within 10 %)
        assert interior[-1] == pytest.approx(ell**4 / 1920 * a * k**4, rel=0.1)
    s_int = np.polyfit(np.log(ells), np.log(interior), 1)[0]
    s_all = np.polyfit(np.log(ells), np.log(whole), 1)[0]
    assert 3.8 < s_int < 4.2, s_int
    assert 2.2 < s_all < 2.8, s_all


@pytest.mark.parametrize("wall_factor,gd,vel", [(1.0, 0.0055, 0.0022), (None, 0.0055, 0.0022)])
def test_paper_poiseuille_eq3_vs_eq4(wall_factor, gd, vel):
    """The paper-like case (H = 60 d, mu_wall = 0.5, mu0 = 0.266, b = 1.54, A = 0.55):
    eq. 3 with the closure solves by Newton, and its distance to eq. 4 is pinned.
    Measured 0.550 % (gdot) and 0.221 % (velocity) for n = 601, 1201, 2401 alike (grid
    independent to 0.1 %); pinned to 10 %."""
    pr, _, _ = paper_case(wall_factor)
    r = compare_with_eq4(pr, np.linspace(0, pr.H, 601))
    d3 = r["eq3"].diagnostics
    assert d3["residuals"][-1] < 1e-10 and d3["iterations"] < 20
    assert d3["residuals"][-1] < 1e3 * d3["residuals"][-2] ** 2           # quadratic: exact Jacobian
    assert r["rel_l2_gdot"] == pytest.approx(gd, rel=0.1)
    assert r["rel_l2_velocity"] == pytest.approx(vel, rel=0.1)
    assert abs(r["v3"][-1]) < 1e-9 * r["v3"].max()                         # symmetric


def test_nonconvergence_raises_with_history():
    pr, _, _ = paper_case(1.0)
    with pytest.raises(RuntimeError, match=r"did not converge in 2 iterations; residual history \['"):
        solve_integral(pr, np.linspace(0, pr.H, 101), maxiter=2)


def test_bad_input():
    y = np.linspace(0, 1, 11)
    with pytest.raises(ValueError, match="ell must be >= 0 .*got -0.1"):
        window_operator(y, -0.1)
    with pytest.raises(ValueError, match="strictly increasing"):
        window_operator(y[::-1], 0.1)
    with pytest.raises(ValueError, match="shape \\(n,\\)"):
        window_operator(np.ones((2, 5)), 0.1)
    with pytest.raises(ValueError, match=r"shape of y \(11,\), got \(3,\)"):
        window_operator(y, np.ones(3))
    with pytest.raises(ValueError, match="got a flux 2.0"):
        window_operator(y, 0.1, WallCondition("flux", 2.0))
    with pytest.raises(ValueError, match="wall shear rate must be >= 0"):
        window_operator(y, 0.1, WallCondition("rate", -2.0))
    with pytest.raises(ValueError, match="from wall to wall"):
        solve_integral(cosine_problem(0.1), np.linspace(0, 0.5, 11))
