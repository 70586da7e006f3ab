"""The mission's limits, not the operator's or the reviewer's (SPEC §5, issue 25 item 5).

The configuration a mission runs under is recorded in the history (the first sol's run, or
``epec-history config --set FILE``). ``epec-correct`` and ``epec-review`` judge under it:

- no ``--config`` (nor ``EPEC_CONFIG``): the mission's configuration itself (for a review,
  the one the uplink was made under when the history holds it: a tightened one);
- a ``--config`` that tightens limits (``config.LIMITS`` says which way each loosens): used,
  and recorded (its digest in the uplinks, the run's row in the history, the approval);
- a ``--config`` that loosens one: refused for ``epec-review --approve`` (``ConfigError``,
  exit 2, naming the key); otherwise judged under the mission's value of that key, with a
  note saying so.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from epec_ground.base.errors import ConfigError, HistoryError
from epec_ground.config import (
    EpecConfig,
    compare_limits,
    config_from_json,
    config_sha256,
    load_config,
    with_limits_of,
)


@dataclass(frozen=True)
class Judged:
    """The configuration a command is judged under, and what a person should know."""

    config: EpecConfig
    mission_sha256: str | None
    notes: tuple[str, ...] = ()


def given_config(path: str | Path | None) -> EpecConfig | None:
    """``--config FILE`` (or ``EPEC_CONFIG``) read, None when neither is given."""
    import os

    from epec_ground.config import CONFIG_ENV

    if path is None and not os.environ.get(CONFIG_ENV):
        return None
    return load_config(path)


def mission_config(history: Any) -> EpecConfig | None:
    """The mission's configuration the history records (None: none yet, or no history)."""
    if history is None:
        return None
    recorded = history.mission_config()
    if recorded is None:
        return None
    return config_from_json(recorded[1], what=f"the mission configuration {recorded[0][:12]}…")


def judge(given: EpecConfig | None, mission: EpecConfig | None, *, approve: bool = False,
          made_with: str | None = None, history: Any = None,
          source: str = "--config") -> Judged:
    """The configuration to judge under (module docstring). ``made_with``: the
    ``config_sha256`` an uplink records, used (when the history holds it and it loosens
    nothing) for a review given no ``--config``."""
    if mission is None:
        return Judged(given if given is not None else load_config(None), None)
    mission_sha = config_sha256(mission)
    if given is None:
        if made_with and made_with != mission_sha and history is not None:
            text = history.recorded_config(made_with)
            if text is not None:
                own = config_from_json(text)
                if not any(c.change == "looser" for c in compare_limits(mission, own)):
                    return Judged(own, mission_sha, (
                        f"judged under the configuration the uplink was made with "
                        f"({made_with[:12]}…, within the mission's limits)",))
        return Judged(mission, mission_sha)
    changes = compare_limits(mission, given)
    looser = [c for c in changes if c.change == "looser"]
    tighter = [c for c in changes if c.change == "tighter"]
    if looser and approve:
        raise ConfigError(
            f"{source} loosens the mission's limit {looser[0].describe()}"
            + (f" and {len(looser) - 1} more" if len(looser) > 1 else "")
            + ": an approval is judged under the mission's limits (epec-history config "
              "--set changes them)")
    notes = [f"{source} loosens {c.describe()}: judged under the mission's value"
             for c in looser]
    notes += [f"{source} tightens {c.describe()}: used" for c in tighter]
    config = with_limits_of(given, mission, [c.key for c in looser]) if looser else given
    return Judged(config, mission_sha, tuple(notes))


def read_mission(history_path: str | Path) -> EpecConfig | None:
    """The mission configuration of the history at ``history_path``, read-only (None when the
    history does not exist yet or predates the ledger: the first run records it)."""
    from epec_ground.history import History

    if not History.exists(history_path):
        return None
    try:
        with History.open(history_path, create=False, read_only=True) as history:
            return mission_config(history)
    except HistoryError as exc:
        if "older than this software" in str(exc) or "no such history" in str(exc):
            return None
        raise
