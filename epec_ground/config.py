"""Configuration: pydantic models, YAML in, every default documented here.

Each section belongs to one part of the tool (named in its docstring). A YAML file gives
only what it changes; unknown keys are an error, so a misspelt threshold is never ignored.
Every length and angle is bounded to a physical range (``Length``, ``Angle``, ``Pixels``):
``max_correction_m: 30`` (meant as mm) is refused with "did you mean millimetres?", an angle
given in degrees with "did you mean degrees?". ``config_sha256`` is the digest recorded in
every uplink's provenance.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator

from epec_ground.base.errors import ConfigError


def _range_text(low: float, high: float, unit: str) -> str:
    return f"{low:g} {unit} to {high:g} {unit}"


def _bounded(low: float, high: float, unit: str, hint):
    """``AfterValidator`` refusing a value outside ``[low, high]`` (``unit`` for the
    message); ``hint(value)`` says what the value probably meant, or None."""

    def check(value: float) -> float:
        if not (math.isfinite(value) and low <= value <= high):
            hinted = hint(value) if math.isfinite(value) else None
            raise ValueError(f"{value:g} {unit} is outside the physical range "
                             f"{_range_text(low, high, unit)}" + (f"; {hinted}" if hinted else ""))
        return value

    return AfterValidator(check)


def Length(low_m: float, high_m: float) -> Any:  # noqa: N802 (a type)
    """A length in metres within ``[low_m, high_m]``; a value 1000x too large (millimetres
    written as metres) is named as such."""

    def hint(value: float) -> str | None:
        if low_m <= value / 1000.0 <= high_m:
            return f"did you mean millimetres ({value:g} mm = {value / 1000.0:g} m)?"
        return None

    return Annotated[float, _bounded(low_m, high_m, "m", hint)]


def Angle(low_rad: float, high_rad: float) -> Any:  # noqa: N802 (a type)
    """An angle in radians within ``[low_rad, high_rad]``; a value that fits once read as
    degrees is named as such."""

    def hint(value: float) -> str | None:
        if low_rad <= math.radians(value) <= high_rad:
            return f"did you mean degrees ({value:g} deg = {math.radians(value):.6g} rad)?"
        return None

    return Annotated[float, _bounded(low_rad, high_rad, "rad", hint)]


def Pixels(low_px: float, high_px: float, kind: type = float) -> Any:  # noqa: N802 (a type)
    """A length in pixels within ``[low_px, high_px]``."""
    return Annotated[kind, _bounded(low_px, high_px, "px", lambda _value: None)]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class FiducialConfig(_Section):
    """The MB contact ring (SPEC §1, paper §3.2): two concentric circles on the MB face."""

    inner_radius_m: Length(0.001, 0.2) = 0.0125
    outer_radius_m: Length(0.001, 0.2) = 0.0200
    face_radius_m: Length(0.002, 0.3) = 0.0400
    tool: str = "MB"

    @model_validator(mode="after")
    def _nested(self) -> FiducialConfig:
        if not self.inner_radius_m < self.outer_radius_m <= self.face_radius_m:
            raise ValueError(f"the ring must satisfy inner_radius_m < outer_radius_m <= "
                             f"face_radius_m (given {self.inner_radius_m:g}, "
                             f"{self.outer_radius_m:g}, {self.face_radius_m:g} m)")
        return self


class DetectorConfig(_Section):
    """Sub-pixel ring search (paper §3.2, eq. 1-3), ``epec_ground.fiducial``.

    ``search_window_px`` is the full width w of the shift search (shifts in ±w/2), chosen
    from the expected arm and camera model error. The ``min_*``/``max_*`` thresholds are
    what ``epec-tune`` writes (paper Table I); every metric is dimensionless (see
    ``epec_ground.fiducial.metrics``). ``min_score`` and ``min_contrast`` are the values
    tuned on the 3,200 rendered images of ``benchmarks/bench_detector.py`` (docs/benchmarks.md);
    ``max_aspect_error`` is a sanity limit no correct detection there came near (0.06).

    The centre's covariance (``Detection.cov_px2``) is what the image itself shows (its
    noise, the fit's misfit) with ``model_floor_px``: the template's own error on a ring it
    did not render (another optical model, pixel response, the ring's real edges), which no
    image noise reveals; per axis it adds to the noise in quadrature and is a floor under the
    misfit the image shows, not a second term on top of it
    (``fiducial.detect.with_model_error``), whole for an edge in focus (the steps'
    half-width up to ``model_floor_width_px``) and falling as 1 / width² for a blurred one
    (``fiducial.detect.model_floor_for_width_px``); and, in quadrature, for a product its
    label says was compressed lossily (``INST_CMPRS_*``), ``compression_sigma_px`` at 1 bit
    per pixel,
    falling as ``rate^-compression_rate_exponent`` with the rate
    (``fiducial.detect.compression_sigma_px``). Measured on two renderers and a wavelet
    codec: benchmarks/bench_sigma.py (docs/benchmarks.md, "Detection sigma")."""

    points_per_circle: int = Field(96, ge=8)
    edge_offset_px: Pixels(0.05, 20.0) = 0.75
    search_window_px: Pixels(4, 4096, int) = 64
    subpixel_step_px: Pixels(0.001, 8.0) = 0.25
    pyramid_levels: int = Field(2, ge=1)
    coarse_points_per_circle: int = Field(16, ge=8)
    presmooth_sigma_px: Pixels(0.0, 20.0) = 0.7
    reproject_iterations: int = Field(1, ge=0)
    scale_search_fraction: float = Field(0.04, ge=0, lt=0.5)
    min_score: float = 0.77
    min_contrast: float = 0.29
    max_aspect_error: float = Field(0.15, ge=0)
    min_peak_curvature: float = Field(0.0, ge=0)
    model_floor_px: Pixels(0.0, 1.0) = 0.008
    model_floor_width_px: Pixels(0.1, 20.0) = 1.3
    compression_sigma_px: Pixels(0.0, 10.0) = 0.0065
    compression_rate_exponent: float = Field(1.0, ge=0.0, le=4.0)

    def judge_metrics(self, score: float, contrast: float, aspect_error: float
                      ) -> tuple[MetricJudgement, ...]:
        """The detection thresholds (paper §3.2, Table I) judged once, for ``detect_ring``'s
        reasons and ``checks.check_detection`` alike: score and contrast at least their
        minimum, the relative aspect error at most its maximum; a value that is not a finite
        number fails. The contrast is the kernel's, already independent of the ring's
        polarity (``kernels.sector_contrast``): a negative one is a ring whose sectors
        disagree, and fails."""
        contrast = float(contrast)
        return (
            MetricJudgement("score", _at_least(score, self.min_score), float(score),
                            self.min_score, f"score {score:.3f} < {self.min_score:.3f}"),
            MetricJudgement("contrast", _at_least(contrast, self.min_contrast), contrast,
                            self.min_contrast,
                            f"contrast {contrast:.3f} < {self.min_contrast:.3f}"),
            MetricJudgement("aspect", _at_least(-aspect_error, -self.max_aspect_error),
                            float(aspect_error), self.max_aspect_error,
                            f"aspect error {aspect_error:.3f} > {self.max_aspect_error:.3f}"),
        )


@dataclass(frozen=True)
class MetricJudgement:
    """One detection metric against its threshold (``DetectorConfig.judge_metrics``):
    ``reason`` is the one-line explanation when it failed."""

    name: str
    passed: bool
    value: float
    limit: float
    reason: str


def _at_least(value: float, limit: float) -> bool:
    return math.isfinite(value) and value >= limit


class PairingConfig(_Section):
    """Stereo pairing and target association (SPEC §3), ``epec_ground.downlink``."""

    max_clock_difference_s: float = Field(1.0, ge=0)
    association_radius_m: Length(0.005, 1.0) = 0.15
    #: Pairs and targets are associated one to one (least total kinematic distance); when
    #: another assignment is at most this much longer the association is ambiguous, and
    #: neither target is commanded from it unless targets.yaml lists its observations.
    association_margin_m: Length(0.0, 0.1) = 0.005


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
    (``epec_ground.uncertainty``): a command more uncertain than that is not uplinked.
    None (the default) is the vehicle's placement requirement (``Arm.placement_requirement_m``,
    MER1/MER2 0.01 m, paper §1); a mission configuration may tighten it.
    ``calibration_consistency_p`` is the false-alarm probability of the check of a fresh
    detection against the calibrated prediction (``calibration.calibrated``): its limit is the
    chi-square(3) quantile at ``1 - p`` of the squared Mahalanobis distance."""

    max_ray_gap_m: Length(1e-5, 0.2) = 0.003
    max_correction_m: Length(1e-4, 0.5) = 0.030
    vicinity_radius_m: Length(0.005, 2.0) = 0.10
    vicinity_tolerance_m: Length(1e-5, 0.1) = 0.004
    vicinity_min_neighbours: int = Field(3, ge=1)
    vicinity_max_neighbours: int = Field(64, ge=1)
    max_joint_step_rad: Angle(1e-3, 4 * math.pi) = 0.8
    ik_consistency_m: Length(1e-9, 0.01) = 1e-4
    ik_consistency_rad: Angle(1e-9, 0.1) = 1e-3
    max_placement_p95_m: Length(1e-6, 1.0) | None = None
    calibration_consistency_p: float = Field(1e-3, gt=0.0, lt=0.5)


class CorrectionConfig(_Section):
    """Turning a correction into a command (paper §3, §3.4), ``epec_ground.epec``."""

    use_gravity_sag: bool = True
    allow_history_fallback: bool = False
    #: With a calibration (``calibration.path`` / ``--calibration``): a target without an
    #: accepted observation is commanded from the calibrated models alone.
    allow_calibration_fallback: bool = False
    history_fallback_radius_m: Length(0.001, 1.0) = 0.05
    #: A later pair images an uplinked command (Table IV verification) when its encoder
    #: angles match the uplinked joints within this tolerance, joint by joint.
    verification_joint_tolerance_rad: Angle(1e-6, 0.1) = 0.005


class VerificationConfig(_Section):
    """Verification sols (paper Table IV), ``epec_ground.pipeline``: a pair imaged at an
    uplinked command measures its final error; a new (re-correction) uplink for that
    target is written only when the final error exceeds ``recorrect_threshold_m``."""

    recorrect_threshold_m: Length(1e-5, 0.1) = 0.002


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
    region_size_m: Length(0.01, 2.0) = 0.15
    drift_threshold_m: Length(1e-5, 0.1) = 0.003
    baseline_sols: int = Field(12, ge=3)
    min_sols: int = Field(5, ge=1)
    decision_sigmas: float = Field(5.0, gt=0)
    min_noise_m: Length(1e-7, 0.01) = 0.0005


_DEG = 0.017453292519943295


class CalibrationConfig(_Section):
    """In-situ calibration (SPEC §8), ``epec_ground.calibration``.

    Priors (1-sigma per parameter family) default to the nominal calibration's stated
    accuracy, the surveyed arm and cameras of paper §4.2.1 (Table II "Combined 1": 1 mm
    links and camera positions, 0.5 deg joint offsets, 0.05 deg camera rotation, 1 px focal
    length, 5 px image centre); link twists 0.1 deg, base pose as the camera pose, the sag
    compliance 20 % (``sag_model``: one ``scale`` for all joints or ``per_joint``).
    ``gauge`` names what is held fixed against the unobservable rigid motion of arm and
    cameras together (``epec_ground.calibration.error_model``).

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
    when that is smaller). ``max_age_sols``: a calibration whose last sol is more than this
    many sols before the sol corrected gets a warning line (the hardware drifts; about two
    months of operations by default); one that has seen the sol, or a later one, is refused
    (SPEC §8)."""

    path: str | None = None
    max_age_sols: int = Field(60, ge=1, le=100000)
    search_window_px: Pixels(4, 4096, int) = 24
    joint_offset_sigma_rad: Angle(1e-7, 0.1) = 0.5 * _DEG
    link_length_sigma_m: Length(1e-7, 0.05) = 0.001
    link_twist_sigma_rad: Angle(1e-7, 0.1) = 0.1 * _DEG
    base_position_sigma_m: Length(1e-7, 0.05) = 0.001
    base_rotation_sigma_rad: Angle(1e-7, 0.1) = 0.05 * _DEG
    sag_model: Literal["scale", "per_joint"] = "scale"
    sag_compliance_sigma: float = Field(0.2, gt=0, le=1.0)
    camera_position_sigma_m: Length(1e-7, 0.05) = 0.001
    camera_rotation_sigma_rad: Angle(1e-7, 0.1) = 0.05 * _DEG
    focal_length_sigma_px: Pixels(1e-4, 100.0) = 1.0
    image_center_sigma_px: Pixels(1e-4, 200.0) = 5.0
    gauge: Literal["left_camera", "arm_base"] = "left_camera"
    loss: Literal["cauchy", "soft_l1", "huber", "linear"] = "cauchy"
    loss_scale_sigmas: float = Field(3.0, gt=0, le=100.0)
    default_sigma_px: Pixels(1e-4, 10.0) = 0.3
    max_iterations: int = Field(50, ge=1, le=1000)
    min_observations: int = Field(16, ge=4)
    min_sols: int = Field(3, ge=2)
    min_joint_spread_rad: Angle(0.0, 3.0) = 0.05
    max_condition_number: float = Field(1e4, gt=1)
    min_singular_value: float = Field(1.0, gt=0)
    undetermined_ratio: float = Field(0.7, gt=0, le=1.0)
    max_heldout_rms_px: Pixels(1e-4, 100.0) = 1.0
    max_heldout_error_m: Length(1e-6, 0.5) = 0.002
    #: The model inadequacy (what the fitted parameters cannot explain, SPEC §8) is shared
    #: by two poses ``d`` apart in the fraction ``exp(-d^2 / (2 L^2))``, ``L`` this length:
    #: a fresh image 3 cm from the command pose measures most of it there, not all
    #: (backlash that flips with the last move, encoder ripple of a few cycles per radian).
    inadequacy_correlation_length_m: Length(1e-4, 2.0) = 0.03


class EpecConfig(_Section):
    """The whole configuration."""

    schema_: Literal["epec-config/1"] = Field("epec-config/1", alias="schema")
    fiducial: FiducialConfig = FiducialConfig()
    detector: DetectorConfig = DetectorConfig()
    pairing: PairingConfig = PairingConfig()
    checks: ChecksConfig = ChecksConfig()
    correction: CorrectionConfig = CorrectionConfig()
    verification: VerificationConfig = VerificationConfig()
    trend: TrendConfig = TrendConfig()
    calibration: CalibrationConfig = CalibrationConfig()

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)


#: Environment variable naming the configuration used when none is given.
CONFIG_ENV = "EPEC_CONFIG"


def load_config(path: str | Path | None = None) -> EpecConfig:
    """Read a YAML configuration; when ``path`` is None, the file named by ``EPEC_CONFIG``
    (the site's configuration), else the defaults.

    Parameters
    ----------
    path : str, path or None
        An ``epec-config/1`` YAML file; keys it leaves out keep their defaults.

    Returns
    -------
    EpecConfig
        Every section (``fiducial``, ``detector``, ``checks``, ``correction``,
        ``calibration``, ...), validated.

    Raises
    ------
    ConfigError
        Naming the file and the first invalid key.

    References
    ----------
    Bajracharya et al. 2007, §3.2-3.4 and §5: the ring's dimensions, the detector's
    thresholds and the checks' limits the paper's algorithm is run with.

    Examples
    --------
    >>> from epec_ground.config import load_config
    >>> config = load_config(None)                # no file, no EPEC_CONFIG: the defaults
    >>> config.checks.max_correction_m, config.checks.vicinity_radius_m
    (0.03, 0.1)
    """
    if path is None:
        path = os.environ.get(CONFIG_ENV) or None
    if path is None:
        return EpecConfig()
    from epec_ground.base.yamlio import first_validation_problem, read_yaml_file

    path = Path(path)
    raw = read_yaml_file(path, what="configuration", error=ConfigError) or {}
    if not isinstance(raw, dict):
        raise ConfigError("configuration must be a mapping", path=path)
    try:
        config = EpecConfig.model_validate(raw)
    except ValidationError as exc:
        where, msg = first_validation_problem(exc, model=EpecConfig)
        raise ConfigError(f"invalid configuration at {where}: {msg}", path=path) from exc
    named = config.calibration.path
    if named and not Path(named).is_absolute():
        # the file's own path: from its folder, recorded absolute (as --calibration is), so
        # that a review from another folder finds the same file
        config = config.model_copy(update={"calibration": config.calibration.model_copy(
            update={"path": str((path.parent / named).resolve())})})
    return config


def config_to_dict(config: EpecConfig) -> dict:
    """Canonical mapping of a configuration (what ``save_config`` writes)."""
    return config.model_dump(mode="json", by_alias=True)


def config_sha256(config: EpecConfig) -> str:
    """SHA-256 of the canonical JSON form of the configuration (uplink provenance)."""
    return hashlib.sha256(config_json(config).encode("utf-8")).hexdigest()


def save_config(config: EpecConfig, path: str | Path) -> None:
    """Write a configuration as YAML, atomically."""
    from epec_ground.base.fileio import atomic_write_text

    atomic_write_text(Path(path), yaml.safe_dump(config_to_dict(config), sort_keys=False))


# --- the mission's limits (SPEC §5, issue 25) ------------------------------------------------

#: Every threshold a mission's configuration fixes, with the direction in which a change
#: LOOSENS it (lets more through): ``"higher"`` (a ``max_*`` bound, a tolerance),
#: ``"lower"`` (a ``min_*`` bound). ``checks.vicinity_min_neighbours`` loosens upwards: with
#: more neighbours required, the vicinity check is ``n/a`` (never a stop) more often.
#: ``checks.vicinity_radius_m`` is absent on purpose: a larger radius compares with
#: farther corrections, a smaller one with fewer, neither is plainly looser; nor are the
#: priors of ``calibration.*`` (uncertainties, not limits) or feature switches.
LIMITS: dict[str, str] = {
    "checks.max_ray_gap_m": "higher",
    "checks.max_correction_m": "higher",
    "checks.vicinity_tolerance_m": "higher",
    "checks.vicinity_min_neighbours": "higher",
    "checks.max_joint_step_rad": "higher",
    "checks.ik_consistency_m": "higher",
    "checks.ik_consistency_rad": "higher",
    "checks.max_placement_p95_m": "higher",
    "detector.min_score": "lower",
    "detector.min_contrast": "lower",
    "detector.max_aspect_error": "higher",
    "detector.min_peak_curvature": "lower",
    # a smaller model floor or compression term states a smaller sigma, so a smaller p95
    "detector.model_floor_px": "lower",
    "detector.model_floor_width_px": "lower",
    "detector.compression_sigma_px": "lower",
    "correction.history_fallback_radius_m": "higher",
    "correction.verification_joint_tolerance_rad": "higher",
    "verification.recorrect_threshold_m": "higher",
    "calibration.max_heldout_rms_px": "higher",
    "calibration.max_heldout_error_m": "higher",
    "calibration.max_condition_number": "higher",
    "calibration.min_observations": "lower",
    "calibration.min_sols": "lower",
    "calibration.min_joint_spread_rad": "lower",
}
#: A probability of false alarm (``p``) loosens downwards: a smaller one alarms less often.
#: Keys another release adds are judged by this rule when they end in ``_p``.
_PROBABILITY_SUFFIX = "_p"


def limit_value(config: EpecConfig, key: str) -> Any:
    """The value of a dotted key (``checks.max_ray_gap_m``), or None when absent."""
    section, _, name = key.partition(".")
    return getattr(getattr(config, section, None), name, None)


def limit_keys(config: EpecConfig) -> dict[str, str]:
    """:data:`LIMITS` plus every ``checks.*_p`` probability this configuration has."""
    keys = {k: v for k, v in LIMITS.items() if hasattr(getattr(config, k.partition(".")[0],
                                                               None), k.partition(".")[2])}
    for name in type(config.checks).model_fields:
        if name.endswith(_PROBABILITY_SUFFIX):
            keys.setdefault(f"checks.{name}", "lower")
    return keys


@dataclass(frozen=True)
class LimitChange:
    """One limit that differs from the mission's: ``looser`` or ``tighter``."""

    key: str
    mission: float | None      # None: unset (the vehicle's placement requirement)
    given: float | None
    change: str

    def describe(self) -> str:
        def shown(value: float | None) -> str:
            return "unset" if value is None else f"{value:g}"

        return f"{self.key} (mission {shown(self.mission)}, given {shown(self.given)})"


def compare_limits(mission: EpecConfig, given: EpecConfig) -> list[LimitChange]:
    """Every limit of ``given`` that differs from ``mission``'s, in :data:`LIMITS` order."""
    changes = []
    for key, looser in limit_keys(mission).items():
        before, after = limit_value(mission, key), limit_value(given, key)
        if after == before:
            continue
        # an unset limit (None: ``max_placement_p95_m``, the vehicle's requirement) sets no
        # bound of its own: the loosest value there is
        unset = math.inf if looser == "higher" else -math.inf
        b, a = (unset if before is None else before), (unset if after is None else after)
        loosened = a > b if looser == "higher" else a < b
        changes.append(LimitChange(key, before, after, "looser" if loosened else "tighter"))
    return changes


def with_limits_of(config: EpecConfig, mission: EpecConfig, keys: list[str]) -> EpecConfig:
    """``config`` with the mission's value of each of ``keys`` (a loosened limit put back)."""
    updates: dict[str, dict[str, Any]] = {}
    for key in keys:
        section, _, name = key.partition(".")
        updates.setdefault(section, {})[name] = limit_value(mission, key)
    return config.model_copy(update={
        section: getattr(config, section).model_copy(update=values)
        for section, values in updates.items()})


def config_from_json(text: str, *, what: str = "recorded configuration") -> EpecConfig:
    """A configuration from its canonical JSON (as the history records it)."""
    try:
        return EpecConfig.model_validate(json.loads(text))
    except (ValueError, ValidationError) as exc:
        raise ConfigError(f"{what} is not a valid configuration ({exc})") from exc


def config_json(config: EpecConfig) -> str:
    """The canonical JSON text :func:`config_sha256` hashes."""
    return json.dumps(config_to_dict(config), sort_keys=True, separators=(",", ":"))
