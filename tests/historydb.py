"""The history's two backends for the tests (issue 25): a fresh history per test on each.

``EPEC_TEST_POSTGRES`` names a PostgreSQL server (a libpq URI of a database to connect to
for ``CREATE DATABASE``; ``scripts/pg-test-server`` starts a throw-away one, as ``.ci/run``
does). Without it the PostgreSQL half is skipped, saying why; on CI (``CI=true``) it fails.
"""

from __future__ import annotations

import itertools
import os
import sqlite3
import uuid
from pathlib import Path

import pytest

from epec_ground.history.location import is_postgres

PG_ENV = "EPEC_TEST_POSTGRES"
BACKENDS = ("sqlite", "postgresql")
NO_SERVER = f"no PostgreSQL server: set {PG_ENV}, as .ci/run does (scripts/pg-test-server)"
_counter = itertools.count()


def admin_uri() -> str:
    """The server's URI, or skip (fail on CI) when none is configured."""
    uri = os.environ.get(PG_ENV, "").strip()
    if not uri:
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(f"CI=true but {NO_SERVER}")
        pytest.skip(NO_SERVER)
    return uri


def with_database(uri: str, dbname: str) -> str:
    """``uri`` naming the database ``dbname`` instead (everything else as given)."""
    scheme, sep, rest = uri.partition("://")
    authority, _slash, tail = rest.partition("/")
    _old, question, query = tail.partition("?")
    return f"{scheme}{sep}{authority}/{dbname}{question}{query}"


def _admin_execute(sql: str) -> None:
    import psycopg

    with psycopg.connect(admin_uri(), autocommit=True) as conn:
        conn.execute(sql)


def new_postgres_history(tag: str = "t") -> str:
    """A new, empty database on the test server: its URI (the database itself exists; the
    history schema is what ``History.open`` / ``--new-history`` creates)."""
    safe = "".join(c if c.isalnum() else "_" for c in tag.lower())[:20]
    name = f"epec_{safe}_{os.getpid()}_{next(_counter)}_{uuid.uuid4().hex[:6]}"
    _admin_execute(f'CREATE DATABASE "{name}" TEMPLATE template0')
    return with_database(admin_uri(), name)


def drop_postgres_history(uri: str) -> None:
    dbname = uri.partition("://")[2].partition("/")[2].partition("?")[0]
    try:
        _admin_execute(f'DROP DATABASE IF EXISTS "{dbname}" WITH (FORCE)')
    except Exception:     # the server stopped first: the temporary cluster goes anyway
        pass


def new_history(backend: str, folder: Path, name: str = "history.sqlite") -> Path | str:
    """A history location that does not exist yet (SQLite) or an empty database."""
    if backend == "sqlite":
        return folder / name
    return new_postgres_history(Path(name).stem)


def raw_connection(history: Path | str):
    """A connection for editing a history behind epec's back (tamper tests): sqlite3, or the
    PostgreSQL adapter speaking the same SQL (autocommit)."""
    if is_postgres(history):
        from epec_ground.history.postgres import PgConnection

        return PgConnection.connect(str(history), timeout_s=5.0)
    return sqlite3.connect(str(history), isolation_level=None)


def backend_of(history: Path | str) -> str:
    return "postgresql" if is_postgres(history) else "sqlite"


def database_name(uri: str) -> str:
    return uri.partition("://")[2].partition("/")[2].partition("?")[0]


def copy_history(source: Path | str, dest: Path | str | None = None) -> Path | str:
    """A copy of a (closed) history a test may write: SQLite's backup (safe with WAL) into
    ``dest``, or a new PostgreSQL database made from ``source`` as its template (dropped
    with the others at the end of the session's server)."""
    if not is_postgres(source):
        src, dst = sqlite3.connect(source), sqlite3.connect(dest)
        src.backup(dst)
        src.close()
        dst.close()
        return dest
    name = f"{database_name(source)[:40]}_c{next(_counter)}"
    _admin_execute(f'CREATE DATABASE "{name}" TEMPLATE "{database_name(source)}"')
    return with_database(str(source), name)
