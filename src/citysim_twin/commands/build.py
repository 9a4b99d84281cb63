"""``citysim-twin build``: a site's SUMO network (OSM or reconstruction + lane refinement +
signal program), or one laid from the recording's lanes and movements (``--from-tracks``), or a
plain network for any OSM extract (``--osm FILE --name NAME``)."""

from __future__ import annotations

from pathlib import Path

from citysim_twin import pipeline
from citysim_twin.commands import options as opt
from citysim_twin.commands.options import echo_json
from citysim_twin.console import echo, progress_task
from citysim_twin.pipeline.build import SIGNAL_FORMAT_NAMES, georef_summary

SUMMARY_KEYS = ("edges", "junctions", "tls", "lanes_matched_fraction", "lane_offset_mean_m_before",
                "lane_offset_mean_m", "lane_offset_p95_m", "width_error_mean_m",
                "signal_mismatch_steps", "osm_signals_controlled_fraction", "tls_programs",
                "driving_side", "seconds")


def register(sub) -> None:
    p = sub.add_parser(
        "build",
        help="build a site's SUMO network (or any OSM extract's with --osm FILE --name NAME)",
        description="Build <out>/<site>/{<site>.net.xml, <site>.tls.add.xml, <site>.sumocfg, "
        "build_report.json, provenance.json}.",
    )
    opt.add_site(p, help="bundled site name or scenario .toml", nargs="?")
    p.add_argument("--osm", metavar="FILE",
                   help="use this OSM extract (.osm, .osm.gz, .osm.bz2) instead of the bundled one")
    p.add_argument("--name", help="network name for a plain build of --osm without a site")
    p.add_argument("--signal-log", metavar="CSV",
                   help="signal timing file (default: the bundled one): CitySim CSV, ATSPM event "
                   "log (.csv/.parquet), state-change log, SUMO tlLogic .xml or UTDF plan")
    p.add_argument("--signal-format", metavar="NAME", choices=SIGNAL_FORMAT_NAMES,
                   help=f"format of --signal-log ({', '.join(SIGNAL_FORMAT_NAMES)}; default: "
                   "recognised from the file)")
    side = p.add_mutually_exclusive_group()
    side.add_argument("--lefthand", dest="driving_side", action="store_const", const="left",
                      help="left-hand traffic (default: from the map's location)")
    side.add_argument("--righthand", dest="driving_side", action="store_const", const="right",
                      help="right-hand traffic (default: from the map's location)")
    p.add_argument("--from-tracks", action="store_true",
                   help="lay the network from the recording's lanes (the site's lane file, else "
                   "inferred from the tracks) and its observed movements, without OSM (with "
                   "--osm: those lanes refine the extract)")
    opt.add_data(p, help="build in the georeference fitted to this CitySim recording, when it "
                 "differs from the scenario's estimate; with --from-tracks: the recording the "
                 "network is laid from, default the site's synthetic sample")
    opt.add_out(p)
    opt.add_json(p, help="print the build report as JSON")
    opt.add_verbosity(p)
    p.set_defaults(func=run)


def run(args) -> int:
    job = pipeline.BuildJob(site=args.site, out=Path(args.out), osm=args.osm, name=args.name,
                            signal_log=args.signal_log, data=args.data,
                            signal_format=args.signal_format, driving_side=args.driving_side,
                            from_tracks=args.from_tracks)
    result = pipeline.build(job, progress_task)
    report = result.report
    if args.json:
        echo_json(report)
        return 0
    echo(f"built {result.folder}")
    for key in SUMMARY_KEYS:
        if key in report:
            value = report[key]
            echo(f"  {key:<33}{value:.3f}" if isinstance(value, float) else f"  {key:<33}{value}")
    georef = georef_summary(report)
    if georef is not None:
        echo(f"  {'georeference':<33}{georef}")
    notes = report.get("signal_input", {}).get("notes", {})
    if "programme_from" in notes:  # build --data: which log programmes the lights
        echo(f"  {'traffic lights':<33}{notes['programme_from']}: {notes['how']}")
    if "movement_connections" in report:
        moves = report["movement_connections"]
        echo(f"  {'lanes_source':<33}{report.get('lanes_source')}")
        echo(f"  {'movements connected':<33}{moves['made']} of {moves['observed']} "
             f"({moves['vehicles_made']} of {moves['vehicles_observed']} vehicles)")
    return 0
