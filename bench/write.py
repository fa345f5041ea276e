"""Benchmark the write phase (``core.store.save``: payload encodings, sidecar compression,
VDB grids) beside the clip of the same bake.

Prints one JSON document: per case (the sample tree at 128^3 and 256^3, two real assets as
shipped, textured), the bake's clip seconds, the median of ``runs`` saves of its texture
(wall and CPU seconds of this process, all threads), the part of it spent in the texture's
``to_arrays`` encodings, ``write_over_clip`` (the figure to compare between builds: both
terms are measured in the same process, so it holds under load) and the files' bytes; and
``directional_s``: deriving the Directional Volume's ``PREFIX.directional.vdb`` from the pair
(core.directional_vdb: at Import as Volume, no longer in the save).

    .venv/bin/python bench/write.py [--quick]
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
from core import store  # noqa: E402
from core.bake import bake  # noqa: E402
from core.grid import Grid  # noqa: E402
from core.meshio import load_mesh  # noqa: E402
from core.samples import make_tree  # noqa: E402

try:  # (absent before session 5: the save fitted the directional grids itself)
    from core import directional_vdb  # noqa: E402
except ImportError:  # pragma: no cover
    directional_vdb = None

REAL = os.path.join(os.path.dirname(ROOT), "shared", "data", "real")


def _timed(fn, runs):
    """(median wall s, median CPU s, last result) of ``runs`` calls."""
    walls, cpus, result = [], [], None
    for _ in range(runs):
        w0, c0 = time.perf_counter(), time.process_time()
        result = fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return sorted(walls)[len(walls) // 2], sorted(cpus)[len(cpus) // 2], result


def case(name, mesh, res, runs, out_dir):
    grid = Grid.from_bounds(*mesh.bounds(), res)
    r = bake(mesh, grid, kind="improved", points=24)
    tex = r.texture
    prefix = os.path.join(out_dir, f"w{res}")
    t_enc, c_enc, _ = _timed(tex.to_arrays, runs)
    t_save, c_save, sizes = _timed(lambda: store.save(prefix, tex), runs)
    # the Directional Volume's file, derived from the pair when a Volume first needs it
    t_dir, c_dir, _ = (_timed(lambda: directional_vdb.write(prefix, store.load(prefix)), runs)
                       if directional_vdb else (0.0, 0.0, None))
    clip = r.stats["seconds"]["clip"]
    return {"case": name, "resolution": res, "active_voxels": int(len(tex.voxels)),
            "clip_s": round(clip, 3), "write_s": round(t_save, 3), "write_cpu_s": round(c_save, 3),
            "encode_s": round(t_enc, 3), "encode_cpu_s": round(c_enc, 3),
            "directional_s": round(t_dir, 3), "directional_cpu_s": round(c_dir, 3),
            "write_over_clip": round(t_save / clip, 3),
            "bytes": {os.path.basename(k): v for k, v in sizes.items()}}


def run(quick):
    runs = 1 if quick else 3
    tree = lambda: make_tree(seed=0, polygons=10_000 if quick else 200_000)  # noqa: E731
    cases = [("sample:tree", tree, (50, 128, 256))]
    if not quick:
        for asset in ("palm", "bush"):
            obj = os.path.join(REAL, asset, f"{asset}.obj")
            if os.path.exists(obj):
                cases.append((asset, lambda obj=obj: load_mesh(obj, scale=0.01, y_up=True), (128, 256)))
    out = []
    with tempfile.TemporaryDirectory() as d:
        for name, make, resolutions in cases:
            mesh = make()
            for res in ((32,) if quick else resolutions):
                out.append(case(name, mesh, res, runs, d))
    return {"cases": out}


if __name__ == "__main__":
    sys.exit(bench_main(run, __doc__))
