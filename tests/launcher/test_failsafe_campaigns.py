"""The two fault campaigns of the failsafe study: a UWB cut at speed and a propeller loss over height, speed and
IMU noise (examples/campaigns/failsafe_uwb_cut.toml, failsafe_propeller_loss.toml; docs/campaigns.md).

Default run (a few seconds, no flight): both files load and expand to 100 runs each with the stated ranges
(heights 1-3 m, planned speeds 0-3 m/s, IMU noise from the vibration-damped [P3] IMU to twice the P6 noise, loss
instants inside the flight), the generator reproduces the committed propeller-loss file, a variation's
``scenario`` table reaches the scenario (a bad key is a one-line error naming it, exit 2), and the per-run truth
figures (height and speed at the fault, contact speed) are read right. Behind ``slow``: each campaign flown in
full on a 2-worker LocalCluster, 0 crashes asserted (measured with the CLI on the same cluster: UWB cut 0 of 100
at 985f25a, contact speed max 2.70 m/s, 1331 s wall; with the cuts at 15.5 / 19.6 s 0 of 100 at efe832e, max
2.47 m/s, 674 s wall; propeller loss 0 of 100 at acf9e44, 5 of 100 at bda0ee9 after the arming delay moved the
loss instants, 0 of 100 again with the spin-up's rate cost (ac0c2f2: no ground contact after a loss, height lost
max 0.92 m), the right rotor 100 of 100 in all three, 1684 / 1175 / 594 s wall; docs/campaigns.md).
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from launcher.campaign import (
    CampaignError,
    _failsafe_config,
    _scenario,
    contact_speed_m_s,
    fault_truth,
    load_campaign,
    run_campaign,
)
from launcher.cli import main
from sitl.airframes import load_airframe

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "campaigns"
UWB_CUT = EXAMPLES / "failsafe_uwb_cut.toml"
PROP_LOSS = EXAMPLES / "failsafe_propeller_loss.toml"
GYRO_P3, ACCEL_P3 = np.full(3, 0.01), np.full(3, 0.1)            # rad/s, m/s² (1 sigma per 1 kHz sample)
GYRO_2P6, ACCEL_2P6 = 2 * np.array([0.1, 0.1, 0.5]), 2 * np.array([3.0, 3.0, 9.0])
P3_AIRFRAME = repr(load_airframe("p3"))
CRASH_LANDING_M_S2 = 1.0   # the [P4] crash landing's descent acceleration
EMERGENCY_HOVER_S = 2.0


def _generator():
    spec = importlib.util.spec_from_file_location("gen_failsafe_propeller_loss",
                                                  EXAMPLES / "gen_failsafe_propeller_loss.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _pattern_peak_speed_m_s(scenario) -> float:
    """The largest horizontal setpoint speed of the scenario's planned pattern legs (sampled every 5 ms)."""
    from companion.runtime.mission import pattern_legs
    from companion.telemetry.records import TrajectoryKind
    from launcher.embedded import runtime_config_for

    cfg = runtime_config_for(scenario, laps=1)
    peak = 0.0
    for leg in pattern_legs(cfg.flight, cfg.flight.center_m):
        if leg.kind is TrajectoryKind.PATTERN:
            _, v, _ = leg.trajectory.sample(np.arange(0.0, leg.duration_s, 0.005))
            peak = max(peak, float(np.max(np.hypot(v[:, 0], v[:, 1]))))
    return peak


def test_uwb_cut_campaign_is_100_cuts_in_the_air_at_hover_and_at_speed() -> None:
    c = load_campaign(UWB_CUT)
    assert len(c.runs) == 100
    assert {r.scenario for r in c.runs} == {"failsafe_uwb_cut", "fast_rectangle"}
    assert len({(r.scenario, r.seed) for r in c.runs}) == 50 and len({r.seed for r in c.runs}) == 25
    for r in c.runs:
        s = _scenario(r)
        (cut,) = s.faults
        assert cut.kind == "uwb_off" and cut.duration_us is None
        h = s.mission.center_m[2]
        assert h == pytest.approx(1.5)
        # after the take-off climb (done by ~7 s) and with the emergency hover and the crash landing inside the run
        assert 10.0 < cut.t_us * 1e-6
        assert cut.t_us * 1e-6 + EMERGENCY_HOVER_S + math.sqrt(2 * h / CRASH_LANDING_M_S2) < r.max_sim_s
    fast = _scenario(next(r for r in c.runs if r.scenario == "fast_rectangle"))
    assert _pattern_peak_speed_m_s(fast) == pytest.approx(3.41, abs=0.01)  # [P6] §6.2: 4 m in 2.2 s


def test_propeller_loss_campaign_covers_height_speed_noise_and_loss_time() -> None:
    gen = _generator()
    assert PROP_LOSS.read_text() == gen.render()  # the committed file is the generator's
    c = load_campaign(PROP_LOSS)
    assert len(c.runs) == 100 and len({r.variation for r in c.runs}) == 50 and {r.seed for r in c.runs} == {1, 2}
    heights, times, rotors, gyro_x = [], [], [], []
    for r in c.runs:
        s = _scenario(r)
        assert s.vehicle.name == "p3" and repr(s.vehicle) == P3_AIRFRAME  # the relaxed-hover table's airframe
        h = s.mission.center_m[2]
        assert 1.0 <= h <= 3.0
        g = np.sqrt(s.imu.gyro_noise_var_rad2_s2)
        a = np.sqrt(s.imu.accel_noise_var_m2_s4)
        assert np.all(g >= GYRO_P3 * (1 - 1e-5)) and np.all(g <= GYRO_2P6 * (1 + 1e-5))
        assert np.all(a >= ACCEL_P3 * (1 - 1e-5)) and np.all(a <= ACCEL_2P6 * (1 + 1e-5))
        fs = _failsafe_config(r, s)  # configured for the IMU fitted: its sigma, floored at the P6 figures
        assert fs.imu_gyro_noise_rad_s == pytest.approx(np.maximum(g, GYRO_2P6 / 2), rel=1e-5)
        assert fs.imu_accel_noise_m_s2 == pytest.approx(np.maximum(a, ACCEL_2P6 / 2), rel=1e-5)
        (loss,) = s.faults
        assert loss.kind == "propeller_loss"
        t = loss.t_us * 1e-6
        assert gen.T_LOSS_MIN_S <= t <= gen.T_LOSS_MAX_S and t + gen.OBSERVE_S <= r.max_sim_s + 1e-9
        heights.append(h), times.append(t), rotors.append(loss.rotor), gyro_x.append(g[0])
    peak = _pattern_peak_speed_m_s(_scenario(c.runs[0]))
    assert 2.9 <= peak <= 3.0 + 1e-6  # speeds at the loss: 0 (corner, settle) .. 3 m/s
    # the window: the settle at the first corner (at rest) and one whole lap (4 edges, 2 x (2.5 + 1.9) s)
    assert gen.T_LOSS_MAX_S - gen.T_LOSS_MIN_S >= 2 * (2.5 + 1.9)
    # the draws spread over the ranges (Latin hypercube: one draw per 1/50 stratum of each)
    assert min(heights) < 1.05 and max(heights) > 2.95
    assert min(times) < gen.T_LOSS_MIN_S + 0.25 and max(times) > gen.T_LOSS_MAX_S - 0.25
    assert min(gyro_x) < 0.01 * 20 ** 0.02 and max(gyro_x) > 0.2 / 20 ** 0.02  # the lowest and highest 1/50
    assert sorted(set(rotors)) == [1, 2, 3, 4] and all(rotors.count(k) == 26 or rotors.count(k) == 24
                                                       for k in (1, 2, 3, 4))


def test_the_generator_writes_an_independent_set_on_request(tmp_path: Path) -> None:
    """`--draw-seed 7 --seeds 3,4`: other draws over the same ranges, flown with other scenario seeds (the
    robustness check of docs/campaigns.md); a bad --seeds is a usage error (exit 2), not a traceback."""
    gen = _generator()
    out = tmp_path / "alt.toml"
    assert gen.main(["--draw-seed", "7", "--seeds", "3,4", "--name", "pl_alt7", "-o", str(out)]) == 0
    alt, ref = load_campaign(out), load_campaign(PROP_LOSS)
    assert alt.name == "pl_alt7" and len(alt.runs) == 100 and {r.seed for r in alt.runs} == {3, 4}
    assert not {r.variation for r in alt.runs} & {r.variation for r in ref.runs}  # other draws
    heights = [_scenario(r).mission.center_m[2] for r in alt.runs]
    assert min(heights) < 1.05 and max(heights) > 2.95 and all(1.0 <= h <= 3.0 for h in heights)
    with pytest.raises(SystemExit) as e:
        gen.main(["--seeds", "x", "-o", str(out)])
    assert e.value.code == 2


def test_a_variations_scenario_table_reaches_the_scenario(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text("[campaign]\nscenarios = ['failsafe_propeller_loss_speed']\nseeds = [3]\n"
                 "[[variation]]\nname = 'low'\nscenario.mission.center_m = [0.0, 0.0, 1.2]\n"
                 "scenario.imu.gyro_noise_var_rad2_s2 = [0.04, 0.04, 1.0]\n"
                 "faults = [{ t_s = 12.0, kind = 'propeller_loss', rotor = 2 }]\n"
                 "[[variation]]\nname = 'as_is'\n")
    low, as_is = (_scenario(r) for r in load_campaign(p).runs)
    assert low.mission.center_m == (0.0, 0.0, 1.2) and low.mission.width_m == 4.0  # merged over the file's table
    assert low.imu.gyro_noise_var_rad2_s2 == (0.04, 0.04, 1.0) and low.seed == 3
    assert low.faults[0].rotor == 2 and low.faults[0].t_us == 12_000_000
    assert as_is.mission.center_m == (0.0, 0.0, 2.0) and as_is.imu.gyro_noise_var_rad2_s2 == (0.01, 0.01, 0.25)


def test_a_variations_failsafe_table_configures_the_failsafe(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text("[campaign]\nscenarios = ['failsafe_propeller_loss_speed']\n"
                 "[[variation]]\nname = 'noisy'\nfailsafe.imu_gyro_noise_rad_s = [0.2, 0.2, 1.0]\n"
                 "[[variation]]\nname = 'default'\n")
    noisy, default = load_campaign(p).runs
    fs = _failsafe_config(noisy, _scenario(noisy))
    assert fs.imu_gyro_noise_rad_s == (0.2, 0.2, 1.0) and fs.imu_accel_noise_m_s2 == (3.0, 3.0, 9.0)
    assert fs.airframe == _failsafe_config(default, _scenario(default)).airframe  # the scenario's airframe kept
    assert _failsafe_config(default, _scenario(default)).imu_gyro_noise_rad_s == (0.1, 0.1, 0.5)


@pytest.mark.parametrize("table, words", [
    ("scenario.mision.center_m = [0.0, 0.0, 1.0]", "mision"),
    ("scenario.mission.hieght_m = 3.0", "hieght_m"),
    ("scenario.imu.gyro_noise_var_rad2_s2 = [0.1, 0.1]", "gyro_noise_var_rad2_s2"),
    ("scenario.seed = 4", "scenario.seed"),
    ("scenario.faults = []", "scenario.faults"),
    ("scenario = 3", "wrong type"),
    ("failsafe.imu_gyro_noise = [0.1, 0.1, 0.5]", "failsafe.imu_gyro_noise"),
    ("failsafe.imu_gyro_noise_rad_s = [0.1, 0.1]", "imu_gyro_noise_rad_s"),
])
def test_a_bad_scenario_override_is_a_one_line_error_naming_it(tmp_path: Path, table: str, words: str,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "c.toml"
    p.write_text(f"[campaign]\nscenarios = ['failsafe_propeller_loss_speed']\n[[variation]]\nname = 'x'\n{table}\n")
    with pytest.raises(CampaignError, match=words) as ei:
        load_campaign(p)
    assert "\n" not in str(ei.value)
    assert main(["campaign", str(p), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err
    assert not (tmp_path / "out").exists()


def test_the_truth_at_a_fault_and_the_contact_speed() -> None:
    t = np.arange(0, 10_000_001, 5_000, dtype=np.int64)
    pos = np.zeros((len(t), 3))
    vel = np.zeros((len(t), 3))
    pos[:, 2] = 1e-6 * t * 0.2           # climbing at 0.2 m/s
    vel[:, 0], vel[:, 1] = 1e-6 * t * 0.3, 1e-6 * t * 0.4   # |v_h| = 0.5 m/s per s
    arrays = {"truth_t_us": t, "truth_pos_m": pos, "truth_vel_m_s": vel}
    events = [(1_500_000, "liftoff", ""), (6_002_000, "fault_on", "propeller_loss rotor 3"),
              (8_000_000, "touchdown", "impact 1.25 m/s"), (8_100_000, "liftoff", ""),
              (8_300_000, "crash", "impact 3.40 m/s")]
    (ft,) = fault_truth(events, arrays)
    assert ft["t_us"] == 6_002_000 and ft["fault"] == "propeller_loss rotor 3"
    assert ft["height_m"] == pytest.approx(1.2) and ft["speed_h_m_s"] == pytest.approx(3.0)  # the sample at 6.000 s
    assert ft["position_m"] == pytest.approx([0.0, 0.0, 1.2])
    assert ft["min_height_m"] == pytest.approx(1.2)  # climbing until the touchdown (logged truth, not the floor)
    pos[:, 2] = np.abs(1e-6 * t - 7.0) + 0.5      # down to 0.5 m at 7 s, then up again
    (ft,) = fault_truth(events, arrays)
    assert ft["height_m"] == pytest.approx(1.5) and ft["min_height_m"] == pytest.approx(0.5)
    assert contact_speed_m_s(events) == pytest.approx(3.40)
    assert contact_speed_m_s(events[:2]) is None
    empty = {k: v[:0] for k, v in arrays.items()}
    assert fault_truth(events, empty) == [{"t_us": 6_002_000, "fault": "propeller_loss rotor 3", "height_m": None,
                                           "speed_h_m_s": None, "position_m": None, "min_height_m": None}]


# -- the full campaigns (slow) ------------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.timeout(3600)
@pytest.mark.parametrize("path", [UWB_CUT, PROP_LOSS], ids=lambda p: p.stem)
def test_the_fault_campaign_has_no_crash_in_100_runs(path: Path, tmp_path: Path) -> None:
    report = run_campaign(load_campaign(path), tmp_path / "out", n_workers=2, progress=False)
    assert report["n_finished"] == 100 and not report["missing"]
    crashed = [rid for rid, r in report["runs"].items() if r["crashed"]]
    assert report["crashes"] == 0, f"{len(crashed)} crash(es): {crashed}"


def test_a_vehicle_still_falling_when_the_companion_ends_is_flown_to_the_floor() -> None:
    from launcher.campaign import fly_to_rest

    class Event:
        def __init__(self, kind: str) -> None:
            self.kind = kind

    class Vehicle:
        events = [Event("liftoff"), Event("fault_on")]

    class Sitl:  # 1 kHz steps; hits the floor on the 137th
        vehicle = Vehicle()
        now_us = 21_000_000

        def step(self) -> None:
            self.now_us += 1000
            if self.now_us == 21_137_000:
                self.vehicle.events.append(Event("crash"))

    s = Sitl()
    assert fly_to_rest(s, 5.0) == pytest.approx(0.137)
    assert fly_to_rest(s, 5.0) == 0.0  # at rest (or crashed): nothing to fly
    s.vehicle.events.append(Event("liftoff"))
    s.step = lambda: setattr(s, "now_us", s.now_us + 1000)  # never lands: stopped after max_s
    assert fly_to_rest(s, 0.5) == pytest.approx(0.5)
    s.vehicle.events = []  # never lifted off: at rest
    assert fly_to_rest(s, 5.0) == 0.0
