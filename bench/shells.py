"""Benchmark the thin-shell search (core.shells) and the bake's other steps outside clip,
register and write against the bake they serve and against OpenVDB.

For the sample tree and every shared real asset (cm, Y-up, scale 0.01), at 50^3 and 128^3:
``core.shells.find_shells`` on the faces exactly as the bake prepares them (twins merged,
merge-ordered, two-sided materials), timed beside the untextured bake's clip + register in
the same process. ``shells_over_bake`` is the target ratio (<= 0.10); ``double_layer_faces``
is what the search found. ``steps_s``: the other pre/post steps of ``core.bake.iter_bake`` on
the same mesh (twin merge, face geometry, merge order and the reordering, the memory
estimate, the sheets; the correlation data is bench/correlation.py's), ``other_s`` their sum
with the search, ``other_over_openvdb`` that over OpenVDB's ``createLevelSetFromPolygons`` of
the same triangles in the same run (target <= 0.10). Medians of 3 (1 with ``--quick``).

    .venv/bin/python bench/shells.py [--quick]
"""
from __future__ import annotations

import dataclasses
import os
import sys
from pathlib import Path

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from bench.timing import main as bench_main, median_time, openvdb_level_set  # noqa: E402
from core.bake import BakeSettings, bake  # noqa: E402
from core.budget import estimate_memory  # noqa: E402
from core.grid import Grid  # noqa: E402
from core.sheets import face_sheets  # noqa: E402
from core.shells import find_shells  # noqa: E402
from core.textures.improved import merge_order  # noqa: E402

REAL = Path(ROOT).parent / "shared" / "data" / "real"


def meshes(quick):
    """(name, mesh) of the sample tree and every real asset, each as the CLI reads it."""
    from core.cli import build_sample
    from core.meshio import load_mesh

    yield "sample:tree", build_sample("tree", size=10_000 if quick else None)
    for obj in sorted(REAL.glob("*/*.obj")):
        yield obj.parent.name, load_mesh(obj, scale=0.01, y_up=True)


def untextured(mesh):
    """The mesh without UVs nor images: the bake of the geometry alone."""
    mats = [dataclasses.replace(m, image=None) for m in mesh.materials]
    return dataclasses.replace(mesh, uvs=None, materials=mats)


def prepared(mesh):
    """(mesh, geometry) as core.bake prepares them for the default (improved) bake."""
    mesh, _ = mesh.merge_twin_faces()
    geometry = mesh.face_geometry()
    order, _ = merge_order(geometry.normal, mesh.material, BakeSettings().merge_deg)
    return mesh.take_faces(order), geometry.take(order)


def shell_inputs(mesh, grid):
    """(mesh, geometry, h, two_sided) as core.bake passes them to find_shells."""
    mesh, geometry = prepared(mesh)
    two_sided = np.array([bool(m.two_sided) for m in mesh.materials])
    return mesh, geometry, grid.h, two_sided


def steps(mesh, grid, runs):
    """Median seconds of iter_bake's steps outside clip, register, write and the search."""
    settings = BakeSettings()
    out = {"twin_merge": median_time(lambda: mesh.merge_twin_faces(), runs)[0]}
    merged, _ = mesh.merge_twin_faces()
    out["geometry"], g = median_time(lambda: merged.face_geometry(), runs)

    def order():
        o, _ = merge_order(g.normal, merged.material, settings.merge_deg)
        return merged.take_faces(o), g.take(o)

    out["merge_order"], (m2, g2) = median_time(order, runs)
    out["estimate"] = median_time(lambda: estimate_memory(m2, grid, settings, g2), runs)[0]
    out["sheets"] = median_time(lambda: face_sheets(m2, g2, with_joins=True), runs)[0]
    return {k: round(v, 4) for k, v in out.items()}


def run(quick: bool = False) -> dict:
    runs = 1 if quick else 3
    rows = []
    for name, mesh in meshes(quick):
        mesh = untextured(mesh.validate())
        for res in ((50,) if quick else (50, 128)):
            grid = Grid.from_bounds(*mesh.bounds(), res)
            args = shell_inputs(mesh, grid)
            t_shells, sh = median_time(lambda: find_shells(*args), runs)
            # clip + register of the same bake, its own shell search left out
            bakes = [bake(mesh, grid, kind="improved", points=24).stats["seconds"] for _ in range(runs)]
            t_bake = float(np.median([s["clip"] + s["register"] for s in bakes]))
            t_steps = steps(mesh, grid, runs)
            t_vdb = median_time(openvdb_level_set(mesh, grid), runs)[0]
            other = t_shells + sum(t_steps.values())
            rows.append({"mesh": name, "resolution": res, "triangles": mesh.n_faces,
                         "double_layer_faces": sh.faces, "double_layer_area": sh.area,
                         "shells_s": round(t_shells, 4), "clip_register_s": round(t_bake, 4),
                         "shells_over_bake": round(t_shells / t_bake, 4),
                         "steps_s": t_steps, "other_s": round(other, 4),
                         "openvdb_s": round(t_vdb, 4), "other_over_openvdb": round(other / t_vdb, 4)})
    return {"bench": "shells", "quick": quick, "target_shells_over_bake": 0.10,
            "target_other_over_openvdb": 0.10, "rows": rows,
            "worst_shells_over_bake": max(r["shells_over_bake"] for r in rows),
            "worst_other_over_openvdb": max(r["other_over_openvdb"] for r in rows)}


def main(argv=None) -> int:
    return bench_main(run, __doc__, argv)


if __name__ == "__main__":
    raise SystemExit(main())
