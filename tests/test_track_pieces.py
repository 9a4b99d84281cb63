"""A vehicle the reader cut at a gap (io/citysim/gaps.py) is several tracks of one (segment,
car_id): nothing may pair it with itself or lose its truth. SYNTHETIC fixtures: a turning
vehicle unseen for 2 s through the junction whose later piece crosses its own earlier path."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from citysim_twin import tracks as tr
from citysim_twin.calibration.pairs import PairOptions, extract_pairs
from citysim_twin.calibration.truth import load_truth
from citysim_twin.io.citysim import read_tracks
from citysim_twin.safety.analysis import analyse_conflicts
from citysim_twin.safety.pet import PetParams, pair_pet
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.citysim_factory import citysim_frame, write_csv

FPS = 10.0


def _track(car: int, piece: int, t0: float, x0: float, y0: float, heading: float, speed: float,
           seconds: float, segment: int = 0, lane: int = -1, rng=None) -> pd.DataFrame:
    n = int(round(seconds * FPS)) + 1
    t = t0 + np.arange(n) / FPS
    noise = rng.normal(0.0, 0.05, (2, n)) if rng is not None else np.zeros((2, n))
    return pd.DataFrame({
        "t": t, "frame": np.rint(t * FPS).astype(np.int32), "segment": segment,
        "track_id": tr.make_track_id(segment, car, piece), "car_id": car,
        "x": x0 + speed * np.cos(heading) * (t - t0) + noise[0],
        "y": y0 + speed * np.sin(heading) * (t - t0) + noise[1],
        "heading": heading, "speed": speed, "length": 4.6, "width": 1.9, "lane_id": lane})


@pytest.fixture
def turning_cut():
    """Car 5 drives east to the junction centre (0–3 s), is unseen for 2 s while it turns, and
    its later piece (5–8 s) drives north across its own earlier path at x ≈ 2 m (own PET ≈
    2.5 s); car 7 drives east over that crossing 3 s after the piece (a real PET ≈ 3 s)."""
    rng = np.random.default_rng(3)
    parts = [_track(5, 0, 0.0, -30.0, 0.0, 0.0, 10.0, 3.0, rng=rng),
             _track(5, 1, 5.0, 2.0, -10.0, np.pi / 2, 8.0, 3.0, rng=rng),
             _track(7, 0, 5.5, -40.0, 0.3, 0.0, 10.0, 5.0, rng=rng)]
    df = tr.conform(pd.concat(parts, ignore_index=True))
    df.attrs["fps"] = FPS
    return df


def test_no_pet_between_pieces_of_one_vehicle(turning_cut):
    pet = pair_pet(turning_cut, PetParams())
    pairs = set(zip(pet["track_a"], pet["track_b"], strict=True))
    assert not any(tr.same_vehicle(a, b) for a, b in pairs)
    piece = int(tr.make_track_id(0, 5, 1))
    assert (7, piece) in pairs or (piece, 7) in pairs  # the other vehicle still is paired
    row = pet[(pet["track_a"] == 7) | (pet["track_b"] == 7)]
    assert ((row["track_a"] == piece) | (row["track_b"] == piece)).any()


def test_track_id_arithmetic_of_pieces():
    tid = tr.make_track_id(np.array([0, 3, 3]), np.array([42, 42, 9_999_999]), np.array([2, 1, 0]))
    assert tr.vehicle_of(tid).tolist() == [42, 3 * 10**7 + 42, 3 * 10**7 + 9_999_999]
    assert tr.segment_of(tid).tolist() == [0, 3, 3]
    assert tr.piece_of(tid).tolist() == [2, 1, 0]
    conformed = tr.conform(pd.DataFrame({"track_id": tid, "segment": [0, 3, 3], **{
        c: 0 for c in ("t", "frame", "x", "y", "heading", "speed", "length", "width")}}))
    assert sorted(conformed["car_id"]) == [42, 42, 9_999_999]


def test_truth_reaches_every_piece(tmp_path):
    """calibration/truth.py matches by (segment, carId): the later piece of car 5 in segment 1
    gets the truck class and its IDM values."""
    (tmp_path / "ground_truth.json").write_text(json.dumps({"vehicles": {
        "flow.0": {"type": "truck", "idm": {"tau": 1.7},
                   "appears_in": [{"file": "Site-02.csv", "carId": 5}]},
        "flow.1": {"type": "car", "appears_in": [{"file": "Site-01.csv", "carId": 5}]}}}))
    truth = load_truth(tmp_path, {0: "Site-01.csv", 1: "Site-02.csv"})
    assert truth is not None
    later = int(tr.make_track_id(1, 5, 1))
    assert truth.vehicle_class[later] == "truck" and truth.idm[later]["tau"] == 1.7
    assert truth.vehicle_class.get(int(tr.make_track_id(0, 5, 3))) == "car"
    assert int(tr.make_track_id(2, 5)) not in truth.vehicle_class


def test_pairs_classes_and_no_self_pair(turning_cut):
    """A follower piece gets its vehicle's given class; no episode pairs pieces of one vehicle."""
    rng = np.random.default_rng(8)
    lead = _track(1, 0, 0.0, 0.0, 0.0, 0.0, 10.0, 12.0, lane=0, rng=rng)
    fol0 = _track(2, 0, 0.0, -20.0, 0.0, 0.0, 10.0, 5.0, lane=0, rng=rng)
    fol1 = _track(2, 1, 7.0, 50.0, 0.0, 0.0, 10.0, 5.0, lane=0, rng=rng)  # after a 2 s gap
    df = tr.conform(pd.concat([lead, fol0, fol1], ignore_index=True))
    df.attrs["fps"] = FPS
    pairs, _ = extract_pairs(df, PairOptions(min_duration_s=2.0), fps=FPS,
                          vehicle_class={2: "bus", 1: "car"})
    assert pairs and all(not tr.same_vehicle(p.leader_id, p.follower_id) for p in pairs)
    later = [p for p in pairs if p.follower_id == int(tr.make_track_id(0, 2, 1))]
    assert later and all(p.follower_class == "bus" for p in later)


def test_a_canonical_parquet_keeps_its_segments_and_pieces(tmp_path):
    """A replay-style table of two segments, both with a car 1 (one of them cut): read back,
    four tracks of three vehicles, not merged into segment 0."""
    scenario = load_scenario("intersection_a")
    w, h = scenario.frame_size_px
    x0, y0 = scenario.georef.px_to_site(np.array([w / 2]), np.array([h / 2]))
    parts = [_track(1, 0, 0.0, x0[0] - 20, y0[0], 0.0, 8.0, 2.0, segment=0),
             _track(1, 0, 0.0, x0[0], y0[0] - 20, np.pi / 2, 8.0, 2.0, segment=1),
             _track(1, 1, 4.0, x0[0], y0[0] + 20, np.pi / 2, 8.0, 2.0, segment=1),
             _track(2, 0, 0.0, x0[0] + 5, y0[0], 0.0, 8.0, 2.0, segment=1)]
    path = tmp_path / "replay_tracks.parquet"
    tr.conform(pd.concat(parts, ignore_index=True)).to_parquet(path, index=False)
    back, _ = read_tracks(path, scenario, use_cache=False)
    got = back.groupby("track_id")["segment"].first()
    assert len(got) == 4
    assert sorted(zip(tr.segment_of(got.index), tr.piece_of(got.index),
                      tr.vehicle_of(got.index) % tr.TRACK_ID_STRIDE, strict=True)) == \
        [(0, 0, 1), (1, 0, 1), (1, 0, 2), (1, 1, 1)]
    assert (got.to_numpy() == tr.segment_of(got.index)).all()


def test_the_reader_cuts_a_turn_and_conflicts_do_not_pair_its_pieces(tmp_path):
    """Through the CitySim reader: car 5 drives east into intersection_a's junction, is unseen
    for 2 s while turning, and reappears heading north across its own earlier path (the reader
    cuts it: a straight chord would not follow the turn); car 7 crosses the same point later."""
    scenario = load_scenario("intersection_a")
    fps = scenario.fps
    w, h = scenario.frame_size_px
    cx, cy = (float(v) for v in scenario.georef.px_to_site(w / 2, h / 2))

    def leg(car, t0, x0, y0, heading, speed, seconds):
        n = int(round(seconds * fps)) + 1
        t = t0 + np.arange(n) / fps
        return pd.DataFrame({"t": t, "frame": np.rint(t * fps).astype(int), "car_id": car,
                             "x": x0 + speed * np.cos(heading) * (t - t0),
                             "y": y0 + speed * np.sin(heading) * (t - t0), "heading": heading,
                             "speed": speed, "length": 4.6, "width": 1.9})

    # the turn: heading east, then north 2 s later (unseen in between)
    tracks = tr.conform(pd.concat([leg(5, 0.0, cx - 30, cy, 0.0, 10.0, 3.0),
                                   leg(5, 5.0, cx + 2, cy - 10, np.pi / 2, 8.0, 3.0),
                                   leg(7, 5.5, cx - 40, cy + 0.3, 0.0, 10.0, 5.0)],
                                  ignore_index=True))
    write_csv(tmp_path / "Trajectories" / "IntersectionA-01.csv", citysim_frame(tracks))
    read, _ = read_tracks(tmp_path, scenario, use_cache=False)
    pieces = read[read["car_id"] == 5]["track_id"].unique()
    assert len(pieces) == 2 and tr.same_vehicle(*pieces)  # the reader cut it
    events = analyse_conflicts(read, scenario).events
    pairs = list(zip(events["track_a"], events["track_b"], strict=True))
    assert pairs and not any(tr.same_vehicle(a, b) for a, b in pairs if b >= 0)
    assert any(7 in (a, b) and int(pieces.max()) in (a, b) for a, b in pairs)
