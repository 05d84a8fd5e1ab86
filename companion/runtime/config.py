"""Runtime configuration: frozen dataclasses loaded from TOML, every error one line naming key, value, unit.

A companion configuration file (all tables optional; missing keys keep their defaults)::

    [companion]
    estimator = "python"          # estimator backend: "python" | "c" (the C99 port, injected by the launcher)
    odometry_hz = 50.0            # ODOMETRY to the vehicle, Hz in [30, 50] (EKF2 wants < 200 ms gaps)
    setpoint_hz = 50.0            # offboard setpoints, Hz in [20, 100] (50 in the thesis)
    health_hz = 5.0               # estimator health evaluation + est/health, Hz in [1, 10]
    failsafe_hz = 50.0            # the failsafe task's rate, Hz in [0, 1000]; 0 = not scheduled
    state_hz = 100.0              # est/state telemetry + flight-log estimate rate, Hz in [1, 1000]
    sched_stats_hz = 1.0          # scheduler statistics (sched/stats), Hz in [0.1, 10]
    imu_stale_s = 0.02            # no IMU sample for this long: estimate flagged IMU_STALE, s
    connect_timeout_s = 15.0      # first HEARTBEAT of the vehicle, s
    command_timeout_s = 5.0       # bound on one command (arm, mode, takeoff, land) incl. PX4's retries, s
    telemetry = true              # publish over Zenoh ([telemetry] table, companion/telemetry/config.py)
    gyro_calibration = true       # learn the gyro offset at rest before arming (arming waits for 2 s of rest,
                                  # at most 5 s); false: no offset, no wait (the failsafe calibrates its own)

    [link]
    system_id = 1                 # our MAVLink identity (companion computer 1/191)
    component_id = 191
    target_system = 0             # 0 = the first autopilot that sends a HEARTBEAT
    imu_rate_hz = 1000.0          # HIGHRES_IMU requested = the estimator's prediction rate, Hz
    esc_rate_hz = 100.0           # ESC_STATUS requested (rotor speeds of the drag model), Hz
    uwb_rate_hz = 200.0           # UWB_RANGE expected (all anchors together, verified not requested), Hz
    odometry_frame = "frd"        # "frd" (MAV_FRAME_LOCAL_FRD, default) | "ned"
    signing_key_file = ""         # MAVLink 2 signing key (64 hex digits, chmod 600); "" = no signing

    [estimator]
    filter = "ekf"                # "ekf" (P6) | "ukfa" (P5)
    mode = "B"                    # "A" thesis-faithful P6 | "B" P5-corrected
    yaw_prior_rad = 0.0           # initial heading (ENU, from east towards north): no magnetometer indoors

    [vehicle]                     # what the estimator's model needs of the airframe ((6.4)-(6.7))
    mass_kg = 0.56
    kappa_f_N_s2 = 6.41e-6
    kappa_perp = -0.00011         # N/((rad/s)(m/s))
    kappa_par = -0.00023
    n_rotors = 4

    [[anchors]]                   # anchor positions are configuration (world ENU, m), not telemetry
    id = 0
    position_m = [-4.0, -3.0, 0.0]

    [flight]
    pattern = "hover"             # "hover" | "vertical_rectangle" | "fast_rectangle" | "none"
    center_m = [0.0, 0.0, 1.5]
    yaw_rad = 0.0
    hover_s = 60.0                # hover pattern length, s
    laps = 3
    width_m = 4.0
    height_m = 3.0
    speed_m_s = 1.0               # vertical rectangle
    edge_long_s = 2.2             # fast rectangle (rest-to-rest edges)
    edge_short_s = 1.9
    settle_s = 2.0                # hold before a pattern starts, s
    land = true
    max_flight_s = 0.0            # 0 = no limit; else the pattern is cut short to land in time
    goto_f_min_m_s2 = 7.0         # P1 input limits of goto moves (mass-normalised thrust, body rates)
    goto_f_max_m_s2 = 13.0
    goto_w_max_rad_s = 10.0
    setpoint_lead_s = 0.15        # the plan is sent this far ahead: PX4's acceleration-to-tilt lag (README)

    [telemetry]                   # see docs/telemetry.md

`load_config(path)` reads a file, `config_from_mapping(doc)` a parsed document. Errors are `ConfigError` with
one line, e.g. ``vehicle.toml: companion.odometry_hz = 60: expected a rate in Hz in [30, 50]``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from companion.telemetry.config import TelemetryConfig
from companion.telemetry.config import config_from_mapping as telemetry_from_mapping
from companion.tomlconfig import ConfigError, read_toml

__all__ = [
    "ESTIMATOR_BACKENDS",
    "PATTERNS",
    "ConfigError",
    "AnchorConfig",
    "CompanionConfig",
    "LinkSettings",
    "EstimatorSettings",
    "VehicleModel",
    "FlightConfig",
    "RuntimeConfig",
    "config_from_mapping",
    "load_config",
]

#: Estimator backends the launcher can inject ("c": the C99 port of firmware_port, loaded through ctypes).
ESTIMATOR_BACKENDS = ("python", "c")
PATTERNS = ("hover", "vertical_rectangle", "fast_rectangle", "none")

# The P6 defaults (companion.estimation.params holds the same numbers; repeated here as plain data so that
# this module stays importable without numpy).
_P6_ANCHORS = ((0, (-4.0, -3.0, 0.0)), (1, (4.0, -3.0, 0.0)), (2, (0.0, 4.0, 0.0)), (3, (-4.0, 3.0, 1.7)),
               (4, (4.0, 3.0, 1.7)))


def _num(where: str, v: Any, unit: str, lo: float | None = None, hi: float | None = None, *,
         lo_open: bool = False) -> float:
    ok = not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)
    if ok and lo is not None:
        ok = v > lo if lo_open else v >= lo
    if ok and hi is not None:
        ok = v <= hi
    if not ok:
        if lo is not None and hi is not None:
            rng = f" in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
        elif lo is not None:
            rng = f" {'>' if lo_open else '>='} {lo:g}"
        else:
            rng = ""
        raise ConfigError(f"{where} = {v!r}: expected {unit}{rng}")
    return float(v)


def _fnum(obj: Any, prefix: str, name: str, unit: str, lo: float | None = None, hi: float | None = None, *,
          lo_open: bool = False) -> None:
    """Validate ``obj.name`` as a number and store it as a float (TOML integers are fine where floats go)."""
    object.__setattr__(obj, name, _num(prefix + name, getattr(obj, name), unit, lo, hi, lo_open=lo_open))


def _int(where: str, v: Any, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ConfigError(f"{where} = {v!r}: expected an integer in [{lo}, {hi}]")
    return int(v)


def _choice(where: str, v: Any, choices: tuple[str, ...]) -> str:
    if v not in choices:
        raise ConfigError(f"{where} = {v!r}: expected one of {', '.join(repr(c) for c in choices)}")
    return str(v)


def _bool(where: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise ConfigError(f"{where} = {v!r}: expected true or false")
    return v


def _vec3(where: str, v: Any, unit: str) -> tuple[float, float, float]:
    if not isinstance(v, list | tuple) or len(v) != 3:
        raise ConfigError(f"{where} = {v!r}: expected 3 numbers in {unit}")
    return (_num(where, v[0], unit), _num(where, v[1], unit), _num(where, v[2], unit))


@dataclass(frozen=True, slots=True)
class CompanionConfig:
    """Rates and timeouts of the runtime's tasks (see the module docstring for each key)."""

    estimator: str = "python"
    odometry_hz: float = 50.0
    setpoint_hz: float = 50.0
    health_hz: float = 5.0
    failsafe_hz: float = 50.0
    state_hz: float = 100.0
    sched_stats_hz: float = 1.0
    imu_stale_s: float = 0.02
    connect_timeout_s: float = 15.0
    command_timeout_s: float = 5.0
    telemetry: bool = True
    gyro_calibration: bool = True

    def __post_init__(self) -> None:
        w = "companion."
        _choice(w + "estimator", self.estimator, ESTIMATOR_BACKENDS)
        _fnum(self, w, "odometry_hz", "a rate in Hz", 30, 50)
        _fnum(self, w, "setpoint_hz", "a rate in Hz", 20, 100)
        _fnum(self, w, "health_hz", "a rate in Hz", 1, 10)
        _fnum(self, w, "failsafe_hz", "a rate in Hz", 0, 1000)
        _fnum(self, w, "state_hz", "a rate in Hz", 1, 1000)
        _fnum(self, w, "sched_stats_hz", "a rate in Hz", 0.1, 10)
        _fnum(self, w, "imu_stale_s", "a time in s", 0.002, 1.0)
        _fnum(self, w, "connect_timeout_s", "a time in s", 0.0, 600, lo_open=True)
        _fnum(self, w, "command_timeout_s", "a time in s", 0.0, 60, lo_open=True)
        _bool(w + "telemetry", self.telemetry)
        _bool(w + "gyro_calibration", self.gyro_calibration)


@dataclass(frozen=True, slots=True)
class LinkSettings:
    """MAVLink identity and the streams the estimator needs."""

    system_id: int = 1
    component_id: int = 191
    target_system: int = 0
    imu_rate_hz: float = 1000.0
    esc_rate_hz: float = 100.0
    uwb_rate_hz: float = 200.0
    odometry_frame: str = "frd"
    signing_key_file: str = ""

    def __post_init__(self) -> None:
        w = "link."
        if not isinstance(self.signing_key_file, str):
            raise ConfigError(f"link.signing_key_file = {self.signing_key_file!r}: expected a path string")
        _int(w + "system_id", self.system_id, 1, 255)
        _int(w + "component_id", self.component_id, 1, 255)
        _int(w + "target_system", self.target_system, 0, 255)
        _fnum(self, w, "imu_rate_hz", "a rate in Hz", 50, 1000)
        _fnum(self, w, "esc_rate_hz", "a rate in Hz", 1, 1000)
        _fnum(self, w, "uwb_rate_hz", "a rate in Hz", 0, 2000)
        _choice(w + "odometry_frame", self.odometry_frame, ("frd", "ned"))


@dataclass(frozen=True, slots=True)
class EstimatorSettings:
    """Which filter, which tuning and how it starts.

    ``profile``: ``"reported"`` (default) takes each range's noise from the 1-sigma the radio reports
    (UWB_RANGE.range_std_m, floored), so the covariance is consistent with the actual error; ``"thesis"`` is the
    tuning of Mueller's thesis ([P6] §6: sigma 0.25 m for every range, a covariance 3-5x pessimistic against
    the emulated radio). See docs/estimation.md.
    """

    filter: str = "ekf"
    mode: str = "B"
    yaw_prior_rad: float = 0.0
    profile: str = "reported"
    #: per-anchor range biases as estimated states (docs/estimation.md §4b); off: they help only after a
    #: calibration flight through the room, and let a plain hover drift along the unobservable directions
    anchor_bias: bool = False
    #: with ``anchor_bias``: the known height (world z, m) of the vehicle's position while it rests on the ground
    #: before take-off (e.g. 0.0 on the floor the anchors are surveyed from), applied once as a reference that
    #: removes the vertical bias/position ambiguity; None (the default, key absent): unknown (docs/estimation.md §4b)
    anchor_bias_ground_z_m: float | None = None

    def __post_init__(self) -> None:
        _bool("estimator.anchor_bias", self.anchor_bias)
        z = self.anchor_bias_ground_z_m
        if z is not None and (not isinstance(z, (int, float)) or isinstance(z, bool) or not math.isfinite(z)
                              or abs(z) > 1000.0):
            raise ConfigError(f"estimator.anchor_bias_ground_z_m = {z!r}: expected a height in m (|z| <= 1000); "
                              "leave it out when the ground height is unknown")
        if self.anchor_bias and self.filter == "ukfa":
            raise ConfigError("estimator.anchor_bias = true: the anchor-bias states need filter = \"ekf\"")
        _choice("estimator.filter", self.filter, ("ekf", "ukfa"))
        _choice("estimator.mode", self.mode, ("A", "B"))
        _choice("estimator.profile", self.profile, ("reported", "thesis"))
        _fnum(self, "estimator.", "yaw_prior_rad", "an angle in rad", -2 * math.pi, 2 * math.pi)


@dataclass(frozen=True, slots=True)
class VehicleModel:
    """The airframe parameters of the estimator's model (P6 (6.4)-(6.7)); defaults: the P6 Hummingbird."""

    mass_kg: float = 0.56
    kappa_f_N_s2: float = 6.41e-6
    kappa_perp: float = -0.00011
    kappa_par: float = -0.00023
    n_rotors: int = 4

    def __post_init__(self) -> None:
        _fnum(self, "vehicle.", "mass_kg", "a mass in kg", 0.0, 1000, lo_open=True)
        _fnum(self, "vehicle.", "kappa_f_N_s2", "a thrust coefficient in N/(rad/s)^2", 0.0, 1.0,
             lo_open=True)
        _fnum(self, "vehicle.", "kappa_perp", "a drag coefficient in N/((rad/s)(m/s)) (<= 0)", -1.0, 0.0)
        _fnum(self, "vehicle.", "kappa_par", "a drag coefficient in N/((rad/s)(m/s)) (<= 0)", -1.0, 0.0)
        _int("vehicle.n_rotors", self.n_rotors, 1, 8)


@dataclass(frozen=True, slots=True)
class AnchorConfig:
    """One UWB anchor: the id the tag reports (UWB_RANGE ``anchor_id``) and its position, m, world ENU."""

    id: int
    position_m: tuple[float, float, float]

    def __post_init__(self) -> None:
        _int("anchors.id", self.id, 0, 65535)
        object.__setattr__(self, "position_m", _vec3(f"anchors[{self.id}].position_m", self.position_m, "m"))


@dataclass(frozen=True, slots=True)
class FlightConfig:
    """What the flight task flies (see the module docstring; patterns in `companion.runtime.mission`)."""

    pattern: str = "hover"
    center_m: tuple[float, float, float] = (0.0, 0.0, 1.5)
    yaw_rad: float = 0.0
    hover_s: float = 60.0
    laps: int = 3
    width_m: float = 4.0
    height_m: float = 3.0
    speed_m_s: float = 1.0
    edge_long_s: float = 2.2
    edge_short_s: float = 1.9
    settle_s: float = 2.0
    land: bool = True
    max_flight_s: float = 0.0
    goto_f_min_m_s2: float = 7.0
    goto_f_max_m_s2: float = 13.0
    goto_w_max_rad_s: float = 10.0
    setpoint_lead_s: float = 0.15

    def __post_init__(self) -> None:
        w = "flight."
        _choice(w + "pattern", self.pattern, PATTERNS)
        given = list(self.center_m) if isinstance(self.center_m, list | tuple) else self.center_m
        object.__setattr__(self, "center_m", _vec3(w + "center_m", given, "m"))
        if self.center_m[2] < 0.3:
            raise ConfigError(f"{w}center_m = {given!r}: expected a height z >= 0.3 m")
        _fnum(self, w, "yaw_rad", "an angle in rad", -2 * math.pi, 2 * math.pi)
        _fnum(self, w, "hover_s", "a time in s", 0, 86400)
        _int(w + "laps", self.laps, 0, 1000)
        _fnum(self, w, "width_m", "a length in m", 0.0, 100, lo_open=True)
        _fnum(self, w, "height_m", "a length in m", 0.0, 100, lo_open=True)
        _fnum(self, w, "speed_m_s", "a speed in m/s", 0.0, 10, lo_open=True)
        _fnum(self, w, "edge_long_s", "a time in s", 0.0, 600, lo_open=True)
        _fnum(self, w, "edge_short_s", "a time in s", 0.0, 600, lo_open=True)
        _fnum(self, w, "settle_s", "a time in s", 0, 600)
        _bool(w + "land", self.land)
        _fnum(self, w, "max_flight_s", "a time in s (0 = no limit)", 0, 86400)
        _fnum(self, w, "goto_f_min_m_s2", "a thrust in m/s^2", 0.0, 9.81, lo_open=True)
        _fnum(self, w, "goto_f_max_m_s2", "a thrust in m/s^2", 9.81, 100, lo_open=True)
        _fnum(self, w, "goto_w_max_rad_s", "a body rate in rad/s", 0.0, 100, lo_open=True)
        _fnum(self, w, "setpoint_lead_s", "a time in s", 0.0, 1.0)


def _default_anchors() -> tuple[AnchorConfig, ...]:
    return tuple(AnchorConfig(i, p) for i, p in _P6_ANCHORS)


@dataclass(frozen=True, slots=True)
class RuntimeConfig:
    """Everything `companion.runtime.app.run` needs."""

    companion: CompanionConfig = field(default_factory=CompanionConfig)
    link: LinkSettings = field(default_factory=LinkSettings)
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    vehicle: VehicleModel = field(default_factory=VehicleModel)
    anchors: tuple[AnchorConfig, ...] = field(default_factory=_default_anchors)
    flight: FlightConfig = field(default_factory=FlightConfig)
    telemetry: TelemetryConfig = field(default_factory=TelemetryConfig)

    def __post_init__(self) -> None:
        if len(self.anchors) < 4:
            raise ConfigError(f"anchors: {len(self.anchors)} given: expected at least 4 [[anchors]] "
                              "(3-D multilateration)")
        ids = [a.id for a in self.anchors]
        if len(set(ids)) != len(ids):
            dup = next(i for i in ids if ids.count(i) > 1)
            raise ConfigError(f"anchors.id = {dup}: used twice; expected distinct anchor ids")

    def with_(self, **changes: Any) -> RuntimeConfig:
        """A copy with whole sections replaced (validated again)."""
        return replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (flight-log metadata)."""
        def sect(obj: Any) -> dict[str, Any]:
            return {f.name: _plain(getattr(obj, f.name)) for f in fields(obj)}
        return {"companion": sect(self.companion), "link": sect(self.link), "estimator": sect(self.estimator),
                "vehicle": sect(self.vehicle),
                "anchors": [{"id": a.id, "position_m": list(a.position_m)} for a in self.anchors],
                "flight": sect(self.flight),
                "telemetry": {"prefix": self.telemetry.prefix, "vehicle": self.telemetry.vehicle,
                              "listen": list(self.telemetry.listen), "connect": list(self.telemetry.connect)}}


def _plain(v: Any) -> Any:
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


_SECTIONS: dict[str, type] = {"companion": CompanionConfig, "link": LinkSettings,
                              "estimator": EstimatorSettings, "vehicle": VehicleModel, "flight": FlightConfig}


def _section(name: str, cls: type, data: Any, base: Any) -> Any:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{name} = {data!r}: expected a table [{name}]")
    known = {f.name for f in fields(cls)}
    for k in data:
        if k not in known:
            raise ConfigError(f"{name}.{k}: unknown key (expected one of {', '.join(sorted(known))})")
    kw = dict(data)
    return replace(base, **kw)


def _anchors(data: Any) -> tuple[AnchorConfig, ...]:
    if not isinstance(data, list) or not all(isinstance(a, Mapping) for a in data):
        raise ConfigError(f"anchors = {data!r}: expected [[anchors]] tables with id and position_m")
    out = []
    for i, a in enumerate(data):
        unknown = sorted(set(a) - {"id", "position_m"})
        if unknown:
            raise ConfigError(f"anchors[{i}].{unknown[0]}: unknown key (expected id, position_m)")
        if "id" not in a or "position_m" not in a:
            raise ConfigError(f"anchors[{i}]: expected both id and position_m (m, world ENU)")
        out.append(AnchorConfig(_int(f"anchors[{i}].id", a["id"], 0, 65535),
                                _vec3(f"anchors[{i}].position_m", a["position_m"], "m")))
    return tuple(out)


def config_from_mapping(doc: Mapping[str, Any], *, base: RuntimeConfig | None = None) -> RuntimeConfig:
    """Build a `RuntimeConfig` from a parsed TOML document; tables not given keep ``base`` (or defaults)."""
    base = base or RuntimeConfig()
    if not isinstance(doc, Mapping):
        raise ConfigError(f"expected a TOML document, got {type(doc).__name__}")
    allowed = set(_SECTIONS) | {"anchors", "telemetry", "failsafe"}  # [failsafe]: companion.failsafe_runtime
    for k in doc:
        if k not in allowed:
            raise ConfigError(f"{k}: unknown table (expected one of {', '.join(sorted(allowed))})")
    kw: dict[str, Any] = {}
    for name, cls in _SECTIONS.items():
        if name in doc:
            kw[name] = _section(name, cls, doc[name], getattr(base, name))
    if "anchors" in doc:
        kw["anchors"] = _anchors(doc["anchors"])
    if "telemetry" in doc:
        kw["telemetry"] = telemetry_from_mapping(doc["telemetry"], where="telemetry", base=base.telemetry)
    try:
        return replace(base, **kw)
    except TypeError as err:  # a wrong type that the field checks did not catch
        raise ConfigError(str(err).splitlines()[0]) from None


def load_config(path: str | Path, *, base: RuntimeConfig | None = None) -> RuntimeConfig:
    """Load a companion configuration file (TOML); errors are one line naming the file and the key."""
    p = Path(path)
    doc = read_toml(p)
    try:
        return config_from_mapping(doc, base=base)
    except ConfigError as err:
        raise ConfigError(f"{p}: {err}") from None
