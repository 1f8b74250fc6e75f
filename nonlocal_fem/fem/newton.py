"""Newton attempts, adaptive continuation and the failure rules shared by both solvers.

The decoupled solver (:mod:`nonlocal_fem.fem.solve`) and the coupled one
(:mod:`nonlocal_fem.coupled.solver`) run SNES the same way: one attempt is a
``NonlinearProblem`` solved from the field in ``u`` with an absolute tolerance, its
history kept as a record ``{"kind", "reason", "iterations", "residuals"}``
(:func:`snes_attempt`). A failed attempt can be followed by a continuation in a
parameter (:func:`continuation`), and a converged field is rejected when it is the jammed
root (gdot = 0) or has negative shear rates beyond a tolerance (:func:`check_shear_rate`);
every failure is a :class:`~nonlocal_fem.errors.ConvergenceError` carrying the last
attempt's residual history (:func:`newton_failure`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from nonlocal_fem._dolfinx import PETSc, dolfinx
from nonlocal_fem.checks import clip_to_range
from nonlocal_fem.errors import ConvergenceError, Interrupted
from nonlocal_fem.parallel import any_rank

__all__ = ["check_newton_options", "forget_options", "residual_norm", "reference_residual",
           "reason_name", "snes_attempt", "Residual", "Progress", "NewtonRunner",
           "convergence_test", "continuation", "newton_failure", "rejected", "check_shear_rate",
           "check_not_jammed", "JAMMED_FRACTION", "sequence_level"]

# A converged field whose largest shear rate is below this fraction of the rate scale of
# the data is the jammed root gdot = 0, rejected.
JAMMED_FRACTION = 1e-6


def check_newton_options(opts) -> None:
    """Validate the Newton fields shared by the solvers' options: rtol, max_it,
    continuation_steps."""
    if not (0 < opts.rtol < 1):
        raise ValueError(f"rtol must lie in (0, 1), got {opts.rtol!r}")
    if not (isinstance(opts.max_it, int) and opts.max_it >= 1):
        raise ValueError(f"max_it must be an integer >= 1, got {opts.max_it!r}")
    if not (isinstance(opts.continuation_steps, int) and opts.continuation_steps >= 0):
        raise ValueError(f"continuation_steps must be an integer >= 0, got "
                         f"{opts.continuation_steps!r}")


def forget_options(prefix: str, options) -> None:
    """Remove a problem's PETSc options from PETSc's database after its solve. dolfinx's
    tidy-up after setFromOptions misses the options prefix, so they stay (MUMPS reads its
    own at the first factorisation, inside the solve); without this every solve leaves
    its options behind, and PETSc lists the unread ones at exit."""
    database = PETSc.Options(prefix)
    for key in options:
        database.delValue(key)


def residual_norm(F, g, dirichlet) -> float:
    """Norm of the assembled residual at g, Dirichlet rows excluded (as SNES sees it)."""
    b = dolfinx.fem.petsc.assemble_vector(dolfinx.fem.form(F))
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    dolfinx.fem.petsc.set_bc(b, dirichlet, g.x.petsc_vec, alpha=0.0)
    norm = b.norm()
    b.destroy()
    return norm


def reference_residual(F, u, bcs) -> float:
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


def reason_name(reason: int) -> str:
    """The name of a SNES converged reason (``-6`` -> ``"DIVERGED_LINE_SEARCH"``)."""
    R = PETSc.SNES.ConvergedReason
    names = {getattr(R, k): k for k in vars(R) if k.isupper() and k != "ITERATING"}
    return names.get(int(reason), f"UNKNOWN_{int(reason)}")


def snes_attempt(F, u, bcs, *, kind: str, prefix: str, petsc_options: dict, atol: float,
                 convergence_test: Callable | None = None, bounds=None, force: bool = False,
                 max_it: int | None = None, monitor: Callable | None = None,
                 precheck: Callable | None = None) -> tuple[dict, bool]:
    """One Newton attempt on ``F(u) = 0`` from the field in ``u`` (updated in place).

    Args:
        F: The residual form; bcs: its Dirichlet conditions.
        kind: The attempt's name in its record; prefix: its PETSc options prefix
            (removed from PETSc's database after the solve).
        petsc_options: SNES/KSP/PC options.
        atol: Absolute tolerance on the residual norm.
        convergence_test: ``snes -> test`` (the SNES convergence test), after the
            tolerances are set; None: SNES's own.
        bounds: (lower, upper) PETSc Vecs of a variational-inequality Newton.
        force: At least one Newton step, also from a field that meets the tolerance.
        max_it: A lower iteration limit than the options'.
        monitor: ``monitor(iteration, residual norm)``, called by SNES at every iteration.
        precheck: ``precheck(x, y)``, the line search's pre-check: called with the iterate
            x and the search direction y (the step is ``x - lambda y``) before the line
            search, it may scale y in place.

    Returns:
        The record ``{"kind", "reason", "reason_name", "iterations", "residuals"}``, and
        whether the linear solve failed for want of factorisation memory (MUMPS's
        workspace; read while the problem, which owns the SNES, is alive).

    Raises:
        KeyboardInterrupt: Ctrl-C during the solve (PETSc's error from the callback that
            received it, turned back into the interrupt).
    """
    prob = dolfinx.fem.petsc.NonlinearProblem(F, u, bcs=bcs, petsc_options_prefix=prefix,
                                              petsc_options=petsc_options)
    snes = prob.solver
    if bounds is not None:
        snes.setVariableBounds(*bounds)
    snes.setConvergenceHistory()
    snes.setTolerances(atol=atol)
    if force:
        snes.setForceIteration(True)
    if max_it is not None:
        snes.setTolerances(max_it=min(max_it, snes.getTolerances()[3]))
    if convergence_test is not None:
        snes.setConvergenceTest(convergence_test(snes))
    if monitor is not None:
        snes.setMonitor(lambda _snes, it, fnorm: monitor(it, fnorm))
    if precheck is not None:
        snes.setLineSearchPreCheck(precheck)
    try:
        prob.solve()
    except PETSc.Error as exc:
        if isinstance(exc.__cause__, KeyboardInterrupt):
            raise KeyboardInterrupt from None
        raise
    finally:
        forget_options(prefix, petsc_options)
    reason = int(snes.getConvergedReason())
    record = {"kind": kind, "reason": reason, "reason_name": reason_name(reason),
              "iterations": int(snes.getIterationNumber()),
              "residuals": [float(r) for r in snes.getConvergenceHistory()[0]]}
    out_of_memory = record["reason"] == PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE and \
        snes.getKSP().getPC().getFailedReason() == PETSc.PC.FailedReason.FACTOR_OUTMEMORY
    return record, out_of_memory


@dataclass
class Residual:
    """A stage's residual form ``F`` and the norm its Newton tolerance is relative to
    (:func:`reference_residual`, taken at the stage's first attempt, with the parameters
    the form depends on as they are then)."""

    F: object
    reference: float | None = None


class Progress:
    """One line per Newton iteration to a callback, on rank 0 only (``callback`` None:
    silent): ``"<prefix>stage 3 (nonlocal_s2, s 0.5): Newton 4, |F| 2.1e-09, 12.3 s"``,
    the stage counting the Newton attempts of the solve, the time from the Progress's
    creation."""

    def __init__(self, callback: Callable[[str], None] | None, comm, prefix: str = ""):
        self.callback = callback if comm.rank == 0 else None
        self.prefix, self.stage = prefix, 0
        self.start = time.perf_counter()

    def __call__(self, line: str) -> None:
        if self.callback is not None:
            self.callback(f"{self.prefix}{line}")

    def monitor(self, label: str) -> Callable | None:
        """A SNES monitor ``(iteration, |F|)`` for the next attempt (None when silent)."""
        self.stage += 1
        if self.callback is None:
            return None
        stage = self.stage

        def line(it: int, fnorm: float) -> None:
            self(f"stage {stage} ({label}): Newton {it}, |F| {fnorm:.2e}, "
                 f"{time.perf_counter() - self.start:.1f} s")
        return line


class NewtonRunner:
    """Runs Newton attempts on the unknown ``u`` (a :func:`snes_attempt` each) and keeps
    every attempt's record in ``attempts`` (with its ``seconds``).

    The tolerance of an attempt is ``rtol`` times its :class:`Residual`'s reference.
    While ``bounds`` is set ((lower, upper) PETSc Vecs), the attempts are a
    reduced-space variational-inequality Newton; while ``precheck`` is set, it is every
    attempt's line-search pre-check (:func:`snes_attempt`); while ``retry_precheck`` is
    set, a failed attempt is repeated once from its start with that pre-check. ``floor``: an attempt also converges
    at the round-off floor of the residual (:func:`convergence_test`). ``progress``
    (a :class:`Progress`) receives a line per iteration, labelled with the attempt and
    the values of ``watch`` (``{name: Constant}``). ``converged`` keeps the field and
    those values after the last converged attempt (``(kind, array, values)``, None
    before), ``current`` the kind of the attempt running.
    """

    def __init__(self, u, bcs, petsc_options: dict, rtol: float, attempts: list | None = None,
                 *, floor: bool = False, progress: Progress | None = None,
                 watch: dict | None = None):
        self.u, self.bcs, self.opts, self.rtol = u, bcs, petsc_options, rtol
        self.bounds, self.precheck, self.retry_precheck = None, None, None
        self.attempts = [] if attempts is None else attempts
        self.floor, self.watch = floor, dict(watch or {})
        self.progress = progress if progress is not None else Progress(None, u.function_space.mesh.comm)
        self.converged, self.current = None, ""
        self._count = 0

    def tolerance(self, residual: Residual, bcs) -> float:
        if residual.reference is None:
            residual.reference = reference_residual(residual.F, self.u, bcs)
        return max(self.rtol * residual.reference, 1e-300)

    def values(self) -> dict:
        return {k: float(c.value) for k, c in self.watch.items()}

    def __call__(self, residual: Residual, kind: str, bcs=None, max_it: int | None = None,
                 stall: int = 0, force: bool = False) -> bool:
        """One Newton attempt from the field in ``u``; ``stall``: give up after that many
        iterations without halving the residual (:func:`convergence_test`; 0: never);
        ``force``: at least one Newton step. When MUMPS runs out of its workspace
        (INFOG(1) = -9), the attempt is repeated from the same field with twice, then
        four times that workspace (it is allocated up front, so the default stays small),
        and the later attempts keep the larger workspace."""
        start = self.u.x.array.copy()
        self.current = kind
        for _ in range(3):
            ok, out_of_memory = self._attempt(residual, kind, bcs, max_it, stall, force,
                                              self.precheck)
            if not out_of_memory or "mat_mumps_icntl_14" not in self.opts:
                break
            extra = self.opts["mat_mumps_icntl_14"]          # % over MUMPS's estimate
            self.opts = self.opts | {"mat_mumps_icntl_14": 2 * (100 + extra) - 100}
            self.attempts[-1]["kind"] += "_out_of_memory"
            self.u.x.array[:] = start
        if not ok and self.retry_precheck is not None and not out_of_memory:
            self.u.x.array[:] = start      # the same attempt again, its steps limited
            ok, _ = self._attempt(residual, f"{kind}_limited", bcs, max_it, stall, force,
                                  self.retry_precheck)
        if ok:
            self.converged = (kind, self.u.x.array.copy(), self.values())
        return ok

    def _attempt(self, residual, kind, bcs, max_it, stall, force,
                 precheck) -> tuple[bool, bool]:
        self._count += 1
        bcs = self.bcs if bcs is None else bcs
        opts = self.opts
        if self.bounds is not None:
            # Newton with bounds (reduced-space VI): the type among the options, so that
            # setFromOptions configures its line search with them
            opts = opts | {"snes_type": "vinewtonrsls"}
        atol = self.tolerance(residual, bcs)
        label = ", ".join([kind] + [f"{k} {v:.3g}" for k, v in self.values().items()])
        t = time.perf_counter()
        record, out_of_memory = snes_attempt(
            residual.F, self.u, bcs, kind=kind, prefix=f"ap{self._count}_{kind}_",
            petsc_options=opts, atol=atol, bounds=self.bounds, force=force, max_it=max_it,
            convergence_test=lambda snes: convergence_test(snes, stall=stall, floor=self.floor,
                                                           force=force),
            monitor=self.progress.monitor(label), precheck=precheck)
        record["seconds"] = time.perf_counter() - t
        self.attempts.append(record)
        # decided on all ranks: a NaN on one rank must not send the ranks down different
        # branches (continuation on one, finish on another) and into mismatched collectives
        nonfinite = any_rank(not np.all(np.isfinite(self.u.x.array)),
                             self.u.function_space.mesh.comm)
        return record["reason"] > 0 and not nonfinite, out_of_memory

    def fail(self, what: str):
        """Raise the ConvergenceError of the last attempt (``what``: the stage)."""
        raise newton_failure(self.attempts, what)


def _round_off_floor(snes) -> float:
    """``eps |diag(J) x|``: the rounding of the row sums of the stiffness terms at the
    solution x (J the last Jacobian), below which no Newton iteration can go (600000
    cells, wall rate 1e4 1/s: Newton stalls at 2.6e-4, the bound is 9.7e-4, rtol 1e-10
    of the load 1.8e-5)."""
    J = snes.getJacobian()[0]
    d = J.getDiagonal()
    d.pointwiseMult(d, snes.getSolution())
    d.abs()
    out = np.finfo(float).eps * d.norm()
    d.destroy()
    return out


def convergence_test(snes, *, stall: int = 0, floor: bool = False, force: bool = False):
    """The SNES convergence test of every attempt, with SNES's tolerances (``atol``,
    ``rtol`` relative to the first residual, ``max_it``; no step-size test):
    DIVERGED_FUNCTION_NANORINF on a NaN/inf residual; CONVERGED_FNORM_ABS at ``|F| <=
    atol``, or (``floor``) at the round-off floor :func:`_round_off_floor`;
    CONVERGED_FNORM_RELATIVE at ``|F| <= rtol |F_0|``; DIVERGED_MAX_IT after ``max_it``;
    with ``stall`` > 0, DIVERGED_LOCAL_MIN once, after ``2 stall`` iterations, the last
    ``stall`` have not halved the best residual before them (Newton stuck near a minimum
    of |F| that is not a root: a continuation then takes a smaller step at once);
    ``force``: no convergence before the first Newton step."""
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
        if force and it == 0:
            return R.CONVERGED_ITERATING
        if fnorm <= atol or (floor and it > 0 and fnorm <= _round_off_floor(snes_)):
            return R.CONVERGED_FNORM_ABS
        if it > 0 and fnorm <= rtol * hist[0]:
            return R.CONVERGED_FNORM_RELATIVE
        if it >= max_it:
            return R.DIVERGED_MAX_IT
        if stall and it >= 2 * stall and min(hist[-stall:]) > 0.5 * min(hist[:-stall]):
            return R.DIVERGED_LOCAL_MIN
        return R.CONVERGED_ITERATING

    return test


def continuation(attempt: Callable[[int], bool], u, const, a: float, b: float, steps: int, *,
                 geometric: bool, min_fraction: float,
                 may_grow: Callable[[], bool] | None = None) -> bool:
    """Move the Constant ``const`` from a (solved) to b, adaptively.

    ``steps`` equal steps at first (in ``log`` of the value when ``geometric``, else in
    the value); a step doubles after a success (when ``may_grow()`` says so, default
    always) and halves, from the last converged field in ``u``, after a failure; the
    last step is cut to reach b exactly, and a failure there halves what is left. Gives
    up when a step falls below ``min_fraction`` of the first, ``const`` back at the last
    converged value.

    Args:
        attempt: ``attempt(k)``: Newton at the k-th step (k = 1, 2, ...), with ``const``
            set; True on convergence.
        u: The unknown (its array saved before each step).
    """
    if steps <= 0:
        return False
    to_x, to_value = (np.log, np.exp) if geometric else (float, float)
    x, x_end = to_x(a), to_x(b)
    step0 = (x_end - x) / steps
    step, k = step0, 0
    while abs(x_end - x) > 1e-12:
        saved = u.x.array.copy()
        k += 1
        if abs(x_end - x) <= abs(step):
            step = x_end - x  # the last step: a failure halves what is left
        trial = x + step
        const.value = to_value(trial)
        if attempt(k):
            grow = may_grow is None or may_grow()
            x, step = trial, (2 * step if grow else step)
        else:
            u.x.array[:] = saved
            step /= 2
            if abs(step) < abs(step0) * min_fraction:
                const.value = to_value(x)
                return False
    const.value = b
    return True


def _last(attempts: Sequence[dict]) -> dict:
    return attempts[-1] if attempts else {"residuals": [], "reason": 0, "iterations": 0}


def rejected(message: str, attempts: Sequence[dict]) -> ConvergenceError:
    """The error of a converged field that is rejected (an unphysical root), with the
    last attempt's residual history and reason."""
    last = _last(attempts)
    return ConvergenceError(message, last["residuals"], last["reason"],
                            reason_name(last["reason"]))


def newton_failure(attempts: Sequence[dict], what: str = "") -> ConvergenceError:
    """The error of a solve whose Newton attempts all failed: the last one's reason,
    iterations and residual history; ``what`` names the stage (a prefix)."""
    last = _last(attempts)
    prefix = f"{what}: " if what else ""
    name = reason_name(last["reason"])
    return ConvergenceError(
        f"{prefix}Newton did not converge (SNES reason {name} ({last['reason']}) after "
        f"{last['iterations']} iterations; attempts: {[a['kind'] for a in attempts]}); "
        f"residual history of the last attempt: "
        f"{np.array2string(np.array(last['residuals']), precision=3)}",
        last["residuals"], last["reason"], name)


def check_shear_rate(values, *, scale: float, tol: float, attempts: Sequence[dict],
                     comm) -> np.ndarray:
    """A converged shear rate [1/s] checked against the negative (unphysical) roots: a
    ConvergenceError when it is NaN or below ``-tol scale`` (a magnitude: undershoot
    within that of the drive's scale is the discretisation's). Returns the values
    clipped to >= 0 (the caller decides whether to keep them)."""
    def negative_root(message: str) -> ConvergenceError:
        return rejected(f"Newton converged to a field with negative shear rate, an unphysical "
                        f"root ({message}). Refine the mesh or check the boundary data.", attempts)

    return clip_to_range(values, "the shear rate", lower=0.0, scale=scale, tol=tol,
                         unit=" 1/s", comm=comm, error=negative_root)


def check_not_jammed(gmax: float, scale: float, attempts: Sequence[dict]) -> None:
    """A ConvergenceError when the converged field is the jammed root: its largest shear
    rate ``gmax`` [1/s] below ``JAMMED_FRACTION`` of the rate scale the data drive."""
    if gmax < JAMMED_FRACTION * scale:
        raise rejected(f"Newton converged to the jammed root (max shear rate {gmax:.3e} 1/s "
                       f"while the data drive flow at {scale:.3e} 1/s)", attempts)


@contextmanager
def sequence_level(level: str, previous) -> Iterator[None]:
    """The solve of one mesh of a mesh sequence (``level``: ``"mesh i/n"``): Ctrl-C in it
    raises :class:`~nonlocal_fem.errors.Interrupted` with the level named, its state the
    level's last converged one, else ``previous`` (the solution of the mesh before)."""
    try:
        yield
    except Interrupted as exc:
        raise Interrupted(f"{level}: {exc.stage}",
                          exc.state if exc.state is not None else previous) from exc
