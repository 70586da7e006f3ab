"""``epec-tune``: detection thresholds from a labelled set (paper §3.2, Table I).

Either a hand-tagged file of detections (CSV or YAML: a ``correct`` column plus any of
``score``, ``contrast``, ``aspect_error`` or ``aspect_ratio`` + ``predicted_aspect_ratio``,
``peak_curvature``, ``ray_gap_m``), or ``--synthetic N``: N rendered scenes per imaging
condition and per kind of negative, detected with the thresholds off and labelled against
the renderer's truth (correct = centre within 1 px); with ``--right-camera-model`` the
scenes are stereo pairs and the ray gap of the two detections joins the search. An
exhaustive search then finds the thresholds that keep the most correct detections with
false positives under ``--max-false-positive-rate``, and writes them into a configuration
YAML.
"""

from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np

from epec_ground.cli._common import command, exit_status_help, run_guarded
from epec_ground.config import EpecConfig, load_config, save_config
from epec_ground.errors import EpecError, InputError
from epec_ground.fiducial import detect_ring, pose_through_pixel
from epec_ground.fiducial.tune import (
    LabelledSet,
    apply_thresholds,
    labelled_from_rows,
    load_labelled,
    tune_thresholds,
)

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
    from epec_ground.sim.render import face_on_pose, tilted_pose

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
    from epec_ground.sim.render import axis_angle_matrix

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
    from epec_ground.sim.render import crop_camera_model, render_eye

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
    from epec_ground.sim.conditions import Conditions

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
    from camera_models import triangulate
    from epec_ground.sim.conditions import Conditions, draw_scene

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
                rays = [c.unproject(d.center_px[None]) for c, d in zip(cameras, detections)]
                _, gap = triangulate(rays[0][0], rays[0][1], rays[1][0], rays[1][1])
                row["ray_gap_m"] = float(np.asarray(gap).reshape(-1)[0])
            rows.append(row)
        if progress is not None:
            progress(kind)
    return rows


EXIT_STATUSES = exit_status_help(
    "0  thresholds written",
    "1  written, but no correct detection passes them",
    "2  bad usage or input that cannot be read")


@command("epec-tune", EXIT_STATUSES)
@click.argument("labels", required=False, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--synthetic", "per_kind", type=click.IntRange(min=1), default=None,
              help="Render N scenes per condition and per negative kind instead of LABELS.")
@click.option("--camera-model", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Camera of the synthetic scenes (PDS3 product, JPL model file, YAML/JSON).")
@click.option("--right-camera-model",
              type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Right eye: synthetic stereo pairs, adding the ray gap to the search.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of --synthetic.")
@click.option("--config", "config_path", type=click.Path(dir_okay=False, path_type=Path),
              help="Base configuration (defaults when omitted).")
@click.option("--out", "out_path", type=click.Path(dir_okay=False, path_type=Path),
              required=True, help="Configuration YAML to write with the tuned thresholds.")
@click.option("--max-false-positive-rate", type=click.FloatRange(0, 1), default=0.01,
              show_default=True)
@click.option("--save-labels", type=click.Path(dir_okay=False, path_type=Path),
              help="Also write the synthetic labelled set as CSV.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def main(labels, per_kind, camera_model, right_camera_model, seed, config_path, out_path,
         max_false_positive_rate, save_labels, as_json):
    """Tune the ring-detection thresholds on LABELS (CSV/YAML) or on --synthetic scenes."""
    run_guarded("epec-tune", lambda: _run(labels, per_kind, camera_model, right_camera_model,
                                          seed, config_path, out_path, max_false_positive_rate,
                                          save_labels, as_json),
                json_error=(lambda message: {"error": message}) if as_json else None)


def _run(labels, per_kind, camera_model, right_camera_model, seed, config_path, out_path,
         max_false_positive_rate, save_labels, as_json) -> int:
    config = load_config(config_path)
    if (labels is None) == (per_kind is None):
        raise click.UsageError("give either LABELS or --synthetic N")
    if per_kind is not None:
        if camera_model is None:
            raise click.UsageError("--synthetic needs --camera-model")
        from camera_models import CameraModelError, load_model

        models = []
        for path in [camera_model] + ([right_camera_model] if right_camera_model else []):
            try:
                models.append(load_model(path))
            except CameraModelError as exc:
                raise InputError(str(exc), path=path) from exc
        rows = synthetic_rows(models[0], per_kind, config, np.random.default_rng(seed),
                              progress=lambda k: click.echo(f"rendered {k}", err=True),
                              right_camera=models[1] if len(models) > 1 else None)
        if save_labels is not None:
            _write_csv(rows, save_labels)
        labelled = labelled_from_rows(rows, "synthetic set")
    else:
        labelled = load_labelled(labels)
    result = tune_thresholds(labelled, max_false_positive_rate)
    save_config(apply_thresholds(config, result.thresholds), out_path)
    _print(result, labelled, out_path, as_json)
    return 0 if result.true_positives > 0 else 1


def _write_csv(rows: list[dict], path: Path) -> None:
    from epec_ground.fileio import atomic_write_text

    header = ["kind", "correct", "score", "contrast", "aspect_error", "peak_curvature"]
    if rows and "ray_gap_m" in rows[0]:
        header.append("ray_gap_m")
    lines = [",".join(header)] + [",".join(str(r[h]) for h in header) for r in rows]
    atomic_write_text(path, "\n".join(lines) + "\n")


def _print(result, labelled: LabelledSet, out_path: Path, as_json: bool) -> None:
    summary = {
        "thresholds": result.thresholds, "true_positives": result.true_positives,
        "false_positives": result.false_positives, "positives": result.positives,
        "negatives": result.negatives, "detection_rate": result.detection_rate,
        "false_positive_rate": result.false_positive_rate, "config": str(out_path),
    }
    if as_json:
        click.echo(json.dumps(summary, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"Thresholds ({labelled.positives} correct, "
                        f"{labelled.negatives} incorrect detections)")
    table.add_column("metric")
    table.add_column("threshold", justify="right")
    for name, value in result.thresholds.items():
        table.add_row(name, "off" if value is None else f"{value:.4g}")
    console = Console()
    console.print(table)
    console.print(f"kept {result.true_positives}/{result.positives} correct "
                  f"({100 * result.detection_rate:.1f} %), let through "
                  f"{result.false_positives}/{result.negatives} incorrect "
                  f"({100 * result.false_positive_rate:.2f} %); wrote {out_path}")
