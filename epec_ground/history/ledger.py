"""The command ledger (SPEC §5, §9; migration 6): the life of every uplink ``epec-correct``
writes, kept in the history.

A command is one uplink digest. Its state::

    prepared -> approved -> uplinked -> executed -> verified
         \\________\\___________\\-> revoked        (a person withdrew it)
    any current state -> superseded                 (a later run of the same vehicle, sol
                                                     and target issued another command)

``commands`` holds one row per digest (vehicle, sol, target, state, successor, who prepared
it, the configuration it was made under, the verified final error); ``command_events`` one
row per change (UTC, event, by whom, detail). ``configs`` holds the configurations runs were
judged under (``used``) and the mission's (``mission``: the first sol's run, or
``epec-history config --set``; the latest one holds). Every table carries ``vehicle`` and
``sol`` or a ``digest``, so the hash chain (``chain.py``) covers it; each function here runs
inside the caller's transaction, and the caller appends the chain entry of every sol it
returns or names.

Rules: only a prepared command can be approved (SPEC §5: one approval, by someone other
than who prepared it; asking again of an approved command is refused, naming its state); only an
approved one can be marked uplinked; a revoked, superseded,
executed or verified one can do neither (``LedgerRefusal``, naming its state and
successor). The supersession is done inside the sol's one transaction (``record_sol``), so
two runs of one sol serialize and exactly one command per (vehicle, sol, target) is
current; a partial unique index makes a second current one impossible even so. A rerun that
issues the same digest changes nothing (idempotent).

The SQL is portable (SQLite 3.40, PostgreSQL 15): ``?`` placeholders, no SQLite-only
functions.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from epec_ground.base.errors import EpecError

STATES = ("prepared", "approved", "uplinked", "executed", "verified", "superseded", "revoked")
#: A command in one of these is the current one of its vehicle, sol and target.
CURRENT = STATES[:5]
#: A command in one of these has left the ground: a rerun of its sol neither supersedes nor
#: withdraws it (its target gets no new command; ``epec-history revoke`` an uplinked one first).
ON_BOARD = ("uplinked", "executed", "verified")
#: Commands a rerun may withdraw: approved or prepared, not yet on board.
_WITHDRAWABLE = ("prepared", "approved")
#: A command in one of these holds a valid approval (``epec-history export-approval``).
HOLDS_APPROVAL = ("approved", *ON_BOARD)


def _sql_list(states: tuple[str, ...]) -> str:
    """``states`` as an SQL list literal, ``('a', 'b')`` (constants of this module only)."""
    return "(" + ", ".join(f"'{s}'" for s in states) + ")"


_CURRENT_SQL = _sql_list(CURRENT)
#: Which of several commands at the same joints a verification pair imaged: one that left
#: the ground, then an approved, a prepared, a superseded or revoked one, one not recorded.
_VERIFICATION_RANK = {**dict.fromkeys(ON_BOARD, 0), "approved": 1, "prepared": 2,
                      "superseded": 3, "revoked": 3}


def verification_rank(state: tuple[str, str | None] | None) -> int:
    """The rank (lower first) of a command in ``state`` (``state_of``'s (state, successor),
    None when not recorded) among the candidates of a verification."""
    return 4 if state is None else _VERIFICATION_RANK.get(state[0], 4)


#: The reason a run withdraws the command of a target it does not designate.
NOT_DESIGNATED = "not designated by this run's targets"
#: Who may move a command where (``epec-review --approve``, ``epec-history``).
ALLOWED_FROM = {
    "approved": ("prepared",),
    "uplinked": ("approved",),
    "revoked": ("prepared", "approved", "uplinked"),
}
#: ``configs.vehicle`` of a mission configuration set by ``epec-history config --set``
#: (not one vehicle's sol: the chain covers it as its own "sol" 0).
MISSION_VEHICLE = "*"


class LedgerRefusal(EpecError):
    """The command's state does not allow what was asked (exit 1, SPEC §9)."""


def create_tables(conn: Any) -> None:
    """Migration 6's tables and indexes."""
    for statement in (
        f"""CREATE TABLE commands (
            id INTEGER PRIMARY KEY,
            digest TEXT NOT NULL UNIQUE,
            vehicle TEXT NOT NULL,
            sol INTEGER NOT NULL,
            target_id TEXT NOT NULL,
            uplink_path TEXT NOT NULL,
            state TEXT NOT NULL CHECK (state IN {_sql_list(STATES)}),
            superseded_by TEXT,
            state_before TEXT,
            prepared_by TEXT,
            config_sha256 TEXT,
            verified_error_m REAL,
            verified_sol INTEGER,
            updated_utc TEXT NOT NULL
        )""",
        "CREATE INDEX commands_by_sol ON commands (vehicle, sol, target_id)",
        "CREATE INDEX commands_newest ON commands (sol, id)",      # log: newest first
        "CREATE INDEX commands_by_state ON commands (state, vehicle, sol)",
        # at most one current command per vehicle, sol and target, whatever runs at once
        f"CREATE UNIQUE INDEX commands_one_current ON commands (vehicle, sol, target_id) "
        f"WHERE state IN {_CURRENT_SQL}",
        """CREATE TABLE command_events (
            id INTEGER PRIMARY KEY,
            digest TEXT NOT NULL,
            utc TEXT NOT NULL,
            event TEXT NOT NULL,
            by_name TEXT,
            detail TEXT
        )""",
        "CREATE INDEX command_events_by_digest ON command_events (digest, id)",
        """CREATE TABLE configs (
            id INTEGER PRIMARY KEY,
            vehicle TEXT NOT NULL,
            sol INTEGER NOT NULL,
            role TEXT NOT NULL CHECK (role IN ('mission', 'used')),
            config_sha256 TEXT NOT NULL,
            config_json TEXT NOT NULL,
            recorded_by TEXT,
            recorded_utc TEXT NOT NULL
        )""",
        "CREATE INDEX configs_by_sha256 ON configs (config_sha256)",
        "CREATE INDEX configs_by_role ON configs (role, id)",
    ):
        conn.execute(statement)


def _event(conn: Any, digest: str, utc: str, event: str, by: str | None,
           detail: str) -> None:
    conn.execute("INSERT INTO command_events (digest, utc, event, by_name, detail) "
                 "VALUES (?, ?, ?, ?, ?)", (digest, utc, event, by, detail))


def short(digest: str | None) -> str:
    """A digest as people read it (``sha256:1a2b3c4d5e6f…``)."""
    return "—" if not digest else f"{digest[:19]}…"


def adopt_existing(conn: Any, utc: str) -> None:
    """Migration 6: a command for every uplink already recorded (the latest of each vehicle,
    sol and target current; approved when approvals exist, verified when a verification
    names it)."""
    rows = conn.execute("SELECT id, digest, vehicle, sol, target_id, recorded_utc, path "
                        "FROM uplinks ORDER BY vehicle, sol, target_id, id").fetchall()
    approvals: dict[str, list[tuple[str, str]]] = {}
    for digest, reviewer, when in conn.execute(
            "SELECT digest, reviewer, approved_utc FROM approvals "
            "ORDER BY approved_utc, id").fetchall():
        approvals.setdefault(digest, []).append((reviewer, when))
    verified = {d: (e, s) for d, e, s in conn.execute(
        "SELECT uplink_digest, error_norm_m, sol FROM verifications "
        "WHERE uplink_digest IS NOT NULL ORDER BY sol").fetchall()}
    latest: dict[tuple[str, int, str], str] = {}
    for _id, digest, vehicle, sol, target, _when, _path in rows:
        latest[(vehicle, int(sol), target)] = digest
    for _id, digest, vehicle, sol, target, when, path in rows:
        successor = latest[(vehicle, int(sol), target)]
        state = "approved" if digest in approvals else "prepared"
        error, verified_sol = verified.get(digest, (None, None))
        if error is not None:
            state = "verified"
        if successor != digest:
            state_before, state = state, "superseded"
        else:
            state_before, successor = None, None
        conn.execute("INSERT INTO commands (digest, vehicle, sol, target_id, uplink_path, "
                     "state, superseded_by, state_before, prepared_by, config_sha256, "
                     "verified_error_m, verified_sol, updated_utc) "
                     "VALUES (?, ?, ?, ?, ?, ?, ?, ?, NULL, NULL, ?, ?, ?)",
                     (digest, vehicle, int(sol), target, path, state, successor, state_before,
                      error, verified_sol, utc))
        _event(conn, digest, when, "prepared", None, "recorded before the command ledger")
        for reviewer, approved in approvals.get(digest, ()):
            _event(conn, digest, approved, "approved", reviewer, "")
        if error is not None:
            _event(conn, digest, utc, "verified", None,
                   f"final error {error * 1e3:.3f} mm in sol {verified_sol}")
        if successor is not None:
            _event(conn, digest, utc, "superseded", None, f"by {successor}")


# --- one sol's run ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Superseded:
    """A command a run replaced (``successor``) or withdrew (``successor`` None: the run
    judged its target and issued no command, ``reason``): its target, digest and the
    approvals voided."""

    target_id: str
    digest: str
    successor: str | None
    state_before: str
    voided: tuple[tuple[str, str], ...]     # (reviewer, approval_path)
    reason: str = ""


@dataclass(frozen=True)
class Kept:
    """A command that has left the ground (``ON_BOARD``) and stays current although this run
    judged its target: ``digest`` (its ``uplink_path``), and the command this run would have
    issued instead (``refused``; None when the run issued none, ``reason``)."""

    target_id: str
    digest: str
    state: str
    uplink_path: str
    refused: str | None
    reason: str = ""

    def target_reason(self) -> str:
        """The reason the run's target outcome carries for a command it did not issue."""
        return (f"command {short(self.digest)} of an earlier run is already {self.state}: a "
                "rerun does not replace a command that left the ground (re-correct in a later "
                "sol" + (", or revoke it first" if self.state == "uplinked" else "") + ")")


@dataclass
class SolLedger:
    """What one sol's transaction did to the ledger (printed by ``epec-correct``)."""

    vehicle: str
    sol: int
    superseded: list[Superseded] = field(default_factory=list)
    reissued: list[tuple[str, str]] = field(default_factory=list)      # (target, digest)
    revoked_again: list[tuple[str, str]] = field(default_factory=list)  # (target, digest)
    #: Commands that left the ground and stay current (``Kept``): files this run keeps.
    kept: list[Kept] = field(default_factory=list)
    #: Commands a verification found executed although superseded, revoked or never marked
    #: uplinked: (target, digest, what it is or was, sol of the verification).
    executed_while: list[tuple[str, str, str, int]] = field(default_factory=list)
    #: Earlier sols whose commands a verification moved (their chain entries are due too).
    touched_sols: set[tuple[str, int]] = field(default_factory=set)

    def lines(self) -> list[str]:
        """One line per command superseded or withdrawn (and the approvals that voided), per
        command issued again, per revoked command made again, per command kept because it
        left the ground, per command executed although superseded, revoked or never marked
        uplinked."""
        head = f"{self.vehicle} sol {self.sol}"
        out = []
        for s in self.superseded:
            line = (f"{head} target {s.target_id}: command {short(s.digest)} ({s.state_before}) "
                    + (f"superseded by {short(s.successor)}" if s.successor else
                       f"withdrawn: this run issued no command for the target ({s.reason})"))
            if s.voided:
                line += "; approval voided: " + ", ".join(
                    f"{reviewer} ({path})" for reviewer, path in s.voided)
            out.append(line)
        for target, digest in self.reissued:
            out.append(f"{head} target {target}: command {short(digest)} issued again "
                       "(current again; it needs a new approval)")
        for target, digest in self.revoked_again:
            out.append(f"{head} target {target}: command {short(digest)} was revoked and this "
                       "run made it again unchanged: it stays revoked and is not written")
        for k in self.kept:
            instead = (f"this run's command {short(k.refused)} is not issued" if k.refused
                       else f"this run issued no command for the target ({k.reason})")
            out.append(f"{head} target {k.target_id}: command {short(k.digest)} is already "
                       f"{k.state} and stays current; {instead}")
        for target, digest, state, sol in self.executed_while:
            out.append(f"{head}: WARNING command {short(digest)} (target {target}) was imaged "
                       f"executed in sol {sol} although it {state}: check what was uplinked")
        return out


def revoked_reason(digest: str) -> str:
    """Why a target gets no command from a run that made its revoked command again."""
    return (f"command {short(digest)} is revoked and this run made the same command again: "
            "none is issued")


def hold_on_board(conn: Any, vehicle: str, sol: int, uplinks: Sequence[Mapping[str, Any]],
                  withdrawn: Mapping[str, str] | None, outcome: SolLedger
                  ) -> list[Mapping[str, Any]]:
    """The uplinks of a sol's run that may be issued: not one whose target's current command
    has left the ground (``ON_BOARD``) under another digest (those go to ``outcome.kept``),
    nor a revoked command made again unchanged (``outcome.revoked_again``: revoked means
    not this command; its target gets none from this run). When the run judged the whole
    sol (``withdrawn`` given: target -> reason), every other command of the sol that left
    the ground and that the run issues nothing for goes to ``outcome.kept`` too (its file
    must stay)."""
    on_board = {target: (digest, state, path) for digest, target, state, path in conn.execute(
        "SELECT digest, target_id, state, uplink_path FROM commands WHERE vehicle = ? AND "
        f"sol = ? AND state IN {_sql_list(ON_BOARD)} ORDER BY target_id",
        (vehicle, int(sol))).fetchall()}
    revoked = {digest for digest, (state, _successor)
               in _states(conn, [row["digest"] for row in uplinks]).items()
               if state == "revoked"}
    issued, targets = [], set()
    for row in uplinks:
        targets.add(row["target_id"])
        held = on_board.get(row["target_id"])
        if held is not None and held[0] != row["digest"]:
            outcome.kept.append(Kept(row["target_id"], held[0], held[1], held[2],
                                     row["digest"]))
        elif row["digest"] in revoked:
            outcome.revoked_again.append((row["target_id"], row["digest"]))
        else:
            issued.append(row)
    if withdrawn is not None:
        for target, (digest, state, path) in on_board.items():
            if target not in targets:
                outcome.kept.append(Kept(target, digest, state, path, None,
                                         withdrawn.get(target, NOT_DESIGNATED)))
    return issued


def record_issued(conn: Any, vehicle: str, sol: int, uplinks: Sequence[Mapping[str, Any]],
                  prepared_by: str | None, config_sha256: str | None, utc: str,
                  outcome: SolLedger, withdrawn: Mapping[str, str] | None = None) -> SolLedger:
    """The commands of a sol's run (``uplinks``: rows with ``digest`` and ``target_id``, none
    held by ``hold_on_board``): each becomes current, the current command it replaces
    superseded by it. ``withdrawn`` (target -> reason; None: a caller recording part of a
    sol): the targets the run judged and left without a command. Given, the current
    prepared or approved command of every target the run issues none for is superseded with
    no successor (withdrawn), its approvals void."""
    if withdrawn is not None:
        withdrawn = {**withdrawn, **{target: revoked_reason(digest)
                                     for target, digest in outcome.revoked_again}}
        _withdraw(conn, vehicle, int(sol), withdrawn, {row["target_id"] for row in uplinks},
                  prepared_by, utc, outcome)
    if not uplinks:
        return outcome
    digests = [row["digest"] for row in uplinks]
    known = _states(conn, digests)
    current = {target: (digest, state) for digest, target, state in conn.execute(
        "SELECT digest, target_id, state FROM commands WHERE vehicle = ? AND sol = ? "
        f"AND state IN {_CURRENT_SQL}", (vehicle, int(sol))).fetchall()}
    for row in uplinks:
        digest, target = row["digest"], row["target_id"]
        mine = known.get(digest)
        if mine is not None and mine[0] in CURRENT:
            continue                                   # the same command again: idempotent
        if mine is not None and mine[0] == "revoked":
            continue               # never issued again (hold_on_board set it aside already)
        earlier = current.get(target)
        if earlier is not None and earlier[0] != digest:
            old, state = earlier
            voided = _approvals(conn, old) if state == "approved" else ()
            _supersede(conn, old, state, digest, prepared_by, utc,
                       f"by {digest} (a later run of sol {sol})", voided)
            outcome.superseded.append(Superseded(target, old, digest, state, voided))
        if mine is None:
            conn.execute("INSERT INTO commands (digest, vehicle, sol, target_id, uplink_path, "
                         "state, superseded_by, state_before, prepared_by, config_sha256, "
                         "verified_error_m, verified_sol, updated_utc) VALUES "
                         "(?, ?, ?, ?, ?, 'prepared', NULL, NULL, ?, ?, NULL, NULL, ?)",
                         (digest, vehicle, int(sol), target, row["path"], prepared_by,
                          config_sha256, utc))
            _event(conn, digest, utc, "prepared", prepared_by,
                   "issued by epec-correct" + (f" under configuration {config_sha256[:12]}…"
                                               if config_sha256 else ""))
        else:                                          # superseded earlier, issued again
            conn.execute("UPDATE commands SET state = 'prepared', superseded_by = NULL, "
                         "state_before = NULL, uplink_path = ?, updated_utc = ? "
                         "WHERE digest = ?", (row["path"], utc, digest))
            # its void approvals leave the approvals table (a prepared command has none:
            # log, show and the review's baseline read that table); the events keep them
            void = [r for r, _p in _approvals(conn, digest)]
            conn.execute("DELETE FROM approvals WHERE digest = ?", (digest,))
            _event(conn, digest, utc, "prepared", prepared_by,
                   "issued again by a later run (its earlier approvals stay void"
                   + (f": {', '.join(void)}" if void else "") + ")")
            outcome.reissued.append((target, digest))
        current[target] = (digest, "prepared")
    return outcome


def _approvals(conn: Any, digest: str) -> tuple[tuple[str, str], ...]:
    """(reviewer, approval_path) of a command's approvals, oldest first."""
    return tuple(tuple(r) for r in conn.execute(
        "SELECT reviewer, approval_path FROM approvals WHERE digest = ? "
        "ORDER BY approved_utc, id", (digest,)).fetchall())


def _supersede(conn: Any, digest: str, state: str, successor: str | None, by: str | None,
               utc: str, detail: str, voided: Sequence[tuple[str, str]]) -> None:
    """Mark a current command superseded (by ``successor``, or withdrawn when None)."""
    conn.execute("UPDATE commands SET state = 'superseded', superseded_by = ?, "
                 "state_before = ?, updated_utc = ? WHERE digest = ?",
                 (successor, state, utc, digest))
    _event(conn, digest, utc, "superseded", by,
           detail + (f"; approvals voided: {', '.join(r for r, _p in voided)}"
                     if voided else ""))


def _withdraw(conn: Any, vehicle: str, sol: int, withdrawn: Mapping[str, str],
              issued: set[str], by: str | None, utc: str, outcome: SolLedger) -> None:
    """Supersede, with no successor, the prepared or approved current command of every
    target of the sol the run issues no command for (``issued``: the targets it does): one
    it judged (``withdrawn``: target -> reason) or no longer designates. SPEC §5: no
    command outlives the judgement of the sol that made it (the run's output folder deletes
    its file too)."""
    for digest, target, state in conn.execute(
            "SELECT digest, target_id, state FROM commands WHERE vehicle = ? AND sol = ? "
            f"AND state IN {_sql_list(_WITHDRAWABLE)} ORDER BY target_id",
            (vehicle, sol)).fetchall():
        if target in issued:
            continue
        voided = _approvals(conn, digest) if state == "approved" else ()
        reason = withdrawn.get(target, NOT_DESIGNATED)
        _supersede(conn, digest, state, None, by, utc,
                   f"withdrawn: a later run of sol {sol} issued no command for target "
                   f"{target} ({reason})", voided)
        outcome.superseded.append(Superseded(target, digest, None, state, voided, reason))


def record_verifications(conn: Any, vehicle: str, sol: int,
                         verifications: Iterable[Mapping[str, Any]], utc: str,
                         outcome: SolLedger) -> None:
    """A later sol's downlink imaged the arm at a command (paper Table IV): the command was
    ``executed``, and its measured final error makes it ``verified``. A superseded or
    revoked command keeps its state (the events say it was executed all the same); one
    never marked uplinked (prepared, approved) is verified, and, like those, named in a
    WARNING line (``SolLedger.executed_while``): the ledger did not know it left."""
    for row in verifications:
        digest = row.get("uplink_digest")
        if not digest:
            continue
        found = conn.execute("SELECT vehicle, sol, state, verified_error_m, verified_sol "
                             "FROM commands WHERE digest = ?", (digest,)).fetchone()
        if found is None:
            continue
        owner_vehicle, owner_sol, state, error, verified_sol = found
        new_error = float(row["error_norm_m"])
        if error is not None and verified_sol is not None and int(verified_sol) == int(sol) \
                and abs(float(error) - new_error) == 0.0:
            continue                                   # the same verification again
        detail = f"imaged at the command's joints in {vehicle} sol {sol}"
        target = str(row.get("target_id") or "?")
        if state in CURRENT:
            conn.execute("UPDATE commands SET state = 'verified', verified_error_m = ?, "
                         "verified_sol = ?, updated_utc = ? WHERE digest = ?",
                         (new_error, int(sol), utc, digest))
            if state not in ON_BOARD:               # the rover ran it: who sent it?
                was = ("prepared, never approved nor marked uplinked" if state == "prepared"
                       else f"{state}, never marked uplinked")
                detail += f" (while {was})"
                outcome.executed_while.append((target, digest, f"was {was}; now verified",
                                               int(sol)))
        else:
            conn.execute("UPDATE commands SET verified_error_m = ?, verified_sol = ?, "
                         "updated_utc = ? WHERE digest = ?", (new_error, int(sol), utc, digest))
            detail += f" (while {state})"
            outcome.executed_while.append((target, digest, f"is {state}", int(sol)))
        if state not in ("executed", "verified"):
            _event(conn, digest, utc, "executed", None, detail)
        _event(conn, digest, utc, "verified", None,
               f"final error {new_error * 1e3:.3f} mm measured in sol {sol}")
        if (owner_vehicle, int(owner_sol)) != (vehicle, int(sol)):
            outcome.touched_sols.add((owner_vehicle, int(owner_sol)))


def forget_unwritten(conn: Any, digest: str, utc: str) -> None:
    """A pending command whose file was never written (the run died): removed. The command
    it superseded gets the state it had back while the forgotten one was still current;
    when a later run had already replaced or withdrawn it, the earlier one stays superseded,
    by that successor (none: withdrawn)."""
    row = conn.execute("SELECT state, superseded_by FROM commands WHERE digest = ?",
                       (digest,)).fetchone()
    conn.execute("DELETE FROM command_events WHERE digest = ?", (digest,))
    conn.execute("DELETE FROM commands WHERE digest = ?", (digest,))
    still_current = row is None or row[0] in CURRENT
    successor = None if row is None else row[1]
    for (earlier,) in conn.execute("SELECT digest FROM commands WHERE superseded_by = ?",
                                   (digest,)).fetchall():
        if still_current:
            conn.execute("UPDATE commands SET state = state_before, superseded_by = NULL, "
                         "state_before = NULL, updated_utc = ? WHERE digest = ? "
                         "AND state_before IS NOT NULL", (utc, earlier))
            _event(conn, earlier, utc, "restored", None,
                   f"its successor {digest} was never written (an interrupted run)")
            continue
        conn.execute("UPDATE commands SET superseded_by = ?, updated_utc = ? WHERE digest = ?",
                     (successor, utc, earlier))
        _event(conn, earlier, utc, "superseded", None,
               f"its successor {digest} was never written (an interrupted run), and a later "
               + (f"run replaced it by {successor}" if successor else "run withdrew it"))


# --- transitions asked by people -------------------------------------------------------------


def _states(conn: Any, digests: Sequence[str]) -> dict[str, tuple[str, str | None]]:
    if not digests:
        return {}
    marks = ", ".join("?" * len(digests))
    return {d: (s, n) for d, s, n in conn.execute(
        f"SELECT digest, state, superseded_by FROM commands WHERE digest IN ({marks})",
        list(digests)).fetchall()}


def refusal(digest: str, state: str, successor: str | None, wanted: str) -> str:
    """Why a command in ``state`` cannot become ``wanted``: its state and successor."""
    allowed = " or ".join(ALLOWED_FROM[wanted])
    article = "an" if allowed[0] in "aeiou" else "a"
    succ = f" (its successor: {successor})" if successor else ""
    verb = {"approved": "approved", "uplinked": "marked uplinked", "revoked": "revoked"}[wanted]
    return f"command {digest} is {state}{succ}: only {article} {allowed} command can be {verb}"


def transition(conn: Any, digest: str, wanted: str, by: str, detail: str, utc: str, *,
               event: bool = True) -> tuple[str, int]:
    """Move the command to ``wanted`` (``approved``, ``uplinked``, ``revoked``) when its
    state allows it; its (vehicle, sol). Raises ``LedgerRefusal`` naming the state and
    successor otherwise, ``LookupError`` when the history records no such command."""
    row = conn.execute("SELECT vehicle, sol, state, superseded_by FROM commands "
                       "WHERE digest = ?", (digest,)).fetchone()
    if row is None:
        raise LookupError(digest)
    vehicle, sol, state, successor = row
    if state not in ALLOWED_FROM[wanted]:
        raise LedgerRefusal(refusal(digest, state, successor, wanted))
    if state != wanted or event:
        conn.execute("UPDATE commands SET state = ?, updated_utc = ? WHERE digest = ?",
                     (wanted, utc, digest))
    if event:
        _event(conn, digest, utc, wanted, by, detail)
    return vehicle, int(sol)


def ensure_command(conn: Any, digest: str, utc: str) -> None:
    """A command row for a recorded uplink that has none (one recorded by
    ``record_approval(uplink=...)``): prepared, or superseded when its target already has a
    current command."""
    if conn.execute("SELECT 1 FROM commands WHERE digest = ?", (digest,)).fetchone():
        return
    row = conn.execute("SELECT vehicle, sol, target_id, path FROM uplinks WHERE digest = ?",
                       (digest,)).fetchone()
    if row is None:
        return
    vehicle, sol, target, path = row
    current = conn.execute("SELECT digest FROM commands WHERE vehicle = ? AND sol = ? AND "
                           f"target_id = ? AND state IN {_CURRENT_SQL}",
                           (vehicle, int(sol), target)).fetchone()
    conn.execute("INSERT INTO commands (digest, vehicle, sol, target_id, uplink_path, state, "
                 "superseded_by, state_before, prepared_by, config_sha256, verified_error_m, "
                 "verified_sol, updated_utc) VALUES (?, ?, ?, ?, ?, ?, ?, ?, NULL, NULL, NULL, "
                 "NULL, ?)",
                 (digest, vehicle, int(sol), target, path,
                  "prepared" if current is None else "superseded",
                  None if current is None else current[0],
                  None if current is None else "prepared", utc))
    _event(conn, digest, utc, "prepared", None, "recorded with its first approval")


# --- configurations --------------------------------------------------------------------------


def record_config(conn: Any, vehicle: str, sol: int, config_sha256: str, config_json: str,
                  utc: str, *, by: str | None = None) -> bool:
    """Record the configuration a run of ``vehicle`` sol ``sol`` was judged under; when the
    history has no mission configuration yet, it becomes the mission's (the first sol's
    run, SPEC §5). Returns whether it became the mission's."""
    if not conn.execute("SELECT 1 FROM configs WHERE vehicle = ? AND sol = ? AND role = "
                        "'used' AND config_sha256 = ?",
                        (vehicle, int(sol), config_sha256)).fetchone():
        conn.execute("INSERT INTO configs (vehicle, sol, role, config_sha256, config_json, "
                     "recorded_by, recorded_utc) VALUES (?, ?, 'used', ?, ?, ?, ?)",
                     (vehicle, int(sol), config_sha256, config_json, by, utc))
    if mission_config(conn) is not None:
        return False
    conn.execute("INSERT INTO configs (vehicle, sol, role, config_sha256, config_json, "
                 "recorded_by, recorded_utc) VALUES (?, ?, 'mission', ?, ?, ?, ?)",
                 (vehicle, int(sol), config_sha256, config_json, by, utc))
    return True


def set_mission_config(conn: Any, config_sha256: str, config_json: str, by: str | None,
                       utc: str) -> tuple[str, int]:
    """``epec-history config --set``: the mission's configuration from now on; the (vehicle,
    sol) its row belongs to for the chain."""
    conn.execute("INSERT INTO configs (vehicle, sol, role, config_sha256, config_json, "
                 "recorded_by, recorded_utc) VALUES (?, 0, 'mission', ?, ?, ?, ?)",
                 (MISSION_VEHICLE, config_sha256, config_json, by, utc))
    return MISSION_VEHICLE, 0


def mission_config(conn: Any) -> tuple[str, str, str, str] | None:
    """(sha256, canonical JSON, recorded_utc, recorded_by) of the mission's configuration."""
    row = conn.execute("SELECT config_sha256, config_json, recorded_utc, recorded_by "
                       "FROM configs WHERE role = 'mission' ORDER BY id DESC LIMIT 1").fetchone()
    return None if row is None else (row[0], row[1], row[2], row[3] or "")


def config_by_sha256(conn: Any, config_sha256: str) -> str | None:
    """The canonical JSON of a configuration the history recorded, by its digest."""
    row = conn.execute("SELECT config_json FROM configs WHERE config_sha256 = ? "
                       "ORDER BY id LIMIT 1", (config_sha256,)).fetchone()
    return None if row is None else row[0]


# --- reading ---------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class CommandEntry:
    """One command as ``epec-history log`` shows it (SPEC §9)."""

    vehicle: str
    sol: int
    target_id: str
    digest: str
    uplink_path: str
    state: str
    prepared_by: str | None
    approved_by: tuple[str, ...]
    superseded_by: str | None
    verified_error_m: float | None
    config_sha256: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"vehicle": self.vehicle, "sol": self.sol, "target_id": self.target_id,
                "digest": self.digest, "uplink_path": self.uplink_path, "state": self.state,
                "prepared_by": self.prepared_by, "approved_by": list(self.approved_by),
                "superseded_by": self.superseded_by,
                "verified_error_m": self.verified_error_m
                if self.verified_error_m is not None and math.isfinite(self.verified_error_m)
                else None}


@dataclass(frozen=True)
class CommandEvent:
    utc: str
    event: str
    by: str | None
    detail: str

    def to_dict(self) -> dict[str, Any]:
        return {"utc": self.utc, "event": self.event, "by": self.by, "detail": self.detail}


_ENTRY_SQL = ("SELECT c.vehicle, c.sol, c.target_id, c.digest, c.uplink_path, c.state, "
              "c.prepared_by, c.superseded_by, c.verified_error_m, c.config_sha256 "
              "FROM commands c")


def entries(conn: Any, *, vehicle: str | None = None, from_sol: int | None = None,
            to_sol: int | None = None, state: str | None = None,
            digests: Sequence[str] | None = None) -> list[CommandEntry]:
    """Commands, newest first (latest sol, then latest issued): two queries whatever the
    count (the commands, then the approvals of the current ones)."""
    clauses, params = [], []
    for clause, value in (("c.vehicle = ?", vehicle), ("c.sol >= ?", from_sol),
                          ("c.sol <= ?", to_sol), ("c.state = ?", state)):
        if value is not None:
            clauses.append(clause)
            params.append(value)
    if digests is not None:
        if not digests:
            return []
        clauses.append(f"c.digest IN ({', '.join('?' * len(digests))})")
        params += list(digests)
    where = (" WHERE " + " AND ".join(clauses)) if clauses else ""
    rows = conn.execute(_ENTRY_SQL + where + " ORDER BY c.sol DESC, c.id DESC",
                        params).fetchall()
    approvers: dict[str, list[str]] = {}
    # approvals of a superseded command were voided: not "approved_by"
    approval_sql = ("SELECT a.digest, a.reviewer FROM approvals a JOIN commands c ON "
                    "c.digest = a.digest" + where + " AND c.state <> 'superseded'"
                    if where else "SELECT a.digest, a.reviewer FROM approvals a JOIN "
                    "commands c ON c.digest = a.digest WHERE c.state <> 'superseded'")
    for digest, reviewer in conn.execute(approval_sql + " ORDER BY a.approved_utc, a.id",
                                         params).fetchall():
        approvers.setdefault(digest, []).append(reviewer)
    return [CommandEntry(v, int(s), t, d, p, st, pb, tuple(approvers.get(d, ())), sb,
                         None if e is None else float(e), cfg)
            for v, s, t, d, p, st, pb, sb, e, cfg in rows]


def events(conn: Any, digest: str) -> list[CommandEvent]:
    """The events of one command, oldest first."""
    return [CommandEvent(u, e, b, d or "") for u, e, b, d in conn.execute(
        "SELECT utc, event, by_name, detail FROM command_events WHERE digest = ? "
        "ORDER BY id", (digest,)).fetchall()]


def state_of(conn: Any, digest: str) -> tuple[str, str | None] | None:
    """(state, successor) of a command, None when the history records none."""
    return _states(conn, [digest]).get(digest)
