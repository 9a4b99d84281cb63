"""The README's "Using it as a library" snippet runs as written (real SUMO, bundled sample)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _library_snippet() -> str:
    text = README.read_text(encoding="utf-8")
    section = text[text.index("## Using it as a library"):]
    match = re.search(r"```python\n(.*?)```", section, re.S)
    assert match, "no python block in the README's library section"
    return match.group(1)


def test_snippet_uses_the_pipeline():
    code = _library_snippet()
    compile(code, "README.md", "exec")
    assert "from citysim_twin import pipeline" in code


@pytest.mark.slow
def test_snippet_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    exec(compile(_library_snippet(), "README.md", "exec"), {"__name__": "readme"})
    out = capsys.readouterr().out
    assert "fitted" in out and (tmp_path / "out" / "intersection_a" / "replay_report.json").is_file()
