"""The mission history: every observation, uplink, approval and verification, in an SQLite
file (the embedded default) or a PostgreSQL database (a team's shared history, issue 25).

``epec-correct`` records one sol at a time (:meth:`History.record_sol`, one transaction);
``epec-review`` asks for earlier corrections in the same workspace vicinity (paper §6) and
for the last approved command of a target; ``epec-trend`` reads the correction vectors over
the mission (paper §5.2, Figure 16).

Storage rules
-------------
- WAL journal, ``busy_timeout``: readers never block the writer; a second writer waits up to
  the timeout, then gets a ``HistoryError`` saying the database is locked.
- Schema versions live in the ``schema_version`` table (one row per applied migration):
  ``schema.py`` holds the numbered :data:`MIGRATIONS`; a database of any older version is
  brought up to date and a newer one is refused (``HistoryError``: upgrade the software).
- Idempotent: observations are unique on ``(vehicle, left_product_id, right_product_id)``,
  uplinks on ``digest``, verifications on ``(vehicle, sol, target_id)``, approvals on
  ``(digest, reviewer)``; a rerun replaces (upsert), never duplicates.
- Vicinity: accepted corrections are indexed in 3-D by their kinematic position, in an
  SQLite R*Tree when the sqlite3 build has the module, else through integer grid-cell
  columns with a B-tree index (migration 2 chooses, and records the choice; ``vicinity.py``).

The package: ``records`` (the record types, each declaring its columns), ``schema``
(migrations), ``vicinity`` (the grid index and its queries), ``store`` (:class:`History`),
``location`` (what ``--history`` names: a path or a ``postgresql://`` URI), ``postgres``
(the psycopg connection speaking the same SQL) and ``dialect`` (what differs: the
catalogue, rows by name, the hash chain's row text).

Backends: one interface. :meth:`History.open` takes a path or a URI; on PostgreSQL a
writer's transaction takes one advisory lock (the chain stays linear across workstations),
a reader's snapshot is REPEATABLE READ, read-only opens read in read-only transactions, and
the vicinity index is the grid (no R*Tree).
"""

from epec_ground.history.records import (
    ApprovalRecord,
    CalibrationRecord,
    CorrectionArrays,
    CorrectionNeighbour,
    ObservationRecord,
    UplinkRecord,
    Vec3,
    VerificationRecord,
)
from epec_ground.history.schema import LATEST_VERSION, MIGRATIONS, Migration, rtree_available
from epec_ground.history.store import DEFAULT_TIMEOUT_S, History
from epec_ground.history.vicinity import GRID_CELL_M, cell_key, grid_cell, pack_cell

__all__ = [
    "DEFAULT_TIMEOUT_S", "GRID_CELL_M", "LATEST_VERSION", "MIGRATIONS", "ApprovalRecord",
    "CalibrationRecord",
    "CorrectionArrays", "CorrectionNeighbour", "History", "Migration", "ObservationRecord",
    "UplinkRecord", "Vec3", "VerificationRecord", "cell_key", "grid_cell", "pack_cell",
    "rtree_available",
]
