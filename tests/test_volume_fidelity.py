"""The baked texture as Blender's Volume object in Cycles (CPU, 64^2, 16 spp), against the
preview and against the polygons in Cycles, from the same camera and sun
(bench/volume_cycles.py holds the renders and the full figures, docs/fidelity.md the tables).

* Isotropic material: looks like the preview of the method's plain model (``--model plain``:
  independent scatterers, which is what a Cycles volume is; the default correlated model's
  clumping and own-sheet lighting have no Principled Volume equivalent, so its preview is
  brighter, +42 % mean colour on decorativePlant, measured) -- coverage within 10 % on the
  sample tree and a shared real asset, mean colour within 10 % on the real asset. The tree's mean colour is 20 %
  off (measured): its leaves' backs are paler than their fronts, the preview shows the side
  each leaf turns to the eye (mostly fronts, from outside the crown), the Volume's one colour
  per voxel is the mean of both sides (docs/fidelity.md).
* Directional material: horizontal flakes' side/top coverage ratio within 15 % of the
  polygons' (the isotropic material: 1.0 against 0.13). With the scene's sun linked (the
  facets' phase function toward it, the colour of the side the eye sees), the sample tree's
  Volume looks like the default preview, what Render Preview shows: coverage and mean colour
  within 10 % (issue 13; measured 0.2 / 6.6 % near, 2.9 / 4.6 % far with the derived file's
  reconstruction, 1.4 / 9.6 % and 4.9 / 6.4 % before). Not on the real assets
  (decorativePlant 47 %, bush 16-18 % mean colour: docs/fidelity.md).
* Directional material against the polygons (issue 15): the bush near, coverage within 5 %,
  luminance within 10 % (measured +4.4 / +2.5 % with the derived file's reconstruction,
  core.directional_vdb; +11.9 / -11.4 % before it).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

pytest.importorskip("bpy")

ROOT = Path(__file__).resolve().parents[1]
REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
sys.path.insert(0, str(ROOT))

from bench import volume_cycles as vc  # noqa: E402
from bench.compare import render_texture  # noqa: E402
from bench.cycles_reference import diffuse_only, render_polygons  # noqa: E402

SPP, SIZE = 16, 64


@pytest.fixture(autouse=True)
def _empty_scene():
    import bpy

    yield
    bpy.ops.wm.read_factory_settings(use_empty=True)


def _sample_tree():
    from core.samples import make_tree

    return make_tree(seed=0)


def _real(name):
    from core.cli import read_mesh

    path = REAL / name / f"{name}.obj"
    if not path.is_file():
        pytest.skip(f"shared real assets not found at {REAL}")
    return read_mesh(str(path), scale=0.01, y_up=True)


def _decorative_plant():
    from core.cli import read_mesh

    path = REAL / "decorativePlant" / "decorativePlant.obj"
    if not path.is_file():
        pytest.skip(f"shared real assets not found at {REAL}")
    return read_mesh(str(path), scale=0.01, y_up=True)


@pytest.mark.parametrize("make, colour", [(_sample_tree, False), (_decorative_plant, True)],
                         ids=["tree", "decorativePlant"])
def test_isotropic_volume_looks_like_the_preview(make, colour, tmp_path):
    mesh = diffuse_only(make())
    prefix = str(tmp_path / "t")
    tex, _ = vc.bake_to(mesh, prefix, 50, model="plain")
    scene = vc.near_far(mesh, SIZE)["near"]
    preview = vc.summary(render_texture(tex, scene))
    vol = vc.summary(vc.render_volume(prefix, scene, spp=SPP, material="ISOTROPIC"))
    b = vc.bias(vol, preview)
    assert abs(b["coverage_pct"]) < 10, b
    if colour:
        assert abs(b["color_pct"]) < 10, b


def test_directional_flakes_side_top_ratio(tmp_path):
    from core.samples import make_flakes

    mesh = make_flakes(20000, "horizontal", edge=0.01)
    prefix = str(tmp_path / "f")
    vc.bake_to(mesh, prefix, 20)
    cov = {}
    for view in ("top", "side"):
        scene = vc.flakes_scene(view, SIZE)
        cov["poly", view] = vc.summary(render_polygons(mesh, scene, spp=SPP))["coverage"]
        cov["vol", view] = vc.summary(
            vc.render_volume(prefix, scene, spp=SPP, material="DIRECTIONAL"))["coverage"]
    poly = cov["poly", "side"] / cov["poly", "top"]
    vol = cov["vol", "side"] / cov["vol", "top"]
    assert 0.05 < poly < 0.3  # the scene shows what it should: flakes thin from the side
    assert vol == pytest.approx(poly, rel=0.15), (vol, poly)
    assert cov["vol", "top"] == pytest.approx(cov["poly", "top"], rel=0.05)


def test_directional_tree_looks_like_the_default_preview(tmp_path):
    mesh = diffuse_only(_sample_tree())
    prefix = str(tmp_path / "t")
    tex, _ = vc.bake_to(mesh, prefix, 50)  # the default (correlated) model, as the add-on bakes
    assert tex.correlation is not None
    scene = vc.near_far(mesh, SIZE)["near"]
    preview = vc.summary(render_texture(tex, scene))
    vol = vc.summary(vc.render_volume(prefix, scene, spp=SPP, material="DIRECTIONAL"))
    b = vc.bias(vol, preview)
    assert abs(b["coverage_pct"]) < 10 and b["color_pct"] < 10, b
    # the lobe alone (no sun direction) is what the sun brought it from: measured 18.9 %
    # against 6.6 % with the derived file's reconstruction (core.directional_vdb)
    lobe = vc.summary(vc.render_volume(prefix, scene, spp=SPP, material="DIRECTIONAL",
                                       script_inputs={"UseLight": 0}))
    assert vc.bias(lobe, preview)["color_pct"] > max(15, 2 * b["color_pct"])


def test_directional_bush_looks_like_its_polygons(tmp_path):
    mesh = diffuse_only(_real("bush"))
    prefix = str(tmp_path / "b")
    vc.bake_to(mesh, prefix, 50)
    scene = vc.near_far(mesh, SIZE)["near"]
    poly = vc.summary(render_polygons(mesh, scene, spp=SPP))
    vol = vc.summary(vc.render_volume(prefix, scene, spp=SPP, material="DIRECTIONAL"))
    b = vc.bias(vol, poly)
    assert abs(b["coverage_pct"]) < 5 and abs(b["luminance_pct"]) < 10, b


def test_views_that_match_none_of_a_cases_views_are_refused(capsys):
    """bench/volume_cycles.py --views: a case none of whose views is asked for (the tree has
    near and far, the flakes top and side) is a one-line error before anything is baked,
    not a case baked and rendered for nothing."""
    with pytest.raises(SystemExit):
        vc.main(["--cases", "flakes", "tree", "--views", "top"])
    assert "none of tree's views (near far)" in capsys.readouterr().err
