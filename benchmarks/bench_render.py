"""Hazcam renderer: one 1024 x 1024 stereo pair of the MER front hazcams (real CAHVORE model
of Opportunity's left front hazcam, right eye 10 cm along H'), cold (rays and terrain
computed) and warm (cached), with the adaptive supersampling beside the reference that
supersamples every pixel of the box around the instrument, in the same run; plus the
difference between the two images.

Run: ``.venv/bin/python benchmarks/bench_render.py`` (writes the "render" section of
docs/benchmarks.md).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _report import markdown_table, seed_from_argv, write_section  # noqa: E402

from camera_models import load_model  # noqa: E402
from epec_ground.config import FiducialConfig  # noqa: E402
from epec_ground.sim import terrain  # noqa: E402
from epec_ground.sim.conditions import Conditions  # noqa: E402
from epec_ground.sim.render import face_on_pose, render_pair  # noqa: E402

SHARED = Path(__file__).resolve().parents[2] / "shared"
PRODUCT = SHARED / "data" / "mer" / "1F483288473EFFCMUFP1214L0M1.IMG"
REPEATS = 3


def _models():
    left = load_model(PRODUCT)
    h_unit = left.h - (left.a @ left.h) * left.a
    return left, left.transformed(np.eye(3), 0.10 * h_unit / np.linalg.norm(h_unit))


#: Of the noise drawn into each pair (``--seed N``).
SEED = seed_from_argv(0)


def _timed_pair(left, right, pose, conditions, adaptive, cold=False):
    if cold:
        terrain.clear_cache()
    start, start_cpu = time.perf_counter(), time.process_time()
    pair = render_pair(left, right, pose, FiducialConfig(), conditions,
                       np.random.default_rng(SEED), adaptive=adaptive)
    return pair, time.perf_counter() - start, time.process_time() - start_cpu


def main() -> None:
    left, right = _models()
    rows = []
    for label, pixel, range_m, name in [
        ("face-on, 0.6 m, nominal", (512.0, 480.0), 0.6, "nominal"),
        ("face-on, 0.45 m, occlusion", (512.0, 420.0), 0.45, "occlusion"),
        ("60 deg oblique, 0.6 m", (512.0, 480.0), 0.6, "oblique"),
    ]:
        pose = face_on_pose(left, pixel, range_m)
        conditions = Conditions.preset(name)
        _, cold_s, _ = _timed_pair(left, right, pose, conditions, True, cold=True)
        warm = [_timed_pair(left, right, pose, conditions, True) for _ in range(REPEATS)]
        ref = [_timed_pair(left, right, pose, conditions, False) for _ in range(REPEATS)]
        adaptive_pair, adaptive_s = warm[0][0], min(t for _, t, _ in warm)
        adaptive_cpu = min(c for _, _, c in warm)
        reference_pair, reference_s = ref[0][0], min(t for _, t, _ in ref)
        reference_cpu = min(c for _, _, c in ref)
        box = adaptive_pair.left.roi
        diff = np.abs(adaptive_pair.left.image_clean - reference_pair.left.image_clean).max()
        rows.append([label, f"{box.x_stop - box.x_start}x{box.y_stop - box.y_start}",
                     f"{cold_s:.2f}", f"{adaptive_s:.2f} ({adaptive_cpu:.2f})",
                     f"{reference_s:.2f} ({reference_cpu:.2f})",
                     f"{reference_cpu / adaptive_cpu:.1f}x", f"{diff:.2f}"])
    body = (
        "One stereo pair, 1024 x 1024 per eye, 8 x 8 samples per pixel near edges, "
        f"best of {REPEATS}: wall-clock seconds for the whole pair including noise, CPU "
        "seconds of all threads in parentheses. *Cold*: the first pair "
        "for a camera (per-pixel rays and ground texture computed, then cached). "
        "*Reference*: every pixel of the box around the instrument supersampled. "
        "*Max diff*: largest |adaptive - reference| of the left clean image (DN). "
        f"Load average during the run: {os.getloadavg()[0]:.1f} (the machine is shared, "
        "so wall-clock figures vary with it).\n\n"
        + markdown_table(["pose", "box (px)", "cold pair (s)", "warm pair, adaptive (s)",
                          "warm pair, reference (s)", "CPU speed-up", "max diff (DN)"], rows)
    )
    print(body)
    write_section("render", "Hazcam renderer (epec_ground.sim.render)",
                  ".venv/bin/python benchmarks/bench_render.py", body)


if __name__ == "__main__":
    main()
