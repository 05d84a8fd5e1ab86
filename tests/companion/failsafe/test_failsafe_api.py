"""The public API of companion.failsafe: documented, pure imports (numpy, scipy, stdlib), parameter checks."""

from __future__ import annotations

import ast
import inspect
import sys
from pathlib import Path

import pytest

import companion.failsafe as fs

PKG = Path(fs.__file__).resolve().parent


@pytest.mark.parametrize("name", fs.__all__)
def test_every_public_name_is_documented(name: str) -> None:
    obj = getattr(fs, name)
    if inspect.isclass(obj) or inspect.isfunction(obj):
        assert inspect.getdoc(obj), f"{name} has no docstring"


def test_the_cores_import_only_numpy_scipy_the_stdlib_and_themselves() -> None:
    # and numba in the GLR detector's compiled kernels only (imported there inside ensure_compiled, optional)
    offenders = []
    for path in sorted(PKG.glob("*.py")):
        allowed = {"numpy", "scipy", "companion"} | set(sys.stdlib_module_names) \
            | ({"numba"} if path.name == "_glr_kernels.py" else set())
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for n in names:
                if n.split(".")[0] not in allowed or (
                    n.startswith("companion") and not n.startswith("companion.failsafe")
                ):
                    offenders.append(f"{path.name}: {n}")
    assert offenders == []


def test_no_core_module_but_the_generator_prints() -> None:
    for path in sorted(PKG.glob("*.py")):
        calls = [
            n
            for n in ast.walk(ast.parse(path.read_text()))
            if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id in ("print", "open")
        ]
        assert not calls or path.name == "regenerate_tables.py", path.name


@pytest.mark.parametrize(
    "factory, kwargs, match",
    [
        (fs.LateralEstimatorParams, {"dt_s": 0.0}, "dt_s"),
        (fs.LateralEstimatorParams, {"replay": "x"}, "replay"),
        (fs.EmergencyParams, {"angle_limit_rad": 2.0}, "angle_limit_rad"),
        (fs.SupervisorParams, {"command_timeout_s": 0.0}, "command_timeout_s"),
        (fs.RelaxedHoverParams, {"q_eta": 0.0}, "q_eta"),
        (fs.PropellerLossParams, {"use_esc": False, "use_imu": False}, "enable"),
    ],
)
def test_parameters_reject_bad_values_with_a_clear_message(factory, kwargs, match: str) -> None:  # noqa: ANN001
    with pytest.raises(ValueError, match=match):
        factory(**kwargs)


def test_multicopter_params_validate_shapes_and_units() -> None:
    with pytest.raises(ValueError, match="rotor_spin"):
        fs.hummingbird().with_changes(rotor_spin=(1, 1, 1))
    with pytest.raises(ValueError, match="kg m"):
        fs.hummingbird().with_changes(inertia_kg_m2=((1, 0, 0), (0, -1, 0), (0, 0, 1)))
    with pytest.raises(ValueError, match="at least one propeller"):
        fs.Multicopter.from_params(fs.hummingbird(), {0, 1, 2, 3})
