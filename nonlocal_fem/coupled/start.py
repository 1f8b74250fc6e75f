"""The starts of a coupled solve: the Newtonian flow with Picard iterations of the local
law (:func:`newtonian_start`), the local mu(I) problem solved as one field
(:func:`local_flow`), and the field of a given solution on this mesh (:func:`transfer`).
"""

from __future__ import annotations

import numpy as np

from nonlocal_fem._dolfinx import MPI, dolfinx, ufl
from nonlocal_fem.coupled.forms import gradient_floor, local_flow_energy, velocity_shear_rate, \
    regularised_stress_ratio, yield_slope
from nonlocal_fem.coupled.post import AntiPlaneSolution, vertex_average
from nonlocal_fem.coupled.problem import Discrete, collapse, petsc_options
from nonlocal_fem.fem.newton import NewtonRunner, Residual, continuation, forget_options

__all__ = ["START_REG", "STALL_IT", "continue_in", "newtonian_start", "local_flow", "transfer"]

START_REG = 1e-1  # I_reg of the local start (a soft law: Newton converges in a few steps)
STALL_IT = 3  # an attempt stops when 3 iterations have not halved its best residual


def continue_in(newton: NewtonRunner, residual: Residual, const, a: float, b: float, kind: str,
                steps: int, stall: int = STALL_IT, grow_it: int | None = None) -> bool:
    """Newton along a geometric continuation of the Constant ``const`` from a (solved) to
    b (:func:`~nonlocal_fem.fem.newton.continuation`: ``steps`` steps at first, down to
    1/32 of the first step); a step that took more than ``grow_it`` iterations is not
    enlarged. The attempts are named ``kind`` + step number."""
    def may_grow() -> bool:
        return grow_it is None or newton.attempts[-1]["iterations"] <= grow_it

    return continuation(lambda k: newton(residual, f"{kind}{k}", stall=stall), newton.u, const,
                        a, b, steps, geometric=True, min_fraction=1 / 32, may_grow=may_grow)


def local_flow(d: Discrete, newton: NewtonRunner, I_start: float) -> None:
    """The local problem as one field (``coupled.forms.local_flow_energy``): Newton from
    the w in ``d.u`` at ``I_start``, continued down in I_reg to the target; then
    ``g = |grad w|_d`` and ``mu = mu_r(t0 g)`` in ``d.u``. The attempts join
    ``newton``'s. Raises ConvergenceError."""
    (Vw, map_w), (Vg, map_g), (Vm, map_m) = d.subs
    u, options, law = d.u, d.options, d.problem.model.law
    wl = dolfinx.fem.Function(Vw, name="velocity")
    wl.x.array[:] = u.x.array[map_w]
    for bc in d.w_bcs_collapsed:
        bc.set(wl.x.array)
    wl.x.scatter_forward()
    E = (1.0 / d.f_ref) * local_flow_energy(wl, law=law, P=d.P, t0=d.t0, f=d.f,
                                            I_reg=d.I_reg_c, dx=d.dx)
    # the tolerance relative to the larger of the residual at the start and at rest: a
    # start that is already close, as Picard's, must not make it unreachable
    residual = Residual(ufl.derivative(E, wl, ufl.TestFunction(Vw)))
    newton_w = NewtonRunner(wl, d.w_bcs_collapsed, petsc_options(options, spd=True),
                            options.rtol, attempts=newton.attempts,  # one history
                            progress=newton.progress, watch=newton.watch)
    d.I_reg_c.value = I_start
    ok = newton_w(residual, "local")
    if ok and options.I_reg < I_start:
        # a longer stall window: on this convex problem Newton's damped phase is slow but
        # ends in quadratic convergence; a step that took long is not enlarged
        ok = continue_in(newton_w, residual, d.I_reg_c, I_start, options.I_reg, "local_reg",
                         options.continuation_steps, stall=3 * STALL_IT, grow_it=10)
    if not ok:
        newton_w.fail("local mu(I) problem")
    d.I_reg_c.value = options.I_reg
    gn = velocity_shear_rate(wl, law, d.t0, options.I_reg)
    mu = regularised_stress_ratio(law, gn * d.t0, options.I_reg)
    for V_, map_, expr in ((Vg, map_g, gn), (Vm, map_m, mu)):
        u.x.array[map_] = vertex_average(expr, V_)
    u.x.array[map_w] = wl.x.array
    u.x.scatter_forward()


def transfer(initial: AntiPlaneSolution, u, subs) -> None:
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
            V_from, map_from = collapse(src.function_space.sub(i))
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


def newtonian_start(d: Discrete, I_reg: float, iterations: int = 8) -> None:
    """Stages 1-2 start: a Newtonian flow with viscosity ``P b_y t0`` (the law's slope at
    yield), then Picard (Kacanov) iterations of the local law with the secant viscosity
    ``P mu(I)/gdot``, ``mu(I) = mu_y I/sqrt(I^2 + I_reg^2) + (mu(I) - mu_y)`` (a positive,
    monotone regularised law, used for the start only). Sets (w, |grad w|, mu) in d.u."""
    u, subs, bcs, P, t0, f = d.u, d.subs, d.w_bcs_collapsed, d.P, d.t0, d.f
    model, g_ref, dx = d.problem.model, d.g_ref, d.dx
    Vw, map_w = subs[0]
    law = model.law
    wt, vt = ufl.TrialFunction(Vw), ufl.TestFunction(Vw)
    wk = dolfinx.fem.Function(Vw)
    d = gradient_floor(law, I_reg) / t0

    def mu_of(I):
        return law.yield_ratio * I / ufl.sqrt(I * I + I_reg**2) + law.excess(I)

    eta = P * t0 * yield_slope(law)
    opts = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}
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

