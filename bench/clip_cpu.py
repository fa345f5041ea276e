"""One-thread CPU seconds of the clip as the bake runs it, optionally against another checkout.

For each case (a real asset from ``../shared/data/real`` as the CLI loads it, or ``tree`` for
``make_tree(seed=0)``): the faces in the bake's merge order, ``core.clip.iter_clip(mesh,
grid, with_vertices=False, with_centroids=<the bake's mask>)`` with ``THREADS`` threads
(default 1), ``time.process_time`` around each run: min and median of ``runs``. CPU seconds of
one thread are what a loaded machine moves least; wall seconds are printed beside them.

``--against DIR`` loads ``DIR/core/clip.py`` (an older checkout, e.g. a ``git worktree`` of
main) beside this one's and alternates the two run by run in this process, then says whether
their pieces, areas and moments are bit-identical.

    .venv/bin/python bench/clip_cpu.py [bush:128 palm:256 tree:128 ...] [--runs 5]
        [--threads 1] [--against ../before] [--untextured] [--quick]
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time
from pathlib import Path

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

import core.clip as clip_module  # noqa: E402
from core import jobs  # noqa: E402
from core.grid import Grid  # noqa: E402
from core.jobs import run  # noqa: E402
from core.textures.improved import DEFAULT_MERGE_DEG, merge_order  # noqa: E402

REAL = Path(ROOT).parent / "shared" / "data" / "real"


def _mesh(name: str):
    if name == "tree":
        from core.samples import make_tree

        return make_tree(seed=0)
    from core.meshio import load_mesh

    obj = next(iter(sorted((REAL / name).glob("*.obj"))), None)
    if obj is None:
        raise SystemExit(f"no OBJ for asset {name!r} under {REAL}")
    return load_mesh(obj, scale=0.01, y_up=True)


def _load_other(directory: str):
    path = Path(directory) / "core" / "clip.py"
    if not path.is_file():
        raise SystemExit(f"--against: {path} does not exist")
    spec = importlib.util.spec_from_file_location("core._clip_against", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # (dataclasses look their module up)
    spec.loader.exec_module(mod)
    return mod


def _same(a, b) -> bool:
    if not (np.array_equal(a.voxel, b.voxel) and np.array_equal(a.face, b.face)
            and np.array_equal(a.area, b.area)):
        return False
    if a.moments_b12 is None or b.moments_b12 is None:
        return a.moments_b12 is None and b.moments_b12 is None
    return np.array_equal(a.moments_b12, b.moments_b12, equal_nan=True)


def case(name: str, res: int, runs: int, modules: dict, untextured: bool) -> dict:
    mesh = _mesh(name)
    grid = Grid.from_bounds(mesh.vertices.min(0), mesh.vertices.max(0), res)
    geometry = mesh.face_geometry()
    order, _ = merge_order(geometry.normal, mesh.material, DEFAULT_MERGE_DEG)
    mesh, geometry = mesh.take_faces(order), geometry.take(order)
    wanted = mesh.textured or mesh.colors is not None  # as core.bake asks
    if mesh.textured and mesh.colors is None:
        wanted = mesh.textured_materials()[mesh.material]
    if untextured:
        wanted = False
    cpu = {k: [] for k in modules}
    wall = {k: [] for k in modules}
    result = {}
    for rep in range(runs + 1):  # the first round warms caches and is not counted
        for key, mod in modules.items():
            c, w = time.process_time(), time.perf_counter()
            result[key] = run(mod.iter_clip(mesh, grid, with_vertices=False, with_centroids=wanted,
                                            validate=False, geometry=geometry))
            if rep:
                cpu[key].append(time.process_time() - c)
                wall[key].append(time.perf_counter() - w)
    out = {"asset": name, "resolution": res, "pieces": len(result["this"]),
           "moments": not untextured and bool(np.any(wanted))}
    for key in modules:
        out[key] = {"cpu_min_s": round(min(cpu[key]), 4), "cpu_median_s": round(float(np.median(cpu[key])), 4),
                    "wall_median_s": round(float(np.median(wall[key])), 4)}
    if "against" in modules:
        out["cpu_this_over_against"] = round(min(cpu["this"]) / min(cpu["against"]), 3)
        out["bit_identical"] = _same(result["this"], result["against"])
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("cases", nargs="*", help="NAME:RESOLUTION (default bush:128 palm:256 tree:128)")
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--against", help="another checkout whose core/clip.py to alternate with")
    p.add_argument("--untextured", action="store_true", help="no moments (the untextured bake)")
    p.add_argument("--quick", action="store_true", help="littlePlant at 50^3, one run (smoke check)")
    a = p.parse_args(argv)
    cases = ["littlePlant:50"] if a.quick else (a.cases or ["bush:128", "palm:256", "tree:128"])
    runs = 1 if a.quick else max(1, a.runs)
    modules = {"this": clip_module}
    if a.against:
        modules["against"] = _load_other(a.against)
    for mod in list(modules.values()) + [jobs]:
        mod.THREADS = max(1, a.threads)
    rows = []
    for spec in cases:
        name, _, res = spec.partition(":")
        rows.append(case(name, int(res or 128), runs, modules, a.untextured))
        print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    print(json.dumps({"bench": "clip_cpu", "threads": a.threads, "load_average": os.getloadavg()[0],
                      "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    if "--" in sys.argv:  # blender --background --python bench/clip_cpu.py -- ...
        raise SystemExit(main(sys.argv[sys.argv.index("--") + 1:]))
    raise SystemExit(main())
