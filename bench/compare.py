"""Polygons in Cycles against baked textures in the ray marcher, from the same scene.

    python bench/compare.py MESH [--scene scene.json] [--types isotropic basic:24 improved:24]
                            [--resolution 50] [--spp 256] [--out DIR] [--size W H]

MESH is an OBJ (or any core.meshio format) path, ``sample:NAME`` (core.cli samples), or
``file.blend:ObjectName``. Real assets in centimetres / Y-up take ``--scale 0.01 --y-up``.
Without ``--scene`` a default scene frames the mesh (perspective from -Y, sun from the upper
front). Prints one JSON object: per type RGB RMSE, alpha RMSE, mean-luminance bias (%),
mean-alpha bias (%) on the full image and on 4x box-downsampled images, bake and render
seconds; plus the Cycles seconds. Writes ``compare.png`` (polygons | each type | |improved -
polygons| x4) and the float images (``.npy``) to ``--out``.

Both sides see the same materials: Cycles renders Diffuse BSDFs, so the textures are baked
from a copy of the mesh with ks = 0 (``cycles_reference.diffuse_only``).

``compare(mesh, scene, types, resolution, spp, out_dir)`` is the callable form.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

from bench.cycles_reference import diffuse_only, render_polygons  # noqa: E402

#: Rec.709 luminance weights (linear RGB).
LUMA = np.array([0.2126, 0.7152, 0.0722])

DEFAULT_TYPES = ("isotropic", "basic:24", "basic:6", "improved:24", "improved:6")


# -- inputs -------------------------------------------------------------------------------

def load_mesh_spec(spec: str, scale: float = 1.0, y_up: bool = False):
    """A core Mesh from a path, ``sample:NAME`` or ``file.blend:Object``."""
    if ".blend:" in spec:
        path, obj_name = spec.rsplit(":", 1)
        return _mesh_from_blend(path, obj_name)
    from core.cli import read_mesh

    return read_mesh(spec, scale=scale, y_up=y_up)


def _mesh_from_blend(path: str, obj_name: str):
    """Gather one object of a .blend through the add-on's gatherer (bpy)."""
    import bpy

    from core.mesh import Material, Mesh

    from bench.cycles_reference import addon_module

    gather = addon_module("gather")
    bpy.ops.wm.open_mainfile(filepath=os.path.abspath(path))
    obj = bpy.data.objects.get(obj_name)
    if obj is None:
        raise SystemExit(f"compare: no object {obj_name!r} in {path} "
                         f"(objects: {', '.join(o.name for o in bpy.data.objects)})")
    m, warnings = gather.gather([obj], bpy.context.evaluated_depsgraph_get())
    for w in warnings:
        print(f"compare: warning: {w}", file=sys.stderr)
    mats = [Material(name=x.name, kd=tuple(x.kd), ks=x.ks, n=x.n, two_sided=x.two_sided,
                     kd_back=x.kd_back, image=x.image) for x in m.materials]
    return Mesh(m.vertices, m.faces, m.material, m.uvs, mats)


def default_scene(mesh, size=(256, 256), fov_y_deg=35.0) -> dict:
    """Perspective from -Y (slightly above), framing the mesh's bounding sphere; sun from the
    upper front-left."""
    lo, hi = mesh.bounds()
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = (lo + hi) / 2
    r = 0.5 * float(np.linalg.norm(hi - lo))
    dist = 1.08 * r / np.sin(np.radians(fov_y_deg) / 2)
    view = np.array([0.0, -1.0, 0.25])
    view /= np.linalg.norm(view)
    return {"camera": {"type": "perspective", "location": (c + dist * view).tolist(),
                       "look_at": c.tolist(), "up": [0, 0, 1], "fov_y_deg": fov_y_deg,
                       "resolution": list(size)},
            "lights": [{"type": "sun", "direction": [-0.4, -0.6, 0.7], "strength": 3.0,
                        "color": [1, 1, 1]}],
            "world": [0, 0, 0]}


def parse_type(t: str) -> tuple:
    """'improved:24' -> ('improved', 24); 'isotropic' -> ('isotropic', None); 'improved:all'."""
    kind, _, pts = t.partition(":")
    if pts in ("", "all"):
        return kind, None
    return kind, int(pts)


# -- the ray marcher side -----------------------------------------------------------------

def render_texture(texture, scene_dict, samples=1, gamma=1.0, hotspot=None, occlusion=0):
    from core.render import render
    from core.scene import load_scene

    return np.asarray(render(texture, load_scene(scene_dict), samples=samples, gamma=gamma,
                             hotspot=hotspot, occlusion=occlusion), dtype=np.float32)


def bake_type(mesh, kind, points, resolution, grid=None, **kw):
    from core.bake import bake
    from core.grid import Grid

    if grid is None:
        lo, hi = mesh.bounds()
        grid = Grid.from_bounds(lo, hi, resolution)
    return bake(mesh, grid, kind=kind, points=points, **kw)


# -- metrics ------------------------------------------------------------------------------

def downsample(img, k=4):
    h, w = (img.shape[0] // k) * k, (img.shape[1] // k) * k
    x = img[:h, :w]
    return x.reshape(h // k, k, w // k, k, -1).mean(axis=(1, 3))


def metrics(ref, img) -> dict:
    """RMSEs and mean biases of ``img`` against ``ref`` ((H, W, 4) premultiplied)."""
    out = {}
    for tag, a, b in (("full", ref, img), ("down4", downsample(ref), downsample(img))):
        lr, li = a[..., :3] @ LUMA, b[..., :3] @ LUMA
        out[tag] = {
            "rgb_rmse": float(np.sqrt(np.mean((b[..., :3] - a[..., :3]) ** 2))),
            "alpha_rmse": float(np.sqrt(np.mean((b[..., 3] - a[..., 3]) ** 2))),
            "luminance_bias_pct": float(100.0 * (li.mean() / max(lr.mean(), 1e-12) - 1.0)),
            "alpha_bias_pct": float(100.0 * (b[..., 3].mean() / max(a[..., 3].mean(), 1e-12) - 1.0)),
        }
    out["mean_luminance"] = float((img[..., :3] @ LUMA).mean())
    out["mean_alpha"] = float(img[..., 3].mean())
    return out


# -- images -------------------------------------------------------------------------------

def _to_png_rgb(img, exposure):
    """Premultiplied linear RGBA over a grey checker -> sRGB uint8."""
    rgb = img[..., :3] * exposure
    a = img[..., 3:4]
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    bg = np.where(((yy // 8 + xx // 8) % 2)[..., None] == 0, 0.18, 0.25) * np.ones(3)
    lin = np.clip(rgb + (1 - a) * bg, 0, 1)
    srgb = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
    return (srgb * 255 + 0.5).astype(np.uint8)


def write_side_by_side(path, panels, labels):
    from PIL import Image, ImageDraw

    ref = panels[0]
    lum = float(np.percentile(ref[..., :3] @ LUMA, 99.5)) or 1.0
    exposure = 0.9 / lum
    tiles = [_to_png_rgb(p, exposure) for p in panels]
    h, w = tiles[0].shape[:2]
    sheet = Image.new("RGB", (w * len(tiles), h + 16), (0, 0, 0))
    draw = ImageDraw.Draw(sheet)
    for i, (t, lab) in enumerate(zip(tiles, labels)):
        sheet.paste(Image.fromarray(t), (i * w, 16))
        draw.text((i * w + 3, 2), lab, fill=(255, 255, 255))
    sheet.save(path)


# -- the comparison -----------------------------------------------------------------------

def compare(mesh, scene, types=DEFAULT_TYPES, resolution=50, spp=256, out_dir=None,
            samples=1, gamma=1.0, seed=0, cycles_image=None, grid=None, hotspot=None,
            sheets=False, occlusion=0, model="correlated") -> dict:
    """Render ``mesh`` in Cycles and each baked texture type with the ray marcher.

    ``scene`` is a scene dict (or a path to scene.json, or None for :func:`default_scene`);
    ``types`` strings like 'improved:24'; ``hotspot``: None, a facet size, or 'auto' (the
    mesh's ``facet_size()``) for the renderer's eye/shadow correlation correction; ``sheets``
    bakes with core.sheets' per-voxel sheet share (the renderer's sheet correction);
    ``occlusion`` shadows the world light through that many directions; ``model`` is the bake's
    (core.bake.MODELS: "correlated", the default, or the method's "plain"); returns the
    JSON-able result dict. The float
    images are in ``result['_images']`` (not serialised) when ``out_dir`` is None.
    """
    if isinstance(mesh, str):
        mesh = load_mesh_spec(mesh)
    if scene is None:
        scene = default_scene(mesh)
    elif isinstance(scene, (str, os.PathLike)):
        with open(scene) as f:
            scene = json.load(f)
    mesh_d = diffuse_only(mesh)
    if hotspot == "auto":
        hotspot = mesh.facet_size()
    result = {"faces": int(mesh.n_faces), "resolution": resolution, "spp": spp, "hotspot": hotspot,
              "sheets": bool(sheets), "occlusion": int(occlusion), "model": model,
              "image_size": list(scene["camera"]["resolution"]), "types": {}}
    stats = {}
    if cycles_image is None:
        t0 = time.perf_counter()
        ref = render_polygons(mesh_d, scene, spp=spp, seed=seed, stats=stats)
        stats.setdefault("seconds", time.perf_counter() - t0)
    else:
        ref = cycles_image
        stats["seconds"] = 0.0
    result["cycles_seconds"] = round(stats["seconds"], 3)
    result["cycles_mean_luminance"] = float((ref[..., :3] @ LUMA).mean())
    result["cycles_mean_alpha"] = float(ref[..., 3].mean())
    images = {"polygons": ref}
    for t in types:
        kind, points = parse_type(t)
        b0 = time.perf_counter()
        baked = bake_type(mesh_d, kind, points, resolution, grid=grid, sheets=sheets, model=model)
        b1 = time.perf_counter()
        img = render_texture(baked.texture, scene, samples=samples, gamma=gamma, hotspot=hotspot,
                             occlusion=occlusion)
        r1 = time.perf_counter()
        m = metrics(ref, img)
        m.update(bake_seconds=round(b1 - b0, 3), render_seconds=round(r1 - b1, 3),
                 voxels=int(baked.texture.n_voxels), points=int(baked.texture.n_points))
        result["types"][t] = m
        images[t] = img
    if out_dir is not None:
        os.makedirs(out_dir, exist_ok=True)
        for k, v in images.items():
            np.save(os.path.join(out_dir, k.replace(":", "_") + ".npy"), v)
        panels, labels = [ref], ["polygons (Cycles)"]
        for pick in ("isotropic", "basic", "improved"):
            t = next((t for t in types if parse_type(t)[0] == pick), None)
            if t is not None:
                panels.append(images[t])
                labels.append(t)
        imp = next((t for t in types if parse_type(t)[0] == "improved"), None)
        if imp is not None:
            diff = np.abs(images[imp] - ref)
            diff[..., :3] *= 4.0
            diff[..., 3] = 1.0
            panels.append(diff)
            labels.append(f"|{imp} - polygons| x4")
        write_side_by_side(os.path.join(out_dir, "compare.png"), panels, labels)
        with open(os.path.join(out_dir, "compare.json"), "w") as f:
            json.dump(result, f, indent=2)
    else:
        result["_images"] = images
    return result


def main(argv=None):
    p = argparse.ArgumentParser(prog="bench/compare.py", description=__doc__.split("\n\n")[0])
    p.add_argument("mesh")
    p.add_argument("--scene", help="scene.json (default: a scene framing the mesh)")
    p.add_argument("--types", nargs="+", default=list(DEFAULT_TYPES))
    p.add_argument("--resolution", type=int, default=50)
    p.add_argument("--spp", type=int, default=256)
    p.add_argument("--samples", type=int, default=1, help="ray-marcher samples per pixel")
    p.add_argument("--gamma", type=float, default=1.0)
    p.add_argument("--hotspot", default=None,
                   help="facet size (scene units) or 'auto' for the eye/shadow correlation correction")
    p.add_argument("--model", choices=["correlated", "plain"], default="correlated",
                   help="the bake's model (default correlated; plain: the method's exp model)")
    p.add_argument("--sheets", action="store_true",
                   help="bake with the sheet share per voxel (the renderer's sheet correction)")
    p.add_argument("--occlusion", type=int, default=0, metavar="K",
                   help="shadow the world light through K directions (0: unshadowed)")
    p.add_argument("--size", type=int, nargs=2, metavar=("W", "H"),
                   help="override the image size of the scene")
    p.add_argument("--scale", type=float, default=1.0)
    p.add_argument("--y-up", action="store_true")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    mesh = load_mesh_spec(a.mesh, scale=a.scale, y_up=a.y_up)
    if a.scene:
        with open(a.scene) as f:
            scene = json.load(f)
    else:
        scene = default_scene(mesh)
    if a.size:
        scene["camera"]["resolution"] = list(a.size)
    hotspot = a.hotspot if a.hotspot in (None, "auto") else float(a.hotspot)
    res = compare(mesh, scene, a.types, a.resolution, a.spp, a.out, samples=a.samples,
                  gamma=a.gamma, hotspot=hotspot, sheets=a.sheets, occlusion=a.occlusion,
                  model=a.model)
    res.pop("_images", None)
    res["mesh"] = a.mesh
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
