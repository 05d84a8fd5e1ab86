"""Estimator parameters: the thesis constants verbatim and the frozen configuration dataclasses.

The constants below are the P6 estimator parameters of the thesis, [P6] §6.1, written exactly as printed, with the
misprinted units corrected in the comments (`docs/estimation.md` §1 item 9). Everything the thesis does not give is an
engineering choice, tagged [I] and recorded in `docs/estimation.md`.

Units go in field names (`mass_kg`, `uwb_var_m2`); where the unit is compound it is in the field comment.

References
----------
[P6] M. W. Mueller, M. Hamer, R. D'Andrea, "Fusing ultra-wideband range measurements with accelerometers
and rate gyroscopes for quadrocopter state estimation", Section 6.1.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

# --------------------------------------------------------------------------------------------------------
# Thesis constants, verbatim (P6 §6.1).  T6.1 checks these against the thesis.
# --------------------------------------------------------------------------------------------------------
#: Gravity; the thesis gives no number, 9.81 reproduces its tables (docs/conventions.md).
GRAVITY_M_S2 = 9.81
#: Vehicle mass, "0.56 kg" ([P6] §6.1).
THESIS_MASS_KG = 0.56
#: Propeller force coefficient κ, "6.41 µN s2 rad−2" ([P6] §6.1), N/(rad/s)².
THESIS_KAPPA_F_N_S2 = 6.41e-6
#: In-plane aerodynamic coefficient κ⊥, "−0.000 11 N s2 rad−1 m" (6.22); unit really N/((rad/s)(m/s)).
THESIS_KAPPA_PERP = -0.00011
#: Axial aerodynamic coefficient κ‖, "−0.000 23 N s2 rad−1 m" (6.23); unit really N/((rad/s)(m/s)).
THESIS_KAPPA_PAR = -0.00023
#: Var(η_gyro) = diag(0.01, 0.01, 0.25) rad² s⁻² (6.24).
THESIS_GYRO_VAR_RAD2_S2 = (0.01, 0.01, 0.25)
#: Var(η_acc) = diag(9, 9, 81) m² s⁻⁴ (6.25).
THESIS_ACCEL_VAR_M2_S4 = (9.0, 9.0, 81.0)
#: Var(η_uwb) = 0.0625 m² ([P6] §6.1), i.e. σ = 0.25 m, 10× the physical 0.025 m.
THESIS_UWB_VAR_M2 = 0.0625
#: "The Mahalanobis distance for rejecting a UWB range measurement was set to 3" ([P6] §6.1).
THESIS_UWB_GATE = 3.0
#: Acceleration process noise "9 I m2/s−4" ([P6] §6.1); unit really m² s⁻⁴.
THESIS_ACCEL_PROCESS_VAR_M2_S4 = (9.0, 9.0, 9.0)
#: Two-way-ranging reply delay δ = 1 ms ([P6] §5.1).
THESIS_TWR_REPLY_DELAY_S = 1e-3
#: std(n2 − n1) = 0.17 ns ([P6] §5.1).
THESIS_TWR_TIMESTAMP_STD_S = 0.17e-9
#: Physical UWB range noise σ ≈ 0.025 m ([P6] (6.21), §5.1).
THESIS_UWB_PHYSICAL_SIGMA_M = 0.025
#: IMU (accelerometer and gyro) sampling rate for the estimator, 1000 Hz ([P6] §6).
THESIS_IMU_RATE_HZ = 1000.0
#: UWB ranging rate, one anchor at a time, 200 Hz ([P6] §6).
THESIS_UWB_RATE_HZ = 200.0
#: The five-anchor geometry [I, invented to match [P6] §6], metres, world ENU.
P6_DEFAULT_ANCHORS_M = ((-4.0, -3.0, 0.0), (4.0, -3.0, 0.0), (0.0, 4.0, 0.0), (-4.0, 3.0, 1.7), (4.0, 3.0,
                                                                                                 1.7))


class Mode(StrEnum):
    """Attitude-reset mode of the EKF (`docs/estimation.md` §1 item 2)."""

    #: Thesis-faithful P6: A_δδ = 0 and the covariance is left unchanged at each reset ([P6] §4).
    A = "A"
    #: P5-corrected: A_δδ = −½[ω̂×] and P ← T P Tᵀ with T = diag(I₆, exps(−½ δ̂)) at each reset.
    B = "B"


class GateMode(StrEnum):
    """How the UWB Mahalanobis threshold is read ([P6] §6.1; `docs/estimation.md` §1 item 4)."""

    #: Literal reading: reject when ν²/s > gate (gate 3 ≈ a 1.73σ gate).
    SQUARED = "squared"
    #: Reject when |ν|/√s > gate (gate 3 = a 3σ gate, ν²/s > 9).
    SIGMA = "sigma"


class UwbNoise(StrEnum):
    """Where the range noise Var(η_uwb) of each update comes from (`docs/estimation.md`, honest covariance)."""

    #: The thesis: one tuning constant `uwb_var_m2` for every range ([P6] §6.1, σ = 0.25 m, 10× physical).
    FIXED = "fixed"
    #: The ranging model the radio reports with each range (UWB_RANGE.range_std_m):
    #: R = (uwb_std_inflation · max(std_m, uwb_std_floor_m))²; a NaN std_m (unknown) uses `uwb_default_std_m`.
    REPORTED = "reported"


class QDiscretisation(StrEnum):
    """Process-noise discretisation ([P6] §4; `docs/estimation.md` §1 item 3)."""

    #: Q = G Σ Gᵀ Δt₀ Δt: Σ is the variance of the zero-order-held input noise at the nominal rate
    #: (Δt₀ = 1 ms), the implied spectral density held constant at other rates (G Σ Gᵀ Δt² at 1 kHz).
    DT2 = "dt2"
    #: Q = G Σ Gᵀ Δt: Σ read as a power spectral density.
    PSD = "psd"


def _vec3(name: str, value: Any, *, positive: bool = True) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,):
        raise ValueError(f"{name}: expected 3 values, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or (positive and np.any(arr <= 0.0)):
        raise ValueError(f"{name}: expected finite {'positive ' if positive else ''}values, "
                         f"got {arr.tolist()}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _positive(name: str, value: float, *, allow_zero: bool = False) -> None:
    if not math.isfinite(value) or value < 0.0 or (value == 0.0 and not allow_zero):
        raise ValueError(f"{name}: expected a finite {'non-negative' if allow_zero else 'positive'} number, "
                         f"got {value!r}")


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """What the estimator needs of the airframe (P6 §2, §6.1).

    Attributes
    ----------
    mass_kg : float
        Vehicle mass m, kg.
    kappa_f_N_s2 : float
        Thrust coefficient κ, thrust of one rotor = κ θ̇², N/(rad/s)² (6.4).
    kappa_perp, kappa_par : float
        Aerodynamic coefficients κ⊥, κ‖ of (6.5)/(6.6), N/((rad/s)(m/s)); negative (drag).
    gravity_m_s2 : float
        ‖g‖, m/s².
    n_rotors : int
        Number of rotors the rotor-speed vectors carry.
    """

    mass_kg: float = THESIS_MASS_KG
    kappa_f_N_s2: float = THESIS_KAPPA_F_N_S2
    kappa_perp: float = THESIS_KAPPA_PERP
    kappa_par: float = THESIS_KAPPA_PAR
    gravity_m_s2: float = GRAVITY_M_S2
    n_rotors: int = 4

    def __post_init__(self) -> None:
        _positive("mass_kg", self.mass_kg)
        _positive("kappa_f_N_s2", self.kappa_f_N_s2)
        _positive("gravity_m_s2", self.gravity_m_s2)
        for name in ("kappa_perp", "kappa_par"):
            value = getattr(self, name)
            if not math.isfinite(value) or value > 0.0:
                raise ValueError(f"{name}: expected a finite value ≤ 0 N/((rad/s)(m/s)) (drag), "
                                 f"got {value!r}")
        if self.n_rotors < 1:
            raise ValueError(f"n_rotors: expected ≥ 1, got {self.n_rotors}")

    @classmethod
    def from_meta(cls, vehicle: Mapping[str, Any]) -> VehicleParams:
        """Build from the `vehicle` object of a flight log's `meta_json` (docs/flightlog.md)."""
        try:
            return cls(
                mass_kg=float(vehicle["mass_kg"]),
                kappa_f_N_s2=float(vehicle["kappa_f_N_s2"]),
                kappa_perp=float(vehicle["kappa_perp"]),
                kappa_par=float(vehicle["kappa_par"]),
                n_rotors=len(vehicle["rotor_spin"]) if "rotor_spin" in vehicle else 4,
            )
        except KeyError as exc:
            raise ValueError(f"flight-log vehicle metadata lacks {exc.args[0]!r}") from None


@dataclass(frozen=True, slots=True)
class EkfParams:
    """Tuning and numerical parameters of the P6 EKF (and of the UKFA, which shares them).

    The noise defaults are the thesis values (§6.1). Attributes ending in `_var_*` are variances.

    Attributes
    ----------
    mode : Mode
        A (thesis-faithful) or B (P5-corrected, default), `docs/estimation.md` §1 item 2.
    measurement_reset_cov : bool
        Mode B only: also rotate P at the measurement resets (P5's EKFA step 4, default). False keeps the
        prediction-reset correction only (cheaper; no measurable difference in our flights,
        docs/estimation.md).
    vehicle : VehicleParams
        The airframe model of (6.1)–(6.7).
    gyro_var_rad2_s2 : tuple of 3 float
        Var(η_gyro), rad²/s², per sample at `nominal_dt_s` (6.24).
    accel_var_m2_s4 : tuple of 3 float
        Var(η_acc), m²/s⁴, per sample at `nominal_dt_s` (6.25).
    accel_process_var_m2_s4 : tuple of 3 float
        Acceleration process noise on ρ, m²/s⁴ ([P6] §6.1).
    uwb_var_m2 : float
        Var(η_uwb), m² ([P6] §6.1).
    uwb_gate : float
        Mahalanobis threshold ([P6] §6.1), read per `uwb_gate_mode`.
    uwb_gate_mode : GateMode
        `SQUARED` (literal, default) or `SIGMA`.
    q_discretisation : QDiscretisation
        `DT2` (default) or `PSD`.
    nominal_dt_s : float
        Δt₀, the IMU period the thesis variances refer to (1 ms), s.
    gyro_noise_in_rho : bool
        Keep the −[ρ̂×] gyro-noise coupling into ρ in G (`docs/estimation.md` §1 item 8) [I: yes].
    accel_gating : bool
        Reject accelerometer samples whose NIS exceeds `accel_gate_nis` (the thesis does not gate; default
        off).
    accel_gate_nis : float
        NIS threshold the accelerometer test ratio is reported against (and gated at if enabled).
    ground_accel_var_m2_s4 : tuple of 3 float
        Accelerometer variance in the ground phase (gravity model), m²/s⁴ [I].
    ground_velocity_var_m2_s2 : float
        Variance of the zero-velocity pseudo-measurement in the ground phase, (m/s)² [I].
    ground_process_var_m2_s4 : tuple of 3 float
        Acceleration process noise on ρ in the ground phase, m²/s⁴ [I].
    min_var, max_var : float
        Clamp bounds of the covariance diagonal (numerical safety, as Crazyflie's kalman_core) [I].
    max_abs_cov : float
        Clamp bound of every covariance entry in magnitude [I].
    range_min_distance_m : float
        ε below which ‖p_i − x̂‖ is treated as degenerate in H_uwb [I].
    max_range_m : float
        Ranges outside [0, max_range_m] are rejected before the gate (reason OUT_OF_RANGE) [I].
    uwb_noise : UwbNoise
        `FIXED` (the thesis: `uwb_var_m2` for every range, default) or `REPORTED` (the radio's σ per range).
    uwb_std_floor_m : float
        REPORTED: lower bound on the reported σ, m — a radio that claims millimetres does not make the filter
        trust the anchor survey and the antenna delay calibration more than that [I].
    uwb_std_inflation : float
        REPORTED: factor ≥ 1 on the (floored) σ, for unmodelled errors a calibration does not capture [I].
    uwb_default_std_m : float
        REPORTED: σ used when the radio reports none (NaN), m; default the physical 0.025 m of [P6] (6.21).
    anchor_bias : bool
        Estimate one constant range bias per anchor as extra states, z = ‖p_i − x‖ + b_i + η (the state grows
        from 9 to 9 + A, `anchor_bias.py`, `docs/estimation.md` §4b) [I]. Off by default: the 9-state filter is
        then bit-identical to the filter without this option.
    anchor_bias_std_m : float
        Prior σ of each anchor's bias, m (the calibration's antenna-delay uncertainty) [I].
    anchor_bias_rw_m2_s : float
        Random-walk rate of each bias, m²/s (Var grows by this × Δt; a slow drift, e.g. with temperature) [I].
    anchor_bias_ground_z_m : float
        With `anchor_bias`: the known height (world z, m) of the vehicle's position while it rests on the ground
        before take-off, applied once at the initialisation at rest as a measurement of z with σ
        `anchor_bias_ground_std_m` — a known reference that removes the vertical part of the bias/position
        ambiguity where the geometry is worst (on the floor, in the plane of floor anchors). NaN: unknown [I].
    anchor_bias_ground_std_m : float
        σ of that reference, m [I].
    """

    mode: Mode = Mode.B
    measurement_reset_cov: bool = True
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    gyro_var_rad2_s2: tuple[float, float, float] = THESIS_GYRO_VAR_RAD2_S2
    accel_var_m2_s4: tuple[float, float, float] = THESIS_ACCEL_VAR_M2_S4
    accel_process_var_m2_s4: tuple[float, float, float] = THESIS_ACCEL_PROCESS_VAR_M2_S4
    uwb_var_m2: float = THESIS_UWB_VAR_M2
    uwb_gate: float = THESIS_UWB_GATE
    uwb_gate_mode: GateMode = GateMode.SQUARED
    q_discretisation: QDiscretisation = QDiscretisation.DT2
    nominal_dt_s: float = 1.0 / THESIS_IMU_RATE_HZ
    gyro_noise_in_rho: bool = True
    accel_gating: bool = False
    accel_gate_nis: float = 25.0
    ground_accel_var_m2_s4: tuple[float, float, float] = THESIS_ACCEL_VAR_M2_S4
    ground_velocity_var_m2_s2: float = 1e-4
    ground_process_var_m2_s4: tuple[float, float, float] = (1.0, 1.0, 1.0)
    min_var: float = 1e-12
    max_var: float = 100.0
    max_abs_cov: float = 100.0
    range_min_distance_m: float = 1e-3
    max_range_m: float = 100.0
    uwb_noise: UwbNoise = UwbNoise.FIXED
    uwb_std_floor_m: float = 0.02
    uwb_std_inflation: float = 1.0
    uwb_default_std_m: float = THESIS_UWB_PHYSICAL_SIGMA_M
    anchor_bias: bool = False
    anchor_bias_std_m: float = 0.2
    anchor_bias_rw_m2_s: float = 1e-7
    anchor_bias_ground_z_m: float = math.nan
    anchor_bias_ground_std_m: float = 0.02

    def __post_init__(self) -> None:
        object.__setattr__(self, "mode", Mode(self.mode))
        object.__setattr__(self, "uwb_noise", UwbNoise(self.uwb_noise))
        if not isinstance(self.vehicle, VehicleParams):
            raise ValueError(f"vehicle: expected VehicleParams, got {type(self.vehicle).__name__}")
        object.__setattr__(self, "uwb_gate_mode", GateMode(self.uwb_gate_mode))
        object.__setattr__(self, "q_discretisation", QDiscretisation(self.q_discretisation))
        for name in ("gyro_var_rad2_s2", "accel_var_m2_s4", "accel_process_var_m2_s4",
                     "ground_accel_var_m2_s4", "ground_process_var_m2_s4"):
            object.__setattr__(self, name, _vec3(name, getattr(self, name)))
        for name in ("uwb_var_m2", "uwb_gate", "nominal_dt_s", "accel_gate_nis", "ground_velocity_var_m2_s2",
                     "min_var", "max_var", "max_abs_cov", "range_min_distance_m", "max_range_m",
                     "uwb_std_floor_m", "uwb_default_std_m", "anchor_bias_std_m", "anchor_bias_ground_std_m"):
            _positive(name, float(getattr(self, name)))
        _positive("anchor_bias_rw_m2_s", float(self.anchor_bias_rw_m2_s), allow_zero=True)
        if math.isinf(self.anchor_bias_ground_z_m):
            raise ValueError(f"anchor_bias_ground_z_m: expected a height in m or NaN, got {self.anchor_bias_ground_z_m!r}")
        if not isinstance(self.anchor_bias, bool):
            raise ValueError(f"anchor_bias: expected true or false, got {self.anchor_bias!r}")
        if not (math.isfinite(self.uwb_std_inflation) and self.uwb_std_inflation >= 1.0):
            raise ValueError(f"uwb_std_inflation: expected a finite factor ≥ 1, got {self.uwb_std_inflation!r}")
        if self.min_var >= self.max_var:
            raise ValueError(f"min_var ({self.min_var}) must be below max_var ({self.max_var})")

    @property
    def uwb_gate_nis(self) -> float:
        """The gate as a threshold on ν²/s (the normalised innovation squared)."""
        return self.uwb_gate if self.uwb_gate_mode is GateMode.SQUARED else self.uwb_gate * self.uwb_gate

    def range_var_m2(self, std_m: float = math.nan) -> float:
        """Var(η_uwb) of one range whose radio reported the 1-sigma ``std_m`` (NaN: unknown), m².

        FIXED: `uwb_var_m2` whatever the radio says. REPORTED: (inflation · max(σ, floor))², σ = ``std_m`` when
        finite and positive, else `uwb_default_std_m`."""
        if self.uwb_noise is UwbNoise.FIXED:
            return self.uwb_var_m2
        sd = std_m if (std_m > 0.0 and std_m < math.inf) else self.uwb_default_std_m
        sd = max(sd, self.uwb_std_floor_m) * self.uwb_std_inflation
        return sd * sd

    def replace(self, **changes: Any) -> EkfParams:
        """A copy with some fields changed (validated again)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        return EkfParams(**values)


#: Named tunings of `EkfParams` (overrides of the defaults). "thesis": the [P6] §6.1 constants verbatim
#: (σ_uwb = 0.25 m for every range, gate ν²/s > 3) — the thesis-reproduction tests use it. "reported": the range
#: noise from the ranging model the radio reports (UWB_RANGE.range_std_m, floored at 0.02 m; 0.025 m when unknown)
#: with a 3σ gate, the tuning under which the covariance is consistent (NEES in the χ² band, docs/estimation.md).
EKF_PROFILES: dict[str, dict[str, Any]] = {
    "thesis": {},
    "reported": {"uwb_noise": UwbNoise.REPORTED, "uwb_gate_mode": GateMode.SIGMA},
}


def ekf_profile(name: str, **changes: Any) -> EkfParams:
    """`EkfParams` of the named profile (`EKF_PROFILES`), with further field changes."""
    try:
        base = EKF_PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown estimator profile {name!r}; expected one of {sorted(EKF_PROFILES)}") from None
    return EkfParams(**{**base, **changes})


@dataclass(frozen=True, slots=True)
class InitParams:
    """Filter initialisation: multilateration from the first ranges, accelerometer at rest, yaw prior [I].

    Attributes
    ----------
    yaw_prior_rad : float
        Prior yaw (ENU, from east towards north), rad. The thesis gives no P0; this is the stated prior.
    yaw_prior_std_rad : float
        Its standard deviation, rad.
    min_anchors : int
        Distinct anchors needed for the 3-D multilateration (≥ 4).
    ranges_per_anchor : int
        Ranges per anchor averaged (median) before multilateration.
    accel_samples : int
        Accelerometer samples averaged at rest for roll and pitch.
    max_rest_gyro_rad_s : float
        The vehicle counts as at rest when the norm of the mean gyro vector is below this, rad/s.
    max_rest_accel_dev_m_s2 : float
        ... and the mean specific-force norm is within this of ‖g‖, m/s².
    pos_std_floor_m, vel_std_m_s, tilt_std_floor_rad : float
        Lower bounds / values of the initial standard deviations.
    max_residual_m : float
        RMS multilateration residual above which initialisation is refused, m.
    """

    yaw_prior_rad: float = 0.0
    yaw_prior_std_rad: float = math.radians(20.0)
    min_anchors: int = 4
    ranges_per_anchor: int = 5
    accel_samples: int = 200
    max_rest_gyro_rad_s: float = 0.1
    max_rest_accel_dev_m_s2: float = 1.0
    pos_std_floor_m: float = 0.05
    vel_std_m_s: float = 0.1
    tilt_std_floor_rad: float = math.radians(1.0)
    max_residual_m: float = 0.5

    def __post_init__(self) -> None:
        if self.min_anchors < 4:
            raise ValueError(f"min_anchors: 3-D multilateration needs ≥ 4 anchors, got {self.min_anchors}")
        if self.ranges_per_anchor < 1 or self.accel_samples < 1:
            raise ValueError("ranges_per_anchor and accel_samples must be ≥ 1")
        for name in ("yaw_prior_std_rad", "max_rest_gyro_rad_s", "max_rest_accel_dev_m_s2", "pos_std_floor_m",
                     "vel_std_m_s", "tilt_std_floor_rad", "max_residual_m"):
            _positive(name, float(getattr(self, name)))
        if not math.isfinite(self.yaw_prior_rad):
            raise ValueError(f"yaw_prior_rad: expected a finite angle in rad, got {self.yaw_prior_rad!r}")


@dataclass(frozen=True, slots=True)
class SupervisorParams:
    """Health and divergence supervision [I] (Crazyflie's supervisor / PX4's innovation checks, re-derived).

    Attributes
    ----------
    max_position_m : float
        |x̂| bound on every axis; beyond it the filter is reset, m.
    max_velocity_m_s : float
        |ρ̂| bound on every axis; beyond it the filter is reset, m/s.
    max_pos_std_m, max_vel_std_m_s, max_att_std_rad : float
        Standard-deviation bounds; beyond them the estimate is flagged (and reset if `reset_on_cov_bound`).
    reset_on_cov_bound : bool
        Reset when a standard-deviation bound is exceeded.
    anchor_timeout_s : float
        An anchor with no accepted range for this long counts as dropped out, s.
    min_active_anchors : int
        Fewer active anchors than this flags the geometry as degraded.
    reject_timeout_s : float
        If every range of this long a window is rejected while ranges keep coming, the position is
        re-initialised from the ranges (innovation-fail reset, as PX4 does), s.
    nis_window : int
        Number of range updates in the running mean of the normalised innovation squared.
    max_mean_nis : float
        Running mean NIS above which the estimate is flagged inconsistent.
    max_delay_s : float
        Measurements older than this behind the filter time are rejected (STALE), s. Younger late
        measurements are applied with a first-order delay compensation.
    max_dt_s : float
        An IMU gap longer than this is flagged and the prediction step clamped to it, s.
    queue_size : int
        Bounded queue of pending (future-stamped) range measurements; overflow drops the oldest.
    ground_reinit_s : float
        An estimate that stays unhealthy (degraded geometry, no ranges, inconsistent or rejecting: the flags
        `HealthSummary.healthy` counts) for this long while the vehicle rests on the ground (ground phase, at rest
        by the initialisation's test) is re-initialised from a fresh multilateration (reset reason
        `ground_unhealthy`); never in flight, s [I].
    """

    max_position_m: float = 100.0
    max_velocity_m_s: float = 20.0
    max_pos_std_m: float = 3.0
    max_vel_std_m_s: float = 5.0
    max_att_std_rad: float = 1.0
    reset_on_cov_bound: bool = True
    anchor_timeout_s: float = 0.5
    min_active_anchors: int = 4
    reject_timeout_s: float = 1.5
    nis_window: int = 200
    max_mean_nis: float = 3.0
    max_delay_s: float = 0.05
    max_dt_s: float = 0.02
    queue_size: int = 64
    ground_reinit_s: float = 2.5

    def __post_init__(self) -> None:
        for name in ("max_position_m", "max_velocity_m_s", "max_pos_std_m", "max_vel_std_m_s",
                     "max_att_std_rad", "anchor_timeout_s", "reject_timeout_s", "max_mean_nis",
                     "max_delay_s", "max_dt_s", "ground_reinit_s"):
            _positive(name, float(getattr(self, name)))
        if self.nis_window < 1 or self.queue_size < 1 or self.min_active_anchors < 1:
            raise ValueError("nis_window, queue_size and min_active_anchors must be ≥ 1")


@dataclass(frozen=True, slots=True)
class PhaseParams:
    """Ground / flight phase detection from the rotor thrust [I] (the flight model (6.9) fails on the ground).

    The vehicle is in FLIGHT once the thrust computed from the ESC rotor speeds reaches
    `liftoff_thrust_ratio` · m‖g‖, and back on the GROUND once it stays below `landed_thrust_ratio` · m‖g‖
    for `landed_hold_s`. The runtime may override the detection with PX4's land detector.
    """

    liftoff_thrust_ratio: float = 0.98
    landed_thrust_ratio: float = 0.4
    landed_hold_s: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 < self.landed_thrust_ratio < self.liftoff_thrust_ratio:
            raise ValueError("expected 0 < landed_thrust_ratio < liftoff_thrust_ratio")
        _positive("landed_hold_s", self.landed_hold_s, allow_zero=True)


def anchors_array(anchors_W_m: Any) -> NDArray[np.float64]:
    """Validate an anchor set: ndarray, shape (A, 3) — m, frame W, finite, A ≥ 1."""
    arr = np.array(anchors_W_m, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 1:
        raise ValueError(f"anchors: expected shape (A, 3) in m, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("anchors: expected finite coordinates in m")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, slots=True)
class EstimatorConfig:
    """Everything the runtime `Ekf` needs: tuning (with the airframe), life cycle, supervision, anchors."""

    ekf: EkfParams = field(default_factory=EkfParams)
    init: InitParams = field(default_factory=InitParams)
    supervisor: SupervisorParams = field(default_factory=SupervisorParams)
    phase: PhaseParams = field(default_factory=PhaseParams)
    anchors_W_m: NDArray[np.float64] = field(default_factory=lambda: anchors_array(P6_DEFAULT_ANCHORS_M))

    def __post_init__(self) -> None:
        object.__setattr__(self, "anchors_W_m", anchors_array(self.anchors_W_m))
