"""The active camera, sun and point lights and the world colour -> the scene dict of
``core.scene`` (docs/format.md#scenejson).

Camera: ``location`` is the camera's world position, ``look_at`` = location + forward (the
camera looks along its local -Z), ``up`` its local +Y, both in world space. The core takes
the *vertical* angle of view (Blender's sensor fit Vertical); Blender's fit is converted for
the image's aspect W / H (square pixels):

* sensor fit Vertical: tan(fov_y / 2) = sensor_height / (2 lens);
* Horizontal: tan(fov_x / 2) = sensor_width / (2 lens) and tan(fov_y / 2) = tan(fov_x / 2) H / W;
* Auto: the sensor width spans the larger image side (Horizontal when W >= H, else Vertical
  with the sensor width).

An orthographic camera's ``ortho_scale`` spans the fitted side the same way; the core's
``ortho_scale`` is the image height. Lens shift is not supported (a warning).

Lights (visible in renders only): a sun's ``direction`` is its local +Z axis in world space
(Blender suns shine along local -Z, so +Z points toward the sun), ``strength`` = energy
[W/m^2]; a point light's ``power`` = energy [W]; both ``color`` = colour x 2^exposure. Spot
and area lights are skipped with a warning. World: the Background node feeding the World
Output (Color x Strength), else ``world.color``; none -> black.
"""
from __future__ import annotations

import math

import numpy as np


def _vec(v) -> list:
    return [float(x) for x in v]


def camera_dict(cam_obj, resolution: tuple, warnings: list) -> dict:
    """The ``camera`` entry for ``cam_obj`` rendering at ``resolution`` = (W, H)."""
    cam = cam_obj.data
    W, H = int(resolution[0]), int(resolution[1])
    m = np.array(cam_obj.matrix_world, dtype=np.float64)
    rot = m[:3, :3]
    loc = m[:3, 3]
    fwd = rot @ np.array([0.0, 0.0, -1.0])
    up = rot @ np.array([0.0, 1.0, 0.0])
    fwd /= np.linalg.norm(fwd)
    up /= np.linalg.norm(up)
    if cam.shift_x or cam.shift_y:
        warnings.append("camera lens shift is ignored by the preview")
    fit = cam.sensor_fit
    if fit == "AUTO":
        fit, sensor = ("HORIZONTAL" if W >= H else "VERTICAL"), cam.sensor_width
    else:
        sensor = cam.sensor_width if fit == "HORIZONTAL" else cam.sensor_height
    d = {"location": _vec(loc), "look_at": _vec(loc + fwd), "up": _vec(up), "resolution": [W, H]}
    if cam.type == "ORTHO":
        span = float(cam.ortho_scale)
        d.update(type="orthographic", ortho_scale=span * H / W if fit == "HORIZONTAL" else span)
        return d
    if cam.type != "PERSP":
        warnings.append(f"camera type {cam.type} rendered as perspective")
    t = sensor / (2.0 * float(cam.lens))
    if fit == "HORIZONTAL":
        t *= H / W
    d.update(type="perspective", fov_y_deg=math.degrees(2.0 * math.atan(t)))
    return d


def light_dict(obj, warnings: list):
    """The ``lights`` entry of a light object, or None (unsupported type)."""
    light = obj.data
    scale = 2.0 ** float(getattr(light, "exposure", 0.0))
    color = [float(c) * scale for c in light.color]
    m = np.array(obj.matrix_world, dtype=np.float64)
    if light.type == "SUN":
        z = m[:3, :3] @ np.array([0.0, 0.0, 1.0])
        return {"type": "sun", "direction": _vec(z / np.linalg.norm(z)),
                "strength": float(light.energy), "color": color}
    if light.type == "POINT":
        return {"type": "point", "location": _vec(m[:3, 3]), "power": float(light.energy),
                "color": color}
    warnings.append(f"light {obj.name!r}: {light.type.lower()} lights are not supported, skipped")
    return None


def world_color(world, warnings: list) -> list:
    if world is None:
        return [0.0, 0.0, 0.0]
    nt = world.node_tree
    if nt is not None:
        for out in (n for n in nt.nodes if n.type == "OUTPUT_WORLD"):
            surf = out.inputs.get("Surface")
            if surf is None or not surf.is_linked:
                continue
            node = surf.links[0].from_node
            if node.type == "BACKGROUND":
                col, strength = node.inputs["Color"], node.inputs["Strength"]
                if col.is_linked or strength.is_linked:
                    warnings.append("world: textured background approximated by its colour value")
                return [max(float(c), 0.0) * max(float(strength.default_value), 0.0)
                        for c in col.default_value[:3]]
            warnings.append(f"world: {node.bl_idname} not supported, using the world colour")
            break
    return [max(float(c), 0.0) for c in world.color[:3]]


def scene_dict(scene, resolution: tuple) -> tuple:
    """``(scene dict, warnings)`` from ``scene``'s active camera, lights and world.

    Raises core InputError when there is no active camera.
    """
    from ..core.errors import InputError

    warnings: list = []
    cam = scene.camera
    if cam is None or cam.type != "CAMERA":
        raise InputError("the scene has no active camera: add one and make it active (Ctrl Numpad 0)")
    lights = []
    for obj in scene.objects:
        if obj.type != "LIGHT" or obj.hide_render:
            continue
        d = light_dict(obj, warnings)
        if d is not None:
            lights.append(d)
    if not lights:
        warnings.append("no sun or point light in the scene: the preview shows only the world light")
    return {"camera": camera_dict(cam, resolution, warnings), "lights": lights,
            "world": world_color(scene.world, warnings)}, warnings
