"""The documentation builds without a warning, and the README is short and works as written.

The site is built in the fast mode (``docs/build.sh --fast``: the demos rendered without
executing them, which ``tests/app/test_demos.py`` does) into a temporary directory, with
Sphinx's ``-W --keep-going``: any warning fails the build. The README's case file is
``examples/poiseuille.toml``, its Python example and its ``solve`` command run."""

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"


def _blocks(lang: str) -> list[str]:
    return [b for l, b in re.findall(r"```(\w*)\n(.*?)```", README.read_text(), re.S) if l == lang]


def test_docs_build_without_warnings(tmp_path):
    for module in ("sphinx", "myst_nb", "sphinx_book_theme", "sphinx_copybutton"):
        pytest.importorskip(module, reason="the documentation packages are not installed")
    env = dict(os.environ, DOCS_PYTHON=sys.executable)
    proc = subprocess.run(["bash", str(ROOT / "docs" / "build.sh"), "--fast", "--out", str(tmp_path)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"docs build failed (warnings are errors):\n{log[-6000:]}"
    assert "WARNING" not in log and "ERROR" not in log, log[-6000:]
    html = tmp_path / "html"
    for page in ("index", "theory", "api", "verification", "benchmarks", "design-notes",
                 "user-guide/case-reference", "user-guide/custom-mesh", "demos/nonlocal_solver"):
        assert (html / f"{page}.html").is_file(), f"{page}.html was not built"
    reference = (html / "user-guide" / "case-reference.html").read_text()
    for key in ("mu0", "ell_max", "mesh_sequence", "size_factor", "I_reg", "surface_pressure"):
        assert key in reference, f"the generated case-file reference does not list {key!r}"


def test_readme_is_short():
    size = len(README.read_bytes())
    assert size <= 10_500, f"README.md is {size} bytes; keep it under ~10 KB (the rest goes to docs/)"


def test_readme_case_file_is_the_example():
    (case,) = _blocks("toml")
    example = tomllib.loads((ROOT / "examples" / "poiseuille.toml").read_text())
    example["flow"].pop("wall_velocity", None)  # its default, left out of the README
    assert tomllib.loads(case) == example


def test_readme_python_example_runs():
    (code,) = _blocks("python")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "Newton iterations" in proc.stdout


def test_readme_solve_command_runs(tmp_path):
    exe = Path(sys.executable).parent / "nonlocal-fem"
    if not exe.exists():
        pytest.skip("nonlocal-fem is not installed next to this Python")
    cmd = [l.strip() for b in _blocks("") for l in b.splitlines()
           if l.strip().startswith("nonlocal-fem solve examples/poiseuille.toml")]
    assert cmd, "the README no longer shows the solve command"
    args = cmd[0].split()[1:]
    args[args.index("--out") + 1] = str(tmp_path / "pois")
    proc = subprocess.run([str(exe), *args], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert (tmp_path / "pois" / "profile.csv").is_file()


def test_api_page_lists_every_public_module():
    """docs/api.md has one automodule per public module (a new or moved module needs a
    line there, or the API reference silently misses it)."""
    listed = set(re.findall(r"automodule:: ([\w.]+)", (ROOT / "docs" / "api.md").read_text()))
    modules = set()
    for package in ("nonlocal_fem", "dem_reference"):
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            if len(parts) > 1 and not any(p.startswith("_") for p in parts):
                modules.add(".".join(parts))
    missing, stale = sorted(modules - listed), sorted(listed - modules)
    assert not missing and not stale, (f"docs/api.md: add {missing}, remove {stale}")
