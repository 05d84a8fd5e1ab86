"""A link of the endpoint without a pipe in the in-memory transport is detached: its streams and broadcasts, which
``InMemoryTransport.pump`` would drop, are not built. What the attached links get is unchanged, byte for byte
(the PING sequence included: a detached link's PING still counts), and the detached link costs fewer builds and
snapshots. The embedded launcher attaches the onboard link only."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from mavlink_fake_vehicle import FakeVehicle  # noqa: E402

from sitl.mavlink.endpoint import MavlinkEndpoint  # noqa: E402
from sitl.mavlink.params import ParameterTable  # noqa: E402
from sitl.mavlink.transport import InMemoryTransport, pipe_pair  # noqa: E402
from uwbproto import mavlink as M  # noqa: E402
from uwbproto.framing import FrameParser  # noqa: E402

N_STEPS = 3000


class _CountingVehicle(FakeVehicle):
    def __init__(self, params: ParameterTable) -> None:
        super().__init__(params)
        self.snapshots = 0

    def snapshot(self, now_us: int):  # type: ignore[no-untyped-def]
        self.snapshots += 1
        return super().snapshot(now_us)


def _run(attach_gcs: bool, attach_onboard: bool = True
         ) -> tuple[list[bytes], list[bytes], MavlinkEndpoint, _CountingVehicle]:
    params = ParameterTable.load(system_id=1)
    vehicle = _CountingVehicle(params)
    ep = MavlinkEndpoint(vehicle, params)
    ep.statustext_requires_gcs = False  # broadcasts to every link without a GCS heartbeat first
    onboard_v, onboard_c = pipe_pair()
    gcs_v, gcs_c = pipe_pair()
    pipes = {name: end for name, end, on in (("onboard", onboard_v, attach_onboard), ("gcs", gcs_v, attach_gcs))
             if on}
    tr = InMemoryTransport(ep, pipes)
    # PING often on both links (their builds share one sequence counter): both due at the first step and every
    # 21 ms, the GCS one in between otherwise
    ep.set_message_interval("onboard", M.MSG_ID_PING, 3_000, 0)
    ep.set_message_interval("gcs", M.MSG_ID_PING, 7_000, 0)
    onboard: list[bytes] = []
    gcs: list[bytes] = []
    for k in range(1, N_STEPS + 1):
        t = k * 1000
        if k % 100 == 0:
            ep.send_uwb_range(anchor_id=2, range_m=3.25, time_us=t)
        if k % 700 == 0:
            ep.send_statustext(6, f"text {k}")  # a broadcast: every attached link
        tr.pump(t)
        while (x := onboard_c.recv_nowait()) is not None:
            onboard.append(x)
        while (x := gcs_c.recv_nowait()) is not None:
            gcs.append(x)
    return onboard, gcs, ep, vehicle


def _names(datagrams: list[bytes]) -> list[int]:
    p = FrameParser()
    return [f.msgid for d in datagrams for f in p.feed(d)]


def test_a_link_without_a_pipe_is_detached_and_the_attached_link_gets_the_same_bytes() -> None:
    on_a, gcs_a, ep_a, veh_a = _run(attach_gcs=True)
    on_d, gcs_d, ep_d, veh_d = _run(attach_gcs=False)
    assert ep_a.detached_links == frozenset() and ep_d.detached_links == {"gcs"}
    assert on_d == on_a and len(on_a) > 2000           # the onboard link: identical datagrams, in order
    ids = _names(on_a)
    assert ids.count(M.MSG_ID_PING) == 1 + N_STEPS // 3 and ids.count(M.MSG_ID_STATUSTEXT) == N_STEPS // 700
    assert gcs_d == [] and len(gcs_a) > 300               # nothing is sent to the detached link
    gcs_ids = _names(gcs_a)
    assert gcs_ids.count(M.MSG_ID_PING) == 1 + N_STEPS // 7 and gcs_ids.count(M.MSG_ID_STATUSTEXT) == N_STEPS // 700
    # the saving: no GCS frame built, and no snapshot for a step where only the GCS link had a stream due
    assert ep_a.stats.sent - ep_d.stats.sent == len(gcs_a)
    assert veh_d.snapshots <= veh_a.snapshots
    assert ep_d.ctx.ping_seq == ep_a.ctx.ping_seq == 2 + N_STEPS // 3 + N_STEPS // 7


def test_the_embedded_lockstep_runner_detaches_the_gcs_link() -> None:
    import asyncio

    from sitl.clock import VirtualTimeLoop
    from sitl.runner import SitlInstance, run_lockstep
    from sitl.scenario import load_scenario

    inst = SitlInstance(load_scenario("hover", {"seed": 1, "duration_s": 1.0}))
    vehicle_end, _companion_end = pipe_pair("typed")

    async def main() -> None:
        await run_lockstep(inst, {"onboard": vehicle_end}, until_us=20_000)

    with asyncio.Runner(loop_factory=VirtualTimeLoop) as r:
        r.run(main())
    assert inst.endpoint.detached_links == {"gcs"} and inst.endpoint.typed_links == {"onboard"}
    assert inst.now_us == 20_000 and vehicle_end.sent > 20


def test_a_detached_link_before_an_attached_one_keeps_the_ping_count_in_build_order() -> None:
    """The onboard link (the first) detached: the GCS link's PINGs carry the sequence numbers they had with both
    attached (each detached PING counted where its build came, before the GCS link's in the same step)."""
    _, gcs_a, ep_a, _ = _run(attach_gcs=True)
    on_d, gcs_d, ep_d, veh_d = _run(attach_gcs=True, attach_onboard=False)
    assert ep_d.detached_links == {"onboard"} and on_d == []
    assert gcs_d == gcs_a and _names(gcs_a).count(M.MSG_ID_PING) == 1 + N_STEPS // 7
    assert ep_d.ctx.ping_seq == ep_a.ctx.ping_seq
