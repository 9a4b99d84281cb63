"""Hostile and broken OSM extracts through ``citysim-twin build`` (issue 14, items 2, 6 and 9).

Each case runs the real CLI in a child process under the corpus's memory limit
(:func:`conftest.run_cli`) and checks the exit code, that the message names the USER's file
(never the temporary plain copy), the peak memory and that nothing was left in the output
folder or beside it (the hidden staging folder):

* an ``.osm.gz`` decompression bomb (2 MB expanding to 2 GiB) is refused within the bounded
  decompression limits (``CITYSIM_TWIN_MAX_DECOMPRESSED_*``) and never written out in full;
* an empty file, a non-XML file, truncated XML;
* node coordinates outside WGS84 (latitude 95 or 1e308, longitude 200), found while streaming;
* an extract with no drivable roads (exit 2 with what it does contain);
* an extract that does not cover the site; a regular ``.osm.gz`` still builds.
"""

from __future__ import annotations

import gzip
import re
import zlib
from pathlib import Path

import pytest
from conftest import MEMORY_LIMIT_BYTES, CliRun, leftovers

from citysim_twin.paths import networks_dir

SITE = "intersection_a"
OSM = networks_dir() / SITE / f"{SITE}.reconstruction.osm"
TEMPE = Path(__file__).parents[1] / "data" / "osm" / "osm2streets_tempe_split.osm"
PEAK_MB = MEMORY_LIMIT_BYTES / 2**20


def build(cli, osm: Path | str, **kw) -> CliRun:
    return cli("build", "--osm", osm, "--name", "plain", "--out", "out", **kw)


def assert_refused(run: CliRun, tmp_path: Path, *needles: str) -> None:
    """Exit 2 naming the user's file, bounded memory, nothing under ``out/`` (staging too)."""
    run.assert_user_error(*needles)
    assert "input.osm" not in run.output, run.output  # the temporary copy is never named
    assert run.peak_mb is not None and run.peak_mb < PEAK_MB, run.peak_mb
    assert leftovers(tmp_path / "out") == []


def gzip_bomb(path: Path, expanded_bytes: int, head: bytes) -> None:
    """A valid gzip of ``head`` followed by OSM nodes, ``expanded_bytes`` in all, written
    quickly: after a full flush every further 1 MiB block compresses to the same bytes."""
    node = b'<node id="1" lat="28.5977" lon="-81.2077"/>\n'
    block = node * ((1 << 20) // len(node))
    comp = zlib.compressobj(9, zlib.DEFLATED, 31)
    first = comp.compress(head) + comp.flush(zlib.Z_FULL_FLUSH)
    repeat = comp.compress(block) + comp.flush(zlib.Z_FULL_FLUSH)
    blocks = (expanded_bytes - len(head)) // len(block)
    crc = zlib.crc32(head)
    for _ in range(blocks):
        crc = zlib.crc32(block, crc)
    size = len(head) + blocks * len(block)
    with open(path, "wb") as fh:
        fh.write(first)
        fh.write(repeat)
        for _ in range(blocks - 1):
            fh.write(repeat)
        fh.write(b"\x03\x00")  # final empty block, then the gzip trailer
        fh.write(crc.to_bytes(4, "little") + (size & 0xFFFFFFFF).to_bytes(4, "little"))


def test_osm_gz_bomb_is_refused_without_filling_the_disk(cli, tmp_path):
    bomb = tmp_path / "bomb.osm.gz"
    gzip_bomb(bomb, 2 * 1024**3, b"<?xml version='1.0'?>\n<osm version=\"0.6\">\n")
    assert bomb.stat().st_size < 10 * 1024**2  # the corpus bound: inputs below 10 MB
    run = build(cli, bomb, file_size_limit=512 * 1024**2)  # writing 2 GiB would fail loudly
    assert_refused(run, tmp_path, "bomb.osm.gz", "decompression bomb")


def test_osm_gz_limits_are_overridable(cli, tmp_path):
    small = tmp_path / "small.osm.gz"
    small.write_bytes(gzip.compress(OSM.read_bytes()))
    run = build(cli, small, env={"CITYSIM_TWIN_MAX_DECOMPRESSED_BYTES": "1000"})
    assert_refused(run, tmp_path, "small.osm.gz", "CITYSIM_TWIN_MAX_DECOMPRESSED_BYTES")
    ok = build(cli, small)  # a regular .osm.gz builds
    assert ok.code == 0, ok.output
    assert (tmp_path / "out" / "plain" / "plain.net.xml").is_file()


UNREADABLE = {"empty": b"", "not_xml": b"this is not XML at all\n\x00\x01",
              "truncated": OSM.read_bytes()[:5000]}


@pytest.mark.parametrize("kind", sorted(UNREADABLE))
def test_unreadable_osm_names_the_users_file(cli, tmp_path, kind):
    osm = tmp_path / f"{kind}.osm"
    osm.write_bytes(UNREADABLE[kind])
    assert_refused(build(cli, osm), tmp_path, f"{kind}.osm", "OSM")


@pytest.mark.parametrize("attr, value", [("lat", "95"), ("lat", "1e308"), ("lon", "200"),
                                         ("lat", "nan")])
def test_node_coordinates_outside_wgs84(cli, tmp_path, attr, value):
    text = OSM.read_text()
    text, n = re.subn(rf'(<node id="7" [^>]*{attr}=")[^"]*"', rf'\g<1>{value}"', text, count=1)
    assert n == 1
    osm = tmp_path / "far.osm"
    osm.write_text(text)
    assert_refused(build(cli, osm), tmp_path, "far.osm", f"{attr}", "node 7", value)


def test_extract_without_drivable_roads(cli, tmp_path):
    text = re.sub(r'k="highway" v="primary"', 'k="highway" v="footway"', OSM.read_text())
    osm = tmp_path / "paths.osm"
    osm.write_text(text)
    assert_refused(build(cli, osm), tmp_path, "no drivable roads in", "paths.osm", "footway ×16")


def test_extract_not_covering_the_site(cli, tmp_path):
    run = cli("build", SITE, "--osm", TEMPE, "--out", "out")
    assert_refused(run, tmp_path, "osm2streets_tempe_split.osm", "does not cover")
