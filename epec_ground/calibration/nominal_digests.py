"""Digests of the nominal models a calibration belongs to (SPEC §8: "the nominal models it
started from, with their digests"); light, so that the pipeline records them per
observation without importing the fit."""

from __future__ import annotations

import hashlib
import json
from typing import Any

import numpy as np


def sha256_json(value: Any) -> str:
    """SHA-256 of the canonical JSON (sorted keys, no spaces) of plain values."""
    blob = json.dumps(value, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


def camera_sha256(model: Any) -> str:
    """SHA-256 of a camera model's canonical JSON (``to_dict``)."""
    return sha256_json(model.to_dict())


def arm_sha256(arm: Any) -> str:
    """SHA-256 of an arm's geometry, limits, tools and sag model (infinite stiffness as
    the string ``inf``)."""
    def plain(values):
        return [v if np.isfinite(v) else "inf" for v in np.asarray(values, float).ravel()]

    return sha256_json({
        "vehicle": arm.vehicle, "a_m": plain(arm.a_m), "d_m": plain(arm.d_m),
        "alpha_rad": plain(arm.alpha_rad), "theta_offset_rad": plain(arm.theta_offset_rad),
        "rover_T_base": plain(arm.rover_T_base), "joint_limits_rad": plain(arm.joint_limits_rad),
        "tools": {k: [t.length_m, t.angle_rad] for k, t in arm.tools.items()},
        "link_mass_kg": plain(arm.link_mass_kg), "link_com_m": plain(arm.link_com_m),
        "joint_stiffness_nm_per_rad": plain(arm.joint_stiffness_nm_per_rad),
        "gravity_mps2": float(arm.gravity_mps2)})
