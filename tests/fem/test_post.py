"""Velocity from the shear rate (planar and cylindrical) on closed-form profiles."""

import numpy as np

from nonlocal_fem.fem.post import velocity_profile


def test_planar_poiseuille_velocity_is_symmetric_and_exact_for_linear_rates():
    H = 2.0
    y = np.linspace(0, H, 401)  # the centre line is a node
    gdot = np.abs(y - H / 2)  # linear in each half: the trapezoid rule is exact
    sign = lambda yy: np.where(yy < H / 2, 1.0, -1.0)  # noqa: E731
    v = velocity_profile(y, gdot, sign)
    exact = 0.5 * ((H / 2) ** 2 - (y - H / 2) ** 2)  # v' = (H/2 - y) for y < H/2
    assert np.allclose(v, exact, atol=1e-12)


def test_cylindrical_couette_angular_velocity():
    """gdot = C / r^2 (a Newtonian Couette flow): omega = (C/2)(1/r^2 - 1/R^2), v = r omega,
    zero at the fixed outer wall; the trapezoid error falls as h^2."""
    C, r0, R = 3.0, 1.0, 2.0
    errs = []
    for n in (100, 200, 400):
        r = np.linspace(r0, R, n + 1)
        v = velocity_profile(r, C / r**2, None, radial=True)
        exact = r * 0.5 * C * (1 / r**2 - 1 / R**2)
        errs.append(np.abs(v - exact).max())
        assert v[-1] == 0.0
    rate = np.polyfit(np.log([100, 200, 400]), np.log(errs), 1)[0]
    assert -2.1 < rate < -1.9 and errs[-1] < 1e-4
