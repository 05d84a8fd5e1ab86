"""`EstimatorTask`: the ``estimator`` task — IMU samples, in blocks, into the injected estimator.

Every IMU sample (HIGHRES_IMU, 1 kHz requested) is one filter tick: first every UWB range received so far
(time-aligned by the filter: applied at the first tick at or after its stamp with the delay compensation of
Mueller, PhD thesis, ETH Zurich 2018, [P6] Sec. 6.2.2; invalid-flagged ranges and unknown anchor ids are
counted and dropped), then the latest ESC speeds, then ``push_imu`` (predict + accelerometer update). The task
takes what the IMU queue holds as one block (at most `BLOCK` samples, then it yields) and hands it to
`process_block`, which gives an estimator with ``push_imu_block`` the whole block in one call (the same
ticks, bit-identical: the Python EKF runs a block's flight ticks in one compiled kernel call) and drives any
other one sample by sample. Lateness = how far the filter is behind the newest sample received, per
block; the deadline is one block period (`DEADLINE_US`).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Sequence
from itertools import chain
from operator import itemgetter
from typing import Any

import numpy as np

from companion.estimation.estimator import Estimate, Phase
from companion.estimation.state import innovation_test_ratio
from companion.estimation.supervisor import HealthSummary
from companion.link import ImuSample, LandedState, UwbRange
from companion.runtime.components.runlog import RunLog
from companion.runtime.components.telemetry import TelemetryComponent
from companion.runtime.config import RuntimeConfig
from companion.runtime.estimators import EstimatorFactory, EstimatorLike
from companion.runtime.imu_calibration import GyroOffsetCalibration, ImuCalibrationParams
from companion.runtime.scheduler import Scheduler, loop_now_us
from companion.telemetry import RangeReason, RangeRecord, Severity, enum_from_name

__all__ = ["EstimatorTask", "BLOCK", "DEADLINE_US", "ImuObserver", "ImuBlockObserver"]

BLOCK = 32  # IMU samples taken from the queue as one block; the task yields after a full block (a backlog)
#: the estimator's deadline: a block of IMU samples is due in the filter within this much vehicle time of its
#: newest sample (one block period; a per-sample 1 ms deadline is not what an asyncio loop can promise)
DEADLINE_US = 5_000
#: the pre-arm wait for the gyro offset calibration at rest (`EstimatorTask.imu_calibration_settled`), s of
#: vehicle time from the first IMU sample
IMU_CAL_WAIT_S = 5.0

ImuObserver = Callable[[ImuSample, Any], None]
ImuBlockObserver = Callable[[Sequence[ImuSample], Sequence[Any]], None]
#: an `ImuSample`'s fields by position (a named tuple's attribute is a Python-level descriptor call per read)
_T_US, _GYRO, _ACCEL = (itemgetter(ImuSample._fields.index(f)) for f in ("t_us", "gyro_flu_rad_s", "accel_flu_m_s2"))


def _three_vectors(s: ImuSample) -> bool:
    """Whether the sample's gyro and accelerometer are three values each (whatever their values)."""
    try:
        return len(s.gyro_flu_rad_s) == 3 and len(s.accel_flu_m_s2) == 3
    except TypeError:
        return False


class EstimatorTask:
    """Owns the estimator (built by the injected factory, rebuilt on a vehicle reboot) and its inputs."""

    def __init__(self, cfg: RuntimeConfig, factory: EstimatorFactory, link: Any, *, runlog: RunLog,
                 telemetry: TelemetryComponent, on_imu: ImuObserver,
                 on_imu_block: ImuBlockObserver | None = None) -> None:
        self._cfg = cfg
        self._factory = factory
        self._est: EstimatorLike = factory(cfg)
        self._log = runlog
        self._telemetry = telemetry
        self._on_imu = on_imu
        #: the observer's block form (``on_imu`` pair by pair, in one call), for the blocks of `_block_tick`
        self._on_imu_block = on_imu_block
        self._link = link
        self._anchor_index = {a.id: i for i, a in enumerate(cfg.anchors)}
        self._gate_nis = self._est.params.uwb_gate_nis
        self._gap_us = 1_500_000 / cfg.link.imu_rate_hz
        self._rotor_w = [0.0] * cfg.vehicle.n_rotors
        self._rotor_spin: tuple[int, ...] | None = None
        self._pending_esc: Any = None
        self._last_imu: ImuSample | None = None
        self._last_imu_loop_us: int | None = None
        self._last_index: int | None = None
        self._last_range_t_us: int | None = None
        self._restarts = 0
        #: the gyro offset learned at rest (companion/runtime/imu_calibration.py), subtracted from every gyro
        #: sample before the estimator and the IMU observer (the failsafe) see it
        self.imu_calibration = GyroOffsetCalibration(ImuCalibrationParams(
            imu_rate_hz=cfg.link.imu_rate_hz, enabled=cfg.companion.gyro_calibration))
        self._first_imu_t_us: int | None = None
        self._cal_gave_up = False
        #: the last block's lateness (µs of vehicle time; see `process_block`)
        self.lateness_us = 0

    # ------------------------------------------------------------------------------------ read-only
    @property
    def params(self) -> Any:
        return self._est.params

    @property
    def phase(self) -> Phase:
        return self._est.phase

    @property
    def initialised(self) -> bool:
        return self._est.initialised

    @property
    def last_imu(self) -> ImuSample | None:
        return self._last_imu

    @property
    def last_range_t_us(self) -> int | None:
        """Vehicle time of the last valid UWB range pushed (None before the first)."""
        return self._last_range_t_us

    @property
    def restarts(self) -> int:
        return self._restarts

    def estimate(self) -> Estimate | None:
        return self._est.estimate()

    def health(self) -> HealthSummary:
        return self._est.health()

    def position(self) -> tuple[float, float, float] | None:
        st = self._est.state
        if st is None:
            return None
        x = st.x
        return (float(x[0]), float(x[1]), float(x[2]))

    def imu_age_us(self, now_us: int | None = None) -> int | None:
        """Loop time since the last IMU sample was processed (None before the first)."""
        if self._last_imu_loop_us is None:
            return None
        return (loop_now_us() if now_us is None else now_us) - self._last_imu_loop_us

    def imu_calibration_settled(self) -> bool:
        """The pre-arm wait for the gyro offset: True once it is learned, or once ``IMU_CAL_WAIT_S`` of vehicle
        time passed since the first IMU sample without a rest long enough (the vehicle then arms with the offset
        it has, zeros at first: logged once). Always True with ``companion.gyro_calibration = false``."""
        cal = self.imu_calibration
        if cal.ready or self._cal_gave_up or not cal.params.enabled:
            return True
        first, last = self._first_imu_t_us, self._last_imu
        if first is None or last is None or last.t_us - first < IMU_CAL_WAIT_S * 1e6:
            return False
        self._cal_gave_up = True
        self._log.event("imu", Severity.WARNING, f"no {cal.params.min_rest_s:g} s at rest within {IMU_CAL_WAIT_S:g} s "
                        f"({cal.rejected_windows} windows moving): arming without a gyro offset calibration")
        return True

    def reset_counter(self) -> int:
        """Estimator resets + restarts (ODOMETRY ``reset_counter``)."""
        return sum(self._est.monitor.resets.values()) + self._restarts

    def vehicle_time_us(self) -> int:
        """Vehicle time now (µs; loop time before the link has a vehicle clock)."""
        t = self._link.vehicle_time_us()
        return int(t) if t is not None else loop_now_us()

    # ------------------------------------------------------------------------------------- commands
    def set_landed(self, landed: bool | None) -> None:
        self._est.set_landed(landed)

    def set_rotor_spin(self, spin: tuple[int, ...]) -> None:
        """Rotor spin signs σ_i: from now on the estimator gets the air-relative rotor speeds (`_push_esc`)."""
        self._rotor_spin = tuple(spin)

    # ----------------------------------------------------------------------------------------- task
    async def run(self, sched: Scheduler, ready: asyncio.Event) -> None:
        """The task body: blocks of IMU samples from the link's IMU queue until cancelled."""
        q = self._link.imu
        meter = sched.event_task("estimator", self._cfg.link.imu_rate_hz)
        ready.set()
        while True:
            s: ImuSample | None = await q.get()
            block = [s]
            while len(block) < BLOCK and (s := q.get_nowait()) is not None:
                block.append(s)
            self.process_block(block, meter)
            if len(block) >= BLOCK:
                await asyncio.sleep(0)  # a backlog: let the other tasks run

    def process_block(self, block: Sequence[ImuSample], meter: Any) -> None:
        """One block of IMU samples, in order (ranges and ESC speeds received so far are pushed first).

        The block's lateness is the vehicle time now minus its newest sample's stamp: how far the filter is
        behind what the link has received (0 when it keeps up, whatever the transport's delay). The deadline is
        the block period `DEADLINE_US`: every sample of a block later than that counts as missed."""
        perf = time.perf_counter_ns
        t0 = perf()
        if not self._block_tick(block):
            for s in block:
                self._tick(s)
        now = self._last_imu_loop_us = loop_now_us()  # the loop time the block's samples were processed at
        vt = self._link.vehicle_time_us()
        late = max(0, vt - block[-1].t_us) if vt is not None else 0
        n = len(block)
        if late > DEADLINE_US:
            meter.miss(n)
        meter.record_block(n, late, perf() - t0, now)
        self.lateness_us = late

    def _block_tick(self, block: Sequence[ImuSample]) -> bool:
        """The block in one `push_imu_block` call, with the same inputs in the same order as `_tick` per sample
        (False, nothing done: the estimator has no block path, or the block's stamps do not increase, or its
        first sample is a vehicle reboot — then `_tick` takes each sample).

        Per sample, as `_tick`: the queue-drop and gap counts, the ranges received so far (all before the first
        sample: nothing arrives while the block runs), the ESC speeds due at it (with the previous sample's yaw
        rate); then the filter over the whole block; then the range telemetry and the IMU observer (the
        failsafe: its block form ``on_imu_block`` once when given, else ``on_imu`` per sample), which read
        nothing the filter changed."""
        est = self._est
        push_block = getattr(est, "push_imu_block", None)
        if push_block is None:
            return False
        t_prev = est.t_us
        if t_prev is not None and block[0].t_us < t_prev - 1_000_000:
            return False                                  # a reboot: `_tick` restarts the estimator
        t_l = list(map(_T_US, block))
        for a, b in zip(t_l, t_l[1:], strict=False):
            if b <= a:
                return False
        m = len(block)
        if not all(map(_three_vectors, block)):
            return False                                   # a vector of another length: `_tick` rejects it
        try:
            gyro = np.fromiter(chain.from_iterable(map(_GYRO, block)), float, 3 * m).reshape(m, 3)
            accel = np.fromiter(chain.from_iterable(map(_ACCEL, block)), float, 3 * m).reshape(m, 3)
        except (TypeError, ValueError):                    # a malformed sample: `_tick` rejects it, counted
            return False
        link = self._link
        cal = self.imu_calibration
        self._calibration_state(t_l[0])
        if cal.learning and cal.add_block(t_l, gyro, accel):
            self._calibrated()
        if cal.updates and not cal.offset_zero:  # a zero offset (no axis significant) changes nothing
            gyro = gyro - cal.offset_rad_s
            make = ImuSample._make  # the observer's samples with the same corrected gyro (not _replace: slower)
            block = [make((s[0], s[1], tuple(g), *s[3:])) for s, g in zip(block, gyro.tolist(), strict=True)]
        log = self._log
        gap = self._gap_us
        last = self._last_imu
        last_index = self._last_index
        for u in link.uwb.drain():
            self._push_range(u)
        esc_events: list[tuple[int, int, list[float]]] = []
        esc_at: list[Any] = [None] * len(block)
        pending = self._pending_esc
        for k, s in enumerate(block):
            if last_index is not None and s.index > last_index + 1:
                log.count("imu_dropped_in_queue", s.index - last_index - 1)
            last_index = s.index
            if last is not None and s.t_us - last.t_us > gap:
                log.count("imu_gaps")
            e = pending or link.esc.get_nowait()
            if e is not None:
                if e.t_us <= s.t_us:
                    self._last_imu = last
                    esc_events.append((k, e.t_us, list(self._rotor_speeds(e))))
                    esc_at[k] = e
                    pending = None
                else:
                    pending = e
            last = s
        self._last_index = last_index
        self._pending_esc = pending
        res = push_block(t_l, gyro, accel, esc_events)
        if res.esc_rejected:
            log.count("esc_rejected", res.esc_rejected)
        if res.imu_rejected:
            log.count("imu_rejected", res.imu_rejected)
        self._publish_ranges()
        on_block = self._on_imu_block
        if on_block is not None:          # the failsafe's propeller-loss detector, at the IMU rate, in one call
            self._last_imu = block[-1]
            on_block(block, esc_at)
            return True
        on_imu = self._on_imu
        for s, e in zip(block, esc_at, strict=True):
            self._last_imu = s
            on_imu(s, e)  # the failsafe's propeller-loss detector runs at the IMU rate
        return True

    def _publish_ranges(self) -> None:
        """The ranges the estimator applied since the last call, as range telemetry (then forgotten)."""
        rr = self._est.range_record
        if rr:
            tel = self._telemetry.publisher
            if tel is not None:
                gate = self._gate_nis
                for (t_r, anchor, r, ok, nu, S, reason) in rr:
                    tr = innovation_test_ratio(nu, S, gate)
                    tel.publish_range(RangeRecord(t_r, anchor, r, nu, S, tr, ok,
                                                  enum_from_name(RangeReason, reason, RangeReason.OTHER)))
            rr.clear()

    def _tick(self, s: ImuSample) -> None:
        est = self._est
        link = self._link
        if est.t_us is not None and s.t_us < est.t_us - 1_000_000:
            self._restart(f"vehicle clock went back {(est.t_us - s.t_us) / 1e6:.1f} s (reboot?)")
            est = self._est
        if self._last_index is not None and s.index > self._last_index + 1:
            self._log.count("imu_dropped_in_queue", s.index - self._last_index - 1)
        self._last_index = s.index
        last = self._last_imu
        if last is not None and s.t_us - last.t_us > self._gap_us:
            self._log.count("imu_gaps")
        for u in link.uwb.drain():
            self._push_range(u)
        cal = self.imu_calibration
        self._calibration_state(s.t_us)
        if cal.learning:
            try:
                g_a = np.array([s.gyro_flu_rad_s], dtype=float)
                a_a = np.array([s.accel_flu_m_s2], dtype=float)
            except (TypeError, ValueError):
                g_a = None
            if g_a is not None and g_a.shape == (1, 3) and a_a.shape == (1, 3) \
                    and cal.add_block((s.t_us,), g_a, a_a):
                self._calibrated()
        if cal.updates and not cal.offset_zero:
            b0, b1, b2 = cal.offset_tuple
            g = s.gyro_flu_rad_s
            try:
                s = s._replace(gyro_flu_rad_s=(g[0] - b0, g[1] - b1, g[2] - b2))
            except (TypeError, IndexError):
                pass                                       # malformed: the estimator rejects it, counted
        e = self._pending_esc or link.esc.get_nowait()
        esc_pushed = None
        if e is not None:
            if e.t_us <= s.t_us:
                self._push_esc(e)
                self._pending_esc = None
                esc_pushed = e
            else:
                self._pending_esc = e
        if not est.push_imu(s.t_us, s.gyro_flu_rad_s, s.accel_flu_m_s2):
            self._log.count("imu_rejected")
            if not _three_vectors(s):  # malformed (rejected and counted): the IMU observer and `last_imu` do not
                self._publish_ranges()  # get it (they unpack three axes); a NaN sample still reaches them
                return
        self._publish_ranges()
        self._last_imu = s
        self._on_imu(s, esc_pushed)  # the failsafe's propeller-loss detector runs at the IMU rate

    def _calibration_state(self, t_us: int) -> None:
        """The vehicle's state for the gyro offset calibration before the samples from ``t_us`` on: it learns
        while PX4 reports disarmed and on the ground and the rotors are stopped (the latest ESC speeds), at rest
        by its own test; the first sample's time starts the pre-arm wait (`imu_calibration_settled`)."""
        if self._first_imu_t_us is None:
            self._first_imu_t_us = t_us
        st = getattr(self._link, "status", None)
        if st is None:
            self.imu_calibration.set_vehicle_state(False, False)
            return
        still = not any(self._rotor_w)
        self.imu_calibration.set_vehicle_state(bool(st.armed), still and st.landed_state == LandedState.ON_GROUND)

    def _calibrated(self) -> None:
        cal = self.imu_calibration
        if cal.updates == 1 or cal.updates % 40 == 0:  # the first offset, then every 10 s of a long rest
            b, se = cal.offset_rad_s, cal.std_error_rad_s
            self._log.event("imu", Severity.INFO,
                            f"gyro offset at rest over {cal.samples} samples: ({b[0]:+.4f}, {b[1]:+.4f}, "
                            f"{b[2]:+.4f}) rad/s (standard error {se[0]:.4f}, {se[1]:.4f}, {se[2]:.4f}; an axis "
                            f"under {cal.params.significant_sigmas:g} standard errors is left 0)")

    def _push_range(self, u: UwbRange) -> None:
        if u.invalid:
            self._log.count("uwb_invalid")
            return
        idx = self._anchor_index.get(u.anchor_id)
        if idx is None:
            self._log.count("uwb_unknown_anchor")
            return
        if u.nlos_suspected:
            self._log.count("uwb_nlos_flagged")  # fused: the Mahalanobis gate decides
        self._last_range_t_us = u.t_us
        self._est.push_range(u.t_us, idx, u.range_m, std_m=u.range_std_m)  # rejections counted by the estimator

    def _push_esc(self, e: Any) -> None:
        """The ESC speeds into the estimator's rotor input. Thrust follows the *air-relative* speed s = Ω + r
        (Mueller, PhD thesis, [P3] Sec. 3.2); the ESCs report the body-relative |Ω|. With the rotor spin signs
        known (`set_rotor_spin`, the failsafe's airframe) the estimator gets | |Ω_i| + σ_i r |: the same in
        normal flight (r ≈ 0), but spinning at 20 rad/s after a propeller loss the body-relative speeds
        overstate the thrust by 4 % (measured: +0.3 m height bias of the estimate and a 0.7 m sag of the
        relaxed hover)."""
        if not self._est.push_esc(e.t_us, self._rotor_speeds(e)):
            self._log.count("esc_rejected")

    def _rotor_speeds(self, e: Any) -> list[float]:
        """The rotor speeds the estimator gets for the ESC sample ``e`` (`_push_esc`), with the yaw rate of the
        last IMU sample; the task's rotor-speed list, updated in place (the estimator copies it)."""
        n = len(self._rotor_w)
        spin = self._rotor_spin
        last = self._last_imu
        r = last.gyro_flu_rad_s[2] if spin is not None and last is not None else 0.0
        for k, w in enumerate(e.omega_rad_s):
            i = e.first_index + k
            if i < n:
                self._rotor_w[i] = abs(w) if spin is None or w == 0.0 else abs(abs(w) + spin[i] * r)
        return self._rotor_w

    def _restart(self, why: str) -> None:
        self._est = self._factory(self._cfg)
        self.imu_calibration.end_run()
        self._restarts += 1
        self._pending_esc = None
        self._log.event("estimator", Severity.WARNING, f"estimator restarted: {why}")
