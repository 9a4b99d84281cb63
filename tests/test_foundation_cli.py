"""The ``info`` command through both entry points (console script and ``python -m``)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from citysim_twin.testing.citysim_factory import (
    citysim_frame,
    make_tracks,
    write_csv,
    write_recording,
)

ENTRY_POINTS = {
    "console-script": [shutil.which("citysim-twin") or "citysim-twin"],
    "python-m": [sys.executable, "-m", "citysim_twin"],
}


def _run(entry, *args):
    return subprocess.run([*ENTRY_POINTS[entry], *args], capture_output=True, text=True,
                          timeout=120, check=False)


@pytest.fixture(scope="module")
def good_csv(tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "IntersectionA-01.csv"
    return write_csv(path, citysim_frame(make_tracks(n_vehicles=3, n_frames=30)))


@pytest.mark.parametrize("entry", sorted(ENTRY_POINTS))
def test_info_on_a_file_infers_the_site(entry, good_csv):
    out = _run(entry, "info", str(good_csv), "--json")
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout)
    assert info["site"]["name"] == "intersection_a"
    assert info["site"]["lane_polygons"] == 47
    rec = info["recording"]
    assert rec["vehicles"] == 3 and rec["rows"] == 90
    assert rec["files"][0]["lane_agreement"] == 1.0
    assert rec["fitted_px_per_m"] == pytest.approx(23.4, rel=1e-5)
    assert rec["georeference"]["wgs84_fit"]["max_m"] < 0.01


@pytest.mark.parametrize("entry", sorted(ENTRY_POINTS))
def test_missing_carCenterXft_exits_2_naming_the_column(entry, tmp_path):
    frame = citysim_frame(make_tracks(n_vehicles=2, n_frames=10)).drop(columns=["carCenterXft"])
    path = write_csv(tmp_path / "IntersectionA-01.csv", frame)
    out = _run(entry, "info", str(path))
    assert out.returncode == 2
    assert "carCenterXft" in out.stderr and "missing required column" in out.stderr
    assert "Traceback" not in out.stderr


def test_missing_column_is_named_even_when_the_file_name_does_not_tell_the_site(tmp_path):
    frame = citysim_frame(make_tracks(n_vehicles=2, n_frames=10)).drop(columns=["carCenterXft"])
    path = write_csv(tmp_path / "my_tracks.csv", frame)
    out = _run("python-m", "info", str(path))
    assert out.returncode == 2
    assert "carCenterXft" in out.stderr and "missing required column" in out.stderr
    good = write_csv(tmp_path / "other.csv", citysim_frame(make_tracks(n_vehicles=2, n_frames=10)))
    out = _run("python-m", "info", str(good))  # a valid header: the site is what is missing
    assert out.returncode == 2 and "--site" in out.stderr and "Traceback" not in out.stderr


def test_info_site_with_data_folder_text_output(tmp_path):
    root = write_recording(tmp_path / "rec", segments=2, n_frames=15)
    (root / "Signals").mkdir()
    (root / "Signals" / "IntersectionA-01-signal.csv").write_text(
        "startFrame,eventDuration,SBL,SBT,WBL,WBT,NBL,NBT,EBL,EBT\n"
        "0,10,r,g,r,r,r,g,r,r\n300,3,r,y,r,r,r,y,r,r\n")
    out = _run("console-script", "info", "intersection_a", "--data", str(root))
    assert out.returncode == 0, out.stderr
    assert "files       2: IntersectionA-01.csv, IntersectionA-02.csv" in out.stdout
    assert "signals     2 events in 1 file(s)" in out.stdout
    assert "47 polygons" in out.stdout


def test_strict_and_user_errors_exit_2(tmp_path, good_csv):
    frame = citysim_frame(make_tracks(n_vehicles=2, n_frames=10))
    frame.loc[2, "laneId"] = 7 if frame.loc[2, "laneId"] != 7 else 8
    path = write_csv(tmp_path / "IntersectionA-01.csv", frame)
    assert _run("python-m", "info", str(path)).returncode == 0  # a warning by default
    strict = _run("python-m", "info", str(path), "--strict")
    assert strict.returncode == 2 and "row 3, column 'laneId'" in strict.stderr
    unknown = _run("python-m", "info", "intersection_z")
    assert unknown.returncode == 2 and "unknown site" in unknown.stderr
    anon = write_csv(tmp_path / "data.csv", frame)
    nosite = _run("python-m", "info", str(anon))
    assert nosite.returncode == 2 and "--site" in nosite.stderr
    assert _run("python-m", "info", str(anon), "--site", "intersection_a").returncode == 0
    for out in (strict, unknown, nosite):
        assert "Traceback" not in out.stderr
