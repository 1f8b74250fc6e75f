"""The coupled solver's flow rates against the values of the solver before the work on
its performance (issue 19): the three anti-plane example cases, the benchmark's square
duct on two meshes and its user-style V-shaped chute (gmsh, Jop law, free surface).

The reference values (``nonlocal_fem.reference.flow_rates``, which says how they were
computed) are those of the code at commit c7b015a. The tolerance is the issue's, 1e-3
relative: the solver's Newton tolerance (rtol 1e-9) and regularisation are unchanged, so
any root of the same discrete problem agrees to far better; a different root or a
different discrete problem would not (the flow rate moves by 5 % from the 16- to the
29-cell duct).
"""

from pathlib import Path

import numpy as np
import pytest

from nonlocal_fem.coupled import AntiPlaneProblem, HydrostaticPressure, Wall, solve
from nonlocal_fem.fem.forms import Flux, ShearRate
from nonlocal_fem.fem.mesh import rectangle, read_gmsh
from nonlocal_fem.model.rheology import ClusterLength, Grain, JopLaw, LinearLaw, NonlocalModel
from nonlocal_fem.reference.flow_rates import CASE_FLOW_RATES, DUCT_FLOW_RATES, RTOL, \
    V_CHUTE_FLOW_RATE

EXAMPLES = Path(__file__).resolve().parents[2] / "nonlocal_fem" / "app" / "examples"

MODEL = NonlocalModel(Grain(1e-3, 2500.0), LinearLaw(), ClusterLength(0.55))
SIDES = ("left", "right", "bottom", "top")


def duct(n):
    """benchmarks/bench_coupled.py's square duct, n crossed cells a side."""
    dom = rectangle(20e-3, 20e-3, n, n, diagonal="crossed")
    return AntiPlaneProblem(dom, MODEL, 70000.0, 1000.0, walls=[Wall(s) for s in SIDES],
                            bcs=[ShearRate(s, 20.0) for s in SIDES])


@pytest.mark.parametrize("name", sorted(CASE_FLOW_RATES))
def test_example_case_flow_rate(name):
    from nonlocal_fem.app.case import load_case
    case = load_case(EXAMPLES / f"{name}.toml")
    sol = solve(case.problems()[-1], case.options)
    assert sol.info["flow_rate"] == pytest.approx(CASE_FLOW_RATES[name], rel=RTOL)


@pytest.mark.parametrize("n", sorted(DUCT_FLOW_RATES))
def test_benchmark_duct_flow_rate(n):
    assert solve(duct(n)).flow_rate() == pytest.approx(DUCT_FLOW_RATES[n], rel=RTOL)


def test_user_style_v_chute_flow_rate():
    """The benchmark's user-style section (Jop law, slope 24 degrees, hydrostatic pressure
    with 5 Pa at the surface): the example mesh ``meshes/v_chute.geo`` (cell size 1.2 mm)."""
    dom = read_gmsh(EXAMPLES / "meshes" / "v_chute.geo")
    model = NonlocalModel(Grain(1e-3, 2500.0), JopLaw(mu_s=0.266, mu_2=0.9, I0=0.4),
                          ClusterLength(0.55))
    weight = 14715.0  # rho phi g [N/m^3]
    problem = AntiPlaneProblem(dom, model, weight * np.sin(np.radians(24.0)),
                               HydrostaticPressure(weight * np.cos(np.radians(24.0)), 5.0),
                               walls=[Wall("walls")], free_surfaces=["surface"],
                               bcs=[Flux("surface", 0.0)])
    assert solve(problem).flow_rate() == pytest.approx(V_CHUTE_FLOW_RATE, rel=RTOL)
