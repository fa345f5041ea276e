"""Memory estimates against measured peak RSS (core.budget).

Each case runs in its own child process: it builds its input (mesh and grid, or a stored
texture), resets the kernel's peak-RSS mark (``/proc/self/clear_refs`` 5), notes the resident
size, runs the operation the estimate is for (a bake *with* the save of the pair, as
``python -m core bake`` does; a clip; a render; a load) and reports the peak over that
baseline (``VmHWM`` - ``VmRSS`` before) beside ``ru_maxrss`` (the whole process). The figure
of merit is ``estimate / peak``: >= 1 everywhere (no bake the estimate lets through can use
more), and <= 3 on the real assets (honest bakes are not refused for nothing).

Cases: the sample tree; the shared real assets (``--scale 0.01 --y-up``) at 64^3, 128^3 and 256^3;
ten adversarial inputs, each sized to fit in memory so its peak can be measured (at their
full sizes, from the issue, the same estimates refuse them in milliseconds; ``refusals``
times that); a render and a load.

    .venv/bin/python bench/memory.py [--quick] [--only real,adversarial] [--resolutions 128,256]

Under load (other processes on the machine) the figures do not change much: memory, not time.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

REAL = os.path.join(os.path.dirname(ROOT), "shared", "data", "real")
REAL_ASSETS = ("decorativePlant/decorativePlant.obj", "littlePlant/littlePlant.obj",
               "bush/bush.obj", "palm/palm.obj", "spider_plant/spider_plant.obj")


# -- adversarial meshes (built in the child) -------------------------------------------------

def _mesh(v, f):
    import numpy as np

    from core.mesh import Material, Mesh

    return Mesh(np.asarray(v, float), np.asarray(f, np.int64), None, None, [Material("m")])


def adversarial(name, n):
    """Mesh of the adversarial case ``name`` with size parameter ``n``."""
    import numpy as np

    rng = np.random.default_rng(0)
    if name == "floor_and_wall":  # one face over every column, one over every slab: N x slabs
        return _mesh([[0, 0, 0.01], [1, 0, 0.02], [0, 1, 0.03], [0, 0, 0], [1, 1, 0], [0.5, 0.5, 1]],
                     [[0, 1, 2], [3, 4, 5]])
    if name == "two_spanning_triangles":  # the two triangles spanning the grid
        return _mesh([[0, 0, 0], [1, 0, 0.3], [1, 1, 1], [0, 1, 0.7]], [[0, 1, 2], [0, 2, 3]])
    if name == "three_quads":  # three orthogonal quads through the centre
        v = [[0, 0, .5], [1, 0, .5], [1, 1, .5], [0, 1, .5], [0, .5, 0], [1, .5, 0], [1, .5, 1],
             [0, .5, 1], [.5, 0, 0], [.5, 1, 0], [.5, 1, 1], [.5, 0, 1]]
        f = [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [8, 9, 10], [8, 10, 11]]
        return _mesh(v, f)
    if name == "coincident_triangles":  # n copies of one large triangle
        v = [[0, 0, 0], [1, 0, 0.5], [0.3, 1, 1]]
        return _mesh(v, np.zeros((n, 3), np.int64) + [0, 1, 2])
    if name == "scattered_specks":  # n tiny triangles far apart: one VDB leaf each
        c = rng.random((n, 3))
        tri = c[:, None, :] + 1e-4 * rng.random((n, 3, 3))
        tri[0, 0], tri[1, 0] = 0.0, 1.0
        return _mesh(tri.reshape(-1, 3), np.arange(3 * n).reshape(n, 3))
    if name == "needles":  # n long slivers across the box (perimeter-dominated)
        a, b = rng.random((n, 3)), rng.random((n, 3))
        c = a + 1e-3 * rng.standard_normal((n, 3))
        tri = np.stack([a, b, c], axis=1)
        return _mesh(tri.reshape(-1, 3), np.arange(3 * n).reshape(n, 3))
    if name == "one_voxel_crowd":  # n triangles inside one voxel (the per-face terms)
        tri = 0.5 + 1e-3 * rng.random((n, 3, 3))
        tri[0, 0], tri[1, 0] = 0.0, 1.0
        return _mesh(tri.reshape(-1, 3), np.arange(3 * n).reshape(n, 3))
    if name == "staircase":  # n large random triangles: many multi-voxel faces per batch
        tri = rng.random((n, 3, 3))
        return _mesh(tri.reshape(-1, 3), np.arange(3 * n).reshape(n, 3))
    raise ValueError(name)


# -- the child ---------------------------------------------------------------------------------

def _status(key):
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    return 0


def _reset_peak():
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")


def child(spec: dict) -> dict:
    import numpy as np

    from core import budget, store
    from core.bake import BakeSettings, bake
    from core.grid import Grid

    op = spec["op"]
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        if op in ("bake", "clip"):
            if spec["mesh"].startswith("adv:"):
                _, name, n = spec["mesh"].split(":")
                mesh = adversarial(name, int(n))
            elif spec["mesh"].startswith("sample:"):
                from core.cli import build_sample

                mesh = build_sample(spec["mesh"][7:], size=spec.get("polygons"))
                if spec.get("colors"):  # per-corner colours (what the add-on reads from Blender)
                    mesh.colors = np.random.default_rng(1).random((mesh.n_faces, 3, 3))
            else:
                from core.meshio import load_mesh

                mesh = load_mesh(spec["mesh"], scale=spec.get("scale", 1.0), y_up=spec.get("y_up", False))
            grid = Grid.from_bounds(*mesh.bounds(), spec["resolution"])
            out["faces"] = int(mesh.n_faces)
            if op == "bake":
                settings = BakeSettings(kind=spec.get("kind", "improved"), points=spec.get("points", 24),
                                        sheets=spec.get("sheets", False),
                                        shells=spec.get("shells", True))
                # the estimate as the bake makes it (after the twin merge and the merge order)
                captured = {}
                real = budget.estimate_memory

                def spy(*a, **k):
                    captured["r"] = real(*a, **k)
                    return captured["r"]

                import core.bake

                core.bake.estimate_memory = spy
                _reset_peak()
                base = _status("VmRSS")
                result = bake(mesh, grid, settings)
                store.save(os.path.join(tmp, "t"), result.texture)
                out["pieces_estimate"], out["estimate"] = captured["r"]
                out["pieces"] = result.stats["sub_polygons"]
            else:
                from core.clip import clip_mesh

                out["pieces_estimate"], out["estimate"] = budget.estimate_clip(mesh, grid)
                _reset_peak()
                base = _status("VmRSS")
                sub = clip_mesh(mesh, grid, with_vertices=False)
                out["pieces"] = len(sub)
        elif op == "prepare":  # the texture a load or render case reads, baked in its own child
            from core.cli import build_sample

            mesh = build_sample("tree", size=spec.get("polygons", 20_000))
            grid = Grid.from_bounds(*mesh.bounds(), spec["resolution"])
            store.save(spec["prefix"], bake(mesh, grid, BakeSettings(kind=spec.get("kind", "improved"))).texture)
            lo, hi = mesh.bounds()
            return {"bounds": [lo.tolist(), hi.tolist()]}
        elif op in ("render", "load"):
            from core.render import render
            from core.scene import load_scene

            prefix = spec["prefix"]
            lo, hi = (np.asarray(b) for b in spec["bounds"])
            if op == "load":
                from core import sidecar

                entries = sidecar.read_table(prefix + ".a3t")
                out["estimate"] = budget.estimate_load(os.path.getsize(prefix + ".a3t"), entries)
                _reset_peak()
                base = _status("VmRSS")
                store.load(prefix)
            else:
                tex = store.load(prefix)
                c = ((lo + hi) / 2).tolist()
                size = spec["size"]
                scene = load_scene({"camera": {"type": "orthographic", "location": [c[0], c[1] - 5, c[2]],
                                               "look_at": c, "ortho_scale": float(np.max(hi - lo)) * 1.2,
                                               "resolution": [size, size]},
                                    "lights": [{"type": "sun", "direction": [0.3, -0.5, 0.8], "strength": 3}]})
                out["estimate"] = budget.estimate_render(tex, scene, spec.get("samples", 1))
                _reset_peak()
                base = _status("VmRSS")
                render(tex, scene, samples=spec.get("samples", 1))
        else:
            raise ValueError(op)
        out["peak"] = _status("VmHWM") - base
        out["maxrss"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return out


def _child(spec: dict, timeout: float) -> dict:
    p = subprocess.run([sys.executable, os.path.abspath(__file__), "--child", json.dumps(spec)],
                       capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    if p.returncode != 0:
        raise RuntimeError(f"{spec}: {p.stderr.strip()[-2000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def run_case(spec: dict, timeout: float = 600) -> dict:
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        if spec["op"] in ("render", "load"):  # a fresh process reads what another one baked
            prep = dict(spec, op="prepare", prefix=os.path.join(tmp, "t"))
            spec = dict(spec, prefix=prep["prefix"], **_child(prep, timeout))
        r = _child(spec, timeout)
    r.update(spec)
    r.pop("prefix", None)
    r.pop("bounds", None)
    r["ratio"] = round(r["estimate"] / max(r["peak"], 1), 3)
    r["seconds"] = round(time.perf_counter() - t0, 2)
    for k in ("estimate", "peak", "maxrss"):
        r[k + "_mib"] = round(r.pop(k) / 2**20, 1)
    return r


ADVERSARIAL = (  # (mesh, resolution, op, extra): sized so the peak can be measured
    ("adv:floor_and_wall:2", 400, "bake", {}),
    ("adv:two_spanning_triangles:2", 600, "bake", {}),
    ("adv:three_quads:6", 400, "bake", {}),
    ("adv:coincident_triangles:2000", 16, "bake", {}),
    ("adv:scattered_specks:30000", 600, "bake", {}),
    ("adv:needles:3000", 256, "bake", {}),
    # (at 1,000,000 faces core.shells' candidate pairs, before the estimate, took 17.7 GB)
    # 20,000: the shell search's work bound refuses it (tests/test_hostile.py), so without it
    ("adv:one_voxel_crowd:4000", 4, "bake", {}),
    ("adv:one_voxel_crowd:20000", 4, "bake", {"shells": False}),
    ("adv:staircase:2000", 64, "bake", {"sheets": True}),
    ("sample:tree", 64, "bake", {"kind": "basic", "points": 96, "polygons": 20_000}),
    ("adv:coincident_triangles:20000", 16, "clip", {}),
)

#: The issue's inputs at full size: each must be refused (by its estimate) at once.
REFUSALS = (
    ("adv:floor_and_wall:2", 1000),
    ("adv:three_quads:6", 1000),  # the issue's --voxel-size 1e-3 on three unit quads
    ("adv:coincident_triangles:1000000", 16),
)


def refusal(mesh_spec, res) -> dict:
    from core import budget
    from core.bake import BakeSettings
    from core.errors import InputError
    from core.grid import Grid

    _, name, n = mesh_spec.split(":")
    mesh = adversarial(name, int(n))
    grid = Grid.from_bounds(*mesh.bounds(), res)
    t0 = time.perf_counter()
    _, peak = budget.estimate_memory(mesh, grid, BakeSettings())
    try:
        budget.refuse_over(peak, None, "this bake", "-")
        refused = False
    except InputError:
        refused = True
    return {"mesh": mesh_spec, "resolution": res, "estimate_gib": round(peak / 2**30, 2),
            "refused": refused, "seconds": round(time.perf_counter() - t0, 3)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="a few small cases (CI smoke run)")
    ap.add_argument("--only", default="",
                    help="comma-separated groups to run: tree, real, adversarial, render, load "
                         "(default: all)")
    ap.add_argument("--resolutions", default="64,128,256",
                    help="the real assets' resolutions (default 64,128,256)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(json.loads(args.child))))
        return 0
    cases = []
    if args.quick:
        cases.append({"op": "bake", "mesh": "sample:tree", "resolution": 32, "polygons": 20_000})
        cases.append({"op": "bake", "mesh": "adv:floor_and_wall:2", "resolution": 200})
    else:
        groups = set(filter(None, args.only.split(","))) or {"tree", "real", "adversarial",
                                                              "render", "load"}
        if "tree" in groups:
            for res in (64, 128):
                cases.append({"op": "bake", "mesh": "sample:tree", "resolution": res})
            cases.append({"op": "bake", "mesh": "sample:tree", "resolution": 128, "colors": True})
        if "real" in groups:
            for rel in REAL_ASSETS:
                path = os.path.join(REAL, rel)
                if os.path.isfile(path):
                    for res in map(int, args.resolutions.split(",")):
                        cases.append({"op": "bake", "mesh": path, "resolution": res,
                                      "scale": 0.01, "y_up": True, "real": True})
        if "adversarial" in groups:
            for mesh, res, op, extra in ADVERSARIAL:
                cases.append({"op": op, "mesh": mesh, "resolution": res, "adversarial": True,
                              **extra})
        if "render" in groups:
            cases.append({"op": "render", "resolution": 64, "size": 256, "samples": 4})
            cases.append({"op": "render", "resolution": 128, "size": 128, "samples": 16})
            cases.append({"op": "render", "resolution": 64, "size": 512, "samples": 4})
        if "load" in groups:
            cases.append({"op": "load", "resolution": 128})
            cases.append({"op": "load", "resolution": 64, "kind": "basic"})
    rows = []
    for c in cases:  # one line per case on stderr as it ends (a full run takes minutes)
        try:
            rows.append(run_case(c))
        except (RuntimeError, subprocess.TimeoutExpired) as e:  # a killed child is a result too
            rows.append(dict(c, error=str(e)[-300:], ratio=0.0, estimate_mib=None, peak_mib=None))
        r = rows[-1]
        print(f"{r['op']} {os.path.basename(r.get('mesh', 'tree'))} {r['resolution']}: estimate "
              f"{r['estimate_mib']} MiB, peak {r['peak_mib']} MiB, ratio {r['ratio']}",
              file=sys.stderr, flush=True)
    ratios = [r["ratio"] for r in rows]
    real = [r["ratio"] for r in rows if r.get("real")]
    doc = {"cases": [{k: r.get(k) for k in ("op", "mesh", "resolution", "estimate_mib",
                                            "peak_mib", "ratio")} | r for r in rows],
           "min_ratio": min(ratios), "max_ratio_real": max(real) if real else None,
           "target": "estimate / peak >= 1 everywhere, <= 3 on the real assets",
           "ok": min(ratios) >= 1.0 and (not real or max(real) <= 3.0)}
    if not args.quick and not args.only:
        doc["refusals"] = [refusal(m, r) for m, r in REFUSALS]
    print(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
