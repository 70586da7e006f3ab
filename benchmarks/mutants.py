"""Hand-written mutants of the checks and the command arithmetic (``make mutants``): each
mutant is one deliberate bug, a (file, old snippet, new snippet) applied to a copy of the
tree; the tests that should catch it run on that copy; the mutant is killed when they fail.
Not part of ``make test``: it runs the relevant tests once per mutant (~15-40 min).

The goal (issue 17): no surviving mutant among the checks and the command arithmetic
(``area`` "checks" and "command"). A survivor is a bug the suite would let through: write
the test that kills it, or say here why it is equivalent (it cannot change any outcome).

Files are named by key in ``FILES`` (one place to update when a module moves); tests by key
in ``TESTS``. The script refuses to run when an old snippet is no longer in its file exactly
once (the table is stale: update the snippet).

Run: ``.venv/bin/python benchmarks/mutants.py [--only ID ...] [--list] [--write]``
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import markdown_table, write_section  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("EPEC_SHARED", REPO.parent / "shared")).resolve()

#: Where each mutated module lives (update here when a module moves).
FILES = {
    "epec": "epec_ground/epec.py",
    "checks": "epec_ground/checks.py",
    "config": "epec_ground/config.py",
    "decide": "epec_ground/pipeline/decide.py",
    "emit": "epec_ground/pipeline/emit.py",
    "results": "epec_ground/pipeline/results.py",
    "review_file": "epec_ground/review/file.py",
    "review_vicinity": "epec_ground/review/vicinity.py",
    "review_placement": "epec_ground/review/placement.py",
    "review_run": "epec_ground/review/run.py",
    "review_result": "epec_ground/review/result.py",
    "review_approval": "epec_ground/review/approval.py",
    "uplink_digest": "epec_ground/uplink/digest.py",
    "uplink_schema": "epec_ground/uplink/schema.py",
    "detect": "epec_ground/fiducial/detect.py",
    "search": "epec_ground/fiducial/search.py",
    "trend": "epec_ground/trend.py",
    "chain": "epec_ground/history/chain.py",
    "ledger": "epec_ground/history/ledger.py",
    "cal_calibrated": "epec_ground/calibration/calibrated.py",
    "cal_fit": "epec_ground/calibration/fit.py",
    "cal_data": "epec_ground/calibration/observations.py",
    "unc_detection": "epec_ground/uncertainty/detection.py",
    "unc_evidence": "epec_ground/uncertainty/evidence.py",
}

ENFORCEMENT = "tests/e2e/test_enforcement.py"
#: The tests run against a mutant of each file.
TESTS = {
    "epec": ("tests/test_epec.py", ENFORCEMENT, "tests/cli/test_correct.py"),
    "checks": ("tests/test_checks.py", ENFORCEMENT, "tests/test_epec.py",
               "tests/cli/test_correct.py"),
    "config": ("tests/test_checks.py", "tests/fiducial/test_detect.py", ENFORCEMENT,
               "tests/test_epec.py"),
    "decide": (ENFORCEMENT, "tests/cli/test_correct.py", "tests/e2e/test_hardening.py"),
    "emit": (ENFORCEMENT, "tests/cli/test_correct.py", "tests/e2e/test_hardening.py"),
    "results": (ENFORCEMENT, "tests/cli/test_correct.py", "tests/e2e/test_hardening.py"),
    **{key: ("tests/cli/test_review.py", ENFORCEMENT) for key in (
        "review_file", "review_vicinity", "review_placement", "review_run", "review_result",
        "review_approval")},
    **{key: ("tests/uplink/test_uplink.py", "tests/review/test_tampering.py",
             "tests/cli/test_review.py") for key in ("uplink_digest", "uplink_schema")},
    "detect": ("tests/fiducial", "tests/test_epec.py", ENFORCEMENT),
    "search": ("tests/fiducial", "tests/test_epec.py"),
    "trend": ("tests/test_trend.py",),
    "chain": ("tests/history/test_chain.py",),
    "ledger": ("tests/history/test_ledger.py", "tests/cli/test_history_ledger.py"),
    "cal_calibrated": ("tests/calibration/test_calibrated.py",),
    "cal_fit": ("tests/calibration/test_fit.py",),
    "cal_data": ("tests/cli/test_calibrate.py",),
    **{key: ("tests/uncertainty/test_uncertainty.py",)
       for key in ("unc_detection", "unc_evidence")},
}


@dataclass(frozen=True)
class Mutant:
    id: str
    file: str       # key of FILES
    area: str       # "checks", "command" (the arithmetic of a command), "detector", "trend"
    what: str
    old: str
    new: str


M = Mutant
MUTANTS = [
    # --- measurement and command (epec.py) ----------------------------------------------
    M("E1", "epec", "checks", "measure judges the ray gap on 0.0",
      "check_ray_gap(ray_gap_m if vision_m", "check_ray_gap(0.0 if vision_m"),
    M("E2", "epec", "command", "correction = vision - kinematic (sign)",
      "_frozen(np.asarray(pose.position, dtype=float) - point)",
      "_frozen(point - np.asarray(pose.position, dtype=float))"),
    M("E3", "epec", "command", "command point = designated - correction",
      "position = _frozen(designated + correction)", "position = _frozen(designated - correction)"),
    M("E4", "epec", "command", "IK not seeded by the imaged joints",
      "tool=tool, seed=seed, gravity=sag)", "tool=tool, seed=None, gravity=sag)"),
    M("E5", "epec", "command", "command ignores gravity sag",
      "    if config.correction.use_gravity_sag and gravity is not None:\n        sag = _frozen",
      "    if False:\n        sag = _frozen"),
    M("E6", "epec", "checks", "joint step never checked",
      "        if seed is not None:\n            checks.append(check_joint_step",
      "        if seed is None:\n            checks.append(check_joint_step"),
    M("E7", "epec", "checks", "magnitude not checked on a command from history",
      'if not any(c.name == "correction_magnitude" for c in checks):', "if False:"),
    M("E8", "epec", "checks", "IK consistency against the designated point",
      "check_ik_consistency(arm, joints, position, approach",
      "check_ik_consistency(arm, joints, designated, approach"),
    M("E9", "epec", "command", "kinematic prediction without sag",
      "    sag = gravity if (config.correction.use_gravity_sag and gravity is not None) else None",
      "    sag = None"),
    M("E10", "epec", "command", "final error sign (verification)",
      "error_m = _frozen(measurement.vision_position_m - designated)",
      "error_m = _frozen(designated - measurement.vision_position_m)"),
    M("E11", "epec", "command", "right ray through the left camera model",
      "triangulate_pixels(pair.left.camera_model, pair.right.camera_model,",
      "triangulate_pixels(pair.left.camera_model, pair.left.camera_model,"),
    # --- the checks (checks.py) ---------------------------------------------------------
    M("C1", "checks", "checks", "ray gap limit x10",
      "value <= cfg.max_ray_gap_m", "value <= 10 * cfg.max_ray_gap_m"),
    M("C2", "checks", "checks", "ray gap: NaN (no triangulation) passes",
      "passed = math.isfinite(value) and value <= cfg.max_ray_gap_m",
      "passed = not value > cfg.max_ray_gap_m"),
    M("C3", "checks", "checks", "correction magnitude limit x2",
      "value <= cfg.max_correction_m", "value <= 2 * cfg.max_correction_m"),
    M("C4", "checks", "checks", "vicinity needs one neighbour more",
      "if len(near) < cfg.vicinity_min_neighbours:",
      "if len(near) <= cfg.vicinity_min_neighbours:"),
    M("C5", "checks", "checks", "vicinity radius ignored",
      "near = [n for n in neighbours if float(n.distance_m) <= cfg.vicinity_radius_m]",
      "near = list(neighbours)"),
    M("C6", "checks", "checks", "vicinity reference: mean instead of median",
      "median_m = np.median(earlier_m, axis=0)", "median_m = np.mean(earlier_m, axis=0)"),
    M("C7", "checks", "checks", "vicinity tolerance x3",
      "deviation_m <= cfg.vicinity_tolerance_m", "deviation_m <= 3 * cfg.vicinity_tolerance_m"),
    # the detection thresholds, judged once for detect_ring and check_detection
    M("C8", "config", "checks", "score threshold ignored",
      'MetricJudgement("score", _at_least(score, self.min_score)',
      'MetricJudgement("score", math.isfinite(score)'),
    M("C9", "config", "checks", "contrast threshold ignored",
      'MetricJudgement("contrast", _at_least(contrast, self.min_contrast)',
      'MetricJudgement("contrast", math.isfinite(contrast)'),
    M("C10", "config", "checks", "aspect threshold ignored",
      'MetricJudgement("aspect", _at_least(-aspect_error, -self.max_aspect_error)',
      'MetricJudgement("aspect", math.isfinite(aspect_error)'),
    M("C11", "checks", "checks", "both eyes' score named score_left",
      'checks += [Check(f"{j.name}_{eye}",',
      'checks += [Check("score_left" if j.name == "score" else f"{j.name}_{eye}",'),
    M("C12", "checks", "checks", "detected always passes",
      'checks = [Check(f"detected_{eye}", found,', 'checks = [Check(f"detected_{eye}", True,'),
    M("C13", "checks", "checks", "joint limits: only finiteness",
      "passed = bool(np.all(np.isfinite(q))) and margin >= 0.0 and bool(arm.within_limits(q))",
      "passed = bool(np.all(np.isfinite(q)))"),
    M("C14", "checks", "checks", "joint step: smallest joint motion",
      "worst = int(np.argmax(step))", "worst = int(np.argmin(step))"),
    M("C15", "checks", "checks", "joint step limit x10",
      "value <= cfg.max_joint_step_rad", "value <= 10 * cfg.max_joint_step_rad"),
    M("C16", "checks", "checks", "IK consistency position limit x100",
      "position_error_m <= cfg.ik_consistency_m", "position_error_m <= 100 * cfg.ik_consistency_m"),
    M("C17", "checks", "checks", "IK consistency ignores the approach",
      "              and approach_error_rad <= cfg.ik_consistency_rad)", "              )"),
    M("C18", "checks", "checks", "unreachable passes",
      'return Check("ik_reachable", False,', 'return Check("ik_reachable", True,'),
    M("C19", "checks", "checks", "vicinity compares with the same sol too",
      "before_sol=before_sol, exclude", "before_sol=before_sol + 1, exclude"),
    # --- the pipeline -------------------------------------------------------------------
    M("P1", "decide", "checks", "epec-correct passes no history neighbours to vicinity",
      "        return check_vicinity(pr.measurement.correction_m, neighbours, config.checks)",
      "        return check_vicinity(pr.measurement.correction_m, [], config.checks)"),
    M("P2", "decide", "checks", "vicinity never added to the observation",
      "    m = pr.measurement.with_checks(_vicinity(pr, neighbours, context, arm, config,\n"
      "                                             calibration))",
      "    m = pr.measurement"),
    M("P3", "emit", "checks", "uplink written from a rejected command",
      "    if command is None or not command.accepted:\n        return None",
      "    if command is None:\n        return None"),
    M("P4", "decide", "checks", "a rejected observation counts as fresh",
      "fresh = [o for o in mine if o.accepted and o not in far]",
      "fresh = [o for o in mine if o not in far]"),
    M("P5", "decide", "checks", "a pair imaged far from its target commands it",
      "far = [o for o in mine if _imaged_from_m(o, target) > radius_m]", "far = []"),
    M("P6", "results", "checks", "exit 0 with a rejected observation",
      "              and all(o.accepted or self.verification_only(o) for o in self.observations)\n",
      ""),
    M("P7", "decide", "command", "fresh command not seeded by the imaged joints",
      "command = correct(target, correction, arm, config, seed_joints=m.joints_rad,",
      "command = correct(target, correction, arm, config, seed_joints=None,"),
    M("P8", "decide", "command", "fresh command without the pair's gravity",
      "gravity=m.gravity, source=\"fresh\"", "gravity=None, source=\"fresh\""),
    M("P9", "decide", "command", "the farthest observation commands the target",
      "float(np.linalg.norm(o.measurement.kinematic_position_m - target.position)),\n"
      "            -o.measurement.sclk_s))",
      "-float(np.linalg.norm(o.measurement.kinematic_position_m - target.position)),\n"
      "            -o.measurement.sclk_s))"),
    M("P10", "decide", "checks", "vicinity neighbours from the same sol too",
      "cfg.vicinity_radius_m, before_sol=sol, limit=cfg.vicinity_max_neighbours)",
      "cfg.vicinity_radius_m, before_sol=sol + 1, limit=cfg.vicinity_max_neighbours)"),
    # --- epec-review --------------------------------------------------------------------
    M("R1", "review_file", "checks", "command point tolerance x1e4",
      "error_m <= COMMAND_POINT_TOLERANCE_M", "error_m <= 1e4 * COMMAND_POINT_TOLERANCE_M"),
    M("R2", "review_file", "checks", "command point compared with itself",
      "expected = vec(doc.designated_position_m) + vec(doc.correction.correction_m)",
      "expected = vec(doc.command.position_m)"),
    M("R3", "review_file", "checks", "review IK consistency against the designated point",
      "return check_ik_consistency(arm, doc.command.joints_rad, doc.command.position_m,",
      "return check_ik_consistency(arm, doc.command.joints_rad, doc.designated_position_m,"),
    M("R4", "review_file", "checks", "review IK consistency without sag",
      "doc.command.approach, doc.tool, doc.command.gravity,",
      "doc.command.approach, doc.tool, None,"),
    M("R5", "review_file", "checks", "review drops the joint limits",
      "            check_joint_limits(arm, doc.command.joints_rad),\n", ""),
    M("R6", "review_file", "checks", "review drops the correction magnitude",
      "            check_correction_magnitude(doc.correction.correction_m, config.checks)]",
      "            ]"),
    M("R7", "review_vicinity", "checks", "review passes no neighbours to vicinity",
      "vicinity = check_vicinity(doc.correction.correction_m, neighbours, config.checks,",
      "vicinity = check_vicinity(doc.correction.correction_m, [], config.checks,"),
    M("R8", "review_run", "checks", "an edited file passes the digest",
      'digest_check = Check("digest", False, None, None, exc.reason)',
      'digest_check = Check("digest", True, None, None, exc.reason)'),
    M("R9", "review_file", "checks", "failed recorded checks ignored",
      "bad = [c for c in doc.checks if c.passed is False]", "bad = []"),
    M("R10", "review_vicinity", "checks", "vicinity judged at the command point",
      "        return tuple(record.kinematic_position_m)",
      "        return tuple(doc.command.position_m)"),
    M("R11", "review_result", "checks", "no history: vicinity passes",
      'Check(c.name, False, None, c.limit, f"history {history} not found',
      'Check(c.name, True, None, c.limit, f"history {history} not found'),
    M("R12", "review_approval", "checks", "approval allowed when the file names no preparer",
      "    if prepared_by is None:\n        return (\"the uplink does not say who prepared it",
      "    if prepared_by is None:\n        return None\n"
      "        return (\"the uplink does not say who prepared it"),
    M("R13", "review_placement", "checks",
      "no history: a radius its covariance does not give passes",
      "return Check(check.name, check.passed and agrees, radius, limit,",
      "return Check(check.name, check.passed, radius, limit,"),
    M("R14", "review_placement", "checks", "re-derivation from products of another sha256",
      "        if product.sha256 != sha256:", "        if False:"),
    # --- the history's hash chain -------------------------------------------------------
    M("H1", "chain", "checks", "rows of a sol with no chain entry not flagged",
      "            if now != EMPTY_ROWS_SHA256:", "            if False:"),
    # --- the command ledger -------------------------------------------------------------
    M("L1", "ledger", "checks", "a rerun that rejects a target leaves its command current",
      'f"AND state IN {_sql_list(_WITHDRAWABLE)} ORDER BY target_id"',
      "\"AND state IN ('none') ORDER BY target_id\""),
    M("L2", "ledger", "checks", "a rerun replaces a command that left the ground",
      "        if held is not None and held[0] != row[\"digest\"]:", "        if False:"),
    M("L3", "ledger", "checks", "a rerun supersedes no approved command",
      "        if earlier is not None and earlier[0] != digest:",
      "        if earlier is not None and earlier[0] != digest and earlier[1] != 'approved':"),
    M("L4", "ledger", "checks", "a verification credits commands by digest order alone",
      "    return 4 if state is None else _VERIFICATION_RANK.get(state[0], 4)",
      "    return 4"),
    M("L5", "ledger", "checks", "a command issued again keeps its void approvals",
      '            conn.execute("DELETE FROM approvals WHERE digest = ?", (digest,))',
      "            pass"),
    M("L6", "ledger", "command", "a revoked command made again is issued (its file written)",
      '        elif row["digest"] in revoked:', "        elif False:"),
    M("L7", "ledger", "checks", "a command never marked uplinked verified without a warning",
      "            if state not in ON_BOARD:               # the rover ran it: who sent it?",
      "            if False:"),
    # --- uplink files -------------------------------------------------------------------
    M("U1", "uplink_digest", "checks", "digest mismatch not raised",
      "    if trailer_line(content)[1] != recorded:\n        raise TamperError",
      "    if False:\n        raise TamperError"),
    M("U2", "uplink_schema", "checks", "non-canonical file accepted",
      "        if _content_bytes(model) != content:", "        if False:"),
    # --- the detector -------------------------------------------------------------------
    M("F1", "detect", "detector", "best match on the window border accepted",
      "    if at_window_edge:\n        reasons.append", "    if False:\n        reasons.append"),
    # (F2, the detector ignoring its score threshold, is C8 now: detect_ring's reasons come
    # from the same DetectorConfig.judge_metrics as check_detection's checks)
    # (F3, the sign of the range search's parabola, went with that search: the range is
    # fitted with the edges now, fiducial/edges.py)
    M("F4", "detect", "detector", "no re-projection at the detected position",
      "    for _ in range(reproject_iterations):", "    for _ in range(0):"),
    M("F5", "search", "detector", "sub-pixel vertex sign",
      "vy = (cxy * cx - 2 * cxx * cy) / determinant",
      "vy = (cxy * cx - 2 * cxx * cy) / -determinant"),
    # --- the calibration (SPEC §8) -------------------------------------------------------
    M("K1", "cal_calibrated", "checks", "consistency limit with 1 degree of freedom instead of 3",
      "chi2_quantile(1 - false_alarm_p, 3)", "chi2_quantile(1 - false_alarm_p, 1)"),
    M("K2", "cal_fit", "calibration", "covariance never inflated by the residual variance",
      "    s2 = max(1.0, float(np.sum(w * r * r)) / dof)", "    s2 = 1.0"),
    M("K3", "cal_fit", "calibration", "prior rows dropped from the covariance",
      "normal = jb.T @ (w[:, None] * jb) + np.eye(basis.shape[1])",
      "normal = jb.T @ (w[:, None] * jb)"),
    M("K4", "cal_fit", "calibration", "max_heldout_rms_px ignored",
      "    if heldout.rms_px > config.max_heldout_rms_px:", "    if False:"),
    M("K5", "cal_data", "calibration", "--to-sol excluded (off by one)",
      "history.observations(vehicle, from_sol, to_sol)",
      "history.observations(vehicle, from_sol, None if to_sol is None else to_sol - 1)"),
    # --- the stated uncertainty -----------------------------------------------------------
    M("S1", "unc_detection", "uncertainty", "ray-gap inflation limit with 3 degrees of freedom",
      "GAP_CHI2_LIMIT = chi2_quantile(0.95, 1)", "GAP_CHI2_LIMIT = chi2_quantile(0.95, 3)"),
    M("S2", "unc_evidence", "uncertainty", "correction-evidence limit at 99 % instead of 99.9 %",
      "CORRECTION_CHI2_LIMIT = chi2_quantile(0.999, 3)",
      "CORRECTION_CHI2_LIMIT = chi2_quantile(0.99, 3)"),
    # --- drift ----------------------------------------------------------------------------
    M("T1", "trend", "trend", "CUSUM decision interval doubled",
      "    h = config.decision_sigmas", "    h = 2 * config.decision_sigmas"),
    M("T2", "trend", "trend", "CUSUM allowance halved",
      "config.drift_threshold_m / (2.0 * sigma)", "config.drift_threshold_m / (4.0 * sigma)"),
]

#: The survivors of the first run (2026-12-15, 49/59 killed) and the test written to kill
#: each (all in tests/e2e/test_enforcement.py).
FIRST_SURVIVORS = {
    "E4": "test_the_command_stays_on_the_imaged_branch",
    "E5": "test_the_command_carries_the_gravity_sag_of_its_pair",
    "E7": "test_a_correction_from_history_is_held_to_the_magnitude_limit",
    "C19": "tests/test_checks.py::test_earlier_corrections_near_are_of_earlier_sols_only "
           "(the pipeline's batched query no longer goes through checks.py; review's does)",
    "P6": "test_one_rejected_observation_makes_the_sol_exit_1",
    "P8": "test_the_command_carries_the_gravity_sag_of_its_pair",
    "P9": "test_the_nearest_observation_commands_its_target",
    "R9": "test_review_enforces_the_recorded_checks",
    "F1": "test_a_ring_on_the_border_of_the_search_window_is_refused",
}

#: Issue 28: hand-made mutants of the newer code that survived every test of their concept,
#: and the behaviour test written to kill each.
SECOND_SURVIVORS = {
    "H1": "tests/history/test_chain.py::test_rows_of_a_sol_without_a_chain_entry_are_named",
    "R12": "tests/cli/test_review.py::test_an_uplink_that_names_no_preparer_cannot_be_approved",
    "R13": "tests/cli/test_review.py::"
           "test_without_a_history_the_stated_radius_must_match_the_files_covariance",
    "R14": "tests/cli/test_review.py::"
           "test_a_product_replaced_after_it_was_hashed_is_not_re_derived_from (the "
           "archive's lookup by sha256 now refuses a product replaced before the review)",
    "K1": "tests/calibration/test_calibrated.py::"
          "test_the_consistency_limit_has_three_degrees_of_freedom",
    "K2": "tests/calibration/test_fit.py::"
          "test_residuals_larger_than_the_stated_sigmas_inflate_the_covariance",
    "K3": "tests/calibration/test_fit.py::test_the_covariance_combines_the_data_with_the_prior",
    "K4": "tests/calibration/test_fit.py::test_a_held_out_rms_above_the_limit_is_not_usable",
    "K5": "tests/cli/test_calibrate.py::test_the_sol_window_includes_both_ends",
    "S1": "tests/uncertainty/test_uncertainty.py::test_gap_inflation_rule",
    "S2": "tests/uncertainty/test_uncertainty.py::"
          "test_a_correction_the_prior_does_not_explain_is_not_used",
}

IGNORE = shutil.ignore_patterns(".venv", ".git", "__pycache__", ".pytest_cache", "demo-out",
                                "epec-out", "*.egg-info", ".ruff_cache")


def _pytest(tree: Path, tests, timeout_s: float) -> tuple[int, float]:
    env = dict(os.environ, PYTHONPATH=str(tree), EPEC_SHARED=str(SHARED),
               PYTHONDONTWRITEBYTECODE="1")
    start = time.perf_counter()
    try:
        code = subprocess.call(
            [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests],
            cwd=tree, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            timeout=timeout_s)
    except subprocess.TimeoutExpired:
        code = -1                       # a mutant that hangs the tests is caught too
    return code, time.perf_counter() - start


def _check_table(mutants) -> None:
    """Every old snippet occurs exactly once in its file (else the table is stale)."""
    stale = []
    for m in mutants:
        count = (REPO / FILES[m.file]).read_text(encoding="utf-8").count(m.old)
        if count != 1:
            stale.append(f"{m.id}: {FILES[m.file]} holds the old snippet {count} times")
    if stale:
        raise SystemExit("stale mutant table:\n  " + "\n  ".join(stale))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", metavar="ID", help="run only these mutants")
    parser.add_argument("--list", action="store_true", help="list the mutants and stop")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds per mutant")
    parser.add_argument("--killers", action="store_true",
                        help="run only the test recorded as killing each mutant (the "
                             "survivor tables), not all the tests of its file")
    args = parser.parse_args()
    mutants = [m for m in MUTANTS if not args.only or m.id in args.only]
    _check_table(mutants)
    if args.list:
        for m in mutants:
            print(f"{m.id:4} {FILES[m.file]:34} {m.area:8} {m.what}")
        return 0

    with tempfile.TemporaryDirectory(prefix="epec-mutants-") as tmp:
        tree = Path(tmp) / "tree"
        shutil.copytree(REPO, tree, ignore=IGNORE)
        probe = subprocess.run(
            [sys.executable, "-c", "import epec_ground; print(epec_ground.__file__)"],
            cwd=tree, env=dict(os.environ, PYTHONPATH=str(tree)), capture_output=True,
            text=True, check=True).stdout.strip()
        if not probe.startswith(str(tree)):
            raise SystemExit(f"the copy does not import its own epec_ground ({probe})")
        def tests_of(m):
            if args.killers and m.id in SECOND_SURVIVORS:
                return (SECOND_SURVIVORS[m.id],)
            return TESTS[m.file]

        needed = sorted({t for m in mutants for t in tests_of(m)})
        code, seconds = _pytest(tree, needed, args.timeout * 4)
        if code != 0:
            raise SystemExit(f"the unmutated tree fails its tests (exit {code}): {needed}")
        print(f"baseline: {len(needed)} test files pass ({seconds:.0f} s)", flush=True)

        rows, survivors = [], []
        for m in mutants:
            path = tree / FILES[m.file]
            original = path.read_text(encoding="utf-8")
            path.write_text(original.replace(m.old, m.new, 1), encoding="utf-8")
            try:
                code, seconds = _pytest(tree, tests_of(m), args.timeout)
            finally:
                path.write_text(original, encoding="utf-8")
            killed = code != 0
            if not killed:
                survivors.append(m)
            outcome = "killed" if killed else "SURVIVED"
            print(f"{m.id:4} {outcome:8} {seconds:5.0f} s  {FILES[m.file]}: {m.what}", flush=True)
            rows.append([m.id, f"`{FILES[m.file]}`", m.area, m.what, outcome])

    killed = len(rows) - len(survivors)
    goal = [m for m in survivors if m.area in ("checks", "command")]
    summary = (f"Score: {killed}/{len(rows)} mutants killed"
               + (f"; survivors: {', '.join(m.id for m in survivors)}" if survivors else "")
               + (f"; {len(goal)} in the checks or the command arithmetic" if goal else
                  "; none in the checks or the command arithmetic"))
    print(summary)
    if not args.only and not args.killers:
        body = (
            "Hand-written mutants (one deliberate bug each: `benchmarks/mutants.py` lists the "
            "file, the old and the new snippet) applied one at a time to a copy of the tree; "
            "the tests of that file (`TESTS` in the script) run against it; killed = they "
            "fail. Goal: no survivor among the checks and the command arithmetic.\n\n"
            + markdown_table(["id", "file", "area", "mutant", "outcome"], rows)
            + f"\n\n{summary}.\n\nThe first run left {len(FIRST_SURVIVORS)} survivors; the "
            "test that now kills each: "
            + "; ".join(f"{k}: {v}" for k, v in FIRST_SURVIVORS.items()) + ".\n\n"
            f"Issue 28 added {len(SECOND_SURVIVORS)} mutants of the newer code (the history "
            "chain, review, calibration, uncertainty) that survived every test of their "
            "concept; the test that now kills each: "
            + "; ".join(f"{k}: `{v}`" for k, v in SECOND_SURVIVORS.items()) + "."
        )
        write_section("mutants", "Mutation testing (make mutants)",
                      "make mutants", body)
    return 0 if not goal else 1


if __name__ == "__main__":
    raise SystemExit(main())
