"""Reading the project's small YAML files (configuration, targets, lab sidecars, scenarios,
truth files) and turning a pydantic ``ValidationError`` into one line.

Every failure is one ``EpecError`` naming the file and the reason, never a traceback
(DESIGN.md): a folder, pipe or device is refused without being opened (reading a FIFO or
``/dev/zero`` would hang), then unreadable files, non-UTF-8 bytes and YAML syntax errors
(with the line). Only ``yaml.safe_load`` is used: a Python object tag never executes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from epec_ground.errors import EpecError, InputError


def yaml_error_tail(exc: yaml.YAMLError) -> str:
    """What follows "not valid YAML" in a message: ``" at line N: <problem>"``, or
    ``": <first line of the message>"`` when PyYAML gives no position."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    return f" at line {mark.line + 1}: {problem}" if mark is not None else f": {problem}"


def read_yaml_file(path: str | Path, *, what: str, error: type[EpecError] = InputError,
                   max_bytes: int | None = None) -> Any:
    """``yaml.safe_load`` of the regular UTF-8 file at ``path``.

    ``what`` names the file in messages ("targets file", "configuration"); ``error`` is the
    ``EpecError`` class raised; a file larger than ``max_bytes`` is refused unread."""
    path = Path(path)
    if path.exists() and not path.is_file():   # a folder, pipe or device: never opened
        raise error(f"{what} is not a regular file", path=path)
    try:
        if max_bytes is not None:
            size_bytes = path.stat().st_size
            if size_bytes > max_bytes:
                raise error(f"{what} is {size_bytes} bytes, more than {max_bytes}", path=path)
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"cannot read {what}: {exc.strerror or exc}", path=path) from exc
    except UnicodeDecodeError as exc:
        raise error(f"{what} is not UTF-8 text", path=path) from exc
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise error(f"{what} is not valid YAML{yaml_error_tail(exc)}", path=path) from exc


def first_validation_problem(exc: ValidationError, top_level: str = "(top level)"
                             ) -> tuple[str, str]:
    """Where (dotted key path, ``top_level`` for the document itself) and what the first
    error of a pydantic ``ValidationError`` is, without pydantic's "Value error, " prefix."""
    first = exc.errors()[0]
    where = ".".join(str(p) for p in first["loc"]) or top_level
    return where, first["msg"].removeprefix("Value error, ")
