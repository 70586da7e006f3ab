"""Procedural Martian ground for the simulated hazcams: a flat plane with a texture defined
in ground coordinates, so that both eyes (and every render) see the same terrain.

The ground is the plane ``z = ground_z_m`` of the rover frame (+z down; MER hazcams sit
about 0.52 m above the ground, camera centre z ~ -0.23 m, hence the default 0.29 m). Its
texture is fractal value noise (octaves of wavelength 0.6 m down to 4 mm, each hashed on an
integer lattice from the terrain seed and interpolated with a quintic fade) plus three
size classes of rocks and pebbles (at most one per lattice cell of 16, 5 and 1.8 cm; random
radius, albedo, and dome shading from the sun). An octave or a pebble is faded out where
it is smaller than ~3 pixel footprints on the ground, and pebble edges are softened to the
footprint, so the plain one-sample-per-pixel render does not alias.

The per-pixel texture of a camera model is cached (keyed by the model's parameters, the
image shape, the seed and the ground height): it does not change between renders.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

#: Wavelengths (m) and relative amplitudes of the texture octaves.
OCTAVE_WAVELENGTHS_M = (0.60, 0.25, 0.10, 0.045, 0.020, 0.009, 0.004)
OCTAVE_AMPLITUDES = (0.45, 0.35, 0.30, 0.25, 0.20, 0.15, 0.10)
#: An octave is kept fully above FADE_END, dropped below FADE_START footprints per wavelength.
FADE_START, FADE_END = 2.0, 4.0
#: Pebble and rock layers: (cell size m, probability a cell holds one, amplitude).
PEBBLE_LAYERS = ((0.16, 0.30, 0.9), (0.05, 0.35, 0.7), (0.018, 0.40, 0.5))
#: The clutter layer (``Conditions.terrain_clutter``): rounded pebbles of the ring's size
#: (radius 10-30 mm in cells of 8 cm, the probability a cell holds one being the clutter),
#: strongly shaded, the false rings of real terrain (issue 14).
CLUTTER_LAYER = (0.08, 0.0, 1.0)
#: Horizontal direction towards the sun in the ground plane (rover x, y), for rock shading.
SUN_HORIZONTAL = np.array([0.45, -0.25]) / np.hypot(0.45, -0.25)
#: Ground beyond this range (m) counts as sky (the horizon of a flat plane).
MAX_GROUND_RANGE_M = 60.0
#: Number of cached camera/terrain images kept.
CACHE_SIZE = 6


_K_X = np.uint64(0x9E3779B97F4A7C15)
_K_Y = np.uint64(0xC2B2AE3D27D4EB4F)


def _salt(seed: int, stream: int) -> np.uint64:
    """A 64-bit constant separating the hash streams of seeds, octaves and attributes."""
    return np.uint64((int(seed) * 1_000_003 + stream * 7919 + 17) & 0xFFFFFFFFFFFF)


def _mix_to_unit(h: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser of a pre-hash, mapped to [-1, 1)."""
    with np.errstate(over="ignore"):
        h = h ^ (h >> np.uint64(29))
        h *= np.uint64(0xBF58476D1CE4E5B9)
        h ^= h >> np.uint64(32)
        h *= np.uint64(0x94D049BB133111EB)
        h ^= h >> np.uint64(29)
    return (h >> np.uint64(11)).astype(np.float64) * (2.0 / 2.0**53) - 1.0


def _fade(t: np.ndarray) -> np.ndarray:
    """Quintic smoothstep 6t^5 - 15t^4 + 10t^3 (C2-continuous interpolation)."""
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


def value_noise(x_m: np.ndarray, y_m: np.ndarray, wavelength_m: float, seed: int,
                octave: int) -> np.ndarray:
    """One octave of value noise at ground points (same shape as ``x_m``), in [-1, 1]."""
    u = x_m / wavelength_m
    v = y_m / wavelength_m
    iu = np.floor(u)
    iv = np.floor(v)
    fu = _fade(u - iu)
    fv = _fade(v - iv)
    salt = _salt(seed, octave)
    with np.errstate(over="ignore"):
        hx0 = iu.astype(np.int64).view(np.uint64) * _K_X
        hy0 = iv.astype(np.int64).view(np.uint64) * _K_Y ^ salt
        hx1 = hx0 + _K_X  # (iu + 1) * K_X, modulo 2^64
        hy1 = (iv.astype(np.int64).view(np.uint64) * _K_Y + _K_Y) ^ salt
    v00 = _mix_to_unit(hx0 ^ hy0)
    v10 = _mix_to_unit(hx1 ^ hy0)
    v01 = _mix_to_unit(hx0 ^ hy1)
    v11 = _mix_to_unit(hx1 ^ hy1)
    top = v00 + fu * (v10 - v00)
    bottom = v01 + fu * (v11 - v01)
    return top + fv * (bottom - top)


def _octave_keep(wavelength_m: float | np.ndarray, footprint_m: np.ndarray) -> np.ndarray:
    """Weight of a feature of size ``wavelength_m`` at the pixel footprint: 1 above
    FADE_END footprints, 0 below FADE_START, linear between (the anti-aliasing filter)."""
    return np.clip((wavelength_m / footprint_m - FADE_START) / (FADE_END - FADE_START), 0, 1)


def pebbles(x_m: np.ndarray, y_m: np.ndarray, footprint_m: np.ndarray, seed: int,
            layer: int, clutter: float = 0.0) -> np.ndarray:
    """Rocks and pebbles of one size class: at most one per lattice cell, a disc of random
    radius and albedo, shaded as a dome lit from SUN_HORIZONTAL, with an edge softened to
    the pixel footprint; faded out where the pebble is smaller than a few footprints."""
    cell, probability, _ = PEBBLE_LAYERS[layer] if layer >= 0 else CLUTTER_LAYER
    if layer < 0:
        probability = clutter
    ix = np.floor(x_m / cell).astype(np.int64)
    iy = np.floor(y_m / cell).astype(np.int64)
    with np.errstate(over="ignore"):
        cell_hash = ix.view(np.uint64) * _K_X ^ iy.view(np.uint64) * _K_Y

    def draw(hashes: np.ndarray, attribute: int) -> np.ndarray:  # uniform [0, 1)
        return 0.5 * (_mix_to_unit(hashes ^ _salt(seed, 100 + 10 * layer + attribute)) + 1.0)

    out = np.zeros(np.shape(x_m), dtype=np.float64)
    present = draw(cell_hash, 0) < probability
    if not present.any():
        return out
    h = cell_hash[present]
    radius = cell * ((0.12 + 0.25 * draw(h, 1)) if layer >= 0 else (0.125 + 0.25 * draw(h, 1)))
    cx = (ix[present] + 0.5) * cell + (draw(h, 2) - 0.5) * (cell - 2 * radius)
    cy = (iy[present] + 0.5) * cell + (draw(h, 3) - 0.5) * (cell - 2 * radius)
    albedo = 2.0 * draw(h, 4) - 1.0
    dx, dy = x_m[present] - cx, y_m[present] - cy
    foot = footprint_m[present]
    dist = np.hypot(dx, dy)
    edge = np.maximum(foot, 0.08 * radius)
    inside = np.clip((radius - dist) / edge + 0.5, 0.0, 1.0)
    shade = (dx * SUN_HORIZONTAL[0] + dy * SUN_HORIZONTAL[1]) / radius
    value = inside * (0.6 * albedo + 0.4 * np.clip(shade, -1.0, 1.0))
    out[present] = value * _octave_keep(2 * radius, foot)
    return out


def ground_texture(x_m: np.ndarray, y_m: np.ndarray, footprint_m: np.ndarray,
                   seed: int, clutter: float = 0.0) -> np.ndarray:
    """Zero-mean texture at ground points, band-limited to the pixel ``footprint_m``.

    Returns values roughly in [-1, 1] (the octave sum normalised by its amplitude sum); the
    radiance is ``terrain_mean_dn * (1 + terrain_contrast * texture)``.
    """
    x_m, y_m, footprint_m = (np.asarray(a, dtype=np.float64) for a in (x_m, y_m, footprint_m))
    total = np.zeros(np.shape(x_m), dtype=np.float64)
    norm = float(np.sum(OCTAVE_AMPLITUDES))
    for octave, (wavelength, amplitude) in enumerate(
        zip(OCTAVE_WAVELENGTHS_M, OCTAVE_AMPLITUDES, strict=True)
    ):
        keep = _octave_keep(wavelength, footprint_m)
        where = keep > 0  # evaluate only where the octave is resolved
        if where.any():
            total[where] += (amplitude / norm) * keep[where] * value_noise(
                x_m[where], y_m[where], wavelength, seed, octave)
    for layer, (cell, _, amplitude) in enumerate(PEBBLE_LAYERS):
        where = _octave_keep(0.24 * cell, footprint_m) > 0  # the smallest pebble of the class
        if where.any():
            total[where] += amplitude * pebbles(x_m[where], y_m[where], footprint_m[where],
                                                seed, layer)
    if clutter > 0:
        where = _octave_keep(0.25 * CLUTTER_LAYER[0], footprint_m) > 0
        if where.any():
            total[where] += CLUTTER_LAYER[2] * pebbles(x_m[where], y_m[where],
                                                       footprint_m[where], seed, -1, clutter)
    return np.clip(total, -1.0, 1.0)


def intersect_ground(origins: np.ndarray, directions: np.ndarray,
                     ground_z_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Ray parameter and hit points of rays with the plane ``z = ground_z_m``.

    Returns ``(t_m, points_m)``; ``t_m`` is +inf where the ray misses the ground (points
    upward or meets it beyond MAX_GROUND_RANGE_M), and ``points_m`` NaN there.
    """
    dz = directions[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ground_z_m - origins[..., 2]) / dz
    hit = np.isfinite(t) & (t > 0) & (t < MAX_GROUND_RANGE_M)
    t = np.where(hit, t, np.inf)
    points = origins + np.where(hit, t, np.nan)[..., None] * directions
    return t, points


@dataclass(frozen=True, eq=False)
class TerrainImage:
    """The ground as one camera sees it, one sample per pixel centre (cached).

    Attributes
    ----------
    texture : (H, W) zero-mean texture value (0 where the pixel sees sky).
    sky : (H, W) bool, the pixel ray misses the ground.

    (Ranges and footprints are not kept: at 1024 x 1024 each would add 8 MB per entry.)
    """

    texture: np.ndarray
    sky: np.ndarray


_CACHE: OrderedDict[str, TerrainImage] = OrderedDict()


def model_key(camera_model) -> str:
    """A string that identifies a camera model by its parameters."""
    return json.dumps(camera_model.to_dict(), sort_keys=True)


def pixel_centres(image_shape: tuple[int, int]) -> np.ndarray:
    """(H*W, 2) pixel centres (x = sample, y = line), line-major."""
    lines, samples = image_shape
    yy, xx = np.meshgrid(np.arange(lines, dtype=np.float64),
                         np.arange(samples, dtype=np.float64), indexing="ij")
    return np.stack([xx.ravel(), yy.ravel()], axis=1)


def footprint_from_points(points_m: np.ndarray) -> np.ndarray:
    """Footprint of each pixel: the larger of the ground distances to its neighbours along
    x and y (central differences), from an (H, W, 3) grid of ground points."""
    d_line = np.linalg.norm(np.gradient(points_m, axis=0), axis=-1)
    d_sample = np.linalg.norm(np.gradient(points_m, axis=1), axis=-1)
    footprint = np.fmax(d_line, d_sample)
    return np.where(np.isfinite(footprint), footprint, np.inf)


def terrain_image(camera_model, image_shape: tuple[int, int], terrain_seed: int,
                  ground_z_m: float, clutter: float = 0.0) -> TerrainImage:
    """The ground texture seen through every pixel of ``camera_model`` (cached);
    ``clutter`` the density of ring-sized pebbles (``CLUTTER_LAYER``)."""
    key = json.dumps([model_key(camera_model), list(image_shape), int(terrain_seed),
                      float(ground_z_m), float(clutter)])
    cached = _CACHE.get(key)
    if cached is not None:
        _CACHE.move_to_end(key)
        return cached
    lines, samples = image_shape
    origins, directions = camera_model.unproject(pixel_centres(image_shape))
    t, points = intersect_ground(origins, directions, ground_z_m)
    t = t.reshape(lines, samples)
    points = points.reshape(lines, samples, 3)
    footprint = footprint_from_points(points)
    sky = ~np.isfinite(t) | ~np.isfinite(footprint)
    texture = np.zeros((lines, samples), dtype=np.float64)
    ground = ~sky
    texture[ground] = ground_texture(points[ground, 0], points[ground, 1], footprint[ground],
                                     terrain_seed, clutter)
    for arr in (texture, sky):
        arr.setflags(write=False)
    image = TerrainImage(texture=texture, sky=sky)
    _CACHE[key] = image
    while len(_CACHE) > CACHE_SIZE:
        _CACHE.popitem(last=False)
    return image


def clear_cache() -> None:
    """Forget every cached terrain image (for benchmarks that time a cold start)."""
    _CACHE.clear()
