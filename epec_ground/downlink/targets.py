"""Designated targets of a sol, ``targets.yaml`` (SPEC §3), and their association with pairs.

A target is a point designated in a stereo pair (paper §3.1) with the approach the
instrument must take. A pair belongs to a target when the target lists the pair's product
ids under ``observations``; otherwise pairs and the targets that list none are associated
one to one (:func:`associate_pairs`: the assignment of least total kinematic distance,
each within ``pairing.association_radius_m``), and an association the distances cannot
decide (another assignment within ``pairing.association_margin_m``) is named ambiguous.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from epec_ground.base.errors import InputError
from epec_ground.base.fileio import atomic_write_text
from epec_ground.base.yamlio import load_yaml, read_yaml_file, validate_model

#: Product ids and target ids are plain names: they end up in file names and SQL rows.
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")

#: A targets file larger than this is not a list of designated targets.
MAX_TARGETS_BYTES = 1 << 20


def _plain_name(value: str, what: str) -> str:
    if not isinstance(value, str) or not _NAME_RE.match(value) or ".." in value:
        raise ValueError(f"{what} must be a plain name (letters, digits, '_', '-', '.'; "
                         f"no path), got {value!r}")
    return value


class Target(BaseModel):
    """One designated target: where the tool goes and how it approaches."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    id: str
    position_m: tuple[float, float, float]
    approach: tuple[float, float, float] = (0.0, 0.0, 1.0)
    tool: str = "MB"
    observations: tuple[str, ...] = ()

    @field_validator("id")
    @classmethod
    def _id_is_plain(cls, v: str) -> str:
        return _plain_name(v, "target id")

    @field_validator("observations", mode="before")
    @classmethod
    def _observations_list(cls, v):
        if v is None:
            return ()
        if isinstance(v, str):
            raise ValueError("observations must be a list of product ids")
        return v

    @field_validator("observations")
    @classmethod
    def _observations_are_product_ids(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        return tuple(_plain_name(s, "observation product id") for s in v)

    @field_validator("position_m")
    @classmethod
    def _finite_position(cls, v):
        if not np.all(np.isfinite(v)):
            raise ValueError("position_m must be finite")
        return v

    @field_validator("approach")
    @classmethod
    def _unit_approach(cls, v):
        a = np.asarray(v, dtype=float)
        norm = float(np.linalg.norm(a))
        if not np.all(np.isfinite(a)) or not 0.9 < norm < 1.1:
            raise ValueError(f"approach must be a unit vector, got {list(v)} (norm {norm:.3g})")
        return tuple(float(x) for x in a / norm)

    @property
    def position(self) -> np.ndarray:
        """Designated position (3,) in the rover frame, metres."""
        return np.asarray(self.position_m, dtype=float)

    @property
    def approach_vector(self) -> np.ndarray:
        """Unit tool z-axis (3,) at placement."""
        return np.asarray(self.approach, dtype=float)


class TargetSet(BaseModel):
    """The whole ``targets.yaml``."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    schema_: str = Field("epec-targets/1", alias="schema")
    vehicle: str
    targets: tuple[Target, ...] = ()

    @field_validator("schema_")
    @classmethod
    def _known_schema(cls, v: str) -> str:
        if v != "epec-targets/1":
            raise ValueError(f"unknown schema {v!r} (expected 'epec-targets/1')")
        return v

    @field_validator("targets", mode="before")
    @classmethod
    def _targets_list(cls, v):
        return () if v is None else v

    @model_validator(mode="after")
    def _unique_ids(self) -> TargetSet:
        seen: set[str] = set()
        claimed: dict[str, str] = {}
        problems: list[str] = []        # all of them at once
        for t in self.targets:
            if t.id in seen:
                problems.append(f"target id {t.id} appears twice")
            seen.add(t.id)
            for pid in t.observations:
                if pid in claimed and claimed[pid] != t.id:
                    problems.append(f"product {pid} is listed under targets {claimed[pid]} "
                                    f"and {t.id}")
                claimed[pid] = t.id
        if problems:
            raise ValueError("; ".join(dict.fromkeys(problems)))
        return self

    def by_id(self, target_id: str) -> Target:
        for t in self.targets:
            if t.id == target_id:
                return t
        raise KeyError(target_id)


def load_targets(path: str | Path) -> TargetSet:
    """Read and validate a ``targets.yaml`` (``yaml.safe_load`` only).

    Raises ``InputError`` naming the file and every problem found."""
    path = Path(path)
    raw = read_yaml_file(path, what="targets file", max_bytes=MAX_TARGETS_BYTES)
    if not isinstance(raw, dict):
        raise InputError("targets file must be a mapping with schema, vehicle, targets",
                         path=path)
    return validate_model(TargetSet, raw, what="targets", path=path, every=True)


def targets_yaml(target_set: TargetSet) -> str:
    """The text of a ``targets.yaml`` (SPEC §3), laid out as every writer writes it."""
    doc = target_set.model_dump(by_alias=True, mode="json")
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100)


def write_targets(path: str | Path, target_set: TargetSet) -> Path:
    """Write ``target_set`` as a targets file (atomically), after checking that the text
    reads back as a valid :class:`TargetSet` (``InputError`` naming the file otherwise)."""
    path = Path(path)
    text = targets_yaml(target_set)
    validate_model(TargetSet, load_yaml(text), what="targets (not written)", path=path)
    atomic_write_text(path, text)
    return path


@dataclass(frozen=True)
class Association:
    """Pairs associated with targets (:func:`associate_pairs`).

    ``target_ids[i]`` is the target of pair i, or None. ``ambiguous`` maps each target whose
    association the kinematic distances cannot decide to the reason (naming the pair and
    the other target): neither side of an ambiguity gets a command from it."""

    target_ids: tuple[str | None, ...]
    ambiguous: dict[str, str]


def associate_pairs(pairs: Sequence[tuple[Sequence[str], np.ndarray]],
                    targets: Sequence[Target], association_radius_m: float,
                    association_margin_m: float) -> Association:
    """Associate pairs ``(product_ids, kinematic_position_m)`` with targets (SPEC §3).

    A target that lists a pair's product id under ``observations`` gets it, always, and
    gets no other pair. The remaining pairs and the targets without ``observations`` are
    assigned one to one (``scipy.optimize.linear_sum_assignment``) minimising the sum of
    kinematic distances (pair's kinematic fiducial position to the designated point), each
    within ``association_radius_m``; a pair left over (more pairs than targets nearby) then
    joins its nearest target when no other is within the margin. For each assigned pair
    the best assignment without that edge is found too: when it costs at most
    ``association_margin_m`` more, the distances cannot tell the two apart, and every
    target whose pair differs between them is ``ambiguous``."""
    from scipy.optimize import linear_sum_assignment

    ids: list[str | None] = [None] * len(pairs)
    free: list[int] = []
    for i, (product_ids, _position) in enumerate(pairs):
        listed = next((t.id for t in targets if any(p in t.observations for p in product_ids)),
                      None)
        if listed is not None:
            ids[i] = listed
        else:
            free.append(i)
    open_targets = [t for t in targets if not t.observations]
    if not free or not open_targets:
        return Association(tuple(ids), {})
    positions_m = np.array([t.position_m for t in open_targets], dtype=float)
    kinematic_m = np.array([np.asarray(pairs[i][1], float).reshape(3) for i in free])
    distance_m = np.linalg.norm(kinematic_m[:, None, :] - positions_m[None, :, :], axis=2)
    n_pairs, n_targets = distance_m.shape
    # Columns: the targets, then one "no target" column per pair costing the radius (so a
    # target within the radius is always preferred); beyond the radius is forbidden.
    forbidden = n_pairs * association_radius_m * 10.0 + 1.0
    cost = np.full((n_pairs, n_targets + n_pairs), forbidden)
    cost[:, :n_targets] = np.where(distance_m <= association_radius_m, distance_m, forbidden)
    cost[np.arange(n_pairs), n_targets + np.arange(n_pairs)] = association_radius_m

    def solve(matrix: np.ndarray) -> tuple[float, dict[int, int]]:
        rows, cols = linear_sum_assignment(matrix)
        chosen = {int(r): int(c) for r, c in zip(rows, cols) if c < n_targets}
        return float(matrix[rows, cols].sum()), chosen

    best_cost, best = solve(cost)
    ambiguous: dict[str, str] = {}
    for row, col in best.items():
        without = cost.copy()
        without[row, col] = forbidden
        other_cost, other = solve(without)
        alternative = other.get(row)
        # only another target for this pair is a doubt about what it imaged (a second pair
        # of the same target is not)
        if alternative is None or other_cost - best_cost > association_margin_m:
            continue
        swapped = {open_targets[c].id for r, c in best.items() if other.get(r) != c}
        swapped |= {open_targets[c].id for r, c in other.items() if best.get(r) != c}
        pid = pairs[free[row]][0][0] if pairs[free[row]][0] else f"pair {free[row]}"
        reason = (f"ambiguous association: pair {pid} is {distance_m[row, col] * 1e3:.1f} mm "
                  f"from target {open_targets[col].id} and could as well be target "
                  f"{open_targets[alternative].id}'s "
                  f"({distance_m[row, alternative] * 1e3:.1f} mm) "
                  f"(assignments within pairing.association_margin_m "
                  f"{association_margin_m * 1e3:g} mm of each other); list the pairs under "
                  "observations in targets.yaml")
        for target_id in sorted(swapped):
            ambiguous.setdefault(target_id, reason)
    for row, col in best.items():
        ids[free[row]] = open_targets[col].id
    # A pair left over (more pairs than targets: a target imaged twice) joins its nearest
    # target as one more observation, when no other target is within the margin of it;
    # every target keeps the pair the assignment gave it.
    for row in set(range(n_pairs)) - set(best):
        near = np.argsort(distance_m[row])
        first = distance_m[row, near[0]]
        second = distance_m[row, near[1]] if n_targets > 1 else np.inf
        if first <= association_radius_m and second - first > association_margin_m:
            ids[free[row]] = open_targets[near[0]].id
    return Association(tuple(ids), ambiguous)
