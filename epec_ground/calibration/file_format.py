"""The ``epec-calibration/1`` file (SPEC §8): what a calibration is, digest-protected.

Written with the uplinks' canonical emitter and digest trailer
(:func:`epec_ground.uplink.digested_bytes`): any edited byte is a ``TamperError``, and a
file that is not its own canonical re-serialization is refused. It records the nominal
models it started from with their digests (a calibration applies only to those models:
:meth:`CalibrationFile.error_model` refuses others), the priors and gauge, every
parameter's delta, 1-sigma and prior, the covariance of the free parameters (whole, and the
part the data determined), the undetermined parameters and weak directions, the fit and
held-out residuals in px and mm, the condition number, the sols and observations,
``usable`` with its reasons, the model inadequacy (``model_inadequacy``: the covariance,
m², of what the fitted parameters cannot explain, from leave-one-sol-out, constant over the
workspace, with the correlation length over which two poses share it), and provenance.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictInt, ValidationError

from epec_ground.base.errors import InputError
from epec_ground.base.fileio import atomic_write_bytes
from epec_ground.base.yamlio import first_validation_problem
from epec_ground.calibration.error_model import ErrorModel
from epec_ground.calibration.fit import CalibrationData, FitResult, HeldOut
from epec_ground.calibration.nominal_digests import arm_sha256, camera_sha256, sha256_json
from epec_ground.config import CalibrationConfig
from epec_ground.uplink import digested_bytes, emit_yaml, read_digested

CALIBRATION_SCHEMA = "epec-calibration/1"
#: A calibration file holds a covariance: larger than an uplink, still bounded.
MAX_CALIBRATION_BYTES = 8 << 20
#: The words of :meth:`CalibrationFile.camera_change` (the sol's hardware line).
CAMERA_CHANGED = "another camera than calibrated"
#: Configuration keys of the ``calibration:`` section that define the error model.
MODEL_KEYS = ("joint_offset_sigma_rad", "link_length_sigma_m", "link_twist_sigma_rad",
              "base_position_sigma_m", "base_rotation_sigma_rad", "sag_model",
              "sag_compliance_sigma", "camera_position_sigma_m", "camera_rotation_sigma_rad",
              "focal_length_sigma_px", "image_center_sigma_px", "gauge")


def unit_change(calibrated_units: dict[str, Any],
                serial_numbers: tuple[str | None, str | None]) -> str | None:
    """``"another camera than calibrated: right unit 130 (calibrated: 121)"`` when an
    eye's ``serial_numbers`` (left, right) is known and not among the units a calibration
    was fitted on (``calibrated_units``: eye -> units; an eye with none known is not
    judged); None otherwise."""
    changed = []
    for eye, serial in zip(("left", "right"), serial_numbers):
        known = tuple(calibrated_units.get(eye) or ())
        if known and serial is not None and serial not in known:
            changed.append(f"{eye} unit {serial} (calibrated: {', '.join(known)})")
    return f"{CAMERA_CHANGED}: {'; '.join(changed)}" if changed else None


def calibration_filename(vehicle: str, last_sol: int) -> str:
    """``MER1_calibration_sol0705.yaml`` (SPEC §8: NNNN the latest sol used)."""
    return f"{vehicle}_calibration_sol{int(last_sol):04d}.yaml"


def _finite_or_none(value) -> float | None:
    return float(value) if value is not None and np.isfinite(value) else None


def inadequacy_mapping(heldout: HeldOut | None, correlation_length_m: float
                       ) -> dict[str, Any] | None:
    """The file's ``model_inadequacy`` entry (None without a held-out validation)."""
    if heldout is None or heldout.inadequacy is None:
        return None
    q = heldout.inadequacy
    return {
        "cov_m2": [[float(v) for v in row] for row in q.cov_m2],
        "p95_m": float(q.p95_m),
        "workspace_scaling": "constant",
        "correlation_length_m": float(correlation_length_m),
        "estimated_from": "leave-one-sol-out",
        "heldout_observations": int(q.observations),
        "used_observations": int(q.used),
        "heldout_chi2_per_dof_without": _finite_or_none(q.chi2_per_dof_without),
        "heldout_chi2_per_dof": _finite_or_none(q.chi2_per_dof),
    }


def build_calibration(*, em: ErrorModel, data: CalibrationData, result: FitResult,
                      heldout: HeldOut | None, reasons: list[str], config_sha256: str,
                      software_version: str, inputs: list[dict], fit_error_m: float,
                      nominal_error_m: float) -> dict[str, Any]:
    """The file's mapping (without digest), plain values in the file's key order."""
    free = [k for k in range(em.size) if em.free[k]]
    names = [em.names[k] for k in free]
    sigma = result.sigma
    undetermined = set(result.identifiability.undetermined)
    sols = data.sol_list
    nominal = {
        "arm": {"name": em.arm.name, "vehicle": em.arm.vehicle, "sha256": arm_sha256(em.arm)},
        **{eye: {"sha256": camera_sha256(em.cameras[eye]), "model": em.cameras[eye].to_dict()}
           for eye in ("left", "right")},
    }
    if data.camera:                                    # written only where recorded
        nominal["camera"] = data.camera
    for eye, units in data.camera_units().items():
        nominal[eye]["serial_numbers"] = units
    identity = sha256_json({"vehicle": data.vehicle, "nominal": nominal,
                             "observations": [list(p) for p in data.product_ids],
                             "config_sha256": config_sha256})
    ident = result.identifiability
    held = {
        "heldout_rms_px": None, "heldout_nominal_rms_px": None, "heldout_error_m": None,
        "heldout_nominal_error_m": None, "folds": [], "per_sol": [],
    }
    if heldout is not None:
        held = {
            "heldout_rms_px": heldout.rms_px, "heldout_nominal_rms_px": heldout.nominal_rms_px,
            "heldout_error_m": _finite_or_none(heldout.error_m),
            "heldout_nominal_error_m": _finite_or_none(heldout.nominal_error_m),
            "folds": [list(f) for f in heldout.folds],
            "per_sol": [{k: (_finite_or_none(v) if isinstance(v, float) else v)
                         for k, v in row.items()} for row in heldout.per_sol],
        }
    cov = result.covariance[np.ix_(free, free)]
    det = result.determined_covariance[np.ix_(free, free)]
    return {
        "schema": CALIBRATION_SCHEMA,
        "id": f"{data.vehicle}_calibration_sol{sols[-1]:04d}_{identity[:12]}",
        "vehicle": data.vehicle,
        "tool": em.tool,
        "sols": sols,
        "observations": len(data),
        "usable": not reasons,
        "reasons": list(reasons),
        "nominal": nominal,
        "priors": {k: getattr(em.priors, k) for k in MODEL_KEYS},
        "parameters": [
            {"name": em.names[k], "delta": float(result.delta[k]), "sigma": float(sigma[k]),
             "prior_sigma": float(em.prior_sigma[k]), "free": bool(em.free[k]),
             "determined": bool(em.free[k] and em.names[k] not in undetermined)}
            for k in range(em.size)],
        "identifiability": {
            "condition_number": _finite_or_none(ident.condition_number),
            "excited_directions": int(ident.excited),
            "free_parameters": len(free),
            "singular_values": [float(v) for v in ident.singular_values],
            "undetermined": list(ident.undetermined),
            "weak_directions": [
                {"singular_value": w["singular_value"],
                 "parameters": [{"name": k, "weight": v} for k, v in w["parameters"].items()]}
                for w in ident.weak_directions],
        },
        "residuals": {
            "fit_rms_px": result.rms_px, "nominal_rms_px": result.nominal_rms_px,
            "fit_error_m": _finite_or_none(fit_error_m),
            "nominal_error_m": _finite_or_none(nominal_error_m),
            **held,
        },
        "fit": {"iterations": result.iterations, "converged": result.success,
                "inlier_fraction": result.inlier_fraction},
        "model_inadequacy": inadequacy_mapping(
            heldout, em.priors.inadequacy_correlation_length_m),
        "covariance": [{"name": n, "row": [float(v) for v in row]} for n, row in zip(names, cov)],
        "determined_covariance": [{"name": n, "row": [float(v) for v in row]}
                                  for n, row in zip(names, det)],
        "provenance": {"software_version": software_version, "config_sha256": config_sha256,
                       "inputs": list(inputs)},
    }


def calibration_bytes(mapping: dict[str, Any]) -> bytes:
    """The file's bytes: canonical content and its digest trailer."""
    return digested_bytes(mapping, what="calibration content")


def write_calibration(path: str | Path, mapping: dict[str, Any]) -> tuple[Path, str]:
    """Write the file atomically with its digest trailer; return (path, digest)."""
    data = calibration_bytes(mapping)
    path = Path(path)
    atomic_write_bytes(path, data)
    digest = data.rsplit(b'digest: "', 1)[1].split(b'"')[0].decode("ascii")
    return path, digest


# --------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class _Parameter(_Strict):
    name: str
    delta: float
    sigma: float = Field(ge=0)
    prior_sigma: float = Field(gt=0)
    free: bool
    determined: bool


class _Row(_Strict):
    name: str
    row: tuple[float, ...]


class _Inadequacy(_Strict):
    cov_m2: tuple[tuple[float, float, float], tuple[float, float, float],
                  tuple[float, float, float]]
    p95_m: float = Field(ge=0)
    workspace_scaling: str
    correlation_length_m: float = Field(gt=0)
    estimated_from: str
    heldout_observations: StrictInt
    used_observations: StrictInt
    heldout_chi2_per_dof_without: float | None = None
    heldout_chi2_per_dof: float | None = None


class _NominalCamera(_Strict):
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    model: dict[str, Any]
    serial_numbers: tuple[str, ...] = ()     # the units its sols were imaged by, if known


class _NominalArm(_Strict):
    name: str
    vehicle: str
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")


class _Nominal(_Strict):
    arm: _NominalArm
    left: _NominalCamera
    right: _NominalCamera
    camera: str | None = None            # the camera its sols were imaged by, if recorded


class CalibrationFile(BaseModel):
    """A read ``epec-calibration/1`` file (validated); ``path`` and ``sha256`` of the file."""

    model_config = ConfigDict(extra="allow", frozen=True)

    id: str
    vehicle: str
    tool: str
    sols: tuple[StrictInt, ...]
    observations: StrictInt
    usable: bool
    reasons: tuple[str, ...]
    nominal: _Nominal
    priors: dict[str, Any]
    parameters: tuple[_Parameter, ...]
    identifiability: dict[str, Any]
    residuals: dict[str, Any]
    model_inadequacy: _Inadequacy | None = None
    covariance: tuple[_Row, ...]
    determined_covariance: tuple[_Row, ...]
    provenance: dict[str, Any]
    path: str = ""
    sha256: str = ""
    digest: str = ""

    def _matrix(self, rows, em: ErrorModel) -> np.ndarray:
        free = [em.index(r.name) for r in rows]
        matrix = np.array([r.row for r in rows], dtype=float).reshape(len(free), len(free))
        out = np.zeros((em.size, em.size))
        out[np.ix_(free, free)] = matrix
        return out

    def check_arm(self, arm: Any) -> None:
        """InputError unless ``arm`` is the nominal arm the file was fitted on (its vehicle
        and digest): a sol's arm is checked once, before any pair is measured."""
        where = self.path or None
        if arm.vehicle != self.vehicle:
            raise InputError(f"calibration is for {self.vehicle}, the arm is {arm.vehicle}",
                             path=where)
        if arm_sha256(arm) != self.nominal.arm.sha256:
            raise InputError(f"calibration was made for another nominal arm model "
                             f"({self.nominal.arm.name}), not {arm.name}", path=where)

    def has_nominal_cameras(self, left: Any, right: Any) -> bool:
        """Whether ``left`` and ``right`` are the nominal camera models it was fitted on."""
        return (camera_sha256(left), camera_sha256(right)) == (self.nominal.left.sha256,
                                                               self.nominal.right.sha256)

    def camera_change(self, camera: str | None, models: tuple[Any, Any],
                      serial_numbers: tuple[str | None, str | None]) -> str | None:
        """Why a pair of ``camera`` (``FRONT_HAZCAM``) with nominal ``models`` (left, right)
        and units ``serial_numbers`` (the products' ``INSTRUMENT_SERIAL_NUMBER``) was not
        taken by the camera this calibration was fitted on: its labels carry another
        nominal model of the calibration's camera, or name another unit in an eye (a unit's
        errors are its own: no fit of these sols describes another). None when it was, when
        the labels do not say, or for a pair of another camera (the calibration is not
        about it; a file that does not record its camera judges by the models alone)."""
        shas = tuple(camera_sha256(model) for model in models)
        mine = (self.nominal.left.sha256, self.nominal.right.sha256)
        if self.nominal.camera is not None and camera is not None:
            if camera != self.nominal.camera:
                return None                  # another camera: not this calibration's
            for eye, sha, known in zip(("left", "right"), shas, mine):
                if sha != known:             # the same camera, another model in its labels
                    return (f"{CAMERA_CHANGED}: {camera} {eye} camera model {sha[:12]} in "
                            f"its labels (calibrated: {known[:12]})")
        elif shas != mine:
            return None                      # no camera recorded: other models, maybe another
        return unit_change({eye: getattr(self.nominal, eye).serial_numbers
                            for eye in ("left", "right")}, serial_numbers)

    def error_model(self, arm: Any, left: Any, right: Any) -> ErrorModel:
        """The error model on the given nominal models, which must be the file's own
        (InputError naming the one that differs)."""
        where = self.path or None
        self.check_arm(arm)
        for eye, model in (("left", left), ("right", right)):
            if camera_sha256(model) != getattr(self.nominal, eye).sha256:
                raise InputError(f"calibration was made for another nominal {eye} camera "
                                 "model than the sol's products carry", path=where)
        try:
            priors = CalibrationConfig(**self.priors)
        except ValidationError as exc:
            raise InputError(f"calibration priors invalid: {exc.errors()[0]['msg']}",
                             path=where) from exc
        em = ErrorModel(arm, left, right, priors, tool=self.tool)
        if tuple(p.name for p in self.parameters) != em.names or tuple(
                p.free for p in self.parameters) != tuple(bool(f) for f in em.free):
            raise InputError("calibration parameters do not match this software's error "
                             "model", path=where)
        return em

    def delta(self, em: ErrorModel) -> np.ndarray:
        return em.from_dict({p.name: p.delta for p in self.parameters if p.free})

    def calibrated(self, arm: Any, left: Any, right: Any):
        """The :class:`~epec_ground.calibration.calibrated.Calibrated` models of this file."""
        from epec_ground.calibration.calibrated import Calibrated

        em = self.error_model(arm, left, right)
        q = self.model_inadequacy
        return Calibrated(em, self.delta(em), self._matrix(self.determined_covariance, em),
                          inadequacy_cov_m2=None if q is None else np.array(q.cov_m2),
                          correlation_length_m=None if q is None else q.correlation_length_m)

    def nominal_cameras(self):
        """The nominal (left, right) camera models the file records."""
        from camera_models.io import model_from_mapping

        return (model_from_mapping(self.nominal.left.model, "calibration nominal left"),
                model_from_mapping(self.nominal.right.model, "calibration nominal right"))

    def reference(self) -> dict[str, str]:
        """``{id, path, sha256}`` for an uplink's ``calibration:`` entry (SPEC §4)."""
        return {"id": self.id, "path": self.path, "sha256": self.sha256}


def read_calibration(path: str | Path, vehicle: str | None = None) -> CalibrationFile:
    """Read and verify a calibration file: digest first (``TamperError`` on any edit),
    canonical form, schema; ``vehicle`` given: InputError when the file is another's."""
    path = Path(path)
    raw, content, digest = read_digested(path, CALIBRATION_SCHEMA, MAX_CALIBRATION_BYTES)
    if emit_yaml({"schema": raw.get("schema"), **{k: v for k, v in raw.items()
                                                  if k != "schema"}}).encode() != content:
        raise InputError("not in canonical form (not written by epec-calibrate?)", path=path)
    body = {k: v for k, v in raw.items() if k != "schema"}
    try:
        whole = content + f'digest: "{digest}"\n'.encode("ascii")  # the file's bytes
        doc = CalibrationFile.model_validate({**body, "path": str(path),
                                              "sha256": hashlib.sha256(whole).hexdigest(),
                                              "digest": digest})
    except ValidationError as exc:
        loc, msg = first_validation_problem(exc, top_level="document")
        raise InputError(f"schema error at {loc}: {msg}", path=path) from exc
    if vehicle is not None and doc.vehicle != vehicle:
        raise InputError(f"calibration is for {doc.vehicle}, not {vehicle}", path=path)
    return doc


__all__ = ["CALIBRATION_SCHEMA", "CAMERA_CHANGED", "CalibrationFile", "arm_sha256",
           "build_calibration", "calibration_bytes", "calibration_filename", "camera_sha256",
           "read_calibration", "unit_change", "write_calibration"]
