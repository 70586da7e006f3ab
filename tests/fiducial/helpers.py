"""Camera and tool poses for the fiducial tests: the MB face looking at the left front
hazcam of Opportunity product 1F483288473EFFCMUFP1214L0M1.IMG (sol 4000)."""

from __future__ import annotations

import numpy as np

from camera_models import CAHVORE

#: GEOMETRIC_CAMERA_MODEL of 1F483288473EFFCMUFP1214L0M1.IMG (MODEL_COMPONENT_1..9).
HAZCAM_LEFT = CAHVORE(
    c=(0.609331, -0.041064, -0.233849), a=(0.703447, -0.005161, 0.710729),
    h=(351.362, 452.204, 353.494), v=(35.8065, -1.75143, 682.705),
    o=(0.704402, -0.006062, 0.709775), r=(3e-06, -0.012015, -0.007525),
    e=(0.001442, 0.001522, 0.000483), linearity=0.37,
)


def _rotation_about(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * k + (1 - np.cos(angle_rad)) * k @ k


def facing_pose(camera, pixel_px, range_m: float, tilt_rad: float,
                rng: np.random.Generator) -> np.ndarray:
    """rover_T_tool with the MB face at ``range_m`` along the ray through ``pixel_px``, its
    normal (tool z) towards the camera, tilted by ``tilt_rad`` about a random face axis and
    turned randomly about its normal."""
    origins, dirs = camera.unproject(np.asarray(pixel_px, dtype=float)[None])
    toward_camera = -dirs[0]
    tilt_axis = np.cross(toward_camera, rng.normal(size=3))
    z = _rotation_about(tilt_axis, tilt_rad) @ toward_camera
    x = np.cross(rng.normal(size=3), z)
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    pose[:3, 3] = origins[0] + range_m * dirs[0]
    return pose


def perturbed(pose: np.ndarray, sigma_m: float, rng: np.random.Generator) -> np.ndarray:
    """The pose with its position moved by a kinematic error of ``sigma_m`` per axis."""
    out = pose.copy()
    out[:3, 3] += rng.normal(0.0, sigma_m, 3)
    return out


#: Height of the flat ground in the rover frame (+z down) used by the renderer's default.
GROUND_Z_M = 0.29


def random_view(camera, rng: np.random.Generator, *, range_m=(0.5, 1.0), tilt_rad=(0.0, 1.05),
                margin_px: float = 96.0, clearance_m: float = 0.08,
                image_shape=(1024, 1024)) -> np.ndarray:
    """A random tool pose facing ``camera``: range and tilt uniform in the given intervals,
    the ring centre anywhere in the image at least ``margin_px`` from its border, and the
    face at least ``clearance_m`` above the ground."""
    lines, samples = image_shape
    while True:
        pixel = rng.uniform([margin_px, margin_px], [samples - margin_px, lines - margin_px])
        distance = rng.uniform(*range_m)
        origins, dirs = camera.unproject(pixel[None])
        if origins[0, 2] + distance * dirs[0, 2] <= GROUND_Z_M - clearance_m:
            return facing_pose(camera, pixel, distance, rng.uniform(*tilt_rad), rng)
