"""``citysim-twin conflicts``: outputs, determinism, bad input, comparison; the bundled sample."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from citysim_twin.cli import main
from citysim_twin.safety.analysis import analyse_conflicts
from citysim_twin.safety.comparison import compare_conflicts
from citysim_twin.safety.scenes import crossing_traffic
from citysim_twin.scenario import load_scenario

FILES = ("conflict_events.parquet", "conflict_events.csv", "conflicts_report.json",
         "heatmap_ttc.png", "heatmap_pet.png", "dist_min_ttc.png", "dist_min_pet.png")


@pytest.fixture(scope="module")
def track_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("tracks") / "scene.parquet"
    crossing_traffic(0.5, seed=3).to_parquet(path, index=False)
    return path


def test_cli_writes_events_report_and_plots_deterministically(track_file, tmp_path, capsys):
    for run in ("a", "b"):
        assert main(["-q", "conflicts", "intersection_a", "--tracks", str(track_file),
                     "--out", str(tmp_path / run)]) == 0
    out_a, out_b = tmp_path / "a" / "intersection_a", tmp_path / "b" / "intersection_a"
    for name in FILES:
        assert (out_a / name).read_bytes() == (out_b / name).read_bytes(), name
    assert not list(out_a.glob(".*tmp"))  # no temporary leftovers
    rep = json.loads((out_a / "conflicts_report.json").read_text())
    assert set(rep["counts"]["ttc"]["box"]) == {"1.5", "3", "5"}
    assert set(rep["counts"]["pet"]["centre"]) == {"1", "2.5", "5"}
    events = pd.read_parquet(out_a / "conflict_events.parquet")
    assert len(events) == rep["events"] > 0
    assert rep["counts"]["pet"]["box"]["5"] == int((events["min_pet_box"] < 5).sum())
    assert rep["counts"]["drac"]["box"]["3.4"] == int((events["max_drac"] >= 3.4).sum())
    csv = pd.read_csv(out_a / "conflict_events.csv")
    assert list(csv.columns) == list(events.columns)
    assert "conflict events" in capsys.readouterr().out


def test_cli_bad_input_exits_2_with_a_message(tmp_path, capsys):
    assert main(["conflicts", "intersection_a", "--tracks", str(tmp_path / "nope.parquet"),
                 "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.replace("\n", "")  # rich wraps long lines
    assert "nope.parquet: track file not found" in err
    assert main(["conflicts", "intersection_a", "--tracks", str(tmp_path / "x.csv"),
                 "--ttc", "-1", "--out", str(tmp_path)]) == 2
    garbage = tmp_path / "garbage.csv"
    garbage.write_text("a,b,c\n1,2,3\n")
    assert main(["conflicts", "intersection_a", "--tracks", str(garbage),
                 "--out", str(tmp_path)]) == 2
    assert "garbage.csv" in capsys.readouterr().err.replace("\n", "")
    assert main(["conflicts", "intersection_a", "--compare", str(tmp_path / "a"),
                 str(tmp_path / "b"), "--out", str(tmp_path)]) == 2
    assert not (tmp_path / "intersection_a").exists()


def test_compare_outputs_and_library_function(track_file, tmp_path):
    assert main(["-q", "conflicts", "intersection_a", "--tracks", str(track_file),
                 "--out", str(tmp_path / "obs")]) == 0
    other = tmp_path / "sim.parquet"
    crossing_traffic(0.5, seed=4, vehicles_per_min=90).to_parquet(other, index=False)
    assert main(["-q", "conflicts", "intersection_a", "--compare",
                 str(tmp_path / "obs" / "intersection_a"), str(other), "--bootstrap", "200",
                 "--out", str(tmp_path / "cmp")]) == 0
    folder = tmp_path / "cmp" / "intersection_a" / "compare"
    for name in ("comparison.json", "comparison.md", "comparison.html",
                 "heatmap_difference_pet.png", "dist_min_pet_box.png"):
        assert (folder / name).is_file(), name
    rep = json.loads((folder / "comparison.json").read_text())
    row = next(r for r in rep["counts"] if r["event_type"] == "all" and r["measure"] == "pet"
               and r["variant"] == "box" and r["threshold_s"] == 5.0)
    lo, hi = row["observed"]["ci95"]
    assert lo <= row["observed"]["rate_per_h"] <= hi
    assert "<table>" in (folder / "comparison.html").read_text()
    # the library entry point: identical inputs give identical counts and zero distances
    scenario = load_scenario("intersection_a")
    tracks = crossing_traffic(0.5, seed=3)
    res = compare_conflicts(tracks, [tracks, tracks], scenario, n_boot=100)
    for r in res.report["counts"]:
        assert r["simulated"]["rate_per_h"] == pytest.approx(r["observed"]["rate_per_h"])
    d = next(x for x in res.report["distances"] if x["event_type"] == "all"
             and x["measure"] == "pet" and x["variant"] == "box")
    assert d["ks_statistic"] == 0.0 and d["wasserstein_s"] == 0.0
    assert res.report["simulated"]["runs"] == 2
    # the hook replay --compare uses: citysim_twin.safety.compare(observed, simulated) -> dict
    from citysim_twin import safety

    tracks.attrs["site"] = "intersection_a"
    rep = safety.compare(tracks, tracks, n_boot=50)
    assert isinstance(rep, dict) and rep["site"] == "intersection_a"


@pytest.mark.slow
def test_bundled_intersection_sample_box_finds_at_least_the_centre_point_low_pets(tmp_path):
    scenario = load_scenario("intersection_a")
    sample = scenario.sample_dir
    if sample is None or not sample.is_dir():
        pytest.skip("bundled intersection_a sample not present")
    from citysim_twin.io.citysim import read_tracks

    tracks, _ = read_tracks(sample, scenario)
    a = analyse_conflicts(tracks, scenario)
    pet = a.report["counts"]["pet"]
    assert pet["box"]["1"] >= pet["centre"]["1"]
    assert pet["box"]["2.5"] >= pet["centre"]["2.5"]
    ev = a.events[~a.events["overlap"]]
    both = np.isfinite(ev["min_pet_centre"]) & np.isfinite(ev["min_pet_box"])
    assert (ev.loc[both, "min_pet_box"] <= ev.loc[both, "min_pet_centre"] + 1e-9).all()
