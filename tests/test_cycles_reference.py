"""bench/cycles_reference.py follows the ground-truth conventions, and bench/fidelity_real.py
runs on it (a tiny smoke run; its figures are the bench's, not asserted here)."""
import math

import numpy as np
import pytest

from core.mesh import Material, Mesh

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

E = math.pi  # sun strength: a white surface facing it has radiance 1


def _quad(kd=(1, 1, 1), image=None, z=(0, 0, 0, 0)):
    v = np.array([[-1, -1, z[0]], [1, -1, z[1]], [1, 1, z[2]], [-1, 1, z[3]]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], float)
    return Mesh(v, f, None, uv, [Material(kd=kd, image=image)])


def _top_view(size=16, direction=(0, 0, 1)):
    return {"camera": {"type": "orthographic", "location": [0, 0, 5], "look_at": [0, 0, 0],
                       "up": [0, 1, 0], "ortho_scale": 1.6, "resolution": [size, size]},
            "lights": [{"type": "sun", "direction": list(direction), "strength": E}],
            "world": [0, 0, 0]}


def test_cut_out_alpha_is_not_brightened():
    """A texel of alpha 0.5 covers half the pixel with its own colour: premultiplied RGB is
    0.5 x colour (Blender holds float images premultiplied; straight pixels came out 2x)."""
    pytest.importorskip("bpy")
    from bench.cycles_reference import render_polygons

    img = np.zeros((4, 4, 4), np.float32)
    img[...] = (0.8, 0.4, 0.2, 0.5)
    out = render_polygons(_quad(image=img), _top_view(), spp=16).reshape(-1, 4).mean(axis=0)
    np.testing.assert_allclose(out, [0.4, 0.2, 0.1, 0.5], atol=0.01)


def test_faces_are_flat_shaded():
    """A roof of two triangles sharing a diagonal: each half shows its own face's cosine,
    uniformly (smooth shading would interpolate vertex normals across the shared edge)."""
    pytest.importorskip("bpy")
    from bench.cycles_reference import render_polygons

    # corners 1 and 3 lifted: the diagonal 0-2 is the ridge... valley; two planes
    m = _quad(z=(0, 0.6, 0, 0.6))
    out = render_polygons(m, _top_view(size=32), spp=16)
    g = m.face_geometry()
    want = np.abs(g.normal[:, 2])  # sun straight above, kd 1: radiance = cos
    yy, xx = np.mgrid[0:32, 0:32]
    # face 0 (corners 0, 1, 2) lies below the diagonal x = y in image space (y down)
    lum = out[..., :3].mean(axis=2)
    inner = np.abs(xx - yy) > 3
    below, above = inner & (xx > yy), inner & (xx < yy)
    for mask, w in ((below, want[0]), (above, want[1])):
        vals = lum[mask & (out[..., 3] > 0.999)]
        assert len(vals) > 50
        assert vals.std() < 2e-3
        assert vals.mean() == pytest.approx(w, abs=5e-3)


def test_fidelity_real_smoke_and_cache(tmp_path):
    pytest.importorskip("bpy")
    from bench import fidelity_real

    kw = dict(assets=("tree",), views=("far",), types=("improved:24", "isotropic"), spp=2,
              quick=True, out_dir=str(tmp_path), sweep_asset="tree", sweep=(32,),
              log=lambda s: None)
    first = fidelity_real.run(**kw)
    second = fidelity_real.run(**kw)
    rows = first["rows"]
    assert [(r["view"], r["type"], r["resolution"]) for r in rows] == [
        ("far", "improved:24", 12), ("far", "isotropic", 12), ("near", "improved:24", 4)]
    for r in rows:
        for k in ("luminance_bias_pct", "coverage_bias_pct", "alpha_rmse_down4", "rgb_rmse_down4"):
            assert np.isfinite(r[k])
    assert not any(r["cycles_cached"] for r in rows)
    assert all(r["cycles_cached"] for r in second["rows"])
    assert len(list((tmp_path / "cycles").glob("*.npz"))) == 2  # far and near
    assert [r["luminance_bias_pct"] for r in second["rows"]] == pytest.approx(
        [r["luminance_bias_pct"] for r in rows], abs=1e-9)
    assert "| tree | far | improved:24 |" in fidelity_real.markdown(first)
    # by default the bench renders the texture as written to disk and read back; the
    # sidecar's rounding moves the picture, by little
    assert first["stored"] is True
    memory = fidelity_real.run(**dict(kw, types=("improved:24",), sweep=(), stored=False))
    assert memory["stored"] is False
    lum = [r["luminance_bias_pct"] for r in (rows[0], memory["rows"][0])]
    assert lum[0] != lum[1]
    assert lum[0] == pytest.approx(lum[1], abs=1.0)


def test_framed_scene_fits_the_mesh():
    from bench.fidelity_real import framed_scene
    from core.samples import make_tree

    tree = make_tree(seed=0)
    near = framed_scene(tree, 64)
    far = framed_scene(tree, 64, 3.0)
    c = np.asarray(near["camera"]["look_at"])
    d_near = np.linalg.norm(np.asarray(near["camera"]["location"]) - c)
    d_far = np.linalg.norm(np.asarray(far["camera"]["location"]) - c)
    assert d_far == pytest.approx(3 * d_near)
    from core.scene import load_scene

    cam = load_scene(near).camera
    # every vertex inside the frame, and the widest one near its edge (the asset fills it)
    from bench.fidelity_real import FOV_Y_DEG, MARGIN, VIEW_DIR

    p = tree.vertices - np.asarray(near["camera"]["location"])
    fwd = -VIEW_DIR
    x = np.cross(fwd, [0, 0, 1])
    x /= np.linalg.norm(x)
    y = np.cross(x, fwd)
    depth = p @ fwd
    s = np.maximum(np.abs(p @ x), np.abs(p @ y)) / depth
    t = math.tan(math.radians(FOV_Y_DEG) / 2)
    assert s.max() == pytest.approx(t / MARGIN, rel=1e-9)
    assert cam is not None
