"""Stage package (see the package docstring of dmpano)."""
