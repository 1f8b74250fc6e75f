"""The engine-independent state of a 2D DEM system: plain NumPy arrays, SI units.

Every engine adapter returns :class:`Snapshot`; every measurement takes one (or its
arrays). Nothing here imports an engine.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

FLOWING = 0
"""``Snapshot.kind`` value of a free (flowing) grain."""
WALL = 1
"""``Snapshot.kind`` value of a wall grain (glued to a rough wall)."""


@dataclass(frozen=True)
class Box:
    """Simulation cell.

    Attributes:
        lx: Width along x [m]; the period when ``periodic_x``.
        ly: Height along y [m]; the period when ``periodic_y``.
        periodic_x: Whether x is periodic.
        periodic_y: Whether y is periodic (Lees-Edwards when ``shear_rate`` is set).
        x_offset: Lees-Edwards shift [m] of the image above (y + ly) along x,
            the accumulated strain times ly, reduced modulo lx.
        shear_rate: Imposed Lees-Edwards shear rate [1/s]; the image above
            moves at ``+shear_rate * ly`` along x.
        y0: y of the bottom of the cell [m].
    """

    lx: float
    ly: float
    periodic_x: bool = True
    periodic_y: bool = False
    x_offset: float = 0.0
    shear_rate: float = 0.0
    y0: float = 0.0

    def __post_init__(self) -> None:
        if not (self.lx > 0 and self.ly > 0):
            raise ValueError(f"box sizes must be > 0, got lx={self.lx!r}, ly={self.ly!r}")

    @property
    def area(self) -> float:
        """Cell area [m^2]."""
        return self.lx * self.ly


@dataclass(frozen=True)
class Snapshot:
    """One instant of a 2D granular system.

    N grains, M contacts. Contacts are counted once per pair.

    Attributes:
        time: Simulated time [s].
        positions: (N, 2) grain centres [m] (inside the box where periodic).
        velocities: (N, 2) translational velocities [m/s].
        omega: (N,) angular velocities [rad/s], counter-clockwise positive.
        radii: (N,) radii [m].
        masses: (N,) masses [kg].
        kind: (N,) int, ``FLOWING`` or ``WALL``.
        box: The cell.
        contact_pairs: (M, 2) int indices (a, b) of grains in contact.
        contact_forces: (M, 2) force [N] that grain a exerts on grain b.
        contact_branches: (M, 2) branch vector [m] from the centre of a to the
            centre of b, through the periodic image where the contact crosses.
    """

    time: float
    positions: np.ndarray
    velocities: np.ndarray
    omega: np.ndarray
    radii: np.ndarray
    masses: np.ndarray
    kind: np.ndarray
    box: Box
    contact_pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    contact_forces: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    contact_branches: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def __post_init__(self) -> None:
        n = len(self.radii)
        for name, shape in (("positions", (n, 2)), ("velocities", (n, 2)), ("omega", (n,)),
                            ("masses", (n,)), ("kind", (n,))):
            got = np.shape(getattr(self, name))
            if got != shape:
                raise ValueError(f"Snapshot.{name} must have shape {shape}, got {got}")
        m = len(self.contact_pairs)
        for name in ("contact_pairs", "contact_forces", "contact_branches"):
            got = np.shape(getattr(self, name))
            if got != (m, 2):
                raise ValueError(f"Snapshot.{name} must have shape ({m}, 2), got {got}")

    @property
    def n_grains(self) -> int:
        return len(self.radii)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Flat dict of arrays for ``np.savez`` (box fields prefixed ``box_``)."""
        out = {k: np.asarray(getattr(self, k)) for k in (
            "positions", "velocities", "omega", "radii", "masses", "kind",
            "contact_pairs", "contact_forces", "contact_branches")}
        out["time"] = np.asarray(self.time)
        for k in ("lx", "ly", "periodic_x", "periodic_y", "x_offset", "shear_rate", "y0"):
            out["box_" + k] = np.asarray(getattr(self.box, k))
        return out

    @classmethod
    def from_arrays(cls, a) -> "Snapshot":
        """Inverse of :meth:`to_arrays` (accepts an ``np.load`` result)."""
        box = Box(**{k: a["box_" + k].item() for k in (
            "lx", "ly", "periodic_x", "periodic_y", "x_offset", "shear_rate", "y0")})
        return cls(time=float(a["time"]), box=box, **{k: np.asarray(a[k]) for k in (
            "positions", "velocities", "omega", "radii", "masses", "kind",
            "contact_pairs", "contact_forces", "contact_branches")})
