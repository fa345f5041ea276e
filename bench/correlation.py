"""What the default model's correlation data (core.correlation) costs: bake time and file bytes.

For the sample tree (100k quads) and every real asset in ``../shared/data/real`` (cm, Y-up),
at 50^3 and 128^3, improved:24 is baked with ``model="correlated"`` (the default) and with
``model="plain"`` (the method's model: no correlation data), alternately in this process
(medians of ``runs`` each), and both are saved: the ratios correlated / plain of bake seconds
and of the stored pair's bytes (.vdb + .a3t). Budget: both ratios <= 1.25.

    .venv/bin/python bench/correlation.py [--quick]

``--quick``: the tree only (10k quads), 32^3 and 50^3, one run.
"""
from __future__ import annotations

import os
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import statistics  # noqa: E402

from bench.timing import main as bench_main  # noqa: E402
from core import store  # noqa: E402
from core.bake import bake  # noqa: E402
from core.grid import Grid  # noqa: E402
from core.samples import make_tree  # noqa: E402

ASSETS = os.path.join(os.path.dirname(ROOT), "shared", "data", "real")
BUDGET = 1.25


def meshes(quick):
    yield "sample tree", make_tree(seed=0, polygons=10_000 if quick else 100_000)
    if quick:
        return
    from core.cli import read_mesh

    for name in sorted(os.listdir(ASSETS)):
        obj = os.path.join(ASSETS, name, f"{name}.obj")
        if os.path.exists(obj):
            yield name, read_mesh(obj, scale=0.01, y_up=True)


def measure(mesh, res, runs):
    grid = Grid.from_bounds(*mesh.bounds(), res)
    times = {"plain": [], "correlated": []}
    results = {}
    for _ in range(runs):  # alternate, so load changes hit both alike
        for model in times:
            t0 = time.perf_counter()
            results[model] = bake(mesh, grid, kind="improved", points=24, model=model)
            times[model].append(time.perf_counter() - t0)
    out = {"active_voxels": results["plain"].texture.n_voxels}
    with tempfile.TemporaryDirectory() as d:
        for model, r in results.items():
            sizes = store.save(os.path.join(d, model), r.texture)
            out[f"{model}_bytes"] = int(sum(sizes.values()))
            out[f"{model}_seconds"] = round(statistics.median(times[model]), 4)
    out["time_ratio"] = round(out["correlated_seconds"] / out["plain_seconds"], 3)
    out["bytes_ratio"] = round(out["correlated_bytes"] / out["plain_bytes"], 3)
    out["within_budget"] = out["time_ratio"] <= BUDGET and out["bytes_ratio"] <= BUDGET
    return out


def run(quick: bool = False) -> dict:
    runs = 1 if quick else 3
    out = {"bench": "correlation", "quick": quick, "budget": BUDGET, "type": "improved:24",
           "cases": {}}
    for name, mesh in meshes(quick):
        for res in ((32, 50) if quick else (50, 128)):
            out["cases"][f"{name} {res}^3"] = measure(mesh, res, runs)
    return out


if __name__ == "__main__":
    raise SystemExit(bench_main(run, __doc__))
