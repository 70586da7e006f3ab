"""A small reader of the IDD state in a MER EDR label, for the arm tests and
``benchmarks/bench_arm.py`` (the product reader proper is ``epec_ground.downlink``): pvl on the
label bytes alone."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pvl


@dataclass(frozen=True)
class IddLabelState:
    product: str
    vehicle: str  # INSTRUMENT_HOST_ID: MER1 (Opportunity) or MER2 (Spirit)
    instrument: str  # INSTRUMENT_ID, e.g. FRONT_HAZCAM_LEFT
    sol: int  # PLANET_DAY_NUMBER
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
        vehicle=str(label["INSTRUMENT_HOST_ID"]),
        instrument=str(label["INSTRUMENT_ID"]),
        sol=int(label["PLANET_DAY_NUMBER"]),
        encoder_joints_rad=_numbers(state["ARTICULATION_DEVICE_ANGLE"])[:5],
        gravity=_numbers(state["ARTICULATION_DEV_VECTOR"]),
        frame_name=str(frame["COORDINATE_SYSTEM_NAME"]),
        frame_origin_m=_numbers(frame["ORIGIN_OFFSET_VECTOR"]),
    )


def mer_labels(folder: Path) -> list[Path]:
    """Every MER EDR in ``folder`` (``*.IMG`` / ``*.img``), by name."""
    return sorted(p for p in folder.iterdir() if p.suffix.lower() == ".img")


#: The label whose flight estimate fixed the one compliance scale of the MER sag model
#: (``epec_ground.arm.vehicles``): Opportunity sol 4000. Every other label is out of sample.
STIFFNESS_FIT_LABEL = "1F483288473EFFCMUFP1214L0M1.IMG"


@dataclass(frozen=True)
class SagComparison:
    """The arm model's APXS position from a label's encoder angles, rigid and sagged under
    the label's gravity, against the flight software's own estimate in the same label."""

    state: IddLabelState
    rigid_error_m: float  # |rigid - flight|
    sagged_error_m: float  # |sagged - flight|
    modelled_sag_m: float  # |sagged - rigid|
    cosine: float  # between the modelled sag and flight - rigid
    best_scale: float  # the compliance scale that would best fit this label alone


def compare_sag(path: Path) -> SagComparison:
    """:class:`SagComparison` of one label, with the flight arm of the label's vehicle."""
    from epec_ground.arm import load_arm

    state = read_idd_state(path)
    arm = load_arm(state.vehicle)
    rigid = arm.forward(state.encoder_joints_rad, "APXS").position
    sagged = arm.forward(state.encoder_joints_rad, "APXS", gravity=state.gravity).position
    sag, missing = sagged - rigid, state.frame_origin_m - rigid
    return SagComparison(
        state=state, rigid_error_m=float(np.linalg.norm(missing)),
        sagged_error_m=float(np.linalg.norm(sagged - state.frame_origin_m)),
        modelled_sag_m=float(np.linalg.norm(sag)),
        cosine=float(sag @ missing / (np.linalg.norm(sag) * np.linalg.norm(missing))),
        best_scale=float(sag @ missing / (sag @ sag)))
