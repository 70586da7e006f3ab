"""Reading the project's small YAML files (configuration, targets, lab sidecars, scenarios,
truth files) and turning a pydantic ``ValidationError`` into one line.

Every failure is one ``EpecError`` naming the file and the reason, never a traceback
(DESIGN.md): a folder, pipe, device or kernel file is refused without being opened (reading
a FIFO, ``/dev/zero`` or ``/proc/kmsg`` would hang; ``fileio.read_bounded``), then unreadable
files, non-UTF-8 bytes and YAML syntax errors
(with the line). Only ``yaml.safe_load`` is used: a Python object tag never executes.
"""

from __future__ import annotations

import difflib
import typing
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from epec_ground.base.errors import EpecError, InputError
from epec_ground.base.fileio import read_bounded

#: A YAML input larger than this is refused unread when its reader names no smaller bound.
MAX_YAML_BYTES = 16 * 1024 * 1024

#: PyYAML's libyaml parser when the installed PyYAML has it (about nine times faster on an
#: uplink), else its pure-Python one; either way with the safe constructor: plain values
#: only, a tag never executes (what ``yaml.safe_load`` does).
_SAFE_BASE = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class DuplicateKeyError(yaml.constructor.ConstructorError):
    """A mapping names the same key twice (YAML forbids it; PyYAML keeps the last)."""


class UniqueKeySafeLoader(_SAFE_BASE):
    """The safe loader that refuses a key given twice in one mapping: a configuration with
    ``checks:`` twice would otherwise run silently under the second."""

    def flatten_mapping(self, node):
        self._refuse_duplicates(node)       # before a merge rewrites the node's pairs
        super().flatten_mapping(node)

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            self._refuse_duplicates(node)
        return super().construct_mapping(node, deep=deep)

    def _refuse_duplicates(self, node) -> None:
        """``DuplicateKeyError`` when ``node`` (as written, once per node: a merge into
        another mapping flattens it in place) gives a plain key twice."""
        checked = self.__dict__.setdefault("_checked_nodes", set())
        if id(node) in checked:
            return
        checked.add(id(node))
        first: dict = {}
        for key_node, _value in node.value:
            if not isinstance(key_node, yaml.ScalarNode) or \
                    key_node.tag == "tag:yaml.org,2002:merge":
                continue                        # a merge's keys may be overridden here
            earlier = first.setdefault((key_node.tag, key_node.value), key_node)
            if earlier is not key_node:
                raise DuplicateKeyError(
                    "while constructing a mapping", node.start_mark,
                    f"found duplicate key {key_node.value!r} (first at line "
                    f"{earlier.start_mark.line + 1})", key_node.start_mark)


#: The loader of every YAML parse (:func:`load_yaml`).
SAFE_LOADER = UniqueKeySafeLoader


def load_yaml(text: str) -> Any:
    """``yaml.safe_load`` through :data:`SAFE_LOADER` (a key given twice in one mapping
    refused): the one YAML parse of the tool (readers and the uplink digest's round-trip
    check use the same one)."""
    return yaml.load(text, Loader=SAFE_LOADER)


def yaml_error_tail(exc: yaml.YAMLError) -> str:
    """What follows "not valid YAML" in a message: ``" at line N: <problem>"``, or
    ``": <first line of the message>"`` when PyYAML gives no position."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    return f" at line {mark.line + 1}: {problem}" if mark is not None else f": {problem}"


def parse_yaml(data: bytes, path: str | Path | None, *, what: str | None = None,
               error: type[EpecError] = InputError, tags_are_schema_errors: bool = False
               ) -> Any:
    """``yaml.safe_load`` of the UTF-8 bytes ``data`` read from ``path``: the one YAML reader.

    Every failure is one ``error`` naming the file: ``"<what> is not UTF-8 text (byte N)"``,
    ``"<what> is not valid YAML at line N: <problem>"`` (without ``what``: the same, from
    "not"). A Python object tag never executes; with ``tags_are_schema_errors`` (the
    digested files of ``epec_ground.uplink``, whose content is plain values only) it is
    named ``"schema error: YAML tag refused (...)"`` instead of a syntax error."""
    subject = "" if what is None else f"{what} is "
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{subject}not UTF-8 text (byte {exc.start})", path=path) from exc
    try:
        return load_yaml(text)
    except DuplicateKeyError as exc:
        raise error(f"{subject}not valid YAML{yaml_error_tail(exc)}", path=path) from exc
    except yaml.constructor.ConstructorError as exc:
        if not tags_are_schema_errors:
            raise error(f"{subject}not valid YAML{yaml_error_tail(exc)}", path=path) from exc
        tag = getattr(exc, "problem", "") or ""
        raise error(f"schema error: YAML tag refused ({tag.strip()}); "
                    "only plain YAML values are accepted", path=path) from exc
    except yaml.YAMLError as exc:
        raise error(f"{subject}not valid YAML{yaml_error_tail(exc)}", path=path) from exc


def read_yaml_file(path: str | Path, *, what: str, error: type[EpecError] = InputError,
                   max_bytes: int | None = None) -> Any:
    """:func:`parse_yaml` of the regular file at ``path``.

    ``what`` names the file in messages ("targets file", "configuration"); ``error`` is the
    ``EpecError`` class raised; a file larger than ``max_bytes`` is refused unread."""
    path = Path(path)
    data = read_bounded(path, what=what, error=error,
                        max_bytes=MAX_YAML_BYTES if max_bytes is None else max_bytes)
    return parse_yaml(data, path, what=what, error=error)


def first_validation_problem(exc: ValidationError, top_level: str = "(top level)",
                             model: type[BaseModel] | None = None) -> tuple[str, str]:
    """Where (dotted key path, ``top_level`` for the document itself) and what the first
    error of a pydantic ``ValidationError`` is, without pydantic's "Value error, " prefix.

    An unknown key (a typo: ``max_ray_gap`` for ``max_ray_gap_m``) comes first and reads
    "unknown key", with the nearest key of ``model`` at that place when there is a close
    one."""
    errors = exc.errors()
    # A misspelt key is also a missing one: name the misspelling, it is what to fix.
    first = next((e for e in errors if e["type"] == "extra_forbidden"), errors[0])
    return _problem(first, top_level, model)


def validation_problems(exc: ValidationError, top_level: str = "(top level)",
                        model: type[BaseModel] | None = None) -> list[tuple[str, str]]:
    """Every error of a pydantic ``ValidationError`` as (where, what), the unknown keys
    first (see :func:`first_validation_problem`), each place once."""
    errors = sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")
    out: list[tuple[str, str]] = []
    for error in errors:
        problem = _problem(error, top_level, model)
        if problem not in out:
            out.append(problem)
    return out


def _problem(error: dict, top_level: str, model: type[BaseModel] | None) -> tuple[str, str]:
    where = ".".join(str(p) for p in error["loc"]) or top_level
    if error["type"] != "extra_forbidden":
        return where, error["msg"].removeprefix("Value error, ")
    message = "unknown key"
    known = _keys_at(model, error["loc"][:-1]) if model is not None else []
    close = difflib.get_close_matches(str(error["loc"][-1]), known, n=1, cutoff=0.6)
    return where, message + (f" (did you mean {close[0]!r}?)" if close else "")


def _keys_at(model: type[BaseModel], loc: tuple) -> list[str]:
    """The keys a document of ``model`` accepts at the mapping reached through ``loc``
    (list indices are stepped over); empty when ``loc`` leaves the nested models."""
    for part in loc:
        if isinstance(part, int):
            continue
        field = model.model_fields.get(str(part)) or next(
            (f for f in model.model_fields.values() if f.alias == part), None)
        nested = _model_in(field.annotation) if field is not None else None
        if nested is None:
            return []
        model = nested
    return [f.alias or name for name, f in model.model_fields.items()]


def _model_in(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model an annotation holds (itself, or inside list/tuple/Optional)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        found = _model_in(arg)
        if found is not None:
            return found
    return None


M = typing.TypeVar("M", bound=BaseModel)


def validate_model(model: type[M], data: Any, *, what: str, path: str | Path,
                   top_level: str = "(top level)", error: type[EpecError] = InputError,
                   every: bool = False) -> M:
    """``model.model_validate(data)``, or one ``error`` line naming the file and the first
    problem: ``<path>: invalid <what> at <where>: <reason>``; with ``every``, all of them
    at once (``... at <where>: <reason>; at <where>: <reason>``), so a file is fixed in
    one edit."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        found = validation_problems(exc, top_level=top_level, model=model)
        if every and len(found) > 1:
            raise error(f"invalid {what}: {len(found)} problems: "
                        + "; ".join(f"at {where}: {msg}" for where, msg in found),
                        path=path) from exc
        where, msg = first_validation_problem(exc, top_level=top_level, model=model)
        raise error(f"invalid {what} at {where}: {msg}", path=path) from exc
