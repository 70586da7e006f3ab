"""``make bench-stale`` (issue 28 item 3): a section is stale when the code it measures
changed, not when only a docstring or a comment did."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import stale  # noqa: E402

BEFORE = '''"""A module."""

def gain(x):
    """Twice x."""
    return 2 * x  # doubled
'''


def test_docstrings_and_comments_do_not_change_the_code():
    reworded = BEFORE.replace("Twice x.", "Two times x (paper eq. 4).").replace(
        "# doubled", "# see the paper")
    assert stale._code_of(reworded) == stale._code_of(BEFORE)


def test_a_changed_statement_does():
    assert stale._code_of(BEFORE.replace("2 * x", "3 * x")) != stale._code_of(BEFORE)
    assert stale._code_of(BEFORE + "\nLIMIT = 1\n") != stale._code_of(BEFORE)
    # a docstring turned into code is a change, and a file that does not parse is one
    assert stale._code_of("x = 1\n") != stale._code_of('"""x = 1"""\n')
    assert stale._code_of("def (:\n") is None


def test_every_section_names_the_command_that_regenerates_it():
    """``make bench`` and ``make bench-refresh`` run each section's own "Regenerate:" line:
    a section without one, or one whose command names no script of ``benchmarks/`` (nor
    ``make``), could not be regenerated."""
    import run_all

    commands = run_all.regenerate_commands()
    names = [name for name, _ in stale.sections(stale.DOC.read_text(encoding="utf-8"))]
    assert list(commands) == names and len(names) >= 10
    for name, command in commands.items():
        scripts = [w for w in command.replace("'", " ").split() if w.startswith("benchmarks/")]
        assert scripts or command.startswith("make "), (name, command)
        for script in scripts:
            assert (stale.REPO / script).is_file(), (name, script)
