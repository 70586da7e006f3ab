"""Camera, poses and renders for the fiducial tests: the MB face 0.5-1.0 m from the left
front hazcam of Opportunity product 1F483288473EFFCMUFP1214L0M1.IMG (sol 4000)."""

from __future__ import annotations

import numpy as np

from camera_models import load_model
from epec_ground.config import EpecConfig
from epec_ground.sim.conditions import Conditions
from epec_ground.sim.render import face_on_pose, tilted_pose
from epec_ground.sim.scenes import kinematic_error, random_true_pose, render_scene
from tests.conftest import MER_DATA

#: CAHVORE model of the left front hazcam (GEOMETRIC_CAMERA_MODEL of the product).
HAZCAM_LEFT = load_model(MER_DATA / "1F483288473EFFCMUFP1214L0M1.IMG")
CONFIG = EpecConfig()


def facing_pose(camera, pixel_px, range_m: float, tilt_rad: float,
                rng: np.random.Generator) -> np.ndarray:
    """rover_T_tool with the face ``range_m`` along the ray of ``pixel_px``, tilted by
    ``tilt_rad`` about a random axis of its face."""
    pose = face_on_pose(camera, np.asarray(pixel_px, float), range_m,
                        roll_rad=rng.uniform(-np.pi, np.pi))
    axis = rng.uniform(-np.pi, np.pi)
    return tilted_pose(pose, tilt_rad, (np.cos(axis), np.sin(axis), 0.0))


def rendered_scene(preset: str, seed: int, tilt_max_rad: float = np.radians(60)):
    """A rendered full frame with the ring, its true centre and a predicted pose ~1 cm off.

    Returns (frame uint16 (1024, 1024), true centre (2,), predicted rover_T_tool, true
    rover_T_tool)."""
    rng = np.random.default_rng(seed)
    true_pose = random_true_pose(HAZCAM_LEFT, rng, tilt_max_rad)
    centre, _ = HAZCAM_LEFT.project(true_pose[:3, 3])
    frame, eye, origin = render_scene(HAZCAM_LEFT, true_pose, Conditions.preset(preset),
                                      CONFIG.fiducial, rng, centre)
    return (frame, eye.ring_center_px + origin, kinematic_error(eye.rover_T_tool, rng),
            eye.rover_T_tool)
