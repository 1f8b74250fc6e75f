"""Docstrings that are not valid reStructuredText are shown verbatim.

The project's docstrings are Google style (napoleon) with maths in plain text, e.g.
``|grad(w)|`` or indented equations without ``::``; reST reads ``|...|`` as a
substitution and an indented line as a block quote, and would warn. After napoleon has
converted a docstring, this hook parses it with docutils; if docutils reports a warning
or an error other than an unknown Sphinx role or directive, the docstring is rendered as
a literal block instead (its text unchanged, nothing lost). The docstrings themselves
are the code owners'.
"""

from __future__ import annotations

import docutils.core
import docutils.nodes
import docutils.utils

_IGNORED = ("Unknown interpreted text role", "No role entry", "Unknown directive type",
            "No directive entry", 'Unknown target name', "Duplicate implicit target",
            "Duplicate explicit target")


def _problems(text: str, env=None) -> list[str]:
    """docutils' warnings and errors on ``text`` (Sphinx's roles resolve through ``env``)."""
    settings = {"report_level": 1, "halt_level": 5, "warning_stream": False,
                "file_insertion_enabled": False, "raw_enabled": False, "env": env}
    try:
        doctree = docutils.core.publish_doctree(text, settings_overrides=settings)
    except Exception:  # cannot tell: leave the docstring to Sphinx
        return []
    found = [m.astext() for m in doctree.findall(docutils.nodes.system_message)
             if m["level"] >= 2 and not any(s in m.astext() for s in _IGNORED)]
    # |x| reads as a substitution, reported only when Sphinx resolves it
    found += [n.astext() for n in doctree.findall(docutils.nodes.substitution_reference)]
    found += [m.astext() for m in doctree.transform_messages if m["level"] >= 2
              and not any(s in m.astext() for s in _IGNORED)]
    return found


def verbatim_if_invalid(app, what, name, obj, options, lines):
    if not lines:
        return
    text = "\n".join(lines)
    if not _problems(text, app.env):
        return
    lines[:] = ["::", ""] + ["    " + line if line.strip() else "" for line in lines] + [""]


def setup(app):
    app.connect("autodoc-process-docstring", verbatim_if_invalid, priority=900)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
