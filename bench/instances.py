"""Benchmark baking instances against the same geometry realized (the add-on, headless bpy).

Two scenes. ``forest``: a forest built with Geometry Nodes: ``trees`` tree positions (the forest object's vertices),
each an instance of one tree object (a trunk plus ``leaves`` leaf quads that the tree's own
Geometry Nodes instance on random points, not realized): nested instances, 200 x 250 =
50,000 leaves by default. The reference is the same node tree with a Realize Instances node
at its end, so both bakes see exactly the same triangles. ``bush``: 9 copies of the shared
real asset ``bush`` (40k triangles of textured cut-out leaf cards, as shipped) instanced by
Geometry Nodes, against the same copies realized.

Each variant runs in its own child process (scene built, then Bake Selected through the
operator), three times (once with --quick), alternating, so both are measured under the same load; the JSON gives the
median seconds of the bake operator (gather + bake + write) and of the gather alone, the
child's peak RSS (``ru_maxrss``), the instance and polygon counts, and the ratio
instanced / realized (target <= 2).

    .venv/bin/python bench/instances.py [--quick]
    blender --background --python bench/instances.py -- [--quick]
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

LEAF_SIZE = 0.15


def _socket(sockets, name, kind=None):
    for s in sockets:
        if s.name == name and (kind is None or s.type == kind) and s.enabled:
            return s
    raise KeyError(name)


def _mesh_object(bpy, name, verts, faces, collection):
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    me.update()
    obj = bpy.data.objects.new(name, me)
    collection.objects.link(obj)
    return obj


def _material(bpy, name, rgb):
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:
        mat.use_nodes = True
    bsdf = next(n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Base Color"].default_value = (*rgb, 1.0)
    mat.diffuse_color = (*rgb, 1.0)
    return mat


def _group(bpy, name):
    ng = bpy.data.node_groups.new(name, "GeometryNodeTree")
    ng.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    ng.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    return ng, ng.nodes.new("NodeGroupInput"), ng.nodes.new("NodeGroupOutput")


def _random_vector(ng, lo, hi, seed):
    r = ng.nodes.new("FunctionNodeRandomValue")
    r.data_type = "FLOAT_VECTOR"
    _socket(r.inputs, "Min", "VECTOR").default_value = lo
    _socket(r.inputs, "Max", "VECTOR").default_value = hi
    _socket(r.inputs, "Seed", "INT").default_value = seed
    return _socket(r.outputs, "Value", "VECTOR")


def build_forest(trees: int = 200, leaves: int = 250, realized: bool = False, seed: int = 0):
    """Build the forest in the current (emptied) bpy scene; return the forest object.

    Trees stand on a square of side ~sqrt(trees) * 1.5 m; a tree is a 2 m trunk (a thin
    box) with ``leaves`` quads of LEAF_SIZE in a 1.6 m box around its top."""
    import bpy
    import numpy as np

    scene = bpy.context.scene
    hidden = bpy.data.collections.new("forest parts")  # sources: in the file, not in the scene
    leaf = _mesh_object(bpy, "leaf", [(-LEAF_SIZE / 2, 0, 0), (LEAF_SIZE / 2, 0, 0),
                                      (LEAF_SIZE / 2, 0, LEAF_SIZE), (-LEAF_SIZE / 2, 0, LEAF_SIZE)],
                        [(0, 1, 2, 3)], hidden)
    leaf.data.materials.append(_material(bpy, "leaf", (0.1, 0.4, 0.05)))
    w = 0.05
    box = [(x, y, z) for z in (0.0, 2.0) for x, y in ((-w, -w), (w, -w), (w, w), (-w, w))]
    trunk = _mesh_object(bpy, "tree", box, [(0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)],
                         hidden)
    trunk.data.materials.append(_material(bpy, "bark", (0.3, 0.2, 0.1)))
    ng, gin, gout = _group(bpy, "tree leaves")
    pts = ng.nodes.new("GeometryNodePoints")
    _socket(pts.inputs, "Count", "INT").default_value = int(leaves)
    ng.links.new(_random_vector(ng, (-0.8, -0.8, 1.2), (0.8, 0.8, 2.8), seed), _socket(pts.inputs, "Position"))
    iop = ng.nodes.new("GeometryNodeInstanceOnPoints")
    info = ng.nodes.new("GeometryNodeObjectInfo")
    info.inputs["Object"].default_value = leaf
    info.transform_space = "RELATIVE"
    ng.links.new(pts.outputs["Points"], iop.inputs["Points"])
    ng.links.new(_socket(info.outputs, "Geometry"), iop.inputs["Instance"])
    ng.links.new(_random_vector(ng, (0, 0, 0), (6.2832, 6.2832, 6.2832), seed + 1), iop.inputs["Rotation"])
    join = ng.nodes.new("GeometryNodeJoinGeometry")
    ng.links.new(gin.outputs[0], join.inputs[0])
    ng.links.new(iop.outputs["Instances"], join.inputs[0])
    ng.links.new(join.outputs[0], gout.inputs[0])
    trunk.modifiers.new("leaves", "NODES").node_group = ng

    side = max(1.0, (trees ** 0.5) * 1.5)
    rng = np.random.default_rng(seed)
    spots = np.column_stack([rng.uniform(0, side, (trees, 2)), np.zeros(trees)])
    forest = _mesh_object(bpy, "forest", [tuple(p) for p in spots], [], scene.collection)
    ng2, gin2, gout2 = _group(bpy, "forest")
    _instance_on_points(bpy, ng2, gin2, gout2, trunk, realized)
    forest.modifiers.new("trees", "NODES").node_group = ng2
    bpy.context.view_layer.update()
    return forest


def _instance_on_points(bpy, ng, gin, gout, obj, realized: bool):
    """In node group ``ng``: Instance on Points of ``obj`` (as an instance) on the group's
    input geometry, realized or not, into its output. Returns the Instance on Points node."""
    iop = ng.nodes.new("GeometryNodeInstanceOnPoints")
    info = ng.nodes.new("GeometryNodeObjectInfo")
    info.inputs["Object"].default_value = obj
    _socket(info.inputs, "As Instance", "BOOLEAN").default_value = True
    ng.links.new(gin.outputs[0], iop.inputs["Points"])
    ng.links.new(_socket(info.outputs, "Geometry"), iop.inputs["Instance"])
    last = iop.outputs["Instances"]
    if realized:
        real = ng.nodes.new("GeometryNodeRealizeInstances")
        ng.links.new(last, real.inputs[0])
        last = real.outputs[0]
    ng.links.new(last, gout.inputs[0])
    return iop


def build_asset_grid(mesh, count: int = 16, realized: bool = False, spacing: float | None = None):
    """``count`` copies of a core Mesh (a real asset) on a square grid by Geometry Nodes
    (Instance on Points of the asset object, kept in a collection outside the scene), each
    turned about Z; with ``realized`` the same node tree ends in Realize Instances. Returns
    the instancer object."""
    import bpy
    import numpy as np

    from bench.cycles_reference import _blender_mesh_module

    parts = bpy.data.collections.new("asset parts")
    asset = _blender_mesh_module().mesh_to_object(mesh, "asset", collection=parts)
    lo, hi = mesh.bounds()
    step = spacing or float(max(hi[0] - lo[0], hi[1] - lo[1])) * 0.8
    side = int(np.ceil(np.sqrt(count)))
    spots = [(step * (i % side), step * (i // side), 0.0) for i in range(count)]
    grid = _mesh_object(bpy, "plants", spots, [], bpy.context.scene.collection)
    ng, gin, gout = _group(bpy, "plants")
    iop = _instance_on_points(bpy, ng, gin, gout, asset, realized)
    ng.links.new(_random_vector(ng, (0, 0, 0), (0, 0, 6.2832), 3), iop.inputs["Rotation"])
    grid.modifiers.new("plants", "NODES").node_group = ng
    bpy.context.view_layer.update()
    return grid


def real_asset(name: str = "bush"):
    """A shared real asset (../shared/data/real beside the project) as a core Mesh in metres,
    Z up, textured as shipped; None when the folder is missing."""
    from pathlib import Path

    from core.meshio import load_mesh

    path = Path(ROOT).parent / "shared" / "data" / "real" / name / f"{name}.obj"
    return load_mesh(path, scale=0.01, y_up=True) if path.is_file() else None


def _child(variant: str, trees: int, leaves: int, resolution: int, asset: str = "") -> dict:
    """One measured bake in this process (run as a child)."""
    import resource
    import time

    import bpy

    from bench.extension import load_extension

    bpy.ops.wm.read_factory_settings(use_empty=True)
    ext = load_extension()
    ext.register()
    from importlib import import_module

    gather = import_module(f"{ext.__name__}.aniso3dtex_addon.gather")
    if asset:
        forest = build_asset_grid(real_asset(asset), trees, realized=(variant == "realized"))
    else:
        forest = build_forest(trees, leaves, realized=(variant == "realized"))
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    forest.select_set(True)
    bpy.context.view_layer.objects.active = forest
    s = bpy.context.scene.aniso3dtex
    out = tempfile.mkdtemp(prefix="a3t_inst_")
    s.output_folder = out + os.sep
    s.resolution = resolution
    t0 = time.perf_counter()
    stats: dict = {}
    mesh, _ = gather.gather([forest], bpy.context.evaluated_depsgraph_get(), stats=stats)
    t_gather = time.perf_counter() - t0
    del mesh
    t0 = time.perf_counter()
    assert bpy.ops.aniso3dtex.bake() == {"FINISHED"}, s.last_message
    t_bake = time.perf_counter() - t0
    return {"variant": variant, "bake_s": t_bake, "gather_s": t_gather,
            "polygons": s.last_polygons, "instances": stats["instances"],
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


def _command(code: str) -> list:
    """A child interpreter with bpy: this Python (bpy module) or the running Blender binary."""
    import bpy

    if bpy.app.binary_path and not bpy.app.binary_path.endswith(("python", "python3")):
        return [bpy.app.binary_path, "--background", "--factory-startup", "--python-expr", code]
    return [sys.executable, "-c", code]


def _compare(trees: int, leaves: int, res: int, repeats: int, asset: str = "") -> dict:
    """Instanced against realized, alternating child processes; medians and the ratio."""
    results = {"instanced": [], "realized": []}
    for _ in range(repeats):
        for variant in ("instanced", "realized"):
            code = (f"import sys; sys.path.insert(0, {ROOT!r}); import json; "
                    f"from bench.instances import _child; print('RESULT', json.dumps("
                    f"_child({variant!r}, {trees}, {leaves}, {res}, {asset!r})))")
            r = subprocess.run(_command(code), capture_output=True, text=True, cwd=ROOT,
                               timeout=1800)
            line = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")]
            if r.returncode != 0 or not line:
                raise SystemExit(f"child {variant} failed: {r.stderr[-2000:]}")
            results[variant].append(json.loads(line[-1][7:]))

    def summary(rows):
        return {"bake_s": round(statistics.median(r["bake_s"] for r in rows), 3),
                "gather_s": round(statistics.median(r["gather_s"] for r in rows), 3),
                "peak_rss_mb": round(max(r["peak_rss_mb"] for r in rows), 1),
                "polygons": rows[0]["polygons"], "instances": rows[0]["instances"]}

    inst, real = summary(results["instanced"]), summary(results["realized"])
    return {"instanced": inst, "realized": real,
            "instanced_over_realized": round(inst["bake_s"] / real["bake_s"], 3),
            "target_ratio": 2.0}


def run(quick: bool) -> dict:
    trees, leaves, res = (20, 50, 32) if quick else (200, 250, 64)
    repeats = 1 if quick else 3
    out = {"forest": {"trees": trees, "leaves_per_tree": leaves, "resolution": res,
                      "repeats": repeats, **_compare(trees, leaves, res, repeats)}}
    if real_asset("bush") is not None:  # the shared real asset, textured cut-out cards
        copies = 1 if quick else 9
        out["bush"] = {"copies": copies, "resolution": res, "repeats": repeats,
                       **_compare(copies, 0, res, repeats, asset="bush")}
    return out


if __name__ == "__main__":
    from bench.timing import main as bench_main

    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    if "--python" in sys.argv and "--" not in sys.argv:
        argv = []
    sys.exit(bench_main(run, __doc__, argv))
