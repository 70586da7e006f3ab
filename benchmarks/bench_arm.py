"""Arm inverse kinematics: this solver (closed form over every branch + refinement, vectorized)
beside scipy.optimize.least_squares on the same poses from a nearby seed, in the same run;
plus the sag check against the flight software's estimate in every real MER label.

Run: ``.venv/bin/python benchmarks/bench_arm.py [--write]`` (``--write``: the "arm" section of
docs/benchmarks.md).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

sys.path.insert(0, str(Path(__file__).resolve().parent))
# The repository root first (no script here is named like a package module: bench_*.py).
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _report import markdown_table, seed_from_argv, write_section  # noqa: E402

from epec_ground.arm import load_arm  # noqa: E402
from tests.arm.mer_labels import STIFFNESS_FIT_LABEL, compare_sag, mer_labels  # noqa: E402

SHARED = Path(__file__).resolve().parents[2] / "shared"
N_BATCH = 20_000  # poses per vehicle for the vectorized solver
N_SINGLE = 500  # poses per vehicle for the per-call comparisons
SEED_NOISE_RAD = 0.05  # "nearby seed": the current joints, about 3 degrees off


def _poses(arm, n, rng):
    lo, hi = arm.joint_limits_rad.T
    # 0.05 rad inside the limits, so that the sag-compensated command stays inside them too
    q_true = rng.uniform(lo + 0.05, hi - 0.05, size=(n, 5))
    pose = arm.forward(q_true, "MB")
    seed = q_true + rng.normal(0.0, SEED_NOISE_RAD, size=q_true.shape)
    return q_true, pose.position, pose.approach, seed


def _worst_error_m(arm, q, position):
    return float(np.max(np.linalg.norm(arm.forward(q, "MB").position - position, axis=1)))


def _scipy_inverse(arm, position, approach, seed):
    """The baseline: least squares on (position, approach) from the seed."""

    def residual(q):
        pose = arm.forward(q, "MB")
        return np.concatenate([pose.position - position, pose.approach - approach])

    fit = least_squares(residual, seed, jac=lambda q: arm.jacobian(q, "MB"), method="lm",
                        xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return fit.x


def _timed(fn, *args, **kwargs):
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - start


def _one_call_per_pose(solve, arm, position, approach, seed):
    return np.array([solve(arm, p, a, s) for p, a, s in zip(position, approach, seed)])


def _epec_inverse(arm, position, approach, seed):
    return arm.inverse(position, approach, "MB", seed=seed)


def _bench_vehicle(vehicle, rng):
    arm = load_arm(vehicle)
    _, position, approach, seed = _poses(arm, N_BATCH, rng)
    rows = []
    q, seconds = _timed(arm.inverse, position, approach, "MB", seed=seed)
    rows.append([vehicle, f"epec_ground inverse, batch of {N_BATCH}", N_BATCH,
                 f"{N_BATCH / seconds:,.0f}", f"{_worst_error_m(arm, q, position):.1e}"])
    gravity = np.array([0.05, -0.15, 0.99]) / np.linalg.norm([0.05, -0.15, 0.99])
    q, seconds = _timed(arm.inverse, position, approach, "MB", seed=seed, gravity=gravity)
    sag_error = float(np.max(np.linalg.norm(
        arm.forward(q, "MB", gravity=gravity).position - position, axis=1)))
    rows.append([vehicle, "epec_ground inverse with gravity sag, batch", N_BATCH,
                 f"{N_BATCH / seconds:,.0f}", f"{sag_error:.1e}"])
    few = (arm, position[:N_SINGLE], approach[:N_SINGLE], seed[:N_SINGLE])
    for label, solve in (
        ("epec_ground inverse, one call per pose", _epec_inverse),
        ("scipy.optimize.least_squares (lm, analytic J) from the seed", _scipy_inverse),
    ):
        q, seconds = _timed(_one_call_per_pose, solve, *few)
        rows.append([vehicle, label, N_SINGLE, f"{N_SINGLE / seconds:,.0f}",
                     f"{_worst_error_m(arm, q, few[1]):.1e}"])
    return rows


def bench_inverse(rng):
    return _bench_vehicle("MER1", rng) + _bench_vehicle("MER2", rng)


def bench_labels():
    """The sag model against every label in ../shared/data/mer/ (both rovers)."""
    rows = []
    for path in mer_labels(SHARED / "data" / "mer"):
        check = compare_sag(path)
        state = check.state
        role = ("fitted the stiffness" if path.name == STIFFNESS_FIT_LABEL
                else "out of sample")
        rows.append([path.name, state.vehicle, state.instrument, state.sol, role,
                     f"{check.rigid_error_m * 1e3:.2f}", f"{check.sagged_error_m * 1e3:.2f}",
                     f"{check.modelled_sag_m * 1e3:.2f}", f"{check.cosine:.4f}",
                     f"{check.best_scale:.2f}"])
    return rows


def main():
    seed = seed_from_argv(20070501)
    rng = np.random.default_rng(seed)
    inverse_rows = bench_inverse(rng)
    label_rows = bench_labels()
    body = (
        "Inverse kinematics of the MB pose (position + approach) at random joint angles inside "
        "the limits; the seed is the true joints plus N(0, 0.05 rad) noise. `epec_ground` "
        "enumerates all 8 closed-form branches, keeps those in limits and returns the one "
        "nearest the seed; `least_squares` only polishes from the seed (no branches, no "
        "limits). Error = worst distance between the reached and the target MB position. "
        "Wall-clock rates on a shared 2-core machine vary from run to run; compare the rows "
        "of one run.\n\n"
        + markdown_table(["vehicle", "solver", "poses", "solutions / s", "worst error m"],
                         inverse_rows)
        + "\n\nSag check against the flight software's own APXS estimate "
        "(`IDD_COORDINATE_SYSTEM` ORIGIN_OFFSET_VECTOR, which includes its deflection "
        "compensation) from each label's encoder angles and gravity vector, every EDR in "
        "`../shared/data/mer/` with the flight arm of its vehicle. One compliance scale "
        "(1/3 of the first sizing, `epec_ground/arm/vehicles.py`) was fitted on the sol-4000 "
        "Opportunity label; the others are out of sample. cos = cosine between the modelled "
        "sag and the flight-minus-rigid difference; best scale = the compliance factor that "
        "label alone would want. Spirit's two navcam labels show the same stowed pose "
        "(one independent check): the direction holds, the size is half the flight "
        "software's.\n\n"
        + markdown_table(["product", "vehicle", "camera", "sol", "role", "rigid error mm",
                          "with sag error mm", "modelled sag mm", "cos", "best scale"],
                         label_rows)
    )
    write_section("arm", "Arm inverse kinematics (IDD)",
                  ".venv/bin/python benchmarks/bench_arm.py --write", body)
    print(body)


if __name__ == "__main__":
    main()
