"""Write one benchmark's section into docs/benchmarks.md, between its own markers, so that
each script regenerates its table without touching the others.

A benchmark writes the file only when ``--write`` is on its command line (``make bench``
passes it through ``benchmarks/run_all.py``); without it the section is printed and the
checkout's docs stay as they are. The flag is taken off ``sys.argv`` when this module is
imported, so a script's own argument parser never sees it."""

from __future__ import annotations

import os
import platform
import re
import sys
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

DOC = Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md"
WRITE_FLAG = "--write"
#: Set (to "1") once a script of this process was given ``--write``: the module may be
#: imported under two names (``_report`` and ``benchmarks._report``).
_WRITE_ENV = "EPEC_BENCH_WRITE"


def _take_write_flag() -> bool:
    if WRITE_FLAG in sys.argv[1:]:
        sys.argv[1:] = [a for a in sys.argv[1:] if a != WRITE_FLAG]
        os.environ[_WRITE_ENV] = "1"
    return os.environ.get(_WRITE_ENV) == "1"


WRITE = _take_write_flag()


def seed_from_argv(default: int) -> int:
    """``--seed N`` of a script without an argument parser (taken off ``sys.argv``), else
    ``default``: every benchmark's random draws come from a seed given on its command line."""
    args = sys.argv[1:]
    if "--seed" not in args:
        return default
    i = args.index("--seed")
    try:
        seed = int(args[i + 1])
    except (IndexError, ValueError):
        raise SystemExit("--seed needs an integer") from None
    sys.argv[1:] = args[:i] + args[i + 2:]
    return seed


def machine_line() -> str:
    """One line naming the machine and library versions the figures come from."""
    import os

    return (
        f"{platform.python_implementation()} {platform.python_version()}, numpy {np.__version__}, "
        f"{os.cpu_count()} cores, {platform.machine()}, "
        f"{datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')}"
    )


def measured_record(name: str) -> str:
    """The line a section records its measured code by (``make bench-stale`` reads it): the
    commit checked out, ``+uncommitted`` when the measured paths have changes not
    committed, and the paths (``benchmarks/measures.py``)."""
    import subprocess

    try:
        from measures import measured_paths
    except ImportError:                       # imported as benchmarks._report
        from benchmarks.measures import measured_paths

    paths = measured_paths(name)
    root = DOC.parents[1]

    def git(*args):
        return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True,
                              check=True).stdout.strip()

    commit = git("rev-parse", "HEAD")
    dirty = "+uncommitted" if git("status", "--porcelain", "--", *paths) else ""
    return (f"Measured at commit: `{commit[:12]}`{dirty and ' (with uncommitted changes)'}"
            f"\n<!-- measured commit={commit}{dirty} paths={','.join(paths)} -->")


def write_section(name: str, title: str, command: str, body_markdown: str) -> None:
    """Replace (or append) the section ``name`` of docs/benchmarks.md, under ``--write``
    only (otherwise say that nothing was written). The section records the commit it
    measured (:func:`measured_record`)."""
    if not WRITE:
        print(f"(section {name!r} of {DOC} not written: pass {WRITE_FLAG} or run make bench)")
        return
    if not re.search(rf"(^|\s){WRITE_FLAG}\b", command) and not command.startswith("make "):
        command = f"{command} {WRITE_FLAG}"         # the command that regenerates the docs
    begin, end = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
    section = (
        f"{begin}\n## {title}\n\nRegenerate: `{command}`  \nMeasured on: {machine_line()}  \n"
        f"{measured_record(name)}\n\n{body_markdown.strip()}\n{end}"
    )
    text = DOC.read_text(encoding="utf-8") if DOC.exists() else "# Benchmarks\n"
    pattern = re.compile(re.escape(begin) + ".*?" + re.escape(end), re.S)
    if pattern.search(text):
        text = pattern.sub(lambda _m: section, text)
    else:
        text = text.rstrip() + "\n\n" + section + "\n"
    DOC.write_text(text, encoding="utf-8")


def markdown_table(header: list[str], rows: list[list[object]]) -> str:
    """A GitHub-flavoured Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)
