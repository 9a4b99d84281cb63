"""``citysim-twin export SITE``: georeferenced 3D base map (USD, OpenDRIVE, glTF) of a network."""

from __future__ import annotations

import json
from pathlib import Path

FORMAT_CHOICES = ("usd", "usda", "xodr", "gltf", "all")


def register(sub) -> None:
    p = sub.add_parser(
        "export",
        help="3D base map of a site's network: USD (+ OpenDRIVE, glTF, animated traffic)",
        description=(
            "Write out/<site>/<site>.usdc (georeferenced, Z up, metres, local tmerc frame), "
            "<site>.xodr (netconvert OpenDRIVE), <site>.glb (glTF) and export_report.json. "
            "The network is built (or reused from the cache) unless --net is given."
        ),
    )
    p.add_argument("site", help="bundled site name or scenario .toml (with --net: any name)")
    p.add_argument("--out", default="out", help="output folder (files go to OUT/<site>/)")
    p.add_argument(
        "--format", action="append", choices=FORMAT_CHOICES, dest="formats",
        help="output format; repeat for several (default: all = usd, xodr, gltf; "
        "usda = USD as text; the USD base map is always written)",
    )
    p.add_argument("--tracks", metavar="FILE",
                   help="animate these tracks (CitySim file/folder, or 'sample' for the bundled "
                   "sample recording) into <site>_traffic.usdc")
    p.add_argument("--net", metavar="NET", help="export this .net.xml instead of the site's build")
    p.add_argument("--osm", metavar="FILE", help="OSM extract with building footprints to extrude "
                   "(default: the extract the network was built from, if any)")
    p.add_argument("--tile-size", type=float, default=None, metavar="M",
                   help="tile edge [m] for large maps (default 500)")
    p.add_argument("--tile-threshold", type=int, default=None, metavar="TRIANGLES",
                   help="split into payload tiles above this many triangles (default 50000)")
    p.add_argument("--no-validate", action="store_true", help="skip the USD validation pass")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    from citysim_twin.console import echo
    from citysim_twin.errors import UserInputError
    from citysim_twin.export import pipeline
    from citysim_twin.scenario import load_scenario

    formats = args.formats or ["all"]
    chosen = set()
    for f in formats:
        chosen |= set(pipeline.FORMATS) if f == "all" else {"usd" if f == "usda" else f}
    scenario = None
    if args.net:
        net_file = Path(args.net)
        try:
            scenario = load_scenario(args.site)
        except UserInputError:
            scenario = None
        name = scenario.name if scenario else Path(args.site).stem
        georef = scenario.georef if scenario else None
        osm = args.osm or _osm_of_build(net_file)
    else:
        from citysim_twin.network import ensure_network

        scenario = load_scenario(args.site)
        built = ensure_network(scenario)
        net_file, georef, name = built.net_file, built.georef, scenario.name
        osm = args.osm or _osm_of_build(built.net_file)
    tracks = None
    if args.tracks:
        tracks = _load_tracks(args.tracks, scenario)
    kwargs = {}
    if args.tile_size is not None:
        kwargs["tile_size"] = args.tile_size
    if args.tile_threshold is not None:
        kwargs["tile_threshold"] = args.tile_threshold
    result = pipeline.export_network(
        net_file, Path(args.out) / name, name, georef=georef, osm_file=osm,
        formats=tuple(f for f in pipeline.FORMATS if f in chosen), usda="usda" in formats,
        tracks=tracks, validate=not args.no_validate, **kwargs,
    )
    if args.json:
        echo(json.dumps(result.report, indent=2, sort_keys=True))
    else:
        for kind, paths in result.files.items():
            if kind == "tiles":
                if paths:
                    echo(f"{'tiles':<8}{len(paths)} payload files in {paths[0].parent}")
                continue
            for p in paths:
                echo(f"{kind:<8}{p}")
        r = result.report
        echo(f"{r['meshes']} meshes, {r['triangles']} triangles, {r['bytes']} bytes, "
             f"{r['seconds']} s, {r['validation_errors']} validation errors")
    return 1 if result.report.get("validation_errors") else 0


def _osm_of_build(net_file: Path) -> Path | None:
    """The OSM extract a network was built from (its provenance.json), if any and present."""
    prov = Path(net_file).parent / "provenance.json"
    try:
        data = json.loads(prov.read_text(encoding="utf-8"))
        path = Path(data["inputs"]["osm"]["path"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return path if path.is_file() else None


def _load_tracks(source: str, scenario):
    """Canonical tracks from a file/folder, or the scenario's bundled sample for 'sample'."""
    from citysim_twin.errors import UserInputError
    from citysim_twin.io.citysim import read_tracks

    if scenario is None:
        raise UserInputError("--tracks needs a bundled site or scenario (for the georeference)")
    if source == "sample":
        sample = scenario.sample_dir
        if sample is None or not sample.exists():
            raise UserInputError(f"site {scenario.name} has no bundled sample recording")
        source = str(sample)
    tracks, _report = read_tracks(source, scenario)
    return tracks
