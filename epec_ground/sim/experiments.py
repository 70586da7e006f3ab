"""The paper's simulation experiments (§4.2, Figure 7): EPEC at target (Table III) and the
locality of a correction vector (Figure 9).

The process of Figure 7, for one member of an error set (nominal models = what the ground
software believes, perturbed models = the hardware):

1. *Designation.* A target is a true point in space. Its designated position is what the
   nominal stereo pair triangulates from the pixels where the true cameras see it (targets
   are designated in the same stereo pair, paper §5.2).
2. *Stage 1.* Inverse kinematics of the designated target on the nominal arm gives joint
   angles; forward kinematics of the perturbed arm gives the true pose. The fiducial is
   projected through the true cameras, the pixels unprojected through the nominal cameras
   and the rays triangulated (eq. 4): the perceived position. The correction vector is
   ``kinematic (nominal FK) - perceived`` (paper §3.4).
3. *Stage 2.* The command ``designated + correction`` goes through the nominal inverse
   kinematics and the perturbed forward kinematics: the final position. Final error =
   ``|final - true target|``; uncorrected error = ``|stage-1 true pose - true target|``.

Everything is vectorized over the members of a set and over targets: cameras through
:meth:`CameraErrors.project`, the nominal inverse kinematics through a batched Gauss-Newton
refinement (:func:`inverse_batch`) seeded by ``arm.inverse`` at the unperturbed target, and
the perturbed forward kinematics one call per member over all its joint sets.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from epec_ground.base.errors import UnreachableError
from epec_ground.sim.perturb import (
    PAPER_TABLE_III_MM,
    TABLE_II,
    ArmErrors,
    CameraErrors,
    ErrorSet,
    draw_arm_errors,
    draw_camera_errors,
    set_generator,
)
from epec_ground.sim.world import (  # noqa: F401  (mer_models, HAZCAM_IMAGE_SHAPE: re-exported)
    HAZCAM_IMAGE_SHAPE,
    SimulationModels,
    facing_cameras,
    in_view,
    mer_models,
    perceive,
)


@dataclass(frozen=True)
class SetErrors:
    """The drawn errors of the members of one set: arm (N, 5) and one camera (N, ...)."""

    error_set: ErrorSet
    arm: ArmErrors
    camera: CameraErrors

    @property
    def members(self) -> int:
        return self.arm.members


def draw_set_errors(error_set: ErrorSet, members: int, rng: np.random.Generator) -> SetErrors:
    """Draw ``members`` perturbations of ``error_set`` (arm first, then camera, always, so
    a set's draws do not depend on which kinds it perturbs)."""
    arm = draw_arm_errors(error_set, rng, members)
    camera = draw_camera_errors(error_set, rng, members)
    return SetErrors(error_set, arm, camera)


# ---------------------------------------------------------------------------------------------
# The blocks of Figure 7, vectorized over members (axis 0) and targets (axis 1)
# ---------------------------------------------------------------------------------------------


def true_forward(models: SimulationModels, arm_errors: ArmErrors, joints_rad: np.ndarray,
                 gravity=None) -> np.ndarray:
    """Fiducial positions of the perturbed arms: ``joints_rad`` (N, K, 5) -> (N, K, 3).

    One forward call per member (its own DH parameters) over all its joint sets.
    """
    joints_rad = np.asarray(joints_rad, dtype=float)
    out = np.empty(joints_rad.shape[:-1] + (3,))
    for i in range(joints_rad.shape[0]):
        true_arm = arm_errors.member(i).apply(models.arm)
        out[i] = true_arm.forward(joints_rad[i], tool=models.tool, gravity=gravity).position
    return out


def inverse_batch(arm, positions_m: np.ndarray, approaches: np.ndarray, seeds_rad: np.ndarray,
                  tool: str = "MB", tolerance_m: float = 1e-11, max_iterations: int = 40,
                  max_step_rad: float = 0.2) -> np.ndarray:
    """Nominal inverse kinematics of many nearby poses at once (Gauss-Newton).

    Solves ``forward(q) = (position, approach)`` from ``seeds_rad`` (the ``arm.inverse``
    solution at a nearby pose, which fixes the branch) with the arm's analytic Jacobian
    (6 x 5, rank 5 since the approach is a unit vector). Shapes (..., 3), (..., 3),
    (..., 5) -> joints (..., 5) and a mask (...) of the poses reached inside the joint
    limits (the others, out of reach or on another branch, get NaN joints).
    """
    positions_m = np.asarray(positions_m, dtype=float)
    lead = positions_m.shape[:-1]
    pos = positions_m.reshape(-1, 3)
    app = np.broadcast_to(np.asarray(approaches, dtype=float), lead + (3,)).reshape(-1, 3)
    app = app / np.linalg.norm(app, axis=-1, keepdims=True)
    q = np.broadcast_to(np.asarray(seeds_rad, dtype=float), lead + (5,)).reshape(-1, 5).copy()
    goal = np.concatenate([pos, app], axis=1)
    residual = np.full(len(q), np.inf)
    active = np.flatnonzero(np.all(np.isfinite(goal), axis=1))  # NaN goal: never reached
    for _ in range(max_iterations):
        pose = arm.forward(q[active], tool=tool)
        error = goal[active] - np.concatenate([pose.position, pose.approach], axis=1)
        residual[active] = np.max(np.abs(error), axis=1)
        moving = residual[active] >= tolerance_m
        active, error = active[moving], error[moving]
        if len(active) == 0:
            break
        if not np.all(np.isfinite(error)):  # diverged to a non-finite pose: give up on it
            finite = np.all(np.isfinite(error), axis=1)
            active, error = active[finite], error[finite]
            if len(active) == 0:
                break
        jac = arm.jacobian(q[active], tool=tool)
        # Gauss-Newton step from the normal equations (5 x 5, lightly damped)
        jtj = np.einsum("nki,nkj->nij", jac, jac) + 1e-12 * np.eye(5)
        step = np.linalg.solve(jtj, np.einsum("nki,nk->ni", jac, error)[..., None])[..., 0]
        # far from the solution, cap each step (the linearization holds only locally)
        norm = np.linalg.norm(step, axis=1, keepdims=True)
        q[active] += step * np.minimum(1.0, max_step_rad / np.maximum(norm, 1e-300))
    converged = (residual < 1e-8) & np.asarray(arm.within_limits(q), dtype=bool)
    q[~converged] = np.nan
    return q.reshape(lead + (5,)), converged.reshape(lead)


def nominal_inverse(models: SimulationModels, positions_m: np.ndarray, approaches: np.ndarray,
                    seed_rad=None) -> np.ndarray:
    """``arm.inverse`` of each of K poses (K, 3) on the nominal arm: (K, 5)."""
    positions_m = np.atleast_2d(np.asarray(positions_m, dtype=float))
    approaches = np.broadcast_to(np.asarray(approaches, dtype=float), positions_m.shape)
    return np.stack([
        np.asarray(models.arm.inverse(p, a, tool=models.tool, seed=seed_rad))
        for p, a in zip(positions_m, approaches)
    ])


@dataclass(frozen=True)
class TwoStageResult:
    """One two-stage run (paper Figure 7) over N members, K targets, L correction points.

    ``designated_m`` (N, K, 3); ``correction_m`` (N, L, 3) computed at the correction points;
    ``uncorrected_error_m`` (N, K): stage-1 true pose at the target vs the true target;
    ``final_error_m`` (N, L, K): stage-2 final position vs the true target, using the
    correction computed at point l; ``distance_m`` (L, K) from correction point to target.
    NaN marks a pose the nominal arm cannot reach (a designated or corrected target thrown
    out of the workspace or the joint limits by large camera errors).
    """

    designated_m: np.ndarray
    correction_m: np.ndarray
    uncorrected_error_m: np.ndarray
    final_error_m: np.ndarray
    distance_m: np.ndarray
    ray_gap_m: np.ndarray


def two_stage(models: SimulationModels, errors: SetErrors, targets_m: np.ndarray,
              approaches: np.ndarray, correction_points_m: np.ndarray,
              correction_approaches: np.ndarray, gravity=None) -> TwoStageResult:
    """The two-stage process of paper Figure 7 for every member, target and correction point.

    ``targets_m`` (K, 3) true target positions with ``approaches`` (K, 3);
    ``correction_points_m`` (L, 3) true points where the stage-1 image is taken.
    """
    targets_m = np.atleast_2d(np.asarray(targets_m, dtype=float))
    points_m = np.atleast_2d(np.asarray(correction_points_m, dtype=float))
    approaches = np.broadcast_to(np.asarray(approaches, dtype=float), targets_m.shape)
    point_approaches = np.broadcast_to(np.asarray(correction_approaches, dtype=float),
                                       points_m.shape)
    n = errors.members
    k, l = len(targets_m), len(points_m)
    # seeds: nominal IK of the unperturbed poses (fixes the branch for every member)
    seeds_targets = nominal_inverse(models, targets_m, approaches)
    seeds_points = nominal_inverse(models, points_m, point_approaches)

    # designation through the true cameras -> nominal cameras
    all_true = np.concatenate([points_m, targets_m], axis=0)
    designated_all, _ = perceive(models, errors.camera, np.broadcast_to(all_true, (n, l + k, 3)))
    designated_points, designated_targets = designated_all[:, :l], designated_all[:, l:]

    # stage 1 at the correction points and at the targets (for the uncorrected error)
    seeds1 = np.concatenate([np.broadcast_to(seeds_points, (n, l, 5)),
                             np.broadcast_to(seeds_targets, (n, k, 5))], 1)
    q1, ok1 = inverse_batch(
        models.arm, np.concatenate([designated_points, designated_targets], 1),
        np.concatenate([np.broadcast_to(point_approaches, (n, l, 3)),
                        np.broadcast_to(approaches, (n, k, 3))], 1),
        seeds1, tool=models.tool)
    q1 = np.where(ok1[..., None], q1, seeds1)
    true1 = true_forward(models, errors.arm, q1, gravity=gravity)
    kinematic1 = models.arm.forward(q1.reshape(-1, 5), tool=models.tool).position.reshape(
        n, l + k, 3)
    perceived1, gap1 = perceive(models, errors.camera, true1[:, :l])
    correction = np.where(ok1[:, :l, None], kinematic1[:, :l] - perceived1, np.nan)  # (N, L, 3)
    uncorrected = np.where(ok1[:, l:], np.linalg.norm(true1[:, l:] - targets_m, axis=-1),
                           np.nan)  # (N, K)

    # stage 2: every target commanded with every correction
    command = designated_targets[:, None, :, :] + correction[:, :, None, :]  # (N, L, K, 3)
    seeds2 = np.broadcast_to(seeds_targets, (n, l, k, 5))
    reached = np.all(np.isfinite(command), axis=-1)
    q2, ok2 = inverse_batch(models.arm, np.where(reached[..., None], command, targets_m),
                            np.broadcast_to(approaches, (n, l, k, 3)), seeds2,
                            tool=models.tool)
    ok2 &= reached
    q2 = np.where(ok2[..., None], q2, seeds2)
    true2 = true_forward(models, errors.arm, q2.reshape(n, l * k, 5), gravity=gravity)
    final = np.where(ok2, np.linalg.norm(true2.reshape(n, l, k, 3) - targets_m, axis=-1),
                     np.nan)
    distance = np.linalg.norm(points_m[:, None, :] - targets_m[None, :, :], axis=-1)
    return TwoStageResult(designated_targets, correction, uncorrected, final, distance, gap1)


# ---------------------------------------------------------------------------------------------
# Targets in the hazcam view inside the IDD workspace
# ---------------------------------------------------------------------------------------------

#: The at-target point of Table III: on the hazcams' mean boresight 0.55 m from the pair
#: (pixels (532, 504) left and (450, 504) right), 0.57 m from the IDD base, inside the
#: workspace with the MB face turned toward the cameras (nominal joints about
#: [0.11, 0.34, 0.94, -0.50, 1.30] rad).
AT_TARGET_POSITION_M = (1.00, 0.00, 0.15)


def reachable(models: SimulationModels, positions_m: np.ndarray, approaches: np.ndarray
              ) -> np.ndarray:
    """True where the nominal arm reaches the pose inside its joint limits."""
    ok = []
    for p, a in zip(np.atleast_2d(positions_m), np.atleast_2d(approaches)):
        try:
            models.arm.inverse(p, a, tool=models.tool)
            ok.append(True)
        except UnreachableError:
            ok.append(False)
    return np.asarray(ok, dtype=bool)


@dataclass(frozen=True)
class Workspace:
    """Targets throughout the workspace and the three correction points of Figure 9."""

    targets_m: np.ndarray            # (K, 3)
    approaches: np.ndarray           # (K, 3)
    correction_points_m: np.ndarray  # (3, 3): workspace centre, workspace edge, view centre
    correction_approaches: np.ndarray
    correction_names: tuple[str, ...] = ("target 1: workspace centre",
                                         "target 2: workspace edge",
                                         "target 3: camera view centre")


def _grid(x_range, y_range, z_range, spacing_m: float) -> np.ndarray:
    axes = [np.arange(lo, hi + 1e-9, spacing_m) for lo, hi in (x_range, y_range, z_range)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def arm_workspace_centre(models: SimulationModels, spacing_m: float = 0.10) -> np.ndarray:
    """Centroid of the points in front of the rover the nominal arm reaches with the MB face
    turned to the cameras (in view or not): the centre of the arm workspace."""
    grid = _grid((0.40, 1.40), (-0.90, 0.90), (-0.50, 0.25), spacing_m)
    keep = reachable(models, grid, facing_cameras(models, grid))
    return grid[keep].mean(axis=0)


def workspace_grid(models: SimulationModels, spacing_m: float = 0.10) -> Workspace:
    """Targets throughout the workspace and the three correction points of Figure 9.

    Targets: a ``spacing_m`` grid (paper §5.1.2 uses 5 cm) of points in both hazcam images
    that the nominal arm reaches with the MB face turned to the cameras, above the ground
    (z = +0.29 m). Correction points (paper §4.2.4), all among the targets: target 1 nearest
    the centre of the arm workspace (:func:`arm_workspace_centre`), target 2 the farthest
    from it (the extreme edge), target 3 nearest the hazcams' mean boresight at the targets'
    mean range (the centre of the camera field of view).
    """
    grid = _grid((0.60, 1.30), (-0.80, 0.80), (-0.20, 0.25), spacing_m)
    grid = grid[in_view(models, grid)]
    approaches = facing_cameras(models, grid)
    keep = reachable(models, grid, approaches)
    targets, approaches = grid[keep], approaches[keep]
    if len(targets) < 3:
        raise UnreachableError("fewer than three workspace targets are reachable and in view")
    arm_centre = arm_workspace_centre(models, max(spacing_m, 0.10))
    to_centre = np.linalg.norm(targets - arm_centre, axis=1)
    mid = models.cameras_midpoint_m
    axis = np.asarray(models.cameras.left.a) + np.asarray(models.cameras.right.a)
    axis = axis / np.linalg.norm(axis)
    boresight_point = mid + float(np.mean((targets - mid) @ axis)) * axis
    picks = [int(np.argmin(to_centre)), int(np.argmax(to_centre)),
             int(np.argmin(np.linalg.norm(targets - boresight_point, axis=1)))]
    return Workspace(targets, approaches, targets[picks], approaches[picks])


# ---------------------------------------------------------------------------------------------
# Table III and Figure 9
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AtTargetRow:
    """One row of Table III: error magnitudes in mm over the members of a set."""

    set: str
    label: str
    uncorrected_mean_mm: float
    uncorrected_std_mm: float
    corrected_mean_mm: float
    corrected_std_mm: float
    members: int  # members that reached the target in both stages (of those drawn)
    correction_mean_mm: float

    def to_dict(self) -> dict:
        return {
            "set": self.set,
            "uncorrected_mean_mm": self.uncorrected_mean_mm,
            "uncorrected_std_mm": self.uncorrected_std_mm,
            "corrected_mean_mm": self.corrected_mean_mm,
            "corrected_std_mm": self.corrected_std_mm,
            "members": self.members,
        }

    @property
    def paper_mm(self) -> tuple[float, float, float, float] | None:
        return PAPER_TABLE_III_MM.get(self.set)


def at_target(models: SimulationModels, error_set: ErrorSet, members: int,
              rng: np.random.Generator, target_m=AT_TARGET_POSITION_M, approach=None
              ) -> AtTargetRow:
    """Paper Table III for one set: the same target in both stages (§4.2.3)."""
    target = np.atleast_2d(np.asarray(target_m, dtype=float))
    approach = facing_cameras(models, target) if approach is None else np.atleast_2d(approach)
    errors = draw_set_errors(error_set, members, rng)
    result = two_stage(models, errors, target, approach, target, approach)
    uncorrected = result.uncorrected_error_m[:, 0] * 1e3
    corrected = result.final_error_m[:, 0, 0] * 1e3
    valid = np.isfinite(uncorrected) & np.isfinite(corrected)
    if not np.any(valid):
        raise UnreachableError(f"set {error_set.name}: no member reached the target")
    uncorrected, corrected = uncorrected[valid], corrected[valid]
    correction = np.linalg.norm(result.correction_m[valid, 0], axis=-1) * 1e3
    return AtTargetRow(
        set=error_set.name, label=error_set.label,
        uncorrected_mean_mm=float(np.mean(uncorrected)),
        uncorrected_std_mm=float(np.std(uncorrected)),
        corrected_mean_mm=float(np.mean(corrected)),
        corrected_std_mm=float(np.std(corrected)),
        members=int(np.count_nonzero(valid)),
        correction_mean_mm=float(np.mean(correction)),
    )


def table_iii(models: SimulationModels, seed: int = 0, members: int = 100,
              sets: Iterable[str] | None = None, target_m=AT_TARGET_POSITION_M
              ) -> list[AtTargetRow]:
    """Paper Table III for the given sets (default: all nine of Table II)."""
    names = list(TABLE_II) if sets is None else [TABLE_II[s].name for s in sets]
    return [at_target(models, TABLE_II[name], members, set_generator(seed, name), target_m)
            for name in names]


@dataclass(frozen=True)
class LocalityCurve:
    """Figure 9 for one set: mean final error per target against distance from each
    correction point, and the fitted trend (linear for arm errors, quadratic otherwise)."""

    set: str
    label: str
    distance_m: np.ndarray        # (L, K)
    mean_final_error_m: np.ndarray  # (L, K)
    uncorrected_mean_m: float
    fit_degree: int
    fit_coefficients: np.ndarray  # highest power first (numpy.polyfit), metres
    fit_max_distance_m: float     # the fit uses the points this close or closer

    def fitted(self, distance_m: np.ndarray) -> np.ndarray:
        return np.polyval(self.fit_coefficients, distance_m)


#: Distances the Figure 9 trends are fitted over: the paper's plots span 0.1-0.4 m. Farther
#: out (the opposite side of the workspace) the mean error grows more slowly than the
#: quadratic, which would bend a fit over everything.
FIT_MAX_DISTANCE_M = 0.40


def locality(models: SimulationModels, error_set: ErrorSet, workspace: Workspace, members: int,
             rng: np.random.Generator, fit_max_distance_m: float = FIT_MAX_DISTANCE_M
             ) -> LocalityCurve:
    """Paper Figure 9 for one set (§4.2.4): the correction computed at each of the three
    correction points, applied to every workspace target; the trend (linear for arm-only
    sets, quadratic otherwise) is fitted to the points within ``fit_max_distance_m``."""
    errors = draw_set_errors(error_set, members, rng)
    result = two_stage(models, errors, workspace.targets_m, workspace.approaches,
                       workspace.correction_points_m, workspace.correction_approaches)
    with np.errstate(invalid="ignore"):
        mean_final = np.nanmean(result.final_error_m, axis=0)  # (L, K)
    degree = 1 if not error_set.has_camera_errors else 2
    used = np.isfinite(mean_final) & (result.distance_m <= fit_max_distance_m)
    if np.count_nonzero(used) <= degree:
        raise UnreachableError(f"set {error_set.name}: too few targets within "
                               f"{fit_max_distance_m} m of the correction points to fit")
    coefficients = np.polyfit(result.distance_m[used], mean_final[used], degree)
    return LocalityCurve(error_set.name, error_set.label, result.distance_m, mean_final,
                         float(np.nanmean(result.uncorrected_error_m)), degree, coefficients,
                         float(fit_max_distance_m))


def figure_9(models: SimulationModels, seed: int = 0, members: int = 100,
             sets: Sequence[str] | None = None, spacing_m: float = 0.10,
             workspace: Workspace | None = None, omit: Sequence[str] = ()
             ) -> tuple[Workspace, list[LocalityCurve]]:
    """Figure 9 for the given sets (default all nine) over a workspace grid; ``omit`` leaves
    kinds of error out of every set (:func:`epec_ground.sim.perturb.without`)."""
    from epec_ground.sim.perturb import without

    workspace = workspace_grid(models, spacing_m) if workspace is None else workspace
    names = list(TABLE_II) if sets is None else [TABLE_II[s].name for s in sets]
    curves = [locality(models, without(TABLE_II[name], omit), workspace, members,
                       set_generator(seed, name))
              for name in names]
    return workspace, curves
