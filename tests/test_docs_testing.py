"""The examples of docs/testing.md run as written: each ```python block after an ``<!-- example: NAME -->``
marker is executed in a fresh namespace and every ``test_*`` function it defines is called (``tmp_path`` is
passed to those that take it); each block after a ``<!-- pytest-example: NAME -->`` marker (the plugin's
fixtures) is run as a test file of its own pytest session, as a user's repository runs it (``-n 2``)."""

from __future__ import annotations

import inspect
import re
import subprocess
import sys
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "testing.md"
_BLOCK = re.compile(r"<!-- example: (\w+) -->\n```python\n(.*?)```", re.S)
_PYTEST_BLOCK = re.compile(r"<!-- pytest-example: (\w+) -->\n```python\n(.*?)```", re.S)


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


def test_the_page_has_its_plugin_example() -> None:
    blocks = dict(_PYTEST_BLOCK.findall(DOC.read_text(encoding="utf-8")))
    assert set(blocks) == {"plugin"}
    for fixture in ("uwb_vehicle", "uwb_sitl", "uwb_companion", "uwb_scenario", "--uwb-seed", "--uwb-speed",
                    "--uwb-keep-logs"):
        assert fixture in DOC.read_text(encoding="utf-8")


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_the_plugin_example_passes_as_a_pytest_session(tmp_path: Path) -> None:
    code = dict(_PYTEST_BLOCK.findall(DOC.read_text(encoding="utf-8")))["plugin"]
    (tmp_path / "test_docs_plugin.py").write_text(code, encoding="utf-8")
    (tmp_path / "pytest.ini").write_text("[pytest]\n", encoding="utf-8")  # a user's repository, not ours
    p = subprocess.run([sys.executable, "-m", "pytest", str(tmp_path), "-n", "2", "-q", "-p", "no:cacheprovider",
                        f"--basetemp={tmp_path / 'tmp'}"], capture_output=True, text=True, timeout=280,
                       cwd=tmp_path)
    out = p.stdout + p.stderr
    assert p.returncode == 0 and "5 passed" in out, out
