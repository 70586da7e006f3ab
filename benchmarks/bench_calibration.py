"""In-situ calibration (issue 15, SPEC §8) measured at the geometry level.

Hardware: a synthetic rover's perturbed arm and cameras (``epec_ground.sim.perturb``),
Table II "Combined 1" (one eye perturbed, as the paper does) and "MER-like" (0.5 mm links,
0.25 deg joints, both eyes 0.5 mm / 0.03 deg, 0.3 px focal length and image centre), several
hardware seeds. A history of five sols of 8 targets, each imaged from the 3 cm stand-off
pose the rover commands with its nominal models (a fresh parking tilt, so gravity, every
sol); detections are the ring centres through the TRUE models plus Gaussian noise (no
rendering: the detector has its own benchmark). Then a new sol of 8 targets, commanded four
ways, each scored by the true final error of the MB ring against the true target:

* uncorrected: nominal inverse kinematics (with sag) of the designated point;
* single-shot EPEC: the fresh stand-off correction through the nominal models (paper §3);
* calibration alone: the target carried into the calibrated geometry through its stereo
  pixels, calibrated inverse kinematics, no fresh image;
* calibrated EPEC: the fresh correction through the calibrated models, combined with the
  calibrated prediction by their covariances (``epec_ground.calibration.use``).

Plus: held-out (leave-one-sol-out) pixel residual against the fit residual; 5 % of the
history's detections replaced by wrong matches (2-10 px off); and a calibration over 1,000
observations on one core beside a generic ``least_squares`` with finite differences (same
problem, same run).

Run: ``.venv/bin/python benchmarks/bench_calibration.py [--seeds 4] [--seed 1] [--write]``
(``--write`` replaces the "calibration" section of docs/benchmarks.md).
"""

from __future__ import annotations

import os

# one core: the figures are for one core, and BLAS threads thrash a shared machine
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _report import WRITE, markdown_table, write_section  # noqa: E402

from camera_models import triangulate  # noqa: E402
from epec_ground.calibration.fit import (  # noqa: E402
    CalibrationData,
    fit,
    leave_one_sol_out,
)
from epec_ground.calibration.model import ErrorModel  # noqa: E402
from epec_ground.calibration.use import Calibrated  # noqa: E402
from epec_ground.config import CalibrationConfig  # noqa: E402
from epec_ground.errors import UnreachableError  # noqa: E402
from epec_ground.sim.perturb import (  # noqa: E402
    ErrorSet,
    StereoPairModels,
    draw_arm_errors,
    draw_camera_errors,
    error_set,
)
from epec_ground.sim.rover import (  # noqa: E402
    STANDOFF_M,
    TILT_SIGMA_RAD,
    SyntheticRover,
    gravity_from_tilt,
)

MER_LIKE = ErrorSet("merlike", "MER-like", link_length_sigma_m=0.5e-3,
                    joint_angle_sigma_rad=np.radians(0.25), camera_position_sigma_m=0.5e-3,
                    camera_rotation_sigma_rad=np.radians(0.03), focal_length_sigma_px=0.3,
                    pixel_center_sigma_px=0.3)
NOISE_PX = 0.05          # detection noise (1-sigma per axis), the detector's clean-image class
HISTORY_SOLS = 5
TARGETS_PER_SOL = 8
WRONG_FRACTION = 0.05
WRONG_PX = (2.0, 10.0)
TIMING_OBSERVATIONS = 1000


@dataclass
class Hardware:
    """One rover: nominal models (what the ground believes) and the true ones."""

    rover: SyntheticRover
    true_arm: object
    true_cameras: StereoPairModels
    label: str


def hardware(set_name: str, seed: int) -> Hardware:
    """Combined 1 as the synthetic rover draws it (right eye); MER-like: both eyes."""
    rover = SyntheticRover("MER1", "combined1", seed=seed)
    if set_name == "combined1":
        return Hardware(rover, rover.true_arm, rover.true_cameras, error_set("combined1").label)
    rng = np.random.default_rng([seed, 15])
    arm = draw_arm_errors(MER_LIKE, rng).apply(rover.nominal_arm)
    left = draw_camera_errors(MER_LIKE, rng).apply(rover.nominal_cameras.left)
    right = draw_camera_errors(MER_LIKE, rng).apply(rover.nominal_cameras.right)
    return Hardware(rover, arm, StereoPairModels(left, right), MER_LIKE.label)


def sol_targets(hw: Hardware, sol: int):
    """The sol's gravity and targets (true point, designated point, approach, stand-off q)."""
    rover = hw.rover
    rng = np.random.default_rng([rover.seed, 1, sol])
    gravity = gravity_from_tilt(*rng.normal(0.0, TILT_SIGMA_RAD, 2))
    rover.gravity = gravity      # the rover commands with this sol's gravity
    rover.true_arm, rover.true_cameras = hw.true_arm, hw.true_cameras
    out = []
    for t in rover.draw_targets(TARGETS_PER_SOL, rng):
        standoff = t.designated_position_m - STANDOFF_M * t.approach
        q = rover.command_joints(standoff, t.approach)
        out.append((t, q))
    return gravity, out, rng


def observe(hw: Hardware, q, gravity, rng) -> np.ndarray:
    """Detected ring centres (2, 2): the true pose through the true cameras, plus noise."""
    ring = hw.true_arm.forward(q, "MB", gravity=gravity).position
    px = np.stack([hw.true_cameras.left.project(ring)[0],
                   hw.true_cameras.right.project(ring)[0]])
    return px + rng.normal(0.0, NOISE_PX, (2, 2))


def history(hw: Hardware, sols) -> CalibrationData:
    rows = {"sols": [], "q": [], "g": [], "px": []}
    for sol in sols:
        gravity, targets, rng = sol_targets(hw, sol)
        for _t, q in targets:
            rows["sols"].append(sol)
            rows["q"].append(q)
            rows["g"].append(gravity)
            rows["px"].append(observe(hw, q, gravity, rng))
    n = len(rows["sols"])
    return CalibrationData("MER1", np.array(rows["sols"]), np.array(rows["q"]),
                           np.array(rows["g"]), np.array(rows["px"]),
                           np.full((n, 2, 2), NOISE_PX))


def with_wrong_matches(data: CalibrationData, rng) -> CalibrationData:
    """``WRONG_FRACTION`` of the detections (an eye of an observation) moved 2-10 px."""
    px = data.pixels_px.copy()
    count = max(1, int(round(WRONG_FRACTION * 2 * len(data))))
    picks = rng.choice(2 * len(data), size=count, replace=False)
    angle = rng.uniform(0, 2 * np.pi, count)
    size = rng.uniform(*WRONG_PX, count)
    for k, a, s in zip(picks, angle, size):
        px[k // 2, k % 2] += s * np.array([np.cos(a), np.sin(a)])
    return CalibrationData(data.vehicle, data.sols, data.joints_rad, data.gravity, px,
                           data.sigma_px)


def vision(left, right, px) -> np.ndarray:
    ol, dl = left.unproject(px[0])
    orr, dr = right.unproject(px[1])
    point, _gap = triangulate(ol[None], dl[None], orr[None], dr[None])
    return np.asarray(point)[0]


def new_sol(hw: Hardware, cal: Calibrated, sol: int) -> dict[str, list[float]]:
    """True final errors (m) of the four ways of commanding the sol's targets."""
    rover = hw.rover
    nominal_arm = rover.nominal_arm
    nl, nr = rover.nominal_cameras.left, rover.nominal_cameras.right
    gravity, targets, rng = sol_targets(hw, sol)
    errors = {k: [] for k in ("uncorrected", "single_shot", "calibration_only",
                              "calibrated_epec", "calibrated_unfused")}

    def true_error(q, target):
        return float(np.linalg.norm(hw.true_arm.forward(q, "MB", gravity=gravity).position
                                    - target.true_position_m))

    for t, q_standoff in targets:
        px = observe(hw, q_standoff, gravity, rng)
        try:
            q = nominal_arm.inverse(t.designated_position_m, t.approach, seed=q_standoff,
                                    gravity=gravity)
            errors["uncorrected"].append(true_error(q, t))
            c = nominal_arm.forward(q_standoff, "MB", gravity=gravity).position - vision(
                nl, nr, px)
            q = nominal_arm.inverse(t.designated_position_m + c, t.approach, seed=q_standoff,
                                    gravity=gravity)
            errors["single_shot"].append(true_error(q, t))
            carried = cal.carry_target(t.designated_position_m, nl, nr)
            q = cal.arm.inverse(carried, t.approach, seed=q_standoff, gravity=gravity)
            errors["calibration_only"].append(true_error(q, t))
            fused = cal.fuse(q_standoff, gravity, px, np.full((2, 2), NOISE_PX))
            q = cal.arm.inverse(carried + fused.used_m, t.approach, seed=q_standoff,
                                gravity=gravity)
            errors["calibrated_epec"].append(true_error(q, t))
            q = cal.arm.inverse(carried + fused.measured_m, t.approach, seed=q_standoff,
                                gravity=gravity)
            errors["calibrated_unfused"].append(true_error(q, t))
        except UnreachableError:
            continue
    return errors


def run_set(set_name: str, seeds: list[int], config: CalibrationConfig) -> dict:
    sols = list(range(1, HISTORY_SOLS + 1))
    agg = {k: [] for k in ("uncorrected", "single_shot", "calibration_only", "calibrated_epec",
                           "calibrated_unfused", "wrong_calibration_only",
                           "wrong_calibrated_epec")}
    ratios, fit_px, held_px, held_mm, nominal_mm, usable = [], [], [], [], [], 0
    label = ""
    for seed in seeds:
        hw = hardware(set_name, seed)
        label = hw.label
        data = history(hw, sols)
        em = ErrorModel(hw.rover.nominal_arm, hw.rover.nominal_cameras.left,
                        hw.rover.nominal_cameras.right, config)
        result = fit(em, data, config)
        held = leave_one_sol_out(em, data, result, config)
        ratios.append(held.rms_px / result.rms_px)
        fit_px.append(result.rms_px)
        held_px.append(held.rms_px)
        held_mm.append(held.error_m * 1e3)
        nominal_mm.append(held.nominal_error_m * 1e3)
        usable += int(held.rms_px < held.nominal_rms_px and held.error_m < held.nominal_error_m)
        errors = new_sol(hw, Calibrated.from_fit(em, result), HISTORY_SOLS + 1)
        for k, v in errors.items():
            agg[k].extend(v)
        wrong = with_wrong_matches(data, np.random.default_rng([seed, 99]))
        wrong_errors = new_sol(hw, Calibrated.from_fit(em, fit(em, wrong, config)),
                               HISTORY_SOLS + 1)
        agg["wrong_calibration_only"].extend(wrong_errors["calibration_only"])
        agg["wrong_calibrated_epec"].extend(wrong_errors["calibrated_epec"])
    return {"label": label, "errors": {k: np.array(v) * 1e3 for k, v in agg.items()},
            "ratio": np.array(ratios), "fit_px": np.array(fit_px), "held_px": np.array(held_px),
            "held_mm": np.array(held_mm), "nominal_mm": np.array(nominal_mm),
            "usable": usable, "seeds": len(seeds)}


def timing(config: CalibrationConfig) -> dict:
    hw = hardware("merlike", 101)
    per = TARGETS_PER_SOL
    data = history(hw, range(1, TIMING_OBSERVATIONS // per + 1))
    em = ErrorModel(hw.rover.nominal_arm, hw.rover.nominal_cameras.left,
                    hw.rover.nominal_cameras.right, config)
    start = time.process_time()
    ours = fit(em, data, config)
    ours_s = time.process_time() - start
    start = time.process_time()
    generic = fit(em, data, config, generic=True)
    generic_s = time.process_time() - start
    return {"n": len(data), "ours_s": ours_s, "generic_s": generic_s,
            "ours_px": ours.rms_px, "generic_px": generic.rms_px,
            "ours_nfev": ours.iterations, "generic_nfev": generic.iterations,
            "ours_ok": ours.success, "generic_ok": generic.success}


def pipeline_run(seeds: list[int]) -> dict[str, np.ndarray]:
    """The same loop through the commands, on rendered images with the real detector: for
    each hardware seed, five sols of ``epec-simulate sol --hardware-seed`` and
    ``epec-correct``, ``epec-calibrate``, then a new sol commanded three ways and executed
    on the true arm (combined 1: the synthetic rover perturbs one eye)."""
    import json
    import shutil
    import tempfile

    import yaml
    from click.testing import CliRunner

    from epec_ground.cli.calibrate import main as calibrate_main
    from epec_ground.cli.correct import main as correct_main
    from epec_ground.history import History

    def invoke(main, *args):
        return CliRunner().invoke(main, [str(a) for a in args])

    out = {k: [] for k in ("uncorrected", "single_shot", "calibrated_epec", "calibration_only")}
    with tempfile.TemporaryDirectory(prefix="epec-calibration-bench-") as tmp:
        for seed in seeds:
            folder = Path(tmp) / f"seed{seed}"
            config = folder / "config.yaml"
            folder.mkdir()
            config.write_text(yaml.safe_dump({"schema": "epec-config/1",
                                              "checks": {"max_ray_gap_m": 0.025}}))
            alone_config = folder / "alone.yaml"
            alone_config.write_text(yaml.safe_dump({
                "schema": "epec-config/1", "checks": {"max_ray_gap_m": 0.025},
                "correction": {"allow_calibration_fallback": True}}))
            history = folder / "history.sqlite"
            History.open(history).close()
            rover = SyntheticRover("MER1", "combined1", seed=seed, hardware_seed=seed)
            for sol in range(1, HISTORY_SOLS + 2):
                downlink = folder / f"sol{sol}"
                rover.render_sol(downlink, sol, targets=TARGETS_PER_SOL,
                                 truth_path=folder / f"truth_{sol}.yaml")
                if sol <= HISTORY_SOLS:
                    invoke(correct_main, downlink, "--out", folder / f"out{sol}", "--history",
                           history, "--config", config)
            cal = invoke(calibrate_main, "--history", history, "--vehicle", "MER1", "--out",
                         folder / "cal", "--json")
            path = json.loads(cal.output)["calibration_path"]
            new = folder / f"sol{HISTORY_SOLS + 1}"
            targets = yaml.safe_load((new / "targets.yaml").read_text())
            for t in targets["targets"]:
                t["observations"] = [f"EARLIER_{t['id']}_L", f"EARLIER_{t['id']}_R"]
            (folder / "alone-targets.yaml").write_text(yaml.safe_dump(targets))
            ways = {"single_shot": ["--config", config],
                    "calibrated_epec": ["--config", config, "--calibration", path],
                    "calibration_only": ["--config", alone_config, "--calibration", path,
                                         "--targets", folder / "alone-targets.yaml"]}
            truth = folder / f"truth_{HISTORY_SOLS + 1}.yaml"
            for name, extra in ways.items():
                way_history = folder / f"{name}.sqlite"
                shutil.copy(history, way_history)
                invoke(correct_main, new, "--out", folder / name, "--history", way_history,
                       *extra)
                uplinks = sorted((folder / name / "uplink").glob("*.yaml"))
                placements = SyntheticRover.from_truth(truth).execute(uplinks, truth).placements
                out[name].extend(p.final_error_m for p in placements)
                if name == "single_shot":
                    out["uncorrected"].extend(p.uncorrected_error_m for p in placements)
            print(f"pipeline seed {seed}: " + ", ".join(
                f"{k} {np.mean(v) * 1e3:.3f} mm ({len(v)})" for k, v in out.items() if v),
                flush=True)
    return {k: np.array(v) * 1e3 for k, v in out.items()}


def _mm(values: np.ndarray) -> str:
    return f"{values.mean():.3f} / {values.max():.2f}" if values.size else "-"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4, help="hardware seeds per error set")
    parser.add_argument("--seed", type=int, default=1,
                        help="first hardware seed (seeds SEED..SEED+SEEDS-1; the rendered "
                             "run's: SEED+30..)")
    parser.add_argument("--write", action="store_true", help="write docs/benchmarks.md")
    parser.add_argument("--no-timing", action="store_true", help="skip the 1,000-observation run")
    parser.add_argument("--pipeline-seeds", type=int, default=2,
                        help="hardware seeds of the rendered, end-to-end run (0: skip)")
    parser.add_argument("--no-geometry", action="store_true",
                        help="skip the geometry-level tables")
    args = parser.parse_args(argv)
    config = CalibrationConfig()
    seeds = list(range(args.seed, args.seed + args.seeds))
    rows, checks = [], []
    for set_name in (() if args.no_geometry else ("combined1", "merlike")):
        res = run_set(set_name, seeds, config)
        e = res["errors"]
        single = e["single_shot"].mean()
        degrade = max(e["wrong_calibrated_epec"].mean() / e["calibrated_epec"].mean(),
                      e["wrong_calibration_only"].mean() / e["calibration_only"].mean()) - 1
        rows.append([res["label"], f"{len(e['uncorrected'])}", _mm(e["uncorrected"]),
                     _mm(e["single_shot"]), _mm(e["calibration_only"]),
                     _mm(e["calibrated_epec"]), _mm(e["calibrated_unfused"]),
                     f"{e['calibrated_epec'].mean() / single:.2f}",
                     f"{e['calibration_only'].mean() / single:.2f}",
                     f"{res['fit_px'].mean():.3f}", f"{res['held_px'].mean():.3f}",
                     f"{res['ratio'].max():.2f}",
                     f"{res['held_mm'].mean():.2f} ({res['nominal_mm'].mean():.1f})",
                     f"{res['usable']}/{res['seeds']}",
                     f"{_mm(e['wrong_calibrated_epec'])} ({degrade * 100:+.0f} %)"])
        checks.append((res["label"], e["calibrated_epec"].mean() <= 0.3,
                       e["calibration_only"].mean() <= 0.5,
                       e["calibrated_epec"].mean() <= 0.4 * single
                       and e["calibration_only"].mean() <= 0.4 * single,
                       res["ratio"].max() <= 1.5, degrade < 0.20))
        print(rows[-1], flush=True)
    header = ["hardware", "targets", "uncorrected mm", "single-shot EPEC mm",
              "calibration alone mm", "calibrated EPEC mm", "(unfused) mm",
              "cal. EPEC / single", "alone / single", "fit px", "held-out px",
              "held-out / fit (max)", "held-out mm (nominal)", "usable",
              "5 % wrong matches: cal. EPEC mm"]
    body = [
        f"{args.seeds} hardware seeds per error set (seeds {seeds[0]}-{seeds[-1]}); history "
        f"{HISTORY_SOLS} sols x "
        f"{TARGETS_PER_SOL} targets from a {STANDOFF_M * 100:.0f} cm stand-off, detection "
        f"noise {NOISE_PX} px (1-sigma per axis, recorded as each detection's sigma); a new "
        f"sol of {TARGETS_PER_SOL} targets from the same stand-off. Errors are the true final "
        "distance of the MB ring from the true target, mean / max over all targets of all "
        "seeds. \"(unfused)\": calibrated EPEC taking the fresh correction whole instead of "
        "combining it with the calibrated prediction. Held-out: leave-one-sol-out pixel RMS "
        "and mean |kinematic - vision| through each fold's calibration (the nominal models' "
        "in parentheses). The wrong-matches column refits on a history with "
        f"{WRONG_FRACTION * 100:.0f} % of its detections moved {WRONG_PX[0]:.0f}-"
        f"{WRONG_PX[1]:.0f} px (soft-l1 loss); the percentage is the worse degradation of "
        "calibrated EPEC and calibration alone.",
        "",
        markdown_table(header, rows),
        "",
        "Targets (issue 15): calibrated EPEC <= 0.3 mm mean, calibration alone <= 0.5 mm, each "
        "<= 0.4x single-shot EPEC; held-out within 1.5x the fit residual; wrong matches "
        "degrade < 20 %.",
        "",
        markdown_table(["hardware", "cal. EPEC <= 0.3 mm", "alone <= 0.5 mm",
                        "both <= 0.4x single-shot", "held-out <= 1.5x fit",
                        "wrong matches < 20 %"],
                       [[c[0], *("met" if ok else "NOT met" for ok in c[1:])]
                        for c in checks]),
    ]
    if args.pipeline_seeds > 0:
        e = pipeline_run(list(range(args.seed + 30, args.seed + 30 + args.pipeline_seeds)))
        single = e["single_shot"].mean() if e["single_shot"].size else float("nan")
        body += [
            "",
            f"End to end on rendered images ({args.pipeline_seeds} hardware seeds, combined 1, "
            "the real detector, every step through the commands: `epec-simulate sol "
            "--hardware-seed`, `epec-correct`, `epec-calibrate`, `epec-correct --calibration`, "
            "`epec-simulate execute`; `max_ray_gap_m` 25 mm as the simulated hardware needs; "
            "calibration alone: the same targets designated without a fresh pair, "
            "`correction.allow_calibration_fallback`). Only targets that got an uplink count; "
            "the nominal run rejects those whose nominal correction exceeds 30 mm.",
            "",
            markdown_table(["way", "uplinks", "true error mm (mean / max)", "/ single-shot"],
                           [[k.replace("_", " "), len(v), _mm(v),
                             "-" if not v.size else f"{v.mean() / single:.2f}"]
                            for k, v in e.items()]),
        ]
    if not args.no_timing:
        t = timing(config)
        body += [
            "",
            f"Speed: one calibration over {t['n']} observations (MER-like hardware), CPU "
            "time of the process on one core (BLAS limited to one thread), same run:",
            "",
            markdown_table(
                ["method", "CPU s", "function evaluations", "fit RMS px", "converged"],
                [["epec_ground.calibration.fit (analytic Jacobian, excited subspace)",
                  f"{t['ours_s']:.2f}", t["ours_nfev"], f"{t['ours_px']:.4f}", t["ours_ok"]],
                 ["generic least_squares, 2-point finite differences, all free parameters",
                  f"{t['generic_s']:.2f}", t["generic_nfev"], f"{t['generic_px']:.4f}",
                  t["generic_ok"]]]),
            "",
            f"Speed-up {t['generic_s'] / t['ours_s']:.1f}x (target: <= 10 s on one core).",
        ]
        print(f"timing: ours {t['ours_s']:.2f} s, generic {t['generic_s']:.2f} s", flush=True)
    text = "\n".join(body)
    print(text)
    if args.write or WRITE:   # _report takes --write off the command line (or EPEC_BENCH_WRITE)
        command = ".venv/bin/python benchmarks/bench_calibration.py" + (
            f" --seeds {args.seeds}" if args.seeds != 4 else "") + " --write"
        write_section("calibration", "In-situ calibration (epec-calibrate, issue 15)",
                      command, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
