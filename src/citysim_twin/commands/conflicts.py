"""``citysim-twin conflicts``: TTC / PET / DRAC conflict events, report and plots for one site;
``--compare A B`` compares two track tables or two conflicts output folders."""

from __future__ import annotations

from pathlib import Path

from citysim_twin import pipeline
from citysim_twin.commands import options as opt
from citysim_twin.commands.options import echo_json
from citysim_twin.console import echo


def register(sub) -> None:
    p = sub.add_parser(
        "conflicts",
        help="surrogate safety conflicts (TTC, PET, DRAC) with rotated boxes and centre points",
        description="Find conflict events (rotated-box and centre-point TTC/PET, DRAC) in a "
        "recording or any canonical track table (observed, synthetic or simulated) and write "
        "conflict_events.parquet/.csv, conflicts_report.json and PNG plots to <out>/<site>/. "
        "With --compare A B, compare two track files or conflicts output folders instead "
        "(bootstrap CIs, KS/Wasserstein, heatmap difference, Markdown + HTML report).",
    )
    opt.add_site(p)
    src = p.add_mutually_exclusive_group()
    opt.add_data(src, help="CitySim recording folder (default: the site's synthetic sample)",
                 metavar="DIR")
    src.add_argument("--tracks", metavar="FILE", help="a track file: CitySim .csv/.csv.gz or a "
                     "canonical .parquet (e.g. replay output)")
    src.add_argument("--compare", nargs=2, metavar=("A", "B"), help="compare A (observed) with B "
                     "(simulated); each a track file, recording folder or conflicts output folder")
    opt.add_out(p, help="output root; files go to <out>/<site>/ "
                "(comparison: <out>/<site>/compare/) (default: ./out)")
    p.add_argument("--ttc", type=float, nargs="+", metavar="S", default=[1.5, 3.0, 5.0],
                   help="TTC thresholds [s] (default: 1.5 3 5)")
    p.add_argument("--pet", type=float, nargs="+", metavar="S", default=[1.0, 2.5, 5.0],
                   help="PET thresholds [s] (default: 1 2.5 5)")
    p.add_argument("--step", type=float, default=0.1, metavar="S",
                   help="sampling step [s] for observed and simulated tracks alike (default 0.1)")
    p.add_argument("--bootstrap", type=int, default=1000, metavar="N",
                   help="bootstrap resamples for --compare (default 1000)")
    opt.add_seed(p, 0, "bootstrap seed for --compare")
    opt.add_json(p)
    opt.add_verbosity(p)
    p.set_defaults(func=run)


def run(args) -> int:
    site, data = opt.site_and_data(args.site, args.data, "conflicts")  # a CitySim folder as SITE
    job = pipeline.ConflictsJob(
        site=site, out=Path(args.out), data=data, tracks=args.tracks,
        compare=tuple(args.compare) if args.compare else None, ttc=tuple(args.ttc),
        pet=tuple(args.pet), step=args.step, bootstrap=args.bootstrap, seed=args.seed,
    )
    result = pipeline.conflicts(job)
    rep = result.report
    if result.comparison is not None:
        if args.json:
            echo_json(rep)
        else:
            echo(result.comparison.summary_text())
            paths = result.comparison.paths
            echo(f"comparison report: {paths['markdown']} and {paths['html']}")
        return 0
    if args.json:
        echo_json(rep)
        return 0
    tag = " (SYNTHETIC data)" if rep["synthetic"] else ""
    echo(f"{rep['site']}: {rep['events']} conflict events in {rep['tracks']['vehicles']} "
         f"vehicles, {rep['tracks']['duration_s']:.0f} s of tracks{tag}; {result.seconds:.1f} s")
    counts = rep["counts"]
    for measure in ("ttc", "pet"):
        for variant in ("box", "centre"):
            cells = "  ".join(f"<{k} s: {v}" for k, v in counts[measure][variant].items())
            echo(f"  {measure.upper()} {variant:<6} {cells}")
    echo("  by type: " + ", ".join(f"{t} {d['events']}" for t, d in rep["by_type"].items())
         + f"; overlapping boxes: {rep['overlaps']}")
    echo(f"wrote {', '.join(sorted(p.name for p in result.outputs.values()))} to {result.folder}")
    return 0
