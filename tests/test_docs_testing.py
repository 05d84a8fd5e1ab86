"""The examples of docs/testing.md run as written: each ```python block after an ``<!-- example: NAME -->``
marker is executed in a fresh namespace and every ``test_*`` function it defines is called (``tmp_path`` is
passed to those that take it)."""

from __future__ import annotations

import inspect
import re
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "testing.md"
_BLOCK = re.compile(r"<!-- example: (\w+) -->\n```python\n(.*?)```", re.S)


def _examples() -> dict[str, str]:
    return dict(_BLOCK.findall(DOC.read_text(encoding="utf-8")))


def test_the_page_has_its_three_examples() -> None:
    assert set(_examples()) == {"lockstep", "mavsdk", "companion"}


@pytest.mark.integration
@pytest.mark.timeout(300)
@pytest.mark.parametrize("name", ["lockstep", "mavsdk", "companion"])
def test_the_example_runs(name: str, tmp_path: Path) -> None:
    ns: dict[str, object] = {"__name__": f"docs_testing_{name}"}
    exec(compile(_examples()[name], f"{DOC}:{name}", "exec"), ns)  # noqa: S102 - our own documentation
    tests = {k: v for k, v in ns.items() if k.startswith("test_") and callable(v)}
    assert tests, f"example {name} defines no test"
    for fn in tests.values():
        fn(**({"tmp_path": tmp_path} if "tmp_path" in inspect.signature(fn).parameters else {}))
