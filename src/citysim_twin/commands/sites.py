"""``citysim-twin sites``: list the bundled sites."""

from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser("sites", help="list the bundled CitySim sites")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=run)


def run(args) -> int:
    from citysim_twin.console import echo
    from citysim_twin.scenario import list_sites, load_scenario

    scenarios = [load_scenario(name) for name in list_sites()]
    if args.json:
        echo(json.dumps([s.describe() for s in scenarios], indent=2))
        return 0
    echo(f"{'site':<16}{'paper name':<16}{'CitySim folder':<22}{'kind':<14}{'px/m':<16}signals")
    for s in scenarios:
        scale = f"{s.px_per_m:g}" if s.px_per_m else f"fit (~{s.georef.px_per_m:.3g})"
        echo(
            f"{s.name:<16}{s.paper_name:<16}{s.repo_name:<22}{s.kind:<14}{scale:<16}"
            f"{'yes' if s.signalized else 'no'}"
        )
    return 0
