"""Calibration outputs: SUMO vTypes per class, spacing plots, the per-pair checkpoint.

* ``<site>.vtypes.add.xml`` — one ``<vType>`` per vehicle class, ``id`` = the class name used by
  the synthesizer and replay (``car``, ``suv``, ``truck``, ``bus``; SUMO ``vClass`` set so replay
  can also find them by SUMO class; ``passenger`` repeats ``car`` under the SUMO class name),
  ``carFollowModel`` and the fitted + fixed attributes.
  Classes without enough pairs get their group's or the global fit (said in a comment).
* ``calibration_plots/`` — observed vs simulated gap of sample validation pairs (matplotlib Agg).
* ``.checkpoint/calibration-<key>.jsonl`` — one JSON line per finished pair, appended as chunks
  finish; a rerun with the same inputs and settings skips those pairs. Removed after success.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from citysim_twin.calibration.fit import PairFit
from citysim_twin.calibration.models import ModelSpec
from citysim_twin.fileio import atomic_dir, atomic_write_text
from citysim_twin.tracks import SUMO_VCLASS, VEHICLE_CLASSES

log = logging.getLogger(__name__)

CLASSES = VEHICLE_CLASSES
"""Classes that always get a vType, observed or not."""


def vtypes_xml(
    model: ModelSpec, params: dict[str, dict[str, float]], lengths: dict[str, float],
    sources: dict[str, str], site: str,
) -> str:
    """The ``<additional>`` file text; ``params[cls]`` = fitted attributes of each class,
    ``sources[cls]`` = the estimate they come from (the class, its group or ``global``)."""
    lines = [
        "<?xml version='1.0' encoding='UTF-8'?>",
        f"<!-- citysim-twin calibrate {site}: car-following model {model.sumo_model}, "
        "one vType per vehicle class -->",
        "<additional>",
    ]
    for cls in sorted(params):
        attrs = {
            "id": cls, "vClass": SUMO_VCLASS.get(cls, "passenger"),
            "carFollowModel": model.sumo_model,
        }
        if cls in lengths:
            attrs["length"] = f"{lengths[cls]:.2f}"
        values = dict(params[cls]) | dict(model.fixed)
        attrs |= {k: f"{values[k]:.4g}" for k in sorted(values)}
        if sources.get(cls, cls) != cls:
            lines.append(f"    <!-- {cls}: too few pairs; parameters of {sources[cls]} -->")
        body = " ".join(f"{k}={quoteattr(str(v))}" for k, v in attrs.items())
        lines.append(f"    <vType {body}/>")
    if "car" in params and "passenger" not in params:
        # replay looks vTypes up by class name, then by SUMO vClass name: 'passenger' = car
        lines.append("    <!-- passenger: the car parameters under the SUMO vClass name -->")
        body = lines[[i for i, ln in enumerate(lines) if 'id="car"' in ln][0]]
        lines.append(body.replace('id="car"', 'id="passenger"'))
    lines.append("</additional>\n")
    return "\n".join(lines)


def write_plots(folder: Path, panels: list[dict]) -> list[str]:
    """One PNG per panel (keys ``pair``, ``t``, ``observed``, ``curves`` {label: gap}); atomic."""
    import matplotlib  # noqa: PLC0415 (matplotlib: ~0.3 s with pyplot: CLI start-up)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415 (matplotlib: ~0.3 s with pyplot: CLI start-up)

    names = []
    with atomic_dir(folder) as tmp:
        for i, p in enumerate(panels):
            fig, ax = plt.subplots(figsize=(7, 3.2), dpi=100)
            ax.plot(p["t"], p["observed"], color="black", lw=1.5, label="observed (smoothed)")
            for label, gap in p["curves"].items():
                ax.plot(p["t"], gap, lw=1.2, label=label)
            ax.set_xlabel("time since episode start [s]")
            ax.set_ylabel("gap [m]")
            ax.set_title(f"pair {p['pair']} ({p['class']})", fontsize=9)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
            fig.tight_layout()
            name = f"pair_{i:02d}.png"
            fig.savefig(tmp / name, metadata={"Software": None})
            plt.close(fig)
            names.append(name)
    return names


class Checkpoint:
    """Append-only JSON-lines file of finished :class:`PairFit` results for one run key."""

    def __init__(self, folder: Path, key: str):
        self.path = Path(folder) / f"calibration-{key}.jsonl"

    def load(self) -> dict[str, PairFit]:
        """Finished pairs (a torn last line from an interruption is ignored)."""
        done: dict[str, PairFit] = {}
        if not self.path.is_file():
            return done
        for line in self.path.read_text(encoding="utf-8").splitlines():
            try:
                fit = PairFit.from_json(json.loads(line))
            except (ValueError, TypeError):
                continue
            done[fit.pair_id] = fit
        return done

    def append(self, fits: list[dict]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        text = "".join(json.dumps(f, sort_keys=True, allow_nan=True) + "\n" for f in fits)
        with open(self.path, "a", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)
        try:
            self.path.parent.rmdir()
        except OSError:
            pass


def pairs_table_csv(rows: list[dict]) -> str:
    """Per-pair results as CSV text (stable column order)."""
    if not rows:
        return ""
    cols = list(rows[0])
    out = [",".join(cols)]
    for r in rows:
        out.append(",".join(_cell(r[c]) for c in cols))
    return "\n".join(out) + "\n"


def _cell(v) -> str:
    if isinstance(v, float):
        return "" if not np.isfinite(v) else f"{v:.6g}"
    return str(v)


def write_text(path: Path, text: str) -> Path:
    return atomic_write_text(path, text)
