"""Pair extraction from canonical tracks: gaps, episode boundaries, drop reasons, smoothing."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from citysim_twin.calibration.pairs import (
    PairOptions,
    class_from_length,
    extract_pairs,
    find_links,
)
from citysim_twin.errors import UserInputError
from citysim_twin.tracks import conform

FPS = 30.0


def _track(car_id, x, y, heading, lane, length=4.5, frames=None):
    n = len(x)
    frames = np.arange(n) if frames is None else frames
    return pd.DataFrame({
        "t": frames / FPS, "frame": frames, "car_id": car_id, "x": x, "y": y,
        "heading": np.full(n, heading) if np.isscalar(heading) else heading,
        "speed": 0.0, "length": length, "width": 1.8,
        "lane_id": np.full(n, lane) if np.isscalar(lane) else lane,
    })


def _table(*tracks):
    df = conform(pd.concat(tracks, ignore_index=True))
    df.attrs.update(fps=FPS, synthetic=True)
    return df


def _straight(n, x0, v, heading=0.0, y0=0.0):
    """Positions along ``heading`` at speed v [m/s] (box centres)."""
    s = x0 + v * np.arange(n) / FPS
    return y0 + 0 * s + s * np.cos(heading), s * np.sin(heading)


def test_gap_is_rear_minus_front_along_heading():
    n = int(20 * FPS)
    heading = np.radians(30.0)
    lx, ly = _straight(n, 30.0, 8.0, heading)
    fx, fy = _straight(n, 10.0, 8.0, heading)
    df = _table(_track(1, lx, ly, heading, 3, length=5.0),
                _track(2, fx, fy, heading, 3, length=4.0))
    pairs, rep = extract_pairs(df)
    assert rep.pairs == 1 and len(pairs) == 1
    p = pairs[0]
    # centre distance 20 m, half lengths 2.5 + 2.0 → 15.5 m everywhere
    np.testing.assert_allclose(p.gap, 15.5, atol=1e-9)
    np.testing.assert_allclose(p.follower_speed, 8.0, atol=1e-6)
    assert p.leader_id == 1 and p.follower_id == 2 and p.lane_id == 3
    assert p.dt == pytest.approx(0.1)
    assert p.duration_s == pytest.approx(19.9, abs=0.11)


def test_lane_change_ends_the_episode_and_short_ones_are_dropped():
    n = int(40 * FPS)
    lx, ly = _straight(n, 30.0, 6.0)
    fx, fy = _straight(n, 10.0, 6.0)
    lane = np.where(np.arange(n) < 25 * FPS, 0, 1)  # leader changes lane after 25 s
    df = _table(_track(1, lx, ly, 0.0, lane), _track(2, fx, fy, 0.0, 0))
    pairs, rep = extract_pairs(df, PairOptions(min_duration_s=15.0))
    assert len(pairs) == 1
    assert pairs[0].duration_s < 25.0
    pairs, rep = extract_pairs(df, PairOptions(min_duration_s=30.0))
    assert pairs == [] and rep.dropped["shorter_than_min_duration"] == 1


def test_a_leader_missing_for_a_few_frames_does_not_split_the_episode():
    n = int(30 * FPS)
    lx, ly = _straight(n, 30.0, 6.0)
    fx, fy = _straight(n, 10.0, 6.0)
    keep = np.ones(n, bool)
    keep[400:402] = False  # dropped rows of the leader
    leader = _track(1, lx, ly, 0.0, 0)[keep]
    df = _table(leader, _track(2, fx, fy, 0.0, 0))
    pairs, rep = extract_pairs(df)
    assert rep.candidates == 1 and len(pairs) == 1
    np.testing.assert_allclose(pairs[0].gap, 15.5, atol=1e-6)


def test_invalid_gaps_and_lateral_offsets_are_reported():
    n = int(20 * FPS)
    lx, ly = _straight(n, 95.0, 6.0)
    fx, fy = _straight(n, 0.0, 6.0)
    far = _table(_track(1, lx, ly, 0.0, 0), _track(2, fx, fy, 0.0, 0))
    pairs, rep = extract_pairs(far, PairOptions(max_gap_m=80.0))
    assert pairs == [] and rep.dropped == {"gap_above_max": 1}
    lx, ly = _straight(n, 30.0, 6.0, y0=0.0)
    side = _table(_track(1, lx, ly + 2.5, 0.0, 0), _track(2, fx, fy, 0.0, 0))
    pairs, rep = extract_pairs(side, PairOptions(max_lateral_m=1.5))
    assert pairs == [] and rep.dropped == {"lateral_offset_above_max": 1}


def test_smoothing_removes_noise_without_creep(tmp_path):
    """Box-centre noise of 0.1 m: the gap is unbiased and a stopped follower does not creep."""
    rng = np.random.default_rng(5)
    n = int(40 * FPS)
    lx = np.full(n, 30.0)
    fx = np.full(n, 22.0)  # both stopped: gap 8 − 4.5 = 3.5 m
    noise = lambda: rng.normal(0.0, 0.1, n)  # noqa: E731
    df = _table(
        _track(1, lx + noise(), noise(), rng.normal(0, 0.01, n), 0),
        _track(2, fx + noise(), noise(), rng.normal(0, 0.01, n), 0),
    )
    pairs, _ = extract_pairs(df, PairOptions(min_follower_speed_mps=0.0))
    p = pairs[0]
    assert abs(np.mean(p.gap) - 3.5) < 0.02
    assert abs(p.follower_front[-1] - p.follower_front[0]) < 0.1  # no accumulated creep
    assert np.all(np.diff(p.leader_front) >= 0)  # the replayed leader never reverses


def test_ordering_in_a_lane_and_classes():
    n = 10
    a = _track(1, np.full(n, 50.0), np.zeros(n), np.pi, 0)  # driving towards −x: 1 is behind 2
    b = _track(2, np.full(n, 40.0), np.zeros(n), np.pi, 0)
    links = find_links(_table(a, b))
    assert set(zip(links["follower"], links["leader"])) == {(1, 2)}
    classes = class_from_length(np.array([4.5, 5.2, 9.0, 12.0]))
    assert list(classes) == ["car", "suv", "truck", "bus"]


def test_bad_options_are_user_errors():
    with pytest.raises(UserInputError, match="min-duration"):
        PairOptions(min_duration_s=0).validate()
