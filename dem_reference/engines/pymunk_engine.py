"""pymunk (Chipmunk2D) adapter: the only module of the project that imports pymunk.

Chipmunk has hard contacts (an iterative impulse solver) and no periodic
boundaries. This adapter adds them:

* **Periodic images (ghosts).** A grain near a seam gets a ghost body, a copy
  shifted by one period, that collides only with real grains (shape filters:
  real grains collide with real grains, ghosts and walls; ghosts and walls only
  with real grains). Only "positive" shifts are used -- ``(+lx, 0)`` for grains near
  the left seam and ``(x_offset + k lx, +ly)`` for grains near the bottom (Lees-Edwards)
  -- so every pair of grains meets through exactly one pair of bodies. Each ghost is
  *joined* to its grain inside Chipmunk's solve (joints without position correction: a
  pivot with anchors at the centres and a gear joint), so the seam contacts and the
  grain's own contacts are solved together, and the grain's mass and moment are shared
  among its bodies. A Lees-Edwards y image moves ``(gdot ly, hdot)`` faster than its
  grain: a shapeless carrier body placed ``s _vo dt / _KC`` behind the grain is pulled
  to that relative velocity by a pivot of bias coefficient ``_KC`` and carries the ghost
  (second pivot, no bias); ``s`` (1 + 1e-5 for 20 steps) makes the offset, which decays
  by ``_KC`` per step, exact on average over the interval to the next sync. The
  carrier's anchor of that pivot is ``_RA`` beside its centre and the carrier cannot be
  turned by the joints (infinite moment): its spin, written with the velocities at every
  step, adds ``spin _RA`` to the offset's y component, so ``hdot`` changes at every step
  without moving the carrier. After each step the grain takes the mean velocity and spin
  of its bodies (exact momentum), the ghost's position drift goes back into the grain,
  and the ghost is put back on its grain's image. Ghosts are created and removed as
  grains enter and leave the seam bands (with hysteresis); that is the only per-object
  Python work, a few bodies per step.
* **Lees-Edwards.** The images above (``y + ly``) are shifted along x by the
  accumulated offset and move ``gdot ly`` faster; a grain leaving through the top
  re-enters at the bottom with ``x - offset`` and ``v_x - gdot ly``. The barostat is a
  virtual wall at the seam: the box height changes at the rate ``hdot``, which is also
  the images' extra y-velocity, and ``M dhdot/dt = F_seam + (K_yy - P) lx - c hdot`` with
  ``F_seam`` the force of the top grains on the images (their contact impulses, at every
  step), ``K_yy`` the kinetic stress, M and c the mass and damping of the walled
  set-up's top wall. Re-labelling a grain that crosses the seam changes the cell's
  momentum by an image offset; a uniform Galilean shift at every sync keeps the mean
  peculiar velocity at zero.
* **Bulk arrays, two kinds of step.** Every step reads and writes the velocities and
  spins of the bodies the fold changes (grains with images, images, carriers) to fold the
  images, through one NumPy view of Chipmunk's body structs (``_map_velocities``);
  positions (wraps, ghost re-sync with their accumulated position corrections, ghost
  bands) are handled on *sync* steps, which read and write every body in that view too
  (positions with the transform's translation, ``_map_positions``), spaced so that no
  grain or image moves more than ``_MAX_MOVE`` between two of them (the bands carry that
  margin), and at the end of every ``step(n)`` call. Ghost bodies are pooled: a ghost
  leaving its band is parked far away and reused. With the Lees-Edwards barostat every
  step also reads the contact impulses (``F_seam``, for ``hdot`` at every step; the
  carriers follow it through their spin, positions are not touched); the contact virial
  is taken from the arbiters at sync steps (a virial from the bodies' momentum changes
  would count the joints' internal impulses).
* **Rough walls.** A wall is one rigid body carrying its grains (three periodic
  copies of the row, so the wall is periodic); the bottom wall is kinematic, the top
  wall is dynamic in y (no rotation), its x-velocity held by a groove joint on a
  kinematic driver, pushed with ``P lx`` and weakly damped.

The step loop uses the bulk ``pymunk.batch`` read of the contacts, the view of the body
structs and NumPy; the layouts are read from ``pymunk.batch.get_body_layout`` /
``get_arbiter_layout``, that of the body structs is checked against them.
Pair friction and restitution are products of the two shapes' values, so each
shape gets the square root of the target. ``collision_persistence = 1`` (separated
contacts must not keep stale impulses). Inside, lengths are in d, times in t0 and
masses in rho d^2 (so P = 1); the interface is SI. (What was tried and measured on the
way to this design: the docs' design notes.)
"""

from __future__ import annotations

import math
import platform
import time as _time
from dataclasses import dataclass, fields

import numpy as np
import pymunk
import pymunk.batch as pb
from pymunk._chipmunk_cffi import ffi, lib
from scipy.spatial import cKDTree

from dem_reference.flows import System
from dem_reference.snapshot import FLOWING, WALL, Box, Snapshot

__all__ = ["PymunkEngine"]

_GRAIN, _GHOST, _OTHER = 0, 1, 2
_XCODE = 1 << 40            # ghost code of the x image (shift +lx)
_KEY = 1 << 42
_CAT_REAL, _CAT_GHOST, _CAT_WALL = 1, 2, 4
_BF = pb.BodyFields.POSITION | pb.BodyFields.VELOCITY | pb.BodyFields.ANGULAR_VELOCITY
# Chipmunk's cpBody (chipmunk_private.h), opaque to pymunk's cffi, in doubles: the centre of
# gravity cog at 6, 7, the position p at 8, 9, vx, vy at 10, 11, the angle at 14, w at 15, the
# transform (a, b, c, d, tx, ty) at 17-22 (checked at run time against pymunk.batch, see
# _map_velocities)
_RAW_COG, _RAW_P, _RAW_V, _RAW_A, _RAW_W, _RAW_T, _RAW_SPAN = 6, 8, 10, 14, 15, 17, 23
_MAX_MOVE = 0.2             # largest displacement [d] between two position syncs
_MAX_INTERVAL = 20          # largest number of steps between two position syncs
_BAND = 0.5                 # ghost band beyond contact range [d] (> 2 _MAX_MOVE)
_HYSTERESIS = 0.2           # extra band width [d] before a ghost is removed
# ghost table columns: predicted position (x, y), velocity and spin set (vx, vy, w),
# velocity offsets along x and y (Lees-Edwards images above)
_HP, _HV, _HW, _HO, _HOY, _HVW = slice(0, 2), slice(2, 4), 4, 5, 6, slice(2, 5)   # (_HOY = _HO + 1)
_NH = 7
_KC = 1e-6                  # bias coefficient of the joints that give the y images their offset
_RA = 1e5                   # lever [d] of a carrier's pivot anchor: its spin adds spin * _RA to vy
_AFJ = pb.ArbiterFields.BODY_A_ID | pb.ArbiterFields.BODY_B_ID | pb.ArbiterFields.TOTAL_IMPULSE
_AF = (pb.ArbiterFields.BODY_A_ID | pb.ArbiterFields.BODY_B_ID | pb.ArbiterFields.TOTAL_IMPULSE
       | pb.ArbiterFields.NORMAL | pb.ArbiterFields.POINT_A_1 | pb.ArbiterFields.POINT_B_1
       | pb.ArbiterFields.DISTANCE_1)


def _free_constraint(c) -> None:
    """Free a constraint made by ``_new_constraint`` (removed from its space first, as pymunk's
    own constraints are; pymunk removes every constraint from a space before freeing it)."""
    sp = lib.cpConstraintGetSpace(c)
    if sp != ffi.NULL:
        lib.cpSpaceRemoveConstraint(sp, c)
    lib.cpConstraintFree(c)


def _new_constraint(c, max_bias=None, error_bias=None):
    """A Chipmunk constraint owned by Python (freed with its last reference), its bodies not
    colliding with each other, with the given ``max_bias`` / ``error_bias`` (else Chipmunk's
    defaults, as for pymunk's)."""
    c = ffi.gc(c, _free_constraint)
    lib.cpConstraintSetCollideBodies(c, False)
    if max_bias is not None:
        lib.cpConstraintSetMaxBias(c, max_bias)
    if error_bias is not None:
        lib.cpConstraintSetErrorBias(c, error_bias)
    return c


def _image_ranks(ag: np.ndarray):
    """The distinct grains ``ug`` (sorted) of ghosts with grains ``ag``, each ghost's grain among
    them (``inv``: ``ug[inv] == ag``) and its rank among the images of its grain (in slot order)."""
    G = len(ag)
    order = ag.argsort(kind="stable")
    sa = ag[order]
    first = np.empty(G, bool)
    first[:1] = True
    np.not_equal(sa[1:], sa[:-1], out=first[1:])
    ug = sa[first]
    inv = ug.searchsorted(ag)
    rank = np.empty(G, np.int64)
    rank[order] = np.arange(G) - np.flatnonzero(first)[inv[order]]
    return ug, inv, rank


def _rows_of(q, sid, order):
    """Rows of the body ids ``q`` (``sid = ids[order]``: the rows' ids, sorted)."""
    k = np.searchsorted(sid, q)
    if np.any(k >= len(sid)) or np.any(sid[np.minimum(k, len(sid) - 1)] != q):
        raise RuntimeError("an arbiter refers to a body that is not in the space")
    return order[k]


def _canonical_contacts(a_idx, b_idx, branch, force):
    """Contacts in canonical order (the arbiter set is iterated in pointer-hash order): a < b
    (branch and force, on b, turned with the pair), sorted by (a, b)."""
    flip = a_idx > b_idx
    a_idx, b_idx = np.where(flip, b_idx, a_idx), np.where(flip, a_idx, b_idx)
    sgn = np.where(flip, -1.0, 1.0)[:, None]
    branch, force = branch * sgn, force * sgn
    order = np.lexsort((b_idx, a_idx))
    return a_idx[order], b_idx[order], branch[order], force[order]


class _Wall:
    """Internal state of one rough wall (internal units)."""

    def __init__(self, spec, index: int, lx: float, L: float, M: float, T: float):
        self.name = str(spec.name)
        self.index = index
        self.x = np.asarray(spec.x, float) / L
        self.r = np.asarray(spec.radii, float) / L
        self.K = len(self.r)
        self.vx = float(spec.velocity_x) * T / L
        self.pressed = bool(spec.pressed)
        self.mass = float(spec.mass) / M
        self.damping = float(spec.damping) * T / M
        self.sign = -1.0 if self.name == "top" else 1.0
        copies = np.array([-1.0, 0.0, 1.0])
        self.copy_x = (self.x[None, :] + copies[:, None] * lx).ravel()
        self.copy_r = np.tile(self.r, 3)
        self.copy_primary = np.tile(np.arange(self.K), 3)
        self.body = self.driver = self.joint = None
        self.row = self.driver_row = -1


@dataclass(slots=True)
class _Sums:
    """Sums since the last sample (internal units; ``sample`` divides and resets them).

    Attributes:
        wall_fy: Contact force on the pressed walls (y), summed over the steps [P d].
        sigma_xx, sigma_xy, sigma_yy: Lees-Edwards cell stress (contact virial + kinetic,
            over the area), summed over the sync steps [P].
        steps: Steps counted in ``wall_fy``.
        stress_samples: Sync steps counted in the ``sigma``.
    """

    wall_fy: float = 0.0
    sigma_xx: float = 0.0
    sigma_xy: float = 0.0
    sigma_yy: float = 0.0
    steps: float = 0.0
    stress_samples: float = 0.0

    def to_array(self) -> np.ndarray:
        """The sums as the (6,) array of the saved state, in the order of the fields."""
        return np.array([getattr(self, f.name) for f in fields(self)], float)

    @classmethod
    def from_array(cls, a) -> "_Sums":
        return cls(*(float(v) for v in np.asarray(a, float)))


@dataclass(slots=True)
class _SyncFrame:
    """The records of one sync step, shared by its stages (``_sync_step``).

    Attributes:
        A: Every row's record in the layout of ``_BF`` (read from the view of the bodies).
        Ag, Ah, Ac: Views of ``A``: the grains' rows, the ghost slots' rows and their
            carriers' rows (None without Lees-Edwards).
        ai, gg: The active ghost slots and their grains (the kept ones after
            ``_sync_drop_ghosts``).
        wall_vy: The walls' y velocities at the step.
        code, sh, vo: The active ghosts' codes, position shifts and velocity offsets
            (``_shifts``; set by ``_sync_ghost_drift`` when there are ghosts).
    """

    A: np.ndarray
    Ag: np.ndarray
    Ah: np.ndarray
    Ac: np.ndarray | None
    ai: np.ndarray
    gg: np.ndarray
    wall_vy: np.ndarray
    code: np.ndarray | None = None
    sh: np.ndarray | None = None
    vo: np.ndarray | None = None


class PymunkEngine:
    """A :class:`~dem_reference.flows.System` simulated with pymunk.

    Args:
        system: The set-up (SI).
        numerics: :class:`~dem_reference.params.Numerics` (time step comes from the system;
            iterations, slop and overlap correction from here).
    """

    name = "pymunk"

    def __init__(self, system: System, numerics, _dyn: dict | None = None):
        self.system = system
        self.numerics = numerics
        L, rho, P = system.diameter, system.density, system.pressure
        T = L * math.sqrt(rho / P)
        M = rho * L * L
        self._L, self._T, self._M = L, T, M
        self._F = M * L / T**2                     # force unit = P d
        self.lx = system.lx / L
        self.ly = system.ly / L
        self.periodic_y = bool(system.periodic_y)
        self.gdot = system.shear_rate * T
        self.dt = system.dt / T
        self.g = np.asarray(system.body_force, float) * T * T / L
        self.P = system.pressure * L / (M * L / T**2)   # = 1
        self.Mb = system.barostat_mass / M
        self.cb = system.barostat_damping * T / M
        if self.Mb < 0 or self.cb < 0:
            raise ValueError(f"barostat_mass and barostat_damping must be >= 0, got {system.barostat_mass!r}, "
                             f"{system.barostat_damping!r}")
        self._kin_yy = 0.0
        self.r = np.asarray(system.radii, float) / L
        self.m = np.asarray(system.masses, float) / M
        self.moment = 0.5 * self.m * self.r**2
        self.N = len(self.r)
        rmax = float(self.r.max())
        self.w_in = 2 * rmax + _BAND
        self.w_out = self.w_in + _HYSTERESIS
        if self.lx < 2 * (self.w_out + 2 * rmax) or (self.periodic_y and self.ly < 2 * (self.w_out + 2 * rmax)):
            raise ValueError(f"box too small for periodic images: lx={system.lx!r} m, ly={system.ly!r} m; "
                             f"need > {2 * (self.w_out + 2 * rmax) * L:.4g} m")
        self._mu_shape = math.sqrt(system.friction)
        self._e_shape = math.sqrt(system.restitution)
        lay = pb.get_body_layout(_BF)
        self._stride = lay.float_stride
        self._cx = lay[pb.BodyFields.POSITION][0]
        self._cvx = lay[pb.BodyFields.VELOCITY][0]
        self._cw = lay[pb.BodyFields.ANGULAR_VELOCITY][0]
        if self._cw != self._cvx + 2:
            raise RuntimeError("pymunk.batch layout changed: velocity and spin are not contiguous "
                               f"({lay.fields}); update the adapter")
        alay = pb.get_arbiter_layout(_AF)
        self._alay = alay
        jlay = pb.get_arbiter_layout(_AFJ)
        AFl = pb.ArbiterFields
        if (jlay.int_stride, jlay.float_stride, jlay[AFl.BODY_A_ID][0], jlay[AFl.BODY_B_ID][0],
                jlay[AFl.TOTAL_IMPULSE][0], np.dtype(np.uintp).itemsize) != (2, 2, 0, 1, 0, 8):
            raise RuntimeError(f"pymunk.batch arbiter layout changed ({jlay.fields}); update the adapter")
        self._track = self.periodic_y and self.Mb > 0     # Lees-Edwards barostat
        self._nacc = 0                # steps not yet counted in _acc.steps (flushed at every sync)
        self._cs = 1.0                # carrier distance scale of the current interval (_carrier_scale)
        self._cspin = 0.0             # carriers' spin: (hdot at the last sync - hdot) / _RA
        self._buf = pb.Buffer()
        self._m_dt = self.m / self.dt
        self._msum = float(self.m.sum())
        self._has_g = bool(np.any(self.g != 0))
        if self.periodic_y and self._has_g:
            raise ValueError("a body force is not supported in a Lees-Edwards box")
        self._abuf = pb.Buffer()
        self._idbuf = pb.Buffer()
        self._t_space = 0.0
        self._t_io = 0.0              # in the bulk pymunk.batch calls of the step (contacts)
        self._t_total = 0.0
        self._steps_timed = 0
        self._build(_dyn)

    @property
    def time(self) -> float:
        """Simulated time [s]."""
        return self._time * self._T

    # ------------------------------------------------------------------ set-up
    def _filters(self):
        return (pymunk.ShapeFilter(categories=_CAT_REAL, mask=_CAT_REAL | _CAT_GHOST | _CAT_WALL),
                pymunk.ShapeFilter(categories=_CAT_GHOST, mask=_CAT_REAL),
                pymunk.ShapeFilter(categories=_CAT_WALL, mask=_CAT_REAL))

    def _circle(self, body, radius, offset=(0.0, 0.0), filt=None):
        c = pymunk.Circle(body, float(radius), offset)
        c.friction = self._mu_shape
        c.elasticity = self._e_shape
        c.filter = filt
        return c

    def _build(self, dyn: dict | None) -> None:
        """The space and its bodies, from the system (``dyn`` None) or from a saved state
        (``restore``). Rows, in Chipmunk's native order: [walls (driver, body)...][grains][ghosts]."""
        self.space = self._new_space()
        f_real, f_ghost, f_wall = self._filters()
        self._f_ghost = f_ghost
        self._rbody: list = []          # body of each native row (for the consistency check)
        pos, vel, om, wall_state, ghosts = self._initial_state(dyn)
        self._add_walls(wall_state, f_wall)
        self._add_grains(pos, vel, om, f_real)
        self._init_ghost_tables()
        if ghosts is None:
            ghosts = self._initial_ghosts(pos)
        full = np.zeros((self.N, self._stride))
        full[:, self._cx:self._cx + 2] = pos
        full[:, self._cvx:self._cvx + 2] = vel
        full[:, self._cw] = om
        self._wall_rows = [w.row for w in self.walls]
        self._ad = self._ids = np.zeros(0, np.int64)   # of the rows' bodies (_body_arrays)
        self._yexact = False
        self._map_velocities()
        self._hash_ids()
        self._add_ghosts(ghosts[0], ghosts[1], full)
        self._apply_wall_forces(np.array([w.body.velocity.y for w in self.walls]))

    def _new_space(self) -> pymunk.Space:
        sp = pymunk.Space()
        sp.iterations = int(self.numerics.iterations)
        sp.collision_persistence = 1
        sp.collision_slop = float(self.numerics.slop_d)
        sp.collision_bias = (1.0 - float(self.numerics.overlap_correction)) ** (1.0 / self.dt)
        sp.solver_mode = pymunk.SolverMode.AUTO
        sp.gravity = (float(self.g[0]), float(self.g[1]))
        sp.damping = 1.0
        return sp

    def _initial_state(self, dyn: dict | None):
        """Clock, Lees-Edwards offset, box height, barostat and sums from the system or the
        saved state; return the grains' (positions, velocities, spins), the walls' saved
        states (or None) and the saved ghosts (grains, codes; or None), internal units."""
        s, L = self.system, self._L
        if dyn is None:
            self._time = 0.0
            self.steps = 0
            self.off_w = (s.x_offset / L) % self.lx
            self.n_wrap = 0
            pos = np.asarray(s.positions, float) / L
            vel = np.asarray(s.velocities, float) * self._T / L
            om = np.asarray(s.omega, float) * self._T
            self._acc = _Sums()
            self.hdot = 0.0
            return pos, vel, om, None, None
        self._time = float(dyn["time"])
        self.steps = int(dyn["steps"])
        self.off_w = float(dyn["off_w"])
        self.n_wrap = int(dyn["n_wrap"])
        self.ly = float(dyn["ly"])
        pos, vel, om = (np.array(dyn[k], float) for k in ("pos", "vel", "omega"))
        wall_state = np.asarray(dyn["walls"], float)
        ghosts = (np.asarray(dyn["g_grain"], np.int64), np.asarray(dyn["g_code"], np.int64))
        self._acc = _Sums.from_array(dyn["acc"])
        self.hdot = float(dyn["hdot"])
        self._kin_yy = float(dyn["kin_yy"])
        return pos, vel, om, wall_state, ghosts

    def _add_walls(self, wall_state, f_wall) -> None:
        """The walls' bodies (a pressed wall: its driver first), grains and groove joints;
        ``wall_state``: (walls, 5) saved (x, y, vx, vy, driver x), or None (from the system)."""
        s, L, sp = self.system, self._L, self.space
        self.walls = [_Wall(w, k, self.lx, L, self._M, self._T) for k, w in enumerate(s.walls)]
        for w in self.walls:
            y0 = float(s.walls[w.index].y) / L
            ws = wall_state[w.index] if wall_state is not None else (0.0, y0, w.vx, 0.0, 0.0)
            joint = None
            if w.pressed:
                drv = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                drv.position = (float(ws[4]), y0)
                drv.velocity = (w.vx, 0.0)
                body = pymunk.Body(w.mass, float("inf"))
                body.position = (float(ws[0]), float(ws[1]))
                body.velocity = (w.vx, float(ws[3]))
                big = 1e3 * (self.lx + self.ly + 10.0)
                joint = pymunk.GrooveJoint(drv, body, (0.0, -big), (0.0, big), (0.0, 0.0))
                sp.add(drv)
                w.driver, w.driver_row = drv, len(self._rbody)
                self._rbody.append(drv)
            else:
                body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
                body.position = (float(ws[0]), float(ws[1]))
                body.velocity = (w.vx, 0.0)
            shapes = [self._circle(body, r, (x, 0.0), f_wall) for x, r in zip(w.copy_x, w.copy_r)]
            sp.add(body, *shapes)
            w.body, w.row = body, len(self._rbody)
            self._rbody.append(body)
            if joint is not None:
                sp.add(joint)
                w.joint = joint
        self._pressed = [w for w in self.walls if w.pressed]
        self._nw = len(self._rbody)

    def _add_grains(self, pos, vel, om, f_real) -> None:
        for i in range(self.N):
            b = pymunk.Body(float(self.m[i]), float(self.moment[i]))
            b.position = (float(pos[i, 0]), float(pos[i, 1]))
            b.velocity = (float(vel[i, 0]), float(vel[i, 1]))
            b.angular_velocity = float(om[i])
            self.space.add(b, self._circle(b, self.r[i], filt=f_real))
            self._rbody.append(b)

    def _init_ghost_tables(self) -> None:
        """Empty ghost tables (aligned with the ghost rows) and the images' state."""
        self._g_grain = np.zeros(0, np.int64)
        self._g_code = np.zeros(0, np.int64)
        self._H = np.zeros((0, _NH))
        self._g_active = np.zeros(0, bool)
        self._ai = np.zeros(0, np.int64)        # active ghost slots
        self._groups = None
        self._ag = np.zeros(0, np.int64)        # their grains
        self._g_obj: list = []
        self._g_joint: list = []                 # constraints joining a ghost to its grain
        self._g_c: list = []                     # offset carrier body of each slot (Lees-Edwards)
        self._g_cp: list = []                    # its cpBody (cffi pointer)
        self._g_bid = np.zeros(0, np.uint64)     # body id of each slot's ghost
        self._nimg = np.zeros(self.N, np.int64)  # joined images of each grain
        self._ny = np.zeros(self.N, np.int64)    # of which y images (each with a carrier)
        self._gs = 2 if self.periodic_y else 1   # body rows per ghost slot (ghost, carrier)
        self._vo = np.array([self.gdot * self.ly, self.hdot])   # y-image offset in the joints
        self._vo0, self._vo1 = float(self._vo[0]), float(self._vo[1])   # the same, as floats
        self._mis = [0.0, 0.0]                   # image shift change not carried by _vo
        self._vo_sync = self.hdot                # the carriers' bias gives (gdot ly, _vo_sync)
        self._ids_cache = None
        self._ajb = pb.Buffer()
        self._arb_views = (-1, -1, self._ajb._int_arr, self._ajb._float_arr)
        self._until_sync = 0
        self._last_sync = False
        self._g_grain_solve = np.zeros(0, np.int64)
        self._mass_dirty: list = []              # grains whose mass shares changed (_set_masses)
        self._gmark = np.zeros(self.N, bool)
        self._hasx = np.zeros(self.N, bool)
        self._hasy = np.zeros((self.N, 4), bool)    # y images kk = -2..1 (kk = code + n_wrap)
        self._flags_wrap = self.n_wrap

    def _initial_ghosts(self, pos):
        """(grains, codes) of the ghosts the grains at ``pos`` need (a run's start)."""
        x, y = pos[:, 0], pos[:, 1]
        gx = np.flatnonzero(x < self.w_in)
        gg, gc = [gx], [np.full(len(gx), _XCODE, np.int64)]
        if self.periodic_y:
            yg, yk = self._y_candidates(x, y)
            gg.append(yg)
            gc.append(yk - self.n_wrap)
        return np.concatenate(gg), np.concatenate(gc)

    # ------------------------------------------------------------------ ghosts
    def _y_candidates(self, x, y):
        """(grain, kk) of the y images needed by grains within w_in of the bottom."""
        gy = np.flatnonzero(y < self.w_in)
        if len(gy) == 0:
            return gy, gy
        kk = np.arange(-2, 2)
        xi = x[gy, None] + self.off_w + kk[None, :] * self.lx
        ok = (xi >= -self.w_in) & (xi < self.lx + self.w_in)
        i, j = np.nonzero(ok)
        return gy[i], kk[j]

    def _shifts(self, codes: np.ndarray):
        """Position shifts (G, 2) and velocity offsets (G, 2) of ghosts with these codes."""
        isx = codes == _XCODE
        sh = np.zeros((len(codes), 2))
        vo = np.zeros((len(codes), 2))
        sh[:, 0] = np.where(isx, self.lx, self.off_w + (codes + self.n_wrap) * self.lx)
        if self.periodic_y:
            sh[:, 1] = np.where(isx, 0.0, self.ly)
            vo[:, 0] = np.where(isx, 0.0, self.gdot * self.ly)
            vo[:, 1] = np.where(isx, 0.0, self.hdot)
        return sh, vo

    def _add_ghosts(self, gg, gc, grains_full) -> None:
        """Append ghosts (grain gg, code gc); ``grains_full`` (N, stride) full grain records."""
        if len(gg) == 0:
            return
        cx, cvx, cw = self._cx, self._cvx, self._cw
        sh, vo = self._shifts(gc)
        H = np.empty((len(gg), _NH))
        H[:, _HP] = grains_full[gg, cx:cx + 2] + sh
        H[:, _HV] = grains_full[gg, cvx:cvx + 2] + vo
        H[:, _HW] = grains_full[gg, cw]
        H[:, _HO] = vo[:, 0]
        H[:, _HOY] = vo[:, 1]
        ppos = H[:, _HP].copy()
        slot0 = len(self._g_obj)
        for k in range(len(gg)):
            i = int(gg[k])
            b = pymunk.Body(float(self.m[i]), float(self.moment[i]))
            b.position = (float(ppos[k, 0]), float(ppos[k, 1]))
            b.velocity = (float(H[k, 2]), float(H[k, 3]))
            b.angular_velocity = float(H[k, _HW])
            c = self._circle(b, self.r[i], filt=self._f_ghost)
            self.space.add(b, c)
            self._rbody.append(b)
            self._g_obj.append((b, c))
            self._g_joint.append(None)
            self._g_bid = np.append(self._g_bid, np.uint64(b.id))
            if self.periodic_y:
                cb = pymunk.Body(float(self.m[i]), float("inf"))
                self.space.add(cb)
                self._rbody.append(cb)
                self._g_c.append(cb)
                self._g_cp.append(cb._body)
            if gc[k] == _XCODE:
                self._hasx[i] = True
            else:
                kk = int(gc[k]) + self.n_wrap
                if -2 <= kk <= 1:
                    self._hasy[i, kk + 2] = True
        H[:, _HP] += H[:, _HV] * self.dt
        self._g_grain = np.concatenate([self._g_grain, gg])
        self._g_code = np.concatenate([self._g_code, gc])
        for k in range(len(gg)):
            i = int(gg[k])
            if gc[k] != _XCODE:        # carrier: far behind its grain, moving with the image
                cb = self._g_c[slot0 + k]
                cb.angle = 0.0
                cb.position = (float(grains_full[i, cx] - vo[k, 0] * self._cs * self.dt / _KC - _RA),
                               float(grains_full[i, cx + 1] - vo[k, 1] * self._cs * self.dt / _KC))
                cb.velocity = (float(H[k, 2]), float(H[k, 3]))
            self._join(slot0 + k, i, int(gc[k]))
        self._set_masses(gg)
        self._H = np.concatenate([self._H, H])
        self._g_active = np.concatenate([self._g_active, np.ones(len(gg), bool)])
        self._map_velocities()
        self._hash_ids()
        self._update_active()

    def _map_velocities(self) -> None:
        """A NumPy view of the bodies' velocities and spins in Chipmunk's memory (``_R``).

        ``pymunk.batch.set_space_bodies`` sets every body through ``cpBodySetVelocity`` and
        ``cpBodySetAngularVelocity`` (each wakes the body and walks its arbiters), while a
        fast step changes only the few hundred rows of the fold.
        Fast steps read and write those rows in one view of the address range of the bodies'
        ``cpBody`` structs (fields ``v``, ``w``; sleeping is off, so not waking the bodies
        changes nothing): ``_rix[row]`` are the indices of (vx, vy, w) of a row's body in
        ``_R``. The layout is checked for every body against pymunk.batch, with a test
        pattern written through it and then the velocities restored; called again when
        bodies are added (they are never removed, so the memory stays theirs).
        """
        self._body_arrays()
        ad = self._ad
        lo = int(ad.min())
        span = max(_RAW_SPAN, _RAW_COG + 2, _RAW_P + 2, _RAW_V + 2, _RAW_A + 1, _RAW_W + 1, _RAW_T + 6)
        raw = ffi.buffer(ffi.cast("char *", lo), int(ad.max()) - lo + 8 * span)
        R = np.frombuffer(raw, np.float64)
        base = ((ad - lo) // 8)[:, None]
        self._rix = base + np.array([_RAW_V, _RAW_V + 1, _RAW_W])
        self._map_positions(R, base)
        fl = pb.BodyFields.VELOCITY | pb.BodyFields.ANGULAR_VELOCITY
        lay = pb.get_body_layout(fl)
        c = [lay[pb.BodyFields.VELOCITY][0], lay[pb.BodyFields.VELOCITY][0] + 1,
             lay[pb.BodyFields.ANGULAR_VELOCITY][0]]
        b = pb.Buffer()
        pb.get_space_bodies(self.space, fl, b)
        B = np.frombuffer(b.float_buf(), np.float64).reshape(-1, lay.float_stride)
        saved = B.copy()
        B[:, c] = np.arange(B.shape[0] * 3.0).reshape(-1, 3) + 0.25
        pb.set_space_bodies(self.space, fl, b)
        ok = bool(np.all((ad - lo) % 8 == 0)) and np.array_equal(R[self._rix], B[:, c])
        B[:] = saved
        pb.set_space_bodies(self.space, fl, b)
        if not ok:
            raise RuntimeError(f"Chipmunk's cpBody layout changed (pymunk {pymunk.version}): velocity "
                               "and spin are not at the doubles 10, 11, 15; update the adapter")
        self._R = R
        self._wall_vy = self._rix[self._wall_rows, 1]
        if len(self._ai):                        # (the bodies' addresses are new)
            self._fold_rec = self._rix[self._fold_rows].ravel()

    def _map_positions(self, R, base) -> None:
        """Positions and angles in the view ``_R`` of the body structs, for the sync steps.

        ``pymunk.batch.set_space_bodies`` sets a position through ``cpBodySetPosition``, which
        wakes the body, walks its arbiters and sets ``p`` and the transform; with the centre of
        gravity at the body's origin (``cog = 0``: no shape of the adapter has a mass) that is
        ``p = (tx, ty) = position``, the rotation part of the transform unchanged (it follows
        the angle, which is not changed). Sync steps write those four doubles of every row
        (``_rix_pw``) and read position, velocity and spin in the layout of ``_BF``
        (``_rix_read``; ``cpBodyGetPosition`` is the transform's translation); the carriers'
        angle is reset with the rotation part (``_rix_rot``: a = 0, rotation (1, 0, -0, 1),
        what ``cpBodySetAngle(0)`` writes). Checked here for every body against pymunk.batch
        with a test pattern of positions and angles, then restored (bit for bit: checked too).
        """
        T = _RAW_T
        self._rix_pw = base + np.array([_RAW_P, _RAW_P + 1, T + 4, T + 5])
        self._rix_rot = base + np.array([_RAW_A, T, T + 1, T + 2, T + 3])
        cols = np.full(self._stride, -1)
        cols[self._cx:self._cx + 2] = (T + 4, T + 5)
        cols[self._cvx:self._cvx + 2] = (_RAW_V, _RAW_V + 1)
        cols[self._cw] = _RAW_W
        if np.any(cols < 0):
            raise RuntimeError(f"pymunk.batch body layout changed ({pb.get_body_layout(_BF).fields}); "
                               "update the adapter")
        self._rix_read = base + cols
        fl = pb.BodyFields.POSITION | pb.BodyFields.ANGLE
        lay = pb.get_body_layout(fl)
        cp, ca = lay[pb.BodyFields.POSITION][0], lay[pb.BodyFields.ANGLE][0]
        b = pb.Buffer()
        pb.get_space_bodies(self.space, fl, b)
        B = np.frombuffer(b.float_buf(), np.float64).reshape(-1, lay.float_stride)
        saved = B.copy()
        n = len(B)
        pos = np.column_stack([np.arange(n) + 0.5, -0.25 - np.arange(n)])
        ang = 0.1 + 1e-3 * np.arange(n)
        B[:, cp:cp + 2] = pos
        B[:, ca] = ang
        pb.set_space_bodies(self.space, fl, b)
        rot = np.column_stack([np.cos(ang), np.sin(ang), -np.sin(ang), np.cos(ang)])
        ok = (n == len(base) and np.array_equal(R[self._rix_pw], np.hstack([pos, pos]))
              and np.array_equal(R[self._rix_rot[:, 0]], ang)
              and np.allclose(R[self._rix_rot[:, 1:]], rot, rtol=0.0, atol=1e-15)
              and not np.any(R[base + np.array([_RAW_COG, _RAW_COG + 1])]))
        B[:] = saved
        pb.set_space_bodies(self.space, fl, b)
        sp = saved[:, cp:cp + 2]
        ok = ok and np.array_equal(R[self._rix_pw], np.hstack([sp, sp])) and \
            np.array_equal(R[self._rix_rot[:, 0]], saved[:, ca])
        if not ok:
            raise RuntimeError(f"Chipmunk's cpBody layout changed (pymunk {pymunk.version}): cog, p, "
                               "angle and transform are not at the doubles 6-9, 14, 17-22, or a "
                               "centre of gravity is not at its body's origin; update the adapter")

    def _hash_ids(self) -> None:
        """A hash of the body ids, ``(id >> s) & (2^k - 1)`` (``_id_hash``), without collisions
        among the bodies of the space if one with ``k <= 22`` exists (``_yexact``): the seam
        filter (``_seam_barostat``) then needs no check of its candidates, and the contact virial
        finds the bodies' rows in ``_rowtab``. ``_ytab`` (length 2^k) marks the y images
        (``_update_active``); called again when bodies are added (the last hash is tried first)."""
        self._body_arrays()
        ids = self._ids
        low = int(np.bitwise_or.reduce(ids))
        sh = (low & -low).bit_length() - 1 if low else 0       # bits below are 0 in every id
        tries = [self._yhash] if self._yexact else []
        tries += [(sh, k) for k in range(max(12, len(ids).bit_length()), 23)]
        best = next((t for t in tries if len(np.unique((ids >> t[0]) & ((1 << t[1]) - 1))) == len(ids)),
                    None)
        self._yexact = best is not None
        self._yhash = best or (sh, 16)
        self._ytab = np.zeros(1 << self._yhash[1], bool)
        self._yh = np.zeros(0, np.int64)          # the marked slots
        self._rowtab = np.zeros(1 << self._yhash[1], np.int64)
        self._rowtab[self._id_hash(ids)] = np.arange(len(ids))

    def _body_arrays(self) -> None:
        """Addresses of the rows' cpBody structs (``_ad``) and the rows' body ids (``_ids``),
        extended to the rows added since the last call."""
        new = self._rbody[len(self._ids):]
        if new:
            self._ad = np.concatenate([self._ad, [int(ffi.cast("uintptr_t", b._body)) for b in new]])
            self._ids = np.concatenate([self._ids, [b.id for b in new]])

    def _id_hash(self, ids: np.ndarray) -> np.ndarray:
        sh, k = self._yhash
        h = ids.view(np.int64) >> sh
        h &= (1 << k) - 1
        return h

    def _join(self, slot: int, i: int, code: int) -> None:
        """Make the ghost in ``slot`` and its grain ``i`` one body inside Chipmunk's solve.

        Joints without position correction (``max_bias = 0``) hold the ghost at its grain's
        velocity (plus the image offset) and spin *during* the solver iterations, so the
        impulses of the seam contacts and of the grain's own contacts are solved together.
        An x image: a pivot (anchors at the centres) and a gear joint. A Lees-Edwards y
        image moves ``_vo = (gdot ly, hdot)`` faster: a shapeless carrier body sits
        ``s _vo dt / _KC`` behind the grain, a pivot with bias coefficient ``_KC`` (its
        anchor on the carrier ``_RA`` beside the centre, so the carrier's spin adds to the y
        offset) makes it move ``_vo`` faster than the grain, a second pivot (no bias)
        carries the ghost with it, and a gear joint keeps the spins equal. All bodies of a
        grain share its mass equally (the moment between the grain and its images;
        ``_set_masses``), so together they are the grain.

        The joints are Chipmunk's constraints made without pymunk's wrapper objects (what
        ``pymunk.PivotJoint`` / ``GearJoint`` make, with their settings, and ``Space.add`` /
        ``remove`` do: ``_new_constraint``), a few per sync.
        """
        gb = self._g_obj[slot][0]._body
        rb = self._rbody[self._nw + i]._body
        gj = _new_constraint(lib.cpGearJointNew(rb, gb, 0.0, 1.0), max_bias=0.0)
        if code == _XCODE:
            pj = _new_constraint(lib.cpPivotJointNew2(rb, gb, (0.0, 0.0), (0.0, 0.0)), max_bias=0.0)
            jj = (pj, gj)
        else:
            cb = self._g_cp[slot]
            pc = _new_constraint(lib.cpPivotJointNew2(rb, cb, (0.0, 0.0), (_RA, 0.0)),
                                 error_bias=(1.0 - _KC) ** (1.0 / self.dt))
            pj = _new_constraint(lib.cpPivotJointNew2(cb, gb, (0.0, 0.0), (0.0, 0.0)), max_bias=0.0)
            jj = (pc, pj, gj)
            self._ny[i] += 1
        sp = self.space._space
        for j in jj:
            lib.cpSpaceAddConstraint(sp, j)
        self._g_joint[slot] = jj
        self._nimg[i] += 1

    def _unjoin(self, slot: int) -> None:
        jj = self._g_joint[slot]
        if jj is None:
            return
        sp = self.space._space
        for j in jj:
            lib.cpSpaceRemoveConstraint(sp, j)
        self._g_joint[slot] = None                 # (freed with the last reference)
        i = int(self._g_grain[slot])
        self._nimg[i] -= 1
        if len(jj) == 3:
            self._ny[i] -= 1
        b = self._g_obj[slot][0]._body
        lib.cpBodySetMass(b, float(self.m[i]))
        lib.cpBodySetMoment(b, float(self.moment[i]))

    def _set_masses(self, grains) -> None:
        """Share each grain's mass among its body, its joined images and their carriers (after
        ``_join`` and ``_unjoin``; the shares depend only on the joints in place, so one call
        after all of a sync's changes does)."""
        g = np.array(sorted(set(np.asarray(grains).tolist())), np.int64)
        if len(g) == 0:
            return
        nimg = self._nimg[g]
        share = dict(zip(g.tolist(), zip((self.m[g] / (1 + nimg + self._ny[g])).tolist(),
                                         (self.moment[g] / (1 + nimg)).tolist())))
        setm, seti = lib.cpBodySetMass, lib.cpBodySetMoment
        for i, (m, mo) in share.items():
            rb = self._rbody[self._nw + i]._body
            setm(rb, m)
            seti(rb, mo)
        mark = self._gmark                       # the slots of these grains
        mark[g] = True
        slots = mark.take(self._g_grain).nonzero()[0]
        mark[g] = False
        for k in slots.tolist():
            jj = self._g_joint[k]
            if jj is not None:
                m, mo = share[int(self._g_grain[k])]
                b = self._g_obj[k][0]._body
                setm(b, m)
                seti(b, mo)
                if len(jj) == 3:
                    setm(self._g_cp[k], m)

    def _update_active(self) -> None:
        """Tables of the active ghosts, made again whenever ghosts are added, parked or reused."""
        ai = np.flatnonzero(self._g_active)
        ag = self._g_grain[ai]
        isy = self._g_code[ai] != _XCODE
        y, x = np.flatnonzero(isy), np.flatnonzero(~isy)
        nimg = self._nimg[ag]
        self._ai, self._ag, self._a_y = ai, ag, y
        self._ai_y, self._ag_y = ai[y], ag[y]
        self._a_ws = ws = 1.0 / (1 + nimg)                     # spin weight of an image
        wv = 1.0 / (1 + nimg + self._ny[ag])                    # velocity weight of a body
        self._yids = self._g_bid[self._ai_y]
        # the y images in the hash table of the body ids (the seam filter, _seam_barostat)
        self._ytab[self._yh] = False
        self._yh = self._id_hash(self._yids)
        self._ytab[self._yh] = True
        ug, inv, rank = _image_ranks(ag)
        R = int(rank.max()) + 1 if len(ai) else 0
        # groups of active ghosts whose grains are distinct (a grain in a corner of a
        # Lees-Edwards cell has several images), for the sync step's position corrections:
        # (ghosts, -, their grains)
        self._groups = None
        if R > 1:
            self._groups = [(k, None, ag[k]) for k in (np.flatnonzero(rank == r) for r in range(R))]
        self._fold_tables(ai, y, x, ug, inv, rank, R, ws, wv)

    def _fold_tables(self, ai, y, x, ug, inv, rank, R, ws, wv) -> None:
        """The buffers and views of ``_fold_velocities`` (``_fold``, ``_off3``, ``_fold_rows``,
        ``_fold_rec``) for the active ghosts ``ai`` (``y``, ``x``: the y and x images among
        them; ``ug``, ``inv``, ``rank``, ``R``: ``_image_ranks`` and the number of ranks;
        ``ws``, ``wv``: spin and velocity weights of each ghost's bodies).

        The fold gathers the distinct grains ``ug`` (U records of (vx, vy, w)) and then
        E = G + Y "entries": the y images, their carriers (in the same order), the x images.
        With the y entries first, the carriers' share is added to their images, and the y
        offset and the carriers' spin are written, as plain slices.
        """
        G, Y, U = len(ai), len(y), len(ug)
        E = G + Y
        e_gh = np.concatenate([y, y, x])             # the ghost each entry belongs to
        a_e = ai[e_gh]
        ent = np.empty(G, np.int64)                  # entry of each active ghost
        ent[y] = np.arange(Y)
        ent[x] = np.arange(2 * Y, E)
        rows = a_e * self._gs
        rows += self._nw + self.N
        rows[Y:2 * Y] += 1                           # the carriers: the row after their ghost's
        self._fold_rows = np.concatenate([self._nw + ug, rows])
        w = np.empty((E, 3))
        w[:, :2] = wv[e_gh, None]
        w[:, 2] = ws[e_gh]
        # A carrier has no spin: its spin is compared with itself and weighted -0.0, which
        # gives (+0.0 - 0.0) * -0.0 = -0.0, the neutral element of + (the carriers' share is
        # then added to their images, spin included, as one contiguous slice)
        w[Y:2 * Y, 2] = -0.0
        off = np.zeros((E, 3))                       # velocity offsets of the entries
        off[:, :2] = self._H[a_e, _HO:_HOY + 1]
        # Each grain adds its images' shares in slot order (rank 0, 1, ...: the order of the
        # sums is part of the trajectory); a grain without an image of that rank adds -0.0, the
        # neutral element of +, from the entry E of the difference buffer.
        pr = np.full((R, U), E, np.int64)
        pr[rank, inv] = ent
        pr *= 3
        D = np.empty(3 * E + 3)
        D[3 * E:] = -0.0
        X = np.empty(3 * (U + E))
        T = np.empty((R, 3 * U))
        c3 = np.arange(3)
        inv3 = inv[e_gh]
        inv3 *= 3
        inv3 = (inv3[:, None] + c3).ravel()
        inv3x = inv3.copy()                          # the same, in X: a carrier's spin is its own
        inv3x[3 * Y + 2:6 * Y:3] = np.arange(3 * (U + Y) + 2, 3 * (U + 2 * Y), 3)
        X3e, off3 = X[3 * U:].reshape(E, 3), off.reshape(E, 3)
        self._fold = (X, X[:3 * U], X[3 * U:], D, D[:3 * E], np.empty(3 * E), inv3x, inv3,
                      off.ravel(), w.ravel(), D[:3 * Y], D[3 * Y:6 * Y],
                      (pr[:, :, None] + c3).reshape(R, 3 * U), T, list(T),
                      X3e[:2 * Y, 1], off3[:2 * Y, 1], X3e[Y:2 * Y, 2], Y > 0)
        self._off3 = off3
        # the records (vx, vy, w) the fold gathers, in the view of the body structs
        self._fold_rec = self._rix[self._fold_rows].ravel()

    def _set_y_offset(self) -> None:
        """The y images' (and their carriers') velocity offset is ``_vo``."""
        Y = len(self._a_y)
        self._off3[:2 * Y, :2] = self._vo

    def _set_flags(self, slots, value: bool) -> None:
        for k in slots:
            i, code = int(self._g_grain[k]), int(self._g_code[k])
            if code == _XCODE:
                self._hasx[i] = value
            else:
                kk = code + self.n_wrap
                if -2 <= kk <= 1:
                    self._hasy[i, kk + 2] = value

    def _park(self, slots, Ah, Ac=None) -> None:
        """Retire ghost slots: park their bodies far below the box, at rest, in the buffer."""
        if len(slots) == 0:
            return
        self._set_flags(slots, False)
        for k in slots:
            self._unjoin(int(k))
        self._mass_dirty.append(self._g_grain[slots])    # (_set_masses: by the caller)
        self._g_active[slots] = False
        cx, cvx = self._cx, self._cvx
        park = np.column_stack([3.0 * slots.astype(float), np.full(len(slots), -1e5 - 10 * self.ly)])
        Ah[slots, cx:cx + 2] = park
        Ah[slots, cvx:cvx + 3] = 0.0
        if Ac is not None:
            Ac[slots, cvx:cvx + 3] = 0.0
        self._H[slots, 2:] = 0.0

    def _reuse(self, new_g, new_c, Ag, Ah):
        """Put new ghosts on parked slots (set in the buffer); return those left over."""
        free = np.flatnonzero(~self._g_active)
        n = min(len(free), len(new_g))
        if n == 0:
            return new_g, new_c
        slots, gg, gc = free[:n], new_g[:n], new_c[:n]
        for k, i in zip(slots, gg):
            b, c = self._g_obj[k]
            if self._g_grain[k] != i:
                c.unsafe_set_radius(float(self.r[i]))
        self._g_grain[slots], self._g_code[slots] = gg, gc
        self._g_active[slots] = True
        self._set_flags(slots, True)
        for k, i, c in zip(slots, gg, gc):
            self._join(int(k), int(i), int(c))
        self._mass_dirty.append(gg)                      # (_set_masses: by the caller)
        cx, cvx = self._cx, self._cvx
        sh, vo = self._shifts(gc)
        self._H[slots, _HO:_HOY + 1] = vo
        hv = Ag[gg, cvx:cvx + 3]
        hv[:, :2] += vo
        Ah[slots, cx:cx + 2] = Ag[gg, cx:cx + 2] + sh
        Ah[slots, cvx:cvx + 3] = hv
        return new_g[n:], new_c[n:]

    def _refresh_y_flags(self) -> None:
        self._hasy[:] = False
        isy = (self._g_code != _XCODE) & self._g_active
        kk = self._g_code[isy] + self.n_wrap
        ok = (kk >= -2) & (kk <= 1)
        self._hasy[self._g_grain[isy][ok], kk[ok] + 2] = True
        self._flags_wrap = self.n_wrap

    def _apply_wall_forces(self, vy) -> None:
        for w in self._pressed:
            v = float(vy[w.index])
            w.f_applied = w.sign * self.P * self.lx - w.damping * v
            w.body.force = (0.0, w.f_applied)
            w.vy_set = v

    # ------------------------------------------------------------------ stepping
    def step(self, n: int = 1) -> None:
        """Advance ``n`` time steps."""
        t = _time.perf_counter()
        n = int(n)
        for k in range(n):
            if k == n - 1:           # every call ends on a full (sync) step
                self._until_sync = 1
            ta = _time.perf_counter()
            self.space.step(self.dt)
            self._t_space += _time.perf_counter() - ta
            if self.periodic_y:
                self._mis[0] += (self.gdot * self.ly - self._vo0) * self.dt
                self._mis[1] += (self.hdot - self._vo1) * self.dt
                self.off_w += self.gdot * self.ly * self.dt
                self.ly += self.hdot * self.dt
                if not 0.0 <= self.off_w < self.lx:
                    nw = math.floor(self.off_w / self.lx)
                    self.off_w -= nw * self.lx
                    self.n_wrap += nw
            self._last_sync = self._until_sync <= 1
            if self._last_sync:
                self._sync_step(n - 1 - k or n)     # the next call: likely as long as this one
            else:
                self._until_sync -= 1
                if k == n - 2:
                    self._until_sync = 1
                self._fast_step()
            self._time += self.dt
            self.steps += 1
        self._t_total += _time.perf_counter() - t
        self._steps_timed += int(n)

    def _fold_velocities(self, R, dvo=None) -> None:
        """Give each grain the mean velocity (spin) of its joined bodies, re-sync the images.

        ``R``: the view of the body structs (``_map_velocities``). The joints keep the bodies
        together to the solver's tolerance; the mean (equal masses) conserves the momentum
        exactly. Parked ghosts are left alone. ``dvo``: change of the y images' y velocity
        offset at this step (their ghosts and carriers get it on top of the re-synced
        velocity, and ``_vo1`` becomes their offset; the carriers' spin ``_cspin`` makes their
        pivots carry it).

        The rows involved (the distinct grains with images, the ghosts, the carriers) are read
        in one gather and written in one scatter of the view; every other step works in place
        on the buffers and views ``_update_active`` made (``_fold``): about 15 NumPy calls,
        none of which allocates.
        """
        (X, V, Xe, Dn, D, T1, inv3x, inv3, off, w, dy, dc, pr, T, Tr, hy, offy, hs,
         has_y) = self._fold
        rec = self._fold_rec
        R.take(rec, out=X, mode="clip")          # (indices of _rix: in R)
        X.take(inv3x, out=T1, mode="clip")       # each entry's grain
        np.subtract(Xe, T1, out=D)               # image (carrier) minus its grain
        D -= off
        D *= w
        if has_y:
            dy += dc                             # the carriers' share goes with their images
        Dn.take(pr, out=T, mode="clip")
        for t in Tr:                             # the images of each grain, in slot order
            V += t
        V.take(inv3, out=Xe, mode="clip")        # the images and carriers: from their grains
        Xe += off
        if has_y:
            if dvo is not None:
                hy += dvo                        # vy of the y images and carriers
                offy[...] = self._vo1            # their offset from now on (_set_y_offset)
            hs[...] = self._cspin
        R[rec] = X                               # (not put: it may copy the whole buffer)

    def _arbiter_impulses(self):
        """Body ids (contacts, 2: a, b) and impulse on a (contacts, 2) of every contact of the
        last step.

        Views into a reused buffer: valid until the next call.
        """
        ab = self._ajb
        ab.clear()
        tb = _time.perf_counter()
        pb.get_space_arbiters(self.space, _AFJ, ab)
        self._t_io += _time.perf_counter() - tb
        v = self._arb_views
        ia, fa = v[2], v[3]
        if ia.max != v[0] or fa.max != v[1]:     # the arrays were reallocated
            v = self._arbiter_views()
        M = ia.num >> 1
        return v[4][:M], v[5][:M]

    def _arbiter_views(self):
        """NumPy views of the whole arrays of the buffer ``_arbiter_impulses`` reads into.

        ``pymunk.batch.Buffer`` keeps its data in two growing C arrays (``num`` used of ``max``,
        at ``arr``; pymunk's ``pmIntArrayPush`` / ``pmFloatArrayPush`` reallocate ``arr`` only
        when they raise ``max``); views of their full length are made again when one of them
        grows, instead of two ``np.frombuffer`` per step. Checked against the buffer's own
        ``int_buf`` / ``float_buf`` whenever made.
        """
        ab = self._ajb
        ia, fa = ab._int_arr, ab._float_arr
        if ffi.sizeof("uintptr_t") != 8 or ffi.sizeof("cpFloat") != 8:
            raise RuntimeError("pymunk.batch buffer element sizes changed; update the adapter")
        ni, nf = ia.max // 2 * 2, fa.max // 2 * 2
        ii = np.frombuffer(ffi.buffer(ia.arr, 8 * ia.max), np.uint64)[:ni].reshape(-1, 2)
        J = np.frombuffer(ffi.buffer(fa.arr, 8 * fa.max), np.float64)[:nf].reshape(-1, 2)
        ii_b, J_b = np.frombuffer(ab.int_buf(), np.uint64), np.frombuffer(ab.float_buf(), np.float64)
        M = len(ii_b) // 2
        if not (len(ii_b) == 2 * M == len(J_b) and M <= min(len(ii), len(J))
                and np.array_equal(ii[:M].ravel(), ii_b) and np.array_equal(J[:M].ravel(), J_b)
                and (M == 0 or (np.shares_memory(ii, ii_b) and np.shares_memory(J, J_b)))):
            raise RuntimeError("pymunk.batch.Buffer internals changed (pymunk "
                               f"{pymunk.version}); update the adapter")
        self._arb_views = (ia.max, fa.max, ia, fa, ii, J, ii.view(np.int64))
        return self._arb_views

    def _contact_hash(self, M: int) -> np.ndarray:
        """The hash (``_id_hash``) of the body ids of the last ``_arbiter_impulses``' M contacts,
        rows a and b (contiguous)."""
        h = self._arb_views[6][:M].T.copy()
        h >>= self._yhash[0]
        h &= (1 << self._yhash[1]) - 1
        return h

    def _seam_barostat(self, arb, h=None) -> None:
        """Lees-Edwards barostat, one step: the images above are a virtual wall.

        ``M dhdot/dt = F_seam + (K_yy - P) lx - c hdot`` (explicit Euler, at every step), with
        ``F_seam dt`` the impulse of the last step on the y images (the force of the top grains
        on the images, from their contacts ``arb``: ``_arbiter_impulses``) and ``K_yy`` that of
        the last sync. ``h``: the contacts' ``_contact_hash`` if already made.
        """
        js = 0.0
        y = self._yids
        ii, J = arb
        M = len(ii)
        if len(y) and M:
            if h is None:
                h = self._contact_hash(M)
            t = self._ytab.take(h)                   # (2, contacts): a y image on side a, b
            ca, cb = t[0].nonzero()[0], t[1].nonzero()[0]
            if not self._yexact:                     # the hash has collisions: check the candidates
                ca, cb = ca[np.isin(ii[ca, 0], y)], cb[np.isin(ii[cb, 1], y)]
            # impulse on the images (J acts on body a); order-free sums
            Jy = J[:, 1]
            js += math.fsum(Jy.take(ca).tolist()) - math.fsum(Jy.take(cb).tolist())
        self.hdot += (js + self.dt * ((self._kin_yy - self.P) * self.lx - self.cb * self.hdot)) / self.Mb

    def _contact_virial(self, arb, pos, h=None) -> np.ndarray:
        """sum_c f_c (x) r_c (f on body b, r from a to b, body positions ``pos``), in a fixed order.

        ``h``: the contacts' ``_contact_hash`` if already made."""
        ii, J = arb
        if len(ii) == 0:
            return np.zeros((2, 2))
        n = len(self._rbody)
        if self._yexact:                         # rows from the table of the ids' hash
            ra, rb = self._rowtab.take(self._contact_hash(len(ii)) if h is None else h)
        else:
            if self._ids_cache is None or len(self._ids_cache[0]) != n:
                b = self._idbuf
                b.clear()
                pb.get_space_bodies(self.space, pb.BodyFields.BODY_ID, b)
                ids = np.frombuffer(b.int_buf(), np.uintp).astype(np.uint64)
                order = np.argsort(ids)
                self._ids_cache = (ids[order], order)
            sid, order = self._ids_cache
            ra, rb = order[np.searchsorted(sid, ii[:, 0])], order[np.searchsorted(sid, ii[:, 1])]
        k = np.argsort(np.minimum(ra, rb) * n + np.maximum(ra, rb))   # canonical order (keys distinct)
        f = J.take(k, axis=0) / -self.dt         # (= -J[k] / dt)
        r = pos[rb[k]] - pos[ra[k]]
        return f.T @ r

    def _wall_contact_force(self, vy) -> None:
        for w in self._pressed:
            self._acc.wall_fy += w.mass * (vy[w.index] - w.vy_set) / self.dt - w.f_applied
        self._nacc += 1

    def _fast_step(self) -> None:
        """Velocities and spins only, of the rows the fold changes (in the view ``_R``).

        With the Lees-Edwards barostat, the contact impulses too (the seam impulse of the
        step gives ``hdot`` and the images' velocity offset).
        """
        R = self._R
        if self._pressed:
            vy = R.take(self._wall_vy)
            self._wall_contact_force(vy)
        else:
            self._nacc += 1
        dvo = None
        if self._track:
            self._seam_barostat(self._arbiter_impulses())
            hdot = self.hdot
            dvo = hdot - self._vo1
            self._vo1 = hdot
            self._vo[1] = hdot
            self._cspin = (self._vo_sync - hdot) / _RA
        if len(self._ai):
            self._fold_velocities(R, dvo)
        if self._pressed:
            self._apply_wall_forces(vy)

    @staticmethod
    def _carrier_scale(n: int) -> float:
        """Distance scale of the carriers for an interval of ``n`` steps.

        The carrier-grain pivot corrects the fraction ``_KC`` of its separation per step, so a
        carrier placed ``s _vo dt / _KC`` behind gives the velocity offset ``s _vo (1 -
        _KC)^k`` at the k-th step after the sync; with ``s = n _KC / (1 - (1 - _KC)^n)`` the
        images move exactly ``n _vo dt`` relative to their grains over the interval (the
        velocity offset is ``_vo (1 +- _KC n / 2)``, 1e-5 for 20 steps, within it).
        """
        return 1.0 if n <= 1 else n * _KC / -math.expm1(n * math.log1p(-_KC))

    def _sync_step(self, left: int = _MAX_INTERVAL) -> None:
        """Full step: fold, wrap, barostat, ghost bands, re-sync positions (bulk read/write).

        ``left``: steps to the end of this ``step(n)`` call, or ``n`` at its end (the next sync
        comes at the latest then). The stages share the step's records (``_SyncFrame``) and
        run in this order, each on what the ones before it left there.
        """
        f = self._sync_read()
        wv = self._sync_forces(f)
        self._sync_ghost_drift(f)
        if self.periodic_y:
            self._sync_lees_edwards(f, wv)
        self._sync_wrap_x(f)
        self._sync_drop_ghosts(f)
        new_g, new_c = self._sync_new_ghosts(f)
        if self.periodic_y:
            self._sync_image_offsets(f)
        self._sync_schedule(f, left)
        self._sync_write(f, new_g, new_c)

    def _sync_read(self) -> "_SyncFrame":
        """The fold, then every body's record in the layout of ``_BF`` (from the view of the
        body structs), and the positions at the solve (``_p_solve``, ``_g_grain_solve``)."""
        self._g_grain_solve = self._g_grain.copy()
        if len(self._ai):
            # the fold first, in the view of the body structs as at a fast step (it changes
            # velocities and spins only, which nothing before it here reads)
            self._fold_velocities(self._R)
        A = self._R.take(self._rix_read)
        self._p_solve = A[:, self._cx:self._cx + 2].copy()
        o, N, gs = self._nw, self.N, self._gs
        return _SyncFrame(A=A, Ag=A[o:o + N], Ah=A[o + N::gs], Ac=A[o + N + 1::gs] if gs == 2 else None,
                          ai=self._ai, gg=self._ag, wall_vy=A[self._wall_rows, self._cvx + 1])

    def _sync_forces(self, f: "_SyncFrame"):
        """The pressed walls' contact force; with Lees-Edwards, the contact virial (returned,
        else None) and the seam barostat, from the contact impulses of the step."""
        self._wall_contact_force(f.wall_vy)
        self._acc.steps += self._nacc            # the steps since the last sync, this one included
        self._nacc = 0
        if not self.periodic_y:
            return None
        # contact virial sum_c f_c (x) r_c from the contact impulses (the joints' internal
        # impulses would enter a virial taken from the bodies' momentum changes)
        arb = self._arbiter_impulses()
        h = self._contact_hash(len(arb[0])) if len(arb[0]) and self._yexact else None
        cx = self._cx
        wv = self._contact_virial(arb, f.A[:, cx:cx + 2], h)
        if self._track:
            self._seam_barostat(arb, h)
        return wv

    def _sync_ghost_drift(self, f: "_SyncFrame") -> None:
        """Give the grains the position corrections their ghosts received: the ghost's drift
        from the grain's image (beyond the image's own motion), shared like the mass."""
        if not len(f.ai):
            return
        cx = self._cx
        Ag, gg = f.Ag, f.gg
        f.code = self._g_code[f.ai]
        f.sh, f.vo = self._shifts(f.code)
        dp = f.Ah[f.ai, cx:cx + 2] - Ag[gg, cx:cx + 2] - f.sh
        if len(self._a_y):
            dp[self._a_y] += self._mis
        dp *= self._a_ws[:, None]
        if self._groups is None:
            Ag[gg, cx:cx + 2] += dp
        else:
            for k, _, g in self._groups:
                Ag[g, cx:cx + 2] += dp[k]

    def _sync_lees_edwards(self, f: "_SyncFrame", wv) -> None:
        """Stress sums (contact virial ``wv`` + kinetic), the wrap through the sheared y seam and
        the Galilean shift that keeps the mean peculiar velocity at zero."""
        Ag, m = f.Ag, self.m
        cx, cy, cvx = self._cx, self._cx + 1, self._cvx
        yr = Ag[:, cy] / self.ly - 0.5
        vy = Ag[:, cvx + 1] - self.hdot * yr
        vfl = Ag[:, cvx] - self.gdot * self.ly * yr
        mvf = m * vfl
        kxx, kxy, kyy = float(mvf @ vfl), float(mvf @ vy), float((m * vy) @ vy)
        area = self.lx * self.ly
        self._kin_yy = kyy / area
        # sig[i, j] = sum F_i p_j / A
        acc = self._acc
        acc.sigma_xx += (wv[0, 0] + kxx) / area
        acc.sigma_xy += (wv[0, 1] + kxy) / area
        acc.sigma_yy += (wv[1, 1] + kyy) / area
        acc.stress_samples += 1
        if self.n_wrap != self._flags_wrap:
            self._refresh_y_flags()
        y = Ag[:, cy]
        out = (y >= self.ly) | (y < 0)
        if out.any():
            i = np.flatnonzero(out)
            s = np.where(y[i] >= self.ly, 1.0, -1.0)
            Ag[i, cy] -= s * self.ly
            Ag[i, cx] -= s * self.off_w
            Ag[i, cvx] -= s * (self.gdot * self.ly)
            Ag[i, cvx + 1] -= s * self.hdot
        # Re-labelling a grain that leaves the deforming cell changes the cell's momentum
        # by one image velocity offset (m gdot ly, m hdot); keep the mean peculiar velocity
        # at zero with a uniform (Galilean) shift, which changes no relative velocity.
        if self.gdot != 0 or self.Mb > 0:
            yr = Ag[:, cy] / self.ly - 0.5
            Ag[:, cvx] -= (m @ (Ag[:, cvx] - self.gdot * self.ly * yr)) / self._msum
            Ag[:, cvx + 1] -= (m @ (Ag[:, cvx + 1] - self.hdot * yr)) / self._msum

    def _sync_wrap_x(self, f: "_SyncFrame") -> None:
        """Grains into ``[0, lx)``, wall bodies (and drivers) into ``[-lx/2, lx/2)``."""
        A, Ag, cx, lx = f.A, f.Ag, self._cx, self.lx
        x = Ag[:, cx]
        out = (x < 0) | (x >= lx)
        if out.any():
            i = np.flatnonzero(out)
            xi = np.mod(x[i], lx)
            xi[xi >= lx] -= lx
            Ag[i, cx] = xi
        for w in self.walls:
            for row in (w.row, w.driver_row):
                if row >= 0:
                    if A[row, cx] >= 0.5 * lx:
                        A[row, cx] -= lx
                    elif A[row, cx] < -0.5 * lx:
                        A[row, cx] += lx

    def _sync_drop_ghosts(self, f: "_SyncFrame") -> None:
        """Park the ghosts whose grains left their band (hysteresis: a ghost is made within
        ``w_in`` of the seam and parked beyond ``w_out``)."""
        if not len(f.ai):
            return
        Ag, cx, lx = f.Ag, self._cx, self.lx
        x = Ag[:, cx]
        if self.periodic_y:
            code = f.code
            isx = code == _XCODE
            xg = x[f.gg]
            xi = xg + self.off_w + (code + self.n_wrap) * lx
            ky = (Ag[f.gg, cx + 1] < self.w_out) & (xi >= -self.w_out) & (xi < lx + self.w_out)
            keep = np.where(isx, xg < self.w_out, ky)
        else:
            keep = x[f.gg] < self.w_out
        if not keep.all():
            self._park(f.ai[~keep], f.Ah, f.Ac)
            f.ai = f.ai[keep]
            f.gg = self._g_grain[f.ai]
            f.sh, f.vo = f.sh[keep], f.vo[keep]

    def _sync_new_ghosts(self, f: "_SyncFrame"):
        """Put the kept ghosts back on their grains' images, and the ghosts the grains now
        need on parked slots; return the ghosts left over (grains, codes: new bodies, added
        by ``_sync_write``). Then the masses and the tables of the active ghosts."""
        Ag, Ah, cx, cvx = f.Ag, f.Ah, self._cx, self._cvx
        x = Ag[:, cx]
        cand = np.flatnonzero(x < self.w_in)
        new_g = cand[~self._hasx[cand]]
        new_c = np.full(len(new_g), _XCODE, np.int64)
        if self.periodic_y:
            yg, yk = self._y_candidates(x, Ag[:, cx + 1])
            if len(yg):
                fresh = ~self._hasy[yg, yk + 2]
                new_g = np.concatenate([new_g, yg[fresh]])
                new_c = np.concatenate([new_c, yk[fresh] - self.n_wrap])
        ai, gg = f.ai, f.gg
        if len(ai):
            self._H[ai, _HO:_HOY + 1] = f.vo
            hv = Ag[gg, cvx:cvx + 3]
            hv[:, :2] += f.vo
            Ah[ai, cx:cx + 2] = Ag[gg, cx:cx + 2] + f.sh
            Ah[ai, cvx:cvx + 3] = hv
        if len(new_g):
            new_g, new_c = self._reuse(new_g, new_c, Ag, Ah)
        if self._mass_dirty:
            self._set_masses(np.concatenate(self._mass_dirty))
            self._mass_dirty = []
        self._update_active()
        return new_g, new_c

    def _sync_image_offsets(self, f: "_SyncFrame") -> None:
        """Lees-Edwards: the y images' velocity offset is ``_vo = (gdot ly, hdot)`` again (the
        carriers' bias gives it from now on), the carriers' velocities follow."""
        self._vo[:] = (self.gdot * self.ly, self.hdot)
        self._vo0, self._vo1 = float(self._vo[0]), float(self._vo[1])
        self._vo_sync = self.hdot
        self._cspin = 0.0
        self._mis = [0.0, 0.0]
        self._set_y_offset()
        if len(self._a_y):
            y, g = self._ai_y, self._ag_y
            V = slice(self._cvx, self._cvx + 2)
            f.Ac[y, V] = f.Ag[g, V] + self._vo
            f.Ac[y, self._cw] = 0.0

    def _sync_schedule(self, f: "_SyncFrame", left: int) -> None:
        """The next sync: no grain (nor an image, relative to its partners) moves more than
        ``_MAX_MOVE`` before it; with Lees-Edwards, the carriers placed for that interval."""
        Ag, cx, cvx, dt = f.Ag, self._cx, self._cvx, self.dt
        vmax = float(np.abs(Ag[:, cvx:cvx + 2]).max()) + 1e-12
        if self.periodic_y:      # images above move gdot ly faster than their grains
            low = Ag[:, cx + 1] < self.w_out
            if low.any():                        # (_vo = (gdot ly, hdot) now)
                vmax = max(vmax, float(np.abs(Ag[low, cvx:cvx + 2] + self._vo).max()))
        self._until_sync = int(max(1, min(_MAX_INTERVAL, _MAX_MOVE / (vmax * dt))))
        if self.periodic_y:
            # carriers for the next interval (its length: the call's end may cut it short)
            self._cs = self._carrier_scale(min(self._until_sync, left))
            if len(self._a_y):
                y, g = self._ai_y, self._ag_y
                P = slice(cx, cx + 2)
                f.Ac[y, P] = Ag[g, P] - self._vo * (self._cs * dt / _KC)
                f.Ac[y, cx] -= _RA
                # angle 0 (what cpBodySetAngle(0) writes: the angle and the rotation part)
                self._R[self._rix_rot[self._nw + self.N + self._gs * y + 1]] = (0.0, 1.0, 0.0, -0.0, 1.0)

    def _sync_write(self, f: "_SyncFrame", new_g, new_c) -> None:
        """Positions (p and the transform's translation), velocities and spins into the view
        of the body structs (``_map_velocities``, ``_map_positions``); the new ghosts; the
        pressed walls' forces."""
        A, R, cx, cvx = f.A, self._R, self._cx, self._cvx
        R[self._rix_pw] = A[:, [cx, cx + 1, cx, cx + 1]]
        R[self._rix] = A[:, cvx:cvx + 3]
        if len(new_g):
            self._add_ghosts(new_g, new_c, f.Ag)
        if self._pressed:
            self._apply_wall_forces(f.wall_vy)

    # ------------------------------------------------------------------ output
    def _grain_state(self):
        """Current (N, 2) positions, (N, 2) velocities, (N,) spins of the grains (internal)."""
        buf = self._buf
        buf.clear()
        pb.get_space_bodies(self.space, _BF, buf)
        A = np.frombuffer(buf.float_buf(), np.float64).reshape(-1, self._stride).copy()
        Ag = A[self._nw:self._nw + self.N]
        c, v = self._cx, self._cvx
        return Ag[:, c:c + 2].copy(), Ag[:, v:v + 2].copy(), Ag[:, self._cw].copy(), A

    def _wall_kinematics(self, A):
        out = []
        for w in self.walls:
            out.append((A[w.row, self._cx], A[w.row, self._cx + 1], A[w.row, self._cvx],
                        A[w.row, self._cvx + 1]))
        return out

    def _arbiters(self):
        """(ids_a, ids_b, impulse on a (M, 2), normal a->b (M, 2), point_a, point_b, distance).

        The contact points are computed by Chipmunk from the bodies' *current* positions
        (centre + stored offset), the normal and the distance are those of the solve.
        """
        ab = self._abuf
        ab.clear()
        pb.get_space_arbiters(self.space, _AF, ab)
        lay = self._alay
        fi = np.frombuffer(ab.float_buf(), np.float64)
        ii = np.frombuffer(ab.int_buf(), np.uintp)
        AF = pb.ArbiterFields
        ia = np.asarray(lay.component(ii, AF.BODY_A_ID, 0), np.uint64)
        ib = np.asarray(lay.component(ii, AF.BODY_B_ID, 0), np.uint64)

        def vec(f):
            return np.column_stack([lay.component(fi, f, 0), lay.component(fi, f, 1)])
        return (ia, ib, vec(AF.TOTAL_IMPULSE), vec(AF.NORMAL), vec(AF.POINT_A_1), vec(AF.POINT_B_1),
                np.asarray(lay.component(fi, AF.DISTANCE_1, 0)))

    def _row_ids(self) -> np.ndarray:
        """Body ids in native order, checked against this adapter's row bookkeeping."""
        b = self._idbuf
        b.clear()
        pb.get_space_bodies(self.space, pb.BodyFields.BODY_ID, b)
        ids = np.frombuffer(b.int_buf(), np.uintp).astype(np.uint64)
        expect = np.array([body.id for body in self._rbody], dtype=np.uint64)
        if len(ids) != len(expect) or not np.array_equal(ids, expect):
            raise RuntimeError(f"body bookkeeping out of sync with pymunk's body order "
                               f"({len(ids)} bodies, {len(expect)} rows)")
        return ids

    def sample(self) -> dict[str, float]:
        """Time-series sample (SI): see :class:`~dem_reference.engines.Engine`."""
        L, T, F = self._L, self._T, self._F
        pos, vel, om, A = self._grain_state()
        out = {"time": self._time * T, "steps": float(self.steps),
               "vx_mean": float(vel[:, 0].mean()) * L / T,
               "kinetic_energy": float(0.5 * np.sum(self.m * (vel**2).sum(1))) * F * L,
               "n_ghosts": float(len(self._ai))}
        nacc = max(self._acc.steps, 1.0)
        if self.periodic_y:
            out["ly"] = self.ly * L
            out["gap"] = self.ly * L
            out["x_offset"] = self.off_w * L
            s = F / L / max(self._acc.stress_samples, 1.0)
            out["sigma_xx"] = self._acc.sigma_xx * s
            out["sigma_xy"] = self._acc.sigma_xy * s
            out["sigma_yy"] = self._acc.sigma_yy * s
            out["solid_fraction"] = float(np.pi * np.sum(self.r**2) / (self.lx * self.ly))
        else:
            wk = self._wall_kinematics(A)
            gap = wk[1][1] - wk[0][1]
            out["gap"] = gap * L
            out["top_vy"] = wk[1][3] * L / T
            out["top_fy_mean"] = self._acc.wall_fy / nacc * F
            ia, ib, J = self._arbiters()[:3]
            for w in self.walls:
                wid = np.uint64(w.body.id)
                # force the grains exert on the wall: J is the impulse on body A
                jw = np.concatenate([J[ia == wid], -J[ib == wid]])
                fx = np.array([math.fsum(jw[:, 0]), math.fsum(jw[:, 1])]) / self.dt * F   # order-free sum
                out[f"{w.name}_fx"] = float(fx[0])
                out[f"{w.name}_fy"] = float(fx[1])
            out["solid_fraction"] = float(np.pi * np.sum(self.r**2) / (self.lx * max(gap, 1e-12)))
        self._acc = _Sums()
        return out

    def snapshot(self) -> Snapshot:
        """Current state with the contacts of the last step (SI)."""
        L, T, F, M = self._L, self._T, self._F, self._M
        pos, vel, om, A = self._grain_state()
        ids = self._row_ids()
        (P, V, W, Rr, Mm, Kk), wall_base = self._snapshot_particles(pos, vel, om, A)
        ia, ib, J, nrm, pa, pbp, _ = self._arbiters()
        order = np.argsort(ids)
        sid = ids[order]
        ra, rb = _rows_of(ia, sid, order), _rows_of(ib, sid, order)
        solve = self._solve_positions(A)
        a_idx, ca = self._contact_side(ra, pa, -1.0, nrm, A, solve, wall_base)
        b_idx, cb = self._contact_side(rb, pbp, +1.0, nrm, A, solve, wall_base)
        a_idx, b_idx, branch, force = _canonical_contacts(a_idx, b_idx, (cb - ca) * L, -J / self.dt * F)
        return Snapshot(time=self._time * T, positions=np.concatenate(P) * L,
                        velocities=np.concatenate(V) * L / T, omega=np.concatenate(W) / T,
                        radii=np.concatenate(Rr) * L, masses=np.concatenate(Mm) * M,
                        kind=np.concatenate(Kk), box=self._snapshot_box(A),
                        contact_pairs=np.column_stack([a_idx, b_idx]).astype(np.int64),
                        contact_forces=force, contact_branches=branch)

    def _snapshot_particles(self, pos, vel, om, A):
        """The grains, then each wall's grains (one copy, x in ``[0, lx)``), internal units:
        lists of positions, velocities, spins, radii, masses and kinds (to concatenate), and
        the index of each wall's first grain."""
        N = self.N
        P, V, W = [pos], [vel], [om]
        Rr, Mm, Kk = [self.r.copy()], [self.m.copy()], [np.full(N, FLOWING, np.int64)]
        wall_base = []
        nb = N
        for w, (bx, by, bvx, bvy) in zip(self.walls, self._wall_kinematics(A)):
            wall_base.append(nb)
            P.append(np.column_stack([np.mod(bx + w.x, self.lx), np.full(w.K, by)]))
            V.append(np.tile([bvx, bvy], (w.K, 1)))
            W.append(np.zeros(w.K))
            Rr.append(w.r)
            Mm.append(np.pi * w.r**2)
            Kk.append(np.full(w.K, WALL, np.int64))
            nb += w.K
        return (P, V, W, Rr, Mm, Kk), wall_base

    def _solve_positions(self, A):
        """(grain of each ghost slot, every row's position) at the last solve: a sync step
        changed some (wraps, ghosts) after it."""
        if self._last_sync:
            return self._g_grain_solve, self._p_solve
        return self._g_grain, A[:, self._cx:self._cx + 2]

    def _contact_side(self, rows, point, sgn, nrm, A, solve, wall_base):
        """Snapshot index and centre at the solve of one side of each contact: ``rows`` the
        side's body rows, ``point`` its contact points, ``sgn`` -1 (side a) or +1 (side b),
        ``nrm`` the normals a -> b, ``solve`` (``_solve_positions``)."""
        o, N = self._nw, self.N
        g_solve, p_solve = solve
        idx = np.full(len(rows), -1, np.int64)
        cen = p_solve[rows].copy()
        g = (rows >= o) & (rows < o + N)
        idx[g] = rows[g] - o
        h = rows >= o + N
        idx[h] = g_solve[(rows[h] - o - N) // self._gs]
        for w in self.walls:
            sel = rows == w.row
            if not sel.any():
                continue
            # the wall's contact point (from its current position) is on one of its
            # grains' surface: find that grain, then shift back to the solve position
            now = A[w.row, self._cx:self._cx + 2]
            cc = np.column_stack([now[0] + w.copy_x, np.full(len(w.copy_x), now[1])])
            guess = point[sel] + sgn * w.r.mean() * nrm[sel]
            _, j = cKDTree(cc).query(guess)
            idx[sel] = wall_base[w.index] + w.copy_primary[j]
            cen[sel] = cc[j] - now + p_solve[w.row]
        if np.any(idx < 0):
            raise RuntimeError("a contact involves a body that is neither a grain, a ghost nor a wall")
        return idx, cen

    def _snapshot_box(self, A) -> Box:
        L, T = self._L, self._T
        if self.periodic_y:
            return Box(lx=self.lx * L, ly=self.ly * L, periodic_x=True, periodic_y=True,
                       x_offset=self.off_w * L, shear_rate=self.gdot / T, y0=0.0)
        wk = self._wall_kinematics(A)
        return Box(lx=self.lx * L, ly=(wk[1][1] - wk[0][1]) * L, periodic_x=True,
                   periodic_y=False, y0=wk[0][1] * L)

    def state(self) -> dict:
        """Everything needed to rebuild this engine (``restore``)."""
        pos, vel, om, A = self._grain_state()
        walls = np.zeros((len(self.walls), 5))
        for k, w in enumerate(self.walls):
            walls[k, :4] = (A[w.row, self._cx], A[w.row, self._cx + 1], A[w.row, self._cvx],
                            A[w.row, self._cvx + 1])
            if w.driver_row >= 0:
                walls[k, 4] = A[w.driver_row, self._cx]
        dyn = {"time": np.asarray(self._time), "steps": np.asarray(self.steps),
               "off_w": np.asarray(self.off_w), "n_wrap": np.asarray(self.n_wrap),
               "ly": np.asarray(self.ly), "pos": pos, "vel": vel, "omega": om, "walls": walls,
               "g_grain": self._g_grain[self._ai].copy(), "g_code": self._g_code[self._ai].copy(),
               "acc": self._acc.to_array(), "hdot": np.asarray(self.hdot),
               "kin_yy": np.asarray(self._kin_yy)}
        out = {"sys_" + k: v for k, v in self.system.to_arrays().items()}
        out.update({"dyn_" + k: v for k, v in dyn.items()})
        return out

    @classmethod
    def restore(cls, state: dict, numerics) -> "PymunkEngine":
        """Rebuild an engine from :meth:`state` output (or its ``np.load``)."""
        sys_ = System.from_arrays({k[4:]: state[k] for k in state if k.startswith("sys_")})
        dyn = {k[4:]: state[k] for k in state if k.startswith("dyn_")}
        return cls(sys_, numerics, _dyn=dyn)

    def timing(self) -> dict[str, float]:
        """Seconds inside ``pymunk.Space.step``, in the step's bulk ``pymunk.batch`` calls (the
        read of the contacts; part of the wrapper's time) and in total, and the step count
        timed."""
        return {"space_step": self._t_space, "batch_io": self._t_io, "total": self._t_total,
                "steps": self._steps_timed}

    def versions(self) -> dict[str, str]:
        return {"engine": "pymunk", "pymunk": pymunk.version,
                "chipmunk": getattr(pymunk, "chipmunk_version", "?"), "numpy": np.__version__,
                "python": platform.python_version()}
