"""The coupled anti-plane solver: momentum balance and eq. 4 solved together for the
velocity and the fluidity. The problem and its discretisation (:mod:`.problem`), the weak
forms (:mod:`.forms`), the starts (:mod:`.start`), the Newton stages, continuations and
mesh sequencing (:mod:`.solver`), the solution and its derived quantities (:mod:`.post`).
"""

from nonlocal_fem.coupled.post import AntiPlaneSolution, section_cut, \
    vertex_average, write_vtx
from nonlocal_fem.coupled.problem import AntiPlaneProblem, CoupledOptions, \
    HydrostaticPressure, PressureField, UniformPressure, Wall
from nonlocal_fem.coupled.solver import solve, solve_sequence

__all__ = ["Wall", "UniformPressure", "HydrostaticPressure", "PressureField",
           "AntiPlaneProblem", "CoupledOptions", "AntiPlaneSolution", "solve", "solve_sequence",
           "vertex_average", "write_vtx", "section_cut"]
