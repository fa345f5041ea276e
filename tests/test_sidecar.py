"""The .a3t sidecar: exact round trip, corruption always caught, atomic writes."""
import os
import struct
import zlib

import numpy as np
import pytest

from core import sidecar
from core.errors import FormatError


def _arrays(seed=0, n=50):
    rng = np.random.default_rng(seed)
    return {
        "voxels": np.sort(rng.choice(10_000, n, replace=False)).astype(np.int64),
        "normal_oct": rng.integers(0, 65535, (n, 2), dtype=np.uint16),
        "kd": rng.random((n, 3)).astype(np.float16),
        "density": rng.random((n, 26)).astype(np.float32),
        "weights": rng.random(n),  # float64
        "flags": rng.random(n) > 0.5,
        "big_endian": rng.random((n,)).astype(">f4"),
        "empty": np.zeros((0, 3), np.uint8),
        "scalar": np.array(3, np.int32),
    }


HEADER = {"kind": "basic", "pair_id": "0123abcd", "grid": {"origin": [0, 0, 0], "h": 0.5, "dims": [4, 5, 6]},
          "params": {"resolution": 32, "nested": [1, 2.5, "x", None, True]}}


def test_round_trip_exact(tmp_path):
    p = tmp_path / "t.a3t"
    a = _arrays()
    size = sidecar.write_sidecar(p, HEADER, a)
    assert size == os.path.getsize(p)
    h, b = sidecar.read_sidecar(p)
    assert h == HEADER
    assert list(b) == list(a)
    for k in a:
        assert b[k].shape == a[k].shape
        assert b[k].dtype == a[k].dtype.newbyteorder("=") or b[k].dtype.str == a[k].dtype.newbyteorder("<").str
        assert np.array_equal(b[k], a[k])
        assert b[k].flags.writeable
    raw = sidecar.write_sidecar(tmp_path / "raw.a3t", HEADER, a, compress=False)
    print(f"sidecar sizes: zlib {size} B, raw {raw} B")


def test_refuses_unstorable(tmp_path):
    from core.errors import InputError
    with pytest.raises(InputError):
        sidecar.write_sidecar(tmp_path / "x.a3t", HEADER, {"o": np.array(["a"], object)})
    with pytest.raises(InputError):
        sidecar.write_sidecar(tmp_path / "x.a3t", {"nan": float("nan")}, {})
    assert not os.listdir(tmp_path)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    d = tmp_path_factory.mktemp("small")
    p = d / "small.a3t"
    sidecar.write_sidecar(p, HEADER, _arrays(n=20))
    return p, p.read_bytes(), sidecar.read_sidecar(p)


def _expect_format_error(path):
    with pytest.raises(FormatError) as ei:
        sidecar.read_sidecar(path)
    assert str(path) in str(ei.value)
    return str(ei.value)


def test_random_byte_flips(small, tmp_path):
    _, data, _ = small
    rng = np.random.default_rng(42)
    bad = tmp_path / "flipped.a3t"
    positions = list(rng.integers(0, len(data), 95)) + [0, 8, 12, 16, len(data) - 1]
    for pos in positions:
        b = bytearray(data)
        b[pos] ^= int(rng.integers(1, 256))
        bad.write_bytes(bytes(b))
        _expect_format_error(bad)


def test_random_truncations(small, tmp_path):
    _, data, _ = small
    rng = np.random.default_rng(7)
    bad = tmp_path / "cut.a3t"
    lengths = list(rng.integers(0, len(data), 96)) + [0, 5, 23, len(data) - 1]
    for n in lengths:
        bad.write_bytes(data[:n])
        _expect_format_error(bad)


def test_trailing_garbage(small, tmp_path):
    _, data, _ = small
    bad = tmp_path / "long.a3t"
    bad.write_bytes(data + b"\0")
    _expect_format_error(bad)


def test_missing_file_and_wrong_magic(tmp_path):
    assert "not found" in _expect_format_error(tmp_path / "nope.a3t")
    p = tmp_path / "text.a3t"
    p.write_text("hello, this is not a sidecar at all\n")
    assert "magic" in _expect_format_error(p)


def test_newer_version(small, tmp_path):
    _, data, _ = small
    b = bytearray(data)
    struct.pack_into("<I", b, 8, sidecar.FORMAT_VERSION + 1)
    p = tmp_path / "new.a3t"
    p.write_bytes(bytes(b))
    msg = _expect_format_error(p)
    assert f"written by a newer version ({sidecar.FORMAT_VERSION + 1}) of aniso3dtex" in msg
    assert f"this reader knows up to {sidecar.FORMAT_VERSION}" in msg


def _rewrite(data, mutate):
    """Re-pack a valid file after editing its JSON: valid checksum, offsets shifted to match
    the new header length, so only the edit itself is wrong."""
    import hashlib, json
    hlen = struct.unpack_from("<Q", data, 16)[0]
    doc = json.loads(data[24:24 + hlen])
    orig = [e["offset"] for e in doc["arrays"]]
    delta = 0
    while True:
        for e, o in zip(doc["arrays"], orig):
            e["offset"] = o + delta
        mutate(doc)
        hb = json.dumps(doc).encode()
        if len(hb) - hlen == delta:
            break
        delta = len(hb) - hlen
        doc = json.loads(data[24:24 + hlen])
    body = data[:16] + struct.pack("<Q", len(hb)) + hb + data[24 + hlen:-32]
    return body + hashlib.sha256(body).digest()


def test_rewrite_helper_without_edit_is_valid(small, tmp_path):
    _, data, (h, a) = small
    p = tmp_path / "same.a3t"
    p.write_bytes(_rewrite(data, lambda d: d["arrays"][0].update(note="x")))
    h2, a2 = sidecar.read_sidecar(p)
    assert h2 == h and all(np.array_equal(a[k], a2[k]) for k in a)


@pytest.mark.parametrize("mutate,needle", [
    (lambda d: d["arrays"][0].update(dtype="|O"), "dtype"),
    (lambda d: d["arrays"][0].update(dtype="<c16"), "dtype"),
    (lambda d: d["arrays"][0].update(shape=[10 ** 6]), "needs"),
    (lambda d: d["arrays"][0].update(shape=[-1]), "shape"),
    (lambda d: d["arrays"][0].update(offset=10 ** 9), "outside"),
    (lambda d: d["arrays"][0].update(encoding="lz4"), "encoding"),
    (lambda d: d["arrays"].append(dict(d["arrays"][0])), "twice"),
    (lambda d: d.pop("arrays"), "lacks"),
    (lambda d: d.update(version=0), "disagree"),
])
def test_table_sanity_with_valid_checksum(small, tmp_path, mutate, needle):
    _, data, _ = small
    p = tmp_path / "table.a3t"
    p.write_bytes(_rewrite(data, mutate))
    assert needle in _expect_format_error(p)


def test_invalid_json_with_valid_checksum(small, tmp_path):
    import hashlib
    _, data, _ = small
    hlen = struct.unpack_from("<Q", data, 16)[0]
    body = bytearray(data[:-32])
    body[24] = ord("}")
    p = tmp_path / "json.a3t"
    p.write_bytes(bytes(body) + hashlib.sha256(body).digest())
    assert "JSON" in _expect_format_error(p)


def test_atomic_failed_replace_keeps_old_file(tmp_path, monkeypatch):
    p = tmp_path / "t.a3t"
    sidecar.write_sidecar(p, HEADER, _arrays(1))
    before = p.read_bytes()

    def boom(src, dst):
        raise OSError("disk on fire")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        sidecar.write_sidecar(p, {"other": 1}, _arrays(2))
    monkeypatch.undo()
    assert p.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["t.a3t"]


def test_atomic_failed_mid_write_keeps_old_file(tmp_path, monkeypatch):
    p = tmp_path / "t.a3t"
    sidecar.write_sidecar(p, HEADER, _arrays(1))
    before = p.read_bytes()
    real = sidecar._header_bytes
    calls = []

    def flaky(*a, **k):
        calls.append(1)
        if len(calls) > 1:
            raise KeyboardInterrupt  # even a BaseException must not leave a temp behind
        return real(*a, **k)

    monkeypatch.setattr(sidecar, "_header_bytes", flaky)
    with pytest.raises(KeyboardInterrupt):
        sidecar.write_sidecar(p, {"other": 1}, _arrays(2))
    assert p.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["t.a3t"]


def _with_table(tmp_path, edit):
    """A copy of a valid sidecar whose array table ``edit`` changed (checksum kept valid)."""
    p = tmp_path / "t.a3t"
    parts, table = sidecar._encode_arrays({"a": np.zeros(1000, np.float32)}, compress=True)
    edit(table)
    sidecar._write_file(p, HEADER, parts, table)
    return p


def test_declared_size_beyond_deflates_ratio_is_refused(tmp_path):
    """A zlib entry declaring more than deflate can expand its stored bytes to is refused from
    the table (nothing inflated)."""
    def edit(table):
        table[0]["shape"] = [table[0]["length"] * 2000 // 4]
        table[0]["nbytes"] = table[0]["shape"][0] * 4
    msg = _expect_format_error(_with_table(tmp_path, edit))
    assert "more than deflate can expand" in msg


def test_check_sees_the_declared_arrays_before_inflating(tmp_path, monkeypatch):
    p = tmp_path / "t.a3t"
    sidecar.write_sidecar(p, HEADER, _arrays(n=20))
    seen = {}

    def check(header, declared):
        seen.update(declared)
        raise FormatError("refused by the schema")

    monkeypatch.setattr(sidecar, "_inflate", lambda *a: pytest.fail("inflated"))
    with pytest.raises(FormatError, match="refused by the schema"):
        sidecar.read_sidecar(p, check)
    assert seen["voxels"] == ("<i8", (20,)) and seen["density"] == ("<f4", (20, 26))


def test_written_files_get_the_umask_mode(tmp_path):
    old = os.umask(0o027)
    try:
        sidecar.write_sidecar(tmp_path / "t.a3t", HEADER, _arrays(n=5))
    finally:
        os.umask(old)
    assert (tmp_path / "t.a3t").stat().st_mode & 0o777 == 0o640
    assert os.listdir(tmp_path) == ["t.a3t"]


def test_a_device_is_not_read(tmp_path):
    os.symlink("/dev/zero", tmp_path / "z.a3t")
    msg = _expect_format_error(tmp_path / "z.a3t")
    assert "character device, not a regular file" in msg


@pytest.mark.parametrize("level", [1, 4, 6])
def test_pieced_deflate_is_one_standard_zlib_stream(tmp_path, monkeypatch, level):
    # arrays of several pieces (and one piece plus a few bytes) compressed on threads must
    # still be one RFC 1950 stream each: zlib.decompress alone inflates it
    monkeypatch.setattr(sidecar, "DEFLATE_PIECE", 4096)
    rng = np.random.default_rng(3)
    a = {"codes": np.repeat(rng.integers(0, 400, 9_000, dtype=np.uint16), 3),
         "tail": np.arange(4096 + 5, dtype=np.uint8), "tiny": np.arange(7, dtype=np.uint8),
         "noise": rng.integers(0, 255, 20_000, dtype=np.uint8)}
    p = tmp_path / "p.a3t"
    sidecar.write_sidecar(p, HEADER, a, level=level)
    table = {e["name"]: e for e in sidecar.read_table(p)}
    data = p.read_bytes()
    for name in ("codes", "tail"):
        e = table[name]
        assert e["encoding"] == "zlib"
        z = data[e["offset"]: e["offset"] + e["length"]]
        assert zlib.decompress(z) == a[name].tobytes()
    assert table["noise"]["encoding"] == "raw"  # incompressible: stored as it is
    _, back = sidecar.read_sidecar(p)
    for k in a:
        assert np.array_equal(back[k], a[k])


def test_file_of_the_previous_writer_reads(tmp_path):
    # written by the one-shot zlib writer (before pieced deflate): still an exact read
    p = os.path.join(os.path.dirname(__file__), "data", "v1", "tree16_improved.a3t")
    header, arrays = sidecar.read_sidecar(p)
    assert header["kind"] == "improved" and len(arrays["voxels"]) == header["active_voxels"]
    sidecar.write_sidecar(tmp_path / "again.a3t", header, arrays)
    _, again = sidecar.read_sidecar(tmp_path / "again.a3t")
    assert list(again) == list(arrays)
    for k in arrays:
        assert again[k].dtype == arrays[k].dtype and np.array_equal(again[k], arrays[k])


def test_pieced_deflate_is_as_small_as_one_pass():
    # each piece is primed with the 32 kB window before it: at the real piece size the stream
    # is within 1 % of one zlib.compress of the whole buffer
    rng = np.random.default_rng(5)
    raw = np.repeat(rng.integers(0, 3000, 2 * sidecar.DEFLATE_PIECE // 6, dtype=np.uint16), 3)
    view = memoryview(raw.view(np.uint8))
    assert len(view) > 1.5 * sidecar.DEFLATE_PIECE
    for level in (1, 4):
        (z,) = sidecar._deflate_all([view], level)
        assert zlib.decompress(z) == raw.tobytes()
        assert len(z) <= 1.01 * len(zlib.compress(raw.tobytes(), level))


def test_arrays_that_barely_deflate_are_stored_raw_without_deflating_them(tmp_path, monkeypatch):
    # the decision is taken on a sample; a compressible array is still deflated, and both read back
    rng = np.random.default_rng(8)
    n = 8 * sidecar._SAMPLE
    a = {"f16": rng.lognormal(0, 2, n // 2).astype(np.float16),  # ~0.9 of its size deflated
         "codes": np.repeat(rng.integers(0, 50, n // 8, dtype=np.uint8), 8)}
    assert len(zlib.compress(a["f16"].tobytes(), 1)) > sidecar.RAW_ABOVE * a["f16"].nbytes
    seen = []
    real = sidecar._deflate_all
    monkeypatch.setattr(sidecar, "_deflate_all",
                        lambda raws, level, wanted=None: seen.append(list(wanted)) or real(raws, level, wanted))
    p = tmp_path / "r.a3t"
    sidecar.write_sidecar(p, HEADER, a)
    table = {e["name"]: e for e in sidecar.read_table(p)}
    assert table["f16"]["encoding"] == "raw" and table["codes"]["encoding"] == "zlib"
    assert seen == [[False, True]]  # the raw one was never deflated whole
    _, back = sidecar.read_sidecar(p)
    for k in a:
        assert np.array_equal(back[k], a[k])
