"""scripts/bake.py with the bpy module, as a subprocess: success writes the files and says
where; bad input exits non-zero with one line on stderr."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

pytest.importorskip("bpy")

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = str(ROOT / "scripts" / "bake.py")
TREE = str(ROOT / "sample_blends" / "tree.blend")


def _one_line_error(r):
    assert r.returncode != 0, (r.returncode, r.stdout, r.stderr)
    lines = [l for l in r.stderr.strip().splitlines() if l.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("aniso3dtex: error: ") and "Traceback" not in r.stderr
    return lines[0]


def test_script_bakes_and_previews(run_py, tmp_path):
    out = tmp_path / "out"
    r = run_py(SCRIPT, TREE, "--objects", "tree", "--resolution", "16", "--type", "improved",
               "--points", "24", "--out", str(out), "--preview", "--preview-size", "32", "32",
               "--hotspot", "--occlusion", "14", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    for name in ("tree.vdb", "tree.a3t", "tree_preview.png"):
        path = out / name
        assert path.is_file() and path.stat().st_size > 0, name
        assert str(path) in r.stdout  # says where the files went
    import core.store

    assert core.store.load(out / "tree").n_voxels > 0


def test_script_blender_style_arguments(run_py, tmp_path):
    # `blender --background FILE --python scripts/bake.py -- ARGS`: only what follows `--` is ours
    out = tmp_path / "o"
    r = run_py(SCRIPT, "--ignored-by-us", "--", TREE, "--objects", "tree", "--resolution", "8",
               "--type", "isotropic", "--sheets", "--out", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (out / "tree.vdb").is_file() and (out / "tree.a3t").is_file()
    import core.store

    assert core.store.load(out / "tree").sheets is not None  # --sheets reached the bake


@pytest.mark.parametrize("args, fragment", [
    (["--objects", "no_such_tree"], "no object named 'no_such_tree'"),
    (["--objects", "camera"], "not a mesh"),
    (["--objects", "tree", "--type", "basic", "--points", "3"], "at least 6 directions"),
    (["--objects"], "expected at least one argument"),
    (["--objects", "tree", "--preview", "--occlusion", "3"], "occlusion"),
])
def test_script_errors(run_py, tmp_path, args, fragment):
    r = run_py(SCRIPT, TREE, *args, "--resolution", "8", "--out", str(tmp_path / "o"), cwd=tmp_path)
    line = _one_line_error(r)
    assert fragment in line, line
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_script_unwritable_folder(run_py, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    r = run_py(SCRIPT, TREE, "--objects", "tree", "--resolution", "8", "--out",
               str(blocker / "sub"), cwd=tmp_path)
    assert "cannot write" in _one_line_error(r)


def test_script_missing_blend(run_py, tmp_path):
    r = run_py(SCRIPT, str(tmp_path / "missing.blend"), "--objects", "tree", "--out",
               str(tmp_path), cwd=tmp_path)
    assert "no such .blend" in _one_line_error(r)


def _error_baking_one_object(run_py, tmp_path, name, data):
    """The script's one-line error for a .blend holding only the object ``name`` (``data``:
    a function returning its datablock, or None for an empty)."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.scene.collection.objects.link(bpy.data.objects.new(name, data and data(bpy)))
    blend = tmp_path / f"{name}.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    r = run_py(SCRIPT, str(blend), "--objects", name, "--out", str(tmp_path / "o"), cwd=tmp_path)
    return _one_line_error(r)


def test_script_names_an_empty_that_instances_nothing(run_py, tmp_path):
    line = _error_baking_one_object(run_py, tmp_path, "marker", None)
    assert "object 'marker' is an empty that instances nothing, not a mesh" in line, line


def test_script_says_an_empty_point_cloud_renders_no_faces(run_py, tmp_path):
    line = _error_baking_one_object(run_py, tmp_path, "Points", lambda bpy: bpy.data.pointclouds.new("p"))
    assert "nothing to bake: Points renders no faces" in line, line
