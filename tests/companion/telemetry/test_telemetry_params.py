"""The parameter registry: typed, bounded, validated sets; refusals carry a reason; listeners see changes."""

from __future__ import annotations

import math
import threading

import pytest

from companion.telemetry import ParameterError, ParameterRegistry, ParamSpec


def registry(**kw: object) -> ParameterRegistry:
    return ParameterRegistry([
        ParamSpec("ekf/sigma_range_m", 0.1, unit="m", minimum=0.01, maximum=2.0, description="UWB range std"),
        ParamSpec("sched/imu_rate_hz", 1000, unit="Hz", minimum=100, maximum=4000),
        ParamSpec("uwb/enabled", True),
        ParamSpec("flight/pattern", "hover", choices=("hover", "slow_rectangle", "fast_rectangle")),
        ParamSpec("vehicle/mass_kg", 1.2, unit="kg", read_only=True),
        ParamSpec("limits/min_height_m", 0.5, unit="m"),
        ParamSpec("limits/max_height_m", 3.0, unit="m"),
    ], **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize(("name", "value", "stored"), [
    ("ekf/sigma_range_m", 0.25, 0.25), ("ekf/sigma_range_m", 1, 1.0), ("ekf/sigma_range_m", 2.0, 2.0),
    ("sched/imu_rate_hz", 500, 500), ("sched/imu_rate_hz", 250.0, 250), ("uwb/enabled", False, False),
    ("flight/pattern", "fast_rectangle", "fast_rectangle"),
])
def test_valid_sets_are_applied_with_the_parameter_type(name: str, value: object, stored: object) -> None:
    r = registry()
    assert r.set(name, value) == stored
    assert r.get(name) == stored and type(r.get(name)) is type(stored)


@pytest.mark.parametrize(("name", "value", "reason"), [
    ("ekf/sigma_range_m", 5.0, "above the maximum 2 in m"),
    ("ekf/sigma_range_m", 0.0, "below the minimum 0.01 in m"),
    ("ekf/sigma_range_m", math.nan, "not a finite number"),
    ("ekf/sigma_range_m", -math.inf, "not a finite number"),
    ("ekf/sigma_range_m", "0.3", "expected a number in m"),
    ("ekf/sigma_range_m", True, "expected a number in m"),
    ("sched/imu_rate_hz", 250.5, "expected an integer"),
    ("sched/imu_rate_hz", False, "expected an integer"),
    ("sched/imu_rate_hz", 50, "below the minimum 100 in Hz"),
    ("uwb/enabled", 1, "expected true or false"),
    ("flight/pattern", "loop", "expected one of 'hover', 'slow_rectangle', 'fast_rectangle'"),
    ("flight/pattern", 3, "expected a string"),
    ("vehicle/mass_kg", 1.3, "read-only parameter"),
    ("no/such", 1, "unknown parameter"),
])
def test_invalid_sets_are_refused_with_a_reason_and_change_nothing(name: str, value: object,
                                                                   reason: str) -> None:
    r = registry()
    before = r.snapshot()
    with pytest.raises(ParameterError) as info:
        r.set(name, value)
    assert info.value.reason.startswith(reason) and info.value.name == name
    assert r.snapshot() == before


def test_a_cross_parameter_validator_sees_the_candidate_snapshot() -> None:
    def order(name: str, value: object, snap: dict[str, object]) -> str | None:
        lo, hi = snap["limits/min_height_m"], snap["limits/max_height_m"]
        return f"min height {lo} m must be below max height {hi} m" if lo >= hi else None  # type: ignore[operator]

    r = registry(validator=order)
    assert r.set("limits/max_height_m", 1.0) == 1.0
    with pytest.raises(ParameterError, match="min height 1.5 m must be below max height 1.0 m"):
        r.set("limits/min_height_m", 1.5)
    assert r.get("limits/min_height_m") == 0.5


def test_listeners_are_called_once_per_change_only() -> None:
    r = registry()
    seen: list[tuple[str, object]] = []
    remove = r.add_listener(lambda n, v: seen.append((n, v)))
    r.set("uwb/enabled", False)
    r.set("uwb/enabled", False)  # no change
    r.set("ekf/sigma_range_m", 0.1)  # equal to the default: no change
    r.set("ekf/sigma_range_m", 0.2)
    remove()
    r.set("ekf/sigma_range_m", 0.3)
    assert seen == [("uwb/enabled", False), ("ekf/sigma_range_m", 0.2)]


def test_concurrent_sets_leave_a_consistent_value() -> None:
    r = registry()
    values = [0.01 * k for k in range(1, 101)]

    def work(vs: list[float]) -> None:
        for v in vs:
            r.set("ekf/sigma_range_m", v)

    ts = [threading.Thread(target=work, args=(values[i::4],)) for i in range(4)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert r.get("ekf/sigma_range_m") in values


def test_describe_gives_the_json_of_a_get() -> None:
    d = registry().describe("ekf/sigma_range_m")
    assert d == {"name": "ekf/sigma_range_m", "value": 0.1, "default": 0.1, "type": "float", "unit": "m",
                 "min": 0.01, "max": 2.0, "choices": [], "read_only": False, "description": "UWB range std"}


@pytest.mark.parametrize(("kw", "match"), [
    ({"name": "a b", "default": 1.0}, "expected chunks of"),
    ({"name": "x/*", "default": 1.0}, "expected chunks of"),
    ({"name": "x", "default": [1]}, "is not bool, int, float or str"),
    ({"name": "x", "default": 5.0, "maximum": 1.0}, "default 5.0 is invalid: above the maximum"),
])
def test_bad_specs_are_refused(kw: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ParamSpec(**kw)  # type: ignore[arg-type]


def test_duplicate_names_are_refused() -> None:
    with pytest.raises(ValueError, match="declared twice"):
        ParameterRegistry([ParamSpec("a", 1), ParamSpec("a", 2)])
