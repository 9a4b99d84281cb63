"""``citysim-twin synthesize SITE``: a SYNTHETIC CitySim-format recording generated in SUMO."""

from __future__ import annotations

from pathlib import Path

from citysim_twin import pipeline
from citysim_twin.commands import options as opt
from citysim_twin.commands.options import echo_json
from citysim_twin.console import echo


def register(sub) -> None:
    p = sub.add_parser(
        "synthesize",
        help="generate a synthetic CitySim-format recording (SUMO) with its ground truth",
        description="Simulate the site in SUMO and write a recording in the exact CitySim format "
        "(Trajectories/, Signals/) plus ground_truth.json and noise-free Parquet tracks. The "
        "output is SYNTHETIC and labelled so. Default output: the per-user cache "
        "(<cache>/samples/<site>/), where other commands look for their default data.",
    )
    opt.add_site(p)
    p.add_argument("--minutes", type=float, default=None,
                   help="minutes of video after the warm-up (default: the scenario's, 10)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    p.add_argument("--noise", default="default",
                   help="measurement noise: 'default' (scenario's), 'off', or a box-centre "
                   "sigma in metres (default: %(default)s)")
    p.add_argument("--demand-scale", type=float, default=None,
                   help="multiply all volumes/flows (default 1)")
    p.add_argument("--csv", action="store_true", help="write plain .csv instead of .csv.gz")
    opt.add_out(p, default=None,
                help="output root; files go to <out>/<site>/ (default: the per-user cache)")
    opt.add_json(p, help="print the metadata as JSON")
    opt.add_verbosity(p)
    p.set_defaults(func=run)


def run(args) -> int:
    job = pipeline.SynthesizeJob(
        site=args.site, out=None if args.out is None else Path(args.out), minutes=args.minutes,
        seed=args.seed, noise=args.noise, demand_scale=args.demand_scale, compress=not args.csv,
    )
    result = pipeline.synthesize(job)
    meta = result.report
    if args.json:
        echo_json(meta)
        return 0
    rows = sum(s["rows"] for s in meta["segments"])
    vehicles = sum(s["vehicles"] for s in meta["segments"])
    echo(f"SYNTHETIC {meta['paper_name']} recording "
         f"(SUMO {meta['sumo_version']}, seed {meta['seed']}): {result.folder}")
    for s in meta["segments"]:
        echo(f"  {s['file']}: {s['duration_s']:.0f} s, {s['vehicles']} vehicles, {s['rows']} rows")
    for f in meta["signals"]:
        echo(f"  {f}")
    echo(f"  {rows} rows, {vehicles} vehicle tracks in {result.seconds:.1f} s; ground truth in "
         "ground_truth.json and ground_truth/")
    return 0
