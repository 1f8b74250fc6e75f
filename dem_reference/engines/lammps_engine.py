"""LAMMPS adapter: the only module of the project that imports ``lammps``.

Soft contacts, true periodic boundaries and MPI, where the pymunk adapter has hard
contacts and ghost bodies. The adapter turns a :class:`~dem_reference.flows.System`
into a LAMMPS run driven through its Python module, and returns the same
:class:`~dem_reference.snapshot.Snapshot` arrays as every other engine.

**Installation.** ``pip install lammps`` (or ``pip install -e '.[lammps]'``) gives the
unofficial PyPI wheel (2025.7.22, packages GRANULAR, RIGID, EXTRA-FIX, OPENMP). Its
``liblammps.so`` links ``libmpi.so.12`` from the PyPI ``mpich`` wheel (the MPI of the
DOLFINx wheel) without an rpath, so :func:`load_lammps` loads that library with
``ctypes`` (``RTLD_GLOBAL``) before importing ``lammps``; nobody has to set
``LD_LIBRARY_PATH``.

**Model** (internal units: length d, time t0 = d sqrt(rho/P), mass rho d^2, so P = 1):

* ``atom_style sphere``, ``dimension 2``, ``fix enforce2d``; the flowing grains are
  integrated by ``fix nve/sphere disc`` (moment of inertia of a disk, m r^2 / 2).
* ``pair_style granular``: ``hooke k_n e damping coeff_restitution`` (the damping is
  chosen by LAMMPS so that a binary collision has restitution ``e`` exactly) and
  ``tangential linear_history k_t x_gt mu`` (Coulomb friction ``mu``). The stiffness
  comes from kappa = P / k_n (:class:`LammpsOptions`, the paper's 1e-3 by default: the
  typical overlap is kappa d), ``k_t = 0.5 k_n``. The time step is
  ``t_c / 50`` with ``t_c = sqrt(m_eff / k_n) sqrt(pi^2 + ln^2 e)`` the contact time of
  the two smallest grains -- it ignores ``System.dt`` (pymunk's hard-contact step).
* **Lees-Edwards** (bi-periodic): a triclinic box sheared by ``fix deform/pressure``
  with ``remap v flip yes`` (a grain crossing the top re-enters at the bottom shifted
  by ``-xy`` and with ``v_x - gdot ly``; the box flips at ``|xy| = lx / 2``). The shear
  is ``xy pressure`` with a target that follows the current ``P_xy`` (``target = P_xy -
  gdot``, gain 1), which makes LAMMPS set ``d xy / dt = gdot ly(t)`` at every step: the
  imposed rate is exactly ``gdot`` whatever the height (``xy erate R`` gives ``R H0 /
  H``, H0 the height at the start of the run, and breaks across ``run N pre no``).
  The barostat is the adapter's, as in pymunk: every ``barostat_steps`` steps,
  ``d ln ly / dt = (<P_yy> / P - 1) / System.barostat_time`` with ``<P_yy>`` the mean
  LAMMPS pressure (virial plus kinetic part about the streaming profile, ``compute
  temp/deform``) over those steps, applied by ``change_box ... remap`` (affine in y),
  by at most ``0.2 kappa`` in ``ln ly`` per update (an affine step of 1 %, pymunk's
  cap, would change the vertical overlaps by ten times their typical size kappa d).
  (LAMMPS' own ``y pressure`` control of ``fix deform/pressure`` with ``remap v``
  moves only the seam: the whole compaction is concentrated on the contacts across
  the y boundary, by up to a few kappa d per step during the start-up.)
  ``Box.x_offset = xy mod lx``.
* **Rough walls** (plane shear with walls, Poiseuille): wall grains are atoms of type
  2, pairs of wall grains are excluded from the neighbour lists. A kinematic wall
  (``pressed=False``) is in ``fix freeze`` (no force, no torque: ``pair granular``
  then takes the flowing grain's mass as the effective mass, an infinitely heavy wall)
  and moves at its imposed x-velocity (``fix nve`` on zero force). The pressed (top)
  wall is one rigid body (``fix rigid single``, x-force and torque switched off, so it
  keeps its imposed x-velocity and moves only along y) of mass ``WallSpec.mass``,
  loaded with ``P lx`` (``fix addforce``) and weakly damped (``fix viscous``). The box
  is ``boundary p f p`` with room above the top wall. A body force is ``fix gravity``
  on the flowing grains (force ``m g``).
* **Contacts** for the snapshot: ``compute pair/local fx fy p1 p2 p10 p11 cutoff
  radius`` and ``compute property/local patom1 patom2 cutoff radius`` (same pair order),
  touching pairs only. For a pair (i, j) LAMMPS gives the normal force on i
  (``fx fy``), the tangential force on i (``p1 p2``) and ``x_i - x_j`` through the
  periodic image (``p10 p11``). The snapshot takes a = i, b = j: force a exerts on b =
  ``-(f_n + f_t)``, branch a -> b = ``-(x_i - x_j)``. The forces are re-evaluated at
  the end of the step (velocities of the final half-step), O(dt) from the ones applied.
  Under MPI each rank holds its own pairs; they are gathered with ``mpi4py``.

**MPI.** Run the whole script under MPI, one Python process per rank::

    mpiexec -n 2 python -m mpi4py my_run.py

Each rank builds the same engine (same arguments); LAMMPS splits the box among the
ranks; :meth:`LammpsEngine.snapshot`, :meth:`~LammpsEngine.sample` and
:meth:`~LammpsEngine.state` are collective and return the full system on every rank,
so only rank 0 (``engine.rank == 0``) should write files. ``python -m mpi4py`` aborts
all ranks on an uncaught exception (plain ``mpiexec`` leaves them spinning). A rank
count larger than the box allows (a sub-domain narrower than two neighbour cut-offs) is
a ``ValueError`` before LAMMPS starts. ``state()`` goes through a LAMMPS binary
restart file in a temporary directory, which must be visible to every rank (one
machine, or a shared file system).
"""

from __future__ import annotations

import ctypes
import glob
import math
import os
import platform
import sys
import tempfile
import time as _time

import numpy as np

from dem_reference.flows import System
from dem_reference.engine_options import LammpsOptions
from dem_reference.snapshot import FLOWING, WALL, Box, Snapshot

__all__ = ["LammpsEngine", "LammpsOptions", "load_lammps", "contact_time", "options_from_state",
           "INSTALL_HINT"]

INSTALL_HINT = ("the LAMMPS engine needs the `lammps` Python module: install it with "
                "`pip install lammps` (or `pip install -e '.[lammps]'` in the project)")

_FLOW_TYPE, _WALL_TYPE = 1, 2
_lammps_module = None


def _preload_mpi() -> None:
    """Load ``libmpi.so.12`` of the mpich wheel globally, so ``liblammps.so`` finds it."""
    if os.environ.get("DEM_LAMMPS_NO_MPI_PRELOAD"):
        return
    candidates = [os.path.join(p, "lib", "libmpi.so.12") for p in (sys.prefix, sys.base_prefix)]
    for site in sys.path:
        candidates += glob.glob(os.path.join(site, "mpich*", "lib", "libmpi.so.12"))
    for path in candidates:
        if os.path.exists(path):
            try:
                ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
                return
            except OSError:
                continue


def load_lammps():
    """The ``lammps`` Python module (imported once, after preloading the MPI library).

    Raises:
        ImportError: ``lammps`` is not installed or its shared library does not load;
            the message says how to install it.
    """
    global _lammps_module
    if _lammps_module is None:
        _preload_mpi()
        try:
            import lammps  # noqa: PLC0415 - the one place this project imports LAMMPS
        except ImportError as exc:
            raise ImportError(f"{INSTALL_HINT} ({exc})") from exc
        except OSError as exc:
            raise ImportError(f"the `lammps` module is installed but its library does not load "
                              f"({exc}); {INSTALL_HINT}") from exc
        _lammps_module = lammps
    return _lammps_module


def contact_time(mass_eff: float, k_n: float, restitution: float) -> float:
    """Duration of a linear spring-dashpot collision with restitution e [s].

    ``t_c = sqrt(m_eff / k_n) sqrt(pi^2 + ln^2 e)`` (any consistent units).
    """
    e = max(float(restitution), 1e-12)
    return math.sqrt(mass_eff / k_n) * math.sqrt(math.pi**2 + math.log(e) ** 2)


def _mpi_comm(comm):
    """(comm, rank, size): the given mpi4py communicator, else COMM_WORLD if mpi4py is there."""
    if comm is None:
        try:
            from mpi4py import MPI  # noqa: PLC0415
        except ImportError:
            return None, 0, 1
        comm = MPI.COMM_WORLD
    return comm, comm.Get_rank(), comm.Get_size()


def _f(x: float) -> str:
    return repr(float(x))


class LammpsEngine:
    """A :class:`~dem_reference.flows.System` simulated with LAMMPS (soft contacts).

    Same interface as :class:`~dem_reference.engines.pymunk_engine.PymunkEngine` (the
    :class:`~dem_reference.engines.Engine` protocol): ``step(n)``, ``sample()``,
    ``snapshot()``, ``state()`` / ``restore(state, numerics)``, ``timing()``,
    ``versions()``, attributes ``name``, ``time`` [s], ``steps``, ``dt`` [s].

    Args:
        system: The set-up (SI). ``System.dt`` is ignored (see the module docstring).
        numerics: :class:`~dem_reference.params.Numerics` (kept for the interface; the
            barostat time and the wall mass and damping come through ``system``).
        options: :class:`LammpsOptions` (stiffness, time step, ...); default values if None.
            (A run gives them through ``RunSpec.engine_options``.)
        comm: mpi4py communicator (default ``MPI.COMM_WORLD`` when mpi4py is importable).

    Raises:
        ImportError: LAMMPS is not installed (the message says how to install it).
        ValueError: a Lees-Edwards box too thin for the grains, more MPI ranks than the
            box allows, a body force in a Lees-Edwards box, bad options.
    """

    name = "lammps"

    def __init__(self, system: System, numerics=None, options: LammpsOptions | None = None, *,
                 comm=None, _restart: dict | None = None):
        if not isinstance(system, System):
            raise TypeError(f"system must be a dem_reference.flows.System, got {type(system).__name__}")
        options = LammpsOptions() if options is None else options
        if not isinstance(options, LammpsOptions):
            raise TypeError(f"options must be LammpsOptions, got {type(options).__name__}")
        self.system, self.numerics, self.options = system, numerics, options
        self.comm, self.rank, self.size = _mpi_comm(comm)
        L, rho, P = system.diameter, system.density, system.pressure
        T = L * math.sqrt(rho / P)
        M = rho * L * L
        self._L, self._T, self._M, self._F = L, T, M, P * L
        self.periodic_y = bool(system.periodic_y)
        self.lx = system.lx / L
        self.r = np.asarray(system.radii, float) / L
        self.m = np.asarray(system.masses, float) / M
        self.N = len(self.r)
        self.gdot = system.shear_rate * T
        self.g = np.asarray(system.body_force, float) * T * T / L
        self.k_n = 1.0 / options.kappa                     # P = 1 internally
        self.e = float(system.restitution)
        m_min = float(self.m.min())
        self.t_c = contact_time(m_min / 2.0, self.k_n, self.e)
        self._dt = options.dt_tc * self.t_c
        self.dt = self._dt * T
        rmax = float(self.r.max())
        for w in system.walls:
            rmax = max(rmax, float(np.max(w.radii)) / L)
        self._rmax = rmax
        self._cut = 2.0 * rmax + options.skin_d             # neighbour cut-off [d]
        self._validate(system)
        self._lmp = None
        self._t_lammps = 0.0
        self._t_total = 0.0
        self._steps_timed = 0
        self._pre = True
        self._baro_applied = -1
        self._avg_n = 0
        self._tmp = None
        self._build(_restart)

    # ------------------------------------------------------------------ checks
    def _validate(self, s: System) -> None:
        o = self.options
        d_max = 2.0 * float(self.r.max())
        if self.periodic_y:
            if np.any(self.g != 0):
                raise ValueError("a body force is not supported in a Lees-Edwards box "
                                 f"(got body_force={tuple(s.body_force)!r})")
            if not s.barostat_time > 0:
                raise ValueError(f"a Lees-Edwards System needs barostat_time > 0 [s], got {s.barostat_time!r}")
            # the height the packing will have once dense (the barostat compacts a loose
            # start to a solid fraction of about 0.8); a sparse test box keeps its height
            area = float(np.pi * np.sum(self.r**2))
            ly = s.ly / self._L
            phi = area / (self.lx * ly)
            ly_dense = ly * min(1.0, phi / 0.8) if phi > 0.3 else ly
            need = 6.0 * d_max
            if ly_dense < need or self.lx < need:
                raise ValueError(
                    f"Lees-Edwards box too thin for the grain size: lx = {self.lx:.3g} d and a dense "
                    f"height of about {ly_dense:.3g} d, both must be at least 6 largest diameters "
                    f"({need:.3g} d = {need * self._L:.4g} m); use more grains or an aspect ratio "
                    f"closer to 1")
            heights = (ly_dense,)
        else:
            if len(s.walls) != 2:
                raise ValueError(f"a System without Lees-Edwards needs two walls, got {len(s.walls)}")
            heights = (s.ly / self._L,)
        if self.size > 1:
            cell = 2.0 * self._cut
            nx = int(self.lx // cell)
            ny = int(min(heights) // cell)
            if self.size > max(nx * ny, 1):
                raise ValueError(
                    f"too many MPI ranks for this box: {self.size} ranks, but a {self.lx:.3g} d x "
                    f"{min(heights):.3g} d box holds at most {nx} x {ny} = {nx * ny} sub-domains of "
                    f"{cell:.3g} d (two neighbour cut-offs); use at most {max(nx * ny, 1)} ranks or "
                    f"more grains")

    # ------------------------------------------------------------------ set-up
    def _cmd(self, text: str) -> None:
        self._lmp.commands_string(text)

    def _build(self, restart: dict | None) -> None:
        lammps = load_lammps()
        args = ["-log", "none", "-screen", "none", "-nocite"]
        if self.comm is not None and self.size > 1:
            self._lmp = lammps.lammps(cmdargs=args, comm=self.comm)
        else:
            self._lmp = lammps.lammps(cmdargs=args)
        s, L = self.system, self._L
        walls = list(s.walls)
        self._wall_ranges = []
        nb = self.N
        for w in walls:
            self._wall_ranges.append((nb, nb + len(w.radii)))
            nb += len(w.radii)
        self.n_total = nb
        if restart is None:
            self.time = 0.0
            self.steps = 0
            self._strain = 0.0
            self._create_atoms(s)
        else:
            self.time = float(restart["time"])
            self.steps = int(restart["steps"])
            self._strain = float(restart["strain"])
            self._read_restart(bytes(np.asarray(restart["restart"], np.uint8)))
        self._physics(fresh=restart is None)
        self._run(0)                                      # set-up: neighbour lists, forces

    def _create_atoms(self, s: System) -> None:
        L, T = self._L, self._T
        pos = np.asarray(s.positions, float) / L
        vel = np.asarray(s.velocities, float) * T / L
        om = np.asarray(s.omega, float) * T
        rad, mass = [self.r], [self.m]
        types = [np.full(self.N, _FLOW_TYPE)]
        P, V = [pos], [vel]
        for w in s.walls:
            k = len(w.radii)
            rw = np.asarray(w.radii, float) / L
            rad.append(rw)
            mw = np.pi * rw**2                           # rho = 1 internally
            if w.pressed:                                # the rigid body's mass is WallSpec.mass
                mw = mw * (float(w.mass) / self._M) / mw.sum()
            mass.append(mw)
            types.append(np.full(k, _WALL_TYPE))
            P.append(np.column_stack([np.asarray(w.x, float) / L, np.full(k, float(w.y) / L)]))
            V.append(np.column_stack([np.full(k, float(w.velocity_x) * T / L), np.zeros(k)]))
        rad, mass, types = np.concatenate(rad), np.concatenate(mass), np.concatenate(types)
        P, V = np.concatenate(P), np.concatenate(V)
        omega = np.zeros(self.n_total)
        omega[:self.N] = om
        lx = self.lx
        if self.periodic_y:
            ly = s.ly / L
            xy = ((s.x_offset / L + 0.5 * lx) % lx) - 0.5 * lx
            self._cmd(f"""
units lj
dimension 2
atom_style sphere
atom_modify map array
boundary p p p
comm_modify vel yes
processors * * 1
region box prism 0 {_f(lx)} 0 {_f(ly)} -0.5 0.5 {_f(xy)} 0 0
create_box 2 box
""")
            y = np.mod(P[:, 1], ly)
            x = xy * y / ly + np.mod(P[:, 0] - xy * y / ly, lx)
        else:
            bottom, top = s.walls[0], s.walls[1]
            rwb = float(np.max(bottom.radii)) / L
            rwt = float(np.max(top.radii)) / L
            ylo = float(bottom.y) / L - 2.0 * rwb - 1.0
            h = float(top.y - bottom.y) / L
            yhi = float(top.y) / L + 2.0 * rwt + 1.0 + self.options.top_margin * h
            self._cmd(f"""
units lj
dimension 2
atom_style sphere
atom_modify map array
boundary p f p
comm_modify vel yes
processors * * 1
region box block 0 {_f(lx)} {_f(ylo)} {_f(yhi)} -0.5 0.5
create_box 2 box
""")
            x, y = np.mod(P[:, 0], lx), P[:, 1]
        n = self.n_total
        xyz = np.column_stack([x, y, np.zeros(n)]).ravel().tolist()
        v3 = np.column_stack([V, np.zeros(n)]).ravel().tolist()
        made = self._lmp.create_atoms(n, list(range(1, n + 1)), types.astype(int).tolist(), xyz, v3)
        if self._lmp.get_natoms() != n:
            raise RuntimeError(f"LAMMPS created {self._lmp.get_natoms()} of {n} atoms ({made} on this rank)")
        self._scatter("radius", rad)
        self._scatter("rmass", mass)
        om3 = np.zeros((n, 3))
        om3[:, 2] = omega
        self._scatter("omega", om3, 3)

    def _scatter(self, name: str, values: np.ndarray, count: int = 1) -> None:
        flat = np.ascontiguousarray(values, dtype=np.float64).ravel()
        buf = (ctypes.c_double * len(flat)).from_buffer_copy(flat.tobytes())
        self._lmp.scatter_atoms(name, 1, count, buf)

    def _gather(self, name: str, count: int) -> np.ndarray:
        data = self._lmp.gather_atoms(name, 1, count)
        a = np.ctypeslib.as_array(data).copy()
        return a.reshape(-1, count) if count > 1 else a

    def _physics(self, fresh: bool) -> None:
        """Pair style (fresh start only: a restart keeps it with the contact history), fixes, computes."""
        o, s = self.options, self.system
        kt = o.tangential_stiffness_ratio * self.k_n
        model = (f"hooke {_f(self.k_n)} {_f(self.e)} damping coeff_restitution tangential "
                 f"linear_history {_f(kt)} {_f(o.tangential_damping_ratio)} {_f(s.friction)}")
        if fresh:
            self._cmd("pair_style granular")
        if fresh:
            self._cmd(f"pair_coeff * * {model}")
        else:
            # a restarted pair granular has lost its radius-based cut-off (LAMMPS sets it
            # from the atoms of each type at the first init): give it explicitly
            self._cmd(f"pair_coeff * * {model} cutoff {_f(2 * self._rmax)}")
        self._cmd(f"""
neighbor {_f(o.skin_d)} bin
neigh_modify delay 0 every 1 check yes exclude type {_WALL_TYPE} {_WALL_TYPE}
timestep {_f(self._dt)}
group flowing type {_FLOW_TYPE}
""")
        if self.periodic_y:
            self._cmd("fix integrate flowing nve/sphere disc")
            self._le_fix()
        else:
            kin, pressed = [], []
            for k, (w, (a, b)) in enumerate(zip(s.walls, self._wall_ranges)):
                self._cmd(f"group wall{k} id {a + 1}:{b}")
                (pressed if w.pressed else kin).append(k)
            if len(pressed) != 1:
                raise ValueError(f"need exactly one pressed wall, got {len(pressed)}")
            kg = " ".join(f"wall{k}" for k in kin)
            self._cmd(f"group kinematic union {kg}" if len(kin) > 1 else f"group kinematic union {kg} {kg}")
            p = pressed[0]
            wp = s.walls[p]
            kp = len(wp.radii)
            self._pressed = p
            self._kinematic = kin
            load = -1.0 * self.lx / kp if wp.name == "top" else 1.0 * self.lx / kp   # P = 1
            gamma = float(wp.damping) * self._T / self._M / kp
            self._cmd(f"""
fix store wall{p} store/force
fix load wall{p} addforce 0.0 {_f(load)} 0.0
fix integrate flowing nve/sphere disc
fix kinematic kinematic nve
fix freeze kinematic freeze
fix rigid wall{p} rigid single force * off on off torque * off off off
""")
            if gamma > 0:
                self._cmd(f"fix damp wall{p} viscous {_f(gamma)}")
            if np.any(self.g != 0):
                gm = float(np.hypot(*self.g))
                self._cmd(f"fix gravity flowing gravity {_f(gm)} vector {_f(self.g[0] / gm)} {_f(self.g[1] / gm)} 0.0")
            self._cmd(f"""
compute topy wall{p} reduce ave y vy
compute topf wall{p} reduce sum f_store[1] f_store[2]
""")
            for k in kin:
                self._cmd(f"compute wy{k} wall{k} reduce ave y")
        self._cmd(f"""
fix twod all enforce2d
compute vxm flowing reduce ave vx
compute ke flowing ke
compute pl all pair/local fx fy p1 p2 p10 p11 cutoff radius
compute ppl all property/local patom1 patom2 cutoff radius
thermo_style custom step
thermo 0
""")
        self._pre = True

    def _le_fix(self) -> None:
        """Create the Lees-Edwards shear fix and the barostat's pressure average.

        ``xy pressure`` with a target that follows the current ``P_xy``: LAMMPS sets
        ``d xy / dt = ly k (P_xy - target)``; with ``target = P_xy - gdot`` and ``k = 1``
        this is ``d xy / dt = gdot ly(t)``, the imposed rate at every step, and the update
        is incremental (it survives ``run N pre no``, unlike ``xy erate``, whose rate is
        relative to the height at the start of the run). The barostat is applied by
        :meth:`_barostat` between runs.
        """
        kb = self.options.barostat_steps
        self._cmd(f"""
variable le_pxy_target equal c_shear_press[4]-{_f(self.gdot)}
fix shear all deform/pressure 1 xy pressure v_le_pxy_target 1.0 remap v flip yes
compute tdef all temp/deform
compute pdef all pressure tdef
fix pyy_mean all ave/time 1 {kb} {kb} c_pdef[2]
""")
        self._pre = True

    def _barostat(self) -> None:
        """Scale the box height and the grain heights (affine, about the box centre).

        ``d ln ly / dt = (<P_yy> / P - 1) / barostat_time``, ``<P_yy>`` the mean over the
        last ``barostat_steps`` steps, at most ``barostat_max_step * kappa`` per update.
        """
        lm = load_lammps()
        pyy = float(self._lmp.extract_fix("pyy_mean", lm.LMP_STYLE_GLOBAL, lm.LMP_TYPE_SCALAR))
        if not math.isfinite(pyy) or pyy == 0.0:
            return
        tau = self.system.barostat_time / self._T
        g = self.options.barostat_steps * self._dt / tau * (pyy - 1.0)
        cap = self.options.barostat_max_step * self.options.kappa
        lam = math.exp(max(-cap, min(cap, g)))
        lo, hi, _ = self._box()
        c, h = 0.5 * (lo[1] + hi[1]), 0.5 * (hi[1] - lo[1]) * lam
        self._cmd(f"change_box all y final {_f(c - h)} {_f(c + h)} remap units box")
        self._pre = True

    def _read_restart(self, data: bytes) -> None:
        path = None
        if self.rank == 0:
            fd, path = tempfile.mkstemp(suffix=".restart", prefix="dem_lammps_")
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
        if self.comm is not None and self.size > 1:
            path = self.comm.bcast(path, root=0)
        try:
            self._cmd(f"read_restart {path}\ncomm_modify vel yes")
        finally:
            if self.comm is not None and self.size > 1:
                self.comm.Barrier()
            if self.rank == 0:
                os.unlink(path)

    # ------------------------------------------------------------------ stepping
    def _box(self):
        lo, hi, xy, yz, xz, pbc, _ = self._lmp.extract_box()
        return lo, hi, xy

    def _run(self, n: int) -> None:
        t = _time.perf_counter()
        # post no always: the end-of-run statistics (timing breakdown, neighbour histograms)
        # cost collective reductions and go to no screen or log; after a barostat update
        # (change_box) the run needs its set-up (pre yes), else none
        self._lmp.command(f"run {int(n)} post no" if self._pre else f"run {int(n)} pre no post no")
        self._t_lammps += _time.perf_counter() - t
        self._pre = False

    def step(self, n: int) -> None:
        """Advance n time steps (collective under MPI).
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"n must be an integer >= 0, got {n!r}")
        t0 = _time.perf_counter()
        n = int(n)
        left = n
        if self.periodic_y:
            kb = self.options.barostat_steps
            left = n
            while left > 0:
                # The barostat update due at a multiple of kb is applied when stepping
                # resumes, never at the end of step(): a snapshot or sample taken in between
                # then sees the forces of the run itself, not of a `run 0` re-set-up after
                # change_box (whose Lees-Edwards image velocities biased the contact stress).
                # Due-ness follows from the step count, so a restored engine agrees.
                if self.steps > 0 and self.steps % kb == 0 and self._baro_applied != self.steps:
                    self._barostat()
                    self._baro_applied = self.steps
                k = min(left, kb - self.steps % kb)
                self._run(k)
                self.steps += k
                left -= k
            self._strain += self.gdot * n * self._dt      # d xy / dt = gdot ly(t) exactly
            self.steps -= n
        elif n > 0:
            self._run(n)
        self.steps += n
        self.time = self.steps * self.dt
        self._t_total += _time.perf_counter() - t0
        self._steps_timed += n

    # ------------------------------------------------------------------ output
    def _scalar(self, cid: str, index: int | None = None) -> float:
        lm = load_lammps()
        if index is None:
            return float(self._lmp.extract_compute(cid, lm.LMP_STYLE_GLOBAL, lm.LMP_TYPE_SCALAR))
        vec = self._lmp.extract_compute(cid, lm.LMP_STYLE_GLOBAL, lm.LMP_TYPE_VECTOR)
        return float(vec[index])

    def _fix_vec(self, fid: str, index: int) -> float:
        lm = load_lammps()
        return float(self._lmp.extract_fix(fid, lm.LMP_STYLE_GLOBAL, lm.LMP_TYPE_VECTOR, index))

    def sample(self) -> dict[str, float]:
        """Time-series sample (SI, collective); keys as in the pymunk adapter.

        Lees-Edwards: ``sigma_xx``/``sigma_xy``/``sigma_yy`` [N/m] from LAMMPS' pressure tensor
        (virial plus kinetic part about the Lees-Edwards streaming profile,
        ``compute temp/deform``), instantaneous; walls: wall positions and the contact
        force [N] the grains exert on each wall.
        """
        L, T, F = self._L, self._T, self._F
        lo, hi, xy = self._box()
        out = {"time": self.time, "steps": float(self.steps),
               "vx_mean": self._scalar("vxm") * L / T,
               "kinetic_energy": self._scalar("ke") * self._M * L * L / T / T}
        lx = hi[0] - lo[0]
        if self.periodic_y:
            ly = hi[1] - lo[1]
            out["ly"] = out["gap"] = ly * L
            out["x_offset"] = (xy % lx) * L
            out["strain"] = self._strain
            s = F / L
            out["sigma_xx"] = self._scalar("pdef", 0) * s
            out["sigma_yy"] = self._scalar("pdef", 1) * s
            out["sigma_xy"] = self._scalar("pdef", 3) * s
            out["solid_fraction"] = float(np.pi * np.sum(self.r**2) / (lx * ly))
        else:
            p = self._pressed
            y_top, vy_top = self._scalar("topy", 0), self._scalar("topy", 1)
            kin = self._kinematic[0]
            y_bot = self._scalar(f"wy{kin}")
            gap = y_top - y_bot
            out["gap"] = gap * L
            out["top_vy"] = vy_top * L / T
            ftop = (self._scalar("topf", 0), self._scalar("topf", 1))
            fbot = (self._fix_vec("freeze", 0), self._fix_vec("freeze", 1))
            name_p = self.system.walls[p].name
            name_k = self.system.walls[kin].name
            out[f"{name_p}_fx"], out[f"{name_p}_fy"] = ftop[0] * F, ftop[1] * F
            out[f"{name_k}_fx"], out[f"{name_k}_fy"] = fbot[0] * F, fbot[1] * F
            out["top_fy_mean"] = out["top_fy"]
            out["solid_fraction"] = float(np.pi * np.sum(self.r**2) / (lx * max(gap, 1e-12)))
        return out

    def _local(self, cid: str, ncol: int) -> np.ndarray:
        lm = load_lammps()
        a = self._lmp.numpy.extract_compute(cid, lm.LMP_STYLE_LOCAL, lm.LMP_TYPE_ARRAY)
        if a is None:
            a = np.zeros((0, ncol))
        a = np.array(a, dtype=float).reshape(-1, ncol)
        if self.comm is not None and self.size > 1:
            a = np.concatenate(self.comm.allgather(a), axis=0)
        return a

    def contacts(self):
        """All touching pairs (collective).

        Returns:
            (pairs (M, 2) int, force a on b (M, 2) [internal], branch a -> b (M, 2) [internal]);
            pairs are 0-based grain indices (flowing grains first, then the walls).
        """
        if self._pre:
            self._run(0)                                  # neighbour lists after change_box
        pl = self._local("pl", 6)
        ids = self._local("ppl", 2).astype(np.int64)
        if len(pl) != len(ids):
            raise RuntimeError(f"compute pair/local and property/local disagree ({len(pl)} and {len(ids)} pairs)")
        if len(ids):
            # one row per pair (MPI ranks or newton off could report a pair twice)
            key = np.minimum(ids[:, 0], ids[:, 1]) * (self.n_total + 1) + np.maximum(ids[:, 0], ids[:, 1])
            _, first = np.unique(key, return_index=True)
            first.sort()
            pl, ids = pl[first], ids[first]
        f_on_i = pl[:, 0:2] + pl[:, 2:4]
        return ids - 1, -f_on_i, -pl[:, 4:6]

    def snapshot(self) -> Snapshot:
        """Current state with the contacts (SI, collective)."""
        L, T, F, M = self._L, self._T, self._F, self._M
        x = self._gather("x", 3)
        v = self._gather("v", 3)
        om = self._gather("omega", 3)[:, 2]
        lo, hi, xy = self._box()
        lx, ly = hi[0] - lo[0], hi[1] - lo[1]
        pos = np.column_stack([np.mod(x[:, 0] - lo[0], lx), x[:, 1]])
        pos[pos[:, 0] >= lx, 0] -= lx
        radii = [self.r]
        masses = [self.m]
        kind = [np.full(self.N, FLOWING, np.int64)]
        for w in self.system.walls:
            rw = np.asarray(w.radii, float) / L
            radii.append(rw)
            masses.append(np.pi * rw**2)
            kind.append(np.full(len(rw), WALL, np.int64))
        pairs, force, branch = self.contacts()
        if self.periodic_y:
            pos[:, 1] = np.mod(pos[:, 1] - lo[1], ly)
            pos[pos[:, 1] >= ly, 1] -= ly
            box = Box(lx=lx * L, ly=ly * L, periodic_x=True, periodic_y=True,
                      x_offset=float(xy % lx) * L, shear_rate=self.gdot / T, y0=0.0)
        else:
            # a wall is a straight rigid row; fix rigid rebuilds its grains' positions from the
            # body's, with round-off (1e-15 d) scatter in y that makes nearly flat hull triangles
            # of enormous circumdisk in a triangulation: report each row at its mean height
            for a, b in self._wall_ranges:
                pos[a:b, 1] = float(np.mean(x[a:b, 1]))
            a, b = self._wall_ranges[0]
            c, d = self._wall_ranges[1]
            yb, yt = float(np.mean(x[a:b, 1])), float(np.mean(x[c:d, 1]))
            box = Box(lx=lx * L, ly=(yt - yb) * L, periodic_x=True, periodic_y=False, y0=yb * L)
        return Snapshot(time=self.time, positions=pos * L, velocities=v[:, :2] * L / T,
                        omega=om / T, radii=np.concatenate(radii) * L,
                        masses=np.concatenate(masses) * M, kind=np.concatenate(kind), box=box,
                        contact_pairs=pairs.astype(np.int64), contact_forces=force * F,
                        contact_branches=branch * L)

    def state(self) -> dict:
        """Everything needed to rebuild this engine (``restore``); collective.

        The LAMMPS part (atoms, box, contact history) is a binary restart file, stored as
        bytes (``restart``, uint8); the system and the adapter's counters next to it.
        """
        path = None
        if self.rank == 0:
            fd, path = tempfile.mkstemp(suffix=".restart", prefix="dem_lammps_")
            os.close(fd)
        if self.comm is not None and self.size > 1:
            path = self.comm.bcast(path, root=0)
        self._lmp.command(f"write_restart {path}")
        data = None
        if self.rank == 0:
            with open(path, "rb") as fh:
                data = fh.read()
            os.unlink(path)
        if self.comm is not None and self.size > 1:
            data = self.comm.bcast(data, root=0)
        out = {"sys_" + k: v for k, v in self.system.to_arrays().items()}
        out.update({"dyn_time": np.asarray(self.time), "dyn_steps": np.asarray(self.steps),
                    "dyn_strain": np.asarray(self._strain),
                    "dyn_restart": np.frombuffer(data, np.uint8).copy()})
        for k, v in _options_arrays(self.options).items():
            out["opt_" + k] = v
        return out

    @property
    def time_step(self) -> float:
        """The time step LAMMPS integrates with [s] (``dt_tc`` contact times; not ``System.dt``)."""
        return self.dt

    @classmethod
    def restore(cls, state: dict, numerics=None, options: LammpsOptions | None = None, *,
                comm=None) -> "LammpsEngine":
        """Rebuild an engine from :meth:`state` output (or its ``np.load``); collective.

        The engine continues with the options saved in ``state``; ``options``, if given,
        must be equal to them (a ``ValueError`` names the differences otherwise).
        """
        sys_ = System.from_arrays({k[4:]: state[k] for k in state if k.startswith("sys_")})
        opts = options_from_state(state)
        if options is not None and options != opts:
            diff = [f"{k}: saved {v.item()!r}, asked {getattr(options, k)!r}"
                    for k, v in _options_arrays(opts).items() if v.item() != getattr(options, k)]
            raise ValueError("the saved LAMMPS engine state was made with other options: " + "; ".join(diff))
        dyn = {k[4:]: state[k] for k in state if k.startswith("dyn_")}
        return cls(sys_, numerics, opts, comm=comm, _restart=dyn)

    def timing(self) -> dict[str, float]:
        """Seconds inside LAMMPS ``run`` and in ``step`` in total, and the step count timed."""
        return {"space_step": self._t_lammps, "engine_run": self._t_lammps,
                "total": self._t_total, "steps": self._steps_timed}

    def versions(self) -> dict[str, str]:
        lm = load_lammps()
        try:
            from importlib.metadata import version  # noqa: PLC0415
            wheel = version("lammps")
        except Exception:  # noqa: BLE001 - metadata is informative only
            wheel = "?"
        return {"engine": "lammps", "lammps": str(self._lmp.version()), "lammps_wheel": wheel,
                "mpi_ranks": str(self.size), "numpy": np.__version__,
                "python": platform.python_version(), "lammps_module": getattr(lm, "__version__", "?")}

    def close(self) -> None:
        """Free the LAMMPS instance (also on garbage collection)."""
        if self._lmp is not None:
            self._lmp.close()
            self._lmp = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass


def options_from_state(state: dict) -> LammpsOptions:
    """The :class:`LammpsOptions` saved in the output of :meth:`LammpsEngine.state` (``opt_*``)."""
    return LammpsOptions(**{k[4:]: np.asarray(state[k]).item() for k in state if k.startswith("opt_")})


def _options_arrays(o: LammpsOptions) -> dict[str, np.ndarray]:
    from dataclasses import fields  # noqa: PLC0415
    return {f.name: np.asarray(getattr(o, f.name)) for f in fields(o)}
