"""``epec-correct`` end to end on small rendered sols (SPEC §3-§4)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from epec_ground.cli.correct import main
from epec_ground.history import History
from epec_ground.uplink import read_uplink
from tests.e2e.synthetic import (
    PairSpec,
    nearby_targets,
    write_pair,
    write_sol_of_targets,
    write_targets,
)

OFFSET_M = (0.004, -0.003, 0.002)
SPEC_OBSERVATION_KEYS = {"left_product_id", "right_product_id", "target_id", "status",
                         "reasons", "joints_rad", "fiducial"}
SPEC_FIDUCIAL_KEYS = {"left_px", "right_px", "predicted_left_px", "predicted_right_px",
                      "score_left", "score_right", "contrast_left", "contrast_right",
                      "ray_gap_m", "vision_position_m", "kinematic_position_m", "correction_m",
                      "left_sigma_px", "right_sigma_px"}


@pytest.fixture(scope="module")
def sol_template(tmp_path_factory):
    """A sol of three pairs, each imaging the arm at one of three targets."""
    return write_sol_of_targets(tmp_path_factory.mktemp("template") / "sol0698", 3, OFFSET_M)


@pytest.fixture()
def sol(tmp_path, sol_template):
    folder = tmp_path / "sol0698"
    shutil.copytree(sol_template, folder)
    return folder


def run(*args):
    """``epec-correct ARGS --new-history`` (each test starts its own mission; the runs
    without ``--new-history`` are in ``test_history_and_targets_rules``)."""
    result = CliRunner().invoke(main, [str(a) for a in args] + ["--new-history"])
    assert "Traceback" not in result.stderr, result.stderr
    return result


def test_a_good_sol_gives_uplinks_summary_report_and_history(sol, tmp_path):
    out, history = tmp_path / "out", tmp_path / "h.sqlite"
    result = run(sol, "--out", out, "--history", history)
    assert result.exit_code == 0, result.stderr
    assert "3/3 targets with an uplink" in result.stdout
    uplinks = sorted((out / "uplink").glob("*.yaml"))
    assert [p.name for p in uplinks] == [f"MER1_sol0698_T{k}.yaml" for k in (1, 2, 3)]
    doc = read_uplink(uplinks[0])
    assert doc.correction.source == "fresh"
    np.testing.assert_allclose(doc.correction.correction_m, -np.asarray(OFFSET_M), atol=5e-4)
    np.testing.assert_allclose(np.asarray(doc.command.position_m),
                               np.asarray(doc.designated_position_m)
                               + np.asarray(doc.correction.correction_m), atol=1e-12)
    assert {c.name for c in doc.checks} >= {"ray_gap", "correction_magnitude", "vicinity",
                                            "ik_reachable", "joint_limits", "joint_step",
                                            "ik_consistency"}
    assert [i.path for i in doc.provenance.inputs][-1] == "sol0698/targets.yaml"

    summary = json.loads((out / "summary.json").read_text())
    assert {"vehicle", "sol", "observations", "targets"} <= set(summary)
    assert summary["vehicle"] == "MER1" and summary["sol"] == 698
    obs = summary["observations"]
    assert len(obs) == 3 and all(o["status"] == "accepted" for o in obs)
    assert SPEC_OBSERVATION_KEYS <= set(obs[0])
    assert set(obs[0]["fiducial"]) == SPEC_FIDUCIAL_KEYS
    assert [t["status"] for t in summary["targets"]] == ["uplink"] * 3

    report = (out / "report.html").read_text()
    for o in obs:
        assert f'src="{o["picture"]}"' in report and (out / o["picture"]).is_file()
    assert "MER1_sol0698_T1.yaml" in report

    with History.open(history) as h:
        assert len(h.observations("MER1")) == 3
        assert len(h.uplinks_for_target("MER1", "T2")) == 1


def test_a_rerun_is_byte_identical_and_does_not_duplicate_history(sol, tmp_path):
    out, history = tmp_path / "out", tmp_path / "h.sqlite"
    assert run(sol, "--out", out, "--history", history).exit_code == 0
    first = {p.name: p.read_bytes() for p in (out / "uplink").glob("*.yaml")}
    assert run(sol, "--out", out, "--history", history).exit_code == 0
    assert {p.name: p.read_bytes() for p in (out / "uplink").glob("*.yaml")} == first
    with History.open(history) as h:
        assert len(h.observations("MER1")) == 3
        assert len(h.uplinks_for_target("MER1", "T1")) == 1


def test_a_rejected_observation_writes_no_uplink_and_exits_1(sol, tmp_path):
    config = tmp_path / "strict.yaml"
    config.write_text(yaml.safe_dump({"checks": {"max_correction_m": 0.002}}))
    out = tmp_path / "out"
    result = run(sol, "--out", out, "--history", tmp_path / "h.sqlite", "--config", config)
    assert result.exit_code == 1
    assert not list((out / "uplink").glob("*.yaml")) if (out / "uplink").exists() else True
    summary = json.loads((out / "summary.json").read_text())
    assert all(o["status"] == "rejected" for o in summary["observations"])
    assert all(any("correction_magnitude" in r for r in o["reasons"])
               for o in summary["observations"])
    lines = result.stderr.strip().splitlines()
    assert any("rejected" in line and ".IMG" in line for line in lines)
    assert any("target T1: no uplink" in line for line in lines)


def test_unreadable_and_unpaired_products_are_named_and_the_rest_goes_on(sol, tmp_path):
    (sol / "1F999999999EFFBADP1214L0M1.IMG").write_bytes(b"not a PDS3 product at all")
    right = sorted(sol.glob("*R0M1.IMG"))[0]
    right.unlink()
    out = tmp_path / "out"
    result = run(sol, "--out", out, "--history", tmp_path / "h.sqlite")
    assert result.exit_code == 1
    assert "1F999999999EFFBADP1214L0M1.IMG: " in result.stderr
    assert "unpaired" in result.stderr
    assert "target T1: no uplink" in result.stderr
    assert len(list((out / "uplink").glob("*.yaml"))) == 2
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["problems"]) == 2


def test_bad_usage_and_unreadable_input_exit_2_with_one_line(tmp_path, sol):
    missing = run(tmp_path / "nope", "--history", tmp_path / "h.sqlite")
    assert missing.exit_code == 2 and "does not exist" in missing.stderr
    assert len(missing.stderr.strip().splitlines()) == 1
    (sol / "targets.yaml").write_text("schema: epec-targets/1\nvehicle: MER1\ntargets: 3\n")
    bad_targets = run(sol, "--out", tmp_path / "o", "--history", tmp_path / "h.sqlite")
    assert bad_targets.exit_code == 2 and "targets.yaml" in bad_targets.stderr
    bad_config = tmp_path / "c.yaml"
    bad_config.write_text("checks: {max_ray_gap_mm: 3}\n")
    assert run(sol, "--config", bad_config, "--history", tmp_path / "h.sqlite").exit_code == 2
    assert run("--workers", "0", sol).exit_code == 2


def test_monitoring_mode_without_targets_records_every_fiducial(sol, tmp_path):
    (sol / "targets.yaml").unlink()
    out, history = tmp_path / "out", tmp_path / "h.sqlite"
    result = run(sol, "--out", out, "--history", history, "--json", "--monitor")
    assert result.exit_code == 0, result.stderr
    (summary,) = json.loads(result.stdout)
    assert summary["mode"] == "monitoring" and summary["targets"] == []
    assert len(summary["observations"]) == 3
    assert not (out / "uplink").exists() or not list((out / "uplink").iterdir())
    with History.open(history) as h:
        assert len(h.observations("MER1")) == 3


def test_explicit_observations_and_targets_without_observations(sol, tmp_path):
    doc = yaml.safe_load((sol / "targets.yaml").read_text())
    lefts = sorted(p.stem for p in sol.glob("*L0M1.IMG"))
    doc["targets"][0]["observations"] = [lefts[2]]            # T1 claims the third pair
    doc["targets"].append({"id": "T9", "position_m": [0.5, 0.5, 0.5]})
    (sol / "targets.yaml").write_text(yaml.safe_dump(doc))
    out = tmp_path / "out"
    result = run(sol, "--out", out, "--history", tmp_path / "h.sqlite")
    assert result.exit_code == 1
    summary = json.loads((out / "summary.json").read_text())
    by_id = {t["id"]: t for t in summary["targets"]}
    assert by_id["T1"]["observations"][0] == lefts[2]
    assert by_id["T3"]["status"] == "no_command"       # its pair went to T1
    assert by_id["T9"]["reasons"][0].startswith(
        "no observation within pairing.association_radius_m ")
    assert "m away and went to target T1" in by_id["T9"]["reasons"][0]
    assert "target T9: no uplink: no observation within" in result.stderr


def test_history_fallback_and_verification_on_a_later_sol(sol, tmp_path):
    out, history = tmp_path / "out698", tmp_path / "h.sqlite"
    assert run(sol, "--out", out, "--history", history).exit_code == 0
    t1 = read_uplink(out / "uplink" / "MER1_sol0698_T1.yaml")

    # Sol 701: the arm imaged at T1's uplinked joints (Table IV); T2 has no fresh pair.
    later = tmp_path / "sol0701"
    later.mkdir()
    write_pair(later, PairSpec(tuple(t1.command.joints_rad), OFFSET_M), index=0, sol=701)
    original = yaml.safe_load((sol / "targets.yaml").read_text())
    write_targets(later, [t for t in original["targets"] if t["id"] in ("T1", "T2")])
    strict = run(later, "--out", tmp_path / "out701", "--history", history)
    assert strict.exit_code == 1
    assert "history fallback disabled" in strict.stderr
    assert "no calibration fallback" not in strict.stderr
    asked = tmp_path / "calibration-fallback.yaml"        # asked for, and no calibration
    asked.write_text(yaml.safe_dump({"correction": {"allow_calibration_fallback": True}}))
    unmet = run(later, "--out", tmp_path / "out701b", "--history", history, "--config", asked)
    assert unmet.exit_code == 1
    (line,) = [t for t in unmet.stderr.splitlines() if "target T2: no uplink" in t]
    assert ("no calibration fallback: correction.allow_calibration_fallback without a "
            "calibration (--calibration)") in line

    config = tmp_path / "fallback.yaml"
    config.write_text(yaml.safe_dump({"correction": {"allow_history_fallback": True}}))
    # a setting looser than the first sol's is the mission's only once set as such (SPEC §5)
    from epec_ground.cli.history import main as history_main

    assert CliRunner().invoke(history_main, ["config", "--set", str(config), "--history",
                                             str(history)]).exit_code == 0
    result = run(later, "--out", tmp_path / "out701", "--history", history, "--config", config)
    assert result.exit_code == 0, result.stderr
    summary = json.loads((tmp_path / "out701" / "summary.json").read_text())
    (verification,) = summary["verifications"]
    assert verification["target_id"] == "T1" and verification["uplink_sol"] == 698
    assert verification["uplink_digest"] == t1.digest
    assert verification["final_error_norm_m"] < 5e-4
    t2 = read_uplink(tmp_path / "out701" / "uplink" / "MER1_sol0701_T2.yaml")
    assert t2.correction.source == "history"
    # stated with the earlier detection's noise, which the history recorded (migration 5)
    terms = t2.to_dict()["uncertainty"]["terms_p95_m"]
    assert terms["detection"] > 0 and terms["locality"] > 0
    assert f"MER1 sol 701: final error T1 {verification['final_error_norm_m'] * 1e3:.2f} mm; " \
        in result.stdout
    by_id = {t["id"]: t for t in summary["targets"]}
    assert by_id["T1"]["status"] == "verified" and by_id["T1"]["uplink"] is None
    with History.open(history) as h:
        (stored,) = h.verifications("MER1")
        assert stored.sol == 701 and stored.final_error_norm_m < 5e-4


def _outputs(out: Path) -> dict[str, bytes]:
    """Every YAML file a run wrote under ``out`` and its summaries (one JSON text)."""
    outputs = {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*.yaml")}
    summary = {p.relative_to(out).as_posix(): json.loads(p.read_text())
               for p in out.rglob("summary.json")}
    outputs["summaries"] = json.dumps(summary, sort_keys=True).encode()
    return outputs


@pytest.fixture(scope="module")
def two_sols_serial(sol_template, tmp_path_factory):
    """Sols 698 (three targets) and 699 (monitoring: a targets file with no targets) and
    their serial run, once for the module: (the two downlink folders, its outputs)."""
    work = tmp_path_factory.mktemp("two-sols")
    dirs = [work / "in" / "sol0698", work / "in" / "sol0699"]
    shutil.copytree(sol_template, dirs[0])
    dirs[1].mkdir()
    for k, (_, _, joints) in enumerate(nearby_targets(3)):
        write_pair(dirs[1], PairSpec(tuple(joints), OFFSET_M), index=k, sol=699, seed=5)
    write_targets(dirs[1], [])
    result = run(*dirs, "--out", work / "out1", "--history", work / "h1.sqlite")
    assert result.exit_code == 0, result.stderr
    return dirs, _outputs(work / "out1")


@pytest.mark.slow
@pytest.mark.parametrize("given_order", [pytest.param("sol order", marks=pytest.mark.stress),
                                         "reversed"])
def test_several_sols_with_workers_match_a_serial_run(two_sols_serial, tmp_path, given_order):
    """Workers finish each sol as it is measured; a sol that arrives before an earlier one
    is finished again after it, so the outputs equal a serial run's either way. Sols given
    in order with workers are also ``tests/e2e/test_concurrency.py``'s console-script run
    (``test_workers_give_the_serial_results``): here in ``make test-stress`` only."""
    dirs, serial = two_sols_serial
    given = dirs if given_order == "sol order" else dirs[::-1]
    out = tmp_path / "out2"
    result = run(*given, "--out", out, "--history", tmp_path / "h2.sqlite", "--workers", 2)
    assert result.exit_code == 0, result.stderr
    assert _outputs(out) == serial
    assert len([k for k in serial if k.endswith(".yaml")]) == 3  # sol 699: monitoring
    with History.open(tmp_path / "h2.sqlite") as h:
        assert sorted({o.sol for o in h.observations("MER1")}) == [698, 699]


def test_help_lists_the_options():
    result = run("--help")
    assert result.exit_code == 0
    for option in ("--targets", "--config", "--out", "--history", "--vehicle", "--arm",
                   "--json", "--workers"):
        assert option in result.stdout


def test_python_api_process_sol(sol, tmp_path):
    from epec_ground.pipeline import process_sol

    result = process_sol(sol, "MER1", None, tmp_path / "h.sqlite", tmp_path / "out")
    assert result.exit_code == 0 and len(result.uplink_paths) == 3
    assert Path(result.summary_path).is_file()


def test_a_directory_of_unreadable_products_names_each_and_exits_2(tmp_path):
    folder = tmp_path / "sol0001"
    folder.mkdir()
    (folder / "A_L.IMG").write_bytes(b"PDS_VERSION_ID = PDS3\nRECORD_BYTES = 2048\n")
    (folder / "B_R.IMG").write_bytes(b"\x00\x01 not a label")
    result = run(folder, "--out", tmp_path / "out", "--history", tmp_path / "h.sqlite",
                 "--monitor")
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 3
    assert lines[0].startswith(str(folder / "A_L.IMG") + ": ")
    assert lines[1].startswith(str(folder / "B_R.IMG") + ": ")
    assert "no readable image product" in lines[2]


def test_vehicle_and_arm_options(sol, tmp_path):
    other = run(sol, "--vehicle", "MER2", "--history", tmp_path / "h.sqlite",
                "--out", tmp_path / "o")
    assert other.exit_code == 2
    assert "the products are MER1, not MER2 (--vehicle MER2)" in other.stderr
    bad_arm = tmp_path / "arm.yaml"
    bad_arm.write_text("schema: epec-arm/1\nname: broken\n")
    broken = run(sol, "--arm", bad_arm, "--history", tmp_path / "h.sqlite")
    assert broken.exit_code == 2 and "arm.yaml" in broken.stderr
    assert len(broken.stderr.strip().splitlines()) == 1


def test_a_rerun_keeps_the_approvals_of_the_uplinks_it_rewrites(sol, tmp_path):
    from epec_ground.cli.review import main as review_main

    out, history = tmp_path / "out", tmp_path / "h.sqlite"
    assert run(sol, "--out", out, "--history", history).exit_code == 0
    uplink = out / "uplink" / "MER1_sol0698_T1.yaml"
    approved = CliRunner().invoke(review_main, [str(uplink), "--history", str(history),
                                                "--approve", "--reviewer", "tester"])
    assert approved.exit_code == 0, approved.output
    approvals = sorted((out / "uplink").glob("*.approval.yaml"))
    assert len(approvals) == 1
    before = uplink.read_bytes()
    assert run(sol, "--out", out, "--history", history).exit_code == 0
    assert uplink.read_bytes() == before
    assert sorted((out / "uplink").glob("*.approval.yaml")) == approvals


def run_plain(*args):
    """``epec-correct ARGS`` exactly as given (no ``--new-history`` added)."""
    result = CliRunner().invoke(main, [str(a) for a in args])
    assert "Traceback" not in result.stderr, result.stderr
    return result


def test_a_run_that_exits_2_creates_no_history(tmp_path, monkeypatch):
    """``epec-correct /nonexistent`` exited 2 but created ./epec-history.sqlite, and review
    in that folder then said GO."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("EPEC_HISTORY", raising=False)
    for given in ([tmp_path / "nonexistent"], [tmp_path / "nonexistent", "--new-history"]):
        result = run_plain(*given)
        assert result.exit_code == 2
        assert not (tmp_path / "epec-history.sqlite").exists(), given


def test_a_target_naming_a_tool_the_arm_lacks_names_the_file_and_target(sol, tmp_path):
    targets = sol / "targets.yaml"
    targets.write_text(targets.read_text().replace("tool: MB", "tool: XYZ", 1))
    result = run_plain(sol, "--out", tmp_path / "out", "--history", tmp_path / "h.sqlite",
                       "--new-history")
    assert result.exit_code == 2
    (line,) = result.stderr.strip().splitlines()
    assert str(targets) in line or "targets.yaml" in line
    assert "targets.0.tool" in line and "target T1" in line and "'XYZ'" in line
    assert not (tmp_path / "h.sqlite").exists() and not (tmp_path / "out").exists()


def test_a_target_whose_listed_pair_is_unreadable_says_so(sol, tmp_path):
    """The target names its pair's products; one is truncated: the reason names the listed
    products that formed no pair, not only the nearest other pair and where it went."""
    import yaml

    targets = sol / "targets.yaml"
    doc = yaml.safe_load(targets.read_text())
    lefts = sorted(p.name for p in sol.glob("*L*.IMG"))
    rights = sorted(p.name for p in sol.glob("*R*.IMG"))
    pair = [lefts[0].rsplit(".", 1)[0], rights[0].rsplit(".", 1)[0]]
    doc["targets"][0]["observations"] = pair
    targets.write_text(yaml.safe_dump(doc, sort_keys=False))
    left = sol / lefts[0]
    left.write_bytes(left.read_bytes()[:2000])
    result = run_plain(sol, "--out", tmp_path / "out", "--history", tmp_path / "h.sqlite",
                       "--new-history")
    assert result.exit_code == 1, result.stderr
    target = doc["targets"][0]["id"]
    (line,) = [x for x in result.stderr.splitlines() if f"target {target}: no uplink" in x]
    assert f"its listed observations {pair[0]}, {pair[1]} formed no stereo pair" in line


def test_an_empty_history_file_is_not_taken_for_a_mission(sol, tmp_path):
    """A zero-byte history (a truncated copy, a full disk) is refused, not silently made a
    new, empty mission; ``--new-history`` starts one in it (SPEC §4)."""
    from epec_ground.cli.calibrate import main as calibrate_main
    from epec_ground.cli.history import main as history_main

    history = tmp_path / "h.sqlite"
    history.write_bytes(b"")
    result = run_plain(sol, "--out", tmp_path / "out", "--history", history)
    assert result.exit_code == 2 and "empty file (0 bytes)" in result.stderr
    for main_, args in ((history_main, ["verify"]),
                        (calibrate_main, ["--vehicle", "MER1", "--out", tmp_path / "cal"])):
        other = CliRunner().invoke(main_, [str(a) for a in args] + ["--history", str(history)])
        assert other.exit_code == 2 and "empty file (0 bytes)" in other.stderr, args
    assert history.stat().st_size == 0 and not (tmp_path / "out").exists()
    assert run(sol, "--out", tmp_path / "out", "--history", history).exit_code == 0
    assert history.stat().st_size > 0
    from epec_ground.cli.review import main as review_main

    empty = tmp_path / "empty.sqlite"
    empty.write_bytes(b"")
    uplink = next((tmp_path / "out" / "uplink").glob("*.yaml"))
    review = CliRunner().invoke(review_main, [str(uplink), "--history", str(empty)])
    assert review.exit_code == 2 and "empty file (0 bytes)" in review.stderr   # not "not found"


def test_an_unreadable_sol_leaves_an_existing_history_unchanged(sol, tmp_path):
    history = tmp_path / "h.sqlite"
    assert run(sol, "--out", tmp_path / "out", "--history", history).exit_code == 0
    before = history_content(history)
    assert any("INSERT INTO \"observations\"" in line for line in before)
    broken = tmp_path / "sol0699"
    broken.mkdir()
    (broken / "A_L.IMG").write_bytes(b"not a product")
    write_targets(broken, [])
    assert run_plain(broken, "--history", history, "--out", tmp_path / "o2").exit_code == 2
    assert history_content(history) == before       # every row of every table, as it was


def history_content(path) -> list[str]:
    """Every table and row of a history as SQL text (SQLite's dump: the content, not the
    bytes of the file, which a checkpoint may rewrite)."""
    import sqlite3

    conn = sqlite3.connect(path)
    try:
        return list(conn.iterdump())
    finally:
        conn.close()


def test_a_new_history_needs_new_history(sol, tmp_path):
    history = tmp_path / "mission.sqlite"
    refused = run_plain(sol, "--out", tmp_path / "out", "--history", history)
    assert refused.exit_code == 2
    assert refused.stderr.count("\n") == 1
    assert str(history) in refused.stderr and "--new-history" in refused.stderr
    assert not history.exists() and not (tmp_path / "out").exists()
    assert run_plain(sol, "--out", tmp_path / "out", "--history", history,
                     "--new-history").exit_code == 0
    assert history.is_file()
    again = run_plain(sol, "--out", tmp_path / "out", "--history", history)   # exists now
    assert again.exit_code == 0, again.stderr


def test_epec_history_names_the_missions_history(sol, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    mission = tmp_path / "mission" / "history.sqlite"
    mission.parent.mkdir()
    monkeypatch.setenv("EPEC_HISTORY", str(mission))
    assert run_plain(sol, "--out", tmp_path / "out", "--new-history").exit_code == 0
    assert mission.is_file() and not (tmp_path / "epec-history.sqlite").exists()
    assert "EPEC_HISTORY" in run_plain("--help").stdout


def test_no_targets_file_is_exit_2_unless_monitor(sol, tmp_path):
    """No targets file meant monitoring, silently, exit 0."""
    (sol / "targets.yaml").unlink()
    history = tmp_path / "h.sqlite"
    refused = run(sol, "--out", tmp_path / "out", "--history", history)
    assert refused.exit_code == 2
    assert refused.stderr.strip() == (f"epec-correct: {sol / 'targets.yaml'}: no targets file: "
                                      "give --targets FILE, or --monitor to measure the sol "
                                      "only (no commands)")
    assert not history.exists() and not (tmp_path / "out").exists()
    monitored = run(sol, "--out", tmp_path / "out", "--history", history, "--monitor")
    assert monitored.exit_code == 0, monitored.stderr
    assert "monitoring" in monitored.stdout
    assert not list((tmp_path / "out" / "uplink").glob("*.yaml"))
    with History.open(history) as h:
        assert len(h.observations("MER1")) == 3


def test_monitor_reads_no_targets_and_refuses_targets(sol, tmp_path):
    history = tmp_path / "h.sqlite"
    monitored = run(sol, "--out", tmp_path / "out", "--history", history, "--monitor")
    assert monitored.exit_code == 0 and "monitoring" in monitored.stdout
    assert not list((tmp_path / "out" / "uplink").glob("*.yaml"))
    both = run(sol, "--targets", sol / "targets.yaml", "--monitor", "--history", history)
    assert both.exit_code == 2 and "--monitor" in both.stderr


def test_operator_is_recorded_as_prepared_by(sol, tmp_path, monkeypatch):
    out = tmp_path / "out"
    assert run(sol, "--out", out, "--history", tmp_path / "h.sqlite",
               "--operator", "alice").exit_code == 0
    docs = [read_uplink(p) for p in sorted((out / "uplink").glob("*.yaml"))]
    assert len(docs) == 3 and {d.prepared_by for d in docs} == {"alice"}
    monkeypatch.setenv("LOGNAME", "carol")
    monkeypatch.setenv("USER", "carol")
    assert run(sol, "--out", out, "--history", tmp_path / "h.sqlite").exit_code == 0
    assert read_uplink(out / "uplink" / "MER1_sol0698_T1.yaml").prepared_by == "carol"


def test_json_is_always_a_list_of_sols(sol, tmp_path):
    one = run(sol, "--out", tmp_path / "out", "--history", tmp_path / "h.sqlite", "--json")
    assert one.exit_code == 0
    payload = json.loads(one.stdout)
    assert isinstance(payload, list) and len(payload) == 1 and payload[0]["sol"] == 698
    missing = run(tmp_path / "nope", "--history", tmp_path / "h.sqlite", "--json")
    assert missing.exit_code == 2
    (error,) = json.loads(missing.stdout)
    assert "does not exist" in error["error"]
    bad_config = tmp_path / "bad.yaml"
    bad_config.write_text("checks: {max_correction_m: 30}\n")
    usage = run(sol, "--config", bad_config, "--history", tmp_path / "h.sqlite", "--json")
    assert usage.exit_code == 2
    assert "did you mean millimetres" in json.loads(usage.stdout)[0]["error"]


def test_each_target_gets_its_own_pair_one_to_one(sol, tmp_path):
    """Nearest-target association gave T2 both T1's pair and its own, leaving T1 without a
    command (issue 12 item 5): pairs and targets are associated one to one."""
    (p1, a1, _), (p2, a2, _), (p3, a3, _) = nearby_targets(3)
    u = (p2 - p1) / np.linalg.norm(p2 - p1)
    # T1's pair is imaged 17 mm from T1 but only 13 mm from T2 (whose own pair is 17 mm off)
    write_targets(sol, [("T1", p1 - 0.017 * u, a1), ("T2", p1 + 0.013 * u, a2),
                        ("T3", p3, a3)])
    out = tmp_path / "out"
    result = run(sol, "--out", out, "--history", tmp_path / "h.sqlite")
    assert result.exit_code == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert [len(t["observations"]) for t in summary["targets"]] == [2, 2, 2]
    assert {o["target_id"] for o in summary["observations"]} == {"T1", "T2", "T3"}


def test_an_ambiguous_association_commands_neither_target(sol, tmp_path):
    (p1, a1, _), (p2, a2, _), (p3, a3, _) = nearby_targets(3)
    u = (p2 - p1) / np.linalg.norm(p2 - p1)
    # T1's pair is 14 mm from T1 and 16 mm from T9: the distances cannot tell
    write_targets(sol, [("T1", p1 - 0.014 * u, a1), ("T9", p1 + 0.016 * u, a1),
                        ("T2", p2, a2), ("T3", p3, a3)])
    out = tmp_path / "out"
    result = run(sol, "--out", out, "--history", tmp_path / "h.sqlite")
    assert result.exit_code == 1
    by_id = {t["id"]: t for t in json.loads((out / "summary.json").read_text())["targets"]}
    for tid in ("T1", "T9"):
        assert by_id[tid]["uplink"] is None
        assert by_id[tid]["reasons"][0].startswith("ambiguous association: pair ")
    assert "target T1: no uplink: ambiguous association" in result.stderr
    assert by_id["T2"]["uplink"] and by_id["T3"]["uplink"]
    # listing the observations decides it
    doc = yaml.safe_load((sol / "targets.yaml").read_text())
    lefts = sorted(p.stem for p in sol.glob("*L0M1.IMG"))
    doc["targets"][0]["observations"] = [lefts[0]]
    (sol / "targets.yaml").write_text(yaml.safe_dump(doc))
    listed = run(sol, "--out", out, "--history", tmp_path / "h.sqlite")
    by_id = {t["id"]: t for t in json.loads((out / "summary.json").read_text())["targets"]}
    assert by_id["T1"]["uplink"] is not None, listed.stderr


def test_a_verification_sol_recorrects_only_above_the_threshold(sol, tmp_path):
    """Sol 701 wrote new uplinks with 23.5 mm corrections beside a 0.64 mm final error
    (issue 12 item 7): it leads with the final error and re-corrects only above
    verification.recorrect_threshold_m, labelled as a re-correction."""
    out, history = tmp_path / "out698", tmp_path / "h.sqlite"
    assert run(sol, "--out", out, "--history", history).exit_code == 0
    t1 = read_uplink(out / "uplink" / "MER1_sol0698_T1.yaml")
    later = tmp_path / "sol0701"
    later.mkdir()
    # the hardware 0.3 mm further off than on sol 698: a final error well above the
    # smallest threshold allowed (10 um) whatever the detector's accuracy (without the
    # drift it measured 0.01 mm once the detector modelled the illumination per sector)
    drifted = tuple(np.asarray(OFFSET_M) + (0.0003, 0.0, 0.0))
    write_pair(later, PairSpec(tuple(t1.command.joints_rad), drifted), index=0, sol=701)
    original = yaml.safe_load((sol / "targets.yaml").read_text())
    write_targets(later, [t for t in original["targets"] if t["id"] == "T1"])
    within = run(later, "--out", tmp_path / "out701", "--history", history)
    assert within.exit_code == 0, within.stderr
    assert within.stdout.startswith("MER1 sol 701: final error T1 ")
    assert "1 within the re-correction threshold, 0 re-correction uplinks" in within.stdout
    assert not list((tmp_path / "out701" / "uplink").glob("*.yaml"))
    report = (tmp_path / "out701" / "report.html").read_text()
    assert report.index("Verification of earlier commands") < report.index("Targets and")

    measured = json.loads((tmp_path / "out701" / "summary.json").read_text())
    final_m = measured["verifications"][0]["final_error_norm_m"]
    strict = tmp_path / "strict.yaml"      # a threshold below the measured final error
    strict.write_text(yaml.safe_dump({"verification": {"recorrect_threshold_m": 0.5 * final_m}}))
    again = run(later, "--out", tmp_path / "out701b", "--history", history, "--config", strict)
    assert again.exit_code == 0, again.stderr
    assert "0 within the re-correction threshold, 1 re-correction uplink" in again.stdout
    assert "target T1: re-correction: final error" in again.stderr
    doc = read_uplink(tmp_path / "out701b" / "uplink" / "MER1_sol0701_T1.yaml")
    assert doc.correction.recorrection.of_sol == 698
    assert doc.correction.recorrection.of_uplink_digest == t1.digest
    assert doc.correction.recorrection.final_error_m > 1e-5
    summary = json.loads((tmp_path / "out701b" / "summary.json").read_text())
    assert summary["targets"][0]["status"] == "recorrection"
