"""Record schema: exact round trips, clear decode errors, the documented layout, alignment with the cores."""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest
from telemetry_helpers import INF, NAN, f32, same, sample_records

from companion.telemetry import records as R
from companion.telemetry.keys import Topic

SAMPLES = sample_records()
IDS = [f"{R.topic_of(r).value}#{i}" for i, r in enumerate(SAMPLES)]


# -- round trips ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("rec", SAMPLES, ids=IDS)
def test_every_record_round_trips_exactly_including_nan_and_inf(rec: R.Record) -> None:
    topic = R.topic_of(rec)
    payload = R.encode(rec, seq=4242)
    d = R.decode(f"uwb/1/{topic.value}", payload)
    assert d.topic is topic and d.seq == 4242 and d.vehicle == "1" and d.prefix == "uwb"
    assert type(d.record) is type(rec)
    assert same(d.record, rec)
    # bit-exact: re-encoding the decoded record gives the same bytes (NaN payloads, signed zeros included)
    assert R.encode(d.record, seq=4242) == payload


def test_every_topic_has_samples_and_the_specific_codec_pairs_agree() -> None:
    assert {R.topic_of(r) for r in SAMPLES} == set(Topic)
    pairs = {Topic.STATE: (R.encode_state, R.decode_state), Topic.HEALTH: (R.encode_health, R.decode_health),
             Topic.RANGE: (R.encode_range, R.decode_range),
             Topic.TRAJECTORY: (R.encode_trajectory, R.decode_trajectory),
             Topic.SETPOINT: (R.encode_setpoint, R.decode_setpoint),
             Topic.FAILSAFE: (R.encode_failsafe, R.decode_failsafe),
             Topic.VEHICLE: (R.encode_vehicle, R.decode_vehicle),
             Topic.SCHED: (R.encode_sched, R.decode_sched),
             Topic.EVENT: (R.encode_event, R.decode_event)}
    for rec in SAMPLES:
        enc, dec = pairs[R.topic_of(rec)]
        assert enc(rec, 3) == R.encode(rec, 3)
        assert same(dec(enc(rec)), rec)


def test_signed_zero_and_nan_keep_their_bits() -> None:
    rec = R.SetpointRecord(1, (-0.0, 0.0, NAN), (INF, -INF, 0.0))
    back = R.decode_setpoint(R.encode_setpoint(rec))
    assert math.copysign(1.0, back.position_m[0]) == -1.0 and math.copysign(1.0, back.position_m[1]) == 1.0
    assert math.isnan(back.position_m[2]) and back.velocity_m_s[:2] == (INF, -INF)


def test_float64_inputs_decode_to_the_nearest_float32_and_overflow_to_inf() -> None:
    rng = np.random.default_rng(7)
    xs = tuple(float(x) for x in rng.standard_normal(3) * 123.456)
    rec = R.StateRecord(1, xs, (1e39, -1e39, 3.4e38), (1.0, 0.0, 0.0, 0.0))
    back = R.decode_state(R.encode_state(rec))
    assert back.position_m == tuple(f32(x) for x in xs)
    assert back.position_m != xs  # they were not float32-representable
    assert back.velocity_m_s == (INF, -INF, f32(3.4e38))
    # times are integers and exact at any size; trajectory coefficients are float64 and exact
    t = R.TrajectoryRecord(2**63 + 1, 0.1, ((0.1,) * 6, (1 / 3,) * 6, (math.pi,) * 6), yaw_rad=0.5)
    assert R.decode_trajectory(R.encode_trajectory(t)) == t


def test_numpy_values_encode_like_python_values() -> None:
    a = np.array([1.5, -2.25, 3.0])
    r1 = R.StateRecord(np.int64(10), a, a, np.array([1.0, 0, 0, 0]), a, np.full(9, 0.5), R.StateFlag(1), 3)
    r2 = R.StateRecord(10, (1.5, -2.25, 3.0), (1.5, -2.25, 3.0), (1.0, 0.0, 0.0, 0.0), (1.5, -2.25, 3.0),
                       (0.5,) * 9, R.StateFlag(1), 3)
    assert R.encode(r1) == R.encode(r2)


# -- decode errors -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("rec", SAMPLES, ids=IDS)
def test_every_truncation_is_a_clear_decode_error(rec: R.Record) -> None:
    topic = R.topic_of(rec)
    payload = R.encode(rec)
    for n in range(len(payload)):
        with pytest.raises(R.DecodeError) as info:
            R.decode(f"uwb/1/{topic.value}", payload[:n])
        msg = str(info.value)
        assert msg.startswith(topic.value) and "\n" not in msg
    with pytest.raises(R.DecodeError, match="trailing bytes|not valid JSON"):
        R.decode(f"uwb/1/{topic.value}", payload + b"\0")


@pytest.mark.parametrize("rec", [r for r in SAMPLES if not isinstance(r, R.HealthRecord)][::2],
                         ids=lambda r: R.topic_of(r).value)
def test_a_newer_version_is_refused_by_name(rec: R.Record) -> None:
    payload = bytearray(R.encode(rec))
    payload[0] = 2
    with pytest.raises(R.DecodeError, match=r"version 2 is not supported \(this decoder reads version 1\)"):
        R.decode_payload(R.topic_of(rec), bytes(payload))


def test_health_version_and_type_are_checked() -> None:
    rec = next(r for r in SAMPLES if isinstance(r, R.HealthRecord))
    obj = json.loads(R.encode_health(rec))
    obj["v"] = 2
    with pytest.raises(R.DecodeError, match="version 2 is not supported"):
        R.decode_health(json.dumps(obj).encode())
    obj["v"], obj["type"] = 1, "est/state"
    with pytest.raises(R.DecodeError, match="holds type 'est/state'"):
        R.decode_health(json.dumps(obj).encode())


def test_a_payload_of_another_record_type_is_refused() -> None:
    state = R.encode(SAMPLES[0])
    with pytest.raises(R.DecodeError, match=r"uwb/range: payload holds record type 1 \(state\), expected 3"):
        R.decode("uwb/1/uwb/range", state)
    with pytest.raises(R.DecodeError, match="looks like a binary record, expected JSON"):
        R.decode("uwb/1/est/health", state)
    health = R.encode(SAMPLES[2])
    with pytest.raises(R.DecodeError, match="record version 123 is not supported"):  # b"{" = 123
        R.decode("uwb/1/est/state", health)


def test_garbage_never_raises_anything_but_decode_error() -> None:
    rng = np.random.default_rng(11)
    topics = list(Topic)
    errors = 0
    for i in range(3000):
        payload = rng.integers(0, 256, int(rng.integers(0, 300))).astype(np.uint8).tobytes()
        try:
            R.decode_payload(topics[i % len(topics)], payload)
        except R.DecodeError:
            errors += 1
    assert errors == 3000  # random bytes never pass the header checks
    # mutations of valid payloads: some still decode (a flipped float is still a float), none crash
    decoded = 0
    for rec in SAMPLES:
        good = R.encode(rec)
        for _ in range(200):
            b = bytearray(good)
            for _ in range(int(rng.integers(1, 4))):
                b[int(rng.integers(0, len(b)))] = int(rng.integers(0, 256))
            try:
                R.decode_payload(R.topic_of(rec), bytes(b))
                decoded += 1
            except R.DecodeError:
                pass
    assert 0 < decoded < 200 * len(SAMPLES)


@pytest.mark.parametrize(("mutate", "match"), [
    (lambda b: b.__setitem__(109, 9), "phase code 9 is not a EstimatorPhase"),
    (lambda b: b.__setitem__(110, 7), "mode code 7 is not a EstimatorMode"),
], ids=["phase", "mode"])
def test_unknown_enum_codes_are_decode_errors(mutate: object, match: str) -> None:
    b = bytearray(R.encode(SAMPLES[0]))
    mutate(b)  # type: ignore[operator]
    with pytest.raises(R.DecodeError, match=match):
        R.decode_state(bytes(b))


def test_reserved_bits_and_bad_strings_are_decode_errors() -> None:
    b = bytearray(R.encode(R.RangeRecord(1, 2, 3.0)))
    b[34] = 0x02
    with pytest.raises(R.DecodeError, match="reserved bits"):
        R.decode_range(bytes(b))
    ev = bytearray(R.encode(R.EventRecord(1, R.Severity.INFO, "ab", "cd")))
    ev[20] = 0xFF
    with pytest.raises(R.DecodeError, match="not UTF-8"):
        R.decode_event(bytes(ev))
    sc = bytearray(R.encode(R.SchedRecord(1, 1.0, (R.TaskStats("ok", 1, 1, 1, 1, 1),))))
    sc[24:26] = b"\xff\xfe"
    with pytest.raises(R.DecodeError, match="name is not UTF-8"):
        R.decode_sched(bytes(sc))
    sc = bytearray(R.encode(R.SchedRecord(1, 1.0, ())))
    sc[20] = 3  # claims 3 tasks, carries none
    with pytest.raises(R.DecodeError, match="expected 24 \\+ 44 x 3"):
        R.decode_sched(bytes(sc))


@pytest.mark.parametrize(("payload", "match"), [
    (b"{not json", "not valid JSON"),
    (b"\xff\xfe", "not a JSON object"),
    (b"{}", "missing field 'v'"),
    (b'{"v": 1, "type": "est/health", "seq": 0}', "missing field"),
    (b"{" + b'"a":' * 1 + b"[" * 100000 + b"}", "not valid JSON|undecodable"),
], ids=["syntax", "binary", "empty", "incomplete", "deep"])
def test_bad_health_json_is_a_decode_error(payload: bytes, match: str) -> None:
    with pytest.raises(R.DecodeError, match=match):
        R.decode("uwb/1/est/health", payload)


def test_health_fields_are_type_checked_by_name() -> None:
    obj = json.loads(R.encode_health(SAMPLES[2]))
    for key, bad, match in [("pos_std_m", [1, 2], "pos_std_m = \\[1, 2\\]: expected a list of 3 numbers"),
                            ("healthy", 1, "healthy = 1: expected true or false"),
                            ("range_test_ratio", "nan", "expected a number or"),
                            ("accepted", {"uwb": 1.5}, "expected an object of integer counts"),
                            ("time_us", True, "time_us = True: expected an integer")]:
        o = dict(obj)
        o[key] = bad
        with pytest.raises(R.DecodeError, match=match):
            R.decode_health(json.dumps(o).encode())


def test_health_json_is_standard_json_with_named_non_finite_values() -> None:
    text = R.encode_health(SAMPLES[2]).decode()

    def refuse(name: str) -> None:
        raise AssertionError(f"non-standard JSON constant {name}")

    obj = json.loads(text, parse_constant=refuse)
    assert obj["range_test_ratio"] == "NaN" and obj["range_nis_mean"] == "Infinity"
    assert obj["accel_test_ratio"] == [1.5, "-Infinity", "NaN"]
    assert obj["anchors"][1]["age_s"] == "Infinity"
    assert obj["v"] == 1 and obj["type"] == "est/health"


# -- keys and dispatch -------------------------------------------------------------------------------------

def test_decode_dispatches_on_the_key_with_multi_chunk_prefixes() -> None:
    d = R.decode("lab/hall2/uwb/17/failsafe/state", R.encode(SAMPLES[11], 9))
    assert (d.prefix, d.vehicle, d.topic, d.seq) == ("lab/hall2/uwb", "17", Topic.FAILSAFE, 9)
    for key, match in [("uwb/1/est/bogus", "not <prefix>/<vehicle>/<topic>"),
                       ("uwb/1/status", "'status' is not a record topic"),
                       ("est/state", "not <prefix>/<vehicle>/<topic>")]:
        with pytest.raises(R.DecodeError, match=match):
            R.decode(key, b"")


# -- layout ----------------------------------------------------------------------------------------------

def test_record_sizes_are_the_documented_ones() -> None:
    assert R.RECORD_SIZE == {Topic.STATE: 112, Topic.RANGE: 40, Topic.TRAJECTORY: 184, Topic.SETPOINT: 64,
                             Topic.FAILSAFE: 40, Topic.VEHICLE: 40, Topic.SCHED: 24, Topic.EVENT: 20}
    for rec in SAMPLES:
        t = R.topic_of(rec)
        if t in (Topic.STATE, Topic.RANGE, Topic.TRAJECTORY, Topic.SETPOINT, Topic.FAILSAFE, Topic.VEHICLE):
            assert len(R.encode(rec)) == R.RECORD_SIZE[t]
    assert len(R.encode(SAMPLES[16])) == 24 + 44 * 5


def test_state_bytes_are_at_the_documented_offsets() -> None:
    rec = R.StateRecord(0x0102030405060708, (1.0, 2.0, 3.0), (4.0, 5.0, 6.0), (0.5, 0.5, 0.5, 0.5),
                        (7.0, 8.0, 9.0), tuple(float(i) for i in range(10, 19)),
                        R.StateFlag.INITIALISED | R.StateFlag.VEHICLE_LINK_LOST, 4, R.EstimatorPhase.GROUND,
                        R.EstimatorMode.A)
    b = R.encode_state(rec, seq=0xA0B0C0D0)
    assert b[0:8] == bytes([1, 1, 104, 0, 0xD0, 0xC0, 0xB0, 0xA0])   # version, type, body_len 104 LE, seq LE
    assert b[8:16] == bytes([8, 7, 6, 5, 4, 3, 2, 1])                 # time_us u64 LE
    assert struct.unpack_from("<3f", b, 16) == (1.0, 2.0, 3.0)        # position_m
    assert struct.unpack_from("<3f", b, 28) == (4.0, 5.0, 6.0)        # velocity_m_s
    assert struct.unpack_from("<4f", b, 40) == (0.5,) * 4             # q_wxyz
    assert struct.unpack_from("<3f", b, 56) == (7.0, 8.0, 9.0)        # omega_rad_s
    assert struct.unpack_from("<9f", b, 68) == tuple(range(10, 19))   # cov_diag
    assert struct.unpack_from("<I", b, 104)[0] == 1 | 1 << 9          # flags
    assert tuple(b[108:112]) == (4, 1, 1, 0)                          # anchors, phase, mode, reserved


def test_range_and_failsafe_bytes_are_at_the_documented_offsets() -> None:
    b = R.encode_range(R.RangeRecord(99, 0x0203, 1.0, 2.0, 3.0, 4.0, True, R.RangeReason.GATE))
    assert b[0:4] == bytes([1, 3, 32, 0]) and struct.unpack_from("<Q4f", b, 8) == (99, 1.0, 2.0, 3.0, 4.0)
    assert tuple(b[32:40]) == (3, 2, 1, 1, 0, 0, 0, 0)
    fs = R.FailsafeRecord(5, R.FailsafeMode.EMERGENCY_HOVER, 3, R.FailsafeReason.DATA_CHANNEL_LOST,
                          R.FailsafeController.EMERGENCY_HOVER, 1.5, 0.0, frozenset({1, 3}), True)
    f = R.encode_failsafe(fs)
    assert struct.unpack_from("<QQff", f, 8) == (5, 3, 1.5, 0.0)
    assert tuple(f[32:37]) == (2, 2, 3, 0b1010, 1)


# -- encode errors -----------------------------------------------------------------------------------------

@pytest.mark.parametrize(("rec", "match"), [
    (R.StateRecord(1, (1.0, 2.0), (0, 0, 0), (1, 0, 0, 0)), r"state.position_m: expected 3 numbers, got 2"),
    (R.StateRecord(-1, (0, 0, 0), (0, 0, 0), (1, 0, 0, 0)), r"state.time_us = -1: expected an integer in"),
    (R.StateRecord(1, (0, 0, 0), (0, 0, 0), (1, 0, 0, 0), anchors_active=300), r"anchors_active = 300"),
    (R.RangeRecord(1, 70000, 1.0), r"uwb/range.anchor_id = 70000: expected an integer in \[0, 65535\]"),
    (R.RangeRecord(1, 1, "far"), r"uwb/range.range_m = 'far': expected a number"),  # type: ignore[arg-type]
    (R.FailsafeRecord(1, R.FailsafeMode.NORMAL, 0, failed_propellers=frozenset({8})), r"rotor index 8"),
    (R.SchedRecord(1, 1.0, (R.TaskStats("x" * 17, 1, 1, 1, 1, 1),)), r"at most 16 bytes"),
    (R.EventRecord(1, R.Severity.INFO, "s" * 33, ""), r"at most 32 bytes"),
    (R.EventRecord(1, R.Severity.INFO, "", "é" * 513), r"1026 bytes, at most 1024"),
    (R.TrajectoryRecord(1, 1.0, ((0.0,) * 6, (0.0,) * 6)), r"expected 3 axes x 6 coefficients"),  # type: ignore[arg-type]
], ids=["vec-len", "neg-time", "u8", "u16", "str-float", "rotor", "name", "source", "text", "coeffs"])
def test_records_that_do_not_fit_give_an_encode_error_naming_the_field(rec: R.Record, match: str) -> None:
    with pytest.raises(R.EncodeError, match=match):
        R.encode(rec)


def test_encode_refuses_what_is_not_a_record() -> None:
    with pytest.raises(R.EncodeError, match="dict is not a telemetry record"):
        R.encode({"time_us": 1})  # type: ignore[arg-type]


# -- helpers on records ------------------------------------------------------------------------------------

def test_state_record_from_estimate_rotates_the_body_velocity_variance_into_the_world() -> None:
    from companion.estimation.estimator import Phase, make_estimate  # the rotation is done once, there

    c = math.cos(math.pi / 4)
    q_WB = np.array([c, 0.0, 0.0, c])  # yaw +90°: body x points north (world +y)
    P = np.diag([0.01, 0.02, 0.03, 1.0, 4.0, 9.0, 1e-4, 2e-4, 3e-4])
    est = make_estimate(1_000_000, [1.0, 2.0, 3.0], [1.0, 0.0, 0.0], q_WB, P, Phase.FLIGHT)
    assert est.vel_W_m_s == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)

    rec = R.state_record_from_estimate(est, omega_rad_s=(0.0, 0.0, 0.5),
                                       flags=R.StateFlag.INITIALISED | R.StateFlag.HEALTHY, anchors_active=4,
                                       mode="B")
    assert rec.cov_diag[0:3] == (0.01, 0.02, 0.03) and rec.cov_diag[6:9] == (1e-4, 2e-4, 3e-4)
    assert rec.cov_diag[3:6] == pytest.approx((4.0, 1.0, 9.0), abs=1e-12)  # body y -> world -x, body x -> +y
    assert rec.yaw_rad == pytest.approx(math.pi / 2)
    assert rec.phase is R.EstimatorPhase.FLIGHT and rec.mode is R.EstimatorMode.B
    assert rec.position_std_m == pytest.approx((0.1, math.sqrt(0.02), math.sqrt(0.03)))


def test_trajectory_record_evaluates_its_quintic() -> None:
    c = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    tr = R.TrajectoryRecord(1_000_000, 2.0, (c, (0.0,) * 6, (1.0, 0, 0, 0, 0, 0)))
    p, v, a = tr.evaluate(1_500_000)  # tau = 0.5
    tau = 0.5
    assert p[0] == pytest.approx(sum(ci * tau**i for i, ci in enumerate(c)))
    assert v[0] == pytest.approx(sum(i * ci * tau ** (i - 1) for i, ci in enumerate(c) if i))
    assert a[0] == pytest.approx(sum(i * (i - 1) * ci * tau ** (i - 2) for i, ci in enumerate(c) if i > 1))
    assert (p[1], p[2]) == (0.0, 1.0)
    assert tr.evaluate(99_000_000)[0] == tr.evaluate(3_000_000)[0]  # clamped to the segment end


def test_px4_mode_names() -> None:
    assert R.px4_mode_name(0x00060000) == "OFFBOARD"
    assert R.px4_mode_name(0x03040000) == "AUTO.LOITER"
    assert R.px4_mode_name(0x06040000) == "AUTO.LAND"
    assert R.px4_mode_name(0) == "UNKNOWN"
    assert R.VehicleRecord(1, True, 0x02040000).px4_mode == "AUTO.TAKEOFF"


def test_record_to_dict_is_strict_json_for_every_record() -> None:
    for rec in SAMPLES:
        json.dumps(R.record_to_dict(rec), allow_nan=False)
    d = R.record_to_dict(SAMPLES[0])
    assert d["flags"] == ["initialised", "healthy", "in_flight"] and d["phase"] == "flight"


def test_enum_from_name_maps_core_enum_members_and_strings() -> None:
    class Mode(str, __import__("enum").Enum):
        EMERGENCY_HOVER = "emergency_hover"
        NEW_MODE = "new_mode"

    assert R.enum_from_name(R.FailsafeMode, Mode.EMERGENCY_HOVER) is R.FailsafeMode.EMERGENCY_HOVER
    assert R.enum_from_name(R.FailsafeMode, "crash_landing") is R.FailsafeMode.CRASH_LANDING
    assert R.enum_from_name(R.FailsafeMode, Mode.NEW_MODE, R.FailsafeMode.UNKNOWN) is R.FailsafeMode.UNKNOWN
    with pytest.raises(ValueError, match="'bogus' is not a FailsafeMode"):
        R.enum_from_name(R.FailsafeMode, "bogus")
    assert R.StateFlag.from_names(["no_ranges", "recent_reset", "something_new"]) == \
        R.StateFlag.NO_RANGES | R.StateFlag.RECENT_RESET


# -- alignment with the cores (tests may import them; the telemetry modules do not) ------------------------

def test_failsafe_codes_cover_every_failsafe_core_enum() -> None:
    sup = pytest.importorskip("companion.failsafe.supervisor")
    for core, ours in [(sup.Mode, R.FailsafeMode), (sup.Controller, R.FailsafeController),
                       (sup.Reason, R.FailsafeReason)]:
        missing = [m.name for m in core if m.name not in ours.__members__]
        assert missing == [], f"{ours.__name__} lacks {missing}"
        assert all(R.enum_from_name(ours, m) is ours[m.name] for m in core)


def test_range_reasons_and_state_flags_cover_the_estimator_enums() -> None:
    state = pytest.importorskip("companion.estimation.state")
    sup = pytest.importorskip("companion.estimation.supervisor")
    assert [m.name for m in state.Reason if m.name not in R.RangeReason.__members__] == []
    # NOT_INITIALISED is the absence of INITIALISED; every other health flag has its own bit (2..7)
    assert [f.name for f in sup.Flag if f.name not in R.StateFlag.__members__] == ["NOT_INITIALISED"]
    assert R.StateFlag.from_names([f.value for f in sup.Flag]) == R.StateFlag(0b1111_1100)


def test_health_record_copies_an_estimator_health_summary() -> None:
    sup = pytest.importorskip("companion.estimation.supervisor")
    s = sup.HealthSummary(
        t_us=5, initialised=True, phase="flight", mode="A", pos_std_m=(0.1, 0.2, 0.3),
        vel_std_m_s=(0.01, 0.02, 0.03), att_std_rad=(0.001, 0.002, 0.003), range_test_ratio=0.4,
        range_nis_mean=1.1, accel_test_ratio=(0.1, 0.2, 0.3), accepted={"uwb": 3}, rejected={"uwb:gate": 1},
        resets={}, anchors=(sup.AnchorHealth(0, True, 0.05, 3, 1, 0.4),), active_anchors=1,
        flags=("degraded_geometry",))
    rec = R.HealthRecord.from_summary(s)
    assert rec.healthy is s.healthy is False
    assert rec.time_us == 5 and rec.anchors[0].age_s == 0.05 and rec.flags == ("degraded_geometry",)
    assert same(R.decode_health(R.encode_health(rec)), rec)
