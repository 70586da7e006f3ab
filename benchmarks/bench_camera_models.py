"""Points per second of camera_models' project and unproject (CAHV, CAHVOR, CAHVORE) at
N = 1e6 on one core, beside a plain per-point Python loop of the same maths (cmod's
algorithms written with ``math`` on tuples), run on a subsample in the same process and
extrapolated. The loop's results are checked against the vectorized ones, so both sides
compute the same thing. Writes the section "camera_models" of docs/benchmarks.md.

Run: ``.venv/bin/python benchmarks/bench_camera_models.py [--n 1000000] [--loop-n 3000]``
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
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1_000_000, help="points per vectorized call")
    parser.add_argument("--loop-n", type=int, default=3000, help="points for the Python loop")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args()

    rng = np.random.default_rng(20070501)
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

        t_project = _best_seconds(lambda m=model, p=points: m.project(p), args.repeats)
        t_project_j = _best_seconds(
            lambda m=model, p=points: m.project(p, jacobian=True), args.repeats
        )
        t_unproject = _best_seconds(lambda m=model, q=pixels: m.unproject(q), args.repeats)

        sub_points = [tuple(p) for p in points[: args.loop_n]]
        sub_pixels = [tuple(q) for q in pixels[: args.loop_n]]
        start = time.perf_counter()
        loop_pixels = [loop_project(plain, p) for p in sub_points]
        t_loop_project = time.perf_counter() - start
        start = time.perf_counter()
        loop_rays = [loop_unproject(plain, q) for q in sub_pixels]
        t_loop_unproject = time.perf_counter() - start

        # both sides compute the same maths
        vec_pixels, _ = model.project(points[: args.loop_n])
        assert np.max(np.abs(np.array(loop_pixels) - vec_pixels)) < 1e-6, kind
        loop_origins = np.array([o for o, _ in loop_rays])
        loop_directions = np.array([d for _, d in loop_rays])
        assert np.max(np.abs(loop_directions - directions[: args.loop_n])) < 1e-9, kind
        assert np.max(np.abs(loop_origins - origins[: args.loop_n])) < 1e-9, kind

        loop_project_rate = args.loop_n / t_loop_project
        loop_unproject_rate = args.loop_n / t_loop_unproject
        rows.append([kind, "project", _rate(args.n, t_project), f"{loop_project_rate:,.0f}",
                     f"{args.n / t_project / loop_project_rate:,.0f}x"])
        rows.append([kind, "project + Jacobian", _rate(args.n, t_project_j), "",  ""])
        rows.append([kind, "unproject", _rate(args.n, t_unproject), f"{loop_unproject_rate:,.0f}",
                     f"{args.n / t_unproject / loop_unproject_rate:,.0f}x"])
        if kind == "CAHVORE":
            cahvore_project_rate = args.n / t_project

    table = markdown_table(
        ["model", "operation", f"camera_models, points/s (N = {args.n:,})",
         f"per-point Python loop, points/s (N = {args.loop_n:,}, extrapolated)", "speed-up"],
        rows,
    )
    verdict = "met" if cahvore_project_rate and cahvore_project_rate >= 1e6 else "NOT met"
    body = (
        "Vectorized numpy (one core: BLAS threads 1) against a plain per-point Python loop of "
        "the same cmod maths (Newton iterations included), both on the real MER models "
        "(Spirit Navcam CAHV and CAHVOR, Opportunity Front Hazcam CAHVORE, L = 0.37), "
        "points at 0.3-10 m through pixels spread over the 1024 x 1024 image; best of "
        f"{args.repeats} runs. The loop's pixels and rays are checked equal to the vectorized "
        "ones in the same run.\n\n"
        f"{table}\n\nTarget: CAHVORE projection >= 1,000,000 points/s on one core: "
        f"{verdict} ({cahvore_project_rate:,.0f} points/s)."
    )
    print(body)
    if not args.no_write:
        write_section(
            "camera_models", "camera_models: projection and unprojection throughput",
            ".venv/bin/python benchmarks/bench_camera_models.py", body,
        )


if __name__ == "__main__":
    main()
