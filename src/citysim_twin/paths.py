"""Where bundled data (``scenarios/``, ``networks/``) and the per-user cache live.

From a checkout (or an editable install) the folders are the repository's top-level
``scenarios/`` and ``networks/``; a wheel carries copies under ``citysim_twin/_bundled/``.
``CITYSIM_TWIN_HOME`` overrides both (a folder holding ``scenarios/`` and ``networks/``).
The cache (sample recordings, parsed-track cache) is ``$CITYSIM_TWIN_CACHE`` or
``$XDG_CACHE_HOME/citysim-twin`` (default ``~/.cache/citysim-twin``).
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent


@lru_cache(maxsize=1)
def bundled_root() -> Path:
    """The folder that holds ``scenarios/`` and ``networks/``."""
    override = os.environ.get("CITYSIM_TWIN_HOME")
    candidates = []
    if override:
        candidates.append(Path(override))
    candidates += [_PACKAGE_DIR / "_bundled", _PACKAGE_DIR.parents[1]]
    for candidate in candidates:
        if (candidate / "scenarios").is_dir():
            return candidate
    raise FileNotFoundError(
        "citysim-twin cannot find its bundled 'scenarios/' folder (looked in: "
        + ", ".join(str(c) for c in candidates)
        + "); reinstall the package or set CITYSIM_TWIN_HOME"
    )


def scenarios_dir() -> Path:
    """Folder of ``<site>.toml`` scenario files and bundled samples."""
    return bundled_root() / "scenarios"


def networks_dir() -> Path:
    """Folder of network inputs (``networks/<site>/``)."""
    return bundled_root() / "networks"


def cache_dir() -> Path:
    """Per-user cache folder (created on demand)."""
    env = os.environ.get("CITYSIM_TWIN_CACHE")
    if env:
        root = Path(env)
    else:
        root = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "citysim-twin"
    root.mkdir(parents=True, exist_ok=True)
    return root
