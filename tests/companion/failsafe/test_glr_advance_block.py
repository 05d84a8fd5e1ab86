"""`GlrPropellerLossDetector.advance_block` is `advance` sample by sample (with `note_esc_current` first on an ESC
sample with currents), exactly: the same detections (sample, propellers, source, match ratio, lost set) and, after
every block, the same kernel state bit for bit (filter, motor model, running onset sums), the same last test and
the same ESC counts. On a recorded closed-loop flight (the ``failsafe_e2e`` fixture: rotor 3 lost, decided by the
IMU residual; with a wider gain window and synthetic ESC currents, by the current) and on random hover input
with ESC samples and currents, a stopped motor, non-finite and out-of-range values, Δt ≤ 0 and over 20 ms, and
the airborne flag switching inside blocks; blocks of 1–12 samples. `advance_rows` (the per-sample form for cores
without the block entry) gives the same result."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.failsafe import _glr_kernels as _gk
from companion.failsafe.params import GlrDetectorParams, hummingbird
from companion.failsafe.propeller_loss import GlrPropellerLossDetector, advance_rows
from companion.failsafe.tables import failure_table

FIXTURE = Path(__file__).resolve().parents[1] / "failsafe_e2e" / "data" / "glr_loss_seed9573_rotor3.npz"
QUAD = hummingbird()
HOVER = failure_table()[frozenset()].solution.rotor_speed_rad_s
K_CUR, IDLE_A = 1.1e-7 / 0.01, 0.3  # the SITL's ESC current per speed² (A s²/rad²) and idle current (A)

Sample = tuple[list[float], list[float] | None, list[float] | None]  # (row, ESC |Ω| or None, currents or None)


def _row(g: Any, a: Any, dt: float, airborne: bool, cmd: Any) -> list[float]:
    return [float(g[0]), float(g[1]), float(g[2]), float(a[0]), float(a[1]), float(a[2]), float(dt),
            1.0 if airborne else 0.0, *map(float, cmd)]


def _per_sample(det: GlrPropellerLossDetector, samples: list[Sample]) -> list[tuple[Any, ...]]:
    """The reference: note_esc_current and advance per sample, as the runtime called them."""
    out = []
    for i, (r, esc, cur) in enumerate(samples):
        air = r[_gk.B_AIR] != 0.0
        if esc is not None and cur is not None:
            det.note_esc_current(esc, cur, air)
        detected, source, _, lam, _ = det.advance(r[0], r[1], r[2], r[5], r[_gk.B_CMD:], r[6], esc, air, (r[3], r[4]))
        if detected:
            out.append((i, detected, source, det.threshold / lam if lam > 0 else math.inf, det.failed))
    return out


def _state(det: GlrPropellerLossDetector) -> tuple[Any, ...]:
    return (det._st.tobytes(), det._sums.tobytes(), det.last_test, list(det._esc_count), list(det._esc_bad_now),  # noqa: SLF001
            list(det._cur_count), det._hold_s, det.failed, det.threshold)  # noqa: SLF001


def _compare(make: Any, samples: list[Sample], seed: int) -> list[tuple[Any, ...]]:
    """Blocks of 1–12 samples through advance_block (and advance_rows) against the per-sample reference, the
    state compared after every block; returns the detections."""
    ref, blk, rows_det = make(), make(), make()
    split = np.random.default_rng(seed)
    got_ref: list[tuple[Any, ...]] = []
    got_blk: list[tuple[Any, ...]] = []
    got_rows: list[tuple[Any, ...]] = []
    i = 0
    while i < len(samples):
        part = samples[i:i + int(split.integers(1, 13))]
        rows = np.array([r for r, _, _ in part], dtype=float)
        esc, cur = [e for _, e, _ in part], [c for _, _, c in part]
        got_ref += [(i + k, *d) for k, *d in _per_sample(ref, part)]
        got_blk += [(i + k, *d) for k, *d in blk.advance_block(rows, esc, cur)]
        got_rows += [(i + k, *d) for k, *d in advance_rows(rows_det, rows, esc, cur)]
        assert _state(blk) == _state(ref), f"after the block at sample {i}"
        assert _state(rows_det) == _state(ref)
        i += len(part)
    assert got_blk == got_ref and got_rows == got_ref
    return got_ref


def _fixture(currents: bool) -> tuple[list[Sample], Any, int]:
    from launcher.embedded import embedded_scenario, failsafe_config_for

    d = np.load(FIXTURE)
    cfg = failsafe_config_for(embedded_scenario(str(d["kind"]), seed=1))
    t, fail_us, lost = d["t_us"], int(d["fail_us"]), int(d["rotor"]) - 1
    samples: list[Sample] = []
    for i in range(t.size):
        dt = (int(t[i]) - int(t[i - 1])) * 1e-6 if i else 1e-3
        e = d["esc_rad_s"][i].astype(float)
        esc = None if np.isnan(e).any() else [abs(float(x)) for x in e]
        cur = None
        if esc is not None and currents:
            cur = [K_CUR * w * w + IDLE_A for w in esc]
            if int(t[i]) >= fail_us:
                cur[lost] = IDLE_A  # the motor without its propeller draws the idle current
        samples.append((_row(d["gyro_rad_s"][i], d["accel_m_s2"][i], dt, bool(d["airborne"][i]), d["cmd_rad_s"][i]),
                        esc, cur))
    return samples, cfg, lost


@pytest.mark.parametrize("min_gain, currents, sources", [(0.2, False, {"imu"}),
                                                          (0.3, True, {"imu+current", "esc_current"})])
def test_the_recorded_flight_gives_the_per_sample_detection_and_state(min_gain: float, currents: bool,
                                                                      sources: set[str]) -> None:
    samples, cfg, lost = _fixture(currents)
    gp = replace(cfg.glr, gyro_sigma_rad_s=tuple(map(float, cfg.imu_gyro_noise_rad_s)),
                 accel_sigma_m_s2=tuple(map(float, cfg.imu_accel_noise_m_s2)), design_rate_hz=1000.0,
                 min_gain=min_gain)
    for seed in (1, 2):
        dets = _compare(lambda: GlrPropellerLossDetector(cfg.airframe, gp, cfg.detector), samples, seed)
        assert dets and dets[0][1] == frozenset({lost}) and dets[0][2] in sources


def _random_hover(seed: int, n: int = 3000) -> list[Sample]:
    rng = np.random.default_rng(seed)
    samples: list[Sample] = []
    for k in range(n):
        g = 0.1 * rng.standard_normal(3)
        a = np.array([0.0, 0.0, 9.81]) + 3.0 * rng.standard_normal(3)
        cmd = HOVER * (1.0 + 0.01 * math.sin(k / 30.0))
        dt = 1e-3
        if k % 97 == 13:
            g[int(rng.integers(3))] = math.nan  # skipped, state unchanged
        if k % 211 == 50:
            a[0] = math.inf
        if k % 301 == 77:
            cmd = cmd.copy()
            cmd[2] = 1e301  # finite but out of the kernel's range: the per-sample path takes it
        if k in (500, 1700):
            dt = 0.0
        if k == 900:
            dt = -1e-3
        if k in (1000, 2600):
            dt = 0.03  # clipped to 20 ms
        airborne = not (1200 <= k < 1263 or 2203 <= k < 2210)  # touch-downs starting inside blocks
        esc = cur = None
        if k % 4 == 0:
            w = np.abs(HOVER) * (1.0 + 0.01 * rng.standard_normal(4))
            if k >= 2400:
                w[1] = 0.0  # a stopped motor: the ESC residual declares it
            esc = w.tolist()
            cur = (K_CUR * w * w + IDLE_A + 0.2 * rng.standard_normal(4)).tolist()
            if k % 8 == 0 and k < 2400:
                cur = None  # this ESC sample without currents
        samples.append((_row(g, a, dt, airborne, cmd), esc, cur))
    return samples


@pytest.mark.parametrize("seed", [3, 4])
def test_random_input_with_esc_samples_bad_values_and_touch_downs_gives_the_per_sample_result(seed: int) -> None:
    def make() -> GlrPropellerLossDetector:
        det = GlrPropellerLossDetector(QUAD, GlrDetectorParams(gyro_sigma_rad_s=(0.1, 0.1, 0.5),
                                                               accel_sigma_m_s2=(3.0, 3.0, 9.0), rearm_s=0.05))
        det.reset_motor_model(HOVER)
        return det

    dets = _compare(make, _random_hover(seed), seed)
    assert any(src == "esc" and rotors == frozenset({1}) for _, rotors, src, *_ in dets)


def test_a_block_of_the_wrong_shape_is_refused() -> None:
    det = GlrPropellerLossDetector(QUAD)
    with pytest.raises(ValueError, match="shape"):
        det.advance_block(np.zeros((2, _gk.row_size(4) - 1)))
    with pytest.raises(ValueError, match="shape"):
        det.advance_block(np.zeros((2, _gk.row_size(4))), [None])
    assert det.advance_block(np.zeros((0, _gk.row_size(4)))) == []
