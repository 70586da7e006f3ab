"""``epec_ground.base.fileio``: atomic writes that honour the umask (issue 12 item 9)."""

from __future__ import annotations

import os
import stat

import pytest

from epec_ground.base.fileio import atomic_write_bytes, atomic_write_text, current_umask


@pytest.fixture()
def umask():
    """Set the process umask for one test, restoring it afterwards."""
    saved = os.umask(0o022)
    os.umask(saved)

    def set_mask(mask: int) -> None:
        os.umask(mask)

    yield set_mask
    os.umask(saved)


@pytest.mark.parametrize(("mask", "mode"), [(0o022, 0o644), (0o027, 0o640), (0o002, 0o664),
                                            (0o077, 0o600)])
def test_written_files_get_the_mode_the_umask_allows(tmp_path, umask, mask, mode):
    """Reports and uplinks were 0600 under umask 022: teammates could not read them."""
    umask(mask)
    assert current_umask() == mask
    path = tmp_path / "report" / "summary.json"
    atomic_write_text(path, "{}\n")
    assert stat.S_IMODE(path.stat().st_mode) == mode
    atomic_write_bytes(path, b"[]\n")                 # a rewrite too
    assert stat.S_IMODE(path.stat().st_mode) == mode
    assert path.read_bytes() == b"[]\n"
    assert [p.name for p in path.parent.iterdir()] == ["summary.json"]   # no temporaries


def test_reading_the_umask_leaves_it_unchanged(umask):
    umask(0o037)
    assert current_umask() == 0o037
    assert current_umask() == 0o037


def test_a_file_where_a_folder_is_needed_is_named_as_such(tmp_path):
    """``--out afile`` said "File exists" (mkdir) or "Not a directory" (a file under it)."""
    import errno

    from epec_ground.base.fileio import os_reason

    afile = tmp_path / "afile"
    afile.write_text("")
    for target, code in ((afile, errno.EEXIST), (afile / "trend.csv", errno.ENOTDIR)):
        try:
            if code == errno.EEXIST:
                afile.mkdir()
            else:
                target.write_text("x")
        except OSError as exc:
            assert exc.errno == code
            assert os_reason(exc).endswith("afile is a file, not a folder"), os_reason(exc)
        else:
            raise AssertionError("no OSError")
    try:
        (tmp_path / "d").mkdir()
        (tmp_path / "d").mkdir()
    except OSError as exc:                      # a folder that exists: the plain reason
        assert os_reason(exc) == "File exists"
