"""A small reader of the IDD state in a MER EDR label, for the arm tests only (the product
reader proper is ``epec_ground.downlink``): pvl on the label bytes alone."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pvl


@dataclass(frozen=True)
class IddLabelState:
    product: str
    encoder_joints_rad: np.ndarray  # (5,) ARTICULATION_DEVICE_ANGLE[0:5]
    gravity: np.ndarray  # (3,) unit, rover frame, ARTICULATION_DEV_VECTOR (GRAVITY)
    frame_name: str  # IDD_COORDINATE_SYSTEM COORDINATE_SYSTEM_NAME, e.g. APXS_FRAME
    frame_origin_m: np.ndarray  # (3,) ORIGIN_OFFSET_VECTOR, rover frame


def _numbers(values) -> np.ndarray:
    return np.array([float(getattr(v, "value", v)) for v in values])


def read_idd_state(path: Path) -> IddLabelState:
    head = path.read_bytes()[:4096].decode("latin-1")
    record_bytes = int(re.search(r"RECORD_BYTES\s*=\s*(\d+)", head).group(1))
    label_records = int(re.search(r"LABEL_RECORDS\s*=\s*(\d+)", head).group(1))
    with path.open("rb") as stream:
        label_bytes = stream.read(record_bytes * label_records)
    decoder = pvl.decoder.OmniDecoder(quantity_cls=pvl.collections.Quantity)
    label = pvl.loads(label_bytes.decode("latin-1"), decoder=decoder)
    state, frame = label["IDD_ARTICULATION_STATE"], label["IDD_COORDINATE_SYSTEM"]
    assert state["ARTICULATION_DEV_VECTOR_NAME"] == "GRAVITY"
    return IddLabelState(
        product=path.name,
        encoder_joints_rad=_numbers(state["ARTICULATION_DEVICE_ANGLE"])[:5],
        gravity=_numbers(state["ARTICULATION_DEV_VECTOR"]),
        frame_name=str(frame["COORDINATE_SYSTEM_NAME"]),
        frame_origin_m=_numbers(frame["ORIGIN_OFFSET_VECTOR"]),
    )
