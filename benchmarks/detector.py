"""Ring detector accuracy, speed and false positives against OpenCV baselines and the
Cramér-Rao bound (paper §3.2). Writes the section "detector" of docs/benchmarks.md.

For every condition, N scenes (seeded): the MB face 0.5-1.0 m from the left front hazcam of
Opportunity product 1F483288473EFFCMUFP1214L0M1.IMG (its CAHVORE model), anywhere in the
image, facing the camera within 60 degrees of tilt (the "oblique" preset adds exactly 60),
at a random sub-pixel position. The renderer draws a 160 x 160 crop around the ring
through the exactly shifted camera model, which is pasted into a 1024 x 1024 frame; the
detectors get the full frame, the full camera model and a *predicted* pose perturbed from
the true one by a kinematic error (6 mm per axis, about 1 cm in all, plus 0.5 degree of
rotation), so the search does real work. Every detector searches the same window
(``detector.search_window_px`` = 64 px).

Reported per condition: success rate (centre within 1 px of truth), RMS and 95th
percentile of the centre error of EPEC's detector and of three OpenCV baselines (see
``detector_baselines``); the Cramér-Rao lower bound of the centre (Fisher information
``Σ ∇I ∇Iᵀ / σ²`` of the noise-free render inside the ring's neighbourhood, σ² the
render's per-pixel noise variance plus 1/12 DN² of quantization, CRB = sqrt(trace(F⁻¹)))
and the ratio of EPEC's RMS to its RMS over the images; median time per eye of EPEC's
detector and of the NCC baseline including the rendering of its template.

False positives: negatives of four kinds (ring absent from the face, ring more than half
occluded, arm far from its predicted pose so the ring is outside the window, arm out of
the picture so the window holds only ground). The thresholds are tuned with
``epec_ground.fiducial.tune`` on the even-numbered scenes of every kind and condition and
evaluated on the odd-numbered ones.

Run: ``.venv/bin/python benchmarks/detector.py [--per-condition 200] [--negatives 1000]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _report import markdown_table, write_section  # noqa: E402
from detector_baselines import ellipse_fit_centre, hough_centre, ncc_centre  # noqa: E402

from camera_models import load_model  # noqa: E402
from epec_ground.config import EpecConfig  # noqa: E402
from epec_ground.fiducial import detect_ring, pose_through_pixel  # noqa: E402
from epec_ground.fiducial.template import project_circles_px  # noqa: E402
from epec_ground.fiducial.tune import LabelledSet, passes, tune_thresholds  # noqa: E402
from epec_ground.sim.conditions import Conditions  # noqa: E402
from epec_ground.sim.render import (  # noqa: E402
    axis_angle_matrix,
    crop_camera_model,
    face_on_pose,
    render_eye,
    tilted_pose,
)

REPO = Path(__file__).resolve().parents[1]
PRODUCT = REPO.parent / "shared" / "data" / "mer" / "1F483288473EFFCMUFP1214L0M1.IMG"
CONDITIONS = ("clean", "noise", "heavy_noise", "blur", "glare", "shadow", "occlusion",
              "low_contrast", "exposure_low", "exposure_high", "oblique")
NEGATIVES = ("no_ring", "occluded_majority", "far_from_prediction", "out_of_view")
TARGET_RMS_PX = {"glare": 0.1, "shadow": 0.1, "occlusion": 0.1}
IMAGE_SHAPE = (1024, 1024)
CROP = 160
GROUND_Z_M = 0.29
POSITION_ERROR_M = 0.006
ROTATION_ERROR_RAD = np.radians(0.5)
CORRECT_PX = 1.0
BASELINES = {"fitEllipse": ellipse_fit_centre, "NCC": ncc_centre, "HoughCircles": hough_centre}


def random_true_pose(camera, rng: np.random.Generator, tilt_max_rad: float) -> np.ndarray:
    """A face 0.5-1.0 m away along a random in-image ray, above the ground, tilted."""
    while True:
        pixel = rng.uniform(110, 1024 - 110, 2)
        distance = rng.uniform(0.5, 1.0)
        pose = face_on_pose(camera, pixel, distance, roll_rad=rng.uniform(-np.pi, np.pi))
        if pose[2, 3] <= GROUND_Z_M - 0.08:
            axis = rng.uniform(-np.pi, np.pi)
            return tilted_pose(pose, rng.uniform(0, tilt_max_rad),
                               (np.cos(axis), np.sin(axis), 0.0))


def kinematic_error(pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The pose as the arm's kinematics would predict it: ~1 cm and 0.5 deg off."""
    out = pose.copy()
    out[:3, 3] += rng.normal(0.0, POSITION_ERROR_M, 3)
    out[:3, :3] = axis_angle_matrix(rng.normal(size=3), rng.normal(0, ROTATION_ERROR_RAD)) \
        @ pose[:3, :3]
    return out


def render_full(camera, pose, conditions, rng, crop_centre_px):
    """Render a CROP x CROP box around ``crop_centre_px`` and paste it in a full frame."""
    origin = np.clip(np.floor(crop_centre_px) - CROP // 2, 0, IMAGE_SHAPE[0] - CROP)
    eye = render_eye(crop_camera_model(camera, origin), pose, CONFIG.fiducial, conditions, rng,
                     image_shape=(CROP, CROP))
    frame = np.zeros(IMAGE_SHAPE, dtype=np.uint16)
    x0, y0 = origin.astype(int)
    frame[y0:y0 + CROP, x0:x0 + CROP] = eye.image_dn
    return frame, eye, origin


def cramer_rao_px(camera_crop, eye) -> float:
    """sqrt(trace(F^-1)) of the 2-D centre from the noise-free render (module doc)."""
    gy, gx = np.gradient(eye.image_clean)
    radius = 0.5 * (CONFIG.fiducial.outer_radius_m + CONFIG.fiducial.face_radius_m)
    theta = np.linspace(0, 2 * np.pi, 180, endpoint=False)
    polygon = project_circles_px(camera_crop, eye.rover_T_tool, np.array([radius]), theta)[0]
    mask = np.zeros(eye.image_clean.shape, np.uint8)
    cv2.fillPoly(mask, [np.round(polygon * 16).astype(np.int32)], 1, shift=4)
    weight = mask / (np.asarray(eye.noise_sigma_dn) ** 2 + 1.0 / 12.0)
    fisher = np.array([[np.sum(weight * gx * gx), np.sum(weight * gx * gy)],
                       [np.sum(weight * gx * gy), np.sum(weight * gy * gy)]])
    return float(np.sqrt(np.trace(np.linalg.inv(fisher))))


def metric_row(det) -> dict:
    return {"score": det.score, "contrast": det.contrast, "aspect_error": det.aspect_error,
            "peak_curvature": det.peak_curvature}


def run_positives(camera, per_condition: int, rng) -> list[dict]:
    rows = []
    for name in CONDITIONS:
        conditions = Conditions.preset(name)
        for index in range(per_condition):
            tilt_max = 0.0 if name == "oblique" else np.radians(60)
            true_pose = random_true_pose(camera, rng, tilt_max)
            centre_guess, _ = camera.project(true_pose[:3, 3])
            frame, eye, origin = render_full(camera, true_pose, conditions, rng, centre_guess)
            truth = eye.ring_center_px + origin
            predicted = kinematic_error(eye.rover_T_tool, rng)
            row = {"kind": name, "index": index, "positive": True}
            start = time.perf_counter()
            det = detect_ring(frame, camera, predicted, CONFIG)
            row["time_epec_s"] = time.perf_counter() - start
            row["error_epec"] = float(np.linalg.norm(det.center_px - truth))
            row["edge"] = det.at_window_edge
            row.update(metric_row(det))
            for label, method in BASELINES.items():
                start = time.perf_counter()
                found = method(frame, camera, predicted, CONFIG.fiducial,
                               CONFIG.detector.search_window_px)
                row[f"time_{label}_s"] = time.perf_counter() - start
                row[f"error_{label}"] = np.inf if found is None else \
                    float(np.linalg.norm(found - truth))
            row["crb_px"] = cramer_rao_px(crop_camera_model(camera, origin), eye)
            row["offset_px"] = float(np.linalg.norm(truth - det.predicted_center_px))
            rows.append(row)
        print(f"  {name}: done", file=sys.stderr, flush=True)
    return rows


def run_negatives(camera, count: int, rng) -> list[dict]:
    rows = []
    per_kind = int(np.ceil(count / len(NEGATIVES)))
    for kind in NEGATIVES:
        for index in range(per_kind):
            true_pose = random_true_pose(camera, rng, np.radians(60))
            centre, _ = camera.project(true_pose[:3, 3])
            conditions = Conditions.preset("nominal")
            if kind in ("no_ring", "occluded_majority"):
                conditions = Conditions.preset(kind)
                predicted_pose = kinematic_error(true_pose, rng)
            else:
                # the prediction is D px away: beyond the window for "far", elsewhere for
                # "out_of_view" where the true tool is moved out of the rendered box
                angle = rng.uniform(-np.pi, np.pi)
                distance_px = rng.uniform(60, 90) if kind == "far_from_prediction" else 0.0
                target = np.clip(centre + distance_px * np.array([np.cos(angle),
                                                                  np.sin(angle)]), 110, 914)
                predicted_pose = kinematic_error(pose_through_pixel(camera, true_pose, target),
                                                 rng)
                if kind == "out_of_view":
                    true_pose = true_pose.copy()
                    true_pose[:3, 3] += 0.4 * true_pose[:3, 0]
            predicted_centre, _ = camera.project(predicted_pose[:3, 3])
            frame, eye, _ = render_full(camera, true_pose, conditions, rng, predicted_centre)
            det = detect_ring(frame, camera, predicted_pose, CONFIG)
            row = {"kind": kind, "index": index, "positive": False, "edge": det.at_window_edge}
            row.update(metric_row(det))
            rows.append(row)
        print(f"  negatives {kind}: done", file=sys.stderr, flush=True)
    return rows


def labelled(rows: list[dict]) -> LabelledSet:
    correct = np.array([r["positive"] and r["error_epec"] < CORRECT_PX for r in rows])
    names = ("score", "contrast", "aspect_error", "peak_curvature")
    return LabelledSet(correct, {n: np.array([r[n] for r in rows], float) for n in names})


def stats(errors: np.ndarray) -> tuple[str, str, str]:
    ok = errors < CORRECT_PX
    rms = f"{np.sqrt(np.mean(errors[ok] ** 2)):.3f}" if np.any(ok) else "-"
    p95 = np.percentile(errors, 95)
    return f"{100 * ok.mean():.1f}", rms, (f"{p95:.3f}" if np.isfinite(p95) else "none")


def report(positives: list[dict], negatives: list[dict], command: str) -> str:
    header = ["condition", "n", "EPEC ok %", "EPEC RMS px", "EPEC p95 px"]
    for label in BASELINES:
        header += [f"{label} ok %", f"{label} RMS px", f"{label} p95 px"]
    header += ["CRB px", "RMS/CRB", "EPEC ms", "NCC ms"]
    table = []
    for name in CONDITIONS:
        rows = [r for r in positives if r["kind"] == name]
        line = [name, len(rows), *stats(np.array([r["error_epec"] for r in rows]))]
        for label in BASELINES:
            line += list(stats(np.array([r[f"error_{label}"] for r in rows])))
        crb = np.sqrt(np.mean([r["crb_px"] ** 2 for r in rows]))
        ours = np.array([r["error_epec"] for r in rows])
        rms = np.sqrt(np.mean(ours[ours < CORRECT_PX] ** 2))
        line += [f"{crb:.4f}", f"{rms / crb:.1f}",
                 f"{1e3 * np.median([r['time_epec_s'] for r in rows]):.1f}",
                 f"{1e3 * np.median([r['time_NCC_s'] for r in rows]):.1f}"]
        table.append(line)

    everything = positives + negatives
    train = [r for r in everything if r["index"] % 2 == 0 and not r["edge"]]
    tuned = tune_thresholds(labelled(train))

    def accepted(rows):
        ok = passes(labelled(rows), tuned.thresholds)
        return ok & ~np.array([r["edge"] for r in rows])

    test_pos = [r for r in positives if r["index"] % 2 == 1]
    test_neg = [r for r in negatives if r["index"] % 2 == 1]
    pos_ok = accepted(test_pos)
    pos_correct = np.array([r["error_epec"] < CORRECT_PX for r in test_pos])
    neg_ok = accepted(test_neg)
    fp_rows = [[kind, sum(r["kind"] == kind for r in test_neg),
                int(sum(a for a, r in zip(neg_ok, test_neg) if r["kind"] == kind))]
               for kind in NEGATIVES]
    kinds = np.array([r["kind"] for r in test_pos])
    det_rows = [[name, f"{100 * np.mean((pos_ok & pos_correct)[kinds == name]):.1f}"]
                for name in CONDITIONS]
    thresholds = ", ".join(f"`{k}` {'off' if v is None else f'{v:.4g}'}"
                           for k, v in tuned.thresholds.items())
    offsets = np.array([r["offset_px"] for r in positives])
    return f"""
{len(positives)} positive images ({len(positives) // len(CONDITIONS)} per condition) and
{len(negatives)} negatives, one run. Kinematic error of the predicted pose: median
{np.median(offsets):.1f} px, 95th percentile {np.percentile(offsets, 95):.1f} px of image
offset. "ok %": centre within {CORRECT_PX:g} px of truth; RMS over those, p95 over all
(`none`: the method returned nothing on more than 5 % of the images). Times are medians per
eye on a 1024 x 1024 frame with a 64 px window (shared, loaded 2-core machine: compare
the columns, not the absolute values).

{markdown_table(header, table)}

Thresholds tuned on the even-numbered scenes ({tuned.positives} correct, {tuned.negatives}
incorrect detections; train detection rate {100 * tuned.detection_rate:.1f} %, false
positives {100 * tuned.false_positive_rate:.2f} %): {thresholds}; a best match on the border
of the window is always rejected. On the odd-numbered scenes: false positives
{int(neg_ok.sum())} of {len(test_neg)} negatives
({100 * neg_ok.mean():.2f} %), wrong centres (> {CORRECT_PX:g} px) accepted
{int((pos_ok & ~pos_correct).sum())} of {int((~pos_correct).sum())}, correct detections
{100 * np.mean(pos_ok & pos_correct):.1f} % of the positives.

{markdown_table(["negative kind", "n (test)", "accepted"], fp_rows)}

{markdown_table(["condition", "detection rate % (test)"], det_rows)}
"""


CONFIG = EpecConfig()


def main() -> None:
    global CONFIG
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-condition", type=int, default=200)
    parser.add_argument("--negatives", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=2007)
    parser.add_argument("--no-write", action="store_true", help="print, do not write docs")
    args = parser.parse_args()
    # thresholds off: the raw metrics are collected, then tuned here
    CONFIG = EpecConfig.model_validate({"detector": {"min_score": 0, "min_contrast": 0,
                                                     "max_aspect_error": 1e6,
                                                     "min_peak_curvature": 0}})
    camera = load_model(PRODUCT)
    rng = np.random.default_rng(args.seed)
    positives = run_positives(camera, args.per_condition, rng)
    negatives = run_negatives(camera, args.negatives, rng)
    command = (f".venv/bin/python benchmarks/detector.py --per-condition {args.per_condition} "
               f"--negatives {args.negatives} --seed {args.seed}")
    body = report(positives, negatives, command)
    print(body)
    if not args.no_write:
        write_section("detector", "Ring detector (paper §3.2)", command, body)


if __name__ == "__main__":
    main()
