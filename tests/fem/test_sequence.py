"""Nested iteration of the decoupled solver: ``solve(..., initial=)`` and
``solve_sequence`` reach the direct solve's field, with fewer Newton iterations on the
fine mesh; bad starts are refused before any solve; the mesh-to-mesh interpolation."""

import numpy as np
import pytest

from nonlocal_fem._dolfinx import dolfinx
from nonlocal_fem.fem.forms import ShearRate
from nonlocal_fem.fem.mesh import interval, rectangle
from nonlocal_fem.fem.solve import Problem, SolverOptions, solve, solve_sequence
from nonlocal_fem.fem.transfer import interpolate
from nonlocal_fem.model.flows import Poiseuille
from nonlocal_fem.model.rheology import ClusterLength, Grain, LinearLaw, NonlocalModel

H = 40e-3
MODEL = NonlocalModel(Grain(d=1e-3, rho=2500.0), LinearLaw(), ClusterLength(A=0.55))
POIS = Poiseuille(H=H, P=1000.0, g=7.0, rho=2500.0, phi=0.8)
WALLS = (ShearRate("bottom", 30.0), ShearRate("top", 30.0))
WALLS_2D = WALLS + (ShearRate("left", 5.0),)  # a 2D field
CG = SolverOptions(linear_solver="cg-gamg")


def _gap(a, b) -> float:
    return float(np.max(np.abs(a.gdot.x.array - b.gdot.x.array)) / np.max(b.gdot.x.array))


def _fine_iterations(sol) -> int:
    return sol.info["sequence"][-1]["newton_iterations"]


def test_sequence_on_a_rectangle_reaches_the_direct_solution_in_fewer_iterations():
    """Meshes 2 and 1.5 times coarser first (the 4 times coarser one does not resolve
    ell: a negative root): the fine field is the direct solve's to the Newton tolerance
    (rtol 1e-10 of the load), and the fine mesh needs at most 4 Newton iterations where
    the direct solve needs more."""
    fine = rectangle(H / 2, H, 48, 96)
    direct = solve(Problem(fine, MODEL, POIS, WALLS_2D), CG)
    seq = solve_sequence([Problem(rectangle(H / 2, H, n, 2 * n), MODEL, POIS, WALLS_2D)
                          for n in (24, 32)] + [Problem(fine, MODEL, POIS, WALLS_2D)], CG)
    assert [lv["ndofs"] for lv in seq.info["sequence"]] == [1225, 2145, direct.info["ndofs"]]
    assert _gap(seq, direct) < 1e-8
    assert _fine_iterations(seq) <= 4 < direct.info["newton_iterations"]
    assert seq.info["attempts"][0]["kind"] == "nl_initial"
    assert seq.info["solve_seconds"] >= sum(lv["seconds"] for lv in seq.info["sequence"]) * 0.99


def test_sequence_on_an_interval_reaches_the_direct_solution_in_fewer_iterations():
    fine = interval(H, 800)
    direct = solve(Problem(fine, MODEL, POIS, WALLS))
    seq = solve_sequence([Problem(interval(H, n), MODEL, POIS, WALLS) for n in (100, 200, 400)]
                         + [Problem(fine, MODEL, POIS, WALLS)])
    assert _gap(seq, direct) < 1e-8
    assert _fine_iterations(seq) <= 4 < direct.info["newton_iterations"]
    # the profile of the fine mesh, not of a coarse one
    assert len(seq.profile()["y"]) == 801


def test_initial_on_the_same_mesh_converges_at_once():
    dom = interval(H, 200)
    ref = solve(Problem(dom, MODEL, POIS, WALLS))
    again = solve(Problem(dom, MODEL, POIS, WALLS), initial=ref)
    assert again.info["newton_iterations"] <= 1 and _gap(again, ref) < 1e-10


def test_non_finite_initial_is_refused():
    dom = interval(H, 100)
    bad = solve(Problem(dom, MODEL, POIS, WALLS))
    bad.gdot.x.array[3] = np.nan
    with pytest.raises(ValueError, match="initial solution is not finite"):
        solve(Problem(interval(H, 200), MODEL, POIS, WALLS), initial=bad)


def test_initial_on_a_mesh_that_does_not_cover_this_one_is_refused():
    short = solve(Problem(interval(H / 2, 100), MODEL, Poiseuille(H=H / 2, P=1000.0, g=7.0,
                                                                  rho=2500.0, phi=0.8), WALLS))
    with pytest.raises(ValueError, match="does not cover this problem's mesh"):
        solve(Problem(interval(H, 200), MODEL, POIS, WALLS), initial=short)


def test_initial_of_another_kind_is_refused():
    with pytest.raises(TypeError, match="initial must be a Solution"):
        solve(Problem(interval(H, 50), MODEL, POIS, WALLS), initial=np.ones(51))
    with pytest.raises(ValueError, match="at least one problem"):
        solve_sequence([])


@pytest.mark.parametrize("cell, degree", [("triangle", 1), ("triangle", 2),
                                          ("quadrilateral", 1)])
def test_interpolate_matches_dolfinx(cell, degree):
    """The fast path (affine simplices) and the fallback give DOLFINx's own
    interpolate_nonmatching values; a linear field is reproduced exactly."""
    coarse, fine = rectangle(1.0, 2.0, 5, 7, cell=cell).mesh, rectangle(1.0, 2.0, 9, 13).mesh
    Vc = dolfinx.fem.functionspace(coarse, ("Lagrange", degree))
    Vf = dolfinx.fem.functionspace(fine, ("Lagrange", degree))
    src = dolfinx.fem.Function(Vc)
    src.interpolate(lambda x: np.sin(3 * x[0]) + x[1] ** 2)
    ref = dolfinx.fem.Function(Vf)
    cells = np.arange(fine.topology.index_map(2).size_local, dtype=np.int32)
    ref.interpolate_nonmatching(src, cells, dolfinx.fem.create_interpolation_data(
        Vf, Vc, cells, padding=1e-10))
    assert np.allclose(interpolate(src, Vf), ref.x.array, atol=1e-12)
    src.interpolate(lambda x: 2 * x[0] - x[1])
    x = Vf.tabulate_dof_coordinates()
    assert np.allclose(interpolate(src, Vf), 2 * x[:, 0] - x[:, 1], atol=1e-12)
