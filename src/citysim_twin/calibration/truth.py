"""Ground truth of SYNTHETIC recordings (``ground_truth.json`` written by ``synthesize``).

Maps each simulated vehicle to the canonical vehicle it became when read (via ``appears_in``:
trajectory file + ``carId``, and the reader's file → segment order; matched by (segment,
``carId``), so every piece of a vehicle the reader cut at a gap gets it), giving the true vehicle
class and IDM parameters, and the class distributions the parameters were drawn from.
Real CitySim recordings have no such file: :func:`load_truth` returns ``None``.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

from citysim_twin.tracks import make_track_id, vehicle_of

log = logging.getLogger(__name__)

COMPARED = ("tau", "minGap", "accel", "decel")
"""IDM attributes compared with the truth (the desired speed is speedFactor × lane limit in the
synthesizer, not one number per vehicle, so it is not compared)."""


class ByVehicle(dict):
    """A dict keyed by vehicle (``segment·10⁷ + carId``) read with any track id of the vehicle:
    every piece of a vehicle cut at a gap (:func:`~citysim_twin.tracks.vehicle_of`) gets its
    truth."""

    def __getitem__(self, track_id):
        return super().__getitem__(int(vehicle_of(track_id)))

    def __contains__(self, track_id) -> bool:
        return super().__contains__(int(vehicle_of(track_id)))

    def get(self, track_id, default=None):
        return super().get(int(vehicle_of(track_id)), default)


@dataclass(frozen=True)
class Truth:
    """True class and IDM attributes per vehicle (:class:`ByVehicle`: read with any of its
    track ids), and the generating class distributions."""

    vehicle_class: dict[int, str]
    idm: dict[int, dict[str, float]]
    class_means: dict[str, dict[str, float]]


def _stem(name: str) -> str:
    base = Path(name).name
    for ext in (".csv.gz", ".csv", ".parquet"):
        if base.endswith(ext):
            return base[: -len(ext)]
    return base


def load_truth(recording: Path, segment_files: dict[int, str]) -> Truth | None:
    """The truth of ``recording`` (a folder) or ``None``.

    ``segment_files`` maps the reader's segment index to its trajectory file path.
    """
    path = Path(recording) / "ground_truth.json"
    if not Path(recording).is_dir() or not path.is_file():
        return None
    data = json.loads(path.read_text(encoding="utf-8"))
    seg_of_stem = {_stem(f): seg for seg, f in segment_files.items()}
    classes: dict[int, str] = ByVehicle()
    idm: dict[int, dict[str, float]] = ByVehicle()
    for rec in data.get("vehicles", {}).values():
        for app in rec.get("appears_in", []):
            seg = seg_of_stem.get(_stem(app["file"]))
            if seg is None:
                continue
            tid = int(make_track_id(seg, int(app["carId"])))
            classes[tid] = str(rec["type"])
            idm[tid] = {k: float(v) for k, v in rec.get("idm", {}).items()}
    means = {}
    for cls, dists in data.get("distributions", {}).get("idm", {}).items():
        means[cls] = {k: float(v[0] if isinstance(v, list) else v) for k, v in dists.items()}
    log.info("ground truth: %d vehicles of %s", len(classes), path)
    return Truth(classes, idm, means)
