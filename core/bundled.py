"""Blender's bundled Python modules (``openvdb``, ``OpenImageIO``) from the core.

Inside Blender they are importable as they are. The ``bpy`` wheel ships them too but hides
them until ``bpy.utils.expose_bundled_modules()`` runs. This is the one place that makes them
importable: if bpy is already loaded we call that function; otherwise we add the wheel's
bundled site-packages folder to ``sys.path`` ourselves, because the core must not import bpy
(and importing it would cost half a second for nothing).
"""
from __future__ import annotations

import importlib
import importlib.util
import os
import sys

from .errors import InputError

_exposed = False


def _expose() -> None:
    global _exposed
    if _exposed:
        return
    _exposed = True
    bpy = sys.modules.get("bpy")
    if bpy is not None and hasattr(bpy.utils, "expose_bundled_modules"):
        bpy.utils.expose_bundled_modules()
        return
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        return
    root = list(spec.submodule_search_locations)[0]
    py = f"python{sys.version_info.major}.{sys.version_info.minor}"
    for entry in sorted(os.listdir(root)):
        candidate = os.path.join(root, entry, "python", "lib", py, "site-packages")
        if os.path.isdir(candidate) and candidate not in sys.path:
            sys.path.append(candidate)


def import_bundled(*names: str):
    """Import the first importable of ``names`` (e.g. "openvdb", "pyopenvdb")."""
    for attempt in range(2):
        for name in names:
            try:
                return importlib.import_module(name)
            except ImportError:
                continue
        _expose()
    raise InputError(
        f"{' / '.join(names)} is not available: run inside Blender 4.2+ or install the bpy "
        f"module (pip install bpy==5.0.1)")


def openvdb():
    return import_bundled("openvdb", "pyopenvdb")
