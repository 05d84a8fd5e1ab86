"""Regenerate the committed pymavlink module ``uwb.py`` from ``uwb.xml`` (the project dialect).

Run from the repository root::

    python -m uwbproto.dialect.regenerate            # rewrites uwbproto/dialect/uwb.py
    python -m uwbproto.dialect.regenerate --out DIR  # writes DIR/uwb.py (used by the freshness test)

The generator is pymavlink's own ``mavgen`` (language Python3, wire protocol 2.0). ``uwb.xml`` includes the
pinned copies of ``common.xml``, ``standard.xml`` and ``minimal.xml`` beside it, so the output depends only on
the files in this folder and the installed pymavlink generator.
"""

from __future__ import annotations

import argparse
from pathlib import Path

HERE = Path(__file__).resolve().parent
XML = HERE / "uwb.xml"


def generate(out_dir: Path) -> Path:
    """Generate ``uwb.py`` into ``out_dir`` and return its path."""
    from pymavlink.generator import mavgen

    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / "uwb.py"
    opts = mavgen.Opts(str(target), wire_protocol="2.0", language="Python3", validate=True,
                       strict_units=False)
    if not mavgen.mavgen(opts, [str(XML)]):
        raise RuntimeError(f"mavgen failed for {XML}")
    # Generated code is not ours to lint: mark it so `ruff` skips it (deterministic, part of the output).
    target.write_text("# ruff: noqa\n" + target.read_text())
    return target


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE, help="output folder (default: beside uwb.xml)")
    args = parser.parse_args(argv)
    print(generate(args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
