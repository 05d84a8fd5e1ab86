"""The public API of companion.trajectory is documented and the package stays a pure core."""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

import companion.trajectory as traj

PACKAGE = Path(traj.__file__).resolve().parent
ALLOWED_IMPORTS = {"numpy", "scipy", "clarabel", "companion", "__future__"}


def test_every_public_name_and_method_has_a_docstring() -> None:
    missing = []
    for name in traj.__all__:
        obj = getattr(traj, name)
        if not (inspect.isclass(obj) or inspect.isfunction(obj)):
            continue
        if not (obj.__doc__ or "").strip():
            missing.append(name)
        if inspect.isclass(obj):
            for attr, member in vars(obj).items():
                if attr.startswith("_") or not (inspect.isfunction(member) or isinstance(member, property)):
                    continue
                doc = member.__doc__ or ""
                if not doc.strip() and not any(
                    (getattr(base, attr, None).__doc__ or "").strip()
                    for base in obj.__mro__[1:]
                    if hasattr(base, attr)
                ):
                    missing.append(f"{name}.{attr}")
    assert missing == []


def test_only_numpy_scipy_stdlib_and_the_qp_solver_are_imported() -> None:
    import sys

    offenders = []
    for path in sorted(PACKAGE.glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for n in names:
                top = n.split(".")[0]
                if top not in ALLOWED_IMPORTS and top not in sys.stdlib_module_names:
                    offenders.append(f"{path.name}: {n}")
                if top in {"time", "random", "asyncio", "socket", "threading"}:
                    offenders.append(f"{path.name}: {n} (clock/io/global RNG)")
    assert offenders == []
    clarabel_users = [p.name for p in PACKAGE.glob("*.py") if "import clarabel" in p.read_text()]
    assert clarabel_users == ["interception_mpc.py"]


def test_readme_lists_every_module() -> None:
    readme = (PACKAGE / "README.md").read_text()
    modules = sorted(p.stem for p in PACKAGE.glob("*.py") if p.stem != "__init__")
    assert [m for m in modules if f"`{m}.py`" not in readme] == []
