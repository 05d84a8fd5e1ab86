"""Parameter table and service: PX4 names/types/defaults, bytewise INT32 echo, _HASH_CHECK, range refusal."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from sitl.mavlink.params import ParameterTable, float32
from uwbproto.dialect import uwb as d

CAPTURE_TSV = Path(__file__).resolve().parents[3] / "sitl" / "mavlink" / "data" / "px4_v1_16_sih_capture.tsv"


def _bytewise(i: int) -> float:
    return struct.unpack("<f", struct.pack("<i", i))[0]


def test_table_matches_the_v116_capture():
    table = ParameterTable.load()
    rows = [ln.split("\t") for ln in CAPTURE_TSV.read_text().splitlines()
            if ln and not ln.startswith("#") and not ln.startswith("name\t") and not ln.startswith("_HASH")]
    assert len(table) == len(rows) == 916
    for name, ptype, value in rows:
        spec = table.spec(name)
        assert spec.ptype == ptype
        if ptype == "REAL32":
            assert table.get(name) == float32(float(value))
        elif int(value) != 2143289344:  # NaN-collapsed -1 of the capture (data/derive_params.py)
            assert table.get(name) == int(value)
        else:
            assert table.get(name) == -1


def test_index_order_is_alphabetical_and_stable():
    t = ParameterTable.load()
    assert t.names == sorted(t.names)
    assert t.index_of("MIS_TAKEOFF_ALT") == t.names.index("MIS_TAKEOFF_ALT")


def test_typed_reads_and_change_notifications(params):
    seen = []
    params.subscribe(lambda n, v: seen.append((n, v)))
    assert params.get_float("MIS_TAKEOFF_ALT") == 2.5 and params.get_int("COM_DL_LOSS_T") == 10
    with pytest.raises(TypeError):
        params.get_int("MIS_TAKEOFF_ALT")
    with pytest.raises(KeyError, match="no PX4 parameter"):
        params.get("NOT_A_PARAM")
    assert params.set("COM_OF_LOSS_T", 2.0)
    assert not params.set("COM_OF_LOSS_T", 61.0)  # max 60 (commander_params.yaml)
    assert not params.set("NAV_DLL_ACT", 4)  # not an allowed value
    assert seen == [("COM_OF_LOSS_T", 2.0)]


def test_param_set_int_is_echoed_bytewise_on_this_and_other_links(endpoint, gcs, api, params):
    replies = api.send(d.MAVLink_param_set_message(1, 1, b"COM_DL_LOSS_T", _bytewise(7), 6))
    assert len(replies) == 1 and replies[0].get_type() == "PARAM_VALUE"
    r = replies[0]
    assert struct.pack("<f", r.param_value) == struct.pack("<i", 7) and r.param_type == 6
    assert r.param_count == 916 and r.param_index == params.index_of("COM_DL_LOSS_T")
    assert params.get_int("COM_DL_LOSS_T") == 7
    other = gcs.decode(endpoint.on_bytes("onboard", api.mav.param_set_encode(
        1, 1, b"COM_DL_LOSS_T", _bytewise(8), 6).pack(api.mav), 0))
    assert [m.param_id for m in other] == ["COM_DL_LOSS_T"]  # broadcast to the GCS link too


def test_negative_int_param_survives_bytewise(api, params):
    r = api.send(d.MAVLink_param_request_read_message(1, 1, b"COM_FLTMODE1", -1))[0]
    assert struct.unpack("<i", struct.pack("<f", r.param_value))[0] == -1


def test_out_of_range_set_is_refused_with_the_current_value(api, params):
    replies = api.send(d.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 500.0, 9))
    values = [m for m in replies if m.get_type() == "PARAM_VALUE"]
    assert values[0].param_value == pytest.approx(2.5) and params.get_float("MIS_TAKEOFF_ALT") == 2.5
    assert any(m.get_type() == "STATUSTEXT" for m in replies)


def test_unknown_name_and_type_mismatch_get_no_param_value(api):
    assert [m.get_type() for m in api.send(d.MAVLink_param_set_message(1, 1, b"NOPE", 1.0, 9))] == ["STATUSTEXT"]
    assert [m.get_type() for m in api.send(d.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 1.0, 6))] == [
        "STATUSTEXT"]
    assert api.send(d.MAVLink_param_request_read_message(1, 1, b"NOPE", -1)) == []


def test_param_list_streams_all_then_hash_and_hash_set_stops_it(api, params):
    got = api.send(d.MAVLink_param_request_list_message(1, 1))
    t = 0
    while t < 2_000_000:
        t += 10_000
        got += [m for m in api.tick(t) if m.get_type() == "PARAM_VALUE"]
    names = [m.param_id for m in got]
    assert names[:916] == params.names and names[916] == "_HASH_CHECK" and len(names) == 917
    h = got[916]
    assert h.param_index == 65535 and h.param_type == 5
    assert struct.unpack("<I", struct.pack("<f", h.param_value))[0] == params.hash_check()
    # a stream can be stopped by PARAM_SET _HASH_CHECK
    api.send(d.MAVLink_param_request_list_message(1, 1), now_us=t)
    api.send(d.MAVLink_param_set_message(1, 1, b"_HASH_CHECK", 0.0, 5), now_us=t)
    assert [m for m in api.tick(t + 1_000_000) if m.get_type() == "PARAM_VALUE"] == []


def test_hash_changes_with_a_value(params):
    h0 = params.hash_check()
    params.set("MIS_TAKEOFF_ALT", 3.0)
    assert params.hash_check() != h0


def test_read_by_index_and_wrong_target_is_ignored(api, params):
    r = api.send(d.MAVLink_param_request_read_message(1, 1, b"", 0))[0]
    assert r.param_id == params.names[0] and r.param_index == 0
    assert api.send(d.MAVLink_param_request_read_message(2, 1, b"MIS_TAKEOFF_ALT", -1)) == []
