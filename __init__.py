"""aniso3dtex — Blender extension entry point.

Blender installs the extension as a package (``bl_ext.<repo>.aniso3dtex``) whose
sub-packages are ``core`` (pure NumPy, no bpy) and ``aniso3dtex_addon`` (the bpy side).
Everything here is reached through relative imports, so the package works under any name;
tests load this folder as a package named ``aniso3dtex`` (see tests/conftest.py).

Importing this module does nothing: the add-on (and bpy) load in ``register()``. That keeps
the import side-effect free when pytest imports the repo root's ``__init__.py`` on its own
(pytest treats the root as a package because this file exists).
"""


def register():
    from . import aniso3dtex_addon

    aniso3dtex_addon.register()


def unregister():
    from . import aniso3dtex_addon

    aniso3dtex_addon.unregister()
