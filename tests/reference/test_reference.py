"""The independent eq. 4 solvers (solve_bvp and finite volumes) against the closed forms.

solve_bvp runs at a relative collocation tolerance of 1e-7 to 1e-8; its observed error on
these cases is ~1e-10, so 1e-6 relative is a safe bound that an O(1) mistake (a wrong
sign in a flux condition, a missing factor c) cannot meet. The finite-volume solver is
second order: its error must fall as h^2 (fitted slope in [1.8, 2.2]).
"""

import numpy as np
import pytest

from nonlocal_fem.reference import analytic as an
from nonlocal_fem.model.flows import Poiseuille
from nonlocal_fem.reference.bvp import (Problem1D, WallCondition, problem_from_model, solve_fd,
                                        solve_reference, velocity)
from nonlocal_fem.model.rheology import ClusterLength, Grain, LinearLaw, NonlocalModel

C = 1.0 / 24.0
H, ELL, GB = 0.03, 0.004, 5.0


def constant(ell):
    return lambda g, y: np.full(np.shape(y), 1.0 / ell**2)


WALLS = [(WallCondition("rate", 2.0), WallCondition("rate", 9.0)), (WallCondition("flux"), WallCondition("flux")),
         (WallCondition("rate", 1.0), WallCondition("flux", 300.0)), (WallCondition("flux", -100.0), WallCondition("flux", 50.0))]


@pytest.mark.parametrize("left,right", WALLS)
def test_plane_shear(left, right):
    pr = Problem1D((0, H), lambda y: np.full(np.shape(y), GB), constant(ELL), left, right)
    y = np.linspace(0, H, 101)
    exact = an.plane_shear(y, H, GB, ELL, left, right)
    p = solve_reference(pr, y, tol=1e-8)
    assert np.max(np.abs(p.gdot - exact)) < 1e-6 * np.max(exact)


def test_exponential_creep():
    """gdot_b = 0, wall rate at y = 0, zero flux 40 lam away (exp(-40) ~ 4e-18 from a half-line)."""
    lam = np.sqrt(C) * ELL
    pr = Problem1D((0, 40 * lam), lambda y: np.zeros(np.shape(y)), constant(ELL),
                   WallCondition("rate", 3.0), WallCondition("flux"))
    y = np.linspace(0, 40 * lam, 201)
    p = solve_reference(pr, y, tol=1e-8)
    assert np.max(np.abs(p.gdot - an.exponential_creep(y, 3.0, ELL))) < 1e-6 * 3.0


@pytest.mark.parametrize("c", [1 / 24, 1 / 32])
def test_power_law_creep(c):
    grain, A, gw = Grain(1e-3, 2500.0), 0.55, 50.0
    t0 = float(grain.inertial_time(1000.0))
    L = 20 * grain.d
    f = lambda y: an.power_law_creep(y, gw, t0, A, grain.d, c)
    pr = Problem1D((0, L), lambda y: np.zeros(np.shape(y)),
                   lambda g, y: ClusterLength(A).inv_ell2(g, t0, grain), WallCondition("rate", gw),
                   WallCondition("rate", float(f(L))), c)
    y = np.linspace(0, L, 101)
    assert np.max(np.abs(solve_reference(pr, y, tol=1e-8).gdot / f(y) - 1)) < 1e-6
    # the FV solver: 2nd order on a graded grid (smooth map y = L s^1.5)
    errs, hs = [], []
    for n in (101, 201, 401):
        yn = L * np.linspace(0, 1, n) ** 1.5
        errs.append(np.max(np.abs(solve_fd(pr, yn).gdot / f(yn) - 1)))
        hs.append(L / n)
    assert 1.8 < np.polyfit(np.log(hs), np.log(errs), 1)[0] < 2.2, errs


@pytest.mark.parametrize("wall", [WallCondition("rate", 20.0), WallCondition("flux"), WallCondition("flux", 1000.0)])
def test_poiseuille_constant_ell(wall):
    Hp, k, yc, ell = 0.06, 3000.0, 0.01, 0.003
    pr = Problem1D((0, Hp), lambda y: k * np.maximum(np.abs(y - Hp / 2) - yc, 0), constant(ell),
                   wall, wall)
    y = np.sort(np.concatenate([np.linspace(0, Hp, 201), [Hp / 2 - yc, Hp / 2 + yc]]))
    exact = an.poiseuille(y, Hp, k, yc, ell, wall)
    assert np.max(np.abs(solve_reference(pr, y, tol=1e-8).gdot - exact)) < 1e-6 * np.max(exact)
    # FV on 1201 uniform nodes: the kink of gdot_b (between nodes) costs O(h^2) too;
    # observed 2-8e-5 relative, bound 3e-4.
    q = solve_fd(pr, np.linspace(0, Hp, 1201))
    assert np.max(np.abs(q.gdot - an.poiseuille(q.y, Hp, k, yc, ell, wall))) < 3e-4 * np.max(exact)


def paper_case(wall_factor):
    """The paper-like Poiseuille flow: H = 60 d, mu_wall = 0.5, linear law, ClusterLength(0.55).

    Returns the problem for wall rate = wall_factor * gdot_b(wall) (None: zero flux), the
    model and the flow.
    """
    d, P, rho = 1e-3, 1000.0, 2500.0
    G = 0.5 / (60 * d / 2)                                # d mu/dy for mu_wall = 0.5
    flow = Poiseuille(H=60 * d, P=P, g=G * P / (rho * 0.8), rho=rho, phi=0.8)
    model = NonlocalModel(Grain(d, rho), LinearLaw(0.266, 1.54), ClusterLength(0.55))
    k, yc = an.poiseuille_bulk(flow, model.law, model.grain)
    wall = WallCondition("flux") if wall_factor is None else WallCondition("rate", wall_factor * k * (flow.H / 2 - yc))
    return problem_from_model(model, flow, (0, flow.H), wall, wall), model, flow


@pytest.mark.parametrize("wall_factor", [1.0, None])
def test_paper_poiseuille_nonlinear(wall_factor):
    pr, model, flow = paper_case(wall_factor)
    Hp = flow.H
    p = solve_reference(pr, np.linspace(0, Hp, 301), tol=1e-7)
    gb = pr.gdot_b(p.y)
    t0 = float(model.grain.inertial_time(flow.P))
    assert np.min(p.gdot) > 0 and np.min(p.gdot) * t0 > 1e-5          # flowing branch, not jammed
    # independent check of the ODE on the returned C1 cubic: 3-point second difference
    # with h = 0.05 d (relative residual ~ h^2 g''''/12 / g ~ 1e-4), away from the kinks
    G, h = p.diagnostics["gdot_at"], 0.05 * model.grain.d
    yy = np.linspace(2 * h, Hp - 2 * h, 400)
    r = G(yy) - pr.gdot_b(yy) - C / pr.inv_ell2(G(yy), yy) * (G(yy + h) - 2 * G(yy) + G(yy - h)) / h**2
    kink = np.abs(np.abs(yy - Hp / 2) - model.law.mu0 / (2 * 0.5 / Hp)) < 3 * h
    # relative to the largest rate: O(h^2) stencil truncation plus the spline's O(tol)
    # error; measured 1.3e-5 (wall rate) and 3.6e-5 (zero flux), bound 2e-4.
    assert np.max(np.abs(r[~kink])) < 2e-4 * np.max(gb), np.max(np.abs(r[~kink])) / np.max(gb)
    # and agreement with the second method (FV, 2401 nodes, O(h^2)): measured 3e-7 and
    # 2e-5 relative, bound 2e-4
    q = solve_fd(pr, np.linspace(0, Hp, 2401))
    assert np.max(np.abs(q.gdot[::8] - p.gdot)) < 2e-4 * np.max(gb)
    if wall_factor is None:
        # integrating eq. 4 / ell^2 across the layer: Int (g - gdot_b)/ell^2 dy = 0
        inv = pr.inv_ell2(q.gdot, q.y)
        bal = np.trapezoid((q.gdot - pr.gdot_b(q.y)) * inv, q.y)
        assert abs(bal) < 1e-3 * np.trapezoid(np.abs(q.gdot - pr.gdot_b(q.y)) * inv, q.y)
    v = velocity(p.y, p.gdot, pr.sign)
    assert abs(v[-1]) < 1e-9 * np.max(v)       # symmetric: v(H) = v(0) (node on the centre line)


def test_jammed_root_is_refused():
    pr, _, _ = paper_case(None)
    y = np.linspace(0, pr.H, 101)
    with pytest.raises(RuntimeError, match="jammed root"):
        solve_reference(pr, y, guess=np.zeros_like(y))
    with pytest.raises(RuntimeError, match="jammed root"):
        solve_fd(pr, y, guess=np.zeros_like(y))


def test_failures_raise_with_diagnostics():
    pr = Problem1D((0, H), lambda y: np.full(np.shape(y), GB), constant(ELL / 50),
                   WallCondition("rate", 0.0), WallCondition("rate", 9.0))
    with pytest.raises(RuntimeError, match=r"solve_bvp failed .*max rms residual"):
        solve_reference(pr, np.linspace(0, H, 5), max_nodes=20)
    pr2, _, _ = paper_case(1.0)
    with pytest.raises(RuntimeError, match="residual history"):
        solve_fd(pr2, np.linspace(0, pr2.H, 101), maxiter=1)


def test_bad_input():
    pr = Problem1D((0, H), lambda y: np.full(np.shape(y), GB), constant(ELL))
    with pytest.raises(ValueError, match="strictly increasing, got y\\[1\\]"):
        solve_reference(pr, np.array([0, 0.02, 0.01, H]))
    with pytest.raises(ValueError, match="from wall to wall"):
        solve_fd(pr, np.linspace(0, H / 2, 11))
    with pytest.raises(ValueError, match="shape \\(n,\\)"):
        solve_reference(pr, np.zeros((3, 4)))
    with pytest.raises(ValueError, match="guess must have the shape"):
        solve_fd(pr, np.linspace(0, H, 11), guess=np.ones(3))
    with pytest.raises(ValueError, match="span must be"):
        Problem1D((H, 0), pr.gdot_b, pr.inv_ell2)
    with pytest.raises(TypeError, match="must be a WallCondition"):
        Problem1D((0, H), pr.gdot_b, pr.inv_ell2, left=("rate", 1.0))
