"""The :class:`History` database: open (and migrate), record a sol, answer queries.

Storage rules
-------------
- WAL journal, ``busy_timeout``: readers never block the writer; a second writer waits up to
  the timeout, then gets a ``HistoryError`` saying the database is locked.
- Idempotent: observations are unique on ``(vehicle, left_product_id, right_product_id)``,
  uplinks on ``digest``, verifications on ``(vehicle, sol, target_id)``, approvals on
  ``(digest, reviewer)``; a rerun replaces (upsert), never duplicates.
- Rows are written and read by column name, from the record types' own column declarations
  (``records.py``).
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import os
import socket
import sqlite3
import time
import urllib.parse
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from epec_ground.base.errors import HistoryError, redact
from epec_ground.base.fileio import no_space_left, regular_file_stat
from epec_ground.base.plain import plain
from epec_ground.history import chain, dialect, ledger, location, schema, vicinity
from epec_ground.history.records import (
    ApprovalRecord,
    CalibrationRecord,
    CorrectionArrays,
    CorrectionNeighbour,
    ObservationRecord,
    UplinkRecord,
    VerificationRecord,
    column_names,
    from_row,
    to_row,
)
from epec_ground.history.schema import MIGRATIONS, Migration, now_utc

DEFAULT_TIMEOUT_S = 5.0
#: Values per ``IN (...)`` list (SQLite's default limit on parameters is 32766).
_IN_CHUNK = 2000


def _retry_while_busy(action: Callable[[], Any], timeout_s: float) -> Any:
    """``action()``, retried while SQLite says the database is busy or locked, for up to
    ``timeout_s`` in all. Some steps (``PRAGMA journal_mode = WAL`` while another process
    creates the same database) fail at once without calling SQLite's busy handler."""
    deadline = time.monotonic() + timeout_s
    delay_s = 0.002
    while True:
        try:
            return action()
        except sqlite3.OperationalError as exc:
            lowered = str(exc).lower()
            if ("locked" not in lowered and "busy" not in lowered) \
                    or time.monotonic() + delay_s > deadline:
                raise
        time.sleep(delay_s)
        delay_s = min(2 * delay_s, 0.05)


def _describe(exc: sqlite3.Error, timeout_s: float, step: str | None = None,
              path: str | Path | None = None) -> str:
    text = str(exc)
    lowered = text.lower()
    at = f" while {step}" if step else ""
    if "locked" in lowered or "busy" in lowered:
        return f"database is locked by another process{at} (waited {timeout_s:g} s)"
    # A full disk is SQLITE_FULL when a page cannot be added, but SQLITE_IOERR ("disk I/O
    # error") when the -wal or -shm file cannot grow: ask the file system (issue 26).
    if "disk is full" in lowered or "disk full" in lowered or (
            getattr(exc, "sqlite_errorname", "").startswith("SQLITE_IOERR")
            and path is not None and no_space_left(Path(path).parent)):
        return f"no space left on the device{at} (the history was not changed)"
    if "readonly" in lowered or "read-only" in lowered or "unable to open" in lowered:
        return f"cannot write the history{at}: {text}"
    if "not a database" in lowered or "malformed" in lowered or "corrupt" in lowered:
        return f"corrupt or not an SQLite database ({text})"
    if "no such module" in lowered:
        return f"this sqlite3 build cannot read the database ({text})"
    return f"sqlite error: {text}"


def _guarded(method: Callable) -> Callable:
    """Turn any sqlite3 error inside a History method into a one-line HistoryError."""

    @functools.wraps(method)
    def wrapper(self: History, *args: Any, **kwargs: Any) -> Any:
        try:
            return method(self, *args, **kwargs)
        except sqlite3.Error as exc:
            raise HistoryError(_describe(exc, self.timeout_s, path=self.path),
                               path=self.path) from exc

    return wrapper


def _upsert_sql(table: str, columns: Sequence[str], key: Sequence[str], *,
                replace: bool = True) -> str:
    """``INSERT ... ON CONFLICT (key)`` with named parameters: every other column is
    replaced (a rerun), or the existing row is kept (``replace=False``)."""
    action = ("DO UPDATE SET " + ", ".join(f"{c} = excluded.{c}" for c in columns
                                            if c not in key)) if replace else "DO NOTHING"
    return (f"INSERT INTO {table} ({', '.join(columns)}) "
            f"VALUES ({', '.join(':' + c for c in columns)}) "
            f"ON CONFLICT ({', '.join(key)}) {action}")


def _select(record_type: type, table: str, alias: str = "") -> str:
    prefix = f"{alias}." if alias else ""
    return (f"SELECT {', '.join(prefix + c for c in column_names(record_type))} "
            f"FROM {table}{' ' + alias if alias else ''}")


_OBS_UPSERT = _upsert_sql(
    "observations", (*column_names(ObservationRecord), "recorded_utc", "cell"),
    ("vehicle", "left_product_id", "right_product_id"))
_UPLINK_UPSERT = _upsert_sql("uplinks", (*column_names(UplinkRecord), "recorded_utc"),
                             ("digest",))
_UPLINK_INSERT_NEW = _upsert_sql("uplinks", (*column_names(UplinkRecord), "recorded_utc"),
                                 ("digest",), replace=False)
_VERIFICATION_UPSERT = _upsert_sql(
    "verifications", (*column_names(VerificationRecord), "recorded_utc"),
    ("vehicle", "sol", "target_id"))
_APPROVAL_UPSERT = _upsert_sql("approvals", (*column_names(ApprovalRecord), "config_sha256"),
                               ("digest", "reviewer"))
_CAMERA_INSERT = _upsert_sql("camera_models", ("sha256", "model_json"), ("sha256",),
                             replace=False)
_CALIBRATION_UPSERT = _upsert_sql(
    "calibrations", (*column_names(CalibrationRecord), "recorded_utc"), ("sha256",))


def _sol_filter(vehicle: str | None, from_sol: int | None,
                to_sol: int | None, *, extra: Sequence[str] = ()) -> tuple[str, list[Any]]:
    clauses, params = [], []
    if vehicle is not None:
        clauses.append("vehicle = ?")
        params.append(vehicle)
    if from_sol is not None:
        clauses.append("sol >= ?")
        params.append(int(from_sol))
    if to_sol is not None:
        clauses.append("sol <= ?")
        params.append(int(to_sol))
    clauses += extra
    return (" WHERE " + " AND ".join(clauses)) if clauses else "", params


@contextlib.contextmanager
def _write_transaction(conn, own_xids: list[int] | None = None):
    """``BEGIN IMMEDIATE`` ... ``COMMIT`` (rolled back on any exception); on PostgreSQL the
    transaction's id is appended to ``own_xids`` once it committed."""
    conn.execute("BEGIN IMMEDIATE")
    try:
        yield conn
        xid = None
        if own_xids is not None:
            xid = int(conn.execute("SELECT pg_current_xact_id()::text").fetchone()[0])
        conn.execute("COMMIT")
    except BaseException:
        schema.rollback(conn)
        raise
    if xid is not None:
        own_xids.append(xid)


def _only_own_commits(before: str, after: str, own_xids: Sequence[int]) -> bool:
    """Whether PostgreSQL snapshot ``after`` differs from ``before`` (``xmin:xmax:xip``
    texts of ``pg_current_snapshot()``) by this connection's own commits only: nothing in
    progress at either, and the transaction ids assigned in between are exactly
    ``own_xids`` (consecutive, from ``before``'s first unassigned id to ``after``'s)."""
    try:
        (_lo0, next0, open0), (_lo1, next1, open1) = (s.split(":") for s in (before, after))
        first, nxt = int(next0), int(next1)
    except ValueError:
        return False
    return (not open0 and not open1 and bool(own_xids)
            and list(own_xids) == list(range(first, nxt)))


#: Why a zero-byte file is not taken for a history (a copy or a disk that truncated it):
#: opening it would start a new, empty mission in its place (SPEC §4: only --new-history).
EMPTY_FILE_REASON = ("is an empty file (0 bytes), not a history database: a truncated copy? "
                     "(the first sol of a new mission: --new-history)")


def is_empty_file(path: str | Path) -> bool:
    """Whether ``path`` is a regular file of zero bytes (:data:`EMPTY_FILE_REASON`)."""
    try:
        return Path(path).is_file() and Path(path).stat().st_size == 0
    except OSError:
        return False



def _chain_refusal(path, problems: list[str]) -> str:
    """The one line a ledger change refused on a broken chain says."""
    more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
    return f"{path}: fails its hash chain: {problems[0]}{more}; run epec-history verify"


#: What a read-only command says of a history of an older schema.
MIGRATE_HINT = ("migrate it once with `epec-history migrate` (any epec-correct, epec-calibrate "
                "or approval does too; it is opened read-only here)")


def _schema_refusal(version: int, latest: int, path) -> HistoryError:
    """The refusal of a read-only open of a history of another schema version."""
    newer = version > latest
    return HistoryError(f"schema version {version} is {'newer' if newer else 'older'} than "
                        f"this software knows ({latest}); "
                        + ("upgrade epec-ground" if newer else MIGRATE_HINT), path=path)


class History:
    """The mission history database. Open with :meth:`open` (a context manager)."""

    def __init__(self, conn: sqlite3.Connection, path: Path | str, timeout_s: float,
                 spatial_index: str):
        self._conn = conn
        #: The file, or for PostgreSQL the URI with its password hidden (``location``).
        self.path = path
        #: "sqlite" or "postgresql".
        self.backend = "postgresql" if dialect.is_postgres(conn) else "sqlite"
        self.timeout_s = timeout_s
        self.spatial_index = spatial_index
        #: Sols this connection verified (``verify_chain``), valid at ``_verified_version``.
        self._verified: dict[tuple[str, int], str] = {}
        self._verified_version: int | str | None = None
        #: PostgreSQL: the ids of this connection's write transactions committed since
        #: ``_verified_version`` (a snapshot changed by them alone keeps what was verified).
        self._own_xids: list[int] = []
        #: The HMAC key of the hash chain (``EPEC_KEY_FILE``), or None.
        self.key = chain.load_key()

    # -- opening and migrating

    @classmethod
    def open(cls, path: str | Path, *, create: bool = True, read_only: bool = False,
             timeout_s: float = DEFAULT_TIMEOUT_S, spatial_index: str = "grid") -> History:
        """Open (and create or migrate) the history at ``path``.

        ``create=False`` refuses a missing file instead of creating it; ``read_only=True``
        (``epec-review`` without ``--approve``, ``epec-trend``) opens an existing history
        with SQLite's ``mode=ro`` and never writes, so a history in a read-only folder can be
        read; ``spatial_index`` ("grid" or "rtree") only matters when migration 2 runs.
        Raises ``HistoryError`` (one line, naming the file and the step that failed) for a
        corrupt file, a database locked past ``timeout_s``, or a schema newer than this
        software.

        ``path`` may name a PostgreSQL database instead (a ``postgresql://`` URI, SPEC §4):
        ``create`` then creates the schema in an existing, empty database; ``read_only``
        reads in read-only transactions; ``spatial_index`` is always "grid"."""
        if location.is_postgres(path):
            return cls._open_postgres(str(path), create=create, read_only=read_only,
                                      timeout_s=timeout_s)
        path = Path(path)
        if (not create or read_only) and not path.exists():
            raise HistoryError("no such history database", path=path)
        if path.exists() and path.is_dir():
            raise HistoryError("is a directory, not a history database", path=path)
        if path.exists():
            regular_file_stat(path, what="history database", error=HistoryError)
            if (not create or read_only) and is_empty_file(path):
                raise HistoryError(EMPTY_FILE_REASON, path=path)
        if read_only:
            return cls._open_read_only(path, timeout_s)
        step = "opening the database"
        try:
            conn = sqlite3.connect(str(path), timeout=timeout_s, isolation_level=None)
        except sqlite3.Error as exc:
            raise HistoryError(_describe(exc, timeout_s, step, path), path=path) from exc
        try:
            conn.execute(f"PRAGMA busy_timeout = {int(timeout_s * 1000)}")
            step = "switching to the WAL journal"
            _retry_while_busy(lambda: conn.execute("PRAGMA journal_mode = WAL").fetchone(),
                              timeout_s)
            step = "setting synchronous = NORMAL"
            conn.execute("PRAGMA synchronous = NORMAL")
            step = "checking the schema version"
            cls._migrate(conn, path, spatial_index)
            step = "reading the spatial index setting"
            row = conn.execute(
                "SELECT value FROM history_meta WHERE key = 'spatial_index'").fetchone()
        except sqlite3.Error as exc:
            conn.close()
            raise HistoryError(_describe(exc, timeout_s, step, path), path=path) from exc
        except HistoryError:
            conn.close()
            raise
        return cls(conn, path, timeout_s, row[0])

    @classmethod
    def exists(cls, path: str | Path, *, timeout_s: float = DEFAULT_TIMEOUT_S) -> bool:
        """Whether a history exists at ``path``: the file (not an empty one,
        :data:`EMPTY_FILE_REASON`), or for PostgreSQL a database with the history's schema.
        A PostgreSQL database that cannot be reached, or that holds other tables and no
        history, is a ``HistoryError`` (``--new-history`` would refuse it too)."""
        if not location.is_postgres(path):
            return Path(path).exists() and not is_empty_file(path)
        from epec_ground.history.postgres import PgConnection

        conn = PgConnection.connect(str(path), timeout_s=timeout_s, read_only=True)
        try:
            if cls.schema_version(conn) > 0:
                return True
            foreign = dialect.table_names(conn, views=True) - schema._OUR_TABLES
            if foreign:
                raise HistoryError("a PostgreSQL database but not an EPEC history (tables: "
                                   f"{', '.join(sorted(foreign)[:5])}); --new-history needs "
                                   "an empty database", path=redact(str(path)))
            return False
        finally:
            conn.close()

    @_guarded
    def drop_schema_if_unused(self) -> bool:
        """PostgreSQL: drop the history's tables when no sol was ever recorded (a first run
        that stopped before recording: the database is left empty, as it was)."""
        if self.backend != "postgresql":
            return False
        conn = self._conn
        conn.execute("BEGIN IMMEDIATE")
        try:
            if conn.execute(f"SELECT count(*) FROM {chain.CHAIN_TABLE}").fetchone()[0]:
                conn.execute("ROLLBACK")
                return False
            # the database held no table before this run (``exists``, ``schema.migrate``)
            for table in sorted(dialect.table_names(conn)):
                conn.execute(f'DROP TABLE IF EXISTS "{table}" CASCADE')
            conn.execute("COMMIT")
        except BaseException:
            schema.rollback(conn)
            raise
        return True

    @classmethod
    def _open_postgres(cls, uri: str, *, create: bool, read_only: bool,
                       timeout_s: float) -> History:
        """Connect, then check (``read_only``, ``create=False``) or bring up to date the
        schema; the history's ``path`` is the URI with its password hidden."""
        from epec_ground.history.postgres import PgConnection

        name = redact(uri)
        conn = PgConnection.connect(uri, timeout_s=timeout_s, read_only=read_only)
        try:
            version = cls.schema_version(conn)
            latest = MIGRATIONS[-1].version
            if version == 0 and (read_only or not create):
                tables = dialect.table_names(conn)
                raise HistoryError(
                    "no EPEC history in this PostgreSQL database "
                    + (f"(it holds other tables: {', '.join(sorted(tables)[:5])})"
                       if tables else "(empty: the first sol of a mission needs "
                       "--new-history)"), path=name)
            if read_only and version != latest:
                raise _schema_refusal(version, latest, name)
            if not read_only:
                cls._migrate(conn, name, "grid")
            row = conn.execute(
                "SELECT value FROM history_meta WHERE key = 'spatial_index'").fetchone()
        except BaseException:
            conn.close()
            raise
        return cls(conn, name, timeout_s, row[0])

    @classmethod
    def _open_read_only(cls, path: Path, timeout_s: float) -> History:
        """``mode=ro``; in a folder where SQLite cannot create the ``-shm`` index that WAL
        readers share, and with no ``-wal`` file holding unmerged transactions, the file is
        read as ``immutable`` (no writer can be using it: it could not make its -shm either)."""
        uri = f"file:{urllib.parse.quote(os.fsencode(path.resolve()))}?mode=ro"
        wal = Path(f"{path}-wal")
        step = "opening the database read-only"
        conn = None
        try:
            try:
                conn = sqlite3.connect(uri, uri=True, timeout=timeout_s, isolation_level=None)
                conn.execute(f"PRAGMA busy_timeout = {int(timeout_s * 1000)}")
                version = cls.schema_version(conn)
            except sqlite3.OperationalError:
                if conn is not None:
                    conn.close()
                    conn = None
                if os.access(path.parent, os.W_OK) or (wal.exists() and wal.stat().st_size):
                    raise
                step = "opening the database read-only (immutable: read-only folder)"
                conn = sqlite3.connect(uri + "&immutable=1", uri=True, timeout=timeout_s,
                                       isolation_level=None)
                version = cls.schema_version(conn)
            latest = MIGRATIONS[-1].version
            if version != latest:
                raise _schema_refusal(version, latest, path)
            step = "reading the spatial index setting"
            row = conn.execute(
                "SELECT value FROM history_meta WHERE key = 'spatial_index'").fetchone()
        except sqlite3.Error as exc:
            if conn is not None:
                conn.close()
            raise HistoryError(_describe(exc, timeout_s, step, path), path=path) from exc
        except HistoryError:
            if conn is not None:
                conn.close()
            raise
        return cls(conn, path, timeout_s, row[0])

    @staticmethod
    def schema_version(conn: sqlite3.Connection) -> int:
        """The highest applied migration (0 for a new, empty database)."""
        return schema.schema_version(conn)

    @classmethod
    def _migrate(cls, conn: sqlite3.Connection, path: Path, spatial_index: str,
                 migrations: Sequence[Migration] = MIGRATIONS) -> None:
        schema.migrate(conn, path, spatial_index, migrations)

    def _write_transaction(self):
        """One write transaction (``BEGIN IMMEDIATE``: on PostgreSQL the writers' advisory
        lock): committed when the block ends, rolled back on any exception."""
        return _write_transaction(self._conn,
                                  self._own_xids if self.backend == "postgresql" else None)

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> History:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    @_guarded
    def version(self) -> int:
        return self.schema_version(self._conn)

    def _rows(self, sql: str, params: Sequence[Any] | Mapping[str, Any] = ()) -> list:
        return dialect.named_rows(self._conn, sql, params)

    # -- writing

    @_guarded
    def record_sol(self, vehicle: str, sol: int, observations: Iterable[ObservationRecord],
                   uplinks: Iterable[UplinkRecord] = (),
                   verifications: Iterable[VerificationRecord] = (),
                   camera_models: Mapping[str, Mapping[str, Any]] | None = None, *,
                   pending: bool = False, prepared_by: str | None = None,
                   config: tuple[str, str] | None = None,
                   withdrawn: Mapping[str, str] | None = None) -> ledger.SolLedger:
        """Record one sol's observations, uplinks and verifications in ONE transaction.

        A rerun replaces the rows it wrote before (same product ids, digests, or
        vehicle/sol/target), never duplicates them. With ``pending`` the uplinks are
        recorded as not yet written (``mark_written`` once their files exist). Raises
        ``HistoryError`` when a record belongs to another vehicle or sol. ``camera_models``
        (sha256 -> model mapping) are the nominal models the observations'
        ``*_camera_sha256`` name, kept once each (the chain covers them through the
        observations that name them).

        The command ledger (``ledger.py``) moves in the same transaction: each uplink a
        command ``prepared_by`` its operator, the current command of its target superseded
        by it, each verification's command executed and verified; ``config`` (sha256,
        canonical JSON) is the configuration the run was judged under (the mission's when
        the history has none yet). ``withdrawn`` (target -> reason; a run of the whole sol,
        as ``epec-correct``'s, gives it): the targets the run judged and left without a
        command; the earlier prepared or approved command of every target the run issues
        none for is withdrawn (None: a caller recording part of a sol). An uplink whose
        target's command already left the ground (uplinked, executed, verified) under
        another digest is not recorded (``SolLedger.kept``), nor is a revoked command made
        again (``SolLedger.revoked_again``; its target's other current command is withdrawn):
        the caller must not write their files. Returns what the ledger did
        (``SolLedger.lines``)."""
        camera_rows = [{"sha256": k, "model_json": json.dumps(dict(v), sort_keys=True)}
                       for k, v in (camera_models or {}).items()]
        obs_rows = [self._observation_row(o, vehicle, int(sol)) for o in observations]
        uplink_rows = [self._uplink_row(u, vehicle) for u in uplinks]
        verification_rows = [self._verification_row(v, vehicle) for v in verifications]
        conn = self._conn
        moved = ledger.SolLedger(vehicle, int(sol))
        with self._write_transaction():
            uplink_rows = ledger.hold_on_board(conn, vehicle, int(sol), uplink_rows,
                                               withdrawn, moved)
            conn.executemany(_OBS_UPSERT, obs_rows)
            if self.spatial_index == "rtree":
                self._update_rtree(obs_rows)
            conn.executemany(_UPLINK_UPSERT, uplink_rows)
            writer = f"{socket.gethostname()}:{os.getpid()}" if pending else None
            conn.executemany("UPDATE uplinks SET state = ?, writer = ? WHERE digest = ?",
                             [("pending" if pending else "written", writer, row["digest"])
                              for row in uplink_rows])
            conn.executemany(_VERIFICATION_UPSERT, verification_rows)
            conn.executemany(_CAMERA_INSERT, camera_rows)
            utc = now_utc()
            if config is not None:
                ledger.record_config(conn, vehicle, int(sol), config[0], config[1], utc,
                                     by=prepared_by)
            ledger.record_issued(conn, vehicle, int(sol), uplink_rows, prepared_by,
                                 None if config is None else config[0], utc, moved, withdrawn)
            ledger.record_verifications(conn, vehicle, int(sol), verification_rows, utc, moved)
            chain.append(conn, vehicle, int(sol), self.key, utc)
            for touched_vehicle, touched_sol in sorted(moved.touched_sols):
                chain.append(conn, touched_vehicle, touched_sol, self.key, utc)
        return moved

    def _observation_row(self, o: ObservationRecord, vehicle: str, sol: int) -> dict:
        if o.vehicle != vehicle or int(o.sol) != sol:
            raise HistoryError(f"observation {o.left_product_id}/{o.right_product_id} is for "
                               f"{o.vehicle} sol {o.sol}, not {vehicle} sol {sol}",
                               path=self.path)
        if o.status not in ("accepted", "rejected"):
            raise HistoryError(f"observation status {o.status!r} is not accepted/rejected",
                               path=self.path)
        row = to_row(o)
        accepted = o.status == "accepted" and row["corr_x"] is not None
        kin = (row["kin_x"], row["kin_y"], row["kin_z"])
        return {**row, "recorded_utc": now_utc(),
                "cell": vicinity.cell_key(kin) if accepted else None}

    def _update_rtree(self, obs_rows: Sequence[dict]) -> None:
        """Keep the optional R*Tree in step with the rows just upserted."""
        conn = self._conn
        for row in obs_rows:
            (obs_id,) = conn.execute(
                "SELECT id FROM observations WHERE vehicle = :vehicle AND "
                "left_product_id = :left_product_id AND right_product_id = :right_product_id",
                row).fetchone()
            conn.execute("DELETE FROM observations_rtree WHERE id = ?", (obs_id,))
            if row["cell"] is not None:
                x, y, z = row["kin_x"], row["kin_y"], row["kin_z"]
                conn.execute("INSERT INTO observations_rtree VALUES (?, ?, ?, ?, ?, ?, ?)",
                             (obs_id, x, x, y, y, z, z))

    def _uplink_row(self, u: UplinkRecord, vehicle: str) -> dict:
        if u.vehicle != vehicle:
            raise HistoryError(f"uplink {u.digest} is for {u.vehicle}, not {vehicle}",
                               path=self.path)
        return {**to_row(u), "recorded_utc": now_utc()}

    def _verification_row(self, v: VerificationRecord, vehicle: str) -> dict:
        if v.vehicle != vehicle:
            raise HistoryError(f"verification of {v.target_id} is for {v.vehicle}, "
                               f"not {vehicle}", path=self.path)
        return {**to_row(v), "recorded_utc": now_utc()}

    @_guarded
    def record_approval(self, digest: str, reviewer: str, approved_utc: str,
                        approval_path: str | Path, *, uplink: UplinkRecord | None = None,
                        config_sha256: str | None = None) -> None:
        """Record a reviewer's approval of the uplink with ``digest`` (idempotent on
        ``(digest, reviewer)``; only a prepared command can be approved, SPEC §5);
        ``uplink`` is recorded too, in the same transaction, when the history does not hold
        it yet (a file reviewed against another history).
        ``config_sha256``: the configuration the review judged under. Raises
        ``ledger.LedgerRefusal`` when the command's state does not allow an approval
        (superseded, revoked, already uplinked: SPEC §5)."""
        conn = self._conn
        with self._write_transaction():
            if uplink is not None:
                if uplink.digest != digest:
                    raise HistoryError(f"uplink {uplink.digest} is not {digest}",
                                       path=self.path)
                conn.execute(_UPLINK_INSERT_NEW, self._uplink_row(uplink, uplink.vehicle))
            owner = conn.execute("SELECT vehicle, sol FROM uplinks WHERE digest = ?",
                                 (digest,)).fetchone()
            if owner is None:
                raise HistoryError(f"no recorded uplink {digest} to approve", path=self.path)
            ledger.ensure_command(conn, digest, now_utc())
            again = conn.execute("SELECT 1 FROM approvals WHERE digest = ? AND reviewer = ?",
                                 (digest, reviewer)).fetchone() is not None
            state = conn.execute("SELECT state FROM commands WHERE digest = ?",
                                 (digest,)).fetchone()[0]
            if not (again and state == "approved"):    # the same approval again: a no-op
                ledger.transition(conn, digest, "approved", reviewer,
                                  "" if config_sha256 is None
                                  else f"judged under configuration {config_sha256}",
                                  now_utc(), event=not again)
            conn.execute(_APPROVAL_UPSERT, {**to_row(ApprovalRecord(
                digest, reviewer, approved_utc, str(approval_path))),
                "config_sha256": config_sha256})
            chain.append(conn, owner[0], int(owner[1]), self.key, now_utc())

    @_guarded
    def mark_written(self, vehicle: str, sol: int, digests: Iterable[str]) -> None:
        """The files of these pending uplinks now exist: 'written', in one transaction."""
        digests = list(digests)
        if not digests:
            return
        conn = self._conn
        with self._write_transaction():
            conn.executemany("UPDATE uplinks SET state = 'written', writer = NULL "
                             "WHERE digest = ?", [(d,) for d in digests])
            chain.append(conn, vehicle, int(sol), self.key, now_utc())

    @_guarded
    def reconcile_pending(self, vehicle: str | None = None) -> dict[str, str]:
        """Settle the uplinks an interrupted run left 'pending' (a full disk, a read-only
        ``uplink/``, a kill between the transaction and the files): 'written' when the file
        is on disk with that digest; removed (the command was never issued) when not and
        the run that recorded it no longer runs on this host; left pending while that run
        may still be writing it (another process, another host). Returns ``{digest:
        "written" | "removed"}`` for the rows settled."""
        from epec_ground.base.errors import EpecError
        from epec_ground.base.fileio import process_alive
        from epec_ground.uplink import read_uplink

        where, params = ("WHERE state = 'pending'", []) if vehicle is None else (
            "WHERE state = 'pending' AND vehicle = ?", [vehicle])
        rows = self._conn.execute(
            f"SELECT digest, vehicle, sol, path, writer FROM uplinks {where}", params).fetchall()
        outcome: dict[str, str] = {}
        pending = []
        for digest, row_vehicle, sol, path, writer in rows:
            try:
                whole = read_uplink(os.fsdecode(path.encode("utf-8"))).digest == digest
            except EpecError:
                whole = False
            host, _, pid = (writer or "").rpartition(":")
            # This process's own pending rows are from an earlier sol that failed (a sol's
            # emit marks its rows written before it returns).
            gone = host == socket.gethostname() and pid.isdigit() and (
                int(pid) == os.getpid() or not process_alive(int(pid)))
            if whole or gone:
                outcome[digest] = "written" if whole else "removed"
                pending.append((digest, row_vehicle, sol, path))
        if not pending:
            return {}
        conn = self._conn
        with self._write_transaction():
            for digest, _vehicle, _sol, _path in pending:
                if outcome[digest] == "written":
                    conn.execute("UPDATE uplinks SET state = 'written', writer = NULL WHERE "
                                 "digest = ? AND state = 'pending'", (digest,))
                else:
                    conn.execute("DELETE FROM uplinks WHERE digest = ? AND state = 'pending'",
                                 (digest,))
                    ledger.forget_unwritten(conn, digest, now_utc())
            for sol_vehicle, sol in sorted({(v, int(s)) for _d, v, s, _p in pending}):
                chain.append(conn, sol_vehicle, sol, self.key, now_utc())
        return outcome

    @_guarded
    def uplink_state(self, digest: str) -> str | None:
        """'pending' or 'written' for a recorded uplink, None when not recorded."""
        row = self._conn.execute("SELECT state FROM uplinks WHERE digest = ?",
                                 (digest,)).fetchone()
        return None if row is None else row[0]

    # -- tamper evidence

    @_guarded
    def verify_chain(self, sols: Iterable[tuple[str, int]] | None = None
                     ) -> tuple[list[str], dict]:
        """``chain.verify``: problems (empty when intact) and a summary; the rows of
        ``sols`` (every sol when None) are recomputed, every link and HMAC checked.

        A sol this connection found intact is not recomputed again while nobody has
        written the database since (read in the same snapshot as the rows) and its newest
        chain entry is the one verified: a batch relies on every earlier sol for each sol
        (issue 26) without hashing them all again each time. "Nobody wrote": on SQLite
        ``PRAGMA data_version`` (unchanged by this connection's own commits); on PostgreSQL
        the transaction snapshot (``pg_current_snapshot()``: the next transaction id and
        those in progress), which any commit changes: one changed by this connection's own
        write transactions alone (their ids, nothing else assigned or in progress) keeps
        what was verified, as on SQLite. The sols those writes touched have new chain
        entries and are recomputed either way."""
        conn = self._conn
        if sols is None or conn.in_transaction:
            return chain.verify(conn, self.key, sols)
        conn.execute("BEGIN")
        try:
            version = conn.execute(
                "SELECT pg_current_snapshot()::text" if self.backend == "postgresql"
                else "PRAGMA data_version").fetchone()[0]
            if version != self._verified_version:
                own = (self.backend == "postgresql" and self._verified_version is not None
                       and _only_own_commits(self._verified_version, version,
                                             self._own_xids))
                if not own:
                    self._verified = {}
                self._verified_version = version
            self._own_xids.clear()
            return chain.verify(conn, self.key, sols, self._verified)
        finally:
            if conn.in_transaction:
                conn.execute("COMMIT")               # read only: nothing to keep or undo

    @_guarded
    def sols_between(self, vehicle: str, from_sol: int | None = None,
                     to_sol: int | None = None) -> set[tuple[str, int]]:
        """``(vehicle, sol)`` of every sol from ``from_sol`` to ``to_sol`` (inclusive) with
        rows or chain entries (``chain.sols_between``): what ``require_intact`` must cover
        before a query over that range is relied on."""
        return chain.sols_between(self._conn, vehicle, from_sol, to_sol)

    @_guarded
    def vehicles(self) -> list[str]:
        """The vehicles the history records a sol of (its chain entries), sorted; not the
        mission's own entries (``ledger.MISSION_VEHICLE``, its configuration)."""
        return sorted(str(v) for (v,) in self._conn.execute(
            f"SELECT DISTINCT vehicle FROM {chain.CHAIN_TABLE}").fetchall()
            if v != ledger.MISSION_VEHICLE)

    @_guarded
    def latest_sol(self, vehicle: str) -> int | None:
        """The newest sol the history records for ``vehicle`` (None: none)."""
        found = self.sols_between(vehicle)
        return max(sol for _v, sol in found) if found else None

    @_guarded
    def refuse_unsigned_writes(self) -> None:
        """``HistoryError`` when the chain is signed and this process has no key: what it
        would append could not be signed (``chain.append``); said before any work."""
        if self.key is None and chain.head_is_signed(self._conn):
            raise HistoryError(chain.UNSIGNED_WRITE_REASON, path=self.path)

    def require_intact(self, sols: Iterable[tuple[str, int]] | None = None) -> None:
        """Raise ``HistoryError`` naming the first problem when the chain does not verify
        for ``sols`` (what a command is about to rely on)."""
        problems, _summary = self.verify_chain(sols)
        if problems:
            more = f" (and {len(problems) - 1} more; run epec-history verify)" \
                if len(problems) > 1 else ""
            raise HistoryError(f"fails its hash chain: {problems[0]}{more}", path=self.path)

    # -- reading

    @_guarded
    def corrections_near(self, vehicle: str, position_m: Sequence[float], radius_m: float, *,
                         before_sol: int | None = None,
                         exclude_product_ids: Iterable[str] = (),
                         limit: int | None = None) -> list[CorrectionNeighbour]:
        """Accepted corrections of ``vehicle`` whose kinematic position lies within
        ``radius_m`` of ``position_m``, nearest first (paper §6, vicinity check).

        ``before_sol`` keeps only earlier sols; observations naming any product id in
        ``exclude_product_ids`` are left out (an uplink's own pair); ``limit`` keeps the
        nearest ``limit`` (:func:`vicinity.nearest`)."""
        query_m = tuple(plain(position_m, 3, what="position_m", error=HistoryError))
        radius_m = float(radius_m)
        if not math.isfinite(radius_m) or radius_m < 0:
            raise HistoryError(f"vicinity radius {radius_m!r} must be a finite number >= 0")
        rows = vicinity.nearest(self._conn, self.spatial_index, vehicle, query_m, radius_m,
                                before_sol, self._ids_of(exclude_product_ids), limit)
        names = self._product_ids([r[0] for r in rows])
        return [CorrectionNeighbour(sol, *names[obs_id], (x, y, z), (cx, cy, cz),
                                    math.sqrt(d2))
                for obs_id, x, y, z, sol, cx, cy, cz, d2 in rows]

    @_guarded
    def corrections_near_many(self, vehicle: str,
                              queries: Sequence[tuple[Sequence[float], Iterable[str]]],
                              radius_m: float, *, before_sol: int | None = None,
                              limit: int | None = None) -> list[list[CorrectionNeighbour]]:
        """:meth:`corrections_near` for many points at once: ``queries`` are ``(position_m,
        exclude_product_ids)``, one list of neighbours each, the same as one call per point
        gives. A sol's pairs (or targets) are answered in a handful of statements, not one
        (a network round trip on PostgreSQL) per pair (issue 25)."""
        radius_m = float(radius_m)
        if not math.isfinite(radius_m) or radius_m < 0:
            raise HistoryError(f"vicinity radius {radius_m!r} must be a finite number >= 0")
        points = [tuple(plain(p, 3, what="position_m", error=HistoryError))
                  for p, _names in queries]
        names = [set(n) for _p, n in queries]
        ids_by_name = self._ids_by_name(set().union(*names)) if names else {}
        excluded = [{i for n in wanted for i in ids_by_name.get(n, ())} for wanted in names]
        groups = vicinity.nearest_many(self._conn, vehicle, points, radius_m, before_sol,
                                       excluded, limit)
        products = self._product_ids(sorted({r[0] for g in groups for r in g}))
        return [[CorrectionNeighbour(sol, *products[obs_id], (x, y, z), (cx, cy, cz),
                                     math.sqrt(d2))
                 for obs_id, x, y, z, sol, cx, cy, cz, d2 in group] for group in groups]

    def _ids_by_name(self, product_ids: Iterable[str]) -> dict[str, set[int]]:
        """The observation ids naming each product id (as left or right product)."""
        out: dict[str, set[int]] = {}
        names = sorted(set(product_ids))
        for start in range(0, len(names), _IN_CHUNK):
            chunk = names[start:start + _IN_CHUNK]
            marks = ", ".join("?" * len(chunk))
            for obs_id, left, right in self._conn.execute(
                    f"SELECT id, left_product_id, right_product_id FROM observations WHERE "
                    f"left_product_id IN ({marks}) UNION SELECT id, left_product_id, "
                    f"right_product_id FROM observations WHERE right_product_id IN ({marks})",
                    chunk + chunk).fetchall():
                out.setdefault(left, set()).add(obs_id)
                out.setdefault(right, set()).add(obs_id)
        return out

    def _ids_of(self, product_ids: Iterable[str]) -> tuple[int, ...]:
        names = sorted(set(product_ids))
        if not names:
            return ()
        marks = ", ".join("?" * len(names))
        rows = self._conn.execute(
            f"SELECT id FROM observations WHERE left_product_id IN ({marks}) "
            f"UNION SELECT id FROM observations WHERE right_product_id IN ({marks})",
            names + names).fetchall()
        return tuple(r[0] for r in rows)

    def _product_ids(self, ids: Sequence[int]) -> dict[int, tuple[str, str]]:
        out: dict[int, tuple[str, str]] = {}
        ids = list(ids)
        for start in range(0, len(ids), _IN_CHUNK):
            chunk = ids[start:start + _IN_CHUNK]
            rows = self._conn.execute(
                "SELECT id, left_product_id, right_product_id FROM observations "
                f"WHERE id IN ({', '.join('?' * len(chunk))})", chunk).fetchall()
            out.update({r[0]: (r[1], r[2]) for r in rows})
        return out

    @_guarded
    def uplinks_for_target(self, vehicle: str, target_id: str) -> list[UplinkRecord]:
        """Every recorded uplink for the target, oldest first."""
        return self.uplinks_for_targets(vehicle, (target_id,))

    @_guarded
    def uplinks_for_targets(self, vehicle: str, target_ids: Iterable[str], *,
                            before_sol: int | None = None) -> list[UplinkRecord]:
        """Every recorded uplink for any of the targets (of sols before ``before_sol``),
        oldest first: one query for a whole sol's verification candidates."""
        ids = sorted(set(target_ids))
        if not ids:
            return []
        sql = (_select(UplinkRecord, "uplinks") + " WHERE vehicle = ? AND target_id IN "
               f"({', '.join('?' * len(ids))})" + ("" if before_sol is None else " AND sol < ?")
               + " ORDER BY sol, id")
        params = [vehicle, *ids] + ([] if before_sol is None else [int(before_sol)])
        return [from_row(UplinkRecord, r) for r in self._rows(sql, params)]

    @_guarded
    def uplink_joints_for_targets(self, vehicle: str, target_ids: Iterable[str], *,
                                  before_sol: int | None = None
                                  ) -> list[tuple[str, int, tuple[float, ...]]]:
        """``(digest, sol, joints_rad)`` of every recorded uplink for any of the targets (of
        sols before ``before_sol``), oldest first: what a sol matches its pairs' joints
        against to find the commands they image, without reading whole records."""
        ids = sorted(set(target_ids))
        out = []
        for start in range(0, len(ids), _IN_CHUNK):
            chunk = ids[start:start + _IN_CHUNK]
            sql = ("SELECT digest, sol, joints_json FROM uplinks WHERE vehicle = ? AND "
                   f"target_id IN ({', '.join('?' * len(chunk))})"
                   + ("" if before_sol is None else " AND sol < ?") + " ORDER BY sol, id")
            params = [vehicle, *chunk] + ([] if before_sol is None else [int(before_sol)])
            rows = self._conn.execute(sql, params).fetchall()
            # one JSON document for the chunk: a C parse, not one call per uplink
            joints = json.loads("[" + ",".join(j for _d, _s, j in rows) + "]")
            if len(joints) != len(rows):         # a text that is not one array each
                joints = [json.loads(j) for _d, _s, j in rows]
            out += [(d, int(sol), tuple(j)) for (d, sol, _j), j in zip(rows, joints)]
        return sorted(out, key=lambda row: row[1])            # stable: id order within a sol

    @_guarded
    def uplinks_by_digests(self, digests: Iterable[str]) -> list[UplinkRecord]:
        """The recorded uplinks with these digests, oldest first (by sol, then id)."""
        wanted = sorted(set(digests))
        records = []
        for start in range(0, len(wanted), _IN_CHUNK):
            chunk = wanted[start:start + _IN_CHUNK]
            records += [from_row(UplinkRecord, r) for r in self._rows(
                _select(UplinkRecord, "uplinks") + f" WHERE digest IN "
                f"({', '.join('?' * len(chunk))}) ORDER BY sol, id", chunk)]
        return sorted(records, key=lambda u: u.sol)          # stable: id order within a sol

    @_guarded
    def uplink(self, digest: str) -> UplinkRecord | None:
        """The uplink recorded with ``digest``, if any."""
        rows = self._rows(_select(UplinkRecord, "uplinks") + " WHERE digest = ?", (digest,))
        return from_row(UplinkRecord, rows[0]) if rows else None

    @_guarded
    def last_approved(self, vehicle: str, target_id: str, *,
                      exclude_digest: str | None = None) -> UplinkRecord | None:
        """The most recently approved uplink for the target (``exclude_digest`` left out:
        a review compares a command with the one approved before it)."""
        rows = self._rows(
            _select(UplinkRecord, "uplinks", "u") + " JOIN approvals a ON a.digest = u.digest "
            "WHERE u.vehicle = ? AND u.target_id = ? AND u.digest IS NOT ? "
            "ORDER BY a.approved_utc DESC, a.id DESC LIMIT 1",
            (vehicle, target_id, exclude_digest))
        return from_row(UplinkRecord, rows[0]) if rows else None

    @_guarded
    def approved_before(self, vehicle: str, *, before_sol: int) -> list[UplinkRecord]:
        """The approved uplinks of sols before ``before_sol``, latest sol first (then the
        latest approval): the candidates for a review's baseline (SPEC §5); a superseded or
        revoked command's approvals are void (the command ledger)."""
        rows = self._rows(
            _select(UplinkRecord, "uplinks", "u") + " JOIN (SELECT digest, max(id) AS last "
            "FROM approvals GROUP BY digest) a ON a.digest = u.digest "
            "WHERE u.vehicle = ? AND u.sol < ? AND u.digest NOT IN (SELECT digest FROM "
            "commands WHERE state IN ('superseded', 'revoked')) "   # approvals voided
            "ORDER BY u.sol DESC, a.last DESC",
            (vehicle, int(before_sol)))
        return [from_row(UplinkRecord, r) for r in rows]

    @_guarded
    def approvals(self, digest: str) -> list[ApprovalRecord]:
        """The approvals recorded for one uplink digest, oldest first."""
        rows = self._rows(_select(ApprovalRecord, "approvals")
                          + " WHERE digest = ? ORDER BY approved_utc, id", (digest,))
        return [from_row(ApprovalRecord, r) for r in rows]

    @_guarded
    def observations(self, vehicle: str | None = None, from_sol: int | None = None,
                     to_sol: int | None = None) -> list[ObservationRecord]:
        """Observations (accepted and rejected), by vehicle, sol, then id."""
        return self._by_sol(ObservationRecord, "observations", vehicle, from_sol, to_sol)

    def _by_sol(self, record_type: type, table: str, vehicle: str | None,
                from_sol: int | None, to_sol: int | None) -> list:
        where, params = _sol_filter(vehicle, from_sol, to_sol)
        rows = self._rows(_select(record_type, table) + where + " ORDER BY vehicle, sol, id",
                          params)
        return [from_row(record_type, r) for r in rows]

    @_guarded
    def target_ids(self, vehicle: str, *, before_sol: int) -> set[str]:
        """The target ids observations of sols before ``before_sol`` were associated with."""
        rows = self._conn.execute(
            "SELECT DISTINCT target_id FROM observations WHERE vehicle = ? AND sol < ? "
            "AND target_id IS NOT NULL", (vehicle, int(before_sol))).fetchall()
        return {r[0] for r in rows if r[0]}

    @_guarded
    def correction_arrays(self, vehicle: str | None = None, from_sol: int | None = None,
                          to_sol: int | None = None) -> CorrectionArrays:
        """Accepted corrections with a vision position, as arrays, ordered by vehicle and sol.
        """
        where, params = _sol_filter(vehicle, from_sol, to_sol, extra=(
            "status = 'accepted' AND corr_x IS NOT NULL AND vis_x IS NOT NULL",))
        rows = self._conn.execute(
            "SELECT vehicle, sol, kin_x, kin_y, kin_z, vis_x, vis_y, vis_z, "
            f"corr_x, corr_y, corr_z FROM observations{where} ORDER BY vehicle, sol, id",
            params).fetchall()
        if not rows:
            empty3 = np.zeros((0, 3))
            return CorrectionArrays(np.array([], dtype=str), np.zeros(0, dtype=int),
                                    empty3, empty3.copy(), empty3.copy())
        vehicles = np.array([r[0] for r in rows], dtype=str)
        numbers = np.array([r[1:] for r in rows], dtype=float)
        return CorrectionArrays(vehicles, numbers[:, 0].astype(int), numbers[:, 1:4],
                                numbers[:, 4:7], numbers[:, 7:10])

    @_guarded
    def verifications(self, vehicle: str | None = None, from_sol: int | None = None,
                      to_sol: int | None = None) -> list[VerificationRecord]:
        """Verifications (final errors at the commanded targets), by vehicle and sol."""
        return self._by_sol(VerificationRecord, "verifications", vehicle, from_sol, to_sol)

    @_guarded
    def camera_model(self, sha256: str) -> dict[str, Any] | None:
        """The camera model mapping recorded under ``sha256`` (None when unknown)."""
        row = self._conn.execute("SELECT model_json FROM camera_models WHERE sha256 = ?",
                                 (sha256,)).fetchone()
        return None if row is None else json.loads(row[0])

    def camera(self, sha256: str):
        """The camera model recorded under ``sha256`` as a ``camera_models`` object, the one
        way every reader of the history builds one (None when unknown)."""
        from camera_models.io import model_from_mapping

        mapping = self.camera_model(sha256)
        return (None if mapping is None
                else model_from_mapping(mapping, f"history camera model {sha256[:12]}"))

    @_guarded
    def record_calibration(self, record: CalibrationRecord) -> None:
        """Record a calibration file (a rerun that wrote the same bytes replaces its row)."""
        row = {**to_row(record), "recorded_utc": now_utc()}
        conn = self._conn
        with self._write_transaction():
            conn.execute(_CALIBRATION_UPSERT, row)
            # the chain covers a calibration as a row of its last sol (history/chain.py)
            chain.append(conn, record.vehicle, int(record.last_sol), self.key, now_utc())

    @_guarded
    def calibrations(self, vehicle: str | None = None) -> list[CalibrationRecord]:
        """Recorded calibrations, by vehicle and latest sol."""
        where, params = _sol_filter(vehicle, None, None)
        rows = self._rows(_select(CalibrationRecord, "calibrations") + where
                          + " ORDER BY vehicle, last_sol, id", params)
        return [from_row(CalibrationRecord, r) for r in rows]

    # -- the command ledger (SPEC §5, §9; ledger.py)

    @_guarded
    def commands(self, vehicle: str | None = None, from_sol: int | None = None,
                 to_sol: int | None = None, state: str | None = None,
                 digests: Sequence[str] | None = None) -> list[ledger.CommandEntry]:
        """The commands (``epec-history log``), newest first; two queries in all."""
        return ledger.entries(self._conn, vehicle=vehicle, from_sol=from_sol, to_sol=to_sol,
                              state=state, digests=digests)

    @_guarded
    def command(self, digest: str) -> ledger.CommandEntry | None:
        """One command by its uplink digest, None when the history records none."""
        found = ledger.entries(self._conn, digests=[digest])
        return found[0] if found else None

    @_guarded
    def command_events(self, digest: str) -> list[ledger.CommandEvent]:
        """The events of one command, oldest first."""
        return ledger.events(self._conn, digest)

    @_guarded
    def command_state(self, digest: str) -> tuple[str, str | None] | None:
        """(state, successor digest) of a command, None when not recorded."""
        return ledger.state_of(self._conn, digest)

    @_guarded
    def move_command(self, digest: str, wanted: str, by: str, detail: str = "") -> None:
        """``revoked`` or ``uplinked`` (``epec-history revoke | mark-uplinked``), in one
        transaction with its chain entry; ``ledger.LedgerRefusal`` when its state does not
        allow it or its sol fails the hash chain (a new entry would seal the tampered rows),
        and when the history records no such command."""
        conn = self._conn
        with self._write_transaction():
            self._refuse_unless_intact(conn.execute(
                "SELECT vehicle, sol FROM uplinks WHERE digest = ? UNION "
                "SELECT vehicle, sol FROM commands WHERE digest = ?",
                (digest, digest)).fetchall())
            ledger.ensure_command(conn, digest, now_utc())
            try:
                vehicle, sol = ledger.transition(conn, digest, wanted, by, detail, now_utc())
            except LookupError:             # refused, exit 1, as show's (SPEC §9)
                raise ledger.LedgerRefusal(f"{digest} is not a command this history "
                                           "records") from None
            chain.append(conn, vehicle, sol, self.key, now_utc())

    @_guarded
    def mission_config(self) -> tuple[str, str, str, str] | None:
        """(sha256, canonical JSON, recorded_utc, recorded_by) of the mission's
        configuration, None when none is recorded yet."""
        return ledger.mission_config(self._conn)

    @_guarded
    def recorded_config(self, config_sha256: str) -> str | None:
        """The canonical JSON of a configuration a run or the mission recorded."""
        return ledger.config_by_sha256(self._conn, config_sha256)

    @_guarded
    def set_mission_config(self, config_sha256: str, config_json: str,
                           by: str | None = None) -> None:
        """``epec-history config --set``: the mission's configuration from now on."""
        conn = self._conn
        # every sol, before the writer's lock is taken (a large history's rows take
        # seconds to recompute, and concurrent runs would time out on the lock)
        problems, _summary = self.verify_chain()
        if problems:
            raise ledger.LedgerRefusal(_chain_refusal(self.path, problems))
        with self._write_transaction():
            vehicle, sol = ledger.set_mission_config(conn, config_sha256, config_json, by,
                                                     now_utc())
            chain.append(conn, vehicle, sol, self.key, now_utc())

    def _refuse_unless_intact(self, sols) -> None:
        """``ledger.LedgerRefusal`` naming the first problem when the chain of ``sols``
        does not verify: inside a ledger change's transaction, before its chain entry would
        seal whatever was changed behind the chain's back."""
        problems, _summary = chain.verify(self._conn, self.key,
                                          [(str(v), int(n)) for v, n in sols])
        if problems:
            raise ledger.LedgerRefusal(_chain_refusal(self.path, problems))

    @_guarded
    def counts(self) -> Mapping[str, int]:
        """Row counts per table (for status lines and tests)."""
        return {t: self._conn.execute(f"SELECT count(*) FROM {t}").fetchone()[0]
                for t in ("observations", "uplinks", "approvals", "verifications")}
