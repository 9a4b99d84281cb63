"""``citysim-twin conflicts``: TTC / PET / DRAC conflict events, report and plots for one site;
``--compare A B`` compares two track tables or two conflicts output folders."""

from __future__ import annotations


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
    p.add_argument("site", help="site name (see `citysim-twin sites`) or a scenario .toml")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--data", metavar="DIR", help="CitySim recording folder (default: the "
                     "site's synthetic sample)")
    src.add_argument("--tracks", metavar="FILE", help="a track file: CitySim .csv/.csv.gz or a "
                     "canonical .parquet (e.g. replay output)")
    src.add_argument("--compare", nargs=2, metavar=("A", "B"), help="compare A (observed) with B "
                     "(simulated); each a track file, recording folder or conflicts output folder")
    p.add_argument("--out", default="out", help="output root; files go to <out>/<site>/ "
                   "(comparison: <out>/<site>/compare/) (default: ./out)")
    p.add_argument("--ttc", type=float, nargs="+", metavar="S", default=[1.5, 3.0, 5.0],
                   help="TTC thresholds [s] (default: 1.5 3 5)")
    p.add_argument("--pet", type=float, nargs="+", metavar="S", default=[1.0, 2.5, 5.0],
                   help="PET thresholds [s] (default: 1 2.5 5)")
    p.add_argument("--step", type=float, default=0.1, metavar="S",
                   help="sampling step [s] for observed and simulated tracks alike (default 0.1)")
    p.add_argument("--bootstrap", type=int, default=1000, metavar="N",
                   help="bootstrap resamples for --compare (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed for --compare")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def _params(args):
    from citysim_twin.errors import UserInputError
    from citysim_twin.safety.analysis import ConflictParams

    for name, values in (("--ttc", args.ttc), ("--pet", args.pet)):
        if any(not (v > 0) for v in values):
            raise UserInputError(f"{name}: thresholds must be positive seconds, got {values}")
    if not (0 < args.step <= 1.0):
        raise UserInputError(f"--step: must be in (0, 1] s, got {args.step}")
    return ConflictParams(ttc_thresholds_s=tuple(sorted(args.ttc)),
                          pet_thresholds_s=tuple(sorted(args.pet)), step_s=args.step)


def run(args) -> int:
    import json
    import time
    from pathlib import Path

    from citysim_twin.console import echo
    from citysim_twin.scenario import load_scenario

    scenario = load_scenario(args.site)
    params = _params(args)
    out_dir = Path(args.out) / scenario.name
    if args.compare:
        from citysim_twin.safety.comparison import compare_sources

        result = compare_sources(args.compare[0], args.compare[1], scenario, params,
                                 out_dir / "compare", n_boot=args.bootstrap, seed=args.seed)
        if args.json:
            echo(json.dumps(result.report, indent=2, sort_keys=True, default=str))
        else:
            echo(result.summary_text())
            echo(f"comparison report: {result.paths['markdown']} and {result.paths['html']}")
        return 0

    from citysim_twin.safety.analysis import analyse_conflicts, write_conflict_outputs
    from citysim_twin.safety.sources import load_tracks

    tracks, label = load_tracks(scenario, data=args.data, tracks=args.tracks)
    t0 = time.perf_counter()
    analysis = analyse_conflicts(tracks, scenario, params, label=label)
    paths = write_conflict_outputs(analysis, out_dir)
    elapsed = time.perf_counter() - t0
    rep = analysis.report
    if args.json:
        echo(json.dumps(rep, indent=2, sort_keys=True))
        return 0
    tag = " (SYNTHETIC data)" if rep["synthetic"] else ""
    echo(f"{scenario.name}: {rep['events']} conflict events in {rep['tracks']['vehicles']} "
         f"vehicles, {rep['tracks']['duration_s']:.0f} s of tracks{tag}; {elapsed:.1f} s")
    counts = rep["counts"]
    for measure in ("ttc", "pet"):
        for variant in ("box", "centre"):
            cells = "  ".join(f"<{k} s: {v}" for k, v in counts[measure][variant].items())
            echo(f"  {measure.upper()} {variant:<6} {cells}")
    echo("  by type: " + ", ".join(f"{t} {d['events']}" for t, d in rep["by_type"].items())
         + f"; overlapping boxes: {rep['overlaps']}")
    echo(f"wrote {', '.join(sorted(p.name for p in paths.values()))} to {out_dir}")
    return 0
