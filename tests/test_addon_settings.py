"""The add-on's small things: every property has a tooltip, the memory budget (panel setting
and ``scripts/bake.py --memory-budget``), an undo step for Bake, Last Bake paths relative to
the .blend (moving the project folder keeps the bake usable), and a renamed object's second
bake replacing its first pair of files (and never touching files the add-on did not write)."""
from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy")

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = str(ROOT / "scripts" / "bake.py")
TREE = ROOT / "sample_blends" / "tree.blend"


pytestmark = pytest.mark.usefixtures("factory")  # conftest: registered, empty scene around each


@pytest.fixture
def relative_paths():
    """Set Blender's Relative Paths preference for a test; restore it after."""
    prefs = bpy.context.preferences.filepaths
    before = prefs.use_relative_paths
    yield lambda on: setattr(prefs, "use_relative_paths", on)
    prefs.use_relative_paths = before


def _plane(name="plant"):
    me = bpy.data.meshes.new(name)
    me.from_pydata([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0.5)], [], [(0, 1, 2, 3)])
    me.update()
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _select(obj):
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj


def _bake(out, resolution=6):
    s = bpy.context.scene.aniso3dtex
    s.output_folder = str(out) + os.sep
    s.resolution = resolution
    assert bpy.ops.aniso3dtex.bake() == {"FINISHED"}, s.last_message
    return s


# -- tooltips -------------------------------------------------------------------------------------

def test_every_property_and_operator_has_a_tooltip(addon):
    pkg = sys.modules[addon.package.__name__ + ".aniso3dtex_addon"]
    properties = sys.modules[addon.package.__name__ + ".aniso3dtex_addon.properties"]
    missing, walked = [], 0
    for cls in pkg.classes:
        if issubclass(cls, bpy.types.Panel):
            continue
        rna = cls.bl_rna
        if issubclass(cls, bpy.types.Operator):
            module, name = cls.bl_idname.split(".")
            rna = getattr(getattr(bpy.ops, module), name).get_rna_type()  # its own properties
            walked += 1
            if not rna.description.strip():
                missing.append(cls.__name__)
        for prop in rna.properties:
            if prop.identifier in ("rna_type", "name"):  # Blender's own (PropertyGroup.name)
                continue
            walked += 1
            if not prop.description.strip():
                missing.append(f"{cls.__name__}.{prop.identifier}")
            for item in getattr(prop, "enum_items", ()):
                if not item.description.strip():
                    missing.append(f"{cls.__name__}.{prop.identifier}[{item.identifier}]")
    record = bpy.types.Object.bl_rna.properties[properties.OBJECT_RECORD]
    walked += 1
    if not record.description.strip():
        missing.append(f"Object.{properties.OBJECT_RECORD}")
    assert walked > 25  # the settings were walked, not an empty list
    assert missing == []


# -- memory budget --------------------------------------------------------------------------------

def test_memory_budget_setting_refuses_a_bake(addon, tmp_path):
    obj = _plane()
    _select(obj)
    s = bpy.context.scene.aniso3dtex
    s.output_folder, s.resolution = str(tmp_path) + os.sep, 64
    s.memory_budget = 1e-6  # ~1 kB
    with pytest.raises(RuntimeError, match="over the budget of"):
        bpy.ops.aniso3dtex.bake()
    assert "memory budget" in s.last_message and list(tmp_path.iterdir()) == []
    s.memory_budget = 4.0
    assert bpy.ops.aniso3dtex.bake() == {"FINISHED"}


class _Layout:
    """Records what a panel draws (every sub-layout shares one list of drawn properties)."""

    def __init__(self, drawn):
        self.drawn = drawn

    def prop(self, data, name, **_):
        self.drawn.append(name)

    def column(self, **_):
        return _Layout(self.drawn)

    row = box = column

    def operator(self, *_, **__):
        return None

    def label(self, **_):
        return None


def test_panel_shows_the_memory_budget(addon):
    panel = sys.modules[addon.package.__name__ + ".aniso3dtex_addon.panel"]
    drawn = []
    fake = type("Panel", (), {"layout": _Layout(drawn)})()
    panel.ANISO3DTEX_PT_main.draw(fake, bpy.context)
    assert "memory_budget" in drawn and "output_folder" in drawn


def test_script_memory_budget(run_py, tmp_path):
    r = run_py(SCRIPT, str(TREE), "--objects", "tree", "--resolution", "16", "--memory-budget",
               "0.00001", "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert r.returncode == 2 and "over the budget of 10.5 KiB" in r.stderr, r.stderr
    r = run_py(SCRIPT, str(TREE), "--objects", "tree", "--resolution", "8", "--memory-budget",
               "-1", "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert r.returncode == 2 and "--memory-budget must be a finite number of GiB >= 0" in r.stderr
    r = run_py(SCRIPT, str(TREE), "--objects", "tree", "--resolution", "8", "--memory-budget",
               "8", "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "o" / "tree.vdb").is_file()


# -- undo --------------------------------------------------------------------------------------------

def test_bake_pushes_an_undo_step(addon, tmp_path):
    """Undo right after a bake goes back to the state before it (not further): the bake
    pushed its own step. (Python calls push undo only when asked, like the UI does.)"""
    obj = _plane()
    _select(obj)
    s = bpy.context.scene.aniso3dtex
    s.output_folder, s.resolution = str(tmp_path) + os.sep, 7
    bpy.ops.ed.undo_push(message="resolution 7")
    bpy.context.scene.aniso3dtex.resolution = 6
    assert bpy.ops.aniso3dtex.bake("EXEC_DEFAULT", True) == {"FINISHED"}
    assert bpy.context.scene.aniso3dtex.last_prefix
    bpy.ops.ed.undo()
    s = bpy.context.scene.aniso3dtex  # undo replaced the scene's data
    assert s.resolution == 7 and s.last_prefix == ""
    bpy.ops.ed.redo()
    assert bpy.context.scene.aniso3dtex.last_prefix


# -- relative paths -------------------------------------------------------------------------------------

def test_last_bake_is_relative_and_survives_moving_the_project(addon, tmp_path, relative_paths):
    relative_paths(True)
    project = tmp_path / "project"
    project.mkdir()
    _select(_plane())
    bpy.ops.wm.save_as_mainfile(filepath=str(project / "scene.blend"))
    s = bpy.context.scene.aniso3dtex
    s.output_folder, s.resolution = "//aniso3dtex/", 6
    assert bpy.ops.aniso3dtex.bake() == {"FINISHED"}, s.last_message
    assert s.last_prefix == "//aniso3dtex" + os.sep + "plant" or s.last_prefix == "//aniso3dtex/plant"
    assert (project / "aniso3dtex" / "plant.vdb").is_file()
    bpy.ops.wm.save_mainfile()
    moved = tmp_path / "moved"
    shutil.copytree(project, moved)
    shutil.rmtree(project)
    bpy.ops.wm.open_mainfile(filepath=str(moved / "scene.blend"))
    s = bpy.context.scene.aniso3dtex
    assert s.last_prefix.startswith("//")
    assert bpy.ops.aniso3dtex.import_volume() == {"FINISHED"}, s.last_message
    assert str(moved) in s.last_message  # the moved files were found


def test_last_bake_is_absolute_when_the_preference_is_off(addon, tmp_path, relative_paths):
    relative_paths(False)
    _select(_plane())
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "scene.blend"))
    s = _bake("//out")
    assert s.last_prefix == str(tmp_path / "out" / "plant")


def test_unsaved_blend_stores_absolute_paths(addon, tmp_path, relative_paths):
    relative_paths(True)
    _select(_plane())
    s = _bake(tmp_path)
    assert s.last_prefix == str(tmp_path / "plant")


# -- renaming and baking again --------------------------------------------------------------------------

def _pair(folder, name):
    return [folder / f"{name}.vdb", folder / f"{name}.a3t"]


def test_renamed_object_replaces_its_previous_files(addon, tmp_path):
    obj = _plane("plant")
    _select(obj)
    _bake(tmp_path)
    assert all(p.is_file() for p in _pair(tmp_path, "plant"))
    obj.name = "shrub"
    s = _bake(tmp_path)
    assert all(p.is_file() for p in _pair(tmp_path, "shrub"))
    assert not any(p.exists() for p in _pair(tmp_path, "plant"))
    assert s.last_object == obj
    # baking under the same name again removes nothing
    _bake(tmp_path)
    assert all(p.is_file() for p in _pair(tmp_path, "shrub"))


def test_renamed_object_takes_its_directional_volume_file_along(addon, tmp_path):
    obj = _plane("plant")
    _select(obj)
    s = _bake(tmp_path)
    s.volume_material = "DIRECTIONAL"
    assert bpy.ops.aniso3dtex.import_volume() == {"FINISHED"}, s.last_message
    derived = tmp_path / "plant.directional.vdb"
    assert derived.is_file() and "plant.directional.vdb" in s.last_message
    vol = next(o for o in bpy.data.objects if o.type == "VOLUME")
    data = vol.data
    bpy.data.objects.remove(vol, do_unlink=True)
    bpy.data.volumes.remove(data)  # nothing shows the files any more
    bpy.context.view_layer.update()
    _select(obj)
    _bake(tmp_path)  # baking again under the same name rewrites the derived file
    assert derived.is_file()
    obj.name = "shrub"
    _bake(tmp_path)
    assert not any(p.exists() for p in _pair(tmp_path, "plant") + [derived])
    assert all(p.is_file() for p in _pair(tmp_path, "shrub"))


def test_baking_again_keeps_the_directional_volume_current(addon, tmp_path):
    """A Directional Volume shows PREFIX.directional.vdb, derived from the bake: baking again
    (another resolution) rewrites it from the new texture, so the Volume never shows the
    previous bake's grids (same pair id and voxels as the new pair)."""
    from core import sidecar, vdb

    obj = _plane("plant")
    _select(obj)
    s = _bake(tmp_path, resolution=6)
    s.volume_material = "DIRECTIONAL"
    assert bpy.ops.aniso3dtex.import_volume() == {"FINISHED"}, s.last_message
    derived = tmp_path / "plant.directional.vdb"
    before = vdb.read_vdb_metadata(str(derived))
    _select(obj)
    _bake(tmp_path, resolution=12)
    header = sidecar.read_declared(str(tmp_path / "plant.a3t"))[0]
    after = vdb.read_vdb_metadata(str(derived))
    assert after["pair_id"] == header["pair_id"] != before["pair_id"]
    # the new texture's voxels, each as k^3 smaller ones for Cycles (core.directional_vdb)
    k = after["metadata"]["cycles_reconstruction"]["supersample"]
    assert after["h"] * k == pytest.approx(vdb.read_vdb_metadata(str(tmp_path / "plant.vdb"))["h"])
    assert after["active_voxels"] > header["active_voxels"] * k ** 3
    assert after["active_voxels"] != before["active_voxels"]


def test_a_rewritten_directional_file_does_not_pass_for_the_bakes_vdb(addon, tmp_path):
    """Baking again rewrites PREFIX.directional.vdb too (it also ends in .vdb): the Last Bake's
    .vdb size, in the panel and the message, stays PREFIX.vdb's own."""
    obj = _plane("plant")
    _select(obj)
    s = _bake(tmp_path)
    s.volume_material = "DIRECTIONAL"
    assert bpy.ops.aniso3dtex.import_volume() == {"FINISHED"}, s.last_message
    _select(obj)
    _bake(tmp_path)
    vdb_size = os.path.getsize(tmp_path / "plant.vdb")
    assert vdb_size != os.path.getsize(tmp_path / "plant.directional.vdb")
    assert s.last_vdb_bytes == vdb_size
    assert s.last_a3t_bytes == os.path.getsize(tmp_path / "plant.a3t")


def test_files_changed_since_are_kept(addon, tmp_path):
    obj = _plane("plant")
    _select(obj)
    _bake(tmp_path)
    (tmp_path / "plant.a3t").write_bytes(b"somebody else's file")  # not what the add-on wrote
    obj.name = "shrub"
    _bake(tmp_path)
    assert all(p.is_file() for p in _pair(tmp_path, "plant"))  # the pair stays together


def test_a_copy_or_another_folder_never_removes_files(addon, tmp_path):
    obj = _plane("plant")
    _select(obj)
    _bake(tmp_path)
    copy = obj.copy()  # a duplicate carries the record, the original keeps its name
    copy.name = "plant_copy"
    bpy.context.scene.collection.objects.link(copy)
    _select(copy)
    _bake(tmp_path)
    assert all(p.is_file() for p in _pair(tmp_path, "plant") + _pair(tmp_path, "plant_copy"))
    obj.name = "renamed"
    _select(obj)
    _bake(tmp_path / "elsewhere")  # a deliberate copy in another folder
    assert all(p.is_file() for p in _pair(tmp_path, "plant"))


def test_another_object_baked_under_the_old_name_keeps_its_files(addon, tmp_path):
    first = _plane("plant")
    _select(first)
    _bake(tmp_path)
    first.name = "shrub"
    second = _plane("plant")  # takes the free name and bakes over plant.*
    _select(second)
    _bake(tmp_path)
    second.name = "plant_b"  # so the first's recorded name is free again
    _select(first)
    _bake(tmp_path)
    # plant.* were rewritten by the second object: not the first's to remove
    assert all(p.is_file() for p in _pair(tmp_path, "plant"))


def test_files_a_volume_object_still_shows_are_kept(addon, tmp_path):
    obj = _plane("plant")
    _select(obj)
    _bake(tmp_path)
    assert bpy.ops.aniso3dtex.import_volume() == {"FINISHED"}
    obj.name = "shrub"
    _bake(tmp_path)
    # the Volume object still renders plant.vdb: removing it would blank the render
    assert all(p.is_file() for p in _pair(tmp_path, "plant") + _pair(tmp_path, "shrub"))


def test_a_save_as_copy_never_removes_the_originals_files(addon, tmp_path):
    obj = _plane("plant")
    _select(obj)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "a.blend"))
    _bake(tmp_path / "out")
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "a.blend"))
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "b.blend"))  # a.blend still uses plant.*
    obj = bpy.data.objects["plant"]
    obj.name = "shrub"
    _select(obj)
    _bake(tmp_path / "out")
    assert all(p.is_file() for p in _pair(tmp_path / "out", "plant"))
    # in the .blend that wrote them, a rename still replaces them
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "a.blend"))
    obj = bpy.data.objects["plant"]
    obj.name = "oak"
    _select(obj)
    _bake(tmp_path / "out")
    assert not any(p.exists() for p in _pair(tmp_path / "out", "plant"))


def test_a_forged_record_names_only_the_old_pair(addon, tmp_path):
    """Only PREFIX.vdb / PREFIX.a3t of the recorded prefix can go, whatever the record lists."""
    import json

    operators = addon["operators"]
    obj = _plane("plant")
    _select(obj)
    _bake(tmp_path)
    other = tmp_path / "notes.txt"
    other.write_text("mine")
    record = json.loads(obj.aniso3dtex_last_bake)
    record["files"][str(other)] = operators._fingerprint(str(other))
    obj.aniso3dtex_last_bake = json.dumps(record)
    obj.name = "shrub"
    _bake(tmp_path)
    assert other.read_text() == "mine"


def test_files_another_scenes_last_bake_uses_are_kept(addon, tmp_path):
    obj = _plane("plant")
    _select(obj)
    _bake(tmp_path)  # the first scene's Last Bake: plant
    first = bpy.context.scene
    second = bpy.data.scenes.new("second")
    second.collection.objects.link(obj)
    bpy.context.window.scene = second
    obj.name = "shrub"
    _select(obj)
    _bake(tmp_path)
    assert os.path.basename(bpy.path.abspath(first.aniso3dtex.last_prefix)) == "plant"
    assert all(p.is_file() for p in _pair(tmp_path, "plant"))  # Render Preview there needs them
