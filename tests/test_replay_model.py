"""Model-driven injection and hybrid replay on SYNTHETIC ground truth driven by SUMO itself.

The truth was produced by SUMO's default models, so re-injecting the same demand with the same
models must reproduce travel times closely; this is the replay's closed-form check.
"""

from __future__ import annotations

import pytest

from citysim_twin.errors import UserInputError
from citysim_twin.replay.groundtruth import record_free_run
from citysim_twin.replay.run import ReplayOptions, replay_tracks
from citysim_twin.replay.select import select_vehicles
from citysim_twin.testing.replay_fixtures import GEOREF, grid_network


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    folder = tmp_path_factory.mktemp("model")
    net = grid_network(folder)
    truth = record_free_run(net, GEOREF, vehicles=30, seed=5)
    return net, truth


def test_model_mode_reproduces_sumo_driven_travel_times(world):
    net, truth = world
    out = replay_tracks(truth.tracks, net, GEOREF, ReplayOptions(mode="model"))
    rep = out.report
    assert rep["mode"] == "model"
    assert rep["vehicles_replayed"] == 30 and rep["model_vehicles_completed"] == 30
    assert rep["travel_time_mae_s"] < 4.0  # Krauss sigma=0.5 is random: not exactly equal
    assert rep["speed_rmse_mps"] < 4.0
    assert rep["insertion_delay_s"]["n"] == 30
    hw = rep["headway_s"]
    assert hw["observed"]["n"] > 100 and hw["simulated"]["n"] > 100
    assert 0.5 < hw["simulated"]["p50"] / hw["observed"]["p50"] < 2.0
    for side in ("observed", "simulated"):
        assert sum(hw["histogram"][side]) == pytest.approx(1.0, abs=1e-3)
    v = out.vehicles
    assert set(v.columns) >= {"track_id", "insertion_delay_s", "travel_time_error_s",
                              "speed_rmse_mps"}
    assert (out.tracks["mode"] == "model").all()


def test_model_vehicles_with_a_very_cautious_vtype_are_slower(world, tmp_path):
    net, truth = world
    vtypes = tmp_path / "slow.vtypes.add.xml"
    vtypes.write_text(
        '<additional><vType id="car" vClass="passenger" maxSpeed="6" accel="1.0" sigma="0"/>'
        '<vType id="suv" vClass="passenger" maxSpeed="6" accel="1.0" sigma="0"/></additional>\n'
    )
    rep = replay_tracks(truth.tracks, net, GEOREF,
                        ReplayOptions(mode="model", vtypes_file=vtypes)).report
    base = replay_tracks(truth.tracks, net, GEOREF, ReplayOptions(mode="model")).report
    assert rep["travel_time_mae_s"] > base["travel_time_mae_s"] + 5.0


def test_hybrid_keeps_replayed_vehicles_exact(world):
    net, truth = world
    chosen = select_vehicles(truth.tracks, "first:3")
    assert len(chosen) == 3
    out = replay_tracks(truth.tracks, net, GEOREF,
                        ReplayOptions(mode="exact", simulate_ids=chosen))
    rep = out.report
    assert rep["mode"] == "hybrid"
    assert rep["vehicles_lost"] == 0 and rep["targets"]["met"]
    assert rep["travel_time_mae_s"] is not None
    modes = out.tracks.groupby("track_id")["mode"].first()
    assert set(modes[modes == "model"].index) == chosen


def test_selector_errors_are_user_errors(world):
    _, truth = world
    with pytest.raises(UserInputError, match="not in the recording"):
        select_vehicles(truth.tracks, "999999")
    with pytest.raises(UserInputError, match="cannot read"):
        select_vehicles(truth.tracks, "bogus:3")
    assert len(select_vehicles(truth.tracks, "random:5:1")) == 5
    assert select_vehicles(truth.tracks, "random:5:1") == select_vehicles(truth.tracks, "random:5:1")
