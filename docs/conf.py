"""Sphinx configuration of the ambopt documentation.

Build (warnings are errors, as in .ci/run), from the repository root:
    pip install ".[docs]"
    python -m sphinx -W --keep-going -b html docs docs/_build/html
"""

from __future__ import annotations

import os
import re

import ambopt

project = "ambopt"
author = "the ambopt developers"
release = version = ambopt.__version__

extensions = [
    "myst_parser",
    "numpydoc",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx_gallery.gen_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "results.json", "auto_examples/*.ipynb"]
myst_heading_anchors = 3

autosummary_generate = True
templates_path = ["_templates"]
autodoc_typehints = "none"  # numpydoc's Parameters sections carry the types
autodoc_member_order = "bysource"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False

sphinx_gallery_conf = {
    "examples_dirs": "../examples",
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_",
    "download_all_examples": False,
    "remove_config_comments": True,
    "matplotlib_animations": False,
}

html_theme = "pydata_sphinx_theme"
html_title = f"ambopt {version}"
html_theme_options = {"navigation_with_keys": False, "show_toc_level": 2}

os.environ.setdefault("MPLBACKEND", "Agg")


def _escape_bars(app, what, name, obj, options, lines):
    """Docstrings write moduli as |lambda| (read as text first); reST would take
    them for substitution references: escape every bar."""
    for i, line in enumerate(lines):
        lines[i] = re.sub(r"(?<!\\)\|", r"\\|", line)


def setup(app):
    app.connect("autodoc-process-docstring", _escape_bars, priority=600)
