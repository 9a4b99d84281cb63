"""``citysim-twin sites``: list every site, and whether the package ships its data."""

from __future__ import annotations

from citysim_twin import pipeline
from citysim_twin.commands import options as opt
from citysim_twin.commands.options import echo_json
from citysim_twin.console import echo


def register(sub) -> None:
    p = sub.add_parser("sites", help="list the CitySim sites: bundled data or the user's recording needed")
    opt.add_json(p, help="machine-readable output")
    opt.add_verbosity(p)
    p.set_defaults(func=run)


def run(args) -> int:
    result = pipeline.sites()
    if args.json:
        echo_json(result.report["sites"], sort_keys=False)
        return 0
    echo(f"{'site':<16}{'paper name':<16}{'CitySim folder':<22}{'kind':<14}{'px/m':<16}"
         f"{'signals':<9}data")
    for s in result.scenarios:
        scale = f"{s.px_per_m:g}" if s.px_per_m else f"fit (~{s.georef.px_per_m:.3g})"
        data = ("yours (--data FOLDER)" if s.requires_data else
                "bundled: lanes, synthetic sample" if s.has_synthetic_sample else
                "bundled: lanes (recording: --data)")
        echo(
            f"{s.name:<16}{s.paper_name:<16}{s.repo_name:<22}{s.kind:<14}{scale:<16}"
            f"{'yes' if s.signalized else 'no':<9}{data}"
        )
    bundled = sum(not s.requires_data for s in result.scenarios)
    echo(f"{bundled} site(s) with bundled data; {len(result.scenarios) - bundled} need your "
         "recording (lanes inferred from its tracks, or your .npy)")
    return 0
