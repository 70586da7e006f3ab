"""The 3-D vicinity index of accepted corrections (paper §6): grid cells, or an R*Tree.

Accepted corrections are indexed by their kinematic position: always through the integer
``cell`` column (:func:`cell_key`) and a covering B-tree index, and, when the history was
created with ``spatial_index="rtree"``, in an SQLite R*Tree as well (``schema.py``,
migration 2). :func:`nearest` answers "the accepted corrections within r of p".
"""

from __future__ import annotations

import math
import sqlite3
from collections.abc import Sequence
from typing import Any

from epec_ground.history import dialect

GRID_CELL_M = 0.05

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


_D2 = ("((kin_x - :qx) * (kin_x - :qx) + (kin_y - :qy) * (kin_y - :qy)"
       " + (kin_z - :qz) * (kin_z - :qz))")

# CROSS JOIN keeps the R*Tree as the outer loop (the planner would otherwise scan the
# vehicle's rows and probe the tree for each).
_RTREE_SQL = (f"SELECT o.id, kin_x, kin_y, kin_z, sol, corr_x, corr_y, corr_z, {_D2} AS d2"
              " FROM observations_rtree r CROSS JOIN observations o ON o.id = r.id "
              "WHERE r.max_x >= :x0 AND r.min_x <= :x1 AND r.max_y >= :y0 "
              "AND r.min_y <= :y1 AND r.max_z >= :z0 AND r.min_z <= :z1 "
              "AND o.vehicle = :vehicle{filters} AND d2 <= :r2 ORDER BY d2 LIMIT :limit")
# ``+sol``: the sol bound must not tempt the planner away from the cell index.
_GRID_SQL = (f"SELECT id, kin_x, kin_y, kin_z, sol, corr_x, corr_y, corr_z, {_D2} AS d2 "
             "FROM observations WHERE vehicle = :vehicle AND cell BETWEEN :cell0 AND :cell1"
             "{filters} AND d2 <= :r2 ORDER BY d2 LIMIT :limit")


# PostgreSQL (no R*Tree; a select alias cannot be used in WHERE): one statement per box,
# the (x, y) columns of cells as two arrays of range bounds (one round trip, not one each).
_GRID_SQL_PG = (f"SELECT o.id, kin_x, kin_y, kin_z, sol, corr_x, corr_y, corr_z, {_D2} AS d2 "
                "FROM unnest(CAST(:cell0 AS BIGINT[]), CAST(:cell1 AS BIGINT[])) AS r(c0, c1) "
                "JOIN observations o ON o.vehicle = :vehicle AND o.cell BETWEEN r.c0 AND r.c1"
                " WHERE TRUE{filters} AND " + _D2 + " <= :r2 ORDER BY d2{limit}")


def _filters(id_column: str, sol_column: str, before_sol: int | None,
             excluded: Sequence[int]) -> str:
    text = "" if before_sol is None else f" AND {sol_column} < :before_sol"
    if excluded:
        text += f" AND {id_column} NOT IN ({', '.join(str(int(i)) for i in excluded)})"
    return text


def box_query(conn: sqlite3.Connection, spatial_index: str, vehicle: str,
              query_m: Sequence[float], half_m: float, before_sol: int | None,
              excluded: Sequence[int], limit: int | None) -> list[tuple]:
    """Rows ``(id, x, y, z, sol, cx, cy, cz, d2)`` within ``half_m`` of the query point
    (a sphere inside the box ``query +- half_m``), nearest first, at most ``limit``."""
    qx, qy, qz = query_m
    params: dict[str, Any] = {"qx": qx, "qy": qy, "qz": qz, "r2": half_m * half_m,
                              "vehicle": vehicle, "limit": -1 if limit is None else limit}
    if before_sol is not None:
        params["before_sol"] = int(before_sol)
    if dialect.is_postgres(conn):
        low = grid_cell((qx - half_m, qy - half_m, qz - half_m))
        high = grid_cell((qx + half_m, qy + half_m, qz + half_m))
        columns = [(gx, gy) for gx in range(low[0], high[0] + 1)
                   for gy in range(low[1], high[1] + 1)]
        params["cell0"] = [pack_cell(gx, gy, low[2]) for gx, gy in columns]
        params["cell1"] = [pack_cell(gx, gy, high[2]) for gx, gy in columns]
        if limit is None:
            del params["limit"]
        sql = _GRID_SQL_PG.format(filters=_filters("o.id", "sol", before_sol, excluded),
                                  limit="" if limit is None else " LIMIT :limit")
        return conn.execute(sql, params).fetchall()
    if spatial_index == "rtree":
        params.update(x0=qx - half_m, x1=qx + half_m, y0=qy - half_m, y1=qy + half_m,
                      z0=qz - half_m, z1=qz + half_m)
        sql = _RTREE_SQL.format(filters=_filters("o.id", "sol", before_sol, excluded))
        return conn.execute(sql, params).fetchall()
    # One index range per (x, y) column of cells, each through the same cached
    # statement; merging a few short sorted lists in Python is cheaper than preparing
    # a different UNION per query (and an OR of ranges would scan the whole vehicle).
    low = grid_cell((qx - half_m, qy - half_m, qz - half_m))
    high = grid_cell((qx + half_m, qy + half_m, qz + half_m))
    sql = _GRID_SQL.format(filters=_filters("id", "+sol", before_sol, excluded))
    rows: list[tuple] = []
    for gx in range(low[0], high[0] + 1):
        for gy in range(low[1], high[1] + 1):
            params["cell0"] = pack_cell(gx, gy, low[2])
            params["cell1"] = pack_cell(gx, gy, high[2])
            rows.extend(conn.execute(sql, params))
    rows.sort(key=lambda row: row[8])
    return rows if limit is None else rows[:limit]


def nearest(conn: sqlite3.Connection, spatial_index: str, vehicle: str,
            query_m: Sequence[float], radius_m: float, before_sol: int | None,
            excluded: Sequence[int], limit: int | None) -> list[tuple]:
    """:func:`box_query` rows within ``radius_m``, nearest first. With a limit the box grows
    from half a grid cell until ``limit`` neighbours lie inside the sphere inscribed in the
    box (so they are the true nearest) or the box reaches ``radius_m``."""
    half_m = radius_m if limit is None else min(radius_m, GRID_CELL_M / 2)
    while True:
        rows = box_query(conn, spatial_index, vehicle, query_m, half_m, before_sol, excluded,
                         limit)
        if half_m >= radius_m or (limit is not None and len(rows) >= limit):
            return rows
        # Grow to where the local density says ``limit`` neighbours should be.
        growth = 2.0 if not rows else 1.15 * (limit / len(rows)) ** (1.0 / 3.0)
        half_m = min(min(max(growth, 1.25), 4.0) * half_m, radius_m)


#: Cell ranges per statement of :func:`nearest_many` (3 parameters each).
RANGES_PER_STATEMENT = 400


def _range_rows(conn, vehicle: str, ranges: Sequence[tuple[int, int]],
                before_sol: int | None) -> list[list[tuple]]:
    """The accepted corrections of ``vehicle`` in each packed-cell range (``cell`` between
    its bounds), as ``(id, x, y, z, sol, cx, cy, cz)``: a few statements for any number of
    ranges (one round trip each on PostgreSQL), the ranges joined as a VALUES list."""
    out: list[list[tuple]] = [[] for _ in ranges]
    sol_filter = "" if before_sol is None else " AND +o.sol < ?"
    for start in range(0, len(ranges), RANGES_PER_STATEMENT):
        chunk = ranges[start:start + RANGES_PER_STATEMENT]
        values = ", ".join("(?, ?, ?)" for _ in chunk)
        params: list[Any] = [v for i, (c0, c1) in enumerate(chunk, start) for v in (i, c0, c1)]
        params.append(vehicle)
        if before_sol is not None:
            params.append(int(before_sol))
        rows = conn.execute(
            f"WITH r(i, c0, c1) AS (VALUES {values}) SELECT r.i, o.id, o.kin_x, o.kin_y, "
            "o.kin_z, o.sol, o.corr_x, o.corr_y, o.corr_z FROM r JOIN observations o "
            f"ON o.vehicle = ? AND o.cell BETWEEN r.c0 AND r.c1{sol_filter}",
            params).fetchall()
        for row in rows:
            out[row[0]].append(tuple(row[1:]))
    return out


def nearest_many(conn, vehicle: str, queries_m: Sequence[Sequence[float]], radius_m: float,
                 before_sol: int | None, excluded: Sequence[set[int]],
                 limit: int | None) -> list[list[tuple]]:
    """:func:`nearest` for many query points at once (a sol's pairs, issue 25): the same rows
    ``(id, x, y, z, sol, cx, cy, cz, d2)`` per point, nearest first (ties by id), read
    through the grid cells in a handful of statements per growth step of the boxes (all
    points together), never one per point. ``excluded[i]`` are the ids left out for point
    ``i``. The distances are computed here as the SQL does (the same IEEE operations)."""
    half = [radius_m if limit is None else min(radius_m, GRID_CELL_M / 2)] * len(queries_m)
    results: list[list[tuple]] = [[] for _ in queries_m]
    pending = list(range(len(queries_m)))
    while pending:
        ranges: dict[tuple[int, int], int] = {}
        wanted: dict[int, list[int]] = {}
        for q in pending:
            qx, qy, qz = queries_m[q]
            h = half[q]
            low = grid_cell((qx - h, qy - h, qz - h))
            high = grid_cell((qx + h, qy + h, qz + h))
            wanted[q] = [ranges.setdefault((pack_cell(gx, gy, low[2]),
                                            pack_cell(gx, gy, high[2])), len(ranges))
                         for gx in range(low[0], high[0] + 1)
                         for gy in range(low[1], high[1] + 1)]
        by_range = _range_rows(conn, vehicle, list(ranges), before_sol)
        still = []
        for q in pending:
            qx, qy, qz = queries_m[q]
            r2 = half[q] * half[q]
            skip = excluded[q] if q < len(excluded) else set()
            rows = []
            for index in wanted[q]:
                for (obs_id, x, y, z, sol, cx, cy, cz) in by_range[index]:
                    d2 = (x - qx) * (x - qx) + (y - qy) * (y - qy) + (z - qz) * (z - qz)
                    if d2 <= r2 and obs_id not in skip:
                        rows.append((obs_id, x, y, z, sol, cx, cy, cz, d2))
            rows.sort(key=lambda row: (row[8], row[0]))
            if limit is not None:
                rows = rows[:limit]
            if half[q] >= radius_m or (limit is not None and len(rows) >= limit):
                results[q] = rows
                continue
            growth = 2.0 if not rows else 1.15 * (limit / len(rows)) ** (1.0 / 3.0)
            half[q] = min(min(max(growth, 1.25), 4.0) * half[q], radius_m)
            still.append(q)
        pending = still
    return results
