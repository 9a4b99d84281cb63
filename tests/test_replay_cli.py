"""``citysim-twin replay`` end to end on the bundled SYNTHETIC intersection_a sample."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from citysim_twin.cli import main
from citysim_twin.paths import scenarios_dir

REPORT_KEYS = {"mode", "vehicles_observed", "vehicles_replayed", "vehicles_lost", "teleports",
               "position_error_p99_m", "lane_agreement", "sim_seconds", "wall_seconds",
               "realtime_factor"}


@pytest.mark.slow
def test_replay_command_exact_and_model_on_the_bundled_sample(tmp_path, capsys):
    data = scenarios_dir() / "samples" / "intersection_a"
    out = tmp_path / "out"
    common = ["replay", "intersection_a", "--data", str(data), "--out", str(out),
              "--network", str(tmp_path / "net"), "--duration", "30"]
    assert main(common + ["--mode", "exact", "--fcd"]) == 0
    folder = out / "intersection_a"
    rep = json.loads((folder / "replay_report.json").read_text())
    assert REPORT_KEYS <= set(rep)
    assert rep["mode"] == "exact" and rep["targets"]["met"]
    assert rep["vehicles_lost"] == 0 and rep["teleports"] == 0
    assert rep["position_error_p99_m"] <= 0.05 and rep["lane_agreement"] >= 0.995
    assert rep["signals"]["source"] == "recording signal logs"
    assert (folder / "replay_fcd.xml").stat().st_size > 0
    sim = pd.read_parquet(folder / "replay_tracks.parquet")
    assert sim["track_id"].nunique() == rep["vehicles_replayed"]
    assert (sim["lane_id"] >= 0).mean() > 0.5  # CitySim lane polygons of the simulated boxes
    first = (folder / "replay_tracks.parquet").read_bytes()

    assert main(common + ["--mode", "model", "--compare"]) == 0
    rep = json.loads((folder / "replay_report.json").read_text())
    assert rep["compare"]["available"] and rep["compare"]["report"]["site"] == "intersection_a"
    assert REPORT_KEYS | {"travel_time_mae_s", "speed_rmse_mps"} <= set(rep)
    assert rep["mode"] == "model" and rep["travel_time_mae_s"] is not None
    assert (folder / "replay_vehicles.csv").is_file()
    assert not [p for p in folder.iterdir() if p.name.startswith(".")]  # no temp leftovers

    # same input, same output
    assert main(common + ["--mode", "exact"]) == 0
    assert (folder / "replay_tracks.parquet").read_bytes() == first


def test_bad_options_are_user_errors(tmp_path, capsys):
    assert main(["replay", "intersection_a", "--step-frames", "1", "--out", str(tmp_path)]) == 2
    assert "whole milliseconds" in capsys.readouterr().err
    assert main(["replay", "intersection_a", "--mode", "exact", "--compare",
                 "--out", str(tmp_path)]) == 2
    assert "use --mode model" in capsys.readouterr().err
