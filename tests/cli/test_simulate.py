"""``epec-simulate``: JSON shapes, files written, one-line errors with exit 2."""

from __future__ import annotations

import json

import numpy as np
import yaml
from click.testing import CliRunner

from epec_ground.cli.simulate import main
from epec_ground.sim.rover import SyntheticRover
from epec_ground.uplink import (
    CommandValues,
    CorrectionValues,
    ProvenanceValues,
    build_uplink,
    write_uplink,
)


def _run(args):
    return CliRunner().invoke(main, args, catch_exceptions=False)


def test_at_target_json_has_the_table_iii_keys():
    result = _run(["at-target", "--members", "6", "--set", "arm1", "--set", "combined2",
                   "--json", "--seed", "4"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.output)
    assert [r["set"] for r in rows] == ["arm1", "combined2"]
    assert set(rows[0]) == {"set", "uncorrected_mean_mm", "uncorrected_std_mm",
                            "corrected_mean_mm", "corrected_std_mm", "members"}
    assert rows[0]["members"] == 6
    assert rows[0]["corrected_mean_mm"] < rows[0]["uncorrected_mean_mm"]


def test_at_target_table_prints_the_paper_beside_ours():
    result = _run(["at-target", "--members", "3", "--set", "camera1", "--omit", "pixel_center"])
    assert result.exit_code == 0, result.output
    assert "Camera 1" in result.output and "3.3 ± 2" in result.output
    assert "omitting pixel_center" in result.output


def test_locality_writes_png_and_csv(tmp_path):
    result = _run(["locality", "--out", str(tmp_path), "--members", "3", "--set", "arm2",
                   "--set", "camera1", "--spacing", "0.15", "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert (tmp_path / "locality.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = (tmp_path / "locality.csv").read_text().splitlines()
    assert lines[0].startswith("set,correction_point,")
    assert len(lines) == 1 + 2 * 3 * summary["targets"]
    assert [s["fit_degree"] for s in summary["sets"]] == [1, 2]


def test_sol_refuses_a_truth_file_inside_the_downlink(tmp_path):
    result = _run(["sol", "--out", str(tmp_path / "dl"), "--seed", "1", "--targets", "0",
                   "--truth", str(tmp_path / "dl" / "truth.yaml")])
    assert result.exit_code == 2
    assert "outside the downlink directory" in result.output
    assert len(result.output.strip().splitlines()) == 1


def test_sol_and_execute_round_trip(tmp_path):
    dl = tmp_path / "sol0050"
    result = _run(["sol", "--out", str(dl), "--seed", "5", "--targets", "1", "--sol", "50",
                   "--set", "arm1", "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["truth"] == str(tmp_path / "truth_50.yaml")
    assert len(summary["pairs"]) == 1
    rover = SyntheticRover.from_truth(summary["truth"])
    truth_targets = yaml.safe_load(open(summary["truth"]))["targets"]
    t = truth_targets[0]
    joints = rover.command_joints(t["designated_position_m"], t["approach"])
    doc = build_uplink(vehicle="MER1", sol=50, target_id="T1", tool="MB",
                       command=CommandValues(joints, t["designated_position_m"],
                                             t["approach"]),
                       designated_position_m=t["designated_position_m"],
                       correction=CorrectionValues([0, 0, 0], "fresh", []), checks=[],
                       provenance=ProvenanceValues("test", "0" * 64, []))
    uplink = write_uplink(tmp_path / "MER1_sol0050_T1.yaml", doc)
    out = tmp_path / "sol0051"
    result = _run(["execute", str(uplink), "--truth", summary["truth"], "--out", str(out),
                   "--json", "--unapproved"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    placement = data["targets"][0]
    assert placement["target_id"] == "T1"
    assert np.isclose(placement["final_error_mm"], placement["uncorrected_error_mm"])
    assert data["verification"]["sol"] == 51
    assert (out / "targets.yaml").is_file() and len(list(out.glob("*.IMG"))) == 2
    again = _run(["execute", str(uplink), "--truth", summary["truth"], "--out", str(out),
                  "--unapproved"])
    assert again.exit_code == 2 and "already holds a downlink" in again.output
    other = tmp_path / "sol0051b"
    table = _run(["execute", str(uplink), "--truth", summary["truth"], "--out", str(other),
                  "--unapproved"])
    assert "True placement error" in table.output and "T1" in table.output
    before = (tmp_path / "truth_50.yaml").read_bytes()
    for sol, reason in (("50", "must follow the commands' sol 50"),
                        ("49", "must follow the commands' sol 50")):
        refused = _run(["execute", str(uplink), "--truth", summary["truth"], "--out",
                        str(tmp_path / f"v{sol}"), "--sol", sol, "--unapproved"])
        assert refused.exit_code == 2 and reason in refused.output, refused.output
    over = _run(["execute", str(uplink), "--truth", summary["truth"], "--out",
                 str(tmp_path / "v52"), "--sol", "52", "--verification-truth",
                 summary["truth"], "--unapproved"])
    assert over.exit_code == 2 and "would overwrite the truth file" in over.output
    assert (tmp_path / "truth_50.yaml").read_bytes() == before      # never overwritten
    assert not (tmp_path / "v52").exists()


def test_execute_names_a_missing_truth_file(tmp_path):
    uplink = tmp_path / "u.yaml"
    uplink.write_text("schema: epec-uplink/1\n")
    result = _run(["execute", str(uplink), "--truth", str(tmp_path / "nope.yaml"), "--out",
                   str(tmp_path / "o")])
    assert result.exit_code == 2
    assert "nope.yaml" in result.output and "Traceback" not in result.output


def test_sol_from_a_scenario_with_a_command_line_override(tmp_path):
    from pathlib import Path

    scenario = Path(__file__).resolve().parents[2] / "fixtures" / "scenarios" / \
        "spirit_monitoring.yaml"
    result = _run(["sol", "--out", str(tmp_path / "dl"), "--scenario", str(scenario),
                   "--sol", "12", "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert (summary["vehicle"], summary["seed"], summary["sol"]) == ("MER2", 5, 12)
    assert summary["targets"] == [] and len(summary["pairs"]) == 2
    assert summary["pairs"][0][0].startswith("2F")


def test_sol_needs_a_seed_and_names_a_bad_scenario(tmp_path):
    result = _run(["sol", "--out", str(tmp_path / "dl")])
    assert result.exit_code == 2 and "--seed" in result.output
    bad = tmp_path / "bad.yaml"
    bad.write_text("schema: epec-scenario/1\nseed: 1\nerror_set: arm9\n")
    result = _run(["sol", "--out", str(tmp_path / "dl"), "--scenario", str(bad)])
    assert result.exit_code == 2
    assert "bad.yaml" in result.output and "arm9" in result.output


def test_a_negative_seed_is_bad_usage_not_an_internal_error(tmp_path):
    for args in (["sol", "--seed", "-1"], ["sol", "--seed", "1", "--hardware-seed", "-2"],
                 ["at-target", "--seed", "-3"]):
        result = _run([*args, "--out", str(tmp_path / "dl")] if args[0] == "sol" else args)
        assert result.exit_code == 2, args
        assert "internal error" not in result.output and "x>=0" in result.output, args
    bad = tmp_path / "negative.yaml"
    bad.write_text("schema: epec-scenario/1\nseed: -1\n")
    result = _run(["sol", "--out", str(tmp_path / "dl"), "--scenario", str(bad)])
    assert result.exit_code == 2 and "negative.yaml" in result.output
    assert "internal error" not in result.output


def test_every_committed_scenario_loads():
    from pathlib import Path

    from epec_ground.sim.scenario import load_scenario

    folder = Path(__file__).resolve().parents[2] / "fixtures" / "scenarios"
    names = sorted(p.name for p in folder.glob("*.yaml"))
    assert "demo.yaml" in names
    for name in names:
        scenario = load_scenario(folder / name)
        assert scenario.description


def test_sol_names_an_unknown_conditions_preset(tmp_path):
    result = _run(["sol", "--out", str(tmp_path / "dl"), "--seed", "1", "--conditions", "fog"])
    assert result.exit_code == 2 and "fog" in result.output
    assert not (tmp_path / "dl").exists()


def _sol_and_uplink(tmp_path, sol=50, designated_offset_m=0.0):
    dl = tmp_path / f"sol{sol:04d}"
    result = _run(["sol", "--out", str(dl), "--seed", "5", "--targets", "1", "--sol", str(sol),
                   "--set", "arm1", "--json"])
    assert result.exit_code == 0, result.output
    truth = json.loads(result.output)["truth"]
    rover = SyntheticRover.from_truth(truth)
    t = yaml.safe_load(open(truth))["targets"][0]
    designated = [t["designated_position_m"][0] - designated_offset_m,
                  *t["designated_position_m"][1:]]
    joints = rover.command_joints(designated, t["approach"])
    doc = build_uplink(vehicle="MER1", sol=sol, target_id="T1", tool="MB",
                       command=CommandValues(joints, designated, t["approach"]),
                       designated_position_m=designated,
                       correction=CorrectionValues([0, 0, 0], "fresh", []), checks=[],
                       provenance=ProvenanceValues("test", "0" * 64, []),
                       prepared_by="alice")
    return write_uplink(tmp_path / f"MER1_sol{sol:04d}_T1.yaml", doc), truth


def test_execute_refuses_an_unapproved_uplink(tmp_path):
    from epec_ground.uplink import read_uplink, write_approval

    uplink, truth = _sol_and_uplink(tmp_path)
    refused = _run(["execute", str(uplink), "--truth", truth, "--out", str(tmp_path / "v")])
    assert refused.exit_code == 2
    assert refused.output.strip() == (f"epec-simulate execute: {uplink}: not approved (no "
                                      f"{uplink.name}.approval.yaml): run epec-review "
                                      "--approve first, or give --unapproved")
    assert not (tmp_path / "v").exists()
    approval = write_approval(uplink, read_uplink(uplink), "bob", "2026-12-15T19:00:00Z")
    approved = _run(["execute", str(uplink), "--truth", truth, "--out", str(tmp_path / "v")])
    assert approved.exit_code == 0, approved.output
    # what uplink/*.yaml expands to: the approval export is skipped, as epec-review does
    globbed = _run(["execute", str(uplink), str(approval), "--truth", truth, "--json"])
    assert globbed.exit_code == 0, globbed.output
    assert len(json.loads(globbed.output)["targets"]) == 1
    only = _run(["execute", str(approval), "--truth", truth])
    assert only.exit_code == 2 and "only approval files given" in only.output


def test_execute_refuses_an_approval_of_another_version(tmp_path):
    from epec_ground.uplink import read_uplink, write_approval

    uplink, truth = _sol_and_uplink(tmp_path)
    other, _ = _sol_and_uplink(tmp_path / "other", designated_offset_m=0.001)
    write_approval(uplink, read_uplink(other), "bob", "2026-12-15T19:00:00Z")
    refused = _run(["execute", str(uplink), "--truth", truth, "--out", str(tmp_path / "v")])
    assert refused.exit_code == 2 and "approves another version" in refused.output


def test_execute_refuses_an_uplink_of_another_sol_or_place(tmp_path):
    """A sol-100 T1 executed against sol 698's truth: another place sharing the id."""
    uplink, truth = _sol_and_uplink(tmp_path, sol=50)
    later, later_truth = _sol_and_uplink(tmp_path / "later", sol=60)
    wrong_sol = _run(["execute", str(uplink), "--truth", later_truth, "--out",
                      str(tmp_path / "v1"), "--unapproved"])
    assert wrong_sol.exit_code == 2
    assert f"uplink is for sol 50, the truth file {later_truth} is sol 60's" in wrong_sol.output
    moved, _ = _sol_and_uplink(tmp_path / "moved", sol=50, designated_offset_m=0.19)
    wrong_place = _run(["execute", str(moved), "--truth", truth, "--out", str(tmp_path / "v2"),
                        "--unapproved"])
    assert wrong_place.exit_code == 2
    assert "designated point for T1 is 190.0 mm from that target" in wrong_place.output
