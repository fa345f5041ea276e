"""The fold's cost (core.textures.improved.fold_rest): the default (correlated) bake with the
pieces beyond K folded into their nearest points, against the same bake with the method's
remainder (the fold folding nothing), alternated in one process, medians of ``--runs``.

    .venv/bin/python bench/fold_cost.py [--runs 5] [--assets palm spider_plant ...]

Prints JSON: per asset and resolution the median seconds of each and their ratio.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import core.textures.improved as improved  # noqa: E402
from bench.fidelity_real import ASSETS, load_asset  # noqa: E402
from core.bake import bake  # noqa: E402
from core.grid import Grid  # noqa: E402


def measure(mesh, res, runs):
    grid = Grid.from_bounds(*mesh.bounds(), res)
    fold = improved.fold_rest
    times = {"fold": [], "remainder": []}
    for _ in range(runs):
        for name in times:
            improved.fold_rest = fold if name == "fold" else (lambda rest, *a: rest)
            try:
                t0 = time.perf_counter()
                bake(mesh, grid, kind="improved", points=24)
                times[name].append(time.perf_counter() - t0)
            finally:
                improved.fold_rest = fold
    med = {k: statistics.median(v) for k, v in times.items()}
    return {"fold_seconds": round(med["fold"], 4), "remainder_seconds": round(med["remainder"], 4),
            "ratio": round(med["fold"] / med["remainder"], 3)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--assets", nargs="+", default=list(ASSETS), choices=list(ASSETS))
    a = p.parse_args(argv)
    out = {}
    for name in a.assets:
        mesh = load_asset(name)
        for res in (50, 128):
            out[f"{name} {res}^3"] = measure(mesh, res, a.runs)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
