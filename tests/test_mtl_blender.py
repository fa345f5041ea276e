"""MTL materials as Blender's OBJ importer builds them (core.meshio._blender_material).

The conventions are checked twice: on small hand-written MTL files against the expected
numbers, and against what ``bpy.ops.wm.obj_import`` itself builds for the same files (and
for every shared real asset), read back through the add-on's Principled -> Phong mapping.
"""
from pathlib import Path

import numpy as np
import pytest

from core.colorspace import srgb_to_linear
from core.meshio import load_mesh

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
needs_real = pytest.mark.usefixtures("real_assets")

#: RGBA PNG texel (sRGB bytes) and a grey mask without alpha
RGBA = (200, 100, 30, 128)
GREY = 60

MTL = """
newmtl textured
Kd 0.5 0.5 0.5
map_Kd rgba.png
newmtl cutout
Kd 0.5 0.5 0.5
map_Kd rgba.png
map_d rgba.png
newmtl grey_mask
Kd 0.5 0.5 0.5
map_Kd rgba.png
map_d grey.png
newmtl mask_only
Kd 0.5 0.25 0.5
map_d rgba.png
newmtl dissolve_textured
Kd 0.5 0.5 0.5
d 0.5
map_Kd rgba.png
newmtl dissolve
Kd 0.2 0.3 0.4
d 0.25
newmtl highlight
Kd 0.5 0.5 0.5
Ns 10
illum 2
newmtl no_highlight
Kd 0.5 0.5 0.5
Ns 10
illum 1
newmtl specular
Kd 0.5 0.5 0.5
Ks 0.1 0.2 0.6
Ns 250
Tr 0.25
"""


@pytest.fixture
def probe(tmp_path):
    from PIL import Image

    a = np.zeros((4, 4, 4), np.uint8)
    a[...] = RGBA
    Image.fromarray(a, "RGBA").save(tmp_path / "rgba.png")
    Image.fromarray(np.full((4, 4), GREY, np.uint8), "L").save(tmp_path / "grey.png")
    (tmp_path / "probe.mtl").write_text(MTL)
    names = [line.split()[1] for line in MTL.splitlines() if line.startswith("newmtl")]
    obj = ["mtllib probe.mtl", "v 0 0 0", "v 1 0 0", "v 1 1 0", "vt 0 0", "vt 1 0", "vt 1 1"]
    for n in names:
        obj += [f"usemtl {n}", "f 1/1 2/2 3/3"]
    (tmp_path / "probe.obj").write_text("\n".join(obj) + "\n")
    return tmp_path / "probe.obj"


def _materials(path):
    return {m.name: m for m in load_mesh(path).materials}


def test_map_kd_replaces_kd(probe):
    m = _materials(probe)["textured"]
    assert m.kd == (1.0, 1.0, 1.0)  # Kd 0.5 ignored: Base Color is the image alone
    want = srgb_to_linear(np.array(RGBA[:3]) / 255.0)
    np.testing.assert_allclose(m.image[..., :3], np.broadcast_to(want, (4, 4, 3)), atol=1e-6)
    # the PNG's own alpha is not a cut-out without map_d
    assert np.all(m.image[..., 3] == 1.0)


def test_cut_out_comes_from_map_d_alpha(probe):
    mats = _materials(probe)
    assert np.allclose(mats["cutout"].image[..., 3], 128 / 255.0)
    assert np.all(mats["grey_mask"].image[..., 3] == 1.0)  # a mask without alpha: opaque
    only = mats["mask_only"]
    assert only.kd == (0.5, 0.25, 0.5) and np.all(only.image[..., :3] == 1.0)
    assert np.allclose(only.image[..., 3], 128 / 255.0)


def test_dissolve_is_a_constant_alpha(probe):
    mats = _materials(probe)
    assert np.all(mats["dissolve_textured"].image[..., 3] == 0.5)
    d = mats["dissolve"]
    assert d.kd == (0.2, 0.3, 0.4) and d.image.shape == (1, 1, 4)
    assert d.image[0, 0].tolist() == [1.0, 1.0, 1.0, 0.25]


def test_specular_and_roughness(probe):
    mats = _materials(probe)
    r10 = 1 - np.sqrt(10 / 1000)
    assert mats["highlight"].ks == pytest.approx(0.08)  # no Ks, illum 2: level 1
    assert mats["no_highlight"].ks == 0.0
    assert mats["highlight"].n == pytest.approx(2 / r10**2 - 2)
    s = mats["specular"]
    assert s.ks == pytest.approx(0.08 * 0.3)  # mean Ks
    r = 1 - np.sqrt(250 / 1000)
    assert s.n == pytest.approx(2 / r**2 - 2)
    assert s.image is None  # Tr is ignored
    assert mats["textured"].n == 0.0 and mats["textured"].ks == 0.0  # roughness 1, no Ks


# -- against Blender's own importer -------------------------------------------------------------

def _blender_materials(path):
    """name -> (kd, alpha_const, image rgb or None, image alpha or None, level, roughness) of
    what wm.obj_import builds."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.obj_import(filepath=str(path))
    out = {}
    for bm in bpy.data.materials:
        bsdf = next(n for n in bm.node_tree.nodes if n.type == "BSDF_PRINCIPLED")

        def linked_image(name):
            s = bsdf.inputs[name]
            if not s.is_linked:
                return None
            node = s.links[0].from_node
            assert node.type == "TEX_IMAGE", (bm.name, name, node.type)
            img = node.image
            w, h = img.size
            px = np.empty(w * h * img.channels, np.float32)
            img.pixels.foreach_get(px)
            px = px.reshape(h, w, img.channels)[::-1]
            if img.channels < 4:
                px = np.concatenate([px[..., :3], np.ones((h, w, 1), np.float32)], axis=2)
            rgb = px[..., :3] if img.is_float else srgb_to_linear(px[..., :3])
            return rgb, px[..., 3], s.links[0].from_socket.name

        color = linked_image("Base Color")
        alpha = linked_image("Alpha")
        if color is not None:
            assert color[2] == "Color"
        if alpha is not None:
            assert alpha[2] == "Alpha"
        out[bm.name] = dict(
            kd=tuple(bsdf.inputs["Base Color"].default_value)[:3],
            alpha=float(bsdf.inputs["Alpha"].default_value),
            rgb=None if color is None else color[0], a=None if alpha is None else alpha[1],
            level=float(bsdf.inputs["Specular IOR Level"].default_value),
            roughness=float(bsdf.inputs["Roughness"].default_value))
    return out


def _assert_like_blender(ours, theirs):
    assert set(ours) == set(theirs)
    for name, m in ours.items():
        b = theirs[name]
        r = max(b["roughness"], 1e-3)
        assert m.ks == pytest.approx(0.08 * b["level"], abs=1e-6), name
        assert m.n == pytest.approx(max(2 / r**2 - 2, 0), rel=1e-5, abs=1e-6), name
        if b["rgb"] is not None:
            assert m.kd == (1.0, 1.0, 1.0), name
            assert m.image.shape[:2] == b["rgb"].shape[:2], name
            np.testing.assert_allclose(m.image[..., :3], b["rgb"], atol=2e-3, err_msg=name)
        else:
            assert m.kd == pytest.approx(b["kd"], abs=1e-6), name
            if m.image is not None:
                assert np.all(m.image[..., :3] == 1.0), name
        if b["a"] is not None:
            np.testing.assert_allclose(m.image[..., 3], b["a"], atol=2e-3, err_msg=name)
        elif m.image is not None:
            assert np.all(m.image[..., 3] == pytest.approx(b["alpha"])), name
        else:
            assert b["alpha"] == 1.0, name


def test_probe_materials_match_blender_importer(probe):
    pytest.importorskip("bpy")
    _assert_like_blender(_materials(probe), _blender_materials(probe))


@needs_real
@pytest.mark.parametrize("asset", ["bush", "decorativePlant", "littlePlant", "palm", "spider_plant"])
def test_real_asset_materials_match_blender_importer(asset):
    pytest.importorskip("bpy")
    path = REAL / asset / f"{asset}.obj"
    _assert_like_blender(_materials(path), _blender_materials(path))


def test_map_d_of_another_size_goes_on_the_finer_grid(tmp_path):
    """A 2x2 colour map and an 8x8 cut-out: both on the 8x8 grid, each texel's colour the
    colour map sampled bilinearly there, its alpha the mask's own."""
    from PIL import Image

    c = np.zeros((2, 2, 3), np.uint8)
    c[:, 0] = (255, 0, 0)
    c[:, 1] = (0, 0, 255)
    Image.fromarray(c, "RGB").save(tmp_path / "c.png")
    a = np.zeros((8, 8, 4), np.uint8)
    a[..., :3] = 255
    a[:, :4, 3] = 255  # left half opaque
    Image.fromarray(a, "RGBA").save(tmp_path / "a.png")
    (tmp_path / "m.mtl").write_text("newmtl m\nKd 0.5 0.5 0.5\nmap_Kd c.png\nmap_d a.png\n")
    (tmp_path / "m.obj").write_text("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nvt 0 0\nvt 1 0\n"
                                    "vt 1 1\nusemtl m\nf 1/1 2/2 3/3\n")
    m = load_mesh(tmp_path / "m.obj").materials[0]
    assert m.image.shape == (8, 8, 4)
    assert np.all(m.image[:, :4, 3] == 1.0) and np.all(m.image[:, 4:, 3] == 0.0)
    # the outermost texel columns sit within a quarter texel of the red / blue centres
    # (Repeat wraps between them): red dominates at column 1, blue at column 6
    assert np.all(m.image[:, 1, 0] > m.image[:, 1, 2])
    assert np.all(m.image[:, 6, 2] > m.image[:, 6, 0])
