"""The threshold tuner (paper §3.2, Table I) and ``epec-tune`` on small labelled sets."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from epec_ground.base.errors import InputError
from epec_ground.cli.tune import main
from epec_ground.config import EpecConfig, load_config
from epec_ground.fiducial.tune import (
    LabelledSet,
    apply_thresholds,
    load_labelled,
    passes,
    tune_thresholds,
)


def _set(rows):
    correct = np.array([r[0] for r in rows])
    names = ("score", "contrast", "aspect_error", "ray_gap_m")
    return LabelledSet(correct, {n: np.array([r[i + 1] for r in rows], float)
                                 for i, n in enumerate(names)})


def test_contrast_and_ray_gap_separate_what_score_cannot():
    rng = np.random.default_rng(0)
    good = [(True, rng.uniform(1, 2), rng.uniform(0.6, 1.5), rng.uniform(0, 0.05),
             rng.uniform(0, 0.002)) for _ in range(150)]
    bad_contrast = [(False, rng.uniform(1, 2), rng.uniform(0.0, 0.4), rng.uniform(0, 0.05),
                     rng.uniform(0, 0.002)) for _ in range(100)]
    bad_gap = [(False, rng.uniform(1, 2), rng.uniform(0.6, 1.5), rng.uniform(0, 0.05),
                rng.uniform(0.004, 0.02)) for _ in range(100)]
    labelled = _set(good + bad_contrast + bad_gap)
    result = tune_thresholds(labelled)
    assert result.true_positives == 150 and result.false_positives == 0
    assert result.thresholds["score"] is None and result.thresholds["aspect_error"] is None
    assert 0.4 <= result.thresholds["contrast"] <= 0.6
    assert 0.002 <= result.thresholds["ray_gap_m"] <= 0.004
    assert passes(labelled, result.thresholds).sum() == 150


def test_false_positives_are_kept_under_one_percent_at_the_cost_of_detections():
    rng = np.random.default_rng(1)
    # overlapping classes: no threshold is perfect
    good = [(True, 1.5, c, 0.01, np.nan) for c in rng.normal(1.0, 0.3, 400)]
    bad = [(False, 1.5, c, 0.01, np.nan) for c in rng.normal(0.3, 0.2, 400)]
    labelled = _set(good + bad)
    result = tune_thresholds(labelled, max_false_positive_rate=0.01)
    assert result.false_positive_rate < 0.01
    looser = {"contrast": result.thresholds["contrast"] - 0.05}
    assert (passes(labelled, looser) & ~labelled.correct).sum() >= result.false_positives
    assert 0.5 < result.detection_rate < 1.0
    # the threshold is the loosest meeting the limit: one candidate looser breaks it
    values = np.sort(labelled.metrics["contrast"])
    below = values[values < result.thresholds["contrast"]][-1]
    loosest = passes(labelled, {"contrast": below - 1e-12})
    assert (loosest & ~labelled.correct).sum() >= 0.01 * labelled.negatives


def test_thresholds_are_written_into_the_configuration():
    config = apply_thresholds(EpecConfig(), {"score": 1.2, "contrast": None,
                                             "aspect_error": 0.1, "ray_gap_m": 0.0025})
    assert config.detector.min_score == 1.2 and config.detector.min_contrast == 0.0
    assert config.detector.max_aspect_error == 0.1
    assert config.checks.max_ray_gap_m == 0.0025


def test_labelled_files_csv_and_yaml(tmp_path):
    csv_path = tmp_path / "tags.csv"
    csv_path.write_text("correct,score,contrast,aspect_ratio,predicted_aspect_ratio\n"
                        "correct,1.8,0.9,0.80,0.82\nincorrect,0.9,0.1,0.5,0.82\n"
                        "yes,1.7,1.1,0.81,0.8\n", encoding="utf-8")
    labelled = load_labelled(csv_path)
    assert labelled.correct.tolist() == [True, False, True]
    assert labelled.metrics["aspect_error"][1] == pytest.approx(abs(0.5 / 0.82 - 1))
    yaml_path = tmp_path / "tags.yaml"
    yaml_path.write_text(yaml.safe_dump({"detections": [
        {"correct": True, "contrast": 0.9}, {"correct": False, "contrast": 0.2}]}))
    assert load_labelled(yaml_path).positives == 1
    bad = tmp_path / "bad.csv"
    bad.write_text("correct,score\nmaybe,1.0\n", encoding="utf-8")
    with pytest.raises(InputError, match=r"bad.csv: row 1: label must be correct/incorrect"):
        load_labelled(bad)


def test_epec_tune_writes_a_loadable_configuration(tmp_path):
    rng = np.random.default_rng(2)
    lines = ["correct,score,contrast,aspect_error"]
    lines += [f"true,{rng.uniform(1.2, 2)},{rng.uniform(0.5, 1.5)},{rng.uniform(0, 0.05)}"
              for _ in range(60)]
    lines += [f"false,{rng.uniform(0, 1.1)},{rng.uniform(0, 1.5)},{rng.uniform(0, 0.3)}"
              for _ in range(60)]
    tags = tmp_path / "tags.csv"
    tags.write_text("\n".join(lines) + "\n", encoding="utf-8")
    out = tmp_path / "tuned.yaml"
    result = CliRunner().invoke(main, [str(tags), "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    tuned = load_config(out)
    assert 1.1 <= tuned.detector.min_score <= 1.2
    missing = CliRunner().invoke(main, [str(tmp_path / "nope.csv"), "--out", str(out)])
    assert missing.exit_code == 2 and "nope.csv" in missing.output
    neither = CliRunner().invoke(main, ["--out", str(out)])
    assert neither.exit_code == 2
    negative = CliRunner().invoke(main, ["--synthetic", "1", "--seed", "-1", "--out", str(out)])
    assert negative.exit_code == 2 and "x>=0" in negative.output      # not an internal error
