"""PDS3 image products with attached labels, as MER EDRs (SPEC §3), read with pvl + numpy.

Reading checks every size and pointer against the file before allocating anything, so a
label that lies (truncated file, pointer past the end, a LINES x LINE_SAMPLES memory bomb)
is named with the reason instead of crashing. ``write_pds3`` writes the same layout the real
EDRs in ``../shared/data/mer/`` have (fixed-length records, label, then the image at
``^IMAGE``), so the synthetic rover's downlinks go through the same reader as flight data.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pvl

from camera_models import CameraModelError
from camera_models.io import model_from_pds_group, model_to_pds_group
from epec_ground.base.errors import InputError
from epec_ground.base.fileio import atomic_write_bytes, read_bounded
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

#: Attached labels larger than this are not labels (the real MER EDR labels are ~24 KiB).
MAX_LABEL_BYTES = 1 << 20

#: SAMPLE_TYPE -> numpy byte order character for integer samples.
_BYTE_ORDER = {
    "MSB_INTEGER": ">",
    "MSB_UNSIGNED_INTEGER": ">",
    "UNSIGNED_INTEGER": ">",
    "SUN_INTEGER": ">",
    "SUN_UNSIGNED_INTEGER": ">",
    "MAC_INTEGER": ">",
    "MAC_UNSIGNED_INTEGER": ">",
    "LSB_INTEGER": "<",
    "LSB_UNSIGNED_INTEGER": "<",
    "PC_INTEGER": "<",
    "PC_UNSIGNED_INTEGER": "<",
    "VAX_INTEGER": "<",
    "VAX_UNSIGNED_INTEGER": "<",
}


_DATE_LIKE = re.compile(r"\d[-:]\d")


class _LabelDecoder(pvl.decoder.OmniDecoder):
    """pvl's decoder, minus the cost of trying a dozen ``strptime`` formats on every value
    that cannot be a date (half of the parse time of a MER EDR label): a value is tried as
    a date only when it has a digit-dash-digit or digit-colon-digit in it."""

    def decode_datetime(self, value: str):
        if not _DATE_LIKE.search(value):
            raise ValueError(f"{value!r} is not a date or time")
        return super().decode_datetime(value)


def _label_end(head: bytes) -> int:
    """Byte offset just past the ``END`` statement of an attached label, or -1."""
    for marker in (b"\r\nEND\r\n", b"\nEND\n", b"\nEND\r\n", b"\r\nEND\n"):
        idx = head.find(marker)
        if idx >= 0:
            return idx + len(marker)
    if head.rstrip().endswith(b"\nEND"):
        return len(head)
    return -1


#: A product file larger than this is not a hazcam image (the real EDRs are ~2 MiB).
MAX_PRODUCT_BYTES = 2 * MAX_IMAGE_PIXELS * 2 + MAX_LABEL_BYTES


def read_product_bytes(path: str | Path) -> bytes:
    """The whole content of a product file, refusing empty and absurdly large files."""
    path = Path(path)
    data = read_bounded(path, max_bytes=MAX_PRODUCT_BYTES,
                        too_large="file is {size} bytes, larger than any image product EPEC reads")
    if not data:
        raise InputError("empty file", path=path)
    return data


def parse_label(data: bytes, path: str | Path) -> pvl.PVLModule:
    """Parse the PDS3 label at the start of ``data`` (an attached or a detached label).

    Raises InputError for content that does not start with a PDS3 label, a label without an
    END statement, binary or non-ASCII bytes in the label, or text pvl rejects. The result is
    shared by every read of the same label text (``LABEL_CACHE_SIZE``): never change it.
    """
    head = data[:MAX_LABEL_BYTES]
    if head.lstrip().startswith(b"ODL_VERSION_ID"):
        raise InputError("unsupported label dialect: the label starts with ODL_VERSION_ID "
                         "(an ODL/PDS2-style label, as on MSL and newer MER volumes), "
                         "not PDS_VERSION_ID (PDS3)", path=path)
    if not head.lstrip().startswith(b"PDS_VERSION_ID"):
        raise InputError("not a PDS3 product (no PDS_VERSION_ID at the start)", path=path)
    end = _label_end(head)
    if end < 0:
        raise InputError("PDS3 label has no END statement in its first 1 MiB", path=path)
    label_bytes = head[:end]
    if b"\x00" in label_bytes:
        raise InputError("PDS3 label contains binary bytes (NUL)", path=path)
    try:
        text = label_bytes.decode("ascii")
    except UnicodeDecodeError as exc:
        raise InputError(
            f"PDS3 label is not ASCII (byte 0x{label_bytes[exc.start]:02x} at offset {exc.start})",
            path=path,
        ) from exc
    try:
        return _parsed_label_text(text)
    except Exception as exc:  # pvl raises several exception types for malformed text
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"PDS3 label cannot be parsed: {first[:160]}", path=path) from exc


#: Labels whose parse is kept (by their text): pvl takes 50-300 ms a label, and a sol's
#: products are read twice (the scan, then ``with_image`` for the pixels). A real EDR's
#: parsed label holds about 110 KiB, so the cache stays under 15 MB.
LABEL_CACHE_SIZE = 128


@functools.lru_cache(maxsize=LABEL_CACHE_SIZE)
def _parsed_label_text(text: str) -> pvl.PVLModule:
    """The pvl parse of a label's text, one object per text: read it, never change it
    (pvl's collections do not deep-copy faithfully, so the cache cannot hand out copies)."""
    return pvl.loads(text, decoder=_LabelDecoder(grammar=pvl.grammar.OmniGrammar()))


def _get(label: Mapping, key: str, path, kind=str):
    if key not in label:
        raise InputError(f"label keyword {key} is missing", path=path)
    value = label[key]
    if isinstance(value, pvl.collections.Quantity):
        value = value.value
    try:
        if kind is str:
            if isinstance(value, (Mapping, list, tuple)):
                raise TypeError("not a single value")
            return str(value).strip()
        if kind is int:
            if isinstance(value, bool) or not float(value).is_integer():
                raise TypeError("not an integer")
            return int(value)
        result = kind(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"label keyword {key} = {value!r} is not {kind.__name__}", path=path) \
            from exc
    if kind is float and not math.isfinite(result):
        raise InputError(f"label keyword {key} is not finite: {value!r}", path=path)
    return result


def _group(label: Mapping, name: str, path, *, required: bool = True):
    group = label.get(name)
    if group is None:
        if required:
            raise InputError(f"label group {name} is missing", path=path)
        return None
    if not isinstance(group, Mapping):
        raise InputError(f"label {name} is not a group", path=path)
    return group


#: Unit tags a joint angle may carry (SPEC §3: radians); any other is refused, not read as
#: radians (``0.123 <deg>`` taken as 0.123 rad would command 7 degrees off).
RADIAN_UNITS = frozenset({"RAD", "RADIAN", "RADIANS"})


def _values(seq, path, key: str, units: frozenset[str] | None = None) -> list:
    """The values of a label list, unit tags dropped; with ``units``, a value tagged with
    any other unit is an ``InputError`` naming the keyword and the unit."""
    if isinstance(seq, (str, bytes)) or not isinstance(seq, Sequence):
        raise InputError(f"label keyword {key} must be a list of values", path=path)
    out = []
    for v in seq:
        if isinstance(v, pvl.collections.Quantity):
            if units is not None and str(v.units).strip().upper() not in units:
                raise InputError(f"label keyword {key}: value {v.value} <{v.units}> is not in "
                                 f"{'/'.join(sorted(u.lower() for u in units))} (SPEC §3)",
                                 path=path)
            v = v.value
        out.append(v)
    return out


def _image_offset(label: Mapping, path) -> int:
    """Byte offset of the IMAGE object from the ``^IMAGE`` pointer."""
    if "^IMAGE" not in label:
        raise InputError("label has no ^IMAGE pointer", path=path)
    pointer = label["^IMAGE"]
    record_bytes = _get(label, "RECORD_BYTES", path, int)
    if record_bytes <= 0:
        raise InputError(f"RECORD_BYTES must be positive, found {record_bytes}", path=path)
    if isinstance(pointer, (list, tuple)):
        if len(pointer) != 2:
            raise InputError(f"^IMAGE pointer not understood: {pointer!r}", path=path)
        file_name, pointer = pointer
        if Path(str(file_name)).name.lower() != Path(path).name.lower():
            raise InputError(f"^IMAGE points into another file ({file_name}): detached "
                             "images are not supported", path=path)
    if isinstance(pointer, pvl.collections.Quantity):
        if str(pointer.units).upper() != "BYTES":
            raise InputError(f"^IMAGE pointer units {pointer.units} not understood", path=path)
        offset = int(pointer.value) - 1
    else:
        if isinstance(pointer, bool) or not isinstance(pointer, int):
            raise InputError(f"^IMAGE pointer must be a record number, found {pointer!r}",
                             path=path)
        offset = (pointer - 1) * record_bytes
    if offset < 0:
        raise InputError(f"^IMAGE pointer {label['^IMAGE']!r} is before the start of the file",
                         path=path)
    return offset


def read_image_object(data: bytes, label: Mapping, path: str | Path) -> np.ndarray:
    """The IMAGE object as uint16 ``[line, sample]``, masked by SAMPLE_BIT_MASK."""
    image = _group(label, "IMAGE", path)
    lines = _get(image, "LINES", path, int)
    samples = _get(image, "LINE_SAMPLES", path, int)
    bits = _get(image, "SAMPLE_BITS", path, int)
    sample_type = _get(image, "SAMPLE_TYPE", path).upper()
    bands = _get(image, "BANDS", path, int) if "BANDS" in image else 1
    prefix = _get(image, "LINE_PREFIX_BYTES", path, int) if "LINE_PREFIX_BYTES" in image else 0
    suffix = _get(image, "LINE_SUFFIX_BYTES", path, int) if "LINE_SUFFIX_BYTES" in image else 0
    if lines <= 0 or samples <= 0:
        raise InputError(f"image size {lines} x {samples} is not positive", path=path)
    if lines * samples > MAX_IMAGE_PIXELS:
        raise InputError(f"image size {lines} x {samples} exceeds the {MAX_IMAGE_PIXELS} pixel "
                         "limit (label lies or product is not an image EPEC can use)", path=path)
    if bands != 1:
        raise InputError(f"BANDS = {bands}: only single-band images are supported", path=path)
    if sample_type not in _BYTE_ORDER:
        raise InputError(f"SAMPLE_TYPE {sample_type} is not supported (integer samples only)",
                         path=path)
    if bits not in (8, 16):
        raise InputError(f"SAMPLE_BITS = {bits} is not supported (8 or 16)", path=path)
    if prefix < 0 or suffix < 0:
        raise InputError("LINE_PREFIX_BYTES/LINE_SUFFIX_BYTES must not be negative", path=path)
    signed = "UNSIGNED" not in sample_type
    bytes_per_sample = bits // 8
    line_bytes = prefix + samples * bytes_per_sample + suffix
    offset = _image_offset(label, path)
    needed = offset + lines * line_bytes
    if needed > len(data):
        raise InputError(f"truncated: the label needs {needed} bytes, the file has {len(data)}",
                         path=path)
    dtype = np.dtype(f"{_BYTE_ORDER[sample_type]}{'i' if signed else 'u'}{bytes_per_sample}")
    raw = data[offset:needed]
    rows = np.frombuffer(raw, dtype=np.uint8).reshape(lines, line_bytes)
    data = rows[:, prefix : prefix + samples * bytes_per_sample].copy().view(dtype)
    data = data.reshape(lines, samples)
    if signed and np.any(data < 0):
        raise InputError("image has negative samples; not a camera image", path=path)
    values = data.astype(np.uint16)
    if "SAMPLE_BIT_MASK" in image:
        mask = image["SAMPLE_BIT_MASK"]
        if isinstance(mask, bool) or not isinstance(mask, int) or mask <= 0:
            raise InputError(f"SAMPLE_BIT_MASK {mask!r} is not a positive integer", path=path)
        values &= np.uint16(mask & 0xFFFF)
    values.setflags(write=False)
    return values


def _camera_model(label: Mapping, path):
    group = _group(label, "GEOMETRIC_CAMERA_MODEL", path)
    frame = group.get("REFERENCE_COORD_SYSTEM_NAME", "ROVER_FRAME")
    if str(frame).upper() != "ROVER_FRAME":
        raise InputError(f"camera model is in {frame}, not ROVER_FRAME", path=path)
    try:
        return model_from_pds_group(group)
    except (CameraModelError, KeyError, TypeError, ValueError) as exc:
        raise InputError(f"GEOMETRIC_CAMERA_MODEL is malformed: {exc}", path=path) from exc


def _idd_state(label: Mapping, path):
    group = _group(label, "IDD_ARTICULATION_STATE", path, required=False)
    if group is None:
        return None, None
    angles = _values(group.get("ARTICULATION_DEVICE_ANGLE", []), path,
                     "ARTICULATION_DEVICE_ANGLE", units=RADIAN_UNITS)
    joints = validate_joints(angles, path, source="IDD ARTICULATION_DEVICE_ANGLE")
    gravity = None
    names = group.get("ARTICULATION_DEV_VECTOR_NAME")
    if "ARTICULATION_DEV_VECTOR" in group and str(names).upper() == "GRAVITY":
        gravity = validate_gravity(
            _values(group["ARTICULATION_DEV_VECTOR"], path, "ARTICULATION_DEV_VECTOR"), path
        )
    return joints, gravity


#: The label group holding what the camera did (MER EDRs); the ``*_REQUEST_PARMS`` groups
#: hold what was asked for (INST_CMPRS_MODE 1, RATE 4.0 where the result is ICER at 4.02).
COMPRESSION_GROUP = "COMPRESSION_PARMS"


def _compression(label: Mapping, path) -> Compression | None:
    """The product's on-board compression: ``INST_CMPRS_MODE``, ``INST_CMPRS_RATE``
    (bits per pixel), ``INST_CMPRS_NAME``/``_DESC`` of the ``COMPRESSION_PARMS`` group (as
    in the MER EDRs: ``ICER ADAPTIVE VARIABLE-LENGTH CODING``, mode 2, 3.03-4.02 bpp in
    ../shared/data/mer), else the same keywords at the top level; None without any."""
    group = _group(label, COMPRESSION_GROUP, path, required=False)
    source = group if group is not None else label

    def value(key, kind):
        return _get(source, key, path, kind) if key in source else None

    def text(key):
        if key not in source:
            return None
        raw = source[key]
        return None if isinstance(raw, (Mapping, list, tuple)) else str(raw)

    return compression_from_values(value("INST_CMPRS_MODE", int),
                                   value("INST_CMPRS_RATE", float),
                                   text("INST_CMPRS_NAME"), text("INST_CMPRS_DESC"), path)


def read_pds3(path: str | Path) -> Product:
    """Read one PDS3 image product with an attached label (SPEC §3 keywords).

    Raises InputError naming the file and the reason for anything that cannot be used.
    """
    path = Path(path)
    data = read_product_bytes(path)
    label = parse_label(data, path)
    image = read_image_object(data, label, path)
    vehicle = _get(label, "INSTRUMENT_HOST_ID", path).upper()
    instrument = _get(label, "INSTRUMENT_ID", path).upper()
    frame_id = _get(label, "FRAME_ID", path) if "FRAME_ID" in label else None
    camera, eye = split_instrument(instrument, frame_id, path)
    product_id = _get(label, "PRODUCT_ID", path)
    if not product_id or any(c in product_id for c in "/\\\0") or product_id.startswith("."):
        raise InputError(f"PRODUCT_ID {product_id!r} is not a product identifier", path=path)
    sol = _get(label, "PLANET_DAY_NUMBER", path, int)
    if not 0 <= sol < 100000:
        raise InputError(f"PLANET_DAY_NUMBER {sol} is out of range", path=path)
    sclk = _get(label, "SPACECRAFT_CLOCK_START_COUNT", path, float)
    counter = tuple(int(v) for v in _values(label.get("ROVER_MOTION_COUNTER", []), path,
                                            "ROVER_MOTION_COUNTER"))
    joints, gravity = _idd_state(label, path)
    model = _camera_model(label, path)
    digest = hashlib.sha256(data).hexdigest()
    return Product(
        path=str(path), sha256=digest, product_id=product_id, vehicle=vehicle,
        instrument=instrument, camera=camera, eye=eye, sol=sol, sclk_s=sclk,
        motion_counter=counter, camera_model=model, joints_rad=joints, gravity=gravity,
        image_dn=image, kind="pds3", compression=_compression(label, path),
        serial_number=serial_number_from(_get(label, "INSTRUMENT_SERIAL_NUMBER", path)
                                         if "INSTRUMENT_SERIAL_NUMBER" in label else None),
    )


# --------------------------------------------------------------------------- writing


def _format_value(value) -> str:
    if isinstance(value, bool):
        return "TRUE" if value else "FALSE"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(float(value))
    if isinstance(value, (list, tuple, np.ndarray)):
        return "(" + ",".join(_format_value(v) for v in value) + ")"
    text = str(value)
    if text and all(c.isalnum() or c == "_" for c in text) and not text[0].isdigit():
        return text
    return '"' + text.replace('"', "'") + '"'


def _statement(key: str, value, indent: int = 0) -> str:
    return f"{' ' * indent}{key:<{32 - indent}} = {_format_value(value)}\r\n"


def _group_text(name: str, items: Mapping, indent: int = 0) -> str:
    text = _statement("GROUP", name, indent)
    for key, value in items.items():
        text += _statement(key, value, indent + 2)
    return text + _statement("END_GROUP", name, indent)


def write_pds3(
    path: str | Path,
    image_dn: np.ndarray,
    *,
    product_id: str,
    vehicle: str,
    instrument_id: str,
    sol: int,
    sclk_s: float,
    motion_counter: Sequence[int],
    camera_model,
    joints_rad: Sequence[float] | None = None,
    gravity: Sequence[float] | None = None,
    extra: Mapping | None = None,
) -> Path:
    """Write a MER-EDR-layout PDS3 product: attached label, fixed records, 12-bit MSB image.

    ``instrument_id`` names camera and eye (``FRONT_HAZCAM_LEFT``); FRAME_ID follows from it.
    ``extra`` adds top-level keywords (e.g. ``{"LOCAL_TRUE_SOLAR_TIME": "12:00:00"}``) or
    groups (a mapping value becomes a GROUP). The file is written atomically.
    """
    image = np.asarray(image_dn)
    if image.ndim != 2 or image.dtype.kind not in "ui":
        raise ValueError("image_dn must be a 2-D integer array")
    if image.size and (image.min() < 0 or image.max() > 4095):
        raise ValueError("image_dn must hold 12-bit data (0..4095)")
    lines, samples = image.shape
    record_bytes = samples * 2
    _, eye = split_instrument(instrument_id, None, path)
    head = [
        ("INSTRUMENT_HOST_ID", vehicle),
        ("INSTRUMENT_ID", instrument_id),
        ("FRAME_ID", eye),
        ("PRODUCT_ID", product_id),
        ("PLANET_DAY_NUMBER", int(sol)),
        ("SPACECRAFT_CLOCK_START_COUNT", float(sclk_s)),
        ("ROVER_MOTION_COUNTER", tuple(int(v) for v in motion_counter)),
        ("ROVER_MOTION_COUNTER_NAME", ("SITE", "DRIVE", "IDD", "PMA", "HGA")[:len(motion_counter)]),
    ]
    body = "".join(_statement(k, v, 1) for k, v in head)
    groups = {}
    for key, value in (extra or {}).items():
        if isinstance(value, Mapping):
            groups[key] = value
        else:
            body += _statement(key, value, 1)
    cam_group = model_to_pds_group(camera_model)
    body += _group_text("GEOMETRIC_CAMERA_MODEL", cam_group)
    if joints_rad is not None:
        idd = {
            "ARTICULATION_DEVICE_ID": "IDD",
            "ARTICULATION_DEVICE_NAME": "INSTRUMENT DEPLOYMENT DEVICE",
            "ARTICULATION_DEVICE_ANGLE": tuple(float(q) for q in joints_rad),
            "ARTICULATION_DEVICE_ANGLE_NAME": tuple(
                f"JOINT {i + 1} ENCODER" for i in range(len(joints_rad))
            ),
        }
        if gravity is not None:
            idd["ARTICULATION_DEV_VECTOR"] = tuple(float(g) for g in gravity)
            idd["ARTICULATION_DEV_VECTOR_NAME"] = "GRAVITY"
        body += _group_text("IDD_ARTICULATION_STATE", idd)
    for name, items in groups.items():
        body += _group_text(name, items)
    image_object = {
        "INTERCHANGE_FORMAT": "BINARY",
        "LINES": lines,
        "LINE_SAMPLES": samples,
        "SAMPLE_TYPE": "MSB_INTEGER",
        "SAMPLE_BITS": 16,
        "BANDS": 1,
        "SAMPLE_BIT_MASK": 4095,
    }
    image_text = _statement("OBJECT", "IMAGE")
    image_text += "".join(_statement(k, v, 2) for k, v in image_object.items())
    image_text += _statement("END_OBJECT", "IMAGE")

    def label_text(label_records: int) -> str:
        top = [
            ("PDS_VERSION_ID", "PDS3"),
            ("RECORD_TYPE", "FIXED_LENGTH"),
            ("RECORD_BYTES", record_bytes),
            ("FILE_RECORDS", label_records + lines),
            ("LABEL_RECORDS", label_records),
            ("^IMAGE", label_records + 1),
        ]
        return "".join(_statement(k, v) for k, v in top) + body + image_text + "END\r\n"

    label_records = 1
    while len(label_text(label_records)) > label_records * record_bytes:
        label_records += 1
    text = label_text(label_records).encode("ascii")
    text += b" " * (label_records * record_bytes - len(text))
    data = text + image.astype(">u2").tobytes()
    atomic_write_bytes(path, data)
    return Path(path)


def is_pds3_path(path: str | Path) -> bool:
    """Whether a file name is a PDS3 image product by its suffix (``.IMG``, any case)."""
    return os.path.splitext(str(path))[1].lower() == ".img"
