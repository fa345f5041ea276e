"""aniso3dtex — Blender extension entry point.

Blender installs the extension as a package (``bl_ext.<repo>.aniso3dtex``) whose
sub-packages are ``core`` (pure NumPy, no bpy) and ``aniso3dtex_addon`` (the bpy side).
Everything here is reached through relative imports, so the package works under any name;
tests load this folder as a package named ``aniso3dtex`` (see tests/conftest.py).
"""
from . import aniso3dtex_addon


def register():
    aniso3dtex_addon.register()


def unregister():
    aniso3dtex_addon.unregister()
