"""The native reader accelerator (io/fastcsv + _fastcsv.c): same results as polars/numpy, safe
fallback on anything irregular, and the reader unchanged when the accelerator is off.

(The reader's bad-input tests in test_foundation_reader.py run with the accelerator on, so the
messages naming rows and columns are checked through the fallback path too.)"""

from __future__ import annotations

import logging
import shutil

import numpy as np
import pandas as pd
import polars as pl
import pytest

from citysim_twin.io import fastcsv, lanes
from citysim_twin.io.citysim import read_tracks
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.citysim_factory import citysim_frame, make_tracks, write_csv

SITE = "intersection_a"

HAS_COMPILER = shutil.which(fastcsv._compiler()[0]) is not None
pytestmark = pytest.mark.skipif(not HAS_COMPILER and not fastcsv.available(),
                                reason="no C compiler: the accelerator is optional")


def test_the_accelerator_builds_where_a_compiler_exists():
    """Where a C compiler exists (CI), the accelerator must compile and load: a broken C source
    would otherwise only show as a silently slower reader."""
    assert fastcsv.available()


@pytest.fixture
def native_off(monkeypatch):
    monkeypatch.setenv(fastcsv.ENV_SWITCH, "0")


def _write(tmp_path, text: str, name="t.csv"):
    path = tmp_path / name
    path.write_bytes(text.encode())
    return path


def _columns(path):
    header = path.read_text().splitlines()[0].split(",")
    return header, fastcsv.read_columns(path, header, header)


def test_numbers_are_the_same_doubles_as_polars(tmp_path):
    rng = np.random.default_rng(3)
    cells = ["0", "-0", "7", "-12", "3.25", "-0.001", ".5", "5.", "+1.5", "1e-05", "-2.5E+3",
             "123456789012345", "0.1234567890123456789", "98765.4321098765432", "1e300",
             "4.9e-324", "00012.50"]
    values = [f"{v:.{rng.integers(0, 9)}f}" for v in rng.normal(0, 1e4, 4000)]
    rows = [f"{a},{b},{c}" for a, b, c in zip(cells * 3, values, reversed(values))]
    path = _write(tmp_path, "a,b,c\n" + "\n".join(rows) + "\n")
    header, got = _columns(path)
    want = pl.read_csv(path, schema_overrides={n: pl.Float64 for n in header})
    for name in header:
        np.testing.assert_array_equal(got[name], want[name].to_numpy(), err_msg=name)
    assert np.signbit(got["a"][1])  # "-0" keeps its sign


@pytest.mark.parametrize("text", [
    "a,b\n1,2\r\n3,4\r\n",  # CRLF
    "a,b\n1,2\n3,4",  # no final newline
    "a,b\r\n1,2\r\n3,4",
])
def test_line_ends(tmp_path, text):
    _, got = _columns(_write(tmp_path, text))
    np.testing.assert_array_equal(got["a"], [1.0, 3.0])
    np.testing.assert_array_equal(got["b"], [2.0, 4.0])


@pytest.mark.parametrize("text", [
    "a,b\n1,\n", "a,b\n1,nan\n", "a,b\n1,x\n", 'a,b\n1,"2"\n', "a,b\n1,2,3\n", "a,b\n1\n",
    "a,b\n1,2\n\n3,4\n", "a,b\n1,2,\n", "a,b\n1,1e999\n", "a,b\n1,2 \n", "a,b\n-,2\n",
    "a,b\n1,1e\n", "a,b\n1,2\n3,4,\n",
])
def test_irregular_files_are_left_to_the_checking_readers(tmp_path, text):
    _, got = _columns(_write(tmp_path, text))
    assert got is None


def test_header_only_and_large_file_chunks(tmp_path):
    _, got = _columns(_write(tmp_path, "a,b\n"))
    assert got is not None and len(got["a"]) == 0
    n = 150_000  # > 1 MiB: split over threads at line boundaries
    a = np.arange(n, dtype=np.float64)
    text = "a,b\n" + "\n".join(f"{int(v)},{v / 8:.3f}" for v in a) + "\n"
    _, got = _columns(_write(tmp_path, text, "big.csv"))
    np.testing.assert_array_equal(got["a"], a)
    np.testing.assert_array_equal(got["b"], np.round(a / 8, 3))


def test_an_error_deep_in_a_big_file_is_found(tmp_path):
    rows = [f"{i},{i}" for i in range(150_000)]
    rows[120_000] = "120000,oops"
    _, got = _columns(_write(tmp_path, "a,b\n" + "\n".join(rows) + "\n"))
    assert got is None


def test_gather_order_median_and_raster_match_numpy():
    rng = np.random.default_rng(5)
    cols = [rng.normal(size=50_000) for _ in range(3)]
    perm = rng.permutation(50_000)
    for got, col in zip(fastcsv.gather(cols, perm), cols, strict=True):
        np.testing.assert_array_equal(got, col[perm])
    copies = [c.copy() for c in cols]
    for got, col in zip(fastcsv.gather(copies, perm, reuse=True), cols, strict=True):
        np.testing.assert_array_equal(got, col[perm])

    keys = rng.integers(3, 400, 200_000).astype(np.float64)
    np.testing.assert_array_equal(fastcsv.stable_order(keys), np.argsort(keys, kind="stable"))

    sizes = rng.integers(1, 9, 3000)
    starts = np.r_[0, np.cumsum(sizes)[:-1]]
    values = rng.normal(size=int(sizes.sum())).round(2)  # ties included
    groups = np.repeat(np.arange(len(sizes)), sizes)
    want = pd.Series(values).groupby(groups).median().to_numpy()[groups]
    np.testing.assert_array_equal(fastcsv.run_median(values, starts), want)


def test_lane_lookup_native_equals_the_polygon_rule(monkeypatch):
    scenario = load_scenario(SITE)
    polygons = lanes.load_lane_polygons(scenario.lanes_path)
    rng = np.random.default_rng(9)
    X = np.r_[rng.uniform(-50, 4200, 20_000), np.nan, np.inf, 3e9, -0.5]
    Y = np.r_[rng.uniform(-50, 2300, 20_000), 10.0, 10.0, 10.0, 10.0]
    native = lanes.lane_id_at(polygons, X, Y)
    monkeypatch.setenv(fastcsv.ENV_SWITCH, "0")
    plain = lanes.lane_id_at(polygons, X, Y)
    np.testing.assert_array_equal(native, plain)
    assert (native >= 0).sum() > 1000


def test_lane_raster_is_cached_on_disk(monkeypatch):
    scenario = load_scenario(SITE)
    polygons = lanes.load_lane_polygons(scenario.lanes_path)
    first = lanes.lane_raster(polygons)
    monkeypatch.setattr(lanes, "_RASTERS", {})
    monkeypatch.setattr(lanes.LaneRaster, "build", classmethod(lambda cls, p: pytest.fail("rebuilt")))
    again = lanes.lane_raster(polygons)
    assert (again.x0, again.y0) == (first.x0, first.y0)
    np.testing.assert_array_equal(again.labels, first.labels)


def test_reader_gives_identical_tables_with_and_without_the_accelerator(tmp_path, monkeypatch):
    scenario = load_scenario(SITE)
    frame = citysim_frame(make_tracks(SITE, n_vehicles=6, n_frames=50, seed=4), SITE)
    path = write_csv(tmp_path / "IntersectionA-01.csv", frame)
    fast, fast_rep = read_tracks(path, scenario, use_cache=False)
    monkeypatch.setenv(fastcsv.ENV_SWITCH, "0")
    slow, slow_rep = read_tracks(path, scenario, use_cache=False)
    pd.testing.assert_frame_equal(fast, slow, check_exact=True)
    assert fast_rep.describe() == slow_rep.describe()


def test_no_compiler_falls_back_quietly(tmp_path, monkeypatch, caplog):
    monkeypatch.setattr(fastcsv, "_state", {})
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    monkeypatch.setattr(fastcsv, "_library_path", lambda source: tmp_path / "native" / "x.so")
    with caplog.at_level(logging.INFO, logger="citysim_twin.io.fastcsv"):
        assert fastcsv.library() is None
    assert "unavailable" in caplog.text
    assert not list((tmp_path / "native").glob("*"))  # no half-written library left
    scenario = load_scenario(SITE)
    frame = citysim_frame(make_tracks(SITE, n_vehicles=2, n_frames=10, seed=1), SITE)
    df, _ = read_tracks(write_csv(tmp_path / "IntersectionA-01.csv", frame), scenario,
                        use_cache=False)
    assert len(df) == 20


def test_switch_off(native_off):
    assert fastcsv.library() is None


def test_distance_and_in_place_median_match_numpy():
    rng = np.random.default_rng(8)
    a, b, c, d = (rng.normal(0, 300, 100_000) for _ in range(4))
    np.testing.assert_array_equal(fastcsv.distance(a, b, c, d), np.sqrt((a - c) ** 2 + (b - d) ** 2))
    sizes = rng.integers(1, 30, 2000)
    starts = np.r_[0, np.cumsum(sizes)[:-1]]
    values = rng.normal(size=int(sizes.sum()))
    want = fastcsv.run_median(values, starts)
    got = fastcsv.run_median(values.copy(), starts, consume=True)
    np.testing.assert_array_equal(got, want)


def test_validation_passes_match_numpy():
    a = np.array([0.0, 3.0, -1.0, 7.0, 2.0])
    assert fastcsv.all_finite(a) and not fastcsv.all_finite(np.r_[a, np.nan])
    assert not fastcsv.all_finite(np.r_[a, -np.inf])
    assert fastcsv.all_integers_within(a, -np.inf, np.inf)
    assert fastcsv.all_integers_within(np.r_[a, np.nan], -1, 7)  # NaN: reported as missing
    assert not fastcsv.all_integers_within(np.r_[a, 2.5], -np.inf, np.inf)
    assert not fastcsv.all_integers_within(a, 0, 7)  # −1 outside the range
    assert fastcsv.distinct_small_integers(np.r_[a, a, np.nan]) == [0, 2, 3, 7]
    assert fastcsv.distinct_small_integers(np.r_[a, 70_000.0], 65535) is None


def test_sampled_columns_keep_every_kth_row_and_still_check_every_cell(tmp_path):
    n = 150_000
    text = "a,b\n" + "\n".join(f"{i},{i * 0.5}" for i in range(n)) + "\n"
    path = _write(tmp_path, text)
    got = fastcsv.read_columns(path, ["a", "b"], ["a", "b"], sampled={"b": 1000})
    stride = fastcsv.sample_stride(n, 1000)
    np.testing.assert_array_equal(got["a"], np.arange(n))
    np.testing.assert_array_equal(got["b"], np.arange(0, n, stride) * 0.5)
    bad = text.replace("\n7,3.5\n", "\n7,x\n")  # row 7 is not a sampled row
    assert fastcsv.read_columns(_write(tmp_path, bad, "bad.csv"), ["a", "b"], ["a", "b"],
                                sampled={"b": 1000}) is None


def test_heading_is_bit_identical_to_geo():
    from citysim_twin.geo import course_to_heading

    rng = np.random.default_rng(12)
    course = np.r_[rng.uniform(-720, 720, 200_000), 0.0, 180.0, -180.0, 360.0, 90.0, 270.0,
                   1e-12, -1e-12, 179.99999999999997]
    want = course_to_heading(course.copy())
    got = course.copy()
    assert fastcsv.course_to_heading_inplace(got)
    np.testing.assert_array_equal(got, want)
    assert np.array_equal(np.signbit(got), np.signbit(want))
