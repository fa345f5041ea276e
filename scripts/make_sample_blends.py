"""Write sample_blends/tree.blend and sample_blends/flakes.blend from core.samples.

Each file: an empty factory scene with the sample object(s), a perspective camera framing
them (sensor fit Vertical, 40 degree field of view), a sun of strength 3, Cycles, a black
world and a transparent film: the reference setup of docs/method.md#58-the-ground-truth. flakes.blend holds
the random flakes and, beside them (hidden from render), the horizontal ones.

Run either way:
    .venv/bin/python scripts/make_sample_blends.py [--out DIR] [--polygons N] [--flakes N] [--seed S]
    blender --background --python scripts/make_sample_blends.py -- [same options]
"""
from __future__ import annotations

import argparse
import importlib.util
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402
from mathutils import Vector  # noqa: E402

from core import samples  # noqa: E402


def _load_blender_mesh():
    """aniso3dtex_addon/blender_mesh.py by file path (the package __init__ needs Blender's
    add-on context, this module does not)."""
    path = ROOT / "aniso3dtex_addon" / "blender_mesh.py"
    spec = importlib.util.spec_from_file_location("aniso3dtex_blender_mesh", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _args(argv: list) -> argparse.Namespace:
    if "--" in argv:
        argv = argv[argv.index("--") + 1:]
    elif "--python" in argv or "-P" in argv:
        argv = []  # run by the blender binary without "--": no options of ours
    else:
        argv = argv[1:]
    p = argparse.ArgumentParser(prog="make_sample_blends.py", description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=ROOT / "sample_blends")
    p.add_argument("--polygons", type=int, default=100_000, help="tree quads (default 100000)")
    p.add_argument("--flakes", type=int, default=20_000, help="flakes per object (default 20000)")
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


def _empty_scene() -> "bpy.types.Scene":
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.render.film_transparent = True
    scene.render.resolution_x = 512
    scene.render.resolution_y = 512
    world = bpy.data.worlds.new("black")
    world.color = (0.0, 0.0, 0.0)
    if world.node_tree is not None:
        for node in world.node_tree.nodes:
            if node.type == "BACKGROUND":
                node.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
                node.inputs["Strength"].default_value = 0.0
    scene.world = world
    return scene


def _camera_and_sun(scene, lo, hi, fov_deg: float = 40.0) -> None:
    lo, hi = Vector(lo), Vector(hi)
    centre = (lo + hi) / 2
    radius = (hi - lo).length / 2
    cam_data = bpy.data.cameras.new("camera")
    cam_data.type = "PERSP"
    cam_data.sensor_fit = "VERTICAL"
    cam_data.angle_y = math.radians(fov_deg)
    dist = 0.85 * radius / math.sin(math.radians(fov_deg) / 2)
    view = Vector((0.0, -1.0, 0.25)).normalized()
    cam = bpy.data.objects.new("camera", cam_data)
    cam.location = centre + dist * view
    cam.rotation_euler = (-view).to_track_quat("-Z", "Y").to_euler()
    cam_data.clip_start = max(dist - 2 * radius, 1e-3) * 0.5
    cam_data.clip_end = (dist + 2 * radius) * 2
    scene.collection.objects.link(cam)
    scene.camera = cam

    sun_data = bpy.data.lights.new("sun", type="SUN")
    sun_data.energy = 3.0
    sun = bpy.data.objects.new("sun", sun_data)
    sun.location = centre + Vector((0.0, 0.0, 2 * radius))
    light_dir = Vector((-0.4, -0.6, 0.7)).normalized()  # toward the light
    sun.rotation_euler = (-light_dir).to_track_quat("-Z", "Y").to_euler()
    scene.collection.objects.link(sun)


def _save(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(path), compress=True)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")


def main(argv: list | None = None) -> int:
    args = _args(sys.argv if argv is None else argv)
    bm = _load_blender_mesh()

    scene = _empty_scene()
    tree = samples.make_tree(seed=args.seed, polygons=args.polygons)
    bm.mesh_to_object(tree, "tree", scene.collection)
    _camera_and_sun(scene, *tree.bounds())
    _save(args.out / "tree.blend")

    scene = _empty_scene()
    flakes = samples.make_flakes(args.flakes, "random", seed=args.seed)
    bm.mesh_to_object(flakes, "flakes_random", scene.collection)
    flat = samples.make_flakes(args.flakes, "horizontal", seed=args.seed + 1)
    obj = bm.mesh_to_object(flat, "flakes_horizontal", scene.collection)
    obj.hide_render = True
    obj.hide_viewport = True
    _camera_and_sun(scene, *flakes.bounds())
    _save(args.out / "flakes.blend")
    return 0


if __name__ == "__main__":
    sys.exit(main())
