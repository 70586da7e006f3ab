"""Lab products: a PNG or TIFF image (8 or 16 bit) beside a YAML sidecar (SPEC §3).

The sidecar carries the same fields as a PDS3 label under readable keys::

    vehicle: MER1
    instrument: FRONT_HAZCAM_LEFT     # camera and eye; or camera: FRONT_HAZCAM + eye: LEFT
    product_id: lab_0001_L            # optional: defaults to the image file's stem
    sol: 12
    sclk: 1000.25                     # seconds
    motion_counter: [1, 0, 3]         # optional (SITE, DRIVE, IDD); pairs need equal values
    camera_model: {model_type: CAHVOR, c: [...], ...}   # or a path relative to the sidecar
    joints_rad: [q1, q2, q3, q4, q5]
    gravity: [gx, gy, gz]             # optional, rover frame
    compression:                      # optional: the on-board compression, as a PDS label's
      name: ICER                      #   INST_CMPRS_NAME (LOCO / lossless: not lossy)
      rate_bpp: 2.0                   #   INST_CMPRS_RATE, bits per pixel
      mode: 2                         #   INST_CMPRS_MODE (optional)
      lossy: true                     #   optional: says it outright
    serial_number: 120                # optional: the camera unit (INSTRUMENT_SERIAL_NUMBER)

The sidecar is ``<image>.yaml`` (``frame.png.yaml``) or, failing that, the image's stem with
``.yaml`` (``frame.yaml``). YAML is read with ``safe_load``: tags never execute.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, StrictInt, ValidationError, field_validator

from camera_models import CameraModelError, load_model
from epec_ground.base.errors import EpecError, InputError
from epec_ground.base.fileio import read_bounded, regular_file_stat
from epec_ground.base.yamlio import MAX_YAML_BYTES, first_validation_problem, read_yaml_file
from epec_ground.downlink.product import (
    MAX_IMAGE_PIXELS,
    Compression,
    Product,
    compression_from_values,
    serial_number_from,
    split_instrument,
    validate_gravity,
    validate_joints,
)

#: A lab image file larger than this is refused unread (an uncompressed 16-bit TIFF at the
#: pixel limit, plus room for its header).
MAX_LAB_IMAGE_BYTES = 2 * MAX_IMAGE_PIXELS + (1 << 20)

LAB_IMAGE_SUFFIXES = (".png", ".tif", ".tiff")


class LabCompression(BaseModel):
    """The sidecar's ``compression``: a PDS label's ``INST_CMPRS_*`` under readable keys."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str | None = None
    rate_bpp: float | None = None
    mode: int | None = None
    lossy: bool | None = None


class LabSidecar(BaseModel):
    """The YAML sidecar of a lab product."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    schema_: str | None = None
    vehicle: str
    instrument: str | None = None
    camera: str | None = None
    eye: str | None = None
    product_id: str | None = None
    sol: StrictInt                           # not `true`, not "12": a sol is a YAML integer
    sclk: float
    motion_counter: list[StrictInt] = [0, 0, 0]
    camera_model: dict | str
    joints_rad: list[float] | None = None
    gravity: list[float] | None = None
    compression: LabCompression | None = None
    serial_number: StrictInt | str | None = None

    @field_validator("vehicle")
    @classmethod
    def _upper(cls, value: str) -> str:
        return value.strip().upper()


def sidecar_path(image_path: str | Path) -> Path | None:
    """The sidecar of a lab image, or None when neither naming exists."""
    image_path = Path(image_path)
    for candidate in (image_path.with_name(image_path.name + ".yaml"),
                      image_path.with_suffix(".yaml")):
        if candidate.is_file():
            return candidate
    return None


#: The image files a lab product may be (SPEC §3).
LAB_IMAGE_SUFFIXES = (".png", ".tif", ".tiff")


def product_sha256(image_bytes: bytes, sidecar_bytes: bytes) -> str:
    """A lab product's digest: its image's bytes, then its sidecar's (the labels a PDS3
    product's digest covers live in the sidecar), what provenance records."""
    return hashlib.sha256(image_bytes + sidecar_bytes).hexdigest()


def lab_file_sha256(image_path: str | Path) -> str | None:
    """:func:`product_sha256` of the lab image at ``image_path`` and its sidecar, as found
    on disk (how a review finds the product an uplink names by content); None without a
    sidecar or when either cannot be read."""
    side = sidecar_path(image_path)
    if side is None:
        return None
    try:
        return product_sha256(read_bounded(image_path, max_bytes=MAX_LAB_IMAGE_BYTES),
                              read_bounded(side, max_bytes=MAX_YAML_BYTES))
    except (EpecError, OSError):
        return None


def _read_sidecar(path: Path) -> LabSidecar:
    raw = read_yaml_file(path, what="sidecar")
    if not isinstance(raw, dict):
        raise InputError("sidecar must be a mapping of keys", path=path)
    if "schema" in raw:
        raw["schema_"] = raw.pop("schema")
    try:
        return LabSidecar.model_validate(raw)
    except ValidationError as exc:
        where, msg = first_validation_problem(exc, model=LabSidecar)
        raise InputError(f"sidecar field {where}: {msg}", path=path) from exc


def declared_image_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) that a PNG or TIFF header declares, read before any decoding so a
    small file that inflates to a huge image (a decompression bomb) is refused up front;
    None when the header is not one of these or is too short to say."""
    if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR" and len(data) >= 24:
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if data[:4] in (b"II*\x00", b"MM\x00*") and len(data) >= 8:
        order = "little" if data[:2] == b"II" else "big"
        ifd = int.from_bytes(data[4:8], order)
        if ifd + 2 > len(data):
            return None
        count = int.from_bytes(data[ifd:ifd + 2], order)
        size = {}
        for k in range(count):
            entry = data[ifd + 2 + 12 * k: ifd + 14 + 12 * k]
            if len(entry) < 12:
                break
            tag = int.from_bytes(entry[0:2], order)
            kind = int.from_bytes(entry[2:4], order)
            if tag in (256, 257):  # ImageWidth, ImageLength: SHORT (3) or LONG (4)
                width = 2 if kind == 3 else 4
                size[tag] = int.from_bytes(entry[8:8 + width], order)
        if 256 in size and 257 in size:
            return size[256], size[257]
    return None


def _read_image(path: Path, raw: bytes) -> np.ndarray:
    """Decode the image bytes ``raw`` read from ``path`` (PNG or TIFF, one band)."""
    data = np.frombuffer(raw, dtype=np.uint8)
    if data.size == 0:
        raise InputError("empty image file", path=path)
    declared = declared_image_size(data[:4096].tobytes())
    if declared is not None and declared[0] * declared[1] > MAX_IMAGE_PIXELS:
        raise InputError(f"image header declares {declared[0]} x {declared[1]} pixels, more "
                         f"than the {MAX_IMAGE_PIXELS} pixel limit", path=path)
    # OpenCV logs decoder complaints straight to stderr; the InputError below is the one
    # line a person reads, so its own log is silenced while decoding.
    log_level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    finally:
        cv2.utils.logging.setLogLevel(log_level)
    if image is None:
        raise InputError("not a readable PNG/TIFF image", path=path)
    if image.ndim != 2:
        raise InputError(f"image has {image.shape[2]} channels; a single-band image is needed",
                         path=path)
    if image.dtype not in (np.uint8, np.uint16):
        raise InputError(f"image samples are {image.dtype}; 8- or 16-bit integers are needed",
                         path=path)
    if image.size > MAX_IMAGE_PIXELS:
        raise InputError(f"image of {image.shape} exceeds the pixel limit", path=path)
    image = image.astype(np.uint16)
    image.setflags(write=False)
    return image


def read_lab(image_path: str | Path) -> Product:
    """Read a lab product (image + sidecar). Raises InputError naming the file and reason."""
    image_path = Path(image_path)
    side = sidecar_path(image_path)
    if side is None:
        raise InputError(f"no sidecar ({image_path.name}.yaml) beside the image", path=image_path)
    meta = _read_sidecar(side)
    if meta.instrument:
        camera, eye = split_instrument(meta.instrument, meta.eye, side)
    else:
        if not meta.camera or not meta.eye:
            raise InputError("sidecar needs instrument, or camera and eye", path=side)
        camera, eye = split_instrument(f"{meta.camera}_{meta.eye}", meta.eye, side)
    model_source = meta.camera_model
    if isinstance(model_source, str):
        model_path = (side.parent / model_source).resolve()
        if side.parent.resolve() not in model_path.parents:
            raise InputError(f"camera_model path {model_source!r} leaves the downlink folder",
                             path=side)
        # camera_models opens the file itself: its type is checked here first (a pipe
        # named as the model would block the read).
        regular_file_stat(model_path, what="camera model file")
        model_source = model_path
    try:
        model = load_model(model_source)
    except (CameraModelError, OSError, ValueError, TypeError, KeyError) as exc:
        raise InputError(f"camera_model is malformed: {exc}", path=side) from exc
    joints = None if meta.joints_rad is None else validate_joints(meta.joints_rad, side)
    gravity = None if meta.gravity is None else validate_gravity(meta.gravity, side)
    if not 0 <= meta.sol < 100000:
        raise InputError(f"sol {meta.sol} is out of range", path=side)
    if not np.isfinite(meta.sclk):
        raise InputError("sclk is not finite", path=side)
    raw = read_bounded(image_path, max_bytes=MAX_LAB_IMAGE_BYTES)
    image = _read_image(image_path, raw)
    digest = product_sha256(raw, read_bounded(side, max_bytes=MAX_YAML_BYTES))
    compression = None
    if meta.compression is not None:
        given = meta.compression
        compression = compression_from_values(given.mode, given.rate_bpp, given.name, None,
                                              side)
        if given.lossy is not None:            # stated outright: it wins over the name
            compression = Compression(
                lossy=given.lossy, rate_bpp=compression.rate_bpp if compression else None,
                mode=given.mode, name=given.name)
    product_id = meta.product_id or image_path.stem
    if (any(c in product_id for c in "/\\\0") or product_id.startswith(".")
            or not product_id.isprintable()):
        raise InputError(f"product_id {product_id!r} is not a product identifier", path=side)
    return Product(
        path=str(image_path), sha256=digest, product_id=product_id, vehicle=meta.vehicle,
        instrument=f"{camera}_{eye}", camera=camera, eye=eye, sol=meta.sol,
        sclk_s=float(meta.sclk), motion_counter=tuple(meta.motion_counter), camera_model=model,
        joints_rad=joints, gravity=gravity, image_dn=image, kind="lab",
        compression=compression,
        serial_number=serial_number_from(None if meta.serial_number is None
                                         else str(meta.serial_number)),
    )
