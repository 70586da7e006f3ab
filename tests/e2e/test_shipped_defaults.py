"""The loop once under the shipped defaults (issue 28): no ``EPEC_CONFIG``, no ``--config``.

Every other end-to-end test states its own configuration (or gets the placement limit the
simulated hardware needs); a default that refuses every command went unnoticed there. Here
sol 100 of the shared rendered mission goes through ``epec-correct``, ``epec-review
--approve`` and the rover with ``EpecConfig()`` alone: each target is commanded exactly when
its stated 95 % radius is within the default placement limit (``checks.max_placement_p95_m``
unset: the vehicle's placement requirement), the uplinks
pass review and approval, and the executed commands land within their stated radius and
far closer than the uncorrected arm.
"""

from __future__ import annotations

import json

from click.testing import CliRunner

from epec_ground.arm import load_arm
from epec_ground.checks import placement_limit_m
from epec_ground.cli.review import main as review_main
from epec_ground.config import EpecConfig, config_sha256, load_config
from epec_ground.sim.rover import SyntheticRover
from epec_ground.uplink import approval_path_for, read_approval, read_uplink
from tests.e2e.test_hardening import correct_in_process, mission  # noqa: F401 (fixture)


def test_the_loop_under_the_shipped_defaults(mission, tmp_path, monkeypatch):  # noqa: F811
    monkeypatch.delenv("EPEC_CONFIG", raising=False)
    defaults = EpecConfig()
    assert config_sha256(load_config(None)) == config_sha256(defaults)
    # the default: the vehicle's placement requirement (MER1: 10 mm), unless a mission sets it
    limit_m = placement_limit_m(defaults.checks, load_arm("MER1"))
    assert limit_m is not None and limit_m > 0
    out, history = tmp_path / "out", tmp_path / "history.sqlite"
    run = correct_in_process(mission.copy(100, tmp_path / "sol0100"), "--out", out,
                             "--history", history, "--operator", "alice")
    summary = json.loads((out / "summary.json").read_text())
    assert all(o["status"] == "accepted" for o in summary["observations"]), run.stderr
    stated = {}
    for t in summary["targets"]:
        reasons = " ".join(t["reasons"])
        radius_m = t["placement_p95_m"]
        if t["uplink"] is None:          # refused: by the placement limit alone
            assert reasons.startswith("placement_uncertainty"), t
            assert float(reasons.split()[1]) * 1e-3 > limit_m, t
        else:
            doc = read_uplink(out / t["uplink"])
            assert radius_m == doc.uncertainty.placement_p95_m <= limit_m, t
            assert doc.provenance.config_sha256 == config_sha256(defaults)
            stated[t["id"]] = radius_m
    assert run.code == (0 if len(stated) == len(summary["targets"]) else 1), run.stderr
    uplinks = sorted((out / "uplink").glob("MER1_sol0100_*.yaml"))
    assert {read_uplink(p).target_id for p in uplinks} == set(stated)
    for path in uplinks:
        review = CliRunner().invoke(review_main, [str(path), "--history", str(history),
                                                  "--approve", "--reviewer", "bob"])
        assert review.exit_code == 0, review.output
        assert "GO — " in review.output and "APPROVED by bob" in review.output
        assert read_approval(approval_path_for(path)).reviewer == "bob"
    truth = mission.root / "truth" / "truth_100.yaml"
    placed = SyntheticRover.from_truth(truth).execute(uplinks, truth).placements
    for p in placed:
        assert p.final_error_m <= stated[p.target_id], (p.target_id, p.final_error_m)
        assert p.final_error_m < 0.3 * p.uncorrected_error_m
