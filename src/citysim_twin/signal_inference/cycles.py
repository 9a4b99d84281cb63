"""The cycle structure: greens a movement had without any vehicle, filled in only when confident.

A fixed-time controller repeats its cycle; a movement with no vehicle in one cycle still had its
green. :func:`dominant_period` finds the cycle length from the observed onsets (queue
discharges) of every movement: the differences between a movement's consecutive onsets must
be whole multiples of one period within :data:`PERIOD_TOLERANCE_S` for at least
:data:`MIN_CONSISTENT` of them. :func:`fill_cycles` then adds, for a movement whose observed
onsets keep one phase of that period (spread within the tolerance), a green in every cycle that
has none — of the movement's median observed length — unless its own vehicles queued then or a
conflicting movement was seen green (onset to last crossing) or crossed; conflicting greens
whose estimated end overlaps the added one are ended a clearance before it. Such a green has confidence
``CONFIDENCE["cycle"]``; nothing is filled for an actuated-looking signal or a movement never
seen.
"""

from __future__ import annotations

import numpy as np

from citysim_twin.signal_inference.intervals import Green, MovementEvidence
from citysim_twin.signal_inference.movements import conflicting

PERIOD_TOLERANCE_S = 2.0
MIN_CONSISTENT = 0.8
MIN_DIFFERENCES = 3
PERIOD_RANGE_S = (30.0, 240.0)
OBSERVED = ("discharge", "conflict")
"""Onsets that count as observed."""


def _onsets(greens: list[Green]) -> list[float]:
    return [g.start for g in greens if g.onset_how in OBSERVED]


def dominant_period(greens: dict[str, list[Green]]) -> float | None:
    """The cycle length [s] the observed onsets share, or None when they share none."""
    diffs = [float(d) for gs in greens.values() for d in np.diff(_onsets(gs))
             if d >= PERIOD_RANGE_S[0]]
    if len(diffs) < MIN_DIFFERENCES:
        return None
    base = float(np.min(diffs))
    multiples = np.maximum(np.round(np.array(diffs) / base), 1.0)
    consistent = np.abs(np.array(diffs) - multiples * base) <= PERIOD_TOLERANCE_S
    if consistent.mean() < MIN_CONSISTENT:
        return None
    period = float(np.sum(np.array(diffs)[consistent]) / np.sum(multiples[consistent]))
    return period if PERIOD_RANGE_S[0] <= period <= PERIOD_RANGE_S[1] else None


def _circular_spread(phases: np.ndarray, period: float) -> tuple[float, float]:
    """(mean phase [s], largest distance of a phase from it [s]) on a circle of ``period``."""
    angles = phases / period * 2.0 * np.pi
    mean = float(np.arctan2(np.sin(angles).mean(), np.cos(angles).mean())) % (2.0 * np.pi)
    dist = np.abs((angles - mean + np.pi) % (2.0 * np.pi) - np.pi) / (2.0 * np.pi) * period
    return mean / (2.0 * np.pi) * period, float(dist.max())


def _seen_until(g: Green) -> float:
    """The last moment [s] a green is observed (its last crossing; a filled one: its end)."""
    return g.crossings[-1] if g.crossings else g.end


def _blocked(movement: str, start: float, end: float, greens: dict[str, list[Green]],
             ev: dict[str, MovementEvidence]) -> bool:
    """True when something observed shows ``movement`` was not green in [start, end): its own
    queue head standing, a green of its own, a conflicting green's observed part or crossing."""
    if any(s < end and e > start for s, e in ev[movement].stops):
        return True
    if any(g.start < end and g.end > start for g in greens[movement]):
        return True
    for other, gs in greens.items():
        if not conflicting(movement, other):
            continue
        if any(g.start < end and _seen_until(g) > start for g in gs):
            return True
        if any(start <= t < end for t in ev[other].crossings):
            return True
    return False


def _trim_conflicting(filled: Green, greens: dict[str, list[Green]], clearance_s: float,
                      yellow_s: float) -> None:
    """End the conflicting greens that an added green shows to have ended earlier."""
    for other, gs in greens.items():
        if not conflicting(filled.movement, other):
            continue
        for g in gs:
            if g.start < filled.start and g.end > filled.start - clearance_s:
                g.end = max(filled.start - clearance_s, _seen_until(g) - yellow_s, g.start)
                g.end_how = "cycle"


def fill_cycles(greens: dict[str, list[Green]], ev: dict[str, MovementEvidence],
                span: tuple[float, float], clearance_s: float, yellow_s: float) -> float | None:
    """Add the confident greens of cycles without traffic to ``greens`` (in place, each list
    kept in time order); returns the dominant period [s] (None: nothing filled)."""
    period = dominant_period(greens)
    if period is None:
        return None
    added: dict[str, list[Green]] = {}
    for movement, gs in greens.items():
        onsets = np.array(_onsets(gs))
        lengths = [g.end - g.start for g in gs if g.onset_how in OBSERVED
                   and g.end_how in ("conflict", "stop")]
        if len(onsets) < 2 or not lengths:
            continue
        phase, spread = _circular_spread(onsets % period, period)
        if spread > PERIOD_TOLERANCE_S:
            continue
        length = float(np.median(lengths))
        k0 = int(np.floor((span[0] - phase) / period))
        k1 = int(np.ceil((span[1] - phase) / period))
        for k in range(k0, k1 + 1):
            start, end = phase + k * period, phase + k * period + length
            start, end = max(start, span[0]), min(end, span[1])
            if end - start < 1.0 or _blocked(movement, start, end, greens, ev):
                continue
            added.setdefault(movement, []).append(
                Green(movement, [], start=start, end=end, onset_how="cycle", end_how="cycle"))
    for movement, extra in added.items():
        greens[movement] = sorted(greens[movement] + extra, key=lambda g: g.start)
        for g in extra:
            _trim_conflicting(g, greens, clearance_s, yellow_s)
    return period
