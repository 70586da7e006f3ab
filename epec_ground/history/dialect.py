"""What differs between the history's two backends, behind one set of functions taking the
connection (an ``sqlite3.Connection`` or a :class:`~epec_ground.history.postgres.PgConnection`):
the catalogue (``sqlite_master`` / ``PRAGMA table_info`` or ``pg_catalog``), rows read by
name, the per-row text the hash chain hashes, and rolling back.

Everything else is the same SQL on both (``postgres.translate`` spells it for PostgreSQL).
"""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Mapping, Sequence
from typing import Any

#: The same row text on both backends: the hash chain's expression (``chain._row_text_sql``)
#: is evaluated by SQLite itself, over the values PostgreSQL returned, in an in-memory
#: database private to the thread.
_scratch = threading.local()


def is_postgres(conn: Any) -> bool:
    """Whether ``conn`` is a PostgreSQL history connection."""
    return getattr(conn, "dialect", "sqlite") == "postgresql"


def table_columns(conn: Any) -> dict[str, list[str]]:
    """Every table of the history (SQLite's own and the R*Tree's shadow tables left out on
    both) and its columns in declaration order, by table name in binary order."""
    if is_postgres(conn):
        rows = conn.execute(
            "SELECT c.relname, a.attname FROM pg_catalog.pg_class c "
            "JOIN pg_catalog.pg_namespace n ON n.oid = c.relnamespace "
            "JOIN pg_catalog.pg_attribute a ON a.attrelid = c.oid "
            "WHERE n.nspname = current_schema() AND c.relkind IN ('r', 'p') "
            "AND a.attnum > 0 AND NOT a.attisdropped ORDER BY c.relname, a.attnum").fetchall()
        out: dict[str, list[str]] = {}
        for table, column in rows:
            out.setdefault(table, []).append(column)
        return dict(sorted(out.items()))
    names = [r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table' "
                                        "ORDER BY name")]
    return {name: [row[1] for row in conn.execute(f'PRAGMA table_info("{name}")')]
            for name in names}


def table_names(conn: Any, *, views: bool = False) -> set[str]:
    """The names of the tables (and views, with ``views``) in the history's schema."""
    if is_postgres(conn):
        kinds = "('r', 'p', 'v', 'm')" if views else "('r', 'p')"
        return {r[0] for r in conn.execute(
            "SELECT c.relname FROM pg_catalog.pg_class c JOIN pg_catalog.pg_namespace n "
            f"ON n.oid = c.relnamespace WHERE n.nspname = current_schema() AND c.relkind IN "
            f"{kinds}")}
    kinds = "('table', 'view')" if views else "('table')"
    return {r[0] for r in conn.execute(f"SELECT name FROM sqlite_master WHERE type IN {kinds}")}


def has_table(conn: Any, name: str) -> bool:
    if is_postgres(conn):
        # the catalogue read with the statement's snapshot (``to_regclass`` reads the
        # backend's catalogue cache, which may not yet see a table another writer just
        # committed while this one waited for the writer lock)
        return conn.execute(
            "SELECT count(*) FROM pg_catalog.pg_class c JOIN pg_catalog.pg_namespace n "
            "ON n.oid = c.relnamespace WHERE n.nspname = current_schema() AND c.relname = ?",
            (name,)).fetchone()[0] > 0
    return conn.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?",
                        (name,)).fetchone() is not None


def named_rows(conn: Any, sql: str, params: Sequence[Any] | Mapping[str, Any] = ()) -> list:
    """Rows that read by column name as well (``sqlite3.Row`` or a dict)."""
    if is_postgres(conn):
        return conn.named_rows(sql, params)
    cursor = conn.execute(sql, params)
    cursor.row_factory = sqlite3.Row
    return cursor.fetchall()


def row_texts(conn: Any, table: str, columns: list[str], text_sql: str, where: str,
              params: Sequence[Any]) -> list[str]:
    """``text_sql`` (an SQLite expression over ``columns``) for each row of ``table`` matching
    ``where``. On PostgreSQL the rows' values are read and the same expression is evaluated by
    SQLite over them, so a set of rows gives the same texts, hence the same chain hashes, on
    both backends (REAL columns come back as floats, INTEGER as ints, TEXT as str)."""
    quoted = ", ".join(f'"{c}"' for c in columns)
    if not is_postgres(conn):
        return [r[0] for r in conn.execute(f'SELECT {text_sql} FROM "{table}" {where}', params)]
    rows = conn.execute(f'SELECT {quoted} FROM "{table}" {where}', params).fetchall()
    if not rows:
        return []
    scratch = getattr(_scratch, "conn", None)
    if scratch is None:
        scratch = _scratch.conn = sqlite3.connect(":memory:", isolation_level=None)
    scratch.execute("DROP TABLE IF EXISTS temp.scratch_rows")
    scratch.execute(f"CREATE TEMP TABLE scratch_rows ({quoted})")    # no affinity
    try:
        scratch.executemany(f"INSERT INTO temp.scratch_rows VALUES "
                            f"({', '.join('?' * len(columns))})",
                            [tuple(_sqlite_value(v) for v in row) for row in rows])
        return [r[0] for r in scratch.execute(f"SELECT {text_sql} FROM temp.scratch_rows")]
    finally:
        scratch.execute("DROP TABLE temp.scratch_rows")


def _sqlite_value(value: Any) -> Any:
    """A PostgreSQL value as SQLite would have stored it (bytea as a blob, bool as 0/1)."""
    if isinstance(value, memoryview):
        return bytes(value)
    if isinstance(value, bool):
        return int(value)
    return value


def rollback(conn: Any) -> None:
    """Roll back the open transaction, if the database has not already (SQLite does by itself
    on a full disk; a second ROLLBACK would then hide the real error behind "no
    transaction"; a PostgreSQL connection that was lost has nothing to undo)."""
    if is_postgres(conn):
        conn.rollback_quietly()
    elif conn.in_transaction:
        conn.execute("ROLLBACK")
