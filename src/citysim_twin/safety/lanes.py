"""Lane semantics for conflict events: lane roles from the scenario, and lane changes in tracks.

Roles come from the scenario's ``[lanes]`` section: freeway sites list ``mainline``,
``auxiliary`` and ``ramps`` laneIds (a freeway without lists is all mainline); intersection sites
give inclusive ranges ``approach``, ``right_turn_channels`` and ``junction_regions``.

A lane change is a switch between two *stable* lane runs of a track: runs shorter than
``min_dwell_s`` (flicker at lane boundaries, laneId −1 gaps) are ignored. Freeway manoeuvres
are named by the roles' rank ramp < auxiliary < mainline: up = ``merge``, down = ``diverge``,
same rank = ``cut_in``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from citysim_twin.errors import ScenarioError

ROLE_RANK = {"ramp": 0, "auxiliary": 1, "mainline": 2}


@dataclass(frozen=True)
class LaneRoles:
    """laneId → role (``mainline``, ``auxiliary``, ``ramp``, ``approach``, ``right_turn``,
    ``junction``); ``default`` for laneIds not listed."""

    roles: dict[int, str]
    default: str

    def role(self, lane: int) -> str:
        return self.roles.get(int(lane), self.default) if lane >= 0 else "outside"


def lane_roles(scenario) -> LaneRoles:
    """Lane roles of a scenario (see the module docstring)."""
    sec = scenario.section("lanes")
    roles: dict[int, str] = {}
    if scenario.kind == "freeway":
        for key, role in (("mainline", "mainline"), ("auxiliary", "auxiliary"), ("ramps", "ramp")):
            for lane in sec.get(key, []):
                if not isinstance(lane, int):
                    raise ScenarioError(f"{scenario.path}: [lanes] {key} must list integer laneIds")
                roles[lane] = role
        return LaneRoles(roles, "mainline" if not roles else "ramp")
    for key, role in (("approach", "approach"), ("right_turn_channels", "right_turn"),
                      ("junction_regions", "junction")):
        rng = sec.get(key)
        if rng is None:
            continue
        if not (isinstance(rng, list) and len(rng) == 2 and all(isinstance(v, int) for v in rng)):
            raise ScenarioError(f"{scenario.path}: [lanes] {key} must be [first, last] laneIds")
        for lane in range(rng[0], rng[1] + 1):
            roles[lane] = role
    return LaneRoles(roles, "approach")


def manoeuvre(role_from: str, role_to: str) -> str | None:
    """``merge`` / ``diverge`` / ``cut_in`` for a freeway lane change, None if not freeway roles."""
    if role_from not in ROLE_RANK or role_to not in ROLE_RANK:
        return None
    r0, r1 = ROLE_RANK[role_from], ROLE_RANK[role_to]
    return "merge" if r1 > r0 else "diverge" if r1 < r0 else "cut_in"


def lane_changes(tracks: pd.DataFrame, *, min_dwell_s: float = 0.5) -> pd.DataFrame:
    """Lane changes of one segment: track_id, lane_from, lane_to, t_leave (last time in the old
    lane) and t_enter (first time in the new lane) [s], x, y at t_enter [m]."""
    cols = ["track_id", "lane_from", "lane_to", "t_leave", "t_enter", "x", "y"]
    df = tracks[tracks["lane_id"] >= 0]
    if df.empty:
        return pd.DataFrame({c: [] for c in cols})
    tid = df["track_id"].to_numpy()
    lane = df["lane_id"].to_numpy()
    t = df["t"].to_numpy()
    new = np.r_[True, (tid[1:] != tid[:-1]) | (lane[1:] != lane[:-1])]
    starts = np.flatnonzero(new)
    ends = np.r_[starts[1:], len(df)] - 1
    stable = (t[ends] - t[starts]) >= min_dwell_s
    s, e = starts[stable], ends[stable]
    same_track = tid[s[1:]] == tid[s[:-1]]
    changed = lane[s[1:]] != lane[s[:-1]]
    k = np.flatnonzero(same_track & changed)
    nxt = s[k + 1]
    return pd.DataFrame({
        "track_id": tid[s[k]], "lane_from": lane[s[k]], "lane_to": lane[nxt],
        "t_leave": t[e[k]], "t_enter": t[nxt],
        "x": df["x"].to_numpy()[nxt], "y": df["y"].to_numpy()[nxt],
    })
