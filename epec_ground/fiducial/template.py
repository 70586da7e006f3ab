"""The directed edge template of the Mössbauer contact ring (paper §3.2, eq. 1-2).

The inner and outer edges of the ring are sampled at angles in [0, 2π) in the x-y plane of
the tool frame, placed in the rover frame by the kinematic ``rover_T_tool`` and projected
through the image's own camera model, distortion included (eq. 1). Foreshortening is
therefore modelled point by point and no ellipse is ever fitted. The predicted centre is the
projection of the ring centre (eq. 2), not the centre of an ellipse through the edges.

Direction across each edge. Eq. 3 samples the image on either side of each edge point along
the unit vector towards the centre. We use, instead, the image *edge normal*: perpendicular
to the projected tangent ``J_pixel · dP/dθ`` (``J_pixel`` from the camera's Jacobian), signed
to point the same way as the projected inward radial direction. On a foreshortened,
distorted circle neither the direction to the projected centre nor the projected radial
direction is perpendicular to the edge (they differ by up to the tilt-induced shear, 20-30°
at 60° of tilt), so sampling along them shortens the effective step across the edge by the
cosine of that angle and mixes in tangential texture; the normal gives the full step, which
is what eq. 3 means to measure, and the best signal-to-noise ratio (the score's Fisher
information is largest along it). For a fronto-parallel ring all three coincide.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit

from epec_ground.base.errors import DetectionError
from epec_ground.base.transforms import check_transform
from epec_ground.config import FiducialConfig
from epec_ground.fiducial.kernels import edge_aspect_ratio, edge_normals


@dataclass(frozen=True)
class RingTemplate:
    """A ring template in one image (eq. 1-2).

    Attributes
    ----------
    center_px : (2,) projection of the ring centre (eq. 2).
    edge_px : (2, K, 2) projected inner (index 0) and outer (index 1) edge points (eq. 1).
    inward : (2, K, 2) unit image edge normals pointing towards the ring centre side.
    theta_rad : (K,) sampling angles in the tool x-y plane.
    radii_m : (2,) inner and outer radii.
    range_m : distance of the ring centre from the camera centre.
    aspect_ratio : minor/major axis ratio of the projected edges (second moments).
    rover_T_tool : (4, 4) the tool pose the template was projected from.
    edge_per_range_px : (2, K, 2) motion of each edge point per metre that the ring moves
        away along the camera ray through its centre (the camera Jacobian times the ray);
        the centre itself does not move.
    center_jacobian : (2, 3) d center_px / d (ring centre, rover frame).
    view_direction : (3,) unit vector from the camera centre to the ring centre.
    edge_jacobian : (2, K, 2, 3) d edge_px / d (edge point, rover frame).
    """

    center_px: np.ndarray
    edge_px: np.ndarray
    inward: np.ndarray
    theta_rad: np.ndarray
    radii_m: np.ndarray
    range_m: float
    aspect_ratio: float
    rover_T_tool: np.ndarray
    edge_per_range_px: np.ndarray
    center_jacobian: np.ndarray
    view_direction: np.ndarray
    edge_jacobian: np.ndarray

    def shifted(self, offset_px: np.ndarray) -> RingTemplate:
        """The same template translated in the image by ``offset_px`` (2,)."""
        offset_px = np.asarray(offset_px, dtype=float)
        return self._with(center_px=self.center_px + offset_px, edge_px=self.edge_px + offset_px)

    def translated(self, move_m: np.ndarray) -> RingTemplate:
        """The template of the ring translated by ``move_m`` (3,) in the rover frame, to
        first order through the camera Jacobians of its points (no new projection: the
        local distortion and foreshortening move with it; second-order error ~(move /
        range)² of the ring's size, under 0.005 px for a centimetre at 0.5 m)."""
        move = np.asarray(move_m, dtype=float)
        pose = self.rover_T_tool.copy()
        pose[:3, 3] += move
        return self._with(center_px=self.center_px + self.center_jacobian @ move,
                          edge_px=self.edge_px + self.edge_jacobian @ move, rover_T_tool=pose)

    def moved_along_ray(self, delta_m: float) -> RingTemplate:
        """The template of the ring moved ``delta_m`` further along the camera ray through
        its centre (first order in ``delta_m``: exact shape change, not an image scaling)."""
        return self._with(edge_px=self.edge_px + delta_m * self.edge_per_range_px,
                          range_m=self.range_m + delta_m)

    def _with(self, **changes) -> RingTemplate:
        """``dataclasses.replace`` without its per-field introspection (a template is
        derived several times per detection; the fields are plain values)."""
        copy = object.__new__(RingTemplate)
        copy.__dict__.update(self.__dict__)
        copy.__dict__.update(changes)
        return copy


def circle_points_m(rover_T_tool: np.ndarray, radius_m: float | np.ndarray,
                    theta_rad: np.ndarray) -> np.ndarray:
    """Rover-frame points of circles of ``radius_m`` in the tool x-y plane (eq. 1).

    ``radius_m`` scalar or (R,); returns (K, 3) or (R, K, 3)."""
    pose = check_transform(rover_T_tool, error=DetectionError)
    radius = np.asarray(radius_m, dtype=float)[..., None]
    local = np.stack([radius * np.cos(theta_rad), radius * np.sin(theta_rad),
                      np.zeros_like(radius * theta_rad)], axis=-1)
    return local @ pose[:3, :3].T + pose[:3, 3]


def project_circles_px(camera_model, rover_T_tool: np.ndarray, radii_m: np.ndarray,
                       theta_rad: np.ndarray) -> np.ndarray:
    """Project circles of ``radii_m`` (R,) in the tool plane: (R, K, 2) pixels (NaN behind)."""
    points = circle_points_m(rover_T_tool, np.asarray(radii_m, dtype=float), theta_rad)
    pixels, _ = camera_model.project(points.reshape(-1, 3))
    return np.asarray(pixels, dtype=float).reshape(points.shape[:-1] + (2,))


def ring_template(camera_model, rover_T_tool: np.ndarray, fiducial_config: FiducialConfig,
                  points_per_circle: int = 96) -> RingTemplate:
    """Project the ring's edges and centre into an image (paper eq. 1-2).

    Parameters
    ----------
    camera_model : a ``camera_models`` model of the image (CAHV, CAHVOR or CAHVORE).
    rover_T_tool : (4, 4) kinematic pose of the MB tool frame in the rover frame.
    fiducial_config : ring radii (``inner_radius_m``, ``outer_radius_m``).
    points_per_circle : K, samples per circle, evenly spaced in [0, 2π).

    Raises
    ------
    DetectionError
        When the ring is behind the camera or faces away from it.
    """
    pose = check_transform(rover_T_tool, error=DetectionError)
    theta, cos_sin = _unit_circle(points_per_circle)
    radii = np.array([fiducial_config.inner_radius_m, fiducial_config.outer_radius_m])
    centre_m = pose[:3, 3]
    points, radial_m, tangent_m = ring_points_m(np.array(pose, order="C"), radii, cos_sin)
    pixels, range_m, d_pixel_d_point = camera_model.project(points, jacobian=True)
    pixels = np.asarray(pixels, dtype=float)
    if not _all_imaged(np.ascontiguousarray(pixels), np.ascontiguousarray(range_m, dtype=float)):
        raise DetectionError(
            "the contact ring is behind the camera (its projection is undefined); "
            "check rover_T_tool and the camera model"
        )
    view = centre_m - _camera_centre(camera_model, pixels[0])
    (vx, vy, vz), (nx, ny, nz) = view.tolist(), pose[:3, 2].tolist()
    distance_m = math.sqrt(vx * vx + vy * vy + vz * vz)
    cos_view = -(vx * nx + vy * ny + vz * nz) / distance_m
    if cos_view <= 0.05:
        raise DetectionError(
            f"the contact ring faces away from the camera (view angle "
            f"{math.degrees(math.acos(min(max(cos_view, -1.0), 1.0))):.0f} deg from its "
            f"normal)"
        )
    d_pixel_d_point = np.ascontiguousarray(d_pixel_d_point, dtype=float)
    edge_px, jac, normal, edge_per_range_px, aspect = projected_ring(
        np.ascontiguousarray(pixels), d_pixel_d_point, tangent_m, radial_m, view / distance_m)
    return RingTemplate(
        center_px=pixels[0], edge_px=edge_px, inward=normal, theta_rad=theta, radii_m=radii,
        range_m=distance_m, aspect_ratio=aspect, rover_T_tool=pose,
        edge_per_range_px=edge_per_range_px, center_jacobian=d_pixel_d_point[0],
        view_direction=view / distance_m, edge_jacobian=jac,
    )


@njit(cache=True, nogil=True, error_model="numpy")
def _all_imaged(pixels, range_m):
    """Every point has finite pixels (N, 2) and lies in front of the camera (range > 0)."""
    for i in range(pixels.shape[0]):
        if not (math.isfinite(pixels[i, 0]) and math.isfinite(pixels[i, 1]) and range_m[i] > 0):
            return False
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def ring_points_m(pose, radii, cos_sin):
    """The rover-frame points that ``ring_template`` projects (eq. 1): the ring centre, then
    the circles of ``radii`` (R,) at the angles' (cos, sin) (K, 2) in the tool x-y plane
    ((1 + R K, 3)), and each angle's outward radial and tangent unit vectors (K, 3)."""
    points_per_circle = cos_sin.shape[0]
    radial = np.empty((points_per_circle, 3))
    tangent = np.empty((points_per_circle, 3))
    points = np.empty((1 + radii.size * points_per_circle, 3))
    for j in range(3):
        points[0, j] = pose[j, 3]
    for k in range(points_per_circle):
        c, s = cos_sin[k, 0], cos_sin[k, 1]
        for j in range(3):
            radial[k, j] = c * pose[j, 0] + s * pose[j, 1]
            tangent[k, j] = -s * pose[j, 0] + c * pose[j, 1]
    for r in range(radii.size):
        for k in range(points_per_circle):
            for j in range(3):
                points[1 + r * points_per_circle + k, j] = pose[j, 3] + radii[r] * radial[k, j]
    return points, radial, tangent


@njit(cache=True, nogil=True, error_model="numpy")
def projected_ring(pixels, d_pixel_d_point, tangent_m, radial_m, view_direction):
    """``ring_template``'s image quantities from the projection of ``ring_points_m``
    (pixels (1 + 2K, 2), their Jacobians (1 + 2K, 2, 3)): the edges (2, K, 2), their
    Jacobians (2, K, 2, 3), unit edge normals (``kernels.edge_normals``), motion per metre
    along ``view_direction`` (2, K, 2) and the aspect ratio (``kernels.edge_aspect_ratio``)."""
    points = (pixels.shape[0] - 1) // 2
    edge_px = pixels[1:].copy().reshape(2, points, 2)
    jac = d_pixel_d_point[1:].copy().reshape(2, points, 2, 3)
    per_range = np.empty((2, points, 2))
    for r in range(2):
        for k in range(points):
            for i in range(2):
                per_range[r, k, i] = jac[r, k, i, 0] * view_direction[0] + \
                    jac[r, k, i, 1] * view_direction[1] + jac[r, k, i, 2] * view_direction[2]
    normal = edge_normals(jac, tangent_m, radial_m)
    return edge_px, jac, normal, per_range, edge_aspect_ratio(edge_px)


@lru_cache(maxsize=8)
def _unit_circle(points_per_circle: int) -> tuple[np.ndarray, np.ndarray]:
    """Angles (K,) in [0, 2π) and their (cos, sin) (K, 2), read-only."""
    theta = np.arange(points_per_circle) * (2.0 * np.pi / points_per_circle)
    cos_sin = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    theta.flags.writeable = False
    cos_sin.flags.writeable = False
    return theta, cos_sin


def _camera_centre(camera_model, pixel: np.ndarray) -> np.ndarray:
    """The camera's projection centre (the C vector; the ray origin when a model has none)."""
    centre = getattr(camera_model, "c", None)
    if centre is not None:
        return np.asarray(centre, dtype=float).reshape(3)
    origins, _ = camera_model.unproject(np.asarray(pixel, dtype=float)[None])
    return np.asarray(origins, dtype=float)[0]


def predicted_center_px(camera_model, rover_T_tool: np.ndarray) -> np.ndarray | None:
    """The projection of the ring centre (eq. 2) whenever it exists: also when the ring
    faces away from the camera or lies outside the image (None behind the camera)."""
    pose = check_transform(rover_T_tool, error=DetectionError)
    try:
        pixels, range_m = camera_model.project(pose[:3, 3][None])
    except Exception:          # noqa: BLE001 - a model that cannot project gives no prediction
        return None
    pixel = np.asarray(pixels, dtype=float).reshape(-1)[:2]
    if not (np.all(np.isfinite(pixel)) and float(np.asarray(range_m).reshape(-1)[0]) > 0):
        return None
    return pixel


def warm_up() -> None:
    """Compile the template's functions with the types a detection passes (see
    ``kernels.warm_up``)."""
    check_transform(np.eye(4))
    _all_imaged(np.ones((2, 2)), np.ones(2))
    points_m, radial_m, tangent_m = ring_points_m(np.eye(4), np.ones(2), _unit_circle(4)[1])
    projected_ring(np.ones((9, 2)), np.ones((9, 2, 3)), tangent_m, radial_m, np.ones(3))
