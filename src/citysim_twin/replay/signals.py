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
from pathlib import Path

from citysim_twin.io.citysim import find_recording
from citysim_twin.io.signals import read_signal_log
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


def write_tls_for_log(net_file: str | Path, georef, scenario, log_path: str | Path,
                      out_file: str | Path) -> dict:
    """Write the static tlLogic replaying ``log_path`` on ``net_file``; returns its facts."""
    slog = read_signal_log(log_path, scenario.signal_format, fps=scenario.fps)
    mapping = site_link_mapping(read_net(net_file), slog.movements, scenario, georef)
    text, facts = tls_additional_xml(slog, mapping, f"{scenario.name} recording log {Path(log_path).name}")
    Path(out_file).write_text(text, encoding="utf-8")
    return facts | {"log": str(log_path), "tls": mapping.tls_id}
