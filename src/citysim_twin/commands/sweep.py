"""``citysim-twin sweep SITE --spec SWEEP.toml``: what-if runs on Dask with confidence intervals."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from citysim_twin import pipeline
from citysim_twin.commands import options as opt
from citysim_twin.console import echo, stderr


def register(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="what-if runs (signals, demand, vTypes, AV share, seeds) → conflicts with 95 %% CIs",
        description="Model-driven replays of the site's recording for every run of a sweep spec "
        "(factors: signal program, demand per approach, vType set, AV share; seeds; full "
        "factorial or a list), each followed by the conflict analysis of its simulated tracks. "
        "Runs on a Dask LocalCluster (or --scheduler), one task per run, a failed run retried "
        "once; rows stream to <out>/<site>/sweep_runs.parquet and an interrupted sweep resumes. "
        "Writes sweep_report.json and sweep_report.html (mean and 95 %% CI per level vs the "
        "baseline, observed counts for reference). See docs/sweep.md.",
    )
    opt.add_site(p)
    p.add_argument("--spec", required=True, metavar="SWEEP.toml", help="the sweep spec")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="a running Dask scheduler (workers: --nthreads 1; they must see the "
                   "same files); default: a local cluster")
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="worker processes of the local cluster (default 2; ignored with "
                   "--scheduler)")
    opt.add_data(p)
    opt.add_network(p, help="folder to build (or reuse) the site's network in (default: cache)")
    opt.add_out(p)
    opt.add_json(p)
    opt.add_verbosity(p)
    p.set_defaults(func=run)


@contextmanager
def _bar(show: bool) -> Iterator:
    """``on_progress(done, failed, total)`` backed by a bar: runs done, failed, time left."""
    if not show:
        yield None
        return
    columns = [TextColumn("sweep"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[failed]} failed"), TimeElapsedColumn(),
               TextColumn("left"), TimeRemainingColumn()]
    with Progress(*columns, console=stderr) as bar:
        task = bar.add_task("sweep", total=None, failed=0)

        def on_progress(done: int, failed: int, total: int) -> None:
            bar.update(task, completed=done, total=total, failed=failed)

        yield on_progress


def run(args) -> int:
    job = pipeline.SweepJob(site=args.site, spec=Path(args.spec), out=Path(args.out),
                            data=args.data, network=args.network, scheduler=args.scheduler,
                            workers=args.workers)
    with _bar(stderr.is_terminal and not getattr(args, "quiet", False)) as on_progress:
        result = pipeline.sweep(job, on_progress=on_progress)
    report = result.report
    if args.json:
        opt.echo_json(report)
        return 0
    ex = report["execution"]
    site_dir = f"{args.out}/{report['site']}"
    label = "SYNTHETIC recording" if report["synthetic_input"] else "recording"
    echo(f"sweep {report['spec']['name']} on {label} {report['recording']}: "
         f"{report['runs']['ok']} ok, {report['runs']['failed']} failed of "
         f"{report['runs']['total']} runs ({ex['runs_resumed']} resumed, {ex['retries']} "
         f"retried) in {ex['wall_s']:.1f} s on {ex['executor']}")
    for fname, eff in report["effects"].items():
        for lv, entry in eff["levels"].items():
            m = entry["metrics"].get("conflicts_ttc_box_1.5")
            if not m or m["mean"] is None:
                continue
            vs = m.get("vs_baseline")
            extra = ""
            if vs and vs["ci95"]:
                extra = (f"  Δ {vs['diff']:+.1f} [{vs['ci95'][0]:+.1f}, {vs['ci95'][1]:+.1f}]"
                         f"{' *' if vs['significant'] else ''}")
            base = " (baseline)" if lv == eff["baseline"] else ""
            echo(f"  {fname}={lv}{base}: TTC<1.5 s (box) {m['mean']:.1f}{extra}")
    echo(f"wrote {site_dir}/sweep_runs.parquet, {site_dir}/sweep_report.json, "
         f"{site_dir}/sweep_report.html")
    return 1 if report["runs"]["ok"] == 0 and report["runs"]["total"] else 0
