"""``citysim-twin signals``: signal timing tools; ``infer`` estimates a site's signal states from
its observed trajectories (for sites without a signal log)."""

from __future__ import annotations

from pathlib import Path

from citysim_twin import pipeline
from citysim_twin.commands import options as opt
from citysim_twin.commands.options import echo_json
from citysim_twin.console import echo
from citysim_twin.pipeline.signals import InferenceSettings


def register(sub) -> None:
    p = sub.add_parser("signals", help="signal timing: infer a site's signal states from its "
                       "trajectories",
                       description="Signal timing tools for a site.")
    actions = p.add_subparsers(dest="signals_command", metavar="ACTION")
    actions.required = True
    defaults = InferenceSettings()
    q = actions.add_parser(
        "infer",
        help="each movement's green intervals from stop-line crossings and queue discharge",
        description="Estimate each movement's green intervals from the observed vehicles "
        "(stop-line crossings, queue heads driving off, conflicting movements) and write them "
        "as a CitySim signal CSV (build --signal-log reads it) with a per-interval confidence "
        "CSV beside it and signals_report.json, into <out>/<site>/. Against a recording that "
        "carries its true log (the synthetic samples) the report scores the inference.",
    )
    opt.add_site(q)
    opt.add_data(q)
    q.add_argument("--yellow", type=float, default=defaults.yellow_s, metavar="S",
                   help=f"yellow time assumed after each green [s] (default {defaults.yellow_s:g})")
    q.add_argument("--all-red", type=float, default=defaults.all_red_s, metavar="S",
                   help=f"all-red time assumed [s] (default {defaults.all_red_s:g})")
    q.add_argument("--drive-off-lag", type=float, default=defaults.drive_off_lag_s,
                   metavar="S", help="green onset to the queue head driving off [s] "
                   f"(default {defaults.drive_off_lag_s:g})")
    opt.add_out(q)
    opt.add_json(q)
    opt.add_verbosity(q)
    opt.add_verbosity(p)
    q.set_defaults(func=run_infer)


def run_infer(args) -> int:
    settings = InferenceSettings(yellow_s=args.yellow, all_red_s=args.all_red,
                                 drive_off_lag_s=args.drive_off_lag)
    job = pipeline.SignalsInferJob(site=args.site, data=args.data, out=Path(args.out),
                                   settings=settings)
    result = pipeline.infer_signals(job)
    rep = result.report
    if args.json:
        echo_json(rep)
        return 0
    tag = " (SYNTHETIC data)" if rep["synthetic"] else ""
    echo(f"{rep['site']}: {len(rep['intervals'])} green interval(s) inferred from "
         f"{rep['source']}{tag} in {rep['seconds']:.1f} s")
    for seg in rep["segments"]:
        unknown = [m for m, s in seg["movement_states"].items() if not s[0].isdigit()]
        if unknown:
            echo(f"  {seg['name']}: not inferred: {', '.join(unknown)}")
    if rep.get("onset_within_2s_fraction") is not None:
        echo(f"  against the true log: green onsets within 2 s "
             f"{rep['onset_within_2s_fraction']:.1%}, state agreement "
             f"{rep['state_agreement']:.1%}")
    for path in result.outputs.values():
        echo(f"wrote {path}")
    return 0
