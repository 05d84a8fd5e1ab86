"""The recorded flights of the parity tests: short versions of the P6 scenarios, flown by the vehicle core.

Each job runs in a worker process (spawn) and returns the path of the saved log; the session fixture reads
them back with the companion reader.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

#: name → (scenario, overrides). Short durations keep the default run fast; the events are moved forward.
FLIGHTS: dict[str, tuple[str, dict[str, Any]]] = {
    # hover: 3 s ground, 3 s take-off, hover with corrective motions
    "hover": ("hover", {"duration_s": 20.0}),
    # fast rectangle 4 × 3 m, quintic edges, 2 laps (peak 3.41 m/s)
    "rect": ("fast_rectangle", {"duration_s": 25.0, "mission": {"laps": 2}}),
    # anchors 0 and 1 silent for 6 s in hover
    "dropout": (
        "anchor_dropout",
        {
            "duration_s": 22.0,
            "faults": [{"t_s": 11.0, "kind": "uwb_dropout", "anchors": [0, 1], "duration_s": 6.0}],
        },
    ),
    # one-second bursts (every other range) of small, medium and large outliers
    "outliers": (
        "outlier_burst",
        {
            "duration_s": 18.0,
            "faults": [
                {"t_s": 9.0, "kind": "uwb_outliers", "size": "small", "rate": 0.5, "duration_s": 1.0},
                {"t_s": 11.0, "kind": "uwb_outliers", "size": "medium", "rate": 0.5, "duration_s": 1.0},
                {"t_s": 13.0, "kind": "uwb_outliers", "size": "large", "rate": 0.5, "duration_s": 1.0},
            ],
        },
    ),
}


def fly_and_save(name: str, out_dir: str) -> str:
    from sitl.flight import fly
    from sitl.scenario import load_scenario

    scenario, overrides = FLIGHTS[name]
    path = Path(out_dir) / f"{name}.npz"
    fly(load_scenario(scenario, overrides)).save(path)
    return str(path)
