"""Every check of an uplink before it goes out (SPEC §5), and its verdict.

A map of the package, in the order a review runs:

``run.py``
    :func:`review_uplink` (one file's checks and diff) and :func:`review_command`
    (``epec-review``'s judgement: the mission's configuration, the no-history policy, the
    command ledger, the approval).
``file.py``
    Checks from the file itself and the arm model (recorded checks, command point, tool,
    IK consistency, joint limits, correction magnitude, file name).
``history.py``
    Checks from the mission history: the command re-derived from what ``epec-correct``
    recorded (issued, observation, designated point, gravity, joint branch, hash chain).
``vicinity.py``
    The vicinity check against earlier corrections nearby (paper §6).
``placement.py``
    The stated placement uncertainty re-derived from the observation's products.
``diff.py``
    The command against a baseline (``--against``, or the last approved one nearby).
``approval.py``
    ``<uplink>.approval.yaml`` written and recorded, two people per command.
``result.py``
    :class:`ReviewResult`: the verdict, the no-history policy and the JSON.
``calibration.py``
    The checks of a command made with a calibration: its file (``check_calibration``:
    the one named and recorded, the correction re-derived from it) and its vicinity through
    the calibration (``review_vicinity``), as ``epec-correct`` judged it.
"""

from epec_ground.review.approval import Approval, approval_path_for, approval_refusal, approve
from epec_ground.review.diff import CheckChange, CommandDiff, check_changes, diff_commands
from epec_ground.review.result import ReviewResult
from epec_ground.review.run import command_checks, review_command, review_uplink
from epec_ground.review.vicinity import vicinity_point_m

__all__ = ["Approval", "CheckChange", "CommandDiff", "ReviewResult", "approval_path_for",
           "approval_refusal", "approve", "check_changes", "command_checks", "diff_commands",
           "review_command", "review_uplink", "vicinity_point_m"]
