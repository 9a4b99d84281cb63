"""``citysim-twin convert FOLDER --to citysim|fcd --out DIR``: a recording written as a
CitySim-format folder or a SUMO FCD file (:func:`citysim_twin.pipeline.convert.convert`)."""

from __future__ import annotations

from pathlib import Path

from citysim_twin.commands import options as opt
from citysim_twin.commands.options import echo_json
from citysim_twin.console import echo
from citysim_twin.pipeline.convert import TARGETS, ConvertJob, convert


def register(sub) -> None:
    p = sub.add_parser(
        "convert", help="write a recording (another dataset's, or a site's) as a CitySim folder "
        "or a SUMO FCD file",
        description="Read a recording of INTERACTION, highD/inD/rounD/exiD, SinD or NGSIM (the "
        "format is detected from the files, or --format NAME), or a site's recording, and write "
        "it to <out>/<name>/: --to citysim (Trajectories/<name>-NN.csv in the 48 CitySim "
        "columns, lanes, a scenario .toml) or --to fcd (<name>.fcd.xml).")
    p.add_argument("source", metavar="FOLDER", action=opt.SiteArgument,
                   help="dataset recording folder or file, or a site name / scenario .toml")
    p.add_argument("--to", required=True, choices=TARGETS, help="output format")
    opt.add_data(p, help="recording of a site source (default: the site's own)")
    opt.add_out(p, help="output folder (files go to <out>/<name>/)")
    opt.add_json(p)
    opt.add_verbosity(p)
    p.set_defaults(func=run)


def run(args) -> int:
    result = convert(ConvertJob(source=args.source, to=args.to, out=Path(args.out),
                                data=args.data))
    rep = result.report
    if args.json:
        echo_json(rep)
        return 0
    echo(f"convert {rep['site']} → {rep['to']}: {rep['rows']} rows, {rep['vehicles']} road "
         f"users" + (f" ({', '.join(f'{k} {v}' for k, v in rep['classes'].items())})"
                     if rep.get("classes") else ""))
    for path in result.outputs.values():
        echo(f"  wrote {path}")
    return 0
