"""Inputs found by content (SPEC §5, issue 25 item 4): review from anywhere.

An uplink's ``provenance.inputs`` name each product and targets file by its path as
``epec-correct`` saw it and its sha256. A review on another workstation, or after the
downlink archive moved, finds them by sha256 under the archive roots (``--downlink-root
DIR``, repeatable, then ``EPEC_ARCHIVE``, a ``:``-separated list), then in the downlink
folder the history records and at the recorded path. An input found nowhere is one reason
naming it and where it was looked for.

The roots are listed once per review run (one walk each, file names and sizes only); a
file is hashed only when its name is the one an input records, and each hash is kept for
the run: a review never hashes a whole archive.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from pathlib import Path

ARCHIVE_ENV = "EPEC_ARCHIVE"



def content_sha256(path: Path) -> str | None:
    """The digest provenance records for the input at ``path``, read now: the file's
    sha256, or for a lab image its product's (image and sidecar together,
    ``downlink.lab.product_sha256``); None when it is not a readable regular file."""
    from epec_ground.base.errors import EpecError
    from epec_ground.base.fileio import sha256_file
    from epec_ground.downlink.lab import LAB_IMAGE_SUFFIXES, lab_file_sha256

    try:
        if not path.is_file():
            return None
        if path.suffix.lower() in LAB_IMAGE_SUFFIXES:
            return lab_file_sha256(path)
        return sha256_file(path)
    except (EpecError, OSError):
        return None

class Archive:
    """The archive roots of one review run, indexed on first use."""

    def __init__(self, roots: Sequence[str | Path] = (), *, env: str | None = None):
        self.given = [Path(r) for r in roots]
        env = os.environ.get(ARCHIVE_ENV, "") if env is None else env
        self.from_env = [Path(r) for r in env.split(":") if r]
        self._by_name: dict[str, list[Path]] | None = None
        self._sha256: dict[Path, str | None] = {}

    @property
    def roots(self) -> list[Path]:
        return self.given + self.from_env

    def _index(self) -> dict[str, list[Path]]:
        """File name -> paths under the roots (one walk per root, links not followed)."""
        if self._by_name is None:
            self._by_name = {}
            for root in self.roots:
                for folder, _dirs, files in os.walk(root):
                    for name in files:
                        self._by_name.setdefault(name, []).append(Path(folder) / name)
        return self._by_name

    def sha256(self, path: Path) -> str | None:
        """The file's sha256 (once per run), None when it is not a readable regular file.
        A lab image's is its product's digest, image and sidecar together
        (``downlink.lab.product_sha256``: what provenance records for it)."""
        if path not in self._sha256:
            self._sha256[path] = content_sha256(path)
        return self._sha256[path]

    def find(self, name: str, sha256: str, candidates: Sequence[Path] = ()) -> Path | None:
        """The file holding ``sha256``: under the roots by its ``name``, then among
        ``candidates`` (the recorded folder, the recorded path); None when none holds it."""
        for path in [*self._index().get(name, ()), *candidates]:
            if self.sha256(path) == sha256:
                return path
        return None

    def not_found(self, what: str, name: str, sha256: str,
                  candidates: Sequence[Path] = ()) -> str:
        """The reason for an input found nowhere: what, and where it was looked for."""
        places = []
        if self.given:
            places.append("under --downlink-root " + ", ".join(str(r) for r in self.given))
        if self.from_env:
            places.append(f"under {ARCHIVE_ENV} " + ", ".join(str(r) for r in self.from_env))
        if not self.roots:
            places.append(f"in no archive root (give --downlink-root DIR or {ARCHIVE_ENV})")
        places += [f"at {c}" + ("" if self.sha256(c) is None else
                                " (a file there is not the one the uplink was made from: "
                                "its sha256 differs)") for c in candidates]
        return (f"{what} {name} (sha256 {sha256[:12]}…) not found: looked "
                + "; ".join(places))


_active: Archive | None = None


def active() -> Archive:
    """The archive of the running review (``EPEC_ARCHIVE`` alone when none was set up)."""
    global _active
    env = os.environ.get(ARCHIVE_ENV, "")
    if _active is None or (not _active.given and _active.from_env != [
            Path(r) for r in env.split(":") if r]):
        _active = Archive()
    return _active


@contextlib.contextmanager
def use(archive: Archive) -> Iterator[Archive]:
    """Make ``archive`` the one reviews look in, for the ``with`` block."""
    global _active
    before, _active = _active, archive
    try:
        yield archive
    finally:
        _active = before
