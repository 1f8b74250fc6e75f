"""Non-local rheology of dense granular flows with FEniCSx.

Solves the non-local shear-rate relation of Kharel & Rognon (eq. 4),
``gdot - gdot_b = c ell^2 Laplacian(gdot)``, coupled to a local law mu(I)
(which gives gdot_b from the stress) and a cluster-size closure ell(I).

Importing the package makes DOLFINx importable (``dolfinx_solver`` is imported first,
:mod:`nonlocal_fem._dolfinx`). The subpackages, from low to high (each imports only
lower ones): :mod:`~nonlocal_fem.model`, :mod:`~nonlocal_fem.reference`,
:mod:`~nonlocal_fem.fem`, :mod:`~nonlocal_fem.coupled`,
:mod:`~nonlocal_fem.calibration`, :mod:`~nonlocal_fem.app`. The names below are the
public API; the coupled solver's own ``Wall`` and ``solve`` are in
:mod:`nonlocal_fem.coupled`.
"""

from importlib import metadata as _metadata

from nonlocal_fem import _dolfinx  # noqa: F401  (first: dolfinx_solver before dolfinx)
from nonlocal_fem.app.case import CoupledCase, Case, load_case, parse_case
from nonlocal_fem.app.run import run_case
from nonlocal_fem.calibration.calibrate import Calibration, calibrate, calibrate_runs, \
    write_params
from nonlocal_fem.calibration.dem_data import load_run, load_runs
from nonlocal_fem.calibration.validate import bundled_dataset, validate
from nonlocal_fem.coupled import AntiPlaneProblem, AntiPlaneSolution, CoupledOptions, \
    HydrostaticPressure, UniformPressure, solve_sequence
from nonlocal_fem.errors import CaseError, ConvergenceError, NonlocalError, OutputError, \
    RemoteError
from nonlocal_fem.fem.forms import Flux, Robin, ShearRate
from nonlocal_fem.fem.mesh import Domain, interval, read_gmsh, read_xdmf, rectangle, \
    write_annulus
from nonlocal_fem.fem.post import sample, velocity_profile
from nonlocal_fem.fem.solve import Problem, Solution, SolverOptions, solve
from nonlocal_fem.io import read_fields, write_fields
from nonlocal_fem.model.flows import Annular, Incline, PlaneShear, Poiseuille, StressField
from nonlocal_fem.model.rheology import ClusterLength, ConstantLength, Grain, JopLaw, \
    LinearLaw, NonlocalModel, ProfileLength, local_shear_rate

try:
    __version__ = _metadata.version("nonlocal-fem")
except _metadata.PackageNotFoundError:  # a source tree that is not installed
    __version__ = "0+unknown"

__all__ = [
    "__version__",
    # model
    "Grain", "LinearLaw", "JopLaw", "ConstantLength", "ProfileLength", "ClusterLength",
    "NonlocalModel", "local_shear_rate",
    "PlaneShear", "Poiseuille", "Incline", "Annular", "StressField",
    # FEM solver
    "Domain", "interval", "rectangle", "read_gmsh", "read_xdmf", "write_annulus",
    "ShearRate", "Flux", "Robin", "Problem", "SolverOptions", "Solution", "solve",
    "sample", "velocity_profile",
    # coupled solver
    "AntiPlaneProblem", "AntiPlaneSolution", "CoupledOptions", "UniformPressure",
    "HydrostaticPressure", "solve_sequence",
    # calibration and validation
    "load_run", "load_runs", "Calibration", "calibrate", "calibrate_runs", "write_params",
    "validate", "bundled_dataset",
    # application
    "Case", "CoupledCase", "load_case", "parse_case", "run_case", "read_fields", "write_fields",
    # errors
    "NonlocalError", "CaseError", "ConvergenceError", "OutputError", "RemoteError",
]
