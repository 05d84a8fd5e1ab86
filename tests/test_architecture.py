"""Architecture rules (docs/architecture.md), checked on the source tree.

The layers: ``uwbproto`` (protocol, I/O-free) <- {``sitl``, ``companion``} cores <- their shells <- ``launcher``
(with ``firmware_port`` as a backend the launcher injects). The tests below fail when

- a pure core imports an I/O, clock or client module, or ``uwbproto`` imports anything of the project;
- ``sitl`` and ``companion`` import each other, ``companion`` imports ``firmware_port``, or a package other than
  ``launcher`` puts ``sitl`` and ``companion`` together;
- an import cycle appears between modules or between subpackages;
- a second copy of a protocol concept appears outside ``uwbproto`` (the dialect, the framer, the MAVLink enums,
  the PX4 mode table, the frame and rotation conversions, the flight-log reader).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("uwbproto", "sitl", "companion", "launcher", "firmware_port")

PURE_CORES = [
    "uwbproto",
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
# uwbproto's generated dialect module is pymavlink's own code; the protocol layer reads it, nothing else of pymavlink
CORE_EXCEPTIONS = {("uwbproto/dialect/uwb.py", "pymavlink"), ("uwbproto/dialect/uwb.py", "time"),
                   ("uwbproto/dialect/regenerate.py", "pymavlink")}


def _imports(path: Path) -> list[str]:
    """Absolute module names imported anywhere in the file (function-level imports included)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts[:-1]) if rel.name == "__init__" else list(rel.parts[:-1])
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0 and node.module:
                base = node.module
            else:
                up = parts[:len(parts) - (node.level - 1)] if node.level > 1 else parts
                base = ".".join(up + ([node.module] if node.module else []))
            names.append(base)
            # `from pkg import mod` imports pkg.mod when it is a module
            for alias in node.names:
                cand = f"{base}.{alias.name}"
                if _module_path(cand) is not None:
                    names.append(cand)
    return names


def _module_path(name: str) -> Path | None:
    p = ROOT.joinpath(*name.split("."))
    if p.with_suffix(".py").is_file():
        return p.with_suffix(".py")
    if (p / "__init__.py").is_file():
        return p / "__init__.py"
    return None


def _py_files(rel: str) -> list[Path]:
    return sorted((ROOT / rel).rglob("*.py"))


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _project_files() -> list[Path]:
    return [p for pkg in PACKAGES for p in _py_files(pkg)]


# ------------------------------------------------------------------------------------------------ layering
@pytest.mark.parametrize("core", PURE_CORES)
def test_pure_core_imports_no_io_or_clock(core: str) -> None:
    offenders = []
    for path in _py_files(core):
        for name in _imports(path):
            top = name.split(".")[0]
            if top in FORBIDDEN_IN_CORE and (str(path.relative_to(ROOT)), top) not in CORE_EXCEPTIONS:
                offenders.append(f"{path.relative_to(ROOT)} imports {name}")
    assert offenders == []



def test_numba_is_imported_only_by_kernel_modules() -> None:
    """The compiled hot paths live in ``*_kernels.py`` modules (each with its plain-Python fallback, CONTRIBUTING.md);
    every other module calls them through their wrappers and never imports numba itself."""
    offenders = [f"{p.relative_to(ROOT)} imports numba" for p in _project_files()
                 if not p.name.endswith("_kernels.py") and any(n.split(".")[0] == "numba" for n in _imports(p))]
    assert offenders == []
    kernels = [p for p in _project_files() if p.name.endswith("_kernels.py")]
    assert kernels, "no kernel module found: the check would pass vacuously"

def test_uwbproto_imports_nothing_of_the_project() -> None:
    offenders = [f"{p.relative_to(ROOT)} imports {n}" for p in _py_files("uwbproto") for n in _imports(p)
                 if n.split(".")[0] in PACKAGES and n.split(".")[0] != "uwbproto"]
    assert offenders == []


@pytest.mark.parametrize(("package", "other"), [("sitl", "companion"), ("companion", "sitl"),
                                                 ("companion", "firmware_port"), ("sitl", "firmware_port"),
                                                 ("sitl", "launcher"), ("companion", "launcher"),
                                                 ("firmware_port", "launcher"), ("firmware_port", "sitl")])
def test_packages_do_not_import_each_other(package: str, other: str) -> None:
    offenders = []
    for path in _py_files(package):
        for name in _imports(path):
            if name.split(".")[0] == other:
                offenders.append(f"{path.relative_to(ROOT)} imports {name}")
    assert offenders == []


def test_the_checked_packages_exist() -> None:
    # Guards the tests above against passing vacuously after a rename.
    assert all(_py_files(p) for p in PACKAGES)
    assert len(_project_files()) > 150


def test_launcher_is_the_only_package_importing_both_sitl_and_companion() -> None:
    both = []
    for package in PACKAGES:
        tops = {name.split(".")[0] for path in _py_files(package) for name in _imports(path)}
        if {"sitl", "companion"} <= tops:
            both.append(package)
    assert both == ["launcher"]


def test_the_launcher_does_not_reach_into_the_pure_cores_of_the_sitl() -> None:
    # it drives the SITL through its runner, clock, transport, scenario and lockstep-GCS shells only
    allowed = {"sitl", "sitl.clock", "sitl.mavlink", "sitl.mavlink.transport", "sitl.runner", "sitl.scenario",
               "sitl.lockstep_gcs"}
    offenders = []
    for path in _py_files("launcher"):
        for name in _imports(path):
            if name.split(".")[0] == "sitl" and name not in allowed:
                offenders.append(f"{path.relative_to(ROOT)} imports {name}")
    assert offenders == []


# ------------------------------------------------------------------------------------------------ cycles
def _graph(level: int | None) -> dict[str, set[str]]:
    """Import graph between project modules (``level=None``) or between packages cut at ``level`` dotted parts."""

    def key(mod: str) -> str:
        return mod if level is None else ".".join(mod.split(".")[:level])

    graph: dict[str, set[str]] = {}
    for path in _project_files():
        src = key(_module_name(path))
        for name in _imports(path):
            if name.split(".")[0] not in PACKAGES:
                continue
            # the deepest project module the name refers to
            parts = name.split(".")
            while parts and _module_path(".".join(parts)) is None:
                parts.pop()
            if not parts:
                continue
            dst = key(".".join(parts))
            if dst != src and not src.startswith(dst + ".") and not dst.startswith(src + "."):
                graph.setdefault(src, set()).add(dst)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_cycle_between_top_level_packages() -> None:
    assert _cycles(_graph(1)) == []


def test_no_cycle_between_subpackages() -> None:
    assert _cycles(_graph(2)) == []


def test_no_cycle_between_modules() -> None:
    assert _cycles(_graph(None)) == []


def test_the_cycle_check_finds_a_cycle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


# ------------------------------------------------------------------------------------------------ one copy
# (kind, name) -> the one module that defines it
ONE_COPY = {
    ("class", "LandedState"): "uwbproto.mavlink",
    ("class", "MavState"): "uwbproto.mavlink",
    ("class", "MavResult"): "uwbproto.mavlink",
    ("class", "MavSeverity"): "uwbproto.mavlink",
    ("class", "SysStatusSensor"): "uwbproto.mavlink",
    ("class", "Px4MainMode"): "uwbproto.px4",
    ("class", "Px4AutoSubMode"): "uwbproto.px4",
    ("assign", "PX4_MODES"): "uwbproto.px4",
    ("def", "px4_mode_name"): "uwbproto.px4",
    ("def", "px4_custom_mode"): "uwbproto.px4",
    ("class", "FrameParser"): "uwbproto.framing",
    ("class", "SigningState"): "uwbproto.framing",
    ("assign", "STX_V2"): "uwbproto.framing",
    ("def", "crc16_mcrf4xx"): "uwbproto.framing",
    ("def", "enu_to_ned"): "uwbproto.frames",
    ("def", "ned_to_enu"): "uwbproto.frames",
    ("def", "flu_to_frd"): "uwbproto.frames",
    ("def", "quat_enu_flu_to_ned_frd"): "uwbproto.frames",
    ("def", "quat_mul"): "uwbproto.rotation",
    ("def", "quat_to_matrix"): "uwbproto.rotation",
    ("def", "quat_from_matrix"): "uwbproto.rotation",
    ("def", "quat_from_euler_zyx"): "uwbproto.rotation",
    ("def", "euler_zyx_from_quat"): "uwbproto.rotation",
    ("def", "load_flightlog"): "uwbproto.flightlog",
    ("class", "FlightLog"): "uwbproto.flightlog",
}


_UWBPROTO_MODULES = {"rotation", "frames", "framing", "mavlink", "px4", "flightlog"}


def _delegates_to_uwbproto(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    """A thin wrapper (``return np.array(rotation.quat_from_matrix(R))``) uses the one copy: not a second one."""
    return any(isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id in _UWBPROTO_MODULES
               for n in ast.walk(fn))


def _definitions(path: Path) -> set[tuple[str, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out: set[tuple[str, str]] = set()
    in_uwbproto = path.relative_to(ROOT).parts[0] == "uwbproto"
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef):
            out.add(("class", node.name))
        elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            if in_uwbproto or not _delegates_to_uwbproto(node):
                out.add(("def", node.name))
        elif isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            out |= {("assign", t.id) for t in targets if isinstance(t, ast.Name)}
    return out


def test_each_protocol_concept_is_defined_once_in_uwbproto() -> None:
    where: dict[tuple[str, str], list[str]] = {k: [] for k in ONE_COPY}
    for path in _project_files():
        if path.name == "uwb.py" and path.parent.name == "dialect":
            continue  # pymavlink's generated module
        mod = _module_name(path)
        for d in _definitions(path) & ONE_COPY.keys():
            where[d].append(mod)
    wrong = {f"{k[0]} {k[1]}": mods for k, mods in where.items() if mods != [ONE_COPY[k]]}
    assert wrong == {}


def test_there_is_one_copy_of_the_dialect() -> None:
    generated = [p.relative_to(ROOT).as_posix() for p in ROOT.rglob("*.py")
                 if ".venv" not in p.parts and p.stat().st_size > 100_000
                 and "class MAVLink_uwb_range_message" in p.read_text(errors="replace")]
    xml = [p.relative_to(ROOT).as_posix() for p in ROOT.rglob("uwb.xml") if ".venv" not in p.parts]
    assert generated == ["uwbproto/dialect/uwb.py"] and xml == ["uwbproto/dialect/uwb.xml"]
