"""Scenario files for the synthetic rover (``fixtures/scenarios/*.yaml``, schema
``epec-scenario/1``): the settings of ``epec-simulate sol`` under names, so that a test, a
benchmark or ``make demo`` can say which rover and sol it means in one word."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from epec_ground.arm.vehicles import MER_VEHICLES
from epec_ground.base.errors import InputError
from epec_ground.base.yamlio import read_yaml_file, validate_model
from epec_ground.sim.perturb import ERROR_KINDS, TABLE_II


class Scenario(BaseModel):
    """One synthetic sol: which rover (vehicle, error set, seed, omitted kinds), which sol,
    how many targets and under which image conditions. Every field has the CLI default."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    schema_: Literal["epec-scenario/1"] = Field("epec-scenario/1", alias="schema")
    description: str = ""
    vehicle: Literal[MER_VEHICLES] = "MER1"
    error_set: str = "combined1"
    seed: int = Field(0, ge=0)
    sol: int = Field(100, ge=0)
    targets: int = Field(3, ge=0)
    conditions: str = "clean"
    omit: tuple[str, ...] = ()


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario YAML; ``InputError`` naming the file and the first bad key."""
    path = Path(path)
    raw = read_yaml_file(path, what="scenario")
    if not isinstance(raw, dict):
        raise InputError("scenario must be a mapping (schema epec-scenario/1)", path=path)
    scenario = validate_model(Scenario, raw, what="scenario", path=path, top_level="scenario")
    if scenario.error_set not in TABLE_II:
        raise InputError(f"invalid scenario at error_set: unknown set {scenario.error_set!r} "
                         f"(one of {', '.join(TABLE_II)})", path=path)
    bad = [k for k in scenario.omit if k not in ERROR_KINDS]
    if bad:
        raise InputError(f"invalid scenario at omit: unknown kind(s) {', '.join(bad)}",
                         path=path)
    return scenario
