"""``camera_models.numba_cache``: no stale compiled code after an update in place."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

from camera_models.numba_cache import STAMP_NAME, clear_stale_caches

REPO = Path(__file__).resolve().parents[1]


def _package(root: Path, guarded: bool) -> Path:
    """A package whose cached ``outer`` (a.py) calls a cached ``inner`` (b.py)."""
    package = root / "pkg"
    package.mkdir()
    # as in camera_models and epec_ground.fiducial: the modules, then the guard
    guard = ("from pathlib import Path\nfrom camera_models.numba_cache import "
             "clear_stale_caches\nfrom pkg import a, b  # noqa\n"
             "clear_stale_caches(Path(__file__).parent)\n") if guarded else ""
    (package / "__init__.py").write_text(guard)
    (package / "a.py").write_text(textwrap.dedent("""
        from numba import njit
        from pkg.b import inner

        @njit(cache=True)
        def outer():
            return inner() + 10
    """))
    _set_inner(package, 1)
    return package


def _set_inner(package: Path, inner_value: int) -> None:
    """b.py alone rewritten: a.py, whose timestamp numba checks for ``outer``, is not."""
    (package / "b.py").write_text(textwrap.dedent(f"""
        from numba import njit

        @njit(cache=True)
        def inner():
            return {inner_value}
    """))


def _env(root: Path, **extra) -> dict:
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(root), str(REPO)]), **extra)


def _outer(root: Path, **extra) -> str:
    return subprocess.run([sys.executable, "-c", "from pkg.a import outer; print(outer())"],
                          env=_env(root, **extra), capture_output=True, text=True,
                          check=True).stdout.strip()


def test_a_change_in_a_called_functions_file_reaches_the_caller(tmp_path):
    # numba checks only a.py's timestamp when it loads outer's cache, and outer's cache
    # holds inner's old code: without the guard the second run prints 11 again
    package = _package(tmp_path, guarded=True)
    assert _outer(tmp_path) == "11"
    assert any(p.suffix == ".nbc" for p in (package / "__pycache__").iterdir())
    _set_inner(package, 2)
    assert _outer(tmp_path) == "12"
    assert _outer(tmp_path) == "12"


def test_caches_elsewhere_than_pycache_are_cleared_too(tmp_path):
    # NUMBA_CACHE_DIR (or, for a read-only install, the user's cache directory): the
    # guard asks numba's own locator where the package's caches are
    package = _package(tmp_path, guarded=True)
    cache = tmp_path / "numba-cache"
    assert _outer(tmp_path, NUMBA_CACHE_DIR=str(cache)) == "11"
    assert any(p.suffix == ".nbc" for p in cache.rglob("*"))
    _set_inner(package, 2)
    assert _outer(tmp_path, NUMBA_CACHE_DIR=str(cache)) == "12"


def test_a_process_running_across_an_update_leaves_no_stale_cache(tmp_path):
    # it imported the old sources and compiles them after another process's guard wrote
    # the new digest: at its exit its saved entries go
    package = _package(tmp_path, guarded=True)
    running = subprocess.Popen(
        [sys.executable, "-c", "import sys\nfrom pkg.a import outer\nprint('imported', "
         "flush=True)\nsys.stdin.readline()\nprint(outer())"], env=_env(tmp_path),
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert running.stdout.readline().strip() == "imported"
        _set_inner(package, 2)
        subprocess.run([sys.executable, "-c", "import pkg"], env=_env(tmp_path), check=True)
        out, _ = running.communicate("go\n", timeout=120)
    finally:
        running.kill()
    assert out.strip() == "11"                  # its own old code, as numba compiled it
    assert _outer(tmp_path) == "12"


def test_caches_are_kept_while_the_sources_are_unchanged(tmp_path):
    package = tmp_path / "pkg"
    cache = package / "__pycache__"
    cache.mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "kernels.py").write_text("VALUE = 1\n")
    for name in ("kernels.f-1.py311.nbi", "kernels.f-1.py311.1.nbc", "kernels.cpython-311.pyc"):
        (cache / name).write_bytes(b"x")
    assert clear_stale_caches(package)                   # no digest yet: numba's files go
    assert sorted(p.name for p in cache.iterdir()) == ["kernels.cpython-311.pyc", STAMP_NAME]
    (cache / "kernels.f-1.py311.nbi").write_bytes(b"x")  # numba compiles and saves again
    assert not clear_stale_caches(package)
    assert (cache / "kernels.f-1.py311.nbi").exists()
    (package / "kernels.py").write_text("VALUE = 2\n")    # an update in place
    assert clear_stale_caches(package)
    assert not (cache / "kernels.f-1.py311.nbi").exists()


def test_an_unwritable_cache_directory_is_left_alone(tmp_path):
    package = tmp_path / "pkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "__pycache__").write_text("not a directory")
    assert not clear_stale_caches(package)


def test_the_detector_packages_carry_a_current_digest():
    import camera_models
    import epec_ground.fiducial
    from camera_models.numba_cache import sources_digest

    for package in (camera_models, epec_ground.fiducial):
        folder = Path(package.__file__).parent
        stamp = folder / "__pycache__" / STAMP_NAME
        if os.access(folder, os.W_OK):
            assert stamp.read_text().strip() == sources_digest(folder.glob("*.py"))
