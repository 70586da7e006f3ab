"""An operator's shift (issue 27): what ``epec-correct`` says must be what happened, at a
glance: verification without the calibration, a final error above the re-correction
threshold while monitoring, the other rover's products, a mistyped target, the first sol's
vicinity, the report's headline, and one result line per sol as it finishes."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import yaml

from epec_ground.uplink import read_uplink
from tests.cli.test_correct import OFFSET_M, run, sol, sol_template  # noqa: F401 (fixtures)
from tests.e2e.synthetic import PairSpec, write_pair, write_targets


def _verification_sol(sol, tmp_path, drift_m=(0.0, 0.0, 0.0)):  # noqa: F811
    """Sol 698 commanded (three uplinks), then sol 701 imaging the arm at T1's command."""
    out, history = tmp_path / "out698", tmp_path / "h.sqlite"
    assert run(sol, "--out", out, "--history", history).exit_code == 0
    t1 = read_uplink(out / "uplink" / "MER1_sol0698_T1.yaml")
    later = tmp_path / "sol0701"
    later.mkdir()
    offset = tuple(np.asarray(OFFSET_M) + np.asarray(drift_m))
    write_pair(later, PairSpec(tuple(t1.command.joints_rad), offset), index=0, sol=701)
    original = yaml.safe_load((sol / "targets.yaml").read_text())
    write_targets(later, [t for t in original["targets"] if t["id"] == "T1"])
    return later, history


def test_a_verification_judged_by_its_nominal_correction_is_still_a_verification(
        sol, tmp_path):  # noqa: F811
    """T1 verified at 0.026 mm, yet "no_command" (correction_magnitude 38.02 mm: a command
    made with a calibration, verified without --calibration) and exit 1; the headline
    said "4 pairs, 3 accepted" beside 4 final errors."""
    later, history = _verification_sol(sol, tmp_path)
    small = tmp_path / "small-limit.yaml"      # the nominal correction (5.4 mm) over it
    small.write_text(yaml.safe_dump({"checks": {"max_correction_m": 0.003}}))
    out = tmp_path / "out701"
    result = run(later, "--out", out, "--history", history, "--config", small)
    assert result.exit_code == 0, result.stderr
    assert "1 pair, 0 accepted, 1 for verification only" in result.stdout
    assert "1 within the re-correction threshold" in result.stdout
    assert "used for verification only" in result.stderr
    summary = json.loads((out / "summary.json").read_text())
    (target,) = summary["targets"]
    assert target["status"] == "verified" and target["verified_final_error_m"] is not None
    assert any("--calibration" in r for r in target["reasons"])
    monitored = run(later, "--monitor", "--out", tmp_path / "m701", "--history", history,
                    "--config", small)
    assert monitored.exit_code == 0, monitored.stderr
    assert "1 pair, 0 accepted, 1 for verification only" in monitored.stdout


def test_monitoring_a_final_error_above_the_threshold_says_so_and_exits_1(
        sol, tmp_path):  # noqa: F811
    later, history = _verification_sol(sol, tmp_path, drift_m=(0.0003, 0.0, 0.0))
    strict = tmp_path / "strict.yaml"
    strict.write_text(yaml.safe_dump({"verification": {"recorrect_threshold_m": 1e-5}}))
    result = run(later, "--monitor", "--out", tmp_path / "m701", "--history", history,
                 "--config", strict)
    assert result.exit_code == 1, result.stderr
    assert "(above the 0.01 mm re-correction threshold)" in result.stdout
    assert "target T1: final error" in result.stderr
    assert "is above verification.recorrect_threshold_m 0.01 mm" in result.stderr
    assert "--monitor makes no command" in result.stderr
    report = (tmp_path / "m701" / "report.html").read_text()
    assert "above: re-correct" in report


def test_the_other_rovers_products_are_named_as_such(sol, tmp_path):  # noqa: F811
    result = run(sol, "--vehicle", "MER2", "--history", tmp_path / "h.sqlite",
                 "--out", tmp_path / "o")
    assert result.exit_code == 2
    assert "the products are MER1, not MER2 (--vehicle MER2): 6 products, none of MER2" \
        in result.stderr
    assert "unreadable" not in result.stderr


def test_a_mistyped_target_says_where_the_nearest_pair_went(sol, tmp_path):  # noqa: F811
    doc = yaml.safe_load((sol / "targets.yaml").read_text())
    doc["targets"][2]["position_m"][0] += 5.0           # T3 typed 5 m off
    (sol / "targets.yaml").write_text(yaml.safe_dump(doc))
    out = tmp_path / "out"
    result = run(sol, "--out", out, "--history", tmp_path / "h.sqlite")
    assert result.exit_code == 1
    by_id = {t["id"]: t for t in json.loads((out / "summary.json").read_text())["targets"]}
    reason = by_id["T3"]["reasons"][0]
    assert reason.startswith("no observation within pairing.association_radius_m")
    assert "m away and went to target T" in reason and "mistyped" in reason


def test_the_first_sol_shows_vicinity_na_never_a_pass(sol, tmp_path):  # noqa: F811
    out = tmp_path / "out"
    result = run(sol, "--out", out, "--history", tmp_path / "h.sqlite")
    assert result.exit_code == 0, result.stderr        # n/a does not by itself reject
    summary = json.loads((out / "summary.json").read_text())
    for observation in summary["observations"]:
        (vicinity,) = [c for c in observation["checks"] if c["name"] == "vicinity"]
        assert vicinity["passed"] is None and "n/a: too few neighbours" in vicinity["detail"]
    doc = read_uplink(out / "uplink" / "MER1_sol0698_T1.yaml")
    assert [c.passed for c in doc.checks if c.name == "vicinity"] == [None]
    report = (out / "report.html").read_text()
    assert '<span class="badge warn">n/a</span>' in report
    assert "no history nearby" not in report


def test_the_report_leads_with_the_headline_and_shows_full_product_ids(
        sol, tmp_path):  # noqa: F811
    later, history = _verification_sol(sol, tmp_path)
    out = tmp_path / "out701"
    assert run(later, "--out", out, "--history", history).exit_code == 0
    report = (out / "report.html").read_text()
    assert report.index("At a glance") < report.index("Verification of earlier commands") \
        < report.index("Stereo pairs")
    assert "image error" not in report
    summary = json.loads((out / "summary.json").read_text())
    for item in summary["verifications"]:
        assert item["left_product_id"] in report and item["right_product_id"] in report
    first = (tmp_path / "out698" / "report.html").read_text()
    assert "error before correction (mm)<br><span class=muted>= |correction|" in first
    assert "imaged at stand-off" in first


def test_each_sol_is_finished_and_reported_before_the_next_is_measured(
        sol, tmp_path):  # noqa: F811
    from epec_ground.config import load_config
    from epec_ground.history import History
    from epec_ground.pipeline import SolJob, process_sols

    second = tmp_path / "sol0699"
    shutil.copytree(sol, second)
    events = []
    # one sol twice, each into its own folder (two copies into one folder are refused)
    jobs = [SolJob(str(d), out_dir=str(tmp_path / "out" / d.name)) for d in (sol, second)]
    with History.open(tmp_path / "h.sqlite", create=True) as history:
        process_sols(jobs, "MER1", load_config(None), history,
                     on_measured=lambda job, item: events.append(("measured", job.downlink_dir)),
                     on_finished=lambda item: events.append(("finished", item.out_dir.name)))
    assert [kind for kind, _ in events] == ["measured", "finished", "measured", "finished"]


@pytest.mark.parametrize("errors", [2, 3])
def test_the_targets_validator_reports_every_problem_at_once(tmp_path, errors):
    from epec_ground.base.errors import InputError
    from epec_ground.downlink.targets import load_targets

    targets = [{"id": "T1", "position_m": [1, 0, 0], "approach": [0, 0, 2]},
               {"id": "T2", "position_m": [1, 0], "tool": "MB"},
               {"id": "T3", "position_m": [1, 0, 0], "tooll": "MB"}][:errors]
    path = tmp_path / "targets.yaml"
    path.write_text(yaml.safe_dump({"schema": "epec-targets/1", "vehicle": "MER1",
                                    "targets": targets}))
    with pytest.raises(InputError) as caught:
        load_targets(path)
    message = str(caught.value)
    assert f"{errors} problems" in message
    assert "targets.0.approach" in message and "targets.1.position_m" in message
    if errors == 3:
        assert "targets.2.tooll: unknown key (did you mean 'tool'?)" in message


def test_review_shows_who_prepared_it_units_and_never_cuts_a_reason(tmp_path):
    import re

    from click.testing import CliRunner

    from epec_ground.cli.review import main as review_main
    from tests.cli.test_review import make_uplink

    folder = tmp_path / ("a-folder-with-a-long-name-" * 4)
    folder.mkdir()
    uplink = make_uplink(folder / "MER1_sol0698_T1.yaml", prepared_by="alice")
    history = folder / "history-that-is-not-there.sqlite"
    piped = CliRunner().invoke(review_main, [str(uplink), "--history", str(history)])
    assert piped.exit_code == 1
    assert "prepared by alice" in piped.stdout
    assert "WARNING — DO NOT UPLINK" in piped.stdout
    box = piped.stdout[piped.stdout.index("WARNING — DO NOT UPLINK"):]
    squashed = re.sub(r"[\s│]", "", box)
    assert re.sub(r"\s", "", f"history {history} not found: earlier corrections not compared") \
        in squashed                                   # wrapped in the box, not cut
    (out,) = json.loads(CliRunner().invoke(review_main, [str(uplink), "--json"]).stdout)
    units = {c["name"]: c["unit"] for c in out["checks"]}
    assert units["observation"] == "m" and units["joint_branch"] == "rad"
    assert units["designated_point"] == "m"


def test_review_names_the_recorrected_command_and_its_measured_final_error():
    from types import SimpleNamespace

    from epec_ground.cli.review import _provenance_lines

    again = SimpleNamespace(of_sol=698, of_uplink_digest="sha256:" + "a" * 64,
                            final_error_m=0.0040512)
    doc = SimpleNamespace(prepared_by="bob", correction=SimpleNamespace(recorrection=again))
    lines = _provenance_lines(doc)
    assert lines[0] == "prepared by bob"
    assert lines[1].startswith("re-correction of the command of sol 698 (digest sha256:aaaa")
    assert lines[1].endswith("final error measured there 4.05 mm")


def test_epec_calibrate_on_a_one_sol_history_prints_no_matplotlib_warning(
        sol, tmp_path):  # noqa: F811
    import warnings

    from click.testing import CliRunner

    from epec_ground.cli.calibrate import main as calibrate_main

    history = tmp_path / "h.sqlite"
    assert run(sol, "--out", tmp_path / "out", "--history", history).exit_code == 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")          # a UserWarning would end the run
        result = CliRunner().invoke(calibrate_main, ["--history", str(history), "--vehicle",
                                                     "MER1", "--out", str(tmp_path / "cal"),
                                                     "--json"])
    assert result.exit_code == 1, result.output      # written, not usable: one sol
    assert "Warning" not in result.stderr and "internal error" not in result.stderr
    assert json.loads(result.stdout)["usable"] is False
