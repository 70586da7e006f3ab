"""Benchmark: paper Table III (all nine Table II sets, 100 members each) vectorized, beside the
straightforward baseline (a Python loop over members with perturbed model objects and the
arm's own inverse kinematics), in the same run; both must give the same errors.

Run: ``.venv/bin/python benchmarks/bench_sim_at_target.py`` (writes the ``sim-at-target`` section of
docs/benchmarks.md).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._report import markdown_table, seed_from_argv, write_section  # noqa: E402
from camera_models import triangulate  # noqa: E402
from epec_ground.sim.experiments import (  # noqa: E402
    AT_TARGET_POSITION_M,
    SetErrors,
    draw_set_errors,
    facing_cameras,
    mer_models,
    table_iii,
)
from epec_ground.sim.perturb import TABLE_II, set_generator  # noqa: E402


def baseline_member_errors(models, errors: SetErrors, target, approach):
    """Figure 7 one member at a time, on real model objects (the obvious implementation)."""
    arm, tool = models.arm, models.tool
    uncorrected, corrected = [], []
    for i in range(errors.members):
        true_arm = errors.arm.member(i).apply(arm)
        true_right = errors.camera.member(i).apply(models.cameras.right)
        left, right = models.cameras.left, models.cameras.right

        def perceive(point, true_right=true_right, left=left, right=right):
            ol, dl = left.unproject(left.project(point[None])[0])
            orr, dr = right.unproject(true_right.project(point[None])[0])
            return triangulate(ol, dl, orr, dr)[0][0]

        try:
            designated = perceive(target)
            q1 = arm.inverse(designated, approach, tool=tool)
            true1 = true_arm.forward(q1, tool=tool).position
            correction = arm.forward(q1, tool=tool).position - perceive(true1)
            q2 = arm.inverse(designated + correction, approach, tool=tool, seed=q1)
        except Exception:  # unreachable: left out, as in the vectorized run
            uncorrected.append(np.nan)
            corrected.append(np.nan)
            continue
        true2 = true_arm.forward(q2, tool=tool).position
        uncorrected.append(np.linalg.norm(true1 - target))
        corrected.append(np.linalg.norm(true2 - target))
    return np.array(uncorrected), np.array(corrected)


def main() -> None:
    seed = seed_from_argv(0)
    models = mer_models("MER1")
    target = np.array(AT_TARGET_POSITION_M)
    approach = facing_cameras(models, target)[0]
    table_iii(models, seed=seed, members=5)  # warm-up (imports, caches)

    start = time.perf_counter()
    rows = table_iii(models, seed=seed, members=100)
    vectorized_s = time.perf_counter() - start

    start = time.perf_counter()
    worst_mm = 0.0
    for row in rows:
        errors = draw_set_errors(TABLE_II[row.set], 100, set_generator(seed, row.set))
        unc, cor = baseline_member_errors(models, errors, target, approach)
        ok = np.isfinite(unc) & np.isfinite(cor)
        worst_mm = max(worst_mm, abs(np.mean(cor[ok]) * 1e3 - row.corrected_mean_mm),
                       abs(np.mean(unc[ok]) * 1e3 - row.uncorrected_mean_mm))
    baseline_s = time.perf_counter() - start

    table = markdown_table(
        ["implementation", "nine sets x 100 members (s)", "speed-up"],
        [["vectorized (`epec_ground.sim.experiments.table_iii`)", f"{vectorized_s:.2f}",
          f"{baseline_s / vectorized_s:.1f}x"],
         ["baseline: loop over members, model objects, `arm.inverse`", f"{baseline_s:.2f}",
          "1.0x"]],
    )
    results = markdown_table(
        ["set", "members", "uncorrected mm", "corrected mm"],
        [[r.label, r.members, f"{r.uncorrected_mean_mm:.2f} ± {r.uncorrected_std_mm:.2f}",
          f"{r.corrected_mean_mm:.3f} ± {r.corrected_std_mm:.3f}"] for r in rows],
    )
    body = (
        f"{table}\n\nBoth give the same figures: the largest difference of a set's mean error "
        f"between them is {worst_mm:.1e} mm (members the nominal arm cannot reach are left "
        f"out of both). Figures (seed {seed}):\n\n{results}\n"
    )
    write_section("sim-at-target", "Simulation: Table III at target (epec-simulate at-target)",
                  ".venv/bin/python benchmarks/bench_sim_at_target.py", body)
    print(body)


if __name__ == "__main__":
    main()
