"""The GLR propeller-loss detector's gain window on a recorded closed-loop loss: the runtime's detector (built as
`FailsafeTask.attach` builds it) replayed on the detector inputs of a flight at the P6 IMU noise from 1 m in which
the window's lower edge 0.3 missed the loss (seed 9573, rotor 3: the lost rotor's statistic crosses the threshold
with a fitted gain of 0.24; flown with 0.3 the first decision came 509 ms later for the wrong rotor, on the floor).

The fixture (data/glr_loss_seed9573_rotor3.npz, its provenance inside) holds the inputs from 2.2 s before the
loss to 40 ms after it, float32; ``python bench/bench_glr_min_gain.py fixture`` writes it from a recorded flight.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from failsafe_jobs import spied_glr

FIXTURE = Path(__file__).resolve().parent / "data" / "glr_loss_seed9573_rotor3.npz"


@cache
def _replay(min_gain: float) -> dict[str, Any]:
    from launcher.embedded import embedded_scenario, failsafe_config_for

    d = np.load(FIXTURE)
    cfg = failsafe_config_for(embedded_scenario(str(d["kind"]), seed=1))
    det, gp, seen = spied_glr(cfg, min_gain)
    h0 = det.threshold
    t = d["t_us"]
    fail_us = int(d["fail_us"])
    first, at_first, max_before = None, None, 0.0
    for i in range(t.size):
        dt = (int(t[i]) - int(t[i - 1])) * 1e-6 if i else 1e-3
        esc = d["esc_rad_s"][i].astype(float)
        seen.pop("r", None)
        out = det.step(d["gyro_rad_s"][i].astype(float), d["accel_m_s2"][i].astype(float),
                       d["cmd_rad_s"][i].astype(float), dt, esc_speed_rad_s=None if np.isnan(esc).any() else esc,
                       airborne=bool(d["airborne"][i]))
        r = seen.get("r")
        if r is not None and t[i] < fail_us:
            max_before = max(max_before, float(r[1]))
        if out.detected_now and first is None:
            first, at_first = (int(t[i]) - fail_us, sorted(out.detected_now)), r
    return {"first": first, "at_first": at_first, "max_before": max_before, "h": h0, "rotor": int(d["rotor"]),
            "samples_before": int((t < fail_us).sum())}


def test_the_fixture_is_small_and_covers_the_rearm_time_before_the_loss() -> None:
    assert FIXTURE.stat().st_size < 200_000
    d = np.load(FIXTURE)
    assert "seed 9573" in str(d["provenance"])
    assert int((d["t_us"] < d["fail_us"]).sum()) == 2200  # 2.2 s at 1 kHz: more than rearm_s = 2 s
    assert bool(d["airborne"][:2200].all())


@pytest.mark.parametrize("min_gain", [0.2, 0.3])
def test_no_decision_and_a_wide_margin_before_the_loss(min_gain: float) -> None:
    r = _replay(min_gain)
    assert r["first"] is None or r["first"][0] >= 0
    assert r["h"] == pytest.approx(22.56, abs=0.01)  # 4 single-rotor hypotheses, 0.01 false alarms per 1800 s
    assert r["max_before"] < 0.5 * r["h"]  # measured 9.4 in these 2.2 s


def test_min_gain_0_2_isolates_the_lost_rotor_in_8_ms_with_a_fitted_gain_below_0_3() -> None:
    r = _replay(0.2)
    assert r["first"] is not None
    latency_us, rotors = r["first"]
    assert rotors == [r["rotor"] - 1]  # rotor 3 (0-based 2)
    assert latency_us == 8_000
    lam, gain = r["at_first"][1], r["at_first"][2]
    assert lam >= r["h"] and 0.2 <= gain < 0.3  # measured Λ 25.9, gain 0.24


def test_min_gain_0_3_rejects_the_same_crossing_and_decides_nothing_within_40_ms() -> None:
    assert _replay(0.3)["first"] is None
