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
  calibrated prediction by their covariances (``epec_ground.calibration.calibrated``).

Plus: held-out (leave-one-sol-out) pixel residual against the fit residual; 5 % of the
history's detections replaced by wrong matches (2-10 px off); and a calibration over 1,000
observations on one core beside a generic ``least_squares`` with finite differences (same
problem, same run).

Plus (issue 29): the same rover with errors outside every model (cyclic encoder error,
sol-to-sol thermal expansion, backlash from the last move; several magnitudes of each):
commanded fraction, true error and coverage of the stated 95 % radius for calibrated EPEC and
the calibration alone, consistency false alarms on unchanged hardware, and detection of real
changes (a 2 mm link, a 0.2 deg camera bump, a camera swapped).

Run: ``.venv/bin/python benchmarks/bench_calibration.py [--seeds 4] [--seed 1]
[--honesty-seeds 3] [--write]`` (``--write`` replaces the "calibration" section of
docs/benchmarks.md); ``--only-honesty [--seed 1] [--honesty-seeds 3] [--write]``: the
issue-29 part alone (section "calibration-honesty"); a reduced run of it for instrumenting
(``--cases 'encoder 0.03,all three' --new-sols 2 --no-changes``) prints and is not written.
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
from epec_ground.base.errors import UnreachableError  # noqa: E402
from epec_ground.calibration.calibrated import Calibrated, sol_consistency  # noqa: E402
from epec_ground.calibration.error_model import ErrorModel  # noqa: E402
from epec_ground.calibration.file_format import unit_change  # noqa: E402
from epec_ground.calibration.fit import (  # noqa: E402
    CalibrationData,
    fit,
    leave_one_sol_out,
)
from epec_ground.config import CalibrationConfig  # noqa: E402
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


#: The camera units (left, right) of every rover's history, as their labels name them
#: (``INSTRUMENT_SERIAL_NUMBER``); the swap's spare unit in the right eye is another.
UNITS = ("HAZ-L", "HAZ-R")
SPARE_UNIT = "HAZ-R-SPARE"


def _units_after(kind: str) -> tuple[str, str]:
    """The units a sol's labels name after a change (only the swap changes one)."""
    return (UNITS[0], SPARE_UNIT) if kind == "camera model swapped" else UNITS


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
            path = json.loads(cal.stdout)["calibration_path"]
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


# ------------------------------------------------------------------------------------------
# Honesty (issue 29): errors outside the model, stated radii, consistency false alarms
# ------------------------------------------------------------------------------------------

#: Magnitudes (m) of the errors outside the model: each kind alone at several sizes, then
#: all three together (tool displacement: ripple amplitude, sol-to-sol 1-sigma, half band).
UNMODELLED_CASES = (
    ("encoder 0.03 mm", dict(encoder_m=3e-5, thermal_m=0.0, backlash_m=0.0)),
    ("encoder 0.08 mm", dict(encoder_m=8e-5, thermal_m=0.0, backlash_m=0.0)),
    ("thermal 0.03 mm", dict(encoder_m=0.0, thermal_m=3e-5, backlash_m=0.0)),
    ("thermal 0.08 mm", dict(encoder_m=0.0, thermal_m=8e-5, backlash_m=0.0)),
    ("backlash 0.03 mm", dict(encoder_m=0.0, thermal_m=0.0, backlash_m=3e-5)),
    ("backlash 0.08 mm", dict(encoder_m=0.0, thermal_m=0.0, backlash_m=8e-5)),
    ("all three 0.04 mm", dict(encoder_m=4e-5, thermal_m=4e-5, backlash_m=4e-5)),
    ("all three 0.07 mm", dict(encoder_m=7e-5, thermal_m=7e-5, backlash_m=7e-5)),
)
#: New sols on unchanged hardware after the history (false alarms, coverage).
NEW_SOLS = 1
#: The vehicle's placement requirement the commands are judged under (MER, paper §1).
PLACEMENT_LIMIT_M = 0.01


def _changed(hw: Hardware, kind: str, seed: int) -> Hardware:
    """The same rover after a real change of its hardware."""
    from epec_ground.calibration.camera_change import CameraErrors

    rover = hw.rover
    if kind == "2 mm link":
        arm = hw.true_arm.replace(a_m=np.asarray(hw.true_arm.a_m) + [0, 2e-3, 0, 0, 0])
        return Hardware(rover, arm, hw.true_cameras, hw.label)
    if kind == "0.2 deg camera bump":
        axis = np.random.default_rng([seed, 41]).normal(size=3)
        bump = CameraErrors(np.radians(0.2) * axis / np.linalg.norm(axis), np.zeros(3),
                            np.asarray(0.0), np.asarray(0.0), np.asarray(0.0), np.asarray(0.0))
        right = bump.apply(hw.true_cameras.right)
        return Hardware(rover, hw.true_arm, StereoPairModels(hw.true_cameras.left, right),
                        hw.label)
    # camera model swapped: the right hazcam replaced by another unit of the same design
    right = draw_camera_errors(MER_LIKE, np.random.default_rng([seed, 42])).apply(
        rover.nominal_cameras.right)
    return Hardware(rover, hw.true_arm, StereoPairModels(hw.true_cameras.left, right),
                    hw.label)


CHANGES = ("2 mm link", "0.2 deg camera bump", "camera model swapped")


def _observe_sol(hw: Hardware, unmodelled, sol: int):
    """A sol's targets imaged from their stand-off poses, in order (the arm comes to each
    stand-off from the previous target: backlash), with the sol's thermal state."""
    gravity, targets, rng = sol_targets(hw, sol)
    out, previous = [], None
    for t, q in targets:
        ring = unmodelled.forward(hw.true_arm, q, tool="MB", gravity=gravity, sol=sol,
                                  previous_rad=previous).position
        px = np.stack([hw.true_cameras.left.project(ring)[0],
                       hw.true_cameras.right.project(ring)[0]])
        out.append((t, q, px + rng.normal(0.0, NOISE_PX, (2, 2))))
        previous = q
    return gravity, out


def _history_with(hw: Hardware, unmodelled, sols) -> CalibrationData:
    rows = {"sols": [], "q": [], "g": [], "px": []}
    for sol in sols:
        gravity, seen = _observe_sol(hw, unmodelled, sol)
        for _t, q, px in seen:
            rows["sols"].append(sol)
            rows["q"].append(q)
            rows["g"].append(gravity)
            rows["px"].append(px)
    n = len(rows["sols"])
    return CalibrationData("MER1", np.array(rows["sols"]), np.array(rows["q"]),
                           np.array(rows["g"]), np.array(rows["px"]),
                           np.full((n, 2, 2), NOISE_PX), serial_numbers=(UNITS,) * n)


#: Standard normal draws (fixed) for the mean error norm a stated covariance implies.
_NORMAL = np.random.default_rng(2029).normal(size=(20000, 3))


def _stated_mean_norm_m(cov_m2) -> float:
    """E|e| for e ~ N(0, cov): with the stated p95, the sharpness an honest statement of
    this covariance has (1.75 isotropic, up to 2.45 along one axis)."""
    lam, vec = np.linalg.eigh(0.5 * (cov_m2 + np.transpose(cov_m2)))
    return float(np.linalg.norm((_NORMAL * np.sqrt(np.clip(lam, 0, None))) @ vec.T,
                                axis=1).mean())


def _case_seeds(seeds: list[int], index: int) -> list[int]:
    """The hardware seeds of the ``index``-th case of :data:`UNMODELLED_CASES`: each case
    its own rovers (``seeds`` shifted by ``index * len(seeds)``), so the pooled coverage is
    over independent calibrations, not the same few seen eight times."""
    return [s + index * len(seeds) for s in seeds]


def _commands(hw: Hardware, cal: Calibrated, unmodelled, sol: int, false_alarm_p: float,
              plain: Calibrated | None = None, stated: bool = True):
    """Each target of a sol commanded by calibrated EPEC and by the calibration alone:
    rows of (way, consistent, true error m, stated p95 m, Mahalanobis^2); with ``plain``
    (the same calibration without its model inadequacy) also its rows, way prefixed
    ``plain ``; ``stated=False``: the consistency only (no commands). Returns ``(rows,
    sol)``: ``sol`` the sol-level test of all the sol's pairs (``sol_consistency``)."""
    from types import SimpleNamespace

    from epec_ground.uncertainty import command_uncertainty

    rover = hw.rover
    nl, nr = rover.nominal_cameras.left, rover.nominal_cameras.right
    gravity, seen = _observe_sol(hw, unmodelled, sol)
    sigma_px = np.full((2, 2), NOISE_PX)
    sol_test = sol_consistency([(cal, q, gravity, px, sigma_px) for _t, q, px in seen],
                               false_alarm_p)
    rows = []
    cov_px2 = np.eye(2) * NOISE_PX ** 2
    for t, q_standoff, px in seen:
        try:
            carried = cal.carry_target(t.designated_position_m, nl, nr)
            fused = cal.fuse(q_standoff, gravity, px, np.full((2, 2), NOISE_PX),
                             command_m=carried, false_alarm_p=false_alarm_p)
            if not stated:
                rows.append(("calibrated EPEC", fused.consistent, np.nan, np.nan,
                             fused.mahalanobis2))
                continue
            ways = {"calibrated EPEC": (cal, carried + fused.used_m, fused.consistent),
                    "calibration alone": (cal, carried, True)}
            if plain is not None:   # P + R only (issue 15): the same fit, no inadequacy
                p = fused.prediction_cov_m2 - fused.inadequacy_cov_m2
                total = p + fused.measurement_cov_m2
                c = fused.measured_m
                ways["plain calibrated EPEC"] = (
                    plain, carried + p @ np.linalg.solve(total, c),
                    bool(c @ np.linalg.solve(total, c) <= fused.limit2))
                ways["plain calibration alone"] = (plain, carried, True)
            for way, (stating, point, consistent) in ways.items():
                q = cal.arm.inverse(point, t.approach, seed=q_standoff, gravity=gravity)
                reached = unmodelled.forward(hw.true_arm, q, tool="MB", gravity=gravity,
                                             sol=sol, previous_rad=q_standoff).position
                fresh = way.endswith("calibrated EPEC")
                command = SimpleNamespace(
                    target_id=t.id, tool="MB", source="fresh" if fresh else "calibration",
                    joints_rad=q, designated_position_m=t.designated_position_m,
                    gravity=gravity)
                det = SimpleNamespace(cov_px2=cov_px2)
                measurement = SimpleNamespace(left_px=px[0], right_px=px[1],
                                              detection_left=det, detection_right=det,
                                              joints_rad=q_standoff, gravity=gravity)
                u = command_uncertainty(command, arm=rover.nominal_arm, left_model=nl,
                                        right_model=nr,
                                        measurement=measurement if fresh else None,
                                        calibrated=stating)
                miss = reached - t.true_position_m
                rows.append((way, consistent, float(np.linalg.norm(miss)),
                             float(u.p95_m), fused.mahalanobis2,
                             float(miss @ np.linalg.pinv(u.cov_m2) @ miss),
                             _stated_mean_norm_m(u.cov_m2)))
        except UnreachableError:
            continue
    return rows, sol_test


def honesty_run(seeds: list[int], config: CalibrationConfig, false_alarm_p: float, *,
                cases=UNMODELLED_CASES, new_sols: int | None = None,
                changes: bool = True) -> dict:
    """Per case: the stated model inadequacy, the commands of the new sols on unchanged
    hardware (with the inadequacy, and without it: the issue-15 statement), and the first
    sol after each change (``changes=False``: not run, for a reduced run)."""
    sols = list(range(1, HISTORY_SOLS + 1))
    from epec_ground.sim.perturb import draw_unmodelled_errors

    new_sols = NEW_SOLS if new_sols is None else new_sols
    out = {}
    for label, sizes in cases:
        case = {"with": [], "without": [], "q_p95_mm": [], "chi2_before": [], "chi2_after": [],
                "changes": {k: [] for k in CHANGES}, "sols": [],
                "seeds": _case_seeds(seeds, [c[0] for c in UNMODELLED_CASES].index(label))}
        for seed in case["seeds"]:
            hw = hardware("merlike", seed)
            unmodelled = draw_unmodelled_errors(seed, **sizes)
            data = _history_with(hw, unmodelled, sols)
            em = ErrorModel(hw.rover.nominal_arm, hw.rover.nominal_cameras.left,
                            hw.rover.nominal_cameras.right, config)
            result = fit(em, data, config)
            held = leave_one_sol_out(em, data, result, config)
            q = held.inadequacy
            case["q_p95_mm"].append(q.p95_m * 1e3)
            case["chi2_before"].append(q.chi2_per_dof_without)
            case["chi2_after"].append(q.chi2_per_dof)
            honest = Calibrated.from_fit(em, result, held)
            plain = Calibrated.from_fit(em, result)
            for sol in range(HISTORY_SOLS + 1, HISTORY_SOLS + 1 + new_sols):
                rows, sol_test = _commands(hw, honest, unmodelled, sol, false_alarm_p, plain)
                fresh = [r for r in rows if r[0] == "calibrated EPEC"]
                case["sols"].append((any(not r[1] for r in fresh), not sol_test.consistent))
                case["with"].extend(r for r in rows if not r[0].startswith("plain "))
                case["without"].extend((r[0][6:], *r[1:]) for r in rows
                                       if r[0].startswith("plain "))
            first = HISTORY_SOLS + new_sols + 1
            for kind in CHANGES if changes else ():
                rows, sol_test = _commands(_changed(hw, kind, seed), honest, unmodelled,
                                           first, false_alarm_p, stated=False)
                fresh = [r for r in rows if r[0] == "calibrated EPEC"]
                by_label = unit_change(data.camera_units(), _units_after(kind)) is not None
                case["changes"][kind].append((sum(not r[1] for r in fresh), len(fresh),
                                              not sol_test.consistent, by_label))
        out[label] = case
        print(f"honesty {label}: " + _honesty_text(case), flush=True)
    return out


def _way(rows, way):
    return [r for r in rows if r[0] == way]


def _coverage(rows):
    """(commanded, total, mean true error mm, coverage, sharpness) of one way's rows;
    coverage and sharpness over commanded rows (sharpness: mean stated p95 / mean true)."""
    done = [r for r in rows if r[1] and r[3] <= PLACEMENT_LIMIT_M]
    if not done:
        return 0, len(rows), float("nan"), float("nan"), float("nan")
    err = np.array([r[2] for r in done])
    p95 = np.array([r[3] for r in done])
    return (len(done), len(rows), err.mean() * 1e3, float(np.mean(err <= p95)),
            float(p95.mean() / err.mean()))


def _honesty_text(case) -> str:
    a = _coverage(_way(case["with"], "calibrated EPEC"))
    b = _coverage(_way(case["with"], "calibration alone"))
    sols = case["sols"]
    return (f"sols flagged on unchanged hardware: by a pair {sum(s[0] for s in sols)}/"
            f"{len(sols)}, sol-level {sum(s[1] for s in sols)}/{len(sols)}; changes "
            + ", ".join(f"{k} {sum(f > 0 for f, *_r in v)}/{len(v)} by a pair, "
                        f"{sum(s for _f, _n, s, _u in v)}/{len(v)} sol-level, "
                        f"{sum(u for *_r, u in v)}/{len(v)} by the label"
                        for k, v in case["changes"].items()) + "; "
            f"cal. EPEC {a[0]}/{a[1]} {a[2]:.3f} mm cover {a[3]:.2f} sharp {a[4]:.2f} "
            f"whitened2 {_whitened(_way(case['with'], 'calibrated EPEC')):.2f}; alone "
            f"{b[2]:.3f} mm cover {b[3]:.2f} sharp {b[4]:.2f} whitened2 "
            f"{_whitened(_way(case['with'], 'calibration alone')):.2f}")


def _honest_sharpness(rows) -> float:
    """Mean stated p95 over the mean error norm the stated covariances imply (commanded
    rows): the sharpness of an honest statement of the same covariances."""
    done = [r for r in rows if r[1] and r[3] <= PLACEMENT_LIMIT_M]
    if not done:
        return float("nan")
    return float(np.mean([r[3] for r in done]) / np.mean([r[6] for r in done]))


def _whitened(rows) -> float:
    """Mean whitened square of the commanded rows' true errors through their stated
    covariance (3 if the statement is honest)."""
    done = [r[5] for r in rows if r[1] and r[3] <= PLACEMENT_LIMIT_M]
    return float(np.mean(done)) if done else float("nan")


def _seed_span(seeds: list[int]) -> str:
    return f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else f"{seeds[0]}"


def honesty_tables(res: dict, seeds: list[int], false_alarm_p: float,
                   new_sols: int = NEW_SOLS) -> list[str]:
    rows, alarms, changes = [], [], []
    all_with = {"calibrated EPEC": [], "calibration alone": []}
    goals = []
    for label, case in res.items():
        cells = [label, f"{np.mean(case['q_p95_mm']):.3f}",
                 f"{np.mean(case['chi2_before']):.2f} -> {np.mean(case['chi2_after']):.2f}"]
        for way in ("calibrated EPEC", "calibration alone"):
            mine = _way(case["with"], way)
            all_with[way].extend(mine)
            n, total, err, cover, sharp = _coverage(mine)
            old = _coverage(_way(case["without"], way))
            cells += [f"{n}/{total}", f"{err:.3f}", f"{cover * 100:.0f} % ({old[3] * 100:.0f} %)",
                      f"{sharp:.2f} ({_honest_sharpness(mine):.2f})", f"{_whitened(mine):.2f}"]
        rows.append(cells)
        fresh = _way(case["with"], "calibrated EPEC")
        fresh_old = _way(case["without"], "calibrated EPEC")
        sols = case["sols"]
        alarms.append([label, f"{sum(not r[1] for r in fresh)}/{len(fresh)}",
                       f"{sum(not r[1] for r in fresh_old)}/{len(fresh_old)}",
                       f"{sum(s[1] for s in sols)}/{len(sols)}",
                       f"{sum(s[0] or s[1] for s in sols)}/{len(sols)}"])
        changes.append([label] + [
            f"{sum(f > 0 or s or u for f, _n, s, u in v)}/{len(v)} sols "
            f"({sum(f for f, _n, _s, _u in v)}/{sum(n for _f, n, _s, _u in v)} pairs; "
            f"sol-level {sum(s for _f, _n, s, _u in v)}/{len(v)}; images alone "
            f"{sum(f > 0 or s for f, _n, s, _u in v)}/{len(v)}; label "
            f"{sum(u for *_r, u in v)}/{len(v)})" for v in case["changes"].values()])
    fresh = all_with["calibrated EPEC"]
    alone = all_with["calibration alone"]
    a, b = _coverage(fresh), _coverage(alone)
    per_rover = [_coverage(_way(c["with"], "calibrated EPEC")) for c in res.values()]
    false = sum(not r[1] for c in res.values() for r in _way(c["with"], "calibrated EPEC"))
    pairs = sum(len(_way(c["with"], "calibrated EPEC")) for c in res.values())
    sol_false = sum(s[1] for c in res.values() for s in c["sols"])
    sols_run = sum(len(c["sols"]) for c in res.values())
    ran = any(v for c in res.values() for v in c["changes"].values())
    detected = ran and all(f > 0 or s or u for c in res.values()
                           for v in c["changes"].values() for f, _n, s, u in v)
    by_images = ran and all(f > 0 or s for c in res.values() for v in c["changes"].values()
                            for f, _n, s, _u in v)
    goals = [
        ["targets commanded by calibrated EPEC (each rover, per sol of 8)",
         f"min {min(p[0] / p[1] for p in per_rover) * 8:.1f} of 8", ">= 7 of 8",
         "met" if min(p[0] / p[1] for p in per_rover) * 8 >= 7 else "NOT met"],
        ["calibrated EPEC true error mean", f"{a[2]:.3f} mm", "<= 0.2 mm",
         "met" if a[2] <= 0.2 else "NOT met"],
        ["calibration alone true error mean", f"{b[2]:.3f} mm", "<= 0.3 mm",
         "met" if b[2] <= 0.3 else "NOT met"],
        ["coverage of the stated 95 % radius: calibrated EPEC / alone",
         f"{a[3] * 100:.1f} % / {b[3] * 100:.1f} %", "90-99 %",
         "met" if all(0.90 <= c <= 0.99 for c in (a[3], b[3])) else "NOT met"],
        ["sharpness (mean stated p95 / mean true error): calibrated EPEC / alone",
         f"{a[4]:.2f} / {b[4]:.2f}", "<= 3", "met" if max(a[4], b[4]) <= 3 else "NOT met"],
        ["(for reference) sharpness an honest statement of the same covariances has",
         f"{_honest_sharpness(fresh):.2f} / {_honest_sharpness(alone):.2f}", "", ""],
        ["(for reference) mean whitened square of the true error: calibrated EPEC / alone",
         f"{_whitened(fresh):.2f} / {_whitened(alone):.2f}", "3 if honest", ""],
        ["consistency false alarms on unchanged hardware", f"{false}/{pairs} "
         f"({false / max(pairs, 1) * 100:.1f} %)", "<= 1 %",
         "met" if false <= 0.01 * pairs else "NOT met"],
        ["sol-level consistency false alarms on unchanged hardware",
         f"{sol_false}/{sols_run} sols ({sol_false / max(sols_run, 1) * 100:.1f} %)",
         "<= 1 %", "met" if sol_false <= 0.01 * sols_run else "NOT met"],
        ["each injected change flagged on the first sol that images it",
         ("all" if detected else "not all") if ran else "not run", "all",
         "met" if detected else "NOT met"],
        ["(for reference) the same, from the images alone (the labels silent)",
         ("all" if by_images else "not all") if ran else "not run", "", ""],
    ]
    return [
        "",
        "### Errors outside the model (issue 29)",
        "",
        f"MER-like hardware ({len(seeds)} rovers per case, each case its own: hardware seeds "
        f"{', '.join(_seed_span(c['seeds']) for c in res.values())}) plus errors no "
        "calibration model "
        "holds (`epec_ground.sim.perturb.UnmodelledErrors`): a cyclic encoder error (4-12 "
        "cycles per radian), thermal expansion of every link that differs from sol to sol, "
        "and backlash that depends on the joint's last move (the arm comes to each stand-off "
        "from the previous target, and to the target from its stand-off); the sizes are the "
        "tool displacement each causes. The same history (5 sols x 8 targets, 3 cm "
        f"stand-off, {NOISE_PX} px detection noise), then {new_sols} new sols of 8 targets "
        "on unchanged hardware, each commanded by calibrated EPEC and by the calibration "
        "alone and executed on the true arm (with the same errors). Model inadequacy: the "
        "file's `model_inadequacy` (95 % radius of its covariance) and the held-out "
        "corrections' whitened square per degree of freedom without and with it "
        "(`epec_ground.calibration.fit.estimate_inadequacy`). Commanded: the "
        f"`calibration_consistency` check passed (p = {false_alarm_p:g}) and the stated "
        f"radius within the vehicle's {PLACEMENT_LIMIT_M * 1e3:.0f} mm. Coverage: the "
        "fraction of commanded targets whose true error is inside the stated 95 % radius "
        "(in parentheses: the same commands stated without the model inadequacy, as "
        "before issue 29); sharpness: mean stated radius over mean true error (in "
        "parentheses: the sharpness an honest statement of the same covariances has, the "
        "mean stated radius over the mean error norm each stated covariance implies; 1.75 for "
        "a round covariance, up to 2.45 for one elongated along the stereo depth); "
        "whitened square: the mean of e^T C^-1 e of the true error e through the stated "
        "covariance C (3 if honest).",
        "",
        markdown_table(["errors outside the model", "inadequacy p95 mm",
                        "held-out chi2/dof", "cal. EPEC commanded", "cal. EPEC mm",
                        "coverage (before)", "sharpness (honest)", "whitened square",
                        "alone commanded", "alone mm", "coverage (before)",
                        "sharpness (honest)", "whitened square"], rows),
        "",
        "Consistency check on unchanged hardware (good pairs rejected), with the model "
        "inadequacy and without it (before); and the sols the sol-level test "
        "(`epec_ground.calibration.calibrated.sol_consistency`: the stacked corrections of "
        "the sol's pairs against their joint covariance, chi-square with 3 n dof) flagged, "
        "and the sols flagged by either test (every calibrated command of such a sol is "
        "rejected):",
        "",
        markdown_table(["errors outside the model", "pairs rejected", "rejected before",
                        "sols flagged sol-level", "sols flagged (either test)"], alarms),
        "",
        f"Real changes, on the first sol after them ({TARGETS_PER_SOL} pairs; a sol counts as "
        "flagged when at least one pair fails `calibration_consistency` or the sol-level "
        "test fails, either printing \"hardware may have changed since calibration <id>\"; "
        "in parentheses the pairs that fail their own test and the sols the sol-level test "
        "flags; then the sols flagged from the images alone, and by the label: the products' "
        "`INSTRUMENT_SERIAL_NUMBER` naming a unit the calibration was not fitted on, "
        "`epec_ground.calibration.file_format.unit_change`); the camera swap puts another "
        "unit of the same design (MER-like errors drawn anew, its own serial number) in the "
        "right eye, under the same nominal camera model:",
        "",
        markdown_table(["errors outside the model", *CHANGES], changes),
        "",
        "Goals (issue 29):",
        "",
        markdown_table(["goal", "measured", "target", ""], goals),
    ]


def _commit() -> str:
    import subprocess

    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=True, cwd=Path(__file__).resolve().parents[1])
        # docs/benchmarks.md is the page this writes into (an earlier section's rerun may
        # leave it changed): only a change to anything else makes the run uncommitted code
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                                ".", ":(exclude)docs/benchmarks.md"],
                               capture_output=True, text=True,
                               cwd=Path(__file__).resolve().parents[1]).stdout.strip()
        return out.stdout.strip() + (" (with uncommitted changes)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _only_honesty(args, config: CalibrationConfig) -> int:
    """``--only-honesty``: the issue-29 tables alone, section ``calibration-honesty``."""
    from epec_ground.config import ChecksConfig

    p = ChecksConfig().calibration_consistency_p
    seeds = list(range(args.seed, args.seed + max(args.honesty_seeds, 1)))
    cases = UNMODELLED_CASES
    if args.cases:
        wanted = [w.strip() for w in args.cases.split(",") if w.strip()]
        cases = tuple(c for c in UNMODELLED_CASES if any(w in c[0] for w in wanted))
        if not cases:
            print(f"bench_calibration: --cases {args.cases!r} names none of "
                  f"{', '.join(c[0] for c in UNMODELLED_CASES)}", file=sys.stderr)
            return 2
    reduced = bool(args.cases) or args.no_changes or args.new_sols != NEW_SOLS
    if reduced and (args.write or WRITE):
        print("bench_calibration: a reduced run (--cases, --no-changes, --new-sols) is not "
              "written to docs/benchmarks.md", file=sys.stderr)
        return 2
    start = time.perf_counter()
    body = honesty_tables(honesty_run(seeds, config, p, cases=cases, new_sols=args.new_sols,
                                      changes=not args.no_changes),
                          seeds, p, new_sols=args.new_sols)[2:]
    body += ["", f"Commit {_commit()}; {time.perf_counter() - start:.0f} s wall-clock."]
    text = "\n".join(body)
    print(text)
    if args.write or WRITE:
        command = (".venv/bin/python benchmarks/bench_calibration.py --only-honesty"
                   + (f" --seed {args.seed}" if args.seed != 1 else "")
                   + (f" --honesty-seeds {args.honesty_seeds}" if args.honesty_seeds != 3
                      else "") + " --write")
        write_section("calibration-honesty", "In-situ calibration with errors outside the "
                      "model (issue 29)", command, text)
    return 0


def _mm(values: np.ndarray) -> str:
    return f"{values.mean():.3f} / {values.max():.2f}" if values.size else "-"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4, help="hardware seeds per error set")
    parser.add_argument("--write", action="store_true", help="write docs/benchmarks.md")
    parser.add_argument("--no-timing", action="store_true", help="skip the 1,000-observation run")
    parser.add_argument("--pipeline-seeds", type=int, default=2,
                        help="hardware seeds of the rendered, end-to-end run (0: skip)")
    parser.add_argument("--no-geometry", action="store_true",
                        help="skip the geometry-level tables")
    parser.add_argument("--seed", type=int, default=1,
                        help="first hardware seed (seeds --seed .. --seed + N - 1)")
    parser.add_argument("--honesty-seeds", type=int, default=3,
                        help="hardware seeds per case of errors outside the model (0: skip)")
    parser.add_argument("--only-honesty", action="store_true",
                        help="only the errors-outside-the-model part (its own section)")
    parser.add_argument("--cases", default="",
                        help="--only-honesty, reduced run: the cases whose label contains one "
                             "of these comma-separated words (e.g. 'encoder 0.03,all three')")
    parser.add_argument("--new-sols", type=int, default=NEW_SOLS,
                        help="--only-honesty: new sols on unchanged hardware per rover")
    parser.add_argument("--no-changes", action="store_true",
                        help="--only-honesty, reduced run: skip the real-change sols")
    args = parser.parse_args(argv)
    config = CalibrationConfig()
    if args.only_honesty:
        return _only_honesty(args, config)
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
    if args.honesty_seeds > 0:
        from epec_ground.config import ChecksConfig

        p = ChecksConfig().calibration_consistency_p
        honesty_seeds = list(range(args.seed, args.seed + args.honesty_seeds))
        body += honesty_tables(honesty_run(honesty_seeds, config, p), honesty_seeds, p)
    if args.pipeline_seeds > 0:
        e = pipeline_run(list(range(30 + args.seed, 30 + args.seed + args.pipeline_seeds)))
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
            f" --seeds {args.seeds}" if args.seeds != 4 else "") + (
            f" --seed {args.seed}" if args.seed != 1 else "") + (
            f" --honesty-seeds {args.honesty_seeds}" if args.honesty_seeds != 3 else "") + (
            " --write")
        write_section("calibration", "In-situ calibration (epec-calibrate, issue 15)",
                      command, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
