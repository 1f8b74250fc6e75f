"""The FEM solver against the closed forms of docs/theory.md ("Analytic solutions") and against an
independent scipy solver (solve_bvp) with the non-linear closure.

Tolerances are tied to the mesh: each comparison fits the error against the cell size
and requires second order (P1) before comparing the finest error with a bound."""

import numpy as np
import pytest

from nonlocal_fem.reference import analytic
from nonlocal_fem.model.flows import PlaneShear, Poiseuille
from nonlocal_fem.fem.forms import Flux, ShearRate
from nonlocal_fem.fem.mesh import interval
from nonlocal_fem.reference.bvp import WallCondition, problem_from_model, solve_reference
from nonlocal_fem.model.rheology import ClusterLength, ConstantLength, Grain, LinearLaw, NonlocalModel, \
    local_shear_rate
from nonlocal_fem.fem.solve import Problem, SolverOptions, solve

GRAIN = Grain(d=1e-3, rho=2500.0)
P = 1000.0
T0 = GRAIN.inertial_time(P)
LAW = LinearLaw()


def fem_errors(make_problem, exact, ns, degree=1):
    """Max-norm errors (relative to max |exact|) of P-degree solves on n cells."""
    errs = []
    for n in ns:
        pr = solve(make_problem(n), SolverOptions(degree=degree)).profile()
        ex = exact(pr["y"])
        errs.append(np.abs(pr["shear_rate"] - ex).max() / np.abs(ex).max())
    return np.array(errs)


def assert_second_order(ns, errs, bound):
    rate = -np.polyfit(np.log(ns), np.log(errs), 1)[0]
    assert 1.8 < rate < 2.3, (rate, errs)  # max norm of P1 nodal values: h^2
    assert errs[-1] < bound, errs


def test_plane_shear_two_wall_rates():
    """Solution 2 with different rates at the walls (cosh/sinh), constant ell."""
    H, ell, mu = 30e-3, 4e-3, 0.33
    model = NonlocalModel(GRAIN, LAW, ConstantLength(ell))
    gb = local_shear_rate(LAW, GRAIN, mu, P)
    bcs = (ShearRate("bottom", 2.0), ShearRate("top", 60.0))
    ns = [100, 200, 400]
    errs = fem_errors(lambda n: Problem(interval(H, n), model, PlaneShear(mu, P), bcs),
                      lambda y: analytic.plane_shear(y, H, gb, ell, WallCondition("rate", 2.0),
                                                     WallCondition("rate", 60.0)), ns)
    assert_second_order(ns, errs, 2e-4)


def test_exponential_creep_below_yield():
    """Solution 3: mu < mu0 (gdot_b = 0), constant ell, a driven wall at y = 0; H = 150
    lam so the far wall (zero flux) is invisible (exp(-150))."""
    ell = 1e-3
    lam = ell / np.sqrt(24)
    H = 150 * lam
    model = NonlocalModel(GRAIN, LAW, ConstantLength(ell))
    ns = [200, 400, 800]
    errs = fem_errors(lambda n: Problem(interval(H, n), model, PlaneShear(0.2, P),
                                        (ShearRate("bottom", 10.0), Flux("top"))),
                      lambda y: analytic.exponential_creep(y, 10.0, ell), ns)
    assert_second_order(ns, errs, 1e-3)


def test_power_law_creep_of_the_nonlinear_closure():
    """Solution 4: below yield, ell = A d/sqrt(I): I = A^2 d^2/(4 (y + y0)^2) exactly,
    a power-law (not exponential) decay; the far wall gets the exact value."""
    A, H, gw = 0.55, 40e-3, 50.0
    model = NonlocalModel(GRAIN, LAW, ClusterLength(A))
    exact = lambda y: analytic.power_law_creep(y, gw, T0, A, GRAIN.d)  # noqa: E731
    g_top = float(exact(np.array([H]))[0])
    ns = [200, 400, 800]
    errs = fem_errors(lambda n: Problem(interval(H, n), model, PlaneShear(0.1, P),
                                        (ShearRate("bottom", gw), ShearRate("top", g_top))),
                      exact, ns)
    assert_second_order(ns, errs, 1e-3)
    # and it is a power law: the exponential of the wall's decay length is far off
    pr = solve(Problem(interval(H, 800), model, PlaneShear(0.1, P),
                       (ShearRate("bottom", gw), ShearRate("top", g_top)))).profile()
    assert pr["shear_rate"][-1] / gw > 1e3 * np.exp(-H / (A * GRAIN.d / np.sqrt(gw * T0) / np.sqrt(24)))


@pytest.mark.parametrize("wall", [WallCondition("rate", 20.0), WallCondition("flux", 0.0)], ids=["rate", "flux"])
def test_poiseuille_constant_ell(wall):
    """Solution 5: plug C cosh, sheared zone k s + D1 cosh + D2 sinh, both wall kinds.
    g is chosen to put the yield points (kinks of gdot_b) at y_c = 12 mm from the centre,
    on a node of every mesh: a kink between nodes makes the error irregular in h."""
    H, ell = 40e-3, 5e-3
    flow = Poiseuille(H=H, P=P, g=LAW.mu0 * P / (12e-3 * 2500.0 * 0.8), rho=2500.0, phi=0.8)
    model = NonlocalModel(GRAIN, LAW, ConstantLength(ell))
    k, yc = analytic.poiseuille_bulk(flow, LAW, GRAIN)
    bc = (lambda w: ShearRate(w, 20.0)) if wall.kind == "rate" else (lambda w: Flux(w))
    ns = [100, 200, 400]
    errs = fem_errors(lambda n: Problem(interval(H, n), model, flow, (bc("bottom"), bc("top"))),
                      lambda y: analytic.poiseuille(y, H, k, yc, ell, wall), ns)
    assert abs(analytic.poiseuille_bulk(flow, LAW, GRAIN)[1] - 12e-3) < 1e-12
    assert_second_order(ns, errs, 3e-4)  # measured 1.6e-4 (rate), 400 cells


def test_poiseuille_nonlinear_closure_against_solve_bvp():
    """Independent check of eq. 4 with the non-linear closure: scipy's solve_bvp on the
    same Poiseuille case; the FEM error falls at second order towards it."""
    H = 60e-3
    flow = Poiseuille(H=H, P=P, g=8.0, rho=2500.0, phi=0.8)
    model = NonlocalModel(GRAIN, LAW, ClusterLength(0.55))
    k, yc = analytic.poiseuille_bulk(flow, LAW, GRAIN)
    y0 = np.union1d(np.linspace(0, H, 601), [H / 2 - yc, H / 2 + yc])
    ref = solve_reference(problem_from_model(model, flow, (0.0, H), WallCondition("rate", 40.0),
                                             WallCondition("rate", 40.0)), y0, tol=1e-8)
    exact = ref.diagnostics["gdot_at"]
    ns = [150, 300, 600]
    errs = fem_errors(lambda n: Problem(interval(H, n), model, flow,
                                        (ShearRate("bottom", 40.0), ShearRate("top", 40.0))),
                      exact, ns)
    assert_second_order(ns, errs, 2e-3)
    # P2 on the finest mesh: much closer still
    err2 = fem_errors(lambda n: Problem(interval(H, n), model, flow,
                                        (ShearRate("bottom", 40.0), ShearRate("top", 40.0))),
                      exact, [600], degree=2)[0]
    assert err2 < errs[-1] / 5, (err2, errs)
