"""The ball-catching scenario in closed loop with the emulated PX4 (launcher.ball_catch): two seeded throws."""

from __future__ import annotations

import numpy as np
import pytest

from companion.trajectory.catching import CatchConfig
from launcher.ball_catch import fly_catch, main

# the lighter sampling (10 catch instants x 49 normals x 5 thrusts) keeps the default run short
CFG = CatchConfig(max_catch_times=10, n_thrusts=5)


@pytest.mark.parametrize("seed", [2, 4])
def test_seeded_throw_is_caught_in_closed_loop(seed):
    r = fly_catch(seed, config=CFG, keep_tracks=True)
    assert r.caught, r.summary()
    assert r.miss_distance_m < CFG.net_radius_m
    assert not r.crashed
    assert r.primitives_evaluated > 50_000 and r.cycles >= 50
    # the ball was caught in flight, above the lowest catch height, and the vehicle stayed inside the box
    i = int(np.argmin(np.linalg.norm(r.ball_m - r.net_m, axis=1)))
    assert r.ball_m[i, 2] >= CFG.min_catch_height_m - 0.2
    assert np.all(r.vehicle_m[:, 2] > CFG.box_lower_m[2] - 0.2)


def test_cli_rejects_bad_arguments(capsys):
    assert main(["--throws", "0"]) == 2
    assert main(["--drag", "-1"]) == 2
    assert "must be" in capsys.readouterr().err
