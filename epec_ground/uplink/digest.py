"""The digested-file format of uplinks, approvals and calibrations (SPEC §4, §5, §8).

Canonical form and digest
-------------------------
The writer is a small deterministic YAML emitter, not ``yaml.dump``: keys in the order given
(SPEC §4's for an uplink), vectors as flow lists, every float written with ``repr`` (the
shortest text that reads back as the same IEEE double; ``.0`` is added to an exponent form
such as ``1e-05`` because YAML 1.1 needs the dot), strings plain when YAML reads them back
unchanged and JSON-quoted otherwise, LF newlines, UTF-8. The file is those bytes followed by
exactly one trailer line::

    digest: "sha256:<64 lowercase hex>"

and the digest is the SHA-256 of every byte of the file before the trailer. It is checked
on the raw bytes *before* anything is parsed (:func:`split_trailer`), so an edit anywhere
above the trailer (a value, a space, a comment, a newline) changes the hash, and an edit in
the trailer either changes the hex or breaks the trailer's fixed pattern: both raise
:class:`~epec_ground.base.errors.TamperError` naming the file. Reading uses
``yamlio.parse_yaml`` (``yaml.safe_load``; a tag is a schema error).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from epec_ground.base.errors import InputError, TamperError
from epec_ground.base.fileio import read_bounded
from epec_ground.base.yamlio import load_yaml, parse_yaml

DIGEST_PREFIX = "sha256:"
MAX_FILE_BYTES = 1 << 20

_TRAILER_RE = re.compile(rb'digest: "sha256:([0-9a-f]{64})"\n\Z')
_PLAIN_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-/]*\Z")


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
            if load_yaml(value) == value:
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


def lossless_yaml_bytes(mapping: Mapping[str, Any], problem: str) -> bytes:
    """:func:`emit_yaml` of ``mapping`` as UTF-8, checked to read back exactly the values it
    wrote (``InputError`` saying ``problem`` when it does not)."""
    text = emit_yaml(mapping)
    try:
        same = load_yaml(text) == mapping
    except yaml.YAMLError:
        same = False
    if not same:
        raise InputError(problem)
    return text.encode("utf-8")


def trailer_line(content: bytes) -> tuple[bytes, str]:
    """The ``digest: "sha256:<hex>"`` line of ``content`` and that digest."""
    digest = DIGEST_PREFIX + hashlib.sha256(content).hexdigest()
    return f'digest: "{digest}"\n'.encode("ascii"), digest


def read_bytes(path: Path, limit: int = MAX_FILE_BYTES, what: str = "an uplink file") -> bytes:
    """The file's bytes through ``fileio.read_bounded`` (a pipe, device or kernel file is
    refused unopened)."""
    return read_bounded(path, max_bytes=limit, too_large=f"too large for {what} ({{size}} bytes)")


def split_trailer(data: bytes, path: str | Path | None, schema: str) -> tuple[bytes, str]:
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
    if trailer_line(content)[1] != recorded:
        raise TamperError("digest mismatch: file was edited", path=path)
    return content, recorded


def digested_bytes(mapping: Mapping[str, Any], what: str = "content") -> bytes:
    """A plain mapping's canonical bytes (:func:`emit_yaml`, checked to read back exactly)
    followed by its ``digest: "sha256:<hex>"`` trailer line, as in uplink files."""
    content = lossless_yaml_bytes(mapping, f"{what} cannot be written losslessly as YAML")
    return content + trailer_line(content)[0]


def read_digested(path: str | Path, schema: str, limit: int = MAX_FILE_BYTES
                  ) -> tuple[dict[str, Any], bytes, str]:
    """``(mapping, content_bytes, digest)`` of a digested ``schema`` file: the digest checked
    on the raw bytes before parsing (``TamperError`` on any edit), then safe YAML; raises
    ``InputError`` when it is not such a file."""
    path = Path(path)
    data = read_bytes(path, limit, f"an {schema} file")
    content, digest = split_trailer(data, path, schema=schema)
    raw = parse_yaml(data, path, tags_are_schema_errors=True)
    if not isinstance(raw, dict) or raw.get("schema") != schema:
        raise InputError(f"not an {schema} file", path=path)
    raw.pop("digest", None)
    return raw, content, digest


__all__ = ["DIGEST_PREFIX", "MAX_FILE_BYTES", "digested_bytes", "emit_yaml", "format_float",
           "lossless_yaml_bytes", "read_bytes", "read_digested",
           "split_trailer", "trailer_line"]
