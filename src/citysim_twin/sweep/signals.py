"""Signal-program levels of a sweep: the recorded log, the representative fixed-time plan or the
actuated program (:mod:`citysim_twin.network.tls`), each optionally changed per movement.

A program is a sequence of intervals (movement states, duration [s]). Three changes, applied in
this order:

* ``cycle_scale`` s: every green interval (some movement green, none yellow) is stretched by one
  factor so that the cycle (the whole log, for the recorded program) becomes s times as long;
  clearance intervals keep their length.
* ``split_extra_s`` {movement: d}: the last interval of each green run of the movement gains d
  seconds (d < 0 shortens it; concurrent movements get the same change).
* ``clearance_extra_s`` {movement: d}: after each interval where the movement ends its yellow,
  an extra red clearance of d seconds is inserted: the state that follows, with every movement
  that turns green there held red (one interval per boundary, the largest d of the movements
  ending there); d < 0 shortens the yellow instead.

A change that would leave an interval of zero or negative length is refused before any run
(``UserInputError`` naming the spec key).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from citysim_twin.errors import UserInputError
from citysim_twin.io.signals import SignalLog
from citysim_twin.network.netxml import NetSummary
from citysim_twin.network.signal_plan import FixedTimePlan, representative_plan
from citysim_twin.network.tls import (
    LinkMapping,
    actuated_additional_xml,
    approach_lanes,
    fixed_time_additional_xml,
    tls_additional_xml,
)
from citysim_twin.sweep.spec import ALL, Level

Interval = tuple[str, float, tuple[float, ...]]
"""(state string, duration [s], observed durations of the interval over the log's cycles)."""
MIN_INTERVAL_S = 0.1
"""Shortest interval a change may leave [s]."""


def _is_green(state: str) -> bool:
    return "g" in state and "y" not in state


def change_intervals(intervals: list[Interval], movements: tuple[str, ...], settings: dict,
                     where: str) -> list[Interval]:
    """The intervals with the level's ``cycle_scale``, ``split_extra_s`` and
    ``clearance_extra_s`` applied (see the module docstring); ``where`` names the spec key."""
    out = list(intervals)
    scale = settings.get("cycle_scale")
    if scale is not None and scale != 1.0:
        total = sum(d for _, d, _ in out)
        green = sum(d for s, d, _ in out if _is_green(s))
        if green <= 0:
            raise UserInputError(f"{where}.cycle_scale: the program has no green interval to scale")
        k = (scale * total - (total - green)) / green
        if k * min(d for s, d, _ in out if _is_green(s)) < MIN_INTERVAL_S:
            raise UserInputError(f"{where}.cycle_scale: {scale:g} leaves no green time (the "
                                 f"clearances alone take {total - green:g} s of {total:g} s)")
        out = [(s, d * k, tuple(m * k for m in mem)) if _is_green(s) else (s, d, mem)
               for s, d, mem in out]
    col = {m: j for j, m in enumerate(movements)}
    for mov, extra in sorted((settings.get("split_extra_s") or {}).items()):
        cols = list(range(len(movements))) if mov == ALL else [col[mov]]
        for j in cols:
            for i in range(len(out)):
                s, d, mem = out[i]
                nxt = out[i + 1][0] if i + 1 < len(out) else None
                if s[j] == "g" and (nxt is None or nxt[j] != "g"):
                    if d + extra < MIN_INTERVAL_S:
                        raise UserInputError(f"{where}.split_extra_s.{mov}: {extra:g} s leaves "
                                             f"a green interval of {d + extra:g} s")
                    out[i] = (s, d + extra, tuple(max(m + extra, MIN_INTERVAL_S) for m in mem))
    clearance = settings.get("clearance_extra_s") or {}
    if clearance:
        per_col = {j: v for mov, v in clearance.items()
                   for j in (range(len(movements)) if mov == ALL else [col[mov]])}
        result: list[Interval] = []
        for i, (s, d, mem) in enumerate(out):
            nxt = out[i + 1][0] if i + 1 < len(out) else None
            ending = [j for j, v in per_col.items() if s[j] == "y" and nxt is not None
                      and nxt[j] == "r"]
            shorten = min((per_col[j] for j in ending if per_col[j] < 0), default=0.0)
            if shorten < 0:
                if d + shorten < MIN_INTERVAL_S:
                    raise UserInputError(f"{where}.clearance_extra_s: {shorten:g} s leaves a "
                                         f"yellow of {d + shorten:g} s")
                d, mem = d + shorten, tuple(max(m + shorten, MIN_INTERVAL_S) for m in mem)
            result.append((s, d, mem))
            add = max((per_col[j] for j in ending if per_col[j] > 0), default=0.0)
            if add > 0 and nxt is not None:
                held = "".join("r" if (nxt[k] == "g" and s[k] != "g") else nxt[k]
                               for k in range(len(nxt)))
                result.append((held, add, (add,)))
        out = result
    return out


def _log_intervals(log: SignalLog) -> list[Interval]:
    return [(s, float(d), (float(d),)) for s, d in zip(log.state_strings(), log.duration_s,
                                                       strict=True)]


def _as_log(intervals: list[Interval], like: SignalLog) -> SignalLog:
    """A signal log of ``intervals`` starting where ``like`` starts (whole frames)."""
    frames = np.maximum(np.round(np.array([d for _, d, _ in intervals]) * like.fps), 1)
    starts = like.start_frame[0] + np.r_[0, np.cumsum(frames)[:-1]]
    states = np.array([list(s) for s, _, _ in intervals])
    return SignalLog(starts.astype(np.int64), frames / like.fps, like.movements, states, like.fps,
                     like.source + " (changed by the sweep)")


def _as_plan(intervals: list[Interval], plan: FixedTimePlan) -> FixedTimePlan:
    return replace(plan, intervals=tuple((s, float(d)) for s, d, _ in intervals),
                   members=tuple(mem for _, _, mem in intervals))


def write_program(level: Level, log: SignalLog, net: NetSummary, mapping: LinkMapping,
                  out_file: Path, label: str) -> dict:
    """Write the ``<additional>`` with ``level``'s program derived from ``log`` into
    ``out_file``; returns its facts (program, cycle, splits)."""
    settings = level.settings
    program = settings.get("program", "recorded")
    where = level.key or f"factors.signal ({level.name})"
    if program == "recorded":
        changed = change_intervals(_log_intervals(log), log.movements, settings, where)
        text, facts = tls_additional_xml(_as_log(changed, log), mapping, label)
        facts |= {"program": "recorded", "events": len(changed)}
    else:
        plan = representative_plan(log)
        base = [(s, d, plan.members[k] if k < len(plan.members) else (d,))
                for k, (s, d) in enumerate(plan.intervals)]
        new = _as_plan(change_intervals(base, log.movements, settings, where), plan)
        if program == "fixed_time":
            text = fixed_time_additional_xml(new, mapping, label)
            facts = {"program": "fixed_time"}
        else:
            text, facts = actuated_additional_xml(new, mapping, label,
                                                  approach_lanes(net, mapping.tls_id))
            facts = {"program": "actuated", "min_cycle_s": facts["min_cycle_s"],
                     "max_cycle_s": facts["max_cycle_s"]}
        facts |= {"cycle_s": new.cycle_s, "splits_s": new.splits_s()}
    Path(out_file).write_text(text, encoding="utf-8")
    return facts
