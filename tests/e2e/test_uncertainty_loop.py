"""The stated uncertainty through the whole loop (issue 16): uplinks carry it under their
digest, epec-review re-derives it from the products, the placement check stops a command
that is too uncertain, and epec-trend sets it beside the verified final error."""

from __future__ import annotations

import json

import pytest
import yaml
from click.testing import CliRunner

from epec_ground.cli.correct import main as correct_main
from epec_ground.cli.review import main as review_main
from epec_ground.cli.trend import main as trend_main
from epec_ground.uncertainty import radial_quantile
from epec_ground.uplink import read_uplink


def _uplinks(folder):
    return sorted(p for p in (folder / "uplink").glob("*.yaml")
                  if not p.name.endswith(".approval.yaml"))


def test_every_uplink_states_its_uncertainty_and_review_re_derives_it(mission_loop):
    paths = _uplinks(mission_loop.out_698) + _uplinks(mission_loop.out_699)
    assert paths
    summary_targets = {t["id"]: t for t in mission_loop.summary_698["targets"]}
    for path in paths:
        doc = read_uplink(path)
        u = doc.to_dict()["uncertainty"]
        assert set(u) == {"placement_cov_m2", "placement_p95_m", "terms_p95_m"}
        assert set(u["terms_p95_m"]) == {"detection", "locality", "calibration"}
        # the stated radius is the 95 % radius of the stated covariance (recomputed here)
        assert u["placement_p95_m"] == pytest.approx(radial_quantile(u["placement_cov_m2"]),
                                                     rel=1e-6)
        # given the measured correction the total can be below the prior's locality
        # alone; on this seeded mission it never exceeds the prior-predictive combination
        # of the terms (a measured outcome, not a theorem: a surprising correction could)
        prior_m = sum(v ** 2 for v in u["terms_p95_m"].values()) ** 0.5
        assert 0 < u["placement_p95_m"] <= prior_m * (1 + 1e-9), (path.name, prior_m)
        check = next(c for c in doc.checks if c.name == "placement_uncertainty")
        assert check.passed and check.value == u["placement_p95_m"]
        if doc.sol == 698:
            assert summary_targets[doc.target_id]["placement_p95_m"] == u["placement_p95_m"]
    # at the target the move is small: the locality term shrinks
    first = {read_uplink(p).target_id: read_uplink(p) for p in _uplinks(mission_loop.out_698)}
    again = {read_uplink(p).target_id: read_uplink(p) for p in _uplinks(mission_loop.out_699)}
    common = sorted(set(first) & set(again))
    assert common
    shrunk = [again[t].uncertainty.terms_p95_m.locality < first[t].uncertainty.terms_p95_m.locality
              for t in common]
    assert sum(shrunk) >= 0.8 * len(common)
    obs = mission_loop.summary_698["observations"][0]["fiducial"]
    assert len(obs["left_sigma_px"]) == 2 and min(obs["left_sigma_px"]) > 0

    runner = CliRunner()
    result = runner.invoke(review_main, [str(paths[0]), "--history",
                                         str(mission_loop.history_path), "--config",
                                         str(mission_loop.config_path), "--json"])
    (review,) = json.loads(result.output)        # a list, one item per UPLINK
    mine = next(c for c in review["checks"] if c["name"] == "placement_uncertainty")
    assert mine["passed"] and mine["value"] == read_uplink(paths[0]).uncertainty.placement_p95_m
    assert "largest term" in mine.get("detail", "")


def test_the_placement_check_stops_a_command_that_is_too_uncertain(mission_loop, tmp_path):
    strict = tmp_path / "strict.yaml"
    config = yaml.safe_load(mission_loop.config_path.read_text())
    config["checks"]["max_placement_p95_m"] = 0.0005
    strict.write_text(yaml.safe_dump(config))
    out = tmp_path / "out"
    result = CliRunner().invoke(correct_main, [
        str(mission_loop.folder / "downlink" / "sol0698"), "--out", str(out), "--history",
        str(tmp_path / "h.sqlite"), "--new-history", "--config", str(strict)])
    summary = json.loads((out / "summary.json").read_text())
    stated = {t["id"]: t["placement_p95_m"] for t in summary["targets"]}
    too_uncertain = {t for t, r in stated.items() if r is not None and r > 0.0005}
    assert too_uncertain, "the stand-off commands state more than 0.5 mm"
    assert result.exit_code == 1
    written = {read_uplink(p).target_id for p in _uplinks(out)}
    assert not (written & too_uncertain)
    reasons = {t["id"]: " ".join(t["reasons"]) for t in summary["targets"]}
    assert all("placement_uncertainty" in reasons[t] for t in too_uncertain)


def test_trend_sets_the_stated_radius_beside_the_verified_error(mission_loop, tmp_path):
    out = tmp_path / "trend"
    result = CliRunner().invoke(trend_main, ["--history", str(mission_loop.history_path),
                                             "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    rows = data["placement_uncertainty"]
    verified = {v.target_id for v in mission_loop.first.placements}
    assert {r["target_id"] for r in rows} == verified
    assert all(r["sol"] == 699 and r["uplink_sol"] == 698 for r in rows)
    # each row: the radius the sol-698 uplink states and the error sol 699 verified
    stated = {read_uplink(p).target_id: read_uplink(p).uncertainty.placement_p95_m
              for p in _uplinks(mission_loop.out_698)}
    verified_m = {v["target_id"]: v["final_error_norm_m"]
                  for v in mission_loop.summary_699["verifications"]}
    for r in rows:
        assert r["stated_p95_m"] == pytest.approx(stated[r["target_id"]], rel=1e-12)
        assert r["final_error_m"] == pytest.approx(verified_m[r["target_id"]], rel=1e-12)
    assert (out / "uncertainty.png").stat().st_size > 1000


def test_review_re_derivation_catches_an_understated_radius(mission_loop, tmp_path):
    """An uplink whose uncertainty was rewritten smaller (digest recomputed, so the digest
    check passes) fails review: the radius re-derived from the products differs."""
    from epec_ground.config import load_config
    from epec_ground.history import History
    from epec_ground.review import review_uplink
    from epec_ground.uplink import write_uplink

    source = _uplinks(mission_loop.out_698)[0]
    doc = read_uplink(source).to_dict()
    doc.pop("digest")
    doc["uncertainty"]["placement_cov_m2"] = [[v / 4 for v in row]
                                              for row in doc["uncertainty"]["placement_cov_m2"]]
    doc["uncertainty"]["placement_p95_m"] /= 2
    edited = write_uplink(tmp_path / source.name, doc)
    with History.open(mission_loop.history_path, create=False) as history:
        result = review_uplink(edited, history=history,
                               config=load_config(mission_loop.config_path))
    check = next(c for c in result.checks if c.name == "placement_uncertainty")
    assert not check.passed and "re-derived" in check.detail and "the file states" in check.detail
