"""numpy values -> plain Python numbers, at every boundary that serializes them (JSON
``summary.json``, the uplink YAML, the history's SQLite rows): one conversion, one rule."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def plain(value: Any, n: int | None = None, *, what: str = "value",
          nonfinite_none: bool = False, error: type[Exception] = ValueError) -> Any:
    """``None`` stays ``None``; a scalar becomes a ``float``, anything with a dimension a
    flat ``list`` of ``float``.

    ``n`` requires that many values (a vector; ``error`` names ``what`` otherwise, as it
    does for anything that is not numbers); ``nonfinite_none`` turns NaN and infinities
    into ``None`` (JSON has no NaN). A scalar always maps a non-finite value to ``None``."""
    if value is None:
        return None
    if n is None and np.ndim(value) == 0:
        number = float(value)
        return number if math.isfinite(number) else None
    try:
        out = [float(v) for v in np.asarray(value, dtype=float).reshape(-1)]
    except (TypeError, ValueError) as exc:
        raise error(f"{what} is not a vector of numbers") from exc
    if n is not None and len(out) != n:
        raise error(f"{what} has {len(out)} values, {n} expected")
    if nonfinite_none:
        return [v if math.isfinite(v) else None for v in out]
    return out


def plain_tree(value: Any) -> Any:
    """A nested document (dicts, lists, tuples, numpy arrays and scalars) as plain Python
    for YAML: arrays become (nested) lists, numpy scalars Python numbers, the rest as is."""
    if isinstance(value, dict):
        return {k: plain_tree(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain_tree(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain_tree(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value
