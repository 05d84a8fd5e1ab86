"""ESC current telemetry: the model's current with the ESC's noise and resolution, in ESC_STATUS as PX4 sends it
(each ESC's current, A, and voltage, V), and the idle current of a motor that lost its propeller."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.sensors import EscParams, EscTelemetry
from sitl.testing import LockstepGcs
from sitl.vehicle import SimVehicle
from uwbproto.dialect import uwb as d

SIGMA_A = 0.2  # the default current noise, A (1 σ)
RES_A = 0.01   # the default current resolution, A


def test_current_noise_has_its_sigma_resolution_and_floor_and_leaves_the_speed_draws_alone():
    esc = EscTelemetry(EscParams(), 4, np.random.default_rng(3), np.random.default_rng(4))
    model = [2.66, 0.3, 0.0, 1.5]
    rows = np.array([esc.measure_currents(model) for _ in range(20000)])
    err = rows[:, [0, 3]] - np.array(model)[[0, 3]]
    assert np.std(err) == pytest.approx(SIGMA_A, rel=0.03)
    assert abs(float(np.mean(err))) < 0.01
    assert np.allclose(rows / RES_A, np.round(rows / RES_A), atol=1e-6)  # whole 10 mA steps
    assert rows.min() >= 0.0 and rows[:, 2].max() > 0.0  # a stopped motor reads 0 A plus clipped noise
    # the current's stream is its own: the speed draws of a noisy speed model do not change
    p0 = EscParams(speed_noise_rad_s=3.0, current_noise_A=0.0)
    p1 = EscParams(speed_noise_rad_s=3.0, current_noise_A=0.3)
    a = EscTelemetry(p0, 4, np.random.default_rng(9), np.random.default_rng(10))
    b = EscTelemetry(p1, 4, np.random.default_rng(9), np.random.default_rng(10))
    for k in range(50):
        sa, sb = a.sample(k, [400.0] * 4, [2.0] * 4, [400.0] * 4), b.sample(k, [400.0] * 4, [2.0] * 4, [400.0] * 4)
        assert sa.omega_rad_s == sb.omega_rad_s
        assert sa.current_A == (2.0,) * 4 and sb.current_A != sa.current_A
    with pytest.raises(ValueError, match="current_noise_A"):
        EscParams(current_noise_A=-0.1)
    with pytest.raises(ValueError, match="current_resolution_A"):
        EscParams(current_resolution_A=math.nan)


def test_the_current_stream_leaves_every_other_sensor_of_a_flight_unchanged():
    from sitl.scenario import load_scenario

    quiet = SimVehicle(load_scenario("hover", {"esc": {"current_noise_a": 0.0, "speed_noise_rpm": 20.0}}))
    noisy = SimVehicle(load_scenario("hover", {"esc": {"current_noise_a": 0.2, "speed_noise_rpm": 20.0}}))
    diff = 0
    for _ in range(300):
        oa, ob = quiet.step(), noisy.step()
        assert oa.imu == ob.imu and oa.ranges == ob.ranges and oa.truth == ob.truth
        if oa.esc is not None:
            assert oa.esc.omega_rad_s == ob.esc.omega_rad_s
            diff += oa.esc.current_A != ob.esc.current_A
    assert diff > 0


def _esc_status(gcs: LockstepGcs, since_us: int) -> list:
    """ESC_STATUS frames received on the onboard link since ``since_us``, decoded with the project's dialect (the
    client's pymavlink may predate the message and hand it over undecoded)."""
    parser = d.MAVLink(None)
    out = []
    for r in gcs.log:
        if r.link == "onboard" and r.t_us >= since_us and r.msg.get_type() in ("ESC_STATUS", "UNKNOWN_291"):
            out.extend(parser.parse_buffer(bytes(r.msg.get_msgbuf())) or [])
    return out


def test_esc_status_carries_the_model_current_within_its_noise_and_the_idle_current_after_a_propeller_loss():
    gcs = LockstepGcs.for_scenario("sitl_default")
    inst = gcs.instance
    veh = inst.vehicle
    model: dict[int, list[float]] = {}
    gcs.step_hooks.append(lambda i: model.__setitem__(i.now_us, i.vehicle.quad.motor_currents_A()))
    gcs.fly_to_hold()
    idle = veh.scenario.vehicle.esc_idle_current_A
    t_hover = gcs.now_us
    gcs.run(2.0)
    hover = _esc_status(gcs, t_hover)
    assert len(hover) >= 15  # 10 Hz on the onboard link
    err = np.array([np.array(m.current) - np.array(model[m.time_usec]) for m in hover])
    cur = np.array([m.current for m in hover])
    assert cur.mean() > 2.0  # loaded motors: well above the idle current
    assert np.abs(err).max() < 4 * SIGMA_A + RES_A
    assert abs(float(err.mean())) < 3 * SIGMA_A / math.sqrt(err.size) + RES_A
    assert 0.5 * SIGMA_A < float(err.std()) < 1.5 * SIGMA_A
    volts = inst.stack.snapshot(gcs.now_us).battery.voltage_v
    assert volts > 10.0  # a 3S battery
    for m in hover:
        assert m.voltage == pytest.approx([volts] * 4, abs=0.05)  # every ESC reports the battery's voltage, V
    # propeller 2 comes off: its motor keeps its speed command unloaded, its current falls to the idle current
    from sitl.scenario import FaultEvent

    veh.apply_fault(FaultEvent(gcs.now_us, "propeller_loss", rotor=2), True)
    t_loss = gcs.now_us
    gcs.run(0.3)
    after = _esc_status(gcs, t_loss + 20_000)
    assert after
    for m in after:
        assert model[m.time_usec][1] == pytest.approx(idle)
        assert abs(m.current[1] - idle) < 4 * SIGMA_A + RES_A
        # the others follow PX4's (saturated) reaction: still the model's currents within the noise
        assert np.abs(np.array(m.current) - np.array(model[m.time_usec])).max() < 4 * SIGMA_A + RES_A
    assert min(m.current[1] for m in after) < idle + 0.5 < max(max(m.current) for m in after)
