"""One sol's history work on each backend, against an empty history and a large one (issue 25).

A seeded synthetic mission: ``--commands`` earlier commands (one accepted observation and one
uplink each, ``--targets`` targets a sol, over the workspace), then ONE new sol of
``--pairs`` pairs near the earlier ones, and what ``epec-correct`` asks of the history for
it: the vicinity neighbours of every pair (``corrections_near_many``, paper §6), the earlier
uplinks of its targets, the hash chain of every earlier sol a decision relies on
(``require_intact``), the sol's transaction (``record_sol``, pending) and ``mark_written``.
The same sol is timed against an empty history and against the large one, on SQLite and on
PostgreSQL (``EPEC_TEST_POSTGRES`` or ``--postgres URI``: a server to ``CREATE DATABASE``
on; ``scripts/pg-test-server start`` starts one), best of ``--repeats``.

Run: ``.venv/bin/python benchmarks/bench_history.py [--commands 20000] [--pairs 20] [--seed 25]``
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _report import markdown_table, write_section  # noqa: E402

from epec_ground.config import EpecConfig  # noqa: E402
from epec_ground.history import History, ObservationRecord, UplinkRecord  # noqa: E402

LOW_M, HIGH_M = np.array([0.6, -0.4, 0.0]), np.array([1.0, 0.4, 0.4])
VEHICLE = "MER1"


def observation(sol: int, index: int, kin_m, corr_m, target: str) -> ObservationRecord:
    kin = tuple(float(c) for c in kin_m)
    corr = tuple(float(c) for c in corr_m)
    return ObservationRecord(
        vehicle=VEHICLE, sol=sol, sclk_s=1.5e8 + sol * 88775.0 + index,
        left_product_id=f"L{sol:05d}_{index}", right_product_id=f"R{sol:05d}_{index}",
        target_id=target, status="accepted", reasons=(), joints_rad=(0.1, -0.2, 0.3, -0.4, 0.5),
        kinematic_position_m=kin, vision_position_m=tuple(np.subtract(kin, corr)),
        correction_m=corr, ray_gap_m=2e-4, left_px=(512.25, 300.5), right_px=(498.0, 301.75),
        score_left=0.91, score_right=0.88, contrast_left=120.0, contrast_right=-95.5,
        source_dir=f"/downlink/sol{sol:05d}")


def joints_of(sol: int, target: str) -> tuple[float, ...]:
    """The joints a command was uplinked at (distinct per sol and target)."""
    rng = np.random.default_rng([sol, int(target[1:])])
    return tuple(float(j) for j in rng.uniform(-1.5, 1.5, 5))


def uplink(sol: int, target: str, position_m, corr_m) -> UplinkRecord:
    return UplinkRecord(
        vehicle=VEHICLE, sol=sol, target_id=target,
        path=f"/out/{VEHICLE}_sol{sol:04d}_{target}.yaml",
        digest=f"sha256:{sol:08d}{target:>8}".replace(" ", "0") + "0" * 48, tool="MB",
        joints_rad=joints_of(sol, target), position_m=tuple(map(float, position_m)),
        approach=(0.0, 0.0, 1.0), designated_position_m=tuple(map(float, position_m)),
        correction_m=tuple(map(float, corr_m)), source="fresh")


def fill(history: History, commands: int, targets: int, rng: np.random.Generator) -> float:
    """``commands`` earlier commands, ``targets`` a sol (sols 1..): seconds taken."""
    start = time.perf_counter()
    sols = max(1, commands // targets)
    for sol in range(1, sols + 1):
        kin = rng.uniform(LOW_M, HIGH_M, size=(targets, 3))
        corr = rng.normal(0.005, 0.002, size=(targets, 3))
        ids = [f"T{i + 1}" for i in range(targets)]
        history.record_sol(VEHICLE, sol, [observation(sol, i, kin[i], corr[i], ids[i])
                                          for i in range(targets)],
                           [uplink(sol, ids[i], kin[i], corr[i]) for i in range(targets)])
    return time.perf_counter() - start


def one_sol(history: History, sol: int, pairs: int, targets: int, seed: int) -> dict:
    """The history work of one sol, timed by stage: ``pipeline.decide.gather_context`` (every
    history read of the sol: the vicinity neighbours of each pair, the earlier commands its
    pairs image, the hash chain of each earlier sol relied on), then the sol's transaction
    and ``mark_written``. The pairs image the previous sol's commands (verification)."""
    from types import SimpleNamespace

    from epec_ground.pipeline.decide import gather_context

    rng = np.random.default_rng(seed)
    kin = rng.uniform(LOW_M, HIGH_M, size=(pairs, 3))
    corr = rng.normal(0.005, 0.002, size=(pairs, 3))
    ids = [f"T{i % targets + 1}" for i in range(pairs)]
    obs = [observation(sol, i, kin[i], corr[i], ids[i]) for i in range(pairs)]
    sm = SimpleNamespace(vehicle=VEHICLE, sol=sol, targets=None, pairs=[
        SimpleNamespace(measurement=SimpleNamespace(
            vehicle=VEHICLE, sol=sol, kinematic_position_m=tuple(kin[i]),
            product_ids=(o.left_product_id, o.right_product_id),
            joints_rad=joints_of(sol - 1, ids[i]))) for i, o in enumerate(obs)])
    start = time.perf_counter()
    context = gather_context(history, sm, EpecConfig())
    read_s = time.perf_counter() - start
    ups = [uplink(sol, ids[i], kin[i], corr[i]) for i in range(min(pairs, targets))]
    history.record_sol(VEHICLE, sol, obs, ups, pending=True)
    history.mark_written(VEHICLE, sol, [u.digest for u in ups])
    total_s = time.perf_counter() - start
    return {"read_s": read_s, "write_s": total_s - read_s, "total_s": total_s,
            "neighbours": sum(len(g) for g in context.neighbours),
            "imaged": len(context.uplinks)}


def postgres_database(admin: str) -> str:
    import psycopg

    name = f"epec_bench_{uuid.uuid4().hex[:8]}"
    with psycopg.connect(admin, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}" TEMPLATE template0')
    scheme, sep, rest = admin.partition("://")
    authority, _slash, tail = rest.partition("/")
    _db, question, query = tail.partition("?")
    return f"{scheme}{sep}{authority}/{name}{question}{query}"


def drop_database(admin: str, uri: str) -> None:
    import psycopg

    name = uri.partition("://")[2].partition("/")[2].partition("?")[0]
    with psycopg.connect(admin, autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def measure(backend: str, args, folder: Path, admin: str | None) -> dict:
    """Best-of-``repeats`` seconds of the sol against an empty and a large history, each
    repeat on a new connection, as each ``epec-correct`` run opens one (nothing verified
    by an earlier repeat is trusted: the chain of every earlier sol is recomputed)."""
    out = {"backend": backend}
    for case, commands in (("empty", 0), ("large", args.commands)):
        location = (folder / f"{case}.sqlite" if backend == "sqlite"
                    else postgres_database(admin))
        try:
            with History.open(location) as history:
                out[f"{case}_build_s"] = fill(history, commands, args.targets,
                                              np.random.default_rng(args.seed))
            base_sol = commands // args.targets + 1
            runs, warm = [], []
            for r in range(args.repeats):
                with History.open(location, create=False) as history:
                    runs.append(one_sol(history, base_sol + 2 * r, args.pairs, args.targets,
                                        args.seed + 1000))
                    # the next sol of a batch, on the same connection: the sols it verified
                    # are trusted while nobody else wrote (its own commit drops them on
                    # PostgreSQL, not on SQLite)
                    warm.append(one_sol(history, base_sol + 2 * r + 1, args.pairs,
                                        args.targets, args.seed + 1000))
            out[f"{case}_warm_s"] = min(run["total_s"] for run in warm)
            best = min(runs, key=lambda run: run["total_s"])
            out[f"{case}_s"] = best["total_s"]
            out[f"{case}_read_s"] = best["read_s"]
            out[f"{case}_neighbours"] = best["neighbours"]
            out[f"{case}_imaged"] = best["imaged"]
        finally:
            if backend == "postgresql":
                drop_database(admin, str(location))
    out["ratio"] = out["large_s"] / out["empty_s"]
    return out


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True,
                              cwd=Path(__file__).resolve().parents[1]).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--commands", type=int, default=20_000)
    parser.add_argument("--pairs", type=int, default=20)
    parser.add_argument("--targets", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=25)
    parser.add_argument("--postgres", default=os.environ.get("EPEC_TEST_POSTGRES"),
                        help="a PostgreSQL server URI (default: EPEC_TEST_POSTGRES)")
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="epec-bench-history-") as tmp:
        for backend in ("sqlite", "postgresql"):
            if backend == "postgresql" and not args.postgres:
                print("postgresql: skipped (no server: set EPEC_TEST_POSTGRES or --postgres)")
                continue
            result = measure(backend, args, Path(tmp), args.postgres)
            print(result, flush=True)
            rows.append([backend, f"{result['empty_s'] * 1e3:.1f}",
                         f"{result['large_s'] * 1e3:.1f}",
                         f"{result['large_read_s'] * 1e3:.1f}",
                         f"{result['large_neighbours']:,}", f"{result['ratio']:.2f}x",
                         f"{result['large_warm_s'] * 1e3:.1f}",
                         f"{result['large_build_s']:.0f}"])
    table = markdown_table(["backend", "sol vs empty history, ms", "sol vs large history, ms",
                            "of which reads, ms", "neighbours found", "ratio",
                            "next sol, same connection, ms",
                            "building the large history, s"], rows)
    command = (f".venv/bin/python benchmarks/bench_history.py --commands {args.commands} "
               f"--pairs {args.pairs} --targets {args.targets} --repeats {args.repeats} "
               f"--seed {args.seed}")
    body = (f"Commit measured: `{git_commit()}`. One sol of {args.pairs} pairs "
            f"({args.targets} targets): its vicinity neighbours (batched: "
            "`corrections_near_many`), the earlier uplinks of its targets, the hash chain of "
            "every earlier sol it relies on, its transaction and `mark_written`; against an "
            f"empty history and one of {args.commands:,} earlier commands (one accepted "
            f"observation and one uplink each), best of {args.repeats}, each on a new "
            "connection as each `epec-correct` run opens one: the chain of every earlier sol "
            "is recomputed (issue 26). *Next sol, same connection*: the following sol of a "
            "batch on that connection, whose verified sols are trusted while nobody else "
            "wrote the database. PostgreSQL: the throw-away server of `scripts/pg-test-server`"
            " (Unix socket, same machine).\n\n"
            + table + "\n\nGoal (issue 25): the large history costs at most 1.2x the empty "
            "one, on each backend: not met. The cold cost is the chain's recomputation of "
            "every earlier sol a decision relies on (issue 26: all of them, so that a deleted "
            "or moved neighbour is caught), linear in the history's rows.")
    print(table)
    write_section("history-backends", "The history on SQLite and PostgreSQL: one sol against "
                  "a large history", command, body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
