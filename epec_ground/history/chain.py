"""The history's hash chain: tamper evidence for every row (issue 13, migration 3).

Every transaction that writes a sol (``record_sol``, ``record_approval``) appends one entry
to ``sol_chain`` in the same transaction: the SHA-256 of all the rows that belong to that
sol now (``rows_sha256``), the previous entry's hash, and their hash (``chain_sha256``). A
row belongs to a sol when its table has ``vehicle`` and ``sol`` columns (observations,
uplinks, verifications, and whatever table a later migration adds with those columns), or,
for a table with a ``digest`` column and no sol (approvals), when its digest is one of the
sol's uplinks. A record spanning sols with ``vehicle`` and ``last_sol`` (calibrations,
migration 5) belongs to its last sol; a content-addressed table (``camera_models``,
migration 5: the nominal cameras an observation names by ``*_camera_sha256``) belongs to
every sol whose observations name its rows (:data:`REFERENCED`). Every column of such a
row is hashed, so a column another migration adds is
covered without a change here. With a key file (``EPEC_KEY_FILE``), each entry also
carries ``HMAC-SHA256(key, chain_sha256)``: without the key, nobody can write an entry the
verification accepts, so no uplink, approval or correction can be inserted, edited or
deleted unnoticed.

:func:`verify` walks the chain (each link, each HMAC) and recomputes the rows of the sols
asked for (all of them by default): a stored correction shifted by 10 mm, a deleted sol or
an inserted approvals row is named. What it cannot see: the newest entries deleted
together with their rows (keep the head hash ``epec-history verify`` prints elsewhere).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import sqlite3
from collections.abc import Iterable
from pathlib import Path

from epec_ground.base.errors import HistoryError
from epec_ground.history import dialect

CHAIN_TABLE = "sol_chain"
GENESIS = "0" * 64
KEY_FILE_ENV = "EPEC_KEY_FILE"
MAX_KEY_BYTES = 4096
#: Tables that are the database's own bookkeeping, not records of a sol.
_NOT_RECORDS = {CHAIN_TABLE, "schema_version", "history_meta"}
#: The column naming a record's sol, first found wins: a record spanning sols belongs to
#: its last one (a calibration is recorded after the last sol it fits).
_SOL_COLUMNS = ("sol", "last_sol")
#: Content-addressed tables: key column, and the columns of ``observations`` naming a row;
#: such a row belongs to every sol whose observations name it.
REFERENCED = {"camera_models": ("sha256", ("left_camera_sha256", "right_camera_sha256"))}


def load_key() -> bytes | None:
    """The HMAC key from the file ``EPEC_KEY_FILE`` names (None when unset)."""
    from epec_ground.base.fileio import read_bounded

    name = os.environ.get(KEY_FILE_ENV)
    if not name:
        return None
    key = read_bounded(Path(name), max_bytes=MAX_KEY_BYTES, what="key file",
                       error=HistoryError).strip()
    if len(key) < 16:
        raise HistoryError("key file holds fewer than 16 bytes; use a long random key",
                           path=name)
    return key


def create_table(conn: sqlite3.Connection) -> None:
    conn.execute(f"CREATE TABLE {CHAIN_TABLE} (seq INTEGER PRIMARY KEY, vehicle TEXT NOT NULL,"
                 " sol INTEGER NOT NULL, rows_sha256 TEXT NOT NULL, previous_sha256 TEXT NOT "
                 "NULL, chain_sha256 TEXT NOT NULL, hmac TEXT, recorded_utc TEXT NOT NULL)")
    conn.execute(f"CREATE INDEX {CHAIN_TABLE}_by_sol ON {CHAIN_TABLE} (vehicle, sol, seq)")


def _tables(conn: sqlite3.Connection) -> tuple[list[tuple[str, list[str], str]],
                                                list[tuple[str, list[str]]],
                                                list[tuple[str, list[str]]]]:
    """(tables with vehicle and a sol column, and that column; tables with a digest column
    and no sol; the content-addressed tables of :data:`REFERENCED` present)."""
    by_sol, by_digest, referenced = [], [], []
    for name, columns in dialect.table_columns(conn).items():
        if name in _NOT_RECORDS or name.startswith(("sqlite_", "observations_rtree")):
            continue
        sol_column = next((c for c in _SOL_COLUMNS if c in columns), None)
        if name in REFERENCED:
            referenced.append((name, columns))
        elif "vehicle" in columns and sol_column is not None:
            by_sol.append((name, columns, sol_column))
        elif "digest" in columns:
            by_digest.append((name, columns))
    return by_sol, by_digest, referenced


def _recorded_sols(conn: sqlite3.Connection, by_sol) -> set[tuple[str, int]]:
    """Every (vehicle, sol) some row belongs to."""
    sols: set[tuple[str, int]] = set()
    for name, _columns, sol_column in by_sol:
        sols |= {(v, int(s)) for v, s in conn.execute(
            f'SELECT DISTINCT vehicle, "{sol_column}" FROM "{name}"')}
    return sols


def sols_between(conn: sqlite3.Connection, vehicle: str, from_sol: int | None = None,
                 to_sol: int | None = None) -> set[tuple[str, int]]:
    """Every sol of ``vehicle`` from ``from_sol`` to ``to_sol`` (inclusive, open when None)
    that has rows or chain entries: what a query over that range reads, or would read had
    its rows not been deleted (issue 26: the rows that came back are not enough)."""
    lo = -1 if from_sol is None else int(from_sol)
    hi = 1 << 62 if to_sol is None else int(to_sol)
    sols = {(v, int(sol)) for v, sol in conn.execute(
        f"SELECT DISTINCT vehicle, sol FROM {CHAIN_TABLE} WHERE vehicle = ? AND sol BETWEEN "
        "? AND ?", (vehicle, lo, hi))}
    for name, _columns, sol_column in _tables(conn)[0]:
        sols |= {(v, int(sol)) for v, sol in conn.execute(
            f'SELECT DISTINCT vehicle, "{sol_column}" FROM "{name}" WHERE vehicle = ? AND '
            f'"{sol_column}" BETWEEN ? AND ?', (vehicle, lo, hi))}
    return sols


def _row_text_sql(columns: list[str]) -> str:
    """An SQL expression giving one row as hashed, computed by SQLite: its non-NULL columns
    as ``name=value;`` in column order (a column a migration adds, NULL in the rows already
    there, leaves their hash as it was); a real as ``r`` and 17 significant digits (exact:
    it reads back as the same double), a blob as ``b`` and hex, text and integers quoted."""
    parts = []
    for c in columns:
        q = f'"{c}"'
        parts.append(f"(CASE WHEN {q} IS NULL THEN '' WHEN typeof({q}) = 'real' THEN "
                     f"'{c}=r' || printf('%!.17g', {q}) || ';' WHEN typeof({q}) = 'blob' "
                     f"THEN '{c}=b' || hex({q}) || ';' ELSE '{c}=' || quote({q}) || ';' END)")
    return " || ".join(parts)


def rows_sha256(conn: sqlite3.Connection, vehicle: str, sol: int, tables=None) -> str:
    """SHA-256 of every column of every row that belongs to ``vehicle`` sol ``sol``."""
    by_sol, by_digest, referenced = tables or _tables(conn)
    digest = hashlib.sha256()
    queries = [(name, columns, f'WHERE vehicle = ? AND "{sol_column}" = ?', (vehicle, sol))
               for name, columns, sol_column in by_sol]
    queries += [(name, columns, "WHERE digest IN (SELECT digest FROM uplinks WHERE vehicle = ?"
                 " AND sol = ?)", (vehicle, sol)) for name, columns in by_digest]
    for name, columns in referenced:
        key, naming = REFERENCED[name]
        named = " UNION ".join(f'SELECT "{c}" FROM observations WHERE vehicle = ? AND sol = ?'
                               for c in naming)
        queries.append((name, columns, f'WHERE "{key}" IN ({named})',
                        (vehicle, sol) * len(naming)))
    for name, columns, where, params in queries:
        rows = sorted(dialect.row_texts(conn, name, columns, _row_text_sql(columns), where,
                                        params))
        if rows:
            digest.update(f"{name}\n{len(rows)}\n".encode())
            for row in rows:                 # length-prefixed: no row can pose as two
                data = row.encode("utf-8", "surrogatepass")
                digest.update(f"{len(data)}:".encode() + data)
    return digest.hexdigest()


#: Sols per statement of :func:`rows_sha256_many`.
_SOLS_PER_STATEMENT = 500


def rows_sha256_many(conn: sqlite3.Connection, sols: Iterable[tuple[str, int]],
                     tables=None) -> dict[tuple[str, int], str]:
    """:func:`rows_sha256` of many sols at once, by ``(vehicle, sol)``: one statement per
    table for up to :data:`_SOLS_PER_STATEMENT` sols of a vehicle, not one per table and
    sol (a network round trip each on PostgreSQL, issue 25); the same digests."""
    by_sol, by_digest, referenced = tables or _tables(conn)
    wanted = sorted({(v, int(s)) for v, s in sols})
    texts: dict[tuple[str, int], list[tuple[str, list[str]]]] = {k: [] for k in wanted}
    by_vehicle: dict[str, list[int]] = {}
    for vehicle, sol in wanted:
        by_vehicle.setdefault(vehicle, []).append(sol)
    for vehicle, numbers in by_vehicle.items():
        for start in range(0, len(numbers), _SOLS_PER_STATEMENT):
            chunk = numbers[start:start + _SOLS_PER_STATEMENT]
            marks = ", ".join("?" * len(chunk))
            queries = [(name, columns, sol_column, None, f'WHERE vehicle = ? AND '
                        f'"{sol_column}" IN ({marks})', (vehicle, *chunk))
                       for name, columns, sol_column in by_sol]
            queries += [(name, columns, "__sol", f'(SELECT t.*, u.sol AS "__sol" FROM "{name}" '
                         "t JOIN uplinks u ON u.digest = t.digest WHERE u.vehicle = ? AND "
                         f"u.sol IN ({marks})) AS x", "", (vehicle, *chunk))
                        for name, columns in by_digest]
            for name, columns in referenced:
                key, naming = REFERENCED[name]
                named = " UNION ".join(
                    f'SELECT sol AS "__sol", "{c}" AS "__key" FROM observations WHERE '
                    f"vehicle = ? AND sol IN ({marks})" for c in naming)
                queries.append((name, columns, "__sol", f'(SELECT t.*, o."__sol" FROM "{name}" '
                                f't JOIN ({named}) AS o ON t."{key}" = o."__key") AS x', "",
                                (vehicle, *chunk) * len(naming)))
            for name, columns, sol_column, source, where, params in queries:
                grouped: dict[int, list[str]] = {}
                for sol, text in dialect.row_texts(conn, name, columns, _row_text_sql(columns),
                                                   where, params, keys=(sol_column,),
                                                   source=source):
                    grouped.setdefault(int(sol), []).append(text)
                for sol in chunk:
                    texts[(vehicle, sol)].append((name, grouped.get(sol, [])))
    out = {}
    for key, tables_texts in texts.items():
        digest = hashlib.sha256()
        for name, rows in tables_texts:
            if rows:
                rows = sorted(rows)
                digest.update(f"{name}\n{len(rows)}\n".encode())
                for row in rows:             # length-prefixed: no row can pose as two
                    data = row.encode("utf-8", "surrogatepass")
                    digest.update(f"{len(data)}:".encode() + data)
        out[key] = digest.hexdigest()
    return out


def _link(previous: str, vehicle: str, sol: int, rows: str) -> str:
    return hashlib.sha256(f"{previous}\n{vehicle}\n{int(sol)}\n{rows}".encode()).hexdigest()


def _mac(key: bytes, chain: str) -> str:
    return hmac.new(key, chain.encode("ascii"), hashlib.sha256).hexdigest()


def append(conn: sqlite3.Connection, vehicle: str, sol: int, key: bytes | None,
           recorded_utc: str) -> str:
    """Append the entry of ``vehicle`` sol ``sol`` (inside the caller's transaction).

    Without ``key`` on a chain whose newest entry is signed: ``HistoryError`` (an unsigned
    entry there would make every keyed reader find the history forged, while readers
    without the key go on calling it intact: the mission would split by who holds it)."""
    row = conn.execute(f"SELECT chain_sha256, hmac FROM {CHAIN_TABLE} ORDER BY seq DESC "
                       "LIMIT 1").fetchone()
    if row is not None and row[1] is not None and key is None:
        raise HistoryError(UNSIGNED_WRITE_REASON)
    previous = row[0] if row else GENESIS
    rows = rows_sha256(conn, vehicle, sol)
    chain = _link(previous, vehicle, sol, rows)
    conn.execute(f"INSERT INTO {CHAIN_TABLE} (vehicle, sol, rows_sha256, previous_sha256, "
                 "chain_sha256, hmac, recorded_utc) VALUES (?, ?, ?, ?, ?, ?, ?)",
                 (vehicle, int(sol), rows, previous, chain,
                  None if key is None else _mac(key, chain), recorded_utc))
    return chain


#: Why nothing is appended to a signed chain without the key (:func:`append`).
UNSIGNED_WRITE_REASON = ("its hash chain is signed (HMAC) and no key is given: set "
                         f"{KEY_FILE_ENV} to the mission's key file to write it")


def head_is_signed(conn) -> bool:
    """Whether the chain's newest entry carries an HMAC (what :func:`append` needs the key
    for)."""
    row = conn.execute(f"SELECT hmac FROM {CHAIN_TABLE} ORDER BY seq DESC LIMIT 1").fetchone()
    return row is not None and row[0] is not None


def adopt_existing(conn: sqlite3.Connection, recorded_utc: str) -> None:
    """Migration 3: the table, and one entry per sol already recorded."""
    create_table(conn)
    rechain(conn, recorded_utc)


def rechain(conn: sqlite3.Connection, recorded_utc: str) -> None:
    """Append an entry for every sol recorded, in (vehicle, sol) order, signed when the key
    is configured. A later migration that fills values into existing rows (a NULL column
    added is harmless) must call this in its transaction, or those sols stop verifying."""
    key = load_key()
    for vehicle, sol in sorted(_recorded_sols(conn, _tables(conn)[0])):
        append(conn, vehicle, sol, key, recorded_utc)


def verify(conn: sqlite3.Connection, key: bytes | None,
           sols: Iterable[tuple[str, int]] | None = None,
           verified: dict[tuple[str, int], str] | None = None) -> tuple[list[str], dict]:
    """Problems found (empty: intact) and a summary (entries, sols checked, head hash).

    Every link and, with ``key``, every HMAC is checked; the rows are recomputed for
    ``sols`` (every sol with rows or entries when None). Everything is read in one
    transaction (one snapshot of the WAL database): read statement by statement, another
    process's record committed between the chain and a sol's rows made an intact history
    look edited. ``verified`` (``{(vehicle, sol): rows_sha256}``, updated): sols whose rows
    were recomputed and found as recorded; one whose newest entry still says that is not
    recomputed (the caller keeps it only while no other connection wrote the database)."""
    if conn.in_transaction:
        return _verify(conn, key, sols, verified)
    conn.execute("BEGIN")
    try:
        return _verify(conn, key, sols, verified)
    finally:
        if conn.in_transaction:
            conn.execute("COMMIT")                     # read only: nothing to keep or undo


def _verify(conn: sqlite3.Connection, key: bytes | None,
            sols: Iterable[tuple[str, int]] | None,
            verified: dict[tuple[str, int], str] | None = None) -> tuple[list[str], dict]:
    """``verify`` inside the caller's transaction."""
    problems: list[str] = []
    previous = GENESIS
    latest: dict[tuple[str, int], str] = {}
    entries = conn.execute(f"SELECT seq, vehicle, sol, rows_sha256, previous_sha256, "
                           f"chain_sha256, hmac FROM {CHAIN_TABLE} ORDER BY seq").fetchall()
    for seq, vehicle, sol, rows, prev, chain, mac in entries:
        where = f"chain entry {seq} ({vehicle} sol {sol})"
        if prev != previous:
            problems.append(f"{where}: does not follow the entry before it (entries deleted, "
                            "inserted or edited)")
        if _link(prev, vehicle, sol, rows) != chain:
            problems.append(f"{where}: its hash does not match its content (edited)")
        if key is not None and (mac is None or not hmac.compare_digest(mac, _mac(key, chain))):
            problems.append(f"{where}: " + ("not signed with the key" if mac is None else
                                            "HMAC does not match the key (forged)"))
        previous = chain
        latest[(vehicle, int(sol))] = rows
    tables = _tables(conn)
    if sols is None:
        wanted = set(latest) | _recorded_sols(conn, tables[0])
        for name, _columns in tables[1]:
            orphans = conn.execute(f'SELECT count(*) FROM "{name}" WHERE digest NOT IN '
                                   "(SELECT digest FROM uplinks)").fetchone()[0]
            if orphans:
                problems.append(f"{orphans} {name} row(s) for no recorded uplink (inserted)")
    else:
        wanted = {(v, int(s)) for v, s in sols}
    # recomputed before by this connection, and no entry since: not hashed again
    trusted = set() if verified is None else {
        k for k in wanted if k in latest and verified.get(k) == latest[k]}
    current = rows_sha256_many(conn, wanted - trusted, tables)
    for vehicle, sol in sorted(wanted - trusted):
        recorded = latest.get((vehicle, sol))
        now = current[(vehicle, sol)]
        if recorded is None:
            if now != EMPTY_ROWS_SHA256:
                problems.append(f"{vehicle} sol {sol}: rows not in the chain (written outside "
                                "epec)")
        elif recorded != now:
            problems.append(f"{vehicle} sol {sol}: rows changed, deleted or inserted since "
                            "they were recorded")
        elif verified is not None:
            verified[(vehicle, sol)] = now
    return problems, {"entries": len(entries), "sols_checked": len(wanted), "head": previous,
                      "signed": key is not None}


#: The rows digest of a sol that has no rows.
EMPTY_ROWS_SHA256 = hashlib.sha256().hexdigest()
