"""Conflict events: one record per event, with box and centre-point variants of every measure.

Inputs are the pair-frame table of :mod:`~citysim_twin.safety.ttc_scan` and the pair PET table of
:mod:`~citysim_twin.safety.pet` for one segment.

* **Intersections** — one event per vehicle pair with a box or centre TTC ≤ ``ttc_max_s``, a box
  or centre PET ≤ ``pet_max_s``, or overlapping boxes. Type by heading difference (FHWA SSAM):
  ``rear_end`` < 30°, ``crossing`` > 85°, ``merging`` in between; the angle is taken at the
  moment of the minimum box TTC (else centre TTC, else the PET moment).
* **Freeways** — ``cut_in`` / ``merge`` / ``diverge`` (lane changes, see
  :mod:`~citysim_twin.safety.lanes`): *before* = min TTC with the follower in the original lane over
  the ``window_s`` before leaving it, *after* = min TTC with the follower in the target lane over
  the ``window_s`` after entering it; ``min_ttc_*`` is the smaller of the two. ``following``: one
  event per (follower, leader) pair in a following relation with a TTC ≤ ``ttc_max_s``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from citysim_twin.safety.lanes import LaneRoles, lane_changes, manoeuvre
from citysim_twin.safety.measures import heading_difference_deg
from citysim_twin.tracks import same_vehicle

INTERSECTION_TYPES = ("rear_end", "merging", "crossing")
FREEWAY_TYPES = ("cut_in", "merge", "diverge", "following")


def event_types(kind: str) -> tuple[str, ...]:
    """The conflict types reported for a site of ``kind`` ("freeway" or "intersection")."""
    return FREEWAY_TYPES if kind == "freeway" else INTERSECTION_TYPES


EVENT_COLUMNS = (
    "segment", "event_type", "track_a", "track_b",
    "min_ttc_box", "t_min_ttc_box", "min_ttc_centre", "t_min_ttc_centre",
    "min_pet_box", "t_pet_box", "min_pet_centre", "t_pet_centre",
    "overlap", "overlap_s", "max_drac", "heading_diff_deg", "x", "y",
    "x_ttc", "y_ttc", "x_ttc_centre", "y_ttc_centre", "x_pet", "y_pet",
    "x_pet_centre", "y_pet_centre",
    "t_start", "t_end", "lane_a", "lane_b", "speed_a", "speed_b",
)
FREEWAY_COLUMNS = (
    "t_lane_change", "lane_from", "lane_to", "follower_before", "follower_after",
    "min_ttc_before_box", "min_ttc_before_centre", "min_ttc_after_box", "min_ttc_after_centre",
)


@dataclass(frozen=True)
class EventParams:
    """Event thresholds [s, deg] (SSAM conventions) and the lane-change window [s]."""

    ttc_max_s: float = 5.0
    pet_max_s: float = 5.0
    rear_end_max_deg: float = 30.0
    crossing_min_deg: float = 85.0
    window_s: float = 3.0
    min_dwell_s: float = 0.5


def classify_angle(angle_deg: np.ndarray, params: EventParams = EventParams()) -> np.ndarray:
    """SSAM conflict type from the heading difference [deg]."""
    angle = np.asarray(angle_deg, float)
    return np.where(angle < params.rear_end_max_deg, "rear_end",
                    np.where(angle > params.crossing_min_deg, "crossing", "merging"))


def _argmin_rows(df: pd.DataFrame, col: str, keys=("track_a", "track_b")) -> pd.DataFrame:
    """Per pair, the row with the smallest finite ``col`` (ties: earliest)."""
    sub = df[np.isfinite(df[col].to_numpy(np.float64))]
    if sub.empty:
        return sub
    sub = sub.sort_values([*keys, col, "t"], kind="stable")
    return sub.drop_duplicates(list(keys), keep="first")


def pair_summary(pf: pd.DataFrame, step_s: float) -> pd.DataFrame:
    """Per pair (track_a < track_b): minimum box/centre TTC with time/place, overlap, DRAC."""
    keys = ["track_a", "track_b"]
    if pf.empty:
        return pd.DataFrame(columns=keys)
    pf = pf.assign(heading_diff_deg=heading_difference_deg(pf["heading_a"], pf["heading_b"]))
    g = pf.groupby(keys, sort=True)
    out = g.agg(t_start=("t", "min"), t_end=("t", "max"), max_drac=("drac", "max"),
                overlap_frames=("overlap", "sum"))
    out["overlap_s"] = out.pop("overlap_frames").astype(float) * step_s
    out["overlap"] = out["overlap_s"] > 0
    box = _argmin_rows(pf, "ttc_box").set_index(keys)
    out = out.join(box[["ttc_box", "t", "x_hit", "y_hit", "heading_diff_deg", "lane_a", "lane_b",
                        "speed_a", "speed_b"]].rename(columns={
                            "ttc_box": "min_ttc_box", "t": "t_min_ttc_box",
                            "x_hit": "x_ttc", "y_hit": "y_ttc"}))
    cen = _argmin_rows(pf, "ttc_centre").set_index(keys)
    out = out.join(cen[["ttc_centre", "t", "x_hit", "y_hit", "heading_diff_deg"]].rename(columns={
        "ttc_centre": "min_ttc_centre", "t": "t_min_ttc_centre", "x_hit": "x_ttc_centre",
        "y_hit": "y_ttc_centre", "heading_diff_deg": "heading_diff_centre"}))
    ov = pf[pf["overlap"].to_numpy(bool)].sort_values([*keys, "t"]).drop_duplicates(keys)
    ov = ov.set_index(keys)
    out = out.join(ov[["x_hit", "y_hit", "heading_diff_deg"]].rename(columns={
        "x_hit": "x_overlap", "y_hit": "y_overlap", "heading_diff_deg": "heading_diff_overlap"}))
    return out.reset_index()


def _merge_pet(summary: pd.DataFrame, pet: pd.DataFrame) -> pd.DataFrame:
    keys = ["track_a", "track_b"]
    pet = pet.rename(columns={"pet_box": "min_pet_box", "pet_centre": "min_pet_centre"})
    pet = pet.assign(
        t_pet_box=np.maximum(pet["t_pet_a"], pet["t_pet_b"]),
        t_pet_centre=np.maximum(pet["t_pet_centre_a"], pet["t_pet_centre_b"]),
        heading_diff_pet=heading_difference_deg(pet["heading_pet_a"], pet["heading_pet_b"]),
    )
    pet = pet.assign(t_pet_first=np.minimum(pet["t_pet_a"], pet["t_pet_b"]))
    cols = [*keys, "t_pet_first", "min_pet_box", "t_pet_box", "min_pet_centre", "t_pet_centre",
            "x_pet", "y_pet",
            "x_pet_centre", "y_pet_centre", "heading_diff_pet", "pet_overlap"]
    if summary.empty:
        return pet[cols].copy()
    return summary.merge(pet[cols], on=keys, how="outer")


def _first_valid(df: pd.DataFrame, columns: list[str]) -> np.ndarray:
    out = np.full(len(df), np.nan)
    for c in reversed(columns):
        if c in df:
            v = df[c].to_numpy(np.float64)
            out = np.where(np.isfinite(v), v, out)
    return out


def _finish(ev: pd.DataFrame, segment: int) -> pd.DataFrame:
    ev = ev.copy()
    ev["segment"] = segment
    for c in EVENT_COLUMNS:
        if c not in ev:
            ev[c] = np.nan
    for c in ("min_ttc_box", "min_ttc_centre", "min_pet_box", "min_pet_centre"):
        ev[c] = ev[c].astype(np.float64).fillna(np.inf)
    ev["overlap"] = ev["overlap"].fillna(0).astype(bool)
    if "pet_overlap" in ev:
        ev["overlap"] |= ev["pet_overlap"].fillna(0).astype(bool)
    ev["overlap_s"] = ev["overlap_s"].fillna(0.0)
    if "t_pet_first" in ev:  # events seen by PET only: their time span is the PET's
        ev["t_start"] = ev["t_start"].fillna(ev["t_pet_first"])
        ev["t_end"] = ev["t_end"].fillna(ev["t_pet_box"])
    ev["max_drac"] = ev["max_drac"].fillna(0.0)
    extra = [c for c in FREEWAY_COLUMNS if c in ev]
    return ev[list(EVENT_COLUMNS) + extra]


def intersection_events(summary: pd.DataFrame, pet: pd.DataFrame, segment: int,
                        params: EventParams = EventParams()) -> pd.DataFrame:
    """Intersection conflict events of one segment (see the module docstring)."""
    ev = _merge_pet(summary, pet)
    if ev.empty:
        return _finish(ev.assign(event_type=[]), segment)
    for c in ("min_ttc_box", "min_ttc_centre", "min_pet_box", "min_pet_centre", "overlap"):
        if c not in ev:
            ev[c] = np.nan
    # an overlap at the same time is not a PET: it is flagged instead
    pet_box = ev["min_pet_box"].to_numpy(np.float64)
    ev.loc[pet_box == 0, "min_pet_box"] = np.nan
    hit = (
        (ev["min_ttc_box"] <= params.ttc_max_s) | (ev["min_ttc_centre"] <= params.ttc_max_s)
        | (ev["min_pet_box"] <= params.pet_max_s) | (ev["min_pet_centre"] <= params.pet_max_s)
        | ev["overlap"].fillna(0).astype(bool) | ev.get("pet_overlap", False)
    )
    ev = ev[hit.fillna(False).to_numpy(bool)].copy()
    angle = _first_valid(ev, ["heading_diff_deg", "heading_diff_centre", "heading_diff_pet",
                              "heading_diff_overlap"])
    ev["heading_diff_deg"] = angle
    ev["event_type"] = classify_angle(angle, params)
    ev["x"] = _first_valid(ev, ["x_ttc", "x_pet", "x_ttc_centre", "x_pet_centre", "x_overlap"])
    ev["y"] = _first_valid(ev, ["y_ttc", "y_pet", "y_ttc_centre", "y_pet_centre", "y_overlap"])
    return _finish(ev, segment)


def _rows_at(tracks_by_frame: pd.DataFrame, frames: np.ndarray, t: float, fps: float):
    """Rows of the frame nearest to time t [s]."""
    f = int(round(t * fps))
    lo, hi = np.searchsorted(frames, [f, f + 1])
    return tracks_by_frame.iloc[lo:hi]


def _follower(rows: pd.DataFrame, ego: int, lane: int) -> int | None:
    """Nearest vehicle behind ``ego`` in ``lane`` (by position along the ego heading)."""
    me = rows[rows["track_id"] == ego]
    if me.empty:
        return None
    x, y, h = me[["x", "y", "heading"]].to_numpy()[0]
    cand = rows[(rows["lane_id"] == lane) & ~same_vehicle(rows["track_id"].to_numpy(), ego)]
    lon = (cand["x"].to_numpy() - x) * np.cos(h) + (cand["y"].to_numpy() - y) * np.sin(h)
    behind = lon < 0
    if not behind.any():
        return None
    return int(cand["track_id"].to_numpy()[behind][np.argmax(lon[behind])])


def _window_min(pf_index: dict, pf: pd.DataFrame, a: int, b: int | None, t0: float, t1: float):
    """Minimum box TTC, its time, minimum centre TTC, its time — of pair {a, b} for t in
    [t0, t1] [s]; (inf, NaN, inf, NaN) when the pair never comes close."""
    none = (np.inf, np.nan, np.inf, np.nan)
    if b is None:
        return none
    rows = pf_index.get((min(a, b), max(a, b)))
    if rows is None:
        return none
    sub = pf.iloc[rows]
    sub = sub[(sub["t"] >= t0) & (sub["t"] <= t1)]
    if sub.empty:
        return none
    out = []
    for col in ("ttc_box", "ttc_centre"):
        v = sub[col].to_numpy(np.float64)
        v = np.where(np.isfinite(v), v, np.inf)
        k = int(np.argmin(v))
        out += [float(v[k]), float(sub["t"].to_numpy()[k]) if np.isfinite(v[k]) else np.nan]
    return tuple(out)


def freeway_events(tracks: pd.DataFrame, pf: pd.DataFrame, pet: pd.DataFrame, roles: LaneRoles,
                   segment: int, fps: float,
                   step_s: float, params: EventParams = EventParams()) -> pd.DataFrame:
    """Freeway cut-in / merge / diverge / following events of one segment."""
    keys = ["track_a", "track_b"]
    by_frame = tracks.sort_values(["frame", "track_id"], kind="stable")
    frames = by_frame["frame"].to_numpy()
    pf_index = pf.groupby(keys).indices if not pf.empty else {}
    records = []
    for lc in lane_changes(tracks, min_dwell_s=params.min_dwell_s).itertuples(index=False):
        kind = manoeuvre(roles.role(lc.lane_from), roles.role(lc.lane_to))
        if kind is None:
            continue
        ego = int(lc.track_id)
        fb = _follower(_rows_at(by_frame, frames, lc.t_leave, fps), ego, int(lc.lane_from))
        fa = _follower(_rows_at(by_frame, frames, lc.t_enter, fps), ego, int(lc.lane_to))
        bb, tbb, bc, tbc = _window_min(pf_index, pf, ego, fb, lc.t_leave - params.window_s,
                                       lc.t_leave)
        ab, tab, ac, tac = _window_min(pf_index, pf, ego, fa, lc.t_enter,
                                       lc.t_enter + params.window_s)
        other = fa if fa is not None else fb
        records.append({
            "event_type": kind, "track_a": ego, "track_b": -1 if other is None else other,
            "lane_from": int(lc.lane_from), "lane_to": int(lc.lane_to),
            "follower_before": -1 if fb is None else fb, "follower_after": -1 if fa is None else fa,
            "min_ttc_before_box": bb, "min_ttc_before_centre": bc,
            "min_ttc_after_box": ab, "min_ttc_after_centre": ac,
            "min_ttc_box": min(bb, ab), "min_ttc_centre": min(bc, ac),
            "t_start": lc.t_leave - params.window_s, "t_end": lc.t_enter + params.window_s,
            "t_min_ttc_box": tbb if bb <= ab else tab, "t_min_ttc_centre": tbc if bc <= ac else tac,
            "t_lane_change": lc.t_enter, "x": lc.x, "y": lc.y, "lane_a": int(lc.lane_to),
        })
    lc_events = pd.DataFrame(records)
    if not lc_events.empty:
        pair = lc_events[["track_a", "track_b"]].to_numpy()
        lc_events["pair_a"], lc_events["pair_b"] = pair.min(axis=1), pair.max(axis=1)
        pet_cols = _merge_pet(pd.DataFrame(columns=keys), pet).rename(
            columns={"track_a": "pair_a", "track_b": "pair_b"})
        lc_events = lc_events.merge(pet_cols.drop(columns=["heading_diff_pet"]),
                                    on=["pair_a", "pair_b"], how="left")
        lc_events = lc_events.drop(columns=["pair_a", "pair_b"])
    # following: pairs that were ever in a following relation with a TTC within the horizon
    fol = pf[pf["following"].to_numpy(bool)] if not pf.empty else pf
    fol_events = pd.DataFrame()
    if not fol.empty:
        fsum = pair_summary(fol, step_s)
        fsum = fsum[(fsum["min_ttc_box"] <= params.ttc_max_s)
                    | (fsum["min_ttc_centre"] <= params.ttc_max_s) | fsum["overlap"]]
        lead_is_b = fol.groupby(keys)["lon_b_from_a"].median() > 0
        fsum = fsum.join(lead_is_b.rename("b_leads"), on=keys)
        fsum = _merge_pet(fsum, pet).dropna(subset=["t_start"])
        swap = ~fsum["b_leads"].astype(bool)
        a, b = fsum["track_a"].copy(), fsum["track_b"].copy()
        fsum.loc[swap, "track_a"], fsum.loc[swap, "track_b"] = b[swap], a[swap]
        fsum["event_type"] = "following"
        fsum["x"] = _first_valid(fsum, ["x_ttc", "x_ttc_centre", "x_overlap"])
        fsum["y"] = _first_valid(fsum, ["y_ttc", "y_ttc_centre", "y_overlap"])
        fol_events = fsum
    ev = pd.concat([e for e in (lc_events, fol_events) if not e.empty], ignore_index=True) \
        if (not lc_events.empty or not fol_events.empty) else pd.DataFrame({"event_type": []})
    return _finish(ev, segment)
