"""One emulated PX4 SITL instance: the simulated vehicle, the flight stack and the MAVLink endpoint, and the shells
that run it in lockstep (one event loop, in-memory transport) or on the wall clock (UDP, like PX4 SITL).

:class:`SitlInstance` is sans-I/O: :meth:`SitlInstance.step` advances one physics step (sensors → flight stack →
motors, UWB ranges → the endpoint). The shells move bytes:

- :func:`run_lockstep` — for a :class:`sitl.clock.VirtualTimeLoop`: wakes every block (2 ms of loop time) and
  steps the vehicle up to the loop's time, pumping the in-memory transport after every physics step, so a
  companion in the same loop gets each block of messages at once, stamped per step, and the run is
  bit-reproducible.
- :func:`serve_udp` — for a :class:`sitl.clock.ScaledTimeLoop`: PX4's UDP links (onboard 14580→14540, GCS
  18570→14550, ``instance`` offsets), physics caught up to the scaled clock every millisecond.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from sitl.clock import VirtualTimeLoop
from sitl.fc.stack import FlightStack, FlightStackConfig
from sitl.mavlink.endpoint import MavlinkEndpoint
from sitl.mavlink.params import ParameterTable
from sitl.mavlink.transport import (
    InMemoryTransport,
    PipeEnd,
    SigningStateFile,
    UdpLinkConfig,
    UdpTransport,
    instance_system_id,
    px4_sitl_links,
)
from sitl.mavlink.vehicle_interface import GeoPoint, GroundTruth
from sitl.scenario import FaultEvent, Scenario
from sitl.ulog import VehicleLogger
from sitl.vehicle import SimVehicle, impact_speed_m_s
from uwbproto.framing import signing_timestamp_from_unix

__all__ = ["LINK_TIMEOUT_PARAMS", "LOCKSTEP_BLOCK_US", "WALL_BLOCK_US", "SitlInstance", "run_lockstep", "serve_udp",
           "UdpServer", "impact_speed_m_s"]

LINK_TIMEOUT_PARAMS = ("COM_DL_LOSS_T", "COM_OF_LOSS_T", "COM_RC_LOSS_T", "COM_OBC_LOSS_T")


class SitlInstance:
    """Vehicle + flight stack + MAVLink endpoint for one scenario (PX4 SITL instance ``instance``).

    Signing: ``signing_key`` (32 bytes) overrides the scenario's ``px4.signing_key_hex``; ``signing_state`` is the
    state file that keeps the signing timestamp (and a key set by SETUP_SIGNING, which then wins) across
    restarts, constructed with the configured key (else the signing clock starts at the wall clock);
    ``setup_signing_links`` the links on which SETUP_SIGNING is honoured (default: the GCS link).

    ``log_dir``: write a ULog (``log_NNN.ulg``, :class:`sitl.ulog.VehicleLogger`) per armed period there and serve
    the finished ones over MAVLink's log protocol; None (the default) logs nothing. :meth:`close_log` closes the
    one being written (a shell calls it on shutdown).
    """

    def __init__(self, scenario: Scenario, *, instance: int = 0,
                 param_overrides: dict[str, float] | None = None, speed_factor: float = 1.0,
                 signing_key: bytes | None = None, signing_state: SigningStateFile | None = None,
                 setup_signing_links: tuple[str, ...] = ("gcs",), log_dir: str | Path | None = None,
                 boot_elapsed_us: int = 0) -> None:
        # boot_elapsed_us: vehicle µs that have passed since the process started when the vehicle clock starts
        # (a served vehicle: the Python start-up); PX4's boot milestones count from the process start
        self.scenario = scenario
        self.instance = instance
        overrides = dict(scenario.px4.params)
        overrides.update(param_overrides or {})
        overrides["MAV_SYS_ID"] = instance_system_id(instance)
        # Like PX4's SITL start-up scripts, scale the link-loss timeouts with the speed factor so that clients
        # running on the wall clock (MAVSDK: 1 Hz heartbeats, 20 Hz offboard setpoints) are not declared lost.
        self.speed_factor = speed_factor
        if speed_factor != 1.0:
            base = ParameterTable.load()
            for name in LINK_TIMEOUT_PARAMS:
                if name not in overrides:
                    spec = base.spec(name)
                    value = float(base.get(name)) * speed_factor
                    if spec.max is not None:
                        value = min(value, spec.max)
                    overrides[name] = round(value) if spec.ptype == "INT32" else value
        self.params = ParameterTable.load(overrides=overrides)
        self.vehicle = SimVehicle(scenario)
        px4 = scenario.px4
        cfg = FlightStackConfig(aiding=px4.aiding, profile=px4.profile,
                                home=GeoPoint(px4.home_lat_deg, px4.home_lon_deg, px4.home_alt_m),
                                battery_capacity_wh=px4.battery_capacity_wh,
                                battery_min_remaining=px4.battery_min_remaining, allocation=px4.allocation,
                                boot=px4.boot)
        self.stack = FlightStack(scenario.vehicle, self.params, cfg, faults=self._apply_fault,
                                 start_position_m=scenario.initial_position_m, start_yaw_rad=scenario.initial_yaw_rad)
        if boot_elapsed_us > 0:
            self.stack.boot = self.stack.boot.elapsed(boot_elapsed_us)
        key = signing_key if signing_key is not None else (
            bytes.fromhex(px4.signing_key_hex) if px4.signing_key_hex else None)
        if signing_state is not None:
            key = signing_state.key  # the configured key, or the one a SETUP_SIGNING set before the restart
        self.signing_state = signing_state
        ts0 = (signing_state.initial_timestamp() if signing_state is not None
               else signing_timestamp_from_unix(time.time()))
        self.endpoint = MavlinkEndpoint(self.stack, self.params, signing_key=key, signing_initial_timestamp=ts0,
                                        signing_store=signing_state, setup_signing_links=setup_signing_links,
                                        extra_rates_hz={"onboard": {"HIL_STATE_QUATERNION": 25.0}},
                                        start_us=self.stack.boot.mavlink_start_us)
        self.endpoint.gcs_heartbeat_timeout_us = round(self.endpoint.gcs_heartbeat_timeout_us * speed_factor)
        self.logger = (VehicleLogger(log_dir, self.params, system_id=self.params.get_int("MAV_SYS_ID"))
                       if log_dir is not None else None)
        if self.logger is not None:
            self.endpoint.log_service.store = self.logger
        self._anchor_ids = [a.id for a in scenario.anchors]
        self._sigma_uwb = scenario.uwb.sigma_m
        self.events: list[str] = []

    @property
    def now_us(self) -> int:
        return self.vehicle.t_us

    def _apply_fault(self, kind: str, on: bool, kw: dict) -> None:
        ev = FaultEvent(t_us=self.vehicle.t_us, kind=kind, rotor=kw.get("rotor"), size=kw.get("size", ""),
                        rate=kw.get("rate", 0.0))
        self.events.append(self.vehicle.apply_fault(ev, on).detail)

    def step(self) -> None:
        """One physics step: sensors → flight stack → motor commands; ranges → the endpoint."""
        # the StepOutput's fields in one unpacking (t_us, imu, esc, truth, ranges, events, gps, mag, baro)
        t, imu, esc, tr, ranges, events, gps, mag, baro = self.vehicle.step()
        st = self.stack
        if imu is not None:
            st.on_imu(t, imu.gyro_rad_s, imu.accel_m_s2)
        if esc is not None:
            st.on_esc(esc.omega_rad_s, esc.current_A)
        if gps is not None:
            st.on_gps(t, gps.position_m, gps.velocity_m_s, gps.eph_m)
        if mag is not None:
            st.on_mag(t, mag)
        if baro is not None:
            st.on_baro(t, baro)
        if tr is not None:
            st.on_ground_truth(GroundTruth(tr.quat_wxyz, tr.omega_rad_s, tr.position_m, tr.velocity_m_s,
                                           tr.acceleration_m_s2))
        if events:
            for e in events:
                st.on_vehicle_event(e.kind, e.detail)
        if ranges:
            for m in ranges:
                self.endpoint.send_uwb_range(self._anchor_ids[m.anchor], m.range_m, m.t_us,
                                             range_std_m=self._sigma_uwb)
        if t % 20_000 == 0:
            status = self.endpoint.gcs_link_status(t)
            st.set_link_status(status.gcs_connected, status.last_gcs_heartbeat_us)
        self.vehicle.set_rotor_commands(st.tick(t))
        if self.logger is not None:
            self.logger.on_step(t, st)

    def close_log(self) -> Path | None:
        """Close the ULog being written, if any (shutdown while armed); returns its path."""
        return self.logger.close() if self.logger is not None else None

    def advance_to(self, t_us: int) -> int:
        """Step until the vehicle's time reaches ``t_us``; returns the number of steps."""
        n = 0
        dt = self.vehicle.dt_us
        while self.vehicle.t_us + dt <= t_us:
            self.step()
            n += 1
        return n


#: simulated time the lockstep runner steps per wake (2 physics steps at 1 kHz). Not longer than the period of the
#: fastest controller on the other end of the link: the companion's failsafe flies the vehicle at 500 Hz in an
#: emergency, and with 4 ms blocks its motor commands arrived up to a block late, so the [P4] emergency hover
#: sank 0.45 m in 2 s (1.54 m instead of 1.86 m at the crash-landing start, seed 1); 2 ms and 1 ms give 1.86 m.
LOCKSTEP_BLOCK_US = 2_000
#: the block on the wall clock (a `sitl.clock.ScaledTimeLoop`): one physics step per wake, so a sample reaches the
#: companion one step's compute after its stamp rather than after a whole block's (the 2 ms block put the newest
#: sample of each block a block's compute and a timer's lateness behind; nothing here is bit-reproducible anyway)
WALL_BLOCK_US = 1_000
MAX_STEPS_PER_WAKE = 16    #: a catch-up (the loop woke late) yields after this many steps (< the estimator's block)


async def run_lockstep(instance: SitlInstance, pipes: dict[str, PipeEnd], until_us: int | None = None,
                       on_step: Callable[[SitlInstance], None] | None = None, *,
                       block_us: int | None = None) -> None:
    """Run ``instance`` on the running loop (virtual time, or the wall clock × a speed factor) in blocks.

    The runner wakes once per ``block_us`` of loop time and steps the vehicle up to the block boundary, one
    physics step at a time, pumping the in-memory transport after every step (every stream keeps its rate and
    its per-step stamps; incoming commands are delivered at the first step of the next block, so they act up
    to one block later than with per-step wakes). It wakes 1 µs before each boundary ``k · block_us``, so that
    the block is in the companion's queues before the companion's tasks due at that boundary run (at one
    instant the timer scheduled first would fire first). If the loop wakes late (a companion task blocked the
    loop), the vehicle catches up — it does not wait for the companion, as on a real vehicle — in bursts of
    at most `MAX_STEPS_PER_WAKE` steps with a yield in between, so the companion consumes the backlog as
    blocks. ``block_us`` is rounded down to whole physics steps (at least one); None (the default) is
    `LOCKSTEP_BLOCK_US` on a `sitl.clock.VirtualTimeLoop` and `WALL_BLOCK_US` on any other loop. Stops at
    ``until_us`` (or runs until cancelled)."""
    loop = asyncio.get_running_loop()
    transport = InMemoryTransport(instance.endpoint, pipes)
    dt = instance.vehicle.dt_us
    if block_us is None:
        block_us = LOCKSTEP_BLOCK_US if isinstance(loop, VirtualTimeLoop) else WALL_BLOCK_US
    block = max(dt, (int(block_us) // dt) * dt)
    has_now = hasattr(loop, "now_us")
    fut: asyncio.Future[None]
    while until_us is None or instance.now_us < until_us:
        now = (loop.now_us if has_now else round(loop.time() * 1e6)) + 1  # type: ignore[attr-defined]
        target = now if until_us is None else min(now, until_us)
        n = 0
        while instance.now_us + dt <= target and n < MAX_STEPS_PER_WAKE:
            instance.step()
            transport.pump(instance.now_us)
            if on_step is not None:
                on_step(instance)
            n += 1
        if instance.now_us + dt <= target:
            await asyncio.sleep(0)  # catching up: let the companion take the backlog
            continue
        fut = loop.create_future()
        loop.call_at((((now // block) + 1) * block - 1) / 1e6, _done, fut)
        await fut


def _done(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


@dataclass
class UdpServer:
    instance: SitlInstance
    transport: UdpTransport
    task: asyncio.Task[None]

    def client_urls(self) -> list[str]:
        ob = self.transport.configs["onboard"]
        gcs = self.transport.configs["gcs"]
        return [f"MAVSDK / offboard API: udpin://0.0.0.0:{ob.remote_port}  (vehicle sends from "
                f"{ob.bind_host}:{self.transport.local_ports.get('onboard', ob.bind_port)})",
                f"QGroundControl / GCS:  udpin://0.0.0.0:{gcs.remote_port}  (vehicle sends from "
                f"{gcs.bind_host}:{self.transport.local_ports.get('gcs', gcs.bind_port)})"]

    async def close(self) -> None:
        """Stop the physics task and wait for it, then close the sockets. Our own cancellation (the caller's)
        propagates; the physics task's crash, if it crashed, is raised after the sockets are closed."""
        self.task.cancel()
        try:
            await asyncio.wait({self.task})  # the task's own CancelledError stays in the task
        finally:
            await self.transport.close()
        if not self.task.cancelled() and self.task.exception() is not None:
            raise self.task.exception()  # type: ignore[misc]


async def serve_udp(instance: SitlInstance, links: list[UdpLinkConfig] | None = None) -> UdpServer:
    """Start ``instance`` on PX4's UDP links on the running loop (wall clock × speed factor).

    Physics is caught up to ``loop.time()`` when each physics step is due (every millisecond of simulated time).
    Returns a handle; ``close()`` stops it.
    """
    loop = asyncio.get_running_loop()
    t0 = loop.time()

    def clock_us() -> int:
        return instance.now_us

    # the physics loop ticks the endpoint after every step: at 1x the loop wakes about every 1-2 ms, and ticking
    # per step (not per wake) keeps every stream at its rate, HIGHRES_IMU at 1 kHz included
    transport = UdpTransport(instance.endpoint, links or px4_sitl_links(instance.instance), clock_us,
                             self_tick=False)
    await transport.start()

    origin = [t0]  # wall-clock instant of simulated time 0 (moves if the CPU falls behind)

    async def physics_loop() -> None:
        dt = instance.vehicle.dt_us
        while True:
            target = int((loop.time() - origin[0]) * 1e6)
            behind = target - instance.now_us
            if behind > 50_000:  # the CPU cannot keep up: let simulated time slow down rather than burst
                origin[0] += (behind - 50_000) / 1e6
                target = int((loop.time() - origin[0]) * 1e6)
            while instance.now_us + dt <= target:
                instance.step()
                transport.tick(instance.now_us)
            # wake when the next step is due (not a fixed dt after this one's compute, which let the steps drift
            # up to a step behind the clock and sent each sample that much later)
            fut = loop.create_future()
            handle = loop.call_at(origin[0] + (instance.now_us + dt) / 1e6, _done, fut)
            try:
                await fut
            finally:
                handle.cancel()

    task = loop.create_task(physics_loop())
    return UdpServer(instance, transport, task)

