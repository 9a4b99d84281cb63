"""Signals inferred from trajectories (``citysim-twin signals infer``): the targets on the bundled
synthetic sample (its true log is known), on a noisier variant of it, the CSV's round trip, the
permissive right turns, the movements without traffic and the bad inputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from citysim_twin import pipeline
from citysim_twin.cli import main
from citysim_twin.io.signals import read_signal_log
from citysim_twin.pipeline.georef import RecordingRead, read_recording
from citysim_twin.pipeline.signals import site_stop_lines, true_logs
from citysim_twin.scenario import load_scenario
from citysim_twin.signal_inference import InferenceSettings, infer_segment, score
from citysim_twin.signal_inference.cycles import dominant_period, fill_cycles
from citysim_twin.signal_inference.evidence import VehicleEvidence
from citysim_twin.signal_inference.intervals import gather, greens_of, infer_greens
from citysim_twin.signal_inference.movements import conflicting, is_permissive

SITE = "intersection_a"


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(SITE)


@pytest.fixture(scope="module")
def recording(scenario) -> RecordingRead:
    return read_recording(scenario, scenario.sample_dir)


@pytest.fixture(scope="module")
def result(tmp_path_factory, scenario):
    out = tmp_path_factory.mktemp("signals")
    return pipeline.infer_signals(pipeline.SignalsInferJob(SITE, data=scenario.sample_dir,
                                                           out=out))


def test_targets_on_the_bundled_sample(result):
    rep = result.report
    assert rep["true_program_known"]
    assert rep["onset_within_2s_fraction"] >= 0.9
    assert rep["state_agreement"] >= 0.95
    assert {"intervals", "onset_within_2s_fraction", "state_agreement", "seconds"} <= set(rep)
    assert rep["segments"][0]["score"]["true_green_onsets"] >= 4


def test_outputs_and_csv_round_trip(result, scenario):
    folder = result.folder
    written = json.loads((folder / "signals_report.json").read_text())
    assert written["intervals"] == result.report["intervals"]
    csv_path = folder / "IntersectionA-01-signal-inferred.csv"
    back = read_signal_log(csv_path, scenario.signal_format, fps=scenario.fps)
    log = result.segments[0].log
    assert np.array_equal(back.start_frame, log.start_frame)
    assert np.allclose(back.duration_s, log.duration_s)
    assert np.array_equal(back.states, log.states)
    conf = (folder / "IntersectionA-01-signal-inferred-confidence.csv").read_text().splitlines()
    assert conf[0] == "startFrame,eventDuration,SBL,SBT,WBL,WBT,NBL,NBT,EBL,EBT"
    assert len(conf) == len(log) + 1


def test_movement_without_traffic_is_unknown(result):
    """The bundled minute has no WBL/EBL vehicle: their state is unknown, confidence 0."""
    seg = result.segments[0]
    states = result.report["segments"][0]["movement_states"]
    for m in ("WBL", "EBL"):
        assert states[m].startswith("unknown")
        j = seg.log.movements.index(m)
        assert np.all(seg.confidence[:, j] == 0.0)
        assert set(seg.log.states[:, j]) == {"r"}
    traffic = seg.movements_with_traffic()
    assert "WBL" not in traffic and "NBT" in traffic


def noisy_tracks(tracks, rng, sigma_m=0.3, drop=0.01):
    """The tracks with ±``sigma_m`` position noise and ``drop`` of the rows removed."""
    noisy = tracks.copy()
    noisy["x"] = noisy["x"] + rng.normal(0.0, sigma_m, len(noisy))
    noisy["y"] = noisy["y"] + rng.normal(0.0, sigma_m, len(noisy))
    keep = rng.random(len(noisy)) >= drop
    return noisy[keep].reset_index(drop=True)


def test_targets_on_a_noisier_sample(scenario, recording):
    rng = np.random.default_rng(17)
    tracks = noisy_tracks(recording.tracks, rng)
    noisy = RecordingRead(recording.path, tracks, recording.read)
    lines = site_stop_lines(scenario, noisy, Path(scenario.lanes_path))
    inferred = infer_segment(tracks, lines, noisy.georef, scenario.signal_format.movements,
                             scenario.fps)
    truth = true_logs(recording, scenario)[0]
    s = score(inferred.log, truth, inferred.movements_with_traffic(), inferred.frame_span)
    assert s.onset_within_2s_fraction is not None and s.onset_within_2s_fraction >= 0.9
    assert s.state_agreement >= 0.95


def test_vehicles_appearing_mid_frame_do_not_break_it(scenario, recording):
    """Tracks cut to start mid-junction (the vehicle appears there) add no crossings."""
    tracks = recording.tracks
    first = tracks.groupby("track_id")["t"].transform("min")
    cut = tracks[(tracks["t"] >= first + 3.0) | (tracks["track_id"] % 3 != 0)]
    lines = site_stop_lines(scenario, recording, Path(scenario.lanes_path))
    inferred = infer_segment(cut, lines, recording.georef, scenario.signal_format.movements,
                             scenario.fps)
    truth = true_logs(recording, scenario)[0]
    s = score(inferred.log, truth, inferred.movements_with_traffic(), inferred.frame_span)
    assert s.state_agreement >= 0.95


def test_right_turns_on_red_make_no_green():
    """Right turns crossing while the through is red: permissive, never a green of anything."""
    movements = ("NBT", "NBR", "EBT")
    evidence = [VehicleEvidence(i, "NBR", "path", 1, crossing_t=float(t))
                for i, t in enumerate((5.0, 12.0, 31.0, 44.0))]
    evidence += [VehicleEvidence(10 + i, "EBT", "path", 2, crossing_t=float(t))
                 for i, t in enumerate((4.0, 10.0, 20.0, 40.0))]
    greens = infer_greens(evidence, movements, (0.0, 50.0), InferenceSettings())
    assert "NBR" not in greens and greens["NBT"] == []
    assert len(greens["EBT"]) == 1
    assert is_permissive("NBR") and not conflicting("NBR", "EBT")


def test_conflict_rules():
    assert conflicting("NBL", "SBT") and conflicting("NBT", "EBT")
    assert not conflicting("NBL", "SBL") and not conflicting("NBL", "NBT")
    assert not conflicting("NBT", "SBT")


def test_cli_writes_the_files(tmp_path, scenario, capsys):
    code = main(["signals", "infer", SITE, "--data", str(scenario.sample_dir),
                 "--out", str(tmp_path), "--json"])
    assert code == 0
    rep = json.loads(capsys.readouterr().out)
    folder = tmp_path / SITE
    assert (folder / "signals_report.json").is_file()
    assert (folder / "IntersectionA-01-signal-inferred.csv").is_file()
    assert (folder / "IntersectionA-01-signal-inferred-confidence.csv").is_file()
    assert rep["state_agreement"] >= 0.95


@pytest.mark.parametrize("argv, message", [
    (["signals", "infer", "expressway_a"], "no traffic signals"),
    (["signals", "infer", SITE, "--data", "/nonexistent/recording"], "not found"),
])
def test_bad_input_exits_2(tmp_path, capsys, argv, message):
    code = main([*argv, "--out", str(tmp_path)])
    assert code == 2
    assert message in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def fixed_time_evidence(cycles: int, skip: tuple[str, int] | None = None):
    """Vehicles of a two-phase fixed-time signal (cycle 60 s: NBT green 0–25 s, EBT 31–54 s),
    each green discharging a queue; ``skip`` = (movement, cycle) without any vehicle."""
    evidence, vid = [], 0
    for k in range(cycles):
        for movement, onset in (("NBT", 60.0 * k), ("EBT", 60.0 * k + 31.0)):
            if skip == (movement, k):
                continue
            for n in range(6):
                crossing = onset + 1.5 + 2.2 * n
                ev = VehicleEvidence(vid, movement, "path", 1, crossing_t=crossing)
                if n == 0:
                    ev.head_stops = [(onset - 8.0, onset + 0.4)]
                    ev.discharge_t = onset + 0.5
                evidence.append(ev)
                vid += 1
    return evidence


def test_a_cycle_without_traffic_is_filled_from_the_cycle():
    settings = InferenceSettings()
    gathered = gather(fixed_time_evidence(6, skip=("NBT", 3)), ("NBT", "EBT"))
    greens = greens_of(gathered, (0.0, 360.0), settings)
    assert len(greens["NBT"]) == 5
    period = fill_cycles(greens, gathered, (0.0, 360.0), settings.clearance_s, settings.yellow_s)
    assert period == pytest.approx(60.0, abs=0.1)
    filled = [g for g in greens["NBT"] if g.onset_how == "cycle"]
    assert len(filled) == 1 and filled[0].start == pytest.approx(180.0 - 0.5, abs=1.0)
    ebt_before = [g for g in greens["EBT"] if g.start < 180.0][-1]
    assert ebt_before.end <= filled[0].start - settings.clearance_s + 1e-9


def test_no_fill_without_a_fixed_cycle():
    evidence = fixed_time_evidence(6)
    shifts = np.cumsum(np.random.default_rng(3).uniform(-15.0, 15.0, 6))
    for ev in evidence:  # an actuated-looking signal: every cycle shifted at random
        shift = float(shifts[ev.track_id // 12])
        ev.crossing_t = (ev.crossing_t or 0.0) + shift
        ev.head_stops = [(a + shift, b + shift) for a, b in ev.head_stops]
        ev.discharge_t = None if ev.discharge_t is None else ev.discharge_t + shift
    gathered = gather(evidence, ("NBT", "EBT"))
    assert dominant_period(greens_of(gathered, (-100.0, 460.0), InferenceSettings())) is None


def test_a_site_without_lane_polygons_exits_2(tmp_path, scenario, capsys):
    text = Path(scenario.path).read_text(encoding="utf-8")
    root = Path(scenario.path).resolve().parent
    lines = [line.replace('"../networks/', f'"{root.parent}/networks/')
             for line in text.splitlines() if not line.startswith('file = "../networks/citysim')]
    toml = tmp_path / "no_lanes.toml"
    toml.write_text("\n".join(lines) + "\n", encoding="utf-8")
    out = tmp_path / "out"
    code = main(["signals", "infer", str(toml), "--data", str(scenario.sample_dir),
                 "--out", str(out)])
    assert code == 2
    assert "no lane polygon file" in capsys.readouterr().err
    assert not out.exists() or not any(out.rglob("*.csv"))
