"""DEM engine adapters: one module per engine, the only modules that import it.

An adapter builds a running simulation from a :class:`~dem_reference.flows.System`
and exposes the same small interface (see :class:`Engine`); everything else in
``dem_reference`` works on the :class:`~dem_reference.snapshot.Snapshot` arrays it
returns. Adapters are imported lazily, so importing this package does not import
any engine. The registry of engine names and options (and their checks) lives below
the run parameters, in :mod:`dem_reference.engine_options`; it is re-exported here.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any, Protocol

from dem_reference.engine_options import (ENGINE_OPTIONS, ENGINES, check_engine_options,
                                          effective_engine_options, make_engine_options,
                                          option_fields, options_class, parse_engine_options)

__all__ = ["ENGINES", "ENGINE_OPTIONS", "Engine", "create_engine", "restore_engine",
           "options_class", "option_fields", "check_engine_options", "parse_engine_options",
           "make_engine_options", "effective_engine_options"]


def _load(path: str):
    mod, cls = path.split(":")
    return getattr(importlib.import_module(mod), cls)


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
    return _load(ENGINES[name])


def create_engine(name: str, system, numerics, options: Mapping[str, Any] | None = None) -> Engine:
    """Build engine ``name`` from a :class:`~dem_reference.flows.System`.

    ``options``: overrides of the engine's options (``RunSpec.engine_options``), checked by
    :func:`check_engine_options`; an engine without options is built as before.
    """
    opts = make_engine_options(name, options)
    if opts is None:
        return _cls(name)(system, numerics)
    return _cls(name)(system, numerics, opts)


def restore_engine(name: str, state: dict, numerics, options: Mapping[str, Any] | None = None) -> Engine:
    """Rebuild engine ``name`` from the output of its ``state()``.

    An engine with options continues with the options saved in ``state``; ``options``
    (overrides, as for :func:`create_engine`), if not None, must give the same values.
    """
    if options is None or options_class(name) is None:
        check_engine_options(name, options)
        return _cls(name).restore(state, numerics)
    return _cls(name).restore(state, numerics, make_engine_options(name, options))
