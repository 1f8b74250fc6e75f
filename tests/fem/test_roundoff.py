"""Range checks on computed fields accept and clip round-off, and refuse real violations
(nonlocal_fem.checks.clip_to_range and the checks that use it)."""

import numpy as np
import pytest

from nonlocal_fem.reference import analytic as an
from nonlocal_fem.checks import ROUNDOFF_TOL, clip_to_range
from nonlocal_fem.model.flows import Poiseuille, StressField
from nonlocal_fem.fem.forms import ShearRate
from nonlocal_fem.reference.integral import window_operator
from nonlocal_fem.fem.mesh import interval
from nonlocal_fem.reference.bvp import WallCondition
from nonlocal_fem.model.rheology import ClusterLength, Grain, LinearLaw, NonlocalModel
from nonlocal_fem.fem.solve import Problem, SolverOptions, solve

H, P = 40e-3, 1000.0
MODEL = NonlocalModel(Grain(d=1e-3, rho=2500.0), LinearLaw(), ClusterLength(A=0.55))
POIS = Poiseuille(H=H, P=P, g=7.0, rho=2500.0, phi=0.8)
WALLS = (ShearRate("bottom", 30.0), ShearRate("top", 30.0))


def _mu(x):
    return POIS.stress(x, 1)[0]


def _points(n=41):
    y = np.linspace(0.0, H, n)
    return np.vstack([y, 0 * y, 0 * y])


def test_roundoff_below_zero_is_accepted_and_clipped():
    v = np.array([-1e-18, 0.0, 3e-3, 1e-2, -2.2e-18])
    out = clip_to_range(v, "the stress ratio", lower=0.0)
    assert np.min(out) == 0.0 and np.array_equal(out[2:4], v[2:4])
    assert v[0] == -1e-18  # the input is not modified


@pytest.mark.parametrize("rel", [1e-6, 1e-10])
def test_a_violation_beyond_roundoff_is_refused_with_value_and_allowance(rel):
    v = np.array([-rel * 1e-2, 0.0, 1e-2])
    with pytest.raises(ValueError, match=r"the stress ratio must be >= 0, got -1e-(08|12) "
                                         r"\(the minimum\); allowed beyond the bound: 2.22e-13"):
        clip_to_range(v, "the stress ratio", lower=0.0)


def test_upper_bound_scale_and_special_values():
    # round-off is relative to the field's magnitude: here that of the bound H
    y = np.array([0.0, 0.5 * H, H * (1 + 1e-15)])
    assert clip_to_range(y, "y", lower=0.0, upper=H)[-1] == H
    with pytest.raises(ValueError, match=r"y must lie in \[0, 0.04\] m, got 0.04004 m"):
        clip_to_range(y * 1.001, "y", lower=0.0, upper=H, unit=" m")
    # inf within the bounds passes, NaN never does
    assert np.isinf(clip_to_range([1.0, np.inf], "ell", lower=0.0)[1])
    with pytest.raises(ValueError, match="ell must be >= 0, got 1 NaN"):
        clip_to_range([1.0, np.nan], "ell", lower=0.0)
    with pytest.raises(ValueError, match="tolerance .* got nan"):
        clip_to_range([1.0], "ell", lower=0.0, tol=np.nan)
    assert ROUNDOFF_TOL == pytest.approx(2.22e-13, rel=1e-3)


def test_collective_check_on_the_communicator_and_an_empty_part():
    from nonlocal_fem._dolfinx import MPI
    comm = MPI.COMM_WORLD
    out = clip_to_range(np.array([-1e-18, 1e-2]), "mu", lower=0.0, comm=comm)
    assert out[0] == 0.0
    # an empty local part (a rank without DOFs) passes
    assert clip_to_range(np.zeros(0), "mu", lower=0.0, comm=comm).size == 0


def test_solver_accepts_a_stress_ratio_with_roundoff_below_zero():
    """mu = |y - H/2| lowered by 1e-18 (negative on the centre line, as an interpolation
    leaves it) gives the Poiseuille solution: the shift is 1e-16 of mu's scale and below
    the yield ratio, where gdot_b = 0 either way."""
    dom = interval(H, 80)
    ref = solve(Problem(dom, MODEL, POIS, WALLS))
    flow = StressField(mu=lambda x: _mu(x) - 1e-18, P=P)
    assert np.min(flow.stress(_points(), 1)[0]) == 0.0
    sol = solve(Problem(dom, MODEL, flow, WALLS))
    assert np.min(sol.mu.x.array) == 0.0
    assert np.allclose(sol.gdot.x.array, ref.gdot.x.array, rtol=1e-12, atol=0)


def test_solver_accepts_a_dolfinx_stress_ratio_with_roundoff_below_zero():
    from nonlocal_fem._dolfinx import dolfinx
    dom = interval(H, 40)
    W = dolfinx.fem.functionspace(dom.mesh, ("Lagrange", 2))
    mu_f = dolfinx.fem.Function(W)
    mu_f.interpolate(_mu)
    centre = np.isclose(W.tabulate_dof_coordinates()[:, 0], H / 2, rtol=0, atol=1e-12 * H)
    assert centre.any()
    mu_f.x.array[centre] = -2.186e-18  # the value reported from an AMD EPYC machine
    sol = solve(Problem(dom, MODEL, StressField(mu=mu_f, P=P), WALLS))
    assert np.min(sol.mu.x.array) == 0.0


def test_solver_refuses_a_stress_ratio_negative_beyond_roundoff():
    shift = 1e-6 * POIS.mu_wall  # 1e-6 of mu's scale (its wall value)
    flow = StressField(mu=lambda x: _mu(x) - shift, P=P)
    with pytest.raises(ValueError, match=rf"StressField.mu \(the stress ratio\) must be >= 0, "
                                         rf"got {-shift:.6g} \(the minimum\); allowed beyond"):
        flow.stress(_points(), 1)
    with pytest.raises(ValueError, match=rf"the stress ratio must be >= 0, got {-shift:.6g} "
                                         r"\(the minimum\)"):
        solve(Problem(interval(H, 40), MODEL, flow, WALLS))


def test_negative_tol_must_be_a_number():
    with pytest.raises(ValueError, match="negative_tol must be a finite number in \\[0, 1\\), got nan"):
        SolverOptions(negative_tol=float("nan"))


def test_analytic_and_integral_accept_coordinates_and_lengths_with_roundoff():
    y = np.linspace(0.0, H, 9)
    g = an.exponential_creep(y - 1e-20, 1.0, 4e-3)
    assert np.isfinite(g).all() and g[0] == 1.0
    assert an.plane_shear(y * (1 + 1e-15), H, 1.0, 4e-3, WallCondition("flux"), WallCondition("flux"))[-1] == \
        pytest.approx(1.0, rel=1e-12)
    with pytest.raises(ValueError, match="distance from the wall"):
        an.exponential_creep(y - 1e-6 * H, 1.0, 4e-3)
    ell = np.full(y.shape, 4e-3)
    ell[3] = -1e-20
    W, s = window_operator(y, ell, WallCondition("rate", 1.0), WallCondition("rate", 1.0))
    ell[3] = 0.0
    W0, s0 = window_operator(y, ell, WallCondition("rate", 1.0), WallCondition("rate", 1.0))
    dense = lambda A: A.toarray() if hasattr(A, "toarray") else A  # noqa: E731
    assert np.array_equal(dense(W), dense(W0)) and np.array_equal(s, s0)
    ell[3] = -1e-6 * 4e-3
    with pytest.raises(ValueError, match="ell must be >= 0 m, got -4e-09 m"):
        window_operator(y, ell, WallCondition("rate", 1.0), WallCondition("rate", 1.0))
