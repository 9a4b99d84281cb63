"""Sweep specs, levels and statistics without SUMO: spec checks name the file and key, signal
changes against hand-computed programs, demand thinning/duplication, bootstrap draws, and the
confidence intervals against closed forms."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from citysim_twin.errors import DataValidationError, UserInputError
from citysim_twin.geo import Georeference
from citysim_twin.sweep import demand as dm
from citysim_twin.sweep.report import diff_ci, mean_ci
from citysim_twin.sweep.signals import change_intervals
from citysim_twin.sweep.spec import load_spec
from citysim_twin.sweep.vtypes import read_vtypes, write_bootstrap_draw

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "sweep_clearance.toml"
MOVES = ("NBL", "NBT", "SBL", "SBT", "EBL", "EBT", "WBL", "WBT")


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def test_example_spec_is_two_by_two_by_five():
    spec = load_spec(EXAMPLE, movements=MOVES)
    assert len(spec.runs) == 20
    assert spec.varied == ["signal", "demand"]
    assert spec.factors["signal"].baseline == "recorded"
    assert spec.duration_s == 60.0
    assert sorted({(r.levels["signal"].name, r.levels["demand"].name) for r in spec.runs}) == [
        ("recorded", "observed"), ("recorded", "plus_20pct"),
        ("red_plus_2s", "observed"), ("red_plus_2s", "plus_20pct")]
    assert [r.run_id for r in spec.runs] == list(range(20))
    assert sorted({r.seed for r in spec.runs}) == [1, 2, 3, 4, 5]
    assert spec.factors["signal"].level("red_plus_2s").settings["clearance_extra_s"] == {"ALL": 2.0}


@pytest.mark.parametrize("body, key", [
    ("[factors.weather]\nlevels = [{name = 'rain'}]", "factors.weather"),
    ("[[factors.demand.levels]]\nname = 'neg'\nscale = { ALL = -1.0 }", "factors.demand.levels[0].scale.ALL"),
    ("[[factors.demand.levels]]\nname = 'x'\nscale = { NE = 1.0 }", "factors.demand.levels[0].scale.NE"),
    ("[[factors.signal.levels]]\nname = 'x'\nprogram = 'adaptive'", "factors.signal.levels[0].program"),
    ("[[factors.signal.levels]]\nname = 'x'\nclearance_extra_s = { NBX = 1.0 }",
     "factors.signal.levels[0].clearance_extra_s.NBX"),
    ("[[factors.signal.levels]]\nname = 'x'\ncycle_scale = 0", "factors.signal.levels[0].cycle_scale"),
    ("[[factors.av_share.levels]]\nname = 'x'\nshare = 1.5", "factors.av_share.levels[0].share"),
    ("[[factors.vtypes.levels]]\nname = 'x'\nsource = 'bootstrap'\ndraw = -1", "factors.vtypes.levels[0].draw"),
    ("[sweep]\nseeds = [1, 1]", "sweep.seeds"),
    ("[sweep]\nduration = 5", "sweep.duration"),
    ("[sweep]\ndesign = 'list'\n[[runs]]\nsignal = 'nope'", "runs[0].signal"),
])
def test_bad_specs_name_the_file_and_key(tmp_path, body, key):
    path = write(tmp_path, body)
    with pytest.raises(DataValidationError) as err:
        load_spec(path, movements=MOVES)
    assert str(path) in str(err.value)
    assert f"key '{key}'" in str(err.value)


def test_list_design_takes_baselines_for_missing_factors(tmp_path):
    path = write(tmp_path, """
[sweep]
design = "list"
seeds = [3, 4]
[[factors.signal.levels]]
name = "a"
[[factors.signal.levels]]
name = "b"
program = "fixed_time"
cycle_scale = 1.2
[[factors.av_share.levels]]
name = "none"
[[factors.av_share.levels]]
name = "av20"
share = 0.2
[[runs]]
signal = "b"
[[runs]]
av_share = "av20"
""")
    spec = load_spec(path, movements=MOVES)
    assert [(r.levels["signal"].name, r.levels["av_share"].name, r.seed) for r in spec.runs] == [
        ("b", "none", 3), ("b", "none", 4), ("a", "av20", 3), ("a", "av20", 4)]
    # factors left out run at their default level, with every setting a run needs
    assert spec.factors["demand"].levels[0].settings == {"scale": {"ALL": 1.0}, "shift_max_s": 30.0}
    assert spec.factors["vtypes"].levels[0].settings == {"source": "defaults"}


def test_bad_vtype_file_names_file_and_key(tmp_path):
    bad = write(tmp_path, "<additional><vType id='car' accel='2'></additional>", "v.add.xml")
    with pytest.raises(UserInputError, match=r"v\.add\.xml.*not a valid vType XML.*'factors\.vtypes"):
        read_vtypes(bad, "factors.vtypes.levels[1].file")
    empty = write(tmp_path, "<additional><route id='r' edges='a'/></additional>", "e.add.xml")
    with pytest.raises(UserInputError, match="no <vType"):
        read_vtypes(empty, "k")


# --- signal programs: hand-computed ---------------------------------------------------------
# two movements (A, B); A green 20 s, A yellow 4 s, all red 2 s, B green 30 s, B yellow 4 s
PROGRAM = [("gr", 20.0, (18.0, 22.0)), ("yr", 4.0, (4.0,)), ("rr", 2.0, (2.0,)),
           ("rg", 30.0, (30.0,)), ("ry", 4.0, (4.0,))]


def test_clearance_inserts_held_red_after_each_yellow():
    out = change_intervals(PROGRAM, ("A", "B"), {"clearance_extra_s": {"ALL": 2.5}}, "k")
    # after A's yellow comes all-red (nothing turns green: the held state is the all-red itself)
    assert [(s, d) for s, d, _ in out] == [("gr", 20.0), ("yr", 4.0), ("rr", 2.5), ("rr", 2.0),
                                           ("rg", 30.0), ("ry", 4.0)]
    # B's yellow is the last interval: the wrap-around boundary is not changed
    only_a = change_intervals(PROGRAM[:3] + [("gr", 5.0, (5.0,))], ("A", "B"),
                              {"clearance_extra_s": {"B": 3.0}}, "k")
    assert len(only_a) == 4


def test_clearance_holds_the_next_green_red():
    prog = [("gr", 10.0, (10.0,)), ("yr", 3.0, (3.0,)), ("rg", 10.0, (10.0,))]
    out = change_intervals(prog, ("A", "B"), {"clearance_extra_s": {"A": 1.5}}, "k")
    assert [(s, d) for s, d, _ in out] == [("gr", 10.0), ("yr", 3.0), ("rr", 1.5), ("rg", 10.0)]
    shorter = change_intervals(prog, ("A", "B"), {"clearance_extra_s": {"A": -1.0}}, "k")
    assert [d for _, d, _ in shorter] == [10.0, 2.0, 10.0]
    with pytest.raises(UserInputError, match="k.clearance_extra_s"):
        change_intervals(prog, ("A", "B"), {"clearance_extra_s": {"A": -3.0}}, "k")


def test_cycle_scale_and_split_closed_form():
    total = sum(d for _, d, _ in PROGRAM)  # 60 s, 50 s of it green
    out = change_intervals(PROGRAM, ("A", "B"), {"cycle_scale": 1.5}, "k")
    assert sum(d for _, d, _ in out) == pytest.approx(1.5 * total)
    k = (1.5 * 60 - 10) / 50
    assert out[0][1] == pytest.approx(20 * k) and out[0][2] == pytest.approx((18 * k, 22 * k))
    assert out[1][1] == 4.0
    split = change_intervals(PROGRAM, ("A", "B"), {"split_extra_s": {"B": 5.0}}, "k")
    assert [d for _, d, _ in split] == [20.0, 4.0, 2.0, 35.0, 4.0]
    with pytest.raises(UserInputError, match="split_extra_s.A"):
        change_intervals(PROGRAM, ("A", "B"), {"split_extra_s": {"A": -20.0}}, "k")
    with pytest.raises(UserInputError, match="cycle_scale"):
        change_intervals(PROGRAM, ("A", "B"), {"cycle_scale": 0.1}, "k")


# --- demand -----------------------------------------------------------------------------------
def straight_tracks(n: int, bearing_deg: float, georef: Georeference, frames: int = 90,
                    gap: int = 30) -> pd.DataFrame:
    heading = float(georef.bearing_to_site_heading(bearing_deg))
    rows = []
    for i in range(n):
        f0 = 300 + i * gap
        for f in range(f0, f0 + frames, 3):
            s = (f - f0) / 30 * 10.0
            rows.append((f / 30, f, 0, i + 1, i + 1, s * math.cos(heading), s * math.sin(heading),
                         heading, 10.0, 4.5, 1.8))
    return pd.DataFrame(rows, columns=["t", "frame", "segment", "track_id", "car_id", "x", "y",
                                       "heading", "speed", "length", "width"])


def test_approach_and_turn_classes():
    assert list(dm.approach_of(np.array([0, 44, 46, 180, 270, 350]))) == [
        "NB", "NB", "EB", "SB", "WB", "NB"]
    assert list(dm.turn_of(np.array([0, 0, 0, 90]), np.array([10, 90, 270, 260]))) == [
        "T", "R", "L", "U"]


def test_demand_scale_duplicates_and_thins_deterministically():
    g = Georeference(origin_lat=28.6, origin_lon=-81.2, ft_per_px=0.14, rotation_rad=0.4,
                     translation_m=(0.0, 0.0))
    tracks = pd.concat([straight_tracks(200, 5.0, g),
                        straight_tracks(100, 95.0, g).assign(track_id=lambda d: d.track_id + 1000,
                                                            car_id=lambda d: d.car_id + 1000)],
                       ignore_index=True).sort_values(["segment", "track_id", "frame"])
    moves = dm.vehicle_movements(tracks, g)
    assert set(moves.loc[moves.track_id < 1000, "movement"]) == {"NBT"}
    assert set(moves.loc[moves.track_id > 1000, "movement"]) == {"EBT"}
    assert moves["distance_m"].iloc[0] == pytest.approx(29 * 1.0, rel=1e-6)  # 29 steps of 1 m
    out, veh, made, dropped = dm.apply_demand(tracks, moves, {"NB": 2.0, "EB": 0.5}, 20.0,
                                              seed=7, step_frames=3, fps=30.0)
    nb = veh[veh.approach == "NB"]
    eb = veh[veh.approach == "EB"]
    assert len(nb) == 400 - dropped and made == 200 - dropped and dropped < 10
    assert 35 <= len(eb) <= 65  # binomial(100, 0.5): ±3 sigma
    copies = out[out.track_id >= dm.COPY_ID_STRIDE]
    assert (copies["frame"] % 3 == 0).all()
    src = copies.track_id % dm.COPY_ID_STRIDE
    shift = copies.groupby(src)["frame"].min() - tracks.groupby("track_id")["frame"].min()[
        sorted(src.unique())].to_numpy()
    assert (shift.abs() <= 20 * 30).all() and (shift != 0).all()
    again = dm.apply_demand(tracks, moves, {"NB": 2.0, "EB": 0.5}, 20.0, 7, 3, 30.0)[0]
    pd.testing.assert_frame_equal(out, again)
    other = dm.apply_demand(tracks, moves, {"NB": 2.0, "EB": 0.5}, 20.0, 8, 3, 30.0)[0]
    assert not out["frame"].equals(other["frame"]) or len(out) != len(other)
    av, n_av = dm.assign_av(out, veh, 0.25, "AV", seed=7)
    assert n_av == (av.groupby("track_id")["vclass"].first() == "AV").sum()
    assert 0.15 * len(veh) < n_av < 0.35 * len(veh)


def test_bootstrap_draw_stays_in_the_interval(tmp_path):
    vt = write(tmp_path, "<additional><vType id='car' tau='1.2' accel='2.0' length='4.5'/>"
               "<vType id='truck' tau='1.8' accel='1.0'/></additional>", "site.vtypes.add.xml")
    rep = tmp_path / "calibration_report.json"
    rep.write_text(json.dumps({"params": {
        "car": {"tau": {"value": 1.2, "std_error": 0.3, "ci95": [0.9, 1.5]},
                "accel": {"value": 2.0, "std_error": 0.0, "ci95": [2.0, 2.0]}},
        "global": {"tau": {"value": 1.5, "std_error": 0.1, "ci95": [1.3, 1.7]}}}}))
    draws = [write_bootstrap_draw(vt, rep, k, tmp_path / f"d{k}.xml", "k") for k in range(30)]
    taus = [d["car"]["tau"] for d in draws]
    assert all(0.9 <= t <= 1.5 for t in taus) and len(set(taus)) > 10
    assert all(d["car"]["accel"] == 2.0 for d in draws)
    assert all(1.3 <= d["truck"]["tau"] <= 1.7 for d in draws)  # no class entry: global
    assert write_bootstrap_draw(vt, rep, 3, tmp_path / "again.xml", "k") == draws[3]
    root = read_vtypes(tmp_path / "d3.xml", "k")
    assert float(root.find("vType").get("tau")) == draws[3]["car"]["tau"]


def test_confidence_intervals_closed_form():
    x = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    e = mean_ci(x)
    half = 2.7764451051977987 * math.sqrt(2.5) / math.sqrt(5)  # t(0.975, 4) · s / √n
    assert e["mean"] == 3.0 and e["ci95"] == pytest.approx([3 - half, 3 + half])
    assert mean_ci(np.array([np.nan, 2.0]))["ci95"] is None
    d = diff_ci(x + 10.0, x)
    assert d["diff"] == 10.0 and d["significant"]
    # equal variances, equal n: Welch dof = 2(n-1) = 8
    half_d = 2.3060041350333704 * math.sqrt(2.5 / 5 * 2)
    assert d["ci95"] == pytest.approx([10 - half_d, 10 + half_d])
    assert not diff_ci(x + 0.5, x)["significant"]
