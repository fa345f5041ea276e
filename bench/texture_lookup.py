"""The texture lookup alone (``core.surfels.surfels_from`` on a textured bake's pieces), in
CPU seconds on one thread, beside OpenVDB's level set of the same triangles in the same run.

For each asset (``../shared/data/real``, loaded as ``python -m core bake X.obj --scale 0.01
--y-up`` loads it) and resolution: one bake as shipped keeps its clipped pieces; then
``runs`` lookups of them, one thread (``core.jobs.THREADS = 1``), ``time.process_time``
around each, and OpenVDB's ``createLevelSetFromPolygons`` of the same triangles, wall and
CPU. Prints JSON: per case the pieces, ``lookup_cpu_s`` (min and median), ``us_per_piece``
and ``lookup_cpu_over_openvdb_cpu`` (the lookup's one-thread CPU over OpenVDB's CPU, all its
threads, same run). CPU seconds move much less with the shared machine's load than wall
seconds do; a two-thread wall figure is ``bench/textured.py``'s ``texture_s``.

``--sweep`` (the two-core study): the lookup alone with each of ``--threads`` thread counts
and ``--blocks`` block sizes (log2 pieces, ``core.surfels.TEXTURE_BLOCK``), the settings
interleaved run by run; per setting wall and CPU seconds (medians) and the wall speed-up of
each thread count over one thread at the same block size. Only a quiet machine can say
whether threads help: under load the scheduler's autogroups (``/proc/sys/kernel/
sched_autogroup_enabled``) give a session the same share of the cores however many threads
it runs.

    .venv/bin/python bench/texture_lookup.py [--only bush,palm] [--res 128] [--runs 5]
        [--sweep --threads 1,2 --blocks 13,15,17]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from bench.textured import REAL, cpu_seconds, load  # noqa: E402
from bench.timing import openvdb_level_set  # noqa: E402
from core import bake as bake_module  # noqa: E402
from core import jobs  # noqa: E402
from core.grid import Grid  # noqa: E402
from core.surfels import surfels_from  # noqa: E402


def pieces_of(mesh, grid):
    """The clipped pieces (with their moments) ``surfels_from`` gets in a bake of ``mesh``."""
    kept = {}

    def keep(sub, m, one_sided=False):
        kept["args"] = (sub, m, one_sided, sub.moments_b12)
        return surfels_from(sub, m, one_sided=one_sided)

    bake_module.surfels_from = keep
    try:
        bake_module.bake(mesh, grid)
    finally:
        bake_module.surfels_from = surfels_from
    sub, m, one_sided, moments = kept["args"]
    sub.moments_b12 = moments  # (the bake frees them after the lookup)
    return sub, m, one_sided


def case(name, res, runs):
    mesh = load(str(REAL / name / f"{name}.obj"))[0]
    grid = Grid.from_bounds(*mesh.bounds(), res)
    sub, m, one_sided = pieces_of(mesh, grid)
    threads, jobs.THREADS = jobs.THREADS, 1
    try:
        cpu = []
        for _ in range(runs):
            t = time.process_time()
            surfels_from(sub, m, one_sided=one_sided)
            cpu.append(time.process_time() - t)
    finally:
        jobs.THREADS = threads
    build = openvdb_level_set(mesh, grid)
    vdb_wall, vdb_cpu = [], []
    for _ in range(runs):
        c0, t0 = cpu_seconds(), time.perf_counter()
        build()
        vdb_wall.append(time.perf_counter() - t0)
        vdb_cpu.append(cpu_seconds() - c0)
    med = float(np.median(cpu))
    return {"asset": name, "resolution": res, "pieces": len(sub.face),
            "lookup_cpu_s": {"min": round(min(cpu), 4), "median": round(med, 4)},
            "us_per_piece": round(1e6 * med / max(len(sub.face), 1), 3),
            "openvdb_s": round(float(np.median(vdb_wall)), 4),
            "openvdb_cpu_s": round(float(np.median(vdb_cpu)), 4),
            "lookup_cpu_over_openvdb_cpu": round(med / max(float(np.median(vdb_cpu)), 1e-9), 3)}


def sweep(name, res, runs, threads, blocks):
    """The lookup's wall and CPU seconds per (threads, block) setting, interleaved."""
    from core import surfels

    mesh = load(str(REAL / name / f"{name}.obj"))[0]
    grid = Grid.from_bounds(*mesh.bounds(), res)
    sub, m, one_sided = pieces_of(mesh, grid)
    saved = jobs.THREADS, surfels.TEXTURE_BLOCK
    times = {}
    try:
        for _ in range(runs):
            for b in blocks:
                for t in threads:
                    jobs.THREADS, surfels.TEXTURE_BLOCK = t, 1 << b
                    c0, w0 = time.process_time(), time.perf_counter()
                    surfels_from(sub, m, one_sided=one_sided)
                    times.setdefault((t, b), []).append((time.perf_counter() - w0,
                                                         time.process_time() - c0))
    finally:
        jobs.THREADS, surfels.TEXTURE_BLOCK = saved
    rows = []
    for (t, b), v in sorted(times.items()):
        v = np.array(v)
        one = float(np.median(np.array(times[(1, b)])[:, 0])) if (1, b) in times else None
        wall = float(np.median(v[:, 0]))
        rows.append({"threads": t, "block_log2": b, "wall_s": round(wall, 4),
                     "cpu_s": round(float(np.median(v[:, 1])), 4),
                     "speedup_over_one_thread": None if one is None else round(one / wall, 3)})
    return {"asset": name, "resolution": res, "pieces": len(sub.face),
            "load_average": round(os.getloadavg()[0], 2), "settings": rows}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", default="bush,palm", help="comma-separated real assets")
    p.add_argument("--res", default="128", help="comma-separated grid resolutions")
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--sweep", action="store_true", help="threads x block sizes (the two-core study)")
    p.add_argument("--threads", default="1,2", help="with --sweep: comma-separated thread counts")
    p.add_argument("--blocks", default="13,15,17", help="with --sweep: comma-separated log2 block sizes")
    a = p.parse_args(argv)
    names = [n for n in a.only.split(",") if n]
    missing = [n for n in names if not (REAL / n / f"{n}.obj").is_file()]
    if missing:
        print(f"no real asset {', '.join(missing)} in {REAL}", file=sys.stderr)
        return 2
    if a.sweep:
        th = [int(t) for t in a.threads.split(",") if t]
        bl = [int(b) for b in a.blocks.split(",") if b]
        rows = [sweep(n, int(r), a.runs, th, bl) for n in names for r in a.res.split(",")]
        print(json.dumps({"bench": "texture_lookup_sweep", "cases": rows}, indent=2))
        return 0
    rows = [case(n, int(r), a.runs) for n in names for r in a.res.split(",")]
    print(json.dumps({"bench": "texture_lookup", "cases": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
