"""Shared test set-up.

Two ways in, one copy of the code:

* ``import core`` — the pure package, top-level (pytest.ini puts the repo root on sys.path).
* the extension as Blender installs it — the repo root loaded as a package named
  ``aniso3dtex`` (whatever the checkout folder is called) through the ``extension`` fixture
  or :func:`load_extension`. Its ``aniso3dtex.core`` *is* the top-level ``core`` (an import
  hook aliases every ``aniso3dtex.core.*`` module to ``core.*``), so classes and exceptions
  are the same objects whichever way a test reaches them.
"""
from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
EXT_NAME = "aniso3dtex"
PYTHON = sys.executable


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


@pytest.fixture(scope="session")
def extension():
    """The extension package (imports bpy). Tests register/unregister it themselves."""
    pytest.importorskip("bpy")
    return load_extension()


#: The add-on's modules the Blender tests reach (``addon["gather"]``).
ADDON_MODULES = ("operators", "gather", "jobs", "image", "scene_export", "properties",
                 "blender_mesh", "strands")


class AddonModules(dict):
    """The registered extension's add-on modules by name; ``package`` is the extension."""

    def __init__(self, package):
        super().__init__((name, importlib.import_module(f"{package.__name__}.aniso3dtex_addon.{name}"))
                         for name in ADDON_MODULES)
        self.package = package


@pytest.fixture(scope="module")
def addon(extension):
    """The extension registered for one test module (an empty factory scene and unregistered
    after it): :class:`AddonModules`."""
    import bpy

    extension.register()
    yield AddonModules(extension)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    extension.unregister()


@pytest.fixture
def factory(addon):
    """An empty factory scene around one test, with the add-on registered (Blender tests
    use it for every test: ``pytestmark = pytest.mark.usefixtures("factory")``)."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield
    bpy.ops.wm.read_factory_settings(use_empty=True)


def run_python(*args, cwd=ROOT, timeout=300, env=None):
    """Run the test interpreter with ``args``; return the CompletedProcess (text)."""
    full_env = dict(os.environ if env is None else env)
    full_env.pop("PYTHONPATH", None)
    return subprocess.run([PYTHON, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=full_env)


@pytest.fixture
def cli():
    """``cli("clip", "sample:tree", ...)`` runs ``python -m core ...`` from the repo root."""
    return lambda *args, **kw: run_python("-m", "core", *args, **kw)


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return ROOT


@pytest.fixture
def run_py():
    """``run_py("-c", code, cwd=...)`` runs the test interpreter in a subprocess."""
    return run_python


#: The CC0 plant models shipped beside the repository (../shared/data/real), in CI too.
REAL_ASSETS = ROOT.parent / "shared" / "data" / "real"


def require_real_assets() -> Path:
    """The real-asset folder; a skip on a developer machine without it, a failure in CI
    (where it is always laid beside the clone), so a missing copy is never a silent green."""
    if not (REAL_ASSETS / "decorativePlant" / "decorativePlant.obj").is_file():
        if os.environ.get("CI"):
            pytest.fail(f"real assets missing in CI: {REAL_ASSETS}")
        pytest.skip(f"shared real assets not present at {REAL_ASSETS}")
    return REAL_ASSETS


@pytest.fixture
def real_assets() -> Path:
    return require_real_assets()
