"""``citysim-twin synthesize SITE``: a SYNTHETIC CitySim-format recording generated in SUMO."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser(
        "synthesize",
        help="generate a synthetic CitySim-format recording (SUMO) with its ground truth",
        description="Simulate the site in SUMO and write a recording in the exact CitySim format "
        "(Trajectories/, Signals/) plus ground_truth.json and noise-free Parquet tracks. The "
        "output is SYNTHETIC and labelled so. Default output: the per-user cache "
        "(<cache>/samples/<site>/), where other commands look for their default data.",
    )
    p.add_argument("site", help="site name (see `citysim-twin sites`) or a scenario .toml")
    p.add_argument("--minutes", type=float, default=None,
                   help="minutes of video after the warm-up (default: the scenario's, 10)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    p.add_argument("--noise", default="default",
                   help="measurement noise: 'default' (scenario's), 'off', or a box-centre "
                   "sigma in metres (default: %(default)s)")
    p.add_argument("--demand-scale", type=float, default=None,
                   help="multiply all volumes/flows (default 1)")
    p.add_argument("--csv", action="store_true", help="write plain .csv instead of .csv.gz")
    p.add_argument("--out", default=None,
                   help="output root; files go to <out>/<site>/ (default: the per-user cache)")
    p.add_argument("--json", action="store_true", help="print the metadata as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    import time
    from pathlib import Path

    from citysim_twin.console import echo
    from citysim_twin.recordings import standard_sample_dir
    from citysim_twin.scenario import load_scenario
    from citysim_twin.synth.config import load_synth_config, parse_noise
    from citysim_twin.synth.synthesize import synthesize

    scenario = load_scenario(args.site)
    cfg = load_synth_config(scenario)
    noise = parse_noise(args.noise, cfg.noise)
    out = standard_sample_dir(scenario) if args.out is None else Path(args.out) / scenario.name
    t0 = time.perf_counter()
    meta = synthesize(scenario, out, minutes=args.minutes, seed=args.seed, noise=noise,
                      demand_scale=args.demand_scale, compress=not args.csv)
    elapsed = time.perf_counter() - t0
    if args.json:
        echo(json.dumps(meta, indent=2, sort_keys=True))
        return 0
    rows = sum(s["rows"] for s in meta["segments"])
    vehicles = sum(s["vehicles"] for s in meta["segments"])
    echo(f"SYNTHETIC {scenario.paper_name} recording (SUMO {meta['sumo_version']}, "
         f"seed {meta['seed']}): {out}")
    for s in meta["segments"]:
        echo(f"  {s['file']}: {s['duration_s']:.0f} s, {s['vehicles']} vehicles, {s['rows']} rows")
    for f in meta["signals"]:
        echo(f"  {f}")
    echo(f"  {rows} rows, {vehicles} vehicle tracks in {elapsed:.1f} s; ground truth in "
         "ground_truth.json and ground_truth/")
    return 0
