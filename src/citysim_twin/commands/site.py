"""``citysim-twin site init FOLDER --name NAME``: a scenario file for a site the package does not
ship, decided from the recording (frame, fps, scale, georeference, patterns, kind, lanes,
signals). The job: :func:`citysim_twin.pipeline.site_init`."""

from __future__ import annotations

import argparse

from citysim_twin import pipeline
from citysim_twin.commands import options as opt
from citysim_twin.commands.options import echo_json
from citysim_twin.console import echo


def register(sub) -> None:
    p = sub.add_parser("site", help="describe a new site: write its scenario .toml from its data",
                       description="Tools for sites the package does not ship.")
    actions = p.add_subparsers(dest="site_command", metavar="ACTION")
    actions.required = True
    q = actions.add_parser(
        "init",
        help="write NAME.toml for a recording folder (CitySim format), every key from the data",
        description="Write NAME.toml (in --out, default the current folder) for the CitySim-"
        "format recording in FOLDER: frame size, fps, pixel scale, georeference (from Lat/Lon, "
        "or --origin/--bearing), file patterns, kind, lanes source and signal mapping, each "
        "with a comment saying how it was decided. What cannot be decided is reported. The "
        "file then works as the SITE of every command (citysim-twin info NAME.toml).",
    )
    q.add_argument("folder", metavar="FOLDER", help="the recording: CitySim folder (with "
                   "Trajectories/) or the folder of the trajectory files")
    q.add_argument("--name", required=True, help="site name (NAME.toml, <out>/<name>/ folders)")
    q.add_argument("--osm", metavar="FILE", help="OSM extract of the site ([build] osm)")
    q.add_argument("--lanes", metavar="NPY", help="CitySim lane polygon file of the site "
                   "(default: lanes inferred from the tracks)")
    q.add_argument("--signals", metavar="CSV", help="signal log (default: a *signal*.csv in "
                   "FOLDER, if any)")
    q.add_argument("--origin", metavar="LAT,LON", type=_latlon,
                   help="position of the frame centre [deg] when the data has no Lat/Lon")
    q.add_argument("--bearing", metavar="DEG", type=float,
                   help="compass bearing of image +X [deg] (with --origin; default 0 = north)")
    q.add_argument("--force", action="store_true", help="overwrite an existing NAME.toml")
    opt.add_out(q, default=".", help="folder of NAME.toml (default: the current folder)")
    opt.add_json(q)
    opt.add_verbosity(q)
    q.set_defaults(func=run)


def _latlon(text: str) -> tuple[float, float]:
    try:
        lat, lon = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LAT,LON in degrees, got {text!r}") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise argparse.ArgumentTypeError(f"{text!r}: latitude or longitude out of range")
    return lat, lon


def run(args) -> int:
    job = pipeline.SiteInitJob(folder=args.folder, name=args.name, osm=args.osm, lanes=args.lanes,
                               signals=args.signals, out=args.out, origin=args.origin,
                               bearing_deg=args.bearing, force=args.force)
    report = pipeline.site_init(job).report
    if args.json:
        echo_json(report)
        return 0
    for line in format_report(report):
        echo(line)
    return 0


def format_report(r: dict) -> list[str]:
    """Human-readable lines of a site init report."""
    g = r["georeference"]
    res = g.get("residual_m")
    lines = [
        f"wrote       {r['scenario']}",
        f"recording   {len(r['files'])} file(s), {r['rows']} rows, {r['vehicles']} vehicles",
        f"kind        {r['kind']} ({r['kind_evidence'].get('reason', '')})",
        f"scale       {r['scale']['px_per_m']:.4f} px/m",
        f"georef      {g['origin_lat']:.6f}, {g['origin_lon']:.6f}, image +X bearing "
        f"{g['image_x_bearing_deg']:.2f} deg ({g['source']})"
        + (f"; residual rms {res['rms_m']:.3f} m, max {res['max_m']:.3f} m" if res else ""),
        f"lanes       {r['lanes_source']}",
    ]
    if r.get("signals"):
        s = r["signals"]
        lines.append(f"signals     {s['file']} ({s['format']}, "
                     + (f"{s['events']} events)" if s.get("read") else "NOT read)"))
    lines.append(f"undecided   {len(r['undecided'])}")
    lines += [f"  {u['key']}: {u['why']}" for u in r["undecided"]]
    return lines
