"""The repo root loaded as the package ``aniso3dtex``, as Blender installs the extension, for
the tests and the benches that drive the add-on in this process.

Its ``aniso3dtex.core`` *is* the top-level ``core`` (an import hook aliases every
``aniso3dtex.core.*`` module to ``core.*``), so classes and exceptions are the same objects
whichever way the caller reaches them -- a Grid built by ``core`` passes the add-on's checks.
One loader for both: two copies of the package under one name made a Grid of one copy fail
the other's ``isinstance`` (a test order made the add-on's save refuse the tests' Grid).
"""
from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EXT_NAME = "aniso3dtex"


class _CoreAlias(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Resolve ``aniso3dtex.core[.x]`` to the already-importable top-level ``core[.x]``."""

    prefix = EXT_NAME + ".core"

    def find_spec(self, fullname, path=None, target=None):
        if fullname != self.prefix and not fullname.startswith(self.prefix + "."):
            return None
        real = importlib.import_module(fullname[len(EXT_NAME) + 1:])
        spec = importlib.machinery.ModuleSpec(fullname, self, is_package=hasattr(real, "__path__"))
        spec._alias_of = real
        return spec

    def create_module(self, spec):
        real = spec._alias_of
        spec._real_spec = real.__spec__
        return real

    def exec_module(self, module):
        module.__spec__ = module.__spec__._real_spec  # keep the real module's own spec


def load_extension():
    """Import the repo root as the package ``aniso3dtex`` (idempotent); return it."""
    if not any(isinstance(f, _CoreAlias) for f in sys.meta_path):
        sys.meta_path.insert(0, _CoreAlias())
    existing = sys.modules.get(EXT_NAME)
    if existing is not None:
        if str(ROOT) in list(getattr(existing, "__path__", [])):
            return existing  # ours, or pytest's import of the root when the checkout is named so
        del sys.modules[EXT_NAME]
    spec = importlib.util.spec_from_file_location(
        EXT_NAME, ROOT / "__init__.py", submodule_search_locations=[str(ROOT)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[EXT_NAME] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[EXT_NAME]
        raise
    return module


def addon_module(name: str):
    """``aniso3dtex.aniso3dtex_addon.<name>`` of :func:`load_extension`'s package."""
    return importlib.import_module(f"{load_extension().__name__}.aniso3dtex_addon.{name}")
