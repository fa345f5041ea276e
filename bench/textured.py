"""Benchmark textured bakes against OpenVDB, on the real assets as a user loads them.

Every asset in ``../shared/data/real`` (loaded as ``python -m core bake X.obj --scale 0.01
--y-up`` loads it: OBJ + MTL + images) and the sample tree, at 50^3, 128^3 and 256^3. For
each, measured in this process, medians of ``runs``:

* ``openvdb_s``: OpenVDB's ``FloatGrid.createLevelSetFromPolygons`` of the same triangles
  and voxel size (bench.timing);
* ``textured`` / ``untextured``: the improved bake (24 points) as shipped and with every
  image dropped, then the write (``store.save``): clip, register, write seconds, their sum
  ``crw_s`` and ``over_openvdb`` = crw_s / openvdb_s (target <= 1.0, stretch 0.5);
* ``load_s``: reading the OBJ + MTL + images, reported beside the bake;
* ``bake_write_cpu_s`` / ``openvdb_cpu_s``: CPU seconds (all threads) of the same work, and
  their ratio ``cpu_over_openvdb_cpu`` (the shared machine's load moves it less; the bake's
  CPU includes its mesh preparation, so it is an upper bound of clip + register + write).

``rss``: peak RSS (``VmHWM`` of a child process) of the 128^3 bake of each textured asset,
textured and untextured, and their ratio (target <= 1.3). ``scaling``: a textured sample
tree (its leaves UV-mapped to the bush's ``leaf.png``, with alpha cut-outs; its bark's UVs
repeating) of ~100k, ~300k and ~1M triangles at 128^3, and the exponent of a log-log fit of
bake time against sub-polygons (target <= 1.1), beside the untextured exponent (wall and
CPU seconds).

Each row also has ``total_s`` (the whole bake + write, what the user waits for, load
excluded) and ``total_over_openvdb``, ``clip_over_openvdb``, ``register_over_openvdb``,
register's parts (``texture_s`` the lookup, ``registration_s``, ``sheets_s``,
``correlation_s``; ``texture_over_openvdb``), and for textured assets
``textured_over_untextured`` (total_s of the two bakes: target ~1.1).

    .venv/bin/python bench/textured.py [--quick] [--only bush,palm] [--res 128]
        [--parts timings,rss,scaling] [--runs 3]

``--only``/``--res``/``--parts`` narrow the run while iterating (the full run takes many
minutes); reported figures come from a full run. Absolute seconds depend on the machine's
load; the ratios are what to compare.
"""
from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from bench.timing import openvdb_level_set  # noqa: E402
from core import store  # noqa: E402
from core.bake import bake  # noqa: E402
from core.grid import Grid  # noqa: E402
from core.mesh import Mesh  # noqa: E402

REAL = Path(ROOT).parent / "shared" / "data" / "real"


#: ``--only``: asset names to keep (None: all).
ONLY = None


def assets(quick: bool) -> list:
    """(name, spec) of every real asset (an OBJ per folder) and the sample tree."""
    found = sorted(p for p in REAL.glob("*/*.obj")) if REAL.is_dir() else []
    if quick:
        found = [p for p in found if p.stem == "littlePlant"]
    out = [(p.stem, str(p)) for p in found] + [("sample:tree", "sample:tree")]
    return [a for a in out if ONLY is None or a[0] in ONLY or a[0].split(":")[-1] in ONLY]


def load(spec: str, quick: bool = False):
    """(mesh, seconds) as the CLI loads ``spec`` (real assets: cm, Y-up)."""
    from core.cli import build_sample, read_mesh

    t0 = time.perf_counter()
    if spec.startswith("sample:"):
        mesh = build_sample("tree", size=10_000 if quick else None)
    else:
        mesh = read_mesh(spec, 0.01, True)
    return mesh, time.perf_counter() - t0


def untextured(mesh: Mesh) -> Mesh:
    """``mesh`` with its images dropped (material colours kept)."""
    return Mesh(mesh.vertices, mesh.faces, mesh.material, mesh.uvs,
                [replace(m, image=None) for m in mesh.materials])


def cpu_seconds() -> float:
    """This process's CPU seconds, all threads (user + system)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def bake_and_write(mesh, grid, runs):
    """Median seconds {clip, register, write, crw, bake, bake_write_cpu}, and the result's
    stats. ``bake_write_cpu_s``: CPU seconds of the whole bake and write, all threads (less
    moved by other processes' load than wall time)."""
    rows, stats = [], None
    with tempfile.TemporaryDirectory() as d:
        for _ in range(runs):
            c0 = cpu_seconds()
            t0 = time.perf_counter()
            r = bake(mesh, grid, kind="improved", points=24)
            t1 = time.perf_counter()
            store.save(os.path.join(d, "t"), r.texture)
            t2 = time.perf_counter()
            c1 = cpu_seconds()
            s = r.stats["seconds"]
            parts = s["register_parts"]
            rows.append((s["clip"], s["register"], t2 - t1, s["clip"] + s["register"] + t2 - t1,
                         t1 - t0, c1 - c0, parts["texture"], parts["registration"],
                         parts["sheets"], parts["correlation"]))
            stats = r.stats
    med = np.median(np.array(rows), axis=0)
    return dict(zip(("clip_s", "register_s", "write_s", "crw_s", "bake_s", "bake_write_cpu_s",
                     "texture_s", "registration_s", "sheets_s", "correlation_s"),
                    (round(float(v), 4) for v in med))), stats


def openvdb_seconds(mesh, grid, runs):
    """(median wall seconds, median CPU seconds) of OpenVDB's level set of ``mesh``."""
    build = openvdb_level_set(mesh, grid)
    wall, cpu = [], []
    for _ in range(runs):
        c0, t0 = cpu_seconds(), time.perf_counter()
        build()
        wall.append(time.perf_counter() - t0)
        cpu.append(cpu_seconds() - c0)
    return float(np.median(wall)), float(np.median(cpu))


def timings(quick: bool, resolutions=None, runs=None) -> list:
    runs = runs or (1 if quick else 3)
    out = []
    for name, spec in assets(quick):
        mesh, t_load = load(spec, quick)
        for res in resolutions or ((32,) if quick else (50, 128, 256)):
            grid = Grid.from_bounds(*mesh.bounds(), res)
            t_vdb, c_vdb = openvdb_seconds(mesh, grid, runs)
            row = {"asset": name, "resolution": res, "triangles": mesh.n_faces,
                   "textured_asset": mesh.textured, "load_s": round(t_load, 4),
                   "openvdb_s": round(t_vdb, 4), "openvdb_cpu_s": round(c_vdb, 4)}
            variants = [("textured", mesh)] if mesh.textured else []
            variants.append(("untextured", untextured(mesh)))
            for label, m in variants:
                t, stats = bake_and_write(m, grid, runs)
                t["over_openvdb"] = round(t["crw_s"] / t_vdb, 3)
                t["register_over_openvdb"] = round(t["register_s"] / t_vdb, 3)
                t["clip_over_openvdb"] = round(t["clip_s"] / t_vdb, 3)
                t["texture_over_openvdb"] = round(t["texture_s"] / t_vdb, 3)
                t["total_s"] = round(t["bake_s"] + t["write_s"], 4)
                t["total_over_openvdb"] = round(t["total_s"] / t_vdb, 3)
                t["cpu_over_openvdb_cpu"] = round(t["bake_write_cpu_s"] / max(c_vdb, 1e-9), 3)
                t["sub_polygons"] = stats["sub_polygons"]
                row[label] = t
            if "textured" in row:
                row["textured_over_untextured"] = round(
                    row["textured"]["total_s"] / row["untextured"]["total_s"], 3)
            out.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)  # progress for long runs
    return out


_CHILD = """
import sys, json
sys.path.insert(0, {root!r})
from bench.textured import load, untextured, textured_tree, peak_rss_MB
from core.grid import Grid
from core.bake import bake
spec, strip, res = {spec!r}, {strip!r}, {res!r}
mesh = textured_tree({quads}) if spec == "textured_tree" else load(spec)[0]
if strip:
    mesh = untextured(mesh)
before = peak_rss_MB()
bake(mesh, Grid.from_bounds(*mesh.bounds(), res), kind="improved", points=24)
print(json.dumps({{"before_MB": before, "peak_MB": peak_rss_MB()}}))
"""


def peak_rss_MB() -> float:
    """This process's peak RSS: ``VmHWM`` (ru_maxrss on Linux keeps the forking parent's
    peak across exec, so a child of a large bench process would report the parent's)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def child_rss(spec, strip, res, quads=0):
    code = _CHILD.format(root=ROOT, spec=spec, strip=strip, res=res, quads=quads)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if proc.returncode != 0:
        return {"error": proc.stderr.strip().splitlines()[-1:]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def rss(quick: bool, resolutions=None) -> list:
    res = 32 if quick else (resolutions or (128,))[0]
    rows = []
    specs = [(n, s) for n, s in assets(quick) if not s.startswith("sample:")]
    if ONLY is None or "textured_tree" in ONLY or "tree" in ONLY:
        specs.append(("textured_tree", "textured_tree"))
    for name, spec in specs:
        quads = 10_000 if quick else 100_000
        tex, plain = child_rss(spec, False, res, quads), child_rss(spec, True, res, quads)
        if "error" in tex or "error" in plain:
            rows.append({"asset": name, "textured": tex, "untextured": plain})
            continue
        rows.append({"asset": name, "resolution": res, "textured_peak_MB": round(tex["peak_MB"], 1),
                     "untextured_peak_MB": round(plain["peak_MB"], 1),
                     "after_load_MB": round(plain["before_MB"], 1),
                     "ratio": round(tex["peak_MB"] / plain["peak_MB"], 3)})
    return rows


def textured_tree(quads: int = 100_000) -> Mesh:
    """The sample tree with UVs: each leaf quad maps the whole of the bush's ``leaf.png``
    (alpha cut-outs), the bark quads a 2 x 2 repeat of the same image (wrapping UVs)."""
    from PIL import Image

    from core.meshio import image_to_linear
    from core.samples import make_tree

    mesh = make_tree(seed=0, polygons=quads)
    with Image.open(REAL / "bush" / "leaf.png") as im:
        image = image_to_linear(im)
    # make_tree splits quad (a, b, c, d) into (a, b, c) and (a, c, d)
    quad_uv = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], dtype=np.float64)
    uvs = np.tile(quad_uv, (mesh.n_faces // 2, 1, 1))
    bark = mesh.material == 0
    uvs[bark] *= 2.0
    mats = [replace(m, image=image) for m in mesh.materials]
    return Mesh(mesh.vertices, mesh.faces, mesh.material, uvs, mats)


def scaling(quick: bool, runs: int | None = None) -> dict:
    sizes = (5_000, 15_000, 50_000) if quick else (50_000, 150_000, 500_000)
    runs = runs or (1 if quick else 3)
    out = {}
    for label in ("textured", "untextured"):
        rows = []
        for quads in sizes:
            mesh = textured_tree(quads)
            if label == "untextured":
                mesh = untextured(mesh)
            grid = Grid.from_bounds(*mesh.bounds(), 64 if quick else 128)
            walls, cpus = [], []
            for _ in range(runs):
                c0, t0 = cpu_seconds(), time.perf_counter()
                r = bake(mesh, grid, kind="improved", points=24)
                walls.append(time.perf_counter() - t0)
                cpus.append(cpu_seconds() - c0)
            rows.append({"triangles": mesh.n_faces, "sub_polygons": r.stats["sub_polygons"],
                         "bake_s": round(float(np.median(walls)), 3),
                         "bake_cpu_s": round(float(np.median(cpus)), 3)})
        x = np.log([r["sub_polygons"] for r in rows])
        fit = {k: round(float(np.polyfit(x, np.log([r[k] for r in rows]), 1)[0]), 3)
               for k in ("bake_s", "bake_cpu_s")}
        out[label] = {"rows": rows, "exponent_vs_sub_polygons": fit["bake_s"],
                      "cpu_exponent_vs_sub_polygons": fit["bake_cpu_s"]}
    return out


PARTS = ("timings", "rss", "scaling")


def run(quick: bool = False, parts=PARTS, resolutions=None, runs=None) -> dict:
    out = {"bench": "textured", "quick": quick}
    if "timings" in parts:
        out["timings"] = timings(quick, resolutions, runs)
    if "rss" in parts:
        out["rss"] = rss(quick, resolutions)
    if "scaling" in parts:
        out["scaling"] = scaling(quick, runs)
    return out


def main(argv=None) -> int:
    global ONLY
    import argparse

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small sizes, one run each (CI smoke check)")
    p.add_argument("--only", help="comma-separated asset names (bush, palm, tree, textured_tree, ...)")
    p.add_argument("--res", help="comma-separated grid resolutions (default 50,128,256)")
    p.add_argument("--parts", default=",".join(PARTS), help="comma-separated: " + ", ".join(PARTS))
    p.add_argument("--runs", type=int, help="repeats per figure (default 3, --quick 1)")
    a = p.parse_args(argv)
    ONLY = None if not a.only else set(a.only.split(","))
    res = None if not a.res else tuple(int(r) for r in a.res.split(","))
    parts = tuple(x for x in a.parts.split(",") if x)
    bad = [x for x in parts if x not in PARTS]
    if bad:
        p.error(f"unknown part(s) {bad}; choose from {', '.join(PARTS)}")
    print(json.dumps(run(a.quick, parts, res, a.runs), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
