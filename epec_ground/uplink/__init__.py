"""Uplink command files (SPEC §4) and the files digested like them.

A map of the package:

``schema.py``
    The uplink schema: ``UplinkDocument`` (pydantic), ``build_uplink``, the canonical
    mapping in SPEC §4 key order, ``write_uplink`` (atomic), ``read_uplink`` (strict: the
    digest first, then the canonical form), ``verify_digest``, ``uplink_filename``.
``digest.py``
    The digested-file format shared by uplinks, approvals and calibrations
    (``calibration.file_format``): the deterministic YAML emitter (``emit_yaml``,
    ``format_float``), the ``digest: "sha256:<hex>"`` trailer (``digested_bytes``,
    ``split_trailer``, ``read_digested``).
``approvals.py``
    ``<uplink>.approval.yaml``: ``ApprovalDocument``, ``write_approval``, ``read_approval``.

Every name is importable from ``epec_ground.uplink`` (SPEC §2: ``read_uplink``,
``write_uplink``).
"""

from epec_ground.uplink.approvals import (
    APPROVAL_SCHEMA,
    ApprovalDocument,
    approval_bytes,
    approval_path_for,
    approves,
    read_approval,
    write_approval,
)
from epec_ground.uplink.digest import (
    DIGEST_PREFIX,
    MAX_FILE_BYTES,
    digested_bytes,
    emit_yaml,
    format_float,
    read_digested,
    split_trailer,
)
from epec_ground.uplink.schema import (
    UNIT_TOLERANCE,
    UPLINK_SCHEMA,
    CommandValues,
    CorrectionValues,
    InputDigest,
    Provenance,
    ProvenanceValues,
    Recorrection,
    UplinkCalibration,
    UplinkCheck,
    UplinkCommand,
    UplinkCorrection,
    UplinkDocument,
    UplinkTerms,
    UplinkUncertainty,
    build_uplink,
    canonical_bytes,
    compute_digest,
    encode_uplink,
    login_name,
    read_uplink,
    uplink_bytes,
    uplink_filename,
    verify_digest,
    write_uplink,
)

__all__ = ["APPROVAL_SCHEMA", "DIGEST_PREFIX", "MAX_FILE_BYTES", "UNIT_TOLERANCE",
           "UPLINK_SCHEMA", "ApprovalDocument", "InputDigest", "Provenance", "Recorrection",
           "UplinkCalibration", "UplinkCheck", "UplinkCommand", "UplinkCorrection",
           "UplinkDocument", "UplinkTerms", "UplinkUncertainty", "approval_bytes",
           "approval_path_for", "approves", "build_uplink", "CommandValues",
           "CorrectionValues", "ProvenanceValues", "canonical_bytes", "compute_digest",
           "digested_bytes", "emit_yaml", "encode_uplink", "format_float", "login_name",
           "read_approval", "read_digested", "read_uplink", "split_trailer", "uplink_bytes",
           "uplink_filename", "verify_digest", "write_approval", "write_uplink"]
