"""Offline flight of a scenario: the vehicle core flown by the truth-feedback controller, recorded to a log.

``fly(load_scenario("hover"))`` returns a :class:`~uwbproto.flightlog.FlightLog` with the truth and every sensor
sample; the estimator replays such logs. This is a plain loop over integer-microsecond steps (no event loop,
no I/O) and is bit-reproducible for a given scenario seed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from sitl.flightlog import FlightRecorder
from sitl.patterns import build_reference
from sitl.scenario import Scenario
from sitl.truth_controller import TruthController
from sitl.vehicle import SimVehicle
from uwbproto.flightlog import FlightLog

__all__ = ["FlightSummary", "fly", "summarise"]

CONTROLLER_RATE_HZ = 500.0


@dataclass(frozen=True, slots=True)
class FlightSummary:
    scenario: str
    seed: int
    duration_s: float
    peak_speed_m_s: float
    max_tilt_deg: float
    tracking_rms_m: float
    imu_samples: int
    ranges: int
    ranges_by_kind: dict[str, int]
    uwb_range_error_std_m: float
    uwb_range_error_mean_m: float
    crashed: bool
    events: list[str]

    def lines(self) -> list[str]:
        kinds = ", ".join(f"{k} {v}" for k, v in self.ranges_by_kind.items() if v)
        out = [
            f"scenario {self.scenario} (seed {self.seed}): {self.duration_s:.1f} s simulated",
            f"  peak speed {self.peak_speed_m_s:.2f} m/s, max tilt {self.max_tilt_deg:.1f} deg, "
            f"tracking RMS {self.tracking_rms_m * 1000:.0f} mm",
            f"  IMU samples {self.imu_samples}, UWB ranges {self.ranges} ({kinds})",
            f"  nominal range error: mean {self.uwb_range_error_mean_m * 1000:+.1f} mm, "
            f"std {self.uwb_range_error_std_m * 1000:.1f} mm",
            f"  outcome: {'CRASHED' if self.crashed else 'ok'}",
        ]
        out += [f"  event: {e}" for e in self.events]
        return out


def fly(scenario: Scenario, *, progress: Callable[[float], None] | None = None) -> FlightLog:
    """Fly ``scenario`` with the truth-feedback controller and return the flight log.

    ``progress`` (optional) is called with the fraction done, about every 5 % of simulated time.
    """
    vehicle = SimVehicle(scenario)
    af = scenario.vehicle
    mission = scenario.mission
    trajectory = build_reference(mission, scenario.initial_position_m, scenario.duration_s)
    controller = TruthController(af)
    recorder = FlightRecorder(af.n_rotors, np.array([a.position_m for a in scenario.anchors]))
    ctrl_period_us = round(1e6 / CONTROLLER_RATE_HZ)
    dt_ctrl = ctrl_period_us * 1e-6
    # Ornstein–Uhlenbeck commanded-acceleration disturbance: "corrective motions" (docs/estimation.md)
    decay = math.exp(-dt_ctrl / mission.disturbance_tau_s)
    kick = mission.disturbance_m_s2 * math.sqrt(1.0 - decay * decay)
    disturbance = np.zeros(3)
    rng = vehicle.rng_misc
    end_us = scenario.duration_us
    next_report = 0.05
    t_us = 0
    while t_us < end_us:
        if t_us % ctrl_period_us == 0:
            ref = trajectory.at(t_us * 1e-6)
            recorder.add_setpoint(t_us, ref.position_m, ref.velocity_m_s, ref.acceleration_m_s2)
            if ref.armed and not vehicle.crashed:
                disturbance = decay * disturbance + kick * rng.standard_normal(3)
            pos, vel, quat, omega, _ = vehicle.quad.kinematics()
            cmd = controller.command(np.array(pos), np.array(vel), np.array(quat), np.array(omega), ref,
                                     disturbance if ref.armed else None, sum(vehicle.quad.rotor_speeds()))
            vehicle.set_rotor_commands(cmd)
        out = vehicle.step()
        t_us = out.t_us
        if out.imu is not None:
            recorder.add_imu(out.imu)
        if out.esc is not None:
            recorder.add_esc(out.esc)
        if out.truth is not None:
            tr = out.truth
            recorder.add_truth(tr.t_us, tr.position_m, tr.velocity_m_s, tr.quat_wxyz, tr.omega_rad_s,
                               tr.acceleration_m_s2)
        for m in out.ranges:
            recorder.add_range(m)
        if progress is not None and t_us >= next_report * end_us:
            progress(t_us / end_us)
            next_report += 0.05
    meta: dict[str, Any] = {
        "scenario": scenario.name,
        "seed": scenario.seed,
        "source": scenario.source,
        "vehicle": af.summary(),
        "imu": {"rate_hz": scenario.imu.rate_hz, "gyro_var_rad2_s2": list(scenario.imu.gyro_noise_var_rad2_s2),
                "accel_var_m2_s4": list(scenario.imu.accel_noise_var_m2_s4)},
        "esc": {"rate_hz": scenario.esc.rate_hz},
        "uwb": {"rate_hz": scenario.uwb.rate_hz, "sigma_m": scenario.uwb.sigma_m,
                "anchor_ids": [a.id for a in scenario.anchors],
                "anchor_bias_m": [a.bias_m for a in scenario.anchors],
                "reply_delay_s": scenario.uwb.reply_delay_s, "exchanges": vehicle.uwb.exchanges,
                "dropouts": vehicle.uwb.dropouts},
        "mocap": {"rate_hz": scenario.mocap_rate_hz},
        "mission": {"pattern": mission.pattern, "center_m": list(mission.center_m), "laps": mission.laps,
                    "ground_s": mission.ground_s, "takeoff_s": mission.takeoff_s},
        "events": [{"t_us": e.t_us, "kind": e.kind, "detail": e.detail} for e in vehicle.events],
        "crashed": vehicle.crashed,
    }
    return recorder.finish(meta)


def summarise(log: FlightLog) -> FlightSummary:
    """Headline numbers of a flight log."""
    q = log.truth_quat_wxyz
    tilt = np.degrees(np.arccos(np.clip(1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1, 1))) if len(q) else np.zeros(1)
    # tracking error at the truth times against the setpoint held at that time
    if len(log.setpoint_t_us) and len(log.truth_t_us):
        k = np.searchsorted(log.setpoint_t_us, log.truth_t_us, side="right") - 1
        err = np.linalg.norm(log.truth_pos_m - log.setpoint_pos_m[np.clip(k, 0, None)], axis=1)
        airborne = log.truth_pos_m[:, 2] > 0.05
        tracking = float(np.sqrt(np.mean(err[airborne] ** 2))) if np.any(airborne) else 0.0
    else:
        tracking = 0.0
    nominal = log.uwb_kind == 0
    rerr = (log.uwb_range_m - log.uwb_true_range_m)[nominal]
    names = ["nominal", "small", "medium", "large", "nlos", "garbage"]
    counts = {names[k]: int(np.sum(log.uwb_kind == k)) for k in range(len(names))}
    return FlightSummary(
        scenario=str(log.meta.get("scenario")),
        seed=int(log.meta.get("seed", 0)),
        duration_s=log.duration_s(),
        peak_speed_m_s=log.peak_speed_m_s(),
        max_tilt_deg=float(np.max(tilt)) if len(tilt) else 0.0,
        tracking_rms_m=tracking,
        imu_samples=len(log.imu_t_us),
        ranges=len(log.uwb_t_us),
        ranges_by_kind=counts,
        uwb_range_error_std_m=float(np.std(rerr)) if len(rerr) else math.nan,
        uwb_range_error_mean_m=float(np.mean(rerr)) if len(rerr) else math.nan,
        crashed=bool(log.meta.get("crashed", False)),
        events=[f"{e['t_us'] / 1e6:.3f} s {e['kind']} {e['detail']}".rstrip() for e in log.meta.get("events", [])],
    )
