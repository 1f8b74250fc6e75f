"""Bad input is rejected before any solve, with a message naming the value."""

import math
from pathlib import Path

import numpy as np
import pytest

from nonlocal_fem.app.case import parse_case
from nonlocal_fem.errors import CaseError
from nonlocal_fem.model.flows import Annular, Incline, PlaneShear, Poiseuille
from nonlocal_fem.fem.forms import Flux, Robin, ShearRate
from nonlocal_fem.fem.mesh import interval, read_gmsh, read_xdmf, rectangle
from nonlocal_fem.model.rheology import ClusterLength, ConstantLength, Grain, JopLaw, LinearLaw, \
    NonlocalModel, ProfileLength
from nonlocal_fem.fem.solve import Problem, SolverOptions, solve

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("make,match", [
    (lambda: Grain(d=0.0), r"Grain.d must be a finite number > 0, got 0.0"),
    (lambda: Grain(d=-1e-3), r"Grain.d .* got -0.001"),
    (lambda: Grain(rho=-1.0), r"Grain.rho .* got -1.0"),
    (lambda: LinearLaw(mu0=1.2), r"mu0 must lie in \(0, 1\), got 1.2"),
    (lambda: LinearLaw(mu0=0.0), r"mu0 must lie in \(0, 1\), got 0.0"),
    (lambda: LinearLaw(b=0.0), r"LinearLaw.b .* got 0.0"),
    (lambda: JopLaw(mu_s=0.4, mu_2=0.3), r"mu_2 must be > mu_s"),
    (lambda: ClusterLength(A=-0.5), r"ClusterLength.A .* got -0.5"),
    (lambda: ClusterLength(ell_max=0.0), r"ell_max .* got 0.0"),
    (lambda: ConstantLength(ell=-1.0), r"ConstantLength.ell .* got -1.0"),
    (lambda: ProfileLength(np.array([0.0, 1.0]), np.array([1.0, -1.0])), r"ell must be > 0"),
    (lambda: ProfileLength(np.array([1.0, 0.0]), np.array([1.0, 1.0])), r"strictly increasing"),
    (lambda: PlaneShear(mu=0.3, P=0.0), r"PlaneShear.P .* got 0.0"),
    (lambda: PlaneShear(mu=-0.3, P=1.0), r"PlaneShear.mu must be >= 0, got -0.3"),
    (lambda: Poiseuille(H=1.0, P=-5.0, g=1.0, rho=1.0), r"Poiseuille.P .* got -5.0"),
    (lambda: Incline(angle_deg=95.0, h=1.0), r"angle_deg must lie in \(0, 90\), got 95.0"),
    (lambda: Annular(mu_in=0.4, R_in=0.0, P=1.0), r"Annular.R_in"),
    (lambda: ShearRate("bottom", -1.0), r"must be >= 0 .* got -1.0"),
    (lambda: Robin("top", -1.0), r"alpha >= 0"),
    (lambda: SolverOptions(degree=4), r"degree must be 1, 2 or 3, got 4"),
    (lambda: SolverOptions(linear_solver="hypre"), r"got 'hypre'"),
    (lambda: interval(0.0, 10), r"H = 0.0 must be a finite length in \[1e-09, 1000\] m"),
    (lambda: interval(float("inf"), 10), r"H = inf must be a finite length"),
    (lambda: interval(1.0, 0), r"n = 0 must be an integer in \[1, 1e\+07\]"),
    (lambda: interval(1.0, 10**12), r"n = 1000000000000 must be an integer in \[1, 1e\+07\]"),
    (lambda: interval(1e-300, 10), r"H = 1e-300 must be a finite length"),
    (lambda: interval(1e-6, 10**6, y0=100.0), r"cells of 1e-12 m cannot be told apart at .* 100 m"),
    (lambda: interval(1.0, 10, y0=float("nan")), r"y0 = nan must be a finite coordinate"),
    (lambda: rectangle(1.0, 1.0, 4000, 4000), r"nx \* ny = 4000 \* 4000 gives 3.2e\+07"),
    (lambda: rectangle(1.0, 1.0, 4, 4, cell="hex"), r"cell must be one of .* got 'hex'"),
    (lambda: rectangle(1.0, 1.0, 4, 4, diagonal="cross"), r"diagonal must be one of .* got .cross."),
])
def test_parameters_are_validated(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_jop_inverse_rejects_stress_above_mu2():
    with pytest.raises(ValueError, match="reaches mu_2"):
        JopLaw(mu_s=0.3, mu_2=0.6).inertial_number(np.array([0.4, 0.7]))


def test_missing_and_unreadable_mesh_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.msh"):
        read_gmsh(tmp_path / "nope.msh")
    with pytest.raises(FileNotFoundError, match="nope.xdmf"):
        read_xdmf(tmp_path / "nope.xdmf")
    bad = tmp_path / "bad.msh"
    bad.write_text("this is not a mesh\n")
    with pytest.raises(ValueError, match="could not read gmsh mesh"):
        read_gmsh(bad)


def test_unknown_boundary_names_the_known_ones():
    with pytest.raises(ValueError, match=r"boundary 'wall' does not exist .* bottom, top"):
        Problem(interval(1.0, 10), NonlocalModel(), PlaneShear(0.3, 1000.0), [ShearRate("wall", 1.0)])
    with pytest.raises(ValueError, match=r"boundary 7 does not exist"):
        Problem(interval(1.0, 10), NonlocalModel(), PlaneShear(0.3, 1000.0), [Flux(7)])


def test_two_conditions_on_one_boundary():
    with pytest.raises(ValueError, match="two conditions"):
        Problem(interval(1.0, 10), NonlocalModel(), PlaneShear(0.3, 1000.0),
                [ShearRate("top", 1.0), Flux(2)])


def test_data_that_cannot_drive_flow():
    """Below yield with zero wall data the only solution is gdot = 0: refused up front."""
    prob = Problem(interval(0.02, 10), NonlocalModel(), PlaneShear(0.1, 1000.0),
                   [ShearRate("bottom", 0.0), Flux("top")])
    with pytest.raises(ValueError, match="nothing drives flow"):
        solve(prob)


GOOD = {
    "mesh": {"kind": "interval", "H": 0.02, "n": 20},
    "flow": {"kind": "plane-shear", "mu": 0.3, "P": 1000.0},
    "bc": [{"where": "bottom", "type": "shear_rate", "value": 1.0}],
}


def _with(table, **kv):
    data = {k: (dict(v) if isinstance(v, dict) else list(v)) for k, v in GOOD.items()}
    data.setdefault(table, {}).update(kv)
    return data


@pytest.mark.parametrize("data,match", [
    (_with("mesh", cels=10), r"\[mesh\]: unknown key 'cels' = 10; allowed keys: H, n, y0"),
    (_with("mesh", n=2.5), r"\[mesh\]: n = 2.5 has type float; allowed: int"),
    (_with("mesh", kind="cube"), r"\[mesh\]: kind = 'cube'; allowed: interval"),
    (_with("flow", mu="high"), r"\[flow\]: mu = 'high' has type str; allowed: float, int"),
    (_with("flow", P=-3.0), r"\[flow\]: P = -3.0 must be a number in \[1e-06, 1e\+10\] Pa"),
    (_with("material", d=0), r"\[material\]: d = 0 must be a number in \[1e-06, 1\] m$"),
    (_with("law", kind="linear", mu0=1.5), r"\[law\]: mu0 = 1.5 must be a number in \(0, 1\)"),
    (_with("closure", kind="cluster", A=True), r"\[closure\]: A = True has type bool"),
    (_with("solver", degre=2), r"\[solver\]: unknown key 'degre'"),
    (_with("output", vtk=True), r"\[output\]: vtk = True"),
    ({**GOOD, "meshh": {}}, r"unknown table\(s\) \['meshh'\]"),
    ({**GOOD, "bc": [{"where": "top", "type": "dirichlet", "value": 1.0}]},
     r"\[bc #1\]: type = 'dirichlet'; allowed: shear_rate, flux, robin"),
    ({**GOOD, "bc": [{"where": "top", "type": "shear_rate", "value": -1.0}]},
     r"\[bc #1\]: value = -1.0 must be a number in \[0, 1e\+06\] 1/s"),
])
def test_case_file_errors_name_key_value_and_allowed(data, match):
    with pytest.raises(CaseError, match=match):
        parse_case(data)


def test_good_case_parses():
    case = parse_case(GOOD)
    assert case.mesh_args == {"H": 0.02, "n": 20} and case.bcs[0].value == 1.0


POISEUILLE = {
    "mesh": {"kind": "interval", "H": 0.06, "n": 60},
    "flow": {"kind": "poiseuille", "H": 0.06, "P": 1000.0, "g": 8.0, "rho": 2500.0},
    "bc": [{"where": "bottom", "type": "shear_rate", "value": 40.0},
           {"where": "top", "type": "shear_rate", "value": 40.0}],
}


def _poiseuille(table, **kv):
    data = {k: (dict(v) if isinstance(v, dict) else [dict(b) for b in v])
            for k, v in POISEUILLE.items()}
    data.setdefault(table, {}).update(kv)
    return data


NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize("data,match", [
    # issue 15's silently accepted cases
    (_poiseuille("flow", wall_velocity=NAN), r"\[flow\]: wall_velocity = nan must be a number in "
                                             r"\[-1000, 1000\] m/s"),
    (_poiseuille("solver", negative_tol=NAN), r"\[solver\]: negative_tol = nan must be a number in "
                                              r"\[0, 1\)"),
    ({**POISEUILLE, "bc": [{"where": "bottom", "type": "flux", "value": INF}]},
     r"\[bc #1\]: value = inf must be a number in \[-1e\+09, 1e\+09\] 1/\(s m\)"),
    ({**POISEUILLE, "bc": [{"where": "top", "type": "robin", "alpha": NAN}]},
     r"\[bc #1\]: alpha = nan must be a number in \[0, 1e\+09\] 1/m"),
    (_poiseuille("flow", H=0.09), r"\[flow\]: H = 0.09, y0 = 0 put the walls at x = 0 and 0.09 m, "
                                  r"but the mesh \(\[mesh\] H = 0.06\) spans x in \[0, 0.06\] m"),
    (_poiseuille("flow", y0=1.0), r"\[flow\]: H = 0.06, y0 = 1 .*\(allowed: H = 0.06, y0 = 0\)"),
    (_poiseuille("material", d=1.0), r"\[material\]: d = 1 m is not much smaller than the domain "
                                     r"\(\[mesh\] H 0.06 m\): .* at least 10 grains across"),
    (_poiseuille("material", d=0.01), r"d <= 0.006 m"),
    # tracebacks before
    (_poiseuille("mesh", n=10**12), r"\[mesh\]: n = 1000000000000 must be an integer in \[1, 1e\+07\]"),
    (_poiseuille("mesh", H=INF), r"\[mesh\]: H = inf must be a finite length"),
    (_poiseuille("material", d=1e300), r"\[material\]: d = 1e\+300 must be a number in \[1e-06, 1\] m"),
    (_poiseuille("closure", kind="cluster", A=1e300), r"\[closure\]: A = 1e\+300 must be a number in"),
    ({**POISEUILLE, "mesh": {"kind": "interval", "n": 60}}, r"\[mesh\]: missing key H \(required: H, n\)"),
    ({**POISEUILLE, "mesh": 1.0}, r"\[mesh\] must be a table of keys, got mesh = 1.0"),
    (_poiseuille("law", kind=["linear"]), r"\[law\]: kind = \['linear'\]; allowed: linear, jop"),
    (_poiseuille("solver", petsc_options={"snes_type": "newtonlss"}),
     r"\[solver\]: petsc_options.snes_type = 'newtonlss' is not a PETSc snes_type; known: .*newtonls"),
    (_poiseuille("solver", petsc_options={"pc_type": "hypre2"}), r"is not a PETSc pc_type"),
    (_poiseuille("solver", petsc_options={"snes_atol": NAN}),
     r"\[solver\]: petsc_options.snes_atol = nan must be a number"),
    (_poiseuille("solver", max_it=10**9), r"max_it = 1000000000 must be an integer in \[1, 10000\]"),
    ({**POISEUILLE, "bc": [{"type": "flux", "value": 0.0}]}, r"\[bc #1\]: missing key where"),
    ({**POISEUILLE, "bc": [1.0]}, r"\[\[bc\]\] must be an array of tables"),
    (_poiseuille("law", kind="jop", mu_s=0.2, mu_2=0.45),  # mu_wall = 0.48 > mu_2
     r"\[law\]: mu_2 = 0.45, but the \[flow\] stress ratio reaches 0.48 on the domain"),
])
def test_numbers_are_finite_in_range_and_consistent(data, match):
    with pytest.raises(CaseError, match=match):
        parse_case(data)


def test_a_valid_extreme_is_kept():
    """The ranges are not tighter than physics: a 0.1 mm grain, a 100 kPa wall pressure,
    a moving wall."""
    case = parse_case(_poiseuille("flow", P=1e5, wall_velocity=-0.5) | {"material": {"d": 1e-4}})
    assert case.wall_velocity == -0.5 and case.flow.P == 1e5 and case.model.grain.d == 1e-4


def test_case_file_encoding_and_syntax_name_the_file(tmp_path):
    from nonlocal_fem.app.case import load_case
    good = (ROOT / "examples" / "plane_shear.toml").read_text()
    bad = tmp_path / "latin.toml"
    bad.write_bytes(("# grain size in µm\n" + good).encode("latin-1"))
    with pytest.raises(CaseError, match=r"case file '.*latin.toml' is not UTF-8 text \(byte 0xb5 "
                                        r"at offset 16\): save it as UTF-8"):
        load_case(bad)
    cut = tmp_path / "cut.toml"
    cut.write_text(good[:good.index("[flow]") + 3])
    with pytest.raises(CaseError, match=r"case file '.*cut.toml' is not valid TOML"):
        load_case(cut)
    with pytest.raises(CaseError, match=r"case file '.*' cannot be read"):
        load_case(tmp_path)
    wrong = tmp_path / "wrong.toml"
    wrong.write_text(good.replace("H = 0.04", "H = inf"))
    with pytest.raises(CaseError, match=r"case file '.*wrong.toml': \[mesh\]: H = inf"):
        load_case(wrong)


def test_mesh_files_checked_when_the_problem_is_built(tmp_path):
    """A read mesh: the file must be XDMF, the grain 10 times smaller than the mesh's
    bounding box, a Poiseuille channel's walls its sides; every [[bc]] names a boundary."""
    from nonlocal_fem.app.case import load_case
    geo = tmp_path / "strip.geo"  # 0.01 x 0.03 m, boundaries floor and lid
    geo.write_text("""
Point(1) = {0, 0, 0, 2e-3}; Point(2) = {0.01, 0, 0, 2e-3};
Point(3) = {0.01, 0.03, 0, 2e-3}; Point(4) = {0, 0.03, 0, 2e-3};
Line(1) = {1, 2}; Line(2) = {2, 3}; Line(3) = {3, 4}; Line(4) = {4, 1};
Curve Loop(1) = {1, 2, 3, 4}; Plane Surface(1) = {1};
Physical Curve("floor", 11) = {1}; Physical Curve("lid", 12) = {3};
Physical Surface("grains", 1) = {1};
""")

    def case(mesh="kind = 'gmsh'\npath = 'strip.geo'", d=1e-3, H=0.03, where="floor"):
        p = tmp_path / "c.toml"
        p.write_text(f"[mesh]\n{mesh}\n[material]\nd = {d}\n[flow]\nkind = 'poiseuille'\n"
                     f"H = {H}\nP = 1000.0\ng = 8.0\nrho = 2500.0\n[[bc]]\nwhere = '{where}'\n"
                     "type = 'shear_rate'\nvalue = 1.0\n")
        return load_case(p)

    case().problem()
    with pytest.raises(CaseError, match=r"\[material\]: d = 0.002 m is not much smaller than the "
                                        r"domain \(smallest side of its bounding box 0.01 m\)"):
        case(d=2e-3).problem()
    with pytest.raises(CaseError, match=r"\[flow\]: H = 0.02, .* the mesh '.*strip.geo' spans y in "
                                        r"\[0, 0.03\] m"):
        case(H=0.02).problem()
    with pytest.raises(CaseError, match=r"\[bc #1\]: where = 'wall': boundary 'wall' does not exist"):
        case(where="wall").problem()
    with pytest.raises(CaseError, match=r"\[mesh\] path: could not read XDMF mesh '.*strip.geo': not "
                                        r"an XDMF file"):
        case("kind = 'xdmf'\npath = 'strip.geo'").problem()
    with pytest.raises(CaseError, match=r"\[mesh\] path: mesh file '.*nope.msh' does not exist"):
        case("kind = 'gmsh'\npath = 'nope.msh'").problem()
    with pytest.raises(CaseError, match=r"\[mesh\]: path = 3 must name a mesh file"):
        case("kind = 'gmsh'\npath = 3")


@pytest.mark.parametrize("make", [
    lambda: ShearRate("bottom", math.inf), lambda: ShearRate("bottom", math.nan),
    lambda: Flux("bottom", math.inf), lambda: Robin("bottom", math.inf, 1.0),
    lambda: Robin("bottom", 1.0, math.nan), lambda: JopLaw(mu_2=math.inf)])
def test_api_objects_refuse_non_finite_values(make):
    with pytest.raises(ValueError, match="finite"):
        make()


@pytest.mark.parametrize("value,ok", [(0.1, True), (0.0, True), (-0.05, False), (NAN, False)])
def test_coupled_step_limit_is_checked(value, ok):
    """[solver] stress_ratio_step of an anti-plane case: kept when in [0, 10] (0: no limit),
    refused with its range otherwise, before any solve."""
    import tomllib
    examples = Path(__file__).parents[2] / "nonlocal_fem" / "app" / "examples"
    data = tomllib.loads((examples / "duct.toml").read_text())
    data.setdefault("solver", {})["stress_ratio_step"] = value
    if ok:
        assert parse_case(data, examples).options.stress_ratio_step == value
    else:
        with pytest.raises(CaseError, match=r"\[solver\]: stress_ratio_step = .* must be a number "
                                            r"in \[0, 10\]"):
            parse_case(data, examples)
