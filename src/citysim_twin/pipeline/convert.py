"""The ``convert`` job: any recording written back as a CitySim-format folder or a SUMO FCD file.

The source is a recording of another dataset (a folder or file, format detected or named, see
:mod:`citysim_twin.pipeline.datasets`) or a site (name or ``.toml``, with ``data`` its
recording). Outputs in ``<out>/<name>/`` (one :class:`~citysim_twin.fileio.OutputSet`, the
report last):

* ``--to citysim``: ``Trajectories/<name>-NN.csv`` in the official 48 columns (pixels of the
  site's frame — for a dataset, the pseudo frame at 10 px/m — feet, WGS84, mph, compass heading,
  laneId by the official rule), ``<name>Lanes.npy`` (the lane polygons), ``<name>.toml`` (the
  site reading that folder: every command works on it) and ``convert_report.json``;
* ``--to fcd``: ``<name>.fcd.xml`` (:mod:`citysim_twin.io.fcd_writer`; coordinates in the
  site's local transverse Mercator, netOffset 0 — add a net's ``netOffset`` to overlay it) and
  ``convert_report.json``.

CitySim files carry no class column: the classes (``vclass``) survive in the FCD ``type``, in
``convert_report.json`` (per-class counts) and in the dataset site's canonical Parquet.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from citysim_twin import tracks as tr
from citysim_twin.errors import UserInputError
from citysim_twin.fileio import OutputSet, write_json
from citysim_twin.io.citysim_writer import write_citysim_folder
from citysim_twin.io.fcd_writer import write_fcd
from citysim_twin.io.lanes import site_lane_polygons
from citysim_twin.pipeline.common import JobResult, load_site, site_folder
from citysim_twin.pipeline.datasets import dataset_site, is_dataset_reference, site_tracks, to_toml
from citysim_twin.pipeline.georef import read_recording
from citysim_twin.scenario import Scenario

TARGETS = ("citysim", "fcd")
REPORT = "convert_report.json"


@dataclass(frozen=True)
class ConvertJob:
    """``source``: a dataset recording (folder/file, ``FORMAT:PATH``) or a site; ``to``:
    ``citysim`` or ``fcd``; ``fmt``: the dataset format (default: detected); ``data``: the
    recording of a site source; outputs in ``out/<name>/``."""

    source: str
    to: str
    out: Path = Path("out")
    fmt: str | None = None
    data: str | Path | None = None


def convert(job: ConvertJob) -> JobResult:
    """Write the recording of ``job.source`` in the ``job.to`` format (see the module)."""
    if job.to not in TARGETS:
        raise UserInputError(f"--to {job.to}: one of {', '.join(TARGETS)}")
    if job.fmt is not None or is_dataset_reference(job.source):
        ds = dataset_site(job.source, job.fmt)
        scenario, tracks = ds.scenario, site_tracks(ds)
        origin = {"dataset": ds.info.get("format"), "site_folder": str(ds.folder)}
    else:
        scenario = load_site(job.source)
        rec = read_recording(scenario, job.data)
        tracks = rec.tracks
        origin = {"recording": str(rec.path)}
    name = scenario.name
    out_dir = site_folder(job.out, name)
    polygons = site_lane_polygons(scenario) if scenario.lanes_path is not None else None
    report: dict = {"site": name, "to": job.to, **origin, **tr.summary(tracks),
                    "fps": scenario.fps, "georeference": scenario.georef.describe()}
    if "vclass" in tracks.columns:
        per = tracks.groupby("track_id", sort=False)["vclass"].first().astype(str)
        report["classes"] = {str(k): int(v) for k, v in per.value_counts().sort_index().items()}
    with OutputSet(out_dir, "convert", last=[REPORT]) as outputs:
        staged = []
        if job.to == "citysim":
            staged += write_citysim_folder(outputs.path, tracks, scenario.georef, polygons, name)
            raw = {k: dict(v) for k, v in scenario.raw.items() if isinstance(v, dict)}
            raw.setdefault("data", {})
            raw["data"].update({"trajectory_patterns": ["*-[0-9][0-9].csv"], "recording": "."})
            raw["data"].pop("sample", None)
            raw["frame"] = dict(raw.get("frame", {})) | {"fps": float(scenario.fps)}
            if scenario.lanes_path is not None:
                lanes = outputs.path / f"{name}Lanes.npy"
                shutil.copyfile(scenario.lanes_path, lanes)
                raw["lanes"] = dict(raw.get("lanes", {})) | {"file": lanes.name}
                staged.append(lanes)
            if not _osm_alongside(scenario):
                raw.get("build", {}).pop("osm", None)
            else:
                osm = scenario.resolve(scenario.raw["build"]["osm"])
                shutil.copyfile(osm, outputs.path / osm.name)
                staged.append(outputs.path / osm.name)
            toml = outputs.path / f"{name}.toml"
            toml.write_text(f"# {name}: written by citysim-twin convert --to citysim\n"
                            + to_toml(raw), encoding="utf-8")
            staged.append(toml)
        else:
            staged.append(write_fcd(outputs.path / f"{name}.fcd.xml", tracks, scenario.georef))
        report["files"] = [str(p.relative_to(outputs.path)) for p in staged]
        staged.append(write_json(outputs.path / REPORT, report))
    return JobResult(report, {p.name: outputs.final(p) for p in staged})


def _osm_alongside(scenario: Scenario) -> bool:
    """The scenario's ``[build] osm`` names an existing file (copied with the site)."""
    osm = scenario.section("build").get("osm")
    return isinstance(osm, str) and scenario.resolve(osm).is_file()
