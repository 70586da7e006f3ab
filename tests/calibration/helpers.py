"""Geometry-level histories for the calibration tests: joints and gravity of a synthetic
rover's stand-off poses, pixels from a chosen truth (no rendering)."""

from __future__ import annotations

import numpy as np

from epec_ground.calibration.error_model import ErrorModel
from epec_ground.calibration.fit import CalibrationData
from epec_ground.config import CalibrationConfig
from epec_ground.sim.rover import STANDOFF_M, TILT_SIGMA_RAD, SyntheticRover, gravity_from_tilt


def poses(rover: SyntheticRover, sols, per_sol: int):
    """(sols (N,), joints (N, 5), gravity (N, 3)) of ``per_sol`` stand-off poses a sol, the
    rover parked with a fresh tilt each sol."""
    sol_col, joints, gravity = [], [], []
    for sol in sols:
        rng = np.random.default_rng([rover.seed, 1, sol])
        g = gravity_from_tilt(*rng.normal(0.0, TILT_SIGMA_RAD, 2))
        for t in rover.draw_targets(per_sol, rng):
            standoff = t.designated_position_m - STANDOFF_M * t.approach
            joints.append(rover.nominal_arm.inverse(standoff, t.approach, tool="MB",
                                                    gravity=g))
            gravity.append(g)
            sol_col.append(sol)
    return np.array(sol_col), np.array(joints), np.array(gravity)


def error_model(rover: SyntheticRover, config: CalibrationConfig | None = None) -> ErrorModel:
    return ErrorModel(rover.nominal_arm, rover.nominal_cameras.left,
                      rover.nominal_cameras.right, config or CalibrationConfig())


def data_from(em: ErrorModel, truth_delta, sols, joints, gravity, sigma_px: float,
              noise_px: float = 0.0, seed: int = 0) -> CalibrationData:
    """Pixels of the ring through the truth ``truth_delta`` of ``em``, plus noise."""
    px = em.ring_pixels(truth_delta, joints, gravity)
    px = px + np.random.default_rng(seed).normal(0.0, noise_px, px.shape) * (noise_px > 0)
    n = len(sols)
    return CalibrationData("MER1", sols, joints, gravity, px, np.full((n, 2, 2), sigma_px),
                           tuple((f"L{i}", f"R{i}") for i in range(n)))


def fitted_calibration(sigma_px: float = 0.05):
    """A calibration fitted to five sols of eight noisy ring detections of one rover
    (``SyntheticRover("MER1", "combined1", seed=5)``, sols 300-304), with the truth it was
    fitted to: ``(rover, em, truth, calibrated, (joints, gravity) of the history)``."""
    from epec_ground.calibration.calibrated import Calibrated
    from epec_ground.calibration.fit import fit

    rover = SyntheticRover("MER1", "combined1", seed=5)
    em = error_model(rover)
    sols, joints, gravity = poses(rover, range(300, 305), 8)
    truth = np.random.default_rng(8).normal(size=em.size) * em.prior_sigma * em.free
    data = data_from(em, truth, sols, joints, gravity, sigma_px, noise_px=sigma_px)
    return rover, em, truth, Calibrated.from_fit(em, fit(em, data)), (joints, gravity)


def write_history(path, em: ErrorModel, data: CalibrationData, *, cameras=None,
                  rejected_every: int = 0, measured: bool = False, units=None):
    """A history holding ``data`` as accepted observations (their nominal cameras recorded
    by digest), as epec-correct would have left it. ``measured``: the vision positions and
    corrections are the nominal triangulation of the pixels (else zero corrections);
    ``units(sol)``: the camera and the units (left, right) the sol's labels named."""
    from epec_ground.calibration.calibrated import vision_positions
    from epec_ground.calibration.nominal_digests import camera_sha256
    from epec_ground.history import History, ObservationRecord

    left, right = cameras or (em.cameras["left"], em.cameras["right"])
    shas = (camera_sha256(left), camera_sha256(right))
    kin = em.ring_positions(em.zeros(), data.joints_rad, data.gravity)
    vision = vision_positions(left, right, data.pixels_px) if measured else kin
    with History.open(path) as history:
        for sol in data.sol_list:
            rows = []
            for i in np.flatnonzero(data.sols == sol):
                status = "rejected" if rejected_every and i % rejected_every == 0 else \
                    "accepted"
                rows.append(ObservationRecord(
                    vehicle=data.vehicle, sol=int(sol), sclk_s=None,
                    left_product_id=f"{data.vehicle}_{i}L", right_product_id=f"{data.vehicle}_{i}R",
                    target_id=None, status=status,
                    reasons=("ray_gap 31.2 mm (limit 25 mm)",) if status == "rejected" else (),
                    joints_rad=tuple(data.joints_rad[i]), kinematic_position_m=tuple(kin[i]),
                    vision_position_m=tuple(vision[i]),
                    correction_m=tuple(kin[i] - vision[i]),
                    ray_gap_m=0.0, left_px=tuple(data.pixels_px[i, 0]),
                    right_px=tuple(data.pixels_px[i, 1]), score_left=None, score_right=None,
                    contrast_left=None, contrast_right=None, source_dir="/d",
                    gravity=tuple(data.gravity[i]), left_sigma_px=tuple(data.sigma_px[i, 0]),
                    right_sigma_px=tuple(data.sigma_px[i, 1]), left_camera_sha256=shas[0],
                    right_camera_sha256=shas[1],
                    **({} if units is None else dict(zip(
                        ("camera", "left_serial_number", "right_serial_number"),
                        units(int(sol)), strict=True)))))
            history.record_sol(data.vehicle, int(sol), rows,
                               camera_models={shas[0]: left.to_dict(),
                                              shas[1]: right.to_dict()})
    return path
