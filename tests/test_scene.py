"""scene.json parsing: conventions, round trip, and one clear InputError per bad field."""
from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from core.errors import InputError
from core.scene import POINT_INTENSITY_PER_WATT, load_scene, point_irradiance

BASE = {
    "camera": {"type": "perspective", "location": [0, -5, 1], "look_at": [0, 0, 1],
               "up": [0, 0, 1], "fov_y_deg": 40.0, "resolution": [8, 6]},
    "lights": [{"type": "sun", "direction": [0, 0, 2], "strength": 3.0, "color": [1, 1, 1]},
               {"type": "point", "location": [0, 0, 5], "power": 1000.0}],
    "world": [0, 0, 0],
}


def with_(path, value, base=BASE):
    d = copy.deepcopy(base)
    node = d
    for key in path[:-1]:
        node = node[key]
    if value is ...:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


def test_round_trip_and_file(tmp_path):
    s = load_scene(BASE)
    assert s.lights[0].direction == (0.0, 0.0, 1.0)  # normalised
    assert s.lights[1].color == (1.0, 1.0, 1.0)  # default
    again = load_scene(s.to_dict())
    assert again == s
    p = tmp_path / "scene.json"
    p.write_text(json.dumps(BASE))
    assert load_scene(p) == s
    assert load_scene(str(p)) == s


def test_perspective_conventions():
    cam = load_scene(BASE).camera
    W, H = cam.width, cam.height
    # the pixel-centre rays at the image's top/bottom edges span fov_y (edges of the frame)
    _, d = cam.image_plane(np.array([W / 2, W / 2]), np.array([0.0, float(H)]))
    ang = math.degrees(math.acos(float(np.dot(d[0], d[1]))))
    assert ang == pytest.approx(40.0, abs=1e-9)
    assert d[0][2] > 0 > d[1][2]  # top row looks up
    _, d = cam.image_plane(np.array([0.0]), np.array([H / 2]))
    assert d[0][0] < 0  # left column looks left (camera looks along +Y, right is +X)


def test_orthographic_spans_height():
    d = with_(["camera"], {"type": "orthographic", "location": [0, 0, 5], "look_at": [0, 0, 0],
                           "up": [0, 1, 0], "ortho_scale": 2.0, "resolution": [40, 20]})
    cam = load_scene(d).camera
    o, dirs = cam.image_plane(np.array([20.0, 20.0, 0.0]), np.array([0.0, 20.0, 10.0]))
    assert o[0][1] == pytest.approx(1.0) and o[1][1] == pytest.approx(-1.0)  # height = 2
    assert o[2][0] == pytest.approx(-2.0)  # width = 2 * 40/20
    assert np.allclose(dirs, [0, 0, -1])


def test_point_light_convention():
    assert POINT_INTENSITY_PER_WATT == pytest.approx(1 / (4 * math.pi))
    light = load_scene(BASE).lights[1]
    E = light.irradiance(np.array([2.0]))
    assert E[0] == pytest.approx([1000 / (4 * math.pi * 4)] * 3)
    assert point_irradiance(1000.0, 4.0) == pytest.approx(E[0][0])


@pytest.mark.parametrize("path,value,field", [
    (["camera", "resolution"], [0, 6], "camera.resolution[0]"),
    (["camera", "resolution"], [8, -1], "camera.resolution[1]"),
    (["camera", "resolution"], [8.5, 6], "camera.resolution[0]"),
    (["camera", "resolution"], [8], "camera.resolution"),
    (["camera", "location"], [0, float("nan"), 1], "camera.location[1]"),
    (["camera", "fov_y_deg"], float("nan"), "camera.fov_y_deg"),
    (["camera", "fov_y_deg"], 180, "camera.fov_y_deg"),
    (["camera", "fov_y_deg"], ..., "camera.fov_y_deg"),
    (["camera", "type"], "fisheye", "camera.type"),
    (["camera", "look_at"], [0, -5, 1], "camera.look_at"),
    (["camera", "up"], [0, 1, 0], "camera.up"),
    (["camera"], ..., "camera"),
    (["lights", 1, "power"], float("inf"), "lights[1].power"),
    (["lights", 1, "power"], "10", "lights[1].power"),
    (["lights", 1, "power"], ..., "lights[1].power"),
    (["lights", 1, "type"], "area", "lights[1].type"),
    (["lights", 0, "direction"], [0, 0, 0], "lights[0].direction"),
    (["lights", 0, "strength"], -1, "lights[0].strength"),
    (["lights", 0, "color"], [1, float("nan"), 1], "lights[0].color[1]"),
    (["lights", 0, "bogus"], 1, "lights[0].bogus"),
    (["world"], [0, 0], "world"),
    (["lights"], {}, "lights"),
])
def test_bad_fields_name_the_field(path, value, field):
    with pytest.raises(InputError) as info:
        load_scene(with_(path, value))
    msg = str(info.value)
    assert msg.startswith(f"scene.json: {field}:"), msg
    assert "\n" not in msg


def test_bad_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_scene(tmp_path / "missing.json")
    p = tmp_path / "broken.json"
    p.write_text("{")
    with pytest.raises(InputError, match="not valid JSON"):
        load_scene(p)
    p = tmp_path / "nan.json"
    p.write_text(json.dumps(with_(["world"], [0, 0, float("nan")])))  # NaN literal in the file
    with pytest.raises(InputError, match=r"nan.json: world\[2\]"):
        load_scene(p)


def test_hostile_files(tmp_path):
    """Not UTF-8, nested too deeply, a FIFO, a folder: one line each, nothing blocks."""
    import os

    cases = {"latin1.json": (b'{"world": "\xe9"}', "not UTF-8"),
             "deep.json": (b"[" * 100_000, "nested too deeply")}
    for name, (data, needle) in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(InputError, match=needle) as ei:
            load_scene(tmp_path / name)
        assert "\n" not in str(ei.value)
    os.mkfifo(tmp_path / "fifo.json")
    with pytest.raises(InputError, match="FIFO"):
        load_scene(tmp_path / "fifo.json")
    with pytest.raises(InputError, match="folder"):
        load_scene(tmp_path)
