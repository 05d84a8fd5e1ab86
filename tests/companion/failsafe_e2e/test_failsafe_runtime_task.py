"""`FailsafeTask` against a stand-in runtime (fake clock, fake link): the trigger mapping and its timeouts,
what is commanded in each mode and how, take-over and hand-back, the ground command stream, the detector's IMU
noise check, the timeline and the ``failsafe/state`` records; the SERVO_OUTPUT_RAW decoder and the
configuration. The closed-loop behaviour is in ``test_failsafe_e2e_*.py``."""

from __future__ import annotations

import asyncio
import math
from dataclasses import replace

import numpy as np
import pytest
from fake_runtime import FakeCompanion, estimate, imu, inputs

import companion.failsafe_runtime.task as task_mod
from companion.failsafe import hummingbird
from companion.failsafe_runtime import (
    ActuatorTap,
    FailsafeConfig,
    FailsafeTask,
    GroundLossAction,
    MotorModel,
    failsafe_config_from_mapping,
    load_failsafe_config,
)
from companion.failsafe_runtime.actuators import ActuatorOutputs
from companion.failsafe_runtime.calibration import HoverThrustCalibrator
from companion.failsafe_runtime.straight_flight import CruiseTrajectory, start_x_m, straight_flight_legs
from companion.runtime.config import ConfigError, load_config
from companion.telemetry import FailsafeMode, FailsafeReason, Severity
from companion.telemetry.records import decode_failsafe, encode_failsafe
from uwbproto.framing import SPEC_BY_NAME, FrameEncoder, FrameParser

TICK_US = 2000  # 500 Hz
G = 9.81


@pytest.fixture(autouse=True)
def _restore_the_loop_clock(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(task_mod, "_loop_us", task_mod._loop_us)  # a Rig replaces it with its fake clock


class Rig:
    """A FailsafeTask on a FakeCompanion, ticked at 500 Hz; IMU samples at 1 kHz between ticks."""

    def __init__(self, cfg: FailsafeConfig | None = None, *, quiet_imu: bool = True) -> None:
        self.comp = FakeCompanion(telemetry=True)
        task_mod._loop_us = lambda: self.comp.t_us  # the actuator-age check reads the loop clock
        self.fs = FailsafeTask(cfg or FailsafeConfig(airframe=hummingbird()))
        self.fs.attach(self.comp)
        self.est_t_us = 0
        self.rng = np.random.default_rng(3)
        self.gyro_sd = 0.0 if quiet_imu else 0.1

    def run(self, seconds: float, *, advance_estimate: bool = True, est_age_us: int = 1000,
            pos: tuple[float, float, float] = (0.0, 0.0, 2.0), outputs: tuple[float, ...] | None = None,
            **kw: object) -> None:
        for _ in range(round(seconds * 1e6 / TICK_US)):
            self.comp.t_us += TICK_US
            t = self.comp.t_us
            if outputs is not None:  # PX4's SERVO_OUTPUT_RAW, as decoded
                self.fs.tap.latest = ActuatorOutputs(t, t, outputs)
            for dt in (-1000, 0):
                g = tuple(self.gyro_sd * self.rng.standard_normal(3))
                self.fs.on_imu(imu(t + dt, gyro=g), None)
            if advance_estimate:
                self.est_t_us = t - est_age_us
            self.fs.step(inputs(t, est=estimate(self.est_t_us, pos=pos), **kw))  # type: ignore[arg-type]

    @property
    def mode(self) -> str:
        return self.fs.state.mode.value

    def sent(self, kind: str) -> list[object]:
        return [v for k, v in self.comp.link.sent if k == kind]

    def texts(self) -> list[str]:
        return self.comp.texts()


def airborne_rig(cfg: FailsafeConfig | None = None) -> Rig:
    """Calibrated on the ground (disarmed 1 s), then armed and in the air for 1 s."""
    r = Rig(cfg)
    r.run(1.0, armed=False, in_air=False)
    r.run(1.0)
    assert r.mode == "normal"
    return r


# ------------------------------------------------------------------------------------------ UWB positioning
def _health(flags: tuple[str, ...], active: int, pos_std_m: float) -> object:
    from companion.estimation.supervisor import HealthSummary

    return HealthSummary(t_us=0, initialised=True, phase="flight", mode="B", pos_std_m=(pos_std_m,) * 3,
                         vel_std_m_s=(0.05,) * 3, att_std_rad=(0.01,) * 3, range_test_ratio=0.2,
                         range_nis_mean=1.0, accel_test_ratio=(0.1,) * 3, active_anchors=active, flags=flags)


DEGRADED = ("anchor_dropout", "degraded_geometry")


def test_anchors_out_with_a_small_covariance_is_flown_on_and_reported_once() -> None:
    r = airborne_rig()
    r.run(1.0, positioning_ok=False, health=_health(DEGRADED, 3, 0.06))
    assert r.mode == "normal" and r.sent("attitude") == [] and not r.fs.owns_setpoints
    warn = [t for t in r.texts() if "positioning degraded" in t]
    assert warn == ["failsafe: positioning degraded (3 anchors active, position σ 0.06 m): flying on"]
    assert [n["kind"] for n in r.fs.timeline.notes].count("positioning_degraded") == 1
    r.run(0.1, health=_health((), 5, 0.03))
    assert "failsafe: positioning restored" in r.texts()


@pytest.mark.parametrize(("flags", "active", "sd"), [
    (DEGRADED, 3, 0.26),                         # the covariance grew past the bound
    (DEGRADED, 2, 0.05),                         # too few anchors left
    ((*DEGRADED, "rejecting"), 3, 0.05),         # not only anchors out
    (("no_ranges", "anchor_dropout"), 0, 0.05),  # nothing fused at all
])
def test_degraded_beyond_its_bounds_is_positioning_lost(flags: tuple[str, ...], active: int, sd: float) -> None:
    r = airborne_rig()
    r.run(0.004, positioning_ok=False, health=_health(flags, active, sd))
    assert r.mode == "emergency_hover" and r.fs.timeline.transitions[-1].reason == "positioning_lost"


def test_an_inconsistent_flag_with_anchors_out_is_tolerated_for_the_runtime_s_2_s_hold_only() -> None:
    r = airborne_rig()
    h = _health((*DEGRADED, "inconsistent"), 3, 0.05)
    r.run(1.99, positioning_ok=False, health=h)
    assert r.mode == "normal"
    r.run(0.02, positioning_ok=False, health=h)
    assert r.mode == "emergency_hover"


def test_degraded_max_pos_std_0_restores_the_strict_mapping() -> None:
    r = airborne_rig(FailsafeConfig(airframe=hummingbird(), degraded_max_pos_std_m=0.0))
    r.run(0.004, positioning_ok=False, health=_health(DEGRADED, 4, 0.01))
    assert r.mode == "emergency_hover"


def test_uwb_silent_for_longer_than_its_timeout_enters_emergency_hover_on_that_tick() -> None:
    r = airborne_rig()
    r.run(0.2, uwb_age_s=0.099)
    assert r.mode == "normal" and r.sent("attitude") == []
    r.run(0.002, uwb_age_s=0.101)
    assert r.mode == "emergency_hover" and r.fs.owns_setpoints
    tl = r.fs.timeline.transitions[-1]
    assert (tl.to_mode, tl.reason, tl.t_us) == ("emergency_hover", "positioning_lost", r.comp.t_us)
    # the command of the tick: SET_ATTITUDE_TARGET, thrust m c / (4 f_max) with c = g/(cos θ cos φ) ~ g
    thrust, rates = r.sent("attitude")[-1]  # type: ignore[misc]
    assert thrust == pytest.approx(0.5 * G / (4 * 3.8), rel=0.01)
    assert np.allclose(rates, 0.0, atol=0.05)


def test_an_unhealthy_estimate_is_positioning_lost_even_while_ranges_arrive() -> None:
    r = airborne_rig()
    r.run(0.01, positioning_ok=False, uwb_age_s=0.005)
    assert r.mode == "emergency_hover"


@pytest.mark.parametrize(("descent", "duration_s"), [("last_update", math.sqrt(2 * 2.0)),
                                                     ("dead_reckoned", 1.2 * math.sqrt(2 * 2.0))])
def test_emergency_hover_lasts_2_s_then_crash_landing_for_sqrt_2h_then_motors_off_and_kill(
        descent: str, duration_s: float) -> None:
    # h = 2 m: the last update's height ([P4] §4.3) or the EKF's (here the same, at rest vertically: the
    # drag-free descent time × 1.2)
    r = airborne_rig(FailsafeConfig(airframe=hummingbird(), descent_height=descent))
    r.run(0.01, uwb_age_s=1.0)
    t0 = r.fs.timeline.transitions[-1].t_us
    r.run(5.0, uwb_age_s=1.0)
    names = [(e.to_mode, e.t_us - t0) for e in r.fs.timeline.transitions[-3:]]
    assert names[0] == ("emergency_hover", 0)
    assert names[1] == ("crash_landing", 2_000_000)
    assert names[2][0] == "idle" and names[2][1] == pytest.approx(2e6 + duration_s * 1e6, abs=5)
    # crash landing: collective (g − 1)/(cos θ cos φ); then zero per-motor thrust and one force-disarm
    assert any(t < 0.5 * 8.81 / (4 * 3.8) * 1.01 and t > 0.5 * 8.81 / (4 * 3.8) * 0.99
               for t, _ in r.sent("attitude"))  # type: ignore[misc]
    assert r.sent("motors")[-1] == (0.0, 0.0, 0.0, 0.0)
    assert any("motors off (kill" in t for t in r.texts())
    assert r.comp.director.land_requests == 1  # the plan ends; the director waits for disarmed


def test_the_dead_reckoned_descent_height_accounts_for_vertical_speed_and_drag() -> None:
    r = airborne_rig()
    r.fs._vertical_drag_1_s = 0.76  # the P6 estimator's κ∥ θ̇Σ/m at hover
    h = r.fs._descent_height(estimate(0, pos=(0.0, 0.0, 2.3), vel=(0.0, 0.0, 0.1)), 0.0)
    T = math.sqrt(2 * h / 1.0) / 1.2
    z, w, dt = 2.3, 0.1, 1e-5  # the descent it predicts, integrated: reaches the floor at T
    for _ in range(round(T / dt)):
        w += (-1.0 - 0.76 * w) * dt
        z += w * dt
    assert z == pytest.approx(0.0, abs=2e-3)
    assert T > (0.1 + math.sqrt(0.01 + 2 * 2.3)) / 1.0  # slower than without drag


def test_a_crash_landing_reaching_the_floor_cuts_the_motors_at_touchdown() -> None:
    r = airborne_rig()
    r.run(2.01, uwb_age_s=1.0)
    assert r.mode == "crash_landing"
    r.run(0.01, uwb_age_s=1.0, pos=(0.0, 0.0, 0.05))  # the (dead-reckoned) estimate at the floor
    assert r.mode == "idle" and r.fs.timeline.transitions[-1].reason == "landed"


def test_the_cause_clearing_hands_back_at_once_and_resumes_the_setpoint_stream() -> None:
    r = airborne_rig()
    r.run(0.5, uwb_age_s=1.0)
    n_att = len(r.sent("attitude"))
    r.run(0.002, uwb_age_s=0.005)
    assert r.mode == "normal" and not r.fs.owns_setpoints
    assert r.fs.timeline.transitions[-1].reason == "cause_cleared"
    assert r.comp.setpoints_now == 1  # the director's setpoint within the same tick
    r.run(0.1)
    assert len(r.sent("attitude")) == n_att  # nothing more from the failsafe


def test_take_over_outside_offboard_switches_px4_to_offboard_and_hand_back_restores_the_mode() -> None:
    async def scenario() -> None:
        r = airborne_rig()
        r.comp.link.status.mode = "AUTO.LOITER"
        serve = asyncio.get_running_loop().create_task(r.fs.serve())
        await asyncio.sleep(0)
        r.run(0.01, uwb_age_s=1.0)
        await asyncio.sleep(0.01)
        assert ("mode", "OFFBOARD") in r.comp.link.sent
        r.run(0.01)
        await asyncio.sleep(0.01)
        assert r.comp.link.sent[-1] == ("mode", "AUTO.LOITER")
        serve.cancel()

    asyncio.run(scenario())


# ----------------------------------------------------------------------------------- ground command stream
def test_without_a_ground_station_the_ground_stream_never_counts_as_lost() -> None:
    r = airborne_rig()
    r.run(3.0)
    assert r.mode == "normal" and not any("ground command stream" in t for t in r.texts())


def test_the_ground_stream_lost_at_its_timeout_lands_under_normal_control_and_is_reported() -> None:
    r = airborne_rig()
    t_cmd = r.comp.t_us
    r.fs.note_ground_command("heartbeat")
    r.run(0.998)
    assert r.comp.director.land_requests == 0
    r.run(0.004)  # the first tick more than 1.0 s after the command
    assert r.comp.director.land_requests == 1 and r.mode == "normal"
    note = r.fs.timeline.notes[-1]
    assert note["kind"] == "ground_stream_lost" and 1.0 < note["t_us"] * 1e-6 - t_cmd * 1e-6 <= 1.002
    ev = [e for e in r.comp.events if "ground command stream lost" in e[3]]
    assert ev and ev[0][2] == Severity.CRITICAL and "action land" in ev[0][3]
    r.fs.note_ground_command("land")
    assert any("ground command stream back" in t for t in r.texts())


def test_the_emergency_ground_action_is_the_thesis_command_channel_loss() -> None:
    r = airborne_rig(FailsafeConfig(airframe=hummingbird(), ground_action=GroundLossAction.EMERGENCY))
    r.fs.note_ground_command()
    r.run(1.002)
    assert r.mode == "emergency_hover" and r.fs.timeline.transitions[-1].reason == "command_stream_lost"
    r.fs.note_ground_command()
    r.run(0.002)
    assert r.mode == "normal"


def test_the_report_ground_action_only_reports() -> None:
    r = airborne_rig(FailsafeConfig(airframe=hummingbird(), ground_action=GroundLossAction.REPORT))
    r.fs.note_ground_command()
    r.run(1.5)
    assert r.mode == "normal" and r.comp.director.land_requests == 0
    assert any("action report" in t for t in r.texts())


def test_every_zenoh_command_counts_as_ground_traffic_and_heartbeat_is_added() -> None:
    r = airborne_rig()
    called = []

    async def land(args: dict) -> dict:
        called.append(args)
        return {"phase": "landing"}

    cmds = r.fs.ground_commands({"land": land})
    assert set(cmds) == {"land", "heartbeat"}
    out = asyncio.run(cmds["heartbeat"]({}))
    assert out["failsafe"] == "normal"
    asyncio.run(cmds["land"]({"x": 1}))
    assert called == [{"x": 1}] and r.fs.ground.by_command == {"heartbeat": 1, "land": 1}


# ----------------------------------------------------------------------------------------- data channel
def test_the_update_stream_stalling_while_positioning_is_fine_lands_under_normal_control() -> None:
    r = airborne_rig()
    r.run(0.498, advance_estimate=False)
    assert r.mode == "normal"
    r.run(0.006, advance_estimate=False)
    assert r.mode == "controlled_landing" and r.comp.director.land_requests == 1
    assert r.sent("attitude") == [] and not r.fs.owns_setpoints  # normal control lands
    r.run(0.002)
    assert r.mode == "normal" and r.fs.timeline.transitions[-1].reason == "data_channel_restored"


def test_the_lateral_estimator_is_updated_at_10_hz_with_the_estimate_age_in_ticks() -> None:
    r = airborne_rig()
    seen = []
    orig = r.fs.lateral.apply_update
    r.fs.lateral.apply_update = lambda upd, age=None: seen.append((r.comp.t_us, age)) or orig(upd, age)
    r.run(1.0)
    times = np.diff([t for t, _ in seen])
    assert len(seen) == 10 and np.all(times == 100_000)
    assert {a for _, a in seen} == {0}  # the estimate is 1 ms old: half a tick, rounded to even
    seen.clear()
    r.run(0.2, est_age_us=9_000)
    assert [a for _, a in seen] == [4, 4]  # 9 ms old at 500 Hz


# ------------------------------------------------------------------------------- thrust calibration (4.31)
def test_the_hover_calibration_recovers_the_thrust_factors_of_4_31() -> None:
    quad = hummingbird()
    gamma = np.array([0.95, 0.97, 0.96, 0.98])
    f_true = np.full(4, quad.mass_kg * G / 4)  # stationary hover: zero moments, total m g
    cal = HoverThrustCalibrator(quad, window_s=2.0)
    assert not any(cal.add(k * 0.002, list(f_true / gamma), True) for k in range(1000))
    assert cal.add(2.0, list(f_true / gamma), True)  # the window is complete
    assert np.allclose(cal.gamma, gamma, atol=1e-9) and cal.collective_factor == pytest.approx(0.965)
    cal.add(3.0, list(f_true), False)  # motion resets the window; the factors stay
    assert cal.windows == 1 and np.allclose(cal.gamma, gamma)


def test_the_calibrated_factors_scale_the_emergency_collective() -> None:
    r = Rig()
    r.run(1.0, armed=False, in_air=False)
    u = 1.04 * 0.5 * G / 4 / 3.8  # PX4 hovers commanding 4 % more than m g (its rate loop's jitter)
    r.run(5.5, outputs=(u,) * 4)  # airborne: 3 s settling, then one 2 s stationary window
    assert r.fs.thrust_cal.windows >= 1 and r.fs.thrust_cal.collective_factor == pytest.approx(1 / 1.04)
    assert any("thrust factors (4.31)" in t for t in r.texts())
    r.run(0.004, uwb_age_s=1.0, outputs=(u,) * 4)
    thrust, _ = r.sent("attitude")[-1]  # type: ignore[misc]
    assert thrust == pytest.approx(1.04 * 0.5 * G / (4 * 3.8), rel=0.01)


def test_the_thrust_calibration_completes_in_a_hover_whose_body_rates_jitter() -> None:
    """PX4's hover on a noisy gyro jitters in roll and pitch rate (0.3 rad/s at its p95 on the P6 vehicle); the
    window is "stationary" by the estimate's speed alone, so the jitter does not empty it (a per-tick rate bound
    of 0.3 rad/s let no window complete in 3 of 12 `failsafe_uwb_cut` flights)."""
    r = Rig(quiet_imu=False)
    r.gyro_sd = 2.0  # rad/s per sample and axis: the [P4] estimator's filtered roll/pitch rate is above 0.3 rad/s
    r.run(1.0, armed=False, in_air=False)
    u = 1.04 * 0.5 * G / 4 / 3.8
    rates = []
    for _ in range(2750):  # 5.5 s airborne: 3 s settling, then one 2 s window
        r.run(0.002, outputs=(u,) * 4)
        rates.append(math.hypot(r.fs._lat.roll_rate_rad_s, r.fs._lat.pitch_rate_rad_s))
    assert np.mean(np.array(rates) > 0.3) > 0.5
    assert r.fs.thrust_cal.windows >= 1 and r.fs.thrust_cal.collective_factor == pytest.approx(1 / 1.04)


# ------------------------------------------------------------------------------------ propeller branch
def test_a_detected_single_loss_flies_the_relaxed_hover_with_per_motor_thrust() -> None:
    r = airborne_rig()
    r.fs.failed = frozenset({3})
    r.run(0.01, gyro=(0.0, 0.0, 0.0))
    assert r.mode == "relaxed_hover" and r.fs.owns_setpoints
    f = np.array(r.sent("motors")[-1])  # type: ignore[arg-type]
    # spin-up: the untilted opposing solution first (propellers 2 and 4 stopped), 2.45 N on 1 and 3
    assert f[1] == 0.0 and f[3] == 0.0 and np.allclose(f[[0, 2]], 2.45, rtol=0.1)
    assert r.fs.takes_landing()  # the director hands its landing over


def test_a_relaxed_landing_on_request_descends_and_cuts_the_motors_on_the_floor() -> None:
    r = airborne_rig()
    r.fs.failed = frozenset({1, 3})
    r.run(0.01)
    assert r.fs.takes_landing()
    z = 2.0
    while r.mode == "relaxed_hover" and z > -0.1:
        z -= 0.5 * 0.02
        r.run(0.02, pos=(0.0, 0.0, z))
    assert r.mode in ("idle", "normal") and z <= 0.08 + 1e-9
    assert any(e.reason == "landed" for e in r.fs.timeline.transitions)
    assert r.sent("motors")[-1] == (0.0, 0.0, 0.0, 0.0)


def test_a_loss_without_a_flyable_relaxed_hover_cuts_the_motors() -> None:
    r = airborne_rig()
    r.fs.failed = frozenset({2, 3})  # adjacent: 6.9 N > 3.8 N
    r.run(0.01)
    assert r.mode == "motors_off" and r.fs.timeline.transitions[-1].reason == "relaxed_hover_infeasible"
    assert r.sent("motors")[-1] == (0.0, 0.0, 0.0, 0.0)


def test_without_a_committed_table_any_detected_loss_cuts_the_motors() -> None:
    heavy = hummingbird().with_changes(name="p6", mass_kg=0.56)
    r = airborne_rig(FailsafeConfig(airframe=heavy))
    assert any("no precomputed relaxed-hover table" in t for t in r.texts())
    r.fs.failed = frozenset({3})
    r.run(0.01)
    assert r.mode == "motors_off"


def test_the_detector_switches_itself_off_when_the_imu_is_noisier_than_validated() -> None:
    # the signature-match ("residual") detector: validated to 0.02 rad/s, off at 0.1 rad/s
    residual = FailsafeConfig(detector_kind="residual")
    noisy = Rig(residual, quiet_imu=False)
    noisy.run(1.0, armed=False, in_air=False)
    noisy.run(0.01)
    assert noisy.fs.detector is None and any("detector off" in t for t in noisy.texts())
    assert noisy.fs.imu_noise is not None and noisy.fs.imu_noise[0] == pytest.approx(0.1, rel=0.1)
    quiet = Rig(residual)
    quiet.run(1.0, armed=False, in_air=False)
    quiet.run(0.01)
    assert quiet.fs.detector is not None and quiet.fs.imu_noise[0] == 0.0  # type: ignore[index]


def test_the_glr_detector_runs_at_every_sample_at_the_p6_noise_and_is_off_beyond_twice_its_configured_noise(
) -> None:
    from companion.failsafe.propeller_loss import GlrPropellerLossDetector

    p6 = Rig(quiet_imu=False)  # 0.1 rad/s at rest: the P6 roll/pitch figure the default configuration states
    p6.run(1.0, armed=False, in_air=False)
    p6.run(0.01)
    assert isinstance(p6.fs.detector, GlrPropellerLossDetector) and p6.fs._det_every == 1
    assert not any("detector off" in t for t in p6.texts())
    # a configuration claiming a 0.02 rad/s gyro: 0.1 measured is > 2x the stated noise, the threshold's
    # false-alarm rate would not hold: off, with the reason
    claimed = Rig(FailsafeConfig(imu_gyro_noise_rad_s=(0.02, 0.02, 0.02)), quiet_imu=False)
    claimed.run(1.0, armed=False, in_air=False)
    claimed.run(0.01)
    assert claimed.fs.detector is None and any("detector off" in t for t in claimed.texts())


# ------------------------------------------------------------------------------ timeline and telemetry
def test_transitions_become_events_timeline_entries_and_forced_failsafe_state_records() -> None:
    r = airborne_rig()
    r.run(0.01, uwb_age_s=1.0)
    ev = [e for e in r.comp.events if " -> " in e[3]]
    assert ev[-1][3] == "failsafe: normal -> emergency_hover: UWB positioning lost / estimator unhealthy"
    assert ev[-1][2] == Severity.CRITICAL
    meta = r.comp.recorder.meta["failsafe"]
    assert meta["timeline"][-1]["to"] == "emergency_hover" and meta["config"]["rate_hz"] == 500.0
    forced = [rec for rec, force in r.comp.tel.records if force]  # type: ignore[union-attr]
    rec = forced[-1]
    assert rec.mode == FailsafeMode.EMERGENCY_HOVER and rec.reason == FailsafeReason.POSITIONING_LOST
    assert rec.time_left_s == 2.0 and rec.since_us == rec.time_us == 2_002_000  # the transition tick
    assert decode_failsafe(encode_failsafe(rec)).mode == FailsafeMode.EMERGENCY_HOVER
    assert r.comp.tel.status["failsafe"] == "emergency_hover"  # type: ignore[union-attr]


def test_attach_refuses_a_runtime_scheduling_the_failsafe_at_another_rate() -> None:
    with pytest.raises(ValueError, match="failsafe_hz = 50 Hz but the failsafe runs at 500 Hz"):
        FailsafeTask(FailsafeConfig()).attach(FakeCompanion(failsafe_hz=50.0))


# ---------------------------------------------------------------------------------- actuator outputs
def test_servo_output_raw_is_decoded_into_normalised_outputs_thrust_and_commanded_speeds() -> None:
    spec = SPEC_BY_NAME["SERVO_OUTPUT_RAW"]
    frame = FrameEncoder(1, 1).encode(spec, spec.struct.pack(123456, 1323, 1000, 2000, 1500, 0, 0, 0, 0, 0,
                                                               0, 0, 0, 0, 0, 0, 0, 0))
    tap = ActuatorTap()
    (f,) = FrameParser().feed(frame)
    tap._on_servo(f, 7, [])
    a = tap.latest
    assert a is not None and a.t_us == 123456 and a.rx_us == 7
    assert a.u == pytest.approx((0.323, 0.0, 1.0, 0.5))
    m = MotorModel(hummingbird())
    thrust = m.thrust_N(a.u)
    assert thrust == pytest.approx([0.323 * 3.8, 0.2, 3.8, 1.9])  # f_min clamps a zero output
    w = m.speed_rad_s(thrust, 2.0)  # σ = (−1, 1, −1, 1): Ω = σ sqrt(f/κ_f) − r
    assert w[0] == pytest.approx(-math.sqrt(0.323 * 3.8 / 6.41e-6) - 2.0)
    assert w[1] == pytest.approx(math.sqrt(0.2 / 6.41e-6) - 2.0)
    disarmed = FrameEncoder(1, 1).encode(spec, spec.struct.pack(1, *([900] * 8), 0, *([0] * 8)))
    tap._on_servo(FrameParser().feed(disarmed)[0], 8, [])
    assert not tap.latest.armed  # type: ignore[union-attr]


# ------------------------------------------------------------------------------------- configuration
def test_the_failsafe_table_is_validated_with_one_line_errors(tmp_path) -> None:  # noqa: ANN001
    cfg = failsafe_config_from_mapping({"rate_hz": 400, "ground_action": "emergency", "mass_kg": 0.56})
    assert cfg.rate_hz == 400 and cfg.ground_action is GroundLossAction.EMERGENCY
    assert cfg.airframe.mass_kg == 0.56
    for doc, msg in (({"rate_hz": 5000}, "failsafe.rate_hz = 5000: expected a rate in Hz"),
                     ({"ground_action": "panic"}, "failsafe.ground_action = 'panic'"),
                     ({"airframe": "x500"}, "failsafe.airframe = 'x500'"),
                     ({"ratehz": 1}, "failsafe.ratehz: unknown key"),
                     ({"degraded_min_anchors": 2.5}, "failsafe.degraded_min_anchors = 2.5: expected an integer"),
                     ({"degraded_max_pos_std_m": -1}, "failsafe.degraded_max_pos_std_m = -1: expected a standard"),
                     ({"enabled": "yes"}, "failsafe.enabled = 'yes': expected true or false")):
        with pytest.raises(ConfigError, match=msg.replace("(", r"\(")):
            failsafe_config_from_mapping(doc)
    path = tmp_path / "vehicle.toml"
    path.write_text('[companion]\nfailsafe_hz = 500.0\n[failsafe]\nground_timeout_s = 2.5\n')
    assert load_failsafe_config(str(path)).ground_timeout_s == 2.5
    assert load_config(path).companion.failsafe_hz == 500.0  # the runtime's loader accepts the table
    bad = tmp_path / "bad.toml"
    bad.write_text('[failsafe]\nrate_hz = 5000\n')
    with pytest.raises(ConfigError, match=r"^.*bad\.toml: failsafe\.rate_hz = 5000: expected a rate in Hz"):
        load_failsafe_config(str(bad))
    with pytest.raises(ConfigError, match=r"nowhere\.toml: no such file"):
        load_failsafe_config(str(tmp_path / "nowhere.toml"))
    assert replace(FailsafeConfig(), thrust_full_N=12.0).full_thrust_N == 12.0


# ------------------------------------------------------------------------------ straight-flight plan
def test_the_straight_flight_reaches_v0_and_crosses_x0_after_the_ramp_and_the_first_cruise_second() -> None:
    v0, a = 4.0, 3.0
    x0 = start_x_m(v0, a, 1.0)
    legs = straight_flight_legs((x0, 0.0, 2.0), v0, accel_m_s2=a, cruise_before_s=1.0, settle_s=2.0)
    traj = legs[1].trajectory
    assert isinstance(traj, CruiseTrajectory)
    t_ramp = 1.5 * v0 / a
    p, v, acc = traj.sample(np.array([t_ramp, t_ramp + 1.0]))
    assert np.allclose(v[:, 0], v0) and p[1, 0] == pytest.approx(0.0, abs=1e-12)
    tt = np.linspace(0, traj.duration_s, 4001)
    p, v, acc = traj.sample(tt)
    assert acc[:, 0].max() == pytest.approx(a, rel=1e-3)  # the peak acceleration of the ramp
    assert np.allclose(np.gradient(p[:, 0], tt), v[:, 0], atol=2e-3)
    inner = np.array([0.3, 1.1, 2.5, 5.0, 7.3])  # inside the phases (the smoothstep's jerk steps at the ends)
    h = 1e-6
    da = (traj.sample(inner + h)[2] - traj.sample(inner - h)[2])[:, 0] / (2 * h)
    assert np.allclose(da, traj.jerk(inner)[:, 0], atol=1e-4)
    assert v[-1, 0] == 0.0 and traj.end_state[0][0] == pytest.approx(p[-1, 0])


# ------------------------------------------------------------------------- timing: late is not lost
class _Backlog:
    """The link's IMU queue as the failsafe sees it: how many samples wait to be processed."""

    def __init__(self) -> None:
        self.n = 0

    def qsize(self) -> int:
        return self.n


@pytest.mark.parametrize("stall_s", [0.5, 2.0])
def test_a_stalled_companion_catching_up_in_the_air_stays_under_normal_control(stall_s: float) -> None:
    r = airborne_rig()
    q = _Backlog()
    r.comp.link.imu = q  # type: ignore[attr-defined]
    r.comp.t_us += round(stall_s * 1e6)  # the loop stalled: no tick, no IMU sample processed
    modes = set()
    n = round(stall_s * 1000)  # 1 kHz samples queued meanwhile, worked off at 4x real time
    while n > 0:
        q.n = n
        # while catching up the runtime's view is stale: IMU and UWB old, the estimate behind
        r.run(0.002, positioning_ok=False, uwb_age_s=stall_s, est_age_us=round(stall_s * 1e6))
        modes.add(r.mode)
        n -= 6  # 8 worked off per 2 ms tick, 2 new ones
    q.n = 0
    r.run(0.5)
    modes.add(r.mode)
    assert modes == {"degraded", "normal"} and r.mode == "normal"
    assert r.sent("attitude") == [] and r.sent("motors") == [] and not r.fs.owns_setpoints
    reasons = [e.reason for e in r.fs.timeline.transitions]
    assert reasons == ["inputs_late", "inputs_on_time"]
    assert r.fs.report()["late"]["episodes"] == 1


def test_a_stopped_imu_with_nothing_queued_is_a_lost_sensor() -> None:
    r = airborne_rig()
    r.comp.link.imu = _Backlog()  # type: ignore[attr-defined]
    r.run(0.01, positioning_ok=False)  # IMU stale, nothing waiting: the thesis' positioning-lost path
    assert r.mode == "emergency_hover" and r.fs.timeline.transitions[-1].reason == "positioning_lost"
