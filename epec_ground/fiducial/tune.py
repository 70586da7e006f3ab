"""Threshold tuning for the detection metrics (paper §3.2, Table I; ``epec-tune``).

From a set of detections labelled correct or incorrect, an exhaustive search over the
thresholds of every metric present (each may also be switched off) finds the combination
that keeps the most correct detections while letting through fewer than 1 % of the
incorrect ones. Ties go to fewer false positives, then to fewer metrics in use (the paper
found ray gap and contrast alone best); a threshold in use is then placed in the middle of
the interval of values that count the same (the widest margin to both classes).

The search is exhaustive over a candidate grid per metric: the midpoints between
consecutive distinct observed values (all of them when there are few, evenly spaced
quantiles of them otherwise) plus "off". Every combination is counted at once: the metrics
are split into two groups, the pass/fail tables of each group are multiplied out, and one
matrix product gives the true- and false-positive counts of all combinations.

A sample with no value for a metric (NaN: e.g. no ray gap for a single image) passes that
metric's threshold.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from epec_ground.base.errors import InputError
from epec_ground.base.fileio import read_bounded
from epec_ground.base.yamlio import MAX_YAML_BYTES, load_yaml
from epec_ground.config import EpecConfig
from epec_ground.fiducial.metrics import aspect_error

#: metric name -> (direction, config section, config field). "min": value >= threshold.
METRICS: dict[str, tuple[str, str, str]] = {
    "score": ("min", "detector", "min_score"),
    "contrast": ("min", "detector", "min_contrast"),
    "aspect_error": ("max", "detector", "max_aspect_error"),
    "peak_curvature": ("min", "detector", "min_peak_curvature"),
    "ray_gap_m": ("max", "checks", "max_ray_gap_m"),
}
_TRUE = {"1", "true", "yes", "correct", "y", "t"}
_FALSE = {"0", "false", "no", "incorrect", "n", "f"}


@dataclass(frozen=True)
class LabelledSet:
    """Detections with their labels: ``correct`` (N,) bool, ``metrics`` name -> (N,) float."""

    correct: np.ndarray
    metrics: dict[str, np.ndarray]

    def __post_init__(self) -> None:
        for name, values in self.metrics.items():
            if name not in METRICS:
                raise InputError(f"unknown metric {name!r}; known: {', '.join(METRICS)}")
            if np.shape(values) != np.shape(self.correct):
                raise InputError(f"metric {name!r} has {np.size(values)} values for "
                                 f"{np.size(self.correct)} labels")

    @property
    def positives(self) -> int:
        return int(np.count_nonzero(self.correct))

    @property
    def negatives(self) -> int:
        return int(self.correct.size - self.positives)


@dataclass(frozen=True)
class TuneResult:
    """The chosen thresholds (None: metric off) and their counts on the labelled set."""

    thresholds: dict[str, float | None]
    true_positives: int
    false_positives: int
    positives: int
    negatives: int

    @property
    def detection_rate(self) -> float:
        return self.true_positives / self.positives if self.positives else float("nan")

    @property
    def false_positive_rate(self) -> float:
        return self.false_positives / self.negatives if self.negatives else 0.0


def passes(labelled: LabelledSet, thresholds: dict[str, float | None]) -> np.ndarray:
    """Which samples pass every threshold that is set: (N,) bool."""
    ok = np.ones(labelled.correct.shape, dtype=bool)
    for name, threshold in thresholds.items():
        if threshold is None or name not in labelled.metrics:
            continue
        values = labelled.metrics[name]
        direction = METRICS[name][0]
        with np.errstate(invalid="ignore"):
            good = values >= threshold if direction == "min" else values <= threshold
        ok &= good | np.isnan(values)
    return ok


def _candidates(values: np.ndarray, direction: str, most: int) -> np.ndarray:
    """Candidate thresholds, loosest ("off") first, then from loose to tight."""
    distinct = np.unique(values[np.isfinite(values)])
    mids = 0.5 * (distinct[1:] + distinct[:-1])
    if direction == "min":
        mids = np.concatenate([[distinct[0] - 1e-9] if distinct.size else [], mids,
                               [distinct[-1] + 1e-9] if distinct.size else []])
    else:
        mids = np.concatenate([[distinct[0] - 1e-9] if distinct.size else [], mids,
                               [distinct[-1] + 1e-9] if distinct.size else []])[::-1]
    if mids.size > most - 1:
        mids = mids[np.unique(np.round(np.linspace(0, mids.size - 1, most - 1)).astype(int))]
    off = -np.inf if direction == "min" else np.inf
    return np.concatenate([[off], mids])


def _pass_table(values: np.ndarray, direction: str, cands: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        table = values[None] >= cands[:, None] if direction == "min" else \
            values[None] <= cands[:, None]
    return table | np.isnan(values)[None]


def _outer(tables: list[np.ndarray]) -> np.ndarray:
    """Row-wise products of pass tables: (prod G_i, N)."""
    out = np.ones((1, tables[0].shape[1]) if tables else (1, 0), dtype=np.float32)
    for table in tables:
        out = (out[:, None, :] * table[None].astype(np.float32)).reshape(-1, table.shape[1])
    return out


def tune_thresholds(labelled: LabelledSet, max_false_positive_rate: float = 0.01,
                    max_combinations: int = 300_000) -> TuneResult:
    """Exhaustive threshold search (paper §3.2): most true positives with false-positive
    rate below ``max_false_positive_rate`` (see module doc)."""
    if labelled.correct.size == 0:
        raise InputError("the labelled set is empty")
    names = [n for n in METRICS if n in labelled.metrics
             and np.any(np.isfinite(labelled.metrics[n]))]
    if not names:
        raise InputError("the labelled set has no metric values to threshold")
    per_metric = max(int(max_combinations ** (1.0 / len(names))), 2)
    cands = {n: _candidates(labelled.metrics[n], METRICS[n][0], per_metric) for n in names}
    tables = [_pass_table(labelled.metrics[n], METRICS[n][0], cands[n]) for n in names]
    split = (len(names) + 1) // 2
    group_a, group_b = _outer(tables[:split]), _outer(tables[split:])
    positive = labelled.correct.astype(np.float32)
    true_pos = np.rint((group_a * positive) @ group_b.T)
    false_pos = np.rint((group_a * (1 - positive)) @ group_b.T)

    shape = [len(cands[n]) for n in names]
    index = np.indices(shape).reshape(len(names), -1)           # candidate rank per metric
    active = (index > 0).sum(axis=0).reshape(true_pos.shape)
    tightness = index.sum(axis=0).reshape(true_pos.shape)
    limit = max_false_positive_rate * labelled.negatives
    feasible = (false_pos < limit) | (false_pos == 0)
    key = np.where(feasible, true_pos, -1) * 1e12 - false_pos * 1e8 - active * 1e4 - tightness
    best = np.unravel_index(np.argmax(key), key.shape)
    flat = np.ravel_multi_index(best, key.shape)
    chosen = index[:, flat]
    thresholds = {n: (None if chosen[i] == 0 else float(cands[n][chosen[i]]))
                  for i, n in enumerate(names)}
    thresholds = _refine_exactly(labelled, thresholds, limit)
    ok = passes(labelled, thresholds)
    return TuneResult(thresholds, int(np.count_nonzero(ok & labelled.correct)),
                      int(np.count_nonzero(ok & ~labelled.correct)),
                      labelled.positives, labelled.negatives)


def _refine_exactly(labelled: LabelledSet, thresholds: dict[str, float | None],
                    limit: float, rounds: int = 2) -> dict[str, float | None]:
    """Coordinate refinement of the grid optimum over *every* distinct value of each
    metric in use (the grid may have skipped the exact best): more true positives, then
    fewer false positives; among equally good thresholds the middle of their interval, the
    widest margin on either side."""
    thresholds = dict(thresholds)
    for _ in range(rounds):
        for name, current in thresholds.items():
            if current is None:
                continue
            others = passes(labelled, {k: v for k, v in thresholds.items() if k != name})
            direction = METRICS[name][0]
            cands = _candidates(labelled.metrics[name], direction, labelled.correct.size + 3)
            table = _pass_table(labelled.metrics[name], direction, cands[1:]) & others[None]
            true_pos = (table & labelled.correct[None]).sum(axis=1)
            false_pos = (table & ~labelled.correct[None]).sum(axis=1)
            feasible = (false_pos < limit) | (false_pos == 0)
            key = np.where(feasible, true_pos, -1) * 1e12 - false_pos * 1e6
            tied = cands[1:][key == key.max()]
            # the middle of the tied interval: the widest margin to both classes
            thresholds[name] = float(0.5 * (tied.min() + tied.max()))
    return thresholds


def apply_thresholds(config: EpecConfig, thresholds: dict[str, float | None]) -> EpecConfig:
    """The configuration with the tuned thresholds written in.

    A metric the search switched off gets a neutral value: 0 for a minimum (every metric is
    >= 0) and a limit no detection reaches for ``aspect_error``; the ray-gap limit, which
    the stereo checks also use, is then left as it was."""
    sections: dict[str, dict] = {}
    for name, threshold in thresholds.items():
        direction, section, field = METRICS[name]
        if threshold is None:
            if name == "ray_gap_m":
                continue
            threshold = 0.0 if direction == "min" else _NO_LIMIT
        value = max(float(threshold), 0.0) if direction == "min" else float(threshold)
        sections.setdefault(section, {})[field] = value
    updates = {section: getattr(config, section).model_copy(update=fields)
               for section, fields in sections.items()}
    return config.model_copy(update=updates)


#: ``max_aspect_error`` meaning "no limit".
_NO_LIMIT = 1.0e6


def _label(value, where: str) -> bool:
    text = str(value).strip().lower()
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    raise InputError(f"{where}: label must be correct/incorrect (or true/false, 1/0), "
                     f"got {value!r}")


def _number(value, where: str) -> float:
    if value is None or (isinstance(value, str) and value.strip() in ("", "nan", "NaN")):
        return float("nan")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise InputError(f"{where}: not a number: {value!r}") from None


def labelled_from_rows(rows: list[dict], source: str) -> LabelledSet:
    """Build a ``LabelledSet`` from mappings with a ``correct`` (or ``label``) key and
    metric columns; ``aspect_ratio`` with ``predicted_aspect_ratio`` give ``aspect_error``."""
    if not rows:
        raise InputError(f"{source}: no labelled detections")
    labels, columns = [], {}
    for number, row in enumerate(rows, start=1):
        where = f"{source}: row {number}"
        if not isinstance(row, dict):
            raise InputError(f"{where}: expected a mapping")
        key = "correct" if "correct" in row else "label" if "label" in row else None
        if key is None:
            raise InputError(f"{where}: missing 'correct' (or 'label') column")
        labels.append(_label(row[key], where))
        values = {n: _number(row.get(n), where) for n in METRICS if n in row}
        if "aspect_error" not in row and "aspect_ratio" in row:
            values["aspect_error"] = aspect_error(
                _number(row["aspect_ratio"], where),
                _number(row.get("predicted_aspect_ratio"), where))
        for name in set(columns) | set(values):
            columns.setdefault(name, [float("nan")] * (number - 1)).append(
                values.get(name, float("nan")))
    return LabelledSet(np.array(labels, dtype=bool),
                       {n: np.array(v, dtype=float) for n, v in columns.items()})


def load_labelled(path: str | Path) -> LabelledSet:
    """Read a hand-tagged set: CSV with a header, or YAML (a list of mappings, or a mapping
    with a ``detections`` list). Columns: ``correct`` plus any of the metric names."""
    path = Path(path)
    raw = read_bounded(path, max_bytes=MAX_YAML_BYTES, what="labelled set")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError("labelled set is not UTF-8 text", path=path) from exc
    if path.suffix.lower() == ".csv":
        rows = list(csv.DictReader(text.splitlines()))
    elif path.suffix.lower() in (".yaml", ".yml"):
        try:
            data = load_yaml(text)
        except yaml.YAMLError as exc:
            raise InputError(f"not valid YAML: {str(exc).splitlines()[0]}", path=path) from exc
        rows = data.get("detections") if isinstance(data, dict) else data
        if not isinstance(rows, list):
            raise InputError("expected a list of detections (or a 'detections' list)",
                             path=path)
    else:
        raise InputError("labelled set must be .csv, .yaml or .yml", path=path)
    return labelled_from_rows(rows, str(path))
