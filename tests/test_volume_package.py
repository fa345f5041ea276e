"""The extension zip (built with Blender's own tool) carries the directional Volume's OSL
shader, and the shipped copy compiles with Cycles' compiler."""
from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytest.importorskip("bpy")

ROOT = Path(__file__).resolve().parents[1]
BLENDER_EXT = Path(sys.prefix, "lib", f"python{sys.version_info.major}.{sys.version_info.minor}",
                   "site-packages", "bpy", "5.0", "scripts", "addons_core", "bl_pkg", "cli",
                   "blender_ext.py")
SHADER = "aniso3dtex_addon/shaders/aniso_volume.osl"


def test_zip_carries_the_osl_shader(tmp_path):
    if not BLENDER_EXT.is_file():
        pytest.skip(f"Blender's extension tool not found at {BLENDER_EXT}")
    build = tmp_path / "build"
    build.mkdir()  # blender_ext.py does not create it
    r = subprocess.run([sys.executable, str(BLENDER_EXT), "build", "--source-dir", str(ROOT),
                        "--output-dir", str(build)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    (zip_path,) = build.glob("aniso3dtex-*.zip")
    with zipfile.ZipFile(zip_path) as z:
        assert SHADER in z.namelist()
        shipped = z.read(SHADER)
        z.extract(SHADER, tmp_path / "unzipped")
    assert shipped == (ROOT / SHADER).read_bytes()
    # the shipped file compiles with the compiler Cycles uses for script nodes
    import bpy  # noqa: F401
    import _cycles

    oso = tmp_path / "aniso_volume.oso"
    assert _cycles.osl_compile(str(tmp_path / "unzipped" / SHADER), str(oso))
    assert oso.read_text().startswith("OpenShadingLanguage")
