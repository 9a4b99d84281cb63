"""Synchro UTDF timing plans (``[Timeplans]`` and ``[Phases]`` CSV sections) → a one-hour
:class:`Timeline`.

A UTDF combined CSV file has sections introduced by ``[Name]`` lines; in each, a header row
starting ``RECORDNAME,INTID`` and one row per record. Read here:

- ``[Timeplans]`` (``RECORDNAME,INTID,DATA``): ``Cycle Length`` [s], ``Offset`` [s];
- ``[Phases]`` (``RECORDNAME,INTID,D1,D2,…``, one column per NEMA phase): ``BRP`` (barrier,
  ring, position digits, e.g. ``112``: optional, default rings 1-2|3-4 and 5-6|7-8),
  ``MinGreen``, ``MaxGreen``, ``Yellow``, ``AllRed`` [s] and, when present, ``Split`` [s]
  (else split = MaxGreen + Yellow + AllRed, as Synchro writes a pretimed plan).

The plan runs as a fixed-time dual ring: each barrier group lasts as long in both rings; a
phase shows green for split − yellow − all-red, then yellow, then red. Phases map to movements
with ``[signals.nema] phases``; with several intersections, ``[signals.nema] device`` names the
``INTID``. Problems name the file line (as the row) and the column (``D2``, ``DATA``).
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

from citysim_twin.errors import DataValidationError, Problem, UserInputError, display_path
from citysim_twin.io.signals.timeline import Interval, Timeline, periodic_timeline
from citysim_twin.scenario import SignalFormat

CYCLE_TOLERANCE_S = 0.5
"""Allowed difference [s] between the ring sums and the plan's ``Cycle Length``."""


def is_utdf(text_head: str) -> bool:
    """Whether the start of a file has a UTDF ``[Phases]`` or ``[Timeplans]`` section."""
    head = text_head.lower()
    return "[phases]" in head or "[timeplans]" in head


@dataclass(frozen=True)
class UtdfPhase:
    """One phase of a UTDF plan [s]; ``barrier``, ``ring``, ``position`` from BRP."""

    number: int
    movement: str
    min_green_s: float
    yellow_s: float
    all_red_s: float
    split_s: float
    barrier: int
    ring: int
    position: int

    @property
    def green_s(self) -> float:
        return self.split_s - self.yellow_s - self.all_red_s


def _sections(text: str) -> dict[str, list[tuple[int, list[str]]]]:
    """Rows (file line number, cells) of every ``[section]``, lower-cased names."""
    out: dict[str, list[tuple[int, list[str]]]] = {}
    current = None
    for line_no, cells in enumerate(csv.reader(io.StringIO(text)), start=1):
        cells = [c.strip() for c in cells]
        if len(cells) == 1 and cells[0].startswith("[") and cells[0].endswith("]"):
            current = cells[0][1:-1].strip().lower()
            out[current] = []
        elif current is not None and any(cells):
            out[current].append((line_no, cells))
    return out


def _records(rows: list[tuple[int, list[str]]], intid: str | None, source: str, section: str
             ) -> tuple[list[str], dict[str, tuple[int, list[str]]], list[str]]:
    """(header, RECORDNAME -> (line, cells) for one intersection, intersection ids)."""
    start = next((k for k, (_, c) in enumerate(rows) if c and c[0].upper() == "RECORDNAME"), None)
    if start is None:
        raise DataValidationError([Problem(source, f"[{section}] has no RECORDNAME header row")])
    header = rows[start][1]
    data = rows[start + 1:]
    ids = sorted({c[1] for _, c in data if len(c) > 1})
    if intid is None and len(ids) > 1:
        raise DataValidationError([Problem(source, f"[{section}] has intersections {ids}; choose "
                                           "one with [signals.nema] device", column="INTID")])
    want = intid if intid is not None else (ids[0] if ids else "")
    return header, {c[0].lower(): (line, c) for line, c in data if len(c) > 1 and c[1] == want}, ids


def _number(cells: list[str], i: int) -> float | None:
    try:
        value = float(cells[i]) if i < len(cells) and cells[i] != "" else None
    except ValueError:
        return None
    return value


def read_utdf(path: str | Path, signal_format: SignalFormat | None = None
              ) -> tuple[Timeline, dict]:
    """The one-hour timeline of a UTDF plan (see the module docstring) and the plan as notes."""
    fmt = signal_format or SignalFormat()
    source = display_path(path)
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise UserInputError(f"{source}: cannot read UTDF file: {exc}") from None
    sections = _sections(text)
    missing = [s for s in ("timeplans", "phases") if s not in sections]
    if missing:
        raise DataValidationError([Problem(source, f"missing section [{s.capitalize()}]")
                                   for s in missing])
    intid = fmt.nema.device
    _, plan, _ = _records(sections["timeplans"], intid, source, "Timeplans")
    header, phases_rec, _ = _records(sections["phases"], intid, source, "Phases")
    problems: list[Problem] = []

    def plan_value(name: str, default: float | None) -> float:
        line, cells = plan.get(name.lower(), (None, []))
        value = _number(cells, 2) if cells else default
        if value is None or value < 0 or value > 86_400:
            problems.append(Problem(source, f"[Timeplans] {name}: expected a number of seconds "
                                    f"(0 .. 86400), got {cells[2:3] or 'nothing'}", line, "DATA"))
            return 0.0
        return value

    cycle = plan_value("Cycle Length", None)
    offset = plan_value("Offset", 0.0)
    phase_cols = {int(h[1:]): i for i, h in enumerate(header) if h[:1] == "D" and h[1:].isdigit()}

    def value(record: str, number: int, required: bool = True) -> float | None:
        line, cells = phases_rec.get(record.lower(), (None, []))
        if not cells:
            if required:
                problems.append(Problem(source, f"[Phases] has no {record} record"))
            return None
        v = _number(cells, phase_cols[number])
        if v is None and (phase_cols[number] < len(cells) and cells[phase_cols[number]] != ""):
            problems.append(Problem(source, f"[Phases] {record}: {cells[phase_cols[number]]!r} "
                                    "is not a number", line, f"D{number}"))
        if v is not None and not 0 <= v <= 86_400:
            problems.append(Problem(source, f"[Phases] {record}: {v:g} s is out of range "
                                    "(0 .. 86400)", line, f"D{number}"))
            return None
        return v

    phases: list[UtdfPhase] = []
    for number in sorted(phase_cols):
        movement = fmt.nema.phases.get(str(number))
        yellow, all_red = value("Yellow", number), value("AllRed", number)
        split = value("Split", number, required=False)
        if split is None:
            max_green = value("MaxGreen", number)
            split = None if max_green is None or yellow is None or all_red is None \
                else max_green + yellow + all_red
        if movement is None or not split:
            continue
        brp = value("BRP", number, required=False)
        digits = f"{int(brp):03d}" if brp else ""
        barrier, ring, position = (int(digits[0]), int(digits[1]), int(digits[2])) if digits \
            else ((number - 1) % 4 // 2 + 1, 1 if number <= 4 else 2, (number - 1) % 2 + 1)
        phase = UtdfPhase(number, movement, value("MinGreen", number) or 0.0, yellow or 0.0,
                          all_red or 0.0, split, barrier, ring, position)
        if phase.green_s < max(phase.min_green_s, 1e-3):
            line = phases_rec.get("split", phases_rec.get("maxgreen", (None, [])))[0]
            problems.append(Problem(source, f"phase {number} ({movement}): green {phase.green_s:g}"
                                    f" s (split - yellow - all-red) is below its MinGreen "
                                    f"{phase.min_green_s:g} s", line, f"D{number}"))
        phases.append(phase)
    if problems:
        raise DataValidationError(problems)
    cycle_intervals, ring_cycle = _ring_cycle(phases, source, problems)
    if not problems and abs(ring_cycle - cycle) > CYCLE_TOLERANCE_S:
        problems.append(Problem(source, f"[Timeplans] Cycle Length {cycle:g} s but the rings' "
                                f"splits add up to {ring_cycle:g} s",
                                plan.get("cycle length", (None,))[0], "DATA"))
    if problems:
        raise DataValidationError(problems)
    timeline = periodic_timeline(cycle_intervals, ring_cycle, tuple(fmt.movements), source,
                                 offset_s=offset,
                                 columns={p.movement: f"D{p.number}" for p in phases})
    notes = {"cycle_s": cycle, "offset_s": offset,
             "phases": {str(p.number): {"movement": p.movement, "min_green_s": p.min_green_s,
                                        "yellow_s": p.yellow_s, "all_red_s": p.all_red_s,
                                        "split_s": p.split_s} for p in phases}}
    return timeline, notes


def _ring_cycle(phases: list[UtdfPhase], source: str, problems: list[Problem]
                ) -> tuple[dict[str, list[Interval]], float]:
    """Per-movement intervals of one cycle of the dual ring, and the cycle length [s]."""
    out: dict[str, list[Interval]] = {}
    t = 0.0
    for barrier in sorted({p.barrier for p in phases}):
        rings = {r: sorted((p for p in phases if p.barrier == barrier and p.ring == r),
                           key=lambda p: p.position) for r in sorted({p.ring for p in phases})}
        lengths = {r: sum(p.split_s for p in ps) for r, ps in rings.items() if ps}
        if len(set(round(v, 3) for v in lengths.values())) > 1:
            problems.append(Problem(source, f"barrier {barrier}: ring lengths differ "
                                    f"({', '.join(f'ring {r} {v:g} s' for r, v in lengths.items())})",
                                    column="Split"))
            continue
        for ps in rings.values():
            start = t
            for p in ps:
                ivs = out.setdefault(p.movement, [])
                if start > (ivs[-1].end_s if ivs else 0.0):
                    ivs.append(Interval(ivs[-1].end_s if ivs else 0.0, start, "r"))
                ivs.append(Interval(start, start + p.green_s, "g"))
                ivs.append(Interval(start + p.green_s, start + p.green_s + p.yellow_s, "y"))
                start += p.split_s
        t += max(lengths.values(), default=0.0)
    for m, ivs in out.items():
        ivs[:] = [iv for iv in ivs if iv.end_s > iv.start_s]
        if ivs and ivs[0].start_s > 0:
            ivs.insert(0, Interval(0.0, ivs[0].start_s, "r"))
        if ivs and ivs[-1].end_s < t:
            ivs.append(Interval(ivs[-1].end_s, t, "r"))
        merged: list[Interval] = []
        for iv in ivs:
            if merged and merged[-1].state == iv.state:
                merged[-1] = Interval(merged[-1].start_s, iv.end_s, iv.state)
            else:
                merged.append(iv)
        out[m] = merged
    return out, t
