"""The non-USD outputs: OpenDRIVE via ``netconvert --opendrive-output`` of the same net (for
CARLA), and binary glTF (``.glb``, Y up as glTF requires) of the same scene via trimesh."""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np

from citysim_twin.errors import ExternalToolError
from citysim_twin.export.scene import MATERIALS, Scene
from citysim_twin.fileio import sha256_file
from citysim_twin.network.netconvert import run_netconvert

log = logging.getLogger(__name__)

Z_UP_TO_Y_UP = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], float)
"""(x, y, z) → (x, z, −y): local east stays +X, up becomes +Y, north becomes −Z."""


def write_opendrive(net_file: Path, out: Path, net_offset: tuple[float, float]) -> Path:
    """OpenDRIVE of ``net_file`` at ``out``, in the export's local frame.

    netconvert writes road geometry in net coordinates but the ``<geoReference>`` as the bare
    proj string, so the net is shifted by −netOffset on the way (then both agree, and agree with
    the USD). The generated-on comment and header date are replaced by a fixed provenance line,
    so the same net gives the same bytes.
    """
    raw = out.with_name(out.name + ".raw")
    run_netconvert(
        ["--sumo-net-file", str(Path(net_file).resolve()), "--opendrive-output", str(raw.resolve()),
         "--offset.x", repr(-float(net_offset[0])), "--offset.y", repr(-float(net_offset[1])),
         "--output.original-names"],
        cwd=raw.parent, what=f"OpenDRIVE export of {net_file}")
    if not raw.is_file():
        raise ExternalToolError(f"netconvert wrote no OpenDRIVE file for {net_file}")
    text = raw.read_text(encoding="utf-8")
    raw.unlink()
    note = (f"<!-- OpenDRIVE of {Path(net_file).name} (sha256 {sha256_file(net_file)[:16]}) by "
            "netconvert; coordinates: local tmerc metres = SUMO net - netOffset -->")
    text = re.sub(r"<!-- generated on .*?-->", note, text, count=1, flags=re.S)
    text = re.sub(r'(<header\b[^>]*?\sdate=")[^"]*(")', r"\g<1>\g<2>", text, count=1)
    out.write_text(text, encoding="utf-8")
    return out


def write_gltf(scene: Scene, out: Path) -> Path:
    """Binary glTF of the scene: one mesh per material (Y up)."""
    import trimesh  # noqa: PLC0415 (trimesh: ~0.7 s: CLI start-up)
    from trimesh.visual.material import PBRMaterial  # noqa: PLC0415 (trimesh: ~0.7 s: CLI start-up)

    by_mat: dict[str, list] = {}
    for part in scene.parts:
        if part.mesh.n_faces:
            by_mat.setdefault(part.material, []).append(part.mesh)
    tscene = trimesh.Scene()
    for name in sorted(by_mat):
        meshes = by_mat[name]
        base = np.cumsum([0] + [len(m.points) for m in meshes[:-1]])
        verts = np.concatenate([m.points for m in meshes])
        faces = np.concatenate([m.tris + b for m, b in zip(meshes, base)])
        rgb, rough = MATERIALS[name]
        material = PBRMaterial(
            name=name, baseColorFactor=[*rgb, 1.0], roughnessFactor=rough, metallicFactor=0.0,
            doubleSided=False,
        )
        mesh = trimesh.Trimesh(
            vertices=verts, faces=faces, process=False,
            visual=trimesh.visual.TextureVisuals(material=material),
        )
        mesh.apply_transform(Z_UP_TO_Y_UP)
        tscene.add_geometry(mesh, node_name=name, geom_name=name)
    data = tscene.export(file_type="glb")
    out.write_bytes(data)
    return out
