"""The renderer's optional corrections against Cycles: one JSON document, the tables of docs/fidelity.md.

For each case -- the two CC0 real assets (``../shared/data/real``, centimetres, Y-up) in
:func:`bench.compare.default_scene` and the sample tree in ``bench/scenes/tree_side.json`` --
Cycles renders the polygons once (256^2, 64 spp), and improved:24 (50^3 unless
``--resolution``) is rendered with the method's plain model (bake ``model="plain"``), with
the sheet correction (bake ``sheets``), with the hot-spot correction, with both, and with the
default correlated model (core.correlation), alone and with sheets:
luminance and alpha bias (%) and RGB RMSE. The pot of decorativePlant alone adds its
luminance ratio on the pixels Cycles covers fully. ``--world`` instead lights every case by
a grey world only and compares the world light unshadowed and shadowed through 14 directions.

    .venv/bin/python bench/corrections.py [--quick] [--world] [--assets DIR] [--resolution N]

``--quick``: the tree only, 96^2, 16 spp.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from bench.compare import LUMA, compare, default_scene, load_mesh_spec  # noqa: E402
from core.grid import Grid  # noqa: E402

ASSETS = os.path.join(os.path.dirname(ROOT), "shared", "data", "real")
#: on the method's plain model (bake ``model="plain"``) unless a condition names the model;
#: "correlated" is the default model (core.correlation)
CONDITIONS = {"plain": {}, "sheets": {"sheets": True}, "hotspot": {"hotspot": "auto"},
              "sheets+hotspot": {"sheets": True, "hotspot": "auto"},
              "correlated": {"model": "correlated"},
              "correlated+sheets": {"model": "correlated", "sheets": True}}
WORLD_CONDITIONS = {"unshadowed": {}, "occlusion14": {"occlusion": 14},
                    "occlusion14+sheets": {"occlusion": 14, "sheets": True},
                    "occlusion14+correlated": {"occlusion": 14, "model": "correlated"}}
TYPE = "improved:24"


def cases(assets, quick, size):
    tree = load_mesh_spec("sample:tree")
    with open(os.path.join(ROOT, "bench", "scenes", "tree_side.json")) as f:
        tree_scene = json.load(f)
    tree_scene["camera"]["resolution"] = [size, size]
    out = [("tree", tree, tree_scene)]
    if not quick:
        for name in ("decorativePlant", "littlePlant"):
            mesh = load_mesh_spec(os.path.join(assets, name, f"{name}.obj"), scale=0.01, y_up=True)
            out.append((name, mesh, default_scene(mesh, size=(size, size))))
    return out


def _row(result, world=None, ref=None):
    m = result["types"][TYPE]
    row = {"luminance_bias_pct": round(m["full"]["luminance_bias_pct"], 2),
           "alpha_bias_pct": round(m["full"]["alpha_bias_pct"], 2),
           "rgb_rmse": round(m["full"]["rgb_rmse"], 4)}
    if world is not None:  # Cycles' film is transparent: take our background term out
        img = result["_images"][TYPE]
        fg = img[..., :3] - world * (1.0 - img[..., 3:4])
        row["luminance_bias_pct"] = round(100.0 * ((fg @ LUMA).mean() / (ref[..., :3] @ LUMA).mean() - 1), 2)
        row["rgb_rmse"] = round(float(np.sqrt(np.mean((fg - ref[..., :3]) ** 2))), 4)
    return row


def run(quick=False, world=False, assets=ASSETS, resolution=50) -> dict:
    size, spp = (96, 16) if quick else (256, 64)
    out = {"bench": "corrections", "quick": quick, "type": TYPE, "resolution": resolution, "spp": spp,
           "image": [size, size], "lighting": "grey world only" if world else "scene sun",
           "cases": {}}
    W = 0.5
    for name, mesh, scene in cases(assets, quick, size):
        if world:
            scene = dict(scene, lights=[], world=[W, W, W])
        base = compare(mesh, scene, (TYPE,), resolution, spp, None, model="plain")
        ref = base["_images"]["polygons"]
        rows = {}
        for cond, kw in (WORLD_CONDITIONS if world else CONDITIONS).items():
            r = base if not kw else compare(mesh, scene, (TYPE,), resolution, spp, None,
                                            cycles_image=ref, **{"model": "plain", **kw})
            rows[cond] = _row(r, W if world else None, ref)
        out["cases"][name] = {"cycles_seconds": base["cycles_seconds"], **rows}
        if name == "decorativePlant" and not world:
            out["cases"]["decorativePlant pot"] = _pot(mesh, scene, spp, resolution)
    return out


def _pot(mesh, scene, spp, resolution):
    """The pot alone, on the whole plant's grid: luminance ratio on fully covered pixels."""
    grid = Grid.from_bounds(*mesh.bounds(), resolution)
    pot_i = next(i for i, m in enumerate(mesh.materials) if m.name == "PotMat")
    pot = mesh.take_faces(np.flatnonzero(mesh.material == pot_i))
    base = compare(pot, scene, (TYPE,), resolution, spp, None, grid=grid, model="plain")
    ref = base["_images"]["polygons"]
    mask = ref[..., 3] > 0.999
    out = {"pixels": int(mask.sum())}
    for cond, kw in (("plain", {}), ("sheets", {"sheets": True}),
                     ("correlated", {"model": "correlated"})):
        r = base if not kw else compare(pot, scene, (TYPE,), resolution, spp, None, grid=grid,
                                        cycles_image=ref, **{"model": "plain", **kw})
        img = r["_images"][TYPE]
        out[f"{cond}_luminance_ratio"] = round(float((img[..., :3] @ LUMA)[mask].mean()
                                                     / (ref[..., :3] @ LUMA)[mask].mean()), 3)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="the tree only, 96^2, 16 spp")
    p.add_argument("--world", action="store_true", help="grey world only: world-light shadows")
    p.add_argument("--assets", default=ASSETS, help=f"folder of the real assets (default {ASSETS})")
    p.add_argument("--resolution", type=int, default=50, help="voxels along the longest axis")
    a = p.parse_args(argv)
    print(json.dumps(run(a.quick, a.world, a.assets, a.resolution), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
