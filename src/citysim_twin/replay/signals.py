"""The recording's own signal log as the replay's traffic-light programme (one per segment).

A built network carries the tlLogic of the site's bundled signal log; a recording has its own
log per trajectory file (``Signals/<Name>-NN-signal.csv``). Replaying "in sync" means replaying
*that* log, so each segment gets a static tlLogic written from its log with the build part's
link mapping and phase writer (:mod:`citysim_twin.network.tls`): phase 0 begins at
``start_frame / fps`` on the data clock. Without a log in the recording the network's programme
is used and the report says so.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

from citysim_twin.io.citysim import find_recording
from citysim_twin.io.signals import SignalLog, read_signal_log
from citysim_twin.network.netxml import read_net
from citysim_twin.network.tls import site_link_mapping, tls_additional_xml

log = logging.getLogger(__name__)


def segment_signal_logs(source: str | Path, scenario) -> list[Path | None]:
    """Signal file of every segment of a CitySim recording (``None`` where there is none)."""
    source = Path(source)
    if not source.is_dir() or scenario.signal_format is None:
        return []
    recording = find_recording(source, scenario)
    logs = [recording.signal_for(f) for f in recording.trajectory_files]
    if recording.signal_files:
        for f, found in zip(recording.trajectory_files, logs, strict=True):
            if found is None:
                log.warning("%s: none of the recording's %d signal log(s) (%s) is this "
                            "segment's (by its name or -NN); the network's programme is used",
                            f.name, len(recording.signal_files),
                            ", ".join(s.name for s in recording.signal_files[:3]))
    return logs


def on_segment_clock(slog: SignalLog, frames: tuple[float, float] | None, name: str
                     ) -> tuple[SignalLog, int]:
    """``slog`` on its segment's clock, and the shift [frames] applied: a log that does not
    overlap the segment's frames ``(first, last)`` at all counts from its own file's start (a
    release whose frameNum runs on across files while each log starts at 0, or the reverse), so
    it is moved to begin at the segment's first frame, with a warning. Overlapping logs, empty
    logs and ``frames=None`` are kept as they are."""
    if frames is None or not len(slog):
        return slog, 0
    lo, hi = slog.span_frames
    first, last = frames
    if hi > first and lo <= last:
        return slog, 0
    shift = int(round(first - lo))
    log.warning("%s: the signal log covers frames %.0f-%.0f, the segment's trajectories %.0f-%.0f "
                "(no overlap): taken as counting from the segment's start (shifted by %+d frames)",
                name, lo, hi, first, last, shift)
    return replace(slog, start_frame=slog.start_frame + shift), shift


def write_tls_for_log(net_file: str | Path, georef, scenario, log_path: str | Path,
                      out_file: str | Path, frames: tuple[float, float] | None = None) -> dict:
    """Write the static tlLogic replaying ``log_path`` on ``net_file`` (on the clock of the
    segment whose frames are ``frames``, :func:`on_segment_clock`); returns its facts."""
    slog = read_signal_log(log_path, scenario.signal_format, fps=scenario.fps)
    slog, shift = on_segment_clock(slog, frames, Path(log_path).name)
    mapping = site_link_mapping(read_net(net_file), slog.movements, scenario, georef)
    text, facts = tls_additional_xml(slog, mapping, f"{scenario.name} recording log {Path(log_path).name}")
    Path(out_file).write_text(text, encoding="utf-8")
    return facts | {"log": str(log_path), "tls": mapping.tls_id, "clock_shift_frames": shift}
