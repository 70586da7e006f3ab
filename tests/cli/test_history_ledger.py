"""The command ledger end to end (SPEC §5, §9; issue 25 items 2-6): ``epec-correct`` issues
commands, reruns supersede them, ``epec-review`` approves under the mission's limits and
finds inputs by content, ``epec-history`` lists, shows and moves them."""

from __future__ import annotations

import json
import shutil

import pytest
import yaml
from click.testing import CliRunner

from epec_ground.cli.correct import main as correct_main
from epec_ground.cli.history import main as history_main
from epec_ground.cli.review import main as review_main
from epec_ground.history import History
from epec_ground.uplink import approval_path_for, read_approval, read_uplink
from tests.e2e.synthetic import (
    PairSpec,
    nearby_targets,
    write_pair,
    write_sol_of_targets,
    write_targets,
)

OFFSET_M = (0.004, -0.003, 0.002)


@pytest.fixture(scope="module")
def sol_template(tmp_path_factory):
    """A sol of two pairs, each imaging the arm at one of two targets."""
    return write_sol_of_targets(tmp_path_factory.mktemp("ledger") / "sol0698", 2, OFFSET_M)


@pytest.fixture()
def sol(tmp_path, sol_template):
    folder = tmp_path / "downlink" / "sol0698"
    shutil.copytree(sol_template, folder)
    return folder


def invoke(main, *args, env=None):
    result = CliRunner().invoke(main, [str(a) for a in args], env=env)
    assert "Traceback" not in result.output + (result.stderr or ""), result.output
    return result


def correct(sol, out, history, operator, *extra):
    result = invoke(correct_main, sol, "--out", out, "--history", history, "--new-history",
                    "--operator", operator, *extra)
    assert result.exit_code == 0, result.stderr
    return result


def approve(uplink, history, reviewer="bob"):
    result = invoke(review_main, uplink, "--history", history, "--approve", "--reviewer",
                    reviewer)
    assert result.exit_code == 0, result.output
    return result


def corrected_by_alice(sol, out, history):
    """Sol 698 corrected by alice into ``out``: the uplink files of T1 and T2."""
    correct(sol, out, history, "alice")
    return out / "uplink" / "MER1_sol0698_T1.yaml", out / "uplink" / "MER1_sol0698_T2.yaml"


def approved_t1(sol, out, history):
    """Sol 698 corrected by alice into ``out``, its T1 approved by bob: (T1's file, digest)."""
    t1, _t2 = corrected_by_alice(sol, out, history)
    approve(t1, history)
    return t1, read_uplink(t1).digest


def log(history, *extra) -> list[dict]:
    result = invoke(history_main, "log", "--history", history, "--json", *extra)
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def current_per_target(commands) -> dict[tuple, list[str]]:
    current: dict[tuple, list[str]] = {}
    for c in commands:
        if c["state"] not in ("superseded", "revoked"):
            current.setdefault((c["vehicle"], c["sol"], c["target_id"]), []).append(c["digest"])
    return current


def test_a_rerun_supersedes_the_commands_and_voids_their_approvals(sol, tmp_path, history_uri):
    out, history = tmp_path / "out", history_uri
    correct(sol, out, history, "alice")
    t1 = out / "uplink" / "MER1_sol0698_T1.yaml"
    first = read_uplink(t1).digest
    approved = invoke(review_main, t1, "--history", history, "--approve", "--reviewer", "bob")
    assert approved.exit_code == 0, approved.output
    assert approval_path_for(t1).exists()
    (entry,) = [c for c in log(history) if c["digest"] == first]
    assert entry["state"] == "approved" and entry["approved_by"] == ["bob"]
    assert entry["prepared_by"] == "alice" and entry["uplink_path"] == str(t1.resolve())

    rerun = correct(sol, out, history, "carol")            # a second operator: new digests
    second = read_uplink(t1).digest
    assert second != first
    assert (f"MER1 sol 698 target T1: command {first[:19]}… (approved) superseded by "
            f"{second[:19]}…; approval voided: bob") in rerun.stderr
    assert "target T2: command" in rerun.stderr and "superseded by" in rerun.stderr
    assert not approval_path_for(t1).exists()              # no orphan export beside it
    commands = log(history)
    assert len(commands) == 4
    old = next(c for c in commands if c["digest"] == first)
    assert old["state"] == "superseded" and old["superseded_by"] == second
    assert old["approved_by"] == []                        # voided
    assert all(len(v) == 1 for v in current_per_target(commands).values())
    assert len(current_per_target(commands)) == 2

    again = correct(sol, out, history, "carol")            # identical inputs: idempotent
    assert "superseded" not in again.stderr
    assert read_uplink(t1).digest == second and len(log(history)) == 4
    verify = invoke(history_main, "verify", "--history", history)
    assert verify.exit_code == 0, verify.output

    shown = invoke(history_main, "show", "--digest", first, "--history", history, "--json")
    assert shown.exit_code == 0
    events = json.loads(shown.stdout)["events"]
    assert [e["event"] for e in events] == ["prepared", "approved", "superseded"]
    assert events[1]["by"] == "bob" and second in events[2]["detail"]
    assert set(events[0]) == {"utc", "event", "by", "detail"}


def test_the_state_machine_refuses_illegal_transitions(sol, tmp_path, history_uri):
    out, history = tmp_path / "out", history_uri
    t1, t2 = corrected_by_alice(sol, out, history)
    digest = read_uplink(t1).digest

    early = invoke(history_main, "mark-uplinked", t1, "--by", "ops", "--history", history)
    assert early.exit_code == 1
    assert early.stderr.startswith(f"epec-history mark-uplinked: refused: {t1}: ")
    assert f"command {digest} is prepared" in early.stderr
    assert "only an approved command can be marked uplinked" in early.stderr
    approve(t1, history)
    sent = invoke(history_main, "mark-uplinked", t1, "--by", "ops", "--history", history)
    assert sent.exit_code == 0, sent.output
    late = invoke(review_main, t1, "--history", history, "--approve", "--reviewer", "dave")
    assert late.exit_code == 1 and "is uplinked" in late.output
    assert invoke(history_main, "revoke", t1, "--reason", "arm fault", "--by", "ops",
                  "--history", history).exit_code == 0
    twice = invoke(history_main, "revoke", t1, "--reason", "again", "--by", "ops",
                   "--history", history)
    assert twice.exit_code == 1 and "is revoked" in twice.stderr
    assert twice.stderr.startswith(f"epec-history revoke: refused: {t1}: ")
    (entry,) = log(history, "--state", "revoked")
    assert entry["digest"] == digest

    kept = tmp_path / "old_T2.yaml"
    shutil.copy(t2, kept)                                   # the file of the superseded one
    correct(sol, out, history, "carol")
    successor = read_uplink(t2).digest
    refused = invoke(history_main, "mark-uplinked", kept, "--by", "ops", "--history", history)
    assert refused.exit_code == 1
    assert "is superseded" in refused.stderr and successor in refused.stderr
    review = invoke(review_main, kept, "--history", history, "--approve", "--reviewer", "bob")
    assert review.exit_code == 1
    assert "superseded" in review.output and "APPROVAL REFUSED" in review.output
    # T1 was revoked, T2 superseded: the rerun issued a current command for each
    assert all(len(v) == 1 for v in current_per_target(log(history)).values())
    missing = invoke(history_main, "show", "--digest", "sha256:" + "0" * 64,
                     "--history", history)
    assert missing.exit_code == 1
    assert invoke(history_main, "show", "--history", history).exit_code == 2
    assert invoke(history_main, "log", "--history", history, "--state", "lost").exit_code == 2
    assert invoke(history_main, "verify", "--history", history).exit_code == 0


def test_review_from_another_folder_with_the_archive_moved(sol, tmp_path, monkeypatch, history_uri):
    out, history = tmp_path / "out", history_uri
    correct(sol, out, history, "alice")
    archive = tmp_path / "mounted" / "archive"
    archive.parent.mkdir()
    shutil.move(str(sol.parent), str(archive))             # the downlink is elsewhere now
    elsewhere = tmp_path / "reviewer"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    monkeypatch.delenv("EPEC_ARCHIVE", raising=False)
    t1 = out / "uplink" / "MER1_sol0698_T1.yaml"

    lost = invoke(review_main, t1, "--history", history, "--json")
    assert lost.exit_code == 1
    (item,) = json.loads(lost.stdout)
    reasons = {c["name"]: c["detail"] for c in item["checks"] if c["passed"] is False}
    assert "not found: looked" in reasons["designated_point"]
    assert "targets.yaml" in reasons["designated_point"]
    assert str(sol) in reasons["designated_point"]          # where it was looked for

    found = invoke(review_main, t1, "--history", history, "--downlink-root", archive, "--json")
    assert found.exit_code == 0, found.stdout
    mistyped = invoke(review_main, t1, "--history", history, "--downlink-root",
                      tmp_path / "archiv")                  # bad usage, not a silent miss
    assert mistyped.exit_code == 2 and "archiv" in mistyped.output
    assert "does not exist" in mistyped.output
    monkeypatch.setenv("EPEC_ARCHIVE", f"{tmp_path / 'nothing'}:{archive}")
    assert invoke(review_main, t1, "--history", history).exit_code == 0


def test_a_loosened_config_is_refused_for_approve_and_a_tightened_one_recorded(
        sol, tmp_path, history_uri):
    out, history = tmp_path / "out", history_uri
    correct(sol, out, history, "alice")                    # records the mission's config
    t1 = out / "uplink" / "MER1_sol0698_T1.yaml"
    loose = tmp_path / "loose.yaml"
    loose.write_text(yaml.safe_dump({"checks": {"max_ray_gap_m": 0.02}}))
    refused = invoke(review_main, t1, "--history", history, "--config", loose,
                     "--approve", "--reviewer", "bob")
    assert refused.exit_code == 2
    assert "loosens the mission's limit checks.max_ray_gap_m" in refused.stderr
    assert not approval_path_for(t1).exists()
    looked = invoke(review_main, t1, "--history", history, "--config", loose)
    assert "judged under the mission's value" in looked.output

    tight = tmp_path / "tight.yaml"
    tight.write_text(yaml.safe_dump({"checks": {"max_correction_m": 0.02}}))
    ok = invoke(review_main, t1, "--history", history, "--config", tight, "--approve",
                "--reviewer", "bob", "--json")
    assert ok.exit_code == 0, ok.stdout
    (item,) = json.loads(ok.stdout)
    assert item["config_sha256"] != item["mission_config_sha256"]
    shown = json.loads(invoke(history_main, "show", t1, "--history", history,
                              "--json").stdout)
    approved = next(e for e in shown["events"] if e["event"] == "approved")
    assert item["config_sha256"] in approved["detail"]

    # epec-correct under a loosening --config: judged under the mission's value, said so
    rerun = invoke(correct_main, sol, "--out", out, "--history", history, "--config", loose,
                   "--operator", "alice")
    assert "loosens checks.max_ray_gap_m (mission 0.003, given 0.02)" in rerun.stderr
    made_with = read_uplink(t1).provenance.config_sha256
    with History.open(history) as h:
        used = json.loads(h.recorded_config(made_with))
    assert used["checks"]["max_ray_gap_m"] == 0.003        # the mission's, not the loose one
    # the mission's limits can be changed on purpose
    assert invoke(history_main, "config", "--set", loose, "--by", "lead",
                  "--history", history).exit_code == 0
    shown = invoke(history_main, "config", "--show", "--history", history)
    assert "max_ray_gap_m: 0.02" in shown.stdout and "by lead" in shown.stdout
    # the loose configuration is the mission's now: not refused as loosening it; the command
    # is approved already (bob), and only a prepared command can be approved (SPEC §5)
    again = invoke(review_main, t1, "--history", history, "--config", loose, "--approve",
                   "--reviewer", "dave")
    assert again.exit_code == 1 and "loosens" not in again.stderr + again.output
    assert "is approved: only a prepared command can be approved" in again.output
    assert invoke(review_main, t1, "--history", history, "--config", loose).exit_code == 0
    assert invoke(history_main, "verify", "--history", history).exit_code == 0


def test_batch_review_skips_approval_files_and_ends_with_one_table(sol, tmp_path, history_uri):
    out, history = tmp_path / "out", history_uri
    correct(sol, out, history, "alice")
    folder = out / "uplink"
    assert invoke(review_main, folder / "MER1_sol0698_T1.yaml", "--history", history,
                  "--approve", "--reviewer", "bob").exit_code == 0
    t2 = folder / "MER1_sol0698_T2.yaml"
    t2.write_text(t2.read_text().replace("tool: MB", "tool: MB "))   # one edited byte... or so
    files = sorted(folder.glob("*.yaml"))
    assert any(f.name.endswith(".approval.yaml") for f in files)
    result = invoke(review_main, *files, "--history", history)
    assert result.exit_code == 1                            # the worst of them
    table = result.output[result.output.index("Review of 2 uplink files"):]
    lines = [line for line in table.splitlines() if "MER1 sol 698" in line]
    assert len(lines) == 2
    t1_line = next(line for line in lines if " T1 " in line)
    t2_line = next(line for line in lines if " T2 " in line)
    assert "approved" in t1_line and "GO" in t1_line
    assert "DO NOT UPLINK" in t2_line and "digest" in t2_line
    assert "1 GO, 1 not" in table
    only = invoke(review_main, approval_path_for(folder / "MER1_sol0698_T1.yaml"),
                  "--history", history)
    assert only.exit_code == 2 and "only approval files given" in only.output


def test_a_verification_sol_marks_the_command_executed_and_verified(sol, tmp_path, history_uri):
    out, history = tmp_path / "out", history_uri
    correct(sol, out, history, "alice")
    t1 = read_uplink(out / "uplink" / "MER1_sol0698_T1.yaml")
    later = _later_sol_of_t1(sol, tmp_path, t1.command.joints_rad)
    result = invoke(correct_main, later, "--out", tmp_path / "out701", "--history", history,
                    "--operator", "alice")
    assert result.exit_code == 0, result.stderr
    (entry,) = [c for c in log(history, "--to-sol", 698) if c["digest"] == t1.digest]
    assert entry["state"] == "verified"
    assert 0 < entry["verified_error_m"] < 5e-4
    events = json.loads(invoke(history_main, "show", "--digest", t1.digest, "--history",
                               history, "--json").stdout)["events"]
    assert [e["event"] for e in events][-2:] == ["executed", "verified"]
    assert "sol 701" in events[-1]["detail"]
    # never approved nor marked uplinked, yet the rover ran it: the ledger says so
    assert (f"WARNING command {t1.digest[:19]}… (target T1) was imaged executed in sol 701 "
            "although it was prepared, never approved nor marked uplinked; now verified") \
        in result.stderr
    assert "never approved nor marked uplinked" in events[-2]["detail"]
    assert invoke(history_main, "verify", "--history", history).exit_code == 0
    text = invoke(history_main, "log", "--history", history, "--vehicle", "mer1")
    assert text.exit_code == 0 and "verified" in text.stdout
    assert "note" not in text.stderr
    mission = tmp_path / "mission.yaml"      # its chain entry is the mission's, no vehicle
    mission.write_text("checks:\n  max_correction_m: 0.02\n")
    assert invoke(history_main, "config", "--set", mission, "--by", "lead", "--history",
                  history).exit_code == 0
    typo = invoke(history_main, "log", "--history", history, "--vehicle", "MER3")
    assert typo.exit_code == 0 and "0 command(s)" in typo.stdout
    assert "records no sol of MER3 (it records MER1)" in typo.stderr


def test_log_filters_and_an_empty_history(tmp_path, history_uri):
    History.open(history_uri).close()
    assert log(history_uri) == []
    assert invoke(history_main, "log", "--history", tmp_path / "none.sqlite").exit_code == 2
    missing = invoke(history_main, "config", "--show", "--history", history_uri)
    assert missing.exit_code == 1
    assert invoke(history_main, "config", "--history", history_uri).exit_code == 2
    backwards = invoke(history_main, "log", "--history", history_uri, "--from-sol", "800",
                       "--to-sol", "700")
    assert backwards.exit_code == 2 and "--from-sol 800 is after --to-sol 700" in \
        backwards.output       # as epec-trend and epec-calibrate: not an empty list


def test_ledger_changes_refuse_a_history_that_fails_its_chain(sol, tmp_path, history_uri):
    """A command approved behind the chain's back (its row edited) is not marked uplinked,
    revoked or given a new mission configuration: the change's chain entry would seal the
    forged row, and ``verify`` would call the history intact (SPEC §9: a check failed)."""
    from tests.historydb import raw_connection

    out, history = tmp_path / "out", history_uri
    correct(sol, out, history, "alice")
    t2 = out / "uplink" / "MER1_sol0698_T2.yaml"
    conn = raw_connection(history)
    try:
        conn.execute("UPDATE commands SET state = 'approved' WHERE target_id = 'T2'")
        conn.execute("INSERT INTO approvals (digest, reviewer, approved_utc, approval_path) "
                     "VALUES (?, 'mallory', '2026-12-25T01:00:00Z', '/x')",
                     (read_uplink(t2).digest,))
    finally:
        conn.close()
    assert invoke(history_main, "verify", "--history", history).exit_code == 1
    exported = invoke(history_main, "export-approval", t2, "--history", history)
    assert exported.exit_code == 1 and "fails its hash chain" in exported.stderr
    assert not approval_path_for(t2).exists()               # nothing the rover would trust
    sent = invoke(history_main, "mark-uplinked", t2, "--by", "ops", "--history", history)
    assert sent.exit_code == 1 and "fails its hash chain" in sent.stderr, sent.output
    revoked = invoke(history_main, "revoke", t2, "--reason", "x", "--by", "ops",
                     "--history", history)
    assert revoked.exit_code == 1 and "fails its hash chain" in revoked.stderr
    mission = tmp_path / "mission.yaml"
    mission.write_text("checks:\n  max_correction_m: 0.02\n")
    configured = invoke(history_main, "config", "--set", mission, "--by", "lead",
                        "--history", history)
    assert configured.exit_code == 1 and "fails its hash chain" in configured.stderr
    assert invoke(history_main, "verify", "--history", history).exit_code == 1   # not sealed
    (entry,) = [c for c in log(history) if c["target_id"] == "T2"]
    assert entry["state"] == "approved" and entry["approved_by"] == ["mallory"]


def test_an_edited_uplink_file_is_not_marked_uplinked_or_shown(sol, tmp_path, history_uri):
    """The file that goes out is the one the digest seals: an edited copy (a joint changed,
    the trailer kept) is refused by ``mark-uplinked``, ``show`` and ``revoke`` (exit 1,
    naming it: its trailer may name another command than the one meant)."""
    out, history = tmp_path / "out", history_uri
    t1, digest = approved_t1(sol, out, history)
    edited = tmp_path / "MER1_sol0698_T1.yaml"
    text = t1.read_text()
    joints = next(line for line in text.splitlines() if "joints_rad" in line)
    first = joints.split("[")[1].split(",")[0].strip()
    edited.write_text(text.replace(joints, joints.replace(first, f"{float(first) + 0.5!r}", 1)))
    sent = invoke(history_main, "mark-uplinked", edited, "--by", "ops", "--history", history)
    assert sent.exit_code == 1 and str(edited) in sent.stderr and "refused" in sent.stderr
    shown = invoke(history_main, "show", edited, "--history", history, "--json")
    assert shown.exit_code == 1 and "error" in json.loads(shown.stdout)
    (entry,) = [c for c in log(history) if c["digest"] == digest]
    assert entry["state"] == "approved"                     # nothing was marked
    refused = invoke(history_main, "revoke", edited, "--reason", "tampered copy found",
                     "--by", "ops", "--history", history)
    assert refused.exit_code == 1 and str(edited) in refused.stderr
    (entry,) = [c for c in log(history) if c["digest"] == digest]
    assert entry["state"] == "approved"
    assert invoke(history_main, "revoke", t1, "--reason", "tampered copy found", "--by", "ops",
                  "--history", history).exit_code == 0      # from the intact file
    (entry,) = [c for c in log(history) if c["digest"] == digest]
    assert entry["state"] == "revoked"
    assert invoke(history_main, "verify", "--history", history).exit_code == 0


def test_a_superseded_command_is_never_go_in_a_review(sol, tmp_path, history_uri):
    """Its checks may all pass, but the ledger holds it superseded: the verdict is DO NOT
    UPLINK, not GO, and ``--json`` says it did not pass (README: never GO)."""
    out, history = tmp_path / "out", history_uri
    correct(sol, out, history, "alice")
    t1 = out / "uplink" / "MER1_sol0698_T1.yaml"
    kept = tmp_path / "old_T1.yaml"
    shutil.copy(t1, kept)
    correct(sol, out, history, "carol")
    review = invoke(review_main, kept, "--history", history)
    assert review.exit_code == 1
    assert "GO —" not in review.output and "DO NOT UPLINK" in review.output
    assert "not current" in review.output and "superseded" in review.output
    (out_json,) = json.loads(invoke(review_main, kept, "--history", history, "--json").stdout)
    assert out_json["state"] == "superseded"
    assert out_json["passed"] is False and out_json["go"] is False
    (current,) = json.loads(invoke(review_main, t1, "--history", history, "--json").stdout)
    assert current["passed"] is True and current["go"] is True


def test_a_what_if_rerun_leaves_another_folders_approval_export(sol, tmp_path):
    """A rerun on a copy of the mission's history (a what-if, into its own --out) supersedes
    the copy's commands, but the real run's approval export is not its to delete: left, and
    named; a rerun into the same folder still removes its own (SPEC §5)."""
    out, history = tmp_path / "real", tmp_path / "real.sqlite"
    correct(sol, out, history, "alice")
    t1 = out / "uplink" / "MER1_sol0698_T1.yaml"
    approve(t1, history)
    whatif = tmp_path / "whatif.sqlite"
    shutil.copy(history, whatif)
    rerun = correct(sol, tmp_path / "whatif-out", whatif, "carol")
    assert approval_path_for(t1).exists()
    assert f"left {approval_path_for(t1)}" in rerun.stderr and "outside" in rerun.stderr
    (entry,) = [c for c in log(history) if c["target_id"] == "T1"]
    assert entry["state"] == "approved"                      # the real mission: untouched
    correct(sol, out, history, "carol")
    assert not approval_path_for(t1).exists()


def _as_lab_products(sol, folder):
    """The sol's PDS3 products as 16-bit PNGs with YAML sidecars (SPEC §3 lab products)."""
    import cv2
    import numpy as np

    from epec_ground.downlink.pds3 import read_pds3

    folder.mkdir(parents=True)
    for image in sorted(sol.glob("*.IMG")):
        p = read_pds3(image)
        name = f"{p.product_id}.png"
        assert cv2.imwrite(str(folder / name), p.image_dn.astype(np.uint16))
        side = {"vehicle": p.vehicle, "instrument": p.instrument, "product_id": p.product_id,
                "sol": p.sol, "sclk": float(p.sclk_s),
                "motion_counter": [int(x) for x in p.motion_counter],
                "camera_model": p.camera_model.to_dict(),
                "joints_rad": [float(x) for x in p.joints_rad]}
        if p.gravity is not None:
            side["gravity"] = [float(x) for x in p.gravity]
        (folder / f"{name}.yaml").write_text(yaml.safe_dump(side, sort_keys=False))
    shutil.copy(sol / "targets.yaml", folder / "targets.yaml")
    return folder


def test_an_uplink_made_from_lab_products_is_found_and_reviewed(sol, tmp_path, history_uri):
    """A lab product's recorded digest is its image's and sidecar's bytes together: the
    review found no file with it (and re-derived only from .IMG inputs), so no uplink of lab
    products could pass; now found in place and, moved, under --downlink-root."""
    lab = _as_lab_products(sol, tmp_path / "lab" / "sol0698")
    out, history = tmp_path / "out", history_uri
    correct(lab, out, history, "alice")
    t1 = out / "uplink" / "MER1_sol0698_T1.yaml"
    assert any(i.path.endswith(".png") for i in read_uplink(t1).provenance.inputs)
    review = invoke(review_main, t1, "--history", history)
    assert review.exit_code == 0 and "GO" in review.output, review.output
    moved = tmp_path / "archive"
    shutil.move(tmp_path / "lab", moved)
    again = invoke(review_main, t1, "--history", history, "--downlink-root", moved)
    assert again.exit_code == 0, again.output
    side = next((moved / "sol0698").glob("*.png.yaml"))
    side.write_text(side.read_text().replace("sol: 698", "sol: 698\n# edited"))
    edited = invoke(review_main, t1, "--history", history, "--downlink-root", moved)
    assert edited.exit_code == 1 and "DO NOT UPLINK" in edited.output   # the sidecar counts


def _rerun(sol, out, history, operator, *extra):
    return invoke(correct_main, sol, "--out", out, "--history", history, "--operator",
                  operator, *extra)


def test_a_rerun_that_rejects_a_target_withdraws_its_earlier_command(sol, tmp_path,
                                                                     history_uri):
    out, history = tmp_path / "out", history_uri
    t1, first = approved_t1(sol, out, history)
    tight = tmp_path / "tight.yaml"
    tight.write_text("checks:\n  max_correction_m: 0.001\n")   # tightens: 1 mm
    rerun = _rerun(sol, out, history, "carol", "--config", tight)
    assert rerun.exit_code == 1, rerun.output                   # both targets rejected
    assert (f"MER1 sol 698 target T1: command {first[:19]}… (approved) withdrawn: this run "
            "issued no command for the target (no accepted observation (") in rerun.stderr
    assert "correction_magnitude 5.5" in rerun.stderr
    assert "approval voided: bob" in rerun.stderr
    assert not t1.exists() and not approval_path_for(t1).exists()
    commands = log(history)
    old = next(c for c in commands if c["digest"] == first)
    assert old["state"] == "superseded" and old["superseded_by"] is None
    assert old["approved_by"] == []
    assert current_per_target(commands) == {}                  # nothing left to approve
    events = json.loads(invoke(history_main, "show", "--digest", first, "--history",
                               history, "--json").stdout)["events"]
    assert events[-1]["event"] == "superseded" and "withdrawn" in events[-1]["detail"]
    assert events[-1]["by"] == "carol"
    assert invoke(history_main, "verify", "--history", history).exit_code == 0

    again = correct(sol, out, history, "alice")                 # the first judgement again
    assert f"command {first[:19]}… issued again" in again.stderr
    assert read_uplink(t1).digest == first
    assert all(len(v) == 1 for v in current_per_target(log(history)).values())


def test_a_rerun_never_replaces_a_command_that_left_the_ground(sol, tmp_path, history_uri):
    out, history = tmp_path / "out", history_uri
    t1, t2 = corrected_by_alice(sol, out, history)
    sent = read_uplink(t1).digest
    sent_bytes = t1.read_bytes()
    approve(t1, history)
    assert invoke(history_main, "mark-uplinked", t1, "--by", "ops", "--history",
                  history).exit_code == 0
    before_t2 = read_uplink(t2).digest

    rerun = _rerun(sol, out, history, "carol")                  # new digests for both
    assert rerun.exit_code == 1, rerun.output                   # T1 left without a new one
    assert (f"MER1 sol 698 target T1: command {sent[:19]}… is already uplinked and stays "
            "current; this run's command") in rerun.stderr
    assert t1.read_bytes() == sent_bytes                        # the file the rover holds
    assert read_uplink(t2).digest != before_t2                  # T2 (prepared) superseded
    commands = log(history)
    assert [c["digest"] for c in commands if c["target_id"] == "T1"] == [sent]
    (entry,) = [c for c in commands if c["digest"] == sent]
    assert entry["state"] == "uplinked"
    assert all(len(v) == 1 for v in current_per_target(commands).values())
    summary = json.loads((out / "summary.json").read_text())
    (target,) = [t for t in summary["targets"] if t["id"] == "T1"]
    assert target["uplink"] is None
    assert "already uplinked" in " ".join(target["reasons"])
    shown = invoke(history_main, "show", t1, "--history", history)
    assert shown.exit_code == 0, shown.output                   # the kept file still matches

    rejected = tmp_path / "tight.yaml"                          # rejected now: still kept
    rejected.write_text("checks:\n  max_correction_m: 0.001\n")
    tight = _rerun(sol, out, history, "carol", "--config", rejected)
    assert tight.exit_code == 1
    assert f"command {sent[:19]}… is already uplinked and stays current; this run issued " \
           "no command for the target" in tight.stderr
    assert t1.read_bytes() == sent_bytes
    assert next(c for c in log(history) if c["digest"] == sent)["state"] == "uplinked"
    assert invoke(history_main, "verify", "--history", history).exit_code == 0

    assert approval_path_for(t1).exists()
    revoked = invoke(history_main, "revoke", t1, "--reason", "arm fault", "--by", "ops",
                     "--history", history)
    assert revoked.exit_code == 0
    assert "removed" in revoked.stdout and not approval_path_for(t1).exists()
    after = _rerun(sol, out, history, "carol")                  # revoked: a new command
    assert after.exit_code == 0, after.output
    assert read_uplink(t1).digest != sent


def test_a_revoked_command_seen_executed_is_a_warning(sol, tmp_path, history_uri):
    out, history = tmp_path / "out", history_uri
    correct(sol, out, history, "alice")
    t1_path = out / "uplink" / "MER1_sol0698_T1.yaml"
    t1 = read_uplink(t1_path)
    assert invoke(history_main, "revoke", t1_path, "--reason", "arm fault", "--by", "ops",
                  "--history", history).exit_code == 0
    later = _later_sol_of_t1(sol, tmp_path, t1.command.joints_rad)
    result = invoke(correct_main, later, "--out", tmp_path / "out701", "--history", history,
                    "--operator", "alice")
    assert result.exit_code == 0, result.stderr
    assert (f"WARNING command {t1.digest[:19]}… (target T1) was imaged executed in sol 701 "
            "although it is revoked") in result.stderr
    (entry,) = [c for c in log(history, "--to-sol", 698) if c["digest"] == t1.digest]
    assert entry["state"] == "revoked" and entry["verified_error_m"] is not None


def _later_sol_of_t1(sol, tmp_path, joints):
    """A sol 701 folder designating T1 again, with a pair imaging the arm at ``joints``."""
    original = yaml.safe_load((sol / "targets.yaml").read_text())
    later = tmp_path / "downlink" / "sol0701"
    later.mkdir()
    write_pair(later, PairSpec(tuple(joints), OFFSET_M), index=0, sol=701)
    write_targets(later, [t for t in original["targets"] if t["id"] == "T1"])
    return later


def test_a_target_found_verified_withdraws_the_sols_earlier_command(sol, tmp_path,
                                                                    history_uri):
    out, history = tmp_path / "out", history_uri
    correct(sol, out, history, "alice")
    executed = read_uplink(out / "uplink" / "MER1_sol0698_T1.yaml")
    (_pos, _approach, fresh_joints) = nearby_targets(2)[0]
    later = _later_sol_of_t1(sol, tmp_path, fresh_joints)       # a fresh look at T1 only
    out701 = tmp_path / "out701"
    assert _rerun(later, out701, history, "alice").exit_code == 0
    fresh = out701 / "uplink" / "MER1_sol0701_T1.yaml"
    fresh_digest = read_uplink(fresh).digest
    approve(fresh, history)
    # the rest of the downlink arrives: the arm imaged at the executed sol 698 command
    write_pair(later, PairSpec(tuple(executed.command.joints_rad), OFFSET_M), index=1, sol=701)
    rerun = _rerun(later, out701, history, "carol")
    assert rerun.exit_code == 0, rerun.output
    summary = json.loads((out701 / "summary.json").read_text())
    assert [t["status"] for t in summary["targets"]] == ["verified"]
    entry = next(c for c in log(history) if c["digest"] == fresh_digest)
    assert entry["state"] == "superseded" and entry["superseded_by"] is None
    assert not fresh.exists() and not approval_path_for(fresh).exists()
    assert f"command {fresh_digest[:19]}… (approved) withdrawn" in rerun.stderr


def test_a_batch_out_of_sol_order_leaves_the_ledger_of_one_in_order(sol, tmp_path):
    scratch = tmp_path / "scratch"
    correct(sol, scratch, tmp_path / "scratch.sqlite", "alice")
    executed = read_uplink(scratch / "uplink" / "MER1_sol0698_T1.yaml")
    later = _later_sol_of_t1(sol, tmp_path, executed.command.joints_rad)
    ledgers = []
    for name, folders in (("reversed", (later, sol)), ("in_order", (sol, later))):
        history = tmp_path / f"{name}.sqlite"
        result = invoke(correct_main, *folders, "--out", tmp_path / name, "--history",
                        history, "--new-history", "--operator", "alice")
        assert result.exit_code == 0, result.output
        ledgers.append(sorted((c["sol"], c["target_id"], c["digest"]) for c in log(history)
                              if c["state"] not in ("superseded", "revoked")))
    assert ledgers[0] == ledgers[1]
    assert all(sol_number == 698 for sol_number, _t, _d in ledgers[0])


def test_a_target_no_longer_designated_is_withdrawn_and_an_uplinked_one_kept(
        sol, tmp_path, history_uri):
    out, history = tmp_path / "out", history_uri
    t1, t2 = corrected_by_alice(sol, out, history)
    sent, dropped = read_uplink(t1).digest, read_uplink(t2).digest
    for path in (t1, t2):
        approve(path, history)
    assert invoke(history_main, "mark-uplinked", t1, "--by", "ops", "--history",
                  history).exit_code == 0
    original = yaml.safe_load((sol / "targets.yaml").read_text())
    write_targets(sol, [t for t in original["targets"] if t["id"] == "T1"])
    monitor = invoke(correct_main, sol, "--out", out, "--history", history, "--operator",
                     "alice", "--monitor")                      # judges no target
    assert monitor.exit_code == 0, monitor.output
    assert "withdrawn" not in monitor.stderr and t2.exists()
    assert {c["digest"]: c["state"] for c in log(history)}[dropped] == "approved"
    monitor = invoke(correct_main, sol, "--out", out, "--history", history, "--operator",
                     "alice")                                   # T2 no longer designated
    assert monitor.exit_code == 1, monitor.output     # T1's new command (new targets) held
    states = {c["digest"]: c for c in log(history)}
    assert states[dropped]["state"] == "superseded" and states[dropped]["approved_by"] == []
    assert "not designated by this run's targets" in monitor.stderr
    assert not approval_path_for(t2).exists()
    assert states[sent]["state"] == "uplinked" and t1.exists()   # on board: kept
    assert invoke(history_main, "show", t1, "--history", history).exit_code == 0


def test_a_command_forgotten_unwritten_does_not_restore_one_a_later_run_withdrew(
        sol, tmp_path):
    import socket
    import sqlite3
    import subprocess

    from epec_ground.history import History

    history, a, b = tmp_path / "h.sqlite", tmp_path / "A", tmp_path / "B"
    correct(sol, a, history, "alice")
    first = read_uplink(a / "uplink" / "MER1_sol0698_T1.yaml").digest
    assert _rerun(sol, b, history, "dave").exit_code == 0       # supersedes it, in B
    interrupted = b / "uplink" / "MER1_sol0698_T1.yaml"
    pending = read_uplink(interrupted).digest
    writer = subprocess.Popen(["sleep", "60"])                  # B's run still writing...
    try:
        with sqlite3.connect(history) as conn:
            conn.execute("UPDATE uplinks SET state = 'pending', writer = ? WHERE digest = ?",
                         (f"{socket.gethostname()}:{writer.pid}", pending))
        interrupted.unlink()
        tight = tmp_path / "tight.yaml"
        tight.write_text("checks:\n  max_correction_m: 0.001\n")
        assert _rerun(sol, a, history, "carol", "--config", tight).exit_code == 1
    finally:
        writer.kill()                                           # ...and dies unwritten
        writer.wait()
    with History.open(history, create=False) as h:
        h.reconcile_pending("MER1")
    commands = {c["digest"]: c for c in log(history)}
    assert pending not in commands
    assert commands[first]["state"] == "superseded"             # still withdrawn
    assert current_per_target(log(history)) == {}
    assert invoke(history_main, "verify", "--history", history).exit_code == 0


def test_revoke_through_a_copy_removes_the_recorded_approval_export(sol, tmp_path,
                                                                    history_uri):
    out, history = tmp_path / "out", history_uri
    correct(sol, out, history, "alice")
    t1 = out / "uplink" / "MER1_sol0698_T1.yaml"
    approve(t1, history)
    copy = tmp_path / "staging" / t1.name
    copy.parent.mkdir()
    shutil.copy(t1, copy)
    revoked = invoke(history_main, "revoke", copy, "--reason", "arm fault", "--by", "ops",
                     "--history", history)
    assert revoked.exit_code == 0, revoked.output
    assert not approval_path_for(t1).exists()


def test_a_verification_credits_the_command_that_left_the_ground(sol, tmp_path,
                                                                 history_uri):
    """A rerun's commands have the joints of the ones they supersede: the verification pair
    imaged the one the ledger says left the ground, whatever the digests' order."""
    out, history = tmp_path / "out", history_uri
    correct(sol, out, history, "alice")
    paths = {t: out / "uplink" / f"MER1_sol0698_{t}.yaml" for t in ("T1", "T2")}
    first = {t: read_uplink(p).digest for t, p in paths.items()}
    correct(sol, out, history, "carol")                        # supersedes both
    sent = {t: read_uplink(p) for t, p in paths.items()}
    later = _later_sol_of_t1(sol, tmp_path, sent["T1"].command.joints_rad)
    write_pair(later, PairSpec(tuple(sent["T2"].command.joints_rad), OFFSET_M), index=1,
               sol=701)
    for path in paths.values():
        approve(path, history)
        assert invoke(history_main, "mark-uplinked", path, "--by", "ops", "--history",
                      history).exit_code == 0
    result = _rerun(later, tmp_path / "out701", history, "alice")
    assert result.exit_code == 0, result.output
    assert "WARNING" not in result.stderr
    commands = {c["digest"]: c for c in log(history)}
    for target in ("T1", "T2"):
        assert commands[sent[target].digest]["state"] == "verified"
        assert commands[first[target]]["state"] == "superseded"
        assert commands[first[target]]["verified_error_m"] is None


def test_a_command_issued_again_lists_no_void_approval(sol, tmp_path, history_uri):
    out, history = tmp_path / "out", history_uri
    t1, digest = approved_t1(sol, out, history)
    tight = tmp_path / "tight.yaml"
    tight.write_text("checks:\n  max_correction_m: 0.001\n")
    assert _rerun(sol, out, history, "alice", "--config", tight).exit_code == 1  # withdrawn
    again = _rerun(sol, out, history, "alice")                  # issued again, prepared
    assert again.exit_code == 0 and "issued again" in again.stderr
    (entry,) = [c for c in log(history) if c["digest"] == digest]
    assert entry["state"] == "prepared" and entry["approved_by"] == []
    shown = invoke(history_main, "show", t1, "--history", history)
    assert "approved by  —" in shown.stdout
    approve(t1, history, reviewer="dave")
    (entry,) = [c for c in log(history) if c["digest"] == digest]
    assert entry["state"] == "approved" and entry["approved_by"] == ["dave"]
    assert invoke(history_main, "verify", "--history", history).exit_code == 0


def test_an_approval_export_is_written_again_from_the_history(sol, tmp_path, history_uri):
    """A workstation with the uplink file but not its ``.approval.yaml`` (lost, or copied
    without it) gets the same bytes back from the approval the history records; a command
    whose approval is void, or never approved, gets none."""
    out, history = tmp_path / "out", history_uri
    t1, digest = approved_t1(sol, out, history)
    t2 = out / "uplink" / "MER1_sol0698_T2.yaml"
    export = approval_path_for(t1)
    original = export.read_bytes()

    elsewhere = tmp_path / "workstation" / t1.name             # the file alone, elsewhere
    elsewhere.parent.mkdir()
    shutil.copy(t1, elsewhere)
    written = invoke(history_main, "export-approval", elsewhere, "--history", history)
    assert written.exit_code == 0, written.output
    assert "bob's approval of" in written.stdout
    assert approval_path_for(elsewhere).read_bytes() == original
    export.unlink()
    assert invoke(history_main, "export-approval", t1, "--history", history).exit_code == 0
    assert export.read_bytes() == original
    again = invoke(history_main, "export-approval", t1, "--history", history)
    assert again.exit_code == 0 and "is already the recorded approval's export" in again.stdout
    assert read_approval(export).uplink_digest == digest
    before = log(history)
    other = tmp_path / "other.sqlite"                       # a history without the command
    History.open(other).close()
    for asked in (["show"], ["export-approval"], ["mark-uplinked", "--by", "ops"],
                  ["revoke", "--reason", "x", "--by", "ops"]):
        unknown = invoke(history_main, asked[0], t1, *asked[1:], "--history", other)
        assert unknown.exit_code == 1, (asked, unknown.output)   # SPEC §9: not recorded
        assert f"{digest} is not a command" in unknown.stderr

    edited = tmp_path / "edited.yaml"                            # the approved T1, edited
    text = t1.read_text()
    assert text.count("tool: MB") == 1
    edited.write_text(text.replace("tool: MB", "tool: MI"))
    tampered = invoke(history_main, "export-approval", edited, "--history", history)
    assert tampered.exit_code == 1 and "refused" in tampered.stderr
    assert str(edited) in tampered.stderr and not approval_path_for(edited).exists()

    prepared = invoke(history_main, "export-approval", t2, "--history", history)
    assert prepared.exit_code == 1
    assert "is prepared: it holds no valid approval to export" in prepared.stderr
    assert not approval_path_for(t2).exists()
    assert invoke(history_main, "revoke", t1, "--reason", "arm fault", "--by", "ops",
                  "--history", history).exit_code == 0
    void = invoke(history_main, "export-approval", elsewhere, "--history", history)
    assert void.exit_code == 1 and "is revoked" in void.stderr
    assert [c for c in log(history) if c["digest"] != digest] == [
        c for c in before if c["digest"] != digest]             # nothing else changed


def test_a_rerun_that_makes_a_revoked_command_again_issues_none(sol, tmp_path, history_uri):
    """Revoked means not this command: a rerun whose judgement of a target is the revoked
    command (same inputs, same operator) writes no file for it, the target is left without
    a command (exit 1), and the current command an operator issued in between is withdrawn
    (the latest run issued none), its file not overwritten by the revoked bytes."""
    out, history = tmp_path / "out", history_uri
    t1, _t2 = corrected_by_alice(sol, out, history)
    revoked = read_uplink(t1).digest
    assert invoke(history_main, "revoke", t1, "--reason", "arm fault", "--by", "ops",
                  "--history", history).exit_code == 0

    again = _rerun(sol, out, history, "alice")
    assert again.exit_code == 1, again.output
    assert (f"target T1: command {revoked[:19]}… was revoked and this run made it again "
            "unchanged: it stays revoked and is not written") in again.stderr
    assert not t1.exists()
    summary = json.loads((out / "summary.json").read_text())
    (t1_summary,) = [t for t in summary["targets"] if t["id"] == "T1"]
    assert t1_summary["uplink"] is None
    assert t1_summary["reasons"][0].startswith(f"command {revoked[:19]}… is revoked")
    assert ("MER1", 698, "T1") not in current_per_target(log(history))

    correct(sol, out, history, "carol")                         # another judgement: current
    carols = read_uplink(t1).digest
    assert carols != revoked and current_per_target(log(history))[("MER1", 698, "T1")] == [carols]
    last = _rerun(sol, out, history, "alice")                   # the revoked one once more
    assert last.exit_code == 1, last.output
    assert not t1.exists()                                      # not the revoked bytes
    assert (f"target T1: command {carols[:19]}… (prepared) withdrawn: this run issued no "
            f"command for the target (command {revoked[:19]}… is revoked") in last.stderr
    commands = log(history)
    assert ("MER1", 698, "T1") not in current_per_target(commands)
    assert {c["digest"]: c["state"] for c in commands}[carols] == "superseded"
    assert invoke(history_main, "verify", "--history", history).exit_code == 0
