"""Where the palm's excess light sits: the trunk, the fronds, or their partly covered pixels,
and which obstacles the hot-spot term's shared depth comes from.

Every pixel of the bench's view (bench/fidelity_real.py) is split by what its supersampled
rays hit first among the polygons (bench/visibility_study.py's exact ray/triangle hits): a
share t of trunk rays, f of frond rays, 1 - t - f of none. Each image's luminance is then
summed with those weights (the trunk part, the fronds part, the uncovered part of partly
covered pixels) and given as a share of Cycles' whole luminance, for the default model and
for it with the hot-spot term's obstacles limited to one part: the shared depth H of
core.render.shared_light_depth sums the crossed voxels' light depth times the share of
their obstacles that blocks the eye path too, which depends on each obstacle voxel's sheet
size (core.correlation ``size``); setting that size to ~0 in the voxels holding trunk (or in
the others) removes their contribution. ``--fronds`` also compares the fronds alone
(Leaves, OldLeaves) with a Cycles render of the fronds alone (cached like the bench's), the
correlated model's terms added one at a time (core.render.CORRELATION_TERMS): luminance,
coverage and luminance per unit coverage biases in %.

    .venv/bin/python bench/palm_parts.py --cache out/fr_cycles_s5 [--views near far]
        [--supersample 4] [--fronds] [--oracle 16]

``--oracle N`` adds the render with each voxel's optical depth toward the eye set to what
N x N rays a pixel measure of its pieces (:func:`_oracle`): the eye side exact per voxel.

Prints JSON. A study, no timings.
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

from bench.compare import LUMA  # noqa: E402
from bench.fidelity_real import VIEWS, cycles_image, framed_scene, load_asset, row_metrics  # noqa: E402
from bench.visibility_study import ray_hits  # noqa: E402

def _log(text):
    print(text, file=sys.stderr, flush=True)


#: a size this small (voxels) shares nothing beyond 1e-6 voxel of path separation
NO_SIZE = 1e-6


def _part_weights(mesh, scene, part_faces, supersample):
    """((H, W) share of each pixel's rays whose first hit is in ``part_faces``, (H, W) share
    that hit anything)."""
    cam = scene.camera
    ray, tri, _, _, s, _ = ray_hits(mesh.vertices[mesh.faces], cam, cam.width, cam.height,
                                    supersample)
    order = np.lexsort((s, ray))
    ray, tri = ray[order], tri[order]
    first = np.r_[True, ray[1:] != ray[:-1]]
    W, H = cam.width * supersample, cam.height * supersample
    hit, part = np.zeros(W * H), np.zeros(W * H)
    hit[ray[first]] = 1.0
    part[ray[first]] = part_faces[tri[first]]

    def down(a):
        return a.reshape(cam.height, supersample, cam.width, supersample).mean(axis=(1, 3))
    return down(part), down(hit)


def study(views=("near", "far"), supersample=4, cache_dir=None, fronds=False, spp=64,
          oracle=0):
    from bench.cycles_reference import diffuse_only
    import core.render as R
    from core.bake import bake
    from core.grid import Grid
    from core.render import render
    from core.scene import load_scene

    cache_dir = cache_dir or os.path.join(ROOT, "out", "fidelity_real", "cycles")
    mesh = diffuse_only(load_asset("palm"))
    names = [m.name for m in mesh.materials]
    is_trunk = mesh.material == names.index("Trunk")
    out = {"asset": "palm", "supersample": supersample, "views": {}}
    for view in views:
        v = VIEWS[view]
        scene_d = framed_scene(mesh, v["size"], v["distance"])
        scene = load_scene(scene_d)
        ref = cycles_image("palm", view, mesh, scene_d, spp, cache_dir, _log)[0]
        t, hit = _part_weights(mesh, scene, is_trunk.astype(float), supersample)
        weights = {"trunk": t, "fronds": hit - t, "uncovered": 1.0 - hit}
        grid = Grid.from_bounds(*mesh.bounds(), v["resolution"])
        tex = bake(mesh, grid, kind="improved", points=24).texture
        trunk_vox = bake(mesh.take_faces(np.flatnonzero(is_trunk)), grid, kind="improved",
                         points=24).texture.voxels
        with_trunk = np.isin(tex.voxels, trunk_vox)
        size = tex.correlation.size.copy()
        lr = ref[..., :3] @ LUMA
        row = {"cycles": {k: round(float((lr * w).sum() / lr.sum()), 3)
                          for k, w in weights.items()},
               "mean_size_voxels": {"with trunk": round(float(np.median(size[with_trunk])), 3),
                                    "fronds only": round(float(np.median(size[~with_trunk])), 3)}}
        cases = {"default": size,
                 "no sharing by trunk voxels": np.where(with_trunk, NO_SIZE, size),
                 "no sharing by frond voxels": np.where(with_trunk, size, NO_SIZE),
                 "frond voxels' size halved": np.where(with_trunk, size, 0.5 * size),
                 "no sharing at all": np.full_like(size, NO_SIZE)}
        for name, s in cases.items():
            tex.correlation.size = s
            img = np.asarray(render(tex, scene, samples=v["samples"]))
            li = img[..., :3] @ LUMA
            m = row_metrics(ref, img)
            row[name] = {"luminance_bias_pct": round(m["luminance_bias_pct"], 2),
                         "coverage_bias_pct": round(m["coverage_bias_pct"], 2),
                         **{k: round(float((li * w).sum() / lr.sum()), 3)
                            for k, w in weights.items()}}
        tex.correlation.size = size
        part = mesh.take_faces(np.flatnonzero(~is_trunk))
        if fronds:
            ref_f = cycles_image("palm-fronds", view, part, scene_d, spp, cache_dir, _log)[0]
            tex_f = bake(part, grid, kind="improved", points=24).texture
            row["fronds alone"] = {}
            every = R.CORRELATION_TERMS
            for terms in ((), ("eye",), ("eye", "light"), ("eye", "light", "hotspot"), every):
                R.CORRELATION_TERMS = terms
                try:
                    img = np.asarray(render(tex_f, scene, samples=v["samples"]))
                finally:
                    R.CORRELATION_TERMS = every
                m = row_metrics(ref_f, img)
                lum, cov = m["luminance_bias_pct"], m["coverage_bias_pct"]
                name = "default" if terms == every else "+".join(terms) or "no term"
                row["fronds alone"][name] = [round(lum, 2), round(cov, 2), round(
                    100.0 * ((1.0 + lum / 100.0) / (1.0 + cov / 100.0) - 1.0), 2)]
        if oracle:
            row["eye depth from the rays"] = {
                "whole palm": _oracle(mesh, scene, grid, ref, v["samples"], oracle),
                "fronds alone": _oracle(part, scene, grid, ref_f, v["samples"], oracle)
                if fronds else None}
        out["views"][f"{view} {v['resolution']}^3"] = row
    return out


#: voxels crossed by fewer rays than this keep the model's eye depth in :func:`_oracle`
ORACLE_MIN_RAYS = 30
#: voxels whose rays are covered beyond this keep it too (-ln(1 - c) is unbounded at 1)
ORACLE_MAX_COVERAGE = 0.98


def _oracle(mesh, scene, grid, ref, samples, supersample):
    """The eye side exact per voxel: the default bake rendered with each voxel's
    optical depth toward the eye set to the one its pieces give the rays crossing it,
    -ln(1 - the share of them that hit its pieces) (bench/visibility_study.py's rays; voxels
    crossed by ORACLE_MIN_RAYS rays or more and not saturated; the others keep the model's).
    The emission scales with it as with omega, so the shading per unit coverage is the
    model's. Exact per voxel, not across voxels: a sheet spanning several voxels along a ray
    is counted in each (what the continuity term is for), so near, where the fronds' leaflets
    span voxels, it over-covers."""
    from bench.visibility_study import _hits
    from core.bake import bake
    from core.render import render

    cam = scene.camera
    ray, vox, g, s, p, first, front = _hits(mesh, scene, grid, supersample)
    tex = bake(mesh, grid, kind="improved", points=24).texture
    n = tex.n_voxels
    pos = np.minimum(np.searchsorted(tex.voxels, vox), n - 1)
    mine = tex.voxels[pos] == vox
    centres = tex.grid.centers(tex.voxels)
    V = cam.view_dirs(centres)
    dist = np.linalg.norm(centres - np.asarray(cam.location), axis=1)
    ray_side = 2.0 * np.tan(np.radians(cam.fov_y_deg) / 2.0) / (cam.height * supersample) * dist
    crossing = grid.h ** 2 * np.abs(V).sum(axis=1) / ray_side ** 2
    cov = np.bincount(pos[front & mine], minlength=n) / crossing
    model = tex.density_at(V) * tex.correlation.interpolate(V) / np.abs(V).sum(axis=1)
    good = (crossing >= ORACLE_MIN_RAYS) & (cov > 0) & (cov < ORACLE_MAX_COVERAGE) & (model > 0)
    scale = np.ones(n)
    scale[good] = -np.log1p(-cov[good]) / model[good]
    corr = tex.correlation
    plain = corr.interpolate

    def eye_scaled(dirs):  # the eye side's call (the view directions) only
        out = plain(dirs)
        return out * scale if dirs.shape == V.shape and np.array_equal(dirs, V) else out
    corr.interpolate = eye_scaled
    try:
        m = row_metrics(ref, np.asarray(render(tex, scene, samples=samples)))
    finally:
        corr.interpolate = plain
    return {"voxels_set": int(good.sum()), "voxels": int(n),
            "luminance_bias_pct": round(m["luminance_bias_pct"], 2),
            "coverage_bias_pct": round(m["coverage_bias_pct"], 2)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/palm_parts.py", description=__doc__.split("\n")[0])
    ap.add_argument("--views", nargs="+", default=list(VIEWS), choices=sorted(VIEWS))
    ap.add_argument("--supersample", type=int, default=4)
    ap.add_argument("--cache", default=None, help="folder of the cached Cycles references")
    ap.add_argument("--fronds", action="store_true", help="also the fronds alone against Cycles")
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--oracle", type=int, default=0, metavar="SUPERSAMPLE",
                    help="also the render with each voxel's eye depth from that many rays a "
                         "pixel side (0: not)")
    a = ap.parse_args(argv)
    print(json.dumps(study(tuple(a.views), a.supersample, a.cache, a.fronds, a.spp,
                                 a.oracle), indent=1))
    return 0


if __name__ == "__main__":
    # blender --background --python bench/palm_parts.py -- ...: the arguments after "--"
    raise SystemExit(main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else None))
