"""Post-encroachment time (PET) from vehicle footprints, with exact sub-frame interpolation.

Definition (safety_notes.md): the box-based PET of two vehicles is the minimum of |t_A − t_B| over
all times t_A, t_B at which A's footprint at t_A overlaps B's footprint at t_B — the minimum over
every point either vehicle covered of the gap between the two visits. The centre-point PET uses
only the crossing points of the two centre paths.

How it is computed, per segment of a recording:

1. **Motion pieces.** Each track is sampled every ``step_s`` (≤ 0.1 s) and moves *linearly*
   between samples with the piece's mean heading (sub-frame interpolation). Runs of standing
   still (by the speed column) are merged into long pieces, so a vehicle waiting 60 s at a red
   light costs a handful of pieces, not 600.
2. **Coarse grid** (cell ``cell_m``): each piece's swept bounds mark cells; per (vehicle, cell)
   the occupancy interval [first, last] is kept. For two vehicles sharing a cell, the gap between
   their intervals is a *lower bound* of their PET, so pairs whose bound exceeds the horizon are
   dropped without any further work.
3. **Exact refinement** of piece pairs: for one piece of A (time α ∈ [0, T_A]) and one of B
   (β ∈ [0, T_B]) the four separating-axis conditions are slabs in the (α, σ = β − α) plane, so
   the set of feasible time offsets τ = t_B − t_A is an interval computed in closed form
   (:func:`offset_interval`). PET = min |τ| over the piece pairs; 0 means the boxes overlapped
   at the same time (flagged as an overlap, not a PET). Pass 1 refines each pair's most
   promising cells; pass 2 every other cell whose lower bound is below the pass-1 value — so
   the result is the exact minimum, independent of the grid (tested). Within a cell only piece
   pairs close enough in time are formed (binary search on the time-ordered pieces), each piece
   pair only in one cell, and overlapping sampled footprints give an early upper bound.
4. **Centre-point PET**: all crossings of the two centre paths, on their own finer grid.

Sampling at frame instants only biases PET upward (0.133 s at 30 fps for a case whose exact value
is 0.091 s); step 3 is exact for the interpolated motion, so 10 Hz and 30 fps tracks agree.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pandas as pd

from citysim_twin.safety.measures import Boxes, boxes_overlap
from citysim_twin.safety.pruning import box_half_extents, expand_ranges, swept_aabb
from citysim_twin.safety.ttc_scan import frame_stride, infer_fps, sampled_rows
from citysim_twin.tracks import same_vehicle

log = logging.getLogger(__name__)

PET_COLUMNS = (
    "track_a", "track_b", "pet_box", "pet_overlap", "t_pet_a", "t_pet_b", "x_pet", "y_pet",
    "heading_pet_a", "heading_pet_b", "pet_centre", "t_pet_centre_a", "t_pet_centre_b",
    "x_pet_centre", "y_pet_centre",
)


@dataclass(frozen=True)
class Pieces:
    """Linear motion pieces of all tracks, sorted by (track, t0)."""

    track: np.ndarray
    t0: np.ndarray
    t1: np.ndarray
    x0: np.ndarray
    y0: np.ndarray
    x1: np.ndarray
    y1: np.ndarray
    heading: np.ndarray
    half_length: np.ndarray
    half_width: np.ndarray

    def __len__(self) -> int:
        return len(self.track)

    @property
    def duration(self) -> np.ndarray:
        return self.t1 - self.t0

    def velocity(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Velocity [m/s] of pieces ``idx`` (0 for zero-duration pieces)."""
        dur = self.t1[idx] - self.t0[idx]
        dur = np.where(dur > 0, dur, 1.0)
        return (self.x1[idx] - self.x0[idx]) / dur, (self.y1[idx] - self.y0[idx]) / dur

    def bounds(self) -> tuple[np.ndarray, ...]:
        """Swept axis-aligned bounds (xmin, xmax, ymin, ymax) of each piece [m]."""
        ex, ey = box_half_extents(
            np.cos(self.heading), np.sin(self.heading), self.half_length, self.half_width
        )
        return swept_aabb(self.x0, self.y0, ex, ey, self.x1 - self.x0, self.y1 - self.y0)

    def position(self, idx: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centre [m] of pieces ``idx`` at times ``t`` [s] (clipped to the piece)."""
        dur = self.duration[idx]
        f = np.clip((t - self.t0[idx]) / np.where(dur > 0, dur, 1.0), 0.0, 1.0)
        return (self.x0[idx] + f * (self.x1[idx] - self.x0[idx]),
                self.y0[idx] + f * (self.y1[idx] - self.y0[idx]))


def _circular_mean(h0: np.ndarray, h1: np.ndarray) -> np.ndarray:
    return np.arctan2(np.sin(h0) + np.sin(h1), np.cos(h0) + np.cos(h1))


def build_pieces(
    tracks: pd.DataFrame, *, step_s: float = 0.1, still_speed: float = 0.5, merge_m: float = 0.5
) -> Pieces:
    """Motion pieces of one segment's tracks (see the module docstring).

    A sample step whose two ends both have ``speed`` < ``still_speed`` [m/s] counts as standing
    still (the speed column, not the noisy position steps, decides); consecutive still steps
    merge into one piece until the distance driven (∫ speed dt) reaches ``merge_m`` [m].
    """
    rows = sampled_rows(tracks, frame_stride(infer_fps(tracks), step_s))
    tid = rows["track_id"].to_numpy()
    frame = rows["frame"].to_numpy()
    if len(tid) > 1 and not np.all((tid[1:] > tid[:-1])
                                   | ((tid[1:] == tid[:-1]) & (frame[1:] > frame[:-1]))):
        rows = rows.sort_values(["track_id", "frame"], kind="stable")
        tid = rows["track_id"].to_numpy()
    t = rows["t"].to_numpy(np.float64)
    x, y = rows["x"].to_numpy(np.float64), rows["y"].to_numpy(np.float64)
    h = rows["heading"].to_numpy(np.float64)
    v = np.abs(rows["speed"].to_numpy(np.float64))
    hl = rows["length"].to_numpy(np.float64) / 2.0
    hw = rows["width"].to_numpy(np.float64) / 2.0
    same = np.r_[tid[1:] == tid[:-1], False]
    first = np.r_[True, tid[1:] != tid[:-1]]
    lonely = first & ~same  # single-sample tracks: one zero-length piece so they still occupy space
    s = np.flatnonzero(same)  # a step from sample s to s + 1
    still = (v[s] < still_speed) & (v[s + 1] < still_speed)
    driven = 0.5 * (v[s] + v[s + 1]) * (t[s + 1] - t[s])
    # runs of consecutive still steps of one track, cut into chunks of driven distance < merge_m
    new_run = np.r_[True, ~(still[1:] & still[:-1] & (s[1:] == s[:-1] + 1))]
    run = np.cumsum(new_run) - 1
    cum = np.cumsum(driven)
    run_start = (cum - driven)[new_run][run]
    chunk = np.floor((cum - run_start) / merge_m).astype(np.int64)
    key_change = np.r_[True, (run[1:] != run[:-1]) | (chunk[1:] != chunk[:-1])]
    g_first = s[key_change]
    g_last = (s + 1)[np.r_[key_change[1:], True]] if len(s) else s  # end of each group's last step
    lone = np.flatnonzero(lonely)
    start_idx = np.r_[g_first, lone]
    end_idx = np.r_[g_last, lone]
    order = np.lexsort((t[start_idx], tid[start_idx]))
    start_idx, end_idx = start_idx[order], end_idx[order]
    return Pieces(
        track=tid[start_idx], t0=t[start_idx], t1=t[end_idx],
        x0=x[start_idx], y0=y[start_idx], x1=x[end_idx], y1=y[end_idx],
        heading=_circular_mean(h[start_idx], h[end_idx]),
        half_length=np.maximum(hl[start_idx], hl[end_idx]),
        half_width=np.maximum(hw[start_idx], hw[end_idx]),
    )


# ---- exact offset interval for one pair of pieces ----------------------------------------------

def offset_interval(p: Pieces, ia: np.ndarray, ib: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Offsets τ = t_B − t_A [s] at which pieces ``ia`` (of A) and ``ib`` (of B) overlap.

    Returns ``(tau_lo, tau_hi)``; empty where tau_lo > tau_hi. Exact for linear motion with
    constant heading inside each piece.
    """
    lo_s, hi_s, _ = _sigma_bounds(p, ia, ib)
    base = p.t0[ib] - p.t0[ia]
    return base + lo_s, base + hi_s


def _slabs(p: Pieces, ia, ib):
    """Coefficients of lo ≤ a·α + b·σ ≤ hi: 4 axis slabs and 2 time boxes, each (n, 6)."""
    vax, vay = p.velocity(ia)
    vbx, vby = p.velocity(ib)
    ca, sa = np.cos(p.heading[ia]), np.sin(p.heading[ia])
    cb, sb = np.cos(p.heading[ib]), np.sin(p.heading[ib])
    cd, sd = np.abs(ca * cb + sa * sb), np.abs(sb * ca - cb * sa)
    la, wa, lb, wb = p.half_length[ia], p.half_width[ia], p.half_length[ib], p.half_width[ib]
    dx, dy = p.x0[ib] - p.x0[ia], p.y0[ib] - p.y0[ia]
    axes = ((ca, sa), (sa, -ca), (cb, sb), (sb, -cb))
    radii = (la + lb * cd + wb * sd, wa + lb * sd + wb * cd,
             lb + la * cd + wa * sd, wb + la * sd + wa * cd)
    n = len(ia)
    A, B, LO, HI = (np.empty((n, 6)) for _ in range(4))
    for k, ((ux, uy), r) in enumerate(zip(axes, radii)):
        pk = dx * ux + dy * uy
        qk = vbx * ux + vby * uy  # B's velocity on the axis
        rk = vax * ux + vay * uy  # A's velocity on the axis
        # |pk + qk·β − rk·α| ≤ r with β = α + σ
        A[:, k], B[:, k], LO[:, k], HI[:, k] = qk - rk, qk, -r - pk, r - pk
    A[:, 4], B[:, 4], LO[:, 4], HI[:, 4] = 1.0, 0.0, 0.0, p.duration[ia]  # 0 ≤ α ≤ T_A
    A[:, 5], B[:, 5], LO[:, 5], HI[:, 5] = 1.0, 1.0, 0.0, p.duration[ib]  # 0 ≤ α + σ ≤ T_B
    return A, B, LO, HI


def _sigma_bounds(p: Pieces, ia, ib, eps: float = 1e-12):
    """σ-interval where some α satisfies every slab; also the slab coefficients."""
    A, B, LO, HI = _slabs(p, ia, ib)
    flat = np.abs(A) < eps  # slab does not involve α: a direct bound on σ
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = np.where(flat, 0.0, 1.0 / np.where(flat, 1.0, A))
        lo_a = np.where(inv > 0, LO, HI) * inv  # α ≥ l0 + l1·σ
        hi_a = np.where(inv > 0, HI, LO) * inv  # α ≤ u0 + u1·σ
        slope = -B * inv
        l0 = np.where(flat, -np.inf, lo_a)
        u0 = np.where(flat, np.inf, hi_a)
        s_lo = np.full(len(ia), -np.inf)
        s_hi = np.full(len(ia), np.inf)
        # flat slabs: LO ≤ B·σ ≤ HI
        bflat = flat & (np.abs(B) >= eps)
        binv = np.where(bflat, 1.0 / np.where(bflat, B, 1.0), 0.0)
        f_lo = np.where(binv > 0, LO * binv, HI * binv)
        f_hi = np.where(binv > 0, HI * binv, LO * binv)
        s_lo = np.maximum(s_lo, np.where(bflat, f_lo, -np.inf).max(axis=1))
        s_hi = np.minimum(s_hi, np.where(bflat, f_hi, np.inf).min(axis=1))
        dead = (flat & ~bflat & ((LO > 0) | (HI < 0))).any(axis=1)
        # every (lower k, upper m): l0_k + l1_k σ ≤ u0_m + u1_m σ; a flat slab has l0 = −inf,
        # u0 = +inf, so its combinations give c = −inf: no constraint whatever d is
        c = l0[:, :, None] - u0[:, None, :]
        d = slope[:, :, None] - slope[:, None, :]
        bound = -c / d
        s_hi = np.minimum(s_hi, np.where(d > 0, bound, np.inf).min(axis=(1, 2)))
        s_lo = np.maximum(s_lo, np.where(d < 0, bound, -np.inf).max(axis=(1, 2)))
        dead |= ((d == 0) & (c > 0)).any(axis=(1, 2))
    s_lo[dead], s_hi[dead] = np.inf, -np.inf
    return s_lo, s_hi, (l0, u0, slope)


def _alpha_at(coef, rows: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Midpoint of the feasible α-range at offset σ for the given piece pairs."""
    l0, u0, slope = (c[rows] for c in coef)
    with np.errstate(invalid="ignore"):
        lo = np.nanmax(np.where(np.isfinite(l0), l0 + slope * sigma[:, None], -np.inf), axis=1)
        hi = np.nanmin(np.where(np.isfinite(u0), u0 + slope * sigma[:, None], np.inf), axis=1)
    return 0.5 * (lo + hi)


# ---- centre-point crossings ---------------------------------------------------------------------

def centre_crossings(p: Pieces, ia, ib):
    """Crossing of the centre paths of pieces ia and ib: (found, t_A, t_B, x, y)."""
    ax, ay = p.x0[ia], p.y0[ia]
    rx, ry = p.x1[ia] - ax, p.y1[ia] - ay
    bx, by = p.x0[ib], p.y0[ib]
    sx, sy = p.x1[ib] - bx, p.y1[ib] - by
    den = rx * sy - ry * sx
    qx, qy = bx - ax, by - ay
    safe = np.where(den != 0, den, 1.0)
    u = (qx * sy - qy * sx) / safe  # along A
    v = (qx * ry - qy * rx) / safe  # along B
    found = (den != 0) & (u >= 0) & (u <= 1) & (v >= 0) & (v <= 1)
    ta = p.t0[ia] + u * p.duration[ia]
    tb = p.t0[ib] + v * p.duration[ib]
    return found, ta, tb, ax + u * rx, ay + u * ry


# ---- the whole search ---------------------------------------------------------------------------

@dataclass(frozen=True)
class PetParams:
    """PET search settings: horizon [s], sampling step [s], grid cell [m], refinement."""

    horizon_s: float = 5.0
    step_s: float = 0.1
    cell_m: float = 4.0
    refine_slack_s: float = 0.5
    refine_cells: int = 6
    chunk_pairs: int = 1 << 15  # piece pairs per exact-interval block
    chunk_jobs: int = 1 << 22  # piece pairs expanded at once (bounds memory)


def _cell_occupancy(p: Pieces, cell: float):
    """Per (track, cell): occupancy interval and the range of its pieces (sorted by track, cell)."""
    xmin, xmax, ymin, ymax = p.bounds()
    ix0, ix1 = np.floor(xmin / cell).astype(np.int64), np.floor(xmax / cell).astype(np.int64)
    iy0, iy1 = np.floor(ymin / cell).astype(np.int64), np.floor(ymax / cell).astype(np.int64)
    nx, ny = ix1 - ix0 + 1, iy1 - iy0 + 1
    piece, k = expand_ranges(np.zeros(len(p), np.int64), nx * ny)
    cx = ix0[piece] + k % nx[piece]
    cy = iy0[piece] + k // nx[piece]
    cx_min, cy_min = cx.min(), cy.min()
    cell_id = (cx - cx_min) * (int(cy.max() - cy_min) + 1) + (cy - cy_min)
    order = np.lexsort((piece, cell_id, p.track[piece]))
    piece, cell_id, cx, cy = piece[order], cell_id[order], cx[order], cy[order]
    trk = p.track[piece]
    new = np.r_[True, (trk[1:] != trk[:-1]) | (cell_id[1:] != cell_id[:-1])]
    starts = np.flatnonzero(new)
    ends = np.r_[starts[1:], len(piece)]
    t_in = np.minimum.reduceat(p.t0[piece], starts)
    t_out = np.maximum.reduceat(p.t1[piece], starts)
    return {
        "track": trk[starts], "cell": cell_id[starts], "t_in": t_in, "t_out": t_out,
        "first": starts, "count": ends - starts, "cx": cx[starts], "cy": cy[starts],
    }, piece


def _cell_pairs(occ: dict, horizon: float):
    """(occupancy e, occupancy f) in the same cell, different tracks, interval gap ≤ horizon."""
    order = np.lexsort((occ["t_in"], occ["cell"]))
    cell, t_in, t_out = occ["cell"][order], occ["t_in"][order], occ["t_out"][order]
    span = float(t_out.max() - t_in.min()) + 2.0 * horizon + 1.0
    base = float(t_in.min())
    key = (cell - cell.min()).astype(np.float64) * span + (t_in - base)
    end = np.searchsorted(key, (cell - cell.min()) * span + (t_out - base) + horizon, "right")
    start = np.arange(len(key)) + 1
    owner, other = expand_ranges(start, np.maximum(end - start, 0))
    e, f = order[owner], order[other]
    keep = occ["cell"][e] == occ["cell"][f]
    e, f = e[keep], f[keep]
    gap = np.maximum(occ["t_in"][f] - occ["t_out"][e], 0.0)
    return e, f, gap


def pair_pet(tracks: pd.DataFrame, params: PetParams = PetParams()) -> pd.DataFrame:
    """Box and centre PET of every vehicle pair of one segment with box PET ≤ horizon.

    One row per pair (``track_a`` < ``track_b``; never two pieces of one vehicle,
    :func:`~citysim_twin.tracks.same_vehicle`), columns :data:`PET_COLUMNS`; ``pet_overlap``
    marks pairs whose footprints overlapped at the same time (``pet_box`` = 0). Times [s] are the
    vehicles' times at the conflict point; ``x_pet``/``y_pet`` the midpoint of their centres.
    """
    empty = pd.DataFrame({c: np.zeros(0) for c in PET_COLUMNS})
    if tracks["track_id"].nunique() < 2:
        return empty
    p = build_pieces(tracks, step_s=params.step_s)
    jobs = _Jobs.of(p, params.cell_m, params.horizon_s)
    if jobs is None:
        return empty
    best = _Best(jobs.n_pairs, params.horizon_s)
    bounds = p.bounds()
    # pass 1: each pair's most promising cells (lowest lower bounds) give an upper bound
    rank = jobs.rank_in_pair()
    first = (rank < params.refine_cells) & (jobs.gap <= jobs.pair_min_gap() + params.refine_slack_s)
    horizon = np.full(jobs.n_pairs, params.horizon_s)
    jobs.run(first, lambda ia, ib, pid: _refine_chunk(p, bounds, ia, ib, pid, best, params),
             params.chunk_jobs, horizon)
    # pass 2: every other cell whose lower bound could still beat the pair's best — exact
    rest = ~first & (jobs.gap < best.pet[jobs.pair_id])
    jobs.run(rest, lambda ia, ib, pid: _refine_chunk(p, bounds, ia, ib, pid, best, params),
             params.chunk_jobs, np.minimum(best.pet, params.horizon_s))
    # centre-point PET: every crossing of the two centre paths within the horizon
    centre = Pieces(p.track, p.t0, p.t1, p.x0, p.y0, p.x1, p.y1, p.heading,
                    np.zeros(len(p)), np.zeros(len(p)))
    cjobs = _Jobs.of(centre, params.cell_m / 2.0, params.horizon_s)
    if cjobs is not None:
        cpid = jobs.pair_index(cjobs.pair_a, cjobs.pair_b)
        cjobs.run(np.ones(len(cjobs.e), bool),
                  lambda ia, ib, pid: _centre_chunk(p, ia, ib, cpid[pid], best),
                  params.chunk_jobs, np.full(cjobs.n_pairs, params.horizon_s))
    return best.table(p)


@dataclass
class _Jobs:
    """(vehicle pair, grid cell) jobs: the pieces of both vehicles in a shared cell.

    ``gap`` is the lower bound of the pair's PET from that cell's occupancy intervals. A piece
    pair is evaluated only in its *owner* cell (the cell of the lower-left corner of the two
    pieces' overlapping bounds), so pieces spanning several cells are not evaluated twice.
    """

    p: Pieces
    cell_m: float
    occ: dict
    occ_piece: np.ndarray
    e: np.ndarray
    f: np.ndarray
    gap: np.ndarray
    pair_id: np.ndarray
    pair_a: np.ndarray  # per pair id: smaller track id
    pair_b: np.ndarray

    @classmethod
    def of(cls, p: Pieces, cell_m: float, horizon: float) -> _Jobs | None:
        occ, occ_piece = _cell_occupancy(p, cell_m)
        e, f, gap = _cell_pairs(occ, horizon)
        other = ~same_vehicle(occ["track"][e], occ["track"][f])  # never a vehicle's own pieces
        e, f, gap = e[other], f[other], gap[other]
        if len(e) == 0:
            return None
        ta, tb = occ["track"][e], occ["track"][f]
        swap = ta > tb
        e, f = np.where(swap, f, e), np.where(swap, e, f)
        ta, tb = np.minimum(ta, tb), np.maximum(ta, tb)
        order = np.lexsort((gap, tb, ta))
        e, f, gap, ta, tb = e[order], f[order], gap[order], ta[order], tb[order]
        new_pair = np.r_[True, (ta[1:] != ta[:-1]) | (tb[1:] != tb[:-1])]
        return cls(p, cell_m, occ, occ_piece, e, f, gap, np.cumsum(new_pair) - 1,
                   ta[new_pair], tb[new_pair])

    @property
    def n_pairs(self) -> int:
        return len(self.pair_a)

    def rank_in_pair(self) -> np.ndarray:
        starts = np.flatnonzero(np.r_[True, self.pair_id[1:] != self.pair_id[:-1]])
        return np.arange(len(self.e)) - starts[self.pair_id]

    def pair_min_gap(self) -> np.ndarray:
        starts = np.flatnonzero(np.r_[True, self.pair_id[1:] != self.pair_id[:-1]])
        return self.gap[starts][self.pair_id]

    def pair_index(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Pair ids of (a, b) track pairs in this job set (−1 when absent)."""
        stride = int(max(self.pair_b.max(), b.max())) + 1
        key = self.pair_a * stride + self.pair_b
        want = a * stride + b
        pos = np.clip(np.searchsorted(key, want), 0, len(key) - 1)
        return np.where(key[pos] == want, pos, -1)

    def run(self, mask: np.ndarray, work, chunk: int, bound: np.ndarray | None = None) -> None:
        """Call ``work(ia, ib, pair_id)`` on the owned piece pairs of the selected jobs.

        Only piece pairs whose time gap can be ≤ ``bound[pair_id]`` [s] are formed: the pieces
        of one vehicle in one cell are time-ordered, so for each piece of A the candidate
        pieces of B are one contiguous range, found by binary search.
        """
        sel_all = np.flatnonzero(mask)
        if len(sel_all) == 0:
            return
        occ, p = self.occ, self.p
        if bound is None:
            bound = np.full(self.n_pairs, np.inf)
        # time keys of the occupancy-ordered pieces, sortable across occupancies
        pos_occ = np.repeat(np.arange(len(occ["first"])), occ["count"])
        span = float(p.t1.max() - p.t0.min()) + 4.0 * float(np.nanmax(
            np.where(np.isfinite(bound), bound, 0.0), initial=0.0)) + 10.0
        t0 = p.t0[self.occ_piece] - p.t0.min()
        t1 = p.t1[self.occ_piece] - p.t0.min()
        k0, k1 = pos_occ * span + t0, pos_occ * span + t1
        sizes = occ["count"][self.e[sel_all]] * occ["count"][self.f[sel_all]]
        chunk_of = np.cumsum(sizes) // chunk
        bounds = p.bounds()
        for c in np.unique(chunk_of):
            sel = sel_all[chunk_of == c]
            ce, cf = self.e[sel], self.f[sel]
            # every piece of A in the cell ...
            job, qa = expand_ranges(occ["first"][ce], occ["count"][ce])
            fe = cf[job]
            lim = np.minimum(bound[self.pair_id[sel][job]], 1e9)
            # ... with the pieces of B whose times come within the bound
            lo = np.searchsorted(k1, fe * span + (t0[qa] - lim), "left")
            hi = np.searchsorted(k0, fe * span + (t1[qa] + lim), "right")
            lo = np.maximum(lo, occ["first"][fe])
            hi = np.minimum(hi, occ["first"][fe] + occ["count"][fe])
            owner, qb = expand_ranges(lo, np.maximum(hi - lo, 0))
            ia, ib = self.occ_piece[qa[owner]], self.occ_piece[qb]
            j = job[owner]
            ox = np.floor(np.maximum(bounds[0][ia], bounds[0][ib]) / self.cell_m)
            oy = np.floor(np.maximum(bounds[2][ia], bounds[2][ib]) / self.cell_m)
            own = (ox == occ["cx"][ce][j]) & (oy == occ["cy"][ce][j])
            work(ia[own], ib[own], self.pair_id[sel][j][own])


def _centre_chunk(p: Pieces, ia, ib, pid, best: _Best) -> None:
    keep = pid >= 0
    ia, ib, pid = ia[keep], ib[keep], pid[keep]
    found, cta, ctb, _, _ = centre_crossings(p, ia, ib)
    rows = _keep_min(best.cpet, pid, np.where(found, np.abs(ctb - cta), np.inf))
    best.cia[pid[rows]], best.cib[pid[rows]] = ia[rows], ib[rows]


class _Best:
    """Running per-pair minima over chunks: box PET (+ its piece pair and offset), centre PET
    (+ its piece pair), and the upper bound from overlapping sampled footprints."""

    def __init__(self, n_pairs: int, horizon: float):
        self.horizon = horizon
        self.pet = np.full(n_pairs, np.inf)
        self.tau = np.full(n_pairs, np.nan)
        self.ia = np.full(n_pairs, -1, np.int64)
        self.ib = np.full(n_pairs, -1, np.int64)
        self.cpet = np.full(n_pairs, np.inf)
        self.cia = np.full(n_pairs, -1, np.int64)
        self.cib = np.full(n_pairs, -1, np.int64)
        self.ub = np.full(n_pairs, horizon)

    def table(self, p: Pieces) -> pd.DataFrame:
        has = np.isfinite(self.pet) & (self.pet <= self.horizon)
        ra, rb, best_tau = self.ia[has], self.ib[has], self.tau[has]
        _, _, coef = _sigma_bounds(p, ra, rb)
        alpha = _alpha_at(coef, np.arange(len(ra)), best_tau - (p.t0[rb] - p.t0[ra]))
        alpha = np.clip(np.nan_to_num(alpha, nan=0.0), 0.0, p.duration[ra])
        t_a = p.t0[ra] + alpha
        t_b = t_a + best_tau
        xa, ya = p.position(ra, t_a)
        xb, yb = p.position(rb, t_b)
        out = pd.DataFrame({
            "track_a": p.track[ra], "track_b": p.track[rb], "pet_box": self.pet[has],
            "pet_overlap": self.pet[has] == 0.0, "t_pet_a": t_a, "t_pet_b": t_b,
            "x_pet": 0.5 * (xa + xb), "y_pet": 0.5 * (ya + yb),
            "heading_pet_a": p.heading[ra], "heading_pet_b": p.heading[rb],
        })
        # centre-point crossing of the same pair (NaN when the centre paths never cross)
        cok = (self.cia[has] >= 0) & (self.cpet[has] <= self.horizon)
        found, cta, ctb, cx, cy = centre_crossings(p, self.cia[has][cok], self.cib[has][cok])
        for name, values in (("pet_centre", np.abs(ctb - cta)), ("t_pet_centre_a", cta),
                             ("t_pet_centre_b", ctb), ("x_pet_centre", cx),
                             ("y_pet_centre", cy)):
            col = np.full(len(out), np.nan)
            col[cok] = values
            out[name] = col
        return out[list(PET_COLUMNS)].sort_values(["track_a", "track_b"]).reset_index(drop=True)


def _refine_chunk(p: Pieces, bounds, ia, ib, pid, best: _Best, params: PetParams) -> None:
    horizon = params.horizon_s
    # cheap filters: swept bounds overlap, and the time offsets can be within the horizon
    xmin, xmax, ymin, ymax = bounds
    ok = ((xmin[ia] <= xmax[ib]) & (xmin[ib] <= xmax[ia])
          & (ymin[ia] <= ymax[ib]) & (ymin[ib] <= ymax[ia]))
    ok &= (p.t0[ib] - p.t1[ia] <= horizon) & (p.t0[ia] - p.t1[ib] <= horizon)
    ia, ib, pid = ia[ok], ib[ok], pid[ok]
    # an upper bound per pair: sampled footprints (piece starts) that overlap; piece pairs that
    # are further apart in time than any such bound cannot hold the minimum
    static = boxes_overlap(_start_boxes(p, ia), _start_boxes(p, ib))
    np.minimum.at(best.ub, pid[static], np.abs(p.t0[ib] - p.t0[ia])[static])
    time_gap = np.maximum(np.maximum(p.t0[ib] - p.t1[ia], p.t0[ia] - p.t1[ib]), 0.0)
    ok = time_gap <= np.minimum(best.ub[pid], best.pet[pid]) + 1e-9
    ia, ib, pid = ia[ok], ib[ok], pid[ok]
    for s in range(0, len(ia), params.chunk_pairs):
        sl = slice(s, s + params.chunk_pairs)
        lo, hi = offset_interval(p, ia[sl], ib[sl])
        tau = np.where(lo > 0, lo, np.where(hi < 0, hi, 0.0))
        rows = _keep_min(best.pet, pid[sl], np.where(lo <= hi, np.abs(tau), np.inf))
        g = pid[sl][rows]
        best.ia[g], best.ib[g], best.tau[g] = ia[sl][rows], ib[sl][rows], tau[rows]


def _start_boxes(p: Pieces, idx: np.ndarray) -> Boxes:
    zero = np.zeros(len(idx))
    return Boxes.from_pose(p.x0[idx], p.y0[idx], p.heading[idx], zero,
                           2.0 * p.half_length[idx], 2.0 * p.half_width[idx])


def _keep_min(best: np.ndarray, pid: np.ndarray, val: np.ndarray) -> np.ndarray:
    """Per group ``pid``: lower ``best`` to the smallest ``val`` (ties: first row); returns the
    rows that improved a group's best."""
    if len(val) == 0:
        return np.zeros(0, np.int64)
    order = np.lexsort((np.arange(len(val)), val, pid))
    first = np.r_[True, pid[order][1:] != pid[order][:-1]]
    rows = order[first]
    better = val[rows] < best[pid[rows]]
    rows = rows[better]
    best[pid[rows]] = val[rows]
    return rows
