"""Mission protocol with pymavlink as the client: upload, download, clear; fence/rally; legacy; retries."""

from __future__ import annotations

from uwbproto.dialect import uwb as d


def item(seq, lat=473977420, lon=85455940, alt=5.0, cmd=16, mtype=0, frame=6):
    return d.MAVLink_mission_item_int_message(1, 1, seq, frame, cmd, 0, 1, 0.0, 3.0, 0.0, float("nan"), lat, lon,
                                              alt, mtype)


def upload(client, items, mtype=0, t=0):
    out = client.send(d.MAVLink_mission_count_message(1, 1, len(items), mtype), now_us=t)
    sent = 0
    while out and out[0].get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
        seq = out[0].seq
        sent += 1
        out = client.send(items[seq])
    return out, sent


def test_upload_download_clear_mission(gcs, endpoint, vehicle):
    items = [item(i, lat=473977420 + 1350 * i) for i in range(3)]
    ack, sent = upload(gcs, items)
    assert sent == 3 and ack[0].get_type() == "MISSION_ACK" and ack[0].type == 0
    assert len(vehicle.missions[0]) == 3 and vehicle.missions[0][1].x == 473977420 + 1350
    count = gcs.send(d.MAVLink_mission_request_list_message(1, 1, 0))
    assert count[0].get_type() == "MISSION_COUNT" and count[0].count == 3
    got = [gcs.send(d.MAVLink_mission_request_int_message(1, 1, s, 0))[0] for s in range(3)]
    assert [(g.seq, g.x, g.command) for g in got] == [(i, 473977420 + 1350 * i, 16) for i in range(3)]
    assert gcs.send(d.MAVLink_mission_ack_message(1, 1, 0, 0)) == []
    legacy = gcs.send(d.MAVLink_mission_request_message(1, 1, 2, 0))[0]
    assert legacy.get_type() == "MISSION_ITEM" and abs(legacy.x - 47.397742 - 2 * 1.35e-4) < 5e-6  # float32 legacy field
    assert gcs.send(d.MAVLink_mission_clear_all_message(1, 1, 0))[0].type == 0
    assert endpoint.mission.count() == 0 and vehicle.missions[0] == ()


def test_empty_lists_for_fence_and_rally_and_upload_of_each(gcs, endpoint):
    for t in (0, 1, 2):
        c = gcs.send(d.MAVLink_mission_request_list_message(1, 1, t))[0]
        assert (c.count, c.mission_type) == (0, t)
    fence = [item(i, cmd=5001, mtype=1, frame=5) for i in range(4)]
    fence = [d.MAVLink_mission_item_int_message(1, 1, i, 5, 5001, 0, 1, 4.0, 0, 0, 0, 473977420 + i, 85455940, 0, 1)
             for i in range(4)]
    ack, _ = upload(gcs, fence, mtype=1)
    assert ack[0].type == 0 and endpoint.mission.count(1) == 4 and endpoint.mission.count(0) == 0
    rally = [d.MAVLink_mission_item_int_message(1, 1, 0, 6, 5100, 0, 1, 0, 0, 0, 0, 473977420, 85455940, 10, 2)]
    ack, _ = upload(gcs, rally, mtype=2)
    assert ack[0].type == 0 and endpoint.mission.count(2) == 1
    gcs.send(d.MAVLink_mission_clear_all_message(1, 1, 255))
    assert [endpoint.mission.count(t) for t in (0, 1, 2)] == [0, 0, 0]


def test_unsupported_item_rejects_upload_and_keeps_old_mission(gcs, endpoint):
    upload(gcs, [item(0)])
    ack, _ = upload(gcs, [item(0), item(1, cmd=31000)])
    assert ack[0].type == 3  # MAV_MISSION_UNSUPPORTED
    assert endpoint.mission.count() == 1


def test_lost_item_is_re_requested_and_transfer_times_out(gcs, endpoint):
    req = gcs.send(d.MAVLink_mission_count_message(1, 1, 2, 0), now_us=0)
    assert req[0].seq == 0
    retry = [m for m in gcs.tick(300_000) if m.get_type() == "MISSION_REQUEST_INT"]
    assert [m.seq for m in retry] == [0]
    out = gcs.send(item(0), now_us=310_000)
    assert out[0].seq == 1
    assert gcs.send(item(0), now_us=320_000)[0].seq == 1  # duplicate: ask again for 1
    cancelled = [m for m in gcs.tick(6_000_000) if m.get_type() == "MISSION_ACK"]
    assert cancelled[0].type == 15 and not endpoint.mission.uploading


def test_float_mission_item_is_accepted_and_converted(gcs, endpoint):
    gcs.send(d.MAVLink_mission_count_message(1, 1, 1, 0))
    ack = gcs.send(d.MAVLink_mission_item_message(1, 1, 0, 3, 16, 0, 1, 0, 2, 0, 0, 47.3977, 8.5456, 5.0, 0))
    assert ack[0].type == 0 and abs(endpoint.mission.items()[0].x - 473977000) <= 40  # float32 input


def test_mission_current_and_item_reached_come_from_the_snapshot(gcs, endpoint, vehicle):
    from dataclasses import replace

    from sitl.mavlink.vehicle_interface import MissionProgress
    upload(gcs, [item(i) for i in range(3)])
    snap = replace(vehicle.snapshot(1_000_000), mission=MissionProgress(current_seq=1, reached_seq=0,
                                                                        reached_count=1))
    out = gcs.decode(endpoint.on_tick(1_000_000, snap))
    cur = [m for m in out if m.get_type() == "MISSION_CURRENT"]
    assert cur and (cur[0].seq, cur[0].total) == (1, 3)
    assert [m.seq for m in out if m.get_type() == "MISSION_ITEM_REACHED"] == [0]
    # PX4 v1.16 re-sends the last MISSION_ITEM_REACHED 10 more times at 1 Hz (11 copies on the wire), then stops
    repeats = [[m.seq for m in gcs.decode(endpoint.on_tick(t_us, snap)) if m.get_type() == "MISSION_ITEM_REACHED"]
               for t_us in range(1_500_000, 14_000_000, 500_000)]
    assert sum(repeats, []) == [0] * 10
    assert [k for k, r in enumerate(repeats) if r] == list(range(1, 21, 2))  # at 2.0, 3.0, ... 11.0 s
