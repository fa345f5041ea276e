"""Fidelity against Cycles (the ground truth of method.md): conventions, flake clouds.

Cycles renders the polygons (bench.cycles_reference: Diffuse BSDF, direct light only, black
world, transparent film, 1-px box filter) and the ray marcher (core.render) renders the
baked textures from the same scene. Sizes are small so the file runs in about a minute.
"""
from __future__ import annotations

import numpy as np
import pytest

from bench.cycles_reference import render_polygons
from core.mesh import Material, Mesh


def _plane(size=2.0, z=0.0, kd=(1.0, 1.0, 1.0)):
    s = size / 2
    v = np.array([[-s, -s, z], [s, -s, z], [s, s, z], [-s, s, z]], float)
    return Mesh(v, np.array([[0, 1, 2], [0, 2, 3]]), None, None, [Material("white", kd=kd)])


def _ortho_top(extent, res, height=5.0):
    return {"type": "orthographic", "location": [0, 0, height], "look_at": [0, 0, 0],
            "up": [0, 1, 0], "ortho_scale": float(extent), "resolution": [res, res]}


# -- (a), (b): Cycles' radiometric conventions ---------------------------------------------

@pytest.mark.parametrize("direction,cos", [((0, 0, 1), 1.0), ((0, 0.6, 0.8), 0.8)])
def test_cycles_sun_on_white_plane_is_E_over_pi(direction, cos):
    E = 3.0
    scene = {"camera": _ortho_top(1.0, 16),
             "lights": [{"type": "sun", "direction": list(direction), "strength": E,
                         "color": [1, 1, 1]}]}
    img = render_polygons(_plane(), scene, spp=4)
    assert np.allclose(img[..., 3], 1.0)
    np.testing.assert_allclose(img[..., :3], E * cos / np.pi, rtol=2e-3)


def test_cycles_point_light_radiance_is_P_over_4pi2_r2_cos():
    """A point light of power P at height d over a white Lambertian plane: Cycles' radiance at
    a plane point at distance r, incidence cosine d/r, is P cos / (4 pi^2 r^2), i.e.
    irradiance P cos / (4 pi r^2) (an isotropic emitter of intensity P / (4 pi) W/sr) times
    the Lambertian 1/pi. No other factor."""
    P, d, extent, res = 1000.0, 2.0, 4.0, 32
    scene = {"camera": _ortho_top(extent, res),
             "lights": [{"type": "point", "location": [0, 0, d], "power": P}]}
    img = render_polygons(_plane(size=6.0), scene, spp=64)
    # pixel-centre positions; average the analytic value over each pixel (4x4 sub-samples)
    px = extent / res
    sub = (np.arange(4) + 0.5) / 4
    c = (-extent / 2 + (np.arange(res)[:, None] + sub[None, :]) * px).ravel()
    x, y = np.meshgrid(c, -c)  # top row first: +y at the top
    r2 = x * x + y * y + d * d
    L = P * (d / np.sqrt(r2)) / (4 * np.pi ** 2 * r2)
    L = L.reshape(res, 4, res, 4).mean(axis=(1, 3))
    got = img[..., 0]
    centre = got[res // 2 - 2: res // 2 + 2, res // 2 - 2: res // 2 + 2].mean()
    assert centre == pytest.approx(L[res // 2 - 2: res // 2 + 2, res // 2 - 2: res // 2 + 2].mean(),
                                   rel=5e-3)
    np.testing.assert_allclose(got, L, rtol=0.02)
