"""Sphinx configuration of the jaxnav documentation (``sphinx-build -W -b html docs docs/_build/html``).

The user guide is Markdown (MyST); the API reference is generated from the docstrings
(numpydoc-style sections through napoleon, reST roles such as :func:`...` as cross-references).
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # document this checkout's jaxnav, installed or not
os.environ.setdefault("JAX_PLATFORMS", "cpu")

project = "jaxnav"
author = "jaxnav contributors"
copyright = "jaxnav contributors, MIT licence"

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]
templates_path = ["_templates"]

# API reference: one page per module, every public function and class of it
autosummary_generate = True
autosummary_imported_members = False
autodoc_default_options = {
    "members": True,
    "undoc-members": True,
    "show-inheritance": True,
    "member-order": "bysource",
    # a package's __all__ re-exports are documented where they are defined
    "ignore-module-all": True,
}
autodoc_typehints = "description"
autodoc_typehints_format = "short"
autodoc_preserve_defaults = True
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
napoleon_use_ivar = True  # NamedTuple fields are documented once, in the class's field list

myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3

html_theme = "furo"
html_title = "jaxnav"


# jaxnav's docstrings write a parameter as ``name : description`` (shapes and units first, no
# separate type).  Napoleon would read the description's first line as a type; this moves it to
# the description before napoleon parses the section, so the text renders as written.
_SECTIONS = {"Parameters", "Attributes", "Other Parameters", "Keyword Arguments"}
_ENTRY = re.compile(r"^(\s*)([A-Za-z_*][\w, *]*?)\s+:\s+(.*)$")


def _is_rule(line: str) -> bool:
    return bool(line.strip()) and set(line.strip()) == {"-"}


def _name_colon_description(app, what, name, obj, options, lines):
    out, section, base, i = [], False, 0, 0
    while i < len(lines):
        line = lines[i]
        header = i + 1 < len(lines) and _is_rule(lines[i + 1])
        if header:
            section = line.strip() in _SECTIONS
            base = len(line) - len(line.lstrip())
            out += [line, lines[i + 1]]
            i += 2
            continue
        m = _ENTRY.match(line) if section else None
        if m and len(m.group(1)) == base:
            out += [m.group(1) + m.group(2), m.group(1) + "    " + m.group(3)]
        else:
            out.append(line)
        i += 1
    lines[:] = out


def setup(app):
    app.connect("autodoc-process-docstring", _name_colon_description, priority=100)
