"""Sphinx configuration of the nonlocal-fem documentation (MyST markdown + MyST-NB).

Build with ``docs/build.sh`` (``make docs``); ``docs/build.sh --fast`` renders the demos
without executing them (``tests/test_docs.py``).
"""

from __future__ import annotations

import importlib.util
import os
import sys
from importlib import metadata
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(DOCS / "_ext"))
sys.path.insert(0, str(ROOT))

import nonlocal_fem._dolfinx  # noqa: E402,F401  (dolfinx_solver before dolfinx/petsc4py)

project = "nonlocal-fem"
author = "The nonlocal-fem developers"
copyright = "The nonlocal-fem developers"
try:
    release = metadata.version("nonlocal-fem")
except metadata.PackageNotFoundError:
    release = "0.1.0"
version = release

extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "sphinx_copybutton",
    "casedoc",  # user-guide/case-reference.md from nonlocal_fem.app.case
    "demonb",  # demos/*.ipynb from the jupytext sources in ../demos
    "docstrings",  # docstrings that are not valid reST shown verbatim
    "testdoc",  # _generated/tests.md from the test modules' docstrings
]
# MathJax shipped with the site (no CDN: the docs read offline); the package's module
# name has hyphens
if importlib.util.find_spec("sphinx-mathjax-offline") is not None:
    extensions.append("sphinx-mathjax-offline")

source_suffix = {".md": "myst-nb", ".ipynb": "myst-nb"}
exclude_patterns = ["_build", "_generated", "Thumbs.db", ".DS_Store", "**.ipynb_checkpoints", "build.sh"]
root_doc = "index"

# MyST
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist", "attrs_inline"]
myst_heading_anchors = 3
myst_dmath_double_inline = True

# MyST-NB: the notebooks are made (and executed, with a cache) by the demonb extension
nb_execution_mode = "off"
nb_merge_streams = True
nb_output_stderr = "remove-warn"
demo_execution = os.environ.get("NONLOCAL_DOCS_DEMOS", "cache")

# autodoc
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_typehints_format = "short"
autodoc_preserve_defaults = True
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_ivar = True
suppress_warnings = [
    "myst.header",
    "ref.python",  # short attribute names (y, radii) defined in several classes
]
nitpicky = False
# viewcode: the [docs] links of a module's source page point to where the module's own
# entries are; following re-exports (nonlocal_fem.coupled re-exports coupled.problem) made
# them point to nonlocal_fem.coupled.Discrete and the like, which no page defines
viewcode_follow_imported_members = False

# HTML
html_theme = "sphinx_book_theme"
html_title = "nonlocal-fem"
html_static_path = ["_static"]
html_css_files = ["custom.css"]
html_theme_options = {
    "show_toc_level": 2,
    "use_download_button": True,
    "home_page_in_toc": True,
}
html_last_updated_fmt = None
