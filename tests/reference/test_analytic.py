"""The closed forms of nonlocal_fem.reference.analytic satisfy eq. 4 and their wall conditions.

Residuals are measured with the 3-point second difference, whose truncation error is
``lam^2 h^2 g''''/12``: the residual must fall as h^2 (fitted slope in [1.9, 2.1]),
which a wrong formula (O(1) residual) cannot do.
"""

import numpy as np
import pytest
from scipy.integrate import quad

from nonlocal_fem.reference import analytic as an
from nonlocal_fem.model.flows import Poiseuille
from nonlocal_fem.reference.bvp import WallCondition
from nonlocal_fem.model.rheology import ClusterLength, Grain, LinearLaw, local_shear_rate

C = 1.0 / 24.0
H, ELL = 0.03, 0.004                      # [m]
LAM = np.sqrt(C) * ELL


def fd_rate(f, yy, lam2, src, steps):
    """Max |g - src - lam2 g''| / max|g| at yy for each FD step, and the fitted log-slope."""
    res = []
    for h in steps:
        g, gp, gm = f(yy), f(yy + h), f(yy - h)
        res.append(np.max(np.abs(g - src(yy, g) - lam2(yy, g) * (gp - 2 * g + gm) / h**2)) / np.max(g))
    return np.array(res), np.polyfit(np.log(steps), np.log(res), 1)[0]


WALLS = [(WallCondition("rate", 2.0), WallCondition("rate", 9.0)), (WallCondition("rate", 1.0), WallCondition("flux", 300.0)),
         (WallCondition("flux", -100.0), WallCondition("flux", 50.0)), (WallCondition("flux"), WallCondition("rate", 0.0))]


@pytest.mark.parametrize("left,right", WALLS)
def test_plane_shear_ode_and_walls(left, right):
    gb = 5.0
    f = lambda y: an.plane_shear(y, H, gb, ELL, left, right)
    yy = np.linspace(LAM, H - LAM, 7)
    steps = LAM * np.array([0.2, 0.1, 0.05, 0.025])
    res, slope = fd_rate(f, yy, lambda y, g: LAM**2, lambda y, g: gb, steps)
    assert 1.9 < slope < 2.1 and res[-1] < 1e-4, (res, slope)
    # wall conditions: value to round-off; flux by a 2nd-order one-sided difference with
    # h = 1e-4 lam (error ~ h^2 g'''/3 ~ 1e-8 relative)
    h = 1e-4 * LAM
    for y0, w, n in ((0.0, left, -1), (H, right, 1)):
        if w.kind == "rate":
            assert f(np.array(y0)) == pytest.approx(w.value, abs=1e-12 * gb)
        else:
            s = -n                         # step into the layer; d/dn = -(derivative along s)
            dgdn = -(-3 * f(y0) + 4 * f(y0 + s * h) - f(y0 + 2 * s * h)) / (2 * h)
            assert dgdn == pytest.approx(w.value, abs=1e-6 * (abs(w.value) + gb / LAM))


def test_plane_shear_cosh_form_and_zero_flux():
    y = np.linspace(0, H, 51)
    g0, g1, gb = 2.0, 9.0, 5.0
    u, h = (y - H / 2) / LAM, H / (2 * LAM)
    cosh_form = gb + ((g0 + g1) / 2 - gb) * np.cosh(u) / np.cosh(h) + (g1 - g0) / 2 * np.sinh(u) / np.sinh(h)
    assert np.allclose(an.plane_shear(y, H, gb, ELL, WallCondition("rate", g0), WallCondition("rate", g1)), cosh_form,
                       rtol=1e-12)
    assert np.array_equal(an.plane_shear(y, H, gb, ELL, WallCondition("flux"), WallCondition("flux")), np.full(51, gb))
    # thin layers: H/lam = 1e4 must not overflow (cosh(5000) does)
    g = an.plane_shear(y, H, gb, H / 1e4 / np.sqrt(C), WallCondition("rate", g0), WallCondition("rate", g1))
    assert np.all(np.isfinite(g)) and g[0] == pytest.approx(g0) and g[25] == pytest.approx(gb)


def test_exponential_creep():
    f = lambda y: an.exponential_creep(y, 3.0, ELL)
    yy = np.linspace(2, 10, 5) * LAM
    res, slope = fd_rate(f, yy, lambda y, g: LAM**2, lambda y, g: 0.0, LAM * np.array([0.2, 0.1, 0.05]))
    assert 1.9 < slope < 2.1
    assert f(0.0) == 3.0


@pytest.mark.parametrize("c", [1 / 24, 1 / 32])
def test_power_law_creep_solves_the_nonlinear_equation(c):
    grain, P, A = Grain(1e-3, 2500.0), 1000.0, 0.55
    t0 = float(grain.inertial_time(P))
    gw = 50.0
    f = lambda y: an.power_law_creep(y, gw, t0, A, grain.d, c)
    inv = lambda y, g: ClusterLength(A).inv_ell2(g, t0, grain)             # 1/ell^2
    yy = np.linspace(1, 20, 6) * grain.d
    steps = grain.d * np.array([0.2, 0.1, 0.05, 0.025])
    res, slope = fd_rate(f, yy, lambda y, g: c / inv(y, g), lambda y, g: 0.0, steps)
    assert 1.9 < slope < 2.1 and res[-1] < 1e-3, (res, slope)
    assert f(0.0) == pytest.approx(gw, rel=1e-14)
    # ell = (y + y0)/sqrt(6 c): linear in y with slope 1/sqrt(6c) (= 2 for c = 1/24)
    ell = 1 / np.sqrt(inv(yy, f(yy)))
    assert np.allclose(np.diff(ell) / np.diff(yy), 1 / np.sqrt(6 * c), rtol=1e-10)


POIS = dict(H=0.06, k=3000.0, y_c=0.01, ell=0.003)


@pytest.mark.parametrize("wall", [WallCondition("rate", 20.0), WallCondition("flux"), WallCondition("flux", 1000.0)])
def test_poiseuille_ode_continuity_walls(wall):
    Hp, k, yc, ell = POIS.values()
    lam = np.sqrt(C) * ell
    f = lambda y: an.poiseuille(y, Hp, k, yc, ell, wall)
    gb = lambda y, g=None: k * np.maximum(np.abs(y - Hp / 2) - yc, 0)
    # points in the plug and in both sheared zones, >= lam from the kink and the walls
    yy = Hp / 2 + np.array([-0.8, -0.3, 0.0, 0.5]) * yc
    yy = np.concatenate([yy, Hp / 2 + np.array([-1, 1]) * (yc + 0.5 * (Hp / 2 - yc))])
    steps = lam * np.array([0.2, 0.1, 0.05, 0.025])
    res, slope = fd_rate(f, yy, lambda y, g: lam**2, gb, steps)
    assert 1.9 < slope < 2.1 and res[-1] < 1e-4, (res, slope)
    # continuity of gdot' at the yield point: the one-sided 2nd-order derivatives from the
    # two sides agree to O(h^2 g''') (only g''' jumps there, by k/lam^2); h = 1e-4 lam
    h, y1 = 1e-4 * lam, Hp / 2 + yc
    dl = (3 * f(y1) - 4 * f(y1 - h) + f(y1 - 2 * h)) / (2 * h)
    dr = (-3 * f(y1) + 4 * f(y1 + h) - f(y1 + 2 * h)) / (2 * h)
    assert dl == pytest.approx(dr, rel=1e-6)
    if wall.kind == "rate":
        assert np.allclose(f(np.array([0.0, Hp])), wall.value, rtol=1e-12)
    else:
        dgdn = (3 * f(Hp) - 4 * f(Hp - h) + f(Hp - 2 * h)) / (2 * h)
        assert dgdn == pytest.approx(wall.value, abs=1e-6 * k)
        # integrate eq. 4 across the layer: Int (g - gdot_b) = lam^2 (flux out at both walls)
        pts = [Hp / 2 - yc, Hp / 2 + yc]
        diff = quad(lambda y: f(y) - gb(y), 0, Hp, points=pts, epsabs=1e-12 * k * Hp**2, limit=200)[0]
        assert diff == pytest.approx(2 * lam**2 * wall.value, abs=1e-10 * k * Hp**2)


def test_poiseuille_limits_and_bulk():
    Hp, k, yc, ell = POIS.values()
    y = np.linspace(0, Hp, 101)
    # no sheared zone: the plane-shear solution with gdot_b = 0
    assert np.allclose(an.poiseuille(y, Hp, k, Hp, ell, WallCondition("rate", 7.0)),
                       an.plane_shear(y, Hp, 0.0, ell, WallCondition("rate", 7.0), WallCondition("rate", 7.0)), rtol=1e-12)
    # thin layers: no overflow, and far from the kink gdot -> gdot_b
    g = an.poiseuille(y, Hp, k, yc, Hp / 5e3, WallCondition("flux"))
    assert np.all(np.isfinite(g)) and g[10] == pytest.approx(k * (Hp / 2 - yc - y[10]), rel=1e-9)
    flow, law, grain = Poiseuille(H=Hp, P=1000.0, g=8.0, rho=2500.0), LinearLaw(), Grain(1e-3, 2500.0)
    kk, ycc = an.poiseuille_bulk(flow, law, grain)
    x = np.zeros((3, 101))
    x[0] = y
    assert np.allclose(local_shear_rate(law, grain, *flow.stress(x, 1)),
                       kk * np.maximum(np.abs(y - Hp / 2) - ycc, 0), rtol=1e-12, atol=1e-12)


def test_bad_input():
    y = np.linspace(0, H, 5)
    with pytest.raises(ValueError, match="ell must be"):
        an.plane_shear(y, H, 1.0, -1.0, WallCondition("flux"), WallCondition("flux"))
    with pytest.raises(ValueError, match="y must lie in the layer"):
        an.plane_shear(y + 1.0, H, 1.0, ELL, WallCondition("flux"), WallCondition("flux"))
    with pytest.raises(ValueError, match="gdot_b must be >= 0"):
        an.plane_shear(y, H, -1.0, ELL, WallCondition("flux"), WallCondition("flux"))
    with pytest.raises(ValueError, match="wall shear rate must be >= 0, got -1"):
        WallCondition("rate", -1.0)
    with pytest.raises(ValueError, match="'slip'"):
        WallCondition("slip")
    with pytest.raises(ValueError, match="k must be >= 0"):
        an.poiseuille(y, H, -1.0, 0.0, ELL, WallCondition("flux"))
    with pytest.raises(ValueError, match="gdot_w must be"):
        an.power_law_creep(y, 0.0, 1e-3, 0.5, 1e-3)
    with pytest.raises(ValueError, match="distance from the wall"):
        an.exponential_creep(-y, 1.0, ELL)
