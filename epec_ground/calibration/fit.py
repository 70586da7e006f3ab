"""The calibration fit: a bundle adjustment of arm + stereo rig to the ring detections of the
mission history (SPEC §8; paper §6 "combining EPEC with an in situ calibration").

Every accepted observation is a pixel measurement, in both eyes, of the ring centre (the MB
tool origin) at known encoder angles and gravity. The residual of eye ``e`` is

    r = (pixel_model(delta; q, g) - pixel_detected) / sigma_detected       (per axis)

through :class:`~epec_ground.calibration.error_model.ErrorModel`, plus one prior row
``delta_j / prior_sigma_j`` per free parameter (the nominal calibration's accuracy as a
regularization). ``scipy.optimize.least_squares`` minimizes the sum of a robust loss
(``soft_l1``, ``huber``, or the redescending ``cauchy`` started from the ``soft_l1``
solution; scale in detection sigmas) of the data rows and the plain squares of the prior
rows, with the analytic Jacobian of the model (all observations at once).

Identifiability. The data-only Jacobian, rows in detection sigmas and columns in prior
sigmas, has singular values ``s_i``: a direction with ``s_i`` below
``min_singular_value`` is constrained by the data less than by the prior. Those directions
are not excited; the fit is restricted to the excited subspace (found at the nominal
models), so the others stay exactly at their prior, and they are listed with their leading
parameters. The condition number is that of the excited directions.

Validation: leave-one-sol-out (:func:`leave_one_sol_out`). Each fold refits without one sol
and predicts that sol's pixels and, through its calibrated cameras, its vision positions
(paper eq. 4) against its calibrated kinematic positions; the held-out errors of the nominal
models are measured the same way. They decide ``usable``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from epec_ground.base.chisquare import chi2_quantile
from epec_ground.base.errors import InputError
from epec_ground.calibration.error_model import ErrorModel
from epec_ground.config import CalibrationConfig

#: Largest number of leave-one-sol-out folds; more sols are grouped (consecutive sols).
MAX_FOLDS = 12
#: Step (fraction of each parameter's prior sigma) of the finite differences of ``c``.
CORRECTION_STEP_FRACTION = 1e-3
#: A held-out correction whose whitened square exceeds this quantile of chi-square(3) is
#: not used to estimate the model inadequacy (a wrong match, not the model).
INADEQUACY_TRIM_P = 1e-4
#: EM iterations of :func:`estimate_inadequacy` (and the relative change that stops them).
INADEQUACY_ITERATIONS = 200
INADEQUACY_TOLERANCE = 1e-6


@dataclass(frozen=True)
class CalibrationData:
    """Accepted ring observations of one vehicle, as arrays (the fit's only input).

    ``joints_rad`` (N, 5) encoder angles; ``gravity`` (N, 3) unit vectors (NaN rows:
    unknown); ``pixels_px`` (N, 2, 2) detected centres (observation, eye left/right, x/y);
    ``sigma_px`` (N, 2, 2) their 1-sigma (NaN: not recorded); ``sols`` (N,);
    ``product_ids`` N pairs (left, right) naming each observation; ``serial_numbers`` the
    camera units (left, right) that took them (``INSTRUMENT_SERIAL_NUMBER``; None where
    the label did not say; empty: none known); ``camera`` the camera that took them all
    (``FRONT_HAZCAM``; None: not recorded).
    """

    vehicle: str
    sols: np.ndarray
    joints_rad: np.ndarray
    gravity: np.ndarray
    pixels_px: np.ndarray
    sigma_px: np.ndarray
    product_ids: tuple[tuple[str, str], ...] = ()
    serial_numbers: tuple[tuple[str | None, str | None], ...] = ()
    camera: str | None = None

    def __post_init__(self):
        n = len(self.sols)
        for name, shape in (("joints_rad", (n, 5)), ("gravity", (n, 3)),
                            ("pixels_px", (n, 2, 2)), ("sigma_px", (n, 2, 2))):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != shape:
                raise InputError(f"calibration data: {name} must have shape {shape}, got "
                                 f"{arr.shape}")
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "sols", np.asarray(self.sols, dtype=int))
        if not np.all(np.isfinite(self.joints_rad)) or not np.all(np.isfinite(self.pixels_px)):
            raise InputError("calibration data: joint angles and pixels must be finite")
        if self.product_ids and len(self.product_ids) != n:
            raise InputError("calibration data: one product id pair per observation")
        if self.serial_numbers and len(self.serial_numbers) != n:
            raise InputError("calibration data: one camera unit pair per observation")

    def __len__(self) -> int:
        return len(self.sols)

    def subset(self, mask) -> CalibrationData:
        """The observations where ``mask`` is True (or at the given indices)."""
        idx = np.arange(len(self))[mask]
        ids = tuple(self.product_ids[i] for i in idx) if self.product_ids else ()
        units = tuple(self.serial_numbers[i] for i in idx) if self.serial_numbers else ()
        return CalibrationData(self.vehicle, self.sols[idx], self.joints_rad[idx],
                               self.gravity[idx], self.pixels_px[idx], self.sigma_px[idx], ids,
                               units, self.camera)

    def camera_units(self) -> dict[str, list[str]]:
        """The camera units each eye's images were taken by, sorted (eyes with none known
        left out): what a calibration is tied to besides the nominal models (SPEC §8)."""
        units = {eye: sorted({pair[k] for pair in self.serial_numbers if pair[k] is not None})
                 for k, eye in enumerate(("left", "right"))}
        return {eye: found for eye, found in units.items() if found}

    def sigmas(self, default_px: float) -> np.ndarray:
        """Detection sigmas with ``default_px`` where none was recorded (N, 2, 2)."""
        sigma = np.where(np.isfinite(self.sigma_px) & (self.sigma_px > 0), self.sigma_px,
                         default_px)
        return sigma

    @property
    def sol_list(self) -> list[int]:
        return sorted({int(s) for s in self.sols})


@dataclass(frozen=True)
class Identifiability:
    """What the data determine (module docstring)."""

    singular_values: np.ndarray          # data-only, prior units, descending
    excited: int                         # directions with s >= min_singular_value
    condition_number: float              # of the excited directions (inf when none)
    basis: np.ndarray                    # (P_free, excited) the excited directions
    weak_directions: tuple[dict, ...]    # {"singular_value", "parameters": {name: weight}}
    undetermined: tuple[str, ...]        # parameters whose sigma stays > ratio x prior


@dataclass(frozen=True)
class FitResult:
    """One fit: the deltas, their covariance, residuals and identifiability."""

    delta: np.ndarray                    # (P,)
    covariance: np.ndarray               # (P, P), zero rows/cols for held parameters
    determined_covariance: np.ndarray    # (P, P), the excited directions' part only
    identifiability: Identifiability
    rms_px: float                        # unweighted pixel residual, both eyes and axes
    nominal_rms_px: float
    inlier_fraction: float               # data rows inside the robust loss' scale
    iterations: int
    cost: float
    success: bool
    message: str
    elapsed_s: float
    residuals_px: np.ndarray = field(repr=False)   # (N, 2, 2) model - detected

    @property
    def sigma(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))


def _loss(kind: str, n_data: int):
    """A least_squares loss: robust ``kind`` on the first ``n_data`` rows, squares after."""
    if kind == "linear":
        return "linear"

    def rho(z):
        out = np.empty((3, z.size))
        out[0], out[1], out[2] = z, 1.0, 0.0
        zd = z[:n_data]
        if kind == "soft_l1":
            t = 1.0 + zd
            out[0, :n_data] = 2.0 * (np.sqrt(t) - 1.0)
            out[1, :n_data] = t ** -0.5
            out[2, :n_data] = -0.5 * t ** -1.5
        elif kind == "cauchy":
            t = 1.0 + zd
            out[0, :n_data] = np.log1p(zd)
            out[1, :n_data] = 1.0 / t
            out[2, :n_data] = -1.0 / t ** 2
        else:  # huber
            big = zd > 1.0
            out[0, :n_data] = np.where(big, 2.0 * np.sqrt(zd) - 1.0, zd)
            out[1, :n_data] = np.where(big, zd ** -0.5, 1.0)
            out[2, :n_data] = np.where(big, -0.5 * zd ** -1.5, 0.0)
        return out

    return rho


def _weights(kind: str, z: np.ndarray) -> np.ndarray:
    """rho'(z) of the robust loss (z = squared residual / scale^2): IRLS weights."""
    if kind == "soft_l1":
        return (1.0 + z) ** -0.5
    if kind == "huber":
        return np.where(z > 1.0, np.maximum(z, 1e-300) ** -0.5, 1.0)
    if kind == "cauchy":
        return 1.0 / (1.0 + z)
    return np.ones_like(z)


class _Problem:
    """The weighted residual function and its Jacobian over the free parameters."""

    def __init__(self, em: ErrorModel, data: CalibrationData, config: CalibrationConfig):
        self.em, self.data, self.config = em, data, config
        self.free = np.flatnonzero(em.free)
        self.scale = em.prior_sigma[self.free]
        self.inv_sigma = 1.0 / data.sigmas(config.default_sigma_px)
        self.n_data = 4 * len(data)
        self.d_deflection = em.deflection_jacobian(em.zeros(), data.joints_rad, data.gravity)

    def delta(self, x: np.ndarray) -> np.ndarray:
        delta = self.em.zeros()
        delta[self.free] = x * self.scale
        return delta

    def data_residuals(self, x: np.ndarray, jacobian: bool):
        px, jac = self.em.ring_pixels_jacobian(self.delta(x), self.data.joints_rad,
                                               self.data.gravity, jacobian=jacobian,
                                               d_deflection=self.d_deflection)
        r = ((px - self.data.pixels_px) * self.inv_sigma).reshape(-1)
        if not jacobian:
            return r, None
        j = (jac[..., self.free] * self.inv_sigma[..., None]).reshape(self.n_data, -1)
        return r, j * self.scale


def _svd_basis(j_data: np.ndarray, config: CalibrationConfig
               ) -> tuple[np.ndarray, np.ndarray, int]:
    # singular values and right vectors from the (P, P) normal matrix: cheap for any N
    eigval, eigvec = np.linalg.eigh(j_data.T @ j_data)
    order = np.argsort(eigval)[::-1]
    sv = np.sqrt(np.clip(eigval[order], 0.0, None))
    excited = int(np.sum(sv >= config.min_singular_value))
    return sv, eigvec[:, order], excited


def _weak_directions(sv, v, excited, names, count: int = 4) -> tuple[dict, ...]:
    out = []
    for i in range(excited, v.shape[1]):
        vec = v[:, i]
        order = np.argsort(-np.abs(vec))[:count]
        out.append({"singular_value": float(sv[i]),
                    "parameters": {names[k]: round(float(vec[k]), 4) for k in order
                                   if abs(vec[k]) >= 0.05}})
    return tuple(out)


def fit(em: ErrorModel, data: CalibrationData, config: CalibrationConfig | None = None, *,
        x0: np.ndarray | None = None, generic: bool = False) -> FitResult:
    """Fit the error model to ``data`` (module docstring).

    ``generic=True`` is the baseline of ``benchmarks/bench_calibration.py``: the same problem
    with no subspace restriction and ``least_squares``' own finite-difference Jacobian.
    """
    config = config or em.priors
    if len(data) == 0:
        raise InputError("calibration data: no observations")
    start = time.perf_counter()
    prob = _Problem(em, data, config)
    free_names = [em.names[k] for k in prob.free]
    r0, j0 = prob.data_residuals(np.zeros(prob.free.size), True)
    if not np.all(np.isfinite(r0)):
        raise InputError("calibration data: the nominal models do not image every "
                         "observation's ring centre (NaN prediction)")
    sv, v, excited = _svd_basis(j0, config)
    basis = v[:, :excited] if not generic else np.eye(prob.free.size)
    f_scale = config.loss_scale_sigmas

    def fun(y):
        r, _ = prob.data_residuals(basis @ y, False)
        return np.concatenate([r, y])

    def jac(y):
        _r, j = prob.data_residuals(basis @ y, True)
        return np.vstack([j @ basis, np.eye(basis.shape[1])])

    y0 = np.zeros(basis.shape[1]) if x0 is None else basis.T @ (
        np.asarray(x0, dtype=float)[prob.free] / prob.scale)
    if basis.shape[1] == 0:
        y, nfev, cost, ok, msg = y0, 0, float(0.5 * r0 @ r0), True, "nothing excited"
    else:
        # a redescending loss (cauchy) starts from the convex soft_l1 solution: from the
        # nominal models every residual may look like an outlier
        stages = ["soft_l1", "cauchy"] if config.loss == "cauchy" else [config.loss]
        y, nfev = y0, 0
        for kind in stages:
            sol = least_squares(fun, y, jac="2-point" if generic else jac,
                                loss=_loss(kind, prob.n_data), f_scale=f_scale,
                                method="trf", x_scale=1.0,
                                max_nfev=config.max_iterations * (10 if generic else 1),
                                xtol=1e-12, ftol=1e-12, gtol=1e-12)
            y, nfev = sol.x, nfev + int(sol.nfev)
        cost, ok, msg = float(sol.cost), bool(sol.success), str(sol.message)
    x = basis @ y
    r, j = prob.data_residuals(x, True)
    z = (r / f_scale) ** 2
    w = _weights(config.loss, z)
    # covariance in prior units: excited subspace from the robust Gauss-Newton normal
    # matrix, the rest at the prior; scaled up by the residual variance when it exceeds 1
    jb = j @ basis
    normal = jb.T @ (w[:, None] * jb) + np.eye(basis.shape[1])
    dof = max(prob.n_data - basis.shape[1], 1)
    s2 = max(1.0, float(np.sum(w * r * r)) / dof)
    cov_y = np.linalg.inv(normal) * s2 if basis.shape[1] else np.zeros((0, 0))
    rest = np.eye(prob.free.size) - basis @ basis.T
    cov_x = basis @ cov_y @ basis.T + rest
    cov = np.zeros((em.size, em.size))
    cov[np.ix_(prob.free, prob.free)] = cov_x * np.outer(prob.scale, prob.scale)
    determined = np.zeros((em.size, em.size))
    determined[np.ix_(prob.free, prob.free)] = (basis @ cov_y @ basis.T
                                                * np.outer(prob.scale, prob.scale))
    ratio = np.sqrt(np.clip(np.diag(cov_x), 0, None))
    undetermined = tuple(n for n, rr in zip(free_names, ratio) if rr > config.undetermined_ratio)
    excited_sv = sv[:excited]
    cond = float(excited_sv[0] / excited_sv[-1]) if excited else float("inf")
    ident = Identifiability(sv, excited, cond, v[:, :excited],
                            _weak_directions(sv, v, excited, free_names), undetermined)
    delta = prob.delta(x)
    residual_px = em.ring_pixels(delta, data.joints_rad, data.gravity) - data.pixels_px
    nominal_px = r0.reshape(-1, 2, 2) / prob.inv_sigma
    return FitResult(
        delta=delta, covariance=cov, determined_covariance=determined,
        identifiability=ident,
        rms_px=float(np.sqrt(np.mean(residual_px ** 2))),
        nominal_rms_px=float(np.sqrt(np.mean(nominal_px ** 2))),
        inlier_fraction=float(np.mean(z <= 1.0)), iterations=nfev, cost=cost, success=ok,
        message=msg, elapsed_s=time.perf_counter() - start, residuals_px=residual_px)


# --------------------------------------------------------------------------------------------
# vision positions and validation
# --------------------------------------------------------------------------------------------


def vision_positions(left_model, right_model, pixels_px: np.ndarray) -> np.ndarray:
    """Triangulated ring centres (paper eq. 4, ``camera_models.triangulate_pixels``) of
    (N, 2, 2) stereo pixels: (N, 3)."""
    from camera_models import triangulate_pixels

    points, _gap = triangulate_pixels(left_model, right_model, pixels_px[:, 0],
                                      pixels_px[:, 1])
    return np.asarray(points, dtype=float)


def position_errors_m(em: ErrorModel, delta: np.ndarray, data: CalibrationData) -> np.ndarray:
    """|kinematic - vision| (the correction vector's length, SPEC §1) of each observation
    through the models of ``delta``: (N,) metres (NaN where the rays do not meet)."""
    arm, left, right = em.apply(delta)
    kinematic = em.ring_positions(delta, data.joints_rad, data.gravity)
    vision = vision_positions(left, right, data.pixels_px)
    return np.linalg.norm(kinematic - vision, axis=1)


def correction_jacobians(em: ErrorModel, delta: np.ndarray, data: CalibrationData,
                         columns=None):
    """``c = kinematic - vision`` (N, 3) of every observation through the models of
    ``delta``, its Jacobian over the parameters ``columns`` (N, 3, K; central differences,
    step :data:`CORRECTION_STEP_FRACTION` of each prior sigma; default: the free ones) and
    over the four detected pixel coordinates (N, 3, 4; left x, y, right x, y)."""
    delta = np.asarray(delta, dtype=float)
    columns = np.flatnonzero(em.free) if columns is None else np.asarray(columns, dtype=int)

    def corrections(d, px):
        _arm, left, right = em.apply(d)
        return em.ring_positions(d, data.joints_rad, data.gravity) - vision_positions(
            left, right, px)

    c = corrections(delta, data.pixels_px)
    d_delta = np.zeros((len(data), 3, columns.size))
    for col, k in enumerate(columns):
        h = CORRECTION_STEP_FRACTION * em.prior_sigma[k]
        plus, minus = delta.copy(), delta.copy()
        plus[k] += h
        minus[k] -= h
        d_delta[:, :, col] = (corrections(plus, data.pixels_px)
                              - corrections(minus, data.pixels_px)) / (2 * h)
    _arm, left, right = em.apply(delta)
    d_px = np.zeros((len(data), 3, 4))
    for i in range(4):
        step = np.zeros((2, 2))
        step.reshape(4)[i] = 1e-3
        d_px[:, :, i] = -(vision_positions(left, right, data.pixels_px + step)
                          - vision_positions(left, right, data.pixels_px - step)) / 2e-3
    return c, d_delta, d_px


def correction_covariances(em: ErrorModel, delta: np.ndarray, covariance: np.ndarray,
                           data: CalibrationData, default_sigma_px: float):
    """``(c, A)``: the corrections (N, 3) through the models of ``delta`` and their
    covariance (N, 3, 3) if the model held: the parameter ``covariance`` (P, P) and the
    detections' sigmas (``default_sigma_px`` where none was recorded) pushed through ``c``."""
    columns = np.flatnonzero(np.diag(covariance) > 0)
    c, d_delta, d_px = correction_jacobians(em, delta, data, columns)
    sub = covariance[np.ix_(columns, columns)]
    a = np.einsum("nik,kl,njl->nij", d_delta, sub, d_delta)
    var_px = data.sigmas(default_sigma_px).reshape(len(data), 4) ** 2
    a += np.einsum("nik,nk,njk->nij", d_px, var_px, d_px)
    return c, 0.5 * (a + a.transpose(0, 2, 1))


@dataclass(frozen=True)
class Inadequacy:
    """What the fitted parameters cannot explain (module docstring): ``cov_m2`` (3, 3),
    rover frame, added to every covariance derived from the calibration; the held-out
    corrections it came from (``used`` of ``observations``) and their mean whitened square
    per degree of freedom before (``chi2_per_dof_without``) and after it (about 1)."""

    cov_m2: np.ndarray
    observations: int
    used: int
    chi2_per_dof_without: float
    chi2_per_dof: float

    @property
    def p95_m(self) -> float:
        from epec_ground.uncertainty import radial_quantile

        return radial_quantile(self.cov_m2)


def _whitened2(c: np.ndarray, cov: np.ndarray) -> np.ndarray:
    return np.einsum("ni,ni->n", c, np.linalg.solve(cov, c[..., None])[..., 0])


def estimate_inadequacy(c_m: np.ndarray, a_m2: np.ndarray,
                        trim_p: float = INADEQUACY_TRIM_P) -> Inadequacy:
    """Maximum-likelihood ``Q`` with ``c_i ~ N(0, A_i + Q)`` (``c_m`` (N, 3), ``a_m2``
    (N, 3, 3)): the EM iteration of a random effect ``u_i ~ N(0, Q)``, ``c_i = u_i + e_i``,

        Q <- mean_i [Q - Q S_i^-1 Q + (Q S_i^-1 c_i)(Q S_i^-1 c_i)^T],   S_i = A_i + Q,

    over the corrections whose whitened square ``c_i^T S_i^-1 c_i`` stays within the
    ``1 - trim_p`` quantile of chi-square(3) (re-chosen every iteration, from a robust
    start). Non-finite rows are left out."""
    c = np.asarray(c_m, dtype=float).reshape(-1, 3)
    a = np.asarray(a_m2, dtype=float).reshape(-1, 3, 3)
    ok = np.all(np.isfinite(c), axis=1) & np.all(np.isfinite(a), axis=(1, 2))
    c, a = c[ok], a[ok]
    n = len(c)
    if n == 0:
        return Inadequacy(np.zeros((3, 3)), int(ok.size), 0, float("nan"), float("nan"))
    floor = 1e-6 * np.mean(np.trace(a, axis1=1, axis2=2)) / 3.0 + 1e-18
    without = float(np.mean(_whitened2(c, a + floor * np.eye(3))) / 3.0)
    limit = chi2_quantile(1.0 - trim_p, 3)
    # start from above (Q = 0 is a fixed point of EM): the median squared correction per
    # axis (chi-square(1) median 0.455), at least the mean covariance if the model held
    a_diag = np.mean(a[:, [0, 1, 2], [0, 1, 2]], axis=0)
    q = np.diag(np.maximum(np.median(c ** 2, axis=0) / 0.455, a_diag))
    keep = np.ones(n, dtype=bool)
    for _ in range(INADEQUACY_ITERATIONS):
        s = a + q
        keep = _whitened2(c, s) <= limit
        if keep.sum() < 4:
            keep = np.ones(n, dtype=bool)
        s_k, c_k = s[keep], c[keep]
        s_inv = np.linalg.inv(s_k)
        qs = q @ s_inv                                   # (K, 3, 3) Q S^-1
        mean_u = np.einsum("kij,kj->ki", qs, c_k)
        new = np.mean(q - qs @ q + mean_u[:, :, None] * mean_u[:, None, :], axis=0)
        new = 0.5 * (new + new.T)
        lam, vec = np.linalg.eigh(new)
        new = (vec * np.clip(lam, floor, None)) @ vec.T
        change = np.max(np.abs(new - q)) / max(np.max(np.abs(new)), 1e-30)
        q = new
        if change < INADEQUACY_TOLERANCE:
            break
    after = float(np.mean(_whitened2(c[keep], (a + q)[keep])) / 3.0)
    return Inadequacy(q, int(ok.size), int(keep.sum()), without, after)


@dataclass(frozen=True)
class HeldOut:
    """Leave-one-sol-out figures: calibrated and nominal, in px and metres; the held-out
    corrections through each fold's calibration with their covariance if the model held
    (``corrections_m`` (N, 3), ``correction_cov_m2`` (N, 3, 3)) and the model inadequacy
    they show (:func:`estimate_inadequacy`)."""

    folds: tuple[tuple[int, ...], ...]
    rms_px: float
    nominal_rms_px: float
    error_m: float                # mean |kinematic - vision| of held-out observations
    nominal_error_m: float
    per_sol: tuple[dict, ...]     # {"sol", "rms_px", "nominal_rms_px", "error_m", ...}
    residuals_px: np.ndarray = field(repr=False)   # (N, 2, 2) held-out predictions - detected
    corrections_m: np.ndarray | None = field(default=None, repr=False)
    correction_cov_m2: np.ndarray | None = field(default=None, repr=False)
    inadequacy: Inadequacy | None = None


def _folds(sols: list[int], max_folds: int) -> list[tuple[int, ...]]:
    if len(sols) <= max_folds:
        return [(s,) for s in sols]
    groups = np.array_split(np.asarray(sols), max_folds)
    return [tuple(int(s) for s in g) for g in groups]


def leave_one_sol_out(em: ErrorModel, data: CalibrationData, full: FitResult | None = None,
                      config: CalibrationConfig | None = None,
                      max_folds: int = MAX_FOLDS) -> HeldOut:
    """Refit without each sol (group of sols), predict it (module docstring)."""
    config = config or em.priors
    sols = data.sol_list
    if len(sols) < 2:
        raise InputError("leave-one-sol-out needs observations from at least two sols")
    residuals = np.full(data.pixels_px.shape, np.nan)
    errors = np.full(len(data), np.nan)
    corrections = np.full((len(data), 3), np.nan)
    covariances = np.full((len(data), 3, 3), np.nan)
    folds = _folds(sols, max_folds)
    for fold in folds:
        held = np.isin(data.sols, fold)
        part = fit(em, data.subset(~held), config,
                   x0=None if full is None else full.delta)
        test = data.subset(held)
        residuals[held] = em.ring_pixels(part.delta, test.joints_rad,
                                         test.gravity) - test.pixels_px
        corrections[held], covariances[held] = correction_covariances(
            em, part.delta, part.determined_covariance, test, config.default_sigma_px)
        errors[held] = np.linalg.norm(corrections[held], axis=1)
    nominal_res = em.ring_pixels(em.zeros(), data.joints_rad, data.gravity) - data.pixels_px
    nominal_err = position_errors_m(em, em.zeros(), data)
    per_sol = []
    for s in sols:
        m = data.sols == s
        per_sol.append({
            "sol": int(s), "observations": int(m.sum()),
            "rms_px": float(np.sqrt(np.mean(residuals[m] ** 2))),
            "nominal_rms_px": float(np.sqrt(np.mean(nominal_res[m] ** 2))),
            "error_m": float(np.nanmean(errors[m])),
            "nominal_error_m": float(np.nanmean(nominal_err[m])),
        })
    return HeldOut(tuple(folds), float(np.sqrt(np.mean(residuals ** 2))),
                   float(np.sqrt(np.mean(nominal_res ** 2))), float(np.nanmean(errors)),
                   float(np.nanmean(nominal_err)), tuple(per_sol), residuals,
                   corrections, covariances, estimate_inadequacy(corrections, covariances))


def joint_spread_rad(data: CalibrationData) -> np.ndarray:
    """Range (max - min) of each joint over the observations: (5,) radians."""
    return np.ptp(data.joints_rad, axis=0) if len(data) else np.zeros(5)


def usability(data: CalibrationData, result: FitResult, heldout: HeldOut | None,
              config: CalibrationConfig) -> list[str]:
    """Reasons the calibration must not be used (empty: usable). SPEC §8 thresholds."""
    reasons = []
    sols = data.sol_list
    if len(data) < config.min_observations:
        reasons.append(f"too few observations: {len(data)} < {config.min_observations}")
    if len(sols) < config.min_sols:
        reasons.append(f"too few sols: {len(sols)} < {config.min_sols}")
    spread = joint_spread_rad(data)
    for j, value in enumerate(spread):
        if value < config.min_joint_spread_rad:
            reasons.append(f"joint {j + 1} moved over only {np.degrees(value):.2f} deg "
                           f"< {np.degrees(config.min_joint_spread_rad):.2f} deg")
    ident = result.identifiability
    if ident.excited == 0:
        reasons.append("no parameter direction is excited by the data")
    elif ident.condition_number > config.max_condition_number:
        reasons.append(f"condition number {ident.condition_number:.3g} > "
                       f"{config.max_condition_number:.3g}")
    if not result.success:
        reasons.append(f"fit did not converge ({result.message})")
    if heldout is None:
        reasons.append("no held-out validation (fewer than two sols)")
        return reasons
    if not heldout.rms_px < heldout.nominal_rms_px:
        reasons.append(f"held-out pixels not better than the nominal models "
                       f"({heldout.rms_px:.3f} px >= {heldout.nominal_rms_px:.3f} px)")
    if not heldout.error_m < heldout.nominal_error_m:
        reasons.append(f"held-out positions not better than the nominal models "
                       f"({heldout.error_m * 1e3:.2f} mm >= "
                       f"{heldout.nominal_error_m * 1e3:.2f} mm)")
    if heldout.rms_px > config.max_heldout_rms_px:
        reasons.append(f"held-out rms {heldout.rms_px:.3f} px > {config.max_heldout_rms_px} px")
    if heldout.error_m > config.max_heldout_error_m:
        reasons.append(f"held-out error {heldout.error_m * 1e3:.2f} mm > "
                       f"{config.max_heldout_error_m * 1e3:.2f} mm")
    return reasons


__all__ = ["CalibrationData", "FitResult", "HeldOut", "Identifiability", "Inadequacy",
           "correction_covariances", "correction_jacobians", "estimate_inadequacy", "fit",
           "joint_spread_rad", "leave_one_sol_out", "position_errors_m", "usability",
           "vision_positions"]
