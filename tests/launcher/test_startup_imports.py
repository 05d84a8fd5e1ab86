"""What a default ``uwb-companion fly`` imports: the solvers only the design tools and the interception planner
use (scipy.optimize for the hover solutions, scipy.sparse and clarabel for the [P2] MPC) are imported at their
first call, not at start-up; the flight runs on the committed relaxed-hover tables and plans no interception.
Together they were about 0.26 s of start-up import time (``python -X importtime``); their own tests
(tests/companion/failsafe/test_failsafe_tables.py, tests/companion/trajectory/) call them as before."""

from __future__ import annotations

import subprocess
import sys

DEFERRED = ("scipy.optimize", "scipy.sparse", "clarabel")


def test_the_fly_command_does_not_import_the_offline_solvers() -> None:
    code = ("import sys, launcher.cli, launcher.embedded, companion.runtime.app, companion.failsafe, "
            f"companion.trajectory; print(' '.join(m for m in {DEFERRED!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.split() == []

