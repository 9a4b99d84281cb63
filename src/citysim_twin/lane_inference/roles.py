"""Lane roles of inferred lanes, in the vocabulary of a scenario's ``[lanes]`` section.

* **freeway**: per travel direction (lanes within 60° of one another), a lane at least
  ``mainline_fraction`` as long as the direction's longest lane that runs along the direction's
  main heading (within ``parallel_deg``) for 85 % of its length is ``mainline``; another lane
  that does so for at least 40 % of its length is ``auxiliary`` (a weaving lane, possibly with
  the ramps it connects), any other ``ramp``;
* **intersection**: a lane whose heading turns right by more than ``RIGHT_TURN_DEG`` along it is a
  ``right_turn`` channel, every other lane an ``approach`` (in- and outbound legs alike, as in
  the CitySim files); junction areas are ``junction``.

:func:`lanes_section` turns roles into the ``[lanes]`` keys (freeway lists; intersection
``[first, last]`` ranges, which is why intersection lanes are ordered approach, right-turn,
junction).
"""

from __future__ import annotations

import numpy as np

from citysim_twin.lane_inference.geometry import arc_length, wrap
from citysim_twin.lane_inference.infer import InferredLane

RIGHT_TURN_DEG = 25.0
"""An intersection lane turning right by more than this [deg] is a right-turn channel (a
channel cut from its approach where it curves away is short, so its end chords see only
part of the turn)."""


def _turn(lane: InferredLane) -> float:
    """Heading change [rad] from the first to the last 10 m of a lane (CCW > 0)."""
    c = lane.centreline_m
    s = arc_length(c)
    a = c[s <= min(10.0, s[-1] / 3)]
    b = c[s >= max(s[-1] - 10.0, 2 * s[-1] / 3)]
    ha = np.arctan2(*(a[-1] - a[0])[::-1]) if len(a) > 1 else lane.heading_rad
    hb = np.arctan2(*(b[-1] - b[0])[::-1]) if len(b) > 1 else lane.heading_rad
    return float(wrap(hb - ha))


def _parallel_share(lane: InferredLane, heading: float, tolerance_deg: float) -> float:
    """Share of the lane's length whose local direction is within ``tolerance_deg`` of
    ``heading`` [rad] (over 10 m chords, so noise does not count)."""
    c = lane.centreline_m
    if len(c) < 3:
        return 1.0
    k = min(10, len(c) - 1)
    d = c[k:] - c[:-k]
    local = np.arctan2(d[:, 1], d[:, 0])
    return float(np.mean(np.abs(wrap(local - heading)) <= np.radians(tolerance_deg)))


def assign_roles(lanes: list[InferredLane], kind: str, *, mainline_fraction: float = 0.7,
                 parallel_deg: float = 5.0) -> None:
    """Set each lane's ``role`` in place (see the module docstring)."""
    if kind != "freeway":
        for lane in lanes:
            lane.role = "right_turn" if _turn(lane) < -np.radians(RIGHT_TURN_DEG) else "approach"
        return
    for lane in lanes:
        group = [o for o in lanes if np.cos(o.heading_rad - lane.heading_rad) > 0.5]
        longest = max(o.length_m for o in group)
        # the direction's main heading: the length-weighted mean of its lanes
        main = float(np.arctan2(sum(o.length_m * np.sin(o.heading_rad) for o in group),
                                sum(o.length_m * np.cos(o.heading_rad) for o in group)))
        along = _parallel_share(lane, main, parallel_deg)
        if lane.length_m >= mainline_fraction * longest and along >= 0.85:
            lane.role = "mainline"
        else:
            lane.role = "auxiliary" if along >= 0.4 else "ramp"


ROLE_ORDER = {"approach": 0, "right_turn": 1}


def lanes_section(roles: list[str], kind: str, n_junctions: int) -> dict:
    """``[lanes]`` keys for polygons ``0 .. len(roles) - 1`` (lanes) followed by
    ``n_junctions`` junction areas."""
    if kind == "freeway":
        return {
            "mainline": [i for i, r in enumerate(roles) if r == "mainline"],
            "auxiliary": [i for i, r in enumerate(roles) if r == "auxiliary"],
            "ramps": [i for i, r in enumerate(roles) if r == "ramp"],
        }
    out: dict = {}
    approach = [i for i, r in enumerate(roles) if r == "approach"]
    turns = [i for i, r in enumerate(roles) if r == "right_turn"]
    if approach:
        out["approach"] = [approach[0], approach[-1]]
    if turns:
        out["right_turn_channels"] = [turns[0], turns[-1]]
    if n_junctions:
        out["junction_regions"] = [len(roles), len(roles) + n_junctions - 1]
    return out
