"""Which calibration a command goes through (``epec-correct --calibration``, SPEC §4, §8):
the file the configuration names, verified and of the sol's vehicle; its refusal when it was
fitted on the corrected sol or later; its record in the history (the file must be the bytes
the history recorded under its id); its age and provenance warnings; and the uplink's
``calibration: {id, path, sha256}``. The arithmetic of a calibrated command is in
:mod:`~epec_ground.calibration.correction`."""

from __future__ import annotations

import functools
from pathlib import Path

from epec_ground.base.errors import InputError, display_path
from epec_ground.calibration.file_format import CalibrationFile, read_calibration
from epec_ground.config import EpecConfig


@functools.lru_cache(maxsize=8)
def _read(path: str, mtime_ns: int, size: int) -> CalibrationFile:
    return read_calibration(path)


def calibration_file(config: EpecConfig, vehicle: str | None = None) -> CalibrationFile | None:
    """The calibration the configuration names (``calibration.path``; ``epec-correct
    --calibration`` sets it), verified; None without one. InputError when the file is
    another vehicle's (``vehicle``) or not usable."""
    path = config.calibration.path
    if not path:
        return None
    p = Path(path)
    try:
        stat = p.stat()
    except OSError as exc:
        raise InputError(f"calibration file cannot be read: {exc.strerror or exc}",
                         path=p) from exc
    doc = _read(str(p), stat.st_mtime_ns, stat.st_size)
    if vehicle is not None and doc.vehicle != vehicle:
        raise InputError(f"calibration is for {doc.vehicle}, not {vehicle}", path=p)
    if not doc.usable:   # a calibration that does not beat the nominal models: never used
        raise InputError(f"calibration is not usable ({'; '.join(doc.reasons)})", path=p)
    return doc


def refuse_calibration_after(doc: CalibrationFile, sol: int) -> None:
    """SPEC §8: a calibration fitted on sols that include or follow the sol being corrected
    is refused (``InputError``): it has seen the observations it would judge."""
    if doc.sols and max(doc.sols) >= int(sol):
        raise InputError(f"calibration {doc.id} was fitted on sols {min(doc.sols)}-"
                         f"{max(doc.sols)}, which include or follow sol {int(sol)}: a "
                         "calibration must be made from earlier sols only", path=doc.path)


def recorded_calibration(doc: CalibrationFile, history) -> list:
    """The history's records of ``doc``'s id (``CalibrationRecord``), after checking the
    file is one of them: ``InputError`` when the history does not record that id, or
    records other bytes under it (a file rewritten with the tool's own writer has a valid
    digest, not the recorded sha256: edited or forged); the hash chain must hold for the
    sols those records belong to."""
    records = [r for r in history.calibrations(doc.vehicle) if r.calibration_id == doc.id]
    if not records:
        raise InputError(f"calibration {doc.id} is not recorded in the history "
                         f"{display_path(history.path)} (epec-calibrate records every file it "
                         "writes): not used", path=doc.path)
    if doc.sha256 not in {r.sha256 for r in records}:
        raise InputError(f"calibration {doc.id} is not the file the history recorded under "
                         f"that id (sha256 {doc.sha256[:12]}…, recorded "
                         f"{records[-1].sha256[:12]}…): edited or forged, or written "
                         "from another history; not used",
                         path=doc.path)
    history.require_intact({(r.vehicle, int(r.last_sol)) for r in records})
    return records


def calibration_warnings(doc: CalibrationFile, history, sol: int,
                         config: EpecConfig) -> list[str]:
    """One line each (SPEC §8): the calibration is older than ``calibration.max_age_sols``
    at ``sol``; the history holds usable observations newer than its last sol (a new
    ``epec-calibrate`` would use them)."""
    from epec_ground.calibration.observations import usable_detection

    last = max(doc.sols)
    lines = []
    age = int(sol) - last
    if age > config.calibration.max_age_sols:
        lines.append(f"calibration {doc.id} is {age} sols old at sol {int(sol)} (its last "
                     f"sol is {last}; calibration.max_age_sols {config.calibration.max_age_sols}"
                     "): the hardware may have drifted since; run epec-calibrate again")
    if history is not None and int(sol) - 1 > last:
        newer = sorted({int(o.sol) for o in history.observations(doc.vehicle, last + 1,
                                                                 int(sol) - 1)
                        if usable_detection(o) and o.left_px is not None
                        and o.right_px is not None})
        if newer:
            which = (f"sol {newer[0]}" if len(newer) == 1
                     else f"{len(newer)} sols, {newer[0]}-{newer[-1]}")
            lines.append(f"calibration {doc.id} (last sol {last}) is missing the newer "
                         f"observations the history holds ({which}): epec-calibrate would "
                         "use them")
    return lines


def calibration_reference(config: EpecConfig, vehicle: str) -> dict[str, str] | None:
    """The uplink's ``calibration: {id, path, sha256}`` (None without a calibration)."""
    doc = calibration_file(config, vehicle)
    return None if doc is None else doc.reference()


__all__ = ["calibration_file", "calibration_reference", "calibration_warnings",
           "recorded_calibration", "refuse_calibration_after"]
