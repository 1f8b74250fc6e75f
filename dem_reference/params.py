"""Run parameters of the DEM reference: frozen, validated dataclasses, SI units.

This module is the one source of defaults: the Python API, the CLI
(:mod:`dem_reference.cli` reads the defaults from here) and the run metadata all
use these classes.

Units: the model is two-dimensional. A grain is a disk; ``rho`` is an areal
density [kg/m^2], a pressure or a stress is a force per length [N/m] and a
force is in N (a 3D density and pressure on a slab of unit thickness, 1 m, give
the same numbers). The inertial time is ``t0 = d sqrt(rho / P)`` [s] and the
inertial number ``I = gdot t0`` [-]. Numerical options that only make sense in
inertial units (time step, barostat time) are given in units of ``t0`` or of
strain and say so in their name.

Sweeps use :func:`dataclasses.replace`::

    spec = RunSpec(flow=PlaneShearSpec(n_grains=500, inertial_number=0.05), seed=3)
    faster = dataclasses.replace(spec, flow=dataclasses.replace(spec.flow, inertial_number=0.1))
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from collections.abc import Mapping
from typing import Any, Union

from dem_reference.checks import in_range, integer, positive
from dem_reference.engine_options import (ENGINES, check_engine_options, effective_engine_options,
                                          option_fields)

__all__ = ["GrainSpec", "PlaneShearSpec", "PoiseuilleSpec", "Numerics", "RunSpec", "Flow",
           "REFERENCE_SOLID_FRACTION", "mean_grain_area", "nominal_width",
           "minimum_width", "spec_from_dict"]

REFERENCE_SOLID_FRACTION = 0.80
"""Solid fraction [-] used to size the box before the run (dense 2D flow)."""


@dataclass(frozen=True)
class GrainSpec:
    """Grain material (the paper: friction 0.5, restitution 0.5, +-20 % sizes).

    Attributes:
        diameter: Mean grain diameter d [m].
        density: Areal density rho [kg/m^2] (mass of a disk = rho pi r^2).
        friction: Grain-grain (and grain-wall) Coulomb friction coefficient [-].
        restitution: Normal coefficient of restitution of a binary collision [-].
        polydispersity: Half-width of the uniform diameter distribution, diameters
            in ``[(1 - p) d, (1 + p) d]`` [-].
    """

    diameter: float = 1.0e-3
    density: float = 2500.0
    friction: float = 0.5
    restitution: float = 0.5
    polydispersity: float = 0.2

    def __post_init__(self) -> None:
        positive("GrainSpec.diameter", self.diameter, "m")
        positive("GrainSpec.density", self.density, "kg/m^2")
        in_range("GrainSpec.friction", self.friction, 0.0, 10.0)
        in_range("GrainSpec.restitution", self.restitution, 0.0, 1.0)
        in_range("GrainSpec.polydispersity", self.polydispersity, 0.0, 0.5, hi_open=True)

    def inertial_time(self, pressure: float) -> float:
        """``t0 = d sqrt(rho / P)`` [s] for a pressure [N/m]."""
        positive("pressure", pressure, "N/m")
        return self.diameter * math.sqrt(self.density / pressure)


def mean_grain_area(grain: GrainSpec) -> float:
    """Mean disk area [m^2] of the uniform diameter distribution: pi d^2 (1 + p^2/3) / 4."""
    return math.pi * grain.diameter**2 * (1.0 + grain.polydispersity**2 / 3.0) / 4.0


def nominal_width(n_grains: int, grain: GrainSpec, aspect_ratio: float) -> float:
    """Box width lx [m] such that the grains at the reference solid fraction fill lx x (aspect lx)."""
    return math.sqrt(n_grains * mean_grain_area(grain) / (REFERENCE_SOLID_FRACTION * aspect_ratio))


def minimum_width(grain: GrainSpec, wall_diameter: float | None) -> float:
    """Smallest admissible box width [m].

    x-periodicity needs a width of at least 6 largest grains (ghost bands on one
    side must not reach the other side), and a rough wall at least 4 wall grains.
    """
    d_max = grain.diameter * (1 + grain.polydispersity)
    w = 6.0 * d_max
    if wall_diameter is not None:
        w = max(w, 4.0 * wall_diameter * (1 + grain.polydispersity))
    return w


def _check_flow(name: str, flow, walls: bool) -> None:
    """The fields a plane-shear and a Poiseuille run share: ``n_grains`` >= 2, ``pressure``
    [N/m] and ``strain`` > 0, ``aspect_ratio`` in [0.05, 20], ``wall_diameter_ratio`` in
    [0.5, 5], a GrainSpec, and a box that holds the grains (:func:`_check_box`; with wall
    grains of ``wall_diameter_ratio d`` when ``walls``)."""
    integer(f"{name}.n_grains", flow.n_grains, 2)
    positive(f"{name}.pressure", flow.pressure, "N/m")
    positive(f"{name}.strain", flow.strain, "-")
    in_range(f"{name}.aspect_ratio", flow.aspect_ratio, 0.05, 20.0)
    in_range(f"{name}.wall_diameter_ratio", flow.wall_diameter_ratio, 0.5, 5.0)
    if not isinstance(flow.grain, GrainSpec):
        raise TypeError(f"{name}.grain must be a GrainSpec, got {type(flow.grain).__name__}")
    _check_box(name, flow.n_grains, flow.grain, flow.aspect_ratio,
               flow.wall_diameter_ratio * flow.grain.diameter if walls else None)


def _check_box(cls_name: str, n_grains: int, grain: GrainSpec, aspect_ratio: float,
               wall_diameter: float | None) -> None:
    lx = nominal_width(n_grains, grain, aspect_ratio)
    lmin = minimum_width(grain, wall_diameter)
    if lx < lmin:
        what = "the walls and the periodic images" if wall_diameter else "the periodic images"
        raise ValueError(
            f"{cls_name}: box too small for {what}: n_grains={n_grains} with aspect_ratio="
            f"{aspect_ratio} gives a width lx={lx:.4g} m, below the minimum {lmin:.4g} m "
            f"({lmin / grain.diameter:.3g} d); use more grains or a smaller aspect_ratio")
    h = lx * aspect_ratio
    if h < 3.0 * grain.diameter:
        raise ValueError(f"{cls_name}: box too low: height {h:.4g} m < 3 d; use a larger "
                         f"aspect_ratio (got {aspect_ratio}) or more grains")


@dataclass(frozen=True)
class PlaneShearSpec:
    """Plane shear at constant pressure and prescribed inertial number.

    With ``lees_edwards=False``: between two rough walls of glued grains, x-periodic;
    the bottom wall moves at ``-V/2`` along x, the top wall at ``+V/2`` and is pressed
    with ``P lx``; ``V = I H / t0`` with H the expected dense wall gap (the first
    layer slips, so the actual I is measured). With ``lees_edwards=True``:
    homogeneous bi-periodic Lees-Edwards shear at ``gdot = I / t0`` with a
    barostat on the box height.

    Attributes:
        n_grains: Number of flowing grains [-], >= 2.
        inertial_number: Prescribed I [-], > 0.
        pressure: Confining pressure P [N/m], > 0.
        strain: Total shear strain of the run [-], > 0.
        lees_edwards: Bi-periodic Lees-Edwards instead of walls.
        aspect_ratio: Height over width of the (dense) box [-].
        wall_diameter_ratio: Mean wall-grain diameter in units of d [-].
        grain: Grain material.
    """

    n_grains: int = 1000
    inertial_number: float = 0.05
    pressure: float = 1000.0
    strain: float = 10.0
    lees_edwards: bool = False
    aspect_ratio: float = 1.0
    wall_diameter_ratio: float = 1.0
    grain: GrainSpec = field(default_factory=GrainSpec)

    kind = "plane-shear"

    def __post_init__(self) -> None:
        positive("PlaneShearSpec.inertial_number", self.inertial_number, "-")
        if not isinstance(self.lees_edwards, bool):
            raise TypeError(f"PlaneShearSpec.lees_edwards must be a bool, got {self.lees_edwards!r}")
        _check_flow("PlaneShearSpec", self, walls=not self.lees_edwards)

    @property
    def t0(self) -> float:
        """Inertial time [s]."""
        return self.grain.inertial_time(self.pressure)

    @property
    def shear_rate(self) -> float:
        """Prescribed shear rate I / t0 [1/s]."""
        return self.inertial_number / self.t0


@dataclass(frozen=True)
class PoiseuilleSpec:
    """Poiseuille flow: grains driven along x by a body force between rough walls.

    The walls are rows of glued grains of mean diameter ``wall_diameter_ratio * d``
    (2 d in the paper), fixed along x; the bottom wall is fixed, the top wall is
    pressed with ``P lx`` (so both are held at pressure P). x-periodic. The body
    force is an acceleration on the flowing grains (force ``m g``), so the shear
    stress is ``rho phi g |y - H/2|``. (The paper gives every grain the same force
    ``pi d^2 rho g / 4``; with +-20 % sizes the two differ by ``<d_i^2>/d^2 - 1 =
    1.3 %`` in the mean stress.)

    The run length ``strain`` is measured: ``d(strain)/dt = 2 <v_x> / H`` with
    ``<v_x>`` the mean velocity of the flowing grains and H the wall gap.

    Attributes:
        n_grains: Number of flowing grains [-], >= 2.
        body_force: Acceleration g along x [m/s^2], > 0.
        pressure: Wall pressure P [N/m], > 0.
        strain: Measured mean strain of the run [-], > 0.
        aspect_ratio: Height over width of the box [-] (1 in the paper).
        wall_diameter_ratio: Mean wall-grain diameter in units of d [-].
        max_time_t0: Stop after this time in units of t0 even if the strain is not
            reached (a flow below yield barely moves) [-].
        grain: Grain material.
    """

    n_grains: int = 1000
    body_force: float = 10.0
    pressure: float = 1000.0
    strain: float = 10.0
    aspect_ratio: float = 1.0
    wall_diameter_ratio: float = 2.0
    max_time_t0: float = 1.0e5
    grain: GrainSpec = field(default_factory=GrainSpec)

    kind = "poiseuille"

    def __post_init__(self) -> None:
        positive("PoiseuilleSpec.body_force", self.body_force, "m/s^2")
        positive("PoiseuilleSpec.max_time_t0", self.max_time_t0, "-")
        _check_flow("PoiseuilleSpec", self, walls=True)

    @property
    def t0(self) -> float:
        """Inertial time [s]."""
        return self.grain.inertial_time(self.pressure)


Flow = Union[PlaneShearSpec, PoiseuilleSpec]


@dataclass(frozen=True)
class Numerics:
    """Numerical options (engine and run bookkeeping).

    Attributes:
        dt_t0: Time step in units of t0 [-].
        iterations: Contact-solver iterations per step [-] (pymunk).
        slop_d: Overlap tolerated before position correction, in units of d [-].
        overlap_correction: Fraction of the overlap corrected per step [-].
        initial_solid_fraction: Solid fraction of the loose, contact-free start [-].
        sample_steps: Steps between two time-series samples [-].
        snapshot_strain: Strain between two snapshots [-].
        checkpoint_strain: Strain between two checkpoints [-].
        barostat_strain: Relaxation time, in units of 1/gdot, of the proportional
            Lees-Edwards barostat of soft-contact engines [-]:
            ``d ln ly / dt = (sigma_yy / P - 1) gdot / barostat_strain``.
        wall_mass_ratio: Mass of the pressed wall over the mass of its grains [-]; the
            Lees-Edwards virtual wall (hard contacts) has this times ``rho lx d``.
        wall_damping_t0: Relaxation time of the pressed (or virtual) wall's weak
            damping, in t0 [-].
    """

    dt_t0: float = 0.01
    iterations: int = 20
    slop_d: float = 1.0e-3
    overlap_correction: float = 0.1
    initial_solid_fraction: float = 0.55
    sample_steps: int = 10
    snapshot_strain: float = 0.25
    checkpoint_strain: float = 2.0
    barostat_strain: float = 0.5
    wall_mass_ratio: float = 1.0
    wall_damping_t0: float = 10.0

    def __post_init__(self) -> None:
        in_range("Numerics.dt_t0", self.dt_t0, 0.0, 0.1, lo_open=True)
        integer("Numerics.iterations", self.iterations, 1)
        in_range("Numerics.slop_d", self.slop_d, 0.0, 0.1)
        in_range("Numerics.overlap_correction", self.overlap_correction, 0.0, 1.0, lo_open=True,
                  hi_open=True)
        in_range("Numerics.initial_solid_fraction", self.initial_solid_fraction, 0.05, 0.7)
        integer("Numerics.sample_steps", self.sample_steps, 1)
        positive("Numerics.snapshot_strain", self.snapshot_strain, "-")
        positive("Numerics.checkpoint_strain", self.checkpoint_strain, "-")
        positive("Numerics.barostat_strain", self.barostat_strain, "-")
        positive("Numerics.wall_mass_ratio", self.wall_mass_ratio, "-")
        positive("Numerics.wall_damping_t0", self.wall_damping_t0, "-")


@dataclass(frozen=True)
class RunSpec:
    """Everything that defines a run (what its metadata records).

    Attributes:
        flow: The flow set-up.
        numerics: Numerical options.
        seed: Seed of the packing and of every random choice [-].
        engine: Engine adapter name (``"pymunk"``, or ``"lammps"`` for soft contacts).
        engine_options: Overrides of the engine's own numerical options, option name ->
            value (``"lammps"``: the fields of
            :class:`~dem_reference.engines.lammps_engine.LammpsOptions`, e.g.
            ``{"kappa": 1e-4}``; ``"pymunk"`` has none). The defaults stay in the engine's
            options class; an option left out takes its default. Checked here (unknown key,
            type, range); stored as a new dict with sorted keys, floats as ``float``; treat it
            as read-only. :meth:`to_dict` leaves it out when empty (as in runs made before it
            existed); :meth:`effective_engine_options` gives every option's value.
    """

    flow: Flow = field(default_factory=PlaneShearSpec)
    numerics: Numerics = field(default_factory=Numerics)
    seed: int = 0
    engine: str = "pymunk"
    engine_options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.flow, (PlaneShearSpec, PoiseuilleSpec)):
            raise TypeError(f"RunSpec.flow must be PlaneShearSpec or PoiseuilleSpec, got {type(self.flow).__name__}")
        if not isinstance(self.numerics, Numerics):
            raise TypeError(f"RunSpec.numerics must be Numerics, got {type(self.numerics).__name__}")
        integer("RunSpec.seed", self.seed, 0)
        if self.engine not in ENGINES:
            raise ValueError(f"RunSpec.engine must be one of {sorted(ENGINES)}, got {self.engine!r}")
        try:
            opts = check_engine_options(self.engine, self.engine_options)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"RunSpec.engine_options: {exc}") from None
        object.__setattr__(self, "engine_options", opts)

    def __hash__(self) -> int:                # engine_options is a dict
        return hash((self.flow, self.numerics, self.seed, self.engine,
                     tuple(sorted(self.engine_options.items()))))

    def effective_engine_options(self) -> dict[str, Any]:
        """Every option of the engine with the value this run uses (defaults plus
        :attr:`engine_options`); {} for an engine without options."""
        return effective_engine_options(self.engine, self.engine_options)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (inverse: :func:`spec_from_dict`); ``engine_options`` only if not empty."""
        d = dataclasses.asdict(self)
        d["flow"] = {"kind": self.flow.kind, **d["flow"]}
        if not d["engine_options"]:
            del d["engine_options"]
        return d


_UNITS = {
    "diameter": "m", "density": "kg/m^2", "friction": "-", "restitution": "-",
    "polydispersity": "-", "n_grains": "-", "inertial_number": "-", "pressure": "N/m",
    "strain": "-", "lees_edwards": "bool", "aspect_ratio": "-", "wall_diameter_ratio": "-",
    "body_force": "m/s^2", "max_time_t0": "t0", "seed": "-", "engine": "name",
}


def units_of(spec: RunSpec) -> dict[str, str]:
    """Unit of every parameter field, by dotted name (``flow.pressure`` -> ``N/m``), and of
    every option of the engine (``engine_options.dt_tc`` -> ``t_c``; none for pymunk)."""
    out: dict[str, str] = {}

    def walk(prefix, obj):
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if f.name == "engine_options" and not prefix:
                for k, (_, _, unit) in option_fields(spec.engine).items():
                    out["engine_options." + k] = unit
            elif dataclasses.is_dataclass(v):
                walk(prefix + f.name + ".", v)
            elif prefix.startswith("numerics"):
                out[prefix + f.name] = "t0" if f.name.endswith("_t0") else (
                    "d" if f.name.endswith("_d") else "-")
            else:
                out[prefix + f.name] = _UNITS.get(f.name, "-")
    walk("", spec)
    return out


def spec_from_dict(d: dict[str, Any]) -> RunSpec:
    """Rebuild a :class:`RunSpec` from :meth:`RunSpec.to_dict` output (validates)."""
    try:
        flow = dict(d["flow"])
        kind = flow.pop("kind")
        grain = GrainSpec(**flow.pop("grain"))
        cls = {"plane-shear": PlaneShearSpec, "poiseuille": PoiseuilleSpec}[kind]
        return RunSpec(flow=cls(grain=grain, **flow), numerics=Numerics(**d["numerics"]),
                       seed=d["seed"], engine=d["engine"],
                       engine_options=d.get("engine_options", {}))   # older runs: none
    except (KeyError, TypeError) as exc:
        raise ValueError(f"not a valid run specification ({exc!s}): {d!r}") from exc
