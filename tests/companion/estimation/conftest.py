"""Session-scoped synthetic flight logs for the estimator tests (each generated and replayed once)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from est_synthetic import make_log  # noqa: E402


@pytest.fixture(scope="session")
def synth_hover_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """30 s: 2 s on the ground (tilted 1°/−0.5°), 1 s spool-up, 3 s climb to 1.5 m, hover with wiggles."""
    return make_log(tmp_path_factory.mktemp("est") / "hover.npz", kind="hover", duration_s=30.0, seed=3)


@pytest.fixture(scope="session")
def synth_rectangle_yaw_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Fast rectangle, 2 laps, true yaw 0.25 rad while the filter's yaw prior is 0."""
    return make_log(tmp_path_factory.mktemp("est") / "rect_yaw.npz", kind="rectangle", duration_s=26.0,
                    seed=4,
                    yaw_rad=0.25, laps=2)


@pytest.fixture(scope="session")
def synth_faults_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Hover; anchors 0 and 1 silent 14–24 s; 4 m outliers on every other range 27–28 s."""
    return make_log(tmp_path_factory.mktemp("est") / "faults.npz", kind="hover", duration_s=34.0, seed=5,
                    dropouts=[(14.0, 24.0, (0, 1))], outliers=[(27.0, 28.0, 4.0, 2)])
