"""``epec-review UPLINK``: check one uplink file before it goes out (SPEC §5).

    epec-review UPLINK... [--against OTHER] [--history PATH] [--config FILE] [--arm ARM]
                [--downlink-root DIR]... [--approve --reviewer NAME] [--json]

Prints the command, every check with its value and limit, a diff against ``--against`` (or
the last approved command for the same target), and a verdict: a red
"WARNING — DO NOT UPLINK" block naming each failed check, or a green "GO" line.
``--approve --reviewer NAME`` (only when everything passes) writes
``<uplink>.approval.yaml`` and records the approval in the history.

Several files (``uplink/*.yaml``; ``*.approval.yaml`` are skipped) end with one summary table
(``batch.py``). The products and targets file an uplink was made from are found by sha256
under ``--downlink-root`` and ``EPEC_ARCHIVE``, then where the history recorded them
(``epec_ground/archive.py``). Each command is judged under the mission's configuration
(``epec_ground/mission.py``): a ``--config`` loosening one of its limits is refused with
``--approve`` (exit 2). A superseded or revoked command (the command ledger) is never GO.

Exit status: 0 all checks pass (and the approval, when asked, is written); 1 a check fails
or the approval is refused; 2 bad usage, or a file or history that cannot be read; of several
UPLINK files, the worst of them (each is reviewed; ``--json`` prints a list, one item each).
Errors are one line on stderr, never a traceback (``EPEC_DEBUG=1`` shows internal ones).
"""

from __future__ import annotations

import math
from pathlib import Path

import click

from epec_ground.checks import format_check_limit, format_check_quantity
from epec_ground.cli._common import (
    command,
    exit_status_help,
    history_name,
    history_option,
    make_console,
    run_guarded,
    to_json,
)

NAME = "epec-review"

def _hazard_lines(result) -> list[str]:
    """One line per failed check, as in every reason line (``Check.reason``), and the
    command's state when the ledger no longer holds it current (superseded or revoked)."""
    lines = [f"✗ {check.reason()}" for check in result.failed]
    if not result.current:
        lines.append(f"✗ not current: {result.ledger_state}")
    return lines


def _provenance_lines(doc) -> list[str]:
    """Who prepared the command (SPEC §4 ``prepared_by``: its approval needs someone else)
    and, for a re-correction, the executed command it corrects and the final error the
    cameras measured there (paper Table IV)."""
    if doc is None:
        return []
    from epec_ground.base.units import mm

    lines = [f"prepared by {doc.prepared_by or '— (not recorded in this file)'}"]
    again = doc.correction.recorrection
    if again is not None:
        digest = f" (digest {again.of_uplink_digest[:19]}…)" if again.of_uplink_digest else ""
        lines.append(f"re-correction of the command of sol {again.of_sol}{digest}: final "
                     f"error measured there {mm(again.final_error_m)}")
    return lines


def _command_tables(doc):
    """The joints, and the command, designated and correction vectors."""
    from rich.table import Table

    cmd = Table(title="Command", title_justify="left", show_edge=False)
    cmd.add_column("")
    for i in range(5):
        cmd.add_column(f"j{i + 1}", justify="right")
    cmd.add_row("joints (deg)", *[f"{math.degrees(j):.4f}" for j in doc.command.joints_rad])
    pos = Table(show_edge=False, show_header=True)
    pos.add_column("")
    for axis in ("x", "y", "z"):
        pos.add_column(axis, justify="right")
    pos.add_row("command (m)", *[f"{v:.5f}" for v in doc.command.position_m])
    pos.add_row("designated (m)", *[f"{v:.5f}" for v in doc.designated_position_m])
    pos.add_row("correction (mm)", *[f"{v * 1e3:+.3f}" for v in doc.correction.correction_m])
    pos.add_row("approach", *[f"{v:+.5f}" for v in doc.command.approach])
    if doc.command.gravity is not None:
        pos.add_row("gravity", *[f"{v:+.5f}" for v in doc.command.gravity])
    return cmd, pos


def _checks_table(result):
    """Every check: PASS, FAIL or n/a, its value and limit in their units, its detail."""
    from rich.table import Table
    from rich.text import Text

    checks = Table(title="Checks", title_justify="left", show_edge=False)
    for column, justify in (("check", "left"), ("", "left"), ("value", "right"),
                            ("limit", "right"), ("detail", "left")):
        checks.add_column(column, justify=justify, overflow="fold")
    for check in result.checks:
        status = (Text("n/a", style="yellow") if check.passed is None
                  else Text("PASS", style="green") if check.passed
                  else Text("FAIL", style="bold red"))
        checks.add_row(check.name, status, format_check_quantity(check.name, check.value),
                       format_check_limit(check.name, check.limit), check.detail)
    return checks


def _diff_table(diff):
    """The command against its baseline: joints, points, approach and correction."""
    from rich.table import Table

    table = Table(title=f"Diff against {diff.baseline}", title_justify="left",
                  show_edge=False)
    table.add_column("")
    table.add_column("before", justify="right")
    table.add_column("after", justify="right")
    table.add_column("change", justify="right")
    for i, (b, a) in enumerate(zip(diff.joints_before_rad, diff.joints_after_rad)):
        table.add_row(f"j{i + 1} (deg)", f"{math.degrees(b):.4f}", f"{math.degrees(a):.4f}",
                      f"{math.degrees(a - b):+.4f}")
    gx, gy, gz = (c * 1e3 for c in diff.designated_delta_m)
    table.add_row("designated point (mm)", "", "",
                  f"[{gx:+.3f}, {gy:+.3f}, {gz:+.3f}] "
                  f"|{math.hypot(gx, gy, gz):.3f}|")
    dx, dy, dz = (c * 1e3 for c in diff.position_delta_m)
    table.add_row("command point (mm)", "", "",
                  f"[{dx:+.3f}, {dy:+.3f}, {dz:+.3f}] |{diff.position_delta_norm_m * 1e3:.3f}|")
    table.add_row("approach (deg)", "", "", f"{math.degrees(diff.approach_change_rad):.4f}")
    cb = ", ".join(f"{c * 1e3:+.3f}" for c in diff.correction_before_m)
    ca = ", ".join(f"{c * 1e3:+.3f}" for c in diff.correction_after_m)
    table.add_row("correction (mm)", f"[{cb}]", f"[{ca}]",
                  f"|Δ| {diff.correction_change_norm_m * 1e3:.3f}")
    return table


def _check_change_lines(diff) -> list[str]:
    """Which checks changed outcome against the baseline."""
    if diff.check_changes is None:
        return ["checks of the baseline: not available"]
    if not diff.check_changes:
        return ["checks that changed: none"]
    lines = []
    for change in diff.check_changes:
        before = "—" if change.before_passed is None else (
            "pass" if change.before_passed else "FAIL")
        after = "—" if change.after_passed is None else (
            "pass" if change.after_passed else "FAIL")
        lines.append(f"check changed: {change.name}: {before} → {after}")
    return lines


def _print_verdict(console, result) -> None:
    """The red WARNING block naming each failed check, or the green GO line; then the
    approval written or refused."""
    from rich.panel import Panel
    from rich.text import Text

    if not (result.passed and result.current):
        body = Text("\n".join(_hazard_lines(result)) or "the file cannot be trusted")
        # wrapped, never cut, also at the fixed width of a pipe (soft_wrap would crop it)
        console.print(Panel(body, title="WARNING — DO NOT UPLINK", title_align="left",
                            border_style="bold red", style="red"), soft_wrap=False)
    else:
        digest = result.document.digest
        na = result.not_applicable
        passed = len(result.checks) - len(na)
        counted = (f"all {passed} checks passed" if not na else
                   f"{passed} checks passed, {len(na)} n/a ({', '.join(c.name for c in na)})")
        console.print(Text(f"GO — {counted} (digest {digest[:19]}…)", style="bold green"))
    approval = result.approval
    if approval is not None:
        console.print(Text(f"APPROVED by {approval.reviewer} at {approval.approved_utc} → "
                           f"{approval.path} (recorded in {approval.history_path})",
                           style="bold green"))
    if result.approval_refused:
        console.print(Text(f"APPROVAL REFUSED: {result.approval_refused}", style="bold red"))


def render(console, result) -> None:
    """The review as people read it: command, checks, diff, verdict."""
    from rich.text import Text

    doc = result.document
    title = f"epec-review {result.path.name}"
    if doc is not None:
        title += (f" — {doc.vehicle} sol {doc.sol} target {doc.target_id} "
                  f"(tool {doc.tool}, correction from {doc.correction.source})")
    console.print(Text(title, style="bold"))
    for line in _provenance_lines(doc):
        console.print(Text(line))
    if doc is not None:
        for table in _command_tables(doc):
            console.print(table)
    console.print(_checks_table(result))
    if result.diff is not None:
        console.print(_diff_table(result.diff))
        for line in _check_change_lines(result.diff):
            console.print(line)
    for note in result.notes:
        console.print(Text(f"note: {note}", style="yellow"))
    _print_verdict(console, result)


EXIT_STATUSES = exit_status_help(
    "0  every check of every UPLINK passed (and each approval asked for is written)",
    "1  a check failed or an approval was refused",
    "2  bad usage, or a file or history that cannot be read",
    "(several UPLINK files: the worst of them)")


@command(NAME, EXIT_STATUSES, json_error_list=True)
@click.argument("uplinks", metavar="UPLINK...", nargs=-1, required=True,
                type=click.Path(path_type=Path))
@click.option("--against", "against", type=click.Path(path_type=Path),
              help="Another uplink file to diff against (default: the last approved command "
                   "for the same target in the history).")
@history_option()
@click.option("--config", "config_path", type=click.Path(path_type=Path),
              help="Configuration YAML (check limits).")
@click.option("--arm", "arm_source", help="Arm model: MER1, MER2 or a YAML file "
              "(default: the vehicle named in the uplink).")
@click.option("--downlink-root", "downlink_roots", multiple=True,
              type=click.Path(path_type=Path, file_okay=False, exists=True),
              help="An archive folder to find the uplinks' products and targets files in, "
                   "by sha256 (repeatable; also EPEC_ARCHIVE, ':'-separated).")
@click.option("--approve", is_flag=True, help="Approve each command whose checks all pass.")
@click.option("--reviewer", help="Who approves (required with --approve).")
@click.option("--json", "as_json", is_flag=True,
              help="Print the reviews as JSON: a list, one item per UPLINK.")
def main(uplinks, against, history_path, config_path, arm_source, downlink_roots, approve,
         reviewer, as_json):
    """Check uplink files before they go out; optionally approve them."""
    run_guarded(NAME, lambda: _run(uplinks, against, history_path, config_path, arm_source,
                                   approve, reviewer, as_json, downlink_roots),
                json_error=(lambda message: [{"error": message}]) if as_json else None)


def _run(uplinks, against, history_path, config_path, arm_source, approve, reviewer,
         as_json, downlink_roots=()) -> int:
    from epec_ground.archive import Archive, use
    from epec_ground.base.errors import EpecError
    from epec_ground.cli.batch import skip_approval_files, summary_row, summary_table
    from epec_ground.history import History
    from epec_ground.history.store import is_empty_file
    from epec_ground.mission import given_config, judge, mission_config

    if approve and not (reviewer and reviewer.strip()):
        raise click.UsageError("--approve needs --reviewer NAME")
    if reviewer and not approve:
        raise click.UsageError("--reviewer is only used with --approve")
    uplinks = skip_approval_files(uplinks)
    if reviewer:    # recorded as compared: look-alike names are one person (issue 26)
        from epec_ground.base.identity import identity_name

        reviewer = identity_name(reviewer, what="--reviewer")
    given = given_config(config_path)
    history = None
    if History.exists(history_path) or is_empty_file(history_path):   # empty: refused
        history = History.open(history_path, create=False, read_only=not approve)
    console = None if as_json else make_console()
    outputs, codes, rows = [], [], []
    try:
        mission = mission_config(history)
        if approve:
            judge(given, mission, approve=True)   # a loosened limit: exit 2 before anything
            if history is not None:     # settle uplinks an interrupted run left pending
                history.reconcile_pending()
        with use(Archive(downlink_roots)):
            for uplink in uplinks:
                try:
                    out, code = _review_one(uplink, against, history, history_path, given,
                                            mission, arm_source, approve, reviewer, console)
                except EpecError as exc:
                    if len(uplinks) == 1:
                        raise
                    click.echo(f"{NAME}: {exc}", err=True)
                    out, code = {"uplink": str(uplink), "error": f"{NAME}: {exc}"}, 2
                outputs.append(out)
                codes.append(code)
                rows.append(summary_row(uplink, out))
    finally:
        if history is not None:
            history.close()
    if as_json:
        click.echo(to_json(outputs))
    elif len(uplinks) > 1:
        console.print(summary_table(rows))
    return max(codes)


def _review_one(uplink, against, history, history_path, given, mission, arm_source, approve,
                reviewer, console) -> tuple[dict, int]:
    """Review (and approve) one file: its JSON item and exit status; ``console`` None for
    ``--json``."""
    from epec_ground.review import review_command

    result = review_command(uplink, history=history, history_label=history_name(history_path),
                            given=given, mission=mission, against=against, arm=arm_source,
                            approve=approve, reviewer=reviewer)
    if console is not None:
        render(console, result)
    return result.to_dict(), result.exit_code
