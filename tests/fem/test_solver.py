"""Solver behaviour beyond the convergence rates: exact cases, 2D = 1D, failures."""

import numpy as np
import pytest

from nonlocal_fem.model.flows import PlaneShear, Poiseuille
from nonlocal_fem.fem.forms import Flux, Robin, ShearRate
from nonlocal_fem.fem.mesh import interval, rectangle
from nonlocal_fem.fem.post import gather_dofs
from nonlocal_fem.model.rheology import ClusterLength, ConstantLength, Grain, LinearLaw, NonlocalModel, \
    ProfileLength, local_shear_rate
from nonlocal_fem.errors import ConvergenceError
from nonlocal_fem.fem.solve import Problem, SolverOptions, solve

GRAIN = Grain(d=1e-3, rho=2500.0)
H, P = 40e-3, 1000.0
CLUSTER = NonlocalModel(GRAIN, LinearLaw(), ClusterLength(A=0.55))
POIS = Poiseuille(H=H, P=P, g=7.0, rho=2500.0, phi=0.8)
WALLS = (ShearRate("bottom", 30.0), ShearRate("top", 30.0))


def test_uniform_shear_with_zero_flux_is_the_local_solution():
    """Analytic solution 1: zero-flux walls and uniform gdot_b give gdot = gdot_b, for the
    non-linear closure too (an exact discrete solution: to solver tolerance)."""
    flow = PlaneShear(mu=0.35, P=P)
    sol = solve(Problem(interval(H, 50), CLUSTER, flow, (Flux("bottom"), Flux("top"))))
    gb = local_shear_rate(CLUSTER.law, GRAIN, 0.35, P)
    assert np.allclose(sol.gdot.x.array, gb, rtol=1e-9)
    # untagged boundaries default to zero flux: the same result with no bcs at all
    sol2 = solve(Problem(interval(H, 50), CLUSTER, flow))
    assert np.allclose(sol2.gdot.x.array, gb, rtol=1e-9)


def test_robin_with_large_alpha_tends_to_dirichlet():
    """n.grad g = alpha (g_w - g) with constant ell (lam^2 = ell^2/24, H = 49 lam): the
    wall value is g(0) = (gb + alpha lam g_w)/(1 + alpha lam), so the gap to the Dirichlet
    solution is (gb - g_w)/(1 + alpha lam) -> 0 as alpha -> infinity."""
    flow, model = PlaneShear(mu=0.35, P=P), NonlocalModel(GRAIN, LinearLaw(), ConstantLength(4e-3))
    dom = interval(H, 200)
    ref = solve(Problem(dom, model, flow, (ShearRate("bottom", 2.0), ShearRate("top", 2.0))))
    gb = local_shear_rate(model.law, GRAIN, 0.35, P)
    lam = 4e-3 / np.sqrt(24)
    for alpha in (1e3, 1e4, 1e5):
        sol = solve(Problem(dom, model, flow, (Robin("bottom", alpha, 2.0), Robin("top", alpha, 2.0))))
        gap = np.abs(sol.gdot.x.array - ref.gdot.x.array).max()
        # 2 % : the P1 discretisation of the boundary layer (h = lam / 5)
        assert gap == pytest.approx((gb - 2.0) / (1 + alpha * lam), rel=0.02)


def test_profile_closure_equals_constant_closure_for_a_flat_profile():
    flow = PlaneShear(mu=0.35, P=P)
    dom = interval(H, 100)
    a = solve(Problem(dom, NonlocalModel(GRAIN, LinearLaw(), ConstantLength(4e-3)), flow, WALLS))
    prof = ProfileLength(s=np.array([0.0, H]), ell=np.array([4e-3, 4e-3]))
    b = solve(Problem(dom, NonlocalModel(GRAIN, LinearLaw(), prof), flow, WALLS))
    assert np.allclose(a.gdot.x.array, b.gdot.x.array, rtol=1e-10)


def _profile(sol):
    y, v = gather_dofs({"g": sol.gdot})
    return y, v["g"]


def test_channel_2d_reproduces_1d_exactly_on_quadrilaterals():
    """A 2D channel with no variation along x gives the 1D solution: to solver tolerance on
    quadrilaterals, where Q1 is the tensor product of the 1D P1 element."""
    ny = 80
    y1, g1 = _profile(solve(Problem(interval(H, ny), CLUSTER, POIS, WALLS)))
    sol2 = solve(Problem(rectangle(10e-3, H, 4, ny, cell="quadrilateral"), CLUSTER, POIS, WALLS))
    y2 = sol2.gdot.function_space.tabulate_dof_coordinates()[:, 1]
    assert np.abs(sol2.gdot.x.array - np.interp(y2, y1, g1)).max() < 1e-8 * g1.max()


def test_channel_2d_on_triangles_converges_to_the_1d_solution():
    """On triangles the 2D field differs from 1D by the discretisation error only: its
    max-norm distance to a fine 1D reference falls at second order (measured 1.7-1.8
    over 40-160 cells, pre-asymptotic near the wall layers) and is < 1.5 % at ny = 160."""
    yf, gf = _profile(solve(Problem(interval(H, 2560), CLUSTER, POIS, WALLS)))
    ns, errs = (40, 80, 160), []
    for ny in ns:
        sol2 = solve(Problem(rectangle(10e-3, H, ny // 8, ny), CLUSTER, POIS, WALLS))
        y2 = sol2.gdot.function_space.tabulate_dof_coordinates()[:, 1]
        errs.append(np.abs(sol2.gdot.x.array - np.interp(y2, yf, gf)).max() / gf.max())
    rate = -np.polyfit(np.log(ns), np.log(errs), 1)[0]
    assert 1.5 < rate < 2.3 and errs[-1] < 0.015, (rate, errs)


def test_poiseuille_flux_walls_conserve_the_integral():
    """Analytic property 5: with zero-flux walls Int gdot = Int gdot_b (constant ell)."""
    model = NonlocalModel(GRAIN, LinearLaw(), ConstantLength(5e-3))
    sol = solve(Problem(interval(H, 400), model, POIS, (Flux("bottom"), Flux("top"))),
                SolverOptions(degree=2))
    y, v = gather_dofs({"g": sol.gdot, "gb": sol.gdot_b})
    from nonlocal_fem._dolfinx import MPI, dolfinx, ufl
    comm = sol.gdot.function_space.mesh.comm
    ig = comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(sol.gdot * ufl.dx)), MPI.SUM)
    # gdot_b is |y - H/2| - y_c clipped: integrate it exactly
    k = local_shear_rate(model.law, GRAIN, 1.0 + model.law.mu0, P) * (POIS.rho * POIS.phi * POIS.g / P)
    yc = model.law.mu0 * P / (POIS.rho * POIS.phi * POIS.g)
    igb = k * (H / 2 - yc) ** 2
    assert abs(ig - igb) / igb < 1e-8


def test_non_convergence_raises_with_history():
    opts = SolverOptions(max_it=1, continuation_steps=0)
    with pytest.raises(ConvergenceError, match="residual history") as exc:
        solve(Problem(interval(H, 100), CLUSTER, POIS, WALLS), opts)
    assert len(exc.value.history) == 2 and exc.value.reason <= 0


def test_continuation_rescues_a_hard_start():
    """Few Newton iterations per attempt: the direct attempt fails, the continuation in
    the closure (linear -> non-linear) converges to the same field as a plain solve."""
    ref = solve(Problem(interval(H, 200), CLUSTER, POIS, WALLS))
    sol = solve(Problem(interval(H, 200), CLUSTER, POIS, WALLS), SolverOptions(max_it=4))
    by_kind = {a["kind"]: a for a in sol.info["attempts"]}
    assert by_kind["nl_direct"]["reason"] <= 0 and "nl_cont1" in by_kind
    assert np.allclose(sol.gdot.x.array, ref.gdot.x.array, rtol=1e-7, atol=1e-9)


def test_stress_given_as_dolfinx_functions_and_callables():
    """A 2D stress field given as a DOLFINx Function (here mu on another, P2, space) and a
    callable pressure gives the same field as the flow's own NumPy stress."""
    from nonlocal_fem._dolfinx import dolfinx
    from nonlocal_fem.model.flows import StressField

    dom = rectangle(10e-3, H, 4, 40, cell="quadrilateral")
    ref = solve(Problem(dom, CLUSTER, POIS, WALLS))
    W = dolfinx.fem.functionspace(dom.mesh, ("Lagrange", 2))
    mu_f = dolfinx.fem.Function(W)
    mu_f.interpolate(lambda x: POIS.stress(x, 2)[0])
    for flow in (StressField(mu=mu_f, P=lambda x: np.full(x.shape[1], P)),
                 StressField(mu=mu_f, P=P), StressField(mu=lambda x: POIS.stress(x, 2)[0], P=P)):
        sol = solve(Problem(dom, CLUSTER, flow, WALLS))
        assert np.allclose(sol.gdot.x.array, ref.gdot.x.array, rtol=1e-9, atol=1e-9)
