"""The GLR detector's ESC current cross-check: a lost propeller's motor draws the idle current while its speed
follows the command. The per-sample test (`EscCurrentCheck`, its ratio learned in flight) against noisy healthy
currents, the current alone after two low ESC samples, a one-sample glitch ignored, the GLR's lower gain band
confirmed by the current, and no current reported (NaN, zeros) = the detector as without the check."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.failsafe import _glr_kernels as _gk
from companion.failsafe.params import GlrDetectorParams, PropellerLossParams, hummingbird
from companion.failsafe.propeller_loss import EscCurrentCheck, EscCurrentParams, GlrPropellerLossDetector
from companion.failsafe.tables import failure_table

QUAD = hummingbird()
K_CUR = 1.1e-7 / 0.01  # the SITL's current per speed² (κ_τ / k_t), A s²/rad²
IDLE_A = 0.3           # the SITL's idle current, A
SIGMA_A = 0.2          # the SITL's ESC current noise, A (1 σ)
HOVER = failure_table()[frozenset()].solution.rotor_speed_rad_s
P = EscCurrentParams()


def _currents(speeds: np.ndarray, rng: np.random.Generator, lost: tuple[int, ...] = ()) -> list[float]:
    """The SITL's ESC current: κ_τ Ω²/k_t + idle (idle alone without the propeller), σ 0.2 A, 10 mA steps, ≥ 0."""
    c = K_CUR * speeds ** 2 + IDLE_A
    c[list(lost)] = IDLE_A
    c = c + SIGMA_A * rng.standard_normal(c.size)
    return [max(0.0, round(x * 100.0) / 100.0) for x in c]


def _learned(rng: np.random.Generator, n: int = 200) -> EscCurrentCheck:
    chk = EscCurrentCheck(4)
    for _ in range(n):  # hover: the ratios are learned
        speeds = HOVER * (1.0 + 0.02 * rng.standard_normal(4))
        assert chk.test(speeds.tolist(), _currents(speeds, rng), [0, 1, 2, 3], P) is not None
    return chk


def test_the_ratio_is_learned_in_flight_and_a_lost_rotor_reads_low_and_only_that_one():
    rng = np.random.default_rng(1)
    chk = EscCurrentCheck(4)
    first = chk.test(HOVER.tolist(), _currents(HOVER, rng), [0, 1, 2, 3], P)
    assert first == [-1, -1, -1, -1]  # learning: not tested yet
    chk = _learned(rng)
    for i in range(4):
        assert chk.ratio(i) == pytest.approx(K_CUR, rel=0.03)
    for lost in range(4):
        for _ in range(200):
            low = chk.test(HOVER.tolist(), _currents(HOVER, rng, (lost,)), [0, 1, 2, 3], P)
            assert low == [1 if i == lost else 0 for i in range(4)]
    assert chk.ratio(2) == pytest.approx(K_CUR, rel=0.03)  # the low samples were not learned
    # a rotor already known lost is neither tested nor learned
    before = chk.samples[1]
    low = chk.test(HOVER.tolist(), _currents(HOVER, rng, (1,)), [0, 2, 3], P)
    assert low == [0, -1, 0, 0] and chk.samples[1] == before
    # too slow to tell (the expected load current under min_load_A): not tested
    slow = np.full(4, 300.0)
    assert chk.test(slow.tolist(), _currents(slow, rng, (0,)), [0, 1, 2, 3], P) == [-1, -1, -1, -1]


def test_healthy_noisy_currents_never_read_low_in_hover_and_in_uneven_manoeuvres():
    # 400 000 rotor-samples after learning in hover: hover speeds and, as in a fast rectangle's accelerations,
    # rotors between 380 and 700 rad/s (the idle current taken as 0.3 A; the ratio learned at the hover speed)
    rng = np.random.default_rng(2)
    chk = _learned(rng)
    n_tested = 0
    for k in range(100_000):
        speeds = HOVER * (1.0 + 0.02 * rng.standard_normal(4)) if k % 2 else rng.uniform(380.0, 700.0, 4)
        low = chk.test(speeds.tolist(), _currents(speeds, rng), [0, 1, 2, 3], P)
        assert low is not None and 1 not in low
        n_tested += sum(v == 0 for v in low)
    assert n_tested >= 300_000


def test_the_per_sample_false_low_probability_is_the_gaussian_tail_of_the_margin():
    # at the lightest tested load (1.6 A) the threshold lies 0.5 * 1.6 = 0.8 A below the expectation: 4 σ of the
    # 0.2 A noise, P = Φ(−4) = 3.2e-5 per sample. Measured here at a 1.7 A load with the noise doubled (margin
    # 0.85 A = 2.1 σ: Φ(−2.125) = 0.0168; the ratio keeps learning from the noisier samples)
    rng = np.random.default_rng(4)
    chk = _learned(rng, 400)
    w = math.sqrt(1.7 / K_CUR)
    lows = tested = 0
    for _ in range(20_000):
        c = K_CUR * w * w + IDLE_A + 2 * SIGMA_A * rng.standard_normal(4)
        low = chk.test([w] * 4, c.tolist(), [0, 1, 2, 3], P)
        lows += low.count(1)
        tested += low.count(0) + low.count(1)
    assert tested == 80_000
    p_expected = 0.5 * math.erfc(2.125 / math.sqrt(2.0))  # Φ(−2.125)
    assert lows / tested == pytest.approx(p_expected, rel=0.15)


@pytest.mark.parametrize("cur", [[math.nan] * 4, [0.0] * 4, [2.6, math.inf, 2.6, 2.6], [2.6, 2.6, math.nan, 2.6]])
def test_no_current_reported_is_not_available(cur):
    chk = _learned(np.random.default_rng(3))
    assert chk.test(HOVER.tolist(), cur, [0, 1, 2, 3], P) is None


def _hover_detector(**cur: object) -> GlrPropellerLossDetector:
    det = GlrPropellerLossDetector(QUAD, GlrDetectorParams(min_gain=0.3), PropellerLossParams(),
                                   current=EscCurrentParams(**cur))  # type: ignore[arg-type]
    det.reset_motor_model(HOVER)
    return det


def _fly(det: GlrPropellerLossDetector, currents_at: dict[int, list[float] | None], n: int = 3000,
         rng: np.random.Generator | None = None) -> list[tuple[int, frozenset[int], str]]:
    """Hover samples at 1 kHz (gyro and accelerometer consistent with the hover, white P6 noise if ``rng``), an
    ESC sample every 10 ms (speeds = the hover's); ``currents_at[k]``: the currents with ESC sample k (default:
    healthy). Returns the detections (sample, rotors, source)."""
    out = []
    cmd = HOVER.tolist()
    for k in range(n):
        g = (0.0, 0.0, 0.0) if rng is None else tuple(rng.standard_normal(3) * (0.1, 0.1, 0.5))
        az = 9.81 if rng is None else 9.81 + 9.0 * float(rng.standard_normal())
        esc = cur = None
        if k % 10 == 0:
            esc = cmd
            cur = currents_at.get(k // 10, [float(x) for x in K_CUR * HOVER ** 2 + IDLE_A])
            if cur is not None:
                det.note_esc_current(esc, cur, True)
        detected, source, *_ = det.advance(g[0], g[1], g[2], az, cmd, 1e-3, esc, True, (0.0, 0.0))
        if detected:
            out.append((k, detected, source))
    return out


def test_the_current_alone_declares_a_lost_rotor_after_two_low_esc_samples():
    lost = [float(x) for x in K_CUR * HOVER ** 2 + IDLE_A]
    lost[2] = IDLE_A
    det = _hover_detector()
    dets = _fly(det, {150: lost, 151: lost, 152: lost}, n=1600)
    assert dets == [(1510, frozenset({2}), "esc_current")]  # the second low sample, 10 ms after the first
    assert det.failed == frozenset({2})


def test_a_one_sample_current_glitch_is_ignored():
    glitch = [float(x) for x in K_CUR * HOVER ** 2 + IDLE_A]
    glitch[1] = 0.0
    det = _hover_detector()
    assert _fly(det, {150: glitch, 160: glitch, 161: [math.nan] * 4, 162: glitch}, n=2000) == []
    assert det.failed == frozenset()


def test_without_currents_or_with_the_check_off_the_detector_is_unchanged():
    # the same noisy flight with a propeller-like current drop from ESC sample 200: the reference never sees a
    # current; NaN or zero currents, or the check switched off, give the same statistics and decisions
    healthy = [float(x) for x in K_CUR * HOVER ** 2 + IDLE_A]
    lost = [*healthy]
    lost[0] = IDLE_A

    def run(det: GlrPropellerLossDetector, cur: list[float] | None) -> list:
        rng = np.random.default_rng(7)
        trace = []
        cmd = HOVER.tolist()
        for k in range(3000):
            g = rng.standard_normal(3) * (0.1, 0.1, 0.5)
            az = 9.81 + 9.0 * float(rng.standard_normal())
            esc = cmd if k % 10 == 0 else None
            if esc is not None and cur is not None:
                if cur == "lost":  # healthy, then rotor 1's current drops to idle from 2 s
                    det.note_esc_current(esc, lost if k >= 2000 else healthy, True)
                else:
                    det.note_esc_current(esc, cur, True)
            r = det.advance(float(g[0]), float(g[1]), float(g[2]), az, cmd, 1e-3, esc, True, (0.0, 0.0))
            trace.append((r[0], r[1], r[3], r[4]))
        return trace

    ref = run(_hover_detector(), None)
    assert run(_hover_detector(), [math.nan] * 4) == ref
    assert run(_hover_detector(), [0.0] * 4) == ref
    assert run(_hover_detector(use_current=False), "lost") == ref  # type: ignore[arg-type]
    off = GlrPropellerLossDetector(QUAD, GlrDetectorParams(min_gain=0.3), PropellerLossParams(use_esc=False))
    off.reset_motor_model(HOVER)
    off_ref = GlrPropellerLossDetector(QUAD, GlrDetectorParams(min_gain=0.3), PropellerLossParams(use_esc=False))
    off_ref.reset_motor_model(HOVER)
    assert run(off, "lost") == run(off_ref, None)  # use_esc off: the current is not used either
    assert any(d for d, *_ in run(_hover_detector(), "lost"))  # and with currents the drop is caught


def _stubbed(det: GlrPropellerLossDetector, gain: float, lam_factor: float = 2.0, start: int = 0) -> None:
    """The GLR kernel replaced by one that reports hypothesis 3 (rotor 4) with Λ = lam_factor·h and the fitted
    ``gain`` (the kernel's own in-band decision as it would make it), test armed, from call ``start`` on."""
    real = det._advance  # noqa: SLF001
    calls = [0]

    def fake(st, k, *a):  # noqa: ANN001, ANN202
        r = real(st, k, *a)
        calls[0] += 1
        if len(det.hypotheses) < 4 or calls[0] <= start:  # before start and after a detection: the real kernel
            return r
        st[_gk.S_ARMED] = 10.0
        lam = lam_factor * det.threshold
        cand = lam >= det.threshold and det.params.min_gain <= gain <= det.params.max_gain
        return (True, 3, lam, gain, cand) + tuple(r[5:])

    det._advance = fake  # noqa: SLF001


def test_the_glr_lower_gain_band_is_taken_only_with_the_current_confirming():
    lost = [float(x) for x in K_CUR * HOVER ** 2 + IDLE_A]
    lost[3] = IDLE_A
    healthy_low_band = _hover_detector(persistence=5)
    _stubbed(healthy_low_band, 0.24)
    assert _fly(healthy_low_band, {}, n=2000) == []  # gain 0.24 < min_gain 0.3, the current says healthy
    confirmed = _hover_detector(persistence=5)
    _stubbed(confirmed, 0.24)
    assert _fly(confirmed, {150: lost}, n=2000) == [(1500, frozenset({3}), "imu+current")]
    below = _hover_detector(persistence=5)
    _stubbed(below, 0.10)  # under confirm_min_gain 0.15: not even with the current
    assert _fly(below, {150: lost}, n=2000) == []
    weak = _hover_detector(persistence=5)
    _stubbed(weak, 0.24, lam_factor=0.9)  # Λ < h
    assert _fly(weak, {150: lost}, n=2000) == []


def test_an_in_band_glr_decision_is_held_while_the_current_names_another_rotor():
    other = [float(x) for x in K_CUR * HOVER ** 2 + IDLE_A]
    other[1] = IDLE_A  # rotor 2 draws idle, the GLR names rotor 4
    det = _hover_detector(persistence=100)  # the current alone does not declare here
    _stubbed(det, 0.8, start=1500)
    dets = _fly(det, {150: other, 151: other, 152: other}, n=2000)
    assert dets and dets[0][1] == frozenset({3}) and dets[0][0] >= 1500 + 19  # held esc_hold_s = 20 ms, then taken


def test_bad_parameters_are_refused():
    for kw in ({"ratio_threshold": 1.2}, {"min_load_A": 0.0}, {"persistence": 0}, {"confirm_min_gain": math.nan},
               {"persistence": 1.5}):
        with pytest.raises(ValueError, match="ESC current"):
            EscCurrentParams(**kw)  # type: ignore[arg-type]
