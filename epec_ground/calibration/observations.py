"""The fit's input from the mission history: every accepted ring detection in both eyes
(observations rejected only by the model-side checks included), as arrays
(:class:`~epec_ground.calibration.fit.CalibrationData`), and the nominal camera pair they
were measured with (SPEC §8)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np

from epec_ground.base.errors import InputError
from epec_ground.calibration.fit import CalibrationData


@dataclass(frozen=True)
class HistoryData:
    """What :func:`calibration_data` found: the data, the nominal cameras, and notes on
    what was left out (one line each)."""

    data: CalibrationData
    left_model: Any
    right_model: Any
    notes: tuple[str, ...]


#: Checks that judge the MODELS, not the detection: an observation rejected only by them is
#: still a good ring detection, and exactly what a calibration learns from (a large
#: correction is the nominal models' error).
MODEL_SIDE_CHECKS = ("correction_magnitude", "vicinity")


def usable_detection(record) -> bool:
    """Accepted, or rejected only by :data:`MODEL_SIDE_CHECKS`."""
    if record.status == "accepted":
        return True
    return bool(record.reasons) and all(r.split(" ", 1)[0] in MODEL_SIDE_CHECKS
                                        for r in record.reasons)


def calibration_data(history, vehicle: str, from_sol: int | None = None,
                     to_sol: int | None = None, *, one_camera: bool = True) -> HistoryData:
    """Observations of ``vehicle`` (sols ``from_sol``..``to_sol``) with both ring centres
    detected and accepted (:func:`usable_detection`) whose products carried the most common
    nominal camera pair and (``one_camera``, what a fit needs) were taken by one camera and
    one unit in each eye (:func:`_one_camera`); the others are named in ``notes``.

    Raises ``InputError`` when no observation can be used."""

    records = [o for o in history.observations(vehicle, from_sol, to_sol)
               if usable_detection(o) and o.left_px is not None and o.right_px is not None]
    notes = []
    untracked = [o for o in records if not (o.left_camera_sha256 and o.right_camera_sha256)]
    if untracked:
        notes.append(f"{len(untracked)} accepted observations recorded before this software "
                     "kept their camera models (migration 5) were left out")
    records = [o for o in records if o.left_camera_sha256 and o.right_camera_sha256]
    where = f"{vehicle}" + (f" from sol {from_sol}" if from_sol is not None else "") + (
        f" to sol {to_sol}" if to_sol is not None else "")
    if not records:
        raise InputError(f"no accepted observation with both detected centres and recorded "
                         f"camera models for {where} in the history", path=history.path)
    pairs = Counter((o.left_camera_sha256, o.right_camera_sha256) for o in records)
    (left_sha, right_sha), count = pairs.most_common(1)[0]
    if len(pairs) > 1:
        notes.append(f"{len(records) - count} observations made with other nominal camera "
                     f"models were left out ({len(pairs) - 1} other pairs)")
    records = [o for o in records
               if (o.left_camera_sha256, o.right_camera_sha256) == (left_sha, right_sha)]
    # one calibration, one camera and one pair of units: another has errors of its own
    kept, (camera, *main_units) = _one_camera(records) if one_camera else (records, (None,) * 3)
    if len(kept) < len(records):
        notes.append(f"{len(records) - len(kept)} observations taken by other cameras or "
                     f"camera units were left out (kept: {camera or 'camera not recorded'}, "
                     f"{_units_words(tuple(main_units))})")
    unnamed = sum(None in _units(o) for o in kept) if any(main_units) else 0
    if unnamed:
        notes.append(f"{unnamed} observations name no camera unit (recorded before migration "
                     f"7, or labels that do not say): fitted as {_units_words(tuple(main_units))}"
                     "; if the camera changed since them, --from-sol the first sol after it")
    records = kept
    # what the fit relies on (rows and camera models) must pass the hash chain (issue 13):
    # every sol the query read, rows deleted or written outside epec included (issue 26)
    history.require_intact(history.sols_between(vehicle, from_sol, to_sol)
                           | {(vehicle, int(o.sol)) for o in records})
    models = []
    for sha in (left_sha, right_sha):
        model = history.camera(sha)
        if model is None:
            raise InputError(f"camera model {sha[:12]} named by an observation is not in the "
                             "history", path=history.path)
        models.append(model)

    def pair(values, width):
        return np.array([np.nan] * width if values is None else values, dtype=float)

    data = CalibrationData(
        vehicle=vehicle,
        sols=np.array([o.sol for o in records], dtype=int),
        joints_rad=np.array([o.joints_rad for o in records], dtype=float),
        gravity=np.array([pair(o.gravity, 3) for o in records]),
        pixels_px=np.array([[o.left_px, o.right_px] for o in records], dtype=float),
        sigma_px=np.array([[pair(o.left_sigma_px, 2), pair(o.right_sigma_px, 2)]
                           for o in records]),
        product_ids=tuple((o.left_product_id, o.right_product_id) for o in records),
        serial_numbers=tuple(_units(o) for o in records) if any(main_units) else (),
        camera=camera)
    return HistoryData(data, models[0], models[1], tuple(notes))


def _one_camera(records) -> tuple[list, tuple[str | None, str | None, str | None]]:
    """The records of one camera and one unit in each eye, and that ``(camera, left unit,
    right unit)``: field by field, the value the latest record naming one names (the
    hardware on the rover now, which the commands will go through: after a camera swap,
    the new unit's sols); a record that does not name one (recorded before migration 7, a
    label that does not say) goes with it unless it is older than a record naming another
    (then it is of the hardware before the change)."""
    def when(o):
        return (o.sol, o.sclk_s or 0.0)

    chosen = []
    for field in ("camera", "left_serial_number", "right_serial_number"):
        named = [o for o in records if getattr(o, field) is not None]
        value = getattr(max(named, key=when), field) if named else None
        other = [when(o) for o in named if getattr(o, field) != value]
        since = max(other) if other else None
        records = [o for o in records if getattr(o, field) == value or (
            getattr(o, field) is None and (since is None or when(o) > since))]
        chosen.append(value)
    return records, tuple(chosen)


def _units(record) -> tuple[str | None, str | None]:
    return (record.left_serial_number, record.right_serial_number)


def _units_words(units: tuple[str | None, str | None]) -> str:
    """``"left unit 120, right unit 121"`` (``unknown`` where the labels did not say)."""
    return ", ".join(f"{eye} unit {unit or 'unknown'}"
                     for eye, unit in zip(("left", "right"), units))


def data_sha256(data: CalibrationData) -> str:
    """SHA-256 of the observations a calibration used (the history file itself changes
    with every record, so the provenance names what was read from it)."""
    from epec_ground.base.plain import plain
    from epec_ground.calibration.nominal_digests import sha256_json

    return sha256_json({"vehicle": data.vehicle, "sols": data.sols.tolist(),
                        "product_ids": [list(p) for p in data.product_ids],
                        **{k: plain(getattr(data, k), nonfinite_none=True) for k in
                           ("joints_rad", "gravity", "pixels_px", "sigma_px")},
                        **({"serial_numbers": [list(p) for p in data.serial_numbers]}
                           if data.serial_numbers else {}),
                        **({"camera": data.camera} if data.camera else {})})


__all__ = ["MODEL_SIDE_CHECKS", "HistoryData", "calibration_data", "data_sha256",
           "usable_detection"]
