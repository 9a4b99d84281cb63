"""``citysim-twin report``: the site folder's landing page, ``report.html``."""

from __future__ import annotations

from pathlib import Path

from citysim_twin import pipeline
from citysim_twin.commands import options as opt
from citysim_twin.commands.options import echo_json
from citysim_twin.console import echo


def register(sub) -> None:
    p = sub.add_parser(
        "report",
        help="one static report.html collecting every run in <out>/<site>/",
        description="Collect every run found in <out>/<site>/ (build, replay, conflicts, "
        "calibrate, export, sweep, plot, cosim, comparisons) into one report.html: key figures, "
        "plots and links to the files. Plain HTML, no server or script; opens from disk.",
    )
    opt.add_site(p)
    opt.add_out(p, help="output root whose <site>/ folder is collected (default: ./out)")
    p.add_argument("--embed", action="store_true",
                   help="inline the images (one self-contained file) instead of linking them")
    opt.add_json(p)
    opt.add_verbosity(p)
    p.set_defaults(func=run)


def run(args) -> int:
    result = pipeline.report(pipeline.ReportJob(site=args.site, out=Path(args.out),
                                                embed=args.embed))
    if args.json:
        echo_json(result.report)
        return 0
    runs = result.report["runs"]
    echo(f"{result.report['site']}: {len(runs)} run(s): "
         + ", ".join(f"{r['kind']} ({r['report']})" for r in runs))
    echo(f"wrote {result.page}")
    return 0
