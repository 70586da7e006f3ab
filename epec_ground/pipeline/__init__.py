"""One sol's downlink in, reviewed-ready uplink commands out (paper Figure 2, SPEC §3-§4).

The work is split so that many sols can be reprocessed in parallel with results identical
to a serial run:

- ``measure`` (stage 1, no history): read the products, pair them, read the targets,
  measure every pair (:func:`epec_ground.epec.measure`) and draw the report pictures. It
  runs in worker processes (``--workers N``).
- ``decide`` (stage 2a, no side effects): from a sol context read once from the history
  (vicinity neighbours, earlier uplinks, earlier corrections near the targets), the
  vicinity check (paper §6), the target association, the verifications of earlier uplinks
  (Table IV) and the commands (:func:`epec_ground.epec.correct`).
- ``emit`` (stage 2b): the sol's history transaction, then the uplink files,
  ``summary.json`` and ``report.html``.
- ``batch``: :func:`finish_sol` (gather, decide, emit), :func:`process_sols` (the process
  pool) and :func:`process_sol`; ``results`` holds the types they return.
"""

from epec_ground.pipeline.batch import SolFailure, SolJob, finish_sol, process_sol, process_sols
from epec_ground.pipeline.decide import (
    SolContext,
    SolDecision,
    TargetDecision,
    decide,
    gather_context,
)
from epec_ground.pipeline.emit import build_summary, emit, observation_summary
from epec_ground.pipeline.measure import (
    TARGETS_FILE,
    UnreadableSolError,
    default_out_dir,
    measure_sol,
    resolve_arm,
    targets_file,
)
from epec_ground.pipeline.results import (
    Observation,
    PairResult,
    SolMeasurements,
    SolResult,
    TargetOutcome,
)

__all__ = [
    "TARGETS_FILE", "Observation", "PairResult", "SolContext", "SolDecision", "SolFailure",
    "SolJob", "SolMeasurements", "SolResult", "TargetDecision", "TargetOutcome",
    "UnreadableSolError", "build_summary", "decide", "default_out_dir", "emit", "finish_sol",
    "gather_context", "measure_sol", "observation_summary", "process_sol", "process_sols",
    "resolve_arm", "targets_file",
]
