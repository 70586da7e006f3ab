"""One calibration end to end (``epec-calibrate``, SPEC §8): fit, identifiability,
leave-one-sol-out validation, usability, the ``epec-calibration/1`` file and its page."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from epec_ground.base.errors import InputError
from epec_ground.calibration.error_model import ErrorModel
from epec_ground.calibration.file_format import (
    build_calibration,
    calibration_bytes,
    calibration_filename,
    read_calibration,
    write_calibration,
)
from epec_ground.calibration.fit import (
    CalibrationData,
    FitResult,
    HeldOut,
    fit,
    leave_one_sol_out,
    position_errors_m,
    usability,
)
from epec_ground.config import EpecConfig, config_sha256


@dataclass(frozen=True)
class CalibrationOutcome:
    """What a calibration wrote and found."""

    path: Path
    report_path: Path
    digest: str
    document: dict
    result: FitResult
    heldout: HeldOut | None
    reasons: tuple[str, ...]

    @property
    def usable(self) -> bool:
        return not self.reasons

    def summary(self) -> dict[str, Any]:
        """The ``--json`` keys of SPEC §8, exactly."""
        res = self.document["residuals"]
        return {
            "calibration_path": str(self.path),
            "observations": self.document["observations"],
            "sols": list(self.document["sols"]),
            "fit_rms_px": res["fit_rms_px"],
            "heldout_rms_px": res["heldout_rms_px"],
            "heldout_error_mm": (None if res["heldout_error_m"] is None
                                 else res["heldout_error_m"] * 1e3),
            "condition_number": self.document["identifiability"]["condition_number"],
            "usable": self.usable,
        }


def _refuse_replacing(path: Path, doc: dict) -> None:
    """InputError when ``path`` holds another usable calibration than ``doc``'s bytes:
    commands name it by path and sha256 (SPEC §8), so such a file is never replaced in place
    (a rerun of the same fit writes the same bytes again). A file that is not usable
    (``epec-correct`` never uses one: fixing the configuration after NOT USABLE is the
    normal next step) is replaced."""
    from epec_ground.base.errors import EpecError

    try:
        held = path.read_bytes()
    except FileNotFoundError:
        return
    except OSError as exc:
        raise InputError(f"cannot be read: {exc.strerror or exc}", path=path) from exc
    if held == calibration_bytes(doc):
        return
    try:
        other = read_calibration(path)
    except EpecError:
        other = None
    if other is not None and not other.usable:
        return
    what = "a file that is not a calibration" if other is None else (
        f"calibration {other.id}"
        + (" (the same fit, other bytes: another software version or history path)"
           if other.id == doc["id"] else ""))
    raise InputError(f"holds {what}, which commands may name: not replaced (give another "
                     "--out, or move it away)", path=path)


def calibrate(data: CalibrationData, arm: Any, left: Any, right: Any, config: EpecConfig,
              out_dir: str | Path, *, inputs: list[dict] | None = None,
              software_version: str | None = None) -> CalibrationOutcome:
    """Fit ``data`` (one vehicle, one nominal camera pair), validate, write
    ``<out>/<vehicle>_calibration_sol<NNNN>.yaml`` and ``<out>/calibration.html``."""
    import epec_ground

    if len(data) == 0:
        raise InputError(f"no accepted observations with both detected centres for "
                         f"{data.vehicle} in the history")
    cal = config.calibration
    em = ErrorModel(arm, left, right, cal, tool=config.fiducial.tool)
    result = fit(em, data, cal)
    heldout = leave_one_sol_out(em, data, result, cal) if len(data.sol_list) >= 2 else None
    reasons = usability(data, result, heldout, cal)
    doc = build_calibration(
        em=em, data=data, result=result, heldout=heldout, reasons=reasons,
        config_sha256=config_sha256(config),
        software_version=software_version or epec_ground.__version__,
        inputs=list(inputs or []),
        fit_error_m=float(np.nanmean(position_errors_m(em, result.delta, data))),
        nominal_error_m=float(np.nanmean(position_errors_m(em, em.zeros(), data))))
    out_dir = Path(out_dir)
    name = calibration_filename(data.vehicle, data.sol_list[-1])
    _refuse_replacing(out_dir / name, doc)
    out_dir.mkdir(parents=True, exist_ok=True)
    path, digest = write_calibration(out_dir / name, doc)
    from epec_ground.report.calibration import write_calibration_report

    page = write_calibration_report(out_dir, doc, name, Path(name).stem)
    return CalibrationOutcome(path, page, digest, doc, result, heldout, tuple(reasons))


__all__ = ["CalibrationOutcome", "calibrate"]
