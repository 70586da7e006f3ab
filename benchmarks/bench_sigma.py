"""Is the ring detector's stated sigma honest on images it was not developed on? (issue 29
item 6). Writes the section "sigma" of docs/benchmarks.md.

Two renderers draw the MB face 0.5-1.0 m from the left front hazcam of Opportunity product
1F483288473EFFCMUFP1214L0M1.IMG (its CAHVORE model), anywhere in the image, facing the
camera within 60 degrees of tilt, the predicted pose about 1 cm and 0.5 degree off
(``sim.scenes``' scene draws, as ``bench_detector``):

* ``render2`` (``epec_ground.sim.render2``): the second renderer, another optical model
  (exact rays for every sub-pixel sample, Airy diffraction plus aberration, an 80 % fill
  factor and crosstalk, electrons with shot noise, read noise, PRNU and a bias, painted
  ring edges, a specular glare spot, a penumbra ramp). The detector and its sigma were
  never tuned on it.
* ``render`` (``epec_ground.sim.render``): the renderer the detector was developed on.

Conditions: clean (quantization only), nominal, noise, glare, blur, shadow, oblique, and the
nominal image's ICER-segment-sized crop (160 x 160) through a wavelet codec (JPEG 2000,
``render2.compress_wavelet``) at 1, 2 and 4 bits per pixel, the detection told so
(``compression=Compression(lossy=True, rate_bpp=...)`` as ``Product.compression`` from an
EDR label). Per condition: the RMS of ``error / sigma_px`` per axis (x = sample, y = line)
over detections within 1 px of the truth, "before" (``detector.model_floor_px`` 0 and no
compression term: the image's own noise and misfit only) and "after" (the defaults:
``detect.with_model_error``). The
centres of the two runs are compared bit for bit (the sigma changes, not the centre).

``--estimate`` prints what the image-only sigma leaves unexplained per condition,
``sqrt(max(mean(e² - σ²), 0))`` per axis: the numbers the defaults were read from.

Run: ``.venv/bin/python benchmarks/bench_sigma.py [--per-condition 200] [--seed 29]
[--renderers render2,render] [--estimate] [--rows FILE [--report-only]] [--write]``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _report import WRITE, markdown_table, write_section  # noqa: E402

from camera_models import load_model  # noqa: E402
from epec_ground.config import EpecConfig  # noqa: E402
from epec_ground.downlink.product import Compression  # noqa: E402
from epec_ground.fiducial import detect_ring  # noqa: E402
from epec_ground.fiducial.detect import compression_sigma_px  # noqa: E402
from epec_ground.sim import render2  # noqa: E402
from epec_ground.sim.conditions import Conditions  # noqa: E402
from epec_ground.sim.scenes import (  # noqa: E402
    CROP_PX,
    kinematic_error,
    random_true_pose,
    render_scene,
    thresholds_off,
)

REPO = Path(__file__).resolve().parents[1]
PRODUCT = REPO.parent / "shared" / "data" / "mer" / "1F483288473EFFCMUFP1214L0M1.IMG"
CONDITIONS = ("clean", "nominal", "noise", "glare", "blur", "shadow", "oblique",
              "wavelet_1bpp", "wavelet_2bpp", "wavelet_4bpp")
RATES_BPP = {"wavelet_1bpp": 1.0, "wavelet_2bpp": 2.0, "wavelet_4bpp": 4.0}
#: ``sim.render``'s preset for each condition (its own ``oblique`` tilts 60 degrees,
#: ``render2``'s 55; its ``noise`` is SNR 20, ``render2``'s about 25).
PACKAGE_PRESET = {"clean": "clean", "nominal": "nominal", "noise": "noise", "glare": "glare",
                  "blur": "blur", "shadow": "shadow", "oblique": "oblique"}
CORRECT_PX = 1.0
GOAL = (0.8, 1.25)

AFTER = thresholds_off(EpecConfig())
BEFORE = AFTER.model_copy(update={"detector": AFTER.detector.model_copy(
    update={"model_floor_px": 0.0})})


def _segment(frame, origin):
    x0, y0 = (int(v) for v in origin)
    return slice(y0, y0 + CROP_PX), slice(x0, x0 + CROP_PX)


def render(renderer: str, camera, condition: str, rng):
    """(frame, true centre (2,), predicted pose, rate reached or None) of one scene."""
    base = "nominal" if condition in RATES_BPP else condition
    tilt_max = 0.0 if base == "oblique" else np.radians(60)
    true_pose = random_true_pose(camera, rng, tilt_max)
    guess, _ = camera.project(true_pose[:3, 3])
    if renderer == "render2":
        frame, crop, origin = render2.render_frame(camera, true_pose, AFTER.fiducial,
                                                   render2.Optics.preset(base), rng, guess,
                                                   size_px=CROP_PX)
    else:
        frame, crop, origin = render_scene(camera, true_pose,
                                           Conditions.preset(PACKAGE_PRESET[base]),
                                           AFTER.fiducial, rng, guess)
    rate = None
    if condition in RATES_BPP:
        box = _segment(frame, origin)
        frame = frame.copy()
        frame[box], rate = render2.compress_wavelet(frame[box], RATES_BPP[condition])
    truth = crop.ring_center_px + origin
    return frame, truth, kinematic_error(crop.rover_T_tool, rng), rate


def run(renderers, per_condition: int, seed: int) -> list[dict]:
    camera = load_model(PRODUCT)
    rows = []
    for r_index, renderer in enumerate(renderers):
        for c_index, condition in enumerate(CONDITIONS):
            start = time.perf_counter()
            for index in range(per_condition):
                rng = np.random.default_rng([seed, r_index, c_index, index])
                frame, truth, predicted, rate = render(renderer, camera, condition, rng)
                compression = None if rate is None else Compression(lossy=True,
                                                                    rate_bpp=rate)
                before = detect_ring(frame, camera, predicted, BEFORE)
                after = detect_ring(frame, camera, predicted, AFTER, compression=compression)
                error = after.center_px - truth
                rows.append({
                    "renderer": renderer, "condition": condition, "index": index,
                    "rate_bpp": rate, "same_centre": bool(np.array_equal(
                        before.center_px, after.center_px)),
                    "ex": float(error[0]), "ey": float(error[1]),
                    "sx_before": float(before.sigma_px[0]),
                    "sy_before": float(before.sigma_px[1]),
                    "sx_after": float(after.sigma_px[0]), "sy_after": float(after.sigma_px[1]),
                })
            print(f"  {renderer} {condition}: {time.perf_counter() - start:.0f} s",
                  file=sys.stderr, flush=True)
    return rows


def _ok(rows):
    return [r for r in rows if np.hypot(r["ex"], r["ey"]) < CORRECT_PX]


def _rms(values) -> float:
    return float(np.sqrt(np.mean(np.square(values)))) if len(values) else float("nan")


def _z(rows, axis, when):
    return _rms([r[f"e{axis}"] / r[f"s{axis}_{when}"] for r in rows])


#: Bootstrap resamples for the sampling interval of a z RMS (seeded: the page reproduces).
BOOTSTRAP = 4000


def _z_interval(rows, axis, when="after") -> tuple[float, float]:
    """The 95 % bootstrap interval of the z RMS of ``rows`` (with 30 scenes a z RMS is
    known to about +-25 %, as wide as the 0.8-1.25 goal)."""
    z = np.array([r[f"e{axis}"] / r[f"s{axis}_{when}"] for r in rows])
    if z.size < 2:
        return float("nan"), float("nan")
    picks = np.random.default_rng(2029).integers(0, z.size, (BOOTSTRAP, z.size))
    rms = np.sqrt(np.mean(z[picks] ** 2, axis=1))
    return float(np.quantile(rms, 0.025)), float(np.quantile(rms, 0.975))


def _with_interval(rows, axis) -> str:
    lo, hi = _z_interval(rows, axis)
    return f"{_z(rows, axis, 'after'):.2f} ({lo:.2f}-{hi:.2f})"


def judged_axes(rows, renderer="render2") -> dict[str, int]:
    """Of ``renderer``'s condition axes: how many z RMS (after) are within the goal, and
    how many are outside it beyond their sampling (the 95 % interval misses the goal)."""
    counts = {"axes": 0, "within": 0, "outside beyond sampling": 0}
    for condition in CONDITIONS:
        ok = _ok([r for r in rows if r["renderer"] == renderer and r["condition"] == condition])
        for axis in "xy" if ok else ():
            z = _z(ok, axis, "after")
            lo, hi = _z_interval(ok, axis)
            counts["axes"] += 1
            counts["within"] += GOAL[0] <= z <= GOAL[1]
            counts["outside beyond sampling"] += hi < GOAL[0] or lo > GOAL[1]
    return counts


def table(rows, renderers) -> tuple[list[str], list[list]]:
    header = ["renderer", "condition", "n ok", "rate bpp", "error RMS x / y px",
              "median sigma before px", "median sigma after px", "z RMS x before",
              "z RMS y before", "z RMS x after (95 % interval)",
              "z RMS y after (95 % interval)"]
    body = []
    for renderer in renderers:
        for condition in CONDITIONS:
            group = [r for r in rows if r["renderer"] == renderer and r["condition"] == condition]
            ok = _ok(group)
            if not group:
                continue
            rates = [r["rate_bpp"] for r in group if r["rate_bpp"] is not None]
            body.append([
                renderer, condition, f"{len(ok)}/{len(group)}",
                f"{np.mean(rates):.2f}" if rates else "-",
                f"{_rms([r['ex'] for r in ok]):.4f} / {_rms([r['ey'] for r in ok]):.4f}",
                f"{np.median([r['sx_before'] for r in ok] + [r['sy_before'] for r in ok]):.4f}",
                f"{np.median([r['sx_after'] for r in ok] + [r['sy_after'] for r in ok]):.4f}",
                f"{_z(ok, 'x', 'before'):.2f}", f"{_z(ok, 'y', 'before'):.2f}",
                _with_interval(ok, "x"), _with_interval(ok, "y")])
    return header, body


def estimate(rows, renderers) -> str:
    """What the image-only sigma leaves unexplained, per renderer, condition and axis."""
    lines = ["unexplained sqrt(max(mean(e^2 - sigma_before^2), 0)) px, x / y:"]
    for renderer in renderers:
        for condition in CONDITIONS:
            ok = _ok([r for r in rows if r["renderer"] == renderer and
                      r["condition"] == condition])
            if not ok:
                continue
            parts = []
            for axis in "xy":
                excess = np.mean([r[f"e{axis}"] ** 2 - r[f"s{axis}_before"] ** 2 for r in ok])
                parts.append(f"{np.sqrt(max(excess, 0.0)):.4f}")
            lines.append(f"  {renderer:8s} {condition:14s} {' / '.join(parts)}")
    return "\n".join(lines)


def report(rows, renderers, per_condition) -> str:
    header, body = table(rows, renderers)
    same = all(r["same_centre"] for r in rows)
    cfg = AFTER.detector
    terms = ", ".join(f"{rate:g} bpp {compression_sigma_px(cfg, Compression(True, rate)):.4f} px"
                      for rate in (1.0, 2.0, 3.0, 4.0))
    judged = [line for line in body if line[0] == "render2"]
    z_after = [float(v.split()[0]) for line in judged for v in line[9:11]]
    counts = judged_axes(rows)
    z_before = [float(v) for line in judged for v in line[7:9]]
    return f"""
{per_condition} scenes per renderer and condition (seeded), the detector's thresholds off
(as `bench_detector`), z = error / sigma_px per axis over the detections within
{CORRECT_PX:g} px. "before": the image's own noise and misfit only (`model_floor_px` 0, no
compression term; the fit's covariance, with its added-light term); "after": the
defaults, `detector.model_floor_px` {cfg.model_floor_px:g}
px in quadrature with the image's noise and as a floor under the misfit it shows
(`detect.with_model_error`: per axis noise + max(misfit, floor²)), whole for edges in
focus (half-width up to `detector.model_floor_width_px` {cfg.model_floor_width_px:g} px) and
times (that / width)² for blurred ones (`detect.model_floor_for_width_px`), and for the
wavelet-compressed images `detector.compression_sigma_px`
{cfg.compression_sigma_px:g} px x rate^-{cfg.compression_rate_exponent:g} ({terms}) in
quadrature.
Centres bit-identical before and after on every image: **{"yes" if same else "NO"}**.

On `render2`, the renderer nothing was tuned on: z RMS per axis
{min(z_before):.2f}-{max(z_before):.2f} before, **{min(z_after):.2f}-{max(z_after):.2f}
after** (goal {GOAL[0]}-{GOAL[1]}): {counts["within"]} of {counts["axes"]} axes within it;
{counts["outside beyond sampling"]} outside it beyond their sampling (the 95 % bootstrap
interval of the z RMS over the scenes, in parentheses, misses the goal). With
{per_condition} scenes a z RMS is known to ±{196 / np.sqrt(2 * per_condition):.0f} % at
95 % for normal errors (more for heavier tails): even an exact sigma puts an axis outside
0.8-1.25 that often by chance.

{markdown_table(header, body)}
"""


#: How the defaults were read and what the documented run leaves (static text: the
#: estimation run is another seed, and the documented command gives the same figures).
NOTES = """
Commit measured: the run above is at the commit named (round 4: the floor's width rule,
`detect.model_floor_for_width_px`; round 3: the floor's combination,
`detect.with_model_error`; round 2: the added-light term of
`edges._added_light_covariance`); the floor's values are as on `7cb7bd3`, the compression
term's as on `ac37fda` (round 6).

**The floor falls with the blur (round 4).** The whole floor stated both renderers' blurred
rings conservatively (seed 29 at 30 scenes: `render2` blur 0.69 / 0.64, the one axis
outside the goal beyond its sampling; `render` 0.68 / 0.75): the template's mismatch with a
ring it did not render lives in the edge's sharp part (the PSF's core, the pixel response,
the sampling, the interpolation of a steep step), which a blur washes out of the ring and
the template alike. The fit measures the steps' half-width (`fit_edges`' width: 1.07-1.25
px in focus on both renderers, 1.6-1.9 px blurred); the floor is now whole up to
`model_floor_width_px` 1.3 px and times (1.3 / width)² beyond, so a ring in focus keeps
exactly its sigma. Chosen on dev seeds 501-503 (60 scenes a condition, the figures post hoc
on the same detections): blur `render2` 0.77 / 0.71 -> 1.00 / 0.90, `render` 0.72 / 0.62 ->
0.97 / 0.83, `render2` axes within 17 -> 19 of 20; 1 / width in place of its square gave
0.91 / 0.81 and 0.88 / 0.76, a reference width of 1.2 px moved the rings in focus too.
Judged, nothing chosen on them, on seed 8123 (20 a condition): blur `render2` 0.65 / 0.77
-> 0.81 / 1.08, `render` 0.61 / 0.89 -> 0.81 / 1.18, `render2` axes within 11 -> 13 of 20;
and on seed 29 at 30 scenes 12 -> 13 of 20, and none outside beyond its sampling (was 1):
blur 0.69 / 0.64 -> 0.82 / 0.72. Centres unchanged. The section now runs 60 scenes a
condition (the first 30 are those scenes): 30 know a z RMS only to about ±25 %, as wide as
the goal.

**The floor's combination (round 3).** In quadrature with the whole image-derived
covariance the floor counted twice the model error that covariance already shows where the
fit's misfit is large (a blur's smear, a shadow's edge: `render2` blur 0.59 / 0.53 and
shadow x 0.62 on seed 29 at 30 scenes). Now, per axis, the floor adds in quadrature only to
the white noise's propagation (`fit_edges`' noise part: the sensor's error is independent
of the template's) and bounds the rest, the misfit the image shows, from below: `noise +
max(cov - noise, floor²)`; the compression term still adds in quadrature. Chosen on dev
seeds 290 and 501-503 (`render2` axes within 0.8-1.25: 10 of 20 in quadrature, 16 with the
new combination, seeds 290 and 503 at 16 scenes a condition). Under it the floor states a
sharp clean image's whole model error: `render2`'s clean and nominal error on those seeds
is 0.0083 px per axis (112 scenes), so `model_floor_px` stays 0.008. Judged, with nothing
chosen on them, on seed 8123 (20 a condition; before = this section's previous code):
`render2` axes within the goal 8 -> 11 of 20, conditions on both axes 4 -> 4 (clean,
oblique, 2 bpp, and nominal 0.71 / 0.72 -> 0.86 / 0.85 in place of noise 1.19 / 1.18 ->
1.26 / 1.19), mean |ln z| 0.30 -> 0.21; on seed 29 (30 scenes) 3 -> 4 conditions, 12 -> 12
axes, mean |ln z| 0.24 -> 0.18. Every z rises (the sigma falls 0-15 %): the conservative
conditions gain, the over-confident ones (glare, noise, nominal x here) lose a little.
`render` stays at or below 1.10 on both seeds (1.47 / 1.22 on glare at dev seed 290's 16
scenes: its image sigma alone is low on a few glare scenes, which the floor in quadrature
had hidden). Centres bit-identical.

**The added-light term (round 2).** A spot of light on part of the ring (render2's glare:
a specular spot 2.5 mm wide, 4x the ring's radiance) tilts the illumination across the
edges it lies on and moves each step's peak by `s² g` (`s` the step's half-width, `g` the
light's log-gradient across the edge), a bias the sector gains do not cancel and the
delete-a-group jackknife under-shows. The fit's covariance now adds it, `g` read from the
sector gains' (the edges' contrast, `|peak| s`) log-gradient along the circle, above the
circle's 0.85 quantile of sector gains, coherent within a sector: no free gain (the
physics gives the factor 1). Built on dev seeds 501-504 (`render2` and `render`, 8-20
scenes a condition); a first version (gains = peaks, clipped at the median) was checked on
seed 4711 (`render2` glare 1.32 / 1.26) and dropped because it made `render`'s blur and
shadow sigma too conservative (tests/fiducial/test_illumination.py). The final version
was judged on seed 8123, never looked at before (20 a condition, the same on `main` for
the before): `render2` glare 1.71 / 1.64 -> 1.26 / 1.32, every other condition of both
renderers within 0.01 of `main` but `render` glare (0.62 / 0.66 -> 0.53 / 0.55); centres
bit-identical on all 400 images. On seed 29 at 30 scenes: `render2` glare 1.77 / 2.30 ->
1.24 / 1.46 (on `main`, the previous version of this section), `render` glare 1.10 / 0.97
-> 0.92 / 0.85, the other conditions unchanged. The glare's y axis is still above 1.25: a
few scenes are off by 0.3 px, more than the spot's gradient accounts for.

**How the defaults were read (not from the table above).** An estimation run with other
seeds (`--per-condition 12 --seed 290 --estimate`) gave what the image-only sigma leaves
unexplained, `sqrt(max(mean(e² − σ²), 0))` per axis: on `render2`'s sharp images (clean,
nominal) 0.004-0.007 px (pooled 0.0055); on `render` almost none (0 on every condition
but glare, and 0.002 under blur: the detector's template is that renderer's ring). The
issue's independent renderer had a clean-image error of ~0.012 px at z 1.69, i.e. ~0.0097
px unexplained. `model_floor_px` 0.008 px is the pool of the two renderers nothing was
tuned on (sqrt((0.0055² + 0.0097²) / 2)). The wavelet images' unexplained part beyond the
uncompressed nominal's was 0.0097 px at 1 bpp, 0.0047 at 2, ~0 at 4 (`render`: 0 at every
rate): 0.010 px x rate⁻¹ (read again in round 6, below: 0.0065). A first `render2` with a
field-independent, symmetric PSF (Airy, aberration Gaussian) left only 0.004-0.005 px of
clean-image error; the field-dependent, skewed aberration was added before any default was
read, so that the second renderer is not kinder than a real lens.

**200 scenes a condition (round 5).** At 60 scenes a condition (the section until round
5, seed 29) 15 of 20 `render2` axes were within 0.8-1.25, none outside beyond its
sampling: glare 1.27 / 1.26, nominal x 1.32, blur y 0.76 and shadow x 0.79 were out, each
interval reaching the goal. Nothing in the detector changed; the section now runs 200
scenes a condition (its first 60 are those scenes), which know a z RMS to about ±10 %:
**19 of 20** within (table above); the over-confident axes of the 60 came back inside
(glare 1.20 / 1.18, nominal x 1.21), and so did the conservative ones (blur 0.82 / 0.84,
shadow x 0.85). A replicate on a seed never run before (`--per-condition 200 --seed 31
--renderers render2`), the same code: 19 of 20 too, 0.78-1.17, glare 1.17 / 1.15,
nominal 1.01 / 0.91, shadow 1.06 / 1.05.

**The compression term read again (round 6).** At 0.010 px x rate^-1 (read on seed 290 at
12 scenes a condition, above) the 1 bpp wavelet images' sigma was conservative on both
judged seeds at 200 scenes: y 0.79 (0.70-0.87) on seed 29, 0.78 (0.70-0.87) on seed 31,
x 0.89 and 0.85, the one `render2` axis of twenty outside the goal on each. Read again on
dev seeds 501 and 502 (100 scenes of each wavelet condition each), from the detections
themselves (the term adds in quadrature to a sigma the image gives, so it is found for z
RMS 1 over 1, 2 and 4 bpp together, each axis): 0.0064 px at 1 bpp with the exponent 1
(0.0066 with 1.5, 0.0067 with 2; the exponent is not determined by these rates, and stays
1). Default now `detector.compression_sigma_px` 0.0065 px (1 bpp 0.0065, 2 bpp 0.0033, 4
bpp 0.0016 px). Judged, nothing chosen on them, on seeds 29 (the table above) and 31
(`--per-condition 200 --seed 31 --renderers render2`): 1 bpp x / y 0.89 / 0.79 -> 1.06 /
0.96 and 0.85 / 0.78 -> 1.00 / 0.94, 2 bpp 0.95 / 0.97 -> 1.03 / 1.05 and 0.95 / 0.91 ->
1.03 / 0.99, 4 bpp 1.13 / 1.09 -> 1.16 / 1.12 and 1.02 / 0.94 -> 1.05 / 0.96; **20 of 20
`render2` axes within 0.8-1.25 on both seeds** (0.82-1.21 and 0.86-1.17). Centres unchanged;
the uncompressed conditions are untouched (the term is 0 without a lossy label).

**What is left** (figures of the documented run, 200 scenes a condition). On `render2`
every axis is within the goal; its ends are glare (1.20 / 1.18) and nominal x (1.21) on the
over-confident side and blur (0.82 / 0.84) on the conservative one, each interval reaching
the goal. On `render`, the renderer the detector was developed on, the sigma is
conservative (0.43-0.98; the wavelet images 0.43-0.53: the codec adds almost nothing to
that renderer's error, and the compression term is `render2`'s).
Speed: the centre is untouched; `cov_px2` gains a few scalar operations on its diagonal (a
few µs of a ~0.7 ms detection).
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-condition", type=int, default=200)
    parser.add_argument("--seed", type=int, default=29)
    parser.add_argument("--renderers", default="render2,render")
    parser.add_argument("--estimate", action="store_true",
                        help="print the unexplained part of the image-only sigma too")
    parser.add_argument("--write", action="store_true")
    parser.add_argument("--rows", type=Path, help="JSON file of per-image results: written "
                        "after a run; with --report-only, read instead of rendering")
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args()
    renderers = [r.strip() for r in args.renderers.split(",") if r.strip()]
    unknown = set(renderers) - {"render2", "render"}
    if unknown:
        parser.error(f"unknown renderer(s) {', '.join(sorted(unknown))}")
    if args.report_only:
        rows = json.loads(args.rows.read_text(encoding="utf-8"))
    else:
        rows = run(renderers, args.per_condition, args.seed)
        if args.rows is not None:
            args.rows.write_text(json.dumps(rows), encoding="utf-8")
    body = report(rows, renderers, args.per_condition)
    print(body)
    if args.estimate:
        print(estimate(rows, renderers))
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO,
                            capture_output=True, text=True).stdout.strip()
    command = (f".venv/bin/python benchmarks/bench_sigma.py --per-condition "
               f"{args.per_condition} --seed {args.seed} --renderers {','.join(renderers)}")
    if args.write or WRITE:
        write_section("sigma", "Detection sigma on a second renderer (issue 29 item 6)",
                      command, f"Commit: `{commit}`.\n" + body + NOTES)


if __name__ == "__main__":
    main()
