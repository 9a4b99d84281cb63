"""The one timeline type every signal reader builds: movement → list of intervals.

A :class:`Timeline` holds, for each movement (``SBL`` … ``EBT``), its states as
``(start_s, end_s, state)`` intervals [s, on the trajectories' clock] plus, per interval, the
input row that started it (so that problems name the row of the file). Checks:

- **continuity**: a movement's intervals follow each other without gap or overlap, none
  longer than a day (:data:`~citysim_twin.io.signals.log.MAX_EVENT_S`);
- **conflicts**: two crossing movements (a north/south one against an east/west one, lefts and
  throughs) green at the same time. Opposing left/through pairs are not flagged (permissive
  lefts show green with the opposing through).

:meth:`Timeline.to_log` turns it into a :class:`~citysim_twin.io.signals.log.SignalLog` over the
span where every movement's state is known (a logged phase's state is unknown before its first
event), with boundaries on the frame clock.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from citysim_twin.errors import DataValidationError, Problem
from citysim_twin.io.signals.log import MAX_EVENT_S, SIGNAL_STATES, SignalLog

AXIS_OF_APPROACH = {"NB": "NS", "SB": "NS", "EB": "EW", "WB": "EW"}


@dataclass(frozen=True)
class Interval:
    """One state of one movement from ``start_s`` to ``end_s`` [s]; ``row`` the input row (1-based
    data row, 0 when not from a row) that began it."""

    start_s: float
    end_s: float
    state: str
    row: int = 0


@dataclass(frozen=True)
class Timeline:
    """Per-movement state intervals of one signal source (see the module docstring).

    ``columns`` names, per movement, where its states come from in the input (shown in problems).
    """

    movements: tuple[str, ...]
    intervals: dict[str, list[Interval]]
    source: str = ""
    columns: dict[str, str] = field(default_factory=dict)

    def column_of(self, movement: str) -> str:
        return self.columns.get(movement, movement)

    def known_span_s(self) -> tuple[float, float]:
        """(start, end) [s] of the time where every movement's state is known."""
        firsts = [iv[0].start_s for iv in self.intervals.values() if iv]
        lasts = [iv[-1].end_s for iv in self.intervals.values() if iv]
        if len(firsts) < len(self.movements):
            return (0.0, 0.0)
        return max(firsts), min(lasts)

    def problems(self) -> list[Problem]:
        """Continuity, unknown-state and conflict problems (empty when valid)."""
        out: list[Problem] = []
        for m in self.movements:
            ivs = self.intervals.get(m, [])
            if not ivs:
                out.append(Problem(self.source, f"movement {m} has no state in the file",
                                   column=self.column_of(m)))
                continue
            for prev, cur in zip(ivs, ivs[1:], strict=False):
                if abs(cur.start_s - prev.end_s) > 1e-6:
                    out.append(Problem(
                        self.source, f"movement {m}: state starts at {cur.start_s:.3f} s but the "
                        f"previous one ends at {prev.end_s:.3f} s", cur.row or None,
                        self.column_of(m)))
            out += [Problem(self.source, f"unknown signal state {iv.state!r}", iv.row or None,
                            self.column_of(m)) for iv in ivs if iv.state not in SIGNAL_STATES]
            out += [Problem(self.source, f"movement {m}: interval of non-positive length at "
                            f"{iv.start_s:.3f} s", iv.row or None, self.column_of(m))
                    for iv in ivs if not iv.end_s > iv.start_s]
            out += [Problem(self.source, f"movement {m}: state {iv.state!r} lasts "
                            f"{iv.end_s - iv.start_s:.0f} s from {iv.start_s:.3f} s, longer than "
                            f"the longest accepted signal event ({MAX_EVENT_S:g} s = one day)",
                            iv.row or None, self.column_of(m))
                    for iv in ivs if iv.end_s - iv.start_s > MAX_EVENT_S][:25]
        if not out:
            start, end = self.known_span_s()
            if not end > start:
                out.append(Problem(self.source, "no time at which every movement's state is "
                                   f"known ({', '.join(self.movements)})"))
        return out or self.conflict_problems()

    def conflict_problems(self, max_problems: int = 25) -> list[Problem]:
        """One problem per overlap of greens of two crossing movements."""
        out: list[Problem] = []
        for a, b in crossing_pairs(self.movements):
            greens_a = [iv for iv in self.intervals[a] if iv.state == "g"]
            greens_b = [iv for iv in self.intervals[b] if iv.state == "g"]
            i = j = 0
            while i < len(greens_a) and j < len(greens_b) and len(out) < max_problems:
                x, y = greens_a[i], greens_b[j]
                lo, hi = max(x.start_s, y.start_s), min(x.end_s, y.end_s)
                if hi - lo > 1e-6:
                    later, col = (x, a) if x.start_s >= y.start_s else (y, b)
                    out.append(Problem(self.source, f"conflicting greens: {a} and {b} both green "
                                       f"from {lo:.3f} s to {hi:.3f} s", later.row or None,
                                       self.column_of(col)))
                if x.end_s < y.end_s:
                    i += 1
                else:
                    j += 1
        return out

    def check(self) -> None:
        """Raise one :class:`~citysim_twin.errors.DataValidationError` with every problem."""
        problems = self.problems()
        if problems:
            raise DataValidationError(problems)

    def to_log(self, fps: float) -> SignalLog:
        """The checked timeline as a signal log (boundaries rounded to frames at ``fps``)."""
        self.check()
        start, end = self.known_span_s()
        edges = {start, end}
        for ivs in self.intervals.values():
            edges.update(t for iv in ivs for t in (iv.start_s, iv.end_s) if start < t < end)
        frames = np.unique(np.round(np.array(sorted(edges)) * fps).astype(np.int64))
        mids = (frames[:-1] + frames[1:]) / 2.0 / fps
        states = np.empty((len(mids), len(self.movements)), dtype="<U1")
        for j, m in enumerate(self.movements):
            ivs = self.intervals[m]
            starts = np.array([iv.start_s for iv in ivs])
            idx = np.clip(np.searchsorted(starts, mids, side="right") - 1, 0, len(ivs) - 1)
            states[:, j] = np.array([iv.state for iv in ivs])[idx]
        keep = np.r_[True, np.any(states[1:] != states[:-1], axis=1)]
        starts_f = frames[:-1][keep]
        ends_f = np.r_[starts_f[1:], frames[-1]]
        return SignalLog(starts_f, (ends_f - starts_f) / fps, self.movements, states[keep], fps,
                         self.source)

    @classmethod
    def from_log(cls, log: SignalLog) -> Timeline:
        """The timeline of a signal log (one interval per run of equal states; row = log row)."""
        t0 = log.start_frame / log.fps
        t1 = log.end_frame / log.fps
        intervals: dict[str, list[Interval]] = {}
        for j, m in enumerate(log.movements):
            col = log.states[:, j]
            change = np.flatnonzero(np.r_[True, col[1:] != col[:-1]])
            ends = np.r_[change[1:], len(col)] - 1
            intervals[m] = [Interval(float(t0[a]), float(t1[b]), str(col[a]), int(a) + 1)
                            for a, b in zip(change, ends, strict=True)]
        return cls(log.movements, intervals, log.source)


def crossing_pairs(movements: tuple[str, ...]) -> list[tuple[str, str]]:
    """Pairs of movements (``XXT``/``XXL`` names) whose approaches are perpendicular."""
    axis = {m: AXIS_OF_APPROACH.get(m[:2]) for m in movements
            if len(m) == 3 and m[2] in "TL"}
    named = [m for m in movements if axis.get(m)]
    return [(a, b) for i, a in enumerate(named) for b in named[i + 1:] if axis[a] != axis[b]]


def intervals_from_changes(times_s: np.ndarray, codes: list[str], rows: list[int],
                           end_s: float) -> list[Interval]:
    """Intervals of one movement from its state changes (``times_s`` sorted, ``codes`` mapped
    states, ``rows`` input rows); the last state lasts until ``end_s``; repeated states merge."""
    out: list[Interval] = []
    for k, (t, state, row) in enumerate(zip(times_s, codes, rows, strict=True)):
        t_next = float(times_s[k + 1]) if k + 1 < len(times_s) else end_s
        if out and out[-1].state == state:
            out[-1] = Interval(out[-1].start_s, t_next, state, out[-1].row)
        elif t_next > t:
            out.append(Interval(float(t), t_next, state, row))
    return out


PLAN_SPAN_S = 3600.0
"""A timing plan (SUMO tlLogic, UTDF) is expanded to a log of this length [s] (one hour, like
the bundled synthetic log); the replay program repeats it after that."""


def periodic_timeline(cycle: dict[str, list[Interval]], cycle_s: float, movements: tuple[str, ...],
                      source: str, *, offset_s: float = 0.0, span_s: float = PLAN_SPAN_S,
                      columns: dict[str, str] | None = None) -> Timeline:
    """The timeline of a plan that repeats ``cycle`` (intervals within [0, cycle_s) [s]) from
    time 0 to ``span_s``, the cycle starting at ``offset_s`` (mod the cycle)."""
    shift = offset_s % cycle_s
    first = -1 if shift > 0 else 0
    n = int(np.ceil((span_s - shift) / cycle_s))
    out: dict[str, list[Interval]] = {}
    for m in movements:
        ivs: list[Interval] = []
        for c in range(first, n):
            base = shift + c * cycle_s
            for iv in cycle.get(m, [Interval(0.0, cycle_s, "r")]):
                a, b = max(0.0, base + iv.start_s), min(span_s, base + iv.end_s)
                if b <= a:
                    continue
                if ivs and ivs[-1].state == iv.state and abs(ivs[-1].end_s - a) < 1e-9:
                    ivs[-1] = Interval(ivs[-1].start_s, b, iv.state, ivs[-1].row)
                else:
                    ivs.append(Interval(a, b, iv.state, iv.row))
        out[m] = ivs
    return Timeline(movements, out, source, columns or {})
