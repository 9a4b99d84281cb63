"""What a recording holds, in figures (``info``): classes, speeds, accelerations, flows, row
density and signal log coverage. Every key is documented in ``docs/sites.md``.

- ``classes``: vehicles per class (the ``vclass`` column when the recording has one, else the
  approximate class of the box length, :func:`citysim_twin.tracks.class_from_length`);
- ``speed_mps`` / ``acceleration_mps2``: mean, p5, p50, p95 over rows; acceleration is the time
  derivative of each vehicle's speed smoothed by a centred moving mean over
  :data:`SMOOTH_S` (CitySim speeds are raw, unsmoothed), rows of vehicles with fewer than three
  rows left out;
- ``flows_veh_per_h``: vehicles per hour of recording, per approach (the compass side a vehicle
  arrives from, from its direction of travel over its first :data:`ENTRY_S` of moving rows) and
  per lane polygon (vehicles seen in the lane); a vehicle already inside at the start counts;
- ``row_density``: rows per second of recording, rows per vehicle, and rows per vehicle-second
  against the frame rate (``completeness``: 1.0 = one row per vehicle per frame);
- ``signal_coverage``: the seconds of each segment covered by its signal log, and in total.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from citysim_twin import tracks as tr
from citysim_twin.geo import Georeference

SMOOTH_S = 0.5
"""Window of the moving mean of speed before differentiating [s]."""
ENTRY_S = 1.0
"""Seconds of a vehicle's first moving rows that give its entry direction."""
MOVING_MS = 1.0
"""Rows slower than this [m/s] give no direction."""
SIDES = ("N", "E", "S", "W")


def distribution(values: np.ndarray) -> dict | None:
    """mean, p5, p50, p95 of the finite ``values`` (None when there are none)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return None
    p5, p50, p95 = np.percentile(v, [5, 50, 95])
    return {"mean": float(v.mean()), "p5": float(p5), "p50": float(p50), "p95": float(p95),
            "n": int(len(v))}


def _segment_spans(df: pd.DataFrame) -> dict[int, tuple[int, int]]:
    """First and last frame of each segment."""
    g = df.groupby("segment")["frame"].agg(["min", "max"])
    return {int(s): (int(r["min"]), int(r["max"])) for s, r in g.iterrows()}


def accelerations(df: pd.DataFrame, fps: float) -> np.ndarray:
    """Per-row acceleration [m/s²] of the smoothed speed (NaN for vehicles with < 3 rows)."""
    out = np.full(len(df), np.nan)
    window = max(1, int(round(SMOOTH_S * fps)))
    order = np.lexsort((df["t"].to_numpy(), df["track_id"].to_numpy()))
    ids = df["track_id"].to_numpy()[order]
    t = df["t"].to_numpy()[order]
    v = df["speed"].to_numpy()[order]
    starts = np.r_[0, np.flatnonzero(ids[1:] != ids[:-1]) + 1, len(ids)]
    for a, b in zip(starts[:-1], starts[1:], strict=True):
        if b - a < 3:
            continue
        smooth = pd.Series(v[a:b]).rolling(window, center=True, min_periods=1).mean().to_numpy()
        tt = t[a:b]
        if np.ptp(tt) <= 0:
            continue
        out[order[a:b]] = np.gradient(smooth, tt)
    return out


def entry_sides(df: pd.DataFrame, georef: Georeference) -> pd.Series:
    """The compass side (N, E, S, W) each vehicle arrives from (index: track_id); vehicles that
    never move get none."""
    moving = df[df["speed"] > MOVING_MS].sort_values(["track_id", "t"])
    if moving.empty:
        return pd.Series(dtype=object)
    first_t = moving.groupby("track_id")["t"].transform("min")
    head = moving[moving["t"] <= first_t + ENTRY_S]
    mean_heading = head.groupby("track_id")["heading"].agg(
        lambda h: float(np.angle(np.exp(1j * h.to_numpy()).mean())))
    travel = georef.site_heading_to_bearing(mean_heading.to_numpy())
    came_from = np.mod(travel + 180.0, 360.0)
    side = np.asarray(SIDES)[(np.floor((came_from + 45.0) / 90.0).astype(int)) % 4]
    return pd.Series(side, index=mean_heading.index)


def recording_stats(df: pd.DataFrame, georef: Georeference, fps: float,
                    signal_spans: dict[int, list[tuple[str, float, float]]] | None = None) -> dict:
    """The figures of the module doc. ``signal_spans``: per segment, the (file, first frame,
    end frame) of its signal logs (None: the site has no signal logs)."""
    summary = tr.summary(df)
    if df.empty:
        return {"duration_s": 0.0, "classes": None, "speed_mps": None, "acceleration_mps2": None,
                "flows_veh_per_h": None, "row_density": None, "signal_coverage": None}
    spans = _segment_spans(df)
    duration = float(sum((b - a + 1) / fps for a, b in spans.values()))
    hours = duration / 3600.0
    per_vehicle = df.groupby("track_id")
    if "vclass" in df.columns:
        cls = per_vehicle["vclass"].first().astype(str)
        cls_source = "the recording's vclass column"
    else:
        cls = pd.Series(tr.class_from_length(per_vehicle["length"].median().to_numpy()),
                        index=per_vehicle.size().index)
        cls_source = "box length (approximate classes)"
    counts = cls.value_counts()
    sides = entry_sides(df, georef)
    side_counts = sides.value_counts()
    per_lane = None
    if (df["lane_id"] >= 0).any():
        in_lane = df[df["lane_id"] >= 0].groupby("lane_id")["track_id"].nunique()
        per_lane = {str(int(k)): float(v / hours) for k, v in in_lane.items()}
    rows_per_vehicle = per_vehicle.size().to_numpy()
    lifetimes = per_vehicle["frame"].agg(lambda f: f.max() - f.min() + 1).to_numpy() / fps
    coverage = None
    if signal_spans is not None:
        items, covered = [], 0.0
        for seg, (a, b) in spans.items():
            seg_s = (b - a + 1) / fps
            cov = 0.0
            for name, start, end in signal_spans.get(seg, []):
                cov = max(cov, max(0.0, min(end, b + 1) - max(start, a)) / fps)
                items.append({"segment": seg, "signal_file": name, "segment_s": seg_s,
                              "covered_s": cov})
            if not signal_spans.get(seg):
                items.append({"segment": seg, "signal_file": None, "segment_s": seg_s,
                              "covered_s": 0.0})
            covered += cov
        coverage = {"recording_s": duration, "covered_s": covered,
                    "fraction": covered / duration if duration else None, "segments": items}
    return {
        "duration_s": duration,
        "vehicles": summary["vehicles"],
        "classes": {"source": cls_source, "vehicles": {str(k): int(v) for k, v in counts.items()}},
        "speed_mps": distribution(df["speed"].to_numpy()),
        "acceleration_mps2": distribution(accelerations(df, fps)),
        "flows_veh_per_h": {
            "per_approach": {s: float(side_counts.get(s, 0) / hours) for s in SIDES},
            "per_lane": per_lane,
            "total": float(summary["vehicles"] / hours),
            "method": f"vehicles seen per hour; approach = compass side arrived from (direction "
                      f"of travel over the first {ENTRY_S:g} s of moving rows)",
        },
        "row_density": {
            "rows_per_s": float(len(df) / duration),
            "rows_per_vehicle": distribution(rows_per_vehicle),
            "rows_per_vehicle_second": float(len(df) / lifetimes.sum()),
            "completeness": float(len(df) / lifetimes.sum() / fps),
        },
        "signal_coverage": coverage,
    }
