"""One error family. Each carries a message a person can act on; only ``cli/`` turns it
into an exit code (DESIGN.md, conventions)."""

from __future__ import annotations

import os
import re
from pathlib import Path

#: A path longer than this is shown with its middle elided ("a/b/.../y/z"): one line stays
#: readable when a path is absurdly long (over the system's 4096-byte limit, say).
MAX_SHOWN_PATH_CHARS = 240


def shown_text(text: str) -> str:
    """``text`` as one line of a message, a report or a UTF-8 file can show it: control
    characters (newline, DEL...) escaped as ``\\n``, ``\\x7f``, and bytes that are not text in
    this locale (``surrogateescape``) as ``\\xNN``; printable text unchanged (so applying it
    twice changes nothing)."""
    text = str(text)
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else
                   (f"\\x{ord(c) - 0xDC00:02x}" if 0xDC80 <= ord(c) <= 0xDCFF
                    else c.encode("unicode_escape").decode("ascii")) for c in text)


#: The schemes of a PostgreSQL history URI (SPEC §4).
POSTGRES_SCHEMES = ("postgresql://", "postgres://")
_PASSWORD_PARAM = re.compile(r"([?&]password=)[^&#]*")


def redact(uri: str) -> str:
    """``uri`` with any password (in the authority or a ``password=`` parameter) shown as
    ``***``; the rest exactly as given (every message naming a history goes through it)."""
    scheme, sep, rest = uri.partition("://")
    if not sep:
        return uri
    authority, slash, tail = rest.partition("/")
    if "@" in authority:
        user, _, host = authority.rpartition("@")
        if ":" in user:
            authority = f"{user.split(':', 1)[0]}:***@{host}"
    tail = _PASSWORD_PARAM.sub(r"\1***", tail)
    return f"{scheme}{sep}{authority}{slash}{tail}"


def display_path(path: str | Path) -> str:
    """A path as one line of a message can show it: control characters (DEL, newline...)
    and bytes that are not text in this locale (``surrogateescape``) escaped, and an overlong
    path shortened in the middle with its length in bytes."""
    text = str(path)
    if text.lower().startswith(POSTGRES_SCHEMES):
        text = redact(text)                                 # never show a password
    text = shown_text(text)
    if len(text) > MAX_SHOWN_PATH_CHARS:
        size = len(os.fsencode(str(path))) if isinstance(path, str | Path) else len(text)
        half = MAX_SHOWN_PATH_CHARS // 2
        text = f"{text[:half]}...{text[-half:]} ({size} bytes)"
    return text


class EpecError(Exception):
    """Base of every error EPEC Ground raises on purpose.

    ``str(err)`` is a complete one-line message: what, where (file when known), why.
    """

    def __init__(self, message: str, *, path: str | Path | None = None):
        self.path = str(path) if path is not None else None
        self.reason = message
        shown = shown_text(message)      # one line, whatever names it quotes
        super().__init__(f"{display_path(self.path)}: {shown}" if self.path else shown)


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
