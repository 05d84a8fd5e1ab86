"""PX4 v1.16's boot timeline against `uwb-sitl serve --scenario sitl_sih`, seconds from the process start.

Each boot starts `uwb-sitl serve` (the PX4 twin: SIH airframe, PX4's boot timeline) as a new process, as a PX4 SITL
user starts `make px4_sitl sihsim_quadx`, and watches its GCS link with pymavlink from the moment the process was
started: the first HEARTBEAT, the first HEARTBEAT with MAV_STATE_STANDBY, the first SYS_STATUS whose pre-arm check
bit is healthy, and the first MAV_CMD_COMPONENT_ARM_DISARM that is accepted (one is sent every 0.1 s from the
first HEARTBEAT on, as a script that arms as early as it can, in a second boot of its own: an armed vehicle
never reports STANDBY). Printed beside PX4's figures:

PX4 v1.16.0 SITL with SIH, 3 boots, seconds after the process start: first HEARTBEAT 1.34-1.47, ARM accepted
3.89-4.01, MAV_STATE_STANDBY 4.38-4.51, SYS_STATUS pre-arm check healthy 4.40-4.52.

The served vehicle's clock starts after the Python start-up; the vehicle counts its boot from the process start
(docs/px4_emulation.md), so on a machine where the start-up is shorter than PX4's 1.4 s to its first HEARTBEAT the
figures land on PX4's. Wall-clock figures: a loaded machine moves them (the load average is printed).

    python bench/bench_px4_boot.py [--boots 3]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from sitl.testing import free_port, free_px4_instance

PX4_S = {"heartbeat": (1.34, 1.47), "arm": (3.89, 4.01), "standby": (4.38, 4.51), "prearm_bit": (4.40, 4.52)}
LABELS = {"heartbeat": "first HEARTBEAT", "arm": "ARM accepted", "standby": "HEARTBEAT STANDBY",
          "prearm_bit": "SYS_STATUS pre-arm healthy"}
TOL_S = 0.5


def one_boot(arm: bool, timeout_s: float = 20.0) -> dict[str, float]:
    """One served boot: the milestone times in s from the process start (missing ones are left out). With `arm`,
    only the ARM milestone (an armed vehicle is ACTIVE, never STANDBY); without, the other three."""
    port = free_port()
    inst = free_px4_instance()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    cmd = [sys.executable, "-m", "sitl", "serve", "-i", str(inst), "--scenario", "sitl_sih",
           "--gcs-remote-port", str(port), "--duration", "60"]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    sysid = inst + 1  # PX4 SITL: MAV_SYS_ID = instance + 1
    seen: dict[str, float] = {}
    next_arm = 0.0
    try:
        wanted = {"heartbeat", "arm"} if arm else {"heartbeat", "standby", "prearm_bit"}
        while time.monotonic() - t0 < timeout_s and not wanted <= seen.keys():
            msg = gcs.recv_match(blocking=True, timeout=0.02)
            now = time.monotonic() - t0
            if msg is not None:
                kind = msg.get_type()
                if kind == "HEARTBEAT" and msg.get_srcSystem() == sysid and msg.get_srcComponent() == 1:
                    seen.setdefault("heartbeat", now)
                    if msg.system_status == mav.MAV_STATE_STANDBY:
                        seen.setdefault("standby", now)
                elif kind == "SYS_STATUS" and msg.onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK:
                    seen.setdefault("prearm_bit", now)
                elif (kind == "COMMAND_ACK" and msg.command == mav.MAV_CMD_COMPONENT_ARM_DISARM
                      and msg.result == mav.MAV_RESULT_ACCEPTED):
                    seen.setdefault("arm", now)
            if arm and "heartbeat" in seen and "arm" not in seen and now >= next_arm:
                gcs.mav.command_long_send(sysid, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                next_arm = now + 0.1
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        gcs.close()
    return seen


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--boots", type=int, default=3, help="served boots to measure (default 3, as PX4's figures)")
    args = parser.parse_args(argv)
    if args.boots < 1:
        parser.error("--boots must be at least 1")
    runs = []
    for i in range(args.boots):
        run = one_boot(arm=False)
        run["arm"] = one_boot(arm=True).get("arm", float("nan"))
        runs.append({k: v for k, v in run.items() if v == v})
        print(f"boot {i + 1}/{args.boots}: " + ", ".join(f"{k} {v:.2f} s" for k, v in runs[-1].items()), flush=True)
    print(f"\nload average {os.getloadavg()[0]:.1f}; s from the process start; PX4 v1.16.0 SITL (SIH) beside it")
    print(f"{'milestone':28s} {'uwb-sitl serve':>16s} {'PX4 v1.16':>12s}  within {TOL_S} s")
    ok_all = True
    for key, (lo, hi) in PX4_S.items():
        vals = [r[key] for r in runs if key in r]
        if len(vals) < len(runs):
            print(f"{LABELS[key]:28s} {'missing in ' + str(len(runs) - len(vals)):>16s} {lo:5.2f}-{hi:4.2f}  no")
            ok_all = False
            continue
        ok = lo - TOL_S <= min(vals) and max(vals) <= hi + TOL_S
        ok_all &= ok
        print(f"{LABELS[key]:28s} {min(vals):7.2f}-{max(vals):<8.2f} {lo:5.2f}-{hi:4.2f}  {'yes' if ok else 'no'}")
    print("all milestones within the tolerance" if ok_all else "NOT all milestones within the tolerance")
    return 0


if __name__ == "__main__":
    sys.exit(main())
