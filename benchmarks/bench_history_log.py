"""``epec-history log`` over a mission of 100,000 commands (issue 25, SPEC §9).

Builds a seeded history through the same calls ``epec-correct`` and ``epec-review`` make
(``History.record_sol`` per sol, ``record_approval``): two vehicles, ``--sols`` sols each,
``--per-sol`` commands per sol, a share of them issued twice (a rerun under another
operator: the first superseded), approved, and verified by the next sol's downlink. Then
measures, best of ``--repeat``:

- ``History.commands()`` (every command, newest first: two queries whatever the count),
  filtered by vehicle and a 100-sol window, and by state;
- ``epec-history log --json`` and the text table end to end in this process (open, read,
  format), and ``epec-history show --json`` of one command;
- the baseline a first implementation would write: one approvals query per command.

``--history URI`` runs the same on another backend (a PostgreSQL URI once the history
takes one); the default is a fresh SQLite file in a temporary folder.

Run: ``.venv/bin/python benchmarks/bench_history_log.py [--sols 1000] [--per-sol 46]``
(the defaults: 10^5 commands)
"""

from __future__ import annotations

import argparse
import io
import os
import sys
import tempfile
import time
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _report import markdown_table, write_section  # noqa: E402

from epec_ground.history import History, UplinkRecord, VerificationRecord  # noqa: E402

SEED = 2007
VEHICLES = ("MER1", "MER2")
#: Commands approved per vehicle and sol (one transaction each, as epec-review makes them).
APPROVED_PER_SOL = 3


def _uplink(vehicle: str, sol: int, target: str, digest: str, rng) -> UplinkRecord:
    designated = rng.uniform([0.6, -0.4, 0.0], [1.0, 0.4, 0.4])
    correction = rng.normal(0.0, 0.004, 3)
    return UplinkRecord(vehicle=vehicle, sol=sol, target_id=target,
                        path=f"/ops/{vehicle}/sol{sol:04d}/uplink/{vehicle}_sol{sol:04d}_"
                             f"{target}.yaml", digest=digest, tool="MB",
                        joints_rad=tuple(rng.uniform(-1, 1, 5)),
                        position_m=tuple(designated + correction), approach=(0.0, 0.0, 1.0),
                        designated_position_m=tuple(designated),
                        correction_m=tuple(correction), source="fresh")


def build(history: History, sols: int, per_sol: int, rng) -> dict[str, int]:
    """The mission: returns how many commands, supersessions, approvals, verifications."""
    counts = dict.fromkeys(("commands", "superseded", "approved", "verified"), 0)
    serial = 0
    previous: dict[str, list[UplinkRecord]] = {}
    for sol in range(1, sols + 1):
        for vehicle in VEHICLES:
            verifications = [
                VerificationRecord(vehicle, sol, u.target_id, u.digest, u.position_m,
                                   u.position_m, (0.0, 0.0, 3e-4), 3e-4)
                for u in previous.get(vehicle, [])[: per_sol // 10]]
            counts["verified"] += len(verifications)
            batch = []
            for k in range(per_sol):
                serial += 1
                batch.append(_uplink(vehicle, sol, f"T{k + 1}", f"sha256:{serial:064x}", rng))
            rerun = int(per_sol * 0.1)
            history.record_sol(vehicle, sol, [], batch[: per_sol - rerun] + batch[-rerun:],
                               verifications, prepared_by="alice")
            counts["commands"] += per_sol
            if rerun:                 # a second operator reruns part of the sol
                again = []
                for u in batch[-rerun:]:
                    serial += 1
                    again.append(_uplink(vehicle, sol, u.target_id, f"sha256:{serial:064x}",
                                         rng))
                history.record_sol(vehicle, sol, [], again, prepared_by="carol")
                counts["commands"] += rerun
                counts["superseded"] += rerun
                batch = batch[: per_sol - rerun] + again
            for u in batch[:APPROVED_PER_SOL]:
                history.record_approval(u.digest, "bob", "2026-12-24T08:00:00Z",
                                        "/ops/a.approval.yaml", config_sha256="0" * 64)
                counts["approved"] += 1
            previous[vehicle] = batch
    return counts


def best_of(repeat: int, action) -> tuple[float, object]:
    best, result = float("inf"), None
    for _ in range(repeat):
        start = time.perf_counter()
        result = action()
        best = min(best, time.perf_counter() - start)
    return best, result


def cli(args: list[str]) -> str:
    """``epec-history ARGS`` in this process (stdout captured; exit 0 required)."""
    from epec_ground.cli.history import main

    buffer = io.StringIO()
    with redirect_stdout(buffer):
        try:
            main.main(args, standalone_mode=False)
        except SystemExit as exc:
            if exc.code:
                raise RuntimeError(f"epec-history {' '.join(args)}: exit {exc.code}") from exc
    return buffer.getvalue()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sols", type=int, default=1000, help="sols per vehicle")
    parser.add_argument("--per-sol", type=int, default=46, help="commands per sol (before "
                        "reruns)")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--history", help="history to build in (default: a new SQLite file)")
    parser.add_argument("--seed", type=int, default=SEED)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        target = args.history or os.path.join(tmp, "bench-history.sqlite")
        start = time.perf_counter()
        with History.open(target) as history:
            counts = build(history, args.sols, args.per_sol, rng)
        build_s = time.perf_counter() - start
        with History.open(target, create=False, read_only=True) as history:
            all_s, entries = best_of(args.repeat, history.commands)
            window = (args.sols // 2, args.sols // 2 + 99)
            window_s, windowed = best_of(args.repeat, lambda: history.commands(
                "MER1", *window))
            state_s, superseded = best_of(args.repeat, lambda: history.commands(
                state="superseded"))
            sample = entries[: min(len(entries), 2000)]
            naive_s, _ = best_of(1, lambda: [history.approvals(c.digest) for c in sample])
        naive_full_s = naive_s * len(entries) / max(len(sample), 1)
        log_json_s, text = best_of(args.repeat, lambda: cli(
            ["log", "--history", str(target), "--json"]))
        log_text_s, _ = best_of(args.repeat, lambda: cli(
            ["log", "--history", str(target), "--vehicle", "MER2", "--from-sol",
             str(window[0]), "--to-sol", str(window[1])]))
        show_s, _ = best_of(args.repeat, lambda: cli(
            ["show", "--digest", entries[len(entries) // 2].digest, "--history", str(target),
             "--json"]))
        size_mb = (os.path.getsize(target) / 1e6) if os.path.exists(str(target)) else None
    backend = "SQLite" if args.history is None or "://" not in args.history else "PostgreSQL"
    rows = [
        ["build: record_sol per vehicle and sol, reruns, approvals, verifications", 1,
         f"{build_s:.1f}"],
        ["History.commands(): every command, newest first", len(entries), f"{all_s:.3f}"],
        [f"History.commands('MER1', {window[0]}, {window[1]})", len(windowed),
         f"{window_s:.4f}"],
        ["History.commands(state='superseded')", len(superseded), f"{state_s:.3f}"],
        ["`epec-history log --json` (open, read, JSON of every command)", len(entries),
         f"{log_json_s:.3f}"],
        ["`epec-history log --vehicle MER2` over 100 sols (text table)", len(windowed),
         f"{log_text_s:.4f}"],
        ["`epec-history show --digest ... --json`", 1, f"{show_s:.4f}"],
        ["baseline: one approvals query per command (extrapolated from 2,000)", len(entries),
         f"{naive_full_s:.2f}"],
    ]
    body = (f"{backend} history built seeded ({args.seed}): {len(VEHICLES)} vehicles x "
            f"{args.sols} sols x {args.per_sol} commands, 10 % of each sol rerun by a second "
            f"operator, {APPROVED_PER_SOL} approved per sol: {counts['commands']:,} commands, "
            f"{counts['superseded']:,} superseded, "
            f"{counts['approved']:,} approved, {counts['verified']:,} verified"
            + (f"; {size_mb:.0f} MB on disk" if size_mb else "") + ". Times are the best of "
            f"{args.repeat}, in seconds.\n\n"
            + markdown_table(["step", "commands", "seconds"], rows)
            + f"\n\nLoad average at the end of the run: {os.getloadavg()[0]:.1f} on "
              f"{os.cpu_count()} cores shared with other work: the figures are inflated "
              "accordingly."
            + "\n\n`log` reads the commands in one query and the approvals of those commands "
              "in a second one, whatever their number; the per-command baseline is a round "
              "trip per command (on a server, each one a network round trip).")
    print(body)
    assert len(json_list := __import__("json").loads(text)) == len(entries) and json_list
    if backend == "SQLite":
        write_section("history_log", "epec-history log over 10^5 commands (SQLite)",
                      f".venv/bin/python benchmarks/bench_history_log.py --seed {args.seed}",
                      body)
    else:
        write_section("history_log-postgresql",
                      "epec-history log over 10^5 commands (PostgreSQL)",
                      "scripts/pg-test-server run sh -c '.venv/bin/python "
                      "benchmarks/bench_history_log.py --history \"$EPEC_TEST_POSTGRES\" "
                      f"--seed {args.seed} --repeat {args.repeat} --write'", body)


if __name__ == "__main__":
    main()
