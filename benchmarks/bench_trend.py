"""History vicinity queries and ``epec-trend`` on a 100,000-record mission history.

Builds a synthetic, seeded history (two vehicles, corrections that vary smoothly over the
workspace plus noise, observations clustered around a few targets per sol, one injected
drift), then measures, side by side in the same run:

- the vicinity query (``History.corrections_near``) through the grid-cell covering index
  (the default), the optional R*Tree, and the baselines a user would otherwise write: a
  plain SQL scan with the distance in the WHERE clause, and numpy brute force over every
  row loaded into memory;
- ``epec-trend`` end to end (read, statistics, CUSUM drift flags, two PNGs, CSV).

Run: ``.venv/bin/python benchmarks/bench_trend.py [--records 100000] [--queries 1000]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
# The repository root first (no script here is named like a package module: bench_*.py).
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _report import markdown_table, write_section  # noqa: E402

from epec_ground.history import History, ObservationRecord, VerificationRecord  # noqa: E402

WORKSPACE_LOW_M = np.array([0.55, -0.45, -0.05])
WORKSPACE_HIGH_M = np.array([1.05, 0.45, 0.45])
DRIFT_VEHICLE, DRIFT_FROM_SOL = "MER2", 600
DRIFT_CENTER_M, DRIFT_RADIUS_M, DRIFT_STEP_M = np.array([0.8, 0.1, 0.2]), 0.12, 0.004


def correction_field_m(vehicle: str, position_m: np.ndarray) -> np.ndarray:
    """A smooth workspace-dependent correction (mean ~7 mm, paper §5.2 / Figure 16)."""
    offset = {"MER1": np.array([0.006, -0.003, 0.002]),
              "MER2": np.array([0.004, 0.002, -0.004])}[vehicle]
    gradient = np.array([[0.010, -0.004, 0.002], [0.003, 0.008, -0.002],
                         [-0.002, 0.004, 0.012]])
    return offset + (position_m - np.array([0.8, 0.0, 0.2])) @ gradient.T


def synthetic_sol(vehicle: str, sol: int, n: int, rng: np.random.Generator):
    """``n`` observations of one sol around 1-3 targets, and 0-1 verifications."""
    targets = rng.uniform(WORKSPACE_LOW_M, WORKSPACE_HIGH_M, size=(int(rng.integers(1, 4)), 3))
    kinematic = targets[rng.integers(0, len(targets), n)] + rng.normal(0.0, 0.04, (n, 3))
    kinematic = np.clip(kinematic, WORKSPACE_LOW_M, WORKSPACE_HIGH_M)
    correction = correction_field_m(vehicle, kinematic) + rng.normal(0.0, 0.0007, (n, 3))
    if vehicle == DRIFT_VEHICLE and sol >= DRIFT_FROM_SOL:
        near = np.linalg.norm(kinematic - DRIFT_CENTER_M, axis=1) < DRIFT_RADIUS_M
        correction[near, 2] += DRIFT_STEP_M
    vision = kinematic - correction
    status = np.where(rng.random(n) < 0.05, "rejected", "accepted")
    observations = [ObservationRecord(
        vehicle=vehicle, sol=sol, sclk_s=1.0e8 + sol * 88775.0 + i,
        left_product_id=f"{vehicle}_{sol:04d}_{i:03d}L",
        right_product_id=f"{vehicle}_{sol:04d}_{i:03d}R",
        target_id=None, status=str(status[i]), reasons=(), joints_rad=(0.0, -0.8, 2.0, -1.2, 0.0),
        kinematic_position_m=tuple(kinematic[i]), vision_position_m=tuple(vision[i]),
        correction_m=tuple(correction[i]), ray_gap_m=3e-4, left_px=None, right_px=None,
        score_left=None, score_right=None, contrast_left=None, contrast_right=None,
        source_dir=f"/downlink/{vehicle}/sol{sol:04d}") for i in range(n)]
    verifications = []
    if rng.random() < 0.2:
        error = rng.normal(0.0, 0.0008, 3)
        verifications.append(VerificationRecord(
            vehicle, sol, "T1", None, tuple(targets[0]), tuple(targets[0] + error),
            tuple(error), float(np.linalg.norm(error))))
    return observations, verifications


def build_history(path: Path, records: int, seed: int, spatial_index: str = "grid") -> float:
    """Fill a history with ``records`` observations; returns the seconds it took."""
    rng = np.random.default_rng(seed)
    per_sol = 50
    sols = records // (2 * per_sol)
    start = time.perf_counter()
    with History.open(path, spatial_index=spatial_index) as history:
        for sol in range(sols):
            for vehicle in ("MER1", "MER2"):
                observations, verifications = synthetic_sol(vehicle, sol, per_sol, rng)
                history.record_sol(vehicle, sol, observations, verifications=verifications)
    return time.perf_counter() - start


def median_ms(fn, queries: np.ndarray, repeat: int = 1) -> tuple[float, float, float]:
    """Median and 95th percentile milliseconds per call, and mean results per call."""
    times, found = [], []
    for _ in range(repeat):
        for q in queries:
            t0 = time.perf_counter()
            found.append(len(fn(q)))
            times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times), float(np.percentile(times, 95)), float(np.mean(found))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=int, default=100_000)
    parser.add_argument("--queries", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=2007)
    parser.add_argument("--no-write", action="store_true", help="do not update the doc")
    args = parser.parse_args()

    from click.testing import CliRunner

    from epec_ground.cli.trend import main as trend_main
    from epec_ground.config import ChecksConfig

    VICINITY_MAX_NEIGHBOURS = ChecksConfig().vicinity_max_neighbours

    radius_m = ChecksConfig().vicinity_radius_m
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        grid_db, rtree_db = tmp / "grid.sqlite", tmp / "rtree.sqlite"
        build_s = build_history(grid_db, args.records, args.seed)
        build_rtree_s = build_history(rtree_db, args.records, args.seed, "rtree")
        rng = np.random.default_rng(args.seed + 1)
        queries = rng.uniform(WORKSPACE_LOW_M, WORKSPACE_HIGH_M, size=(args.queries, 3))
        rows = []
        with History.open(grid_db) as grid, History.open(rtree_db) as rtree:
            arrays = grid.correction_arrays(vehicle="MER1")
            conn = grid._conn   # the baseline a user would write: plain SQL, no index

            def sql_scan(q):
                return conn.execute(
                    "SELECT sol, left_product_id, right_product_id, kin_x, kin_y, kin_z, "
                    "corr_x, corr_y, corr_z, ((kin_x-?1)*(kin_x-?1) + (kin_y-?2)*(kin_y-?2) "
                    "+ (kin_z-?3)*(kin_z-?3)) AS d2 FROM observations NOT INDEXED "
                    "WHERE vehicle = 'MER1' AND status = 'accepted' AND d2 <= ?4 "
                    "ORDER BY d2", (*q, radius_m ** 2)).fetchall()

            def numpy_brute(q):
                d = np.linalg.norm(arrays.kinematic_position_m - q, axis=1)
                return np.flatnonzero(d <= radius_m)[np.argsort(d[d <= radius_m])]

            cases = [
                (f"grid index, nearest {VICINITY_MAX_NEIGHBOURS} (what epec-review asks)",
                 lambda q: grid.corrections_near("MER1", q, radius_m,
                                                 limit=VICINITY_MAX_NEIGHBOURS)),
                (f"R*Tree, nearest {VICINITY_MAX_NEIGHBOURS}",
                 lambda q: rtree.corrections_near("MER1", q, radius_m,
                                                  limit=VICINITY_MAX_NEIGHBOURS)),
                ("grid index, all within radius",
                 lambda q: grid.corrections_near("MER1", q, radius_m)),
                ("R*Tree, all within radius",
                 lambda q: rtree.corrections_near("MER1", q, radius_m)),
                ("baseline: SQL scan, all within radius", sql_scan),
                ("baseline: numpy over rows in memory, all within radius", numpy_brute),
            ]
            for name, fn in cases:
                n_queries = queries if "baseline" not in name else queries[:50]
                med, p95, found = median_ms(fn, n_queries)
                rows.append([name, len(n_queries), f"{med:.3f}", f"{p95:.3f}", f"{found:.0f}"])
                print(f"{name:58s} median {med:8.3f} ms  p95 {p95:8.3f} ms  found {found:.0f}")
            load_s = time.perf_counter()
            grid.correction_arrays()
            load_s = time.perf_counter() - load_s

        out = tmp / "trend-out"
        trend_times = []
        for _ in range(3):
            t0 = time.perf_counter()
            result = CliRunner().invoke(trend_main, ["--history", str(grid_db), "--out",
                                                     str(out), "--json"])
            trend_times.append(time.perf_counter() - t0)
            assert result.exit_code == 0, result.output
        import json
        import subprocess

        command = [str(Path(sys.executable).with_name("epec-trend")), "--history",
                   str(grid_db), "--out", str(out)]
        process_times = []
        for _ in range(3):
            t0 = time.perf_counter()
            subprocess.run(command, check=True, capture_output=True)
            process_times.append(time.perf_counter() - t0)
        report = json.loads(result.output)
        flags = report["drift"]
        drift_hit = [f for f in flags if f["vehicle"] == DRIFT_VEHICLE and f["component"] == "z"
                     and f["direction"] == "+"]
        print(f"build {build_s:.1f} s (rtree {build_rtree_s:.1f} s); epec-trend "
              f"{min(trend_times):.2f} s in-process, {min(process_times):.2f} s as a "
              f"process; drift flags {len(flags)} "
              f"({len(drift_hit)} on the injected +z step)")

    body = (
        f"Synthetic history: {args.records:,} observations (2 vehicles x "
        f"{args.records // 100} sols x 50, seed {args.seed}), clustered around 1-3 targets "
        f"per sol in a {np.prod(WORKSPACE_HIGH_M - WORKSPACE_LOW_M):.3f} m³ workspace; "
        f"{args.queries} seeded query points; radius {radius_m} m "
        "(`checks.vicinity_radius_m`). Times are per query.\n\n"
        + markdown_table(["vicinity query (MER1 half of the history)", "queries",
                          "median (ms)", "p95 (ms)", "neighbours returned"], rows)
        + "\n\nThe baselines ran the first 50 of the query points (hence their different "
        "neighbour mean). With a limit (the review's vicinity check) the grid-cell covering "
        "index is the fastest: its box grows from half a cell, and a covering B-tree range "
        "costs less per candidate than an R*Tree visit; asked for every neighbour within "
        "the radius, both indexes spend their time building the ~700 Python records, and "
        "numpy over rows already in memory is quicker once those rows are loaded "
        f"({load_s:.2f} s). The R*Tree stays available "
        "(`History.open(path, spatial_index=\"rtree\")`) for comparison. "
        f"Load average during the run: {os.getloadavg()[0]:.1f} on 2 cores shared with "
        "other work, so p95 figures include scheduling stalls.\n\n"
        + markdown_table(["step", "seconds"], [
            ["build the history (record_sol per vehicle and sol, grid index)",
             f"{build_s:.1f}"],
            ["build the same history with the R*Tree as well", f"{build_rtree_s:.1f}"],
            ["read all accepted corrections as arrays", f"{load_s:.2f}"],
            ["`epec-trend --json` end to end (best of 3): read, statistics, CUSUM, "
             "trend.png, field.png, trend.csv", f"{min(trend_times):.2f}"],
            ["`epec-trend` as a new process (interpreter start and imports included, "
             "table output, best of 3)", f"{min(process_times):.2f}"],
        ])
        + f"\n\nDrift flags raised: {len(flags)}; on the injected +{DRIFT_STEP_M * 1e3:.0f} mm "
        f"z step of {DRIFT_VEHICLE} from sol {DRIFT_FROM_SOL}: {len(drift_hit)} region(s)"
        + (f", first alarm on sol {min(f['alarm_sol'] for f in drift_hit)}." if drift_hit
           else ".")
    )
    if not args.no_write:
        write_section("trend", "History vicinity queries and epec-trend",
                      ".venv/bin/python benchmarks/bench_trend.py", body)


if __name__ == "__main__":
    main()
