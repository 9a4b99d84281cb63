"""Lane inference on SYNTHETIC tracks driven along intersection_b's real CitySim lane polygons
(no SUMO: :mod:`citysim_twin.testing.polygon_tracks`), measured against the same polygons with
the issue-22 targets. Real lane geometry, synthetic motion; not a real recording."""

from __future__ import annotations

import numpy as np

from citysim_twin.lane_inference import LaneSettings, evaluate, infer_lanes, junction_areas
from citysim_twin.pipeline.lanes import _reference
from citysim_twin.safety.lanes import lane_roles
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.polygon_tracks import generate


def inferred(junction_movements: bool):
    """(scenario, tracks, inferred lanes, reference rings and ids, junction areas [m])."""
    scenario = load_scenario("intersection_b")
    tracks = generate(scenario, minutes=5.0, seed=3, junction_movements=junction_movements)
    result = infer_lanes(tracks, settings=LaneSettings())
    ref = _reference(scenario, result, scenario.georef)
    assert ref is not None
    # intersection_b's lane file draws no junction polygon: the inferred junction areas clip
    junctions = junction_areas(ref[0], lane_roles(scenario), result.junctions)
    return scenario, tracks, result, ref, junctions


def figures(junction_movements: bool) -> tuple[dict, object]:
    _, tracks, result, ref, junctions = inferred(junction_movements)
    return evaluate(result.lanes, ref[0], ref[1], junctions_m=junctions).figures(), tracks


def test_intersection_b_polygon_tracks_meet_targets():
    fig, tracks = figures(junction_movements=False)
    assert tracks.attrs["synthetic"] is True
    # what the generator promises: every non-area polygon driven, stopped vehicles, lane changes
    moving = tracks[tracks["speed"] > 1.0]
    assert set(np.unique(moving["lane_id"])) >= set(range(10)) - {4}
    assert (tracks.groupby("track_id")["speed"].min() < 0.1).sum() >= 3
    assert fig["reference_polygons"] >= 9
    assert fig["lanes_matched_fraction"] >= 0.95
    assert fig["lanes_without_polygon"] == 0
    assert fig["offset_mean_m"] <= 0.3
    assert fig["offset_p95_m"] <= 0.75
    assert fig["width_error_mean_m"] <= 0.3


def test_intersection_b_with_junction_movements_matched():
    """The +x through polygons 2 and 3 cross the junction; lanes are inferred outside it, so
    each is matched by one lane on either side of the junction area."""
    _, _, result, ref, junctions = inferred(junction_movements=True)
    assert junctions, "turning traffic makes a junction area"
    ev = evaluate(result.lanes, ref[0], ref[1], junctions_m=junctions)
    fig = ev.figures()
    assert fig["offset_p95_m"] <= 0.75 and fig["lanes_without_polygon"] == 0
    assert fig["lanes_matched_fraction"] >= 0.95
    assert {2, 3} <= set(fig["junction_clipped_polygons"])
    for k in (2, 3):  # two pieces, each covered by its own lane
        lanes = [p["lane"] for p in ev.per_polygon[k]["pieces"]]
        assert len(lanes) == 2 and lanes[0] != lanes[1]


def test_clipping_by_junctions_does_not_hide_a_missing_lane():
    """A through polygon whose lane beyond the junction is missing stays unmatched; so does one
    with no lane at all, and the evaluation without junction areas does not match 2 or 3."""
    _, _, result, ref, junctions = inferred(junction_movements=True)
    ev = evaluate(result.lanes, ref[0], ref[1], junctions_m=junctions)
    assert 2 in ev.matched and 0 in ev.matched
    gone = {ev.per_polygon[2]["pieces"][-1]["lane"], ev.per_polygon[0]["lane"]}
    kept = [lane for i, lane in enumerate(result.lanes) if i not in gone]
    worse = evaluate(kept, ref[0], ref[1], junctions_m=junctions)
    assert 2 not in worse.matched and 0 not in worse.matched
    assert worse.per_polygon[2]["coverage"] < 0.5
    whole = evaluate(result.lanes, ref[0], ref[1])  # not clipped: half a polygon is no match
    assert not {2, 3} & set(whole.matched)
