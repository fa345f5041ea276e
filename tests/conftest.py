"""Shared test set-up.

Two ways in, one copy of the code:

* ``import core`` — the pure package, top-level (pytest.ini puts the repo root on sys.path).
* the extension as Blender installs it — the repo root loaded as a package named
  ``aniso3dtex`` (whatever the checkout folder is called) through the ``extension`` fixture
  or :func:`load_extension` (``bench/extension.py``, the one loader tests and benches
  share). Its ``aniso3dtex.core`` *is* the top-level ``core`` (an import hook aliases every
  ``aniso3dtex.core.*`` module to ``core.*``), so classes and exceptions are the same objects
  whichever way a test reaches them.
"""
from __future__ import annotations

import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

from bench.extension import load_extension

ROOT = Path(__file__).resolve().parent.parent
PYTHON = sys.executable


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
