"""One downlinked image product, whatever format it came in (SPEC §3)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from epec_ground.base.errors import InputError, display_path, shown_text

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


@dataclass(frozen=True)
class Compression:
    """How the camera compressed a product before downlink (MER EDR ``COMPRESSION_PARMS``:
    ``INST_CMPRS_MODE``, ``INST_CMPRS_NAME``, ``INST_CMPRS_RATE``).

    ``lossy`` : the decoded image is not the image the camera took (ICER at a rate below
    lossless); ``rate_bpp`` : bits per pixel of the downlinked product (``INST_CMPRS_RATE``;
    None when the label does not say); ``mode``, ``name`` : the label's values, for the
    record. ``detect_ring(..., compression=...)`` widens the ring centre's covariance of a
    lossy product (``fiducial.detect.compression_sigma_px``)."""

    lossy: bool
    rate_bpp: float | None = None
    mode: int | None = None
    name: str | None = None


#: Words in INST_CMPRS_NAME / INST_CMPRS_DESC naming a lossless coder (MER's LOCO).
LOSSLESS_WORDS = ("LOSSLESS", "LOCO")
#: INST_CMPRS_MODE values meaning "not compressed" or lossless, when no name says which
#: (MER EDRs name their coder; the stored ICER products carry mode 2).
UNCOMPRESSED_MODES = (0,)


def compression_from_values(mode, rate_bpp, name, desc, path) -> Compression | None:
    """The ``Compression`` a label's ``INST_CMPRS_*`` values describe (None: no
    compression keywords at all). Lossless when the name or description names a lossless
    coder or the mode is 0; lossy otherwise (ICER). A rate that is not a positive finite
    number of bits per pixel is an ``InputError``."""
    if mode is None and rate_bpp is None and name is None:
        return None
    if rate_bpp is not None:
        try:
            rate = float(rate_bpp)
        except (TypeError, ValueError):
            rate = math.nan
        if not (math.isfinite(rate) and 0.0 < rate <= 64.0):
            raise InputError(f"INST_CMPRS_RATE {rate_bpp!r} is not a rate in bits per pixel "
                             "(0-64)", path=path)
        rate_bpp = rate
    if mode is not None:
        try:
            mode = int(mode)
        except (TypeError, ValueError) as exc:
            raise InputError(f"INST_CMPRS_MODE {mode!r} is not an integer", path=path) from exc
    text = " ".join(str(v) for v in (name, desc) if v is not None).upper()
    lossless = any(word in text for word in LOSSLESS_WORDS) or \
        (not text and mode in UNCOMPRESSED_MODES)
    return Compression(lossy=not lossless, rate_bpp=rate_bpp, mode=mode,
                       name=None if name is None else " ".join(str(name).split()))


@dataclass(frozen=True, eq=False)
class Product:
    """A single-eye image product with the telemetry EPEC needs.

    ``camera`` is the camera without the eye (``FRONT_HAZCAM``); ``eye`` is ``LEFT`` or
    ``RIGHT``. ``joints_rad`` are the first five IDD encoder angles (None when the label has
    no IDD state); ``gravity`` is the unit gravity vector in the rover frame (None when
    absent). ``image_dn`` is indexed ``[line, sample]``. ``compression``: the on-board
    compression the label states (``Compression``), None when it states none.
    ``serial_number``: the camera unit that took the image (``INSTRUMENT_SERIAL_NUMBER``;
    None when the label does not say): a calibration is tied to its units (SPEC §8).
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
    compression: Compression | None = None
    serial_number: str | None = None

    @property
    def idd_motion_counter(self) -> tuple[int, ...]:
        """The motion counter up to and including the IDD index (SITE, DRIVE, IDD)."""
        return tuple(self.motion_counter[:3])


#: INSTRUMENT_SERIAL_NUMBER values PDS uses for "not known" (PDS3 Standards §17.1).
UNKNOWN_SERIAL_NUMBERS = frozenset({"", "UNK", "N/A", "NULL"})


def serial_number_from(value: str | None) -> str | None:
    """A camera unit's serial number as recorded (stripped), None when not known."""
    if value is None:
        return None
    text = str(value).strip()
    return None if text.upper() in UNKNOWN_SERIAL_NUMBERS else text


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
