"""Reading an untrusted file: the one place the package reads model files (.tir, checkpoints and
their sidecars) that a parameter, a profile or a command line names; and the one atomic write.

A name may lead anywhere: a FIFO (whose plain `open` blocks until someone writes to it), a device
such as /dev/zero (endless), a folder, a symlink swapped between a check and the open, or a huge
file. So the file is opened non-blocking (`O_NONBLOCK`: opening a FIFO returns at once), and every
check is made with `fstat` on the descriptor that is then read, never on the name, so nothing
can be swapped in between. Only a regular file within the size cap is read, and the read itself
is bounded too, in case the file grows after the check.

`write_atomic` writes a temporary file in the target's folder, fsyncs it and renames it over the
target, so a reader sees the old file or the new one, never half of either. It then fsyncs the folder
(`fsync_folder`): the rename lives in the folder's entry, and until that is on disk a power cut can
leave the old file, or on some filesystems no file, after the call returned (POSIX rename(2) and fsync(2)
promise nothing about the entry otherwise).

Pure standard library: importable from every layer.
"""
from __future__ import annotations

import os
import secrets
import stat
from pathlib import Path

_OPEN_FLAGS = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)


class FileRefused(ValueError):
    """The file cannot be read. The message says why, never what the file holds; callers prefix
    the path."""


def read_regular_file(path: str | os.PathLike[str], max_bytes: int) -> bytes:
    """The whole content of the regular file `path`, of at most `max_bytes` bytes; `FileRefused`
    for anything else (module docstring), without blocking."""
    try:
        fd = os.open(Path(path), _OPEN_FLAGS)
    except (OSError, ValueError) as err:  # ValueError: an embedded NUL in the name
        raise FileRefused(f"cannot read: {_why(err)}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise FileRefused(f"not a regular file ({_kind(st.st_mode)}); only regular files are read")
        if st.st_size > max_bytes:
            raise FileRefused(f"{st.st_size} bytes is larger than the {max_bytes} byte limit")
        chunks, size = [], 0
        while size <= max_bytes:
            chunk = os.read(fd, min(max_bytes + 1 - size, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    except OSError as err:
        raise FileRefused(f"cannot read: {_why(err)}") from None
    finally:
        os.close(fd)
    if size > max_bytes:
        raise FileRefused(f"larger than the {max_bytes} byte limit (it grew while being read)")
    return b"".join(chunks)


def write_atomic(path: str | os.PathLike[str], data: bytes, mode: int = 0o666) -> Path:
    """Write `data` to `path` atomically (module docstring). The file gets `mode` less the umask, as
    `open` would give it; the folder must exist. Returns `path`."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), mode)
    try:
        with os.fdopen(fd, "wb") as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    fsync_folder(path.parent)
    return path


def fsync_folder(folder: str | os.PathLike[str]) -> None:
    """Flush `folder`'s entries (a rename into it) to disk (module docstring). A platform or filesystem
    that cannot open or fsync a folder (Windows; some network mounts) keeps what it has: the file's own
    data were fsynced already."""
    try:
        fd = os.open(Path(folder), os.O_RDONLY | getattr(os, "O_DIRECTORY", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _why(err: BaseException) -> str:
    return getattr(err, "strerror", None) or type(err).__name__


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "some other kind of file"
