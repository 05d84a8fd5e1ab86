"""The spin-up's LQR gain scheduled on the measured spin (relaxed_hover.spin_up_gain, docs/failsafe.md §3).

Right after a single loss the relaxed hover flies the untilted opposing pair ([P3] §5.5) while the yaw spin builds
up from 0 to w̄ = −24.5 rad/s. (3.27) and its [P3] §5.3 LQR are linearised at w̄; at the spin the vehicle really has
then, the closed loop of that fixed gain has an unstable pole (the diagnosis of the 1 m P6-noise ground contact),
the scheduled gain has none. In closed loop (sitl.physics, or the test truth model, propeller 4 lost in hover,
the signature-match detector) the schedule keeps the vehicle upright and halves the height lost.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from failsafe_truth_model import fly_propeller_loss, make_plant, sitl_physics_available

import companion.failsafe.relaxed_hover as rh
from companion.failsafe.params import RelaxedHoverParams, hummingbird
from companion.failsafe.reduced_attitude import linearise
from companion.failsafe.tables import failure_table, spin_up_set

PAIRS = (frozenset({0, 2}), frozenset({1, 3}))


def _closed_loop_max_real(case, spin_rad_s: float, gain: np.ndarray) -> float:  # noqa: ANN001
    sol = case.solution
    scaled = dataclasses.replace(sol, body_rate_rad_s=sol.body_rate_rad_s * spin_rad_s / abs(sol.spin_rate_rad_s))
    m = linearise(scaled)
    return float(np.linalg.eigvals(m.A - m.B @ gain).real.max())


@pytest.mark.parametrize("pair", PAIRS, ids=lambda f: str(sorted(f)))
def test_the_fixed_gain_is_unstable_while_spinning_up_and_the_scheduled_gain_is_not(pair: frozenset[int]) -> None:
    table, params = failure_table(), RelaxedHoverParams()
    case = table[pair]
    n = case.solution.thrust_direction_B
    w_bar = case.solution.spin_rate_rad_s
    assert abs(w_bar) == pytest.approx(24.52, abs=0.01)
    assert all(spin_up_set(table, frozenset({i})) == pair for i in pair)
    # the diagnosis: K(w̄) at the spin of the first half second after the loss
    fixed = {w: _closed_loop_max_real(case, w, case.gain) for w in (0.0, 2.0, 5.0, 10.0)}
    assert fixed[0.0] > 3.0 and fixed[2.0] > 4.0 and fixed[5.0] > 4.0 and fixed[10.0] > 0.3, fixed
    # the schedule: no pole in the right half plane anywhere between no spin and w̄
    worst = max(_closed_loop_max_real(case, w, rh.spin_up_gain(case, n * w * np.sign(w_bar), params))
                for w in np.linspace(0.0, abs(w_bar), 41))
    assert worst <= 1e-9, worst
    # continuous at the top: the last design is the case's own gain, which is flown from |w̄| up
    rates, gains = rh.spin_up_schedule(case)
    assert rates[-1] == pytest.approx(abs(w_bar)) and gains[-1] == pytest.approx(case.gain[0], abs=1e-6)
    assert rh.spin_up_gain(case, n * 1.05 * w_bar, params) is case.gain
    # halfway between two designs: the mean of their gains
    mid = 0.5 * (rates[2] + rates[3])
    assert rh.spin_up_gain(case, n * mid * np.sign(w_bar), params)[0] == pytest.approx(0.5 * (gains[2] + gains[3]))


def test_cases_with_more_than_one_input_or_no_spin_keep_their_gain() -> None:
    table, params = failure_table(), RelaxedHoverParams()
    assert rh.spin_up_schedule(table[frozenset({3})]) is None  # three working propellers: two inputs
    assert rh.spin_up_schedule(table[frozenset()]) is None
    assert rh.spin_up_gain(table[frozenset({3})], np.zeros(3), params) is table[frozenset({3})].gain


def _loss(plant_kind: str, scheduled: bool, monkeypatch: pytest.MonkeyPatch):  # noqa: ANN202
    sol = failure_table()[frozenset()].solution
    plant = make_plant(plant_kind, hummingbird(), np.array([0.0, 0.0, 5.0]), sol.initial_attitude,
                       sol.body_rate_rad_s, sol.rotor_speed_rad_s)
    if not scheduled:
        monkeypatch.setattr(rh, "spin_up_gain", lambda case, w, params: case.gain)
    log = fly_propeller_loss(plant, frozenset({3}), t_fail_s=0.5, duration_s=3.0)
    monkeypatch.undo()
    after = log.t_s >= 0.5
    lost = 5.0 - float(log.position_m[after, 2].min())
    tilt = float(np.degrees(np.arccos(np.clip(log.z_B_W[after, 2], -1.0, 1.0))).max())
    return log, lost, tilt


@pytest.mark.parametrize("plant_kind", [
    pytest.param("sitl", id="sitl-physics",
                 marks=pytest.mark.skipif(not sitl_physics_available(), reason="sitl.physics not importable")),
])
def test_a_single_loss_spins_up_upright_and_loses_half_the_height(plant_kind: str,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    log, lost, tilt = _loss(plant_kind, True, monkeypatch)
    assert log.detected == frozenset({3}) and not log.ground_contact
    _, lost_fixed, tilt_fixed = _loss(plant_kind, False, monkeypatch)
    print(f"height lost {lost:.3f} m (fixed gain {lost_fixed:.3f}), max tilt {tilt:.1f} deg ({tilt_fixed:.1f})")
    assert tilt_fixed > 55.0 and lost_fixed > 0.5  # the fixed gain tips n over while the spin builds up
    assert tilt < 45.0 and lost < 0.5 * lost_fixed


def _loss_while_accelerating(step_m: float, q_rate: float) -> tuple[float, float, float, bool]:
    """Hover at 3 m, a reference step of ``step_m`` along x at 0.25 s (the vehicle pitches toward +x), propeller
    0 (at +x) lost at 0.35 s: the spin-up pair {0, 2} cannot torque that pitch. (tilt at the loss, deg; height
    lost, m; max tilt after it, deg; ground contact)."""
    sol = failure_table()[frozenset()].solution
    plant = make_plant("sitl", hummingbird(), np.array([0.0, 0.0, 3.0]), sol.initial_attitude,
                       sol.body_rate_rad_s, sol.rotor_speed_rad_s)
    log = fly_propeller_loss(plant, frozenset({0}), t_fail_s=0.35, duration_s=2.85,
                             ref_step_m=(0.25, np.array([step_m, 0.0, 0.0])),
                             control=RelaxedHoverParams(spin_up_q_rate=q_rate))
    assert log.detected == frozenset({0})
    i = int(np.searchsorted(log.t_s, 0.35))
    tilt = np.degrees(np.arccos(np.clip(log.z_B_W[i:, 2], -1.0, 1.0)))
    return float(tilt[0]), float(log.position_m[i, 2] - log.position_m[i:, 2].min()), float(tilt.max()), \
        bool(log.ground_contact)


@pytest.mark.skipif(not sitl_physics_available(), reason="sitl.physics not importable")
@pytest.mark.parametrize("step_m", [1.5, 2.0])
def test_a_loss_while_tilted_about_the_pairs_untorqued_axis_is_caught_with_the_rate_cost(step_m: float) -> None:
    """The campaign's crashes (a rotor on the x axis lost while accelerating along x out of a corner, tilted
    14-20 deg): without a rate cost the low-spin designs buy the pitch correction through the rotors' gyroscopic
    coupling with roll rates that tip the vehicle over; the default cost on (α1, α2) keeps it within half the tilt."""
    assert RelaxedHoverParams().spin_up_q_rate == 2.0
    tilt0, lost, tilt, contact = _loss_while_accelerating(step_m, 2.0)
    tilt0_free, lost_free, tilt_free, _ = _loss_while_accelerating(step_m, 0.0)
    print(f"step {step_m} m: tilt at the loss {tilt0:.1f} deg; height lost {lost:.2f} m (no rate cost "
          f"{lost_free:.2f}), max tilt {tilt:.1f} deg ({tilt_free:.1f})")
    assert tilt0 == pytest.approx(tilt0_free) and tilt0 > 12.0  # the same flight up to the loss, tilted
    assert not contact and tilt < 0.7 * tilt_free and lost < 0.5 * lost_free
