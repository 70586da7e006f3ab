"""Stale compiled code after an update in place: numba's cache is checked per source file.

A function compiled with ``cache=True`` is stored with the machine code of every compiled
function it calls and the value of every global constant it reads, but numba checks only
its own file's timestamp when it loads it: "Cache invalidation fails to recognize changes
in functions defined in a different file" (numba's documentation, "Cache limitations";
numba issue 1833). A checkout updated in place (``git pull`` on an editable install) whose
change is in ``kernels.py`` alone would go on running the old kernels inside
``detect._measure``, ``search._full_search`` and the rest, with no error: a fix to the
detector would not be in the detections.

``clear_stale_caches`` keeps a digest of the package's sources beside its caches (wherever
numba keeps them: ``__pycache__`` beside the sources, or ``NUMBA_CACHE_DIR``, or the user's
cache directory for a read-only install) and removes numba's files there whenever it
differs; numba then compiles afresh on the first call. A process that loads a cache file
while another removes it recompiles (numba treats a vanished data file as a miss). A
process that was already running when the sources changed compiles, and may save, its old
code: at its exit the digest is taken again and, if the sources changed under it, the
caches it may have written are removed too (a process killed outright cannot do that; the
next update's digest catches it).
"""

from __future__ import annotations

import atexit
import hashlib
import os
import sys
from collections.abc import Iterable
from pathlib import Path

#: The digest file, in each directory of numba's caches for a package.
STAMP_NAME = "numba-sources.sha256"
#: numba's cache files: the index and the compiled data of each function.
CACHE_SUFFIXES = (".nbi", ".nbc")


def sources_digest(sources: Iterable[Path]) -> str:
    """SHA-256 of the sources' names and contents, in name order."""
    digest = hashlib.sha256()
    for path in sorted(Path(p) for p in sources):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def cache_dirs(package_dir: Path) -> list[Path]:
    """Where numba keeps the caches of the package's compiled functions: ``__pycache__``
    beside the sources, and every other directory numba's own locator chose for a function
    of the package's imported modules (``NUMBA_CACHE_DIR``, or the user's cache directory
    when the package's is not writable)."""
    given = str(package_dir)
    package_dir = Path(package_dir).resolve()
    found = {package_dir / "__pycache__"}
    folders = (given, str(package_dir))          # a cheap test before resolving the path
    for module in list(sys.modules.values()):
        source = getattr(module, "__file__", None)
        if not isinstance(source, str) or not source.startswith(folders) or \
                Path(source).resolve().parent != package_dir:
            continue
        for value in list(vars(module).values()):
            path = getattr(getattr(value, "_cache", None), "_cache_path", None)
            if isinstance(path, str):
                found.add(Path(path))
    return sorted(found)


def _remove_caches(directory: Path) -> bool:
    removed = False
    if directory.is_dir():
        for path in directory.iterdir():
            if path.suffix in CACHE_SUFFIXES:
                path.unlink(missing_ok=True)
                removed = True
    return removed


def _write_stamp(directory: Path, digest: str) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    partial = directory / f"{STAMP_NAME}.{os.getpid()}"
    partial.write_text(digest + "\n")
    os.replace(partial, directory / STAMP_NAME)


def clear_stale_caches(package_dir: Path) -> bool:
    """Remove numba's cache files of the package in ``package_dir`` (``cache_dirs``) where
    its ``*.py`` sources have changed since they were written (module doc), and check again
    at this process's exit. Returns whether it removed any. A directory that cannot be
    written is left as it is."""
    package_dir = Path(package_dir)
    try:
        digest = sources_digest(package_dir.glob("*.py"))
    except OSError:
        return False
    removed = False
    directories = cache_dirs(package_dir)
    for directory in directories:
        try:
            stamp = directory / STAMP_NAME
            if stamp.is_file() and stamp.read_text().strip() == digest:
                continue
            removed = _remove_caches(directory) or removed
            _write_stamp(directory, digest)
        except OSError:
            continue
    atexit.register(_clear_if_changed_since, package_dir, digest, directories)
    return removed


def _clear_if_changed_since(package_dir: Path, digest: str, directories: list[Path]) -> None:
    """At exit: if the sources are no longer those this process imported, the caches it may
    have saved hold old code; remove them and the stamp (the next import writes it)."""
    try:
        if sources_digest(package_dir.glob("*.py")) == digest:
            return
    except OSError:
        return
    for directory in directories:
        try:
            _remove_caches(directory)
            (directory / STAMP_NAME).unlink(missing_ok=True)
        except OSError:
            continue
