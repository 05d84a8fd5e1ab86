"""C motion-primitive port on a replayed planner log: every batch the [P1] ball-catching planner evaluates.

A seeded throw is caught with the planner in closed loop on a vehicle that tracks its reference exactly (as
tests/companion/trajectory/test_trajectory_catching.py flies it). Every call of the sampler's
``generate_batch`` (catch candidates and stopping primitives, each in its candidate frame with its own gravity)
is recorded, then replayed through the C port's batch entry point (`firmware_port.mp_backend.evaluate_batch`,
float32): whether a candidate is input feasible (what the planner selects on) agrees with the Python reference
except on counted near-boundary cases (the Python verdict itself flips to the C one when a limit or dtau moves
by a relative 1e-4), and the costs agree within float32 tolerance. The planner's candidates end on the thrust
limits by construction (the [P1] §9 end thrusts include f_min and f_max), so near-boundary cases are common
here (measured: 1 587 of 45 296, all explained). Which limit an infeasible candidate is reported against (high
or low thrust) is not compared: it depends on which section the recursion tests first.
"""

from __future__ import annotations

import numpy as np
import pytest

from companion.trajectory import InputLimits, check_input_feasibility, check_input_feasibility_batch
from companion.trajectory import sampler as sampler_mod
from companion.trajectory.catching import BallModel, CatchConfig, CatchPlanner, random_throw
from firmware_port import mp_backend as M

G = np.array([0.0, 0.0, -9.81])
REL = 1e-4


def _record_catch(seed: int, cfg: CatchConfig) -> tuple[list[dict[str, np.ndarray]], float]:
    calls: list[dict[str, np.ndarray]] = []
    real = sampler_mod.generate_batch

    def recording(p0, v0, a0, duration_s, *, pf=None, vf=None, af=None, gravity=G):  # noqa: ANN001, ANN202
        batch = real(p0, v0, a0, duration_s, pf=pf, vf=vf, af=af, gravity=gravity)
        n = len(np.atleast_1d(duration_s))
        b3 = (lambda x: np.broadcast_to(np.asarray(x, dtype=np.float64), (n, 3)).copy())  # noqa: E731
        calls.append({"p0": b3(p0), "v0": b3(v0), "a0": b3(a0), "T": np.asarray(duration_s, dtype=np.float64).copy(),
                      "pf": b3(pf), "vf": b3(vf), "af": b3(af), "g": b3(gravity), "batch": batch})
        return batch

    ball = BallModel()
    hover = np.array([0.0, 0.0, 2.5])
    th = random_throw(np.random.default_rng(seed), hover + [0.0, 0.0, cfg.net_offset_m])
    planner = CatchPlanner(cfg, ball)
    p, v, a = hover.copy(), np.zeros(3), np.zeros(3)
    bp, bv = np.array(th.position_m), np.array(th.velocity_m_s)
    t = 0.0
    mp = pytest.MonkeyPatch()
    mp.setattr(sampler_mod, "generate_batch", recording)
    try:
        while bp[2] > 0.3 and t < 3.0:
            plan = planner.plan(t, p, v, a, bp, bv)
            for _ in range(20):
                t += 0.001
                bp, bv = ball.step(bp, bv, 0.001)
                if plan is not None:
                    p, v, a = plan.reference(t)
    finally:
        mp.undo()
    return calls, float(planner.primitives_evaluated)


@pytest.fixture(scope="module")
def replay() -> dict[str, object]:
    cfg = CatchConfig(max_catch_times=5, n_thrusts=3)
    calls, evaluated = _record_catch(7, cfg)
    n_total = n_differ = n_explained = 0
    cost_err = 0.0
    for c in calls:
        # one row per candidate: the C batch takes one gravity vector, so group by the candidate frame's gravity
        py = check_input_feasibility_batch(c["batch"], cfg.limits)
        g_rows = np.round(c["g"], 12)
        for g in np.unique(g_rows, axis=0):
            sel = np.flatnonzero(np.all(g_rows == g, axis=1))
            verdict, _ok, cost = M.evaluate_batch(c["p0"][sel], c["v0"][sel], c["a0"][sel], c["T"][sel], cfg.limits,
                                                  pf=c["pf"][sel], vf=c["vf"][sel], af=c["af"][sel], gravity=g)
            n_total += sel.size
            py_cost = c["batch"].cost[sel]
            cost_err = max(cost_err, float(np.max(np.abs(cost.astype(np.float64) - py_cost) / (1.0 + py_cost))))
            for k in np.flatnonzero((verdict == 0) != (py[sel] == 0)):   # 0: InputFeasibility.FEASIBLE
                n_differ += 1
                prim = c["batch"].primitive(int(sel[k]))
                lim = cfg.limits
                seen = set()
                for s in (1.0 - REL, 1.0 + REL):
                    for lim2, dtau in ((InputLimits(lim.f_min_m_s2 * s, lim.f_max_m_s2, lim.w_max_rad_s), 0.02),
                                       (InputLimits(lim.f_min_m_s2, lim.f_max_m_s2 * s, lim.w_max_rad_s), 0.02),
                                       (InputLimits(lim.f_min_m_s2, lim.f_max_m_s2, lim.w_max_rad_s * s), 0.02),
                                       (lim, 0.02 * s)):
                        seen.add(int(check_input_feasibility(prim, lim2, dtau_s=dtau)) == 0)
                n_explained += bool(verdict[k] == 0) in seen
    return {"calls": len(calls), "n": n_total, "evaluated": evaluated, "differ": n_differ,
            "explained": n_explained, "cost_err": cost_err}


def test_every_recorded_planner_batch_replays_through_the_c_port(replay) -> None:
    print(f"replayed {replay['calls']} batches, {replay['n']} primitives; feasibility differing {replay['differ']} "
          f"({replay['explained']} near the boundary); max relative cost error {replay['cost_err']:.2e}")
    assert replay["calls"] > 10 and replay["n"] > 10_000       # a real planner log: many cycles, many candidates
    assert replay["n"] == replay["evaluated"]                  # every primitive the planner evaluated was replayed
    assert replay["explained"] == replay["differ"]             # every difference is a near-boundary case
    assert replay["differ"] <= replay["n"] // 20              # rare even on this at-the-limit log (measured 3.5 %)
    assert replay["cost_err"] < 1e-3
