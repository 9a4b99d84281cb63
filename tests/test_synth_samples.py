"""The bundled short samples (scenarios/samples/) and the site networks end to end."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from citysim_twin.fileio import sha256_file
from citysim_twin.io.citysim import read_tracks
from citysim_twin.io.signals import read_signal_log
from citysim_twin.scenario import load_scenario

SITES = ("intersection_a", "expressway_a")


def _truth(folder):
    return pd.concat([pd.read_parquet(p) for p in sorted((folder / "ground_truth").glob("*.parquet"))])


def test_bundled_samples_fit_the_budget_and_are_labelled():
    total = 0
    for site in SITES:
        folder = load_scenario(site).sample_dir
        meta = json.loads((folder / "metadata.json").read_text())
        assert meta["synthetic"] is True and meta["site"] == site
        assert "SYNTHETIC" in (folder / "SYNTHETIC.md").read_text()
        assert sum(s["duration_s"] for s in meta["segments"]) >= 60
        for rel, digest in meta["files_sha256"].items():
            assert sha256_file(folder / rel) == digest, rel
        total += sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())
    assert total <= 15_000_000


@pytest.mark.parametrize("site", SITES)
def test_bundled_sample_reads_back_to_its_truth(site):
    sc = load_scenario(site)
    tracks, report = read_tracks(sc.sample_dir, sc, use_cache=False)
    assert report.synthetic and tracks.attrs["synthetic"]
    assert all(f.lane_agreement == 1.0 for f in report.files)  # laneId = polygon rule, every row
    m = tracks.merge(_truth(sc.sample_dir), on=["car_id", "frame"], suffixes=("", "_true"))
    assert len(m) == len(tracks)
    rmse = float(np.sqrt(np.mean((m["x"] - m["x_true"]) ** 2 + (m["y"] - m["y_true"]) ** 2)))
    assert rmse <= 0.15
    assert (tracks["lane_id"] >= 0).mean() > 0.9  # the network matches the lane polygons


def test_intersection_sample_has_the_signal_csv_of_the_same_run():
    sc = load_scenario("intersection_a")
    files = sorted((sc.sample_dir / "Signals").glob("*-signal.csv"))
    assert [f.name for f in files] == ["IntersectionA-01-signal.csv"]
    slog = read_signal_log(files[0], sc.signal_format)
    assert slog.start_frame[0] == 0
    assert slog.start_frame[-1] + slog.duration_s[-1] * 30 == pytest.approx(1800)
    states = {s for row in slog.states for s in row}
    assert states == {"r", "y", "g"} and len(slog) >= 4


def test_expressway_sample_has_weaving():
    sc = load_scenario("expressway_a")
    truth = json.loads((sc.sample_dir / "ground_truth.json").read_text())
    seen = [v["movement"] for v in truth["vehicles"].values() if v["appears_in"]]
    for kind in ("main_off", "on_main", "main_main"):
        assert any(m.endswith(kind) for m in seen)
    tracks, _ = read_tracks(sc.sample_dir, sc, use_cache=False)
    aux = tracks[tracks["lane_id"].isin([1, 10])]  # the auxiliary weaving lanes
    assert aux["track_id"].nunique() >= 5


@pytest.mark.slow
def test_site_network_recording_with_signals(tmp_path):
    """synthesize on the build's intersection_a network: signals, lanes, read-back."""
    from citysim_twin.synth.synthesize import synthesize

    sc = load_scenario("intersection_a")
    meta = synthesize(sc, tmp_path / "rec", minutes=0.4, demand_scale=0.5)
    assert meta["signals"] == ["Signals/IntersectionA-01-signal.csv"]
    tracks, report = read_tracks(tmp_path / "rec", sc, use_cache=False)
    assert report.files[0].lane_agreement == 1.0
    slog = read_signal_log(tmp_path / "rec" / meta["signals"][0], sc.signal_format)
    assert slog.start_frame[-1] + slog.duration_s[-1] * 30 == pytest.approx(0.4 * 60 * 30)
    assert (tracks["speed"] < 0.5).mean() > 0.05  # queues at red
    # the signal CSV (SUMO's states per frame) is the build's signal log from frame 0 of the
    # recording (= warm-up), to within one frame (SUMO switches on its 33 ms step boundaries)
    from citysim_twin.network import ensure_network

    built = ensure_network(sc)
    full = read_signal_log(built.report["signal_program"]["log"]["source"], sc.signal_format)
    shift = int(round(meta["warmup_s"] * 30))
    for start, states in zip(slog.start_frame[1:], slog.states[1:]):
        near = np.flatnonzero(np.abs(full.start_frame - shift - start) <= 1)
        assert len(near) == 1 and (full.states[near[0]] == states).all(), start
