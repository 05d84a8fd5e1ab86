"""A stand-in for the runtime around `FailsafeTask`: a `FailsafeHost` (what `companion.runtime.app.Companion`
gives the failsafe: link with status and sends, landing requests, events, recorder metadata, telemetry) on a
fake clock. Used by the
unit tests of the failsafe task and by ``bench/bench_failsafe_e2e.py`` (the task's cost per tick)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np

from companion.estimation import Phase
from companion.estimation.estimator import Estimate, make_estimate
from companion.link import LinkState
from companion.runtime.components.failsafe import FailsafeInputs, FailsafeSettings


@dataclass
class FakeStatus:
    armed: bool = True
    mode: str = "OFFBOARD"
    in_air: bool = True


class _FakeCore:
    """The link core's decoder hook only (`VehicleLinkCore.set_decoder`)."""

    def __init__(self) -> None:
        self.decoders: dict[int, Any] = {}

    def set_decoder(self, msgid: int, handler: Any) -> None:
        self.decoders[msgid] = handler


@dataclass
class FakeLink:
    status: FakeStatus = field(default_factory=FakeStatus)
    sent: list[tuple[str, Any]] = field(default_factory=list)
    keep: bool = True
    core: Any = field(default_factory=lambda: _FakeCore())

    def send_attitude_target(self, *, thrust: float, body_rate_flu_rad_s: Any = None,
                             q_enu_flu: Any = None) -> None:
        if self.keep:
            self.sent.append(("attitude", (thrust, tuple(body_rate_flu_rad_s))))

    def send_motor_thrust(self, thrust_n: Any) -> None:
        if self.keep:
            self.sent.append(("motors", tuple(thrust_n)))

    async def set_mode(self, mode: str) -> None:
        self.sent.append(("mode", mode))
        self.status.mode = mode

    async def disarm(self, *, force: bool = False) -> None:
        self.sent.append(("disarm", force))
        self.status.armed = False


class FakeDirector:
    def __init__(self) -> None:
        self.land_requests = 0

    def request_land(self) -> None:
        self.land_requests += 1


class FakeTelemetry:
    def __init__(self) -> None:
        self.records: list[tuple[Any, bool]] = []
        self.status: dict[str, Any] = {}

    def publish(self, rec: Any, *, force: bool = False) -> bool:
        self.records.append((rec, force))
        return True

    def set_status(self, **kw: Any) -> None:
        self.status.update(kw)


class FakeCompanion:
    """A `FailsafeHost` for `FailsafeTask` (attach, events, landing requests, telemetry, recorder meta)."""

    def __init__(self, failsafe_hz: float = 500.0, imu_rate_hz: float = 1000.0,
                 telemetry: bool = False) -> None:
        self.settings = FailsafeSettings(failsafe_hz=failsafe_hz, imu_rate_hz=imu_rate_hz, n_rotors=4,
                                         kappa_par=0.0, command_timeout_s=5.0)
        self.rotor_spin: tuple[int, ...] | None = None
        self.link = FakeLink()
        self.director = FakeDirector()
        self.tel = FakeTelemetry() if telemetry else None
        self.recorder = SimpleNamespace(meta={})
        self.events: list[tuple[int, str, int, str]] = []
        self.t_us = 0
        self.pos = np.array([0.0, 0.0, 0.0])
        self.setpoints_now = 0

    @property
    def publishing(self) -> bool:
        return self.tel is not None

    def vehicle_time_us(self) -> int:
        return self.t_us

    def request_land(self) -> None:
        self.director.request_land()

    def set_rotor_spin(self, spin: tuple[int, ...]) -> None:
        self.rotor_spin = tuple(spin)

    def publish(self, record: Any, *, force: bool = False) -> None:
        if self.tel is not None:
            self.tel.publish(record, force=force)

    def set_status(self, **fields: Any) -> None:
        if self.tel is not None:
            self.tel.set_status(**fields)

    def set_meta(self, key: str, value: Any) -> None:
        self.recorder.meta[key] = value

    def event(self, source: str, severity: int, text: str) -> None:
        self.events.append((self.t_us, source, int(severity), text))

    def estimate_position(self) -> tuple[float, float, float]:
        return (float(self.pos[0]), float(self.pos[1]), float(self.pos[2]))

    def send_setpoint_now(self) -> None:
        self.setpoints_now += 1

    def texts(self, source: str = "failsafe") -> list[str]:
        return [e[3] for e in self.events if e[1] == source]


def estimate(t_us: int, pos: Any = (0.0, 0.0, 2.0), vel: Any = (0.0, 0.0, 0.0),
             q: Any = (1.0, 0.0, 0.0, 0.0)) -> Estimate:
    qa = np.asarray(q, dtype=float)
    w, x, y, z = qa
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    rho = R.T @ np.asarray(vel, dtype=float)  # the body-frame velocity whose world velocity is ``vel``
    return make_estimate(int(t_us), pos, rho, qa, np.eye(9) * 1e-4, Phase.FLIGHT)


def inputs(t_us: int, *, est: Estimate | None = None, positioning_ok: bool = True, uwb_age_s: float = 0.005,
           armed: bool = True, in_air: bool = True, gyro: Any = (0.0, 0.0, 0.0),
           accel: Any = (0.0, 0.0, 9.81), health: Any = None) -> FailsafeInputs:
    return FailsafeInputs(t_us=int(t_us), estimate=est if est is not None else estimate(t_us - 1000),
                          health=health, healthy=positioning_ok, positioning_ok=positioning_ok,
                          link_state=LinkState.CONNECTED, heartbeat_age_s=0.5, imu_age_s=0.001,
                          gyro_flu_rad_s=tuple(gyro), accel_flu_m_s2=tuple(accel), armed=armed, in_air=in_air,
                          uwb_age_s=uwb_age_s)


def imu(t_us: int, gyro: Any = (0.0, 0.0, 0.0), accel: Any = (0.0, 0.0, 9.81)) -> Any:
    return SimpleNamespace(t_us=int(t_us), gyro_flu_rad_s=tuple(gyro), accel_flu_m_s2=tuple(accel))


__all__ = ["FakeCompanion", "FakeLink", "estimate", "imu", "inputs", "math"]
