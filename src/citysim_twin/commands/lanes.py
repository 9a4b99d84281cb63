"""``citysim-twin lanes``: lane tools; ``infer`` finds a site's lanes, junction areas and
movements from its trajectories alone (for sites without a lane file)."""

from __future__ import annotations

from pathlib import Path

from citysim_twin import pipeline
from citysim_twin.commands import options as opt
from citysim_twin.commands.options import echo_json
from citysim_twin.console import echo


def register(sub) -> None:
    p = sub.add_parser("lanes", help="lanes: infer a site's lanes and movements from its "
                       "trajectories",
                       description="Lane tools for a site.")
    actions = p.add_subparsers(dest="lanes_command", metavar="ACTION")
    actions.required = True
    q = actions.add_parser(
        "infer",
        help="lane centre-lines, polygons, junction areas and movements from the trajectories",
        description="Infer every travelled lane outside the junction areas (centre-line, "
        "polygon, direction, width, length, support) and the entry -> exit lane movements from "
        "the observed vehicles, and write <site>.lanes.npy (the CitySim polygon layout: every "
        "command accepts it as a lane file), <site>.lanes.geojson (WGS84), lanes.png, "
        "movements.csv (turning-movement counts per 15 min) and lanes_report.json into "
        "<out>/<site>/. When the site has a lane file the report compares the two.",
    )
    opt.add_site(q, help="site name, scenario .toml, or a CitySim recording folder (its site "
                 "is told by its name)", metavar="SITE|FOLDER")
    opt.add_data(q)
    opt.add_out(q)
    opt.add_json(q)
    opt.add_verbosity(q)
    opt.add_verbosity(p)
    q.set_defaults(func=run_infer)


def run_infer(args) -> int:
    job = pipeline.LanesInferJob(site=args.site, data=args.data, out=Path(args.out))
    result = pipeline.infer_site_lanes(job)
    rep = result.report
    if args.json:
        echo_json(rep)
        return 0
    tag = " (SYNTHETIC data)" if rep["synthetic"] else ""
    echo(f"{rep['site']}: {rep['lanes_inferred']} lane(s), {rep['junction_areas']} junction "
         f"area(s), {len(rep['movements'])} movement(s) inferred from {rep['source']}{tag} in "
         f"{rep['seconds']:.1f} s")
    if rep.get("lanes_matched_fraction") is not None:
        ref = rep["reference"]
        def m(key: str) -> str:  # None when no polygon was matched
            return "n/a" if rep.get(key) is None else f"{rep[key]:.2f} m"
        echo(f"  against {ref['lane_file']}: {rep['lanes_matched_fraction']:.1%} of "
             f"{ref['reference_polygons']} travelled polygons matched, centre-line offset mean "
             f"{m('offset_mean_m')} (p95 {m('offset_p95_m')}), width error "
             f"{m('width_error_mean_m')}, {ref['lanes_without_polygon']} inferred "
             "lane(s) without a polygon")
    for path in result.outputs.values():
        echo(f"wrote {path}")
    return 0
