"""The embedded closed loop over the typed in-process link gives the same flight as over MAVLink bytes: the same
seed flown in both pipe modes writes a byte-identical companion flight log, with the same link counters."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.runtime.config import CompanionConfig, RuntimeConfig
from companion.runtime.flightlog import FlightRecorder, load_log
from launcher.embedded import embedded_scenario, fly_embedded, runtime_config_for

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]


def _fly(mode: str, tmp_path: Path) -> tuple[Path, object]:
    sc = embedded_scenario("hover", seed=5, duration_s=200.0)
    cfg = runtime_config_for(sc, RuntimeConfig(companion=CompanionConfig(telemetry=False)), hover_s=3.0)
    rec = FlightRecorder()
    res = fly_embedded(sc, cfg, recorder=rec, link_mode=mode)
    return rec.save(tmp_path / f"{mode}.npz"), res


def test_the_same_seed_flies_the_same_hover_over_typed_frames_and_over_bytes(tmp_path: Path) -> None:
    path_b, res_b = _fly("bytes", tmp_path)
    path_t, res_t = _fly("typed", tmp_path)
    assert res_t.sitl.endpoint.typed_links == {"onboard"} and res_b.sitl.endpoint.typed_links == frozenset()
    for res in (res_b, res_t):
        assert res.report.outcome is not None and res.report.outcome.phase == "landed", res.report.outcome
        assert 20.0 <= res.sim_s <= 40.0, res.sim_s  # take-off, 3 s hover, landing
    assert path_t.read_bytes() == path_b.read_bytes()  # bit-identical: every sample, estimate and event
    log = load_log(path_t)
    assert log.est_t_us.size > 1000 and np.isfinite(log.est_pos_m).all()
    assert np.ptp(log.truth_pos_m[:, 2]) > 0.5  # it did take off
    link_b, link_t = (r.companion.link.core.stats for r in (res_b, res_t))  # type: ignore[attr-defined]
    assert link_t.by_msgid == link_b.by_msgid and link_t.dropped == link_b.dropped
    assert link_t.rx_bytes == link_b.rx_bytes and link_t.parser.frames == link_b.parser.frames > 20_000
    assert res_t.report.counts.get("link_rejected", {}) == res_b.report.counts.get("link_rejected", {}) == {}
