"""One entry point for signal timing from any source: :func:`read_signals`.

The format is named (``--signal-format``) or recognised from the file: ``.parquet`` → ATSPM;
``.xml`` → SUMO tlLogic; a CSV by its first lines (``startFrame`` → CitySim, ``[Phases]`` /
``[Timeplans]`` → UTDF, event code and parameter columns → ATSPM, ``timestamp(ms)`` → SinD, a
first column ``time`` → generic state changes). Every reader builds a
:class:`~citysim_twin.io.signals.timeline.Timeline` (checked: continuity, conflicting greens,
unknown codes), turned into the :class:`~citysim_twin.io.signals.log.SignalLog` the build uses.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from citysim_twin.errors import UserInputError, display_path
from citysim_twin.io.signals.atspm import looks_like_atspm, read_atspm
from citysim_twin.io.signals.citysim import CONFIDENCE_COLUMN, is_inferred_log, read_signal_log
from citysim_twin.io.signals.log import START_COLUMN, SignalLog
from citysim_twin.io.signals.state_changes import is_state_change_log, read_state_changes
from citysim_twin.io.signals.sumo_tls import read_sumo_tls
from citysim_twin.io.signals.utdf import is_utdf, read_utdf
from citysim_twin.scenario import SignalFormat
from citysim_twin.units import CITYSIM_FPS

SIGNAL_FORMATS = ("citysim", "atspm", "state_changes", "sumo", "utdf")
"""Names accepted by ``--signal-format`` (``sind`` is read as ``state_changes``)."""
FORMAT_ALIASES = {"sind": "state_changes", "state-changes": "state_changes", "tllogic": "sumo"}
PLAN_FORMATS = ("sumo", "utdf")
"""Formats that are a timing plan (expanded to an hour), not a log of what happened."""


@dataclass(frozen=True)
class SignalSource:
    """What a signal file gave: the log, its format (= ``signal_source`` in reports, or
    ``inferred`` for a CitySim CSV inferred from trajectories: see
    :func:`~citysim_twin.io.signals.citysim.is_inferred_log`), whether it is a plan, and notes."""

    log: SignalLog
    format: str
    notes: dict = field(default_factory=dict)

    @property
    def is_plan(self) -> bool:
        return self.format in PLAN_FORMATS

    @property
    def signal_source(self) -> str:
        """``citysim`` | ``atspm`` | ``state_changes`` | ``sumo`` | ``utdf`` | ``inferred``."""
        return "inferred" if self.notes.get("inferred") else self.format

    def describe(self) -> dict:
        return {"signal_source": self.signal_source, "format": self.format,
                "kind": "plan" if self.is_plan else "log", "file": self.log.source,
                "notes": self.notes}


def normalise_format(name: str | None) -> str | None:
    """A ``--signal-format`` value as one of :data:`SIGNAL_FORMATS` (UserInputError if none)."""
    if name is None:
        return None
    key = FORMAT_ALIASES.get(name.lower(), name.lower())
    if key not in SIGNAL_FORMATS:
        raise UserInputError(f"--signal-format {name!r}: expected one of "
                             f"{', '.join(SIGNAL_FORMATS)} (or sind)")
    return key


def detect_signal_format(path: str | Path) -> str:
    """The format of a signal file from its extension and first lines (see the module doc)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".parquet", ".pq"):
        return "atspm"
    if suffix == ".xml":
        return "sumo"
    try:
        with path.open("r", encoding="utf-8-sig", errors="replace") as fh:
            head = fh.read(64 * 1024)
    except OSError as exc:
        raise UserInputError(f"{display_path(path)}: cannot read signal file: {exc}") from None
    if head.lstrip().startswith("<"):
        return "sumo"
    if is_utdf(head):
        return "utdf"
    first = next((line for line in head.splitlines() if line.strip()), "")
    header = [h.strip() for h in first.split(",")]
    if START_COLUMN in header or not first:
        return "citysim"
    if looks_like_atspm(header):
        return "atspm"
    if is_state_change_log(header):
        return "state_changes"
    return "citysim"  # its reader names the columns it expected


def read_signals(path: str | Path, signal_format: SignalFormat | None = None, *,
                 fps: float = CITYSIM_FPS, format_name: str | None = None,
                 movement_of_link: dict[int, str] | None = None,
                 tls_id: str | None = None) -> SignalSource:
    """Read a signal file of any supported format into a checked :class:`SignalSource`.

    ``movement_of_link`` (link index → movement) and ``tls_id`` are needed for a SUMO tlLogic
    file only. Bad input raises :class:`~citysim_twin.errors.DataValidationError` naming file,
    row and column.
    """
    fmt = signal_format or SignalFormat()
    kind = normalise_format(format_name) or detect_signal_format(path)
    if kind == "citysim":
        log = read_signal_log(path, fmt, fps=fps)
        notes: dict = {}
        if is_inferred_log(path, log):
            notes["inferred"] = True
        if log.confidence is not None:
            notes |= {"confidence_column": CONFIDENCE_COLUMN,
                      "confidence_mean": float(log.confidence.mean()) if len(log) else None}
        return SignalSource(log, kind, notes)
    if kind == "atspm":
        timeline, notes = read_atspm(path, fmt)
    elif kind == "state_changes":
        timeline, notes = read_state_changes(path, fmt)
    elif kind == "sumo":
        timeline, notes = read_sumo_tls(path, tuple(fmt.movements), movement_of_link, tls_id)
    else:
        timeline, notes = read_utdf(path, fmt)
    return SignalSource(timeline.to_log(fps), kind, notes)
