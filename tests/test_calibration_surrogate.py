"""The numpy IDM surrogate agrees with SUMO's IDM (real libsumo) to 1e-6 m."""

from __future__ import annotations

import numpy as np
import pytest

from citysim_twin.calibration.models import get_model
from citysim_twin.calibration.pair_sim import PairRun, get_pair_simulator
from citysim_twin.calibration.simulate import base_types, replay_speeds
from citysim_twin.calibration.surrogate import idm_iterations, simulate_idm
from citysim_twin.calibration.synthetic import leader_profile

IDM = get_model("idm")


def _runs(dt: float, n: int, seed: int) -> list[PairRun]:
    rng = np.random.default_rng(seed)
    runs = []
    for _ in range(n):
        v = leader_profile(rng, int(40 / dt) + 1, dt)
        front = 50.0 + np.r_[0.0, np.cumsum(v[1:] * dt)]
        attrs = {
            "accel": rng.uniform(0.5, 3.0), "decel": rng.uniform(1.0, 4.0),
            "tau": rng.uniform(0.5, 2.5), "minGap": rng.uniform(0.5, 4.0),
            "maxSpeed": rng.uniform(8.0, 20.0),
        }
        # some followers start too close and too fast: emergency braking is exercised too
        gap0 = rng.uniform(0.5, 25.0)
        runs.append(PairRun(front, float(v[0]), 4.5, float(front[0] - 4.5 - gap0),
                            float(rng.uniform(0.0, 16.0)), 4.8, "cal_idm", attrs))
    return runs


@pytest.mark.parametrize("dt", [0.1, 0.05, 0.5])
def test_surrogate_matches_sumo_idm(dt):
    runs = _runs(dt, 12, seed=int(dt * 1000))
    sim = get_pair_simulator(base_types(IDM), dt=dt)
    sumo_out = sim.run(runs)
    worst = 0.0
    for r, (x_sumo, v_sumo) in zip(runs, sumo_out):
        speeds = np.r_[r.leader_speed0, np.diff(r.leader_front) / dt]
        params = dict(r.attrs) | dict(IDM.fixed)
        x, v = simulate_idm((r.leader_front - r.leader_length)[:, None], speeds[:, None],
                            np.array([r.follower_front0]), np.array([r.follower_speed0]),
                            params, dt)
        worst = max(worst, float(np.max(np.abs(x[:, 0] - x_sumo))))
        # SUMO snaps creeping speeds of ~1e-6 m/s to 0 when stopping behind a stopped leader
        assert np.max(np.abs(v[:, 0] - v_sumo)) <= 1e-5
    assert worst <= 1e-6, f"surrogate differs from SUMO by {worst} m"
    # a 5 % different headway is clearly distinguishable: the comparison can fail
    r = runs[0]
    speeds = np.r_[r.leader_speed0, np.diff(r.leader_front) / dt]
    x_bad, _ = simulate_idm((r.leader_front - r.leader_length)[:, None], speeds[:, None],
                            np.array([r.follower_front0]), np.array([r.follower_speed0]),
                            dict(r.attrs, tau=r.attrs["tau"] * 1.05) | dict(IDM.fixed), dt)
    assert np.max(np.abs(x_bad[:, 0] - sumo_out[0][0])) > 1e-2


def test_sub_iterations_follow_sumo_stepping():
    assert idm_iterations(0.1) == 1
    assert idm_iterations(0.5) == 2
    assert idm_iterations(1.0) == 4


def test_leader_replay_speeds_reproduce_positions():
    from citysim_twin.calibration.pairs import Pair

    front = np.array([10.0, 11.0, 12.5, 12.5, 13.0])
    p = Pair("p", 0, 1, 2, 2, "car", 0, 0, 0.1, front, np.array([9.0] * 5), 4.0,
             front - 10, np.zeros(5), 4.0)
    v = replay_speeds(p)
    assert v[0] == 9.0
    np.testing.assert_allclose(front[0] + np.cumsum(v[1:] * 0.1), front[1:])


def test_pair_simulator_refuses_steps_sumo_cannot_represent():
    from citysim_twin.calibration.pair_sim import PairSimulator

    with pytest.raises(ValueError, match="whole number of milliseconds"):
        PairSimulator(base_types(IDM), dt=1.0 / 30.0, n_slots=2)


def test_pair_simulator_survives_another_simulation_in_the_process():
    from citysim_twin.calibration.pair_sim import pair_network
    from citysim_twin.sumo import session

    runs = _runs(0.1, 2, seed=3)
    first = get_pair_simulator(base_types(IDM), dt=0.1).run(runs)
    other = pair_network(2, 1000.0)
    session.start(session.sumo_args(other, step_length=0.1))  # someone else's simulation
    again = get_pair_simulator(base_types(IDM), dt=0.1).run(runs)
    for (xa, _), (xb, _) in zip(first, again):
        np.testing.assert_array_equal(xa, xb)
