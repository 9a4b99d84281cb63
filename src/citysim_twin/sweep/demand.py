"""Demand of a sweep run: the observed entries per approach thinned or duplicated, and a share
of vehicles given another vType (e.g. an AV model). No SUMO here.

Approach and movement of a vehicle come from its observed path: the approach is the compass
direction of travel at its first sample (``NB`` north-bound: bearing in [315°, 45°), ``EB``
[45°, 135°), ``SB``, ``WB``), the turn the change of bearing from first to last sample (``T``
within ±45°, ``R`` +45°…+135°, ``L`` −135°…−45°, ``U`` beyond), e.g. ``NBL``.

A scale s of an approach keeps each of its vehicles ⌊s⌋ times plus once more with probability
s − ⌊s⌋ (so s < 1 thins). Every copy after the first is the same observed vehicle shifted in
time by a uniform draw in ±``shift_max_s`` (whole replay steps); a copy that would leave the
recording's time span takes the opposite shift, and is dropped when that leaves it too. All
draws come from ``numpy.random.default_rng([seed, k])`` with a fixed k per purpose, so a run is
the same wherever it runs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from citysim_twin import tracks as tr
from citysim_twin.geo import Georeference
from citysim_twin.sweep.spec import ALL, APPROACHES

COPY_ID_STRIDE = 10_000_000
"""Track id of copy c of vehicle i: i + c · COPY_ID_STRIDE (ids of the recording stay as they are)."""
DEMAND_STREAM, AV_STREAM = 1, 2
MOVING_MPS = 2.0
"""Observed samples faster than this [m/s] enter a movement's free-flow speed."""


def approach_of(bearing_deg: np.ndarray) -> np.ndarray:
    """Approach (``NB``/``EB``/``SB``/``WB``) of compass bearings [deg]."""
    k = (np.floor((np.asarray(bearing_deg, float) + 45.0) % 360.0 / 90.0)).astype(int) % 4
    return np.array(APPROACHES, dtype=object)[k]


def turn_of(entry_deg: np.ndarray, exit_deg: np.ndarray) -> np.ndarray:
    """Turn (``T``/``R``/``L``/``U``) from the entry and exit bearings [deg]."""
    delta = (np.asarray(exit_deg, float) - np.asarray(entry_deg, float) + 540.0) % 360.0 - 180.0
    return np.select([np.abs(delta) < 45.0, (delta >= 45.0) & (delta <= 135.0),
                      (delta <= -45.0) & (delta >= -135.0)], ["T", "R", "L"], "U").astype(object)


def vehicle_movements(tracks: pd.DataFrame, georef: Georeference) -> pd.DataFrame:
    """One row per vehicle: ``track_id``, ``approach``, ``movement``, ``distance_m`` (path
    length of its centre), ``free_speed_mps`` (85th percentile of the observed speeds above
    :data:`MOVING_MPS` of all vehicles of its movement: the free-flow reference of its delay;
    NaN when none of them moved)."""
    t = tracks.sort_values(["track_id", "frame"], kind="stable")
    g = t.groupby("track_id", sort=True)
    first, last = g.head(1), g.tail(1)
    b0 = georef.site_heading_to_bearing(first["heading"].to_numpy())
    b1 = georef.site_heading_to_bearing(last["heading"].to_numpy())
    app = approach_of(b0)
    dx = g["x"].diff().fillna(0.0).to_numpy()
    dy = g["y"].diff().fillna(0.0).to_numpy()
    dist = pd.Series(np.hypot(dx, dy), index=t.index).groupby(t["track_id"]).sum()
    out = pd.DataFrame({
        "track_id": first["track_id"].to_numpy(),
        "approach": app,
        "movement": app + turn_of(b0, b1),
        "distance_m": dist.to_numpy(),
    })
    movement_of_row = t["track_id"].map(out.set_index("track_id")["movement"])
    moving = t["speed"].to_numpy(float) > MOVING_MPS
    free = t["speed"][moving].groupby(movement_of_row.to_numpy()[moving]).quantile(0.85)
    out["free_speed_mps"] = out["movement"].map(free).to_numpy(float)
    return out


@dataclass(frozen=True)
class DemandFacts:
    vehicles: int
    copies: int
    dropped: int
    av_vehicles: int

    def row(self) -> dict:
        return {"vehicles_demand": self.vehicles, "demand_copies": self.copies,
                "demand_copies_dropped": self.dropped, "av_vehicles": self.av_vehicles}


def apply_demand(tracks: pd.DataFrame, movements: pd.DataFrame, scale: dict[str, float],
                 shift_max_s: float, seed: int, step_frames: int, fps: float
                 ) -> tuple[pd.DataFrame, pd.DataFrame, int, int]:
    """(tracks, vehicle table of the run with ``source_id``, copies made, copies dropped)."""
    rng = np.random.default_rng([int(seed), DEMAND_STREAM])
    veh = movements.sort_values("track_id").reset_index(drop=True)
    s = np.array([scale.get(a, scale.get(ALL, 1.0)) for a in veh["approach"]], float)
    u = rng.random(len(veh))
    n_copies = np.floor(s).astype(int) + (u < s - np.floor(s))
    if (n_copies == 1).all():
        return tracks, veh.assign(source_id=veh["track_id"]), 0, 0
    keep_ids = veh["track_id"].to_numpy()[n_copies >= 1]
    parts = [tracks[tracks["track_id"].isin(keep_ids)]]
    rows = [veh[n_copies >= 1].assign(source_id=lambda d: d["track_id"])]
    made = dropped = 0
    frames = tracks["frame"].to_numpy()
    lo, hi = int(frames.min()), int(frames.max())
    span = tracks.groupby("track_id")["frame"].agg(["min", "max"])
    by_id = dict(tuple(tracks.groupby("track_id", sort=True)))
    max_steps = int(shift_max_s * fps / step_frames)
    for i in np.flatnonzero(n_copies > 1).tolist():
        tid = int(veh.at[i, "track_id"])
        f0, f1 = int(span.at[tid, "min"]), int(span.at[tid, "max"])
        for c in range(1, int(n_copies[i])):
            shift = int(rng.integers(-max_steps, max_steps + 1)) * step_frames if max_steps else 0
            if not (lo <= f0 + shift and f1 + shift <= hi):
                shift = -shift
            if not (lo <= f0 + shift and f1 + shift <= hi) or shift == 0:
                dropped += 1
                continue
            copy = by_id[tid].copy()
            copy["frame"] = copy["frame"] + shift
            copy["t"] = copy["t"] + shift / fps
            copy["track_id"] = tid + c * COPY_ID_STRIDE
            copy["car_id"] = copy["car_id"] + c * COPY_ID_STRIDE
            parts.append(copy)
            rows.append(veh.loc[[i]].assign(track_id=tid + c * COPY_ID_STRIDE, source_id=tid))
            made += 1
    out = pd.concat(parts, ignore_index=True).sort_values(["segment", "track_id", "frame"],
                                                          kind="stable").reset_index(drop=True)
    out.attrs = dict(tracks.attrs)
    table = pd.concat(rows, ignore_index=True).sort_values("track_id").reset_index(drop=True)
    return out, table, made, dropped


def assign_av(tracks: pd.DataFrame, vehicles: pd.DataFrame, share: float, vtype_id: str,
              seed: int) -> tuple[pd.DataFrame, int]:
    """Tracks with a ``vclass`` column: the length class of every vehicle, ``vtype_id`` for a
    seeded random share of the passenger-sized ones (cars and SUVs); and how many got it."""
    cls = pd.Series(tr.class_from_length(tracks.groupby("track_id")["length"].median().to_numpy()),
                    index=tracks.groupby("track_id")["length"].median().index)
    if share <= 0:
        return tracks, 0
    rng = np.random.default_rng([int(seed), AV_STREAM])
    ids = vehicles["track_id"].to_numpy()
    light = np.array([cls.get(t, "car") in ("car", "suv") for t in ids])
    pick = light & (rng.random(len(ids)) < share)
    cls.loc[ids[pick]] = vtype_id
    out = tracks.assign(vclass=tracks["track_id"].map(cls).astype(str))
    out.attrs = dict(tracks.attrs)
    return out, int(pick.sum())
