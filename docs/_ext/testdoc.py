"""The list of test modules and what each checks, generated at build time.

Reads the first paragraph of each test module's docstring (``tests/**/test_*.py``,
parsed with :mod:`ast`, nothing imported) and writes ``_generated/tests.md``, which
``verification.md`` includes: a new or renamed test module shows up by itself.
"""

from __future__ import annotations

import ast
from pathlib import Path

OUT = "_generated/tests.md"


def render(root: Path) -> str:
    lines = ["| module | what it checks |", "|---|---|"]
    for path in sorted((root / "tests").rglob("test_*.py")):
        try:
            doc = ast.get_docstring(ast.parse(path.read_text())) or ""
        except SyntaxError:
            doc = ""
        first = " ".join(doc.split("\n\n")[0].split()).replace("|", "\\|")
        lines.append(f"| `{path.relative_to(root).as_posix()}` | {first} |")
    return "\n".join(lines) + "\n"


def write(srcdir: Path) -> Path:
    path = Path(srcdir) / OUT
    path.parent.mkdir(exist_ok=True)
    text = render(Path(srcdir).parent)
    if not path.exists() or path.read_text() != text:
        path.write_text(text)
    return path


def setup(app):
    app.connect("config-inited", lambda app, config: write(Path(app.srcdir)))
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
