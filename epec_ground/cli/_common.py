"""What every ``epec-*`` command shares: the console it prints to and the one place where an
error becomes one line on stderr and an exit status (SPEC §4, §5).

Exit statuses: whatever ``run()`` returns (0 or 1 by the command's own rules); 2 for bad
usage, for input that cannot be read (``EpecError``, ``CameraModelError``) and for an
internal error (SPEC knows only 0, 1 and 2; ``EPEC_DEBUG=1`` re-raises it to show the
traceback); 130 when interrupted; 141 (the shell's 128 + SIGPIPE), and no line, when the
reader of stdout has gone (``epec-history log | head``).
"""

from __future__ import annotations

import atexit
import json
import math
import os
import shutil
import sys
import tempfile
from collections.abc import Callable
from typing import Any, NoReturn

import click

from epec_ground.base.errors import EpecError, display_path
from epec_ground.base.fileio import os_reason

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130
EXIT_BROKEN_PIPE = 141

#: The mission history every command reads by default, and the variable that names it.
DEFAULT_HISTORY = "epec-history.sqlite"
HISTORY_ENV = "EPEC_HISTORY"

class HistoryParam(click.ParamType):
    """A ``--history`` value: an SQLite file path (a ``Path``) or a PostgreSQL URI (the
    string as given: ``click.Path`` would collapse its ``//``), SPEC §4."""

    name = "history"

    def convert(self, value: Any, param: Any, ctx: Any) -> Any:
        from epec_ground.history.location import history_location

        if not isinstance(value, str | os.PathLike):
            return value
        if not os.fspath(value):
            self.fail("empty history name", param, ctx)
        return history_location(value)


def history_option(help_text: str = "Mission history: an SQLite file or a PostgreSQL URI "
                   "(postgresql://[user@][host][:port]/dbname, ?host=/socket/dir).",
                   *, envvar: bool = True):
    """The ``--history H`` option every command that reads or writes a history shares
    (default ``epec-history.sqlite``, or ``EPEC_HISTORY``)."""
    return click.option("--history", "history_path", type=HistoryParam(), metavar="H",
                        default=DEFAULT_HISTORY, show_default=True,
                        envvar=HISTORY_ENV if envvar else None, show_envvar=envvar,
                        help=help_text)


def check_sol_range(from_sol: int | None, to_sol: int | None) -> None:
    """Bad usage (exit 2) when ``--from-sol`` is after ``--to-sol``: the range is empty by
    mistake, not a query whose answer is nothing."""
    if from_sol is not None and to_sol is not None and from_sol > to_sol:
        raise click.UsageError(f"--from-sol {from_sol} is after --to-sol {to_sol}")


def history_name(history: Any) -> str:
    """The history as a message shows it (a URI's password hidden)."""
    from epec_ground.history.location import display_history

    return display_history(history)


#: Width of the tables when stdout is not a terminal (piped, captured): one line per row.
PIPED_WIDTH_CHARS = 120


def make_console():
    """A rich console on stdout: no colour when ``NO_COLOR`` is set, no highlighting, and,
    when stdout is not a terminal, tables at a fixed width and lines of text never broken
    (a path in "APPROVED ... → PATH" stays on its line for ``grep``)."""
    from rich.console import Console as RichConsole

    class Console(RichConsole):
        def on_broken_pipe(self) -> None:
            """Stdout's reader has gone: ``run_guarded`` ends the run as for any other
            print (exit 141, no line), not rich's exit 1 (a command's "refused")."""
            self.quiet = True
            raise BrokenPipeError

    no_color = bool(os.environ.get("NO_COLOR"))
    console = Console(no_color=no_color, highlight=False)
    if not console.is_terminal:
        console = Console(no_color=no_color, highlight=False, width=PIPED_WIDTH_CHARS,
                          soft_wrap=True)
    return console


HELP_SETTINGS = {"help_option_names": ["-h", "--help"]}


def exit_status_help(*lines: str) -> str:
    """The "Exit status" paragraph that ends every command's ``--help`` (kept as written)."""
    return "\b\nExit status:\n" + "\n".join(f"  {line}" for line in lines)


class _JsonUsageCommand(click.Command):
    """A command whose bad usage, under ``--json``, also prints ``{"error": ...}`` on stdout
    (in a list for a command whose JSON is one item per input, ``json_error_list``): a
    script reading stdout always gets JSON, as from ``run_guarded`` (README)."""

    typed_name = ""
    json_error_list = False

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        wants_json = "--json" in args and any(
            "--json" in p.opts for p in self.params if isinstance(p, click.Option))
        try:
            return super().parse_args(ctx, args)
        except click.UsageError as exc:
            if wants_json:
                error = {"error": f"{self.typed_name}: {exc.format_message()}"}
                click.echo(to_json([error] if self.json_error_list else error))
            raise


def command(name: str, exit_statuses: str, *, group: Any = None,
            json_error_list: bool = False, **kwargs: Any):
    """``click.command`` (or ``group.command``) with ``-h``/``--help``, ``--version`` and the
    exit statuses at the end of ``--help``; ``name`` is the command as typed;
    ``json_error_list``: its ``--json`` is a list, one item per input (a usage error too)."""
    from epec_ground import __version__

    def decorate(function: Callable) -> click.Command:
        function = click.version_option(__version__, "--version", prog_name=name,
                                        message="%(prog)s %(version)s")(function)
        factory = click.command if group is None else group.command
        cls = type("Command", (_JsonUsageCommand,),
                   {"typed_name": name, "json_error_list": json_error_list})
        made = factory(kwargs.pop("cmd_name", None), cls=cls, context_settings=HELP_SETTINGS,
                       epilog=exit_statuses, **kwargs)(function)
        _config_from_environment(made)
        return made

    return decorate


def _config_from_environment(cmd: click.Command) -> None:
    """A ``--config`` option reads ``EPEC_CONFIG`` when not given (as ``load_config``
    does), and ``--help`` says so (``[env var: EPEC_CONFIG]``)."""
    from epec_ground.config import CONFIG_ENV

    for param in cmd.params:
        if isinstance(param, click.Option) and "--config" in param.opts and not param.envvar:
            param.envvar, param.show_envvar = CONFIG_ENV, True


def use_writable_matplotlib_config() -> None:
    """Point ``MPLCONFIGDIR`` at a fresh temporary folder when matplotlib's own config or
    cache folder would not be writable (read-only or missing HOME): matplotlib would print
    warnings on every run."""
    if os.environ.get("MPLCONFIGDIR"):
        return
    home = os.path.expanduser("~")
    folders = [os.path.join(os.environ.get(var) or os.path.join(home, default), "matplotlib")
               for var, default in (("XDG_CONFIG_HOME", ".config"), ("XDG_CACHE_HOME", ".cache"))]
    if all(_writable_folder(folder) for folder in folders):
        return
    temporary = tempfile.mkdtemp(prefix="epec-matplotlib-")
    atexit.register(shutil.rmtree, temporary, ignore_errors=True)
    os.environ["MPLCONFIGDIR"] = temporary


def _writable_folder(folder: str) -> bool:
    """Whether ``folder`` exists (or can be made) and a file can be created in it."""
    try:
        os.makedirs(folder, exist_ok=True)
        probe_fd, probe = tempfile.mkstemp(dir=folder, prefix=".epec-probe-")
        os.close(probe_fd)
        os.unlink(probe)
    except OSError:
        return False
    return True


def vehicle_name(_ctx: Any, _param: Any, value: str | None) -> str | None:
    """Click callback of ``--vehicle``: the name as products spell it (``mer1`` -> ``MER1``);
    products' INSTRUMENT_HOST_ID is read upper-cased, so ``mer1`` matched nothing."""
    return None if value is None else value.strip().upper()


def note_unknown_vehicle(name: str, history: Any, vehicle: str | None,
                         history_path: Any) -> None:
    """A ``--vehicle`` the history records no sol of (a typo, ``MER3``) gets one note on
    stderr naming those it does record: an empty table alone reads as "nothing yet"."""
    if vehicle is None:
        return
    known = history.vehicles()
    if vehicle not in known:
        click.echo(f"{name}: note: {history_name(history_path)} records no sol of {vehicle} "
                   f"(it records {', '.join(known) or 'none'})", err=True)


def os_error_line(exc: OSError) -> str:
    """One line for an ``OSError`` no reader turned into an ``EpecError``: the file (escaped,
    an overlong one shortened) and the reason; a path over the system's limit and a full
    disk say so in words."""
    reason = os_reason(exc)
    return f"{display_path(exc.filename)}: {reason}" if exc.filename else reason


def tolerant_streams() -> None:
    """Make stdout and stderr print any text (``backslashreplace``): under ``LC_ALL=C`` with
    ``PYTHONUTF8=0`` they are ASCII, and a path with "é" or a "→" must not end the run."""
    for stream in (sys.stdout, sys.stderr):
        try:
            if (stream.encoding or "").lower().replace("-", "") != "utf8":
                stream.reconfigure(errors="backslashreplace")
        except (AttributeError, ValueError, OSError):
            pass


def operator_name(_ctx: Any, _param: Any, value: str | None) -> str:
    """Click callback of ``--operator``: the name given, else the login name (SPEC §4:
    recorded as ``prepared_by``)."""
    from epec_ground.base.errors import InputError
    from epec_ground.base.identity import identity_name
    from epec_ground.uplink import login_name

    if value is None:
        return login_name()
    try:   # recorded as compared (zero-width and full-width look-alikes: issue 26)
        return identity_name(value)
    except InputError as exc:
        raise click.BadParameter(exc.reason) from exc


def run_guarded(name: str, run: Callable[[], int | None],
                json_error: Callable[[str], Any] | None = None,
                stopped_early: str | None = None) -> NoReturn:
    """Run ``run()`` and exit with its status; every error is one stderr line
    ``"<name>: <reason>"``, never a traceback. With ``json_error`` (``--json``), the error
    is also printed on stdout as ``to_json(json_error(reason))`` (``{"error": ...}``), so a
    script reading stdout always gets JSON. A closed stdout (``| head``) ends the run with
    exit 141 and no line, or with ``stopped_early`` said on stderr (a batch that leaves
    work undone)."""
    from camera_models import CameraModelError  # lazy: camera_models loads numba

    message = None
    tolerant_streams()
    use_writable_matplotlib_config()
    try:
        code = run() or 0
    except BrokenPipeError as exc:
        if not _stdout_reader_gone():          # another pipe (a worker's): a real failure
            if os.environ.get("EPEC_DEBUG"):
                raise
            message, code = os_error_line(exc), EXIT_BAD_INPUT
        else:
            _quiet_stdout()
            if stopped_early:      # a batch that stops with its output says what it left
                click.echo(f"{name}: stopped, its output's reader gone (broken pipe): "
                           f"{stopped_early}", err=True)
            sys.exit(EXIT_BROKEN_PIPE)
    except (EpecError, CameraModelError) as exc:
        message, code = str(exc), EXIT_BAD_INPUT
    except OSError as exc:
        if os.environ.get("EPEC_DEBUG"):
            raise
        message, code = os_error_line(exc), EXIT_BAD_INPUT
    except click.UsageError as exc:
        message, code = exc.format_message(), EXIT_BAD_INPUT
    except KeyboardInterrupt:
        message, code = "interrupted", EXIT_INTERRUPTED
    except Exception as exc:  # never a traceback for an operator (SPEC §4)
        if os.environ.get("EPEC_DEBUG"):
            raise
        message = (f"internal error: {type(exc).__name__}: {exc} "
                   "(set EPEC_DEBUG=1 for the traceback)")
        code = EXIT_BAD_INPUT
    if message is not None:
        click.echo(f"{name}: {message}", err=True)
        if json_error is not None:
            click.echo(to_json(json_error(f"{name}: {message}")))
    sys.exit(code)


def _stdout_reader_gone() -> bool:
    """Whether stdout is a pipe whose reader has closed it (poll says POLLERR): only then
    is a ``BrokenPipeError`` the end of the output rather than a failure to report."""
    import select

    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & (select.POLLERR | select.POLLHUP)
                   for _fd, events in poller.poll(0))
    except (AttributeError, ValueError, OSError):
        return False


def _quiet_stdout() -> None:
    """Point stdout at the null device: its reader has gone (``| head``), and the
    interpreter's last flush at exit must not fail on it a second time."""
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, sys.stdout.fileno())
        os.close(null)
    except (AttributeError, ValueError, OSError):
        pass


def to_json(value: Any) -> str:
    """What ``--json`` prints: indented JSON in which a non-finite number is ``null`` (JSON
    has no NaN; ``jq`` and strict parsers refuse it)."""
    return json.dumps(_finite(value), indent=2, allow_nan=False)


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value
