"""Is the stated uncertainty of a command honest? Coverage and sharpness of the 95 % radius
on the synthetic rover (``epec_ground.uncertainty``). Writes the section "uncertainty" of
docs/benchmarks.md (only with ``--write``) and docs/uncertainty_reliability.png.

For every hardware seed, a ``SyntheticRover`` (MER1, Table II error set, one hardware per
seed) renders sol 698 with ``--targets`` targets, each imaged from the 3 cm stand-off;
``epec-correct`` (``process_sol``) writes the uplinks with their ``uncertainty`` block; the
rover executes them (the true final error of a correction measured 3 cm away) and renders
sol 699 with the arm at each command; ``epec-correct`` on sol 699 corrects again *at the
target*; the rover executes those. For each command: the true final error |reached - true
target| against the stated radius.

Two statements per command, side by side:

- ``configured prior``: what the uplink states, with the configuration's calibration priors
  (``calibration:``, Table II "Combined 1" families for both eyes, link twists, base pose
  and sag) — wider than this rover's hardware, which perturbs one eye and no twist, base or
  sag (paper §4.2.2);
- ``rover prior``: the same propagation with the rover's exact prior
  (``epec_ground.sim.priors.rover_prior_cov``), from the uplink and ``summary.json``
  (detected centres, their sigmas, imaged joints).

With a calibration (geometry level, no rendering, as ``benchmarks/bench_calibration.py``: its
hardware, five sols of history with 0.05 px detections, ``epec_ground.calibration.fit``):
a new sol of targets imaged from the stand-off, commanded as calibrated single-shot EPEC
(the EPEC difference through the calibrated models: what the statement models), as
``epec-correct --calibration`` does (fused with the calibrated prediction), and from the
calibration alone; each stated with the calibration's fitted covariance. Beside them the
same hardware without a calibration (single-shot EPEC, rover prior), many more seeds than
the rendered runs.

Coverage: fraction of commands whose true error is inside the stated 95 % radius (target
90-99 %), with its 95 % interval given n (Jeffreys: Beta(k + 1/2, n - k + 1/2)); commands of
one hardware share its draw, so the hardware seeds count too. Sharpness: median radius /
median true error (target <= 3), and the median of the per-command ratio. Beside it, the
sharpness an honest statement implies for the same commands: the same ratio with each
command's error drawn from its own stated covariance (200 redraws, median); radii that vary
from command to command push it above the single-command value (1.8 for an isotropic
Gaussian, 2.9 for a one-axis one). Whitened errors: the mean of ``e^T C^-1 e`` (3 for an
honest 3-D statement). Reliability: for stated probabilities p, the fraction of commands
whose true error is inside the radius of probability p.

Run: ``.venv/bin/python benchmarks/bench_uncertainty.py [--seeds 12] [--targets 4] [--write]``
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _report import WRITE, markdown_table, write_section  # noqa: E402

from epec_ground.base.errors import UnreachableError  # noqa: E402
from epec_ground.calibration.error_model import ErrorModel  # noqa: E402
from epec_ground.config import EpecConfig  # noqa: E402
from epec_ground.history import History  # noqa: E402
from epec_ground.pipeline import process_sol  # noqa: E402
from epec_ground.report.mpl import agg_pyplot  # noqa: E402
from epec_ground.sim.priors import rover_prior_cov  # noqa: E402
from epec_ground.sim.rover import SyntheticRover  # noqa: E402
from epec_ground.uncertainty import combine, radial_quantile  # noqa: E402
from epec_ground.uncertainty.sources import (  # noqa: E402
    CommandPose,
    HardwareBelief,
    StereoObservation,
    calibration_alone_uncertainty,
    fresh_terms,
    fresh_uncertainty,
    fused_uncertainty,
)
from epec_ground.uplink import read_uplink  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PLOT = ROOT / "docs" / "uncertainty_reliability.png"
#: The simulated combined-1 stereo pair opens the ray gap to about a centimetre (the e2e
#: tests' limit); no placement limit, so that every command's statement is measured.
CONFIG = {"schema": "epec-config/1",
          "checks": {"max_ray_gap_m": 0.025, "max_placement_p95_m": 1.0},
          "verification": {"recorrect_threshold_m": 1e-5}}
PROBABILITIES = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99)
STAGES = ("stand-off", "at target")
GEOMETRY = ("single-shot, no calibration", "single-shot at the target, no calibration",
            "calibrated EPEC", "calibrated EPEC, fused", "calibration alone",
            "single-shot, no calibration, prior alone (not given the correction)")
#: The perturbed eye's horizontal image-centre error: the parameter that dominates the
#: single-shot stand-off statement (Table II "pixel centre error", along the epipolar line).
DOMINANT = "pixel centre (horizontal) of the perturbed eye"
PRIORS = ("configured prior", "rover prior", "rover prior alone (not given the correction)")
READING = (
    "Reading: the coverage within its interval says whether a statement is honest; the "
    "sharpness an honest statement implies says how sharp it can be on these commands. "
    "Without a calibration the stand-off locality is dominated by the perturbed eye's "
    "horizontal image-centre error (Table II: 5 px): it runs along the epipolar line, so "
    "the ray gap does not see it, and it scales the difference between the designated and "
    "the imaged point. The correction the pair measures does see it, through the same "
    "parameters: the statement is made given that correction (``given_correction``: the "
    "part of the locality error the correction predicts is a mean, the rest a spread; the "
    "total is the second moment about the target, so the radius is conservative when the "
    "mean dominates). The rows \"prior alone\" are the prior-predictive statement of the "
    "earlier round on the same commands: honest too, but one wide radius for every "
    "hardware. One hardware draws one value of the dominant parameter for all its "
    "commands, so the number of hardware seeds, not of commands, decides how well a sample "
    "represents the prior (the line above: the median |z| of the seeds used). Whitened "
    "errors above 3 with full coverage: given the correction, some directions keep very "
    "little spread, where the nonlinear remainder shows in the whitened error but not in "
    "the radius. "
    "The reliability curves of the stand-off given the correction"
    " lie under the diagonal below p = 0.7: the radius is that of"
    " a zero-mean Gaussian with the second moment (SPEC §4 states"
    " a covariance), and an error with a predicted mean is rarely"
    " near zero; at 0.9-0.99, where the check reads it, they hold. "
    "At the target the move is the first command's final error, locality "
    "nearly cancels and the statement is the detection's. With a calibration the fitted "
    "covariance replaces the prior. \"configured prior\" states the configuration's "
    "priors (both eyes, twists, base pose, sag), wider than what this rover draws (one "
    "eye, paper §4.2.2). The rendered runs count accepted commands only (ray gap, "
    "correction magnitude): those hardwares are the small-error ones.")


@dataclass(frozen=True)
class Row:
    seed: int
    stage: str
    target_id: str
    error_m: float
    error_vec: np.ndarray  # reached - true target (3,), metres
    cov: dict            # prior -> (3, 3)
    p95_m: dict          # prior -> float
    largest: dict        # prior -> term name


def _prior_predictive(belief, pose, pair):
    """The statement of a command from ``pair`` before the evidence of its measured
    correction: the terms summed."""
    fresh = fresh_terms(belief, pose, pair)
    return combine(fresh.terms, detection_inflation=fresh.vision.inflation)


def _rover_statement(rover, model, prior, doc, observation,
                     conditioned: bool = True) -> tuple[np.ndarray, float, str]:
    """The statement with the rover's exact prior, from the uplink and its observation
    (given its measured correction, or from the prior alone)."""
    cmd = doc.command
    fiducial = observation["fiducial"]
    pair = StereoObservation(
        rover.nominal_cameras.left, rover.nominal_cameras.right, fiducial["left_px"],
        fiducial["right_px"], np.diag(np.square(fiducial["left_sigma_px"])),
        np.diag(np.square(fiducial["right_sigma_px"])), observation["joints_rad"])
    pose = CommandPose(doc.tool, cmd.gravity, doc.designated_position_m, cmd.joints_rad)
    state = fresh_uncertainty if conditioned else _prior_predictive
    u = state(HardwareBelief.prior(model, prior), pose, pair)
    return u.cov_m2, u.p95_m, u.largest_term


def _rows(seed, stage, rover, result, executed) -> list[Row]:
    model = ErrorModel(rover.nominal_arm, rover.nominal_cameras.left,
                       rover.nominal_cameras.right)
    prior = rover_prior_cov(model, rover.error_set, rover.perturbed_eye)
    by_left = {o["left_product_id"]: o for o in result.summary["observations"]}
    rows = []
    for placement in executed.placements:
        doc = read_uplink(placement.uplink_path)
        stated = doc.to_dict()["uncertainty"]
        terms = stated["terms_p95_m"]
        observation = by_left[doc.correction.observations[0]]
        rover_prior = [_rover_statement(rover, model, prior, doc, observation, given)
                       for given in (True, False)]
        rows.append(Row(seed, stage, doc.target_id, placement.final_error_m,
                        np.asarray(placement.true_position_m - placement.true_target_m),
                        {PRIORS[0]: np.asarray(stated["placement_cov_m2"]),
                         **{k: r[0] for k, r in zip(PRIORS[1:], rover_prior)}},
                        {PRIORS[0]: stated["placement_p95_m"],
                         **{k: r[1] for k, r in zip(PRIORS[1:], rover_prior)}},
                        {PRIORS[0]: max(terms, key=terms.get),
                         **{k: r[2] for k, r in zip(PRIORS[1:], rover_prior)}}))
    return rows


def run_seed(seed: int, args, config: EpecConfig, work: Path) -> list[Row]:
    rover = SyntheticRover("MER1", args.set, seed=seed, conditions=args.conditions)
    base = work / f"seed{seed}"
    dl698, dl699 = base / "downlink" / "sol0698", base / "downlink" / "sol0699"
    try:
        rover.render_sol(dl698, 698, targets=args.targets, truth_path=base / "truth_698.yaml")
    except UnreachableError:
        return []
    rows: list[Row] = []
    with History.open(base / "history.sqlite", create=True) as history:
        first = process_sol(dl698, config=config, history=history, out_dir=base / "out698",
                            report=False)
        if not first.uplink_paths:
            return rows
        executed = rover.execute(sorted(first.uplink_paths), base / "truth_698.yaml",
                                 out_dir=dl699, sol=699,
                                 verification_truth_path=base / "truth_699.yaml")
        rows += _rows(seed, STAGES[0], rover, first, executed)
        second = process_sol(dl699, config=config, history=history, out_dir=base / "out699",
                             report=False)
        if second.uplink_paths:
            rows += _rows(seed, STAGES[1], rover,
                          second, rover.execute(sorted(second.uplink_paths),
                                                base / "truth_699.yaml"))
    return rows


def geometry_seed(seed: int) -> list[Row]:
    """Calibrated commands and their statements for one hardware (module docstring)."""
    import bench_calibration as cb  # benchmarks/bench_calibration.py: its hardware and history

    from epec_ground.calibration.calibrated import Calibrated
    from epec_ground.calibration.fit import fit
    from epec_ground.config import CalibrationConfig

    hw = cb.hardware("combined1", seed)
    config = CalibrationConfig()
    rover = hw.rover
    nl, nr = rover.nominal_cameras.left, rover.nominal_cameras.right
    nominal = ErrorModel(rover.nominal_arm, nl, nr, config)
    prior = rover_prior_cov(nominal, rover.error_set, rover.perturbed_eye)
    result = fit(nominal, cb.history(hw, range(1, cb.HISTORY_SOLS + 1)), config)
    cal = Calibrated.from_fit(nominal, result)
    gravity, targets, rng = cb.sol_targets(hw, cb.HISTORY_SOLS + 1)
    cov_px = np.eye(2) * cb.NOISE_PX ** 2
    rows = []

    def row(kind, q, target, u):
        error = (hw.true_arm.forward(q, "MB", gravity=gravity).position
                 - target.true_position_m)
        rows.append(Row(seed, kind, target.id, float(np.linalg.norm(error)), error,
                        {PRIORS[1]: u.cov_m2},
                        {PRIORS[1]: u.p95_m}, {PRIORS[1]: u.largest_term}))

    def measurement(left, right, q_imaged, pixels) -> StereoObservation:
        """The statement's pair: imaged with the arm at ``q_imaged``, seen through
        ``left``/``right``."""
        return StereoObservation(left, right, pixels[0], pixels[1], cov_px, cov_px, q_imaged)

    def pose(designated_m, q_cmd) -> CommandPose:
        return CommandPose("MB", gravity, designated_m, q_cmd)

    nominal_belief = HardwareBelief.prior(nominal, prior)
    calibrated_belief = HardwareBelief.fitted(cal.em, cal.delta, cal.covariance)

    def single_shot(kinds, target, q_imaged, pixels):
        """Single-shot EPEC from the arm imaged at ``q_imaged``: the command's joints, its
        row recorded with the nominal statement given the measured correction
        (``kinds[0]``) and, with a second kind, from the prior alone."""
        kinematic = rover.nominal_arm.forward(q_imaged, "MB", gravity=gravity).position
        q_cmd = rover.nominal_arm.inverse(
            target.designated_position_m + kinematic - cb.vision(nl, nr, pixels),
            target.approach, seed=q_imaged, gravity=gravity)
        for kind, state in zip(kinds, (fresh_uncertainty, _prior_predictive)):
            row(kind, q_cmd, target, state(nominal_belief,
                                           pose(target.designated_position_m, q_cmd),
                                           measurement(nl, nr, q_imaged, pixels)))
        return q_cmd

    for t, q_img in targets:
        px = cb.observe(hw, q_img, gravity, rng)
        calibrated_pair = measurement(cal.left, cal.right, q_img, px)
        try:
            q = single_shot((GEOMETRY[0], GEOMETRY[5]), t, q_img, px)
            # again at the target: the arm imaged where the stand-off command put it
            single_shot((GEOMETRY[1],), t, q, cb.observe(hw, q, gravity, rng))
            carried = cal.carry_target(t.designated_position_m, nl, nr)
            fused = cal.fuse(q_img, gravity, px, np.full((2, 2), cb.NOISE_PX))
            for kind, used, state in ((GEOMETRY[2], fused.measured_m, _prior_predictive),
                                      (GEOMETRY[3], fused.used_m, fused_uncertainty)):
                q = cal.arm.inverse(carried + used, t.approach, seed=q_img, gravity=gravity)
                row(kind, q, t, state(calibrated_belief, pose(carried, q), calibrated_pair))
            q = cal.arm.inverse(carried, t.approach, seed=q_img, gravity=gravity)
            row(GEOMETRY[4], q, t, calibration_alone_uncertainty(calibrated_belief,
                                                                 pose(carried, q)))
        except UnreachableError:
            continue
    return rows


def coverage_interval(inside: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """The ``level`` interval of a coverage fraction given ``inside`` of ``n`` (Jeffreys)."""
    tail = (1.0 - level) / 2.0
    lo = 0.0 if inside == 0 else float(stats.beta.ppf(tail, inside + 0.5, n - inside + 0.5))
    hi = 1.0 if inside == n else float(stats.beta.ppf(1 - tail, inside + 0.5,
                                                       n - inside + 0.5))
    return lo, hi


def implied_sharpness(covs, p95, draws: int = 200, seed: int = 0) -> float:
    """Median over ``draws`` of median(radius) / median(|e|), each ``e`` drawn from its own
    command's stated covariance: the sharpness an honest statement has on these commands."""
    rng = np.random.default_rng(seed)
    roots = [np.linalg.cholesky(np.asarray(c) + np.eye(3) * 1e-24) for c in covs]
    z = rng.normal(size=(draws, len(roots), 3))
    err = np.linalg.norm(np.einsum("kij,dkj->dki", np.array(roots), z), axis=-1)
    return float(np.median(np.median(p95) / np.median(err, axis=1)))


def dominant_draws(seeds) -> np.ndarray:
    """|z| of :data:`DOMINANT` (its draw over its Table II sigma) for each hardware seed:
    every command of one hardware shares it, so few seeds can sit far from the prior's
    median |z| of 0.674."""
    out = []
    for seed in seeds:
        rover = SyntheticRover("MER1", "combined1", seed=seed)
        out.append(abs(float(rover.camera_errors.d_hc_px))
                   / rover.error_set.pixel_center_sigma_px)
    return np.array(out)


def summarize(rows: list[Row], stage: str, prior: str) -> dict:
    sel = [r for r in rows if r.stage == stage]
    err = np.array([r.error_m for r in sel])
    p95 = np.array([r.p95_m[prior] for r in sel])
    if not len(sel):
        return {"n": 0}
    largest = [r.largest[prior] for r in sel]
    inside = int(np.sum(err <= p95))
    covs = [r.cov[prior] for r in sel]
    return {
        "n": len(sel),
        "hardware": len({r.seed for r in sel}),
        "coverage": inside / len(sel),
        "coverage_interval": coverage_interval(inside, len(sel)),
        "sharpness": float(np.median(p95) / np.median(err)),
        "implied_sharpness": implied_sharpness(covs, p95),
        "whitened_z2": float(np.mean([r.error_vec @ np.linalg.solve(c + np.eye(3) * 1e-24,
                                                                    r.error_vec)
                                      for r, c in zip(sel, covs)])),
        "per_command_ratio": float(np.median(p95 / err)),
        "median_p95_mm": float(np.median(p95) * 1e3),
        "median_error_mm": float(np.median(err) * 1e3),
        "max_error_mm": float(err.max() * 1e3),
        "largest_term": max(set(largest), key=largest.count),
        "reliability": [float(np.mean(err <= np.array([radial_quantile(r.cov[prior], p)
                                                         for r in sel])))
                        for p in PROBABILITIES],
    }


def plot(stats: dict, geo_stats: dict, path: Path) -> None:
    plt = agg_pyplot()

    fig, ax = plt.subplots(figsize=(6.4, 8.2), dpi=110)
    ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls="--", label="honest")
    styles = {(stage, prior): (color, marker, ls)
              for stage, color in zip(STAGES, ("C0", "C1"))
              for prior, marker, ls in zip(PRIORS, ("o", "s", "x"), ("-", ":", "--"))}
    for (stage, prior), s in stats.items():
        if not s.get("n"):
            continue
        color, marker, ls = styles[(stage, prior)]
        ax.plot(PROBABILITIES, s["reliability"], color=color, marker=marker, ls=ls, ms=4,
                label=f"{stage}, {prior} (n={s['n']})")
    for kind, color in zip(GEOMETRY, ("C2", "C3", "C4", "C5", "C6", "C7")):
        s = geo_stats.get(kind, {})
        if s.get("n"):
            ax.plot(PROBABILITIES, s["reliability"], color=color, marker="^", ls="-.", ms=4,
                    label=f"geometry: {kind} (n={s['n']})")
    ax.set_xlabel("stated probability p of the radius")
    ax.set_ylabel("observed fraction of true errors inside it")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=1)
    ax.set_title("Reliability of the placement uncertainty", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=12)
    parser.add_argument("--first-seed", "--seed", dest="first_seed", type=int, default=100)
    parser.add_argument("--targets", type=int, default=4)
    parser.add_argument("--set", default="combined1")
    parser.add_argument("--conditions", default="mixed")
    parser.add_argument("--geometry-seeds", type=int, default=12,
                        help="hardware seeds of the calibrated (geometry-level) comparison")
    parser.add_argument("--write", action="store_true",
                        help="rewrite the uncertainty section of docs/benchmarks.md")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    config = EpecConfig.model_validate(CONFIG)
    rows: list[Row] = []
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="epec-uncertainty-") as tmp:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            rows += run_seed(seed, args, config, Path(tmp))
            print(f"seed {seed}: {len(rows)} commands so far", file=sys.stderr, flush=True)
    elapsed = time.perf_counter() - start
    geo_rows: list[Row] = []
    for seed in range(args.first_seed, args.first_seed + args.geometry_seeds):
        geo_rows += geometry_seed(seed)
        print(f"geometry seed {seed}: {len(geo_rows)} commands so far", file=sys.stderr,
              flush=True)
    stats = {(stage, prior): summarize(rows, stage, prior) for stage in STAGES
             for prior in PRIORS}
    geo_stats = {kind: summarize(geo_rows, kind, PRIORS[1]) for kind in GEOMETRY}
    if args.json:
        print(json.dumps({**{f"{k[0]} / {k[1]}": v for k, v in stats.items()},
                          **{k: v for k, v in geo_stats.items()}}, indent=1))
    def cells(s):
        lo, hi = s["coverage_interval"]
        return [s["n"], s["hardware"], f"{s['coverage']:.1%} ({lo:.1%}-{hi:.1%})",
                f"{s['sharpness']:.2f}", f"{s['implied_sharpness']:.2f}",
                f"{s['per_command_ratio']:.2f}", f"{s['whitened_z2']:.2f}",
                f"{s['median_p95_mm']:.2f}", f"{s['median_error_mm']:.2f}",
                f"{s['max_error_mm']:.2f}", s["largest_term"]]

    table = []
    for (stage, prior), s in stats.items():
        table.append([stage, prior] + (cells(s) if s.get("n") else [0] + ["—"] * 10))
    header = ["commands from", "statement", "n", "hardware seeds",
              "coverage (95 % radius; its 95 % interval given n)",
              "sharpness (median radius / median error)",
              "sharpness an honest statement implies", "median per-command radius/error",
              "mean whitened error e^T C^-1 e (3)", "median radius mm", "median true error mm",
              "max true error mm", "largest term (most often)"]
    text = markdown_table(header, table)
    print(text)
    geo_table = [[kind, "fitted covariance" if kind in GEOMETRY[2:5] else PRIORS[1]] + cells(s)
                 for kind, s in geo_stats.items() if s.get("n")]
    geo_text = markdown_table(["commands", "statement"] + header[2:], geo_table)
    print(geo_text)
    rendered_z = dominant_draws(sorted({r.seed for r in rows}))
    geometry_z = dominant_draws(sorted({r.seed for r in geo_rows}))
    draws = (f"The {DOMINANT}, |z| = |draw| / sigma, median over the hardware seeds: "
             f"{np.median(rendered_z):.2f} for the rendered runs' {len(rendered_z)}, "
             f"{np.median(geometry_z):.2f} for the geometry runs' {len(geometry_z)} "
             "(0.674 for draws from the prior).")
    print(draws)
    if args.write or WRITE:   # _report takes --write off the command line (or EPEC_BENCH_WRITE)
        plot(stats, geo_stats, PLOT)
        body = (
            f"`SyntheticRover` MER1, Table II `{args.set}` hardware, seeds "
            f"{args.first_seed}-{args.first_seed + args.seeds - 1} (one hardware each), "
            f"{args.targets} targets a sol, `{args.conditions}` conditions; `epec-correct` "
            "from the 3 cm stand-off (sol 698), then again at the target from the "
            "verification pair (sol 699); the rover executes each uplink and reports the true "
            "final error. \"configured prior\" is what the uplink states (default "
            "`calibration:` priors, wider than this hardware); \"rover prior\" the same "
            "propagation with the rover's exact prior. "
            f"{len(rows)} commands in {elapsed:.0f} s.\n\n"
            + text + "\n\n"
            "With a calibration, at the geometry level (`benchmarks/bench_calibration.py`'s "
            f"hardware and history, seeds {args.first_seed}-"
            f"{args.first_seed + args.geometry_seeds - 1}, 0.05 px detections, from the 3 cm "
            "stand-off), beside single-shot EPEC on the same hardware:\n\n"
            + geo_text + "\n\n"
            "Reliability (stated probability → observed fraction inside): "
            "![reliability](uncertainty_reliability.png)\n\n" + draws + "\n\n" + READING
        )
        write_section("uncertainty", "Placement uncertainty: coverage and sharpness",
                      f".venv/bin/python benchmarks/bench_uncertainty.py --seeds {args.seeds} "
                      f"--first-seed {args.first_seed} --targets {args.targets} "
                      f"--geometry-seeds {args.geometry_seeds} --write", body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
