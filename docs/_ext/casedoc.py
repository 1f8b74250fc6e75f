"""The case-file reference, generated from the schema at build time.

``nonlocal_fem.app.case`` reads each TOML table into a dataclass or a builder function
whose parameters are the table's keys (the Python signatures are the one source of
defaults), and checks the numbers against its ranges. :mod:`nonlocal_fem.app.schema`
reads those sources into rows (key, type, default, allowed values, meaning: the
``Attributes:`` / ``Args:`` sections of the docstrings); this extension writes them as
``user-guide/case-reference.md`` before Sphinx reads the sources. The templates of
``nonlocal-fem new`` come from the same rows. A table that the generator does not know
yet is still listed, so a new table cannot go missing silently.
"""

from __future__ import annotations

import inspect
import textwrap
from pathlib import Path

OUT = "user-guide/case-reference.md"


def _default_text(value) -> str:
    from nonlocal_fem.app.schema import REQUIRED
    if value is REQUIRED:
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


def _rows(keys) -> list[tuple[str, str, str, str, str]]:
    """(key, type, default, allowed, meaning) of schema Keys."""
    return [(k.name, k.type, _default_text(k.default), k.allowed, k.meaning) for k in keys]


def _summary(obj) -> str:
    doc = inspect.getdoc(obj) or ""
    return " ".join(doc.split("\n\n")[0].split())


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def table(rows, kind: str | None = None) -> str:
    lines = ["| key | type | default | allowed | meaning |", "|---|---|---|---|---|"]
    if kind is not None:
        lines.append(f'| `kind` | str | *required* | `"{kind}"` | |')
    for key, typ, default, allowed, desc in rows:
        lines.append(f"| `{key}` | {_cell(typ)} | {_cell(default)} | {_cell(allowed)} | "
                     f"{_cell(desc)} |")
    return "\n".join(lines)


def _qualname(obj) -> str:
    return f"{obj.__module__}.{obj.__qualname__}"


def _kinds(title: str, table_name: str, registry: dict, note: str = "") -> list[str]:
    """A table with kinds: each kind's keys as the case module takes them
    (:func:`nonlocal_fem.app.schema.keys`)."""
    from nonlocal_fem.app.schema import keys
    out = [f"## `[{table_name}]`: {title}", ""]
    if note:
        out += [note, ""]
    out += [f"`kind` is one of: {', '.join(f'`{k}`' for k in registry)}.", ""]
    for kind, target in registry.items():
        out += [f"### `kind = \"{kind}\"`", "",
                f"{_summary(target)} ({{py:obj}}`{_qualname(target)}`)", "",
                table(_rows(keys(table_name, kind)), kind), ""]
    return out


def _layout(case) -> str:
    doc = inspect.getdoc(case) or ""
    return doc.split("Layout", 1)[-1].split("::", 1)[-1] if "Layout" in doc else doc


def render() -> str:
    """The page: the overview of the case module, then every table."""
    from nonlocal_fem.app import case

    lines = [
        "# Case-file reference",
        "",
        "```{note}",
        "This page is generated from the code when the documentation is built "
        "(`docs/_ext/casedoc.py` reads {py:mod}`nonlocal_fem.app.schema`, the schema that "
        "validates a case, checks the keys of `--set` and writes the templates of "
        "`nonlocal-fem new`): every key below is a parameter of the class or function that "
        "the table feeds, with its type, default, range and the description of its "
        "docstring. It cannot fall out of date with the code.",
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
    lines += _model_tables(known)
    lines += _flow_tables(known)
    lines += _numerics_tables(known)
    for t in case.TABLES:
        if t not in known:
            lines += [f"## `[{t}]`", "",
                      "A table that this generator does not describe in detail yet; see "
                      "the overview above and {py:mod}`nonlocal_fem.app.case`.", ""]
    return "\n".join(lines)


def _model_tables(known: set) -> list[str]:
    """[params], [mesh], [material], [law], [closure]."""
    from nonlocal_fem.app import case
    from nonlocal_fem.app.schema import keys, kinds
    from nonlocal_fem.model.rheology import Grain
    lines = []

    lines += ["## `[params]`: parameters from a calibration", "",
              "Optional. `from` names the `params.toml` that `nonlocal-fem calibrate` writes "
              "(relative to the case file); the case takes its `[material]`, `[law]` and "
              "`[closure]` (its other tables are ignored). A key set both in the case and in "
              "that file with different values is an error naming both; the case may add keys "
              "the file does not set (e.g. `[closure] ell_max`); `--set` overrides both.", "",
              table(_rows(keys("params"))), ""]
    known.add("params")

    lines += _kinds("the mesh", "mesh", kinds("mesh"),
                    note="Built by one of the mesh builders of {py:mod}`nonlocal_fem.fem.mesh`; "
                         "a `path` is relative to the case file.")
    known.add("mesh")

    lines += ["## `[material]`: the grains", "",
              f"{_summary(Grain)} ({{py:obj}}`{_qualname(Grain)}`)", "",
              table(_rows(keys("material"))), ""]
    known.add("material")

    lines += _kinds("the local law mu(I)", "law", case.LAWS,
                    note="Optional; default `kind = \"linear\"` with the defaults below.")
    known.add("law")

    lines += _kinds("the cluster-size closure", "closure", case.CLOSURES,
                    note="Optional; default `kind = \"cluster\"`. Every kind also takes `c`, "
                         "the window factor of eq. 4. `kind = \"profile\"` takes `path`, a CSV "
                         "file with columns `s` and `ell` (in m), instead of the arrays.")
    known.add("closure")
    return lines


def _flow_tables(known: set) -> list[str]:
    """[flow] (decoupled and anti-plane), [flow.pressure], [[bc]]."""
    from nonlocal_fem import coupled
    from nonlocal_fem.app import case
    from nonlocal_fem.app.schema import keys, kinds
    lines = []

    lines += _kinds("the stress field (decoupled problems)", "flow", case.FLOWS,
                    note="Every decoupled kind also takes `wall_velocity` [m/s], the velocity "
                         "at the first boundary, from which the velocity profile is "
                         "integrated. `kind = \"uniform\"` takes numbers for `mu` and `P`.")
    lines += ["### `kind = \"anti-plane\"` (coupled problems)", "",
              f"{_summary(coupled.AntiPlaneProblem)} "
              f"({{py:obj}}`{_qualname(coupled.AntiPlaneProblem)}`): the stress is not known "
              "beforehand; the momentum balance is solved with eq. 4 on a 2D cross-section.",
              "", table(_rows(keys("flow", "anti-plane")), "anti-plane"), ""]
    for kind, target in kinds("flow.pressure").items():
        lines += [f"#### `[flow.pressure] kind = \"{kind}\"`", "",
                  f"{_summary(target)} ({{py:obj}}`{_qualname(target)}`)", "",
                  table(_rows(keys("flow.pressure", kind)), kind), ""]
    known.add("flow")

    lines += ["## `[[bc]]`: boundary conditions of eq. 4 (repeatable)", "",
              "An array of tables, one per condition. `where` names a boundary (a side of "
              "an interval or rectangle, a gmsh physical name) or gives its tag; boundaries "
              "without a condition have zero flux. `type` is one of "
              f"{', '.join(f'`{k}`' for k in case.BCS)}.", ""]
    for kind, target in case.BCS.items():
        lines += [f"### `type = \"{kind}\"`", "",
                  f"{_summary(target)} ({{py:obj}}`{_qualname(target)}`)", "",
                  table(_rows(keys("bc", kind))), ""]
    known.add("bc")
    return lines


def _numerics_tables(known: set) -> list[str]:
    """[solver], [output]."""
    from nonlocal_fem.app.schema import keys
    lines = []

    lines += ["## `[solver]`: numerical options", "",
              "Decoupled problems: the fields of {py:obj}`nonlocal_fem.fem.solve.SolverOptions`.", "",
              table(_rows(keys("solver"))), "",
              "Coupled (`anti-plane`) problems: the fields of "
              "{py:obj}`nonlocal_fem.coupled.problem.CoupledOptions`, and `mesh_sequence` "
              "(mesh sequencing, {py:func}`nonlocal_fem.coupled.solver.solve_sequence`).",
              "", table(_rows(keys("solver", "anti-plane"))), ""]
    known.add("solver")

    lines += ["## `[output]`: what is written", "", table(_rows(keys("output"))), ""]
    known.add("output")
    return lines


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
