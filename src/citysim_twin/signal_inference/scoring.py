"""How close an inferred log is to a known one (the synthetic samples' true program).

* **onset error** of every true green interval (a run of ``g``) of a movement with traffic
  whose onset lies inside the recording (not at its first frame): the distance [s] to the
  nearest inferred green onset of the same movement (∞ when none);
* **state agreement**: the share of (frame, movement) cells, over the recording's frames and
  the movements with traffic, where the written log's state equals the true one (unknown
  stretches are written as ``r``, so they count as red).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from citysim_twin.io.signals import SignalLog

ONSET_TOLERANCE_S = 2.0


def green_onsets(log: SignalLog, movement: str) -> np.ndarray:
    """Start frames of the runs of ``g`` of one movement [frames]."""
    col = log.states[:, log.movements.index(movement)]
    is_g = col == "g"
    begins = is_g & ~np.r_[False, is_g[:-1]]
    return log.start_frame[begins].astype(float)


@dataclass(frozen=True)
class Score:
    """``onset_errors_s`` per scored true green (movement, true onset [s], error [s]);
    ``state_agreement`` in [0, 1]; the movements scored."""

    onset_errors_s: list[tuple[str, float, float]]
    state_agreement: float
    movements: tuple[str, ...]

    @property
    def onset_within_2s_fraction(self) -> float | None:
        if not self.onset_errors_s:
            return None
        return float(np.mean([e <= ONSET_TOLERANCE_S for _, _, e in self.onset_errors_s]))

    def describe(self) -> dict:
        errors = [e for _, _, e in self.onset_errors_s]
        finite = [e for e in errors if np.isfinite(e)]
        return {
            "onset_within_2s_fraction": self.onset_within_2s_fraction,
            "state_agreement": self.state_agreement,
            "scored_movements": list(self.movements),
            "true_green_onsets": len(errors),
            "onset_error_median_s": float(np.median(finite)) if finite else None,
            "onset_error_max_s": (max(errors) if errors and all(np.isfinite(errors))
                                  else None if not errors else "missed"),
            "onsets": [{"movement": m, "true_onset_s": round(t, 3),
                        "error_s": round(e, 3) if np.isfinite(e) else None}
                       for m, t, e in self.onset_errors_s],
        }


def score(inferred: SignalLog, truth: SignalLog, movements: tuple[str, ...],
          frame_span: tuple[int, int]) -> Score:
    """Compare ``inferred`` with ``truth`` over ``frame_span`` [first, end) for ``movements``
    (those with traffic)."""
    first, end = frame_span
    fps = inferred.fps
    t_first, t_last = truth.span_frames
    frames = np.arange(max(first, int(np.ceil(t_first))), min(end, int(t_last)))
    errors: list[tuple[str, float, float]] = []
    agree = 0
    cells = 0
    for m in movements:
        if m not in truth.movements or m not in inferred.movements:
            continue
        guessed = green_onsets(inferred, m)
        for onset in green_onsets(truth, m):
            if not first < onset < end:
                continue
            err = float(np.min(np.abs(guessed - onset)) / fps) if len(guessed) else float("inf")
            errors.append((m, float(onset / fps), err))
        if len(frames):
            true_states = truth.states[truth.event_index(frames), truth.movements.index(m)]
            idx = inferred.event_index(frames)
            got = np.where(idx >= 0, inferred.states[np.clip(idx, 0, None),
                                                     inferred.movements.index(m)], "?")
            agree += int(np.sum(got == true_states))
            cells += len(frames)
    agreement = agree / cells if cells else float("nan")
    return Score(errors, float(agreement), tuple(movements))
