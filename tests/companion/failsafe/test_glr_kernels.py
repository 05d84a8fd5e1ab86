"""The GLR propeller-loss detector's compiled per-sample path (`companion.failsafe._glr_kernels`) takes the same
decisions as the per-sample numpy oracle (`glr_reference.ReferenceGlrDetector`) with the same statistic Λ (to
1e-9 relative) on a replayed closed-loop flight: the detector inputs recorded by the runtime in a flight at the P6
IMU noise from 1 m (the ``failsafe_e2e`` fixture: 2.2 s of fault-free flight, then rotor 3 lost), once with the
gain window that decides the loss (min_gain 0.2: rotor 3, 8 ms after it) and once with the one that rejects it
(0.3: nothing decided), and on the fault-free part alone. The interpreted source (``NUMBA_DISABLE_JIT=1``, the
fallback without numba) gives the same statistics as the compiled kernels."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from glr_reference import ReferenceGlrDetector

from companion.failsafe import _glr_kernels
from companion.failsafe.propeller_loss import GlrPropellerLossDetector

FIXTURE = Path(__file__).resolve().parents[1] / "failsafe_e2e" / "data" / "glr_loss_seed9573_rotor3.npz"
REL_TOL = 1e-9
ROOT = Path(__file__).resolve().parents[3]


@cache
def _inputs() -> tuple[Any, ...]:
    from launcher.embedded import embedded_scenario, failsafe_config_for

    d = np.load(FIXTURE)
    cfg = failsafe_config_for(embedded_scenario(str(d["kind"]), seed=1))
    t = d["t_us"]
    rows = []
    for i in range(t.size):
        dt = (int(t[i]) - int(t[i - 1])) * 1e-6 if i else 1e-3
        esc = d["esc_rad_s"][i].astype(float)
        rows.append((d["gyro_rad_s"][i].astype(float), d["accel_m_s2"][i].astype(float),
                     d["cmd_rad_s"][i].astype(float), dt, None if np.isnan(esc).any() else esc, bool(d["airborne"][i])))
    return cfg, rows, t, int(d["fail_us"]), int(d["rotor"])


def _replay(kind: str, min_gain: float, stop: int | None = None) -> dict[str, Any]:
    """The runtime's detector (as `FailsafeTask.attach` builds it) or the oracle, on the fixture's inputs."""
    cfg, rows, t, _, _ = _inputs()
    gp = replace(cfg.glr, gyro_sigma_rad_s=tuple(map(float, cfg.imu_gyro_noise_rad_s)),
                 accel_sigma_m_s2=tuple(map(float, cfg.imu_accel_noise_m_s2)), design_rate_hz=1000.0,
                 min_gain=float(min_gain))
    det = (GlrPropellerLossDetector if kind == "compiled" else ReferenceGlrDetector)(cfg.airframe, gp, cfg.detector)
    lam, best, det_at, resid = [], [], [], []
    for i, (g, a, c, dt, esc, air) in enumerate(rows[:stop]):
        out = det.step(g, a, c, dt, esc_speed_rad_s=esc, airborne=air)
        lam.append(out.statistic)
        best.append(out.best_candidate)
        resid.append(out.signature_N_m)
        if out.detected_now:
            det_at.append((int(t[i]), out.detected_now, out.source, out.match_ratio))
    return {"lam": np.array(lam), "best": best, "detections": det_at, "resid": np.array(resid),
            "failed": det.failed, "threshold": det.threshold}


def _same(a: dict[str, Any], b: dict[str, Any]) -> float:
    """Asserts the same decisions, Λ to REL_TOL; returns the largest relative Λ difference where Λ > 0."""
    assert [d[:3] for d in a["detections"]] == [d[:3] for d in b["detections"]]
    for da, db in zip(a["detections"], b["detections"], strict=True):
        assert da[3] == pytest.approx(db[3], rel=REL_TOL)
    assert a["failed"] == b["failed"]
    la, lb = a["lam"], b["lam"]
    assert np.array_equal(la > 0, lb > 0)
    pos = lb > 0
    assert [x for x, p in zip(a["best"], pos, strict=True) if p] == [x for x, p in zip(b["best"], pos, strict=True) if p]
    rel = float(np.max(np.abs(la - lb)[pos] / lb[pos], initial=0.0))
    assert rel < REL_TOL
    np.testing.assert_allclose(a["resid"], b["resid"], rtol=REL_TOL, atol=1e-12)
    return rel


def test_the_compiled_path_decides_the_recorded_loss_at_the_same_sample_with_the_same_statistic() -> None:
    _, _, _, fail_us, rotor = _inputs()
    new, ref = _replay("compiled", 0.2), _replay("reference", 0.2)
    _same(new, ref)
    (t_us, rotors, source, _), = new["detections"]  # the fixture names the rotor 1-based
    assert rotors == frozenset({rotor - 1}) and source == "imu" and 0 < t_us - fail_us <= 10_000  # 8 ms in the fixture
    assert float(np.max(new["lam"])) > new["threshold"]


def test_the_compiled_path_rejects_the_same_crossing_with_the_narrower_gain_window() -> None:
    new, ref = _replay("compiled", 0.3), _replay("reference", 0.3)
    _same(new, ref)
    assert new["detections"] == [] and new["failed"] == frozenset()
    assert float(np.max(new["lam"])) > new["threshold"]  # Λ crossed h: the gain window alone rejected it


def test_the_fault_free_flight_gives_the_same_statistic_and_no_decision() -> None:
    cfg, _, t, fail_us, _ = _inputs()
    stop = int(np.searchsorted(t, fail_us))
    new, ref = _replay("compiled", cfg.glr.min_gain, stop), _replay("reference", cfg.glr.min_gain, stop)
    _same(new, ref)
    assert new["detections"] == [] and 0.0 < float(np.max(new["lam"])) < new["threshold"]
    assert stop > 2000  # over 2 s of airborne samples: the test ran (rearm 2 s) and wrapped its onset buffer


_CHILD = """
import json, sys
sys.path.insert(0, {tests!r})
import numpy as np
from test_glr_kernels import _replay
from companion.failsafe import _glr_kernels
r = _replay("compiled", 0.2, 600)
print(json.dumps({{"backend": _glr_kernels.BACKEND, "lam": r["lam"].tolist()}}))
"""


def test_the_interpreted_source_gives_the_compiled_statistics() -> None:
    # the fallback without numba runs the same source as plain Python (NUMBA_DISABLE_JIT=1 makes njit a no-op)
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    code = _CHILD.format(tests=str(Path(__file__).resolve().parent))
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT,
                         timeout=300, check=True)
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert _glr_kernels.BACKEND is not None and _glr_kernels.BACKEND.startswith("numba")
    lam = _replay("compiled", 0.2, 600)["lam"]
    np.testing.assert_array_equal(np.array(got["lam"]), lam)  # same operations: bit-identical


def test_bad_command_length_is_a_clear_error() -> None:
    cfg, rows, _, _, _ = _inputs()
    det = GlrPropellerLossDetector(cfg.airframe)
    with pytest.raises(ValueError, match="cmd needs 4 values"):
        det.advance(0.0, 0.0, 0.0, 9.8, [1.0, 2.0, 3.0], 1e-3)
