"""Ray-traced hazcam images of the MB instrument face over Martian ground (paper §4.2
"camera observation" stage, rendered as an image instead of a projected point, so that the
ring detector of §3.2 runs on it as on a downlinked EDR).

Every pixel is a ray of the TRUE camera model (its distortion included: CAHV, CAHVOR or
CAHVORE ``unproject``) intersected with the scene:

* the ground, a plane of the rover frame with a procedural texture defined in ground
  coordinates (:mod:`epec_ground.sim.terrain`, one sample per pixel, cached per camera);
* the instrument, in the tool frame of ``rover_T_tool`` (z = outward face normal): the face
  plane holding the sensor window (r < inner radius), the ring (the annulus between the
  fiducial circles, SPEC §1), the face (to ``face_radius_m``) and a dark bezel to the body
  radius; the cylindrical turret body behind it; and the occluders of
  :class:`~epec_ground.sim.conditions.Conditions` (cable, arm plate, dust spots).

In the box around the projected instrument, every pixel that a sharp edge crosses (and its
neighbours) is supersampled with 8 x 8 samples by default, each an exact ray-plane /
ray-cylinder intersection; the other pixels of the box, where the radiance is smooth, get
a 3 x 3 trapezoid (ground) or Simpson (instrument) rule (see ``_render_box``). Sample rays
are bilinear interpolations of the model's rays at pixel centres (7e-4 px worst error
measured on the MER CAHVORE model).
Then the exposure gain, the point-spread function (defocus, motion), shot and read noise
and the 12-bit ADC (rounding, saturation at 4095 DN). Defaults: docs/simulation.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from camera_models import crop_camera_model  # noqa: F401  (sim users import it here)
from epec_ground.base.errors import InputError
from epec_ground.base.transforms import axis_angle_matrix, check_transform
from epec_ground.config import FiducialConfig
from epec_ground.sim.conditions import (
    ARM_HEIGHT_M,
    CABLE_CLEARANCE_M,
    MAX_DN,
    Conditions,
    SceneDraw,
    draw_scene,
    ring_mid_radius_m,
)
from epec_ground.sim.terrain import intersect_ground, terrain_image

#: Radial width of the dark bezel between the face edge and the turret body edge.
BEZEL_WIDTH_M = 0.008
#: Length of the cylindrical turret body behind the face.
BODY_LENGTH_M = 0.10
#: How far the arm plate reaches beyond the body edge, and the cable beyond the body.
ARM_OVERHANG_M = 0.02
CABLE_OVERHANG_M = 0.03
#: Default samples per pixel axis in the supersampled box.
SUPERSAMPLES = 8
#: Largest number of samples in the supersampled box (the factor drops below 8 beyond it).
MAX_BOX_SAMPLES = 4_000_000
#: Samples per chunk of the supersampled box (bounds the temporaries' memory).
CHUNK_SAMPLES = 1 << 18
#: Unit vector toward the sun, rover frame (+z down: elevation ~58 deg, from front-left).
SUN_DIRECTION_ROVER = np.array([0.45, -0.25, -0.86]) / np.linalg.norm([0.45, -0.25, -0.86])

#: Object ids returned by the tracer.
GROUND, SKY, FACE_PLANE, BODY_SIDE, BODY_BACK, CABLE, ARM = range(7)
#: Materials of the face plane.
WINDOW, RING, FACE, BEZEL, DUST = range(5)


# ----------------------------------------------------------------------------------------
# results


@dataclass(frozen=True)
class PixelBox:
    """The supersampled box: pixels ``[y_start:y_stop, x_start:x_stop]``; those near a sharp
    edge (all of them with ``adaptive=False``) are sampled ``samples_per_axis`` squared
    times. Empty when the instrument is not imaged."""

    x_start: int
    y_start: int
    x_stop: int
    y_stop: int
    samples_per_axis: int

    @property
    def slices(self) -> tuple[slice, slice]:
        """``image[box.slices]`` is the box (line slice, sample slice)."""
        return slice(self.y_start, self.y_stop), slice(self.x_start, self.x_stop)

    @property
    def empty(self) -> bool:
        return self.x_stop <= self.x_start or self.y_stop <= self.y_start


@dataclass(frozen=True, eq=False)
class EyeRender:
    """One simulated hazcam image and its truth.

    Attributes
    ----------
    image_dn : (H, W) uint16, 12-bit DN (0..4095): what the rover downlinks.
    image_clean : (H, W) float64, the same image before noise and quantisation (after gain
        and PSF, clipped at 4095), for the Cramér-Rao bound.
    noise_sigma_dn : (H, W) float64, standard deviation of the noise added to each pixel
        (0 where it saturates).
    ring_center_px : (2,) true ring centre: the tool origin projected by the camera model.
    visible : the ring is in front of the camera, faces it and lies inside the image.
    roi : the supersampled :class:`PixelBox`.
    rover_T_tool : (4, 4) the pose rendered (the given pose turned by ``tilt_rad``).
    ring_hidden_fraction : share of the ring's mid-circle not seen in this image
        (occluded, outside the image, or facing away).
    conditions, scene : what was rendered.
    """

    image_dn: np.ndarray
    image_clean: np.ndarray
    noise_sigma_dn: np.ndarray
    ring_center_px: np.ndarray
    visible: bool
    roi: PixelBox
    rover_T_tool: np.ndarray
    ring_hidden_fraction: float
    conditions: Conditions
    scene: SceneDraw


@dataclass(frozen=True, eq=False)
class PairRender:
    """Both eyes of one stereo pair, rendered from one scene."""

    left: EyeRender
    right: EyeRender
    scene: SceneDraw


# ----------------------------------------------------------------------------------------
# poses


def tilted_pose(rover_T_tool, tilt_rad: float, axis="x") -> np.ndarray:
    """The tool turned by ``tilt_rad`` about an axis through its origin.

    ``axis`` is ``"x"``, ``"y"`` or a 3-vector in the TOOL frame. The origin (the ring
    centre) stays where it is; applied to a pose facing a camera, the view becomes oblique
    by ``tilt_rad`` (the ring's image is foreshortened by ``cos(tilt_rad)``).
    """
    pose = check_transform(rover_T_tool)
    axis_vec = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0)}.get(axis, axis) \
        if isinstance(axis, str) else axis
    if isinstance(axis_vec, str):
        raise InputError(f"tilted_pose: axis must be 'x', 'y' or a 3-vector, got {axis!r}")
    out = pose.copy()
    out[:3, :3] = pose[:3, :3] @ axis_angle_matrix(axis_vec, tilt_rad)
    return out


def face_on_pose(camera_model, pixel_px, distance_m: float, roll_rad: float = 0.0) -> np.ndarray:
    """A tool pose whose origin lies on the ray of ``pixel_px`` at ``distance_m`` from the
    camera and whose face (tool z-axis) points straight back along that ray."""
    origin, direction = camera_model.unproject(np.asarray(pixel_px, dtype=np.float64))
    if not np.all(np.isfinite(direction)):
        raise InputError(f"face_on_pose: pixel {list(pixel_px)} has no ray in this model")
    direction = direction / np.linalg.norm(direction)
    z_axis = -direction
    helper = np.array([0.0, 0.0, 1.0]) if abs(z_axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x_axis = np.cross(helper, z_axis)
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(z_axis, x_axis)
    rot = np.stack([x_axis, y_axis, z_axis], axis=1) @ axis_angle_matrix((0, 0, 1), roll_rad)
    pose = np.eye(4)
    pose[:3, :3] = rot
    pose[:3, 3] = origin + distance_m * direction
    return pose


# ----------------------------------------------------------------------------------------
# the instrument: ray tracing in the tool frame


def _wrap_angle(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


def _smoothstep(x: np.ndarray) -> np.ndarray:
    t = np.clip(x, 0.0, 1.0)
    return t * t * (3 - 2 * t)


@dataclass(frozen=True, eq=False)
class _Tracer:
    """Everything the tracer needs, precomputed once per render."""

    rotation: np.ndarray  # rover_R_tool
    position_m: np.ndarray
    fiducial: FiducialConfig
    conditions: Conditions
    draw: SceneDraw
    sun_tool: np.ndarray
    terrain_seed: int

    @property
    def body_radius_m(self) -> float:
        return self.fiducial.face_radius_m + BEZEL_WIDTH_M

    def face_plane_radiance(self, x_m: np.ndarray, y_m: np.ndarray):
        """Radiance (DN at unit gain), material, and shadow side (bool) of face-plane points
        (tool x, y)."""
        cond, fid, draw = self.conditions, self.fiducial, self.draw
        r = np.hypot(x_m, y_m)
        material = np.full(r.shape, BEZEL, dtype=np.int8)
        material[r < fid.face_radius_m] = FACE
        if cond.ring_present:
            material[(r >= fid.inner_radius_m) & (r < fid.outer_radius_m)] = RING
        material[r < fid.inner_radius_m] = WINDOW
        if draw.dust_xy_m.shape[0]:
            d2 = (x_m[..., None] - draw.dust_xy_m[:, 0]) ** 2 + \
                (y_m[..., None] - draw.dust_xy_m[:, 1]) ** 2
            material[(d2 < cond.dust_spot_radius_m**2).any(axis=-1)] = DUST
        levels = np.array([cond.window_dn, cond.ring_dn, cond.face_dn, cond.bezel_dn,
                           cond.dust_dn])
        radiance = levels[material]
        shaded = np.zeros(r.shape, dtype=bool)
        if cond.glare_peak_dn > 0:
            lobe = np.exp(-0.5 * (_wrap_angle(np.arctan2(y_m, x_m) - draw.glare_azimuth_rad)
                                  / cond.glare_width_rad) ** 2)
            radiance = radiance + np.where(material == RING, cond.glare_peak_dn * lobe, 0.0)
        if cond.shadow_factor < 1:
            nx, ny = math.cos(draw.shadow_normal_rad), math.sin(draw.shadow_normal_rad)
            side = (nx * x_m + ny * y_m - draw.shadow_offset_m) / max(cond.shadow_penumbra_m,
                                                                      1e-9)
            radiance = radiance * (1 - (1 - cond.shadow_factor) * _smoothstep(side + 0.5))
            shaded = side > 0
        return radiance, material, shaded

    def _lit(self, base_dn: float, normals: np.ndarray) -> np.ndarray:
        return base_dn * (0.35 + 0.65 * np.clip(normals @ self.sun_tool, 0.0, None))

    def _body_side(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ray parameter (inf: miss) and radiance of tool-frame rays on the body's side,
        the cylinder x^2 + y^2 = body_r^2, -BODY_LENGTH_M <= z <= 0."""
        body_r = self.body_radius_m
        ox, oy, oz = o[:, 0], o[:, 1], o[:, 2]
        dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
        a = dx * dx + dy * dy
        b = 2 * (ox * dx + oy * dy)
        c = ox * ox + oy * oy - body_r * body_r
        disc = b * b - 4 * a * c
        root = np.sqrt(np.where(disc > 0, disc, np.nan))
        best = np.full(o.shape[0], np.inf)
        for t_side in ((-b - root) / (2 * a), (-b + root) / (2 * a)):
            z = oz + t_side * dz
            good = (t_side > 0) & (z <= 0) & (z >= -BODY_LENGTH_M) & (t_side < best)
            best = np.where(good, t_side, best)
        radiance = np.zeros(o.shape[0])
        side = np.isfinite(best)
        if side.any():
            nrm = np.stack([ox[side] + best[side] * dx[side], oy[side] + best[side] * dy[side],
                            np.zeros(side.sum())], axis=1) / body_r
            radiance[side] = self._lit(self.conditions.body_dn, nrm)
        return best, radiance

    def trace(self, origins: np.ndarray, directions: np.ndarray, ground_texture: np.ndarray):
        """Nearest hit of rover-frame rays (N, 3) with the scene; ``ground_texture`` (N,) is
        the terrain texture value where each ray meets the ground.

        Returns ``(radiance_dn, object_id, face_material, surface_class)``, each (N,):
        radiance at unit gain; ``face_material`` -1 where the hit is not on the face plane;
        ``surface_class`` an integer that changes across every sharp edge of the image
        (object, material, shadow side), constant where the radiance varies smoothly.
        """
        cond, draw = self.conditions, self.draw
        n = origins.shape[0]
        o = (origins - self.position_m) @ self.rotation
        d = directions @ self.rotation
        ox, oy, oz = o[:, 0], o[:, 1], o[:, 2]
        dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
        body_r = self.body_radius_m
        inf = np.full(n, np.inf)
        hits = np.empty((7, n))
        radiances = np.zeros((7, n))

        # ground and sky (rover frame)
        t_ground, _ = intersect_ground(origins, directions, cond.ground_z_m)
        hits[GROUND] = t_ground
        on_ground = np.isfinite(t_ground)
        radiances[GROUND] = cond.terrain_mean_dn * (1 + cond.terrain_contrast * ground_texture)
        hits[SKY] = np.where(on_ground, np.inf, 1e9)
        radiances[SKY] = cond.sky_dn

        with np.errstate(divide="ignore", invalid="ignore"):
            # face plane z = 0 (window, ring, face, bezel)
            t = -oz / dz
            px, py = ox + t * dx, oy + t * dy
            ok = (t > 0) & (px * px + py * py < body_r * body_r)
            hits[FACE_PLANE] = np.where(ok, t, inf)
            material = np.full(n, -1, dtype=np.int8)
            shaded = np.zeros(n, dtype=bool)
            if ok.any():
                rad, mat, shade = self.face_plane_radiance(px[ok], py[ok])
                radiances[FACE_PLANE, ok] = rad
                material[ok] = mat
                shaded[ok] = shade

            # the body lies behind the face plane: a ray that meets the face disc from the
            # front cannot reach it first, so only the other rays are traced against it
            hits[BODY_SIDE] = inf
            hits[BODY_BACK] = inf
            radiances[BODY_BACK] = 0.5 * cond.body_dn
            rest = np.flatnonzero(~(ok & (oz > 0)))
            if rest.size:
                hits[BODY_SIDE, rest], radiances[BODY_SIDE, rest] = self._body_side(
                    o[rest], d[rest])
                # back cap z = -L
                t = (-BODY_LENGTH_M - oz[rest]) / dz[rest]
                px, py = ox[rest] + t * dx[rest], oy[rest] + t * dy[rest]
                back = (t > 0) & (px * px + py * py < body_r * body_r)
                hits[BODY_BACK, rest] = np.where(back, t, np.inf)

            # cable: a cylinder lying over the face
            hits[CABLE] = inf
            if cond.cable_radius_m > 0:
                rc = cond.cable_radius_m
                u = np.array([math.cos(draw.cable_direction_rad),
                              math.sin(draw.cable_direction_rad), 0.0])
                q0 = draw.cable_offset_m * np.array([-u[1], u[0], 0.0])
                q0[2] = rc + CABLE_CLEARANCE_M
                w = o - q0
                d_perp = d - np.outer(d @ u, u)
                w_perp = w - np.outer(w @ u, u)
                a = np.einsum("ij,ij->i", d_perp, d_perp)
                b = 2 * np.einsum("ij,ij->i", d_perp, w_perp)
                c = np.einsum("ij,ij->i", w_perp, w_perp) - rc * rc
                disc = b * b - 4 * a * c
                t = (-b - np.sqrt(np.where(disc > 0, disc, np.nan))) / (2 * a)
                s = (w @ u) + t * (d @ u)
                ok = (t > 0) & (np.abs(s) < body_r + CABLE_OVERHANG_M)
                hits[CABLE] = np.where(ok, t, inf)
                if ok.any():
                    nrm = (w[ok] + t[ok, None] * d[ok] - np.outer(s[ok], u)) / rc
                    radiances[CABLE, ok] = self._lit(cond.cable_dn, nrm)

            # arm plate: a sector over the face
            hits[ARM] = inf
            if draw.arm_extent_rad > 0:
                t = (ARM_HEIGHT_M - oz) / dz
                px, py = ox + t * dx, oy + t * dy
                reach = body_r + ARM_OVERHANG_M
                into = (np.arctan2(py, px) - draw.arm_start_rad) % (2 * np.pi)
                ok = (t > 0) & (px * px + py * py < reach * reach) & \
                    (into < draw.arm_extent_rad)
                hits[ARM] = np.where(ok, t, inf)
                radiances[ARM] = cond.arm_dn

        hits[~np.isfinite(hits)] = np.inf
        nearest = np.argmin(hits, axis=0)
        radiance = radiances[nearest, np.arange(n)]
        on_face = nearest == FACE_PLANE
        material = np.where(on_face, material, -1).astype(np.int8)
        surface_class = nearest * 16 + (material + 1) * 2 + (shaded & on_face)
        return radiance, nearest, material, surface_class

    def tool_points_rover(self, points_tool: np.ndarray) -> np.ndarray:
        return points_tool @ self.rotation.T + self.position_m


# ----------------------------------------------------------------------------------------
# rendering


def _tool_bounds_tool_frame(scene: _Tracer, samples: int = 72) -> np.ndarray:
    """Tool-frame points whose image bounds the image of the whole instrument."""
    reach = scene.body_radius_m
    if scene.draw.arm_extent_rad > 0:
        reach = max(reach, scene.body_radius_m + ARM_OVERHANG_M)
    if scene.conditions.cable_radius_m > 0:
        reach = max(reach, math.hypot(scene.body_radius_m + CABLE_OVERHANG_M,
                                      abs(scene.draw.cable_offset_m)))
    # a polygon circumscribing the circle of radius ``reach``
    reach /= math.cos(math.pi / samples)
    az = 2 * np.pi * np.arange(samples) / samples
    ring = np.stack([reach * np.cos(az), reach * np.sin(az)], axis=1)
    heights = (-BODY_LENGTH_M, 0.0, ARM_HEIGHT_M + 0.01)
    return np.concatenate([np.column_stack([ring, np.full(samples, h)]) for h in heights])


def _box(camera_model, scene: _Tracer, image_shape, supersamples: int) -> PixelBox:
    lines, samples = image_shape
    pts = scene.tool_points_rover(_tool_bounds_tool_frame(scene))
    pixels, _ = camera_model.project(pts)
    finite = np.all(np.isfinite(pixels), axis=1)
    if not finite.any():
        return PixelBox(0, 0, 0, 0, supersamples)
    if finite.all():
        margin = 2
        x0 = max(int(math.floor(pixels[:, 0].min())) - margin, 0)
        y0 = max(int(math.floor(pixels[:, 1].min())) - margin, 0)
        x1 = min(int(math.ceil(pixels[:, 0].max())) + margin + 1, samples)
        y1 = min(int(math.ceil(pixels[:, 1].max())) + margin + 1, lines)
    else:  # the instrument straddles the camera's plane: it may cover the whole image
        x0, y0, x1, y1 = 0, 0, samples, lines
    area = max(x1 - x0, 0) * max(y1 - y0, 0)
    factor = supersamples
    if area * factor * factor > MAX_BOX_SAMPLES:
        factor = max(1, int(math.sqrt(MAX_BOX_SAMPLES / max(area, 1))))
    return PixelBox(x0, y0, max(x1, x0), max(y1, y0), factor)


def _interpolate_grid(grid: np.ndarray, gy: np.ndarray, gx: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of an (h, w, k) grid at the tensor product of fractional grid
    coordinates ``gy`` (rows) and ``gx`` (columns): (len(gy), len(gx), k), separably."""
    h, w = grid.shape[:2]
    iy = np.clip(np.floor(gy).astype(np.int64), 0, h - 2)
    ix = np.clip(np.floor(gx).astype(np.int64), 0, w - 2)
    fy = (gy - iy)[:, None, None]
    fx = (gx - ix)[None, :, None]
    rows = grid[iy] * (1 - fy) + grid[iy + 1] * fy
    return rows[:, ix] * (1 - fx) + rows[:, ix + 1] * fx


def _interpolate_points(grid: np.ndarray, gy: np.ndarray, gx: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of an (h, w, k) grid at scattered points: (N, k)."""
    h, w = grid.shape[:2]
    iy = np.clip(np.floor(gy).astype(np.int64), 0, h - 2)
    ix = np.clip(np.floor(gx).astype(np.int64), 0, w - 2)
    fy = (gy - iy)[:, None]
    fx = (gx - ix)[:, None]
    top = grid[iy, ix] * (1 - fx) + grid[iy, ix + 1] * fx
    bottom = grid[iy + 1, ix] * (1 - fx) + grid[iy + 1, ix + 1] * fx
    return top * (1 - fy) + bottom * fy


def _trace_grid_points(camera_model, scene: _Tracer, values: np.ndarray):
    """Trace rays given as rows of interpolated [origin, direction, texture] (N, 7)."""
    o = values[:, :3]
    d = values[:, 3:6] / np.linalg.norm(values[:, 3:6], axis=1, keepdims=True)
    bad = ~np.all(np.isfinite(d), axis=1)
    if bad.any():  # pixels the model cannot form a ray for: they see the sky
        d[bad] = (0.0, 0.0, -1.0)
        o[bad] = camera_model.c
    return scene.trace(o, d, np.nan_to_num(values[:, 6]))


def _render_box(camera_model, scene: _Tracer, box: PixelBox, texture: np.ndarray,
                adaptive: bool = True):
    """Mean radiance (unit gain) of each pixel of the box.

    Pass 1 traces a half-pixel lattice (each pixel's centre, corners and edge midpoints).
    A pixel whose nine points all lie on one surface class (no sharp edge crosses it) gets
    their trapezoid (ground) or Simpson (instrument) mean; every other pixel, and its four
    edge neighbours, is supersampled with n x n samples (pass 2). Sample rays are bilinear
    interpolations of the model's rays at pixel centres; the ground texture at a sample is
    interpolated from the per-pixel ``texture`` (H, W), which is band-limited to the pixel
    footprint (terrain.py).
    ``adaptive=False`` supersamples every pixel of the box (the reference)."""
    n = box.samples_per_axis
    width, height = box.x_stop - box.x_start, box.y_stop - box.y_start
    gxs = np.arange(box.x_start - 1, box.x_stop + 1, dtype=np.float64)
    gys = np.arange(box.y_start - 1, box.y_stop + 1, dtype=np.float64)
    gyy, gxx = np.meshgrid(gys, gxs, indexing="ij")
    origins, dirs = camera_model.unproject(np.stack([gxx.ravel(), gyy.ravel()], axis=1))
    tex_box = np.pad(texture, 1, mode="edge")[box.y_start:box.y_stop + 2,
                                              box.x_start:box.x_stop + 2].reshape(-1, 1)
    grid = np.concatenate([origins, dirs, tex_box], axis=1).reshape(height + 2, width + 2, 7)

    if not adaptive:
        line_idx, sample_idx = np.nonzero(np.ones((height, width), dtype=bool))
        return _supersample_pixels(camera_model, scene, grid, line_idx, sample_idx, n,
                                   np.zeros((height, width)))

    # pass 1: the half-pixel lattice, in chunks of lattice rows
    lattice_x = 0.5 + 0.5 * np.arange(2 * width + 1)  # grid coordinate of x_start - 0.5 + k/2
    lattice_y = 0.5 + 0.5 * np.arange(2 * height + 1)
    radiance_1 = np.empty((2 * height + 1, 2 * width + 1))
    class_1 = np.empty((2 * height + 1, 2 * width + 1), dtype=np.int64)
    rows_per_chunk = max(1, CHUNK_SAMPLES // lattice_x.size)
    for first in range(0, lattice_y.size, rows_per_chunk):
        rows = lattice_y[first:first + rows_per_chunk]
        values = _interpolate_grid(grid, rows, lattice_x).reshape(-1, 7)
        rad, _, _, cls = _trace_grid_points(camera_model, scene, values)
        radiance_1[first:first + rows.size] = rad.reshape(rows.size, -1)
        class_1[first:first + rows.size] = cls.reshape(rows.size, -1)

    # the ground texture is bilinear between pixel centres (kinked at the centre lines): the
    # trapezoid rule integrates it exactly; the instrument's smooth shading (glare lobe,
    # body, cable) is integrated to fourth order by Simpson's rule on the same points
    trapezoid = np.array([0.25, 0.5, 0.25])
    simpson = np.array([1.0, 4.0, 1.0]) / 6.0
    mean_trapezoid = np.zeros((height, width))
    mean_simpson = np.zeros((height, width))
    uniform = np.ones((height, width), dtype=bool)
    centre_class = class_1[1::2, 1::2]
    for dy in range(3):
        for dx in range(3):
            rad = radiance_1[dy:dy + 2 * height:2, dx:dx + 2 * width:2]
            mean_trapezoid += trapezoid[dy] * trapezoid[dx] * rad
            mean_simpson += simpson[dy] * simpson[dx] * rad
            uniform &= class_1[dy:dy + 2 * height:2, dx:dx + 2 * width:2] == centre_class
    out = np.where(centre_class // 16 == GROUND, mean_trapezoid, mean_simpson)
    # an edge that bulges into a pixel between two of its border points also crosses the
    # pixel that shares that border: supersample the edge-sharing neighbours too
    padded = np.pad(~uniform, 1)
    mixed = ~uniform
    for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
        mixed |= padded[dy:dy + height, dx:dx + width]

    # pass 2: n x n samples in every pixel near an edge
    line_idx, sample_idx = np.nonzero(mixed)
    return _supersample_pixels(camera_model, scene, grid, line_idx, sample_idx, n, out)


def _supersample_pixels(camera_model, scene: _Tracer, grid: np.ndarray, line_idx: np.ndarray,
                        sample_idx: np.ndarray, n: int, out: np.ndarray) -> np.ndarray:
    """Set ``out[line_idx, sample_idx]`` (box pixels) to the mean of n x n samples each."""
    offsets = (np.arange(n) + 0.5) / n - 0.5
    pixels_per_chunk = max(1, CHUNK_SAMPLES // (n * n))
    for first in range(0, line_idx.size, pixels_per_chunk):
        li = line_idx[first:first + pixels_per_chunk]
        si = sample_idx[first:first + pixels_per_chunk]
        gy = (li[:, None, None] + 1.0 + offsets[None, :, None]) * np.ones((1, 1, n))
        gx = (si[:, None, None] + 1.0 + offsets[None, None, :]) * np.ones((1, n, 1))
        values = _interpolate_points(grid, gy.ravel(), gx.ravel())
        rad, _, _, _ = _trace_grid_points(camera_model, scene, values)
        out[li, si] = rad.reshape(li.size, n * n).mean(axis=1)
    return out


def _psf_kernel(conditions: Conditions) -> np.ndarray | None:
    """The combined disc and motion-blur kernel (None if neither); Gaussian applied apart."""
    kernel = None
    oversample = 8
    if conditions.defocus_disc_radius_px > 0:
        r = conditions.defocus_disc_radius_px
        half = int(math.ceil(r))
        sub = (np.arange(-half * oversample, (half + 1) * oversample) + 0.5) / oversample - 0.5
        yy, xx = np.meshgrid(sub, sub, indexing="ij")
        inside = (xx * xx + yy * yy <= r * r).astype(np.float64)
        size = 2 * half + 1
        kernel = inside.reshape(size, oversample, size, oversample).sum(axis=(1, 3))
    if conditions.motion_blur_length_px > 0:
        length = conditions.motion_blur_length_px
        half = int(math.ceil(length / 2)) + 1
        size = 2 * half + 1
        s = np.linspace(-length / 2, length / 2, int(length * 32) + 1)
        x = half + s * math.cos(conditions.motion_blur_angle_rad)
        y = half + s * math.sin(conditions.motion_blur_angle_rad)
        line = np.zeros((size, size))
        ix, iy = np.floor(x).astype(int), np.floor(y).astype(int)
        fx, fy = x - ix, y - iy
        np.add.at(line, (iy, ix), (1 - fx) * (1 - fy))
        np.add.at(line, (iy, ix + 1), fx * (1 - fy))
        np.add.at(line, (iy + 1, ix), (1 - fx) * fy)
        np.add.at(line, (iy + 1, ix + 1), fx * fy)
        kernel = line if kernel is None else cv2.filter2D(
            np.pad(kernel, half), -1, line, borderType=cv2.BORDER_CONSTANT)
    return None if kernel is None else kernel / kernel.sum()


def apply_psf(image: np.ndarray, conditions: Conditions) -> np.ndarray:
    """Blur ``image`` by the conditions' point-spread function (reflecting borders)."""
    out = image
    if conditions.defocus_sigma_px > 0:
        out = cv2.GaussianBlur(out, (0, 0), conditions.defocus_sigma_px,
                               borderType=cv2.BORDER_REFLECT)
    kernel = _psf_kernel(conditions)
    if kernel is not None:
        out = cv2.filter2D(out, -1, kernel, borderType=cv2.BORDER_REFLECT)
    return out


def add_sensor_noise(signal_dn: np.ndarray, conditions: Conditions,
                     rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Shot and read noise on the (unclipped) signal, then the 12-bit ADC: rounding and
    clipping to 0..4095. A pixel driven past 4095 reads exactly 4095, as a saturated MER
    pixel does.

    Returns ``(image_dn uint16, sigma_dn)``; ``sigma_dn`` is the noise standard deviation
    ``sqrt(read^2 + shot_scale^2 * signal)``, 0 where the signal saturates."""
    noisy = signal_dn
    if conditions.shot_noise_scale > 0:
        quantum = conditions.shot_noise_scale**2
        noisy = rng.poisson(signal_dn / quantum) * quantum
    if conditions.read_noise_dn > 0:
        noisy = noisy + rng.normal(0.0, conditions.read_noise_dn, size=signal_dn.shape)
    saturated = signal_dn >= MAX_DN
    image_dn = np.where(saturated, MAX_DN, np.clip(np.rint(noisy), 0, MAX_DN))
    sigma = np.where(saturated, 0.0, conditions.noise_sigma_dn(signal_dn))
    return image_dn.astype(np.uint16), sigma


def _ring_hidden_fraction(camera_model, scene: _Tracer, image_shape, samples: int = 720):
    """Share of the ring's mid-circle that is not the ring in this image: hidden by a
    nearer object or dust, outside the image, or with the face turned away."""
    r_mid = ring_mid_radius_m(scene.fiducial)
    az = 2 * np.pi * (np.arange(samples) + 0.5) / samples
    pts = scene.tool_points_rover(np.column_stack([r_mid * np.cos(az), r_mid * np.sin(az),
                                                   np.zeros(samples)]))
    pixels, _ = camera_model.project(pts)
    lines, cols = image_shape
    inside = np.all(np.isfinite(pixels), axis=1)
    inside &= (pixels[:, 0] >= -0.5) & (pixels[:, 0] <= cols - 0.5)
    inside &= (pixels[:, 1] >= -0.5) & (pixels[:, 1] <= lines - 0.5)
    if not inside.any():
        return 1.0
    origins, dirs = camera_model.unproject(np.where(inside[:, None], pixels, 0.0))
    origins[~inside] = camera_model.c
    dirs[~inside] = (0.0, 0.0, -1.0)
    _, obj, material, _ = scene.trace(origins, dirs, np.zeros(samples))
    seen = inside & (obj == FACE_PLANE) & (material == RING)
    return float(1.0 - seen.mean())


def _is_visible(camera_model, scene: _Tracer, center_px, image_shape) -> bool:
    """In front of the camera, facing it, and the outer circle inside the image."""
    if not np.all(np.isfinite(center_px)):
        return False
    normal = scene.rotation[:, 2]
    if float(normal @ (np.asarray(camera_model.c) - scene.position_m)) <= 0:
        return False
    az = 2 * np.pi * np.arange(64) / 64
    r = scene.fiducial.outer_radius_m
    pts = scene.tool_points_rover(np.column_stack([r * np.cos(az), r * np.sin(az),
                                                   np.zeros(64)]))
    pixels, range_m = camera_model.project(pts)
    lines, cols = image_shape
    return bool(np.all(np.isfinite(pixels)) and np.all(range_m > 0)
                and np.all((pixels[:, 0] >= -0.5) & (pixels[:, 0] <= cols - 0.5))
                and np.all((pixels[:, 1] >= -0.5) & (pixels[:, 1] <= lines - 0.5)))


def render_eye(camera_model, rover_T_tool, fiducial_config: FiducialConfig,
               conditions: Conditions, rng: np.random.Generator,
               image_shape: tuple[int, int] = (1024, 1024), terrain_seed: int = 0, *,
               scene: SceneDraw | None = None, supersamples: int = SUPERSAMPLES,
               adaptive: bool = True) -> EyeRender:
    """Render the hazcam image of the MB instrument at ``rover_T_tool`` through the TRUE
    ``camera_model`` under ``conditions``.

    Parameters
    ----------
    camera_model : a ``camera_models`` model (CAHV, CAHVOR or CAHVORE) in the rover frame.
    rover_T_tool : (4, 4) true tool pose (tool z = outward normal of the face).
    fiducial_config : ring radii and face size (``epec_ground.config.FiducialConfig``).
    conditions : :class:`Conditions` (or ``Conditions.preset(name)``).
    rng : ``numpy.random.Generator``; draws the scene (unless ``scene`` is given) and then
        the noise.
    image_shape : (lines, samples).
    terrain_seed : seed of the procedural ground texture.
    scene : random scene properties to reuse (both eyes of a pair share one).
    supersamples : samples per pixel axis in the box around the instrument.
    adaptive : supersample only the pixels near a sharp edge (default); False supersamples
        the whole box (the slower reference the adaptive render is checked against).
    """
    if not isinstance(rng, np.random.Generator):
        raise InputError("render_eye: rng must be a numpy.random.Generator")
    if len(image_shape) != 2 or min(image_shape) < 2:
        raise InputError(f"render_eye: image_shape must be (lines, samples) >= 2, "
                         f"got {image_shape}")
    image_shape = (int(image_shape[0]), int(image_shape[1]))
    pose = check_transform(rover_T_tool)
    if scene is None:
        scene = draw_scene(conditions, fiducial_config, rng)
    if conditions.tilt_rad > 0:
        pose = tilted_pose(pose, conditions.tilt_rad, (math.cos(scene.tilt_axis_rad),
                                                       math.sin(scene.tilt_axis_rad), 0.0))
    tracer = _Tracer(rotation=pose[:3, :3].copy(), position_m=pose[:3, 3].copy(),
                    fiducial=fiducial_config, conditions=conditions, draw=scene,
                    sun_tool=SUN_DIRECTION_ROVER @ pose[:3, :3], terrain_seed=terrain_seed)

    terrain = terrain_image(camera_model, image_shape, terrain_seed, conditions.ground_z_m,
                            conditions.terrain_clutter)
    radiance = conditions.terrain_mean_dn * (1 + conditions.terrain_contrast * terrain.texture)
    radiance[terrain.sky] = conditions.sky_dn
    box = _box(camera_model, tracer, image_shape, supersamples)
    if not box.empty:
        radiance[box.slices] = _render_box(camera_model, tracer, box, terrain.texture,
                                           adaptive)

    signal = np.maximum(apply_psf(radiance * conditions.exposure_gain, conditions), 0.0)
    image_dn, sigma = add_sensor_noise(signal, conditions, rng)
    clean = np.minimum(signal, MAX_DN)

    center_px, _ = camera_model.project(pose[:3, 3])
    center_px = np.asarray(center_px, dtype=np.float64)
    return EyeRender(
        image_dn=image_dn,
        image_clean=clean,
        noise_sigma_dn=sigma,
        ring_center_px=center_px,
        visible=_is_visible(camera_model, tracer, center_px, image_shape),
        roi=box,
        rover_T_tool=pose,
        ring_hidden_fraction=_ring_hidden_fraction(camera_model, tracer, image_shape),
        conditions=conditions,
        scene=scene,
    )


def render_pair(left_model, right_model, rover_T_tool, fiducial_config: FiducialConfig,
                conditions: Conditions, rng: np.random.Generator,
                image_shape: tuple[int, int] = (1024, 1024), terrain_seed: int = 0, *,
                supersamples: int = SUPERSAMPLES, adaptive: bool = True) -> PairRender:
    """Render both eyes of a stereo pair of one scene: same terrain, same pose, same random
    scene (glare, shadow, occluders, dust, tilt); independent sensor noise per eye."""
    if not isinstance(rng, np.random.Generator):
        raise InputError("render_pair: rng must be a numpy.random.Generator")
    scene = draw_scene(conditions, fiducial_config, rng)
    kwargs = dict(image_shape=image_shape, terrain_seed=terrain_seed, scene=scene,
                  supersamples=supersamples, adaptive=adaptive)
    left = render_eye(left_model, rover_T_tool, fiducial_config, conditions, rng, **kwargs)
    right = render_eye(right_model, rover_T_tool, fiducial_config, conditions, rng, **kwargs)
    return PairRender(left=left, right=right, scene=scene)

