"""``citysim-twin info SITE|PATH``: summarise a site and any recording found.

SITE is a bundled site name (or a scenario .toml); its recording is ``--data DIR`` or the default
data (:func:`citysim_twin.recordings.resolve_recording`, else the bundled sample). PATH is a
CitySim folder or trajectory file; its site comes from ``--site`` or is inferred from the names
(``IntersectionA-01.csv``, ``University@Alafaya/Trajectories/...``).
"""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

log = logging.getLogger(__name__)


def register(sub) -> None:
    p = sub.add_parser("info", help="summarise a site and its recording (files, frames, scale, problems)")
    p.add_argument("target", metavar="SITE|PATH", help="site name, scenario .toml, CitySim folder or file")
    p.add_argument("--data", metavar="DIR", help="recording folder or file (default: the site's default data)")
    p.add_argument("--site", help="site of PATH when it cannot be inferred from the file names")
    p.add_argument("--json", action="store_true", help="machine-readable output (JSON)")
    p.add_argument("--strict", action="store_true", help="treat data warnings as errors")
    p.set_defaults(func=run)


def _squash(text: str) -> str:
    return re.sub(r"[^a-z0-9@]", "", text.lower())


def infer_site(path: Path):
    """The scenario whose folder/repo/paper names appear in ``path`` (file stem or parents)."""
    from citysim_twin.errors import UserInputError
    from citysim_twin.scenario import list_sites, load_scenario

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


def _site_of_file(path: Path):
    """The site of a recording path; when its name does not tell, a trajectory file's header
    errors (which need no site) are reported before asking for ``--site``."""
    from citysim_twin.errors import DataValidationError, UserInputError
    from citysim_twin.io.citysim import header_problems

    try:
        return infer_site(path.resolve())
    except UserInputError:
        if path.is_file():
            problems = header_problems(path)
            if problems:
                raise DataValidationError(problems) from None
        raise


def collect(scenario, data: Path | None, *, strict: bool = False) -> dict:
    """The info summary of a site and (when given) its recording, as a JSON-able dict."""
    from citysim_twin import tracks as tr
    from citysim_twin.errors import DataValidationError
    from citysim_twin.io.citysim import find_recording, read_tracks
    from citysim_twin.io.lanes import lane_polygons_cached
    from citysim_twin.io.signals import read_signal_log

    out: dict = {"site": scenario.describe()}
    out["site"]["lane_polygons"] = (
        len(lane_polygons_cached(scenario.lanes_path)) if scenario.lanes_path else 0
    )
    if data is None:
        out["recording"] = None
        return out
    signal_files: list[Path] = []
    if data.is_dir():
        recording = find_recording(data, scenario)
        signal_files = list(recording.signal_files)
    df, report = read_tracks(data, scenario, strict=strict)
    summary = tr.summary(df)
    rec = {
        "path": str(data),
        "synthetic": report.synthetic,
        "files": [f.describe() for f in report.files],
        **summary,
        "lanes_seen": sorted(int(v) for v in df["lane_id"].unique() if v >= 0),
        "fitted_ft_per_px": report.ft_per_px,
        "fitted_px_per_m": report.describe()["px_per_m"],
        "georeference": report.georef.describe(),
        "problems": [str(p) for p in report.problems],
        "signals": [],
    }
    problems = []
    for path in signal_files:
        try:
            sig = read_signal_log(path, scenario.signal_format, fps=scenario.fps)
            rec["signals"].append(sig.describe())
        except DataValidationError as exc:
            problems.extend(exc.problems)
    if problems:
        raise DataValidationError(problems)
    rec["signal_events"] = sum(s["events"] for s in rec["signals"])
    out["recording"] = rec
    return out


def _default_data(scenario) -> Path | None:
    try:
        from citysim_twin.recordings import resolve_recording
    except ImportError:
        sample = scenario.sample_dir
        return sample if sample is not None and sample.exists() else None
    return resolve_recording(scenario, None)


def run(args) -> int:
    from citysim_twin.console import echo
    from citysim_twin.errors import UserInputError
    from citysim_twin.scenario import load_scenario

    target = Path(args.target)
    if target.exists() and target.suffix != ".toml":
        scenario = load_scenario(args.site) if args.site else _site_of_file(target)
        data = target
        if args.data:
            raise UserInputError("give either a PATH or --data, not both")
    else:
        scenario = load_scenario(args.target)
        data = Path(args.data) if args.data else _default_data(scenario)
        if data is not None and not data.exists():
            raise UserInputError(f"{data}: recording folder or file not found (--data)")
    info = collect(scenario, data, strict=args.strict)
    if args.json:
        from citysim_twin.fileio import to_jsonable

        echo(json.dumps(to_jsonable(info), indent=2, sort_keys=True))
        return 0
    for line in format_info(info):
        echo(line)
    return 0


def format_info(info: dict) -> list[str]:
    """Human-readable lines of an info summary."""
    s = info["site"]
    g = s["georeference"]
    lines = [
        (f"site        {s['name']} ({s['paper_name']}, CitySim folder {s['repo_name']}), "
         f"{s['kind']}{', signalised' if s['signalized'] else ''}"),
        f"frame       {s['frame_size_px'][0]}x{s['frame_size_px'][1]} px at {s['fps']:g} fps; "
        + (f"scale {s['px_per_m']:g} px/m{' (published)' if s['px_per_m_known'] else ''}"
           if isinstance(s["px_per_m"], (int, float))
           else f"scale fitted from data (estimate {g['px_per_m']:.4g} px/m)"),
        f"lanes       {s['lane_polygons']} polygons ({s['lanes_file']})",
        (f"georef      {'APPROXIMATE ' if g['approximate'] else ''}origin {g['origin_lat']:.6f}, "
         f"{g['origin_lon']:.6f}; image +X bearing {g['image_x_bearing_deg']:.1f} deg"),
    ]
    rec = info.get("recording")
    if rec is None:
        lines.append("recording   no recording (give --data DIR)")
        return lines
    lines += [
        f"recording   {rec['path']}{'  [SYNTHETIC]' if rec['synthetic'] else ''}",
        f"files       {len(rec['files'])}: " + ", ".join(Path(f["path"]).name for f in rec["files"]),
        (f"tracks      {rec['rows']} rows, {rec['vehicles']} vehicles, {rec['frames']} frames, "
         f"{rec['duration_s']:.1f} s"),
        f"lanes seen  {len(rec['lanes_seen'])}: {rec['lanes_seen']}",
        f"signals     {rec['signal_events']} events in {len(rec['signals'])} file(s)",
    ]
    rg = rec["georeference"]
    if rec["fitted_px_per_m"]:
        fit = rg.get("pixel_scale_fit") or {}
        lines.append(f"scale fit   {rec['fitted_px_per_m']:.4f} px/m (max residual "
                     f"{fit.get('max_m', float('nan')) * 1000:.2f} mm)")
    if "wgs84_fit" in rg:
        w = rg["wgs84_fit"]
        lines.append(f"WGS84 fit   {w['points']} points, rms {w['rms_m']:.3f} m, "
                     f"max {w['max_m']:.3f} m")
    else:
        lines.append("WGS84 fit   none (no Lat/Lon columns): approximate georeference")
    for f in rec["files"]:
        agree = f["lane_agreement"]
        lines.append(f"  {Path(f['path']).name}: frames {f['first_frame']}-{f['last_frame']}, "
                     f"{f['vehicles']} vehicles, {f['rows_kept']}/{f['rows']} rows kept, "
                     f"{f['gaps']} gaps, laneId agreement "
                     f"{'n/a' if agree is None else f'{agree:.1%}'}")
    lines.append(f"problems    {len(rec['problems'])}")
    lines += [f"  {p}" for p in rec["problems"][:20]]
    if len(rec["problems"]) > 20:
        lines.append(f"  ... and {len(rec['problems']) - 20} more (see --json)")
    return lines
