"""Hostile but plausible inputs (issue 14): every one ends in one line ``aniso3dtex: error:
...`` and exit 2 -- no hang, no unbounded allocation, no traceback or warning text, no file
written wrong.

Classes: memory (estimated and refused before allocating; the worst cases also run in a child
under ``RLIMIT_AS``), special files (FIFOs, ``/dev/zero`` symlinks, folders: each guarded by
an alarm so a regression fails instead of hanging), crafted textures (schema, values, declared
sizes), outputs (mode, prefix, stale temps) and numeric edge cases.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import zlib
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from core import cli, schema, sidecar, store
from core.bake import BakeSettings, bake
from core.errors import FormatError, InputError
from core.grid import Grid
from core.mesh import Material, Mesh

ROOT = Path(__file__).resolve().parents[1]


# -- helpers -------------------------------------------------------------------------------------

@contextmanager
def deadline(seconds=20):
    """Fail (instead of hanging for ever) if the block takes longer than ``seconds``."""
    def expired(signum, frame):
        raise TimeoutError(f"took more than {seconds} s (blocked?)")

    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def run_cli(capsys, *argv, seconds=20):
    """(exit code, stderr) of ``python -m core ARGV`` in-process, under a deadline."""
    capsys.readouterr()
    with deadline(seconds):
        try:
            rc = cli.main([str(a) for a in argv])
        except SystemExit as e:  # argparse errors
            rc = e.code
    return rc, capsys.readouterr().err


def assert_one_line_error(rc, err, *needles):
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("aniso3dtex: error: "), err
    assert "internal error" not in err and "Traceback" not in err and "Warning" not in err, err
    for n in needles:
        assert n in err, err


def write_obj(path, v, f, extra=""):
    lines = [extra] if extra else []
    lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in v] + [f"f {a} {b} {c}" for a, b, c in f]
    Path(path).write_text("\n".join(lines) + "\n")
    return path


TRI = ([(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.3)], [(1, 2, 3)])


def quad_mesh():
    v = np.array([[0.1, 0.1, 0.5], [0.9, 0.1, 0.5], [0.9, 0.9, 0.6], [0.1, 0.9, 0.6]])
    return Mesh(v, np.array([[0, 1, 2], [0, 2, 3]]), None, None, [Material("m")])


@pytest.fixture
def baked(tmp_path):
    """A small improved bake on disk: its prefix."""
    mesh = quad_mesh()
    tex = bake(mesh, Grid.from_bounds(*mesh.bounds(), 8), BakeSettings()).texture
    prefix = str(tmp_path / "t")
    store.save(prefix, tex)
    return prefix


def rewrite_sidecar(path, edit_table=None, header_edit=None, arrays=None):
    """Rewrite a sidecar with ``arrays`` (default: its own), a header edit and table edits,
    keeping a valid checksum (what a crafted file looks like)."""
    header, old = sidecar.read_sidecar(path)
    arrays = dict(old if arrays is None else arrays)
    if header_edit:
        header_edit(header)
    parts, table = sidecar._encode_arrays(arrays, compress=True)
    if edit_table:
        parts, table = edit_table(parts, table)
    os.remove(path)
    sidecar._write_file(path, header, parts, table)


SCENE = {"camera": {"type": "orthographic", "location": [0.5, -3, 0.5], "look_at": [0.5, 0.5, 0.5],
                    "ortho_scale": 1.5, "resolution": [16, 16]},
         "lights": [{"type": "sun", "direction": [0.2, -0.5, 0.8], "strength": 3}]}


# -- 1. memory: estimated and refused before allocating ------------------------------------------

def test_bake_estimate_grows_with_the_grid_and_refuses_before_clipping(monkeypatch):
    """A floor and a wall spanning the grid: their pieces (and the clipper's batch working
    set, now O(pieces): core.clip's last axis) grow with the square of the resolution; so does
    the estimate, and over the budget it refuses before clipping."""
    v = [[0, 0, 0.01], [1, 0, 0.02], [0, 1, 0.03], [0, 0, 0], [1, 1, 0], [0.5, 0.5, 1]]
    mesh = Mesh(np.array(v, float), np.array([[0, 1, 2], [3, 4, 5]]), None, None, [Material("m")])
    from core.budget import estimate_memory

    peaks = [estimate_memory(mesh, Grid.from_bounds(*mesh.bounds(), r), BakeSettings())[1]
             for r in (300, 600, 1200)]
    assert peaks[0] < peaks[1] and peaks[2] / peaks[1] > 3  # ~quadratic (linear: <= 2)
    monkeypatch.setattr("core.bake.iter_clip", lambda *a, **k: pytest.fail("clip started"))
    with deadline(20), pytest.raises(InputError, match="over the budget"):
        bake(mesh, Grid.from_bounds(*mesh.bounds(), 1200), BakeSettings(memory_budget=1 << 30))


def test_clip_refuses_a_million_coincident_triangles():
    v = np.array([[0, 0, 0], [1, 0, 0.5], [0.3, 1, 1.0]])
    mesh = Mesh(v, np.zeros((1_000_000, 3), np.int64) + [0, 1, 2], None, None, [Material("m")])
    from core.clip import clip_mesh

    with deadline(20), pytest.raises(InputError, match="this clip .* over the budget"):
        clip_mesh(mesh, Grid.from_bounds(*mesh.bounds(), 16), with_vertices=False,
                  memory_budget=8 << 30)


def test_render_refuses_huge_images_and_samples(baked):
    from core.render import render

    tex = store.load(baked)
    big = json.loads(json.dumps(SCENE))
    big["camera"]["resolution"] = [32768, 32768]
    with deadline(10), pytest.raises(InputError, match="this render .*32768x32768.* over the budget"):
        render(tex, big)
    with deadline(10), pytest.raises(InputError, match="x 100000000 samples.* over the budget"):
        render(tex, SCENE, samples=100_000_000)


def _declare_huge(name, shape, dtype):
    """A table edit: one array ``name`` declaring ``shape`` of ``dtype`` whose ~2 MB payload
    inflates no further (deflate's ratio is bounded, so the declared size is plausible)."""
    def edit(parts, table):
        nbytes = int(np.prod(shape)) * np.dtype(dtype).itemsize
        blob = zlib.compress(np.random.default_rng(0).bytes(2 << 20) + bytes(nbytes // 1100), 1)
        parts = [p for p, e in zip(parts, table) if e["name"] != name] + [blob]
        table = [e for e in table if e["name"] != name] + [
            {"name": name, "dtype": np.dtype(dtype).str, "shape": list(shape), "encoding": "zlib",
             "offset": 0, "length": len(blob), "nbytes": nbytes}]
        return parts, table
    return edit


@pytest.mark.parametrize("name,dtype", [("evil_extra", "<f4"), ("voxels", "<i8"), ("rS", "<f4")])
def test_declared_sizes_are_checked_before_inflating(baked, name, dtype, monkeypatch):
    """A 2 GiB array declared in a small file (an unknown one, or a known one of the wrong
    size): refused from its table, never inflated."""
    n = (2 << 30) // np.dtype(dtype).itemsize
    rewrite_sidecar(baked + ".a3t", edit_table=_declare_huge(name, (n,), dtype))
    assert os.path.getsize(baked + ".a3t") < 8 << 20

    def inflate(*a, **k):
        raise AssertionError("inflated a declared array")

    monkeypatch.setattr(sidecar, "_inflate", inflate)
    for call in (store.load, store.info):
        with deadline(10), pytest.raises(FormatError, match=f"array {name!r}"):
            call(baked)


def test_hostile_inputs_under_an_address_space_limit(tmp_path, baked):
    """The issue's worst inputs in a child limited to 3 GiB of address space: each ends in a
    one-line refusal (exit 2), none in MemoryError, a kill or a hang."""
    # 200 floors spanning a 1000^3 grid: ~2e8 pieces, tens of GB (since core.clip's last axis
    # is O(pieces), one floor and a wall at 1000^3 is an honest ~1 GB bake)
    floors = [(x, y, 0.001 * k + 0.0003 * (x + 2 * y)) for k in range(200)
              for x, y in ((0, 0), (1, 0), (0, 1))]
    floor_wall = write_obj(tmp_path / "fw.obj", floors + [(1, 1, 0.5)],
                           [(3 * k + 1, 3 * k + 2, 3 * k + 3) for k in range(200)])
    big_scene = json.loads(json.dumps(SCENE))
    big_scene["camera"]["resolution"] = [32768, 32768]
    (tmp_path / "big.json").write_text(json.dumps(big_scene))
    (tmp_path / "scene.json").write_text(json.dumps(SCENE))
    huge = tmp_path / "huge"
    store.save(huge, store.load(baked))
    rewrite_sidecar(str(huge) + ".a3t", edit_table=_declare_huge("rS", (1 << 29,), "<f4"))
    os.symlink("/dev/zero", tmp_path / "z.a3t")
    os.symlink(baked + ".vdb", tmp_path / "z.vdb")
    cases = [
        ["bake", floor_wall, "--resolution", "1000", "--out", tmp_path / "o"],
        ["render", baked, "--scene", tmp_path / "big.json", "--out", tmp_path / "a.npy"],
        ["render", baked, "--scene", tmp_path / "scene.json", "--samples", "100000000",
         "--out", tmp_path / "b.npy"],
        ["info", huge],
        ["info", tmp_path / "z"],
    ]
    child = textwrap.dedent(f"""
        import json, resource, sys
        resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))
        sys.path.insert(0, {str(ROOT)!r})
        import io, contextlib
        from core import cli
        out = []
        for argv in json.loads(sys.argv[1]):
            err = io.StringIO()
            with contextlib.redirect_stderr(err):
                try:
                    rc = cli.main(argv)
                except SystemExit as e:
                    rc = e.code
            out.append([rc, err.getvalue()])
        print(json.dumps(out))
    """)
    p = subprocess.run([sys.executable, "-c", child, json.dumps([[str(a) for a in c] for c in cases])],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    results = json.loads(p.stdout.strip().splitlines()[-1])
    needles = ["over the budget", "over the budget", "over the budget", "'rS'", "character device"]
    for (rc, err), needle, case in zip(results, needles, cases):
        assert_one_line_error(rc, err, needle)
        assert "MemoryError" not in err, (case, err)


# -- 2. inputs are regular files ------------------------------------------------------------------

def _special(kind, path):
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "zero":
        os.symlink("/dev/zero", path)
    else:
        os.mkdir(path)


WHAT = {"fifo": "FIFO", "zero": "character device", "dir": "folder"}


@pytest.mark.parametrize("kind", ["fifo", "zero", "dir"])
def test_special_texture_files(tmp_path, baked, capsys, kind):
    (tmp_path / "scene.json").write_text(json.dumps(SCENE))
    for part in (".a3t", ".vdb"):
        d = tmp_path / f"{kind}{part[1:]}"
        d.mkdir()
        prefix = d / "t"
        other = ".vdb" if part == ".a3t" else ".a3t"
        os.symlink(baked + other, str(prefix) + other)
        _special(kind, str(prefix) + part)
        for argv in (["info", prefix],
                     ["render", prefix, "--scene", tmp_path / "scene.json", "--out", tmp_path / "x.npy"]):
            assert_one_line_error(*run_cli(capsys, *argv), WHAT[kind], part)
    assert not (tmp_path / "x.npy").exists()


@pytest.mark.parametrize("kind", ["fifo", "zero", "dir"])
def test_special_scene_and_mesh_files(tmp_path, baked, capsys, kind):
    _special(kind, tmp_path / "scene.json")
    assert_one_line_error(*run_cli(capsys, "render", baked, "--scene", tmp_path / "scene.json",
                                   "--out", tmp_path / "x.npy"), WHAT[kind])
    _special(kind, tmp_path / "m.obj")
    assert_one_line_error(*run_cli(capsys, "bake", tmp_path / "m.obj", "--resolution", 4,
                                   "--out", tmp_path / "o"), WHAT[kind])
    # an MTL that is not a regular file
    _special(kind, tmp_path / "lib.mtl")
    write_obj(tmp_path / "a.obj", *TRI, extra="mtllib lib.mtl")
    assert_one_line_error(*run_cli(capsys, "bake", tmp_path / "a.obj", "--resolution", 4,
                                   "--out", tmp_path / "o"), WHAT[kind], "lib.mtl")
    # a texture image that is not a regular file
    (tmp_path / "tex.mtl").write_text("newmtl m\nKd 1 1 1\nmap_Kd leaf.png\n")
    _special(kind, tmp_path / "leaf.png")
    v, f = TRI
    text = "mtllib tex.mtl\nusemtl m\n" + "".join(f"v {x} {y} {z}\n" for x, y, z in v) \
        + "vt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n"
    (tmp_path / "b.obj").write_text(text)
    assert_one_line_error(*run_cli(capsys, "bake", tmp_path / "b.obj", "--resolution", 4,
                                   "--out", tmp_path / "o"), WHAT[kind], "leaf.png")
    assert not list(tmp_path.glob("o.*"))


def test_a_vdb_whose_metadata_key_is_not_utf8(baked, capsys):
    """A crafted VDB (valid trailer) whose grid metadata key is not UTF-8: one line, exit 2,
    not "internal error: RuntimeError" from the bindings."""
    import hashlib
    import struct

    data = bytearray(Path(baked + ".vdb").read_bytes()[:-48])
    at = data.find(b"\x05\x00\x00\x00class")  # a grid's metadata key, as OpenVDB writes it
    assert at > 0
    data[at + 6] = 0xFF
    data += b"A3TVSUM1" + hashlib.sha256(data).digest() + struct.pack("<Q", len(data))
    Path(baked + ".vdb").write_bytes(bytes(data))
    for argv in (["info", baked], ["render", baked, "--scene", baked + ".json", "--out", baked + ".npy"]):
        Path(baked + ".json").write_text(json.dumps(SCENE))
        assert_one_line_error(*run_cli(capsys, *argv), "metadata")


def test_a_vdb_whose_metadata_value_is_not_utf8_does_not_abort(baked):
    """A crafted VDB (valid trailer) whose string metadata value is not UTF-8 made OpenVDB's
    bindings abort the process (SIGABRT: 'terminate called after throwing ...'), which in
    Blender is Blender. It is refused from the raw bytes first. In a child: an abort there
    fails this test instead of killing pytest."""
    import hashlib
    import struct

    data = bytearray(Path(baked + ".vdb").read_bytes()[:-48])
    at = data.find(b'"points": ')  # inside the params JSON, a string metadata value
    assert at > 0
    data[at + 3] = 0xFF
    data += b"A3TVSUM1" + hashlib.sha256(data).digest() + struct.pack("<Q", len(data))
    Path(baked + ".vdb").write_bytes(bytes(data))
    p = subprocess.run([sys.executable, "-m", "core", "info", baked], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert_one_line_error(p.returncode, p.stderr, "metadata value", "not UTF-8")


@pytest.mark.parametrize("where", ["mesh", "mtllib", "map_Kd"])
def test_symlink_loops_are_named_not_reported_missing(tmp_path, capsys, where):
    """A symlink loop is a broken file, said so in one line: not "no such file" (the mesh) nor
    a "not found" warning and a bake on default materials (an MTL or texture)."""
    os.symlink("loop_b", tmp_path / "loop_a")
    os.symlink("loop_a", tmp_path / "loop_b")
    mesh = tmp_path / "loop_a"
    if where != "mesh":
        mtl = "loop_a" if where == "mtllib" else "m.mtl"
        (tmp_path / "m.mtl").write_text("newmtl a\nKd 1 1 1\nmap_Kd loop_a\n")
        mesh = write_obj(tmp_path / "t.obj", [(0, 0, 0), (1, 0, 0), (0, 1, 0.3)], [],
                         extra=f"mtllib {mtl}\nusemtl a\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3")
    rc, err = run_cli(capsys, "bake", mesh, "--resolution", 4, "--out", tmp_path / "o")
    assert_one_line_error(rc, err, "loop_a", "symbolic links")
    assert not list(tmp_path.glob("o.*"))


def test_references_resolve_beside_the_obj(tmp_path, capsys):
    """``mtllib /dev/zero`` is looked for as ``zero`` beside the OBJ (not found: a warning,
    default materials), ``../../x`` the same; ``../lib/ok.mtl`` (one level up) is followed."""
    from core.meshio import referenced_path

    base = tmp_path / "a" / "b"
    assert referenced_path(base, "/dev/zero") == base / "zero"
    assert referenced_path(base, "C:\\textures\\leaf.png") == base / "leaf.png"
    assert referenced_path(base, "../../../etc/passwd") == base / "passwd"
    assert referenced_path(base, "../tex/leaf.png") == base / ".." / "tex" / "leaf.png"
    assert referenced_path(base, "sub/leaf.png") == base / "sub" / "leaf.png"
    write_obj(tmp_path / "z.obj", *TRI, extra="mtllib /dev/zero")
    rc, err = run_cli(capsys, "bake", tmp_path / "z.obj", "--resolution", 4, "--out", tmp_path / "o")
    assert rc == 0, err
    assert "aniso3dtex: warning: zero: material library not found" in err, err
    assert all(line.startswith("aniso3dtex: warning:") for line in err.strip().splitlines())


def test_image_dimensions_are_capped_from_the_header(tmp_path, capsys, monkeypatch):
    """A 60000^2 PNG (a few hundred kB compressed) is refused from its header: our message,
    not PIL's DecompressionBombError, and nothing is decoded."""
    import core.meshio as meshio

    monkeypatch.setattr(meshio, "image_to_linear", lambda img: pytest.fail("decoded"))
    _tiny_png_header(tmp_path / "leaf.png", 60000, 60000)
    (tmp_path / "tex.mtl").write_text("newmtl m\nmap_Kd leaf.png\n")
    v, _ = TRI
    (tmp_path / "b.obj").write_text("mtllib tex.mtl\nusemtl m\n" + "".join(f"v {x} {y} {z}\n" for x, y, z in v)
                                    + "vt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n")
    assert_one_line_error(*run_cli(capsys, "bake", tmp_path / "b.obj", "--resolution", 4,
                                   "--out", tmp_path / "o"), "60000x60000", "leaf.png")


def _tiny_png_header(path, w, h):
    """A PNG whose IHDR says w x h (one all-zero compressed row stream, cut short): enough for
    PIL to read the size, far too little to decode."""
    import struct

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    Path(path).write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr)
                           + chunk(b"IDAT", zlib.compress(bytes(w + 1))) + chunk(b"IEND", b""))


# -- 3. a loaded texture is exactly what the format allows ---------------------------------------

def test_schema_matches_the_texture_classes():
    """core.schema is the one table of what each texture class writes: every array its
    ``to_arrays`` stores (names, dtypes, shapes) passes the kind's table, none is missing."""
    from core import textures

    assert set(schema.KINDS) == set(textures.KINDS)
    mesh = quad_mesh()
    for kind in textures.KINDS:
        tex = bake(mesh, Grid.from_bounds(*mesh.bounds(), 8), BakeSettings(kind=kind)).texture
        arrays = dict(tex.to_arrays(), voxels=np.asarray(tex.voxels, np.int64))
        assert set(arrays) == set(schema.KINDS[kind]) | {"voxels"}, kind
        schema.check_table(kind, {n: (a.dtype.str, a.shape) for n, a in arrays.items()},
                           tex.n_voxels)


def _relabel(name, dtype):
    def edit(parts, table):
        for e in table:
            if e["name"] == name:
                e["dtype"] = dtype
        return parts, table
    return edit


@pytest.mark.parametrize("case,match", [
    ("relabel", "array 'S' is <i2"),
    ("nan", "array 'S' holds 1 NaN or infinite"),
    ("neginf", "array 'rS' holds 1 NaN or infinite"),
    ("negative", "array 'mat_ks' holds negative"),
    ("evil_kind", "unknown texture kind 'evil'"),
    ("shape", "array 'r_kd' has shape"),
    ("unknown", "unknown array 'extra'"),
    ("half_sheets", "optional arrays 'sheets' come together"),
])
def test_crafted_textures_are_refused_by_info_and_load(baked, case, match, capsys):
    header, arrays = sidecar.read_sidecar(baked + ".a3t")
    edit_table = header_edit = None
    if case == "relabel":
        edit_table = _relabel("S", "<i2")
    elif case == "nan":
        arrays["S"] = arrays["S"].copy(); arrays["S"][0] = np.nan
    elif case == "neginf":
        arrays["rS"] = arrays["rS"].copy(); arrays["rS"][0] = -np.inf
    elif case == "negative":
        arrays["mat_ks"] = arrays["mat_ks"].copy(); arrays["mat_ks"][0] = -1
    elif case == "evil_kind":
        def header_edit(h):
            h["kind"] = "evil"
    elif case == "shape":
        arrays["r_kd"] = arrays["r_kd"][:-1]
    elif case == "unknown":
        arrays["extra"] = np.zeros(3, np.float32)
    elif case == "half_sheets":
        arrays["sheet_phi"] = np.zeros(len(arrays["voxels"]), np.uint8)
    rewrite_sidecar(baked + ".a3t", edit_table, header_edit, arrays)
    for call in (store.load, store.info):
        with pytest.raises(FormatError, match=match):
            call(baked)
    rc, err = run_cli(capsys, "info", baked)
    assert_one_line_error(rc, err, match.split(" holds")[0])


# -- 4. outputs ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("mask", [0o022, 0o027])
def test_outputs_get_the_umasks_mode(tmp_path, baked, mask):
    from core.images import save_image

    old = os.umask(mask)
    try:
        store.save(tmp_path / "m", store.load(baked))
        save_image(tmp_path / "i.png", np.zeros((2, 2, 4), np.float32))
        save_image(tmp_path / "i.npy", np.zeros((2, 2, 4), np.float32))
    finally:
        os.umask(old)
    for name in ("m.vdb", "m.a3t", "i.png", "i.npy"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o666 & ~mask, name


@pytest.mark.parametrize("out,needle", [("", "prefix is empty"), ("DIR/", "names a folder"),
                                        ("DIR/.", "names a folder"),
                                        ("DIR/tree.vdb", "'DIR/tree' writes DIR/tree.vdb"),
                                        ("tree.a3t", "ends in a file extension")])
def test_out_must_name_a_file_prefix(tmp_path, capsys, monkeypatch, out, needle):
    (tmp_path / "DIR").mkdir()
    write_obj(tmp_path / "t.obj", *TRI)
    monkeypatch.chdir(tmp_path)
    assert_one_line_error(*run_cli(capsys, "bake", "t.obj", "--resolution", 4, "--out", out), needle)
    assert sorted(os.listdir(tmp_path)) == ["DIR", "t.obj"] and not os.listdir(tmp_path / "DIR")


@pytest.mark.parametrize("folder", ["e.vdb", "e.a3t"])
def test_out_whose_file_is_a_folder_is_refused_before_the_bake(tmp_path, capsys, monkeypatch, folder):
    """``PREFIX.a3t`` (or ``.vdb``) an existing folder: refused up front, naming it -- not after
    the bake, when the VDB had already replaced its file (half a pair) and the error named a
    temp file."""
    write_obj(tmp_path / "t.obj", *TRI)
    (tmp_path / folder).mkdir()
    other = tmp_path / ("e.a3t" if folder == "e.vdb" else "e.vdb")
    other.write_bytes(b"the previous file")
    monkeypatch.chdir(tmp_path)
    rc, err = run_cli(capsys, "bake", "t.obj", "--resolution", 4, "--out", "e")
    assert_one_line_error(rc, err, folder, "folder")
    assert ".tmp" not in err
    assert other.read_bytes() == b"the previous file"
    assert sorted(os.listdir(tmp_path)) == sorted(["t.obj", "e.vdb", "e.a3t"])


def test_render_out_that_is_a_folder_is_refused(tmp_path, baked, capsys):
    (tmp_path / "scene.json").write_text(json.dumps(SCENE))
    (tmp_path / "x.png").mkdir()
    rc, err = run_cli(capsys, "render", baked, "--scene", tmp_path / "scene.json",
                      "--out", tmp_path / "x.png")
    assert_one_line_error(rc, err, "x.png", "folder")
    assert ".tmp" not in err


def test_render_out_needs_a_file_name(tmp_path, baked, capsys):
    (tmp_path / "scene.json").write_text(json.dumps(SCENE))
    for out in (tmp_path / ".png", tmp_path / "x.bmp", str(tmp_path) + "/"):
        assert_one_line_error(*run_cli(capsys, "render", baked, "--scene", tmp_path / "scene.json",
                                       "--out", out), "image")
    assert not list(tmp_path.glob("*.png"))


def test_stale_temps_are_removed_by_the_next_write(tmp_path, baked):
    """A writer killed mid-write (kill -9) leaves its temp; the next write to the prefix removes
    it -- but never the temp of a writer still running."""
    from core import files

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    host = files._host()
    stale = [tmp_path / f".m.vdb.{host}.{dead}.abc123_z.tmp", tmp_path / f".m.a3t.{host}.{dead}.x9x9x9x9.tmp",
             tmp_path / f".m.a3t.otherhost.{dead}.old00000.tmp"]
    live = tmp_path / f".m.a3t.{host}.{os.getppid()}.live0000.tmp"
    # a real temp of a writer that died inside its block (what kill -9 leaves)
    code = ("import os, sys; from core import files\n"
            "with files.temp_path(sys.argv[1]) as tmp: print(tmp, flush=True); os._exit(0)")
    real = subprocess.run([sys.executable, "-c", code, str(tmp_path / "m.a3t")], cwd=ROOT,
                          capture_output=True, text=True).stdout.strip()
    assert os.path.isfile(real)
    # a user's own file that merely looks like a temp (not mkstemp's 8-character name), old
    mine = tmp_path / ".m.a3t.backup.2024.notes.tmp"
    for p in stale + [live, mine]:
        p.write_bytes(b"partial")
    old = os.path.getmtime(stale[2]) - 2 * files.STALE_SECONDS
    for p in (stale[2], mine):
        os.utime(p, (old, old))
    store.save(tmp_path / "m", store.load(baked))
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["m.vdb", "m.a3t", "t.vdb", "t.a3t",
                                                                 live.name, mine.name])


# -- 5. numeric edge cases: one line, exit 2, no warning text ---------------------------------------

@pytest.mark.parametrize("case", ["1e200", "1e-300", "voxel-size", "budget-nan", "budget-0",
                                  "budget-neg", "resolution-1e20", "samples-1e8", "scale-nan",
                                  "voxel-size-1e308", "budget-1e308", "scene-int-10e400",
                                  "scene-strength-1e308", "scene-location-1e300", "gamma-1e308"])
def test_numeric_edge_cases(tmp_path, baked, capsys, case):
    t = write_obj(tmp_path / "t.obj", *TRI)
    out = ["--out", tmp_path / "o"]
    argv = {
        "1e200": ["bake", write_obj(tmp_path / "b.obj", [(0, 0, 0), (1e200, 0, 0), (0, 1e200, 1)],
                                    [(1, 2, 3)]), "--resolution", 10, *out],
        "1e-300": ["bake", write_obj(tmp_path / "s.obj", [(0, 0, 0), (1e-300, 0, 0), (0, 1e-300, 0)],
                                     [(1, 2, 3)]), "--resolution", 10, *out],
        "voxel-size": ["bake", t, "--voxel-size", "1e-300", *out],
        "budget-nan": ["bake", t, "--resolution", 4, "--memory-budget", "nan", *out],
        "budget-0": ["bake", t, "--resolution", 4, "--memory-budget", "0", *out],
        "budget-neg": ["bake", t, "--resolution", 4, "--memory-budget", "-1", *out],
        "resolution-1e20": ["bake", t, "--resolution", "100000000000000000000", *out],
        "samples-1e8": ["render", baked, "--scene", tmp_path / "s.json", "--samples", "100000000",
                        "--out", tmp_path / "x.npy"],
        "scale-nan": ["bake", t, "--scale", "nan", "--resolution", 4, *out],
        "voxel-size-1e308": ["bake", t, "--voxel-size", "1e308", *out],  # h^2 overflows
        "budget-1e308": ["bake", t, "--resolution", 4, "--memory-budget", "1e308", *out],
        "gamma-1e308": ["render", baked, "--scene", tmp_path / "s.json", "--gamma", "1e308",
                        "--out", tmp_path / "x.npy"],  # float32 extinction overflowed to inf
    }.get(case, ["render", baked, "--scene", tmp_path / "s.json", "--out", tmp_path / "x.npy"])
    scene = json.dumps(SCENE)
    if case == "scene-int-10e400":  # an integer literal beyond float range
        scene = scene.replace('"strength": 3', '"strength": 1' + "0" * 400)
    elif case == "scene-strength-1e308":  # finite, but not as the renderer's float32
        scene = scene.replace('"strength": 3', '"strength": 1e308')
    elif case == "scene-location-1e300":
        scene = scene.replace('"location": [0.5, -3', '"location": [0.5, -3e300')
    assert scene != json.dumps(SCENE) or not case.startswith("scene")
    (tmp_path / "s.json").write_text(scene)
    rc, err = run_cli(capsys, *argv)
    assert_one_line_error(rc, err)
    assert "1x1x1" not in err and "-1073741824" not in err
    assert not list(tmp_path.glob("o.*")) and not (tmp_path / "x.npy").exists()


@pytest.mark.parametrize("case", ["not-utf8", "nested", "nested-header"])
def test_malformed_json(tmp_path, baked, capsys, case):
    scene = tmp_path / "s.json"
    if case == "not-utf8":
        scene.write_bytes(b'{"camera": "\xff\xfe"}')
        needle = "not UTF-8 text (byte 12: b'\\xff')"  # the byte, not a bytearray's repr
    elif case == "nested":
        scene.write_text("[" * 100_000)
        needle = "nested too deeply"
    else:
        scene.write_text(json.dumps(SCENE))
        import hashlib

        body = b"[" * 100_000
        blob = sidecar._PREAMBLE.pack(sidecar.MAGIC, sidecar.FORMAT_VERSION, 0, len(body)) + body
        Path(baked + ".a3t").write_bytes(blob + hashlib.sha256(blob).digest())
        needle = "nested too deeply"
    for argv in (["render", baked, "--scene", scene, "--out", tmp_path / "x.npy"],) + \
            ((["info", baked],) if case == "nested-header" else ()):
        assert_one_line_error(*run_cli(capsys, *argv), needle)


def test_scene_json_with_a_byte_order_mark_is_read(tmp_path, baked, capsys):
    """Windows editors save UTF-8 with a BOM: that is still UTF-8 JSON, not an error."""
    scene = tmp_path / "s.json"
    scene.write_bytes(b"\xef\xbb\xbf" + json.dumps(SCENE).encode())
    rc, err = run_cli(capsys, "render", baked, "--scene", scene, "--out", tmp_path / "x.npy")
    assert rc == 0 and err == "", err
    assert np.load(tmp_path / "x.npy").shape == (16, 16, 4)


def test_scripts_bake_refuses_a_file_that_is_not_a_blend(tmp_path):
    pytest.importorskip("bpy")
    bogus = tmp_path / "scene.blend"
    bogus.write_text("not a blend")
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "bake.py"), str(bogus),
                        "--objects", "A", "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip() == f"aniso3dtex: error: {bogus} is not a .blend file", p.stderr


def test_thin_shell_search_refuses_faces_stacked_by_the_thousand():
    """20,000 triangles in one voxel: the thin-shell search would compare ~2e8 face pairs
    (minutes to hours); it is refused at once, naming the way out, and --no-shells bakes."""
    rng = np.random.default_rng(3)
    n = 20_000
    tri = 0.5 + 1e-3 * rng.random((n, 3, 3))
    tri[0, 0], tri[1, 0] = 0.0, 1.0  # the grid spans the unit box: all the others in one voxel
    mesh = Mesh(tri.reshape(-1, 3), np.arange(3 * n).reshape(n, 3), None, None, [Material("m")])
    grid = Grid.from_bounds(*mesh.bounds(), 4)
    with deadline(30), pytest.raises(InputError, match="thin-shell search .* face pairs.*--no-shells"):
        bake(mesh, grid)
    with deadline(60):
        assert bake(mesh, grid, shells=False).texture.n_voxels > 0
