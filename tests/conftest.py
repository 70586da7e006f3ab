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
