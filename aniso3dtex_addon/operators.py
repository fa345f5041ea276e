"""Operators: Bake Selected, Render Preview, Import as Volume.

Bake and Render Preview are long jobs written once as generators (:func:`iter_bake_selected`,
:func:`iter_preview`) and driven two ways (:mod:`.jobs`): in the UI the operator runs modal
and advances the generator one timer tick at a time, with a progress bar and status-bar text;
Esc cancels (the generator is closed: files it wrote are deleted, the timer, progress bar and
status text are removed in ``cancel()`` and on every exit). Headless (``bpy.app.background``,
where ``INVOKE_DEFAULT`` runs ``execute()``) the same generator runs to the end in one call.

Every problem a user can cause (core ``InputError``, an ``OSError`` writing files) becomes
one ERROR report and ``{'CANCELLED'}``; the message is also kept in
``scene.aniso3dtex.last_message`` for scripts.
"""
from __future__ import annotations

import contextlib
import json
import os
import time

import bpy

from ..core.errors import Cancelled, InputError
from ..core.jobs import Progress, scaled
from . import gather, image, jobs, properties, scene_export

USER_ERRORS = (InputError, OSError)


def _describe(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return f"{exc.strerror}: {exc.filename}" if exc.filename else exc.strerror
    return " ".join(str(exc).split()) or type(exc).__name__


def _mb(n: float) -> str:
    return f"{n / 1e6:.2f} MB" if n >= 1e5 else f"{n / 1e3:.1f} kB"


# -- the jobs ----------------------------------------------------------------------------------

def bake_source(context):
    """The object a bake of the selection is named after: the active one if it can be baked,
    else the first bakeable selected object (None if there is none)."""
    objs = gather.bake_objects(context.selected_objects)
    active = context.active_object
    return active if active in objs else (objs[0] if objs else None)


def bake_prefix(context, settings) -> str:
    """Absolute PREFIX for a bake of the selection: output folder / source object's name."""
    base = bake_source(context)
    name = properties.safe_name(base.name if base is not None else "bake")
    return os.path.join(properties.output_folder(settings), name)


# -- renamed objects: the previous pair of files -----------------------------------------------

def _fingerprint(path: str):
    st = os.stat(path)
    return [st.st_size, st.st_mtime_ns, st.st_ino]  # store.save renames a new file in


def remember_bake(obj, prefix: str, files) -> None:
    """Record on ``obj`` the files its bake just wrote, with their size and mtime."""
    from ..core import directional_vdb

    record = {"prefix": os.path.abspath(prefix), "name": obj.name, "blend": bpy.data.filepath,
              "files": {}}
    # a Directional Volume file derived from the previous bake at this prefix stays recorded
    # (rewritten by this bake, its new fingerprint is in ``files``; it goes with the pair on a
    # rename)
    derived = os.path.abspath(directional_vdb.path_for(prefix))
    with contextlib.suppress(ValueError, TypeError, AttributeError):
        old = json.loads(getattr(obj, properties.OBJECT_RECORD, "") or "{}")
        if old.get("prefix") == record["prefix"] and derived in old.get("files", {}):
            record["files"][derived] = old["files"][derived]
    for path in files:
        with contextlib.suppress(OSError):
            record["files"][os.path.abspath(path)] = _fingerprint(path)
    setattr(obj, properties.OBJECT_RECORD, json.dumps(record))


def remember_volume_file(obj, path: str) -> None:
    """Add ``path`` (a Directional Volume's file, derived from ``obj``'s last bake) to the
    files recorded on ``obj``, so a rename cleans it with the pair."""
    from ..core import directional_vdb

    raw = getattr(obj, properties.OBJECT_RECORD, "")
    try:
        record = json.loads(raw) if raw else {}
        prefix = str(record.get("prefix", ""))
    except (ValueError, TypeError, AttributeError):
        return
    path = os.path.abspath(path)
    if not prefix or path != os.path.abspath(directional_vdb.path_for(prefix)):
        return
    with contextlib.suppress(OSError):
        record.setdefault("files", {})[path] = _fingerprint(path)
        setattr(obj, properties.OBJECT_RECORD, json.dumps(record))


def _pair_files(prefix: str) -> set:
    """The files a bake at ``prefix`` owns: the pair and its derived Directional Volume file."""
    from ..core import directional_vdb, store

    return {os.path.abspath(p) for p in (*store.paths(prefix), directional_vdb.path_for(prefix))}


def forget_renamed_bake(obj, prefix: str) -> tuple:
    """After ``obj`` was baked to ``prefix``: if its previous bake went to the same folder under
    another name (the object was renamed), delete that bake's files. ``(removed, kept)``.

    Renamed means: the name recorded at that bake is no longer any object's (a duplicate
    carries its original's record, and the original still has the name). Only files this
    add-on recorded writing are candidates, and each only while its size and
    modification time are still the ones recorded, and the pair goes together or not at all:
    a file rewritten since (another object now baked under the old name, a user's edit) keeps
    both, and so does one that a Volume datablock or a scene's Last Bake still uses. A bake
    into another folder, or recorded in another .blend (a Save As copy shares the record and the folder with the
    original, which may still use the files), is never touched."""
    raw = getattr(obj, properties.OBJECT_RECORD, "")
    try:
        record = json.loads(raw) if raw else {}
        old, files = str(record.get("prefix", "")), dict(record.get("files", {}))
        old_name = str(record.get("name", ""))
        blend = record.get("blend")
    except (ValueError, TypeError, AttributeError):
        return [], []
    if blend != bpy.data.filepath:  # a copy of the .blend (Save As): the original may use them
        return [], []
    new = os.path.abspath(prefix)
    if not old or old == new or os.path.dirname(old) != os.path.dirname(new):
        return [], []
    if not old_name or old_name == obj.name or old_name in bpy.data.objects:
        return [], []  # not renamed: a copy (Shift+D copies the record) or another object's name
    pair = _pair_files(old)  # never any other file
    present = {}
    for path, fp in files.items():
        with contextlib.suppress(OSError):
            present[path] = _fingerprint(path) == list(fp) and path in pair
    if not present:
        return [], []
    if not all(present.values()) or _files_in_use().intersection(present):  # the pair together or not at all
        return [], sorted(present)
    removed, kept = [], []
    for path in sorted(present):
        try:
            os.unlink(path)
            removed.append(path)
        except OSError:
            kept.append(path)
    return removed, kept


def _files_in_use() -> set:
    """Absolute paths of the files this .blend still uses: those its Volume datablocks show
    and every scene's Last Bake pair."""
    from ..core import store

    out = set()
    for v in bpy.data.volumes:
        with contextlib.suppress(Exception):
            out.add(os.path.normpath(bpy.path.abspath(v.filepath, library=v.library)))
    for sc in bpy.data.scenes:
        settings = getattr(sc, "aniso3dtex", None)
        prefix = properties.last_prefix(settings) if settings is not None else ""
        if prefix:
            out.update(os.path.abspath(p) for p in store.paths(prefix))
    return out


def _check_writable(folder: str) -> None:
    probe = folder
    while not os.path.exists(probe):
        parent = os.path.dirname(probe)
        if parent == probe:
            break
        probe = parent
    if not os.path.isdir(probe):
        raise InputError(f"cannot write to {folder}: {probe} is not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise InputError(f"cannot write to the output folder {folder}: permission denied")


def bake_settings(settings):
    from ..core.bake import BakeSettings

    return BakeSettings(kind=settings.texture_type,
                        points=int(settings.points) or None,
                        m=float(settings.m) or None,
                        one_sided=not settings.two_sided,
                        sheets=bool(settings.sheets),
                        shells=bool(settings.thin_shells),
                        model=str(settings.model).lower(),
                        memory_budget=properties.memory_budget_bytes(settings)).check()


def iter_bake_selected(objects, depsgraph, settings, prefix: str):
    """Job: gather ``objects``, bake, save ``prefix``.vdb/.a3t. Returns an outcome dict.

    Closing the job before it returns (Esc, an error) deletes the files it wrote and any
    output folder it created that is still empty.
    """
    from ..core import directional_vdb, store
    from ..core.bake import iter_bake
    from ..core.errors import FormatError, InputError
    from ..core.grid import Grid

    t0 = time.perf_counter()
    folder = os.path.dirname(prefix)
    created, written, complete = [], [], False
    try:
        yield Progress(0.0, "gathering meshes")
        counts: dict = {}
        mesh, warnings = gather.gather(objects, depsgraph, two_sided=settings.two_sided,
                                       stats=counts)
        lo, hi = mesh.validate().bounds()
        if settings.size_mode == "VOXEL_SIZE":
            grid = Grid.from_voxel_size(lo, hi, settings.voxel_size)
        else:
            grid = Grid.from_bounds(lo, hi, settings.resolution)
        bs = bake_settings(settings)
        yield Progress(0.05, "baking")
        result = yield from scaled(iter_bake(mesh, grid, bs), 0.05, 0.9)
        yield Progress(0.9, "writing files")
        probe = folder
        while not os.path.isdir(probe):
            created.append(probe)
            probe = os.path.dirname(probe)
        os.makedirs(folder, exist_ok=True)
        written = list(store.paths(prefix))
        sizes = store.save(prefix, result.texture)
        derived = directional_vdb.path_for(prefix)
        if os.path.isfile(derived):  # a Directional Volume shows this bake: keep it current
            yield Progress(0.95, "fitting the Directional Volume's grids")
            try:
                directional_vdb.write(prefix, result.texture)
                written.append(derived)  # this bake's now: closed before it returns, it goes too
                sizes[derived] = os.path.getsize(derived)
            except (InputError, FormatError, OSError) as exc:
                warnings.append(f"{derived} was not updated ({exc}); Import as Volume makes it again")
        yield Progress(1.0, "saved")
        complete = True
        return {"prefix": prefix, "files": sizes, "stats": result.stats, "grid": grid,
                "warnings": warnings, "seconds": time.perf_counter() - t0,
                "instances": counts.get("instances", 0)}
    finally:
        if not complete:
            for path in written:
                with contextlib.suppress(OSError):
                    os.unlink(path)
            for d in created:  # deepest first
                with contextlib.suppress(OSError):
                    os.rmdir(d)


def iter_preview(prefix: str, scene, samples: int, gamma: float, hotspot: bool = False,
                 occlusion: int = 0):
    """Job: load the bake at ``prefix`` and render ``scene``; returns (H, W, 4) float32.
    ``hotspot`` turns on the renderer's correlation correction with the bake's facet size;
    ``occlusion`` shadows the world light through that many directions (0: unshadowed)."""
    from ..core import render

    yield Progress(0.0, "loading texture")
    texture, cache = _loaded(prefix)
    size = None
    if hotspot:
        size = texture.params.get("facet_size")
        if not size:
            raise InputError("this bake recorded no leaf size for the hot-spot correction: bake again")
    yield Progress(0.05, "rendering")
    pixels = yield from scaled(render.iter_render(texture, scene, samples=samples, gamma=gamma,
                                                  hotspot=size, occlusion=occlusion,
                                                  cache=cache), 0.05, 1.0)
    return pixels


#: The last bake a preview loaded and its light transmittances (core.render's cache): light
#: walks do not depend on the camera, so re-previews of one bake from new viewpoints skip
#: them. Keyed on the sidecar's path, size and mtime, so a new bake replaces it.
_PREVIEW_CACHE: dict = {}


def _loaded(prefix: str) -> tuple:
    from ..core import store

    path = store.paths(prefix)[1]
    try:
        st = os.stat(path)
        key = (os.path.abspath(path), st.st_size, st.st_mtime_ns)
    except OSError:
        key = None  # store.load names the problem
    if key is None or _PREVIEW_CACHE.get("key") != key:
        _PREVIEW_CACHE.clear()
        texture = store.load(prefix)
        _PREVIEW_CACHE.update(key=key, texture=texture, cache={})
    return _PREVIEW_CACHE["texture"], _PREVIEW_CACHE["cache"]


def clear_preview_cache():
    _PREVIEW_CACHE.clear()


# -- the operator machinery ----------------------------------------------------------------------

class _JobOperator:
    """Mixin: ``prepare(context) -> generator`` and ``done(context, result) -> set``; runs
    modal in the UI and synchronously headless."""

    job_name = "Aniso3DTex"
    busy_message = "Already running"

    @classmethod
    def poll_idle(cls) -> bool:
        """False (with the reason shown in the UI) while this operator's job runs."""
        if cls.job_name in jobs.RUNNING:
            cls.poll_message_set(cls.busy_message)
            return False
        return True

    def _fail(self, context, exc) -> set:
        msg = _describe(exc)
        self.report({"ERROR"}, msg)
        context.scene.aniso3dtex.last_message = msg
        return {"CANCELLED"}

    def _cancelled(self, context) -> set:
        self.report({"WARNING"}, f"{self.job_name} cancelled")
        context.scene.aniso3dtex.last_message = f"{self.job_name} cancelled"
        return {"CANCELLED"}

    def execute(self, context):
        try:
            gen = self.prepare(context)
        except USER_ERRORS as exc:
            return self._fail(context, exc)
        wm = context.window_manager
        wm.progress_begin(0, 100)
        try:
            result = jobs.run_sync(gen, lambda p: wm.progress_update(int(100 * p.fraction)))
        except USER_ERRORS as exc:
            return self._fail(context, exc)
        except Cancelled:
            return self._cancelled(context)
        finally:
            gen.close()
            wm.progress_end()
        return self.done(context, result)

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            gen = self.prepare(context)
        except USER_ERRORS as exc:
            return self._fail(context, exc)
        self._runner = jobs.ModalRunner(context, jobs.Job(gen, self.job_name))
        context.window_manager.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        runner = getattr(self, "_runner", None)
        if runner is None:
            return {"CANCELLED"}
        if event.type == "ESC" and event.value == "PRESS":
            self._stop()
            return self._cancelled(context)
        if event.type != "TIMER" or event.timer is not runner.timer:
            return {"PASS_THROUGH"}
        finished = False
        try:
            if not runner.tick():
                return {"RUNNING_MODAL"}
            finished = True
        except USER_ERRORS as exc:
            return self._fail(context, exc)
        except Exception as exc:  # a bug: still one report, and no modal handler left behind
            self.report({"ERROR"}, f"internal error: {type(exc).__name__}: {exc}")
            return {"CANCELLED"}
        finally:
            if finished or runner.job.done:
                self._stop()
        return self.done(context, runner.job.result)

    def cancel(self, context):
        self._stop()

    def _stop(self):
        runner = getattr(self, "_runner", None)
        if runner is not None:
            runner.cancel()  # closes the job if unfinished, removes timer/progress/status
            self._runner = None


class ANISO3DTEX_OT_bake(_JobOperator, bpy.types.Operator):
    """Bake the selected objects as Cycles renders them (meshes, and the instances of selected
    particle systems, Geometry Nodes and collection instances) into an anisotropic 3D texture
    (PREFIX.vdb + PREFIX.a3t)"""

    bl_idname = "aniso3dtex.bake"
    bl_label = "Bake Selected"
    # one undo step when the bake finishes (a modal run pushes it on FINISHED only): undo
    # restores the Last Bake fields; the files on disk stay
    bl_options = {"REGISTER", "UNDO"}
    job_name = "Aniso3DTex bake"
    busy_message = "A bake is already running"

    @classmethod
    def poll(cls, context):
        if not cls.poll_idle():
            return False
        if not any(gather.bakeable(o) for o in context.selected_objects):
            cls.poll_message_set("Select a mesh object with faces, or an instancer of meshes "
                                 "(particles, Geometry Nodes, collection instance)")
            return False
        return True

    def prepare(self, context):
        settings = context.scene.aniso3dtex
        prefix = bake_prefix(context, settings)
        _check_writable(os.path.dirname(prefix))
        bake_settings(settings)  # bad settings fail before any work
        objects = gather.bake_objects(context.selected_objects)
        self._source = bake_source(context)
        return iter_bake_selected(objects, context.evaluated_depsgraph_get(), settings, prefix)

    def done(self, context, out):
        s = context.scene.aniso3dtex
        st = out["stats"]
        from ..core import store

        # by the pair's own paths: a rewritten PREFIX.directional.vdb also ends in .vdb
        vdb_path, a3t_path = store.paths(out["prefix"])
        s.last_prefix = properties.stored_path(out["prefix"], context)
        s.last_polygons = int(st.get("polygons", 0))
        s.last_instances = int(out.get("instances", 0))
        s.last_active_voxels = int(st.get("active_voxels", 0))
        s.last_points = int(st.get("points", 0))
        s.last_vdb_bytes = float(out["files"].get(vdb_path, 0))
        s.last_a3t_bytes = float(out["files"].get(a3t_path, 0))
        s.last_seconds = float(out["seconds"])
        source = getattr(self, "_source", None)
        try:
            s.last_object = source
        except (ReferenceError, TypeError):
            source = None
        if source is not None:
            removed, kept = forget_renamed_bake(source, out["prefix"])
            if removed:
                self.report({"INFO"}, f"removed the previous bake of {source.name!r} (renamed "
                                      f"since): {', '.join(os.path.basename(p) for p in removed)}")
            if kept:
                self.report({"WARNING"}, f"kept the previous bake of {source.name!r} (changed "
                                         f"since it was written, or still in use): {', '.join(kept)}")
            remember_bake(source, out["prefix"], out["files"])
        for w in out["warnings"]:
            self.report({"WARNING"}, w)
        dims = "x".join(str(d) for d in out["grid"].dims)
        inst = f" ({s.last_instances} instances)" if s.last_instances else ""
        msg = (f"Baked {s.last_polygons} polygons{inst} into {s.last_active_voxels} active voxels "
               f"({dims} grid) in {s.last_seconds:.2f} s: {out['prefix']}.vdb "
               f"({_mb(s.last_vdb_bytes)}), .a3t ({_mb(s.last_a3t_bytes)})")
        if st.get("double_layer_faces"):  # core.shells
            msg += f"; {st['double_layer_faces']} faces in thin double layers counted once"
        s.last_message = msg
        self.report({"INFO"}, msg)
        return {"FINISHED"}


def _last_bake(settings) -> str:
    from ..core import store

    prefix = properties.last_prefix(settings)
    if not prefix:
        raise InputError("nothing baked yet: run Bake Selected first")
    missing = [p for p in store.paths(prefix) if not os.path.isfile(p)]
    if missing:
        raise InputError(f"the last bake's files are missing: {', '.join(missing)}; bake again")
    return prefix


class ANISO3DTEX_OT_preview(_JobOperator, bpy.types.Operator):
    """Render the last bake from the scene's camera and sun/point lights into the image
    'Aniso3DTex Preview'"""

    bl_idname = "aniso3dtex.preview"
    bl_label = "Render Preview"
    # an undo step for the preview image it creates or updates
    bl_options = {"REGISTER", "UNDO"}
    job_name = "Aniso3DTex preview"
    busy_message = "A preview is already rendering"

    @classmethod
    def poll(cls, context):
        if not cls.poll_idle():
            return False
        if not context.scene.aniso3dtex.last_prefix:
            cls.poll_message_set("Bake first")
            return False
        return True

    def prepare(self, context):
        from ..core.scene import load_scene

        settings = context.scene.aniso3dtex
        prefix = _last_bake(settings)
        res = properties.preview_resolution(settings, context.scene)
        d, self._warnings = scene_export.scene_dict(context.scene, res)
        scene = load_scene(d)
        return iter_preview(prefix, scene, int(settings.preview_samples), float(settings.gamma),
                            bool(settings.hotspot), int(settings.world_occlusion))

    def done(self, context, pixels):
        img = image.array_to_image(pixels, image.PREVIEW_NAME)
        shown = image.show_in_image_editor(context, img)
        for w in getattr(self, "_warnings", ()):
            self.report({"WARNING"}, w)
        h, w = pixels.shape[:2]
        msg = f"Rendered a {w}x{h} preview into image '{img.name}'"
        if not shown and not bpy.app.background:
            msg += " (open an Image Editor to see it)"
        context.scene.aniso3dtex.last_message = msg
        self.report({"INFO"}, msg)
        return {"FINISHED"}


class ANISO3DTEX_OT_import_volume(bpy.types.Operator):
    """Create or update a Volume object showing the last bake's .vdb"""

    bl_idname = "aniso3dtex.import_volume"
    bl_label = "Import as Volume"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        if not context.scene.aniso3dtex.last_prefix:
            cls.poll_message_set("Bake first")
            return False
        return True

    def execute(self, context):
        from . import volume

        settings = context.scene.aniso3dtex
        try:
            prefix = _last_bake(settings)
            base = os.path.basename(prefix)
            kind, why = volume.resolve_material(settings.volume_material, context.scene)
            # the baked object (its name made the prefix): a renamed object's Volume is reused
            src = context.active_object
            if src is None or properties.safe_name(src.name) != base:
                src = next((o for o in bpy.data.objects if o.type != "VOLUME"
                            and properties.safe_name(o.name) == base), None)
            obj = volume.volume_from_vdb(prefix + ".vdb", name=f"Aniso3DTex {base}",
                                         collection=None, source=src, material=kind)
            if src is not None:  # a derived directional file goes with the pair on a rename
                remember_volume_file(src, bpy.path.abspath(obj.data.filepath))
        except (InputError, OSError, RuntimeError) as exc:
            msg = _describe(exc)
            self.report({"ERROR"}, msg)
            settings.last_message = msg
            return {"CANCELLED"}
        shown = os.path.normpath(bpy.path.abspath(obj.data.filepath))
        msg = f"Volume object '{obj.name}' shows {shown} ({kind.title()} material: {why})"
        settings.last_message = msg
        self.report({"INFO"}, msg)
        return {"FINISHED"}


classes = (ANISO3DTEX_OT_bake, ANISO3DTEX_OT_preview, ANISO3DTEX_OT_import_volume)
