"""A second hazcam renderer, with another optical model than ``sim.render``, to judge the
ring detector's stated sigma on images it was not developed on (issue 29 item 6).

``sim.render`` (the renderer the detector was tuned on) supersamples only near edges with
bilinearly interpolated rays, blurs by a Gaussian/disc/line kernel on the pixel grid and
adds Gaussian-read plus scaled-Poisson noise in DN. Here instead:

* every sub-pixel sample (``supersamples``² per pixel over the whole crop) is an exact ray
  of the camera model (``unproject`` at the sample, no interpolation), intersected with the
  face plane and the ground;
* the scene is lit: Lambertian albedos (window, ring, face, bezel; a ground of random
  sinusoids in ground coordinates) under a sun and a diffuse sky, the ring's painted edges
  a linear ramp ``edge_ramp_m`` wide rather than a step; glare is a specular spot (a 2-D
  Gaussian on the face, saturating), a shadow takes the direct light only, with a linear
  penumbra;
* the optics are a diffraction (Airy) pattern or a Gaussian, plus an aberration Gaussian, a
  defocus pillbox and a motion line, all convolved on the sub-pixel grid;
* each pixel integrates the sub-pixel irradiance over its active area only (square, fill
  factor ``fill_factor``), then charge diffuses to the four neighbours (``crosstalk``);
* the sensor counts electrons: Poisson shot noise, Gaussian read noise in electrons, a
  fixed photo-response non-uniformity, a gain in electrons per DN, a bias, the 12-bit ADC.

``compress_wavelet`` is a wavelet codec at a given rate in bits per pixel (JPEG 2000 through
OpenCV, a bit-plane wavelet coder as MER's ICER is), applied to a segment the size of an
ICER segment around the ring. The true centre is the tool origin projected by the camera
model, as for ``sim.render``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from camera_models import crop_camera_model
from epec_ground.base.errors import InputError
from epec_ground.config import FiducialConfig
from epec_ground.sim.render import tilted_pose

#: Largest value of a 12-bit sample.
MAX_DN = 4095
#: First zero of the Airy pattern 2 J1(x) / x.
AIRY_FIRST_ZERO = 3.8317059702075125
#: Unit vector toward the sun, rover frame (+z down): elevation ~55 degrees, behind the
#: rover on its right (it lights a face turned toward the front hazcams).
SUN_DIRECTION_ROVER = np.array([-0.35, 0.45, -0.82]) / np.linalg.norm([-0.35, 0.45, -0.82])
#: Sinusoids of the ground texture (of the 12 drawn).
GROUND_WAVES = 6
#: Width of the dark bezel beyond the face edge (m).
BEZEL_WIDTH_M = 0.006


@dataclass(frozen=True)
class Optics:
    """Everything of a ``render2`` image besides camera, pose and ring size.

    Photometry: albedos (0-1) of the sensor window, the ring, the face, the bezel and the
    ground (mean, relative texture amplitude); ``irradiance_e`` electrons a unit albedo
    collects from the sun at normal incidence plus the sky (``diffuse_fraction`` of it from
    the sky, unshadowed); ``edge_ramp_m`` width of the ring's painted edges.
    Optics: ``psf`` ``"airy"`` (first dark ring at ``airy_zero_px``) or ``"gaussian"``
    (``psf_sigma_px``); ``aberration_sigma_px`` Gaussian convolved in any case;
    ``defocus_radius_px`` pillbox; ``motion_length_px``/``motion_angle_rad`` a line.
    Pixel: ``supersamples`` per axis, ``fill_factor`` active share of the pixel,
    ``crosstalk`` share of the charge diffusing to each of the four neighbours.
    Sensor: ``gain_e_per_dn``, ``read_noise_e``, ``prnu`` (1-sigma relative response),
    ``bias_dn``, ``shot_noise``.
    Scene: ``glare_peak`` (specular spot peak over the ring's radiance, 0 none) and
    ``glare_radius_m``; ``shadow_factor`` of the direct light in the shadow (1 none),
    ``shadow_penumbra_m``; ``tilt_rad`` oblique view; ``ground_z_m``.
    """

    window_albedo: float = 0.10
    ring_albedo: float = 0.55
    face_albedo: float = 0.22
    bezel_albedo: float = 0.05
    ground_albedo: float = 0.25
    ground_texture: float = 0.30
    irradiance_e: float = 150_000.0
    diffuse_fraction: float = 0.30
    edge_ramp_m: float = 0.00015
    psf: str = "airy"
    airy_zero_px: float = 0.9
    psf_sigma_px: float = 0.45
    aberration_sigma_px: float = 0.25
    astigmatism: float = 1.0
    coma_px: float = 0.4
    defocus_radius_px: float = 0.0
    motion_length_px: float = 0.0
    motion_angle_rad: float = 0.0
    supersamples: int = 4
    fill_factor: float = 0.80
    crosstalk: float = 0.03
    gain_e_per_dn: float = 35.0
    read_noise_e: float = 25.0
    prnu: float = 0.004
    bias_dn: float = 12.0
    shot_noise: bool = True
    glare_peak: float = 0.0
    glare_radius_m: float = 0.0025
    shadow_factor: float = 1.0
    shadow_penumbra_m: float = 0.0015
    tilt_rad: float = 0.0
    ground_z_m: float = 0.29
    name: str = "nominal"

    def __post_init__(self) -> None:
        if self.psf not in ("airy", "gaussian"):
            raise InputError(f"render2 optics {self.name!r}: psf must be 'airy' or "
                             f"'gaussian', got {self.psf!r}")
        if not (0.0 < self.fill_factor <= 1.0 and self.supersamples >= 1
                and 0.0 <= self.crosstalk < 0.25 and 0.0 <= self.tilt_rad < math.pi / 2):
            raise InputError(f"render2 optics {self.name!r}: fill_factor in (0, 1], "
                             "supersamples >= 1, crosstalk in [0, 0.25), tilt in [0, pi/2)")

    @classmethod
    def preset(cls, name: str, **overrides) -> Optics:
        """The named condition (``PRESETS``), with optional overrides."""
        if name not in PRESETS:
            raise InputError(f"unknown render2 preset {name!r}; known: "
                             f"{', '.join(sorted(PRESETS))}")
        return cls(name=name, **{**PRESETS[name], **overrides})

    def replace(self, **changes) -> Optics:
        return dataclasses.replace(self, **changes)


#: Named conditions of the second renderer (overrides of the nominal ``Optics``).
PRESETS: dict[str, dict] = {
    "nominal": {},
    "clean": {"shot_noise": False, "read_noise_e": 0.0, "prnu": 0.0},
    # a tenth of the light and a noisier readout: ring-edge SNR ~25
    "noise": {"irradiance_e": 15_000.0, "read_noise_e": 120.0},
    "glare": {"glare_peak": 4.0},
    "blur": {"defocus_radius_px": 1.8, "motion_length_px": 3.0,
             "motion_angle_rad": math.radians(-35.0)},
    "shadow": {"shadow_factor": 0.15},
    "oblique": {"tilt_rad": math.radians(55.0)},
    # a Gaussian lens, a full-fill sensor and no crosstalk: the other optical model
    "gaussian_psf": {"psf": "gaussian", "fill_factor": 1.0, "crosstalk": 0.0},
}


@dataclass(frozen=True)
class Draw:
    """The random parts of one scene: glare spot (azimuth, radius fraction across the
    ring), shadow line (normal azimuth, offset), tilt axis, ground texture phases."""

    glare_azimuth_rad: float
    glare_radial: float
    shadow_normal_rad: float
    shadow_offset_m: float
    tilt_axis_rad: float
    ground_waves: np.ndarray  # (K, 4): kx, ky (rad/m), phase, amplitude


def draw(rng: np.random.Generator) -> Draw:
    """The random scene draw (a fixed number of draws whatever the optics)."""
    waves = np.column_stack([
        *(np.array(rng.uniform(-1, 1, (2, 12))) * 2 * np.pi / rng.uniform(0.01, 0.3, 12)),
        rng.uniform(0, 2 * np.pi, 12), rng.uniform(0.3, 1.0, 12)])[:GROUND_WAVES]
    return Draw(glare_azimuth_rad=float(rng.uniform(-np.pi, np.pi)),
                glare_radial=float(rng.uniform(0.2, 0.8)),
                shadow_normal_rad=float(rng.uniform(-np.pi, np.pi)),
                shadow_offset_m=float(rng.uniform(-0.5, 0.5) * 0.0125),
                tilt_axis_rad=float(rng.uniform(-np.pi, np.pi)),
                ground_waves=waves)


@dataclass(frozen=True, eq=False)
class Render2:
    """A crop rendered by the second renderer: ``image_dn`` (uint16), ``signal_dn`` (the
    same before noise and quantization), ``ring_center_px`` (the tool origin projected,
    in the crop), ``rover_T_tool`` (the pose rendered, tilt included), ``optics``."""

    image_dn: np.ndarray
    signal_dn: np.ndarray
    ring_center_px: np.ndarray
    rover_T_tool: np.ndarray
    optics: Optics


def _albedo_of_radius(r_m: np.ndarray, fiducial: FiducialConfig, optics: Optics) -> np.ndarray:
    """Albedo of the face plane at radius ``r_m``: window, ring, face and bezel, the ring's
    two painted edges a linear ramp ``edge_ramp_m`` wide; NaN beyond the bezel."""
    half = max(optics.edge_ramp_m, 1e-9) / 2

    def ramp(edge):  # 0 inside the edge, 1 outside, linear over the ramp
        return np.clip((r_m - edge + half) / (2 * half), 0.0, 1.0)

    inner, outer = ramp(fiducial.inner_radius_m), ramp(fiducial.outer_radius_m)
    albedo = optics.window_albedo + (optics.ring_albedo - optics.window_albedo) * inner
    albedo = albedo + (optics.face_albedo - optics.ring_albedo) * outer
    albedo = np.where(r_m > fiducial.face_radius_m, optics.bezel_albedo, albedo)
    return np.where(r_m > fiducial.face_radius_m + BEZEL_WIDTH_M, np.nan, albedo)


def _radiance_e(origins, dirs, pose, fiducial: FiducialConfig, optics: Optics,
                scene: Draw) -> np.ndarray:
    """Electrons per sample at full fill: the face plane where a ray meets it on its front
    within the bezel, else the ground plane, else the sky."""
    rot, position = pose[:3, :3], pose[:3, 3]
    o_t = (origins - position) @ rot
    d_t = dirs @ rot
    with np.errstate(divide="ignore", invalid="ignore"):
        t_face = -o_t[:, 2] / d_t[:, 2]
    hit = (d_t[:, 2] < 0) & (t_face > 0)
    xy = o_t[:, :2] + t_face[:, None] * d_t[:, :2]
    r = np.where(hit, np.hypot(xy[:, 0], xy[:, 1]), np.inf)
    albedo = _albedo_of_radius(r, fiducial, optics)
    on_face = hit & np.isfinite(albedo)

    sun = SUN_DIRECTION_ROVER
    direct = (1.0 - optics.diffuse_fraction) * max(float(rot[:, 2] @ sun), 0.0)
    light = np.full(r.shape, direct)
    if optics.shadow_factor < 1.0:
        normal = np.array([math.cos(scene.shadow_normal_rad), math.sin(scene.shadow_normal_rad)])
        distance = xy @ normal - scene.shadow_offset_m
        lit = np.clip(0.5 - distance / max(optics.shadow_penumbra_m, 1e-9), 0.0, 1.0)
        light = light * (optics.shadow_factor + (1.0 - optics.shadow_factor) * lit)
    face = optics.irradiance_e * albedo * (light + optics.diffuse_fraction)
    if optics.glare_peak > 0:
        radius = fiducial.inner_radius_m + scene.glare_radial * (
            fiducial.outer_radius_m - fiducial.inner_radius_m)
        centre = radius * np.array([math.cos(scene.glare_azimuth_rad),
                                    math.sin(scene.glare_azimuth_rad)])
        d2 = np.sum((xy - centre) ** 2, axis=1)
        face = face + optics.glare_peak * optics.irradiance_e * optics.ring_albedo * \
            np.exp(-0.5 * d2 / optics.glare_radius_m ** 2)

    # the ground (+z down) where the face is not hit, a sky beyond the horizon
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = (optics.ground_z_m - origins[:, 2]) / dirs[:, 2]
    ground_hit = (dirs[:, 2] > 0) & (t_ground > 0) & (t_ground < 60.0)
    seen = ground_hit & ~on_face
    g = origins[seen, :2] + t_ground[seen, None] * dirs[seen, :2]
    waves = scene.ground_waves
    texture = np.zeros(g.shape[0])
    for kx, ky, phase, amplitude in waves:
        texture += amplitude * np.sin(g[:, 0] * kx + g[:, 1] * ky + phase)
    texture /= np.sqrt(np.sum(waves[:, 3] ** 2) / 2)
    ground_sun = (1.0 - optics.diffuse_fraction) * max(float(-sun[2]), 0.0)
    ground = np.zeros(r.shape)
    ground[seen] = optics.irradiance_e * optics.ground_albedo * \
        np.clip(1.0 + optics.ground_texture * texture, 0.05, None) * \
        (ground_sun + optics.diffuse_fraction)
    sky = 0.6 * optics.irradiance_e * optics.ground_albedo
    out = np.where(ground_hit, ground, sky)
    return np.where(on_face, face, out)


def _psf_kernel(optics: Optics, field=(0.0, 0.0)) -> np.ndarray:
    """The optics' point-spread function on the sub-pixel grid (normalized): Airy or
    Gaussian, convolved with the aberration (a Gaussian stretched along the radial
    direction by ``astigmatism`` x field², then a one-sided exponential tail along it of
    ``coma_px`` x field: a skewed PSF, whose median is not its mean), the defocus pillbox
    and the motion line. ``field`` (2,) is the position in the image relative to its
    centre, in half image widths."""
    s = optics.supersamples
    field = np.asarray(field, dtype=float)
    rho = float(np.hypot(*field))
    radial = field / rho if rho > 1e-9 else np.array([1.0, 0.0])
    sigma_r = optics.aberration_sigma_px * (1.0 + optics.astigmatism * rho ** 2)
    tail_px = optics.coma_px * rho
    reach_px = 3.0 + optics.defocus_radius_px + optics.motion_length_px / 2 + \
        3 * sigma_r + 6 * tail_px
    half = int(math.ceil(reach_px * s))
    u = (np.arange(-half, half + 1)) / s
    yy, xx = np.meshgrid(u, u, indexing="ij")
    rr = np.hypot(xx, yy)
    if optics.psf == "airy":
        from scipy.special import j1

        x = AIRY_FIRST_ZERO * rr / optics.airy_zero_px
        with np.errstate(invalid="ignore", divide="ignore"):
            kernel = np.where(x > 1e-9, (2 * j1(x) / x) ** 2, 1.0)
    else:
        kernel = np.exp(-0.5 * (rr / optics.psf_sigma_px) ** 2)
    kernel = kernel / kernel.sum()

    def convolve(k, other):
        return cv2.filter2D(k, -1, np.flip(other), borderType=cv2.BORDER_CONSTANT)

    along_r = xx * radial[0] + yy * radial[1]
    across_r = -xx * radial[1] + yy * radial[0]
    if optics.aberration_sigma_px > 0:
        kernel = convolve(kernel, np.exp(-0.5 * ((along_r / sigma_r) ** 2 +
                                                 (across_r / optics.aberration_sigma_px) ** 2)))
    if tail_px > 0:
        near = np.abs(across_r) <= 0.5 / s
        kernel = convolve(kernel, np.where(near & (along_r >= 0),
                                           np.exp(-np.maximum(along_r, 0) / tail_px), 0.0))
    if optics.defocus_radius_px > 0:
        kernel = convolve(kernel, (rr <= optics.defocus_radius_px).astype(float))
    if optics.motion_length_px > 0:
        along = xx * math.cos(optics.motion_angle_rad) + yy * math.sin(optics.motion_angle_rad)
        across = -xx * math.sin(optics.motion_angle_rad) + yy * math.cos(optics.motion_angle_rad)
        line = ((np.abs(along) <= optics.motion_length_px / 2) &
                (np.abs(across) <= 0.5 / s)).astype(float)
        kernel = convolve(kernel, line)
    return kernel / kernel.sum()


def _aperture_weights(optics: Optics) -> np.ndarray:
    """(s,) weight of each sub-pixel sample across one pixel axis: its overlap with the
    pixel's active width sqrt(fill factor), centred on the pixel."""
    s = optics.supersamples
    width = math.sqrt(optics.fill_factor)
    lo = np.arange(s) / s - 0.5
    hi = lo + 1.0 / s
    return np.clip(np.minimum(hi, width / 2) - np.maximum(lo, -width / 2), 0.0, None) * s


def render_crop(camera_model, rover_T_tool: np.ndarray, fiducial: FiducialConfig,
                optics: Optics, rng: np.random.Generator, size_px: int = 160,
                scene: Draw | None = None, field_offset_px=(0.0, 0.0)) -> Render2:
    """Render a ``size_px`` square image through ``camera_model`` (already cropped: the
    image's pixel (0, 0) is the model's; ``field_offset_px`` the crop's origin in the
    1024 x 1024 frame, for the field-dependent PSF), the MB face at ``rover_T_tool``
    (turned by ``optics.tilt_rad`` about the drawn axis)."""
    if not isinstance(rng, np.random.Generator):
        raise InputError("render2.render_crop: rng must be a numpy.random.Generator")
    scene = draw(rng) if scene is None else scene
    pose = np.array(rover_T_tool, dtype=float)
    if optics.tilt_rad > 0:
        pose = tilted_pose(pose, optics.tilt_rad, (math.cos(scene.tilt_axis_rad),
                                                   math.sin(scene.tilt_axis_rad), 0.0))
    s = optics.supersamples
    centre, _ = camera_model.project(pose[:3, 3])
    centre = np.asarray(centre, dtype=float).reshape(2)
    field = (centre + np.asarray(field_offset_px, float) - 511.5) / 512.0
    kernel = _psf_kernel(optics, field)
    half = kernel.shape[0] // 2
    u = (np.arange(kernel.shape[0]) - half) / s
    centroid = np.array([np.sum(kernel.sum(axis=0) * u), np.sum(kernel.sum(axis=1) * u)])
    pad = kernel.shape[0] // 2 // s + 2                       # whole pixels of PSF reach
    n = size_px + 2 * pad
    sub = (np.arange(n * s) + 0.5) / s - 0.5 - pad            # pixel centres at integers
    gy, gx = np.meshgrid(sub, sub, indexing="ij")
    origins, dirs = camera_model.unproject(np.column_stack([gx.ravel(), gy.ravel()]))
    origins, dirs = np.asarray(origins, float), np.asarray(dirs, float)
    bad = ~np.all(np.isfinite(dirs), axis=1)
    dirs[bad] = (0.0, 0.0, -1.0)
    origins[bad] = np.asarray(camera_model.c, float)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    radiance = _radiance_e(origins, dirs, pose, fiducial, optics, scene).reshape(n * s, n * s)
    blurred = cv2.filter2D(radiance, -1, np.flip(kernel), borderType=cv2.BORDER_REFLECT)
    weights = _aperture_weights(optics)
    pixel = np.einsum("iajb,a,b->ij", blurred.reshape(n, s, n, s), weights, weights) / \
        (weights.sum() ** 2) * optics.fill_factor
    if optics.crosstalk > 0:
        c = optics.crosstalk
        pixel = cv2.filter2D(pixel, -1, np.array([[0, c, 0], [c, 1 - 4 * c, c], [0, c, 0]]),
                             borderType=cv2.BORDER_REFLECT)
    electrons = pixel[pad:pad + size_px, pad:pad + size_px]
    response = 1.0 + optics.prnu * rng.standard_normal(electrons.shape)
    mean_e = electrons * response
    counted = rng.poisson(mean_e).astype(float) if optics.shot_noise else mean_e
    if optics.read_noise_e > 0:
        counted = counted + rng.normal(0.0, optics.read_noise_e, counted.shape)
    signal_dn = mean_e / optics.gain_e_per_dn + optics.bias_dn
    image = np.clip(np.rint(counted / optics.gain_e_per_dn + optics.bias_dn), 0, MAX_DN)
    return Render2(image_dn=image.astype(np.uint16), signal_dn=np.minimum(signal_dn, MAX_DN),
                   ring_center_px=centre + centroid,
                   rover_T_tool=pose, optics=optics)


def render_frame(camera_model, rover_T_tool, fiducial: FiducialConfig, optics: Optics,
                 rng: np.random.Generator, crop_centre_px, image_shape=(1024, 1024),
                 size_px: int = 160) -> tuple[np.ndarray, Render2, np.ndarray]:
    """A ``size_px`` crop around ``crop_centre_px`` rendered through the full
    ``camera_model`` and pasted into a frame of ``image_shape`` filled with the crop's
    median. Returns (frame uint16, the crop's ``Render2``, crop origin (x, y))."""
    top = np.array([image_shape[1], image_shape[0]]) - size_px
    origin = np.clip(np.floor(np.asarray(crop_centre_px, float)) - size_px // 2, 0, top)
    crop = render_crop(crop_camera_model(camera_model, origin), rover_T_tool, fiducial,
                       optics, rng, size_px, field_offset_px=origin)
    frame = np.full(image_shape, np.median(crop.image_dn), dtype=np.uint16)
    x0, y0 = origin.astype(int)
    frame[y0:y0 + size_px, x0:x0 + size_px] = crop.image_dn
    return frame, crop, origin


def _encode_jp2(image: np.ndarray, x1000: int) -> bytes:
    ok, data = cv2.imencode(".jp2", image, [cv2.IMWRITE_JPEG2000_COMPRESSION_X1000, x1000])
    if not ok:
        raise InputError("OpenCV could not write JPEG 2000 here")
    return data.tobytes()


def compress_wavelet(image_dn: np.ndarray, rate_bpp: float) -> tuple[np.ndarray, float]:
    """``image_dn`` (uint16, 12-bit) through a wavelet codec at ``rate_bpp`` bits per pixel:
    JPEG 2000 (OpenCV's OpenJPEG), its compression setting found by bisection so that the
    code stream (headers included) is at most ``rate_bpp`` bits per pixel. Returns the
    decoded image (uint16) and the rate reached (bits per pixel)."""
    image = np.ascontiguousarray(image_dn, dtype=np.uint16)
    pixels = image.size
    lo, hi, best = 1, 1000, None
    while lo <= hi:
        mid = (lo + hi) // 2
        data = _encode_jp2(image, mid)
        rate = 8.0 * len(data) / pixels
        if rate <= rate_bpp:
            best, lo = (data, rate), mid + 1
        else:
            hi = mid - 1
    if best is None:
        raise InputError(f"JPEG 2000 cannot reach {rate_bpp:g} bits per pixel on a "
                         f"{image.shape} image")
    decoded = cv2.imdecode(np.frombuffer(best[0], np.uint8), cv2.IMREAD_UNCHANGED)
    return np.clip(decoded, 0, MAX_DN).astype(np.uint16), best[1]
