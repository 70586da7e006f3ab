"""Shared test fixtures: where ../shared is (CI lays it beside the checkout)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

# CI is deterministic: `make test` derandomizes every property test (the same examples each
# run); `make test-random` (HYPOTHESIS_PROFILE=random) draws fresh ones to hunt for new bugs.
# A counterexample found there becomes an explicit @example of its test.
settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("random", derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("EPEC_SHARED", REPO_ROOT.parent / "shared")).resolve()
ORACLE = SHARED / "oracle"
MER_DATA = SHARED / "data" / "mer"


#: Session fixtures that take tens of seconds and are shared by several test files: every
#: test that uses one runs on one xdist worker (``make test`` runs ``--dist loadgroup``), so
#: the fixture is built once, not once per worker that happens to get one of the files.
SHARED_SESSION_FIXTURES = ("mission_loop",)


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """Group the tests for ``--dist loadgroup``: by the shared session fixture they use
    (:data:`SHARED_SESSION_FIXTURES`), else by file (what ``--dist loadfile`` did: a file's
    module fixtures are built once). Tests marked ``slow`` go first (stably): xdist hands out
    the groups in this order, and the longest first leaves the short ones to even out the
    workers' ends."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
    for item in items:
        if any(item.iter_markers("xdist_group")):
            continue
        shared = [f for f in SHARED_SESSION_FIXTURES if f in item.fixturenames]
        item.add_marker(pytest.mark.xdist_group(shared[0] if shared else str(item.path)))


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    assert SHARED.is_dir(), f"../shared not found at {SHARED} (set EPEC_SHARED)"
    return SHARED


@pytest.fixture(scope="session")
def oracle_dir(shared_dir) -> Path:
    return shared_dir / "oracle"


@pytest.fixture(scope="session")
def mer_data_dir(shared_dir) -> Path:
    return shared_dir / "data" / "mer"


@pytest.fixture(scope="session")
def sol_100_corrected(tmp_path_factory):
    """Sol 100 of the shared rendered mission (``tests/e2e/test_hardening.render_mission``)
    through ``epec-correct --operator alice`` once per session: (uplink paths by target id,
    history path, output folder, downlink folder). Shared by the review, tampering and
    re-derivation tests; a test that writes copies the files first."""
    from epec_ground.uplink import read_uplink
    from tests.e2e.test_hardening import correct_in_process, render_mission

    mission = render_mission(tmp_path_factory.getbasetemp())
    work = tmp_path_factory.mktemp("sol-100-corrected")
    out, history = work / "out", work / "history.sqlite"
    done = correct_in_process(mission.copy(100, work / "downlink"), "--out", out,
                              "--history", history, "--operator", "alice")
    assert done.code == 0, done.stderr
    paths = {read_uplink(p).target_id: p for p in sorted((out / "uplink").glob("*.yaml"))}
    assert sorted(paths) == ["T1", "T2"]
    return paths, history, out, work / "downlink"


# -- the history's two backends (issue 25): tests/historydb.py

@pytest.fixture(params=["sqlite", "postgresql"])
def history_backend(request) -> str:
    """Each history test runs on SQLite and on PostgreSQL (skipped, saying why, without
    ``EPEC_TEST_POSTGRES``; a failure on CI)."""
    if request.param == "postgresql":
        from tests.historydb import admin_uri

        admin_uri()
    return request.param


@pytest.fixture
def new_history(history_backend, tmp_path):
    """``new_history(name)``: a fresh history location on this test's backend (an SQLite
    path in tmp_path, or a new empty PostgreSQL database, dropped after the test)."""
    from tests.historydb import drop_postgres_history
    from tests.historydb import new_history as make

    made: list = []

    def factory(name: str = "history.sqlite"):
        location = make(history_backend, tmp_path, name)
        made.append(location)
        return location

    yield factory
    for location in made:
        if isinstance(location, str):
            drop_postgres_history(location)


@pytest.fixture
def history_uri(new_history):
    """One fresh history location (``new_history()``)."""
    return new_history()


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """Say, in one line, that the PostgreSQL half of the history tests was skipped and why
    (``make test`` without a server), or that it ran."""
    from tests.historydb import NO_SERVER

    skipped = [r for r in terminalreporter.stats.get("skipped", [])
               if NO_SERVER in str(getattr(r, "longrepr", ""))]
    if skipped:
        terminalreporter.write_line(
            f"PostgreSQL half of the history tests: {len(skipped)} skipped ({NO_SERVER}; "
            "`make test-pg` starts a throw-away server)", yellow=True)
    elif os.environ.get("EPEC_TEST_POSTGRES"):
        terminalreporter.write_line("history tests ran on SQLite and on PostgreSQL "
                                    "(EPEC_TEST_POSTGRES)")
