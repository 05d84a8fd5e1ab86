"""The ground command stream and the hand-back, end to end: a ground station's ``cmd/heartbeat``
every 0.25 s from 9 s to 16 s (noted on the failsafe as the Zenoh command handler does), a 1 s UWB dropout at
11.5 s in between. The dropout: emergency hover, and the normal control back the moment positioning is; the
silence after the last heartbeat: at the 1 s timeout the configured action (``land``) lands the vehicle under
normal control, reported as an event and in the timeline. Embedded lockstep SITL, P3 airframe. And the P6
anchor_dropout scenario (two of five anchors out for 10 s): degraded, flown through, no emergency."""

from __future__ import annotations

import numpy as np
import pytest
from failsafe_jobs import HEARTBEATS, UWB_DROPOUT

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]

S = 1e6


def test_a_uwb_dropout_enters_emergency_hover_and_hands_back_the_moment_positioning_is_back(
        failsafe_flights) -> None:  # noqa: ANN001
    log, info = failsafe_flights["ground"]
    tl = info["failsafe"]["timeline"]
    (eh,) = [e for e in tl if e["to"] == "emergency_hover"]
    (back,) = [e for e in tl if e["from"] == "emergency_hover"]
    t0, t1 = UWB_DROPOUT[0], UWB_DROPOUT[0] + UWB_DROPOUT[1]
    assert eh["reason"] == "positioning_lost" and 0.1 - 0.0055 <= eh["t_us"] / S - t0 <= 0.1021
    # back when the ranges are back and the estimate healthy again: the cause cleared, no crash landing
    assert back["to"] == "normal" and back["reason"] == "cause_cleared" and t1 < back["t_us"] / S < t1 + 0.5
    hb = [e for e in info["events"] if e["source"] == "estimator" and e["text"] == "estimate healthy"]
    assert any(abs(e["t_us"] - back["t_us"]) <= 202_000 for e in hb)  # at the next health evaluation (5 Hz)
    # the setpoint stream: paused during the emergency hover, the director's setpoint at the hand-back tick
    sp = log.setpoint_t_us
    assert not np.any((sp > eh["t_us"] + 20_000) & (sp < back["t_us"]))
    assert np.any((sp >= back["t_us"]) & (sp <= back["t_us"] + 1000))
    # the vehicle kept flying: near the hover point, no contact
    t = log.truth_t_us / S
    sel = (t > t0) & (t < t1 + 3.0)
    p = log.truth_pos_m[sel]
    assert p[:, 2].min() > 1.5 and np.hypot(p[:, 0], p[:, 1]).max() < 0.5
    assert not [c for c in info["contacts"] if t0 * S < c[0] < (t1 + 3.0) * S]


def test_losing_the_ground_command_stream_lands_at_its_timeout_and_is_reported(failsafe_flights) -> None:  # noqa: ANN001
    log, info = failsafe_flights["ground"]
    fs = info["failsafe"]
    a, b, dt = HEARTBEATS
    assert fs["ground"]["armed"] and fs["ground"]["by_command"] == {"heartbeat": round((b - a) / dt) + 1}
    (lost,) = [n for n in fs["notes"] if n["kind"] == "ground_stream_lost"]
    last_hb = b  # the last heartbeat at 16 s; the timeout is 1 s; the failsafe runs every 2 ms
    assert lost["text"] == "land" and 1.0 < lost["t_us"] / S - last_hb <= 1.0 + 0.0021
    ev = [e for e in info["events"] if "ground command stream lost" in e["text"]]
    assert len(ev) == 1 and ev[0]["severity"] == 2 and "action land" in ev[0]["text"]
    # the action: the director lands with PX4 (NAV_LAND) at once; the vehicle lands and disarms
    landing = [e for e in info["events"] if e["source"] == "flight" and e["text"] == "landing"]
    # at once: the request wakes the director's plan poll (50 ms), and the NAV_LAND is acknowledged within the next
    # lockstep block (2.0 ms measured; 18 ms when the director only saw the request at its next poll)
    assert landing and 0 <= landing[0]["t_us"] - lost["t_us"] <= 4_000
    assert info["phase"] == "landed"
    assert any(e["source"] == "flight" and e["text"] == "landed and disarmed" for e in info["events"])
    touch = [c for c in info["contacts"] if c[0] > lost["t_us"]]
    assert touch and touch[0][1] == "touchdown"
    # a controlled landing, not the failsafe's: no failsafe transition after the loss
    assert not [e for e in fs["timeline"] if e["t_us"] >= lost["t_us"]]


def test_two_anchors_out_of_five_are_flown_through_without_an_emergency(failsafe_flights) -> None:  # noqa: ANN001
    # the estimator flags three anchors "degraded geometry" (unhealthy); the failsafe flies on while the
    # covariance stays small (docs/failsafe.md §6): an emergency hover on dead reckoning would be worse
    log, info = failsafe_flights["anchors_out"]
    fs = info["failsafe"]
    assert fs["timeline"] == [], fs["timeline"]
    texts = [e["text"] for e in info["events"] if e["source"] == "failsafe"]
    degraded = [t for t in texts if t.startswith("failsafe: positioning degraded (3 anchors active")]
    assert len(degraded) == 1 and "failsafe: positioning restored" in texts
    t = log.est_t_us
    sel = (t >= 40 * S) & (t <= 50 * S)
    truth = np.stack([np.interp(t[sel], log.truth_t_us, log.truth_pos_m[:, k]) for k in range(3)], axis=1)
    assert np.abs(log.est_pos_m[sel] - truth).max() < 0.1
    assert not [c for c in info["contacts"] if c[0] > 10 * S]
