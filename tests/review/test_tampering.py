"""Uplink and approval files edited after ``epec-correct`` wrote them (SPEC §5, issue 8).

An attacker (or a slip of an editor) changes one byte anywhere in an uplink: a key, a value,
the digest, a space, a newline. Every such edit must be caught by the review: the digest
check fails and the verdict is "do not uplink" (exit 1 from ``epec-review``). The edits are
seeded and stratified over the kinds of byte so every kind is hit many times; most run
in-process through :func:`epec_ground.review.review_uplink`, a few through the console
script. Beyond single bytes: edited approval files, an uplink renamed to another target's
file name, and joints edited by an attacker who then recomputed the digest (caught by the
IK-consistency check, which re-derives the command from the arm model).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import yaml

from epec_ground.base.errors import EpecError, InputError, TamperError
from epec_ground.history import History
from epec_ground.review import approve, review_uplink
from epec_ground.uplink import (
    approval_bytes,
    read_approval,
    read_uplink,
    uplink_filename,
    write_uplink,
)
from tests.e2e.test_hardening import (
    EPEC_REVIEW,
    Run,
    assert_no_traceback,
    correct_in_process,
    quiet_env,
    render_mission,
)
from tests.historydb import (
    admin_uri,
    copy_history,
    drop_postgres_history,
    new_postgres_history,
)

MUTATION_SEED = 20261212
MUTATIONS_PER_KIND = 100
KINDS = ("key", "value", "digest", "whitespace", "newline")


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def sol_uplinks(request, tmp_path_factory):
    """Sol 100 corrected once, on each backend (issue 25): (uplink paths by target, history
    location, out dir). On SQLite the session's (tests/conftest.py ``sol_100_corrected``,
    shared with the review tests)."""
    if request.param == "sqlite":
        paths, history, out, _downlink = request.getfixturevalue("sol_100_corrected")
        return paths, history, out
    mission = render_mission(tmp_path_factory.getbasetemp())
    work = tmp_path_factory.mktemp("tampering")
    out = work / "out"
    admin_uri()                         # skipped, saying why, without a server
    history = new_postgres_history("tampering")
    request.addfinalizer(lambda: drop_postgres_history(history))
    run = correct_in_process(mission.copy(100, work / "downlink"), "--out", out,
                             "--history", history)
    assert run.code == 0, run.stderr
    paths = {read_uplink(p).target_id: p for p in sorted((out / "uplink").glob("*.yaml"))}
    assert sorted(paths) == ["T1", "T2"]
    return paths, history, out


_KEY_RE = re.compile(rb"[A-Za-z_][A-Za-z0-9_]*(?=: )")


def byte_kinds(data: bytes) -> dict[str, list[int]]:
    """Positions of each kind of byte: the digest trailer line (with its newline), other
    newlines, spaces, keys (a name followed by ``": "``, in blocks and flow mappings), and
    everything else (values and punctuation)."""
    trailer = data.rindex(b'digest: "sha256:')
    keys = {m.start() + i for m in _KEY_RE.finditer(data[:trailer])
            for i in range(m.end() - m.start())}
    kinds: dict[str, list[int]] = {k: [] for k in KINDS}
    for pos, byte in enumerate(data):
        if pos >= trailer:
            kinds["digest"].append(pos)
        elif byte == 0x0A:
            kinds["newline"].append(pos)
        elif byte == 0x20:
            kinds["whitespace"].append(pos)
        elif pos in keys:
            kinds["key"].append(pos)
        else:
            kinds["value"].append(pos)
    return kinds


_DIGITS, _HEX = b"0123456789", b"0123456789abcdef"
_LETTERS = b"abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ"


def replacement(original: int, rng: np.random.Generator) -> int:
    """Half the time any other byte, half the time a look-alike (digit for digit, hex for
    hex, letter for letter, tab or newline for a space): the edits a parser accepts."""
    if rng.random() < 0.5:
        pool = bytes(range(256))
    elif original in _DIGITS:
        pool = _DIGITS
    elif original in _HEX:
        pool = _HEX
    elif original in _LETTERS:
        pool = _LETTERS
    else:
        pool = b" \t\n\r#-.:,[]{}\"'"
    while True:
        new = pool[int(rng.integers(len(pool)))]
        if new != original:
            return new


def mutations(data: bytes, rng: np.random.Generator):
    """``MUTATIONS_PER_KIND`` single-byte replacements per kind: (kind, position, bytes)."""
    kinds = byte_kinds(data)
    for kind in KINDS:
        positions = rng.choice(kinds[kind], size=MUTATIONS_PER_KIND,
                               replace=len(kinds[kind]) < MUTATIONS_PER_KIND)
        for pos in positions:
            pos = int(pos)
            edited = bytearray(data)
            edited[pos] = replacement(data[pos], rng)
            yield kind, pos, bytes(edited)


def review_outcome(path: Path) -> str:
    """How the review classifies a file: "tampering" (the digest check failed),
    "schema" (refused as not a readable uplink), or "passed"."""
    try:
        result = review_uplink(path)
    except InputError as exc:
        assert "\n" not in str(exc)
        return "schema"
    if result.passed:
        return "passed"
    digest = next(c for c in result.checks if c.name == "digest")
    assert not digest.passed
    assert "edited" in digest.detail, digest.detail
    return "tampering"


def test_kinds_cover_the_whole_file(sol_uplinks):
    paths, _, _ = sol_uplinks
    data = paths["T1"].read_bytes()
    kinds = byte_kinds(data)
    assert sorted(p for k in KINDS for p in kinds[k]) == list(range(len(data)))
    assert all(len(kinds[k]) >= 20 for k in KINDS), {k: len(v) for k, v in kinds.items()}


def test_the_unedited_uplinks_pass_their_review(sol_uplinks):
    """On each backend: what the byte edits below start from is GO against its history."""
    paths, history_path, _ = sol_uplinks
    with History.open(history_path, read_only=True) as history:
        for target_id, path in sorted(paths.items()):
            assert review_uplink(path, history=history).passed, target_id


@pytest.mark.slow
@pytest.mark.parametrize("targets", [("T1",), pytest.param(("T1", "T2"), marks=pytest.mark.stress)],
                         ids=["T1", "T1+T2"])
def test_every_single_byte_edit_of_an_uplink_is_caught(targets, sol_100_corrected, tmp_path):
    """The edited file is reviewed without a history (:func:`review_outcome`: the digest
    check reads the file alone), so the edits run once, on the SQLite run's uplinks; that
    they pass unedited on each backend is the test above. ``make test`` edits T1's file
    (500 edits); ``make test-stress`` T2's as well, with the same seed."""
    paths, history_path, _, _ = sol_100_corrected
    paths = {t: paths[t] for t in targets}
    with History.open(history_path, read_only=True) as history:
        assert review_uplink(paths["T1"], history=history).passed   # the unedited file passes
    rng = np.random.default_rng(MUTATION_SEED)
    outcomes: Counter = Counter()
    escaped = []
    for target_id, path in sorted(paths.items()):
        data = path.read_bytes()
        for kind, pos, edited in mutations(data, rng):
            candidate = tmp_path / path.name
            candidate.write_bytes(edited)
            outcome = review_outcome(candidate)
            outcomes[(kind, outcome)] += 1
            if outcome == "passed":
                escaped.append((target_id, kind, pos, data[pos:pos + 1], edited[pos:pos + 1]))
    assert not escaped, escaped
    total = sum(outcomes.values())
    assert total == len(targets) * len(KINDS) * MUTATIONS_PER_KIND >= 500
    # Single-byte edits of an uplink are named as tampering, not as unreadable files.
    assert all(outcome == "tampering" for (_, outcome) in outcomes), outcomes


def test_single_byte_edits_through_the_console_script(sol_uplinks, tmp_path):
    """One edit of each kind, the five files given to one ``epec-review`` process (one
    review per UPLINK in its JSON list, the exit status the worst of them)."""
    paths, history, _ = sol_uplinks
    data = paths["T1"].read_bytes()
    rng = np.random.default_rng(MUTATION_SEED + 1)
    kinds = byte_kinds(data)
    candidates = []
    for kind in KINDS:
        pos = int(rng.choice(kinds[kind]))
        edited = bytearray(data)
        edited[pos] = replacement(data[pos], rng)
        candidate = tmp_path / kind / paths["T1"].name
        candidate.parent.mkdir()
        candidate.write_bytes(bytes(edited))
        candidates.append(candidate)
    proc = subprocess.run([str(EPEC_REVIEW), *map(str, candidates), "--history", str(history),
                           "--json"], capture_output=True, text=True, env=quiet_env(),
                          timeout=120)
    run = Run(proc.returncode, proc.stdout, proc.stderr)
    assert_no_traceback(run)
    assert run.code == 1, run.stderr
    reviews = json.loads(run.stdout)
    assert len(reviews) == len(KINDS)
    for kind, candidate, review in zip(KINDS, candidates, reviews):
        assert review["uplink"] == str(candidate), (kind, review["uplink"])
        assert review["digest_intact"] is False and "digest" in review["failed"], kind


def test_a_file_that_is_not_an_uplink_is_bad_usage(tmp_path):
    junk = tmp_path / "MER1_sol0100_T1.yaml"
    junk.write_bytes(np.random.default_rng(4).bytes(600))
    proc = subprocess.run([str(EPEC_REVIEW), str(junk), "--history", str(tmp_path / "h")],
                          capture_output=True, text=True, env=quiet_env(), timeout=120)
    run = Run(proc.returncode, proc.stdout, proc.stderr)
    assert_no_traceback(run)
    assert run.code == 2 and str(junk) in run.stderr and len(run.stderr.splitlines()) == 1


# --- approvals -------------------------------------------------------------------------------


def test_every_single_byte_edit_of_an_approval_is_caught(sol_uplinks, tmp_path):
    paths, history_path, _ = sol_uplinks
    uplink = tmp_path / paths["T1"].name
    shutil.copy2(paths["T1"], uplink)
    with History.open(copy_history(history_path, tmp_path / "history.sqlite")) as history:
        approval = approve(review_uplink(uplink, history=history), "A. Reviewer", history,
                           approved_utc="2026-12-12T12:00:00Z")
        recorded = history.approvals(approval.digest)
    assert [(a.reviewer, a.approved_utc) for a in recorded] == [("A. Reviewer",
                                                                 "2026-12-12T12:00:00Z")]
    good = approval.path.read_bytes()
    assert read_approval(approval.path).uplink_digest == read_uplink(uplink).digest
    rng = np.random.default_rng(MUTATION_SEED + 2)
    caught = Counter()
    for pos in range(len(good)):              # every position of the file, once
        edited = bytearray(good)
        edited[pos] = replacement(good[pos], rng)
        approval.path.write_bytes(bytes(edited))
        with pytest.raises((TamperError, InputError)) as info:
            read_approval(approval.path)
        caught[type(info.value).__name__] += 1
    assert caught["TamperError"] == len(good), caught


def test_an_approval_forged_with_a_fresh_digest_disagrees_with_the_history(sol_uplinks,
                                                                          tmp_path):
    """The approval file's digest only proves it is whole; who approved what is the
    history's record. A forged approval (another reviewer, or T1's approval copied beside
    T2's uplink) reads cleanly but is not in the history for that uplink's digest."""
    paths, history_path, _ = sol_uplinks
    t1, t2 = (tmp_path / paths[t].name for t in ("T1", "T2"))
    shutil.copy2(paths["T1"], t1)
    shutil.copy2(paths["T2"], t2)
    with History.open(copy_history(history_path, tmp_path / "history.sqlite")) as history:
        approve(review_uplink(t1, history=history), "A. Reviewer", history,
                approved_utc="2026-12-12T12:00:00Z")
        forged = t1.with_name(t1.name + ".approval.yaml")
        forged.write_bytes(approval_bytes(uplink_path=t1, uplink=read_uplink(t1),
                                          reviewer="Mallory", approved_utc="2026-12-12T13:00:00Z"))
        claim = read_approval(forged)
        assert claim.reviewer not in {a.reviewer for a in history.approvals(claim.uplink_digest)}
        beside_t2 = t2.with_name(t2.name + ".approval.yaml")
        shutil.copy2(t1.with_name(t1.name + ".approval.yaml"), beside_t2)
        moved = read_approval(beside_t2)
        assert moved.uplink_digest != read_uplink(t2).digest
        assert moved.uplink != t2.name
        assert history.approvals(read_uplink(t2).digest) == []


# --- whole-file attacks ----------------------------------------------------------------------


def test_an_uplink_renamed_to_another_targets_file_is_caught(sol_uplinks, tmp_path):
    paths, history_path, _ = sol_uplinks
    renamed = tmp_path / uplink_filename("MER1", 100, "T2")
    shutil.copy2(paths["T1"], renamed)
    with History.open(history_path, read_only=True) as history:
        result = review_uplink(renamed, history=history)
    assert not result.passed
    failed = {c.name: c for c in result.failed}
    assert set(failed) == {"file_name"}, failed
    assert "T1" in failed["file_name"].detail and renamed.name in failed["file_name"].detail


def test_joints_edited_with_a_recomputed_digest_fail_ik_consistency(sol_uplinks, tmp_path):
    """The attacker edits a joint angle and rewrites the file with a valid digest (the
    digest is not a signature): the review re-derives the pose from the arm model."""
    paths, history_path, _ = sol_uplinks
    doc = yaml.safe_load(paths["T1"].read_text())
    for joint, delta_rad in ((0, 0.002), (2, -0.01), (4, 0.05)):
        edited = json.loads(json.dumps(doc))
        edited["command"]["joints_rad"][joint] += delta_rad
        forged = tmp_path / f"j{joint}" / paths["T1"].name
        write_uplink(forged, edited)
        read_uplink(forged)                    # the digest is intact...
        with History.open(history_path) as history:
            result = review_uplink(forged, history=history)
        failed = {c.name for c in result.failed}
        assert "ik_consistency" in failed, (joint, failed)    # ...the command is not
        assert result.digest_intact


def test_command_point_moved_with_a_recomputed_digest_is_caught(sol_uplinks, tmp_path):
    """Moving the commanded point (and the joints to match it) breaks
    ``position = designated + correction``; moving the correction too breaks IK."""
    paths, _, _ = sol_uplinks
    doc = yaml.safe_load(paths["T1"].read_text())
    edited = json.loads(json.dumps(doc))
    edited["command"]["position_m"][2] += 0.01
    forged = tmp_path / paths["T1"].name
    write_uplink(forged, edited)
    failed = {c.name for c in review_uplink(forged).failed}
    assert {"command_point", "ik_consistency"} <= failed, failed


def test_review_errors_are_epec_errors_only(sol_uplinks, tmp_path):
    """Attacks on the file itself: an empty or 3 MB file and a folder are refused as not an
    uplink (one line, exit 2 from the CLI); a truncated uplink is named as tampering."""
    paths, _, _ = sol_uplinks
    data = paths["T1"].read_bytes()
    cases = {"empty": (b"", "schema"), "huge": (data + b"#" * (3 << 20), "schema"),
             "truncated": (data[: len(data) // 2], "tampering")}
    for name, (content, expected) in cases.items():
        path = tmp_path / name / paths["T1"].name
        path.parent.mkdir()
        path.write_bytes(content)
        try:
            outcome = review_outcome(path)
        except EpecError as exc:        # pragma: no cover - would be a classification bug
            pytest.fail(f"{name}: {exc}")
        assert outcome == expected, name
    folder = tmp_path / "folder.yaml"
    folder.mkdir()
    with pytest.raises(InputError):
        review_uplink(folder)
