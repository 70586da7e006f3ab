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

#: An in-memory SQLite database per thread, for SQLite's own rendering of reals
#: (:func:`render_rows`).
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
              params: Sequence[Any], *, keys: Sequence[str] = (),
              source: str | None = None) -> list:
    """``text_sql`` (the hash chain's SQLite expression over ``columns``,
    ``chain._row_text_sql``) for each row of ``table`` (or of the SQL ``source``, a derived
    table) matching ``where``; with ``keys`` (columns of the source) each item is ``(*keys,
    text)``. The rows' values are read and rendered by :func:`render_rows`, on both
    backends: the texts SQLite's expression gives (so an existing SQLite history's hashes are
    unchanged), the same on PostgreSQL for the same rows, and about twice as fast as the
    expression evaluated row by row (each distinct real is printed once)."""
    source = source or f'"{table}"'
    key_sql = "".join(f'"{k}", ' for k in keys)
    quoted = ", ".join(f'"{c}"' for c in columns)
    rows = conn.execute(f"SELECT {key_sql}{quoted} FROM {source} {where}", params).fetchall()
    n = len(keys)
    texts = render_rows(columns, [row[n:] for row in rows])
    return [(*row[:n], text) for row, text in zip(rows, texts)] if keys else texts


def render_rows(columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    """Each row as ``chain._row_text_sql`` renders it in SQLite, from Python values (what
    sqlite3 returns for each storage class, and PostgreSQL for REAL, INTEGER, TEXT and BYTEA
    columns: float, int, str, bytes; ``typeof`` is the Python type): NULL (and NaN, which
    SQLite stores as NULL) nothing, a real ``name=r`` and
    SQLite's own ``printf('%!.17g')`` (not always correctly rounded, so it is
    asked of SQLite, every distinct value once), a blob ``name=b`` and upper-case hex,
    integers as digits and text quoted as ``quote()`` does."""
    reals = list({v: None for row in rows for v in row if type(v) is float and v == v})
    printed = dict(zip(reals, _sqlite_printf(reals)))
    real_at = [f"{name}=r" for name in columns]
    text_at = [f"{name}='" for name in columns]
    other_at = [f"{name}=" for name in columns]
    out = []
    for row in rows:
        parts = []
        for i, value in enumerate(row):
            kind = type(value)
            if kind is float:
                if value == value:
                    parts.append(real_at[i] + printed[value] + ";")
            elif kind is str and "\x00" not in value:
                parts.append(text_at[i] + value.replace("'", "''") + "';")
            elif value is None:
                continue
            elif kind is int:
                parts.append(other_at[i] + str(value) + ";")
            else:
                parts.append(other_at[i] + _other_text(value) + ";")
        out.append("".join(parts))
    return out


def _other_text(value: Any) -> str:
    """The rare kinds: a bool (an integer), a blob (``b`` and upper-case hex), a text with a
    NUL (SQLite's ``quote()`` stops there), anything else as text."""
    if isinstance(value, bool | int):
        return str(int(value))
    if isinstance(value, bytes | bytearray | memoryview):
        return "b" + bytes(value).hex().upper()
    if isinstance(value, float):          # a float subclass (numpy)
        return "r" + _sqlite_printf([float(value)])[0]
    return _sqlite_quote(str(value))


def _sqlite_quote(text: str) -> str:
    return _scratch_conn().execute("SELECT quote(?)", (text,)).fetchone()[0]


def _scratch_conn() -> sqlite3.Connection:
    scratch = getattr(_scratch, "conn", None)
    if scratch is None:
        scratch = _scratch.conn = sqlite3.connect(":memory:", isolation_level=None)
        scratch.execute("CREATE TEMP TABLE scratch_reals (x)")      # no affinity
    return scratch


def _sqlite_printf(values: Sequence[float]) -> list[str]:
    """SQLite's ``printf('%!.17g', x)`` of each value, in order (an in-memory database
    private to the thread)."""
    if not values:
        return []
    scratch = _scratch_conn()
    scratch.execute("BEGIN")                       # one transaction, not one per row
    try:
        scratch.executemany("INSERT INTO temp.scratch_reals (rowid, x) VALUES (?, ?)",
                            enumerate(values))
        return [r[0] for r in scratch.execute(
            "SELECT printf('%!.17g', x) FROM temp.scratch_reals ORDER BY rowid")]
    finally:
        scratch.execute("ROLLBACK")


def rollback(conn: Any) -> None:
    """Roll back the open transaction, if the database has not already (SQLite does by itself
    on a full disk; a second ROLLBACK would then hide the real error behind "no
    transaction"; a PostgreSQL connection that was lost has nothing to undo)."""
    if is_postgres(conn):
        conn.rollback_quietly()
    elif conn.in_transaction:
        conn.execute("ROLLBACK")
