"""``make bench-stale``: the sections of docs/benchmarks.md whose measured code changed
since the commit each records (``git log <commit>..HEAD -- <the paths it measures>``).

Each section carries ``<!-- measured commit=<sha> paths=<a>,<b> -->`` (written by
``_report.write_section``; ``benchmarks/measures.py`` names the paths). A section without
one is listed as stale. Needs git and Python, not .venv.

Run: ``python3 benchmarks/stale.py [--strict]`` (``--strict``: exit 1 when one is stale).
"""

from __future__ import annotations

import argparse
import ast
import re
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from measures import MEASURES, measured_paths  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "benchmarks.md"
SECTION_RE = re.compile(r"<!-- BEGIN (?P<name>[\w.-]+) -->(?P<body>.*?)<!-- END (?P=name) -->",
                        re.S)
RECORD_RE = re.compile(r"<!-- measured commit=(?P<commit>[0-9a-f]{7,40})(?P<dirty>\+\S*)? "
                       r"paths=(?P<paths>\S+) -->")


def git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True,
                          check=True).stdout


def sections(text: str) -> list[tuple[str, str]]:
    return [(m["name"], m["body"]) for m in SECTION_RE.finditer(text)]


def record(body: str) -> tuple[str, bool, tuple[str, ...]] | None:
    """(commit, measured with uncommitted changes, paths) recorded in a section, or None."""
    m = RECORD_RE.search(body)
    if m is None:
        return None
    return m["commit"], bool(m["dirty"]), tuple(m["paths"].split(","))


def changes_since(commit: str, paths: tuple[str, ...]) -> list[str] | None:
    """One-line logs of the commits since ``commit`` that touch ``paths`` (None: the
    commit is not in this history)."""
    try:
        git("merge-base", "--is-ancestor", commit, "HEAD")
    except subprocess.CalledProcessError:
        return None
    return git("log", "--format=%h %s", f"{commit}..HEAD", "--", *paths).splitlines()


def _code_of(source: str | None) -> str | None:
    """The module's code without its docstrings and comments (``ast.dump``), or None when
    it is missing or does not parse: what can move a measured figure."""
    if source is None:
        return None
    try:
        tree = ast.parse(source)
    except SyntaxError:
        return None
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
                and body and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree)


def _show(commit: str, path: str) -> str | None:
    try:
        return git("show", f"{commit}:{path}")
    except subprocess.CalledProcessError:
        return None


def code_changed(commit: str, paths: tuple[str, ...]) -> list[str]:
    """The files under ``paths`` whose code differs between ``commit`` and HEAD, docstrings
    and comments aside (a ``.py`` file changed only in those does not move a figure; any
    other file changed counts)."""
    changed = git("diff", "--name-only", commit, "HEAD", "--", *paths).split()
    out = []
    for name in changed:
        if name.endswith(".py"):
            before, after = _code_of(_show(commit, name)), _code_of(_show("HEAD", name))
            if before is not None and before == after:
                continue
        out.append(name)
    return out


def backfill(text: str) -> str:
    """Record, in each section that has no record, the newest commit that wrote one of its
    lines (``git blame``): the figures were measured no later than that (sections written
    before the records existed, issue 28)."""
    pieces, done = [], 0
    for m in SECTION_RE.finditer(text):
        if record(m["body"]) is not None or m["name"] not in MEASURES:
            continue
        first = text.count("\n", 0, m.start()) + 1
        last = text.count("\n", 0, m.end()) + 1
        blame = git("blame", "--porcelain", "-L", f"{first},{last}", "HEAD", "--",
                    str(DOC.relative_to(REPO)))
        times = {c: int(t) for c, t in re.findall(
            r"^([0-9a-f]{40}) \d+ \d+.*?^committer-time (\d+)", blame, re.M | re.S)}
        newest = max(times, key=times.get)
        paths = ",".join(measured_paths(m["name"]))
        line = (f"Measured at commit: `{newest[:12]}` (recorded later: the newest commit that "
                f"wrote this section)\n<!-- measured commit={newest} paths={paths} -->\n")
        measured_on = re.search(r"^Measured on: .*?( *)\n", m["body"], re.M)
        if measured_on:
            at = m.start("body") + measured_on.end()
            pieces.append(text[done:m.start("body") + measured_on.end(1)])
            pieces.append("  \n" if measured_on.group(1) != "  " else "\n")
        else:                                   # right under the title
            at = m.start("body") + m["body"].index("\n", 1) + 1
            pieces.append(text[done:at])
        pieces.append(line)
        done = at
    pieces.append(text[done:])
    return "".join(pieces)


def status(name: str, body: str) -> tuple[bool, str]:
    """Whether the section ``name`` (its text ``body``) is stale, and the line that says why."""
    rec = record(body)
    if rec is None:
        return True, f"{name:16} STALE  no measured commit recorded"
    commit, dirty, paths = rec
    if name in MEASURES and set(paths) != set(measured_paths(name)):
        paths = tuple(sorted(set(paths) | set(measured_paths(name))))
    logs = changes_since(commit, paths)
    note = " (measured with uncommitted changes)" if dirty else ""
    if logs is None:
        return True, f"{name:16} STALE  commit {commit[:12]} is not in this history{note}"
    if not logs:
        return False, f"{name:16} fresh  measured at {commit[:12]}{note}"
    files = code_changed(commit, paths)
    if not files:
        return False, (f"{name:16} fresh  measured at {commit[:12]}{note}; {len(logs)} "
                       "commit(s) since changed docstrings or comments only")
    return True, (f"{name:16} STALE  {len(logs)} commit(s) since {commit[:12]} change the code "
                  f"of {len(files)} file(s) under {', '.join(paths)}{note}; e.g. "
                  f"{', '.join(files[:3])}; newest commit: {logs[0][:70]}")


def stale_sections() -> list[str]:
    """The names of the stale sections of docs/benchmarks.md, in the page's order."""
    return [name for name, body in sections(DOC.read_text(encoding="utf-8"))
            if status(name, body)[0]]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--strict", action="store_true", help="exit 1 when a section is stale")
    parser.add_argument("--backfill", action="store_true",
                        help="record in each section without a record the newest commit "
                             "that wrote it, then list")
    args = parser.parse_args()
    if args.backfill:
        DOC.write_text(backfill(DOC.read_text(encoding="utf-8")), encoding="utf-8")
    stale = 0
    for name, body in sections(DOC.read_text(encoding="utf-8")):
        is_stale, line = status(name, body)
        stale += is_stale
        print(line)
    print(f"{stale} stale section(s): rerun them with `make bench-refresh`" if stale
          else "every section measured the current code")
    return 1 if stale and args.strict else 0


if __name__ == "__main__":
    raise SystemExit(main())
