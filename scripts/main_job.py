"""The main job (the README's first command): the sample tree from .blend to baked textures,
previews, a Cycles reference and the comparison, all in ``out/``.

    .venv/bin/python scripts/main_job.py [--blend sample_blends/tree.blend] [--object tree]
        [--out out] [--resolution 50] [--size 256 256] [--spp 64] [--docs-image auto|none|PATH]
    blender --background --python scripts/main_job.py -- [same options]

Steps: (1) the add-on's Bake Selected (through scripts/bake.py, as an artist's headless run)
bakes the improved and basic types at 24 points and renders each preview from the .blend's
camera and sun; (2) bench/compare.py renders the polygons in Cycles from the same camera and
light, bakes isotropic / basic / improved and ray-marches them, and writes the side-by-side
image; (3) a stats table (sizes on disk, seconds, errors against Cycles) goes to
``out/stats.md`` and ``out/stats.json``, with rows for the improved type baked with the method's
plain model, alone, rendered with the hot-spot correction, and baked with sheets too (the
plain model's optional corrections; the other rows are the default correlated model). A run with the
documented settings also refreshes docs/images/compare.png, the README's picture. It prints
where everything is.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

TYPES = ("isotropic", "basic:24", "improved:24")


def parse(argv):
    if "--" in argv:
        argv = argv[argv.index("--") + 1:]
    elif "--python" in argv:
        argv = []
    else:
        argv = argv[1:]
    p = argparse.ArgumentParser(prog="main_job.py", description=__doc__.splitlines()[0])
    p.add_argument("--blend", default=os.path.join(ROOT, "sample_blends", "tree.blend"))
    p.add_argument("--object", default="tree")
    p.add_argument("--out", default=os.path.join(ROOT, "out"))
    p.add_argument("--resolution", type=int, default=50)
    p.add_argument("--size", type=int, nargs=2, default=(256, 256), metavar=("W", "H"))
    p.add_argument("--spp", type=int, default=64, help="Cycles samples per pixel")
    p.add_argument("--docs-image", default="auto", metavar="PATH",
                   help="also write compare.png here; 'auto' (default): docs/images/compare.png "
                        "when the run uses the documented settings, 'none': nowhere")
    return p.parse_args(argv)


def docs_image_target(a):
    """Where the run refreshes the README's picture, or None. Only a run with the documented
    settings may replace the committed image, so a quick or test run never shrinks it."""
    if a.docs_image == "none":
        return None
    if a.docs_image != "auto":
        return os.path.abspath(a.docs_image)
    defaults = parse(["main_job.py"])
    same = (os.path.abspath(a.blend) == os.path.abspath(defaults.blend) and a.object == defaults.object
            and a.resolution == defaults.resolution and a.spp == defaults.spp
            and tuple(a.size) == tuple(defaults.size))
    return os.path.join(ROOT, "docs", "images", "compare.png") if same else None


def copy_atomically(src: str, dst: str) -> None:
    """dst gets src's bytes whole or not at all (temp file beside it, then rename)."""
    os.makedirs(os.path.dirname(dst), exist_ok=True)
    tmp = f"{dst}.tmp{os.getpid()}"
    try:
        shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def main(argv) -> int:
    a = parse(argv)
    os.makedirs(a.out, exist_ok=True)
    sys.path.insert(0, os.path.join(ROOT, "scripts"))
    import bake as bake_script  # scripts/bake.py: the add-on's operators, headless

    t0 = time.perf_counter()
    texdir = os.path.join(a.out, "textures")
    files = {}
    for kind in ("improved", "basic"):
        sub = os.path.join(texdir, kind)
        rc = bake_script.main(["bake.py", a.blend, "--objects", a.object, "--out", sub,
                               "--resolution", str(a.resolution), "--type", kind, "--points", "24",
                               "--preview", "--preview-size", str(a.size[0]), str(a.size[1])])
        if rc != 0:
            return rc
        files[kind] = {f: os.path.getsize(os.path.join(sub, f)) for f in sorted(os.listdir(sub))}
    addon_seconds = time.perf_counter() - t0

    import bpy

    from bench.compare import compare, load_mesh_spec

    mesh = load_mesh_spec(f"{a.blend}:{a.object}")  # opens the .blend again, gathers the object
    addon = sys.modules["aniso3dtex"].aniso3dtex_addon
    scene, warnings = addon.scene_export.scene_dict(bpy.context.scene, tuple(a.size))
    for w in warnings:
        print(f"main: warning: {w}", file=sys.stderr)
    with open(os.path.join(a.out, "scene.json"), "w") as f:
        json.dump(scene, f, indent=2)
    res = compare(mesh, scene, TYPES, a.resolution, a.spp, a.out)
    res.pop("_images", None)
    # the improved type baked with the method's plain model, alone and with the renderer's
    # optional hot-spot correction, against the same Cycles image
    import numpy as np

    ref = np.load(os.path.join(a.out, "polygons.npy"))
    plain = compare(mesh, scene, ("improved:24",), a.resolution, a.spp, None, cycles_image=ref,
                    model="plain")
    res["types"]["improved:24 plain"] = plain["types"]["improved:24"]
    hot = compare(mesh, scene, ("improved:24",), a.resolution, a.spp, None, cycles_image=ref,
                  hotspot="auto", model="plain")
    res["types"]["improved:24 hot-spot"] = hot["types"]["improved:24"]
    # ... and baked with sheets, rendered with both optional corrections
    both = compare(mesh, scene, ("improved:24",), a.resolution, a.spp, None, cycles_image=ref,
                   hotspot="auto", sheets=True, model="plain")
    res["types"]["improved:24 sheets + hot-spot"] = both["types"]["improved:24"]

    rows = ["| type | files on disk (bytes) | bake s | render s | lum bias % | alpha bias % | RGB RMSE | alpha RMSE |",
            "|---|---|---|---|---|---|---|---|"]
    for t, m in res["types"].items():
        kind = t.split(":")[0]
        size = sum(files[kind].values()) - sum(v for k, v in files[kind].items() if k.endswith(".png")) \
            if kind in files and " " not in t else "-"  # (the plain-model bakes are not saved)
        full = m["full"]
        rows.append(f"| {t} | {size} | {m['bake_seconds']} | {m['render_seconds']} | "
                    f"{full.get('luminance_bias_pct', float('nan')):.1f} | {full.get('alpha_bias_pct', float('nan')):.1f} | "
                    f"{full.get('rgb_rmse', float('nan')):.4f} | {full.get('alpha_rmse', float('nan')):.4f} |")
    table = "\n".join(rows)
    stats = {"blend": a.blend, "object": a.object, "resolution": a.resolution, "files": files,
             "addon_bake_and_preview_seconds": round(addon_seconds, 2), "compare": res}
    with open(os.path.join(a.out, "stats.json"), "w") as f:
        json.dump(stats, f, indent=2)
    with open(os.path.join(a.out, "stats.md"), "w") as f:
        f.write(f"# aniso3dtex main job: {os.path.basename(a.blend)}:{a.object} at {a.resolution}^3\n\n")
        f.write(f"Cycles reference: {a.spp} spp in {res['cycles_seconds']} s, {a.size[0]}x{a.size[1]}\n\n")
        f.write(table + "\n")
    print(table)
    print(f"main: textures and previews in {texdir}")
    print(f"main: side-by-side (polygons | isotropic | basic | improved | difference): "
          f"{os.path.join(a.out, 'compare.png')}")
    print(f"main: stats in {os.path.join(a.out, 'stats.md')} and stats.json")
    target = docs_image_target(a)
    if target:
        copy_atomically(os.path.join(a.out, "compare.png"), target)
        print(f"main: the README's picture refreshed: {target}")
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main(sys.argv))
    except Exception as exc:  # one line, as every script here
        if os.environ.get("ANISO3DTEX_DEBUG") == "1":
            raise
        print(f"aniso3dtex: error: {' '.join(str(exc).split())}", file=sys.stderr)
        raise SystemExit(2)
