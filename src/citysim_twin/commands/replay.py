"""``citysim-twin replay SITE``: observed vehicles in SUMO (exact replay, model-driven, hybrid)."""

from __future__ import annotations

from pathlib import Path

from citysim_twin import pipeline
from citysim_twin.commands import options as opt
from citysim_twin.commands.options import echo_json
from citysim_twin.console import echo, progress_task, stderr


def register(sub) -> None:
    p = sub.add_parser(
        "replay",
        help="replay observed traffic in SUMO (exact moveToXY replay or model-driven injection)",
        description="Map-match the recording onto the site's network and replay it through libsumo. "
        "Writes <out>/<site>/replay_tracks.parquet, replay_report.json (+ replay_vehicles.csv for "
        "model-driven vehicles, replay_fcd.xml with --fcd).",
    )
    opt.add_site(p, help="bundled site name or scenario .toml")
    p.add_argument("--mode", choices=["exact", "model"], default="exact",
                   help="exact: every vehicle moved to its observed pose each step; model: SUMO's "
                   "car-following/lane-change models drive the observed demand (default: exact)")
    opt.add_data(p, help="CitySim recording folder or trajectory file (default: the synthetic sample)")
    opt.add_out(p)
    opt.add_network(p, metavar="NET|DIR",
                    help="replay on this network: a .net.xml or a `citysim-twin build` folder "
                    "(its own projection and offset), or the folder to build the site's network "
                    "in (default: the build in <out>/<site>/ of a site without lane polygons, "
                    "else the per-user cache)")
    p.add_argument("--simulate-ids", metavar="IDS",
                   help="hybrid: these vehicles are model-driven, the rest replayed exactly; "
                   "comma-separated car ids (or track ids), or a selector first:N, random:N[:SEED], "
                   "lane:K (first CitySim laneId)")
    p.add_argument("--vtypes", metavar="FILE",
                   help="vType additional file (e.g. calibrated <site>.vtypes.add.xml; one vType "
                   "per vehicle class) for model-driven vehicles")
    p.add_argument("--step-frames", type=int, default=3, metavar="N",
                   help="explicit resampling: one SUMO step every N frames (default 3 = 0.1 s at "
                   "30 fps; SUMO counts whole milliseconds so 1/30 s cannot be a step)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="replay only the first S seconds of each segment")
    p.add_argument("--max-match-distance", type=float, default=5.0, metavar="M",
                   help="samples farther than M metres from any lane are unmatched (default 5)")
    p.add_argument("--fcd", action="store_true", help="also write SUMO FCD output (replay_fcd.xml)")
    p.add_argument("--gui", action="store_true", help="watch in sumo-gui (needs a display)")
    p.add_argument("--compare", action="store_true",
                   help="model mode: compare observed and simulated conflicts (TTC/PET/DRAC, "
                   "bootstrap CIs) into the report's 'compare' entry")
    opt.add_seed(p, 42, "SUMO random seed (default 42)")
    opt.add_json(p)
    opt.add_verbosity(p)
    p.set_defaults(func=run)


def run(args) -> int:
    site, data = opt.site_and_data(args.site, args.data, "replay")  # a CitySim folder as SITE
    job = pipeline.ReplayJob(
        site=site, out=Path(args.out), data=data, network=args.network, mode=args.mode,
        simulate_ids=args.simulate_ids, vtypes=Path(args.vtypes) if args.vtypes else None,
        step_frames=args.step_frames, duration=args.duration,
        max_match_distance=args.max_match_distance, fcd=args.fcd, gui=args.gui,
        compare=args.compare, seed=args.seed,
    )
    result = pipeline.replay(job, progress_task)
    rep = result.report
    if args.json:
        echo_json(rep)
    else:
        echo(f"replay {rep['site']} ({rep['mode']}): {rep['vehicles_replayed']} of "
             f"{rep['vehicles_observed']} vehicles, {rep['vehicles_lost']} lost, "
             f"{rep['teleports']} teleports, {rep['sim_seconds']:.1f} s simulated in "
             f"{rep['wall_seconds']:.1f} s ({rep['realtime_factor']:.1f}x real time)")
        if rep.get("position_error_p99_m") is not None:
            echo(f"  position error p99 {rep['position_error_p99_m']:.2e} m, "
                 f"lane agreement {rep['lane_agreement']:.4f}")
        if rep.get("travel_time_mae_s") is not None:
            echo(f"  travel time MAE {rep['travel_time_mae_s']:.2f} s, speed RMSE "
                 f"{rep['speed_rmse_mps']:.2f} m/s")
        for path in result.outputs.values():
            echo(f"  wrote {path}")
    if result.targets_missed:
        stderr.print("exact-replay fidelity targets missed (see 'targets' in the report)")
        return 1
    return 0
