"""Report pictures: both eyes cropped around the ring, with the predicted ring (kinematics,
blue) and the detected ring (green) drawn over them, as in paper Figures 13-15.

Drawn with OpenCV (anti-aliased, sub-pixel vertices): a picture costs milliseconds, so
every pair of a sol gets one. Pixels follow the JPL convention (integer coordinates at pixel
centres); the crop is enlarged by an integer factor with nearest-neighbour sampling, so an
image pixel stays a visible square and the overlays sit exactly where they belong.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from epec_ground.base.errors import OutputError
from epec_ground.base.fileio import atomic_write_bytes

#: Colours (BGR): predicted = commanded, blue circles; detected = green (paper Fig. 13).
PREDICTED_BGR = (255, 140, 30)
DETECTED_BGR = (40, 210, 40)
FAILED_BGR = (40, 40, 230)
PANEL_PX = 360          # the enlarged crop's width and height
_SHIFT = 4              # cv2 fixed-point bits for sub-pixel drawing


def _stretch(crop: np.ndarray) -> np.ndarray:
    """8-bit display of a DN crop: 1st to 99.5th percentile onto 0..255."""
    crop = crop.astype(np.float64)
    lo, hi = np.percentile(crop, [1.0, 99.5]) if crop.size else (0.0, 1.0)
    if hi <= lo:
        hi = lo + 1.0
    return np.clip((crop - lo) * (255.0 / (hi - lo)), 0, 255).astype(np.uint8)


def _ring_radius_px(det, centre_px: np.ndarray) -> float:
    edges = None if det is None else np.asarray(det.predicted_edges_px, dtype=float)
    if edges is None or edges.size == 0 or not np.any(np.isfinite(edges)):
        return 20.0
    outer = edges[-1][np.all(np.isfinite(edges[-1]), axis=1)]
    return float(np.max(np.linalg.norm(outer - centre_px, axis=1))) if len(outer) else 20.0


def _panel(image_dn: np.ndarray, det, detected_px, predicted_px, title: str,
           note: str | None = None) -> np.ndarray:
    """One eye: the crop, enlarged, with both rings and a title bar; ``note`` (why nothing
    was searched) is written under the title. The crop is centred on the detection, else
    on the prediction clipped to the image (a prediction outside it is still where the
    ring was expected), else on the image centre (no prediction at all, said in the note)."""
    height, width = image_dn.shape
    centre = detected_px if detected_px is not None else predicted_px
    if centre is None or not np.all(np.isfinite(centre)):
        centre = np.array([width / 2.0, height / 2.0])
        if det is None and note is not None:
            note = f"{note} (no prediction: image centre shown)"
    centre = np.clip(np.asarray(centre, dtype=float), [0.0, 0.0], [width - 1.0, height - 1.0])
    half = int(np.clip(np.ceil(1.6 * _ring_radius_px(det, np.asarray(centre))), 16, 200))
    cx, cy = (int(round(float(v))) for v in centre)
    x0, y0 = cx - half, cy - half
    size = 2 * half + 1
    crop = np.zeros((size, size), dtype=image_dn.dtype)
    sx0, sy0 = max(x0, 0), max(y0, 0)
    sx1, sy1 = min(x0 + size, width), min(y0 + size, height)
    if sx1 > sx0 and sy1 > sy0:
        crop[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = image_dn[sy0:sy1, sx0:sx1]
    scale = max(1, PANEL_PX // size)
    gray = cv2.resize(_stretch(crop), (size * scale, size * scale),
                      interpolation=cv2.INTER_NEAREST)
    canvas = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)

    def to_canvas(points_px: np.ndarray) -> np.ndarray:
        p = (np.asarray(points_px, dtype=float) - [x0, y0] + 0.5) * scale - 0.5
        return np.round(p * (1 << _SHIFT)).astype(np.int32)

    def polylines(edges, colour, thickness):
        if edges is None:
            return
        for ring in np.asarray(edges, dtype=float):
            ring = ring[np.all(np.isfinite(ring), axis=1)]
            if len(ring) >= 3:
                cv2.polylines(canvas, [to_canvas(ring)], True, colour, thickness, cv2.LINE_AA,
                              _SHIFT)

    if det is not None:
        polylines(det.predicted_edges_px, PREDICTED_BGR, 2)
    if predicted_px is not None:
        c = to_canvas(predicted_px)
        cv2.circle(canvas, tuple(int(v) for v in c), 6 << _SHIFT, PREDICTED_BGR, 2,
                   cv2.LINE_AA, _SHIFT)
    found = det is not None and bool(det.found)
    if det is not None and detected_px is not None:
        polylines(det.detected_edges_px, DETECTED_BGR if found else FAILED_BGR, 2)
    if detected_px is not None:
        c = to_canvas(detected_px)
        arm_px = 7 << _SHIFT
        colour = DETECTED_BGR if found else FAILED_BGR
        for dx, dy in ((1, 1), (1, -1)):
            p0 = (int(c[0] - dx * arm_px), int(c[1] - dy * arm_px))
            p1 = (int(c[0] + dx * arm_px), int(c[1] + dy * arm_px))
            cv2.line(canvas, p0, p1, colour, 2, cv2.LINE_AA, _SHIFT)

    bar = np.full((28 if note is None else 48, canvas.shape[1], 3), 245, np.uint8)
    cv2.putText(bar, title, (6, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (30, 30, 30), 1,
                cv2.LINE_AA)
    if note is not None:
        cv2.putText(bar, _fit_text(f"not searched: {note}", canvas.shape[1] - 12, 0.4),
                    (6, 39), cv2.FONT_HERSHEY_SIMPLEX, 0.4, FAILED_BGR, 1, cv2.LINE_AA)
    return np.vstack([bar, canvas])


def _fit_text(text: str, width_px: int, font_scale: float) -> str:
    """``text`` shortened with an ellipsis to fit ``width_px`` in the title bar's font."""
    while len(text) > 4:
        (w, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, font_scale, 1)
        if w <= width_px:
            break
        text = text[:-4].rstrip() + "..."
    return text


def _not_searched(measurement, eye: str) -> str | None:
    """Why the ring was not searched for in ``eye`` (its failed ``detected_<eye>`` check
    without a detection), or None."""
    if getattr(measurement, f"detection_{eye}") is not None:
        return None
    for check in measurement.checks:
        if check.name == f"detected_{eye}" and not check.passed:
            return check.detail or "the ring could not be searched for"
    return None


def _shown_centre(det, accepted_px):
    """The detected centre to draw: the accepted one, else a rejected detection's best match
    (drawn in red, as the failed detection of paper Figure 15)."""
    if accepted_px is not None:
        return accepted_px
    if det is None or det.center_px is None:
        return None
    centre = np.asarray(det.center_px, dtype=float).reshape(2)
    return centre if np.all(np.isfinite(centre)) else None


def shows_rejected_detection(measurement) -> bool:
    """True when :func:`pair_overlay` draws a rejected detection (red) in either eye, so the
    report's legend names red only where it appears."""
    m = measurement
    return any(det is not None and not bool(det.found) and _shown_centre(det, px) is not None
               for det, px in ((m.detection_left, m.left_px),
                               (m.detection_right, m.right_px)))


def pair_overlay(left_dn: np.ndarray, right_dn: np.ndarray, measurement) -> np.ndarray:
    """The BGR picture of one pair: left eye panel beside right eye panel."""
    m = measurement
    left = _panel(np.asarray(left_dn), m.detection_left,
                  _shown_centre(m.detection_left, m.left_px), m.predicted_left_px,
                  f"LEFT  {m.left_product_id}", _not_searched(m, "left"))
    right = _panel(np.asarray(right_dn), m.detection_right,
                   _shown_centre(m.detection_right, m.right_px), m.predicted_right_px,
                   f"RIGHT  {m.right_product_id}", _not_searched(m, "right"))
    height = max(left.shape[0], right.shape[0])

    def pad(panel):
        return np.vstack([panel, np.full((height - panel.shape[0], panel.shape[1], 3), 255,
                                         np.uint8)])

    gap = np.full((height, 8, 3), 255, np.uint8)
    return np.hstack([pad(left), gap, pad(right)])


def write_pair_overlay(path: str | Path, left_dn: np.ndarray, right_dn: np.ndarray,
                       measurement) -> Path:
    """Write :func:`pair_overlay` as a PNG, atomically."""
    path = Path(path)
    ok, png = cv2.imencode(".png", pair_overlay(left_dn, right_dn, measurement))
    if not ok:
        raise OutputError("cannot encode the report picture as PNG", path=path)
    atomic_write_bytes(path, png.tobytes())
    return path
