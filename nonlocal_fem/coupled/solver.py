"""Anti-plane flows where the stress is not known: momentum balance coupled to eq. 4.

The velocity w(x, y) [m/s] points out of the plane of a 2D cross-section (a duct or a
chute of any section), driven by a body force f [N/m^3] along z and/or by walls moving
along z. The stress is statically indeterminate, so the momentum balance is solved
together with the non-local relation; the residuals and the regularisation are in
:mod:`nonlocal_fem.coupled.forms`.

:func:`solve` returns an :class:`AntiPlaneSolution` or raises
:class:`~nonlocal_fem.fem.solve.ConvergenceError` with the residual history. Strategy:

1. a Newtonian flow with the static stress it implies (a linear solve);
2. the local mu(I) (viscoplastic) problem from there, by Newton, with the soft
   regularisation ``I_reg = 0.1`` (or the target, if larger). A local solve
   (``local=True``) eliminates mu (``coupled.forms.local_flow_energy``: one convex
   problem in w, critical-point line search) and continues down to the target
   ``I_reg``, a step that took more than 10 iterations not being enlarged;
3. the non-local problem from the mixed local solution at ``I_reg = 0.1`` (the
   "local-rheology start"), by Newton at the target ``I_reg``; when that stalls, from the local
   start again by continuation in ``s = (A_s/A)^2`` (the non-local term scaled by s,
   i.e. the cluster size by sqrt(s)) from s = 1/4 (1/16, 1/64 if Newton fails there) at
   ``I_reg = 0.1``, then by continuation down in ``I_reg`` to the target. Each
   continuation is adaptive (the step doubles on success, halves on failure, the last
   step too), and a step whose Newton stalls (3 iterations without halving the residual)
   is given up at once. One more Newton step follows from the converged field.

With ``initial`` (a solution on this or another mesh of the section) stages 1-2 are
skipped; :func:`solve_sequence` solves coarser meshes first (at ``I_reg = 0.1``) and
starts the last one from their solution, continued down in ``I_reg`` only.

Boundary conditions: ``walls`` hold a given velocity (no slip: 0); every other boundary
is stress free (a free surface, or a symmetry line of the section). The shear rate takes
the solver core's conditions (:mod:`nonlocal_fem.fem.forms`); untouched boundaries have zero
flux. A free surface may not carry a Dirichlet shear rate.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from nonlocal_fem._dolfinx import MPI, PETSc, dolfinx, ufl
from nonlocal_fem.errors import ConvergenceError
from nonlocal_fem.coupled.forms import anti_plane_residual, gradient_floor, \
    local_flow_energy, local_shear_rate, regularised_inertial_number, regularised_stress_ratio
from nonlocal_fem.fem.forms import Flux, Robin, ShearRate
from nonlocal_fem.fem.mesh import Domain
from nonlocal_fem.model.rheology import ClusterLength, ConstantLength, JopLaw, NonlocalModel, \
    ProfileLength
from nonlocal_fem.fem.newton import check_newton_options, forget_options, \
    residual_norm

__all__ = ["Wall", "UniformPressure", "HydrostaticPressure", "PressureField",
           "AntiPlaneProblem", "CoupledOptions", "AntiPlaneSolution", "solve", "solve_sequence",
           "vertex_average", "write_vtx", "section_cut", "cut_figure"]


# --- problem description -------------------------------------------------------------


@dataclass(frozen=True)
class Wall:
    """A wall: the velocity along z is imposed there.

    Attributes:
        where: Boundary name or tag.
        velocity: Wall velocity [m/s] along z: a number (0: no slip) or a callable
            ``v(x) -> (n,)`` of points x (3, n) [m].
    """

    where: str | int
    velocity: float | Callable = 0.0

    def __post_init__(self) -> None:
        if not callable(self.velocity) and not (
                isinstance(self.velocity, (int, float)) and np.isfinite(self.velocity)):
            raise ValueError(f"wall velocity on {self.where!r} must be a finite number (m/s) or a "
                             f"callable of x, got {self.velocity!r}")


@dataclass(frozen=True)
class UniformPressure:
    """A uniform pressure ``P`` [Pa], > 0."""

    P: float

    def __post_init__(self) -> None:
        if not (isinstance(self.P, (int, float)) and np.isfinite(self.P) and self.P > 0):
            raise ValueError(f"UniformPressure.P must be a finite number > 0, got {self.P!r} Pa")


@dataclass(frozen=True)
class HydrostaticPressure:
    """Pressure growing with depth below a horizontal free surface:
    ``P = weight (level - x[axis]) + surface_pressure``.

    Attributes:
        weight: rho phi g cos(theta) [Pa/m], > 0 (the bulk weight normal to the bed).
        surface_pressure: Pressure on the free surface [Pa], > 0 (t0 diverges at P = 0).
        level: Height of the free surface [m]; None: the highest point of the
            problem's free surfaces.
        axis: The vertical coordinate (1: y).
    """

    weight: float
    surface_pressure: float = 1.0
    level: float | None = None
    axis: int = 1

    def __post_init__(self) -> None:
        for k in ("weight", "surface_pressure"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"HydrostaticPressure.{k} must be a finite number > 0, got {v!r}")
        if self.axis not in (0, 1):
            raise ValueError(f"HydrostaticPressure.axis must be 0 or 1, got {self.axis!r}")


@dataclass(frozen=True)
class PressureField:
    """A given pressure field [Pa]: a callable ``P(x) -> (n,)`` of points (3, n) or a
    DOLFINx Function (interpolated onto the velocity space)."""

    P: Callable | object


@dataclass(frozen=True)
class AntiPlaneProblem:
    """A coupled anti-plane flow.

    Attributes:
        domain: 2D cross-section with named boundaries.
        model: Grain, local law, closure, window factor.
        body_force: f [N/m^3] along z: a number, a callable of x (3, n) or a Function.
        pressure: UniformPressure, HydrostaticPressure, PressureField, or a number [Pa].
        walls: Wall conditions (Dirichlet velocity); at least one is needed to hold a
            body force.
        free_surfaces: Names of stress-free surfaces (used for the hydrostatic level and
            checked against shear-rate Dirichlet data). Boundaries that are neither walls
            nor free surfaces are stress free too (symmetry lines).
        bcs: Shear-rate conditions (ShearRate, Flux, Robin); untouched: zero flux.
        local: Solve the local mu(I) problem (no eq. 4; ``bcs`` unused).
    """

    domain: Domain
    model: NonlocalModel
    body_force: float | Callable | object = 0.0
    pressure: object = 1000.0
    walls: tuple = ()
    free_surfaces: tuple = ()
    bcs: tuple = ()
    local: bool = False

    def __post_init__(self) -> None:
        for k in ("walls", "free_surfaces", "bcs"):
            object.__setattr__(self, k, tuple(getattr(self, k)))
        if self.domain.gdim != 2 or self.domain.tdim != 2:
            raise ValueError(f"an anti-plane flow needs a 2D cross-section, got a mesh of "
                             f"dimension {self.domain.tdim} in {self.domain.gdim}D")
        if isinstance(self.pressure, (int, float)):
            object.__setattr__(self, "pressure", UniformPressure(float(self.pressure)))
        if not isinstance(self.pressure, (UniformPressure, HydrostaticPressure, PressureField)):
            raise TypeError(f"pressure must be a number, UniformPressure, HydrostaticPressure or "
                            f"PressureField, got {type(self.pressure).__name__}")
        f = self.body_force
        if isinstance(f, (int, float)) and not np.isfinite(f):
            raise ValueError(f"body_force must be finite, got {f!r} N/m^3")
        walls = {}
        for wall in self.walls:
            if not isinstance(wall, Wall):
                raise TypeError(f"walls must be Wall objects, got {type(wall).__name__}")
            tag = self.domain.tag(wall.where)  # raises on an unknown boundary
            if tag in walls:
                raise ValueError(f"boundary {wall.where!r} is given twice as a wall")
            walls[tag] = wall
        free = {}
        for name in self.free_surfaces:
            tag = self.domain.tag(name)
            if tag in walls:
                raise ValueError(f"boundary {name!r} cannot be both a wall and a free surface")
            free[tag] = name
        seen = {}
        for bc in self.bcs:
            if not isinstance(bc, (ShearRate, Flux, Robin)):
                raise TypeError(f"shear-rate conditions must be ShearRate, Flux or Robin, got "
                                f"{type(bc).__name__}")
            tag = self.domain.tag(bc.where)
            if tag in seen:
                raise ValueError(f"boundary {bc.where!r} has two shear-rate conditions "
                                 f"({type(seen[tag]).__name__} and {type(bc).__name__})")
            if isinstance(bc, ShearRate) and tag in free:
                raise ValueError(
                    f"a free surface ({bc.where!r}) cannot carry a Dirichlet shear rate: its "
                    "shear stress is zero, so the shear rate there follows from the flow. Use a "
                    "Flux (zero by default) or Robin condition")
            seen[tag] = bc
        if isinstance(self.pressure, HydrostaticPressure) and self.pressure.level is None \
                and not self.free_surfaces:
            raise ValueError("HydrostaticPressure without a level needs a free surface to measure "
                             "depth from: name it in free_surfaces or give level")
        driven_walls = any(callable(w.velocity) or w.velocity != 0.0 for w in self.walls)
        nonzero_force = not (isinstance(f, (int, float)) and f == 0.0)
        if not self.walls:
            raise ValueError(
                "no wall holds the material: with every boundary stress free, a body force "
                "cannot be balanced (no steady flow exists) and without one nothing drives flow. "
                "Name at least one boundary in walls (Wall(name, velocity))")
        if not (driven_walls or nonzero_force):
            raise ValueError("nothing drives flow: the body force is zero and every wall is at "
                             "rest, so the only solution is the jammed one (w = 0)")


@dataclass(frozen=True)
class CoupledOptions:
    """Numerical options of the coupled solve (one source of defaults for API and cases).

    Attributes:
        degree: Lagrange degree of the three fields (1 or 2).
        I_reg: Regularisation [-], an inertial number (``coupled.forms``): the local law
            predicts I_reg at yield, and |grad w| is floored smoothly at I_reg/t0.
        rtol: Newton tolerance on the residual norm, relative to the larger of the first
            iterate's and the residual at rest (w, gdot, mu = 0 but the boundary data).
        max_it: Newton iterations per attempt.
        continuation_steps: Initial number of steps of each continuation (0 disables it).
        linear_solver: "lu" (MUMPS) or "iterative": CG + GAMG for the local problem
            (symmetric positive definite: scalable), GMRES with PETSc's default
            preconditioner for the mixed non-local Jacobian (a saddle point: not
            reliable, MUMPS is the default).
        negative_tol: Largest allowed negative shear rate, relative to the scale.
        flow_rule: How the non-local solve holds ``|grad w| = gdot`` (``coupled.forms``):
            "complementarity" (mu >= 0 by bounds, |grad w| < gdot allowed where mu = 0;
            the equality as a fallback if it fails) or "equality" (only).
        petsc_options: Extra PETSc options (override the defaults).
    """

    degree: int = 1
    I_reg: float = 1e-4
    rtol: float = 1e-9
    max_it: int = 40
    continuation_steps: int = 4
    linear_solver: str = "lu"
    negative_tol: float = 1e-6
    flow_rule: str = "complementarity"
    petsc_options: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.degree not in (1, 2):
            raise ValueError(f"degree must be 1 or 2, got {self.degree!r}")
        if not (isinstance(self.I_reg, (int, float)) and 0 < self.I_reg < 1):
            raise ValueError(f"I_reg must lie in (0, 1), got {self.I_reg!r}")
        check_newton_options(self)
        if self.flow_rule not in ("complementarity", "equality"):
            raise ValueError(f"flow_rule must be 'complementarity' or 'equality', got "
                             f"{self.flow_rule!r}")
        if self.linear_solver not in ("lu", "iterative"):
            raise ValueError(f"linear_solver must be 'lu' or 'iterative', got "
                             f"{self.linear_solver!r}")


# --- solution ------------------------------------------------------------------------


@dataclass
class AntiPlaneSolution:
    """Fields of a converged coupled solve (DOLFINx Functions on one Lagrange space).

    Attributes:
        velocity: w [m/s] along z.
        shear_rate: gdot [1/s].
        stress_ratio: mu = |tau|/P [-].
        local_shear_rate: gdot_b = I_e(mu)/t0 [1/s] (regularised local law).
        inertial_number: I = gdot t0 [-].
        cluster_size: ell [m] (capped at 1e30 where infinite).
        pressure: P [Pa].
        info: Newton attempts (residual histories), timings, DOFs.
    """

    problem: AntiPlaneProblem
    velocity: object
    shear_rate: object
    stress_ratio: object
    local_shear_rate: object
    inertial_number: object
    cluster_size: object
    pressure: object
    info: dict = field(default_factory=dict)
    _mixed: object = None

    def fields(self) -> dict:
        return {"velocity": self.velocity, "shear_rate": self.shear_rate,
                "stress_ratio": self.stress_ratio, "local_shear_rate": self.local_shear_rate,
                "inertial_number": self.inertial_number, "cluster_size": self.cluster_size,
                "pressure": self.pressure}

    def flow_rate(self) -> float:
        """Volume flow rate ``Q = Int w dA`` [m^3/s] through the section."""
        return _integral(self.velocity * ufl.dx, self.velocity)

    def area(self) -> float:
        return _integral(1.0 * ufl.dx(domain=self.velocity.function_space.mesh), self.velocity)

    def wall_forces(self) -> dict[str, dict[str, float]]:
        """Per wall: the force per unit length along z that the flow exerts on it [N/m]
        and the mean wall shear stress [Pa] (force over wall length).

        Computed as the reaction of the discrete momentum balance (test function 1 on
        the wall's velocity DOFs, shared DOFs split between walls), so the forces on all
        walls add up to ``Int f dA`` to round-off.
        """
        return self.info["wall_forces"]

    def cut(self, p0, p1, n: int = 200) -> dict[str, np.ndarray]:
        """Fields sampled on the segment p0 -> p1 (points [m]); ``s`` is the distance."""
        from nonlocal_fem.fem.post import sample
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        t = np.linspace(0.0, 1.0, n)
        pts = np.zeros((n, 3))
        pts[:, :2] = p0[None, :2] + t[:, None] * (p1 - p0)[None, :2]
        out = {"s": t * np.linalg.norm(p1 - p0), "x": pts[:, 0], "y": pts[:, 1]}
        for k, f in self.fields().items():
            out[k] = sample(f, pts)
        return out


def _collapse(sub):
    """(collapsed space, dof map into the mixed space as one int array)."""
    V, dofs = sub.collapse()
    if isinstance(dofs, (list, tuple)):  # DOLFINx 0.11 returns one array per block
        dofs = dofs[0] if len(dofs) == 1 else np.concatenate(dofs)
    return V, np.asarray(dofs, dtype=np.int32)


def _integral(form, like) -> float:
    comm = like.function_space.mesh.comm
    return comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(form)), op=MPI.SUM)


# --- solver --------------------------------------------------------------------------


def _function_of(value, V, name):
    """A number, callable of x or Function as a Function on V."""
    f = dolfinx.fem.Function(V, name=name)
    if isinstance(value, dolfinx.fem.Function):
        f.interpolate(value)
    elif callable(value):
        f.interpolate(lambda x: np.broadcast_to(np.asarray(value(x), float), (x.shape[1],)))
    else:
        f.x.array[:] = float(value)
    return f


def _body_force(problem, mesh, V):
    """A Constant, the given Function itself, or a callable interpolated onto V."""
    f = problem.body_force
    if isinstance(f, (int, float)):
        return dolfinx.fem.Constant(mesh, PETSc.ScalarType(f))
    if isinstance(f, dolfinx.fem.Function):
        return f
    return _function_of(f, V, "body_force")


def _pressure(problem, mesh, V):
    """Pressure as a UFL expression (exact for uniform and hydrostatic fields)."""
    p = problem.pressure
    if isinstance(p, UniformPressure):
        return dolfinx.fem.Constant(mesh, PETSc.ScalarType(p.P))
    if isinstance(p, HydrostaticPressure):
        level = p.level
        if level is None:
            dom = problem.domain
            top = -np.inf
            for name in problem.free_surfaces:
                facets = dom.facets(name)
                if len(facets):
                    ents = dolfinx.mesh.entities_to_geometry(mesh, dom.tdim - 1, facets)
                    top = max(top, float(mesh.geometry.x[ents.ravel(), p.axis].max()))
            level = mesh.comm.allreduce(top, op=MPI.MAX)
        x = ufl.SpatialCoordinate(mesh)
        return p.weight * ufl.max_value(level - x[p.axis], 0.0) + p.surface_pressure
    return _function_of(p.P, V, "pressure")


def _corner_locked_cells(dom, walls) -> int:
    """Cells (all ranks) with two or more facets on walls with a given velocity, with a
    warning when there are any: w is fixed on all their boundary nodes but the interior
    ones (P2: 5 of 6), so the velocity is locked there: |grad w| = 0 at the corner while
    eq. 4 gives gdot > 0, the flow rule cannot hold and mu sits at its bound 0 (without
    the bound it went to -0.5 at the two locked corners of a duct meshed with
    ``diagonal="right"``). Mesh corners with two cells (``rectangle(...,
    diagonal="crossed")``; gmsh meshes usually have them)."""
    tdim = dom.tdim
    mesh = dom.mesh
    mesh.topology.create_connectivity(tdim - 1, tdim)
    f2c = mesh.topology.connectivity(tdim - 1, tdim)
    facets = np.unique(np.concatenate([dom.facets(w) for w in walls] or [np.zeros(0, np.int32)]))
    cells = np.concatenate([f2c.links(f) for f in facets]) if len(facets) else np.zeros(0, np.int32)
    ids, counts = np.unique(cells, return_counts=True)
    n_local = mesh.topology.index_map(tdim).size_local
    n = int(np.sum((counts >= 2) & (ids < n_local)))
    n = mesh.comm.allreduce(n, op=MPI.SUM)
    if n:
        warnings.warn(f"{n} cell(s) have two or more edges on walls with a given velocity: the "
                      f"velocity is locked in them, so the flow rule cannot hold there (the "
                      f"stress ratio sits at 0); mesh such corners with two cells "
                      f"(rectangle(..., diagonal='crossed'))",
                      RuntimeWarning, stacklevel=3)
    return n


def _free_corners(rate_dofs, Vg):
    """Leave the shear rate free at the DOFs shared by two shear-rate conditions.

    Where two no-slip walls meet at an angle, w vanishes along both, so grad w = 0 at
    the corner and ``|grad w| = gdot`` forces gdot = 0 there: a wall shear rate cannot
    be imposed at that point (a point set, invisible to the continuous problem in H1;
    imposed, it makes the discrete problem incompatible at the corner nodes). The
    corner DOFs keep eq. 4 and the kinematics.
    Shared DOFs are counted across MPI ranks (a corner may be seen by one wall's
    facets on one rank and by the other's on another).

    Args:
        rate_dofs: [(ShearRate, [W dofs, Vg dofs])] per condition.
        Vg: The (collapsed) shear-rate space.
    """
    if len(rate_dofs) < 2:
        return rate_dofs
    add = dolfinx.la.InsertMode.add
    count = dolfinx.fem.Function(Vg)
    n_own = Vg.dofmap.index_map.size_local * Vg.dofmap.index_map_bs
    for _, (_, dv) in rate_dofs:         # 0/1 per condition on every rank, summed
        mark = dolfinx.fem.Function(Vg)
        mark.x.array[dv] = 1.0
        mark.x.scatter_reverse(add)
        mark.x.array[:n_own] = np.minimum(mark.x.array[:n_own], 1.0)
        count.x.array[:n_own] += mark.x.array[:n_own]
    count.x.scatter_forward()
    shared = count.x.array > 1.5
    return [(bc, [dw[~shared[dv]], dv[~shared[dv]]]) for bc, (dw, dv) in rate_dofs]


def _stress_ratio_bounds(u, map_m):
    """SNES VI bounds on the mixed unknown: mu >= 0 (a magnitude), w and gdot free. With
    the complementarity form of (K) (``coupled.forms``), this keeps Newton's iterates out
    of the negative-mu roots that stalled the continuations at a duct's corners."""
    lo, hi = u.x.petsc_vec.duplicate(), u.x.petsc_vec.duplicate()
    lo.set(PETSc.NINFINITY)
    hi.set(PETSc.INFINITY)
    n_own = u.function_space.dofmap.index_map.size_local * u.function_space.dofmap.index_map_bs
    idx = np.asarray(map_m).ravel()
    lo.array[idx[idx < n_own]] = 0.0
    return lo, hi


def _petsc_options(opts: CoupledOptions, spd: bool = False) -> dict:
    """SNES options; ``spd``: the one-field local problem (symmetric positive definite
    Jacobian: MUMPS, or CG + GAMG for the iterative choice)."""
    base = {"snes_type": "newtonls", "snes_linesearch_type": "bt", "snes_rtol": opts.rtol,
            "snes_max_it": opts.max_it, "snes_stol": 0.0, "snes_divergence_tolerance": -1}
    if spd:
        linear = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"} \
            if opts.linear_solver == "lu" else \
            {"ksp_type": "cg", "pc_type": "gamg", "ksp_rtol": 1e-10, "ksp_max_it": 1000}
        # F is the gradient of a convex energy: the critical-point line search
        return base | linear | {"snes_linesearch_type": "cp"} | dict(opts.petsc_options)
    if opts.linear_solver == "lu":
        # MUMPS for the saddle-point Jacobian: 4x its workspace estimate (icntl_14), a
        # relative pivot threshold of 1e-3 (cntl_1; fewer delayed pivots), the QAMD
        # ordering (icntl_7 = 6: the VI Newton's reduced Jacobian is a new matrix, analysed
        # at every iteration) and up to 3 steps of iterative refinement (icntl_10 = 3,
        # stopping at MUMPS's backward-error criterion: the relaxed pivots stay accurate)
        linear = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps",
                  "mat_mumps_icntl_14": 300, "mat_mumps_cntl_1": 1e-3, "mat_mumps_icntl_7": 6,
                  "mat_mumps_icntl_10": 3}
    else:
        linear = {"ksp_type": "gmres", "ksp_rtol": 1e-8, "ksp_gmres_restart": 200,
                  "ksp_max_it": 2000, "snes_ksp_ew": True}
    return base | linear | dict(opts.petsc_options)


class _Newton:
    """Runs NonlinearProblems on the mixed unknown and keeps every attempt's history."""

    def __init__(self, u, bcs, petsc_opts, atol_of):
        self.u, self.bcs, self.opts, self.atol_of = u, bcs, petsc_opts, atol_of
        self.bounds = None  # (lower, upper) PETSc Vecs for every call while set
        self.attempts = []
        self._count = 0

    def __call__(self, F, kind: str, bcs=None, max_it: int | None = None,
                 stall: int = 0, force: bool = False) -> bool:
        """One Newton attempt from the field in ``u``. When MUMPS runs out of its workspace
        (the stiff first step of the continuation in s on a 250k-DOF duct: INFOG(1) = -9
        with 4x the estimate), the attempt is repeated from the same field with twice, then
        four times that workspace (it is allocated up front, so the default stays small),
        and the later attempts keep the larger workspace. ``force``: at least one Newton
        step, also from a field that meets the tolerance."""
        start = self.u.x.array.copy()
        for _ in range(3):
            ok, out_of_memory = self._attempt(F, kind, bcs, max_it, stall, self.opts, force)
            if not out_of_memory or "mat_mumps_icntl_14" not in self.opts:
                return ok
            extra = self.opts["mat_mumps_icntl_14"]          # % over MUMPS's estimate
            self.opts = self.opts | {"mat_mumps_icntl_14": 2 * (100 + extra) - 100}
            self.attempts[-1]["kind"] += "_out_of_memory"
            self.u.x.array[:] = start
        return ok

    def _attempt(self, F, kind, bcs, max_it, stall, opts, force) -> tuple[bool, bool]:
        self._count += 1
        bcs = self.bcs if bcs is None else bcs
        if self.bounds is not None:
            # Newton with bounds (reduced-space VI): the type among the options, so that
            # setFromOptions configures its line search with them (with the type set
            # afterwards, the VI's line search did not take them: no monitor printed)
            opts = opts | {"snes_type": "vinewtonrsls"}
        prefix = f"ap{self._count}_{kind}_"
        prob = dolfinx.fem.petsc.NonlinearProblem(F, self.u, bcs=bcs, petsc_options_prefix=prefix,
                                                  petsc_options=opts)
        snes = prob.solver
        if self.bounds is not None:
            snes.setVariableBounds(*self.bounds)
        snes.setConvergenceHistory()
        atol = self.atol_of(F, bcs)
        snes.setTolerances(atol=atol)
        snes.setForceIteration(force)
        if max_it is not None:
            snes.setTolerances(max_it=min(max_it, snes.getTolerances()[3]))
        if stall:  # a continuation step: give up early, a smaller step is cheaper
            snes.setConvergenceTest(_stall_test(snes, stall))
        t = time.perf_counter()
        prob.solve()
        forget_options(prefix, opts)
        reason = int(snes.getConvergedReason())
        hist = [float(r) for r in snes.getConvergenceHistory()[0]]
        finite = bool(np.all(np.isfinite(self.u.x.array)))
        self.attempts.append({"kind": kind, "reason": reason, "iterations": int(snes.getIterationNumber()),
                              "residuals": hist, "seconds": time.perf_counter() - t})
        out_of_memory = reason == PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE and \
            snes.getKSP().getPC().getFailedReason() == PETSc.PC.FailedReason.FACTOR_OUTMEMORY
        return reason > 0 and finite, out_of_memory

    def fail(self, what: str):
        last = self.attempts[-1]
        raise ConvergenceError(
            f"{what}: Newton did not converge (SNES reason {last['reason']} after "
            f"{last['iterations']} iterations; attempts: {[a['kind'] for a in self.attempts]}); "
            f"residual history of the last attempt: "
            f"{np.array2string(np.array(last['residuals']), precision=3)}",
            last["residuals"], last["reason"])


def solve(problem: AntiPlaneProblem, options: CoupledOptions = CoupledOptions(),
          initial: AntiPlaneSolution | None = None) -> AntiPlaneSolution:
    """Solve a coupled anti-plane flow.

    Args:
        problem: The flow.
        options: Numerical options.
        initial: A solution to start Newton from, skipping the Newtonian and local
            stages: on the same mesh (sweeps in a parameter) or on another mesh of the
            section (interpolated: a coarse solve as the start of a fine one, see
            :func:`solve_sequence`). A non-local initial solved at a larger ``I_reg``
            is continued down to the target from there. If Newton fails from it, the
            solve starts again without it (the attempts record both).

    Raises:
        ValueError: bad data (before any solve).
        ConvergenceError: Newton and the continuations failed, or the field is unphysical.
    """
    t_start = time.perf_counter()
    dom, model = problem.domain, problem.model
    mesh, comm = dom.mesh, dom.mesh.comm
    k = options.degree
    cell = mesh.basix_cell()
    import basix.ufl
    el_w = basix.ufl.element("Lagrange", cell, k + 1)
    el = basix.ufl.element("Lagrange", cell, k)
    W = dolfinx.fem.functionspace(mesh, basix.ufl.mixed_element([el_w, el, el]))
    V = dolfinx.fem.functionspace(mesh, ("Lagrange", k))
    subs = [_collapse(W.sub(i)) for i in range(3)]
    fdim = dom.tdim - 1
    mesh.topology.create_connectivity(fdim, dom.tdim)

    P = _pressure(problem, mesh, V)
    P_f = dolfinx.fem.Function(V, name="pressure")
    P_f.interpolate(dolfinx.fem.Expression(P, V.element.interpolation_points))
    pmin = comm.allreduce(float(np.min(P_f.x.array, initial=np.inf)), op=MPI.MIN)
    if not pmin > 0:
        raise ValueError(f"pressure must be > 0 on the whole section, got min {pmin:.4g} Pa")
    t0 = model.grain.inertial_time(P)
    f = _body_force(problem, mesh, subs[0][0])
    _corner_locked_cells(dom, [w.where for w in problem.walls])

    # Dirichlet data: the wall velocities on W.sub(0), shear rates on W.sub(1).
    w_bcs, g_bcs, w_bcs_collapsed = [], [], []
    for wall in problem.walls:
        Vw, _ = subs[0]
        wf = _function_of(wall.velocity, Vw, "wall_velocity")
        dofs = dolfinx.fem.locate_dofs_topological((W.sub(0), Vw), fdim, dom.facets(wall.where))
        w_bcs.append(dolfinx.fem.dirichletbc(wf, dofs, W.sub(0)))
        w_bcs_collapsed.append(dolfinx.fem.dirichletbc(wf, dofs[1]))
    ds = ufl.Measure("ds", domain=mesh, subdomain_data=dom.facet_tags)
    boundary_terms = []
    rate_dofs = []
    Vg, _ = subs[1]
    for bc in problem.bcs:
        if isinstance(bc, ShearRate):
            dofs = dolfinx.fem.locate_dofs_topological((W.sub(1), Vg), fdim, dom.facets(bc.where))
            rate_dofs.append((bc, dofs))
        else:
            boundary_terms.append((ds(dom.tag(bc.where)), bc))
    for bc, dofs in _free_corners(rate_dofs, Vg):
        gf = _function_of(bc.value, Vg, "wall_shear_rate")
        g_bcs.append(dolfinx.fem.dirichletbc(gf, dofs, W.sub(1)))

    closure = model.closure
    if isinstance(closure, ProfileLength):
        inv_fixed = _function_of(lambda xx: closure.inv_ell2(0.0, None, model.grain, xx), V, "inv_ell2")
        inv_of = lambda gg: inv_fixed  # noqa: E731
    else:
        inv_of = lambda gg: closure.inv_ell2(gg, t0, model.grain)  # noqa: E731

    # Scales: stress from the body force (or the yield stress at moving walls), rates from
    # the local law at twice the yield stress ratio.
    h_section = np.sqrt(_integral(1.0 * ufl.dx(domain=mesh), P_f))
    f_abs = _integral(abs(f) * ufl.dx(domain=mesh), P_f) / h_section**2
    P_ref = _integral(P * ufl.dx(domain=mesh), P_f) / h_section**2
    t0_ref = model.grain.inertial_time(P_ref)
    g_ref = max(float(regularised_inertial_number(model.law, 2 * model.law.yield_ratio, 0.0,
                                                  mod=np)) / t0_ref, 1e-300)
    f_ref = f_abs if f_abs > 0 else P_ref * model.law.yield_ratio / h_section

    u = dolfinx.fem.Function(W, name="coupled")
    w, g, m = ufl.split(u)
    v, s, q = ufl.TestFunctions(W)
    dx = ufl.dx(metadata={"quadrature_degree": 2 * k + 3})
    I_reg_c = dolfinx.fem.Constant(mesh, PETSc.ScalarType(options.I_reg))
    s_c = dolfinx.fem.Constant(mesh, PETSc.ScalarType(1.0))  # continuation in the non-local term
    scales = (1.0 / f_ref, 1.0 / g_ref, 1.0 / g_ref)

    def residual(local: bool, I_reg=I_reg_c, with_s: bool = False, complementarity=False):
        inv = (lambda gg: inv_of(gg) / s_c) if with_s else inv_of  # noqa: E731
        return anti_plane_residual((w, g, m), (v, s, q), law=model.law, closure_inv_ell2=inv,
                                   c=model.c, P=P, t0=t0, f=f, I_reg=I_reg,
                                   rate_scale=g_ref if complementarity else None,
                                   boundary_terms=boundary_terms, local=local,
                                   scales=scales, dx=dx)

    petsc_opts = _petsc_options(options)
    F0 = {}

    def atol_of(F, bcs):
        # relative to the first iterate of each stage, or to the load (_reference_residual)
        key = id(F)
        if key not in F0:
            F0[key] = _reference_residual(F, u, bcs)
        return max(options.rtol * F0[key], 1e-300)

    newton = _Newton(u, w_bcs + g_bcs, petsc_opts, atol_of)

    def set_bcs(bcs):
        for bc in bcs:
            bc.set(u.x.array)
        u.x.scatter_forward()

    if problem.local:
        # the local mu(I) flow with mu eliminated (one field, a convex problem), from the
        # Newtonian + Picard start at I_reg = 0.1 (or the target, if larger), continued
        # down to the target; (g, mu) are then derived from w
        I_start = options.I_reg if initial is not None else max(options.I_reg, START_REG)
        if initial is not None:
            _transfer(initial, u, subs)
        else:
            _newtonian_start(u, subs, w_bcs_collapsed, P, t0, f, model, g_ref, dx, I_start)
        _local_flow(u, subs, newton, w_bcs_collapsed, options, P, t0, f, model, f_ref, dx,
                    I_reg_c, I_start)
    elif initial is not None:
        _transfer(initial, u, subs)
        set_bcs(w_bcs + g_bcs)
    else:
        # 1-2. Newtonian + Picard start, then the local problem by Newton at I_reg = 0.1
        # (or the target, if larger): the "local-rheology start" of the non-local stage
        I_start = max(options.I_reg, START_REG)
        _newtonian_start(u, subs, w_bcs_collapsed, P, t0, f, model, g_ref, dx, I_start)
        I_reg_c.value = I_start
        if not newton(residual(True), "local", bcs=w_bcs):
            newton.fail("local mu(I) problem (the start of the non-local one)")
        I_reg_c.value = options.I_reg
        set_bcs(g_bcs)  # the wall shear rates of eq. 4, for the non-local stage

    # the regularisation the initial solution was solved at (larger: continued from there)
    I_initial = max(options.I_reg, initial.info.get("I_reg", options.I_reg)) \
        if initial is not None and not initial.problem.local else options.I_reg

    def nonlocal_stage(rule: str) -> bool:
        # with the flow rule as ``rule``: a direct attempt; then, from the start again, at
        # the start's regularisation, by continuation in s (the non-local term x s, cluster
        # size x sqrt(s)); then continuation down in I_reg to the target
        complementarity = rule == "complementarity"
        tag = "" if complementarity else "_eq"          # in the attempts' kinds
        saved = u.x.array.copy()
        newton.bounds = _stress_ratio_bounds(u, subs[2][1]) if complementarity else None
        F_nl = residual(False, with_s=True, complementarity=complementarity)
        s_c.value = 1.0
        if I_initial > options.I_reg:
            # from a solution at a larger regularisation: Newton there, then down to the target
            I_reg_c.value = I_initial
            ok = newton(F_nl, f"nonlocal{tag}_initial", stall=STALL_IT) and _continuation(
                newton, F_nl, I_reg_c, I_initial, options.I_reg, f"nonlocal{tag}_reg",
                options.continuation_steps)
            return finish_stage(ok, F_nl, tag, saved)
        I_reg_c.value = options.I_reg
        ok = newton(F_nl, f"nonlocal{tag}", max_it=DIRECT_MAX_IT, stall=STALL_IT)
        if not ok and options.continuation_steps > 0:
            I_now = I_reg_c.value = max(options.I_reg, START_REG) if initial is None \
                else options.I_reg
            for s0 in S_STARTS:  # from the start again at a smaller s if Newton fails
                u.x.array[:] = saved
                s_c.value = s0
                if ok := newton(F_nl, f"nonlocal{tag}_s_start"):
                    break
            ok = ok and _continuation(newton, F_nl, s_c, s0, 1.0, f"nonlocal{tag}_s",
                                      options.continuation_steps)
            if ok and options.I_reg < I_now:
                ok = _continuation(newton, F_nl, I_reg_c, I_now, options.I_reg,
                                   f"nonlocal{tag}_reg", options.continuation_steps)
        return finish_stage(ok, F_nl, tag, saved)

    def finish_stage(ok, F_nl, tag, saved) -> bool:
        if ok:
            # one more Newton step from the converged field (in the quadratic basin): the
            # residual norm weighs (K) and (M) by the cell area against (N), so the
            # tolerance can be met while the flow rule is converged less far (a channel
            # on 160 cells: mu off by 1.2e-6 at the tolerance, 1.7e-8 after this step)
            converged = u.x.array.copy()
            ok = newton(F_nl, f"nonlocal{tag}_final", force=True)
            if not ok and newton.attempts[-1]["residuals"][0] < 1e-12 * F0[id(F_nl)]:
                # the step's line search cannot lower a residual at round-off (seen on 2
                # ranks: 1.9e-15 before the step): the converged field stands
                u.x.array[:] = converged
                ok = True
        if not ok:
            u.x.array[:] = saved
        newton.bounds = None
        return ok

    # the flow rule as a complementarity with mu >= 0 first (coupled.forms), the equality
    # if that fails (a moving wall whose corners carry a velocity jump)
    rules = ("complementarity", "equality") if options.flow_rule == "complementarity" \
        else ("equality",)
    flow_rule = None
    if not problem.local:
        flow_rule = next((r for r in rules if nonlocal_stage(r)), None)
        if flow_rule is None and initial is not None:
            return _without_initial(problem, options, newton, "Newton failed", t_start)
        if flow_rule is None:
            newton.fail("non-local problem")

    try:
        sol = _finish(problem, options, u, W, V, P, P_f, t0, f, inv_of, closure, model, w_bcs,
                      newton, g_ref, dx, t_start)
    except ConvergenceError as exc:
        if initial is None or problem.local:
            raise
        return _without_initial(problem, options, newton, f"Newton found a rejected root "
                                f"({str(exc).split(':')[0]})", t_start)
    sol.info["flow_rule"] = flow_rule  # the form of (K) the non-local solve converged with
    return sol


def _without_initial(problem, options, newton, why: str, t_start) -> AntiPlaneSolution:
    """The solve again from the local-rheology start, after the start from an initial
    solution failed; the failed attempts come first in ``info["attempts"]``."""
    warnings.warn(f"{why} from the initial solution: solving again from the local-rheology "
                  "start", RuntimeWarning, stacklevel=3)
    sol = solve(problem, options)
    sol.info["attempts"][:0] = newton.attempts
    sol.info["newton_iterations"] = sum(a["iterations"] for a in sol.info["attempts"])
    sol.info["solve_seconds"] = time.perf_counter() - t_start
    return sol


def solve_sequence(problems, options: CoupledOptions = CoupledOptions(),
                   progress: Callable[[str], None] | None = None) -> AntiPlaneSolution:
    """Solve one flow on a sequence of meshes of its section, coarse to fine (mesh
    sequencing): every mesh but the last is solved at the soft regularisation of the local
    start (``I_reg = 0.1``, or the target if larger), each from the one before (its
    solution interpolated); the last mesh starts from there at that regularisation and
    is continued down to the target ``I_reg``. The stiff first steps of the continuation
    in s, whose factorisations dominate a large mesh's solve, are then taken on the
    coarsest mesh only.

    Args:
        problems: AntiPlaneProblems that differ only in their mesh, coarse to fine (for a
            gmsh section: the same geometry meshed at several sizes). Their data (model,
            forces, boundary names) should be the same; the coarse solves only give the
            start, so only the last problem's data decide the result.
        options: For every solve (the coarse ones at the soft regularisation).
        progress: Called with a line after each mesh.

    Returns:
        The last mesh's solution; ``info["sequence"]`` lists each mesh's DOFs, Newton
        iterations and seconds (``solve_seconds`` covers them all).
    """
    problems = list(problems)
    if not problems:
        raise ValueError("solve_sequence needs at least one problem")
    if any(p.local for p in problems):
        raise ValueError("solve_sequence is for the non-local problem (local=False)")
    t = time.perf_counter()
    coarse = replace(options, I_reg=max(options.I_reg, START_REG))
    sol, levels = None, []
    for i, p in enumerate(problems):
        last = i == len(problems) - 1
        sol = solve(p, options if last else coarse, initial=sol)
        levels.append({"ndofs": sol.info["ndofs"], "I_reg": sol.info["I_reg"],
                       "newton_iterations": sol.info["newton_iterations"],
                       "seconds": sol.info["solve_seconds"]})
        if progress is not None:
            progress(f"mesh {i + 1}/{len(problems)}: {sol.info['ndofs']} DOFs, "
                     f"{sol.info['newton_iterations']} Newton iterations, "
                     f"{sol.info['solve_seconds']:.1f} s")
    sol.info["sequence"] = levels
    sol.info["solve_seconds"] = time.perf_counter() - t
    return sol


START_REG = 1e-1  # I_reg of the local start (a soft law: Newton converges in a few steps)
DIRECT_MAX_IT = 15  # Newton iterations of a direct attempt before a continuation
# first values of the continuation in the non-local term, tried in turn (the largest first:
# the least stiff first step)
S_STARTS = (1.0 / 4.0, 1.0 / 16.0, 1.0 / 64.0)


STALL_IT = 3  # an attempt stops when 3 iterations have not halved its best residual


def _stall_test(snes, window: int):
    """SNES's own test (``atol``, ``rtol``, ``max_it``; no step-size test) plus a stall
    test: after ``2 window`` iterations, stop (DIVERGED_LOCAL_MIN) once the last
    ``window`` iterations have not halved the best residual before them. Used for the
    steps of a continuation: Newton there can be stuck near a minimum of |F| that is not
    a root, and the continuation then takes a smaller step at once. The convergence criteria are
    SNES's, unchanged."""
    rtol, atol, _, max_it = snes.getTolerances()
    hist = []
    R = PETSc.SNES.ConvergedReason

    def test(snes_, it, norms):
        fnorm = norms[2]
        if it == 0:
            hist.clear()
        hist.append(fnorm)
        if not np.isfinite(fnorm):
            return R.DIVERGED_FUNCTION_NANORINF
        if fnorm < atol:
            return R.CONVERGED_FNORM_ABS
        if it > 0 and fnorm <= rtol * hist[0]:
            return R.CONVERGED_FNORM_RELATIVE
        if it >= max_it:
            return R.DIVERGED_MAX_IT
        if it >= 2 * window and min(hist[-window:]) > 0.5 * min(hist[:-window]):
            return R.DIVERGED_LOCAL_MIN
        return R.CONVERGED_ITERATING

    return test


def _continuation(newton, F, const, a: float, b: float, kind: str, steps: int, bcs=None,
                  stall: int = STALL_IT, grow_it: int | None = None) -> bool:
    """Move the Constant ``const`` from a (solved) to b geometrically, ``steps`` steps at
    first; a step doubles after a success and halves (from the last converged field)
    after a failure, down to 1/32 of the first step."""
    if steps <= 0:
        return False
    u = newton.u
    x, x_end = np.log(a), np.log(b)
    step0 = (x_end - x) / steps
    step, k = step0, 0
    while abs(x_end - x) > 1e-12:
        saved = u.x.array.copy()
        k += 1
        if abs(x_end - x) <= abs(step):
            step = x_end - x  # the last step: a failure halves what is left
        trial = x + step
        const.value = np.exp(trial)
        if newton(F, f"{kind}{k}", bcs=bcs, stall=stall):
            grow = grow_it is None or newton.attempts[-1]["iterations"] <= grow_it
            x, step = trial, (2 * step if grow else step)
        else:
            u.x.array[:] = saved
            step /= 2
            if abs(step) < abs(step0) / 32:
                const.value = np.exp(x)
                return False
    const.value = b
    return True


def _local_flow(u, subs, newton, bcs, options, P, t0, f, model, f_ref, dx, I_reg_c, I_start):
    """The local problem as one field (``coupled.forms.local_flow_energy``): Newton from
    the w in ``u`` at ``I_start``, continued down in I_reg to the target; then
    ``g = |grad w|_d`` and ``mu = mu_r(t0 g)`` in ``u``. Raises ConvergenceError."""
    (Vw, map_w), (Vg, map_g), (Vm, map_m) = subs
    wl = dolfinx.fem.Function(Vw, name="velocity")
    wl.x.array[:] = u.x.array[map_w]
    for bc in bcs:
        bc.set(wl.x.array)
    wl.x.scatter_forward()
    E = (1.0 / f_ref) * local_flow_energy(wl, law=model.law, P=P, t0=t0, f=f, I_reg=I_reg_c,
                                          dx=dx)
    F = ufl.derivative(E, wl, ufl.TestFunction(Vw))
    ref = {}

    def atol_of(F_, bcs_):
        # a start that is already close, as Picard's, must not make the tolerance
        # unreachable (_reference_residual)
        if "F0" not in ref:
            ref["F0"] = _reference_residual(F_, wl, bcs_)
        return max(options.rtol * ref["F0"], 1e-300)

    newton_w = _Newton(wl, bcs, _petsc_options(options, spd=True), atol_of)
    newton_w.attempts = newton.attempts  # one history
    I_reg_c.value = I_start
    ok = newton_w(F, "local")
    if ok and options.I_reg < I_start:
        # a longer stall window: on this convex problem Newton's damped phase is slow but
        # ends in quadratic convergence; a step that took long is not enlarged
        ok = _continuation(newton_w, F, I_reg_c, I_start, options.I_reg, "local_reg",
                           options.continuation_steps, stall=3 * STALL_IT, grow_it=10)
    if not ok:
        newton_w.fail("local mu(I) problem")
    I_reg_c.value = options.I_reg
    gn = local_shear_rate(wl, model.law, t0, options.I_reg)
    mu = regularised_stress_ratio(model.law, gn * t0, options.I_reg)
    for V_, map_, expr in ((Vg, map_g, gn), (Vm, map_m, mu)):
        u.x.array[map_] = vertex_average(expr, V_)
    u.x.array[map_w] = wl.x.array
    u.x.scatter_forward()


def _reference_residual(F, u, bcs) -> float:
    """What a stage's Newton tolerance is relative to: the larger of the residual norm at
    ``u`` and at rest (``u = 0`` but the Dirichlet data: the size of the load), so that a
    start that already solves the problem (a converged initial) does not make the
    tolerance unreachable."""
    saved = u.x.array.copy()
    u.x.array[:] = 0.0
    for bc in bcs:
        bc.set(u.x.array)
    u.x.scatter_forward()
    at_rest = residual_norm(F, u, bcs)
    u.x.array[:] = saved
    u.x.scatter_forward()
    return max(residual_norm(F, u, bcs), at_rest)


def vertex_average(expr, V) -> np.ndarray:
    """At each node of the P1 space V, the area-weighted mean of the cells' values of
    ``expr`` there (for fields that jump between cells, as grad w): a lumped projection
    with vertex quadrature; positive for a positive expr, exact for what the cells agree
    on, also on the boundary. Local array of V, ghosts included."""
    dv = ufl.dx(domain=V.mesh, metadata={"quadrature_rule": "vertex", "quadrature_degree": 1})
    te = ufl.TestFunction(V)
    num, den = (dolfinx.fem.assemble_vector(dolfinx.fem.form(e * te * dv)) for e in (expr, 1.0))
    for vec in (num, den):
        vec.scatter_reverse(dolfinx.la.InsertMode.add)
        vec.scatter_forward()
    return num.array / den.array


def _transfer(initial: AntiPlaneSolution, u, subs) -> None:
    """The mixed field of ``initial`` into ``u``: copied on the same space, else
    interpolated field by field (another mesh of the section or another degree). Raises
    ValueError, before any solve, for an initial that is not an AntiPlaneSolution, is
    not finite, or whose mesh does not cover this one (interpolation points outside it,
    by more than round-off, would get no value)."""
    if not isinstance(initial, AntiPlaneSolution):
        raise TypeError(f"initial must be an AntiPlaneSolution, got {type(initial).__name__}")
    src = initial._mixed
    comm = u.function_space.mesh.comm
    if src.function_space == u.function_space:
        u.x.array[:] = src.x.array
    else:
        mesh = u.function_space.mesh
        cells = np.arange(mesh.topology.index_map(mesh.topology.dim).size_local, dtype=np.int32)
        covered, datas = None, {}
        for i, (V_to, map_to) in enumerate(subs):
            V_from, map_from = _collapse(src.function_space.sub(i))
            f_from, f_to = dolfinx.fem.Function(V_from), dolfinx.fem.Function(V_to)
            # the point location, once per pair of elements (g and mu share theirs)
            key = (V_to.ufl_element(), V_from.ufl_element())
            if key not in datas:
                datas[key] = dolfinx.fem.create_interpolation_data(V_to, V_from, cells,
                                                                   padding=1e-10)
            data = datas[key]
            if covered is None:  # 1 interpolated is 1 wherever a source cell was found
                f_from.x.array[:] = 1.0
                f_to.interpolate_nonmatching(f_from, cells, data)
                covered = comm.allreduce(bool(np.all(np.abs(f_to.x.array[
                    :V_to.dofmap.index_map.size_local] - 1.0) < 1e-8)), op=MPI.LAND)
                if not covered:
                    raise ValueError("the initial solution's mesh does not cover this mesh: "
                                     "give a solution on a mesh of the same section")
            f_from.x.array[:] = src.x.array[map_from]
            f_to.interpolate_nonmatching(f_from, cells, data)
            f_to.x.scatter_forward()
            u.x.array[map_to] = f_to.x.array
        u.x.scatter_forward()
    if not comm.allreduce(bool(np.all(np.isfinite(u.x.array))), op=MPI.LAND):
        raise ValueError("the initial solution is not finite (NaN or infinite values): give a "
                         "converged solution")


def _newtonian_start(u, subs, bcs, P, t0, f, model, g_ref, dx, I_reg, iterations=8):
    """Stages 1-2 start: a Newtonian flow with viscosity ``P b_y t0`` (the law's slope at
    yield), then Picard (Kacanov) iterations of the local law with the secant viscosity
    ``P mu(I)/gdot``, ``mu(I) = mu_y I/sqrt(I^2 + I_reg^2) + (mu(I) - mu_y)`` (a positive,
    monotone regularised law, used for the start only). Sets (w, |grad w|, mu)."""
    from nonlocal_fem.coupled.forms import yield_slope
    Vw, map_w = subs[0]
    law = model.law
    wt, vt = ufl.TrialFunction(Vw), ufl.TestFunction(Vw)
    wk = dolfinx.fem.Function(Vw)
    d = gradient_floor(law, I_reg) / t0

    def mu_of(I):
        viscous = law.b * I if hasattr(law, "b") else (law.mu_2 - law.mu_s) * I / (I + law.I0)
        return law.yield_ratio * I / ufl.sqrt(I * I + I_reg**2) + viscous

    eta = P * t0 * yield_slope(law)
    opts = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}
    a_form = None
    for it in range(iterations + 1):
        if it > 0:
            I = ufl.sqrt(ufl.inner(ufl.grad(wk), ufl.grad(wk)) + d * d) * t0
            eta = P * mu_of(I) * t0 / I
        a_form = eta * ufl.inner(ufl.grad(wt), ufl.grad(vt)) * dx
        lp = dolfinx.fem.petsc.LinearProblem(a_form, f * vt * dx, bcs=bcs, u=wk,
                                             petsc_options_prefix=f"ap_start{it}_",
                                             petsc_options=opts)
        lp.solve()
        forget_options(f"ap_start{it}_", opts)
    grad_norm = ufl.sqrt(ufl.inner(ufl.grad(wk), ufl.grad(wk)) + d * d)
    Vg, map_g = subs[1]
    Vm, map_m = subs[2]
    gn = dolfinx.fem.Function(Vg)
    gn.interpolate(dolfinx.fem.Expression(grad_norm, Vg.element.interpolation_points))
    mn = dolfinx.fem.Function(Vm)
    mn.interpolate(dolfinx.fem.Expression(eta * grad_norm / P, Vm.element.interpolation_points))
    u.x.array[map_w] = wk.x.array
    u.x.array[map_g] = np.maximum(gn.x.array, 1e-3 * g_ref)
    u.x.array[map_m] = mn.x.array
    u.x.scatter_forward()


def _finish(problem, options, u, W, V, P, P_f, t0, f, inv_of, closure, model, w_bcs, newton,
            g_ref, dx, t_start):
    mesh, comm = V.mesh, V.mesh.comm
    wh, gh, mh = (u.sub(i).collapse() for i in range(3))
    wh.name, gh.name, mh.name = "velocity", "shear_rate", "stress_ratio"
    gmin = comm.allreduce(float(np.min(gh.x.array, initial=np.inf)), op=MPI.MIN)
    gmax = comm.allreduce(float(np.max(gh.x.array, initial=-np.inf)), op=MPI.MAX)
    mmin = comm.allreduce(float(np.min(mh.x.array, initial=np.inf)), op=MPI.MIN)
    mmax = comm.allreduce(float(np.max(mh.x.array, initial=-np.inf)), op=MPI.MAX)
    last = newton.attempts[-1] if newton.attempts else {"residuals": [], "reason": 0}
    if gmin < -options.negative_tol * g_ref:
        raise ConvergenceError(
            f"Newton converged to a field with negative shear rate (min {gmin:.3e} 1/s, scale "
            f"{g_ref:.3e} 1/s): an unphysical root. Refine the mesh.", last["residuals"],
            last["reason"])
    if gmax < 1e-6 * g_ref:
        raise ConvergenceError(f"Newton converged to the jammed root (max shear rate {gmax:.3e} "
                               "1/s)", last["residuals"], last["reason"])
    if isinstance(model.law, JopLaw) and mmax >= model.law.mu_2:
        raise ConvergenceError(f"the stress ratio reaches {mmax:.4g} >= mu_2 = {model.law.mu_2}: "
                               "no steady flow with the Jop law", last["residuals"], last["reason"])

    def derived(expr, name):
        fn = dolfinx.fem.Function(V, name=name)
        fn.interpolate(dolfinx.fem.Expression(expr, V.element.interpolation_points))
        return fn

    gb = derived(regularised_inertial_number(model.law, mh, options.I_reg) / t0, "local_shear_rate")
    I_f = derived(gh * t0, "inertial_number")
    ell = dolfinx.fem.Function(V, name="cluster_size")
    if problem.local:
        ell.x.array[:] = 0.0
    else:
        inv = derived(inv_of(gh), "inv_ell2").x.array
        with np.errstate(divide="ignore"):
            ell.x.array[:] = np.minimum(1.0 / np.sqrt(np.maximum(inv, 0.0)), 1e30)

    # wall reactions: Int f v_i - tau . grad v_i, v_i = 1 on the wall's velocity dofs
    # (dofs shared by n walls count 1/n to each)
    Vw = wh.function_space
    dom = problem.domain
    fdim = dom.tdim - 1
    wall_dofs = [dolfinx.fem.locate_dofs_topological(Vw, fdim, dom.facets(wl.where))
                 for wl in problem.walls]
    indicators = []
    for dd in wall_dofs:  # 1 on the wall's dofs, made consistent across ranks
        ind = dolfinx.fem.Function(Vw)
        ind.x.array[dd] = 1.0
        ind.x.petsc_vec.ghostUpdate(addv=PETSc.InsertMode.MAX_VALUES, mode=PETSc.ScatterMode.REVERSE)
        ind.x.scatter_forward()
        indicators.append(ind.x.array.copy())
    count = np.maximum(np.sum(indicators, axis=0), 1.0)
    vi = dolfinx.fem.Function(Vw)
    if problem.local:  # the flux of the one-field problem that was solved
        gn = local_shear_rate(wh, model.law, t0, options.I_reg)
        tau = P * regularised_stress_ratio(model.law, gn * t0, options.I_reg) * ufl.grad(wh) / gn
    else:
        floor = gradient_floor(model.law, options.I_reg) / t0
        tau = P * mh * ufl.grad(wh) / ufl.sqrt(gh * gh + floor**2)
    forms_ = {}
    forces = {}
    for wl, ind in zip(problem.walls, indicators):
        vi.x.array[:] = ind / count
        form = forms_.setdefault("r", dolfinx.fem.form(
            (f * vi - ufl.inner(tau, ufl.grad(vi))) * dx))
        force = comm.allreduce(dolfinx.fem.assemble_scalar(form), op=MPI.SUM)
        length = _integral(1.0 * ufl.ds(domain=mesh, subdomain_data=dom.facet_tags,
                                        subdomain_id=dom.tag(wl.where)), wh)
        forces[str(wl.where)] = {"force_per_length": float(force), "length": float(length),
                                 "mean_shear_stress": float(force / length)}

    ndofs = W.dofmap.index_map.size_global * W.dofmap.index_map_bs
    info = {"converged": True,
            "newton_iterations": sum(a["iterations"] for a in newton.attempts),
            "attempts": newton.attempts, "ndofs": int(ndofs), "ranks": comm.size,
            "linear_solver": options.linear_solver, "I_reg": options.I_reg,
            "solve_seconds": time.perf_counter() - t_start, "shear_rate_scale": g_ref,
            "shear_rate_min": gmin, "shear_rate_max": gmax,
            "stress_ratio_min": mmin, "stress_ratio_max": mmax, "wall_forces": forces}
    sol = AntiPlaneSolution(problem, wh, gh, mh, gb, I_f, ell, P_f, info, _mixed=u)
    info["flow_rate"] = sol.flow_rate()
    info["area"] = sol.area()
    return sol


def write_vtx(solution: AntiPlaneSolution, path) -> Path:
    """All fields, interpolated onto the velocity space, in one VTX folder (ParaView)."""
    from nonlocal_fem.io import write_vtx as _write
    Vw = solution.velocity.function_space
    out = []
    for name, fn in solution.fields().items():
        g = dolfinx.fem.Function(Vw, name=name)
        g.interpolate(fn)
        out.append(g)
    return _write(path, out)


def section_cut(solution: AntiPlaneSolution, n: int = 200) -> dict[str, np.ndarray]:
    """A vertical cut through the middle of the section's bounding box (y from bottom to
    top at the mid x), the cut a 1D profile would be compared with."""
    x = solution.velocity.function_space.mesh.geometry.x
    comm = solution.velocity.function_space.mesh.comm
    lo, hi = np.empty(2), np.empty(2)   # buffer reductions (element-wise over ranks)
    comm.Allreduce(np.ascontiguousarray(x[:, :2].min(axis=0) if len(x) else np.full(2, np.inf)),
                   lo, op=MPI.MIN)
    comm.Allreduce(np.ascontiguousarray(x[:, :2].max(axis=0) if len(x) else np.full(2, -np.inf)),
                   hi, op=MPI.MAX)
    xm = 0.5 * (lo[0] + hi[0])
    eps = 1e-9 * (hi[1] - lo[1])
    c = solution.cut((xm, lo[1] + eps), (xm, hi[1] - eps), n)
    keep = np.isfinite(c["velocity"]) & (c["velocity"] > -np.inf)
    return {k: v[keep] for k, v in c.items()}


def cut_figure(cuts: dict, path, title: str = "", d: float | None = None) -> Path:
    """Velocity, shear rate (with the local law's) and stress ratio along cuts
    {label: cut}; coordinates in grain diameters when d is given."""
    from nonlocal_fem.plot import pyplot, save_figure
    plt = pyplot()
    scale, unit = (d, "d") if d else (1.0, "m")
    fig, ax = plt.subplots(1, 3, figsize=(13, 4), sharey=True)
    for i, (label, c) in enumerate(cuts.items()):
        y = c["y"] / scale
        ax[0].plot(c["velocity"], y, f"C{i}", lw=2, label=label)
        ax[1].semilogx(np.maximum(c["shear_rate"], 1e-12), y, f"C{i}", lw=2)
        ax[1].semilogx(np.maximum(c["local_shear_rate"], 1e-12), y, f"C{i}:", lw=1)
        ax[2].plot(c["stress_ratio"], y, f"C{i}", lw=2)
    ax[0].set(xlabel="velocity w [m/s]", ylabel=f"y [{unit}]")
    ax[0].legend(fontsize=8)
    ax[1].set(xlabel="shear rate [1/s] (dotted: local law)")
    ax[2].set(xlabel="stress ratio mu")
    return save_figure(fig, ax, path, title)

