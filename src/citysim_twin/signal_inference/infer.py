"""One segment's signal states inferred from its trajectories: evidence → greens → log.

:func:`infer_segment` takes the canonical tracks of one segment (site metres), the incoming
lanes' stop lines and the movement columns of the site's signal log, and returns the inferred
:class:`~citysim_twin.io.signals.SignalLog` with its confidence table and the greens behind it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pandas as pd

from citysim_twin.geo import Georeference
from citysim_twin.io.signals import SignalLog
from citysim_twin.signal_inference.cycles import fill_cycles
from citysim_twin.signal_inference.evidence import VehicleEvidence, segment_evidence
from citysim_twin.signal_inference.geometry import StopLine
from citysim_twin.signal_inference.intervals import (
    Green,
    InferenceSettings,
    gather,
    greens_of,
    movement_timeline,
)
from citysim_twin.signal_inference.movements import conflicting, is_permissive
from citysim_twin.signal_inference.timeline import assemble

log = logging.getLogger(__name__)


@dataclass
class SegmentInference:
    """The inferred log of one segment, its confidence (n, movements) in [0, 1], the greens per
    movement, the vehicles' evidence, the frame span [first, end) inferred over and the dominant
    cycle length [s] (None: no fixed cycle found, no green filled)."""

    log: SignalLog
    confidence: np.ndarray
    greens: dict[str, list[Green]]
    evidence: list[VehicleEvidence]
    frame_span: tuple[int, int]
    cycle_s: float | None = None

    def movements_with_traffic(self) -> tuple[str, ...]:
        """Protected movements with at least one observed stop-line crossing."""
        return tuple(m for m in self.log.movements if self.greens.get(m))

    def describe(self) -> dict:
        counts: dict[str, int] = {}
        for ev in self.evidence:
            if ev.crossing_t is not None:
                counts[ev.movement] = counts.get(ev.movement, 0) + 1
        states = {}
        for m in self.log.movements:
            if is_permissive(m):
                states[m] = "permissive: not inferred (crossings on red are legal)"
            elif not self.greens.get(m):
                states[m] = "unknown: no vehicle crossed its stop line (confidence 0)"
            else:
                states[m] = f"{len(self.greens[m])} green interval(s)"
        return {
            "frames": list(self.frame_span),
            "events": len(self.log),
            "vehicles_with_evidence": len(self.evidence),
            "cycle_s": self.cycle_s,
            "greens_filled_from_cycle": sum(g.onset_how == "cycle" for gs in self.greens.values()
                                            for g in gs),
            "crossings_per_movement": dict(sorted(counts.items())),
            "movement_states": states,
            "greens": [g.describe() for m in self.log.movements for g in self.greens.get(m, [])],
        }


def infer_segment(tracks: pd.DataFrame, stop_lines: dict[int, StopLine], georef: Georeference,
                  movements: tuple[str, ...], fps: float,
                  settings: InferenceSettings | None = None,
                  source: str = "inferred from trajectories") -> SegmentInference:
    """Infer the signal states of one segment's tracks (see :mod:`citysim_twin.signal_inference`)."""
    settings = settings or InferenceSettings()
    frames = tracks["frame"].to_numpy()
    frame_span = (int(frames.min()), int(frames.max()) + 1)
    span = (frame_span[0] / fps, frame_span[1] / fps)
    evidence = segment_evidence(tracks, stop_lines, georef)
    gathered = gather(evidence, movements)
    greens = greens_of(gathered, span, settings)
    period = (fill_cycles(greens, gathered, span, settings.clearance_s, settings.yellow_s)
              if settings.fill_cycles else None)
    timelines = {}
    for m in movements:
        if is_permissive(m):
            continue
        others = [g for o, gs in greens.items() if conflicting(m, o) for g in gs]
        timelines[m] = movement_timeline(greens.get(m, []), others, span, settings)
    signal_log, confidence = assemble(timelines, movements, frame_span, fps, source)
    log.debug("%s: %d vehicles with evidence, %d inferred events", source, len(evidence),
              len(signal_log))
    return SegmentInference(signal_log, confidence, greens, evidence, frame_span, period)
