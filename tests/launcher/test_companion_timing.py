"""The companion late: a lockstep flight whose companion is stalled (a blocking call in one of its tasks, in
virtual time) for 0.5 s and then 2 s while hovering. The vehicle does not wait for it (the SITL catches up,
as a real vehicle flies on); the companion reports a degraded timing state (event, count, telemetry status),
processes the backlog in blocks, sends its ODOMETRY with the estimates' true stamps, and is on time again
afterwards. The failsafe is on (the one `uwb-companion fly` runs) and must not take over.

Known limitation (the link's flood limit, a token bucket on arrival time): after the 2 s stall part of the
IMU backlog arrives faster than the bucket allows and is dropped, so the estimator sees a gap and resets once;
the test does not assert on that part."""

from __future__ import annotations

import asyncio
from dataclasses import replace

import numpy as np
import pytest

from companion.runtime.config import CompanionConfig, RuntimeConfig
from companion.runtime.flightlog import FlightRecorder, load_log
from launcher.embedded import embedded_scenario, failsafe_config_for, fly_embedded, runtime_config_for

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

STALLS_S = ((12.0, 0.5), (15.0, 2.0))  # (vehicle time at which the stall begins, its length), s
HOVER_S = 10.0                          # hovering from ~9.6 s to ~19.6 s: both stalls are mid-hover


@pytest.fixture(scope="module")
def stalled_flight(tmp_path_factory: pytest.TempPathFactory) -> dict:
    from companion.failsafe_runtime import FailsafeConfig, FailsafeTask

    scenario = embedded_scenario("hover", duration_s=60.0)
    base = RuntimeConfig(companion=CompanionConfig(telemetry=False))
    cfg = runtime_config_for(scenario, base, hover_s=HOVER_S)
    fs = failsafe_config_for(scenario, FailsafeConfig())
    cfg = replace(cfg, companion=replace(cfg.companion, failsafe_hz=fs.rate_hz))
    hook = FailsafeTask(fs)
    pending = list(STALLS_S)
    stalls: list[tuple[int, int]] = []

    def on_progress(p) -> None:  # noqa: ANN001  (the progress task: a blocking call in one companion task)
        if pending and p.t_us >= pending[0][0] * 1e6:
            _t, d = pending.pop(0)
            loop = asyncio.get_running_loop()
            stalls.append((loop.now_us, round(d * 1e6)))
            loop.block_for_us(round(d * 1e6))

    recorder = FlightRecorder()
    res = fly_embedded(scenario, cfg, recorder=recorder, on_progress=on_progress, progress_hz=10.0,
                       companion_kwargs={"failsafe": hook})
    log = load_log(recorder.save(tmp_path_factory.mktemp("stall") / "stall.npz"))
    return {"res": res, "log": log, "stalls": stalls, "failsafe": hook.report()}


def _events(rep, prefix: str) -> list[dict]:  # noqa: ANN001
    return [e for e in rep.events if e["text"].startswith(prefix)]


def test_a_stalled_companion_reports_degraded_timing_and_is_on_time_again_after_it(stalled_flight) -> None:
    rep = stalled_flight["res"].report
    stalls = stalled_flight["stalls"]
    assert len(stalls) == 2
    late, back = _events(rep, "companion late"), _events(rep, "companion on time again")
    assert len(late) == 2 and len(back) == 2, [e["text"] for e in rep.events]
    for (t0, d), a, b in zip(stalls, late, back, strict=True):
        # reported when the stall ends (event stamps: vehicle time), on time again once the backlog is gone
        # and the 0.5 s hold has passed
        assert a["severity"] == 4 and b["severity"] == 5
        assert t0 + d - 20_000 <= a["t_us"] <= t0 + d + 100_000, (t0, d, a)
        assert 500_000 <= b["t_us"] - a["t_us"] < 700_000, (a, b)
    tm = rep.counts["timing"]
    assert tm["late_episodes"] == 2 and not tm["late_at_end"]
    assert 1_950_000 <= tm["worst_lateness_us"] <= 2_050_000, tm


def test_the_failsafe_sees_a_late_companion_not_a_lost_sensor(stalled_flight) -> None:
    tl = stalled_flight["failsafe"]["timeline"]
    # degraded (inputs late) and back to normal, once per stall: no take-over
    assert [(e["from"], e["to"]) for e in tl] == [("normal", "degraded"), ("degraded", "normal")] * 2, tl
    assert all(e["reason"] in ("inputs_late", "inputs_on_time") for e in tl), tl


def test_half_a_second_stall_the_plan_flies_on(stalled_flight) -> None:
    rep = stalled_flight["res"].report
    (t0, d), (t1, _) = stalled_flight["stalls"]
    between = [e for e in rep.events if t0 <= e["t_us"] < t1]
    # PX4 stays in OFFBOARD (the stall is shorter than COM_OF_LOSS_T = 1 s) and the estimate stays healthy
    assert not [e for e in between if e["source"] in ("vehicle", "flight", "estimator")], between
    # the ODOMETRY of the backlog went out with the estimates' own stamps
    log = stalled_flight["log"]
    sent = log.odom_t_us[(log.odom_t_us >= t0) & (log.odom_t_us < t1)]
    gaps = np.diff(sent)
    assert sent.size >= 0.95 * 50 * (t1 - t0 - d) / 1e6 and gaps.max() <= d + 40_000, (sent.size, gaps.max())


def test_two_second_stall_px4_takes_over_and_the_companion_lands_it_without_a_motor_cut(stalled_flight) -> None:
    res = stalled_flight["res"]
    rep = res.report
    out = rep.outcome
    (_t1, _), (t2, d2) = stalled_flight["stalls"]
    # 2 s without setpoints: PX4's own offboard-loss reaction (COM_OF_LOSS_T = 1 s) holds position in POSCTL;
    # the companion then abandons the plan and lands (it does not fight the autopilot)
    assert out is not None and out.phase.value == "interrupted" and "POSCTL" in out.reason, out
    assert out.landed_us is not None, out
    assert _events(rep, "landing after the interruption")
    assert not res.crashed, res.vehicle_events
    # no motor cut: the truth stays in the air, near the hover height, from the take-off to the landing
    log = stalled_flight["log"]
    (land_t,) = [e["t_us"] for e in _events(rep, "landing after the interruption")]
    sel = (log.truth_t_us >= out.takeoff_done_us) & (log.truth_t_us <= land_t)
    z = log.truth_pos_m[sel, 2]
    assert sel.sum() > 1000 and z.min() > 1.0, (z.min(), z.max())
    touchdown = [d for _t, kind, d in res.vehicle_events if kind == "touchdown"]
    assert touchdown and float(touchdown[-1].split()[1]) < 1.0, touchdown  # "impact 0.31 m/s"
