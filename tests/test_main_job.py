"""The README's first command: scripts/main_job.py end to end (the add-on's bakes and
previews, the Cycles reference, the comparison), at a tiny size."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("bpy")

ROOT = Path(__file__).resolve().parents[1]


def test_main_job_writes_everything_it_promises(run_py, tmp_path):
    out = tmp_path / "out"
    picture = tmp_path / "docs" / "images" / "compare.png"
    r = run_py(str(ROOT / "scripts" / "main_job.py"), "--out", str(out), "--resolution", "12",
               "--size", "24", "24", "--spp", "4", "--docs-image", str(picture), cwd=tmp_path)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    for kind in ("improved", "basic"):
        for name in ("tree.vdb", "tree.a3t", "tree_preview.png"):
            assert (out / "textures" / kind / name).stat().st_size > 0
    assert (out / "compare.png").stat().st_size > 0
    stats = json.loads((out / "stats.json").read_text())
    types = stats["compare"]["types"]
    assert set(types) == {"isotropic", "basic:24", "improved:24", "improved:24 plain",
                          "improved:24 hot-spot", "improved:24 sheets + hot-spot"}
    # the plain model's corrections only brighten: same coverage, more light
    plain = types["improved:24 plain"]
    hot, both = types["improved:24 hot-spot"], types["improved:24 sheets + hot-spot"]
    assert hot["mean_alpha"] == plain["mean_alpha"] and hot["mean_luminance"] > plain["mean_luminance"]
    assert both["mean_alpha"] == plain["mean_alpha"] and both["mean_luminance"] > hot["mean_luminance"]
    for m in types.values():  # the comparison really compared: finite errors, covered pixels
        assert 0 < m["full"]["alpha_rmse"] < 1 and m["mean_alpha"] > 0
    table = (out / "stats.md").read_text()
    assert "| improved:24 |" in table and "lum bias" in table
    assert str(out / "compare.png") in r.stdout  # it says where things are
    assert picture.read_bytes() == (out / "compare.png").read_bytes()  # the README's picture
    assert not list(picture.parent.glob("*.tmp*"))  # written through a temp file, renamed


def test_only_the_documented_run_refreshes_the_readme_picture():
    import importlib.util

    spec = importlib.util.spec_from_file_location("main_job_for_test", ROOT / "scripts" / "main_job.py")
    job = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(job)
    committed = ROOT / "docs" / "images" / "compare.png"
    assert committed.is_file()  # the README shows it
    assert job.docs_image_target(job.parse(["main_job.py"])) == str(committed)
    same_blend = job.parse(["main_job.py", "--blend", str(ROOT / "sample_blends" / ".." / "sample_blends" / "tree.blend")])
    assert job.docs_image_target(same_blend) == str(committed)  # the same file, however named
    for quick in (["--resolution", "12"], ["--size", "24", "24"], ["--spp", "4"],
                  ["--object", "other"], ["--docs-image", "none"]):
        assert job.docs_image_target(job.parse(["main_job.py", *quick])) is None, quick
    assert job.docs_image_target(job.parse(["main_job.py", "--docs-image", "x.png"])) \
        == str(Path("x.png").resolve())


def test_main_job_bad_blend_is_one_line(run_py, tmp_path):
    r = run_py(str(ROOT / "scripts" / "main_job.py"), "--blend", str(tmp_path / "none.blend"),
               "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert r.returncode != 0
    lines = [l for l in r.stderr.strip().splitlines() if l.strip()]
    assert lines and lines[-1].startswith("aniso3dtex: error: "), r.stderr
    assert "Traceback" not in r.stderr
