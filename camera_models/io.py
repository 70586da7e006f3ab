"""Reading and writing camera models: PDS3 labels (the GEOMETRIC_CAMERA_MODEL group), JPL
text model files (.cahv / .cahvor / .cahvore), YAML and JSON, and plain mappings.

Every error is a :class:`CameraModelError` whose one-line message names the file (or the
input) and the reason.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ._base import CameraModel, CameraModelError
from .cahv import CAHV
from .cahvor import CAHVOR
from .cahvore import CAHVORE, linearity_from_mtype

MODEL_CLASSES: dict[str, type[CameraModel]] = {"CAHV": CAHV, "CAHVOR": CAHVOR, "CAHVORE": CAHVORE}

#: PDS MODEL_COMPONENT_ID and MODEL_COMPONENT_NAME of each model, in component order.
PDS_COMPONENTS: dict[str, tuple[tuple[str, str], ...]] = {
    "CAHV": (("C", "CENTER"), ("A", "AXIS"), ("H", "HORIZONTAL"), ("V", "VERTICAL")),
    "CAHVOR": (
        ("C", "CENTER"), ("A", "AXIS"), ("H", "HORIZONTAL"), ("V", "VERTICAL"),
        ("O", "OPTICAL"), ("R", "RADIAL"),
    ),
    "CAHVORE": (
        ("C", "CENTER"), ("A", "AXIS"), ("H", "HORIZONTAL"), ("V", "VERTICAL"),
        ("O", "OPTICAL"), ("R", "RADIAL"), ("E", "ENTRANCE"), ("T", "MTYPE"), ("P", "MPARM"),
    ),
}

TEXT_SUFFIXES = {".cahv": "CAHV", ".cahvor": "CAHVOR", ".cahvore": "CAHVORE"}
YAML_SUFFIXES = {".yaml", ".yml"}
JSON_SUFFIXES = {".json"}

#: Read at most this much of a file while looking for the end of a PDS3 label.
MAX_LABEL_BYTES = 1 << 20
_LABEL_PROBE_BYTES = 1 << 15


# ----------------------------------------------------------------------------------------
# mappings (to_dict form)


def _lower_keys(mapping: Mapping, where: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in mapping.items():
        if not isinstance(key, str):
            raise CameraModelError(f"{where}: key {key!r} is not a string")
        out[key.strip().lower()] = value
    return out


def model_from_mapping(mapping: Mapping, where: str = "camera model mapping") -> CameraModel:
    """A model from a mapping with the keys of ``to_dict()``.

    ``model_type`` (or ``kind``) is CAHV, CAHVOR or CAHVORE; the vectors ``c a h v`` (+ ``o
    r``, + ``e``) are 3 numbers each; CAHVORE needs ``linearity`` or cmod's ``mtype`` and
    ``mparm``. Keys are case-insensitive; other keys are ignored.
    """
    if not isinstance(mapping, Mapping):
        raise CameraModelError(f"{where}: expected a mapping, got {type(mapping).__name__}")
    keys = _lower_keys(mapping, where)
    kind_value = keys.get("model_type", keys.get("kind", keys.get("type")))
    if kind_value is None:
        raise CameraModelError(f"{where}: no model_type (CAHV, CAHVOR or CAHVORE)")
    kind = str(kind_value).strip().upper()
    cls = MODEL_CLASSES.get(kind)
    if cls is None:
        raise CameraModelError(f"{where}: model_type {kind_value!r} is not CAHV/CAHVOR/CAHVORE")
    fields: dict[str, Any] = {}
    for name in cls.VECTOR_NAMES:
        if name not in keys:
            raise CameraModelError(f"{where}: {kind} model has no vector {name!r}")
        fields[name] = keys[name]
    try:
        if cls is CAHVORE:
            if "linearity" in keys:
                fields["linearity"] = keys["linearity"]
            elif "mtype" in keys:
                fields["linearity"] = linearity_from_mtype(keys["mtype"], keys.get("mparm"))
            else:
                raise CameraModelError("CAHVORE model has no linearity (or mtype/mparm)")
        return cls(**fields)
    except CameraModelError as err:
        raise CameraModelError(f"{where}: {err}") from None


# ----------------------------------------------------------------------------------------
# PDS3 GEOMETRIC_CAMERA_MODEL groups


def _pds_value(value: Any) -> Any:
    """Strip pvl's units (Quantity) from a value or the items of a sequence."""
    if hasattr(value, "value") and hasattr(value, "units"):
        return value.value
    if isinstance(value, list | tuple):
        return [_pds_value(v) for v in value]
    return value


def model_from_pds_group(group: Mapping, where: str = "GEOMETRIC_CAMERA_MODEL") -> CameraModel:
    """A model from a PDS3 GEOMETRIC_CAMERA_MODEL group (a dict-like pvl group).

    Reads MODEL_TYPE and MODEL_COMPONENT_1..n; the components are taken in the order of
    MODEL_COMPONENT_ID when it is given (C, A, H, V, O, R, E, T, P), else in that standard
    order. For CAHVORE, T (MODEL_COMPONENT_8) is cmod's model type and P (_9) its parameter,
    mapped to ``linearity`` as cmod does.
    """
    if not isinstance(group, Mapping):
        raise CameraModelError(f"{where}: expected a mapping, got {type(group).__name__}")
    keys = {str(k).upper(): v for k, v in group.items()}
    if "MODEL_TYPE" not in keys:
        raise CameraModelError(f"{where}: no MODEL_TYPE")
    kind = str(_pds_value(keys["MODEL_TYPE"])).strip().upper()
    if kind not in PDS_COMPONENTS:
        raise CameraModelError(f"{where}: MODEL_TYPE {kind!r} is not CAHV, CAHVOR or CAHVORE")
    wanted = [cid for cid, _ in PDS_COMPONENTS[kind]]
    ids = _pds_value(keys.get("MODEL_COMPONENT_ID"))
    if isinstance(ids, list) and all(isinstance(i, str) for i in ids):
        ids = [i.strip().upper() for i in ids]
        missing = [cid for cid in wanted if cid not in ids]
        if missing:
            raise CameraModelError(f"{where}: MODEL_COMPONENT_ID {ids} lacks {missing}")
        index_of = {cid: ids.index(cid) + 1 for cid in wanted}
    else:
        index_of = {cid: i + 1 for i, cid in enumerate(wanted)}
    values: dict[str, Any] = {}
    for cid in wanted:
        key = f"MODEL_COMPONENT_{index_of[cid]}"
        if key not in keys:
            raise CameraModelError(f"{where}: {kind} needs {key} ({cid}), which is missing")
        values[cid] = _pds_value(keys[key])
    fields: dict[str, Any] = {}
    for cid in wanted:
        if cid in ("T", "P"):
            continue
        vec = values[cid]
        if not isinstance(vec, list) or len(vec) != 3:
            raise CameraModelError(
                f"{where}: MODEL_COMPONENT_{index_of[cid]} ({cid}) must be 3 numbers, got {vec!r}"
            )
        fields[cid.lower()] = vec
    try:
        if kind == "CAHVORE":
            mtype, mparm = values["T"], values["P"]
            if isinstance(mtype, list) and len(mtype) == 1:
                mtype = mtype[0]
            if isinstance(mparm, list) and len(mparm) == 1:
                mparm = mparm[0]
            fields["linearity"] = linearity_from_mtype(mtype, mparm)
        return MODEL_CLASSES[kind](**fields)
    except CameraModelError as err:
        raise CameraModelError(f"{where}: {err}") from None


def model_to_pds_group(model: CameraModel) -> dict[str, Any]:
    """The PDS3 GEOMETRIC_CAMERA_MODEL group of a model, as a plain dict.

    MODEL_TYPE, MODEL_COMPONENT_ID, MODEL_COMPONENT_NAME, MODEL_COMPONENT_1..n (vectors as
    tuples of floats; for CAHVORE, _8 and _9 are the floats MTYPE and MPARM) and
    REFERENCE_COORD_SYSTEM_NAME = ROVER_FRAME. :func:`model_from_pds_group` reads it back
    to an equal model.
    """
    components = PDS_COMPONENTS[model.kind]
    group: dict[str, Any] = {
        "MODEL_TYPE": model.kind,
        "MODEL_COMPONENT_ID": tuple(cid for cid, _ in components),
        "MODEL_COMPONENT_NAME": tuple(name for _, name in components),
    }
    for index, (cid, _) in enumerate(components, start=1):
        if cid == "T":
            group[f"MODEL_COMPONENT_{index}"] = float(model.model_type[0])  # type: ignore[attr-defined]
        elif cid == "P":
            group[f"MODEL_COMPONENT_{index}"] = float(model.model_type[1])  # type: ignore[attr-defined]
        else:
            group[f"MODEL_COMPONENT_{index}"] = tuple(float(x) for x in getattr(model, cid.lower()))
    group["REFERENCE_COORD_SYSTEM_NAME"] = "ROVER_FRAME"
    return group


_RECORD_BYTES = re.compile(rb"(?m)^\s*RECORD_BYTES\s*=\s*(\d+)")
_LABEL_RECORDS = re.compile(rb"(?m)^\s*LABEL_RECORDS\s*=\s*(\d+)")
_END_LINE = re.compile(rb"(?m)^END[ \t]*\r?$")
_CAMERA_GROUP = re.compile(
    r"(?ms)^[ \t]*GROUP[ \t]*=[ \t]*GEOMETRIC_CAMERA_MODEL[ \t]*\r?$"
    r".*?^[ \t]*END_GROUP[ \t]*=[ \t]*GEOMETRIC_CAMERA_MODEL[ \t]*\r?$"
)


def read_pds_label_text(path: str | Path) -> str:
    """The text of a PDS3 label: of an attached label only the label bytes are read (up to
    LABEL_RECORDS * RECORD_BYTES and the ``END`` line), never the image."""
    path = Path(path)
    try:
        with path.open("rb") as stream:
            head = stream.read(_LABEL_PROBE_BYTES)
            record_bytes = _RECORD_BYTES.search(head)
            label_records = _LABEL_RECORDS.search(head)
            if record_bytes and label_records:
                limit = int(record_bytes.group(1)) * int(label_records.group(1))
                if limit <= 0 or limit > MAX_LABEL_BYTES:
                    raise CameraModelError(
                        f"{path}: LABEL_RECORDS * RECORD_BYTES = {limit} is not a label size"
                    )
            else:
                limit = MAX_LABEL_BYTES
            if len(head) < limit:
                head += stream.read(limit - len(head))
            head = head[:limit]
    except OSError as err:
        raise CameraModelError(f"{path}: cannot read ({err.strerror or err})") from err
    end = _END_LINE.search(head)
    if end is None:
        raise CameraModelError(f"{path}: no END line in the first {len(head)} bytes of the label")
    return head[: end.end()].decode("latin-1")


def _load_pds3(path: Path) -> CameraModel:
    import pvl

    text = read_pds_label_text(path)
    snippet = _CAMERA_GROUP.search(text)
    try:
        if snippet is not None:
            label = pvl.loads(snippet.group(0) + "\nEND\n")
        else:
            label = pvl.loads(text)
    except Exception as err:  # pvl raises several parser error types
        raise CameraModelError(f"{path}: PDS3 label does not parse ({err})") from err
    group = label.get("GEOMETRIC_CAMERA_MODEL")
    if group is None:
        raise CameraModelError(f"{path}: no GEOMETRIC_CAMERA_MODEL group in the PDS3 label")
    return model_from_pds_group(group, where=f"{path}: GEOMETRIC_CAMERA_MODEL")


# ----------------------------------------------------------------------------------------
# JPL text model files

_TEXT_LINE = re.compile(r"^\s*([A-Za-z][A-Za-z ]*?)\s*=\s*(.*?)\s*$")
_MODEL_LINE = re.compile(r"^\s*(CAHVORE|CAHVOR|CAHV)\s*(\d+)?\s*(?:,\s*([^\s=]+))?", re.I)


def _parse_text(text: str, path: Path) -> CameraModel:
    """Parse a JPL text camera model ("C = x y z" lines; T/P or "Model = CAHVORE3,0.37"
    give the CAHVORE type). Covariance blocks and internal parameters are ignored."""
    entries: dict[str, tuple[int, str]] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        match = _TEXT_LINE.match(line)
        if match and match.group(1) not in entries:
            entries[match.group(1)] = (number, match.group(2))

    suffix_kind = TEXT_SUFFIXES.get(path.suffix.lower())
    model_kind = model_type = model_parm = None
    if "Model" in entries:
        parsed = _MODEL_LINE.match(entries["Model"][1])
        if parsed:
            model_kind = parsed.group(1).upper()
            model_type, model_parm = parsed.group(2), parsed.group(3)
    if "E" in entries:
        content_kind = "CAHVORE"
    elif "O" in entries or "R" in entries:
        content_kind = "CAHVOR"
    else:
        content_kind = "CAHV"
    kind = model_kind or suffix_kind or content_kind
    if suffix_kind and model_kind and suffix_kind != model_kind:
        raise CameraModelError(f"{path}: file suffix says {suffix_kind}, Model line {model_kind}")
    cls = MODEL_CLASSES[kind]

    def vector(name: str) -> list[float]:
        if name not in entries:
            raise CameraModelError(f"{path}: {kind} model has no '{name} =' line")
        number, rest = entries[name]
        try:
            values = [float(x) for x in rest.split()]
        except ValueError:
            raise CameraModelError(f"{path}:{number}: '{name} =' values are not numbers") from None
        if len(values) != 3:
            raise CameraModelError(
                f"{path}:{number}: '{name} =' needs 3 numbers, got {len(values)}"
            )
        return values

    fields: dict[str, Any] = {name: vector(name.upper()) for name in cls.VECTOR_NAMES}
    try:
        if cls is CAHVORE:
            mtype = entries["T"][1] if "T" in entries else model_type
            mparm = entries["P"][1] if "P" in entries else model_parm
            if mtype is None:
                raise CameraModelError("CAHVORE model type missing (no 'T =' line or Model line)")
            if mparm is None:
                mparm = 0.0
            fields["linearity"] = linearity_from_mtype(mtype, mparm)
        return cls(**fields)
    except CameraModelError as err:
        raise CameraModelError(f"{path}: {err}") from None


def model_to_text(model: CameraModel) -> str:
    """A JPL text model file (readable by :func:`load_model` and JPL's cmod readers of the
    C..E lines); numbers with round-trip precision."""

    def fmt(x: float) -> str:
        return repr(float(x))

    lines = []
    if isinstance(model, CAHVORE):
        mtype, mparm = model.model_type
        name = {1: "perspective", 2: "fisheye", 3: "general"}[mtype]
        lines += [f"Model = CAHVORE{mtype},{fmt(mparm)} = {name}", ""]
    for name in model.VECTOR_NAMES:
        lines.append(f"{name.upper()} = " + " ".join(fmt(x) for x in getattr(model, name)))
    if isinstance(model, CAHVORE):
        mtype, mparm = model.model_type
        lines += [f"T = {mtype}", f"P = {fmt(mparm)}"]
    hc, vc = model.image_center_px()
    hs, vs = model.focal_lengths_px()
    lines += ["", f"Hs    = {fmt(hs)}", f"Hc    = {fmt(hc)}", f"Vs    = {fmt(vs)}",
              f"Vc    = {fmt(vc)}"]
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------
# load / save


def _looks_like_pds3(path: Path) -> bool:
    try:
        with path.open("rb") as stream:
            head = stream.read(4096)
    except OSError:
        return False
    stripped = head.lstrip()
    return stripped.startswith((b"PDS_VERSION_ID", b"ODL_VERSION_ID", b"CCSD")) or (
        b"GEOMETRIC_CAMERA_MODEL" in head
    )


def _load_file(path: Path) -> CameraModel:
    if not path.is_file():
        raise CameraModelError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix in YAML_SUFFIXES or suffix in JSON_SUFFIXES:
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as err:
            raise CameraModelError(f"{path}: cannot read ({err})") from err
        try:
            if suffix in JSON_SUFFIXES:
                data = json.loads(text)
            else:
                import yaml

                data = yaml.safe_load(text)
        except Exception as err:  # json.JSONDecodeError, yaml.YAMLError and subclasses
            kind = "JSON" if suffix in JSON_SUFFIXES else "YAML"
            raise CameraModelError(f"{path}: not valid {kind} ({err})".replace("\n", " ")) from err
        if isinstance(data, Mapping) and "camera_model" in data and isinstance(
            data["camera_model"], Mapping
        ):
            data = data["camera_model"]
        return model_from_mapping(data, where=str(path))
    if suffix in TEXT_SUFFIXES:
        return _parse_text(_read_text(path), path)
    if _looks_like_pds3(path):
        return _load_pds3(path)
    text = _read_text(path)
    if re.search(r"(?m)^\s*C\s*=", text):
        return _parse_text(text, path)
    raise CameraModelError(
        f"{path}: not a camera model (expected a PDS3 label, a .cahv/.cahvor/.cahvore file, "
        "YAML or JSON)"
    )


def _read_text(path: Path) -> str:
    try:
        with path.open("rb") as stream:
            raw = stream.read(MAX_LABEL_BYTES + 1)
    except OSError as err:
        raise CameraModelError(f"{path}: cannot read ({err.strerror or err})") from err
    if len(raw) > MAX_LABEL_BYTES:
        raise CameraModelError(f"{path}: too large for a camera model text file")
    if b"\0" in raw:
        raise CameraModelError(f"{path}: binary file, not a camera model text file")
    return raw.decode("latin-1")


def load_model(source: Any) -> CameraModel:
    """Load a camera model from any of its usual forms.

    Parameters
    ----------
    source : path, mapping or model
        - a PDS3 product with an attached label, or a detached label (GEOMETRIC_CAMERA_MODEL
          group; only the label bytes are read);
        - a JPL text model file (``.cahv``, ``.cahvor``, ``.cahvore``);
        - a ``.yaml``/``.yml``/``.json`` file holding the ``to_dict()`` mapping (or
          ``{"camera_model": {...}}``);
        - a mapping with the keys of ``to_dict()``, or a PDS3 GEOMETRIC_CAMERA_MODEL group;
        - a model, returned as is.

    Returns
    -------
    CameraModel
        A :class:`CAHV`, :class:`CAHVOR` or :class:`CAHVORE`.

    Raises
    ------
    CameraModelError
        Naming the file (or input) and the reason.

    References
    ----------
    Bajracharya et al. 2007, §3.2-3.3: the hazcams' models, as each EDR's label carries
    them (GEOMETRIC_CAMERA_MODEL); Gennery 2006 for CAHVORE.

    Examples
    --------
    >>> from camera_models import load_model
    >>> m = load_model({"model_type": "CAHV", "c": [0, 0, 0], "a": [1, 0, 0],
    ...                 "h": [512, 1000, 0], "v": [512, 0, 1000]})
    >>> type(m).__name__, m.project([2.0, 0.1, -0.2])[0].round(3).tolist()
    ('CAHV', [562.0, 412.0])
    """
    if isinstance(source, CameraModel):
        return source
    if isinstance(source, Mapping):
        if any(str(k).upper() == "MODEL_COMPONENT_1" for k in source):
            return model_from_pds_group(source)
        return model_from_mapping(source)
    if isinstance(source, str | os.PathLike):
        return _load_file(Path(source))
    raise CameraModelError(
        f"load_model: cannot load a camera model from a {type(source).__name__}"
    )


def _atomic_write_text(path: Path, text: str) -> None:
    """Write through a temporary file in the same folder, then rename over ``path``."""
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as stream:
            stream.write(text)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        try:
            os.unlink(tmp_name)
        except OSError:
            pass
        raise


def save_model(model: CameraModel, path: str | os.PathLike) -> Path:
    """Write ``model`` to ``path``, the format chosen by the suffix: ``.yaml``/``.yml``,
    ``.json`` (the ``to_dict()`` mapping) or ``.cahv``/``.cahvor``/``.cahvore`` (JPL text;
    the suffix must match the model's kind). The write is atomic. Returns the path."""
    if not isinstance(model, CameraModel):
        raise CameraModelError(f"save_model: expected a camera model, got {type(model).__name__}")
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in YAML_SUFFIXES:
        import yaml

        text = yaml.safe_dump(model.to_dict(), sort_keys=False, default_flow_style=None)
    elif suffix in JSON_SUFFIXES:
        text = json.dumps(model.to_dict(), indent=2) + "\n"
    elif suffix in TEXT_SUFFIXES:
        if TEXT_SUFFIXES[suffix] != model.kind:
            raise CameraModelError(f"{path}: suffix {suffix} does not fit a {model.kind} model")
        text = model_to_text(model)
    else:
        raise CameraModelError(
            f"{path}: unknown suffix {suffix!r} (use .yaml, .json, .cahv, .cahvor or .cahvore)"
        )
    if not path.parent.is_dir():
        raise CameraModelError(f"{path}: folder {path.parent} does not exist")
    try:
        _atomic_write_text(path, text)
    except OSError as err:
        raise CameraModelError(f"{path}: cannot write ({err.strerror or err})") from err
    return path

