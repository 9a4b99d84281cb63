"""The sweep's report: each factor level's mean and 95 % confidence interval of every result
column, against the factor's baseline level, with the observed recording's counts beside them.

For a factor F and a metric, the runs are grouped by F's level (pooled over the other factors
and the seeds). Each level gets its mean and the t-interval of the mean (95 %, n − 1 degrees of
freedom); each non-baseline level also the difference of its mean to the baseline's with
Welch's 95 % interval, and ``significant`` when that interval excludes 0. Failed runs are
left out (their count is reported). Plots (matplotlib Agg, one PNG per varied factor): the key
metrics per level with their intervals, the observed value as a dashed line.
"""

from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.fileio import atomic_dir, atomic_write_text
from citysim_twin.sweep.runner import KEY_COLUMNS
from citysim_twin.sweep.spec import SweepSpec

PLOT_METRICS = ("conflicts_ttc_box_1.5", "conflicts_pet_box_1", "conflicts_drac_box_3.4",
                "delay_mean_s")
"""Metrics drawn in the plots (when present): severe conflicts (box), and the mean delay."""


def _t975(df: int) -> float:
    from scipy import stats  # noqa: PLC0415 (scipy.stats: ~0.4 s import, report only)

    return float(stats.t.ppf(0.975, df))


def mean_ci(values: np.ndarray) -> dict:
    """Mean and 95 % t-interval of the mean (None where n < 2)."""
    v = values[np.isfinite(values)]
    n = len(v)
    if n == 0:
        return {"n": 0, "mean": None, "ci95": None}
    mean = float(v.mean())
    if n < 2:
        return {"n": 1, "mean": mean, "ci95": None}
    half = _t975(n - 1) * float(v.std(ddof=1)) / math.sqrt(n)
    return {"n": n, "mean": mean, "ci95": [mean - half, mean + half]}


def diff_ci(a: np.ndarray, b: np.ndarray) -> dict:
    """Mean of ``a`` − mean of ``b`` with Welch's 95 % interval."""
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if len(a) < 2 or len(b) < 2:
        d = float(a.mean() - b.mean()) if len(a) and len(b) else None
        return {"diff": d, "ci95": None, "significant": None}
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    d = float(a.mean() - b.mean())
    se = math.sqrt(va + vb)
    if se == 0:
        return {"diff": d, "ci95": [d, d], "significant": d != 0}
    dof = (va + vb) ** 2 / ((va**2 / (len(a) - 1) if va else 0) + (vb**2 / (len(b) - 1) if vb else 0))
    half = _t975(max(int(dof), 1)) * se
    return {"diff": d, "ci95": [d - half, d + half], "significant": bool(abs(d) > half)}


def metric_columns(table: pd.DataFrame) -> list[str]:
    """The numeric result columns (not keys or factor levels)."""
    return [c for c in table.columns if c not in KEY_COLUMNS
            and pd.api.types.is_numeric_dtype(table[c])]


def factor_effects(table: pd.DataFrame, spec: SweepSpec) -> dict:
    """{factor: {baseline, levels: {level: {metric: mean/ci (+ diff vs baseline)}}}}."""
    ok = table[table["status"] == "ok"] if len(table) else table
    metrics = metric_columns(ok)
    out: dict = {}
    for fname in spec.varied:
        fac = spec.factors[fname]
        base = ok[ok[fname] == fac.baseline]
        levels = {}
        for lv in fac.levels:
            sub = ok[ok[fname] == lv.name]
            entry = {}
            for m in metrics:
                e = mean_ci(sub[m].to_numpy(float))
                if lv.name != fac.baseline:
                    e["vs_baseline"] = diff_ci(sub[m].to_numpy(float), base[m].to_numpy(float))
                entry[m] = e
            levels[lv.name] = {"runs": int(len(sub)), "metrics": entry}
        out[fname] = {"baseline": fac.baseline, "levels": levels}
    return out


def build_report(table: pd.DataFrame, spec: SweepSpec, observed: dict, extra: dict) -> dict:
    """``sweep_report.json``: spec, counts, effects per factor, observed reference."""
    n_ok = int((table["status"] == "ok").sum()) if len(table) else 0
    return {
        "spec": spec.describe(),
        "runs": {"total": len(spec.runs), "ok": n_ok, "failed": len(table) - n_ok},
        "effects": factor_effects(table, spec),
        "observed": observed,
        "method": {"ci": "95 % t-interval of the mean over the runs of a level (pooled over the "
                         "other factors and the seeds)",
                   "vs_baseline": "difference of means, Welch 95 % interval; significant when "
                                  "it excludes 0"},
    } | extra


def write_plots(report: dict, folder: Path) -> list[str]:
    """One PNG per varied factor into ``folder`` (atomically); the file names."""
    import matplotlib  # noqa: PLC0415 (matplotlib: ~0.3 s with pyplot, report only)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415 (as above)

    names = []
    observed = report.get("observed", {}).get("columns", {})
    with atomic_dir(folder) as tmp:
        for fname, eff in report["effects"].items():
            levels = list(eff["levels"])
            some = next(iter(eff["levels"].values()))["metrics"]
            shown = [m for m in PLOT_METRICS if m in some]
            if not shown:
                continue
            fig, axes = plt.subplots(1, len(shown), figsize=(3.6 * len(shown), 3.4), dpi=100,
                                     squeeze=False)
            for ax, m in zip(axes[0], shown, strict=True):
                means, lo, hi = [], [], []
                for lv in levels:
                    e = eff["levels"][lv]["metrics"][m]
                    mu = e["mean"] if e["mean"] is not None else np.nan
                    ci = e["ci95"] or [mu, mu]
                    means.append(mu)
                    lo.append(mu - ci[0])
                    hi.append(ci[1] - mu)
                x = np.arange(len(levels))
                colours = ["#555555" if lv == eff["baseline"] else "#1f77b4" for lv in levels]
                ax.bar(x, means, color=colours, alpha=0.8)
                ax.errorbar(x, means, yerr=[lo, hi], fmt="none", ecolor="black", capsize=4)
                if m in observed and observed[m] is not None:
                    ax.axhline(observed[m], ls="--", color="#d62728", lw=1.2, label="observed")
                    ax.legend(fontsize=7)
                ax.set_xticks(x, levels, rotation=20, fontsize=8)
                ax.set_title(m, fontsize=9)
                ax.grid(axis="y", alpha=0.3)
            fig.suptitle(f"{fname}: mean and 95 % CI per level (grey: baseline)", fontsize=10)
            fig.tight_layout()
            name = f"sweep_{fname}.png"
            fig.savefig(tmp / name, metadata={"Software": None})
            plt.close(fig)
            names.append(name)
    return names


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def report_html(report: dict, plots_dir: str, plots: list[str]) -> str:
    """``sweep_report.html``: one table per factor (level × metric) and the plots."""
    esc = html.escape
    spec = report["spec"]
    parts = ["<!doctype html><html><head><meta charset='utf-8'>",
             f"<title>sweep {esc(spec['name'])}</title>",
             "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse;"
             "font-size:12px}td,th{border:1px solid #ccc;padding:3px 6px;text-align:right}"
             "th{background:#eee}.sig{background:#ffe9a8}</style></head><body>",
             f"<h1>Sweep {esc(spec['name'])} — {esc(str(report.get('site', '')))}</h1>",
             f"<p>{report['runs']['ok']} runs ok, {report['runs']['failed']} failed of "
             f"{report['runs']['total']}; design {esc(spec['design'])}, seeds "
             f"{esc(str(spec['seeds']))}, duration {esc(_fmt(spec['duration_s']))} s. "
             f"{esc(report['method']['ci'])}; {esc(report['method']['vs_baseline'])} "
             "(highlighted).</p>"]
    observed = report.get("observed", {}).get("columns", {})
    for fname, eff in report["effects"].items():
        parts.append(f"<h2>{esc(fname)} (baseline {esc(eff['baseline'])})</h2>")
        shown = f"sweep_{fname}.png"
        if shown in plots:
            parts.append(f"<p><img src='{esc(plots_dir)}/{esc(shown)}' alt='{esc(fname)}'></p>")
        levels = list(eff["levels"])
        metrics = list(next(iter(eff["levels"].values()))["metrics"])
        parts.append("<table><tr><th>metric</th><th>observed</th>" + "".join(
            f"<th>{esc(lv)} (n={eff['levels'][lv]['runs']})</th>" for lv in levels) + "</tr>")
        for m in metrics:
            cells = []
            for lv in levels:
                e = eff["levels"][lv]["metrics"][m]
                ci = e["ci95"]
                text = _fmt(e["mean"]) + (f" [{_fmt(ci[0])}, {_fmt(ci[1])}]" if ci else "")
                vs = e.get("vs_baseline")
                cls = ""
                if vs and vs["diff"] is not None:
                    text += f"<br>Δ {_fmt(vs['diff'])}"
                    if vs["ci95"]:
                        text += f" [{_fmt(vs['ci95'][0])}, {_fmt(vs['ci95'][1])}]"
                    cls = " class='sig'" if vs.get("significant") else ""
                cells.append(f"<td{cls}>{text}</td>")
            parts.append(f"<tr><th>{esc(m)}</th><td>{esc(_fmt(observed.get(m)))}</td>"
                         + "".join(cells) + "</tr>")
        parts.append("</table>")
    if not report["effects"]:
        parts.append("<p>No factor has more than one level: nothing to compare.</p>")
    parts.append("</body></html>\n")
    return "\n".join(parts)


def write_report_html(path: Path, report: dict, plots_dir: str, plots: list[str]) -> Path:
    return atomic_write_text(path, report_html(report, plots_dir, plots))
