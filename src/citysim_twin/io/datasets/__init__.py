"""Readers of other drone / video trajectory datasets into the canonical tracks (no SUMO).

One module per format, one registry (:data:`FORMATS`): INTERACTION (:mod:`.interaction`), the
levelX family highD / inD / rounD / exiD (:mod:`.levelx`), SinD (:mod:`.sind`), NGSIM
(:mod:`.ngsim`), and their maps (Lanelet2: :mod:`.lanelet2`; highD lane markings: in the
recording). :func:`read_dataset` picks the reader from the files (:func:`.detect.detect_format`)
or by name. Every reader returns a :class:`DatasetRecording` in the dataset's local metric
frame with a ``vclass`` column; :mod:`citysim_twin.pipeline.datasets` turns it into a site.
Conventions per dataset: ``docs/datasets.md``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from citysim_twin.errors import UserInputError, display_path
from citysim_twin.io.datasets.checks import check_tracks
from citysim_twin.io.datasets.common import (
    PEDESTRIAN_SIZE_M,
    DatasetRecording,
    LaneStrip,
    LocalGeoref,
)
from citysim_twin.io.datasets.detect import detect_format
from citysim_twin.io.datasets.interaction import read_interaction
from citysim_twin.io.datasets.lanelet2 import Lanelet, read_lanelet2
from citysim_twin.io.datasets.levelx import read_levelx
from citysim_twin.io.datasets.ngsim import read_ngsim
from citysim_twin.io.datasets.sind import read_sind

Reader = Callable[..., DatasetRecording]
"""``reader(path, recording=None)``: one recording of a file or folder."""


def _levelx(variant: str) -> Reader:
    def read(path: Path, recording: str | None = None) -> DatasetRecording:
        return read_levelx(path, variant=variant, recording=recording)
    return read


def _sind(path: Path, recording: str | None = None) -> DatasetRecording:
    return read_sind(path, recording=recording)


def _ngsim(path: Path, recording: str | None = None) -> DatasetRecording:
    return read_ngsim(path, location=recording)


FORMATS: dict[str, Reader] = {
    "interaction": read_interaction,
    "highd": _levelx("highd"),
    "ind": _levelx("ind"),
    "round": _levelx("round"),
    "exid": _levelx("exid"),
    "unid": _levelx("unid"),
    "sind": _sind,
    "ngsim": _ngsim,
}
"""Format name (``--format NAME``) → reader of one recording (file or folder)."""
RECORDING_HELP = ("levelX: the recording number of a data/ folder (NN of NN_tracks.csv); "
                  "INTERACTION: NNN of vehicle_tracks_NNN.csv, or the case_id of a prediction "
                  "file; SinD: the recording folder's name; NGSIM: the Location")
"""What ``recording`` selects in each format."""


def read_dataset(path: str | Path, fmt: str | None = None, recording: str | None = None
                 ) -> DatasetRecording:
    """Read one recording of a dataset; ``fmt`` (a :data:`FORMATS` name) or detected;
    ``recording`` picks one of several (:data:`RECORDING_HELP`)."""
    path = Path(path)
    if not path.exists():
        raise UserInputError(f"{display_path(path)}: recording folder or file not found")
    if fmt is None:
        fmt = detect_format(path)
        if fmt is None:
            raise UserInputError(f"{display_path(path)}: not a recording of a known dataset "
                                 f"({', '.join(FORMATS)}); give --format NAME")
    fmt = fmt.lower()
    if fmt not in FORMATS:
        raise UserInputError(f"--format {fmt}: unknown dataset format (known: "
                             f"{', '.join(FORMATS)})")
    rec = FORMATS[fmt](path, recording=recording)
    check_tracks(display_path(rec.files[0] if rec.files else path), rec.tracks)
    return rec


__all__ = [
    "FORMATS", "PEDESTRIAN_SIZE_M", "RECORDING_HELP", "DatasetRecording", "LaneStrip", "Lanelet",
    "LocalGeoref", "detect_format", "read_dataset", "read_lanelet2",
]
