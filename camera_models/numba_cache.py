"""Stale compiled code after an update in place: numba's cache is checked per source file.

A function compiled with ``cache=True`` is stored with the machine code of every compiled
function it calls and the value of every global constant it reads, but numba checks only
its own file's timestamp when it loads it: "Cache invalidation fails to recognize changes
in functions defined in a different file" (numba's documentation, "Cache limitations";
numba issue 1833). A checkout updated in place (``git pull`` on an editable install) whose
change is in ``kernels.py`` alone would go on running the old kernels inside
``detect._measure``, ``search._full_search`` and the rest, with no error: a fix to the
detector would not be in the detections.

``clear_stale_caches`` keeps a digest of the sources whose compiled code is cached
together beside the caches and removes numba's files there whenever it differs; numba
then compiles afresh on the first call. A process that loads a cache file while another
removes it recompiles (numba treats a vanished data file as a miss).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable
from pathlib import Path

#: The digest file, in each package's ``__pycache__``.
STAMP_NAME = "numba-sources.sha256"
#: numba's cache files: the index and the compiled data of each function.
CACHE_SUFFIXES = (".nbi", ".nbc")


def sources_digest(sources: Iterable[Path]) -> str:
    """SHA-256 of the sources' names and contents, in name order."""
    digest = hashlib.sha256()
    for path in sorted(Path(p) for p in sources):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def clear_stale_caches(package_dir: Path) -> bool:
    """Remove numba's cache files in ``package_dir/__pycache__`` when the package's ``*.py``
    sources have changed since the caches were written (module doc). Returns whether it
    removed them. A cache directory that cannot be written (a read-only install, where the
    sources cannot change in place either) is left as it is."""
    package_dir = Path(package_dir)
    cache_dir = package_dir / "__pycache__"
    stamp = cache_dir / STAMP_NAME
    try:
        digest = sources_digest(package_dir.glob("*.py"))
        if stamp.is_file() and stamp.read_text().strip() == digest:
            return False
        removed = False
        if cache_dir.is_dir():
            for path in cache_dir.iterdir():
                if path.suffix in CACHE_SUFFIXES:
                    path.unlink(missing_ok=True)
                    removed = True
        cache_dir.mkdir(exist_ok=True)
        partial = cache_dir / f"{STAMP_NAME}.{os.getpid()}"
        partial.write_text(digest + "\n")
        os.replace(partial, stamp)
        return removed
    except OSError:
        return False
