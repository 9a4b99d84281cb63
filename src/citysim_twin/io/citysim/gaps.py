"""Gaps in a vehicle's frames: bridged when a straight line is faithful, else the track is cut.

Every later step connects consecutive samples of a track by a straight line at constant speed
(the replay's resampling, :func:`citysim_twin.replay.plan.resample_tracks`; the conflicts'
motion pieces, :func:`citysim_twin.safety.pet.build_pieces`). Across a gap that line is only as
good as the guess that the vehicle drove straight and steadily while unseen; through a junction
a turning vehicle's 2 s gap would become a chord cutting the corner. So, for each gap (frames
missing between two rows of one vehicle, e.g. a NaN row dropped or a detector miss), with the
ends' site centres at distance ``c`` [m], headings h₁, h₂, speeds v₁, v₂ [m/s] and the gap's
duration Δt [s]:

* the chord's worst distance from the vehicle's path is estimated as that of the circular arc
  leaving and reaching the chord at the ends' headings, ``c/2 · tan(α/2)`` with
  α = max(|h₁ − φ|, |h₂ − φ|) − 2√2·σ/c, φ the chord's direction and σ =
  :data:`POSITION_NOISE_M` (the part of α the positions' noise explains is not counted: over a
  one-frame gap of a slow car the chord's direction is noise); a straight drive gives 0, a 90°
  turn of radius R ≈ 0.41 R. It is capped at ``a·Δt²/8``, the sagitta of a turn at the lateral
  acceleration a = :data:`MAX_LATERAL_ACCEL` no vehicle exceeds (so a gap shorter than ≈ 0.8 s
  is always bridged unless its length is off, below);
* the chord ``c`` is compared with the distance the ends' mean speed covers in the gap,
  ``d = (|v₁| + |v₂|)/2 · Δt`` (a distance, not a speed: over a one-frame gap the positions'
  10–20 cm noise alone would make ``c/Δt`` miss the speed by metres per second).

The gap is **bridged** (one track; the later steps interpolate across it) when the first is at
most :data:`BRIDGE_TOLERANCE_M` and |c − d| at most :data:`GAP_ALONG_TOLERANCE_M` +
:data:`GAP_ALONG_TOLERANCE_REL` × d. Otherwise the track is **cut**: the rows after the gap
become a new track of the same ``car_id`` with ``track_id = car_id + k·``:data:`PIECE_STRIDE`
(k = 1, 2, … pieces of the vehicle; the segment's ``segment·10⁷`` is added as for every track;
the table is then sorted by ``track_id`` as every canonical table is), so nothing is drawn where
the vehicle was not seen. A standing vehicle's gap is always bridged (c ≈ 0). Every gap is a
warning (:func:`~.validate.check_order`); the cuts get one more summary and examples, and are
counted in ``FileReport.gaps_split``.
"""

from __future__ import annotations

import numpy as np

from citysim_twin.errors import Problem
from citysim_twin.geo import wrap_angle
from citysim_twin.io.citysim.report import FileReport
from citysim_twin.tracks import PIECE_STRIDE as PIECE_STRIDE  # defined with the table

BRIDGE_TOLERANCE_M = 0.5
"""Largest estimated distance [m] of a straight bridge from the path for the gap to be bridged."""
GAP_ALONG_TOLERANCE_M = 2.0
GAP_ALONG_TOLERANCE_REL = 0.2
"""Largest |chord − distance the ends' speeds cover| for a bridge: absolute [m] + relative part."""
POSITION_NOISE_M = 0.2
"""Position noise σ [m] of the centres (the maintainers state 10–20 cm)."""
MAX_LATERAL_ACCEL = 6.0
"""Lateral acceleration [m/s²] above every turn in traffic: caps a gap's estimated bridge error."""
CUT_EXAMPLES = 5
"""Cut gaps listed with their row after the summary line."""
_MAX_HALF_ANGLE = 1.5  # rad: tan(α/2) is capped below its pole at α = π


def cut_at_gaps(frame: np.ndarray, same: np.ndarray, x: np.ndarray, y: np.ndarray,
                heading: np.ndarray, speed: np.ndarray, fps: float, rows: np.ndarray,
                source: str, warnings: list[Problem], report: FileReport) -> np.ndarray:
    """Piece number (0, 1, …) of every row of a table sorted by vehicle and frame, by the rule
    of the module docstring; the cuts are warned about and counted in ``report.gaps_split``.

    ``same[i]``: row i + 1 belongs to the vehicle of row i; ``x, y`` [m], ``heading`` [rad],
    ``speed`` [m/s]; ``rows``: 0-based file rows.
    """
    after = np.flatnonzero(same & (np.diff(frame) > 1)) + 1
    if len(after) == 0:
        return np.zeros(len(frame), np.int64)
    before = after - 1
    dx, dy = x[after] - x[before], y[after] - y[before]
    chord = np.hypot(dx, dy)
    phi = np.arctan2(dy, dx)
    alpha = np.maximum(np.abs(wrap_angle(heading[before] - phi)),
                       np.abs(wrap_angle(heading[after] - phi)))
    alpha -= 2 * np.sqrt(2) * POSITION_NOISE_M / np.maximum(chord, 1e-9)
    dt = (frame[after] - frame[before]) / fps
    off = np.minimum(chord / 2 * np.tan(np.clip(alpha / 2, 0.0, _MAX_HALF_ANGLE)),
                     MAX_LATERAL_ACCEL * dt**2 / 8)
    covered = (np.abs(speed[before]) + np.abs(speed[after])) / 2 * dt
    along = np.abs(chord - covered)
    cut = (off > BRIDGE_TOLERANCE_M) | (along > GAP_ALONG_TOLERANCE_M + GAP_ALONG_TOLERANCE_REL * covered)
    report.gaps_split = int(cut.sum())
    step = np.zeros(len(frame), np.int64)
    step[after[cut]] = 1
    piece = np.cumsum(step)
    starts = np.r_[0, np.flatnonzero(~same) + 1]
    piece -= np.repeat(piece[starts] - step[starts], np.diff(np.r_[starts, len(frame)]))
    if report.gaps_split:
        _warn(after[cut], off[cut], along[cut], frame, rows, source, warnings)
    return piece


def _warn(after: np.ndarray, off: np.ndarray, along: np.ndarray, frame: np.ndarray,
          rows: np.ndarray, source: str, warnings: list[Problem]) -> None:
    """The summary of the cut gaps (row after each gap in ``after``) and the first in file order."""
    warnings.append(Problem(
        source, f"{len(after)} gap(s) not bridged (a straight line would leave the path by more "
        f"than {BRIDGE_TOLERANCE_M:g} m or its length disagrees with the speeds): the track is cut "
        f"there, the rows after it are a new track (track_id + k·{PIECE_STRIDE:.0e})", None,
        "frameNum"))
    for i in np.argsort(rows[after], kind="stable")[:CUT_EXAMPLES]:
        a = after[i]
        warnings.append(Problem(
            source, f"track cut between frames {int(frame[a - 1])} and {int(frame[a])}: a straight "
            f"bridge would be {off[i]:.2f} m off the path, {along[i]:.2f} m longer or shorter than "
            "the speeds say",
            int(rows[a]) + 1, "frameNum"))
