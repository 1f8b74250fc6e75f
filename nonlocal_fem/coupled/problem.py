"""The coupled anti-plane problem: its data (walls, pressure, body force, shear-rate
conditions), its numerical options, and the problem on a mesh (:class:`Discrete`: the
mixed space of (w, gdot, mu), the data as UFL/DOLFINx objects, the Dirichlet conditions
and the scales the residuals are made dimensionless with).

Boundary conditions: ``walls`` hold a given velocity (no slip: 0); every other boundary
is stress free (a free surface, or a symmetry line of the section). The shear rate takes
the solver core's conditions (:mod:`nonlocal_fem.fem.forms`); untouched boundaries have zero
flux. A free surface may not carry a Dirichlet shear rate.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from nonlocal_fem._dolfinx import MPI, PETSc, dolfinx, ufl
from nonlocal_fem.parallel import global_min
from nonlocal_fem.coupled.forms import anti_plane_residual, regularised_inertial_number
from nonlocal_fem.fem.forms import Flux, Robin, ShearRate
from nonlocal_fem.fem.mesh import Domain
from nonlocal_fem.fem.newton import check_newton_options
from nonlocal_fem.model.rheology import NonlocalModel, ProfileLength

__all__ = ["Wall", "UniformPressure", "HydrostaticPressure", "PressureField",
           "AntiPlaneProblem", "CoupledOptions", "Discrete", "discretise"]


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
        stress_ratio_step: The largest change of the stress ratio mu [-] at any DOF in
            one Newton step when a failed attempt of the non-local stage with the
            complementarity flow rule is repeated (``coupled.step``: the step is scaled
            before its line search; the equality fallback is not limited); 0: no retry.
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
    stress_ratio_step: float = 0.05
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
        if not (isinstance(self.stress_ratio_step, (int, float))
                and 0 <= self.stress_ratio_step < np.inf):
            raise ValueError(f"stress_ratio_step must be a finite number >= 0 (0: no limit), "
                             f"got {self.stress_ratio_step!r}")
        if self.linear_solver not in ("lu", "iterative"):
            raise ValueError(f"linear_solver must be 'lu' or 'iterative', got "
                             f"{self.linear_solver!r}")


def collapse(sub):
    """(collapsed space, dof map into the mixed space as one int array)."""
    V, dofs = sub.collapse()
    if isinstance(dofs, (list, tuple)):  # DOLFINx 0.11 returns one array per block
        dofs = dofs[0] if len(dofs) == 1 else np.concatenate(dofs)
    return V, np.asarray(dofs, dtype=np.int32)


def integral(form, like) -> float:
    """The integral of a scalar form over all ranks (``like``: a Function on the mesh)."""
    comm = like.function_space.mesh.comm
    return comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(form)), op=MPI.SUM)


def function_of(value, V, name):
    """A number, callable of x or Function as a Function on V."""
    f = dolfinx.fem.Function(V, name=name)
    if isinstance(value, dolfinx.fem.Function):
        f.interpolate(value)
    elif callable(value):
        f.interpolate(lambda x: np.broadcast_to(np.asarray(value(x), float), (x.shape[1],)))
    else:
        f.x.array[:] = float(value)
    return f


def body_force(problem, mesh, V):
    """A Constant, the given Function itself, or a callable interpolated onto V."""
    f = problem.body_force
    if isinstance(f, (int, float)):
        return dolfinx.fem.Constant(mesh, PETSc.ScalarType(f))
    if isinstance(f, dolfinx.fem.Function):
        return f
    return function_of(f, V, "body_force")


def pressure_expression(problem, mesh, V):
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
    return function_of(p.P, V, "pressure")


def corner_locked_cells(dom, walls) -> int:
    """Cells (all ranks) with two or more facets on walls with a given velocity, with a
    warning when there are any: w is fixed on all their boundary nodes but the interior
    ones (P2: 5 of 6), so the velocity is locked there: |grad w| = 0 at the corner while
    eq. 4 gives gdot > 0, the flow rule cannot hold and mu sits at its bound 0. Mesh
    corners with two cells (``rectangle(..., diagonal="crossed")``; gmsh meshes usually
    have them)."""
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
                      RuntimeWarning, stacklevel=5)  # the caller of solve
    return n


def free_corners(rate_dofs, Vg):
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


def petsc_options(opts: CoupledOptions, spd: bool = False) -> dict:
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


@dataclass
class Discrete:
    """A coupled problem on its mesh, shared by the stages of a solve.

    Attributes:
        W: The mixed space of (w, gdot, mu) (Lagrange k + 1, k, k); V: Lagrange k.
        subs: Per field of W, (its collapsed space, its DOFs in W).
        P, P_f: Pressure [Pa] as a UFL expression and as a Function on V.
        t0: Inertial time [s] (UFL); f: body force [N/m^3] (Constant or Function).
        w_bcs, g_bcs: Dirichlet conditions on W (wall velocities, shear rates);
            w_bcs_collapsed: the wall velocities on the collapsed velocity space.
        boundary_terms: [(boundary measure, Flux or Robin)] of eq. 4.
        inv_fixed: 1/ell^2 [1/m^2] of a ProfileLength closure (a Function on V).
        g_ref, f_ref: Rate [1/s] and force [N/m^3] scales of the residuals.
        u: The mixed unknown; dx: the quadrature measure.
        I_reg_c, s_c: Constants: the regularisation, the factor of the non-local term.
    """

    problem: AntiPlaneProblem
    options: CoupledOptions
    W: dolfinx.fem.FunctionSpace
    V: dolfinx.fem.FunctionSpace
    subs: list[tuple[dolfinx.fem.FunctionSpace, np.ndarray]]
    P: ufl.core.expr.Expr
    P_f: dolfinx.fem.Function
    t0: ufl.core.expr.Expr
    f: dolfinx.fem.Constant | dolfinx.fem.Function
    w_bcs: list[dolfinx.fem.DirichletBC] = field(default_factory=list)
    g_bcs: list[dolfinx.fem.DirichletBC] = field(default_factory=list)
    w_bcs_collapsed: list[dolfinx.fem.DirichletBC] = field(default_factory=list)
    boundary_terms: list[tuple[ufl.Measure, Flux | Robin]] = field(default_factory=list)
    inv_fixed: dolfinx.fem.Function | None = None
    g_ref: float = 0.0
    f_ref: float = 0.0
    u: dolfinx.fem.Function | None = None
    dx: ufl.Measure | None = None
    I_reg_c: dolfinx.fem.Constant | None = None
    s_c: dolfinx.fem.Constant | None = None

    def inv_ell2(self, gg):
        """1/ell^2 of the closure at the shear rate gg (UFL)."""
        if self.inv_fixed is not None:
            return self.inv_fixed
        model = self.problem.model
        return model.closure.inv_ell2(gg, self.t0, model.grain)

    def residual(self, *, local: bool, with_s: bool = False, complementarity: bool = False):
        """The residual of the mixed problem (``coupled.forms.anti_plane_residual``) at the
        regularisation ``I_reg_c``; ``with_s``: the non-local term scaled by ``s_c``;
        ``complementarity``: the flow rule as a complementarity (the rate scale given)."""
        s_c = self.s_c
        inv = (lambda gg: self.inv_ell2(gg) / s_c) if with_s else self.inv_ell2  # noqa: E731
        w, g, m = ufl.split(self.u)
        v, s, q = ufl.TestFunctions(self.W)
        return anti_plane_residual((w, g, m), (v, s, q), law=self.problem.model.law,
                                   closure_inv_ell2=inv, c=self.problem.model.c, P=self.P,
                                   t0=self.t0, f=self.f, I_reg=self.I_reg_c,
                                   rate_scale=self.g_ref if complementarity else None,
                                   boundary_terms=self.boundary_terms, local=local,
                                   scales=(1.0 / self.f_ref, 1.0 / self.g_ref, 1.0 / self.g_ref),
                                   dx=self.dx)

    def set_bcs(self, bcs) -> None:
        """The Dirichlet values of ``bcs`` into ``u``."""
        for bc in bcs:
            bc.set(self.u.x.array)
        self.u.x.scatter_forward()


def discretise(problem: AntiPlaneProblem, options: CoupledOptions) -> Discrete:
    """The problem on its mesh: spaces, data, conditions, scales and the unknown (zero).
    Raises ValueError for a pressure <= 0."""
    d = _spaces_and_data(problem, options)
    _dirichlet(d)
    closure, grain = problem.model.closure, problem.model.grain
    if isinstance(closure, ProfileLength):
        d.inv_fixed = function_of(lambda xx: closure.inv_ell2(0.0, None, grain, xx), d.V,
                                  "inv_ell2")
    _scales(d)
    mesh = problem.domain.mesh
    d.u = dolfinx.fem.Function(d.W, name="coupled")
    d.dx = ufl.dx(metadata={"quadrature_degree": 2 * options.degree + 3})
    d.I_reg_c = dolfinx.fem.Constant(mesh, PETSc.ScalarType(options.I_reg))
    d.s_c = dolfinx.fem.Constant(mesh, PETSc.ScalarType(1.0))  # continuation in the non-local term
    return d


def _spaces_and_data(problem: AntiPlaneProblem, options: CoupledOptions) -> Discrete:
    dom, model = problem.domain, problem.model
    mesh, comm = dom.mesh, dom.mesh.comm
    k = options.degree
    cell = mesh.basix_cell()
    import basix.ufl
    el_w = basix.ufl.element("Lagrange", cell, k + 1)
    el = basix.ufl.element("Lagrange", cell, k)
    W = dolfinx.fem.functionspace(mesh, basix.ufl.mixed_element([el_w, el, el]))
    V = dolfinx.fem.functionspace(mesh, ("Lagrange", k))
    subs = [collapse(W.sub(i)) for i in range(3)]
    mesh.topology.create_connectivity(dom.tdim - 1, dom.tdim)
    P = pressure_expression(problem, mesh, V)
    P_f = dolfinx.fem.Function(V, name="pressure")
    P_f.interpolate(dolfinx.fem.Expression(P, V.element.interpolation_points))
    pmin = global_min(P_f.x.array, comm)
    if not pmin > 0:
        raise ValueError(f"pressure must be > 0 on the whole section, got min {pmin:.4g} Pa")
    t0 = model.grain.inertial_time(P)
    f = body_force(problem, mesh, subs[0][0])
    corner_locked_cells(dom, [w.where for w in problem.walls])
    return Discrete(problem, options, W, V, subs, P, P_f, t0, f)


def _dirichlet(d: Discrete) -> None:
    """The wall velocities on W.sub(0), the shear rates on W.sub(1) (free at corners shared
    by two conditions), Flux and Robin as boundary terms."""
    dom, W = d.problem.domain, d.W
    fdim = dom.tdim - 1
    Vw, _ = d.subs[0]
    for wall in d.problem.walls:
        wf = function_of(wall.velocity, Vw, "wall_velocity")
        dofs = dolfinx.fem.locate_dofs_topological((W.sub(0), Vw), fdim, dom.facets(wall.where))
        d.w_bcs.append(dolfinx.fem.dirichletbc(wf, dofs, W.sub(0)))
        d.w_bcs_collapsed.append(dolfinx.fem.dirichletbc(wf, dofs[1]))
    measure = ufl.Measure("ds", domain=dom.mesh, subdomain_data=dom.facet_tags)
    rate_dofs = []
    Vg, _ = d.subs[1]
    for bc in d.problem.bcs:
        if isinstance(bc, ShearRate):
            dofs = dolfinx.fem.locate_dofs_topological((W.sub(1), Vg), fdim, dom.facets(bc.where))
            rate_dofs.append((bc, dofs))
        else:
            d.boundary_terms.append((measure(dom.tag(bc.where)), bc))
    for bc, dofs in free_corners(rate_dofs, Vg):
        gf = function_of(bc.value, Vg, "wall_shear_rate")
        d.g_bcs.append(dolfinx.fem.dirichletbc(gf, dofs, W.sub(1)))


def _scales(d: Discrete) -> None:
    """Stress from the body force (or the yield stress at moving walls), rates from the
    local law at twice the yield stress ratio."""
    mesh, law = d.problem.domain.mesh, d.problem.model.law
    h_section = np.sqrt(integral(1.0 * ufl.dx(domain=mesh), d.P_f))
    f_abs = integral(abs(d.f) * ufl.dx(domain=mesh), d.P_f) / h_section**2
    P_ref = integral(d.P * ufl.dx(domain=mesh), d.P_f) / h_section**2
    t0_ref = d.problem.model.grain.inertial_time(P_ref)
    d.g_ref = max(float(regularised_inertial_number(law, 2 * law.yield_ratio, 0.0,
                                                    mod=np)) / t0_ref, 1e-300)
    d.f_ref = f_abs if f_abs > 0 else P_ref * law.yield_ratio / h_section
