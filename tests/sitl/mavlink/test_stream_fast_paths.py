"""The endpoint's per-step fast paths give what the plain definitions give, value for value.

- `LinkStreams.due` checks only the fast streams (interval < `FAST_STREAM_US`) while no slower stream is due: the
  names and the schedule after every call equal those of a full scan of every stream (the reference below, the
  implementation before the fast path), over random rates, SET_MESSAGE_INTERVAL changes (stop, default, new
  interval) and clock jumps (a late tick: no burst).
- `servo_output_raw_spec` maps the motor outputs to PWM as ``1000 + 1000 * clamp(u, 0, 1)`` rounded, 900 when
  disarmed or non-finite, 0 for the unused channels: equal to that formula on edge values (0, 1, ±0.0, out of
  range, NaN, ±inf, half-way values, more than 16 or fewer than 4 outputs).
"""

from __future__ import annotations

import math
import random

import pytest

from sitl.mavlink import streams as S


def _reference_due(schedule: dict[str, list[int]], now_us: int) -> tuple[list[str], int]:
    """The full scan: names due at ``now_us`` in insertion order, schedules advanced (no burst); the earliest
    next due time (``now + 1 s`` when there is no stream)."""
    out = []
    for name, st in schedule.items():
        if st[1] <= now_us:
            out.append(name)
            st[1] += st[0]
            if st[1] <= now_us:
                st[1] = now_us + st[0]
    earliest = min((st[1] for st in schedule.values()), default=now_us + 1_000_000)
    return out, earliest


def _mirror(ls: S.LinkStreams) -> dict[str, list[int]]:
    return {name: [st.interval_us, st.next_due_us] for name, st in ls.streams.items()}


@pytest.mark.parametrize("seed", range(6))
def test_due_equals_the_full_scan(seed: int) -> None:
    rng = random.Random(seed)
    ls = S.LinkStreams("onboard", 0, extra_rates_hz={"HIL_STATE_QUATERNION": 25.0})
    ls.set_interval("HIGHRES_IMU", 1000, 0)
    ls.set_interval("SERVO_OUTPUT_RAW", 2000, 0)
    ref = _mirror(ls)
    names = list(S.BUILDERS)
    now = 0
    calls = fast_calls = 0
    for _ in range(6000):
        r = rng.random()
        if r < 0.01:  # SET_MESSAGE_INTERVAL: stop, default or a new interval (fast or slow)
            name = rng.choice(names)
            interval = rng.choice([-1, 0, 1000, 2000, 5000, 9999, 10_000, 20_000, 333_333])
            ls.set_interval(name, interval, now)
            ref = _mirror(ls)  # the reference follows the same stream set (set_interval is not what is tested)
            continue
        now += rng.choice([1000, 1000, 1000, 1000, 2000, 3000, 57_000]) if r > 0.02 else 0
        fast_before = ls._fast is not None and now < ls._slow_next_us
        want, earliest = _reference_due(ref, now)
        skipped = now < ls.next_any_us  # the endpoint's "nothing due" check before it calls due()
        got = ls.due(now)
        if skipped:
            assert not want and not got
        else:
            calls += 1
            fast_calls += fast_before
            assert got == want, now
            assert ls.next_any_us == earliest, now
        assert _mirror(ls) == ref, now
    assert calls > 4000 and fast_calls > calls // 2  # the fast path was taken most of the time


def test_due_with_no_stream_and_reset() -> None:
    ls = S.LinkStreams("onboard", 0)
    for name in list(ls.streams):
        ls.set_interval(name, -1, 0)
    ls.streams.clear()  # (HEARTBEAT cannot be stopped by a message: an empty set only this way)
    ls._fast = None
    assert ls.due(5000) == [] and ls.next_any_us == 1_005_000
    ls.reset(10_000)
    assert ls.due(10_000) == list(ls.streams)  # every stream due at the reset instant, in order


def _reference_pwm(armed: bool, outputs: list[float]) -> list[int]:
    pwm = [0] * 16
    for i, u in enumerate(outputs[:16]):
        pwm[i] = int(round(1000 + 1000 * max(0.0, min(1.0, u)))) if (armed and math.isfinite(u)) else 900
    return pwm


def test_servo_pwm_equals_the_formula() -> None:
    edge = [0.0, -0.0, 1.0, 0.5, 0.0005, 0.0015, 0.0025, 0.9995, 1.5, -0.2, math.nan, math.inf, -math.inf, 1e-300]
    rng = random.Random(3)
    cases = [edge[i:i + 4] for i in range(0, len(edge), 4)] + [edge, edge + edge, [], [0.3]]
    cases += [[rng.uniform(-0.5, 1.5) for _ in range(rng.randint(1, 20))] for _ in range(300)]
    for outputs in cases:
        for armed in (True, False):
            cls, args = S.servo_output_raw_spec(123_456_789_012, armed, tuple(outputs))
            assert cls is S.d.MAVLink_servo_output_raw_message
            assert args[:2] == (123_456_789_012 & 0xFFFFFFFF, 0)
            assert list(args[2:]) == _reference_pwm(armed, outputs), (armed, outputs)
            assert all(type(v) is int for v in args[2:])
            payload = S.actuator_stream_payloads("SERVO_OUTPUT_RAW", 123_456_789_012, (armed, tuple(outputs)))
            assert payload == S._pack((cls, args))


def test_light_payloads_equal_the_generic_packer() -> None:
    imu = S.ImuSample(1_000_000, (0.1, -0.2, 0.3), (0.5, 1.5, -9.8))
    assert S.imu_stream_payloads("HIGHRES_IMU", imu) == S._pack(S.highres_imu_spec(imu))
    assert S.imu_stream_payloads("HIGHRES_IMU", None) == []
    with pytest.raises(ValueError, match="not built from the IMU sample"):
        S.imu_stream_payloads("ATTITUDE", imu)
