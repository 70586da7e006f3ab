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
