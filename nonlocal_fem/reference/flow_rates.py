"""Flow rates [m^3/s] of the coupled anti-plane solver before the work on its performance
(issue 19), the one record that its reference-flow-rate test
(``tests/coupled/test_reference_flow_rates.py``) and its benchmark
(``benchmarks/bench_coupled.py``) compare the present solver with.

Computed with the code at commit c7b015a (``git archive c7b015a``), default
``CoupledOptions``, 1 rank: ``solve(case.problems()[-1], case.options)`` for each example
case file of ``nonlocal_fem/app/examples``; ``solve`` of the benchmark's square duct
(20 mm a side, n x n crossed cells, no-slip walls with a wall shear rate of 20 1/s, body
force 70,000 N/m^3, pressure 1000 Pa, linear law, cluster closure A = 0.55) on n = 16 and
29 cells a side (3,203 and 10,327 DOFs); ``solve`` of the user-style V-shaped chute on
the example mesh ``meshes/v_chute.geo`` (1,709 DOFs; Jop law, slope 24 degrees,
hydrostatic pressure with 5 Pa at the surface). The issue asks for the same flow rates
to 1e-3 (:data:`RTOL`).
"""

__all__ = ["RTOL", "CASE_FLOW_RATES", "DUCT_FLOW_RATES", "V_CHUTE_FLOW_RATE"]

RTOL = 1e-3  # issue 19: the same flow rates as before to 1e-3, relative

# the example case files, by name
CASE_FLOW_RATES = {"duct": 2.0319522127055096e-05, "chute": 6.45908906748482e-05,
                   "trapezoid": 3.0214027813801574e-05}
# the benchmark's square duct, by the number of cells a side
DUCT_FLOW_RATES = {16: 2.002014630386589e-05, 29: 2.0957112752196305e-05}
# the V-shaped chute on the example mesh (1,709 DOFs)
V_CHUTE_FLOW_RATE = 1.7037520657982107e-05
