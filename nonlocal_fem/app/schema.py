"""The case-file schema, read from the code: every table's keys with type, default,
allowed values and meaning.

:mod:`nonlocal_fem.app.case` validates a table against the parameters of the class or
builder it feeds and against its number ranges (:mod:`nonlocal_fem.app.tables`); this
module reads the same sources (the signatures, the ranges, the ``Attributes:`` /
``Args:`` sections of the docstrings) into :class:`Key` rows. The case-file reference of
the documentation (``docs/_ext/casedoc.py``), the templates of ``nonlocal-fem new``
(:func:`template`) and the allowed keys of ``--set`` come from here, so none of them can
fall out of date with the validation.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
import textwrap
import tomllib
import typing
from dataclasses import dataclass

from nonlocal_fem.app import tables

__all__ = ["Key", "REQUIRED", "doc_fields", "keys", "kinds", "template", "TEMPLATES",
           "toml_value"]


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED = _Required()
"""The default of a key that has none (the case must set it)."""

# Descriptions for parameters whose docstring has none (the mesh builders' arguments,
# among others); a docstring description, where there is one, wins.
FALLBACK = {
    "H": "length of the domain along y [m]", "n": "number of cells",
    "y0": "coordinate of the bottom boundary [m]", "Lx": "length along x [m]",
    "nx": "cells along x", "ny": "cells along y",
    "cell": '"triangle" or "quadrilateral"',
    "diagonal": 'how squares are cut into triangles: "right", "left", "crossed", '
                '"left/right", "right/left" ("crossed" puts no cell with two edges on '
                'the boundary at a corner: use it for two no-slip walls meeting)',
    "path": "mesh file (.msh or .geo for gmsh, .xdmf), relative to the case file",
    "gdim": "geometric dimension of the mesh (1 or 2)",
    "size_factor": "gmsh Mesh.MeshSizeFactor: element sizes of a .geo script times this "
                   "factor (> 1: coarser)",
    "mesh_name": "name of the mesh in the XDMF file",
    "facet_name": "name of the facet tags in the XDMF file (none: no tags)",
    "names": "table {boundary name = tag value} (XDMF stores no names)",
    "where": "boundary name or tag",
    "ell": "the cluster size [m], > 0",
}
# per target, where one name means different things
_FALLBACK_OF = {"ShearRate.value": "shear rate imposed on the boundary [1/s]",
                "Flux.value": "shear-rate flux n . grad(gdot) imposed on the boundary [1/(s m)]",
                "UniformPressure.P": "pressure [Pa]"}


@dataclass(frozen=True)
class Key:
    """One key of a case table.

    Attributes:
        name: The key.
        type: Its TOML type, as text.
        default: Its default, or :data:`REQUIRED`.
        allowed: The allowed values, as text ("" when only the type is checked).
        meaning: What it sets, with its unit.
    """

    name: str
    type: str
    default: object
    allowed: str
    meaning: str


def doc_fields(obj) -> dict[str, str]:
    """``{name: description}`` from the ``Attributes:`` or ``Args:`` section of a
    docstring."""
    doc = inspect.getdoc(obj) or ""
    out: dict[str, str] = {}
    section, current = False, None
    for line in doc.splitlines():
        if re.match(r"^(Attributes|Args|Arguments|Parameters):\s*$", line):
            section, current = True, None
            continue
        if section and re.match(r"^\S", line):  # the next section or prose
            section = False
        if not section:
            continue
        m = re.match(r"^\s{4}(\w+)(?:\s*\([^)]*\))?:\s*(.*)$", line)
        if m:
            current = m.group(1)
            out[current] = m.group(2).strip()
        elif current and line.strip():
            out[current] += " " + line.strip()
    return out


def type_text(annotation) -> str:
    """A parameter annotation as the TOML type a case writes."""
    if annotation is inspect.Parameter.empty or annotation is dataclasses.MISSING:
        return ""
    text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", None)
    if text is None or "[" in str(annotation) or "|" in str(annotation):
        text = str(annotation)
    text = str(text).replace("typing.", "").replace("collections.abc.", "")
    text = text.replace("numpy.ndarray", "array").replace("np.ndarray", "array")
    text = re.sub(r"<class '(\w+)'>", r"\1", text)
    text = re.sub(r"\b(ndarray|array)\b", "list of numbers", text)  # a TOML array
    return text.replace("NoneType", "None")


def _signature(target, skip) -> list[tuple[str, object, object]]:
    """[(name, annotation, default)] of a dataclass's init fields or a function's
    parameters."""
    if dataclasses.is_dataclass(target):
        try:
            hints = typing.get_type_hints(target)
        except Exception:  # an annotation that cannot be evaluated: keep its text
            hints = {}
        rows = []
        for f in dataclasses.fields(target):
            if not f.init or f.name in skip:
                continue
            if f.default is not dataclasses.MISSING:
                default = f.default
            elif f.default_factory is not dataclasses.MISSING:
                default = f.default_factory()
            else:
                default = REQUIRED
            rows.append((f.name, hints.get(f.name, f.type), default))
        return rows
    return [(n, p.annotation, REQUIRED if p.default is inspect.Parameter.empty else p.default)
            for n, p in inspect.signature(target).parameters.items() if n not in skip]


def parameters(target, skip=("comm",)) -> list[Key]:
    """The keys of a table that feeds ``target`` (a dataclass or a builder function),
    with the ranges the case module checks them against."""
    docs = doc_fields(target)
    ranges = {**tables.ranges().get(target, {}), **tables.mesh_ranges().get(target, {})}
    choices = tables.mesh_choices().get(target, {})
    name = getattr(target, "__name__", "")
    rows = []
    for key, annotation, default in _signature(target, skip):
        meaning = docs.get(key) or _FALLBACK_OF.get(f"{name}.{key}") or FALLBACK.get(key, "")
        allowed = (str(ranges[key]) if key in ranges else
                   "one of " + ", ".join(f'"{c}"' for c in choices[key]) if key in choices else "")
        rows.append(Key(key, type_text(annotation), default, allowed, meaning))
    return rows


def kinds(table: str) -> dict[str, object]:
    """``{kind: target}`` of a table that has kinds (mesh, law, closure, flow, bc,
    flow.pressure); ``bc`` is keyed by ``type``."""
    from nonlocal_fem import coupled
    return {"mesh": tables.MESH_BUILDERS, "law": tables.LAWS, "closure": tables.CLOSURES,
            "flow": {**tables.FLOWS, "anti-plane": coupled.AntiPlaneProblem}, "bc": tables.BCS,
            "flow.pressure": {"uniform": coupled.UniformPressure,
                              "hydrostatic": coupled.HydrostaticPressure}}.get(table, {})


def _anti_plane_keys() -> list[Key]:
    from nonlocal_fem import coupled
    docs = doc_fields(coupled.AntiPlaneProblem)
    return [
        Key("body_force", "float", 0.0, str(tables.BODY_FORCE), docs["body_force"].split(":")[0]),
        Key("walls", "list of str", [], "boundary names",
            "no-slip walls (velocity 0); at least one is needed to hold a body force"),
        Key("wall_velocity", "table", {}, f"{{name = {tables.VELOCITY}}}",
            "moving walls and their velocity along z [m/s] (added to walls)"),
        Key("free_surfaces", "list of str", [], "boundary names",
            "stress-free surfaces (the hydrostatic level is their highest point)"),
        Key("pressure", "float or table", 1000.0, f"{tables.PRESSURE}, or a [flow.pressure] table",
            "confining pressure [Pa]: a number (uniform) or a [flow.pressure] table"),
        Key("local", "bool", False, "true or false", docs["local"]),
    ]


def keys(table: str, kind: str | None = None) -> list[Key]:
    """The keys a case table accepts (for a table with kinds, those of ``kind``; ``kind``
    itself not included). [[bc]]: ``kind`` is the condition's ``type``."""
    from nonlocal_fem import coupled
    from nonlocal_fem.fem.solve import SolverOptions
    from nonlocal_fem.model.rheology import Grain
    if table == "material":
        return parameters(Grain)
    if table == "solver":
        if kind == "anti-plane":
            return parameters(coupled.CoupledOptions) + [Key(
                "mesh_sequence", "list of numbers", [], "decreasing numbers in (1, 100]",
                "solve on meshes that many times coarser first (a rectangle's cells "
                "divided, a gmsh .geo script's element sizes multiplied)")]
        return parameters(SolverOptions)
    if table == "output":
        return [Key(k, "bool", v, "true or false", tables.OUTPUT_MEANING[k])
                for k, v in tables.OUTPUT_KEYS.items()]
    if table == "params":
        return [Key("from", "str", REQUIRED, "a file name",
                    "a calibration (the params.toml of `nonlocal-fem calibrate`) whose "
                    "[material], [law] and [closure] the case takes, relative to the case file")]
    if table == "flow" and kind == "anti-plane":
        return _anti_plane_keys()
    registry = kinds(table)
    if kind not in registry:
        raise KeyError(f"[{table}] has no kind {kind!r}")
    rows = parameters(registry[kind])
    if table == "closure":
        rows.append(Key("c", "float", 1.0 / 24.0, str(tables.WINDOW),
                        "window factor of eq. 4 (1/24: the paper's square window; 1/32: a disc)"))
        if kind == "profile":
            rows.append(Key("path", "str", "", "a CSV file",
                            "CSV file with columns s, ell [m] (instead of s and ell), relative "
                            "to the case file"))
    if table == "flow":
        rows = [r for r in rows if r.name != "radial"] if kind != "uniform" else rows
        rows.append(Key("wall_velocity", "float", 0.0, str(tables.VELOCITY),
                        "velocity at the first boundary, from which the velocity profile is "
                        "integrated [m/s]"))
    return rows


def toml_value(value) -> str:
    """A value written as TOML (strings quoted, booleans lower case, inline tables)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + "}"
    if isinstance(value, float):
        return repr(value) if value == value and abs(value) != float("inf") else \
            ("nan" if value != value else ("inf" if value > 0 else "-inf"))
    return str(value)


# --- templates -------------------------------------------------------------------------

TEMPLATES = {
    "plane-shear": ("plane_shear.toml", "plane shear between two walls at a uniform stress "
                    "ratio, no gravity (1D)"),
    "poiseuille": ("poiseuille.toml", "Poiseuille flow between rough walls driven by a body "
                   "force, the paper's Fig. 3 (1D)"),
    "incline": ("incline.toml", "a layer flowing down an incline, free surface on top (1D)"),
    "annular": ("annular.toml", "annular (cylindrical Couette) shear, axisymmetric; the "
                "coordinate is the radius (1D)"),
    "uniform": ("plane_shear.toml", "a given stress field, here uniform (1D; in Python, "
                "StressField takes functions of x)"),
    "anti-plane": ("duct.toml", "a duct driven by a body force: momentum balance coupled "
                   "to eq. 4 on a 2D cross-section (the stress is not known beforehand)"),
    "chute": ("chute.toml", "an open channel with a free surface and hydrostatic pressure: "
              "the coupled anti-plane problem (2D cross-section)"),
}
"""``{kind: (example it starts from, description)}`` of ``nonlocal-fem new KIND``."""

# the 2D templates mesh a rectangle (a gmsh mesh is one [mesh] table away), so that a
# template checks wherever it is written
_RECTANGLES = {
    "anti-plane": ({"kind": "rectangle", "Lx": 0.02, "H": 0.02, "nx": 40, "ny": 40,
                    "diagonal": "crossed"}, ["bottom", "right", "top", "left"], []),
    "chute": ({"kind": "rectangle", "Lx": 0.04, "H": 0.02, "nx": 80, "ny": 40,
               "diagonal": "crossed"}, ["bottom", "left", "right"], ["top"]),
}


def _example_data(kind: str) -> dict:
    data = tomllib.loads((tables.EXAMPLES / TEMPLATES[kind][0]).read_text())
    if kind == "uniform":
        data["flow"] = {"kind": "uniform", "mu": data["flow"]["mu"], "P": data["flow"]["P"]}
    if kind in _RECTANGLES:
        mesh, walls, free = _RECTANGLES[kind]
        data["mesh"] = dict(mesh)
        data["flow"]["walls"], data["flow"]["free_surfaces"] = walls, free
        if not free:
            data["flow"].pop("free_surfaces", None)
        bcs = [b for b in data.get("bc", []) if b["where"] in walls + free]
        data["bc"] = [dict(b, where=w) for b, w in zip(bcs, walls + free)] if not free else \
            [{"where": w, "type": "flux", "value": 0.0} for w in free]
    return data


def _comment(text: str, width: int = 88) -> list[str]:
    return textwrap.wrap(text, width, initial_indent="# ", subsequent_indent="#   ",
                         break_on_hyphens=False)


def _key_lines(k: Key, given: dict) -> list[str]:
    what = k.meaning.rstrip(".") or k.name
    allowed = f"; allowed: {k.allowed}" if k.allowed else (f"; {k.type}" if k.type else "")
    if k.default is REQUIRED:
        status = "; required"
    elif k.default is None:
        status = "; default: not set"
    else:
        status = f"; default: {toml_value(k.default)}"
    lines = _comment(f"{k.name}: {what}{allowed}{status}")
    if isinstance(given.get(k.name), dict) and k.type != "table":
        lines.append(f"#   (here: the [flow.{k.name}] table below)")
    elif k.name in given:
        lines.append(f"{k.name} = {toml_value(given[k.name])}")
    elif k.default is None:
        lines.append(f"# {k.name} = ...")
    elif k.default is not REQUIRED:
        lines.append(f"# {k.name} = {toml_value(k.default)}")
    return lines


def _block(header: str, rows: list[Key], given: dict, kind: str | None = None,
           choices=(), kind_key: str = "kind") -> list[str]:
    """A table of the template: its header, its kind, then every key of ``rows``."""
    out = [f"[[{header}]]" if header == "bc" else f"[{header}]"]
    if kind is not None:
        out += _comment(f"{kind_key}: one of {', '.join(toml_value(c) for c in choices)} "
                        "(the keys below are this one's)")
        out.append(f"{kind_key} = {toml_value(kind)}")
    for k in rows:
        out += _key_lines(k, given)
    return out


def _kind_block(table: str, given: dict, kind_key: str = "kind") -> list[str]:
    kind = given[kind_key]
    choices = [k for k in kinds(table) if table != "flow" or k != "anti-plane"
               or kind == "anti-plane"]
    return _block(table, keys(table, kind), given, kind, choices, kind_key)


def template(kind: str) -> str:
    """The commented case file of ``nonlocal-fem new KIND`` (a kind of :data:`TEMPLATES`):
    every key of every table with its meaning, unit, allowed values and default; keys
    left at their default are commented out. It passes ``nonlocal-fem check`` as written."""
    if kind not in TEMPLATES:
        raise KeyError(kind)
    data = _example_data(kind)
    flow = dict(data["flow"])
    coupled = flow["kind"] == "anti-plane"
    lines = [*_comment(f"Case file, kind {kind}: {TEMPLATES[kind][1]}."),
             f"# Written by `nonlocal-fem new {kind}`. All values SI. Each key is described above",
             "# it (meaning [unit]; allowed values; default); a commented-out key takes its default.",
             "# `nonlocal-fem check FILE` checks the case, `nonlocal-fem solve FILE --out DIR` solves",
             "# it; every table is described in the documentation (Case-file reference).",
             "",
             "# To take [material], [law] and [closure] from a calibration (the params.toml of",
             "# `nonlocal-fem calibrate`), delete those three tables and write:",
             "# [params]",
             '# from = "params.toml"     # relative to this file', ""]
    lines += _kind_block("mesh", data["mesh"]) + [""]
    lines += _block("material", keys("material"), data.get("material", {})) + [""]
    lines += _kind_block("law", data["law"]) + [""]
    lines += _kind_block("closure", data["closure"]) + [""]
    lines += _block("flow", keys("flow", flow["kind"]), flow, flow["kind"],
                    [k for k in kinds("flow") if k != "anti-plane" or coupled]) + [""]
    if isinstance(flow.get("pressure"), dict):
        lines += _kind_block("flow.pressure", flow["pressure"]) + [""]
    for i, bc in enumerate(data.get("bc", [])):
        if i == 0:
            lines += _comment("boundary conditions of eq. 4, one [[bc]] block per boundary "
                              "(boundaries without one have zero flux)")
        lines += _kind_block("bc", bc, kind_key="type") + [""]
    lines += _comment("numerical options (all optional)")
    lines += _block("solver", keys("solver", "anti-plane" if coupled else None),
                    data.get("solver", {})) + [""]
    lines += _block("output", keys("output"), data.get("output", {}))
    return "\n".join(lines) + "\n"
