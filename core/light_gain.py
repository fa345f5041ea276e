"""The Directional Volume's light gain: per voxel and per light direction, how much more of a
sun's light the bake's default (correlated) model lets reach the voxel's facets than the
independent scatterers of a Cycles volume do, so that the Volume object scatters the light
the preview shows while Cycles' shadow rays stay exact.

Why. A Cycles volume's shadow rays see only its extinction: a cloud of independent
scatterers, the method's plain model. The default model (core.correlation, docs/method.md
section 6.0) lights a voxel's facets through omega(L) rho(L) on the light walk, their own
front-most share (a facet is never shadowed by its own sheet) and the depth its eye path
shares with the light path (the hot spot): on decorativePlant those terms are +24 points of
luminance. No extinction can hold the last two, which tie the light path to the facet being
shaded; a weight on the scattering can.

What is stored. For each of the 14 directions d_k of core.directions (the axes and the cube
diagonals), ``g_k = ln(T_corr e^H / T_plain)``: T_plain the plain model's transmittance from
the voxel's centre toward a sun along d_k (what Cycles' shadow rays see, up to the SGGX fit),
T_corr and H the correlated model's (core.render.shared_light_depth), H for eyes at
``HOTSPOT_ANGLE`` from the light (averaged over ``AZIMUTHS`` of them). The OSL shader
interpolates ln gain over the directions facing the sun (weights max(0, L . d_k)^INTERP_M,
normalised) and multiplies the scattering of camera rays by exp of it. Fourteen float grids
``light_00`` .. ``light_13`` in the derived ``PREFIX.directional.vdb``.

What is approximated (docs/fidelity.md): the hot-spot depth is that of an eye 45 degrees off
the sun, not the actual eye's, and it is not capped by the eye path's depth (the preview's
min(H, tau_eye)), which the shader cannot know; the light between the 14 directions is
interpolated. A bake without correlation data (the plain model) gets zero gains: its preview
is independent scatterers too.
"""
from __future__ import annotations

import copy

import numpy as np

from .directions import direction_set
from .scene import Light

#: The light directions (core.directions' 14-set: 6 axes, 8 diagonals).
N_DIRECTIONS = 14
#: The grids' names, in the order of ``directions()``.
GRIDS = tuple(f"light_{k:02d}" for k in range(N_DIRECTIONS))
#: Interpolation exponent over the directions facing the sun (core.correlation's INTERP_M,
#: measured for the 14-set).
INTERP_M = 6.0
#: Angle (degrees) between the eye and the sun at which the hot-spot depth is taken.
HOTSPOT_ANGLE = 45.0
#: Eyes around each light direction at HOTSPOT_ANGLE whose hot-spot depths are averaged.
AZIMUTHS = 2
#: |ln gain| stored at most: past the walk's OPAQUE_TAU both transmittances are ~0.
MAX_LOG_GAIN = 12.0


def directions() -> np.ndarray:
    return direction_set(N_DIRECTIONS)


def _eyes(d: np.ndarray) -> list:
    """Unit eye directions at HOTSPOT_ANGLE from ``d``, AZIMUTHS of them evenly around it."""
    a = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(d, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    t = np.radians(HOTSPOT_ANGLE)
    return [np.cos(t) * d + np.sin(t) * (np.cos(p) * e1 + np.sin(p) * e2)
            for p in 2.0 * np.pi * np.arange(AZIMUTHS) / AZIMUTHS]


def log_gains(texture) -> np.ndarray:
    """(V, 14) float64 ln gain of each voxel toward each direction (zeros for a texture
    without correlation data)."""
    from . import render  # the light walk (render imports nothing from here)

    V = int(texture.n_voxels)
    out = np.zeros((V, N_DIRECTIONS))
    corr = getattr(texture, "correlation", None)
    if corr is None or V == 0:
        return out
    frame = render._Frame(texture)
    plain = copy.copy(texture)
    plain.correlation = None
    for k, d in enumerate(directions()):
        sun = Light("sun", direction=tuple(d), strength=1.0)
        tau0 = -np.log(np.maximum(render.light_transmittance(plain, sun, 1.0, frame), 1e-300))
        g = np.zeros(V)
        for eye in _eyes(d):
            view = np.broadcast_to(eye, (V, 3)).copy()
            sigma_eye = texture.density_at(view) * corr.interpolate(view)
            T, H = render.shared_light_depth(texture, sun, view, sigma_eye, 1.0, frame)
            g += np.log(np.maximum(T, 1e-300)) + H
        out[:, k] = g / AZIMUTHS + tau0
    return np.clip(out, -MAX_LOG_GAIN, MAX_LOG_GAIN)


def light_grids(texture) -> dict:
    """{name: (V,) float32} for ``GRIDS``."""
    g = log_gains(texture).astype(np.float32)
    return {name: np.ascontiguousarray(g[:, k]) for k, name in enumerate(GRIDS)}


def interpolate(log_gain: np.ndarray, light) -> np.ndarray:
    """(V,) ln gain toward the unit direction ``light`` (3,), as the shader interpolates it."""
    c = np.maximum(directions() @ np.asarray(light, dtype=np.float64), 0.0)
    w = c ** INTERP_M
    return log_gain @ (w / w.sum())
