"""Points per second of camera_models' project and unproject (CAHV, CAHVOR, CAHVORE) at
N = 1e6 on one core, beside what a user would otherwise pick, OpenCV's ``projectPoints``
with its rational model and its fisheye model (fitted to the same camera, on the same
points), and a plain per-point Python loop of the same cmod maths; every side best of
``--repeats``. With ``--write`` (``make bench``) it rewrites the section "camera_models" of
docs/benchmarks.md.

Run: ``.venv/bin/python benchmarks/bench_camera_models.py [--n 1000000] [--loop-n 3000] [--write]``
"""

from __future__ import annotations

import os

# one core: keep BLAS (used by the (N,3) @ (3,) products) single-threaded
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))
from _report import markdown_table, write_section  # noqa: E402

from camera_models import load_model  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("EPEC_SHARED", REPO.parent / "shared"))
PRODUCTS = {
    "CAHV": "2n295043924fflb1dnp1979l0m1.img",
    "CAHVOR": "2n292280938effb100p0703l0m1.img",
    "CAHVORE": "1F483288473EFFCMUFP1214L0M1.IMG",
}


# ----------------------------------------------------------------------------------------
# the baseline: the same maths, one point at a time


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _scale(s, a):
    return (s * a[0], s * a[1], s * a[2])


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def loop_project(m, point):
    """cmod 3d_to_2d for one point (no partials)."""
    p_c = _sub(point, m["c"])
    if m["kind"] == "CAHV":
        rp = p_c
    elif m["kind"] == "CAHVOR":
        omega = _dot(p_c, m["o"])
        lam = _sub(p_c, _scale(omega, m["o"]))
        tau = _dot(lam, lam) / (omega * omega)
        r = m["r"]
        mu = r[0] + r[1] * tau + r[2] * tau * tau
        rp = _add(p_c, _scale(mu, lam))
    else:
        o, r, e, lin = m["o"], m["r"], m["e"], m["linearity"]
        zeta = _dot(p_c, o)
        lam3 = _sub(p_c, _scale(zeta, o))
        lam = math.sqrt(_dot(lam3, lam3))
        theta = math.atan2(lam, zeta)
        for _ in range(99):
            costh, sinth = math.cos(theta), math.sin(theta)
            th2 = theta * theta
            poly_e = e[0] + e[1] * th2 + e[2] * th2 * th2
            upsilon = (zeta * costh + lam * sinth - (1 - costh) * poly_e
                       - (theta - sinth) * (2 * e[1] * theta + 4 * e[2] * th2 * theta))
            dtheta = (zeta * sinth - lam * costh - (theta - sinth) * poly_e) / upsilon
            theta -= dtheta
            if abs(dtheta) < 1e-8:
                break
        if lin > 1e-15:
            chi = math.tan(lin * theta) / lin
        elif lin < -1e-15:
            chi = math.sin(lin * theta) / lin
        else:
            chi = theta
        mu = r[0] + r[1] * chi * chi + r[2] * chi**4
        rp = _add(_scale(lam / chi, o), _scale(1 + mu, lam3))
    alpha = _dot(rp, m["a"])
    return _dot(rp, m["h"]) / alpha, _dot(rp, m["v"]) / alpha


def loop_unproject(m, pixel):
    """cmod 2d_to_3d for one pixel (no partials): origin, direction."""
    x, y = pixel
    a, h, v, c = m["a"], m["h"], m["v"], m["c"]
    f = _sub(v, _scale(y, a))
    g = _sub(h, _scale(x, a))
    w = _cross(f, g)
    if m["kind"] in ("CAHV", "CAHVOR"):
        mag = math.sqrt(_dot(w, w))
        sgn = 1.0 if _dot(_cross(v, h), a) >= 0 else -1.0
        rr = _scale(sgn / mag, w)
        if m["kind"] == "CAHV":
            return c, rr
        o, r = m["o"], m["r"]
        omega = _dot(rr, o)
        lam = _sub(rr, _scale(omega, o))
        tau = _dot(lam, lam) / (omega * omega)
        k1, k3, k5 = 1 + r[0], r[1] * tau, r[2] * tau * tau
        u = 1 - (r[0] + k3 + k5)
        for _ in range(20):
            u2 = u * u
            du = (((k5 * u2 + k3) * u2 + k1) * u - 1) / ((5 * k5 * u2 + 3 * k3) * u2 + k1)
            u -= du
            if abs(du) < 1e-8:
                break
        d = _sub(rr, _scale(1 - u, lam))
        return c, _scale(1 / math.sqrt(_dot(d, d)), d)
    o, r, e, lin = m["o"], m["r"], m["e"], m["linearity"]
    rp = _scale(1 / _dot(a, _cross(v, h)), w)
    zetap = _dot(rp, o)
    lamp3 = _sub(rp, _scale(zetap, o))
    lamp = math.sqrt(_dot(lamp3, lamp3))
    chip = lamp / zetap
    chi = chip
    for _ in range(99):
        ch2 = chi * chi
        dchi = ((1 + r[0]) * chi + r[1] * ch2 * chi + r[2] * ch2 * ch2 * chi - chip) / (
            (1 + r[0]) + 3 * r[1] * ch2 + 5 * r[2] * ch2 * ch2
        )
        chi -= dchi
        if abs(dchi) < 1e-8:
            break
    if lin > 1e-15:
        theta = math.atan(lin * chi) / lin
    elif lin < -1e-15:
        theta = math.asin(lin * chi) / lin
    else:
        theta = chi
    th2 = theta * theta
    shift = (theta / math.sin(theta) - 1) * (e[0] + e[1] * th2 + e[2] * th2 * th2)
    origin = _add(c, _scale(shift, o))
    direction = _add(_scale(math.sin(theta) / lamp, lamp3), _scale(math.cos(theta), o))
    return origin, direction


# ----------------------------------------------------------------------------------------
# what a user would otherwise pick: OpenCV's own models, fitted to the same camera


def opencv_pose(model):
    """Rodrigues vector, translation and camera matrix of the model's CAHV part: rows
    H' = (H - hc A) / hs, V' = (V - vc A) / vs, A of the rotation (the pinhole that CAHV
    is), so that OpenCV sees the rover-frame points through the same camera."""
    import cv2

    hc, vc = model.image_center_px()
    hs, vs = model.focal_lengths_px()
    a, h, v = (np.asarray(x, dtype=float) for x in (model.a, model.h, model.v))
    rotation = np.stack([(h - hc * a) / hs, (v - vc * a) / vs, a])
    u, _, wt = np.linalg.svd(rotation)              # the nearest rotation (CAHV is not exact)
    rotation = u @ wt
    rvec, _ = cv2.Rodrigues(rotation)
    tvec = -rotation @ np.asarray(model.c, dtype=float)
    camera = np.array([[hs, 0.0, hc], [0.0, vs, vc], [0.0, 0.0, 1.0]])
    return rvec, tvec.reshape(3, 1), camera


def fit_opencv(model, points, pixels, which: str):
    """OpenCV's model fitted by least squares to the JPL model's pixels of ``points`` (a
    calibration, as cv2.calibrateCamera would do from these correspondences): pose,
    focal lengths, centre and distortion, ``which`` = ``"rational"`` (k1..k6, p1, p2,
    ``cv2.projectPoints``) or ``"fisheye"`` (k1..k4, ``cv2.fisheye.projectPoints``),
    started from the model's CAHV part. Only points within 80 degrees of the axis are
    fitted (neither OpenCV model reaches the MER hazcam's 90-degree corners). Returns
    (project(points) -> pixels, RMS of the fit in px)."""
    import cv2
    from scipy.optimize import least_squares

    rvec, tvec, camera0 = opencv_pose(model)
    n_dist = 8 if which == "rational" else 4

    def project(params, pts):
        camera = np.array([[params[6], 0.0, params[8]], [0.0, params[7], params[9]],
                           [0.0, 0.0, 1.0]])
        r, t, dist = params[:3].reshape(3, 1), params[3:6].reshape(3, 1), params[10:]
        if which == "rational":
            out, _ = cv2.projectPoints(pts, r, t, camera, dist)
        else:
            out, _ = cv2.fisheye.projectPoints(pts.reshape(-1, 1, 3), r, t, camera, dist)
        return out.reshape(-1, 2)

    axis = np.asarray(model.a, dtype=float)
    rays = points - np.asarray(model.c, dtype=float)
    cos_off_axis = rays @ axis / np.linalg.norm(rays, axis=1)
    keep = cos_off_axis > np.cos(np.radians(80.0))
    start = np.concatenate([rvec.ravel(), tvec.ravel(),
                            [camera0[0, 0], camera0[1, 1], camera0[0, 2], camera0[1, 2]],
                            np.zeros(n_dist)])
    fit = least_squares(lambda q: (project(q, points[keep]) - pixels[keep]).ravel(), start,
                        method="lm", max_nfev=5000)
    residual = project(fit.x, points[keep]) - pixels[keep]
    rms = float(np.sqrt(np.mean(np.sum(residual ** 2, axis=1))))
    return (lambda pts, q=fit.x: project(q, pts)), rms


def _best_seconds(fn, repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def _rate(n: int, seconds: float) -> str:
    return f"{n / seconds:,.0f}"


def main() -> None:
    import cv2

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1_000_000, help="points per vectorized call")
    parser.add_argument("--loop-n", type=int, default=3000, help="points for the Python loop")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many, each side")
    parser.add_argument("--seed", type=int, default=20070501, help="of the random points")
    args = parser.parse_args()
    cv2.setNumThreads(1)

    rng = np.random.default_rng(args.seed)
    rows = []
    cahvore_project_rate = None
    for kind, product in PRODUCTS.items():
        model = load_model(SHARED / "data" / "mer" / product)
        plain = {"kind": kind, **{k: tuple(v) for k, v in model.to_dict().items()
                                  if k not in ("model_type", "linearity")}}
        plain["linearity"] = getattr(model, "linearity", 1.0)
        pixels = rng.uniform(0.0, 1023.0, (args.n, 2))
        origins, directions = model.unproject(pixels)
        points = origins + directions * rng.uniform(0.3, 10.0, (args.n, 1))
        projected, _ = model.project(points)

        t_project = _best_seconds(lambda m=model, p=points: m.project(p), args.repeats)
        t_project_j = _best_seconds(
            lambda m=model, p=points: m.project(p, jacobian=True), args.repeats
        )
        t_unproject = _best_seconds(lambda m=model, q=pixels: m.unproject(q), args.repeats)

        # OpenCV on the same points, fitted to this camera on a subsample, timed alike
        opencv = {}
        for which in ("rational", "fisheye"):
            cv_project, rms_px = fit_opencv(model, points[:2000], projected[:2000], which)
            seconds = _best_seconds(lambda f=cv_project, p=points: f(p), args.repeats)
            opencv[which] = (args.n / seconds, rms_px)

        sub_points = [tuple(p) for p in points[: args.loop_n]]
        sub_pixels = [tuple(q) for q in pixels[: args.loop_n]]
        loop_pixels = [loop_project(plain, p) for p in sub_points]
        loop_rays = [loop_unproject(plain, q) for q in sub_pixels]
        t_loop_project = _best_seconds(
            lambda pts=sub_points, m=plain: [loop_project(m, p) for p in pts], args.repeats)
        t_loop_unproject = _best_seconds(
            lambda pix=sub_pixels, m=plain: [loop_unproject(m, q) for q in pix], args.repeats)

        # the loop computes the same maths
        assert np.max(np.abs(np.array(loop_pixels) - projected[: args.loop_n])) < 1e-6, kind
        loop_origins = np.array([o for o, _ in loop_rays])
        loop_directions = np.array([d for _, d in loop_rays])
        assert np.max(np.abs(loop_directions - directions[: args.loop_n])) < 1e-9, kind
        assert np.max(np.abs(loop_origins - origins[: args.loop_n])) < 1e-9, kind

        project_rate = args.n / t_project
        loop_project_rate = args.loop_n / t_loop_project
        loop_unproject_rate = args.loop_n / t_loop_unproject
        cv_cells, cv_cells_j = [], []
        for which in ("rational", "fisheye"):
            rate, rms_px = opencv[which]
            cv_cells.append(f"{rate:,.0f} ({project_rate / rate:.2f}x; fit {rms_px:.2g} px)")
            cv_cells_j.append(f"({args.n / t_project_j / rate:.2f}x)")
        rows.append([kind, "project", _rate(args.n, t_project), *cv_cells,
                     f"{loop_project_rate:,.0f} ({project_rate / loop_project_rate:,.0f}x)"])
        rows.append([kind, "project + Jacobian", _rate(args.n, t_project_j), *cv_cells_j, ""])
        rows.append([kind, "unproject", _rate(args.n, t_unproject), "", "",
                     f"{loop_unproject_rate:,.0f} "
                     f"({args.n / t_unproject / loop_unproject_rate:,.0f}x)"])
        if kind == "CAHVORE":
            cahvore_project_rate = project_rate

    table = markdown_table(
        ["model", "operation", f"camera_models, points/s (N = {args.n:,})",
         "cv2.projectPoints, rational model (camera_models' speed-up; fit RMS)",
         "cv2.fisheye.projectPoints (speed-up; fit RMS)",
         f"per-point Python loop (N = {args.loop_n:,}; speed-up)"],
        rows,
    )
    verdict = "met" if cahvore_project_rate and cahvore_project_rate >= 1e6 else "NOT met"
    body = (
        "Points per second on one core (BLAS and OpenCV threads 1), every side timed the "
        f"same way: best of {args.repeats} runs on the same points. The real MER models: "
        "Spirit Navcam CAHV and CAHVOR, Opportunity Front Hazcam CAHVORE (L = 0.37); points "
        "at 0.3-10 m through pixels spread over the 1024 x 1024 image. The baselines are "
        "what a user would otherwise pick: OpenCV 5's `cv2.projectPoints` with its rational "
        "model (k1..k6, p1, p2) and `cv2.fisheye.projectPoints` (k1..k4), on the same N "
        "rover-frame points through the model's own pose (rotation H', V', A; translation "
        "-R C), their focal lengths, centre and coefficients fitted by least squares to the "
        "model's pixels within 80 degrees of the axis (the fit RMS says how well each "
        "stands in for the JPL model). OpenCV's Python `projectPoints` always computes its "
        "Jacobian as well, so its rate is shown against both of camera_models' rows; it "
        "has no unprojection of 3-D rays to time beside `unproject`. The per-point "
        "Python loop is the same cmod maths written with `math` on tuples (Newton "
        "iterations included) on N = "
        f"{args.loop_n:,} points; its pixels and rays are checked equal to the vectorized "
        "ones in the same run.\n\n"
        f"{table}\n\nTarget: CAHVORE projection >= 1,000,000 points/s on one core: "
        f"{verdict} ({cahvore_project_rate:,.0f} points/s)."
    )
    print(body)
    write_section(
        "camera_models", "camera_models: projection and unprojection throughput",
        ".venv/bin/python benchmarks/bench_camera_models.py --write", body,
    )


if __name__ == "__main__":
    main()
