"""The mesh container: twin faces, facet size."""
from __future__ import annotations

import numpy as np
import pytest

from core.mesh import Material, Mesh

QUAD = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]])


@pytest.mark.parametrize("two_sided,expected,expected_all", [(True, 2, 2), (False, 1, 2)])
def test_merge_twin_faces(two_sided, expected, expected_all):
    """A reversed twin doubles a two-sided face (dropped) but is the other side of a one-sided
    sheet (kept); a same-winding copy (any rotation of its corners) always doubles it."""
    faces = np.array([[0, 1, 2], [0, 2, 3], [2, 1, 0], [1, 2, 0]])
    m = Mesh(QUAD, faces, None, np.zeros((4, 3, 2)), [Material(two_sided=two_sided)])
    merged, dropped = m.merge_twin_faces()
    assert dropped == expected and len(merged.faces) == 4 - expected
    assert merged.uvs.shape == (4 - expected, 3, 2) and len(merged.material) == 4 - expected
    assert m.merge_twin_faces(all_twins=True)[1] == expected_all
    np.testing.assert_array_equal(merged.faces[:2], faces[:2])  # the first copy is the one kept


def test_twins_found_by_position_not_index():
    v = np.vstack([QUAD, QUAD[[2, 1, 0]]])  # the twin's corners are separate vertices
    m = Mesh(v, np.array([[0, 1, 2], [4, 5, 6]]), None, None, [Material(two_sided=True)])
    assert m.merge_twin_faces()[1] == 1
    near = v.copy()
    near[4, 2] += 1e-9  # not exactly on it: not a twin
    assert Mesh(near, m.faces, None, None, m.materials).merge_twin_faces()[1] == 0


def test_facet_size_is_area_weighted():
    small = 0.1 * QUAD
    v = np.vstack([QUAD, small + 5])
    m = Mesh(v, np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]]))
    # areas 1 and 0.01: (1 * 1 + 0.01 * 0.1) / 1.01
    assert m.facet_size() == pytest.approx((1.0 + 0.01 * 0.1) / 1.01)
