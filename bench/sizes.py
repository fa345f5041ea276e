"""The method's Table 1 (§4) for the sample tree at 50^3: payload bytes of each type.

Bakes ``make_tree(seed=0)`` (100,000 quads = 200,000 triangles) at 50^3 as

* basic,    24 and 6 directions (default m),
* improved, 24 and 6 points (default merge tolerance),
* isotropic,

and reports ``texture.nbytes()`` (the compact payload of ``to_arrays`` plus the voxel index
array, before file compression) with a per-array breakdown and bytes per point, next to the
size of the mesh written as OBJ text (``core.meshio.write_obj`` to a temporary directory).
The paper's target: improved <= 0.5 x basic at the same point count.

    .venv/bin/python bench/sizes.py [--quick]

``--quick`` (CI smoke check): a 10,000-quad tree at 20^3.
"""
from __future__ import annotations

import os
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from bench.timing import main as bench_main  # noqa: E402
from core.bake import bake  # noqa: E402
from core.grid import Grid  # noqa: E402
from core.meshio import write_obj  # noqa: E402
from core.samples import make_tree  # noqa: E402

MB = 1e6


def describe(tex) -> dict:
    arrays = tex.to_arrays()
    total = tex.nbytes()
    per_array = {k: {"dtype": str(a.dtype), "shape": list(a.shape), "bytes": int(a.nbytes)}
                 for k, a in arrays.items()}
    per_array["voxels"] = {"dtype": str(tex.voxels.dtype), "shape": list(tex.voxels.shape),
                           "bytes": int(tex.voxels.nbytes)}
    return {"bytes": total, "MB": total / MB, "voxels": tex.n_voxels, "points": tex.n_points,
            "bytes_per_point": total / tex.n_points if tex.n_points else None,
            "bytes_per_voxel": total / tex.n_voxels, "arrays": per_array}


def run(quick: bool = False) -> dict:
    polygons, res = (10_000, 20) if quick else (100_000, 50)
    t0 = time.perf_counter()
    mesh = make_tree(seed=0, polygons=polygons)
    grid = Grid.from_bounds(*mesh.bounds(), res)
    with tempfile.TemporaryDirectory() as tmp:
        obj = write_obj(mesh, os.path.join(tmp, "tree.obj"))
        obj_bytes = sum(os.path.getsize(os.path.join(tmp, f)) for f in os.listdir(tmp))
        obj_only = os.path.getsize(obj)
    out = {"mesh": {"quads": polygons, "triangles": mesh.n_faces, "obj_bytes": obj_bytes,
                    "obj_MB": obj_bytes / MB, "obj_file_bytes": obj_only},
           "grid": list(grid.dims), "textures": {}}
    for kind, points in (("basic", 24), ("improved", 24), ("basic", 6), ("improved", 6),
                         ("isotropic", None)):
        tex = bake(mesh, grid, kind=kind, points=points).texture
        out["textures"][f"{kind}_{points}" if points else kind] = describe(tex)
    t = out["textures"]
    out["ratios"] = {
        "improved/basic @24": t["improved_24"]["bytes"] / t["basic_24"]["bytes"],
        "improved/basic @6": t["improved_6"]["bytes"] / t["basic_6"]["bytes"],
        "basic_24/obj": t["basic_24"]["bytes"] / obj_bytes,
        "improved_24/obj": t["improved_24"]["bytes"] / obj_bytes,
        "isotropic/obj": t["isotropic"]["bytes"] / obj_bytes,
        "paper improved/basic @24": 9 / 18,
    }
    out["target_met"] = {k: out["ratios"][f"improved/basic @{k}"] <= 0.5 for k in (24, 6)}
    out["seconds"] = time.perf_counter() - t0
    return out


def main(argv=None) -> int:
    return bench_main(run, __doc__, argv)


if __name__ == "__main__":
    raise SystemExit(main())
