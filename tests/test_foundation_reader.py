"""CitySim trajectory reader: conversions, layouts, cache, and every kind of bad input."""

from __future__ import annotations

import bz2
import gzip
import shutil

import numpy as np
import pandas as pd
import pytest

from citysim_twin import tracks as tr
from citysim_twin.errors import DataValidationError, UserInputError
from citysim_twin.io import compressed
from citysim_twin.io.citysim import (
    GEOREF_ESTIMATE,
    GEOREF_FITTED,
    find_recording,
    header_problems,
    read_tracks,
)
from citysim_twin.io.schema import CITYSIM_COLUMNS, LATLON_COLUMNS
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.citysim_factory import (
    citysim_frame,
    make_tracks,
    write_csv,
    write_recording,
)
from citysim_twin.units import FT_TO_M, MPH_TO_MS

SITE = "intersection_a"


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(SITE)


@pytest.fixture(scope="module")
def truth():
    return make_tracks(SITE, n_vehicles=5, n_frames=40, seed=11)


@pytest.fixture
def frame(truth):
    return citysim_frame(truth, SITE)


def _read(path, scenario, **kw):
    return read_tracks(path, scenario, use_cache=False, **kw)


def _problem_at(problems, row, column):
    return [p for p in problems if p.row == row and p.column == column]


def test_factory_writes_the_exact_48_column_schema(tmp_path, frame):
    path = write_csv(tmp_path / "IntersectionA-01.csv", frame)
    header = path.read_text().splitlines()[0].split(",")
    assert header == list(CITYSIM_COLUMNS)


def test_round_trip_to_canonical_tracks(tmp_path, scenario, truth, frame):
    path = write_csv(tmp_path / "IntersectionA-01.csv", frame)
    df, report = _read(path, scenario)
    assert list(df.columns[: len(tr.BASE_COLUMNS)]) == list(tr.BASE_COLUMNS)
    assert tr.has_corners(df)
    for col, dtype in tr.BASE_COLUMNS.items():
        assert str(df[col].dtype) == dtype
    # sorted by (segment, track_id, frame)
    assert df.equals(df.sort_values(["segment", "track_id", "frame"]).reset_index(drop=True))
    m = truth.merge(df, on=["car_id", "frame"], suffixes=("", "_r"))
    assert len(m) == len(truth) == len(df)
    for col, tol in [("x", 1e-3), ("y", 1e-3), ("speed", 1e-3), ("length", 1e-3),
                     ("width", 1e-3), ("t", 1e-12)]:
        np.testing.assert_allclose(m[col + "_r"], m[col], atol=tol, err_msg=col)
    dh = np.angle(np.exp(1j * (m["heading_r"] - m["heading"])))
    assert np.abs(dh).max() < 1e-5
    f = report.files[0]
    assert f.rows == f.rows_kept == len(truth)
    assert f.vehicles == 5 and f.lane_agreement == 1.0 and not report.problems
    assert report.ft_per_px == pytest.approx(scenario.georef.ft_per_px, rel=1e-6)
    assert report.georef.fit is not None and report.georef.fit.max_m < 0.01
    assert not report.georef.approximate
    assert df.attrs["site"] == SITE and df.attrs["frame"] == "site"


def test_unit_conversions_on_one_row(tmp_path, scenario, frame):
    """x = Xft·0.3048, y = −Yft·0.3048, heading = −course, speed = mph·0.44704."""
    frame = frame.copy()
    for axis, value in (("X", 100.0), ("Y", 50.0)):  # move the box with its centre
        corners = [f"boundingBox{i}{axis}ft" for i in range(1, 5)]
        frame.loc[0, corners] += value - frame.loc[0, f"carCenter{axis}ft"]
    frame.loc[0, ["carCenterXft", "carCenterYft", "course", "speed"]] = [100.0, 50.0, 90.0, 10.0]
    path = write_csv(tmp_path / "IntersectionA-01.csv", frame)
    df, _ = _read(path, scenario)
    row = df[(df.car_id == frame.carId[0]) & (df.frame == frame.frameNum[0])].iloc[0]
    assert row.x == pytest.approx(100.0 * FT_TO_M)
    assert row.y == pytest.approx(-50.0 * FT_TO_M)
    assert row.heading == pytest.approx(-np.pi / 2)  # course 90 = image down = −y
    assert row.speed == pytest.approx(10.0 * MPH_TO_MS)


def test_aliases_gzip_latlon_optional_and_column_order(tmp_path, scenario, frame):
    frame = frame.drop(columns=list(LATLON_COLUMNS)).rename(
        columns={"carId": "carID", "frameNum": "frameNUM", "laneId": "laneNumber"})
    frame = frame[frame.columns[::-1]]  # by name, never by position
    plain = write_csv(tmp_path / "IntersectionA-02.csv", frame)
    gz = tmp_path / "IntersectionA-02.csv.gz"
    with open(plain, "rb") as src, gzip.open(gz, "wb") as dst:
        shutil.copyfileobj(src, dst)
    a, rep_a = _read(plain, scenario)
    b, _ = _read(gz, scenario)
    pd.testing.assert_frame_equal(a, b)
    assert rep_a.georef.approximate and rep_a.georef.fit is None  # no Lat/Lon: scenario's estimate
    assert not rep_a.problems


def test_parquet_in_citysim_schema_and_canonical(tmp_path, scenario, frame):
    csv = write_csv(tmp_path / "IntersectionA-01.csv", frame)
    raw = tmp_path / "IntersectionA-03.parquet"
    frame.to_parquet(raw)
    a, _ = _read(csv, scenario)
    b, _ = _read(raw, scenario)
    pd.testing.assert_frame_equal(a, b)
    canon = tmp_path / "canonical.parquet"
    a.to_parquet(canon)
    c, rep = _read(canon, scenario)
    pd.testing.assert_frame_equal(a, c, check_like=False)
    assert rep.files[0].vehicles == a.car_id.nunique()


def test_folder_layout_skips_and_signals(tmp_path, scenario):
    root = write_recording(tmp_path / "University@Alafaya", SITE, segments=2, n_frames=20)
    traj = root / "Trajectories"
    (traj / "._IntersectionA-01.csv").write_bytes(b"\x00\x05junk")
    (traj / "IntersectionA-01_located.csv").write_text("junk\n")
    (traj / "metadata.csv").write_text("junk\n")
    (root / "Signals").mkdir()
    sig = root / "Signals" / "IntersectionA-01-signal.csv"
    sig.write_text("startFrame,eventDuration,SBL,SBT,WBL,WBT,NBL,NBT,EBL,EBT\n0,5,r,g,r,r,r,g,r,r\n")
    rec = find_recording(tmp_path, scenario)  # parent folder: found through folder_names
    assert [p.name for p in rec.trajectory_files] == ["IntersectionA-01.csv", "IntersectionA-02.csv"]
    assert rec.signal_files == (sig,)
    assert rec.signal_for(rec.trajectory_files[0]) == sig
    assert find_recording(traj, scenario) == find_recording(root, scenario)
    df, report = read_tracks(tmp_path, scenario, use_cache=False)
    assert sorted(df.segment.unique()) == [0, 1]
    assert not df.duplicated(["track_id", "frame"]).any()
    assert (df.track_id // tr.TRACK_ID_STRIDE == df.segment).all()
    assert len(report.files) == 2
    with pytest.raises(UserInputError, match="no trajectory files"):
        find_recording(tmp_path / "University@Alafaya" / "Signals", scenario)


def test_cache_hit_and_invalidation(tmp_path, scenario, frame):
    path = write_csv(tmp_path / "IntersectionA-01.csv", frame)
    first, rep1 = read_tracks(path, scenario)
    second, rep2 = read_tracks(path, scenario)
    assert not rep1.files[0].cached and rep2.files[0].cached
    pd.testing.assert_frame_equal(first, second)
    assert rep2.describe()["georeference"] == rep1.describe()["georeference"]
    changed = frame.copy()
    changed["speed"] = changed["speed"] + 1.0
    write_csv(path, changed)
    third, rep3 = read_tracks(path, scenario)
    assert not rep3.files[0].cached
    assert (third.speed - first.speed).abs().min() == pytest.approx(MPH_TO_MS, rel=1e-6)


# ---- bad input ------------------------------------------------------------------------------
def test_missing_required_column_is_named(tmp_path, scenario, frame):
    path = write_csv(tmp_path / "IntersectionA-01.csv", frame.drop(columns=["carCenterXft", "speed"]))
    with pytest.raises(DataValidationError) as err:
        _read(path, scenario)
    assert {(p.column, p.row) for p in err.value.problems} == {("carCenterXft", None), ("speed", None)}
    assert f"{path}, column 'carCenterXft': missing required column" in str(err.value)


def test_duplicate_header_and_unknown_column(tmp_path, scenario, frame):
    dup = frame.copy()
    dup["carID"] = dup["carId"]  # alias of an existing column
    path = write_csv(tmp_path / "dup.csv", dup)
    with pytest.raises(DataValidationError, match="column 'carID': duplicate column"):
        _read(path, scenario)
    extra = frame.copy()
    extra["myNotes"] = 1.0
    path = write_csv(tmp_path / "extra.csv", extra)
    _, report = _read(path, scenario)
    assert [(p.column, p.message) for p in report.problems] == [("myNotes", "unknown column, ignored")]
    with pytest.raises(DataValidationError, match="myNotes"):
        _read(path, scenario, strict=True)


def test_wrong_types_name_every_row_and_column(tmp_path, scenario, frame):
    text = write_csv(tmp_path / "x.csv", frame).read_text().splitlines()
    header = text[0].split(",")
    cells = [line.split(",") for line in text[1:]]
    cells[2][header.index("carCenterXft")] = "abc"        # data row 3
    cells[6][header.index("speed")] = "fast"              # data row 7
    cells[9][header.index("carId")] = "3.5"               # data row 10: not an integer
    path = tmp_path / "bad_types.csv"
    path.write_text("\n".join([text[0]] + [",".join(c) for c in cells]) + "\n")
    with pytest.raises(DataValidationError) as err:
        _read(path, scenario)
    got = {(p.row, p.column) for p in err.value.problems}
    assert {(3, "carCenterXft"), (7, "speed")} <= got
    assert "not a number (e.g. 'abc')" in str(err.value)
    # after fixing the text cells, the non-integer id is reported
    cells[2][header.index("carCenterXft")] = "1.0"
    cells[6][header.index("speed")] = "1.0"
    path.write_text("\n".join([text[0]] + [",".join(c) for c in cells]) + "\n")
    with pytest.raises(DataValidationError) as err:
        _read(path, scenario)
    assert [(p.row, p.column) for p in err.value.problems] == [(10, "carId")]
    assert "not an integer" in str(err.value)


def test_ids_out_of_range(tmp_path, scenario, frame):
    frame = frame.copy()
    frame.loc[1, "carId"] = -4          # data row 2
    frame.loc[2, "frameNum"] = -1       # data row 3
    path = write_csv(tmp_path / "ids.csv", frame)
    with pytest.raises(DataValidationError) as err:
        _read(path, scenario)
    assert {(p.row, p.column) for p in err.value.problems} == {(2, "carId"), (3, "frameNum")}
    assert "outside the valid range" in str(err.value)


def test_ragged_row_is_reported(tmp_path, scenario, frame):
    lines = write_csv(tmp_path / "x.csv", frame).read_text().splitlines()
    lines[5] = ",".join(lines[5].split(",")[:-3])  # data row 5 lacks 3 fields
    path = tmp_path / "ragged.csv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataValidationError) as err:
        _read(path, scenario)
    assert [p.row for p in err.value.problems] == [5]
    assert "45 field(s), expected 48" in str(err.value)


def test_nan_rows_are_dropped_with_a_warning(tmp_path, scenario, frame):
    frame = frame.copy()
    frame.loc[3, "carCenterYft"] = np.nan   # data row 4
    frame.loc[8, "course"] = np.nan         # data row 9
    path = write_csv(tmp_path / "nan.csv", frame)
    df, report = _read(path, scenario)
    assert len(df) == len(frame) - 2
    assert _problem_at(report.problems, 4, "carCenterYft")
    assert _problem_at(report.problems, 9, "course")
    assert "row dropped" in str(report.problems[0])
    with pytest.raises(DataValidationError, match="row 4, column 'carCenterYft'"):
        _read(path, scenario, strict=True)


def test_exact_duplicate_row_is_dropped_and_strict_refuses(tmp_path, scenario, frame):
    dup = pd.concat([frame, frame.iloc[[4]]], ignore_index=True)  # data row len+1
    path = write_csv(tmp_path / "dup_rows.csv", dup)
    df, report = _read(path, scenario)
    ok, _ = _read(write_csv(tmp_path / "IntersectionA-01.csv", frame), scenario)
    pd.testing.assert_frame_equal(df, ok)
    assert report.files[0].duplicates_exact == 1 and report.files[0].duplicates_conflicting == 0
    hit = _problem_at(report.problems, len(dup), "frameNum")
    assert hit and "the same as row 5" in hit[0].message
    assert any("1 exact duplicate" in p.message and p.row is None for p in report.problems)
    with pytest.raises(DataValidationError) as err:
        _read(path, scenario, strict=True)
    assert (len(dup), "frameNum") in [(p.row, p.column) for p in err.value.problems]
    assert "exact duplicate" in str(err.value)


def test_frames_going_backwards_warn_and_are_sorted(tmp_path, scenario, frame):
    swapped = frame.copy()
    car = swapped.carId[0]
    rows = swapped.index[swapped.carId == car][:2]
    swapped.loc[rows[::-1]] = swapped.loc[rows].to_numpy()  # first two frames of `car` swapped
    path = write_csv(tmp_path / "backwards.csv", swapped)
    df, report = _read(path, scenario)
    back = [p for p in report.problems if "backwards" in p.message]
    assert [(p.row, p.column) for p in back] == [(int(rows[1]) + 1, "frameNum")]
    ok, _ = _read(write_csv(tmp_path / "IntersectionA-01.csv", frame), scenario)
    pd.testing.assert_frame_equal(df.drop(columns="lane_id"), ok.drop(columns="lane_id"))


def test_gaps_warn_with_row(tmp_path, scenario, frame):
    car = frame.carId[0]
    idx = frame.index[frame.carId == car]
    gapped = frame.drop(index=idx[10:13]).reset_index(drop=True)
    path = write_csv(tmp_path / "gaps.csv", gapped)
    _, report = _read(path, scenario)
    assert report.files[0].gaps == 1
    row = int(gapped.index[(gapped.carId == car)][10]) + 1
    hit = _problem_at(report.problems, row, "frameNum")
    assert hit and "jumps from frame" in hit[0].message
    with pytest.raises(DataValidationError, match="gap"):
        _read(path, scenario, strict=True)


def test_lane_id_disagreement_warns(tmp_path, scenario, frame):
    frame = frame.copy()
    wrong = 3 if frame.loc[6, "laneId"] != 3 else 4
    frame.loc[6, "laneId"] = wrong  # data row 7
    path = write_csv(tmp_path / "lanes.csv", frame)
    df, report = _read(path, scenario)
    assert report.files[0].lane_agreement == pytest.approx(1 - 1 / len(frame))
    hit = _problem_at(report.problems, 7, "laneId")
    assert hit and f"laneId {wrong} but the polygon test gives" in hit[0].message
    kept = df[(df.car_id == frame.carId[6]) & (df.frame == frame.frameNum[6])]
    assert kept.lane_id.tolist() == [wrong]  # the file's laneId is kept, only reported


def test_every_problem_of_every_file_is_collected(tmp_path, scenario, frame):
    root = tmp_path / "rec"
    a = frame.drop(columns=["carCenterXft"])
    b = frame.astype({"carId": float})
    b.loc[5, "carId"] = 2.5  # not an integer: an error (a duplicate row is only a warning)
    write_csv(root / "Trajectories" / "IntersectionA-01.csv", a)
    write_csv(root / "Trajectories" / "IntersectionA-02.csv", b)
    with pytest.raises(DataValidationError) as err:
        _read(root, scenario)
    files = {p.file.rsplit("/", 1)[-1] for p in err.value.problems}
    assert files == {"IntersectionA-01.csv", "IntersectionA-02.csv"}
    dup = pd.concat([frame, frame.iloc[[0]]], ignore_index=True)
    write_csv(root / "Trajectories" / "IntersectionA-01.csv", dup)
    with pytest.raises(DataValidationError) as err:
        _read(root, scenario, strict=True)  # strict: the duplicate's warning is an error too
    files = {p.file.rsplit("/", 1)[-1] for p in err.value.problems}
    assert files == {"IntersectionA-01.csv", "IntersectionA-02.csv"}


def test_missing_source_and_empty_file(tmp_path, scenario):
    with pytest.raises(UserInputError, match="no such file or folder"):
        _read(tmp_path / "nope.csv", scenario)
    header_only = tmp_path / "header_only.csv"
    header_only.write_text(",".join(CITYSIM_COLUMNS) + "\n")
    with pytest.raises(DataValidationError, match="no usable trajectory row"):
        _read(header_only, scenario)
    empty = tmp_path / "empty.csv"
    empty.write_bytes(b"")
    with pytest.raises(DataValidationError, match="empty file: no header line"):
        _read(empty, scenario)


# ---- layouts of plain CSV text and where the georeference comes from ---------------------------
@pytest.mark.parametrize("newline,final", [("\r\n", True), ("\n", False), ("\r\n", False)])
def test_line_ends_and_no_final_newline_read_the_same(tmp_path, scenario, frame, newline, final):
    lf = write_csv(tmp_path / "IntersectionA-01.csv", frame)
    want, want_rep = _read(lf, scenario)
    lines = lf.read_text().splitlines()
    other = tmp_path / "IntersectionA-02.csv"
    other.write_bytes((newline.join(lines) + (newline if final else "")).encode())
    got, got_rep = _read(other, scenario)
    pd.testing.assert_frame_equal(got, want, check_exact=True)
    assert [p.message for p in got_rep.problems] == [p.message for p in want_rep.problems]


def test_missing_cells_and_text_cells_are_found_deep_in_a_multi_block_file(tmp_path, scenario):
    """A file of several MiB (several parser blocks): the row numbers stay file rows."""
    big = citysim_frame(make_tracks(SITE, n_vehicles=40, n_frames=500, seed=2), SITE)
    text = write_csv(tmp_path / "big.csv", big).read_text().splitlines()
    header = text[0].split(",")
    cells = [line.split(",") for line in text[1:]]
    cells[15_000][header.index("speed")] = ""  # data row 15001: dropped with a warning
    path = tmp_path / "holes.csv"
    path.write_text("\n".join([text[0]] + [",".join(c) for c in cells]) + "\n")
    assert path.stat().st_size > 4 * 2**20
    df, report = _read(path, scenario)
    assert len(df) == len(big) - 1 and _problem_at(report.problems, 15_001, "speed")
    cells[18_000][header.index("course")] = "oops"  # data row 18001: an error
    path.write_text("\n".join([text[0]] + [",".join(c) for c in cells]) + "\n")
    with pytest.raises(DataValidationError) as err:
        _read(path, scenario)
    assert [(p.row, p.column) for p in err.value.problems] == [(18_001, "course")]


def test_duplicates_name_the_later_file_row_wherever_they_are(tmp_path, scenario, frame):
    """A duplicate (carId, frameNum) row is reported (and dropped) at the later file row, also
    when the duplicate comes first in frame order."""
    later = frame.iloc[[10]].copy()
    dup = pd.concat([frame.iloc[:3], later, frame.iloc[3:]], ignore_index=True)  # row 4 = row 11
    path = write_csv(tmp_path / "dup_early.csv", dup)
    _, report = _read(path, scenario)
    dups = [p for p in report.problems if p.row and "the same as row" in p.message]
    assert [(p.row, p.column) for p in dups] == [(12, "frameNum")]
    assert "the same as row 4" in dups[0].message
    with pytest.raises(DataValidationError) as err:
        _read(path, scenario, strict=True)
    assert (12, "frameNum") in [(p.row, p.column) for p in err.value.problems]


def test_georef_source_says_fitted_or_scenario_estimate(tmp_path, scenario, frame):
    fitted = write_csv(tmp_path / "IntersectionA-01.csv", frame)
    _, report = _read(fitted, scenario)
    assert report.georef_source == GEOREF_FITTED == "fitted"
    assert report.describe()["georef_source"] == "fitted" == report.to_dict()["georef_source"]
    canon = tmp_path / "canonical.parquet"
    _read(fitted, scenario)[0].to_parquet(canon)
    _, report = _read(canon, scenario)  # nothing fitted from a canonical table
    assert report.georef_source == GEOREF_ESTIMATE == "scenario estimate"
    assert report.georef is scenario.georef


def test_header_problems_without_a_site(tmp_path, frame):
    ok = write_csv(tmp_path / "IntersectionA-01.csv", frame)
    assert header_problems(ok) == []
    bad = write_csv(tmp_path / "bad.csv", frame.drop(columns=["speed"]))
    assert [(p.column, p.message) for p in header_problems(bad)] == [
        ("speed", "missing required column")]


def test_both_parsers_give_the_same_doubles(tmp_path, scenario, frame):
    """A missing cell sends a file to the checking parser (pyarrow); its table is the fast
    parser's (polars) table of the clean file, bit for bit, minus the dropped row."""
    clean = write_csv(tmp_path / "IntersectionA-01.csv", frame)
    want, _ = _read(clean, scenario)
    extra = frame.iloc[[0]].copy()
    extra["carId"] = frame["carId"].max() + 1
    extra["speed"] = np.nan
    holes = write_csv(tmp_path / "IntersectionA-02.csv", pd.concat([frame, extra]))
    got, report = _read(holes, scenario)
    assert [(p.row, p.column) for p in report.problems] == [(len(frame) + 1, "speed")]
    pd.testing.assert_frame_equal(got, want, check_exact=True)


# --- hostile values and compressed files (issue 14) --------------------------------------------
@pytest.mark.parametrize("column, value", [
    ("carCenterXft", 1e9), ("carCenterY", -1e308), ("speed", 500.0), ("course", 1e20),
    ("laneId", 1e20), ("boundingBox3Yft", 1e6), ("carCenterLat", 95.0),
])
def test_a_value_outside_its_physical_range_is_reported_and_dropped(tmp_path, scenario, frame,
                                                                      column, value):
    bad = frame.copy()
    bad[column] = bad[column].astype(float)  # laneId 1e20 is no int64
    bad.loc[7, column] = value
    path = write_csv(tmp_path / "IntersectionA-01.csv", bad)
    df, report = _read(path, scenario)
    assert len(df) == len(frame) - 1
    hits = _problem_at(report.problems, 8, column)
    assert hits and hits[0].message.startswith(f"{value:.6g}"), hits  # the value as written
    assert "is outside the physical range" in hits[0].message
    with pytest.raises(DataValidationError) as err:
        _read(path, scenario, strict=True)
    assert _problem_at(err.value.problems, 8, column)


def test_box_sides_are_range_checked(tmp_path, scenario, frame):
    bad = frame.copy()
    bad.loc[3, ["boundingBox2Xft", "boundingBox2Yft"]] = bad.loc[3, ["boundingBox1Xft",
                                                                     "boundingBox1Yft"]].to_numpy()
    df, report = _read(write_csv(tmp_path / "IntersectionA-01.csv", bad), scenario)
    assert len(df) == len(frame) - 1
    corner = f"{bad.loc[3, 'boundingBox2Xft']:.6g}"
    assert [p.message for p in _problem_at(report.problems, 4, "boundingBox2Xft")] == [
        f"{corner}: box length (corner 1 to 2) 0 is outside the physical range 0.3 .. 30 m; "
        "row dropped"]


def test_valid_data_is_inside_every_physical_range(tmp_path, scenario, frame):
    df, report = _read(write_csv(tmp_path / "IntersectionA-01.csv", frame), scenario)
    assert len(df) == len(frame) and not report.problems


def test_more_fields_than_the_header_is_an_error_on_the_fast_path(tmp_path, scenario, frame):
    lines = write_csv(tmp_path / "ok.csv", frame).read_text().splitlines()
    lines[5] += ",1"
    path = tmp_path / "IntersectionA-01.csv"
    path.write_text("\n".join(lines) + "\n\n")  # a blank line at the end stays fine
    with pytest.raises(DataValidationError) as err:
        _read(path, scenario)
    assert [p.row for p in err.value.problems] == [5]
    assert "49 field(s), expected 48" in err.value.problems[0].message


def test_stationary_car_keeps_the_scenario_georeference(tmp_path, scenario, frame):
    still = frame.iloc[[0, 0]].copy()
    still["frameNum"] = [0, 1]
    df, report = _read(write_csv(tmp_path / "IntersectionA-01.csv", still), scenario)
    assert len(df) == 2 and report.georef.approximate
    assert any("georeference not fitted" in p.message for p in report.problems)


def test_gzip_is_read_in_bounds_and_damage_is_named(tmp_path, scenario, frame):
    plain = write_csv(tmp_path / "IntersectionA-01.csv", frame)
    gz = tmp_path / "IntersectionA-02.csv.gz"
    gz.write_bytes(gzip.compress(plain.read_bytes()))
    pd.testing.assert_frame_equal(_read(plain, scenario)[0], _read(gz, scenario)[0])
    cut = tmp_path / "IntersectionA-03.csv.gz"
    cut.write_bytes(gz.read_bytes()[:-20])
    with pytest.raises(UserInputError, match=r"IntersectionA-03\.csv\.gz: damaged \.gz data"):
        _read(cut, scenario)


def test_bounded_decompression_api(tmp_path, monkeypatch):
    plain = b"a,b\n" + b"1,2\n" * 50_000
    gz = tmp_path / "x.csv.gz"
    gz.write_bytes(gzip.compress(plain))
    assert compressed.read_bounded(gz) == plain
    assert compressed.copy_bounded(gz, tmp_path / "x.csv") == len(plain)
    assert (tmp_path / "x.csv").read_bytes() == plain
    with compressed.open_bounded(tmp_path / "x.csv") as fh:  # plain files as they are
        assert fh.read(4) == b"a,b\n"
    tight = compressed.DecompressionLimits(max_bytes=1000)
    with pytest.raises(compressed.DecompressionLimitError, match="expands past 1000 bytes"):
        compressed.read_bounded(gz, tight)
    ratio = compressed.DecompressionLimits(max_ratio=2.0, floor_bytes=0)
    assert ratio.allowed_bytes(gz.stat().st_size) == 2 * gz.stat().st_size
    with pytest.raises(compressed.DecompressionLimitError):
        compressed.read_bounded(gz, ratio)
    monkeypatch.setenv(compressed.MAX_BYTES_ENV, "5000")
    monkeypatch.setenv(compressed.MAX_RATIO_ENV, "7.5")
    assert compressed.DecompressionLimits.from_env() == compressed.DecompressionLimits(
        max_bytes=5000, max_ratio=7.5)
    monkeypatch.setenv(compressed.MAX_BYTES_ENV, "lots")
    with pytest.raises(UserInputError, match=compressed.MAX_BYTES_ENV):
        compressed.DecompressionLimits.from_env()
    bz = tmp_path / "x.osm.bz2"
    bz.write_bytes(bz2.compress(plain))
    assert compressed.read_bounded(bz, compressed.DecompressionLimits()) == plain
    bz.write_bytes(b"not bzip2 at all")
    with pytest.raises(UserInputError, match=r"x\.osm\.bz2: damaged \.bz2 data"):
        compressed.read_bounded(bz, compressed.DecompressionLimits())


def test_canonical_table_rows_outside_the_physical_ranges_are_dropped(tmp_path, scenario, frame):
    tracks, _ = _read(write_csv(tmp_path / "IntersectionA-01.csv", frame), scenario)
    bad = tracks.copy()
    bad.loc[4, "y"] = -1e12
    bad.loc[9, "c2x"] = bad.loc[9, "x"] + 500.0
    bad.to_parquet(tmp_path / "canonical.parquet")
    df, report = _read(tmp_path / "canonical.parquet", scenario)
    assert len(df) == len(tracks) - 2
    found = sorted((p.row, p.column) for p in report.problems)
    assert found == [*((5, f"c{i}y") for i in range(1, 5)), (5, "y"), (10, "c2x")]  # file rows
    pd.testing.assert_frame_equal(df, tracks.drop(index=[4, 9]).reset_index(drop=True))
