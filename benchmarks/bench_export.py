"""Benchmark: 3D base-map export (USD + OpenDRIVE + glTF) and the vectorised meshing.

Measures, each export in a fresh subprocess (imports included, as a user runs it):

* ``intersection_a`` — ``export_network`` of the built Intersection A network (all formats);
  target ≤ 5 s;
* ``grid25`` — a 25×25-junction ``netgenerate`` grid (2 lanes each way, 100 m blocks, guessed
  signals), USD only and all formats; target ≤ 10 s (USD);
* meshing of the grid: ``scene.build_scene`` (vectorised: every lane, junction, marking, stop
  line and signal prop, split into per-lane/per-junction meshes) against ``baseline`` — the same
  content built with a straightforward per-lane, per-vertex Python loop (one shapely call per
  junction): ``meshing`` ratio (reported), and ``mesh_and_write`` — meshing plus USD authoring,
  vectorised + ``Sdf`` in one change block against the loop + the plain ``Usd`` API per prim
  (lanes and junctions only: less work). Both ratios are reported; the check is only ≥ 1
  (on the 2-point lanes of a grid a plain loop is already cheap).
  Meshing sides alternate (harness, ≥ 5 rounds).

Each export reports ``wall_s`` (checked against the targets) and ``cpu_s`` (CPU time of the
export, which a machine shared with other jobs inflates less), and the 1-minute load average.
Prints one JSON object (a markdown table on stderr); exit code 1 when a target is missed. Usage:
``python benchmarks/bench_export.py [--grid N] [--keep DIR] [--repeats 5]``.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from harness import Bench, Seconds

from citysim_twin.export import scene as sc
from citysim_twin.export.netgeom import read_net_geometry
from citysim_twin.export.pipeline import georef_info
from citysim_twin.export.scene import build_scene
from citysim_twin.export.usd_stage import write_stage
from citysim_twin.scenario import load_scenario

TARGETS = {"intersection_a_s": 5.0, "grid25_usd_s": 10.0, "mesh_and_write_speedup": 1.0}
"""Times are the issue's targets. The ratios are reported against the loop baseline; the only
ratio checked is that the vectorised path is not slower (see the module docstring)."""
BASELINE_MESHES: list = []
"""(group, name, vertices, triangles) of the last baseline meshing, for the baseline writer."""

EXPORT_SNIPPET = """
import json, sys, time
t0 = time.perf_counter()
from citysim_twin.export.pipeline import export_network
from citysim_twin.scenario import load_scenario
net, out, name, formats, site = sys.argv[1:6]
georef = load_scenario(site).georef if site != "-" else None
if name == "intersection_a":
    from citysim_twin.network import ensure_network
    built = ensure_network(site)
    net, georef = built.net_file, built.georef
    t0 = time.perf_counter()  # the build is not part of the export
c0 = time.process_time()
r = export_network(net, out, name, georef=georef, formats=tuple(formats.split(",")))
r.report["wall_s"] = time.perf_counter() - t0
r.report["cpu_s"] = time.process_time() - c0  # export only; a loaded machine inflates wall_s
print(json.dumps(r.report))
"""


def run_export(net: str, out: Path, name: str, formats: str, site: str) -> dict:
    proc = subprocess.run([sys.executable, "-c", EXPORT_SNIPPET, net, str(out), name, formats, site],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        return {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "failed"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _loop_strip(pts, half, lateral, dash=None, gap=None):
    """One polyline → (vertices, triangles), vertex by vertex (mitred offsets, dash breaks)."""
    if dash:
        period = dash + gap
        refined, s_acc = [pts[0]], 0.0
        for a, b in zip(pts[:-1], pts[1:]):
            seg = math.hypot(b[0] - a[0], b[1] - a[1])
            k = math.floor(s_acc / period)
            cuts = []
            while k * period <= s_acc + seg:
                for c in (k * period, k * period + dash):
                    if s_acc < c < s_acc + seg:
                        cuts.append(c)
                k += 1
            for c in sorted(cuts):
                f = (c - s_acc) / seg
                refined.append(tuple(a[i] + f * (b[i] - a[i]) for i in range(3)))
            refined.append(b)
            s_acc += seg
        pts = refined
    verts, tris, s = [], [], 0.0
    n = len(pts)
    for j, p in enumerate(pts):
        normals = []
        if j > 0:
            dx, dy = p[0] - pts[j - 1][0], p[1] - pts[j - 1][1]
            L = math.hypot(dx, dy)
            normals.append((-dy / L, dx / L))
            s += L
        if j < n - 1:
            dx, dy = pts[j + 1][0] - p[0], pts[j + 1][1] - p[1]
            L = math.hypot(dx, dy)
            normals.append((-dy / L, dx / L))
        nx = sum(v[0] for v in normals)
        ny = sum(v[1] for v in normals)
        L = math.hypot(nx, ny) or 1.0
        nx, ny = nx / L, ny / L
        cos_half = nx * normals[-1][0] + ny * normals[-1][1]
        stretch = 1.0 / max(cos_half, 1.0 / 3.0)
        for off in (lateral - half, lateral + half):
            verts.append((p[0] + nx * stretch * off, p[1] + ny * stretch * off, p[2], s))
        if j:
            mid = s - 0.5 * math.hypot(p[0] - pts[j - 1][0], p[1] - pts[j - 1][1])
            if not dash or (mid % (dash + gap)) < dash:
                b = 2 * (j - 1)
                tris += [(b, b + 2, b + 3), (b, b + 3, b + 1)]
    return verts, tris


def baseline_meshing(geom) -> tuple[int, float]:
    """The same scene content built item by item in Python loops: lane strips, lane lines
    (solid/dashed), stop lines, one shapely triangulation per junction, props per approach."""
    import shapely


    t0 = time.perf_counter()
    faces = 0
    meshes: list = []  # (group, name, vertices, triangles) per item, for the baseline writer
    lines, kept = geom.lanes.cleaned()
    kinds = geom.lane_kind[kept]
    shape = [lines.points[lines.starts[i]:lines.starts[i + 1]].tolist() for i in range(len(kept))]
    for i, k in enumerate(kept):
        v, t = _loop_strip(shape[i], geom.lane_width[k] / 2, 0.0)
        meshes.append(("Lanes", geom.lane_ids[k], v, t))
        faces += len(t)
    solid_w, solid_y, dashed = sc._marking_specs(geom, kept, kinds)
    for idx, lat in (solid_w, solid_y):
        for i, la in zip(idx, lat):
            faces += len(_loop_strip(shape[i], sc.MARKING_HALF_WIDTH, la)[1])
    for i, la in zip(*dashed):
        faces += len(_loop_strip(shape[i], sc.MARKING_HALF_WIDTH, la, sc.DASH_M, sc.GAP_M)[1])
    props = 0
    approaches: dict[str, list[int]] = {}
    for i, k in enumerate(kept):
        if geom.lane_tls[k] and kinds[i] == "road":
            pts = shape[i]
            length = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(pts[:-1], pts[1:]))
            a, b = pts[-2], pts[-1]
            seg = math.hypot(b[0] - a[0], b[1] - a[1])
            f0 = max(0.0, 1 - (sc.STOP_LINE_M[1] - sc.STOP_LINE_M[0]) / seg) if length else 0.0
            stop = [tuple(a[j] + f0 * (b[j] - a[j]) for j in range(3)), tuple(b)]
            faces += len(_loop_strip(stop, geom.lane_width[k] / 2 - 0.05, 0.0)[1])
            approaches.setdefault(geom.lane_edge[k], []).append(i)
    for lanes in approaches.values():
        props += 2 + len(lanes)
    for ring in geom.junction_rings:
        poly = shapely.make_valid(shapely.Polygon(ring))
        for part in getattr(poly, "geoms", [poly]):
            if part.geom_type == "Polygon" and part.area >= 0.05:
                tri = shapely.constrained_delaunay_triangles(part).geoms
                v = [(x, y, 0.0, 0.0) for t in tri for x, y in list(t.exterior.coords)[:3]]
                faces_j = [(3 * i, 3 * i + 1, 3 * i + 2) for i in range(len(tri))]
                meshes.append(("Junctions", f"j{len(meshes)}", v, faces_j))
                faces += len(tri)
    BASELINE_MESHES[:] = meshes
    return faces, time.perf_counter() - t0


def baseline_usd_write(meshes, path: Path) -> float:
    """Straightforward authoring: Usd API, one UsdGeom.Mesh per lane/junction, no change block."""
    from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdSemantics, UsdShade

    t0 = time.perf_counter()
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    mat = UsdShade.Material.Define(stage, "/World/Looks/asphalt")
    shader = UsdShade.Shader.Define(stage, "/World/Looks/asphalt/PreviewSurface")
    shader.CreateIdAttr("UsdPreviewSurface")
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    for group, name, verts, tris in meshes:
        mesh = UsdGeom.Mesh.Define(stage, f"/World/{group}/{Tf.MakeValidIdentifier(name)}_{id(verts)}")
        pts = [Gf.Vec3f(v[0], v[1], v[2]) for v in verts]
        mesh.CreatePointsAttr(pts)
        mesh.CreateFaceVertexCountsAttr([3] * len(tris))
        mesh.CreateFaceVertexIndicesAttr([i for t in tris for i in t])
        mesh.CreateNormalsAttr([Gf.Vec3f(0, 0, 1)] * len(tris))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.uniform)
        UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
            "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex
        ).Set([Gf.Vec2f(0.0, v[3]) for v in verts])
        mesh.CreateSubdivisionSchemeAttr("none")
        mesh.CreateExtentAttr(UsdGeom.PointBased.ComputeExtent(pts))
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)
        UsdSemantics.LabelsAPI.Apply(mesh.GetPrim(), "class").CreateLabelsAttr([group.lower()])
        mesh.GetPrim().CreateAttribute("sumo:id", Sdf.ValueTypeNames.String).Set(name)
    stage.GetRootLayer().Save()
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--grid", type=int, default=25, help="junctions per side of the grid")
    ap.add_argument("--keep", type=Path, help="keep outputs in this folder")
    ap.add_argument("--repeats", type=int, default=5, help="alternating meshing rounds (≥ 5)")
    ap.add_argument("--export-repeats", type=int, default=1, help="runs of each export")
    args = ap.parse_args()
    bench = Bench("export", target={"baseline/vectorised": TARGETS["mesh_and_write_speedup"]})
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_export_"))
    work.mkdir(parents=True, exist_ok=True)
    exports: dict = {}
    results: dict = {}
    try:
        grid = work / f"grid{args.grid}.net.xml"
        subprocess.run([shutil.which("netgenerate") or "netgenerate", "--grid", "--grid.number",
                        str(args.grid), "--grid.length", "100", "-L", "2", "--tls.guess",
                        "--no-warnings", "-o", str(grid)], check=True, capture_output=True)
        jobs = {"grid25_usd": (str(grid), "grid", "usd", "intersection_a"),
                "grid25_all": (str(grid), "grid", "usd,xodr,gltf", "intersection_a"),
                "intersection_a": ("-", "intersection_a", "usd,xodr,gltf", "intersection_a")}
        for key, (net, name, formats, site) in jobs.items():
            runs = [run_export(net, work / f"{key}_{k}", name, formats, site)
                    for k in range(args.export_repeats)]
            walls = [r["wall_s"] for r in runs if "wall_s" in r]
            exports[key] = {**runs[-1], "wall_s_all": walls,
                            "wall_s": statistics.median(walls) if walls else None}

        geom = read_net_geometry(grid)
        info = georef_info(load_scenario("intersection_a").georef)
        counts: dict = {}

        def vectorised_mesh_and_write() -> None:
            scene = build_scene(geom)
            counts["vectorised_triangles"] = scene.triangles
            write_stage(scene, work / "vectorised.usdc", info, tiled=False)

        def baseline_mesh_and_write() -> Seconds:
            faces, mesh_s = baseline_meshing(geom)
            counts["baseline_triangles"] = faces
            return Seconds(mesh_s + baseline_usd_write(BASELINE_MESHES, work / "b.usdc"))

        results["meshing"] = bench.result(bench.alternate(
            {"vectorised": lambda: build_scene(geom), "baseline": lambda: baseline_meshing(geom)},
            repeats=args.repeats, warmup=1))
        results["mesh_and_write"] = bench.result(bench.alternate(
            {"vectorised": vectorised_mesh_and_write, "baseline": baseline_mesh_and_write},
            repeats=args.repeats, warmup=1)) | {
            "note": "baseline writes only lanes and junctions (no markings, props, georeference)",
            **counts}
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)

    checks = {
        "intersection_a_s": exports.get("intersection_a", {}).get("wall_s"),
        "grid25_usd_s": exports.get("grid25_usd", {}).get("wall_s"),
    }
    within = all(v is not None and v <= TARGETS[k] for k, v in checks.items())
    code = bench.print({"mesh_and_write": results["mesh_and_write"], "meshing": results["meshing"]},
                       {"exports": exports, "time_targets_s": checks, "time_targets_met": within,
                        "targets": TARGETS})
    table = ["", "| measure | value | target |", "|---|---|---|"]
    table += [f"| {k} | {v if v is not None else 'n/a'} | ≤ {TARGETS[k]} |" for k, v in checks.items()]
    print("\n".join(table), file=sys.stderr)
    return code if within else 1


if __name__ == "__main__":
    sys.exit(main())
