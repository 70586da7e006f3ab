"""The synthetic rover's hardware draw as an error model (paper Table II, §4.2.1).

The parameters :mod:`epec_ground.sim.perturb` perturbs — the DH ``a``, ``d`` and joint
offsets of the five links, and the perturbed eye's rotation, position, focal lengths and
image centre — with the error set's sigmas as the prior. It has the interface of the
calibration error model (``names``, ``prior_sigma``, ``free``, ``apply(delta) -> (arm, left,
right)``), so :mod:`epec_ground.uncertainty` can propagate the rover's true prior: what an
honest statement of uncertainty on the synthetic rover rests on.
"""

from __future__ import annotations

import numpy as np

from epec_ground.sim.perturb import ArmErrors, CameraErrors, ErrorSet

_JOINTS = range(1, 6)
NAMES: tuple[str, ...] = (
    tuple(f"a{j}_m" for j in _JOINTS) + tuple(f"d{j}_m" for j in _JOINTS)
    + tuple(f"theta_offset{j}_rad" for j in _JOINTS)
    + ("camera_rot_x_rad", "camera_rot_y_rad", "camera_rot_z_rad",
       "camera_x_m", "camera_y_m", "camera_z_m",
       "camera_hs_px", "camera_hc_px", "camera_vs_px", "camera_vc_px"))


class TableIIErrorModel:
    """Arm and stereo-pair parameters of one Table II error set (module docstring).

    ``delta`` (25,): ``a`` (5), ``d`` (5), joint offsets (5) of the arm, then the perturbed
    eye's rotation vector (3), centre shift (3), ``d_hs``, ``d_hc``, ``d_vs``, ``d_vc``.
    """

    names = NAMES

    def __init__(self, arm, left, right, error_set: ErrorSet, perturbed_eye: str = "RIGHT"):
        self.arm, self.left, self.right = arm, left, right
        self.perturbed_eye = perturbed_eye.upper()
        es = error_set
        self.prior_sigma = np.array(
            [es.link_length_sigma_m] * 10 + [es.joint_angle_sigma_rad] * 5
            + [es.camera_rotation_sigma_rad] * 3 + [es.camera_position_sigma_m] * 3
            + [es.focal_length_sigma_px, es.pixel_center_sigma_px] * 2)
        self.free = self.prior_sigma > 0

    @classmethod
    def for_rover(cls, rover) -> TableIIErrorModel:
        """The prior of a ``SyntheticRover``'s hardware (its nominal models, its error set)."""
        return cls(rover.nominal_arm, rover.nominal_cameras.left, rover.nominal_cameras.right,
                   rover.error_set, rover.perturbed_eye)

    @staticmethod
    def split(delta) -> tuple[ArmErrors, CameraErrors]:
        d = np.asarray(delta, dtype=float).reshape(len(NAMES))
        return (ArmErrors(d[0:5], d[5:10], d[10:15]),
                CameraErrors(d[15:18], d[18:21], *(np.asarray(v) for v in d[21:25])))

    @staticmethod
    def join(arm_errors: ArmErrors, camera_errors: CameraErrors) -> np.ndarray:
        """The ``delta`` of a rover's drawn errors (the truth, for tests and benchmarks)."""
        c = camera_errors
        return np.concatenate([arm_errors.delta_a_m, arm_errors.delta_d_m,
                               arm_errors.delta_theta_offset_rad, c.rotation_vector_rad,
                               c.position_m, [float(c.d_hs_px), float(c.d_hc_px),
                                              float(c.d_vs_px), float(c.d_vc_px)]])

    def apply(self, delta):
        """``(arm, left, right)`` with the parameters moved by ``delta``."""
        arm_errors, camera_errors = self.split(delta)
        left, right = self.left, self.right
        if self.perturbed_eye == "RIGHT":
            right = camera_errors.apply(right)
        else:
            left = camera_errors.apply(left)
        return arm_errors.apply(self.arm), left, right
