"""epec-trend --calibration: the calibrated prediction residual per sol, recalibration due."""

from __future__ import annotations

import numpy as np
from click.testing import CliRunner

from epec_ground.calibration.drift import calibration_residuals
from epec_ground.calibration.file_format import read_calibration
from epec_ground.calibration.run import calibrate
from epec_ground.cli.trend import main as trend_main
from epec_ground.config import EpecConfig
from epec_ground.history import History
from epec_ground.sim.rover import SyntheticRover

from .helpers import data_from, error_model, poses, write_history


def test_a_bumped_arm_after_the_calibration_is_flagged(tmp_path):
    rover = SyntheticRover("MER1", "combined1", seed=9)
    em = error_model(rover)
    truth = np.random.default_rng(3).normal(size=em.size) * em.prior_sigma * em.free
    sols, joints, gravity = poses(rover, range(500, 506), 8)
    bumped = truth.copy()
    bumped[em.index("arm.theta_offset_rad[2]")] += np.radians(0.2)   # from sol 505 on
    before = data_from(em, truth, sols, joints, gravity, 0.05, noise_px=0.05, seed=1)
    after = data_from(em, bumped, sols, joints, gravity, 0.05, noise_px=0.05, seed=1)
    late = sols >= 505
    px = np.where(late[:, None, None], after.pixels_px, before.pixels_px)
    data = type(before)("MER1", sols, joints, gravity, px, before.sigma_px, before.product_ids)
    history = write_history(tmp_path / "h.sqlite", em, data)
    first = data.subset(~late)
    outcome = calibrate(first, rover.nominal_arm, em.cameras["left"], em.cameras["right"],
                        EpecConfig(), tmp_path / "cal")
    doc = read_calibration(outcome.path)
    with History.open(history, create=False) as h:
        rows = calibration_residuals(h, doc, rover.nominal_arm)
    by_sol = {r.sol: r for r in rows}
    assert [r.sol for r in rows if r.recalibrate] == [505]
    assert all(by_sol[s].fitted and not by_sol[s].recalibrate for s in range(500, 505))
    assert by_sol[505].rms_px > 5 * by_sol[504].rms_px
    assert all(r.rms_px < r.nominal_rms_px for r in rows)
    result = CliRunner().invoke(trend_main, ["--history", str(history), "--out",
                                             str(tmp_path / "trend"), "--calibration",
                                             str(outcome.path)])
    assert result.exit_code == 0, result.output
    assert "recalibration due: sol 505" in result.output
    # fitted here through the API, never recorded: epec-correct would refuse it, said
    assert f"is not recorded in {history}: epec-correct would not use it" in result.stderr
    assert "is not usable" not in result.stderr
    other = CliRunner().invoke(trend_main, ["--history", str(history), "--out",
                                            str(tmp_path / "t2"), "--calibration",
                                            str(outcome.path), "--vehicle", "MER2"])
    assert other.exit_code == 2 and "calibration is for MER1, not MER2" in other.stderr
    assert (tmp_path / "trend" / "calibration.png").stat().st_size > 1000
    # a calibration file that cannot be read or verified leaves no output behind (SPEC §4)
    edited = tmp_path / "edited.yaml"
    edited.write_bytes(outcome.path.read_bytes().replace(b"sols:", b"sols: ", 1))
    for bad in (tmp_path / "missing.yaml", edited):
        out = tmp_path / f"trend-{bad.stem}"
        refused = CliRunner().invoke(trend_main, ["--history", str(history), "--out", str(out),
                                                  "--calibration", str(bad)])
        assert refused.exit_code == 2 and bad.name in refused.stderr, refused.output
        assert not out.exists()
