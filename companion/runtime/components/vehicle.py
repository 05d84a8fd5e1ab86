"""`VehicleMonitor`: the ``vehicle`` task (10 Hz) and the link's state events.

vehicle/status telemetry and the log's vehicle record, PX4 mode changes and STATUSTEXTs as events, the
vehicle's own LOCAL_POSITION_NED into the log, and touchdown detection for the estimator (`ground_phase`).
"""

from __future__ import annotations

import math
from typing import Any

from companion.link import LandedState, LinkState, LinkStateChanged
from companion.runtime.components.estimator_task import EstimatorTask
from companion.runtime.components.failsafe import FailsafePort
from companion.runtime.components.runlog import RunLog
from companion.runtime.components.telemetry import TelemetryComponent
from companion.runtime.flight import FlightDirector
from companion.runtime.flightlog import FlightRecorder
from companion.runtime.scheduler import loop_now_us
from companion.telemetry import LandedState as TLanded
from companion.telemetry import LinkState as TLink
from companion.telemetry import Severity, VehicleRecord, enum_from_name

__all__ = ["VehicleMonitor", "TOUCHDOWN_MARGIN_M", "VEHICLE_HZ"]

VEHICLE_HZ = 10.0
TOUCHDOWN_MARGIN_M = 0.05  # landing: estimate within this of the take-off height = on the floor
_LINK_CODE = {LinkState.SEARCHING: 0, LinkState.CONNECTED: 1, LinkState.LOST: 2}


class VehicleMonitor:
    """Owns the vehicle-side view: PX4 mode, armed edge, take-off height, the estimator's landed override."""

    def __init__(self, link: Any, estimator: EstimatorTask, failsafe: FailsafePort, director: FlightDirector, *,
                 runlog: RunLog, telemetry: TelemetryComponent, recorder: FlightRecorder | None) -> None:
        self._link = link
        self._est = estimator
        self._failsafe = failsafe
        self._director = director
        self._log = runlog
        self._telemetry = telemetry
        self._recorder = recorder
        self._mode_name = ""
        self._vehicle_pos = (math.nan, math.nan, math.nan)
        self._armed_prev = False
        self._ground_z_m: float | None = None
        self._landed_override: bool | None = None

    @property
    def ground_z_m(self) -> float | None:
        """The estimate's height at the last arming (None before)."""
        return self._ground_z_m

    def on_link_state(self, ev: LinkStateChanged) -> None:
        """The link's state changes as events."""
        if ev.state == LinkState.LOST:
            age = (ev.t_us - (ev.last_heartbeat_us or ev.t_us)) / 1e6
            self._log.event("link", Severity.CRITICAL,
                            f"vehicle link lost: no HEARTBEAT for {age:.1f} s; estimate flagged")
        elif ev.state == LinkState.CONNECTED:
            if ev.previous == LinkState.LOST:
                self._log.event("link", Severity.NOTICE, "vehicle link back: estimator resumes")
            else:
                self._log.event("link", Severity.INFO, f"vehicle {ev.sysid} connected")

    def tick(self, deadline_us: int) -> None:
        link = self._link
        st = link.status
        lp = link.local_position.get_nowait()
        if lp is not None:
            self._vehicle_pos = lp.position_enu_m
        for txt in link.statustext.drain():
            self._log.event("vehicle", txt.severity, txt.text.strip())
        vt = self._est.vehicle_time_us()
        if st is None:
            return
        self.ground_phase(st)
        if st.mode != self._mode_name:
            self._log.event("vehicle", Severity.INFO, f"PX4 mode {st.mode}{' (armed)' if st.armed else ''}")
            self._mode_name = st.mode
        hb = link.core.last_heartbeat_us
        hb_age = (loop_now_us() - hb) / 1e6 if hb is not None else math.inf
        code = _LINK_CODE[link.state]
        tel = self._telemetry.publisher
        if tel is not None:
            tel.publish_vehicle(VehicleRecord(
                time_us=vt, armed=st.armed, custom_mode=st.custom_mode,
                landed_state=enum_from_name(TLanded, st.landed_state.name, TLanded.UNDEFINED),
                link_state=TLink.CONNECTED if code == 1 else (TLink.LOST if code == 2 else TLink.UNKNOWN),
                system_status=st.system_status, battery_voltage_v=st.battery_voltage_v,
                battery_remaining=st.battery_remaining, heartbeat_age_s=hb_age, system_id=st.sysid))
            tel.set_status(flight=self._director.phase.value, link=link.state.value, mode=st.mode)
        if self._recorder is not None:
            self._recorder.vehicle(vt, st.custom_mode, st.armed, int(st.landed_state), code, self._vehicle_pos)

    def ground_phase(self, st: Any) -> None:
        """Tell the estimator when the vehicle is on the floor during a landing.

        The flight model ([P6] Eq. 6.9) has no ground reaction: a vehicle resting on the floor with 97 % hover
        thrust looks to it like one sinking at 0.2 m/s (thrust deficit against drag), and PX4 — flying on that
        velocity — keeps the hover thrust, so neither the estimator's thrust-based ground detection nor PX4's
        land detector ever fires. During PX4's landing (MAV_LANDED_STATE LANDING) an estimate within
        ``TOUCHDOWN_MARGIN_M`` of the height at arming is a touchdown: ``set_landed(True)`` (ground model,
        zero-velocity updates) until PX4 takes off again. Disarming (after a landing, or the failsafe's kill after
        its crash landing) is a touchdown too, until the next arming: the stopped rotors would otherwise leave the
        estimator integrating a free fall for the thrust-based detection's hold time (0.5 s, ≈ 1.3 m).
        Otherwise automatic (thrust-based).
        """
        armed = bool(st.armed)
        was_armed = self._armed_prev
        pos = self._est.position()
        if armed and not was_armed and pos is not None:
            self._ground_z_m = pos[2]
        self._armed_prev = armed
        want: bool | None = None
        if armed and self._failsafe.landed:
            want = True  # the failsafe's landing ended and it cut the motors
        elif not armed:
            if was_armed or self._landed_override:
                want = True  # disarmed (a landing, or the failsafe's kill): the motors are stopped
        elif not was_armed:
            want = None  # armed: automatic again (liftoff by thrust)
        elif st.landed_state == LandedState.LANDING:
            touch = pos is not None and self._ground_z_m is not None \
                and pos[2] <= self._ground_z_m + TOUCHDOWN_MARGIN_M
            if touch or self._landed_override:
                want = True
        elif st.landed_state == LandedState.ON_GROUND and self._landed_override:
            want = True  # landed, not yet disarmed
        if want != self._landed_override:
            self._landed_override = want
            self._est.set_landed(want)
            if want:
                self._log.event("estimator", Severity.INFO, "touchdown: estimator in ground mode" if armed
                                else "disarmed: estimator in ground mode")
