"""DEM engine adapters: one module per engine, the only modules that import it.

An adapter builds a running simulation from a :class:`~dem_reference.flows.System`
and exposes the same small interface (see :class:`Engine`); everything else in
``dem_reference`` works on the :class:`~dem_reference.snapshot.Snapshot` arrays it
returns. Adapters are imported lazily, so importing this package does not import
any engine.
"""

from __future__ import annotations

import importlib
from typing import Any, Protocol

__all__ = ["ENGINES", "Engine", "create_engine", "restore_engine"]

ENGINES = {"pymunk": "dem_reference.engines.pymunk_engine:PymunkEngine",
           "lammps": "dem_reference.engines.lammps_engine:LammpsEngine"}
"""Engine name -> ``module:class`` of its adapter."""


class Engine(Protocol):
    """What the run loop needs from an engine adapter (SI units at this boundary).

    ``step(n)`` advances n time steps; ``sample()`` returns a dict of scalars for the
    time series (``time`` [s], ``gap`` [m], ``vx_mean`` [m/s], wall forces [N],
    ``sigma_xx``/``sigma_xy``/``sigma_yy`` [N/m] where the engine measures them, ...);
    ``snapshot()`` returns a :class:`~dem_reference.snapshot.Snapshot` with contacts;
    ``state()`` returns a dict of arrays from which ``restore`` rebuilds an engine that
    continues bit for bit like a freshly restored one; ``timing()`` returns seconds
    spent inside the engine's own step and in total.
    """

    name: str
    time: float
    steps: int

    def step(self, n: int) -> None: ...
    def sample(self) -> dict[str, float]: ...
    def snapshot(self) -> Any: ...
    def state(self) -> dict[str, Any]: ...
    def timing(self) -> dict[str, float]: ...
    def versions(self) -> dict[str, str]: ...


def _cls(name: str):
    if name not in ENGINES:
        raise ValueError(f"unknown engine {name!r}; available: {sorted(ENGINES)}")
    mod, cls = ENGINES[name].split(":")
    return getattr(importlib.import_module(mod), cls)


def create_engine(name: str, system, numerics) -> Engine:
    """Build engine ``name`` from a :class:`~dem_reference.flows.System`."""
    return _cls(name)(system, numerics)


def restore_engine(name: str, state: dict, numerics) -> Engine:
    """Rebuild engine ``name`` from the output of its ``state()``."""
    return _cls(name).restore(state, numerics)
