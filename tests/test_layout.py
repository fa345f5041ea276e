"""The repo's shape: core never touches bpy, folders say what they hold, the extension
registers cleanly and builds into a zip that works without the repo, and the CLI speaks in
one-line errors with exit code 2."""
from __future__ import annotations

import ast
import json
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = ("core", "aniso3dtex_addon", "tests", "sample_blends", "bench", "scripts", "docs")
BLENDER_EXT = Path(sys.prefix, "lib", f"python{sys.version_info.major}.{sys.version_info.minor}",
                   "site-packages", "bpy", "5.0", "scripts", "addons_core", "bl_pkg", "cli",
                   "blender_ext.py")


def _imports(path: Path):
    """(module, level) for every import statement in ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, 0
        elif isinstance(node, ast.ImportFrom):
            yield node.module or "", node.level


def _py_files(folder: str):
    return sorted(p for p in (ROOT / folder).rglob("*.py") if "__pycache__" not in p.parts)


# -- (a) core never imports bpy -------------------------------------------------------------

def test_core_imports_no_bpy_at_runtime(run_py):
    code = textwrap.dedent("""
        import importlib, pkgutil, sys
        import core
        import __init__  # the root entry point, as pytest imports it: must stay inert
        names = [m.name for m in pkgutil.walk_packages(core.__path__, "core.")
                 if m.name != "core.__main__"]
        for name in names:
            importlib.import_module(name)
        assert "bpy" not in sys.modules, "bpy was imported by the core"
        print(len(names))
    """)
    r = run_py("-c", code)
    assert r.returncode == 0, r.stderr
    assert int(r.stdout.strip()) >= 5


def test_core_source_has_no_bpy_import():
    offenders = [f"{p.relative_to(ROOT)}: {mod}" for p in _py_files("core")
                 for mod, level in _imports(p)
                 if level == 0 and mod.split(".")[0] in ("bpy", "bmesh", "mathutils", "gpu")]
    assert not offenders, offenders


@pytest.mark.parametrize("folder", ["core", "aniso3dtex_addon"])
def test_package_code_reaches_core_relatively(folder):
    # Installed, the extension is bl_ext.<repo>.aniso3dtex: there is no top-level `core`.
    offenders = [f"{p.relative_to(ROOT)}: {mod}" for p in _py_files(folder)
                 for mod, level in _imports(p)
                 if level == 0 and mod.split(".")[0] in ("core", "aniso3dtex_addon", "aniso3dtex")]
    assert not offenders, offenders


# -- (b) every folder says what it holds -----------------------------------------------------

@pytest.mark.parametrize("folder", FOLDERS)
def test_folder_has_readme(folder):
    readme = ROOT / folder / "README.md"
    assert readme.is_file(), f"{folder}/README.md is missing"
    assert readme.read_text(encoding="utf-8").strip(), f"{folder}/README.md is empty"


# -- (c) the add-on shell registers and unregisters cleanly ------------------------------------

def test_addon_registers_and_unregisters(extension):
    import bpy

    import core

    assert not hasattr(bpy.types, "ANISO3DTEX_PT_main")
    extension.register()
    try:
        addon = sys.modules[extension.__name__ + ".aniso3dtex_addon"]
        assert addon.core is core  # one copy of the core, however a test reaches it
        assert hasattr(bpy.types, "ANISO3DTEX_PT_main")
        panel = bpy.types.ANISO3DTEX_PT_main
        assert (panel.bl_space_type, panel.bl_region_type, panel.bl_category) == \
            ("VIEW_3D", "UI", "Aniso3DTex")
    finally:
        extension.unregister()
    assert not hasattr(bpy.types, "ANISO3DTEX_PT_main")
    extension.register()  # and again: register/unregister is repeatable
    extension.unregister()
    assert not hasattr(bpy.types, "ANISO3DTEX_PT_main")


@pytest.fixture(scope="module")
def extension_zip(tmp_path_factory):
    if not BLENDER_EXT.is_file():
        pytest.skip(f"Blender's extension tool not found at {BLENDER_EXT}")
    import subprocess

    out = tmp_path_factory.mktemp("ext")
    for cmd in (["validate", str(ROOT)], ["build", "--source-dir", str(ROOT), "--output-dir", str(out)]):
        r = subprocess.run([sys.executable, str(BLENDER_EXT), *cmd], capture_output=True, text=True)
        assert r.returncode == 0, r.stdout + r.stderr
    (zip_path,) = out.glob("aniso3dtex-*.zip")
    return zip_path


def test_extension_zip_contents(extension_zip):
    names = set(zipfile.ZipFile(extension_zip).namelist())
    for needed in ("__init__.py", "blender_manifest.toml", "core/__init__.py", "core/grid.py",
                   "aniso3dtex_addon/__init__.py"):
        assert needed in names, f"{needed} missing from the extension zip"
    for name in names:
        top = name.split("/")[0]
        assert top not in ("tests", "bench", "scripts", "docs", "sample_blends", ".ci", ".venv", "out"), name
        assert "__pycache__" not in name and not name.endswith(".blend"), name
        assert top not in ("requirements.txt", "pytest.ini") and not top.startswith(".git"), name


def test_extension_zip_works_without_the_repo(extension_zip, tmp_path, run_py):
    # Unpack under another package name and import it from outside the repo, as Blender does
    # (bl_ext.user_default.aniso3dtex): no top-level `core` may be needed or loaded.
    pkg = tmp_path / "bl_ext_test"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    zipfile.ZipFile(extension_zip).extractall(pkg / "aniso3dtex")
    code = textwrap.dedent("""
        import sys
        import bpy
        import bl_ext_test.aniso3dtex as ext
        ext.register()
        assert hasattr(bpy.types, "ANISO3DTEX_PT_main")
        ext.unregister()
        assert not hasattr(bpy.types, "ANISO3DTEX_PT_main")
        assert "core" not in sys.modules, "the extension imported a top-level core"
        assert "bl_ext_test.aniso3dtex.core" in sys.modules
    """)
    r = run_py("-c", code, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr


# -- (d) the command line ----------------------------------------------------------------------

def _one_line_error(r):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("aniso3dtex: error: "), r.stderr
    assert "Traceback" not in r.stderr


def test_cli_clip_json(cli):
    r = cli("clip", "sample:tree", "--resolution", "10", "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)  # exactly one JSON object, nothing else on stdout
    assert isinstance(summary, dict)
    for key in ("polygons", "dropped_faces", "sub_polygons", "active_voxels", "area_in",
                "area_out", "seconds"):
        assert key in summary, key
    assert summary["polygons"] > 0 and summary["sub_polygons"] >= summary["polygons"] - summary["dropped_faces"]
    assert 0 < summary["active_voxels"] <= 10 ** 3
    assert summary["area_out"] == pytest.approx(summary["area_in"], rel=1e-9)


@pytest.mark.parametrize("resolution", ["0", "-3", "abc", "2.5"])
def test_cli_bad_resolution(cli, resolution):
    _one_line_error(cli("clip", "sample:tree", "--resolution", resolution, "--json"))


def test_cli_missing_file(cli, tmp_path):
    _one_line_error(cli("clip", str(tmp_path / "missing.obj"), "--resolution", "10"))


def test_cli_unknown_sample(cli):
    _one_line_error(cli("clip", "sample:no-such-sample", "--resolution", "10"))


def test_cli_bad_arguments(cli):
    _one_line_error(cli())
    _one_line_error(cli("clip", "sample:tree"))
    _one_line_error(cli("no-such-command"))


def test_cli_sample_roundtrip(cli, tmp_path):
    out = tmp_path / "flakes.obj"
    r = cli("sample", "flakes-random", "--out", str(out), "--polygons", "50", "--seed", "3")
    assert r.returncode == 0, r.stderr
    assert out.is_file() and out.stat().st_size > 0
    r = cli("clip", str(out), "--resolution", "4", "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["polygons"] == 100  # 50 squares, two triangles each
    assert summary["area_out"] == pytest.approx(summary["area_in"], rel=1e-6)
