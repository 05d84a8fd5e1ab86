"""Configuration of the on-board failsafe in the runtime: `FailsafeConfig`, the ``[failsafe]`` TOML table.

The ``[failsafe]`` table sits in the same companion configuration file as the runtime's tables (every key
optional; the runtime's own loader ignores it)::

    [failsafe]
    enabled = true                # the failsafe task (uwb-companion fly --failsafe on|off)
    implementation = "python"     # cores: "python" | "c" (firmware_port's C99 port, injected by the launcher;
                                  # uwb-companion fly --failsafe-impl python|c)
    rate_hz = 500.0               # failsafe tick: supervisor, P4 estimator/controller, P3 motor thrust, Hz
    update_hz = 10.0              # EKF -> onboard lateral estimator "offboard updates" ([P4] 10 Hz), Hz
    detector_kind = "glr"         # "glr": the sequential test at every IMU sample (docs/failsafe.md §3) |
                                  # "residual": the signature-match detector (vibration-damped IMUs only)
    imu_gyro_noise_rad_s = [0.1, 0.1, 0.5]  # the IMU's white noise, 1 sigma per sample (x, y, z), the GLR's
    imu_accel_noise_m_s2 = [3.0, 3.0, 9.0]  # weights and threshold; default: the P6 thesis IMU (6.24)/(6.25)
    detector_hz = 250.0           # "residual" detector rate, Hz (the IMU rate divided by an integer)
    detector_max_gyro_noise_rad_s = 0.03    # "residual": at-rest IMU noise above which it is switched off
    detector_max_accel_noise_m_s2 = 0.3     # (1 sigma per sample, any axis; measured while calibrating)
    uwb_timeout_s = 0.1           # no UWB range for this long = UWB positioning lost, s
    update_max_range_age_s = 0.03 # an EKF update for the [P4] estimator: at most this much newer than the last range, s
    degraded_max_pos_std_m = 0.25 # degraded UWB (anchors out) still flown on while every position sigma is
    degraded_min_anchors = 3      # below this and this many anchors are active; 0 m: degraded = lost
    data_timeout_s = 0.5          # no fresh EKF estimate for this long = data channel lost, s
    late_after_s = 0.02           # IMU samples queued for this long, or ticks skipped: the companion is late, s
    ground_timeout_s = 1.0        # ground command stream (Zenoh cmd/*) silent this long = lost, s
    ground_action = "land"        # "land" (controlled landing) | "emergency" ([P4]) | "report" (event only)
    propeller_loss = true         # run the propeller-loss detector (and the [P3] branch when available)
    esc_current_check = true      # the GLR's ESC current cross-check, when the ESCs report currents
    relaxed_hover = "auto"        # "auto": precomputed table if committed for the airframe | "solve" | "off"
    calibration_s = 2.0           # gyro-bias calibration at rest before arming ([P4] §5.2), s
    descent_height = "dead_reckoned"  # crash-landing height: "dead_reckoned" (EKF) | "last_update" ([P4])
    lateral_drag = true           # the [P4] lateral estimator models the vehicle's rotor drag (false: the thesis)
    flight_calibration = true     # the EKF updates lose their level/velocity offsets; the gyro bias refined in flight
    airframe = "hummingbird"      # preset of companion.failsafe.params (the P3 Hummingbird) ...
    mass_kg = 0.5                 # ... with these overrides (any MulticopterParams number field)

Units are in the key names; a bad value is a one-line `ConfigError` naming the key and the expected unit.

Decisions (docs/failsafe.md §6): the tick rate 500 Hz serves both the [P3] per-motor loop (≥ 250 Hz) and the
[P4] loop (thesis 800 Hz; PX4's rate loop runs at 500 Hz, faster commands are not taken); the detector runs
at 250 Hz (every fourth 1 kHz IMU sample: 7 ms median latency in the SITL, as at 1 kHz, a quarter of the
cost); it is validated for IMU noise up to 0.02 rad/s and 0.1 m/s² and switches itself off above the
``detector_max_*_noise`` limits measured at rest. The default ``"glr"`` detector sees every IMU sample and
weights each axis by the configured noise; it is validated up to twice the P6 noise and switches itself off
when the noise measured at rest exceeds twice the configured σ on any axis (the threshold's false-alarm rate
would no longer hold) or twice the P6 figures.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

from companion.failsafe import (
    EmergencyParams,
    MulticopterParams,
    PropellerLossParams,
    RelaxedHoverParams,
    hummingbird,
)
from companion.failsafe.params import GlrDetectorParams
from companion.tomlconfig import ConfigError, read_toml

__all__ = ["FailsafeConfig", "GroundLossAction", "failsafe_config_from_mapping", "load_failsafe_config",
           "DETECTOR_DEFAULTS"]


class GroundLossAction(enum.Enum):
    """What happens when the ground command stream is lost (docs/failsafe.md §6, "ground command stream")."""

    LAND = "land"  #: controlled landing under normal control (PX4 NAV_LAND); the companion still navigates
    EMERGENCY = "emergency"  #: the thesis' command-channel loss: [P4] emergency hover, then crash landing
    REPORT = "report"  #: an event only


#: Propeller-loss detector parameters: the core's (residual filter 4 ms, persistence 4 ms, match 0.5). In the
#: SITL closed loop with a 0.01 rad/s / 0.1 m/s² IMU they isolate every single and opposing loss in 7 ms at
#: 1000, 500 and 250 Hz with a best-match ratio ≥ 0.84 (threshold 0.5) in hover and the fast rectangle;
#: no retuning (longer filters, per-axis pre-filters) makes them safe at the P6 noise (docs/failsafe.md §6).
DETECTOR_DEFAULTS = PropellerLossParams()
#: The "glr" detector is validated up to twice the P6 IMU noise ((6.24)/(6.25), 1 σ per sample).
GLR_MAX_GYRO_NOISE_RAD_S = (0.2, 0.2, 1.0)
GLR_MAX_ACCEL_NOISE_M_S2 = (6.0, 6.0, 18.0)
#: The runtime's GLR gain window starts at 0.3 (the core's default 0.5): in the closed loop PX4's rate loop
#: answers a loss within the detection window, so the residual ramps slower than the open-loop signature
#: (fitted gain 0.56 -> 0.43 -> 0.21 over the first 10-30 ms of a loss at the P6 noise). Measured on 10 seeded
#: losses from 1 m (bench part 5, the GLR replayed on the recorded inputs): 0.5 missed 4 (then a wrong rotor
#: 0.5-0.6 s later, the vehicle lost), 0.3 named the lost rotor in all 10 within 11 ms; the largest
#: statistic before any loss with the gain in the window was 13.7 against the threshold 22.3 either way.
GLR_MIN_GAIN = 0.3

_PRESETS = {"hummingbird": hummingbird}
_AIRFRAME_NUMBERS = ("mass_kg", "rotor_inertia_zz_kg_m2", "kappa_f_N_s2", "kappa_tau_N_m_s2", "thrust_min_N",
                     "thrust_max_N", "tau_motor_s")


@dataclass(frozen=True, slots=True)
class FailsafeConfig:
    """Everything the failsafe task needs (see the module docstring for the TOML keys).

    Attributes
    ----------
    enabled : bool
    implementation : str — the cores: ``"python"`` (`companion.failsafe`) or ``"c"`` (the C99 float32 port,
        built by the launcher: `launcher.estimators.failsafe_cores`; ``cores.py``).
    rate_hz : float — the failsafe tick (`companion.failsafe_hz` is set to it), Hz.
    update_hz : float — EKF updates fed to the [P4] lateral estimator while positioning is healthy, Hz.
    detector_hz : float — propeller-loss detector rate, Hz (the IMU rate / an integer; at most the IMU rate).
    detector_max_gyro_noise_rad_s, detector_max_accel_noise_m_s2 : float — the detector is switched off when
        the IMU noise measured at rest (calibration) exceeds either (1σ per sample, worst axis).
    uwb_timeout_s, data_timeout_s, ground_timeout_s : float — s.
    late_after_s : float — the companion counts as *late* (not as having lost a sensor) while the IMU samples
        queued but not yet processed span more than this, or the failsafe tick came more than this after the
        previous one (the supervisor's DEGRADED state), s.
    degraded_max_pos_std_m : float — an estimate flagged only for anchors out (``anchor_dropout``,
        ``degraded_geometry``) counts as positioning OK (a WARNING event, no emergency) while every position
        σ is at most this and at least ``degraded_min_anchors`` anchors are active, m; 0 treats it as lost.
    degraded_min_anchors : int
    ground_action : GroundLossAction
    propeller_loss : bool — run the detector.
    relaxed_hover : str — "auto" | "solve" | "off" (docs/failsafe.md §6, "relaxed-hover table").
    calibration_s : float — gyro-bias calibration window at rest, s.
    update_max_range_age_s : float — an EKF estimate becomes an update of the [P4] estimator only while it is at
        most this much newer than the last UWB range: between the last range and the positioning-lost timeout
        (``uwb_timeout_s``) the EKF dead-reckons on the raw gyro (no bias state, no level correction), worse than
        the [P4] estimator itself (docs/failsafe.md §7), s.
    descent_height : str — the height whose descent time the crash (and relaxed) landing lasts:
        ``"last_update"`` — the thesis' last measured height ([P4] §4.3), from the last EKF update before loss;
        ``"dead_reckoned"`` (default) — the EKF's dead-reckoned height and vertical speed at the start of the
        descent, as the equivalent height of the descent time with the estimator's vertical drag, × 1.2; the
        descent then also ends at touchdown (estimated height within ``touchdown_margin_m`` of the floor).
    lateral_drag : bool — the [P4] lateral speed estimate models the vehicle's horizontal rotor drag (κ⊥ of the
        runtime's vehicle, [P6] (6.5)); false = the thesis' drag-free (4.20).
    flight_calibration : bool — in normal flight (calibration.py): the EKF updates' roll and pitch lose the
        offset measured in stationary hover and their velocity the offset from the EKF's own position rate
        (`HoverLevelCalibrator`: the EKF has no gyro-bias state and settles tilted with a biased gyro; calm air
        assumed, a real hover tilt above 0.1 rad is rejected), and the [P4] estimator's gyro bias is the mean gyro
        minus the EKF attitude's mean body rate (`FlightGyroBiasEstimator`); false = the EKF's values as they are
        and the at-rest calibration.
    airframe : MulticopterParams — the model of the detector and of the relaxed hover (the launcher builds it
        from the simulated airframe; on a real vehicle from the preset and overrides).
    thrust_full_N : float | None — total thrust at SET_ATTITUDE_TARGET thrust = 1, N (None: N · thrust_max_N,
        PX4's linear thrust model with THR_MDL_FAC = 0, as the SITL).
    pwm_min_us, pwm_max_us : int — SERVO_OUTPUT_RAW range of PX4's motor outputs (PWM_MAIN_MIN/MAX).
    touchdown_margin_m : float — relaxed landing: height above the take-off height counted as the floor, m.
    relaxed_landing_speed_m_s : float — relaxed landing descent speed on a landing request, m/s.
    airborne_holdoff_s : float — the detector starts this long after PX4 reports the vehicle in the air, s.
    emergency, relaxed, detector : the cores' parameter sets.
    esc_current_check : bool — the GLR detector's ESC current cross-check (`companion.failsafe.propeller_loss.
        EscCurrentParams`; the Python and the C cores) when the ESCs report currents; false: the speed residual alone.
    """

    enabled: bool = True
    implementation: str = "python"
    rate_hz: float = 500.0
    update_hz: float = 10.0
    detector_kind: str = "glr"
    imu_gyro_noise_rad_s: tuple[float, float, float] = (0.1, 0.1, 0.5)
    imu_accel_noise_m_s2: tuple[float, float, float] = (3.0, 3.0, 9.0)
    detector_hz: float = 250.0
    detector_max_gyro_noise_rad_s: float = 0.03
    detector_max_accel_noise_m_s2: float = 0.3
    uwb_timeout_s: float = 0.1
    update_max_range_age_s: float = 0.03
    degraded_max_pos_std_m: float = 0.25
    degraded_min_anchors: int = 3
    data_timeout_s: float = 0.5
    late_after_s: float = 0.02
    ground_timeout_s: float = 1.0
    ground_action: GroundLossAction = GroundLossAction.LAND
    propeller_loss: bool = True
    relaxed_hover: str = "auto"
    calibration_s: float = 2.0
    descent_height: str = "dead_reckoned"
    lateral_drag: bool = True
    flight_calibration: bool = True
    airframe: MulticopterParams = field(default_factory=hummingbird)
    thrust_full_N: float | None = None
    pwm_min_us: int = 1000
    pwm_max_us: int = 2000
    touchdown_margin_m: float = 0.08
    relaxed_landing_speed_m_s: float = 0.5
    airborne_holdoff_s: float = 0.5
    emergency: EmergencyParams = field(default_factory=EmergencyParams)
    relaxed: RelaxedHoverParams = field(default_factory=RelaxedHoverParams)
    detector: PropellerLossParams = field(default_factory=lambda: DETECTOR_DEFAULTS)
    glr: GlrDetectorParams = field(default_factory=lambda: GlrDetectorParams(min_gain=GLR_MIN_GAIN))
    esc_current_check: bool = True

    def __post_init__(self) -> None:
        w = "failsafe."
        _check(w + "rate_hz", self.rate_hz, "a rate in Hz", 50.0, 1000.0)
        _check(w + "update_hz", self.update_hz, "a rate in Hz", 1.0, 100.0)
        _check(w + "detector_hz", self.detector_hz, "a rate in Hz", 50.0, 1000.0)
        _check(w + "detector_max_gyro_noise_rad_s", self.detector_max_gyro_noise_rad_s, "a rate in rad/s",
               0.0, 100.0)
        _check(w + "detector_max_accel_noise_m_s2", self.detector_max_accel_noise_m_s2, "an acceleration in "
               "m/s^2", 0.0, 1000.0)
        _check(w + "uwb_timeout_s", self.uwb_timeout_s, "a time in s", 0.005, 10.0)
        _check(w + "update_max_range_age_s", self.update_max_range_age_s, "a time in s", 0.001, 10.0)
        _check(w + "data_timeout_s", self.data_timeout_s, "a time in s", 0.05, 10.0)
        _check(w + "late_after_s", self.late_after_s, "a time in s", 0.002, 1.0)
        _check(w + "degraded_max_pos_std_m", self.degraded_max_pos_std_m, "a standard deviation in m", 0.0, 10.0)
        if isinstance(self.degraded_min_anchors, bool) or not isinstance(self.degraded_min_anchors, int) \
                or not 1 <= self.degraded_min_anchors <= 64:
            raise ConfigError(f"{w}degraded_min_anchors = {self.degraded_min_anchors!r}: expected an integer "
                              "in [1, 64]")
        _check(w + "ground_timeout_s", self.ground_timeout_s, "a time in s", 0.05, 600.0)
        _check(w + "calibration_s", self.calibration_s, "a time in s", 0.0, 60.0)
        _check(w + "touchdown_margin_m", self.touchdown_margin_m, "a height in m", 0.0, 1.0)
        _check(w + "relaxed_landing_speed_m_s", self.relaxed_landing_speed_m_s, "a speed in m/s", 0.05, 3.0)
        _check(w + "airborne_holdoff_s", self.airborne_holdoff_s, "a time in s", 0.0, 10.0)
        if self.implementation not in ("python", "c"):
            raise ConfigError(f"{w}implementation = {self.implementation!r}: expected 'python' or 'c'")
        if self.detector_kind not in ("glr", "residual"):
            raise ConfigError(f"{w}detector_kind = {self.detector_kind!r}: expected 'glr' or 'residual'")
        for key, lo_hi in (("imu_gyro_noise_rad_s", "rad/s"), ("imu_accel_noise_m_s2", "m/s^2")):
            v = getattr(self, key)
            if not isinstance(v, tuple | list) or len(v) != 3 or not all(
                    not isinstance(x, bool) and isinstance(x, int | float) and math.isfinite(x) and 0 < x <= 1000
                    for x in v):
                raise ConfigError(f"{w}{key} = {v!r}: expected three positive noise sigmas in {lo_hi} (x, y, z)")
        if self.descent_height not in ("dead_reckoned", "last_update"):
            raise ConfigError(f"{w}descent_height = {self.descent_height!r}: expected 'dead_reckoned' or "
                              "'last_update'")
        if self.relaxed_hover not in ("auto", "solve", "off"):
            raise ConfigError(f"{w}relaxed_hover = {self.relaxed_hover!r}: expected 'auto', 'solve' or 'off'")
        if not isinstance(self.ground_action, GroundLossAction):
            raise ConfigError(f"{w}ground_action = {self.ground_action!r}: expected 'land', 'emergency' or "
                              "'report'")
        if self.thrust_full_N is not None:
            _check(w + "thrust_full_N", self.thrust_full_N, "a thrust in N", 0.1, 1000.0)
        if not 0 < self.pwm_min_us < self.pwm_max_us <= 3000:
            raise ConfigError(f"{w}pwm_min_us/pwm_max_us = {self.pwm_min_us}/{self.pwm_max_us}: expected "
                              "0 < min < max <= 3000 µs")

    @property
    def full_thrust_N(self) -> float:
        """Total thrust at normalised thrust 1 (SET_ATTITUDE_TARGET), N."""
        af = self.airframe
        return self.thrust_full_N if self.thrust_full_N is not None else af.n_rotors * af.thrust_max_N

    def as_dict(self) -> dict[str, Any]:
        """JSON-able summary (for the flight log's metadata)."""
        af = self.airframe
        return {"enabled": self.enabled, "implementation": self.implementation, "rate_hz": self.rate_hz,
                "update_hz": self.update_hz,
                "detector_hz": self.detector_hz, "detector_kind": self.detector_kind,
                "imu_noise": [list(self.imu_gyro_noise_rad_s), list(self.imu_accel_noise_m_s2)],
                "detector_max_noise": [self.detector_max_gyro_noise_rad_s,
                                       self.detector_max_accel_noise_m_s2],
                "uwb_timeout_s": self.uwb_timeout_s, "update_max_range_age_s": self.update_max_range_age_s,
                "degraded": [self.degraded_max_pos_std_m, self.degraded_min_anchors],
                "data_timeout_s": self.data_timeout_s, "late_after_s": self.late_after_s,
                "ground_timeout_s": self.ground_timeout_s,
                "ground_action": self.ground_action.value, "propeller_loss": self.propeller_loss,
                "relaxed_hover": self.relaxed_hover, "calibration_s": self.calibration_s,
                "descent_height": self.descent_height, "lateral_drag": self.lateral_drag,
                "flight_calibration": self.flight_calibration,
                "airframe": {"name": af.name, "mass_kg": af.mass_kg, "n_rotors": af.n_rotors,
                             "thrust_max_N": af.thrust_max_N}, "full_thrust_N": self.full_thrust_N}


def _check(where: str, v: Any, unit: str, lo: float, hi: float) -> None:
    ok = not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v) and lo <= v <= hi
    if not ok:
        raise ConfigError(f"{where} = {v!r}: expected {unit} in [{lo:g}, {hi:g}]")


def failsafe_config_from_mapping(doc: Mapping[str, Any], *, base: FailsafeConfig | None = None,
                                 where: str = "failsafe") -> FailsafeConfig:
    """A `FailsafeConfig` from the ``[failsafe]`` table (a mapping); missing keys keep ``base``."""
    base = base or FailsafeConfig()
    if not isinstance(doc, Mapping):
        raise ConfigError(f"{where} = {doc!r}: expected a table [{where}]")
    simple = {f.name for f in fields(FailsafeConfig)} - {"airframe", "emergency", "relaxed", "detector",
                                                         "ground_action", "glr"}
    known = simple | {"ground_action", "airframe", *_AIRFRAME_NUMBERS}
    for k in doc:
        if k not in known:
            raise ConfigError(f"{where}.{k}: unknown key (expected one of {', '.join(sorted(known))})")
    kw: dict[str, Any] = {k: doc[k] for k in doc if k in simple}
    for k in ("imu_gyro_noise_rad_s", "imu_accel_noise_m_s2"):
        if k in kw and isinstance(kw[k], list):
            kw[k] = tuple(kw[k])
    for k in ("enabled", "propeller_loss", "lateral_drag", "flight_calibration", "esc_current_check"):
        if k in kw and not isinstance(kw[k], bool):
            raise ConfigError(f"{where}.{k} = {kw[k]!r}: expected true or false")
    for k in ("pwm_min_us", "pwm_max_us"):
        if k in kw and (isinstance(kw[k], bool) or not isinstance(kw[k], int)):
            raise ConfigError(f"{where}.{k} = {kw[k]!r}: expected an integer in µs")
    if "ground_action" in doc:
        try:
            kw["ground_action"] = GroundLossAction(doc["ground_action"])
        except ValueError:
            raise ConfigError(f"{where}.ground_action = {doc['ground_action']!r}: expected 'land', "
                              "'emergency' or 'report'") from None
    airframe = base.airframe
    if "airframe" in doc:
        preset = _PRESETS.get(doc["airframe"]) if isinstance(doc["airframe"], str) else None
        if preset is None:
            raise ConfigError(f"{where}.airframe = {doc['airframe']!r}: expected one of "
                              f"{', '.join(repr(p) for p in _PRESETS)}")
        airframe = preset()
    changes = {}
    for k in _AIRFRAME_NUMBERS:
        if k in doc:
            v = doc[k]
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"{where}.{k} = {v!r}: expected a non-negative number (unit in the name)")
            changes[k] = float(v)
    if changes:
        try:
            airframe = airframe.with_changes(**changes)
        except ValueError as err:
            raise ConfigError(f"{where}: {err}") from None
    kw["airframe"] = airframe
    try:
        return replace(base, **kw)
    except TypeError as err:
        raise ConfigError(f"{where}: {str(err).splitlines()[0]}") from None


def load_failsafe_config(path: str, *, base: FailsafeConfig | None = None) -> FailsafeConfig:
    """The ``[failsafe]`` table of a companion configuration file (defaults when the file has none)."""
    doc = read_toml(path)
    if "failsafe" not in doc:
        return base or FailsafeConfig()
    try:
        return failsafe_config_from_mapping(doc["failsafe"], base=base)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None
