"""Uplink command files (SPEC §4): canonical form, digest, atomic write, strict read.

One file holds one arm command for one target. A person reviews it (``epec-review``) and
approves it before it goes out, so the file must say exactly what will be uplinked and any
change to it after ``epec-correct`` wrote it must be caught.

Canonical form and digest
-------------------------
The writer is a small deterministic YAML emitter, not ``yaml.dump``: keys in the SPEC §4
order, vectors as flow lists, every float written with ``repr`` (the shortest text that reads
back as the same IEEE double; ``.0`` is added to an exponent form such as ``1e-05`` because
YAML 1.1 needs the dot), strings plain when YAML reads them back unchanged and JSON-quoted
otherwise, LF newlines, UTF-8. :func:`canonical_bytes` is that text for everything but the
digest; the file is those bytes followed by exactly one trailer line::

    digest: "sha256:<64 lowercase hex>"

and the digest is the SHA-256 of the canonical bytes, i.e. of every byte of the file before
the trailer. Two rules together make every single-byte edit detectable and named as
tampering:

1. The digest is checked on the raw bytes *before* anything is parsed, so an edit anywhere
   above the trailer (a value, a space, a comment, a newline) changes the hash, and an edit
   in the trailer either changes the hex or breaks the trailer's fixed pattern. Both raise
   :class:`~epec_ground.errors.TamperError` naming the file.
2. After the digest matches, the file must also be its own canonical re-serialization (the
   parsed values written again give the same bytes). So the digest is a function of the
   command's values alone (``compute_digest(doc)`` equals the digest in the file), a file
   that a different tool wrote is refused rather than half-trusted, and duplicate keys or
   explicit YAML tags cannot slip in.

Reading uses ``yaml.safe_load`` only; a Python object tag never executes and is refused as a
schema error (``InputError``), as is any value pydantic rejects (non-finite numbers, wrong
vector lengths, a non-unit approach, an unknown schema).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import (
    AllowInfNan,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StrictInt,
    ValidationError,
    field_validator,
)

from epec_ground.errors import InputError, TamperError
from epec_ground.fileio import atomic_write_bytes, read_bounded
from epec_ground.identity import identity_name
from epec_ground.yamlio import first_validation_problem, yaml_error_tail

UPLINK_SCHEMA = "epec-uplink/1"
APPROVAL_SCHEMA = "epec-approval/1"
DIGEST_PREFIX = "sha256:"
MAX_FILE_BYTES = 1 << 20
UNIT_TOLERANCE = 1e-6

_TRAILER_RE = re.compile(rb'digest: "sha256:([0-9a-f]{64})"\n\Z')
_PLAIN_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-/]*\Z")
_FILENAME_PART_RE = re.compile(r"[A-Za-z0-9_.\-]+\Z")


# --- pydantic model of the file -------------------------------------------------------------


def _number_only(value: Any) -> Any:
    """Refuse booleans and strings where a number is expected (pydantic would coerce them)."""
    if isinstance(value, bool) or isinstance(value, str):
        raise ValueError("must be a number")
    return value


Real = Annotated[float, BeforeValidator(_number_only), AllowInfNan(False)]
Vector3 = tuple[Real, Real, Real]
Joints5 = tuple[Real, Real, Real, Real, Real]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _unit(vector: tuple[float, float, float], what: str) -> tuple[float, float, float]:
    norm = math.sqrt(sum(c * c for c in vector))
    if abs(norm - 1.0) > UNIT_TOLERANCE:
        raise ValueError(f"{what} must be a unit vector (norm {norm:.9g})")
    return vector


class UplinkCommand(_Strict):
    """What is uplinked: the joints, and the pose they were solved for (paper §3.4).

    ``gravity`` (optional, unit vector in the rover frame) is present when the joints were
    solved with gravity sag compensation; review then re-derives the pose with the same sag.
    """

    joints_rad: Joints5
    position_m: Vector3
    approach: Vector3
    gravity: Vector3 | None = None

    @field_validator("approach")
    @classmethod
    def _approach_unit(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        return _unit(v, "approach")

    @field_validator("gravity")
    @classmethod
    def _gravity_unit(cls, v: tuple[float, float, float] | None):
        return None if v is None else _unit(v, "gravity")


class Recorrection(_Strict):
    """What a re-correction answers: the earlier uplink its verification pair imaged, and
    the final error measured there (above ``verification.recorrect_threshold_m``)."""

    of_sol: StrictInt = Field(ge=0)
    of_uplink_digest: str | None = Field(None, pattern=r"^sha256:[0-9a-f]{64}$")
    final_error_m: Real


class UplinkCorrection(_Strict):
    """The correction vector used (SPEC §1: kinematic − vision) and where it came from;
    ``recorrection`` labels a re-correction of an executed command (paper Table IV)."""

    correction_m: Vector3
    source: Literal["fresh", "history", "table", "calibration"]
    observations: tuple[str, ...] = ()
    recorrection: Recorrection | None = None


class UplinkCalibration(_Strict):
    """The ``epec-calibration/1`` file a command was made with (SPEC §4, §8)."""

    id: str = Field(min_length=1)
    path: str = Field(min_length=1)
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")


class UplinkTerms(_Strict):
    """The 95 % radius of each source of uncertainty alone (``epec_ground.uncertainty``)."""

    detection: Real = Field(ge=0)
    locality: Real = Field(ge=0)
    calibration: Real = Field(ge=0)


class UplinkUncertainty(_Strict):
    """Uncertainty of the instrument's true final position (SPEC §4): the 3x3 covariance in
    the rover frame, the radius holding it with 95 % probability and each term's radius."""

    placement_cov_m2: tuple[Vector3, Vector3, Vector3]
    placement_p95_m: Real = Field(ge=0)
    terms_p95_m: UplinkTerms


class UplinkCheck(_Strict):
    """One check as recorded in the file (``epec_ground.checks.Check.to_dict``)."""

    name: str = Field(min_length=1)
    #: None: ``n/a``, the check could not be judged (too few earlier corrections nearby,
    #: SPEC §5): never a pass, not a failure either.
    passed: bool | None
    value: Real | None
    limit: Real | None
    detail: str = ""


class InputDigest(_Strict):
    path: str
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")


class Provenance(_Strict):
    software_version: str
    config_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    inputs: tuple[InputDigest, ...] = ()


class UplinkDocument(BaseModel):
    """A whole uplink file (SPEC §4), validated. ``.model_dump()`` gives the plain dict."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_by_name=True,
                              validate_by_alias=True, serialize_by_alias=True)

    schema_: Literal["epec-uplink/1"] = Field(alias="schema")
    vehicle: str = Field(min_length=1)
    sol: StrictInt = Field(ge=0)
    target_id: str = Field(min_length=1)
    tool: str = Field(min_length=1)
    command: UplinkCommand
    designated_position_m: Vector3
    correction: UplinkCorrection
    uncertainty: UplinkUncertainty | None = None
    calibration: UplinkCalibration | None = None
    checks: tuple[UplinkCheck, ...]
    provenance: Provenance
    #: Who prepared the command (``epec-correct --operator``, SPEC §4); None only in files
    #: written before it was recorded. Its approval needs another person (SPEC §5).
    prepared_by: str | None = Field(None, min_length=1, pattern=r"^[^\n]+$")
    digest: str | None = Field(None, pattern=r"^sha256:[0-9a-f]{64}$")

    def to_dict(self) -> dict[str, Any]:
        """The canonical plain mapping (what the file holds; optional empties left out)."""
        return _canonical_mapping(self)

    @property
    def all_checks_passed(self) -> bool:
        return all(c.passed is not False for c in self.checks)


# --- canonical mapping and emitter -----------------------------------------------------------


def _plain(value: Any) -> Any:
    """numpy scalars/arrays and tuples -> plain Python floats, ints and lists."""
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "to_dict") and callable(value.to_dict):
        return _plain(value.to_dict())
    return value


def _validate(doc: Mapping[str, Any] | UplinkDocument, *, where: str | Path | None = None
              ) -> UplinkDocument:
    if isinstance(doc, UplinkDocument):
        return doc
    try:
        return UplinkDocument.model_validate(_plain(doc))
    except ValidationError as exc:
        loc, msg = first_validation_problem(exc, top_level="document")
        raise InputError(f"schema error at {loc}: {msg}", path=where) from exc


def _canonical_mapping(model: UplinkDocument, *, with_digest: bool = True) -> dict[str, Any]:
    """The document as an ordered plain mapping in SPEC §4 key order."""
    raw = model.model_dump(mode="python")
    command = {k: list(raw["command"][k]) for k in ("joints_rad", "position_m", "approach")}
    if raw["command"]["gravity"] is not None:
        command["gravity"] = list(raw["command"]["gravity"])
    checks = []
    for c in raw["checks"]:
        item = {"name": c["name"], "passed": c["passed"], "value": c["value"],
                "limit": c["limit"]}
        if c["detail"]:
            item["detail"] = c["detail"]
        checks.append(item)
    out: dict[str, Any] = {
        "schema": raw["schema"],
        "vehicle": raw["vehicle"],
        "sol": raw["sol"],
        "target_id": raw["target_id"],
        "tool": raw["tool"],
        "command": command,
        "designated_position_m": list(raw["designated_position_m"]),
        "correction": {
            "correction_m": list(raw["correction"]["correction_m"]),
            "source": raw["correction"]["source"],
            "observations": list(raw["correction"]["observations"]),
        },
        **({} if raw["uncertainty"] is None else {"uncertainty": {
            "placement_cov_m2": [list(row) for row in raw["uncertainty"]["placement_cov_m2"]],
            "placement_p95_m": raw["uncertainty"]["placement_p95_m"],
            "terms_p95_m": dict(raw["uncertainty"]["terms_p95_m"]),
        }}),
        **({} if raw["calibration"] is None else {"calibration": dict(raw["calibration"])}),
        "checks": checks,
        "provenance": {
            "software_version": raw["provenance"]["software_version"],
            "config_sha256": raw["provenance"]["config_sha256"],
            "inputs": [{"path": i["path"], "sha256": i["sha256"]}
                       for i in raw["provenance"]["inputs"]],
        },
    }
    if raw["correction"]["recorrection"] is not None:
        again = raw["correction"]["recorrection"]
        out["correction"]["recorrection"] = {k: again[k] for k in (
            "of_sol", "of_uplink_digest", "final_error_m") if again[k] is not None}
    if raw["prepared_by"] is not None:
        out["prepared_by"] = raw["prepared_by"]
    if with_digest and raw["digest"] is not None:
        out["digest"] = raw["digest"]
    return out


def format_float(value: float) -> str:
    """Lossless YAML text of a finite float: ``repr`` with a ``.0`` added before a bare
    exponent (``1e-05`` -> ``1.0e-05``) so YAML 1.1 reads it as a float."""
    value = float(value)
    if not math.isfinite(value):
        raise InputError(f"cannot write a non-finite number ({value!r})")
    text = repr(value)
    if "e" in text and "." not in text:
        mantissa, exponent = text.split("e")
        text = f"{mantissa}.0e{exponent}"
    return text


def _format_string(value: str) -> str:
    if _PLAIN_RE.match(value):
        try:
            if yaml.safe_load(value) == value:
                return value
        except yaml.YAMLError:
            pass
    return json.dumps(value, ensure_ascii=False)


def _format_scalar(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return format_float(value)
    if isinstance(value, str):
        return _format_string(value)
    raise InputError(f"cannot write a value of type {type(value).__name__}")


def _flow_mapping(mapping: Mapping[str, Any]) -> str:
    return "{" + ", ".join(f"{k}: {_format_value_inline(v)}" for k, v in mapping.items()) + "}"


def _format_value_inline(value: Any) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(_format_value_inline(v) for v in value) + "]"
    if isinstance(value, dict):
        return _flow_mapping(value)
    return _format_scalar(value)


def emit_yaml(mapping: Mapping[str, Any], indent: int = 0) -> str:
    """Deterministic block YAML of a plain mapping: nested mappings as blocks, lists of
    mappings as ``- {flow}`` items, other lists as flow lists, two-space indents, LF."""
    pad = " " * indent
    lines: list[str] = []
    for key, value in mapping.items():
        if isinstance(value, dict):
            lines.append(f"{pad}{key}:")
            lines.append(emit_yaml(value, indent + 2).rstrip("\n"))
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            lines.append(f"{pad}{key}:")
            lines.extend(f"{pad}  - {_flow_mapping(v)}" for v in value)
        else:
            lines.append(f"{pad}{key}: {_format_value_inline(value)}")
    return "\n".join(lines) + "\n"


def _content_bytes(model: UplinkDocument) -> bytes:
    mapping = _canonical_mapping(model, with_digest=False)
    text = emit_yaml(mapping)
    # The emitter checks itself: YAML must read back exactly the values it wrote.
    try:
        same = yaml.safe_load(text) == mapping
    except yaml.YAMLError:
        same = False
    if not same:
        raise InputError("uplink content cannot be written losslessly as YAML "
                         "(a string with characters YAML does not allow?)")
    return text.encode("utf-8")


# --- public API ------------------------------------------------------------------------------


def build_uplink(*, vehicle: str, sol: int, target_id: str, tool: str,
                 joints_rad: Sequence[float], position_m: Sequence[float],
                 approach: Sequence[float], designated_position_m: Sequence[float],
                 correction_m: Sequence[float], source: str, observations: Iterable[str],
                 checks: Iterable[Any], software_version: str, config_sha256: str,
                 inputs: Iterable[Mapping[str, str]],
                 gravity: Sequence[float] | None = None,
                 prepared_by: str | None = None,
                 recorrection: Mapping[str, Any] | None = None,
                 calibration: Mapping[str, str] | None = None,
                 uncertainty: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The SPEC §4 document without ``digest``, validated and in canonical key order.

    ``checks`` are ``epec_ground.checks.Check`` objects or their dicts; ``inputs`` are
    ``{"path", "sha256"}`` mappings; ``gravity`` (unit vector, rover frame) is given when
    the joints were solved with gravity sag, so that review re-derives the same pose;
    ``prepared_by`` (default: the login name) is who prepared the command;
    ``recorrection`` (``of_sol``, ``of_uplink_digest``, ``final_error_m``) labels a
    re-correction of an executed command; ``calibration`` (``id``, ``path``, ``sha256``)
    names the calibration file used; ``uncertainty`` the SPEC §4 block
    (``PlacementUncertainty.to_dict()``).
    Raises ``InputError`` when a value does not fit the schema."""
    doc = {
        "schema": UPLINK_SCHEMA,
        "vehicle": vehicle,
        "sol": int(sol),
        "target_id": target_id,
        "tool": tool,
        "command": {"joints_rad": joints_rad, "position_m": position_m, "approach": approach,
                    "gravity": gravity},
        "designated_position_m": designated_position_m,
        "correction": {"correction_m": correction_m, "source": source,
                       "observations": list(observations), "recorrection": recorrection},
        "uncertainty": uncertainty,
        "calibration": None if calibration is None else dict(calibration),
        "checks": list(checks),
        "provenance": {"software_version": software_version, "config_sha256": config_sha256,
                       "inputs": list(inputs)},
        "prepared_by": login_name() if prepared_by is None
        else identity_name(prepared_by, what="prepared_by"),
    }
    return _canonical_mapping(_validate(doc), with_digest=False)


def login_name() -> str:
    """The login name of the person running the tool (the default ``--operator``).
    Raises ``InputError`` when the system cannot tell it."""
    import getpass

    try:
        name = getpass.getuser().strip()
    except (OSError, KeyError, ImportError) as exc:
        raise InputError("cannot tell the login name: give --operator NAME") from exc
    if not name:
        raise InputError("cannot tell the login name: give --operator NAME")
    return identity_name(name, what="login name")


def canonical_bytes(doc: Mapping[str, Any] | UplinkDocument) -> bytes:
    """Deterministic UTF-8 serialization of everything but ``digest`` (what is hashed and
    what the file holds above its trailer line)."""
    return _content_bytes(_validate(doc))


def compute_digest(doc: Mapping[str, Any] | UplinkDocument) -> str:
    """``"sha256:<hex>"`` of :func:`canonical_bytes`."""
    return DIGEST_PREFIX + hashlib.sha256(canonical_bytes(doc)).hexdigest()


def encode_uplink(doc: Mapping[str, Any] | UplinkDocument) -> tuple[bytes, str]:
    """The whole file (canonical content, then the digest trailer line) and its digest,
    from one validation and one hash."""
    content = canonical_bytes(doc)
    digest = DIGEST_PREFIX + hashlib.sha256(content).hexdigest()
    return content + f'digest: "{digest}"\n'.encode("ascii"), digest


def uplink_bytes(doc: Mapping[str, Any] | UplinkDocument) -> bytes:
    """The whole file: canonical content, then the digest trailer line."""
    return encode_uplink(doc)[0]


def write_uplink(path: str | Path, doc: Mapping[str, Any] | UplinkDocument) -> Path:
    """Write ``doc`` with its digest, atomically; identical inputs give identical bytes.

    A ``digest`` already in ``doc`` is ignored (it is always recomputed)."""
    path = Path(path)
    atomic_write_bytes(path, uplink_bytes(doc))
    return path


def uplink_filename(vehicle: str, sol: int, target_id: str) -> str:
    """``MER1_sol0698_T1.yaml``. Raises ``InputError`` for names unsafe in a file name."""
    for what, part in (("vehicle", vehicle), ("target id", target_id)):
        if not _FILENAME_PART_RE.match(str(part)):
            raise InputError(f"{what} {part!r} cannot be used in a file name")
    return f"{vehicle}_sol{int(sol):04d}_{target_id}.yaml"


def _read_bytes(path: Path, limit: int = MAX_FILE_BYTES, what: str = "an uplink file") -> bytes:
    """The file's bytes through ``fileio.read_bounded`` (a pipe, device or kernel file is
    refused unopened)."""
    return read_bounded(path, max_bytes=limit, too_large=f"too large for {what} ({{size}} bytes)")


def split_trailer(data: bytes, path: str | Path | None = None,
                  schema: str = UPLINK_SCHEMA) -> tuple[bytes, str]:
    """``(content_bytes, digest)`` of a digested file, checking the digest.

    Raises ``TamperError`` when the trailer is edited or the content does not hash to it,
    ``InputError`` when the file is not a digested ``schema`` file at all."""
    match = _TRAILER_RE.search(data)
    if match is None or (match.start() > 0 and data[match.start() - 1:match.start()] != b"\n"):
        if data.startswith(f"schema: {schema}".encode()):
            raise TamperError("digest line missing or edited: file was edited", path=path)
        raise InputError(f"not an {schema} file (no digest line)", path=path)
    content = data[:match.start()]
    recorded = DIGEST_PREFIX + match.group(1).decode("ascii")
    actual = DIGEST_PREFIX + hashlib.sha256(content).hexdigest()
    if actual != recorded:
        raise TamperError("digest mismatch: file was edited", path=path)
    return content, recorded


def verify_digest(path: str | Path) -> str:
    """Check the digest of the file at ``path`` against its bytes; return the digest."""
    path = Path(path)
    _content, digest = split_trailer(_read_bytes(path), path)
    return digest


def parse_yaml(data: bytes, path: str | Path | None) -> Any:
    """``yaml.safe_load`` with every failure as a one-line ``InputError``."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"not UTF-8 text (byte {exc.start})", path=path) from exc
    try:
        return yaml.safe_load(text)
    except yaml.constructor.ConstructorError as exc:
        tag = getattr(exc, "problem", "") or ""
        raise InputError(f"schema error: YAML tag refused ({tag.strip()}); "
                         "only plain YAML values are accepted", path=path) from exc
    except yaml.YAMLError as exc:
        raise InputError(f"not valid YAML{yaml_error_tail(exc)}", path=path) from exc


def read_uplink(path: str | Path, verify: bool = True) -> UplinkDocument:
    """Read and validate an uplink file.

    With ``verify`` (the default) the digest is checked on the raw bytes first
    (``TamperError`` naming the file on any edit) and the file must be in canonical form.
    Raises ``InputError`` for unreadable files, YAML errors, refused tags and schema errors."""
    path = Path(path)
    data = _read_bytes(path)
    if verify:
        content, digest = split_trailer(data, path)
    raw = parse_yaml(data, path)
    if not isinstance(raw, dict):
        raise InputError("schema error: an uplink file is a YAML mapping", path=path)
    if raw.get("schema") == APPROVAL_SCHEMA:
        raise InputError("this is an approval file, not an uplink", path=path)
    if "schema" in raw and raw["schema"] != UPLINK_SCHEMA:
        raise InputError(f"schema error: unknown schema {raw['schema']!r} "
                         f"(this software reads {UPLINK_SCHEMA})", path=path)
    model = _validate(raw, where=path)
    if verify:
        if model.digest != digest:
            raise TamperError("digest mismatch: file was edited", path=path)
        if _content_bytes(model) != content:
            raise InputError("not in canonical form (not written by epec-correct?); "
                             "its digest cannot be trusted as a command identity", path=path)
    return model


# --- approvals -------------------------------------------------------------------------------


class ApprovalDocument(BaseModel):
    """``<uplink>.approval.yaml``: who approved which exact uplink content, and when."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_by_name=True,
                              validate_by_alias=True, serialize_by_alias=True)

    schema_: Literal["epec-approval/1"] = Field(alias="schema")
    uplink: str
    uplink_digest: str = Field(pattern=r"^sha256:[0-9a-f]{64}$")
    vehicle: str
    sol: StrictInt = Field(ge=0)
    target_id: str
    reviewer: str = Field(min_length=1)
    approved_utc: str = Field(pattern=r"^\d{4}-\d{2}-\d{2}T\d{2}:\d{2}:\d{2}(\.\d+)?Z$")
    digest: str | None = Field(None, pattern=r"^sha256:[0-9a-f]{64}$")


def approval_path_for(uplink_path: str | Path) -> Path:
    """``<uplink>.approval.yaml``: the uplink's own path with ``.approval.yaml`` appended."""
    uplink_path = Path(uplink_path)
    return uplink_path.with_name(uplink_path.name + ".approval.yaml")


def approval_bytes(*, uplink_path: str | Path, uplink: UplinkDocument, reviewer: str,
                   approved_utc: str) -> bytes:
    """The approval file's bytes (same canonical emitter and digest trailer as an uplink)."""
    if uplink.digest is None:
        raise InputError("cannot approve an uplink without a digest")
    model = ApprovalDocument.model_validate({
        "schema": APPROVAL_SCHEMA, "uplink": Path(uplink_path).name,
        "uplink_digest": uplink.digest, "vehicle": uplink.vehicle, "sol": uplink.sol,
        "target_id": uplink.target_id, "reviewer": reviewer, "approved_utc": approved_utc})
    mapping = model.model_dump(mode="python", exclude={"digest"})
    return digested_bytes(mapping, what=f"reviewer name {reviewer!r}")


def write_approval(uplink_path: str | Path, uplink: UplinkDocument, reviewer: str,
                   approved_utc: str) -> Path:
    """Write ``<uplink>.approval.yaml`` atomically; return its path."""
    path = approval_path_for(uplink_path)
    atomic_write_bytes(path, approval_bytes(uplink_path=uplink_path, uplink=uplink,
                                            reviewer=reviewer, approved_utc=approved_utc))
    return path


def read_approval(path: str | Path) -> ApprovalDocument:
    """Read an approval file, checking its own digest (``TamperError`` on any edit)."""
    path = Path(path)
    data = _read_bytes(path)
    _content, digest = split_trailer(data, path, schema=APPROVAL_SCHEMA)
    raw = parse_yaml(data, path)
    if not isinstance(raw, dict):
        raise InputError("schema error: an approval file is a YAML mapping", path=path)
    try:
        model = ApprovalDocument.model_validate(raw)
    except ValidationError as exc:
        loc, msg = first_validation_problem(exc, top_level="document")
        raise InputError(f"schema error at {loc}: {msg}", path=path) from exc
    if model.digest != digest:
        raise TamperError("digest mismatch: file was edited", path=path)
    return model


# --- other digested files (approvals, calibrations): one emitter, one trailer ---------------


def digested_bytes(mapping: Mapping[str, Any], what: str = "content") -> bytes:
    """A plain mapping's canonical bytes (:func:`emit_yaml`, checked to read back exactly)
    followed by its ``digest: "sha256:<hex>"`` trailer line, as in uplink files."""
    text = emit_yaml(mapping)
    if yaml.safe_load(text) != mapping:
        raise InputError(f"{what} cannot be written losslessly as YAML")
    content = text.encode("utf-8")
    return content + f'digest: "{DIGEST_PREFIX}{hashlib.sha256(content).hexdigest()}"\n'.encode()


def read_digested(path: str | Path, schema: str, limit: int = MAX_FILE_BYTES
                  ) -> tuple[dict[str, Any], bytes, str]:
    """``(mapping, content_bytes, digest)`` of a digested ``schema`` file: the digest checked
    on the raw bytes before parsing (``TamperError`` on any edit), then safe YAML; raises
    ``InputError`` when it is not such a file."""
    path = Path(path)
    data = _read_bytes(path, limit, f"an {schema} file")
    content, digest = split_trailer(data, path, schema=schema)
    raw = parse_yaml(data, path)
    if not isinstance(raw, dict) or raw.get("schema") != schema:
        raise InputError(f"not an {schema} file", path=path)
    raw.pop("digest", None)
    return raw, content, digest
