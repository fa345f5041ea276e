"""The baked texture as Blender's Volume object in Cycles, against the polygons in Cycles
and against the preview (the ray marcher), from the same camera and sun.

    python bench/volume_cycles.py [--quick] [--spp 64] [--size 128] [--out DIR]

Prints one JSON document: per case (horizontal flakes from the top and the side, the sample
tree, two real assets near and far) the coverage (mean alpha) and mean luminance of the
polygons, the preview (the default correlated model, what Render Preview shows, and the plain
model) and the Volume object with each material (isotropic; directional, which follows the
scene's sun; directional_lobe, the same with UseLight off: the Henyey-Greenstein lobe alone),
the Volume's biases against the polygons and against both previews, the flakes' side/top
coverage ratios, and the render seconds of the Volume against the polygons at the same
samples (a ratio measured in the same run), and the Directional file's bytes.
``--supersample K`` sets the Directional file's supersampling (core.directional_vdb.SUPERSAMPLE).
``blender --background --python bench/volume_cycles.py -- ...`` works too.

``render_volume(prefix, scene_dict, spp, material)`` is the callable form: it resets bpy to
an empty scene, builds the camera, lights, world and render settings exactly as
bench/cycles_reference.py does for the polygons, imports ``PREFIX.vdb`` with the add-on's
``volume_from_vdb`` and renders (CPU; OSL on for the directional material).
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import tempfile
import time

import numpy as np

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

from bench import cycles_reference as cr  # noqa: E402
from bench.compare import LUMA  # noqa: E402

REAL = os.path.join(os.path.dirname(_ROOT), "shared", "data", "real")


def addon_volume():
    """The add-on's volume module (the repo root loaded as the package ``aniso3dtex``)."""
    return cr.addon_module("volume")


def render_volume(prefix, scene_dict, spp=16, material="ISOTROPIC", seed=0, stats=None,
                  quiet=True, anisotropy=None, script_inputs=None):
    """(H, W, 4) float32 linear premultiplied RGBA of ``PREFIX.vdb`` as a Volume object;
    ``anisotropy`` overrides the material's Henyey-Greenstein mean cosine, ``script_inputs``
    ({socket: value}) the directional script's other inputs."""
    volume = addon_volume()
    scene = cr._reset()
    W, H = cr._add_camera(scene, scene_dict["camera"])
    cr._setup_render(scene, W, H, spp, seed)
    cr._add_lights(scene, scene_dict.get("lights", []))
    cr._add_world(scene, scene_dict.get("world"))
    obj = volume.volume_from_vdb(os.fspath(prefix) + ".vdb", name="volume", relative=False,
                                 material=material)
    if anisotropy is not None:
        nodes = obj.data.materials[0].node_tree.nodes
        for name in (volume.SCRIPT_NODE, volume.PRINCIPLED_NODE):
            if name in nodes:
                nodes[name].inputs["Anisotropy"].default_value = float(anisotropy)
    for sock, value in (script_inputs or {}).items():
        obj.data.materials[0].node_tree.nodes[volume.SCRIPT_NODE].inputs[sock].default_value = value
    with tempfile.TemporaryDirectory(prefix="a3t_volume_") as tmp:
        path = os.path.join(tmp, "render.exr")
        scene.render.filepath = path
        t0 = time.perf_counter()
        with cr._quiet(quiet):
            cr._import_bpy().ops.render.render(write_still=True)
        t1 = time.perf_counter()
        img = cr._read_exr(path, W, H)
    if stats is not None:
        stats["seconds"] = t1 - t0
    return img


def _directional_vdb():
    """The add-on's core.directional_vdb (the module Import as Volume derives files with)."""
    import importlib

    return importlib.import_module(addon_volume().__name__.rsplit(".", 2)[0] + ".core.directional_vdb")


def summary(img) -> dict:
    """Coverage (mean alpha), mean luminance and mean RGB of a premultiplied image."""
    return {"coverage": float(img[..., 3].mean()),
            "luminance": float((img[..., :3] @ LUMA).mean()),
            "rgb": [float(v) for v in img[..., :3].reshape(-1, 3).mean(axis=0)]}


def bias(a: dict, ref: dict) -> dict:
    """Relative differences (%) of ``a`` against ``ref``: coverage, luminance, the mean colour
    (norm of the RGB difference over the norm of ``ref``'s RGB) and the worst channel."""
    pct = lambda x, y: 100.0 * (x / max(y, 1e-12) - 1.0)
    ra, rr = np.asarray(a["rgb"]), np.asarray(ref["rgb"])
    return {"coverage_pct": pct(a["coverage"], ref["coverage"]),
            "luminance_pct": pct(a["luminance"], ref["luminance"]),
            "color_pct": float(100.0 * np.linalg.norm(ra - rr) / max(np.linalg.norm(rr), 1e-12)),
            "rgb_worst_pct": max((pct(x, y) for x, y in zip(a["rgb"], ref["rgb"])), key=abs)}


# -- cases --------------------------------------------------------------------------------

def flakes_scene(view: str, size: int) -> dict:
    """A 1 m box of flakes seen by a level (side) or downward (top) perspective camera four
    box-widths away, sun from the upper front."""
    loc = {"top": [0.0, 0.0, 4.0], "side": [0.0, -4.0, 0.0]}[view]
    up = {"top": [0, 1, 0], "side": [0, 0, 1]}[view]
    return {"camera": {"type": "perspective", "location": loc, "look_at": [0, 0, 0], "up": up,
                       "fov_y_deg": 18.0, "resolution": [size, size]},
            "lights": [{"type": "sun", "direction": [0.3, -0.5, 0.8], "strength": 3.0,
                        "color": [1, 1, 1]}],
            "world": [0, 0, 0]}


def near_far(mesh, size: int) -> dict:
    """bench.compare's default framing ("near") and the same direction at 3x the distance."""
    from bench.compare import default_scene

    near = default_scene(mesh, size=(size, size))
    far = json.loads(json.dumps(near))
    c = np.asarray(far["camera"]["look_at"])
    loc = np.asarray(far["camera"]["location"])
    far["camera"]["location"] = (c + 3.0 * (loc - c)).tolist()
    return {"near": near, "far": far}


def bake_to(mesh, prefix, resolution=50, kind="improved", points=24, model="correlated"):
    """Bake and save (the add-on's default model; the model changes the preview, not the
    ``.vdb``)."""
    from core import store
    from core.bake import bake
    from core.grid import Grid

    lo, hi = mesh.bounds()
    t0 = time.perf_counter()
    tex = bake(mesh, Grid.from_bounds(lo, hi, resolution), kind=kind, points=points,
               model=model).texture
    t1 = time.perf_counter()
    store.save(prefix, tex)
    return tex, {"bake_seconds": t1 - t0, "save_seconds": time.perf_counter() - t1}


#: The bench's Volume materials: {key: (volume_from_vdb's material, script inputs)}.
MATERIALS = {"ISOTROPIC": ("ISOTROPIC", None), "DIRECTIONAL": ("DIRECTIONAL", None),
             "DIRECTIONAL_LOBE": ("DIRECTIONAL", {"UseLight": 0})}


def plain_preview_texture(tex):
    """``tex`` under the method's plain model (no clumping): what independent scatterers show."""
    plain = copy.copy(tex)
    plain.correlation = None
    return plain


def run_case(mesh, scenes: dict, tmp, name, spp, resolution, materials=tuple(MATERIALS),
             preview=True):
    """Polygons, previews and Volume renders of ``mesh`` for each scene in ``scenes``."""
    from bench.compare import render_texture

    mesh_d = cr.diffuse_only(mesh)
    prefix = os.path.join(tmp, name)
    tex, times = bake_to(mesh_d, prefix, resolution)
    out = {"voxels": int(tex.n_voxels), **{k: round(v, 3) for k, v in times.items()}, "views": {}}
    for view, sc in scenes.items():
        st = {}
        poly = cr.render_polygons(mesh_d, sc, spp=spp, stats=st)
        row = {"polygons": summary(poly), "polygons_seconds": round(st["seconds"], 3)}
        if preview:
            row["preview"] = summary(render_texture(tex, sc))
            row["preview_plain"] = summary(render_texture(plain_preview_texture(tex), sc))
            for k in ("preview", "preview_plain"):
                row[k]["vs_polygons"] = bias(row[k], row["polygons"])
        for key in materials:
            mat, inputs = MATERIALS[key]
            vs = {}
            img = render_volume(prefix, sc, spp=spp, material=mat, stats=vs, script_inputs=inputs)
            key = key.lower()
            row[key] = summary(img)
            row[key]["seconds"] = round(vs["seconds"], 3)
            row[key]["time_ratio_vs_polygons"] = round(vs["seconds"] / max(st["seconds"], 1e-9), 2)
            row[key]["vs_polygons"] = bias(row[key], row["polygons"])
            derived = _directional_vdb().path_for(prefix)
            if mat == "DIRECTIONAL" and os.path.isfile(derived):
                row[key]["file_bytes"] = os.path.getsize(derived)
            if preview:
                row[key]["vs_preview"] = bias(row[key], row["preview"])
                row[key]["vs_preview_plain"] = bias(row[key], row["preview_plain"])
        out["views"][view] = row
    return out


#: The phase study's Henyey-Greenstein mean cosines: isotropic, the Lambertian sphere's
#: -4/9, and the -2/3 of diffuse facets seen along their normal.
PHASE_G = (0.0, -4.0 / 9.0, -2.0 / 3.0)


def phase_study(tmp, spp, size, resolution):
    """Luminance of the directional Volume against the polygons for each of ``PHASE_G``, with
    the lobe alone (UseLight off: with the sun's direction the script's scattering is the
    facets' phase function, whatever the lobe)."""
    from core import samples
    from core.cli import read_mesh

    out = {}
    flakes = samples.make_flakes(20000, "horizontal", edge=0.01)
    tree = samples.make_tree(seed=0)
    plant = read_mesh(os.path.join(REAL, "decorativePlant", "decorativePlant.obj"), scale=0.01,
                      y_up=True)
    for name, mesh, scene, res in (("flakes_top", flakes, flakes_scene("top", size), 20),
                                   ("tree_near", tree, near_far(tree, size)["near"], resolution),
                                   ("decorativePlant_near", plant, near_far(plant, size)["near"],
                                    resolution)):
        mesh_d = cr.diffuse_only(mesh)
        prefix = os.path.join(tmp, name)
        bake_to(mesh_d, prefix, res)
        poly = summary(cr.render_polygons(mesh_d, scene, spp=spp))
        row = {}
        for g in PHASE_G:
            img = summary(render_volume(prefix, scene, spp=spp, material="DIRECTIONAL", anisotropy=g,
                                        script_inputs={"UseLight": 0}))
            row[f"{g:.3f}"] = round(bias(img, poly)["luminance_pct"], 1)
        out[name] = row
    return out


def main(argv=None):
    p = argparse.ArgumentParser(prog="bench/volume_cycles.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--spp", type=int, default=64)
    p.add_argument("--size", type=int, default=128)
    p.add_argument("--resolution", type=int, default=50)
    p.add_argument("--quick", action="store_true", help="64^2, 16 spp, flakes and the tree only")
    p.add_argument("--phase-study", action="store_true",
                   help="only the luminance bias of the directional Volume per HG mean cosine")
    p.add_argument("--materials", nargs="+", default=list(MATERIALS), choices=list(MATERIALS),
                   help="the Volume materials to render (default: all)")
    p.add_argument("--cases", nargs="+", default=None,
                   help="subset of: flakes tree decorativePlant bush")
    p.add_argument("--views", nargs="+", default=None,
                   help="subset of the views (near far; top side for the flakes)")
    p.add_argument("--supersample", type=int, default=None,
                   help="the Directional file's supersampling (core.directional_vdb.SUPERSAMPLE; "
                        "default: the module's)")
    if "--" in sys.argv:
        argv = sys.argv[sys.argv.index("--") + 1:] if argv is None else argv
    a = p.parse_args(argv)
    if a.quick:
        a.spp, a.size = 16, 64
    if a.supersample is not None:
        if a.supersample < 1:
            p.error("--supersample must be at least 1")
        _directional_vdb().SUPERSAMPLE = a.supersample
    from core import samples
    from core.cli import read_mesh

    cases = a.cases or (["flakes", "tree"] if a.quick else ["flakes", "tree", "decorativePlant", "bush"])
    result = {"spp": a.spp, "size": a.size, "resolution": a.resolution,
              "supersample": _directional_vdb().SUPERSAMPLE, "cases": {}}
    for case in cases:  # a case none of whose views is asked for would bake and render nothing
        names = ("top", "side") if case == "flakes" else ("near", "far")
        if a.views is not None and not set(a.views) & set(names):
            p.error(f"--views {' '.join(a.views)}: none of {case}'s views ({' '.join(names)})")
    pick = lambda scenes: {v: sc for v, sc in scenes.items() if a.views is None or v in a.views}
    with tempfile.TemporaryDirectory(prefix="a3t_volbench_") as tmp:
        if a.phase_study:
            result["phase_study_luminance_pct"] = phase_study(tmp, a.spp, a.size, a.resolution)
            print(json.dumps(result, indent=2))
            return result
        for case in cases:
            if case == "flakes":
                mesh = samples.make_flakes(20000, "horizontal", edge=0.01)
                scenes = pick({v: flakes_scene(v, a.size) for v in ("top", "side")})
                res = run_case(mesh, scenes, tmp, case, a.spp, 20, a.materials)
                v = res["views"]
                if {"top", "side"} <= set(v):
                    res["side_top_coverage_ratio"] = {
                        k: v["side"][k]["coverage"] / max(v["top"][k]["coverage"], 1e-12)
                        for k in v["top"] if isinstance(v["top"][k], dict) and "coverage" in v["top"][k]}
            elif case == "tree":
                mesh = samples.make_tree(seed=0)
                res = run_case(mesh, pick(near_far(mesh, a.size)), tmp, case, a.spp, a.resolution,
                               a.materials)
            else:
                obj = os.path.join(REAL, case, f"{case}.obj")
                mesh = read_mesh(obj, scale=0.01, y_up=True)
                res = run_case(mesh, pick(near_far(mesh, a.size)), tmp, case, a.spp, a.resolution,
                               a.materials)
            result["cases"][case] = res
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
