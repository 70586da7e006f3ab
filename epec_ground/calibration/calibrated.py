"""Using a calibration for a command (issue 15 item 5; SPEC §4 ``--calibration``).

The calibrated arm and cameras replace the nominal ones, and the designated target is
carried into the calibrated geometry through its stereo pixels: the operator designated it
in the downlinked pair, i.e. at the pixels where the nominal models of the sol's products
put ``position_m``; the calibrated cameras triangulate the same pixels
(:meth:`Calibrated.carry_target`).

A fresh observation gives the correction ``c = kinematic - vision`` through the calibrated
models (SPEC §1). The calibration predicts ``c = 0`` with covariance ``P + Q``: ``P`` its
fitted parameter covariance (determined directions only) pushed through ``c``, ``Q`` its
model inadequacy (``model_inadequacy`` of the file: what the parameters cannot explain,
:func:`~epec_ground.calibration.fit.estimate_inadequacy`); the measurement has covariance
``R`` (the detections' sigmas pushed through the triangulation, paper eq. 4). The command
point is ``d`` from the imaging pose and shares the fraction ``rho = exp(-d^2 / 2 L^2)`` of
the inadequacy (``L`` the file's ``correlation_length_m``). The command uses the best
linear estimate of the correction at the command pose (a Kalman update of the
prediction by the measurement)::

    c_used = (P + rho Q) (P + Q + R)^-1 c = K c,   cov = P + Q - K (P + rho Q)

so a noisy image cannot override a good model, nor a stale model a sharp image. The
squared Mahalanobis distance ``c^T (P + Q + R)^-1 c`` tests that they agree (the
``calibration_consistency`` check: beyond the chi-square(3) quantile of
``checks.calibration_consistency_p``, its false-alarm probability, the hardware has
changed). A sol is judged as a whole too (:func:`sol_consistency`): its pairs' corrections
stacked against their joint covariance, the pairs sharing ``P`` (the same fitted
parameters) and ``Q`` (by ``rho`` of their imaging poses), chi-square(3 n).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from epec_ground.base.chisquare import chi2_quantile
from epec_ground.base.errors import InputError
from epec_ground.calibration.error_model import ErrorModel
from epec_ground.calibration.fit import FitResult, vision_positions

#: Step (fraction of each parameter's sigma) of the finite differences of ``c``.
COV_STEP_FRACTION = 1e-3
#: Newton iterations and finite-difference step of :meth:`Calibrated.designation_pixels`.
DESIGNATION_ITERATIONS = 8
DESIGNATION_STEP_PX = 1e-4
#: Parameter Jacobians a ``Calibrated`` keeps (one per pair of a sol; a sol has tens).
JACOBIAN_CACHE_SIZE = 256


@dataclass(frozen=True)
class Fused:
    """A fresh correction combined with the calibrated prediction (module docstring)."""

    measured_m: np.ndarray      # c through the calibrated models (3,)
    used_m: np.ndarray          # P (P + R)^-1 c (3,)
    covariance_m2: np.ndarray   # of used_m (3, 3)
    prediction_cov_m2: np.ndarray   # P + Q (the calibrated prediction's)
    measurement_cov_m2: np.ndarray  # R
    mahalanobis2: float         # c^T (P + Q + R)^-1 c
    limit2: float               # chi-square(3) quantile at 1 - false_alarm_p
    false_alarm_p: float = 1e-3
    inadequacy_cov_m2: np.ndarray | None = None     # Q (inside prediction_cov_m2)
    correlation: float = 1.0    # rho: the share of Q the command pose has with the image

    @property
    def consistent(self) -> bool:
        return self.mahalanobis2 <= self.limit2

    @property
    def expected_m(self) -> float:
        """The size of disagreement the limit allows along ``c`` (metres)."""
        norm = float(np.linalg.norm(self.measured_m))
        if norm == 0.0:
            return float(np.sqrt(self.limit2 * np.trace(self.prediction_cov_m2
                                                        + self.measurement_cov_m2) / 3.0))
        u = self.measured_m / norm
        sigma = float(np.sqrt(u @ (self.prediction_cov_m2 + self.measurement_cov_m2) @ u))
        return float(np.sqrt(self.limit2)) * sigma

    def reason(self) -> str:
        """``"Mahalanobis² 55.2 > 16.3 (p = 0.001; disagreement 0.10 mm)"``: the statistic
        and its limit first."""
        sign = ">" if not self.consistent else "<="
        return (f"Mahalanobis² {self.mahalanobis2:.1f} {sign} {self.limit2:.1f} "
                f"(p = {self.false_alarm_p:g}; disagreement "
                f"{np.linalg.norm(self.measured_m) * 1e3:.2f} mm)")


class Calibrated:
    """The calibrated models of one calibration, and what a command needs from them.

    ``covariance`` is the fitted parameter covariance of the directions the data
    determined (P x P): the directions held at their prior move arm and cameras together
    and leave a command unchanged, so they do not enter ``P``. ``inadequacy_cov_m2`` (3, 3)
    is the model inadequacy ``Q`` (zero when None), ``correlation_length_m`` its ``L``.
    """

    def __init__(self, em: ErrorModel, delta: np.ndarray, covariance: np.ndarray, *,
                 inadequacy_cov_m2=None, correlation_length_m: float | None = None):
        self.em = em
        self.delta = np.asarray(delta, dtype=float)
        self.covariance = np.asarray(covariance, dtype=float)
        self.inadequacy_cov_m2 = (np.zeros((3, 3)) if inadequacy_cov_m2 is None
                                  else np.asarray(inadequacy_cov_m2, dtype=float).reshape(3, 3))
        self.correlation_length_m = (float(correlation_length_m) if correlation_length_m
                                     else float(em.priors.inadequacy_correlation_length_m))
        self.arm, self.left, self.right = em.apply(self.delta)
        self._jacobians: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    @classmethod
    def from_fit(cls, em: ErrorModel, result: FitResult, heldout=None) -> Calibrated:
        """The calibrated models of a fit; with its ``heldout`` validation
        (:class:`~epec_ground.calibration.fit.HeldOut`), its model inadequacy too."""
        q = None if heldout is None or heldout.inadequacy is None else heldout.inadequacy.cov_m2
        return cls(em, result.delta, result.determined_covariance, inadequacy_cov_m2=q)

    def correlation(self, imaged_m, command_m) -> float:
        """``rho = exp(-d^2 / 2 L^2)``: the share of the model inadequacy two points ``d``
        apart have in common (1 when either is unknown)."""
        if imaged_m is None or command_m is None:
            return 1.0
        d = float(np.linalg.norm(np.asarray(imaged_m, float) - np.asarray(command_m, float)))
        return float(np.exp(-0.5 * (d / self.correlation_length_m) ** 2))

    # ------------------------------------------------------------------ geometry
    def designation_pixels(self, position_m, nominal_left: Any = None,
                           nominal_right: Any = None) -> np.ndarray:
        """The stereo pixels (2, 2) a designated point came from.

        The point is the midpoint of the nominal rays of two matched pixels (paper eq. 4),
        and those rays need not meet (a nominal image-centre error opens a ray gap): its
        plain reprojection splits the gap between the eyes. The matched pixels are the ones
        whose nominal triangulation is ``position_m`` (3 equations) and whose rays through
        the calibrated cameras meet (1 equation: the signed gap is 0), solved by Newton's
        method from the reprojection."""
        left = nominal_left if nominal_left is not None else self.em.cameras["left"]
        right = nominal_right if nominal_right is not None else self.em.cameras["right"]
        p = np.asarray(position_m, dtype=float)
        x = np.concatenate([left.project(p)[0], right.project(p)[0]])

        def residual(xs):  # (K, 4) pixel sets -> (K, 4)
            px = xs.reshape(-1, 2, 2)
            mid = vision_positions(left, right, px)
            ol, dl = self.left.unproject(px[:, 0])
            orr, dr = self.right.unproject(px[:, 1])
            normal = np.cross(dl, dr)
            normal /= np.linalg.norm(normal, axis=1, keepdims=True)
            gap = np.einsum("ki,ki->k", orr - ol, normal)
            return np.column_stack([mid - p, gap])

        for _ in range(DESIGNATION_ITERATIONS):
            steps = np.eye(4) * DESIGNATION_STEP_PX
            values = residual(np.vstack([x, x + steps]))
            r0 = values[0]
            jac = ((values[1:] - r0) / DESIGNATION_STEP_PX).T
            dx = np.linalg.solve(jac, -r0)
            x = x + dx
            if not np.all(np.isfinite(x)):
                raise InputError("the designated target's pixels cannot be recovered (its "
                                 "rays do not meet through the calibrated cameras)")
            if np.max(np.abs(dx)) < 1e-9:
                break
        return x.reshape(2, 2)

    def carry_target(self, position_m, nominal_left: Any = None, nominal_right: Any = None,
                     pixels_px=None) -> np.ndarray:
        """The designated point in the calibrated geometry, (3,) metres: the calibrated
        triangulation of ``pixels_px`` (2, 2) left/right when the target was designated by
        pixels, else of :meth:`designation_pixels` (through the nominal models of the sol's
        products)."""
        if pixels_px is None:
            pixels_px = self.designation_pixels(position_m, nominal_left, nominal_right)
        pixels_px = np.asarray(pixels_px, dtype=float).reshape(1, 2, 2)
        point = vision_positions(self.left, self.right, pixels_px)[0]
        if not np.all(np.isfinite(point)):
            raise InputError("the designated target does not triangulate through the "
                             "calibrated cameras (outside an image, or rays that do not meet)")
        return point

    def kinematic_m(self, joints_rad, gravity=None, delta=None) -> np.ndarray:
        """Ring centre through the calibrated arm (sag with ``gravity``): (3,)."""
        delta = self.delta if delta is None else delta
        return self.em.ring_positions(delta, np.atleast_2d(joints_rad), gravity)[0]

    def correction_m(self, joints_rad, gravity, pixels_px) -> np.ndarray:
        """``kinematic - vision`` through the calibrated models (SPEC §1): (3,)."""
        pixels = np.asarray(pixels_px, float).reshape(1, 2, 2)
        vision = vision_positions(self.left, self.right, pixels)
        return self.kinematic_m(joints_rad, gravity) - vision[0]

    def predicted_pixels(self, joints_rad, gravity=None) -> np.ndarray:
        """The ring centre's pixels through the calibrated models: (2, 2) left/right."""
        return self.em.ring_pixels(self.delta, np.atleast_2d(joints_rad), gravity)[0]

    # ------------------------------------------------------------------ uncertainty
    def prediction_cov_m2(self, joints_rad, gravity, pixels_px) -> np.ndarray:
        """``P + Q``: the parameter covariance through ``c`` (central differences, free and
        determined parameters only) plus the model inadequacy, (3, 3)."""
        return self.parameter_cov_m2(joints_rad, gravity, pixels_px) + self.inadequacy_cov_m2

    def parameter_cov_m2(self, joints_rad, gravity, pixels_px) -> np.ndarray:
        """``P``: the fitted parameter covariance through ``c`` alone, (3, 3)."""
        free, jac = self.parameter_jacobian(joints_rad, gravity, pixels_px)
        return jac @ self.covariance[np.ix_(free, free)] @ jac.T

    def parameter_jacobian(self, joints_rad, gravity, pixels_px):
        """``(free, J)``: the indices of the fitted (free and determined) parameters and
        ``dc/d delta`` over them, (3, free.size), by central differences. Kept per pose and
        pixels: the pair's own check (:meth:`fuse`) and the sol-level test
        (:func:`sol_consistency`) ask for the same one, at 2 x free-count corrections."""
        key = b"|".join(np.asarray(v, dtype=float).tobytes() for v in
                        (joints_rad, np.nan if gravity is None else gravity, pixels_px))
        if key not in self._jacobians:
            if len(self._jacobians) >= JACOBIAN_CACHE_SIZE:
                self._jacobians.clear()
            free, jac = self._parameter_jacobian(joints_rad, gravity, pixels_px)
            free.flags.writeable = jac.flags.writeable = False    # shared by every caller
            self._jacobians[key] = free, jac
        return self._jacobians[key]

    def _parameter_jacobian(self, joints_rad, gravity, pixels_px):
        """Central differences of ``c = kinematic - vision``. A parameter moves either the
        arm or one eye's camera (:meth:`ErrorModel.eye_of`), so the half of ``c`` it leaves
        alone is computed once, not twice per parameter: the same bits as recomputing it."""
        free = np.flatnonzero(np.diag(self.covariance) > 0)
        jac = np.zeros((3, free.size))
        pixels = np.asarray(pixels_px, dtype=float).reshape(1, 2, 2)
        kinematic0 = self.kinematic_m(joints_rad, gravity)
        vision0 = vision_positions(self.left, self.right, pixels)[0]
        calibrated_cameras = {"left": self.left, "right": self.right}

        def correction(delta, eye):
            if eye is None:     # an arm parameter: the cameras are the calibrated ones
                return self.kinematic_m(joints_rad, gravity, delta) - vision0
            models = {**calibrated_cameras, eye: self.em.camera_errors(delta, eye).apply(
                self.em.cameras[eye])}
            return kinematic0 - vision_positions(models["left"], models["right"], pixels)[0]

        for col, k in enumerate(free):
            h = COV_STEP_FRACTION * self.em.prior_sigma[k]
            plus, minus = self.delta.copy(), self.delta.copy()
            plus[k] += h
            minus[k] -= h
            eye = self.em.eye_of(k)
            jac[:, col] = (correction(plus, eye) - correction(minus, eye)) / (2 * h)
        return free, jac

    def measurement_cov_m2(self, pixels_px, sigma_px) -> np.ndarray:
        """``R``: the detections' (2, 2) sigmas (per eye and axis) through the calibrated
        triangulation (central differences), (3, 3)."""
        pixels_px = np.asarray(pixels_px, dtype=float).reshape(2, 2)
        sigma = np.asarray(sigma_px, dtype=float).reshape(4)
        steps = np.eye(4).reshape(4, 2, 2) * 1e-3
        batch = np.concatenate([pixels_px + steps, pixels_px - steps])
        points = vision_positions(self.left, self.right, batch)
        jac = ((points[:4] - points[4:]) / 2e-3).T  # (3, 4)
        return (jac * sigma**2) @ jac.T

    def fuse(self, joints_rad, gravity, pixels_px, sigma_px, *, command_m=None,
             false_alarm_p: float | None = None) -> Fused:
        """The fresh correction combined with the calibrated prediction (module docstring):
        ``command_m`` the command point (None: the imaging pose itself, ``rho = 1``),
        ``false_alarm_p`` the consistency check's (default
        ``checks.calibration_consistency_p``'s default)."""
        if false_alarm_p is None:
            from epec_ground.config import ChecksConfig

            false_alarm_p = ChecksConfig().calibration_consistency_p
        c = self.correction_m(joints_rad, gravity, pixels_px)
        p = self.parameter_cov_m2(joints_rad, gravity, pixels_px)
        q = self.inadequacy_cov_m2
        r = self.measurement_cov_m2(pixels_px, sigma_px)
        rho = self.correlation(self.kinematic_m(joints_rad, gravity), command_m)
        total = p + q + r + np.eye(3) * 1e-18
        cross = p + rho * q                       # Cov[c at the command pose, measured c]
        gain = cross @ np.linalg.inv(total)
        used = gain @ c
        cov = p + q - gain @ cross.T
        cov = 0.5 * (cov + cov.T)
        m2 = float(c @ np.linalg.solve(total, c))
        return Fused(c, used, cov, p + q, r, m2, chi2_quantile(1 - false_alarm_p, 3),
                     float(false_alarm_p), q, rho)


@dataclass(frozen=True)
class SolConsistency:
    """The sol-level consistency test of one calibration (:func:`sol_consistency`)."""

    mahalanobis2: float     # r^T C^-1 r of the stacked corrections of the sol's pairs
    limit2: float           # chi-square(3 n) quantile at 1 - false_alarm_p
    pairs: int              # n
    false_alarm_p: float

    @property
    def dof(self) -> int:
        return 3 * self.pairs

    @property
    def consistent(self) -> bool:
        return self.mahalanobis2 <= self.limit2

    def reason(self) -> str:
        """``"sol-level Mahalanobis² 61.2 > 51.2 (chi-square 24 dof, p 0.001) over 8
        pairs"``: the statistic and its limit first."""
        sign = "<=" if self.consistent else ">"
        return (f"sol-level Mahalanobis² {self.mahalanobis2:.1f} {sign} {self.limit2:.1f} "
                f"(chi-square {self.dof} dof, p {self.false_alarm_p:g}) over {self.pairs} "
                "pairs")


def sol_consistency(pairs, false_alarm_p: float | None = None, *, minimum_pairs: int = 2
                    ) -> SolConsistency | None:
    """The consistency test of a whole sol against one calibration (issue 29 item 2): the
    fresh corrections ``c_i`` of its pairs, stacked (3 n), against their JOINT covariance
    ``C_ij = J_i P J_j^T + rho_ij Q + [i = j] R_i``: the pairs share the calibration's
    fitted parameters (``P``, through each pair's Jacobian ``J_i``) and its model
    inadequacy (``Q`` with the share ``rho_ij = exp(-d_ij^2 / 2 L^2)`` of two imaging poses
    ``d_ij`` apart, :meth:`Calibrated.correlation`); chi-square with ``3 n`` degrees of
    freedom at ``false_alarm_p`` (default ``checks.calibration_consistency_p``'s). A
    systematic change (another camera, a bent link) adds coherent residuals to every pair
    that a pair's own test misses one at a time.

    ``pairs``: ``(cal, joints_rad, gravity, pixels_px (2, 2), sigma_px (2, 2))`` of one
    calibration (each pair's :class:`Calibrated`, for its nominal cameras); None for fewer
    than ``minimum_pairs`` (two: a pair's own test is the whole test then; one: that
    pair's own test, ``pipeline.decide.calibration_contradictions``)."""
    pairs = list(pairs)
    if len(pairs) < max(1, minimum_pairs):
        return None
    if false_alarm_p is None:
        from epec_ground.config import ChecksConfig

        false_alarm_p = ChecksConfig().calibration_consistency_p
    n = len(pairs)
    cal0 = pairs[0][0]
    free = np.flatnonzero(np.diag(cal0.covariance) > 0)
    p_params = cal0.covariance[np.ix_(free, free)]
    c = np.zeros(3 * n)
    jac = np.zeros((3 * n, free.size))
    cov = np.zeros((3 * n, 3 * n))
    where = np.zeros((n, 3))
    for i, (cal, joints, gravity, px, sigma) in enumerate(pairs):
        rows = slice(3 * i, 3 * i + 3)
        c[rows] = cal.correction_m(joints, gravity, px)
        mine, jac_i = cal.parameter_jacobian(joints, gravity, px)
        if not np.array_equal(mine, free):
            raise InputError("the sol's pairs are not of one calibration (its fitted "
                             "parameters differ)")
        jac[rows] = jac_i
        cov[rows, rows] += cal.measurement_cov_m2(px, sigma)
        where[i] = cal.kinematic_m(joints, gravity)
    q = cal0.inadequacy_cov_m2
    d2 = np.sum((where[:, None, :] - where[None, :, :]) ** 2, axis=2)
    rho = np.exp(-0.5 * d2 / cal0.correlation_length_m ** 2)
    cov += jac @ p_params @ jac.T + np.kron(rho, q) + np.eye(3 * n) * 1e-18
    m2 = float(c @ np.linalg.solve(0.5 * (cov + cov.T), c))
    return SolConsistency(m2, chi2_quantile(1 - false_alarm_p, 3 * n), n,
                          float(false_alarm_p))


__all__ = ["Calibrated", "Fused", "SolConsistency", "sol_consistency"]
