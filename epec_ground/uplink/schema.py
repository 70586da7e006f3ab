"""The uplink schema (SPEC §4): the document, its canonical form, atomic write, strict read.

One file holds one arm command for one target. A person reviews it (``epec-review``) and
approves it before it goes out, so the file must say exactly what will be uplinked and any
change to it after ``epec-correct`` wrote it must be caught.

The file is the canonical bytes of the document (``uplink/digest.py``: the deterministic
emitter, keys in the SPEC §4 order) followed by its digest trailer line. Two rules together
make every single-byte edit detectable and named as tampering:

1. The digest is checked on the raw bytes *before* anything is parsed
   (``digest.split_trailer``): any edit raises :class:`~epec_ground.base.errors.TamperError`
   naming the file.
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

import math
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, NamedTuple

import numpy as np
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

from epec_ground.base.errors import InputError, TamperError
from epec_ground.base.fileio import atomic_write_bytes
from epec_ground.base.identity import identity_name
from epec_ground.base.yamlio import first_validation_problem, parse_yaml
from epec_ground.uplink.approvals import APPROVAL_SCHEMA
from epec_ground.uplink.digest import (
    lossless_yaml_bytes,
    read_bytes,
    split_trailer,
    trailer_line,
)

UPLINK_SCHEMA = "epec-uplink/1"
UNIT_TOLERANCE = 1e-6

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


# --- canonical mapping ---------------------------------------------------------------------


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


def _content_bytes(model: UplinkDocument) -> bytes:
    # The emitter checks itself: YAML must read back exactly the values it wrote.
    return lossless_yaml_bytes(_canonical_mapping(model, with_digest=False),
                               "uplink content cannot be written losslessly as YAML "
                               "(a string with characters YAML does not allow?)")


# --- public API ------------------------------------------------------------------------------


class CommandValues(NamedTuple):
    """The ``command`` section's values: joints, tool position and approach (rover frame)
    and the gravity (unit vector) the joints were solved with sag under, if any."""

    joints_rad: Sequence[float]
    position_m: Sequence[float]
    approach: Sequence[float]
    gravity: Sequence[float] | None = None


class CorrectionValues(NamedTuple):
    """The ``correction`` section's values: the vector, its source, the observations it
    was measured from and, for a re-correction, its ``recorrection`` label."""

    correction_m: Sequence[float]
    source: str
    observations: Iterable[str]
    recorrection: Mapping[str, Any] | None = None


class ProvenanceValues(NamedTuple):
    """The ``provenance`` section's values: software version, configuration digest and the
    ``{"path", "sha256"}`` inputs."""

    software_version: str
    config_sha256: str
    inputs: Iterable[Mapping[str, str]]


def build_uplink(*, vehicle: str, sol: int, target_id: str, tool: str,
                 command: CommandValues, designated_position_m: Sequence[float],
                 correction: CorrectionValues, checks: Iterable[Any],
                 provenance: ProvenanceValues, prepared_by: str | None = None,
                 calibration: Mapping[str, str] | None = None,
                 uncertainty: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The SPEC §4 document without ``digest``, validated and in canonical key order.

    ``command``, ``correction``, ``provenance``: the values of those sections
    (:class:`CommandValues`: ``gravity`` is given when the joints were solved with gravity
    sag, so that review re-derives the same pose; :class:`CorrectionValues`:
    ``recorrection`` (``of_sol``, ``of_uplink_digest``, ``final_error_m``) labels a
    re-correction of an executed command; :class:`ProvenanceValues`). ``checks`` are
    ``epec_ground.checks.Check`` objects or their dicts; ``prepared_by`` (default: the
    login name) is who prepared the command; ``calibration`` (``id``, ``path``,
    ``sha256``) names the calibration file used; ``uncertainty`` the SPEC §4 block
    (``PlacementUncertainty.to_dict()``).
    Raises ``InputError`` when a value does not fit the schema."""
    doc = {
        "schema": UPLINK_SCHEMA,
        "vehicle": vehicle,
        "sol": int(sol),
        "target_id": target_id,
        "tool": tool,
        "command": {"joints_rad": command.joints_rad, "position_m": command.position_m,
                    "approach": command.approach, "gravity": command.gravity},
        "designated_position_m": designated_position_m,
        "correction": {"correction_m": correction.correction_m, "source": correction.source,
                       "observations": list(correction.observations),
                       "recorrection": correction.recorrection},
        "uncertainty": uncertainty,
        "calibration": None if calibration is None else dict(calibration),
        "checks": list(checks),
        "provenance": {"software_version": provenance.software_version,
                       "config_sha256": provenance.config_sha256,
                       "inputs": list(provenance.inputs)},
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
    return trailer_line(canonical_bytes(doc))[1]


def encode_uplink(doc: Mapping[str, Any] | UplinkDocument) -> tuple[bytes, str]:
    """The whole file (canonical content, then the digest trailer line) and its digest,
    from one validation and one hash."""
    content = canonical_bytes(doc)
    line, digest = trailer_line(content)
    return content + line, digest


def uplink_bytes(doc: Mapping[str, Any] | UplinkDocument) -> bytes:
    """The whole file: canonical content, then the digest trailer line."""
    return encode_uplink(doc)[0]


def write_uplink(path: str | Path, doc: Mapping[str, Any] | UplinkDocument) -> Path:
    """Write ``doc`` with its digest, atomically; identical inputs give identical bytes.

    Parameters
    ----------
    path : str or path
        The file to write (``uplink_filename`` gives SPEC §4's name).
    doc : mapping or UplinkDocument
        The SPEC §4 document (``build_uplink``); a ``digest`` already in it is ignored
        (it is always recomputed).

    Returns
    -------
    Path
        ``path``, written whole or not at all.

    References
    ----------
    Bajracharya et al. 2007, §3.4: the corrected command a person reviews before uplink.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> from epec_ground.uplink import (CommandValues, CorrectionValues, ProvenanceValues,
    ...                                 build_uplink, read_uplink, write_uplink)
    >>> doc = build_uplink(
    ...     vehicle="MER1", sol=698, target_id="T1", tool="MB",
    ...     command=CommandValues([0.1, -1.2, 2.5, 0.0, -3.0], [0.95, -0.02, 0.18], [0, 0, 1]),
    ...     designated_position_m=[0.948, -0.0213, 0.1795],
    ...     correction=CorrectionValues([0.002, 0.0013, 0.0005], "fresh", ["L0", "R0"]),
    ...     checks=[], provenance=ProvenanceValues("0.1.0", "ab" * 32, []),
    ...     prepared_by="alice")
    >>> path = write_uplink(pathlib.Path(tempfile.mkdtemp()) / "MER1_sol0698_T1.yaml", doc)
    >>> read_uplink(path).command.joints_rad
    (0.1, -1.2, 2.5, 0.0, -3.0)
    """
    path = Path(path)
    atomic_write_bytes(path, uplink_bytes(doc))
    return path


def uplink_filename(vehicle: str, sol: int, target_id: str) -> str:
    """``MER1_sol0698_T1.yaml``. Raises ``InputError`` for names unsafe in a file name."""
    for what, part in (("vehicle", vehicle), ("target id", target_id)):
        if not _FILENAME_PART_RE.match(str(part)):
            raise InputError(f"{what} {part!r} cannot be used in a file name")
    return f"{vehicle}_sol{int(sol):04d}_{target_id}.yaml"


def verify_digest(path: str | Path) -> str:
    """Check the digest of the file at ``path`` against its bytes; return the digest."""
    path = Path(path)
    _content, digest = split_trailer(read_bytes(path), path, UPLINK_SCHEMA)
    return digest


def read_uplink(path: str | Path, verify: bool = True) -> UplinkDocument:
    """Read and validate an uplink file.

    Parameters
    ----------
    path : str or path
        An ``epec-uplink/1`` file.
    verify : bool
        Check the digest on the raw bytes first and require the canonical form (default).

    Returns
    -------
    UplinkDocument
        ``doc.to_dict()``, ``doc.command.joints_rad`` and the other SPEC §4 fields.

    Raises
    ------
    TamperError
        Naming the file, on any edited byte.
    InputError
        For unreadable files, YAML errors, refused tags and schema errors.

    References
    ----------
    Bajracharya et al. 2007, §3.4: the command as reviewed is the command uplinked.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> from epec_ground.uplink import (CommandValues, CorrectionValues, ProvenanceValues,
    ...                                 build_uplink, read_uplink, write_uplink)
    >>> doc = build_uplink(
    ...     vehicle="MER1", sol=698, target_id="T1", tool="MB",
    ...     command=CommandValues([0.1, -1.2, 2.5, 0.0, -3.0], [0.95, -0.02, 0.18], [0, 0, 1]),
    ...     designated_position_m=[0.948, -0.0213, 0.1795],
    ...     correction=CorrectionValues([0.002, 0.0013, 0.0005], "fresh", ["L0", "R0"]),
    ...     checks=[], provenance=ProvenanceValues("0.1.0", "ab" * 32, []),
    ...     prepared_by="alice")
    >>> path = write_uplink(pathlib.Path(tempfile.mkdtemp()) / "MER1_sol0698_T1.yaml", doc)
    >>> read_uplink(path).command.joints_rad
    (0.1, -1.2, 2.5, 0.0, -3.0)
    >>> path.write_bytes(path.read_bytes().replace(b"0.95", b"0.96")) > 0
    True
    >>> read_uplink(path)
    Traceback (most recent call last):
    ...
    epec_ground.base.errors.TamperError: ...: digest mismatch: file was edited
    """
    path = Path(path)
    data = read_bytes(path)
    if verify:
        content, digest = split_trailer(data, path, UPLINK_SCHEMA)
    raw = parse_yaml(data, path, tags_are_schema_errors=True)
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


__all__ = ["InputDigest", "Provenance", "Recorrection", "UNIT_TOLERANCE", "UPLINK_SCHEMA",
           "UplinkCalibration", "UplinkCheck", "UplinkCommand", "UplinkCorrection",
           "UplinkDocument", "UplinkTerms", "UplinkUncertainty", "build_uplink",
           "canonical_bytes", "compute_digest", "encode_uplink", "login_name", "read_uplink",
           "uplink_bytes", "uplink_filename", "verify_digest", "write_uplink"]
