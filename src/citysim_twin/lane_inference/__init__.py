"""Lanes, junction areas and movements inferred from trajectories alone (no lane file, no OSM).

API (site frame metres, radians; see each module)::

    from citysim_twin.lane_inference import infer_lanes, LaneSettings

    result = infer_lanes(tracks)            # canonical track table (citysim_twin.tracks)
    result.lanes          # list[InferredLane]: centreline_m (n, 2), width_m, heading_rad,
                          #   length_m, vehicles, rows, role
    result.junctions      # list of junction-area outlines (k, 2) [m]
    result.mask           # JunctionMask: the junction grid and the trajectory density

    assign_roles(result.lanes, "freeway")   # or "intersection": mainline/auxiliary/ramp, ...
    result.polygons_px = contours_px(lane_rings_m(result, with_junctions), georef, frame)
    moves = movements(result.samples, labels, result.lanes)   # entry → exit lane pairs
    junctions = junction_areas(reference_polygons_m, lane_roles(scenario), result.junctions)
    figures = evaluate(result.lanes, reference_polygons_m, reference_ids,
                       junctions_m=junctions).figures()   # polygons clipped by junction areas

The job that writes the CitySim-layout lane file, GeoJSON, figure, movement counts and report,
and ``site_with_lanes`` (a scenario with lanes, inferred when it has no lane file), are in
:mod:`citysim_twin.pipeline.lanes`.

Modules: :mod:`~.infer` (the method, in its docstring), :mod:`~.junctions`, :mod:`~.movements`,
:mod:`~.roles`, :mod:`~.evaluate` (against reference polygons), :mod:`~.outputs` (writers),
:mod:`~.geometry`.
"""

from citysim_twin.lane_inference.evaluate import Evaluation, evaluate, junction_areas
from citysim_twin.lane_inference.infer import (
    InferredLane,
    InferredLanes,
    LaneSettings,
    infer_lanes,
    lane_polygon,
)
from citysim_twin.lane_inference.junctions import JunctionMask, junction_mask
from citysim_twin.lane_inference.movements import Movement, movements
from citysim_twin.lane_inference.roles import assign_roles, lanes_section

__all__ = [
    "Evaluation", "InferredLane", "InferredLanes", "JunctionMask", "LaneSettings", "Movement",
    "assign_roles", "evaluate", "infer_lanes", "junction_areas", "junction_mask", "lane_polygon",
    "lanes_section", "movements",
]
