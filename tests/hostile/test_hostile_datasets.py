"""Hostile input to the dataset readers (highD/inD "levelX", INTERACTION, SinD) through the CLI.

Every recording here is SYNTHETIC, written from each format's public column description (a few
road users on straight lanes, noise added), then damaged in one place the way real third-party
files are: one absurd cell (1e300, inf, empty, a frame of 2^63, a clock jumping 10^9 frames, an
outlier position 50 km away that would size the site frame and the lane-inference grids), a
header without rows, unparseable lane markings, a file of the right name with the wrong
delimiter or another dataset's columns. Each must be exit 2 naming the file, the row and the
column, in bounded memory, with no traceback and nothing written.
"""

from __future__ import annotations

import gzip
import hashlib
from pathlib import Path

import numpy as np
import pytest
from conftest import MEMORY_LIMIT_BYTES, leftovers

PEAK_MB = MEMORY_LIMIT_BYTES / 2**20
HIGHD_HEADER = "frame,id,x,y,width,height,xVelocity,yVelocity"


def write_highd(folder: Path, *, vehicles: int = 6, frames: int = 60, seed: int = 0) -> Path:
    """A SYNTHETIC highD recording (01_tracks/tracksMeta/recordingMeta) of ``vehicles`` cars on
    two lower lanes at 25 Hz (positions with 2 cm noise). Returns the folder."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    rows = [HIGHD_HEADER]
    meta = ["id,width,height,initialFrame,finalFrame,numFrames,class,drivingDirection"]
    for i in range(1, vehicles + 1):
        lane_y = 20.0 if i % 2 else 23.5
        for f in range(1, frames + 1):
            x = 10.0 + 1.2 * f + 7.0 * i + rng.normal(0, 0.02)
            y = lane_y + rng.normal(0, 0.02)
            rows.append(f"{f},{i},{x:.3f},{y:.3f},4.6,1.9,30.0,0.01")
        meta.append(f"{i},4.6,1.9,1,{frames},{frames},Car,2")
    (folder / "01_tracks.csv").write_text("\n".join(rows) + "\n")
    (folder / "01_tracksMeta.csv").write_text("\n".join(meta) + "\n")
    (folder / "01_recordingMeta.csv").write_text(
        "id,frameRate,locationId,speedLimit,month,weekDay,startTime,duration,"
        "totalDrivenDistance,totalDrivenTime,numVehicles,numCars,numTrucks,upperLaneMarkings,"
        'lowerLaneMarkings\n1,25,1,-1,09.2017,Tue,08:38,2.4,100,10,6,6,0,"8.5;12.2;16.0",'
        '"18.2;21.8;25.3"\n')
    return folder


def set_cell(path: Path, row: int, column: str, value: str) -> None:
    """Overwrite one cell (data row ``row``, 1-based, header excluded) of a CSV."""
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[row].split(",")
    cells[header.index(column)] = value
    lines[row] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


def assert_refused(run, tmp_path: Path, *needles: str) -> None:
    run.assert_user_error(*needles)
    assert run.peak_mb is not None and run.peak_mb < PEAK_MB, run.peak_mb
    assert leftovers(tmp_path / "out") == []


@pytest.mark.parametrize("column, value, needle", [
    ("x", "1e300", "1e+300"),
    ("x", "inf", "inf"),
    ("y", "", "missing value"),
    ("xVelocity", "-1e300", "-1e+300"),
    ("width", "1e300", "1e+300"),
    ("frame", str(2**63 - 1), str(2**63 - 1)),
    ("frame", "-7", "-7"),
    ("frame", "1000000000", "broken clock"),
    ("id", "-3", "-3"),
])
def test_highd_absurd_cell_is_refused_naming_row_and_column(cli, tmp_path, column, value,
                                                            needle):
    rec = write_highd(tmp_path / "rec")
    set_cell(rec / "01_tracks.csv", 17, column, value)
    run = cli("info", rec)
    assert_refused(run, tmp_path, "01_tracks.csv", "row 17", f"column '{column}'", needle)


def test_highd_outlier_position_does_not_size_the_lane_inference_grid(cli, tmp_path):
    # one row 50 km away diagonally: the site frame and the 2 m junction grid would be
    # 25 000 x 25 000 cells (gigabytes) built from it
    rec = write_highd(tmp_path / "rec")
    set_cell(rec / "01_tracks.csv", 33, "x", "50000")
    set_cell(rec / "01_tracks.csv", 33, "y", "-50000")
    run = cli("lanes", "infer", rec, "--out", "out")
    assert_refused(run, tmp_path, "01_tracks.csv", "row 33", "column 'x'", "median")


def test_highd_header_only_is_refused(cli, tmp_path):
    rec = write_highd(tmp_path / "rec")
    (rec / "01_tracks.csv").write_text(HIGHD_HEADER + "\n")
    run = cli("convert", rec, "--to", "citysim", "--out", "out")
    assert_refused(run, tmp_path, "01_tracks.csv", "no data rows")


@pytest.mark.parametrize("marks", ["8.5;abc;16.0", "8.5;1e300;16.0", "8.5;nan"])
def test_highd_bad_lane_markings_name_the_recording_meta(cli, tmp_path, marks):
    rec = write_highd(tmp_path / "rec")
    meta = rec / "01_recordingMeta.csv"
    meta.write_text(meta.read_text().replace("8.5;12.2;16.0", marks))
    run = cli("info", rec)
    assert_refused(run, tmp_path, "01_recordingMeta.csv", "row 1",
                   "column 'upperLaneMarkings'")


INFO = ["info", "REC"]


@pytest.mark.parametrize("damage, needle, command", [
    ("gzip", "compressed", INFO),
    ("empty", "empty file", INFO),
    ("semicolons", "separated by semicolons", INFO),
    ("tabs", "separated by tabs", INFO),
    ("ngsim columns", "found: Vehicle_ID", INFO),
    ("semicolons", "separated by semicolons", ["convert", "REC", "--to", "fcd", "--out", "out"]),
    ("empty", "empty file", ["lanes", "infer", "REC", "--out", "out"]),
])
def test_tracks_file_of_the_right_name_but_not_the_format_says_why(cli, tmp_path, damage,
                                                                   needle, command):
    rec = write_highd(tmp_path / "rec")
    tracks = rec / "01_tracks.csv"
    text = tracks.read_text()
    if damage == "gzip":  # truncated too: nothing may try to read it
        packed = gzip.compress(text.encode())
        tracks.with_name("01_tracks.csv.gz").write_bytes(packed[:len(packed) // 2])
        tracks.unlink()
        run = cli(*[rec if a == "REC" else a for a in command])
        assert_refused(run, tmp_path, "01_tracks.csv.gz", needle)
        return
    tracks.write_text({"empty": "", "semicolons": text.replace(",", ";"),
                       "tabs": text.replace(",", "\t"),
                       "ngsim columns": "Vehicle_ID,Frame_ID,Local_X,Local_Y\n1,1,2.0,3.0\n",
                       }[damage])
    run = cli(*[rec if a == "REC" else a for a in command])
    assert_refused(run, tmp_path, "01_tracks.csv", needle)


def write_ind(folder: Path) -> Path:
    """A SYNTHETIC inD recording (xCenter/yCenter/heading [deg], class in the tracks meta)."""
    folder.mkdir(parents=True)
    rows = ["recordingId,trackId,frame,trackLifetime,xCenter,yCenter,heading,width,length,"
            "xVelocity,yVelocity,xAcceleration,yAcceleration,lonVelocity,latVelocity,"
            "lonAcceleration,latAcceleration"]
    for i in range(4):
        for f in range(40):
            rows.append(f"7,{i},{f},{f},{20 + 0.5 * f:.2f},{-30.0 - 3.5 * i:.2f},0.0,1.8,4.5,"
                        "12.5,0.0,0,0,12.5,0,0,0")
    (folder / "07_tracks.csv").write_text("\n".join(rows) + "\n")
    meta = ["recordingId,trackId,initialFrame,finalFrame,numFrames,width,length,class"]
    meta += [f"7,{i},0,39,40,1.8,4.5,{'truck_bus' if i == 3 else 'car'}" for i in range(4)]
    (folder / "07_tracksMeta.csv").write_text("\n".join(meta) + "\n")
    (folder / "07_recordingMeta.csv").write_text(
        "recordingId,locationId,frameRate,speedLimit,weekday,startTime,duration,numTracks,"
        "numVehicles,numVRUs,latLocation,lonLocation,xUtmOrigin,yUtmOrigin,orthoPxToMeter\n"
        "7,2,25,13.89,Tuesday,8,1.6,4,4,0,50.78,6.06,293487.0,5629896.0,0.0127\n")
    return folder


def write_interaction(folder: Path) -> Path:
    """A SYNTHETIC INTERACTION recording: recorded_trackfiles/<SCENARIO>/vehicle_tracks_000.csv
    and pedestrian_tracks_000.csv (10 Hz, timestamps in ms)."""
    folder.mkdir(parents=True)
    rows = ["track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"]
    for i in range(1, 5):
        for f in range(1, 31):
            rows.append(f"{i},{f},{100 * f},car,{1000 + 0.8 * f:.2f},{990.0 + 3.5 * i:.2f},"
                        "8.0,0.0,0.0,4.5,1.8")
    (folder / "vehicle_tracks_000.csv").write_text("\n".join(rows) + "\n")
    peds = ["track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy"]
    peds += [f"P1,{f},{100 * f},pedestrian,{1010.0:.2f},{980 + 0.1 * f:.2f},0.0,1.0"
             for f in range(1, 21)]
    (folder / "pedestrian_tracks_000.csv").write_text("\n".join(peds) + "\n")
    return folder


@pytest.mark.parametrize("maker, file, row, column, value", [
    (write_ind, "07_tracks.csv", 9, "xCenter", "1e300"),
    (write_ind, "07_tracks.csv", 50, "heading", "nan"),
    (write_interaction, "vehicle_tracks_000.csv", 12, "y", "-inf"),
    (write_interaction, "vehicle_tracks_000.csv", 5, "timestamp_ms", str(10**12)),
    (write_interaction, "vehicle_tracks_000.csv", 6, "timestamp_ms", "637"),  # off the clock
    (write_interaction, "pedestrian_tracks_000.csv", 7, "x", "1e300"),
])
def test_other_formats_absurd_cell_names_file_row_column(cli, tmp_path, maker, file, row,
                                                         column, value):
    rec = maker(tmp_path / "recorded_trackfiles" / "DR_SYNTH")
    set_cell(rec / file, row, column, value)
    run = cli("info", rec)
    assert_refused(run, tmp_path, file, f"row {row}", f"column '{column}'")


@pytest.mark.parametrize("maker", [write_highd, write_ind, write_interaction])
def test_clean_synthetic_recordings_still_read(cli, tmp_path, maker):
    """The bounds refuse damage, not ordinary recordings (the checks' control case)."""
    rec = maker(tmp_path / "recorded_trackfiles" / "DR_SYNTH")
    run = cli("info", rec)
    assert run.code == 0, run.output[-3000:]


def write_interaction_with_map(root: Path) -> Path:
    """:func:`write_interaction` plus a SYNTHETIC Lanelet2 map ``DR_SYNTH.osm`` beside the
    tracks (four straight lanelets under the four cars, ``local_x``/``local_y`` node tags)."""
    from citysim_twin.testing.dataset_factory import write_lanelet2

    rec = write_interaction(root / "recorded_trackfiles" / "DR_SYNTH")
    xs = np.linspace(995.0, 1030.0, 5)
    lanes = [(np.column_stack([xs, np.full(5, 990 + 3.5 * i + 1.75)]),
              np.column_stack([xs, np.full(5, 990 + 3.5 * i - 1.75)]), "road")
             for i in range(1, 5)]
    write_lanelet2(rec / "DR_SYNTH.osm", lanes, local_tags=True)
    return rec


@pytest.mark.parametrize("old, new, needles", [
    ("k='local_x' v='995.0000'", "k='local_x' v='1e300'", ["node 1", "local_x 1e+300"]),
    ("k='local_x' v='995.0000'", "k='local_x' v='nan'", ["node 1", "local_x nan"]),
    ("k='local_x' v='995.0000'", "k='local_x' v='900000'", ["lane(s) [1]", "2000 m"]),
    ("<nd ref='1'/>", "<nd ref='99999'/>", ["relation 1", "node 99999 not in the map"]),
])
def test_lanelet2_map_with_an_absurd_or_dangling_node_is_refused(cli, tmp_path, old, new,
                                                                 needles):
    rec = write_interaction_with_map(tmp_path)
    osm = rec / "DR_SYNTH.osm"
    text = osm.read_text()
    assert old in text
    osm.write_text(text.replace(old, new, 1))
    run = cli("info", rec)
    assert_refused(run, tmp_path, "DR_SYNTH.osm", *needles)


def test_lanelet2_map_control_reads(cli, tmp_path):
    run = cli("info", write_interaction_with_map(tmp_path))
    assert run.code == 0, run.output[-3000:]
    assert "4 polygons" in run.stdout


NGSIM_HEADER = ("Vehicle_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Local_Y,Global_X,Global_Y,"
                "v_Length,v_Width,v_Class,v_Vel,v_Acc,Lane_ID")


def write_ngsim_csv(folder: Path) -> Path:
    """A SYNTHETIC NGSIM US-101 file (feet, 10 Hz, front centre, Global_Time in ms): four cars
    in lanes 1-4 for 5 s. Returns the folder."""
    folder.mkdir(parents=True)
    rows = [NGSIM_HEADER]
    for v in range(1, 5):
        for f in range(50):
            x, y = 6.0 + 12.0 * (v - 1), 100.0 + 5.0 * f + 10.0 * v
            rows.append(f"{v},{1000 + f},50,{1118846980200 + 100 * f},{x:.3f},{y:.3f},"
                        f"{6451000 + y:.3f},{1873000 + x:.3f},15.0,6.0,2,50.0,0.0,{v}")
    (folder / "trajectories-0750am-0805am.csv").write_text("\n".join(rows) + "\n")
    return folder


@pytest.mark.parametrize("row, column, value, needles", [
    (30, "Local_Y", "1e300", ["row 30", "column 'Local_Y'", "1e+300 ft"]),
    (31, "v_Vel", "nan", ["row 31", "column 'v_Vel'", "missing value"]),
    (32, "v_Width", "1e9", ["row 32", "column 'v_Width'"]),
    (33, "Local_X", "90000", ["row 33", "column 'Local_X'", "median"]),
    (34, "Global_Time", "1218846980200", ["road user", "broken frame clock"]),
])
def test_ngsim_absurd_cell_is_refused(cli, tmp_path, row, column, value, needles):
    rec = write_ngsim_csv(tmp_path / "US-101" / "vehicle-trajectory-data")
    set_cell(rec / "trajectories-0750am-0805am.csv", row, column, value)
    run = cli("info", rec)
    assert_refused(run, tmp_path, "trajectories-0750am-0805am.csv", *needles)


def test_ngsim_control_reads(cli, tmp_path):
    run = cli("info", write_ngsim_csv(tmp_path / "US-101" / "vehicle-trajectory-data"))
    assert run.code == 0, run.output[-3000:]


@pytest.mark.parametrize("vehicles", [1, 2, 3])
def test_lanes_infer_on_too_little_traffic_says_so(cli, tmp_path, vehicles):
    # two lanes; 3 vehicles leave one lane with 2 and the other with 1 (min_vehicles is 3)
    rec = write_highd(tmp_path / "rec", vehicles=vehicles, frames=100)
    run = cli("lanes", "infer", rec, "--out", "out")
    assert_refused(run, tmp_path, "too little traffic", "min_vehicles")


def test_lanes_infer_on_parked_vehicles_says_so(cli, tmp_path):
    rec = write_highd(tmp_path / "rec")
    tracks = rec / "01_tracks.csv"
    lines = tracks.read_text().splitlines()
    rows = [lines[0]]
    for line in lines[1:]:  # every car stands where it first was
        c = line.split(",")
        c[2], c[6], c[7] = str(10.0 + 7.0 * int(c[1])), "0.0", "0.0"
        rows.append(",".join(c))
    tracks.write_text("\n".join(rows) + "\n")
    run = cli("lanes", "infer", rec, "--out", "out")
    assert_refused(run, tmp_path, "no moving vehicles")


def test_lanes_infer_on_enough_traffic_writes_its_lanes(cli, tmp_path):
    """The control: three cars per lane are enough."""
    run = cli("lanes", "infer", write_highd(tmp_path / "rec", vehicles=6, frames=100),
              "--out", "out")
    assert run.code == 0, run.output[-3000:]
    assert "2 lane(s)" in run.stdout


def snapshot(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            if p.is_file() else "<dir>" for p in sorted(folder.rglob("*"))}


CTRL_C_BEFORE_SWAP = ("import citysim_twin.fileio as f\n"
                      "def stop(self):\n    raise KeyboardInterrupt\n"
                      "f.OutputSet.commit = stop\n")


@pytest.mark.parametrize("command", [["convert", "REC", "--to", "citysim", "--out", "out"],
                                     ["convert", "REC", "--to", "fcd", "--out", "out"],
                                     ["lanes", "infer", "REC", "--out", "out"]])
@pytest.mark.parametrize("fault", ["disk full", "ctrl-c"])
def test_wave2_output_sets_survive_a_failed_run(cli, tmp_path, command, fault):
    """A previous run's outputs stay as they were when the next run hits a full disk or Ctrl-C
    while writing its own (staged and swapped in at once); no staging folder is left."""
    rec = write_highd(tmp_path / "rec", vehicles=8, frames=120)
    args = [rec if a == "REC" else a for a in command]
    first = cli(*args)
    assert first.code == 0, first.output[-3000:]
    before = snapshot(tmp_path / "out")
    if fault == "disk full":
        run = cli(*args, file_size_limit=4000)
        run.assert_user_error("out/highd_01", "File too large", "unchanged")
    else:  # Ctrl-C once every new file is staged, just before the swap (a fast command
        # outruns a signal sent from outside)
        run = cli(*args, prelude=CTRL_C_BEFORE_SWAP)
        assert run.code == 130 and "Traceback" not in run.output, run.output[-3000:]
    assert snapshot(tmp_path / "out") == before


@pytest.mark.parametrize("content, needle", [
    (b"", "empty file"),
    (bytes(range(256)) * 20, "missing column(s) Vehicle_ID"),
], ids=["empty", "binary"])
def test_format_named_on_an_empty_or_binary_file(cli, tmp_path, content, needle):
    path = tmp_path / "data.csv"
    path.write_bytes(content)
    run = cli("info", path, "--format", "ngsim")
    assert_refused(run, tmp_path, "data.csv", needle)
    assert not any(ord(ch) < 32 and ch not in "\n\t" for ch in run.output)  # no raw bytes
    assert len(run.output) < 5000


def test_highd_tracks_meta_listing_a_track_twice_is_refused(cli, tmp_path):
    rec = write_highd(tmp_path / "rec")
    meta = rec / "01_tracksMeta.csv"
    lines = meta.read_text().splitlines()
    meta.write_text("\n".join([*lines, lines[1].replace(",Car,", ",Truck,")]) + "\n")
    run = cli("info", rec)
    assert_refused(run, tmp_path, "01_tracksMeta.csv", "row 7", "column 'id'", "track 1")


def test_highd_tracks_meta_with_a_header_only_reads_with_a_warning(cli, tmp_path):
    rec = write_highd(tmp_path / "rec")
    meta = rec / "01_tracksMeta.csv"
    meta.write_text(meta.read_text().splitlines()[0] + "\n")
    run = cli("info", rec)
    assert run.code == 0 and "Traceback" not in run.output, run.output[-3000:]
    assert "not in the tracks meta" in run.output and "car 6" in run.stdout
