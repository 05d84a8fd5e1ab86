"""PX4 v1.16 SITL's boot timeline (``[px4] boot = "px4"``) against the captured figures, seen with pymavlink in
lockstep, on the ``sitl_sih`` scenario that selects it; the default ``"fast"`` boot keeps every other test's vehicle
ready at once.

Observed on PX4 v1.16.0 SITL with SIH, seconds after the process starts, 3 boots: first HEARTBEAT 1.34-1.47 s
(system_status UNINIT), ARM accepted from 3.89-4.01 s and refused before with STATUSTEXT CRITICAL "Arming denied:
Resolve system health failures first", HEARTBEAT MAV_STATE_STANDBY 4.38-4.51 s, SYS_STATUS pre-arm check healthy
4.40-4.52 s (both at 1 Hz on the GCS link).
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mav

from sitl.fc.boot import boot_timeline
from sitl.testing import LockstepGcs
from uwbproto.mavlink import SysStatusSensor

DENIED_TEXT = "Arming denied: Resolve system health failures first\t"
PX4 = {"heartbeat": (1.34, 1.47), "arm": (3.89, 4.01), "standby": (4.38, 4.51), "prearm_bit": (4.40, 4.52)}
TOL_S = 0.5


def _within(t_s: float, span: tuple[float, float]) -> bool:
    return span[0] - TOL_S <= t_s <= span[1] + TOL_S


def _px4_boot() -> LockstepGcs:
    """The PX4 twin as a user serves it: SIH airframe, PX4's boot timeline (the scenario's ``[px4] boot``)."""
    g = LockstepGcs.for_scenario("sitl_sih")
    assert g.stack.boot.name == "px4"
    return g


def test_boot_timeline_heartbeat_standby_and_prearm_bit_within_half_a_second_of_px4():
    g = _px4_boot()
    g.run(1.0)
    g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # before PX4's MAVLink runs: nobody answers
    g.run(5.0)
    hb = [(r.t_us / 1e6, r.msg.system_status) for r in g.messages("HEARTBEAT", "gcs")]
    bits = [(r.t_us / 1e6, bool(r.msg.onboard_control_sensors_health & SysStatusSensor.PREARM_CHECK))
            for r in g.messages("SYS_STATUS", "gcs")]
    assert _within(hb[0][0], PX4["heartbeat"]) and hb[0][1] == mav.MAV_STATE_UNINIT  # 1.4 s
    t_standby = next(t for t, s in hb if s == mav.MAV_STATE_STANDBY)
    assert _within(t_standby, PX4["standby"])  # 4.4 s
    assert all(s == mav.MAV_STATE_UNINIT for t, s in hb if t < t_standby)
    t_bit = next(t for t, ok in bits if ok)
    assert _within(t_bit, PX4["prearm_bit"]) and bits[0][0] == pytest.approx(hb[0][0], abs=0.01)
    assert all(not ok for t, ok in bits if t < t_bit) and all(ok for t, ok in bits if t >= t_bit)
    # the GPS bit (MAVSDK's position health) comes with it, as PX4 sets it when its estimator's GPS checks pass
    gps = [(r.t_us / 1e6, bool(r.msg.onboard_control_sensors_health & SysStatusSensor.GPS))
           for r in g.messages("SYS_STATUS", "gcs")]
    assert [ok for _, ok in gps] == [ok for _, ok in bits]
    assert g.acks(mav.MAV_CMD_COMPONENT_ARM_DISARM) == [] and not g.armed
    assert g.stack.home_m is not None  # home from 2.4 s, as PX4's HOME_POSITION
    assert g.instance.endpoint.stats.dropped_before_start >= 1


def test_arm_is_refused_with_px4s_text_until_the_estimator_is_ready_then_accepted():
    g = _px4_boot()
    # the GCS's 1 Hz heartbeats before 1.4 s are not heard (no MAVLink yet): its 2 s one is the first PX4 sees, and
    # STATUSTEXT goes only to a link with a GCS heartbeat (PX4)
    g.run(2.05)
    t0 = g.now_us
    while not g.armed and g.now_us < 6_000_000:
        g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        g.run(0.1)
    acks = [(r.t_us / 1e6, r.msg.result) for r in g.messages("COMMAND_ACK", "gcs", t0)
            if r.msg.command == mav.MAV_CMD_COMPONENT_ARM_DISARM]
    t_accept = next(t for t, res in acks if res == mav.MAV_RESULT_ACCEPTED)
    assert _within(t_accept, PX4["arm"])  # 4.0 s (the first ARM after 3.95 s)
    refused = [t for t, res in acks if t < t_accept]
    assert len(refused) >= 15 and {res for t, res in acks if t < t_accept} == {mav.MAV_RESULT_TEMPORARILY_REJECTED}
    texts = g.texts(t0)
    assert texts.count(DENIED_TEXT) == len(refused)  # every refusal with PX4's text
    assert "Preflight Fail: No valid position estimate\t" in texts
    assert "Armed by external command\t" in texts


def test_the_fast_default_is_ready_at_once_and_the_names_are_checked():
    g = LockstepGcs.for_scenario("sitl_default")
    g.run(0.3)
    g.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HEARTBEAT)
    g.run(0.01)
    hb = g.messages("HEARTBEAT", "gcs")
    assert hb[0].t_us <= 10_000 and hb[-1].msg.system_status == mav.MAV_STATE_STANDBY  # within 0.3 s
    assert boot_timeline("px4").ready_us == 3_950_000 and boot_timeline("fast").ready_us == 0
    with pytest.raises(ValueError, match="unknown boot timeline"):
        boot_timeline("slow")


def test_a_served_vehicle_counts_the_boot_from_the_process_start():
    from sitl.fc.boot import process_age_us

    px4 = boot_timeline("px4")
    quiet = px4.elapsed(700_000)      # 0.7 s of Python start-up: the milestones come 0.7 s earlier on its clock
    assert (quiet.mavlink_start_us, quiet.home_us, quiet.ready_us) == (700_000, 1_700_000, 3_250_000)
    slow = px4.elapsed(3_400_000)     # a start-up slower than PX4's first HEARTBEAT: MAVLink at once, gaps kept
    assert (slow.mavlink_start_us, slow.home_us, slow.ready_us) == (0, 1_000_000, 2_550_000)
    assert px4.elapsed(-5) == px4 and boot_timeline("fast").elapsed(2_000_000) == boot_timeline("fast")
    assert 0 < process_age_us() < 3_600_000_000   # this test process's age, from /proc


def test_mavsdk_on_the_served_twin_arms_once_health_all_ok_and_is_refused_before():
    """MAVSDK 4.1 against ``uwb-sitl serve --scenario sitl_sih`` at 1x: an ARM right after ``first_autopilot`` is
    refused (ActionError COMMAND_DENIED), ``health_all_ok`` comes once the estimator is ready (PX4: 3.0 s after
    ``first_autopilot``, 1.5 -> 4.5 s; here 2.6 s measured: MAVSDK reads it from SYS_STATUS's GPS bit, which PX4
    sets when its GPS checks pass) and the ARM sent then is accepted, as on PX4."""
    import asyncio
    import contextlib
    import time

    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.action.action import ActionError

    from sitl.testing import free_px4_instance, serve_process

    async def main(instance: int, stack: contextlib.ExitStack) -> tuple[str, float]:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{14540 + instance}")
            # the ground station listens before the vehicle starts (as QGC before PX4), so it sees the first
            # HEARTBEAT: a served twin whose start-up took longer than PX4's 1.4 s sends it as its clock starts
            await asyncio.to_thread(stack.enter_context, serve_process(instance, scenario="sitl_sih"))
            drone = await mavsdk.first_autopilot(timeout_s=20.0)
            assert drone is not None
            t_first = time.monotonic()
            tel, act = TelemetryAsync(drone), ActionAsync(drone)
            early = "accepted"
            try:
                await act.arm()
            except ActionError as err:
                early = err.result.name
            async with asyncio.timeout(15.0):
                async for ok in tel.subscribe_health_all_ok():
                    if ok:
                        break
            waited = time.monotonic() - t_first
            await act.arm()  # raises if refused
            return early, waited

    with contextlib.ExitStack() as stack:
        early, waited = asyncio.run(main(free_px4_instance(), stack))
    assert early == "COMMAND_DENIED"
    assert 2.0 <= waited <= 4.5  # PX4 3.0 s (wall time on a loaded machine: a loose bound)
