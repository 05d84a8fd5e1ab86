"""Ball catching in closed loop with the emulated PX4 ([P1] §9): a seeded throw, the companion's per-cycle
catch planner (`companion.trajectory.catching`), the vehicle flying the plan in OFFBOARD.

The companion runtime plans its legs ahead and offers no hook to replan every control cycle, so this module
runs its own trajectory-following loop over the vehicle's MAVLink links, in lockstep: the real `SitlInstance`
(physics, sensors, PX4-like flight stack, MAVLink endpoint) on in-memory pipes, pymavlink on the other end
(`sitl.lockstep_gcs.LockstepGcs`):

1. arm, take off to Hold, stream the hold point and switch to OFFBOARD;
2. release the ball (seeded `random_throw`: a random thrower position and a random release velocity aimed
   near the vehicle), simulated beside the vehicle at the physics rate (point mass, optional quadratic drag);
3. every control cycle (50 Hz, as in the thesis) read the vehicle's own estimate (LOCAL_POSITION_NED, the
   latest received), observe the ball (motion capture: its simulated position and velocity), replan with
   `CatchPlanner.plan` (the acceleration of the state is the last reference's), and send the plan's
   position, velocity and acceleration as SET_POSITION_TARGET_LOCAL_NED;
4. the verdict comes from the simulated truth: the net centre (0.18 m along the true thrust axis) against
   the ball; caught if the closest approach is within the net radius before the ball reaches the floor.

The GPS of the scenario is set to an RTK-grade noise (1 cm) in place of the thesis' motion capture, and
PX4's vertical velocity limits are raised (MPC_Z_VEL_MAX_DN / _UP) so that the controller does not clip the
plan's feed-forward; the planner's input limits keep the plan within the tilt limit (MPC_TILTMAX_AIR).

``python -m launcher.ball_catch --seed 3 --plot catch.png`` flies one throw; ``--throws 50`` a study
(bench/bench_ball_catch.py prints the catch rate and plots the miss distances).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mav

from companion.trajectory.catching import (
    BallModel,
    CatchConfig,
    CatchPlanner,
    Throw,
    closest_approach,
    net_centre,
    random_throw,
)
from sitl.lockstep_gcs import LockstepGcs
from sitl.runner import SitlInstance
from sitl.scenario import load_scenario
from uwbproto.frames import enu_to_ned, ned_xyz_to_enu
from uwbproto.px4 import px4_custom_mode

__all__ = ["CatchResult", "fly_catch", "catch_study", "main", "VEHICLE_PARAMS", "SCENARIO_OVERRIDES",
           "SETPOINT_LEAD_S"]

#: PX4 parameters of the catching vehicle: vertical velocity limits above the plan's (the defaults 1.5 / 3 m/s
#: would clip the feed-forward of a catch that drops or climbs faster)
VEHICLE_PARAMS: dict[str, float] = {"MPC_Z_VEL_MAX_DN": 4.0, "MPC_Z_VEL_MAX_UP": 4.0}
#: the scenario's GPS at RTK-grade noise (the thesis flew under motion capture)
SCENARIO_OVERRIDES: dict[str, Any] = {"gps": {"horizontal_noise_m": 0.01, "vertical_noise_m": 0.01,
                                              "velocity_noise_m_s": 0.02}}
#: the setpoint sent is the reference this far ahead: it is held for one 20 ms cycle (10 ms late on average),
#: reaches the flight stack up to one 4 ms lockstep block later and is tracked by the 50 Hz position loop and
#: the attitude loop behind it. Measured on seeds 2 and 7: miss distances 14.8 / 15.6 cm without a lead,
#: 3.5 / 2.5 cm at 30 ms, 5.4 / 8.5 cm at 60 ms.
SETPOINT_LEAD_S = 0.03
_SETPOINT_MASK = 0b0000_1100_0000_0000  # position, velocity and acceleration; yaw and yaw rate ignored
_G = np.array([0.0, 0.0, -9.81])


@dataclass
class CatchResult:
    """One flown throw."""

    seed: int
    caught: bool
    miss_distance_m: float  #: closest approach of the ball's centre to the net centre (truth), m
    closest_s: float  #: time of the closest approach after the release, s
    throw: Throw
    cycles: int
    cycles_without_candidate: int
    primitives_evaluated: int
    crashed: bool
    cpu_s: float
    t_s: np.ndarray = field(repr=False, default_factory=lambda: np.empty(0))
    ball_m: np.ndarray = field(repr=False, default_factory=lambda: np.empty((0, 3)))
    net_m: np.ndarray = field(repr=False, default_factory=lambda: np.empty((0, 3)))
    vehicle_m: np.ndarray = field(repr=False, default_factory=lambda: np.empty((0, 3)))

    def summary(self) -> str:
        verdict = "CAUGHT" if self.caught else "MISSED"
        return (f"seed {self.seed}: {verdict}, miss distance {self.miss_distance_m * 100:.1f} cm at "
                f"{self.closest_s:.2f} s after release; {self.cycles} cycles "
                f"({self.cycles_without_candidate} without a candidate), "
                f"{self.primitives_evaluated:,} primitives evaluated; {self.cpu_s:.1f} s CPU"
                + ("; CRASHED" if self.crashed else ""))


_OFFBOARD = px4_custom_mode(6)


def _local_state(gcs: LockstepGcs) -> tuple[np.ndarray, np.ndarray] | None:
    lp = gcs.latest("LOCAL_POSITION_NED")
    if lp is None:
        return None
    return np.array(ned_xyz_to_enu(lp.x, lp.y, lp.z)), np.array(ned_xyz_to_enu(lp.vx, lp.vy, lp.vz))


def _send_setpoint(gcs: LockstepGcs, p: np.ndarray, v: np.ndarray, a: np.ndarray) -> None:
    pn, vn, an = enu_to_ned(p), enu_to_ned(v), enu_to_ned(a)
    gcs.send(mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, _SETPOINT_MASK, *pn, *vn, *an, 0.0, 0.0), "onboard")


def _body_z(q_wxyz: Any) -> np.ndarray:
    w, x, y, z = (float(c) for c in q_wxyz)
    return np.array([2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)])


def fly_catch(seed: int, *, drag_per_m: float = 0.0, config: CatchConfig | None = None,
              scenario: str = "sitl_default", keep_tracks: bool = False, replan_from: str = "reference",
              lead_s: float = SETPOINT_LEAD_S) -> CatchResult:
    """Fly one seeded throw in closed loop; the verdict from the simulated truth.

    ``replan_from``: "reference" replans each cycle from the state of the reference being tracked (PX4's
    position loop closes the loop on the vehicle's estimate; replanning absorbs the ball's new observation),
    "estimate" from the vehicle's estimate (the thesis' implicit feedback law). ``lead_s``: the setpoint sent is
    the reference this much ahead (the position loop's lag)."""
    if replan_from not in ("reference", "estimate"):
        raise ValueError(f"replan_from must be 'reference' or 'estimate', got {replan_from!r}")
    cpu0 = time.process_time()
    cfg = config or CatchConfig()
    ball_model = BallModel(drag_per_m=drag_per_m)
    sc = load_scenario(scenario, {**SCENARIO_OVERRIDES, "seed": int(seed)})
    # the lockstep links, keeping only the latest message of each type (a catch reads nothing else)
    gcs = LockstepGcs(SitlInstance(sc, param_overrides=VEHICLE_PARAMS), keep_log=False)
    origin = np.asarray(sc.initial_position_m, dtype=np.float64)  # the local frame's origin in the world
    gcs.fly_to_hold(observed=True)  # on what the links report, as a GCS sees it
    gcs.run(1.0)
    st = _local_state(gcs)
    if st is None:
        raise RuntimeError("no LOCAL_POSITION_NED from the vehicle")
    hold = st[0].copy()
    zero = np.zeros(3)
    for _ in range(10):  # the stream must be current before the switch (PX4)
        _send_setpoint(gcs, hold, zero, zero)
        gcs.run(0.02)
    gcs.command(mav.MAV_CMD_DO_SET_MODE, 1, 6, 0)  # OFFBOARD
    for _ in range(50):
        _send_setpoint(gcs, hold, zero, zero)
        gcs.run(0.02)
    if gcs.custom_mode() != _OFFBOARD:
        raise RuntimeError("the vehicle did not enter OFFBOARD")
    rng = np.random.default_rng(seed)
    throw = random_throw(rng, hold + origin + np.array([0.0, 0.0, cfg.net_offset_m]))
    ball = {"p": np.array(throw.position_m) - origin, "v": np.array(throw.velocity_m_s), "t": 0.0}
    rows_t: list[float] = []
    rows_b: list[np.ndarray] = []
    rows_n: list[np.ndarray] = []
    rows_v: list[np.ndarray] = []
    dt = gcs.instance.vehicle.dt_us * 1e-6
    landed = [False]

    def hook(inst: SitlInstance) -> None:
        if landed[0]:
            return
        ball["p"], ball["v"] = ball_model.step(ball["p"], ball["v"], dt)
        ball["t"] += dt
        p, _v, q, _w, _a = inst.vehicle.quad.kinematics()
        pl = np.asarray(p) - origin
        rows_t.append(ball["t"])
        rows_b.append(ball["p"].copy())
        rows_n.append(net_centre(pl, _body_z(q), cfg.net_offset_m))
        rows_v.append(pl)
        if ball["p"][2] < 0.0:
            landed[0] = True

    planner = CatchPlanner(cfg, ball_model)
    t_plan0 = gcs.now_us
    gcs.step_hooks.append(hook)
    ref = (hold, zero, zero)
    period = cfg.controller_period_s
    while not landed[0] and ball["t"] < 4.0:
        t = (gcs.now_us - t_plan0) * 1e-6
        st = _local_state(gcs)
        if st is not None:
            # the reference at this instant (the state of the plan being tracked); its acceleration is the
            # initial acceleration of the replanned primitive (the estimate carries none)
            ref_now = planner.plan_.reference(t) if planner.plan_ is not None else (hold, zero, zero)
            p0, v0 = (st[0], st[1]) if replan_from == "estimate" or planner.plan_ is None else ref_now[:2]
            plan = planner.plan(t, p0, v0, ref_now[2], ball["p"], ball["v"])
            if plan is not None:
                ref = plan.reference(t + lead_s)
        _send_setpoint(gcs, *ref)
        gcs.run(period)
    # the stop primitive and a short hold after the ball is down (the vehicle must come to rest, not crash)
    for _ in range(round(1.0 / period)):
        t = (gcs.now_us - t_plan0) * 1e-6
        plan = planner.plan_
        if plan is not None:
            ref = plan.reference(t + lead_s)
        _send_setpoint(gcs, *ref)
        gcs.run(period)
    B, N = np.array(rows_b), np.array(rows_n)
    d, i = closest_approach(B, N)
    crashed = any(e.kind == "crash" for e in gcs.instance.vehicle.events)
    res = CatchResult(int(seed), bool(d <= cfg.net_radius_m and not crashed), d, rows_t[i], throw,
                      planner.cycles, planner.cycles_without_candidate, planner.primitives_evaluated, crashed,
                      time.process_time() - cpu0)
    if keep_tracks:
        res.t_s, res.ball_m, res.net_m, res.vehicle_m = np.array(rows_t), B, N, np.array(rows_v)
    return res


def plot_catch(res: CatchResult, path: str) -> None:
    """Top and side views of the ball and the net centre, the closest approach marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    i = int(np.argmin(np.linalg.norm(res.ball_m - res.net_m, axis=1)))
    for ax, (a, b, la, lb) in zip(axes, ((0, 1, "x east, m", "y north, m"), (0, 2, "x east, m", "z up, m")),
                                  strict=True):
        ax.plot(res.ball_m[:, a], res.ball_m[:, b], "-.", label="ball")
        ax.plot(res.net_m[:, a], res.net_m[:, b], "-", label="net centre (truth)")
        ax.plot(res.vehicle_m[:, a], res.vehicle_m[:, b], ":", label="centre of mass")
        ax.plot(res.ball_m[i, a], res.ball_m[i, b], "o", label="ball at closest approach")
        ax.set_xlabel(la)
        ax.set_ylabel(lb)
        ax.axis("equal")
        ax.grid(True)
    axes[0].legend(fontsize=8)
    verdict = "caught" if res.caught else "missed"
    fig.suptitle(f"ball catching, seed {res.seed}: {verdict}, miss distance {res.miss_distance_m * 100:.1f} cm")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def catch_study(seeds: list[int], *, drag_per_m: float = 0.0, config: CatchConfig | None = None,
                progress: bool = False) -> list[CatchResult]:
    """Fly every seed; the results in order."""
    out = []
    for s in seeds:
        r = fly_catch(s, drag_per_m=drag_per_m, config=config)
        if progress:
            print("  " + r.summary(), flush=True)
        out.append(r)
    return out


def plot_study(results: list[CatchResult], path: str, net_radius_m: float) -> None:
    """Histogram of the miss distances with the net radius marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = np.array([r.miss_distance_m for r in results]) * 100
    fig, ax = plt.subplots(figsize=(6.5, 4))
    ax.hist(d, bins=np.linspace(0.0, max(30.0, float(d.max()) + 1.0), 31))
    ax.axvline(net_radius_m * 100, color="k", ls="--", label=f"net radius {net_radius_m * 100:.0f} cm")
    rate = np.mean([r.caught for r in results]) * 100
    ax.set_xlabel("miss distance (ball centre to net centre), cm")
    ax.set_ylabel("throws")
    ax.set_title(f"{len(results)} seeded throws: {rate:.0f} % caught")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m launcher.ball_catch", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=1, help="seed of the throw and the vehicle (first seed)")
    ap.add_argument("--throws", type=int, default=1, help="throws with seeds seed, seed+1, ...")
    ap.add_argument("--drag", type=float, default=0.0, help="quadratic drag of the ball k, 1/m (a = g - k|v|v)")
    ap.add_argument("--plot", default="", help="PNG: the throw (one throw) or the miss-distance histogram")
    args = ap.parse_args(argv)
    if args.throws < 1:
        print("--throws must be >= 1", file=sys.stderr)
        return 2
    if not (math.isfinite(args.drag) and args.drag >= 0.0):
        print("--drag must be finite and >= 0", file=sys.stderr)
        return 2
    cfg = CatchConfig()
    if args.throws == 1:
        r = fly_catch(args.seed, drag_per_m=args.drag, config=cfg, keep_tracks=bool(args.plot))
        print(r.summary())
        if args.plot:
            plot_catch(r, args.plot)
        return 0
    res = catch_study(list(range(args.seed, args.seed + args.throws)), drag_per_m=args.drag, config=cfg,
                      progress=True)
    d = np.array([r.miss_distance_m for r in res])
    print(f"caught {sum(r.caught for r in res)} of {len(res)} "
          f"({100 * np.mean([r.caught for r in res]):.0f} %); miss distance median {np.median(d) * 100:.1f} cm, "
          f"90th percentile {np.percentile(d, 90) * 100:.1f} cm, max {d.max() * 100:.1f} cm")
    if args.plot:
        plot_study(res, args.plot, cfg.net_radius_m)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
