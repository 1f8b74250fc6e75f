"""Local laws, their inverses and the closures (NumPy and UFL paths)."""

import numpy as np
import pytest

from nonlocal_fem.model.flows import Poiseuille
from nonlocal_fem.fem.forms import ShearRate
from nonlocal_fem.fem.mesh import interval
from nonlocal_fem.model.rheology import ClusterLength, Grain, JopLaw, LinearLaw, NonlocalModel
from nonlocal_fem.fem.solve import Problem, solve


@pytest.mark.parametrize("law", [LinearLaw(0.266, 1.54), JopLaw(0.3, 0.8, 0.3)])
def test_inverse_law_round_trip_and_yield(law):
    I = np.geomspace(1e-5, 1.0, 50)
    assert np.allclose(law.inertial_number(law.mu(I)), I, rtol=1e-12)
    below = np.linspace(0.0, law.yield_ratio, 5)
    assert np.all(law.inertial_number(below) == 0.0)  # no flow below yield


def test_ufl_and_numpy_closures_agree():
    """The UFL expression the solver uses equals the NumPy one at the same values."""
    from nonlocal_fem._dolfinx import dolfinx

    grain = Grain(1e-3, 2500.0)
    dom = interval(1.0, 8)
    V = dolfinx.fem.functionspace(dom.mesh, ("Lagrange", 1))
    g, t0 = dolfinx.fem.Function(V), dolfinx.fem.Function(V)
    g.x.array[:] = np.linspace(-1.0, 50.0, len(g.x.array))
    t0.x.array[:] = 1.6e-3
    for cl in (ClusterLength(0.55), ClusterLength(0.55, ell_max=5e-3)):
        out = dolfinx.fem.Function(V)
        out.interpolate(dolfinx.fem.Expression(cl.inv_ell2(g, t0, grain), V.element.interpolation_points))
        assert np.allclose(out.x.array, cl.inv_ell2(g.x.array, t0.x.array, grain), rtol=1e-12)
    law = JopLaw(0.3, 0.8, 0.3)
    mu = dolfinx.fem.Function(V)
    mu.x.array[:] = np.linspace(0.0, 0.7, len(mu.x.array))
    out = dolfinx.fem.Function(V)
    out.interpolate(dolfinx.fem.Expression(law.inertial_number(mu), V.element.interpolation_points))
    assert np.allclose(out.x.array, law.inertial_number(mu.x.array), rtol=1e-9)


def test_cluster_cap_bounds_ell_and_reduces_creep_in_the_plug():
    """ell_max caps the cluster size in the plug; a capped (smaller) ell means weaker
    non-local coupling, so less creep on the centre line than without the cap."""
    H = 60e-3
    flow = Poiseuille(H=H, P=1000.0, g=8.0, rho=2500.0)
    bcs = [ShearRate("bottom", 40.0), ShearRate("top", 40.0)]
    free = solve(Problem(interval(H, 600), NonlocalModel(closure=ClusterLength(0.55)), flow, bcs)).profile()
    cap = 10e-3
    capped = solve(Problem(interval(H, 600), NonlocalModel(closure=ClusterLength(0.55, ell_max=cap)),
                           flow, bcs)).profile()
    assert free["cluster_size"].max() > 2 * cap
    assert capped["cluster_size"].max() <= cap * (1 + 1e-9)
    mid = len(free["y"]) // 2
    assert capped["shear_rate"][mid] < 0.5 * free["shear_rate"][mid]


@pytest.mark.parametrize("law", [LinearLaw(), JopLaw()], ids=["linear", "jop"])
def test_laws_are_local_laws_whose_excess_is_mu_above_yield(law):
    from nonlocal_fem.model.rheology import LocalLaw
    assert isinstance(law, LocalLaw)
    I = np.array([0.0, 1e-3, 0.05, 0.3, 2.0])
    assert np.allclose(law.excess(I), law.mu(I) - law.yield_ratio, rtol=1e-13, atol=0.0)
    assert np.allclose(law.inertial_number(law.yield_ratio + law.excess(I)), I, rtol=1e-12)


def test_flows_are_stress_sources():
    from nonlocal_fem.model.flows import Annular, Incline, PlaneShear, Poiseuille, StressSource
    flows = [PlaneShear(0.3, 1000.0), Poiseuille(H=0.04, P=1000.0, g=7.0, rho=2500.0),
             Incline(angle_deg=25.0, h=0.02), Annular(mu_in=0.4, R_in=0.01, P=1e3)]
    assert all(isinstance(f, StressSource) for f in flows)
    assert [f.radial for f in flows] == [False, False, False, True]
