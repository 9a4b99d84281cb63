"""Shared pytest fixtures. Tests never touch the user's real cache or ../shared."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Point the per-user cache at a per-session temp folder."""
    cache = tmp_path_factory.getbasetemp() / "citysim-twin-cache"
    cache.mkdir(exist_ok=True)
    monkeypatch.setenv("CITYSIM_TWIN_CACHE", str(cache))
    yield
