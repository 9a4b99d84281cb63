"""Hostile recordings and lane files (issue 14, items 1, 2, 5 and the reader's part of 6).

Each case writes a small bad input next to the child's working folder, runs the real CLI under
the corpus's memory limit (:func:`conftest.run_cli`) and checks the exit code, that the message
names the file / row / column / polygon at fault, that no traceback was printed, the peak
memory, and that nothing was left behind:

* one absurd coordinate (10⁹ ft, 10³⁰⁸ ft, also 10⁹ m in a canonical track table) or a laneId
  of 10²⁰: reported with its row and value and dropped; refused under ``--strict``;
  ``conflicts`` and ``replay`` stay bounded;
* decompression bombs, truncated and bad-CRC ``.csv.gz`` (also through ``cosim --data``);
* a stationary car (every WGS84 fit point identical) in info, conflicts, export and cosim;
* a row with more fields than the header;
* lane files that lie: a 40,000-px triangle, coordinates ×10¹⁵, 0 / 4 / 10 polygons for 47.

The network of the commands that need one is built once per module (a shared cache).
"""

from __future__ import annotations

import gzip
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import MEMORY_LIMIT_BYTES, CliRun, leftovers

from citysim_twin.io.citysim import read_tracks
from citysim_twin.io.lanes import load_lane_polygons
from citysim_twin.paths import networks_dir, scenarios_dir
from citysim_twin.scenario import load_scenario

SITE = "intersection_a"
SAMPLE = scenarios_dir() / "samples" / SITE / "Trajectories" / "IntersectionA-01.csv.gz"
ROWS = 1200
"""Data rows of the small recording the cases start from (40 frames of the bundled sample)."""
BAD_ROW = 100
PEAK_MB = MEMORY_LIMIT_BYTES / 2**20


@pytest.fixture(scope="module")
def sample_lines() -> list[str]:
    """Header and the first :data:`ROWS` data rows of the bundled sample."""
    with gzip.open(SAMPLE, "rt", newline="") as fh:
        return [next(fh).rstrip("\n") for _ in range(ROWS + 1)]


@pytest.fixture(scope="module")
def network_cache(tmp_path_factory) -> dict[str, str]:
    """``env=`` of a run that shares one cache (the site's network) across this module."""
    return {"CITYSIM_TWIN_CACHE": str(tmp_path_factory.mktemp("shared-cache"))}


def with_cell(lines: list[str], row: int, column: str, value: str) -> list[str]:
    """``lines`` with data row ``row`` (1-based) of ``column`` set to ``value``."""
    header = lines[0].split(",")
    cells = lines[row].split(",")
    cells[header.index(column)] = value
    return [*lines[:row], ",".join(cells), *lines[row + 1:]]


def write_lines(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n")
    return path


def assert_bounded(run: CliRun) -> None:
    assert run.peak_mb is not None and run.peak_mb < PEAK_MB, (run.peak_mb, run.output[-2000:])


def assert_ok(run: CliRun, *needles: str) -> None:
    assert run.code == 0, f"exit {run.code}:\n{run.output[-3000:]}"
    assert "Traceback" not in run.output, run.output[-3000:]
    for needle in needles:
        assert needle in run.output, f"{needle!r} not in:\n{run.output[-3000:]}"
    assert_bounded(run)


def inputs_only(folder: Path, *names: str, outputs: str | None = None) -> None:
    """Nothing in ``folder`` but the case's inputs, the private cache and ``outputs``."""
    keep = ("cache",) if outputs is None else ("cache", outputs)
    left = [p for p in leftovers(folder) if p not in names and Path(p).parts[0] not in keep]
    assert left == [], left


def cell(lines: list[str], row: int, column: str) -> str:
    return lines[row].split(",")[lines[0].split(",").index(column)]


# --- item 1: one absurd value ----------------------------------------------------------------
@pytest.mark.parametrize("value, shown", [("1e9", "1e+09"), ("1e308", "1e+308")])
def test_absurd_coordinate_is_reported_with_its_row_and_dropped(cli, tmp_path, sample_lines,
                                                                 value, shown):
    data = write_lines(tmp_path / "absurd.csv",
                       with_cell(sample_lines, BAD_ROW, "carCenterXft", value))
    run = cli("info", SITE, "--data", data)
    assert_ok(run, f"absurd.csv, row {BAD_ROW}, column 'carCenterXft': {shown} is outside",
               f"{ROWS - 1}/{ROWS} rows kept")
    assert "nan" not in run.stdout  # the fits saw no absurd row
    run = cli("info", SITE, "--data", data, "--strict")
    run.assert_user_error(f"absurd.csv, row {BAD_ROW}, column 'carCenterXft'", shown)
    assert_bounded(run)
    run = cli("conflicts", SITE, "--tracks", data, "--out", tmp_path / "out")
    assert_ok(run)
    inputs_only(tmp_path, "absurd.csv", outputs="out")


def test_absurd_coordinate_replays(cli, tmp_path, sample_lines, network_cache):
    data = write_lines(tmp_path / "absurd.csv",
                       with_cell(sample_lines, BAD_ROW, "carCenterXft", "1e308"))
    run = cli("replay", SITE, "--data", data, "--out", tmp_path / "out", env=network_cache)
    assert_ok(run, "carCenterXft")


def test_absurd_coordinate_in_a_canonical_track_table(cli, tmp_path, sample_lines):
    csv = write_lines(tmp_path / "small.csv", sample_lines)
    tracks, _ = read_tracks(csv, load_scenario(SITE), use_cache=False)
    tracks.loc[BAD_ROW - 1, "x"] = 1e9
    tracks.to_parquet(tmp_path / "tracks.parquet")
    run = cli("conflicts", SITE, "--tracks", tmp_path / "tracks.parquet", "--out", tmp_path / "out")
    assert_ok(run, f"tracks.parquet, row {BAD_ROW}, column 'x': 1e+09 is outside")


def test_lane_id_beyond_int32_is_reported_as_written(cli, tmp_path, sample_lines):
    data = write_lines(tmp_path / "lane.csv", with_cell(sample_lines, BAD_ROW, "laneId", "1e20"))
    run = cli("info", SITE, "--data", data)
    assert_ok(run, f"lane.csv, row {BAD_ROW}, column 'laneId': 1e+20 is outside")
    assert "2147483648" not in run.output and "RuntimeWarning" not in run.output


def test_box_and_speed_out_of_range_are_named(cli, tmp_path, sample_lines):
    lines = with_cell(sample_lines, 10, "speed", "5000")
    for axis in "XY":  # corner 2 on corner 1: a box of length 0
        lines = with_cell(lines, 20, f"boundingBox2{axis}ft", cell(lines, 20, f"boundingBox1{axis}ft"))
    run = cli("info", SITE, "--data", write_lines(tmp_path / "odd.csv", lines), "--strict")
    run.assert_user_error("odd.csv, row 10, column 'speed': 5000 is outside",
                          "odd.csv, row 20, column 'boundingBox2Xft'",
                          "box length (corner 1 to 2) 0 is outside the physical range 0.3 .. 30 m")
    assert_bounded(run)


# --- item 2: decompression bombs ----------------------------------------------------------
def write_bomb(path: Path, header: str, decompressed_bytes: int) -> Path:
    """A gzip of CSV rows of zeros with the right field count, about 300:1: one 16 MiB
    member compressed once and repeated (gzip allows concatenated members)."""
    row = ",".join(["0"] * (header.count(",") + 1)) + "\n"
    block = (row * ((16 << 20) // len(row))).encode()
    member = gzip.compress(block, 9)
    with open(path, "wb") as fh:
        fh.write(gzip.compress((header + "\n").encode(), 9))
        for _ in range(decompressed_bytes // len(block) + 1):
            fh.write(member)
    return path


def test_decompression_bomb_is_refused_in_bounded_memory(cli, tmp_path, sample_lines):
    bomb = write_bomb(tmp_path / "bomb.csv.gz", sample_lines[0], 2_200_000_000)
    assert bomb.stat().st_size < 10_000_000
    run = cli("info", SITE, "--data", bomb)
    run.assert_user_error("bomb.csv.gz", "decompression bomb", "CITYSIM_TWIN_MAX_DECOMPRESSED")
    assert_bounded(run)
    inputs_only(tmp_path, "bomb.csv.gz")


def test_decompression_limits_are_overridable(cli, tmp_path, sample_lines):
    data = tmp_path / "ok.csv.gz"
    data.write_bytes(gzip.compress(("\n".join(sample_lines) + "\n").encode()))
    run = cli("info", SITE, "--data", data, env={"CITYSIM_TWIN_MAX_DECOMPRESSED_BYTES": "100000"})
    run.assert_user_error("ok.csv.gz", "expands past 100000 bytes")
    run = cli("info", SITE, "--data", data, env={"CITYSIM_TWIN_MAX_DECOMPRESSED_RATIO": "-1"})
    run.assert_user_error("CITYSIM_TWIN_MAX_DECOMPRESSED_RATIO")
    assert_ok(cli("info", SITE, "--data", data, env={"CITYSIM_TWIN_MAX_DECOMPRESSED_RATIO": "1"}),
              f"{ROWS}/{ROWS} rows kept")  # the 64 MiB floor: small files always pass


def damaged_gzips(folder: Path, lines: list[str]) -> dict[str, Path]:
    whole = gzip.compress(("\n".join(lines) + "\n").encode())
    bad_crc = bytearray(whole)
    bad_crc[-6] ^= 0xFF  # the CRC32 is bytes -8..-5 of the trailer
    out = {"truncated": whole[: len(whole) // 2], "bad CRC": bytes(bad_crc)}
    paths = {}
    for kind, content in out.items():
        paths[kind] = folder / f"{kind.replace(' ', '_')}.csv.gz"
        paths[kind].write_bytes(content)
    return paths


@pytest.mark.parametrize("kind, reason", [("truncated", "ended before"), ("bad CRC", "CRC")])
def test_damaged_gzip_is_exit_2_naming_the_file(cli, tmp_path, sample_lines, kind, reason):
    data = damaged_gzips(tmp_path, sample_lines)[kind]
    run = cli("info", SITE, "--data", data)
    run.assert_user_error(data.name, "damaged .gz data", reason)
    assert_bounded(run)


def test_damaged_gzip_through_cosim_data(cli, tmp_path, sample_lines, network_cache):
    data = damaged_gzips(tmp_path, sample_lines)["truncated"]
    run = cli("cosim", SITE, "--data", data, "--port", "0", "--accept-timeout", "1",
              "--max-steps", "2", "--out", tmp_path / "out", env=network_cache)
    run.assert_user_error(data.name, "damaged .gz data")
    assert_bounded(run)
    assert leftovers(tmp_path / "out") == []


# --- item 6, reader side: a stationary car, a ragged row ----------------------------------------
@pytest.fixture
def stationary(tmp_path, sample_lines) -> Path:
    """One car at one position in two frames: every WGS84 fit point is the same."""
    first = sample_lines[1].split(",")
    second = ["1", *first[1:]]
    return write_lines(tmp_path / "stationary.csv", [sample_lines[0], ",".join(first),
                                                     ",".join(second)])


def test_stationary_car_in_info_and_conflicts(cli, tmp_path, stationary):
    assert_ok(cli("info", SITE, "--data", stationary), "georeference not fitted")
    assert_ok(cli("conflicts", SITE, "--tracks", stationary, "--out", tmp_path / "out"))


def test_stationary_car_in_export_and_cosim(cli, tmp_path, stationary, network_cache):
    assert_ok(cli("export", SITE, "--tracks", stationary, "--format", "xodr",
                  "--out", tmp_path / "out", env=network_cache))
    assert_ok(cli("cosim", SITE, "--data", stationary, "--port", "0", "--accept-timeout", "1",
                  "--max-steps", "2", "--out", tmp_path / "out", env=network_cache))


def test_row_with_more_fields_than_the_header_is_an_error(cli, tmp_path, sample_lines):
    lines = list(sample_lines)
    lines[50] += ",7"
    run = cli("info", SITE, "--data", write_lines(tmp_path / "ragged.csv", lines))
    run.assert_user_error("ragged.csv, row 50", "49 field(s), expected 48")
    assert_bounded(run)


# --- item 5: lane files that lie --------------------------------------------------------------
def lane_file(path: Path, polygons: list[np.ndarray]) -> Path:
    """An official-layout lane file: a 1-D object array of int contours (N, 1, 2)."""
    arr = np.empty(len(polygons), dtype=object)
    for i, poly in enumerate(polygons):
        arr[i] = np.asarray(poly).reshape(-1, 1, 2)
    with open(path, "wb") as fh:
        np.save(fh, arr, allow_pickle=True)
    return path


def scenario_with_lanes(folder: Path, lanes: Path) -> Path:
    """intersection_a's scenario file with its lane file replaced (other paths made absolute)."""
    text = (scenarios_dir() / f"{SITE}.toml").read_text()
    text = text.replace('"../networks/', f'"{networks_dir()}/')
    text = text.replace('sample = "samples/', f'sample = "{scenarios_dir()}/samples/')
    text = re.sub(r'(?m)^file = ".*Lanes\.npy"', f'file = "{lanes}"', text)
    path = folder / f"{SITE}.toml"
    path.write_text(text)
    return path


def _real_polygons() -> list[np.ndarray]:
    lanes = load_scenario(SITE).lanes_path
    assert lanes is not None
    return [p.astype(np.int64) for p in load_lane_polygons(lanes)]


LYING_LANES = {
    "a 40,000 px triangle": (lambda real: [*real[:-1], np.array([[0, 0], [40_000, 0], [0, 40_000]])],
                             "lane 46 has a vertex at (40000, 0) px"),
    "coordinates x 1e15": (lambda real: [p * 10**15 for p in real], "lane 0 has a vertex"),
    "no polygon": (lambda real: [], "0 lane polygon(s), but the scenario's [lanes] count is 47"),
    "4 polygons": (lambda real: real[:4], "4 lane polygon(s)"),
    "10 polygons": (lambda real: real[:10], "10 lane polygon(s)"),
}


@pytest.mark.parametrize("case", list(LYING_LANES))
def test_lane_file_that_lies_is_refused_before_rasterising(cli, tmp_path, sample_lines, case):
    make, needle = LYING_LANES[case]
    lanes = lane_file(tmp_path / "Lying.npy", make(_real_polygons()))
    scenario = scenario_with_lanes(tmp_path, lanes)
    data = write_lines(tmp_path / "small.csv", sample_lines)
    run = cli("info", scenario, "--data", data)
    run.assert_user_error("Lying.npy", needle)
    assert_bounded(run)
    inputs_only(tmp_path, "Lying.npy", f"{SITE}.toml", "small.csv")
