"""The case-file reference, generated from the schema at build time.

``nonlocal_fem.app.case`` reads each TOML table into a dataclass or a builder function
whose parameters are the table's keys (the Python signatures are the one source of
defaults). This extension introspects those targets (``case.TABLES``, the ``kind``
registries ``LAWS``, ``CLOSURES``, ``FLOWS``, ``BCS``, the mesh builders, the solver
options) and writes ``user-guide/case-reference.md`` before Sphinx reads the sources:
names, types, defaults and the descriptions of the Google-style ``Attributes:`` /
``Args:`` sections. A table that the generator does not know yet is still listed (with
the case module's own description), so a new table cannot go missing silently.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
import textwrap
import typing
from pathlib import Path

OUT = "user-guide/case-reference.md"
_MISSING = object()

# Descriptions for parameters whose function has no ``Args:`` section (the mesh
# builders); a docstring description, where there is one, wins.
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


def _doc_fields(obj) -> dict[str, str]:
    """{name: description} from the ``Attributes:`` or ``Args:`` section of a docstring."""
    doc = inspect.getdoc(obj) or ""
    out: dict[str, str] = {}
    section = False
    current = None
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


def _summary(obj) -> str:
    doc = inspect.getdoc(obj) or ""
    para = doc.split("\n\n")[0]
    return " ".join(para.split())


def _type_text(annotation) -> str:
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


def _default_text(value) -> str:
    if value is _MISSING:
        return "*required*"
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, str):
        return f'`"{value}"`'
    if value is None:
        return "not set"
    if isinstance(value, dict) and not value:
        return "`{}`"
    if isinstance(value, float):
        return f"`{value:.6g}`"
    return f"`{value!r}`"


def parameters(target, skip=("comm",)) -> list[tuple[str, str, str, str]]:
    """[(key, type, default, description)] of a dataclass's init fields or a function's
    parameters."""
    docs = _doc_fields(target)
    rows = []
    if dataclasses.is_dataclass(target):
        try:
            hints = typing.get_type_hints(target)
        except Exception:  # an annotation that cannot be evaluated: keep its text
            hints = {}
        for f in dataclasses.fields(target):
            if not f.init or f.name in skip:
                continue
            if f.default is not dataclasses.MISSING:
                default = f.default
            elif f.default_factory is not dataclasses.MISSING:
                default = f.default_factory()
            else:
                default = _MISSING
            rows.append((f.name, _type_text(hints.get(f.name, f.type)), _default_text(default),
                         docs.get(f.name, "") or FALLBACK.get(f.name, "")))
    else:
        for name, p in inspect.signature(target).parameters.items():
            if name in skip:
                continue
            default = _MISSING if p.default is inspect.Parameter.empty else p.default
            rows.append((name, _type_text(p.annotation), _default_text(default), docs.get(name, "") or FALLBACK.get(name, "")))
    return rows


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def table(rows, kind: str | None = None) -> str:
    lines = ["| key | type | default | meaning |", "|---|---|---|---|"]
    if kind is not None:
        lines.append(f'| `kind` | str | *required* | `"{kind}"` |')
    for key, typ, default, desc in rows:
        lines.append(f"| `{key}` | {_cell(typ)} | {_cell(default)} | {_cell(desc)} |")
    return "\n".join(lines)


def _qualname(obj) -> str:
    return f"{obj.__module__}.{obj.__qualname__}"


def _kinds(title: str, table_name: str, registry: dict, skip=("comm",), note: str = "") -> list[str]:
    out = [f"## `[{table_name}]`: {title}", ""]
    if note:
        out += [note, ""]
    out += [f"`kind` is one of: {', '.join(f'`{k}`' for k in registry)}.", ""]
    for kind, target in registry.items():
        out += [f"### `kind = \"{kind}\"`", "",
                f"{_summary(target)} ({{py:obj}}`{_qualname(target)}`)", "",
                table(parameters(target, skip), kind), ""]
    return out


def _layout(case) -> str:
    doc = inspect.getdoc(case) or ""
    return doc.split("Layout", 1)[-1].split("::", 1)[-1] if "Layout" in doc else doc


def render() -> str:
    from nonlocal_fem.app import case
    from nonlocal_fem import coupled
    from nonlocal_fem.fem.solve import SolverOptions
    from nonlocal_fem.model.rheology import Grain

    lines = [
        "# Case-file reference",
        "",
        "```{note}",
        "This page is generated from the code when the documentation is built "
        "(`docs/_ext/casedoc.py` introspects `nonlocal_fem.app.case`): every key below is a "
        "parameter of the class or function that the table feeds, with its type, default and "
        "the description of its docstring. It cannot fall out of date with the code.",
        "```",
        "",
        "A case is a TOML file, SI units throughout. Unknown tables or keys, wrong types "
        "and bad values are reported with the table, the key, the value and what is allowed, "
        "before any mesh is built. Relative paths are relative to the case file. The "
        "overview in the code ({py:mod}`nonlocal_fem.app.case`):",
        "",
        "```text",
        textwrap.dedent(_layout(case)).strip("\n"),
        "```",
        "",
        f"Tables: {', '.join(f'`[[{t}]]`' if t == 'bc' else f'`[{t}]`' for t in case.TABLES)}.",
        "",
    ]
    known = set()

    builders = case._mesh_builders()
    lines += _kinds("the mesh", "mesh", builders,
                    note="Built by one of the mesh builders of {py:mod}`nonlocal_fem.fem.mesh`; "
                         "a `path` is relative to the case file.")
    known.add("mesh")

    lines += ["## `[material]`: the grains", "",
              f"{_summary(Grain)} ({{py:obj}}`{_qualname(Grain)}`)", "",
              table(parameters(Grain)), ""]
    known.add("material")

    lines += _kinds("the local law mu(I)", "law", case.LAWS,
                    note="Optional; default `kind = \"linear\"` with the defaults below.")
    known.add("law")

    lines += _kinds("the cluster-size closure", "closure", case.CLOSURES,
                    note="Optional; default `kind = \"cluster\"`. Every kind also takes `c`, "
                         "the window factor of eq. 4 (default `1/24`, square window; `1/32` for "
                         "a disc). `kind = \"profile\"` takes `path`, a CSV file with columns "
                         "`s` and `ell` (in m), instead of the arrays `s` and `ell`.")
    known.add("closure")

    lines += _kinds("the stress field (decoupled problems)", "flow", case.FLOWS,
                    note="Every decoupled kind also takes `wall_velocity` [m/s], the velocity "
                         "at the first boundary, from which the velocity profile is "
                         "integrated (default 0). `kind = \"uniform\"` takes numbers for `mu` "
                         "and `P`.")
    lines += ["### `kind = \"anti-plane\"` (coupled problems)", "",
              f"{_summary(coupled.AntiPlaneProblem)} "
              f"({{py:obj}}`{_qualname(coupled.AntiPlaneProblem)}`): the stress is not known "
              "beforehand; the momentum balance is solved with eq. 4 on a 2D cross-section.",
              "",
              "In the case file, `walls` is a list of boundary names (no slip), "
              "`wall_velocity` a table `{name = m/s}` of moving walls (added to `walls`), "
              "`free_surfaces` a list of names, `pressure` a number [Pa] or a table "
              "`[flow.pressure]` (below), `local` a boolean. The fields of the problem:", "",
              table(parameters(coupled.AntiPlaneProblem, skip=("domain", "model", "bcs")),
                    "anti-plane"), ""]
    pressures = {"uniform": coupled.UniformPressure, "hydrostatic": coupled.HydrostaticPressure}
    for kind, target in pressures.items():
        lines += [f"#### `[flow.pressure] kind = \"{kind}\"`", "",
                  f"{_summary(target)} ({{py:obj}}`{_qualname(target)}`)", "",
                  table(parameters(target), kind), ""]
    known.add("flow")

    lines += ["## `[[bc]]`: boundary conditions of eq. 4 (repeatable)", "",
              "An array of tables, one per condition. `where` names a boundary (a side of "
              "an interval or rectangle, a gmsh physical name) or gives its tag; boundaries "
              "without a condition have zero flux. `type` is one of "
              f"{', '.join(f'`{k}`' for k in case.BCS)}.", ""]
    for kind, target in case.BCS.items():
        lines += [f"### `type = \"{kind}\"`", "",
                  f"{_summary(target)} ({{py:obj}}`{_qualname(target)}`)", "",
                  table(parameters(target)).replace("| key |", "| key |"), ""]
    known.add("bc")

    lines += ["## `[solver]`: numerical options", "",
              "Decoupled problems: the fields of {py:obj}`nonlocal_fem.fem.solve.SolverOptions`.", "",
              table(parameters(SolverOptions)), "",
              "Coupled (`anti-plane`) problems: the fields of "
              "{py:obj}`nonlocal_fem.coupled.problem.CoupledOptions`, and `mesh_sequence`, a list of "
              "decreasing coarsening factors > 1 (e.g. `[4, 2]`): the problem is solved on "
              "meshes that many times coarser first (a rectangle's cells divided, a gmsh "
              "`.geo` script's element sizes multiplied; {py:func}`nonlocal_fem.coupled.solver.solve_sequence`).",
              "", table(parameters(coupled.CoupledOptions)), ""]
    known.add("solver")

    lines += ["## `[output]`: what is written", "",
              "| key | type | default | meaning |", "|---|---|---|---|"]
    meaning = {"vtx": "write `fields.bp` (VTX, for ParaView)",
               "figure": "write a figure (`profile.png` in 1D, a map in 2D)"}
    for key, default in case.OUTPUT_KEYS.items():
        lines.append(f"| `{key}` | bool | {_default_text(default)} | {meaning.get(key, '')} |")
    lines.append("")
    known.add("output")

    for t in case.TABLES:
        if t not in known:
            lines += [f"## `[{t}]`", "",
                      "A table that this generator does not describe in detail yet; see "
                      "the overview above and {py:mod}`nonlocal_fem.app.case`.", ""]
    return "\n".join(lines)


def write(srcdir: Path) -> Path:
    path = Path(srcdir) / OUT
    text = render()
    if not path.exists() or path.read_text() != text:  # unchanged: no rebuild
        path.write_text(text)
    return path


def _config_inited(app, config):
    write(Path(app.srcdir))


def setup(app):
    app.connect("config-inited", _config_inited)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
