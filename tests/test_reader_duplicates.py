"""The CitySim reader on the raw files' known flaws: duplicate frames, NaN rows, gaps.

All data here is SYNTHETIC: tracks written through the package's CitySim writer from the format's
public description, with position noise, at two sites, then damaged the way raw detector output
is (repeated rows, displaced copies, dropped frames, a NaN cell).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from citysim_twin import tracks as tr
from citysim_twin.errors import DataValidationError
from citysim_twin.io.citysim import read_tracks
from citysim_twin.io.citysim.gaps import BRIDGE_TOLERANCE_M, PIECE_STRIDE
from citysim_twin.replay.plan import resample_tracks
from citysim_twin.safety.pet import build_pieces
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.citysim_factory import citysim_frame, make_tracks, write_csv
from citysim_twin.units import FT_TO_M

FPS = 30.0


def _read(path, site, **kw):
    return read_tracks(path, load_scenario(site), use_cache=False, **kw)


def _noisy(tracks: pd.DataFrame, seed: int, sigma_m: float = 0.15) -> pd.DataFrame:
    """``tracks`` with Gaussian position noise [m] (the maintainers state 10–20 cm)."""
    rng = np.random.default_rng(seed)
    out = tracks.copy()
    out["x"] += rng.normal(0.0, sigma_m, len(out))
    out["y"] += rng.normal(0.0, sigma_m, len(out))
    return out


def _turning_track(site: str, car_id: int, *, radius_m: float = 15.0, speed: float = 6.0,
                   seconds: float = 6.0, first_frame: int = 0) -> pd.DataFrame:
    """A vehicle turning left through 90°+ on a circle of ``radius_m`` at ``speed`` [m/s] around
    the image centre (canonical columns)."""
    scenario = load_scenario(site)
    w, h = scenario.frame_size_px
    cx, cy = scenario.georef.px_to_site(w / 2, h / 2)
    frames = np.arange(first_frame, first_frame + int(seconds * FPS))
    t = frames / FPS
    ang = -np.pi / 2 + speed * (t - t[0]) / radius_m  # counter-clockwise from the south
    return pd.DataFrame({
        "t": t, "frame": frames, "car_id": car_id,
        "x": float(cx) + radius_m * np.cos(ang), "y": float(cy) + radius_m * np.sin(ang),
        "heading": ang + np.pi / 2, "speed": speed, "length": 4.6, "width": 1.9,
    })


def _with_conflicting_copies(frame: pd.DataFrame, n: int, seed: int
                             ) -> tuple[pd.DataFrame, np.ndarray]:
    """``frame`` with ``n`` rows each given a copy displaced 1–10 m (an id switch or a second
    detection), the copy put before or after the true row at random; returns the damaged frame
    and, per damaged row, whether the true row comes first in the file."""
    rng = np.random.default_rng(seed)
    picked = np.sort(rng.choice(len(frame), n, replace=False))
    parts, true_first, start = [], [], 0
    for i in picked:
        row = frame.iloc[[i]]
        copy = row.copy()
        dist_ft = rng.uniform(1.0, 10.0) / FT_TO_M
        ang = rng.uniform(0, 2 * np.pi)
        for c in copy.columns:
            if c.endswith("Xft"):
                copy[c] += dist_ft * np.cos(ang)
            elif c.endswith("Yft"):
                copy[c] += dist_ft * np.sin(ang)
        first = bool(rng.random() < 0.5)
        parts += [frame.iloc[start:i], *((row, copy) if first else (copy, row))]
        true_first.append(first)
        start = i + 1
    parts.append(frame.iloc[start:])
    return pd.concat(parts, ignore_index=True), np.array(true_first)


@pytest.mark.parametrize("site", ["intersection_a", "intersection_b"])
def test_the_neighbour_rule_beats_keep_first(tmp_path, site):
    """On displaced copies at random file positions (some on consecutive frames of one vehicle),
    the neighbour rule keeps every true row; "keep the first" would keep it only where the true
    row came first (≈ 50 %)."""
    truth = _noisy(make_tracks(site, n_vehicles=6, n_frames=90, seed=5), seed=6)
    frame = citysim_frame(truth, site)
    damaged, true_first = _with_conflicting_copies(frame, 60, seed=7)
    df, report = _read(write_csv(tmp_path / "copies.csv", damaged), site)
    clean, _ = _read(write_csv(tmp_path / "IntersectionA-01.csv", frame), site)
    assert report.files[0].duplicates_conflicting == 60
    assert report.files[0].duplicates_exact == 0
    assert len(df) == len(clean)
    kept_true = np.isclose(df["x"].to_numpy(), clean["x"].to_numpy(), atol=1e-6)
    assert kept_true.all()  # every damaged (carId, frameNum) kept its true row
    assert 0.3 < true_first.mean() < 0.7  # what keep-first would score
    summary = [p for p in report.problems if "conflicting duplicate" in p.message]
    assert summary and summary[0].row is None and "60 conflicting" in summary[0].message


def test_conflicting_duplicate_names_both_rows_and_strict_refuses(tmp_path):
    site = "intersection_a"
    frame = citysim_frame(make_tracks(site, n_vehicles=3, n_frames=30, seed=2), site)
    row = 20  # 0-based: an inner frame of some vehicle
    copy = frame.iloc[[row]].copy()
    copy[["carCenterXft", "carCenterYft"]] += 12.0  # ≈ 5.2 m off
    damaged = pd.concat([frame.iloc[:row], copy, frame.iloc[row:]], ignore_index=True)
    path = write_csv(tmp_path / "conflict.csv", damaged)
    df, report = _read(path, site)
    hit = [p for p in report.problems if p.row == row + 1]  # the copy, data row 21, dropped
    assert hit and f"row {row + 2} kept" in hit[0].message and "ft from the neighbours" in hit[0].message
    assert report.files[0].duplicates_conflicting == 1
    assert len(df) == len(frame)
    with pytest.raises(DataValidationError, match="conflicting duplicate"):
        _read(path, site, strict=True)


def test_odd_duplicate_layouts(tmp_path):
    """A whole frame written twice (exact), three copies of one row, a copy at a vehicle's first
    frame (one neighbour), and a vehicle seen only once with two different rows."""
    site = "intersection_b"
    frame = citysim_frame(make_tracks(site, n_vehicles=4, n_frames=25, seed=9), site)
    whole = frame[frame.frameNum == frame.frameNum.iloc[40]]
    first_row = frame[frame.carId == 2].index[0]
    shifted = frame.loc[[first_row]].copy()
    shifted[["carCenterXft", "carCenterYft"]] -= 20.0
    single = frame.iloc[[0]].copy()
    single["carId"], single["frameNum"] = 99, 500
    single_other = single.copy()
    single_other["carCenterXft"] += 30.0
    damaged = pd.concat([shifted, frame, whole, frame.iloc[[7, 7]], single, single_other],
                        ignore_index=True)
    df, report = _read(write_csv(tmp_path / "odd.csv", damaged), site)
    rep = report.files[0]
    assert rep.duplicates_exact == len(whole) + 2
    assert rep.duplicates_conflicting == 2  # the shifted first frame, the single vehicle's 2nd
    assert not df.duplicated(["track_id", "frame"]).any()
    clean, _ = _read(write_csv(tmp_path / "IntersectionB-01.csv", frame), site)
    body = df[df.car_id != 99].reset_index(drop=True)
    pd.testing.assert_frame_equal(body, clean)  # the true first frame of car 2 was kept
    lone = df[df.car_id == 99]
    assert len(lone) == 1  # no neighbour: the first file row is kept
    kept_x = single["carCenterXft"].iloc[0] * FT_TO_M
    assert lone["x"].iloc[0] == pytest.approx(kept_x, abs=1e-6)


def _gap_file(tmp_path, site: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Three vehicles with a 2 s gap each: car 1 turning through the junction, car 2 driving
    straight, car 3 standing; car 2 also has one NaN row. Returns (written frame, truth)."""
    turning = _turning_track(site, 1)
    straight = (make_tracks(site, n_vehicles=1, n_frames=180, seed=4)
                .drop(columns=["track_id", "segment", "lane_id"]).assign(car_id=2))
    standing = straight.assign(car_id=3, speed=0.0, x=straight["x"].iloc[0] + 12.0,
                               y=straight["y"].iloc[0])
    truth = tr.conform(pd.concat([turning, straight, standing], ignore_index=True))
    truth = _noisy(truth, seed=3, sigma_m=0.05)
    frame = citysim_frame(truth, site)
    for car in (1, 2, 3):
        idx = frame.index[frame.carId == car]
        frame = frame.drop(index=idx[60:120])  # 60 frames = 2 s
    frame = frame.reset_index(drop=True)
    inner = frame.index[frame.carId == 2][20]
    frame.loc[inner, "carCenterYft"] = np.nan
    return frame, truth


def test_gaps_cut_a_turn_bridge_a_straight_drive_and_a_standing_car(tmp_path):
    site = "intersection_a"
    frame, _ = _gap_file(tmp_path, site)
    df, report = _read(write_csv(tmp_path / "gaps.csv", frame), site)
    rep = report.files[0]
    assert rep.gaps == 4  # three 2 s gaps and the NaN row's one-frame gap
    assert rep.gaps_split == 1
    pieces = df.groupby("car_id")["track_id"].unique()
    assert sorted(pieces[1]) == [1, 1 + PIECE_STRIDE]
    assert list(pieces[2]) == [2] and list(pieces[3]) == [3]
    assert (df["track_id"] % PIECE_STRIDE == df["car_id"]).all()
    pd.testing.assert_frame_equal(df, tr.conform(df))  # sorted by (segment, track_id, frame)
    cut = [p for p in report.problems if "track cut" in p.message]
    assert len(cut) == 1 and cut[0].column == "frameNum" and cut[0].row is not None
    assert float(cut[0].message.split("would be ")[1].split(" m")[0]) > BRIDGE_TOLERANCE_M
    with pytest.raises(DataValidationError, match="not bridged"):
        _read(write_csv(tmp_path / "gaps.csv", frame), site, strict=True)
    df.to_parquet(tmp_path / "canonical.parquet")  # e.g. tracks given back to conflicts --tracks
    again, _ = _read(tmp_path / "canonical.parquet", site)
    pd.testing.assert_series_equal(again["track_id"], df["track_id"])


def test_replay_and_conflicts_never_draw_the_chord_of_a_cut_turn(tmp_path):
    """End to end on the reader's output: the replay's resampling fills the straight and the
    standing car's gaps (marked interpolated) but puts no sample inside the turning car's gap;
    the conflicts' motion pieces never span it."""
    site = "intersection_a"
    frame, _ = _gap_file(tmp_path, site)
    df, _ = _read(write_csv(tmp_path / "gaps.csv", frame), site)
    gap_frames = {}
    for car, g in df.groupby("car_id"):
        f = g["frame"].to_numpy()
        i = int(np.argmax(np.diff(f)))
        gap_frames[car] = (int(f[i]), int(f[i + 1]))
    grid = resample_tracks(df, 3)
    for car, (lo, hi) in gap_frames.items():
        inside = grid[(grid.car_id == car) & (grid.frame > lo) & (grid.frame < hi)]
        if car == 1:
            assert inside.empty
        else:
            assert len(inside) >= 18 and inside["interpolated"].all()
    pieces = build_pieces(df)
    turning = np.isin(pieces.track, [1, 1 + PIECE_STRIDE])
    lo, hi = (f / FPS for f in gap_frames[1])
    spans = (pieces.t0[turning] < lo + 1e-9) & (pieces.t1[turning] > hi - 1e-9)
    assert not spans.any()


def test_a_sideways_jump_after_a_gap_is_cut_and_segments_keep_unique_ids(tmp_path):
    """An id switch (the track goes on 3.5 m to the side after 1 s) is cut; in the second file of
    a recording, the pieces get that segment's id block on top."""
    site = "intersection_b"
    truth = make_tracks(site, n_vehicles=2, n_frames=120, seed=8)
    frame = citysim_frame(truth, site)
    idx = frame.index[frame.carId == 1]
    heading = truth[truth.car_id == 1]["heading"].iloc[0]
    side_ft = 3.5 / FT_TO_M
    later = idx[90:]
    for c in frame.columns:
        if c.endswith("Xft"):
            frame.loc[later, c] += -np.sin(heading) * side_ft
        elif c.endswith("Yft"):
            frame.loc[later, c] -= np.cos(heading) * side_ft  # feet y = −site y
    frame = frame.drop(index=idx[60:90]).reset_index(drop=True)
    root = tmp_path / "rec" / "Trajectories"
    write_csv(root / "IntersectionB-01.csv", citysim_frame(make_tracks(site, seed=1), site))
    write_csv(root / "IntersectionB-02.csv", frame)
    df, report = _read(tmp_path / "rec", site)
    assert report.files[1].gaps_split == 1
    seg1 = df[df.segment == 1]
    assert sorted(seg1[seg1.car_id == 1].track_id.unique()) == [
        tr.TRACK_ID_STRIDE + 1, tr.TRACK_ID_STRIDE + 1 + PIECE_STRIDE]
    assert not df.duplicated(["track_id", "frame"]).any()
    assert df.groupby("track_id").segment.nunique().max() == 1
