"""Helpers of the telemetry tests: ports, NaN-aware comparison, float32 rounding, sample records."""

from __future__ import annotations

import math
import socket
import struct

import numpy as np

from companion.telemetry import records as R


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def same(a: object, b: object) -> bool:
    """Equality where NaN equals NaN (bit patterns of float32 NaNs are compared through re-encoding)."""
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    if isinstance(a, tuple | list) and isinstance(b, tuple | list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if hasattr(a, "__dataclass_fields__") and type(a) is type(b):
        return all(same(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__)
    return a == b


def f32(x: float) -> float:
    """The float32 nearest to x, as a Python float."""
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


def f32s(rng: np.random.Generator, n: int, scale: float = 10.0) -> tuple[float, ...]:
    """n float32-representable values."""
    return tuple(float(v) for v in (rng.standard_normal(n) * scale).astype(np.float32))


NAN, INF = math.nan, math.inf


def sample_records(seed: int = 0) -> list[R.Record]:
    """One or more records of every type, with float32-exact values, NaN/inf and integer edge cases."""
    rng = np.random.default_rng(seed)
    v = lambda n, s=10.0: f32s(rng, n, s)  # noqa: E731
    return [
        R.StateRecord(2**64 - 1, v(3), v(3), v(4, 1.0), v(3), v(9, 0.1),
                      R.StateFlag.INITIALISED | R.StateFlag.HEALTHY | R.StateFlag.IN_FLIGHT, 255,
                      R.EstimatorPhase.FLIGHT, R.EstimatorMode.B),
        R.StateRecord(0, (NAN, INF, -INF), (0.0, -0.0, f32(1e-45)), (1.0, 0.0, 0.0, 0.0), (NAN,) * 3,
                      (INF,) * 9,
                      R.StateFlag(0), 0, R.EstimatorPhase.UNINITIALISED, R.EstimatorMode.UNKNOWN),
        R.HealthRecord(123, True, False, "flight", "B", v(3), v(3), v(3), NAN, INF, (1.5, -INF, NAN),
                       {"uwb": 10, "accel": 1000, "imu": 2**40}, {"uwb:gate": 3, "uwb:stale": 1},
                       {"position_bound": 1},
                       2, (R.AnchorHealthRecord(0, True, 0.01, 10, 3, 0.25),
                           R.AnchorHealthRecord(1, False, INF, 0, 0, NAN)),
                       ("anchor_dropout", "degraded_geometry")),
        R.HealthRecord(0, False, False, "uninitialised", "A", (NAN,) * 3, (NAN,) * 3, (NAN,) * 3, NAN, NAN,
                       (NAN,) * 3),
        R.RangeRecord(5, 65535, *v(4), True, R.RangeReason.NONE),
        R.RangeRecord(6, 0, NAN, NAN, NAN, NAN, False, R.RangeReason.NON_FINITE),
        R.RangeRecord(7, 3, f32(1e30), 0.5, f32(1e-30), INF, False, R.RangeReason.GATE),
        R.TrajectoryRecord(10**12, 2.718281828459045, tuple(tuple(rng.standard_normal(6)) for _ in range(3)),
                           *v(1), 2**32 - 1, 65535, 65535, R.TrajectoryKind.INTERCEPT),
        R.TrajectoryRecord(0, INF, ((NAN,) * 6, (INF,) * 6, (-INF,) * 6), NAN, 0, 0, 0,
                           R.TrajectoryKind.NONE),
        R.SetpointRecord(9, v(3), v(3), v(3), *v(2), 77),
        R.SetpointRecord(9, (NAN,) * 3, (INF,) * 3, (-INF,) * 3, NAN, NAN, 0),
        R.FailsafeRecord(1000, R.FailsafeMode.RELAXED_HOVER, 500, R.FailsafeReason.PROPELLER_LOST,
                         R.FailsafeController.RELAXED_HOVER, INF, 0.0, frozenset({0, 2}), False),
        R.FailsafeRecord(2000, R.FailsafeMode.CRASH_LANDING, 1500, R.FailsafeReason.POSITIONING_LOST,
                         R.FailsafeController.EMERGENCY_DESCENT, *v(2), frozenset(range(8)), True),
        R.VehicleRecord(3, True, 0x00060000, R.LandedState.IN_AIR, R.LinkState.CONNECTED, 4, *v(3), 255),
        R.VehicleRecord(4, False, 2**32 - 1, R.LandedState.UNDEFINED, R.LinkState.LOST, 0, NAN, NAN, INF, 1),
        R.SchedRecord(11, 1.0, ()),
        R.SchedRecord(12, *v(1), tuple(R.TaskStats(name, *v(5), 2**32 - 1, k)
                                       for k, name in enumerate(["estimator", "odometry", "setpoints_50hz_x",
                                                                 "héalth", ""]))),
        R.SchedRecord(13, NAN, (R.TaskStats("x", NAN, INF, -INF, NAN, NAN, 0, 0),)),
        R.EventRecord(14, R.Severity.WARNING, "failsafe", "normal -> emergency_hover: UWB lost (ünïcødé ✓)"),
        R.EventRecord(15, R.Severity.DEBUG, "", ""),
        R.EventRecord(16, R.Severity.EMERGENCY, "s" * 32, "t" * 1024),
    ]
