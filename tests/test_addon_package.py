"""The built extension zip installs through Blender's extension system, bakes, and leaves
nothing registered after it is disabled and removed (in a subprocess with its own
BLENDER_USER_RESOURCES, set before bpy is imported)."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytest.importorskip("bpy")

ROOT = Path(__file__).resolve().parents[1]
BLENDER_EXT = Path(sys.prefix, "lib", f"python{sys.version_info.major}.{sys.version_info.minor}",
                   "site-packages", "bpy", "5.0", "scripts", "addons_core", "bl_pkg", "cli",
                   "blender_ext.py")

SCRIPT = textwrap.dedent("""
    import os, sys
    zip_path, out = sys.argv[1], sys.argv[2]
    import bpy
    assert not hasattr(bpy.types, "ANISO3DTEX_OT_bake")
    bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                             enable_on_install=True)
    assert hasattr(bpy.types, "ANISO3DTEX_OT_bake"), "not registered after install"
    module = "bl_ext.user_default.aniso3dtex"
    assert module in sys.modules and "core" not in sys.modules
    me = bpy.data.meshes.new("tri")
    me.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)], [], [(0, 1, 2), (0, 1, 3)])
    obj = bpy.data.objects.new("tri", me)
    bpy.context.scene.collection.objects.link(obj)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    s = bpy.context.scene.aniso3dtex
    s.output_folder = out + os.sep
    s.resolution = 4
    assert bpy.ops.aniso3dtex.bake() == {"FINISHED"}
    assert os.path.isfile(os.path.join(out, "tri.vdb")) and os.path.isfile(os.path.join(out, "tri.a3t"))
    bpy.ops.preferences.addon_disable(module=module)
    assert not hasattr(bpy.types, "ANISO3DTEX_OT_bake"), "still registered after disable"
    assert not hasattr(bpy.types.Scene, "aniso3dtex")
    repos = bpy.context.preferences.extensions.repos
    index = next(i for i, r in enumerate(repos) if r.module == "user_default")
    resources = os.path.realpath(os.environ["BLENDER_USER_RESOURCES"])
    assert os.path.realpath(repos[index].directory).startswith(resources), repos[index].directory
    bpy.ops.extensions.package_uninstall(repo_index=index, pkg_id="aniso3dtex")
    assert not os.path.exists(os.path.join(repos[index].directory, "aniso3dtex")), "files left"
    for name in ("ANISO3DTEX_OT_bake", "ANISO3DTEX_OT_preview", "ANISO3DTEX_OT_import_volume",
                 "ANISO3DTEX_PT_main", "Aniso3DTexSettings"):
        assert not hasattr(bpy.types, name), name
    print("OK")
""")


def test_zip_installs_bakes_and_uninstalls(tmp_path):
    if not BLENDER_EXT.is_file():
        pytest.skip(f"Blender's extension tool not found at {BLENDER_EXT}")
    build = tmp_path / "build"
    build.mkdir()
    r = subprocess.run([sys.executable, str(BLENDER_EXT), "build", "--source-dir", str(ROOT),
                        "--output-dir", str(build)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    (zip_path,) = build.glob("aniso3dtex-*.zip")
    resources = tmp_path / "user_resources"
    resources.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(resources))
    env.pop("PYTHONPATH", None)
    r = subprocess.run([sys.executable, "-c", SCRIPT, str(zip_path), str(out)], cwd=tmp_path,
                       env=env, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0 and "OK" in r.stdout, r.stdout + r.stderr


def test_benches_and_tests_load_one_copy_of_the_extension(run_py):
    """A bench's ``addon_module`` first, then the tests' ``load_extension``: one package whose
    core is the top-level core, so a Grid built by ``core`` is the add-on's Grid (two copies
    under one name made the add-on's save refuse it, depending on the test order)."""
    code = textwrap.dedent("""
        import bpy, core.grid
        from bench.cycles_reference import addon_module
        gather = addon_module("gather")
        import sys
        sys.path.insert(0, "tests")
        from conftest import load_extension
        ext = load_extension()
        import importlib
        assert gather.__name__.startswith(ext.__name__ + "."), gather.__name__
        for name in ("core", "core.grid", "core.mesh"):
            mine = importlib.import_module(ext.__name__ + "." + name)
            assert mine is importlib.import_module(name), name
        print("one copy")
    """)
    r = run_py("-c", code, cwd=str(Path(__file__).resolve().parents[1]))
    assert r.returncode == 0, r.stderr[-2000:]
    assert "one copy" in r.stdout
