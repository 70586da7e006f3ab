"""Errors outside every parametric model in the synthetic rover (issue 29): cyclic encoder
error, sol-to-sol thermal expansion, backlash from the last move; seeded, sized as asked."""

from __future__ import annotations

import numpy as np

from epec_ground.arm import load_arm
from epec_ground.sim.perturb import UnmodelledErrors, draw_unmodelled_errors
from epec_ground.sim.rover import SyntheticRover

Q = np.array([0.1, -0.6, 1.4, 0.3, 0.2])


def _moved_mm(errors, arm, q, **kw) -> float:
    base = arm.forward(q, tool="MB").position
    return float(np.linalg.norm(errors.forward(arm, q, tool="MB", **kw).position - base)) * 1e3


def test_each_kind_is_seeded_and_sized_as_asked():
    arm = load_arm("MER1")
    a, b = draw_unmodelled_errors(3), draw_unmodelled_errors(3)
    assert a.to_dict() == b.to_dict()
    assert draw_unmodelled_errors(4).to_dict() != a.to_dict()
    assert UnmodelledErrors.from_dict(a.to_dict()).to_dict() == a.to_dict()
    rng = np.random.default_rng(0)
    for kind in ("encoder_m", "thermal_m", "backlash_m"):
        sizes = {"encoder_m": 0.0, "thermal_m": 0.0, "backlash_m": 0.0, kind: 8e-5}
        e = draw_unmodelled_errors(5, **sizes)
        moved = [_moved_mm(e, arm, Q + rng.normal(0, 0.3, 5), sol=int(s),
                           previous_rad=Q + rng.normal(0, 0.3, 5)) for s in range(40)]
        # a fraction of a tenth of a millimetre, not nothing, not millimetres
        assert 0.01 < np.median(moved) < 0.2, (kind, np.median(moved))
    none = draw_unmodelled_errors(5, encoder_m=0.0, thermal_m=0.0, backlash_m=0.0)
    assert _moved_mm(none, arm, Q, sol=3, previous_rad=Q - 0.1) == 0.0


def test_backlash_follows_the_last_move_and_thermal_the_sol():
    e = draw_unmodelled_errors(2, encoder_m=0.0, thermal_m=5e-5, backlash_m=5e-5)
    up = e.joint_error_rad(Q, previous_rad=Q - 0.1)
    down = e.joint_error_rad(Q, previous_rad=Q + 0.1)
    np.testing.assert_allclose(up, -down)
    np.testing.assert_allclose(e.joint_error_rad(Q), 0.0)        # no last move: centred
    assert e.thermal_strain(7) == e.thermal_strain(7) != e.thermal_strain(8)
    assert e.thermal_strain(None) == 0.0
    ripple = draw_unmodelled_errors(2, encoder_m=5e-5, thermal_m=0.0, backlash_m=0.0)
    assert not np.allclose(ripple.joint_error_rad(Q), ripple.joint_error_rad(Q + 0.2))


def test_the_rover_applies_them_and_its_truth_keeps_them(tmp_path):
    plain = SyntheticRover("MER1", "combined1", seed=3)
    errors = draw_unmodelled_errors(3, encoder_m=1e-4, thermal_m=1e-4, backlash_m=1e-4)
    rover = SyntheticRover("MER1", "combined1", seed=3, unmodelled=errors)
    rover.sol = plain.sol = 12
    gap = rover.true_pose(Q, Q - 0.05)[:3, 3] - plain.true_pose(Q)[:3, 3]
    assert 1e-6 < np.linalg.norm(gap) < 1e-3
    assert "unmodelled" not in plain.models_truth()
    assert rover.models_truth()["unmodelled"] == errors.to_dict()
