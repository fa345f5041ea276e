"""The basic type's shading on the flake clouds against Cycles, with improved:24 beside it.

    .venv/bin/python bench/basic_shading.py [--spp 32] [--types improved:24 basic:24 ...]

The clouds and scenes of tests/test_fidelity.py (1 m box, 20^3 voxels, 96^2, sun (0.3, -0.5,
0.8)): random flakes (40,000 x 5 mm) from the top and the side, horizontal flakes (10,000 x
1 cm) from the top, at 30 degrees elevation and at 10 degrees. Prints one JSON object: per
case and type the luminance and coverage bias (%) against Cycles.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from bench.compare import bake_type, metrics, parse_type, render_texture  # noqa: E402
from bench.cycles_reference import diffuse_only, render_polygons  # noqa: E402
from core.samples import make_flakes  # noqa: E402

SUN = {"type": "sun", "direction": [0.3, -0.5, 0.8], "strength": 3.0, "color": [1, 1, 1]}


def _camera(elevation_deg, scale, res=96):
    e = np.radians(elevation_deg)
    v = np.array([0.0, -np.cos(e), np.sin(e)])
    up = [0, 1, 0] if abs(v[2]) > 0.99 else [0, 0, 1]
    return {"type": "orthographic", "location": (3.0 * v).tolist(), "look_at": [0, 0, 0],
            "up": up, "ortho_scale": scale, "resolution": [res, res]}


CASES = {("random", "top"): (90, 1.1), ("random", "side"): (0, 1.1),
         ("horizontal", "top"): (90, 1.1), ("horizontal", "30deg"): (30, 1.45),
         ("horizontal", "10deg"): (10, 1.45)}


def run(types, spp):
    clouds = {"random": diffuse_only(make_flakes(40000, "random", seed=1, edge=0.005)),
              "horizontal": diffuse_only(make_flakes(10000, "horizontal", seed=2, edge=0.01))}
    baked = {(c, t): bake_type(m, *parse_type(t), 20).texture for c, m in clouds.items() for t in types}
    out = {"bench": "basic_shading", "spp": spp, "cases": {}}
    for (cloud, view), (elev, scale) in CASES.items():
        scene = {"camera": _camera(elev, scale), "lights": [SUN], "world": [0, 0, 0]}
        ref = render_polygons(clouds[cloud], scene, spp=spp, seed=3)
        row = {}
        for t in types:
            m = metrics(ref, render_texture(baked[cloud, t], scene))["full"]
            row[t] = {"luminance_bias_pct": round(m["luminance_bias_pct"], 2),
                      "coverage_bias_pct": round(m["alpha_bias_pct"], 2)}
        out["cases"][f"{cloud} {view}"] = row
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--spp", type=int, default=32)
    p.add_argument("--types", nargs="+", default=["improved:24", "basic:24", "basic:26", "basic:42"])
    a = p.parse_args(argv)
    print(json.dumps(run(a.types, a.spp), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
