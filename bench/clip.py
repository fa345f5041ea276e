"""Benchmark core.clip against OpenVDB's mesh-to-level-set and trimesh's voxelizer.

Prints one JSON document. For the sample tree (``make_tree(seed=0)``: 100,000 quads = 200,000
triangles) at 50^3 and 128^3 it times, on the same triangles and the same voxel size ``h``:

* ours     — ``core.clip.clip_mesh(mesh, grid, with_vertices=False)``
* openvdb  — ``openvdb.FloatGrid.createLevelSetFromPolygons`` (narrow band, default width 3),
  with a linear transform of voxel size ``h`` placed on our grid's lattice
* trimesh  — ``trimesh.Trimesh(vertices, faces, process=False).voxelized(pitch=h)``

Each time is the median of ``runs`` runs (3, or 1 with ``--quick``). The tools do different
work (we compute exact per-voxel areas, OpenVDB a signed-distance band, trimesh an
occupancy surface sampling), so the ratios say how our cost compares, not who is "faster"
at the same job.

    .venv/bin/python bench/clip.py [--quick]

``--quick`` (the CI smoke check) uses a 10,000-quad tree and one run of each.
"""
from __future__ import annotations

import datetime
import os
import platform
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from bench.timing import main as bench_main, median_time, openvdb_level_set  # noqa: E402
from core.clip import clip_mesh  # noqa: E402
from core.grid import Grid  # noqa: E402
from core.samples import make_tree  # noqa: E402

RESOLUTIONS = (50, 128)


def run(quick: bool = False) -> dict:
    """Run the benchmark; return the JSON-ready result dict."""
    polygons = 10_000 if quick else 100_000
    runs = 1 if quick else 3
    mesh = make_tree(seed=0, polygons=polygons)
    lo, hi = mesh.bounds()

    import trimesh

    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)

    results = []
    for res in RESOLUTIONS:
        grid = Grid.from_bounds(lo, hi, res)
        h = grid.h
        t_ours, sub = median_time(lambda: clip_mesh(mesh, grid, with_vertices=False), runs)

        t_vdb, level_set = median_time(openvdb_level_set(mesh, grid), runs)

        t_tm, vox = median_time(lambda: tm.voxelized(pitch=h), runs)

        results.append({
            "resolution": res,
            "dims": list(grid.dims),
            "voxel_size": h,
            "ours_s": round(t_ours, 4),
            "openvdb_s": round(t_vdb, 4),
            "trimesh_s": round(t_tm, 4),
            "ours_over_openvdb": round(t_ours / t_vdb, 3),
            "ours_over_trimesh": round(t_ours / t_tm, 3),
            "sub_polygons": len(sub),
            "active_voxels": sub.active_voxels,
            "area_rel_error": float(abs(sub.area_out - sub.area_in) / sub.area_in),
            "openvdb_active_voxels": int(level_set.activeVoxelCount()),
            "trimesh_filled_voxels": int(vox.filled_count),
        })
    return {
        "benchmark": "clip",
        "quick": bool(quick),
        "date": datetime.date.today().isoformat(),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(), "numpy": np.__version__,
                    "trimesh": trimesh.__version__},
        "mesh": {"generator": "core.samples.make_tree", "seed": 0, "polygons": polygons,
                 "triangles": mesh.n_faces},
        "runs": runs,
        "timing": "median wall-clock seconds; ours with with_vertices=False",
        "results": results,
    }


def main(argv=None) -> int:
    return bench_main(run, __doc__, argv)


if __name__ == "__main__":
    sys.exit(main())
