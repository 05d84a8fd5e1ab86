"""Regenerate the committed hover solutions: print the source of :mod:`companion.failsafe.hover_table_data`.

Usage (takes ≈ 15 s)::

    .venv/bin/python -m companion.failsafe.regenerate_tables > companion/failsafe/hover_table_data.py

The only module of the package that writes anything (to stdout); the cores never import it.
"""

from __future__ import annotations

from companion.failsafe.tables import render_table_module


def main() -> None:
    """Print the generated data module."""
    print(render_table_module(), end="")


if __name__ == "__main__":
    main()
