"""The synthetic rover's truth file (``epec-sim-truth/1``): what the hardware really was and
did on a sol, kept OUTSIDE the downlink so the ground tool can never read it (paper §5.2:
the true placement errors of Table IV come from it).

One pydantic model per record, as at every file boundary; the rover writes through
:func:`write_truth` and reads through :func:`load_truth` (files written before the model
existed read the same: the layout is unchanged).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, field_validator

from epec_ground.base.errors import InputError
from epec_ground.base.fileio import atomic_write_text
from epec_ground.base.plain import plain_tree
from epec_ground.base.yamlio import read_yaml_file, validate_model

TRUTH_SCHEMA = "epec-sim-truth/1"

Vector = list[float]


class _Record(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TiltTruth(_Record):
    roll: float
    pitch: float


class RoverTruth(_Record):
    """The hardware: its error draw, chassis tilt and the models built from them."""

    vehicle: str
    error_set: str
    omitted_errors: list[str] = []
    seed: int
    #: the seed of the hardware draw when it differs from ``seed`` (``--hardware-seed``)
    hardware_seed: int | None = None
    conditions: str
    perturbed_eye: str
    tilt_rad: TiltTruth
    gravity: Vector
    arm_errors: dict[str, Vector]
    camera_errors: dict[str, Any]       # perturb.CameraErrors.to_dict()
    true_arm: dict[str, Vector]
    true_cameras: dict[str, dict[str, Any]]      # left/right: camera_models to_dict()
    nominal_cameras: dict[str, dict[str, Any]]
    unmodelled: dict[str, Any] | None = None   # perturb.UnmodelledErrors.to_dict()


class TargetTruth(_Record):
    id: str
    tool: str = "MB"
    true_position_m: Vector
    designated_position_m: Vector
    approach: Vector


class ObservationTruth(_Record):
    """One stereo pair the rover took, with the pose it was really taken at."""

    target_id: str | None
    left_product_id: str
    right_product_id: str
    sclk_s: float
    motion_counter: list[int]
    joints_rad: Vector
    true_rover_T_tool: list[Vector]
    true_position_m: Vector
    kinematic_position_m: Vector
    true_correction_m: Vector
    true_ring_center_left_px: Vector
    true_ring_center_right_px: Vector
    visible: bool
    conditions: str


class PlacementTruth(_Record):
    """The true outcome of one executed uplink (paper Table IV)."""

    target_id: str
    uplink: str
    final_error_mm: float
    uncorrected_error_mm: float
    final_error_m: float
    uncorrected_error_m: float
    true_position_m: Vector
    true_target_m: Vector
    joints_rad: Vector


class SimTruth(_Record):
    """The whole truth file of one sol (``kind: sol``) or verification sol."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    schema_: str = Field(TRUTH_SCHEMA, alias="schema")
    kind: Literal["sol", "verification"]
    sol: int
    rover: RoverTruth
    targets: list[TargetTruth] = []
    observations: list[ObservationTruth] = []
    placements: list[PlacementTruth] | None = None   # verification sols only

    @field_validator("schema_")
    @classmethod
    def _known_schema(cls, v: str) -> str:
        if v != TRUTH_SCHEMA:
            raise ValueError(f"unknown schema {v!r} (expected {TRUTH_SCHEMA!r})")
        return v

    def target(self, target_id: str) -> TargetTruth | None:
        return next((t for t in self.targets if t.id == target_id), None)

    def to_yaml(self) -> str:
        doc = self.model_dump(by_alias=True)
        if doc["placements"] is None:
            del doc["placements"]
        return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100)


def write_truth(path: str | Path, **fields) -> SimTruth:
    """Validate a truth file's fields (numpy arrays welcome) and write it atomically."""
    truth = SimTruth.model_validate(plain_tree(fields))
    atomic_write_text(Path(path), truth.to_yaml())
    return truth


def load_truth(path: str | Path) -> SimTruth:
    """Read a truth file written by the synthetic rover; InputError naming the file."""
    path = Path(path)
    data = read_yaml_file(path, what="truth file")
    if not isinstance(data, dict) or data.get("schema") != TRUTH_SCHEMA:
        raise InputError(f"not a synthetic-rover truth file (schema {TRUTH_SCHEMA} expected)",
                         path=path)
    return validate_model(SimTruth, data, what="truth file", path=path)


__all__ = ["TRUTH_SCHEMA", "ObservationTruth", "PlacementTruth", "RoverTruth", "SimTruth",
           "TargetTruth", "load_truth", "write_truth"]
