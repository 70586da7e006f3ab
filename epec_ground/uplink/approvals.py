"""Approval files (SPEC §5): ``<uplink>.approval.yaml``, who approved which exact uplink
content and when, in the digested-file format of ``uplink/digest.py``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictInt, ValidationError

from epec_ground.base.errors import InputError, TamperError
from epec_ground.base.fileio import atomic_write_bytes
from epec_ground.base.yamlio import first_validation_problem, parse_yaml
from epec_ground.uplink.digest import digested_bytes, read_bytes, split_trailer

if TYPE_CHECKING:
    from epec_ground.uplink.schema import UplinkDocument

APPROVAL_SCHEMA = "epec-approval/1"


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
    data = read_bytes(path)
    _content, digest = split_trailer(data, path, schema=APPROVAL_SCHEMA)
    raw = parse_yaml(data, path, tags_are_schema_errors=True)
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


def approves(path: str | Path, digest: str) -> bool:
    """Whether ``path`` is an approval export of the command ``digest`` (its own digest
    checked, ``read_approval``): False for a missing file or one approving another command.
    An unreadable or edited file raises (``EpecError``, ``OSError``): who removes a void
    approval's export (a rerun's superseded commands, ``epec-history revoke``) asks this
    first, so that no other file is ever deleted."""
    path = Path(path)
    return path.is_file() and read_approval(path).uplink_digest == digest


__all__ = ["APPROVAL_SCHEMA", "ApprovalDocument", "approval_bytes", "approval_path_for",
           "approves", "read_approval", "write_approval"]
