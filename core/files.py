"""Reading input files safely: regular files only, read to their stat size, never more.

Every file the core reads (mesh, MTL, texture image, ``.vdb``, ``.a3t``, scene.json) goes
through :func:`check_regular` or :func:`read_bytes`. A FIFO, a device (``ln -s /dev/zero
x.a3t``), a socket or a folder is refused with one line before anything is read: a FIFO
would block for ever, ``/dev/zero`` would be read until memory runs out. ``read_bytes``
opens with ``O_NONBLOCK`` (so even a FIFO swapped in after the check cannot block the
open), checks the *opened* descriptor with ``fstat`` (no race between check and read) and
reads at most the size ``fstat`` reported, so a file that grows while it is read cannot
make us read without end.

Writes go through :func:`temp_path` + :func:`commit` (or :func:`write_atomic`): a temp file
in the target's folder, renamed over the target when complete, with the mode a plain
``open`` would give under the umask. A writer killed mid-write leaves its temp file; the next
write to the same target removes it (:func:`remove_stale_temps`).
"""
from __future__ import annotations

import contextlib
import os
import stat

from .errors import InputError

_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"))


def _kind(mode: int) -> str:
    for test, name in _KINDS:
        if test(mode):
            return name
    return "not a regular file"


def _check_mode(path, st, what, error):
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{path}: the {what} is {_kind(st.st_mode)}, not a regular file")


def check_regular(path, what: str = "file", error=InputError) -> os.stat_result:
    """``os.stat`` of ``path`` (symlinks followed) if it is a regular file; otherwise raise
    ``error`` naming the path and what it is instead (missing, a folder, a FIFO, a device)."""
    path = os.fspath(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    _check_mode(path, st, what, error)
    return st


def missing(path) -> bool:
    """True if nothing is at ``path`` (a dangling symlink included). A symlink loop or an
    unreadable folder is not missing: :func:`check_regular` then says what is wrong with it
    (``Path.exists`` says False for those too)."""
    try:
        os.stat(path)
    except FileNotFoundError:
        return True
    except OSError:
        return False
    return False


def read_bytes(path, what: str = "file", limit: int | None = None, error=InputError) -> bytearray:
    """The whole content of the regular file ``path`` (a bytearray: read in place, one copy);
    at most ``limit`` bytes are accepted (a larger file raises ``error`` before it is read)."""
    path = os.fspath(path)
    check_regular(path, what, error)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0) \
        | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        raise error(f"{path}: cannot open the {what} ({exc.strerror or exc})") from None
    try:
        st = os.fstat(fd)
        _check_mode(path, st, what, error)  # what was opened, not what was checked
        size = st.st_size
        if limit is not None and size > limit:
            raise error(f"{path}: the {what} is {size} bytes, more than the {int(limit)} accepted")
        buf = bytearray(size)  # one copy in memory, filled in place
        view, pos = memoryview(buf), 0
        with open(fd, "rb", buffering=0, closefd=False) as f:
            while pos < size:
                n = f.readinto(view[pos:])
                if not n:
                    break  # shrank while being read: what is there is what we got
                pos += n
        del view
        if pos < size:
            del buf[pos:]
        return buf
    except OSError as exc:
        raise error(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    finally:
        os.close(fd)


def read_text(path, what: str = "file", limit: int | None = None, error=InputError) -> str:
    """:func:`read_bytes` decoded as UTF-8 (a leading byte-order mark, as Windows editors
    write, is dropped); anything else raises ``error`` naming the byte."""
    data = read_bytes(path, what, limit, error)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        at = exc.start + len(data) - len(exc.object)  # (the offset in the file, BOM included)
        raise error(f"{os.fspath(path)}: the {what} is not UTF-8 text "
                    f"(byte {at}: {bytes(data[at:at + 1])!r})") from None


# -- writing: temp file, then rename ------------------------------------------------------------

#: A temp file of ours is ``.NAME.HOST.PID.RANDOM.tmp`` beside ``NAME``: the host and pid tell
#: the next writer whether its owner still runs.
TEMP_SUFFIX = ".tmp"
#: A temp file of another host, or of a pid we cannot check, is stale after this long.
STALE_SECONDS = 24 * 3600


def check_target(path, what: str = "output file") -> None:
    """Refuse, before any work, a target that is an existing folder: the final rename would
    fail after the work was done (and, for a pair, after its other file was replaced)."""
    if os.path.isdir(path):
        raise InputError(f"{os.fspath(path)}: the {what} to write is an existing folder; "
                         f"choose another name")


def _host() -> str:
    import socket

    return "".join(c if c.isalnum() or c in "-_" else "_" for c in socket.gethostname()) or "host"


def file_mode() -> int:
    """The mode a new file gets under the process's umask (0o666 & ~umask), as ``open`` would
    give it; ``mkstemp`` always makes 0o600."""
    try:
        with open("/proc/self/status") as f:  # Linux >= 4.7: no umask round trip
            for line in f:
                if line.startswith("Umask:"):
                    return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def _temp_prefix(path: str) -> str:
    return "." + os.path.basename(path) + "."


def remove_stale_temps(path) -> int:
    """Remove temp files left beside ``path`` by writers that died (kill -9, power cut):
    those of this host whose pid is gone, and any older than ``STALE_SECONDS``. Returns how
    many were removed. A live writer's temp is never touched."""
    import re
    import time

    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    prefix = _temp_prefix(path)
    # the random part exactly as mkstemp makes it (8 of [a-z0-9_]): a user's own file that
    # merely looks like ``.NAME.x.1.y.tmp`` is not ours to delete
    pattern = re.compile(re.escape(prefix) + r"(?P<host>[^.]+)\.(?P<pid>\d+)\.[a-z0-9_]{8}"
                         + re.escape(TEMP_SUFFIX) + r"(\.\w+)?$")
    removed = 0
    try:
        names = [n for n in os.listdir(directory) if n.startswith(prefix)]
    except OSError:
        return 0
    host, now = _host(), time.time()
    for name in names:
        m = pattern.match(name)
        if m is None:
            continue
        full = os.path.join(directory, name)
        try:
            st = os.lstat(full)
        except OSError:
            continue
        if not stat.S_ISREG(st.st_mode):
            continue
        stale = now - st.st_mtime > STALE_SECONDS
        if not stale and m["host"] == host:
            pid = int(m["pid"])
            if pid != os.getpid():
                try:
                    os.kill(pid, 0)
                except ProcessLookupError:
                    stale = True
                except OSError:
                    pass  # exists (another user's): alive
        if stale:
            try:
                os.unlink(full)
                removed += 1
            except OSError:
                pass
    return removed


@contextlib.contextmanager
def temp_path(path, keep_suffix: bool = False):
    """Yield a fresh temp file name next to ``path`` (mode as the umask gives new files);
    remove it if the block raises. Stale temps of ``path`` are removed first. ``keep_suffix``:
    the temp name ends in ``path``'s suffix too (writers that choose a format by it)."""
    import tempfile

    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    remove_stale_temps(path)
    ext = os.path.splitext(path)[1] if keep_suffix else ""
    if not ext[1:].isalnum():
        ext = ""
    fd, tmp = tempfile.mkstemp(prefix=f"{_temp_prefix(path)}{_host()}.{os.getpid()}.",
                               suffix=TEMP_SUFFIX + ext, dir=directory)
    try:
        os.fchmod(fd, file_mode())
    except (OSError, AttributeError):
        pass
    finally:
        os.close(fd)
    try:
        yield tmp
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def commit(tmp, path, sync_dir: bool = True) -> None:
    """Rename a fully written, fsynced temp file over ``path``; on failure remove the temp.
    Then the folder is fsynced (the rename made durable) unless ``sync_dir`` is False: a
    writer renaming several files into one folder syncs it once, after the last."""
    try:
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    if sync_dir:
        fsync_dir(os.path.dirname(os.path.abspath(path)))


def fsync_dir(directory) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return  # e.g. Windows: directories cannot be opened; rename durability is the OS's
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_atomic(path, write, keep_suffix: bool = False) -> None:
    """``write(tmp)`` fills a temp file beside ``path``, which then replaces ``path``."""
    with temp_path(path, keep_suffix) as tmp:
        write(tmp)
        commit(tmp, path)
