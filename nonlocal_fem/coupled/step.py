"""A Newton step limited in its stress-ratio update (a damped Newton on mu).

Before the line search, the search direction is scaled so that no stress-ratio DOF moves
by more than a cap (a fraction of the yield ratio) in one Newton step: where the corner
plugs of a section form, the full Newton step overshoots mu across the regularised law's
yield surface and the backtracking on |F|^2 then fails; the limited step stays inside
the region where the linearisation holds. With mu >= 0 held by bounds, a DOF whose mu is
at most the cap cannot move by more than the cap (the projection onto the bound stops it
at 0), so only the other DOFs limit the step.
"""

from __future__ import annotations

import numpy as np

from nonlocal_fem._dolfinx import MPI

__all__ = ["largest_update", "StressRatioStepLimit"]


def largest_update(mu: np.ndarray, y: np.ndarray, cap: float, bounded: bool) -> float:
    """The largest ``|y_i|`` over the DOFs that the step ``mu - alpha y`` (alpha <= 1)
    could move by more than ``cap``: all of them, or (``bounded``: mu >= 0, the step
    projected onto the bound) all but the decreasing DOFs with ``mu_i <= cap``, which the
    projection stops within ``cap``. The step scaled by ``min(1, cap / largest)`` moves
    no DOF by more than ``cap`` (0.0 for no DOF)."""
    movable = (y < 0) | (mu > cap) if bounded else np.ones(y.shape, dtype=bool)
    return float(np.max(np.abs(y[movable]), initial=0.0))


class StressRatioStepLimit:
    """A line-search pre-check (``NewtonRunner.precheck``) that scales the Newton search
    direction so that the stress ratio moves by at most ``cap`` at every DOF (over all
    ranks); ``bounded``: mu >= 0 is held by bounds (:func:`largest_update`).

    Attributes:
        scaled: How many directions were scaled; largest: the largest mu update of a
            direction after scaling (before the line search, which only shortens it).
    """

    def __init__(self, u, map_m, cap: float, bounded: bool):
        index_map = u.function_space.dofmap.index_map
        n_own = index_map.size_local * u.function_space.dofmap.index_map_bs
        idx = np.asarray(map_m).ravel()
        self.idx = idx[idx < n_own]  # the owned mu DOFs (PETSc's local rows)
        self.cap, self.bounded = cap, bounded
        self.comm = u.function_space.mesh.comm
        self.scaled, self.largest = 0, 0.0

    def __call__(self, x, y) -> None:
        local = largest_update(x.array_r[self.idx], y.array_r[self.idx], self.cap,
                               self.bounded)
        largest = self.comm.allreduce(local, op=MPI.MAX)
        if largest > self.cap:
            y.scale(self.cap / largest)
            self.scaled += 1
        self.largest = max(self.largest, min(largest, self.cap))
