"""Review's checks of a correction against the mission history around it (paper §6).

``vicinity``
    The correction agrees with earlier corrections in the same workspace vicinity, from the
    history, leaving out the uplink's own observation and later sols; a command made through
    a calibration is compared like with like, as ``epec-correct`` judged it
    (``review.calibration.review_vicinity``).
``history_chain``
    The hash chain of every sol that comparison read (:func:`~.history.check_history_chain`).
"""

from __future__ import annotations

from typing import Any

from epec_ground.checks import Check, check_vicinity, earlier_corrections_near
from epec_ground.config import EpecConfig
from epec_ground.history import History
from epec_ground.review.history import check_history_chain, recorded_observation
from epec_ground.uplink import UplinkDocument


def vicinity_point_m(doc: UplinkDocument, history: History | None) -> tuple[float, ...]:
    """Where the vicinity of a correction is judged: the kinematic fiducial position of the
    observation it was measured from (what ``epec-correct`` compared, paper §6), looked up in
    the history; the command point when the history does not hold that observation."""
    record = recorded_observation(doc, history)
    if record is not None:
        return tuple(record.kinematic_position_m)
    return tuple(doc.command.position_m)


def vicinity_checks(doc: UplinkDocument, arm: Any, config: EpecConfig,
                    history: History | None) -> list[Check]:
    """``vicinity`` and ``history_chain``. Only the recorded observation the correction came
    from is left out, at the sol the history records: the file cannot switch its own
    vicinity check off (issue 13)."""
    record = history.uplink(doc.digest) if history is not None else None
    observation = recorded_observation(doc, history)
    before_sol = doc.sol if record is None else record.sol
    neighbours = earlier_corrections_near(
        history, doc.vehicle, vicinity_point_m(doc, history), before_sol=before_sol,
        exclude_product_ids=() if observation is None else (
            observation.left_product_id, observation.right_product_id), cfg=config.checks)
    if (doc.calibration is not None and history is not None
            and doc.correction.source != "history"):   # as epec-correct judged it
        from epec_ground.review.calibration import review_vicinity

        vicinity = review_vicinity(doc, arm, config, history, neighbours)
    else:   # a history fallback's correction is an earlier nominal one: compared as such
        vicinity = check_vicinity(doc.correction.correction_m, neighbours, config.checks,
                                  too_few_is_na=history is not None)
    if history is None:
        vicinity = Check(vicinity.name, vicinity.passed, vicinity.value, vicinity.limit,
                         "no history given")
    return [vicinity, check_history_chain(doc, history, neighbours, before_sol)]


__all__ = ["vicinity_checks", "vicinity_point_m"]
