"""The malformed-input corpus (tests/corpus, issue 8), product by product.

Every case whose stage is ``read`` must be rejected by the reader with one line naming the
file and the reason. Whole-batch behaviour (exit codes, the batch going on, no partial files)
is tested on the same corpus in tests/e2e/test_hardening.py.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from epec_ground.downlink.scan import scan_downlink

CASES_DIR = Path(__file__).resolve().parent / "corpus" / "cases"
CASES = sorted(p.name for p in CASES_DIR.iterdir() if (p / "expect.yaml").is_file())


def test_corpus_is_large_enough():
    assert len(CASES) >= 40


def test_corpus_matches_its_generator(tmp_path):
    from tests.corpus.make_corpus import generate

    manifest = generate(tmp_path / "cases")
    assert sorted(m["case"] for m in manifest) == CASES
    for item in manifest:
        committed = yaml.safe_load((CASES_DIR / item["case"] / "expect.yaml").read_text())
        assert committed == item


@pytest.mark.parametrize("name", CASES)
def test_read_stage_cases_are_named_in_one_line(name):
    expect = yaml.safe_load((CASES_DIR / name / "expect.yaml").read_text())
    products, problems = scan_downlink(CASES_DIR / name)
    named = {Path(p.path).name: p.reason for p in problems}
    if expect["stage"] != "read":
        assert expect["file"] not in named, named
        return
    assert expect["file"] in named, f"{name}: {expect['file']} was not rejected"
    reason = named[expect["file"]]
    assert expect["reason"] in reason, f"{name}: {reason!r}"
    assert "\n" not in reason and "Traceback" not in reason
    assert not (CASES_DIR / name / "corpus-pwned").exists()
