"""Four loose ends users hit (SYNTHETIC fixtures written from each format's public description):
SinD lights on the tracks' clock, dataset errors naming the user's file, a user's ``--network``
never rebuilt over, a CitySim folder given as SITE."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from citysim_twin.cli import main
from citysim_twin.errors import display_path
from citysim_twin.io.signals import read_signals
from citysim_twin.pipeline.datasets import dataset_site, site_tracks
from citysim_twin.pipeline.georef import read_recording
from citysim_twin.scenario import SignalFormat
from citysim_twin.testing import dataset_factory as fx

SAMPLES = Path(__file__).resolve().parents[1] / "scenarios" / "samples"
CITY_LIGHTS = SignalFormat(lights={"Vehicle Traffic light 1": "NBT",
                                   "Vehicle Traffic light 2": "EBT"},
                           movements=("NBT", "EBT"), columns=("NBT", "EBT"))


def _late_light_file(path, first_ms: float = 27927.92793, cycle_ms: float = 30030.03) -> None:
    """A SinD ``Traffic_Lights.csv`` (the later cities' layout) whose first row is 27.9 s into
    the recording, as in the published Changchun file; RawFrameID offset as published."""
    rows = ["RawFrameID,timestamp(ms),Vehicle Traffic light 1,Vehicle Traffic light 2"]
    for k in range(6):
        t = first_ms + k * cycle_ms
        raw = int(round(t * fx.SIND_RAW_FPS / 1000.0)) + 900
        rows.append(f"{raw},{t:.5f},{k % 2},{(k + 1) % 2}")
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")


@pytest.fixture(scope="module")
def junction10():
    return fx.intersection_truth(duration_s=60.0, fps=10.0, seed=11)


@pytest.mark.parametrize("late_s", [0.0, 7.3])
def test_sind_lights_stay_on_the_tracks_clock(tmp_path, junction10, late_s):
    """The light file starts 27.9 s in; tracks (optionally starting late themselves) keep
    timestamp_ms as their clock after the 10 Hz resampling: a light row at 27.9 s is frame 279."""
    folder = tmp_path / "Data" / "Changchun" / "cc_1"
    truth = junction10[junction10["frame"] >= round(late_s * 10)]
    fx.write_sind(folder, truth, lights="city")
    _late_light_file(folder / "Traffic_Lights.csv")
    site = dataset_site(folder, root=tmp_path / "sites")
    fps = site.scenario.frame.fps
    assert fps == 10.0
    tracks = site_tracks(site)
    # the first vehicle row is late_s into the recording on both clocks
    assert tracks["frame"].min() == pytest.approx(round(late_s * 10 * 0.999), abs=1)
    assert np.allclose(tracks["t"], tracks["frame"] / fps)
    src = read_signals(folder / "Traffic_Lights.csv", CITY_LIGHTS, fps=fps)
    assert int(src.log.start_frame[0]) == 279  # 27.93 s at 10 Hz, not 0
    # a vehicle's sample at 40.0 s on the tracks' clock is the source row of 40.0 s
    raw = pd.read_csv(folder / "Veh_smoothed_tracks.csv")
    one = raw[raw["track_id"] == raw["track_id"].iloc[0]]
    row = one.iloc[len(one) // 2]
    k = int(round(row["timestamp_ms"] / 100.0))
    hit = tracks[(tracks["car_id"] == row["track_id"]) & (tracks["frame"] == k)]
    assert len(hit) == 1
    site_origin = site.info["frame_origin_local_m"]
    assert float(hit["x"].iloc[0]) + site_origin[0] == pytest.approx(row["x"], abs=0.3)


# ---- 2. dataset recordings: messages name the user's input, not the cache ------------------------
@pytest.fixture
def highd_folder(tmp_path):
    folder = tmp_path / "my_highd"
    fx.write_highd(folder, fx.freeway_truth(duration_s=12.0, fps=25.0, seed=21))
    return folder


def _converted(folder):
    return next((dataset_site(folder).folder / "Trajectories").glob("*.parquet"))


@pytest.mark.parametrize("command", ["info", "replay", "conflicts"])
def test_a_broken_converted_copy_is_named_by_the_users_folder(highd_folder, tmp_path, capsys,
                                                             command):
    """A converted copy with a bad column (a cache edited by hand or by an older version):
    every command names the user's folder, then the converted file, never the cache folder."""
    parquet = _converted(highd_folder)
    pd.read_parquet(parquet).drop(columns=["speed"]).to_parquet(parquet, index=False)
    args = [command, str(highd_folder)] + ([] if command == "info" else
                                           ["--out", str(tmp_path / "out")])
    assert main(args) == 2
    err = next(x for x in capsys.readouterr().err.splitlines() if x.startswith("error:"))
    assert err.startswith(f"error: {display_path(highd_folder)} (converted to "
                          f"Trajectories/{parquet.name}): ")
    assert "speed" in err and str(parquet.parent.parent) not in err
    assert not (tmp_path / "out" / "highd_01").exists()


def test_a_converted_copy_removed_from_the_cache_is_converted_again(highd_folder, tmp_path):
    _converted(highd_folder).unlink()
    assert main(["conflicts", str(highd_folder), "--out", str(tmp_path / "out")]) == 0


def test_the_recording_label_is_the_users_input(highd_folder, capsys):
    site = dataset_site(highd_folder)
    rec = read_recording(site.scenario)
    assert rec.label == display_path(highd_folder)
    assert main(["info", str(highd_folder)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("recording"))
    assert line.startswith(f"recording   {display_path(highd_folder)} (converted: ")


# ---- 3. --network FOLDER the user built: used as it is, never rebuilt over -----------------------
def test_a_users_build_is_used_as_it_is_and_a_stale_one_is_said(tmp_path, caplog):
    """`build intersection_a --data F --out out` programmes the recording's own signal log (not
    the bundled SYNTHETIC one); `--network out/intersection_a` with F reuses that build (it was
    rebuilt with the bundled log); after F's log changes it is still not rebuilt, and a warning
    names the log."""
    from citysim_twin.pipeline.common import load_site
    from citysim_twin.pipeline.georef import job_network

    data = tmp_path / "rec"
    shutil.copytree(SAMPLES / "intersection_a", data)  # SYNTHETIC sample, its own signal log
    out = tmp_path / "out"
    assert main(["build", "intersection_a", "--data", str(data), "--out", str(out)]) == 0
    folder = out / "intersection_a"
    files = {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}
    scenario = load_site("intersection_a")
    caplog.set_level(logging.WARNING)
    framed = job_network(scenario, read_recording(scenario, data), network=folder)
    assert framed.built.net_file == folder / "intersection_a.net.xml"
    assert framed.entry["stale"] == [] and not [r for r in caplog.records
                                              if "used as it is" in r.getMessage()]
    log_file = next((data / "Signals").glob("*.csv"))
    lines = log_file.read_text().splitlines()
    start, duration, *states = lines[2].split(",")
    lines[2] = ",".join([start, str(float(duration) + 0.5), *states])
    log_file.write_text("\n".join(lines) + "\n")
    framed = job_network(scenario, read_recording(scenario, data), network=folder)
    assert framed.entry["stale"] and "signal log" in framed.entry["stale"][0]
    warned = [r.getMessage() for r in caplog.records if "used as it is" in r.getMessage()]
    assert len(warned) == 1 and log_file.name in warned[0]
    assert {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()} == files


# ---- 4. a CitySim folder given as SITE ----------------------------------------------------------
@pytest.fixture
def citysim_folder(tmp_path):
    """A CitySim recording laid out as the release names it (``IntersectionA/Trajectories``):
    the SYNTHETIC intersection_a sample."""
    root = tmp_path / "CitySim" / "IntersectionA"
    for sub in ("Trajectories", "Signals"):
        shutil.copytree(SAMPLES / "intersection_a" / sub, root / sub)
    return root


def test_a_citysim_folder_as_site_is_its_sites_recording(citysim_folder, tmp_path):
    out = tmp_path / "out"
    assert main(["conflicts", str(citysim_folder / "Trajectories"), "--out", str(out)]) == 0
    rep = json.loads((out / "intersection_a" / "conflicts_report.json").read_text())
    assert rep["site"] == "intersection_a" and rep["events"] > 0
    assert rep["source"] == display_path(citysim_folder / "Trajectories")


@pytest.mark.parametrize("command", ["replay", "conflicts", "calibrate"])
def test_a_folder_of_no_known_site_says_what_to_do(citysim_folder, tmp_path, capsys, command):
    folder = citysim_folder.rename(tmp_path / "my_junction")
    out = tmp_path / "out"
    assert main([command, str(folder), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    shown = display_path(folder)
    assert "unknown site" not in err
    assert f"citysim-twin site init {shown} --name NAME" in err
    assert f"citysim-twin {command} SITE --data {shown}" in err
    # the sample's Lat/Lon are intersection_a's: named with the command to run
    assert f"`citysim-twin {command} intersection_a --data {shown}`" in err
    assert not out.exists()


def test_a_recording_as_site_and_data_is_refused(citysim_folder, tmp_path, capsys):
    assert main(["replay", str(citysim_folder), "--data", str(citysim_folder),
                 "--out", str(tmp_path / "out")]) == 2
    assert "give the site (name or .toml) as SITE" in capsys.readouterr().err
