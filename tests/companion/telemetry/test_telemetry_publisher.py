"""TelemetryPublisher over real zenoh sessions on loopback: never blocking, drop accounting, rate limits,
presence, and the status, parameter and command queryables."""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from collections.abc import Callable

import pytest
from telemetry_helpers import same, sample_records

from companion.telemetry import (
    CommandError,
    FailsafeController,
    FailsafeMode,
    FailsafeReason,
    FailsafeRecord,
    ParameterRegistry,
    ParamSpec,
    QueryError,
    RangeRecord,
    StateFlag,
    StateRecord,
    TelemetryConfig,
    TelemetryError,
    TelemetryPublisher,
    TelemetryRates,
    TelemetrySubscriber,
    Topic,
    decode,
    decode_payload,
    encode,
    topic_of,
)

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]


def state(t_us: int, x: float = 1.0) -> StateRecord:
    return StateRecord(t_us, (x, 2.0, 3.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                       (0.01,) * 9, StateFlag.INITIALISED | StateFlag.HEALTHY, 4)


async def wait_for(pred: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        await asyncio.sleep(0.01)
    return pred()


async def connected(tel: TelemetryPublisher) -> None:
    """Wait until a peer (the consumer) is connected to the publisher's session, and for declarations."""
    assert await wait_for(lambda: len(tel.session.info.peers_zid()) > 0)
    await asyncio.sleep(0.05)


class FakePut:
    """Stands in for a zenoh publisher: records the payloads the drain task hands over."""

    def __init__(self) -> None:
        self.payloads: list[bytes] = []

    def put(self, payload: bytes) -> None:
        self.payloads.append(payload)


# -- never blocking, bounded, counted -----------------------------------------------------------------------

async def test_publish_does_no_io_and_the_hand_off_keeps_the_newest_with_drops_counted(
        pub_config: TelemetryConfig) -> None:
    async with TelemetryPublisher(pub_config) as tel:
        fakes = {t: FakePut() for t in (Topic.STATE, Topic.RANGE)}
        real = {t: tel._lanes[t].pub for t in fakes}
        for t, f in fakes.items():
            tel._lanes[t].pub = f
        # the event loop never gets control in between: a consumer (the drain task) cannot make progress
        for i in range(10_000):
            assert tel.publish_state(state(i)) is True
        for i in range(1000):
            tel.publish_range(RangeRecord(i, i % 4, 1.0 + i))
        assert fakes[Topic.STATE].payloads == [] and fakes[Topic.RANGE].payloads == []  # publish did no I/O
        st, rg = tel.stats()["est/state"], tel.stats()["uwb/range"]
        assert (st.queued, st.dropped, tel.pending(Topic.STATE)) == (10_000, 9_999, 1)   # latest wins
        assert (rg.queued, rg.dropped, tel.pending(Topic.RANGE)) == (1000, 968, 32)      # newest 32 kept
        await asyncio.sleep(0)
        await asyncio.sleep(0)
        assert st.sent == 1 and rg.sent == 32 and tel.pending(Topic.STATE) == 0
        seq, rec = decode_payload(Topic.STATE, fakes[Topic.STATE].payloads[0])
        assert (seq, rec.time_us) == (9999, 9999)
        kept = [decode_payload(Topic.RANGE, p)[0] for p in fakes[Topic.RANGE].payloads]
        assert kept == list(range(968, 1000))
        for t, p in real.items():
            tel._lanes[t].pub = p


async def test_a_stuck_consumer_never_blocks_publishing(
        pub_config: TelemetryConfig, consumer: object) -> None:
    gate = threading.Event()
    got = [0]

    def stuck(sample: object) -> None:
        got[0] += 1
        gate.wait(30)  # holds the consumer session's receive thread: TCP and zenoh's queues fill up

    sub = consumer.declare_subscriber(f"{pub_config.prefix}/1/est/state", stuck)  # type: ignore[attr-defined]
    try:
        async with TelemetryPublisher(pub_config) as tel:
            assert await wait_for(lambda: tel.has_subscribers(Topic.STATE))
            n = 80_000  # ~13 MB: more than the loopback socket buffers hold
            for i in range(n):  # each one handed to zenoh; a blocking put would hang here (test timeout)
                assert tel.publish_state(state(i)) is True
                await asyncio.sleep(0)
            st = tel.stats()["est/state"]
            assert (st.queued, st.sent, st.dropped, st.errors) == (n, n, 0, 0)
            assert got[0] == 1  # the consumer is still stuck in its first sample
            gate.set()
            last = -1
            while got[0] != last:  # let the backlog drain
                last = got[0]
                await asyncio.sleep(0.2)
        assert got[0] < n  # the link was congested, and zenoh dropped (DROP) instead of blocking the caller
    finally:
        gate.set()
        sub.undeclare()


async def test_publishing_before_open_or_after_close_is_counted_and_refused(
        pub_config: TelemetryConfig) -> None:
    tel = TelemetryPublisher(pub_config)
    assert tel.publish_state(state(0)) is False
    async with tel:
        assert tel.publish_state(state(1)) is True
    assert tel.publish_state(state(2)) is False
    st = tel.stats()["est/state"]
    assert (st.offered, st.closed, st.queued, st.sent) == (3, 2, 1, 1)


async def test_publishing_from_another_thread_is_forwarded_to_the_loop(pub_config: TelemetryConfig) -> None:
    async with TelemetryPublisher(pub_config) as tel:
        th = threading.Thread(target=lambda: [tel.publish_state(state(i)) for i in range(5)])
        th.start()
        th.join()
        assert await wait_for(lambda: tel.stats()["est/state"].offered == 5)
        assert tel.stats()["est/state"].queued == 5


# -- rate limits ------------------------------------------------------------------------------------------

async def test_the_rate_limit_runs_on_record_time(pub_config: TelemetryConfig) -> None:
    cfg = pub_config.with_(rates=TelemetryRates(state_hz=100.0, failsafe_hz=2.0))
    async with TelemetryPublisher(cfg) as tel:
        fake, fs_fake = FakePut(), FakePut()
        real, fs_real = tel._lanes[Topic.STATE].pub, tel._lanes[Topic.FAILSAFE].pub
        tel._lanes[Topic.STATE].pub, tel._lanes[Topic.FAILSAFE].pub = fake, fs_fake
        for i in range(1000):  # 1 kHz estimator ticks, 1 s of record time
            tel.publish_state(state(i * 1000 + (7 if i % 3 else 0)))  # with a little jitter
            await asyncio.sleep(0)
        st = tel.stats()["est/state"]
        assert (st.queued, st.decimated) == (100, 900)
        times = [decode_payload(Topic.STATE, p)[1].time_us for p in fake.payloads]
        assert times == [i * 10_000 + (7 if (i * 10) % 3 else 0) for i in range(100)]
        # failsafe at 10 Hz with a mode change at 0.8 s: periodic at 2 Hz, the change at once
        for k in range(20):
            mode = FailsafeMode.NORMAL if k < 8 else FailsafeMode.EMERGENCY_HOVER
            reason = FailsafeReason.NONE if k < 8 else FailsafeReason.POSITIONING_LOST
            tel.publish_failsafe(FailsafeRecord(k * 100_000, mode, 0 if k < 8 else 800_000, reason))
            await asyncio.sleep(0)
        sent = [decode_payload(Topic.FAILSAFE, p)[1] for p in fs_fake.payloads]
        assert [r.time_us for r in sent] == [0, 500_000, 800_000, 1_300_000, 1_800_000]
        assert sent[2].mode is FailsafeMode.EMERGENCY_HOVER
        tel._lanes[Topic.STATE].pub, tel._lanes[Topic.FAILSAFE].pub = real, fs_real



async def test_decimates_skips_exactly_the_records_publish_would_drop(pub_config: TelemetryConfig) -> None:
    """A 500 Hz failsafe stream into the 2 Hz topic, with mode changes: asking `decimates` first and publishing
    only when it says no gives the same records on the wire and the same counters as publishing every record."""
    cfg = pub_config.with_(rates=TelemetryRates(failsafe_hz=2.0))

    def stream():
        for k in range(2000):                             # 4 s at 500 Hz
            t = k * 2_000
            emergency = 1_234_000 <= t < 2_500_000 or t >= 3_100_000
            mode = FailsafeMode.EMERGENCY_HOVER if emergency else FailsafeMode.NORMAL
            reason = FailsafeReason.POSITIONING_LOST if emergency else FailsafeReason.NONE
            yield FailsafeRecord(t, mode, 0, reason), (mode, reason, FailsafeController.NORMAL, False, frozenset())

    got = []
    for ask in (False, True):
        async with TelemetryPublisher(cfg) as tel:
            fake, real = FakePut(), tel._lanes[Topic.FAILSAFE].pub
            tel._lanes[Topic.FAILSAFE].pub = fake
            skipped = 0
            for rec, change in stream():
                if ask and tel.decimates(Topic.FAILSAFE, rec.time_us, change):
                    skipped += 1
                    continue
                tel.publish_failsafe(rec)
                await asyncio.sleep(0)
            await asyncio.sleep(0)
            st = tel.stats()[Topic.FAILSAFE.value]
            got.append(([decode_payload(Topic.FAILSAFE, p)[1].time_us for p in fake.payloads],
                        (st.offered, st.queued, st.decimated), skipped))
            tel._lanes[Topic.FAILSAFE].pub = real
    (sent_a, counts_a, _), (sent_b, counts_b, skipped_b) = got
    assert sent_a == sent_b and counts_a == counts_b
    assert counts_a[0] == 2000 and 10 <= len(sent_a) <= 14     # 2 Hz for 4 s plus the three changes
    assert skipped_b == counts_b[2] > 1900                      # every dropped record was never built
    assert 1_234_000 in sent_b and 2_500_000 in sent_b and 3_100_000 in sent_b  # each change at once


# -- end to end in one process ----------------------------------------------------------------------------

async def test_a_subscriber_decodes_every_record_type_exactly(
        pub_config: TelemetryConfig, consumer: object) -> None:
    records = sample_records(3)
    got: list[object] = []
    sub = TelemetrySubscriber(consumer, prefix=pub_config.prefix, on_message=got.append).start()
    try:
        async with TelemetryPublisher(pub_config) as tel:
            assert await wait_for(lambda: all(tel.has_subscribers(t) for t in Topic))
            for r in records:
                assert tel.publish(r, force=True)
                await asyncio.sleep(0.002)
            assert await wait_for(lambda: len(got) == len(records))
    finally:
        sub.close()
    by_topic: dict[Topic, list[object]] = {}
    for d in got:
        by_topic.setdefault(d.topic, []).append(d.record)  # type: ignore[attr-defined]
    for t in Topic:
        sent = [r for r in records if topic_of(r) is t]
        assert len(by_topic[t]) == len(sent)
        assert all(same(a, b) for a, b in zip(by_topic[t], sent, strict=True)), t
    assert sub.fleet.vehicles["1"].decode_errors == 0


# -- presence ----------------------------------------------------------------------------------------------

async def test_a_monitor_sees_the_vehicle_appear_and_disappear(
        pub_config: TelemetryConfig, consumer: object) -> None:
    sub = TelemetrySubscriber(consumer, prefix=pub_config.prefix).start()
    try:
        assert await asyncio.to_thread(sub.query_alive, 0.3) == []
        async with TelemetryPublisher(pub_config):
            assert await wait_for(lambda: sub.fleet.vehicles.get("1") is not None
                                  and sub.fleet.vehicles["1"].alive is True)
            assert await asyncio.to_thread(sub.query_alive, 1.0) == ["1"]
        assert await wait_for(lambda: sub.fleet.vehicles["1"].alive is False)
        v = sub.fleet.vehicles["1"]
        assert (v.appeared, v.disappeared) == (1, 1)
        assert await asyncio.to_thread(sub.query_alive, 0.3) == []
    finally:
        sub.close()


async def test_cancelling_the_owner_task_closes_the_session_and_the_vehicle_disappears(
        pub_config: TelemetryConfig, consumer: object) -> None:
    sub = TelemetrySubscriber(consumer, prefix=pub_config.prefix).start()
    opened = asyncio.Event()
    seen: list[TelemetryPublisher] = []

    async def runtime() -> None:
        async with TelemetryPublisher(pub_config) as tel:
            seen.append(tel)
            opened.set()
            while True:
                tel.publish_state(state(int(time.monotonic() * 1e6)))
                await asyncio.sleep(0.005)

    try:
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(runtime())
            await opened.wait()
            assert await wait_for(lambda: "1" in sub.fleet.vehicles and sub.fleet.vehicles["1"].alive is True)
            task.cancel()
        assert task.cancelled()
        assert not seen[0].is_open and seen[0].session.is_closed()
        assert await wait_for(lambda: sub.fleet.vehicles["1"].alive is False)
    finally:
        sub.close()


async def test_serve_runs_the_publisher_as_a_task_of_the_runtimes_task_group(
        pub_config: TelemetryConfig) -> None:
    tel = TelemetryPublisher(pub_config)
    ready = asyncio.Event()
    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(tel.serve(ready))
        await ready.wait()
        assert tel.is_open and tel.publish_state(state(1)) is True
        task.cancel()
    assert not tel.is_open and tel.stats()["est/state"].sent == 1


async def test_a_late_monitor_learns_of_a_vehicle_already_present(pub_config: TelemetryConfig,
                                                                  consumer: object) -> None:
    async with TelemetryPublisher(pub_config):
        await asyncio.sleep(0.1)
        sub = TelemetrySubscriber(consumer, prefix=pub_config.prefix, vehicles=["1"]).start()
        try:
            assert await wait_for(lambda: "1" in sub.fleet.vehicles and sub.fleet.vehicles["1"].alive is True)
        finally:
            sub.close()


def test_opening_on_a_taken_port_is_a_clear_error(pub_config: TelemetryConfig) -> None:
    host, port = pub_config.listen[0].split("/")[1].split(":")
    with socket.socket() as s:
        s.bind((host, int(port)))
        s.listen()

        async def run() -> None:
            async with TelemetryPublisher(pub_config):
                pass

        match = rf"cannot open the zenoh session .*listen \['tcp/127.0.0.1:{port}'\].*Address already in use"
        with pytest.raises(TelemetryError, match=match):
            asyncio.run(run())


# -- queryables --------------------------------------------------------------------------------------------

async def test_the_status_queryable_answers_a_json_snapshot(
        pub_config: TelemetryConfig, consumer: object) -> None:
    sub = TelemetrySubscriber(consumer, prefix=pub_config.prefix)
    async with TelemetryPublisher(pub_config) as tel:
        tel.publish_state(state(123_000, x=4.5))
        tel.publish_range(RangeRecord(123_000, 2, 3.5, accepted=True))
        tel.set_status(flight="hover", link="connected")
        await connected(tel)
        status = await asyncio.to_thread(sub.query_status, 2.0)
    s = status["1"]
    assert s["vehicle"] == "1" and s["prefix"] == pub_config.prefix and s["open"] is True
    assert s["topics"]["est/state"]["sent"] == 1 and s["topics"]["uwb/range"]["queued"] == 1
    assert s["last"]["est/state"]["position_m"] == [4.5, 2.0, 3.0]
    assert s["last"]["est/state"]["flags"] == ["initialised", "healthy"]
    assert s["status"] == {"flight": "hover", "link": "connected"} and s["time_us"] == 123_000
    assert sub.fleet.vehicles["1"].status == s


def _params() -> ParameterRegistry:
    return ParameterRegistry([
        ParamSpec("ekf/sigma_range_m", 0.1, unit="m", minimum=0.01, maximum=2.0),
        ParamSpec("flight/pattern", "hover", choices=("hover", "fast_rectangle")),
        ParamSpec("vehicle/mass_kg", 1.2, unit="kg", read_only=True),
    ])


async def test_parameters_are_read_and_set_and_bad_values_are_refused_with_a_reason(
        pub_config: TelemetryConfig, consumer: object) -> None:
    reg = _params()
    changes: list[tuple[str, object, int]] = []
    sub = TelemetrySubscriber(consumer, prefix=pub_config.prefix)
    on_change = lambda n, v: changes.append((n, v, threading.get_ident()))  # noqa: E731
    async with TelemetryPublisher(pub_config, params=reg, on_param_change=on_change,
                                  clock_us=lambda: 42) as tel:
        await connected(tel)
        call = asyncio.to_thread
        everything = await call(sub.get_params, "1")
        assert sorted(everything) == ["ekf/sigma_range_m", "flight/pattern", "vehicle/mass_kg"]
        sigma = everything["ekf/sigma_range_m"]
        assert sigma["unit"] == "m" and sigma["max"] == 2.0
        assert list(await call(sub.get_params, "1", "ekf/*")) == ["ekf/sigma_range_m"]

        ok = await call(sub.set_param, "1", "ekf/sigma_range_m", 0.25)
        assert ok["ok"] is True and ok["value"] == 0.25 and reg.get("ekf/sigma_range_m") == 0.25
        for name, value, reason in [("ekf/sigma_range_m", 5.0, "above the maximum 2 in m"),
                                    ("ekf/sigma_range_m", "x", "expected a number in m"),
                                    ("flight/pattern", "loop", "expected one of 'hover', 'fast_rectangle'"),
                                    ("vehicle/mass_kg", 2.0, "read-only parameter"),
                                    ("no/such", 1, "unknown parameter"),
                                    ("ekf/*", 0.3, "a set needs one parameter name")]:
            with pytest.raises(QueryError) as info:
                await call(sub.set_param, "1", name, value)
            assert info.value.reply["error"] == reason
        assert reg.get("ekf/sigma_range_m") == 0.25 and reg.get("vehicle/mass_kg") == 1.2
        with pytest.raises(QueryError, match="no parameter matches"):
            await call(sub.get_params, "1", "nothing/here")

        # the selector form ?value=... (a bare string for str parameters)
        replies = await call(lambda: list(consumer.get(  # type: ignore[attr-defined]
            f"{pub_config.prefix}/1/param/flight/pattern?value=fast_rectangle", timeout=2.0)))
        assert replies[0].ok is not None and reg.get("flight/pattern") == "fast_rectangle"

        assert await wait_for(lambda: len(changes) == 2)
        assert [(n, v) for n, v, _ in changes] == [("ekf/sigma_range_m", 0.25),
                                                   ("flight/pattern", "fast_rectangle")]
        assert {tid for *_, tid in changes} == {threading.get_ident()}  # delivered on the event loop's thread
        assert tel.stats()["log/event"].queued == 2                      # and logged as events


async def test_commands_run_on_the_loop_and_reply(pub_config: TelemetryConfig, consumer: object) -> None:
    ran: list[tuple[dict[str, object], int]] = []

    async def land(args: dict[str, object]) -> dict[str, object]:
        ran.append((args, threading.get_ident()))
        await asyncio.sleep(0.01)
        return {"landing": True, "descent_m_s": args.get("descent_m_s", 0.5)}

    async def arm(args: dict[str, object]) -> None:
        raise CommandError("not ready: estimator not initialised")

    async def slow(args: dict[str, object]) -> None:
        await asyncio.sleep(10)

    sub = TelemetrySubscriber(consumer, prefix=pub_config.prefix)
    cfg = pub_config.with_(command_timeout_s=0.2)
    async with TelemetryPublisher(cfg, commands={"land": land, "arm": arm, "slow": slow}) as tel:
        await connected(tel)
        call = asyncio.to_thread
        r = await call(sub.command, "1", "land", {"descent_m_s": 0.3})
        assert r == {"command": "land", "ok": True, "result": {"landing": True, "descent_m_s": 0.3}}
        assert ran == [({"descent_m_s": 0.3}, threading.get_ident())]
        for name, reason in [("arm", "not ready: estimator not initialised"),
                             ("slow", "timed out after 0.2 s"), ("fly_to_the_moon", "unknown command")]:
            with pytest.raises(QueryError) as info:
                await call(sub.command, "1", name, {})
            assert info.value.reply["error"] == reason


async def test_queries_to_an_absent_vehicle_time_out_cleanly(prefix: str, consumer: object) -> None:
    sub = TelemetrySubscriber(consumer, prefix=prefix)
    with pytest.raises(QueryError, match="no reply"):
        await asyncio.to_thread(sub.set_param, "9", "x", 1, 0.2)
    assert await asyncio.to_thread(sub.query_status, 0.2) == {}


def test_the_publisher_keys_parse_back_with_the_shipped_decoder() -> None:
    tel = TelemetryPublisher(TelemetryConfig(prefix="lab/uwb", vehicle="3"))
    records = sample_records()
    for t, lane in tel._lanes.items():
        payload = encode(next(r for r in records if topic_of(r) is t))
        d = decode(lane.key, payload)
        assert (d.prefix, d.vehicle, d.topic) == ("lab/uwb", "3", t)
