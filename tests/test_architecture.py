"""The one-way dependencies of ``[tool.importlinter]`` in pyproject.toml hold, and the
contracts would catch a reverse import (a copy of the packages with one injected).

Contracts: the layers of ``nonlocal_fem`` (app > calibration > coupled > fem > reference
> model > base modules: a layer imports only lower ones), ``dem_reference`` never
importing ``nonlocal_fem``, and no import cycle between sibling modules or packages.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("importlinter")

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("nonlocal_fem", "dem_reference")


def lint(root: Path) -> subprocess.CompletedProcess:
    """``lint-imports`` on the packages under ``root`` with its pyproject.toml."""
    env = {**os.environ, "PYTHONPATH": str(root)}
    code = "import sys; from importlinter.cli import lint_imports_command; lint_imports_command()"
    return subprocess.run([sys.executable, "-c", code, "pyproject.toml", "--no-cache"],
                          cwd=root, env=env, capture_output=True, text=True, timeout=300)


def test_import_contracts_are_kept():
    r = lint(ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "3 kept, 0 broken" in r.stdout, r.stdout


@pytest.fixture(scope="module")
def copy(tmp_path_factory) -> Path:
    """The packages' sources (no data) and pyproject.toml in a temporary directory."""
    root = tmp_path_factory.mktemp("layout")
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, root / pkg,
                        ignore=shutil.ignore_patterns("__pycache__", "data", "examples"))
    shutil.copy2(ROOT / "pyproject.toml", root / "pyproject.toml")
    return root


@pytest.mark.parametrize("module, line, contract", [
    ("nonlocal_fem/model/rheology.py", "from nonlocal_fem.app import case",
     "nonlocal_fem layers"),
    ("nonlocal_fem/io.py", "import nonlocal_fem.fem.mesh", "nonlocal_fem layers"),
    ("dem_reference/measure.py", "import nonlocal_fem.io", "dem_reference stands alone"),
    ("nonlocal_fem/fem/mesh.py", "import nonlocal_fem.fem.solve", "no import cycle"),
    ("nonlocal_fem/app/schema.py", "from nonlocal_fem.app import case", "no import cycle"),
], ids=["model->app", "base->fem", "dem_reference->nonlocal_fem", "cycle", "app cycle"])
def test_a_reverse_import_breaks_a_contract(copy, module, line, contract):
    path = copy / module
    original = path.read_text()
    try:
        path.write_text(original + f"\n\ndef _injected():\n    {line}  # noqa\n")
        r = lint(copy)
    finally:
        path.write_text(original)
    assert r.returncode != 0, r.stdout
    assert ", 0 broken" not in r.stdout, r.stdout
    assert contract in r.stdout.split("Broken contracts")[1], r.stdout
