"""``make demo``: the whole EPEC loop on the embedded synthetic rover, as an operator runs it.

1. ``epec-simulate sol``      the rover downlinks a sol: stereo pairs of the arm near each target
2. ``epec-correct --new-history``  the mission's first sol: detect the ring, triangulate,
                              check, write uplink files + report, start the history
3. ``epec-review --approve``  a person's review of every uplink file before it goes out
   ``epec-history mark-uplinked``  the ledger records each approved command sent
4. ``epec-simulate execute``  the rover executes the approved commands; the next sol's downlink
5. ``epec-correct``           the verification sol: the final error as the cameras see it
6. ``epec-trend``             the mission history: trend, vector field, drift flags
7. in-situ calibration       a few more sols of the same hardware, ``epec-calibrate`` on the
                             history, then one new sol commanded three ways (single-shot EPEC,
                             calibrated EPEC, the calibration alone) and executed, true errors
                             side by side with the uncorrected ones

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
#: Who sends the approved commands to the rover (``epec-history mark-uplinked --by``).
UPLINK_OPS = "demo-uplink"
#: The demo's tables as the README shows them (``--readme README.md`` copies them in).
TABLES_FILE = "readme-tables.md"
#: What a demo folder holds; only such a folder is emptied before a new run.
DEMO_ENTRIES = frozenset({"downlink", "truth", "epec-out", "trend", "epec-history.sqlite",
                          "epec-history.sqlite-wal", "epec-history.sqlite-shm", "calibration",
                          "what-if", "mission.yaml", TABLES_FILE})
#: The demo mission's own placement limit (``checks.max_placement_p95_m``): tighter than
#: the vehicle's requirement (MER: 1 cm, paper §1), the default without a mission limit.
MISSION_PLACEMENT_LIMIT_M = 0.008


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
    parser.add_argument("--calibration-sols", type=int, default=4,
                        help="sols of history rendered for the in-situ calibration (0: skip)")
    parser.add_argument("--readme", type=Path,
                        help="also write the tables into this README's demo blocks "
                             "(between <!-- demo:NAME --> and <!-- /demo:NAME -->)")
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
    mission = work / "mission.yaml"
    _write_yaml(mission, _mission_config())
    print(f"Mission configuration {mission}: placement limit (95 % radius) "
          f"{MISSION_PLACEMENT_LIMIT_M * 1e3:g} mm, tighter than the vehicle's 10 mm requirement")
    args.mission = mission
    _run("render sol", ["epec-simulate", "sol", "--out", str(downlink), "--truth", str(truth),
                        "--seed", str(args.seed), "--targets", str(args.targets),
                        "--sol", str(sol), "--set", "combined1"])
    _run("correct", ["epec-correct", str(downlink), "--out", str(out), "--history", str(history),
                     "--new-history", "--operator", OPERATOR, "--config", str(mission)],
         ok_codes=(0, 1))
    uplinks = sorted(p for p in (out / "uplink").glob("*.yaml")
                     if not p.name.endswith(".approval.yaml"))
    if not uplinks:
        print("demo: epec-correct accepted no observation; nothing to uplink", file=sys.stderr)
        return 1
    approved = _review(uplinks, history, ["--config", str(mission)])
    if not approved:
        print("demo: no uplink passed review", file=sys.stderr)
        return 1
    for uplink in approved:                      # sent: the ledger knows what left
        _run("mark uplinked", ["epec-history", "mark-uplinked", str(uplink), "--by",
                               UPLINK_OPS, "--history", str(history)], echo=False)
    print(f"marked {len(approved)} approved uplinks uplinked (by {UPLINK_OPS})")
    execute = _run("execute", ["epec-simulate", "execute", *map(str, approved), "--truth",
                               str(truth), "--out", str(verify_downlink), "--sol",
                               str(verify_sol), "--json"], echo=False)
    print(f"executed {len(approved)} approved uplinks; verification downlink {verify_downlink}")
    _run("verify", ["epec-correct", str(verify_downlink), "--out", str(verify_out),
                    "--history", str(history), "--operator", OPERATOR, "--config",
                    str(mission)], ok_codes=(0, 1))
    _run("trend", ["epec-trend", "--history", str(history), "--out", str(work / "trend")])

    blocks = {"before-after": _print_before_after(json.loads(execute.stdout),
                                                  verify_out / "summary.json")}
    print(f"\nReports: {out / 'report.html'} and {verify_out / 'report.html'}")
    print(f"Trend:   {work / 'trend'}")
    code = 0
    if args.calibration_sols > 0:
        code = _calibration_loop(work, history, args, first_sol=verify_sol + 1, blocks=blocks)
    _write_tables(work / TABLES_FILE, blocks, args.readme)
    return code


def _write_tables(path: Path, blocks: dict[str, str], readme: Path | None) -> None:
    """The demo's tables as the README shows them, in ``path`` and, with ``readme``, in
    that file's ``<!-- demo:NAME -->`` blocks: the README shows what the code does."""
    from epec_ground.base.fileio import atomic_write_text

    atomic_write_text(path, "".join(f"<!-- demo:{name} -->\n{text}<!-- /demo:{name} -->\n\n"
                                    for name, text in blocks.items()))
    if readme is None:
        return
    text = readme.read_text(encoding="utf-8")
    for name, block in blocks.items():
        text = replace_block(text, name, block)
    atomic_write_text(readme, text)
    print(f"README tables updated: {readme}")


def replace_block(text: str, name: str, block: str) -> str:
    """``text`` with what is between ``<!-- demo:NAME -->`` and ``<!-- /demo:NAME -->``
    replaced by ``block``; ValueError when the markers are not there once each."""
    start, end = f"<!-- demo:{name} -->\n", f"<!-- /demo:{name} -->"
    if text.count(start) != 1 or text.count(end) != 1 or text.index(start) > text.index(end):
        raise ValueError(f"the README has no single demo block {name!r}")
    head, rest = text.split(start)
    return head + start + block + end + rest.split(end, 1)[1]


def plain_table(columns: list[str], rows: list[list[str]]) -> str:
    """A table as the README shows the demo's (rich's box characters, right-justified,
    in a fenced code block)."""
    widths = [max(len(c), *(len(r[i]) for r in rows)) if rows else len(c)
              for i, c in enumerate(columns)]
    head = "┃ " + " ┃ ".join(c.rjust(w) for c, w in zip(columns, widths)) + " ┃"
    body = ["│ " + " │ ".join(v.rjust(w) for v, w in zip(r, widths)) + " │" for r in rows]
    return "```\n" + "\n".join([head, *body]) + "\n```\n"


def _calibration_loop(work: Path, history: Path, args, first_sol: int,
                      blocks: dict[str, str]) -> int:
    """Step 7: more sols of the same hardware (``--hardware-seed`` = the rover's seed), the
    calibration, and one new sol commanded three ways (README "In-situ calibration")."""
    print("\nIn-situ calibration: the same rover over more sols, then epec-calibrate")
    sols = list(range(first_sol, first_sol + args.calibration_sols))
    downlinks = [work / "downlink" / f"sol{sol:04d}" for sol in sols]
    for sol, downlink in zip(sols, downlinks):
        _run("render sol", ["epec-simulate", "sol", "--out", str(downlink), "--truth",
                            str(work / "truth" / f"truth_sol{sol:04d}.yaml"),
                            "--hardware-seed", str(args.seed), "--targets", str(args.targets),
                            "--sol", str(sol), "--set", "combined1"], echo=False)
    # one run for the sols (mission reprocessing): epec-out/MER1/sol<NNNN>/ each
    _run("correct", ["epec-correct", *map(str, downlinks), "--out", str(work / "epec-out"),
                     "--history", str(history), "--operator", OPERATOR, "--config",
                     str(args.mission)], ok_codes=(0, 1), echo=False)
    calibration = work / "calibration"
    result = _run("calibrate", ["epec-calibrate", "--history", str(history), "--vehicle",
                                "MER1", "--out", str(calibration), "--json"], ok_codes=(0, 1))
    cal = json.loads(result.stdout)
    if not cal["usable"]:
        print("demo: the calibration is not usable; see its calibration.html", file=sys.stderr)
        return 1
    new_sol = sols[-1] + 1
    downlink = work / "downlink" / f"sol{new_sol:04d}"
    truth = work / "truth" / f"truth_sol{new_sol:04d}.yaml"
    _run("render sol", ["epec-simulate", "sol", "--out", str(downlink), "--truth", str(truth),
                        "--hardware-seed", str(args.seed), "--targets", str(args.targets),
                        "--sol", str(new_sol), "--set", "combined1"], echo=False)
    what_if = work / "what-if"
    what_if.mkdir()
    # calibration alone: the same targets, designated from an earlier pair (no fresh image),
    # in a copy of the downlink (review finds a command's targets file in its sol's folder)
    targets = json.loads(json.dumps(_read_yaml(downlink / "targets.yaml")))
    for t in targets["targets"]:
        t["observations"] = [f"EARLIER_{t['id']}_L", f"EARLIER_{t['id']}_R"]
    alone_downlink = what_if / "designated-earlier" / downlink.name
    shutil.copytree(downlink, alone_downlink)
    alone_config = what_if / "calibration-fallback.yaml"
    _write_yaml(alone_downlink / "targets.yaml", targets)
    _write_yaml(alone_config, {**_mission_config(),
                               "correction": {"allow_calibration_fallback": True}})
    mission = ["--config", str(args.mission)]
    ways = {"single-shot EPEC": (downlink, mission),
            "calibrated EPEC": (downlink, ["--calibration", cal["calibration_path"], *mission]),
            "calibration alone": (alone_downlink, ["--calibration", cal["calibration_path"],
                                                   "--config", str(alone_config)])}
    errors: dict[str, dict[str, float]] = {}
    missing: dict[str, dict[str, str]] = {}
    uncorrected: dict[str, float] = {}
    for index, (name, (way_downlink, extra)) in enumerate(ways.items()):
        way_history = what_if / f"history-{index}.sqlite"
        shutil.copy(history, way_history)
        out = what_if / f"out-{index}"
        _run(name, ["epec-correct", str(way_downlink), "--out", str(out), "--history",
                    str(way_history), "--operator", OPERATOR, *extra], ok_codes=(0, 1),
             echo=False)
        config = extra[extra.index("--config"):][:2] if "--config" in extra else []
        uplinks = [str(p) for p in _review(sorted(
            p for p in (out / "uplink").glob("*.yaml")
            if not p.name.endswith(".approval.yaml")), way_history, config, echo=False)]
        missing[name] = _no_uplink_reasons(out / "summary.json", reviewed=uplinks)
        if not uplinks:
            errors[name] = {}
            continue
        run = _run("execute", ["epec-simulate", "execute", *uplinks, "--truth", str(truth),
                               "--json"], echo=False)
        rows = json.loads(run.stdout)
        rows = rows["targets"] if isinstance(rows, dict) else rows
        errors[name] = {r["target_id"]: r["final_error_m"] for r in rows}
        uncorrected.update({r["target_id"]: r["uncorrected_error_m"] for r in rows})
    blocks["calibration"] = _print_three_ways(uncorrected, errors, cal, missing)
    print(f"\nCalibration: {cal['calibration_path']} and {calibration / 'calibration.html'}")
    return 0


def _review(uplinks: list[Path], history: Path, config: list[str] = (), *,
            echo: bool = True) -> list[Path]:
    """One ``epec-review --approve`` of all the uplinks (one process: the imports cost more
    than a review); the approved ones are those with an approval file beside them."""
    if not uplinks:
        return []
    _run("review", ["epec-review", *map(str, uplinks), "--history", str(history), *config,
                    "--approve", "--reviewer", REVIEWER], ok_codes=(0, 1), echo=echo)
    return [u for u in uplinks if Path(f"{u}.approval.yaml").is_file()]


def _mission_config() -> dict:
    """The demo mission's configuration: its own placement limit, the rest the defaults."""
    return {"schema": "epec-config/1",
            "checks": {"max_placement_p95_m": MISSION_PLACEMENT_LIMIT_M}}


def _read_yaml(path: Path):
    from epec_ground.base.yamlio import read_yaml_file

    return read_yaml_file(path, what="targets file")


def _write_yaml(path: Path, data) -> None:
    import yaml

    from epec_ground.base.fileio import atomic_write_text

    atomic_write_text(path, yaml.safe_dump(data, sort_keys=False))


def _no_uplink_reasons(summary: Path, reviewed: list[str]) -> dict[str, str]:
    """Why each target of a way got no executed command: its first reason in
    ``summary.json``, or the review that refused its uplink."""
    doc = json.loads(summary.read_text()) if summary.exists() else {"targets": []}
    names = {Path(p).name for p in reviewed}
    out = {}
    for t in doc["targets"]:
        if t["uplink"] is None:
            out[t["id"]] = (t["reasons"] or [t["status"]])[0]
        elif Path(t["uplink"]).name not in names:
            out[t["id"]] = "its uplink failed epec-review"
    return out


def _print_three_ways(uncorrected: dict, errors: dict, cal: dict,
                      missing: dict[str, dict[str, str]]) -> str:
    """True placement errors of the new sol's targets, four ways side by side; returns
    the table as the README shows it, with why each "-" has no command."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"One new sol, true placement error (mm): calibration over "
                        f"{cal['observations']} observations of sols "
                        f"{cal['sols'][0]}-{cal['sols'][-1]}, held out "
                        f"{cal['heldout_error_mm']:.2f} mm")
    names = list(errors)
    for column in ("target", "uncorrected", *names):
        table.add_column(column, justify="right")
    for target in sorted(uncorrected):
        table.add_row(target, f"{uncorrected[target] * 1e3:.2f}",
                      *("-" if target not in errors[n] else f"{errors[n][target] * 1e3:.2f}"
                        for n in names))
    means = [("-" if not errors[n] else f"{sum(errors[n].values()) / len(errors[n]) * 1e3:.2f}")
             for n in names]
    table.add_row("mean", f"{sum(uncorrected.values()) / max(len(uncorrected), 1) * 1e3:.2f}",
                  *means)
    Console().print(table)
    rows = [[target, f"{uncorrected[target] * 1e3:.2f}",
             *("-" if target not in errors[n] else f"{errors[n][target] * 1e3:.2f}"
               for n in names)] for target in sorted(uncorrected)]
    rows.append(["mean", f"{sum(uncorrected.values()) / max(len(uncorrected), 1) * 1e3:.2f}",
                 *means])
    notes = [f"- {name}, {target}: {reason}" for name in names
             for target, reason in sorted(missing.get(name, {}).items())]
    text = (f"One new sol, true placement error (mm): calibration over {cal['observations']} "
            f"observations of sols {cal['sols'][0]}-{cal['sols'][-1]}, held out "
            f"{cal['heldout_error_mm']:.2f} mm\n\n"
            + plain_table(["target", "uncorrected", *names], rows))
    if notes:
        text += "\n\"-\", or no row: no executed command:\n\n" + "\n".join(notes) + "\n"
    return text


def _print_before_after(execution: dict | list, verify_summary: Path) -> str:
    """The before/after table: true placement error without and with EPEC (paper Table IV);
    returns it as the README shows it."""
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
    plain = []
    for row in rows:
        seen = measured.get(row["target_id"])
        plain.append([row["target_id"], f"{row['uncorrected_error_m'] * 1e3:.2f}",
                      f"{row['final_error_m'] * 1e3:.2f}",
                      "-" if seen is None else f"{seen * 1e3:.2f}"])
        table.add_row(*plain[-1])
    Console().print(table)
    return plain_table(["target", "uncorrected (mm)", "with EPEC (mm)",
                        "measured on verification (mm)"], plain)


if __name__ == "__main__":
    raise SystemExit(main())
