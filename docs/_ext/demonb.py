"""The demos (jupytext percent scripts in ``demos/``) as notebooks for MyST-NB.

Before Sphinx reads the sources, each ``demos/NAME.py`` becomes ``docs/demos/NAME.ipynb``
(generated, ignored by git), which MyST-NB renders with ``nb_execution_mode = "off"``:

* ``demo_execution = "cache"`` (the default, ``make docs``): executed with nbclient in
  the repository root (the demos use paths relative to it, as ``tests/test_demos.py``
  runs them), with the inline matplotlib backend; the executed notebook is kept in
  ``docs/_build/.demo-cache/`` under the SHA-256 of the demo's source, so a demo runs
  again only when its source changes (as jupyter-cache keys on code cells;
  ``demo_execution = "force"`` runs them all again, e.g. after a change of the library);
* ``"off"`` (the fast mode of ``tests/test_docs.py``): nothing is executed; a demo whose
  current source has been executed before (the cache) is shown with its outputs, any
  other without them. Builds in either mode write the same notebook for a cached demo,
  so a fast build next to a full one does not undo it.

In the fast mode a note under the title says that the outputs are missing, so that a
page without figures is never mistaken for a broken demo.
"""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

MODES = ("cache", "force", "off")
_NOISE = re.compile(r"^(Info|Warning)\s*:.*\n?", re.MULTILINE)  # gmsh's logger on the fd


def _clean(nb) -> None:
    """Drop gmsh's progress lines (written to the process's stdout) from stream outputs."""
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        outputs = []
        for out in cell.get("outputs", []):
            if out.get("output_type") == "stream":
                out["text"] = _NOISE.sub("", "".join(out["text"]))
                if not out["text"].strip():
                    continue
            outputs.append(out)
        cell["outputs"] = outputs


def _execute(nb, root: Path, timeout: int):
    import subprocess
    import tempfile

    from jupyter_client import KernelManager
    from nbclient import NotebookClient

    env_backend = os.environ.pop("MPLBACKEND", None)  # the kernel's inline backend shows figures
    # IPC transport: a local kernel without TCP ports (and without jupyter_client's
    # warning about unencrypted TCP)
    km = KernelManager(kernel_name="python3", transport="ipc",
                       ip=os.path.join(tempfile.mkdtemp(prefix="demonb-"), "kernel"))
    try:
        # the kernel's own stdout to /dev/null: ipykernel captures the outputs of the cells
        # (also what C libraries write to fd 1, such as gmsh's "Info" lines, dropped by
        # _clean) and echoes fd 1 there, which would print them in the build's log
        NotebookClient(nb, km=km, timeout=timeout,
                       resources={"metadata": {"path": str(root)}}).execute(
                           stdout=subprocess.DEVNULL)
    finally:
        if km.has_kernel:
            km.shutdown_kernel(now=False)
        if env_backend is not None:
            os.environ["MPLBACKEND"] = env_backend
    return nb


def build(srcdir: Path, root: Path, mode: str, cache: Path, timeout: int = 1200, log=print):
    import jupytext
    import nbformat

    if mode not in MODES:
        raise ValueError(f"demo_execution must be one of {MODES}, got {mode!r}")
    out_dir = srcdir / "demos"
    out_dir.mkdir(exist_ok=True)
    cache.mkdir(parents=True, exist_ok=True)
    for demo in sorted((root / "demos").glob("*.py")):
        target = out_dir / f"{demo.stem}.ipynb"
        source = demo.read_bytes()
        key = hashlib.sha256(source).hexdigest()[:16]
        cached = cache / f"{demo.stem}-{key}.ipynb"
        if mode != "force" and cached.exists():  # executed before from this very source
            nb = nbformat.read(cached, as_version=4)
        elif mode == "off":
            nb = jupytext.reads(source.decode(), fmt="py:percent")
            nb.cells.insert(1, nbformat.v4.new_markdown_cell(
                "```{note}\nThis page was built in the fast mode: the demo's code without its "
                "outputs. `make docs` executes it.\n```"))
        else:
            log(f"[demonb] executing demos/{demo.name} ...")
            nb = _execute(jupytext.reads(source.decode(), fmt="py:percent"), root, timeout)
            _clean(nb)
            for old in cache.glob(f"{demo.stem}-*.ipynb"):
                old.unlink()
            nbformat.write(nb, cached)
        nb.metadata.setdefault("kernelspec", {"name": "python3", "display_name": "Python 3",
                                              "language": "python"})
        nb.metadata["nonlocal_fem_docs"] = {"execution": mode, "source": f"demos/{demo.name}",
                                            "sha256": key}
        text = nbformat.writes(nb)
        if not target.exists() or target.read_text() != text:  # unchanged: no rebuild
            target.write_text(text)
    # notebooks of demos that no longer exist
    names = {d.stem for d in (root / "demos").glob("*.py")}
    for nb_file in out_dir.glob("*.ipynb"):
        if nb_file.stem not in names:
            nb_file.unlink()


def _config_inited(app, config):
    from sphinx.util import logging

    srcdir = Path(app.srcdir)
    # one cache for every output directory (the fast build of the tests uses it too)
    build(srcdir, srcdir.parent, config.demo_execution, srcdir / "_build" / ".demo-cache",
          log=logging.getLogger(__name__).info)


def setup(app):
    app.add_config_value("demo_execution", os.environ.get("NONLOCAL_DOCS_DEMOS", "cache"), "env")
    app.connect("config-inited", _config_inited)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
