"""Which recording a command works on: the user's CitySim folder, else the synthetic sample.

:func:`resolve_recording` is the single answer to "which data?" for ``info``, ``replay``,
``conflicts`` and ``calibrate``: ``--data DIR`` when given (a recording of another dataset —
:mod:`citysim_twin.pipeline.datasets` — only with its own site); the site's own recording
(``[data] recording``, e.g. a dataset site's converted one); otherwise the site's **10-minute
synthetic sample** in the per-user cache (``<cache>/samples/<site>/``), generated on first need
(one notice, a progress bar, one to two minutes); if it cannot be generated, the bundled short
sample ``scenarios/samples/<site>/``. Both samples are SUMO output, labelled synthetic.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from citysim_twin.errors import CitySimTwinError, UserInputError, display_path
from citysim_twin.fileio import sha256_file
from citysim_twin.network import ensure_network
from citysim_twin.paths import cache_dir
from citysim_twin.pipeline.datasets import (
    dataset_site,
    dataset_source,
    is_dataset_reference,
    is_dataset_site,
)
from citysim_twin.scenario import Scenario
from citysim_twin.synth.config import load_synth_config
from citysim_twin.synth.synthesize import FORMAT_VERSION, synthesize

log = logging.getLogger(__name__)


def standard_sample_dir(scenario: Scenario) -> Path:
    """Where the standard (10-minute) synthetic sample of a site lives: ``<cache>/samples/<site>``."""
    return cache_dir() / "samples" / scenario.name


def standard_options(scenario: Scenario) -> dict:
    """What makes a sample the standard one: site config minutes/seed/noise, demand scale 1."""
    cfg = load_synth_config(scenario)
    return {"format_version": FORMAT_VERSION, "minutes": cfg.minutes, "seed": cfg.seed,
            "noise": cfg.noise.describe(), "demand_scale": 1.0}


def is_standard_sample(folder: Path, scenario: Scenario) -> bool:
    """True when ``folder`` holds a complete standard synthetic sample of ``scenario``."""
    meta_path = folder / "metadata.json"
    if not meta_path.is_file():
        return False
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    want = standard_options(scenario)
    have = {"format_version": meta.get("format_version"), "minutes": meta.get("minutes"),
            "seed": meta.get("seed"), "noise": meta.get("noise"),
            "demand_scale": meta.get("config", {}).get("demand_scale")}
    if meta.get("synthetic") is not True or meta.get("site") != scenario.name or have != want:
        return False
    return all((folder / rel).is_file() for rel in meta.get("files_sha256", {}))


def _made_on_current_network(folder: Path, scenario: Scenario) -> bool:
    """True unless the site network was rebuilt since the sample was generated.

    When the network cannot be built now, the existing sample is kept (with a warning).
    """
    try:
        built = ensure_network(scenario)
    except CitySimTwinError as exc:
        log.warning("cannot check the %s network (%s); using the cached sample", scenario.name, exc)
        return True
    meta = json.loads((folder / "metadata.json").read_text(encoding="utf-8"))
    same = meta.get("network", {}).get("net_file_sha256") == sha256_file(built.net_file)
    if not same:
        log.info("the %s network changed since its synthetic sample was made", scenario.name)
    return same


def require_recording(scenario: Scenario) -> None:
    """Raise the user error of a site whose data the package does not ship, given no ``--data``."""
    if scenario.requires_data:
        raise UserInputError(
            f"site '{scenario.name}' ({scenario.paper_name}) needs your recording: the package ships "
            f"no data of it (no lane polygons, no sample). Give your CitySim folder with --data "
            f"FOLDER (folder {' or '.join(repr(n) for n in scenario.folder_names)}), e.g. "
            f"citysim-twin info {scenario.name} --data /data/CitySim/{scenario.repo_name}")


def resolve_recording(scenario: Scenario, data_dir: str | Path | None = None) -> Path:
    """The recording folder (or file) a command should read.

    ``data_dir`` (a real CitySim folder or file) wins. Otherwise the standard synthetic sample,
    generated into the cache on first need; if generation fails, the bundled short sample.
    """
    if data_dir is not None and is_dataset_reference(data_dir):
        ds = dataset_site(data_dir)
        if ds.scenario.name != scenario.name:
            raise UserInputError(
                f"{display_path(Path(str(data_dir)))}: a {ds.info.get('format')} recording; give "
                f"it as the SITE (e.g. `citysim-twin info {data_dir}`) so that its own frame and "
                f"lanes are used, not site '{scenario.name}'")
        return ds.recording
    if data_dir is None and scenario.recording_dir is not None:
        if is_dataset_site(scenario):
            source = dataset_source(scenario)
            log.info("%s: %s, the %s recording converted to this site (%s)", scenario.name,
                     display_path(source) if source is not None else "?", scenario.paper_name,
                     display_path(scenario.recording_dir))
        if not scenario.recording_dir.exists():
            raise UserInputError(f"{display_path(scenario.recording_dir)}: the site's recording "
                                 f"([data] recording in {display_path(scenario.path)}) is missing")
        return scenario.recording_dir
    if data_dir is not None:
        p = Path(data_dir)
        if not p.exists():
            raise UserInputError(f"{display_path(p)}: recording folder or file not found (--data)")
        return p
    require_recording(scenario)
    cached = standard_sample_dir(scenario)
    if is_standard_sample(cached, scenario) and _made_on_current_network(cached, scenario):
        return cached
    bundled = scenario.sample_dir
    has_config = bool(scenario.section("synthesize"))
    if has_config:
        log.info("No recording given (--data): generating the 10-minute SYNTHETIC sample of %s "
                 "into %s (first use only).", scenario.name, cached)
        try:
            synthesize(scenario, cached)
            return cached
        except CitySimTwinError as exc:
            if not (bundled and bundled.is_dir()):
                raise
            log.warning("could not generate the synthetic sample (%s); using the bundled short "
                        "sample %s", exc, bundled)
    if bundled and bundled.is_dir():
        log.info("Using the bundled short SYNTHETIC sample %s.", bundled)
        return bundled
    raise UserInputError(
        f"site '{scenario.name}' has no synthetic sample; give a CitySim recording with --data DIR"
    )
