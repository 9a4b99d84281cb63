"""Which dataset a file or folder is, from its file names and headers (nothing is parsed).

:func:`detect_format` answers ``interaction``, ``highd``, ``ind``, ``round``, ``exid``, ``unid``,
``sind``,
``ngsim`` or None (not one of these — e.g. a CitySim folder, which the CitySim reader takes).
"""

from __future__ import annotations

from pathlib import Path

from citysim_twin.io.datasets.common import header_of
from citysim_twin.io.datasets.interaction import is_case_file, scenario_folders
from citysim_twin.io.datasets.levelx import recordings_in, variant_of
from citysim_twin.io.datasets.ngsim import is_text_export
from citysim_twin.io.datasets.sind import recording_folders

NGSIM_KEYS = {"Vehicle_ID", "Frame_ID", "Local_X", "Local_Y"}
INTERACTION_KEYS = {"track_id", "frame_id", "timestamp_ms", "agent_type", "psi_rad"}
SIND_KEYS = {"track_id", "frame_id", "timestamp_ms", "agent_type", "yaw_rad"}


def _file_format(p: Path) -> str | None:
    name = p.name
    if name.startswith("._"):
        return None
    if name.lower().endswith(".txt"):
        return "ngsim" if is_text_export(p) else None
    if not name.lower().endswith(".csv"):
        return None
    if name.endswith("_tracks.csv") and name[:-len("_tracks.csv")].isdigit():
        return variant_of(p)
    header = set(header_of(p))
    if name.startswith("vehicle_tracks_") and INTERACTION_KEYS <= header:
        return "interaction"
    if is_case_file(p):
        return "interaction"
    if name == "Veh_smoothed_tracks.csv" and SIND_KEYS <= header:
        return "sind"
    if {k.lower() for k in NGSIM_KEYS} <= {h.lower() for h in header}:
        return "ngsim"
    return None


def detect_format(path: str | Path) -> str | None:
    """The dataset format of ``path`` (a recording file or folder), or None."""
    p = Path(path)
    if p.is_file():
        return _file_format(p)
    if not p.is_dir():
        return None
    if (p / "Veh_smoothed_tracks.csv").is_file():
        return _file_format(p / "Veh_smoothed_tracks.csv")
    levelx = recordings_in(p) or recordings_in(p / "data")
    if levelx:
        return variant_of(levelx[0][1])
    vehicle = sorted(p.glob("vehicle_tracks_*.csv")) or [
        next(q.glob("vehicle_tracks_*.csv")) for q in scenario_folders(p)[:1]]
    if vehicle:  # a scenario folder, or the release root / recorded_trackfiles/ above them
        return _file_format(vehicle[0])
    csvs = [q for q in sorted(p.glob("*.csv")) if not q.name.startswith("._")]
    if len(csvs) == 1 or (csvs and all(is_case_file(q) for q in csvs)):
        return _file_format(csvs[0])
    texts = [q for q in sorted(p.glob("*.txt")) if is_text_export(q)]
    if not csvs and len(texts) == 1:
        return "ngsim"
    below = recording_folders(p)  # SinD's Data/ or Data/<city>/ folder
    if below:
        return _file_format(below[0] / "Veh_smoothed_tracks.csv")
    return None
