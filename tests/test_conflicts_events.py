"""Conflict events: SSAM angle classes at an intersection, freeway cut-in before/after TTC with
closed-form values, manoeuvre naming from lane roles, lane-change detection."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from citysim_twin.safety.analysis import analyse_conflicts
from citysim_twin.safety.events import classify_angle
from citysim_twin.safety.lanes import lane_changes, lane_roles, manoeuvre
from citysim_twin.safety.scenes import scene, straight_track
from citysim_twin.scenario import load_scenario


def test_angle_classes_follow_ssam():
    got = classify_angle(np.array([0.0, 29.9, 30.0, 60.0, 85.0, 85.1, 180.0]))
    assert list(got) == ["rear_end", "rear_end", "merging", "merging", "merging", "crossing",
                         "crossing"]


def test_intersection_events_one_per_pair_with_types():
    parts = [
        # rear-end: follower 12 m/s catches a leader at 8 m/s, 30 m ahead (same heading)
        straight_track(1, 0.0, 100.0, 0.0, 8.0, t1=6.0),
        straight_track(2, -30.0, 100.0, 0.0, 12.0, t1=6.0),
        # crossing: perpendicular, 0.8 s apart at the crossing point
        straight_track(3, -50.0, 0.0, 0.0, 10.0, t1=10.0),
        straight_track(4, 0.0, -8.0 * 5.8, np.pi / 2, 8.0, t1=10.0),
        # merging: 45° convergence far from the others
        straight_track(5, 300.0, 0.0, 0.0, 10.0, t1=10.0),
        straight_track(6, 350.0 - 50.0 * np.cos(np.pi / 4) - 1.0, -50.0 * np.sin(np.pi / 4),
                       np.pi / 4, 10.0, t1=10.0),
    ]
    a = analyse_conflicts(scene(parts), load_scenario("intersection_a"))
    ev = a.events.set_index(["track_a", "track_b"])
    assert ev.index.is_unique
    assert ev.loc[(1, 2), "event_type"] == "rear_end"
    # closed form at the first sampled frame: gap 25.5 m, closing 4 m/s
    assert ev.loc[(1, 2), "min_ttc_box"] < 25.5 / 4.0
    assert ev.loc[(3, 4), "event_type"] == "crossing"
    assert ev.loc[(3, 4), "min_pet_box"] == pytest.approx(0.8 - 3.15 / 10 - 3.15 / 8, abs=1e-6)
    assert ev.loc[(3, 4), "min_pet_centre"] == pytest.approx(0.8, abs=1e-6)
    assert ev.loc[(5, 6), "event_type"] == "merging"
    rep = a.report
    assert rep["counts"]["pet"]["box"]["1"] >= rep["counts"]["pet"]["centre"]["1"]
    assert set(rep["by_type"]) == {"rear_end", "merging", "crossing"}
    assert sum(d["events"] for d in rep["by_type"].values()) == rep["events"] == len(a.events)


def _cut_in_scene():
    """Ego changes from lane 4 (y = 0) to lane 5 (y = 3.6) between t = 4 and 6 s (heading kept)."""
    fps = 30.0
    ego = straight_track(1, 0.0, 0.0, 0.0, 20.0, t1=10.0, fps=fps)
    ego["y"] = np.clip((ego["t"] - 4.0) / 2.0, 0.0, 1.0) * 3.6
    ego["lane_id"] = np.where(ego["y"] > 1.8, 5, 4)
    f1 = straight_track(2, -44.5, 0.0, 0.0, 25.0, t1=10.0, fps=fps, lane_id=4)  # gap 40 − 5t
    f2 = straight_track(3, -48.5, 3.6, 0.0, 24.0, t1=10.0, fps=fps, lane_id=5)  # gap 44 − 4t
    return scene([ego, f1, f2], fps)


def test_freeway_cut_in_before_and_after_ttc_closed_form():
    a = analyse_conflicts(_cut_in_scene(), load_scenario("expressway_a"))
    cut = a.events[a.events["event_type"] == "cut_in"]
    assert len(cut) == 1
    e = cut.iloc[0]
    assert (e["follower_before"], e["follower_after"]) == (2, 3)
    # before: last sampled frame still overlapping laterally is t = 4.9 s → (40 − 24.5)/5
    assert e["min_ttc_before_box"] == pytest.approx((40.0 - 5 * 4.9) / 5.0, abs=1e-6)
    # after: window [5.03, 8.03] s → smallest at t = 8.0 → (44 − 32)/4
    assert e["min_ttc_after_box"] == pytest.approx((44.0 - 4 * 8.0) / 4.0, abs=1e-6)
    assert e["min_ttc_box"] == pytest.approx(3.0, abs=1e-6)
    assert e["t_min_ttc_box"] == pytest.approx(8.0, abs=1e-9)
    assert e["t_lane_change"] == pytest.approx(151 / 30.0, abs=1e-9)
    # centre-point variant: centre distance / closing speed = |d|² / (d · Δv)
    dx, dy = 44.5 - 5 * 4.9, 3.6 * 0.45
    assert e["min_ttc_before_centre"] == pytest.approx((dx**2 + dy**2) / (dx * 5.0), abs=1e-6)
    assert e["min_ttc_after_centre"] == pytest.approx((48.5 - 4 * 8.0) / 4.0, abs=1e-3)
    assert (e["lane_from"], e["lane_to"]) == (4, 5)
    # following events exist for the follower-leader pairs, follower first
    fol = a.events[a.events["event_type"] == "following"]
    assert {(2, 1), (3, 1)} <= set(zip(fol["track_a"], fol["track_b"]))
    assert set(a.report["by_type"]) == {"cut_in", "merge", "diverge", "following"}


def test_manoeuvre_names_from_lane_roles():
    roles = lane_roles(load_scenario("expressway_a"))
    assert roles.role(4) == "mainline" and roles.role(1) == "auxiliary" and roles.role(0) == "ramp"
    assert manoeuvre(roles.role(0), roles.role(3)) == "merge"
    assert manoeuvre(roles.role(1), roles.role(3)) == "merge"
    assert manoeuvre(roles.role(8), roles.role(9)) == "diverge"
    assert manoeuvre(roles.role(4), roles.role(5)) == "cut_in"
    assert manoeuvre("approach", "junction") is None
    ia = lane_roles(load_scenario("intersection_a"))
    assert ia.role(0) == "approach" and ia.role(36) == "right_turn" and ia.role(40) == "junction"


def test_lane_changes_ignore_flicker_and_gaps():
    t = np.arange(0, 300) / 30.0
    lane = np.full(300, 4)
    lane[100:103] = 5  # 0.1 s flicker
    lane[150:160] = -1  # outside every polygon briefly
    lane[200:] = 5  # a real change at t = 6.67 s
    df = pd.DataFrame({"track_id": 1, "t": t, "lane_id": lane, "x": t, "y": 0.0})
    lc = lane_changes(df, min_dwell_s=0.5)
    assert len(lc) == 1
    assert (lc["lane_from"][0], lc["lane_to"][0]) == (4, 5)
    assert lc["t_enter"][0] == pytest.approx(200 / 30.0)
