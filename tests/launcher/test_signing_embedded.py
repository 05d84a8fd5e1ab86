"""The companion flies a hover in embedded lockstep with MAVLink 2 signing required on the vehicle: the
companion signs with the key of its configuration file, the vehicle refuses every unsigned frame, and nothing
unsigned or badly signed is seen on either side. The hover is the pytest plugin's ``uwb_companion`` fixture
(the embedded SITL + companion; its teardown checks that no thread is left)."""

from __future__ import annotations

from typing import Any

import pytest

from companion.runtime.config import CompanionConfig, LinkSettings, RuntimeConfig
from launcher.embedded import embedded_scenario, fly_embedded, runtime_config_for

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

KEY = bytes(range(7, 39))


@pytest.mark.uwb_scenario("hover", seed=3, overrides={"px4": {"signing_key_hex": KEY.hex()}})
def test_the_companion_hovers_with_signing_required_on_the_vehicle(uwb_companion, tmp_path) -> None:
    key = tmp_path / "companion.key"
    key.write_text(KEY.hex() + "\n")
    key.chmod(0o600)
    seen: dict[str, Any] = {}

    def on_step(sitl: Any) -> None:
        seen["sitl"] = sitl

    flight = uwb_companion.fly(hover_s=3.0, on_sitl_step=on_step,
                               config=RuntimeConfig(companion=CompanionConfig(telemetry=False),
                                                    link=LinkSettings(signing_key_file=str(key))))
    res = flight.result
    assert res.report.outcome is not None and res.report.outcome.phase == "landed", res.report.outcome
    ep = seen["sitl"].endpoint
    assert ep.signing is not None and ep.signing.secret_key == KEY
    rep = ep.signing_report()["onboard"]
    # every companion frame arrived signed: > 50 Hz ODOMETRY + setpoints over the whole flight
    assert rep["signed"] > 1000 and rep["unsigned_rejected"] == 0 and rep["bad_signature"] == 0, rep
    rejected = res.report.counts.get("link_rejected", {})
    assert "unsigned_rejected" not in rejected and "bad_signature" not in rejected, rejected
    print(f"signed frames at the vehicle: {rep['signed']}, sim {res.sim_s:.1f} s in {res.wall_s:.1f} s wall")


def test_the_companion_refuses_a_group_readable_key_with_one_line(tmp_path) -> None:
    key = tmp_path / "companion.key"
    key.write_text(KEY.hex())
    key.chmod(0o640)
    sc = embedded_scenario("hover", seed=3, overrides={"px4": {"signing_key_hex": KEY.hex()}})
    cfg = runtime_config_for(sc, RuntimeConfig(companion=CompanionConfig(telemetry=False),
                                               link=LinkSettings(signing_key_file=str(key))), hover_s=1.0)
    with pytest.raises(ValueError, match=r"signing key file .*companion.key: mode 0640 lets other users read it"):
        fly_embedded(sc, cfg, max_sim_s=5.0)
