"""Octahedral / float16 / unorm encodings: measured error bounds (see core/quantize.py)."""
import numpy as np
import pytest

from core import quantize as q


def _directions(n=200_000, seed=1):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    extra = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]
    extra += [[a, b, c] for a in (1, -1) for b in (1, -1) for c in (1, -1)]
    extra += [[1e-9, 0, -1], [0, -1e-9, -1], [1, 1, 0], [-1, 1, 0]]
    v = np.vstack([v, np.asarray(extra, float)])
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("bits,precise,bound", [
    (16, False, 0.0045), (16, True, 0.0030), (8, False, 1.0), (8, True, 0.70)])
def test_octahedral_max_angular_error(bits, precise, bound):
    n = _directions()
    codes = q.oct_encode(n, bits, precise=precise)
    assert codes.dtype == (np.uint16 if bits == 16 else np.uint8) and codes.shape == (len(n), 2)
    back = q.oct_decode(codes)
    assert np.allclose(np.linalg.norm(back, axis=1), 1, atol=1e-6)
    err = q.angular_error_deg(n, back).max()
    print(f"octahedral {bits}-bit precise={precise}: max angular error {err:.5f} deg")
    assert err < bound


def test_octahedral_axes_exact_enough_and_nonunit_input():
    axes = np.vstack([np.eye(3), -np.eye(3)]) * 7.5
    back = q.oct_decode(q.oct_encode(axes))
    # 2**16 - 1 is odd, so 0 sits between two codes: axes carry a half-step error.
    assert q.angular_error_deg(axes, back).max() < 2e-3


def _oct_encode_whole_array(n, bits, precise):
    """The encoder as whole-array passes over ``_to_oct`` / ``_from_oct`` (the reference the
    blocked, threaded ``oct_encode`` must reproduce bit for bit)."""
    scale = float(2**bits - 1)
    u = (q._to_oct(n) * 0.5 + 0.5) * scale
    if not precise:
        return np.clip(np.rint(u), 0, scale)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    unit = n / np.where(norm > 0, norm, 1.0)
    lo, best, best_dot = np.floor(u), None, None
    for dx in (0.0, 1.0):
        for dy in (0.0, 1.0):
            cand = np.clip(lo + np.array([dx, dy]), 0, scale)
            dot = np.sum(q._from_oct(cand / scale * 2.0 - 1.0) * unit, axis=-1)
            if best is None:
                best, best_dot = cand, dot
            else:
                better = (dot > best_dot)[..., None]
                best, best_dot = np.where(better, cand, best), np.maximum(dot, best_dot)
    return best


@pytest.mark.parametrize("bits,precise", [(16, True), (16, False), (8, True), (8, False)])
def test_octahedral_blocked_encoder_equals_whole_array_reference(bits, precise):
    rng = np.random.default_rng(7)
    # non-unit lengths, zero vectors, signed zeros, exact axes and fold edges; more rows than
    # one block so several blocks (and threads) contribute
    n = rng.normal(size=(3 * q._OCT_BLOCK + 123, 3)) * rng.uniform(0.1, 9.0, size=(1, 1))
    n[:4] = 0.0
    n[4] = [-0.0, 0.0, -1.0]
    n[5:11] = np.vstack([np.eye(3), -np.eye(3)])
    n[11:20, 2] = 0.0
    got = q.oct_encode(n.reshape(-1, 1, 3), bits, precise=precise)
    assert got.shape == (len(n), 1, 2)
    assert np.array_equal(got.reshape(-1, 2), _oct_encode_whole_array(n, bits, precise))


def test_float16_clip_and_relative_error():
    v = np.geomspace(1e-4, 6e4, 10_000)
    back = q.from_float16(q.to_float16(v), np.float64)
    assert np.max(np.abs(back - v) / v) <= 2.0**-11
    assert q.to_float16([1e6, -1e6]).tolist() == [65504.0, -65504.0]


@pytest.mark.parametrize("bits", [8, 16])
def test_unorm_error(bits):
    v = np.linspace(0, 1, 100_001)
    back = q.unorm_decode(q.unorm_encode(v, bits), dtype=np.float64)
    assert np.max(np.abs(back - v)) <= 0.5 / (2**bits - 1) + 1e-12


def test_float16_coarse_is_a_float16_on_fewer_mantissa_bits():
    """Relative error within 2^-(bits+1) (and float16's own 2^-11) over the whole finite range, the low bits zero,
    exact values on the grid kept, finite stays finite (65504 does not round to inf), signs and
    zero kept."""
    rng = np.random.default_rng(3)
    v = np.concatenate([10.0 ** rng.uniform(-4, 4.8, 100_000), [0.0, 1.0, 1.5, 65504.0, 7e4]])
    v = np.concatenate([v, -v])
    for bits in (3, 5, 8):
        h = q.to_float16_coarse(v, bits)
        assert h.dtype == np.float16 and np.all(np.isfinite(h))
        assert np.all(h.view(np.uint16) & ((1 << (10 - bits)) - 1) == 0)
        normal = np.abs(v) >= 2.0 ** -14  # (subnormals step absolutely)
        ref = np.clip(v, -65504.0, 65504.0)
        rel = np.abs(h.astype(np.float64) / np.where(ref == 0, 1, ref) - 1)[normal]
        assert rel.max() <= 2.0 ** -(bits + 1) + 2.0 ** -11 and rel.max() > 2.0 ** -(bits + 2)
        assert np.all(np.sign(h) == np.sign(v)) and h[list(v).index(1.0)] == 1.0
    assert np.array_equal(q.to_float16_coarse(v, 10), q.to_float16(v))


def test_snap_codes_lie_on_the_coarse_grid_and_keep_the_anchor():
    c = np.linspace(-3.0, 258.0, 10_001)
    for step, anchor in ((3, 128), (2, 255), (8, 128)):
        s = q.snap_codes(c, step, anchor, 255)
        assert s.min() >= 0 and s.max() <= 255 and np.all((s - anchor) % step == 0)
        inside = (c >= s.min()) & (c <= s.max())
        assert np.abs(s - c)[inside].max() <= step / 2 + 1e-9
        assert q.snap_codes(np.array([anchor]), step, anchor, 255)[0] == anchor
