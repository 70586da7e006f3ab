"""JPL camera models (CAHV, CAHVOR, CAHVORE) in pure numpy, agreeing with JPL's cmod library.

See ``docs/internals.md`` for the contract. Pixels are (x = sample, y = line), 0-based,
(0, 0) the centre of the top-left pixel; lengths in metres; frames are the caller's (the
rover frame in EPEC Ground).
"""

from pathlib import Path as _Path

from ._base import CameraModel, CameraModelError, crop_camera_model
from .cahv import CAHV
from .cahvor import CAHVOR
from .cahvore import CAHVORE
from .io import load_model, model_from_pds_group, model_to_pds_group, save_model
from .numba_cache import clear_stale_caches
from .stereo import (
    PixelTriangulation,
    Triangulation,
    triangulate,
    triangulate_pixels,
    triangulation_jacobian,
)

# numba loads a compiled function's cache at its first call: this runs before any is
# loaded (``numba_cache``: a change in another file of the package leaves stale code)
clear_stale_caches(_Path(__file__).parent)

__all__ = [
    "CAHV",
    "CAHVOR",
    "CAHVORE",
    "CameraModel",
    "CameraModelError",
    "crop_camera_model",
    "load_model",
    "model_from_pds_group",
    "model_to_pds_group",
    "save_model",
    "triangulate",
    "triangulate_pixels",
    "triangulation_jacobian",
    "PixelTriangulation",
    "Triangulation",
]
