"""One error family. Each carries a message a person can act on; only ``cli/`` turns it
into an exit code (DESIGN.md, conventions)."""

from __future__ import annotations

from pathlib import Path


class EpecError(Exception):
    """Base of every error EPEC Ground raises on purpose.

    ``str(err)`` is a complete one-line message: what, where (file when known), why.
    """

    def __init__(self, message: str, *, path: str | Path | None = None):
        self.path = str(path) if path is not None else None
        self.reason = message
        super().__init__(f"{self.path}: {message}" if self.path else message)


class InputError(EpecError):
    """An input product, sidecar, targets file or uplink cannot be used as given."""


class ConfigError(EpecError):
    """The configuration is invalid."""


class UnreachableError(EpecError):
    """The arm cannot reach a pose (out of reach, approach not achievable, joint limit)."""


class DetectionError(EpecError):
    """The fiducial cannot be searched for (outside the image, behind the camera...)."""


class HistoryError(EpecError):
    """The mission history database is unusable (corrupt, locked, newer schema)."""


class TamperError(EpecError):
    """An uplink or approval file does not match its digest."""


class OutputError(EpecError):
    """An output cannot be written (permissions, disk)."""
