"""Runtime configuration: defaults, TOML loading, one-line errors naming the key, the value and the unit."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.runtime.config import (
    CompanionConfig,
    ConfigError,
    FlightConfig,
    RuntimeConfig,
    config_from_mapping,
    load_config,
)

GOOD = """
[companion]
odometry_hz = 30
setpoint_hz = 50.0
health_hz = 10
telemetry = false

[link]
imu_rate_hz = 500.0
odometry_frame = "ned"

[estimator]
mode = "A"
yaw_prior_rad = 0.5

[vehicle]
mass_kg = 0.8
kappa_f_N_s2 = 8e-6

[[anchors]]
id = 10
position_m = [0, 0, 0]
[[anchors]]
id = 11
position_m = [5, 0, 0]
[[anchors]]
id = 12
position_m = [0, 5, 0]
[[anchors]]
id = 13
position_m = [0, 0, 3]

[flight]
pattern = "fast_rectangle"
center_m = [1.0, 2.0, 1.5]
laps = 2

[telemetry]
prefix = "lab/uwb"
vehicle = "7"
"""


def test_the_defaults_are_the_documented_rates_and_the_p6_anchors() -> None:
    cfg = RuntimeConfig()
    c = cfg.companion
    assert (c.estimator, c.odometry_hz, c.setpoint_hz, c.health_hz) == ("python", 50.0, 50.0, 5.0)
    assert [a.id for a in cfg.anchors] == [0, 1, 2, 3, 4]
    assert cfg.anchors[3].position_m == (-4.0, 3.0, 1.7)
    assert cfg.telemetry.listen == ("tcp/127.0.0.1:7447",)  # loopback only by default


def test_a_file_with_every_table_loads_into_frozen_dataclasses(tmp_path: Path) -> None:
    p = tmp_path / "vehicle.toml"
    p.write_text(GOOD)
    cfg = load_config(p)
    assert cfg.companion.odometry_hz == 30.0 and isinstance(cfg.companion.odometry_hz, float)
    assert cfg.companion.telemetry is False and cfg.link.odometry_frame == "ned"
    assert cfg.estimator.mode == "A" and cfg.vehicle.mass_kg == 0.8
    assert [a.id for a in cfg.anchors] == [10, 11, 12, 13] and cfg.anchors[3].position_m == (0.0, 0.0, 3.0)
    assert cfg.flight.pattern == "fast_rectangle" and cfg.flight.center_m == (1.0, 2.0, 1.5)
    assert cfg.telemetry.prefix == "lab/uwb" and cfg.telemetry.vehicle == "7"
    with pytest.raises(AttributeError):
        cfg.companion.odometry_hz = 40.0  # type: ignore[misc]
    assert cfg.as_dict()["anchors"][0] == {"id": 10, "position_m": [0.0, 0.0, 0.0]}


@pytest.mark.parametrize(("doc", "match"), [
    ({"companion": {"odometry_hz": 60}},
     r"^companion\.odometry_hz = 60: expected a rate in Hz in \[30, 50\]$"),
    ({"companion": {"odometry_hz": 20.0}},
     r"companion\.odometry_hz = 20\.0: expected a rate in Hz in \[30, 50\]"),
    ({"companion": {"health_hz": 0.5}}, r"companion\.health_hz = 0\.5: expected a rate in Hz in \[1, 10\]"),
    ({"companion": {"health_hz": 11}}, r"companion\.health_hz = 11: expected a rate in Hz in \[1, 10\]"),
    ({"companion": {"setpoint_hz": "fast"}}, r"companion\.setpoint_hz = 'fast': expected a rate in Hz"),
    ({"companion": {"estimator": "rust"}}, r"companion\.estimator = 'rust': expected one of 'python', 'c'"),
    ({"companion": {"odometry": 50}}, r"companion\.odometry: unknown key \(expected one of"),
    ({"link": {"imu_rate_hz": 5000}}, r"link\.imu_rate_hz = 5000: expected a rate in Hz in \[50, 1000\]"),
    ({"vehicle": {"mass_kg": -1}}, r"vehicle\.mass_kg = -1: expected a mass in kg in \(0, 1000\]"),
    ({"vehicle": {"kappa_perp": 0.1}}, r"vehicle\.kappa_perp = 0\.1: expected a drag coefficient"),
    ({"flight": {"pattern": "circle"}}, r"flight\.pattern = 'circle': expected one of 'hover'"),
    ({"flight": {"center_m": [0, 0]}}, r"flight\.center_m = \[0, 0\]: expected 3 numbers in m"),
    ({"flight": {"center_m": [0, 0, 0.1]}},
     r"flight\.center_m = \[0, 0, 0\.1\]: expected a height z >= 0\.3 m"),
    ({"anchors": [{"id": 0, "position_m": [0, 0, 0]}]}, r"anchors: 1 given: expected at least 4"),
    ({"anchors": [{"id": 1, "position_m": [0, 0, 0]}] * 4}, r"anchors\.id = 1: used twice"),
    ({"anchors": [{"id": 1}]}, r"anchors\[0\]: expected both id and position_m"),
    ({"telemetry": {"listen": ["tcp/0.0.0.0:7447"]}},
     r"telemetry\.listen = 'tcp/0\.0\.0\.0:7447': listens on every"),
    ({"runtime": {}}, r"runtime: unknown table"),
])
def test_a_bad_value_is_one_line_naming_key_value_and_unit(doc: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match) as info:
        config_from_mapping(doc)
    assert "\n" not in str(info.value)


def test_file_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"nope\.toml: no such file"):
        load_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[companion\nodometry_hz = 3")
    with pytest.raises(ConfigError, match=r"bad\.toml: not valid TOML"):
        load_config(bad)
    rate = tmp_path / "rate.toml"
    rate.write_text("[companion]\nodometry_hz = 100\n")
    with pytest.raises(ConfigError,
                       match=r"^.*rate\.toml: companion\.odometry_hz = 100: expected a rate in Hz"):
        load_config(rate)


def test_sections_validate_when_built_in_code_too() -> None:
    with pytest.raises(ConfigError, match="setpoint_hz = 5"):
        CompanionConfig(setpoint_hz=5)
    with pytest.raises(ConfigError, match="setpoint_lead_s = 2"):
        FlightConfig(setpoint_lead_s=2)
