"""scene.json: the camera, the lights and the world colour a render uses.

Parsing validates every field and reports a bad one as ``InputError`` with one line that
names it (``scene.json: lights[1].power: must be a finite number``). docs/format.md#scenejson
documents the format; in short::

    {"camera": {"type": "perspective", "location": [x, y, z], "look_at": [x, y, z],
                "up": [0, 0, 1], "fov_y_deg": 40.0, "resolution": [W, H]},
     "lights": [{"type": "sun", "direction": [dx, dy, dz], "strength": 3.0, "color": [1, 1, 1]},
                {"type": "point", "location": [x, y, z], "power": 1000.0, "color": [1, 1, 1]}],
     "world": [0, 0, 0]}

Conventions (Blender's, with sensor fit *Vertical*):

* ``fov_y_deg`` is the full vertical angle of view; the horizontal one follows from W / H.
* ``"type": "orthographic"`` takes ``ortho_scale`` instead: the image *height* spans
  ``ortho_scale`` world units (Blender's AUTO fit spans the larger dimension; set the Blender
  camera's sensor fit to Vertical to match). Orthographic rays start on the camera's plane
  and go forward: geometry behind that plane is not seen (Blender's clip start ~ 0).
* ``direction`` of a sun points from the scene toward the sun; a sun of strength E lights a
  surface facing it with irradiance E [W/m^2].
* A point light of power P [W] has radiant intensity ``P * POINT_INTENSITY_PER_WATT``
  = P / (4 pi) [W/sr]: irradiance P / (4 pi d^2) at distance d on a surface facing it
  (:func:`point_irradiance`, the one place the constant is used). Source: Cycles,
  ``intern/cycles/scene/light.cpp``: a point light's ``eval_fac = invarea * M_1_PI_F`` with
  ``invarea = 1 / area`` and ``Light::area()`` = 4 pi r^2 for a sphere of radius r (4 when
  r = 0), so a sphere of radius r has radiance P / (pi 4 pi r^2) and intensity P / (4 pi);
  ``intern/cycles/blender/light.cpp`` sets strength = colour x energy x 2^exposure. (Far from
  the light; Blender 4+'s "soft falloff" changes only distances comparable to the radius.)
* Image rows are top first; the camera's ``up`` is projected to be perpendicular to the view.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .files import read_text
from .tolerances import MAX_COORDINATE

#: Radiant intensity [W/sr] of a point light per watt of power (Cycles: 1 / (4 pi)).
POINT_INTENSITY_PER_WATT = 1.0 / (4.0 * math.pi)

#: Largest image side accepted (guards against typos such as 1e9; what a render of it would
#: need is core.budget's to refuse).
MAX_RESOLUTION = 1 << 15
#: Largest magnitude of a scene number: the renderer works in float32 (max ~3.4e38), and
#: products of a strength and a position must stay finite there.
MAX_SCENE_NUMBER = MAX_COORDINATE
#: Largest scene.json read (a scene is a few hundred bytes; lights are few).
MAX_SCENE_BYTES = 16 * 2**20

CAMERA_TYPES = ("perspective", "orthographic")
LIGHT_TYPES = ("sun", "point")


def point_irradiance(power, distance_sq):
    """Irradiance [W/m^2] at squared distance ``distance_sq`` from a point light of ``power``."""
    return power * POINT_INTENSITY_PER_WATT / distance_sq


# -- validation helpers ---------------------------------------------------------------------

def _bad(where: str, message: str) -> InputError:
    return InputError(f"scene.json: {where}: {message}")


def _get(d: dict, key: str, where: str, default=...):
    if not isinstance(d, dict):
        raise _bad(where, "must be an object")
    if key not in d:
        if default is ...:
            raise _bad(f"{where}.{key}" if where else key, "missing")
        return default
    return d[key]


def _number(value, where: str, positive=False, nonneg=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _bad(where, f"must be a finite number, got {value!r}")
    try:
        value = float(value)  # (an integer literal beyond float range overflows here)
    except OverflowError:
        value = math.inf
    if not abs(value) <= MAX_SCENE_NUMBER:
        raise _bad(where, f"must be a finite number of magnitude at most {MAX_SCENE_NUMBER:g}, "
                          f"got {value:.3g}")
    if positive and not value > 0:
        raise _bad(where, f"must be > 0, got {value!r}")
    if nonneg and value < 0:
        raise _bad(where, f"must be >= 0, got {value!r}")
    return value


def _vec3(value, where: str, nonneg=False) -> tuple:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise _bad(where, f"must be a list of 3 numbers, got {value!r}")
    return tuple(_number(v, f"{where}[{i}]", nonneg=nonneg) for i, v in enumerate(value))


def _unit(value, where: str) -> tuple:
    v = np.asarray(_vec3(value, where))
    n = float(np.linalg.norm(v))
    if not n > 1e-12:
        raise _bad(where, "must be a non-zero vector")
    return tuple(float(x) for x in v / n)


def _check_keys(d: dict, allowed: set, where: str) -> None:
    extra = sorted(set(d) - allowed)
    if extra:
        raise _bad(f"{where}.{extra[0]}" if where else extra[0], "unknown field")


# -- camera ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Camera:
    type: str
    location: tuple
    look_at: tuple
    resolution: tuple  # (W, H)
    up: tuple = (0.0, 0.0, 1.0)
    fov_y_deg: float | None = None  # perspective
    ortho_scale: float | None = None  # orthographic

    @property
    def width(self) -> int:
        return int(self.resolution[0])

    @property
    def height(self) -> int:
        return int(self.resolution[1])

    def frame(self) -> tuple:
        """(forward, right, up) unit vectors of the camera, world space."""
        f = np.subtract(self.look_at, self.location).astype(np.float64)
        f /= np.linalg.norm(f)
        r = np.cross(f, np.asarray(self.up, dtype=np.float64))
        r /= np.linalg.norm(r)
        u = np.cross(r, f)
        return f, r, u

    def image_plane(self, x, y) -> tuple:
        """Rays through image positions ``x``, ``y`` (pixels, (N,) arrays, x right, y down,
        0..W and 0..H): (origins (N, 3), unit directions (N, 3)) float64."""
        f, r, u = self.frame()
        H, W = self.height, self.width
        sx = (2.0 * np.asarray(x, dtype=np.float64) / W - 1.0) * (W / H)
        sy = 1.0 - 2.0 * np.asarray(y, dtype=np.float64) / H
        loc = np.asarray(self.location, dtype=np.float64)
        if self.type == "perspective":
            t = math.tan(math.radians(self.fov_y_deg) / 2.0)
            d = f + (sx * t)[:, None] * r + (sy * t)[:, None] * u
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            return np.broadcast_to(loc, d.shape).copy(), d
        half = 0.5 * self.ortho_scale
        o = loc + (sx * half)[:, None] * r + (sy * half)[:, None] * u
        return o, np.broadcast_to(f, o.shape).copy()

    def view_dirs(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) unit directions from ``points`` toward the eye (−forward when orthographic)."""
        if self.type == "orthographic":
            f, _, _ = self.frame()
            return np.broadcast_to(-f, points.shape).copy()
        v = np.asarray(self.location, dtype=np.float64) - points
        n = np.linalg.norm(v, axis=1, keepdims=True)
        return v / np.where(n > 0, n, 1.0)

    def to_dict(self) -> dict:
        d = {"type": self.type, "location": list(self.location), "look_at": list(self.look_at),
             "up": list(self.up), "resolution": list(self.resolution)}
        if self.type == "perspective":
            d["fov_y_deg"] = self.fov_y_deg
        else:
            d["ortho_scale"] = self.ortho_scale
        return d

    @classmethod
    def from_dict(cls, d, where="camera") -> "Camera":
        kind = _get(d, "type", where)
        if kind not in CAMERA_TYPES:
            raise _bad(f"{where}.type", f"unknown camera type {kind!r}; choose {' or '.join(CAMERA_TYPES)}")
        common = {"type", "location", "look_at", "up", "resolution"}
        _check_keys(d, common | ({"fov_y_deg"} if kind == "perspective" else {"ortho_scale"}), where)
        loc = _vec3(_get(d, "location", where), f"{where}.location")
        look = _vec3(_get(d, "look_at", where), f"{where}.look_at")
        if np.linalg.norm(np.subtract(look, loc)) <= 1e-12:
            raise _bad(f"{where}.look_at", "must differ from location")
        up = _unit(_get(d, "up", where, [0.0, 0.0, 1.0]), f"{where}.up")
        res = _get(d, "resolution", where)
        if not isinstance(res, (list, tuple)) or len(res) != 2:
            raise _bad(f"{where}.resolution", f"must be [W, H], got {res!r}")
        for i, v in enumerate(res):
            integral = (isinstance(v, (int, float)) and not isinstance(v, bool)
                        and math.isfinite(v) and v == int(v))
            if not integral:
                raise _bad(f"{where}.resolution[{i}]", f"must be an integer, got {v!r}")
            if not 1 <= v <= MAX_RESOLUTION:
                raise _bad(f"{where}.resolution[{i}]", f"must be in 1..{MAX_RESOLUTION}, got {v!r}")
        res = (int(res[0]), int(res[1]))
        fwd = np.subtract(look, loc) / np.linalg.norm(np.subtract(look, loc))
        if np.linalg.norm(np.cross(fwd, up)) < 1e-6:
            raise _bad(f"{where}.up", "must not be parallel to the view direction")
        if kind == "perspective":
            fov = _number(_get(d, "fov_y_deg", where), f"{where}.fov_y_deg")
            if not 0 < fov < 180:
                raise _bad(f"{where}.fov_y_deg", f"must be in (0, 180), got {fov!r}")
            return cls(kind, loc, look, res, up, fov_y_deg=fov)
        scale = _number(_get(d, "ortho_scale", where), f"{where}.ortho_scale", positive=True)
        return cls(kind, loc, look, res, up, ortho_scale=scale)


# -- lights ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Light:
    type: str
    color: tuple = (1.0, 1.0, 1.0)
    direction: tuple | None = None  # sun: unit, toward the sun
    strength: float | None = None  # sun: irradiance [W/m^2]
    location: tuple | None = None  # point
    power: float | None = None  # point [W]

    def toward(self, points: np.ndarray) -> tuple:
        """(unit directions (N, 3) from ``points`` toward the light, distances (N,) or None)."""
        if self.type == "sun":
            return np.broadcast_to(np.asarray(self.direction), points.shape).copy(), None
        v = np.asarray(self.location, dtype=np.float64) - points
        dist = np.linalg.norm(v, axis=1)
        return v / np.where(dist > 0, dist, 1.0)[:, None], dist

    def irradiance(self, distance) -> np.ndarray:
        """RGB irradiance (N, 3) (or (3,) for a sun) before attenuation."""
        c = np.asarray(self.color, dtype=np.float64)
        if self.type == "sun":
            return self.strength * c
        d2 = np.maximum(np.asarray(distance, dtype=np.float64) ** 2, 1e-12)
        return point_irradiance(self.power, d2)[:, None] * c

    def to_dict(self) -> dict:
        if self.type == "sun":
            return {"type": "sun", "direction": list(self.direction), "strength": self.strength,
                    "color": list(self.color)}
        return {"type": "point", "location": list(self.location), "power": self.power,
                "color": list(self.color)}

    @classmethod
    def from_dict(cls, d, where) -> "Light":
        kind = _get(d, "type", where)
        if kind not in LIGHT_TYPES:
            raise _bad(f"{where}.type", f"unknown light type {kind!r}; choose {' or '.join(LIGHT_TYPES)}")
        color = _vec3(_get(d, "color", where, [1.0, 1.0, 1.0]), f"{where}.color", nonneg=True)
        if kind == "sun":
            _check_keys(d, {"type", "direction", "strength", "color"}, where)
            return cls("sun", color, direction=_unit(_get(d, "direction", where), f"{where}.direction"),
                       strength=_number(_get(d, "strength", where), f"{where}.strength", nonneg=True))
        _check_keys(d, {"type", "location", "power", "color"}, where)
        return cls("point", color, location=_vec3(_get(d, "location", where), f"{where}.location"),
                   power=_number(_get(d, "power", where), f"{where}.power", nonneg=True))


# -- scene -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Scene:
    camera: Camera
    lights: tuple = ()
    world: tuple = (0.0, 0.0, 0.0)
    source: str = field(default="scene.json", compare=False)

    @property
    def resolution(self) -> tuple:
        return self.camera.resolution

    def to_dict(self) -> dict:
        return {"camera": self.camera.to_dict(), "lights": [l.to_dict() for l in self.lights],
                "world": list(self.world)}

    @classmethod
    def from_dict(cls, d: dict) -> "Scene":
        if not isinstance(d, dict):
            raise InputError("scene.json: must be a JSON object")
        _check_keys(d, {"camera", "lights", "world"}, "")
        camera = Camera.from_dict(_get(d, "camera", ""))
        lights = _get(d, "lights", "")
        if not isinstance(lights, list):
            raise _bad("lights", "must be a list")
        lights = tuple(Light.from_dict(l, f"lights[{i}]") for i, l in enumerate(lights))
        world = _vec3(_get(d, "world", "", [0.0, 0.0, 0.0]), "world", nonneg=True)
        return cls(camera, lights, world)


def load_scene(source) -> Scene:
    """A :class:`Scene` from a path to a JSON file, a dict, or a Scene (returned as is)."""
    if isinstance(source, Scene):
        return source
    if isinstance(source, dict):
        return Scene.from_dict(source)
    path = os.fspath(source)
    text = read_text(path, "scene file", limit=MAX_SCENE_BYTES)  # regular file, UTF-8
    try:
        data = json.loads(text, parse_constant=lambda c: float(c))
    except json.JSONDecodeError as exc:
        raise InputError(f"{os.path.basename(path)}: not valid JSON: {exc.msg} at line {exc.lineno}") from None
    except RecursionError:
        raise InputError(f"{os.path.basename(path)}: not a scene: JSON nested too deeply") from None
    try:
        return Scene.from_dict(data)
    except InputError as exc:
        msg = str(exc)
        name = os.path.basename(path)
        raise InputError(name + msg[len("scene.json"):] if msg.startswith("scene.json") else msg) from None
