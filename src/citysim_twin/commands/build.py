"""``citysim-twin build``: a site's SUMO network (OSM or reconstruction + lane refinement +
signal program), or a plain network for any OSM extract (``--osm FILE --name NAME``)."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser(
        "build",
        help="build a site's SUMO network (or any OSM extract's with --osm FILE --name NAME)",
        description="Build <out>/<site>/{<site>.net.xml, <site>.tls.add.xml, <site>.sumocfg, "
        "build_report.json, provenance.json}.",
    )
    p.add_argument("site", nargs="?", help="bundled site name or scenario .toml")
    p.add_argument("--osm", metavar="FILE",
                   help="use this OSM extract (.osm, .osm.gz, .osm.bz2) instead of the bundled one")
    p.add_argument("--name", help="network name for a plain build of --osm without a site")
    p.add_argument("--signal-log", metavar="CSV", help="signal timing CSV (default: the bundled one)")
    p.add_argument("--out", default="out", help="output folder (files go to <out>/<site>/)")
    p.add_argument("--json", action="store_true", help="print the build report as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    import json

    from citysim_twin.console import echo, progress_task
    from citysim_twin.errors import UserInputError
    from citysim_twin.network import build_osm_extract, build_site
    from citysim_twin.scenario import load_scenario

    if args.site is None:
        if not (args.osm and args.name):
            raise UserInputError("give a SITE, or --osm FILE --name NAME for a plain network")
        with progress_task(f"building {args.name} from {args.osm}", None):
            report = build_osm_extract(args.osm, args.name, Path(args.out) / args.name)
        folder = Path(args.out) / args.name
    else:
        if args.name:
            raise UserInputError("--name is only for plain builds (--osm FILE --name NAME, no SITE)")
        scenario = load_scenario(args.site)
        folder = Path(args.out) / scenario.name
        with progress_task(f"building {scenario.name}", None):
            built = build_site(scenario, folder, osm=args.osm, signal_log=args.signal_log)
        report = built.report
    if args.json:
        echo(json.dumps(report, indent=2, sort_keys=True))
        return 0
    echo(f"built {folder}")
    keys = ("edges", "junctions", "tls", "lanes_matched_fraction", "lane_offset_mean_m_before",
            "lane_offset_mean_m", "lane_offset_p95_m", "width_error_mean_m",
            "signal_mismatch_steps", "seconds")
    for key in keys:
        if key in report:
            value = report[key]
            echo(f"  {key:<28}{value:.3f}" if isinstance(value, float) else f"  {key:<28}{value}")
    return 0
