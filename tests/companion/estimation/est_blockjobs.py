"""Shared by the block-path tests (`test_est_block`, `tests/firmware_port/test_fw_block.py`): one synthetic
rectangle flight with what makes a block path leave its fast path, flown block by block or sample by sample."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from est_synthetic import SynthConfig, simulate


def flight(seed: int) -> dict:
    """16 s of a synthetic rectangle (seed ``seed``) with gated outliers, a 2 s all-gated range burst (the
    innovation-fail reset), a 30 ms IMU gap, a NaN sample and a repeated stamp."""
    data = simulate(SynthConfig(kind="rectangle", duration_s=16.0, seed=seed, outliers=[(7.0, 8.0, 3.0, 0)]))
    t = data["imu_t_us"].astype(np.int64).copy()
    g = data["imu_gyro_rad_s"].copy()
    a = data["imu_accel_m_s2"].copy()
    ut = data["uwb_t_us"]
    r = data["uwb_range_m"].copy()
    r[(ut >= 9_000_000) & (ut < 11_000_000)] += 5.0          # every range gated for 2 s: innovation-fail reset
    keep = np.ones(t.size, dtype=bool)
    keep[12_000:12_030] = False                              # a 30 ms IMU gap in flight: sub-stepped prediction
    a[12_500] = np.nan                                       # a non-finite sample: rejected
    t[13_000] = t[12_999]                                    # a repeated time stamp: rejected (out of order)
    return {"t": t[keep], "g": g[keep], "a": a[keep], "esc_k": np.flatnonzero(keep),
            "esc": data["esc_omega_rad_s"], "ut": ut.tolist(), "ua": data["uwb_anchor"].tolist(),
            "ur": r.tolist(), "anchors": data["anchors_pos_m"]}


def fly(make: Callable[[], Any], d: dict, sizes: list[int], block: bool, landed: dict[int, bool | None] | None = None
        ) -> tuple[Any, list, list]:
    """The flight through ``make()`` in blocks of ``sizes``: `push_imu_block` per block (``block``) or `push_esc`
    and `push_imu` per sample; the ranges of a block pushed before it. (estimator, state after each block,
    (rejected IMU, rejected ESC) per block). ``landed``: `set_landed` values before the block at those sample
    indices."""
    est = make()
    t, g, a = d["t"], d["g"], d["a"]
    n = t.size
    j = 0
    states, results = [], []
    b0 = 0
    for size in sizes:
        b1 = min(n, b0 + size)
        if b0 >= b1:
            break
        for k_set, value in (landed or {}).items():
            if b0 <= k_set < b1:
                est.set_landed(value)
        while j < len(d["ut"]) and d["ut"][j] <= t[b1 - 1]:   # the ranges received before the block
            est.push_range(d["ut"][j], d["ua"][j], d["ur"][j], 0.025)
            j += 1
        # ESC speeds at 100 Hz of the original sample numbering, pushed before their sample
        ev = [(k - b0, int(t[k]), d["esc"][d["esc_k"][k]]) for k in range(b0, b1) if d["esc_k"][k] % 10 == 0]
        if block:
            results.append(tuple(est.push_imu_block(t[b0:b1], g[b0:b1], a[b0:b1], ev)))
        else:
            bad_imu = bad_esc = 0
            it = iter(ev)
            nxt = next(it, None)
            for k in range(b0, b1):
                while nxt is not None and nxt[0] <= k - b0:
                    bad_esc += not est.push_esc(nxt[1], nxt[2])
                    nxt = next(it, None)
                bad_imu += not est.push_imu(int(t[k]), g[k], a[k])
            results.append((bad_imu, bad_esc))
        st = est.state
        states.append(None if st is None else (est.t_us, est.phase, st.x.copy(), st.P.copy(), st.q_ref.copy()))
        b0 = b1
    return est, states, results


def same_states(s1: list, s2: list) -> None:
    """The states after every block are equal to the last bit (`np.array_equal`)."""
    assert len(s1) == len(s2)
    for i, (u, v) in enumerate(zip(s1, s2, strict=True)):
        assert (u is None) == (v is None), f"block {i}"
        if u is not None:
            assert u[0:2] == v[0:2], f"block {i}"
            for p, q in zip(u[2:], v[2:], strict=True):
                assert np.array_equal(p, q), f"block {i}: the state differs"
