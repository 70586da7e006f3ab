"""``epec-history``: the mission history itself (issue 13) and its command ledger (SPEC §9).

    epec-history verify        [--history H] [--json]
    epec-history log           [--history H] [--vehicle V] [--from-sol N] [--to-sol M]
                               [--state S] [--json]
    epec-history show          UPLINK_FILE | --digest sha256:...   [--history H] [--json]
    epec-history revoke        UPLINK_FILE --reason TEXT --by NAME [--history H]
    epec-history mark-uplinked UPLINK_FILE --by NAME               [--history H]
    epec-history config        --set FILE | --show                 [--history H]
    epec-history export-approval UPLINK_FILE                       [--history H]

``log``/``show``/``config --show``/``export-approval`` open the history read-only
(``export-approval`` writes ``<uplink>.approval.yaml`` again from the approval the history
records, byte for byte the export ``epec-review --approve`` wrote when the file has its own
name, for a workstation that has the uplink file but lost or never had its export);
``revoke``, ``mark-uplinked`` and ``config --set`` change it in one transaction with its
chain entry. Exit status of the
ledger commands: 0 done; 1 refused (the command's state does not allow it, naming its state
and successor) or not recorded; 2 bad usage or a history that cannot be read.

``verify`` checks the whole hash chain (``epec_ground/history/chain.py``): every link, every
HMAC when ``EPEC_KEY_FILE`` names the key, and the rows of every sol recomputed. It opens
the history read-only. Exit status: 0 intact; 1 a problem found (each named on stdout);
2 bad usage or a history that cannot be read.
"""

from __future__ import annotations

from pathlib import Path

import click

from epec_ground import __version__
from epec_ground.cli._common import (
    HELP_SETTINGS,
    check_sol_range,
    command,
    exit_status_help,
    history_name,
    history_option,
    make_console,
    note_unknown_vehicle,
    run_guarded,
    to_json,
    vehicle_name,
)
from epec_ground.history.ledger import HOLDS_APPROVAL, STATES

NAME = "epec-history"
EXIT_STATUSES = exit_status_help("0  intact", "1  a problem found (each named on stdout)",
                                 "2  bad usage or a history that cannot be read")


@click.group(context_settings=HELP_SETTINGS, epilog=exit_status_help(
    "0  done (verify: intact)",
    "1  refused (the command's state does not allow it), not recorded, or (verify) a",
    "   problem found", "2  bad usage or a history that cannot be read"))
@click.version_option(__version__, "--version", prog_name=NAME, message="%(prog)s %(version)s")
def main():
    """The mission history database."""


@command(f"{NAME} verify", EXIT_STATUSES, group=main, cmd_name="verify")
@history_option()
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def verify(history_path, as_json):
    """Verify the history's hash chain and every sol's rows."""
    run_guarded(NAME, lambda: _verify(history_path, as_json),
                json_error=(lambda message: {"error": message}) if as_json else None)


def _verify(history_path: Path, as_json: bool) -> int:
    from epec_ground.history import History

    with History.open(history_path, create=False, read_only=True) as history:
        problems, summary = history.verify_chain()
    if as_json:
        click.echo(to_json({"history": history_name(history_path), "intact": not problems,
                            "problems": problems, **summary}))
    else:
        console = make_console()
        signed = "HMAC checked" if summary["signed"] else "no key (EPEC_KEY_FILE): HMAC not checked"
        if problems:
            console.print(f"[red]{history_name(history_path)}: {len(problems)} problem(s)[/red] "
                          f"({summary['entries']} chain entries, {summary['sols_checked']} "
                          f"sols, {signed})")
            for problem in problems:
                console.print(f"  ✗ {problem}")
        else:
            console.print(f"[green]{history_name(history_path)}: intact[/green] — "
                          f"{summary['entries']} chain entries, {summary['sols_checked']} "
                          f"sols, {signed}; head {summary['head']}")
    return 1 if problems else 0


@command(f"{NAME} migrate", exit_status_help(
    "0  at the latest schema", "2  bad usage or a history that cannot be read"),
    group=main, cmd_name="migrate")
@history_option()
def migrate(history_path):
    """Apply the schema migrations the history lacks, as the first write of this software
    would (read-only commands, such as verify, log and epec-review without --approve, do
    not migrate)."""
    run_guarded(NAME, lambda: _migrate(history_path))


def _migrate(history_path: Path) -> int:
    from epec_ground.history import History

    with History.open(history_path, create=False) as history:
        version = history.version
    make_console().print(f"{history_name(history_path)}: schema version {version}, the "
                         "latest this software knows")
    return 0


# --- the command ledger (SPEC §9) -------------------------------------------------------------

LEDGER_STATUSES = exit_status_help(
    "0  done", "1  refused (the command's state does not allow it) or not recorded",
    "2  bad usage or a history that cannot be read")


def _one_line(_ctx, _param, value):
    if value is None:
        return None
    value = value.strip()
    if not value or "\n" in value:
        raise click.BadParameter("must be one non-empty line")
    return value


def _mm(value_m) -> str:
    return "—" if value_m is None else f"{value_m * 1e3:.3f}"


def _short(digest) -> str:
    from epec_ground.history.ledger import short

    return short(digest)


@command(f"{NAME} log", LEDGER_STATUSES, group=main, cmd_name="log")
@history_option()
@click.option("--vehicle", callback=vehicle_name, help="Only this vehicle's commands.")
@click.option("--from-sol", type=click.IntRange(min=0), help="From this sol on.")
@click.option("--to-sol", type=click.IntRange(min=0), help="Up to this sol.")
@click.option("--state", type=click.Choice(STATES), help="Only commands in this state.")
@click.option("--json", "as_json", is_flag=True, help="Print a list, newest first, as JSON.")
def log(history_path, vehicle, from_sol, to_sol, state, as_json):
    """Every command the history records, newest first: its state, who prepared and
    approved it, its successor, its verified final error."""
    run_guarded(f"{NAME} log", lambda: _log(history_path, vehicle, from_sol, to_sol, state,
                                            as_json),
                json_error=(lambda message: {"error": message}) if as_json else None)


def _log(history_path, vehicle, from_sol, to_sol, state, as_json) -> int:
    from epec_ground.history import History

    check_sol_range(from_sol, to_sol)
    with History.open(history_path, create=False, read_only=True) as history:
        commands = history.commands(vehicle, from_sol, to_sol, state)
        note_unknown_vehicle(f"{NAME} log", history, vehicle, history_path)
    if as_json:      # one object a line: the C encoder (indent= is pure Python, 5x slower)
        import json

        click.echo("[" + ",".join("\n  " + json.dumps(c.to_dict(), allow_nan=False)
                                  for c in commands) + ("\n]" if commands else "]"))
        return 0
    # plain aligned text (a rich table of 10^5 rows takes minutes; benchmarks/)
    header = ("vehicle", "sol", "target", "state", "digest", "prepared by", "approved by",
              "superseded by", "final error (mm)")
    rows = [(c.vehicle, str(c.sol), c.target_id, c.state, _short(c.digest),
             c.prepared_by or "—", ", ".join(c.approved_by) or "—",
             _short(c.superseded_by) if c.superseded_by else "—", _mm(c.verified_error_m))
            for c in commands]
    widths = [max([len(h)] + [len(r[i]) for r in rows]) for i, h in enumerate(header)]
    right = {1, 8}

    def line(cells) -> str:
        return "  ".join(c.rjust(w) if i in right else c.ljust(w)
                         for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    click.echo(f"{len(commands)} command(s) in {history_name(history_path)}, newest first")
    click.echo("\n".join([line(header)] + [line(r) for r in rows]))
    return 0


class EditedUplink(Exception):
    """An UPLINK_FILE whose bytes are not the ones its digest seals (exit 1: a check
    failed, SPEC §9)."""


def _digest_of(uplink_file: Path | None, digest: str | None) -> str:
    """The digest an UPLINK_FILE states (``--digest`` otherwise); exactly one is needed.
    The file's digest is checked on its bytes (``read_uplink``): an edited file raises
    :class:`EditedUplink`, naming it (its trailer may name another command: acting on it
    would mark, show or withdraw a command the operator did not mean)."""
    from epec_ground.base.errors import TamperError
    from epec_ground.uplink import read_uplink

    if (uplink_file is None) == (digest is None):
        raise click.UsageError("give UPLINK_FILE or --digest sha256:..., one of them")
    if digest is not None:
        if not digest.startswith("sha256:") or len(digest) != 71:
            raise click.UsageError(f"--digest {digest!r} is not sha256: and 64 hex digits")
        return digest
    try:
        return read_uplink(uplink_file).digest
    except TamperError as exc:
        raise EditedUplink(str(exc)) from None


@command(f"{NAME} show", LEDGER_STATUSES, group=main, cmd_name="show")
@click.argument("uplink_file", required=False, type=click.Path(path_type=Path))
@click.option("--digest", help="The command's digest (sha256:...) instead of its file.")
@history_option()
@click.option("--json", "as_json", is_flag=True, help="Print the command as JSON.")
def show(uplink_file, digest, history_path, as_json):
    """One command: its state, approvals, successor and every event."""
    run_guarded(f"{NAME} show", lambda: _show(uplink_file, digest, history_path, as_json),
                json_error=(lambda message: {"error": message}) if as_json else None)


def _show(uplink_file, digest, history_path, as_json) -> int:
    from epec_ground.history import History

    try:
        digest = _digest_of(uplink_file, digest)
    except EditedUplink as exc:
        return _show_refused(f"{exc} (its recorded command: --digest)", as_json)
    with History.open(history_path, create=False, read_only=True) as history:
        entry = history.command(digest)
        events = history.command_events(digest) if entry is not None else []
    if entry is None:
        return _show_refused(f"{digest} is not a command {history_name(history_path)} "
                             "records", as_json)
    if as_json:
        click.echo(to_json({**entry.to_dict(), "events": [e.to_dict() for e in events]}))
        return 0
    console = make_console()
    console.print(f"{entry.vehicle} sol {entry.sol} target {entry.target_id}: {entry.state}"
                  + (f", superseded by {entry.superseded_by}" if entry.superseded_by else ""))
    console.print(f"  digest       {entry.digest}")
    console.print(f"  uplink       {entry.uplink_path}")
    console.print(f"  prepared by  {entry.prepared_by or '—'}")
    console.print(f"  approved by  {', '.join(entry.approved_by) or '—'}")
    console.print(f"  final error  {_mm(entry.verified_error_m)} mm")
    for e in events:
        console.print(f"  {e.utc}  {e.event:<10} {e.by or '—':<16} {e.detail}")
    return 0


def _show_refused(reason: str, as_json: bool) -> int:
    """``show``'s exit 1: the reason on stderr and, with ``--json``, as ``{"error"}``."""
    message = f"{NAME} show: {reason}"
    click.echo(message, err=True)
    if as_json:
        click.echo(to_json({"error": message}))
    return 1


def _move(uplink_file, wanted, by, detail, history_path) -> int:
    from epec_ground.base.errors import display_path
    from epec_ground.base.identity import identity_name
    from epec_ground.history import History
    from epec_ground.history.ledger import LedgerRefusal

    by = identity_name(by, what="--by")     # recorded as compared (issue 26)
    name = f"{NAME} {'revoke' if wanted == 'revoked' else 'mark-uplinked'}"
    try:
        digest = _digest_of(uplink_file, None)
    except EditedUplink as exc:
        click.echo(f"{name}: refused: {exc}", err=True)
        return 1
    with History.open(history_path, create=False) as history:
        try:
            history.move_command(digest, wanted, by, detail)
        except LedgerRefusal as exc:
            click.echo(f"{name}: refused: {display_path(uplink_file)}: {exc}", err=True)
            return 1
        entry = history.command(digest)
        exports = [Path(a.approval_path) for a in history.approvals(digest)]
    click.echo(f"{entry.vehicle} sol {entry.sol} target {entry.target_id}: {digest} "
               f"{wanted} by {by}")
    if wanted == "revoked":
        from epec_ground.uplink import approval_path_for

        exports += [approval_path_for(uplink_file), approval_path_for(Path(entry.uplink_path))]
        _remove_void_exports(exports, digest)
    return 0


def _remove_void_exports(exports: list[Path], digest: str) -> None:
    """A revoked command's approvals are void: remove each ``.approval.yaml`` export of it
    (those the history recorded, and those beside the file given and the file recorded)
    that approves this digest: a tool that reads the export alone, as ``epec-simulate
    execute`` does, must not find it approved."""
    from epec_ground.base.errors import EpecError, display_path
    from epec_ground.uplink import approves

    seen = set()
    for export in exports:
        try:
            if export.resolve() in seen:
                continue
            seen.add(export.resolve())
            if not approves(export, digest):
                continue
            export.unlink()
        except (EpecError, OSError) as exc:
            click.echo(f"{NAME}: {display_path(export)}: left in place ({exc}): the history "
                       "holds its approval void", err=True)
            continue
        click.echo(f"removed {display_path(export)} (the revoked command's approval export)")


@command(f"{NAME} revoke", LEDGER_STATUSES, group=main, cmd_name="revoke")
@click.argument("uplink_file", type=click.Path(path_type=Path))
@click.option("--reason", required=True, callback=_one_line, help="Why it is withdrawn.")
@click.option("--by", "by", required=True, callback=_one_line, metavar="NAME",
              help="Who withdraws it.")
@history_option()
def revoke(uplink_file, reason, by, history_path):
    """Withdraw a command (prepared, approved or uplinked, not yet executed)."""
    run_guarded(f"{NAME} revoke",
                lambda: _move(uplink_file, "revoked", by, reason, history_path))


@command(f"{NAME} mark-uplinked", LEDGER_STATUSES, group=main, cmd_name="mark-uplinked")
@click.argument("uplink_file", type=click.Path(path_type=Path))
@click.option("--by", "by", required=True, callback=_one_line, metavar="NAME",
              help="Who sent it to the rover.")
@history_option()
def mark_uplinked(uplink_file, by, history_path):
    """Record that an approved command was sent to the rover."""
    run_guarded(f"{NAME} mark-uplinked",
                lambda: _move(uplink_file, "uplinked", by, "sent to the rover", history_path))


@command(f"{NAME} export-approval", LEDGER_STATUSES, group=main, cmd_name="export-approval")
@click.argument("uplink_file", type=click.Path(path_type=Path))
@history_option()
def export_approval(uplink_file, history_path):
    """Write UPLINK_FILE's approval export again, from the approval the history records."""
    run_guarded(f"{NAME} export-approval", lambda: _export_approval(uplink_file, history_path))


def _export_approval(uplink_file: Path, history_path) -> int:
    """``<uplink>.approval.yaml`` beside ``uplink_file`` from the history's latest approval of
    its command (reviewer and time as recorded: the bytes ``epec-review --approve`` wrote,
    for a file of the uplink's own name; the export names the file it lies beside).
    Refused (exit 1) for an edited file, a command the history does not record, one no
    longer approved (prepared, superseded, revoked: its approvals are void) or without a
    recorded approval, or when the history fails its hash chain for the command's sol. The
    history is not changed (nor told where the export went: revoking the command later
    removes the exports it knows of and those beside the file named, not a copy
    elsewhere)."""
    from epec_ground.base.errors import TamperError, display_path
    from epec_ground.base.fileio import atomic_write_bytes
    from epec_ground.history import History
    from epec_ground.uplink import approval_bytes, approval_path_for, read_uplink

    try:
        doc = read_uplink(uplink_file)
    except TamperError as exc:
        click.echo(f"{NAME}: refused: {exc}", err=True)
        return 1
    with History.open(history_path, create=False, read_only=True) as history:
        entry = history.command(doc.digest)
        approvals = history.approvals(doc.digest) if entry is not None else []
        # an export is what the rover's stand-in trusts: only from rows the chain seals
        problems = [] if entry is None else \
            history.verify_chain({(entry.vehicle, int(entry.sol))})[0]
    if entry is None:
        refusal = f"{doc.digest} is not a command {history_name(history_path)} records"
    elif problems:
        refusal = (f"{history_name(history_path)} fails its hash chain for {entry.vehicle} "
                   f"sol {entry.sol}: {problems[0]} (epec-history verify)")
    elif entry.state not in HOLDS_APPROVAL:
        refusal = (f"command {doc.digest} is {entry.state}"
                   + (f" (superseded by {entry.superseded_by})" if entry.superseded_by else "")
                   + ": it holds no valid approval to export")
    elif not approvals:
        refusal = f"command {doc.digest} is {entry.state} but no approval of it is recorded"
    else:
        refusal = None
    if refusal is not None:
        click.echo(f"{NAME}: refused: {display_path(uplink_file)}: {refusal}", err=True)
        return 1
    latest = approvals[-1]
    export = approval_path_for(uplink_file)
    wanted = approval_bytes(uplink_path=uplink_file, uplink=doc, reviewer=latest.reviewer,
                            approved_utc=latest.approved_utc)
    if _bytes_or_none(export) == wanted:
        click.echo(f"{display_path(export)} is already the recorded approval's export")
        return 0
    atomic_write_bytes(export, wanted)
    click.echo(f"wrote {display_path(export)} ({latest.reviewer}'s approval of "
               f"{latest.approved_utc}, as {history_name(history_path)} records it)")
    return 0


def _bytes_or_none(path: Path) -> bytes | None:
    try:
        return path.read_bytes()
    except OSError:
        return None


@command(f"{NAME} config", LEDGER_STATUSES, group=main, cmd_name="config")
@click.option("--set", "set_path", type=click.Path(path_type=Path),
              help="Make this configuration file the mission's.")
@click.option("--show", "show_it", is_flag=True, help="Print the mission's configuration.")
@click.option("--by", "by", callback=_one_line, metavar="NAME",
              help="Who sets it (default: the login name).")
@history_option()
def config(set_path, show_it, by, history_path):
    """The mission's configuration: what epec-correct and epec-review judge under."""
    run_guarded(f"{NAME} config", lambda: _config(set_path, show_it, by, history_path))


def _config(set_path, show_it, by, history_path) -> int:
    import yaml

    from epec_ground.config import compare_limits, config_json, config_sha256, load_config
    from epec_ground.history import History
    from epec_ground.mission import mission_config

    if (set_path is None) == (not show_it):
        raise click.UsageError("give --set FILE or --show, one of them")
    if show_it:
        with History.open(history_path, create=False, read_only=True) as history:
            recorded = history.mission_config()
        if recorded is None:
            click.echo(f"{NAME} config: {history_name(history_path)} records no mission "
                       "configuration yet "
                       "(the first sol's run records its own, or use --set FILE)", err=True)
            return 1
        sha, text, utc, who = recorded
        import json

        click.echo(f"# mission configuration {sha} (recorded {utc}"
                   + (f" by {who}" if who else "") + ")")
        click.echo(yaml.safe_dump(json.loads(text), sort_keys=False).rstrip())
        return 0
    new = load_config(set_path)
    from epec_ground.base.identity import identity_name
    from epec_ground.history.ledger import LedgerRefusal
    from epec_ground.uplink import login_name

    with History.open(history_path, create=False) as history:
        before = mission_config(history)
        try:
            history.set_mission_config(config_sha256(new), config_json(new),
                                       identity_name(by or login_name(), what="--by"))
        except LedgerRefusal as exc:
            click.echo(f"{NAME} config: refused: {exc}", err=True)
            return 1
    changes = [] if before is None else compare_limits(before, new)
    click.echo(f"mission configuration of {history_name(history_path)}: {config_sha256(new)} "
               f"(from {set_path})")
    for change in changes:
        click.echo(f"  {change.change}: {change.describe()}")
    return 0
