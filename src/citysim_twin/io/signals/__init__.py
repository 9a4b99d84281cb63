"""Signal timing from wherever it comes, into one :class:`SignalLog`.

Modules, one per source format: :mod:`.citysim` (the CitySim interval CSV, read and written),
:mod:`.atspm` (ATSPM hi-res controller event logs), :mod:`.state_changes` (SinD and generic
state-change logs), :mod:`.sumo_tls` (a SUMO ``tlLogic``), :mod:`.utdf` (Synchro UTDF timing
plans); :mod:`.timeline` is the one timeline type they build and check; :mod:`.log` the
interval table; :mod:`.read` picks the reader (:func:`read_signals`). See ``docs/signals.md``.
"""

from citysim_twin.io.signals.citysim import (
    INFERRED_CONFIDENCE_SUFFIX,
    INFERRED_SUFFIX,
    format_signal_csv,
    is_inferred_log,
    read_signal_log,
    write_signal_log,
)
from citysim_twin.io.signals.log import (
    CONFIDENCE_COLUMN,
    CONTINUITY_TOLERANCE_FRAMES,
    DURATION_COLUMN,
    MAX_EVENT_S,
    SIGNAL_STATES,
    START_COLUMN,
    SignalLog,
    validate_signal_log,
)
from citysim_twin.io.signals.read import (
    SIGNAL_FORMATS,
    SignalSource,
    detect_signal_format,
    normalise_format,
    read_signals,
)
from citysim_twin.io.signals.timeline import Interval, Timeline

__all__ = [
    "CONFIDENCE_COLUMN",
    "CONTINUITY_TOLERANCE_FRAMES",
    "DURATION_COLUMN",
    "INFERRED_CONFIDENCE_SUFFIX",
    "INFERRED_SUFFIX",
    "MAX_EVENT_S",
    "SIGNAL_FORMATS",
    "SIGNAL_STATES",
    "START_COLUMN",
    "Interval",
    "SignalLog",
    "SignalSource",
    "Timeline",
    "detect_signal_format",
    "format_signal_csv",
    "is_inferred_log",
    "normalise_format",
    "read_signal_log",
    "read_signals",
    "validate_signal_log",
    "write_signal_log",
]
