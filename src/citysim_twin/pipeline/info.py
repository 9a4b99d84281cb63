"""The ``info`` and ``sites`` jobs: what a site is and what a recording holds (no SUMO run).

``info`` takes a SITE (name or .toml) with its recording (``data`` or the site's default data,
:func:`citysim_twin.pipeline.recordings.resolve_recording`), or a PATH (CitySim folder or
trajectory file) whose site is given or inferred from the names (``IntersectionA-01.csv``,
``University@Alafaya/Trajectories/...``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from citysim_twin import tracks as tr
from citysim_twin.errors import DataValidationError, UserInputError
from citysim_twin.io.citysim import find_recording, header_problems, read_tracks
from citysim_twin.io.lanes import site_lane_polygons
from citysim_twin.io.signals import read_signal_log
from citysim_twin.io.signals.segments import SegmentLog, read_segment_logs
from citysim_twin.pipeline.common import JobResult, load_site
from citysim_twin.pipeline.datasets import dataset_source, in_user_terms, is_dataset_reference
from citysim_twin.pipeline.georef import georef_source
from citysim_twin.pipeline.lane_check import check_lane_polygons
from citysim_twin.pipeline.recording_stats import recording_stats
from citysim_twin.pipeline.recordings import resolve_recording
from citysim_twin.scenario import Scenario, list_sites, load_scenario


@dataclass(frozen=True)
class InfoJob:
    """``target``: site name, scenario .toml, CitySim folder or file; ``data``: the recording of
    a site target; ``site``: the site of a PATH target; ``strict``: data warnings are errors."""

    target: str
    data: str | Path | None = None
    site: str | None = None
    strict: bool = False


def info(job: InfoJob) -> JobResult:
    """The summary of a site and its recording (``report``; see :func:`collect`)."""
    target = Path(job.target)
    data: Path | None
    if target.exists() and target.suffix != ".toml" and not is_dataset_reference(job.target):
        scenario = load_site(job.site) if job.site else site_of_file(target)
        data = target
        if job.data:
            raise UserInputError("give either a PATH or --data, not both")
    else:
        scenario = load_site(job.target)
        if job.data:
            data = Path(job.data)
        elif scenario.recording_dir is not None:
            data = scenario.recording_dir
        else:
            data = resolve_recording(scenario, None)
        if data is not None and not data.exists():
            raise UserInputError(f"{data}: recording folder or file not found "
                                 f"({'--data' if job.data else '[data] recording of ' + str(scenario.path)})")
    try:
        report = collect(scenario, data, strict=job.strict)
    except UserInputError as exc:  # a dataset site's converted copy: named by the user's input
        raise in_user_terms(exc, scenario) from None
    if report.get("recording") and data is not None and scenario.recording_dir is not None \
            and data.resolve() == scenario.recording_dir.resolve():
        source = dataset_source(scenario)
        report["recording"]["source"] = None if source is None else str(source)
    return JobResult(report)


@dataclass
class SitesResult(JobResult):
    """``report = {"sites": [Scenario.describe(), ...]}``; ``scenarios`` the loaded sites."""

    scenarios: list[Scenario] = field(default_factory=list)


def sites() -> SitesResult:
    """Every site with a scenario file: those with bundled data (``"data": "bundled"``) and those
    that need the user's recording (``"data": "user"``, ``requires_data``)."""
    scenarios = [load_scenario(name) for name in list_sites()]
    return SitesResult({"sites": [s.describe() for s in scenarios]}, scenarios=scenarios)


def _squash(text: str) -> str:
    return re.sub(r"[^a-z0-9@]", "", text.lower())


def infer_site(path: Path) -> Scenario:
    """The scenario whose folder/repo/paper names appear in ``path`` (file stem or parents)."""
    parts = [_squash(re.sub(r"-\d\d.*$", "", path.name))] + [_squash(p.name) for p in path.parents]
    scenarios = [load_scenario(name) for name in list_sites()]
    for part in parts:
        for s in scenarios:
            names = {s.name, s.repo_name, s.paper_name, *s.folder_names}
            if part and part in {_squash(n) for n in names if n}:
                return s
    raise UserInputError(
        f"{path}: cannot tell which site this recording is from its name; give --site "
        f"(one of {', '.join(list_sites())})"
    )


def site_of_file(path: Path) -> Scenario:
    """The site of a recording path; when its name does not tell, a trajectory file's header
    errors (which need no site) are reported before asking for ``--site``."""
    try:
        return infer_site(path.resolve())
    except UserInputError:
        if path.is_file():
            problems = header_problems(path)
            if problems:
                raise DataValidationError(problems) from None
        raise


def collect(scenario: Scenario, data: Path | None, *, strict: bool = False) -> dict:
    """The info summary of a site and (when given) its recording, as a JSON-able dict.

    ``recording["stats"]``: :func:`~citysim_twin.pipeline.recording_stats.recording_stats`;
    ``recording["lane_check"]``: :func:`~citysim_twin.pipeline.lane_check.check_lane_polygons`
    (``strict``: a failed check stops with exit 2). Keys: ``docs/sites.md``.
    """
    out: dict = {"site": scenario.describe()}
    out["site"]["lane_polygons"] = (
        len(site_lane_polygons(scenario)) if scenario.lanes_path else 0
    )
    if data is None:
        out["recording"] = None
        return out
    signal_files: list[Path] = []
    recording = None
    if data.is_dir():
        recording = find_recording(data, scenario)
        signal_files = list(recording.signal_files)
    elif data.parent.is_dir():  # one file of a recording folder: its own segment's log
        try:
            own = find_recording(data.parent, scenario).signal_for(data)
        except UserInputError:
            own = None
        signal_files = [own] if own is not None else []
    if not signal_files and scenario.build.signal_log:  # the site's log, outside the folder
        site_log = scenario.resolve(scenario.build.signal_log)
        if site_log.is_file() and site_log.suffix == ".csv":
            signal_files = [site_log]
    df, report = read_tracks(data, scenario, strict=strict)
    lane_check = check_lane_polygons(scenario, df, report, strict=strict)
    summary = tr.summary(df)
    rec = {
        "path": str(data),
        "synthetic": report.synthetic,
        "files": [f.describe() for f in report.files],
        **summary,
        "lanes_seen": sorted(int(v) for v in df["lane_id"].unique() if v >= 0),
        "lanes_source": scenario.lanes_source,
        "lane_check": lane_check,
        "fitted_ft_per_px": report.ft_per_px,
        "fitted_px_per_m": report.describe()["px_per_m"],
        "georeference": report.georef.describe() | {"source": georef_source(report)},
        "problems": [str(p) for p in report.problems],
        "signals": [],
    }
    problems = []
    logs = {s.path: s for s in read_segment_logs(data, scenario, df)  # on their segments' clocks
            if s is not None}
    for path in signal_files:
        try:
            if path not in logs:  # no segment's: as written
                logs[path] = SegmentLog(-1, path, read_signal_log(path, scenario.signal_format,
                                                                  fps=scenario.fps))
            described = logs[path].describe()
            rec["signals"].append(described if described["segment"] >= 0 else
                                  logs[path].log.describe())
        except DataValidationError as exc:
            problems.extend(exc.problems)
    if problems:
        raise DataValidationError(problems)
    rec["signal_events"] = sum(s["events"] for s in rec["signals"])
    spans = None
    if recording is not None and (logs or scenario.signalized):
        spans = {}
        for seg, traj in enumerate(recording.trajectory_files):
            sig_path = (recording.signal_for(traj) if recording.signal_files
                        else signal_files[0] if len(signal_files) == 1 else None)
            log_ = logs[sig_path].log if sig_path in logs else None
            if sig_path is not None and log_ is not None and len(log_):
                spans[seg] = [(sig_path.name, float(log_.start_frame.min()),
                               float(log_.end_frame.max()))]
    rec["stats"] = recording_stats(df, report.georef, scenario.fps, spans)
    out["recording"] = rec
    return out


