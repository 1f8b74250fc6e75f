"""User meshes: gmsh (.msh and .geo) and XDMF, boundaries by physical name or tag.

The 2D annulus (gmsh) with the annular stress field must reproduce the 1D axisymmetric
solution (a different operator: (1/r)(r g')' on an interval), and converge to it."""

import numpy as np
import pytest

from nonlocal_fem._dolfinx import MPI, dolfinx
from nonlocal_fem.model.flows import Annular
from nonlocal_fem.fem.forms import Flux, ShearRate
from nonlocal_fem.fem.mesh import interval, read_gmsh, read_xdmf, write_annulus
from nonlocal_fem.fem.post import sample
from nonlocal_fem.model.rheology import ClusterLength, Grain, LinearLaw, NonlocalModel
from nonlocal_fem.fem.solve import Problem, SolverOptions, solve

MODEL = NonlocalModel(Grain(1e-3, 2500.0), LinearLaw(), ClusterLength(0.55))
R_IN, R_OUT = 0.05, 0.08
FLOW = Annular(mu_in=0.4, R_in=R_IN, P=1000.0)


@pytest.fixture(scope="module")
def radial_1d():
    sol = solve(Problem(interval(R_OUT - R_IN, 3000, y0=R_IN), MODEL, FLOW,
                        [ShearRate("bottom", 20.0), Flux("top")]))
    return sol.profile()


def test_annulus_from_gmsh_matches_axisymmetric_1d(tmp_path, radial_1d):
    r = np.linspace(R_IN + 2e-3, R_OUT - 1e-3, 15)
    pts = np.zeros((len(r), 3))
    pts[:, 0], pts[:, 1] = r * np.cos(0.7), r * np.sin(0.7)
    g1 = np.interp(r, radial_1d["y"], radial_1d["shear_rate"])
    errs = []
    for h in (4e-3, 2e-3, 1e-3):
        dom = read_gmsh(write_annulus(tmp_path / f"ann{h}.msh", R_IN, R_OUT, h))
        assert dom.names == {"inner": 1, "outer": 2}
        sol = solve(Problem(dom, MODEL, FLOW, [ShearRate("inner", 20.0), Flux("outer")]),
                    SolverOptions(degree=2))
        errs.append(np.abs(sample(sol.gdot, pts) - g1).max() / g1.max())
    # P2 on a polygonal approximation of the circles: second order in h at least (the
    # wall layer, of width ell ~ 2 d, is barely resolved at h = 4 d: measured errors 8, 1.8, 0.11 %, fitted rate 3.1)
    rate = np.polyfit(np.log([4, 2, 1]), np.log(errs), 1)[0]
    assert rate > 1.8 and errs[-1] < 3e-3, (rate, errs)


def test_geo_script_and_xdmf_give_the_same_solution(tmp_path):
    geo = tmp_path / "strip.geo"
    geo.write_text("""
Point(1) = {0, 0, 0, 2e-3}; Point(2) = {0.01, 0, 0, 2e-3};
Point(3) = {0.01, 0.03, 0, 2e-3}; Point(4) = {0, 0.03, 0, 2e-3};
Line(1) = {1, 2}; Line(2) = {2, 3}; Line(3) = {3, 4}; Line(4) = {4, 1};
Curve Loop(1) = {1, 2, 3, 4}; Plane Surface(1) = {1};
Physical Curve("floor", 11) = {1}; Physical Curve("lid", 12) = {3};
Physical Curve(13) = {2, 4};
Physical Surface("grains", 1) = {1};
""")
    dom = read_gmsh(geo)
    assert dom.names == {"floor": 11, "lid": 12} and dom.tag(13) == 13
    from nonlocal_fem.model.flows import PlaneShear
    bcs = [ShearRate("floor", 2.0), ShearRate(12, 2.0), Flux(13)]
    a = solve(Problem(dom, MODEL, PlaneShear(0.35, 1000.0), bcs))
    path = tmp_path / "strip.xdmf"
    with dolfinx.io.XDMFFile(MPI.COMM_WORLD, str(path), "w") as f:
        f.write_mesh(dom.mesh)
        dom.facet_tags.name = "facets"
        f.write_meshtags(dom.facet_tags, dom.mesh.geometry)
    dom2 = read_xdmf(path, names={"floor": 11, "lid": 12})
    b = solve(Problem(dom2, MODEL, PlaneShear(0.35, 1000.0), bcs))
    pts = np.array([[0.005, y, 0.0] for y in np.linspace(1e-3, 0.029, 9)])
    ga, gb = sample(a.gdot, pts), sample(b.gdot, pts)
    assert np.allclose(ga, gb, rtol=1e-10)
    assert ga.min() < 0.7 * ga.max()  # the wall data shape the field (not uniform)
    with pytest.raises(ValueError, match=r"boundary 'lid' does not exist .* 11, 12, 13"):
        Problem(read_xdmf(path), MODEL, PlaneShear(0.35, 1000.0), [ShearRate("lid", 1.0)])


def test_gmsh_mesh_without_boundary_groups(tmp_path):
    geo = tmp_path / "bare.geo"
    geo.write_text("Point(1) = {0,0,0,0.2}; Point(2) = {1,0,0,0.2}; Point(3) = {0,1,0,0.2};\n"
                   "Line(1) = {1,2}; Line(2) = {2,3}; Line(3) = {3,1};\n"
                   "Curve Loop(1) = {1,2,3}; Plane Surface(1) = {1}; Physical Surface(1) = {1};\n")
    with pytest.raises(ValueError, match="no physical group of boundary facets"):
        read_gmsh(geo)


def test_xdmf_reader_refuses_other_files_and_names_them(tmp_path):
    """A non-XDMF file, an XDMF whose HDF5 file is gone, a wrong mesh name: ValueError
    naming the file (the case layer turns it into a CaseError), not a reader traceback."""
    geo = tmp_path / "strip.geo"
    geo.write_text("Point(1) = {0, 0, 0, 1};\n")
    with pytest.raises(ValueError, match=r"could not read XDMF mesh '.*strip.geo': not an XDMF file"):
        read_xdmf(geo)
    path = tmp_path / "m.xdmf"
    with dolfinx.io.XDMFFile(MPI.COMM_WORLD, str(path), "w") as f:
        f.write_mesh(interval(1.0, 4).mesh)
    with pytest.raises(ValueError, match=r"could not read XDMF mesh '.*m.xdmf' \(mesh_name = "
                                         r"'nope', facet_name = None\)"):
        read_xdmf(path, mesh_name="nope", facet_name=None)
    with pytest.raises(ValueError, match=r"names: 'floor' = 1.5: boundary names map to integer tags"):
        read_xdmf(path, facet_name=None, names={"floor": 1.5})
    (tmp_path / "m.h5").unlink()
    with pytest.raises(ValueError, match=r"could not read XDMF mesh '.*m.xdmf'"):
        read_xdmf(path, facet_name=None)


def test_gmsh_reads_are_quiet(tmp_path, capfd):
    """Neither a .msh file nor a .geo script prints gmsh's Info lines (to the terminal,
    fd 1 and 2: gmsh writes there directly, past Python's streams)."""
    msh = write_annulus(tmp_path / "a.msh", R_IN, R_OUT, 4e-3)
    capfd.readouterr()
    dom = read_gmsh(msh)
    geo = tmp_path / "s.geo"
    geo.write_text('Point(1) = {0, 0, 0, 0.2}; Point(2) = {1, 0, 0, 0.2}; Point(3) = {1, 1, 0, 0.2};\n'
                   'Line(1) = {1, 2}; Line(2) = {2, 3}; Line(3) = {3, 1}; Curve Loop(1) = {1, 2, 3};\n'
                   'Plane Surface(1) = {1}; Physical Curve("edge", 1) = {1, 2, 3};\n'
                   'Physical Surface("inside", 1) = {1};\n')
    read_gmsh(geo)
    out, err = capfd.readouterr()
    assert set(dom.names) == {"inner", "outer"}
    assert "Info" not in out + err and "Reading" not in out + err
