"""C templates of the generated controller package (installed as ``dobsym.templates``).

The files live at the top-level ``codegen/templates/`` of the repository; ``pyproject.toml`` maps
that folder to the package ``dobsym.templates`` so that an installed dobsym finds them.
"""
