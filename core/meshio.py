"""Mesh files in and out: :func:`load_mesh` (OBJ+MTL, PLY, STL, glTF/GLB) and :func:`write_obj`.

OBJ is read by a small vectorised reader of our own (lines classified and numbers parsed as
whole byte arrays, no Python loop over lines), because trimesh's OBJ loader re-indexes
vertices on UV/normal seams and, on real assets (``littlePlant.obj``, whose groups carry
``vn`` blocks shorter than their ``v`` blocks), silently drops the UVs of whole groups. Ours
keeps the file's vertices as they are and takes UVs per triangle corner straight from the
``f v/vt/vn`` indices, so seams need no vertex splitting. Quads and n-gons are
fan-triangulated. Other formats go through trimesh (``process=False``, ``maintain_order=True``)
as a scene whose graph transforms are applied and whose geometries are joined into one
:class:`~core.mesh.Mesh`.

Colours: OBJ ``Kd`` and glTF ``baseColorFactor`` are taken as linear (Blender's importers
do the same); texture images are sRGB files and are converted to linear float32 RGBA. MTL
materials are built as Blender's OBJ importer builds them (``map_Kd`` replaces ``Kd``,
``map_d``'s alpha is the cut-out; see :func:`_blender_material`).
"""
from __future__ import annotations

import io
import os
import re
import warnings
from pathlib import Path

import numpy as np

from .budget import check_coordinates
from .colorspace import linear_to_srgb, srgb_to_linear
from .errors import InputError
from .files import check_regular, missing, read_bytes, write_atomic
from .mesh import Material, Mesh, fan_corners

#: Formats read through trimesh, by file suffix.
TRIMESH_FORMATS = {".ply": "ply", ".stl": "stl", ".glb": "glb", ".gltf": "gltf", ".off": "off"}
FORMATS = (".obj",) + tuple(TRIMESH_FORMATS)


def image_to_linear(img) -> np.ndarray:
    """A PIL image to (H, W, 4) float32 linear RGBA, top row first (alpha kept linear)."""
    has_alpha = img.mode in ("RGBA", "LA", "PA") or (img.mode == "P" and "transparency" in img.info)
    arr = np.asarray(img.convert("RGBA" if has_alpha else "RGB"), dtype=np.float32) / 255.0
    out = np.ones(arr.shape[:2] + (4,), dtype=np.float32)
    out[..., :3] = srgb_to_linear(arr[..., :3])
    if has_alpha:
        out[..., 3] = arr[..., 3]
    return out


#: Largest texture image read (pixels): 8192^2, 1 GiB as linear float32 RGBA. Its header's
#: size is checked before it is decoded (in place of PIL's decompression-bomb check, whose
#: error would reach the user as PIL's).
MAX_IMAGE_PIXELS = 8192 * 8192
#: Largest MTL file read: a material library is text of a few kB per material.
MAX_MTL_BYTES = 64 * 2**20


def _read_image(path: Path) -> np.ndarray | None:
    from PIL import Image

    check_regular(path, "texture image")
    pil_limit = Image.MAX_IMAGE_PIXELS
    try:
        Image.MAX_IMAGE_PIXELS = None  # ours, stricter, is checked on the header just below
        with Image.open(path) as img:
            w, h = img.size  # the header only: nothing decoded yet
            if w * h > MAX_IMAGE_PIXELS:
                raise InputError(f"{path.name}: texture image of {w}x{h} pixels is over the "
                                 f"limit of {MAX_IMAGE_PIXELS} pixels (8192x8192); downscale it")
            return image_to_linear(img)
    except (OSError, ValueError) as exc:
        if isinstance(exc, InputError):
            raise
        warnings.warn(f"{path.name}: texture image not loaded ({exc})", stacklevel=3)
        return None
    finally:
        Image.MAX_IMAGE_PIXELS = pil_limit


def referenced_path(base: Path, ref: str) -> Path:
    """Where a file an OBJ or MTL names (``mtllib``, ``map_Kd``) is looked for.

    Relative to the referencing file's folder ``base``. A reference may go down into
    sub-folders and up by one level (``../textures/leaf.png``, a common asset layout); an
    absolute path, or one climbing further, is replaced by its file name in ``base`` (what
    Blender's importer falls back to), so a file handed over cannot make us read
    ``/dev/zero``, ``/etc/...`` or another user's files. Backslashes count as separators."""
    ref = ref.strip().replace("\\", "/")
    name = ref.rsplit("/", 1)[-1]
    if not ref or ref.startswith("/") or re.match(r"^[A-Za-z]:", ref):
        return base / name
    parts = []
    for part in ref.split("/"):
        if part == ".." and parts and parts[-1] != "..":
            parts.pop()
        elif part not in ("", "."):
            parts.append(part)
    if parts.count("..") > 1 or parts in ([], [".."]):
        return base / name
    return base.joinpath(*parts)


def load_mesh(path, *, scale: float = 1.0, y_up: bool = False) -> Mesh:
    """Read a mesh file into one :class:`~core.mesh.Mesh` of triangles.

    Parameters
    ----------
    path : str or Path
        ``.obj`` (with its ``mtllib``), ``.ply``, ``.stl``, ``.off``, ``.gltf`` or ``.glb``.
    scale : float
        Multiplies positions after the axis change (centimetre assets: 0.01).
    y_up : bool
        The file is Y-up: map (x, y, z) -> (x, -z, y) as Blender's OBJ importer does.

    Raises :class:`~core.errors.InputError` naming the file when it is missing, of an unknown
    format, unreadable, or holds no faces.
    """
    path = Path(path)
    if missing(path):
        raise InputError(f"{path}: no such file")
    check_regular(path, "mesh file")  # (no FIFO, device or folder)
    suffix = path.suffix.lower()
    if suffix == ".obj":
        mesh = _load_obj(path)
    elif suffix in TRIMESH_FORMATS:
        mesh = _load_trimesh(path, TRIMESH_FORMATS[suffix])
    else:
        raise InputError(f"{path.name}: unknown mesh format '{path.suffix}' "
                         f"(expected one of {', '.join(FORMATS)})")
    if mesh.n_faces == 0:
        raise InputError(f"{path.name}: the file holds no faces")
    v = mesh.vertices
    if y_up:
        v = np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1)
    scale = float(scale)
    if not (np.isfinite(scale) and scale != 0):
        raise InputError(f"scale must be a finite non-zero number, got {scale!r}")
    with np.errstate(over="ignore"):
        v = v * scale
    try:
        check_coordinates(v, path.name)
    except InputError as exc:
        raise InputError(f"{exc}") from None
    mesh.vertices = np.ascontiguousarray(v)
    try:
        return mesh.validate()
    except InputError as exc:
        raise InputError(f"{path.name}: {exc}") from None


# ----------------------------------------------------------------------------------- OBJ

#: Principled BSDF -> Phong, the add-on's convention (aniso3dtex_addon.blender_mesh, whose
#: gatherer reads Blender materials the same way): F0 = 0.08 x Specular IOR Level at IOR 1.5.
F0_AT_LEVEL_1 = 0.08


def _phong_n(roughness: float) -> float:
    """Phong exponent of a Principled roughness, n = 2 / r^2 - 2 (Walter et al. 2007)."""
    r = max(float(roughness), 1e-3)
    return max(2.0 / (r * r) - 2.0, 0.0)


def _parse_mtl(path: Path) -> dict:
    """Materials of an MTL file by name (missing file: warn and return none), built as
    Blender's OBJ importer builds them (:func:`_blender_material`)."""
    if missing(path):
        warnings.warn(f"{path.name}: material library not found, using default materials",
                      stacklevel=4)
        return {}
    text = read_bytes(path, "material library", limit=MAX_MTL_BYTES).decode("utf-8", "replace")
    fields, cur = {}, None
    for line in text.splitlines():
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        key = parts[0]
        try:
            if key == "newmtl":
                name = line.split(None, 1)[1].strip() if len(parts) > 1 else "default"
                cur = fields[name] = {}
            elif cur is None:
                continue
            elif key in ("Kd", "Ks"):
                cur[key] = tuple(float(x) for x in (parts[1:4] * 3)[:3])
            elif key in ("Ns", "d"):
                cur[key] = float(parts[1])
            elif key == "illum":
                cur[key] = int(float(parts[1]))
            elif key in ("map_Kd", "map_d") and len(parts) > 1:
                cur[key] = referenced_path(path.parent, parts[-1])  # read below
        except (ValueError, IndexError):
            raise InputError(f"{path.name}: cannot parse material line "
                             f"{line.strip()[:80]!r}") from None
    images = {}

    def load(img_path: Path, name: str):
        if img_path not in images:
            if missing(img_path):
                warnings.warn(f"{path.name}: texture '{img_path.name}' of material "
                              f"'{name}' not found", stacklevel=5)
                images[img_path] = None
            else:
                images[img_path] = _read_image(img_path)
        return images[img_path]

    return {name: _blender_material(name, f, load) for name, f in fields.items()}


def _blender_material(name: str, f: dict, load) -> Material:
    """One MTL material as Blender's OBJ importer (``wm.obj_import``) builds its Principled
    BSDF, read back through the add-on's Principled -> Phong convention, so a CLI bake of an
    OBJ matches the add-on's bake of the same OBJ imported into Blender:

    * ``map_Kd`` feeds Base Color alone: ``Kd`` is ignored when the map is there (kd = 1);
    * ``map_d`` feeds Alpha from that image's *alpha channel* (a mask without one is opaque);
      without ``map_d`` Alpha is the constant ``d`` (default 1) and ``map_Kd``'s own alpha is
      not used; ``Tr`` is ignored;
    * Specular IOR Level = mean(``Ks``); without ``Ks``, 1 for ``illum`` 2 and 0 otherwise;
      ks = 0.08 x level;
    * Roughness = 1 - sqrt(clamp(``Ns``, 0, 1000) / 1000) (1 without ``Ns``); n = 2/r^2 - 2.

    ``load(path, name)`` reads an image (None when missing). A constant alpha below 1 on an
    untextured material becomes a 1x1 image (it needs the mesh's UVs to count)."""
    kd = f.get("Kd", (0.8, 0.8, 0.8))
    if "Ks" in f:
        level = float(np.mean(f["Ks"]))
    else:
        level = 1.0 if f.get("illum") == 2 else 0.0
    ns = float(np.clip(f.get("Ns", 0.0), 0.0, 1000.0))
    roughness = 1.0 - np.sqrt(ns / 1000.0) if "Ns" in f else 1.0
    mat = Material(name=name, kd=tuple(kd), ks=F0_AT_LEVEL_1 * max(level, 0.0), n=_phong_n(roughness))
    color = load(f["map_Kd"], name) if "map_Kd" in f else None
    mask = load(f["map_d"], name) if "map_d" in f else None
    if color is not None:
        mat.kd = (1.0, 1.0, 1.0)
        image = color.copy()
        if mask is not None and mask.shape[:2] != image.shape[:2]:
            # both on the finer texel grid of the two (same UVs): neither map loses detail
            h, w = max(image.shape[0], mask.shape[0]), max(image.shape[1], mask.shape[1])
            image, mask = _on_grid(image, h, w).copy(), _on_grid(mask, h, w)
    elif mask is not None or f.get("d", 1.0) < 1.0:
        image = np.ones((1, 1, 4) if mask is None else mask.shape, dtype=np.float32)
    else:
        return mat
    if mask is not None:
        image[..., 3] = mask[..., 3]
    else:
        image[..., 3] = float(np.clip(f.get("d", 1.0), 0.0, 1.0))
    mat.image = image
    return mat


def _on_grid(img: np.ndarray, h: int, w: int) -> np.ndarray:
    """``img`` (H, W, C) bilinearly sampled (Repeat, as Blender) at the texel centres of an
    (h, w) grid; itself when it is that size (the add-on's gatherer does the same)."""
    from .surfels import sample_image

    if img.shape[:2] == (h, w):
        return img
    x, y = np.meshgrid((np.arange(w) + 0.5) / w, 1.0 - (np.arange(h) + 0.5) / h)
    uv = np.column_stack([x.ravel(), y.ravel()])
    return sample_image(img, uv).reshape(h, w, img.shape[2]).astype(np.float32)


_WS = np.zeros(256, dtype=bool)
_WS[[9, 13, 32]] = True  # tab, CR, space (newline is the line separator)


class _ObjText:
    """An OBJ file's bytes with its line table, classified by keyword without a Python loop
    over lines: ``starts``/``ends`` (L,) byte ranges of each line after leading blanks."""

    def __init__(self, data: bytes):
        self.buf = np.frombuffer(data + b"\n", dtype=np.uint8)
        nl = np.flatnonzero(self.buf == 10)
        starts = np.concatenate([[0], nl[:-1] + 1])
        # skip leading blanks: one pass per indentation level, over the indented lines only
        todo = np.flatnonzero(_WS[self.buf[starts]])
        while len(todo):
            starts[todo] += 1
            todo = todo[_WS[self.buf[starts[todo]]]]
        self.starts = starts  # a blank line's range is empty (start == its newline)
        self.ends = nl
        b = np.concatenate([self.buf, np.zeros(3, np.uint8)])
        self.k0, self.k1, self.k2 = (b[self.starts + i] for i in range(3))
        self.k1 = np.where(self.starts + 1 <= self.ends, self.k1, 10)
        self.k2 = np.where(self.starts + 2 <= self.ends, self.k2, 10)

    def keyed(self, key: bytes) -> np.ndarray:
        """Indices of the lines whose keyword is ``key`` (1 or 2 bytes)."""
        sep = lambda k: _WS[k] | (k == 10)  # noqa: E731
        m = self.k0 == key[0]
        if len(key) == 1:
            return np.flatnonzero(m & sep(self.k1))
        return np.flatnonzero(m & (self.k1 == key[1]) & sep(self.k2))

    def line(self, i: int) -> str:
        return self.buf[self.starts[i]:self.ends[i]].tobytes().decode("utf-8", "replace")

    def contents(self, lines: np.ndarray, skip: int) -> tuple:
        """The text after the keyword of ``lines`` (``skip`` bytes), one line each, and the
        number of blank-separated tokens on each line."""
        a = self.starts[lines] + skip
        e = self.ends[lines] + 1  # keep each line's newline as the separator
        delta = np.zeros(len(self.buf) + 1, dtype=np.int8)  # ranges never overlap
        delta[a] = 1
        delta[e] -= 1
        sub = self.buf[np.cumsum(delta[:-1], dtype=np.int8) > 0]
        sep = _WS[sub] | (sub == 10)
        start = np.flatnonzero(~sep & np.concatenate([[True], sep[:-1]]))
        line_id = np.searchsorted(np.flatnonzero(sub == 10), start)
        counts = np.bincount(line_id, minlength=len(lines))
        return sub.tobytes(), counts


def _parse(text: bytes, dtype):
    """All blank-separated numbers of ``text``; None when something is not a number."""
    flat = text.replace(b"\n", b" ").replace(b"\r", b" ").replace(b"\t", b" ")
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)  # NumPy's "could not be read to its end"
        try:
            return np.fromstring(flat, sep=" ", dtype=dtype)
        except (ValueError, DeprecationWarning):
            return None


def _numbers(text: bytes, counts: np.ndarray, width: int, what: str, path: Path) -> np.ndarray:
    """(N, width) float64: the first ``width`` numbers of each line (missing ones 0)."""
    flat = _parse(text, np.float64)
    if flat is None or flat.size != counts.sum():
        raise InputError(f"{path.name}: cannot parse the '{what}' lines")
    row = np.cumsum(counts) - counts
    out = np.zeros((len(counts), width))
    for j in range(width):  # columns, not lines
        has = counts > j
        out[has, j] = flat[row[has] + j]
    return out


def _load_obj(path: Path) -> Mesh:
    data = read_bytes(path, "mesh file")
    if b"\0" in data[:4096]:
        raise InputError(f"{path.name}: not an OBJ text file")
    obj = _ObjText(data)
    v_l, vt_l, f_l = obj.keyed(b"v"), obj.keyed(b"vt"), obj.keyed(b"f")
    if not len(f_l):
        if not len(v_l) and obj.k0[obj.starts < obj.ends].size and not np.isin(
                obj.k0[obj.starts < obj.ends], np.frombuffer(b"#vlgospumcdeb", np.uint8)).all():
            raise InputError(f"{path.name}: not an OBJ file (no 'v' or 'f' lines)")
        raise InputError(f"{path.name}: the file holds no faces")

    v_text, v_counts = obj.contents(v_l, 2)
    if v_counts.min(initial=3) < 3:
        raise InputError(f"{path.name}: {int((v_counts < 3).sum())} 'v' lines have fewer than 3 coordinates")
    verts = _numbers(v_text, v_counts, 3, "v", path)
    uv_table = None
    if len(vt_l):
        vt_text, vt_counts = obj.contents(vt_l, 3)
        uv_table = _numbers(vt_text, vt_counts, 2, "vt", path)

    # usemtl / mtllib lines are few: read them one by one
    mat_names, mat_slot, libs = [], {}, []
    use_l, use_slot = [], []
    for i in np.flatnonzero((obj.k0 == ord("u")) | (obj.k0 == ord("m"))):
        key, _, rest = obj.line(int(i)).partition(" ")
        if key == "usemtl":
            name = rest.strip()
            if name not in mat_slot:
                mat_slot[name] = len(mat_names)
                mat_names.append(name)
            use_l.append(i)
            use_slot.append(mat_slot[name])
        elif key == "mtllib":
            libs.append(rest.strip())
    at = np.searchsorted(np.asarray(use_l, dtype=np.int64), f_l) - 1
    f_mat = np.where(at >= 0, np.asarray(use_slot + [-1], dtype=np.int64)[at], -1)
    # vertices / texture vertices defined before each face line (for negative indices)
    f_nv = np.searchsorted(v_l, f_l)
    f_nvt = np.searchsorted(vt_l, f_l)

    # faces: tokens "v", "v/vt", "v//vn", "v/vt/vn"
    f_text, counts = obj.contents(f_l, 2)
    if counts.min() < 3:
        raise InputError(f"{path.name}: {int((counts < 3).sum())} faces have fewer than 3 corners")
    tokens_total = int(counts.sum())
    first_token = f_text.split(None, 1)[0].decode("ascii", "replace")
    slashes = first_token.count("/")
    width = slashes + 1
    idx = _parse(f_text.replace(b"//", b"/0/").replace(b"/", b" "), np.int64)
    if idx is None or idx.size != tokens_total * width or f_text.count(b"/") != tokens_total * slashes:
        width = 3  # mixed token forms: token by token
        rows = [(t.split("/") + ["0", "0"])[:3] for t in f_text.decode("ascii", "replace").split()]
        try:
            idx = np.array([[int(x) if x else 0 for x in r] for r in rows], dtype=np.int64).ravel()
        except ValueError:
            raise InputError(f"{path.name}: cannot parse the 'f' lines") from None
    idx = idx.reshape(tokens_total, width)

    line_of = np.repeat(np.arange(len(f_l)), counts)
    vi = idx[:, 0]
    vi = np.where(vi < 0, f_nv[line_of] + vi, vi - 1)
    if len(vi) and (vi.min() < 0 or vi.max() >= len(verts)):
        raise InputError(f"{path.name}: faces refer to vertices outside 1..{len(verts)}")
    corners, parent = fan_corners(counts)
    faces = vi[corners]
    uvs = None
    if uv_table is not None and width >= 2:
        ti = idx[:, 1]
        ti = np.where(ti < 0, f_nvt[line_of] + ti, ti - 1)  # 0 in file -> -1: none
        ti = np.where((ti >= 0) & (ti < len(uv_table)), ti, -1)
        if (ti >= 0).any():
            table = np.vstack([uv_table, np.zeros((1, 2))])  # index -1 -> (0, 0)
            uvs = table[ti][corners]

    # materials: only the slots used, default for faces before any usemtl
    fm = np.asarray(f_mat, dtype=np.int64)[parent]
    library = {}
    for lib in libs:
        library.update(_parse_mtl(referenced_path(path.parent, lib)))
    names = (["default"] if (fm < 0).any() else []) + mat_names
    shift = 1 if (fm < 0).any() else 0
    used = np.unique(fm + shift)
    remap = np.full(len(names), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    materials = []
    for slot in used:
        name = names[slot]
        materials.append(library.get(name) or Material(name=name))
    return Mesh(verts, faces, remap[fm + shift], uvs, materials)


# ------------------------------------------------------------------------------ trimesh

def _trimesh_material(mat, name: str) -> Material:
    """A trimesh SimpleMaterial or PBRMaterial as our Phong Material."""
    out = Material(name=str(getattr(mat, "name", None) or name))
    if mat is None:
        return out
    if hasattr(mat, "baseColorFactor"):  # PBR (glTF): factors are linear
        f = mat.baseColorFactor
        if f is not None:
            out.kd = tuple(float(x) / (255.0 if np.asarray(f).dtype == np.uint8 else 1.0)
                           for x in np.asarray(f)[:3])
        r = getattr(mat, "roughnessFactor", None)
        r = 1.0 if r is None else float(np.clip(r, 0.05, 1.0))
        out.n = 2.0 / (r * r) - 2.0 if r < 1.0 else 1.0
        out.ks = 0.04  # a dielectric's F0
        tex = getattr(mat, "baseColorTexture", None)
    else:
        d = getattr(mat, "diffuse", None)
        if d is not None:
            out.kd = tuple(float(x) / 255.0 for x in np.asarray(d)[:3])
        s = getattr(mat, "specular", None)
        if s is not None:
            out.ks = float(np.mean(np.asarray(s)[:3]) / 255.0)
        g = getattr(mat, "glossiness", None)
        if g is not None:
            out.n = float(g)
        tex = getattr(mat, "image", None)
    if tex is not None:
        try:
            out.image = image_to_linear(tex)
        except (AttributeError, ValueError, OSError):
            pass
    return out


def _load_trimesh(path: Path, kind: str) -> Mesh:
    import trimesh

    try:
        scene = trimesh.load_scene(str(path), file_type=kind, process=False, maintain_order=True)
    except Exception as exc:  # trimesh raises anything from its parsers
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"{path.name}: cannot read {kind.upper()} file ({msg[:160]})") from None
    parts = []
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        g = scene.geometry.get(geom_name)
        if g is None or not hasattr(g, "faces") or len(g.faces) == 0:
            continue
        v = np.asarray(g.vertices, dtype=np.float64)
        v = v @ transform[:3, :3].T + transform[:3, 3]
        f = np.asarray(g.faces, dtype=np.int64)
        visual = getattr(g, "visual", None)
        uv = getattr(visual, "uv", None)
        uvs = np.asarray(uv, dtype=np.float64)[f] if uv is not None and len(uv) == len(v) else None
        mat = _trimesh_material(getattr(visual, "material", None), str(geom_name))
        if getattr(visual, "kind", None) == "face" and hasattr(visual, "face_colors"):
            mat.kd = tuple(float(x) for x in srgb_to_linear(
                np.asarray(visual.face_colors)[:, :3].mean(axis=0) / 255.0))
        parts.append(Mesh(v, f, None, uvs, [mat]))
    if not parts:
        raise InputError(f"{path.name}: the file holds no faces")
    return Mesh.concatenate(parts)


# -------------------------------------------------------------------------------- write

def _fmt_rows(prefix: str, arr: np.ndarray, fmt: str, per_row: int | None = None) -> str:
    """``prefix fmt fmt ...\\n`` for every row of ``arr``, in one %-formatting call.

    ``fmt`` is repeated ``per_row`` times (default: the number of columns)."""
    if len(arr) == 0:
        return ""
    row = prefix + " " + " ".join([fmt] * (per_row or arr.shape[1])) + "\n"
    return (row * len(arr)) % tuple(arr.ravel().tolist())


def _safe_names(materials: list) -> list:
    names, seen = [], set()
    for i, m in enumerate(materials):
        base = re.sub(r"\s+", "_", str(m.name).strip()) or f"material_{i}"
        name, k = base, 1
        while name in seen:
            k += 1
            name = f"{base}.{k:03d}"
        seen.add(name)
        names.append(name)
    return names


def _atomic_write(path: Path, data: bytes) -> None:
    def write(tmp):
        with open(tmp, "wb") as fh:
            fh.write(data)

    write_atomic(path, write)


def write_obj(mesh: Mesh, path) -> Path:
    """Write ``mesh`` as OBJ with an MTL beside it (same stem); returns the OBJ path.

    Positions are written with 17 significant digits (exact round trip). Faces are grouped by
    material (stable, so a mesh already grouped keeps its face order), one ``usemtl`` per
    group. With UVs each triangle corner gets its own ``vt``. The MTL holds Kd, Ks (grey), Ns
    as Blender's importer reads them (:func:`_blender_material`); texture images, times kd,
    are saved as sRGB PNGs beside it and referenced by ``map_Kd`` (and ``map_d`` when their
    alpha is not all 1). ``kd_back``
    has no MTL field and is written as a comment only. Both files are written atomically.
    """
    path = Path(path)
    mesh.validate()
    if not path.parent.is_dir():
        raise InputError(f"{path}: folder does not exist")
    mtl_path = path.with_suffix(".mtl")
    names = _safe_names(mesh.materials)

    mtl = ["# aniso3dtex material library"]
    for name, m in zip(names, mesh.materials):
        # written for Blender's importer (read back the same way, see _blender_material):
        # Ks is the Specular IOR Level, Ns the roughness's 1000 (1 - r)^2
        ns = 1000.0 * (1.0 - np.sqrt(2.0 / (max(float(m.n), 0.0) + 2.0))) ** 2
        mtl += ["", f"newmtl {name}", "Kd %.9g %.9g %.9g" % tuple(m.kd),
                "Ks %.9g %.9g %.9g" % ((m.ks / F0_AT_LEVEL_1,) * 3), f"Ns {ns:.9g}", "d 1",
                "illum 2"]
        if m.kd_back is not None:
            mtl.append("# kd_back %.9g %.9g %.9g" % tuple(m.kd_back))
        if m.image is not None:
            from PIL import Image

            tex = f"{path.stem}_{name}.png"
            px = np.array(m.image, dtype=np.float32)[..., :4]
            px[..., :3] *= np.asarray(m.kd, dtype=np.float32)[:3]  # map_Kd replaces Kd
            srgb = linear_to_srgb(px)
            buf = io.BytesIO()
            Image.fromarray(np.round(np.clip(srgb, 0, 1) * 255).astype(np.uint8), "RGBA").save(buf, "PNG")
            _atomic_write(path.parent / tex, buf.getvalue())
            mtl.append(f"map_Kd {tex}")
            if px.shape[-1] == 4 and float(px[..., 3].min()) < 1.0:
                mtl.append(f"map_d {tex}")

    order = np.argsort(mesh.material, kind="stable")
    faces = mesh.faces[order] + 1
    mats = mesh.material[order]
    starts = np.flatnonzero(np.r_[True, mats[1:] != mats[:-1]])
    ends = np.r_[starts[1:], len(mats)]

    out = io.StringIO()
    out.write(f"# aniso3dtex OBJ: {mesh.n_faces} triangles\nmtllib {mtl_path.name}\n")
    out.write(_fmt_rows("v", mesh.vertices, "%.17g"))
    if mesh.uvs is not None:
        out.write(_fmt_rows("vt", mesh.uvs[order].reshape(-1, 2), "%.17g"))
        vt = np.arange(1, 3 * len(faces) + 1).reshape(-1, 3)
        fv = np.stack([faces, vt], axis=-1).reshape(len(faces), 6)
        row_fmt = "%d/%d"
    else:
        fv = faces
        row_fmt = "%d"
    for s, e in zip(starts, ends):
        out.write(f"usemtl {names[mats[s]]}\n")
        out.write(_fmt_rows("f", fv[s:e], row_fmt, 3))
    text = out.getvalue()
    _atomic_write(mtl_path, ("\n".join(mtl) + "\n").encode())
    _atomic_write(path, text.encode())
    return path
