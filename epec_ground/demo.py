"""``make demo``: the whole EPEC loop on the embedded synthetic rover, as an operator runs it.

1. ``epec-simulate sol``      the rover downlinks a sol: stereo pairs of the arm near each target
2. ``epec-correct --new-history``  the mission's first sol: detect the ring, triangulate,
                              check, write uplink files + report, start the history
3. ``epec-review --approve``  a person's review of every uplink file before it goes out
4. ``epec-simulate execute``  the rover executes the approved commands; the next sol's downlink
5. ``epec-correct``           the verification sol: the final error as the cameras see it
6. ``epec-trend``             the mission history: trend, vector field, drift flags

Every step runs the installed command in a subprocess, exactly as a person would type it, and
the demo stops with that command's own message if a step fails.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

BIN = Path(sys.executable).parent
#: Two people per command (SPEC §4-§5): who prepares the uplinks, and who approves them.
OPERATOR = "demo-operator"
REVIEWER = "demo-reviewer"
#: What a demo folder holds; only such a folder is emptied before a new run.
DEMO_ENTRIES = frozenset({"downlink", "truth", "epec-out", "trend", "epec-history.sqlite",
                          "epec-history.sqlite-wal", "epec-history.sqlite-shm"})


def _clear_workdir(work: Path) -> None:
    """Empty ``work`` for a new run when it holds only what an earlier demo wrote; refuse
    (exit 2) a file or a folder with anything else: ``--workdir ~`` must never be wiped."""
    if work.exists() and not work.is_dir():
        print(f"demo: {work}: exists and is not a folder; choose another --workdir",
              file=sys.stderr)
        raise SystemExit(2)
    if work.is_dir():
        foreign = sorted(p.name for p in work.iterdir() if p.name not in DEMO_ENTRIES)
        if foreign:
            print(f"demo: {work}: not an earlier demo folder (it holds {', '.join(foreign[:3])}"
                  f"{', ...' if len(foreign) > 3 else ''}); choose another --workdir",
                  file=sys.stderr)
            raise SystemExit(2)
        shutil.rmtree(work)
    work.mkdir(parents=True)


def _run(step: str, args: list[str], *, ok_codes=(0,), echo=True) -> subprocess.CompletedProcess:
    """Run one installed command; print it (and its output when ``echo``); stop the demo if
    it fails."""
    command = [str(BIN / args[0]), *args[1:]]
    print(f"\n$ {' '.join(args)}", flush=True)
    result = subprocess.run(command, text=True, capture_output=True)
    if echo and result.stdout.strip():
        print(result.stdout.rstrip())
    if result.stderr.strip():
        print(result.stderr.rstrip(), file=sys.stderr)
    if result.returncode not in ok_codes:
        print(f"demo: step '{step}' failed with exit status {result.returncode}", file=sys.stderr)
        raise SystemExit(1)
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Run the EPEC loop on a synthetic rover.")
    parser.add_argument("--workdir", type=Path, default=Path("demo-out"))
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--targets", type=int, default=6)
    parser.add_argument("--sol", type=int, default=698)
    args = parser.parse_args(argv)

    work = args.workdir
    _clear_workdir(work)
    sol, verify_sol = args.sol, args.sol + 3
    downlink = work / "downlink" / f"sol{sol:04d}"
    verify_downlink = work / "downlink" / f"sol{verify_sol:04d}"
    truth = work / "truth" / f"truth_sol{sol:04d}.yaml"
    history = work / "epec-history.sqlite"
    out = work / "epec-out" / f"sol{sol:04d}"
    verify_out = work / "epec-out" / f"sol{verify_sol:04d}"

    print("EPEC Ground demo: a synthetic Opportunity with combined-1 model errors (paper Table II)")
    _run("render sol", ["epec-simulate", "sol", "--out", str(downlink), "--truth", str(truth),
                        "--seed", str(args.seed), "--targets", str(args.targets),
                        "--sol", str(sol), "--set", "combined1"])
    _run("correct", ["epec-correct", str(downlink), "--out", str(out), "--history", str(history),
                     "--new-history", "--operator", OPERATOR], ok_codes=(0, 1))
    uplinks = sorted(p for p in (out / "uplink").glob("*.yaml")
                     if not p.name.endswith(".approval.yaml"))
    if not uplinks:
        print("demo: epec-correct accepted no observation; nothing to uplink", file=sys.stderr)
        return 1
    approved = []
    for uplink in uplinks:
        result = _run("review", ["epec-review", str(uplink), "--history", str(history),
                                 "--approve", "--reviewer", REVIEWER], ok_codes=(0, 1))
        if result.returncode == 0:
            approved.append(uplink)
    if not approved:
        print("demo: no uplink passed review", file=sys.stderr)
        return 1
    execute = _run("execute", ["epec-simulate", "execute", *map(str, approved), "--truth",
                               str(truth), "--out", str(verify_downlink), "--sol",
                               str(verify_sol), "--json"], echo=False)
    print(f"executed {len(approved)} approved uplinks; verification downlink {verify_downlink}")
    _run("verify", ["epec-correct", str(verify_downlink), "--out", str(verify_out),
                    "--history", str(history), "--operator", OPERATOR], ok_codes=(0, 1))
    _run("trend", ["epec-trend", "--history", str(history), "--out", str(work / "trend")])

    _print_before_after(json.loads(execute.stdout), verify_out / "summary.json")
    print(f"\nReports: {out / 'report.html'} and {verify_out / 'report.html'}")
    print(f"Trend:   {work / 'trend'}")
    return 0


def _print_before_after(execution: dict | list, verify_summary: Path) -> None:
    """The before/after table: true placement error without and with EPEC (paper Table IV)."""
    from rich.console import Console
    from rich.table import Table

    rows = execution["targets"] if isinstance(execution, dict) else execution
    measured = {}
    if verify_summary.exists():
        summary = json.loads(verify_summary.read_text())
        for item in summary.get("verifications", []):
            measured[item["target_id"]] = item.get("final_error_norm_m")
    table = Table(title="Placement error, true (simulation truth) and as measured by the cameras")
    for column in ("target", "uncorrected (mm)", "with EPEC (mm)", "measured on verification (mm)"):
        table.add_column(column, justify="right")
    for row in rows:
        seen = measured.get(row["target_id"])
        table.add_row(row["target_id"], f"{row['uncorrected_error_m'] * 1e3:.2f}",
                      f"{row['final_error_m'] * 1e3:.2f}",
                      "-" if seen is None else f"{seen * 1e3:.2f}")
    Console().print(table)


if __name__ == "__main__":
    raise SystemExit(main())
