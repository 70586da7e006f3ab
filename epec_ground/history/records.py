"""The history's records, each the one schema of its table.

Every stored field of a record declares its column(s) (:func:`column`); the rows written and
read (:func:`to_row`, :func:`from_row`), the column lists and the upserts of ``store`` all
come from those declarations, so a new field is added once here (and once in the migration
that adds its column, ``schema.py``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sqlite3
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from epec_ground.base.errors import HistoryError
from epec_ground.base.fileio import path_text
from epec_ground.base.plain import plain

Vec3 = tuple[float, float, float]

# Column kinds: "text" (str), "int", "real" (a float, NULL when absent or not finite),
# "float" (a float, required), "json" (a list of numbers as JSON text), "strings" (a list
# of texts as JSON), "xyz" (a 3-vector in three REAL columns <name>_x, _y, _z).


@dataclass(frozen=True)
class Column:
    kind: str
    name: str
    n: int | None = None          # json/xyz: the vector length (None: any)
    optional: bool = False        # json/xyz: may be NULL
    finite: bool = False          # xyz: a vector with a non-finite value is stored as NULL

    @property
    def names(self) -> tuple[str, ...]:
        if self.kind == "xyz":
            return tuple(f"{self.name}_{axis}" for axis in "xyz")
        return (self.name,)


def column(kind: str, name: str, n: int | None = None, *, optional: bool = False,
           finite: bool = False, default: Any = dataclasses.MISSING) -> Any:
    """A record field stored in the column ``name`` (see the kinds above); ``default``
    for a field a later migration added (rows and callers from before it)."""
    return field(default=default, metadata={"column": Column(kind, name, n, optional, finite)})


def _columns(record_type: type) -> list[tuple[str, Column]]:
    return [(f.name, f.metadata["column"]) for f in dataclasses.fields(record_type)
            if "column" in f.metadata]


def column_names(record_type: type) -> tuple[str, ...]:
    """The table columns of a record type, in field order."""
    return tuple(name for _f, c in _columns(record_type) for name in c.names)


def _vector(value: Any, c: Column, what: str) -> list[float] | None:
    if value is None and c.optional:
        return None
    if value is None:
        raise HistoryError(f"{what} is missing")
    return plain(value, c.n, what=what, error=HistoryError)


def to_row(record: Any) -> dict[str, Any]:
    """The record's column values (plain numbers, JSON texts), by column name."""
    row: dict[str, Any] = {}
    for name, c in _columns(type(record)):
        value = getattr(record, name)
        if c.kind == "text":
            row[c.name] = None if value is None else str(value)
        elif c.kind == "int":
            row[c.name] = int(value)
        elif c.kind == "real":
            row[c.name] = plain(value)
        elif c.kind == "float":
            row[c.name] = float(value)
        elif c.kind == "strings":
            row[c.name] = json.dumps([str(v) for v in value])
        elif c.kind == "json":
            vec = _vector(value, c, name)
            row[c.name] = None if vec is None else json.dumps(vec)
        elif c.kind == "xyz":
            vec = _vector(value, c, name)
            if vec is not None and c.finite and not all(np.isfinite(vec)):
                vec = None
            row.update(zip(c.names, vec if vec is not None else (None, None, None)))
        else:                                                    # pragma: no cover
            raise AssertionError(f"unknown column kind {c.kind!r}")
    return row


def from_row(record_type: type, row: Mapping[str, Any] | sqlite3.Row) -> Any:
    """A record from a row read by name (``sqlite3.Row`` or a mapping)."""
    values: dict[str, Any] = {}
    for name, c in _columns(record_type):
        if c.kind in ("json", "strings"):
            text = row[c.name]
            values[name] = None if text is None else tuple(json.loads(text))
        elif c.kind == "xyz":
            xyz = tuple(row[n] for n in c.names)
            values[name] = None if xyz[0] is None else xyz
        else:
            values[name] = row[c.name]
    return record_type(**values)


@dataclass(frozen=True)
class ObservationRecord:
    """One stereo observation of the fiducial (one row of ``summary.json``, SPEC §4).

    A field named like an attribute of ``epec.Measurement`` is filled from it by the
    pipeline (``pipeline.results.Observation.record``)."""

    vehicle: str = column("text", "vehicle")
    sol: int = column("int", "sol")
    sclk_s: float | None = column("real", "sclk_s")
    left_product_id: str = column("text", "left_product_id")
    right_product_id: str = column("text", "right_product_id")
    target_id: str | None = column("text", "target_id")
    status: str = column("text", "status")
    reasons: tuple[str, ...] = column("strings", "reasons_json")
    joints_rad: tuple[float, ...] = column("json", "joints_json")
    kinematic_position_m: Vec3 = column("xyz", "kin", 3)
    vision_position_m: Vec3 | None = column("xyz", "vis", 3, optional=True)
    correction_m: Vec3 | None = column("xyz", "corr", 3, optional=True, finite=True)
    ray_gap_m: float | None = column("real", "ray_gap_m")
    left_px: tuple[float, float] | None = column("json", "left_px_json", 2, optional=True)
    right_px: tuple[float, float] | None = column("json", "right_px_json", 2, optional=True)
    score_left: float | None = column("real", "score_left")
    score_right: float | None = column("real", "score_right")
    contrast_left: float | None = column("real", "contrast_left")
    contrast_right: float | None = column("real", "contrast_right")
    source_dir: str = column("text", "source_dir")
    # migration 5 (in-situ calibration): what a fit needs besides joints and pixels
    gravity: Vec3 | None = column("json", "gravity_json", 3, optional=True, default=None)
    left_sigma_px: tuple[float, float] | None = column(
        "json", "left_sigma_px_json", 2, optional=True, default=None)
    right_sigma_px: tuple[float, float] | None = column(
        "json", "right_sigma_px_json", 2, optional=True, default=None)
    left_camera_sha256: str | None = column("text", "left_camera_sha256", default=None)
    right_camera_sha256: str | None = column("text", "right_camera_sha256", default=None)
    # migration 7: the camera (FRONT_HAZCAM) and the units that took the images
    # (INSTRUMENT_SERIAL_NUMBER): what a calibration is tied to besides the models
    camera: str | None = column("text", "camera", default=None)
    left_serial_number: str | None = column("text", "left_serial_number", default=None)
    right_serial_number: str | None = column("text", "right_serial_number", default=None)


@dataclass(frozen=True)
class UplinkRecord:
    """One uplink file written by ``epec-correct`` (identified by its digest)."""

    vehicle: str = column("text", "vehicle")
    sol: int = column("int", "sol")
    target_id: str = column("text", "target_id")
    path: str = column("text", "path")
    digest: str = column("text", "digest")
    tool: str = column("text", "tool")
    joints_rad: tuple[float, ...] = column("json", "joints_json", 5)
    position_m: Vec3 = column("json", "position_json", 3)
    approach: Vec3 = column("json", "approach_json", 3)
    designated_position_m: Vec3 = column("json", "designated_json", 3)
    correction_m: Vec3 = column("json", "correction_json", 3)
    source: str = column("text", "source")

    @classmethod
    def from_document(cls, doc: Any, path: str | Path) -> UplinkRecord:
        """From an ``uplink.UplinkDocument`` (or its dict) read from or written to ``path``."""
        d = doc.to_dict() if hasattr(doc, "to_dict") else dict(doc)
        if not d.get("digest"):
            raise HistoryError(f"uplink {path} has no digest to record it by")

        def vec(value: Any, n: int, what: str) -> tuple[float, ...]:
            return tuple(plain(value, n, what=what, error=HistoryError))

        return cls(vehicle=d["vehicle"], sol=int(d["sol"]), target_id=d["target_id"],
                   path=path_text(os.path.abspath(path)), digest=d["digest"], tool=d["tool"],
                   joints_rad=vec(d["command"]["joints_rad"], 5, "joints_rad"),
                   position_m=vec(d["command"]["position_m"], 3, "position_m"),
                   approach=vec(d["command"]["approach"], 3, "approach"),
                   designated_position_m=vec(d["designated_position_m"], 3,
                                             "designated_position_m"),
                   correction_m=vec(d["correction"]["correction_m"], 3, "correction_m"),
                   source=d["correction"]["source"])


@dataclass(frozen=True)
class VerificationRecord:
    """A later downlink that imaged the arm at the commanded target (Table IV)."""

    vehicle: str = column("text", "vehicle")
    sol: int = column("int", "sol")
    target_id: str = column("text", "target_id")
    uplink_digest: str | None = column("text", "uplink_digest")
    designated_position_m: Vec3 = column("json", "designated_json", 3)
    vision_position_m: Vec3 = column("json", "vision_json", 3)
    final_error_m: Vec3 = column("xyz", "err", 3)
    final_error_norm_m: float = column("float", "error_norm_m")


@dataclass(frozen=True)
class CalibrationRecord:
    """An ``epec-calibration/1`` file written by ``epec-calibrate`` (migration 5)."""

    calibration_id: str = column("text", "calibration_id")
    vehicle: str = column("text", "vehicle")
    first_sol: int = column("int", "first_sol")
    last_sol: int = column("int", "last_sol")
    observations: int = column("int", "observations")
    usable: int = column("int", "usable")
    path: str = column("text", "path")
    sha256: str = column("text", "sha256")
    fit_rms_px: float | None = column("real", "fit_rms_px")
    heldout_rms_px: float | None = column("real", "heldout_rms_px")
    heldout_error_m: float | None = column("real", "heldout_error_m")
    condition_number: float | None = column("real", "condition_number")


@dataclass(frozen=True)
class ApprovalRecord:
    """A reviewer's approval of one uplink digest."""

    digest: str = column("text", "digest")
    reviewer: str = column("text", "reviewer")
    approved_utc: str = column("text", "approved_utc")
    approval_path: str = column("text", "approval_path")


@dataclass(frozen=True, slots=True)
class CorrectionNeighbour:
    """An earlier accepted correction near a query point (``distance_m`` from it)."""

    sol: int
    left_product_id: str
    right_product_id: str
    kinematic_position_m: Vec3
    correction_m: Vec3
    distance_m: float


@dataclass(frozen=True)
class CorrectionArrays:
    """Accepted corrections as arrays, for trends over many records (``epec-trend``)."""

    vehicle: np.ndarray               # (N,) str
    sol: np.ndarray                   # (N,) int
    kinematic_position_m: np.ndarray  # (N, 3)
    vision_position_m: np.ndarray     # (N, 3)
    correction_m: np.ndarray          # (N, 3)

    def __len__(self) -> int:
        return int(self.sol.shape[0])


def record_of(record_type: type, source: Any, **values: Any) -> Any:
    """A record filled from the attributes of ``source`` named like its fields (``values``
    given by name win), as plain numbers: the one mapping from a pipeline object to a row."""
    record = record_type(**{f.name: values[f.name] if f.name in values
                            else getattr(source, f.name)
                            for f in dataclasses.fields(record_type)})
    return from_row(record_type, to_row(record))
