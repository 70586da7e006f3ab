"""Batch review (SPEC §5, issue 25 item 6): ``epec-review uplink/*.yaml``.

A glob of an ``uplink/`` folder also matches the approval exports beside the uplinks
(``<uplink>.approval.yaml``): they are skipped. Several files end with one table, a row per
file: the target, its state in the command ledger, the verdict, the stated 95 % placement
radius, the correction, and the first failing check. The exit status is the worst.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import click

APPROVAL_SUFFIX = ".approval.yaml"


def skip_approval_files(paths: Iterable[Path]) -> list[Path]:
    """The UPLINK arguments without approval exports; none left is bad usage."""
    paths = list(paths)
    kept = [p for p in paths if not str(p).endswith(APPROVAL_SUFFIX)]
    if not kept:
        raise click.UsageError(f"only approval files given ({', '.join(map(str, paths))}): "
                               f"name the uplink files (*{APPROVAL_SUFFIX} are skipped)")
    return kept


def _stated(path: Path) -> tuple[float | None, float | None]:
    """(stated p95 radius, |correction|) in metres of the file, as it says now."""
    from epec_ground.base.errors import EpecError
    from epec_ground.uplink import read_uplink

    try:
        doc = read_uplink(path, verify=False)
    except EpecError:
        return None, None
    p95 = None if doc.uncertainty is None else float(doc.uncertainty.placement_p95_m)
    return p95, math.hypot(*doc.correction.correction_m)


def summary_row(path: Path, out: Mapping[str, Any]) -> dict[str, Any]:
    """One row of the table from a review's JSON item (``cli/review.py``)."""
    if "error" in out:
        return {"file": Path(path).name, "target": "—", "state": "—", "verdict": "ERROR",
                "p95_m": None, "correction_m": None, "first_failure": out["error"]}
    p95, correction = _stated(Path(path))
    state = out.get("state")
    current = state not in ("superseded", "revoked")
    go = bool(out.get("passed")) and current and not out.get("approval_refused")
    failed = list(out.get("failed") or ())
    first = failed[0] if failed else (f"ledger: {state}" if not current else
                                      "approval refused" if out.get("approval_refused")
                                      else "—")
    if failed:
        check = next((c for c in out["checks"] if c["name"] == first), None)
        if check and check.get("detail"):
            first = f"{first}: {check['detail']}"
    target = f"{out.get('vehicle')} sol {out.get('sol')} {out.get('target_id')}"
    return {"file": Path(path).name, "target": target, "state": state or "not recorded",
            "verdict": "GO" if go else "DO NOT UPLINK", "p95_m": p95,
            "correction_m": correction, "first_failure": first}


def summary_table(rows: list[dict[str, Any]]):
    """The rich table people read after several reviews."""
    from rich.table import Table
    from rich.text import Text

    table = Table(title=f"Review of {len(rows)} uplink files", title_justify="left",
                  show_edge=False)
    for column, justify in (("target", "left"), ("state", "left"), ("verdict", "left"),
                            ("p95 (mm)", "right"), ("|correction| (mm)", "right"),
                            ("first failing check", "left")):
        table.add_column(column, justify=justify, overflow="fold")
    for row in rows:
        verdict = Text(row["verdict"], style="bold green" if row["verdict"] == "GO"
                       else "bold red")
        table.add_row(row["target"], row["state"], verdict,
                      "—" if row["p95_m"] is None else f"{row['p95_m'] * 1e3:.3f}",
                      "—" if row["correction_m"] is None else f"{row['correction_m'] * 1e3:.3f}",
                      row["first_failure"])
    go = sum(1 for r in rows if r["verdict"] == "GO")
    table.caption = f"{go} GO, {len(rows) - go} not"
    table.caption_justify = "left"
    return table
