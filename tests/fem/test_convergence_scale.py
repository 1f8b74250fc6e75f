"""The decoupled solver's Newton tolerance is relative to the load of the problem (the
same on every mesh), and a mesh that does not resolve ell is reported."""

import warnings

import numpy as np
import pytest

from nonlocal_fem.model.flows import PlaneShear, Poiseuille
from nonlocal_fem.fem.forms import Flux, ShearRate
from nonlocal_fem.fem.mesh import interval, rectangle
from nonlocal_fem.model.rheology import ClusterLength, Grain, LinearLaw, NonlocalModel, local_shear_rate
from nonlocal_fem.fem.solve import MIN_DOFS_PER_ELL, Problem, ResolutionWarning, SolverOptions, solve

H, P = 0.06, 1000.0
MODEL = NonlocalModel(Grain(d=1e-3, rho=2500.0), LinearLaw(0.266, 1.54), ClusterLength(A=0.55))
POIS = Poiseuille(H=H, P=P, g=8.0, rho=2500.0, phi=0.8)   # the example: mu_wall = 0.48


def _centre_rate(sol):
    p = sol.profile()
    return float(np.interp(H / 2, p["y"], p["shear_rate"]))


@pytest.mark.parametrize("n", [20000, 60000])
def test_fine_mesh_and_stiff_walls_converge_in_the_plug(n):
    """Wall rate 1e5 1/s: the first residual (~ wall rate / h) is 1e9-1e10 times the
    plug's terms, so a tolerance relative to it stopped with a plug-centre rate of 0.263
    (n = 20000) and 0.490 1/s (n = 60000) where the converged rate is 0.1777. Relative to
    the load, the default rtol gives the rate of a solve run to its round-off floor
    (rtol = 1e-15 stops there) on the same mesh. Measured: the same iterate (n = 20000:
    15 iterations, both); 1e-6 allowed, while the iterate before the last is 7e-4 off."""
    bcs = (ShearRate("bottom", 1e5), ShearRate("top", 1e5))
    prob = Problem(interval(H, n), MODEL, POIS, bcs)
    sol = solve(prob)
    tight = solve(prob, SolverOptions(rtol=1e-15))
    assert _centre_rate(sol) == pytest.approx(_centre_rate(tight), rel=1e-6)
    assert sol.info["atol"] == pytest.approx(1e-10 * sol.info["load_norm"])


def test_the_load_scales_with_the_mesh_as_a_smooth_residual():
    """|L| is the norm of a vector of integrals over each row's support (~ h per row, n
    rows): ~ sqrt(h), as the residual of a smooth error, so rtol |L| asks the same
    accuracy on every mesh (the first residual, dominated by the wall rows ~ gdot_w/h,
    does not). 4x the cells: |L| / 2, to the quadrature of the P1 source (1 %)."""
    walls = (ShearRate("bottom", 40.0), ShearRate("top", 40.0))
    coarse, fine = (solve(Problem(interval(H, n), MODEL, POIS, walls)) for n in (1000, 4000))
    assert fine.info["load_norm"] / coarse.info["load_norm"] == pytest.approx(0.5, rel=0.01)


def test_rtol_is_not_relative_to_the_first_residual():
    """A start that is already the solution (uniform shear, zero flux: gdot = gdot_b is
    exact) stops at once; the tolerance does not shrink with the initial residual."""
    flow = PlaneShear(mu=0.35, P=P)
    sol = solve(Problem(interval(H, 50), MODEL, flow, (Flux("bottom"), Flux("top"))))
    assert sol.info["newton_iterations"] <= 1
    gb = local_shear_rate(MODEL.law, MODEL.grain, 0.35, P)
    assert np.allclose(sol.gdot.x.array, gb, rtol=1e-12)


@pytest.mark.parametrize("n", [2, 16])
def test_a_mesh_that_does_not_resolve_ell_warns(n):
    """n = 2 and 16 cells across 60 grains: h = 13.7 and 2.3 ell at the walls, L2 errors
    82 % and 22 % against a 20000-cell solve (measured)."""
    walls = (ShearRate("bottom", 40.0), ShearRate("top", 40.0))
    with pytest.warns(ResolutionWarning, match=r"does not resolve the cluster size: [0-9.]+ DOF "
                                               r"intervals per smallest ell .*need >= 2"):
        sol = solve(Problem(interval(H, n), MODEL, POIS, walls))
    assert sol.info["dofs_per_ell"] < MIN_DOFS_PER_ELL


def test_resolved_meshes_do_not_warn():
    """600 cells (h = ell_min/15; 0.08 % L2 error at 512 cells) in 1D, and a 2D channel
    whose cells are long along the flow but resolve ell across it (h_y = ell_min/3.6),
    and a coarse mesh where gdot = gdot_b exactly (no non-local correction to resolve)."""
    walls = (ShearRate("bottom", 40.0), ShearRate("top", 40.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error", ResolutionWarning)
        sol = solve(Problem(interval(H, 600), MODEL, POIS, walls))
        assert sol.info["dofs_per_ell"] > 10
        sol2 = solve(Problem(rectangle(H, H, 4, 220, cell="quadrilateral"), MODEL, POIS, walls))
        assert MIN_DOFS_PER_ELL < sol2.info["dofs_per_ell"] < 10
        flow = PlaneShear(mu=0.35, P=P)
        solve(Problem(interval(H, 2), MODEL, flow, (Flux("bottom"), Flux("top"))))
    # the same 2D channel with 60 cells across: warned
    with pytest.warns(ResolutionWarning):
        solve(Problem(rectangle(H, H, 4, 60, cell="quadrilateral"), MODEL, POIS, walls))
