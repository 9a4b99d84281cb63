"""resolve_recording: --data wins, else the cached standard sample (generated once), else bundled."""

from __future__ import annotations

import re

import pytest

from citysim_twin.errors import UserInputError
from citysim_twin.pipeline.recordings import (
    is_standard_sample,
    resolve_recording,
    standard_sample_dir,
)
from citysim_twin.scenario import load_scenario


def _short_copy(tmp_path, minutes: float):
    """intersection_a with a short standard sample (paths made absolute)."""
    src = load_scenario("intersection_a").path
    text = src.read_text()
    text = re.sub(r'= "((?:\.\./|samples/)[^"]+)"', lambda m: f'= "{(src.parent / m[1]).resolve()}"', text)
    text = text.replace("minutes = 10 ", f"minutes = {minutes} ")
    p = tmp_path / "intersection_a.toml"
    p.write_text(text)
    return load_scenario(p)


def test_data_dir_wins_and_must_exist(tmp_path):
    sc = load_scenario("intersection_a")
    assert resolve_recording(sc, tmp_path) == tmp_path
    with pytest.raises(UserInputError, match="not found"):
        resolve_recording(sc, tmp_path / "missing")


def test_bundled_sample_is_not_a_standard_sample():
    sc = load_scenario("intersection_a")
    assert not is_standard_sample(sc.sample_dir, sc)  # 60 s at a lighter demand


def test_site_without_synthesize_settings_needs_data():
    with pytest.raises(UserInputError, match="--data"):
        resolve_recording(load_scenario("freeway_b"))


@pytest.mark.slow
def test_standard_sample_generated_once_into_the_cache(tmp_path, caplog, monkeypatch):
    monkeypatch.setenv("CITYSIM_TWIN_CACHE", str(tmp_path / "cache"))  # not the session cache
    sc = _short_copy(tmp_path, 0.2)
    caplog.set_level("INFO", logger="citysim_twin")
    first = resolve_recording(sc)
    assert first == standard_sample_dir(sc) and is_standard_sample(first, sc)
    assert any("SYNTHETIC sample" in r.message for r in caplog.records)
    stamp = (first / "metadata.json").stat().st_mtime_ns
    caplog.clear()
    assert resolve_recording(sc) == first
    assert (first / "metadata.json").stat().st_mtime_ns == stamp  # reused, not regenerated
    assert not any("generating" in r.message for r in caplog.records)
    # a rebuilt network (different net file hash) makes the sample stale
    import json

    meta_path = first / "metadata.json"
    meta = json.loads(meta_path.read_text())
    meta["network"]["net_file_sha256"] = "0" * 64
    meta_path.write_text(json.dumps(meta))
    caplog.clear()
    assert resolve_recording(sc) == first
    assert any("network changed" in r.message for r in caplog.records)
    assert json.loads(meta_path.read_text())["network"]["net_file_sha256"] != "0" * 64
