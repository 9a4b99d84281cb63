"""A SUMO additional file's static ``<tlLogic>`` → a :class:`Timeline` of one hour.

The program's phases (``duration`` [s], ``state``: one character per link of the traffic light)
become movement states through the network's link → movement mapping (the build's, from
geometry and ``[build.signal_links]``): a movement takes the state of its links (``G``/``g``
green, ``y``/``Y`` yellow, anything else red); links of one movement that disagree within a
phase are a problem naming the phase (row) and the link (column). Rights are not read (the
build drives them itself). The program's ``offset`` [s] is kept.
"""

from __future__ import annotations

from pathlib import Path

from lxml import etree

from citysim_twin.errors import DataValidationError, Problem, UserInputError, display_path
from citysim_twin.io.signals.timeline import Interval, Timeline, periodic_timeline

STATE_OF_CHAR = {"G": "g", "g": "g", "y": "y", "Y": "y"}


def read_sumo_tls(path: str | Path, movements: tuple[str, ...],
                  movement_of_link: dict[int, str] | None, tls_id: str | None = None
                  ) -> tuple[Timeline, dict]:
    """The timeline of the ``<tlLogic>`` for ``tls_id`` (or the only one) and notes."""
    source = display_path(path)
    if movement_of_link is None:
        raise UserInputError(f"{source}: a SUMO tlLogic file is read against a network's links; "
                             "use it with `citysim-twin build SITE --signal-log FILE`")
    try:
        root = etree.parse(str(path), etree.XMLParser(resolve_entities=False, no_network=True,
                                                      huge_tree=False)).getroot()
    except (OSError, etree.XMLSyntaxError) as exc:
        raise UserInputError(f"{source}: not a readable XML file: {exc}") from None
    logics = root.findall(".//tlLogic")
    if tls_id is not None and any(t.get("id") == tls_id for t in logics):
        logics = [t for t in logics if t.get("id") == tls_id]
    if len(logics) != 1:
        ids = [t.get("id") for t in logics]
        raise DataValidationError([Problem(source, f"expected one <tlLogic> (for tls {tls_id}), "
                                           f"found {len(logics)}: {ids}")])
    logic = logics[0]
    problems: list[Problem] = []
    cycle: dict[str, list[Interval]] = {m: [] for m in movements}
    links_of = {m: sorted(i for i, mm in movement_of_link.items() if mm == m) for m in movements}
    t = 0.0
    for row, phase in enumerate(logic.findall("phase"), start=1):
        try:
            duration = float(phase.get("duration", ""))
        except ValueError:
            duration = float("nan")
        state = phase.get("state", "")
        if not duration > 0 or duration > 86_400:
            problems.append(Problem(source, f"phase duration {phase.get('duration')!r} is not a "
                                    "positive number of seconds (<= one day)", row, "duration"))
            continue
        for m in movements:
            chars = {state[i] for i in links_of[m] if i < len(state)}
            got = {STATE_OF_CHAR.get(c, "r") for c in chars}
            if len(got) > 1:
                problems.append(Problem(source, f"links of movement {m} disagree ({state!r})",
                                        row, f"state[{links_of[m]}]"))
            value = got.pop() if got else "r"
            ivs = cycle[m]
            if ivs and ivs[-1].state == value:
                ivs[-1] = Interval(ivs[-1].start_s, t + duration, value, ivs[-1].row)
            else:
                ivs.append(Interval(t, t + duration, value, row))
        t += duration
    if not problems and t <= 0:
        problems.append(Problem(source, f"<tlLogic id={logic.get('id')!r}> has no phase"))
    if problems:
        raise DataValidationError(problems)
    try:
        offset = float(logic.get("offset", "0"))
    except ValueError:
        raise DataValidationError([Problem(source, f"offset {logic.get('offset')!r} is not a "
                                           "number", column="offset")]) from None
    timeline = periodic_timeline(cycle, t, movements, source, offset_s=offset,
                                 columns={m: "state" for m in movements})
    return timeline, {"tls": logic.get("id"), "program_id": logic.get("programID"),
                      "type": logic.get("type", "static"), "cycle_s": t, "offset_s": offset}
