"""Every exit of the companion leaves a written, loadable flight log and a one-line reason: the vehicle link
lost for good at each flight phase (the pipe unplugged, embedded lockstep), a stop request, a task raising."""

from __future__ import annotations

from typing import Any

import pytest

from companion.runtime.config import CompanionConfig, RuntimeConfig
from companion.runtime.flightlog import FlightRecorder, load_log
from companion.runtime.summary import summarize
from launcher import cli
from launcher.embedded import InterruptiblePipe, embedded_scenario, fly_embedded, runtime_config_for
from uwbproto.dialect import uwb as d

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

ARM = 400


class CutPipe(InterruptiblePipe):
    """Unplugs the cable for good when the flight reaches ``phase`` (or, for "arming", with the arm command
    itself: the vehicle never hears it)."""

    def __init__(self, end: Any, phase: str) -> None:
        super().__init__(end)
        self.phase = phase
        self.cut_at_us: int | None = None
        self._mav = d.MAVLink(None)
        self._mav.robust_parsing = True

    def cut(self) -> None:
        if not self.manual_cut:
            from companion.runtime.scheduler import loop_now_us
            self.manual_cut, self.cut_at_us = True, loop_now_us()

    def send(self, data: bytes) -> None:
        if self.phase == "arming" and not self.manual_cut:
            for m in self._mav.parse_buffer(data) or []:
                if m.get_type() == "COMMAND_LONG" and m.command == ARM:
                    self.cut()
        super().send(data)


def _fly(phase: str, tmp_path, hover_s: float = 4.0, **kw: Any):  # noqa: ANN001, ANN202
    sc = embedded_scenario("hover", seed=3)
    cfg = runtime_config_for(sc, RuntimeConfig(companion=CompanionConfig(telemetry=False)), hover_s=hover_s)
    rec = FlightRecorder()
    holder: dict[str, CutPipe] = {}

    def wrap(end: Any) -> Any:
        holder["pipe"] = CutPipe(end, phase)
        return holder["pipe"]

    lines: list[str] = []
    printer = cli._ProgressPrinter(False, rec)  # noqa: SLF001 - the progress line the CLI prints
    printer.tty = False

    def on_progress(p: Any) -> None:
        if p.flight_phase == phase and phase != "arming":
            holder["pipe"].cut()
        printer.last_t = -1e9  # print every sample
        import contextlib
        import io
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            printer(p)
        lines.append(buf.getvalue())

    res = fly_embedded(sc, cfg, recorder=rec, pipe_wrapper=wrap, on_progress=on_progress, progress_hz=10.0, **kw)
    path, _png, js, summary = cli._write_outputs(rec, tmp_path, f"exit_{phase}", False, {})  # noqa: SLF001
    return res, holder["pipe"], load_log(path), summary, lines, js


@pytest.mark.parametrize(("phase", "expect"), [
    ("wait_estimate", "vehicle link lost for 10 s during wait_estimate"),
    ("arming", "arm(): vehicle link lost while arming"),
    ("takeoff", "take-off within 3 s (vehicle link lost)"),
    ("offboard", "set_mode(OFFBOARD): TIMEOUT (no COMMAND_ACK"),  # within 3 s of the cut: not yet declared lost
    pytest.param("plan", "vehicle link lost for 10 s during the plan", marks=pytest.mark.slow),
    pytest.param("landing", "land", marks=pytest.mark.slow),  # flies the whole plan first (~20 s wall)
])
def test_a_link_lost_for_good_at_each_phase_ends_with_a_log_and_a_one_line_reason(phase, expect, tmp_path):
    res, pipe, log, summary, lines, js = _fly(phase, tmp_path, hover_s=30.0 if phase == "plan" else 4.0)
    out = res.report.outcome
    assert pipe.cut_at_us is not None
    assert out is not None and out.phase.value == ("interrupted" if phase == "plan" else "failed")
    assert expect in out.reason
    assert "vehicle link lost" in out.reason or "no COMMAND_ACK" in out.reason  # lost, or not yet declared
    assert "\n" not in out.reason and "Traceback" not in out.reason
    assert js.exists() and log.meta["flight"]["reason"] == out.reason
    assert f"flight: {out.phase.value} ({out.reason})" in summary.text()
    assert cli._outcome_line(res.report) == f"uwb-companion: flight {out.phase.value}: {out.reason}"  # noqa: SLF001
    # the link is declared lost 2-3 s after the cut (last HEARTBEAT + 3 s) and the step gives up 10 s later
    # (after an interrupted plan the companion waits up to 40 s more for the vehicle to be down)
    end_s = (res.report.ended_us - pipe.cut_at_us) * 1e-6
    assert end_s <= (13.5 + 40.5 if phase == "plan" else 13.5)
    if phase == "wait_estimate":
        assert end_s >= 12.0
    # while the vehicle is gone the progress line says LOST, with no stale estimate or mode
    lost = [ln for ln in lines if " LOST " in ln]
    assert len(lost) >= min(90, round(10 * (end_s - 3.0))) and all("(  -  ,   -  ,   -  )" in ln for ln in lost)
    assert all(" LOST " not in ln for ln in lines[:5])


def test_a_task_raising_ends_the_run_with_a_log_and_a_one_line_reason(tmp_path, monkeypatch):
    from companion.runtime.components.health import HealthMonitorTask

    orig = HealthMonitorTask.state_tick
    calls = [0]

    def tick(self, deadline_us: int) -> None:  # noqa: ANN001
        calls[0] += 1
        if calls[0] == 60:
            raise RuntimeError("injected\nsecond line")
        orig(self, deadline_us)

    monkeypatch.setattr(HealthMonitorTask, "state_tick", tick)
    res, _pipe, log, summary, _lines, _js = _fly("never", tmp_path)
    out = res.report.outcome
    assert out is not None and out.phase.value == "failed"
    assert out.reason.startswith("RuntimeError during ") and out.reason.endswith("injected second line")
    assert log.meta["flight"]["reason"] == out.reason and f"({out.reason})" in summary.text()


def test_a_stop_request_ends_with_a_log_and_says_so(tmp_path):
    res, _pipe, log, summary, _lines, _js = _fly("never", tmp_path, max_sim_s=4.0)
    out = res.report.outcome
    assert out is not None and out.reason.startswith("stopped during ")
    assert log.meta["flight"]["reason"] == out.reason and summarize(log).text() == summary.text()
