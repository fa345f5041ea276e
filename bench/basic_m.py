"""Measure the basic type's interpolation exponent m (docs/method.md#313-rendering-from-the-spheres, rho(V)).

For the sample tree (``make_tree(seed=0)``, 100,000 quads) at 50^3 it bakes the exact
density (improved type, all points, merge tolerance 0: rho(V) = sum S_i c_i over the
sub-polygons) and, for every direction count N, a basic texture; then for every m of a sweep
it evaluates the normalised interpolation rho(V) = sum rho_i w_i / sum w_i, w_i = max(0,
V.N_i)^m, at ``n_dirs`` random directions (seeded) in every active voxel and reports

* ``mean_rel``   — mean over (voxel, direction) of |rho_interp - rho_exact| / rho_exact
  (entries with rho_exact <= 1e-9 * max are left out: one-sided bark seen from behind holds
  nothing there);
* ``median_rel`` — its median;
* ``l1_rel``     — sum |rho_interp - rho_exact| / sum rho_exact: the density-weighted
  relative error, **the figure m is chosen by**.

Why not ``mean_rel``: it is dominated by a few per cent of entries where rho_exact is nearly
0 (one-sided bark voxels seen near grazing from behind), where any smoothing is a large
*relative* error however small in absolute terms; it keeps rising toward nearest-neighbour
(m -> inf) even where the median and the L1 error of the bulk get worse (N = 14: mean_rel
prefers m = 96, median and L1 m = 6). ``best`` records the choice by each figure.

Prints one JSON document with the sweep, the best m per N and the fitted constant of the
rule ``m = c * N`` (``core.textures.basic.default_m``).

    .venv/bin/python bench/basic_m.py [--quick]

``--quick`` (CI smoke check): a 10,000-quad tree at 20^3, 100 directions, N in {6, 26}.
"""
from __future__ import annotations

import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from bench.timing import main as bench_main  # noqa: E402
from core.bake import bake  # noqa: E402
from core.grid import Grid  # noqa: E402
from core.samples import make_tree  # noqa: E402

NS = (6, 14, 24, 26, 42, 162)
MS = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96)


def exact_density(tex, dirs, chunk=50):
    return np.concatenate([tex.density(dirs[i:i + chunk]) for i in range(0, len(dirs), chunk)], axis=1)


def errors(interp, exact, ok):
    d = np.abs(interp - exact)
    rel = d[ok] / exact[ok]
    return {"mean_rel": float(rel.mean()), "median_rel": float(np.median(rel)),
            "l1_rel": float(d.sum() / exact.sum())}


def fit_rule(best: dict) -> float:
    """c of m = c * N (m ~ 1 / spacing^2, spacing ~ 1 / sqrt(N)): least squares in log m."""
    ns = np.array(sorted(best), dtype=float)
    ms = np.array([best[int(n)] for n in ns], dtype=float)
    return float(np.exp(np.mean(np.log(ms / ns))))


def run(quick: bool = False) -> dict:
    polygons, res, n_dirs = (10_000, 20, 100) if quick else (100_000, 50, 500)
    ns = (6, 26) if quick else NS
    t0 = time.perf_counter()
    mesh = make_tree(seed=0, polygons=polygons)
    grid = Grid.from_bounds(*mesh.bounds(), res)
    rng = np.random.default_rng(12345)
    dirs = rng.normal(size=(n_dirs, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    ref = bake(mesh, grid, kind="improved", points=None, merge_deg=0).texture
    exact = exact_density(ref, dirs)
    ok = exact > 1e-9 * exact.max()
    out = {"mesh": {"quads": polygons, "triangles": mesh.n_faces}, "grid": list(grid.dims),
           "active_voxels": ref.n_voxels, "directions": n_dirs, "excluded_entries": int((~ok).sum()),
           "sweep": {}, "best": {}}
    for n in ns:
        tex = bake(mesh, grid, kind="basic", points=n, m=1.0).texture
        assert np.array_equal(tex.voxels, ref.voxels)
        rows = {}
        for m in MS:
            tex.m = float(m)
            rows[str(m)] = errors(exact_density(tex, dirs), exact, ok)
        best_m = min(MS, key=lambda m: rows[str(m)]["l1_rel"])
        out["sweep"][str(n)] = rows
        out["best"][str(n)] = {"m": best_m, "at_best": rows[str(best_m)], "at_m1": rows["1"],
                               "by_mean_rel": min(MS, key=lambda m: rows[str(m)]["mean_rel"]),
                               "by_median_rel": min(MS, key=lambda m: rows[str(m)]["median_rel"])}
    best = {int(n): v["m"] for n, v in out["best"].items()}
    out["rule_c"] = fit_rule(best)
    out["seconds"] = time.perf_counter() - t0
    return out


def main(argv=None) -> int:
    return bench_main(run, __doc__, argv)


if __name__ == "__main__":
    raise SystemExit(main())
