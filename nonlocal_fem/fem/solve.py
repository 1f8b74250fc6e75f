"""The SNES driver for the decoupled non-local problem (stress known beforehand).

A :class:`Problem` bundles the domain, the model, the stress field and the boundary
conditions; :func:`solve` returns a :class:`Solution` or raises
:class:`ConvergenceError` with the residual history. It never returns the jammed
root (gdot = 0) or a field with negative shear rates silently.

Strategy: Newton (``newtonls`` with a backtracking line search) started from the local
solution ``gdot_b`` lifted by the wall data. If that fails for the non-linear closure,
continuation in s in [0, 1] on ``1/ell^2 = (1 - s)/ell_0^2 + s/ell(gdot)^2``, from the
linear problem at s = 0 (ell_0 the closure evaluated on the initial guess).

Convergence (:func:`load_norm`, :func:`~nonlocal_fem.fem.newton.convergence_test`): ``|F| <= rtol |L|``, with
``|F|`` the Euclidean norm of the assembled residual (Dirichlet rows excluded) and
``L`` the load, the assembled source ``(1/(c ell^2)) gdot_b v`` of the local solution
(of the initial guess where gdot_b = 0 everywhere) plus the boundary data. Both vectors scale alike with the mesh (each row is an
integral over the row's support), so rtol means the same on any mesh; a tolerance
relative to the first residual does not: that residual is dominated by the mismatch
between the wall values and the guess next to them, ``~ gdot_w/h``, which grows as the
mesh is refined. The test also accepts a residual at its round-off floor
``eps |diag(J)| |gdot|`` (J the Jacobian), below which no iteration can go.

Resolution (:func:`resolution`): a ``ResolutionWarning`` when the DOF spacing exceeds
ell/2 in a cell where the non-local correction matters (``|gdot - gdot_b| >= 1 %`` of
the rate scale); see :data:`MIN_DOFS_PER_ELL`.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from nonlocal_fem._dolfinx import MPI, PETSc, dolfinx, ufl
from nonlocal_fem.checks import clip_to_range
from nonlocal_fem.fem.forms import Flux, Robin, ShearRate, nonlocal_residual
from nonlocal_fem.errors import ConvergenceError, Interrupted
from nonlocal_fem.fem.newton import NewtonRunner, Progress, Residual, check_newton_options, \
    check_not_jammed, check_shear_rate, continuation, newton_failure, residual_norm, \
    sequence_level
from nonlocal_fem.model.flows import StressField
from nonlocal_fem.fem.mesh import Domain
from nonlocal_fem.fem.transfer import interpolate
from nonlocal_fem.parallel import any_rank, collective, global_extrema, global_min
from nonlocal_fem.model.rheology import NonlocalModel, ProfileLength, local_shear_rate

__all__ = ["Problem", "SolverOptions", "Solution", "ResolutionWarning",
           "solve", "solve_sequence", "MIN_DOFS_PER_ELL"]

# Fewer DOF intervals than this per smallest cluster size ell (where the non-local term
# matters) triggers a ResolutionWarning. Measured L2 errors of the P1 shear rate against a
# 20000-cell solve (1D, cluster closure, A = 0.55, d = 1 mm; constant ell = 4 mm) at
# h = ell_min/2: 4.6 % (Poiseuille, wall rate 40 1/s), 16 % (creep below yield from one
# wall), 3.6 % (plane shear, constant ell); they fall as h^2 (1.3 %, 4.9 %, 1.0 % at
# ell_min/4), and exceed 10 % at h = ell_min. ell/2 is 2.4 decay lengths sqrt(c) ell of
# a wall layer (c = 1/24).
MIN_DOFS_PER_ELL = 2.0
# Cells count for the resolution check where |gdot - gdot_b| exceeds this fraction of the
# rate scale: elsewhere the non-local correction, and so its discretisation error, is
# below 1 % of the scale.
NONLOCAL_FRACTION = 1e-2
# The first linear tolerance of Eisenstat-Walker's inexact Newton in an attempt from a
# given solution (``initial``): that start is inside Newton's quadratic range, where the
# default (0.3) would waste the first steps on a linear rate.
EW_RTOL0_FROM_INITIAL = 1e-2


def quadrature_degree(degree: int) -> int:
    """The quadrature degree of the non-linear forms for Lagrange degree ``degree``:
    ``2 degree``, exact for the mass-type term ``(g - gdot_b) v / (c ell^2)`` at a
    constant ell and for the stiffness term (degree ``2 degree - 2``); the product with
    the closure's ``1/ell^2`` (linear in gdot and t0) is integrated at that degree."""
    return 2 * degree


class ResolutionWarning(UserWarning):
    """The mesh does not resolve the cluster size ell where the non-local term acts."""


@dataclass(frozen=True)
class SolverOptions:
    """Numerical options (one source of defaults for API, CLI and case files).

    Attributes:
        degree: Lagrange degree of the shear-rate space (1 or 2).
        rtol: Newton tolerance on the residual norm, relative to the load of the problem
            (:func:`load_norm`), the same on every mesh.
        max_it: Newton iterations per attempt.
        linear_solver: "auto" (LU below ``lu_max_dofs``, else CG + GAMG), "lu", "cg-gamg"
            or "gmres-gamg".
        lu_max_dofs: DOF count up to which "auto" picks LU (MUMPS).
        continuation_steps: Steps of the closure continuation tried after a failure
            (0 disables it).
        negative_tol: Largest allowed negative shear rate, relative to the scale.
        petsc_options: Extra PETSc options for the SNES/KSP/PC (override the defaults).
    """

    degree: int = 1
    rtol: float = 1e-10
    max_it: int = 50
    linear_solver: str = "auto"
    lu_max_dofs: int = 200_000
    continuation_steps: int = 8
    negative_tol: float = 1e-8
    petsc_options: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.degree not in (1, 2, 3):
            raise ValueError(f"degree must be 1, 2 or 3, got {self.degree!r}")
        if self.linear_solver not in ("auto", "lu", "cg-gamg", "gmres-gamg"):
            raise ValueError(f"linear_solver must be auto, lu, cg-gamg or gmres-gamg, got "
                             f"{self.linear_solver!r}")
        check_newton_options(self)
        if not (np.isfinite(self.negative_tol) and 0 <= self.negative_tol < 1):
            raise ValueError(f"negative_tol must be a finite number in [0, 1), got "
                             f"{self.negative_tol!r}")


@dataclass(frozen=True)
class Problem:
    """A decoupled non-local problem.

    Attributes:
        domain: Mesh with named boundaries.
        model: Grain, local law, closure, window factor.
        flow: Stress field (``nonlocal_fem.model.flows``): gives mu and P.
        bcs: Boundary conditions (ShearRate, Flux, Robin); untouched boundaries have
            zero flux.
        wall_velocity: Velocity [m/s] at the lowest coordinate (1D velocity profile).
    """

    domain: Domain
    model: NonlocalModel
    flow: object
    bcs: tuple = ()
    wall_velocity: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "bcs", tuple(self.bcs))
        seen = {}
        for bc in self.bcs:
            if not isinstance(bc, (ShearRate, Flux, Robin)):
                raise TypeError(f"boundary conditions must be ShearRate, Flux or Robin, got "
                                f"{type(bc).__name__}")
            tag = self.domain.tag(bc.where)  # raises on an unknown boundary
            if tag in seen:
                raise ValueError(f"boundary {bc.where!r} has two conditions "
                                 f"({type(seen[tag]).__name__} and {type(bc).__name__})")
            seen[tag] = bc


@dataclass
class Solution:
    """Fields of a converged solve and its diagnostics.

    Attributes:
        problem: The problem solved.
        gdot: Shear rate [1/s] (DOLFINx Function).
        gdot_b: Local shear rate [1/s].
        inertial_number: I = gdot t0 [-].
        ell: Cluster size [m] (capped at 1e30 where infinite).
        mu, pressure: The stress field.
        info: Newton iterations, residual history, timings, attempts.
    """

    problem: Problem
    gdot: object
    gdot_b: object
    inertial_number: object
    ell: object
    mu: object
    pressure: object
    info: dict = field(default_factory=dict)

    def fields(self) -> dict:
        return {"shear_rate": self.gdot, "local_shear_rate": self.gdot_b,
                "inertial_number": self.inertial_number, "cluster_size": self.ell,
                "stress_ratio": self.mu, "pressure": self.pressure}

    def profile(self) -> dict[str, np.ndarray]:
        """1D profile on every rank: sorted coordinate ``y`` [m] and the fields at the
        DOFs, plus the velocity [m/s] integrated from the shear rate."""
        if self.problem.domain.gdim != 1:
            raise ValueError("profile() is for 1D domains; sample a 2D solution with post.sample")
        from nonlocal_fem.fem.post import gather_dofs, velocity_profile
        y, vals = gather_dofs({k: f for k, f in self.fields().items()})
        flow = self.problem.flow
        sign = lambda yy: flow.shear_sign(np.vstack([yy, 0 * yy, 0 * yy]), 1)  # noqa: E731
        vals["velocity"] = velocity_profile(y, vals["shear_rate"], sign,
                                            v0=self.problem.wall_velocity,
                                            radial=self.problem.flow.radial)
        return {"y": y, **vals}


def _petsc_options(opts: SolverOptions, ndofs: int) -> dict:
    # snes_rtol (relative to the first residual) off: convergence relative to the load
    base = {"snes_type": "newtonls", "snes_linesearch_type": "bt", "snes_rtol": 0.0,
            "snes_max_it": opts.max_it, "snes_stol": 0.0}
    kind = opts.linear_solver
    if kind == "auto":
        kind = "lu" if ndofs <= opts.lu_max_dofs else "cg-gamg"
    if kind == "lu":
        linear = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}
    else:
        # inexact Newton (Eisenstat-Walker), the GAMG prolongators kept across Newton steps
        linear = {"ksp_type": kind.split("-")[0], "pc_type": "gamg", "ksp_rtol": 1e-9,
                  "ksp_norm_type": "unpreconditioned", "snes_ksp_ew": True,
                  "pc_gamg_reuse_interpolation": True}
    return base | linear | dict(opts.petsc_options)


def _check_drive(gb_max: float, bcs) -> float:
    """Scale of the shear rate; raises when nothing can drive flow (only gdot = 0)."""
    data = [bc.value for bc in bcs if isinstance(bc, (ShearRate, Robin))]
    data += [abs(bc.value) for bc in bcs if isinstance(bc, Flux)]
    scale = max([gb_max, *data])
    if not scale > 0:
        raise ValueError(
            "nothing drives flow: the local shear rate is zero everywhere (mu below yield) and "
            "every boundary datum is zero, so the only solution is the jammed one, gdot = 0. "
            "Raise the stress or impose a positive wall shear rate.")
    return scale


@dataclass
class _Stage:
    """The state one decoupled solve shares between its stages (:func:`solve`)."""

    problem: Problem
    options: SolverOptions
    V: object                   # the shear-rate space
    v: object                   # its test function
    mu_f: object                # stress ratio, pressure, inertial time, local rate:
    P_f: object                 # Functions on V
    t0_f: object
    gb: object
    scale: float                # the rate scale of the data [1/s] (_check_drive)
    g: object = None            # the unknown shear rate
    weight: object = 1.0        # r in the 1D axisymmetric operator, else 1
    dx: object = ufl.dx         # the cell measure, with its quadrature degree
    inv_fixed: object = None    # 1/ell^2 of a ProfileLength closure (a Function)
    dirichlet: list = field(default_factory=list)
    boundary_terms: list = field(default_factory=list)   # [(boundary measure, Flux/Robin)]
    petsc_opts: dict = field(default_factory=dict)
    load: float = 0.0
    atol: float = 0.0
    newton: NewtonRunner | None = None   # Newton attempts (with the round-off floor)
    linear: NewtonRunner | None = None   # one linear solve (the closure frozen)

    @property
    def attempts(self) -> list:
        return self.newton.attempts

    def inv_ell2(self, gg):
        """1/ell^2 of the closure at the shear rate gg (a UFL expression or Function)."""
        if self.inv_fixed is not None:
            return self.inv_fixed
        return self.problem.model.closure.inv_ell2(gg, self.t0_f, self.problem.model.grain)


def solve(problem: Problem, options: SolverOptions = SolverOptions(), *,
          progress: Callable[[str], None] | None = None,
          initial: Solution | None = None) -> Solution:
    """Solve the non-local relation for the shear rate.

    Args:
        progress: Called on rank 0 with one line per Newton iteration (attempt,
            iteration, residual norm, elapsed seconds); None: silent.
        initial: A Solution of the same domain (this mesh or another one covering it,
            e.g. a coarser mesh) whose shear rate, interpolated onto this space with the
            wall data imposed, is Newton's start (attempt ``nl_initial``). Should Newton
            fail from there, the solve goes on as without it (from the local solution,
            then the continuation). The tolerance does not depend on it.

    Raises:
        ValueError: bad or non-driving data, or an ``initial`` that is not a finite
            Solution on a mesh covering this one (before any solve).
        ConvergenceError: Newton and the continuation failed, or the result is unphysical.
        Interrupted: Ctrl-C; its ``state`` is the Solution of the last converged attempt
            (a stage of the closure continuation: ``info["stage"]``), or None.
    """
    return _solve(problem, options, progress, initial)


def _solve(problem: Problem, options: SolverOptions, progress, initial,
           check_resolution: bool = True) -> Solution:
    """:func:`solve`; ``check_resolution`` False: no resolution check (``dofs_per_ell``
    None), for the coarse meshes of a sequence."""
    t_start = time.perf_counter()
    st = _local_fields(problem, options)
    _boundary_conditions(st)
    _initial_guess(st)
    _load(st)
    start = None if initial is None else _transfer(initial, st.V)
    _runners(st, Progress(progress, st.V.mesh.comm))
    try:
        ok = start is not None and _newton_from(st, start)
        if not ok:
            if start is not None:   # back to the local start after the failed attempt
                _initial_guess(st)
            ok = _newton(st, st.inv_ell2(st.g), "nl_direct")
        if not ok and problem.model.closure.nonlinear and options.continuation_steps > 0:
            ok = _closure_continuation(st)
    except KeyboardInterrupt as exc:
        raise Interrupted(st.newton.current, _last_converged(st, t_start)) from exc
    if not ok:
        raise newton_failure(st.attempts)
    return _solution(st, t_start, check_resolution)


def solve_sequence(problems, options: SolverOptions = SolverOptions(), *,
                   progress: Callable[[str], None] | None = None) -> Solution:
    """Solve one problem on a sequence of meshes of its domain, coarse to fine (nested
    iteration): the first mesh as :func:`solve` does, every later one from the solution
    of the one before (``initial``), so that the last, fine mesh starts inside Newton's
    quadratic range.

    Args:
        problems: Problems that differ only in their mesh, coarse to fine (a rectangle
            or interval with fewer cells, a gmsh ``.geo`` meshed with a larger
            ``size_factor``); only the last one's solution is returned.
        options: For every mesh.
        progress: Called on rank 0 with the lines of each mesh's :func:`solve`
            (prefixed ``"mesh i/n: "``); None: silent.

    The coarse meshes are not checked for resolution (:func:`resolution`): they only
    give the start.

    Returns:
        The last mesh's Solution; ``info["sequence"]`` lists every mesh's DOFs, Newton
        iterations and seconds, ``info["solve_seconds"]`` covers them all (the
        meshes' construction excluded).

    Raises:
        Interrupted: Ctrl-C; its ``state`` is the last converged state of the mesh it
            stopped on, else the Solution of the mesh before (None on the first).
    """
    problems = list(problems)
    if not problems:
        raise ValueError("solve_sequence needs at least one problem, got none")
    t_start, sol, levels = time.perf_counter(), None, []
    for i, p in enumerate(problems):
        level = f"mesh {i + 1}/{len(problems)}"
        say = None if progress is None else (lambda line, lv=level: progress(f"{lv}: {line}"))
        with sequence_level(level, sol):
            sol = _solve(p, options, say, sol, check_resolution=i == len(problems) - 1)
        levels.append({key: sol.info[key] for key in ("ndofs", "newton_iterations")}
                      | {"seconds": sol.info["solve_seconds"]})
    sol.info["sequence"] = levels
    sol.info["solve_seconds"] = time.perf_counter() - t_start
    return sol


def _transfer(initial: Solution, V) -> np.ndarray:
    """The shear rate of ``initial`` on the space V (this process's DOF values, ghosts
    included): copied on the same space, else interpolated (another mesh of the domain,
    or another degree), negative round-off clipped to 0. Raises TypeError for an
    initial that is not a Solution, ValueError for one that is not finite or whose mesh
    does not cover V's (by more than round-off: points outside it get no value)."""
    if not isinstance(initial, Solution):
        raise TypeError(f"initial must be a Solution of nonlocal_fem.fem.solve, got "
                        f"{type(initial).__name__}")
    src, comm = initial.gdot, V.mesh.comm
    if not comm.allreduce(bool(np.all(np.isfinite(src.x.array))), op=MPI.LAND):
        raise ValueError("the initial solution is not finite (NaN or infinite shear rates): "
                         "give a converged solution")
    if src.function_space == V:
        values = src.x.array.copy()
    else:
        if src.function_space.mesh.topology.dim != V.mesh.topology.dim:
            raise ValueError(f"initial solution is on a {src.function_space.mesh.topology.dim}D "
                             f"mesh, this problem's is {V.mesh.topology.dim}D: give a solution "
                             "of the same domain")
        values = interpolate(src, V)
    return np.maximum(values, 0.0)


def _newton_from(st: _Stage, start: np.ndarray) -> bool:
    """Newton from the shear rate ``start`` (the wall data imposed on it); an inexact
    Newton (Eisenstat-Walker) starts with the linear tolerance
    :data:`EW_RTOL0_FROM_INITIAL` unless the options set one."""
    st.g.x.array[:] = start
    for bc in st.dirichlet:
        bc.set(st.g.x.array)
    st.g.x.scatter_forward()
    opts = st.newton.opts
    if opts.get("snes_ksp_ew") and "snes_ksp_ew_rtol0" not in opts:
        st.newton.opts = opts | {"snes_ksp_ew_rtol0": EW_RTOL0_FROM_INITIAL}
    try:
        return _newton(st, st.inv_ell2(st.g), "nl_initial")
    finally:
        st.newton.opts = opts


def _runners(st: _Stage, progress: Progress) -> None:
    """The Newton runner (convergence at ``rtol |L|`` or the round-off floor) and the one
    of a linear solve (``ksponly``), sharing one list of attempts."""
    opts = st.petsc_opts
    st.newton = NewtonRunner(st.g, st.dirichlet, opts, st.options.rtol, floor=True,
                             progress=progress)
    linear = {k: v for k, v in opts.items() if "linesearch" not in k} | {"snes_type": "ksponly"}
    st.linear = NewtonRunner(st.g, st.dirichlet, linear, st.options.rtol, st.newton.attempts,
                             floor=True, progress=progress)


def _last_converged(st: _Stage, t_start: float) -> Solution | None:
    """The Solution of the last converged attempt, after an interrupt (None if none, or if
    that field is rejected): ``info["stage"]`` names the attempt, ``info["s"]`` the
    closure continuation's parameter there (1: the problem itself)."""
    if st.newton.converged is None:
        return None
    kind, array, values = st.newton.converged
    st.g.x.array[:] = array
    try:
        sol = _solution(st, t_start)
    except ConvergenceError:
        return None
    sol.info |= {"stage": kind, "s": values.get("s", 1.0), "interrupted": True}
    return sol


def _local_fields(problem: Problem, options: SolverOptions) -> _Stage:
    """The space, the stress, t0 and the local shear rate gdot_b; raises ValueError on a
    pressure <= 0 and on data that drive no flow."""
    domain, model = problem.domain, problem.model
    mesh, comm = domain.mesh, domain.mesh.comm
    V = dolfinx.fem.functionspace(mesh, ("Lagrange", options.degree))
    mu_f, P_f = _stress_functions(problem.flow, V, domain.gdim)
    P_vals = P_f.x.array
    if any_rank(bool(np.any(~(P_vals > 0))), comm):
        raise ValueError("pressure must be > 0 on the whole domain, got min "
                         f"{global_min(P_vals, comm):.4g} Pa")
    t0_f = dolfinx.fem.Function(V, name="inertial_time")
    t0_f.x.array[:] = model.grain.inertial_time(P_vals)
    gb = dolfinx.fem.Function(V, name="local_shear_rate")
    gb.x.array[:] = collective(local_shear_rate, model.law, model.grain, mu_f.x.array, P_vals,
                               comm=comm)
    gb_max = comm.allreduce(float(np.max(gb.x.array, initial=0.0)), op=MPI.MAX)
    scale = _check_drive(gb_max, problem.bcs)
    st = _Stage(problem, options, V, ufl.TestFunction(V), mu_f, P_f, t0_f, gb, scale)
    st.dx = ufl.dx(domain=mesh, metadata={"quadrature_degree": quadrature_degree(options.degree)})
    x = ufl.SpatialCoordinate(mesh)
    # the axisymmetric operator in 1D (coordinate r); a 2D mesh of the annulus needs none
    if problem.flow.radial and domain.gdim == 1:
        st.weight = x[0]
    closure = model.closure
    if isinstance(closure, ProfileLength):
        st.inv_fixed = dolfinx.fem.Function(V, name="inv_ell2")
        st.inv_fixed.interpolate(lambda xx: closure.inv_ell2(0.0, None, model.grain, xx))
    st.petsc_opts = _petsc_options(options, V.dofmap.index_map.size_global)
    return st


def _boundary_conditions(st: _Stage) -> None:
    """ShearRate as Dirichlet conditions, Flux and Robin as boundary terms."""
    domain, V = st.problem.domain, st.V
    fdim = domain.tdim - 1
    domain.mesh.topology.create_connectivity(fdim, domain.tdim)
    measure = ufl.Measure("ds", domain=domain.mesh, subdomain_data=domain.facet_tags)
    for bc in st.problem.bcs:
        if isinstance(bc, ShearRate):
            dofs = dolfinx.fem.locate_dofs_topological(V, fdim, domain.facets(bc.where))
            st.dirichlet.append(dolfinx.fem.dirichletbc(PETSc.ScalarType(bc.value), dofs, V))
        else:
            st.boundary_terms.append((measure(domain.tag(bc.where)), bc))


def _initial_guess(st: _Stage) -> None:
    """The local solution lifted by the wall data, floored to stay on the flowing branch
    where the local law predicts no flow."""
    if st.g is None:
        st.g = dolfinx.fem.Function(st.V, name="shear_rate")
    st.g.x.array[:] = np.maximum(st.gb.x.array, 1e-2 * st.scale)
    for bc in st.dirichlet:
        bc.set(st.g.x.array)
    st.g.x.scatter_forward()


def _load(st: _Stage) -> None:
    """The load convergence is judged against, also in the continuation that may follow:
    that of the local solution gdot_b, or, where the local law predicts no flow at all
    (creep driven by the walls), that of the initial guess (the wall data lifted)."""
    c = st.problem.model.c
    load = load_norm(st.gb, st.v, st.inv_ell2(st.gb), c, st.weight, st.boundary_terms,
                     st.dirichlet, st.dx)
    if not load > 0:
        load = load_norm(st.g, st.v, st.inv_ell2(st.g), c, st.weight, st.boundary_terms,
                         st.dirichlet, st.dx)
    if not (np.isfinite(load) and load > 0):
        raise ValueError(f"the load of the problem (the norm of its reaction term and boundary "
                         f"data) must be a finite number > 0, got {load!r}")
    st.load, st.atol = load, max(st.options.rtol * load, 1e-300)


def _newton(st: _Stage, inv_ell2, kind: str, linear: bool = False) -> bool:
    """One Newton attempt on eq. 4 with the closure ``inv_ell2``; ``linear``: one linear
    solve (the closure frozen)."""
    F = nonlocal_residual(st.g, st.v, inv_ell2, st.gb, st.problem.model.c, st.weight,
                          st.boundary_terms, st.dx)
    return (st.linear if linear else st.newton)(Residual(F, reference=st.load), kind)


def _closure_continuation(st: _Stage) -> bool:
    """Continuation in s in [0, 1] on ``1/ell^2 = (1 - s)/ell_0^2 + s/ell(gdot)^2`` from
    the linear problem at s = 0 (ell_0 the closure at the initial guess)."""
    _initial_guess(st)
    V = st.V
    frozen = dolfinx.fem.Function(V)
    frozen.interpolate(dolfinx.fem.Expression(st.inv_ell2(st.g), V.element.interpolation_points))
    s = dolfinx.fem.Constant(V.mesh, PETSc.ScalarType(0.0))
    st.newton.watch = st.linear.watch = {"s": s}
    form_inv = (1 - s) * frozen + s * st.inv_ell2(st.g)
    if not _newton(st, form_inv, "nl_cont0", linear=True):  # s = 0: the linear problem
        return False
    st.newton.converged = st.linear.converged
    return continuation(lambda k: _newton(st, form_inv, f"nl_cont{k}"), st.g, s, 0.0, 1.0,
                        st.options.continuation_steps, geometric=False, min_fraction=1 / 64)


def _solution(st: _Stage, t_start: float, check_resolution: bool = True) -> Solution:
    """The converged field checked (no negative or jammed root), its derived fields, the
    resolution check (unless ``check_resolution`` is False) and the diagnostics."""
    g, V, comm = st.g, st.V, st.V.mesh.comm
    model = st.problem.model
    (gmin, gmax), = global_extrema(g.x.array, comm=comm)
    g.x.array[:] = check_shear_rate(g.x.array, scale=st.scale, tol=st.options.negative_tol,
                                    attempts=st.attempts, comm=comm)
    check_not_jammed(gmax, st.scale, st.attempts)
    I_f = dolfinx.fem.Function(V, name="inertial_number")
    I_f.x.array[:] = g.x.array * st.t0_f.x.array
    ell_f = dolfinx.fem.Function(V, name="cluster_size")
    if st.inv_fixed is not None:
        inv = st.inv_fixed.x.array
    else:
        inv = np.asarray(model.closure.inv_ell2(g.x.array, st.t0_f.x.array, model.grain),
                         dtype=float)
    with np.errstate(divide="ignore"):
        ell_f.x.array[:] = np.minimum(1.0 / np.sqrt(inv), 1e30)
    dofs_per_ell = resolution(V, g, st.gb, ell_f, st.scale) if check_resolution else None
    if dofs_per_ell is not None and dofs_per_ell < MIN_DOFS_PER_ELL:
        warnings.warn(
            f"the mesh does not resolve the cluster size: {dofs_per_ell:.3g} DOF intervals per "
            f"smallest ell where the non-local term acts (need >= {MIN_DOFS_PER_ELL:g}: h <= "
            f"ell/{MIN_DOFS_PER_ELL:g}, with ell_min = {float(global_min(ell_f.x.array, comm)):.3g} m"
            f"); the shear rate may be wrong by 5-20 % or more. Refine the mesh near the walls.",
            ResolutionWarning, stacklevel=4)
    opts = st.petsc_opts
    info = {"converged": True, "newton_iterations": sum(a["iterations"] for a in st.attempts),
            "load_norm": st.load, "atol": st.atol, "dofs_per_ell": dofs_per_ell,
            "attempts": st.attempts, "ndofs": int(V.dofmap.index_map.size_global),
            "ranks": comm.size,
            "linear_solver": opts.get("pc_factor_mat_solver_type", opts["ksp_type"]),
            "solve_seconds": time.perf_counter() - t_start, "shear_rate_scale": st.scale,
            "shear_rate_min": gmin, "shear_rate_max": gmax}  # min: before clipping
    return Solution(st.problem, g, st.gb, I_f, ell_f, st.mu_f, st.P_f, info)


def load_norm(g, v, inv_ell2, c, weight=1.0, boundary_terms=(), dirichlet=(),
              dx=ufl.dx) -> float:
    """An absolute scale of the non-local residual: the norm of the assembled load
    ``Int (inv_ell2/c) g v w dx + Int |q| v w ds`` (the reaction term of eq. 4 at the
    field g, e.g. the local solution, whose source ``gdot_b/(c ell^2)`` drives the flow;
    and the boundary data q: Flux values, Robin ``alpha value``), Dirichlet rows
    excluded: a vector of the residual's kind (rows integrated over their supports), so
    that ``|F| <= rtol |L|`` means the same on every mesh."""
    L = (inv_ell2 / c) * g * v * weight * dx
    for ds, bc in boundary_terms:
        q = abs(bc.value) if isinstance(bc, Flux) else abs(bc.alpha * bc.value)
        L = L + q * v * weight * ds
    return residual_norm(L, g, dirichlet)


def resolution(V, g, gb, ell, scale: float) -> float:
    """DOF intervals per cluster size in the worst-resolved cell: the smallest
    ``ell / (h / degree)`` over the cells where ``|gdot - gdot_b| >= NONLOCAL_FRACTION
    scale`` at some DOF, with ell the smallest at the cell's DOFs and h the cell's extent
    along grad(gdot) at its midpoint (the cell length in 1D; the diameter where the
    gradient vanishes): a channel's cells long along the flow resolve a profile across
    it as well as their width does. inf when there is no such cell. The same on all
    ranks."""
    mesh = V.mesh
    tdim, gdim = mesh.topology.dim, mesh.geometry.dim
    n_cells = mesh.topology.index_map(tdim).size_local
    cells = np.arange(n_cells, dtype=np.int32)
    dofs = V.dofmap.list[:n_cells]
    h = dolfinx.cpp.mesh.h(mesh._cpp_object, tdim, cells)
    if tdim > 1:  # on every rank: the Expression's JIT compilation is collective
        import basix
        mid = basix.geometry(mesh.basix_cell()).mean(axis=0, keepdims=True)
        grad = dolfinx.fem.Expression(ufl.grad(g), mid).eval(mesh, cells)
        grad = np.asarray(grad).reshape(n_cells, -1, gdim)[:, 0, :]
        norm = np.linalg.norm(grad, axis=1)
        n = grad / np.where(norm > 0, norm, 1.0)[:, None]
        x = mesh.geometry.x[mesh.geometry.dofmaps[0][:n_cells]][:, :, :gdim]
        proj = np.einsum("cvk,ck->cv", x, n)
        h = np.where(norm > 0, proj.max(axis=1) - proj.min(axis=1), h)
    h = h / V.element.basix_element.degree
    active = (np.abs(g.x.array - gb.x.array)[dofs] >= NONLOCAL_FRACTION * scale).any(axis=1)
    ratio = ell.x.array[dofs].min(axis=1) / h
    return global_min(ratio[active], mesh.comm)


def _stress_functions(flow, V, gdim):
    """mu and P as Functions on V. Each comes from the flow's NumPy ``stress`` at the DOF
    coordinates, except that a ``StressField`` may give either as a DOLFINx Function
    (interpolated onto V, also from another space)."""
    out = [dolfinx.fem.Function(V, name=n) for n in ("stress_ratio", "pressure")]
    given = [getattr(flow, k, None) if isinstance(flow, StressField) else None for k in ("mu", "P")]
    if not all(isinstance(f, dolfinx.fem.Function) for f in given):
        x = V.tabulate_dof_coordinates().T
        if isinstance(flow, StressField):  # evaluate only the non-Function entries
            flow = StressField(*[1.0 if isinstance(f, dolfinx.fem.Function) else f for f in given])
            values = flow.evaluate(x)  # checked below, on all ranks at once
        else:
            values = collective(flow.stress, x, gdim, comm=V.mesh.comm)
        for f, vals in zip(out, values):
            f.x.array[:] = vals
    for f, g in zip(out, given):
        if isinstance(g, dolfinx.fem.Function):
            f.interpolate(g)
    # interpolation (e.g. of |y - H/2| from P2 onto P1) leaves round-off below 0
    out[0].x.array[:] = clip_to_range(out[0].x.array, "the stress ratio", lower=0.0,
                                      comm=V.mesh.comm)
    return out
