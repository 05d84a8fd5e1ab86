"""The monitor's view as a pure function of recorded records, its line output, and its command line."""

# ruff: noqa: E501  (the expected view lines are clearer unbroken)

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from companion.telemetry import (
    AnchorHealthRecord,
    Decoded,
    EventRecord,
    FailsafeController,
    FailsafeMode,
    FailsafeReason,
    FailsafeRecord,
    FleetState,
    HealthRecord,
    LandedState,
    LinkState,
    RangeReason,
    RangeRecord,
    SchedRecord,
    SetpointRecord,
    Severity,
    StateFlag,
    StateRecord,
    TaskStats,
    Topic,
    TrajectoryKind,
    TrajectoryRecord,
    VehicleRecord,
    decode,
    encode,
)
from companion.telemetry.monitor import main, render, render_lines

MONITOR = [sys.executable, "-m", "companion.telemetry.monitor"]


def feed(fleet: FleetState, rec: object, seq: int, now_s: float, vehicle: str = "1") -> None:
    """Through the wire format, as the monitor gets them."""
    topic = {StateRecord: Topic.STATE, HealthRecord: Topic.HEALTH, RangeRecord: Topic.RANGE,
             FailsafeRecord: Topic.FAILSAFE, VehicleRecord: Topic.VEHICLE, TrajectoryRecord: Topic.TRAJECTORY,
             SetpointRecord: Topic.SETPOINT, SchedRecord: Topic.SCHED, EventRecord: Topic.EVENT}[type(rec)]
    fleet.on_sample(f"uwb/{vehicle}/{topic.value}", encode(rec, seq), now_s)  # type: ignore[arg-type]


def recorded_flight() -> FleetState:
    """Vehicle 1 in an emergency hover after losing UWB; vehicle 2 healthy and then gone."""
    f = FleetState()
    f.on_liveliness("1", True, 0.0, "uwb")
    c = math.cos(math.radians(30) / 2)
    s = math.sin(math.radians(30) / 2)
    for k in range(11):  # 100 Hz, with seq 5 lost on the way
        if k == 5:
            continue
        rec = StateRecord(10_000_000 + k * 10_000, (1.25, -0.5, 2.0), (0.5, 0.0, -0.25), (c, 0.0, 0.0, s),
                          (0.0, 0.0, 0.1), (0.0004, 0.0009, 0.0016, 0.01, 0.01, 0.01, 1e-4, 1e-4, 1e-4),
                          StateFlag.INITIALISED | StateFlag.NO_RANGES | StateFlag.IN_FLIGHT, 0)
        feed(f, rec, k, 100.0 + k * 0.01)
    feed(f, HealthRecord(10_100_000, True, False, "flight", "B", (0.02, 0.03, 0.04), (0.1,) * 3, (0.01,) * 3,
                         2.5, 3.1, (0.1, 0.2, 0.3), {"uwb": 900}, {"uwb:gate": 7, "uwb:stale": 1}, {"position_bound": 1},
                         0, (AnchorHealthRecord(0, False, 1.2, 300, 4, 2.5),) * 4, ("no_ranges", "rejecting")),
         0, 100.1)
    feed(f, RangeRecord(10_050_000, 0, 3.125, 0.9, 0.05, 2.5, False, RangeReason.GATE), 0, 100.05)
    feed(f, RangeRecord(10_060_000, 2, 4.5, 0.01, 0.05, 0.1, True), 1, 100.06)
    feed(f, FailsafeRecord(10_100_000, FailsafeMode.EMERGENCY_HOVER, 9_000_000, FailsafeReason.POSITIONING_LOST,
                           FailsafeController.EMERGENCY_HOVER, 0.9, 0.0), 0, 100.1)
    feed(f, VehicleRecord(10_100_000, True, 0x00060000, LandedState.IN_AIR, LinkState.CONNECTED, 4, 15.8, 0.76, 0.2),
         0, 100.1)
    feed(f, TrajectoryRecord(9_000_000, 4.0, ((1.0, 0.1, 0, 0, 0, 0), (0.0,) * 6, (2.0, 0, 0, 0, 0, 0)),
                             0.0, 12, 1, 4, TrajectoryKind.PATTERN), 0, 99.0)
    feed(f, SetpointRecord(10_100_000, (1.0, 0.0, 2.0)), 0, 100.1)
    feed(f, SchedRecord(10_000_000, 1.0, (TaskStats("estimator", 1000.0, 998.0, 15.0, 120.0, 850.0, 10_000, 2),)),
         0, 100.0)
    feed(f, EventRecord(9_000_000, Severity.CRITICAL, "failsafe",
                        "failsafe: normal -> emergency_hover: UWB positioning lost / estimator unhealthy"), 0, 99.0)
    f.on_liveliness("2", True, 50.0, "uwb")
    feed(f, StateRecord(5_000_000, (0.0, 0.0, 0.0), (0.0,) * 3, (1.0, 0.0, 0.0, 0.0), (0.0,) * 3, (0.0001,) * 9,
                        StateFlag.INITIALISED | StateFlag.HEALTHY, 4), 0, 60.0, vehicle="2")
    f.on_liveliness("2", False, 90.0, "uwb")
    return f


NOW = 100.6  # 0.5 s after vehicle 1's last update


def test_the_view_shows_presence_estimate_health_rates_failsafe_and_vehicle() -> None:
    text = render(recorded_flight(), NOW)
    lines = text.splitlines()
    assert lines[0] == "uwb/1  ALIVE   last update 0.50 s ago"
    assert "  estimate  t 10.100 s  pos E   1.250 N  -0.500 U   2.000 m  σ 0.020 0.030 0.040 m" in lines
    assert "            vel E 0.50 N 0.00 U -0.25 m/s  yaw 30.0°  phase uninitialised  mode UNKNOWN  anchors 0" in lines
    assert "  state     UNHEALTHY  flags INITIALISED NO_RANGES IN_FLIGHT" in lines
    health = next(x for x in lines if x.startswith("  health"))
    assert health == ("  health    unhealthy  flight mode B  range ratio 2.50  NIS 3.10  anchors 0/4  rejected 8  "
                      "resets 1  [no_ranges rejecting]")
    assert "  ranges    #0 3.125 m gate  #2 4.500 m ok" in lines
    assert "  failsafe  EMERGENCY_HOVER (emergency_hover) for 1.1 s  reason positioning_lost  left 0.9 s" in lines
    assert "  vehicle   ARMED  OFFBOARD  in_air  battery 15.80 V 76 %  link connected  heartbeat 0.20 s" in lines
    assert "  traj      PATTERN leg 2/4 (#12)  t 1.10/4.00 s  setpoint E 1.00 N 0.00 U 2.00 m" in lines
    rates = next(x for x in lines if x.startswith("  rates"))
    # 10 states received from 100.00 s to 100.10 s: 9 intervals in 0.10 s = 90 Hz; seq 5 never arrived
    assert rates.startswith("  rates Hz  state 90.0  range 100.0") and rates.endswith("lost 1  decode errors 0")
    assert "  sched     estimator 998/1000 Hz p99 120 µs max 850 µs missed 2" in lines
    assert lines[lines.index("  sched     estimator 998/1000 Hz p99 120 µs max 850 µs missed 2") + 1] == (
        "  event     9.000 s [CRITICAL] failsafe: normal -> emergency_hover: UWB positioning lost / "
        "estimator unhealthy")
    # vehicle 2: gone 10.6 s ago, last heard 40.6 s ago, no rates any more
    i = lines.index("uwb/2  GONE   last update 40.60 s ago   (gone 10.6 s)")
    assert lines[i + 3] == "  state     HEALTHY  flags INITIALISED"
    assert lines[i + 4] == "  rates Hz  state 0.0   lost 0  decode errors 0"
    assert "\x1b[" not in text


def test_colour_marks_presence_and_trouble() -> None:
    text = render(recorded_flight(), NOW, color=True, title="uwb-monitor")
    assert "\x1b[32m\x1b[1mALIVE\x1b[0m" in text and "\x1b[31m\x1b[1mGONE\x1b[0m" in text
    assert "\x1b[31m\x1b[1mEMERGENCY_HOVER\x1b[0m" in text and "\x1b[31mUNHEALTHY\x1b[0m" in text
    assert text.startswith("\x1b[36muwb-monitor\x1b[0m\n")


def test_line_output_has_one_line_per_vehicle() -> None:
    assert render_lines(recorded_flight(), NOW) == [
        "uwb/1 alive state 90.0Hz pos 1.25,-0.50,2.00 sd 0.020 UNHEALTHY failsafe=emergency_hover armed OFFBOARD "
        "link=connected age 0.50s lost 1 errors 0",
        "uwb/2 gone state 0.0Hz pos 0.00,0.00,0.00 sd 0.010 healthy age 40.60s lost 0 errors 0",
    ]


def test_decode_errors_are_counted_and_shown_not_raised() -> None:
    f = FleetState()
    good = encode(StateRecord(1, (0.0,) * 3, (0.0,) * 3, (1.0, 0.0, 0.0, 0.0)), 0)
    f.on_sample("uwb/3/est/state", good[:50], 1.0)
    f.on_sample("uwb/3/est/state", b"\x02" + good[1:], 1.1)
    f.on_sample("uwb/3/bogus/topic", good, 1.2)
    v = f.vehicles["3"]
    assert v.decode_errors == 2 and "record version 2 is not supported" in v.last_error
    assert f.unknown_keys == 1
    text = render(f, 2.0)
    assert "decode errors 2" in text and "  error     est/state: record version 2" in text


def test_an_empty_fleet_says_so() -> None:
    assert render(FleetState(), 0.0) == "no vehicle seen yet\n"
    assert render_lines(FleetState(), 0.0) == []


def test_only_selected_vehicles_are_kept() -> None:
    f = FleetState(["2"])
    for v in ("1", "2"):
        f.on_decoded(decode(f"uwb/{v}/est/state", encode(StateRecord(1, (0.0,) * 3, (0.0,) * 3, (1, 0, 0, 0)))),
                     1.0)
        f.on_liveliness(v, True, 1.0)
    assert list(f.vehicles) == ["2"]


def test_sequence_accounting_counts_gaps_and_restarts() -> None:
    f = FleetState()
    rec = StateRecord(1, (0.0,) * 3, (0.0,) * 3, (1.0, 0.0, 0.0, 0.0))
    for i, seq in enumerate([0, 1, 2, 5, 6, 0, 1, 2**32 - 1, 0]):
        f.on_decoded(Decoded("uwb", "1", Topic.STATE, seq, rec), float(i))
    tv = f.vehicles["1"].topics[Topic.STATE]
    # 2 -> 5: two lost; 6 -> 0 and 1 -> 2**32-1: backwards, publisher restarts; 2**32-1 -> 0: the u32 wrap, no loss
    assert (tv.count, tv.lost, tv.restarts) == (9, 2, 2)


# -- command line ----------------------------------------------------------------------------------------

def test_help_lists_the_options() -> None:
    r = subprocess.run([*MONITOR, "--help"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0
    for opt in ("--connect ENDPOINT", "--prefix", "--vehicle ID", "--once", "--duration S", "--json", "--config"):
        assert opt in r.stdout
    assert r.stdout.startswith("usage: uwb-monitor")


@pytest.mark.parametrize(("args", "message"), [
    (["--connect", "127.0.0.1:7447"], "--connect = '127.0.0.1:7447': expected <proto>/<host>:<port>"),
    (["--vehicle", "a/b"], "--vehicle = 'a/b': a key chunk may not contain /"),
    (["--prefix", "uwb/"], "--prefix = 'uwb/': no leading, trailing or double '/' allowed"),
    (["--interval", "0"], "--interval must be > 0"),
    (["--config", "/nonexistent/t.toml"], "/nonexistent/t.toml: no such file"),
])
def test_bad_arguments_exit_2_with_one_line(args: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"uwb-monitor: error: {message}" or (err.startswith("uwb-monitor: error: ") and message in err)
    assert "\n" not in err
