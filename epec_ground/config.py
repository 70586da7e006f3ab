"""Configuration: pydantic models, YAML in, every default documented here.

Each section belongs to one part of the tool (named in its docstring). A YAML file gives
only what it changes; unknown keys are an error, so a misspelt threshold is never ignored.
``config_sha256`` is the digest recorded in every uplink's provenance.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from epec_ground.errors import ConfigError


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class FiducialConfig(_Section):
    """The MB contact ring (SPEC §1, paper §3.2): two concentric circles on the MB face."""

    inner_radius_m: float = Field(0.0125, gt=0)
    outer_radius_m: float = Field(0.0200, gt=0)
    face_radius_m: float = Field(0.0400, gt=0)
    tool: str = "MB"


class DetectorConfig(_Section):
    """Sub-pixel ring search (paper §3.2, eq. 1-3), ``epec_ground.fiducial``.

    ``search_window_px`` is the full width w of the shift search (shifts in ±w/2), chosen
    from the expected arm and camera model error. The ``min_*``/``max_*`` thresholds are
    what ``epec-tune`` writes (paper Table I); every metric is dimensionless (see
    ``epec_ground.fiducial.metrics``). ``min_score`` and ``min_contrast`` are the values
    tuned on the 3,200 rendered images of ``benchmarks/detector.py`` (docs/benchmarks.md);
    ``max_aspect_error`` is a sanity limit no correct detection there came near (0.06)."""

    points_per_circle: int = Field(96, ge=8)
    edge_offset_px: float = Field(0.75, gt=0)
    search_window_px: int = Field(64, ge=4)
    subpixel_step_px: float = Field(0.25, gt=0)
    pyramid_levels: int = Field(2, ge=1)
    coarse_points_per_circle: int = Field(16, ge=8)
    presmooth_sigma_px: float = Field(0.7, ge=0)
    reproject_iterations: int = Field(1, ge=0)
    scale_search_fraction: float = Field(0.04, ge=0, lt=0.5)
    min_score: float = 0.77
    min_contrast: float = 0.29
    max_aspect_error: float = Field(0.15, ge=0)
    min_peak_curvature: float = Field(0.0, ge=0)


class PairingConfig(_Section):
    """Stereo pairing and target association (SPEC §3), ``epec_ground.downlink``."""

    max_clock_difference_s: float = Field(1.0, ge=0)
    association_radius_m: float = Field(0.15, gt=0)


class ChecksConfig(_Section):
    """Sanity-check limits (paper §3.2 metrics, §6 vicinity), ``epec_ground.checks``.

    ``max_ray_gap_m`` must exceed the systematic ray gap of the stereo calibration (a
    vertical image-centre error of e pixels gives about 2 mm per pixel at 1 m on the MER
    hazcams): 3 mm suits a surveyed flight calibration; ``epec-tune`` writes the tuned value
    (paper Table I), and the simulated combined-1 hardware of Table II needs about 25 mm.
    ``max_joint_step_rad`` bounds the joint motion from the imaged configuration to the
    command: a stand-off of a few centimetres along the approach moves a nearly straight
    elbow by up to about 0.6 rad, a jump to another IK branch by much more.
    ``max_placement_p95_m`` bounds the stated 95 % radius of the true final position
    (``epec_ground.uncertainty``): a command more uncertain than that is not uplinked."""

    max_ray_gap_m: float = Field(0.003, gt=0)
    max_correction_m: float = Field(0.030, gt=0)
    vicinity_radius_m: float = Field(0.10, gt=0)
    vicinity_tolerance_m: float = Field(0.004, gt=0)
    vicinity_min_neighbours: int = Field(3, ge=1)
    vicinity_max_neighbours: int = Field(64, ge=1)
    max_joint_step_rad: float = Field(0.8, gt=0)
    ik_consistency_m: float = Field(1e-4, gt=0)
    ik_consistency_rad: float = Field(1e-3, gt=0)
    max_placement_p95_m: float = Field(0.001, gt=0)


class CorrectionConfig(_Section):
    """Turning a correction into a command (paper §3, §3.4), ``epec_ground.epec``."""

    use_gravity_sag: bool = True
    allow_history_fallback: bool = False
    #: With a calibration (``calibration.path`` / ``--calibration``): a target without an
    #: accepted observation is commanded from the calibrated models alone.
    allow_calibration_fallback: bool = False
    history_fallback_radius_m: float = Field(0.05, gt=0)
    #: A later pair images an uplinked command (Table IV verification) when its encoder
    #: angles match the uplinked joints within this tolerance, joint by joint.
    verification_joint_tolerance_rad: float = Field(0.005, gt=0)


class TrendConfig(_Section):
    """Drift flags in ``epec-trend`` (paper §5.2, Figure 16), ``epec_ground.trend``.

    The workspace is cut into cubes of ``region_size_m`` (by kinematic position). In each
    region the corrections become one sample per sol: the mean residual from a linear model
    of the correction over the region, fitted on the first ``baseline_sols`` sols that
    observed it. A two-sided CUSUM per rover-frame component tests the samples after the
    baseline: noise ``sigma`` from the baseline samples (MAD x 1.4826, at least
    ``min_noise_m``), allowance ``max(drift_threshold_m / (2 sigma), 1)`` (the smallest
    sustained change worth a flag is ``drift_threshold_m``), decision interval
    ``decision_sigmas``. A region is tested once ``min_sols`` sols follow its baseline."""

    method: Literal["cusum"] = "cusum"
    region_size_m: float = Field(0.15, gt=0)
    drift_threshold_m: float = Field(0.003, gt=0)
    baseline_sols: int = Field(12, ge=3)
    min_sols: int = Field(5, ge=1)
    decision_sigmas: float = Field(5.0, gt=0)
    min_noise_m: float = Field(0.0005, gt=0)


_DEG = 0.017453292519943295


class CalibrationConfig(_Section):
    """In-situ calibration (SPEC §8), ``epec_ground.calibration``.

    Priors (1-sigma per parameter family) default to the nominal calibration's stated
    accuracy, the surveyed arm and cameras of paper §4.2.1 (Table II "Combined 1": 1 mm
    links and camera positions, 0.5 deg joint offsets, 0.05 deg camera rotation, 1 px focal
    length, 5 px image centre); link twists 0.1 deg, base pose as the camera pose, the sag
    compliance 20 % (``sag_model``: one ``scale`` for all joints or ``per_joint``).
    ``gauge`` names what is held fixed against the unobservable rigid motion of arm and
    cameras together (``epec_ground.calibration.model``).

    The fit weights each detection by its sigma (``default_sigma_px`` when none was
    recorded), with a robust ``loss`` whose scale ``loss_scale_sigmas`` is in detection
    sigmas (``cauchy``, redescending, refines the ``soft_l1`` solution: a wrong match
    2-10 px off then pulls almost nothing). A direction whose singular value (data only,
    in prior units) is below ``min_singular_value`` is not excited by the data and stays at
    its prior; a parameter whose fitted sigma exceeds ``undetermined_ratio`` of its prior
    is listed as undetermined.

    ``usable`` needs at least ``min_observations`` accepted observations over ``min_sols``
    sols, each of the five joints moved over at least ``min_joint_spread_rad``, a condition
    number (excited directions) up to ``max_condition_number``, and held-out
    (leave-one-sol-out) errors below the nominal models', below ``max_heldout_rms_px`` and
    ``max_heldout_error_m``. ``path``: the calibration file ``epec-correct`` uses when
    ``--calibration`` is not given; with one, the ring is searched for in a window of
    ``search_window_px`` around the calibrated prediction (``detector.search_window_px``
    when that is smaller)."""

    path: str | None = None
    search_window_px: int = Field(24, ge=4)
    joint_offset_sigma_rad: float = Field(0.5 * _DEG, gt=0, le=0.1)
    link_length_sigma_m: float = Field(0.001, gt=0, le=0.05)
    link_twist_sigma_rad: float = Field(0.1 * _DEG, gt=0, le=0.1)
    base_position_sigma_m: float = Field(0.001, gt=0, le=0.05)
    base_rotation_sigma_rad: float = Field(0.05 * _DEG, gt=0, le=0.1)
    sag_model: Literal["scale", "per_joint"] = "scale"
    sag_compliance_sigma: float = Field(0.2, gt=0, le=1.0)
    camera_position_sigma_m: float = Field(0.001, gt=0, le=0.05)
    camera_rotation_sigma_rad: float = Field(0.05 * _DEG, gt=0, le=0.1)
    focal_length_sigma_px: float = Field(1.0, gt=0, le=100.0)
    image_center_sigma_px: float = Field(5.0, gt=0, le=200.0)
    gauge: Literal["left_camera", "arm_base"] = "left_camera"
    loss: Literal["cauchy", "soft_l1", "huber", "linear"] = "cauchy"
    loss_scale_sigmas: float = Field(3.0, gt=0, le=100.0)
    default_sigma_px: float = Field(0.3, gt=0, le=10.0)
    max_iterations: int = Field(50, ge=1, le=1000)
    min_observations: int = Field(16, ge=4)
    min_sols: int = Field(3, ge=2)
    min_joint_spread_rad: float = Field(0.05, ge=0, le=3.0)
    max_condition_number: float = Field(1e4, gt=1)
    min_singular_value: float = Field(1.0, gt=0)
    undetermined_ratio: float = Field(0.7, gt=0, le=1.0)
    max_heldout_rms_px: float = Field(1.0, gt=0)
    max_heldout_error_m: float = Field(0.002, gt=0)


class EpecConfig(_Section):
    """The whole configuration."""

    schema_: Literal["epec-config/1"] = Field("epec-config/1", alias="schema")
    fiducial: FiducialConfig = FiducialConfig()
    detector: DetectorConfig = DetectorConfig()
    pairing: PairingConfig = PairingConfig()
    checks: ChecksConfig = ChecksConfig()
    correction: CorrectionConfig = CorrectionConfig()
    trend: TrendConfig = TrendConfig()
    calibration: CalibrationConfig = CalibrationConfig()

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)


#: Environment variable naming the configuration used when none is given.
CONFIG_ENV = "EPEC_CONFIG"


def load_config(path: str | Path | None = None) -> EpecConfig:
    """Read a YAML configuration; when ``path`` is None, the file named by ``EPEC_CONFIG``
    (the site's configuration), else the defaults.

    Raises ``ConfigError`` naming the file and the first invalid key."""
    if path is None:
        path = os.environ.get(CONFIG_ENV) or None
    if path is None:
        return EpecConfig()
    from epec_ground.yamlio import first_validation_problem, read_yaml_file

    path = Path(path)
    raw = read_yaml_file(path, what="configuration", error=ConfigError) or {}
    if not isinstance(raw, dict):
        raise ConfigError("configuration must be a mapping", path=path)
    try:
        return EpecConfig.model_validate(raw)
    except ValidationError as exc:
        where, msg = first_validation_problem(exc, model=EpecConfig)
        raise ConfigError(f"invalid configuration at {where}: {msg}", path=path) from exc


def config_to_dict(config: EpecConfig) -> dict:
    """Canonical mapping of a configuration (what ``save_config`` writes)."""
    return config.model_dump(mode="json", by_alias=True)


def config_sha256(config: EpecConfig) -> str:
    """SHA-256 of the canonical JSON form of the configuration (uplink provenance)."""
    blob = json.dumps(config_to_dict(config), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


def save_config(config: EpecConfig, path: str | Path) -> None:
    """Write a configuration as YAML, atomically."""
    from epec_ground.fileio import atomic_write_text

    atomic_write_text(Path(path), yaml.safe_dump(config_to_dict(config), sort_keys=False))
