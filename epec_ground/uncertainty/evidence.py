"""What a measured correction tells about the hardware: the single-shot command stated
given the correction it measured (:func:`given_correction`), and the fused command's terms
(:func:`fused_terms`: the fresh correction combined with the calibrated prediction,
including the calibration's model inadequacy ``Q`` that a fresh image does not measure).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from epec_ground.base.chisquare import chi2_quantile
from epec_ground.uncertainty.locality import locality_sensitivity
from epec_ground.uncertainty.statement import UncertaintyError, _sym

#: A measured correction whose whitened square exceeds this (chi-square-3 at 99.9 %) is not
#: explained by the statement's prior and is not used as evidence (:func:`given_correction`).
CORRECTION_CHI2_LIMIT = chi2_quantile(0.999, 3)


@dataclass(frozen=True)
class GivenCorrection:
    """The final error of an EPEC command given the correction it measured (see
    :func:`given_correction`): its conditional mean ``mean_m`` (3,) and covariance
    ``cov_m2`` (3, 3), and how probable the measured correction was under the statement's
    prior (``mahalanobis2``, its whitened square; ``used`` False when it was improbable, and
    the statement is then the prior's)."""

    mean_m: np.ndarray
    cov_m2: np.ndarray
    mahalanobis2: float
    used: bool

    @property
    def second_moment_m2(self) -> np.ndarray:
        """``E[e e^T | correction]`` about the target: covariance plus the mean's outer
        product."""
        return _sym(self.cov_m2 + np.outer(self.mean_m, self.mean_m))


def given_correction(error_model, delta0, cov_delta, sens_epec, vision_cov, *, vision_m,
                     joints_img_rad, tool, gravity, designated_m, joints_cmd_rad,
                     limit: float = CORRECTION_CHI2_LIMIT) -> GivenCorrection:
    """The final error of a single-shot EPEC command conditioned on the correction it
    measured (the measured correction is evidence about the hardware, as the ray gap is).

    With hardware ``delta ~ N(0, P)`` about ``delta0`` and the vision noise ``n ~ N(0, R)``,
    the pair sees ``y = vision - kinematic = J delta + n`` (``J = d(e_arm(q_img) +
    e_tri(vision)) / d delta``: the error the correction cancels, :func:`fused_terms`'s
    ``J_img``) and the command lands ``e = L delta - n`` from the target (``L`` the
    locality Jacobian, :func:`placement_error_function`). Jointly Gaussian, so given ``y``:

        E[e | y]   = (L P J^T - R) S^-1 y,           S = J P J^T + R
        Cov[e | y] = L P L^T + R - (L P J^T - R) S^-1 (L P J^T - R)^T.

    The part of the locality error that the measured correction predicts becomes a mean,
    the rest stays spread; at the target (``L ~ 0``) it is the detection noise, as before.
    A correction the prior does not explain (``y^T S^-1 y`` above ``limit``, chi-square-3 at
    99.9 %) is not used: the model error is then not the prior's, and the statement falls
    back to the prior-predictive sum of the terms.
    """
    _, j_img = _imaged_jacobian(error_model, delta0, cov_delta, sens_epec, tool=tool,
                                gravity=gravity, designated_m=designated_m,
                                joints_cmd_rad=joints_cmd_rad)
    arm0 = error_model.apply(np.asarray(delta0, dtype=float))[0]
    kinematic = np.asarray(arm0.forward(np.asarray(joints_img_rad, dtype=float), tool=tool,
                                        gravity=gravity).position, dtype=float)
    return condition_on_correction(np.asarray(vision_m, dtype=float).reshape(3) - kinematic,
                                   sens_epec.d_error, j_img, cov_delta, vision_cov, limit)


def condition_on_correction(y_m, locality, imaged, cov_delta, vision_cov,
                            limit: float = CORRECTION_CHI2_LIMIT) -> GivenCorrection:
    """The linear-Gaussian conditioning of :func:`given_correction`: ``e = L d - n`` given
    ``y = J d + n``, ``d ~ N(0, cov_delta)``, ``n ~ N(0, vision_cov)``; ``locality`` is
    ``L`` (3, P), ``imaged`` is ``J`` (3, P), ``y_m`` the measured ``vision - kinematic``."""
    y = np.asarray(y_m, dtype=float).reshape(3)
    p = np.asarray(cov_delta, dtype=float)
    r = _sym(np.asarray(vision_cov, dtype=float))
    s = _sym(imaged @ p @ imaged.T + r)
    cross = locality @ p @ imaged.T - r                    # Cov[e, y]
    try:
        s_inv_y = np.linalg.solve(s, y)
        gain = np.linalg.solve(s, cross.T).T               # Cov[e, y] S^-1
    except np.linalg.LinAlgError as exc:
        raise UncertaintyError("the measured correction's covariance is singular") from exc
    prior_cov = _sym(locality @ p @ locality.T + r)
    mahalanobis2 = float(y @ s_inv_y)
    if not np.isfinite(mahalanobis2) or mahalanobis2 > limit:
        return GivenCorrection(np.zeros(3), prior_cov, mahalanobis2, used=False)
    cov = _sym(prior_cov - gain @ cross.T)
    lam, vec = np.linalg.eigh(cov)
    cov = _sym((vec * np.clip(lam, 0.0, None)) @ vec.T)    # rounding below zero
    return GivenCorrection(gain @ y, cov, mahalanobis2, used=True)


def _imaged_jacobian(error_model, delta0, cov_delta, sens_epec, **pose):
    """``(J_alone, J_img)``: the error of the command from the models alone (nothing
    cancels) and the error a fresh correction measures, ``J_img = J_alone - J_epec``."""
    alone = locality_sensitivity(error_model, delta0,
                                 np.sqrt(np.clip(np.diag(cov_delta), 0, None)), **pose)
    return alone, alone.d_error - sens_epec.d_error


def fused_terms(error_model, delta0, cov_delta, sens_epec, vision_cov, *,
                 inadequacy_cov_m2=None, correlation: float = 1.0, **pose) -> dict:
    """Terms of a command whose correction is the fresh one combined with the calibrated
    prediction (``calibration.calibrated.Calibrated.fuse``): ``used = K c`` with
    ``K = (P + rho Q) (P + Q + R)^-1``, ``P = J_img S J_img^T`` the prediction's, ``Q`` the
    model inadequacy (``rho`` of it shared by the imaging and the command pose) and ``R`` the
    vision covariance. With ``J_alone`` the error of the command from the calibration alone
    and ``J_img = J_alone - J_epec`` the error the fresh correction measures, the final error
    is ``(J_alone - K J_img) delta + (u_cmd - K u_img) - K noise``, the inadequacy part of
    covariance ``(rho I - K) Q (rho I - K)^T + (1 - rho^2) Q``."""
    alone, j_img = _imaged_jacobian(error_model, delta0, cov_delta, sens_epec, **pose)
    q = np.zeros((3, 3)) if inadequacy_cov_m2 is None else np.asarray(inadequacy_cov_m2, float)
    rho = float(correlation)
    p = j_img @ cov_delta @ j_img.T
    gain = (p + rho * q) @ np.linalg.inv(p + q + vision_cov + np.eye(3) * 1e-18)
    g = alone.d_error - gain @ j_img
    shared = rho * np.eye(3) - gain
    inadequacy = shared @ q @ shared.T + (1.0 - rho ** 2) * q
    return {"calibration": _sym(g @ cov_delta @ g.T + inadequacy),
            "detection": gain @ vision_cov @ gain.T}
