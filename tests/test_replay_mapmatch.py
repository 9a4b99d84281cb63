"""Map matching against SYNTHETIC ground truth (SUMO-driven vehicles with known routes/lanes)."""

from __future__ import annotations

import numpy as np
import pytest

from citysim_twin.errors import UserInputError
from citysim_twin.network.netconvert import run_netconvert
from citysim_twin.replay.groundtruth import record_free_run
from citysim_twin.replay.mapmatch import LaneIndex, _drop_short_runs, match_tracks, match_vehicle
from citysim_twin.replay.plan import step_length_s
from citysim_twin.testing.replay_fixtures import GEOREF, grid_network


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mapmatch")
    net = grid_network(folder)
    truth = record_free_run(net, GEOREF, vehicles=40, seed=3, jitter_m=0.15)
    return net, truth, LaneIndex.from_net(net)


def _is_sub_route(found, true):
    n = len(found)
    return any(true[i : i + n] == found for i in range(len(true) - n + 1))


def test_routes_and_lanes_match_the_truth_despite_jitter(world):
    net, truth, index = world
    matches, report = match_tracks(truth.tracks, GEOREF, index)
    assert report.matched_vehicles == report.vehicles == 40
    good_routes = sum(_is_sub_route(m.route, truth.routes[v]) for v, m in matches.items())
    assert good_routes == 40
    lanes = np.concatenate([[index.lane_ids[k] for k in matches[v].lane]
                            for v in truth.tracks["track_id"].unique()])
    accuracy = np.mean(lanes == truth.tracks["true_lane"].to_numpy())
    assert accuracy >= 0.99, accuracy


def test_routes_are_connected_edge_sequences(world):
    _, truth, index = world
    matches, _ = match_tracks(truth.tracks, GEOREF, index)
    for m in matches.values():
        for a, b in zip(m.route[:-1], m.route[1:]):
            assert b in index.edge_successors[a]


def test_a_vehicle_off_the_network_is_reported_not_fatal(world):
    _, truth, index = world
    df = truth.tracks.copy()
    off = df["track_id"] == df["track_id"].iloc[0]
    df.loc[off, "x"] += 500.0  # far outside the network
    matches, report = match_tracks(df, GEOREF, index)
    vid = int(df["track_id"].iloc[0])
    assert not matches[vid].ok and vid in report.unmatched
    assert "within" in report.unmatched[vid]
    assert report.unmatched_samples >= off.sum()
    assert report.matched_vehicles == 39


def test_lane_flicker_is_removed_but_real_changes_kept():
    lanes = np.array([0] * 20 + [1, 0, 1, 0] + [0] * 10 + [1] * 30)
    smooth = _drop_short_runs(lanes, 10)
    assert (smooth[:34] == 0).all() and (smooth[34:] == 1).all()


def test_step_must_be_whole_milliseconds():
    assert step_length_s(3, 30.0) == 0.1
    with pytest.raises(UserInputError, match="whole milliseconds"):
        step_length_s(1, 30.0)


def test_resampling_fills_gaps_on_the_grid_only(world):
    from citysim_twin.replay.plan import resample_tracks

    _, truth, _ = world
    one = truth.tracks[truth.tracks["track_id"] == truth.tracks["track_id"].iloc[0]].copy()
    # make it a 30 fps track: frames 3k → k, then drop six frames (two of them on the grid)
    full = one.assign(frame=one["frame"] // 3)
    holes = full.drop(index=full.index[9:15])
    res = resample_tracks(holes, 3)
    grid = full[full["frame"] % 3 == 0]
    assert list(res["frame"]) == list(grid["frame"])
    filled = res[res["interpolated"]]
    assert len(filled) == 2 == grid["frame"].isin(full["frame"].iloc[9:15]).sum()
    # linear motion between neighbours: interpolated positions are close to the truth
    truth_rows = grid.set_index("frame").loc[filled["frame"]]
    assert np.abs(filled["x"].to_numpy() - truth_rows["x"].to_numpy()).max() < 0.5


def test_a_run_grazing_a_side_edge_is_skipped_when_the_route_goes_on(tmp_path):
    """A channel ``cm`` joins the main road at node m (as Intersection A's right-turn channels
    join their exits): a through vehicle drifting towards it just before m is matched on it
    for a few samples; there is no connection am -> cm, but am -> mz goes on, so the grazing
    run is skipped and the vehicle keeps its true route (it was refused before)."""
    nod = tmp_path / "g.nod.xml"
    nod.write_text('<nodes><node id="a" x="0" y="0"/><node id="m" x="100" y="0"/>'
                   '<node id="z" x="200" y="0"/><node id="c" x="40" y="-9"/></nodes>')
    edg = tmp_path / "g.edg.xml"
    edg.write_text('<edges><edge id="am" from="a" to="m" numLanes="1"/>'
                   '<edge id="cm" from="c" to="m" numLanes="1"/>'
                   '<edge id="mz" from="m" to="z" numLanes="1"/></edges>')
    net = tmp_path / "g.net.xml"
    run_netconvert(["--node-files", str(nod), "--edge-files", str(edg), "-o", str(net),
                    "--no-turnarounds", "--offset.disable-normalization"], cwd=tmp_path, what="test net")
    index = LaneIndex.from_net(net)
    x = np.arange(5.0, 196.0, 1.0)
    y = np.where((x >= 70) & (x <= 82), -4.8, 0.0)  # drifts onto the channel before m
    heading = np.full_like(x, 90.0)  # east
    xy = np.column_stack([x, y])
    grazing = index.candidates(xy, heading, max_distance_m=5.0, max_angle_deg=60.0)[0]
    on_channel = [index.edge_ids[k] for k in grazing[(x >= 70) & (x <= 82)] if k >= 0]
    assert on_channel.count("cm") >= 4, on_channel  # the drift really matches the channel
    m = match_vehicle(index, xy, heading)
    assert m.ok, m.reason
    assert m.route == ["am", "mz"]
