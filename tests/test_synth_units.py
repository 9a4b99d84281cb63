"""Pure parts of the synthesizer: clock resampling, box geometry, signal cut, config, writer."""

from __future__ import annotations

import gzip

import numpy as np
import pandas as pd
import pytest

from citysim_twin.errors import ScenarioError
from citysim_twin.io.citysim_writer import citysim_table, write_citysim_csv
from citysim_twin.io.schema import CITYSIM_COLUMNS
from citysim_twin.io.signals import read_signal_log, write_signal_log
from citysim_twin.scenario import SignalFormat, load_scenario
from citysim_twin.synth.config import NoiseModel, load_synth_config, parse_noise
from citysim_twin.synth.demand import _draw, _turn_destination
from citysim_twin.synth.synthesize import (
    boxes_from_front,
    resample_to_frames,
    signal_log_from_states,
)


def test_resampling_33ms_steps_onto_the_30fps_clock_is_exact_for_linear_motion():
    step_ms, start_ms = 33, 1000
    steps = np.arange(0, 200)
    t = steps * step_ms / 1000.0
    vals = np.c_[5.0 + 12.0 * t, -3.0 * t, np.full_like(t, 359.5) + 0.0 * t, np.full_like(t, 12.0)]
    vid = np.zeros(len(steps), np.int64)
    f, v, out = resample_to_frames(steps, vid, vals, step_ms=step_ms, start_ms=start_ms,
                                   frame_lo=0, frame_hi=10_000)
    tf = start_ms / 1000.0 + f / 30.0
    assert f[0] == 0 and np.all(np.diff(f) == 1)  # every frame once, none skipped
    assert tf[-1] <= t[-1]
    assert np.allclose(out[:, 0], 5.0 + 12.0 * tf, atol=1e-9)
    assert np.allclose(out[:, 1], -3.0 * tf, atol=1e-9)


def test_resampling_interpolates_angles_across_north():
    steps = np.array([0, 1])
    vals = np.array([[0, 0, 359.0, 1], [0, 0, 1.0, 1]], float)
    f, _, out = resample_to_frames(steps, np.zeros(2, np.int64), vals, step_ms=33, start_ms=16,
                                   frame_lo=0, frame_hi=5)
    assert list(f) == [0]
    assert out[0, 2] == pytest.approx((359.0 + 2.0 * 16.0 / 33.0) % 360.0)


def test_resampling_needs_both_bracketing_steps_of_the_same_vehicle():
    steps = np.array([0, 1, 5, 6])  # vehicle 0 at 0-1, vehicle 1 at 5-6, gap in between
    vid = np.array([0, 0, 1, 1])
    vals = np.zeros((4, 4))
    f, v, _ = resample_to_frames(steps, vid, vals, step_ms=33, start_ms=0, frame_lo=0, frame_hi=99)
    times = f * 100 / 3
    assert set(v) <= {0, 1}
    assert all((0 <= tt <= 33) if vv == 0 else (165 <= tt <= 198) for tt, vv in zip(times, v))


def test_box_centre_is_half_a_length_behind_the_front_bumper():
    sc = load_scenario("expressway_a")
    g = sc.georef.with_net_offset((100.0, -50.0))
    # heading east (bearing 90) in SUMO: the centre is 2.5 m west of the front
    fe, fn = 30.0, 40.0
    x, y, h = boxes_from_front(np.array([[fe + 100.0, fn - 50.0, 90.0, 0.0]]), np.array([5.0]), g)
    e, n = g.site_to_local(x, y)
    assert e[0] == pytest.approx(fe - 2.5) and n[0] == pytest.approx(fn)
    assert g.site_heading_to_bearing(h)[0] == pytest.approx(90.0)


def test_signal_log_from_sumo_states_on_the_30fps_clock(tmp_path):
    # junction with 3 links; movements A -> link 0, B -> link 2; states change at steps 10 and 40
    states = ["Grr"] * 10 + ["yrG"] * 30 + ["rrG"] * 60
    movements = ("A", "B")
    slog = signal_log_from_states(states, 0, [0, 2], movements, step_ms=33, start_ms=0,
                                  frame_lo=0, frame_hi=90)
    # change at step 10 = 330 ms -> first frame at or after it is frame 10 (333 ms)
    # change at step 40 = 1320 ms -> frame 40 (1333 ms)
    assert list(slog.start_frame) == [0, 10, 40]
    assert list(slog.duration_s) == pytest.approx([10 / 30, 30 / 30, 50 / 30])
    assert ["".join(r) for r in slog.states] == ["gr", "yg", "rg"]
    # re-based to the segment, and through the official format
    later = signal_log_from_states(states, 0, [0, 2], movements, step_ms=33, start_ms=0,
                                   frame_lo=20, frame_hi=90)
    assert list(later.start_frame) == [0, 20]
    write_signal_log(tmp_path / "s.csv", later)
    back = read_signal_log(tmp_path / "s.csv", SignalFormat(movements=movements, columns=movements))
    assert list(back.start_frame) == [0, 20] and back.states[0].tolist() == ["y", "g"]


def test_turn_destinations_drive_on_the_right():
    N, E, S, W = range(4)
    assert _turn_destination(N, "left") == E and _turn_destination(N, "right") == W
    assert _turn_destination(S, "left") == W and _turn_destination(E, "through") == W


def test_truncated_normal_draws_respect_bounds_and_are_seeded():
    rng = np.random.default_rng(1)
    a = _draw(rng, [1.5, 1.0, 1.0, 2.0], 5000)
    assert a.min() >= 1.0 and a.max() <= 2.0 and abs(a.mean() - 1.5) < 0.02
    assert np.array_equal(_draw(np.random.default_rng(3), [1, 1, 0, 2], 10),
                          _draw(np.random.default_rng(3), [1, 1, 0, 2], 10))
    assert np.all(_draw(rng, 4.0, 3) == 4.0)


def test_config_of_both_sites_and_clear_errors(tmp_path):
    cfg = load_synth_config(load_scenario("intersection_a"))
    assert cfg.volumes["N"]["through"] > 0 and cfg.noise.position_sigma_m == 0.1
    assert load_synth_config(load_scenario("expressway_a")).flows["NB"]["main_off"] > 0
    with pytest.raises(ScenarioError, match="has no synthesize section"):
        load_synth_config(load_scenario("freeway_b"))
    src = load_scenario("intersection_a").path.read_text()
    bad = src.replace('N = { left = 180', 'Q = { left = 180').replace("car = 0.68", "car = 0.9")
    p = tmp_path / "bad.toml"
    p.write_text(bad.replace('file = "../networks', f'file = "{load_scenario("intersection_a").path.parent}/../networks'))
    with pytest.raises(ScenarioError) as exc:
        load_synth_config(load_scenario(p))
    assert "volumes.Q" in str(exc.value) and "mix shares must sum to 1" in str(exc.value)


def test_noise_option():
    assert parse_noise("off").is_off
    assert parse_noise("default") == NoiseModel()
    assert parse_noise("0.25").position_sigma_m == 0.25
    with pytest.raises(ScenarioError, match="--noise"):
        parse_noise("loud")


def test_writer_conventions_and_deterministic_bytes(tmp_path):
    sc = load_scenario("intersection_a")
    tracks = pd.DataFrame({
        "frame": [1, 0, 0], "car_id": [1, 2, 1], "x": [80.0, 60.0, 80.0], "y": [-30.0, -40.0, -30.0],
        "heading": [0.0, np.pi / 2, -1e-12], "speed": [10.0, 0.0, 10.0],
        "length": [4.0, 5.0, 4.0], "width": [2.0, 2.0, 2.0],
    })
    table = citysim_table(tracks, sc.georef, None)
    assert tuple(table.columns) == CITYSIM_COLUMNS
    assert list(zip(table["frameNum"], table["carId"])) == [(0, 1), (0, 2), (1, 1)]
    first = table.iloc[0]
    assert first["course"] == 0.0  # tiny negative heading wraps to 0, never 360
    assert table.iloc[1]["course"] == 270.0  # site +y is image up: counter-clockwise on screen
    # heading east-ish in the site frame: corner 1 (front-right) is below the centre on screen
    assert first["boundingBox1Y"] > first["carCenterY"] and first["boundingBox1X"] > first["carCenterX"]
    assert first["speed"] == pytest.approx(22.369, abs=1e-3)
    a = write_citysim_csv(tmp_path / "a.csv.gz", table).read_bytes()
    b = write_citysim_csv(tmp_path / "b.csv.gz", table).read_bytes()
    assert a == b
    text = gzip.decompress(a).decode()
    assert text.splitlines()[0] == ",".join(CITYSIM_COLUMNS) and '"' not in text


def test_cli_rejects_bad_input_with_exit_code_2(capsys):
    from citysim_twin.cli import main

    def err() -> str:
        return " ".join(capsys.readouterr().err.split())  # the console wraps long lines

    assert main(["synthesize", "freeway_b"]) == 2
    assert "has no synthesize section" in err()
    assert main(["synthesize", "intersection_a", "--noise", "loud"]) == 2
    assert "--noise" in err()
    assert main(["synthesize", "intersection_a", "--minutes", "-1"]) == 2
    assert "--minutes must be positive" in err()
