"""The `hover` seeds whose initial fix an outlier used to capture (21 and 29: the vehicle never armed) arm and hover
now, and the wider seed set (docs/estimation.md §5). Closed-loop flights of the embedded SITL + companion
(`est_hoverseeds`), two worker processes."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from est_hoverseeds import HoverJob, fly_seeds  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]

#: bounds on the hover's estimation RMS (x, y, z) over these 10 s hovers, m. Measured: seeds 21 / 29 (8.2, 7.6,
#: 11.4) / (7.4, 6.5, 12.8) mm; seeds 1-5 x 5.8-7.2, y 6.5-8.1, z 11.7-16.9 mm, the same within 0.2 mm as before
#: the change (the fix only differs in the first second; the vertical is the geometry's weak axis)
HOVER_RMS_M = (0.012, 0.012, 0.020)


def _hovered(r: dict) -> None:
    assert r["armed_us"] is not None, r                      # seed 21 before: "did not become healthy within 30 s"
    assert r["takeoff_done_us"] is not None and r["plan_start_us"] is not None, r
    assert r["window_s"] >= 5.0, r
    assert all(e <= b for e, b in zip(r["rms_m"], HOVER_RMS_M, strict=True)), r


def test_hover_seeds_21_and_29_arm_and_hover() -> None:
    # 22 s: healthy at 0.4 s, armed after the 2 s rest, take-off, OFFBOARD and the goto, then the hover
    for r in fly_seeds([HoverJob(21, 22.0), HoverJob(29, 22.0)]):
        _hovered(r)
        assert r["resets"] == {}, r      # the outlier is gated by the honest P0: no re-initialisation needed
        # the estimate healthy within the first second (it used to arm then); the flight director now arms after
        # the companion's 2 s gyro offset calibration at rest (companion/runtime/imu_calibration.py)
        assert r["healthy_us"] is not None and r["healthy_us"] < 1_000_000, r
        assert r["armed_us"] < 2_500_000, r


@pytest.mark.slow
def test_hover_seeds_1_to_40_all_arm_and_five_hover_within_the_bound() -> None:
    # 12 s flights: armed or not is decided in the first second (baseline: 38 of 40, seeds 21 and 29 never)
    res = fly_seeds([HoverJob(s, 12.0) for s in range(1, 41)])
    assert [r["seed"] for r in res if r["armed_us"] is None] == []
    assert all(r["takeoff_done_us"] is not None for r in res)
    for r in fly_seeds([HoverJob(s, 22.0) for s in range(1, 6)]):
        _hovered(r)


@pytest.mark.slow
def test_hover_seeds_21_and_29_arm_and_hover_on_the_c_port() -> None:
    for r in fly_seeds([HoverJob(21, 22.0, estimator="c"), HoverJob(29, 22.0, estimator="c")]):
        _hovered(r)
        assert r["resets"] == {}, r
