"""vType files of a sweep: a calibrated ``<site>.vtypes.add.xml`` checked, parameter draws from
a calibration's bootstrap written, the AV vType of an ``av_share`` level written.

A bootstrap draw k rewrites the calibrated file's fitted attributes: each class's parameter is
drawn from a normal distribution with the calibration's median ``value`` and bootstrap
``std_error`` (``calibration_report.json`` → ``params``), clipped to its bootstrap ``ci95``,
with ``numpy.random.default_rng([draw, 7])`` — the same draw everywhere.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from citysim_twin.errors import UserInputError

DRAW_STREAM = 7


def read_vtypes(path: Path, key: str) -> ET.Element:
    """The root of the parsed vType file (an ``<additional>`` with at least one ``<vType id=…>``), else
    ``UserInputError`` naming the file and the spec key."""
    if not path.is_file():
        raise UserInputError(f"{path}: vType file not found (spec key '{key}')")
    try:
        tree = ET.parse(path)
    except (ET.ParseError, OSError, UnicodeDecodeError) as exc:
        raise UserInputError(f"{path}: not a valid vType XML file ({exc}) (spec key '{key}')") from None
    root = tree.getroot()
    if root is None or root.tag != "additional" or not [v for v in root.iter("vType")
                                                        if v.get("id")]:
        raise UserInputError(f"{path}: no <vType id=...> inside an <additional> root "
                             f"(spec key '{key}')")
    return root


def write_bootstrap_draw(vtypes: Path, report: Path, draw: int, out: Path, key: str) -> dict:
    """Write draw ``draw`` of the calibrated parameters into ``out``; returns the drawn values."""
    root = read_vtypes(vtypes, f"{key}.file")
    try:
        params = json.loads(report.read_text(encoding="utf-8"))["params"]
    except FileNotFoundError:
        raise UserInputError(f"{report}: calibration report not found (spec key "
                             f"'{key}.calibration_report')") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UserInputError(f"{report}: not a calibration report with 'params' ({exc}) (spec "
                             f"key '{key}.calibration_report')") from None
    rng = np.random.default_rng([int(draw), DRAW_STREAM])
    drawn: dict[str, dict[str, float]] = {}
    for vt in root.iter("vType"):
        cls = vt.get("id", "")
        source = params.get(cls) or params.get("global") or {}
        for name in sorted(source):
            est = source[name]
            try:
                value, se = float(est["value"]), float(est["std_error"])
                lo, hi = (float(x) for x in est["ci95"])
            except (KeyError, TypeError, ValueError):
                raise UserInputError(f"{report}: params.{cls}.{name} lacks value/std_error/ci95 "
                                     f"(spec key '{key}.calibration_report')") from None
            if vt.get(name) is None or not all(map(math.isfinite, (value, se, lo, hi))):
                continue
            x = float(np.clip(rng.normal(value, se), lo, hi)) if se > 0 else value
            vt.set(name, f"{x:.4g}")
            drawn.setdefault(cls, {})[name] = float(f"{x:.4g}")
    out.write_text("<?xml version='1.0' encoding='UTF-8'?>\n"
                   f"<!-- bootstrap draw {draw} of {vtypes.name} ({report.name}) -->\n"
                   + ET.tostring(root, encoding="unicode") + "\n", encoding="utf-8")
    return drawn


def write_av_vtype(vtype_id: str, attrs: dict, out: Path) -> None:
    """An ``<additional>`` with one passenger-class vType ``vtype_id`` of ``attrs``."""
    body = " ".join(f"{k}={quoteattr(str(v))}" for k, v in sorted(attrs.items())
                    if k not in ("id", "vClass"))
    out.write_text("<additional>\n"
                   f'    <vType id={quoteattr(vtype_id)} vClass="passenger" {body}/>\n'
                   "</additional>\n", encoding="utf-8")
