"""Atomic file writes, bounded reads and content digests, shared by every writer and reader
(DESIGN.md: writes go to a temporary file in the same folder, then ``os.replace``; reads of a
file given by an operator check what it is before opening it and never read without bound).
"""

from __future__ import annotations

import errno
import glob
import hashlib
import json
import os
import socket
import stat
import tempfile
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path

from epec_ground.base.errors import EpecError, InputError, OutputError, display_path

#: Folders whose files are kernel or device interfaces even when ``stat`` calls them regular
#: (``/proc/kmsg`` says 0 bytes and a read blocks until the kernel logs): never an input.
PSEUDO_FILE_ROOTS = ("/proc", "/sys", "/dev")


def name_as_text(name: str) -> str | None:
    """A file or folder name as the text an uplink or the history can record: its bytes read
    as UTF-8 (so "é" is "é" even under ``LC_ALL=C``, where Python sees escaped bytes), or
    None when they are not UTF-8 or hold a control character (DEL, newline...)."""
    try:
        text = os.fsencode(name).decode("utf-8")
    except UnicodeDecodeError:
        return None
    return text if text.isprintable() else None


def path_text(path: str | Path) -> str:
    """A path as text a database or a UTF-8 file can hold: its bytes read as UTF-8, with
    any byte that is not UTF-8 written as ``\\xNN`` (Python's ``surrogateescape`` strings
    cannot be encoded; under ``LC_ALL=C`` every non-ASCII name is one)."""
    return os.fsencode(str(path)).decode("utf-8", errors="backslashreplace")


def os_reason(exc: OSError) -> str:
    """The reason an ``OSError`` gives, in words an operator acts on: a path over the
    system's limit and a full disk are named as such."""
    if exc.errno == errno.ENAMETOOLONG:
        return "path too long for this system (more than 4096 bytes, or a name over 255)"
    if exc.errno in (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)):
        return "no space left on the device (disk full or quota exceeded)"
    if exc.errno in (errno.EEXIST, errno.ENOTDIR) and isinstance(exc.filename,
                                                                 (str, bytes, os.PathLike)):
        blocker = _file_in_the_way(Path(os.fsdecode(exc.filename)))
        if blocker is not None:            # ``--out afile``: "File exists" said nothing
            return f"{display_path(blocker)} is a file, not a folder"
    return exc.strerror or str(exc)


def _file_in_the_way(path: Path) -> Path | None:
    """The nearest of ``path`` and its parents that exists and is not a folder (where a
    folder had to be made or entered), None when there is none."""
    for candidate in (path, *path.parents):
        try:
            if candidate.exists():
                return None if candidate.is_dir() else candidate
        except OSError:
            return None
    return None


#: Free space below which a write error is a full disk (SQLite needs a page or a -shm block).
FULL_DISK_BYTES = 64 << 10


def no_space_left(folder: str | Path) -> bool:
    """Whether the file system holding ``folder`` is full (less than ``FULL_DISK_BYTES``
    free for this user): what an I/O error that names no reason most likely means."""
    try:
        st = os.statvfs(folder)
    except (OSError, AttributeError):
        return False
    return st.f_bavail * st.f_frsize < FULL_DISK_BYTES


def file_kind(mode: int) -> str:
    """What a ``stat`` mode is, as a message says it ("a folder", "a named pipe"...)."""
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a named pipe"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a file"


def _refusal(what: str, text: str) -> str:
    return f"{what} {text}" if what else text


def regular_file_stat(path: str | Path, *, what: str = "",
                      error: type[EpecError] = InputError) -> os.stat_result:
    """``os.stat`` of ``path`` (links followed) when it resolves to an ordinary regular file;
    otherwise ``error`` naming what it is: a broken link, a folder, a pipe, a device, a
    socket, or a kernel file under ``/proc``, ``/sys``, ``/dev`` (nothing is opened)."""
    path = Path(path)
    try:
        st = os.stat(path)
    except OSError as exc:
        if exc.errno == errno.ENOENT and os.path.islink(path):
            raise error(_refusal(what, "is not a regular file (a broken link)"),
                        path=path) from exc
        raise error(_refusal(f"cannot read {what}".strip() + ":", os_reason(exc)),
                    path=path) from exc
    if not stat.S_ISREG(st.st_mode):
        raise error(_refusal(what, f"is not a regular file ({file_kind(st.st_mode)})"),
                    path=path)
    resolved = os.path.realpath(path)
    if any(resolved == root or resolved.startswith(root + "/") for root in PSEUDO_FILE_ROOTS):
        raise error(_refusal(what, f"is not a regular file (a kernel or device file, "
                                   f"{resolved})"), path=path)
    return st


def read_bounded(path: str | Path, *, max_bytes: int, what: str = "",
                 error: type[EpecError] = InputError, too_large: str | None = None) -> bytes:
    """The whole content of the regular file at ``path``, read so that nothing can hang.

    The resolved file type is checked before opening (``regular_file_stat``); the file is
    opened non-blocking, checked again on the open descriptor (the same file, still
    regular), and at most its ``stat`` size is read, never more than ``max_bytes`` (a larger
    file is refused unread, with ``too_large.format(size=...)`` as the reason when given).
    Every failure is ``error`` naming the path: the one reader every input goes through."""
    path = Path(path)
    st = regular_file_stat(path, what=what, error=error)
    if st.st_size > max_bytes:
        raise error(too_large.format(size=st.st_size) if too_large else _refusal(
            what, f"is {st.st_size} bytes, more than {max_bytes}"), path=path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) \
        | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        raise error(_refusal(f"cannot read {what}".strip() + ":", os_reason(exc)),
                    path=path) from exc
    try:
        opened = os.fstat(fd)
        if not stat.S_ISREG(opened.st_mode) or (opened.st_dev, opened.st_ino) != (
                st.st_dev, st.st_ino):
            raise error(_refusal(what, "changed while it was being opened; not read"),
                        path=path)
        size = min(opened.st_size, max_bytes)
        chunks, remaining = [], size
        while remaining > 0:
            block = os.read(fd, min(remaining, 1 << 22))
            if not block:
                break
            chunks.append(block)
            remaining -= len(block)
        return b"".join(chunks)
    except BlockingIOError as exc:
        raise error(_refusal(what, "would block when read (not an ordinary file)"),
                    path=path) from exc
    except OSError as exc:
        raise error(_refusal(f"cannot read {what}".strip() + ":", os_reason(exc)),
                    path=path) from exc
    finally:
        os.close(fd)


def write_failure(exc: OSError) -> str:
    """The reason a write failed, as a message says it: a full disk is "no space left on the
    device", whatever the platform's wording."""
    return f"cannot write: {os_reason(exc)}"


def _temporary_prefix(path: Path) -> str:
    """``.<name>.<pid>.``: the temporaries of one write are this process's own, so a
    concurrent process never removes a live one (see ``_remove_stale_temporaries``)."""
    return f".{path.name}.{os.getpid()}."


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old file or the whole new one.

    The bytes go to a temporary file in the same folder (named after this process), are
    flushed and fsynced, then renamed over ``path``, and the folder is fsynced so the rename
    itself survives a power loss. The file gets the mode a plain ``open`` would give it
    (0666 less the umask: teammates can read reports and uplinks), not ``mkstemp``'s private
    0600. Raises ``OutputError`` naming the path when it cannot be written ("no space left
    on the device" for a full disk).
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=_temporary_prefix(path), suffix=".tmp",
                                   dir=path.parent)
    except OSError as exc:
        raise OutputError(write_failure(exc), path=path) from exc
    try:
        with os.fdopen(fd, "wb") as fh:
            os.fchmod(fh.fileno(), 0o666 & ~current_umask())
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        _fsync_directory(path.parent)
    except OSError as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise OutputError(write_failure(exc), path=path) from exc
    _remove_stale_temporaries(path)


def current_umask() -> int:
    """The process umask, read without changing it where Linux shows it
    (``/proc/self/status``); elsewhere set and restored at once."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _fsync_directory(folder: Path) -> None:
    """Flush a folder's entries (a rename is durable only once its directory is); a no-op
    where directories cannot be opened (Windows)."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` runs on this host (True when it cannot be told)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError, OverflowError):
        return True       # someone else's process, or cannot tell: keep its file
    return True


def _remove_stale_temporaries(path: Path) -> None:
    """Delete the temporary files an earlier, killed write of ``path`` left beside it (a
    process killed between ``mkstemp`` and ``os.replace`` cannot clean up after itself).

    Only the temporaries of processes that no longer run are removed (their name carries
    the writer's pid): a concurrent writer of the same file keeps its live temporary."""
    for stale in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):
        pid_text = stale.name[len(path.name) + 2:].split(".", 1)[0]
        if pid_text.isdigit() and (int(pid_text) == os.getpid()
                                   or process_alive(int(pid_text))):
            continue
        try:
            stale.unlink()
        except OSError:
            pass


def atomic_write_text(path: str | Path, text: str) -> None:
    """``atomic_write_bytes`` for UTF-8 text."""
    atomic_write_bytes(path, text.encode("utf-8"))


def sha256_file(path: str | Path, chunk_bytes: int = 1 << 20) -> str:
    """Hex SHA-256 of a regular file's content (checked and opened as ``read_bounded``
    does: a path swapped for a pipe or a kernel file since it was read is refused, not
    waited on)."""
    regular_file_stat(path)
    digest = hashlib.sha256()
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0)
                     | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0))
    except OSError as exc:
        raise InputError(f"cannot read: {os_reason(exc)}", path=path) from exc
    with os.fdopen(fd, "rb") as fh:
        if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
            raise InputError("is not a regular file", path=path)
        while block := fh.read(chunk_bytes):
            digest.update(block)
    return digest.hexdigest()


# --- output folders: never through a link, one writer at a time, delete only our own files --

#: How long a second run on the same output folder waits for the first to finish it.
OUTPUT_LOCK_WAIT_S = 10.0
LOCK_FILE = ".epec-lock"
MANIFEST_FILE = ".epec-written.json"


def refuse_symlinked_folders(folder: str | Path, subfolders: Iterable[str] = (), *,
                             root: str | Path | None = None) -> None:
    """Raise ``OutputError`` when ``folder`` or one of its ``subfolders`` is a symbolic
    link, or, with ``root`` (the ``--out`` folder or ``./epec-out`` that ``folder`` lies
    under), any folder from ``root`` down to ``folder``: the tool writes (and deletes) only
    in folders that are what they are named, never in the folder a link points to (the
    folders above ``root`` are the operator's own)."""
    folder = Path(folder)
    levels = [folder]
    if root is not None:
        root = Path(root)
        try:
            parts = folder.relative_to(root).parts
        except ValueError:
            parts = ()
        levels = [root, *(root.joinpath(*parts[:k]) for k in range(1, len(parts) + 1))]
    for path in (*levels, *(folder / name for name in subfolders)):
        if path.is_symlink():
            raise OutputError("output folder is a symbolic link; EPEC never writes through "
                              f"one (to {display_path(os.readlink(path))}): give the real "
                              "folder", path=path)


@contextmanager
def folder_lock(folder: str | Path, *, wait_s: float | None = None) -> Iterator[None]:
    """Hold the output folder's lock (``flock`` on ``<folder>/.epec-lock``, which names the
    holder) for the ``with`` body. A second run on the same folder waits up to ``wait_s``
    (default ``OUTPUT_LOCK_WAIT_S``) for the first to finish, then raises ``OutputError``
    naming the holder (pid, host, since when). The lock goes with the process: a killed
    run never leaves it held."""
    import fcntl

    wait_s = OUTPUT_LOCK_WAIT_S if wait_s is None else wait_s
    folder = Path(folder)
    refuse_symlinked_folders(folder)
    path = folder / LOCK_FILE
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0)
                     | getattr(os, "O_CLOEXEC", 0), 0o644)
    except OSError as exc:
        raise OutputError(write_failure(exc), path=path) from exc
    try:
        deadline = time.monotonic() + wait_s
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    holder = os.pread(fd, 512, 0).decode("utf-8", "replace").strip()
                    raise OutputError(
                        f"output folder is in use by another run ({holder or 'holder unknown'}"
                        f"); waited {wait_s:g} s", path=folder) from None
                time.sleep(0.05)
        holder = (f"pid {os.getpid()} on {socket.gethostname()} since "
                  f"{datetime.now(UTC).strftime('%Y-%m-%dT%H:%M:%SZ')}")
        os.ftruncate(fd, 0)
        os.pwrite(fd, holder.encode("utf-8") + b"\n", 0)
        yield
    finally:
        os.close(fd)          # releases the flock


def read_manifest(folder: str | Path) -> dict[str, str]:
    """``{relative path: sha256}`` of the files the tool wrote in ``folder`` (empty when
    there is no readable manifest)."""
    try:
        data = json.loads(read_bounded(Path(folder) / MANIFEST_FILE, max_bytes=1 << 24))
    except (EpecError, ValueError):
        return {}
    files = data.get("files") if isinstance(data, dict) else None
    return {str(k): str(v) for k, v in files.items()} if isinstance(files, dict) else {}


def write_manifest(folder: str | Path, files: dict[str, str]) -> None:
    """Record which files the tool wrote in ``folder`` (atomically)."""
    atomic_write_text(Path(folder) / MANIFEST_FILE, json.dumps(
        {"schema": "epec-written/1", "files": dict(sorted(files.items()))}, indent=1) + "\n")


def remove_own_files(folder: str | Path, names: Iterable[str]) -> list[str]:
    """Delete those of ``names`` (paths relative to ``folder``) that the manifest says the
    tool wrote and that still hold exactly the bytes it wrote; a file put there by anyone
    else, or edited since, is left alone. Returns the names deleted."""
    folder = Path(folder)
    manifest = read_manifest(folder)
    removed = []
    for name in names:
        path = folder / name
        recorded = manifest.get(name)
        if recorded is None or path.is_symlink() or not path.is_file():
            continue
        try:
            if sha256_file(path) != recorded:
                continue
            path.unlink()
        except (EpecError, OSError):
            continue
        removed.append(name)
    return removed
