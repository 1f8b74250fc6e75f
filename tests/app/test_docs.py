"""The documentation builds without a warning, and the README is short and works as written.

The site is built in the fast mode (``docs/build.sh --fast``: the demos rendered without
executing them, which ``tests/app/test_demos.py`` does) into a temporary directory, with
Sphinx's ``-W --keep-going``: any warning fails the build. The README's case file is
``examples/poiseuille.toml``, its Python example runs, and every shell command in it runs
as written (the long ones: their make target or their flags checked)."""

import os
import re
import subprocess
import sys
import tomllib
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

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
    broken = _broken_internal_links(html)
    assert not broken, f"links of the built site that lead nowhere: {broken[:20]}"


class _Anchors(HTMLParser):
    """The ids of a page and the href/src of its elements."""

    def __init__(self):
        super().__init__()
        self.ids, self.links = set(), []

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if attrs.get("id"):
            self.ids.add(attrs["id"])
        for k in ("href", "src"):
            if attrs.get(k):
                self.links.append(attrs[k])


def _broken_internal_links(html: Path) -> list[str]:
    """Every relative link of every page (the API's source pages too) to a file that exists
    and, with a #fragment, to an id on that page (Sphinx's linkcheck needs the network; the
    internal references are checked here)."""
    pages = {}
    for f in html.rglob("*.html"):
        parser = _Anchors()
        parser.feed(f.read_text(errors="replace"))
        pages[f.resolve()] = parser
    broken = []
    for f, parser in pages.items():
        if "_static" in f.relative_to(html.resolve()).parts:
            continue
        for link in parser.links:
            u = urlsplit(link)
            if u.scheme or u.netloc or not (u.path or u.fragment):
                continue
            target = (f.parent / unquote(u.path)).resolve() if u.path else f
            where = f"{f.relative_to(html.resolve())}: {link}"
            if not target.exists():
                broken.append(where)
            elif u.fragment and target in pages and unquote(u.fragment) not in pages[target].ids:
                broken.append(where)
    return broken


REPO_PATH = re.compile(r"`((?:tests|nonlocal_fem|dem_reference|demos|examples|benchmarks|docs|tools)"
                       r"/[\w./-]+\.(?:py|toml|geo|msh|md|json|csv|sh))`")


def test_docs_name_files_that_exist():
    """Every repository file the pages quote (`tests/fem/test_mms.py`,
    `examples/duct.toml`, ...) exists: a moved file leaves no stale path behind. The design
    notes are a record of past states and may name files that are gone."""
    missing = []
    for page in (ROOT / "docs").rglob("*.md"):
        rel = page.relative_to(ROOT / "docs")
        if rel.parts[0] in ("_build", "_generated") or rel.name == "design-notes.md":
            continue
        for path in REPO_PATH.findall(page.read_text()):
            if not (ROOT / path).exists():
                missing.append(f"docs/{rel}: {path}")
    assert not missing, missing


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


def _inline_commands() -> list[str]:
    """Commands quoted inline in the README's prose (`make docs`, `nonlocal-fem --help`)."""
    spans = re.findall(r"`([^`\n]+)`", re.sub(r"```.*?```", "", README.read_text(), flags=re.S))
    return [c for c in spans if re.match(r"(\w+=\S+ )*(make |nonlocal-fem |\.venv/bin/\S+ )", c)]


def _make_target_exists(command: str) -> None:
    """`make TARGET` (with VAR=value before it): the target exists (a dry run, `make -n`,
    runs nothing but fails on an unknown target)."""
    words = [w for w in command.split() if "=" not in w]
    assert words[0] == "make", command
    proc = subprocess.run(["make", "-n", "-C", str(ROOT), *words[1:]], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, f"{command!r}: {proc.stderr[-2000:]}"


def _cli_accepts(command: str) -> None:
    """`nonlocal-fem SUB --flag ...`: the subcommand exists and lists every flag used."""
    words = command.split()
    exe = Path(sys.executable).parent / "nonlocal-fem"
    sub = [w for w in words[1:2] if not w.startswith("-")]
    proc = subprocess.run([str(exe), *sub, "--help"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f"{command!r}: {proc.stderr[-2000:]}"
    for flag in (w for w in words[1:] if w.startswith("--") and w != "--help"):
        assert flag.split("=")[0] in proc.stdout, f"{command!r}: no {flag} in `{' '.join(sub)} --help`"


def test_readme_commands_work_as_written(tmp_path):
    """Every shell command of the README: the blocks of `make` commands (long: `make demo`
    runs for minutes, `make test` is this suite) by a dry run of their targets; every other
    block run as written, in bash, from a fresh directory that has the checkout's
    examples/ and .venv; the commands quoted in the prose by their make target, or their
    subcommand and flags (`--help`)."""
    exe = Path(sys.executable).parent / "nonlocal-fem"
    if not exe.exists():
        pytest.skip("nonlocal-fem is not installed next to this Python")
    blocks = _blocks("bash")
    assert len(blocks) >= 2, "the README shows no commands"
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    (tmp_path / ".venv").symlink_to(Path(sys.executable).parents[1])   # this Python's venv
    ran = []
    for block in blocks:
        lines = [ln.split("#")[0].strip() for ln in block.splitlines()]
        lines = [ln for ln in lines if ln]
        if all(ln.startswith("make ") for ln in lines):
            for ln in lines:
                _make_target_exists(ln)
            continue
        env = dict(os.environ, MPLBACKEND="Agg")
        proc = subprocess.run(["bash", "-e", "-c", "\n".join(lines)], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, f"README block failed:\n{block}\n{proc.stderr[-3000:]}"
        ran += lines
    assert any(ln.startswith("nonlocal-fem solve examples/poiseuille.toml") for ln in ran)
    assert (tmp_path / "results" / "pois" / "profile.csv").is_file()
    assert (tmp_path / "my_case.toml").is_file()
    inline = _inline_commands()
    assert any(c.startswith("make docs") for c in inline), inline
    for command in inline:
        if command.startswith(("make ", "PYTHON=")):
            _make_target_exists(command)
        else:
            _cli_accepts(command.replace(".venv/bin/nonlocal-fem", "nonlocal-fem"))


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


APP_MODULES = ("nonlocal_fem", "nonlocal_fem.io", "nonlocal_fem.plot", "nonlocal_fem.app",
               "nonlocal_fem.app.case", "nonlocal_fem.app.schema", "nonlocal_fem.app.run",
               "nonlocal_fem.app.demo", "nonlocal_fem.app.cli")


def _public_docstrings(module):
    """(name, docstring) of a module, its public functions and classes, their methods."""
    import inspect
    yield module.__name__, inspect.getdoc(module)
    for name in getattr(module, "__all__", ()):
        obj = getattr(module, name)
        if getattr(obj, "__module__", None) != module.__name__:
            continue
        if inspect.isfunction(obj) or inspect.isclass(obj):
            yield f"{module.__name__}.{name}", inspect.getdoc(obj)
        if inspect.isclass(obj):
            for k, v in vars(obj).items():
                if not k.startswith("_") and (inspect.isfunction(v) or isinstance(v, property)):
                    yield f"{module.__name__}.{name}.{k}", inspect.getdoc(v)


def test_application_docstrings_are_valid_rest():
    """The docstrings of the application modules are valid reST after napoleon (the docs
    extension shows an invalid one verbatim, as a literal block, instead of failing)."""
    import importlib
    pytest.importorskip("sphinx.ext.napoleon")
    from sphinx.ext.napoleon import Config
    from sphinx.ext.napoleon.docstring import GoogleDocstring
    sys.path.insert(0, str(ROOT / "docs" / "_ext"))
    try:
        from docstrings import _problems
    finally:
        sys.path.remove(str(ROOT / "docs" / "_ext"))
    config = Config(napoleon_use_param=True, napoleon_use_rtype=True)
    bad = {}
    for m in APP_MODULES:
        for name, doc in _public_docstrings(importlib.import_module(m)):
            if doc and (found := _problems(str(GoogleDocstring(doc, config)))):
                bad[name] = found[0]
    assert not bad, bad
