"""The synthetic rover's hardware prior in the calibration error model's parameters.

The rover (:mod:`epec_ground.sim.rover`) draws its hardware from one Table II error set
(:mod:`epec_ground.sim.perturb`): DH ``a``, ``d`` and joint offsets of the arm, and the
perturbed eye's pose, focal lengths and image centre; twists, base pose, sag compliance and
the other eye are exact. :func:`rover_prior_sigma` states exactly that prior on the
parameters of :class:`epec_ground.calibration.error_model.ErrorModel` (zero for what the rover
does not perturb), so that the benchmark's uncertainty statement rests on the rover's true
prior rather than on the configuration's default.
"""

from __future__ import annotations

import numpy as np

from epec_ground.sim.perturb import ErrorSet


def rover_prior_sigma(error_model, error_set: ErrorSet, perturbed_eye: str = "RIGHT"
                      ) -> np.ndarray:
    """(P,) 1-sigma per ``error_model.names`` entry of the rover's hardware draw."""
    eye = perturbed_eye.lower()
    families = {
        "arm.theta_offset_rad": error_set.joint_angle_sigma_rad,
        "arm.a_m": error_set.link_length_sigma_m,
        "arm.d_m": error_set.link_length_sigma_m,
        f"{eye}.position_m": error_set.camera_position_sigma_m,
        f"{eye}.rotation_rad": error_set.camera_rotation_sigma_rad,
        f"{eye}.d_hs_px": error_set.focal_length_sigma_px,
        f"{eye}.d_vs_px": error_set.focal_length_sigma_px,
        f"{eye}.d_hc_px": error_set.pixel_center_sigma_px,
        f"{eye}.d_vc_px": error_set.pixel_center_sigma_px,
    }
    return np.array([families.get(name.split("[")[0], 0.0) for name in error_model.names])


def rover_prior_cov(error_model, error_set: ErrorSet, perturbed_eye: str = "RIGHT"
                    ) -> np.ndarray:
    """``diag(rover_prior_sigma**2)`` over the model's free parameters."""
    sigma = rover_prior_sigma(error_model, error_set, perturbed_eye)
    return np.diag(np.where(error_model.free, sigma, 0.0) ** 2)
