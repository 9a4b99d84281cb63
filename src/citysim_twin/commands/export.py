"""``citysim-twin export SITE``: georeferenced 3D base map (USD, OpenDRIVE, glTF) of a network."""

from __future__ import annotations

from pathlib import Path

from citysim_twin import pipeline
from citysim_twin.commands import options as opt
from citysim_twin.commands.options import echo_json
from citysim_twin.console import echo
from citysim_twin.pipeline.export import FORMAT_CHOICES


def register(sub) -> None:
    p = sub.add_parser(
        "export",
        help="3D base map of a site's network: USD (+ OpenDRIVE, glTF, animated traffic)",
        description=(
            "Write out/<site>/<site>.usdc (georeferenced, Z up, metres, local tmerc frame), "
            "<site>.xodr (netconvert OpenDRIVE), <site>.glb (glTF) and export_report.json. "
            "The network is built (or reused from the cache) unless --network/--net is given."
        ),
    )
    opt.add_site(p, help="bundled site name, scenario .toml, or the NAME of a plain `build --osm "
                 "FILE --name NAME` in --out (with --network: any name)")
    opt.add_out(p, help="output folder (files go to OUT/<site>/)")
    p.add_argument(
        "--format", action="append", choices=FORMAT_CHOICES, dest="formats",
        help="output format; repeat for several (default: all = usd, xodr, gltf; "
        "usda = USD as text; the USD base map is always written)",
    )
    p.add_argument("--tracks", metavar="FILE",
                   help="animate these tracks (CitySim file/folder, or 'sample' for the bundled "
                   "sample recording) into <site>_traffic.usdc")
    opt.add_network(p, help="export this .net.xml or `citysim-twin build` folder instead of the "
                    "site's build (in the net's own projection and offset)", metavar="NET|DIR")
    p.add_argument("--osm", metavar="FILE", help="OSM extract with building footprints to extrude "
                   "(default: the extract the network was built from, if any)")
    p.add_argument("--tile-size", type=float, default=None, metavar="M",
                   help="tile edge [m] for large maps (default 500)")
    p.add_argument("--tile-threshold", type=int, default=None, metavar="TRIANGLES",
                   help="split into payload tiles above this many triangles (default 50000)")
    p.add_argument("--no-validate", action="store_true", help="skip the USD validation pass")
    opt.add_json(p)
    opt.add_verbosity(p)
    p.set_defaults(func=run)


def run(args) -> int:
    job = pipeline.ExportJob(
        site=args.site, out=Path(args.out), formats=tuple(args.formats or ["all"]),
        tracks=args.tracks, network=args.network, osm=args.osm, tile_size=args.tile_size,
        tile_threshold=args.tile_threshold, validate=not args.no_validate,
    )
    result = pipeline.export(job)
    if args.json:
        echo_json(result.report)
    else:
        for kind, paths in (result.files or {}).items():
            if kind == "tiles":
                if paths:
                    echo(f"{'tiles':<8}{len(paths)} payload files in {paths[0].parent}")
                continue
            for p in paths:
                echo(f"{kind:<8}{p}")
        r = result.report
        echo(f"{r['meshes']} meshes, {r['triangles']} triangles, {r['bytes']} bytes, "
             f"{r['seconds']} s, {r['validation_errors']} validation errors")
    return 1 if result.validation_failed else 0
