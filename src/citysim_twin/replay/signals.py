"""The recording's own signal log as the replay's traffic-light programme (one per segment).

A built network carries the tlLogic of the site's bundled signal log; a recording has its own
log per trajectory file (``Signals/<Name>-NN-signal.csv``). Replaying "in sync" means replaying
*that* log, so each segment gets a static tlLogic written from its log with the build part's
link mapping and phase writer (:mod:`citysim_twin.network.tls`): phase 0 begins at
``start_frame / fps`` on the data clock. Without a log in the recording the network's programme
is used and the report says so.
"""

from __future__ import annotations

from pathlib import Path

from citysim_twin.io.signals.segments import SegmentLog, segment_signal_logs
from citysim_twin.network.netxml import read_net
from citysim_twin.network.tls import site_link_mapping, tls_additional_xml

__all__ = ["segment_signal_logs", "write_tls_for_log"]


def write_tls_for_log(net_file: str | Path, georef, scenario, segment_log: SegmentLog,
                      out_file: str | Path) -> dict:
    """Write the static tlLogic replaying a segment's log (already on the segment's clock:
    :func:`~citysim_twin.io.signals.segments.read_segment_logs`) on ``net_file``; returns its
    facts."""
    slog, name = segment_log.log, segment_log.path.name
    mapping = site_link_mapping(read_net(net_file), slog.movements, scenario, georef)
    text, facts = tls_additional_xml(slog, mapping, f"{scenario.name} recording log {name}")
    Path(out_file).write_text(text, encoding="utf-8")
    return facts | {"log": str(segment_log.path), "tls": mapping.tls_id,
                    "clock_shift_frames": segment_log.clock_shift_frames}
