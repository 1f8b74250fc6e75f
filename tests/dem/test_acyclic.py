"""``dem_reference.params`` no longer imports ``dem_reference.engines``: the sibling-cycle
contract of pyproject.toml holds for ``dem_reference`` without an ignored import, and
would catch the old import coming back."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

pytest.importorskip("importlinter")

ROOT = Path(__file__).resolve().parents[2]


def _acyclic_contract() -> dict:
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    (c,) = [c for c in cfg["contracts"] if c["type"] == "acyclic_siblings"]
    return c


def test_no_ignored_dem_reference_import_in_the_cycle_contract():
    c = _acyclic_contract()
    assert "dem_reference" in c["ancestors"]
    assert not [i for i in c.get("ignored_imports", []) if "dem_reference" in i]


def _lint(root: Path) -> subprocess.CompletedProcess:
    code = "from importlinter.cli import lint_imports_command; lint_imports_command()"
    return subprocess.run([sys.executable, "-c", code, "pyproject.toml", "--no-cache"], cwd=root,
                          env={**os.environ, "PYTHONPATH": str(root)}, capture_output=True, text=True,
                          timeout=300)


def test_the_contract_holds_and_catches_params_importing_engines(tmp_path):
    shutil.copytree(ROOT / "dem_reference", tmp_path / "dem_reference",
                    ignore=shutil.ignore_patterns("__pycache__", "data"))
    (tmp_path / "pyproject.toml").write_text(
        '[tool.importlinter]\nroot_packages = ["dem_reference"]\n\n'
        '[[tool.importlinter.contracts]]\nname = "dem_reference acyclic"\n'
        'type = "acyclic_siblings"\nancestors = ["dem_reference"]\n')
    r = _lint(tmp_path)
    assert r.returncode == 0 and "1 kept, 0 broken" in r.stdout, r.stdout + r.stderr
    params = tmp_path / "dem_reference" / "params.py"
    params.write_text(params.read_text() + "\n\ndef _injected():\n    from dem_reference.engines import ENGINES  # noqa\n")
    r = _lint(tmp_path)
    assert r.returncode != 0 and "BROKEN" in r.stdout, r.stdout + r.stderr
