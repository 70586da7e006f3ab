"""Stage 2a of a sol: the decisions, from the measurements and a sol context (no I/O).

:func:`gather_context` reads the history ONCE at the start of the sol (earlier sols only:
vicinity neighbours of every pair, the earlier uplinks of every candidate target, the
nearest earlier corrections of every target for the history fallback); :func:`decide` then
gives every pair its checks, target and verification (paper §6, Table IV) and every target
its command (paper §3.4), without touching the history or the disk.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from epec_ground.base.errors import EpecError
from epec_ground.calibration.correction import (
    calibrated_models,
    check_vicinity_calibrated,
    fallback_command_correction,
    fresh_command_correction,
    measurement_residual_m,
    neighbour_records,
    sol_consistency_of,
)
from epec_ground.calibration.selection import (
    calibration_file,
    calibration_warnings,
    recorded_calibration,
)
from epec_ground.checks import Check, check_vicinity
from epec_ground.config import EpecConfig
from epec_ground.downlink.targets import Association, Target, associate_pairs
from epec_ground.epec import Command, correct, joints_match, verify
from epec_ground.history import CorrectionNeighbour, History, ObservationRecord, UplinkRecord
from epec_ground.history.ledger import verification_rank
from epec_ground.pipeline.results import (
    COMMAND_SIDE_CHECKS,
    Observation,
    PairResult,
    SolMeasurements,
)
from epec_ground.uncertainty import state_uncertainty

_TRUSTED_FOR_VERIFICATION = ("detected_left", "detected_right", "ray_gap")


@dataclass(frozen=True)
class SolContext:
    """What the history says about one sol, read before any decision (earlier sols only).

    ``history`` is False without a history; ``neighbours[i]`` are the vicinity neighbours
    of pair ``i``; ``uplinks`` the earlier uplinks of the candidate targets (the sol's and
    those of earlier observations); ``fallback[j]`` the earlier corrections within
    ``correction.history_fallback_radius_m`` of target ``j`` (None: no fallback allowed);
    ``records`` recorded observations by product ids: of each target's nearest earlier
    correction (a history fallback states its detection noise from it) and, when a
    calibration is configured, of the vicinity neighbours (its vicinity check compares
    their residuals through the calibration,
    :func:`~epec_ground.calibration.correction.check_vicinity_calibrated`); ``cameras`` the
    nominal camera models (by digest) the fallbacks' records name."""

    history: bool
    neighbours: tuple[tuple[CorrectionNeighbour, ...], ...]
    uplinks: tuple[UplinkRecord, ...]
    fallback: tuple[tuple[CorrectionNeighbour, ...], ...] | None
    records: Mapping[tuple[str, str], ObservationRecord] = field(default_factory=dict)
    cameras: Mapping[str, Any] = field(default_factory=dict)
    #: Lines a person should read about the sol: a reprocessing run (an older sol than
    #: the history's newest), a calibration that is old or misses newer observations.
    notes: tuple[str, ...] = ()
    #: The ledger's preference among ``uplinks`` (digest -> ``ledger.verification_rank``):
    #: of two commands at the same joints (a rerun's), the one that left the ground is the
    #: one the rover executed.
    uplink_ranks: Mapping[str, int] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class TargetDecision:
    """What to do for one target: the command (None: none), the observation that seeded
    it (its products are the uplink's inputs), its pairs' product ids and the reasons."""

    target: Target
    command: Command | None
    seed: Observation | None
    observations: tuple[str, ...]
    reasons: tuple[str, ...]
    #: A verification pair imaged the executed command: its final error (Table IV), and
    #: whether the command is a re-correction (final error above the threshold).
    verified_final_error_m: float | None = None
    recorrection: dict | None = None


@dataclass(frozen=True, eq=False)
class SolDecision:
    observations: tuple[Observation, ...]
    targets: tuple[TargetDecision, ...]
    notes: tuple[str, ...] = ()
    #: ``(calibration id, SolConsistency)``: the sol-level consistency test of the sol's
    #: pairs against the calibration (:func:`sol_consistency_test`), when one ran.
    calibration_tests: tuple[tuple[str, Any], ...] = ()


def _targets(sm: SolMeasurements) -> tuple[Target, ...]:
    return tuple(sm.targets.targets) if sm.targets else ()


def gather_context(history: History | None, sm: SolMeasurements,
                   config: EpecConfig, *, newest_sol: int | None | bool = False) -> SolContext:
    """Every history read of the sol, in one place (before anything of the sol is written):
    a handful of queries for the whole sol, never one per pair (a network round trip each
    on PostgreSQL, issue 25).

    The hash chain must hold for every earlier sol of the vehicle (the range the vicinity,
    fallback and uplink queries read, rows deleted from it included: issue 26), and a
    calibration must be the file the history recorded under its id (``InputError``
    otherwise). ``newest_sol``: the vehicle's newest sol in the history before this run
    (``process_sols`` reads it once per vehicle; False: read it here); an older sol is a
    reprocessing run, said in ``notes``."""
    if history is None:
        return SolContext(False, tuple(() for _ in sm.pairs), (), None)
    neighbours = earlier_corrections_near_pairs(history, sm, config)
    candidate_ids = {t.id for t in _targets(sm)} | history.target_ids(sm.vehicle,
                                                                        before_sol=sm.sol)
    uplinks = _imaged_uplinks(history, sm, candidate_ids, config)
    fallback = None
    if config.correction.allow_history_fallback:
        fallback = tuple(tuple(group) for group in history.corrections_near_many(
            sm.vehicle, [(tuple(t.position), ()) for t in _targets(sm)],
            config.correction.history_fallback_radius_m, before_sol=sm.sol))
    # The hash chain, for every earlier sol the queries above read (issues 13 and 26): all
    # of them, not only the sols of the rows that came back (a deleted neighbour is none).
    relied = history.sols_between(sm.vehicle, to_sol=sm.sol - 1)
    relied |= {(sm.vehicle, n.sol) for group in (*neighbours, *(fallback or ())) for n in group}
    relied |= {(u.vehicle, u.sol) for u in uplinks}
    history.require_intact(relied)
    notes = []
    newest = history.latest_sol(sm.vehicle) if newest_sol is False else newest_sol
    if newest is not None and newest > sm.sol:
        notes.append(f"{sm.vehicle} sol {sm.sol}: a reprocessing run (the history's newest "
                     f"{sm.vehicle} sol is {newest}): its checks compare with sols before "
                     f"{sm.sol} only")
    doc = calibration_file(config, sm.vehicle)
    if doc is not None:   # SPEC §8: the file the history recorded, and how current it is
        recorded_calibration(doc, history)
        notes += [f"{sm.vehicle} sol {sm.sol}: warning: {line}"
                  for line in calibration_warnings(doc, history, sm.sol, config)]
    groups = [group[:1] for group in fallback or ()]    # the fallback's earlier correction
    if config.calibration.path:
        groups += list(neighbours)
    records = neighbour_records(history, sm.vehicle, groups) if groups else {}
    cameras = _recorded_cameras(history, [records.get((g[0].left_product_id,
                                                       g[0].right_product_id))
                                          for g in fallback or () if g])
    ranks = {u.digest: verification_rank(history.command_state(u.digest)) for u in uplinks}
    return SolContext(True, neighbours, uplinks, fallback, records, cameras, tuple(notes),
                      ranks)


def _imaged_uplinks(history: History, sm: SolMeasurements, candidate_ids: set[str],
                    config: EpecConfig) -> tuple[UplinkRecord, ...]:
    """The earlier uplinks of the candidate targets whose joints some pair of the sol was
    imaged at (``epec.joints_match``; what ``_earlier_uplink`` chooses from), oldest first:
    the joints of every candidate are read (one query), the whole records of the matching
    ones only; the sols of the others are neither read nor relied on."""
    light = history.uplink_joints_for_targets(sm.vehicle, candidate_ids, before_sol=sm.sol)
    joints = [np.asarray(pr.measurement.joints_rad, dtype=float).reshape(5)
              for pr in sm.pairs if pr.measurement.joints_rad is not None]
    if not light or not joints:
        return ()
    tol = config.correction.verification_joint_tolerance_rad
    recorded = np.array([j for _d, _s, j in light], dtype=float).reshape(len(light), 5)
    matched = np.zeros(len(light), dtype=bool)
    for pair_joints in joints:
        matched |= np.all(np.abs(recorded - pair_joints) <= tol, axis=1)
    return tuple(history.uplinks_by_digests(light[i][0] for i in np.flatnonzero(matched)))


def earlier_corrections_near_pairs(history: History, sm: SolMeasurements,
                                   config: EpecConfig) -> tuple[tuple, ...]:
    """``checks.earlier_corrections_near`` of every pair of the sol, batched: the accepted
    corrections of earlier sols within ``checks.vicinity_radius_m`` of each pair's kinematic
    position (its own products left out), nearest first, at most
    ``checks.vicinity_max_neighbours``; pairs grouped by (vehicle, sol), one batch each."""
    cfg = config.checks
    out: list[tuple] = [()] * len(sm.pairs)
    groups: dict[tuple[str, int], list[int]] = {}
    for index, pr in enumerate(sm.pairs):
        groups.setdefault((pr.measurement.vehicle, int(pr.measurement.sol)), []).append(index)
    for (vehicle, sol), indices in groups.items():
        found = history.corrections_near_many(
            vehicle, [(tuple(float(v) for v in sm.pairs[i].measurement.kinematic_position_m),
                       tuple(sm.pairs[i].measurement.product_ids)) for i in indices],
            cfg.vicinity_radius_m, before_sol=sol, limit=cfg.vicinity_max_neighbours)
        for index, group in zip(indices, found):
            out[index] = tuple(group)
    return tuple(out)


def _recorded_cameras(history: History, records) -> dict[str, Any]:
    """The camera models the records name (``*_camera_sha256``), by digest."""
    shas = {s for r in records if r is not None
            for s in (r.left_camera_sha256, r.right_camera_sha256) if s}
    return {sha: model for sha in shas if (model := history.camera(sha)) is not None}


def _earlier_uplink(m, uplinks: Sequence[UplinkRecord], config: EpecConfig,
                    ranks: Mapping[str, int]):
    """The earlier uplink whose joints the arm was imaged at: latest sol first, then the
    ledger's preference (``ranks``: the command that left the ground before an approved,
    prepared or superseded one at the same joints), then the nearest joints."""
    tol = config.correction.verification_joint_tolerance_rad
    found = [(-int(u.sol), ranks.get(u.digest, verification_rank(None)),
              float(np.max(np.abs(np.asarray(u.joints_rad) - m.joints_rad))),
              u.target_id, u.digest, u)
             for u in uplinks if joints_match(u.joints_rad, m.joints_rad, tol)]
    return min(found, key=lambda row: row[:5])[-1] if found else None


def _vicinity(pr: PairResult, neighbours, context: SolContext, arm, config,
              calibration=None) -> Check:
    """The vicinity check of a pair (paper §6): its nominal correction against the earlier
    nominal ones; through the calibration when one is used (what is commanded then),
    like with like (:func:`~epec_ground.calibration.correction.check_vicinity_calibrated`)."""
    cal = _calibrated(calibration, arm, pr)
    if cal is None:
        return check_vicinity(pr.measurement.correction_m, neighbours, config.checks)
    return check_vicinity_calibrated(cal, measurement_residual_m(cal, pr.measurement, config),
                                     neighbours, context.records, config)


def _observation(pr: PairResult, neighbours, context: SolContext, target_id: str | None,
                 config, arm=None, calibration=None):
    """One pair's final status: the vicinity check, its target and its verification."""
    m = pr.measurement.with_checks(_vicinity(pr, neighbours, context, arm, config,
                                             calibration))
    verification = problem = None
    uplink = _earlier_uplink(m, context.uplinks, config, context.uplink_ranks)
    if uplink is not None:
        trusted = all(c.passed for c in m.checks if c.name in _TRUSTED_FOR_VERIFICATION)
        if trusted and m.vision_position_m is not None:
            verification = verify(m, uplink, pr.left_model, pr.right_model)
        else:
            problem = (f"verification of target {uplink.target_id} (uplinked on sol "
                       f"{uplink.sol}) not possible: fiducial not reliably detected")
        if target_id is None:
            target_id = uplink.target_id
    return Observation(pr, m, target_id, verification, problem, tuple(neighbours))


def decide(sm: SolMeasurements, context: SolContext, arm, config: EpecConfig) -> SolDecision:
    """Every pair's observation, then every target's command (no side effects)."""
    targets = _targets(sm)
    association = associate_pairs(
        [(pr.measurement.product_ids, pr.measurement.kinematic_position_m) for pr in sm.pairs],
        targets, config.pairing.association_radius_m, config.pairing.association_margin_m)
    calibration = calibration_file(config, sm.vehicle)
    observations = tuple(_observation(pr, near, context, target_id, config, arm, calibration)
                         for pr, near, target_id in zip(sm.pairs, context.neighbours,
                                                        association.target_ids, strict=True))
    gravity = next((o.measurement.gravity for o in observations
                    if o.measurement.gravity is not None), None)
    fallback = context.fallback if context.fallback is not None else (None,) * len(targets)
    evidence = sol_evidence(observations, calibration, arm, config)
    return SolDecision(observations, tuple(
        decide_target(t, observations, near, context.history, arm, config, sol_gravity=gravity,
                      association=association, calibration=calibration,
                      records=context.records, cameras=context.cameras, evidence=evidence)
        for t, near in zip(targets, fallback, strict=True)), context.notes,
        () if evidence.test is None else ((calibration.id, evidence.test),))


@dataclass(frozen=True)
class SolEvidence:
    """What the sol's own pairs say of the calibration its commands go through, found once
    a sol: ``test`` the sol-level consistency test (:func:`sol_consistency_test`; None
    without a calibration or two trusted pairs); ``contradicted`` the pairs against it
    (:func:`calibration_contradictions`, only where a command from the calibration alone
    may be made: ``correction.allow_calibration_fallback``)."""

    test: Any = None
    contradicted: tuple[str, ...] = ()


def sol_evidence(observations: Sequence[Observation], calibration, arm,
                 config: EpecConfig) -> SolEvidence:
    """The sol's :class:`SolEvidence` against ``calibration`` (empty without one)."""
    if calibration is None:
        return SolEvidence()
    return SolEvidence(
        sol_consistency_test(observations, calibration, arm, config),
        calibration_contradictions(observations, calibration, arm, config)
        if config.correction.allow_calibration_fallback else ())


def sol_consistency_test(observations: Sequence[Observation], calibration, arm,
                         config: EpecConfig):
    """The sol-level consistency test of the calibration (issue 29 item 2,
    :func:`~epec_ground.calibration.correction.sol_consistency_of`) over the sol's pairs
    whose detections are trusted (only command-side checks failed: a bad detection is no
    evidence about the hardware); None without a calibration or two such pairs."""
    if calibration is None:
        return None
    pooled = [o.pair for o in observations if o.measurement.correction_m is not None
              and {c.name for c in o.measurement.checks if c.passed is False}
              <= COMMAND_SIDE_CHECKS]
    return sol_consistency_of(calibration, pooled, arm, config)


def _imaged_from_m(o: Observation, target: Target) -> float:
    """Distance from the kinematic fiducial position of an observation to a target."""
    return float(np.linalg.norm(o.measurement.kinematic_position_m - target.position))


def _fallback_command(target: Target, fallback, mine, observations, has_history: bool, arm,
                      config: EpecConfig, *, sol_gravity, calibration, records, cameras,
                      evidence: SolEvidence = SolEvidence()):
    """A target without a fresh observation: its command from the calibration alone
    (``correction.allow_calibration_fallback``), else from the nearest earlier correction
    in ``fallback``, else none; ``(command or None, reasons)``."""
    if calibration is not None and config.correction.allow_calibration_fallback:
        return _calibration_command(target, calibration, mine, arm, config,
                                    sol_gravity=sol_gravity, evidence=evidence), []
    # the mission asked for the calibration fallback and the run has no calibration
    unmet = ["no calibration fallback: correction.allow_calibration_fallback without a "
             "calibration (--calibration)"] if config.correction.allow_calibration_fallback \
        else []
    if fallback is None:
        return None, unmet + ["history fallback disabled (correction.allow_history_fallback)"
                              if has_history else "no history"]
    command = _history_command(target, fallback, mine, arm, config, sol_gravity=sol_gravity)
    if command is None:
        return None, unmet + [f"no earlier correction within "
                              f"{config.correction.history_fallback_radius_m:g} m"]
    # locality from where the earlier one was measured
    pair = (mine or observations or [None])[0]
    models = (None, None) if pair is None else (pair.pair.left_model,
                                                pair.pair.right_model)
    earlier = fallback[0]
    record = (records or {}).get((earlier.left_product_id,
                                  earlier.right_product_id))
    if record is not None and all(
            s in (cameras or {}) for s in (record.left_camera_sha256,
                                           record.right_camera_sha256)):
        # the cameras the earlier correction was measured with
        models = (cameras[record.left_camera_sha256],
                  cameras[record.right_camera_sha256])
    return state_uncertainty(
        command, arm=arm, config=config, left_model=models[0],
        right_model=models[1],
        imaged_at=(earlier.kinematic_position_m, earlier.correction_m),
        imaged_record=record), []


def decide_target(target: Target, observations: Sequence[Observation],
                  fallback: Sequence[CorrectionNeighbour] | None, has_history: bool, arm,
                  config: EpecConfig, *, sol_gravity=None,
                  association: Association | None = None,
                  calibration=None, records=None, cameras=None,
                  evidence: SolEvidence = SolEvidence()) -> TargetDecision:
    """The command for one target: from its nearest accepted observation of the sol, else
    from the nearest earlier correction in ``fallback`` (paper §3: "a previously calculated
    correction vector can be used locally"; None: no fallback), else none, with reasons.
    A target whose association is ambiguous (``association.ambiguous``) gets none. With a
    ``calibration`` (``epec_ground.calibration.correction``) the fresh correction goes through
    the calibrated models, and ``correction.allow_calibration_fallback`` commands a target
    without a fresh observation from the calibration alone. ``records``, ``cameras``:
    recorded observations by product ids and camera models by digest
    (:class:`SolContext`); ``evidence`` what the sol's pairs say of the calibration
    (:class:`SolEvidence`: when it is against it, no command through it is accepted)."""
    radius_m = config.pairing.association_radius_m
    mine = [o for o in observations if o.target_id == target.id]
    ids = tuple(pid for o in mine for pid in o.measurement.product_ids)
    if association is not None and target.id in association.ambiguous:
        return TargetDecision(target, None, None, ids, (association.ambiguous[target.id],))
    # A pair listed under a target but imaged farther from it than the association
    # radius is not local to it (paper §4.2.4): never a command from it.
    far = [o for o in mine if _imaged_from_m(o, target) > radius_m]
    fresh = [o for o in mine if o.accepted and o not in far]
    # A pair imaging the executed command measures its final error even when its own
    # correction fails a command-side check (``Observation.verifies``).
    verifying = [o for o in mine if o not in far and o.verifies
                 and o.verification.target_id == target.id]
    if verifying:     # the arm was imaged at the executed command: a verification sol
        return _verified_target(target, verifying, ids, arm, config, calibration, records,
                                evidence.test)
    reasons = [f"observation {o.measurement.left_product_id}/"
               f"{o.measurement.right_product_id} listed under it was imaged "
               f"{_imaged_from_m(o, target):.3f} m away (more than "
               f"pairing.association_radius_m {radius_m:g} m)" for o in far]
    command = seed = None
    if fresh:
        seed = min(fresh, key=lambda o: (
            float(np.linalg.norm(o.measurement.kinematic_position_m - target.position)),
            -o.measurement.sclk_s))
        command = _fresh_command(target, seed, arm, config, calibration, records, evidence.test)
    else:
        if not mine:
            reasons.append(_no_observation_reason(target, observations, radius_m))
        elif len(far) < len(mine):
            reasons.append("no accepted observation ("
                           + "; ".join(f"{o.measurement.left_product_id}: "
                                       f"{', '.join(o.measurement.reasons)}" for o in mine
                                       if o not in far)
                           + ")")
        command, why = _fallback_command(target, fallback, mine, observations, has_history,
                                         arm, config, sol_gravity=sol_gravity,
                                         calibration=calibration, records=records,
                                         cameras=cameras, evidence=evidence)
        reasons.extend(why)
    if command is not None and not command.accepted:
        reasons.extend(command.reasons)
    return TargetDecision(target, command, seed, ids, tuple(reasons))


def _fresh_command(target: Target, seed: Observation, arm, config: EpecConfig,
                   calibration=None, records=None, sol_test=None) -> Command:
    """The command from the correction ``seed`` measured (paper eq. 5), through the
    calibrated models when there is a ``calibration``, with its uncertainty stated."""
    m = seed.measurement
    correction, checks = m.correction_m, tuple(m.checks)
    if calibration is not None:
        calibrated, more = fresh_command_correction(calibration, target, seed.pair, arm,
                                                    config, neighbours=seed.neighbours,
                                                    records=records, sol=sol_test)
        if calibrated is not None:   # the command's own magnitude and vicinity (issue 29)
            correction = calibrated
            checks = tuple(c for c in checks
                           if c.name not in ("correction_magnitude", "vicinity"))
        checks += tuple(more)
    command = correct(target, correction, arm, config, seed_joints=m.joints_rad,
                      gravity=m.gravity, source="fresh", observations=m.product_ids,
                      extra_checks=checks)
    return state_uncertainty(command, arm=arm, config=config,
                             left_model=seed.pair.left_model,
                             right_model=seed.pair.right_model, measurement=m,
                             calibrated=_calibrated(calibration, arm, seed.pair))


def _verified_target(target: Target, verifying: Sequence[Observation], ids: tuple[str, ...],
                     arm, config: EpecConfig, calibration=None, records=None, sol_test=None
                     ) -> TargetDecision:
    """A target whose executed command a pair imaged (paper Table IV): the decision leads
    with the final error; a new (re-correction) command, from the correction measured at
    the target, only when that error exceeds ``verification.recorrect_threshold_m``."""
    seed = max(verifying, key=lambda o: o.measurement.sclk_s)       # the latest look
    v = seed.verification
    threshold_m = config.verification.recorrect_threshold_m
    final_m = float(v.final_error_norm_m)
    if final_m <= threshold_m:
        return TargetDecision(target, None, seed, ids, (
            f"verified: final error {final_m * 1e3:.2f} mm (command of sol {v.uplink_sol}) "
            f"within verification.recorrect_threshold_m {threshold_m * 1e3:g} mm: no "
            "re-correction",) + _verification_only_note(seed), verified_final_error_m=final_m)
    command = _fresh_command(target, seed, arm, config, calibration, records, sol_test)
    reasons = [f"re-correction: final error {final_m * 1e3:.2f} mm (command of sol "
               f"{v.uplink_sol}) above verification.recorrect_threshold_m "
               f"{threshold_m * 1e3:g} mm"]
    if not command.accepted:
        reasons.extend(command.reasons)
    return TargetDecision(target, command, seed, ids, tuple(reasons),
                          verified_final_error_m=final_m,
                          recorrection={"of_sol": int(v.uplink_sol),
                                        "of_uplink_digest": v.uplink_digest,
                                        "final_error_m": final_m})


def _no_observation_reason(target: Target, observations: Sequence[Observation],
                           radius_m: float) -> str:
    """Why no pair is this target's: the products it lists that formed no pair, then none
    in the sol, or the nearest one's distance and the target it went to (a mistyped
    ``position_m`` reads as a pair far away)."""
    paired = {pid for o in observations
              for pid in (o.measurement.left_product_id, o.measurement.right_product_id)}
    missing = [pid for pid in target.observations if pid not in paired]
    listed = (f"its listed observation{'s' if len(missing) > 1 else ''} {', '.join(missing)} "
              "formed no stereo pair in the sol (unreadable, unpaired or absent: see the "
              "products' own lines); " if missing else "")
    return listed + _nearest_pair_reason(target, observations, radius_m)


def _nearest_pair_reason(target: Target, observations: Sequence[Observation],
                         radius_m: float) -> str:
    """:func:`_no_observation_reason` after the target's own listed products."""
    if not observations:
        return "no observation of this target in the sol (no stereo pair)"
    nearest = min(observations, key=lambda o: _imaged_from_m(o, target))
    m, distance_m = nearest.measurement, _imaged_from_m(nearest, target)
    pair = f"{m.left_product_id}/{m.right_product_id}"
    went = (f" and went to target {nearest.target_id}" if nearest.target_id
            and nearest.target_id != target.id else "")
    if distance_m > radius_m:
        return (f"no observation within pairing.association_radius_m {radius_m:g} m of it: "
                f"the nearest pair {pair} was imaged {distance_m:.3f} m away{went}"
                + (" (is its position_m mistyped?)" if distance_m > 10 * radius_m else ""))
    return (f"no observation of this target: the pair {pair}, imaged "
            f"{distance_m * 1e3:.1f} mm from it{went or ', is not associated with it'}")


def _verification_only_note(o: Observation) -> tuple[str, ...]:
    """Why a rejected pair still verified its target: its correction failed only checks
    that judge it as a command, and nothing is commanded from it."""
    if o.accepted:
        return ()
    failed = [c for c in o.measurement.checks if c.passed is False]
    hint = ("; a command made with a calibration is judged by its nominal correction "
            "without --calibration" if any(c.name == "correction_magnitude" for c in failed)
            else "")
    return (f"its pair {o.measurement.left_product_id}/{o.measurement.right_product_id} is "
            f"used for verification only ({'; '.join(c.reason() for c in failed)}){hint}",)


def _history_command(target: Target, near: Sequence[CorrectionNeighbour],
                     mine: list[Observation], arm, config: EpecConfig, *, sol_gravity=None):
    """A command from the nearest earlier correction, or None when there is none nearby.
    Seeded by the target's own (rejected) pair when there is one; the sag uses the sol's
    gravity (the rover does not move while the arm works)."""
    if not near:
        return None
    n = near[0]
    seed = mine[0].measurement.joints_rad if mine else None
    gravity = mine[0].measurement.gravity if mine else sol_gravity
    used = Check("history_fallback", True, float(n.distance_m),
                 config.correction.history_fallback_radius_m,
                 f"correction of sol {n.sol} ({n.left_product_id}/{n.right_product_id})")
    return correct(target, n.correction_m, arm, config, seed_joints=seed, gravity=gravity,
                   source="history", observations=(n.left_product_id, n.right_product_id),
                   extra_checks=(used,))


#: Failed checks that leave a pair's detection trusted: a correction judged as a command,
#: and the ray gap through the nominal cameras (a calibration may explain it).
_TRUSTED_DETECTION_FAILURES = COMMAND_SIDE_CHECKS | {"ray_gap"}


def calibration_contradictions(observations: Sequence[Observation], calibration, arm,
                               config: EpecConfig) -> tuple[str, ...]:
    """The sol's own evidence against the calibration it is corrected through (issue 29):
    each pair measured in both eyes with the calibration's nominal cameras, its detection
    trusted (no failed check but :data:`_TRUSTED_DETECTION_FAILURES`), whatever became of
    its command, whose correction fails the calibration's own test of one pair (the fresh
    correction against the calibrated prediction, chi-square 3 dof at
    ``checks.calibration_consistency_p``: :func:`sol_consistency_of` of that pair), as
    ``"<left product> Mahalanobis² <value> > <limit>"``. A command from the calibration
    alone would ignore it: :func:`_calibration_command` issues none while there is any."""
    if calibration is None:
        return ()
    found = []
    for o in observations:
        m = o.measurement
        changed = calibration.camera_change(m.camera, (o.pair.left_model, o.pair.right_model),
                                            o.pair.serial_numbers)
        if changed is not None:            # the labels say so, whatever the rings showed
            found.append(f"{m.left_product_id} {changed}")
            continue
        if m.correction_m is None or not {c.name for c in m.checks if c.passed is False} \
                <= _TRUSTED_DETECTION_FAILURES:
            continue
        test = sol_consistency_of(calibration, [o.pair], arm, config, minimum_pairs=1)
        if test is not None and not test.consistent:
            found.append(f"{m.left_product_id} Mahalanobis² {test.mahalanobis2:.1f} > "
                         f"{test.limit2:.1f}")
    return tuple(found)


def _calibration_command(target: Target, calibration, mine: list[Observation], arm,
                         config: EpecConfig, *, sol_gravity=None,
                         evidence: SolEvidence = SolEvidence()) -> Command:
    """A command from the calibration alone (``source: calibration``), seeded and sagged as
    :func:`_history_command`; failing ``calibration_consistency`` when the sol's own pairs
    contradict the calibration (``evidence``: its sol-level test or a pair against it)."""
    seed = mine[0].measurement.joints_rad if mine else None
    gravity = mine[0].measurement.gravity if mine else sol_gravity
    correction, checks = fallback_command_correction(calibration, target, arm, config,
                                                     seed=seed, gravity=gravity,
                                                     sol=evidence.test,
                                                     contradicted=evidence.contradicted)
    if correction is None:
        correction = np.zeros(3)
    command = correct(target, correction, arm, config, seed_joints=seed, gravity=gravity,
                      source="calibration", observations=(), extra_checks=tuple(checks))
    left, right = calibration.nominal_cameras()
    return state_uncertainty(command, arm=arm, config=config,
                             calibrated=_calibrated(calibration, arm, None, (left, right)))


def _calibrated(calibration, arm, pair: PairResult | None, cameras=None):
    """The calibrated models of the pair's (or the given) nominal cameras; None without a
    calibration or when they are not the calibration's nominal models (that command has
    failed its ``calibration_command`` check already)."""
    if calibration is None:
        return None
    left, right = cameras if pair is None else (pair.left_model, pair.right_model)
    try:
        return calibrated_models(calibration, arm, left, right)
    except EpecError:
        return None
