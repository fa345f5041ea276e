"""What the benchmarks share: medians of repeated runs, the OpenVDB reference, the entry point."""
from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np


def median_time(fn, runs: int):
    """(median wall-clock seconds of ``runs`` calls of ``fn``, the last result)."""
    times, result = [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result


def openvdb_level_set(mesh, grid):
    """A call building OpenVDB's narrow-band level set of ``mesh``'s triangles with ``grid``'s
    voxel size, on the same lattice (VDB voxel centres sit at index * h + origin + h/2): the
    C++ reference the bake and the clip are measured against."""
    from core.bundled import openvdb

    vdb = openvdb()
    h = grid.h
    c = [o + 0.5 * h for o in grid.origin]
    transform = vdb.createLinearTransform([[h, 0, 0, 0], [0, h, 0, 0], [0, 0, h, 0], [c[0], c[1], c[2], 1]])
    points = mesh.vertices.astype(np.float32)
    triangles = mesh.faces.astype(np.uint32)  # the nanobind binding takes uint32 indices
    return lambda: vdb.FloatGrid.createLevelSetFromPolygons(points, triangles=triangles, transform=transform)


def main(run, doc: str, argv=None) -> int:
    """``bench/X.py [--quick]``: print ``run(quick)`` as one JSON document."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small sizes, one run each (CI smoke check)")
    print(json.dumps(run(p.parse_args(argv).quick), indent=2))
    return 0
