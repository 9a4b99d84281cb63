"""``citysim-twin calibrate SITE``: car-following parameters from observed leader–follower pairs."""

from __future__ import annotations

from pathlib import Path

from citysim_twin import pipeline
from citysim_twin.commands import options as opt
from citysim_twin.console import echo


def register(sub) -> None:
    p = sub.add_parser(
        "calibrate",
        help="fit IDM/EIDM/Krauss car-following parameters to leader-follower pairs",
        description="Extract same-lane leader-follower pairs, fit the model to each pair by "
        "differential evolution (local spawn pool or Dask), aggregate per vehicle class with "
        "bootstrap uncertainty, validate on held-out pairs and write <site>.vtypes.add.xml.",
    )
    opt.add_site(p)
    opt.add_data(p, help="CitySim recording folder or file (default: the site's synthetic sample)",
                 metavar="DIR")
    p.add_argument("--model", default="idm", choices=("idm", "eidm", "krauss"),
                   help="car-following model (default idm; eidm/krauss run SUMO-in-the-loop)")
    p.add_argument("--scheduler", metavar="ADDR",
                   help="Dask scheduler address tcp://HOST:PORT (workers: --nthreads 1); "
                   "default: a local process pool")
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="local pool processes (default 2; ignored with --scheduler)")
    p.add_argument("--min-duration", type=float, default=15.0, metavar="S",
                   help="shortest leader-follower episode [s] (default 15)")
    opt.add_out(p)
    opt.add_network(p, metavar="NET|DIR",
                    help="when the recording has no lanes: map-match it on this network (a "
                    ".net.xml or build folder; default: the build in <out>/<site>/ or the "
                    "site's cache build)")
    p.add_argument("--max-pairs", type=int, metavar="N",
                   help="calibrate a seeded random subset of N pairs")
    opt.add_seed(p, 0, "optimiser/split/bootstrap seed (default 0)")
    p.add_argument("--backend", default="auto", choices=("auto", "surrogate", "sumo"),
                   help="auto: exact numpy surrogate for IDM, SUMO-in-the-loop otherwise")
    p.add_argument("--speed-weight", type=float, default=1.0, metavar="W",
                   help="objective = NRMSE(spacing) + W * NRMSE(speed) (default 1; 0 = spacing)")
    p.add_argument("--val-fraction", type=float, default=0.3, metavar="F",
                   help="share of follower vehicles held out for validation (default 0.3)")
    opt.add_verbosity(p)
    p.set_defaults(func=run)


def run(args) -> int:
    site, data = opt.site_and_data(args.site, args.data, "calibrate")  # a CitySim folder as SITE
    job = pipeline.CalibrateJob(
        site=site, out=Path(args.out), data=data, model=args.model,
        scheduler=args.scheduler, workers=args.workers, min_duration=args.min_duration,
        max_pairs=args.max_pairs, seed=args.seed, backend=args.backend,
        speed_weight=args.speed_weight, val_fraction=args.val_fraction, network=args.network,
    )
    report = pipeline.calibrate(job).report
    site_dir = f"{args.out}/{report['site']}"
    label = "SYNTHETIC recording" if report.get("synthetic") else "recording"
    echo(f"calibrated {report['model']} on {label} {report['recording']}")
    echo(f"lanes: {report.get('lanes_source', 'recording laneIds / lane polygons')}")
    ext = report["pair_extraction"]
    echo(f"pairs: {ext['pairs']} of {ext['candidates']} candidate episodes "
         f"(dropped: {ext['dropped']}); train {report['pairs_train']} "
         f"({report['pairs_used']} usable fits), validation {report['pairs_validation']}")
    for cls, est in sorted(report["params"].items()):
        vals = ", ".join(f"{k}={v['value']:.3g}±{v['std_error']:.2g}"
                         for k, v in sorted(est.items()))
        echo(f"  {cls:<7} ({est[next(iter(est))]['n_pairs']} pairs): {vals}")
    for b in report.get("at_bound", []):
        echo(f"  AT BOUND: {b['class']} {b['param']} = {b['value']:.4g} {b['unit']} is within "
             f"2 % of the {b['bound']} bound {b['bound_value']:g} (not an estimate)")
    if report["pairs_from_checkpoint"]:
        echo(f"resumed: {report['pairs_from_checkpoint']} pair fits taken from the checkpoint")
    val = report["nrmse_val"]
    echo(f"NRMSE (spacing+speed) train {report['nrmse_train']:.3f}, validation "
         f"{'n/a' if val is None else f'{val:.3f}'}; {report['evaluations']} evaluations, "
         f"{report['seconds']:.1f} s on {report['executor']}")
    gt = report.get("ground_truth")
    if gt and "classes" in gt:
        ratio = gt.get("nrmse_val_ratio_to_true_class_params")
        within = gt["tau_minGap_accel_within_10pct_of_followers_mean"]
        echo(f"ground truth: tau/minGap/accel within 10 %: "
             f"{'n/a (no class fitted)' if within is None else 'yes' if within else 'NO'}; "
             f"validation NRMSE / NRMSE with true class parameters = "
             f"{'n/a' if ratio is None else f'{ratio:.3f}'}")
    echo(f"wrote {site_dir}/calibration_report.json, {site_dir}/{report['files']['vtypes']}, "
         f"{len(report['files']['plots'])} plots")
    return 0
