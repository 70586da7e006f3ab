"""``make demo`` empties only a folder an earlier demo wrote."""

from __future__ import annotations

import pytest

from epec_ground.demo import _clear_workdir


def test_an_earlier_demo_folder_is_emptied(tmp_path):
    work = tmp_path / "demo-out"
    (work / "epec-out" / "sol0698").mkdir(parents=True)
    (work / "epec-history.sqlite").write_bytes(b"x")
    _clear_workdir(work)
    assert work.is_dir() and not any(work.iterdir())
    _clear_workdir(tmp_path / "new" / "demo")          # a new folder is created
    assert (tmp_path / "new" / "demo").is_dir()


def test_a_folder_with_other_files_is_never_wiped(tmp_path, capsys):
    """``--workdir`` naming a home or project folder removed everything in it (rmtree)."""
    (tmp_path / "thesis.tex").write_text("years of work")
    (tmp_path / "downlink").mkdir()
    with pytest.raises(SystemExit) as stop:
        _clear_workdir(tmp_path)
    assert stop.value.code == 2 and (tmp_path / "thesis.tex").read_text() == "years of work"
    assert "not an earlier demo folder (it holds thesis.tex)" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        _clear_workdir(tmp_path / "thesis.tex")


def test_the_readme_shows_the_tables_the_demo_writes(tmp_path):
    """Issue 27 item 9: the README's tables are the demo's (``python -m epec_ground.demo
    --readme README.md`` writes them between the markers), not hand-edited figures."""
    from pathlib import Path

    from epec_ground.demo import TABLES_FILE, plain_table, replace_block

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    for name in ("calibration", "before-after"):
        start, end = f"<!-- demo:{name} -->\n", f"<!-- /demo:{name} -->"
        assert readme.count(start) == 1 and readme.count(end) == 1
        block = readme.split(start)[1].split(end)[0]
        assert block.count("```") == 2 and "┃ target ┃" in block
        rows = [[cell.strip() for cell in line.strip("│").split("│")]
                for line in block.splitlines() if line.startswith("│")]
        head = [c.strip() for c in block.split("┃ target ┃")[1].split("\n")[0].split("┃")
                if c.strip()]
        assert plain_table(["target", *head], rows) in block     # as plain_table lays out
    table = plain_table(["target", "a"], [["T1", "1.00"], ["mean", "1.00"]])
    text = replace_block("x\n<!-- demo:t -->\nold\n<!-- /demo:t -->\ny\n", "t", table)
    assert text == f"x\n<!-- demo:t -->\n{table}<!-- /demo:t -->\ny\n"
    with pytest.raises(ValueError):
        replace_block("no markers", "t", table)
    assert TABLES_FILE.endswith(".md")
