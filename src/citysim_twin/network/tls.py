"""Signal logs → SUMO traffic lights: movement ↔ link-index mapping and static ``<tlLogic>``.

Each signal-controlled connection of the junction is labelled with a movement from geometry:
the approach is the compass direction of travel at the end of the incoming edge (NB, EB, SB,
WB), the turn is SUMO's ``dir`` (``s`` through, ``l``/``L``/``t`` left, ``r``/``R`` right). Lefts
and throughs take the state of the log column of the same name (``NBL``, ``NBT`` ...); rights are
permissive ``g`` unless the scenario says ``rights = "with_through"``. ``[build.signal_links]``
in the scenario overrides the computed links of any movement (``NBL = [0, 1]``).

The static program has one phase per logged event, its durations the logged intervals on SUMO's
millisecond clock, so it is the log at any step length (see :mod:`citysim_twin.network.tls_check`).
Two model programs derive from the log: the representative fixed-time plan, and an actuated
program (``type="actuated"``: each green interval of the plan gets ``minDur``/``maxDur`` from
the durations observed over the log's cycles, ``max-gap`` the passage time estimated from the
green extensions; SUMO places an induction loop on every approach lane, ``detector-gap`` seconds
of travel upstream of the stop line).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

import numpy as np

from citysim_twin.errors import UserInputError
from citysim_twin.io.signals import SignalLog
from citysim_twin.network.netxml import NetSummary
from citysim_twin.network.reconstruction import compass
from citysim_twin.network.signal_plan import FixedTimePlan

LOG_PROGRAM_ID = "citysim_log"
FIXED_PROGRAM_ID = "fixed_time"
ACTUATED_PROGRAM_ID = "actuated"
DEFAULT_PASSAGE_S = 3.0
"""Passage time (SUMO ``max-gap``) [s] when the log has too few green extensions to estimate it."""
DETECTOR_GAP_S = 2.0
"""Travel time [s] from SUMO's induction loop to the stop line (``detector-gap``)."""
PASSING_TIME_S = 1.9
"""SUMO ``passing-time`` [s]: time a vehicle needs to pass the junction (SUMO's default)."""
TURN_OF_DIR = {"s": "T", "l": "L", "L": "L", "t": "L", "r": "R", "R": "R"}
GREEN_OF = {"g": "G", "y": "y", "r": "r"}


def sumo_step_ms(step_s: float) -> int:
    """SUMO's integer step length [ms] for a requested step [s] (SUMO truncates to ms)."""
    return max(1, int(step_s * 1000.0 + 1e-9))


def lane_bearing(shape: np.ndarray, at_end: bool = True) -> float:
    """Compass bearing [deg] of a lane's last (or first) segment, in net coordinates."""
    a, b = (shape[-2], shape[-1]) if at_end else (shape[0], shape[1])
    return math.degrees(math.atan2(b[0] - a[0], b[1] - a[1])) % 360.0


@dataclass
class LinkMapping:
    """Link index → movement name (``NBL``, ``NBT``, ``NBR``...) and each link's source."""

    tls_id: str
    n_links: int
    movement_of_link: dict[int, str]
    how: dict[int, str]  # "geometry" | "scenario"
    rights: str

    def describe(self) -> dict:
        by_movement: dict[str, list[int]] = {}
        for i, m in sorted(self.movement_of_link.items()):
            by_movement.setdefault(m, []).append(i)
        return {"tls": self.tls_id, "links": self.n_links, "rights": self.rights,
                "movements": by_movement,
                "overridden_links": sorted(i for i, h in self.how.items() if h == "scenario")}


def site_tls(net: NetSummary, want: str | None, centre: np.ndarray | None) -> str:
    """The traffic light the signal log drives: ``[build] tls_id``, the only one, or the one
    whose incoming lanes end nearest ``centre`` (net coordinates of the site centre)."""
    tls_ids = sorted({ln.tls for ln in net.links})
    if want is not None and want not in tls_ids:
        raise UserInputError(f"[build] tls_id = {want!r} is not in the net (has {tls_ids})")
    if not tls_ids:
        raise UserInputError("the network has no traffic light to drive from the signal log")
    if want is not None or len(tls_ids) == 1:
        return want or tls_ids[0]
    if centre is None:
        raise UserInputError(f"the network has {len(tls_ids)} traffic lights ({tls_ids}); "
                             "name the one the signal log drives with [build] tls_id")
    lanes = {ln.id: ln for ln in net.lanes}

    def distance(tls: str) -> float:
        ends = [lanes[f"{ln.from_edge}_{ln.from_lane}"].shape[-1] for ln in net.links
                if ln.tls == tls and f"{ln.from_edge}_{ln.from_lane}" in lanes]
        return float(np.linalg.norm(np.mean(ends, axis=0) - centre)) if ends else math.inf

    return min(tls_ids, key=distance)


def map_links(net: NetSummary, movements: tuple[str, ...], settings: dict | None = None,
              centre: np.ndarray | None = None) -> LinkMapping:
    """Movement of every link of the site's signal (:func:`site_tls`) from geometry plus
    overrides.

    ``settings`` is the scenario's ``[build]`` section: ``rights`` ("permissive" default or
    "with_through"), ``signal_links`` {movement: [link indices]}, ``tls_id``.
    """
    settings = settings or {}
    tls_id = site_tls(net, settings.get("tls_id"), centre)
    links = [ln for ln in net.links if ln.tls == tls_id]
    n_links = max(ln.link_index for ln in links) + 1
    rights = settings.get("rights", "permissive")
    if rights not in ("permissive", "with_through"):
        raise UserInputError(f"[build] rights = {rights!r} must be 'permissive' or 'with_through'")
    lanes_by_edge = {ln.edge: ln for ln in net.lanes if ln.index == 0}
    mapping, how = {}, {}
    for link in links:
        shape = lanes_by_edge[link.from_edge].shape
        approach = compass(lane_bearing(shape))
        turn = TURN_OF_DIR.get(link.direction)
        if turn is None:
            raise UserInputError(f"link {link.link_index} ({link.from_edge} -> {link.to_edge}) "
                                 f"has turn '{link.direction}' that no movement covers")
        mapping[link.link_index] = approach + turn
        how[link.link_index] = "geometry"
    overrides = settings.get("signal_links", {}) or {}
    for movement, indices in sorted(overrides.items()):
        for i in indices:
            if not 0 <= int(i) < n_links:
                raise UserInputError(f"[build.signal_links] {movement}: link {i} does not exist "
                                     f"(tls {tls_id} has links 0..{n_links - 1})")
            mapping[int(i)] = movement
            how[int(i)] = "scenario"
    missing = [i for i in range(n_links) if i not in mapping]
    if missing:
        raise UserInputError(f"tls {tls_id}: links {missing} have no connection in the net")
    known = set(movements)
    for i, m in mapping.items():
        if m.endswith("R") and m not in known:
            continue
        if m not in known:
            raise UserInputError(
                f"tls {tls_id}: link {i} is movement {m}, which the signal log does not have "
                f"(columns {', '.join(movements)}); map it in [build.signal_links]")
    return LinkMapping(tls_id, n_links, mapping, how, rights)


def site_link_mapping(net: NetSummary, movements: tuple[str, ...], scenario, georef,
                      settings: dict | None = None) -> LinkMapping:
    """:func:`map_links` for a CitySim site: the signal nearest the drone frame's centre.

    ``settings`` defaults to the scenario's ``[build]`` section."""
    w, h = scenario.frame_size_px
    centre = np.array(georef.site_to_sumo(*georef.px_to_site(w / 2, h / 2)), float)
    if settings is None:
        settings = scenario.section("build")
    return map_links(net, movements, settings, centre)


def link_states(mapping: LinkMapping, movements: tuple[str, ...], row: np.ndarray) -> str:
    """SUMO state string (one char per link) for one logged row of movement states."""
    col = {m: i for i, m in enumerate(movements)}
    out = []
    for i in range(mapping.n_links):
        m = mapping.movement_of_link[i]
        if m in col:
            out.append(GREEN_OF[row[col[m]]])
        elif mapping.rights == "with_through":
            out.append(GREEN_OF[row[col[m[:-1] + "T"]]].lower() if row[col[m[:-1] + "T"]] == "g"
                       else GREEN_OF[row[col[m[:-1] + "T"]]])
        else:
            out.append("g")
    return "".join(out)


def event_bounds_ms(log: SignalLog) -> np.ndarray:
    """Start of every logged event and the end of the last [ms], on SUMO's millisecond clock
    (t = frame / fps, rounded to the nearest ms)."""
    frames = np.r_[log.start_frame.astype(float), log.end_frame[-1:]]
    return np.round(frames * 1000.0 / log.fps).astype(np.int64)


def log_phases(log: SignalLog, mapping: LinkMapping) -> list[tuple[str, int]]:
    """(state, duration [ms]) per logged event: one phase per interval, in true time (the
    boundaries are the logged frames to the millisecond), so the program is the log at any
    simulation step length."""
    bounds = event_bounds_ms(log)
    out = []
    for i, ms in enumerate(np.diff(bounds)):
        if ms < 1:
            raise UserInputError(f"{log.source}: row {i + 1} lasts {log.duration_s[i]} s, less "
                                 "than SUMO's 1 ms clock")
        out.append((link_states(mapping, log.movements, log.states[i]), int(ms)))
    return out


def _phases_xml(phases, program_id: str, tls_id: str, offset_ms: int, comment: str) -> list[str]:
    lines = [f"    <!-- {comment} -->",
             (f"    <tlLogic id={quoteattr(tls_id)} type=\"static\" programID="
              f"{quoteattr(program_id)} offset=\"{offset_ms / 1000:.3f}\">")]
    lines += [f'        <phase duration="{ms / 1000:.3f}" state="{state}"/>' for state, ms in phases]
    lines.append("    </tlLogic>")
    return lines


def tls_additional_xml(log: SignalLog, mapping: LinkMapping, label: str) -> tuple[str, dict]:
    """``<additional>`` with the static program that replays ``log``; plus facts for the report.

    Phase 0 (the first logged event) begins at simulation time ``start_frame[0] / fps``."""
    phases = log_phases(log, mapping)
    start_ms = int(event_bounds_ms(log)[0])
    cycle_ms = sum(ms for _, ms in phases)
    # SUMO: program position at time t is (t - offset) mod length; phase 0 at t = start
    offset_ms = start_ms % cycle_ms
    body = _phases_xml(phases, LOG_PROGRAM_ID, mapping.tls_id, offset_ms,
                       f"{label}: one phase per logged signal event ({len(phases)} events), "
                       "durations in true seconds from the logged frames; the program repeats "
                       "after the log ends")
    text = "<additional>\n" + "\n".join(body) + "\n</additional>\n"
    return text, {"program_id": LOG_PROGRAM_ID, "phases": len(phases),
                  "program_length_s": cycle_ms / 1000.0, "start_s": start_ms / 1000.0,
                  "offset_s": offset_ms / 1000.0}


def fixed_time_additional_xml(plan: FixedTimePlan, mapping: LinkMapping, label: str) -> str:
    """``<additional>`` with the representative fixed-time program (for model runs)."""
    phases = [(link_states(mapping, plan.movements, np.array(list(s))), round(d * 1000))
              for s, d in plan.intervals]
    body = _phases_xml(phases, FIXED_PROGRAM_ID, mapping.tls_id, 0,
                       f"{label}: representative fixed-time plan, cycle {plan.cycle_s:g} s "
                       f"(median of {plan.cycles_used} logged cycles)")
    return "<additional>\n" + "\n".join(body) + "\n</additional>\n"


def approach_lanes(net: NetSummary, tls_id: str) -> list[str]:
    """Incoming lanes of the signal's links (where SUMO's actuated program puts its detectors)."""
    return sorted({f"{ln.from_edge}_{ln.from_lane}" for ln in net.links if ln.tls == tls_id})


def passage_time_s(plan: FixedTimePlan) -> tuple[float, str]:
    """Passage time [s] and how it was found: the 10th percentile of the positive green
    extensions (an interval's duration above its shortest observed duration) of green
    intervals, within 1–5 s; :data:`DEFAULT_PASSAGE_S` with fewer than 5 extensions."""
    extensions = [d - min(col) for (s, _), col in zip(plan.intervals, plan.members, strict=False)
                  if "g" in s and "y" not in s for d in col if d - min(col) > 0.5]
    if len(extensions) < 5:
        return DEFAULT_PASSAGE_S, "default (fewer than 5 green extensions in the log)"
    return float(np.clip(np.percentile(extensions, 10), 1.0, 5.0)), \
        f"10th percentile of {len(extensions)} green extensions"


def actuated_phases(plan: FixedTimePlan) -> list[tuple[str, float, float, float]]:
    """(movement states, duration, minDur, maxDur) [s] per plan interval: green intervals span
    their observed durations (min .. max over the cycles), clearances are fixed."""
    out = []
    for k, (state, duration) in enumerate(plan.intervals):
        seen = plan.members[k] if k < len(plan.members) else (duration,)
        if "g" in state and "y" not in state:
            lo, hi = float(min(seen)), float(max(seen))
            out.append((state, min(max(duration, lo), hi), lo, max(hi, lo)))
        else:
            out.append((state, duration, duration, duration))
    return out


def actuated_additional_xml(plan: FixedTimePlan, mapping: LinkMapping, label: str,
                            lanes: list[str]) -> tuple[str, dict]:
    """``<additional>`` with the SUMO actuated program derived from ``plan``; and its facts."""
    passage, how = passage_time_s(plan)
    phases = actuated_phases(plan)
    lines = [f"    <!-- {label}: actuated program from {plan.cycles_used} logged cycles; minDur/"
             f"maxDur = observed green durations, max-gap = passage time ({how}); SUMO places "
             f"an induction loop on each of the {len(lanes)} approach lanes -->",
             f"    <tlLogic id={quoteattr(mapping.tls_id)} type=\"actuated\" programID="
             f"{quoteattr(ACTUATED_PROGRAM_ID)} offset=\"0.000\">",
             f'        <param key="max-gap" value="{passage:.3f}"/>',
             f'        <param key="detector-gap" value="{DETECTOR_GAP_S:.3f}"/>',
             f'        <param key="passing-time" value="{PASSING_TIME_S:.3f}"/>',
             '        <param key="show-detectors" value="false"/>']
    for state, duration, lo, hi in phases:
        links = link_states(mapping, plan.movements, np.array(list(state)))
        lines.append(f'        <phase duration="{duration:.3f}" minDur="{lo:.3f}" '
                     f'maxDur="{hi:.3f}" state="{links}"/>')
    lines.append("    </tlLogic>")
    facts = {"program_id": ACTUATED_PROGRAM_ID, "phases": len(phases),
             "passage_time_s": passage, "passage_time_from": how,
             "detector_gap_s": DETECTOR_GAP_S, "detector_lanes": lanes,
             "min_cycle_s": float(sum(p[2] for p in phases)),
             "max_cycle_s": float(sum(p[3] for p in phases)),
             "green_s": {m: {"min": float(sum(lo for st, _, lo, _ in phases if st[i] == "g")),
                             "max": float(sum(hi for st, _, _, hi in phases if st[i] == "g"))}
                         for i, m in enumerate(plan.movements)}}
    return "<additional>\n" + "\n".join(lines) + "\n</additional>\n", facts
