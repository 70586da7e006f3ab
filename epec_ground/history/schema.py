"""The history's schema: numbered migrations, applied in order (one transaction each).

:data:`MIGRATIONS` is the numbered list; opening a database applies the missing ones in
order, each in its own transaction together with its ``schema_version`` row, so a database
of any older version is brought up to date and a newer one is refused (``HistoryError``:
upgrade the software). Applied migrations never change: a new column is a new migration.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from epec_ground.base.errors import HistoryError
from epec_ground.history import dialect
from epec_ground.history.vicinity import cell_key


def now_utc() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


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
    """Whether this sqlite3 build has the R*Tree module (never on PostgreSQL)."""
    if dialect.is_postgres(conn):
        return False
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
    # R*Tree is SQLite's: a PostgreSQL history always uses the grid-cell index.
    use_rtree = spatial_index == "rtree" and not dialect.is_postgres(conn)
    if use_rtree:
        if not rtree_available(conn):
            raise HistoryError("this sqlite3 build has no R*Tree module; "
                               "open with spatial_index='grid'")
        conn.execute(_RTREE_DDL)
        conn.execute("INSERT INTO observations_rtree SELECT id, kin_x, kin_x, kin_y, kin_y, "
                     "kin_z, kin_z FROM observations WHERE cell IS NOT NULL")
    conn.execute("INSERT INTO history_meta (key, value) VALUES ('spatial_index', ?)",
                 ("rtree" if use_rtree else "grid",))


def _migration_3_hash_chain(conn: sqlite3.Connection, spatial_index: str) -> None:
    """The hash chain (``history/chain.py``): the ``sol_chain`` table, and one entry for
    every sol already recorded, so a history from before it is covered from now on; and
    ``uplinks.state``: 'pending' from the sol's transaction until its file is written,
    then 'written' (a row never claims a file that does not exist)."""
    from epec_ground.history import chain

    conn.execute("ALTER TABLE uplinks ADD COLUMN state TEXT NOT NULL DEFAULT 'written' "
                 "CHECK (state IN ('pending', 'written'))")
    conn.execute("ALTER TABLE uplinks ADD COLUMN writer TEXT")    # host:pid while pending
    # A sol's rows are read by (vehicle, sol) to hash them; uplinks had no such index.
    conn.execute("CREATE INDEX uplinks_by_sol ON uplinks (vehicle, sol)")
    chain.adopt_existing(conn, now_utc())


def _migration_5_calibration(conn: sqlite3.Connection, spatial_index: str) -> None:
    """In-situ calibration (SPEC §8): per observation the gravity vector, each eye's
    detection sigma and the digests of the nominal camera models of its products; the
    models themselves once each (``camera_models``); the calibrations written."""
    _execute_script(conn, """
        ALTER TABLE observations ADD COLUMN gravity_json TEXT;
        ALTER TABLE observations ADD COLUMN left_sigma_px_json TEXT;
        ALTER TABLE observations ADD COLUMN right_sigma_px_json TEXT;
        ALTER TABLE observations ADD COLUMN left_camera_sha256 TEXT;
        ALTER TABLE observations ADD COLUMN right_camera_sha256 TEXT;
        CREATE TABLE camera_models (
            sha256 TEXT PRIMARY KEY,
            model_json TEXT NOT NULL
        );
        CREATE TABLE calibrations (
            id INTEGER PRIMARY KEY,
            calibration_id TEXT NOT NULL,
            vehicle TEXT NOT NULL,
            first_sol INTEGER NOT NULL,
            last_sol INTEGER NOT NULL,
            observations INTEGER NOT NULL,
            usable INTEGER NOT NULL,
            path TEXT NOT NULL,
            sha256 TEXT NOT NULL UNIQUE,
            fit_rms_px REAL, heldout_rms_px REAL, heldout_error_m REAL,
            condition_number REAL,
            recorded_utc TEXT NOT NULL
        );
        CREATE INDEX calibrations_by_vehicle ON calibrations (vehicle, last_sol)
    """)


def _migration_6_ledger(conn: sqlite3.Connection, spatial_index: str) -> None:
    """The command ledger (SPEC §5, §9; ``history/ledger.py``): each uplink's state,
    successor and events, the configurations runs and approvals were judged under, and the
    mission's configuration; every uplink already recorded becomes a command (the latest of
    its vehicle, sol and target current, the others superseded by it), then each sol with
    commands is chained again (its rows changed)."""
    from epec_ground.history import chain, ledger

    ledger.create_tables(conn)
    conn.execute("ALTER TABLE approvals ADD COLUMN config_sha256 TEXT")
    ledger.adopt_existing(conn, now_utc())
    key = chain.load_key()
    for vehicle, sol in conn.execute("SELECT DISTINCT vehicle, sol FROM uplinks "
                                     "ORDER BY vehicle, sol").fetchall():
        chain.append(conn, vehicle, int(sol), key, now_utc())


def _migration_7_camera_units(conn: sqlite3.Connection, spatial_index: str) -> None:
    """The camera of each observation (``FRONT_HAZCAM``) and the unit of each eye (the
    products' ``INSTRUMENT_SERIAL_NUMBER``): a calibration is tied to the camera and units
    its sols were imaged by (SPEC §8). NULL where the label did not say, and in the rows
    already there (their chain digests stay as they were)."""
    _execute_script(conn, """
        ALTER TABLE observations ADD COLUMN camera TEXT;
        ALTER TABLE observations ADD COLUMN left_serial_number TEXT;
        ALTER TABLE observations ADD COLUMN right_serial_number TEXT
    """)


MIGRATIONS: tuple[Migration, ...] = (
    Migration(1, "observations, uplinks, approvals, verifications", _migration_1_tables),
    Migration(2, "3-D vicinity index (grid cells; optional R*Tree)",
              _migration_2_spatial_index),
    Migration(3, "hash chain over each sol's rows (tamper evidence, optional HMAC); "
                 "uplinks.state pending/written",
              _migration_3_hash_chain),
    Migration(5, "in-situ calibration: gravity, detection sigmas and camera models per "
                 "observation; calibrations", _migration_5_calibration),
    Migration(6, "command ledger: states, successors, events; mission and run "
                 "configurations; the configuration of each approval", _migration_6_ledger),
    Migration(7, "the camera and camera units (serial numbers) of each observation",
              _migration_7_camera_units),
)
LATEST_VERSION = MIGRATIONS[-1].version
_OUR_TABLES = {"schema_version", "observations", "uplinks", "approvals", "verifications",
               "history_meta", "sol_chain", "observations_rtree", "observations_rtree_node",
               "observations_rtree_parent", "observations_rtree_rowid",
               "camera_models", "calibrations", "commands", "command_events", "configs"}


def schema_version(conn: sqlite3.Connection) -> int:
    """The highest applied migration (0 for a new, empty database)."""
    if not dialect.has_table(conn, "schema_version"):
        return 0
    row = conn.execute("SELECT max(version) FROM schema_version").fetchone()
    return int(row[0] or 0)


def migrate(conn: sqlite3.Connection, path: Path, spatial_index: str,
            migrations: Sequence[Migration] = MIGRATIONS) -> None:
    """Apply the migrations this database lacks (refuse a newer or a foreign database)."""
    version = schema_version(conn)
    latest = migrations[-1].version
    if version > latest:
        raise HistoryError(f"schema version {version} is newer than this software knows "
                           f"({latest}); upgrade epec-ground", path=path)
    if version == latest:
        return
    conn.execute("BEGIN IMMEDIATE")
    try:
        version = schema_version(conn)   # another process may have migrated meanwhile
        if version == 0:
            foreign = dialect.table_names(conn, views=True) - _OUR_TABLES
            if foreign:
                kind = "a PostgreSQL" if dialect.is_postgres(conn) else "an SQLite"
                empty = ("; --new-history needs an empty database"
                         if dialect.is_postgres(conn) else "")
                raise HistoryError(f"{kind} database but not an EPEC history (tables: "
                                   f"{', '.join(sorted(foreign))}){empty}", path=path)
            conn.execute("CREATE TABLE schema_version (version INTEGER PRIMARY KEY, "
                         "description TEXT NOT NULL, applied_utc TEXT NOT NULL)")
        for migration in migrations:
            if migration.version <= version:
                continue
            migration.apply(conn, spatial_index)
            conn.execute("INSERT INTO schema_version VALUES (?, ?, ?)",
                         (migration.version, migration.description, now_utc()))
        conn.execute("COMMIT")
    except BaseException:
        rollback(conn)
        raise


def rollback(conn: sqlite3.Connection) -> None:
    """Roll back the open transaction, if any (``dialect.rollback``)."""
    dialect.rollback(conn)
