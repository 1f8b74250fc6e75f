"""The engine registry below the run parameters: engine names, their options classes
and the checks of ``RunSpec.engine_options``.

:mod:`dem_reference.params` validates a run's engine and options here, without importing
any adapter (:mod:`dem_reference.engines` builds the engines and imports the parameters:
the dependency goes one way). An engine's options class holds the defaults and the range
checks of its numerical options; an engine without options has none.
"""

from __future__ import annotations

import dataclasses
import difflib
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from dem_reference.checks import in_range, integer

__all__ = ["ENGINES", "ENGINE_OPTIONS", "LammpsOptions", "options_class", "option_fields",
           "check_engine_options", "parse_engine_options", "make_engine_options",
           "effective_engine_options"]


ENGINES = {"pymunk": "dem_reference.engines.pymunk_engine:PymunkEngine",
           "lammps": "dem_reference.engines.lammps_engine:LammpsEngine"}
"""Engine name -> ``module:class`` of its adapter."""

@dataclass(frozen=True)
class LammpsOptions:
    """Numerical options of the LAMMPS adapter (dimensionless), the one source of their defaults.

    A run sets them through :attr:`dem_reference.params.RunSpec.engine_options` (the CLI:
    ``--engine-option KEY=VALUE``); the run metadata records all of them, with the unit of
    each (``field(metadata={"unit": ...})``) in its units table.

    Attributes:
        kappa: P / k_n, the typical relative overlap (the paper's P/E = 1e-3) [-].
        tangential_stiffness_ratio: k_t / k_n [-].
        tangential_damping_ratio: Tangential over normal damping coefficient
            (``x_gamma_t`` of ``linear_history``) [-].
        dt_tc: Time step in units of the contact time of the two smallest grains [t_c].
        skin_d: Neighbour-list skin in units of d [d].
        barostat_steps: Lees-Edwards: steps between two barostat updates of the box
            height [steps].
        barostat_max_step: Largest |change of ln ly| per barostat update, in units of
            kappa (an affine step changes the vertical overlaps by about that times d,
            so it must stay below the typical overlap kappa d) [kappa].
        top_margin: Walls: room above the top wall in units of the initial height [H0].
    """

    kappa: float = field(default=1.0e-3, metadata={"unit": "-"})
    tangential_stiffness_ratio: float = field(default=0.5, metadata={"unit": "-"})
    tangential_damping_ratio: float = field(default=0.5, metadata={"unit": "-"})
    dt_tc: float = field(default=0.02, metadata={"unit": "t_c"})
    barostat_steps: int = field(default=20, metadata={"unit": "steps"})
    barostat_max_step: float = field(default=0.2, metadata={"unit": "kappa"})
    skin_d: float = field(default=0.2, metadata={"unit": "d"})
    top_margin: float = field(default=0.5, metadata={"unit": "H0"})

    def __post_init__(self) -> None:
        in_range("LammpsOptions.kappa", self.kappa, 0.0, 0.1, lo_open=True)
        in_range("LammpsOptions.tangential_stiffness_ratio", self.tangential_stiffness_ratio,
                  0.0, 10.0, lo_open=True)
        in_range("LammpsOptions.tangential_damping_ratio", self.tangential_damping_ratio, 0.0, 10.0)
        in_range("LammpsOptions.dt_tc", self.dt_tc, 0.0, 0.2, lo_open=True)
        in_range("LammpsOptions.skin_d", self.skin_d, 0.0, 2.0, lo_open=True)
        in_range("LammpsOptions.barostat_max_step", self.barostat_max_step, 0.0, 10.0, lo_open=True)
        integer("LammpsOptions.barostat_steps", self.barostat_steps, 1)
        in_range("LammpsOptions.top_margin", self.top_margin, 0.0, 10.0, lo_open=True)


ENGINE_OPTIONS = {"lammps": LammpsOptions}
"""Engine name -> its frozen options dataclass, which holds the defaults and the range
checks (an engine not listed has no options)."""


def options_class(name: str):
    """The options dataclass of engine ``name``, or None if it has no options."""
    if name not in ENGINES:
        raise ValueError(f"unknown engine {name!r}; available: {sorted(ENGINES)}")
    return ENGINE_OPTIONS.get(name)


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
