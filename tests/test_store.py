"""The .vdb + .a3t pair: round trip through a fake texture kind, pair mismatch detection."""
import os
import sys
import types

import numpy as np
import pytest

import core
import core.vdb
import core.vdb_file
from core import schema, sidecar, store
from core.errors import FormatError
from core.grid import Grid


class FakeTexture:
    kind = "fake"

    def __init__(self, grid, voxels, arrays, params):
        self.grid, self.voxels, self.arrays, self.params = grid, voxels, arrays, params
        self.points = arrays["dens"].shape[1]

    @classmethod
    def from_arrays(cls, grid, voxels, arrays, params):
        return cls(grid, voxels, arrays, params)

    def to_arrays(self):
        return self.arrays

    def isotropic_density(self):
        return self.arrays["dens"].astype(np.float32).mean(axis=1)

    def mean_color(self):
        return self.arrays["kd"].astype(np.float32)


def make(seed=0, n=120, grid=None):
    grid = grid or Grid((-1.0, 0.5, 2.0), 0.125, (10, 11, 12))
    rng = np.random.default_rng(seed)
    voxels = np.sort(rng.choice(grid.size, n, replace=False)).astype(np.int64)
    arrays = {"dens": rng.random((n, 26)).astype(np.float16),
              "kd": rng.random((n, 3)).astype(np.float16),
              "normal_oct": rng.integers(0, 2**16, (n, 2), dtype=np.uint16)}
    return FakeTexture(grid, voxels, arrays, {"resolution": 10, "seed": seed})


FAKE_SCHEMA = {"dens": schema.Array((schema.F2,), ("V", "P")),
               "kd": schema.Array((schema.F2,), ("V", 3), "nonneg"),
               "normal_oct": schema.Array((schema.U2,), ("V", 2))}


@pytest.fixture
def fake_kind(monkeypatch):
    mod = types.ModuleType("core.textures")
    mod.KINDS = {"fake": FakeTexture}
    monkeypatch.setitem(schema.KINDS, "fake", FAKE_SCHEMA)
    monkeypatch.setitem(sys.modules, "core.textures", mod)
    monkeypatch.setattr(core, "textures", mod, raising=False)


def test_save_writes_only_beside_its_output(fake_kind, tmp_path, monkeypatch):
    """The system temp folder may be missing or read-only on a farm node: a save needs only
    the output's own folder."""
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "no such folder"))
    store.save(tmp_path / "tex", make())
    assert store.load(tmp_path / "tex", verify_vdb=True).params == make().params
    assert sorted(os.listdir(tmp_path)) == ["tex.a3t", "tex.vdb"]


def test_round_trip(fake_kind, tmp_path):
    t = make()
    sizes = store.save(tmp_path / "tex", t)
    assert set(sizes) == {str(tmp_path / "tex.vdb"), str(tmp_path / "tex.a3t")}
    assert all(os.path.getsize(p) == s for p, s in sizes.items())
    u = store.load(tmp_path / "tex", verify_vdb=True)
    assert isinstance(u, FakeTexture) and u.grid == t.grid and u.params == t.params
    assert np.array_equal(u.voxels, t.voxels)
    for k, a in t.arrays.items():
        assert u.arrays[k].dtype == a.dtype and np.array_equal(u.arrays[k], a)
    i = store.info(tmp_path / "tex")
    assert i["kind"] == "fake" and i["active_voxels"] == 120 and i["points"] == 26
    assert i["grid"] == t.grid.to_dict() and sum(i["bytes"].values()) == sum(sizes.values())
    print("sizes:", {os.path.basename(p): s for p, s in sizes.items()})


def test_vdb_from_another_bake(fake_kind, tmp_path):
    store.save(tmp_path / "a", make(1))
    store.save(tmp_path / "b", make(1))  # same content, different bake
    os.replace(tmp_path / "b.vdb", tmp_path / "a.vdb")
    with pytest.raises(FormatError, match="do not belong together"):
        store.load(tmp_path / "a")
    with pytest.raises(FormatError, match="do not belong together"):
        store.info(tmp_path / "a")


def test_torn_save_is_detected(fake_kind, tmp_path, monkeypatch):
    """A failure between the two renames leaves new VDB + old sidecar: load refuses."""
    store.save(tmp_path / "t", make(1))
    real = sidecar.commit
    calls = []

    def second_fails(tmp, path, **kw):
        calls.append(path)
        if len(calls) == 2:
            raise OSError("crash between renames")
        return real(tmp, path, **kw)

    with monkeypatch.context() as m:
        m.setattr(sidecar, "commit", second_fails)
        with pytest.raises(OSError):
            store.save(tmp_path / "t", make(2))
    assert sorted(os.listdir(tmp_path)) == ["t.a3t", "t.vdb"]  # no temp files
    with pytest.raises(FormatError, match="do not belong together"):
        store.load(tmp_path / "t")


def test_save_fsyncs_each_file_before_its_rename_and_the_folder_once_after(fake_kind, tmp_path,
                                                                         monkeypatch):
    """Durability of a save: each temp file is fsynced before it is renamed into place (a
    crash then cannot leave an empty file under the real name), and the folder is fsynced
    after the last rename (both renames durable when save returns) -- once: one folder sync
    covers both renames."""
    import stat

    events = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        st = os.fstat(fd)
        events.append(("fsync dir" if stat.S_ISDIR(st.st_mode) else "fsync file", st.st_ino))
        return real_fsync(fd)

    def replace(src, dst):
        events.append(("replace", os.stat(src).st_ino))
        return real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    store.save(tmp_path / "d", make())
    renames = [i for i, (what, _) in enumerate(events) if what == "replace"]
    assert len(renames) == 2
    for i in renames:
        ino = events[i][1]
        assert any(e == ("fsync file", ino) for e in events[:i]), events
    dirs = [i for i, (what, _) in enumerate(events) if what == "fsync dir"]
    assert dirs == [len(events) - 1] and dirs[0] > renames[-1], events
    assert events[-1][1] == os.stat(tmp_path).st_ino


def test_reader_racing_a_writer_reads_the_new_pair(fake_kind, tmp_path, monkeypatch):
    """A save that completes between the reader's sidecar read and its VDB read (the reader
    then holds the old sidecar and sees the new VDB): the pair ids differ once, the retry
    reads the new pair whole. A pair that still differs on the retry is refused."""
    store.save(tmp_path / "r", make(1))
    real = core.vdb.read_vdb_metadata
    calls = []

    def writer_in_between(path):
        calls.append(path)
        if len(calls) == 1:
            store.save(tmp_path / "r", make(2))
        return real(path)

    monkeypatch.setattr(core.vdb, "read_vdb_metadata", writer_in_between)
    u = store.load(tmp_path / "r")
    assert len(calls) == 2  # the first pass saw the mismatch
    assert u.params["seed"] == 2 and np.array_equal(u.voxels, make(2).voxels)

    def always_torn(path):  # each read sees a newer VDB than its sidecar: still refused
        store.save(tmp_path / "x", make(3))
        os.replace(tmp_path / "x.vdb", tmp_path / "r.vdb")
        return real(path)

    monkeypatch.setattr(core.vdb, "read_vdb_metadata", always_torn)
    with pytest.raises(FormatError, match="do not belong together"):
        store.load(tmp_path / "r")


def test_failure_before_renames_keeps_old_pair(fake_kind, tmp_path, monkeypatch):
    store.save(tmp_path / "t", make(1))
    before = {p: (tmp_path / p).read_bytes() for p in ("t.vdb", "t.a3t")}

    def boom(*a, **k):
        raise OSError("disk full")

    # either file's preparation failing (they are prepared at once, on two threads): the
    # error is raised, the other's temp file removed, the old pair kept
    real_write = core.vdb_file.write

    def vdb_boom(*a, **k):
        real_write(*a, **k)  # (the temp file exists by now)
        raise OSError("disk full in the VDB")

    for module, name, fake, message in ((sidecar, "prepare_sidecar", boom, "disk full"),
                                        (core.vdb_file, "write", vdb_boom, "in the VDB")):
        with monkeypatch.context() as m:
            m.setattr(module, name, fake)
            with pytest.raises(OSError, match=message):
                store.save(tmp_path / "t", make(2))
        assert {p: (tmp_path / p).read_bytes() for p in before} == before
        assert sorted(os.listdir(tmp_path)) == ["t.a3t", "t.vdb"]
        store.load(tmp_path / "t")


def test_failure_of_the_optional_arrays_keeps_old_pair(fake_kind, tmp_path, monkeypatch):
    """The sheets' and correlation's arrays are encoded on a worker of their own: their
    error reaches the caller, the VDB's temp file (written meanwhile) is removed and the
    old pair kept."""
    store.save(tmp_path / "t", make(1))
    before = {p: (tmp_path / p).read_bytes() for p in ("t.vdb", "t.a3t")}
    wrote = []
    real_write = core.vdb_file.write

    def counted_write(*a, **k):
        wrote.append(1)
        return real_write(*a, **k)

    def boom(sheets, n_voxels):
        raise OSError("no sheets today")

    texture = make(2)
    texture.sheets = object()  # any non-None: store._sheet_arrays is what encodes it
    monkeypatch.setattr(store, "_sheet_arrays", boom)
    monkeypatch.setattr(core.vdb_file, "write", counted_write)
    with pytest.raises(OSError, match="no sheets today"):
        store.save(tmp_path / "t", texture)
    assert wrote  # the VDB was prepared at the same time, and its temp file removed
    assert {p: (tmp_path / p).read_bytes() for p in before} == before
    assert sorted(os.listdir(tmp_path)) == ["t.a3t", "t.vdb"]


def test_interrupt_while_waiting_for_the_vdb(fake_kind, tmp_path, monkeypatch):
    """Ctrl-C while save waits for the VDB's worker (the sidecar done, the VDB still being
    written): KeyboardInterrupt reaches the caller, but only after the worker has finished,
    so no thread outlives save, neither temp file is left and the old pair stays whole."""
    import signal
    import threading
    import time

    store.save(tmp_path / "t", make(1))
    before = {p: (tmp_path / p).read_bytes() for p in ("t.vdb", "t.a3t")}
    # events, not sleeps: under load a sleep did not guarantee the main thread was waiting
    waiting, handled = threading.Event(), threading.Event()
    main = threading.main_thread().ident
    real_wait, real_write = store._wait_shielded, core.vdb_file.write
    worker = []

    def flag_then_wait(job):
        waiting.set()
        return real_wait(job)

    def interrupt(signum, frame):
        handled.set()
        raise KeyboardInterrupt

    def interrupted_write(*a, **k):
        worker.append(threading.current_thread())
        digest = real_write(*a, **k)
        assert waiting.wait(60)  # the sidecar is done and save waits for this thread
        signal.pthread_kill(main, signal.SIGINT)
        assert handled.wait(60)  # the interrupt reached the main thread while it waited
        time.sleep(0.5)  # still writing: a save that did not wait would return before this
        return digest

    monkeypatch.setattr(store, "_wait_shielded", flag_then_wait)
    monkeypatch.setattr(core.vdb_file, "write", interrupted_write)
    previous = signal.signal(signal.SIGINT, interrupt)
    try:
        with pytest.raises(KeyboardInterrupt):
            store.save(tmp_path / "t", make(2))
    finally:
        signal.signal(signal.SIGINT, previous)
    assert handled.is_set() and worker and not worker[0].is_alive()
    assert sorted(os.listdir(tmp_path)) == ["t.a3t", "t.vdb"]
    assert {p: (tmp_path / p).read_bytes() for p in before} == before


def test_interrupt_while_starting_the_second_worker(fake_kind, tmp_path, monkeypatch):
    """Ctrl-C while save submits its second job (starting a thread waits on a lock, which a
    signal interrupts), the VDB's job already running: KeyboardInterrupt reaches the caller
    and the VDB's temp file, finished after the interrupt, is removed too."""
    from concurrent.futures import ThreadPoolExecutor

    store.save(tmp_path / "t", make(1))
    before = {p: (tmp_path / p).read_bytes() for p in ("t.vdb", "t.a3t")}
    real_submit = ThreadPoolExecutor.submit
    submitted = []

    def interrupted_submit(self, fn, *a, **k):
        future = real_submit(self, fn, *a, **k)
        submitted.append(fn.__name__)
        if fn.__name__ == "extra_arrays":  # queued, but the interrupt loses its future
            raise KeyboardInterrupt
        return future

    monkeypatch.setattr(ThreadPoolExecutor, "submit", interrupted_submit)
    with pytest.raises(KeyboardInterrupt):
        store.save(tmp_path / "t", make(2))
    monkeypatch.undo()
    assert "prepare_vdb" in submitted  # the VDB's job was running when the interrupt came
    assert sorted(os.listdir(tmp_path)) == ["t.a3t", "t.vdb"]
    assert {p: (tmp_path / p).read_bytes() for p in before} == before


def test_interrupt_while_starting_the_first_worker(fake_kind, tmp_path, monkeypatch):
    """Ctrl-C inside the first submit, its job already queued (the interrupt loses the
    VDB's future): KeyboardInterrupt reaches the caller, the old pair stays and the temp
    file the VDB's worker finishes afterwards is removed too."""
    from concurrent.futures import ThreadPoolExecutor

    store.save(tmp_path / "t", make(1))
    before = {p: (tmp_path / p).read_bytes() for p in ("t.vdb", "t.a3t")}
    real_submit = ThreadPoolExecutor.submit

    def interrupted_submit(self, fn, *a, **k):
        real_submit(self, fn, *a, **k)
        raise KeyboardInterrupt  # queued, but its future never reaches save

    monkeypatch.setattr(ThreadPoolExecutor, "submit", interrupted_submit)
    with pytest.raises(KeyboardInterrupt):
        store.save(tmp_path / "t", make(2))
    monkeypatch.undo()
    assert sorted(os.listdir(tmp_path)) == ["t.a3t", "t.vdb"]
    assert {p: (tmp_path / p).read_bytes() for p in before} == before


def test_missing_partner_and_unknown_kind(fake_kind, tmp_path):
    store.save(tmp_path / "t", make(1))
    os.remove(tmp_path / "t.vdb")
    with pytest.raises(FormatError, match="t.vdb"):
        store.load(tmp_path / "t")
    t = make(1)
    t.kind = "mystery"
    store.save(tmp_path / "m", t)
    with pytest.raises(FormatError, match="unknown texture kind 'mystery'"):
        store.load(tmp_path / "m")


def test_grid_mismatch_detected(fake_kind, tmp_path):
    store.save(tmp_path / "t", make(1))
    h, a = sidecar.read_sidecar(tmp_path / "t.a3t")
    h["grid"]["h"] = 0.25
    sidecar.write_sidecar(tmp_path / "t.a3t", h, a)
    with pytest.raises(FormatError, match="do not belong together"):
        store.load(tmp_path / "t")


@pytest.mark.parametrize("kind", ["isotropic", "basic", "improved"])
def test_real_texture_round_trip(tmp_path, kind):
    from core import samples, textures
    from core.bake import BakeSettings, bake

    mesh = samples.make_tree(seed=0, polygons=300)
    lo, hi = mesh.validate().bounds()
    tex = bake(mesh, Grid.from_bounds(lo, hi, 12), BakeSettings(kind=kind)).texture
    store.save(tmp_path / kind, tex)
    back = store.load(tmp_path / kind, verify_vdb=True)
    assert type(back) is textures.KINDS[kind] and back.grid == tex.grid
    assert np.array_equal(back.voxels, tex.voxels) and back.params == tex.params
    a, b = tex.to_arrays(), back.to_arrays()
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    v = core.vdb.read_vdb(tmp_path / f"{kind}.vdb")
    assert np.array_equal(v["density"], np.asarray(tex.isotropic_density(), np.float32))
    assert np.array_equal(v["color"], np.asarray(tex.mean_color(), np.float32))


def _whitened(tex):
    """A copy of ``tex`` with every Kd and Ks set to 1 (for the colour error bound)."""
    import copy

    white = copy.copy(tex)
    for name in ("kd", "kd_back", "r_kd", "ks", "r_ks"):
        if hasattr(tex, name):
            setattr(white, name, np.ones_like(getattr(tex, name)))
    return white


@pytest.mark.parametrize("kind", ["isotropic", "basic", "improved"])
def test_round_trip_evaluations_within_dtype_bound(tmp_path, kind):
    """bake -> save -> load evaluates the same, within what the stored dtypes allow:
    density within 1e-3 of the voxel's isotropic density scale (float16 areas: 2^-11 relative;
    16-bit octahedral normals: < 1e-4 in a cosine) plus 1e-6 absolute (float16 subnormals below
    6e-5 are spaced 6e-8; a voxel sums at most a few dozen of them), radiance within 0.0045 of the same
    geometry's radiance with Kd = Ks = 1 (8-bit sRGB colours: half a code step is at most
    0.0045 in linear; 8-bit Ks: 0.002) plus 1e-2 relative (float16 S and n: n = 20 +- 0.01
    moves (R.V)^n by < 1 %)."""
    from core import samples
    from core.bake import BakeSettings, bake

    mesh = samples.make_tree(seed=1, polygons=2000)
    lo, hi = mesh.validate().bounds()
    tex = bake(mesh, Grid.from_bounds(lo, hi, 16), BakeSettings(kind=kind)).texture
    store.save(tmp_path / kind, tex)
    back = store.load(tmp_path / kind)
    rng = np.random.default_rng(5)
    dirs = rng.normal(size=(64, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    scale = tex.isotropic_density()[:, None] * 4.0
    assert np.all(np.abs(back.density(dirs) - tex.density(dirs)) <= 1e-3 * scale + 1e-6)
    view = rng.normal(size=(tex.n_voxels, 3))
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    light = rng.normal(size=(tex.n_voxels, 3))
    light /= np.linalg.norm(light, axis=1, keepdims=True)
    irr = np.full((tex.n_voxels, 3), 3.0)
    a = tex.radiance(view, light, irr)
    b = back.radiance(view, light, irr)
    white = _whitened(tex).radiance(view, light, irr)
    assert np.all(np.abs(b - a) <= 0.0045 * white + 1e-2 * np.abs(a) + 1e-6)
    assert np.abs(b - a).max() > 0  # the dtypes do lose something: the bound is what we test


@pytest.mark.parametrize("kind,spoil", [
    ("improved", lambda a: a.pop("tint")),
    ("improved", lambda a: a.__setitem__("count", a["count"] + 1)),
    ("improved", lambda a: a.__setitem__("material", a["material"] + 50)),
    ("basic", lambda a: a.__setitem__("rho", a["rho"][:, :-1])),
    ("isotropic", lambda a: a.__setitem__("kd", a["kd"][:-1])),
])
def test_intact_but_inconsistent_sidecar_is_refused(tmp_path, monkeypatch, kind, spoil):
    """A checksummed sidecar whose arrays don't fit its kind (a buggy writer, not a bit flip)
    gives a FormatError naming the file and the array, never an IndexError from deep inside."""
    from core import samples, textures
    from core.bake import BakeSettings, bake

    mesh = samples.make_tree(seed=0, polygons=300)
    lo, hi = mesh.validate().bounds()
    tex = bake(mesh, Grid.from_bounds(lo, hi, 10), BakeSettings(kind=kind)).texture
    cls = textures.KINDS[kind]
    good = cls.to_arrays

    def spoiled(self):
        a = dict(good(self))
        spoil(a)
        return a

    monkeypatch.setattr(cls, "to_arrays", spoiled)
    store.save(tmp_path / "t", tex)
    monkeypatch.setattr(cls, "to_arrays", good)
    with pytest.raises(FormatError, match=r"t\.a3t"):
        store.load(tmp_path / "t")


def test_pair_of_the_previous_writer_loads_and_saves_identically(tmp_path):
    # tests/data/v1: a 16^3 improved bake of make_tree(seed=0, polygons=2000) saved by the
    # writer before blocked oct-encoding, pieced deflate and shared VDB slabs. It loads (VDB
    # verified), and saving what was loaded gives the same sidecar arrays bit for bit.
    old = os.path.join(os.path.dirname(__file__), "data", "v1", "tree16_improved")
    tex = store.load(old, verify_vdb=True)
    store.save(tmp_path / "again", tex)
    _, before = sidecar.read_sidecar(old + ".a3t")
    _, after = sidecar.read_sidecar(str(tmp_path / "again") + ".a3t")
    assert list(after) == list(before)
    for k in before:
        assert after[k].dtype == before[k].dtype and np.array_equal(after[k], before[k]), k
    vb, va = core.vdb.read_vdb(old + ".vdb"), core.vdb.read_vdb(str(tmp_path / "again") + ".vdb")
    for k in ("ijk", "index"):
        assert np.array_equal(va[k], vb[k]), k
    for k in ("density", "color"):  # recomputed from the stored float16 / 8-bit payload
        assert np.allclose(va[k], vb[k], rtol=2e-3, atol=1e-6), k
    assert store.load(tmp_path / "again", verify_vdb=True).voxels.tolist() == tex.voxels.tolist()
