"""``citysim-twin report``: one static report.html per site folder; it parses, every image and
link it names exists, every text is escaped, no script."""

from __future__ import annotations

import json
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote

import pytest

from citysim_twin import pipeline
from citysim_twin.cli import main
from citysim_twin.errors import UserInputError
from citysim_twin.scenario import load_scenario

HOSTILE = '<script>alert("x")</script> & "quotes"'


class Page(HTMLParser):
    """Collects tags, image sources, link targets and the visible text."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[str] = []
        self.images: list[str] = []
        self.links: list[str] = []
        self.text: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        attrs = dict(attrs)
        if tag == "img":
            self.images.append(attrs["src"])
        if tag == "a" and attrs.get("href"):
            self.links.append(attrs["href"])

    def handle_data(self, data):
        self.text.append(data)


@pytest.fixture(scope="module")
def site_folder(tmp_path_factory) -> Path:
    """A site folder with a plot run (real), a replay report with hostile text and a cosim
    sub-folder."""
    out = tmp_path_factory.mktemp("out")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CITYSIM_TWIN_CACHE", str(tmp_path_factory.mktemp("cache")))
        pipeline.plot(pipeline.PlotJob("intersection_a", out=out,
                                       data=load_scenario("intersection_a").sample_dir,
                                       what=("map", "classes", "turning"), network=False))
    folder = out / "intersection_a"
    (folder / "replay_report.json").write_text(json.dumps({
        "mode": HOSTILE, "vehicles_observed": 12, "vehicles_replayed": 12, "vehicles_lost": 0,
        "synthetic_input": True}))
    (folder / "replay_tracks.parquet").write_bytes(b"not really parquet")
    (folder / "cosim").mkdir()
    (folder / "cosim" / "cosim_report.json").write_text(json.dumps({"steps": 10, "egos": 1}))
    (folder / "cosim" / "ego tracks #1.parquet").write_bytes(b"x")
    return folder


def _parse(page: Path) -> Page:
    parser = Page()
    parser.feed(page.read_text(encoding="utf-8"))
    parser.close()
    return parser


def test_report_collects_every_run_and_every_link_exists(site_folder, capsys):
    assert main(["-q", "report", "intersection_a", "--out", str(site_folder.parent)]) == 0
    page = site_folder / "report.html"
    parsed = _parse(page)
    assert "script" not in parsed.tags
    assert parsed.tags.count("img") == len(parsed.images) >= 3
    for src in parsed.images + parsed.links:
        if src.startswith("#"):
            continue
        assert not src.startswith(("/", "http")), src  # relative: the folder can move
        assert (site_folder / unquote(src)).is_file(), src
    figures = json.loads((site_folder / "plot_report.json").read_text())["figures"]
    assert {f["file"] for f in figures} <= set(parsed.images)
    text = "".join(parsed.text)
    assert HOSTILE in text  # shown as text, escaped in the source
    assert HOSTILE not in page.read_text(encoding="utf-8")
    assert "SYNTHETIC" in text
    for kind in ("plot", "replay", "cosim"):
        assert f"{kind} " in text or kind in text
    assert "cosim/ego%20tracks%20%231.parquet" in parsed.links
    assert "report.html" in capsys.readouterr().out
    assert not list(site_folder.glob(".*tmp"))


def test_embedded_images_make_one_file(site_folder):
    result = pipeline.report(pipeline.ReportJob("intersection_a", out=site_folder.parent,
                                                embed=True))
    parsed = _parse(result.page)
    assert parsed.images and all(s.startswith("data:image/png;base64,") for s in parsed.images)
    kinds = sorted(r["kind"] for r in result.report["runs"])
    assert kinds == ["cosim", "plot", "replay"]
    assert result.outputs == {"html": result.page}


def test_no_site_folder_or_no_runs_is_bad_input(tmp_path, capsys):
    with pytest.raises(UserInputError, match="no such site folder"):
        pipeline.report(pipeline.ReportJob("intersection_a", out=tmp_path))
    (tmp_path / "intersection_a").mkdir()
    assert main(["report", "intersection_a", "--out", str(tmp_path)]) == 2
    assert "no run reports" in capsys.readouterr().err.replace("\n", "")
