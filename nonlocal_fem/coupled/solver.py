"""Anti-plane flows where the stress is not known: momentum balance coupled to eq. 4.

The velocity w(x, y) [m/s] points out of the plane of a 2D cross-section (a duct or a
chute of any section), driven by a body force f [N/m^3] along z and/or by walls moving
along z. The stress is statically indeterminate, so the momentum balance is solved
together with the non-local relation; the residuals and the regularisation are in
:mod:`nonlocal_fem.coupled.forms`.

:func:`solve` returns an :class:`AntiPlaneSolution` or raises
:class:`~nonlocal_fem.errors.ConvergenceError` with the residual history. Strategy:

1. a Newtonian flow with the static stress it implies (a linear solve);
2. the local mu(I) (viscoplastic) problem from there, by Newton, with the soft
   regularisation ``I_reg = 0.1`` (or the target, if larger). A local solve
   (``local=True``) eliminates mu (``coupled.forms.local_flow_energy``: one convex
   problem in w, critical-point line search) and continues down to the target
   ``I_reg``, a step that took more than 10 iterations not being enlarged;
3. the non-local problem from the mixed local solution at ``I_reg = 0.1`` (the
   "local-rheology start"), by Newton at the target ``I_reg``; when that stalls, from the local
   start again by Newton at ``I_reg = 0.1`` on the full problem, or if that fails by
   continuation in ``s = (A_s/A)^2`` (the non-local term scaled by s, i.e. the cluster
   size by sqrt(s)) from s = 1/4 (1/16, 1/64 if Newton fails there) at ``I_reg = 0.1``;
   then by continuation down in ``I_reg`` to the target. Each
   continuation is adaptive (the step doubles on success, halves on failure, the last
   step too), and a step whose Newton stalls (3 iterations without halving the residual)
   is given up at once. One more Newton step follows from the converged field.

A Newton attempt of stage 3 (the complementarity form; its equality fallback excepted)
that fails is repeated once from its start with every step limited in its stress-ratio
update (``CoupledOptions.stress_ratio_step``, default 0.05, a fifth of the yield ratio; 0
turns it off): before the backtracking line search on |F|^2, the search direction is
scaled so that mu moves by at most that much at any DOF (:mod:`.step`), a damped Newton in
mu. Where the corner plugs of a section form, in the first decade of the continuation in
``I_reg``, the full step overshoots mu across the regularised law's yield surface and the
line search fails; the limited step converges there, so the continuation need not reject
and halve its step. Attempts that converge unlimited (sections without corner plugs) keep
their full steps.

With ``initial`` (a solution on this or another mesh of the section) stages 1-2 are
skipped: Newton starts from its field, interpolated if need be (:func:`solve_sequence`).

The problem and its discretisation are in :mod:`.problem`, the starts in :mod:`.start`,
the solution and its derived quantities in :mod:`.post`.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from nonlocal_fem._dolfinx import PETSc
from nonlocal_fem.coupled.post import AntiPlaneSolution, finish
from nonlocal_fem.coupled.problem import AntiPlaneProblem, CoupledOptions, Discrete, \
    discretise, petsc_options
from nonlocal_fem.coupled.step import StressRatioStepLimit
from nonlocal_fem.coupled.start import START_REG, STALL_IT, continue_in, local_flow, \
    newtonian_start, transfer
from nonlocal_fem.errors import ConvergenceError, Interrupted
from nonlocal_fem.fem.newton import NewtonRunner, Progress, Residual, sequence_level

__all__ = ["solve", "solve_sequence"]

DIRECT_MAX_IT = 15  # Newton iterations of a direct attempt before a continuation
# first values of the continuation in the non-local term, tried in turn (the largest first:
# the least stiff first step); from the local start at its soft regularisation, s = 1 (the
# full non-local term, no continuation in s) is tried before them
S_STARTS = (1.0 / 4.0, 1.0 / 16.0, 1.0 / 64.0)


def solve(problem: AntiPlaneProblem, options: CoupledOptions = CoupledOptions(),
          initial: AntiPlaneSolution | None = None,
          progress: Callable[[str], None] | None = None) -> AntiPlaneSolution:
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
        progress: Called on rank 0 with one line per Newton iteration (stage, attempt,
            continuation parameters, iteration, residual norm, elapsed seconds); None:
            silent.

    Raises:
        ValueError: bad data (before any solve).
        ConvergenceError: Newton and the continuations failed, or the field is unphysical.
        Interrupted: Ctrl-C; its ``state`` is the solution at the last converged step of
            the non-local stage (``info["stage"]``, ``info["I_reg"]``, ``info["s"]``), or
            None.
    """
    t_start = time.perf_counter()
    d = discretise(problem, options)
    newton = NewtonRunner(d.u, d.w_bcs + d.g_bcs, petsc_options(options), options.rtol,
                          progress=Progress(progress, d.V.mesh.comm),
                          watch={"I_reg": d.I_reg_c, "s": d.s_c})
    try:
        return _solve(d, newton, initial, t_start, progress)
    except Interrupted:
        raise
    except KeyboardInterrupt as exc:
        raise Interrupted(newton.current, _last_converged(d, newton, t_start)) from exc


def _solve(d: Discrete, newton: NewtonRunner, initial, t_start: float,
           progress) -> AntiPlaneSolution:
    """The stages of :func:`solve`: the start, the non-local problem, the solution."""
    problem, options = d.problem, d.options
    _start(d, newton, initial)
    flow_rule = None
    if not problem.local:
        newton.converged = None  # from here on, a converged attempt is a non-local state
        # the flow rule as a complementarity with mu >= 0 first (coupled.forms), the
        # equality if that fails (a moving wall whose corners carry a velocity jump)
        rules = ("complementarity", "equality") if options.flow_rule == "complementarity" \
            else ("equality",)
        flow_rule = next((r for r in rules if _nonlocal_stage(d, newton, r, initial)), None)
        if flow_rule is None and initial is not None:
            return _without_initial(problem, options, newton, "Newton failed", t_start,
                                    progress)
        if flow_rule is None:
            newton.fail("non-local problem")
    try:
        sol = finish(d, newton.attempts, t_start)
    except ConvergenceError as exc:
        if initial is None or problem.local:
            raise
        return _without_initial(problem, options, newton, f"Newton found a rejected root "
                                f"({str(exc).split(':')[0]})", t_start, progress)
    sol.info["flow_rule"] = flow_rule  # the form of (K) the non-local solve converged with
    return sol


def _last_converged(d: Discrete, newton: NewtonRunner, t_start: float):
    """The solution at the last converged non-local attempt, after an interrupt: the field
    and the regularisation and s it converged at (``info["stage"]``, ``"I_reg"``,
    ``"s"``); None when there is none or it is a rejected root."""
    if newton.converged is None or d.problem.local:
        return None
    kind, array, values = newton.converged
    d.u.x.array[:] = array
    d.u.x.scatter_forward()
    d.I_reg_c.value, d.s_c.value = values["I_reg"], values["s"]
    d.options = replace(d.options, I_reg=values["I_reg"])
    try:
        sol = finish(d, newton.attempts, t_start)
    except ConvergenceError:
        return None
    sol.info |= {"stage": kind, "s": values["s"], "interrupted": True}
    return sol


def _start(d: Discrete, newton: NewtonRunner, initial: AntiPlaneSolution | None) -> None:
    """The field Newton starts from, in ``d.u``: the initial solution's, or (stages 1-2)
    the Newtonian + Picard start at I_reg = 0.1 (or the target, if larger) followed by the
    local problem: for a local solve, with mu eliminated (one convex field, continued down
    to the target; (g, mu) then derived from w); else by Newton on the mixed problem at
    that regularisation (the "local-rheology start" of the non-local stage)."""
    options = d.options
    I_start = options.I_reg if initial is not None else max(options.I_reg, START_REG)
    if initial is not None:
        transfer(initial, d.u, d.subs)
    else:
        newtonian_start(d, I_start)
    if d.problem.local:
        local_flow(d, newton, I_start)
    elif initial is not None:
        d.set_bcs(d.w_bcs + d.g_bcs)
    else:
        d.I_reg_c.value = I_start
        if not newton(Residual(d.residual(local=True)), "local", bcs=d.w_bcs):
            newton.fail("local mu(I) problem (the start of the non-local one)")
        d.I_reg_c.value = options.I_reg
        d.set_bcs(d.g_bcs)  # the wall shear rates of eq. 4, for the non-local stage


def _stress_ratio_bounds(u, map_m):
    """SNES VI bounds on the mixed unknown: mu >= 0 (a magnitude), w and gdot free. With
    the complementarity form of (K) (``coupled.forms``), this keeps Newton's iterates out
    of the negative-mu roots (at a duct's corners)."""
    lo, hi = u.x.petsc_vec.duplicate(), u.x.petsc_vec.duplicate()
    lo.set(PETSc.NINFINITY)
    hi.set(PETSc.INFINITY)
    n_own = u.function_space.dofmap.index_map.size_local * u.function_space.dofmap.index_map_bs
    idx = np.asarray(map_m).ravel()
    lo.array[idx[idx < n_own]] = 0.0
    return lo, hi


def _nonlocal_stage(d: Discrete, newton: NewtonRunner, rule: str,
                    initial: AntiPlaneSolution | None) -> bool:
    """The non-local problem with the flow rule as ``rule``: from a solution at a larger
    regularisation, Newton there and down in I_reg to the target; else a direct attempt,
    then, from the start again, :func:`_continue_from_start`. ``d.u`` is restored on
    failure."""
    options = d.options
    complementarity = rule == "complementarity"
    tag = "" if complementarity else "_eq"          # in the attempts' kinds
    saved = d.u.x.array.copy()
    newton.bounds = _stress_ratio_bounds(d.u, d.subs[2][1]) if complementarity else None
    if options.stress_ratio_step > 0 and complementarity:
        # a failed attempt is retried limited; the equality fallback is not (a duct whose
        # moving wall meets still walls: limited, its mu crawls, 40 iterations)
        newton.retry_precheck = StressRatioStepLimit(d.u, d.subs[2][1],
                                                     options.stress_ratio_step, bounded=True)
    residual = Residual(d.residual(local=False, with_s=True, complementarity=complementarity))
    d.s_c.value = 1.0
    # the regularisation the initial solution was solved at (larger: continued from there)
    I_initial = max(options.I_reg, initial.info.get("I_reg", options.I_reg)) \
        if initial is not None and not initial.problem.local else options.I_reg
    if I_initial > options.I_reg:
        d.I_reg_c.value = I_initial
        ok = newton(residual, f"nonlocal{tag}_initial", stall=STALL_IT) and continue_in(
            newton, residual, d.I_reg_c, I_initial, options.I_reg, f"nonlocal{tag}_reg",
            options.continuation_steps)
    else:
        d.I_reg_c.value = options.I_reg
        ok = newton(residual, f"nonlocal{tag}", max_it=DIRECT_MAX_IT, stall=STALL_IT)
        if not ok and options.continuation_steps > 0:
            ok = _continue_from_start(d, newton, residual, tag, saved, initial is None)
    return _final_step(d, newton, ok, residual, tag, saved)


def _continue_from_start(d: Discrete, newton: NewtonRunner, residual: Residual, tag: str,
                         saved: np.ndarray, fresh: bool) -> bool:
    """From the start ``saved`` again, at the start's regularisation (``fresh``: the
    local start's, else the target), by continuation in s (the non-local term x s, the
    cluster size x sqrt(s)) from the first of the starting values Newton converges at
    (s = 1 first when the regularisation is softer than the direct attempt's, then
    S_STARTS); then continuation down in I_reg to the target."""
    options = d.options
    I_now = d.I_reg_c.value = max(options.I_reg, START_REG) if fresh else options.I_reg
    ok = False
    starts = ((1.0,) if I_now > options.I_reg else ()) + S_STARTS
    for s0 in starts:  # from the start again at a smaller s if Newton fails
        d.u.x.array[:] = saved
        d.s_c.value = s0
        if ok := newton(residual, f"nonlocal{tag}_s_start"):
            break
    ok = ok and continue_in(newton, residual, d.s_c, s0, 1.0, f"nonlocal{tag}_s",
                            options.continuation_steps)
    if ok and options.I_reg < I_now:
        ok = continue_in(newton, residual, d.I_reg_c, I_now, options.I_reg,
                         f"nonlocal{tag}_reg", options.continuation_steps)
    return ok


def _final_step(d: Discrete, newton: NewtonRunner, ok: bool, residual: Residual, tag: str,
                saved: np.ndarray) -> bool:
    """One more Newton step from a converged field (in the quadratic basin): the residual
    norm weighs (K) and (M) by the cell area against (N), so the tolerance can be met
    while the flow rule is converged less far (a channel on 160 cells: mu off by 1.2e-6
    at the tolerance, 1.7e-8 after this step). ``d.u`` back to ``saved`` on failure."""
    u = d.u
    if ok:
        converged = u.x.array.copy()
        ok = newton(residual, f"nonlocal{tag}_final", force=True)
        if not ok and newton.attempts[-1]["residuals"][0] < 1e-12 * residual.reference:
            # the step's line search cannot lower a residual at round-off (seen on 2
            # ranks: 1.9e-15 before the step): the converged field stands
            u.x.array[:] = converged
            ok = True
    if not ok:
        u.x.array[:] = saved
    newton.bounds = newton.retry_precheck = None
    return ok


def _without_initial(problem, options, newton, why: str, t_start,
                     progress) -> AntiPlaneSolution:
    """The solve again from the local-rheology start, after the start from an initial
    solution failed; the failed attempts come first in ``info["attempts"]``."""
    warnings.warn(f"{why} from the initial solution: solving again from the local-rheology "
                  "start", RuntimeWarning, stacklevel=3)
    sol = solve(problem, options, progress=progress)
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
        progress: Called on rank 0 with the lines of each mesh's :func:`solve`
            (prefixed ``"mesh i/n: "``) and a line after each mesh; None: silent.

    Returns:
        The last mesh's solution; ``info["sequence"]`` lists each mesh's DOFs, Newton
        iterations and seconds (``solve_seconds`` covers them all).

    Raises:
        Interrupted: Ctrl-C; its ``state`` is the last converged state of the mesh it
            stopped on, else the solution of the mesh before (None on the first).
    """
    problems = list(problems)
    if not problems:
        raise ValueError("solve_sequence needs at least one problem")
    if any(p.local for p in problems):
        raise ValueError("solve_sequence is for the non-local problem (local=False)")
    t = time.perf_counter()
    coarse = replace(options, I_reg=max(options.I_reg, START_REG))
    sol, levels = None, []
    comm = problems[0].domain.mesh.comm
    for i, p in enumerate(problems):
        last = i == len(problems) - 1
        level = f"mesh {i + 1}/{len(problems)}"
        say = _prefixed(progress, f"{level}: ") if progress is not None and comm.rank == 0 \
            else None
        with sequence_level(level, sol):
            sol = solve(p, options if last else coarse, initial=sol, progress=say)
        levels.append({"ndofs": sol.info["ndofs"], "I_reg": sol.info["I_reg"],
                       "newton_iterations": sol.info["newton_iterations"],
                       "seconds": sol.info["solve_seconds"]})
        if say is not None:
            say(f"{sol.info['ndofs']} DOFs, {sol.info['newton_iterations']} Newton "
                f"iterations, {sol.info['solve_seconds']:.1f} s")
    sol.info["sequence"] = levels
    sol.info["solve_seconds"] = time.perf_counter() - t
    return sol


def _prefixed(callback: Callable[[str], None], prefix: str) -> Callable[[str], None]:
    return lambda line: callback(prefix + line)
