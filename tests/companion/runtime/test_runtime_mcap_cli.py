"""``uwb-companion fly --log-format``: the option's values and what each writes (the output writer of the CLI on a
small recorded log; the whole flight is covered by test_runtime_mcap.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.runtime.flightlog import FlightRecorder, load_log
from launcher.cli import _write_outputs, build_parser


def _recorder() -> FlightRecorder:
    r = FlightRecorder()
    for k in range(50):
        t = 20_000 * k
        r.estimate(t, (0.0, 0.0, 1.5 + 1e-3 * k), (0, 0, 0), (1, 0, 0, 0), (1e-4,) * 9, 0x103, 2, t + 1)
        r.setpoint(t, (0, 0, 1.5), (0, 0, 0), (0, 0, 0), 0.0, 0)
        r.truth(t, (0.0, 0.0, 1.5), (0, 0, 0), (1, 0, 0, 0))
        r.health(t, True, 6, 1.0)
    r.vehicle(0, 393216, True, 2, 1, (0.0, 0.0, 1.5))
    r.event(40_000, "flight", 6, "take-off")
    r.meta["legs"] = [{"name": "hover", "kind": "pattern", "start_us": 0, "duration_us": 1_000_000, "flown": True}]
    return r


def test_the_option_defaults_to_npz_and_refuses_others(capsys: pytest.CaptureFixture[str]) -> None:
    ap = build_parser()
    assert ap.parse_args(["fly"]).log_format == "npz"
    assert ap.parse_args(["fly", "--log-format", "both"]).log_format == "both"
    with pytest.raises(SystemExit) as exc:
        ap.parse_args(["fly", "--log-format", "bag"])
    assert exc.value.code == 2 and "invalid choice: 'bag'" in capsys.readouterr().err


@pytest.mark.parametrize(("fmt", "files"), [("npz", {"a.npz"}), ("mcap", {"a.mcap"}), ("both", {"a.npz", "a.mcap"})])
def test_each_format_writes_its_files_and_the_summary(fmt: str, files: set[str], tmp_path: Path) -> None:
    path, png, js, summary = _write_outputs(_recorder(), tmp_path, "a", False, {}, fmt)
    assert {p.name for p in tmp_path.iterdir() if p.suffix in (".npz", ".mcap")} == files
    assert path.suffix == (".mcap" if fmt == "mcap" else ".npz") and png is None and js.exists()
    logs = [load_log(tmp_path / f) for f in sorted(files)]
    assert all(np.array_equal(lg.est_pos_m, logs[0].est_pos_m) and lg.meta == logs[0].meta for lg in logs)
    assert logs[0].est_pos_m.shape == (50, 3) and logs[0].events[0]["text"] == "take-off"
