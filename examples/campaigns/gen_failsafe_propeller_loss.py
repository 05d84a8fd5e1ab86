"""Write ``failsafe_propeller_loss.toml``: the propeller-loss fault campaign's 50 drawn variations x 2 seeds.

Each variation is one seeded draw (numpy ``default_rng(SEED)``, Latin-hypercube strata so that 50 draws cover
every range evenly) of

- the flight height: the rectangle's height (``mission.center_m`` z), uniform in [1, 3] m;
- the loss instant: uniform in [`T_LOSS_MIN_S`, `T_LOSS_MAX_S`] of the flight, from the 2 s settle at the
  rectangle's first corner (at rest) through one whole lap of the 4 x 3 m rectangle of scenario
  ``failsafe_propeller_loss_speed`` (quintic rest-to-rest edges peaking at 3.0 m/s): the horizontal speed at the
  loss is whatever the flight has at that instant, 0 to 3 m/s;
- the IMU noise: one log-uniform scale u in [0, 1] between the vibration-damped IMU of the [P3] scenarios
  (gyro 0.01 rad/s, accelerometer 0.1 m/s² on every axis, 1 sigma per 1 kHz sample) and twice the P6 thesis IMU
  ((6.24)/(6.25): gyro 2 x 0.1 / 0.1 / 0.5 rad/s, accelerometer 2 x 3 / 3 / 9 m/s²), per axis
  sigma = sigma_P3^(1-u) (2 sigma_P6)^u;
- the lost rotor: 1..4, each in a quarter of the draws (shuffled).

The failsafe is configured for the IMU fitted, as its user would (``failsafe.imu_gyro_noise_rad_s`` and
``imu_accel_noise_m_s2``, the GLR detector's weights and threshold): the IMU's sigma per axis, but never below the
P6 figures (the default), the floor of the detector's model error in closed loop (a 0.11 rad/s roll/pitch residual
at the P6 noise, docs/failsafe.md §3): with the default P6 weights at 1.7-2 x the P6 noise the detector raised a
false alarm on the take-off climb (the wrong rotor, the vehicle lost; 2 of 2 smoke runs).

Run from the repository root: ``python examples/campaigns/gen_failsafe_propeller_loss.py`` (rewrites the file;
the same file for the same ``SEED``; ``--draw-seed 7 --seeds 3,4 --name pl_alt7 -o pl_alt7.toml`` writes an
independent set over the same ranges). The campaign: ``uwb-companion campaign
examples/campaigns/failsafe_propeller_loss.toml --out out/failsafe_propeller_loss``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

SEED = 2026
N_VARIATIONS = 50
SEEDS = (1, 2)
SCENARIO = "failsafe_propeller_loss_speed"
HEIGHT_M = (1.0, 3.0)
#: the loss window: from the settle at the first corner (reached by ~10.3 s at 1 m, the slowest goto) to the end
#: of the first lap (pattern start ~12.3 s + 8.8 s); the flight stops `OBSERVE_S` after the latest loss
T_LOSS_MIN_S = 10.5
T_LOSS_MAX_S = 21.0
OBSERVE_S = 9.0
GYRO_P3_RAD_S = (0.01, 0.01, 0.01)
ACCEL_P3_M_S2 = (0.1, 0.1, 0.1)
GYRO_P6_RAD_S = (0.1, 0.1, 0.5)
ACCEL_P6_M_S2 = (3.0, 3.0, 9.0)
OUT = Path(__file__).resolve().parent / "failsafe_propeller_loss.toml"


def noise_sigma(u: float) -> tuple[list[float], list[float]]:
    """Gyro (rad/s) and accelerometer (m/s²) sigma per axis at the log scale ``u`` (0: P3 IMU, 1: 2 x P6)."""
    g = [a ** (1.0 - u) * (2.0 * b) ** u for a, b in zip(GYRO_P3_RAD_S, GYRO_P6_RAD_S, strict=True)]
    a = [a ** (1.0 - u) * (2.0 * b) ** u for a, b in zip(ACCEL_P3_M_S2, ACCEL_P6_M_S2, strict=True)]
    return g, a


def failsafe_sigma(gyro: list[float], accel: list[float]) -> tuple[list[float], list[float]]:
    """The failsafe's configured IMU sigma for an IMU of sigma ``gyro``/``accel``: the IMU's, floored at P6."""
    return ([max(x, f) for x, f in zip(gyro, GYRO_P6_RAD_S, strict=True)],
            [max(x, f) for x, f in zip(accel, ACCEL_P6_M_S2, strict=True)])


def draws(seed: int = SEED, n: int = N_VARIATIONS) -> list[dict[str, float | int]]:
    """The ``n`` variations' (height, loss time, noise scale, rotor), Latin-hypercube stratified."""
    rng = np.random.default_rng(seed)

    def strata() -> np.ndarray:
        return (rng.permutation(n) + rng.random(n)) / n

    h, t, u = strata(), strata(), strata()
    rotors = rng.permutation(np.arange(n) % 4 + 1)
    return [{"height_m": HEIGHT_M[0] + (HEIGHT_M[1] - HEIGHT_M[0]) * float(h[i]),
             "t_loss_s": T_LOSS_MIN_S + (T_LOSS_MAX_S - T_LOSS_MIN_S) * float(t[i]),
             "noise_u": float(u[i]), "rotor": int(rotors[i])} for i in range(n)]


def _fmt(v: list[float]) -> str:
    return "[" + ", ".join(f"{x:.6g}" for x in v) + "]"


def render(seed: int = SEED, seeds: tuple[int, ...] = SEEDS, name: str = "failsafe_propeller_loss") -> str:
    """The campaign file: ``N_VARIATIONS`` draws of ``default_rng(seed)``, each flown with the scenario seeds
    ``seeds``, as campaign ``name``."""
    lines = [
        "# Propeller loss flown out by the companion's failsafe ([P3] relaxed hover after the GLR detector isolates",
        "# the rotor), over the ranges of the failsafe-beyond-the-thesis study: the P3 Hummingbird on the 4 x 3 m",
        f"# rectangle of scenario {SCENARIO} (peak 3.0 m/s), {N_VARIATIONS} seeded draws of height",
        f"# ({HEIGHT_M[0]:g}-{HEIGHT_M[1]:g} m), loss instant ({T_LOSS_MIN_S:g}-{T_LOSS_MAX_S:g} s: at rest at the "
        "first corner or anywhere",
        "# on a lap, 0-3 m/s), IMU noise (log-uniform from the vibration-damped [P3] IMU to twice the P6 noise)",
        f"# and lost rotor, x {len(seeds)} seeds = {N_VARIATIONS * len(seeds)} runs. The goal: 0 crashes "
        "(a crash = the SITL's ground",
        "# contact above its crash speed, 3 m/s vertical, or tilted beyond 60 degrees). The failsafe is configured for",
        "# the IMU fitted (failsafe.imu_*_noise: the GLR detector's weights): its sigma, floored at the P6 figures.",
        "# GENERATED by examples/campaigns/gen_failsafe_propeller_loss.py (edit that, then rerun it).",
        "# uwb-companion campaign examples/campaigns/failsafe_propeller_loss.toml --out out/failsafe_propeller_loss",
        "[campaign]",
        f'name = "{name}"',
        f'scenarios = ["{SCENARIO}"]',
        f"seeds = [{', '.join(str(s) for s in seeds)}]",
        "",
        "[run]",
        "duration_s = 60.0",
        "laps = 2",
        f"max_sim_s = {T_LOSS_MAX_S + OBSERVE_S:.1f}",
        'failsafe = "on"',
        "",
        "[dask]",
        "retries = 2",
    ]
    for i, d in enumerate(draws(seed)):
        g, a = noise_sigma(float(d["noise_u"]))
        g_cfg, a_cfg = failsafe_sigma(g, a)
        name = (f"v{i:02d}_rotor{d['rotor']}_h{d['height_m']:.2f}m_t{d['t_loss_s']:.2f}s_"
                f"noise{d['noise_u']:.2f}")
        lines += [
            "",
            "[[variation]]",
            f'name = "{name}"',
            f"faults = [{{ t_s = {d['t_loss_s']:.3f}, kind = \"propeller_loss\", rotor = {d['rotor']} }}]",
            f"scenario.mission.center_m = [0.0, 0.0, {d['height_m']:.3f}]",
            f"scenario.imu.gyro_noise_var_rad2_s2 = {_fmt([x * x for x in g])}",
            f"scenario.imu.accel_noise_var_m2_s4 = {_fmt([x * x for x in a])}",
            f"failsafe.imu_gyro_noise_rad_s = {_fmt(g_cfg)}",
            f"failsafe.imu_accel_noise_m_s2 = {_fmt(a_cfg)}",
        ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(
        prog="gen_failsafe_propeller_loss.py",
        description="Write the propeller-loss fault campaign file (default: the committed one). Another --draw-seed "
                    "and --seeds give an independent set of runs over the same ranges.")
    ap.add_argument("--draw-seed", type=int, default=SEED, help=f"seed of the variations' draws (default {SEED})")
    ap.add_argument("--seeds", default=",".join(str(x) for x in SEEDS),
                    help="scenario seeds each variation is flown with, comma-separated (default %(default)s)")
    ap.add_argument("--name", default="failsafe_propeller_loss", help="campaign name (default %(default)s)")
    ap.add_argument("-o", "--out", type=Path, default=OUT, help="output file (default: the committed campaign file)")
    args = ap.parse_args(argv)
    try:
        seeds = tuple(int(x) for x in args.seeds.split(",") if x.strip())
    except ValueError:
        ap.error(f"--seeds: expected comma-separated integers, got {args.seeds!r}")
    if not seeds:
        ap.error("--seeds: at least one seed")
    args.out.write_text(render(args.draw_seed, seeds, args.name))
    print(f"wrote {args.out} ({N_VARIATIONS} variations x {len(seeds)} seeds)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
