"""SERVO_OUTPUT_RAW without a snapshot: with the vehicle's ``actuator_state`` the endpoint builds it (and
HIGHRES_IMU) without taking the whole vehicle snapshot on a step where nothing else is due. The failsafe asks for
SERVO_OUTPUT_RAW at 500 Hz, which took a snapshot every other physics step. The same seed flies the same closed
loop (failsafe on) with the light actuator path and without it (the snapshot path for SERVO_OUTPUT_RAW, as before):
a byte-identical companion flight log, the same link counters, and less than half the snapshots."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from companion.failsafe_runtime import FailsafeConfig
from companion.runtime.config import CompanionConfig, RuntimeConfig
from companion.runtime.flightlog import FlightRecorder, load_log
from launcher.embedded import embedded_scenario, failsafe_config_for, fly_embedded, runtime_config_for
from launcher.estimators import failsafe_task
from sitl.mavlink.streams import (
    ACTUATOR_STREAMS,
    IMU_STREAMS,
    BuildContext,
    actuator_stream_payloads,
    build_payloads,
)
from sitl.runner import SitlInstance

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

SIM_S = 9.0  # calibration at rest, arming (STATUSTEXTs), take-off on OFFBOARD setpoints


class _Counting:
    """Counts the flight stack's snapshots (wraps the instance's ``snapshot``)."""

    def __init__(self, inst: SitlInstance) -> None:
        self.n = 0
        orig = inst.stack.snapshot

        def snapshot(now_us: int):  # type: ignore[no-untyped-def]
            self.n += 1
            return orig(now_us)

        inst.stack.snapshot = snapshot  # type: ignore[method-assign]


def _fly(light: bool, tmp_path: Path) -> tuple[Path, object, int]:
    sc = embedded_scenario("hover", seed=3, duration_s=60.0)
    cfg = runtime_config_for(sc, RuntimeConfig(companion=CompanionConfig(telemetry=False)), hover_s=5.0)
    fs = failsafe_config_for(sc, FailsafeConfig())
    cfg = replace(cfg, companion=replace(cfg.companion, failsafe_hz=fs.rate_hz))
    inst = SitlInstance(sc)
    if not light:  # the endpoint without the vehicle's actuator_state: SERVO_OUTPUT_RAW from a snapshot
        ep = inst.endpoint
        ep._actuators_of = None
        ep._light = IMU_STREAMS
    counter = _Counting(inst)
    rec = FlightRecorder()
    res = fly_embedded(sc, cfg, recorder=rec, sitl=inst, max_sim_s=SIM_S,
                       companion_kwargs={"failsafe": failsafe_task(fs)})
    return rec.save(tmp_path / f"light{int(light)}.npz"), res, counter.n


def test_the_light_actuator_stream_path_flies_the_same_closed_loop_with_fewer_snapshots(tmp_path: Path) -> None:
    path_s, res_s, n_s = _fly(False, tmp_path)
    path_l, res_l, n_l = _fly(True, tmp_path)
    assert path_l.read_bytes() == path_s.read_bytes()  # bit-identical: every sample, estimate and event
    log = load_log(path_l)
    assert log.est_t_us.size > 800 and np.ptp(log.truth_pos_m[:, 2]) > 0.3  # it took off
    link_s, link_l = (r.companion.link.core.stats for r in (res_s, res_l))  # type: ignore[attr-defined]
    assert link_l.by_msgid == link_s.by_msgid and link_l.parser.frames == link_s.parser.frames
    n_servo = link_l.by_msgid.get(36, 0)  # SERVO_OUTPUT_RAW
    assert n_servo > 0.8 * 500 * (SIM_S - 3.0)  # the failsafe's 500 Hz stream was flowing
    assert res_l.sitl.endpoint.ctx.ping_seq == res_s.sitl.endpoint.ctx.ping_seq  # type: ignore[attr-defined]
    assert n_l < 0.5 * n_s, (n_l, n_s)  # measured: about 0.44 x


def test_the_actuator_payload_is_the_one_the_snapshot_builds() -> None:
    inst = SitlInstance(embedded_scenario("hover", seed=1, duration_s=5.0))
    ctx = BuildContext(system_id=1)
    st = inst.stack
    n = 0
    for k in range(400):
        inst.step()
        t = inst.now_us
        if k == 200:
            st.cmdr.armed = True  # the armed branch of the PWM mapping too
        for name in ACTUATOR_STREAMS:
            assert actuator_stream_payloads(name, t, st.actuator_state(t)) == \
                build_payloads(name, st.snapshot(t), ctx)
            n += 1
    assert n == 400
    with pytest.raises(ValueError, match="HIGHRES_IMU is not built from the actuator state"):
        actuator_stream_payloads("HIGHRES_IMU", 0, (False, ()))
