"""The simulation's one world model (paper §4.2, Figure 7): the nominal arm and hazcam pair
the ground software believes in, and what they see of the world: the approach facing the
cameras, whether a point is in both images, and the position the nominal pair perceives
(designates) from the pixels where the true cameras see a point (eq. 4).

Used by the paper's experiments (:mod:`epec_ground.sim.experiments`, vectorized over the
members of an error set) and by the synthetic rover (:mod:`epec_ground.sim.rover`, one
hardware copy).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from camera_models import stereo
from epec_ground.sim.perturb import CameraErrors, StereoPairModels, hazcam_pair

#: Image size of the MER hazcams, (lines, samples).
HAZCAM_IMAGE_SHAPE = (1024, 1024)


@dataclass(frozen=True)
class SimulationModels:
    """The nominal models of the simulation: arm, stereo pair, tool and the perturbed eye."""

    arm: object
    cameras: StereoPairModels
    tool: str = "MB"
    perturbed_eye: str = "RIGHT"
    image_shape: tuple[int, int] = HAZCAM_IMAGE_SHAPE

    @property
    def cameras_midpoint_m(self) -> np.ndarray:
        """Midway between the two camera centres, rover frame."""
        return 0.5 * (np.asarray(self.cameras.left.c) + np.asarray(self.cameras.right.c))


def mer_models(vehicle: str = "MER1", label_path=None) -> SimulationModels:
    """The MER configuration of the simulation: the flight arm of ``vehicle`` and the front
    hazcam pair of :func:`epec_ground.sim.perturb.hazcam_pair`."""
    from epec_ground.arm import load_arm

    return SimulationModels(arm=load_arm(vehicle), cameras=hazcam_pair(label_path))


def triangulate_pixels(cameras: StereoPairModels, left_px: np.ndarray, right_px: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Positions (K, 3) and ray gaps (K,) of the pixels (K, 2) of each eye, unprojected
    through ``cameras`` and triangulated (paper eq. 4)."""
    position, gap = stereo.triangulate_pixels(cameras.left, cameras.right, left_px, right_px)
    return np.asarray(position), np.asarray(gap)


def perceive(models: SimulationModels, camera: CameraErrors, points_m: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """Perceived positions of true points: project through the true (perturbed) cameras,
    unproject through the nominal ones, triangulate (paper eq. 4).

    ``points_m`` (N, K, 3) for N members; returns positions (N, K, 3) and ray gaps (N, K).
    """
    points_m = np.asarray(points_m, dtype=float)
    n_members, n_points = points_m.shape[:2]
    flat = points_m.reshape(-1, 3)
    left, right = models.cameras.left, models.cameras.right
    if models.perturbed_eye.upper() == "RIGHT":
        left_px = np.asarray(left.project(flat)[0], dtype=float)
        right_px = camera.project(right, points_m).reshape(-1, 2)
    else:
        left_px = camera.project(left, points_m).reshape(-1, 2)
        right_px = np.asarray(right.project(flat)[0], dtype=float)
    position, gap = triangulate_pixels(models.cameras, left_px, right_px)
    return position.reshape(n_members, n_points, 3), gap.reshape(n_members, n_points)


def designate(models: SimulationModels, true_cameras: StereoPairModels,
              true_positions_m: np.ndarray) -> np.ndarray:
    """What the nominal stereo pair triangulates from the pixels where ``true_cameras`` (the
    hardware's model objects) see each true point (K, 3): the designated targets."""
    points = np.atleast_2d(true_positions_m)
    left_px, _ = true_cameras.left.project(points)
    right_px, _ = true_cameras.right.project(points)
    return triangulate_pixels(models.cameras, left_px, right_px)[0]


def facing_cameras(models: SimulationModels, positions_m: np.ndarray) -> np.ndarray:
    """Unit approach (tool z = MB face normal) from each position toward the cameras."""
    toward = models.cameras_midpoint_m - np.atleast_2d(positions_m)
    return toward / np.linalg.norm(toward, axis=-1, keepdims=True)


def in_view(models: SimulationModels, positions_m: np.ndarray, margin_px: float = 64.0,
            cameras: StereoPairModels | None = None) -> np.ndarray:
    """True where a point projects inside both images, ``margin_px`` from the edge, of the
    nominal pair (or of ``cameras``, e.g. the true pair of a synthetic rover)."""
    positions_m = np.atleast_2d(np.asarray(positions_m, dtype=float))
    lines, samples = models.image_shape
    ok = np.ones(len(positions_m), dtype=bool)
    cameras = models.cameras if cameras is None else cameras
    for camera in (cameras.left, cameras.right):
        px = np.asarray(camera.project(positions_m)[0], dtype=float)
        ok &= np.all(np.isfinite(px), axis=1)
        with np.errstate(invalid="ignore"):
            ok &= (px[:, 0] >= margin_px) & (px[:, 0] <= samples - 1 - margin_px)
            ok &= (px[:, 1] >= margin_px) & (px[:, 1] <= lines - 1 - margin_px)
    return ok


__all__ = ["HAZCAM_IMAGE_SHAPE", "SimulationModels", "designate", "facing_cameras", "in_view",
           "mer_models", "perceive", "triangulate_pixels"]
