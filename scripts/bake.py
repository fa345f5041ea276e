"""Bake objects of a .blend headless with the aniso3dtex add-on (and optionally render a preview).

Two ways to run it, same options:

    blender --background FILE.blend --python scripts/bake.py -- --objects A B --out DIR \\
        [--resolution 50 | --voxel-size H] [--type improved] [--points 24] [--preview]
        [--memory-budget GIB]
    .venv/bin/python scripts/bake.py FILE.blend --objects A B --out DIR [...]   # bpy module

It registers the add-on from this checkout (the repo root imported as the package
``aniso3dtex``, whatever the folder is called; an already enabled installed copy is used as
is), selects the named objects (meshes, or instancers of meshes: particle emitters, Geometry
Nodes objects, an Empty instancing a collection), and runs the add-on's operators: Bake Selected writes
DIR/NAME.vdb and DIR/NAME.a3t (NAME = the first object's name), --preview renders
DIR/NAME_preview.png from the scene camera, --import-volume adds a Volume object (its
material: --volume-material auto, directional or isotropic; directional derives
DIR/NAME.directional.vdb from the .a3t) and
saves the .blend as DIR/NAME_volume.blend. Prints where the files went; exit code 0 on success,
2 with one line ``aniso3dtex: error: ...`` on stderr otherwise.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROG = "aniso3dtex"
PACKAGE = "aniso3dtex"


class ScriptError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise ScriptError(f"{message} (see scripts/bake.py --help)")


def _argv(argv: list) -> list:
    if "--" in argv:
        return argv[argv.index("--") + 1:]
    if "--python" in argv or "-P" in argv:
        return []  # run by the blender binary without "--": no options of ours
    return argv[1:]


def parse_args(argv: list) -> argparse.Namespace:
    p = _Parser(prog="bake.py", description=__doc__.split("\n")[0])
    p.add_argument("blend", nargs="?", help="the .blend to open (omit when Blender already opened it)")
    p.add_argument("--objects", nargs="+", required=True, metavar="NAME",
                   help="objects to bake (meshes and instancers; their instances count)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--resolution", type=int, default=None, help="voxels along the longest axis (default 50)")
    size.add_argument("--voxel-size", type=float, default=None, help="voxel edge in scene units")
    p.add_argument("--type", choices=["improved", "basic", "isotropic"], default="improved")
    p.add_argument("--points", type=int, default=24, help="improved: normals kept (0 = all); basic: directions")
    p.add_argument("--m", type=float, default=0.0, help="basic: interpolation exponent (0 = measured default)")
    p.add_argument("--one-sided", action="store_true", help="closed meshes: back faces are ignored")
    p.add_argument("--sheets", action="store_true",
                   help="store each voxel's sheet share (surfaces do not shadow themselves)")
    p.add_argument("--no-shells", action="store_true",
                   help="count both layers of thin two-layer shells (default: once)")
    p.add_argument("--model", choices=["correlated", "plain"], default="correlated",
                   help="correlated (default): measured per-voxel clumping; plain: the method's "
                        "independent exp(-rho) attenuations")
    p.add_argument("--memory-budget", type=float, default=0.0, metavar="GIB",
                   help="most memory the bake may use, in GiB (default 0: half the physical memory)")
    p.add_argument("--preview", action="store_true", help="also render NAME_preview.png from the scene camera")
    p.add_argument("--preview-size", type=int, nargs=2, metavar=("W", "H"), default=None,
                   help="preview size (default: 25%% of the render resolution)")
    p.add_argument("--samples", type=int, default=1, help="preview rays per pixel")
    p.add_argument("--gamma", type=float, default=1.0, help="preview density correction")
    p.add_argument("--hotspot", action="store_true",
                   help="with --model plain: preview with the hot-spot correction (the bake's "
                        "measured leaf size; the correlated model always includes it)")
    p.add_argument("--occlusion", type=int, default=0, metavar="K",
                   help="preview: shadow the world light through K directions (0: unshadowed)")
    p.add_argument("--import-volume", action="store_true",
                   help="add a Volume object and save the .blend as NAME_volume.blend")
    p.add_argument("--volume-material", choices=["auto", "directional", "isotropic"], default="auto",
                   help="the Volume's material (auto: directional for Cycles on the CPU)")
    return p.parse_args(argv)


def load_addon():
    """Register the add-on from this checkout unless an installed copy is enabled already."""
    import bpy

    if hasattr(bpy.types, "ANISO3DTEX_OT_bake"):
        return None
    module = sys.modules.get(PACKAGE)
    if module is None or str(ROOT) not in list(getattr(module, "__path__", [])):
        spec = importlib.util.spec_from_file_location(
            PACKAGE, ROOT / "__init__.py", submodule_search_locations=[str(ROOT)])
        module = importlib.util.module_from_spec(spec)
        sys.modules[PACKAGE] = module
        spec.loader.exec_module(module)
    module.register()
    return module


def _addon_module(name: str):
    """The add-on's module ``aniso3dtex_addon.<name>``, whichever copy is registered."""
    import bpy

    package = bpy.types.ANISO3DTEX_OT_bake.__module__.rsplit(".", 1)[0]
    return importlib.import_module(f"{package}.{name}")


def _run(op) -> None:
    """Run an operator; its ERROR report (raised by bpy as RuntimeError) becomes ScriptError."""
    try:
        result = op("EXEC_DEFAULT")
    except RuntimeError as exc:
        msg = str(exc).strip().splitlines()
        msg = [m for m in msg if m.strip()]
        text = msg[-1] if msg else "operator failed"
        raise ScriptError(text.removeprefix("Error: ")) from None
    if "FINISHED" not in result:
        import bpy

        raise ScriptError(bpy.context.scene.aniso3dtex.last_message or f"{op.idname()} was cancelled")


def main(argv: list) -> int:
    args = parse_args(_argv(argv))
    import bpy

    if args.blend:
        if not os.path.isfile(args.blend):
            raise ScriptError(f"no such .blend file: {args.blend}")
        with open(args.blend, "rb") as f:  # (a regular file: isfile above)
            magic = f.read(7)
        # plain, zstd- (Blender 3+) or gzip-compressed (older) .blend
        if not (magic == b"BLENDER" or magic[:4] == b"\x28\xb5\x2f\xfd" or magic[:2] == b"\x1f\x8b"):
            raise ScriptError(f"{args.blend} is not a .blend file")
        bpy.ops.wm.open_mainfile(filepath=os.path.abspath(args.blend))
    load_addon()
    gather = _addon_module("gather")
    scene = bpy.context.scene
    view_layer = bpy.context.view_layer
    objs = []
    for name in args.objects:
        obj = scene.objects.get(name)
        if obj is None:
            meshes = sorted(o.name for o in scene.objects if o.type == "MESH")
            raise ScriptError(f"no object named {name!r} in the scene (mesh objects: "
                              f"{', '.join(meshes) or 'none'})")
        if not gather.bakeable(obj):
            if obj.type == "MESH":
                raise ScriptError(f"object {name!r} has no faces and makes no instances")
            kind = obj.type.lower()
            what = f"an {kind} that instances nothing" if kind == "empty" else f"a {kind}"
            raise ScriptError(f"object {name!r} is {what}, not a mesh or an instancer of meshes")
        objs.append(obj)
    for o in view_layer.objects:
        o.select_set(False)
    for o in objs:
        o.hide_set(False)
        o.select_set(True)
    view_layer.objects.active = objs[0]

    s = scene.aniso3dtex
    out = os.path.abspath(args.out)
    if os.path.exists(out) and not os.path.isdir(out):
        raise ScriptError(f"--out {out} is a file, not a folder")
    s.output_folder = out + os.sep
    if args.voxel_size is not None:
        s.size_mode, s.voxel_size = "VOXEL_SIZE", args.voxel_size
    else:
        s.size_mode = "RESOLUTION"
        if args.resolution is not None:
            if not 1 <= args.resolution <= 1024:
                raise ScriptError(f"--resolution must be in 1..1024, got {args.resolution}")
            s.resolution = args.resolution
    s.texture_type = args.type
    if args.points < 0 or args.m < 0:
        raise ScriptError("--points and --m must be >= 0")
    if not (args.occlusion == 0 or 6 <= args.occlusion <= 256):  # checked before baking
        raise ScriptError(f"--occlusion must be 0 or 6..256 directions, got {args.occlusion}")
    if not 0 <= args.memory_budget < float("inf"):
        raise ScriptError(f"--memory-budget must be a finite number of GiB >= 0, got {args.memory_budget}")
    s.memory_budget = args.memory_budget
    s.points, s.m, s.two_sided = args.points, args.m, not args.one_sided
    s.sheets = args.sheets
    s.thin_shells = not args.no_shells
    s.model = args.model.upper()

    _run(bpy.ops.aniso3dtex.bake)
    prefix = os.path.normpath(bpy.path.abspath(s.last_prefix))
    print(f"{PROG}: {s.last_message}")
    for ext in (".vdb", ".a3t"):
        print(f"{PROG}: wrote {prefix}{ext}")

    if args.preview:
        if args.preview_size:
            s.preview_mode = "SIZE"
            s.preview_width, s.preview_height = args.preview_size
        s.preview_samples, s.gamma = args.samples, args.gamma
        s.hotspot, s.world_occlusion = args.hotspot, args.occlusion
        _run(bpy.ops.aniso3dtex.preview)
        img = bpy.data.images["Aniso3DTex Preview"]
        path = prefix + "_preview.png"
        img.filepath_raw = path
        img.file_format = "PNG"
        img.save()
        print(f"{PROG}: wrote {path}")
    if args.import_volume:
        s.volume_material = args.volume_material.upper()
        _run(bpy.ops.aniso3dtex.import_volume)
        path = prefix + "_volume.blend"
        bpy.ops.wm.save_as_mainfile(filepath=path, copy=True)
        print(f"{PROG}: {s.last_message}; wrote {path}")
    return 0


def _entry() -> int:
    try:
        return main(sys.argv)
    except ScriptError as exc:
        sys.stderr.write(f"{PROG}: error: {' '.join(str(exc).split())}\n")
        return 2
    except Exception as exc:  # a bug: one line unless debugging
        if os.environ.get("ANISO3DTEX_DEBUG") == "1":
            raise
        sys.stderr.write(f"{PROG}: error: internal error: {type(exc).__name__}: "
                         f"{' '.join(str(exc).split())} (set ANISO3DTEX_DEBUG=1 for a traceback)\n")
        return 1


if __name__ == "__main__":
    code = _entry()
    sys.stdout.flush()
    sys.stderr.flush()
    sys.exit(code)
