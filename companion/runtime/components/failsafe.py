"""The failsafe's port: its protocol, the "off" object, its inputs and what it sees of the runtime.

`FailsafePort` is everything the runtime calls on a failsafe (`companion.failsafe_runtime.FailsafeTask`
implements it); `NullFailsafe` is the failsafe switched off. The runtime calls every member unconditionally —
no capability discovery. In the other direction the failsafe sees the runtime only through `FailsafeHost`.
"""

from __future__ import annotations

import math
from collections.abc import Awaitable, Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

from companion.estimation.estimator import Estimate
from companion.estimation.supervisor import HealthSummary
from companion.link import ImuSample, LinkState

__all__ = ["FailsafeInputs", "FailsafeSettings", "FailsafeHost", "FailsafePort", "NullFailsafe", "CommandHandler"]

CommandHandler = Callable[[dict[str, Any]], Awaitable[Any]]


class FailsafeInputs(NamedTuple):
    """The signals the failsafe runs on, taken at vehicle time ``t_us`` (immutable).

    ``positioning_ok``: the estimate is initialised, healthy (UWB ranges fused, consistent), fresh (IMU within
    ``imu_stale_s``) and the vehicle link is up — the position feedback loop of Mueller, PhD thesis, ETH Zurich
    2018, [P4] is closed.

    A named tuple, not a frozen dataclass: the runtime builds one per failsafe tick (500 Hz), and a frozen
    dataclass's ``__init__`` sets each of the 13 fields through ``object.__setattr__`` (4.8 µs against 0.6 µs measured
    for one construction). Fields by name as before; ``_replace`` instead of ``dataclasses.replace``.
    """

    t_us: int
    estimate: Estimate | None
    health: HealthSummary | None
    healthy: bool
    positioning_ok: bool
    link_state: LinkState
    heartbeat_age_s: float
    imu_age_s: float
    gyro_flu_rad_s: tuple[float, float, float]
    accel_flu_m_s2: tuple[float, float, float]
    armed: bool
    in_air: bool
    #: age of the last valid UWB range (vehicle time now − its stamp), s; inf before the first
    uwb_age_s: float = math.inf


@dataclass(frozen=True, slots=True)
class FailsafeSettings:
    """What the failsafe is told about the runtime's configuration when it is attached."""

    failsafe_hz: float
    imu_rate_hz: float
    n_rotors: int
    kappa_par: float
    command_timeout_s: float
    #: the vehicle's horizontal rotor-drag coefficient κ⊥ of [P6] (6.5), N/((rad/s)(m/s)) (≤ 0; 0 = unknown)
    kappa_perp: float = 0.0
    #: the runtime subtracts its gyro offset learned at rest (companion/runtime/imu_calibration.py) from every
    #: IMU sample before ``on_imu`` and the failsafe inputs: the failsafe's own at-rest bias is not applied on top
    gyro_offset_upstream: bool = False


class FailsafeHost(Protocol):
    """What the runtime offers the failsafe (given to `FailsafePort.attach`)."""

    @property
    def link(self) -> Any: ...

    @property
    def settings(self) -> FailsafeSettings: ...

    @property
    def publishing(self) -> bool: ...

    def vehicle_time_us(self) -> int: ...

    def event(self, source: str, severity: int, text: str) -> None: ...

    def estimate_position(self) -> tuple[float, float, float] | None: ...

    def request_land(self) -> None: ...

    def send_setpoint_now(self) -> None: ...

    def set_rotor_spin(self, spin: tuple[int, ...]) -> None: ...

    def publish(self, record: Any, *, force: bool = False) -> None: ...

    def decimates(self, topic: Any, t_us: int, change: object = None) -> bool: ...

    def set_status(self, **fields: Any) -> None: ...

    def set_meta(self, key: str, value: Any) -> None: ...


class FailsafePort(Protocol):
    """Everything the runtime calls on a failsafe.

    ``stream_rates_hz``: extra MAVLink streams to request; ``attach(host)``: once, when the vehicle is
    connected; ``serve()``: a coroutine run in the runtime's TaskGroup until cancelled (or returning at once);
    ``on_imu(sample, esc)``: every IMU sample with the ESC sample pushed with it (or None); ``on_imu_block(samples,
    escs)``: the same for a block of samples in time order (equal to ``on_imu`` pair by pair); ``step(inputs)``: at
    ``companion.failsafe_hz``; ``owns_setpoints``: True while it commands the vehicle (the setpoint task sends
    nothing); ``landed``: its landing ended and the motors are cut (the estimator's ground model);
    ``ground_commands(commands)``: wraps the Zenoh ``cmd/*`` handlers; ``takes_landing()``: the flight director
    hands its landing over when True.
    """

    @property
    def stream_rates_hz(self) -> Mapping[str, float]: ...

    @property
    def owns_setpoints(self) -> bool: ...

    @property
    def landed(self) -> bool: ...

    def attach(self, host: FailsafeHost) -> None: ...

    async def serve(self) -> None: ...

    def on_imu(self, sample: ImuSample, esc: Any) -> None: ...

    def on_imu_block(self, samples: Sequence[ImuSample], escs: Sequence[Any]) -> None: ...

    def step(self, inputs: FailsafeInputs) -> None: ...

    def ground_commands(self, commands: Mapping[str, CommandHandler]) -> dict[str, CommandHandler]: ...

    def takes_landing(self) -> bool: ...


class NullFailsafe:
    """The failsafe switched off: requests nothing, never commands, never lands."""

    stream_rates_hz: Mapping[str, float] = {}
    owns_setpoints = False
    landed = False

    def attach(self, host: FailsafeHost) -> None:
        pass

    async def serve(self) -> None:
        return None

    def on_imu(self, sample: ImuSample, esc: Any) -> None:
        pass

    def on_imu_block(self, samples: Sequence[ImuSample], escs: Sequence[Any]) -> None:
        pass

    def step(self, inputs: FailsafeInputs) -> None:
        pass

    def ground_commands(self, commands: Mapping[str, CommandHandler]) -> dict[str, CommandHandler]:
        return dict(commands)

    def takes_landing(self) -> bool:
        return False
