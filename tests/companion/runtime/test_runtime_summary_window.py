"""The evaluation window of a flight summary: the flown pattern, cut at the first failsafe take-over and at the
end of the log; the plot breaks the setpoint line where the setpoint stream paused."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from companion.runtime.summary import _gaps_as_nan, evaluation_window_us

S = 1_000_000


def _log(events: list[dict], end_s: float = 60.0) -> SimpleNamespace:
    legs = [{"kind": "goto", "flown": True, "start_us": 5 * S, "duration_us": 3 * S},
            {"kind": "pattern", "flown": True, "start_us": 10 * S, "duration_us": 20 * S},
            {"kind": "pattern", "flown": True, "start_us": 30 * S, "duration_us": 10 * S}]
    return SimpleNamespace(meta={"legs": legs, "loop_to_vehicle_us": 1000}, events=events,
                           est_t_us=np.arange(0, int(end_s * S), 1000, dtype=np.int64))


def test_the_window_is_the_flown_pattern() -> None:
    assert evaluation_window_us(_log([])) == (10 * S + 1000, 40 * S + 1000)


def test_a_failsafe_take_over_ends_the_window_and_a_hand_back_does_not_matter() -> None:
    ev = [{"t_us": 20 * S, "source": "failsafe", "text": "failsafe: normal -> emergency_hover: positioning_lost"},
          {"t_us": 22 * S, "source": "failsafe", "text": "failsafe: emergency_hover -> normal: cause_cleared"},
          {"t_us": 25 * S, "source": "flight", "text": "failsafe: normal -> x"}]  # not the failsafe's
    assert evaluation_window_us(_log(ev)) == (10 * S + 1000, 20 * S)


def test_a_take_over_before_the_pattern_or_a_log_that_ends_early_bound_the_window() -> None:
    ev = [{"t_us": 3 * S, "source": "failsafe", "text": "failsafe: normal -> emergency_hover: positioning_lost"}]
    assert evaluation_window_us(_log(ev)) == (10 * S + 1000, 40 * S + 1000)  # before it: not a cut
    assert evaluation_window_us(_log([], end_s=25.0)) == (10 * S + 1000, 25 * S - 1000)
    assert evaluation_window_us(_log([], end_s=9.0)) is None


def test_setpoint_gaps_become_nan_rows_so_the_plotted_line_breaks() -> None:
    t = np.array([0, 20_000, 40_000, 5 * S, 5 * S + 20_000], dtype=np.int64)
    v = np.arange(10.0).reshape(5, 2)
    tt, vv = _gaps_as_nan(t, v)
    assert tt.shape == (6,) and vv.shape == (6, 2)
    assert np.isnan(tt[3]) and np.isnan(vv[3]).all()
    assert np.array_equal(vv[[0, 1, 2, 4, 5]], v) and np.array_equal(tt[[0, 1, 2, 4, 5]], t)
    tt, vv = _gaps_as_nan(t[:3], v[:3])
    assert not np.isnan(tt).any() and vv.shape == (3, 2)
