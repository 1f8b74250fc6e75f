"""The solvers' interface to a caller: progress lines, Ctrl-C (``Interrupted`` with the
last converged state) and PETSc's reasons by name, for the coupled and the decoupled
solver."""

import re
from dataclasses import replace

import numpy as np
import pytest

from nonlocal_fem.coupled import AntiPlaneProblem, CoupledOptions, Wall, solve, solve_sequence
from nonlocal_fem.errors import ConvergenceError, Interrupted
from nonlocal_fem.fem.forms import ShearRate
from nonlocal_fem.fem.mesh import rectangle
from nonlocal_fem.fem.newton import reason_name
from nonlocal_fem.fem.solve import Problem, SolverOptions
from nonlocal_fem.fem.solve import solve as solve_decoupled
from nonlocal_fem.model.flows import StressField
from nonlocal_fem.model.rheology import ClusterLength, Grain, LinearLaw, NonlocalModel

MODEL = NonlocalModel(Grain(1e-3, 2500.0), LinearLaw(), ClusterLength(0.55))
SIDES = ("left", "right", "bottom", "top")
SIDE = 20e-3
LINE = re.compile(r"stage (\d+) \((.*)\): Newton (\d+), \|F\| (\S+), (\S+) s$")


def duct(n):
    """The benchmark's square duct (crossed triangles), n cells a side."""
    dom = rectangle(SIDE, SIDE, n, n, diagonal="crossed")
    return AntiPlaneProblem(dom, MODEL, 70000.0, 1000.0, walls=[Wall(s) for s in SIDES],
                            bcs=[ShearRate(s, 20.0) for s in SIDES])


def decoupled(n):
    mu = lambda x: 0.27 + 0.2 * np.abs(x[0] - SIDE / 2) / SIDE  # noqa: E731
    return Problem(rectangle(SIDE, SIDE, n, n), MODEL, StressField(mu=mu, P=1000.0),
                   [ShearRate(s, 20.0) for s in SIDES])


class Stop:
    """A progress callback that records its lines and raises KeyboardInterrupt at the
    first line for which ``when(line)`` holds."""

    def __init__(self, when=lambda line: False):
        self.lines, self.when = [], when

    def __call__(self, line):
        self.lines.append(line)
        if self.when(line):
            raise KeyboardInterrupt


def _parsed(lines):
    return [LINE.search(line).groups() for line in lines if LINE.search(line)]


@pytest.mark.parametrize("which", ["coupled", "decoupled"])
def test_progress_gives_one_line_per_newton_iteration(which):
    """Each Newton iteration of each attempt is one line: within a stage the iterations
    count 0, 1, 2, ... and the elapsed time does not decrease; the lines add up to the
    iterations of the solve (+1 per attempt: iteration 0, the start)."""
    cb = Stop()
    sol = solve(duct(8), progress=cb) if which == "coupled" else \
        solve_decoupled(decoupled(32), progress=cb)
    rows = _parsed(cb.lines)
    assert rows and len(rows) == len(cb.lines)
    stages = {}
    for stage, _, it, fnorm, seconds in rows:
        stages.setdefault(int(stage), []).append((int(it), float(fnorm), float(seconds)))
    for its in stages.values():
        assert [i for i, _, _ in its] == list(range(len(its)))
    times = [float(r[4]) for r in rows]
    assert times == sorted(times)
    attempts = sol.info["attempts"]
    assert len(rows) == sum(a["iterations"] + 1 for a in attempts)


def test_silent_without_progress(capsys):
    solve(duct(8))
    assert capsys.readouterr().out == ""


def test_interrupt_at_a_mesh_keeps_the_mesh_before():
    """Ctrl-C (a KeyboardInterrupt from the progress callback) at the first iteration on
    the third mesh of a sequence: Interrupted, caught by ``except KeyboardInterrupt``,
    with the second mesh's solution as its state, equal to a sequence that stops at the
    second mesh (the same computation: flow rates to 1e-12, round-off)."""
    problems = [duct(n) for n in (8, 12, 16)]
    options = CoupledOptions()
    cb = Stop(lambda line: line.startswith("mesh 3/3: stage"))
    with pytest.raises(KeyboardInterrupt) as info:
        solve_sequence(problems, options, progress=cb)
    exc = info.value
    assert isinstance(exc, Interrupted) and exc.stage.startswith("mesh 3/3")
    state = exc.state
    assert state is not None and state.info["ndofs"] == solve(problems[1]).info["ndofs"]
    ref = solve_sequence(problems[:2], replace(options, I_reg=state.info["I_reg"]))
    assert state.flow_rate() == pytest.approx(ref.flow_rate(), rel=1e-12)
    assert any(line.startswith("mesh 2/3: ") and "DOFs" in line for line in cb.lines)


def test_interrupt_in_a_solve_keeps_the_last_converged_step():
    """Ctrl-C at the first iteration of the final Newton step of the non-local stage: the
    state is the field the attempt before converged to (its stage named), a solution
    whose flow rate is the full solve's to the final step's correction (< 1e-6)."""
    full = solve(duct(8))
    cb = Stop(lambda line: "nonlocal_final" in line)
    with pytest.raises(Interrupted) as info:
        solve(duct(8), progress=cb)
    state = info.value.state
    assert "nonlocal_final" in info.value.stage
    assert state is not None and state.info["interrupted"]
    assert state.info["stage"] != "nonlocal_final"
    assert state.flow_rate() == pytest.approx(full.flow_rate(), rel=1e-6)


@pytest.mark.parametrize("which", ["coupled", "decoupled"])
def test_interrupt_before_anything_converged_has_no_state(which):
    cb = Stop(lambda line: True)
    with pytest.raises(Interrupted) as info:
        solve(duct(8), progress=cb) if which == "coupled" else \
            solve_decoupled(decoupled(8), progress=cb)
    assert info.value.state is None and info.value.stage


def test_reasons_by_name():
    """Every attempt's record has the reason's integer and its name; a failed solve's
    ConvergenceError names it."""
    sol = solve(duct(8))
    for a in sol.info["attempts"]:
        assert a["reason_name"] == reason_name(a["reason"])
    assert sol.info["attempts"][-1]["reason_name"].startswith("CONVERGED_")
    assert reason_name(-6) == "DIVERGED_LINE_SEARCH"
    assert reason_name(2) == "CONVERGED_FNORM_ABS"
    with pytest.raises(ConvergenceError) as info:
        solve_decoupled(decoupled(8), SolverOptions(max_it=1, continuation_steps=0))
    assert info.value.reason_name == "DIVERGED_MAX_IT"
    assert "DIVERGED_MAX_IT" in str(info.value)
