"""PX4's pre-arm timeline seen with pymavlink on the emulated vehicle (lockstep, in memory).

PX4 v1.16 (``Commander::arm`` in src/modules/commander/Commander.cpp) refuses an ARM while its health and arming
checks fail with STATUSTEXT CRITICAL "Arming denied: Resolve system health failures first" and COMMAND_ACK
TEMPORARILY_REJECTED; SYS_STATUS's pre-arm-check health bit and HEARTBEAT's STANDBY (UNINIT before) report the
same checks. These tests hold the emulation to that: the bit, STANDBY and the first accepted ARM come at the very
same step, and every refusal carries the text.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mav

from sitl.testing import LockstepGcs
from uwbproto.mavlink import SysStatusSensor

DENIED_TEXT = "Arming denied: Resolve system health failures first\t"
STEP_S = 0.001
BOOT_WINDOW_S = 0.5  # the emulated vehicle passes its checks well within this (GPS-aided estimate)


def _statustexts(g: LockstepGcs, since_us: int) -> list[tuple[int, int, str]]:
    """(time of the last chunk, severity, text) of the STATUSTEXTs on the GCS link; PX4 sends a text longer than
    50 bytes as chunks sharing a nonzero id (chunk_seq 0, 1, ...)."""
    out: list[tuple[int, int, str]] = []
    open_id = 0
    for r in g.messages("STATUSTEXT", "gcs", since_us):
        m = r.msg
        if m.id and m.id == open_id and m.chunk_seq > 0:
            out[-1] = (r.t_us, out[-1][1], out[-1][2] + m.text)
        else:
            out.append((r.t_us, m.severity, m.text))
            open_id = m.id
    return out


def _booting() -> LockstepGcs:
    g = LockstepGcs.for_scenario()
    g.run(STEP_S)  # the GCS heartbeat is seen first: STATUSTEXT is only sent to a link with a GCS (PX4)
    return g


def _prearm_timeline() -> tuple[list[tuple[int, bool]], list[tuple[int, int]]]:
    """Every step: the SYS_STATUS pre-arm bit (SYS_STATUS at 1 kHz) and the HEARTBEAT system_status (requested
    with MAV_CMD_REQUEST_MESSAGE every step), with their times; no ARM is sent."""
    g = _booting()
    g.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_SYS_STATUS, 1000)
    g.run(STEP_S)
    t0 = g.now_us
    for _ in range(round(BOOT_WINDOW_S / STEP_S)):
        g.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HEARTBEAT)
        g.run(STEP_S)
    bits = [(r.t_us, bool(r.msg.onboard_control_sensors_health & SysStatusSensor.PREARM_CHECK))
            for r in g.messages("SYS_STATUS", "gcs", t0)]
    states = [(r.t_us, r.msg.system_status) for r in g.messages("HEARTBEAT", "gcs", t0 + 1)]
    return bits, states


def test_prearm_bit_standby_and_the_first_accepted_arm_come_at_the_same_step():
    bits, states = _prearm_timeline()
    t_bit = next(t for t, ok in bits if ok)
    t_standby = next(t for t, s in states if s == mav.MAV_STATE_STANDBY)
    # before: refused and reported as failing; after: healthy and STANDBY at every step (no flicker)
    assert all(not ok for t, ok in bits if t < t_bit) and all(ok for t, ok in bits if t >= t_bit)
    assert all(s == mav.MAV_STATE_UNINIT for t, s in states if t < t_standby)
    assert all(s == mav.MAV_STATE_STANDBY for t, s in states if t >= t_standby)
    assert t_standby == t_bit
    assert len([t for t, ok in bits if not ok]) >= 10  # a refusal phase of at least 10 steps exists

    # the same boot (seeded, deterministic), now with an ARM at every step: the first accepted one is the step
    # at which the bit came on; every earlier one is refused with PX4's text
    g = _booting()
    g.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_SYS_STATUS, 1000)
    g.run(STEP_S)
    t0 = g.now_us
    while not g.armed and g.now_us - t0 < BOOT_WINDOW_S * 1e6:
        g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        g.run(STEP_S)
    acks = [(r.t_us, r.msg.result) for r in g.messages("COMMAND_ACK", "gcs", t0)
            if r.msg.command == mav.MAV_CMD_COMPONENT_ARM_DISARM]
    t_accept = next(t for t, res in acks if res == mav.MAV_RESULT_ACCEPTED)
    assert t_accept == t_bit
    refused = [t for t, res in acks if t < t_accept]
    # one answer per ARM, at every step from the first ARM on until the bit came on, each a refusal
    assert refused == [t for t, ok in bits if refused[0] <= t < t_bit] and len(refused) >= 10
    assert {res for t, res in acks if t < t_accept} == {mav.MAV_RESULT_TEMPORARILY_REJECTED}
    denials = [(t, sev) for t, sev, text in _statustexts(g, t0) if text == DENIED_TEXT]
    assert [t for t, _ in denials] == refused  # each refusal comes with the text, in the same step
    assert {sev for _, sev in denials} == {mav.MAV_SEVERITY_CRITICAL}
    chunks = [r.msg for r in g.messages("STATUSTEXT", "gcs", t0) if r.msg.text.startswith("Arming denied")]
    assert chunks[0].text == DENIED_TEXT[:50] and chunks[0].id != 0 and chunks[0].chunk_seq == 0  # 52 bytes: 2 chunks


def test_a_refused_arm_sent_again_is_evaluated_again_not_replayed():
    """MAVSDK and scripts resend ARM while PX4 boots; a refusal must not be replayed from the retry cache."""
    g = _booting()
    t0 = g.now_us
    g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    g.run(STEP_S)
    assert g.acks(mav.MAV_CMD_COMPONENT_ARM_DISARM, t0) == [mav.MAV_RESULT_TEMPORARILY_REJECTED]
    assert g.run(BOOT_WINDOW_S, until=lambda: not g.stack.cmdr.preflight_failures(g.stack._inputs()),
                 check_every_us=1000)
    t1 = g.now_us
    g.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # identical command, well inside the 2 s retry window
    g.run(STEP_S)
    assert g.acks(mav.MAV_CMD_COMPONENT_ARM_DISARM, t1) == [mav.MAV_RESULT_ACCEPTED]
    assert g.armed and "Armed by external command\t" in g.texts(t1)
