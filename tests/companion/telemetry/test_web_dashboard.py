"""The web dashboard (``uwb-monitor --web``).

1. The page's JSON document from recorded records (pure, no zenoh): estimate, 3-sigma, health, failsafe
   timeline, rates, presence.
2. The server: page, vendored assets (uPlot and its licence, no CDN) and ``/api/fleet`` over HTTP.
3. In a real browser: headless Chromium (Debian's ``chromium``, driven by Playwright) opens the dashboard while an
   embedded flight publishes on its own Zenoh endpoint (lockstep: as fast as the CPU allows) with the UWB tag
   cut after 5 s (in the climb): the DOM shows the vehicle marker moving, the health panel reading OK, then a
   failsafe entry on the timeline; a screenshot is saved under tmp_path.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from telemetry_helpers import free_port

from companion.telemetry.keys import Topic
from companion.telemetry.records import (
    Decoded,
    FailsafeController,
    FailsafeMode,
    FailsafeReason,
    FailsafeRecord,
    HealthRecord,
    SetpointRecord,
    StateRecord,
    TrajectoryKind,
    TrajectoryRecord,
)
from companion.telemetry.subscriber import FleetState
from companion.telemetry.web.model import Anchor, Tracks, anchors_from_file, fleet_json
from companion.telemetry.web.server import STATIC_DIR

CHROMIUM = "/usr/bin/chromium"
ROOT = Path(__file__).resolve().parents[3]


def _health(t_us: int, healthy: bool) -> HealthRecord:
    n = (math.nan,) * 3
    return HealthRecord(time_us=t_us, initialised=True, healthy=healthy, phase="flight", mode="nominal",
                        pos_std_m=(0.02, 0.02, 0.03), vel_std_m_s=n, att_std_rad=n, range_test_ratio=0.5,
                        range_nis_mean=1.0, accel_test_ratio=n, active_anchors=5)


def _recorded() -> tuple[FleetState, Tracks]:
    fleet, tracks = FleetState(), Tracks()

    def feed(topic: Topic, seq: int, rec: object, now_s: float) -> None:
        d = Decoded("uwb", "7", topic, seq, rec)  # type: ignore[arg-type]
        fleet.on_decoded(d, now_s)
        tracks.on_decoded(d)

    fleet.on_liveliness("7", True, 0.0, "uwb")
    feed(Topic.SETPOINT, 0, SetpointRecord(time_us=0, position_m=(1.0, 0.0, 1.5)), 0.0)
    c = ((1.0, 0.5, 0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0, 0.0, 0.0), (1.5, 0.0, 0.0, 0.0, 0.0, 0.0))
    feed(Topic.TRAJECTORY, 0, TrajectoryRecord(t_start_us=0, duration_s=4.0, coeffs=c, kind=TrajectoryKind(3)), 0.0)
    for k in range(30):  # 3 s at 10 Hz
        t = 100_000 * k
        cov = (0.0004, 0.0009, 0.001) + (0.01,) * 6
        feed(Topic.STATE, k, StateRecord(time_us=t, position_m=(1.0 + 0.01 * k, 0.5, 1.5), velocity_m_s=(0.1, 0, 0),
                                         q_wxyz=(1.0, 0.0, 0.0, 0.0), cov_diag=cov), 0.1 * k)
    feed(Topic.HEALTH, 0, _health(2_900_000, True), 2.9)
    normal = FailsafeRecord(time_us=1_000_000, mode=FailsafeMode.NORMAL, since_us=0)
    hover = FailsafeRecord(time_us=2_000_000, mode=FailsafeMode.EMERGENCY_HOVER, since_us=1_950_000,
                           reason=FailsafeReason.POSITIONING_LOST, controller=FailsafeController.EMERGENCY_HOVER)
    for seq, r in enumerate([normal, normal, hover, hover]):
        feed(Topic.FAILSAFE, seq, r, 2.0 + 0.1 * seq)
    return fleet, tracks


def test_the_document_shows_estimate_sigma_health_timeline_and_rates() -> None:
    fleet, tracks = _recorded()
    doc = fleet_json(fleet, tracks, 3.0, [Anchor(4, (3.0, -2.0, 0.3))])
    assert doc["anchors"] == [{"id": 4, "position_m": [3.0, -2.0, 0.3]}]
    v = doc["vehicles"]["7"]
    assert v["alive"] is True and v["appeared"] == 1
    assert v["state"]["position_m"] == pytest.approx([1.29, 0.5, 1.5], abs=1e-6)  # float32 on the wire
    assert v["state"]["pos_std_m"][:2] == pytest.approx([0.02, 0.03], rel=1e-6)
    assert v["health"]["status"] == "OK" and v["health"]["active_anchors"] == 5
    # one transition: NORMAL -> EMERGENCY_HOVER at its since_us (the repeated records add nothing)
    assert v["timeline"] == [{"t_us": 1_950_000, "from": "NORMAL", "mode": "EMERGENCY_HOVER",
                              "reason": "POSITIONING_LOST", "controller": "EMERGENCY_HOVER",
                              "failed_propellers": [], "motors_off": False}]
    h = v["history"]
    assert len(h["t_s"]) == 30 and h["t_s"][1] == pytest.approx(0.1)
    assert h["sigma3_m"][0] == pytest.approx(3 * 0.03, rel=1e-6)  # 3 sigma of the larger horizontal axis
    assert h["track_err_m"][10] == pytest.approx(math.hypot(0.1, 0.5), rel=1e-5)
    assert v["rates_hz"]["est/state"] == pytest.approx(10.0, rel=0.01)  # 30 records over 2.9 s
    assert "traj/active" not in v["rates_hz"] and v["counts"]["traj/active"] == 1  # aperiodic: a count
    traj = v["trajectory"]  # the segment's polynomial x = 1 + 0.5 t over 4 s, at 41 instants
    assert (traj["kind"], len(traj["points_m"])) == ("GOTO", 41)
    assert traj["points_m"][0] == [1.0, 0.0, 1.5] and traj["points_m"][-1] == pytest.approx([3.0, 0.0, 1.5])
    assert json.loads(json.dumps(doc, allow_nan=False)) == doc  # strict JSON: no NaN reaches the page
    fleet.on_liveliness("7", False, 3.5, "uwb")  # the vehicle goes away, then comes back
    fleet.on_liveliness("7", True, 4.0, "uwb")
    v = fleet_json(fleet, tracks, 4.0)["vehicles"]["7"]
    assert (v["alive"], v["appeared"], v["disappeared"]) == (True, 2, 1)


def test_a_bad_anchors_file_is_a_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from companion.telemetry.monitor import main

    p = tmp_path / "a.toml"
    p.write_text("[[anchors]]\nid = 1\nposition_m = [1.0, 2.0]\n")
    with pytest.raises(ValueError, match=r"anchors\[0\] needs id .* position_m \(3 finite numbers"):
        anchors_from_file(str(p))
    assert main(["--web", "--anchors", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("uwb-monitor: error: --anchors") and "anchors[0]" in err and err.count("\n") == 1
    assert main(["--web", "--port", "70000"]) == 2 and "--port 70000" in capsys.readouterr().err
    with pytest.raises(ValueError, match="not TOML"):
        p.write_text("[[anchors")
        anchors_from_file(str(p))


def test_assets_are_vendored_with_their_licence() -> None:
    assert (STATIC_DIR / "uPlot.LICENSE").read_text().startswith("The MIT License")
    page = (STATIC_DIR / "index.html").read_text()
    assert "/static/uPlot.iife.min.js" in page and "http" not in page.replace("http://www.w3.org", "")
    assert "fetch(\"/api/fleet\"" in (STATIC_DIR / "dashboard.js").read_text()


def _http_json(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=5) as r:  # noqa: S310 - loopback test server
        return json.loads(r.read())


def _wait_http(url: str, proc: subprocess.Popen, timeout_s: float) -> None:
    t0 = time.monotonic()
    while True:
        try:
            _http_json(url)
            return
        except OSError:
            if proc.poll() is not None or time.monotonic() - t0 > timeout_s:
                raise
            time.sleep(0.2)


def _anchor_file(scenario: object, path: Path) -> Path:
    path.write_text("".join(f"[[anchors]]\nid = {a.id}\nposition_m = [{', '.join(repr(float(x)) for x in a.position_m)}]\n"
                            for a in scenario.anchors))  # type: ignore[attr-defined]
    return path


# every health text the vehicle's card shows, in order (a change only): installed before the page's own scripts
_RECORD_HEALTH_JS = """
window.__healthShown = [];
new MutationObserver(() => {
  const h = document.querySelector('#vehicle-7 .health');
  const seen = window.__healthShown;
  if (h && h.textContent && seen[seen.length - 1] !== h.textContent) seen.push(h.textContent);
}).observe(document, {subtree: true, childList: true, characterData: true});
"""


@pytest.mark.integration
@pytest.mark.timeout(150)
def test_the_dashboard_in_chromium_during_an_embedded_failsafe_flight(tmp_path: Path) -> None:
    if not (os.path.exists(CHROMIUM) and shutil.which(CHROMIUM)):
        pytest.skip(f"no {CHROMIUM} (Debian package chromium) to drive with Playwright")
    from playwright.sync_api import sync_playwright

    from sitl.scenario import load_scenario

    zport, wport = free_port(), free_port()
    prefix = f"web{os.getpid()}"
    scen = tmp_path / "cut.toml"
    scen.write_text((ROOT / "sitl/scenarios/failsafe_uwb_cut.toml").read_text()
                    .replace('name = "failsafe_uwb_cut"', 'name = "web_uwb_cut"')
                    .replace("duration_s = 40.0", "duration_s = 28.0").replace("t_s = 20.0", "t_s = 15.0"))
    # the cut at 15 s: the page has to show health OK before it, through Zenoh discovery and its 4 Hz poll, and a
    # lockstep flight runs 5x real time and more (the OK window is 2-3 s of wall time). The page records every health
    # text it shows from its first moment (an init script's MutationObserver), so the test does not have to poll the
    # DOM inside that window.
    # Lockstep, not the wall clock: a flight at --speed 2 on a loaded machine goes DEGRADED (its inputs late) first.
    anchors = _anchor_file(load_scenario(scen), tmp_path / "anchors.toml")
    cfg = tmp_path / "companion.toml"
    # the monitor listens and the flight connects: the flight's session is linked to it when it opens, before the
    # loop starts, so the page sees the flight from its first record. The other way round (the monitor connecting to
    # the flight's listener) the monitor's Zenoh connect retries backed off while the lockstep flight ran: in two CI
    # runs the page saw the vehicle first after the cut, health never OK
    cfg.write_text(f'[telemetry]\nprefix = "{prefix}"\nvehicle = "7"\nlisten = []\n'
                   f'connect = ["tcp/127.0.0.1:{zport}"]\n')
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    mon = subprocess.Popen([sys.executable, "-m", "companion.telemetry.monitor", "--web", "--port", str(wport),
                            "--listen", f"tcp/127.0.0.1:{zport}", "--prefix", prefix, "--anchors", str(anchors)],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    fly = None
    url = f"http://127.0.0.1:{wport}/"
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=["--no-sandbox"])
            try:
                _wait_http(url + "api/health", mon, 30)
                page = browser.new_page(viewport={"width": 1280, "height": 900})
                js_errors: list[str] = []
                page.on("pageerror", lambda exc: js_errors.append(str(exc)))
                page.add_init_script(_RECORD_HEALTH_JS)
                page.goto(url)  # the page is polling before the vehicle exists: it appears on the bus
                assert page.locator("#marker-7").count() == 0
                fly = subprocess.Popen([sys.executable, "-m", "launcher.cli", "fly", "--scenario", str(scen),
                                        "--config", str(cfg), "--no-plot", "-q", "--out", str(tmp_path / "out")],
                                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
                marker = page.locator("#marker-7")
                marker.wait_for(state="attached", timeout=60_000)
                first = (float(marker.get_attribute("data-x-m")), float(marker.get_attribute("data-y-m")),
                         marker.get_attribute("cx"))
                page.wait_for_function(
                    """([x, y]) => { const m = document.getElementById('marker-7');
                         return m && Math.hypot(+m.dataset.xM - x, +m.dataset.yM - y) > 0.005; }""",
                    arg=[first[0], first[1]], timeout=60_000)
                moved = (float(marker.get_attribute("data-x-m")), float(marker.get_attribute("data-y-m")))
                page.wait_for_function("() => window.__healthShown.includes('OK')", timeout=60_000)
                health_shown = page.evaluate("() => window.__healthShown")
                page.wait_for_selector("#vehicle-7 .timeline li.transition", timeout=90_000)
                entries = page.locator("#vehicle-7 .timeline li.transition").all_inner_texts()
                modes = [m.get_attribute("data-mode") for m in page.locator("#vehicle-7 .timeline li.transition").all()]
                shot = tmp_path / "dashboard.png"
                page.screenshot(path=str(shot), full_page=True)
                anchors_drawn = page.locator("#anchors rect.anchor").count()
                conn = page.inner_text("#conn")
            finally:
                browser.close()
    finally:
        for p in (fly, mon):
            if p is not None and p.poll() is None:
                p.kill() if p is fly else p.terminate()  # the flight's own outputs are not needed
        outs = [p.communicate(timeout=30)[0] if p is not None else "" for p in (fly, mon)]
    assert math.hypot(moved[0] - first[0], moved[1] - first[1]) > 0.005
    # OK before the cut, after nothing but the start-up states (the page may catch the estimator initialising)
    assert "OK" in health_shown and set(health_shown[:health_shown.index("OK")]) <= {"NO DATA", "INITIALISING"}, \
        health_shown
    assert modes and modes[0] == "EMERGENCY_HOVER", (entries, outs[0][-1500:])
    assert "POSITIONING_LOST" in entries[0]
    assert anchors_drawn == 5 and conn == "live"
    assert js_errors == []
    assert shot.read_bytes()[:4] == b"\x89PNG" and shot.stat().st_size > 10_000


@pytest.mark.integration
@pytest.mark.timeout(90)
async def test_the_server_shows_a_vehicle_that_comes_goes_and_comes_back(endpoint: str, prefix: str,
                                                                         consumer: object) -> None:
    """Over Zenoh: the dashboard's own server and subscriber, a publisher that opens, closes and opens again."""
    import asyncio
    import threading

    from companion.telemetry import TelemetryConfig, TelemetryPublisher, TelemetryRates
    from companion.telemetry.web.server import serve

    wport = free_port()
    ready: list[str] = []
    done = threading.Event()
    th = threading.Thread(target=serve, args=(consumer,), daemon=True,
                          kwargs={"prefix": prefix, "vehicles": None, "host": "127.0.0.1", "port": wport,
                                  "duration_s": 60.0, "on_ready": ready.append, "stop": done.is_set})
    th.start()
    api = f"http://127.0.0.1:{wport}/api/fleet"

    async def until(pred: object, timeout_s: float = 20.0) -> dict:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            try:
                doc = await asyncio.to_thread(_http_json, api)
                if pred(doc):  # type: ignore[operator]
                    return doc
            except OSError:
                pass
            await asyncio.sleep(0.1)
        raise AssertionError(f"not within {timeout_s} s: last {doc if 'doc' in locals() else None}")

    cfg = TelemetryConfig(prefix=prefix, vehicle="3", listen=(endpoint,), rates=TelemetryRates(state_hz=0.0))

    async def fly_a_bit(x_m: float) -> dict:
        async with TelemetryPublisher(cfg) as tel:
            for k in range(200):
                tel.publish_state(StateRecord(time_us=10_000 * k, position_m=(x_m, 0.0, 1.0),
                                              velocity_m_s=(0.0, 0.0, 0.0), q_wxyz=(1.0, 0.0, 0.0, 0.0)))
                await asyncio.sleep(0.01)
                if k > 20 and k % 10 == 0:
                    doc = await asyncio.to_thread(_http_json, api)
                    v = doc["vehicles"].get("3")
                    if v and v["alive"] and v["state"] and v["state"]["position_m"][0] == x_m:
                        return doc
        raise AssertionError("the vehicle never showed up alive at its position")

    await until(lambda d: d["vehicles"] == {}, 20.0)  # the server is up, nobody there yet
    first = (await fly_a_bit(1.0))["vehicles"]["3"]
    assert ready == [f"http://127.0.0.1:{wport}/"]
    assert first["appeared"] == 1
    gone = (await until(lambda d: d["vehicles"]["3"]["alive"] is False))["vehicles"]["3"]
    assert gone["disappeared"] == 1
    back = (await fly_a_bit(2.0))["vehicles"]["3"]
    done.set()
    await asyncio.to_thread(th.join, 10.0)
    assert not th.is_alive()  # the server stopped and closed its subscriber
    assert (back["alive"], back["appeared"], back["disappeared"]) == (True, 2, 1)
    assert back["state"]["position_m"][0] == 2.0
