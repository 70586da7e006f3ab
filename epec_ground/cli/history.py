"""``epec-history``: the mission history itself (issue 13).

    epec-history verify [--history PATH] [--json]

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
    command,
    exit_status_help,
    history_name,
    history_option,
    make_console,
    run_guarded,
    to_json,
)

NAME = "epec-history"
EXIT_STATUSES = exit_status_help("0  intact", "1  a problem found (each named on stdout)",
                                 "2  bad usage or a history that cannot be read")


@click.group(context_settings=HELP_SETTINGS, epilog=EXIT_STATUSES)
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
