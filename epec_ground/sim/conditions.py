"""Imaging conditions of a simulated hazcam image, and the random draws of one scene.

A :class:`Conditions` holds every knob of :func:`epec_ground.sim.render.render_eye` with
its unit in its name; ``Conditions.preset(name)`` gives the named situations a user meets on
Mars (noise, blur, glare, shadow, occlusion, low contrast, bad exposure, oblique views) and
the negatives used in false-positive tests (``no_ring``, ``occluded_majority``). Every
default is listed in docs/simulation.md.

Radiances are expressed directly in DN at ``exposure_gain = 1`` (the image a nominal
exposure would give before noise), so "step of the ring edge" and "noise sigma" are in the
same unit and the ring-edge SNR of a preset can be read off its parameters
(:meth:`Conditions.ring_edge_snr`).

What is random in a scene (where the glare lobe sits on the ring, the line of a shadow, the
path of a cable, where dust settled, the axis of an oblique tilt) is drawn once per scene
by :func:`draw_scene` into a :class:`SceneDraw`, so both eyes of a stereo pair see the same
3-D scene; only the sensor noise is drawn per eye.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from epec_ground.base.errors import ConfigError
from epec_ground.config import FiducialConfig

#: Largest value of a 12-bit MER image sample.
MAX_DN = 4095


@dataclass(frozen=True)
class Conditions:
    """Everything that shapes one simulated image besides the camera and the arm pose.

    Photometry (DN at ``exposure_gain = 1``)
        ``face_dn`` instrument face; ``ring_to_face_ratio`` ring / face (> 1 bright ring,
        < 1 reversed polarity); ``window_to_face_ratio`` sensor window (inside the inner
        circle) / face; ``bezel_dn`` the dark surround between the face and the body edge;
        ``body_dn`` the turret body; ``dust_dn``, ``cable_dn``, ``arm_dn`` occluders;
        ``terrain_mean_dn`` and ``terrain_contrast`` (relative amplitude of the procedural
        texture); ``terrain_clutter`` (0-1: density of ring-sized rounded pebbles, the
        false rings of real terrain); ``sky_dn``; ``ring_present`` (False: face without
        ring, a negative).
    Exposure
        ``exposure_gain`` multiplies every radiance; the sensor saturates at 4095 DN.
    Noise (paper §3.2 detector validation; SNR = ring-edge step / sigma)
        ``read_noise_dn`` Gaussian sigma; ``shot_noise_scale``: shot-noise sigma is
        ``shot_noise_scale * sqrt(signal_dn)`` (Poisson in units of ``shot_noise_scale**2``
        DN, i.e. ``1 / shot_noise_scale**2`` electrons per DN).
    Blur (point-spread function applied to the whole image)
        ``defocus_sigma_px`` Gaussian; ``defocus_disc_radius_px`` uniform disc;
        ``motion_blur_length_px`` and ``motion_blur_angle_rad`` a line PSF.
    Glare
        ``glare_peak_dn`` specular lobe added to the ring, Gaussian in azimuth around a drawn
        angle with ``glare_width_rad`` sigma (peaks above 4095 saturate).
    Shadow
        ``shadow_factor`` (1 = none) darkens everything on the face on one side of a drawn
        straight line on the face plane, with a ``shadow_penumbra_m`` soft edge.
    Occlusion
        ``occlusion_fraction`` of the ring's mid-circle perimeter hidden (seen along the
        face normal) by a cable of radius ``cable_radius_m`` (0: none), ``dust_spot_count``
        spots of radius ``dust_spot_radius_m`` on the ring, and the arm covering a sector
        that makes up the rest. Above 0.5 the ring is more than half hidden (a negative).
    Geometry
        ``tilt_rad``: the tool is turned by this angle about a drawn axis in its face plane
        through its origin (an oblique view when the given pose faces the camera);
        ``ground_z_m``: height of the flat ground in the rover frame (+z down).
    """

    face_dn: float = 800.0
    ring_to_face_ratio: float = 2.5
    window_to_face_ratio: float = 0.45
    bezel_dn: float = 180.0
    body_dn: float = 320.0
    dust_dn: float = 1050.0
    cable_dn: float = 260.0
    arm_dn: float = 560.0
    terrain_mean_dn: float = 1100.0
    terrain_contrast: float = 0.35
    terrain_clutter: float = 0.0
    sky_dn: float = 1700.0
    ring_present: bool = True
    exposure_gain: float = 1.0
    read_noise_dn: float = 2.5
    shot_noise_scale: float = 0.15
    defocus_sigma_px: float = 0.0
    defocus_disc_radius_px: float = 0.0
    motion_blur_length_px: float = 0.0
    motion_blur_angle_rad: float = 0.0
    glare_peak_dn: float = 0.0
    glare_width_rad: float = 0.30
    shadow_factor: float = 1.0
    shadow_penumbra_m: float = 0.0005
    occlusion_fraction: float = 0.0
    cable_radius_m: float = 0.0
    dust_spot_count: int = 0
    dust_spot_radius_m: float = 0.0012
    tilt_rad: float = 0.0
    ground_z_m: float = 0.29
    name: str = field(default="nominal", compare=False)

    def __post_init__(self) -> None:
        def check(ok: bool, what: str) -> None:
            if not ok:
                raise ConfigError(f"conditions {self.name!r}: {what}")

        for key in ("face_dn", "bezel_dn", "body_dn", "dust_dn", "cable_dn", "arm_dn",
                    "terrain_mean_dn", "sky_dn", "read_noise_dn", "shot_noise_scale",
                    "defocus_sigma_px", "defocus_disc_radius_px", "motion_blur_length_px",
                    "glare_peak_dn", "shadow_penumbra_m", "cable_radius_m",
                    "dust_spot_radius_m"):
            value = getattr(self, key)
            check(math.isfinite(value) and value >= 0, f"{key} must be finite and >= 0, "
                  f"got {value}")
        check(self.ring_to_face_ratio > 0, "ring_to_face_ratio must be > 0")
        check(self.window_to_face_ratio > 0, "window_to_face_ratio must be > 0")
        check(0 <= self.terrain_contrast < 1, "terrain_contrast must be in [0, 1)")
        check(0 <= self.terrain_clutter <= 1, "terrain_clutter must be in [0, 1]")
        check(self.exposure_gain > 0, "exposure_gain must be > 0")
        check(0 <= self.shadow_factor <= 1, "shadow_factor must be in [0, 1]")
        check(self.glare_width_rad > 0, "glare_width_rad must be > 0")
        check(0 <= self.occlusion_fraction <= 1, "occlusion_fraction must be in [0, 1]")
        check(self.dust_spot_count >= 0, "dust_spot_count must be >= 0")
        check(0 <= self.tilt_rad < math.pi / 2, "tilt_rad must be in [0, pi/2)")
        check(math.isfinite(self.ground_z_m), "ground_z_m must be finite")

    # --- derived values -----------------------------------------------------------------

    @property
    def ring_dn(self) -> float:
        """Ring radiance in DN at unit gain (0 contrast to the face when the ring is absent)."""
        return self.face_dn * (self.ring_to_face_ratio if self.ring_present else 1.0)

    @property
    def window_dn(self) -> float:
        """Sensor-window radiance in DN at unit gain."""
        return self.face_dn * self.window_to_face_ratio

    def noise_sigma_dn(self, signal_dn):
        """Standard deviation of the sensor noise at a noise-free signal (DN), any shape."""
        signal = np.maximum(np.asarray(signal_dn, dtype=np.float64), 0.0)
        return np.sqrt(self.read_noise_dn**2 + self.shot_noise_scale**2 * signal)

    def ring_edge_snr(self) -> float:
        """Nominal SNR of the ring's outer edge: |ring - face| step / noise sigma at the mean
        of the two levels, after gain and saturation (no glare, shadow or blur)."""
        ring = min(self.exposure_gain * self.ring_dn, MAX_DN)
        face = min(self.exposure_gain * self.face_dn, MAX_DN)
        sigma = float(self.noise_sigma_dn(0.5 * (ring + face)))
        return math.inf if sigma == 0 else abs(ring - face) / sigma

    # --- presets ------------------------------------------------------------------------

    @classmethod
    def preset(cls, name: str, **overrides) -> Conditions:
        """The named condition ``name`` (see :data:`PRESETS`), with optional overrides."""
        if name not in PRESETS:
            raise ConfigError(
                f"unknown conditions preset {name!r}; known: {', '.join(sorted(PRESETS))}"
            )
        values = dict(PRESETS[name])
        values.update(overrides)
        return cls(name=name, **values)

    def replace(self, **changes) -> Conditions:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


#: Ring-edge step of the nominal photometry (ring 2000 DN, face 800 DN).
_NOMINAL_STEP_DN = 800.0 * 2.5 - 800.0
#: Mean signal at the nominal ring edge.
_NOMINAL_EDGE_SIGNAL_DN = 0.5 * (800.0 * 2.5 + 800.0)


def _noise_for_snr(snr: float, read_share: float) -> dict[str, float]:
    """Read and shot noise giving ``snr`` at the nominal ring edge: the total sigma is
    step / snr, the read-noise sigma ``read_share`` times it, shot noise the rest (in
    quadrature)."""
    sigma = _NOMINAL_STEP_DN / snr
    read = read_share * sigma
    shot = math.sqrt((sigma**2 - read**2) / _NOMINAL_EDGE_SIGNAL_DN)
    return {"read_noise_dn": read, "shot_noise_scale": shot}


#: Named conditions: field overrides of the nominal defaults (docs/simulation.md).
PRESETS: dict[str, dict] = {
    "nominal": {},
    "clean": {"read_noise_dn": 0.0, "shot_noise_scale": 0.0},
    "noise": _noise_for_snr(20.0, 0.35),
    "heavy_noise": _noise_for_snr(5.0, 0.35),
    "blur": {"defocus_sigma_px": 1.5, "motion_blur_length_px": 4.0,
             "motion_blur_angle_rad": math.radians(30.0)},
    "defocus": {"defocus_disc_radius_px": 2.5},
    "motion_blur": {"motion_blur_length_px": 7.0, "motion_blur_angle_rad": math.radians(-20.0)},
    "glare": {"glare_peak_dn": 12000.0, "glare_width_rad": 0.30},
    "shadow": {"shadow_factor": 0.30},
    "hard_shadow": {"shadow_factor": 0.12, "shadow_penumbra_m": 0.0},
    "occlusion": {"occlusion_fraction": 0.30, "cable_radius_m": 0.0015, "dust_spot_count": 3},
    "low_contrast": {"ring_to_face_ratio": 1.04, "window_to_face_ratio": 0.97},
    "exposure_low": {"exposure_gain": 0.04},
    "exposure_high": {"exposure_gain": 3.0},
    "oblique": {"tilt_rad": math.radians(60.0)},
    "reversed_polarity": {"ring_to_face_ratio": 0.40, "window_to_face_ratio": 1.3},
    # a dark ring a little darker than the sensor window inside it: a weak inner edge
    # (120 DN against the outer circle's 560; edges.WEAK_CIRCLE_RATIO)
    "dark_ring": {"ring_to_face_ratio": 0.30},
    "no_ring": {"ring_present": False},
    "clutter": {"terrain_clutter": 0.7, "terrain_contrast": 0.6},
    "occluded_majority": {"occlusion_fraction": 0.70},
}

#: Presets whose image must NOT yield a ring detection (false-positive tests).
NEGATIVE_PRESETS = ("no_ring", "occluded_majority")


# ----------------------------------------------------------------------------------------
# the random draws of one scene


@dataclass(frozen=True, eq=False)
class SceneDraw:
    """Random properties of one 3-D scene, shared by both eyes (tool-frame angles/offsets).

    Attributes
    ----------
    glare_azimuth_rad : centre of the glare lobe on the ring.
    shadow_normal_rad, shadow_offset_m : the shadow line is ``n . xy = offset`` on the face
        plane, ``n = (cos, sin)``; the side ``n . xy > offset`` is darkened.
    cable_direction_rad, cable_offset_m : the cable axis runs along
        ``(cos, sin)`` at signed distance ``offset`` from the tool origin.
    arm_start_rad, arm_extent_rad : the arm covers azimuths ``[start, start + extent)``.
    dust_xy_m : (K, 2) centres of the dust spots on the face plane.
    tilt_axis_rad : azimuth (in the face plane) of the oblique-tilt axis.
    """

    glare_azimuth_rad: float
    shadow_normal_rad: float
    shadow_offset_m: float
    cable_direction_rad: float
    cable_offset_m: float
    arm_start_rad: float
    arm_extent_rad: float
    dust_xy_m: np.ndarray
    tilt_axis_rad: float


#: Height above the face plane of the cable axis beyond its radius, and of the arm plate.
CABLE_CLEARANCE_M = 0.0005
ARM_HEIGHT_M = 0.003
#: Angular samples of the ring's mid-circle used to size the arm sector.
_SECTOR_SAMPLES = 7200


def ring_mid_radius_m(fiducial: FiducialConfig) -> float:
    """Radius of the circle half-way across the ring (where occlusion is measured)."""
    return 0.5 * (fiducial.inner_radius_m + fiducial.outer_radius_m)


def cable_hidden_angles(azimuth_rad: np.ndarray, scene: SceneDraw, radius_m: float,
                        cable_radius_m: float) -> np.ndarray:
    """Which points of the circle of ``radius_m`` (at ``azimuth_rad``) lie under the cable,
    seen along the face normal."""
    if cable_radius_m <= 0:
        return np.zeros(np.shape(azimuth_rad), dtype=bool)
    normal = scene.cable_direction_rad + math.pi / 2
    distance = radius_m * np.cos(azimuth_rad - normal) - scene.cable_offset_m
    return np.abs(distance) < cable_radius_m


def dust_hidden_angles(azimuth_rad: np.ndarray, scene: SceneDraw, radius_m: float,
                       dust_radius_m: float) -> np.ndarray:
    """Which points of the circle of ``radius_m`` lie under a dust spot."""
    if scene.dust_xy_m.shape[0] == 0:
        return np.zeros(np.shape(azimuth_rad), dtype=bool)
    pts = radius_m * np.stack([np.cos(azimuth_rad), np.sin(azimuth_rad)], axis=-1)
    dist2 = ((pts[:, None, :] - scene.dust_xy_m[None, :, :]) ** 2).sum(axis=-1)
    return (dist2 < dust_radius_m**2).any(axis=1)


def draw_scene(conditions: Conditions, fiducial: FiducialConfig,
               rng: np.random.Generator) -> SceneDraw:
    """Draw the random 3-D properties of one scene (always the same number of draws, so
    enabling one condition does not move another's draw).

    The arm sector is sized so that cable, dust and arm together hide exactly
    ``conditions.occlusion_fraction`` of the ring's mid-circle (to 1/7200), or only the
    cable and dust when they alone hide more.
    """
    r_mid = ring_mid_radius_m(fiducial)
    half_width = 0.5 * (fiducial.outer_radius_m - fiducial.inner_radius_m)
    glare_azimuth = float(rng.uniform(-math.pi, math.pi))
    shadow_normal = float(rng.uniform(-math.pi, math.pi))
    shadow_offset = float(rng.uniform(-0.5, 0.5) * fiducial.inner_radius_m)
    cable_direction = float(rng.uniform(-math.pi, math.pi))
    cable_offset = float(rng.uniform(-0.6, 0.6) * fiducial.inner_radius_m)
    arm_start = float(rng.uniform(-math.pi, math.pi))
    tilt_axis = float(rng.uniform(-math.pi, math.pi))
    count = conditions.dust_spot_count
    dust_phase = float(rng.uniform(0, 2 * math.pi))
    jitter = rng.uniform(-0.25, 0.25, size=count) * (2 * math.pi / max(count, 1))
    radial = rng.uniform(-0.5, 0.5, size=count) * max(half_width - conditions.dust_spot_radius_m,
                                                      0.0)
    dust_az = dust_phase + 2 * math.pi * np.arange(count) / max(count, 1) + jitter
    dust_xy = (r_mid + radial)[:, None] * np.stack([np.cos(dust_az), np.sin(dust_az)], axis=-1)
    dust_xy = dust_xy.reshape(count, 2)

    draft = SceneDraw(glare_azimuth, shadow_normal, shadow_offset, cable_direction, cable_offset,
                      arm_start, 0.0, dust_xy, tilt_axis)
    extent = 0.0
    if conditions.occlusion_fraction > 0:
        az = arm_start + 2 * math.pi * (np.arange(_SECTOR_SAMPLES) + 0.5) / _SECTOR_SAMPLES
        other = cable_hidden_angles(az, draft, r_mid, conditions.cable_radius_m) | \
            dust_hidden_angles(az, draft, r_mid, conditions.dust_spot_radius_m)
        needed = round(conditions.occlusion_fraction * _SECTOR_SAMPLES) - int(other.sum())
        if needed > 0:
            newly = np.cumsum(~other)
            index = int(np.searchsorted(newly, needed))
            extent = 2 * math.pi * min(index + 1, _SECTOR_SAMPLES) / _SECTOR_SAMPLES
    return dataclasses.replace(draft, arm_extent_rad=extent)
