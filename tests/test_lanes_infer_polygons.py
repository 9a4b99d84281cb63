"""Lane inference on SYNTHETIC tracks driven along intersection_b's real CitySim lane polygons
(no SUMO: :mod:`citysim_twin.testing.polygon_tracks`), measured against the same polygons with
the issue-22 targets. Real lane geometry, synthetic motion; not a real recording."""

from __future__ import annotations

import numpy as np
import pytest

from citysim_twin.lane_inference import LaneSettings, evaluate, infer_lanes
from citysim_twin.pipeline.lanes import _reference
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.polygon_tracks import generate


def figures(junction_movements: bool) -> tuple[dict, object]:
    scenario = load_scenario("intersection_b")
    tracks = generate(scenario, minutes=5.0, seed=3, junction_movements=junction_movements)
    result = infer_lanes(tracks, settings=LaneSettings())
    ref = _reference(scenario, result, scenario.georef)
    assert ref is not None
    return evaluate(result.lanes, ref[0], ref[1]).figures(), tracks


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


@pytest.mark.xfail(strict=True, reason="known gap (docs/lanes.md): with turns through the "
                   "junction the inference cuts the +x through polygons 2 and 3, which cross the "
                   "junction, into pieces shorter than half the polygon (0.8 matched)")
def test_intersection_b_with_junction_movements_matched():
    fig, _ = figures(junction_movements=True)
    assert fig["offset_p95_m"] <= 0.75 and fig["lanes_without_polygon"] == 0
    assert fig["lanes_matched_fraction"] >= 0.95
