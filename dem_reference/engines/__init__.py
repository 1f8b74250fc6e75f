"""DEM engine adapters: one module per engine, the only modules that import it.

An adapter builds a running simulation from a :class:`~dem_reference.flows.System`
and exposes the same small interface (see :class:`Engine`); everything else in
``dem_reference`` works on the :class:`~dem_reference.snapshot.Snapshot` arrays it
returns. Adapters are imported lazily, so importing this package does not import
any engine.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import numbers
from collections.abc import Mapping
from typing import Any, Protocol

__all__ = ["ENGINES", "ENGINE_OPTIONS", "Engine", "create_engine", "restore_engine",
           "options_class", "option_fields", "check_engine_options", "parse_engine_options",
           "make_engine_options", "effective_engine_options"]

ENGINES = {"pymunk": "dem_reference.engines.pymunk_engine:PymunkEngine",
           "lammps": "dem_reference.engines.lammps_engine:LammpsEngine"}
"""Engine name -> ``module:class`` of its adapter."""

ENGINE_OPTIONS = {"lammps": "dem_reference.engines.lammps_engine:LammpsOptions"}
"""Engine name -> ``module:class`` of its frozen options dataclass, which holds the
defaults and the range checks (an engine not listed has no options). Importing the
options class does not import the engine."""


def _load(path: str):
    mod, cls = path.split(":")
    return getattr(importlib.import_module(mod), cls)


def options_class(name: str):
    """The options dataclass of engine ``name``, or None if it has no options."""
    if name not in ENGINES:
        raise ValueError(f"unknown engine {name!r}; available: {sorted(ENGINES)}")
    return _load(ENGINE_OPTIONS[name]) if name in ENGINE_OPTIONS else None


def option_fields(name: str) -> dict[str, tuple[type, Any, str]]:
    """Option name -> (type ``int`` or ``float``, default, unit) of engine ``name`` ({} if none)."""
    cls = options_class(name)
    if cls is None:
        return {}
    return {f.name: (type(f.default), f.default, f.metadata.get("unit", "-"))
            for f in dataclasses.fields(cls)}


def _allowed(name: str) -> str:
    return ", ".join(f"{k} ({t.__name__}, default {d!r} [{u}])" for k, (t, d, u) in option_fields(name).items())


def check_engine_options(name: str, options: Mapping[str, Any] | None) -> dict[str, Any]:
    """Validate options of engine ``name`` given as a mapping of overrides.

    Returns:
        A new dict, keys sorted, floats as ``float`` and integers as ``int``.

    Raises:
        TypeError: not a mapping, a key that is not a string, a value of the wrong type
            (an integer option given a float, a number option a string or a bool).
        ValueError: an unknown key (the message lists the allowed ones), options for an
            engine without options, a value out of range (the options class's check).
    """
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise TypeError(f"engine options must be a mapping of option name -> value, "
                        f"got {type(options).__name__}")
    fields = option_fields(name)
    if options and not fields:
        with_opts = sorted(k for k in ENGINES if k in ENGINE_OPTIONS)
        raise ValueError(f"the {name} engine has no engine options (got {dict(options)!r}); "
                         f"engines with options: {', '.join(with_opts)}")
    out: dict[str, Any] = {}
    for key in sorted(options, key=str):
        value = options[key]
        if not isinstance(key, str):
            raise TypeError(f"engine option names must be strings, got {key!r}")
        if key not in fields:
            close = difflib.get_close_matches(key, list(fields), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"unknown {name} engine option {key!r}{hint}; allowed: {_allowed(name)}")
        typ = fields[key][0]
        if typ is int:
            if isinstance(value, bool) or not isinstance(value, numbers.Integral):
                raise TypeError(f"{name} engine option {key} must be an integer, got {value!r} "
                                f"({type(value).__name__})")
            out[key] = int(value)
        else:
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise TypeError(f"{name} engine option {key} must be a number, got {value!r} "
                                f"({type(value).__name__})")
            out[key] = float(value)
    if not fields:
        return out
    try:
        options_class(name)(**out)                  # the range checks of the options class
    except ValueError as exc:
        raise ValueError(f"{name} engine option out of range: {exc}") from None
    return out


def parse_engine_options(name: str, items) -> dict[str, Any]:
    """Options of engine ``name`` from ``KEY=VALUE`` strings (the CLI's ``--engine-option``).

    Values are read as the option's type (``int`` or ``float``); the result is checked
    by :func:`check_engine_options`. A key given twice is an error.
    """
    fields = option_fields(name)
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, text = str(item).partition("=")
        key, text = key.strip(), text.strip()
        if not sep or not key or not text:
            raise ValueError(f"an engine option must be KEY=VALUE, got {item!r}")
        if key in out:
            raise ValueError(f"engine option {key!r} given twice")
        if key in fields:
            typ = fields[key][0]
            try:
                out[key] = typ(text)
            except ValueError:
                raise ValueError(f"{name} engine option {key} must be {'an integer' if typ is int else 'a number'}, "
                                 f"got {text!r}") from None
        else:
            out[key] = text                         # check_engine_options names the problem
    return check_engine_options(name, out)


def make_engine_options(name: str, overrides: Mapping[str, Any] | None = None):
    """The options object of engine ``name`` (defaults plus ``overrides``), None if it has none."""
    cls = options_class(name)
    overrides = check_engine_options(name, overrides)
    return None if cls is None else cls(**overrides)


def effective_engine_options(name: str, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Every option of engine ``name`` with its value (defaults plus ``overrides``); {} if none."""
    o = make_engine_options(name, overrides)
    return {} if o is None else dataclasses.asdict(o)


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
