"""The endpoint's per-step shortcuts keep their answers: services' work is noticed after the idle ticks that skip
their ``busy`` checks, and UWB_RANGE goes out as queued."""

from __future__ import annotations

import math

from uwbproto.dialect import uwb as d
from uwbproto.mavlink import UWB_TAG_COMPONENT_ID


def _idle(endpoint, t0_us: int, n: int = 5) -> int:
    """Tick ``n`` idle milliseconds (the services report idle, the endpoint stops reading their ``busy``)."""
    for k in range(n):
        endpoint.on_tick(t0_us + 1000 * k)
    return t0_us + 1000 * n


def test_a_local_parameter_change_after_idle_ticks_is_broadcast_on_every_link(endpoint, gcs, api, params):
    t = _idle(endpoint, 1_000)
    assert not endpoint._services_dirty  # the shortcut is active: no service has work
    assert params.set("MIS_TAKEOFF_ALT", 3.5)  # changed by the vehicle, not over MAVLink
    out = endpoint.on_tick(t)
    got = {c.link: [m for m in c.decode(out) if m.get_type() == "PARAM_VALUE"] for c in (gcs, api)}
    for lk in ("gcs", "onboard"):
        assert len(got[lk]) == 1, lk
        assert got[lk][0].param_id == "MIS_TAKEOFF_ALT" and math.isclose(got[lk][0].param_value, 3.5)
    # broadcast once: the next tick has no PARAM_VALUE, and the flag is down again
    again = endpoint.on_tick(t + 1000)
    assert [m for m in gcs.decode(again) if m.get_type() == "PARAM_VALUE"] == []
    assert not endpoint._services_dirty


def test_a_param_list_requested_after_idle_ticks_streams_to_the_end(endpoint, gcs, params):
    t = _idle(endpoint, 1_000)
    first = gcs.send(d.MAVLink_param_request_list_message(1, 1), t)
    names = {m.param_id for m in first if m.get_type() == "PARAM_VALUE"}
    for k in range(1, 2000):
        names |= {m.param_id for m in gcs.tick(t + 1000 * k) if m.get_type() == "PARAM_VALUE"}
        if len(names) >= len(params):
            break
    assert len(names) == len(params) == 916


def test_uwb_range_is_sent_once_on_the_onboard_link_from_the_tag_component(endpoint, api, gcs):
    t = _idle(endpoint, 1_000)
    endpoint.send_uwb_range(3, 4.25, t - 500, range_std_m=0.1)
    out = endpoint.on_tick(t)
    onboard = [m for m in api.decode(out) if m.get_type() == "UWB_RANGE"]
    assert [m for m in gcs.decode(out) if m.get_type() == "UWB_RANGE"] == []
    assert len(onboard) == 1
    m = onboard[0]
    assert m.get_srcComponent() == UWB_TAG_COMPONENT_ID
    assert (m.anchor_id, m.time_usec) == (3, t - 500)
    assert math.isclose(m.range_m, 4.25, rel_tol=1e-7) and math.isclose(m.range_std_m, 0.1, rel_tol=1e-6)
    assert [m for m in api.decode(endpoint.on_tick(t + 1000)) if m.get_type() == "UWB_RANGE"] == []
