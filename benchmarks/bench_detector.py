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
percentile of the centre error of EPEC's detector, of the previous detector
(``detector_previous``, before issue 14) and of two OpenCV baselines (see
``detector_baselines``; HoughCircles was dropped); the Cramér-Rao lower bound of the centre,
sqrt(trace(F⁻¹)) with the Fisher information ``F = Σ ∂μ/∂c ∂μ/∂cᵀ / σ²`` from noise-free
renders of the same scene with the ring centre moved ±0.2 px, over the ring's
neighbourhood (σ² the render's per-pixel noise variance plus 1/12 DN² of quantization), and
the ratio of EPEC's RMS to it; the bias (length of the mean error) and the RMS of the
per-axis z-scores ``error / sigma_px``; median time per eye of EPEC's detector, the
previous one, ``cv2.matchTemplate`` alone on the same window and the NCC baseline
including the rendering of its template, each measured on the same image in one run.

Real terrain: ring predictions on a grid over the real FHAZ frames (no ring in them) with
the default thresholds, and composites: the rendered turret pasted into the real frames.

False positives: negatives of five kinds (ring absent from the face, ring more than half
occluded, arm far from its predicted pose so the ring is outside the window, arm out of
the picture so the window holds only ground, the same among ring-sized pebbles). The
thresholds are tuned with ``epec_ground.fiducial.tune`` on the even-numbered scenes of
every kind and condition and evaluated on the odd-numbered ones.

Run: ``.venv/bin/python benchmarks/bench_detector.py [--per-condition 200] [--negatives 1000]
[--terrain-spacing 20] [--composites 50] [--write]`` (``--write`` rewrites the section of
docs/benchmarks.md; otherwise the report is only printed).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _report import WRITE, markdown_table, write_section  # noqa: E402
from detector_baselines import (  # noqa: E402
    ellipse_fit_centre,
    match_template_alone,
    ncc_centre,
)
from detector_previous import previous_centre  # noqa: E402

from camera_models import crop_camera_model, load_model  # noqa: E402
from epec_ground.base.errors import DetectionError  # noqa: E402
from epec_ground.config import EpecConfig  # noqa: E402
from epec_ground.downlink.pds3 import read_pds3  # noqa: E402
from epec_ground.fiducial import detect_ring, pose_through_pixel  # noqa: E402
from epec_ground.fiducial.detect import _detection_window, search_arguments  # noqa: E402
from epec_ground.fiducial.search import search_offset  # noqa: E402
from epec_ground.fiducial.template import project_circles_px, ring_template  # noqa: E402
from epec_ground.fiducial.tune import (  # noqa: E402
    METRICS,
    LabelledSet,
    passes,
    tune_thresholds,
)
from epec_ground.sim.conditions import Conditions  # noqa: E402
from epec_ground.sim.render import render_eye  # noqa: E402
from epec_ground.sim.scenes import (  # noqa: E402
    SYNTHETIC_NEGATIVES,
    kinematic_error,
    negative_scene,
    random_true_pose,
    render_scene,
    terrain_grid_poses,
    thresholds_off,
)

NEGATIVES = (*SYNTHETIC_NEGATIVES, "clutter_out_of_view")

REPO = Path(__file__).resolve().parents[1]
PRODUCT = REPO.parent / "shared" / "data" / "mer" / "1F483288473EFFCMUFP1214L0M1.IMG"
CONDITIONS = ("clean", "noise", "heavy_noise", "blur", "glare", "shadow", "hard_shadow",
              "occlusion", "low_contrast", "exposure_low", "exposure_high", "oblique",
              "reversed_polarity", "dark_ring")
FHAZ = ("1F483288473EFFCMUFP1214L0M1.IMG", "1F490747543EFFCNY9P1214L0M1.IMG")
NOISE_DOMINATED = ("noise", "heavy_noise", "low_contrast", "exposure_low")
TARGET_RMS_PX = {"glare": 0.1, "shadow": 0.1, "occlusion": 0.1}
CORRECT_PX = 1.0
CRB_STEP_PX = 0.2
# HoughCircles was dropped (issue 17): one untuned parameter set found 9-55 % of clean
# rings, which says nothing about the method; fitEllipse and NCC stand for the classics.
BASELINES = {"fitEllipse": ellipse_fit_centre, "NCC": ncc_centre}


def cramer_rao_px(camera, eye, origin) -> float:
    """sqrt(trace(F^-1)) of the 2-D ring centre for one rendered image.

    ``F = Σ ∂μ/∂c ∂μ/∂cᵀ / σ²`` with ``∂μ/∂c`` the derivative of the noise-free render with
    respect to the image position of the ring centre, by central differences of noise-free
    renders of the same scene with the tool moved so that its centre moves ±CRB_STEP_PX in
    x and in y, summed over the ring's neighbourhood (inside the circle half-way between the
    ring and the face's edge: the information the ring carries, which is what the detector
    uses), and σ² the render's per-pixel noise variance plus 1/12 DN² of quantization."""
    crop_camera = crop_camera_model(camera, origin)
    noise_free = eye.conditions.replace(read_noise_dn=0.0, shot_noise_scale=0.0, tilt_rad=0.0)
    derivatives = []
    for axis in (np.array([1.0, 0.0]), np.array([0.0, 1.0])):
        images = []
        for sign in (1.0, -1.0):
            pose = pose_through_pixel(crop_camera, eye.rover_T_tool,
                                      eye.ring_center_px + sign * CRB_STEP_PX * axis)
            images.append(render_eye(crop_camera, pose, CONFIG.fiducial, noise_free,
                                     np.random.default_rng(0), image_shape=eye.image_dn.shape,
                                     scene=eye.scene).image_clean)
        derivatives.append((images[0] - images[1]) / (2 * CRB_STEP_PX))
    # the ring's information only: pixels within half-way from the ring to the face's edge
    # (the face's outer edge and the bezel also move with the tool, but are not the ring)
    radius = 0.5 * (CONFIG.fiducial.outer_radius_m + CONFIG.fiducial.face_radius_m)
    theta = np.linspace(0, 2 * np.pi, 180, endpoint=False)
    polygon = project_circles_px(crop_camera, eye.rover_T_tool, np.array([radius]), theta)[0]
    mask = np.zeros(eye.image_dn.shape, np.uint8)
    cv2.fillPoly(mask, [np.round(polygon * 16).astype(np.int32)], 1, shift=4)
    weight = mask / (np.asarray(eye.noise_sigma_dn) ** 2 + 1.0 / 12.0)
    gx, gy = derivatives
    fisher = np.array([[np.sum(weight * gx * gx), np.sum(weight * gx * gy)],
                       [np.sum(weight * gx * gy), np.sum(weight * gy * gy)]])
    return float(np.sqrt(np.trace(np.linalg.inv(fisher))))


#: Every method's time on an image is the best of this many calls, side by side in one run
#: (the first call's is kept too): a shared machine's other jobs and the baselines' own
#: OpenCV thread pool, still spinning after their calls, only ever add time.
TIMING_REPEATS = 3


def timed(row: dict, label: str, method, *args):
    """``method(*args)``, called ``TIMING_REPEATS`` times: the first call's result; its wall
    time, the best wall time and the best CPU time of this thread are written into ``row``
    (``first_<label>_s``, ``wall_<label>_s``, ``cpu_<label>_s``)."""
    walls, cpus = [], []
    for repeat in range(TIMING_REPEATS):
        wall, cpu = time.perf_counter(), time.thread_time()
        result = method(*args)
        cpus.append(time.thread_time() - cpu)
        walls.append(time.perf_counter() - wall)
        if repeat == 0:
            first = result
    row[f"first_{label}_s"], row[f"wall_{label}_s"], row[f"cpu_{label}_s"] = \
        walls[0], min(walls), min(cpus)
    return first


def search_inputs(frame, camera, predicted) -> tuple:
    """What ``detect_ring`` gives its pixel-level search: the detection's float64 window of
    the frame and the kinematic template in it (prepared outside ``search_alone``'s time, as
    matchTemplate's window and template are)."""
    template = ring_template(camera, predicted, CONFIG.fiducial, CONFIG.detector.points_per_circle)
    window, origin = _detection_window(frame, template, float(CONFIG.detector.search_window_px),
                                       CONFIG.detector.edge_offset_px)
    return window, template.shifted(-origin)


def search_alone(window, template):
    """EPEC's pixel-level search alone, as ``detect_ring`` runs it (smoothing, pyramid,
    per-sector coarse grid over the same window, candidates, the 0.5 px stage): the part of
    the detector that ``cv2.matchTemplate`` alone stands for."""
    return search_offset(window, template, search_arguments(CONFIG.detector), polish=False)


def metric_row(det) -> dict:
    return {"score": det.score, "contrast": det.contrast, "aspect_error": det.aspect_error,
            "peak_curvature": det.peak_curvature}


def run_positives(camera, per_condition: int, crb_per_condition: int, rng) -> list[dict]:
    rows = []
    for name in CONDITIONS:
        conditions = Conditions.preset(name)
        for index in range(per_condition):
            tilt_max = 0.0 if name == "oblique" else np.radians(60)
            true_pose = random_true_pose(camera, rng, tilt_max)
            centre_guess, _ = camera.project(true_pose[:3, 3])
            frame, eye, origin = render_scene(camera, true_pose, conditions, CONFIG.fiducial,
                                              rng, centre_guess)
            truth = eye.ring_center_px + origin
            predicted = kinematic_error(eye.rover_T_tool, rng)
            row = {"kind": name, "index": index, "positive": True}
            det = timed(row, "epec", detect_ring, frame, camera, predicted, CONFIG)
            row["error_epec"] = float(np.linalg.norm(det.center_px - truth))
            row["dx_epec"], row["dy_epec"] = (float(v) for v in det.center_px - truth)
            row["zx"], row["zy"] = (float(v) for v in (det.center_px - truth) / det.sigma_px)
            previous = timed(row, "previous", previous_centre, frame, camera, predicted, CONFIG)
            row["error_previous"] = float(np.linalg.norm(previous - truth))
            args = (frame, camera, predicted, CONFIG.fiducial, CONFIG.detector.search_window_px)
            match_template_alone(*args)                  # renders and caches the template
            timed(row, "matchTemplate", match_template_alone, *args)
            timed(row, "search", search_alone, *search_inputs(frame, camera, predicted))
            row["edge"] = det.at_window_edge
            row.update(metric_row(det))
            for label, method in BASELINES.items():
                found = timed(row, label, method, *args)
                row[f"error_{label}"] = np.inf if found is None else \
                    float(np.linalg.norm(found - truth))
            row["crb_px"] = cramer_rao_px(camera, eye, origin) if index < crb_per_condition \
                else np.nan
            row["offset_px"] = float(np.linalg.norm(truth - det.predicted_center_px))
            rows.append(row)
        print(f"  {name}: done", file=sys.stderr, flush=True)
    return rows


def run_negatives(camera, count: int, rng) -> list[dict]:
    rows = []
    per_kind = int(np.ceil(count / len(NEGATIVES)))
    for kind in NEGATIVES:
        for index in range(per_kind):
            if kind == "clutter_out_of_view":
                # the window holds only ground strewn with ring-sized pebbles
                true_pose, predicted_pose, _ = negative_scene(camera, "out_of_view", rng)
                conditions = Conditions.preset("clutter")
            else:
                true_pose, predicted_pose, conditions = negative_scene(camera, kind, rng)
            predicted_centre, _ = camera.project(predicted_pose[:3, 3])
            frame, _, _ = render_scene(camera, true_pose, conditions, CONFIG.fiducial, rng,
                                       predicted_centre)
            det = detect_ring(frame, camera, predicted_pose, CONFIG)
            row = {"kind": kind, "index": index, "positive": False, "edge": det.at_window_edge}
            row.update(metric_row(det))
            rows.append(row)
        print(f"  negatives {kind}: done", file=sys.stderr, flush=True)
    return rows


def run_terrain_grid(spacing_px: float) -> list[dict]:
    """Ring predictions on a grid over the real FHAZ frames (no ring there): every
    ``spacing_px``, at 0.6 and 0.9 m, face-on and tilted 34 degrees (issue 14)."""
    rows = []
    for name in FHAZ:
        product = read_pds3(PRODUCT.parent / name)
        for pose in terrain_grid_poses(product.camera_model, product.image_dn.shape,
                                       spacing_px, seed=1):
            try:
                det = detect_ring(product.image_dn, product.camera_model, pose, EpecConfig())
            except DetectionError:
                continue
            rows.append({"product": name, "found": bool(det.found), "score": det.score,
                         "contrast": det.contrast})
        print(f"  terrain grid {name}: done", file=sys.stderr, flush=True)
    return rows


def run_composites(camera, per_frame: int, rng) -> list[dict]:
    """The rendered instrument pasted into the real FHAZ frames: only the pixels of the
    turret (inside the face's edge plus the bezel, from the true pose), scaled so that the
    render's terrain level matches the real terrain's median around the paste (issue 14).
    The render's own terrain outside the turret is not pasted."""
    rows = []
    for name in FHAZ:
        product = read_pds3(PRODUCT.parent / name)
        real = product.image_dn.astype(np.float64)
        for _ in range(per_frame):
            true_pose = random_true_pose(product.camera_model, rng, np.radians(60))
            centre_guess, _ = product.camera_model.project(true_pose[:3, 3])
            conditions = Conditions.preset("noise")
            frame, eye, origin = render_scene(product.camera_model, true_pose, conditions,
                                              CONFIG.fiducial, rng, centre_guess)
            crop_camera = crop_camera_model(product.camera_model, origin)
            theta = np.linspace(0, 2 * np.pi, 180, endpoint=False)
            outline = project_circles_px(crop_camera, eye.rover_T_tool,
                                         np.array([CONFIG.fiducial.face_radius_m + 0.004]),
                                         theta)[0]
            mask = np.zeros(eye.image_dn.shape, np.uint8)
            cv2.fillPoly(mask, [np.round(outline * 16).astype(np.int32)], 1, shift=4)
            x0, y0 = origin.astype(int)
            size = eye.image_dn.shape[0]
            patch = real[y0:y0 + size, x0:x0 + size]
            gain = np.median(patch[mask == 0]) / conditions.terrain_mean_dn
            composite = real.copy()
            composite[y0:y0 + size, x0:x0 + size] = np.where(
                mask > 0, eye.image_dn.astype(np.float64) * gain, patch)
            composite = np.clip(np.round(composite), 0, 4095).astype(np.uint16)
            truth = eye.ring_center_px + origin
            predicted = kinematic_error(eye.rover_T_tool, rng)
            det = detect_ring(composite, product.camera_model, predicted, EpecConfig())
            error = det.center_px - truth
            rows.append({"product": name, "found": bool(det.found),
                         "error": float(np.hypot(*error)),
                         "z": [float(v) for v in error / det.sigma_px]})
        print(f"  composites {name}: done", file=sys.stderr, flush=True)
    return rows


def terrain_report(grid: list[dict], composites: list[dict], spacing_px: float) -> str:
    accepted = sum(r["found"] for r in grid)
    scores = np.array([r["score"] for r in grid])
    found = np.array([r["found"] for r in composites])
    errors = np.array([r["error"] for r in composites])
    ok = found & (errors < CORRECT_PX)
    z = np.array([r["z"] for r, g in zip(composites, ok) if g]).reshape(-1, 2)
    rms = np.sqrt(np.mean(errors[ok] ** 2)) if ok.any() else float("nan")
    return f"""
Real terrain (the Opportunity FHAZ frames {', '.join(FHAZ)}, arm out of view): ring
predictions every {spacing_px:g} px over each frame, at 0.6 and 0.9 m, face-on and tilted
34 degrees, default configuration: **{accepted} accepted of {len(grid)}** (score median
{np.median(scores):.3f}, 99th percentile {np.percentile(scores, 99):.3f}, max
{scores.max():.3f}; threshold 0.77).

Composite (the rendered turret, `noise` preset, pasted into the real frames at random
places, its brightness scaled to the real terrain's median around it; only the turret's
pixels are pasted): {len(composites)} images, found and within {CORRECT_PX:g} px:
{100 * ok.mean():.1f} %, RMS {rms:.4f} px, sigma z RMS
{np.sqrt(np.mean(z ** 2)) if z.size else float('nan'):.2f}.
"""


def labelled(rows: list[dict]) -> LabelledSet:
    correct = np.array([r["positive"] and r["error_epec"] < CORRECT_PX for r in rows])
    names = ("score", "contrast", "aspect_error", "peak_curvature")
    return LabelledSet(correct, {n: np.array([r[n] for r in rows], float) for n in names})


def stats(errors: np.ndarray) -> tuple[str, str, str]:
    ok = errors < CORRECT_PX
    rms = f"{np.sqrt(np.mean(errors[ok] ** 2)):.3f}" if np.any(ok) else "-"
    with np.errstate(invalid="ignore"):
        p95 = np.percentile(errors, 95)
    return f"{100 * ok.mean():.1f}", rms, (f"{p95:.3f}" if np.isfinite(p95) else "none")


def report(positives: list[dict], negatives: list[dict], crb_n: int) -> str:
    header = ["condition", "n", "EPEC ok %", "EPEC RMS px", "EPEC p95 px", "previous RMS px"]
    for label in BASELINES:
        header += [f"{label} ok %", f"{label} RMS px", f"{label} p95 px"]
    header += ["CRB px", "RMS/CRB", "bias px", "sigma z RMS", "EPEC ms (first call)",
               "previous ms (first call)", "matchTemplate alone ms (first call)",
               "NCC ms (first call)"]
    table = []
    for name in CONDITIONS:
        rows = [r for r in positives if r["kind"] == name]
        line = [name, len(rows), *stats(np.array([r["error_epec"] for r in rows])),
                stats(np.array([r["error_previous"] for r in rows]))[1]]
        for label in BASELINES:
            line += list(stats(np.array([r[f"error_{label}"] for r in rows])))
        crb = np.sqrt(np.nanmean([r["crb_px"] ** 2 for r in rows]))
        ours = np.array([r["error_epec"] for r in rows])
        rms = np.sqrt(np.mean(ours[ours < CORRECT_PX] ** 2))
        ratio = f"{rms / crb:.1f}" if name in NOISE_DOMINATED else f"({rms / crb:.0f})"

        def ms(key, rows=rows):
            return 1e3 * np.median([r[key] for r in rows])

        ok = ours < CORRECT_PX
        bias = np.hypot(np.mean([r["dx_epec"] for r, g in zip(rows, ok) if g]),
                        np.mean([r["dy_epec"] for r, g in zip(rows, ok) if g]))
        z = np.array([[r["zx"], r["zy"]] for r, g in zip(rows, ok) if g])
        line += [f"{crb:.4f}", ratio, f"{bias:.4f}", f"{np.sqrt(np.mean(z ** 2)):.2f}",
                 f"{ms('wall_epec_s'):.2f} ({ms('first_epec_s'):.2f})",
                 f"{ms('wall_previous_s'):.2f} ({ms('first_previous_s'):.2f})",
                 f"{ms('wall_matchTemplate_s'):.2f} ({ms('first_matchTemplate_s'):.2f})",
                 f"{ms('wall_NCC_s'):.1f} ({ms('first_NCC_s'):.1f})"]
        table.append(line)

    # two-fold cross-validation: thresholds tuned on the even-numbered scenes judge the
    # odd-numbered ones and vice versa, so every image is judged by thresholds that never
    # saw it; the thresholds on everything are the configuration defaults
    everything = positives + negatives
    folds = [[r for r in everything if r["index"] % 2 == parity] for parity in (0, 1)]
    tuned_on = [tune_thresholds(labelled([r for r in fold if not r["edge"]])) for fold in folds]
    overall = tune_thresholds(labelled([r for r in everything if not r["edge"]]))

    def accepted(rows, thresholds):
        return passes(labelled(rows), thresholds) & ~np.array([r["edge"] for r in rows],
                                                               dtype=bool)

    judged = {id(r): bool(ok) for parity in (0, 1) for r, ok in zip(
        folds[1 - parity], accepted(folds[1 - parity], tuned_on[parity].thresholds))}
    neg_ok = np.array([judged[id(r)] for r in negatives])
    pos_ok = np.array([judged[id(r)] for r in positives])
    pos_correct = np.array([r["error_epec"] < CORRECT_PX for r in positives])
    fp_rows = [[kind, sum(r["kind"] == kind for r in negatives),
                int(sum(a for a, r in zip(neg_ok, negatives) if r["kind"] == kind))]
               for kind in NEGATIVES]
    kinds = np.array([r["kind"] for r in positives])
    # what an operator runs: the configuration's own thresholds
    defaults = {name: getattr(getattr(EpecConfig(), section), key)
                for name, (_, section, key) in METRICS.items() if section == "detector"}
    default_neg = accepted(negatives, defaults)
    default_pos = accepted(positives, defaults) & pos_correct
    det_rows = [[name, f"{100 * np.mean((pos_ok & pos_correct)[kinds == name]):.1f}",
                 f"{100 * np.mean(default_pos[kinds == name]):.1f}"] for name in CONDITIONS]

    def listed(result):
        return ", ".join(f"`{k}` {'off' if v is None else f'{v:.4g}'}"
                         for k, v in result.thresholds.items())

    offsets = np.array([r["offset_px"] for r in positives])
    speed = {key.replace("wall_", ""): 1e3 * np.median([r[f"{key}_s"] for r in positives])
             for key in ("wall_epec", "first_epec", "cpu_epec", "wall_matchTemplate",
                         "first_matchTemplate", "wall_search")}
    return f"""
{len(positives)} positive images ({len(positives) // len(CONDITIONS)} per condition) and
{len(negatives)} negatives, one run. Kinematic error of the predicted pose: median
{np.median(offsets):.1f} px, 95th percentile {np.percentile(offsets, 95):.1f} px of image
offset. "ok %": centre within {CORRECT_PX:g} px of truth; RMS over those, p95 over all
(`none`: the method returned nothing on more than 5 % of the images). Times are medians per
eye on a 1024 x 1024 frame with a 64 px window, wall time, each method called
{TIMING_REPEATS} times on every image side by side in one run: the best of the calls, and
(in parentheses) the first, whose caches are cold after the rendering and the other
methods (a shared 2-core machine with other jobs running: compare the columns rather than
the absolute values). NCC's time includes the rendering of its template at the predicted
pose. "previous" is the detector before issue 14 (`benchmarks/detector_previous.py`): it
shares the package's coarse-to-fine search, compiled since, and has no sub-pixel edge fit,
covariance or per-sector metrics, so its time is not the 4 ms it took when the issue was
filed: it is the search, a second projection of the template and a range search, without
the fit (as its accuracy under shadow and glare shows).

**Speed, all {len(positives)} images:** EPEC's detector {speed['epec']:.2f} ms per eye
(first call {speed['first_epec']:.2f} ms; {speed['cpu_epec']:.2f} ms of this thread's CPU),
`cv2.matchTemplate` alone on the same window {speed['matchTemplate']:.2f} ms (first call
{speed['first_matchTemplate']:.2f} ms): {speed['epec'] / speed['matchTemplate']:.1f}x
matchTemplate's time, for the template's projection through the camera model, the search,
the sub-pixel edge fit, eq. 3 on the fitted template, the covariance and the four rejection
metrics. EPEC's pixel-level search alone, the counterpart of matchTemplate alone
(smoothing, pyramid, per-sector coarse grid over the same window, its candidates and the
0.5 px stage): {speed['search']:.2f} ms.

CRB: RMS over the first {crb_n} images of each condition of the per-image bound
sqrt(trace(F^-1)); RMS/CRB in parentheses where noise does not dominate (quantization
only: the bound is not a useful reference there).

{markdown_table(header, table)}

False positives (paper §3.2, Table I): thresholds found by `epec_ground.fiducial.tune`
(exhaustive search, false positives under 1 %) on the even-numbered scenes were applied to
the odd-numbered ones and vice versa (two-fold cross-validation), so every image below was
judged by thresholds tuned without it ({listed(tuned_on[0])} / {listed(tuned_on[1])}); a
best match on the border of the window is always rejected. Negatives accepted:
{int(neg_ok.sum())} of {len(negatives)} ({100 * neg_ok.mean():.2f} %); wrong centres
(> {CORRECT_PX:g} px) accepted: {int((pos_ok & ~pos_correct).sum())} of
{int((~pos_correct).sum())}; correct detections kept: {100 * np.mean(pos_ok & pos_correct):.2f} %
of the {len(positives)} positives. Tuned on all of them ({overall.positives} correct,
{overall.negatives} incorrect detections: {overall.true_positives} kept,
{overall.false_positives} let through): {listed(overall)}; rounded (0.77, 0.29), these
are the configuration defaults. At the configuration's own thresholds
({", ".join(f"`{k}` {v:g}" for k, v in defaults.items())}), what `epec-correct` applies:
negatives accepted {int(default_neg.sum())} of {len(negatives)}, correct detections kept
{100 * np.mean(default_pos):.2f} %.

{markdown_table(["negative kind", "n", "accepted", "accepted at the defaults"],
                [row + [int(sum(a for a, r in zip(default_neg, negatives) if r["kind"] == row[0]))]
                 for row in fp_rows])}

{markdown_table(["condition", "correct detections kept %", "kept at the defaults %"], det_rows)}
"""


CONFIG = thresholds_off(EpecConfig())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-condition", type=int, default=200)
    parser.add_argument("--crb-per-condition", type=int, default=25)
    parser.add_argument("--negatives", type=int, default=1000)
    parser.add_argument("--terrain-spacing", type=float, default=20.0,
                        help="grid spacing (px) of the real-terrain false-accept test")
    parser.add_argument("--composites", type=int, default=50, help="per real frame")
    parser.add_argument("--seed", type=int, default=2007)
    parser.add_argument("--write", action="store_true",
                        help="write the section of docs/benchmarks.md (otherwise print only)")
    parser.add_argument("--rows", type=Path, help="JSON file of per-image results: written "
                        "after a run; with --report-only, read instead of rendering")
    parser.add_argument("--report-only", action="store_true")
    parser.add_argument("--points-per-circle", type=int,
                        help="template points per circle (detector.points_per_circle; default "
                        "the configuration's): the trade of accuracy for time, not written")
    args = parser.parse_args()
    if args.points_per_circle is not None:
        global CONFIG
        detector = CONFIG.detector.model_copy(update={"points_per_circle": args.points_per_circle})
        CONFIG = CONFIG.model_copy(update={"detector": detector})
    if args.report_only:
        positives, negatives, grid, composites = json.loads(args.rows.read_text(encoding="utf-8"))
    else:
        camera = load_model(PRODUCT)
        rng = np.random.default_rng(args.seed)
        positives = run_positives(camera, args.per_condition, args.crb_per_condition, rng)
        negatives = run_negatives(camera, args.negatives, rng)
        grid = run_terrain_grid(args.terrain_spacing)
        composites = run_composites(camera, args.composites, rng)
        if args.rows is not None:
            args.rows.write_text(json.dumps([positives, negatives, grid, composites],
                                            default=float), encoding="utf-8")
    command = (f".venv/bin/python benchmarks/bench_detector.py "
               f"--per-condition {args.per_condition} "
               f"--crb-per-condition {args.crb_per_condition} --negatives {args.negatives} "
               f"--terrain-spacing {args.terrain_spacing:g} --composites {args.composites} "
               f"--seed {args.seed} --write")
    body = report(positives, negatives, min(args.crb_per_condition, args.per_condition)) + \
        terrain_report(grid, composites, args.terrain_spacing)
    print(body)
    # _report takes --write off the command line (or EPEC_BENCH_WRITE); another configuration
    # than the default is printed only
    if (args.write or WRITE) and args.points_per_circle is None:
        write_section("detector", "Ring detector (paper §3.2)", command, body)


if __name__ == "__main__":
    main()
