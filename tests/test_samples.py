"""core.samples: deterministic, the requested size, two-sided leaves, flake orientations."""
import numpy as np
import pytest

from core.errors import InputError
from core.samples import make_flakes, make_tree


@pytest.fixture(scope="module")
def tree():
    return make_tree(seed=0)


def _same(a, b):
    return (np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
            and np.array_equal(a.material, b.material))


def test_tree_deterministic(tree):
    assert _same(tree, make_tree(seed=0))
    other = make_tree(seed=1)
    assert not np.array_equal(tree.vertices, other.vertices)


@pytest.mark.parametrize("polygons", [20_000, 100_000, 150_000])
def test_tree_polygon_count(polygons):
    m = make_tree(polygons=polygons).validate()
    quads = m.n_faces / 2
    assert abs(quads - polygons) <= 0.05 * polygons


def test_tree_shape_and_materials(tree):
    lo, hi = tree.bounds()
    assert 5.0 < hi[2] - lo[2] < 7.0 and lo[2] == pytest.approx(0.0, abs=1e-9)
    assert hi[0] - lo[0] > 3.5  # broad crown
    bark, *leaves = tree.materials
    assert bark.ks == 0 and bark.n == 1
    assert 3 <= len(leaves) <= 4
    for m in leaves:
        assert m.two_sided and m.kd_back is not None and tuple(m.kd_back) != tuple(m.kd)
        assert np.mean(m.kd_back) > np.mean(m.kd)  # paler underside
        assert m.ks == pytest.approx(0.1) and m.n == pytest.approx(20)
    assert set(np.unique(tree.material)) == set(range(len(tree.materials)))


def test_tree_leaves_fill_a_volume(tree):
    """Leaves are spread through the crown at 50^3, not in a thin shell."""
    leaf = tree.material > 0
    c = tree.triangles()[leaf].mean(axis=1)
    lo, hi = tree.bounds()
    h = (hi - lo).max() / 50
    centre = np.array([0.0, 0.0, 3.85])
    depth = np.linalg.norm((c - centre) / [2.3, 2.3, 1.95], axis=1)
    assert np.quantile(depth, 0.1) < 1 - 5 * h / 2.0  # 10% of leaves more than 5 voxels deep


def test_flakes_deterministic():
    a, b = make_flakes(500, seed=3), make_flakes(500, seed=3)
    assert _same(a, b)
    assert not np.array_equal(a.vertices, make_flakes(500, seed=4).vertices)


def _normals(m):
    t = m.triangles()
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def test_flakes_horizontal():
    m = make_flakes(2000, "horizontal").validate()
    assert m.n_faces == 4000
    assert np.allclose(np.abs(_normals(m)[:, 2]), 1.0)


def test_flakes_random_uniform():
    n = _normals(make_flakes(20000, "random", seed=1))
    assert np.linalg.norm(n.mean(axis=0)) < 0.03
    assert np.abs(n[:, 2]).mean() == pytest.approx(0.5, abs=0.01)
    assert np.abs(n[:, 0]).mean() == pytest.approx(0.5, abs=0.01)


def test_flakes_small_and_in_box():
    m = make_flakes(1000, box=(2.0, 1.0, 1.0))
    edge = np.sqrt(m.face_areas().sum() / 1000)
    assert edge == pytest.approx(1.0 / 400)
    assert edge < (1.0 / 32) / 10
    lo, hi = m.bounds()
    assert np.all(lo > [-1.01, -0.51, -0.51]) and np.all(hi < [1.01, 0.51, 0.51])
    assert m.materials[0].kd == (0.8, 0.8, 0.8) and m.materials[0].two_sided


def test_bad_arguments():
    with pytest.raises(InputError):
        make_flakes(10, orientation="sideways")
    with pytest.raises(InputError):
        make_flakes(0)
    with pytest.raises(InputError):
        make_tree(polygons=0)
