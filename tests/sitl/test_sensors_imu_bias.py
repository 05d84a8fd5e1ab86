"""IMU bias model: constant + random walk, per scenario; the statistics are what was configured."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sitl.scenario import ScenarioError, list_scenarios, load_scenario
from sitl.sensors import Imu, ImuParams
from sitl.vehicle import SimVehicle

SIGMA_G = 0.01  # rad/s/sqrt(s)
SIGMA_A = 0.05  # m/s^2/sqrt(s)
BIAS_G = (0.02, -0.01, 0.005)
BIAS_A = (0.3, -0.2, 0.1)


def _walk(params: ImuParams, n: int, seed: int = 5) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ground-truth biases before each sample and the outputs, for a vehicle at rest (ω = 0, f = (0, 0, 9.81))."""
    imu = Imu(params, np.random.default_rng(seed), np.random.default_rng(seed + 1000))
    bg, ba, g, a = [], [], [], []
    for k in range(n):
        b = imu.bias()
        bg.append(b[0])
        ba.append(b[1])
        s = imu.sample(k * 1000, (0.0, 0.0, 0.0), (0.0, 0.0, 9.81))
        g.append(s.gyro_rad_s)
        a.append(s.accel_m_s2)
    return np.array(bg), np.array(ba), np.array(g), np.array(a)


def _increment_variance(b: np.ndarray, window: int) -> np.ndarray:
    """Per-axis variance of the bias increments over disjoint windows of ``window`` samples."""
    d = np.diff(b[::window], axis=0)
    return np.mean(d * d, axis=0)  # the increments have zero mean


def test_defaults_are_zero_so_every_bundled_scenario_is_unchanged():
    p = ImuParams()
    assert p.gyro_bias_random_walk_rad_s_sqrt_s == 0.0 and p.accel_bias_random_walk_m_s2_sqrt_s == 0.0
    for name in list_scenarios():
        imu = load_scenario(name).imu
        assert imu.gyro_bias_random_walk_rad_s_sqrt_s == 0.0 and imu.accel_bias_random_walk_m_s2_sqrt_s == 0.0
    # no walk: the bias stays the configured constant, and the output mean is that bias
    bg, ba, g, a = _walk(ImuParams(gyro_bias_rad_s=BIAS_G, accel_bias_m_s2=BIAS_A), 20_000)
    assert np.all(bg == BIAS_G) and np.all(ba == BIAS_A)
    n = len(g)
    assert np.mean(g, axis=0) == pytest.approx(BIAS_G, abs=4 * math.sqrt(0.25 / n))
    assert np.mean(a, axis=0) == pytest.approx(np.add(BIAS_A, (0, 0, 9.81)), abs=4 * math.sqrt(81 / n))


def test_random_walk_variance_grows_linearly_with_the_configured_sigma():
    p = ImuParams(gyro_bias_rad_s=BIAS_G, accel_bias_m_s2=BIAS_A, gyro_bias_random_walk_rad_s_sqrt_s=SIGMA_G,
                  accel_bias_random_walk_m_s2_sqrt_s=SIGMA_A)
    n = 100_000  # 100 s at 1 kHz
    bg, ba, g, a = _walk(p, n)
    assert tuple(bg[0]) == BIAS_G and tuple(ba[0]) == BIAS_A  # the walk starts at the constant
    # Var(b(t + Δ) − b(t)) = σ² Δ, for Δ = 0.01 s (10 000 increments per axis) and Δ = 1 s (100 per axis, 300 in all)
    for window, dt in ((10, 0.01), (1000, 1.0)):
        m = n // window
        for b, sigma in ((bg, SIGMA_G), (ba, SIGMA_A)):
            var = _increment_variance(b, window)
            per_axis_tol = 4 * math.sqrt(2 / m)
            assert var == pytest.approx([sigma**2 * dt] * 3, rel=max(per_axis_tol, 0.06))
            assert float(np.mean(var)) == pytest.approx(sigma**2 * dt, rel=4 * math.sqrt(2 / (3 * m)))
    # increments of neighbouring windows are uncorrelated (a random walk, not a Gauss-Markov or a ramp)
    d = np.diff(bg[::100], axis=0)
    for j in range(3):
        rho = float(np.corrcoef(d[:-1, j], d[1:, j])[0, 1])
        assert abs(rho) < 4 / math.sqrt(len(d))
    # what the output carries is that bias plus the white noise of (6.24)/(6.25), unchanged by the walk
    ng = g - bg
    na = a - ba - np.array([0.0, 0.0, 9.81])
    assert np.var(ng, axis=0) == pytest.approx(ImuParams().gyro_noise_var_rad2_s2, rel=4 * math.sqrt(2 / n))
    assert np.var(na, axis=0) == pytest.approx(ImuParams().accel_noise_var_m2_s4, rel=4 * math.sqrt(2 / n))
    _, _, g0, a0 = _walk(ImuParams(), n=2000)
    assert np.allclose(ng[:2000], g0, rtol=0, atol=1e-12) and np.allclose(na[:2000], a0 - [0, 0, 9.81], atol=1e-12)


def test_the_walk_continues_while_the_imu_is_off_and_a_fault_step_adds_on_top():
    p = ImuParams(gyro_noise_var_rad2_s2=(0, 0, 0), accel_noise_var_m2_s4=(0, 0, 0),
                  gyro_bias_random_walk_rad_s_sqrt_s=SIGMA_G)
    a = Imu(p, np.random.default_rng(1), np.random.default_rng(2))
    b = Imu(p, np.random.default_rng(1), np.random.default_rng(2))
    a.off = True
    for k in range(500):
        assert a.sample(k, (0, 0, 0), (0, 0, 9.81)) is None
        b.sample(k, (0, 0, 0), (0, 0, 9.81))
    a.off = False
    assert a.bias() == b.bias() and a.bias()[0] != (0.0, 0.0, 0.0)
    a.add_bias(gyro_rad_s=(0.1, 0.0, 0.0))
    sa, sb = a.sample(500, (0, 0, 0), (0, 0, 9.81)), b.sample(500, (0, 0, 0), (0, 0, 9.81))
    assert sa.gyro_rad_s[0] - sb.gyro_rad_s[0] == pytest.approx(0.1, abs=1e-12)


def test_scenario_imu_table_sets_the_bias_model_and_the_vehicle_is_reproducible():
    imu = {"gyro_bias_rad_s": list(BIAS_G), "accel_bias_m_s2": list(BIAS_A),
           "gyro_bias_random_walk_rad_s_sqrt_s": SIGMA_G, "accel_bias_random_walk_m_s2_sqrt_s": SIGMA_A}
    sc = load_scenario("hover", {"imu": imu})
    assert sc.imu.gyro_bias_rad_s == BIAS_G and sc.imu.accel_bias_m_s2 == BIAS_A
    assert sc.imu.gyro_bias_random_walk_rad_s_sqrt_s == SIGMA_G
    assert sc.imu.accel_bias_random_walk_m_s2_sqrt_s == SIGMA_A
    runs = []
    for _ in range(2):
        v = SimVehicle(sc)
        samples = [v.step().imu for _ in range(300)]
        runs.append(([s.gyro_rad_s for s in samples], v.imu.bias()))
    assert runs[0] == runs[1]
    # the walk draws from a stream of its own: the white noise of the same seed is unchanged by enabling it
    plain = SimVehicle(load_scenario("hover", {"imu": {"gyro_bias_rad_s": list(BIAS_G)}}))
    walked = SimVehicle(load_scenario("hover", {"imu": {"gyro_bias_rad_s": list(BIAS_G),
                                                        "gyro_bias_random_walk_rad_s_sqrt_s": SIGMA_G}}))
    s_plain, s_walked = plain.step().imu, walked.step().imu
    assert s_plain == s_walked  # first sample: bias = the constant in both
    for _ in range(99):
        s_plain, s_walked = plain.step().imu, walked.step().imu
    bias_now = walked.imu.bias()[0]
    b_used = [w - p + c for w, p, c in zip(s_walked.gyro_rad_s, s_plain.gyro_rad_s, BIAS_G, strict=True)]
    assert b_used != list(BIAS_G)
    # the 100th sample carried the bias of before its own walk step: within one step of the current one
    assert np.allclose(b_used, bias_now, atol=6 * SIGMA_G * math.sqrt(1e-3))


@pytest.mark.parametrize(
    ("imu", "fragments"),
    [
        ({"gyro_bias_random_walk_rad_s_sqrt_s": -0.1}, ["imu.gyro_bias_random_walk_rad_s_sqrt_s", "-0.1", ">= 0"]),
        ({"accel_bias_random_walk_m_s2_sqrt_s": "big"}, ["imu.accel_bias_random_walk_m_s2_sqrt_s", "big"]),
        ({"accel_bias_random_walk_m_s2_sqrt_s": [0.1, 0.1, 0.1]}, ["imu.accel_bias_random_walk_m_s2_sqrt_s"]),
        ({"gyro_bias_rad_s": [0.1, 0.2]}, ["imu.gyro_bias_rad_s", "3 numbers"]),
        ({"accel_bias_m_s2": [0.1, float("nan"), 0.0]}, ["imu.accel_bias_m_s2"]),
        ({"gyro_bias_randomwalk": 0.1}, ["gyro_bias_randomwalk"]),
    ],
)
def test_bad_imu_values_get_one_clear_line(tmp_path: Path, imu: dict, fragments: list[str]):
    with pytest.raises(ScenarioError) as info:
        load_scenario("hover", {"imu": imu})
    message = str(info.value)
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message


@pytest.mark.parametrize(
    "kwargs",
    [{"gyro_bias_random_walk_rad_s_sqrt_s": -1.0}, {"accel_bias_random_walk_m_s2_sqrt_s": math.inf},
     {"gyro_bias_rad_s": (0.0, math.nan, 0.0)}, {"accel_bias_m_s2": (0.0, 0.0)}],
)
def test_imu_params_reject_bad_values_with_a_value_error(kwargs: dict):
    with pytest.raises(ValueError, match="imu "):
        ImuParams(**kwargs)
