"""The Newton step limited in its stress-ratio update (``nonlocal_fem.coupled.step``,
``CoupledOptions.stress_ratio_step``): the rule that scales the step, the limit on every
accepted step of a solve (read from the iterates themselves, not from the limiter), and
what it does to the Newton count and the flow rate of the benchmark duct.
"""

from dataclasses import replace

import numpy as np
import pytest

import nonlocal_fem.fem.newton as newton_module
from nonlocal_fem.coupled import AntiPlaneProblem, CoupledOptions, Wall, solve
from nonlocal_fem.coupled.step import largest_update
from nonlocal_fem.fem.forms import ShearRate
from nonlocal_fem.fem.mesh import rectangle
from nonlocal_fem.model.rheology import ClusterLength, Grain, LinearLaw, NonlocalModel

CAP = CoupledOptions().stress_ratio_step
SIDES = ("left", "right", "bottom", "top")


def duct(n):
    """benchmarks/bench_coupled.py's square duct, n crossed cells a side."""
    model = NonlocalModel(Grain(1e-3, 2500.0), LinearLaw(), ClusterLength(0.55))
    dom = rectangle(20e-3, 20e-3, n, n, diagonal="crossed")
    return AntiPlaneProblem(dom, model, 70000.0, 1000.0, walls=[Wall(s) for s in SIDES],
                            bcs=[ShearRate(s, 20.0) for s in SIDES])


def test_the_limit_is_on_by_default():
    assert 0 < CAP < 0.27  # a fraction of the yield ratio


@pytest.mark.parametrize("bounded", [True, False])
def test_the_scaled_step_moves_no_stress_ratio_by_more_than_the_cap(bounded):
    """Random iterates and directions (PETSc's sign: the step is mu - alpha y): after
    scaling by min(1, cap / largest_update) and the projection onto mu >= 0 (when
    bounded), no DOF moves by more than the cap, and the cap is reached (the scaling is
    not more cautious than it needs to be)."""
    rng = np.random.default_rng(1)
    for _ in range(200):
        mu = rng.uniform(0.0, 0.6, 50) * (rng.random(50) < 0.8)  # some at the bound
        y = rng.normal(0.0, rng.choice([0.01, 0.2, 3.0]), 50)
        largest = largest_update(mu, y, CAP, bounded)
        alpha = min(1.0, CAP / largest) if largest > 0 else 1.0
        new = mu - alpha * y
        if bounded:
            new = np.maximum(new, 0.0)
        moved = np.max(np.abs(new - mu))
        assert moved <= CAP * (1 + 1e-12)
        if largest > CAP:
            assert moved == pytest.approx(CAP, rel=1e-12)


def test_largest_update_ignores_the_dofs_the_bound_stops():
    """A decrease of mu = 0.01 by 5 is stopped at 0 by the bound: it limits nothing when
    bounded, everything when not."""
    mu, y = np.array([0.01, 0.2]), np.array([5.0, 0.01])
    assert largest_update(mu, y, CAP, bounded=True) == pytest.approx(0.01)
    assert largest_update(mu, y, CAP, bounded=False) == pytest.approx(5.0)


def stress_ratio_steps(monkeypatch, problem, options, kinds=("nonlocal",)):
    """Solve, recording the stress ratio at every Newton iterate of the attempts whose kind
    starts with one of ``kinds``; returns the solution and the largest change of mu at any
    DOF in each step."""
    records = []
    original = newton_module.snes_attempt

    def recording(F, u, bcs, *, kind, monitor=None, **kwargs):
        owned = u.function_space.dofmap.index_map.size_local
        idx = u.function_space.sub(2).collapse()[1]
        idx = np.asarray(idx).ravel()
        idx = idx[idx < owned]
        attempt = len(records)
        records.append([])

        def watch(it, fnorm):
            if kind.startswith(kinds):
                records[attempt].append(u.x.array[idx].copy())
            if monitor is not None:
                monitor(it, fnorm)
        return original(F, u, bcs, kind=kind, monitor=watch, **kwargs)

    monkeypatch.setattr(newton_module, "snes_attempt", recording)
    sol = solve(problem, options)
    steps = [np.max(np.abs(b - a), initial=0.0) for iterates in records
             for a, b in zip(iterates, iterates[1:])]
    return sol, np.array(steps)


def test_a_failed_attempt_is_retried_limited_with_the_same_flow_rate(monkeypatch):
    """The 29-cell duct (10.3k DOFs): without the limit, Newton's steps change mu by more
    than the cap (measured: up to 0.5) and the direct attempt at the target fails; with the
    limit, that attempt is repeated from its start with every step within the cap (measured:
    the retry converges), Newton needs fewer iterations in all and the flow rate is the same
    root's."""
    problem = duct(29)
    free, free_steps = stress_ratio_steps(monkeypatch, problem,
                                          replace(CoupledOptions(), stress_ratio_step=0.0))
    limited, _ = stress_ratio_steps(monkeypatch, problem, CoupledOptions())
    kinds = [a["kind"] for a in limited.info["attempts"]]
    retried = [k for k in kinds if k.endswith("_limited")]
    assert free_steps.max() > 2 * CAP and retried, kinds
    assert not any(k.endswith("_limited") for k in (a["kind"] for a in free.info["attempts"]))
    _, steps = stress_ratio_steps(monkeypatch, problem, CoupledOptions(),
                                  kinds=tuple(k for k in retried))
    assert len(steps) > 0 and steps.max() <= CAP * (1 + 1e-9)
    assert limited.info["newton_iterations"] < free.info["newton_iterations"]
    assert limited.flow_rate() == pytest.approx(free.flow_rate(), rel=1e-8)


def test_the_option_is_checked():
    for bad in (-0.1, float("inf"), "0.05"):
        with pytest.raises(ValueError, match="stress_ratio_step"):
            CoupledOptions(stress_ratio_step=bad)
