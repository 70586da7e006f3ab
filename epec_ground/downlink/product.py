"""One downlinked image product, whatever format it came in (SPEC §3)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from epec_ground.errors import InputError, display_path, shown_text

#: Joint angles beyond this magnitude are not encoder readings of a revolute IDD joint.
MAX_ABS_JOINT_RAD = 4.0 * math.pi

#: The largest image we agree to allocate (a label claiming more is a memory bomb).
MAX_IMAGE_PIXELS = 8192 * 8192


@dataclass(frozen=True)
class Problem:
    """A product that could not be used, with the one-line reason a person acts on."""

    path: str
    reason: str

    def __str__(self) -> str:
        return f"{display_path(self.path)}: {shown_text(self.reason)}"


@dataclass(frozen=True, eq=False)
class Product:
    """A single-eye image product with the telemetry EPEC needs.

    ``camera`` is the camera without the eye (``FRONT_HAZCAM``); ``eye`` is ``LEFT`` or
    ``RIGHT``. ``joints_rad`` are the first five IDD encoder angles (None when the label has
    no IDD state); ``gravity`` is the unit gravity vector in the rover frame (None when
    absent). ``image_dn`` is indexed ``[line, sample]``.
    """

    path: str
    sha256: str
    product_id: str
    vehicle: str
    instrument: str
    camera: str
    eye: str
    sol: int
    sclk_s: float
    motion_counter: tuple[int, ...]
    camera_model: object
    joints_rad: np.ndarray | None
    gravity: np.ndarray | None
    image_dn: np.ndarray = field(repr=False)
    kind: str = "pds3"

    @property
    def idd_motion_counter(self) -> tuple[int, ...]:
        """The motion counter up to and including the IDD index (SITE, DRIVE, IDD)."""
        return tuple(self.motion_counter[:3])


def split_instrument(instrument_id: str, frame_id: str | None, path) -> tuple[str, str]:
    """(camera, eye) from INSTRUMENT_ID such as ``FRONT_HAZCAM_LEFT`` and FRAME_ID."""
    instrument_id = instrument_id.strip().upper()
    eye = (frame_id or "").strip().upper()
    for suffix in ("_LEFT", "_RIGHT"):
        if instrument_id.endswith(suffix):
            suffix_eye = suffix[1:]
            if eye and eye != suffix_eye:
                raise InputError(
                    f"FRAME_ID {eye} contradicts INSTRUMENT_ID {instrument_id}", path=path
                )
            return instrument_id[: -len(suffix)], suffix_eye
    if eye not in ("LEFT", "RIGHT"):
        raise InputError(
            f"cannot tell the eye: INSTRUMENT_ID {instrument_id!r}, FRAME_ID {eye or 'missing'}",
            path=path,
        )
    return instrument_id, eye


def validate_joints(values, path, *, source: str = "joint angles") -> np.ndarray:
    """Five finite, plausible joint angles in radians, or an InputError saying why not."""
    try:
        joints = np.asarray([float(v) for v in values], dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{source} are not numbers: {exc}", path=path) from exc
    if joints.size < 5:
        raise InputError(f"{source}: expected 5 IDD joint angles, found {joints.size}", path=path)
    joints = joints[:5]
    if not np.all(np.isfinite(joints)):
        raise InputError(f"{source} are not finite: {joints.tolist()}", path=path)
    if np.any(np.abs(joints) > MAX_ABS_JOINT_RAD):
        raise InputError(
            f"{source} are absurd (|q| > 4 pi rad): {joints.tolist()}", path=path
        )
    joints.setflags(write=False)
    return joints


def validate_gravity(values, path) -> np.ndarray:
    """A finite, non-zero gravity direction, normalized to unit length."""
    try:
        g = np.asarray([float(v) for v in values], dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"gravity vector is not numbers: {exc}", path=path) from exc
    norm = float(np.linalg.norm(g)) if g.size == 3 and np.all(np.isfinite(g)) else 0.0
    if g.size != 3 or not (0.5 < norm < 2.0):
        raise InputError(f"gravity vector must be 3 finite values of about unit length: {values}",
                         path=path)
    g = g / norm
    g.setflags(write=False)
    return g
