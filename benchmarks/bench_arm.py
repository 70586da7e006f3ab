"""Arm inverse kinematics: this solver (closed form over every branch + refinement, vectorized)
beside scipy.optimize.least_squares on the same poses from a nearby seed, in the same run;
plus the sag check against the flight software's estimate in real Opportunity labels.

Run: ``.venv/bin/python benchmarks/bench_arm.py`` (writes the "arm" section of docs/benchmarks.md).
"""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import numpy as np
import pvl
from scipy.optimize import least_squares

sys.path.insert(0, str(Path(__file__).resolve().parent))
# The repository root first (no script here is named like a package module: bench_*.py).
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _report import markdown_table, write_section  # noqa: E402

from epec_ground.arm import load_arm  # noqa: E402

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


def _label_state(path):
    head = path.read_bytes()[:4096].decode("latin-1")
    record_bytes = int(re.search(r"RECORD_BYTES\s*=\s*(\d+)", head).group(1))
    label_records = int(re.search(r"LABEL_RECORDS\s*=\s*(\d+)", head).group(1))
    with path.open("rb") as stream:
        text = stream.read(record_bytes * label_records).decode("latin-1")
    label = pvl.loads(text, decoder=pvl.decoder.OmniDecoder(
        quantity_cls=pvl.collections.Quantity))
    state, frame = label["IDD_ARTICULATION_STATE"], label["IDD_COORDINATE_SYSTEM"]
    angles = np.array([float(getattr(v, "value", v)) for v in state["ARTICULATION_DEVICE_ANGLE"]])
    return (int(label["PLANET_DAY_NUMBER"]), angles[:5],
            np.array(state["ARTICULATION_DEV_VECTOR"], dtype=float),
            np.array(frame["ORIGIN_OFFSET_VECTOR"], dtype=float))


def bench_labels():
    arm = load_arm("MER1")
    rows = []
    for path in sorted((SHARED / "data" / "mer").glob("1F*.IMG")):
        sol, joints, gravity, flight = _label_state(path)
        rigid = arm.forward(joints, "APXS").position
        sagged = arm.forward(joints, "APXS", gravity=gravity).position
        rows.append([path.name, sol, f"{np.linalg.norm(rigid - flight) * 1e3:.2f}",
                     f"{np.linalg.norm(sagged - flight) * 1e3:.2f}",
                     f"{np.linalg.norm(sagged - rigid) * 1e3:.2f}"])
    return rows


def main():
    rng = np.random.default_rng(20070501)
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
        "(`IDD_COORDINATE_SYSTEM` ORIGIN_OFFSET_VECTOR) from the label's encoder angles and "
        "gravity vector, Opportunity front hazcam EDRs:\n\n"
        + markdown_table(["product", "sol", "rigid error mm", "with sag error mm",
                          "modelled sag mm"], label_rows)
    )
    write_section("arm", "Arm inverse kinematics (IDD)", ".venv/bin/python benchmarks/bench_arm.py",
                  body)
    print(body)


if __name__ == "__main__":
    main()
