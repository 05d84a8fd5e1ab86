"""Architecture rules from DESIGN.md §2 and §6, checked on the source tree.

- Pure cores import only numpy, scipy and the standard library, and none of the I/O or clock modules.
- ``sitl`` never imports ``companion`` and ``companion`` never imports ``sitl``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PURE_CORES = [
    "sitl/physics",
    "sitl/sensors",
    "sitl/fc",
    "companion/estimation",
    "companion/trajectory",
    "companion/failsafe",
]
FORBIDDEN_IN_CORE = {
    "asyncio", "socket", "selectors", "threading", "subprocess", "time", "random",
    "pymavlink", "zenoh", "mavsdk",
}


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.append(node.module)
    return names


def _py_files(rel: str) -> list[Path]:
    return sorted((ROOT / rel).rglob("*.py"))


@pytest.mark.parametrize("core", PURE_CORES)
def test_pure_core_imports_no_io_or_clock(core: str) -> None:
    offenders = []
    for path in _py_files(core):
        for name in _imports(path):
            top = name.split(".")[0]
            if top in FORBIDDEN_IN_CORE:
                offenders.append(f"{path.relative_to(ROOT)} imports {name}")
    assert offenders == []


@pytest.mark.parametrize(("package", "other"), [("sitl", "companion"), ("companion", "sitl")])
def test_packages_do_not_import_each_other(package: str, other: str) -> None:
    offenders = []
    for path in _py_files(package):
        for name in _imports(path):
            if name.split(".")[0] == other:
                offenders.append(f"{path.relative_to(ROOT)} imports {name}")
    assert offenders == []


def test_the_checked_packages_exist() -> None:
    # Guards the two tests above against passing vacuously after a rename.
    assert _py_files("sitl") and _py_files("companion")


def _top_level_packages() -> list[str]:
    return sorted(p.parent.name for p in ROOT.glob("*/__init__.py")
                  if p.parent.name not in ("tests", "bench"))


def test_launcher_is_the_only_package_importing_both_sitl_and_companion() -> None:
    # DESIGN §2: only the launchers (the CLI's embedded default) and tests put the two together.
    both = []
    for package in _top_level_packages():
        tops = {name.split(".")[0] for path in _py_files(package) for name in _imports(path)}
        if {"sitl", "companion"} <= tops:
            both.append(package)
    assert both == ["launcher"]


def test_the_launcher_does_not_reach_into_the_pure_cores_of_the_sitl() -> None:
    # it drives the SITL through its runner, clock, transport and scenario shells only
    allowed = {"sitl.clock", "sitl.mavlink.transport", "sitl.runner", "sitl.scenario"}
    offenders = []
    for path in _py_files("launcher"):
        for name in _imports(path):
            if name.split(".")[0] == "sitl" and name not in allowed:
                offenders.append(f"{path.relative_to(ROOT)} imports {name}")
    assert offenders == []
