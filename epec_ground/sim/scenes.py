"""Synthetic labelled scenes for the ring detector (paper §3.2, Table I): tool poses facing
a hazcam, kinematic predictions a centimetre and half a degree off, the four kinds of
negatives, and detections on rendered crops labelled against the renderer's truth
(correct = centre within ``CORRECT_PX``). ``epec-tune --synthetic`` tunes its thresholds on
these rows; ``benchmarks/bench_detector.py`` measures the detector on the same scenes.
"""

from __future__ import annotations

import numpy as np

from camera_models import crop_camera_model, triangulate_pixels
from epec_ground.base.errors import EpecError, InputError
from epec_ground.base.transforms import axis_angle_matrix
from epec_ground.config import EpecConfig
from epec_ground.fiducial import detect_ring, pose_through_pixel
from epec_ground.sim.conditions import Conditions, draw_scene
from epec_ground.sim.render import face_on_pose, render_eye, tilted_pose

#: Imaging conditions of the synthetic positives, and the kinds of synthetic negatives.
SYNTHETIC_CONDITIONS = ("nominal", "heavy_noise", "blur", "glare", "shadow", "occlusion",
                        "low_contrast", "exposure_low", "exposure_high", "oblique",
                        "reversed_polarity")
SYNTHETIC_NEGATIVES = ("no_ring", "occluded_majority", "far_from_prediction", "out_of_view")
#: A synthetic detection is correct when its centre is within this of the truth.
CORRECT_PX = 1.0
#: Side of the rendered crop around the ring (the camera model is shifted to match).
CROP_PX = 160
#: Ground height of the renderer's default scene (rover frame, +z down).
GROUND_Z_M = 0.29
#: Kinematic error of a predicted pose: per-axis position sigma and rotation sigma.
POSITION_ERROR_M = 0.006
ROTATION_ERROR_RAD = np.radians(0.5)


def random_true_pose(camera, rng: np.random.Generator, tilt_max_rad: float,
                     image_shape=(1024, 1024), margin_px: float = 110.0) -> np.ndarray:
    """A tool pose with the MB face 0.5-1.0 m along a random ray of the image, at least
    8 cm above the ground, facing the camera within ``tilt_max_rad``."""
    lines, samples = image_shape
    for _ in range(1000):
        pixel = rng.uniform([margin_px, margin_px], [samples - margin_px, lines - margin_px])
        pose = face_on_pose(camera, pixel, rng.uniform(0.5, 1.0),
                            roll_rad=rng.uniform(-np.pi, np.pi))
        if pose[2, 3] <= GROUND_Z_M - 0.08:
            axis = rng.uniform(-np.pi, np.pi)
            return tilted_pose(pose, rng.uniform(0.0, tilt_max_rad),
                               (np.cos(axis), np.sin(axis), 0.0))
    raise InputError("the camera sees no ground-clear place 0.5-1.0 m away for the arm")


def kinematic_error(pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``pose`` as the arm kinematics would predict it: ~1 cm and ~0.5 degree off."""
    out = pose.copy()
    out[:3, 3] += rng.normal(0.0, POSITION_ERROR_M, 3)
    out[:3, :3] = axis_angle_matrix(rng.normal(size=3), rng.normal(0.0, ROTATION_ERROR_RAD)) \
        @ pose[:3, :3]
    return out


def render_scene(camera, pose, conditions, fiducial, rng, crop_centre_px,
                 image_shape=(1024, 1024), scene=None):
    """Render a ``CROP_PX`` box around ``crop_centre_px`` into a full, otherwise black frame
    (``scene``: the random scene draw to reuse, as both eyes of a stereo pair do).

    Returns (frame uint16, EyeRender of the crop, crop origin (x, y))."""
    top = np.array([image_shape[1], image_shape[0]]) - CROP_PX
    origin = np.clip(np.floor(crop_centre_px) - CROP_PX // 2, 0, top)
    eye = render_eye(crop_camera_model(camera, origin), pose, fiducial, conditions, rng,
                     image_shape=(CROP_PX, CROP_PX), scene=scene)
    frame = np.zeros(image_shape, dtype=np.uint16)
    x0, y0 = origin.astype(int)
    frame[y0:y0 + CROP_PX, x0:x0 + CROP_PX] = eye.image_dn
    return frame, eye, origin


def negative_scene(camera, kind: str, rng: np.random.Generator):
    """True pose, predicted pose and conditions of one synthetic negative of ``kind``."""
    true_pose = random_true_pose(camera, rng, np.radians(60))
    if kind in ("no_ring", "occluded_majority"):
        return true_pose, kinematic_error(true_pose, rng), Conditions.preset(kind)
    centre, _ = camera.project(true_pose[:3, 3])
    target = centre
    if kind == "far_from_prediction":
        # the ring entirely out of the search's reach: beyond half the window plus the
        # ring's diameter (at most ~40 px at 0.5 m) from the prediction
        for _ in range(1000):
            angle = rng.uniform(-np.pi, np.pi)
            target = centre + rng.uniform(80.0, 120.0) * np.array([np.cos(angle),
                                                                    np.sin(angle)])
            if np.all((target >= 110) & (target <= 914)):
                break
    predicted = kinematic_error(pose_through_pixel(camera, true_pose, target), rng)
    if kind == "out_of_view":
        true_pose = true_pose.copy()
        true_pose[:3, 3] += 0.4 * true_pose[:3, 0]
    return true_pose, predicted, Conditions.preset("nominal")


def thresholds_off(config: EpecConfig) -> EpecConfig:
    """``config`` with every detection threshold disabled (to collect raw metrics)."""
    detector = config.detector.model_copy(update={"min_score": 0.0, "min_contrast": 0.0,
                                                  "max_aspect_error": 1.0e6,
                                                  "min_peak_curvature": 0.0})
    return config.model_copy(update={"detector": detector})


def synthetic_rows(camera, per_kind: int, config: EpecConfig, rng: np.random.Generator,
                   progress=None, right_camera=None) -> list[dict]:
    """Detections on rendered scenes, labelled against the truth (see module doc).

    With ``right_camera`` every scene is a stereo pair (one scene draw, both eyes): a row
    is the pair, correct when both centres are within ``CORRECT_PX``, with the worse of
    the two eyes' metrics and the ray gap of the two detected centres (paper §3.3)."""
    raw = thresholds_off(config)
    cameras = [camera] if right_camera is None else [camera, right_camera]
    rows = []
    jobs = [("positive", c) for c in SYNTHETIC_CONDITIONS] + \
        [("negative", k) for k in SYNTHETIC_NEGATIVES]
    for sign, kind in jobs:
        for _ in range(per_kind):
            if sign == "positive":
                tilt = 0.0 if kind == "oblique" else np.radians(60)
                true_pose = random_true_pose(camera, rng, tilt)
                conditions = Conditions.preset(kind)
                predicted = None
            else:
                true_pose, predicted, conditions = negative_scene(camera, kind, rng)
            scene = draw_scene(conditions, config.fiducial, rng)
            eyes = []
            for eye_camera in cameras:
                anchor = true_pose if predicted is None else predicted
                crop_centre, _ = eye_camera.project(anchor[:3, 3])
                if not np.all(np.isfinite(crop_centre)):
                    break
                eyes.append((eye_camera, *render_scene(eye_camera, true_pose, conditions,
                                                       config.fiducial, rng, crop_centre,
                                                       scene=scene)))
            if len(eyes) < len(cameras):
                continue
            if predicted is None:
                predicted = kinematic_error(eyes[0][2].rover_T_tool, rng)
            try:
                detections = [detect_ring(frame, eye_camera, predicted, raw)
                              for eye_camera, frame, _, _ in eyes]
            except EpecError:
                continue                          # the predicted ring left one image
            if any(d.at_window_edge for d in detections):
                continue                          # always rejected, whatever the thresholds
            errors = [float(np.linalg.norm(d.center_px - (eye.ring_center_px + origin)))
                      for d, (_, _, eye, origin) in zip(detections, eyes)]
            row = {"kind": kind, "correct": sign == "positive" and max(errors) < CORRECT_PX,
                   "score": min(d.score for d in detections),
                   "contrast": min(d.contrast for d in detections),
                   "aspect_error": max(d.aspect_error for d in detections),
                   "peak_curvature": min(d.peak_curvature for d in detections)}
            if right_camera is not None:
                _, gap = triangulate_pixels(*cameras, detections[0].center_px[None],
                                            detections[1].center_px[None])
                row["ray_gap_m"] = float(np.asarray(gap).reshape(-1)[0])
            rows.append(row)
        if progress is not None:
            progress(kind)
    return rows


#: The tilted view of the real-terrain grids (issue 14).
TILT_34_RAD = float(np.radians(34.0))


def terrain_grid_poses(camera_model, image_shape: tuple[int, int], spacing_px: float,
                       ranges_m=(0.6, 0.9), tilts_rad=(0.0, TILT_34_RAD),
                       margin_px: float = 80.0, seed: int = 0) -> list[np.ndarray]:
    """Predicted ring poses on a grid over an image with no ring in it (real negatives,
    issue 14): every ``spacing_px`` inside ``margin_px`` of the border, at each range,
    face-on and tilted (about a random axis of the face, random roll)."""
    rng = np.random.default_rng(seed)
    lines, samples = image_shape
    poses = []
    for y in np.arange(margin_px, lines - margin_px + 1e-9, spacing_px):
        for x in np.arange(margin_px, samples - margin_px + 1e-9, spacing_px):
            for range_m in ranges_m:
                for tilt in tilts_rad:
                    pose = face_on_pose(camera_model, (x, y), range_m,
                                        roll_rad=rng.uniform(-np.pi, np.pi))
                    axis = rng.uniform(-np.pi, np.pi)
                    poses.append(tilted_pose(pose, tilt, (np.cos(axis), np.sin(axis), 0.0)))
    return poses
