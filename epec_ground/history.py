"""The mission history: every observation, uplink, approval and verification (SQLite).

``epec-correct`` records one sol at a time (:meth:`History.record_sol`, one transaction);
``epec-review`` asks for earlier corrections in the same workspace vicinity (paper §6) and
for the last approved command of a target; ``epec-trend`` reads the correction vectors over
the mission (paper §5.2, Figure 16).

Storage rules
-------------
- WAL journal, ``busy_timeout``: readers never block the writer; a second writer waits up to
  the timeout, then gets a ``HistoryError`` saying the database is locked.
- Schema versions live in the ``schema_version`` table (one row per applied migration).
  :data:`MIGRATIONS` is the numbered list; opening a database applies the missing ones in
  order, each in its own transaction, so a database of any older version is brought up to
  date and a newer one is refused (``HistoryError``: upgrade the software).
- Idempotent: observations are unique on ``(vehicle, left_product_id, right_product_id)``,
  uplinks on ``digest``, verifications on ``(vehicle, sol, target_id)``, approvals on
  ``(digest, reviewer)``; a rerun replaces (upsert), never duplicates.
- Vicinity: accepted corrections are indexed in 3-D by their kinematic position, in an
  SQLite R*Tree when the sqlite3 build has the module, else through integer grid-cell
  columns with a B-tree index (migration 2 chooses, and records the choice).
"""

from __future__ import annotations

import functools
import json
import math
import os
import sqlite3
import time
import urllib.parse
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from epec_ground.errors import HistoryError
from epec_ground.fileio import path_text, regular_file_stat

DEFAULT_TIMEOUT_S = 5.0
GRID_CELL_M = 0.05

Vec3 = tuple[float, float, float]


# --- records ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class ObservationRecord:
    """One stereo observation of the fiducial (one row of ``summary.json``, SPEC §4)."""

    vehicle: str
    sol: int
    sclk_s: float | None
    left_product_id: str
    right_product_id: str
    target_id: str | None
    status: str
    reasons: tuple[str, ...]
    joints_rad: tuple[float, ...]
    kinematic_position_m: Vec3
    vision_position_m: Vec3 | None
    correction_m: Vec3 | None
    ray_gap_m: float | None
    left_px: tuple[float, float] | None
    right_px: tuple[float, float] | None
    score_left: float | None
    score_right: float | None
    contrast_left: float | None
    contrast_right: float | None
    source_dir: str


@dataclass(frozen=True)
class UplinkRecord:
    """One uplink file written by ``epec-correct`` (identified by its digest)."""

    vehicle: str
    sol: int
    target_id: str
    path: str
    digest: str
    tool: str
    joints_rad: tuple[float, ...]
    position_m: Vec3
    approach: Vec3
    designated_position_m: Vec3
    correction_m: Vec3
    source: str

    @classmethod
    def from_document(cls, doc: Any, path: str | Path) -> UplinkRecord:
        """From an ``uplink.UplinkDocument`` (or its dict) read from or written to ``path``."""
        d = doc.to_dict() if hasattr(doc, "to_dict") else dict(doc)
        if not d.get("digest"):
            raise HistoryError(f"uplink {path} has no digest to record it by")
        return cls(vehicle=d["vehicle"], sol=int(d["sol"]), target_id=d["target_id"],
                   path=path_text(path), digest=d["digest"], tool=d["tool"],
                   joints_rad=_floats(d["command"]["joints_rad"], 5, "joints_rad"),
                   position_m=_floats(d["command"]["position_m"], 3, "position_m"),
                   approach=_floats(d["command"]["approach"], 3, "approach"),
                   designated_position_m=_floats(d["designated_position_m"], 3,
                                                 "designated_position_m"),
                   correction_m=_floats(d["correction"]["correction_m"], 3, "correction_m"),
                   source=d["correction"]["source"])


@dataclass(frozen=True)
class VerificationRecord:
    """A later downlink that imaged the arm at the commanded target (Table IV)."""

    vehicle: str
    sol: int
    target_id: str
    uplink_digest: str | None
    designated_position_m: Vec3
    vision_position_m: Vec3
    final_error_m: Vec3
    final_error_norm_m: float


@dataclass(frozen=True)
class ApprovalRecord:
    """A reviewer's approval of one uplink digest."""

    digest: str
    reviewer: str
    approved_utc: str
    approval_path: str


@dataclass(frozen=True, slots=True)
class CorrectionNeighbour:
    """An earlier accepted correction near a query point (``distance_m`` from it)."""

    sol: int
    left_product_id: str
    right_product_id: str
    kinematic_position_m: Vec3
    correction_m: Vec3
    distance_m: float


@dataclass(frozen=True)
class CorrectionArrays:
    """Accepted corrections as arrays, for trends over many records (``epec-trend``)."""

    vehicle: np.ndarray               # (N,) str
    sol: np.ndarray                   # (N,) int
    kinematic_position_m: np.ndarray  # (N, 3)
    vision_position_m: np.ndarray     # (N, 3)
    correction_m: np.ndarray          # (N, 3)

    def __len__(self) -> int:
        return int(self.sol.shape[0])


# --- migrations ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Migration:
    """One numbered schema step; ``apply(conn, spatial_index)`` runs inside the
    transaction that also records the new version, so a step is applied whole or not at all.
    """

    version: int
    description: str
    apply: Callable[[sqlite3.Connection, str], None]


def _execute_script(conn: sqlite3.Connection, script: str) -> None:
    """Run ``;``-separated DDL statement by statement (``executescript`` would COMMIT the
    migration's transaction half-way)."""
    for statement in script.split(";"):
        if statement.strip():
            conn.execute(statement)


def _migration_1_tables(conn: sqlite3.Connection, spatial_index: str) -> None:
    """The four tables and their uniqueness rules (``spatial_index`` is not used here)."""
    _execute_script(conn, """
        CREATE TABLE observations (
            id INTEGER PRIMARY KEY,
            vehicle TEXT NOT NULL,
            sol INTEGER NOT NULL,
            sclk_s REAL,
            left_product_id TEXT NOT NULL,
            right_product_id TEXT NOT NULL,
            target_id TEXT,
            status TEXT NOT NULL CHECK (status IN ('accepted', 'rejected')),
            reasons_json TEXT NOT NULL,
            joints_json TEXT NOT NULL,
            kin_x REAL NOT NULL, kin_y REAL NOT NULL, kin_z REAL NOT NULL,
            vis_x REAL, vis_y REAL, vis_z REAL,
            corr_x REAL, corr_y REAL, corr_z REAL,
            ray_gap_m REAL,
            left_px_json TEXT, right_px_json TEXT,
            score_left REAL, score_right REAL, contrast_left REAL, contrast_right REAL,
            source_dir TEXT NOT NULL,
            recorded_utc TEXT NOT NULL,
            UNIQUE (vehicle, left_product_id, right_product_id)
        );
        CREATE INDEX observations_by_sol ON observations (vehicle, sol);
        CREATE TABLE uplinks (
            id INTEGER PRIMARY KEY,
            digest TEXT NOT NULL UNIQUE,
            vehicle TEXT NOT NULL,
            sol INTEGER NOT NULL,
            target_id TEXT NOT NULL,
            path TEXT NOT NULL,
            tool TEXT NOT NULL,
            joints_json TEXT NOT NULL,
            position_json TEXT NOT NULL,
            approach_json TEXT NOT NULL,
            designated_json TEXT NOT NULL,
            correction_json TEXT NOT NULL,
            source TEXT NOT NULL,
            recorded_utc TEXT NOT NULL
        );
        CREATE INDEX uplinks_by_target ON uplinks (vehicle, target_id, sol);
        CREATE TABLE approvals (
            id INTEGER PRIMARY KEY,
            digest TEXT NOT NULL,
            reviewer TEXT NOT NULL,
            approved_utc TEXT NOT NULL,
            approval_path TEXT NOT NULL,
            UNIQUE (digest, reviewer)
        );
        CREATE TABLE verifications (
            id INTEGER PRIMARY KEY,
            vehicle TEXT NOT NULL,
            sol INTEGER NOT NULL,
            target_id TEXT NOT NULL,
            uplink_digest TEXT,
            designated_json TEXT NOT NULL,
            vision_json TEXT NOT NULL,
            err_x REAL NOT NULL, err_y REAL NOT NULL, err_z REAL NOT NULL,
            error_norm_m REAL NOT NULL,
            recorded_utc TEXT NOT NULL,
            UNIQUE (vehicle, sol, target_id)
        );
        CREATE INDEX verifications_by_sol ON verifications (vehicle, sol);
    """)


_RTREE_DDL = ("CREATE VIRTUAL TABLE observations_rtree USING rtree("
              "id, min_x, max_x, min_y, max_y, min_z, max_z)")


def rtree_available(conn: sqlite3.Connection) -> bool:
    """Whether this sqlite3 build has the R*Tree module."""
    try:
        conn.execute("CREATE VIRTUAL TABLE temp._probe_rtree USING rtree(id, a, b)")
        conn.execute("DROP TABLE temp._probe_rtree")
        return True
    except sqlite3.OperationalError:
        return False


def _migration_2_spatial_index(conn: sqlite3.Connection, spatial_index: str) -> None:
    """The 3-D vicinity index, filled from the rows already there.

    Always: a ``cell`` column holding the packed grid cell (:func:`cell_key`) of each
    accepted correction's kinematic position (NULL for rejected rows) and a covering index
    ``(vehicle, cell, kin_x, kin_y, kin_z, sol, corr_x, corr_y, corr_z)``, so a vicinity
    query reads a few short index ranges and never touches the table. With
    ``spatial_index="rtree"`` (and an sqlite3 build that has the module) an R*Tree of the same
    points is kept as well and queried instead; the choice is recorded in ``history_meta``.
    ``docs/benchmarks.md`` (trend section) measures both: the grid index is the faster one.
    """
    conn.execute("ALTER TABLE observations ADD COLUMN cell INTEGER")
    rows = conn.execute("SELECT id, kin_x, kin_y, kin_z FROM observations "
                        "WHERE status = 'accepted' AND corr_x IS NOT NULL").fetchall()
    conn.executemany("UPDATE observations SET cell = ? WHERE id = ?",
                     [(cell_key((x, y, z)), i) for i, x, y, z in rows])
    conn.execute("CREATE INDEX observations_by_cell ON observations "
                 "(vehicle, cell, kin_x, kin_y, kin_z, sol, corr_x, corr_y, corr_z)")
    conn.execute("CREATE INDEX observations_by_right ON observations (right_product_id)")
    conn.execute("CREATE INDEX observations_by_left ON observations (left_product_id)")
    conn.execute("CREATE TABLE history_meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
    use_rtree = spatial_index == "rtree"
    if use_rtree:
        if not rtree_available(conn):
            raise HistoryError("this sqlite3 build has no R*Tree module; "
                               "open with spatial_index='grid'")
        conn.execute(_RTREE_DDL)
        conn.execute("INSERT INTO observations_rtree SELECT id, kin_x, kin_x, kin_y, kin_y, "
                     "kin_z, kin_z FROM observations WHERE cell IS NOT NULL")
    conn.execute("INSERT INTO history_meta (key, value) VALUES ('spatial_index', ?)",
                 ("rtree" if use_rtree else "grid",))


MIGRATIONS: tuple[Migration, ...] = (
    Migration(1, "observations, uplinks, approvals, verifications", _migration_1_tables),
    Migration(2, "3-D vicinity index (grid cells; optional R*Tree)",
              _migration_2_spatial_index),
)
LATEST_VERSION = MIGRATIONS[-1].version
_OUR_TABLES = {"schema_version", "observations", "uplinks", "approvals", "verifications",
               "history_meta", "observations_rtree", "observations_rtree_node",
               "observations_rtree_parent", "observations_rtree_rowid"}


# --- helpers ---------------------------------------------------------------------------------


def _now_utc() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _floats(values: Any, n: int, what: str) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in np.asarray(values, dtype=float).reshape(-1))
    except (TypeError, ValueError) as exc:
        raise HistoryError(f"{what} is not a vector of numbers") from exc
    if len(out) != n:
        raise HistoryError(f"{what} has {len(out)} values, {n} expected")
    return out


def _opt_floats(values: Any, n: int, what: str) -> tuple[float, ...] | None:
    return None if values is None else _floats(values, n, what)


def _opt_float(value: Any) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _json(value: Any) -> str | None:
    return None if value is None else json.dumps(list(value))


def _unjson(text: str | None) -> tuple | None:
    return None if text is None else tuple(json.loads(text))


_CELL_BITS = 21
_CELL_OFFSET = 1 << (_CELL_BITS - 1)
_CELL_MASK = (1 << _CELL_BITS) - 1


def grid_cell(position_m: Sequence[float]) -> tuple[int, int, int]:
    """Integer grid cell ``floor(p / GRID_CELL_M)`` of a position, per axis."""
    return tuple(int(math.floor(c / GRID_CELL_M)) for c in position_m)  # type: ignore[return-value]


def pack_cell(gx: int, gy: int, gz: int) -> int:
    """One 63-bit integer per cell, z fastest: cells of one (x, y) column are contiguous,
    so a box of cells is one index range per (x, y). Cells are clamped to +-52 km."""
    def part(g: int) -> int:
        return min(max(g + _CELL_OFFSET, 0), _CELL_MASK)
    return (part(gx) << (2 * _CELL_BITS)) | (part(gy) << _CELL_BITS) | part(gz)


def cell_key(position_m: Sequence[float]) -> int:
    """The packed grid cell of a position (the ``cell`` column of ``observations``)."""
    return pack_cell(*grid_cell(position_m))


def _rollback(conn: sqlite3.Connection) -> None:
    """Roll back the open transaction, if SQLite has not already (it does by itself on a
    full disk; a second ROLLBACK would then hide the real error behind "no transaction")."""
    if conn.in_transaction:
        conn.execute("ROLLBACK")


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


def _describe(exc: sqlite3.Error, timeout_s: float, step: str | None = None) -> str:
    text = str(exc)
    lowered = text.lower()
    at = f" while {step}" if step else ""
    if "locked" in lowered or "busy" in lowered:
        return f"database is locked by another process{at} (waited {timeout_s:g} s)"
    if "disk is full" in lowered or "disk full" in lowered:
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
            raise HistoryError(_describe(exc, self.timeout_s), path=self.path) from exc

    return wrapper


_OBS_COLUMNS = (
    "vehicle, sol, sclk_s, left_product_id, right_product_id, target_id, status, reasons_json,"
    " joints_json, kin_x, kin_y, kin_z, vis_x, vis_y, vis_z, corr_x, corr_y, corr_z,"
    " ray_gap_m, left_px_json, right_px_json, score_left, score_right, contrast_left,"
    " contrast_right, source_dir")
_OBS_COLUMN_NAMES = tuple(c.strip() for c in _OBS_COLUMNS.split(","))
_N_OBS_COLUMNS = len(_OBS_COLUMN_NAMES)
_UPLINK_COLUMNS = (
    "vehicle, sol, target_id, path, digest, tool, joints_json, position_json, approach_json,"
    " designated_json, correction_json, source")


def _observation_from_row(row: Sequence[Any]) -> ObservationRecord:
    vis = None if row[12] is None else (row[12], row[13], row[14])
    corr = None if row[15] is None else (row[15], row[16], row[17])
    return ObservationRecord(
        vehicle=row[0], sol=row[1], sclk_s=row[2], left_product_id=row[3],
        right_product_id=row[4], target_id=row[5], status=row[6],
        reasons=tuple(json.loads(row[7])), joints_rad=tuple(json.loads(row[8])),
        kinematic_position_m=(row[9], row[10], row[11]), vision_position_m=vis,
        correction_m=corr, ray_gap_m=row[18], left_px=_unjson(row[19]),
        right_px=_unjson(row[20]), score_left=row[21], score_right=row[22],
        contrast_left=row[23], contrast_right=row[24], source_dir=row[25])


def _uplink_from_row(row: Sequence[Any]) -> UplinkRecord:
    return UplinkRecord(
        vehicle=row[0], sol=row[1], target_id=row[2], path=row[3], digest=row[4], tool=row[5],
        joints_rad=tuple(json.loads(row[6])), position_m=tuple(json.loads(row[7])),
        approach=tuple(json.loads(row[8])), designated_position_m=tuple(json.loads(row[9])),
        correction_m=tuple(json.loads(row[10])), source=row[11])


def _sol_filter(column_prefix: str, vehicle: str | None, from_sol: int | None,
                to_sol: int | None) -> tuple[str, list[Any]]:
    clauses, params = [], []
    if vehicle is not None:
        clauses.append(f"{column_prefix}vehicle = ?")
        params.append(vehicle)
    if from_sol is not None:
        clauses.append(f"{column_prefix}sol >= ?")
        params.append(int(from_sol))
    if to_sol is not None:
        clauses.append(f"{column_prefix}sol <= ?")
        params.append(int(to_sol))
    return (" WHERE " + " AND ".join(clauses)) if clauses else "", params


# --- the database ----------------------------------------------------------------------------


class History:
    """The mission history database. Open with :meth:`open` (a context manager)."""

    def __init__(self, conn: sqlite3.Connection, path: Path, timeout_s: float,
                 spatial_index: str):
        self._conn = conn
        self.path = path
        self.timeout_s = timeout_s
        self.spatial_index = spatial_index
        self._obs_upsert_sql = (
            f"INSERT INTO observations ({_OBS_COLUMNS}, recorded_utc, cell) "
            f"VALUES ({', '.join('?' * (_N_OBS_COLUMNS + 2))}) "
            "ON CONFLICT (vehicle, left_product_id, right_product_id) DO UPDATE SET "
            + ", ".join(f"{c} = excluded.{c}" for c in (*_OBS_COLUMN_NAMES, "recorded_utc",
                                                        "cell")))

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
        software."""
        path = Path(path)
        if (not create or read_only) and not path.exists():
            raise HistoryError("no such history database", path=path)
        if path.exists() and path.is_dir():
            raise HistoryError("is a directory, not a history database", path=path)
        if path.exists():
            regular_file_stat(path, what="history database", error=HistoryError)
        if read_only:
            return cls._open_read_only(path, timeout_s)
        step = "opening the database"
        try:
            conn = sqlite3.connect(str(path), timeout=timeout_s, isolation_level=None)
        except sqlite3.Error as exc:
            raise HistoryError(_describe(exc, timeout_s, step), path=path) from exc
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
            raise HistoryError(_describe(exc, timeout_s, step), path=path) from exc
        except HistoryError:
            conn.close()
            raise
        return cls(conn, path, timeout_s, row[0])

    @classmethod
    def _open_read_only(cls, path: Path, timeout_s: float) -> History:
        """``mode=ro``; in a folder where SQLite cannot create the ``-shm`` index that WAL
        readers share, and with no ``-wal`` file holding unmerged transactions, the file is
        read as ``immutable`` (no writer can be using it: it could not make its -shm either)."""
        uri = f"file:{urllib.parse.quote(str(path.resolve()))}?mode=ro"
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
                newer = version > latest
                raise HistoryError(
                    f"schema version {version} is {'newer' if newer else 'older'} than this "
                    f"software knows ({latest}); "
                    + ("upgrade epec-ground" if newer else "run epec-correct on it once to "
                       "migrate it (it is opened read-only here)"), path=path)
            step = "reading the spatial index setting"
            row = conn.execute(
                "SELECT value FROM history_meta WHERE key = 'spatial_index'").fetchone()
        except sqlite3.Error as exc:
            if conn is not None:
                conn.close()
            raise HistoryError(_describe(exc, timeout_s, step), path=path) from exc
        except HistoryError:
            if conn is not None:
                conn.close()
            raise
        return cls(conn, path, timeout_s, row[0])

    @staticmethod
    def schema_version(conn: sqlite3.Connection) -> int:
        """The highest applied migration (0 for a new, empty database)."""
        has_table = conn.execute(
            "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'schema_version'"
        ).fetchone()
        if not has_table:
            return 0
        row = conn.execute("SELECT max(version) FROM schema_version").fetchone()
        return int(row[0] or 0)

    @classmethod
    def _migrate(cls, conn: sqlite3.Connection, path: Path, spatial_index: str,
                 migrations: Sequence[Migration] = MIGRATIONS) -> None:
        version = cls.schema_version(conn)
        latest = migrations[-1].version
        if version > latest:
            raise HistoryError(f"schema version {version} is newer than this software knows "
                               f"({latest}); upgrade epec-ground", path=path)
        if version == latest:
            return
        conn.execute("BEGIN IMMEDIATE")
        try:
            version = cls.schema_version(conn)   # another process may have migrated meanwhile
            if version == 0:
                foreign = {r[0] for r in conn.execute(
                    "SELECT name FROM sqlite_master WHERE type IN ('table', 'view')")}
                foreign -= _OUR_TABLES
                if foreign:
                    raise HistoryError("an SQLite database but not an EPEC history (tables: "
                                       f"{', '.join(sorted(foreign))})", path=path)
                conn.execute("CREATE TABLE schema_version (version INTEGER PRIMARY KEY, "
                             "description TEXT NOT NULL, applied_utc TEXT NOT NULL)")
            for migration in migrations:
                if migration.version <= version:
                    continue
                migration.apply(conn, spatial_index)
                conn.execute("INSERT INTO schema_version VALUES (?, ?, ?)",
                             (migration.version, migration.description, _now_utc()))
            conn.execute("COMMIT")
        except BaseException:
            _rollback(conn)
            raise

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

    # -- writing

    @_guarded
    def record_sol(self, vehicle: str, sol: int, observations: Iterable[ObservationRecord],
                   uplinks: Iterable[UplinkRecord] = (),
                   verifications: Iterable[VerificationRecord] = ()) -> None:
        """Record one sol's observations, uplinks and verifications in ONE transaction.

        A rerun replaces the rows it wrote before (same product ids, digests, or
        vehicle/sol/target), never duplicates them. Raises ``HistoryError`` when a record
        belongs to another vehicle or sol."""
        obs_rows = [self._observation_row(o, vehicle, int(sol)) for o in observations]
        uplink_rows = [self._uplink_row(u, vehicle) for u in uplinks]
        verification_rows = [self._verification_row(v, vehicle) for v in verifications]
        conn = self._conn
        conn.execute("BEGIN IMMEDIATE")
        try:
            conn.executemany(self._obs_upsert_sql, obs_rows)
            if self.spatial_index == "rtree":
                self._update_rtree(obs_rows)
            for row in uplink_rows:
                conn.execute(
                    f"INSERT INTO uplinks ({_UPLINK_COLUMNS}, recorded_utc) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?) "
                    "ON CONFLICT (digest) DO UPDATE SET vehicle = excluded.vehicle, "
                    "sol = excluded.sol, target_id = excluded.target_id, path = excluded.path,"
                    " tool = excluded.tool, joints_json = excluded.joints_json, "
                    "position_json = excluded.position_json, "
                    "approach_json = excluded.approach_json, "
                    "designated_json = excluded.designated_json, "
                    "correction_json = excluded.correction_json, source = excluded.source, "
                    "recorded_utc = excluded.recorded_utc", row)
            for row in verification_rows:
                conn.execute(
                    "INSERT INTO verifications (vehicle, sol, target_id, uplink_digest, "
                    "designated_json, vision_json, err_x, err_y, err_z, error_norm_m, "
                    "recorded_utc) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?) "
                    "ON CONFLICT (vehicle, sol, target_id) DO UPDATE SET "
                    "uplink_digest = excluded.uplink_digest, "
                    "designated_json = excluded.designated_json, "
                    "vision_json = excluded.vision_json, err_x = excluded.err_x, "
                    "err_y = excluded.err_y, err_z = excluded.err_z, "
                    "error_norm_m = excluded.error_norm_m, recorded_utc = excluded.recorded_utc",
                    row)
            conn.execute("COMMIT")
        except BaseException:
            _rollback(conn)
            raise

    def _observation_row(self, o: ObservationRecord, vehicle: str, sol: int) -> tuple:
        if o.vehicle != vehicle or int(o.sol) != sol:
            raise HistoryError(f"observation {o.left_product_id}/{o.right_product_id} is for "
                               f"{o.vehicle} sol {o.sol}, not {vehicle} sol {sol}",
                               path=self.path)
        if o.status not in ("accepted", "rejected"):
            raise HistoryError(f"observation status {o.status!r} is not accepted/rejected",
                               path=self.path)
        kin = _floats(o.kinematic_position_m, 3, "kinematic_position_m")
        vis = _opt_floats(o.vision_position_m, 3, "vision_position_m")
        corr = _opt_floats(o.correction_m, 3, "correction_m")
        if corr is not None and not all(math.isfinite(c) for c in corr):
            corr = None
        accepted = o.status == "accepted" and corr is not None
        row = (o.vehicle, sol, _opt_float(o.sclk_s), o.left_product_id, o.right_product_id,
               o.target_id, o.status, json.dumps([str(r) for r in o.reasons]),
               json.dumps(list(_floats(o.joints_rad, len(tuple(o.joints_rad)), "joints_rad"))),
               *kin, *(vis if vis is not None else (None, None, None)),
               *(corr if corr is not None else (None, None, None)),
               _opt_float(o.ray_gap_m),
               _json(_opt_floats(o.left_px, 2, "left_px")),
               _json(_opt_floats(o.right_px, 2, "right_px")),
               _opt_float(o.score_left), _opt_float(o.score_right),
               _opt_float(o.contrast_left), _opt_float(o.contrast_right), str(o.source_dir),
               _now_utc(), cell_key(kin) if accepted else None)
        return row

    def _update_rtree(self, obs_rows: Sequence[tuple]) -> None:
        """Keep the optional R*Tree in step with the rows just upserted."""
        conn = self._conn
        for row in obs_rows:
            (obs_id,) = conn.execute(
                "SELECT id FROM observations WHERE vehicle = ? AND left_product_id = ? "
                "AND right_product_id = ?", (row[0], row[3], row[4])).fetchone()
            conn.execute("DELETE FROM observations_rtree WHERE id = ?", (obs_id,))
            if row[-1] is not None:
                x, y, z = row[9:12]
                conn.execute("INSERT INTO observations_rtree VALUES (?, ?, ?, ?, ?, ?, ?)",
                             (obs_id, x, x, y, y, z, z))

    def _uplink_row(self, u: UplinkRecord, vehicle: str) -> tuple:
        if u.vehicle != vehicle:
            raise HistoryError(f"uplink {u.digest} is for {u.vehicle}, not {vehicle}",
                               path=self.path)
        return (u.vehicle, int(u.sol), u.target_id, str(u.path), u.digest, u.tool,
                json.dumps(list(_floats(u.joints_rad, 5, "joints_rad"))),
                json.dumps(list(_floats(u.position_m, 3, "position_m"))),
                json.dumps(list(_floats(u.approach, 3, "approach"))),
                json.dumps(list(_floats(u.designated_position_m, 3, "designated_position_m"))),
                json.dumps(list(_floats(u.correction_m, 3, "correction_m"))), u.source,
                _now_utc())

    def _verification_row(self, v: VerificationRecord, vehicle: str) -> tuple:
        if v.vehicle != vehicle:
            raise HistoryError(f"verification of {v.target_id} is for {v.vehicle}, "
                               f"not {vehicle}", path=self.path)
        err = _floats(v.final_error_m, 3, "final_error_m")
        return (v.vehicle, int(v.sol), v.target_id, v.uplink_digest,
                json.dumps(list(_floats(v.designated_position_m, 3, "designated_position_m"))),
                json.dumps(list(_floats(v.vision_position_m, 3, "vision_position_m"))),
                *err, float(v.final_error_norm_m), _now_utc())

    @_guarded
    def record_approval(self, digest: str, reviewer: str, approved_utc: str,
                        approval_path: str | Path, *, uplink: UplinkRecord | None = None
                        ) -> None:
        """Record a reviewer's approval of the uplink with ``digest`` (idempotent on
        ``(digest, reviewer)``); ``uplink`` is recorded too, in the same transaction, when
        the history does not hold it yet (a file reviewed against another history)."""
        conn = self._conn
        conn.execute("BEGIN IMMEDIATE")
        try:
            if uplink is not None:
                if uplink.digest != digest:
                    raise HistoryError(f"uplink {uplink.digest} is not {digest}",
                                       path=self.path)
                conn.execute(
                    f"INSERT INTO uplinks ({_UPLINK_COLUMNS}, recorded_utc) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?) "
                    "ON CONFLICT (digest) DO NOTHING", self._uplink_row(uplink, uplink.vehicle))
            conn.execute(
                "INSERT INTO approvals (digest, reviewer, approved_utc, approval_path) "
                "VALUES (?, ?, ?, ?) ON CONFLICT (digest, reviewer) DO UPDATE SET "
                "approved_utc = excluded.approved_utc, approval_path = excluded.approval_path",
                (digest, reviewer, approved_utc, str(approval_path)))
            conn.execute("COMMIT")
        except BaseException:
            _rollback(conn)
            raise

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
        nearest ``limit``. With a limit the search grows a box from half a grid cell,
        growing it until ``limit`` neighbours lie inside the sphere inscribed in the box (so
        they are the true nearest) or the box reaches ``radius_m``."""
        query_m = _floats(position_m, 3, "position_m")
        radius_m = float(radius_m)
        if not math.isfinite(radius_m) or radius_m < 0:
            raise HistoryError(f"vicinity radius {radius_m!r} must be a finite number >= 0")
        excluded = self._ids_of(exclude_product_ids)
        half_m = radius_m if limit is None else min(radius_m, GRID_CELL_M / 2)
        while True:
            rows = self._box_query(vehicle, query_m, half_m, before_sol, excluded, limit)
            if half_m >= radius_m or (limit is not None and len(rows) >= limit):
                break
            # Grow to where the local density says ``limit`` neighbours should be.
            growth = 2.0 if not rows else 1.15 * (limit / len(rows)) ** (1.0 / 3.0)
            half_m = min(min(max(growth, 1.25), 4.0) * half_m, radius_m)
        names = self._product_ids([r[0] for r in rows])
        return [CorrectionNeighbour(sol, *names[obs_id], (x, y, z), (cx, cy, cz),
                                    math.sqrt(d2))
                for obs_id, x, y, z, sol, cx, cy, cz, d2 in rows]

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
        if not ids:
            return {}
        rows = self._conn.execute(
            "SELECT id, left_product_id, right_product_id FROM observations "
            f"WHERE id IN ({', '.join('?' * len(ids))})", list(ids)).fetchall()
        return {r[0]: (r[1], r[2]) for r in rows}

    def _box_query(self, vehicle: str, query_m: Vec3, half_m: float, before_sol: int | None,
                   excluded: tuple[int, ...], limit: int | None) -> list[tuple]:
        """Rows ``(id, x, y, z, sol, cx, cy, cz, d2)`` within ``half_m`` of the query point
        (a sphere inside the box ``query +- half_m``), nearest first, at most ``limit``."""
        qx, qy, qz = query_m
        params: dict[str, Any] = {"qx": qx, "qy": qy, "qz": qz, "r2": half_m * half_m,
                                  "vehicle": vehicle, "limit": -1 if limit is None else limit}
        where = ""
        if before_sol is not None:
            where += " AND sol < :before_sol"
            params["before_sol"] = int(before_sol)
        if excluded:
            where += f" AND id NOT IN ({', '.join(str(int(i)) for i in excluded)})"
        d2 = ("((kin_x - :qx) * (kin_x - :qx) + (kin_y - :qy) * (kin_y - :qy)"
              " + (kin_z - :qz) * (kin_z - :qz))")
        if self.spatial_index == "rtree":
            params.update(x0=qx - half_m, x1=qx + half_m, y0=qy - half_m, y1=qy + half_m,
                          z0=qz - half_m, z1=qz + half_m)
            sql = (f"SELECT o.id, kin_x, kin_y, kin_z, sol, corr_x, corr_y, corr_z, {d2} AS d2"
                   # CROSS JOIN keeps the R*Tree as the outer loop (the planner would
                   # otherwise scan the vehicle's rows and probe the tree for each).
                   " FROM observations_rtree r CROSS JOIN observations o ON o.id = r.id "
                   "WHERE r.max_x >= :x0 AND r.min_x <= :x1 AND r.max_y >= :y0 "
                   "AND r.min_y <= :y1 AND r.max_z >= :z0 AND r.min_z <= :z1 "
                   f"AND o.vehicle = :vehicle{where.replace(' id ', ' o.id ')} "
                   "AND d2 <= :r2 ORDER BY d2 LIMIT :limit")
            return self._conn.execute(sql, params).fetchall()
        # One index range per (x, y) column of cells, each through the same cached
        # statement; merging a few short sorted lists in Python is cheaper than preparing
        # a different UNION per query (and an OR of ranges would scan the whole vehicle).
        low = grid_cell((qx - half_m, qy - half_m, qz - half_m))
        high = grid_cell((qx + half_m, qy + half_m, qz + half_m))
        sql = (f"SELECT id, kin_x, kin_y, kin_z, sol, corr_x, corr_y, corr_z, {d2} AS d2 "
               "FROM observations WHERE vehicle = :vehicle AND cell BETWEEN :cell0 AND :cell1"
               f"{where.replace('AND sol <', 'AND +sol <')} AND d2 <= :r2 "
               "ORDER BY d2 LIMIT :limit")
        rows: list[tuple] = []
        for gx in range(low[0], high[0] + 1):
            for gy in range(low[1], high[1] + 1):
                params["cell0"] = pack_cell(gx, gy, low[2])
                params["cell1"] = pack_cell(gx, gy, high[2])
                rows.extend(self._conn.execute(sql, params))
        rows.sort(key=lambda row: row[8])
        return rows if limit is None else rows[:limit]

    @_guarded
    def uplinks_for_target(self, vehicle: str, target_id: str) -> list[UplinkRecord]:
        """Every recorded uplink for the target, oldest first."""
        rows = self._conn.execute(
            f"SELECT {_UPLINK_COLUMNS} FROM uplinks WHERE vehicle = ? AND target_id = ? "
            "ORDER BY sol, id", (vehicle, target_id)).fetchall()
        return [_uplink_from_row(r) for r in rows]

    @_guarded
    def uplink(self, digest: str) -> UplinkRecord | None:
        """The uplink recorded with ``digest``, if any."""
        row = self._conn.execute(f"SELECT {_UPLINK_COLUMNS} FROM uplinks WHERE digest = ?",
                                 (digest,)).fetchone()
        return None if row is None else _uplink_from_row(row)

    @_guarded
    def last_approved(self, vehicle: str, target_id: str, *,
                      exclude_digest: str | None = None) -> UplinkRecord | None:
        """The most recently approved uplink for the target (``exclude_digest`` left out:
        a review compares a command with the one approved before it)."""
        cols = ", ".join(f"u.{c.strip()}" for c in _UPLINK_COLUMNS.split(","))
        row = self._conn.execute(
            f"SELECT {cols} FROM uplinks u JOIN approvals a ON a.digest = u.digest "
            "WHERE u.vehicle = ? AND u.target_id = ? AND u.digest IS NOT ? "
            "ORDER BY a.approved_utc DESC, a.id DESC LIMIT 1",
            (vehicle, target_id, exclude_digest)).fetchone()
        return None if row is None else _uplink_from_row(row)

    @_guarded
    def approvals(self, digest: str) -> list[ApprovalRecord]:
        """The approvals recorded for one uplink digest, oldest first."""
        rows = self._conn.execute(
            "SELECT digest, reviewer, approved_utc, approval_path FROM approvals "
            "WHERE digest = ? ORDER BY approved_utc, id", (digest,)).fetchall()
        return [ApprovalRecord(*r) for r in rows]

    @_guarded
    def observations(self, vehicle: str | None = None, from_sol: int | None = None,
                     to_sol: int | None = None) -> list[ObservationRecord]:
        """Observations (accepted and rejected), by vehicle, sol, then id."""
        where, params = _sol_filter("", vehicle, from_sol, to_sol)
        rows = self._conn.execute(
            f"SELECT {_OBS_COLUMNS} FROM observations{where} ORDER BY vehicle, sol, id",
            params).fetchall()
        return [_observation_from_row(r) for r in rows]

    @_guarded
    def correction_arrays(self, vehicle: str | None = None, from_sol: int | None = None,
                          to_sol: int | None = None) -> CorrectionArrays:
        """Accepted corrections with a vision position, as arrays, ordered by vehicle and sol.
        """
        where, params = _sol_filter("", vehicle, from_sol, to_sol)
        where += (" AND " if where else " WHERE ") + (
            "status = 'accepted' AND corr_x IS NOT NULL AND vis_x IS NOT NULL")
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
        where, params = _sol_filter("", vehicle, from_sol, to_sol)
        rows = self._conn.execute(
            "SELECT vehicle, sol, target_id, uplink_digest, designated_json, vision_json, "
            f"err_x, err_y, err_z, error_norm_m FROM verifications{where} "
            "ORDER BY vehicle, sol, id", params).fetchall()
        return [VerificationRecord(r[0], r[1], r[2], r[3], tuple(json.loads(r[4])),
                                   tuple(json.loads(r[5])), (r[6], r[7], r[8]), r[9])
                for r in rows]

    @_guarded
    def counts(self) -> Mapping[str, int]:
        """Row counts per table (for status lines and tests)."""
        return {t: self._conn.execute(f"SELECT count(*) FROM {t}").fetchone()[0]
                for t in ("observations", "uplinks", "approvals", "verifications")}
