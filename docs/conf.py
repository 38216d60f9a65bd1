"""Sphinx configuration of tapeid's API reference (``sphinx-build -W -b html docs docs/_build``)."""

project = "tapeid"
author = "tapeid"
extensions = ["sphinx.ext.autodoc", "numpydoc"]
# the packages are documented through their public face (each package's __all__)
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the numpydoc sections say the types
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
# `name` in a docstring names a function, class or module of the project (an emphasised name)
default_role = "emphasis"
exclude_patterns = ["_build"]
html_theme = "alabaster"
