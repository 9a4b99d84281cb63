"""Green intervals per movement from vehicle evidence, and the state timeline they make.

Per protected movement (permissive right turns are never inferred):

1. **clusters**: its stop-line crossings, split wherever the movement must have been red in
   between — one of its vehicles stood at the head of the queue (≥ :data:`RED_STOP_S`, while
   none of its vehicles crossed: a head standing through crossings is blocked or misread, no
   red), two or more crossings of conflicting movements, or a gap longer than ``max_gap_s``;
2. **onset** of each cluster: the first drive-off of a queue head among its vehicles minus
   ``drive_off_lag_s`` (confident); without a queue, the end of the conflicting greens before it
   plus the clearance (yellow + all-red), else ``approach_lead_s`` before its first crossing; a
   cluster at the start of the recording with no earlier evidence is *censored* (green from the
   start, onset unseen);
3. **end**: the earliest of the next conflicting onset minus the clearance and the next head stop
   of its own vehicles, but not before the last crossing minus a yellow (vehicles cross in the
   yellow); with neither, the last crossing (or the end of the recording when that is near);
4. ends, onsets and ends again (the second pass uses the onsets found from the ends).

Each interval carries its evidence and a heuristic confidence in [0, 1] (a score of the evidence
behind it, not a probability). Outside the greens a movement is yellow for ``yellow_s`` after
each green, red between greens and wherever conflicting movements show it must be, and
*unknown* (confidence 0, written as red) where nothing was seen.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from citysim_twin.signal_inference.evidence import VehicleEvidence
from citysim_twin.signal_inference.movements import conflicting, is_permissive

RED_STOP_S = 1.0
"""A queue head standing this long [s] shows a red."""
CONFLICT_BOUND_S = 30.0
"""A green without a queue starts at most this long [s] before its first crossing, however early
the conflicting greens ended (nobody may have arrived at its start)."""
CENSOR_WINDOW_S = 12.0
"""A first green whose first crossing comes within this long [s] of the recording's start, with
nothing seen before it, is taken as green from the start (its onset unseen)."""
CONFIDENCE = {
    "discharge": 0.9, "conflict": 0.7, "stop": 0.6, "censored": 0.5, "first_crossing": 0.3,
    "last_crossing": 0.3, "recording_end": 0.4, "cycle": 0.4,
}
"""Heuristic confidence of an onset / end by how it was found."""
RED_BETWEEN = 0.7
RED_OUTSIDE = 0.5


@dataclass(frozen=True)
class InferenceSettings:
    """Timing assumptions [s]: ``yellow_s`` and ``all_red_s`` (typical US arterial values; they
    are not observable from trajectories), ``drive_off_lag_s`` (green onset → the queue head
    exceeds 1 m/s: reaction plus the first metres), ``approach_lead_s`` (green onset → the
    first crossing of a vehicle arriving at speed when nothing bounds it), ``max_gap_s`` (a
    longer gap between crossings ends a green); ``fill_cycles``: add the greens of cycles
    without traffic when a fixed cycle is found (:mod:`citysim_twin.signal_inference.cycles`)."""

    yellow_s: float = 4.0
    all_red_s: float = 2.0
    drive_off_lag_s: float = 1.0
    approach_lead_s: float = 2.0
    max_gap_s: float = 90.0
    fill_cycles: bool = True

    @property
    def clearance_s(self) -> float:
        return self.yellow_s + self.all_red_s

    def describe(self) -> dict:
        return {"yellow_s": self.yellow_s, "all_red_s": self.all_red_s,
                "drive_off_lag_s": self.drive_off_lag_s,
                "approach_lead_s": self.approach_lead_s, "max_gap_s": self.max_gap_s,
                "fill_cycles": self.fill_cycles}


@dataclass
class Green:
    """One inferred green of ``movement``: [start, end) [s], how each end was found and its
    confidence, the crossings [s] it holds."""

    movement: str
    crossings: list[float]
    discharges: list[float] = field(default_factory=list)
    start: float = 0.0
    end: float = 0.0
    onset_how: str = "first_crossing"
    end_how: str = "last_crossing"

    @property
    def first(self) -> float:
        return self.crossings[0]

    @property
    def last(self) -> float:
        return self.crossings[-1]

    @property
    def confidence(self) -> float:
        return min(CONFIDENCE[self.onset_how], CONFIDENCE[self.end_how])

    def describe(self) -> dict:
        return {"movement": self.movement, "start_s": round(self.start, 3),
                "end_s": round(self.end, 3), "onset": self.onset_how, "end": self.end_how,
                "onset_confidence": CONFIDENCE[self.onset_how],
                "end_confidence": CONFIDENCE[self.end_how],
                "confidence": self.confidence, "vehicles": len(self.crossings)}


@dataclass
class MovementEvidence:
    """Evidence of one movement: crossing times, (crossing, drive-off) of queue heads, and head
    stops (start, end) [s]."""

    crossings: list[float] = field(default_factory=list)
    discharges: list[tuple[float, float]] = field(default_factory=list)
    stops: list[tuple[float, float]] = field(default_factory=list)


def gather(evidence: list[VehicleEvidence], movements: tuple[str, ...]) -> dict[str, MovementEvidence]:
    """Evidence per protected movement among ``movements``."""
    out = {m: MovementEvidence() for m in movements if not is_permissive(m)}
    for ev in evidence:
        me = out.get(ev.movement)
        if me is None:
            continue
        if ev.crossing_t is not None:
            me.crossings.append(ev.crossing_t)
            if ev.discharge_t is not None:
                me.discharges.append((ev.crossing_t, ev.discharge_t))
        me.stops += [(a, b) for a, b in ev.head_stops if b - a >= RED_STOP_S]
    for me in out.values():
        me.crossings.sort()
        times = np.array(me.crossings, float)
        # a head standing while its movement's vehicles cross is no red (blocked, misread)
        me.stops = sorted((a, b) for a, b in me.stops if _count_between(times, a, b) == 0)
    return out


def _count_between(times: np.ndarray, a: float, b: float) -> int:
    return int(np.searchsorted(times, b, "left") - np.searchsorted(times, a, "right"))


def clusters(movement: str, ev: dict[str, MovementEvidence],
             settings: InferenceSettings) -> list[Green]:
    """Step 1: the movement's crossings grouped into greens."""
    me = ev[movement]
    if not me.crossings:
        return []
    others = np.sort(np.array([t for m, e in ev.items() if conflicting(movement, m)
                               for t in e.crossings], float))
    groups: list[list[float]] = [[me.crossings[0]]]
    for a, b in zip(me.crossings[:-1], me.crossings[1:], strict=True):
        red = any(s < b and e > a for s, e in me.stops)
        if red or _count_between(others, a, b) >= 2 or b - a > settings.max_gap_s:
            groups.append([b])
        else:
            groups[-1].append(b)
    greens = [Green(movement, g) for g in groups]
    for green in greens:
        green.discharges = sorted(d for c, d in me.discharges if green.first <= c <= green.last)
    return greens


def _known_onsets(greens: dict[str, list[Green]], movement: str, after: float,
                  hows: tuple[str, ...]) -> list[float]:
    return [g.start for m, gs in greens.items() if conflicting(movement, m) for g in gs
            if g.start > after and g.onset_how in hows]


def _set_ends(greens: dict[str, list[Green]], ev: dict[str, MovementEvidence],
              settings: InferenceSettings, span: tuple[float, float], hows: tuple[str, ...]) -> None:
    for movement, gs in greens.items():
        for g in gs:
            candidates = [(o - settings.clearance_s, "conflict")
                          for o in _known_onsets(greens, movement, g.first, hows)]
            candidates += [(s, "stop") for s, _ in ev[movement].stops if s > g.last]
            floor = max(g.last - settings.yellow_s, g.start)
            if candidates:
                end, how = min(candidates)
                g.end, g.end_how = max(end, floor), how
            elif span[1] - g.last <= settings.clearance_s + settings.approach_lead_s:
                g.end, g.end_how = span[1], "recording_end"
            else:
                g.end, g.end_how = g.last, "last_crossing"


def _set_onsets(greens: dict[str, list[Green]], ev: dict[str, MovementEvidence],
                settings: InferenceSettings, span: tuple[float, float]) -> None:
    for movement, gs in greens.items():
        previous_end = span[0]
        for g in gs:
            if g.discharges:
                g.start = max(min(g.discharges) - settings.drive_off_lag_s, previous_end)
                g.onset_how = "discharge"
            else:
                bounds = [e + settings.clearance_s for m, other in greens.items()
                          if conflicting(movement, m) for e in (o.end for o in other)
                          if e + settings.clearance_s <= g.first and e > previous_end]
                stops = [b for _, b in ev[movement].stops if previous_end < b <= g.first]
                seen_before = bounds or stops or previous_end > span[0]
                if bounds:
                    g.start, g.onset_how = max(max(bounds), g.first - CONFLICT_BOUND_S), "conflict"
                elif not seen_before and g.first - span[0] <= CENSOR_WINDOW_S:
                    g.start, g.onset_how = span[0], "censored"
                else:
                    lower = max([previous_end, *stops])
                    g.start = max(lower, g.first - settings.approach_lead_s)
                    g.onset_how = "first_crossing"
            previous_end = max(g.last, g.start)


def infer_greens(evidence: list[VehicleEvidence], movements: tuple[str, ...],
                 span: tuple[float, float], settings: InferenceSettings) -> dict[str, list[Green]]:
    """Green intervals per protected movement (steps 1–4 of the module docstring); ``span`` the
    recording's (first, end) time [s]."""
    return greens_of(gather(evidence, movements), span, settings)


def greens_of(ev: dict[str, MovementEvidence], span: tuple[float, float],
              settings: InferenceSettings) -> dict[str, list[Green]]:
    """:func:`infer_greens` on evidence already gathered per movement."""
    greens = {m: clusters(m, ev, settings) for m in ev}
    for gs in greens.values():  # provisional: onsets from discharges only
        for g in gs:
            g.start = (min(g.discharges) - settings.drive_off_lag_s) if g.discharges else g.first
            g.onset_how = "discharge" if g.discharges else "first_crossing"
    _set_ends(greens, ev, settings, span, ("discharge",))
    _set_onsets(greens, ev, settings, span)
    _set_ends(greens, ev, settings, span, ("discharge", "conflict"))
    for gs in greens.values():
        for g in gs:
            g.start = max(g.start, span[0])
            g.end = min(max(g.end, g.start), span[1])
    return greens


@dataclass(frozen=True)
class Piece:
    """A stretch of one movement's state: [start, end) [s], ``state`` r/y/g or ``unknown``."""

    start: float
    end: float
    state: str
    confidence: float


def movement_timeline(greens: list[Green], conflict_greens: list[Green],
                      span: tuple[float, float], settings: InferenceSettings) -> list[Piece]:
    """The movement's states over ``span``: its greens, a yellow after each, red between and
    where a conflicting green shows it; unknown where nothing was seen."""
    t0, t1 = span
    if not greens:
        return [Piece(t0, t1, "unknown", 0.0)]
    pieces: list[Piece] = []
    conflict_times = [(c.start, c.end) for c in conflict_greens]

    def outside(a: float, b: float) -> None:
        if b <= a:
            return
        seen = any(s < b and e > a for s, e in conflict_times)
        pieces.append(Piece(a, b, "r", RED_OUTSIDE) if seen else Piece(a, b, "unknown", 0.0))

    cursor = t0
    for i, g in enumerate(greens):
        start = max(g.start, cursor)
        if i == 0:
            outside(cursor, start)
        elif start > cursor:
            pieces.append(Piece(cursor, start, "r", RED_BETWEEN))
        end = max(g.end, start)
        if end > start:
            pieces.append(Piece(start, end, "g", g.confidence))
        nxt = greens[i + 1].start if i + 1 < len(greens) else t1
        y_end = min(end + settings.yellow_s, max(nxt, end), t1)
        if y_end > end:
            pieces.append(Piece(end, y_end, "y", CONFIDENCE[g.end_how]))
        cursor = max(y_end, end)
    outside(cursor, t1)
    return [p for p in pieces if p.end > p.start]
