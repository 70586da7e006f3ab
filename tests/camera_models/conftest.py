"""Fixtures of the camera-model tests: the JPL cmod oracle vectors and its models."""

from __future__ import annotations

import json

import pytest

from camera_models import CAHV, CAHVOR, CAHVORE
from camera_models.cahvore import linearity_from_mtype


def model_from_oracle(entry: dict):
    """A model from one entry of the oracle's ``models`` dict (kind, mtype, mparm, c..e)."""
    vectors = {k: entry[k] for k in ("c", "a", "h", "v")}
    if entry["kind"] == "CAHV":
        return CAHV(**vectors)
    if entry["kind"] == "CAHVOR":
        return CAHVOR(**vectors, o=entry["o"], r=entry["r"])
    return CAHVORE(
        **vectors, o=entry["o"], r=entry["r"], e=entry["e"],
        linearity=linearity_from_mtype(entry["mtype"], entry["mparm"]),
    )


@pytest.fixture(scope="session")
def oracle(oracle_dir) -> dict:
    path = oracle_dir / "camera_model_vectors.json"
    assert path.is_file(), f"oracle vectors missing: {path}"
    return json.loads(path.read_text(encoding="utf-8"))


@pytest.fixture(scope="session")
def oracle_models(oracle) -> dict:
    return {name: model_from_oracle(entry) for name, entry in oracle["models"].items()}


@pytest.fixture(scope="session")
def mer_models(oracle_models) -> dict:
    """The three real MER models by kind, plus the CAHVORE at each linearity type."""
    return oracle_models
