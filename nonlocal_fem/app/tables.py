"""The tables of a case file: their names, the kinds of each table and the class or
builder a kind feeds, the ``[output]`` keys, and the
:class:`~nonlocal_fem.model.ranges.Range` every number is checked against.

:mod:`nonlocal_fem.app.case` validates a case against these, and
:mod:`nonlocal_fem.app.schema` describes them (the case-file reference, the templates,
the keys ``--set`` accepts); both import this module and neither needs the other's.
"""

from __future__ import annotations

import functools
from importlib import resources
from pathlib import Path

from nonlocal_fem.fem import forms, mesh
from nonlocal_fem.model import flows, rheology
from nonlocal_fem.model.ranges import Range

__all__ = ["BCS", "CLOSURES", "EXAMPLES", "FLOWS", "LAWS", "MESH_BUILDERS", "MESH_KINDS",
           "OUTPUT_KEYS", "OUTPUT_MEANING", "PARAMS_TABLES", "Range", "TABLES", "mesh_choices",
           "mesh_ranges", "ranges"]

EXAMPLES = Path(resources.files("nonlocal_fem.app") / "examples")
"""The example case files and meshes (package data; ``examples/`` in a clone)."""

TABLES = ("params", "mesh", "material", "law", "closure", "flow", "bc", "solver", "output")
MESH_BUILDERS = {"interval": mesh.interval, "rectangle": mesh.rectangle,
                 "gmsh": mesh.read_gmsh, "xdmf": mesh.read_xdmf}
MESH_KINDS = tuple(MESH_BUILDERS)
LAWS = {"linear": rheology.LinearLaw, "jop": rheology.JopLaw}
CLOSURES = {"cluster": rheology.ClusterLength, "constant": rheology.ConstantLength,
            "profile": rheology.ProfileLength}
FLOWS = {"plane-shear": flows.PlaneShear, "poiseuille": flows.Poiseuille,
         "incline": flows.Incline, "annular": flows.Annular, "uniform": flows.StressField}
BCS = {"shear_rate": forms.ShearRate, "flux": forms.Flux, "robin": forms.Robin}
OUTPUT_KEYS = {"vtx": True, "npz": True, "figure": True}
OUTPUT_MEANING = {"vtx": "write fields.bp (VTX, for ParaView)",
                  "npz": "write fields.npz (the fields at the DOFs, for Python: "
                         "nonlocal_fem.io.read_fields)",
                  "figure": "write a figure (profile.png in 1D, maps in 2D)"}
PARAMS_TABLES = ("material", "law", "closure")
"""The tables ``[params] from`` takes from a calibration's params.toml."""


# --- number ranges: every number a case sets is checked against one of these -------


def _open(lo, hi, unit=""):
    return Range(lo, hi, unit, lo_open=True)


# Physical bounds, wide enough for any laboratory or field granular flow, narrow enough
# that no product of them overflows (t0 = d sqrt(rho/P), I = gdot t0, ...).
PRESSURE = Range(1e-6, 1e10, "Pa")
DENSITY = Range(1.0, 1e5, "kg/m^3")
STRESS_RATIO = Range(0.0, 10.0)
ACCELERATION = _open(0.0, 1e4, "m/s^2")
FRACTION = _open(0.0, 1.0)
SHEAR_RATE = Range(0.0, 1e6, "1/s")
VELOCITY = Range(-1e3, 1e3, "m/s")
GRAIN_SIZE = Range(1e-6, 1.0, "m")
BODY_FORCE = Range(-1e7, 1e7, "N/m^3")
WINDOW = Range(1e-3, 1.0)          # the window factor c of eq. 4
RTOL = Range(1e-15, 1.0, hi_open=True)
ITERATIONS = Range(1, 10_000, integer=True)
STEPS = Range(0, 1000, integer=True)
NEG_TOL = Range(0.0, 1.0, hi_open=True)
MESH_SEQUENCE = _open(1.0, 100.0)  # a coarsening factor of [solver] mesh_sequence

SOLVER_RANGES = {"rtol": RTOL, "max_it": ITERATIONS, "continuation_steps": STEPS,
                 "negative_tol": NEG_TOL, "lu_max_dofs": Range(0, 10**9, integer=True),
                 "I_reg": Range(0.0, 1.0, lo_open=True, hi_open=True)}


@functools.lru_cache(maxsize=1)
def ranges() -> dict:
    """{target: {key: Range}}; the mesh builders check their own arguments (mesh.py),
    whose lengths and coordinates (:data:`~nonlocal_fem.fem.mesh.LENGTH`,
    :data:`~nonlocal_fem.fem.mesh.COORDINATE`) the other lengths share."""
    from nonlocal_fem import coupled
    from nonlocal_fem.fem.solve import SolverOptions
    LENGTH, COORDINATE = mesh.LENGTH, mesh.COORDINATE
    unit_open = Range(0.0, 1.0, lo_open=True, hi_open=True)
    return {
        rheology.Grain: {"d": GRAIN_SIZE, "rho": DENSITY},
        rheology.LinearLaw: {"mu0": unit_open, "b": Range(1e-3, 1e3)},
        rheology.JopLaw: {"mu_s": unit_open, "mu_2": _open(0.0, 10.0), "I0": Range(1e-6, 1e3)},
        rheology.ClusterLength: {"A": Range(1e-3, 100.0), "ell_max": LENGTH},
        rheology.ConstantLength: {"ell": LENGTH},
        rheology.ProfileLength: {"s": COORDINATE, "ell": LENGTH,
                                 "axis": Range(0, 2, integer=True)},
        flows.PlaneShear: {"mu": STRESS_RATIO, "P": PRESSURE},
        flows.Poiseuille: {"H": LENGTH, "P": PRESSURE, "g": ACCELERATION, "rho": DENSITY,
                           "phi": FRACTION, "y0": COORDINATE},
        flows.Incline: {"angle_deg": Range(0.0, 90.0, "degree", True, True), "h": LENGTH,
                        "g": ACCELERATION, "rho": DENSITY, "phi": FRACTION,
                        "surface_pressure": PRESSURE},
        flows.Annular: {"mu_in": _open(0.0, 10.0), "R_in": LENGTH, "P": PRESSURE},
        flows.StressField: {"mu": STRESS_RATIO, "P": PRESSURE},
        forms.ShearRate: {"value": SHEAR_RATE},
        forms.Flux: {"value": Range(-1e9, 1e9, "1/(s m)")},
        forms.Robin: {"alpha": Range(0.0, 1e9, "1/m"), "value": SHEAR_RATE},
        SolverOptions: SOLVER_RANGES,
        coupled.CoupledOptions: SOLVER_RANGES | {"stress_ratio_step": STRESS_RATIO},
        coupled.UniformPressure: {"P": PRESSURE},
        coupled.HydrostaticPressure: {"weight": _open(0.0, 1e8, "Pa/m"),
                                      "surface_pressure": PRESSURE, "level": COORDINATE,
                                      "axis": Range(0, 1, integer=True)},
    }


@functools.lru_cache(maxsize=1)
def mesh_choices() -> dict:
    """{mesh builder: {key: allowed strings}} of mesh.py's own checks."""
    return {mesh.rectangle: {"cell": mesh.CELL_KINDS, "diagonal": mesh.DIAGONALS}}


def mesh_ranges() -> dict:
    """{mesh builder: {key: Range}}: the bounds of mesh.py's own checks (its lengths,
    coordinates and cell counts), and of the gmsh reader's options."""
    length, coordinate, cells = mesh.LENGTH, mesh.COORDINATE, mesh.CELLS
    return {mesh.interval: {"H": length, "n": cells, "y0": coordinate},
            mesh.rectangle: {"Lx": length, "H": length, "nx": cells, "ny": cells},
            mesh.read_gmsh: {"gdim": Range(1, 2, integer=True), "size_factor": _open(0.0, 100.0)}}
