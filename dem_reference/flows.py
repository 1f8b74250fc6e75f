"""Engine-independent set-ups of the paper's flows (SI units, plain arrays).

A set-up is a :class:`System`: the grains (seeded loose packing and start-up
velocities), the rough walls (rows of glued grains, how they move and how they
are pressed), the box (periodic in x; in y too for Lees-Edwards), the body force
and the barostat. Any engine adapter (:mod:`dem_reference.engines`) turns a
``System`` into a running simulation. :func:`strain_rate` gives, from a
time-series sample, the rate at which the run accumulates strain.

Flows (see :mod:`dem_reference.params`):

* plane shear between rough walls, x-periodic: the bottom wall slides at ``-V/2``,
  the top wall at ``+V/2`` and is pressed with ``P lx``, ``V = I H / t0``; the start
  is a loose contact-free packing with the linear velocity profile, which the top
  wall compacts (weakly damped) while the shear starts;
* homogeneous bi-periodic Lees-Edwards shear at ``gdot = I / t0``, a barostat on the
  box height holding ``sigma_yy = P`` (for hard contacts a virtual wall of the same
  mass and damping as the walled set-up's top wall; for soft ones a proportional law),
  starting from a loose packing with the linear profile;
* Poiseuille: grains driven by a body force between walls of grains of diameter
  ``2 d``, both walls fixed along x, the top one pressed with ``P lx``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dem_reference.packing import loose_packing, polydisperse_diameters, wall_row
from dem_reference.params import REFERENCE_SOLID_FRACTION, PlaneShearSpec, RunSpec, nominal_width

__all__ = ["WallSpec", "System", "build_system", "strain_rate", "shear_velocity"]


@dataclass(frozen=True)
class WallSpec:
    """A rough wall: a rigid row of glued grains, x-periodic.

    Attributes:
        name: ``"bottom"`` or ``"top"``.
        x: (K,) grain centres along x [m], in [0, lx), at the start.
        radii: (K,) grain radii [m].
        y: Height of the grain centres (the wall's centre line) at the start [m].
        velocity_x: Imposed velocity along x [m/s].
        pressed: If True the wall moves freely along y (no rotation, x-velocity
            imposed) and is pushed towards the grains with ``pressure * lx``; else it
            is kinematic (fixed y).
        mass: Mass of a pressed wall [kg].
        damping: Linear damping coefficient of a pressed wall's y-motion [kg/s].
    """

    name: str
    x: np.ndarray
    radii: np.ndarray
    y: float
    velocity_x: float = 0.0
    pressed: bool = False
    mass: float = 0.0
    damping: float = 0.0


@dataclass(frozen=True)
class System:
    """A DEM system ready for an engine, SI units.

    Attributes:
        lx: Period along x [m].
        ly: Box height [m]: the period along y if ``periodic_y`` (Lees-Edwards), else
            the nominal height (walls give the actual one).
        periodic_y: Bi-periodic Lees-Edwards box.
        shear_rate: Lees-Edwards shear rate [1/s] (the image above moves at
            ``+shear_rate * ly`` along x).
        positions, velocities: (N, 2) flowing grains [m], [m/s].
        omega: (N,) angular velocities [rad/s].
        radii, masses: (N,) [m], [kg].
        walls: Rough walls (none for Lees-Edwards).
        body_force: Acceleration on the flowing grains [m/s^2].
        friction, restitution: Pair coefficients asked for [-].
        pressure: Confining pressure P [N/m] (wall load and barostat target).
        diameter: Mean grain diameter d [m] (unit of length inside an engine).
        density: Areal density rho [kg/m^2].
        dt: Time step [s].
        barostat_time: Relaxation time [s] of a proportional barostat,
            ``d ln ly / dt = (sigma_yy / P - 1) / barostat_time`` (Lees-Edwards; for
            soft-contact engines), or 0.
        x_offset: Initial Lees-Edwards offset [m].
        barostat_mass: Mass [kg] of the virtual wall of an inertial barostat (Lees-Edwards;
            the pymunk adapter's: the images above move with the box-height rate ``hdot``,
            ``M dhdot/dt = F_seam - P lx - c hdot``), or 0.
        barostat_damping: Its damping coefficient c [kg/s].
    """

    lx: float
    ly: float
    periodic_y: bool
    shear_rate: float
    positions: np.ndarray
    velocities: np.ndarray
    omega: np.ndarray
    radii: np.ndarray
    masses: np.ndarray
    walls: tuple[WallSpec, ...] = ()
    body_force: tuple[float, float] = (0.0, 0.0)
    friction: float = 0.5
    restitution: float = 0.5
    pressure: float = 1.0
    diameter: float = 1.0
    density: float = 1.0
    dt: float = 0.01
    barostat_time: float = 0.0
    x_offset: float = 0.0
    barostat_mass: float = 0.0
    barostat_damping: float = 0.0

    def __post_init__(self) -> None:
        n = len(self.radii)
        if n < 1:
            raise ValueError("System needs at least 1 grain, got 0")
        for name, shape in (("positions", (n, 2)), ("velocities", (n, 2)), ("omega", (n,)),
                            ("masses", (n,))):
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"System.{name} must have shape {shape}, got {np.shape(getattr(self, name))}")
        if self.periodic_y and self.walls:
            raise ValueError("a y-periodic (Lees-Edwards) System cannot have walls")

    @property
    def t0(self) -> float:
        """Inertial time d sqrt(rho/P) [s]."""
        return self.diameter * np.sqrt(self.density / self.pressure)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Flat dict of arrays (for a checkpoint); inverse :meth:`from_arrays`."""
        out = {k: np.asarray(getattr(self, k)) for k in (
            "lx", "ly", "periodic_y", "shear_rate", "positions", "velocities", "omega",
            "radii", "masses", "body_force", "friction", "restitution", "pressure",
            "diameter", "density", "dt", "barostat_time", "x_offset", "barostat_mass",
            "barostat_damping")}
        out["n_walls"] = np.asarray(len(self.walls))
        for k, w in enumerate(self.walls):
            for f in ("name", "x", "radii", "y", "velocity_x", "pressed", "mass", "damping"):
                out[f"wall{k}_{f}"] = np.asarray(getattr(w, f))
        return out

    @classmethod
    def from_arrays(cls, a) -> "System":
        walls = tuple(WallSpec(**{f: (a[f"wall{k}_{f}"].item() if a[f"wall{k}_{f}"].ndim == 0
                                      else np.asarray(a[f"wall{k}_{f}"]))
                                  for f in ("name", "x", "radii", "y", "velocity_x", "pressed",
                                            "mass", "damping")})
                      for k in range(int(a["n_walls"])))
        kw = {}
        for k in ("lx", "ly", "periodic_y", "shear_rate", "friction", "restitution", "pressure",
                  "diameter", "density", "dt", "barostat_time", "x_offset", "barostat_mass",
                  "barostat_damping"):
            if k in a:
                kw[k] = a[k].item()
        for k in ("positions", "velocities", "omega", "radii", "masses"):
            kw[k] = np.asarray(a[k])
        return cls(walls=walls, body_force=tuple(float(v) for v in a["body_force"]), **kw)


def shear_velocity(flow: PlaneShearSpec, gap: float) -> float:
    """Bottom-wall speed V = I H / t0 [m/s] for a wall gap H [m] (centre line to centre line)."""
    return flow.inertial_number * gap / flow.t0


def _walled(spec: RunSpec, rng) -> System:
    flow, num = spec.flow, spec.numerics
    g = flow.grain
    d = g.diameter
    lx = nominal_width(flow.n_grains, g, flow.aspect_ratio)
    radii = polydisperse_diameters(flow.n_grains, d, rng, g.polydispersity) / 2
    masses = g.density * np.pi * radii**2
    d_wall = flow.wall_diameter_ratio * d
    xb, rb = wall_row(lx, d_wall, rng, g.polydispersity)
    xt, rt = wall_row(lx, d_wall, rng, g.polydispersity)
    area = np.pi * np.sum(radii**2)
    h_loose = area / (num.initial_solid_fraction * lx)
    y_lo = rb.max() + 0.02 * d
    pos = loose_packing(radii, lx, y_lo, y_lo + h_loose, rng)
    y_top = y_lo + h_loose + rt.max() + 0.02 * d
    h_dense = area / (REFERENCE_SOLID_FRACTION * lx) + d_wall
    t0 = flow.t0
    if isinstance(flow, PlaneShearSpec):
        v_wall = shear_velocity(flow, h_dense)
        vel = np.column_stack([v_wall * (pos[:, 1] / y_top - 0.5), np.zeros(len(radii))])
        body = (0.0, 0.0)
    else:
        v_wall = 0.0
        vel = np.zeros((len(radii), 2))
        body = (float(flow.body_force), 0.0)
    m_top = num.wall_mass_ratio * g.density * np.pi * np.sum(rt**2)
    walls = (
        WallSpec("bottom", xb, rb, 0.0, velocity_x=-0.5 * v_wall),
        WallSpec("top", xt, rt, float(y_top), velocity_x=0.5 * v_wall, pressed=True, mass=float(m_top),
                 damping=float(m_top / (num.wall_damping_t0 * t0))),
    )
    return System(lx=lx, ly=float(y_top), periodic_y=False, shear_rate=0.0, positions=pos,
                  velocities=vel, omega=np.zeros(len(radii)), radii=radii, masses=masses,
                  walls=walls, body_force=body, friction=g.friction, restitution=g.restitution,
                  pressure=flow.pressure, diameter=d, density=g.density, dt=num.dt_t0 * t0)


def _lees_edwards(spec: RunSpec, rng) -> System:
    flow, num = spec.flow, spec.numerics
    g = flow.grain
    lx = nominal_width(flow.n_grains, g, flow.aspect_ratio)
    radii = polydisperse_diameters(flow.n_grains, g.diameter, rng, g.polydispersity) / 2
    masses = g.density * np.pi * radii**2
    ly = np.pi * np.sum(radii**2) / (num.initial_solid_fraction * lx)
    pos = loose_packing(radii, lx, 0.0, ly, rng, periodic_y=True)
    gdot = flow.shear_rate
    vel = np.column_stack([gdot * (pos[:, 1] - ly / 2), np.zeros(len(radii))])
    m_b = num.wall_mass_ratio * g.density * lx * g.diameter     # a layer of grains, one d thick
    return System(lx=lx, ly=float(ly), periodic_y=True, shear_rate=gdot, positions=pos,
                  velocities=vel, omega=np.zeros(len(radii)), radii=radii, masses=masses,
                  friction=g.friction, restitution=g.restitution, pressure=flow.pressure,
                  diameter=g.diameter, density=g.density, dt=num.dt_t0 * flow.t0,
                  barostat_time=num.barostat_strain / gdot,
                  barostat_mass=float(m_b), barostat_damping=float(m_b / (num.wall_damping_t0 * flow.t0)))


def build_system(spec: RunSpec) -> System:
    """The initial :class:`System` of a run (deterministic in ``spec.seed``).

    Args:
        spec: Run specification.

    Returns:
        The system.
    """
    rng = np.random.default_rng(spec.seed)
    if isinstance(spec.flow, PlaneShearSpec) and spec.flow.lees_edwards:
        return _lees_edwards(spec, rng)
    return _walled(spec, rng)


def strain_rate(spec: RunSpec, system: System, sample: dict) -> float:
    """Rate [1/s] at which the run accumulates strain, from a time-series sample.

    Plane shear with walls: ``V / H`` (H the current wall gap); Lees-Edwards: the
    imposed ``gdot``; Poiseuille: ``2 |<v_x>| / H`` (the mean strain of the layer).

    Args:
        spec: The run specification.
        system: The initial system (wall speeds).
        sample: A time-series sample with keys ``gap`` [m] and ``vx_mean`` [m/s].
    """
    if system.periodic_y:
        return system.shear_rate
    if isinstance(spec.flow, PlaneShearSpec):
        v = abs(system.walls[0].velocity_x - system.walls[1].velocity_x)
        return v / sample["gap"]
    return 2.0 * abs(sample["vx_mean"]) / sample["gap"]
