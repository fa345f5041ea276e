"""The command line, thin: ``python -m core <command> ...``.

Each subcommand is a pair ``add_<name>(subparsers)`` (declares its arguments and sets
``func``) and ``cmd_<name>(args) -> int`` (does the work); :data:`COMMANDS` lists the
``add_`` functions, so a new command (bake, info, render) is two functions and one entry.

Errors a user can cause (bad arguments, bad input files: ``InputError``, ``OSError``) print
one line ``aniso3dtex: error: ...`` on stderr and exit 2; anything else is a bug and prints
one line too (exit 1), with the traceback only when ``ANISO3DTEX_DEBUG=1``. With ``--json``
a command prints exactly one JSON object on stdout; everything else goes to stderr.

Wherever a MESH is read, ``sample:NAME`` names a built-in sample instead of a file
(``sample:tree``, ``sample:flakes-random``, ``sample:flakes-horizontal``).
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time

from .errors import Cancelled, InputError

PROG = "aniso3dtex"

#: Built-in samples: name -> (what ``--polygons`` counts, default count).
SAMPLES = {
    "tree": ("quads", 100_000),
    "flakes-random": ("flakes", 20_000),
    "flakes-horizontal": ("flakes", 20_000),
}
SAMPLE_PREFIX = "sample:"

class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2) instead of usage + message."""

    def error(self, message):
        self.exit(2, f"{PROG}: error: {message} (see {self.prog} --help)\n")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value


def _budget_gib(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number of GiB > 0, got {text!r}") from None
    if not (value > 0 and value * 2**30 != float("inf")):  # (NaN fails too; bytes stay finite)
        raise argparse.ArgumentTypeError(f"must be a finite number of GiB > 0, got {text!r}")
    return value


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None


# -- shared helpers ---------------------------------------------------------------------

def build_sample(name: str, seed: int = 0, size: int | None = None):
    """The built-in sample ``name`` (a key of :data:`SAMPLES`) as a Mesh."""
    from . import samples

    if name not in SAMPLES:
        raise InputError(f"unknown sample {name!r}; choose from {', '.join(SAMPLES)}")
    size = SAMPLES[name][1] if size is None else size
    if name == "tree":
        return samples.make_tree(seed=seed, polygons=size)
    return samples.make_flakes(size, orientation=name.split("-", 1)[1], seed=seed)


def read_mesh(spec: str, scale: float = 1.0, y_up: bool = False):
    """A mesh from a file path or ``sample:NAME``."""
    if spec.startswith(SAMPLE_PREFIX):
        return build_sample(spec[len(SAMPLE_PREFIX):])
    from .meshio import load_mesh  # (a regular file only: core.files)

    return load_mesh(spec, scale=scale, y_up=y_up)


def add_mesh_arguments(p) -> None:
    p.add_argument("mesh", metavar="MESH", help="mesh file (OBJ, PLY, STL, glTF) or sample:NAME")
    p.add_argument("--scale", type=_finite, default=1.0,
                   help="multiply coordinates (0.01 for centimetre assets)")
    p.add_argument("--y-up", action="store_true", help="the file is Y-up: rotate to Blender's Z-up")


def mesh_file_bytes(spec: str, mesh) -> int:
    """Size of the mesh as OBJ text: the file itself, or a sample written to a temp folder."""
    if not spec.startswith(SAMPLE_PREFIX):
        return os.path.getsize(spec)
    import tempfile

    from .meshio import write_obj

    with tempfile.TemporaryDirectory() as d:
        write_obj(mesh, os.path.join(d, "mesh.obj"))
        return sum(os.path.getsize(os.path.join(d, f)) for f in os.listdir(d)
                   if f.endswith((".obj", ".mtl")))


def clip_summary(mesh, resolution: int) -> dict:
    """Clip ``mesh`` on a grid of ``resolution`` voxels along its longest axis; a flat summary."""
    from .clip import clip_mesh
    from .grid import Grid

    grid = Grid.from_bounds(*mesh.bounds(), resolution)
    t0 = time.perf_counter()
    sub = clip_mesh(mesh, grid, with_vertices=False)  # (refuses over the memory budget)
    seconds = time.perf_counter() - t0
    area_in = getattr(sub, "area_in", None)
    return {
        "polygons": int(mesh.n_faces),
        "dropped_faces": int(sub.dropped_faces),
        "sub_polygons": int(len(sub.voxel)),
        "active_voxels": int(sub.active_voxels),
        "area_in": float(mesh.total_area() if area_in is None else area_in),
        "area_out": float(sub.area.sum()),
        "seconds": round(seconds, 4),
        "resolution": int(resolution),
        "grid": grid.to_dict(),
    }


def check_output(path: str) -> None:
    """The folder ``path`` will be written in exists (checked before any work)."""
    out_dir = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(out_dir):
        raise InputError(f"output folder does not exist: {out_dir}")


def print_summary(title: str, summary: dict, as_json: bool, out) -> None:
    if as_json:
        out.write(json.dumps(summary) + "\n")
        return
    out.write(f"{title}\n")
    width = max(len(k) for k in summary)
    for key, value in summary.items():
        if isinstance(value, float):
            value = f"{value:.6g}"
        elif isinstance(value, dict):
            value = ", ".join(f"{k}={v}" for k, v in value.items())
        out.write(f"  {key:<{width}}  {value}\n")


@contextlib.contextmanager
def _stdout_for(as_json: bool):
    """Yield the real stdout; while inside, stray prints go to stderr when ``as_json``."""
    real = sys.stdout
    if not as_json:
        yield real
        return
    with contextlib.redirect_stdout(sys.stderr):
        yield real


# -- sample -------------------------------------------------------------------------------

def add_sample(sub) -> None:
    p = sub.add_parser("sample", help="write a built-in sample mesh as OBJ + MTL",
                       description="Write a built-in sample mesh as OBJ + MTL.")
    p.add_argument("name", choices=list(SAMPLES))
    p.add_argument("--out", required=True, metavar="FILE.obj", help="OBJ file to write (MTL beside it)")
    p.add_argument("--seed", type=_int, default=0, help="random seed (default 0)")
    p.add_argument("--polygons", type=_positive_int, default=None, metavar="N",
                   help="tree: quads (default 100000); flakes: squares (default 20000)")
    p.set_defaults(func=cmd_sample)


def cmd_sample(args) -> int:
    if not args.out.lower().endswith(".obj") or os.path.basename(args.out)[:-4] in ("", "."):
        raise InputError(f"--out must name an .obj file (e.g. out/tree.obj), got {args.out!r}")
    from .meshio import write_obj

    mesh = build_sample(args.name, seed=args.seed, size=args.polygons)
    write_obj(mesh, args.out)
    print(f"wrote {args.out}: {mesh.n_faces} triangles, {len(mesh.materials)} materials")
    return 0


# -- clip ---------------------------------------------------------------------------------

def add_clip(sub) -> None:
    p = sub.add_parser("clip", help="clip a mesh to a voxel grid and print a summary",
                       description="Clip a mesh to a voxel grid and print a summary.")
    add_mesh_arguments(p)
    p.add_argument("--resolution", type=_positive_int, required=True, metavar="N",
                   help="voxels along the mesh's longest axis")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=cmd_clip)


def cmd_clip(args) -> int:
    with _stdout_for(args.json) as out:
        mesh = read_mesh(args.mesh, args.scale, args.y_up)
        summary = clip_summary(mesh, args.resolution)
        summary = {"mesh": args.mesh, **summary}
        print_summary(f"clip {args.mesh} at resolution {args.resolution}", summary, args.json, out)
    return 0


# -- bake / info -----------------------------------------------------------------------------

def _points(text: str):
    if text == "all":
        return None
    return _positive_int(text)


def add_bake(sub) -> None:
    p = sub.add_parser("bake", help="bake a mesh into an anisotropic 3D texture (PREFIX.vdb + PREFIX.a3t)",
                       description="Bake a mesh into a 3D texture; writes PREFIX.vdb and PREFIX.a3t.")
    add_mesh_arguments(p)
    size = p.add_mutually_exclusive_group(required=True)
    size.add_argument("--resolution", type=_positive_int, metavar="N",
                      help="voxels along the mesh's longest axis")
    size.add_argument("--voxel-size", type=_finite, metavar="H", help="voxel edge in scene units")
    p.add_argument("--type", choices=["improved", "basic", "isotropic"], default="improved")
    p.add_argument("--points", type=_points, default=24, metavar="K",
                   help="improved: points kept per voxel ('all' keeps every one); basic: sphere directions (default 24)")
    p.add_argument("--m", type=_finite, default=None, help="basic: interpolation exponent (default: measured per N)")
    p.add_argument("--one-sided", action="store_true", help="treat every face as one-sided (closed meshes)")
    p.add_argument("--sheets", action="store_true",
                   help="store each voxel's sheet share: renders then do not let a surface shadow "
                        "itself (solid walls, pots, trunks; docs/method.md, sheet correction)")
    p.add_argument("--model", choices=["correlated", "plain"], default="correlated",
                   help="correlated (default): store each voxel's measured clumping, so renders "
                        "count opaque sheets once and finite leaves' shared shadows; plain: the "
                        "method's independent exp(-rho) attenuations (docs/fidelity.md)")
    p.add_argument("--no-shells", action="store_true",
                   help="count both layers of thin two-layer shells (default: once; core.shells)")
    p.add_argument("--merge-deg", type=_finite, default=None,
                   help="improved: merge normals closer than this many degrees (default 0.5)")
    p.add_argument("--memory-budget", type=_budget_gib, default=None, metavar="GiB",
                   help="refuse bakes estimated above this (default: half the physical memory)")
    p.add_argument("--out", required=True, metavar="PREFIX", help="writes PREFIX.vdb and PREFIX.a3t")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=cmd_bake)


def cmd_bake(args) -> int:
    from .bake import BakeSettings, bake
    from .grid import Grid
    from .store import check_prefix, save

    with _stdout_for(args.json) as out:
        settings = BakeSettings(kind=args.type, points=args.points, m=args.m, one_sided=args.one_sided,
                                sheets=args.sheets, model=args.model,
                                shells=not args.no_shells)
        if args.merge_deg is not None:
            settings.merge_deg = args.merge_deg
        if args.memory_budget is not None:
            settings.memory_budget = max(1, int(args.memory_budget * 2**30))
        settings.check()
        check_output(check_prefix(args.out))
        t0 = time.perf_counter()
        mesh = read_mesh(args.mesh, args.scale, args.y_up)
        lo, hi = mesh.validate().bounds()
        grid = (Grid.from_bounds(lo, hi, args.resolution) if args.resolution
                else Grid.from_voxel_size(lo, hi, args.voxel_size))
        result = bake(mesh, grid, settings)
        t1 = time.perf_counter()
        files = save(args.out, result.texture)
        t2 = time.perf_counter()
        stats = result.stats
        summary = {
            "mesh": args.mesh, "type": args.type, "points_setting": args.points,
            "polygons": stats["polygons"], "dropped_faces": stats["dropped_faces"],
            "twin_faces": stats["twin_faces"], "double_layer_faces": stats["double_layer_faces"],
            "double_layer_area": stats["double_layer_area"],
            "sub_polygons": stats["sub_polygons"], "active_voxels": stats["active_voxels"],
            "points": stats["points"], "grid": grid.to_dict(),
            "seconds": {"load": round((t1 - t0) - stats["seconds"]["total"], 4),
                        "clip": round(stats["seconds"]["clip"], 4),
                        "register": round(stats["seconds"]["register"], 4),
                        "write": round(t2 - t1, 4), "total": round(t2 - t0, 4)},
            "bytes": {os.path.basename(k): v for k, v in files.items()},
            "mesh_obj_bytes": mesh_file_bytes(args.mesh, mesh),
        }
        print_summary(f"baked {args.mesh} -> {args.out}", summary, args.json, out)
    return 0


def add_info(sub) -> None:
    p = sub.add_parser("info", help="describe a baked texture", description="Describe a baked texture.")
    p.add_argument("prefix", metavar="PREFIX", help="the bake's PREFIX (PREFIX.vdb, PREFIX.a3t)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=cmd_info)


def cmd_info(args) -> int:
    from .store import info

    with _stdout_for(args.json) as out:
        print_summary(f"texture {args.prefix}", info(args.prefix), args.json, out)
    return 0


# -- render ------------------------------------------------------------------------------------

def _gamma(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text!r}") from None
    if not (value >= 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return value


def add_render(sub) -> None:
    p = sub.add_parser("render", help="render a baked texture with the volume ray marcher",
                       description="Render PREFIX (PREFIX.vdb + PREFIX.a3t) with a scene.json "
                                   "camera and lights; writes .npy, .png or .exr.")
    p.add_argument("prefix", metavar="PREFIX", help="the bake's PREFIX (PREFIX.vdb, PREFIX.a3t)")
    p.add_argument("--scene", required=True, metavar="scene.json", help="camera, lights, world")
    p.add_argument("--out", required=True, metavar="IMG", help="image to write: .npy, .png or .exr")
    p.add_argument("--samples", type=_positive_int, default=1, metavar="S",
                   help="rays per pixel, stratified jitter (default 1: the pixel centre)")
    p.add_argument("--gamma", type=_gamma, default=1.0, metavar="G",
                   help="density -> attenuation factor (method's gamma, default 1)")
    p.add_argument("--hotspot", metavar="SIZE", default=None,
                   help="plain-model bakes: correct for eye/shadow correlation of facets of this "
                        "size (scene units), or 'auto' for the size the bake measured (default: "
                        "off; the default correlated bakes always include it, per voxel)")
    p.add_argument("--occlusion", type=int, default=0, metavar="K",
                   help="shadow the world light through K directions (6-4096; 14 is a good "
                        "choice; default 0: the world light is unshadowed)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=cmd_render)


def hotspot_size(option, texture):
    """The facet size for ``--hotspot``: None (off), a number, or the bake's ``facet_size``."""
    if option is None:
        return None
    if option == "auto":
        size = texture.params.get("facet_size")
        if not size:
            raise InputError("--hotspot auto: this bake recorded no facet size; give one in scene units")
        return float(size)
    try:
        return float(option)
    except ValueError:
        raise InputError(f"--hotspot must be a size in scene units or 'auto', got {option!r}") from None


def cmd_render(args) -> int:
    from .images import check_image_path, save_image
    from .render import render_timed
    from .scene import load_scene
    from .store import load

    with _stdout_for(args.json) as out:
        check_output(check_image_path(args.out))
        scene = load_scene(args.scene)
        texture = load(args.prefix)
        img, stats = render_timed(texture, scene, samples=args.samples, gamma=args.gamma,
                                  hotspot=hotspot_size(args.hotspot, texture),
                                  occlusion=args.occlusion)
        save_image(args.out, img)
        summary = {"prefix": args.prefix, "out": args.out, "resolution": list(scene.resolution),
                   "seconds": stats["seconds"], "rays": stats["rays"], "samples": stats["samples"],
                   "rays_per_second": stats["rays_per_second"],
                   "coverage": round(float(img[..., 3].mean()), 6)}
        print_summary(f"rendered {args.prefix} -> {args.out}", summary, args.json, out)
    return 0


#: Subcommands, in --help order: each adds its parser and sets ``func``.
COMMANDS = (add_sample, add_clip, add_bake, add_info, add_render)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="aniso3dtex: fine polygons -> anisotropic 3D textures.")
    from . import __version__

    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in COMMANDS:
        add(sub)
    return parser


def _warn_one_line(message, category, filename, lineno, file=None, line=None):
    """Warnings (a texture not found, an MTL missing) as one line, never with source text."""
    sys.stderr.write(f"{PROG}: warning: {' '.join(str(message).split())}\n")


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    import warnings

    try:
        with warnings.catch_warnings():  # (restores the caller's warning display)
            warnings.showwarning = _warn_one_line
            return args.func(args)
    except (InputError, OSError) as exc:
        _fail(_describe(exc))
        return 2
    except Cancelled:
        _fail("cancelled")
        return 1
    except KeyboardInterrupt:
        _fail("interrupted")
        return 130
    except Exception as exc:  # a bug: still one line unless debugging
        if os.environ.get("ANISO3DTEX_DEBUG") == "1":
            raise
        _fail(f"internal error: {type(exc).__name__}: {exc} (set ANISO3DTEX_DEBUG=1 for a traceback)")
        return 1


def _describe(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return f"{exc.strerror}: {exc.filename}" if exc.filename else exc.strerror
    return " ".join(str(exc).split()) or type(exc).__name__


def _fail(message: str) -> None:
    sys.stderr.write(f"{PROG}: error: {' '.join(message.split())}\n")
