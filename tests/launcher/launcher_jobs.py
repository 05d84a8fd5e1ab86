"""Closed-loop flights of the launcher tests: SITL + companion in lockstep, run in worker processes.

Every job flies the embedded stack (`launcher.embedded`) once per session, saves the companion's flight log
and returns plain data (picklable) about the run; the tests load the log with the companion's reader. Two
workers (spawn) keep both cores of the machine busy.
"""

from __future__ import annotations

import math
import os
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from companion.runtime.components.failsafe import NullFailsafe  # noqa: E402


@dataclass(frozen=True)
class Job:
    name: str
    scenario: str
    seed: int | None = None
    hover_s: float | None = None
    laps: int | None = None
    land: bool = True
    link_cuts_s: tuple[tuple[float, float], ...] = ()
    faults: tuple[dict[str, Any], ...] = ()
    bad_input: bool = False
    duration_s: float = 200.0
    telemetry: bool = False
    flight: dict[str, Any] = field(default_factory=dict)
    estimator: str = "python"


HOVER_S = 60.0
LINK_CUT = (14.0, 5.0)        # lose every datagram from 14 s to 19 s (hovering since ~9.6 s)
UWB_OFF = (14.0, 2.0)         # the tag stops ranging from 14 s to 16 s
BAD_INPUT_T0_S = 12.0         # bad input from the vehicle side from 12 s on, one kind per second

JOBS = (
    Job("hover60", "hover", hover_s=HOVER_S),
    Job("rect3", "fast_rectangle", laps=3),
    Job("det_a", "hover", seed=2, hover_s=2.0, land=False),
    Job("det_b", "hover", seed=2, hover_s=2.0, land=False),
    Job("det_c", "hover", seed=3, hover_s=2.0, land=False),
    Job("det_ta", "hover", seed=2, hover_s=2.0, land=False, telemetry=True),   # Zenoh publishing as well
    Job("det_tb", "hover", seed=2, hover_s=2.0, land=False, telemetry=True),
    Job("link_cut", "hover", hover_s=20.0, link_cuts_s=(LINK_CUT,)),
    Job("uwb_off", "hover", hover_s=8.0,
        faults=({"t_s": UWB_OFF[0], "kind": "uwb_off", "duration_s": UWB_OFF[1]},)),
    Job("bad_input", "hover", hover_s=10.0, bad_input=True),
    Job("hover_c", "hover", hover_s=30.0, estimator="c"),  # the firmware_port C99 EKF in the loop
)


class BadInputPipe:
    """Wraps the companion's pipe end and slips bad MAVLink input in front of the real traffic from
    ``BAD_INPUT_T0_S`` on (loop time): NaN IMU fields, another system id, out-of-order IMU stamps, a flood of
    duplicates and ATTITUDE copies, random garbage. ``injected`` counts what was sent by kind."""

    N_NAN, N_SYSID, N_OLD, N_DUP, N_ATT, N_GARBAGE = 50, 50, 50, 500, 3000, 200

    def __init__(self, end: Any) -> None:
        from uwbproto.framing import SPEC_BY_NAME, FrameEncoder

        self.end = end
        self.vehicle = FrameEncoder(1, 1)     # pretends to be the autopilot
        self.stranger = FrameEncoder(42, 1)   # another vehicle on the same link
        self.imu = SPEC_BY_NAME["HIGHRES_IMU"]
        self.att = SPEC_BY_NAME["ATTITUDE"]
        self.hb = SPEC_BY_NAME["HEARTBEAT"]
        self.rng = np.random.default_rng(7)
        self.pending: deque[bytes] = deque()
        self.stage = 0
        self.last_imu: bytes | None = None
        self.last_t_us = 0
        self.injected: dict[str, int] = {}

    def send(self, data: bytes) -> None:
        self.end.send(data)

    def __len__(self) -> int:
        return len(self.pending) + len(self.end)

    def _imu(self, enc: Any, t_us: int, acc: tuple[float, float, float]) -> bytes:
        p = self.imu.struct.pack(t_us, *acc, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1013.0, 0.0, 0.0, 20.0, 0x3F, 0)
        return enc.encode(self.imu, p)

    def _note(self, data: bytes) -> None:
        # remember the latest real HIGHRES_IMU datagram (MAVLink 2, msgid 105) and its time stamp
        if len(data) > 12 and data[0] == 0xFD and int.from_bytes(data[7:10], "little") == self.imu.msgid:
            self.last_imu = data
            self.last_t_us = int.from_bytes(data[10:18], "little")

    def _stage(self) -> None:
        from companion.runtime.scheduler import loop_now_us

        now_s = loop_now_us() * 1e-6
        while self.stage < 6 and now_s >= BAD_INPUT_T0_S + self.stage and self.last_imu is not None:
            k, t = self.stage, self.last_t_us
            nan = math.nan
            if k == 0:
                batch = [self._imu(self.vehicle, t + 10 + i, (nan, 0.0, 9.81)) for i in range(self.N_NAN)]
                kind = "nan"
            elif k == 1:
                batch = []
                for i in range(self.N_SYSID // 2):
                    batch.append(self.stranger.encode(self.hb, self.hb.struct.pack(0, 2, 12, 0, 4, 3)))
                    batch.append(self._imu(self.stranger, t + i, (0.0, 0.0, 9.81)))
                kind = "wrong_sysid"
            elif k == 2:
                batch = [self._imu(self.vehicle, t - 200_000 - i, (0.0, 0.0, 9.81))
                         for i in range(self.N_OLD)]
                kind = "out_of_order"
            elif k == 3:
                batch = [self.last_imu] * self.N_DUP
                kind = "duplicate"
            elif k == 4:
                a = self.vehicle.encode(self.att,
                                        self.att.struct.pack(t // 1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
                batch = [a] * self.N_ATT
                kind = "flood"
            else:
                batch = [bytes(self.rng.integers(0, 256, int(self.rng.integers(1, 300)), dtype=np.uint8))
                         for _ in range(self.N_GARBAGE)]
                kind = "garbage"
            self.pending.extend(batch)
            self.injected[kind] = len(batch)
            self.stage += 1

    def recv_nowait(self) -> bytes | None:
        if self.pending:
            return self.pending.popleft()
        data = self.end.recv_nowait()
        if data is not None:
            self._note(data)
            self._stage()
        return data

    async def recv(self) -> bytes:
        if self.pending:
            return self.pending.popleft()
        data = await self.end.recv()
        self._note(data)
        self._stage()
        return data


class RecordingFailsafe(NullFailsafe):
    """A failsafe that never acts and records what the ``failsafe`` task hands it (transitions only)."""

    def __init__(self) -> None:
        self.steps = 0
        self.transitions: list[tuple[int, bool, str, bool]] = []  # (t_us, positioning_ok, link, healthy)
        self.max_imu_age_s = 0.0

    def step(self, inputs: Any) -> None:
        self.steps += 1
        key = (inputs.positioning_ok, inputs.link_state.value, inputs.healthy)
        if not self.transitions or self.transitions[-1][1:] != key:
            self.transitions.append((inputs.t_us, *key))
        if inputs.armed and inputs.imu_age_s != float("inf"):
            self.max_imu_age_s = max(self.max_imu_age_s, inputs.imu_age_s)


def run_job(job: Job, out_dir: str) -> tuple[str, dict[str, Any]]:
    """Fly ``job``; returns (log path, info)."""
    from dataclasses import replace

    from companion.runtime.config import CompanionConfig, RuntimeConfig
    from companion.runtime.flightlog import FlightRecorder
    from launcher.embedded import embedded_scenario, fly_embedded, runtime_config_for

    overrides: dict[str, Any] = {}
    if job.faults:
        overrides["faults"] = [dict(f) for f in job.faults]
    scenario = embedded_scenario(job.scenario, seed=job.seed, duration_s=job.duration_s, overrides=overrides)
    if job.telemetry:  # a free loopback port and a prefix of our own
        import socket

        from companion.telemetry import TelemetryConfig

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        tel = TelemetryConfig(prefix=f"det{os.getpid()}/uwb", listen=(f"tcp/127.0.0.1:{port}",))
        base = RuntimeConfig(companion=CompanionConfig(telemetry=True, estimator=job.estimator), telemetry=tel)
    else:
        base = RuntimeConfig(companion=CompanionConfig(telemetry=False, estimator=job.estimator))
    cfg = runtime_config_for(scenario, base, hover_s=job.hover_s, laps=job.laps)
    cfg = replace(cfg, flight=replace(cfg.flight, land=job.land, **job.flight))
    recorder = FlightRecorder()
    holder: dict[str, BadInputPipe] = {}

    def wrap(end: Any) -> Any:
        holder["pipe"] = BadInputPipe(end)
        return holder["pipe"]

    hook = RecordingFailsafe()
    res = fly_embedded(scenario, cfg, recorder=recorder, link_cuts_s=job.link_cuts_s,
                       pipe_wrapper=wrap if job.bad_input else None, companion_kwargs={"failsafe": hook})
    path = recorder.save(Path(out_dir) / f"{job.name}.npz")
    rep = res.report
    info = {
        "phase": rep.outcome.phase.value if rep.outcome else None,
        "reason": rep.outcome.reason if rep.outcome else "",
        "counts": rep.counts, "events": rep.events,
        "scheduler": [vars(s) if hasattr(s, "__dict__") else {f: getattr(s, f) for f in s.__slots__}
                      for s in rep.scheduler],
        "wall_s": res.wall_s, "sim_s": res.sim_s, "rtf": res.real_time_factor, "sitl_wall_s": res.sitl_wall_s,
        "link_rates": rep.link_rates, "injected": holder["pipe"].injected if "pipe" in holder else {},
        "final_flags": list(rep.final_health.flags) if rep.final_health else [],
        "failsafe": {"steps": hook.steps, "transitions": hook.transitions,
                     "max_imu_age_s": hook.max_imu_age_s},
    }
    return str(path), info
