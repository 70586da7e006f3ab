"""Where a history lives: an SQLite file path, or a PostgreSQL database named by a libpq URI
(SPEC §4: ``postgresql://[user[:password]@][host][:port]/dbname``, ``?host=/socket/dir`` for
a Unix socket; ``postgres://`` too).

:func:`history_location` is the one parser every ``--history`` option and ``EPEC_HISTORY``
go through (a ``click.Path`` would collapse the URI's ``//``); :func:`display_history` is
the name an error message shows (the password, if any, replaced by ``***``).
"""

from __future__ import annotations

import os
from pathlib import Path

from epec_ground.base.errors import POSTGRES_SCHEMES, redact


def is_postgres(history: str | os.PathLike | None) -> bool:
    """Whether ``history`` names a PostgreSQL database (a ``postgresql://`` URI)."""
    return isinstance(history, str) and history.strip().lower().startswith(POSTGRES_SCHEMES)


def history_location(value: str | os.PathLike) -> str | Path:
    """The history ``value`` names: the URI (a str) for PostgreSQL, else a ``Path``."""
    if is_postgres(value):
        return str(value).strip()
    return Path(value)


def display_history(history: str | os.PathLike) -> str:
    """The history's name for a message: the path, or the URI without its password."""
    return redact(str(history)) if is_postgres(history) else os.fspath(history)
