"""One named function per command source (SPEC §4 ``correction.source``), each a statement
from small records of what it knows:

- :func:`fresh_uncertainty`: a single-shot EPEC command from this sol's pair, without a
  calibration: detection + locality, stated given the correction it measured
  (``evidence.given_correction``).
- :func:`history_uncertainty`: a command from an earlier sol's correction whose record has
  no pixels (before migration 5): locality from the earlier imaging pose; its detection
  noise is not known and left out. A record with pixels is stated as a fresh command from
  there (``command.command_uncertainty``).
- :func:`calibration_alone_uncertainty`: a command from the models alone (no image):
  nothing cancels, the whole model error at the command pose counts, with the whole model
  inadequacy of a calibration.
- :func:`fused_uncertainty`: a calibrated command whose correction is the fresh one fused
  with the calibration's prediction (``calibration.calibrated.Calibrated.fuse``;
  ``evidence.fused_terms``).

What is believed about the hardware is a :class:`HardwareBelief`: the prior (its term is
``locality``) or a calibration's fit (its term is ``calibration``: the models no longer
carry the prior's error, only the fit's, plus its model inadequacy, SPEC §8).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from camera_models import triangulate_pixels
from epec_ground.uncertainty.detection import VisionUncertainty, vision_covariance
from epec_ground.uncertainty.evidence import fused_terms, given_correction
from epec_ground.uncertainty.locality import (
    LocalitySensitivity,
    locality_sensitivity,
    parameter_covariance,
)
from epec_ground.uncertainty.statement import (
    PLACEMENT_PROBABILITY,
    PlacementUncertainty,
    UncertaintyError,
    _sym,
    combine,
)


@dataclass(frozen=True)
class CommandPose:
    """Where a command sends the tool: ``tool``, ``gravity`` (rover frame), the designated
    point ``designated_m`` (3,) and the command's joints ``joints_cmd_rad``."""

    tool: str
    gravity: Any
    designated_m: Any
    joints_cmd_rad: Any

    def kwargs(self) -> dict:
        """The pose keywords of ``locality.placement_error_function``."""
        return dict(tool=self.tool, gravity=self.gravity, designated_m=self.designated_m,
                    joints_cmd_rad=self.joints_cmd_rad)


@dataclass(frozen=True)
class StereoObservation:
    """The pair a correction was measured from: both eyes' models, detected centres
    (pixels) and their (2, 2) pixel covariances, and the arm's joints at the imaging pose."""

    left_model: Any
    right_model: Any
    left_px: Any
    right_px: Any
    left_cov_px2: Any
    right_cov_px2: Any
    joints_img_rad: Any


@dataclass(frozen=True)
class HardwareBelief:
    """The error model (``calibration.error_model.ErrorModel``), its parameters' mean ``delta0``
    (P,) and covariance ``cov_delta`` (P, P), the term they are reported as, and a
    calibration's model inadequacy (3, 3) with its correlation length (metres)."""

    error_model: Any
    delta0: np.ndarray
    cov_delta: np.ndarray
    term: str = "locality"
    inadequacy_cov_m2: np.ndarray | None = None
    inadequacy_length_m: float | None = None

    @classmethod
    def prior(cls, error_model, cov=None) -> HardwareBelief:
        """The prior about the nominal models: ``cov`` (P, P) or the error model's own."""
        return cls(error_model, np.zeros(len(error_model.names)),
                   parameter_covariance(error_model, cov))

    @classmethod
    def fitted(cls, error_model, delta, cov, inadequacy_cov_m2=None,
               inadequacy_length_m: float | None = None) -> HardwareBelief:
        """A calibration's fit: its deltas (the ground models are
        ``error_model.apply(delta)``), covariance and model inadequacy."""
        q = None if inadequacy_cov_m2 is None else _sym(np.asarray(inadequacy_cov_m2, float))
        return cls(error_model, np.asarray(delta, dtype=float),
                   parameter_covariance(error_model, cov), "calibration", q,
                   inadequacy_length_m)


@dataclass(frozen=True)
class FreshTerms:
    """The terms of a command from a pair, each source alone (before the correction's
    evidence), with the locality sensitivity and the vision uncertainty behind them."""

    terms: dict
    sensitivity: LocalitySensitivity
    vision: VisionUncertainty


def _sensitivity(belief: HardwareBelief, pose: CommandPose, joints_img_rad=None,
                 vision_m=None) -> LocalitySensitivity:
    return locality_sensitivity(
        belief.error_model, belief.delta0,
        np.sqrt(np.clip(np.diag(belief.cov_delta), 0, None)), joints_img_rad=joints_img_rad,
        vision_m=vision_m, **pose.kwargs())


def _model_term(belief: HardwareBelief, sens: LocalitySensitivity) -> np.ndarray:
    """The hardware's parameters through ``sens``, plus a calibration's whole inadequacy."""
    cov = sens.d_error @ belief.cov_delta @ sens.d_error.T
    if belief.inadequacy_cov_m2 is not None:
        cov = cov + belief.inadequacy_cov_m2    # nothing measured it: the whole inadequacy
    return cov


def _vision_point(pair: StereoObservation) -> np.ndarray:
    points, _gap, valid = triangulate_pixels(
        pair.left_model, pair.right_model, np.reshape(pair.left_px, (1, 2)),
        np.reshape(pair.right_px, (1, 2)), return_valid=True)
    if not np.all(valid):
        raise UncertaintyError("rays do not intersect in front of both cameras")
    return points[0]


def fresh_terms(belief: HardwareBelief, pose: CommandPose,
                pair: StereoObservation) -> FreshTerms:
    """Detection and the belief's term of a command corrected from ``pair``; the detection
    covariance inflated by the ray gap beyond what the detections and the belief predict
    (``detection.gap_inflation``). ``combine(terms)`` is the prior-predictive statement."""
    sens = _sensitivity(belief, pose, pair.joints_img_rad, _vision_point(pair))
    terms = {belief.term: _model_term(belief, sens)}
    vis = vision_covariance(pair.left_model, pair.right_model, pair.left_px, pair.right_px,
                            pair.left_cov_px2, pair.right_cov_px2,
                            gap_var_model_m2=float(sens.d_gap @ belief.cov_delta @ sens.d_gap))
    terms["detection"] = vis.cov_m2
    return FreshTerms(terms, sens, vis)


def fresh_uncertainty(belief: HardwareBelief, pose: CommandPose, pair: StereoObservation, *,
                      probability: float = PLACEMENT_PROBABILITY) -> PlacementUncertainty:
    """A single-shot EPEC command from ``pair`` with the prior ``belief``: detection +
    locality, the total given the correction it measured (``evidence.given_correction``)."""
    fresh = fresh_terms(belief, pose, pair)
    given = given_correction(belief.error_model, belief.delta0, belief.cov_delta,
                             fresh.sensitivity, fresh.vision.cov_m2,
                             vision_m=fresh.vision.point_m,
                             joints_img_rad=pair.joints_img_rad, **pose.kwargs())
    return combine(fresh.terms, detection_inflation=fresh.vision.inflation,
                   probability=probability, given=given)


def fused_uncertainty(belief: HardwareBelief, pose: CommandPose, pair: StereoObservation, *,
                      probability: float = PLACEMENT_PROBABILITY) -> PlacementUncertainty:
    """A calibrated command (``belief`` the calibration's fit) whose correction is the one
    measured from ``pair`` fused with the calibration's prediction
    (``evidence.fused_terms``); the inadequacy is shared between the imaging and the command
    point ``d`` apart in the fraction ``exp(-d^2 / 2 L^2)`` (``inadequacy_length_m`` ``L``).
    """
    fresh = fresh_terms(belief, pose, pair)
    model, q, rho = belief.error_model, belief.inadequacy_cov_m2, 1.0
    if q is not None and belief.inadequacy_length_m:   # imaging to command pose
        arm0 = model.apply(belief.delta0)[0]
        d = float(np.linalg.norm(
            np.asarray(arm0.forward(pose.joints_cmd_rad, tool=pose.tool,
                                    gravity=pose.gravity).position)
            - np.asarray(arm0.forward(pair.joints_img_rad, tool=pose.tool,
                                      gravity=pose.gravity).position)))
        rho = float(np.exp(-0.5 * (d / belief.inadequacy_length_m) ** 2))
    terms = dict(fresh.terms)
    terms.update(fused_terms(model, belief.delta0, belief.cov_delta, fresh.sensitivity,
                             fresh.vision.cov_m2, inadequacy_cov_m2=q, correlation=rho,
                             **pose.kwargs()))
    return combine(terms, detection_inflation=fresh.vision.inflation, probability=probability)


def history_uncertainty(belief: HardwareBelief, pose: CommandPose, joints_img_rad, vision_m,
                        *, probability: float = PLACEMENT_PROBABILITY) -> PlacementUncertainty:
    """A command from an earlier correction measured at ``joints_img_rad`` (vision position
    ``vision_m``) without its pixels: the belief's term from that pose, no detection term."""
    sens = _sensitivity(belief, pose, joints_img_rad, vision_m)
    return combine({belief.term: _model_term(belief, sens)}, probability=probability)


def calibration_alone_uncertainty(belief: HardwareBelief, pose: CommandPose, *,
                                  probability: float = PLACEMENT_PROBABILITY
                                  ) -> PlacementUncertainty:
    """A command from the models alone (no image): the whole model error at the command
    pose (and a calibration's whole inadequacy)."""
    return combine({belief.term: _model_term(belief, _sensitivity(belief, pose))},
                   probability=probability)
