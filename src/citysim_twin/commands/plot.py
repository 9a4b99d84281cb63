"""``citysim-twin plot``: the site figures of a recording (PNG) and ``plot_report.json``."""

from __future__ import annotations

from pathlib import Path

from citysim_twin import pipeline
from citysim_twin.commands import options as opt
from citysim_twin.commands.options import echo_json
from citysim_twin.console import echo
from citysim_twin.pipeline.plot import FIGURES


def register(sub) -> None:
    names = "; ".join(f"{name}: {what}" for name, what in FIGURES.items())
    p = sub.add_parser(
        "plot",
        help="the site's figures: trajectory map, space-time diagrams, speed heatmap, "
        "flow-density, turning counts, class mix, observed vs simulated",
        description="Draw the site figures of a recording (matplotlib PNGs, site metres with "
        "a scale bar and a north arrow; titles name the source and say SYNTHETIC for synthetic "
        "data) into <out>/<site>/plots/, with plot_report.json listing every figure and its "
        f"data. Figures (--what): {names}.",
    )
    opt.add_site(p)
    opt.add_data(p)
    p.add_argument("--tracks", metavar="FILE", help="simulated tracks to set beside the "
                   "recording (canonical .parquet or CitySim .csv; default: "
                   "<out>/<site>/replay_tracks.parquet when it exists)")
    p.add_argument("--what", nargs="+", metavar="NAME", choices=list(FIGURES), default=[],
                   help=f"draw only these figures ({', '.join(FIGURES)}; default: all)")
    p.add_argument("--no-network", action="store_true",
                   help="do not draw the network's lanes (skips building the site network)")
    opt.add_out(p, help="output root; files go to <out>/<site>/plots/ (default: ./out)")
    opt.add_json(p)
    opt.add_verbosity(p)
    p.set_defaults(func=run)


def run(args) -> int:
    job = pipeline.PlotJob(site=args.site, out=Path(args.out), data=args.data,
                           tracks=args.tracks, what=tuple(args.what),
                           network=not args.no_network)
    result = pipeline.plot(job)
    rep = result.report
    if args.json:
        echo_json(rep)
        return 0
    tag = " (SYNTHETIC data)" if rep["synthetic"] else ""
    echo(f"{rep['site']}: {len(rep['figures'])} figure(s) of {rep['source']}{tag}, "
         f"{rep['rows']} rows, {rep['vehicles']} vehicles; {rep['seconds']:.1f} s")
    for fig in rep["figures"]:
        echo(f"  {fig['file']}")
    for name, reason in rep["skipped"].items():
        echo(f"  skipped {name}: {reason}")
    echo(f"wrote {result.folder / 'plot_report.json'}")
    return 0
