"""Regenerate the sections of docs/benchmarks.md, one after another, each by the command its
own "Regenerate:" line names (the page is the one list of what is measured and how:
`make bench` runs every section, `make bench-refresh` only the stale ones of
`make bench-stale`). Each script measures EPEC Ground beside its baseline in the same run;
run this on a quiet machine, since many figures are wall-clock measurements.

Run: ``python benchmarks/run_all.py [--stale] [--only NAME ...] [--list]``.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from stale import DOC, REPO, sections, stale_sections  # noqa: E402

REGENERATE_RE = re.compile(r"^Regenerate: `(?P<command>[^`]+)`", re.M)


def regenerate_commands() -> dict[str, str]:
    """Each section's name -> its "Regenerate:" shell command, in the page's order."""
    out = {}
    for name, body in sections(DOC.read_text(encoding="utf-8")):
        m = REGENERATE_RE.search(body)
        if m is None:
            raise SystemExit(f"{DOC}: section {name} has no 'Regenerate:' line")
        out[name] = m["command"]
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stale", action="store_true",
                        help="only the sections make bench-stale lists as stale")
    parser.add_argument("--only", nargs="+", metavar="NAME", help="only these sections")
    parser.add_argument("--list", action="store_true", help="print the commands, run none")
    args = parser.parse_args()
    commands = regenerate_commands()
    unknown = sorted(set(args.only or ()) - set(commands))
    if unknown:
        parser.error(f"no such section: {', '.join(unknown)} (sections: {', '.join(commands)})")
    chosen = [n for n in commands if (not args.only or n in args.only)
              and (not args.stale or n in set(stale_sections()))]
    failed = []
    for name in chosen:
        print(f"== {name}: {commands[name]}", flush=True)
        if args.list:
            continue
        start = time.perf_counter()
        code = subprocess.call(commands[name], shell=True, cwd=REPO)
        print(f"== {name}: exit {code} after {time.perf_counter() - start:.0f} s", flush=True)
        if code:
            failed.append(name)
    if failed:
        print("failed: " + ", ".join(failed), file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
