"""Exact replay on SYNTHETIC ground truth: fidelity targets, signals in sync, determinism, atomicity."""

from __future__ import annotations

import numpy as np
import pytest

from citysim_twin.replay.engine import ReplayEngine
from citysim_twin.replay.groundtruth import record_free_run
from citysim_twin.replay.mapmatch import LaneIndex, match_tracks
from citysim_twin.replay.plan import build_plan
from citysim_twin.replay.run import ReplayOptions, replay_tracks, write_outputs
from citysim_twin.testing.replay_fixtures import GEOREF, grid_network


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    folder = tmp_path_factory.mktemp("exact")
    net = grid_network(folder)
    truth = record_free_run(net, GEOREF, vehicles=40, seed=11, jitter_m=0.1)
    return net, truth


def _replay_recording_signals(net, tracks):
    """Step the engine through a whole exact replay, recording signal states each step."""
    index = LaneIndex.from_net(net)
    matches, _ = match_tracks(tracks, GEOREF, index)
    plan = build_plan(tracks, matches, index, GEOREF, fps=30.0, step_frames=3)
    engine = ReplayEngine(plan, net, GEOREF, record_signals=True)
    engine.start()
    try:
        return plan, engine.run()
    finally:
        engine.close()


def test_exact_replay_meets_the_fidelity_targets(world):
    net, truth = world
    out = replay_tracks(truth.tracks, net, GEOREF, ReplayOptions(mode="exact"))
    rep = out.report
    assert rep["mode"] == "exact"
    assert rep["vehicles_observed"] == rep["vehicles_replayed"] == 40
    assert rep["vehicles_lost"] == 0 and rep["teleports"] == 0
    assert rep["position_error_p99_m"] <= 0.05
    assert rep["lane_agreement"] >= 0.995
    assert rep["targets"]["met"]
    for key in ("sim_seconds", "wall_seconds", "realtime_factor"):
        assert rep[key] > 0
    # the simulated table is canonical and covers every observed (resampled) sample
    sim = out.tracks
    obs = truth.tracks[truth.tracks["frame"] % 3 == 0]
    assert len(sim) == len(obs)
    merged = obs.merge(sim, on=["track_id", "frame"], suffixes=("_o", "_s"))
    err = np.hypot(merged["x_o"] - merged["x_s"], merged["y_o"] - merged["y_s"])
    assert err.max() < 0.05
    dh = np.angle(np.exp(1j * (merged["heading_o"] - merged["heading_s"])))
    assert np.abs(dh).max() < 1e-6


def test_signals_run_in_sync_with_the_data_clock(world):
    net, truth = world
    plan, res = _replay_recording_signals(net, truth.tracks)
    # data starts at t = 0.1 s here (first recorded step), so no shift is needed
    assert res.time_shift == pytest.approx(0.0)
    for tl, states in truth.signals.items():
        replayed = res.signal_states[tl]
        first = plan.begin_step - 1  # truth[k] is data step k + 1
        n = min(len(replayed), len(states) - first)
        assert replayed[:n] == states[first : first + n]


def test_data_starting_at_zero_shift_the_clock_and_the_signals(world):
    net, truth = world
    tracks = truth.tracks.copy()
    tracks["frame"] -= 3  # first sample now at frame 0 (t = 0): SUMO cannot begin at -0.1 s
    tracks["t"] = tracks["frame"] / 30.0
    plan, res = _replay_recording_signals(net, tracks)
    assert res.time_shift == pytest.approx(0.1)
    # with the net's programme P aligned to the data clock, data step k must show P(k·dt);
    # truth[j] = P((j + 1)·dt), so replayed[k] == truth[k - 1]
    for tl, states in truth.signals.items():
        replayed = res.signal_states[tl]
        n = min(len(replayed) - 1, len(states))
        assert replayed[1 : n + 1] == states[:n]
    assert not res.lost


def test_same_input_same_output_and_no_partial_files(world, tmp_path):
    net, truth = world
    outs = []
    for run in range(2):
        outcome = replay_tracks(truth.tracks, net, GEOREF, ReplayOptions(mode="exact"))
        folder = tmp_path / f"run{run}"
        write_outputs(folder, outcome)
        outs.append((folder / "replay_tracks.parquet").read_bytes())
    assert outs[0] == outs[1]
    # an interrupted run (Ctrl-C in the middle) leaves nothing behind
    target = tmp_path / "interrupted"
    target.mkdir()

    calls = 0

    def interrupt(n):
        nonlocal calls
        calls += 1
        if calls > 50:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        outcome = replay_tracks(truth.tracks, net, GEOREF, ReplayOptions(mode="exact"),
                                advance=interrupt)
        write_outputs(target, outcome)
    assert list(target.iterdir()) == []


def test_unmatched_vehicle_is_skipped_and_reported(world):
    net, truth = world
    df = truth.tracks.copy()
    vid = int(df["track_id"].iloc[0])
    df.loc[df["track_id"] == vid, "y"] += 800.0
    rep = replay_tracks(df, net, GEOREF, ReplayOptions(mode="exact")).report
    assert rep["vehicles_unmatched"] == 1
    assert rep["matching"]["unmatched_vehicles"][0]["track_id"] == vid
    assert rep["vehicles_replayed"] == 39 and rep["vehicles_lost"] == 0
