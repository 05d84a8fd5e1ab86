"""Scenario files: what to simulate (TOML → frozen dataclasses, validated key by key).

A scenario names the vehicle preset, the anchors, sensor noise, the seed, the initial state, the reference the
truth-feedback controller flies, and a time-triggered fault schedule. ``docs/scenarios.md`` documents every key;
``sitl/scenarios/*.toml`` are the bundled ones. Loading never raises anything but :class:`ScenarioError` (a
``ValueError`` whose text is one line naming the file, the key, the value and what was expected).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sitl.airframes import load_airframe
from sitl.config import ConfigError, Section, merge_overrides, read_toml
from sitl.physics.airframe import Airframe
from sitl.sensors.esc import EscParams
from sitl.sensors.imu import ImuParams
from sitl.sensors.navsensors import BaroParams, GpsParams, MagParams
from sitl.sensors.uwb import P6_DEFAULT_ANCHORS, Anchor, UwbParams
from uwbproto.mavlink import RAD_S_PER_RPM

__all__ = [
    "FAULT_KINDS",
    "FaultEvent",
    "MissionConfig",
    "PhysicsConfig",
    "Px4Config",
    "Scenario",
    "ScenarioError",
    "SCENARIO_DIR",
    "list_scenarios",
    "load_scenario",
    "parse_scenario",
]

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"


class ScenarioError(ConfigError):
    """A scenario file or override is invalid (one-line message)."""


@dataclass(frozen=True, slots=True)
class PhysicsConfig:
    rate_hz: float = 1000.0
    integrator: str = "rk2"
    wind_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    crash_speed_m_s: float = 3.0
    crash_tilt_rad: float = math.radians(60.0)

    @property
    def dt_us(self) -> int:
        return round(1e6 / self.rate_hz)


@dataclass(frozen=True, slots=True)
class MissionConfig:
    """The reference flown by the truth-feedback controller (see ``sitl.patterns``)."""

    pattern: str = "hover"  # idle | hover | vertical_rectangle | fast_rectangle
    center_m: tuple[float, float, float] = (0.0, 0.0, 1.5)
    yaw_rad: float = 0.0
    ground_s: float = 3.0
    takeoff_s: float = 3.0
    laps: int = 5
    width_m: float = 4.0
    height_m: float = 3.0
    speed_m_s: float = 1.0
    edge_long_s: float = 2.2
    edge_short_s: float = 1.9
    land: bool = False
    disturbance_m_s2: float = 0.3
    disturbance_tau_s: float = 0.5


@dataclass(frozen=True, slots=True)
class Px4Config:
    """How the emulated PX4 (``uwb-sitl serve`` and the embedded companion runs) is set up."""

    profile: str = "headless"  # "headless" (documented defaults for scripts) | "strict" (PX4 v1.16 SIH as captured)
    aiding: str = "gps"  # "gps" (plain SITL) | "vision" (navigate on the companion's ODOMETRY; GPS off)
    home_lat_deg: float = 47.397742  # PX4 SITL's default home (Zurich)
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    battery_capacity_wh: float = 25.0
    battery_min_remaining: float = 0.5
    params: tuple[tuple[str, float], ...] = ()  # PX4 parameter overrides, validated against the v1.16 table
    signing_key_hex: str = ""  # 64 hex digits: MAVLink 2 signing on, unsigned commands refused
    allocation: str = "motor"  # torque normalisation of the control allocation: "motor" | "px4" (sitl.fc.control)
    boot: str = "fast"  # "fast" (ready ~0.1 s after start) | "px4" (PX4 v1.16 SITL's boot timeline, sitl.fc.boot)


FAULT_KINDS: dict[str, str] = {
    "propeller_loss": "rotor (1-based): the propeller comes off (no thrust, torque or inertia)",
    "motor_off": "rotor (1-based): the motor stops",
    "uwb_dropout": "anchors (list of ids): no replies from these anchors",
    "uwb_nlos": "anchors (list of ids), bias_m: non-line-of-sight, ranges too long",
    "uwb_outliers": "size (small|medium|large), rate (0..1): extra outliers",
    "uwb_off": "the tag stops ranging",
    "uwb_garbage": "the tag reports random ranges",
    "imu_off": "no IMU samples",
    "imu_stuck": "IMU output frozen",
    "gyro_bias": "value_rad_s (3 numbers): gyro bias step",
    "accel_bias": "value_m_s2 (3 numbers): accelerometer bias step",
    "wind": "velocity_m_s (3 numbers): constant wind, world frame",
    "gps_off": "no GPS fixes",
}


@dataclass(frozen=True, slots=True)
class FaultEvent:
    """A fault switched on at ``t_us`` for ``duration_us`` (None: until the end)."""

    t_us: int
    kind: str
    duration_us: int | None = None
    rotor: int | None = None  # 1-based
    anchors: tuple[int, ...] = ()
    bias_m: float = 0.0
    size: str = ""
    rate: float = 0.0
    vector: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def describe(self) -> str:
        extra = []
        if self.rotor is not None:
            extra.append(f"rotor {self.rotor}")
        if self.anchors:
            extra.append(f"anchors {list(self.anchors)}")
        if self.size:
            extra.append(f"{self.size} rate {self.rate:g}")
        if self.kind == "uwb_nlos":
            extra.append(f"bias {self.bias_m:g} m")
        if self.kind in ("gyro_bias", "accel_bias", "wind"):
            extra.append(f"{list(self.vector)}")
        return " ".join([self.kind, *extra])


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    description: str
    seed: int
    duration_s: float
    vehicle: Airframe
    physics: PhysicsConfig
    initial_position_m: tuple[float, float, float]
    initial_yaw_rad: float
    imu: ImuParams
    esc: EscParams
    mocap_rate_hz: float
    uwb: UwbParams
    anchors: tuple[Anchor, ...]
    mission: MissionConfig
    faults: tuple[FaultEvent, ...] = field(default_factory=tuple)
    source: str = ""
    gps: GpsParams = GpsParams()
    mag: MagParams = MagParams()
    baro: BaroParams = BaroParams()
    px4: Px4Config = Px4Config()

    @property
    def duration_us(self) -> int:
        return round(self.duration_s * 1e6)

    def anchor_index(self, anchor_id: int) -> int:
        for i, a in enumerate(self.anchors):
            if a.id == anchor_id:
                return i
        raise KeyError(anchor_id)


# --------------------------------------------------------------------------------------------- parsing --
def _tuple3(v: Any) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _parse_anchors(s: Section) -> tuple[Anchor, ...]:
    tables = s.tables("anchor")
    if tables:
        anchors = []
        for t in tables:
            anchors.append(Anchor(id=t.integer("id", ge=0), position_m=_tuple3(t.vector("position_m", 3, "m")),
                                  bias_m=t.number("bias_m", "m", 0.0)))
            t.finish()
        ids = [a.id for a in anchors]
        if len(set(ids)) != len(ids):
            raise s.error("anchor", ids, "unique anchor ids")
    else:
        preset = s.string("anchor_set", "p6", choices=("p6",))
        anchors = [Anchor(i, p) for i, p in enumerate(P6_DEFAULT_ANCHORS)] if preset == "p6" else []
    if s.has("anchor_bias_m"):
        bias = s.vector("anchor_bias_m", len(anchors), "m")
        anchors = [Anchor(a.id, a.position_m, a.bias_m + float(b)) for a, b in zip(anchors, bias, strict=True)]
    return tuple(anchors)


def _parse_uwb(s: Section) -> UwbParams:
    d = UwbParams()
    rate = s.number("rate_hz", "Hz", d.rate_hz, gt=0)
    reply = s.number("reply_delay_s", "s", d.reply_delay_s, gt=0)
    proc = s.number("processing_delay_s", "s", d.processing_delay_s, ge=0)
    if 2 * reply + proc >= 1.0 / rate:
        raise s.error("rate_hz", rate, f"a rate whose slot (1/rate_hz) is longer than one exchange "
                                         f"(2 x reply_delay_s + processing_delay_s = {2 * reply + proc:g} s)")
    return UwbParams(
        rate_hz=rate,
        reply_delay_s=reply,
        timestamp_noise_s=s.number("timestamp_noise_s", "s", d.timestamp_noise_s, ge=0),
        clock_ppm_max=s.number("clock_ppm_max", "ppm", d.clock_ppm_max, ge=0),
        clock_random_walk_ppm_sqrt_s=s.number("clock_random_walk_ppm_sqrt_s", "ppm/sqrt(s)",
                                              d.clock_random_walk_ppm_sqrt_s, ge=0),
        delta_q_filter_gain=s.number("delta_q_filter_gain", "", d.delta_q_filter_gain, gt=0, le=1),
        delta_q_gate_s=s.number("delta_q_gate_s", "s", d.delta_q_gate_s, gt=0),
        compensate_delta_q=s.boolean("compensate_delta_q", d.compensate_delta_q),
        processing_delay_s=proc,
        outlier_rate_small=s.number("outlier_rate_small", "probability per range", 0.0, ge=0, le=1),
        outlier_rate_medium=s.number("outlier_rate_medium", "probability per range", 0.0, ge=0, le=1),
        outlier_rate_large=s.number("outlier_rate_large", "probability per range", 0.0, ge=0, le=1),
        timestamp_outlier_rate=s.number("timestamp_outlier_rate", "probability per range", 0.0, ge=0, le=1),
        orientation_bias_m=s.number("orientation_bias_m", "m", 0.0),
    )


def _parse_imu(s: Section) -> ImuParams:
    d = ImuParams()
    return ImuParams(
        rate_hz=s.number("rate_hz", "Hz", d.rate_hz, gt=0),
        gyro_noise_var_rad2_s2=_tuple3(s.vector("gyro_noise_var_rad2_s2", 3, "rad^2/s^2", d.gyro_noise_var_rad2_s2,
                                                ge=0)),
        accel_noise_var_m2_s4=_tuple3(s.vector("accel_noise_var_m2_s4", 3, "m^2/s^4", d.accel_noise_var_m2_s4,
                                               ge=0)),
        gyro_bias_rad_s=_tuple3(s.vector("gyro_bias_rad_s", 3, "rad/s", d.gyro_bias_rad_s)),
        accel_bias_m_s2=_tuple3(s.vector("accel_bias_m_s2", 3, "m/s^2", d.accel_bias_m_s2)),
        gyro_scale_error=_tuple3(s.vector("gyro_scale_error", 3, "fraction", d.gyro_scale_error)),
        accel_scale_error=_tuple3(s.vector("accel_scale_error", 3, "fraction", d.accel_scale_error)),
        gyro_range_rad_s=s.number("gyro_range_rad_s", "rad/s", d.gyro_range_rad_s, gt=0),
        accel_range_m_s2=s.number("accel_range_m_s2", "m/s^2", d.accel_range_m_s2, gt=0),
        gyro_bias_random_walk_rad_s_sqrt_s=s.number("gyro_bias_random_walk_rad_s_sqrt_s", "rad/s/sqrt(s)",
                                                    d.gyro_bias_random_walk_rad_s_sqrt_s, ge=0),
        accel_bias_random_walk_m_s2_sqrt_s=s.number("accel_bias_random_walk_m_s2_sqrt_s", "m/s^2/sqrt(s)",
                                                    d.accel_bias_random_walk_m_s2_sqrt_s, ge=0),
    )


def _parse_mission(s: Section) -> MissionConfig:
    d = MissionConfig()
    return MissionConfig(
        pattern=s.string("pattern", d.pattern, choices=("idle", "hover", "vertical_rectangle", "fast_rectangle")),
        center_m=_tuple3(s.vector("center_m", 3, "m", d.center_m)),
        yaw_rad=s.number("yaw_rad", "rad", d.yaw_rad),
        ground_s=s.number("ground_s", "s", d.ground_s, ge=0),
        takeoff_s=s.number("takeoff_s", "s", d.takeoff_s, gt=0),
        laps=s.integer("laps", d.laps, ge=0),
        width_m=s.number("width_m", "m", d.width_m, gt=0),
        height_m=s.number("height_m", "m", d.height_m, gt=0),
        speed_m_s=s.number("speed_m_s", "m/s", d.speed_m_s, gt=0),
        edge_long_s=s.number("edge_long_s", "s", d.edge_long_s, gt=0),
        edge_short_s=s.number("edge_short_s", "s", d.edge_short_s, gt=0),
        land=s.boolean("land", d.land),
        disturbance_m_s2=s.number("disturbance_m_s2", "m/s^2", d.disturbance_m_s2, ge=0),
        disturbance_tau_s=s.number("disturbance_tau_s", "s", d.disturbance_tau_s, gt=0),
    )


def _parse_px4(s: Section) -> Px4Config:
    from sitl.mavlink.params import ParameterTable

    d = Px4Config()
    overrides = s.table("params")
    table = ParameterTable.load()
    pairs = []
    for name in overrides.keys():
        if name not in table:
            raise overrides.error(name, overrides.raw(name), "a PX4 v1.16 parameter name")
        spec = table.spec(name)
        if spec.ptype == "INT32":
            value: float = overrides.integer(name)
        else:
            value = overrides.number(name, "")
        problem = spec.check(value)
        if problem:
            raise overrides.error(name, value, problem)
        pairs.append((name, value))
    overrides.finish()
    key_hex = s.string("signing_key_hex", "")
    if key_hex and (len(key_hex) != 64 or any(c not in "0123456789abcdefABCDEF" for c in key_hex)):
        raise s.error("signing_key_hex", key_hex, "64 hexadecimal digits (a 32-byte key)")
    return Px4Config(
        profile=s.string("profile", d.profile, choices=("headless", "strict")),
        aiding=s.string("aiding", d.aiding, choices=("gps", "vision")),
        home_lat_deg=s.number("home_lat_deg", "deg", d.home_lat_deg, ge=-90, le=90),
        home_lon_deg=s.number("home_lon_deg", "deg", d.home_lon_deg, ge=-180, le=180),
        home_alt_m=s.number("home_alt_m", "m AMSL", d.home_alt_m),
        battery_capacity_wh=s.number("battery_capacity_wh", "Wh", d.battery_capacity_wh, gt=0),
        battery_min_remaining=s.number("battery_min_remaining", "fraction", d.battery_min_remaining, ge=0, le=1),
        params=tuple(pairs),
        signing_key_hex=key_hex,
        allocation=s.string("allocation", d.allocation, choices=("motor", "px4")),
        boot=s.string("boot", d.boot, choices=("fast", "px4")),
    )


def _parse_fault(s: Section, anchors: tuple[Anchor, ...], n_rotors: int) -> FaultEvent:
    kind = s.string("kind", choices=tuple(FAULT_KINDS))
    t_s = s.number("t_s", "s", ge=0)
    duration = s.number("duration_s", "s", None, gt=0) if s.has("duration_s") else None
    kw: dict[str, Any] = {}
    if kind in ("propeller_loss", "motor_off"):
        kw["rotor"] = s.integer("rotor", ge=1, le=n_rotors)
    elif kind in ("uwb_dropout", "uwb_nlos"):
        ids = s.raw("anchors")
        known = {a.id for a in anchors}
        if not isinstance(ids, list) or not ids or not all(isinstance(i, int) and i in known for i in ids):
            raise s.error("anchors", ids, f"a non-empty list of anchor ids out of {sorted(known)}")
        kw["anchors"] = tuple(ids)
        if kind == "uwb_nlos":
            kw["bias_m"] = s.number("bias_m", "m", 0.5, gt=0)
    elif kind == "uwb_outliers":
        kw["size"] = s.string("size", choices=("small", "medium", "large"))
        kw["rate"] = s.number("rate", "probability per range", ge=0, le=1)
    elif kind == "gyro_bias":
        kw["vector"] = _tuple3(s.vector("value_rad_s", 3, "rad/s"))
    elif kind == "accel_bias":
        kw["vector"] = _tuple3(s.vector("value_m_s2", 3, "m/s^2"))
    elif kind == "wind":
        kw["vector"] = _tuple3(s.vector("velocity_m_s", 3, "m/s"))
    s.finish()
    return FaultEvent(t_us=round(t_s * 1e6), kind=kind,
                      duration_us=None if duration is None else round(duration * 1e6), **kw)


def parse_scenario(data: dict[str, Any], source: str) -> Scenario:
    """Validate a scenario table (as read from TOML, overrides merged) into a :class:`Scenario`."""
    try:
        s = Section(data, source)
        name = s.string("name")
        description = s.string("description", "")
        seed = s.integer("seed", ge=0)
        duration_s = s.number("duration_s", "s", gt=0)
        vehicle_name = s.string("vehicle")
        try:
            vehicle = load_airframe(vehicle_name)
        except ConfigError as err:
            raise s.error("vehicle", vehicle_name, f"a bundled airframe or a path ({err})") from None

        ps = s.table("physics")
        physics = PhysicsConfig(
            rate_hz=ps.number("rate_hz", "Hz", 1000.0, ge=1000.0),
            integrator=ps.string("integrator", "rk2", choices=("rk2", "rk4")),
            wind_m_s=_tuple3(ps.vector("wind_m_s", 3, "m/s", (0.0, 0.0, 0.0))),
            crash_speed_m_s=ps.number("crash_speed_m_s", "m/s", 3.0, gt=0),
            crash_tilt_rad=ps.number("crash_tilt_rad", "rad", math.radians(60.0), gt=0),
        )
        ps.finish()
        if abs(1e6 / physics.rate_hz - physics.dt_us) > 1e-9:
            raise ps.error("rate_hz", physics.rate_hz, "a rate whose period is a whole number of microseconds")

        ini = s.table("initial")
        position = _tuple3(ini.vector("position_m", 3, "m", (0.0, 0.0, 0.0)))
        yaw = ini.number("yaw_rad", "rad", 0.0)
        ini.finish()
        if position[2] < 0:
            raise ini.error("position_m", list(position), "a position at or above the floor (z >= 0 m)")

        imu_s = s.table("imu")
        imu = _parse_imu(imu_s)
        imu_s.finish()
        esc_s = s.table("esc")
        # the scenario keys are in rpm, an ESC's data-sheet unit; the model works in rad/s
        esc = EscParams(rate_hz=esc_s.number("rate_hz", "Hz", 1000.0, gt=0),
                        speed_noise_rad_s=esc_s.number("speed_noise_rpm", "rpm", 0.0, ge=0) * RAD_S_PER_RPM,
                        speed_resolution_rad_s=RAD_S_PER_RPM if esc_s.boolean("quantise_rpm", True) else 0.0,
                        current_noise_A=esc_s.number("current_noise_a", "A", 0.2, ge=0),
                        current_resolution_A=esc_s.number("current_resolution_a", "A", 0.01, ge=0))
        esc_s.finish()
        mocap_s = s.table("mocap")
        mocap_rate = mocap_s.number("rate_hz", "Hz", 200.0, gt=0)
        mocap_s.finish()
        for label, rate in (("imu.rate_hz", imu.rate_hz), ("esc.rate_hz", esc.rate_hz),
                            ("mocap.rate_hz", mocap_rate)):
            if rate > physics.rate_hz or abs(physics.rate_hz / rate - round(physics.rate_hz / rate)) > 1e-9:
                raise ScenarioError(f"{source}: {label} = {rate:g}: expected a rate that divides physics.rate_hz "
                                    f"({physics.rate_hz:g} Hz)")

        px4_s = s.table("px4")
        px4 = _parse_px4(px4_s)
        px4_s.finish()
        gps_s = s.table("gps")
        gd = GpsParams()
        gps = GpsParams(enabled=gps_s.boolean("enabled", px4.aiding == "gps"),
                        rate_hz=gps_s.number("rate_hz", "Hz", gd.rate_hz, gt=0),
                        horizontal_noise_m=gps_s.number("horizontal_noise_m", "m", gd.horizontal_noise_m, ge=0),
                        vertical_noise_m=gps_s.number("vertical_noise_m", "m", gd.vertical_noise_m, ge=0),
                        velocity_noise_m_s=gps_s.number("velocity_noise_m_s", "m/s", gd.velocity_noise_m_s, ge=0))
        gps_s.finish()
        mag_s = s.table("mag")
        mag = MagParams(enabled=mag_s.boolean("enabled", True),
                        noise_gauss=mag_s.number("noise_gauss", "gauss", MagParams().noise_gauss, ge=0))
        mag_s.finish()
        baro_s = s.table("baro")
        baro = BaroParams(enabled=baro_s.boolean("enabled", True),
                          noise_m=baro_s.number("noise_m", "m", BaroParams().noise_m, ge=0))
        baro_s.finish()

        uwb_s = s.table("uwb")
        uwb = _parse_uwb(uwb_s)
        anchors = _parse_anchors(uwb_s)
        uwb_s.finish()

        mission_s = s.table("mission")
        mission = _parse_mission(mission_s)
        mission_s.finish()

        faults = tuple(_parse_fault(f, anchors, vehicle.n_rotors) for f in s.tables("faults"))
        s.finish()
    except ConfigError as err:
        raise ScenarioError(str(err)) from None
    return Scenario(
        name=name, description=description, seed=seed, duration_s=duration_s, vehicle=vehicle, physics=physics,
        initial_position_m=position, initial_yaw_rad=yaw, imu=imu, esc=esc, mocap_rate_hz=mocap_rate, uwb=uwb,
        anchors=anchors, mission=mission, faults=tuple(sorted(faults, key=lambda f: f.t_us)), source=source,
        gps=gps, mag=mag, baro=baro, px4=px4,
    )


def list_scenarios() -> list[str]:
    """Names of the bundled scenarios."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def scenario_path(name_or_path: str | Path) -> Path:
    path = Path(name_or_path)
    if path.suffix == ".toml":
        return path
    candidate = SCENARIO_DIR / f"{name_or_path}.toml"
    if not candidate.exists():
        raise ScenarioError(f"unknown scenario {str(name_or_path)!r}: expected one of "
                            f"{', '.join(list_scenarios())} or a path to a .toml file")
    return candidate


def load_scenario(name_or_path: str | Path, overrides: dict[str, Any] | None = None) -> Scenario:
    """Load a bundled scenario by name or a scenario file by path; ``overrides`` is a nested dict merged over the
    file's tables before validation (e.g. ``{"seed": 3, "uwb": {"anchor_bias_m": [...]}, "faults": [...]}``)."""
    path = scenario_path(name_or_path)
    try:
        data = read_toml(path)
    except ConfigError as err:
        raise ScenarioError(str(err)) from None
    source = str(path) if not overrides else f"{path} (with overrides)"
    return parse_scenario(merge_overrides(data, overrides), source)
