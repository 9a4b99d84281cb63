"""Replay results → simulated tracks (canonical schema) and fidelity / behaviour metrics.

* exact replay: box-centre position error [m] against the (resampled) observation, lane
  agreement (SUMO's lane = map-matched lane hint), vehicles lost;
* model-driven vehicles: per-vehicle insertion delay [s]; travel time [s] from the observed
  entry time until the observed path length is covered (so an insertion delay counts) and its
  error against the observation; speed-profile RMSE [m/s] on the common clock (same data times);
  time headways [s] of observed vs simulated vehicles computed the same way on both.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from citysim_twin.replay.engine import DISTANCE_TOLERANCE_M, ReplayResult
from citysim_twin.replay.plan import EXACT, MODEL
from citysim_twin.tracks import conform

MIN_HEADWAY_SPEED = 1.0
"""[m/s] followers slower than this have no meaningful time headway"""


def _centre_site(res: ReplayResult, fx, fy, angle, length_site):
    """SUMO front bumper + angle → site-frame box centre and heading."""
    g = res.georef
    a = np.radians(angle)
    half = np.asarray(length_site) * g.scale / 2.0
    cx, cy = fx - half * np.sin(a), fy - half * np.cos(a)
    x, y = g.sumo_to_site(cx, cy)
    return x, y, g.bearing_to_site_heading(angle)


def simulated_tracks(res: ReplayResult) -> pd.DataFrame:
    """All simulated poses as a canonical track table (site frame, data clock).

    Extra columns: ``sumo_lane`` (SUMO lane id) and ``mode`` (exact/model).
    """
    plan = res.plan
    attr = _vehicle_attrs(plan)
    parts = []
    ok = res.exact_present
    if ok.any():
        vi = plan.row_vehicle[ok]
        length = attr["length"][vi]
        x, y, h = _centre_site(res, res.exact_x[ok], res.exact_y[ok], res.exact_angle[ok], length)
        parts.append(pd.DataFrame({
            "step": plan.row_step[ok], "vehicle": vi, "x": x, "y": y, "heading": h,
            "speed": res.exact_speed[ok] / res.georef.scale,
            "sumo_lane": np.asarray(res.exact_lane, dtype=object)[ok], "mode": EXACT,
        }))
    m = res.model_rows
    if len(m):
        vi = m["vehicle"].to_numpy()
        length = attr["length"][vi]
        x, y, h = _centre_site(res, m["x"].to_numpy(), m["y"].to_numpy(), m["angle"].to_numpy(), length)
        parts.append(pd.DataFrame({
            "step": m["step"].to_numpy(), "vehicle": vi, "x": x, "y": y, "heading": h,
            "speed": m["speed"].to_numpy() / res.georef.scale,
            "sumo_lane": m["lane"].to_numpy(dtype=object), "mode": MODEL,
        }))
    if not parts:
        df = pd.DataFrame(columns=["step", "vehicle", "x", "y", "heading", "speed", "sumo_lane", "mode"])
    else:
        df = pd.concat(parts, ignore_index=True)
    vi = df["vehicle"].to_numpy(int)
    df["frame"] = (df["step"].to_numpy(np.int64) * plan.step_frames).astype(np.int32)
    df["t"] = df["frame"] / plan.fps
    for col in ("track_id", "car_id", "segment", "length", "width"):
        df[col] = attr[col][vi]
    df["lane_id"] = -1
    df["sumo_lane"] = df["sumo_lane"].astype(str)
    df["mode"] = df["mode"].astype(str)
    out = conform(df.drop(columns=["step", "vehicle"]))
    out.attrs.update(source="citysim-twin replay (SUMO)", frame="site", fps=plan.fps)
    return out


def _vehicle_attrs(plan) -> dict[str, np.ndarray]:
    """Per planned vehicle arrays (index = plan vehicle index) of ids and box size."""
    v = plan.vehicles
    return {
        "track_id": np.array([x.track_id for x in v], np.int64),
        "car_id": np.array([x.car_id for x in v], np.int64),
        "segment": np.array([x.segment for x in v], np.int16),
        "length": np.array([x.length for x in v], np.float64),
        "width": np.array([x.width for x in v], np.float64),
    }


FIDELITY_TARGET_M = 0.05
"""Exact replay's box-centre error target [m] (p99); ``within_target_share`` counts rows under it."""


def exact_fidelity(res: ReplayResult) -> dict:
    """Position error [m] and lane agreement of the exactly replayed rows; vehicles lost."""
    plan = res.plan
    obs = plan.obs[plan.obs["mode"] == EXACT]
    ok = res.exact_present
    out: dict[str, float | None] = {"exact_rows": int(len(ok)), "exact_rows_missing": int((~ok).sum())}
    if ok.any():
        vi = plan.row_vehicle[ok]
        length = _vehicle_attrs(plan)["length"][vi]
        x, y, _ = _centre_site(res, res.exact_x[ok], res.exact_y[ok], res.exact_angle[ok], length)
        err = np.hypot(x - obs["x"].to_numpy()[ok], y - obs["y"].to_numpy()[ok])
        hint = np.asarray(plan.lane_ids, dtype=object)[plan.row_lane[ok]]
        sim_lane = np.asarray(res.exact_lane, dtype=object)[ok]
        agree = hint == sim_lane
        internal = np.char.startswith(hint.astype(str), ":")
        out.update(
            position_error_p99_m=float(np.percentile(err, 99)),
            position_error_mean_m=float(err.mean()),
            position_error_max_m=float(err.max()),
            # share of all exact rows (present or not) reproduced within the 0.05 m target
            within_target_share=float((err <= FIDELITY_TARGET_M).sum() / len(ok)),
            lane_agreement=float(agree.mean()),
            off_lane_rows=int((sim_lane == "").sum()),
            lane_agreement_normal_edges=float(agree[~internal].mean()) if (~internal).any() else None,
            lane_agreement_junctions=float(agree[internal].mean()) if internal.any() else None,
        )
    else:
        out.update(position_error_p99_m=None, lane_agreement=None)
    exact = [i for i, v in enumerate(plan.vehicles) if v.mode == EXACT]
    out["vehicles_lost"] = len(set(exact) & res.lost)
    return out


def time_headways(df: pd.DataFrame) -> np.ndarray:
    """Time headways [s] from rows with ``step, lane, lane_pos, speed, length``.

    Within each (step, lane) vehicles are sorted by lane position (front bumper); the headway of
    a follower is (leader's rear − follower's front) / follower speed, for speeds above
    :data:`MIN_HEADWAY_SPEED`. Leaders on other lanes/edges are ignored (same rule for observed
    and simulated vehicles).
    """
    if len(df) < 2:
        return np.zeros(0)
    d = df.sort_values(["step", "lane", "lane_pos"], kind="stable")
    same = (d["step"].to_numpy()[1:] == d["step"].to_numpy()[:-1]) & (
        d["lane"].to_numpy()[1:] == d["lane"].to_numpy()[:-1]
    )
    pos = d["lane_pos"].to_numpy()
    gap = pos[1:] - d["length"].to_numpy()[1:] - pos[:-1]
    v = d["speed"].to_numpy()[:-1]
    ok = same & (v > MIN_HEADWAY_SPEED) & (gap > 0)
    return gap[ok] / v[ok]


def _quantiles(x: np.ndarray) -> dict:
    if len(x) == 0:
        return {"n": 0}
    q = np.percentile(x, [10, 50, 90])
    return {"n": int(len(x)), "mean": float(x.mean()), "p10": float(q[0]), "p50": float(q[1]),
            "p90": float(q[2])}


HEADWAY_BINS_S = np.r_[np.arange(0.0, 6.01, 0.5), 8.0, 10.0, np.inf]
"""Bin edges [s] of the headway histograms in the report."""


def _histograms(observed: np.ndarray, simulated: np.ndarray) -> dict:
    """Share of headways per bin (observed vs simulated), bins as :data:`HEADWAY_BINS_S`."""
    def share(x):
        counts, _ = np.histogram(x, HEADWAY_BINS_S)
        return (counts / max(len(x), 1)).round(4).tolist()

    edges = [float(e) if np.isfinite(e) else "inf" for e in HEADWAY_BINS_S]
    return {"bin_edges_s": edges, "observed": share(observed), "simulated": share(simulated)}


def model_metrics(res: ReplayResult) -> tuple[dict, pd.DataFrame]:
    """Per-vehicle table and aggregates for model-driven vehicles (empty when there are none)."""
    plan = res.plan
    dt = plan.step_length
    model_idx = [i for i, v in enumerate(plan.vehicles) if v.mode == MODEL]
    if not model_idx:
        return {}, pd.DataFrame()
    rows = res.model_rows
    by_vehicle = {i: g for i, g in rows.groupby("vehicle")} if len(rows) else {}
    obs = plan.obs
    table = []
    sq_err, n_err = 0.0, 0
    for i in model_idx:
        v = plan.vehicles[i]
        rec = {"track_id": v.track_id, "requested_depart_s": v.depart_time,
               "observed_travel_time_s": v.observed_duration_s,
               "observed_distance_m": v.observed_distance_m}
        g = by_vehicle.get(i)
        if g is None or i not in res.inserted_step:
            rec.update(inserted=False)
            table.append(rec)
            continue
        ins = res.inserted_step[i] * dt
        rec.update(inserted=True, insertion_delay_s=ins - v.depart_time)
        reached = g[g["distance"] >= v.observed_distance_m - DISTANCE_TOLERANCE_M]
        end_step = reached["step"].iloc[0] if len(reached) else res.arrived_step.get(i)
        if end_step is not None:  # from the observed entry: insertion delay is part of it
            tt = end_step * dt - v.depart_time
            rec.update(completed=True, simulated_travel_time_s=tt,
                       travel_time_error_s=tt - v.observed_duration_s)
        else:
            rec.update(completed=False)
        o = obs[(obs["vehicle"] == i) & (obs["step"] >= v.first_step)]
        o_rel = o["step"].to_numpy() - v.first_step
        s_rel = g["step"].to_numpy() - v.first_step  # same clock: time since observed entry
        common, io, is_ = np.intersect1d(o_rel, s_rel, return_indices=True)
        if len(common):
            diff = o["speed"].to_numpy()[io] - g["speed"].to_numpy()[is_] / res.georef.scale
            rec["speed_rmse_mps"] = float(np.sqrt(np.mean(diff**2)))
            sq_err += float((diff**2).sum())
            n_err += len(diff)
        table.append(rec)
    tab = pd.DataFrame(table)
    done = tab[tab.get("completed", pd.Series(False, index=tab.index)).fillna(False).astype(bool)]
    lanes = np.asarray(plan.lane_ids, dtype=object)
    o = obs[obs["mode"] == MODEL]
    obs_hw = time_headways(pd.DataFrame({
        "step": o["step"], "lane": lanes[o["match_lane"].to_numpy()], "lane_pos": o["lane_pos"],
        "speed": o["speed"], "length": o["length"].astype(float),
    }))
    sim_hw = time_headways(pd.DataFrame({
        "step": rows["step"], "lane": rows["lane"], "lane_pos": rows["lane_pos"],
        "speed": rows["speed"], "length": _vehicle_attrs(plan)["length"][rows["vehicle"].to_numpy()],
    })) if len(rows) else np.zeros(0)
    delays = tab["insertion_delay_s"].dropna().to_numpy() if "insertion_delay_s" in tab else np.zeros(0)
    summary = {
        "model_vehicles": len(model_idx),
        "model_vehicles_inserted": int(tab["inserted"].sum()),
        "model_vehicles_completed": int(len(done)),
        "travel_time_mae_s": float(done["travel_time_error_s"].abs().mean()) if len(done) else None,
        "speed_rmse_mps": float(np.sqrt(sq_err / n_err)) if n_err else None,
        "insertion_delay_s": _quantiles(delays),
        "headway_s": {"observed": _quantiles(obs_hw), "simulated": _quantiles(sim_hw),
                      "histogram": _histograms(obs_hw, sim_hw)},
    }
    return summary, tab
