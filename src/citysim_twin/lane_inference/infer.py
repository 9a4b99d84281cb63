"""Lanes from trajectories: junction areas, strips along reference paths, lateral peaks.

1. **Moving samples.** Tracks are thinned to ``sample_dt_s``; each sample's travel direction is
   its displacement over ± ``direction_window_s`` (not the box heading), and a sample counts only
   when that displacement shows at least ``min_speed_ms``: parked, queued and creeping vehicles
   add nothing. Each sample weighs the distance it stands for [m], so a slow vehicle counts as
   much as a fast one per metre of road.
2. **Junction areas** (:mod:`citysim_twin.lane_inference.junctions`): cells where travel
   directions disperse (crossing and turning traffic), found on the doubled angle so that
   opposite directions on a two-way road do not count.
3. **Strips.** Outside junctions, the longest remaining vehicle path (smoothed) becomes a
   reference curve; every remaining sample within ``strip_halfwidth_m`` of it that travels
   along it gets its arc length ``s`` and signed lateral offset ``d`` on it and leaves the pool.
   Repeat until no path of ``min_reference_m`` remains. Curved ramps and channels get their own
   curved reference; lane changes only smear the lateral profile. "Along" is judged against the
   reference's chord over ± 12 m (on a curve, parallel to its tangent), so the straight traffic
   beside a reference vehicle's own lane change stays in the strip.
4. **Lanes in a strip.** Stations of ``station_m`` along ``s``; in each, the weighted lateral
   profile (bins of ``bin_m``) is smoothed and its peaks taken (at least ``min_vehicles`` vehicles'
   worth, at least ``min_lane_spacing_m`` apart), each refined on the station's own samples (the
   weighted mean within ± 1 m, moved there until it settles) and kept only where they are (not
   where the smoothing along ``s`` spreads a lane past its last samples). Peaks are linked along
   ``s`` into lanes (at most ``max_step_m`` sideways from one station to the next, or from where
   the lane's drift carries it), cut where their traffic steps by ``traffic_step`` or more (most of it
   turning off into a junction, or a junction's traffic joining; the station's own traffic near
   the peak must step by ``traffic_step_raw`` too); a lane's width is the median spacing to
   its neighbouring lanes' peaks (both sides averaged), its centre-line the smoothed peak offsets
   (a linear trend kept at the ends) carried back to the plane, and beyond its first and last
   station straight on in its own direction (not along the reference, which may bend away).
5. **Clean-up.** Lane pieces of two strips that continue one another (end to start within
   three stations, or overlapping while they run within 1.5 m of each other) are joined, lanes that
   duplicate another are dropped, lanes shorter than ``min_lane_length_m`` are dropped, and so
   are faint traces (a corner cut beside a busy lane, lane changes from one busy lane to
   another); lanes without a neighbour take the median width of those with one.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.ndimage import gaussian_filter1d
from scipy.spatial import cKDTree

from citysim_twin.errors import UserInputError
from citysim_twin.lane_inference.geometry import (
    arc_length,
    left_normals,
    mean_heading,
    resample,
    smooth,
    smooth_trend,
    tangents,
    wrap,
)
from citysim_twin.lane_inference.junctions import JunctionMask, junction_mask

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LaneSettings:
    """Parameters of the lane inference (lengths [m], speeds [m/s], times [s])."""

    sample_dt_s: float = 0.2
    direction_window_s: float = 0.6
    min_speed_ms: float = 1.5
    junction_cell_m: float = 2.0
    junction_coherence: float = 0.8
    junction_window: int = 2
    junction_grow: int = 0
    min_reference_m: float = 25.0
    strip_halfwidth_m: float = 22.0
    strip_heading_deg: float = 15.0
    station_m: float = 4.0
    bin_m: float = 0.1
    min_lane_spacing_m: float = 2.4
    max_lane_spacing_m: float = 5.2
    min_vehicles: int = 3
    min_lane_length_m: float = 8.0
    max_step_m: float = 1.5
    traffic_step: float = 2.5
    traffic_step_raw: float = 1.3
    default_width_m: float = 3.6
    diverge_min_gap_m: float = 2.0
    diverge_max_gap_m: float = 8.0
    diverge_parallel_deg: float = 5.0
    diverge_min_run_m: float = 10.0
    diverge_turn_deg: float = 12.0
    diverge_min_support: float = 0.25
    faint_ratio: float = 0.1
    diverge_lead_m: float = 5.0
    diverge_channel_m: float = 25.0
    align_m: float = 16.0

    def describe(self) -> dict:
        return dict(self.__dict__)


@dataclass
class Samples:
    """Thinned moving samples, sorted by (track, time): position [m], direction [rad], weight
    [m], time [s], segment, track id, and the index of the row they came from."""

    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    w: np.ndarray
    t: np.ndarray
    segment: np.ndarray
    track: np.ndarray
    row: np.ndarray


@dataclass
class InferredLane:
    """One travelled lane: centre-line (n, 2) [m, site frame] in the travel direction, width [m],
    heading [rad] (mean travel direction), length [m], support and role."""

    centreline_m: np.ndarray
    width_m: float
    heading_rad: float
    length_m: float
    vehicles: int = 0
    rows: int = 0
    role: str = "mainline"
    strip: int = -1
    spacings: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    """Lateral spacings [m] to neighbouring lanes' peaks seen along the lane (width evidence)."""
    peak: float = 0.0
    """Median height of the lane's lateral-profile peaks [m driven per station and bin]: how
    busy it is next to its neighbours."""

    def describe(self, index: int) -> dict:
        return {
            "lane": index, "role": self.role, "width_m": round(float(self.width_m), 3),
            "heading_deg": round(float(np.degrees(self.heading_rad)), 2),
            "length_m": round(float(self.length_m), 2), "vehicles": int(self.vehicles),
            "rows": int(self.rows),
        }


@dataclass
class InferredLanes:
    """What :func:`infer_lanes` found. ``lanes`` (index = lane number = polygon index),
    ``junctions`` (junction-area polygons [m]), ``polygons_px`` (the CitySim layout: lanes then
    junction areas, int32 (N, 1, 2) contours) once :func:`attach_pixels` ran, ``movements``
    once :func:`citysim_twin.lane_inference.movements.movements` ran."""

    lanes: list[InferredLane]
    junctions: list[np.ndarray]
    mask: JunctionMask
    samples: Samples
    settings: LaneSettings
    polygons_px: list[np.ndarray] = field(default_factory=list)
    movements: list = field(default_factory=list)

    def polygons_m(self) -> list[np.ndarray]:
        """Lane strips [m] (lanes only, in lane order)."""
        from_lane = [lane_polygon(lane) for lane in self.lanes]
        return from_lane


def lane_polygon(lane: InferredLane) -> np.ndarray:
    """The lane's strip polygon [m]: its centre-line offset by ± width / 2."""
    c = lane.centreline_m
    n = left_normals(c)
    return np.vstack([c - n * lane.width_m / 2, (c + n * lane.width_m / 2)[::-1]])


def moving_samples(tracks: pd.DataFrame, settings: LaneSettings, source: str) -> Samples:
    """The thinned moving samples of a canonical track table (see the module docstring)."""
    if tracks.empty:
        raise UserInputError(f"{source}: no vehicles: nothing to infer lanes from")
    fps = float(tracks.attrs.get("fps") or 0.0)
    frame = tracks["frame"].to_numpy(np.int64)
    if fps <= 0:
        dt = np.diff(tracks["t"].to_numpy())
        df = np.diff(frame)
        ok = (df > 0) & (dt > 0)
        fps = float(np.median(df[ok] / dt[ok])) if ok.any() else 30.0
    step = max(1, int(round(fps * settings.sample_dt_s)))
    keep = np.flatnonzero(frame % step == 0)
    seg = tracks["segment"].to_numpy()[keep]
    tid = tracks["track_id"].to_numpy()[keep]
    x = tracks["x"].to_numpy(np.float64)[keep]
    y = tracks["y"].to_numpy(np.float64)[keep]
    t = tracks["t"].to_numpy(np.float64)[keep]
    n = len(keep)
    if n == 0:
        raise UserInputError(f"{source}: no vehicles: nothing to infer lanes from")
    new = np.r_[True, (tid[1:] != tid[:-1]) | (seg[1:] != seg[:-1])]
    start = np.maximum.accumulate(np.where(new, np.arange(n), 0))
    end_flag = np.r_[new[1:], True]
    end = np.minimum.accumulate(np.where(end_flag, np.arange(n), n - 1)[::-1])[::-1]
    k = max(1, int(round(settings.direction_window_s / settings.sample_dt_s)))
    idx = np.arange(n)
    j1 = np.maximum(idx - k, start)
    j2 = np.minimum(idx + k, end)
    dx = x[j2] - x[j1]
    dy = y[j2] - y[j1]
    span = t[j2] - t[j1]
    disp = np.hypot(dx, dy)
    with np.errstate(divide="ignore", invalid="ignore"):
        speed = np.where(span > 0, disp / span, 0.0)
        w = np.where(j2 > j1, disp / (j2 - j1), 0.0)
    moving = (speed >= settings.min_speed_ms) & (span > 0) & np.isfinite(x) & np.isfinite(y)
    if not moving.any():
        raise UserInputError(f"{source}: no moving vehicles (none faster than "
                             f"{settings.min_speed_ms:g} m/s): nothing to infer lanes from")
    m = np.flatnonzero(moving)
    return Samples(x[m], y[m], np.arctan2(dy[m], dx[m]), w[m], t[m], seg[m], tid[m], keep[m])


@dataclass
class Strip:
    """A reference curve (dense, 0.5 m) and the samples projected on it."""

    ref: np.ndarray
    normal: np.ndarray
    s: np.ndarray
    d: np.ndarray
    w: np.ndarray
    members: np.ndarray  # sample indices


def _pieces(smp: Samples, keep: np.ndarray, max_gap_s: float = 1.5) -> np.ndarray:
    """Piece id of each kept sample: runs of one track's consecutive kept samples without a time
    gap > ``max_gap_s``."""
    idx = np.flatnonzero(keep)
    pid = np.full(len(smp.x), -1, np.int64)
    if idx.size == 0:
        return pid
    tr = smp.track[idx]
    sg = smp.segment[idx]
    tt = smp.t[idx]
    new = np.r_[True, (tr[1:] != tr[:-1]) | (sg[1:] != sg[:-1]) | (np.diff(tt) > max_gap_s)
                | (np.diff(idx) > 1)]  # a sample left out (in a junction) ends a piece
    pid[idx] = np.cumsum(new) - 1
    return pid


def _reference(smp: Samples, members: np.ndarray) -> np.ndarray | None:
    """A smoothed reference curve (0.5 m spacing) through one piece's samples."""
    xy = np.column_stack([smp.x[members], smp.y[members]])
    if len(xy) < 3:
        return None
    xy = resample(xy, 1.0)
    if len(xy) < 5:
        return None
    xy = smooth(xy, 5.0)
    return resample(xy, 0.5)


def _project(ref: np.ndarray, smp: Samples, xy_all: np.ndarray, pool: np.ndarray,
             settings: LaneSettings, cos_max: float):
    """Samples of ``pool`` that project onto ``ref`` (within its ends and the strip half-width,
    travelling along it): (indices, nearest ref sample, along offset [m], lateral offset [m])."""
    tang = tangents(ref)
    lo = ref.min(axis=0) - settings.strip_halfwidth_m
    hi = ref.max(axis=0) + settings.strip_halfwidth_m
    cand = np.flatnonzero(pool & (smp.x >= lo[0]) & (smp.x <= hi[0])
                          & (smp.y >= lo[1]) & (smp.y <= hi[1]))
    dist, near = cKDTree(ref).query(xy_all[cand], distance_upper_bound=settings.strip_halfwidth_m)
    ok = np.isfinite(dist)
    cand, near = cand[ok], near[ok]
    rel = xy_all[cand] - ref[near]
    along = (rel * tang[near]).sum(axis=1)
    nrm = np.column_stack([-tang[near, 1], tang[near, 0]])
    lat = (rel * nrm).sum(axis=1)
    # the reference's course over +-12 m (a curve's chord is parallel to its tangent): a lane
    # change of the reference vehicle does not turn the straight traffic beside it away
    ht = _chord_headings(ref, 12.0, 0.5)[near]
    agree = np.cos(smp.theta[cand] - ht) >= cos_max
    inside = (np.abs(along) <= 0.5) & agree & (np.abs(lat) <= settings.strip_halfwidth_m)
    return cand[inside], near[inside], along[inside], lat[inside]


def _recentre(ref: np.ndarray, near: np.ndarray, lat: np.ndarray, w: np.ndarray,
              sigma_m: float = 40.0) -> np.ndarray:
    """``ref`` moved sideways onto the weighted mean lateral offset of its samples, averaged
    along it with a Gaussian of ``sigma_m`` (where there are no samples the shift is held)."""
    n = len(ref)
    wsum = np.bincount(near, w, n)
    dsum = np.bincount(near, w * lat, n)
    sig = sigma_m / 0.5
    ws = gaussian_filter1d(wsum, sig, mode="nearest")
    ds = gaussian_filter1d(dsum, sig, mode="nearest")
    with np.errstate(divide="ignore", invalid="ignore"):
        shift = np.where(ws > 1e-9, ds / ws, 0.0)
    moved = ref + left_normals(ref) * shift[:, None]
    return resample(smooth(moved, 4.0), 0.5)


def build_strips(smp: Samples, outside: np.ndarray, settings: LaneSettings) -> list[Strip]:
    """Greedy strips over the samples outside junction areas (module docstring, step 3)."""
    pid = _pieces(smp, outside)
    n_pieces = int(pid.max()) + 1 if (pid >= 0).any() else 0
    remaining = pid >= 0
    order_idx = np.argsort(pid, kind="stable")
    order_idx = order_idx[pid[order_idx] >= 0]
    bounds = np.searchsorted(pid[order_idx], np.arange(n_pieces + 1))
    xy_all = np.column_stack([smp.x, smp.y])
    cos_max = np.cos(np.radians(settings.strip_heading_deg))
    strips: list[Strip] = []
    dead = np.zeros(n_pieces, bool)
    while True:
        rem = remaining.copy()
        rem_len = np.bincount(pid[rem], smp.w[rem], minlength=n_pieces)
        rem_len[dead] = 0
        best = int(np.argmax(rem_len)) if n_pieces else -1
        if best < 0 or rem_len[best] < settings.min_reference_m:
            break
        members = order_idx[bounds[best]:bounds[best + 1]]
        dead[best] = True
        ref = _reference(smp, members)
        if ref is None:
            remaining[members] = False
            continue
        cand, near, along, lat = _project(ref, smp, xy_all, remaining, settings, cos_max)
        if cand.size >= 10:
            # re-centre the reference on the strip's traffic (its mean offset per 0.5 m,
            # smoothed over ~40 m): one reference vehicle's lane change no longer bends the strip
            ref = _recentre(ref, near, lat, smp.w[cand])
            cand, near, along, lat = _project(ref, smp, xy_all, remaining, settings, cos_max)
        remaining[members] = False
        remaining[cand] = False
        if cand.size < 10:
            continue
        s = near * 0.5 + along
        strips.append(Strip(ref, left_normals(ref), s, lat, smp.w[cand], cand))
    return strips


@dataclass
class _Track:
    stations: list[int] = field(default_factory=list)
    d: list[float] = field(default_factory=list)
    widths: list[float] = field(default_factory=list)
    heights: list[float] = field(default_factory=list)
    traffic: list[float] = field(default_factory=list)
    """Metres driven within ± 1 m of the peak in each station (the station's own samples)."""


def _predicted(tr: _Track, k: int, max_step_m: float) -> float:
    """A linked lane's offset [m] expected at station ``k``: its last offset carried on at its
    last step's rate (at most ``max_step_m`` per station), so a lane drifting across the
    strip where the reference bends (a lane change of the reference vehicle) stays linked."""
    if len(tr.d) < 2:
        return tr.d[-1]
    gap = tr.stations[-1] - tr.stations[-2]
    rate = float(np.clip((tr.d[-1] - tr.d[-2]) / gap, -max_step_m, max_step_m))
    return tr.d[-1] + rate * (k - tr.stations[-1])


def _step(v: np.ndarray, k: int, window: int) -> float:
    """Ratio (≥ 1) of the means of ``v`` over the ``window`` values before ``k`` and from it."""
    before = float(v[k - window:k].mean())
    after = float(v[k:k + window].mean())
    return max(before, after) / max(min(before, after), 1e-9)


def _split_at_steps(tr: _Track, ratio: float, raw_ratio: float,
                    window: int = 3) -> list[_Track]:
    """Cut a linked lane where its traffic steps by more than ``ratio`` (mean peak height of
    the ``window`` stations before vs after) and its own traffic (metres driven near the peak in
    those stations) by ``raw_ratio`` or more: where most of it turns off into a junction, or
    where a junction's traffic joins it. Gradual changes (weaving, lane drops) are kept, and so
    is a lane whose smoothed peak only flattens while it drifts across a bending strip."""
    h = np.asarray(tr.heights, float)
    raw = np.asarray(tr.traffic, float)
    n = len(h)
    if n < 2 * window + 1:
        return [tr]
    cuts = []
    last = 0
    k = window
    while k <= n - window:
        step = _step(h, k, window)
        if step >= ratio and k - last >= window and _step(raw, k, window) >= raw_ratio:
            # the exact cut: the largest single step near k
            j = k - window + 1 + int(np.argmax(np.abs(np.diff(np.log(
                np.maximum(h[k - window:k + window], 1e-9))))))
            cuts.append(j)
            last = j
            k = j + window
            continue
        k += 1
    if not cuts:
        return [tr]
    out = []
    bounds = [0, *cuts, n]
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        out.append(_Track(tr.stations[a:b], tr.d[a:b], tr.widths[a:b], tr.heights[a:b],
                          tr.traffic[a:b]))
    return out


def _aligned_ends(done: list[_Track], settings: LaneSettings) -> tuple[list[int], list[int]]:
    """First and last station of each linked lane, a lane's end moved out to the strip's
    outermost lane end when it stops within ``align_m`` of it and no piece continues it there:
    the lanes of one carriageway end together (at a stop line, where queued vehicles are no
    moving samples, or at the frame edge), not staggered by a station or three."""
    first = [tr.stations[0] if tr.stations else 0 for tr in done]
    last = [tr.stations[-1] if tr.stations else 0 for tr in done]
    real = [i for i, tr in enumerate(done) if len(tr.stations) >= 2]
    if settings.align_m <= 0 or not real:
        return first, last
    reach = int(round(settings.align_m / settings.station_m))
    top = max(last[i] for i in real)
    bottom = min(first[i] for i in real)

    def continued(i: int, after: bool) -> bool:
        tr = done[i]
        for j in real:
            if j == i:
                continue
            o = done[j]
            if after and o.stations[0] > last[i] and abs(o.d[0] - tr.d[-1]) <= 1.5:
                return True
            if not after and o.stations[-1] < first[i] and abs(o.d[-1] - tr.d[0]) <= 1.5:
                return True
        return False

    for i in real:
        if top - reach <= last[i] < top and not continued(i, True):
            last[i] = top
        if bottom < first[i] <= bottom + reach and not continued(i, False):
            first[i] = bottom
    return first, last


def _on_ref(strip: Strip, s: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Points [m] at arc length ``s`` along the strip's reference and lateral offset ``d``."""
    ri = np.clip(s / 0.5, 0, len(strip.ref) - 1)
    at = np.arange(len(strip.ref))
    nx = np.interp(ri, at, strip.normal[:, 0])
    ny = np.interp(ri, at, strip.normal[:, 1])
    nn = np.hypot(nx, ny)
    return np.column_stack([np.interp(ri, at, strip.ref[:, 0]) + d * nx / nn,
                            np.interp(ri, at, strip.ref[:, 1]) + d * ny / nn])


def _to_plane(strip: Strip, q: np.ndarray, sc: np.ndarray, dsm: np.ndarray,
              end_m: float = 8.0) -> np.ndarray:
    """A lane's centre-line [m] at arc lengths ``q`` of the strip from its station offsets
    (``dsm`` at station centres ``sc``): between the first and last station the offsets carried
    onto the reference; beyond them straight on along the lane's own direction over its end
    ``end_m`` (not the reference's course, which may bend away there)."""
    inner = (q >= sc[0]) & (q <= sc[-1])
    out = np.empty((len(q), 2))
    out[inner] = _on_ref(strip, q[inner], np.interp(q[inner], sc, dsm))
    for end, sel in ((0, q < sc[0]), (-1, q > sc[-1])):
        if not sel.any():
            continue
        s0 = float(sc[end])
        s1 = float(np.clip(s0 + (end_m if end == 0 else -end_m), sc[0], sc[-1]))
        if s1 == s0:
            out[sel] = _on_ref(strip, q[sel], np.full(int(sel.sum()), dsm[end]))
            continue
        p0, p1 = _on_ref(strip, np.array([s0, s1]), np.interp([s0, s1], sc, dsm))
        per_m = (p1 - p0) / (s1 - s0)  # plane metres per metre of s, along the lane
        out[sel] = p0 + np.outer(q[sel] - s0, per_m)
    return out


def _strip_lanes(strip: Strip, smp: Samples, settings: LaneSettings,
                 index: int) -> list[InferredLane]:
    """Lanes of one strip (module docstring, step 4)."""
    st = settings.station_m
    b = settings.bin_m
    half = settings.strip_halfwidth_m
    nst = int(np.floor(strip.s.max() / st)) + 1
    nb = int(np.ceil(2 * half / b)) + 1
    si = np.clip((strip.s / st).astype(np.int64), 0, nst - 1)
    di = np.clip(np.round((strip.d + half) / b).astype(np.int64), 0, nb - 1)
    hist = np.bincount(si * nb + di, strip.w, minlength=nst * nb).reshape(nst, nb)
    sm = smooth(smooth(hist.T, 2.5).T, 0.0)
    sm = smooth(sm, 1.0)
    # a lane of min_vehicles vehicles: each adds `st` metres per station over ~0.45 m laterally
    h_min = settings.min_vehicles * st * b / (np.sqrt(2 * np.pi) * 0.45) * 0.6
    dist_bins = max(1, int(settings.min_lane_spacing_m / b))
    win = int(round(1.0 / b))
    centres = np.arange(nb) * b - half
    # a peak counts only where the station itself holds traffic near it: the along-s smoothing
    # spreads a lane's profile ~2 stations past where its samples end (a phantom peak there
    # follows the reference's curvature, not the lane)
    w_min = 0.3 * settings.min_vehicles * st
    # scipy.signal costs ~0.4 s of every command's start-up; only lane inference needs it
    from scipy.signal import find_peaks  # noqa: PLC0415 (heavy, needed here only)

    peaks_at: list[list[tuple[float, float, float]]] = []
    for k in range(nst):
        prof = sm[k]
        found, props = find_peaks(prof, height=h_min, distance=dist_bins)
        out = []
        for p in found:
            # refined on the station's own samples: the weighted mean within ± 1 m, moved
            # there (mean shift) until it settles, so the along-s smoothing does not pull the
            # lane towards the neighbouring stations' offsets where the strip bends away
            c = int(p)
            for _ in range(4):
                lo, hi = max(0, c - win), min(nb, c + win + 1)
                wsum = hist[k, lo:hi].sum()
                if wsum < w_min:
                    break
                dc = float((hist[k, lo:hi] * centres[lo:hi]).sum() / wsum)
                nc = int(np.clip(round((dc + half) / b), 0, nb - 1))
                if nc == c:
                    break
                c = nc
            if wsum < w_min:
                continue
            out.append((dc, float(prof[p]), float(wsum)))
        peaks_at.append(sorted(out))
    # link peaks along s
    active: list[_Track] = []
    done: list[_Track] = []
    for k, peaks in enumerate(peaks_at):
        ds = [p[0] for p in peaks]
        hs = [p[1] for p in peaks]
        ws = [p[2] for p in peaks]
        widths = []
        for j, dj in enumerate(ds):
            sp = [abs(ds[i] - dj) for i in (j - 1, j + 1) if 0 <= i < len(ds)]
            sp = [v for v in sp if settings.min_lane_spacing_m <= v <= settings.max_lane_spacing_m]
            widths.append(float(np.mean(sp)) if sp else np.nan)
        used = set()
        pred = [_predicted(tr, k, settings.max_step_m) for tr in active]
        pairs = sorted(((min(abs(tr.d[-1] - dj), abs(pred[ti] - dj)), ti, j)
                        for ti, tr in enumerate(active) for j, dj in enumerate(ds)),
                       key=lambda v: v[0])
        taken_tracks: set[int] = set()
        for gap, ti, j in pairs:
            if gap > settings.max_step_m or ti in taken_tracks or j in used:
                continue
            taken_tracks.add(ti)
            used.add(j)
            active[ti].stations.append(k)
            active[ti].d.append(ds[j])
            active[ti].widths.append(widths[j])
            active[ti].heights.append(hs[j])
            active[ti].traffic.append(ws[j])
        for j, dj in enumerate(ds):
            if j not in used:
                active.append(_Track([k], [dj], [widths[j]], [hs[j]], [ws[j]]))
        still: list[_Track] = []
        for tr in active:
            (still if k - tr.stations[-1] <= 2 else done).append(tr)
        active = still
    done += active
    if settings.traffic_step > 0:
        done = [piece for tr in done
                for piece in _split_at_steps(tr, settings.traffic_step, settings.traffic_step_raw)]
    first_k, last_k = _aligned_ends(done, settings)
    lanes = []
    for tr, k0, k1 in zip(done, first_k, last_k, strict=True):
        if len(tr.stations) < 2:
            continue
        stations = np.asarray(tr.stations, float)
        dvals = np.asarray(tr.d, float)
        # extent: the samples near this lane's offsets in its stations (ends aligned)
        s_lo = k0 * st
        s_hi = (k1 + 1) * st
        if s_hi - s_lo < settings.min_lane_length_m:
            continue
        sc = (stations + 0.5) * st
        q = np.arange(s_lo, s_hi + 1e-9, 1.0)
        q = q[q <= (len(strip.ref) - 1) * 0.5]
        if q.size < 2:
            continue
        centre = resample(_to_plane(strip, q, sc, smooth_trend(dvals, 1.5)), 1.0)
        if len(centre) < 2:
            continue
        wv = np.asarray(tr.widths, float)
        width = float(np.nanmedian(wv)) if np.isfinite(wv).any() else np.nan
        lanes.append(InferredLane(centre, width, mean_heading(centre),
                                  float(arc_length(centre)[-1]), strip=index,
                                  spacings=wv[np.isfinite(wv)],
                                  peak=float(np.median(tr.heights))))
    return lanes


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.hypot(v[0], v[1]))
    return v / n if n > 0 else np.array([1.0, 0.0])


def _continuation(a: InferredLane, b: InferredLane, settings: LaneSettings) -> np.ndarray | None:
    """The joined centre-line when ``b`` continues ``a``: ``b`` starts near ``a``'s end (up to
    three stations after it, within 1.5 m sideways) or overlaps its tail (starting within
    1.5 m of it, ``a``'s end within 1.5 m of ``b``; an overlap longer than three stations also
    within 1.5 m along 80 % of it), travelling the same way, and reaches beyond it; None
    otherwise."""
    ca, cb = a.centreline_m, b.centreline_m
    if len(ca) < 2 or len(cb) < 2:
        return None
    end = ca[-1]
    ta = _unit(ca[-1] - ca[max(0, len(ca) - 6)])  # over the last / first 5 m
    tb = _unit(cb[min(5, len(cb) - 1)] - cb[0])
    if float(ta @ tb) < np.cos(np.radians(15)):
        return None
    reach = 3 * settings.station_m
    gap = cb[0] - end
    along = float(gap @ ta)
    if along > reach or float((cb[-1] - end) @ ta) <= 0:
        return None
    if along >= 0:
        lateral = abs(float(gap @ np.array([-ta[1], ta[0]])))
        if lateral > 1.5:
            return None
        return resample(np.vstack([ca, cb]), 1.0)
    # overlap: b's start beside a's tail, a's end beside b's head, and b beside a all along
    # the overlap (two strips share a stretch where one's reference bends away from the other)
    da, ia = cKDTree(ca).query(cb[0])
    db, _ = cKDTree(cb).query(end)
    if da > 1.5 or db > 1.5:
        return None
    if along < -reach:
        shared = cb[(cb - end) @ ta <= 0]
        if np.mean(cKDTree(ca).query(shared)[0] <= 1.5) < 0.8:
            return None
    keep_b = cb[(cb - ca[int(ia)]) @ ta > 0]
    joined = np.vstack([ca[:int(ia) + 1], keep_b])
    return resample(smooth(resample(joined, 1.0), 3.0), 1.0)


def _join(lanes: list[InferredLane], settings: LaneSettings) -> list[InferredLane]:
    """Join lane pieces of different strips that continue one another (:func:`_continuation`):
    a lane cut where one strip's reference ends and another's begins."""
    changed = True
    while changed:
        changed = False
        for i, a in enumerate(lanes):
            for j, b in enumerate(lanes):
                if i == j or a.strip == b.strip:  # a strip's own pieces end for a reason
                    continue
                centre = _continuation(a, b, settings)
                if centre is None:
                    continue
                la, lb = a.length_m, b.length_m
                wa = a.width_m if np.isfinite(a.width_m) else b.width_m
                wb = b.width_m if np.isfinite(b.width_m) else a.width_m
                width = (wa * la + wb * lb) / (la + lb) if np.isfinite(wa) else np.nan
                lanes[i] = InferredLane(centre, float(width), mean_heading(centre),
                                        float(arc_length(centre)[-1]), strip=a.strip,
                                        spacings=np.r_[a.spacings, b.spacings],
                                        peak=(a.peak * la + b.peak * lb) / (la + lb))
                del lanes[j]
                changed = True
                break
            if changed:
                break
    return lanes


def _drop_faint(lanes: list[InferredLane], settings: LaneSettings) -> list[InferredLane]:
    """Drop a faint trace beside a busy lane: a lane that runs within ``max_lane_spacing_m`` of
    another, parallel (10°), for most (60 %) of its length with less than ``faint_ratio`` of its
    peak height (a few vehicles cutting a ramp's corner, not a lane of their own), and a faint
    lane-change trace from one busy lane to another (:func:`_lane_change_trace`)."""
    if settings.faint_ratio <= 0:
        return lanes
    cos10 = np.cos(np.radians(10.0))
    hd = [_chord_headings(lane.centreline_m) for lane in lanes]
    trees = [cKDTree(lane.centreline_m) for lane in lanes]
    drop = set()
    for i, lane in enumerate(lanes):
        c = lane.centreline_m
        for k, other in enumerate(lanes):
            if k == i or k in drop or lane.peak >= settings.faint_ratio * other.peak:
                continue
            dist, near = trees[k].query(c, distance_upper_bound=settings.max_lane_spacing_m)
            ok = np.isfinite(dist)
            if not ok.any():
                continue
            par = ok.copy()
            par[ok] = np.cos(hd[k][near[ok]] - hd[i][ok]) >= cos10
            if par.mean() >= 0.6:
                drop.add(i)
                break
        if i not in drop and _lane_change_trace(i, lanes, trees, hd, settings):
            drop.add(i)
    return [lane for i, lane in enumerate(lanes) if i not in drop]


def _lane_change_trace(i: int, lanes: list[InferredLane], trees: list, hd: list[np.ndarray],
                       settings: LaneSettings) -> bool:
    """True when lane ``i`` starts on one lane and ends on another (each end within
    ``max_step_m`` of its centre-line, travelling within 30° of it) that both carry more than
    1 / ``faint_ratio`` times its traffic: vehicles changing lanes between them (a ramp's
    vehicles merging), not a lane of its own."""
    c = lanes[i].centreline_m
    ends = []
    for point, h in ((c[0], hd[i][0]), (c[-1], hd[i][-1])):
        near = -1
        for k, tree in enumerate(trees):
            if k == i or lanes[i].peak >= settings.faint_ratio * lanes[k].peak:
                continue
            dist, j = tree.query(point)
            if dist <= settings.max_step_m and np.cos(hd[k][j] - h) >= np.cos(np.radians(30)):
                near = k
                break
        ends.append(near)
    return ends[0] >= 0 and ends[1] >= 0 and ends[0] != ends[1]


def _chord_headings(c: np.ndarray, half_m: float = 5.0, spacing_m: float = 1.0) -> np.ndarray:
    """Local travel direction [rad] at each point of a centre-line of ``spacing_m`` points: the
    chord over ± ``half_m`` (so noise in the peak offsets does not count)."""
    k = max(1, int(round(half_m / spacing_m)))
    i = np.arange(len(c))
    a = c[np.maximum(i - k, 0)]
    b = c[np.minimum(i + k, len(c) - 1)]
    return np.arctan2(b[:, 1] - a[:, 1], b[:, 0] - a[:, 0])


def _alongside(lanes: list[InferredLane], settings: LaneSettings) -> list[np.ndarray]:
    """Per lane, per centre-line point: +1 where another lane runs beside it (``min_gap`` ..
    ``max_gap`` away) in the same direction (within ``parallel_deg``), -1 where other lanes are
    beside it but none so (it converges on, diverges from or turns across them; lanes of the
    opposite direction do not count, nor lanes with less than ``diverge_min_support`` of its
    peak height), 0 where no lane is beside it."""
    lo, hi = settings.diverge_min_gap_m, settings.diverge_max_gap_m
    cos_par = np.cos(np.radians(settings.diverge_parallel_deg))
    pts = [lane.centreline_m for lane in lanes]
    hd = [_chord_headings(c) for c in pts]
    trees = [cKDTree(c) for c in pts]
    out = []
    for i, c in enumerate(pts):
        parallel = np.zeros(len(c), bool)
        across = np.zeros(len(c), bool)
        for k, tree in enumerate(trees):
            if k == i or lanes[k].peak < settings.diverge_min_support * lanes[i].peak:
                continue  # itself, or a faint trace beside a busy lane (corner cutters)
            dist, near = tree.query(c, distance_upper_bound=hi)  # the lane's nearest point
            ok = np.isfinite(dist) & (dist >= lo)
            if not ok.any():
                continue
            cosd = np.cos(hd[k][np.minimum(near, len(pts[k]) - 1)] - hd[i])
            parallel |= ok & (cosd >= cos_par)
            across |= ok & (cosd > 0.3) & (cosd < cos_par)  # opposing traffic says nothing
        state = np.where(parallel, 1, np.where(across, -1, 0)).astype(np.int8)
        out.append(state)
    return out


def _split_at_divergence(lanes: list[InferredLane], settings: LaneSettings) -> list[InferredLane]:
    """Cut each lane where it joins or leaves the carriageway beside it: a ramp converging on
    an auxiliary lane, an auxiliary lane diverging into an off-ramp, a right-turn channel
    curving away from its approach (:func:`_alongside`: runs beside a parallel lane vs runs
    across or away from other lanes; points with no lane beside them take the state of the
    nearest point that has one). Runs shorter than ``diverge_min_run_m`` join their neighbour,
    and so do consecutive runs whose mean headings agree within ``diverge_turn_deg`` (the
    lane itself does not turn there)."""
    if settings.diverge_max_gap_m <= 0:
        return lanes
    states = _alongside(lanes, settings)
    cos_turn = np.cos(np.radians(settings.diverge_turn_deg))
    out: list[InferredLane] = []
    min_run = max(1, int(round(settings.diverge_min_run_m)))
    for lane, st in zip(lanes, states, strict=True):
        c = lane.centreline_m
        known = np.flatnonzero(st != 0)
        if known.size == 0 or len(c) < 2 * min_run:
            out.append(lane)
            continue
        # fill the unknown points from the nearest known one
        idx = np.arange(len(c))
        pos = np.clip(np.searchsorted(known, idx), 1, max(1, known.size - 1))
        left = known[np.clip(pos - 1, 0, known.size - 1)]
        right = known[np.clip(pos, 0, known.size - 1)]
        pick = np.where(np.abs(idx - left) <= np.abs(right - idx), left, right)
        lab = st[pick]
        # runs; short runs join the previous (or next) run
        cuts = [0, *(np.flatnonzero(np.diff(lab) != 0) + 1).tolist(), len(c)]
        runs = [[a, b, int(lab[a])] for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
        changed = True
        while changed and len(runs) > 1:
            changed = False
            k = min(range(len(runs)), key=lambda r: runs[r][1] - runs[r][0])
            if runs[k][1] - runs[k][0] < min_run:
                if k > 0:
                    runs[k - 1][1] = runs[k][1]
                else:
                    runs[1][0] = runs[0][0]
                del runs[k]
                merged = [runs[0]]
                for r in runs[1:]:
                    if r[2] == merged[-1][2]:
                        merged[-1][1] = r[1]
                    else:
                        merged.append(r)
                runs = merged
                changed = True
        # a cut stands only where the lane itself turns: the runs' mean headings differ by
        # more than diverge_turn_deg (not where a neighbour bends or ends beside it)
        k = 1
        while k < len(runs):
            ha = mean_heading(c[runs[k - 1][0]:runs[k - 1][1]])
            hb = mean_heading(c[runs[k][0]:runs[k][1]])
            if np.cos(ha - hb) >= cos_turn:
                runs[k - 1][1] = runs[k][1]
                del runs[k]
            else:
                k += 1
        if len(runs) == 1:
            out.append(lane)
            continue
        # where a short channel (< diverge_channel_m) leaves the carriageway the cut moves
        # diverge_lead_m upstream: the channel begins where its taper begins, before it has
        # turned by diverge_parallel_deg. A ramp with a course of its own keeps the cut (the
        # lane beside it still carries traffic there), and so does every joining lane
        lead = int(round(settings.diverge_lead_m))
        for ri in range(1, len(runs)):
            prev, cur = runs[ri - 1], runs[ri]
            if prev[2] > 0 > cur[2] and cur[1] - cur[0] < settings.diverge_channel_m:
                shift = min(lead, max(0, prev[1] - prev[0] - min_run))
                prev[1] -= shift
                cur[0] -= shift
        for a, b, _ in runs:
            piece = c[max(0, a - 1) if a > 0 else 0:b]
            if len(piece) < 2:
                continue
            out.append(InferredLane(piece, lane.width_m, mean_heading(piece),
                                    float(arc_length(piece)[-1]), strip=lane.strip,
                                    spacings=lane.spacings, peak=lane.peak))
    return out


def _dedupe(lanes: list[InferredLane]) -> list[InferredLane]:
    """Drop a lane that runs within 1.2 m of a longer one for most of its length."""
    order = sorted(range(len(lanes)), key=lambda i: -lanes[i].length_m)
    kept: list[int] = []
    for i in order:
        c = lanes[i].centreline_m
        dup = False
        for j in kept:
            tree = cKDTree(lanes[j].centreline_m)
            dist, _ = tree.query(c)
            if np.mean(dist <= 1.2) >= 0.6 and np.cos(lanes[i].heading_rad - lanes[j].heading_rad) > 0.7:
                dup = True
                break
        if not dup:
            kept.append(i)
    return [lanes[i] for i in sorted(kept)]


def order_lanes(lanes: list[InferredLane]) -> list[InferredLane]:
    """A deterministic order: by rounded heading, then by position across the travel direction."""
    def key(lane: InferredLane) -> tuple[float, float, float]:
        h = lane.heading_rad
        mid = lane.centreline_m[len(lane.centreline_m) // 2]
        across = -mid[0] * np.sin(h) + mid[1] * np.cos(h)
        return (round(float(np.degrees(wrap(h))) / 45.0), -round(float(across), 1),
                round(float(mid[0]), 1))
    return sorted(lanes, key=key)


def _widths(lanes: list[InferredLane], settings: LaneSettings) -> None:
    """Each lane's width: the median of its spacings within ± 20 % of the site's median spacing
    (a spacing to a lane that is not the adjacent one is no width); the site median without."""
    every = np.concatenate([lane.spacings for lane in lanes]) if lanes else np.zeros(0)
    typical = float(np.median(every)) if every.size else settings.default_width_m
    for lane in lanes:
        sp = lane.spacings[(lane.spacings >= 0.8 * typical) & (lane.spacings <= 1.2 * typical)]
        lane.width_m = float(np.median(sp)) if sp.size >= 3 else typical


def infer_lanes(tracks: pd.DataFrame, *, settings: LaneSettings | None = None,
                source: str = "tracks") -> InferredLanes:
    """Lanes of a canonical track table (site frame); see the module docstring.

    ``source`` names the recording in error messages. Raises :class:`UserInputError` when
    there are no vehicles or none moving.
    """
    settings = settings or LaneSettings()
    smp = moving_samples(tracks, settings, source)
    mask = junction_mask(smp.x, smp.y, smp.theta, smp.w, cell_m=settings.junction_cell_m,
                         coherence=settings.junction_coherence,
                         window=settings.junction_window, grow=settings.junction_grow)
    outside = ~mask.contains(smp.x, smp.y)
    strips = build_strips(smp, outside, settings)
    lanes: list[InferredLane] = []
    for i, strip in enumerate(strips):
        lanes += _strip_lanes(strip, smp, settings, i)
    lanes = _join(lanes, settings)
    lanes = _dedupe(lanes)
    lanes = [lane for lane in lanes if lane.length_m >= settings.min_lane_length_m]
    lanes = _drop_faint(lanes, settings)
    lanes = _split_at_divergence(lanes, settings)
    lanes = [lane for lane in lanes if lane.length_m >= 0.8 * settings.diverge_min_run_m]
    _widths(lanes, settings)
    lanes = order_lanes(lanes)
    log.info("%s: %d lane(s) in %d strip(s), %d junction area(s)", source, len(lanes),
             len(strips), len(mask.polygons))
    return InferredLanes(lanes, mask.polygons, mask, smp, settings)
